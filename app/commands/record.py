"""`probeless record`: record a session from a live sensor in the native layout."""

from __future__ import annotations

from core.io.recorder import record
from core.io.sensors import open_sensor


def run(args) -> int:
    src = open_sensor(args.sensor)
    try:
        n = record(src, args.out, frames=args.frames, progress=True)
    finally:
        src.close()
    print(f"recorded {n} frames to {args.out}")
    return 0
