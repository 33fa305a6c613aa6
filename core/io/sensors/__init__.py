"""Live RGB-D sensors behind the recordings' frame-source interface.

`open_sensor(name, **opts)` opens "openni" (Kinect v1 / Xtion / Astra through OpenNI2), "depthai"
(Luxonis OAK-D, depthai v3), "realsense" (Intel RealSense through Open3D) or "auto" (tries them in
that order) and returns a `LiveSource` (a core.io.recordings.FrameSource without a length: see its
docstring). Settings come from config/sensors/<name>.toml, overridden by `opts` (same keys; an
unknown key is a ConfigError naming it). With no device, or when a library is missing, the error
is a `SensorError` whose message is one line naming the backend, what was looked for, and what to
check; it comes within seconds. docs/SENSORS.md says which paths were never run on hardware.
"""

from __future__ import annotations

from core.io.sensors.base import LiveSource, RawFrame, SensorError, load_settings
from core.io.sensors.oak import open_depthai
from core.io.sensors.openni import open_openni
from core.io.sensors.realsense import open_realsense

#: backends in the order "auto" tries them.
BACKENDS = ("openni", "depthai", "realsense")

__all__ = ["BACKENDS", "LiveSource", "RawFrame", "SensorError", "load_settings", "open_sensor"]


def _opener(name: str):
    if name == "openni":
        return open_openni
    if name == "depthai":
        return open_depthai
    if name == "realsense":
        return open_realsense
    raise SensorError(f"unknown sensor {name!r} (choose auto, {', '.join(BACKENDS)})")


def open_sensor(name: str = "auto", **opts) -> LiveSource:
    """Open a live sensor. `name`: "auto" | "openni" | "depthai" | "realsense"; `opts` override the
    backend's settings (with "auto", only options every backend knows may be given, e.g. width,
    height, fps). Raises SensorError (one line) when no device can be opened; with "auto" the line
    holds every backend's reason, separated by " | "."""
    name = str(name).lower()
    if name != "auto":
        return _opener(name)(**opts)
    reasons = []
    for b in BACKENDS:
        try:
            return _opener(b)(**opts)
        except SensorError as e:
            reasons.append(str(e))
    raise SensorError("auto: no sensor could be opened: " + " | ".join(reasons))
