"""The two-rate loop's trade: each frame schedule (core.config.SCHEDULES) against the every-frame
loop, on the synthetic sequences with their true light and poses.

    .venv/bin/python benchmarks/bench_schedules.py [--schedules every-frame,alternate,stagger3,stagger6]
        [--sequences static,cam-move,...] [--albedo uniform] [--method ART4] [--frames 40]
        [--size 320x240] [--json out.json] [--plot out.png]

Per schedule and sequence (tracked poses, the whole pipeline with the renderer and one piece of
furniture, serial; the piece goes where RM's run placed it on the floor, so that the quality
compares the shading, not the spot: which spot is chosen can flip with the run-to-run noise of
Open3D's threads, 5 cm on both-move, quality 81 instead of 99; scored from the frame after RM's
run last placed or moved it): sustained FPS (frames after the 10th over their wall time), the
90th-percentile over the median time between frames, the light's dominant-direction dot product
against the truth (mean from frame 5 on) and the irradiance error (median; core.metrics.light), the
ATE (RMSE, Umeyama-aligned), and the AR frames' quality against RM's every-frame loop at the same
frames (core.metrics.image.quality over the pixels either image changes; 100 = identical). The
last lines give each schedule's difference to every-frame, averaged over the sequences. --plot
draws FPS against dot product and irradiance error, one marker per schedule and sequence.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app import args as argtypes  # noqa: E402
from app.pipeline import Pipeline  # noqa: E402
from app.runs import SUSTAINED_FROM, frame_timing  # noqa: E402
from core import metrics as M  # noqa: E402
from core.config import METHODS, SCHEDULES, load_config, parse_overrides  # noqa: E402
from core.io.recordings import open_recording  # noqa: E402
from core.light import sh  # noqa: E402
from core.scene.spec import load_scene_spec  # noqa: E402
from core.synth import ALBEDOS, SEQUENCES, ensure_sequence  # noqa: E402

SCORED_FROM = 5


def run_one(path: str, method: str, schedule: str, overrides: dict | None = None,
            scene=None) -> dict:
    """One pass over the recording at `path` (config `overrides` on top of the method and the
    schedule), the piece placed on the floor it finds or, with `scene` (a VirtualScene), where
    `scene` has it; returns the scores, the AR frames and the scene it ended with."""
    src = open_recording(path)
    cfg = load_config(overrides={**(overrides or {}), "method": method, "schedule": schedule})
    pipe = Pipeline(cfg, src.intrinsics, load_scene_spec("single") if scene is None else scene,
                    poses="track", render=True)
    ends, dots, irr, est, gt, ars, masks = [], [], [], [], [], [], []
    placed_at, last = -1, None  # the last frame the piece appeared or moved on
    for f in src.frames():
        r = pipe.step(f)
        now = None if pipe.scene is None else [o.world_from_object.copy() for o in pipe.scene.objects]
        if now is not None and (last is None or len(now) != len(last)
                                or any(not np.array_equal(x, y) for x, y in zip(now, last))):
            placed_at = f.index
        last = now
        ends.append(time.perf_counter())
        est.append(r.world_from_camera)
        gt.append(f.world_from_camera)
        ars.append(r.ar_image)
        masks.append(M.differs(r.ar_image, r.camera_image))
        if f.index >= SCORED_FROM and not r.light.fallback:
            dots.append(float(np.dot(r.light.dominant_direction, sh.dominant_direction(f.light))))
            irr.append(M.irradiance_error(r.light.sh, f.light))
    pipe.close()
    fps, dt = frame_timing(ends)
    gt0 = np.linalg.inv(gt[0])
    return {
        "fps": float(fps),
        "p90_over_p50": dt["p90"] / dt["p50"],
        "dot": float(np.mean(dots)), "irr_err": float(np.median(irr)),
        "ate_mm": 1e3 * M.ate(np.array([gt0 @ g for g in gt]), np.array(est))["rmse"],
        "_ar": ars, "_mask": masks, "_scene": pipe.scene, "_placed_at": placed_at,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--schedules", type=argtypes.names(tuple(SCHEDULES), "schedule"),
                    default="every-frame,alternate,stagger3,stagger6")
    ap.add_argument("--sequences", type=argtypes.names(SEQUENCES, "sequence"), default=",".join(SEQUENCES))
    ap.add_argument("--albedo", type=argtypes.names(ALBEDOS, "albedo"), default="uniform")
    ap.add_argument("--method", default="ART4", choices=sorted(METHODS))
    ap.add_argument("--frames", type=argtypes.count, default=40)
    ap.add_argument("--size", type=argtypes.size, default="320x240")
    ap.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                    help="config override for the schedules' runs (not the RM reference), e.g. "
                         "--set reconstruction.carry_raycast=false (repeatable)")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--plot", metavar="PNG")
    a = ap.parse_args(argv)
    if a.frames <= SUSTAINED_FROM + 2:
        raise SystemExit(f"bench_schedules: --frames must be above {SUSTAINED_FROM + 2} (FPS counts from frame {SUSTAINED_FROM})")
    overrides = parse_overrides(a.set)
    rows = []
    print(f"{a.method}, {a.size[0]}x{a.size[1]}, {a.frames} frames, tracked; quality vs RM every-frame")
    print(f"{'sequence':<13}{'albedo':<9}{'schedule':<13}{'FPS':>6}{'p90/p50':>8}{'dot':>7}{'irr err':>8}"
          f"{'ATE mm':>8}{'quality':>8}")
    for seq in a.sequences:
        for alb in a.albedo:
            path = str(ensure_sequence(seq, alb, a.frames, a.size, 0, progress=False))
            ref = run_one(path, "RM", "every-frame")
            # the schedules' runs have the piece from frame 0: score the frames after RM's run
            # last placed (or moved) it
            start = max(SCORED_FROM, ref["_placed_at"] + 1)
            if start >= a.frames:
                print(f"bench_schedules: {seq}: RM's run placed the piece only at frame "
                      f"{ref['_placed_at']}; quality left out", file=sys.stderr)
            for s in a.schedules:
                r = run_one(path, a.method, s, overrides, scene=ref["_scene"])
                q = [M.quality(x, y, m | n) for x, y, m, n in
                     zip(r["_ar"], ref["_ar"], r["_mask"], ref["_mask"])]
                row = {"sequence": seq, "albedo": alb, "schedule": s, "method": a.method,
                       **{k: v for k, v in r.items() if not k.startswith("_")},
                       "quality_vs_rm": float(np.mean(q[start:])) if start < len(q) else float("nan")}
                rows.append(row)
                print(f"{seq:<13}{alb:<9}{s:<13}{row['fps']:>6.2f}{row['p90_over_p50']:>8.2f}"
                      f"{row['dot']:>7.3f}{row['irr_err']:>8.3f}{row['ate_mm']:>8.1f}"
                      f"{row['quality_vs_rm']:>8.2f}", flush=True)
    print("\nagainst every-frame, mean over sequences (FPS ratio; dot, irr err, ATE mm, quality differences)")
    base = {(r["sequence"], r["albedo"]): r for r in rows if r["schedule"] == "every-frame"}
    for s in a.schedules:
        mine = [r for r in rows if r["schedule"] == s and (r["sequence"], r["albedo"]) in base]
        if not mine:
            continue
        d = {k: np.mean([r[k] - base[(r["sequence"], r["albedo"])][k] for r in mine])
             for k in ("dot", "irr_err", "ate_mm", "quality_vs_rm")}
        worst = min(r["dot"] - base[(r["sequence"], r["albedo"])]["dot"] for r in mine)
        ratio = np.mean([r["fps"] / base[(r["sequence"], r["albedo"])]["fps"] for r in mine])
        print(f"{s:<13} FPS x{ratio:.2f}  dot {d['dot']:+.4f} (worst {worst:+.4f})  irr err "
              f"{d['irr_err']:+.4f}  ATE {d['ate_mm']:+.2f}  quality {d['quality_vs_rm']:+.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps({"size": list(a.size), "frames": a.frames, "rows": rows}, indent=1))
    if a.plot:
        plot(rows, a.plot)


def plot(rows: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    names = list(dict.fromkeys(r["schedule"] for r in rows))
    for i, s in enumerate(names):
        mine = [r for r in rows if r["schedule"] == s]
        for k, key in enumerate(("dot", "irr_err")):
            ax[k].scatter([r["fps"] for r in mine], [r[key] for r in mine], label=s, color=f"C{i}")
    ax[0].set(xlabel="sustained FPS", ylabel="dominant-direction dot (higher is better)")
    ax[1].set(xlabel="sustained FPS", ylabel="irradiance error (lower is better)")
    for x in ax:
        x.grid(alpha=0.3)
    ax[0].legend(title="schedule")
    fig.suptitle("frame schedules: speed against light accuracy (one marker per sequence)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
