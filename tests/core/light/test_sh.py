import numpy as np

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
