"""The Intel RealSense backend through Open3D (core/io/sensors/realsense.py).

Two kinds of test:
- the real library with no device attached (this machine): it must fail within NO_DEVICE_MAX_S
  with a one-line SensorError naming the backend, what it looked for and what to check;
- the capture and conversion code against fake open3d RealSense classes (the same names at the
  thinnest boundary), checking intrinsics, depth units, alignment, timestamps and channel order.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from core.io.sensors import SensorError, load_settings
from core.io.sensors import realsense as rs_mod
from tests.support.sensors import DEPTH_ATOL_M, _expect_no_device

# =============================================================================================
# Real library, no device (this machine)
# =============================================================================================


def test_realsense_no_device_real():
    o3d = pytest.importorskip("open3d")
    msg = _expect_no_device("realsense")
    assert msg.startswith("realsense: ")
    if rs_mod.realsense_support(o3d):
        assert "no RealSense camera found" in msg and "enumerate_devices" in msg
    else:
        assert "built without RealSense" in msg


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
            K = np.array([[7.1, 0, 3.5], [0, 7.2, 2.5], [0, 0, 1]])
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
    assert (K.fx, K.fy, K.cx, K.cy) == (7.1, 7.2, 3.5, 2.5)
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


def make_fake_rs2(readings, camera_from_imu, serial="123", motion=True):
    """pyrealsense2's objects as the motion path uses them: context().query_devices(), get_info,
    first_motion_sensor / first_color_sensor, stream profiles with get_extrinsics_to (rotation
    column-major), open / start(callback) / stop / close; `readings` are (x, y, z) lists the
    callback gets, one list per `pump()`."""
    log: list = []
    batches = iter(readings)
    stream = SimpleNamespace(accel="accel", gyro="gyro", color="color")

    class Profile:
        def __init__(self, kind):
            self.kind = kind

        def stream_type(self):
            return self.kind

        def get_extrinsics_to(self, other):
            log.append(("extrinsics", self.kind, other.kind))
            return SimpleNamespace(rotation=list(camera_from_imu.T.reshape(-1)), translation=[0.01, 0, 0])

    class Frame:
        def __init__(self, a):
            self.a = a

        def as_motion_frame(self):
            return SimpleNamespace(get_motion_data=lambda: SimpleNamespace(x=self.a[0], y=self.a[1], z=self.a[2]))

    class Motion:
        def get_stream_profiles(self):
            return [Profile("gyro"), Profile("accel")]

        def open(self, p):
            log.append(("open", p.kind))

        def start(self, cb):
            log.append(("start",))
            self.cb = cb

        def stop(self):
            log.append(("motion.stop",))

        def close(self):
            log.append(("motion.close",))

    motion_sensor = Motion()

    class Device:
        def get_info(self, what):
            return serial

        def first_motion_sensor(self):
            if not motion:
                raise RuntimeError("Could not find requested sensor type!")
            return motion_sensor

        def first_color_sensor(self):
            return SimpleNamespace(get_stream_profiles=lambda: [Profile("color")])

    def pump():
        for a in next(batches, []):
            motion_sensor.cb(Frame(a))

    return SimpleNamespace(context=lambda: SimpleNamespace(query_devices=lambda: [Device()]),
                           camera_info=SimpleNamespace(serial_number="serial_number"),
                           stream=stream, log=log, pump=pump)


def _small():
    return load_settings(rs_mod.RealSenseSettings, "realsense",
                         {"width": 8, "height": 6, "depth_width": 0, "depth_height": 0})


def test_realsense_gravity_from_the_motion_module():
    """The accelerometer readings since the last frame, averaged, negated and turned into the
    colour camera by the accel profile's extrinsics to the colour profile; a frame without new
    readings keeps the last; close stops the motion sensor."""
    R = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # the IMU pitched 90 degrees
    rs2 = make_fake_rs2([[(0.0, 0.2, -9.6), (0.0, 0.0, -9.8)], []], R)
    src = rs_mod.RealSenseSensor(_small(), o3d=make_fake_o3d(), rs2=rs2)
    assert ("open", "accel") in rs2.log and ("extrinsics", "accel", "color") in rs2.log
    assert "accelerometer" in src.locks["imu"]
    rs2.pump()
    f = src.read()
    np.testing.assert_allclose(f.gravity, -(R @ np.array([0.0, 0.1, -9.7])))  # = (0, -9.7, -0.1)
    rs2.pump()
    np.testing.assert_allclose(src.read().gravity, f.gravity)
    src.close()
    assert ("motion.stop",) in rs2.log and ("motion.close",) in rs2.log


def test_realsense_without_motion_module_or_pyrealsense2():
    src = rs_mod.RealSenseSensor(_small(), o3d=make_fake_o3d(),
                                 rs2=make_fake_rs2([], np.eye(3), motion=False))
    assert src.read().gravity is None and "Could not find requested sensor" in src.locks["imu"]
    src.close()
    src = rs_mod.RealSenseSensor(_small(), o3d=make_fake_o3d())  # pyrealsense2 is not installed here
    assert src.read().gravity is None and src.locks["imu"].startswith("none")
    src.close()
