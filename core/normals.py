"""Surface normals from a vertex map (the KinectFusion way): functions on (H, W, 3) float32
world points with an (H, W) bool validity mask.

Open3D 0.20's VoxelBlockGrid.ray_cast "normal" output is the TSDF gradient at the hit voxel; on
noisy depth at 7.5 mm voxels it measured a median 28 degrees off the true normal on the synthetic
`static` sequence (dot 0.878, 5 % of pixels flipped), which wrecked the light estimate (dominant
direction dot 0.81 instead of 0.99). Normals from neighbouring raycast points, one-sided on the
side with the smaller jump so they do not straddle depth edges, measured dot 0.99 there.
"""

from __future__ import annotations

import numpy as np


def _pick(fwd: np.ndarray, bwd: np.ndarray) -> np.ndarray:
    """Per pixel the difference vector (forward or backward) with the smaller length; NaN when
    both are NaN."""
    nf = np.linalg.norm(fwd, axis=-1)
    nb = np.linalg.norm(bwd, axis=-1)
    use_b = np.isnan(nf) | (~np.isnan(nb) & (nb < nf))
    return np.where(use_b[..., None], bwd, fwd)


def normals_from_points(points: np.ndarray, valid: np.ndarray, camera_centre: np.ndarray,
                        step: int = 2, max_jump: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals facing the camera from an organised point map.

    points : (H, W, 3) float32 world metres; valid : (H, W) bool; camera_centre : (3,) world.
    step : pixel distance of the differences (2 averages over noise at 640x480).
    max_jump : a neighbour farther than this (metres, scaled by step) is across a depth edge.
    Returns (normals (H, W, 3) float32, 0 where undefined; ok (H, W) bool).
    """
    h, w = valid.shape
    P = np.where(valid[..., None], points, np.nan).astype(np.float32)
    s = step
    pad = np.full((h + 2 * s, w + 2 * s, 3), np.nan, np.float32)
    pad[s : s + h, s : s + w] = P
    c = pad[s : s + h, s : s + w]
    dxf = pad[s : s + h, 2 * s : 2 * s + w] - c
    dxb = c - pad[s : s + h, 0:w]
    dyf = pad[2 * s : 2 * s + h, s : s + w] - c
    dyb = c - pad[0:h, s : s + w]
    dx = _pick(dxf, dxb)
    dy = _pick(dyf, dyb)
    lim = max_jump * s
    with np.errstate(invalid="ignore"):
        ok = (np.linalg.norm(dx, axis=-1) < lim) & (np.linalg.norm(dy, axis=-1) < lim)
    n = np.cross(dy, dx)
    nn = np.linalg.norm(n, axis=-1)
    with np.errstate(invalid="ignore"):
        ok &= valid & np.isfinite(nn) & (nn > 1e-12)
    n = np.where(ok[..., None], n / np.where(ok, nn, 1.0)[..., None], 0.0)
    view = np.where(ok[..., None], c - np.asarray(camera_centre, np.float32), 0.0)
    flip = np.einsum("hwc,hwc->hw", n, view) > 0
    n[flip] *= -1
    return n.astype(np.float32), ok
