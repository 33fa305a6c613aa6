"""Environment maps: axis conventions, cube faces, EXR/PNG output, the error metric."""

from __future__ import annotations

import numpy as np
import pytest

from core.directions import fibonacci_sphere
from core.light import envmap as em
from core.light import sh as shm

#: float32 EXR round trip is exact.
EXR_ATOL = 0.0


def _peak_dir(img, dirs):
    lum = img @ shm.LUMINANCE.astype(np.float32)
    return dirs.reshape(-1, 3)[np.argmax(lum.reshape(-1))]


@pytest.mark.parametrize(
    "d", [(0, -1, 0), (1, 0, 0), (0, 0, 1), (-0.3, -0.5, 0.81), (0.6, 0.7, -0.4)]
)
def test_equirect_peak_at_light_direction(d):
    d = np.asarray(d, float) / np.linalg.norm(d)
    l = shm.directional_light(d, 1.0)
    img = em.equirect(l, 128, 64)
    assert img.shape == (64, 128, 3) and img.dtype == np.float32
    dirs = em.equirect_directions(128, 64)
    assert _peak_dir(img, dirs) @ d > 0.99


def test_equirect_layout_default_up():
    dirs = em.equirect_directions(64, 32)
    assert np.allclose(np.linalg.norm(dirs, axis=-1), 1, atol=1e-6)
    assert dirs[0, :, 1].max() < -0.99  # top row looks up = -y of the world
    assert dirs[-1, :, 1].min() > 0.99  # bottom row: down
    # the engines' layout: centre column = right (+x), column W/4 = forward (+z), 3W/4 = back
    assert dirs[16, 32][0] > 0.99 and dirs[16, 16][2] > 0.99 and dirs[16, 48][2] < -0.99
    uv = em.equirect_uv(dirs)
    assert np.allclose(uv[..., 0] * 64 - 0.5, np.arange(64)[None, :], atol=1e-4)
    assert np.allclose(uv[..., 1] * 32 - 0.5, np.arange(32)[:, None], atol=1e-4)


def test_floor_normal_up():
    up = np.array([0.0, -0.8, 0.6])
    dirs = em.equirect_directions(64, 32, up=up / np.linalg.norm(up))
    assert dirs[0, 0] @ (up / np.linalg.norm(up)) > 0.99
    with pytest.raises(ValueError):
        em.equirect_directions(64, 32, up=np.zeros(3))


def test_cube_faces_orientation():
    dirs = em.cube_directions(16)
    assert dirs.shape == (6, 16, 16, 3)
    c = dirs[:, 7:9, 7:9].mean(axis=(1, 2))
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    # three.js CubeTexture: X = -right = -x, Y = up = -y, Z = -forward = -z
    expect = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]])
    assert np.allclose(c, expect, atol=1e-6)
    # top rows of the side faces look up (OpenGL: t = 0 row is +Y for the side faces)
    for f in (0, 1, 4, 5):
        assert dirs[f, 0, 8, 1] < dirs[f, -1, 8, 1]
    # faces tile the sphere: the mean direction over all texels vanishes
    assert np.linalg.norm(dirs.reshape(-1, 3).mean(0)) < 1e-6


def test_cube_and_equirect_agree_with_sh(rng):
    l = rng.standard_normal((16, 3))
    cube = em.cube_map(l, 8)
    ref = shm.evaluate(l, em.cube_directions(8).astype(np.float64))
    assert np.allclose(cube, ref, rtol=1e-5, atol=1e-5)
    assert em.cube_strip(cube).shape == (8, 48, 3)


def test_exr_png_round_trip(tmp_path, rng):
    l = shm.directional_light(np.array([0.3, -0.8, 0.5]), np.array([2.0, 1.5, 1.0]))
    l[0] += 1.0
    paths = em.save_envmaps(l, tmp_path, width=64, cube_size=16)
    for p in paths.values():
        assert p.exists() and p.stat().st_size > 0
    img = em.read_exr(paths["equirect_exr"])
    assert np.allclose(img, em.radiance_equirect(l, 64, 32), atol=EXR_ATOL)
    import cv2

    png = cv2.imread(str(paths["cube_png"]))
    assert png.shape == (16, 96, 3) and png.dtype == np.uint8
    with pytest.raises(ValueError):
        em.write_exr(tmp_path / "x.exr", np.zeros((4, 4)))


def test_env_error_metric(rng):
    l = rng.standard_normal((16, 3))
    l[0] = 5.0
    a = em.equirect(l, 32, 16)
    assert em.env_error(a, a) == 0.0
    assert em.env_error(3.0 * a, a) < 1e-6  # scale-free (unit mean)
    b = em.equirect(shm.directional_light(np.array([0, -1.0, 0]), 1.0) + np.eye(16, 3) * 4, 32, 16)
    e = em.env_error(a, b)
    assert e > 0 and abs(e - em.env_error(b, a)) < 1e-12
    assert em.env_error(np.zeros_like(a), np.zeros_like(a)) == 0.0
    assert np.isnan(em.env_error(np.zeros_like(a), a))
    with pytest.raises(ValueError):
        em.env_error(a, a[:5])


def test_tonemap_handles_negative_and_nonfinite():
    img = np.array([[[-1.0, 0.5, np.nan], [np.inf, 2.0, 0.1]]], dtype=np.float32)
    out = em.tonemap(img)
    assert out.dtype == np.uint8 and out.shape == img.shape
    assert fibonacci_sphere(4).shape == (4, 3)


def _ringing_light(rng):
    """A light like the demo's: a bright ambient term plus strong bands 2-3, whose plain SH map goes
    negative (the estimate is a least-squares fit, not the projection of a positive radiance)."""
    l = 0.6 * rng.standard_normal((16, 3))
    l[0] = 1.2
    l[9:] *= 2.0
    return l


def test_radiance_maps_are_non_negative_and_keep_the_mean(rng):
    l = _ringing_light(rng)
    raw = em.equirect(l, 128, 64)
    assert em.negative_fraction(raw) > 0.05  # the plain map rings below zero
    lw, t = em.radiance_sh(l)
    assert t > shm.RINGING_FREE_T  # this one needs more than the kernel's minimum
    dense = shm.evaluate(lw, fibonacci_sphere(40000).astype(np.float64))
    assert dense.min() >= -1e-4 * dense.max()  # non-negative between the checked directions too
    assert np.allclose(lw[0], l[0])  # band 0: the mean radiance stays exact
    eq = em.radiance_equirect(l, 128, 64)
    cube = em.radiance_cube_map(l, 16)
    assert eq.min() >= 0 and cube.min() >= 0 and em.negative_fraction(eq) == 0
    w = np.sin(np.pi * (np.arange(64) + 0.5) / 64)[:, None, None]
    mean = (eq * w).sum((0, 1)) / (w.sum() * 128)
    assert np.allclose(mean, l[0] * 0.282095, rtol=2e-3)
    # smallest t: a little less and some direction is negative
    assert shm.evaluate(shm.windowed(l, t - 2e-3), fibonacci_sphere(4096)).min() < 0


def test_radiance_map_of_a_directional_light_is_ringing_free():
    d = np.array([0.0, -0.6, 0.8])
    l = shm.directional_light(d, 3.0)
    l[0] += 0.5
    lw, t = em.radiance_sh(l)
    assert t == shm.RINGING_FREE_T
    dirs = em.equirect_directions(256, 128).reshape(-1, 3).astype(np.float64)
    v = shm.evaluate(lw, dirs)[:, 0]
    ang = np.arccos(np.clip(dirs @ d, -1, 1))
    order = np.argsort(ang)
    assert np.all(np.diff(v[order]) <= 1e-6)  # falls monotonically away from the light: no rebound
    raw = shm.evaluate(l, dirs)[:, 0][order]
    assert np.any(np.diff(raw) > 1e-3)  # the plain SH rebounds behind the light


def test_negative_band0_is_clipped():
    l = np.zeros((16, 3))
    l[0] = [1.0, -0.5, 1.0]
    lw, t = em.radiance_sh(l)
    assert t == 20.0
    assert em.radiance_equirect(l, 16, 8)[..., 1].max() == 0
