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
    mid = dirs[16, 32]  # centre column looks forward (+z), right quarter = +x
    assert mid[2] > 0.99 and dirs[16, 48][0] > 0.99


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
    # X = world x, Y = up = -y, Z = -forward = -z
    expect = np.array([[1, 0, 0], [-1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]])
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
    assert np.allclose(img, em.equirect(l, 64, 32), atol=EXR_ATOL)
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
