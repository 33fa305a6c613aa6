"""Game-engine SH exports, each checked by a round trip through the engine's own formulas."""

from __future__ import annotations

import numpy as np
import pytest

from core.directions import fibonacci_sphere
from core.light import export as ex
from core.light import sh as shm

#: float64 maths with 6-digit engine constants (0.886227 etc.): agreement to this, relative.
ENGINE_RTOL = 2e-5


def _light(rng):
    l = rng.standard_normal((16, 3))
    l[0] += 4.0
    return l


def _world_dirs():
    return fibonacci_sphere(300).astype(np.float64)


@pytest.mark.parametrize("up", [None, (0.0, -0.8, 0.6)])
def test_threejs_round_trip(rng, up):
    l = _light(rng)
    l9 = l.copy()
    l9[9:] = 0  # the export drops band 3
    M = ex.engine_from_world(None if up is None else np.array(up), "right")
    assert abs(np.linalg.det(M) - 1) < 1e-9  # right-handed
    c3 = ex.to_threejs(l, None if up is None else np.array(up))
    assert c3.shape == (9, 3)
    w = _world_dirs()
    e = w @ M.T  # the same directions in three.js axes
    radiance = ex.threejs_get_at(c3, e)
    assert np.allclose(radiance, shm.evaluate(l9, w), rtol=ENGINE_RTOL, atol=1e-5)
    irr = ex.threejs_get_irradiance_at(c3, e)
    E = np.pi * shm.unoccluded_transfer(w) @ l  # irradiance (band 3 carries none)
    assert np.allclose(irr, E, rtol=ENGINE_RTOL, atol=1e-4)


@pytest.mark.parametrize("up", [None, (0.0, -0.8, 0.6)])
def test_unity_round_trip(rng, up):
    l = _light(rng)
    upv = None if up is None else np.array(up)
    M = ex.engine_from_world(upv, "left")
    assert abs(np.linalg.det(M) + 1) < 1e-9  # left-handed: a reflection of our axes
    u = ex.to_unity(l, upv)
    assert u.shape == (3, 9)
    consts = ex.unity_shader_constants(u)
    w = _world_dirs()
    shade = ex.unity_shade_sh9(consts, w @ M.T)
    # ShadeSH9 is the diffuse light E/pi that Unity multiplies with the albedo
    assert np.allclose(shade, shm.unoccluded_transfer(w) @ l, rtol=ENGINE_RTOL, atol=1e-5)


def test_default_axes():
    assert np.allclose(ex.engine_from_world(None, "right"), np.diag([1, -1, -1]))
    assert np.allclose(ex.engine_from_world(None, "left"), np.diag([1, -1, 1]))
    with pytest.raises(ValueError):
        ex.engine_from_world(None, "up")
    with pytest.raises(ValueError):
        ex.engine_from_world(np.zeros(3))


def test_unity_ambient_convention():
    """Uniform radiance C: Unity's AddAmbientLight(C) adds C to sh[., 0]."""
    C = np.array([0.2, 0.4, 0.6])
    l = np.zeros((16, 3))
    l[0] = C / 0.282095
    u = ex.to_unity(l)
    assert np.allclose(u[:, 0], C, rtol=1e-5) and np.allclose(u[:, 1:], 0, atol=1e-9)
    c3 = ex.to_threejs(l)
    assert np.allclose(c3[0], l[0], rtol=1e-9)


def test_directional_light_lands_up_in_engines():
    l = shm.directional_light(np.array([0.0, -1.0, 0.0]), 1.0)  # light straight above
    c3 = ex.to_threejs(l)
    up3 = ex.threejs_get_at(c3, np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]))
    assert up3[0, 0] > up3[1, 0]
    cu = ex.unity_shader_constants(ex.to_unity(l))
    s = ex.unity_shade_sh9(cu, np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]))
    assert s[0, 0] > s[1, 0]
    j = ex.export_json(l)
    assert len(j["threejs_SphericalHarmonics3"]) == 9 and len(j["unity_SphericalHarmonicsL2"]) == 3


def test_engine_sh_is_the_estimate_when_its_irradiance_is_positive(rng):
    """The engines get the unwindowed estimate whenever its irradiance is non-negative, though its
    radiance may ring below zero; otherwise the least smoothing that makes the irradiance so."""
    l = 0.6 * rng.standard_normal((16, 3))
    l[0] = 2.0
    w = _world_dirs()
    assert (shm.evaluate(l, w) < 0).any()  # radiance negative somewhere
    assert (np.pi * shm.unoccluded_transfer(w) @ l).min() > 0
    le, t = ex.engine_sh(l)
    assert t == 0.0 and np.array_equal(le, l)
    assert ex.export_json(l)["sh_window_t"] == 0.0
    bad = l.copy()
    bad[1:4] = 8.0  # a strong directional term: irradiance negative behind it
    P = shm.unoccluded_transfer(fibonacci_sphere(4096).astype(np.float64))
    assert (P @ bad).min() < 0
    le, t = ex.engine_sh(bad)
    assert t > 0 and (P @ le).min() >= 0 and (P @ shm.windowed(bad, t - 2e-3, 3)).min() < 0
    assert np.allclose(le[0], bad[0])
    # what three.js then gets is non-negative irradiance by its own formula
    irr = ex.threejs_get_irradiance_at(ex.to_threejs(le), w @ ex.engine_from_world().T)
    assert irr.min() >= -1e-6
