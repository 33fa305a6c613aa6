import numpy as np
import pytest

from core.directions import fibonacci_sphere
from core.light import sh


def test_orthonormal_by_quadrature():
    d = fibonacci_sphere(20000).astype(np.float64)
    Y = sh.basis(d)
    G = Y.T @ Y * (4 * np.pi / len(d))
    assert np.allclose(G, np.eye(16), atol=2e-3)


def test_basis_keeps_float32():
    d = fibonacci_sphere(10)
    assert sh.basis(d).dtype == np.float32


def test_dominant_direction_of_directional_light():
    for v in ([1, 0, 0], [0, -1, 0], [0.3, 0.4, -0.8]):
        v = np.array(v, float) / np.linalg.norm(v)
        l = sh.directional_light(v, (1.0, 0.5, 0.2))
        assert np.allclose(sh.dominant_direction(l), v, atol=1e-6)
        assert np.allclose(sh.dominant_radiance(l), (1.0, 0.5, 0.2), rtol=1e-5)


def test_rotation_preserves_values():
    rng = np.random.default_rng(0)
    l = rng.normal(size=(16, 3))
    a = 0.7
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    lr = sh.rotate(l, R)
    w = fibonacci_sphere(50).astype(np.float64)
    assert np.allclose(sh.evaluate(lr, w @ R.T), sh.evaluate(l, w), atol=1e-6)


def _delta_kernel(t, gamma):
    """The windowed 4-band SH of a unit directional light at angle gamma from it (Legendre series)."""
    from numpy.polynomial import legendre

    c = [(2 * k + 1) / (4 * np.pi) * np.exp(-t * k * (k + 1)) for k in range(4)]
    return legendre.legval(np.cos(gamma), c)


def _ringing_free(t):
    k = _delta_kernel(t, np.linspace(0, np.pi, 20001))
    return k.min() >= 0 and np.all(np.diff(k) <= 1e-15)


def test_ringing_free_t_is_the_smallest_by_bisection():
    lo, hi = 0.0, 1.0
    assert not _ringing_free(lo) and _ringing_free(hi)
    while hi - lo > 1e-5:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if _ringing_free(mid) else (mid, hi)
    assert sh.RINGING_FREE_T >= hi and sh.RINGING_FREE_T - hi < 1e-3
    assert not _ringing_free(sh.RINGING_FREE_T - 2e-3)


def test_windowed_directional_light_matches_kernel_and_keeps_band0():
    d = np.array([0.3, -0.8, 0.52])
    d /= np.linalg.norm(d)
    l = sh.directional_light(d, 1.0)
    lw = sh.windowed(l, sh.RINGING_FREE_T)
    dirs = fibonacci_sphere(500).astype(np.float64)
    vals = sh.evaluate(lw, dirs)[:, 0]
    assert np.allclose(vals, _delta_kernel(sh.RINGING_FREE_T, np.arccos(np.clip(dirs @ d, -1, 1))),
                       atol=1e-5)
    assert vals.min() >= 0
    assert np.allclose(lw[0], l[0]) and np.allclose(sh.windowed(l, 0.0), l)
    assert np.all(sh.heat_window(0.5, bands=3)[9:] == 0)
    with pytest.raises(ValueError):
        sh.heat_window(-1.0)
