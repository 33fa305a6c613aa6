"""Reading the native layout (recordings/README.md): meta.json + frames.txt + color/ + depth/, with
groundtruth.txt poses and light.json SH lights (16, 3) float64 per frame when present.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from core.frames import FrameError, Intrinsics
from core.io.recordings.files import FileRecording, _Entry, _resolve_intrinsics
from core.io.recordings.lines import _read_lines, _warn_not_increasing
from core.io.recordings.poses import poses_at, read_tum_trajectory


def _index_dir(d: Path) -> dict[str, Path]:
    """stem -> file for the image files of a folder (one listdir)."""
    out: dict[str, Path] = {}
    if d.is_dir():
        for p in d.iterdir():
            if not p.name.startswith("."):
                out.setdefault(p.stem, p)
    return out


def read_light_json(path: Path) -> dict[int, np.ndarray]:
    """light.json -> {frame index: (16, 3) float64 SH, world frame}."""
    try:
        d = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise FrameError(f"{path}: cannot read light file ({err})") from None
    except UnicodeDecodeError:
        raise FrameError(f"{path}: not a text file (light.json is JSON)") from None
    if not isinstance(d, dict) or not isinstance(d.get("frames"), dict):
        raise FrameError(f"{path}: expected an object with a 'frames' object")
    out = {}
    for k, v in d["frames"].items():
        a = np.asarray(v, dtype=np.float64)
        if a.shape != (16, 3) or not np.all(np.isfinite(a)):
            raise FrameError(
                f"{path}: frame {k}: expected 16 finite [r, g, b] rows, got shape {a.shape}"
            )
        out[int(k)] = a
    return out


def read_gravity(path: Path) -> dict[int, np.ndarray]:
    """gravity.txt (lines 'index gx gy gz': m/s^2 in the colour camera's axes, pointing down) ->
    {frame index: (3,) float64}."""
    out: dict[int, np.ndarray] = {}
    for n, s in _read_lines(path):
        parts = s.split()
        try:
            if len(parts) != 4:
                raise ValueError
            g = np.array([float(v) for v in parts[1:]])
            if not np.all(np.isfinite(g)) or np.linalg.norm(g) < 1e-6:
                raise ValueError
            out[int(parts[0])] = g
        except ValueError:
            raise FrameError(f"{path}:{n}: expected 'index gx gy gz' (m/s^2, not all 0), got {s!r}") from None
    return out


def read_native(path: Path, intrinsics=None, depth_scale: float | None = None) -> FileRecording:
    """Read a native recording folder (meta.json + frames.txt + color/ + depth/)."""
    path = Path(path)
    meta_p = path / "meta.json"
    try:
        meta = json.loads(meta_p.read_text())
    except json.JSONDecodeError as err:
        raise FrameError(f"{meta_p}: not valid JSON ({err})") from None
    except UnicodeDecodeError:
        raise FrameError(f"{meta_p}: not a text file (meta.json is JSON)") from None
    if not isinstance(meta, dict):
        raise FrameError(f"{meta_p}: expected a JSON object")
    if intrinsics is None:
        if "intrinsics" not in meta:
            raise FrameError(f"{meta_p}: no 'intrinsics' key; pass --intrinsics FILE")
        K = Intrinsics.from_open3d_json(meta["intrinsics"], f"{meta_p} [intrinsics]")
        ksrc = f"{meta_p} [intrinsics]"
    else:
        K, ksrc = _resolve_intrinsics(intrinsics, [], path)
    if depth_scale is None:
        depth_scale = meta.get("depth_scale", 1000.0)
        if not isinstance(depth_scale, (int, float)) or isinstance(depth_scale, bool):
            raise FrameError(f"{meta_p}: key 'depth_scale' must be a number, got {depth_scale!r}")
    idx_p = path / "frames.txt"
    if not idx_p.is_file():
        raise FrameError(f"{path}: native recording without frames.txt (no frames were written)")
    lines = _read_lines(idx_p)
    colors, depths = _index_dir(path / "color"), _index_dir(path / "depth")
    entries: list[_Entry] = []
    seen: set[int] = set()
    for n, s in lines:
        parts = s.split()
        try:
            if len(parts) not in (2, 3):
                raise ValueError
            idx = int(parts[0])
            ts = float(parts[1])
            exp = float(parts[2]) if len(parts) == 3 else None
            if (
                not np.isfinite(ts)
                or idx < 0
                or (exp is not None and not (np.isfinite(exp) and exp > 0))
            ):
                raise ValueError
        except ValueError:
            raise FrameError(
                f"{idx_p}:{n}: expected 'index timestamp [exposure]', got {s!r}"
            ) from None
        if idx in seen:
            raise FrameError(f"{idx_p}:{n}: frame index {idx} listed twice")
        seen.add(idx)
        stem = f"{idx:06d}"
        entries.append(
            _Entry(
                idx,
                ts,
                colors.get(stem, path / "color" / f"{stem}.png"),
                depths.get(stem, path / "depth" / f"{stem}.png"),
                exposure=exp,
            )
        )
    if not entries:
        raise FrameError(f"{idx_p}: no frames listed")
    _warn_not_increasing(idx_p, [n for n, _ in lines], np.array([e.timestamp for e in entries]))
    gt_p = path / "groundtruth.txt"
    if gt_p.is_file():
        gt_t, gt_T = read_tum_trajectory(gt_p)
        for e, T in zip(
            entries, poses_at(gt_t, gt_T, np.array([e.timestamp for e in entries])), strict=True
        ):
            e.pose = T
    grav_p = path / "gravity.txt"
    if grav_p.is_file():
        grav = read_gravity(grav_p)
        for e in entries:
            e.gravity = grav.get(e.index)
    light_p = path / "light.json"
    if light_p.is_file():
        light = read_light_json(light_p)
        for e in entries:
            e.light = light.get(e.index)
    rec = FileRecording(path, "native", entries, K, float(depth_scale), ksrc)
    rec.meta = meta
    return rec
