"""`probeless track`: tracking and fusion only; a TUM trajectory and the fused mesh out."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import open3d as o3d

from app.errors import UserError
from app.inputs import load_cfg, open_source
from app.runs import before_it, print_summary, progress_bar, writable_file
from core.config import ReconstructionConfig
from core.frames import FrameError, keep_partial
from core.io.recordings import pose_to_tum
from core.reconstruction import Reconstruction

#: file endings Open3D writes a triangle mesh as.
MESH_FORMATS = (".ply", ".obj", ".stl", ".off", ".gltf", ".glb")


def run(args) -> int:
    cfg = load_cfg(args)
    src = open_source(args)
    summary = track_recording(src, cfg.reconstruction, out_traj=args.out, out_mesh=args.mesh,
                              start=args.start, count=args.frames, progress=True)
    print_summary(track_report(summary, args.start, args.out, args.mesh))
    return 0


def track_recording(
    source,
    cfg: ReconstructionConfig,
    out_traj: str | Path | None = None,
    out_mesh: str | Path | None = None,
    progress: bool = True,
    start: int = 0,
    count: int | None = None,
    use_recording_poses: bool = False,
) -> dict:
    """Track and fuse a FrameSource (core.io.recordings), used by `probeless track REC`.

    out_traj : TUM trajectory (timestamp tx ty tz qx qy qz qw, world_from_camera), one line per
        frame that was not lost (lost frames have no pose estimate of their own).
    out_mesh : PLY of the fused model.
    Returns {"frames", "states" {state: count}, "ms" {stage: median ms, also
    "track+integrate+raycast" per frame}, "ms_mean", "timestamps" (n,), "poses" (n, 4, 4),
    "state_per_frame" list, "reasons" (failure reason or None per frame), "ok" (n,) bool (not
    lost), "memory_bytes", "blocks", "mesh_ms", "reconstruction" (the Reconstruction)}.
    """
    if out_traj is not None:
        writable_file(out_traj, "--out", "traj.txt")
    if out_mesh is not None:
        if Path(out_mesh).suffix.lower() not in MESH_FORMATS:
            raise UserError(f"--mesh {out_mesh}: the file name must end in one of "
                            f"{', '.join(MESH_FORMATS)} (the format Open3D writes)")
        writable_file(out_mesh, "--mesh", "room.ply")
    rec = Reconstruction(cfg, source.intrinsics)
    n = len(source)
    stop = n if count is None else min(n, start + count)
    it = range(start, stop)
    bar = progress_bar(len(it), "track") if progress else None
    ts, poses, states, ok, reasons = [], [], [], [], []
    anchored = 0  # frames whose pose was blended towards a depth anchor
    ms: dict[str, list[float]] = {
        "track": [], "integrate": [], "raycast": [], "mesh": [], "track+integrate+raycast": []
    }

    def write_outputs() -> float:
        """The trajectory and the mesh of the frames so far; returns the mesh's ms."""
        if out_traj is not None:
            lines = [
                f"{t:.6f} " + " ".join(f"{v:.7f}" for v in pose_to_tum(P))
                for t, P, g in zip(ts, poses, ok)
                if g
            ]
            Path(out_traj).write_text("\n".join(lines) + ("\n" if lines else ""))
        if out_mesh is None:
            return 0.0
        t0 = time.perf_counter()
        mesh = rec.mesh()
        took = (time.perf_counter() - t0) * 1e3
        if not o3d.t.io.write_triangle_mesh(str(out_mesh), mesh.cpu()):
            raise OSError(f"{out_mesh}: Open3D could not write the mesh")
        return took

    def save_partial(reason: str) -> str | None:
        if not ts or (out_traj is None and out_mesh is None):
            return None
        write_outputs()
        kept = [f"{out_traj} ({sum(ok)} poses)"] if out_traj is not None else []
        kept += [str(out_mesh)] if out_mesh is not None else []
        return f"{before_it(len(ts))} in {' and '.join(kept)}"

    with keep_partial(save_partial, bar):
        for i in it:
            f = source[i]
            given = f.world_from_camera if use_recording_poses else None
            if use_recording_poses and given is None:
                raise FrameError(f"frame {i}: --poses recording but the recording has no pose for it")
            r = rec.process(f, pose=given)
            ts.append(f.timestamp)
            poses.append(r.world_from_camera)
            states.append(r.state)
            reasons.append(r.info.get("reason") or r.info.get("first_try"))
            ok.append(r.state != "lost")
            anchored += isinstance(r.info.get("anchor"), int)
            for k in ("track", "integrate", "raycast", "mesh"):
                ms[k].append(r.ms.get(k, 0.0))
            ms["track+integrate+raycast"].append(r.ms["track"] + r.ms["integrate"] + r.ms["raycast"])
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(r.state)
    poses_a = np.array(poses).reshape(-1, 4, 4)
    ok_a = np.array(ok, bool)
    mesh_ms = write_outputs()
    counts: dict[str, int] = {}
    for s in states:
        counts[s] = counts.get(s, 0) + 1
    return {
        "frames": len(states),
        "states": counts,
        "state_per_frame": states,
        "reasons": reasons,
        "ok": ok_a,
        "timestamps": np.array(ts, np.float64),
        "poses": poses_a,
        "ms": {k: float(np.median(v)) if v else 0.0 for k, v in ms.items()},
        "ms_mean": {k: float(np.mean(v)) if v else 0.0 for k, v in ms.items()},
        "memory_bytes": rec.memory_bytes(),
        "blocks": int(rec.vbg.hashmap().size()),
        "anchored": anchored,
        "anchors": len(rec.anchors),
        "mesh_ms": mesh_ms,
        "reconstruction": rec,
    }


def track_report(summary: dict, start: int = 0, traj=None, mesh=None) -> dict:
    """What `probeless track` prints from track_recording's summary: counts,
    timings and where the files went, not the per-frame arrays (those are in the trajectory)."""
    lost = [(start + i, r) for i, (g, r) in enumerate(zip(summary["ok"], summary["reasons"])) if not g]
    shown = ", ".join(f"{i}" + (f" ({r})" if r else "") for i, r in lost[:10])
    out = {
        "frames": summary["frames"],
        "states": summary["states"],
        "lost": "none" if not lost else f"{len(lost)}: {shown}" + (" ..." if len(lost) > 10 else ""),
        "ms": summary["ms"],
        "ms_mean": summary["ms_mean"],
        "memory_mib": summary["memory_bytes"] / 2**20,
        "blocks": summary["blocks"],
    }
    if "anchored" in summary:
        out["anchored"] = (f"{summary['anchored']} of {summary['frames']} frames "
                           f"({summary['anchors']} depth anchors kept)")
    if traj:
        out["trajectory"] = f"{traj} ({summary['frames'] - len(lost)} poses, TUM)"
    if mesh:
        out["mesh"] = f"{mesh} ({summary['mesh_ms']:.0f} ms to extract)"
    return out
