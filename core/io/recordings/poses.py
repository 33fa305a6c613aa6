"""Camera poses in the TUM trajectory form: one line `timestamp tx ty tz qx qy qz qw` per pose
(world_from_camera, metres and a unit quaternion), and ground-truth poses at frame times.

Poses are (4, 4) float64 world_from_camera matrices; timestamps (n,) float64 seconds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from core.frames import FrameError
from core.io.recordings.lines import _read_lines
from core.tolerances import TOL

#: a ground-truth pose is used for a frame at most this far outside the ground truth's time span
#: (nearest), seconds; inside the span it is interpolated when the bracketing samples are at most
#: GT_MAX_GAP apart, else the nearest sample within GT_MAX_DT is taken.
GT_MAX_DT = 0.020
GT_MAX_GAP = 0.100
#: timestamps this close are "the same instant" when matching poses to frames, seconds.
TIME_MATCH_EPS = 1e-6


def pose_to_tum(world_from_camera: np.ndarray) -> tuple[float, ...]:
    """(4, 4) -> (tx, ty, tz, qx, qy, qz, qw)."""
    T = np.asarray(world_from_camera, dtype=np.float64)
    q = Rotation.from_matrix(T[:3, :3]).as_quat()  # x, y, z, w
    if q[3] < 0:
        q = -q
    return (*T[:3, 3], *q)


def tum_to_poses(rows: np.ndarray) -> np.ndarray:
    """(n, 7) tx ty tz qx qy qz qw -> (n, 4, 4) float64 world_from_camera."""
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, 7)
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    if len(rows):
        T[:, :3, :3] = Rotation.from_quat(rows[:, 3:7]).as_matrix()
        T[:, :3, 3] = rows[:, :3]
    return T


def read_tum_trajectory(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """TUM trajectory file -> (timestamps (n,) float64 s, world_from_camera (n, 4, 4) float64),
    sorted by time. Malformed lines are an error naming the line; an unterminated last line (a
    writer killed mid-line) is ignored."""
    ts, rows = [], []
    for n, s in _read_lines(path):
        parts = s.split()
        try:
            vals = [float(x) for x in parts]
        except ValueError:
            vals = []
        if len(vals) != 8 or not np.all(np.isfinite(vals)):
            raise FrameError(f"{path}:{n}: expected 'timestamp tx ty tz qx qy qz qw', got {s!r}")
        if np.linalg.norm(vals[4:8]) < TOL.unit_norm_min:
            raise FrameError(f"{path}:{n}: zero quaternion")
        ts.append(vals[0])
        rows.append(vals[1:])
    t = np.array(ts, dtype=np.float64)
    order = np.argsort(t, kind="stable")
    return t[order], tum_to_poses(np.array(rows).reshape(-1, 7)[order])


def poses_at(
    gt_t: np.ndarray,
    gt_T: np.ndarray,
    t: np.ndarray,
    max_dt: float = GT_MAX_DT,
    max_gap: float = GT_MAX_GAP,
) -> list[np.ndarray | None]:
    """Ground-truth poses at times `t`: exact sample when one is within TIME_MATCH_EPS, else
    interpolated (linear translation, slerp rotation) between bracketing samples at most `max_gap`
    apart, else the nearest sample within `max_dt`, else None."""
    out: list[np.ndarray | None] = []
    n = len(gt_t)
    if n == 0:
        return [None] * len(t)
    for ti in np.asarray(t, dtype=np.float64):
        j = int(np.searchsorted(gt_t, ti))
        cand = [k for k in (j - 1, j) if 0 <= k < n]
        near = min(cand, key=lambda k: abs(gt_t[k] - ti))
        dt = abs(gt_t[near] - ti)
        if dt <= TIME_MATCH_EPS:
            out.append(gt_T[near].copy())
        elif 0 < j < n and gt_t[j] - gt_t[j - 1] <= max_gap:
            a, b = j - 1, j
            w = (ti - gt_t[a]) / (gt_t[b] - gt_t[a])
            T = np.eye(4)
            T[:3, 3] = (1 - w) * gt_T[a, :3, 3] + w * gt_T[b, :3, 3]
            rots = Rotation.from_matrix(np.stack([gt_T[a, :3, :3], gt_T[b, :3, :3]]))
            T[:3, :3] = Slerp([0.0, 1.0], rots)([w]).as_matrix()[0]
            out.append(T)
        elif dt <= max_dt:
            out.append(gt_T[near].copy())
        else:
            out.append(None)
    return out
