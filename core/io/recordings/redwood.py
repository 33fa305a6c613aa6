"""Reading the Open3D/Redwood layout: color/ + depth/ images paired by rgbd.match or by sorted
file name, camera_intrinsic.json, poses from an Open3D trajectory.log ((4, 4) float64
world_from_camera per frame id); no timestamps (frame i is at i / DEFAULT_FPS seconds).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from core.frames import FrameError
from core.io.recordings.files import FileRecording, _Entry, _resolve_intrinsics
from core.io.recordings.lines import _read_lines_all

#: frame rate assumed for recordings without timestamps (Open3D/Redwood), frames per second.
DEFAULT_FPS = 30.0

COLOR_EXTS = (".png", ".jpg", ".jpeg")
DEPTH_EXTS = (".png", ".exr", ".npy")


def read_open3d_log(path: Path) -> dict[int, np.ndarray]:
    """Open3D .log trajectory -> {frame id: (4, 4) float64 world_from_camera}. Each record is a
    line 'id id id+1' (the first number is the frame) then four matrix rows."""
    rows = [(n, s) for n, s in _read_lines_all(path)]
    out: dict[int, np.ndarray] = {}
    if len(rows) % 5:
        raise FrameError(
            f"{path}: {len(rows)} non-blank lines; a .log has 5 per record (header + 4x4)"
        )
    for r in range(0, len(rows), 5):
        n, head = rows[r]
        try:
            fid = int(head.split()[0])
            M = np.array([[float(v) for v in rows[r + k][1].split()] for k in range(1, 5)])
        except (ValueError, IndexError):
            raise FrameError(
                f"{path}:{n}: malformed record (expected 'id id id+1' and 4 rows of 4)"
            ) from None
        if M.shape != (4, 4) or not np.all(np.isfinite(M)):
            raise FrameError(f"{path}:{n}: record {fid}: matrix is not a finite 4x4")
        out[fid] = M
    return out


def read_redwood(path: Path, intrinsics=None, depth_scale: float | None = None) -> FileRecording:
    """Read an Open3D/Redwood folder: color/ + depth/ paired by rgbd.match ('depth color' per line;
    either order is recognised by folder name) or else by sorted file name; camera_intrinsic.json;
    poses from trajectory.log (world_from_camera, keyed by frame id = pair number). Timestamps are
    not recorded in this layout: frame i gets i / DEFAULT_FPS seconds (noted in `.notes`)."""
    path = Path(path)
    K, ksrc = _resolve_intrinsics(
        intrinsics, [path / "camera_intrinsic.json", path / "intrinsics.json"], path
    )
    depth_scale = 1000.0 if depth_scale is None else float(depth_scale)
    match_p = path / "rgbd.match"
    pairs: list[tuple[Path, Path]] = []
    if match_p.is_file():
        for n, s in _read_lines_all(match_p):
            parts = s.split()
            if len(parts) < 2:
                raise FrameError(f"{match_p}:{n}: expected 'depth_file color_file', got {s!r}")
            a, b = parts[0], parts[1]
            if a.split("/")[0].lower().startswith(("color", "rgb", "image")):
                a, b = b, a
            pairs.append((path / b, path / a))
        how = "rgbd.match"
    else:
        cs = sorted(p for p in (path / "color").iterdir() if p.suffix.lower() in COLOR_EXTS)
        ds = sorted(p for p in (path / "depth").iterdir() if p.suffix.lower() in DEPTH_EXTS)
        if len(cs) != len(ds):
            raise FrameError(
                f"{path}: no rgbd.match and {len(cs)} colour vs {len(ds)} depth images; cannot pair them"
            )
        pairs = list(zip(cs, ds, strict=True))
        how = "sorted file names (no rgbd.match)"
    if not pairs:
        raise FrameError(
            f"{path}: Open3D/Redwood layout without any image (looked in color/ and depth/)"
        )
    entries = [_Entry(k, k / DEFAULT_FPS, c, d) for k, (c, d) in enumerate(pairs)]
    traj_p = path / "trajectory.log"
    if traj_p.is_file():
        poses = read_open3d_log(traj_p)
        for e in entries:
            e.pose = poses.get(e.index)
    rec = FileRecording(path, "redwood", entries, K, depth_scale, ksrc)
    rec.notes.append(f"paired by {how}")
    rec.notes.append(f"no timestamps in this layout: frame i is at i/{DEFAULT_FPS:g} s")
    if traj_p.is_file():
        rec.notes.append(
            f"trajectory.log: poses for {sum(e.pose is not None for e in rec._entries)} of {len(rec)} frames"
        )
    return rec
