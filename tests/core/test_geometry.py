"""core.geometry: the camera ray grid, rotation fast path against its reference, look_at, rigid
checks."""

from __future__ import annotations

import cv2
import numpy as np

from core.frames import Intrinsics
from core.geometry import camera_rays, is_rigid, look_at, rotate, rotate_reference, rotation_angle


def test_camera_rays_through_pixel_centres():
    intr = Intrinsics(262.5, 261.0, 160.0, 119.25, 320, 240)
    for dt in (np.float32, np.float64):
        d = camera_rays(intr, dt)
        assert d.shape == (240, 320, 3) and d.dtype == dt
        assert np.all(d[..., 2] == 1)
        # the principal point's column looks straight ahead; pixel (u, v) projects back to itself
        assert np.all(d[:, 160, 0] == 0)
        u = d[..., 0] * intr.fx + intr.cx
        v = d[..., 1] * intr.fy + intr.cy
        np.testing.assert_allclose(u, np.broadcast_to(np.arange(320), (240, 320)), atol=1e-3)
        np.testing.assert_allclose(v, np.broadcast_to(np.arange(240)[:, None], (240, 320)), atol=1e-3)
    np.testing.assert_allclose(camera_rays(intr), camera_rays(intr, np.float64), rtol=1e-6, atol=1e-7)


def test_rotate_fast_path_agrees_with_reference(rng):
    R = cv2.Rodrigues(np.array([0.3, -1.2, 0.7]))[0]
    for shape in ((480, 640, 3), (1000, 3), (3,), (2, 5, 7, 3)):
        for dt in (np.float32, np.float64):
            v = rng.normal(size=shape).astype(dt)
            got = rotate(v, R)
            assert got.shape == v.shape and got.dtype == dt
            np.testing.assert_allclose(got, v @ R.T.astype(dt), rtol=1e-5, atol=1e-5)
            np.testing.assert_allclose(got, rotate_reference(v, R), rtol=1e-5, atol=1e-5)
    v = rng.normal(size=(100, 3)).astype(np.float32)[::2]  # not contiguous
    np.testing.assert_allclose(rotate(v, R), v @ R.T.astype(np.float32), rtol=1e-5, atol=1e-5)
    assert rotate(np.zeros((0, 3), np.float32), R).shape == (0, 3)


def test_look_at_opencv_axes(rng):
    for _ in range(20):
        eye, target, up = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        T = look_at(eye, target, up)
        R = T[:3, :3]
        assert is_rigid(T)
        np.testing.assert_allclose(R[:, 2], (target - eye) / np.linalg.norm(target - eye), atol=1e-12)
        np.testing.assert_array_equal(T[:3, 3], eye)
        assert abs(R[:, 0] @ up) < 1e-9  # x level with respect to up
        assert R[:, 1] @ up < 0  # y (image down) points away from up
    # looking along up: x falls back to z x (1, 0, 0)
    T = look_at(np.zeros(3), np.array([0.0, 0.0, 2.0]), (0.0, 0.0, 1.0))
    assert is_rigid(T)
    np.testing.assert_allclose(T[:3, 0], [0.0, 1.0, 0.0], atol=1e-12)


def test_rigid_checks():
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.array([0.0, 0.0, 0.4]))[0]
    assert is_rigid(T)
    assert abs(rotation_angle(T[:3, :3]) - 0.4) < 1e-12
    assert rotation_angle(np.eye(3)) == 0.0
    assert not is_rigid(np.full((4, 4), 2.0))
    assert not is_rigid(np.eye(3))
    M = np.eye(4)
    M[0, 0] = -1  # a reflection
    assert not is_rigid(M)
    M = np.eye(4)
    M[1, 2] = np.nan
    assert not is_rigid(M)
