"""What flattens the light estimate's contrast (issue 31): the estimator re-run offline on the
samples the pipeline gave it, one suspect changed at a time.

    .venv/bin/python benchmarks/bench_contrast.py [--frames 30] [--size 640x480]
        [--sequences static,cam-move] [--albedo uniform] [--method ART4] [--json out.json]

Runs the pipeline once per sequence (tracked poses) and records every frame's estimator inputs
(linear colour, T_real, points, normals, camera centre, key colour). Then it replays them through
fresh LightEstimators:
- `pipeline`: the inputs as they were (the benchmark's own number);
- `ridge0`, `dark0`, `smooth1`, `huber`, `all_off`: one estimator setting neutralised each (the
  ridge, the dark prior, the output smoothing, the asymmetric Huber thresholds);
- `true_n`: the sample normals replaced by the room's true ones at the nearest mesh vertex, the
  10 cm transfer kept (normals only enter the filters and the albedo spread tests);
- `true_T`: the transfer replaced by the synthetic room's own (1024 unbounded rays per vertex, at
  the nearest vertex): what the estimator reaches with the far field and exact normals;
- `true_T10`: the same vertices' transfer recomputed with rays cut at 0.10 m (the presets'
  length): the far field alone, without raycast-normal error;
- `oracle10`, `oracle_pipe`: the colours replaced by what the 10 cm model predicts (uniform
  albedo x T · true light, with the exact vertices' 10 cm transfer or the pipeline's): what the
  fit reaches when the image obeys its own model (no far field, no noise, no clipping).
Prints the median irradiance errors (all normals, facing up) and the dot per variant, and JSON.
"""

from __future__ import annotations

import argparse
import ast
import json
import pickle
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app import args as argtypes  # noqa: E402
from app.pipeline import Pipeline  # noqa: E402
from benchmarks.bench_accuracy import with_ray_length  # noqa: E402
from core import metrics as M  # noqa: E402
from core.config import load_config  # noqa: E402
from core.io.recordings import open_recording  # noqa: E402
from core.light import sh  # noqa: E402
from core.light.estimator import LightEstimator  # noqa: E402
from core.synth import SEQUENCES, ensure_sequence  # noqa: E402
from core.synth import render as SR  # noqa: E402
from core.synth.room import ALBEDO_UNIFORM  # noqa: E402
from core.synth.truth import _static_state  # noqa: E402


def record(seq: str, albedo: str, method: str, frames: int, size, overrides=None):
    """Run the pipeline; return (cfg, per-frame estimator inputs, true lights)."""
    path = ensure_sequence(seq, albedo, frames, size, 0, progress=False)
    src = open_recording(path)
    cfg = load_config(overrides={**(overrides or {}), "method": method})
    pipe = Pipeline(cfg, src.intrinsics, None, poses="track", render=False)
    rec = []
    upd = pipe.estimator.update

    def spy(i, colour, T, P, N, cc, exposure=None, cluster_hint=None, lost=False):
        rec.append(dict(i=i, colour=np.array(colour), T=np.array(T), P=np.array(P),
                        N=np.array(N), cc=np.array(cc), exposure=exposure,
                        hint=None if cluster_hint is None else np.array(cluster_hint), lost=lost))
        return upd(i, colour, T, P, N, cc, exposure=exposure, cluster_hint=cluster_hint, lost=lost)

    pipe.estimator.update = spy
    truth = []
    for f in src.frames():
        pipe.step(f)
        truth.append(f.light)
    return cfg, rec, np.array(truth)


def replay(cfg_light, rec, truth, skip=5, T_key="T", N_key="N", C_key="colour") -> dict:
    est = LightEstimator(cfg_light)
    irr, up, dots, b1, b2 = [], [], [], [], []
    for r, t in zip(rec, truth, strict=True):
        if C_key == "colour":
            colour = r["colour"]
        else:  # the model's own colours, from the fit's transfer or the unbounded one
            Tc = r["T_true"] if C_key == "model_long" else r[T_key]
            colour = (ALBEDO_UNIFORM * Tc.astype(np.float64) @ t).astype(np.float32)
        e = est.update(r["i"], colour, r[T_key], r["P"], r[N_key], r["cc"],
                       exposure=r["exposure"], cluster_hint=r["hint"], lost=r["lost"])
        if r["i"] < skip or e.fallback:
            continue
        irr.append(M.irradiance_error(e.sh, t))
        up.append(M.irradiance_error(e.sh, t, upward=True))
        dots.append(float(e.dominant_direction @ sh.dominant_direction(t)))
        b1.append(_band_ratio(e.sh, 1) / _band_ratio(t, 1))
        b2.append(_band_ratio(e.sh, 2) / _band_ratio(t, 2))
    return {"irr": float(np.median(irr)), "irr_up": float(np.median(up)),
            "dot": float(np.mean(dots)), "band1": float(np.median(b1)),
            "band2": float(np.median(b2))}


def _band_ratio(l, band):
    """Luminance norm of SH band `band` relative to band 0's: the light's contrast per band."""
    y = np.asarray(l, np.float64) @ sh.LUMINANCE
    sl = slice(band * band, (band + 1) * (band + 1))
    return float(np.linalg.norm(y[sl]) / max(abs(y[0]), 1e-12))


def with_truth(rec):
    """Add T_true, T_true10 and N_true to each frame: the room's vertex nearest each sample."""
    st = _static_state()
    tree = cKDTree(st.mesh.vertices)
    dirs = st.dirs
    for r in rec:
        _, j = tree.query(r["P"].astype(np.float64))
        r["T_true"] = st.T[j].astype(np.float32)
        r["N_true"] = st.mesh.normals[j].astype(np.float32)
        r["_j"] = j
    # 10 cm transfer at the same vertices
    allj = np.unique(np.concatenate([r["_j"] for r in rec]))
    v, n = st.mesh.vertices[allj], st.mesh.normals[allj]
    T10 = _transfer_cut(st.scene, v, n, dirs, 0.10)
    pos = {int(k): i for i, k in enumerate(allj)}
    for r in rec:
        r["T_true10"] = T10[[pos[int(k)] for k in r["_j"]]]


def _transfer_cut(scene, v, n, dirs, length):
    """(V, 16) transfer of vertices v, normals n (V, 3) with rays of at most `length` metres."""
    import open3d as o3d

    Y = sh.basis(dirs.astype(np.float64)).astype(np.float32)  # (K, 16)
    out = np.zeros((len(v), 16), np.float32)
    w = 4.0 * np.pi / len(dirs) / np.pi
    for s in range(0, len(v), 2000):
        vv, nn = v[s:s + 2000], n[s:s + 2000]
        cos = nn @ dirs.T  # (b, K)
        o = vv[:, None, :] + SR.ORIGIN_OFFSET * nn[:, None, :]
        rays = np.concatenate([np.broadcast_to(o, cos.shape + (3,)),
                               np.broadcast_to(dirs[None], cos.shape + (3,))], -1)
        t = scene.cast_rays(o3d.core.Tensor(rays.reshape(-1, 6).astype(np.float32)))["t_hit"]
        vis = t.numpy().reshape(cos.shape) > length
        out[s:s + 2000] = ((vis * np.maximum(cos, 0)) @ Y) * w
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=argtypes.count, default=30)
    ap.add_argument("--size", type=argtypes.size, default="640x480")
    ap.add_argument("--sequences", type=argtypes.names(SEQUENCES, "sequence"), default="static")
    ap.add_argument("--albedo", default="uniform")
    ap.add_argument("--method", default="ART4")
    ap.add_argument("--ray-length", type=argtypes.positive, metavar="L",
                    help="the preset's visibility rays cut at L metres (bench_accuracy's M@Lm)")
    ap.add_argument("--json")
    ap.add_argument("--cache", metavar="DIR",
                    help="keep the recorded inputs here and reuse them (skips the pipeline)")
    ap.add_argument("--variants", default="", help="comma-separated subset of the variants")
    ap.add_argument("--try", dest="tries", action="append", default=[], metavar="NAME:K=V;K=V",
                    help="an extra variant: light settings changed, e.g. "
                         "'r:ridge=(1e-5,1e-4,1e-3,1e-1);huber_delta_dark=0.02' (repeatable); a name "
                         "starting o_ runs on oracle10's data, p_ on oracle_pipe's, t_ on "
                         "true_T10's, f_ on true_T10's fitted to noiseless unbounded-ray colours")
    a = ap.parse_args(argv)
    out = []
    a.method = with_ray_length(a.method, a.ray_length)
    for seq in a.sequences:
        if seq == "dynamic":
            raise SystemExit("bench_contrast: the truth transfer knows the static room only")
        cache = Path(a.cache) / f"{seq}-{a.albedo}-{a.method}-{a.frames}.pkl" if a.cache else None
        if cache is not None and cache.exists():
            cfg, rec, truth = pickle.loads(cache.read_bytes())
        else:
            cfg, rec, truth = record(seq, a.albedo, a.method, a.frames, a.size)
            with_truth(rec)
            if cache is not None:
                cache.parent.mkdir(parents=True, exist_ok=True)
                cache.write_bytes(pickle.dumps((cfg, rec, truth)))
        L = cfg.light
        import dataclasses as dc
        variants = {
            "pipeline": (L, "T", "N"),
            "ridge0": (dc.replace(L, ridge=(0.0, 0.0, 0.0, 0.0)), "T", "N"),
            "dark0": (dc.replace(L, dark_prior=0.0), "T", "N"),
            "smooth1": (dc.replace(L, smoothing=1.0), "T", "N"),
            "huber": (dc.replace(L, huber_delta_dark=L.huber_delta), "T", "N"),
            "all_off": (dc.replace(L, ridge=(0.0, 0.0, 0.0, 0.0), dark_prior=0.0, smoothing=1.0,
                                   huber_delta_dark=L.huber_delta), "T", "N"),
            "ridge2": (dc.replace(L, ridge=(L.ridge[0], L.ridge[1], 0.0, L.ridge[3])), "T", "N"),
            "ridge1": (dc.replace(L, ridge=(L.ridge[0], 0.0, L.ridge[2], L.ridge[3])), "T", "N"),
            "ridge_low": (dc.replace(L, ridge=tuple(r * 0.1 for r in L.ridge)), "T", "N"),
            "dark_cov": (dc.replace(L, dark_coverage=0.05), "T", "N"),
            "dark1": (dc.replace(L, dark_prior=1.0), "T", "N"),
            "one_albedo": (dc.replace(L, albedo_clusters=1), "T", "N"),
            "true_n": (L, "T", "N_true"),
            "true_T": (L, "T_true", "N_true"),
            "true_T10": (L, "T_true10", "N_true"),
            "true_T_huber": (dc.replace(L, huber_delta_dark=L.huber_delta), "T_true", "N_true"),
            # colours made by the 10 cm model itself (uniform albedo): no far field, no noise
            "oracle10": (L, "T_true10", "N_true", "model"),
            "oracle_pipe": (L, "T", "N", "model"),
        }
        for t in a.tries:
            name, _, spec = t.partition(":")
            kv = dict(x.split("=", 1) for x in spec.split(";") if x)
            data = {"o_": ("T_true10", "N_true", "model"), "p_": ("T", "N", "model"),
                    "t_": ("T_true10", "N_true"),
                    "f_": ("T_true10", "N_true", "model_long")}.get(name[:2], ("T", "N"))
            variants[name] = (dc.replace(L, **{k: ast.literal_eval(v) for k, v in kv.items()}),
                              *data)
        pick = [v for v in a.variants.split(",") if v] or list(variants)
        for name in pick:
            lc, tk, nk, *ck = variants[name]
            r = replay(lc, rec, truth, T_key=tk, N_key=nk, C_key=ck[0] if ck else "colour")
            r.update(sequence=seq, albedo=a.albedo, variant=name)
            out.append(r)
            print(f"{seq:<13}{a.albedo:<9}{name:<14}{r['irr']:>7.3f}{r['irr_up']:>7.3f}"
                  f"{r['dot']:>7.3f}{r['band1']:>7.3f}{r['band2']:>7.3f}", flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
