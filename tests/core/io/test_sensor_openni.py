"""The OpenNI2 backend (core/io/sensors/openni.py).

Two kinds of test:
- the real library with no device attached (this machine): it must fail within NO_DEVICE_MAX_S
  with a one-line SensorError naming the backend, what it looked for and what to check;
- the conversion and set-up code against a fake openni2 module (the same names at the thinnest
  boundary), checking intrinsics, depth units, registration, frame sync, timestamps, channel order
  and the exposure lock.
"""

from __future__ import annotations

import ctypes
import math
import os
from types import SimpleNamespace

import numpy as np
import pytest

from core.frames import project
from core.io.sensors import SensorError, load_settings
from core.io.sensors import openni as ni_mod
from tests.support.sensors import DEPTH_ATOL_M, _expect_no_device

#: intrinsics recovered from a field of view: float64 trigonometry round trip.
FOV_RTOL = 1e-9


# =============================================================================================
# Real library, no device (this machine)
# =============================================================================================


def test_openni_no_device_real(tmp_path, monkeypatch):
    pytest.importorskip("openni")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    msg = _expect_no_device("openni")
    assert msg.startswith("openni: ")
    assert "libOpenNI2" in msg
    assert "check the USB cable, udev rules" in msg and "libopenni2-0" in msg
    if "no OpenNI2 device found" in msg:  # the library loaded (Debian libopenni2-0 present)
        assert "openni2.Device" in msg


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
