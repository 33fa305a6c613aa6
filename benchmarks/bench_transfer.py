"""Radiance-transfer sampler benchmark: per-frame RT time per preset at 640x480 on a synthetic
moving-camera scene (floor, wall, real boxes, one virtual box), rays traced per frame and the share
of time in tracing / fusion / projection. Also measures the Embree tester modes (split vs
combined) and the world-cache granularity (voxel vs block: flagged share and T_real error).

Usage: .venv/bin/python benchmarks/bench_transfer.py [--frames F] [--size WxH] [--json out.json]
Prints a table and a JSON object. Targets (issue 4, RT + light; this reports RT only):
ART4 <= 60 ms, RM / ART4 >= 10x.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import open3d as o3d

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app import args as argtypes  # noqa: E402
from app.pipeline import light_sample_indices  # noqa: E402
from core.config import PRESET_ORDER, VisibilityConfig, get_method, load_config  # noqa: E402
from core.directions import fibonacci_sphere  # noqa: E402
from core.frames import Intrinsics  # noqa: E402
from core.geometry import look_at  # noqa: E402
from core.light import sh  # noqa: E402
from core.light.estimator import LightEstimator  # noqa: E402
from core.scene.mesh import VirtualMesh, box  # noqa: E402
from core.transfer.sampler import RadianceTransferSampler, VirtualBuffers, brute_force_transfer  # noqa: E402
from core.transfer.visibility import VisibilityTester, offset_origins, primary_raycast  # noqa: E402

VOXEL = 0.0075
PARTS = [
    ((3.0, 0.1, 4.0), (0.0, 0.65, 1.8)),  # floor, top at y = 0.6
    ((3.0, 2.0, 0.1), (0.0, -0.4, 3.0)),  # back wall
    ((0.3, 0.3, 0.3), (-0.35, 0.45, 1.9)),
    ((0.2, 0.4, 0.25), (0.45, 0.4, 2.1)),
    ((0.6, 0.05, 0.4), (-0.1, 0.575, 2.5)),
]
VIRT = ((0.25, 0.25, 0.25), (0.05, 0.475, 1.7))


def scene():
    vs, fs, o = [], [], 0
    for size, c in PARTS:
        v, f = box(size, c)
        # subdivide nothing: the scene is small; Embree cost depends on rays, not triangles here
        vs.append(v)
        fs.append(f + o)
        o += len(v)
    m = o3d.t.geometry.TriangleMesh()
    m.vertex.positions = o3d.core.Tensor(np.concatenate(vs))
    m.triangle.indices = o3d.core.Tensor(np.concatenate(fs).astype(np.int32))
    v, f = box(*VIRT)
    return m, [VirtualMesh(v, f, name="virtual box")]


def pose_at(i: int) -> np.ndarray:
    a = 0.02 * i  # smooth arc around the virtual box
    eye = np.array([1.5 * np.sin(a) * 0.5, -0.1, 1.7 - 1.6 * np.cos(a)])
    return look_at(eye, np.array([0.0, 0.5, 1.8]), np.array([0.0, -1.0, 0.0]))


def frames(n, intr, mesh, vms):
    out = []
    for i in range(n):
        T = pose_at(i)
        r = primary_raycast(mesh, intr, T)
        maps = SimpleNamespace(depth=r["depth"], points=r["points"], normals=r["normals"], valid=r["valid"], colors=None)
        out.append((T, maps, VirtualBuffers.from_meshes(vms, intr, T, r["depth"])))
    return out


#: the light the synthetic observations are made from (a key light from above-left + ambient).
TRUE_LIGHT = sh.directional_light(np.array([-0.4, -0.8, -0.45]), (2.0, 1.8, 1.5))
TRUE_LIGHT[0] += (0.6, 0.6, 0.7)


def run_preset(method, vis, intr, mesh, vms, seq, warm):
    """RT sampler and, on its real samples, the light estimator (the pipeline's sample choice;
    observations = 0.5 x T_real . TRUE_LIGHT): the paper's rt + light figure in one run."""
    smp = RadianceTransferSampler(method, vis, VOXEL)
    cfg = load_config()
    est = LightEstimator(cfg.light)
    rows = []
    for i, (T, maps, vb) in enumerate(seq):
        res = smp.process(i, intr, T, maps, vb, mesh, vms, real_mesh_version=0)
        t0 = time.perf_counter()
        idx = light_sample_indices(res, vb.mask, cfg.light.max_samples)
        obs = np.clip(0.5 * (res.T_real[idx] @ TRUE_LIGHT.astype(np.float32)), 0, 1).astype(np.float32)
        L = est.update(i, obs, res.T_real[idx], res.points[idx], res.normals[idx], T[:3, 3])
        light_ms = (time.perf_counter() - t0) * 1e3
        if i >= warm:
            dot = float(np.dot(L.dominant_direction, sh.dominant_direction(TRUE_LIGHT)))
            rows.append((res.ms, res.rays_traced, len(res.pixels), len(res.dense_pixels),
                         res.stats.get("world_flagged", 0), light_ms, dot))
    return smp, res, rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=argtypes.count, default=10, help="frames per preset (RM: 2)")
    ap.add_argument("--size", type=argtypes.size, default="640x480")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    w, h = a.size
    f = w * 525.0 / 640.0
    intr = Intrinsics(f, f, (w - 1) / 2, (h - 1) / 2, w, h)
    mesh, vms = scene()
    seq = frames(a.frames, intr, mesh, vms)
    vis = VisibilityConfig()
    out = {"size": [w, h], "frames": a.frames, "presets": {}}

    print(f"RT sampler benchmark {w}x{h}, {a.frames} frames (RM: 2), median ms per frame")
    print(f"{'preset':7s} {'rt ms':>8s} {'rays':>9s} {'samples':>8s} {'dense':>6s} {'flagged':>8s} {'trace%':>7s} {'fusion%':>8s} {'proj%':>6s} {'select%':>8s}")
    for name in PRESET_ORDER:
        m = get_method(name)
        n_fr = 2 if name == "RM" else a.frames
        warm = 0 if name == "RM" else min(m.interleave + 1, n_fr - 1)
        _, _, rows = run_preset(m, vis, intr, mesh, vms, seq[:n_fr], warm)
        tot = np.array([r[0]["total"] for r in rows])
        med = float(np.median(tot))
        share = {k: float(np.median([r[0][k] / r[0]["total"] for r in rows])) for k in ("trace", "fusion", "projection", "selection")}
        rays = int(np.median([r[1] for r in rows]))
        light = float(np.median([r[5] for r in rows]))
        both = float(np.median([r[0]["total"] + r[5] for r in rows]))
        rec = {
            "light_ms_median": light, "rt_light_ms_median": both,
            "light_dot_median": float(np.median([r[6] for r in rows])),
            "rt_ms_median": med, "rays_traced": rays, "samples": int(np.median([r[2] for r in rows])),
            "dense": int(np.median([r[3] for r in rows])), "world_flagged": int(np.median([r[4] for r in rows])),
            "share": share, "ms_median": {k: float(np.median([r[0][k] for r in rows])) for k in rows[0][0]},
        }
        out["presets"][name] = rec
        print(f"{name:7s} {med:8.1f} {rays:9d} {rec['samples']:8d} {rec['dense']:6d} {rec['world_flagged']:8d} "
              f"{100*share['trace']:6.0f}% {100*share['fusion']:7.0f}% {100*share['projection']:5.0f}% {100*share['selection']:7.0f}%")
    rm, art4 = out["presets"]["RM"]["rt_light_ms_median"], out["presets"]["ART4"]["rt_light_ms_median"]
    out["RM_over_ART4"] = rm / art4
    print("rt + light ms (median): " + ", ".join(f"{k} {v['rt_light_ms_median']:.1f} (light {v['light_ms_median']:.1f})" for k, v in out["presets"].items()))
    print(f"RM / ART4 (rt + light) = {rm / art4:.1f}x (target >= 10x); ART4 {art4:.1f} ms (target <= 60 ms)")

    # tester modes: rays from the RM samples of frame 0 (all front directions)
    T, maps, vb = seq[0]
    v = maps.valid
    p, n = maps.points[v], maps.normals[v]
    d = fibonacci_sphere(81)
    pi, ki = np.nonzero(n @ d.T > 0)
    sel = np.random.default_rng(0).choice(len(pi), size=min(len(pi), 2_000_000), replace=False)
    o = offset_origins(p[pi[sel]], n[pi[sel]], VOXEL, vis)
    dd = d[ki[sel]]
    out["tester"] = {}
    for mode in ("split", "combined"):
        t = VisibilityTester(vis, mode=mode)
        t.set_real_mesh(mesh, 0)
        t.set_virtual_meshes(vms)
        t.test(o[:1000], dd[:1000])
        t0 = time.perf_counter()
        t.test(o, dd, 0.10)
        dt = time.perf_counter() - t0
        out["tester"][mode] = {"rays": len(o), "s": dt, "Mrays_per_s": len(o) / dt / 1e6}
        print(f"tester {mode:8s}: {len(o) / dt / 1e6:5.2f} M rays/s (real + virtual flags, {len(o)} rays)")

    # world-cache granularity: ART4 over the sequence, flagged share and T_real error at the end
    out["world_cell"] = {}
    ref_t = VisibilityTester(vis)
    ref_t.set_real_mesh(mesh, 0)
    for cell in ("voxel", "block"):
        vc = dataclasses.replace(vis, world_cache_cell=cell)
        smp, res, rows = run_preset(get_method("ART4"), vc, intr, mesh, vms, seq, min(5, a.frames - 1))
        flagged = smp.world.lookup(res.points) & ~res.is_virtual
        Tr, _ = brute_force_transfer(res.points[flagged], res.normals[flagged], ref_t, d, 0.10, VOXEL, vis)
        err = np.linalg.norm(res.T_real[flagged] - Tr, axis=1) / np.maximum(np.linalg.norm(Tr, axis=1), 1e-6)
        rec = {
            "flagged_share": float(flagged.mean()),
            "T_real_rel_err_mean": float(err.mean()) if len(err) else 0.0,
            "T_real_rel_err_p99": float(np.percentile(err, 99)) if len(err) else 0.0,
            "rt_ms_median": float(np.median([r[0]["total"] for r in rows])),
            "rays_traced": int(np.median([r[1] for r in rows])),
        }
        out["world_cell"][cell] = rec
        print(f"world cache {cell:5s}: flagged {100 * rec['flagged_share']:4.1f}% of samples, T_real err mean "
              f"{100 * rec['T_real_rel_err_mean']:.2f}% p99 {100 * rec['T_real_rel_err_p99']:.2f}%, "
              f"ART4 {rec['rt_ms_median']:.1f} ms, {rec['rays_traced']} rays")
    print(json.dumps(out, indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
