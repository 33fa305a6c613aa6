"""Step 1 of the radiance-transfer sampler: adaptive image-space sample selection.

Functions on (H, W) image buffers (float32 metres, bool masks) and (M, 2) int32 pixel lists (x, y).
A regular grid every n-th pixel (cell centres as docs/INTERFACES.md: pixel (y, x) =
(min(gy*n + n//2, H-1), min(gx*n + n//2, W-1))) plus, when the method is adaptive, dense pixels
where light interaction between real and virtual is expected:
- non-occluded virtual pixels near depth or normal discontinuities of the virtual buffers
  (silhouettes included), dilated;
- real pixels whose surface points are hit by visibility rays that start on virtual objects: the
  ray segments of coarse virtual samples are projected into the image, a segment point that reaches
  the real depth there (within reach of its origin) marks the pixel, and the marks are dilated.
Nothing dense when no virtual pixel is in view.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from core import masks
from core.frames import Intrinsics, check_shape
from core.tolerances import TOL

#: virtual depth discontinuity: neighbour depth differs by more than this fraction of the depth
#: (1 % of 1.5 m = 1.5 cm: well above float32 rasterised-depth noise on a smooth surface).
DEPTH_EDGE_REL = 0.01
#: virtual normal discontinuity: neighbour normals with cosine below this (about 25 degrees).
NORMAL_EDGE_COS = 0.9
#: spacing of the coarse virtual samples whose ray segments are projected, pixels (cost bound).
SEGMENT_SPACING = 8
#: points per projected ray segment (at t = L * j / SEGMENT_POINTS, j = 1..SEGMENT_POINTS).
SEGMENT_POINTS = 4
#: a segment point "reaches" the real surface when its camera depth is at least the real depth
#: minus this, metres (the real surface lies on or in front of the point).
SEGMENT_DEPTH_TOL = 0.01


def grid_pixels(height: int, width: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Grid-cell centre pixels. Returns ys (Hg,) int32 and xs (Wg,) int32 with
    Hg = ceil(H / n), Wg = ceil(W / n), ys[gy] = min(gy*n + n//2, H-1)."""
    hg = -(-height // n)
    wg = -(-width // n)
    ys = np.minimum(np.arange(hg) * n + n // 2, height - 1).astype(np.int32)
    xs = np.minimum(np.arange(wg) * n + n // 2, width - 1).astype(np.int32)
    return ys, xs


def virtual_edge_mask(depth: np.ndarray, normals: np.ndarray, mask: np.ndarray, dilate: int) -> np.ndarray:
    """Non-occluded virtual pixels near depth or normal discontinuities of the virtual buffers.

    depth : (H, W) float32 metres (0 = no virtual); normals : (H, W, 3) float32 world;
    mask : (H, W) bool virtual visible; dilate : pixels. Returns (H, W) bool (inside `mask`).
    A mask boundary (virtual next to non-virtual) counts as a depth discontinuity.

    Computed on the bounding box of the virtual pixels grown by one pixel (exact: every edge pair
    has a virtual pixel, so all edges lie in that box, and the result is restricted to `mask`)."""
    m = mask & (depth > 0) & np.isfinite(depth)
    rows = np.flatnonzero(m.any(axis=1))
    if len(rows) == 0:
        return np.zeros_like(m)
    cols = np.flatnonzero(m.any(axis=0))
    h, w = m.shape
    y0, y1 = max(rows[0] - 1, 0), min(rows[-1] + 2, h)
    x0, x1 = max(cols[0] - 1, 0), min(cols[-1] + 2, w)
    out = np.zeros_like(m)
    out[y0:y1, x0:x1] = _edge_mask_full(depth[y0:y1, x0:x1], normals[y0:y1, x0:x1], m[y0:y1, x0:x1], dilate)
    return out


def _edge_mask_full(depth: np.ndarray, normals: np.ndarray, m: np.ndarray, dilate: int) -> np.ndarray:
    """`virtual_edge_mask` on the whole given window; m : the valid virtual pixels."""
    d = np.where(m, depth, 0.0).astype(np.float32)
    n = np.where(m[..., None], np.nan_to_num(normals), 0.0).astype(np.float32)
    edge = np.zeros_like(m)
    for axis in (0, 1):
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[axis] = slice(1, None)
        b[axis] = slice(None, -1)
        a, b = tuple(a), tuple(b)
        both = m[a] & m[b]
        dz = np.abs(d[a] - d[b]) > DEPTH_EDGE_REL * np.maximum(d[a], d[b])
        nc = (n[a] * n[b]).sum(-1) < NORMAL_EDGE_COS
        e = (both & (dz | nc)) | (m[a] != m[b])
        edge[a] |= e
        edge[b] |= e
    return masks.dilate(edge, dilate) & m


def real_hit_mask(
    origins: np.ndarray,
    origin_normals: np.ndarray,
    dirs: np.ndarray,
    max_length: float,
    intr: Intrinsics,
    world_from_camera: np.ndarray,
    real_depth: np.ndarray,
    real_points: np.ndarray,
    dilate: int,
) -> np.ndarray:
    """Real pixels hit by visibility rays starting at virtual sample points.

    origins, origin_normals : (V, 3) float32 world (virtual surface points and normals);
    dirs : (N, 3) float32 unit world directions (only n·ω > 0 are used); max_length : metres;
    real_depth : (H, W) float32 camera z (0 = none); real_points : (H, W, 3) float32 world;
    dilate : pixels. Returns (H, W) bool."""
    h, w = real_depth.shape
    out = np.zeros((h, w), bool)
    if len(origins) == 0:
        return out
    cos = origin_normals @ dirs.T  # (V, N)
    vi, ki = np.nonzero(cos > 0)
    if len(vi) == 0:
        return out
    ts = (np.arange(1, SEGMENT_POINTS + 1, dtype=np.float32) / SEGMENT_POINTS) * np.float32(max_length)
    o = origins[vi]  # (P, 3)
    pts = o[:, None, :] + ts[None, :, None] * dirs[ki][:, None, :]  # (P, S, 3)
    pts = pts.reshape(-1, 3)
    org = np.repeat(o, len(ts), axis=0)
    T = np.linalg.inv(np.asarray(world_from_camera, np.float64)).astype(np.float32)
    pc = pts @ T[:3, :3].T + T[:3, 3]
    z = pc[:, 2]
    ok = z > TOL.depth_min_valid
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.rint(intr.fx * pc[:, 0] / z + intr.cx)
        v = np.rint(intr.fy * pc[:, 1] / z + intr.cy)
    ok &= (u >= 0) & (u < w) & (v >= 0) & (v < h)
    u = u[ok].astype(np.int64)
    v = v[ok].astype(np.int64)
    z = z[ok]
    org = org[ok]
    dr = real_depth[v, u]
    hit = (dr > 0) & (z >= dr - SEGMENT_DEPTH_TOL)
    rp = real_points[v, u]
    hit &= ((rp - org) ** 2).sum(-1) <= np.float32(max_length * max_length)
    out[v[hit], u[hit]] = True
    return masks.dilate(out, dilate)


@dataclass
class Samples:
    """The selected samples of one frame.

    pixels : (M, 2) int32 (x, y); is_virtual : (M,) bool; points, normals : (M, 3) float32 world
    (normals unit); depth : (M,) float32 camera z metres; index_image : (H, W) int32 sample index
    of each sampled pixel (-1 = none); grid_index : (Hg, Wg) int32 sample index of each grid cell
    (-1 = no valid surface); dense_index : (D,) int32 sample index of each dense pixel;
    dense_mask : (H, W) bool; spacing : n.
    """

    pixels: np.ndarray
    is_virtual: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    depth: np.ndarray
    index_image: np.ndarray
    grid_index: np.ndarray
    dense_index: np.ndarray
    dense_mask: np.ndarray
    spacing: int

    def __len__(self) -> int:
        return len(self.pixels)


def surface_at(intr: Intrinsics, world_from_camera: np.ndarray, real, virtual, flat: np.ndarray):
    """Visible surface at flat pixel indices: virtual where `virtual.mask`, else real.

    real : RaycastMaps-like (depth, points, normals, valid); virtual : VirtualBuffers-like (depth,
    normals, mask) or None; flat : (P,) int64 indices y*W + x. Returns (points (P,3) f32 world,
    normals (P,3) f32 unit, depth (P,) f32 camera z, is_virtual (P,) bool, valid (P,) bool).
    Invalid: no surface, non-finite point or depth, normal shorter than TOL.unit_norm_min."""
    h, w = intr.height, intr.width
    rd = np.asarray(real.depth, np.float32)
    check_shape("real.depth", rd, (h, w))
    rd = rd.reshape(-1)[flat]
    pts = np.asarray(real.points, np.float32).reshape(-1, 3)[flat]
    nrm = np.asarray(real.normals, np.float32).reshape(-1, 3)[flat]
    ok = np.asarray(real.valid, bool).reshape(-1)[flat] & (rd > 0)
    dep = rd.copy()
    isv = np.zeros(len(flat), bool)
    if virtual is not None:
        vd = np.asarray(virtual.depth, np.float32).reshape(-1)[flat]
        isv = np.asarray(virtual.mask, bool).reshape(-1)[flat] & (vd > 0)
    if isv.any():
        T = np.asarray(world_from_camera, np.float64).astype(np.float32)
        ys, xs = np.divmod(flat[isv], w)
        z = vd[isv]
        pc = np.stack([(xs - intr.cx) / intr.fx * z, (ys - intr.cy) / intr.fy * z, z], axis=1).astype(np.float32)
        pts[isv] = pc @ T[:3, :3].T + T[:3, 3]
        nrm[isv] = np.asarray(virtual.normals, np.float32).reshape(-1, 3)[flat[isv]]
        dep[isv] = z
    valid = (ok | isv) & np.isfinite(pts).all(-1) & np.isfinite(nrm).all(-1) & np.isfinite(dep) & (dep > 0)
    nrm = np.where(valid[:, None], nrm, 0.0)
    nn = np.sqrt((nrm * nrm).sum(-1))
    valid &= nn > TOL.unit_norm_min
    nrm = np.where(valid[:, None], nrm / np.maximum(nn, TOL.unit_norm_min)[:, None], 0.0).astype(np.float32)
    pts = np.where(valid[:, None], pts, 0.0).astype(np.float32)
    dep = np.where(valid, dep, 0.0).astype(np.float32)
    return pts, nrm, dep, isv & valid, valid


def select_samples(
    spacing: int,
    adaptive: bool,
    dense_dilate: int,
    intr: Intrinsics,
    world_from_camera: np.ndarray,
    real,
    virtual,
    dirs: np.ndarray,
    max_length: float,
) -> Samples:
    """Step 1: regular grid every `spacing` pixels + (adaptive) dense pixels; see module docstring.
    dirs : (N, 3) float32 world directions for the projected ray segments."""
    h, w = intr.height, intr.width
    ys, xs = grid_pixels(h, w, spacing)
    sel = np.zeros((h, w), bool)
    sel[np.ix_(ys, xs)] = True
    dense = np.zeros((h, w), bool)
    vmask = None
    if virtual is not None:
        vmask = np.asarray(virtual.mask, bool) & (np.asarray(virtual.depth) > 0)
    if adaptive and vmask is not None and vmask.any():
        vdep = np.asarray(virtual.depth, np.float32)
        dense |= virtual_edge_mask(vdep, np.asarray(virtual.normals, np.float32), vmask, dense_dilate)
        # coarse virtual samples for the ray segments
        cs = max(spacing, SEGMENT_SPACING)
        cy, cx = grid_pixels(h, w, cs)
        coarse = np.zeros((h, w), bool)
        coarse[np.ix_(cy, cx)] = True
        cflat = np.flatnonzero((coarse & vmask).reshape(-1))
        cp, cn, cd, cv, cok = surface_at(intr, world_from_camera, real, virtual, cflat)
        cp, cn, cd = cp[cok & cv], cn[cok & cv], cd[cok & cv]
        rvalid = np.asarray(real.valid, bool) & ~vmask
        real_only_depth = np.where(rvalid, np.asarray(real.depth, np.float32), 0.0).astype(np.float32)
        rpts = np.asarray(real.points, np.float32)
        cand = real_hit_mask(cp, cn, dirs, max_length, intr, world_from_camera, real_only_depth, rpts,
                             dense_dilate + cs // 2) & rvalid
        if cand.any() and len(cp):
            # the dilation can reach far along grazing surfaces: keep real pixels within ray reach
            # of a coarse virtual sample (+ half the coarse sample spacing in world units)
            cyx = np.nonzero(cand)
            slack = 0.5 * cs * float(cd.max()) / min(intr.fx, intr.fy)
            q = rpts[cyx]
            fin = np.isfinite(q).all(-1)
            dist = np.full(len(q), np.inf)
            dist[fin], _ = cKDTree(cp).query(q[fin], distance_upper_bound=max_length + slack)
            keep = np.isfinite(dist)
            cand[:] = False
            cand[cyx[0][keep], cyx[1][keep]] = True
        else:
            cand[:] = False
        dense |= cand
    cflat = np.flatnonzero((sel | dense).reshape(-1))
    pts, nrm, dep, isv, valid = surface_at(intr, world_from_camera, real, virtual, cflat)
    flat = cflat[valid]
    index_image = np.full(h * w, -1, np.int32)
    index_image[flat] = np.arange(len(flat), dtype=np.int32)
    index_image = index_image.reshape(h, w)
    dense &= index_image >= 0
    py, px = np.divmod(flat, w)
    pixels = np.stack([px, py], axis=1).astype(np.int32)
    grid_index = index_image[np.ix_(ys, xs)]
    dflat = np.flatnonzero(dense.reshape(-1))
    dense_index = index_image.reshape(-1)[dflat]
    return Samples(
        pixels=pixels,
        is_virtual=isv[valid],
        points=pts[valid],
        normals=nrm[valid],
        depth=dep[valid],
        index_image=index_image,
        grid_index=grid_index,
        dense_index=dense_index.astype(np.int32),
        dense_mask=dense,
        spacing=spacing,
    )
