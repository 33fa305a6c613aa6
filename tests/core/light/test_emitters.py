"""Visible emitters (core.light.emitters and the estimator's use of them): the detector on a
synthetic frame, the fit without the emitter's pixels, the light with and without an emitter."""

from __future__ import annotations

import numpy as np

from core.config import LightConfig
from core.light import emitters as em
from core.light import sh as shm
from core.light.estimator import LightEstimator
from tests.support.observations import room_light, room_observations

LIGHT_DIR = np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5])
#: where the lamp hangs: from the room's middle (about (0, -1, 3)) towards LIGHT_DIR.
LAMP_CENTRE = np.array([0.0, -1.0, 3.0]) + 1.2 * LIGHT_DIR
LAMP_RADIUS = 0.08


def _lamp(rng, n=120):
    """Samples on the camera-facing half of a lamp sphere: clipped white, normals outwards."""
    v = rng.standard_normal((n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v[:, 2] = -np.abs(v[:, 2])  # the half facing the camera (at z = 0)
    P = LAMP_CENTRE + LAMP_RADIUS * v
    return np.ones((n, 3), np.float32), P.astype(np.float32), v.astype(np.float32)


def _frame(rng, light, lamp=True):
    o = room_observations(3000, light, "uniform", rng)
    c, P, N, T = o.colour, o.points, o.normals, o.T
    if lamp:
        lc, lp, ln = _lamp(rng)
        c = np.concatenate([c, lc])
        P = np.concatenate([P, lp])
        N = np.concatenate([N, ln])
        T = np.concatenate([T, shm.unoccluded_transfer(ln).astype(np.float32)])
    return c, T, P, N, o.camera_centre


def _light():
    return room_light(direction=LIGHT_DIR, radiance=(1.6, 1.5, 1.4), ambient=0.2)


def test_detector_flags_the_lamp_not_the_lit_surfaces():
    rng = np.random.default_rng(0)
    l = _light()
    o = room_observations(3000, l, "uniform", rng)
    lc, lp, ln = _lamp(rng)
    c = np.concatenate([o.colour, lc]).astype(np.float64)
    n = np.concatenate([o.normals, ln]).astype(np.float64)
    amax = np.full(3, 0.5)  # room_observations' uniform albedo is 0.5
    flag = em.brighter_than_diffuse(c, n, l, amax, ratio=2.0)
    assert not flag[: len(o.colour)].any()
    assert flag[len(o.colour):].mean() > 0.9


def test_group_and_emitter_direction():
    rng = np.random.default_rng(1)
    _, P, _ = _lamp(rng)
    far = P[:5] + 1.0  # a few stray samples elsewhere: too few for an emitter
    allp = np.concatenate([P, far]).astype(np.float64)
    groups = em.group(allp, 0.05, 8)
    assert len(groups) == 1 and len(groups[0]) == len(P)
    centre = np.array([0.0, -1.0, 3.0])
    e = em.emitter_from_samples(allp[groups[0]], centre, _light())
    d_true = (LAMP_CENTRE - centre) / np.linalg.norm(LAMP_CENTRE - centre)
    assert e.direction @ d_true > 0.99
    # a disc of the lamp's radius at 1.2 m: π r² / d², within a factor of 2 (a half sphere)
    omega = np.pi * LAMP_RADIUS**2 / 1.2**2
    assert 0.5 * omega < e.solid_angle < 2.0 * omega
    # radiance bounded by the band 1 the light shows from there: power Ω·E ≤ its band-1 power
    l1 = shm.basis(e.direction[None])[0, 1:4] @ _light()[1:4]
    assert np.allclose(e.colour * e.solid_angle * 3 / (4 * np.pi), np.maximum(l1, 0))
    # its SH carries band 3 only
    s = em.emitter_sh(e)
    assert np.all(s[:9] == 0) and np.abs(s[9:]).sum() > 0


def test_fit_excludes_the_lamp_and_adds_it():
    l = _light()
    rng = np.random.default_rng(2)
    # one albedo cluster: clipped rows then have a known albedo and would enter as lower bounds
    with_lamp = LightEstimator(LightConfig(albedo_clusters=1))
    without = LightEstimator(LightConfig(albedo_clusters=1))
    lamp_off = LightEstimator(LightConfig(albedo_clusters=1, emitters=False))
    for f in range(6):
        c, T, P, N, cc = _frame(rng, l, lamp=True)
        m = len(c) - 120
        e = with_lamp.update(f, c, T, P, N, cc)
        e0 = without.update(f, c[:m], T[:m], P[:m], N[:m], cc)
        eo = lamp_off.update(f, c, T, P, N, cc)
    assert len(e.emitters) == 1
    # every lamp row that is not grazing is flagged; none reaches the fit as a lower bound
    assert e.diagnostics["rejected"]["emitter"] >= 80
    assert e.diagnostics["censored"] == 0 and eo.diagnostics["censored"] >= 80
    d_true = (LAMP_CENTRE - np.median(P[:m], 0))
    assert e.emitters[0].direction @ (d_true / np.linalg.norm(d_true)) > 0.98
    # bands 0..2 (what diffuse surfaces see) nearly as if the lamp's pixels were not there (the
    # first frame, before there is a light to test against, still takes them as lower bounds)
    def rel(a, b):
        return np.linalg.norm(a[:9] - b[:9]) / np.linalg.norm(b[:9])

    assert rel(e.sh, e0.sh) < 0.02
    assert not np.allclose(e.sh[9:], e0.sh[9:])
    assert e.dominant_direction @ e0.dominant_direction > 0.999
    assert eo.emitters == []


def test_no_emitter_no_change():
    """A scene without an emitter gives the same light, bitwise, with detection on or off."""
    l = _light()
    a = LightEstimator(LightConfig())
    b = LightEstimator(LightConfig(emitters=False))
    for f in range(4):
        c, T, P, N, cc = _frame(np.random.default_rng(f), l, lamp=False)
        ea = a.update(f, c, T, P, N, cc)
        eb = b.update(f, c, T, P, N, cc)
        assert np.array_equal(ea.sh, eb.sh)
    assert ea.emitters == [] and ea.diagnostics["rejected"]["emitter"] == 0


def test_stray_bright_rows_stay_in_the_fit():
    """A few bright rows far apart (a depth edge's mixed colour, a glint) make no emitter: the
    light is bitwise the one with detection off, and nothing is rejected as an emitter."""
    l = _light()
    a = LightEstimator(LightConfig())
    b = LightEstimator(LightConfig(emitters=False))
    for f in range(4):
        c, T, P, N, cc = _frame(np.random.default_rng(10 + f), l, lamp=False)
        c = c.copy()
        c[::700] = 1.0  # 5 clipped rows spread over the room
        ea = a.update(f, c, T, P, N, cc)
        eb = b.update(f, c, T, P, N, cc)
        assert np.array_equal(ea.sh, eb.sh)
    assert ea.emitters == [] and ea.diagnostics["rejected"]["emitter"] == 0
