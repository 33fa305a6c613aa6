"""The whole evaluation: every method on every sequence and albedo (RM first, the image
reference), then `auto` on the measured front, summarised, written as out_dir/results.json and
the report (`run_eval`); the same from the cached runs only (`from_cache`); and `main_eval`, the
`probeless eval` entry. Timing and quality come from the same serial run: parallel processes
would corrupt the timings.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from tqdm import tqdm

from app.auto_preset import AutoPreset, front_from_points, load_front
from app.evaluation.report import write_report, write_results
from app.evaluation.runner import Runner, load_run
from app.evaluation.spec import (
    ALBEDOS,
    DEFAULT_ALBEDOS,
    DEFAULT_SEQUENCES,
    QUICK,
    WATCHDOG_S,
    EvalSpec,
)
from app.evaluation.summary import preset_front, summarise
from app.jsonable import jsonable as _jsonable
from core.config import PRESET_ORDER, Config, get_method


def run_eval(
    out_dir: str | Path,
    methods: Sequence[str] = PRESET_ORDER,
    sequences: Sequence[str] = DEFAULT_SEQUENCES,
    albedo: Sequence[str] = DEFAULT_ALBEDOS,
    frames: int = 100,
    size: tuple[int, int] = (640, 480),
    quick: bool = False,
    budget_ms: float | None = None,
    json_out: bool = False,
    progress: bool = True,
    auto: bool = True,
    front_json: str | Path | None = None,
    cfg: Config | None = None,
    source_factory: Callable | None = None,
    pipeline_factory: Callable | None = None,
    report: bool = True,
    watchdog_s: float | None = None,
    from_cache: bool = False,
) -> dict:
    """Run the evaluation (see app.evaluation's docstring) and write out_dir/{results.json, report.md,
    *.png}. `quick` replaces sequences/albedo/frames/size by `QUICK`. `front_json`: a sweep front
    (benchmarks/bench_sweep.py) for `auto`; default: the front of the measured presets.
    `from_cache`: run nothing; summarise the runs already in out_dir/cache for this spec (the
    newest file per sequence, albedo and method, whatever its config hash: to redo the report and
    tables after a change to the metrics or the report only). Returns the results dict (also
    printed as JSON when `json_out`)."""
    out_dir = Path(out_dir)
    if quick:
        spec = dataclasses.replace(QUICK, methods=tuple(methods), auto=auto, budget_ms=budget_ms)
    else:
        spec = EvalSpec(
            tuple(sequences),
            tuple(albedo),
            tuple(methods),
            int(frames),
            (int(size[0]), int(size[1])),
            auto,
            budget_ms,
        )
    if spec.frames < 2:
        raise ValueError(f"frames must be >= 2, got {spec.frames}")
    if "RM" not in spec.methods:
        raise ValueError("RM must be among the methods: it is the image reference")
    for m in spec.methods:
        get_method(m)
    bar = None
    if progress:
        n_runs = len(spec.sequences) * len(spec.albedos) * (len(spec.methods) + int(spec.auto))
        bar = tqdm(
            total=n_runs * spec.frames,
            desc="eval",
            unit="frame",
            file=sys.stderr,
            dynamic_ncols=True,
        )
    if from_cache:
        if bar is not None:
            bar.close()
        return _results_from_cache(out_dir, spec, report, json_out)
    runner = Runner(
        out_dir, cfg, source_factory, pipeline_factory, progress=bar, watchdog_s=watchdog_s
    )
    t0 = time.perf_counter()
    order = ["RM"] + [m for m in spec.methods if m != "RM"]
    runs, refs = [], {}
    for seq in spec.sequences:
        for alb in spec.albedos:
            ref = runner.run(seq, alb, "RM", spec)
            refs[(seq, alb)] = ref
            runs.append(ref)
            for m in order[1:]:
                runs.append(runner.run(seq, alb, m, spec, ref=ref))
    results = summarise(runs, spec)
    auto_runs = []
    if spec.auto:
        front = load_front(front_json) if front_json else front_from_points(preset_front(results))
        ts = [p.frame_ms for p in front]
        budget = spec.budget_ms if spec.budget_ms else float(math.sqrt(min(ts) * max(ts)))
        for seq in spec.sequences:
            for alb in spec.albedos:
                ctl = AutoPreset(front, budget)
                auto_runs.append(runner.run(seq, alb, "auto", spec, ref=refs[(seq, alb)], auto=ctl))
        results = summarise(runs + auto_runs, spec)
        results["auto"] = {
            "budget_ms": budget,
            "front": _jsonable(front),
            "front_source": str(front_json) if front_json else "measured presets",
        }
    if bar is not None:
        bar.close()
    results["wall_s"] = time.perf_counter() - t0
    return _finish(out_dir, results, runs + auto_runs, report, json_out)


def _finish(out_dir: Path, results: dict, runs: list[dict], report: bool, json_out: bool) -> dict:
    """Write results.json (and the report), print the JSON when asked; returns `results`."""
    (out_dir / "results.json").write_text(json.dumps(_jsonable(results), indent=1))
    if report:
        write_report(out_dir, results, runs)
    if json_out:
        print(json.dumps(_jsonable({k: v for k, v in results.items() if k != "runs"}), indent=1))
    return results


def _results_from_cache(out_dir: Path, spec: EvalSpec, report: bool, json_out: bool) -> dict:
    """`run_eval(from_cache=True)`: the newest cached run per (sequence, albedo, method)."""
    cache = out_dir / "cache"
    labels = list(dict.fromkeys(["RM", *spec.methods])) + (["auto"] if spec.auto else [])
    runs, missing = [], []
    for seq in spec.sequences:
        for alb in spec.albedos:
            for m in labels:
                files = sorted(cache.glob(f"{seq}__{alb}__{m}__*.npz"), key=lambda p: p.stat().st_mtime)
                files = [f for f in files if not f.name.endswith(".tmp.npz")]
                if not files:
                    missing.append(f"{seq}/{alb}/{m}")
                    continue
                run = load_run(files[-1])
                if run.get("frames") != spec.frames or list(run.get("size", [])) != list(spec.size):
                    missing.append(f"{seq}/{alb}/{m} (cached with {run.get('frames')} frames at "
                                   f"{run.get('size')})")
                    continue
                runs.append(run)
    if missing:
        more = f" and {len(missing) - 4} more" if len(missing) > 4 else ""
        raise FileNotFoundError(f"{cache}: no cached run for {', '.join(missing[:4])}{more}; run "
                                "the evaluation without --from-cache first")
    results = summarise(runs, spec)
    prev = out_dir / "results.json"
    old = json.loads(prev.read_text()) if prev.is_file() else {}
    if spec.auto:
        results["auto"] = old.get("auto") or {"budget_ms": float("nan"), "front": [],
                                              "front_source": "unknown (report from the cache)"}
    results["wall_s"] = old.get("wall_s", float("nan"))
    results["from_cache"] = True
    return _finish(out_dir, results, runs, report, json_out)


def main_eval(args) -> int:
    """CLI entry: args.out, args.quick, args.json, args.frames, args.budget_ms, args.results."""
    frames = args.frames if getattr(args, "frames", None) else 100
    size = (640, 480)
    if getattr(args, "size", None):  # (w, h): the CLI's --size (app.args.size)
        size = tuple(args.size)
    albedo = DEFAULT_ALBEDOS
    if getattr(args, "albedo", None):  # optional "uniform", "varied" or "both"
        albedo = ALBEDOS if args.albedo == "both" else (args.albedo,)
    res = run_eval(
        args.out,
        quick=bool(getattr(args, "quick", False)),
        frames=frames,
        size=size,
        albedo=albedo,
        budget_ms=getattr(args, "budget_ms", None),
        json_out=bool(getattr(args, "json", False)),
        progress=not getattr(args, "from_cache", False),
        watchdog_s=WATCHDOG_S,
        from_cache=bool(getattr(args, "from_cache", False)),
    )
    if getattr(args, "results", False):
        write_results(res)
    print(f"eval: report in {Path(args.out) / 'report.md'}", file=sys.stderr)
    return 0
