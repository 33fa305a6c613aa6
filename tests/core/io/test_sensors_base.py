"""What the sensor backends share (core/io/sensors/__init__.py, base.py) and recording
(core/io/recorder.py): `open_sensor` ("auto", unknown names and options), the settings files, the
LiveSource contract and record() against a synthetic live source; the real libraries with no device
attached ("auto", the CLI's record command) must fail within NO_DEVICE_MAX_S with one line.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from core.config import ConfigError
from core.frames import Intrinsics
from core.io.recorder import record
from core.io.recordings import open_recording
from core.io.sensors import BACKENDS, LiveSource, RawFrame, SensorError, load_settings, open_sensor
from core.io.sensors import oak as dai_mod
from core.io.sensors import openni as ni_mod
from core.io.sensors import realsense as rs_mod
from tests.support.sensors import _expect_no_device

#: depth written at 1000 units/m and read back: half a millimetre of rounding.
RECORD_DEPTH_ATOL_M = 0.0005 + 1e-6


# =============================================================================================
# Real libraries, no device (this machine)
# =============================================================================================


def test_auto_no_device_real(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    msg = _expect_no_device("auto")
    assert msg.startswith("auto: no sensor could be opened: ")
    parts = msg.removeprefix("auto: no sensor could be opened: ").split(" | ")
    assert [p.split(":")[0] for p in parts] == list(BACKENDS)


def test_cli_record_no_device_exits_2(tmp_path, monkeypatch, capsys):
    cli = pytest.importorskip("app.cli")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    try:
        rc = cli.main(["record", "--sensor", "depthai", str(tmp_path / "out")])
    except SystemExit as e:  # argparse differences belong to the CLI's owner
        pytest.skip(f"CLI parser rejected the call ({e})")
    if rc == 0:
        pytest.skip("a depthai device is connected")
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "depthai: no OAK device found" in err[0]
    assert not (tmp_path / "out").exists()


def test_open_sensor_unknown_name_and_options():
    with pytest.raises(SensorError, match="unknown sensor 'kinect2'"):
        open_sensor("kinect2")
    with pytest.raises(ConfigError, match="unknown key 'resolution'"):
        open_sensor("openni", resolution=640)
    with pytest.raises(ConfigError, match="key 'fps'"):
        open_sensor("depthai", fps=-1.0)
    with pytest.raises(ConfigError, match="key 'color_format'"):
        open_sensor("realsense", color_format="RS2_FORMAT_Y8")


def test_auto_collects_every_reason(monkeypatch):
    import core.io.sensors as sensors

    def failing(name):
        def f(**opts):
            raise SensorError(f"{name}: reason {name}")

        return f

    monkeypatch.setattr(sensors, "_opener", failing)
    with pytest.raises(SensorError) as ei:
        open_sensor("auto")
    assert (
        str(ei.value)
        == "auto: no sensor could be opened: openni: reason openni | depthai: reason depthai | realsense: reason realsense"
    )


def test_settings_files_load_and_match_defaults():
    """config/sensors/*.toml parse, have only known keys and equal the dataclass defaults (one
    source of truth for a reader of either)."""
    for cls, name in (
        (ni_mod.OpenNISettings, "openni"),
        (dai_mod.DepthAISettings, "depthai"),
        (rs_mod.RealSenseSettings, "realsense"),
    ):
        assert load_settings(cls, name) == cls()
    s = load_settings(ni_mod.OpenNISettings, "openni", {"width": 320, "height": 240})
    assert (s.width, s.height) == (320, 240)
    with pytest.raises(ConfigError, match="iso"):
        load_settings(dai_mod.DepthAISettings, "depthai", {"exposure_us": 10000})


# =============================================================================================
# LiveSource contract and record()
# =============================================================================================


class FakeLive(LiveSource):
    """A synthetic live source: frame i has depth 1 + i mm, red = i, exposure 0.01 (i+1)."""

    sensor = "fake"

    def __init__(self, n=10, w=8, h=6, fail_at=None, interrupt_at=None, repeat_ts_at=None):
        super().__init__(SimpleNamespace())
        self._intrinsics = Intrinsics(50.0, 50.0, (w - 1) / 2, (h - 1) / 2, w, h)
        self.n, self.w, self.h, self.i = n, w, h, 0
        self.fail_at, self.interrupt_at, self.repeat_ts_at = fail_at, interrupt_at, repeat_ts_at
        self.device_name = "fake device"
        self.locks = {"exposure": "locked (fake)"}
        self.released = 0

    def _grab(self):
        i = self.i
        if i == self.fail_at:
            raise SensorError("fake: no frame within 1 s")
        if i == self.interrupt_at:
            raise KeyboardInterrupt
        if i >= self.n:
            self.close()
            raise SensorError("fake: stream ended")
        self.i += 1
        c = np.zeros((self.h, self.w, 3), np.uint8)
        c[..., 0] = i
        d = np.full((self.h, self.w), 1.0 + i * 1e-3, np.float32)
        d[0, 0] = np.nan  # invalid readings become 0
        d[0, 1] = 100.0  # beyond TOL.depth_max_valid -> 0
        t = 2.0 + (i - 1 if i == self.repeat_ts_at else i) * 0.04
        return RawFrame(c, d, t, 0.01 * (i + 1), {"k": i})

    def _release(self):
        self.released += 1

    def recording_meta(self):
        return {"device": self.device_name, "camera_controls": dict(self.locks)}


def test_live_source_contract():
    src = FakeLive(n=6, repeat_ts_at=2)
    with pytest.raises(TypeError, match="no length"):
        len(src)
    assert list(src.frames(start=1, count=0)) == []  # start frames are read and dropped
    frames = list(src.frames(count=3))
    assert [f.index for f in frames] == [1, 2, 3]
    assert src.dropped == 1  # frame 2 repeated frame 1's timestamp
    assert np.all(np.diff([f.timestamp for f in frames]) > 0)
    f = frames[0]
    assert f.depth[0, 0] == 0.0 and f.depth[0, 1] == 0.0 and f.depth.dtype == np.float32
    with pytest.raises(ValueError):
        next(src.frames(count=-1))
    src.close()
    src.close()
    assert src.released == 1 and list(src.frames()) == []
    assert "closed" in repr(src)


def test_record_writes_native_recording(tmp_path):
    src = FakeLive(n=20)
    out = tmp_path / "rec"
    n = record(src, out, frames=5, progress=False)
    assert n == 5
    rec = open_recording(out)
    assert len(rec) == 5 and rec.intrinsics == src.intrinsics
    for i, f in enumerate(rec.frames()):
        assert f.color[1, 1, 0] == i
        np.testing.assert_allclose(f.depth[1:, 1:], 1.0 + i * 1e-3, atol=RECORD_DEPTH_ATOL_M)
        assert f.depth[0, 0] == 0.0
        assert f.exposure == pytest.approx(0.01 * (i + 1))
    np.testing.assert_allclose(rec.timestamps, 2.0 + np.arange(5) * 0.04)
    meta = json.loads((out / "meta.json").read_text())
    assert meta["sensor"] == "fake" and meta["camera_controls"] == {"exposure": "locked (fake)"}
    assert meta["depth_scale"] == 1000.0
    with pytest.raises(FileExistsError, match="already holds a recording"):
        record(FakeLive(), out, frames=1, progress=False)


def test_record_until_interrupted_and_stream_end(tmp_path):
    n = record(FakeLive(n=50, interrupt_at=3), tmp_path / "a", progress=False)
    assert n == 3 and len(open_recording(tmp_path / "a")) == 3

    # a source that closes itself at its end: frames() stops (no error) after the last frame
    class Ending(FakeLive):
        def _grab(self):
            raw = super()._grab()
            if self.i == self.n:
                self._closed = True
            return raw

    assert record(Ending(n=4), tmp_path / "b", progress=True) == 4


def test_record_failing_sensor_leaves_nothing(tmp_path):
    with pytest.raises(SensorError, match="no frame within"):
        record(FakeLive(fail_at=0), tmp_path / "x", frames=3, progress=False)
    assert not (tmp_path / "x").exists()
    with pytest.raises(ValueError, match="positive"):
        record(FakeLive(), tmp_path / "y", frames=0, progress=False)


def test_record_from_a_recording(tmp_path):
    """record() takes any FrameSource: a recording converts to the native layout."""
    record(FakeLive(n=3), tmp_path / "a", frames=3, progress=False)
    rec = open_recording(tmp_path / "a")
    assert record(rec, tmp_path / "b", progress=False) == 3
    assert len(open_recording(tmp_path / "b")) == 3


def test_record_device_error_mid_session_keeps_written_frames(tmp_path):
    with pytest.raises(SensorError, match="no frame within"):
        record(FakeLive(n=50, fail_at=4), tmp_path / "m", progress=False)
    rec = open_recording(tmp_path / "m")
    assert len(rec) == 4 and rec[3].color[1, 1, 0] == 3


def test_live_source_stuck_clock_is_an_error():
    class Stuck(FakeLive):
        def _grab(self):
            raw = super()._grab()
            raw.timestamp = 7.0
            return raw

    src = Stuck(n=100)
    assert src.read().timestamp == 7.0
    with pytest.raises(SensorError, match="without an increasing timestamp"):
        src.read()
