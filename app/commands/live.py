"""`probeless live`: the live AR window on a sensor (or on a recording given as a path)."""

from __future__ import annotations

from pathlib import Path

from app.display import has_display, no_display
from app.inputs import load_cfg, open_source
from app.paths import DEMO_SCENE, SAMPLE
from app.window import run_window
from core.config import Config
from core.io.recordings import open_recording
from core.io.sensors import BACKENDS, SensorError, open_sensor


def run(args) -> int:
    cfg = load_cfg(args)
    return run_live(cfg, sensor=args.sensor, scene=args.scene, args=args)


def run_live(cfg: Config, sensor="auto", scene=None, args=None) -> int:
    """Open the sensor (or a recording path, read with the --intrinsics and --depth-scale of
    `args` when given) and run the window."""
    if not has_display():
        raise no_display()
    p = Path(sensor)
    if sensor not in ("auto", *BACKENDS) and p.exists():
        source = open_source(args, p) if args is not None else open_recording(p)
    else:
        try:
            source = open_sensor(sensor)
        except SensorError as e:
            if sensor == "auto":
                raise SensorError(f"{e}. To try the app without a camera: probeless live --sensor {SAMPLE}") from None
            raise
    try:
        run_window(cfg, source, scene=scene or DEMO_SCENE, realtime=True, loop=True,
                   hud_in_captures=bool(getattr(args, "hud_in_screenshots", False)))
    finally:
        source.close()
    return 0
