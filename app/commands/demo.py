"""`probeless demo`: the interior-shopping demo on the bundled recording.

Headless (no display, or --headless): runs the bundled recording and writes the AR frames (MP4 and
PNG), the environment map (EXR + PNG), the light JSON and a summary to the output folder. With a
display it opens the live window on the same recording.
"""

from __future__ import annotations

import json
from pathlib import Path

from app.commands.play import play
from app.display import has_display
from app.errors import UserError
from app.inputs import load_cfg
from app.paths import DEMO_SCENE, SAMPLE
from app.runs import print_summary
from app.window import run_window
from core.config import ROOT, Config
from core.io.recordings import open_recording


def run(args) -> int:
    cfg = load_cfg(args)
    headless = args.headless or not has_display()
    summary = run_demo(cfg, out_dir=args.out, headless=headless, start=args.start,
                       count=args.frames)
    print_summary(summary)
    return 0


def run_demo(cfg: Config, out_dir="out/demo", headless=True, start=0, count=None) -> dict:
    """The demo; returns its summary (headless: also written to out_dir/summary.json)."""
    if not SAMPLE.is_dir():
        raise UserError(f"the bundled recording is missing at {SAMPLE} (regenerate: scripts/make_sample.sh)")
    source = open_recording(SAMPLE)
    if not headless:
        return run_window(cfg, source, scene=DEMO_SCENE, start=start, count=count, realtime=True,
                          poses="track", loop=True)
    out = Path(out_dir)
    print(f"demo: playing the bundled recording {SAMPLE.relative_to(ROOT)} ({len(source)} frames, "
          f"{source.intrinsics.width}x{source.intrinsics.height}) headless with {cfg.method}; "
          f"scene '{DEMO_SCENE}' on the detected floor")
    summary = play(source, cfg, scene=DEMO_SCENE, headless=True, out_dir=out, start=start,
                   count=count, poses="track", envmap_dir=out)
    summary["video"] = str(out / "ar.mp4")
    summary["light_json"] = str(out / "light.json")
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    summary["summary"] = str(out / "summary.json")
    return summary
