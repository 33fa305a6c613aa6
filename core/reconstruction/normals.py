"""Surface normals from a vertex map (the KinectFusion way): functions on (H, W, 3) float32
world points with an (H, W) bool validity mask.

Open3D 0.20's VoxelBlockGrid.ray_cast "normal" output is the TSDF gradient at the hit voxel,
far off the true normal on noisy depth, which spoils the light estimate (docs/NOTES.md). Normals
from neighbouring raycast points are much closer: one-sided on the side with the smaller jump so
they do not straddle depth edges, central where both sides are straight on (no selection bias,
`_pick`).
"""

from __future__ import annotations

import numpy as np

from core.reconstruction import kernels

#: see `_pick` (the kernel's constant, so reference and kernel cannot drift apart).
STRAIGHT_DEG = kernels.STRAIGHT_DEG


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3), (..., 3) -> (...,) dot products (NaN stays NaN)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _sq(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (...,) squared length (NaN stays NaN)."""
    return _dot(v, v)


def _pick(fwd: np.ndarray, bwd: np.ndarray, lim2: float) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel the central difference (fwd + bwd) / 2 where both are shorter than sqrt(lim2)
    and within STRAIGHT_DEG of each other, else the one (forward or backward) with the smaller
    length; and whether the chosen one is shorter than sqrt(lim2) (NaN compares False: both
    missing -> not ok).

    Why central: on noisy depth the shorter of the two one-sided differences is more often the
    one whose noise pulls its end towards the camera, so always picking it tilts the normals of
    oblique planes towards the camera (by degrees on the synthetic room; docs/NOTES.md)."""
    nf, nb = _sq(fwd), _sq(bwd)
    fb = _dot(fwd, bwd)
    cos2 = np.float32(np.cos(np.radians(STRAIGHT_DEG)) ** 2)
    with np.errstate(invalid="ignore"):
        use_b = np.isnan(nf) | (nb < nf)
        d = np.where(use_b[..., None], bwd, fwd)
        ok = np.where(use_b, nb, nf) < lim2
        central = (nf < lim2) & (nb < lim2) & (fb > 0) & (fb * fb > cos2 * nf * nb)
    d = np.where(central[..., None], (fwd + bwd) * np.float32(0.5), d)
    return d, ok


def normals_from_points(points: np.ndarray, valid: np.ndarray, camera_centre: np.ndarray,
                        step: int = 2, max_jump: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals facing the camera from an organised point map: the compiled kernel
    (core.reconstruction.kernels) of `normals_from_points_reference`, which documents the arguments."""
    return kernels.normals_from_points(points, valid, camera_centre, step, max_jump)


def normals_from_points_reference(points: np.ndarray, valid: np.ndarray, camera_centre: np.ndarray,
                                  step: int = 2, max_jump: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals facing the camera from an organised point map (numpy reference).

    points : (H, W, 3) float32 world metres; valid : (H, W) bool; camera_centre : (3,) world.
    step : pixel distance of the differences (2 averages over noise at 640x480).
    max_jump : a neighbour farther than this (metres, scaled by step) is across a depth edge.
    Returns (normals (H, W, 3) float32, 0 where undefined; ok (H, W) bool).
    """
    h, w = valid.shape
    s = step
    pad = np.full((h + 2 * s, w + 2 * s, 3), np.nan, np.float32)
    pad[s : s + h, s : s + w] = np.where(valid[..., None], points, np.float32(np.nan))
    c = pad[s : s + h, s : s + w]
    lim2 = (max_jump * s) ** 2
    dx, okx = _pick(pad[s : s + h, 2 * s : 2 * s + w] - c, c - pad[s : s + h, 0:w], lim2)
    dy, oky = _pick(pad[2 * s : 2 * s + h, s : s + w] - c, c - pad[0:h, s : s + w], lim2)
    n = np.empty((h, w, 3), np.float32)  # every element written below
    n[..., 0] = dy[..., 1] * dx[..., 2] - dy[..., 2] * dx[..., 1]
    n[..., 1] = dy[..., 2] * dx[..., 0] - dy[..., 0] * dx[..., 2]
    n[..., 2] = dy[..., 0] * dx[..., 1] - dy[..., 1] * dx[..., 0]
    nn2 = _sq(n)
    with np.errstate(invalid="ignore"):
        ok = okx & oky & valid & (nn2 > 1e-24)
    inv = np.zeros((h, w), np.float32)
    inv[ok] = 1.0 / np.sqrt(nn2[ok])
    cc = np.asarray(camera_centre, np.float32)
    view = (c[..., 0] - cc[0]) * n[..., 0] + (c[..., 1] - cc[1]) * n[..., 1] + (c[..., 2] - cc[2]) * n[..., 2]
    with np.errstate(invalid="ignore"):
        inv[view > 0] *= -1.0  # face the camera
    n *= inv[..., None]
    n[~ok] = 0.0  # NaN differences of invalid pixels
    return n, ok
