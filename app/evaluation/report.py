"""The evaluation's Markdown: the summary tables (`tables_markdown`), the per-run table, the
report out_dir/report.md with its PNG plots (`write_report`), and the tables written into
docs/RESULTS.md between its eval markers (`write_results`). Input: summarise()'s results dict.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from app.evaluation.plots import (
    plot_envmap_vs_image,
    plot_envmaps,
    plot_examples,
    plot_fps,
    plot_quality_vs_fps,
    plot_timelines,
)
from app.evaluation.summary import method_order
from core import metrics as M
from core.config import ROOT

#: the markers between which `write_results` puts the tables.
RESULTS_BEGIN = "<!-- eval:begin -->"
RESULTS_END = "<!-- eval:end -->"
#: the measured results' page: its prose is written by hand, its tables by `probeless eval --results`.
RESULTS_PATH = ROOT / "docs" / "RESULTS.md"


def _f(x, fmt="{:.1f}", none="-"):
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return none
    return fmt.format(x)


def tables_markdown(results: dict) -> str:
    """The report's tables as Markdown (also what goes into docs/RESULTS.md)."""
    spec = results["spec"]
    pm = results["methods"]
    order = method_order(results)
    w, h = spec["size"]
    lines = [
        f"Setting: {len(spec['sequences'])} sequences ({', '.join(spec['sequences'])}) x "
        f"{len(spec['albedos'])} albedo ({', '.join(spec['albedos'])}), {spec['frames']} frames "
        f"at {w}x{h}; this machine: {results['machine']['cores']} CPU cores, CPU radiance "
        "transfer, llvmpipe GL (the paper: GeForce 780, 640x480).",
        "",
        "**Speed** (median over all frames; RT + light = radiance transfer + light estimation, the "
        "paper's Figure 5 figure)",
        "",
        "| method | RT + light ms | paper ms | frame ms | FPS | rays / frame |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for m in order:
        p = pm[m]
        lines.append(
            f"| {m} | {_f(p['ms_rt_light'])} | {_f(p.get('paper_ms_rt_light'))} | "
            f"{_f(p['ms_total'])} | {_f(p['fps'], '{:.2f}')} | {_f(p['rays'], '{:.0f}')} |"
        )
    lines += [
        "",
        "**Image quality against RM** (MSAD: median over frames of the sum of absolute 8-bit "
        "differences; quality 100 % x (1 - mean abs diff / 255), region = affected by virtual "
        f"content; FLIP: mean error and fraction of region pixels above {M.FLIP_THRESHOLD}) and "
        "the light's maps against ground truth (docs/DESIGN.md's env-map error, median over frames, "
        "with in brackets what it is when the estimate's bands are exact, the truth's own first "
        "three bands for a 3-band estimate: most of a compact light's radiance map is in band 3, "
        "which diffuse surfaces show only through occlusion; irradiance error: the same metric "
        "on the shading the light gives a diffuse object, core.metrics.light.irradiance_error, which "
        "has no such floor; over all normals, and "
        "over the normals facing up only: no surface in view faces down, so light from below "
        "is unobservable)",
        "",
        "| method | MSAD | quality region % | quality image % | FLIP mean | FLIP > 0.1 | env-map error "
        "(least) | irradiance error | facing up |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for m in order:
        p = pm[m]
        lines.append(
            f"| {m} | {_f(p['msad'], '{:.0f}')} | {_f(p['q_region'], '{:.2f}')} | "
            f"{_f(p['q_whole'], '{:.3f}')} | {_f(p['flip_mean'], '{:.4f}')} | "
            f"{_f(p['flip_frac'], '{:.4f}')} | {_f(p['envmap_error'], '{:.3f}')} "
            f"({_f(p.get('envmap_error_floor'), '{:.3f}')}) | "
            f"{_f(p.get('irradiance_error'), '{:.3f}')} | "
            f"{_f(p.get('irradiance_error_upward'), '{:.3f}')} |"
        )
    lines += [
        "",
        "**Light** (dominant-direction dot product against ground truth, mean / std over frames; "
        "the paper's Table 1) and **temporal stability** (flicker on `static`: mean relative SH "
        f"change per frame, over all frames and, settled, from frame {M.FLICKER_SETTLED} on, "
        "when the reconstruction has filled in, and mean AR-image change in the affected region "
        "per frame, 8-bit levels; on "
        "`light-switch`, per switch (off, on): frames until the estimate settles at its new level "
        "and stays there, and frames until it also agrees with the truth, intensity (irradiance on "
        "the floor's normal) within 20 % and direction within dot 0.9, `never` when it does not "
        "before the next switch), against the distant light and against a light probe above the "
        "table (the light the room's walls let through, `core.synth.sequences.probe_light_sh`))",
        "",
        "| method | dot static | paper | dot moving | paper | light flicker | settled | "
        "image flicker | frames to settle | frames to follow | to follow (probe) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|---|---|",
    ]
    for m in order:
        p = pm[m]

        def dot(lbl, p=p):
            if f"dot_{lbl}_mean" not in p:
                return "-"
            return f"{_f(p[f'dot_{lbl}_mean'], '{:.3f}')} ± {_f(p[f'dot_{lbl}_std'], '{:.3f}')}"

        def per_switch(key, none, p=p):
            v = p.get(key)
            if not v:
                return "-"
            return "; ".join(
                ", ".join(none if e is None else str(e) for e in x) if isinstance(x, list) else str(x)
                for x in v
            )

        ftf_s = per_switch("frames_to_follow", "never")
        fts_s = per_switch("frames_to_settle", "n/a")
        ftp_s = per_switch("frames_to_follow_probe", "never")
        lines.append(
            f"| {m} | {dot('static')} | {_f(p.get('paper_dot_static'), '{:.3f}')} | "
            f"{dot('moving')} | {_f(p.get('paper_dot_moving'), '{:.3f}')} | "
            f"{_f(p.get('flicker_light'), '{:.4f}')} | "
            f"{_f(p.get('flicker_light_settled'), '{:.4f}')} | {_f(p.get('flicker_image'), '{:.3f}')} | "
            f"{fts_s} | {ftf_s} | {ftp_s} |"
        )
    if "auto" in results:
        a = results["auto"]
        lines += [
            "",
            f"`auto`: frame-time budget {a['budget_ms']:.0f} ms over a front of "
            f"{len(a['front'])} points ({a['front_source']}).",
        ]
    return "\n".join(lines) + "\n"


def per_sequence_markdown(results: dict) -> str:
    lines = [
        "| sequence | albedo | method | frame ms | MSAD | quality region % | env-map error | "
        "least | irradiance error | facing up | dot mean | dot (probe) |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s in results["runs"]:
        dp = s.get("dot_probe_mean")
        lines.append(
            f"| {s['sequence']} | {s['albedo']} | {s['method']} | {_f(s['ms_total'])} | "
            f"{_f(s['msad'], '{:.0f}')} | {_f(s['q_region'], '{:.2f}')} | "
            f"{_f(s.get('envmap_error'), '{:.3f}')} | {_f(s.get('envmap_error_floor'), '{:.3f}')} | "
            f"{_f(s.get('irradiance_error'), '{:.3f}')} | "
            f"{_f(s.get('irradiance_error_upward'), '{:.3f}')} | {_f(s.get('dot_mean'), '{:.3f}')} | "
            f"{'n/a' if isinstance(dp, str) else _f(dp, '{:.3f}')} |"
        )
    return "\n".join(lines) + "\n"


def write_results(results: dict, path: str | Path = RESULTS_PATH) -> None:
    """Replace the text between RESULTS_BEGIN and RESULTS_END in `path` by the generated tables.
    Raises ValueError when the markers are missing or out of order."""
    path = Path(path)
    text = path.read_text()
    a, b = text.find(RESULTS_BEGIN), text.find(RESULTS_END)
    if a < 0 or b < 0 or b < a:
        raise ValueError(f"{path}: markers {RESULTS_BEGIN} ... {RESULTS_END} not found")
    body = "\n" + tables_markdown(results) + "\n"
    path.write_text(text[: a + len(RESULTS_BEGIN)] + body + text[b:])


def write_report(
    out_dir: str | Path, results: dict, runs: list[dict], sweep: list[dict] | None = None
) -> Path:
    """out_dir/report.md with the tables and the PNG plots beside it."""
    out_dir = Path(out_dir)
    if sweep is None and (out_dir / "sweep.json").is_file():
        sweep = json.loads((out_dir / "sweep.json").read_text()).get("points")
    plot_fps(results, out_dir / "fps.png")
    plot_quality_vs_fps(results, out_dir / "quality_vs_fps.png", sweep)
    plot_envmap_vs_image(results, out_dir / "envmap_vs_image.png")
    plot_timelines(runs, out_dir / "timelines.png")
    plot_examples(runs, out_dir / "examples.png")
    plot_envmaps(runs, out_dir / "envmaps.png")
    md = [
        "# probeless-ar evaluation",
        "",
        "Reproduces section 5 of Gruber et al. (IEEE VR 2014) on synthetic sequences with exact "
        "ground truth; generated by `probeless eval`.",
        "",
        tables_markdown(results),
        "![FPS per method](fps.png)",
        "",
        "![quality vs FPS](quality_vs_fps.png)",
        "",
        "![irradiance-map error vs image error](envmap_vs_image.png)",
        "",
        "![per-frame timelines](timelines.png)",
        "",
        "![example frames](examples.png)",
        "",
        "![environment maps](envmaps.png)",
        "",
        "## Per run",
        "",
        per_sequence_markdown(results),
        "",
        "## Notes",
        "",
    ]
    md += [f"- {n}" for n in results.get("notes", [])]
    md += [f"- wall time {results.get('wall_s', float('nan')):.0f} s (cached runs count 0)"]
    p = out_dir / "report.md"
    p.write_text("\n".join(md) + "\n")
    return p
