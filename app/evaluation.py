"""`probeless eval`: the paper's section 5 reproduced and extended (speed against accuracy).

Every method preset (RM, REG4, REG8, ART1, ART4, ART8, plus the `auto` operating point) runs on
every synthetic sequence (the paper's five: static, light-move, cam-move, both-move, dynamic; and
our handheld and light-switch), in both albedo modes, each frame through the whole pipeline to the
final AR image with the same virtual scene (`eval_scene()`: a box on the synthetic room's real
table, placed from the room's known geometry, so every method sees exactly the same object).

Runs are cached per (sequence, albedo, method, config hash) under out_dir/cache/ (one .npz per
run), so an interrupted evaluation resumes at the run it was in. RM runs first on each sequence:
its AR images are the reference of the image metrics and are kept in its cache file.

Timing and quality come from the same, serial run: this machine has 2 cores, and parallel
processes would corrupt the timings (the issue allows parallel quality runs; on 2 cores they
would gain nothing).

Public API: `run_eval(out_dir, ...) -> dict` (the numbers, also written as out_dir/results.json,
out_dir/report.md and PNGs), `main_eval(args)` for the CLI, `write_readme(results, path)` for
the README tables between `<!-- eval:begin -->` and `<!-- eval:end -->`, and `Runner` (one run
of one method on one sequence, used by benchmarks/bench_sweep.py).
"""

from __future__ import annotations

import dataclasses
import faulthandler
import hashlib
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.jsonable import jsonable as _jsonable
from core import determinism
from core.config import PRESET_ORDER, Config, MethodConfig, get_method, load_config
from core.metrics import light as M

#: bump when what a run stores or how a metric is computed changes (invalidates the cache).
EVAL_VERSION = 1
PAPER_SEQUENCES = ("static", "light-move", "cam-move", "both-move", "dynamic")
EXTRA_SEQUENCES = ("handheld", "light-switch")
DEFAULT_SEQUENCES = PAPER_SEQUENCES + EXTRA_SEQUENCES
ALBEDOS = ("uniform", "varied")
#: the default evaluation's albedo: the paper's protocol (one albedo). Both albedos double the
#: time: 640x480 x 100 frames x 7 sequences x 7 methods measured ~9 s per frame for all methods
#: together on this 2-core machine under load, ~1.8 h for one albedo (2 h is the limit here).
DEFAULT_ALBEDOS = ("uniform",)
#: camera still / moving, for Table 1 (light-switch and handheld are reported per sequence only).
STATIC_CAMERA = ("static", "light-move")
MOVING_CAMERA = ("cam-move", "both-move", "dynamic")
#: the virtual scene of every run (`eval_scene()`: a box on the synthetic room's real table).
EVAL_SCENE = "eval-box-v1"
#: FLIP costs ~0.6 s per 640x480 frame on this machine: it runs on this many evenly spaced frames
#: per run (the frame-level mean is stable long before 100 frames on smooth sequences).
FLIP_FRAMES = 5
SEED = 0
#: `probeless eval`: a frame running longer than this is stuck (a 640x480 RM frame takes ~2-5 s
#: here); the process exits with a traceback and a rerun resumes from the cache, s.
WATCHDOG_S = 600.0
_WATCH = sys.stderr

#: the paper's Figure 5 (GeForce 780, 640x480): radiance transfer + light estimation, ms.
PAPER_MS = {"RM": 203.5, "REG4": 88.9, "REG8": 83.4, "ART1": 117.1, "ART4": 85.3, "ART8": 79.8}
#: the paper's Table 1: dominant-direction dot product (static camera, moving camera).
PAPER_DOT = {"RM": (0.949, 0.962), "ART4": (0.948, 0.956)}


@dataclass(frozen=True)
class EvalSpec:
    """What one evaluation covers."""

    sequences: tuple[str, ...] = DEFAULT_SEQUENCES
    albedos: tuple[str, ...] = DEFAULT_ALBEDOS
    methods: tuple[str, ...] = PRESET_ORDER
    #: frames per sequence.
    frames: int = 100
    #: image size (width, height), pixels.
    size: tuple[int, int] = (640, 480)
    #: run the `auto` preset too.
    auto: bool = True
    #: frame-time budget of `auto`, ms (None: geometric mean of the front's fastest and slowest).
    budget_ms: float | None = None
    flip_frames: int = FLIP_FRAMES
    seed: int = SEED


#: `--quick`: three short, small sequences, one albedo, all six presets (+ auto). 192x144, not
#: 160x120: the reconstruction raycasts at half resolution with Open3D's range map 8x coarser,
#: and 60 rows / 8 is not whole (observed: VoxelBlockGrid.ray_cast intermittently spinning forever
#: at 160x120; 72 / 8 = 9 rows is whole).
QUICK = EvalSpec(
    sequences=("static", "cam-move", "light-switch"),
    albedos=("uniform",),
    frames=8,
    size=(192, 144),
    flip_frames=2,
)


# ---------------------------------------------------------------------------------------------
# one run


def config_hash(*parts) -> str:
    """Stable short hash of dataclasses / plain data (12 hex digits)."""
    s = json.dumps(_jsonable(parts), sort_keys=True, default=str)
    return hashlib.sha1(s.encode()).hexdigest()[:12]


def default_source_factory(name: str, albedo: str, frames: int, size: tuple[int, int], seed: int):
    """The synthetic sequence as a FrameSource (generated into .cache/synth once)."""
    from core.io.recordings import open_recording
    from core.synth import ensure_sequence

    return open_recording(ensure_sequence(name, albedo, frames, size, seed, progress=False))


def eval_scene():
    """The one virtual scene of every evaluation run: a box (18 cm, turned 25 degrees) standing
    on the synthetic room's real table, left of the first view's centre, so it casts shadows on
    real surfaces and real geometry occludes it (the light interactions the methods differ in).
    Placed from the synthetic room's known geometry (core.synth.room), not by floor detection,
    so every method sees exactly the same object. -> VirtualScene (world = first camera frame)."""
    from core.scene.mesh import Material, VirtualMesh, VirtualScene, box
    from core.synth import room as SS

    edge = 0.18
    v, t = box((edge, edge, edge))
    a = np.deg2rad(25.0)
    room_from_object = np.eye(4)
    room_from_object[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    room_from_object[:3, 3] = (-0.25, 0.35, SS.TABLE_TOP_Z[1] + edge / 2 + 1e-3)
    mat = Material(
        albedo=(0.65, 0.25, 0.15), specular=(0.15, 0.15, 0.15), shininess=40.0, name="eval-box"
    )
    return VirtualScene(
        [VirtualMesh(v, t, SS.WORLD_FROM_ROOM @ room_from_object, mat, name=EVAL_SCENE)]
    )


def default_pipeline_factory(cfg: Config, intrinsics, ctx=None):
    """The real frame loop with `eval_scene()`, recorded (ground-truth) poses."""
    from app.pipeline import Pipeline

    return Pipeline(cfg, intrinsics, eval_scene(), poses="recording", render=True, ctx=ctx)


class Runner:
    """Runs one method on one sequence and caches the result (out_dir/cache/*.npz).

    source_factory(name, albedo, frames, size, seed) -> FrameSource (len, iteration over
    RGBDFrames with `.light`); pipeline_factory(cfg, intrinsics, ctx) -> object with
    `.step(frame) -> FrameResult` and `.set_method(m)`. Defaults: core.synth.sequences + app.pipeline.
    """

    def __init__(
        self,
        out_dir: str | Path,
        cfg: Config | None = None,
        source_factory: Callable | None = None,
        pipeline_factory: Callable | None = None,
        progress=None,
        watchdog_s: float | None = None,
    ):
        self.out_dir = Path(out_dir)
        self.cache_dir = self.out_dir / "cache"
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        self.cfg = cfg if cfg is not None else load_config()
        self.source_factory = source_factory or default_source_factory
        self.pipeline_factory = pipeline_factory or default_pipeline_factory
        self.progress = progress  # a tqdm bar (or None)
        #: exit the process (traceback on stderr) when one frame takes longer, s; None = off.
        #: Finished runs are cached, so a rerun resumes. For the CLI, not for library use.
        self.watchdog_s = watchdog_s
        self._ctx = None
        self._uses_gl = pipeline_factory is None

    # -- GL context shared by all runs (one per process; llvmpipe contexts are expensive)
    def _context(self):
        if self._uses_gl and self._ctx is None:
            from app.render import create_context

            self._ctx = create_context(headless=True)
        return self._ctx

    def _key(self, seq, albedo, method_id, method_data, spec: EvalSpec, ref_hash):
        h = config_hash(
            EVAL_VERSION,
            dataclasses.replace(self.cfg, method="-"),
            method_data,
            seq,
            albedo,
            spec.frames,
            spec.size,
            spec.seed,
            spec.flip_frames,
            EVAL_SCENE,
            ref_hash,
        )
        return f"{seq}__{albedo}__{method_id}__{h}", h

    def run(
        self,
        seq: str,
        albedo: str,
        method: MethodConfig | str,
        spec: EvalSpec,
        ref: dict | None = None,
        auto=None,
    ) -> dict:
        """One run; `ref` is RM's run on the same sequence (None: this run is the reference and
        keeps its AR images). `auto`: an AutoPreset driving the method per frame (then `method`
        is just its label). Returns the run dict (numpy arrays + meta)."""
        m = None if auto is not None else get_method(method)
        label = str(method) if auto is not None else m.name
        mdata = (
            {"auto": [dataclasses.asdict(p) for p in auto.front], "budget": auto.budget_ms}
            if auto is not None
            else dataclasses.asdict(m)
        )
        name, h = self._key(seq, albedo, label, mdata, spec, ref["hash"] if ref else None)
        path = self.cache_dir / f"{name}.npz"
        if path.is_file():
            try:
                out = _load_run(path)
                if self.progress is not None:
                    self.progress.total -= spec.frames
                    self.progress.refresh()
                return out
            except Exception as e:  # a run cut off while writing: redo it
                print(f"eval: cache file {path} unreadable ({e}); running again", file=sys.stderr)
        out = self._execute(seq, albedo, m, label, spec, ref, auto)
        out["hash"] = h
        _save_run(path, out)
        return out

    def _execute(self, seq, albedo, m, label, spec, ref, auto):
        src = self.source_factory(seq, albedo, spec.frames, spec.size, spec.seed)
        cfg = self.cfg
        if m is not None:
            from core.config import METHODS, register_method

            if m.name not in METHODS or METHODS[m.name] != m:
                register_method(m)
            cfg = dataclasses.replace(cfg, method=m.name)
        pipe = self.pipeline_factory(cfg, src.intrinsics, self._context())
        n = min(len(src), spec.frames)
        flip_at = set(np.linspace(0, n - 1, min(spec.flip_frames, n)).round().astype(int).tolist())
        example = n // 2
        rec: dict[str, list] = {
            k: []
            for k in (
                "sh",
                "dom",
                "true_sh",
                "rays",
                "fallback",
                "sad",
                "q_region",
                "q_whole",
                "flip_mean",
                "flip_frac",
                "change_whole",
                "change_region",
                "spacing",
                "interleave",
                "region_frac",
            )
        }
        ms: dict[str, list] = {}
        ar_all, vm_all = [], []
        prev_ar = None
        out: dict = {
            "sequence": seq,
            "albedo": albedo,
            "method": label,
            "frames": n,
            "size": list(spec.size),
        }
        for i, frame in enumerate(src):
            if i >= n:
                break
            if self.watchdog_s:  # a frame stuck in native code cannot be interrupted: exit
                faulthandler.dump_traceback_later(self.watchdog_s, exit=True, file=_WATCH)
            res = auto.step(pipe, frame) if auto is not None else pipe.step(frame)
            if self.watchdog_s:
                faulthandler.cancel_dump_traceback_later()
            if res.ar_image is None:
                raise RuntimeError("the evaluation needs AR images: the pipeline must render")
            ar = np.asarray(res.ar_image, dtype=np.uint8)
            cam = np.asarray(res.camera_image, dtype=np.uint8)
            vm = np.asarray(res.virtual_mask, dtype=bool)
            for k, v in res.ms.items():
                ms.setdefault(k, []).append(float(v))
            meth = getattr(pipe, "method", None)
            rec["spacing"].append(getattr(meth, "spacing", -1))
            rec["interleave"].append(getattr(meth, "interleave", -1))
            rec["sh"].append(np.asarray(res.light.sh, dtype=np.float64))
            rec["dom"].append(np.asarray(res.light.dominant_direction, dtype=np.float64))
            rec["fallback"].append(bool(getattr(res.light, "fallback", False)))
            rec["true_sh"].append(
                np.full((16, 3), np.nan)
                if frame.light is None
                else np.asarray(frame.light, dtype=np.float64)
            )
            rec["rays"].append(int(res.transfer.rays_traced))
            if ref is None:  # the reference itself
                ref_ar, ref_vm = ar, vm
                ar_all.append(ar)
                vm_all.append(vm)
            else:
                ref_ar, ref_vm = ref["ar"][i], ref["vmask"][i]
            region = M.region_mask(vm | ref_vm, cam, (ar, ref_ar))
            rec["region_frac"].append(float(region.mean()))
            rec["sad"].append(M.sad(ar, ref_ar))
            rec["q_region"].append(M.quality(ar, ref_ar, region))
            rec["q_whole"].append(M.quality(ar, ref_ar))
            if i in flip_at:
                fm, ff = M.flip_stats(ref_ar, ar, region) if ref is not None else (0.0, 0.0)
            else:
                fm, ff = np.nan, np.nan
            rec["flip_mean"].append(fm)
            rec["flip_frac"].append(ff)
            if prev_ar is not None:
                rec["change_whole"].append(M.image_change(prev_ar, ar))
                rec["change_region"].append(M.image_change(prev_ar, ar, region))
            prev_ar = ar
            if i == example:
                out["example_ar"] = ar
                out["example_cam"] = cam
                out["example_index"] = i
            if self.progress is not None:
                self.progress.update(1)
                self.progress.set_postfix_str(
                    f"{seq}/{albedo}/{label} {res.ms.get('total', 0):.0f} ms"
                )
        if hasattr(pipe, "close"):
            pipe.close()
        for k, v in rec.items():
            out[k] = np.array(v)
        for k, v in ms.items():
            out[f"ms_{k}"] = np.array(v)
        if ref is None:
            out["ar"] = np.array(ar_all)
            out["vmask"] = np.array(vm_all)
        return out


def _save_run(path: Path, run: dict) -> None:
    arrays = {k: v for k, v in run.items() if isinstance(v, np.ndarray)}
    meta = {k: v for k, v in run.items() if not isinstance(v, np.ndarray)}
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, __meta__=np.array(json.dumps(_jsonable(meta))), **arrays)
    tmp.replace(path)  # atomic: an interrupted write never leaves a half file under the name


def _load_run(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        out = {k: z[k] for k in z.files if k != "__meta__"}
        out.update(json.loads(str(z["__meta__"])))
    return out


# ---------------------------------------------------------------------------------------------
# summaries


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
            from core.synth import probe_light_sh

            probe = probe_light_sh(run["sequence"], len(true), run["albedo"])
            s["dot_probe_mean"] = float(
                np.einsum("fi,fi->f", run["dom"], M.dominant_directions(probe)).mean())
        if run["sequence"] == "light-switch":
            from core.synth import floor_plane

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
    from core import synth as synth

    try:
        return all(np.allclose(synth.light_sh(run["sequence"], f, len(true), run["albedo"]), true[f],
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
    import os
    import platform

    return {
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        # the CPUs this process may run on (1 with PROBELESS_DETERMINISTIC=1: core.determinism)
        "cpus_usable": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "deterministic": determinism.requested(),
        "python": platform.python_version(),
    }


# ---------------------------------------------------------------------------------------------
# the evaluation


def preset_front(results: dict) -> list:
    """FrontPoints of the measured presets (quality = region quality vs RM, time = median frame)."""
    from app.auto_preset import FrontPoint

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
    """Run the evaluation (see the module docstring) and write out_dir/{results.json, report.md,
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
        from tqdm import tqdm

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
        from app.auto_preset import AutoPreset, front_from_points, load_front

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
                run = _load_run(files[-1])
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
    """CLI entry: args.out, args.quick, args.json, args.frames, args.budget_ms, args.readme."""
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
    if getattr(args, "readme", False):
        from core.config import ROOT

        write_readme(res, ROOT / "README.md")
    print(f"eval: report in {Path(args.out) / 'report.md'}", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------------------------
# report: Markdown tables + PNG plots (matplotlib, Agg)

README_BEGIN = "<!-- eval:begin -->"
README_END = "<!-- eval:end -->"


def _f(x, fmt="{:.1f}", none="-"):
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return none
    return fmt.format(x)


def _method_order(results: dict) -> list[str]:
    ms = list(results["methods"])
    return [m for m in PRESET_ORDER if m in ms] + [m for m in ms if m not in PRESET_ORDER]


def tables_markdown(results: dict) -> str:
    """The report's tables as Markdown (also what goes into README.md)."""
    spec = results["spec"]
    pm = results["methods"]
    order = _method_order(results)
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


def write_readme(results: dict, readme: str | Path) -> None:
    """Replace the text between README_BEGIN and README_END in `readme` by the generated tables.
    Raises ValueError when the markers are missing or out of order."""
    readme = Path(readme)
    text = readme.read_text()
    a, b = text.find(README_BEGIN), text.find(README_END)
    if a < 0 or b < 0 or b < a:
        raise ValueError(f"{readme}: markers {README_BEGIN} ... {README_END} not found")
    body = "\n" + tables_markdown(results) + "\n"
    readme.write_text(text[: a + len(README_BEGIN)] + body + text[b:])


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_fps(results: dict, path: Path) -> None:
    plt = _plt()
    order = _method_order(results)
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
    plt = _plt()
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
    for m in _method_order(results):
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
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4.2))
    order = _method_order(results)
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
    plt = _plt()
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
    plt = _plt()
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
    from core.light.envmap import equirect, tonemap

    plt = _plt()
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
