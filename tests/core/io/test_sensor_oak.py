"""The Luxonis OAK backend, depthai v3 (core/io/sensors/oak.py).

Two kinds of test:
- the real library with no device attached (this machine): it must fail within NO_DEVICE_MAX_S
  with a one-line SensorError naming the backend, what it looked for and what to check;
- the pipeline set-up and conversion code against a fake depthai module (the same names at the
  thinnest boundary), checking intrinsics, depth units, alignment, sync, timestamps, channel order
  and the exposure lock.
"""

from __future__ import annotations

from datetime import timedelta
from types import SimpleNamespace

import numpy as np
import pytest

from core.io.sensors import SensorError, load_settings
from core.io.sensors import oak as dai_mod
from tests.support.sensors import DEPTH_ATOL_M, _expect_no_device

# =============================================================================================
# Real library, no device (this machine)
# =============================================================================================


def test_depthai_no_device_real(capfd):
    pytest.importorskip("depthai")
    msg = _expect_no_device("depthai")
    assert msg.startswith("depthai: no OAK device found")
    assert "getAllAvailableDevices" in msg and "udev" in msg
    assert "USB protocol not available" not in capfd.readouterr().err  # import warning kept quiet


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


def make_fake_dai(n=50, w=8, h=6, devices=1, K=((7.0, 0, 3.5), (0, 7.5, 2.5), (0, 0, 1))):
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
    assert (K.fx, K.fy, K.cx, K.cy, K.width, K.height) == (7.0, 7.5, 3.5, 2.5, 8, 6)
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


def _with_imu(dai, readings, camera_from_imu):
    """The fake depthai plus an IMU node whose queue hands out `readings` ((x, y, z) m/s^2 lists,
    one list per tryGetAll call) and a calibration with the IMU-to-camera extrinsics."""
    log = dai.log
    batches = iter(readings)

    class IMUQueue:
        def tryGetAll(self):
            pk = [SimpleNamespace(acceleroMeter=SimpleNamespace(x=a[0], y=a[1], z=a[2]))
                  for a in next(batches, [])]
            return [SimpleNamespace(packets=pk)] if pk else []

    class IMU:
        def __init__(self):
            self.out = SimpleNamespace(createOutputQueue=lambda **k: IMUQueue())

        def enableIMUSensor(self, sensor, rate):
            log.append(("imu.enable", sensor, rate))

        def setBatchReportThreshold(self, n):
            pass

        def setMaxBatchReports(self, n):
            pass

    dai.node.IMU = IMU
    dai.IMUSensor = SimpleNamespace(ACCELEROMETER_RAW="ACCELEROMETER_RAW")
    calib_cls = dai.Device.readCalibration

    def read_calibration(self):
        c = calib_cls(self)
        c.getImuToCameraExtrinsics = lambda socket, spec: (log.append(("imu.extrinsics", socket, spec))
                                                           or camera_from_imu.tolist())
        return c

    dai.Device.readCalibration = read_calibration
    return dai


def test_depthai_gravity_from_the_imu_in_colour_camera_axes():
    """The accelerometer (specific force, up) averaged since the last frame, negated and turned
    into the colour camera by the calibration's IMU-to-camera extrinsics; a frame without new
    readings keeps the last gravity."""
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # the IMU turned 90 degrees about z
    T[:3, 3] = (0.01, 0.0, 0.0)
    warm = [[(9.8, 0.0, 0.0)]] * 6  # warm-up and settle frames
    dai = _with_imu(make_fake_dai(), warm + [[(9.0, 0.5, 0.0), (9.2, 0.3, 0.0)], []], T)
    src = dai_mod.DepthAISensor(_dai_settings(), dai=dai)
    assert ("imu.enable", "ACCELEROMETER_RAW", dai_mod.IMU_RATE_HZ) in dai.log
    assert ("imu.extrinsics", "CAM_A", True) in dai.log
    assert "accelerometer" in src.locks["imu"]
    f = src.read()
    a = np.array([9.1, 0.4, 0.0])
    assert np.allclose(f.gravity, -(T[:3, :3] @ a))
    assert np.allclose(src.read().gravity, f.gravity)
    src.close()


def test_depthai_without_imu_frames_have_no_gravity():
    src = dai_mod.DepthAISensor(_dai_settings(), dai=make_fake_dai())  # the fake has no dai.node.IMU
    assert src.read().gravity is None
    assert src.locks["imu"].startswith("none")
    src.close()
