"""The Open3D/Redwood reader (core/io/recordings/redwood.py) on the shared data: rgbd.match or
sorted names, trajectory.log poses, the invented timestamps, the intrinsics file."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import pytest

from core.frames import FrameError, Intrinsics
from core.io.recordings import (
    RecordingWarning,
    open_recording,
    read_open3d_log,
)


def test_redwood_sample(shared_data):
    src = shared_data / "open3d_redwood_sample"
    with warnings.catch_warnings():
        warnings.simplefilter("error", RecordingWarning)
        rec = open_recording(src)
    assert rec.format == "redwood" and len(rec) == 5 and rec.has_poses
    assert rec.intrinsics == Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
    np.testing.assert_allclose(rec.timestamps, np.arange(5) / 30.0)
    assert any("i/30 s" in n for n in rec.notes)
    log = read_open3d_log(src / "trajectory.log")
    assert sorted(log) == [0, 1, 2, 3, 4]
    for f in rec:
        np.testing.assert_array_equal(f.world_from_camera, log[f.index])
        R = f.world_from_camera[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
        assert f.color.shape == (480, 640, 3)
        v = f.depth[f.depth > 0]
        assert v.size > 0.5 * f.depth.size and 0.5 < np.median(v) < 5.0
        assert Path(f.meta["color_file"]).name == f"{f.index:05d}.jpg"


def test_redwood_without_match_file(shared_data, tmp_path):
    src = shared_data / "open3d_redwood_sample"
    d = tmp_path / "rw"
    d.mkdir()
    for x in ("color", "depth"):
        os.symlink(src / x, d / x)
    with pytest.raises(FrameError, match=r"no intrinsics \(looked for camera_intrinsic.json"):
        open_recording(d)
    rec = open_recording(d, intrinsics=src / "camera_intrinsic.json")
    assert len(rec) == 5 and not rec.has_poses
    assert any("sorted file names" in n for n in rec.notes)
