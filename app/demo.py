"""`probeless demo`: the interior-shopping demo on the bundled recording.

Headless (no display, or --headless): runs the bundled recording and writes the AR frames (MP4 and
PNG), the environment map (EXR + PNG), the light JSON and a summary to the output folder. With a
display it opens the live window on the same recording.
"""

from __future__ import annotations

import json
from pathlib import Path

from core.config import ROOT, Config

SAMPLE = ROOT / "recordings" / "sample"
SCENE = "shop"


def run_demo(cfg: Config, out_dir="out/demo", headless=True, start=0, count=None) -> dict:
    from app.cli import UserError
    from core.io.recordings import open_recording

    if not SAMPLE.is_dir():
        raise UserError(f"the bundled recording is missing at {SAMPLE} (regenerate: scripts/make_sample.sh)")
    source = open_recording(SAMPLE)
    if not headless:
        from app.live import run_window

        return run_window(cfg, source, scene=SCENE, start=start, count=count, realtime=True,
                          poses="track", loop=True)
    from app.playback import play

    out = Path(out_dir)
    print(f"demo: playing the bundled recording {SAMPLE.relative_to(ROOT)} ({len(source)} frames, "
          f"{source.intrinsics.width}x{source.intrinsics.height}) headless with {cfg.method}; "
          f"scene '{SCENE}' on the detected floor")
    summary = play(source, cfg, scene=SCENE, headless=True, out_dir=out, start=start, count=count,
                   poses="track", envmap_dir=out)
    summary["video"] = str(out / "ar.mp4")
    summary["light_json"] = str(out / "light.json")
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    summary["summary"] = str(out / "summary.json")
    return summary
