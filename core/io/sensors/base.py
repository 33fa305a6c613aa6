"""Live RGB-D sensors as frame sources: the base class every backend subclasses, the one error type,
the settings every backend shares (`SensorSettings`: image size, frame rate and their checks) and
the per-sensor settings loader (config/sensors/<name>.toml, read and type-checked by core.config's
code).

A live source yields the same `RGBDFrame`s as a recording (core.io.recordings): color (H, W, 3) uint8
sRGB in RGB order, depth (H, W) float32 metres registered to the colour camera with 0 = invalid
(values outside [TOL.depth_min_valid, TOL.depth_max_valid] become 0), timestamp in seconds of the
device clock (strictly increasing), the device's intrinsics, and the exposure where the device
reports it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from core.config import CONFIG_DIR, _build, _read_toml  # shared TOML reading and type checking
from core.config import _require as require  # shared key check: ConfigError naming the key
from core.errors import SensorError
from core.frames import Intrinsics, RGBDFrame, sanitize_depth
from core.io.recordings import FrameSource
from core.tolerances import TOL

#: frames in a row with a non-increasing (or non-finite) timestamp before read() gives up.
MAX_CONSECUTIVE_DROPS = 30
#: folder of the per-sensor settings files.
SENSOR_CONFIG_DIR = CONFIG_DIR / "sensors"


@dataclass
class RawFrame:
    """What a backend's `_grab()` returns; `LiveSource.read()` turns it into an `RGBDFrame`.

    color : (H, W, 3) uint8, sRGB, RGB channel order
    depth : (H, W) float32, metres (already scaled; sanitised again by read())
    timestamp : seconds, device clock
    exposure : relative exposure (exposure time x gain, device units; ratios between frames of one
        session are meaningful), None when the device reports none
    meta : per-frame extras (raw exposure time, ISO / gain, colour timestamp, ...)
    gravity : (3,) m/s^2 pointing down in the colour camera's axes, from the device's IMU; None
        without one
    """

    color: np.ndarray
    depth: np.ndarray
    timestamp: float
    exposure: float | None = None
    meta: dict = field(default_factory=dict)
    gravity: np.ndarray | None = None


def gravity_from_accel(accel, camera_from_imu=None) -> np.ndarray:
    """An accelerometer's reading (3,) m/s^2 in the IMU's axes (at rest the specific force, which
    points up) -> gravity (3,) float64 m/s^2 pointing down in the camera's axes;
    camera_from_imu : (3, 3) rotation or (4, 4) transform (identity when None)."""
    a = np.asarray(accel, dtype=np.float64).reshape(3)
    R = np.eye(3) if camera_from_imu is None else np.asarray(camera_from_imu, np.float64)[:3, :3]
    return -(R @ a)


def mean_gravity(readings, last, camera_from_imu=None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(mean, gravity): the mean of the accelerometer readings since the last frame (a list of
    (3,) m/s^2 in the IMU's axes), or `last` when none came; and its gravity in the camera's axes
    (`gravity_from_accel`), None before any reading (or a reading of 0)."""
    mean = np.mean(np.asarray(readings, np.float64), axis=0) if len(readings) else last
    if mean is None or np.linalg.norm(mean) < 1e-6:
        return mean, None
    return mean, gravity_from_accel(mean, camera_from_imu)


@dataclass(frozen=True)
class SensorSettings:
    """The keys every backend's settings have (config/sensors/<name>.toml): the colour image size,
    which registered depth shares, and the frame rate `fps`. A backend's settings are a frozen
    subclass that adds its own keys and declares `fps` among them (an int or a float, as its
    library takes it); its `validate(src)` runs `check_size` and `check_fps` with its own checks.
    """

    #: colour (and registered depth) image width, pixels.
    width: int = 640
    #: colour (and registered depth) image height, pixels.
    height: int = 480

    def check_size(self, src: str) -> None:
        require(self.width > 0 and self.height > 0, src, "width/height", "must be > 0 pixels")

    def check_fps(self, src: str) -> None:
        require(self.fps > 0, src, "fps", f"must be > 0, got {self.fps}")


class LiveSource(FrameSource):
    """A live sensor stream (subclass of core.io.recordings.FrameSource).

    How a live source differs from a recording (the contract for the frame loop):
    - `len(src)` raises TypeError (a stream has no length); `bool(src)` is True.
    - `src[i]` raises TypeError (no random access).
    - `frames(start=0, count=None, loop=False, realtime=False)` streams frames as the device
      delivers them until `count` frames have been yielded, `close()` is called, or the device
      fails (SensorError). `start` frames are read and dropped first. `loop` and `realtime` are
      accepted and have no effect: a live stream is endless and paced by the device.
      `iter(src)` is `src.frames()`.
    - `read()` returns the next frame, waiting at most `settings.timeout` seconds (SensorError).
    - `timestamps` holds the timestamps of the frames delivered so far ((n,) float64 s).
    - `intrinsics` is known once the constructor returns (it opens the device).
    - `frame.index` counts delivered frames 0, 1, 2, ...; timestamps strictly increase (a frame
      whose timestamp does not increase is dropped and counted in `dropped`; more than
      MAX_CONSECUTIVE_DROPS in a row is a SensorError).
    - `live` is True (recordings have no such attribute: use `getattr(src, "live", False)`).
    - `sensor` names the backend; `settings` is the resolved settings dataclass; `locks` says per
      camera control ("exposure", "white_balance") what was done ("locked ...", "not supported ...").
    - `recording_meta()` is the dict to pass as RecordingWriter(meta=...).
    - `close()` stops the streams and releases the device; it is idempotent.
    """

    format = "live"
    live = True
    sensor = "unknown"

    def __init__(self, settings: Any) -> None:
        super().__init__()
        self.settings = settings
        self.locks: dict[str, str] = {}
        self.device_name = ""
        self.dropped = 0
        self._ts: list[float] = []
        self._count = 0
        self._closed = False

    # -- the parts a backend implements ------------------------------------------------------------
    def _grab(self) -> RawFrame:  # pragma: no cover - abstract
        """Block (at most settings.timeout s) for the next synchronised colour + depth pair."""
        raise NotImplementedError

    def _release(self) -> None:  # pragma: no cover - abstract
        """Stop streams, close the device. Called once."""

    # -- FrameSource contract, live flavour --------------------------------------------------------
    def __len__(self) -> int:
        raise TypeError(f"{self.sensor}: a live sensor stream has no length")

    def __bool__(self) -> bool:
        return True

    def __getitem__(self, i: int) -> RGBDFrame:
        raise TypeError(f"{self.sensor}: a live sensor stream has no random access; use frames()")

    @property
    def timestamps(self) -> np.ndarray:
        """(n,) float64 seconds of the frames delivered so far."""
        return np.asarray(self._ts, dtype=np.float64)

    @property
    def closed(self) -> bool:
        return self._closed

    def read(self) -> RGBDFrame:
        """The next frame (see the class docstring)."""
        if self._closed:
            raise SensorError(f"{self.sensor}: the sensor is closed")
        for _ in range(MAX_CONSECUTIVE_DROPS + 1):
            raw = self._grab()
            t = float(raw.timestamp)
            if np.isfinite(t) and not (self._ts and t <= self._ts[-1]):
                break
            self.dropped += 1
        else:
            last = self._ts[-1] if self._ts else None
            raise SensorError(
                f"{self.sensor}: {MAX_CONSECUTIVE_DROPS + 1} frames in a row without an increasing "
                f"timestamp (last good {last!r}, got {t!r}); the device clock is not usable"
            )
        depth = sanitize_depth(raw.depth)
        depth[(depth < TOL.depth_min_valid) | (depth > TOL.depth_max_valid)] = 0.0
        frame = RGBDFrame(
            color=np.ascontiguousarray(raw.color, dtype=np.uint8),
            depth=depth,
            timestamp=t,
            intrinsics=self.intrinsics,
            index=self._count,
            exposure=None if raw.exposure is None else float(raw.exposure),
            meta=dict(raw.meta),
            gravity=raw.gravity,
        )
        self._ts.append(t)
        self._count += 1
        return frame

    def frames(
        self, start: int = 0, count: int | None = None, loop: bool = False, realtime: bool = False
    ) -> Iterator[RGBDFrame]:
        """Stream frames (see the class docstring); `start` frames are dropped first."""
        if start < 0:
            raise ValueError(f"start must be >= 0, got {start}")
        if count is not None and count < 0:
            raise ValueError(f"count must be >= 0, got {count}")
        for _ in range(start):
            if self._closed:
                return
            self.read()
        n = 0
        while not self._closed and (count is None or n < count):
            yield self.read()
            n += 1

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._release()

    def recording_meta(self) -> dict:
        """Extra meta.json keys for RecordingWriter: the backend, device, settings and locks."""
        return {
            "device": self.device_name,
            "sensor_settings": dataclasses.asdict(self.settings),
            "camera_controls": dict(self.locks),
            "timestamps": "device clock, seconds",
        }

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return (
            f"<{type(self).__name__} {self.sensor} {self.device_name!r} {state} read={self._count}>"
        )


def load_settings(
    cls, name: str, overrides: dict | None = None, user_file: str | Path | None = None
):
    """Settings dataclass `cls` from config/sensors/<name>.toml, then `user_file`, then `overrides`
    (keyword options of open_sensor). Unknown keys and wrong types raise ConfigError naming the key
    and where it came from; then `validate(src)` of the dataclass runs."""
    s = cls()
    path = SENSOR_CONFIG_DIR / f"{name}.toml"
    if path.is_file():
        s = _build(cls, _read_toml(path), s, str(path))
    if user_file is not None:
        s = _build(cls, _read_toml(Path(user_file)), s, str(user_file))
    src = f"open_sensor({name!r}) options"
    if overrides:
        s = _build(cls, dict(overrides), s, src)
    s.validate(src)
    return s


def check_intrinsics(intr: Intrinsics, backend: str) -> Intrinsics:
    """Validate intrinsics read from a device; an absurd value is a SensorError naming the backend."""
    try:
        return intr.validate(f"{backend}: device intrinsics")
    except ValueError as e:
        raise SensorError(str(e)) from None
