"""Whether a worker thread could overlap the frame loop's Open3D stages with the rest: runs each
stage (fusion, the model raycast, mesh extraction) in a thread while the main thread ticks a
1 ms Python sleep loop, and prints how many ticks it got against the stage's wall time (a stage
that releases the GIL lets about one tick per millisecond through; one that holds it, none; pure
Python at most one per switch interval, 5 ms).

    .venv/bin/python benchmarks/bench_gil.py [--frames 20] [--size 640x480]
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app import args as argtypes  # noqa: E402
from core.config import load_config  # noqa: E402
from core.io.recordings import open_recording  # noqa: E402
from core.reconstruction import Reconstruction  # noqa: E402
from core.synth import ensure_sequence  # noqa: E402


def ticks_during(fn) -> tuple[float, int]:
    """(ms fn took in a thread, 1 ms ticks the main thread got meanwhile)."""
    done = threading.Event()
    out = {}

    def work():
        t = time.perf_counter()
        fn()
        out["ms"] = (time.perf_counter() - t) * 1e3
        done.set()

    th = threading.Thread(target=work)
    n = 0
    th.start()
    while not done.is_set():
        time.sleep(0.001)
        n += 1
    th.join()
    return out["ms"], n


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=argtypes.count, default=20)
    ap.add_argument("--size", type=argtypes.size, default="640x480")
    a = ap.parse_args(argv)
    src = open_recording(ensure_sequence("cam-move", "varied", a.frames, a.size, 0, progress=False))
    rec = Reconstruction(load_config().reconstruction, src.intrinsics)
    for f in src.frames(count=a.frames - 1):
        rec.process(f)
    f = src[a.frames - 1]
    depth, color, *_ = rec._prepare(f)
    pose = rec.pose
    stages = {
        "integrate": lambda: rec.volume.integrate(depth, color, pose),
        "raycast_low": lambda: rec.raycaster.raycast_low(pose),
        "extract_mesh": lambda: rec.volume.extract_mesh(),
    }
    print(f"{'stage':<14}{'ms':>8}{'ticks':>7}  ticks per ms (about 1: GIL released; 0: held)")
    for name, fn in stages.items():
        ms, n = ticks_during(fn)
        print(f"{name:<14}{ms:>8.1f}{n:>7}  {n / max(ms, 1e-9):.2f}")


if __name__ == "__main__":
    main()
