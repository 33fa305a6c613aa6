"""The evaluation's PNG plots (matplotlib, headless Agg backend): FPS per method, quality
against FPS, light error against image error, per-frame timelines, example AR frames with their
difference to RM, and the estimated against the true light maps. Inputs: summarise()'s results
dict and runner.py's run dicts; each plot writes one PNG to `path`. `PLOTS` names the files
`write_report` writes.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

from app.evaluation.spec import PAPER_MS
from app.evaluation.summary import method_order
from core import metrics as M
from core.light.envmap import equirect, tonemap

#: files only, no window: the evaluation runs headless.
matplotlib.use("Agg")


def plot_fps(results: dict, path: Path) -> None:
    order = method_order(results)
    pm = results["methods"]
    x = np.arange(len(order))
    fig, ax = plt.subplots(figsize=(7, 3.6))
    ax.bar(x - 0.2, [pm[m]["fps"] for m in order], 0.4, label="whole frame (here)")
    ax.bar(x + 0.2, [pm[m]["fps_rt_light"] for m in order], 0.4, label="RT + light (here)")
    paper = [1000 / PAPER_MS[m] if m in PAPER_MS else np.nan for m in order]
    ax.plot(x + 0.2, paper, "k_", ms=22, mew=2, label="RT + light (paper, GTX 780)")
    ax.set_xticks(x, order)
    ax.set_ylabel("FPS (median)")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.set_title("Frames per second per method")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_quality_vs_fps(results: dict, path: Path, sweep: list[dict] | None = None) -> None:
    """Quality (region, vs RM) against FPS; the best method is in the upper right."""
    pm = results["methods"]
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    if sweep:
        ax.scatter(
            [1000 / p["frame_ms"] for p in sweep],
            [p["quality"] for p in sweep],
            s=12,
            c="0.7",
            label="sweep",
        )
    front = results.get("auto", {}).get("front")
    if front:
        f = sorted(front, key=lambda p: p["frame_ms"])
        ax.plot(
            [1000 / p["frame_ms"] for p in f],
            [p["quality"] for p in f],
            "--",
            c="0.4",
            lw=1,
            label="Pareto front",
        )
    for m in method_order(results):
        p = pm[m]
        mk = "*" if m == "auto" else "o"
        ax.scatter(
            1000 / p["ms_total"], p["q_region"], marker=mk, s=90 if m == "auto" else 40, zorder=3
        )
        ax.annotate(
            m,
            (1000 / p["ms_total"], p["q_region"]),
            textcoords="offset points",
            xytext=(4, 4),
            fontsize=8,
        )
    if "auto" in results:
        ax.axvline(
            1000 / results["auto"]["budget_ms"],
            c="r",
            lw=0.8,
            ls=":",
            label=f"auto budget {results['auto']['budget_ms']:.0f} ms",
        )
    ax.set_xlabel("FPS (median whole frame)")
    ax.set_ylabel("quality vs RM, affected region (%)")
    ax.set_title("Quality against speed (upper right is best)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_envmap_vs_image(results: dict, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(6, 4.2))
    order = method_order(results)
    for m in order:
        rs = [s for s in results["runs"] if s["method"] == m and "irradiance_error" in s]
        ax.scatter(
            [100 - s["q_region"] for s in rs],
            [s["irradiance_error"] for s in rs],
            s=18,
            label=m,
            alpha=0.8,
        )
    ax.set_xlabel("image error vs RM, affected region (100 - quality, %)")
    # the irradiance error, not docs/DESIGN.md's radiance-map one: with 3-band estimates that is
    # mostly band 3 of the truth, which no estimate carries (core.metrics.light.envmap_error_floor)
    ax.set_ylabel("irradiance-map error vs ground truth (median over frames)")
    ax.set_title("Light error against image error (one point per run)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _pick_sequence(runs, prefer=("both-move", "cam-move", "light-move", "static")):
    seqs = [r["sequence"] for r in runs]
    for p in prefer:
        if p in seqs:
            return p
    return seqs[0]


def plot_timelines(runs: list[dict], path: Path) -> None:
    seq = _pick_sequence(runs)
    alb = next(r["albedo"] for r in runs if r["sequence"] == seq)
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for r in runs:
        if r["sequence"] != seq or r["albedo"] != alb or "ms_total" not in r:
            continue
        axes[0].plot(r["ms_total"], label=r["method"], lw=1)
        axes[1].plot(r.get("ms_rt", 0) + r.get("ms_light", 0), label=r["method"], lw=1)
    axes[0].set_ylabel("frame ms")
    axes[1].set_ylabel("RT + light ms")
    axes[1].set_xlabel("frame")
    for a in axes:
        a.set_yscale("log")
    axes[0].legend(fontsize=7, ncol=4)
    axes[0].set_title(f"Per-frame times on {seq} ({alb})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_examples(runs: list[dict], path: Path) -> None:
    """The middle frame of one sequence: each method's AR image beside |difference to RM|."""
    seq = _pick_sequence(runs)
    alb = next(r["albedo"] for r in runs if r["sequence"] == seq)
    rs = [r for r in runs if r["sequence"] == seq and r["albedo"] == alb and "example_ar" in r]
    ref = next(r for r in rs if r["method"] == "RM")
    fig, axes = plt.subplots(len(rs), 2, figsize=(7, 2.5 * len(rs)), squeeze=False)
    for ax, r in zip(axes, rs, strict=True):
        ax[0].imshow(r["example_ar"])
        ax[0].set_title(f"{r['method']} AR image", fontsize=8)
        d = M.abs_diff(r["example_ar"], ref["example_ar"]).max(axis=2)
        im = ax[1].imshow(d, cmap="inferno", vmin=0, vmax=32)
        ax[1].set_title(f"|{r['method']} - RM| (levels, 0..32)", fontsize=8)
        for a in ax:
            a.axis("off")
        fig.colorbar(im, ax=ax[1], fraction=0.035)
    fig.suptitle(f"{seq} ({alb}), frame {ref['example_index']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_envmaps(runs: list[dict], path: Path) -> None:
    """Estimated and true light at the middle frame of a sequence with light truth, one row per
    light: its radiance map (docs/DESIGN.md's environment map) and its irradiance map (the shading it
    gives a diffuse object, `core.metrics.light.irradiance_sh`), each with its error against the truth.
    A row for the truth's own first three bands shows what a 3-band estimate can match at best."""
    seq = _pick_sequence(runs, ("light-move", "both-move", "static", "cam-move"))
    alb = next(r["albedo"] for r in runs if r["sequence"] == seq)
    rs = [r for r in runs if r["sequence"] == seq and r["albedo"] == alb]
    i = rs[0]["frames"] // 2
    true = rs[0]["true_sh"][i]
    if not np.isfinite(true).all():
        return
    panels = [("ground truth", true), ("ground truth, bands 0-2", M.band_limited(true, 3))]
    panels += [(r["method"], r["sh"][i]) for r in rs]
    fig, axes = plt.subplots(len(panels), 2, figsize=(7, 1.75 * len(panels)), squeeze=False)
    for (ax_r, ax_e), (name, shc) in zip(axes, panels, strict=True):
        ax_r.imshow(tonemap(equirect(shc, 128, 64)))
        ax_e.imshow(tonemap(equirect(M.irradiance_sh(shc), 128, 64)))
        er = ei = ""
        if name != "ground truth":
            er = f", error {M.envmap_error(shc, true):.3f}"
            ei = f", error {M.irradiance_error(shc, true):.3f}"
        ax_r.set_title(f"{name}: radiance{er}", fontsize=8)
        ax_e.set_title(f"{name}: irradiance{ei}", fontsize=8)
        ax_r.axis("off")
        ax_e.axis("off")
    fig.suptitle(f"Light, {seq} ({alb}) frame {i} (up = world -y; each map scaled to its mean)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


PLOTS = (
    "fps.png",
    "quality_vs_fps.png",
    "envmap_vs_image.png",
    "timelines.png",
    "examples.png",
    "envmaps.png",
)
