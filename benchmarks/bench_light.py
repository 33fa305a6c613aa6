"""Light-estimation benchmark on the synthetic sequences (recon-free): ground-truth poses, normals
from the depth image, the closed-form unoccluded transfer (core.light.sh.unoccluded_transfer), the
estimator on every `spacing`-th pixel. Reports per sequence and albedo variant the dominant-
direction dot product against the ground truth (mean, std: the paper's Table 1), the env-map
error (docs/DESIGN.md section 2, median over frames), the irradiance-map error
(core.metrics.light.irradiance_error, median) and the estimator's ms per frame; prints a table
and JSON. The lead extends it to run through the reconstruction and the RT sampler.

    .venv/bin/python benchmarks/bench_light.py [--frames 30] [--size 160x120] [--sequences a,b]
        [--albedo uniform,varied] [--spacing 2] [--recording PATH] [--json out.json]

`--recording PATH` runs the estimator on a real recording with poses (e.g.
../shared/data/open3d_redwood_sample) and reports where the dominant direction points, in the
recording's world (its poses') and in the first camera's frame (x right, y down, z forward).
Timings measured on a shared machine are indicative only.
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
from core import metrics as M  # noqa: E402
from core.config import LightConfig, load_config  # noqa: E402
from core.frames import backproject, srgb_to_linear  # noqa: E402
from core.light import envmap as em  # noqa: E402
from core.light import sh as shm  # noqa: E402
from core.light.estimator import LightEstimator  # noqa: E402
from core.synth import ALBEDOS, SEQUENCES  # noqa: E402


def depth_normals(points: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) camera points, (H, W) valid -> (H, W, 3) unit normals facing the camera (central
    differences) and their validity."""
    n = np.zeros_like(points)
    dx = points[1:-1, 2:] - points[1:-1, :-2]
    dy = points[2:, 1:-1] - points[:-2, 1:-1]
    c = np.cross(dx, dy)
    norm = np.linalg.norm(c, axis=-1, keepdims=True)
    ok = np.zeros(valid.shape, dtype=bool)
    inner = (
        valid[1:-1, 1:-1] & valid[1:-1, 2:] & valid[1:-1, :-2] & valid[2:, 1:-1] & valid[:-2, 1:-1]
    )
    inner &= norm[..., 0] > 0
    c = np.where(norm > 0, c / np.maximum(norm, 1e-30), 0.0)
    flip = (c * points[1:-1, 1:-1]).sum(-1) > 0
    c[flip] = -c[flip]
    n[1:-1, 1:-1] = c
    ok[1:-1, 1:-1] = inner
    return n, ok


def frame_samples(frame, spacing: int):
    """RGBDFrame with world_from_camera -> colour (M, 3) linear, T (M, 16), points and normals
    (M, 3) world, camera centre (3,)."""
    P = backproject(frame.depth, frame.intrinsics)
    valid = frame.depth > 0
    N, ok = depth_normals(P, valid)
    sl = (slice(spacing // 2, None, spacing), slice(spacing // 2, None, spacing))
    ok = ok[sl]
    P, N = P[sl][ok], N[sl][ok]
    col = srgb_to_linear(frame.color)[sl][ok]
    wfc = np.eye(4) if frame.world_from_camera is None else np.asarray(frame.world_from_camera)
    R, t = wfc[:3, :3], wfc[:3, 3]
    Pw = (P.astype(np.float64) @ R.T + t).astype(np.float32)
    Nw = (N.astype(np.float64) @ R.T).astype(np.float32)
    T = shm.unoccluded_transfer(Nw)
    return col.astype(np.float32), T.astype(np.float32), Pw, Nw, t


def run_source(src, cfg: LightConfig, spacing: int, frames: int | None, env_size=(64, 32)):
    est = LightEstimator(cfg)
    rows = []
    first_from_world = None
    for frame in src.frames(0, frames):
        if first_from_world is None:
            wfc = np.eye(4) if frame.world_from_camera is None else frame.world_from_camera
            first_from_world = np.linalg.inv(np.asarray(wfc, dtype=np.float64))
        col, T, P, N, cc = frame_samples(frame, spacing)
        t0 = time.perf_counter()
        e = est.update(frame.index, col, T, P, N, cc, exposure=frame.exposure)
        ms = (time.perf_counter() - t0) * 1e3
        row = {"index": int(frame.index), "ms": ms, "bands": e.bands, "fallback": e.fallback,
               "gain": e.gain, "samples": e.diagnostics["samples_used"],
               "dominant_direction": e.dominant_direction.tolist(),
               "dominant_direction_first_camera": (first_from_world[:3, :3]
                                                   @ e.dominant_direction).tolist(),
               "reset": e.diagnostics["reset"]}
        if frame.light is not None:
            gt = np.asarray(frame.light, dtype=np.float64)
            row["dot"] = float(e.dominant_direction @ shm.dominant_direction(gt))
            row["env_error"] = em.env_error(em.equirect(e.sh, *env_size), em.equirect(gt, *env_size))
            row["irr_error"] = M.irradiance_error(e.sh, gt, *env_size)
        rows.append(row)
    return rows


def summarise(rows) -> dict:
    out = {"frames": len(rows), "ms_mean": float(np.mean([r["ms"] for r in rows])) if rows else None,
           "fallback_frames": int(sum(r["fallback"] for r in rows)),
           "bands_mean": float(np.mean([r["bands"] for r in rows])) if rows else None}
    dots = [r["dot"] for r in rows if "dot" in r and not r["fallback"]]
    if dots:
        out["dot_mean"] = float(np.mean(dots))
        out["dot_std"] = float(np.std(dots))
        errs = [r["env_error"] for r in rows if "env_error" in r and np.isfinite(r["env_error"])]
        out["env_error_median"] = float(np.median(errs)) if errs else None
        ie = [r["irr_error"] for r in rows if "irr_error" in r and np.isfinite(r["irr_error"])]
        out["irr_error_median"] = float(np.median(ie)) if ie else None
    for key in ("dominant_direction", "dominant_direction_first_camera"):
        if rows:
            d = np.mean([r[key] for r in rows], axis=0)
            out[f"{key}_mean"] = (d / max(np.linalg.norm(d), 1e-12)).tolist()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=argtypes.count, default=30)
    ap.add_argument("--size", type=argtypes.size, default="160x120")
    ap.add_argument("--sequences", type=argtypes.names(SEQUENCES, "sequence"), default=None,
                    help="comma list (default: all)")
    ap.add_argument("--albedo", type=argtypes.names(ALBEDOS, "albedo"), default="uniform,varied")
    ap.add_argument("--spacing", type=argtypes.count, default=2)
    ap.add_argument("--recording", default=None)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    cfg = load_config().light
    from core.io.recordings import open_recording

    results = {}
    if a.recording:
        src = open_recording(a.recording)
        rows = run_source(src, cfg, max(a.spacing, 4), a.frames)
        results[Path(a.recording).name] = summarise(rows)
    else:
        from core.synth import ensure_sequence

        w, h = a.size
        names = a.sequences or list(SEQUENCES)
        for name in names:
            for alb in a.albedo:
                path = ensure_sequence(name, alb, a.frames, (w, h), 0, progress=False)
                rows = run_source(open_recording(path), cfg, a.spacing, a.frames)
                s = summarise(rows)
                if name == "light-switch":
                    s["switch_follow_frames"] = _switch_follow(rows)
                results[f"{name}/{alb}"] = s
    print(f"{'sequence':28s} {'dot mean':>9s} {'dot std':>8s} {'env err':>8s} {'irr err':>8s} "
          f"{'bands':>6s} {'ms':>7s} {'fallbk':>6s}")
    for k, s in results.items():
        f = lambda v, p=3: "-" if v is None else f"{v:.{p}f}"  # noqa: E731
        print(f"{k:28s} {f(s.get('dot_mean')):>9s} {f(s.get('dot_std')):>8s} "
              f"{f(s.get('env_error_median')):>8s} {f(s.get('irr_error_median')):>8s} "
              f"{f(s.get('bands_mean'), 2):>6s} "
              f"{f(s.get('ms_mean'), 1):>7s} {s['fallback_frames']:>6d}")
    js = json.dumps(results, indent=1)
    print(js)
    if a.json:
        Path(a.json).write_text(js)
    return 0


def _switch_follow(rows) -> int | None:
    """Frames after the largest ground-truth light jump until the estimate's dot > 0.9 again."""
    dots = [r.get("dot", 0.0) for r in rows]
    resets = [i for i, r in enumerate(rows) if r["reset"]]
    bad = [i for i, d in enumerate(dots) if d < 0.9]
    if not bad:
        return 0
    start = bad[0]
    for i in range(start, len(dots)):
        if dots[i] >= 0.9:
            return i - start
    return None if not resets else len(dots) - start


if __name__ == "__main__":
    raise SystemExit(main())
