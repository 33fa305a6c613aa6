"""Reconstruction benchmark: per-stage timings, memory, ATE / RPE, real-data tracking.

    .venv/bin/python benchmarks/bench_reconstruction.py [--frames N] [--quick] [--json OUT]
        [--size 640x480] [--compare-odometry]

- Synthetic sequences (core.synth.sequences.ensure_sequence, uniform albedo): ATE RMSE (Umeyama-aligned,
  rigid, the evo_ape --align definition; core.metrics.trajectory, agreement with evo tested) and
  RPE (1 frame) against groundtruth.txt; median ms per stage (track, integrate, raycast and their
  per-frame sum) at the given size; mesh extraction time and triangle count at the end.
- ../shared/data/open3d_redwood_sample against its trajectory.log (5 frames).
- ../shared/data/real_room_tum (17 pairs, no ground truth): how many frames track, and why the
  others did not (failure reasons as reported per frame).
- Peak memory: process peak RSS (ru_maxrss) and the voxel grid's bound (memory_bytes).
Prints a table and a JSON object (also written to --json). Timings depend on machine load.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from app import args as argtypes  # noqa: E402
from app.commands.track import track_recording  # noqa: E402
from core.config import ReconstructionConfig, load_config, parse_overrides  # noqa: E402
from core.io.recordings import open_recording  # noqa: E402
from core.metrics.trajectory import ate, rpe  # noqa: E402
from core.synth import SEQUENCES, ensure_sequence  # noqa: E402

SHARED = ROOT.parent / "shared" / "data"


def _gt(src) -> np.ndarray | None:
    P = [src[i].world_from_camera for i in range(len(src))]
    if any(p is None for p in P):
        return None
    return np.array(P)


def run_one(name: str, src, cfg: ReconstructionConfig, frames: int | None) -> dict:
    t0 = time.perf_counter()
    res = track_recording(src, cfg, progress=False, count=frames)
    wall = time.perf_counter() - t0
    rec = res.pop("reconstruction")
    t1 = time.perf_counter()
    mesh = rec.mesh()
    mesh_ms = (time.perf_counter() - t1) * 1e3
    out = {
        "name": name,
        "frames": res["frames"],
        "states": res["states"],
        "ms": {k: round(v, 1) for k, v in res["ms"].items()},
        "mesh_extract_ms": round(mesh_ms, 1),
        "mesh_triangles": int(mesh.triangle.indices.shape[0]) if "indices" in mesh.triangle else 0,
        "blocks": res["blocks"],
        "voxel_grid_bytes": res["memory_bytes"],
        "wall_s": round(wall, 2),
    }
    gt = None
    try:
        gt = _gt(src)
    except Exception:  # noqa: BLE001 - a recording without poses
        gt = None
    if gt is not None:
        gt = gt[: res["frames"]]
        ok = res["ok"]
        if ok.sum() >= 3:
            a = ate(gt[ok], res["poses"][ok])
            r = rpe(gt[ok], res["poses"][ok])
            out["ate_rmse_m"] = round(a["rmse"], 5)
            out["ate_max_m"] = round(a["max"], 5)
            out["rpe_trans_rmse_m"] = round(r["trans_rmse"], 5)
            out["rpe_rot_rmse_deg"] = round(float(np.degrees(r["rot_rmse"])), 4)
    fails = [(i, s, rsn) for i, (s, rsn) in enumerate(zip(res["state_per_frame"], res["reasons"])) if s in ("lost", "recovered")]
    out["failures"] = [{"frame": i, "state": s, "reason": rsn} for i, s, rsn in fails]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=argtypes.count, default=None, help="frames per synthetic sequence (default 300, quick 30)")
    ap.add_argument("--quick", action="store_true", help="two synthetic sequences, few frames")
    ap.add_argument("--size", type=argtypes.size, default="640x480")
    ap.add_argument("--json", default=None)
    ap.add_argument("--compare-odometry", action="store_true", help="also run cam-move with each odometry method")
    ap.add_argument("--sequences", type=argtypes.names(SEQUENCES, "sequence"), default=None,
                    help="comma-separated synthetic sequence names")
    ap.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                    help="config override, e.g. --set reconstruction.anchor_blend=0 (repeatable)")
    args = ap.parse_args(argv)
    w, h = args.size
    frames = args.frames or (30 if args.quick else 300)
    cfg = load_config(overrides=parse_overrides(args.set)).reconstruction
    rows = []
    names = list(SEQUENCES)
    if args.sequences:
        names = args.sequences
    elif args.quick:
        names = ["cam-move", "handheld"]
    for n in names:
        if ensure_sequence is None:
            break
        path = ensure_sequence(n, "uniform", frames, (w, h), 0, progress=False)
        rows.append(run_one(f"synth/{n}", open_recording(path), cfg, frames))
        print(json.dumps(rows[-1]), flush=True)
    if args.compare_odometry and ensure_sequence is not None:
        path = ensure_sequence("cam-move", "uniform", frames, (w, h), 0, progress=False)
        for m in ("point_to_plane", "hybrid", "intensity"):
            rows.append(run_one(f"odometry/{m}", open_recording(path), dataclasses.replace(cfg, odometry=m), frames))
            print(json.dumps(rows[-1]), flush=True)
    red = SHARED / "open3d_redwood_sample"
    if red.is_dir():
        rows.append(run_one("redwood_sample", open_recording(red), cfg, None))
        print(json.dumps(rows[-1]), flush=True)
    tum = SHARED / "real_room_tum"
    if tum.is_dir():
        rows.append(run_one("real_room_tum", open_recording(tum), cfg, None))
        print(json.dumps(rows[-1]), flush=True)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    result = {"size": [w, h], "frames": frames, "config": dataclasses.asdict(cfg), "runs": rows, "peak_rss_bytes": peak}
    hdr = f"{'run':24s} {'frames':>6s} {'lost':>5s} {'track':>7s} {'integ':>7s} {'rayc':>7s} {'t+i+r':>7s} {'mesh':>7s} {'ATE mm':>7s} {'RPE mm':>7s}"
    print()
    print(hdr)
    for r in rows:
        ms = r["ms"]
        print(
            f"{r['name']:24s} {r['frames']:6d} {r['states'].get('lost', 0):5d} {ms['track']:7.1f} {ms['integrate']:7.1f} "
            f"{ms['raycast']:7.1f} {ms['track+integrate+raycast']:7.1f} {r['mesh_extract_ms']:7.1f} "
            f"{r.get('ate_rmse_m', float('nan')) * 1e3:7.2f} {r.get('rpe_trans_rmse_m', float('nan')) * 1e3:7.2f}"
        )
    print(f"peak RSS {peak / 1e6:.0f} MB; voxel grid bound {rows[0]['voxel_grid_bytes'] / 1e6 if rows else 0:.0f} MB")
    print(json.dumps(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
