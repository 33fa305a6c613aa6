"""How much of the light-estimation error is the transfer model's, and how much the estimator's:
the estimator alone (core.light.estimator.LightEstimator, default configuration) on a still-camera synthetic
sequence, fed the renderer's clean linear image at every 4th pixel with three different transfers,
beside the whole pipeline. The estimator-alone rows get one albedo cluster per part of the room
(--segmentation parts, a perfect segmentation; each albedo is still solved) or cluster by the pixel
colour as the estimator does by itself (--segmentation colour; the default `auto` is parts for
--albedo varied, where same-hue parts of different lightness (floor tiles, table top) would share
a cluster, and colour for uniform, one albedo):

    exact       the renderer's own transfer (unbounded rays against the whole room, K = 1024):
                the estimator's ceiling, nothing unmodelled
    in view     rays of --long metres against the exact geometry inside the first view's frustum
                only (what a perfect reconstruction of the view could know: walls out of view are
                missing)
    rays 0.10   rays of 0.10 m (the presets' max_ray_length) against the exact geometry: the paper's
                local-visibility model with perfect geometry
    pipeline    the whole pipeline (reconstruction, RT sampler of --method, estimator) on the
                recorded sequence with the recording's poses
    pipeline samples, own T   the pipeline's own estimator inputs (samples, colours, transfer,
                normals) replayed into a fresh estimator: the same light as `pipeline`
      normals own, unoccluded   ... with the closed-form transfer of the pipeline's normals
      normals true, unoccluded  ... with the closed-form transfer of the true normal at each
                sample's pixel
      true 0.10 m transfer      ... with the true normal and 0.10 m rays against the exact room
                at each sample's pixel (what the pipeline's samples give with perfect geometry)
    pipeline, long rays   the same with the preset's max_ray_length set to --long (the walls the
                reconstruction holds then block rays)

    .venv/bin/python benchmarks/bench_transfer_model.py [--sequence light-switch]
        [--albedo uniform] [--frames 100] [--size 320x240] [--method RM] [--long 5.0]
        [--probe 0,0.4,0.85] [--json F]

Each against two truths: `distant`, the sequence's ground truth (the light the renderer shades with,
unoccluded), and `probe`, what a mirror-ball light probe at --probe (room frame, default above the
table's centre, where the evaluation's virtual box stands) would record: the same light with the
room's walls and objects blocking it as seen from that point (the distant-light model's best
answer for objects placed there). Per light phase (split at the sequence's light switches): dominant-direction dot product against
ground truth, the ratio of estimated to true irradiance on an upward surface (relative to the first
phase's ratio, which fixes the unobservable global scale: 1 = the change of brightness was followed)
the irradiance-map error (core.metrics.light.irradiance_error, median over the phase's frames; `up`: over
the normals facing up only) and, for light-switch, core.metrics.light.frames_to_follow per switch
(intensity on the floor's normal).
The synthetic renderer has no interreflection: its walls block the sky and reflect nothing onto
the room, a far-field occlusion that no 0.10 m ray sees.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app import args as argtypes  # noqa: E402
from app.pipeline import Pipeline  # noqa: E402
from core import metrics as M  # noqa: E402
from core import synth as S  # noqa: E402
from core.config import METHODS, get_method, load_config, parse_overrides, register_method  # noqa: E402
from core.io.recordings import open_recording  # noqa: E402
from core.light import sh  # noqa: E402
from core.light.estimator import LightEstimator  # noqa: E402
from core.synth import generator as SG  # noqa: E402
from core.synth import render as SR  # noqa: E402
from core.synth import room as SS  # noqa: E402
from core.synth.room import Mesh  # noqa: E402

STILL = ("static", "light-move", "light-switch")


def _part_hints(n: int) -> np.ndarray:
    """(n, 3) cluster-key colours with well separated (r, g) chromaticities: one albedo cluster per
    part of the synthetic room (a perfect segmentation; the estimator still solves each albedo)."""
    grid = [(r, g) for r in np.arange(0.08, 0.9, 0.12) for g in np.arange(0.08, 0.9, 0.12)
            if r + g < 0.92]
    if n > len(grid):
        raise ValueError(f"{n} parts but only {len(grid)} hint colours")
    return np.array([(r, g, 1.0 - r - g) for r, g in grid[:n]])


def at_samples(per_vertex: np.ndarray, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Per-vertex values (V, ...) interpolated at samples given by their triangles' vertex ids
    (M, 3) and barycentric weights (M, 3) -> (M, ...)."""
    return sum(per_vertex[tri[:, j]] * bary[:, j : j + 1] for j in range(3))


def _limited_transfer(scene, points, normals, dirs, length):
    """(V, 16) transfer with rays cut at `length` metres against `scene` (renderer's convention)."""
    Y = sh.basis(dirs.astype(np.float64)).astype(np.float32)
    T = np.zeros((len(points), 16), np.float32)
    for s0 in range(0, len(points), 512):
        p, n = points[s0 : s0 + 512], normals[s0 : s0 + 512]
        cos = n @ dirs.T
        vi, ki = np.nonzero(cos > 0)
        rays = np.concatenate([p[vi] + SR.ORIGIN_OFFSET * n[vi], dirs[ki]], 1).astype(np.float32)
        hit = scene.test_occlusions(o3d.core.Tensor(rays), tfar=float(length)).numpy().astype(bool)
        vis = np.zeros(cos.shape, bool)
        vis[vi, ki] = ~hit
        T[s0 : s0 + 512] = (np.where(vis, cos, 0.0) @ Y) * np.float32(4.0 / len(dirs))
    return T


def _in_frustum(mesh: Mesh, intr, world_from_camera) -> Mesh:
    """The triangles whose centroid lies inside the camera's view frustum (in front, in image)."""
    c = mesh.vertices[mesh.triangles].mean(axis=1)
    cam = (np.linalg.inv(world_from_camera) @ np.c_[c, np.ones(len(c))].T).T[:, :3]
    z = cam[:, 2]
    zs = np.where(z > 1e-6, z, 1.0)
    u = intr.fx * cam[:, 0] / zs + intr.cx
    v = intr.fy * cam[:, 1] / zs + intr.cy
    keep = (z > 0.05) & (u >= -0.5) & (u < intr.width - 0.5) & (v >= -0.5) & (v < intr.height - 0.5)
    return Mesh(mesh.vertices, mesh.normals, mesh.triangles[keep], mesh.tri_part[keep])


def _phases(true: np.ndarray) -> list[tuple[int, int]]:
    sw = M.light_switches(true).tolist()
    edges = [0] + sw + [len(true)]
    return list(zip(edges[:-1], edges[1:], strict=True))


def _summary(est, true, up, skip=5):
    """Per phase: (start, end, dot mean, upward-irradiance ratio relative to phase 0, median
    irradiance-map error over all normals and over those facing up)."""
    est, true = np.asarray(est), np.asarray(true)
    dots = (M.dominant_directions(est) * M.dominant_directions(true)).sum(1)
    irr = M.irradiance_errors(est, true)
    irr_up = M.irradiance_errors(est, true, upward=True)
    e_up, t_up = M.sh_irradiance(est, up), M.sh_irradiance(true, up)
    ratio = e_up / np.where(np.abs(t_up) > 0, t_up, np.nan)
    out = []
    for i, (a, b) in enumerate(_phases(true)):
        a2 = a + skip if i == 0 else a + min(skip, (b - a) // 2)
        out.append({"start": a, "end": b, "dot": float(dots[a2:b].mean()),
                    "up_ratio": float(np.median(ratio[a2:b])),
                    "irr_err": float(np.nanmedian(irr[a2:b])),
                    "irr_err_upward": float(np.nanmedian(irr_up[a2:b]))})
    r0 = out[0]["up_ratio"]
    for o in out:
        o["up_ratio_rel"] = o["up_ratio"] / r0 if r0 else float("nan")
    sw = M.light_switches(true)
    follow = M.frames_to_follow(est, true, sw, up=up) if len(sw) else []
    return out, follow


def record_estimator_inputs(estimator, into: list) -> None:
    """Make `estimator` (a LightEstimator instance) append the inputs of every update call to
    `into` as (frame_index, colour, T, points, normals, camera_centre, keyword arguments)."""
    update = estimator.update

    def recording_update(frame_index, colour, T, points, normals, camera_centre, **kw):
        into.append((frame_index, np.array(colour), np.array(T), np.array(points),
                     np.array(normals), np.array(camera_centre), dict(kw)))
        return update(frame_index, colour, T, points, normals, camera_centre, **kw)

    estimator.update = recording_update


def replay_with_truth(calls, st, intr, pose, dirs, light_cfg) -> dict:
    """The pipeline's own samples and colours (`calls`, from record_estimator_inputs) replayed
    into fresh estimators with parts of the pipeline's geometry swapped for the truth at each
    sample's pixel (a still camera at `pose`; samples whose pixel shows no surface keep their
    own): which share of the pipeline's error is its normals and its 0.10 m rays into the
    reconstruction, and which its samples. Returns {row name: [(16, 3) light per frame]}."""
    h, w = intr.height, intr.width
    K = np.array([[intr.fx, 0, intr.cx], [0, intr.fy, intr.cy], [0, 0, 1.0]])
    inv = np.linalg.inv(pose)
    P_map, N_map, hit_map = S.surface_truth(intr, pose)
    pix_of = []
    for c in calls:
        cam = c[3] @ inv[:3, :3].T + inv[:3, 3]
        uv = cam @ K.T
        z = np.where(uv[:, 2] > 1e-9, uv[:, 2], 1.0)
        u, v = np.round(uv[:, 0] / z).astype(np.int64), np.round(uv[:, 1] / z).astype(np.int64)
        pix = np.where((uv[:, 2] > 1e-9) & (u >= 0) & (u < w) & (v >= 0) & (v < h), v * w + u, -1)
        hit = pix >= 0
        pix[hit] = np.where(hit_map.ravel()[pix[hit]], pix[hit], -1)
        pix_of.append(pix)
    uniq = np.unique(np.concatenate(pix_of))
    uniq = uniq[uniq >= 0]
    P_true = P_map.reshape(-1, 3)[uniq]
    N_true = N_map.reshape(-1, 3)[uniq]
    T10_true = _limited_transfer(st.scene, P_true, N_true, dirs, 0.10)
    variants = {
        "pipeline samples, own T": lambda T, N, Nt, T10: (T, N),
        "  normals own, unoccluded": lambda T, N, Nt, T10: (sh.unoccluded_transfer(N), N),
        "  normals true, unoccluded": lambda T, N, Nt, T10: (sh.unoccluded_transfer(Nt), Nt),
        "  true 0.10 m transfer": lambda T, N, Nt, T10: (T10, Nt),
    }
    # per call, the truth at its samples (a sample without a surface keeps its own), once
    truth = []
    for c, pix in zip(calls, pix_of, strict=True):
        T, N = c[2], c[4]
        ok = pix >= 0
        j = np.searchsorted(uniq, pix[ok])
        Nt, T10 = N.copy(), T.copy()
        Nt[ok], T10[ok] = N_true[j], T10_true[j]
        truth.append((Nt, T10))
    out = {}
    for name, swap in variants.items():
        est = LightEstimator(light_cfg)
        shs = []
        for (f, colour, T, P, N, cc, kw), (Nt, T10) in zip(calls, truth, strict=True):
            T2, N2 = swap(T, N, Nt, T10)
            shs.append(est.update(f, colour, np.asarray(T2, np.float32), P,
                                  np.asarray(N2, np.float32), cc, **kw).sh)
        out[name] = shs
    return out


def run(sequence, albedo, frames, size, method, long_len, probe=S.PROBE_ROOM,
        segmentation="auto", spacing=4, overrides=None):
    if sequence not in STILL:
        raise SystemExit(f"bench_transfer_model: {sequence!r} moves the camera; use one of {STILL}")
    r = SG._Renderer(sequence, albedo, frames, size, 0)
    st = r.st
    pose = S.camera_pose(sequence, 0, 0)
    p = SR.primary([st.scene], r.intr, pose)
    h, w = r.intr.height, r.intr.width
    idx = np.arange(h * w).reshape(h, w)[::spacing, ::spacing].ravel()
    idx = idx[p.layer[idx] == 0]
    tri = st.mesh.triangles[p.prim[idx]]
    bary = p.bary[idx]
    verts = np.unique(tri)
    P, N = st.mesh.vertices[verts], st.mesh.normals[verts]
    dirs = st.dirs.astype(np.float32)
    seen = SR.make_scene(_in_frustum(st.mesh, r.intr, pose))
    variants = {"exact": st.T[verts]}
    t0 = time.time()
    variants[f"in view ({long_len:g} m)"] = _limited_transfer(seen, P, N, dirs, long_len)
    variants["rays 0.10 m"] = _limited_transfer(st.scene, P, N, dirs, 0.10)
    t_transfer = time.time() - t0
    pos = np.searchsorted(verts, tri)
    pts = at_samples(st.mesh.vertices, tri, bary)
    nrm = at_samples(st.mesh.normals, tri, bary)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    cfg = load_config(overrides={**(overrides or {}), "method": method})
    part = st.mesh.tri_part[p.prim[idx]]
    if segmentation == "auto":
        segmentation = "parts" if albedo == "varied" else "colour"
    hint = None
    lcfg = cfg.light
    if segmentation == "parts":
        hint = _part_hints(len(SS.PARTS))[part]
        lcfg = dataclasses.replace(lcfg, albedo_clusters=max(lcfg.albedo_clusters, len(np.unique(part))))
    ests = {k: LightEstimator(lcfg) for k in variants}
    n_floor, d_floor = S.floor_plane()  # n . x + d = 0
    for e in ests.values():
        e.set_floor(n_floor, -d_floor)  # light.floor_cluster, as the pipeline does once found
    Ts = {k: at_samples(v, pos, bary) for k, v in variants.items()}
    out = {k: [] for k in variants}
    true = []
    rng = np.random.default_rng(0)
    for f in range(frames):
        _, _, _, light, lin = r.render(f, rng)
        c = lin.reshape(-1, 3)[idx]
        true.append(light)
        for k, e in ests.items():
            out[k].append(e.update(f, c, Ts[k], pts, nrm, pose[:3, 3], cluster_hint=hint).sh)
    # the whole pipeline on the recorded sequence
    src = open_recording(S.ensure_sequence(sequence, albedo, frames, size, 0, progress=False))
    pipe = Pipeline(cfg, src.intrinsics, None, poses="recording", render=False)
    calls = []
    record_estimator_inputs(pipe.estimator, calls)
    out[f"pipeline {method}"] = [pipe.step(fr).light.sh for fr in src.frames()]
    out.update(replay_with_truth(calls, st, r.intr, pose, dirs, cfg.light))
    long_m = dataclasses.replace(get_method(method), name=f"{method}-long", max_ray_length=long_len)
    register_method(long_m)
    cfg_long = load_config(overrides={**(overrides or {}), "method": long_m.name})
    pipe = Pipeline(cfg_long, src.intrinsics, None, poses="recording", render=False)
    out[f"pipeline {method} {long_len:g} m"] = [pipe.step(fr).light.sh for fr in src.frames()]
    up = n_floor
    truths = {"distant": np.array(true), "probe": S.probe_light_sh(sequence, frames, albedo, probe)}
    rows = []
    for tname, tr in truths.items():
        for k, est in out.items():
            phases, follow = _summary(est, tr, up)
            rows.append({"truth": tname, "transfer": k, "phases": phases, "frames_to_follow": follow})
    return {"sequence": sequence, "albedo": albedo, "frames": frames, "size": list(size),
            "segmentation_used": segmentation, "method": method, "probe_room": list(probe),
            "samples": int(len(idx)), "transfer_s": t_transfer, "rows": rows}


#: sequences whose room does not change (the moving-camera mode's exact transfer holds throughout)
STATIC_ROOM = tuple(q for q in S.SEQUENCES if q != "dynamic")


def run_moving(sequence, albedo, frames, size, method, long_len, segmentation="auto", spacing=4,
               marks=(10, 50), overrides=None):
    """A moving-camera sequence: per frame, the samples the camera sees (every `spacing`-th pixel)
    with per-vertex transfers precomputed for the whole room: exact, rays of `long_len` against the
    whole room (a complete reconstruction with long rays), rays of 0.10 m; the estimator alone on
    each, then the pipeline (and with `long_len` rays). Dot against the distant truth at the frames
    in `marks` and the last one, and the mean from frame 5 on."""
    r = SG._Renderer(sequence, albedo, frames, size, 0)
    st = r.st
    dirs = st.dirs.astype(np.float32)
    t0 = time.time()
    V, Nv = st.mesh.vertices, st.mesh.normals
    variants = {"exact": st.T,
                f"rays {long_len:g} m, whole room": _limited_transfer(st.scene, V, Nv, dirs, long_len),
                "rays 0.10 m": _limited_transfer(st.scene, V, Nv, dirs, 0.10)}
    t_transfer = time.time() - t0
    cfg = load_config(overrides={**(overrides or {}), "method": method})
    if segmentation == "auto":
        segmentation = "parts" if albedo == "varied" else "colour"
    lcfg = cfg.light
    if segmentation == "parts":
        lcfg = dataclasses.replace(lcfg, albedo_clusters=max(lcfg.albedo_clusters, len(SS.PARTS)))
    ests = {k: LightEstimator(lcfg) for k in variants}
    out = {k: [] for k in variants}
    true = []
    rng = np.random.default_rng(0)
    h, w = r.intr.height, r.intr.width
    grid = np.arange(h * w).reshape(h, w)[::spacing, ::spacing].ravel()
    n_samples = []
    for f in range(frames):
        _, _, pose, light, lin = r.render(f, rng)
        p = SR.primary([st.scene], r.intr, pose)
        idx = grid[p.layer[grid] == 0]
        n_samples.append(len(idx))
        tri, bary = st.mesh.triangles[p.prim[idx]], p.bary[idx]
        pts = at_samples(V, tri, bary)
        nrm = at_samples(Nv, tri, bary)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        hint = None
        if segmentation == "parts":
            hint = _part_hints(len(SS.PARTS))[st.mesh.tri_part[p.prim[idx]]]
        c = lin.reshape(-1, 3)[idx]
        true.append(light)
        for k, e in ests.items():
            T = at_samples(variants[k], tri, bary)
            out[k].append(e.update(f, c, T, pts, nrm, pose[:3, 3], cluster_hint=hint).sh)
    src = open_recording(S.ensure_sequence(sequence, albedo, frames, size, 0, progress=False))
    pipe = Pipeline(cfg, src.intrinsics, None, poses="recording", render=False)
    out[f"pipeline {method}"] = [pipe.step(fr).light.sh for fr in src.frames()]
    long_m = dataclasses.replace(get_method(method), name=f"{method}-long", max_ray_length=long_len)
    register_method(long_m)
    pipe = Pipeline(load_config(overrides={**(overrides or {}), "method": long_m.name}),
                    src.intrinsics, None, poses="recording", render=False)
    out[f"pipeline {method} {long_len:g} m"] = [pipe.step(fr).light.sh for fr in src.frames()]
    true = np.array(true)
    dt = M.dominant_directions(true)
    at = [m for m in marks if m < frames] + [frames - 1]
    rows = []
    for k, est in out.items():
        dots = (M.dominant_directions(np.asarray(est)) * dt).sum(1)
        rows.append({"transfer": k, "dot_at": {int(m): float(dots[m]) for m in at},
                     "dot_mean": float(dots[5:].mean()), "dots": dots.tolist()})
    return {"sequence": sequence, "albedo": albedo, "frames": frames, "size": list(size),
            "segmentation_used": segmentation, "method": method, "moving": True,
            "samples": int(np.median(n_samples)), "transfer_s": t_transfer, "rows": rows}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequence", default="light-switch", choices=STATIC_ROOM)
    ap.add_argument("--albedo", default="uniform", choices=S.ALBEDOS)
    ap.add_argument("--frames", type=argtypes.count, default=100)
    ap.add_argument("--size", type=argtypes.size, default="320x240")
    ap.add_argument("--method", default="RM", choices=sorted(METHODS))
    ap.add_argument("--long", type=argtypes.positive, default=5.0, help="ray length of the 'in view' transfer, m")
    ap.add_argument("--probe", default="0,0.4,0.85", help="probe position, room frame x,y,z m")
    ap.add_argument("--segmentation", default="auto", choices=("auto", "parts", "colour"),
                    help="albedo clusters of the estimator-alone rows: one per part (perfect "
                         "segmentation) or the estimator's own, from the pixel colour")
    ap.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                    help="config override for every row, repeatable")
    ap.add_argument("--json", metavar="FILE")
    a = ap.parse_args(argv)
    size = a.size
    probe = tuple(float(v) for v in a.probe.split(","))
    if a.sequence not in STILL:
        res = run_moving(a.sequence, a.albedo, a.frames, size, a.method, a.long, a.segmentation,
                         overrides=parse_overrides(a.set))
        print(f"{a.sequence} / {a.albedo}, {a.frames} frames {size[0]}x{size[1]}, ~{res['samples']} samples a "
              f"frame, segmentation {res['segmentation_used']} (estimator-alone rows), dot against "
              "the distant truth")
        at = list(res["rows"][0]["dot_at"])
        print(f"{'transfer':<28}" + "".join(f"{'frame ' + str(m):>11}" for m in at) + f"{'mean 5+':>9}")
        for row in res["rows"]:
            print(f"{row['transfer']:<28}" + "".join(f"{row['dot_at'][m]:>11.3f}" for m in at)
                  + f"{row['dot_mean']:>9.3f}")
        if a.json:
            Path(a.json).write_text(json.dumps(res, indent=1))
        return
    res = run(a.sequence, a.albedo, a.frames, size, a.method, a.long, probe, a.segmentation,
              overrides=parse_overrides(a.set))
    print(f"{a.sequence} / {a.albedo}, {a.frames} frames {size[0]}x{size[1]}, {res['samples']} samples, "
          f"segmentation {res['segmentation_used']} (estimator-alone rows; the pipeline clusters "
          "by itself)")
    ph = res["rows"][0]["phases"]
    head = "".join(f"  [{p['start']},{p['end']}) dot  up-irr irr-err    up" for p in ph)
    print(f"{'truth':<9}{'transfer':<26}{head}  follow")
    for row in res["rows"]:
        cells = "".join(f"{p['dot']:>16.3f}{p['up_ratio_rel']:>8.2f}{p['irr_err']:>8.3f}"
                        f"{p['irr_err_upward']:>7.3f}" for p in row["phases"])
        print(f"{row['truth']:<9}{row['transfer']:<28}{cells}  {row['frames_to_follow']}")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
