"""What the commands read from their arguments: the configuration, the recording, the scene.
A wrong value is an error naming it (ConfigError, UserError), before anything runs."""

from __future__ import annotations

from pathlib import Path

from app.errors import UserError
from core.config import (
    Config,
    get_method,
    get_schedule,
    load_config,
    parse_overrides,
)
from core.frames import Intrinsics
from core.io.recordings import FrameSource, open_recording
from core.scene.spec import load_scene_spec


def load_cfg(args) -> Config:
    """The configuration: config/default.toml < --config FILE < --set KEY=VALUE < --method and
    --schedule (live, play, demo)."""
    ov = parse_overrides(getattr(args, "set", []) or [])
    if getattr(args, "method", None):
        ov["method"] = get_method(args.method).name  # ConfigError listing the known presets
    if getattr(args, "schedule", None):
        ov["schedule"] = get_schedule(args.schedule).name
    return load_config(getattr(args, "config", None), ov)


def open_source(args, path=None) -> FrameSource:
    """The recording at `path` (default args.recording) with --intrinsics / --depth-scale."""
    path = path or args.recording
    if not Path(path).exists():
        raise UserError(f"recording not found: {path} (a folder in the native, TUM or Redwood layout)")
    intr = Intrinsics.load(args.intrinsics) if getattr(args, "intrinsics", None) else None
    return open_recording(path, intrinsics=intr, depth_scale=getattr(args, "depth_scale", None))


def check_scene(args) -> None:
    """A --scene that is given must load (ConfigError naming the file and the known scenes)."""
    if getattr(args, "scene", None):
        load_scene_spec(args.scene)
