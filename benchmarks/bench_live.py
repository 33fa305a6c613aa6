"""End-to-end FPS of the live loop on a recording (issue 7's benchmark), and capture in a thread
against capture in a process.

    .venv/bin/python benchmarks/bench_live.py [--rec PATH] [--frames 40] [--method ART4]
        [--size 640x480] [--json out.json]

Without --rec it uses the synthetic `cam-move` (varied albedo) sequence at --size. Modes:
serial (read then process, as fast as possible: the pipeline's own FPS, with the per-stage
median ms), clocked (at the recorded 30 fps, the frame due now read on demand: what
`probeless play --realtime` and the window do with a recording), thread and process (paced at
30 fps in a capture thread / child process, every frame read and decoded, the newest wins: what
a live sensor does): processed FPS and frames dropped.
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
from core.config import METHODS, load_config  # noqa: E402
from core.io.recordings import open_recording  # noqa: E402
from core.scene.spec import load_scene_spec  # noqa: E402

#: how frames reach the pipeline: read in the loop, at the recorded pace, from a thread, from a process
MODES = ("serial", "clocked", "thread", "process")


def run(mode: str, path: str, frames: int, method: str) -> dict:
    src = open_recording(path)
    n = min(frames, len(src))
    pipe = Pipeline(load_config(overrides={"method": method}), src.intrinsics,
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
    done = 0
    for f in it:
        r = pipe.step(f)
        mss.append(r.ms)
        done += 1
    wall = time.perf_counter() - t0
    if isinstance(grab, ProcessGrabber):
        grab.close()
    med = {k: float(np.median([m[k] for m in mss])) for k in mss[0]} if mss else {}
    return {"mode": mode, "processed": done, "offered": n - 1, "dropped": getattr(grab, "dropped", 0),
            "fps": done / wall, "wall_s": wall, "median_ms": med}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rec")
    ap.add_argument("--frames", type=argtypes.count, default=40)
    ap.add_argument("--method", default="ART4", choices=sorted(METHODS))
    ap.add_argument("--size", type=argtypes.size, default="640x480")
    ap.add_argument("--modes", type=argtypes.names(MODES, "mode"), default=",".join(MODES))
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    path = a.rec
    if path is None:
        from core.synth import ensure_sequence

        path = str(ensure_sequence("cam-move", "varied", max(a.frames, 40), a.size, 0))
    rows = [run(m, path, a.frames, a.method) for m in a.modes]
    stages = ("track", "integrate", "raycast", "gbuffer", "rt", "light", "render", "total")
    print(f"recording {path}, {a.method}")
    print(f"{'mode':<9}{'FPS':>6}{'proc':>6}{'drop':>6} " + " ".join(f"{s:>9}" for s in stages))
    for r in rows:
        print(f"{r['mode']:<9}{r['fps']:>6.2f}{r['processed']:>6}{r['dropped']:>6} "
              + " ".join(f"{r['median_ms'].get(s, 0):>9.1f}" for s in stages))
    out = {"recording": path, "method": a.method, "rows": rows}
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
