"""The pipeline's transfer, normals and points against the synthetic room's truth, per part of the
room: where the reconstruction's transfer errs, and how much the far field the 0.10 m rays miss
weighs on each surface.

    .venv/bin/python benchmarks/bench_transfer_parts.py [--sequence static] [--frames 12]
        [--size 320x240] [--method ART4]

Runs the pipeline (the recording's poses, no virtual objects) for --frames frames, then for the
last frame's real samples prints per part: samples, normal error (median / 90th percentile,
degrees), the mean normal's tilt towards up against the true one (degrees), and irradiance ratios
under the true light (luminance, medians): unoccluded with the pipeline's normal / with the true
normal, the pipeline's transfer / 0.10 m rays on the exact geometry, the exact transfer (unbounded
rays, the renderer's) / 0.10 m rays. Every sequence whose room does not change (all but
`dynamic`, whose dropped box the static room's exact transfer does not hold); a moving camera's
last frame is seen from the recording's pose of that frame.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from app import args as argtypes  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_transfer_model import STATIC_ROOM, _limited_transfer, at_samples  # noqa: E402

from app.pipeline import Pipeline  # noqa: E402
from core import synth as S  # noqa: E402
from core.config import METHODS, load_config  # noqa: E402
from core.io.recordings import open_recording  # noqa: E402
from core.light import sh  # noqa: E402
from core.synth import render as SR  # noqa: E402
from core.synth import room as SS  # noqa: E402
from core.synth import truth as ST  # noqa: E402


def run(sequence="static", frames=12, size=(320, 240), method="ART4"):
    if sequence not in STATIC_ROOM:
        raise SystemExit(f"bench_transfer_parts: {sequence!r} changes the room; use one of "
                         f"{', '.join(STATIC_ROOM)}")
    src = open_recording(S.ensure_sequence(sequence, "uniform", max(frames, 2), size, 0,
                                           progress=False))
    pipe = Pipeline(load_config(overrides={"method": method}), src.intrinsics, None,
                    poses="recording", render=False)
    for i in range(frames):
        r = pipe.step(src[i])
    tr = r.transfer
    real = ~tr.is_virtual
    px, Tp = tr.pixels[real], tr.T_real[real].astype(np.float64)
    Np, Pp = tr.normals[real].astype(np.float64), tr.points[real].astype(np.float64)
    st = ST._static_state()
    intr = src.intrinsics
    prim = SR.primary([st.scene], intr, S.camera_pose(sequence, frames - 1, 0))
    li = px[:, 1] * intr.width + px[:, 0]
    ok = prim.layer[li] == 0
    li, Tp, Np, Pp = li[ok], Tp[ok], Np[ok], Pp[ok]
    tri, bary = st.mesh.triangles[prim.prim[li]], prim.bary[li]
    verts = np.unique(tri)
    T10v = _limited_transfer(st.scene, st.mesh.vertices[verts], st.mesh.normals[verts],
                             st.dirs.astype(np.float32), 0.10)
    pos = np.searchsorted(verts, tri)
    T10 = at_samples(T10v, pos, bary).astype(np.float64)
    Tx = at_samples(st.T, tri, bary).astype(np.float64)
    Nt = at_samples(st.mesh.normals, tri, bary).astype(np.float64)
    Nt /= np.linalg.norm(Nt, axis=1, keepdims=True)
    Np /= np.linalg.norm(Np, axis=1, keepdims=True)
    light = src[frames - 1].light
    lum = np.asarray(sh.LUMINANCE)

    def irr(T):
        return (T @ light) @ lum

    e_p, e_10, e_x = irr(Tp), irr(T10), irr(Tx)
    u_p, u_t = irr(sh.unoccluded_transfer(Np)), irr(sh.unoccluded_transfer(Nt))
    ang = np.degrees(np.arccos(np.clip((Np * Nt).sum(1), -1, 1)))
    up = S.floor_plane()[0]
    part = st.mesh.tri_part[prim.prim[li]]
    rows = []
    for k in np.unique(part):
        m = part == k
        mp, mt = Np[m].mean(0), Nt[m].mean(0)
        tilt = np.degrees(np.arcsin(np.clip(mp @ up / np.linalg.norm(mp), -1, 1))
                          - np.arcsin(np.clip(mt @ up / np.linalg.norm(mt), -1, 1)))
        rows.append({
            "part": SS.PARTS[k], "samples": int(m.sum()),
            "normal_err_median": float(np.median(ang[m])),
            "normal_err_p90": float(np.percentile(ang[m], 90)), "tilt_up": float(tilt),
            "unocc_pipe_over_true": float(np.median(u_p[m] / u_t[m])),
            "pipe_over_rays10": float(np.median(e_p[m] / e_10[m])),
            "exact_over_rays10": float(np.median(e_x[m] / e_10[m])),
        })
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequence", default="static", choices=STATIC_ROOM)
    ap.add_argument("--frames", type=argtypes.count, default=12)
    ap.add_argument("--size", type=argtypes.size, default="320x240")
    ap.add_argument("--method", default="ART4", choices=sorted(METHODS))
    a = ap.parse_args(argv)
    rows = run(a.sequence, a.frames, a.size, a.method)
    print(f"{'part':<12}{'samples':>8}{'n err med':>10}{'p90':>7}{'tilt up':>8}"
          f"{'unocc p/t':>10}{'pipe/0.1m':>10}{'exact/0.1m':>11}")
    for r in rows:
        print(f"{r['part']:<12}{r['samples']:>8}{r['normal_err_median']:>10.2f}"
              f"{r['normal_err_p90']:>7.2f}{r['tilt_up']:>+8.2f}{r['unocc_pipe_over_true']:>10.3f}"
              f"{r['pipe_over_rays10']:>10.3f}{r['exact_over_rays10']:>11.3f}")


if __name__ == "__main__":
    main()
