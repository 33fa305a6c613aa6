"""The last raycast carried to a new pose: a forward warp (z-buffered splat) of its surface points
into the new view, then one pass that closes the cracks a splat leaves.

On frames that fuse nothing the model is the one the last raycast saw, so the model seen from the
new pose is that raycast's surface re-projected, apart from what the new view uncovers (left
empty: no surface known there, as beyond the model's edge). core.reconstruction.reconstruction uses
it in place of a raycast on such frames (`reconstruction.carry_raycast`) when the camera moved
less than `CARRY_MAX_TRANSLATION` / `CARRY_MAX_ROTATION_DEG`: the frame-resolution maps warped at
the same intrinsics, and the tracking target warped from them to the tracking resolution.

Data form as core.reconstruction.raycast's maps: depth (h, w) float32 metres along
the optical axis (0 = none), normals (h, w, 3) float32 world, colour (h, w, 3) float32, valid
(h, w) bool; poses world_from_camera (4, 4) float64; rays (h, w, 3) camera rays with z = 1 through
the pixel centres (core.geometry.camera_rays), so pixel (x, y) is centred on u = fx X/Z + cx = x.

The splat writes each source point into the pixel its projection falls in, the nearest point
winning; the pixel's depth is where its own ray meets the winner's tangent plane (the raycast's
TSDF normal), so that a slanted surface is not off by its depth slope over half a pixel (the
point's own depth where it has no normal, or the ray grazes the plane). Crack pass (`fill_cracks`): a pixel
empty, or farther than `jump` behind at least `CRACK_NEIGHBOURS` of its 8 neighbours that agree
among themselves within `jump`, takes the nearest of those neighbours: the one-pixel gaps of a
surface seen closer or at a slant, and the background that shows through them.

`warp_view` is the compiled path; `warp_view_reference` its numpy reference (tested to agree).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

import core.reconstruction.kernels  # noqa: F401  (numba's threading layer, set there)

#: a pixel is a crack when at least this many of its 8 neighbours lie in front of it.
CRACK_NEIGHBOURS = 5
#: the carried raycast stands in for a real one only while the camera is within this of the pose
#: the real one was cast from (metres / degrees); farther, the uncovered border grows.
CARRY_MAX_TRANSLATION = 0.10
CARRY_MAX_ROTATION_DEG = 10.0


@njit(cache=True, nogil=True, inline="always")
def _to_camera(depth, rays, y, x, R0, C0, R1t, C1):
    """Source pixel (y, x) of the map cast from (R0, C0), in the camera frame of (R1t = R1ᵀ, C1)."""
    d = np.float64(depth[y, x])
    rx = rays[y, x, 0] * d
    ry = rays[y, x, 1] * d
    px = R0[0, 0] * rx + R0[0, 1] * ry + R0[0, 2] * d + C0[0] - C1[0]
    py = R0[1, 0] * rx + R0[1, 1] * ry + R0[1, 2] * d + C0[1] - C1[1]
    pz = R0[2, 0] * rx + R0[2, 1] * ry + R0[2, 2] * d + C0[2] - C1[2]
    return (R1t[0, 0] * px + R1t[0, 1] * py + R1t[0, 2] * pz,
            R1t[1, 0] * px + R1t[1, 1] * py + R1t[1, 2] * pz,
            R1t[2, 0] * px + R1t[2, 1] * py + R1t[2, 2] * pz)


@njit(cache=True, nogil=True)
def _splat_kernel(depth, rays, R0, C0, R1t, C1, fx, fy, cx, cy, zmin, zmax, out_z, out_src):
    """z-buffer of the source points' own depths, and the winning source pixel (y * w + x) per
    target pixel (-1: none). Serial: the z-test is a read-modify-write."""
    h, w = depth.shape
    ho, wo = out_z.shape
    for y in range(h):
        for x in range(w):
            if not depth[y, x] > 0:
                continue
            qx, qy, qz = _to_camera(depth, rays, y, x, R0, C0, R1t, C1)
            if not (qz > zmin and qz <= zmax):
                continue
            u = math.floor(fx * qx / qz + cx + 0.5)
            v = math.floor(fy * qy / qz + cy + 0.5)
            if u < 0 or v < 0 or u >= wo or v >= ho:
                continue
            z = np.float32(qz)
            if out_src[v, u] >= 0 and out_z[v, u] <= z:
                continue
            out_z[v, u] = z
            out_src[v, u] = y * w + x


@njit(cache=True, nogil=True, inline="always")
def _plane_depth(qx, qy, qz, n0, n1, n2, R1t, u, v, fx, fy, cx, cy, jump):
    """Depth where the ray of target pixel (u, v) meets the tangent plane (world normal n) through
    the camera-frame point q; q's own depth without a normal, at a grazing ray, or when the two
    differ by more than `jump`."""
    nx = R1t[0, 0] * n0 + R1t[0, 1] * n1 + R1t[0, 2] * n2
    ny = R1t[1, 0] * n0 + R1t[1, 1] * n1 + R1t[1, 2] * n2
    nz = R1t[2, 0] * n0 + R1t[2, 1] * n1 + R1t[2, 2] * n2
    rx, ry = (u - cx) / fx, (v - cy) / fy
    den = nx * rx + ny * ry + nz
    norm = math.sqrt((rx * rx + ry * ry + 1.0) * (nx * nx + ny * ny + nz * nz))
    if norm > 0 and abs(den) >= 0.1 * norm:
        t = (nx * qx + ny * qy + nz * qz) / den
        if abs(t - qz) <= jump:
            return t
    return qz


@njit(cache=True, nogil=True, parallel=True)
def _resolve_kernel(src, depth, normals, color, rays, R0, C0, R1t, C1, fx, fy, cx, cy, jump,
                    out_d, out_n, out_c):
    """Each target pixel's depth on the winning point's tangent plane (`_plane_depth`), normal
    and colour."""
    h, w = src.shape
    ws = depth.shape[1]
    for v in prange(h):
        for u in range(w):
            k = src[v, u]
            if k < 0:
                continue
            y, x = k // ws, k % ws
            qx, qy, qz = _to_camera(depth, rays, y, x, R0, C0, R1t, C1)
            z = _plane_depth(qx, qy, qz, normals[y, x, 0], normals[y, x, 1], normals[y, x, 2], R1t,
                             u, v, fx, fy, cx, cy, jump)
            out_d[v, u] = np.float32(z)
            for c in range(3):
                out_n[v, u, c] = normals[y, x, c]
                out_c[v, u, c] = color[y, x, c]


@njit(cache=True, nogil=True, parallel=True)
def _crack_kernel(d, n, c, jump, need, out_d, out_n, out_c):
    """The crack pass (module docstring) from (d, n, c) into out_* (copies of them on entry)."""
    h, w = d.shape
    for y in prange(h):
        for x in range(w):
            own = d[y, x] if d[y, x] > 0 else np.float32(np.inf)
            cnt = 0
            lo = np.float32(np.inf)
            hi = np.float32(0.0)
            by, bx = -1, -1
            for dy in range(-1, 2):
                yy = y + dy
                if yy < 0 or yy >= h:
                    continue
                for dx in range(-1, 2):
                    xx = x + dx
                    if (dy == 0 and dx == 0) or xx < 0 or xx >= w:
                        continue
                    z = d[yy, xx]
                    if z > 0 and z < own - jump:
                        cnt += 1
                        if z < lo:
                            lo, by, bx = z, yy, xx
                        if z > hi:
                            hi = z
            if cnt >= need and hi - lo < jump:
                out_d[y, x] = lo
                for k in range(3):
                    out_n[y, x, k] = n[by, bx, k]
                    out_c[y, x, k] = c[by, bx, k]


def _intr(K) -> tuple[float, float, float, float]:
    return float(K.fx), float(K.fy), float(K.cx), float(K.cy)


def warp_view(depth, normals, color, from_pose, to_pose, rays, intr, jump: float, zmin: float,
              zmax: float = np.inf, out_intr=None):
    """The maps (depth, normals, colour) raycast from `from_pose` at intrinsics `intr` (rays: its
    camera rays), seen from `to_pose`: (depth, normals, colour, valid) at `out_intr` (None: the
    same `intr`; a coarser one gives fewer pixels, each the nearest point that falls in it).
    jump: the crack pass's depth tolerance (and the largest plane correction), metres; points
    nearer than zmin or farther than zmax (the raycast's depth range) are dropped."""
    oi = intr if out_intr is None else out_intr
    h, w = oi.height, oi.width
    depth = np.ascontiguousarray(depth, np.float32)
    normals = np.ascontiguousarray(normals, np.float32)
    color = np.ascontiguousarray(color, np.float32)
    rays = np.ascontiguousarray(rays, np.float32)
    P0, P1 = np.asarray(from_pose, np.float64), np.asarray(to_pose, np.float64)
    geo = (np.ascontiguousarray(P0[:3, :3]), np.ascontiguousarray(P0[:3, 3]),
           np.ascontiguousarray(P1[:3, :3].T), np.ascontiguousarray(P1[:3, 3]), *_intr(oi))
    z = np.zeros((h, w), np.float32)
    src = np.full((h, w), -1, np.int64)
    _splat_kernel(depth, rays, *geo, float(zmin), float(zmax), z, src)
    sd = np.zeros((h, w), np.float32)
    sn = np.zeros((h, w, 3), np.float32)
    sc = np.zeros((h, w, 3), np.float32)
    _resolve_kernel(src, depth, normals, color, rays, *geo, float(jump), sd, sn, sc)
    od, on, oc = sd.copy(), sn.copy(), sc.copy()
    _crack_kernel(sd, sn, sc, np.float32(jump), CRACK_NEIGHBOURS, od, on, oc)
    return od, on, oc, od > 0


def _plane_depth_reference(nrm, q, u, v, fx, fy, cx, cy, pose, jump):
    """numpy `_plane_depth`: nrm (P, 3) world normals, q (P, 3) camera-frame points, (u, v) the
    target pixels; returns (P,) float32 depths."""
    nc = nrm.astype(np.float64) @ np.asarray(pose, np.float64)[:3, :3]
    ray = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones(len(u))], 1)
    den = (nc * ray).sum(1)
    norm = np.sqrt((ray * ray).sum(1) * (nc * nc).sum(1))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (nc * q).sum(1) / den
    good = (norm > 0) & (np.abs(den) >= 0.1 * norm) & (np.abs(t - q[:, 2]) <= jump)
    return np.where(good, t, q[:, 2]).astype(np.float32)


def warp_view_reference(depth, normals, color, from_pose, to_pose, rays, intr, jump: float,
                        zmin: float, zmax: float = np.inf, out_intr=None):
    """numpy reference of `warp_view` (the same splat, plane correction and crack pass, whole-array
    operations)."""
    # the compiled path's input types (float32 maps and rays)
    depth, normals, color, rays = (np.asarray(x, np.float32) for x in (depth, normals, color, rays))
    oi = intr if out_intr is None else out_intr
    h, w = oi.height, oi.width
    fx, fy, cx, cy = _intr(oi)
    P0, P1 = np.asarray(from_pose, np.float64), np.asarray(to_pose, np.float64)
    ok = depth > 0
    d = depth[ok].astype(np.float64)
    cam0 = rays[ok].astype(np.float64) * d[:, None]
    world = cam0 @ P0[:3, :3].T + P0[:3, 3]
    q = (world - P1[:3, 3]) @ P1[:3, :3]
    nrm, col = normals[ok], color[ok]
    keep = (q[:, 2] > zmin) & (q[:, 2] <= zmax)
    q, nrm, col = q[keep], nrm[keep], col[keep]
    u = np.floor(fx * q[:, 0] / q[:, 2] + cx + 0.5).astype(np.int64)
    v = np.floor(fy * q[:, 1] / q[:, 2] + cy + 0.5).astype(np.int64)
    inside = (u >= 0) & (v >= 0) & (u < w) & (v < h)
    u, v, q, nrm, col = u[inside], v[inside], q[inside], nrm[inside], col[inside]
    z = q[:, 2].astype(np.float32)
    # per pixel the nearest point, the first in raster order among equal depths (as the kernel)
    idx = np.flatnonzero(ok)[keep][inside]
    flat = v * w + u
    order = np.lexsort((idx, z, flat))
    first = np.ones(len(order), bool)
    first[1:] = flat[order][1:] != flat[order][:-1]
    win = order[first]
    # the pixel ray meets the winner's tangent plane (camera frame)
    zc = _plane_depth_reference(nrm[win], q[win], u[win], v[win], fx, fy, cx, cy, P1, jump)
    sz = np.zeros((h, w), np.float32)
    sn = np.zeros((h, w, 3), np.float32)
    sc = np.zeros((h, w, 3), np.float32)
    sz[v[win], u[win]] = zc
    sn[v[win], u[win]] = nrm[win]
    sc[v[win], u[win]] = col[win]
    od, on, oc = fill_cracks_reference(sz, sn, sc, jump)
    return od, on, oc, od > 0


def fill_cracks_reference(d, n, c, jump: float, need: int = CRACK_NEIGHBOURS):
    """numpy reference of the crack pass (see the module docstring); need >= 1."""
    if need < 1:
        raise ValueError(f"fill_cracks_reference: need must be >= 1, got {need}")
    h, w = d.shape
    INF = np.float32(np.inf)
    own = np.where(d > 0, d, INF)
    pad = np.pad(d, 1)
    cnt = np.zeros((h, w), np.int64)
    lo = np.full((h, w), INF, np.float32)
    hi = np.zeros((h, w), np.float32)
    arg = np.full((h, w, 2), -1, np.int64)
    yy, xx = np.mgrid[0:h, 0:w]
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy == 0 and dx == 0:
                continue
            z = pad[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
            inb = (yy + dy >= 0) & (yy + dy < h) & (xx + dx >= 0) & (xx + dx < w)
            front = inb & (z > 0) & (z < own - np.float32(jump))
            cnt += front
            better = front & (z < lo)
            lo = np.where(better, z, lo)
            arg[better] = np.stack([yy + dy, xx + dx], -1)[better]
            hi = np.where(front & (z > hi), z, hi)
    fill = (cnt >= need) & (hi - lo < np.float32(jump))
    od, on, oc = d.copy(), n.copy(), c.copy()
    sy, sx = arg[fill, 0], arg[fill, 1]
    od[fill] = d[sy, sx]
    on[fill] = n[sy, sx]
    oc[fill] = c[sy, sx]
    return od, on, oc


@njit(cache=True, nogil=True, parallel=True)
def _shrink_kernel(depth, normals, color, rays, R1t, f, fx, fy, cx, cy, jump, out_d, out_n, out_c):
    """Per target pixel the nearest point of its f x f block, its depth on that point's tangent
    plane (`_plane_depth`, as _resolve_kernel)."""
    h, w = out_d.shape
    hs, ws = depth.shape
    for v in prange(h):
        for u in range(w):
            best = np.float32(np.inf)
            y, x = -1, -1
            for yy in range(v * f, min(v * f + f, hs)):
                for xx in range(u * f, min(u * f + f, ws)):
                    z = depth[yy, xx]
                    if z > 0 and z < best:
                        best, y, x = z, yy, xx
            if y < 0:
                continue
            d = np.float64(best)
            z = _plane_depth(rays[y, x, 0] * d, rays[y, x, 1] * d, d, normals[y, x, 0], normals[y, x, 1],
                             normals[y, x, 2], R1t, u, v, fx, fy, cx, cy, jump)
            out_d[v, u] = np.float32(z)
            for c in range(3):
                out_n[v, u, c] = normals[y, x, c]
                out_c[v, u, c] = color[y, x, c]


def shrink_view(depth, normals, color, pose, rays, factor: int, out_intr, jump: float):
    """Maps (depth, normals (world), colour) at some intrinsics (rays: its camera rays, z = 1),
    seen from `pose`, at the intrinsics `out_intr` that are `factor` times coarser (pixel (u, v)
    covering the source's block [f v, f v + f) x [f u, f u + f)): each target pixel the nearest
    point of its block, its depth on the point's tangent plane (the point's own without a
    normal, at a grazing ray, or beyond `jump`). What `warp_view` gives when the poses are the
    same and the output is coarser by an integer factor, for a block's cost instead of a splat's.
    Returns (depth, normals, colour, valid)."""
    h, w = out_intr.height, out_intr.width
    f = int(factor)
    if f < 1:
        raise ValueError(f"shrink_view: factor must be a positive integer, got {factor}")
    od = np.zeros((h, w), np.float32)
    on = np.zeros((h, w, 3), np.float32)
    oc = np.zeros((h, w, 3), np.float32)
    R1t = np.ascontiguousarray(np.asarray(pose, np.float64)[:3, :3].T)
    _shrink_kernel(np.ascontiguousarray(depth, np.float32), np.ascontiguousarray(normals, np.float32),
                   np.ascontiguousarray(color, np.float32), np.ascontiguousarray(rays, np.float32), R1t, f,
                   *_intr(out_intr), float(jump), od, on, oc)
    return od, on, oc, od > 0


def shrink_view_reference(depth, normals, color, pose, rays, factor: int, out_intr, jump: float):
    """numpy reference of `shrink_view` (the nearest of each block first in raster order among
    equal depths, as the kernel)."""
    depth, normals, color, rays = (np.asarray(x, np.float32) for x in (depth, normals, color, rays))
    h, w = out_intr.height, out_intr.width
    f = int(factor)
    hs, ws = depth.shape
    fx, fy, cx, cy = _intr(out_intr)
    pad_d = np.full((h * f, w * f), np.inf, np.float32)
    d = np.where(depth > 0, depth, np.inf)[: h * f, : w * f]
    pad_d[: d.shape[0], : d.shape[1]] = d
    blocks = pad_d.reshape(h, f, w, f).transpose(0, 2, 1, 3).reshape(h, w, f * f)
    k = np.argmin(blocks, axis=2)  # the first of equal minima, raster order within the block
    best = np.take_along_axis(blocks, k[..., None], 2)[..., 0]
    ok = np.isfinite(best)
    vv, uu = np.nonzero(ok)
    y = vv * f + k[ok] // f
    x = uu * f + k[ok] % f
    dd = best[ok].astype(np.float64)
    q = rays[y, x].astype(np.float64) * dd[:, None]
    nrm = normals[y, x]
    od = np.zeros((h, w), np.float32)
    on = np.zeros((h, w, 3), np.float32)
    oc = np.zeros((h, w, 3), np.float32)
    od[vv, uu] = _plane_depth_reference(nrm, q, uu, vv, fx, fy, cx, cy, pose, jump)
    on[vv, uu] = nrm
    oc[vv, uu] = color[y, x]
    return od, on, oc, od > 0
