"""End-to-end FPS of the live loop on a recording (issue 7's benchmark), and capture in a thread
against capture in a process.

    .venv/bin/python benchmarks/bench_live.py [--rec PATH] [--frames 40] [--method ART4]
        [--size 640x480] [--schedules every-frame,stagger3] [--json out.json]

Without --rec it uses the synthetic `cam-move` (varied albedo) sequence at --size. Modes:
serial (read then process, as fast as possible: the pipeline's own FPS, with the per-stage
median ms), clocked (at the recorded 30 fps, the frame due now read on demand: what
`probeless play --realtime` and the window do with a recording), thread and process (paced at
30 fps in a capture thread / child process, every frame read and decoded, the newest wins: what
a live sensor does): processed FPS and frames dropped. Each mode runs once per --schedules entry
(core.config.SCHEDULES). FPS is sustained: the frames after the 10th over their wall time; p50 and
p90 are the times between frames from the 10th on (a schedule that bunches its slow stages on one
frame shows a p90 well above its p50).
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app import args as argtypes  # noqa: E402
from app.capture import ClockedFrames, ProcessGrabber, ThreadGrabber  # noqa: E402
from app.pipeline import Pipeline  # noqa: E402
from app.runs import SUSTAINED_FROM, frame_timing  # noqa: E402
from core.config import METHODS, SCHEDULES, load_config, parse_overrides  # noqa: E402
from core.io.recordings import open_recording  # noqa: E402
from core.scene.spec import load_scene_spec  # noqa: E402

#: how frames reach the pipeline: read in the loop, at the recorded pace, from a thread, from a process
MODES = ("serial", "clocked", "thread", "process")




def run(mode: str, path: str, frames: int, method: str, schedule: str = "every-frame",
        overrides: dict | None = None) -> dict:
    src = open_recording(path)
    n = min(frames, len(src))
    cfg = load_config(overrides={**(overrides or {}), "method": method, "schedule": schedule})
    pipe = Pipeline(cfg, src.intrinsics,
                    load_scene_spec("single"), poses="track", render=True)
    pipe.step(src[0])  # warm-up: shader compilation, first allocation
    mss = []
    grab = None
    t0 = time.perf_counter()
    if mode == "serial":
        it = src.frames(start=1, count=n - 1)
    elif mode == "clocked":
        grab = ClockedFrames(src, start=1, count=n - 1)
        it = grab
    elif mode == "thread":
        grab = ThreadGrabber(src.frames(start=1, count=n - 1, realtime=True))
        it = grab
    else:
        grab = ProcessGrabber(functools.partial(open_recording, path), start=1, count=n - 1,
                              realtime=True)
        it = grab
    done, ends = 0, []
    for f in it:
        r = pipe.step(f)
        mss.append(r.ms)
        ends.append(time.perf_counter())
        done += 1
    wall = time.perf_counter() - t0
    if isinstance(grab, ProcessGrabber):
        grab.close()
    med = {k: float(np.median([m.get(k, 0.0) for m in mss])) for k in mss[0]} if mss else {}
    sustained, dt = frame_timing(ends) or (done / wall, {"p50": 0.0, "p90": 0.0})
    return {"mode": mode, "schedule": schedule, "processed": done, "offered": n - 1,
            "dropped": getattr(grab, "dropped", 0), "fps": sustained, "fps_all": done / wall,
            "p50_ms": dt["p50"], "p90_ms": dt["p90"], "wall_s": wall, "median_ms": med}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rec")
    ap.add_argument("--frames", type=argtypes.count, default=40)
    ap.add_argument("--method", default="ART4", choices=sorted(METHODS))
    ap.add_argument("--size", type=argtypes.size, default="640x480")
    ap.add_argument("--modes", type=argtypes.names(MODES, "mode"), default=",".join(MODES))
    ap.add_argument("--schedules", type=argtypes.names(tuple(SCHEDULES), "schedule"), default="every-frame")
    ap.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                    help="config override, e.g. --set reconstruction.carry_raycast=false (repeatable)")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    path = a.rec
    if path is None:
        from core.synth import ensure_sequence

        path = str(ensure_sequence("cam-move", "varied", max(a.frames, 40), a.size, 0))
    overrides = parse_overrides(a.set)
    rows = [run(m, path, a.frames, a.method, s, overrides) for s in a.schedules for m in a.modes]
    stages = ("track", "integrate", "raycast", "gbuffer", "rt", "light", "render", "total")
    print(f"recording {path}, {a.method}; FPS sustained from frame {SUSTAINED_FROM}, stage ms medians")
    print(f"{'schedule':<12}{'mode':<9}{'FPS':>6}{'p50':>6}{'p90':>6}{'proc':>6}{'drop':>6} "
          + " ".join(f"{s:>9}" for s in stages))
    for r in rows:
        print(f"{r['schedule']:<12}{r['mode']:<9}{r['fps']:>6.2f}{r['p50_ms']:>6.0f}{r['p90_ms']:>6.0f}"
              f"{r['processed']:>6}{r['dropped']:>6} "
              + " ".join(f"{r['median_ms'].get(s, 0):>9.1f}" for s in stages))
    out = {"recording": path, "method": a.method, "rows": rows}
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
