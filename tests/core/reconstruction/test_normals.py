"""core.reconstruction.normals: vertex-map normals against known planes and at a depth edge."""

import numpy as np

from core.frames import Intrinsics, backproject
from core.reconstruction.normals import normals_from_points, normals_from_points_reference


def _plane_points(intr, n, d, noise=0.0, rng=None):
    """Points of the plane n·x = d seen from the origin: (H, W, 3), depth along z."""
    u, v = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones(u.shape)], -1)
    t = d / (rays @ n)
    depth = (t * rays[..., 2]).astype(np.float32)
    if noise:
        depth = depth + rng.normal(0, noise, depth.shape).astype(np.float32)
    return backproject(depth, intr), depth > 0


def test_tilted_planes_give_their_normal(rng):
    intr = Intrinsics(200.0, 200.0, 79.5, 59.5, 160, 120)
    for n in ([0, 0, -1.0], [0.3, -0.5, -0.8], [-0.6, 0.2, -0.77]):
        n = np.array(n) / np.linalg.norm(n)
        P, valid = _plane_points(intr, -n, 1.5, noise=0.001, rng=rng)
        N, ok = normals_from_points(P, valid, np.zeros(3), step=3)
        dots = N[ok] @ n
        assert ok.mean() > 0.95
        assert np.median(dots) > 0.995  # facing the camera (n points towards the origin)


def test_no_straddling_at_a_depth_edge():
    intr = Intrinsics(200.0, 200.0, 79.5, 59.5, 160, 120)
    depth = np.full((120, 160), 2.0, np.float32)
    depth[:, 80:] = 1.0  # a fronto-parallel step: every valid normal is (0, 0, -1)
    P = backproject(depth, intr)
    N, ok = normals_from_points(P, depth > 0, np.zeros(3), step=2)
    assert ok[:, 70:90].mean() > 0.9
    assert np.all(N[ok] @ np.array([0, 0, -1.0]) > 0.999)


def test_invalid_input_is_defined():
    P = np.full((10, 12, 3), np.nan, np.float32)
    N, ok = normals_from_points(P, np.zeros((10, 12), bool), np.zeros(3))
    assert not ok.any() and np.all(N == 0)


def test_no_tilt_towards_the_camera_on_an_oblique_noisy_plane(rng):
    # a floor seen at a grazing angle (the view ray ~70 degrees off its normal) with 2 mm depth
    # noise: always taking the shorter one-sided difference tilted the mean normal 1.17 degrees
    # towards the camera here (the kernel), central differences 0.11
    intr = Intrinsics(262.5, 262.5, 159.5, 119.5, 320, 240)
    n = np.array([0.0, -0.94, -0.34])
    n /= np.linalg.norm(n)
    P, valid = _plane_points(intr, -n, 0.8, noise=0.002, rng=rng)
    valid &= (P[..., 2] > 0) & (P[..., 2] < 4.0)
    for fn in (normals_from_points, normals_from_points_reference):
        N, ok = fn(P, valid, np.zeros(3), step=3)
        m = N[ok].mean(0)
        tilt = np.degrees(np.arccos(np.clip(m @ n / np.linalg.norm(m), -1, 1)))
        assert ok[valid].mean() > 0.9 and tilt < 0.5, (fn.__name__, tilt)
