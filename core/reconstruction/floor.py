"""Floor detection on (N, 3) float world points: RANSAC planes (Open3D `segment_plane`), refined by
least squares on the inliers; the floor is the lowest large plane whose normal is near "up" and
that the camera is above (MIN_CAMERA_HEIGHT to MAX_CAMERA_HEIGHT): a plane the camera is under
(a ceiling, the underside of a shelf) or beside (a wall) is never the floor. `FloorTracker`
gathers one detection per frame and names the floor only once the same plane was seen in
CONFIRM_FRAMES frames, preferring the lowest such plane.

Gravity = the floor normal. `FloorPlane.normal` points up (the up hint's side: the first camera's
-y, or the sensor's gravity when it has an IMU); the plane is {x : normal . x = offset}, so
`normal . x - offset` is the height of x above the floor in metres.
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
#: the camera's height above a floor candidate must lie in this range, metres (hand-held or on a
#: tripod; a plane the camera is under or 3 m above is not the floor).
MIN_CAMERA_HEIGHT = 0.3
MAX_CAMERA_HEIGHT = 3.0
#: a floor is confident once seen in this many frames (FloorTracker).
CONFIRM_FRAMES = 3
#: two detections are the same plane within this angle (degrees) and offset (metres).
SAME_PLANE_DEG = 5.0
SAME_PLANE_OFFSET = 0.04
#: planes extracted at most (floor, walls, table tops...).
MAX_PLANES = 6
#: points kept after random subsampling (RANSAC cost), count.
MAX_POINTS = 60000
#: with normals given, only points whose normal is within this angle of the up hint go to RANSAC,
#: degrees: MAX_TILT_DEG plus a margin for the normals' noise.
NORMAL_PREFILTER_DEG = MAX_TILT_DEG + 15.0


@dataclass(frozen=True)
class FloorPlane:
    """normal : (3,) float64 unit, pointing up (world).  offset : metres, plane normal . x = offset.
    inliers : number of supporting points.  rms : inlier RMS distance, metres.
    frames : the frame numbers it was seen in (FloorTracker; () for one detection)."""

    normal: np.ndarray
    offset: float
    inliers: int
    rms: float
    frames: tuple = ()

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
    normals: np.ndarray | None = None,
) -> FloorPlane | None:
    """Find the floor in `points` (N, 3) float world metres (0 rows and non-finite rows ignored).

    up_hint : (3,) rough up direction, default (0, -1, 0) (the first camera's -y: OpenCV y points
        down in an upright camera).
    camera_centre : (3,) optional; the returned normal then points to the camera's side.
    normals : (N, 3) optional unit normals of `points` facing the camera (the raycast's). Only
        points whose normal is within NORMAL_PREFILTER_DEG of the up hint then go to RANSAC, so
        walls and ceilings cost nothing; the size thresholds still count all points. Without
        them, every point is a candidate (the reference path; the two agree, tested).
    Returns None when no large plane near horizontal is found.
    """
    p = np.asarray(points, dtype=np.float64)
    check_shape("points", p, (None, 3))
    keep = np.all(np.isfinite(p), axis=1) & np.any(p != 0, axis=1)
    nrm = None
    if normals is not None:
        nrm = np.asarray(normals, dtype=np.float64)
        check_shape("normals", nrm, (len(p), 3))
        # a point without a finite normal still counts, it is only not a RANSAC candidate
        nrm = np.where(np.all(np.isfinite(nrm), axis=1)[:, None], nrm, 0.0)[keep]
    p = p[keep]
    up = np.array([0.0, -1.0, 0.0]) if up_hint is None else np.asarray(up_hint, np.float64)
    up = up / np.linalg.norm(up)
    if len(p) < MIN_INLIERS:
        return None
    rng = np.random.default_rng(seed)
    if len(p) > MAX_POINTS:
        sel = rng.choice(len(p), MAX_POINTS, replace=False)
        p = p[sel]
        nrm = None if nrm is None else nrm[sel]
    n_total = len(p)
    # RANSAC draws its planes from the candidates; each plane is then refitted on, and removes,
    # all remaining points near it, so its fit and inlier count are the reference's.
    cand = np.ones(len(p), bool) if nrm is None else nrm @ up >= np.cos(np.radians(NORMAL_PREFILTER_DEG))
    o3d.utility.random.seed(seed)
    rest = p
    need = max(MIN_INLIERS, MIN_FRACTION * n_total)
    cos_max = np.cos(np.radians(MAX_TILT_DEG))
    best: FloorPlane | None = None
    for _ in range(MAX_PLANES):
        pool = np.flatnonzero(cand)
        if len(pool) < MIN_INLIERS or len(rest) < need:
            break
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rest[pool]))
        _, idx = pcd.segment_plane(PLANE_DISTANCE, 3, 500)
        idx = pool[np.asarray(idx, dtype=np.int64)]
        if len(idx) < 3 or (nrm is None and len(idx) < need):
            break  # no plane left, or (all points in the pool) the biggest one left is too small
        n, off, _ = _fit(rest[idx])
        # refit on the points within the distance of the refined plane (drops RANSAC's slack)
        near = np.abs(rest @ n - off) < PLANE_DISTANCE
        gone = near.copy()
        gone[idx] = True
        if near.sum() < max(3, need if nrm is not None else 0):
            # the biggest upward-facing plane is small among all points: set aside, try the next
            rest, cand = rest[~gone], cand[~gone]
            continue
        n, off, rms = _fit(rest[near])
        if n @ up < 0:
            n, off = -n, -off
        if n @ up >= cos_max:
            plane = FloorPlane(n, off, int(near.sum()), rms)
            # the floor is the lowest horizontal plane (smallest offset along up) the camera is above
            if (camera_centre is None or camera_above(plane, camera_centre)) and (
                    best is None or plane.offset < best.offset - PLANE_DISTANCE):
                best = plane
        rest, cand = rest[~gone], cand[~gone]
    return best


def camera_above(plane: FloorPlane, camera_centre: np.ndarray) -> bool:
    """Whether the camera centre (3,) world is MIN_CAMERA_HEIGHT to MAX_CAMERA_HEIGHT above `plane`."""
    h = float(np.asarray(camera_centre, np.float64) @ plane.normal - plane.offset)
    return MIN_CAMERA_HEIGHT <= h <= MAX_CAMERA_HEIGHT


def same_plane(a: FloorPlane, b: FloorPlane) -> bool:
    """Whether two upward planes agree within SAME_PLANE_DEG and SAME_PLANE_OFFSET."""
    return (float(a.normal @ b.normal) >= np.cos(np.radians(SAME_PLANE_DEG))
            and abs(a.offset - b.offset) <= SAME_PLANE_OFFSET)


class FloorTracker:
    """The floor over frames: each frame's detection (`observe`) joins the hypothesis it agrees
    with (`same_plane`; the normal and offset are the inlier-weighted mean, `frames` the frames it
    was seen in) or starts a new one. `floor` is the lowest hypothesis seen in CONFIRM_FRAMES
    frames (None while there is none: "looking for the floor")."""

    def __init__(self, confirm: int = CONFIRM_FRAMES):
        self.confirm = confirm
        self.hypotheses: list[FloorPlane] = []

    def observe(self, plane: FloorPlane | None, frame: int) -> None:
        """Add one frame's detection (None: nothing seen this frame)."""
        if plane is None:
            return
        for i, h in enumerate(self.hypotheses):
            if same_plane(h, plane):
                w0, w1 = h.inliers, plane.inliers
                n = h.normal * w0 + plane.normal * w1
                n /= np.linalg.norm(n)
                off = (h.offset * w0 + plane.offset * w1) / (w0 + w1)
                frames = h.frames + ((frame,) if frame not in h.frames else ())
                self.hypotheses[i] = FloorPlane(n, float(off), w0 + w1,
                                                float(np.hypot(h.rms, plane.rms) / np.sqrt(2)), frames)
                return
        self.hypotheses.append(FloorPlane(plane.normal, plane.offset, plane.inliers, plane.rms, (frame,)))

    @property
    def floor(self) -> FloorPlane | None:
        """The confident floor: the lowest plane seen in at least `confirm` frames, or None."""
        ok = [h for h in self.hypotheses if len(h.frames) >= self.confirm]
        return min(ok, key=lambda h: h.offset) if ok else None

    @property
    def state(self) -> str:
        """"looking for the floor" or "floor found"."""
        return "floor found" if self.floor is not None else "looking for the floor"
