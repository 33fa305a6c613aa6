"""Synthetic-sequence generation: time per frame and size on disk per sequence and albedo variant.

Usage: .venv/bin/python benchmarks/bench_synth.py [--frames 300] [--size 640x480]
       [--names static,cam-move,...] [--albedos uniform,varied] [--json out.json]
Writes into a temporary folder (deleted afterwards), never into the cache. Prints a table and JSON.
The one-off static transfer precompute (cached on disk afterwards) is reported separately.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app import args as argtypes  # noqa: E402
from core import synth  # noqa: E402
from core.synth import truth as ST  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=argtypes.count, default=300)
    ap.add_argument("--size", type=argtypes.size, default="640x480")
    ap.add_argument("--names", type=argtypes.names(synth.SEQUENCES, "sequence"), default=",".join(synth.SEQUENCES))
    ap.add_argument("--albedos", type=argtypes.names(synth.ALBEDOS, "albedo"), default=",".join(synth.ALBEDOS))
    ap.add_argument("--json", default=None, help="also write the JSON here")
    a = ap.parse_args(argv)
    size = a.size
    names = a.names
    albedos = a.albedos

    t0 = time.perf_counter()
    st = ST._static_state()
    precompute_s = time.perf_counter() - t0

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            for alb in albedos:
                out = Path(tmp) / f"{name}-{alb}"
                t = time.perf_counter()
                synth.generate(name, out, alb, a.frames, size, seed=0, progress=False)
                wall = time.perf_counter() - t
                stats = json.loads((out / "synth.json").read_text())
                rows.append(
                    {
                        "sequence": name,
                        "albedo": alb,
                        "frames": a.frames,
                        "size": list(size),
                        "wall_s": round(wall, 3),
                        "ms_per_frame": round(1000 * wall / a.frames, 1),
                        "mb": round(stats["bytes"] / 1e6, 2),
                        "mb_per_frame": round(stats["bytes"] / 1e6 / a.frames, 3),
                    }
                )
    total = sum(r["wall_s"] for r in rows)
    full = 14 * 300 * (total / max(1, sum(r["frames"] for r in rows)))
    result = {
        "benchmark": "synth",
        "static_transfer_s": round(precompute_s, 2),
        "static_vertices": int(len(st.T)),
        "rays_per_vertex": int(len(st.dirs)),
        "rows": rows,
        "total_s": round(total, 2),
        "extrapolated_14x300_min": round(full / 60, 1),
    }
    print(
        f"static transfer: {precompute_s:.1f} s ({len(st.T)} vertices x {len(st.dirs)} rays;"
        " 0 when loaded from the cache)"
    )
    print(f"{'sequence':<14}{'albedo':<9}{'frames':>7}{'ms/frame':>10}{'MB':>9}{'MB/frame':>10}")
    for r in rows:
        print(
            f"{r['sequence']:<14}{r['albedo']:<9}{r['frames']:>7}{r['ms_per_frame']:>10.1f}"
            f"{r['mb']:>9.2f}{r['mb_per_frame']:>10.3f}"
        )
    print(
        f"total {total:.1f} s; all 14 variants x 300 frames at this rate: "
        f"{result['extrapolated_14x300_min']} min"
    )
    print(json.dumps(result))
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
