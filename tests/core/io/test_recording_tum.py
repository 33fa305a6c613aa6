"""The TUM RGB-D reader (core/io/recordings/tum.py) on the shared data: pairing by timestamp and by
associations.txt (either column order), ground truth, the depth scale."""

from __future__ import annotations

import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.frames import Intrinsics
from core.io.recordings import (
    DEPTH_SATURATED,
    RecordingWarning,
    open_recording,
    pair_by_timestamp,
)
from tests.support.recordings import _tum_copy


def test_pair_by_timestamp_one_to_one(rng):
    ta = np.sort(rng.uniform(0, 10, 200))
    tb = np.sort(np.concatenate([ta[::2] + rng.uniform(-0.01, 0.01, 100), rng.uniform(0, 10, 40)]))
    pairs = pair_by_timestamp(ta, tb)
    a = [p[0] for p in pairs]
    b = [p[1] for p in pairs]
    assert len(set(a)) == len(a) and len(set(b)) == len(b)
    assert all(abs(ta[i] - tb[j]) <= 0.02 for i, j in pairs)
    assert len(pairs) >= 100  # every jittered partner is within 10 ms


def test_tum_real_room(shared_data):
    src = shared_data / "real_room_tum"
    with warnings.catch_warnings():
        warnings.simplefilter("error", RecordingWarning)
        rec = open_recording(src)
    assert rec.format == "tum" and len(rec) == 17 and not rec.has_poses and not rec.has_light
    assert rec.intrinsics == Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
    assert any("17 pairs; 1 colour and 1 depth images unpaired" in n for n in rec.notes)
    assert np.all(np.diff(rec.timestamps) > 0) and rec.timestamps[0] > 1.6e9  # UNIX seconds
    saw_saturated = False
    for f in rec:
        assert f.color.shape == (480, 640, 3) and f.color.dtype == np.uint8
        assert f.depth.dtype == np.float32 and np.all(np.isfinite(f.depth)) and np.all(f.depth >= 0)
        raw = cv2.imread(f.meta["depth_file"], cv2.IMREAD_UNCHANGED)
        assert raw.dtype == np.uint16
        if (raw == DEPTH_SATURATED).any():
            saw_saturated = True
            assert np.all(f.depth[raw == DEPTH_SATURATED] == 0)  # saturated -> invalid
        assert np.all(f.depth[raw == 0] == 0)
        ok = (raw > 0) & (raw != DEPTH_SATURATED)
        np.testing.assert_allclose(
            f.depth[ok & (f.depth > 0)], raw[ok & (f.depth > 0)] / 5000.0, rtol=1e-6
        )
        assert 0.3 < np.median(f.depth[f.depth > 0]) < 5.0  # plausible room distances
        # the frame's timestamp is the colour image's (file name is the timestamp in this set)
        assert f.timestamp == pytest.approx(float(Path(f.meta["color_file"]).stem), abs=1e-6)
    assert saw_saturated


def test_tum_nearest_pairing_and_groundtruth(shared_data, tmp_path):
    d = _tum_copy(shared_data, tmp_path / "tum", associations=False)
    rec = open_recording(d)
    # the same 17 pairs as associations.txt (identical timestamps) and the same two left over
    assert len(rec) == 17 and any("1 colour and 1 depth images unpaired" in n for n in rec.notes)
    ref = open_recording(shared_data / "real_room_tum")
    np.testing.assert_array_equal(rec.timestamps, ref.timestamps)
    # a ground truth at 100 Hz covering part of the frames
    t0, t1 = rec.timestamps[2], rec.timestamps[10]
    gt_t = np.arange(t0, t1, 0.01)
    lines = [f"{float(t)!r} {float(0.1 * (t - t0))!r} 0 0 0 0 0 1" for t in gt_t]
    (d / "groundtruth.txt").write_text("# ts tx ty tz qx qy qz qw\n" + "\n".join(lines) + "\n")
    rec = open_recording(d)
    assert rec.has_poses
    for i, f in enumerate(rec):
        if 2 <= i < 10:
            assert f.world_from_camera[0, 3] == pytest.approx(0.1 * (f.timestamp - t0), abs=1e-9)
        elif i > 11 or i < 2:
            assert f.world_from_camera is None


def test_tum_association_column_order(shared_data, tmp_path):
    d = _tum_copy(shared_data, tmp_path / "tum")
    rows = [ln.split() for ln in (d / "associations.txt").read_text().splitlines() if ln.strip()]
    # write rgb first (associate.py rgb.txt depth.txt order): the same frames come out
    (d / "associations.txt").write_text(
        "\n".join(f"{r[2]} {r[3]} {r[0]} {r[1]}" for r in rows) + "\n"
    )
    rec = open_recording(d)
    ref = open_recording(shared_data / "real_room_tum")
    assert [Path(f.meta["color_file"]).name for f in rec] == [
        Path(f.meta["color_file"]).name for f in ref
    ]


def test_tum_depth_scale_override_warns(shared_data):
    with pytest.warns(RecordingWarning, match=r"likely depth scale 1000 "):
        rec = open_recording(shared_data / "real_room_tum", depth_scale=10.0)
    assert rec.depth_scale == 10.0
