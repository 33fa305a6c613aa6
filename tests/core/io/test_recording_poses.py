"""TUM pose lines (core/io/recordings/poses.py): the pose <-> line round trip and ground-truth
poses at frame times."""

from __future__ import annotations

import numpy as np

from core.io.recordings import (
    pose_to_tum,
    poses_at,
    tum_to_poses,
)


def test_tum_pose_round_trip(rng):
    from scipy.spatial.transform import Rotation

    for _ in range(20):
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
        T[:3, 3] = rng.normal(size=3)
        np.testing.assert_allclose(tum_to_poses(np.array([pose_to_tum(T)]))[0], T, atol=1e-12)


def test_poses_at_interpolates_and_matches():
    from scipy.spatial.transform import Rotation

    t = np.arange(10) * 0.01  # 100 Hz ground truth
    T = np.tile(np.eye(4), (10, 1, 1))
    T[:, :3, 3] = np.stack([t, 2 * t, 0 * t], 1)
    T[:, :3, :3] = Rotation.from_rotvec(np.outer(t, [0, 0, 1.0])).as_matrix()
    out = poses_at(t, T, np.array([0.03, 0.035, 0.0905, 0.1, 0.2, -0.5]))
    np.testing.assert_array_equal(out[0], T[3])  # exact sample
    np.testing.assert_allclose(out[1][:3, 3], [0.035, 0.07, 0], atol=1e-12)  # interpolated
    np.testing.assert_allclose(
        out[1][:3, :3], Rotation.from_rotvec([0, 0, 0.035]).as_matrix(), atol=1e-12
    )
    np.testing.assert_array_equal(out[2], T[9])  # 0.5 ms beyond the end: nearest
    np.testing.assert_array_equal(out[3], T[9])  # 10 ms beyond: nearest within 20 ms
    assert out[4] is None and out[5] is None
