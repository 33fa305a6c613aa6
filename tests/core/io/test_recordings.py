"""Recordings: native writer/reader round trip, crash safety (killed writer), and every kind of bad
input (the reader the layouts share, on native recordings). TUM, Redwood and
pose lines: tests/core/io/test_recording_tum.py, test_recording_redwood.py, test_recording_poses.py."""

from __future__ import annotations

import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.frames import FrameError, Intrinsics, RGBDFrame
from core.io.recordings import (
    DEPTH_SATURATED,
    FrameSource,
    RecordingWarning,
    RecordingWriter,
    decode_depth,
    detect_format,
    open_recording,
)
from core.light.sh import directional_light
from tests.conftest import ROOT
from tests.support.recordings import _tum_copy

W, H = 32, 24
K = Intrinsics(30.0, 30.0, (W - 1) / 2, (H - 1) / 2, W, H)


def _pose(i: int) -> np.ndarray:
    """A rigid world_from_camera that changes with i."""
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.01 * i, 0.2, -0.05 * i]).as_matrix()
    T[:3, 3] = [0.1 * i, -0.02 * i, 0.5]
    return T


def _frame(i: int, rng: np.random.Generator, w: int = W, h: int = H) -> RGBDFrame:
    intr = K if (w, h) == (W, H) else Intrinsics(30.0, 30.0, (w - 1) / 2, (h - 1) / 2, w, h)
    color = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 4.0, (h, w)).astype(np.float32)
    depth[0, :4] = 0.0  # some invalid pixels
    return RGBDFrame(
        color,
        depth,
        10.0 + i / 30.0,
        intr,
        i,
        _pose(i),
        directional_light([0, -1, 0], [1, 1, 1]) * (i + 1),
        1.0 + 0.1 * i,
    )


def _write(path: Path, n: int, rng, **kw) -> list[RGBDFrame]:
    frames = [_frame(i, rng) for i in range(n)]
    with RecordingWriter(path, K, sensor="test", **kw) as w:
        for f in frames:
            w.write(f)
    return frames


@pytest.fixture
def native(tmp_path, rng):
    """A 6-frame native recording and the frames written into it."""
    p = tmp_path / "rec"
    return p, _write(p, 6, rng, meta={"sequence": "unit"})


# ---------------------------------------------------------------------------------------------
# native round trip
# ---------------------------------------------------------------------------------------------


def test_native_round_trip(native):
    path, frames = native
    rec = open_recording(path)
    assert isinstance(rec, FrameSource)
    assert rec.format == "native" and len(rec) == 6 and rec.has_poses and rec.has_light
    assert rec.intrinsics == K
    np.testing.assert_array_equal(rec.timestamps, [f.timestamp for f in frames])  # repr: exact
    meta = json.loads((path / "meta.json").read_text())
    assert meta["depth_scale"] == 1000.0 and meta["sensor"] == "test" and meta["sequence"] == "unit"
    assert "frames" not in meta and "frame_count" not in meta  # the index is the truth
    for f, g in zip(frames, rec, strict=True):
        np.testing.assert_array_equal(g.color, f.color)
        assert g.depth.dtype == np.float32 and g.depth.shape == (H, W)
        # uint16 millimetres: quantisation error at most half a unit
        np.testing.assert_allclose(g.depth, f.depth, atol=0.5 / 1000 + 1e-6)
        assert np.all(g.depth[0, :4] == 0)
        np.testing.assert_allclose(g.world_from_camera, f.world_from_camera, atol=1e-12)
        np.testing.assert_array_equal(g.light, f.light)
        assert g.exposure == pytest.approx(f.exposure, abs=0)
        assert g.index == f.index and g.timestamp == f.timestamp


def test_writer_refuses_bad_frames(tmp_path, rng):
    with RecordingWriter(tmp_path / "r", K) as w:
        w.write(_frame(0, rng))
        with pytest.raises(FrameError, match="does not increase"):
            w.write(_frame(0, rng))
        with pytest.raises(FrameError, match="colour must be"):
            w.write(_frame(1, rng, w=16, h=12))
    with pytest.raises(FileExistsError):
        RecordingWriter(tmp_path / "r", K)
    with pytest.raises(FrameError, match="focal"):
        RecordingWriter(tmp_path / "s", Intrinsics(0.0, 1.0, 1.0, 1.0, 4, 4))
    with pytest.raises(ValueError, match="reserved"):
        RecordingWriter(tmp_path / "t", K, meta={"intrinsics": 1})


def test_writer_depth_out_of_range_stored_invalid(tmp_path, rng):
    f = _frame(0, rng)
    f.depth[5, 5] = 70.0  # 70 m * 1000 does not fit uint16
    with RecordingWriter(tmp_path / "r", K) as w:
        w.write(f)
        assert w.clipped == 1
    raw = cv2.imread(str(tmp_path / "r" / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw[5, 5] == 0


def test_frames_range_loop_and_realtime(native):
    path, _ = native
    rec = open_recording(path)
    assert [f.index for f in rec.frames(start=2, count=3)] == [2, 3, 4]
    assert [f.index for f in rec.frames(start=4)] == [4, 5]
    assert [f.index for f in rec.frames(start=5, count=10)] == [5]
    assert [f.index for f in itertools.islice(rec.frames(start=1, count=2, loop=True), 5)] == [
        1,
        2,
        1,
        2,
        1,
    ]
    assert rec[-1].index == 5
    with pytest.raises(IndexError):
        rec[6]
    with pytest.raises(IndexError):
        list(rec.frames(start=6))
    # realtime: 4 frames 1/30 s apart take >= 0.1 s; unpaced is not slowed down by the schedule
    t0 = time.monotonic()
    n = sum(1 for _ in rec.frames(count=4, realtime=True))
    dt = time.monotonic() - t0
    assert n == 4 and dt >= 3 / 30 - 0.005


def test_partial_last_index_line_ignored(native):
    path, frames = native
    with open(path / "frames.txt", "a") as f:
        f.write("6 10.2")  # writer killed mid-line; the images do not even exist
    rec = open_recording(path)
    assert len(rec) == 6


_WRITER = r"""
import sys, numpy as np
from core.frames import Intrinsics, RGBDFrame
from core.io.recordings import RecordingWriter
from core.light.sh import directional_light
K = Intrinsics(100.0, 100.0, 79.5, 59.5, 160, 120)
w = RecordingWriter(sys.argv[1], K, sensor="crash-test")
for i in range(100000):
    c = np.zeros((120, 160, 3), np.uint8); c[..., 0] = i % 256; c[..., 1] = np.arange(160) % 256
    d = np.full((120, 160), 0.5 + 0.001 * (i % 1000), np.float32)
    T = np.eye(4); T[0, 3] = float(i)
    w.write(RGBDFrame(c, d, i * 0.01, K, i, T, directional_light([0, 0, 1], [1, 1, 1]) * (i + 1)))
"""


@pytest.mark.slow
@pytest.mark.parametrize("kill_after", [3, 11, 26])
def test_killed_writer_leaves_readable_recording(tmp_path, kill_after):
    """SIGKILL a writer mid-loop; every indexed frame must be whole and match what was written."""
    out = tmp_path / "crash"
    proc = subprocess.Popen(
        [sys.executable, "-c", _WRITER, str(out)],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    idx = out / "frames.txt"
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline:
            if idx.is_file() and idx.read_bytes().count(b"\n") >= kill_after:
                break
            if proc.poll() is not None:
                pytest.fail(f"writer exited early: {proc.stderr.read().decode()[-2000:]}")
            time.sleep(0.002)
        else:
            pytest.fail("writer too slow")
        # land the kill at a pseudo-random phase within a frame write
        time.sleep((kill_after % 7) * 0.0011)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    rec = open_recording(out)
    assert len(rec) >= kill_after
    for f in rec:
        i = f.index
        assert np.all(f.color[..., 0] == i % 256)
        np.testing.assert_array_equal(f.color[0, :, 1], np.arange(160) % 256)
        np.testing.assert_allclose(f.depth, 0.5 + 0.001 * (i % 1000), atol=0.5e-3 + 1e-6)
        assert f.timestamp == pytest.approx(i * 0.01, abs=1e-12)
        assert f.world_from_camera[0, 3] == i
        assert f.light is not None and f.light[0, 0] > 0
    assert [f.index for f in rec] == list(range(len(rec)))


# ---------------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------------


def test_corrupt_image_names_file_and_frame(native):
    path, _ = native
    bad = path / "color" / "000002.png"
    data = bad.read_bytes()
    bad.write_bytes(data[: len(data) // 3])
    rec = open_recording(path)
    rec[1]  # others fine
    with pytest.raises(FrameError, match=r"frame 2.*color/000002\.png"):
        rec[2]
    (path / "depth" / "000003.png").write_bytes(b"not a png at all")
    with pytest.raises(FrameError, match=r"frame 3.*depth/000003\.png"):
        rec[3]


def test_corrupt_first_frame_still_opens(native):
    """The depth-scale check reads frame 0 at open; a corrupt frame 0 is reported when read."""
    path, _ = native
    (path / "depth" / "000000.png").write_bytes(b"\x89PNG broken")
    rec = open_recording(path)
    assert rec[1].index == 1
    with pytest.raises(FrameError, match=r"frame 0.*depth/000000\.png"):
        rec[0]


def test_missing_files_skipped_with_one_counting_warning(native):
    path, _ = native
    (path / "depth" / "000001.png").unlink()
    (path / "color" / "000004.png").unlink()
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        rec = open_recording(path)
    msgs = [str(x.message) for x in w if issubclass(x.category, RecordingWarning)]
    assert len(msgs) == 1 and "2 listed frame" in msgs[0]
    assert [f.index for f in rec] == [0, 2, 3, 5]
    assert rec.skipped == 2


def test_all_frames_missing_is_an_error(native):
    path, _ = native
    shutil.rmtree(path / "color")
    with pytest.warns(RecordingWarning), pytest.raises(FrameError, match="no frames"):
        open_recording(path)


def test_colour_and_depth_sizes_differ(native):
    path, _ = native
    cv2.imwrite(str(path / "depth" / "000002.png"), np.full((H // 2, W // 2), 1000, np.uint16))
    rec = open_recording(path)
    with pytest.raises(FrameError, match=r"frame 2: colour .* is 32x24 but depth .* is 16x12"):
        rec[2]


def test_image_size_differs_from_intrinsics(native):
    path, _ = native
    big = Intrinsics(30.0, 30.0, 31.5, 23.5, 64, 48)
    rec = open_recording(path, intrinsics=big)
    with pytest.raises(FrameError, match="intrinsics .* are for 64x48"):
        rec[0]


@pytest.mark.parametrize(
    "matrix, size, msg",
    [
        ([0.0, 0, 0, 0, 30.0, 0, 15.5, 11.5, 1], (32, 24), "focal"),
        ([-5.0, 0, 0, 0, 30.0, 0, 15.5, 11.5, 1], (32, 24), "focal"),
        ([30.0, 0, 0, 0, 30.0, 0, 80.0, 11.5, 1], (32, 24), "principal point"),
        ([30.0, 0, 0, 0, 30.0, 0, 15.5, -3.0, 1], (32, 24), "principal point"),
        ([30.0, 0, 0, 0, float("nan"), 0, 15.5, 11.5, 1], (32, 24), "NaN"),
    ],
)
def test_absurd_intrinsics(native, tmp_path, matrix, size, msg):
    path, _ = native
    # in meta.json
    meta = json.loads((path / "meta.json").read_text())
    meta["intrinsics"] = {"width": size[0], "height": size[1], "intrinsic_matrix": matrix}
    (path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(FrameError, match=f"meta.json.*{msg}"):
        open_recording(path)
    # as an --intrinsics FILE override
    f = tmp_path / "k.json"
    f.write_text(json.dumps(meta["intrinsics"]))
    with pytest.raises(FrameError, match=f"k.json.*{msg}"):
        open_recording(path, intrinsics=f)


def test_intrinsics_missing(native, tmp_path, shared_data):
    path, _ = native
    meta = json.loads((path / "meta.json").read_text())
    del meta["intrinsics"]
    (path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(FrameError, match="no 'intrinsics'"):
        open_recording(path)
    assert open_recording(path, intrinsics=K).intrinsics == K  # the override fixes it
    tum = _tum_copy(shared_data, tmp_path / "tum", intrinsics=False)
    with pytest.raises(
        FrameError, match=r"no intrinsics \(looked for intrinsics.json, camera_intrinsic.json\)"
    ):
        open_recording(tum)
    kf = tmp_path / "k.json"
    Path(kf).write_text(
        json.dumps(Intrinsics(520.0, 521.0, 320.0, 240.0, 640, 480).to_open3d_json())
    )
    assert open_recording(tum, intrinsics=kf).intrinsics.fx == 520.0


def test_intrinsics_file_not_json(native, tmp_path):
    path, _ = native
    f = tmp_path / "k.json"
    f.write_text("{nope")
    with pytest.raises(FrameError, match="k.json: not valid JSON"):
        open_recording(path, intrinsics=f)
    with pytest.raises(FrameError, match="not found"):
        open_recording(path, intrinsics=tmp_path / "absent.json")


@pytest.mark.parametrize("scale, likely", [(1.0, "1000"), (1e6, "1000"), (50.0, "1000")])
def test_implausible_depth_scale_warns_with_likely_scale(native, scale, likely):
    path, _ = native  # written at 1000 units per metre, median ~2 m
    with pytest.warns(RecordingWarning, match=rf"median depth .* likely depth scale {likely} "):
        rec = open_recording(path, depth_scale=scale)
    assert rec.depth_scale == scale  # warned, not silently changed
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        open_recording(path, depth_scale=1000)
        open_recording(path)


def test_depth_scale_names_5000_for_tum_like_data(native):
    path, _ = native
    # rewrite frame 0 depth as 5000 units per metre, median ~0.4 m at 1000 is plausible -> no
    # warning; at 0.1 m true depth * 5000 = 500 units: 1000 gives 0.5 m (plausible), fine.
    # Units that only 5000 explains: true 15 m * 5000 = 75000 does not fit; use 10000-unit data:
    raw = np.full((H, W), 60000, np.uint16)  # 6 m at 10000, 12 m at 5000, 60 m at 1000
    cv2.imwrite(str(path / "depth" / "000000.png"), raw)
    with pytest.warns(
        RecordingWarning, match=r"60 m .* likely depth scale 5000 \(median 12.00 m\)"
    ):
        open_recording(path)


def test_bad_depth_scale_value(native):
    path, _ = native
    for s in (0.0, -1.0, float("nan")):
        with pytest.raises(FrameError, match="depth scale must be a positive number"):
            open_recording(path, depth_scale=s)


def test_decode_depth_invalid_values():
    raw = np.array([[0, 1000, DEPTH_SATURATED, 30], [25000, 2000, 1, 5000]], np.uint16)
    d = decode_depth(raw, 1000.0)
    assert d.dtype == np.float32
    # 0 invalid, 65535 saturated -> invalid, 0.03 m < 5 cm -> invalid, 25 m > 20 m -> invalid
    np.testing.assert_array_equal(d, [[0, 1.0, 0, 0], [0, 2.0, 0, 5.0]])
    f = np.array([[np.nan, np.inf, -np.inf, -1.0, 0.0, 1.5]], np.float32)
    np.testing.assert_array_equal(decode_depth(f, 1.0), [[0, 0, 0, 0, 0, 1.5]])


def test_float_depth_files_npy_and_exr(native):
    import OpenEXR

    path, frames = native
    bad = np.full((H, W), 1.25, np.float32)
    bad[0, 0], bad[0, 1], bad[0, 2], bad[0, 3] = np.nan, np.inf, -2.0, -np.inf
    (path / "depth" / "000001.png").unlink()
    np.save(path / "depth" / "000001.npy", bad)
    (path / "depth" / "000002.png").unlink()
    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(hdr, {"Z": bad}) as f:
        f.write(str(path / "depth" / "000002.exr"))
    rec = open_recording(path)
    for i in (1, 2):
        d = rec[i].depth
        assert d.dtype == np.float32 and np.all(np.isfinite(d)) and np.all(d >= 0)
        np.testing.assert_array_equal(d[0, :4], 0)
        np.testing.assert_array_equal(d[1:], 1.25)  # float files are metres: no depth scale
    (path / "depth" / "000002.exr").write_bytes(b"garbage")
    with pytest.raises(FrameError, match=r"frame 2.*000002\.exr"):
        rec[2]


def test_empty_missing_and_unknown_folders(tmp_path):
    e = tmp_path / "empty"
    e.mkdir()
    for p, msg in [
        (e, "empty folder: looked for meta.json"),
        (tmp_path / "nope", "does not exist"),
    ]:
        with pytest.raises(FrameError, match=msg) as ei:
            open_recording(p)
        assert "\n" not in str(ei.value) and str(p) in str(ei.value)
    (e / "notes.txt").write_text("hi")
    with pytest.raises(FrameError, match="no known layout: looked for .*TUM.*Redwood"):
        detect_format(e)
    with pytest.raises(FrameError, match="is a file"):
        open_recording(e / "notes.txt")


def test_native_without_frames(tmp_path):
    RecordingWriter(tmp_path / "r", K).close()
    with pytest.raises(FrameError, match="no frames listed"):
        open_recording(tmp_path / "r")
    (tmp_path / "r" / "frames.txt").unlink()
    with pytest.raises(FrameError, match="without frames.txt"):
        open_recording(tmp_path / "r")


def test_timestamps_not_increasing_warn_naming_line(native):
    path, _ = native
    lines = (path / "frames.txt").read_text().splitlines()
    i, t = lines[3].split()[:2]
    lines[3] = f"{i} 5.0"  # backwards
    (path / "frames.txt").write_text("\n".join(lines) + "\n")
    with pytest.warns(RecordingWarning, match=r"frames.txt:4: timestamp 5.0 does not increase"):
        rec = open_recording(path)
    assert [f.index for f in rec] == list(range(6))  # kept in file order
    t0 = time.monotonic()
    assert len(list(rec.frames(count=5, realtime=True))) == 5  # the backward step: no delay
    assert time.monotonic() - t0 < 2.0


def test_malformed_index_lines(native):
    path, _ = native
    txt = (path / "frames.txt").read_text()
    (path / "frames.txt").write_text(txt + "seven 1.0\n")
    with pytest.raises(FrameError, match=r"frames.txt:7: expected 'index timestamp"):
        open_recording(path)
    (path / "frames.txt").write_text(txt + "2 99.0\n")
    with pytest.raises(FrameError, match="listed twice"):
        open_recording(path)


def test_light_json_bad(native):
    path, _ = native
    (path / "light.json").write_text('{"frames": {"0": [[1, 2, 3]]}}')
    with pytest.raises(FrameError, match=r"light.json: frame 0: expected 16"):
        open_recording(path)


def test_native_gravity_per_frame_round_trip(tmp_path, rng):
    """Frames with the sensor's gravity (camera axes, m/s^2) come back with it exactly
    (gravity.txt, written before each frame's index line); frames without stay None; a recording
    without any has no gravity.txt."""
    p = tmp_path / "imu"
    frames = [_frame(i, rng).with_(gravity=np.array([0.1 * i, 9.81, -0.3]) if i != 2 else None)
              for i in range(4)]
    with RecordingWriter(p, K, sensor="test") as w:
        for f in frames:
            w.write(f)
    lines = (p / "gravity.txt").read_text().splitlines()
    assert lines[0].startswith("#") and len(lines) == 4  # the comment and three frames
    got = list(open_recording(p))
    for f, g in zip(frames, got, strict=True):
        if f.gravity is None:
            assert g.gravity is None
        else:
            np.testing.assert_array_equal(g.gravity, f.gravity)
    q = tmp_path / "no_imu"
    _write(q, 2, rng)
    assert not (q / "gravity.txt").exists() and all(f.gravity is None for f in open_recording(q))


def test_native_gravity_bad_line_and_bad_frame_value(tmp_path, rng):
    p = tmp_path / "imu"
    _write(p, 2, rng)
    (p / "gravity.txt").write_text("0 0.0 9.8 0.0\n1 0.0 nan 0.0\n")
    with pytest.raises(FrameError, match=r"gravity.txt:2: expected 'index gx gy gz'"):
        open_recording(p)
    with pytest.raises(FrameError, match="frame 0: gravity must be a finite non-zero"):
        _frame(0, rng).with_(gravity=np.zeros(3))
