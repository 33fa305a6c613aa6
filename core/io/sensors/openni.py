"""OpenNI2 sensors (Kinect v1, Asus Xtion, Orbbec Astra) through the `openni` PyPI bindings
(`from openni import openni2`) and the system libOpenNI2 (Debian: libopenni2-0).

The bindings load `libOpenNI2.so` from a directory given to `openni2.initialize(dir)`, but Debian
ships only `libOpenNI2.so.0` (the unversioned name comes with the -dev package) and the library
looks for its drivers in `<dir of the loaded library>/OpenNI2/Drivers`. `find_library_dir` looks in
the known directories; when only the `.so.0` exists it makes a private directory (under
~/.cache/probeless/openni2) holding `libOpenNI2.so -> .../libOpenNI2.so.0` and
`OpenNI2 -> .../OpenNI2` (the drivers) and initialises from there.

Conversion (pure functions, unit-tested with fakes): depth registered to colour
(IMAGE_REGISTRATION_DEPTH_TO_COLOR), DEPTH_1_MM (or DEPTH_100_UM) -> float32 metres, intrinsics
from the colour stream's horizontal / vertical field of view (radians) at the colour resolution,
frame timestamps in device microseconds -> seconds, RGB888 colour (already RGB order).
Auto exposure and auto white balance run for `warmup_frames` frames and are then switched off
(the camera keeps the values it settled on), or set from `exposure` / `gain` when given.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.frames import Intrinsics
from core.io.sensors.base import (
    LiveSource,
    RawFrame,
    SensorError,
    SensorSettings,
    check_intrinsics,
    load_settings,
    require,
)

BACKEND = "openni"
LIB_NAME = "libOpenNI2.so"
LIB_SONAME = "libOpenNI2.so.0"
#: directories searched for libOpenNI2 (after settings.library_dirs and $OPENNI2_REDIST64/$OPENNI2_REDIST).
KNOWN_LIB_DIRS = (
    "/usr/lib/x86_64-linux-gnu",
    "/usr/lib/aarch64-linux-gnu",
    "/usr/lib/arm-linux-gnueabihf",
    "/usr/lib",
    "/usr/local/lib",
    "/usr/lib64",
    "/lib",
    "/opt/OpenNI2/Redist",
)
HINT = "check the USB cable, udev rules, and that libopenni2-0 is installed"


@dataclass(frozen=True)
class OpenNISettings(SensorSettings):
    """config/sensors/openni.toml."""

    #: frames per second (both streams).
    fps: int = 30
    #: register depth to colour (IMAGE_REGISTRATION_DEPTH_TO_COLOR); required by the pipeline.
    registration: bool = True
    #: hardware depth/colour frame sync.
    frame_sync: bool = True
    #: mirror the images (OpenNI devices default to mirrored on some firmware); false = true view.
    mirror: bool = False
    #: switch auto exposure off after the warm-up (light estimation needs a fixed response).
    lock_exposure: bool = True
    #: switch auto white balance off after the warm-up.
    lock_white_balance: bool = True
    #: frames read with auto exposure on before locking (lets it settle), frames.
    warmup_frames: int = 30
    #: manual exposure in device units, applied after locking when > 0 (0 = keep the settled value).
    exposure: int = 0
    #: manual gain in device units (100 = unity on PS1080), applied when > 0.
    gain: int = 0
    #: longest wait for one frame, seconds.
    timeout: float = 2.0
    #: colour and depth frames further apart than this are re-read to pair them, seconds.
    max_pair_dt: float = 0.020
    #: device URI (empty = first device); an .oni file path plays a recording through the driver.
    uri: str = ""
    #: extra directories searched first for libOpenNI2, separated by ":" (os.pathsep).
    library_dirs: str = ""

    def validate(self, src: str) -> None:
        self.check_size(src)
        self.check_fps(src)
        require(self.warmup_frames >= 0, src, "warmup_frames", "must be >= 0")
        require(self.exposure >= 0, src, "exposure", "must be >= 0 (0 = keep the settled value)")
        require(self.gain >= 0, src, "gain", "must be >= 0 (0 = keep the settled value)")
        require(self.timeout > 0, src, "timeout", f"must be > 0 seconds, got {self.timeout}")
        require(self.max_pair_dt > 0, src, "max_pair_dt", "must be > 0 seconds")


# ---------------------------------------------------------------------------------------------
# Conversion (pure, tested with fakes)
# ---------------------------------------------------------------------------------------------


def intrinsics_from_fov(hfov: float, vfov: float, width: int, height: int) -> Intrinsics:
    """Pinhole intrinsics from full horizontal / vertical fields of view (radians) of an image of
    width x height pixels: fx = (W / 2) / tan(hfov / 2), principal point at the image centre in the
    pixel-centre convention (cx = (W - 1) / 2)."""
    if not (0 < hfov < math.pi and 0 < vfov < math.pi):
        raise SensorError(
            f"{BACKEND}: device reports an implausible field of view ({hfov!r}, {vfov!r}) rad"
        )
    fx = (width / 2.0) / math.tan(hfov / 2.0)
    fy = (height / 2.0) / math.tan(vfov / 2.0)
    return check_intrinsics(
        Intrinsics(fx, fy, (width - 1) / 2.0, (height - 1) / 2.0, width, height), BACKEND
    )


def depth_scale_of(pixel_format, openni2) -> float:
    """Metres per raw depth unit for an OpenNI depth pixel format."""
    if pixel_format == openni2.PIXEL_FORMAT_DEPTH_1_MM:
        return 1e-3
    if pixel_format == openni2.PIXEL_FORMAT_DEPTH_100_UM:
        return 1e-4
    raise SensorError(
        f"{BACKEND}: unsupported depth pixel format {pixel_format!r} (want DEPTH_1_MM)"
    )


def _plane(
    buf, height: int, width: int, stride_bytes: int, itemsize: int, channels: int
) -> np.ndarray:
    """(H, W[, C]) view of a row-strided buffer (ctypes array or bytes), copied."""
    a = np.frombuffer(buf, dtype=np.uint8 if itemsize == 1 else np.uint16)
    row = stride_bytes // itemsize if stride_bytes else width * channels
    if row < width * channels or a.size < row * height:
        raise SensorError(
            f"{BACKEND}: frame buffer of {a.size} values is too small for {width}x{height}x{channels} "
            f"(row of {row})"
        )
    img = a[: row * height].reshape(height, row)[:, : width * channels]
    return np.array(img.reshape(height, width, channels) if channels > 1 else img)


def depth_from_frame(frame, scale_m: float) -> np.ndarray:
    """OpenNI depth VideoFrame -> (H, W) float32 metres (raw x scale_m; 0 stays 0 = invalid)."""
    raw = _plane(frame.get_buffer_as_uint16(), frame.height, frame.width, frame.stride, 2, 1)
    return raw.astype(np.float32) * np.float32(scale_m)


def color_from_frame(frame) -> np.ndarray:
    """OpenNI RGB888 VideoFrame -> (H, W, 3) uint8 sRGB, RGB order (OpenNI delivers RGB)."""
    return _plane(frame.get_buffer_as_uint8(), frame.height, frame.width, frame.stride, 1, 3)


def timestamp_seconds(device_us: int) -> float:
    """OpenNI frame timestamp (device microseconds) -> seconds."""
    return float(device_us) * 1e-6


# ---------------------------------------------------------------------------------------------
# Library location
# ---------------------------------------------------------------------------------------------


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "probeless" / "openni2"


def candidate_dirs(extra: tuple[str, ...] = ()) -> list[str]:
    dirs = list(extra)
    for env in ("OPENNI2_REDIST64", "OPENNI2_REDIST"):
        if os.environ.get(env):
            dirs.append(os.environ[env])
    dirs += [d for d in KNOWN_LIB_DIRS if d not in dirs]
    return dirs


def find_library_dir(dirs: list[str], cache_dir: Path | None = None) -> str | None:
    """A directory holding `libOpenNI2.so` for openni2.initialize(): the first of `dirs` that has
    it, else a private directory of symlinks to the first `libOpenNI2.so.0` found (and its
    OpenNI2/ drivers folder), else None."""
    for d in dirs:
        if os.path.isfile(os.path.join(d, LIB_NAME)):
            return d
    for d in dirs:
        so0 = os.path.join(d, LIB_SONAME)
        if not os.path.isfile(so0):
            continue
        priv = cache_dir or _cache_dir()
        try:
            priv.mkdir(parents=True, exist_ok=True)
        except OSError:
            priv = Path(tempfile.mkdtemp(prefix="probeless-openni2-"))
        _symlink(priv / LIB_NAME, so0)
        drivers = os.path.join(d, "OpenNI2")
        if os.path.isdir(drivers):
            _symlink(priv / "OpenNI2", drivers)
        return str(priv)
    return None


def _symlink(link: Path, target: str) -> None:
    if link.is_symlink() and os.readlink(link) == target:
        return
    tmp = link.with_name(f".{link.name}.{os.getpid()}.tmp")
    if tmp.is_symlink() or tmp.exists():
        tmp.unlink()
    os.symlink(target, tmp)
    os.replace(tmp, link)


# ---------------------------------------------------------------------------------------------
# The source
# ---------------------------------------------------------------------------------------------


def _import_openni2():
    try:
        from openni import openni2
    except ImportError as e:
        raise SensorError(
            f"{BACKEND}: the 'openni' Python bindings are not installed ({e}); pip install openni"
        ) from None
    return openni2


class OpenNISensor(LiveSource):
    """A live OpenNI2 device (see the module docstring). `openni2` is the bindings module (tests
    pass a fake with the same names); `cache_dir` is where the private library symlinks go."""

    sensor = BACKEND

    def __init__(
        self, settings: OpenNISettings | None = None, openni2=None, cache_dir: Path | None = None
    ):
        super().__init__(settings or load_settings(OpenNISettings, BACKEND))
        s: OpenNISettings = self.settings
        self._ni = ni = openni2 or _import_openni2()
        self._device = self._depth = self._color = None
        dirs = candidate_dirs(tuple(d for d in s.library_dirs.split(os.pathsep) if d))
        lib_dir = find_library_dir(dirs, cache_dir)
        looked = f"looked for {LIB_NAME}/{LIB_SONAME} in {', '.join(dirs)}"
        if lib_dir is None:
            raise SensorError(f"{BACKEND}: libOpenNI2 not found ({looked}); {HINT}")
        try:
            ni.initialize(lib_dir)
        except Exception as e:  # the bindings raise InitializationError with a multi-line text
            why = " ".join(str(e).split())
            raise SensorError(
                f"{BACKEND}: OpenNI2 could not be loaded from {lib_dir} ({why}); {HINT}"
            ) from None
        self.library_dir = lib_dir
        try:
            uris = list(ni.Device.enumerate_uris()) if not s.uri else [s.uri]
            if not uris:
                lib = os.path.realpath(os.path.join(lib_dir, LIB_NAME))
                raise SensorError(
                    f"{BACKEND}: no OpenNI2 device found (libOpenNI2 found at {lib}, drivers in "
                    f"{os.path.realpath(os.path.join(lib_dir, 'OpenNI2', 'Drivers'))}; looked for devices via "
                    f"openni2.Device.enumerate_uris/open_any: none); {HINT}"
                )
            try:
                self._device = ni.Device.open_file(s.uri) if s.uri else ni.Device.open_any()
            except Exception as e:
                raise SensorError(
                    f"{BACKEND}: OpenNI2 device {uris[0]!r} found but could not be opened "
                    f"({' '.join(str(e).split())}); {HINT} (permissions: the udev rules of libopenni2-0)"
                ) from None
            self._configure()
        except BaseException:
            self._release()
            raise

    # -- set-up ----------------------------------------------------------------------------------
    def _pick_mode(self, sensor_type, pixel_formats, what: str):
        s: OpenNISettings = self.settings
        info = self._device.get_sensor_info(sensor_type)
        if info is None:
            raise SensorError(f"{BACKEND}: the device has no {what} sensor")
        modes = list(info.videoModes)
        for pf in pixel_formats:
            for m in modes:
                if (m.resolutionX, m.resolutionY, m.fps, m.pixelFormat) == (
                    s.width,
                    s.height,
                    s.fps,
                    pf,
                ):
                    return m
        have = ", ".join(sorted({f"{m.resolutionX}x{m.resolutionY}@{m.fps}" for m in modes}))
        raise SensorError(
            f"{BACKEND}: {what} mode {s.width}x{s.height}@{s.fps} not offered by the device "
            f"(it offers {have}); set width/height/fps in config/sensors/openni.toml"
        )

    def _configure(self) -> None:
        ni, s, dev = self._ni, self.settings, self._device
        try:
            info = dev.get_device_info()
            self.device_name = f"{_s(info.vendor)} {_s(info.name)}".strip()
        except Exception:
            self.device_name = "OpenNI2 device"
        self._depth = dev.create_depth_stream()
        self._color = dev.create_color_stream()
        if self._depth is None or self._color is None:
            raise SensorError(f"{BACKEND}: {self.device_name} lacks a depth or a colour stream")
        dmode = self._pick_mode(
            ni.SENSOR_DEPTH, (ni.PIXEL_FORMAT_DEPTH_1_MM, ni.PIXEL_FORMAT_DEPTH_100_UM), "depth"
        )
        cmode = self._pick_mode(ni.SENSOR_COLOR, (ni.PIXEL_FORMAT_RGB888,), "colour")
        self._depth.set_video_mode(dmode)
        self._color.set_video_mode(cmode)
        self._depth_scale = depth_scale_of(dmode.pixelFormat, ni)
        for st in (self._depth, self._color):
            try:
                st.set_mirroring_enabled(bool(s.mirror))
            except Exception:
                pass
        if s.registration:
            mode = ni.IMAGE_REGISTRATION_DEPTH_TO_COLOR
            if not dev.is_image_registration_mode_supported(mode):
                raise SensorError(
                    f"{BACKEND}: {self.device_name} cannot register depth to colour "
                    f"(IMAGE_REGISTRATION_DEPTH_TO_COLOR unsupported); the pipeline needs registered depth"
                )
            dev.set_image_registration_mode(mode)
        if s.frame_sync:
            try:
                dev.set_depth_color_sync_enabled(True)
            except Exception:
                self.notes.append(
                    "depth/colour frame sync not supported; pairing by timestamp only"
                )
        self._depth.start()
        self._color.start()
        # registered depth lives in the colour camera: the colour stream's field of view
        self._intrinsics = intrinsics_from_fov(
            self._color.get_horizontal_fov(), self._color.get_vertical_fov(), s.width, s.height
        )
        self._exposure = None
        self._exposure_meta: dict = {}
        for _ in range(s.warmup_frames):
            self._grab()
        self._lock_camera()

    def _lock_camera(self) -> None:
        s: OpenNISettings = self.settings
        cam = getattr(self._color, "camera", None)
        if cam is None:
            self.locks["exposure"] = (
                "not supported by the device (no camera settings on the colour stream)"
            )
            self.locks["white_balance"] = "not supported by the device"
            return
        if s.lock_white_balance:
            self.locks["white_balance"] = _try(
                lambda: cam.set_auto_white_balance(False), "locked (auto off after warm-up)"
            )
        else:
            self.locks["white_balance"] = "auto (lock_white_balance = false)"
        if s.lock_exposure:
            msg = _try(lambda: cam.set_auto_exposure(False), "locked (auto off after warm-up)")
            if s.exposure > 0:
                msg = _try(lambda: cam.set_exposure(int(s.exposure)), f"manual {s.exposure}")
            if s.gain > 0:
                msg += "; " + _try(lambda: cam.set_gain(int(s.gain)), f"gain {s.gain}")
            self.locks["exposure"] = msg
            exp, gain = _int_or_0(cam.get_exposure), _int_or_0(cam.get_gain)
            if exp > 0:
                self._exposure = exp * (gain / 100.0 if gain > 0 else 1.0)
                self._exposure_meta = {"exposure_device_units": exp, "gain_device_units": gain}
        else:
            self.locks["exposure"] = "auto (lock_exposure = false); exposure not recorded"

    # -- frames ----------------------------------------------------------------------------------
    def _read(self, stream, what: str):
        ni = self._ni
        ready = ni.wait_for_any_stream([stream], self.settings.timeout)
        if ready is None:
            raise SensorError(
                f"{BACKEND}: no {what} frame from {self.device_name} within {self.settings.timeout} s; "
                f"check the USB cable and power"
            )
        return stream.read_frame()

    def _grab(self) -> RawFrame:
        s: OpenNISettings = self.settings
        d = self._read(self._depth, "depth")
        c = self._read(self._color, "colour")
        for _ in range(4):  # pair by timestamp: re-read whichever stream lags
            dt = timestamp_seconds(d.timestamp) - timestamp_seconds(c.timestamp)
            if abs(dt) <= s.max_pair_dt:
                break
            if dt > 0:
                c = self._read(self._color, "colour")
            else:
                d = self._read(self._depth, "depth")
        if (d.width, d.height) != (s.width, s.height) or (c.width, c.height) != (s.width, s.height):
            raise SensorError(
                f"{BACKEND}: frames {d.width}x{d.height} (depth) / {c.width}x{c.height} (colour) differ "
                f"from the configured {s.width}x{s.height}"
            )
        depth = depth_from_frame(d, self._depth_scale)
        color = color_from_frame(c)
        meta = {"color_timestamp": timestamp_seconds(c.timestamp), **self._exposure_meta}
        return RawFrame(color, depth, timestamp_seconds(d.timestamp), self._exposure, meta)

    def _release(self) -> None:
        for st in (self._depth, self._color):
            if st is not None:
                try:
                    st.stop()
                    st.close()
                except Exception:
                    pass
        if self._device is not None:
            try:
                self._device.close()
            except Exception:
                pass
        self._depth = self._color = self._device = None


def _s(v) -> str:
    return v.decode(errors="replace") if isinstance(v, bytes) else str(v)


def _try(fn, ok: str) -> str:
    try:
        fn()
        return ok
    except Exception as e:
        return f"not supported by the device ({' '.join(str(e).split())})"


def _int_or_0(getter) -> int:
    try:
        return int(getter())
    except Exception:
        return 0


def open_openni(**opts) -> OpenNISensor:
    """open_sensor('openni', **opts): settings from config/sensors/openni.toml overridden by opts."""
    return OpenNISensor(load_settings(OpenNISettings, BACKEND, opts))
