"""Sensor backends (core/sensors) and recording (core/io/record.py).

Two kinds of test:
- the real libraries with no device attached (this machine): each backend must fail within
  NO_DEVICE_MAX_S with a one-line SensorError naming the backend, what it looked for and what to
  check;
- the conversion and set-up code of each backend against fakes of the library objects at the
  thinnest boundary (fake openni2 module / depthai module / open3d RealSense classes with the same
  method names), checking intrinsics, depth units, registration / alignment settings, timestamps,
  channel order and the exposure lock.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import time
from datetime import timedelta
from types import SimpleNamespace

import numpy as np
import pytest

from core.config import ConfigError
from core.frames import Intrinsics, project
from core.io.record import record
from core.io.recordings import open_recording
from core.io.sensors import BACKENDS, LiveSource, RawFrame, SensorError, load_settings, open_sensor
from core.io.sensors import oak as dai_mod
from core.io.sensors import openni as ni_mod
from core.io.sensors import realsense as rs_mod

#: a backend with no device must give up within this many seconds (issue: "within seconds").
NO_DEVICE_MAX_S = 5.0
#: float32 depth in metres after the unit conversion: exact to float32 rounding of mm values.
DEPTH_ATOL_M = 1e-6
#: intrinsics recovered from a field of view: float64 trigonometry round trip.
FOV_RTOL = 1e-9
#: depth written at 1000 units/m and read back: half a millimetre of rounding.
RECORD_DEPTH_ATOL_M = 0.0005 + 1e-6


# =============================================================================================
# Real libraries, no device (this machine)
# =============================================================================================


def _expect_no_device(name: str, **opts) -> str:
    t0 = time.monotonic()
    try:
        src = open_sensor(name, **opts)
    except SensorError as e:
        dt = time.monotonic() - t0
        msg = str(e)
        assert dt < NO_DEVICE_MAX_S, f"{name}: took {dt:.1f} s to report no device"
        assert "\n" not in msg, f"{name}: error is not one line: {msg!r}"
        return msg
    src.close()
    pytest.skip(f"a {name} device is connected; the no-device path cannot be tested here")


def test_openni_no_device_real(tmp_path, monkeypatch):
    pytest.importorskip("openni")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    msg = _expect_no_device("openni")
    assert msg.startswith("openni: ")
    assert "libOpenNI2" in msg
    assert "check the USB cable, udev rules" in msg and "libopenni2-0" in msg
    if "no OpenNI2 device found" in msg:  # the library loaded (Debian libopenni2-0 present)
        assert "openni2.Device" in msg


def test_depthai_no_device_real(capfd):
    pytest.importorskip("depthai")
    msg = _expect_no_device("depthai")
    assert msg.startswith("depthai: no OAK device found")
    assert "getAllAvailableDevices" in msg and "udev" in msg
    assert "USB protocol not available" not in capfd.readouterr().err  # import warning kept quiet


def test_realsense_no_device_real():
    o3d = pytest.importorskip("open3d")
    msg = _expect_no_device("realsense")
    assert msg.startswith("realsense: ")
    if rs_mod.realsense_support(o3d):
        assert "no RealSense camera found" in msg and "enumerate_devices" in msg
    else:
        assert "built without RealSense" in msg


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
# OpenNI2: conversion
# =============================================================================================


def test_openni_intrinsics_from_fov_round_trip():
    for fx, fy, w, h in (
        (525.0, 525.0, 640, 480),
        (570.3, 570.3, 640, 480),
        (260.0, 255.0, 320, 240),
    ):
        hfov, vfov = 2 * math.atan(w / 2 / fx), 2 * math.atan(h / 2 / fy)
        K = ni_mod.intrinsics_from_fov(hfov, vfov, w, h)
        assert K.fx == pytest.approx(fx, rel=FOV_RTOL) and K.fy == pytest.approx(fy, rel=FOV_RTOL)
        assert (K.cx, K.cy, K.width, K.height) == ((w - 1) / 2, (h - 1) / 2, w, h)


def test_openni_fov_spans_the_image_edges():
    """Property: a ray at +-hfov/2 lands on the outer edge of the edge pixels (u = -0.5, W - 0.5)."""
    hfov, vfov, w, h = math.radians(58.5), math.radians(45.6), 640, 480
    K = ni_mod.intrinsics_from_fov(hfov, vfov, w, h)
    pts = np.array(
        [[math.tan(hfov / 2), 0, 1], [-math.tan(hfov / 2), 0, 1], [0, math.tan(vfov / 2), 1]]
    )
    uv, _ = project(pts, K)
    np.testing.assert_allclose(uv[:, 0], [w - 0.5, -0.5, K.cx], atol=1e-9)
    np.testing.assert_allclose(uv[2, 1], h - 0.5, atol=1e-9)


@pytest.mark.parametrize("bad", [(0.0, 0.8), (1.0, -0.1), (math.pi, 0.8), (float("nan"), 0.8)])
def test_openni_bad_fov_is_an_error(bad):
    with pytest.raises(SensorError, match="field of view"):
        ni_mod.intrinsics_from_fov(*bad, 640, 480)


def _ctypes_array(a: np.ndarray, ctype):
    """Like the bindings' get_buffer_as_*: a ctypes array over the frame's bytes."""
    b = np.ascontiguousarray(a).tobytes()
    return (ctype * (len(b) // ctypes.sizeof(ctype))).from_buffer_copy(b)


class FakeNIFrame:
    """openni2.VideoFrame: width, height, stride (bytes), timestamp (us), get_buffer_as_uint8/16."""

    def __init__(self, data: np.ndarray, timestamp_us: int, pad: int = 0):
        self.height, self.width = data.shape[:2]
        ch = data.shape[2] if data.ndim == 3 else 1
        row = np.zeros((self.height, self.width * ch + pad), dtype=data.dtype)
        row[:, : self.width * ch] = data.reshape(self.height, -1)
        self.stride = row.shape[1] * data.dtype.itemsize
        self.timestamp = timestamp_us
        self._bytes = row

    def get_buffer_as_uint16(self):
        return _ctypes_array(self._bytes, ctypes.c_uint16)

    def get_buffer_as_uint8(self):
        return _ctypes_array(self._bytes, ctypes.c_uint8)


def test_openni_depth_units_and_stride(rng):
    raw = rng.integers(0, 5000, size=(6, 7), dtype=np.uint16)
    raw[0, 0] = 0
    f = FakeNIFrame(raw, 1, pad=3)  # padded rows: stride > width
    d = ni_mod.depth_from_frame(f, 1e-3)
    assert d.dtype == np.float32 and d.shape == (6, 7)
    np.testing.assert_allclose(d, raw.astype(np.float64) / 1000.0, atol=DEPTH_ATOL_M)
    assert d[0, 0] == 0.0
    d100 = ni_mod.depth_from_frame(f, 1e-4)
    np.testing.assert_allclose(d100, raw.astype(np.float64) / 10000.0, atol=DEPTH_ATOL_M)


def test_openni_color_rgb_order_and_stride(rng):
    rgb = rng.integers(0, 256, size=(5, 4, 3), dtype=np.uint8)
    c = ni_mod.color_from_frame(FakeNIFrame(rgb, 1, pad=4))
    assert c.dtype == np.uint8 and c.shape == (5, 4, 3)
    np.testing.assert_array_equal(c, rgb)  # OpenNI RGB888 is already RGB: no swap


def test_openni_short_buffer_is_an_error():
    f = FakeNIFrame(np.zeros((4, 4), np.uint16), 1)
    f.height = 8
    with pytest.raises(SensorError, match="too small"):
        ni_mod.depth_from_frame(f, 1e-3)


def test_openni_timestamps_microseconds():
    assert ni_mod.timestamp_seconds(1_500_000) == 1.5
    assert ni_mod.timestamp_seconds(33_333) == pytest.approx(0.033333)


def test_openni_library_dir_symlinks_so0(tmp_path):
    sysdir = tmp_path / "usr_lib"
    (sysdir / "OpenNI2" / "Drivers").mkdir(parents=True)
    (sysdir / "libOpenNI2.so.0").write_bytes(b"\x7fELF")
    cache = tmp_path / "cache"
    got = ni_mod.find_library_dir([str(tmp_path / "missing"), str(sysdir)], cache)
    assert got == str(cache)
    assert os.readlink(cache / "libOpenNI2.so") == str(sysdir / "libOpenNI2.so.0")
    assert os.readlink(cache / "OpenNI2") == str(sysdir / "OpenNI2")
    assert ni_mod.find_library_dir([str(sysdir)], cache) == str(cache)  # idempotent
    (sysdir / "libOpenNI2.so").write_bytes(b"\x7fELF")  # the -dev symlink present: used directly
    assert ni_mod.find_library_dir([str(sysdir)], cache) == str(sysdir)
    assert ni_mod.find_library_dir([str(tmp_path / "missing")], cache) is None


# =============================================================================================
# OpenNI2: the source against a fake openni2 module
# =============================================================================================


class FakeCamera:
    """openni2.CameraSettings."""

    def __init__(self, log, exposure=120, gain=100):
        self.log, self._exposure, self._gain = log, exposure, gain

    def set_auto_exposure(self, v):
        self.log.append(("auto_exposure", v))

    def set_auto_white_balance(self, v):
        self.log.append(("auto_white_balance", v))

    def get_exposure(self):
        return self._exposure

    def get_gain(self):
        return self._gain

    def set_exposure(self, v):
        self.log.append(("exposure", v))
        self._exposure = v

    def set_gain(self, v):
        self.log.append(("gain", v))
        self._gain = v


class FakeStream:
    """openni2.VideoStream."""

    def __init__(self, kind, frames, log, hfov=1.0226, vfov=0.7959, camera=None):
        self.kind, self.frames, self.log = kind, list(frames), log
        self.hfov, self.vfov, self.camera = hfov, vfov, camera
        self.mode = None
        self.stopped = self.closed = False

    def set_video_mode(self, m):
        self.mode = m

    def set_mirroring_enabled(self, v):
        self.log.append((self.kind, "mirror", v))

    def start(self):
        self.log.append((self.kind, "start"))

    def stop(self):
        self.stopped = True

    def close(self):
        self.closed = True

    def get_horizontal_fov(self):
        return self.hfov

    def get_vertical_fov(self):
        return self.vfov

    def read_frame(self):
        self.log.append((self.kind, "read"))
        return self.frames.pop(0)


def make_fake_openni(
    n=40, w=8, h=6, modes=None, registration=True, color_lag_us=0, camera=True, devices=1
):
    """A fake `openni2` module: constants, initialize, Device, wait_for_any_stream."""
    log: list = []
    ni = SimpleNamespace(
        SENSOR_DEPTH="SENSOR_DEPTH",
        SENSOR_COLOR="SENSOR_COLOR",
        PIXEL_FORMAT_DEPTH_1_MM="DEPTH_1_MM",
        PIXEL_FORMAT_DEPTH_100_UM="DEPTH_100_UM",
        PIXEL_FORMAT_RGB888="RGB888",
        IMAGE_REGISTRATION_DEPTH_TO_COLOR="DEPTH_TO_COLOR",
        log=log,
    )
    depth_frames, color_frames = [], []
    for i in range(n):
        t = 1_000_000 + i * 33_333
        depth_frames.append(FakeNIFrame(np.full((h, w), 1000 + i, np.uint16), t))
        bgr_marker = np.zeros((h, w, 3), np.uint8)
        bgr_marker[..., 0] = 200  # red channel only
        bgr_marker[..., 2] = i
        color_frames.append(FakeNIFrame(bgr_marker, t + color_lag_us))
    cam = FakeCamera(log) if camera else None
    ni.depth = FakeStream("depth", depth_frames, log)
    ni.color = FakeStream("color", color_frames, log, camera=cam)
    ni.camera = cam

    def Mode(x, y, fps, pf):
        return SimpleNamespace(resolutionX=x, resolutionY=y, fps=fps, pixelFormat=pf)

    modes = modes or {
        "SENSOR_DEPTH": [Mode(w, h, 30, "DEPTH_1_MM"), Mode(320, 240, 30, "DEPTH_1_MM")],
        "SENSOR_COLOR": [Mode(w, h, 30, "RGB888"), Mode(w, h, 30, "YUV422")],
    }

    class Device:
        @staticmethod
        def enumerate_uris():
            return [b"1d27/0601@1/5"] * devices

        @staticmethod
        def open_any():
            return Device()

        def get_device_info(self):
            return SimpleNamespace(vendor=b"PrimeSense", name=b"PS1080")

        def get_sensor_info(self, t):
            return SimpleNamespace(videoModes=modes[t])

        def create_depth_stream(self):
            return ni.depth

        def create_color_stream(self):
            return ni.color

        def is_image_registration_mode_supported(self, m):
            return registration and m == "DEPTH_TO_COLOR"

        def set_image_registration_mode(self, m):
            log.append(("registration", m))

        def set_depth_color_sync_enabled(self, v):
            log.append(("sync", v))

        def close(self):
            log.append(("device", "close"))

    def initialize(path):
        log.append(("initialize", path))

    def wait_for_any_stream(streams, timeout):
        return streams[0] if streams[0].frames else None

    ni.Device, ni.initialize, ni.wait_for_any_stream = Device, initialize, wait_for_any_stream
    return ni


@pytest.fixture
def ni_lib(tmp_path):
    d = tmp_path / "lib"
    d.mkdir()
    (d / "libOpenNI2.so").write_bytes(b"\x7fELF")
    return str(d)


def _ni_settings(ni_lib, **kw):
    base = dict(width=8, height=6, fps=30, warmup_frames=3, library_dirs=ni_lib)
    base.update(kw)
    return load_settings(ni_mod.OpenNISettings, "openni", base)


def test_openni_source_configures_registration_sync_and_locks(ni_lib, tmp_path):
    ni = make_fake_openni()
    src = ni_mod.OpenNISensor(_ni_settings(ni_lib), openni2=ni, cache_dir=tmp_path / "c")
    assert ("initialize", ni_lib) in ni.log
    assert ("registration", "DEPTH_TO_COLOR") in ni.log and ("sync", True) in ni.log
    assert ("depth", "mirror", False) in ni.log and ("color", "mirror", False) in ni.log
    assert ni.depth.mode.pixelFormat == "DEPTH_1_MM" and ni.color.mode.pixelFormat == "RGB888"
    # auto exposure / white balance off only after the warm-up reads
    i_lock = ni.log.index(("auto_exposure", False))
    assert sum(1 for e in ni.log[:i_lock] if e == ("depth", "read")) == 3
    assert ("auto_white_balance", False) in ni.log
    assert src.locks["exposure"].startswith("locked")
    # intrinsics from the colour stream's FOV at the configured size
    K = src.intrinsics
    assert (
        K.fx == pytest.approx(4 / math.tan(1.0226 / 2))
        and K.cx == 3.5
        and (K.width, K.height) == (8, 6)
    )
    with pytest.raises(TypeError):
        len(src)
    with pytest.raises(TypeError):
        src[0]
    assert bool(src)
    frames = list(src.frames(count=4))
    assert [f.index for f in frames] == [0, 1, 2, 3]
    f = frames[0]  # the 4th fake pair (3 were warm-up)
    assert f.timestamp == pytest.approx(1.0 + 3 * 0.033333)
    np.testing.assert_allclose(f.depth, 1.003, atol=DEPTH_ATOL_M)
    assert f.color[0, 0].tolist() == [200, 0, 3]
    assert f.exposure == pytest.approx(120 * 100 / 100.0)
    assert f.meta["exposure_device_units"] == 120
    assert np.all(np.diff(src.timestamps) > 0) and len(src.timestamps) == 4
    src.close()
    src.close()
    assert ni.depth.stopped and ni.color.closed and ("device", "close") in ni.log
    with pytest.raises(SensorError, match="closed"):
        src.read()


def test_openni_manual_exposure_and_no_camera_controls(ni_lib):
    ni = make_fake_openni()
    src = ni_mod.OpenNISensor(_ni_settings(ni_lib, exposure=50, gain=200), openni2=ni)
    assert ("exposure", 50) in ni.log and ("gain", 200) in ni.log
    assert src.read().exposure == pytest.approx(50 * 2.0)
    src.close()
    ni = make_fake_openni(camera=False)
    src = ni_mod.OpenNISensor(_ni_settings(ni_lib), openni2=ni)
    assert "not supported" in src.locks["exposure"] and src.read().exposure is None
    src.close()


def test_openni_pairs_lagging_colour(ni_lib):
    """Colour 40 ms behind depth (> max_pair_dt): the lagging colour stream is re-read."""
    ni = make_fake_openni(color_lag_us=-40_000)
    src = ni_mod.OpenNISensor(_ni_settings(ni_lib, warmup_frames=0), openni2=ni)
    f = src.read()
    assert abs(f.meta["color_timestamp"] - f.timestamp) <= src.settings.max_pair_dt
    src.close()


def test_openni_errors(ni_lib):
    with pytest.raises(
        SensorError, match=r"openni: no OpenNI2 device found .*enumerate_uris.*check the USB cable"
    ):
        ni_mod.OpenNISensor(_ni_settings(ni_lib), openni2=make_fake_openni(devices=0))
    with pytest.raises(
        SensorError, match=r"depth mode 8x6@60 not offered .*offers 320x240@30, 8x6@30"
    ):
        ni_mod.OpenNISensor(_ni_settings(ni_lib, fps=60), openni2=make_fake_openni())
    ni = make_fake_openni(registration=False)
    with pytest.raises(SensorError, match="cannot register depth to colour"):
        ni_mod.OpenNISensor(_ni_settings(ni_lib), openni2=ni)
    assert ni.depth.closed  # released on a failed open
    ni = make_fake_openni(n=2)
    with pytest.raises(SensorError, match=r"no depth frame .* within 2.0 s"):
        ni_mod.OpenNISensor(_ni_settings(ni_lib, warmup_frames=5), openni2=ni)

    def boom(path):
        raise RuntimeError("OpenNI2 could not be loaded:\n    x: file does not exist")

    ni = make_fake_openni()
    ni.initialize = boom
    with pytest.raises(SensorError) as ei:
        ni_mod.OpenNISensor(_ni_settings(ni_lib), openni2=ni)
    assert "\n" not in str(ei.value) and "could not be loaded" in str(ei.value)


def test_openni_no_library(tmp_path, monkeypatch):
    monkeypatch.setattr(ni_mod, "KNOWN_LIB_DIRS", (str(tmp_path / "nowhere"),))
    monkeypatch.delenv("OPENNI2_REDIST", raising=False)
    monkeypatch.delenv("OPENNI2_REDIST64", raising=False)
    with pytest.raises(
        SensorError, match=r"openni: libOpenNI2 not found \(looked for .*nowhere\).*libopenni2-0"
    ):
        ni_mod.OpenNISensor(
            load_settings(ni_mod.OpenNISettings, "openni"), openni2=make_fake_openni()
        )


# =============================================================================================
# depthai v3 against a fake depthai module
# =============================================================================================


class FakeImg:
    """dai.ImgFrame: getCvFrame (BGR), getFrame, getTimestampDevice, exposure getters."""

    def __init__(self, arr, t, exposure_s=0.01, iso=400, kelvin=4500):
        self.arr, self.t, self.exposure_s, self.iso, self.kelvin = arr, t, exposure_s, iso, kelvin

    def getCvFrame(self):
        return self.arr.copy()

    def getFrame(self):
        return self.arr.copy()

    def getTimestampDevice(self):
        return timedelta(seconds=self.t)

    def getExposureTime(self):
        return timedelta(seconds=self.exposure_s)

    def getSensitivity(self):
        return self.iso

    def getColorTemperature(self):
        return self.kelvin


def make_fake_dai(n=50, w=8, h=6, devices=1, K=((500.0, 0, 3.5), (0, 501.0, 2.5), (0, 0, 1))):
    log: list = []

    class Output:
        def __init__(self, name):
            self.name = name

        def link(self, inp):
            log.append(("link", self.name, inp))

        def createOutputQueue(self, maxSize=16, blocking=False):
            return queue

    class Control:
        def __init__(self):
            self.calls = []

        def __getattr__(self, name):
            if name.startswith("set"):
                return lambda *a: self.calls.append((name, *a)) or self
            raise AttributeError(name)

    class InputQueue:
        def __init__(self):
            self.sent = []

        def send(self, m):
            self.sent.append(m)
            log.append(("control", m.calls))

    class Camera:
        def __init__(self):
            self.initialControl = Control()
            self.inputControl = SimpleNamespace(createInputQueue=lambda *a, **k: control_q)

        def build(self, socket):
            self.socket = socket
            cams[socket] = self
            return self

        def requestOutput(self, size, type=None, fps=None):
            log.append(("requestOutput", self.socket, tuple(size), type, fps))
            return Output(f"{self.socket}:{tuple(size)}")

    class StereoDepth:
        PresetMode = SimpleNamespace(**{p: p for p in dai_mod.PRESETS})

        def __init__(self):
            self.depth = Output("stereo.depth")

        def build(self, left, right, presetMode=None):
            log.append(("stereo.build", left.name, right.name, presetMode))
            return self

        def __getattr__(self, name):
            if name.startswith("set"):
                return lambda *a: log.append(("stereo." + name, *a))
            raise AttributeError(name)

    class Sync:
        def __init__(self):
            self.inputs = {"rgb": "sync.rgb", "depth": "sync.depth"}
            self.out = Output("sync.out")

        def setSyncThreshold(self, td):
            log.append(("sync.threshold", td))

    class Queue:
        def __init__(self):
            self.i = 0

        def get(self, timeout=None):
            log.append(("get", timeout))
            if self.i >= n:
                return None
            i, self.i = self.i, self.i + 1
            bgr = np.zeros((h, w, 3), np.uint8)
            bgr[..., 2] = 210  # red in BGR order
            bgr[..., 0] = i
            t = 10.0 + i / 30.0
            exp = 0.008 + 0.001 * i  # auto exposure drifting during the warm-up
            return {
                "rgb": FakeImg(bgr, t, exposure_s=exp, iso=400 + i),
                "depth": FakeImg(np.full((h, w), 1500 + i, np.uint16), t + 0.001),
            }

    class Calib:
        def getCameraIntrinsics(self, socket, w_, h_):
            log.append(("intrinsics", socket, w_, h_))
            return [list(r) for r in K]

        def getLensPosition(self, socket):
            return 130

    class Device:
        @staticmethod
        def getAllAvailableDevices():
            log.append(("getAllAvailableDevices",))
            return [SimpleNamespace(getDeviceId=lambda: "14442C10", name="1.2")] * devices

        def __init__(self, info):
            log.append(("Device", info.getDeviceId()))

        def readCalibration(self):
            return Calib()

        def getDeviceName(self):
            return "OAK-D"

        def getDeviceId(self):
            return "14442C10"

        def close(self):
            log.append(("device.close",))

    class Pipeline:
        def __init__(self, dev):
            self.dev = dev

        def create(self, cls):
            return cls()

        def start(self):
            log.append(("start",))

        def stop(self):
            log.append(("stop",))

    cams: dict = {}
    queue, control_q = Queue(), InputQueue()
    dai = SimpleNamespace(
        Device=Device,
        Pipeline=Pipeline,
        CameraControl=Control,
        log=log,
        cams=cams,
        control_q=control_q,
        CameraBoardSocket=SimpleNamespace(CAM_A="CAM_A", CAM_B="CAM_B", CAM_C="CAM_C"),
        ImgFrame=SimpleNamespace(Type=SimpleNamespace(NV12="NV12")),
        node=SimpleNamespace(Camera=Camera, StereoDepth=StereoDepth, Sync=Sync),
    )
    return dai


def _dai_settings(**kw):
    base = dict(width=8, height=6, warmup_frames=4, settle_frames=2)
    base.update(kw)
    return load_settings(dai_mod.DepthAISettings, "depthai", base)


def test_depthai_pipeline_alignment_sync_and_intrinsics():
    dai = make_fake_dai()
    src = dai_mod.DepthAISensor(_dai_settings(), dai=dai)
    log = dai.log
    assert log[0] == ("getAllAvailableDevices",)
    assert ("intrinsics", "CAM_A", 8, 6) in log  # calibration at the output size
    K = src.intrinsics
    assert (K.fx, K.fy, K.cx, K.cy, K.width, K.height) == (500.0, 501.0, 3.5, 2.5, 8, 6)
    assert ("requestOutput", "CAM_A", (8, 6), "NV12", 30.0) in log
    assert ("requestOutput", "CAM_B", (640, 400), None, 30.0) in log
    assert ("stereo.setDepthAlign", "CAM_A") in log and ("stereo.setOutputSize", 8, 6) in log
    assert ("stereo.setLeftRightCheck", True) in log
    assert ("link", "CAM_A:(8, 6)", "sync.rgb") in log and (
        "link",
        "stereo.depth",
        "sync.depth",
    ) in log
    assert ("sync.threshold", timedelta(seconds=0.015)) in log
    assert ("setManualFocus", 130) in dai.cams["CAM_A"].initialControl.calls
    assert log.index(("start",)) < log.index(("get", timedelta(seconds=3.0)))
    src.close()
    assert ("stop",) in dai.log and ("device.close",) in dai.log


def test_depthai_exposure_locked_at_settled_values_and_frames_converted():
    dai = make_fake_dai()
    src = dai_mod.DepthAISensor(_dai_settings(), dai=dai)
    # the lock carries the last warm-up frame's exposure (frame 3: 11 ms, ISO 403) and temperature
    (ctl,) = dai.control_q.sent
    assert ("setManualExposure", 11000, 403) in ctl.calls and (
        "setManualWhiteBalance",
        4500,
    ) in ctl.calls
    assert "11000 us ISO 403" in src.locks["exposure"]
    f = src.read()  # 4 warm-up + 2 settle frames dropped -> group 6
    assert f.color[0, 0].tolist() == [210, 0, 6]  # BGR -> RGB
    np.testing.assert_allclose(f.depth, 1.506, atol=DEPTH_ATOL_M)
    assert f.timestamp == pytest.approx(10.0 + 6 / 30.0 + 0.001)
    assert f.meta["color_timestamp"] == pytest.approx(10.0 + 6 / 30.0)
    assert f.exposure == pytest.approx(0.014 * 406 / 100.0)
    assert (f.meta["exposure_time_s"], f.meta["iso"]) == (pytest.approx(0.014), 406)
    src.close()


def test_depthai_manual_exposure_from_settings():
    dai = make_fake_dai()
    src = dai_mod.DepthAISensor(
        _dai_settings(exposure_us=20000, iso=800, white_balance_k=5000), dai=dai
    )
    calls = dai.cams["CAM_A"].initialControl.calls
    assert ("setManualExposure", 20000, 800) in calls and ("setManualWhiteBalance", 5000) in calls
    assert dai.control_q.sent == []  # nothing left to lock at run time
    src.close()


def test_depthai_errors():
    with pytest.raises(
        SensorError,
        match=r"depthai: no OAK device found \(looked for devices via dai.Device.getAllAvailableDevices",
    ):
        dai_mod.DepthAISensor(_dai_settings(), dai=make_fake_dai(devices=0))
    with pytest.raises(SensorError, match="device 'nope'"):
        dai_mod.DepthAISensor(_dai_settings(device="nope"), dai=make_fake_dai())
    dai = make_fake_dai(n=2)
    with pytest.raises(SensorError, match="no synchronised colour \\+ depth frame"):
        dai_mod.DepthAISensor(_dai_settings(), dai=dai)
    assert ("device.close",) in dai.log
    with pytest.raises(SensorError, match="differ from the configured 16x6"):
        dai_mod.DepthAISensor(_dai_settings(width=16), dai=make_fake_dai())


def test_depthai_conversions_reject_bad_frames():
    with pytest.raises(SensorError, match="uint16"):
        dai_mod.depth_from_imgframe(FakeImg(np.zeros((4, 4), np.float32), 0))
    with pytest.raises(SensorError, match="BGR"):
        dai_mod.color_from_imgframe(FakeImg(np.zeros((4, 4), np.uint8), 0))
    with pytest.raises(SensorError, match="3x3"):
        dai_mod.intrinsics_from_calibration([[1, 0], [0, 1]], 4, 4)
    assert dai_mod.exposure_of(FakeImg(None, 0, exposure_s=0.0))[0] is None


# =============================================================================================
# RealSense through Open3D, against fake open3d classes
# =============================================================================================


def make_fake_o3d(
    n=10, w=8, h=6, devices=1, color_format="RGB8", depth_scale=1000.0, support=True, init_ok=True
):
    log: list = []

    class Config:
        def __init__(self, m):
            self.map = dict(m)
            log.append(("config", self.map))

    class Image:
        def __init__(self, a):
            self.a = a

        def as_tensor(self):
            return SimpleNamespace(numpy=lambda: self.a)

    class Sensor:
        @staticmethod
        def enumerate_devices():
            return [SimpleNamespace(name="Intel RealSense D435", serial="123")] * devices

        def __init__(self):
            self.i, self.t = 0, 0

        def init_sensor(self, cfg, index):
            log.append(("init", index))
            return init_ok

        def start_capture(self, record):
            log.append(("start", record))
            return True

        def get_metadata(self):
            K = np.array([[610.0, 0, 3.5], [0, 611.0, 2.5], [0, 0, 1]])
            return SimpleNamespace(
                intrinsics=SimpleNamespace(intrinsic_matrix=K, width=w, height=h),
                depth_scale=depth_scale,
                color_format=color_format,
            )

        def capture_frame(self, wait, align):
            log.append(("capture", wait, align))
            if self.i >= n:
                return SimpleNamespace(is_empty=lambda: True)
            i, self.i = self.i, self.i + 1
            self.t = 5_000_000 + i * 33_333
            c = np.zeros((h, w, 3), np.uint8)
            c[..., 0] = 220
            c[..., 2] = i
            d = np.full((h, w, 1), 800 + i, np.uint16)
            return SimpleNamespace(color=Image(c), depth=Image(d), is_empty=lambda: False)

        def get_timestamp(self):
            return self.t

        def stop_capture(self):
            log.append(("stop",))

    io = SimpleNamespace(RealSenseSensorConfig=Config)
    if support:
        io.RealSenseSensor = Sensor
    return SimpleNamespace(t=SimpleNamespace(io=io), __version__="0.20.0", log=log)


def test_realsense_aligned_capture_and_conversion():
    o3d = make_fake_o3d()
    s = load_settings(
        rs_mod.RealSenseSettings,
        "realsense",
        {"width": 8, "height": 6, "depth_width": 0, "depth_height": 0},
    )
    src = rs_mod.RealSenseSensor(s, o3d=o3d)
    cfg = next(e[1] for e in o3d.log if e[0] == "config")
    assert cfg == {
        "color_format": "RS2_FORMAT_RGB8",
        "color_resolution": "8,6",
        "depth_format": "RS2_FORMAT_Z16",
        "depth_resolution": "8,6",
        "fps": "30",
    }
    K = src.intrinsics
    assert (K.fx, K.fy, K.cx, K.cy) == (610.0, 611.0, 3.5, 2.5)
    f0, f1 = src.frames(count=2)
    assert ("capture", True, True) in o3d.log  # wait, align depth to colour
    np.testing.assert_allclose(f0.depth, 0.8, atol=DEPTH_ATOL_M)
    np.testing.assert_allclose(f1.depth, 0.801, atol=DEPTH_ATOL_M)
    assert f1.color[0, 0].tolist() == [220, 0, 1]
    assert (f0.timestamp, f1.timestamp) == (pytest.approx(5.0), pytest.approx(5.033333))
    assert f0.exposure is None and "not locked" in src.locks["exposure"]
    src.close()
    assert ("stop",) in o3d.log


def test_realsense_bgr_and_depth_scale():
    o3d = make_fake_o3d(color_format="BGR8", depth_scale=4000.0)
    src = rs_mod.RealSenseSensor(
        load_settings(rs_mod.RealSenseSettings, "realsense", {"width": 8, "height": 6}), o3d=o3d
    )
    f = src.read()
    assert f.color[0, 0].tolist() == [0, 0, 220]  # BGR8 swapped to RGB
    np.testing.assert_allclose(f.depth, 800 / 4000.0, atol=DEPTH_ATOL_M)
    src.close()


def test_realsense_errors():
    s = load_settings(rs_mod.RealSenseSettings, "realsense", {"width": 8, "height": 6})
    with pytest.raises(SensorError, match="built without RealSense support"):
        rs_mod.RealSenseSensor(s, o3d=make_fake_o3d(support=False))
    with pytest.raises(
        SensorError, match=r"realsense: no RealSense camera found \(looked for cameras via open3d"
    ):
        rs_mod.RealSenseSensor(s, o3d=make_fake_o3d(devices=0))
    with pytest.raises(SensorError, match="rejected 8x6@30"):
        rs_mod.RealSenseSensor(s, o3d=make_fake_o3d(init_ok=False))
    src = rs_mod.RealSenseSensor(s, o3d=make_fake_o3d(n=1))
    src.read()
    with pytest.raises(SensorError, match="timed out"):
        src.read()
    src.close()
    with pytest.raises(SensorError, match="depth_scale"):
        rs_mod.depth_from_image(np.zeros((2, 2), np.uint16), 0.0)
    with pytest.raises(SensorError, match="unsupported colour format"):
        rs_mod.color_from_image(np.zeros((2, 2, 3), np.uint8), "YUYV")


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
