"""One run of one method on one sequence (`Runner`) and its on-disk cache (out_dir/cache/, one
.npz per run, keyed by `config_hash`), with the default inputs of a run: the synthetic sequence,
the real frame loop and the one virtual scene (`eval_scene()`).

A run dict holds per-frame arrays over F frames (`sh` (F, 16, 3) float64, `dom` (F, 3) float64,
`true_sh` (F, 16, 3) float64 (NaN without truth), `rays` (F,) int, `sad`, `q_region`, `q_whole`
(F,) float, `flip_mean`, `flip_frac` (F,) float (NaN where FLIP did not run), `change_whole`,
`change_region` (F - 1,) float, `ms_<stage>` (F,) float, ms, ...), the reference's AR images
(`ar` (F, H, W, 3) uint8, `vmask` (F, H, W) bool) and one example frame, plus plain meta
(sequence, albedo, method, frames, size, hash).
"""

from __future__ import annotations

import dataclasses
import faulthandler
import hashlib
import json
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from app.evaluation.spec import EVAL_SCENE, EVAL_VERSION, EvalSpec
from app.jsonable import jsonable as _jsonable
from app.pipeline import Pipeline
from app.render import create_context
from core import metrics as M
from core.config import METHODS, Config, MethodConfig, get_method, load_config, register_method
from core.io.recordings import open_recording
from core.scene.mesh import Material, VirtualMesh, VirtualScene, box
from core.synth import ensure_sequence
from core.synth import room as SS

#: where the watchdog writes the stuck frame's traceback.
_WATCH = sys.stderr


def config_hash(*parts) -> str:
    """Stable short hash of dataclasses / plain data (12 hex digits)."""
    s = json.dumps(_jsonable(parts), sort_keys=True, default=str)
    return hashlib.sha1(s.encode()).hexdigest()[:12]


def default_source_factory(name: str, albedo: str, frames: int, size: tuple[int, int], seed: int):
    """The synthetic sequence as a FrameSource (generated into .cache/synth once)."""
    return open_recording(ensure_sequence(name, albedo, frames, size, seed, progress=False))


def eval_scene():
    """The one virtual scene of every evaluation run: a box (18 cm, turned 25 degrees) standing
    on the synthetic room's real table, left of the first view's centre, so it casts shadows on
    real surfaces and real geometry occludes it (the light interactions the methods differ in).
    Placed from the synthetic room's known geometry (core.synth.room), not by floor detection,
    so every method sees exactly the same object. -> VirtualScene (world = first camera frame)."""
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
                out = load_run(path)
                if self.progress is not None:
                    self.progress.total -= spec.frames
                    self.progress.refresh()
                return out
            except Exception as e:  # a run cut off while writing: redo it
                print(f"eval: cache file {path} unreadable ({e}); running again", file=sys.stderr)
        out = self._execute(seq, albedo, m, label, spec, ref, auto)
        out["hash"] = h
        save_run(path, out)
        return out

    def _execute(self, seq, albedo, m, label, spec, ref, auto):
        src = self.source_factory(seq, albedo, spec.frames, spec.size, spec.seed)
        cfg = self.cfg
        if m is not None:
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


def save_run(path: Path, run: dict) -> None:
    arrays = {k: v for k, v in run.items() if isinstance(v, np.ndarray)}
    meta = {k: v for k, v in run.items() if not isinstance(v, np.ndarray)}
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, __meta__=np.array(json.dumps(_jsonable(meta))), **arrays)
    tmp.replace(path)  # atomic: an interrupted write never leaves a half file under the name


def load_run(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        out = {k: z[k] for k in z.files if k != "__meta__"}
        out.update(json.loads(str(z["__meta__"])))
    return out
