"""Luxonis OAK-D (depthai v3): RGB plus stereo depth aligned to the RGB camera, synchronised on the
device.

Pipeline (depthai 3.x API): Camera CAM_A -> requestOutput((W, H), NV12); Cameras CAM_B / CAM_C ->
requestOutput(mono size) -> StereoDepth.build(left, right, preset) with setDepthAlign(CAM_A),
setOutputSize(W, H), left-right check; Sync(rgb, depth) -> one output queue. Intrinsics from the
device calibration at the output size (readCalibration().getCameraIntrinsics(CAM_A, W, H)); the
RGB lens is fixed at the calibrated focus position (autofocus would change the intrinsics and
break the alignment). Exposure: auto for `warmup_frames`, then fixed with setManualExposure at
the values the auto exposure settled on (or the configured ones), white balance with
setManualWhiteBalance at the settled colour temperature. Per frame the exposure time and ISO are
recorded (ImgFrame.getExposureTime / getSensitivity). Gravity: the IMU's accelerometer
(dai.node.IMU, ACCELEROMETER_RAW), averaged over the readings since the last frame, negated and
turned into the colour camera's axes by calib.getImuToCameraExtrinsics; a device without an IMU
gives frames without gravity.

Conversion (pure, tested with fakes): colour from getCvFrame() (BGR) -> RGB, depth uint16 mm ->
float32 metres, device timestamps (getTimestampDevice, a timedelta) -> seconds.

Importing depthai prints a USB warning when the USB protocol is unavailable; DEPTHAI_LEVEL is set
to "error" before the import unless the user set it, which keeps that line out of the error path.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import timedelta

import numpy as np

from core.frames import Intrinsics
from core.io.sensors.base import (
    LiveSource,
    RawFrame,
    SensorError,
    SensorSettings,
    check_intrinsics,
    load_settings,
    mean_gravity,
    require,
)

BACKEND = "depthai"
#: accelerometer rate asked of the OAK's IMU, Hz (several readings per frame to average).
IMU_RATE_HZ = 100
HINT = (
    'check the USB3 cable, the udev rule (SUBSYSTEM=="usb", ATTRS{idVendor}=="03e7", MODE="0666"), '
    "and that the device is not in use by another program"
)
PRESETS = (
    "DEFAULT",
    "FAST_ACCURACY",
    "FAST_DENSITY",
    "HIGH_DETAIL",
    "ROBOTICS",
    "DENSITY",
    "ACCURACY",
    "FACE",
)


@dataclass(frozen=True)
class DepthAISettings(SensorSettings):
    """config/sensors/depthai.toml."""

    #: frames per second (all cameras).
    fps: float = 30.0
    #: stereo (mono camera) resolution (width, height), pixels.
    mono_width: int = 640
    mono_height: int = 400
    #: StereoDepth preset name (dai.node.StereoDepth.PresetMode).
    preset: str = "DEFAULT"
    #: left-right consistency check (needed for alignment to RGB).
    left_right_check: bool = True
    #: subpixel disparity.
    subpixel: bool = True
    #: fix exposure after the warm-up (setManualExposure at the settled values).
    lock_exposure: bool = True
    #: fix white balance after the warm-up (setManualWhiteBalance at the settled temperature).
    lock_white_balance: bool = True
    #: manual exposure time, microseconds (0 = use what auto exposure settled on).
    exposure_us: int = 0
    #: manual sensitivity, ISO (0 = use what auto exposure settled on).
    iso: int = 0
    #: manual white balance, kelvin (0 = use what auto white balance settled on).
    white_balance_k: int = 0
    #: frames read before locking (auto exposure settles), frames.
    warmup_frames: int = 30
    #: frames dropped after sending the lock (the control takes a few frames), frames.
    settle_frames: int = 5
    #: fix the RGB focus at the calibrated lens position.
    fixed_focus: bool = True
    #: longest interval between the colour and depth of one synchronised group, seconds.
    sync_threshold: float = 0.015
    #: longest wait for one frame, seconds.
    timeout: float = 3.0
    #: device id or name (empty = first available device).
    device: str = ""

    def validate(self, src: str) -> None:
        self.check_size(src)
        require(
            self.mono_width > 0 and self.mono_height > 0,
            src,
            "mono_width/mono_height",
            "must be > 0",
        )
        self.check_fps(src)
        require(
            self.preset in PRESETS,
            src,
            "preset",
            f"must be one of {', '.join(PRESETS)}, got {self.preset!r}",
        )
        require(self.exposure_us >= 0 and self.iso >= 0, src, "exposure_us/iso", "must be >= 0")
        require(
            (self.exposure_us > 0) == (self.iso > 0),
            src,
            "exposure_us/iso",
            "must be given together (both > 0) or both 0",
        )
        require(
            self.white_balance_k == 0 or 1000 <= self.white_balance_k <= 12000,
            src,
            "white_balance_k",
            "must be 0 or 1000..12000 kelvin",
        )
        require(
            self.warmup_frames >= 0 and self.settle_frames >= 0,
            src,
            "warmup_frames",
            "must be >= 0",
        )
        require(self.sync_threshold > 0, src, "sync_threshold", "must be > 0 seconds")
        require(self.timeout > 0, src, "timeout", "must be > 0 seconds")


# ---------------------------------------------------------------------------------------------
# Conversion (pure, tested with fakes)
# ---------------------------------------------------------------------------------------------


def intrinsics_from_calibration(K, width: int, height: int) -> Intrinsics:
    """3x3 camera matrix (list of lists, as getCameraIntrinsics returns it, OpenCV pixel-centre
    convention) at width x height -> Intrinsics."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise SensorError(f"{BACKEND}: calibration intrinsics must be 3x3, got shape {K.shape}")
    return check_intrinsics(Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height), BACKEND)


def color_from_imgframe(img) -> np.ndarray:
    """dai.ImgFrame -> (H, W, 3) uint8 sRGB, RGB order (getCvFrame converts any type to BGR)."""
    bgr = np.asarray(img.getCvFrame())
    if bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
        raise SensorError(
            f"{BACKEND}: colour frame must be (H, W, 3) uint8 BGR, got {bgr.shape} {bgr.dtype}"
        )
    return np.ascontiguousarray(bgr[:, :, ::-1])


def depth_from_imgframe(img) -> np.ndarray:
    """dai.ImgFrame of the StereoDepth `depth` output (uint16 millimetres) -> (H, W) float32 m."""
    raw = np.asarray(img.getFrame())
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise SensorError(
            f"{BACKEND}: depth frame must be (H, W) uint16 mm, got {raw.shape} {raw.dtype}"
        )
    return raw.astype(np.float32) * np.float32(1e-3)


def seconds(td) -> float:
    """datetime.timedelta (depthai timestamps and exposure times) -> seconds."""
    return float(td.total_seconds())


def exposure_of(img) -> tuple[float | None, dict]:
    """(relative exposure = exposure time s x ISO / 100, meta with exposure_time_s, iso, kelvin)."""
    try:
        t = seconds(img.getExposureTime())
        iso = int(img.getSensitivity())
    except Exception:
        return None, {}
    meta = {"exposure_time_s": t, "iso": iso}
    try:
        meta["color_temperature_k"] = int(img.getColorTemperature())
    except Exception:
        pass
    if t <= 0 or iso <= 0:
        return None, meta
    return t * iso / 100.0, meta


def _import_depthai():
    os.environ.setdefault("DEPTHAI_LEVEL", "error")  # keeps the import-time USB warning quiet
    try:
        import depthai
    except ImportError as e:
        raise SensorError(
            f"{BACKEND}: the depthai package is not installed ({e}); pip install depthai"
        ) from None
    return depthai


# ---------------------------------------------------------------------------------------------
# The source
# ---------------------------------------------------------------------------------------------


class DepthAISensor(LiveSource):
    """A live OAK-D (see the module docstring). `dai` is the depthai module (tests pass a fake)."""

    sensor = BACKEND

    def __init__(self, settings: DepthAISettings | None = None, dai=None):
        super().__init__(settings or load_settings(DepthAISettings, BACKEND))
        s: DepthAISettings = self.settings
        self._dai = dai = dai or _import_depthai()
        self._device = self._pipeline = self._queue = self._control = None
        self._imu_queue = self._camera_from_imu = self._accel = None
        try:
            found = list(dai.Device.getAllAvailableDevices())
        except Exception as e:
            raise SensorError(
                f"{BACKEND}: device search failed ({' '.join(str(e).split())}); {HINT}"
            ) from None
        if s.device:
            found = [d for d in found if s.device in (_id(d), getattr(d, "name", ""))]
        if not found:
            which = f"device {s.device!r}" if s.device else "devices"
            raise SensorError(
                f"{BACKEND}: no OAK device found (looked for {which} via dai.Device.getAllAvailableDevices(): "
                f"none available); {HINT}"
            )
        try:
            self._open(found[0])
        except BaseException:
            self._release()
            raise

    def _open(self, info) -> None:
        dai, s = self._dai, self.settings
        try:
            self._device = dai.Device(info)
        except Exception as e:
            raise SensorError(
                f"{BACKEND}: OAK device {_id(info)} found but could not be opened ({' '.join(str(e).split())}); {HINT}"
            ) from None
        dev = self._device
        try:
            self.device_name = f"{dev.getDeviceName()} {dev.getDeviceId()}"
        except Exception:
            self.device_name = f"OAK {_id(info)}"
        socket = dai.CameraBoardSocket.CAM_A
        calib = dev.readCalibration()
        self._intrinsics = intrinsics_from_calibration(
            calib.getCameraIntrinsics(socket, s.width, s.height), s.width, s.height
        )
        p = self._pipeline = dai.Pipeline(dev)
        cam = p.create(dai.node.Camera).build(socket)
        left = p.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_B)
        right = p.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_C)
        rgb_out = cam.requestOutput((s.width, s.height), dai.ImgFrame.Type.NV12, fps=s.fps)
        mono = (s.mono_width, s.mono_height)
        stereo = p.create(dai.node.StereoDepth).build(
            left.requestOutput(mono, fps=s.fps),
            right.requestOutput(mono, fps=s.fps),
            presetMode=getattr(dai.node.StereoDepth.PresetMode, s.preset),
        )
        stereo.setDepthAlign(socket)
        stereo.setOutputSize(s.width, s.height)
        stereo.setLeftRightCheck(bool(s.left_right_check))
        stereo.setSubpixel(bool(s.subpixel))
        ctl = cam.initialControl
        if s.fixed_focus:
            try:
                lens = calib.getLensPosition(socket)
                if lens:
                    ctl.setManualFocus(int(lens))
                    self.locks["focus"] = f"fixed at calibrated lens position {int(lens)}"
            except Exception as e:
                self.locks["focus"] = (
                    f"auto (no calibrated lens position: {' '.join(str(e).split())})"
                )
        if s.exposure_us > 0:
            ctl.setManualExposure(int(s.exposure_us), int(s.iso))
        if s.white_balance_k > 0:
            ctl.setManualWhiteBalance(int(s.white_balance_k))
        self._open_imu(p, calib, socket)
        sync = p.create(dai.node.Sync)
        sync.setSyncThreshold(timedelta(seconds=s.sync_threshold))
        rgb_out.link(sync.inputs["rgb"])
        stereo.depth.link(sync.inputs["depth"])
        self._queue = sync.out.createOutputQueue(maxSize=4, blocking=False)
        self._control = cam.inputControl.createInputQueue()
        p.start()
        last = None
        for _ in range(s.warmup_frames):
            last = self._grab()
        self._lock(last)

    def _open_imu(self, p, calib, socket) -> None:
        """The accelerometer (dai.node.IMU, ACCELEROMETER_RAW at IMU_RATE_HZ) and its rotation into
        the colour camera (calib.getImuToCameraExtrinsics); a device without an IMU (or a
        calibration without its extrinsics) gives frames without gravity, and `locks["imu"]` says
        why."""
        dai = self._dai
        self._imu_queue, self._camera_from_imu, self._accel = None, None, None
        try:
            imu = p.create(dai.node.IMU)
            imu.enableIMUSensor(dai.IMUSensor.ACCELEROMETER_RAW, IMU_RATE_HZ)
            imu.setBatchReportThreshold(1)
            imu.setMaxBatchReports(10)
            R = np.asarray(calib.getImuToCameraExtrinsics(socket, True), np.float64)[:3, :3]
            self._imu_queue = imu.out.createOutputQueue(maxSize=50, blocking=False)
        except Exception as e:
            self.locks["imu"] = f"none: frames carry no gravity ({' '.join(str(e).split())[:100]})"
            return
        self._camera_from_imu = R
        self.locks["imu"] = f"accelerometer at {IMU_RATE_HZ} Hz: gravity per frame (colour camera axes)"

    def _gravity(self):
        """The mean of the accelerometer readings since the last frame as gravity in the colour
        camera's axes (core.io.sensors.base.gravity_from_accel); the last one when none came, None
        without an IMU or before its first reading."""
        if self._imu_queue is None:
            return None
        got = []
        for msg in self._imu_queue.tryGetAll() or []:
            for pk in msg.packets:
                a = pk.acceleroMeter
                got.append((a.x, a.y, a.z))
        self._accel, g = mean_gravity(got, self._accel, self._camera_from_imu)
        return g

    def _lock(self, last: RawFrame | None) -> None:
        dai, s = self._dai, self.settings
        m = last.meta if last is not None else {}
        ctl = dai.CameraControl()
        send = False
        if not s.lock_exposure:
            self.locks["exposure"] = "auto (lock_exposure = false)"
        elif s.exposure_us > 0:
            self.locks["exposure"] = f"manual {s.exposure_us} us ISO {s.iso} (from settings)"
        elif m.get("exposure_time_s") and m.get("iso"):
            us, iso = int(round(m["exposure_time_s"] * 1e6)), int(m["iso"])
            ctl.setManualExposure(us, iso)
            send = True
            self.locks["exposure"] = f"manual {us} us ISO {iso} (settled auto values after warm-up)"
        else:
            ctl.setAutoExposureLock(True)
            send = True
            self.locks["exposure"] = "auto exposure lock (no settled values reported)"
        if not s.lock_white_balance:
            self.locks["white_balance"] = "auto (lock_white_balance = false)"
        elif s.white_balance_k > 0:
            self.locks["white_balance"] = f"manual {s.white_balance_k} K (from settings)"
        elif m.get("color_temperature_k"):
            ctl.setManualWhiteBalance(int(m["color_temperature_k"]))
            send = True
            self.locks["white_balance"] = (
                f"manual {int(m['color_temperature_k'])} K (settled auto value)"
            )
        else:
            ctl.setAutoWhiteBalanceLock(True)
            send = True
            self.locks["white_balance"] = "auto white balance lock"
        if send:
            self._control.send(ctl)
            for _ in range(s.settle_frames):
                self._grab()

    def _grab(self) -> RawFrame:
        s: DepthAISettings = self.settings
        try:
            grp = self._queue.get(timedelta(seconds=s.timeout))
        except Exception as e:  # dai.MessageQueue.QueueException when the pipeline stops
            raise SensorError(
                f"{BACKEND}: {self.device_name} stopped delivering frames ({' '.join(str(e).split())}); "
                f"check the USB3 cable and power"
            ) from None
        if grp is None:
            raise SensorError(
                f"{BACKEND}: no synchronised colour + depth frame from {self.device_name} within {s.timeout} s; "
                f"check the USB3 cable and power"
            )
        rgb, depth = grp["rgb"], grp["depth"]
        color = color_from_imgframe(rgb)
        d = depth_from_imgframe(depth)
        if color.shape[:2] != (s.height, s.width) or d.shape != (s.height, s.width):
            raise SensorError(
                f"{BACKEND}: colour {color.shape[1]}x{color.shape[0]} / depth {d.shape[1]}x{d.shape[0]} "
                f"differ from the configured {s.width}x{s.height}"
            )
        exposure, meta = exposure_of(rgb)
        meta["color_timestamp"] = seconds(rgb.getTimestampDevice())
        return RawFrame(color, d, seconds(depth.getTimestampDevice()), exposure, meta,
                        gravity=self._gravity())

    def _release(self) -> None:
        if self._pipeline is not None:
            try:
                self._pipeline.stop()
            except Exception:
                pass
        if self._device is not None:
            try:
                self._device.close()
            except Exception:
                pass
        self._pipeline = self._device = self._queue = self._control = None


def _id(info) -> str:
    for a in ("getDeviceId", "deviceId"):
        v = getattr(info, a, None)
        if v is not None:
            try:
                return str(v() if callable(v) else v)
            except Exception:
                pass
    return "?"


def open_depthai(**opts) -> DepthAISensor:
    """open_sensor('depthai', **opts)."""
    return DepthAISensor(load_settings(DepthAISettings, BACKEND, opts))
