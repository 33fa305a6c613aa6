"""Floor detection on (N, 3) float world points: RANSAC planes (Open3D `segment_plane`), refined by
least squares on the inliers; the floor is the lowest large plane whose normal is near "up".

Gravity = the floor normal. `FloorPlane.normal` points up (away from the floor, to the side the
camera is on); the plane is {x : normal . x = offset}, so `normal . x - offset` is the height of x
above the floor in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from core.frames import check_shape

#: RANSAC inlier distance, metres (Kinect-class depth noise at 2 m is ~5 mm).
PLANE_DISTANCE = 0.015
#: a floor candidate's normal must be within this angle of the up hint (the first camera is held
#: roughly upright; tilted up to ~35 degrees still finds the floor), degrees.
MAX_TILT_DEG = 40.0
#: a plane needs this many inliers and this fraction of the points to count.
MIN_INLIERS = 200
MIN_FRACTION = 0.03
#: planes extracted at most (floor, walls, table tops...).
MAX_PLANES = 6
#: points kept after random subsampling (RANSAC cost), count.
MAX_POINTS = 60000


@dataclass(frozen=True)
class FloorPlane:
    """normal : (3,) float64 unit, pointing up (world).  offset : metres, plane normal . x = offset.
    inliers : number of supporting points.  rms : inlier RMS distance, metres."""

    normal: np.ndarray
    offset: float
    inliers: int
    rms: float

    def height(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N,) metres above the floor."""
        return np.asarray(points, np.float64) @ self.normal - self.offset


def _fit(points: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Least-squares plane through (M, 3) points -> (unit normal, offset, rms)."""
    c = points.mean(axis=0)
    _, s, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[2]
    return n, float(n @ c), float(s[2] / np.sqrt(len(points)))


def detect_floor(
    points: np.ndarray,
    up_hint: np.ndarray | None = None,
    camera_centre: np.ndarray | None = None,
    seed: int = 0,
) -> FloorPlane | None:
    """Find the floor in `points` (N, 3) float world metres (0 rows and non-finite rows ignored).

    up_hint : (3,) rough up direction, default (0, -1, 0) (the first camera's -y: OpenCV y points
        down in an upright camera).
    camera_centre : (3,) optional; the returned normal then points to the camera's side.
    Returns None when no large plane near horizontal is found.
    """
    p = np.asarray(points, dtype=np.float64)
    check_shape("points", p, (None, 3))
    p = p[np.all(np.isfinite(p), axis=1) & np.any(p != 0, axis=1)]
    up = np.array([0.0, -1.0, 0.0]) if up_hint is None else np.asarray(up_hint, np.float64)
    up = up / np.linalg.norm(up)
    if len(p) < MIN_INLIERS:
        return None
    rng = np.random.default_rng(seed)
    if len(p) > MAX_POINTS:
        p = p[rng.choice(len(p), MAX_POINTS, replace=False)]
    n_total = len(p)
    o3d.utility.random.seed(seed)
    rest = p
    cos_max = np.cos(np.radians(MAX_TILT_DEG))
    best: FloorPlane | None = None
    for _ in range(MAX_PLANES):
        if len(rest) < max(MIN_INLIERS, MIN_FRACTION * n_total):
            break
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rest))
        _, idx = pcd.segment_plane(PLANE_DISTANCE, 3, 500)
        idx = np.asarray(idx, dtype=np.int64)
        if len(idx) < max(MIN_INLIERS, MIN_FRACTION * n_total):
            break
        inl = rest[idx]
        n, off, _ = _fit(inl)
        # refit on the points within the distance of the refined plane (drops RANSAC's slack)
        near = np.abs(rest @ n - off) < PLANE_DISTANCE
        n, off, rms = _fit(rest[near])
        if n @ up < 0:
            n, off = -n, -off
        if n @ up >= cos_max:
            cand = FloorPlane(n, off, int(near.sum()), rms)
            # the floor is the lowest horizontal plane (smallest offset along up)
            if best is None or cand.offset < best.offset - PLANE_DISTANCE:
                best = cand
        keep = np.ones(len(rest), bool)
        keep[idx] = False
        keep &= ~near
        rest = rest[keep]
    if best is not None and camera_centre is not None:
        c = np.asarray(camera_centre, np.float64)
        if best.normal @ c - best.offset < 0:
            best = FloorPlane(-best.normal, -best.offset, best.inliers, best.rms)
    return best
