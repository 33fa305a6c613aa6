"""Sweep the radiance-transfer parameters and draw the Pareto front of quality against frame time.

Parameters swept (one at a time around ART4, plus the full n x k grid the `auto` preset moves on):
image spacing n, interleave k, ray count N, maximum ray length. Each point runs the whole pipeline
on one synthetic sequence to the final AR image; quality is the affected-region quality against RM
on the same frames (app.evaluation's metric), time the median whole-frame time. Then the `auto`
preset runs on the same sequence with a frame-time budget and is drawn on the same plot.

    .venv/bin/python benchmarks/bench_sweep.py [--out out/sweep] [--sequence cam-move]
        [--frames 20] [--size 320x240] [--budget-ms B] [--quick] [--json]

Writes OUT/sweep.json (all points), OUT/front.json (the Pareto front, `app.auto_preset.load_front`
reads it; `probeless eval` uses it for `auto` when given), OUT/pareto.png, and prints a table and
JSON. Runs are cached in OUT/cache like the evaluation's. Timings on a shared machine are noisy:
rerun on an idle one for numbers to quote.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from app import args as argtypes  # noqa: E402
from app.auto_preset import AutoPreset, FrontPoint, front_from_points, save_front  # noqa: E402
from app.evaluation import EvalSpec, Runner, run_summary  # noqa: E402
from core.config import get_method  # noqa: E402
from core.synth import ALBEDOS, SEQUENCES  # noqa: E402

FULL = {
    "spacing": (1, 2, 4, 8, 16),
    "interleave": (1, 2, 4, 8),
    "rays": (27, 49, 81, 121),
    "max_ray_length": (0.05, 0.10, 0.20),
    "grid_n": (2, 4, 8, 16),
    "grid_k": (1, 2, 4, 8),
}
QUICK = {
    "spacing": (4, 8),
    "interleave": (1, 4),
    "rays": (49, 81),
    "max_ray_length": (0.10,),
    "grid_n": (4, 8),
    "grid_k": (1, 4),
}


def sweep_methods(grid: dict) -> list:
    """MethodConfigs: one-at-a-time around ART4 plus the n x k grid (adaptive), deduplicated."""
    base = get_method("ART4")
    ms = []
    for field in ("spacing", "interleave", "rays", "max_ray_length"):
        for v in grid[field]:
            ms.append(dataclasses.replace(base, **{field: v}))
    for n in grid["grid_n"]:
        for k in grid["grid_k"]:
            ms.append(dataclasses.replace(base, spacing=n, interleave=k))
    out, seen = [], set()
    for m in ms:
        key = (m.spacing, m.interleave, m.rays, m.max_ray_length)
        if key in seen:
            continue
        seen.add(key)
        out.append(
            dataclasses.replace(
                m, name=f"sw-n{m.spacing}k{m.interleave}N{m.rays}L{m.max_ray_length:.2f}"
            )
        )
    return out


def run_sweep(
    out: Path,
    sequence: str,
    albedo: str,
    frames: int,
    size: tuple[int, int],
    grid: dict,
    budget_ms: float | None,
    progress: bool = True,
    **factories,
) -> dict:
    spec = EvalSpec(
        sequences=(sequence,), albedos=(albedo,), frames=frames, size=size, flip_frames=0
    )
    methods = sweep_methods(grid)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=(len(methods) + 2) * frames,
            desc="sweep",
            unit="frame",
            file=sys.stderr,
            mininterval=2.0,
        )
    runner = Runner(out, progress=bar, **factories)
    ref = runner.run(sequence, albedo, "RM", spec)
    points, rows = [], []
    for m in methods:
        s = run_summary(runner.run(sequence, albedo, m, spec, ref=ref))
        p = FrontPoint(
            m.spacing,
            m.interleave,
            s["ms_total"],
            s["q_region"],
            m.adaptive,
            m.rays,
            m.max_ray_length,
        )
        points.append(p)
        rows.append(
            {
                **dataclasses.asdict(p),
                "name": m.name,
                "msad": s["msad"],
                "ms_rt_light": s["ms_rt_light"],
                "rays_traced": s["rays"],
            }
        )
    # the auto preset moves on n and k only: its front is the grid's (default N and length)
    base = get_method("ART4")
    grid_pts = [
        p for p in points if p.rays == base.rays and p.max_ray_length == base.max_ray_length
    ]
    front = front_from_points(grid_pts)
    ts = [p.frame_ms for p in front]
    budget = budget_ms or float(math.sqrt(min(ts) * max(ts)))
    auto = AutoPreset(front, budget)
    a_run = runner.run(sequence, albedo, "auto", spec, ref=ref, auto=auto)
    a = run_summary(a_run)
    if bar is not None:
        bar.close()
    full_front = front_from_points(points)
    save_front(front, out / "front.json")
    result = {
        "sequence": sequence,
        "albedo": albedo,
        "frames": frames,
        "size": list(size),
        "points": rows,
        "front": [dataclasses.asdict(p) for p in front],
        "front_all_parameters": [dataclasses.asdict(p) for p in full_front],
        "auto": {
            "budget_ms": budget,
            "ms_total": a["ms_total"],
            "q_region": a["q_region"],
            "points_used": sorted(
                {
                    (int(n), int(k))
                    for n, k in zip(a_run["spacing"], a_run["interleave"], strict=True)
                }
            ),
        },
    }
    (out / "sweep.json").write_text(json.dumps(result, indent=1, default=float))
    plot_pareto(result, out / "pareto.png")
    return result


def plot_pareto(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.6))
    pts = result["points"]
    ax.scatter(
        [p["frame_ms"] for p in pts],
        [p["quality"] for p in pts],
        s=16,
        c="0.6",
        label="sweep points",
    )
    for p in pts:
        ax.annotate(
            f"n{p['spacing']} k{p['interleave']}"
            + ("" if p["rays"] == 81 else f" N{p['rays']}")
            + ("" if abs(p["max_ray_length"] - 0.1) < 1e-9 else f" L{p['max_ray_length']}"),
            (p["frame_ms"], p["quality"]),
            fontsize=6,
            xytext=(3, 2),
            textcoords="offset points",
        )
    for key, style, lbl in (
        ("front_all_parameters", "-", "Pareto front (all parameters)"),
        ("front", "--", "front of n x k (auto moves on it)"),
    ):
        f = sorted(result[key], key=lambda p: p["frame_ms"])
        ax.plot([p["frame_ms"] for p in f], [p["quality"] for p in f], style, lw=1.2, label=lbl)
    a = result["auto"]
    ax.scatter(
        [a["ms_total"]],
        [a["q_region"]],
        marker="*",
        s=180,
        c="r",
        zorder=4,
        label=f"auto (budget {a['budget_ms']:.0f} ms)",
    )
    ax.axvline(a["budget_ms"], c="r", ls=":", lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("median frame time, ms (log)")
    ax.set_ylabel("quality vs RM, affected region (%)")
    ax.set_title(
        f"Quality against frame time on {result['sequence']} ({result['albedo']}), "
        f"{result['size'][0]}x{result['size'][1]}, {result['frames']} frames",
        fontsize=9,
    )
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--out", default="out/sweep")
    ap.add_argument("--sequence", default="cam-move", choices=SEQUENCES)
    ap.add_argument("--albedo", default="uniform", choices=ALBEDOS)
    ap.add_argument("--frames", type=argtypes.count, default=20)
    ap.add_argument("--size", type=argtypes.size, default="320x240")
    ap.add_argument("--budget-ms", type=argtypes.positive, default=None)
    ap.add_argument(
        "--quick",
        action="store_true",
        help="a few points, 6 frames at 192x144 (160x120 hangs Open3D raycast, see app.evaluation.QUICK)",
    )
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    w, h = a.size
    grid, frames = (QUICK, 6) if a.quick else (FULL, a.frames)
    if a.quick:
        w, h = 192, 144
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    res = run_sweep(out, a.sequence, a.albedo, frames, (w, h), grid, a.budget_ms)
    print(
        f"{'point':28s} {'n':>3s} {'k':>3s} {'N':>4s} {'L m':>5s} {'frame ms':>9s} "
        f"{'RT+light':>9s} {'quality %':>9s} {'rays':>9s}"
    )
    front = {
        (p["spacing"], p["interleave"], p["rays"], p["max_ray_length"])
        for p in res["front_all_parameters"]
    }
    for p in sorted(res["points"], key=lambda p: p["frame_ms"]):
        star = (
            "*" if (p["spacing"], p["interleave"], p["rays"], p["max_ray_length"]) in front else " "
        )
        print(
            f"{p['name']:27s}{star} {p['spacing']:3d} {p['interleave']:3d} {p['rays']:4d} "
            f"{p['max_ray_length']:5.2f} {p['frame_ms']:9.1f} {p['ms_rt_light']:9.1f} "
            f"{p['quality']:9.3f} {p['rays_traced']:9.0f}"
        )
    au = res["auto"]
    print(
        f"auto (budget {au['budget_ms']:.0f} ms): frame {au['ms_total']:.1f} ms, quality "
        f"{au['q_region']:.3f} %, points used {au['points_used']}  (* = Pareto front)"
    )
    if a.json:
        print(json.dumps(res, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
