"""Where pieces go on the detected floor: the floor's frame seen from a camera, the default spot
ahead of the camera, and the nearest free spot for a piece's footprint. Points are (N, 3) float
world metres; the floor is the plane {x : normal . x = offset} with the normal pointing up
(core.reconstruction.floor.FloorPlane).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from core.scene.catalogue import CATALOGUE
from core.scene.spec import SceneSpec


def floor_frame(floor_normal: np.ndarray, floor_point: np.ndarray,
                world_from_camera: np.ndarray) -> np.ndarray:
    """(4, 4) world_from_floor: origin at `floor_point`, y = up (floor normal), z = the camera's
    viewing direction projected on the floor (pointing away from the camera), x = y × z... chosen
    so (x, y, z) is right-handed with x to the camera's right."""
    up = np.asarray(floor_normal, dtype=np.float64)
    up = up / np.linalg.norm(up)
    fwd = world_from_camera[:3, 2] - up * np.dot(world_from_camera[:3, 2], up)
    if np.linalg.norm(fwd) < 1e-6:
        fwd = world_from_camera[:3, 0] - up * np.dot(world_from_camera[:3, 0], up)
    fwd /= np.linalg.norm(fwd)
    right = np.cross(up, fwd)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = right, up, fwd, floor_point
    return T


def default_spot(floor_normal: np.ndarray, floor_offset: float, world_from_camera: np.ndarray,
                 min_dist: float = 0.8, max_dist: float = 2.5) -> np.ndarray:
    """Where the optical axis meets the floor plane n·x = offset (core.reconstruction.floor.FloorPlane), its
    distance along the floor clamped to [min_dist, max_dist] from the camera's foot point.
    (3,) world point."""
    n = np.asarray(floor_normal, dtype=np.float64)
    c = world_from_camera[:3, 3]
    z = world_from_camera[:3, 2]
    height = np.dot(n, c) - floor_offset
    foot = c - n * height
    denom = np.dot(n, z)
    dist = None
    if denom < -1e-6:
        hit = c + (-height / denom) * z
        dist = np.linalg.norm(hit - foot)
    fwd = z - n * np.dot(n, z)
    fwd /= max(np.linalg.norm(fwd), 1e-9)
    dist = float(np.clip(dist if dist is not None else 1.5, min_dist, max_dist))
    return foot + fwd * dist


def free_floor_spots(points: np.ndarray, floor_normal: np.ndarray, floor_offset: float,
                     world_from_camera: np.ndarray, radius: float, cell: float = 0.05,
                     clearance: float = 0.03, min_known: float = 0.5) -> np.ndarray:
    """Spots on the floor where a piece of footprint `radius` (metres) stands free, one per `cell`:
    inside the disk no real geometry rises more than `clearance` above the floor, and at least
    `min_known` of the disk is seen floor (not unknown space); nearest `default_spot` first.

    points : (N, 3) float world points of the real scene (e.g. the raycast maps' valid points).
    Returns (K, 3) float64 world points on the floor, K = 0 when none.
    """
    n = np.asarray(floor_normal, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    p = p[np.all(np.isfinite(p), axis=1)]
    none = np.zeros((0, 3))
    if len(p) == 0:
        return none
    near = radius + 0.8
    target = default_spot(n, floor_offset, world_from_camera, min_dist=near, max_dist=near)
    F = floor_frame(n, target, world_from_camera)
    rel = p - target
    h = rel @ F[:3, 1]
    uv = np.stack([rel @ F[:3, 0], rel @ F[:3, 2]], 1)
    lo = uv.min(0) - radius - cell
    ij = np.floor((uv - lo) / cell).astype(np.int64)
    shape = tuple(ij.max(0) + int(np.ceil(radius / cell)) + 2)
    if shape[0] * shape[1] > 4_000_000:
        return none
    floor_m = np.zeros(shape, bool)
    occ = np.zeros(shape, bool)
    on_floor = np.abs(h) < clearance
    above = (h >= clearance) & (h < 2.0)
    floor_m[ij[on_floor, 0], ij[on_floor, 1]] = True
    occ[ij[above, 0], ij[above, 1]] = True
    r = int(np.ceil(radius / cell))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    disk = (yy**2 + xx**2) <= r * r
    blocked = ndimage.binary_dilation(occ, structure=disk)
    known = ndimage.convolve(floor_m.astype(np.float32), disk.astype(np.float32), mode="constant")
    ok = floor_m & ~blocked & (known >= min_known * disk.sum())
    if not ok.any():
        return none
    cand = np.argwhere(ok)
    centres = lo + (cand + 0.5) * cell
    centres = centres[np.argsort(np.linalg.norm(centres, axis=1), kind="stable")]
    return target + np.outer(centres[:, 0], F[:3, 0]) + np.outer(centres[:, 1], F[:3, 2])


def footprint_radius(spec: SceneSpec) -> float:
    """Footprint radius (metres) of the first visible piece of a scene spec (for free-spot search)."""
    for o in spec.objects:
        if o.visible and o.kind is not None:
            v, _ = CATALOGUE[o.kind][0]()
            xz = v[:, [0, 2]] * o.scale
            return float(np.linalg.norm(xz, axis=1).max())
    return 0.4
