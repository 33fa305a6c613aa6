"""The numbers of an evaluation from its runs (runner.py's run dicts): per run (`run_summary`,
medians over frames), per method pooled over runs beside the paper's (`summarise`), the machine
they ran on, and the measured presets as a quality / time front for `auto` (`preset_front`).
Summaries are plain dicts of floats, strings and lists (JSON as they are).
"""

from __future__ import annotations

import os
import platform

import numpy as np

from app.auto_preset import FrontPoint
from app.evaluation.spec import MOVING_CAMERA, PAPER_DOT, PAPER_MS, STATIC_CAMERA, EvalSpec
from app.jsonable import jsonable as _jsonable
from core import determinism
from core import metrics as M
from core.config import PRESET_ORDER, get_method
from core.synth import floor_plane, light_sh, probe_light_sh


def run_summary(run: dict) -> dict:
    """Per-run numbers (medians over frames unless said)."""
    rt_light = run.get("ms_rt", np.zeros(run["frames"])) + run.get(
        "ms_light", np.zeros(run["frames"])
    )
    total = run.get("ms_total", np.full(run["frames"], np.nan))
    true = run["true_sh"]
    has_truth = bool(np.isfinite(true).all())
    s = {
        "ms_rt_light": float(np.median(rt_light)),
        "ms_total": float(np.median(total)),
        "fps": float(1000.0 / np.median(total)) if np.median(total) > 0 else float("nan"),
        "rays": float(np.mean(run["rays"])),
        "msad": M.msad(run["sad"]),
        "q_region": float(np.median(run["q_region"])),
        "q_whole": float(np.median(run["q_whole"])),
        "flip_mean": float(np.nanmean(run["flip_mean"]))
        if np.isfinite(run["flip_mean"]).any()
        else float("nan"),
        "flip_frac": float(np.nanmean(run["flip_frac"]))
        if np.isfinite(run["flip_frac"]).any()
        else float("nan"),
        "flicker_light": float(np.mean(M.sh_relative_change(run["sh"])))
        if len(run["sh"]) > 1
        else 0.0,
        "flicker_light_settled": M.settled_flicker(run["sh"]),
        "flicker_image": float(np.mean(run["change_region"])) if len(run["change_region"]) else 0.0,
        "fallback_frac": float(np.mean(run["fallback"])),
    }
    if has_truth:
        errs = M.envmap_errors(run["sh"], true)
        s["envmap_error"] = float(np.nanmedian(errs)) if np.isfinite(errs).any() else float("nan")
        # what the radiance-map error is when the estimate's bands are exact (with 3 bands most
        # of it: band 3 is seen only through occlusion), and the error of the shading the light
        # gives a diffuse object
        s["envmap_error_floor"] = float(np.median(
            [M.envmap_error_floor(t, M.bands_used(e)) for e, t in zip(run["sh"], true, strict=True)]))
        for key, upward in (("irradiance_error", False), ("irradiance_error_upward", True)):
            ierr = M.irradiance_errors(run["sh"], true, upward=upward)
            s[key] = float(np.nanmedian(ierr)) if np.isfinite(ierr).any() else float("nan")
        dots = np.einsum("fi,fi->f", run["dom"], M.dominant_directions(true))
        s["dot_mean"], s["dot_std"] = float(dots.mean()), float(dots.std())
        # against a light probe above the table: the light the room's walls let through to where
        # the virtual objects stand (walls never in view cut the distant sky); core.synth.sequences only
        probe = None
        s["dot_probe_mean"] = "n/a (not a core.synth.sequences sequence)"
        if _is_synth_light(run, true):
            probe = probe_light_sh(run["sequence"], len(true), run["albedo"])
            s["dot_probe_mean"] = float(
                np.einsum("fi,fi->f", run["dom"], M.dominant_directions(probe)).mean())
        if run["sequence"] == "light-switch":
            sw = M.light_switches(true)
            try:
                # intensity as the floor sees it: the DC's lower hemisphere is never observed
                up = floor_plane()[0]
                s["frames_to_follow"] = M.frames_to_follow(run["sh"], true, sw, up=up) if len(sw) else []
                s["frames_to_settle"] = M.frames_to_settle(run["sh"], sw) if len(sw) else []
                s["frames_to_follow_probe"] = "n/a (not a core.synth.sequences sequence)"
                if probe is not None:
                    s["frames_to_follow_probe"] = (
                        M.frames_to_follow(run["sh"], probe, sw, up=up) if len(sw) else [])
            except ValueError as e:
                s["frames_to_follow"] = s["frames_to_settle"] = f"n/a ({e})"
                s["frames_to_follow_probe"] = f"n/a ({e})"
            s["switches"] = sw.tolist()
    return s


def _is_synth_light(run, true) -> bool:
    """Whether `true` (F, 16, 3) is core.synth.sequences's light for the run's sequence and albedo."""
    try:
        return all(np.allclose(light_sh(run["sequence"], f, len(true), run["albedo"]), true[f],
                               rtol=1e-4, atol=1e-6) for f in (0, len(true) // 2))
    except ValueError:
        return False


def _nanmean(v):
    v = np.asarray([x for x in v if x is not None], dtype=np.float64)
    return float(np.nanmean(v)) if len(v) and np.isfinite(v).any() else float("nan")


def summarise(runs: list[dict], spec: EvalSpec) -> dict:
    """All numbers of an evaluation: per run, per method (pooled over runs) and the paper's."""
    per_run = []
    for r in runs:
        s = run_summary(r)
        s.update(sequence=r["sequence"], albedo=r["albedo"], method=r["method"])
        per_run.append(s)
    methods = list(dict.fromkeys(r["method"] for r in runs))
    per_method = {}
    for m in methods:
        rs = [r for r in runs if r["method"] == m]
        ss = [s for s in per_run if s["method"] == m]
        rt_light = np.concatenate(
            [r.get("ms_rt", 0 * r["rays"]) + r.get("ms_light", 0 * r["rays"]) for r in rs]
        )
        total = np.concatenate([r.get("ms_total", np.full(r["frames"], np.nan)) for r in rs])
        pm = {
            "ms_rt_light": float(np.median(rt_light)),
            "ms_total": float(np.median(total)),
            "fps": float(1000.0 / np.median(total)) if np.median(total) > 0 else float("nan"),
            "fps_rt_light": float(1000.0 / np.median(rt_light))
            if np.median(rt_light) > 0
            else float("nan"),
            "rays": float(np.mean(np.concatenate([r["rays"] for r in rs]))),
        }
        for k in (
            "msad",
            "q_region",
            "q_whole",
            "flip_mean",
            "flip_frac",
            "envmap_error",
            "envmap_error_floor",
            "irradiance_error",
            "irradiance_error_upward",
            "fallback_frac",
        ):
            pm[k] = _nanmean([s.get(k) for s in ss])
        for label, seqs in (("static", STATIC_CAMERA), ("moving", MOVING_CAMERA)):
            d = [
                np.einsum("fi,fi->f", r["dom"], M.dominant_directions(r["true_sh"]))
                for r in rs
                if r["sequence"] in seqs and np.isfinite(r["true_sh"]).all()
            ]
            if d:
                d = np.concatenate(d)
                pm[f"dot_{label}_mean"], pm[f"dot_{label}_std"] = float(d.mean()), float(d.std())
        st = [s for s in ss if s["sequence"] == "static"]
        if st:
            pm["flicker_light"] = _nanmean([s["flicker_light"] for s in st])
            pm["flicker_light_settled"] = _nanmean([s["flicker_light_settled"] for s in st])
            pm["flicker_image"] = _nanmean([s["flicker_image"] for s in st])
        ls = [s for s in ss if s["sequence"] == "light-switch" and "frames_to_follow" in s]
        if ls:
            pm["frames_to_follow"] = [s["frames_to_follow"] for s in ls]
            pm["frames_to_follow_probe"] = [s.get("frames_to_follow_probe", []) for s in ls]
            pm["frames_to_settle"] = [s.get("frames_to_settle", []) for s in ls]
        if m in PAPER_MS:
            pm["paper_ms_rt_light"] = PAPER_MS[m]
        if m in PAPER_DOT:
            pm["paper_dot_static"], pm["paper_dot_moving"] = PAPER_DOT[m]
        per_method[m] = pm
    return {
        "spec": _jsonable(spec),
        "machine": _machine(),
        "methods": per_method,
        "runs": per_run,
        "notes": [
            "timings: one serial run per (sequence, albedo, method) on this machine (CPU "
            "radiance transfer, Mesa llvmpipe GL); quality from the same run",
            "image metrics against RM's AR image of the same frame; region = virtual pixels "
            "dilated + pixels where either AR image differs from the camera image",
            f"FLIP (LDR, 67 px/deg) on {spec.flip_frames} evenly spaced frames per run; fraction "
            f"of region pixels with FLIP error > {M.FLIP_THRESHOLD}",
        ],
    }


def _machine() -> dict:
    return {
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        # the CPUs this process may run on (1 with PROBELESS_DETERMINISTIC=1: core.determinism)
        "cpus_usable": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "deterministic": determinism.requested(),
        "python": platform.python_version(),
    }


def preset_front(results: dict) -> list:
    """FrontPoints of the measured presets (quality = region quality vs RM, time = median frame)."""
    pts = []
    for name, pm in results["methods"].items():
        if name == "auto" or not np.isfinite(pm["ms_total"]):
            continue
        m = get_method(name)
        pts.append(
            FrontPoint(
                m.spacing,
                m.interleave,
                pm["ms_total"],
                pm["q_region"],
                m.adaptive,
                m.rays,
                m.max_ray_length,
            )
        )
    return pts


def method_order(results: dict) -> list[str]:
    """The methods of `results` in the presets' order, any others (auto) after them."""
    ms = list(results["methods"])
    return [m for m in PRESET_ORDER if m in ms] + [m for m in ms if m not in PRESET_ORDER]
