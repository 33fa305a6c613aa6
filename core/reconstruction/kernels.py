"""Compiled (numba) per-pixel kernels for the reconstruction's hot loops.

Each kernel here is the fast path of a numpy reference that stays in the codebase and is tested
against it (tests/core/reconstruction/test_kernels.py):

- `normals_from_points` <- `core.reconstruction.normals.normals_from_points_reference`: vertex-map
  normals, one pass over the pixels instead of about 20 full-image numpy temporaries.
- `points_from_depth` <- `points_from_depth_reference`: the raycast's world-space vertex map.
- `cap_weights` <- `cap_weights_reference` (TSDF weight cap on the blocks a frame touched) and
  `unique_keys` (block keys packed to one integer) <- `np.unique(keys, axis=0)`.
- `refine_hits` <- `core.reconstruction.raycast.Raycaster.refine_hits_reference`: the raycast's
  sub-voxel Newton step from the 8 trilinear corners Open3D reports per hit.

The kernels are compiled on first use and cached on disk next to this file (`cache=True`), so
only the first run on a machine pays the compilation (a few seconds).
"""

from __future__ import annotations

import numpy as np
from numba import config, njit, prange

# OpenMP first (Open3D's own threads are OpenMP; numba's default order tries TBB first and warns
# when the installed TBB is too old), then numba's portable work queue.
config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]


#: vertex-map normals: the largest angle (degrees) between the forward and the backward difference
#: for a central one (beyond it, a crease: the shorter side is used; core.reconstruction.normals._pick).
STRAIGHT_DEG = 30.0
_COS2_STRAIGHT = np.float32(np.cos(np.radians(STRAIGHT_DEG)) ** 2)


@njit(cache=True, nogil=True, inline="always")
def _pick(points, valid, y, x, sy, sx, lim, h, w, p0, p1, p2):
    """Difference to the neighbour at (y + sy, x + sx) (forward) or from (y - sy, x - sx)
    (backward), the shorter of the two where both exist; ok = one exists and the chosen squared
    length < lim. Branch-free selects (the choice is data-dependent: branches mispredict)."""
    yf, xf = min(y + sy, h - 1), min(x + sx, w - 1)
    yb, xb = max(y - sy, 0), max(x - sx, 0)
    hf = valid[yf, xf] & (y + sy < h) & (x + sx < w)
    hb = valid[yb, xb] & (y - sy >= 0) & (x - sx >= 0)
    f0 = points[yf, xf, 0] - p0
    f1 = points[yf, xf, 1] - p1
    f2 = points[yf, xf, 2] - p2
    b0 = p0 - points[yb, xb, 0]
    b1 = p1 - points[yb, xb, 1]
    b2 = p2 - points[yb, xb, 2]
    nf = f0 * f0 + f1 * f1 + f2 * f2
    nb = b0 * b0 + b1 * b1 + b2 * b2
    fb = f0 * b0 + f1 * b1 + f2 * b2
    if hf & hb & (nf < lim) & (nb < lim) & (fb > 0) & (fb * fb > _COS2_STRAIGHT * nf * nb):
        # both sides straight on: central difference (picking the shorter side of noisy depth
        # biases the normal towards the camera)
        half = np.float32(0.5)
        return True, (f0 + b0) * half, (f1 + b1) * half, (f2 + b2) * half
    ub = hb & ((~hf) | (nb < nf))
    nd = nb if ub else nf
    return (hb | hf) & (nd < lim), b0 if ub else f0, b1 if ub else f1, b2 if ub else f2


@njit(cache=True, nogil=True, parallel=True)
def _normals_kernel(points, valid, cc, step, lim2, keep, out, ok):
    h, w = valid.shape
    lim = np.float32(lim2)
    zero = np.float32(0.0)
    for y in prange(h):
        for x in range(w):
            p0, p1, p2 = points[y, x, 0], points[y, x, 1], points[y, x, 2]
            okx, dx0, dx1, dx2 = _pick(points, valid, y, x, 0, step, lim, h, w, p0, p1, p2)
            oky, dy0, dy1, dy2 = _pick(points, valid, y, x, step, 0, lim, h, w, p0, p1, p2)
            n0 = dy1 * dx2 - dy2 * dx1
            n1 = dy2 * dx0 - dy0 * dx2
            n2 = dy0 * dx1 - dy1 * dx0
            nn2 = n0 * n0 + n1 * n1 + n2 * n2
            good = valid[y, x] & okx & oky & (nn2 > 1e-24)
            inv = np.float32(1.0) / np.sqrt(max(nn2, np.float32(1e-30)))
            view = (p0 - cc[0]) * n0 + (p1 - cc[1]) * n1 + (p2 - cc[2]) * n2
            inv = -inv if view > 0 else inv  # face the camera
            if keep and not good:
                # out holds the caller's fallback normal: ok says whether there is one
                ok[y, x] = valid[y, x] & ((out[y, x, 0] != 0) | (out[y, x, 1] != 0) | (out[y, x, 2] != 0))
                continue
            ok[y, x] = good
            out[y, x, 0] = n0 * inv if good else zero  # (NaN points where not valid)
            out[y, x, 1] = n1 * inv if good else zero
            out[y, x, 2] = n2 * inv if good else zero


def normals_from_points(points: np.ndarray, valid: np.ndarray, camera_centre: np.ndarray,
                        step: int = 2, max_jump: float = 0.05,
                        fallback: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Compiled `core.reconstruction.normals.normals_from_points_reference` (same arguments and results).

    fallback : optional (H, W, 3) float32 normals, overwritten in place where a normal is
    defined and returned as the normals (its values stay where not: no copy, no select); ok is
    then "valid and a normal from either" (a non-zero fallback counts)."""
    points = np.ascontiguousarray(points, np.float32)
    valid = np.ascontiguousarray(valid, np.bool_)
    h, w = valid.shape
    keep = fallback is not None
    if keep:
        if fallback.shape != (h, w, 3) or fallback.dtype != np.float32 or not fallback.flags.c_contiguous:
            raise ValueError(f"fallback normals must be C-contiguous float32 {(h, w, 3)}")
        n = fallback
    else:
        n = np.empty((h, w, 3), np.float32)
    ok = np.empty((h, w), np.bool_)
    if h and w:
        _normals_kernel(points, valid, np.asarray(camera_centre, np.float32).reshape(3), int(step),
                        float((max_jump * step) ** 2), keep, n, ok)
    return n, ok


@njit(cache=True, nogil=True, parallel=True)
def _points_kernel(depth, rays, R, C, out):
    h, w = depth.shape
    for y in prange(h):
        for x in range(w):
            d = depth[y, x]
            if d > 0:
                rx, ry, rz = rays[y, x, 0] * d, rays[y, x, 1] * d, rays[y, x, 2] * d
                out[y, x, 0] = R[0, 0] * rx + R[0, 1] * ry + R[0, 2] * rz + C[0]
                out[y, x, 1] = R[1, 0] * rx + R[1, 1] * ry + R[1, 2] * rz + C[1]
                out[y, x, 2] = R[2, 0] * rx + R[2, 1] * ry + R[2, 2] * rz + C[2]
            else:
                out[y, x, 0] = 0.0
                out[y, x, 1] = 0.0
                out[y, x, 2] = 0.0


def points_from_depth(depth: np.ndarray, rays: np.ndarray, R: np.ndarray, C: np.ndarray) -> np.ndarray:
    """World points R @ (rays * depth) + C, 0 where depth <= 0: (H, W, 3) float32 in one pass
    (reference: `points_from_depth_reference`). rays : (H, W, 3) camera rays with z = 1."""
    depth = np.ascontiguousarray(depth, np.float32)
    out = np.empty(depth.shape + (3,), np.float32)
    _points_kernel(depth, np.ascontiguousarray(rays, np.float32), np.asarray(R, np.float32),
                   np.asarray(C, np.float32).reshape(3), out)
    return out


def points_from_depth_reference(depth, rays, R, C) -> np.ndarray:
    """numpy reference of `points_from_depth`."""
    pts = (np.asarray(rays, np.float32) @ np.asarray(R, np.float32).T * depth[..., None]
           + np.asarray(C, np.float32)).astype(np.float32)
    pts[~(depth > 0)] = 0
    return pts


@njit(cache=True, nogil=True, parallel=True)
def _refine_kernel(depth, valid, index, mask, tsdf, keys, rays, Rw, C, vs, res, offset, trunc,
                   min_slope, max_shift, out, normals):
    h, w = depth.shape
    r3 = res * res * res
    scale = trunc / vs
    for y in prange(h):
        for x in range(w):
            z0 = np.float64(depth[y, x])
            out[y, x] = depth[y, x]
            normals[y, x, 0] = 0.0
            normals[y, x, 1] = 0.0
            normals[y, x, 2] = 0.0
            if not valid[y, x]:
                continue
            observed = True
            for k in range(8):
                if not mask[y, x, k]:
                    observed = False
            if not observed:
                continue
            i0 = index[y, x, 0]
            buf = i0 // r3
            loc = i0 - buf * r3
            lz = loc // (res * res)
            ly = (loc // res) % res
            lx = loc % res
            ox = np.float64(keys[buf, 0]) * res + lx
            oy = np.float64(keys[buf, 1]) * res + ly
            oz = np.float64(keys[buf, 2]) * res + lz
            rx, ry, rz = rays[y, x, 0], rays[y, x, 1], rays[y, x, 2]
            d0 = Rw[0, 0] * rx + Rw[0, 1] * ry + Rw[0, 2] * rz
            d1 = Rw[1, 0] * rx + Rw[1, 1] * ry + Rw[1, 2] * rz
            d2 = Rw[2, 0] * rx + Rw[2, 1] * ry + Rw[2, 2] * rz
            fx = min(max((C[0] + z0 * d0) / vs - offset - ox, 0.0), 1.0)
            fy = min(max((C[1] + z0 * d1) / vs - offset - oy, 0.0), 1.0)
            fz = min(max((C[2] + z0 * d2) / vs - offset - oz, 0.0), 1.0)
            # corner k of Open3D's index: dx = k & 1, dy = k >> 1 & 1, dz = k >> 2 & 1
            v000 = tsdf[index[y, x, 0]]
            v001 = tsdf[index[y, x, 1]]
            v010 = tsdf[index[y, x, 2]]
            v011 = tsdf[index[y, x, 3]]
            v100 = tsdf[index[y, x, 4]]
            v101 = tsdf[index[y, x, 5]]
            v110 = tsdf[index[y, x, 6]]
            v111 = tsdf[index[y, x, 7]]  # v[dz dy dx]
            a00 = v000 * (1 - fx) + v001 * fx
            a01 = v010 * (1 - fx) + v011 * fx
            a10 = v100 * (1 - fx) + v101 * fx
            a11 = v110 * (1 - fx) + v111 * fx
            b0 = a00 * (1 - fy) + a01 * fy
            b1 = a10 * (1 - fy) + a11 * fy
            s0 = b0 * (1 - fz) + b1 * fz
            gz = b1 - b0
            gy = (a01 - a00) * (1 - fz) + (a11 - a10) * fz
            gx = (((v001 - v000) * (1 - fy) + (v011 - v010) * fy) * (1 - fz)
                  + ((v101 - v100) * (1 - fy) + (v111 - v110) * fy) * fz)
            slope = (gx * d0 + gy * d1 + gz * d2) * scale
            gn = np.sqrt(gx * gx + gy * gy + gz * gz)
            if gn > 1e-12:
                # the TSDF gradient (world axes = voxel axes) is the surface normal; facing the
                # camera: against the ray
                gs = -1.0 / gn if slope > 0 else 1.0 / gn
                normals[y, x, 0] = gx * gs
                normals[y, x, 1] = gy * gs
                normals[y, x, 2] = gz * gs
            if not slope < -min_slope:
                continue
            z = z0 - s0 * trunc / slope
            if abs(z - z0) > max_shift * vs:
                continue
            out[y, x] = z


def refine_hits(depth, valid, index, mask, tsdf, keys, rays, Rw, C, voxel_size, block_resolution,
                voxel_offset, trunc, min_slope, max_shift) -> tuple[np.ndarray, np.ndarray]:
    """Compiled `Raycaster.refine_hits_reference`'s Newton step (refine_steps = 0), and the
    normal from the same trilinear TSDF gradient.

    depth, valid : (h, w) low-res raycast; index (h, w, 8) int64 and mask (h, w, 8) bool:
    Open3D's trilinear corners of each hit; tsdf : flat float32 TSDF buffer (tsdf / trunc);
    keys : (B, 3) int32 block keys by buffer index; rays : (h, w, 3) camera rays (z = 1);
    Rw, C : world_from_camera rotation and centre. Returns the refined (h, w) float32 depth and
    (h, w, 3) float32 world normals facing the camera (0 where a hit's cell is not fully
    observed: Open3D's mask)."""
    out = np.empty(depth.shape, np.float32)
    normals = np.empty(depth.shape + (3,), np.float32)
    _refine_kernel(np.ascontiguousarray(depth, np.float32), np.ascontiguousarray(valid, np.bool_),
                   np.ascontiguousarray(index, np.int64).reshape(depth.shape + (8,)),
                   np.ascontiguousarray(mask, np.bool_).reshape(depth.shape + (8,)),
                   np.ascontiguousarray(tsdf, np.float32).reshape(-1),
                   np.ascontiguousarray(keys, np.int32), np.ascontiguousarray(rays, np.float32),
                   np.ascontiguousarray(Rw, np.float64), np.ascontiguousarray(C, np.float64).reshape(3),
                   float(voxel_size), int(block_resolution), float(voxel_offset), float(trunc),
                   float(min_slope), float(max_shift), out, normals)
    return out, normals


@njit(cache=True, nogil=True)
def _cap_kernel(weight, rows, cap):
    for i in range(rows.shape[0]):
        r = rows[i]
        for j in range(weight.shape[1]):
            if weight[r, j] > cap:
                weight[r, j] = cap


def cap_weights(weight: np.ndarray, rows: np.ndarray, cap: float) -> None:
    """weight[rows] = min(weight[rows], cap) in place, weight (N, V) float32 (the TSDF weight
    buffer by block), rows : block buffer indices (reference: `cap_weights_reference`)."""
    _cap_kernel(weight, np.ascontiguousarray(rows, np.int64), np.float32(cap))


def cap_weights_reference(weight: np.ndarray, rows: np.ndarray, cap: float) -> None:
    """numpy reference of `cap_weights` (a gather, a minimum and a scatter)."""
    ii = np.asarray(rows, np.int64)
    weight[ii] = np.minimum(weight[ii], np.float32(cap))


def unique_keys(keys: np.ndarray) -> np.ndarray:
    """Unique rows of (K, 3) int32 block keys (sorted like np.unique(keys, axis=0)): packed into
    one int64 per key (21 bits per axis, keys within +-2^20 blocks), a 1-D unique instead of the
    row-wise sort of np.unique(axis=0)."""
    k = np.asarray(keys, np.int64)
    if len(k) == 0:
        return np.zeros((0, 3), np.int32)
    off = 1 << 20
    if k.min() < -off or k.max() >= off:
        return np.unique(keys, axis=0).astype(np.int32)
    p = ((k[:, 0] + off) << 42) | ((k[:, 1] + off) << 21) | (k[:, 2] + off)
    u = np.unique(p)
    mask = (1 << 21) - 1
    return np.stack([(u >> 42) - off, ((u >> 21) & mask) - off, (u & mask) - off], axis=1).astype(np.int32)
