"""Intel RealSense (D4xx, L515, SR300) through Open3D's own `open3d.t.io.RealSenseSensor`.

The sensors are enumerated first (RealSenseSensor.enumerate_devices(), quiet), then configured with
a RealSenseSensorConfig (colour RGB8 and depth Z16 at the configured size and rate), started, and
read with capture_frame(wait=True, align_depth_to_color=True): librealsense aligns depth to the
colour camera. Intrinsics are the colour stream's (get_metadata().intrinsics), depth units from
get_metadata().depth_scale (raw units per metre), timestamps from get_timestamp() (microseconds,
the frameset's time) -> seconds.

Not available through Open3D's API: camera controls and the motion module. Auto exposure and auto
white balance cannot be locked and the exposure is not reported per frame (frames carry exposure
None); `locks` says so. Gravity (D435i, D455): when pyrealsense2 is installed, the camera's motion
sensor (`device.first_motion_sensor()`) streams its accelerometer into a callback; per frame the
readings since the last frame are averaged, negated and turned into the colour camera by the
accel profile's `get_extrinsics_to(colour profile)` (`frame.gravity`). Without pyrealsense2 or a
motion module, frames carry gravity None and `locks["imu"]` says why.
Open3D wheels built without librealsense lack `RealSenseSensor`; that is a SensorError saying so.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import open3d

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

BACKEND = "realsense"
HINT = "check the USB3 cable and the librealsense udev rules (99-realsense-libusb.rules)"
COLOR_FORMATS = ("RS2_FORMAT_RGB8", "RS2_FORMAT_BGR8", "RS2_FORMAT_RGBA8", "RS2_FORMAT_BGRA8")


@dataclass(frozen=True)
class RealSenseSettings(SensorSettings):
    """config/sensors/realsense.toml."""

    #: depth stream size before alignment, pixels (0 = same as colour).
    depth_width: int = 640
    depth_height: int = 480
    #: frames per second (Open3D requires the same for colour and depth).
    fps: int = 30
    #: librealsense colour format.
    color_format: str = "RS2_FORMAT_RGB8"
    #: librealsense visual preset name (empty = device default), e.g. RS2_RS400_VISUAL_PRESET_HIGH_ACCURACY.
    visual_preset: str = ""
    #: camera serial number (empty = first camera).
    serial: str = ""

    def validate(self, src: str) -> None:
        self.check_size(src)
        require(
            self.depth_width >= 0 and self.depth_height >= 0,
            src,
            "depth_width/depth_height",
            "must be >= 0",
        )
        self.check_fps(src)
        require(
            self.color_format in COLOR_FORMATS,
            src,
            "color_format",
            f"must be one of {', '.join(COLOR_FORMATS)}, got {self.color_format!r}",
        )


def sensor_config_map(s: RealSenseSettings) -> dict[str, str]:
    """The string map for o3d.t.io.RealSenseSensorConfig (Open3D's keys)."""
    dw, dh = (s.depth_width or s.width), (s.depth_height or s.height)
    m = {
        "color_format": s.color_format,
        "color_resolution": f"{s.width},{s.height}",
        "depth_format": "RS2_FORMAT_Z16",
        "depth_resolution": f"{dw},{dh}",
        "fps": str(int(s.fps)),
    }
    if s.visual_preset:
        m["visual_preset"] = s.visual_preset
    if s.serial:
        m["serial"] = s.serial
    return m


# ---------------------------------------------------------------------------------------------
# Conversion (pure, tested with fakes)
# ---------------------------------------------------------------------------------------------


def intrinsics_from_metadata(md) -> Intrinsics:
    """RGBDVideoMetadata -> Intrinsics of the colour stream (librealsense ppx/ppy are in the OpenCV
    pixel-centre convention, as Open3D uses them)."""
    pin = md.intrinsics
    K = np.asarray(pin.intrinsic_matrix, dtype=np.float64)
    w, h = int(pin.width), int(pin.height)
    if K.shape != (3, 3) or w <= 0 or h <= 0:
        raise SensorError(f"{BACKEND}: device metadata has no valid intrinsics ({w}x{h})")
    return check_intrinsics(Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], w, h), BACKEND)


def depth_from_image(depth, depth_scale: float) -> np.ndarray:
    """Open3D depth tensor/array (H, W) or (H, W, 1) uint16 raw units -> (H, W) float32 metres,
    metres = raw / depth_scale (depth_scale in raw units per metre, e.g. 1000)."""
    if not (np.isfinite(depth_scale) and depth_scale > 0):
        raise SensorError(
            f"{BACKEND}: device reports depth_scale {depth_scale!r} (units per metre)"
        )
    a = _to_numpy(depth)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim != 2:
        raise SensorError(f"{BACKEND}: depth image must be (H, W), got shape {a.shape}")
    return a.astype(np.float32) / np.float32(depth_scale)


def color_from_image(color, color_format: str) -> np.ndarray:
    """Open3D colour tensor/array (H, W, 3|4) uint8 in `color_format` (metadata's name, with or
    without the RS2_FORMAT_ prefix) -> (H, W, 3) uint8 sRGB, RGB order."""
    a = _to_numpy(color)
    if a.ndim != 3 or a.shape[2] not in (3, 4) or a.dtype != np.uint8:
        raise SensorError(
            f"{BACKEND}: colour image must be (H, W, 3|4) uint8, got {a.shape} {a.dtype}"
        )
    fmt = color_format.upper().removeprefix("RS2_FORMAT_")
    a = a[:, :, :3]
    if fmt.startswith("BGR"):
        a = a[:, :, ::-1]
    elif not fmt.startswith("RGB"):
        raise SensorError(
            f"{BACKEND}: unsupported colour format {color_format!r} (want RGB8 or BGR8)"
        )
    return np.ascontiguousarray(a)


def _to_numpy(x) -> np.ndarray:
    """open3d.t.geometry.Image (as_tensor), core.Tensor (numpy) or array -> numpy array."""
    if hasattr(x, "as_tensor"):
        x = x.as_tensor()
    if hasattr(x, "numpy"):
        x = x.numpy()
    return np.asarray(x)


def timestamp_seconds(us: int) -> float:
    """RealSenseSensor.get_timestamp() (microseconds) -> seconds."""
    return float(us) * 1e-6


def realsense_support(o3d) -> bool:
    """True when this Open3D build has RealSense support compiled in."""
    return hasattr(getattr(getattr(o3d, "t", None), "io", None), "RealSenseSensor")


# ---------------------------------------------------------------------------------------------
# The source
# ---------------------------------------------------------------------------------------------


class RealSenseSensor(LiveSource):
    """A live RealSense camera through Open3D (see the module docstring). `o3d` is the open3d module
    (tests pass a fake exposing t.io.RealSenseSensor / RealSenseSensorConfig and utility)."""

    sensor = BACKEND

    def __init__(self, settings: RealSenseSettings | None = None, o3d=None, rs2=None):
        super().__init__(settings or load_settings(RealSenseSettings, BACKEND))
        s: RealSenseSettings = self.settings
        self._o3d = o3d = o3d or open3d
        self._rs2 = rs2
        self._rs = None
        self._capturing = False
        self._motion = None
        self._accel: list = []
        self._accel_mean = None
        self._camera_from_imu = None
        self._accel_lock = threading.Lock()
        if not realsense_support(o3d):
            raise SensorError(
                f"{BACKEND}: this Open3D ({getattr(o3d, '__version__', '?')}) was built without RealSense "
                f"support (no open3d.t.io.RealSenseSensor); install an Open3D wheel built with librealsense"
            )
        RS = o3d.t.io.RealSenseSensor
        with _quiet(o3d):
            try:
                devices = list(RS.enumerate_devices())
            except Exception as e:
                raise SensorError(
                    f"{BACKEND}: device enumeration failed ({' '.join(str(e).split())}); {HINT}"
                ) from None
        if s.serial:
            devices = [d for d in devices if str(d.serial) == s.serial]
        if not devices:
            which = f"camera with serial {s.serial!r}" if s.serial else "cameras"
            raise SensorError(
                f"{BACKEND}: no RealSense camera found (looked for {which} via "
                f"open3d.t.io.RealSenseSensor.enumerate_devices(): none); {HINT}"
            )
        self.device_name = f"{devices[0].name} {devices[0].serial}"
        self._serial = str(devices[0].serial)
        try:
            self._open(RS)
            self._open_motion()
        except BaseException:
            self._release()
            raise

    def _open(self, RS) -> None:
        o3d, s = self._o3d, self.settings
        self._rs = RS()
        cfg = o3d.t.io.RealSenseSensorConfig(sensor_config_map(s))
        with _quiet(o3d):
            try:
                ok = self._rs.init_sensor(cfg, 0)
            except Exception as e:
                ok, why = False, " ".join(str(e).split())
            else:
                why = "init_sensor returned False"
        if not ok:
            raise SensorError(
                f"{BACKEND}: {self.device_name} rejected {s.width}x{s.height}@{s.fps} "
                f"{s.color_format} ({why}); see RealSenseSensor.list_devices() for valid modes; {HINT}"
            )
        if not self._rs.start_capture(False):
            raise SensorError(f"{BACKEND}: {self.device_name}: start_capture failed; {HINT}")
        self._capturing = True
        md = self._rs.get_metadata()
        self._md_color_format = str(md.color_format) or s.color_format
        self._depth_scale = float(md.depth_scale)
        self._intrinsics = intrinsics_from_metadata(md)
        if (self._intrinsics.width, self._intrinsics.height) != (s.width, s.height):
            raise SensorError(
                f"{BACKEND}: device streams colour at {self._intrinsics.width}x{self._intrinsics.height}, "
                f"not the configured {s.width}x{s.height}"
            )
        self.locks["exposure"] = (
            "not locked: Open3D's RealSenseSensor exposes no camera controls; exposure not recorded"
        )
        self.locks["white_balance"] = (
            "not locked: Open3D's RealSenseSensor exposes no camera controls"
        )

    def _open_motion(self) -> None:
        """The motion module's accelerometer through pyrealsense2 (see the module docstring)."""
        rs = self._rs2
        if rs is None:
            try:
                import pyrealsense2 as rs
            except ImportError:
                self.locks["imu"] = "none: pyrealsense2 is not installed (frames carry no gravity)"
                return
        try:
            dev = next(d for d in rs.context().query_devices()
                       if d.get_info(rs.camera_info.serial_number) == self._serial)
            motion = dev.first_motion_sensor()
            accel = next(p for p in motion.get_stream_profiles() if p.stream_type() == rs.stream.accel)
            color = next(p for p in dev.first_color_sensor().get_stream_profiles()
                         if p.stream_type() == rs.stream.color)
            ext = accel.get_extrinsics_to(color)
            # rs2_extrinsics.rotation is column-major: p_color = R p_accel + t
            self._camera_from_imu = np.asarray(ext.rotation, np.float64).reshape(3, 3).T
            motion.open(accel)
            motion.start(self._on_motion)
        except Exception as e:  # StopIteration: no such device / profile; RuntimeError: no motion module
            self.locks["imu"] = f"none: frames carry no gravity ({' '.join(str(e).split())[:100] or type(e).__name__})"
            return
        self._motion = motion
        self.locks["imu"] = "motion module accelerometer: gravity per frame (colour camera axes)"

    def _on_motion(self, frame) -> None:
        """pyrealsense2's callback (its own thread): keep the accelerometer's reading."""
        d = frame.as_motion_frame().get_motion_data()
        with self._accel_lock:
            self._accel.append((d.x, d.y, d.z))

    def _gravity(self):
        """The mean accelerometer reading since the last frame as gravity in the colour camera's
        axes; the last one when none came; None without a motion module or before a reading."""
        if self._motion is None:
            return None
        with self._accel_lock:
            got, self._accel = self._accel, []
        self._accel_mean, g = mean_gravity(got, self._accel_mean, self._camera_from_imu)
        return g

    def _grab(self) -> RawFrame:
        im = self._rs.capture_frame(True, True)
        empty = im.is_empty() if hasattr(im, "is_empty") else False
        if empty:
            raise SensorError(
                f"{BACKEND}: no frame from {self.device_name} (capture_frame timed out); check the USB3 cable"
            )
        color = color_from_image(im.color, self._md_color_format)
        depth = depth_from_image(im.depth, self._depth_scale)
        if color.shape[:2] != depth.shape:
            raise SensorError(
                f"{BACKEND}: aligned depth {depth.shape[1]}x{depth.shape[0]} differs from colour "
                f"{color.shape[1]}x{color.shape[0]}"
            )
        return RawFrame(color, depth, timestamp_seconds(self._rs.get_timestamp()), None, {},
                        gravity=self._gravity())

    def _release(self) -> None:
        if self._motion is not None:
            for step in (self._motion.stop, self._motion.close):
                try:
                    step()
                except Exception:
                    pass
            self._motion = None
        if self._rs is not None and self._capturing:
            try:
                self._rs.stop_capture()
            except Exception:
                pass
        self._capturing = False
        self._rs = None


class _quiet:
    """Open3D verbosity at Error inside the block (enumerate/init print warnings otherwise)."""

    def __init__(self, o3d):
        self._cm = None
        util = getattr(o3d, "utility", None)
        if util is not None and hasattr(util, "VerbosityContextManager"):
            self._cm = util.VerbosityContextManager(util.VerbosityLevel.Error)

    def __enter__(self):
        if self._cm is not None:
            self._cm.__enter__()
        return self

    def __exit__(self, *exc):
        if self._cm is not None:
            self._cm.__exit__(*exc)
        return False


def open_realsense(**opts) -> RealSenseSensor:
    """open_sensor('realsense', **opts)."""
    return RealSenseSensor(load_settings(RealSenseSettings, BACKEND, opts))
