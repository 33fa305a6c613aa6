"""Renderer timings per pass (G-buffer, shading, upsampling, compositing, ...) at 640x480.

Headless EGL (Mesa llvmpipe here, NVIDIA EGL on GPU machines). Each pass is timed wall-clock with
ctx.finish() around it (Renderer(timing=True)); the first frame (shader compilation: program build
plus the driver's lazy compile at the first draw) is reported apart. Inputs: a virtual box on a
real floor, closed-form transfer at the grid (timings do not depend on the values), dense samples
around the box silhouette as the adaptive sampler would pick them.

    .venv/bin/python benchmarks/bench_render.py [--size 640x480] [--frames 10] [--spacing 4]
        [--msaa 4] [--json out.json]

Prints a table and a JSON line. Target: every pass <= 50 ms at 640x480 on llvmpipe.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app import args as argtypes  # noqa: E402
from app.render import Renderer, create_context  # noqa: E402
from app.render.context import context_info  # noqa: E402
from core.config import RenderConfig  # noqa: E402
from core.frames import Intrinsics  # noqa: E402
from core.light import sh  # noqa: E402
from core.scene.mesh import Material, VirtualMesh, VirtualScene, box  # noqa: E402

PASSES = ("gbuffer", "gbuffer_readback", "upload", "shading", "upsampling", "compositing", "encode", "readback")
TARGET_MS = 50.0


def make_inputs(w: int, h: int, spacing: int):
    """Floor (world y = 0) seen from 1 m above, pitched 40 degrees down; a 0.3 m box on it."""
    intr = Intrinsics(0.9 * w, 0.9 * w, (w - 1) / 2, (h - 1) / 2, w, h)
    th = np.radians(40.0)
    s, c = np.sin(th), np.cos(th)
    wfc = np.eye(4)
    wfc[:3, :3] = [[1, 0, 0], [0, c, s], [0, -s, c]]
    wfc[:3, 3] = (0, -1.0, 0)
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    d = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1) @ wfc[:3, :3].T
    t = np.where(d[..., 1] > 1e-6, 1.0 / np.maximum(d[..., 1], 1e-6), 0)  # ray hits y = 0
    depth = np.where((t > 0) & (t < 20), t, 0).astype(np.float32)  # z depth: d has camera z = 1
    normals = np.where(depth[..., None] > 0, np.float32([0, -1, 0]), 0).astype(np.float32)
    real = SimpleNamespace(depth=depth, normals=normals)
    vb, fb = box((0.3, 0.3, 0.3), (0, -0.15, c / s))
    scene = VirtualScene([VirtualMesh(vb, fb, np.eye(4), Material(albedo=(0.7, 0.3, 0.2), specular=(0.2,) * 3))])
    rng = np.random.default_rng(0)
    cam = np.clip(rng.normal(150, 20, (h, w, 3)), 0, 255).astype(np.uint8)
    hg, wg = -(-h // spacing), -(-w // spacing)
    Tn = sh.unoccluded_transfer(np.array([0, -1.0, 0])).astype(np.float32)
    T = np.broadcast_to(Tn, (hg, wg, 16)).copy()
    L = sh.directional_light([0, -1, 0], 3.0)
    L[0] += 0.5
    light = SimpleNamespace(sh=L, dominant_direction=sh.dominant_direction(L), dominant_color=sh.dominant_radiance(L))
    return intr, wfc, scene, real, cam, T, light


def dense_from_mask(mask: np.ndarray, T: np.ndarray, band: int = 6):
    import cv2

    m = mask.astype(np.uint8)
    k = np.ones((2 * band + 1, 2 * band + 1), np.uint8)
    ys, xs = np.nonzero(cv2.dilate(m, k) - cv2.erode(m, k))
    px = np.stack([xs, ys], 1).astype(np.int32)
    Td = np.broadcast_to(T[0, 0], (len(px), 16)).astype(np.float32)
    return px, Td


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=argtypes.size, default="640x480")
    ap.add_argument("--frames", type=argtypes.count, default=10)
    ap.add_argument("--spacing", type=argtypes.count, default=4)
    ap.add_argument("--msaa", type=int, default=4)
    ap.add_argument("--json", default=None, help="also write the JSON here")
    a = ap.parse_args(argv)
    w, h = a.size
    ctx = create_context()
    info = context_info(ctx)
    intr, wfc, scene, real, cam, T, light = make_inputs(w, h, a.spacing)

    t0 = time.perf_counter()
    r = Renderer(ctx, w, h, RenderConfig(msaa=a.msaa), timing=True)
    build_ms = (time.perf_counter() - t0) * 1e3

    def frame():
        gb = r.gbuffer(scene, intr, wfc, real.depth)
        px, Td = dense_from_mask(gb.mask, T)
        tr = SimpleNamespace(spacing=a.spacing, grid_T_real=T, grid_T_full=T * 0.8,
                             grid_valid=np.ones(T.shape[:2], bool),
                             dense_pixels=px, dense_T_real=Td, dense_T_full=Td * 0.7)
        t = time.perf_counter()
        r.render(cam, gb, tr, light, real)
        return dict(r.ms), (time.perf_counter() - t) * 1e3, len(px)

    t0 = time.perf_counter()
    first, _, _ = frame()
    first_ms = (time.perf_counter() - t0) * 1e3
    rows = []
    dense_n = 0
    for _ in range(a.frames):
        ms, _, dense_n = frame()
        rows.append([ms.get(p, 0.0) for p in PASSES])
    med = np.median(np.array(rows), axis=0)
    res = {
        "bench": "render",
        "size": [w, h],
        "spacing": a.spacing,
        "msaa": a.msaa,
        "dense_samples": int(dense_n),
        "frames": a.frames,
        "device": info["renderer"],
        "gl_version": info["version"],
        "program_build_ms": round(build_ms, 2),
        "first_frame_ms": round(first_ms, 2),
        "first_frame_passes_ms": {k: round(v, 2) for k, v in first.items()},
        "median_ms": {p: round(float(m), 3) for p, m in zip(PASSES, med)},
        "median_total_ms": round(float(med.sum()), 2),
        "target_ms_per_pass": TARGET_MS,
        "all_passes_within_target": bool((med <= TARGET_MS).all()),
    }
    print(f"renderer {w}x{h}, spacing {a.spacing}, msaa {a.msaa}, {dense_n} dense samples, on {info['renderer']}")
    print(f"program build {build_ms:.1f} ms, first frame {first_ms:.1f} ms (driver compiles at first draw)")
    print(f"{'pass':<18}{'median ms':>10}")
    for p, m in zip(PASSES, med):
        print(f"{p:<18}{m:>10.2f}")
    print(f"{'total':<18}{med.sum():>10.2f}")
    print(json.dumps(res))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2))
    r.release()
    return res


if __name__ == "__main__":
    main()
