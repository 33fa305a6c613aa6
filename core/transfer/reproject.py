"""The last sampler result carried to a new camera pose: the two-rate frame loop's fast path.

A transfer vector belongs to a surface point, not to a pixel: for a static scene it is the same
whichever camera sees the point. So on a frame where the sampler does not run (app.pipeline's
schedule), the samples are selected at the current pose exactly as the sampler would select them,
and each takes the transfer of the nearest sample of the previous result on the same kind of surface
(real or virtual) with a similar normal. A sample with no such neighbour within `max_distance`
(surface the previous frame did not see) is unknown: left out of the grid and the dense set, so the
renderer fills it from its neighbours. The reference is the sampler itself run at the current pose
(tests/core/transfer/test_reproject.py compares the two).

The neighbour search: `nearest_transfer`, a KD-tree per kind, is the reference;
`nearest_transfer_projected`, which the sampler uses, searches the current image's bins instead,
with a bound that makes its answer the reference's (tested). For 24k samples at 640x480 on the
project's 2-core machine: 20 ms for the KD-tree, 9 ms binned.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

#: a reused neighbour's normal must agree with the sample's (cosine): keeps the two sides of an edge apart
MIN_NORMAL_COS = 0.8
#: neighbours considered per sample, nearest first (the raycast normals are noisy on a young model)
NEIGHBOURS = 4


def _index(previous) -> dict:
    """Per kind (False: real, True: virtual): (rows of `previous`, their normals, a cKDTree of their
    points). Built once per `previous` and kept on it: the sampler's last result serves every
    frame until the sampler runs again."""
    index = getattr(previous, "_reuse_index", None)
    if index is None:
        index = {}
        kinds = np.asarray(previous.is_virtual, bool)
        for kind in (False, True):
            theirs = np.flatnonzero(kinds == kind)
            if len(theirs):
                index[kind] = (theirs, np.asarray(previous.normals, np.float32)[theirs],
                               cKDTree(np.asarray(previous.points, np.float32)[theirs]))
        previous._reuse_index = index
    return index


def nearest_transfer(points: np.ndarray, normals: np.ndarray, is_virtual: np.ndarray, previous,
                     max_distance: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each sample (points, normals (M, 3) world, is_virtual (M,)), the transfer of the nearest
    sample of `previous` (a TransferResult) of the same kind within `max_distance` metres whose normal
    agrees (cosine >= MIN_NORMAL_COS; the nearest of NEIGHBOURS that does). Returns T_real, T_full (M, 16) float32 and known (M,) bool
    (False: no such neighbour; its rows are zero)."""
    m = len(points)
    T_real = np.zeros((m, 16), np.float32)
    T_full = np.zeros((m, 16), np.float32)
    known = np.zeros(m, bool)
    index = _index(previous)
    for kind in (False, True):
        mine = np.flatnonzero(is_virtual == kind)
        if len(mine) == 0 or kind not in index:
            continue
        theirs, nrm, tree = index[kind]
        # the nearest neighbour first; the NEIGHBOURS nearest only where its normal disagrees
        dist, j = tree.query(points[mine], k=1, distance_upper_bound=max_distance)
        jj = np.minimum(j, len(theirs) - 1)
        found = np.isfinite(dist) & ((nrm[jj] * normals[mine]).sum(-1) >= MIN_NORMAL_COS)
        pick = jj.copy()
        retry = np.flatnonzero(np.isfinite(dist) & ~found)
        k = min(NEIGHBOURS, len(theirs))
        if len(retry) and k > 1:
            d4, j4 = tree.query(points[mine[retry]], k=k, distance_upper_bound=max_distance)
            j4 = np.minimum(j4, len(theirs) - 1)
            ok = np.isfinite(d4) & ((nrm[j4] * normals[mine[retry]][:, None, :]).sum(-1) >= MIN_NORMAL_COS)
            first = np.argmax(ok, axis=1)  # the nearest acceptable one (query returns them sorted)
            got = ok[np.arange(len(retry)), first]
            pick[retry[got]] = j4[np.arange(len(retry)), first][got]
            found[retry[got]] = True
        src = theirs[pick[found]]
        T_real[mine[found]] = np.asarray(previous.T_real, np.float32)[src]
        T_full[mine[found]] = np.asarray(previous.T_full, np.float32)[src]
        known[mine[found]] = True
    return T_real, T_full, known



# ---------------------------------------------------------------- the projected fast path
#: bin size (pixels) of the current image's grid that the previous samples are sorted into
BIN_PX = 3
#: the bin grid reaches this far past the image border (pixels); previous samples projected
#: farther out, or behind the camera, are not binned (their bound is below)
BIN_MARGIN_PX = 64


@njit(cache=True, nogil=True)
def _projected_kernel(qp, qn, qkind, qbin, qrad, pp, pn, order, starts, nbx, nby, nb, C, reach,
                      f_max, f_min, bin_px, drop_bound, cos_min, k, pick, uncertain):
    """For each query the nearest of its kind's k nearest previous samples (within `reach`)
    whose normal agrees, searched ring by ring of bins around the query's bin until no unseen
    sample can change that answer (`_needed`). Unseen samples in bins beyond
    ring r are more than D = r * bin_px pixels away in the image, so their rays are more than
    D cos^2(t) / f_max radians from the query's (t: the largest angle to the optical axis within
    D of the query's pixel, whose normalised radius is qrad; a camera ray turns by at most
    f_max / cos^2(t) pixels per radian), and they lie at least |P - C| sin(that) from it.
    drop_bound(i): the bound for the samples not binned (-1: there are none); a query that needs
    more than that is marked uncertain (the caller asks the reference). pp, pn: the previous
    samples in bin order (sample `order[j]` is at row j), bin b's rows starts[b]:starts[b + 1]."""
    m = len(qp)
    bd = np.empty(k, np.float64)
    bj = np.empty(k, np.int64)
    bok = np.empty(k, np.bool_)
    r2 = reach * reach
    for i in range(m):
        pick[i] = -1
        uncertain[i] = False
        for t in range(k):
            bd[t] = np.inf
            bj[t] = -1
        nf = 0
        base = nb if qkind[i] else 0
        bx = qbin[i, 0]
        by = qbin[i, 1]
        px, py, pz = np.float64(qp[i, 0]), np.float64(qp[i, 1]), np.float64(qp[i, 2])
        dc = math.sqrt((px - C[0]) ** 2 + (py - C[1]) ** 2 + (pz - C[2]) ** 2)
        rmax = max(max(bx, nbx - 1 - bx), max(by, nby - 1 - by))
        for r in range(rmax + 1):
            for yy in range(by - r, by + r + 1):
                if yy < 0 or yy >= nby:
                    continue
                # the ring's top and bottom rows whole, the rows between at their two ends
                step = 1 if yy == by - r or yy == by + r else 2 * r
                xx = bx - r
                while xx <= bx + r:
                    if 0 <= xx < nbx:
                        b = base + yy * nbx + xx
                        for j in range(starts[b], starts[b + 1]):
                            dx = np.float64(pp[j, 0]) - px
                            dy = np.float64(pp[j, 1]) - py
                            dz = np.float64(pp[j, 2]) - pz
                            d = dx * dx + dy * dy + dz * dz
                            if d < r2 and (nf < k or d < bd[k - 1]):
                                t = min(nf, k - 1)
                                while t > 0 and bd[t - 1] > d:
                                    bd[t] = bd[t - 1]
                                    bj[t] = bj[t - 1]
                                    bok[t] = bok[t - 1]
                                    t -= 1
                                bd[t] = d
                                bj[t] = j
                                bok[t] = qn[i, 0] * pn[j, 0] + qn[i, 1] * pn[j, 1] + qn[i, 2] * pn[j, 2] >= cos_min
                                nf = min(nf + 1, k)
                    xx += step
            dpx = r * bin_px
            tan_t = qrad[i] + dpx / f_min
            a = dpx / (f_max * (1.0 + tan_t * tan_t))
            lb = dc * math.sin(a) if a < 0.5 * math.pi else dc
            if lb * lb >= _needed(bd, bok, nf, k, r2):
                break
        need = _needed(bd, bok, nf, k, r2)
        if drop_bound[i] >= 0.0 and drop_bound[i] * drop_bound[i] < need:
            uncertain[i] = True
            continue
        for t in range(nf):
            if bok[t]:
                pick[i] = order[bj[t]]
                break


@njit(cache=True, nogil=True, inline="always")
def _needed(bd, bok, nf, k, r2):
    """The squared distance within which nothing may remain unseen for the answer to be final:
    that of the nearest found sample whose normal agrees (the ones before it are then the
    nearest, and it is the answer), else that of the k-th found (the k nearest all disagree:
    unknown), else the reach (fewer than k found)."""
    for t in range(nf):
        if bok[t]:
            return bd[t]
    return bd[k - 1] if nf == k else r2


@njit(cache=True, nogil=True)
def _bin_samples(pp, pkind, R, C, fx, fy, cx, cy, margin, bin_px, nbx, nby, nb, order, starts):
    """Counting sort of the previous samples by their bin in this view (kind-major: real bins
    0..nb-1, virtual nb..2nb-1; not binned: key 2nb, last). Fills order (sample of each sorted
    row) and starts (2nb + 2: bin b's rows starts[b]:starts[b + 1]); returns how many were not
    binned."""
    n = len(pp)
    key = np.empty(n, np.int64)
    dropped = 0
    for j in range(n):
        x = np.float64(pp[j, 0]) - C[0]
        y = np.float64(pp[j, 1]) - C[1]
        z = np.float64(pp[j, 2]) - C[2]
        zc = R[0, 2] * x + R[1, 2] * y + R[2, 2] * z
        kk = 2 * nb
        if zc > 0.0:
            u = fx * (R[0, 0] * x + R[1, 0] * y + R[2, 0] * z) / zc + cx
            v = fy * (R[0, 1] * x + R[1, 1] * y + R[2, 1] * z) / zc + cy
            fu = math.floor((u + margin) / bin_px)
            fv = math.floor((v + margin) / bin_px)
            if 0 <= fu < nbx and 0 <= fv < nby:
                kk = (nb if pkind[j] else 0) + int(fv) * nbx + int(fu)
        if kk == 2 * nb:
            dropped += 1
        key[j] = kk
        starts[kk + 1] += 1
    for b in range(2 * nb + 1):
        starts[b + 1] += starts[b]
    fill = starts[:-1].copy()
    for j in range(n):
        order[fill[key[j]]] = j
        fill[key[j]] += 1
    return dropped


def nearest_transfer_projected(points: np.ndarray, normals: np.ndarray, is_virtual: np.ndarray,
                               pixels: np.ndarray, previous, max_distance: float, intr,
                               world_from_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`nearest_transfer`'s answer, found through the current image instead of a KD-tree: the
    previous samples are projected into this view and sorted into BIN_PX bins, and each sample
    (its pixel (M, 2) int (x, y) in this view) searches the bins around its own, ring by ring,
    until nothing unseen can be nearer (a bound from the angle between camera rays; exact, not
    an approximation). Samples whose answer could lie among the previous samples that were not
    binned (behind the camera, far outside the image) are answered by `nearest_transfer`."""
    m = len(points)
    T_real = np.zeros((m, 16), np.float32)
    T_full = np.zeros((m, 16), np.float32)
    known = np.zeros(m, bool)
    if m == 0 or len(previous.points) == 0:
        return T_real, T_full, known
    W, H = intr.width, intr.height
    B, M = BIN_PX, BIN_MARGIN_PX
    nbx, nby = -(-(W + 2 * M) // B), -(-(H + 2 * M) // B)
    nb = nbx * nby
    T = np.asarray(world_from_camera, np.float64)
    R, C = np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3])
    pp = np.ascontiguousarray(previous.points, np.float32)
    order = np.empty(len(pp), np.int64)
    starts = np.zeros(2 * nb + 2, np.int64)
    dropped = _bin_samples(pp, np.asarray(previous.is_virtual, np.bool_), R, C, intr.fx, intr.fy, intr.cx,
                           intr.cy, M, B, nbx, nby, nb, order, starts)
    q = np.ascontiguousarray(points, np.float32)
    px = np.asarray(pixels)
    qbin = np.stack([(px[:, 0] + M) // B, (px[:, 1] + M) // B], axis=1).astype(np.int64)
    qrad = np.hypot((px[:, 0] - intr.cx) / intr.fx, (px[:, 1] - intr.cy) / intr.fy)
    if dropped == 0:
        drop_bound = np.full(m, -1.0)
    else:
        # not binned: behind the camera (at least the query's depth away) or projected outside
        # the bin grid (farther in the image than the grid's edge is from the query's pixel,
        # at the least rate of angle per pixel over the grid: cos^2 at its corners / f)
        xs = (np.array([-M, W + M], np.float64) - intr.cx) / intr.fx
        ys = (np.array([-M, H + M], np.float64) - intr.cy) / intr.fy
        rate = 1.0 / (1.0 + (xs[:, None] ** 2 + ys[None, :] ** 2).max()) / max(intr.fx, intr.fy)
        qz = (q.astype(np.float64) - C) @ R[:, 2]
        dc = np.linalg.norm(q.astype(np.float64) - C, axis=1)
        edge = np.minimum(np.minimum(px[:, 0] + M, W + M - 1 - px[:, 0]),
                          np.minimum(px[:, 1] + M, H + M - 1 - px[:, 1])).astype(np.float64)
        drop_bound = np.minimum(qz, dc * np.sin(np.minimum(edge * rate, 0.5 * np.pi)))
    pick = np.empty(m, np.int64)
    uncertain = np.empty(m, bool)
    _projected_kernel(q, np.ascontiguousarray(normals, np.float32), np.asarray(is_virtual, bool), qbin,
                      qrad, pp[order], np.asarray(previous.normals, np.float32)[order], order, starts, nbx, nby,
                      nb, C, float(max_distance), float(max(intr.fx, intr.fy)), float(min(intr.fx, intr.fy)),
                      B, drop_bound, MIN_NORMAL_COS, NEIGHBOURS, pick, uncertain)
    got = pick >= 0
    T_real[got] = np.asarray(previous.T_real, np.float32)[pick[got]]
    T_full[got] = np.asarray(previous.T_full, np.float32)[pick[got]]
    known[got] = True
    if uncertain.any():
        u_ = np.flatnonzero(uncertain)
        r_, f_, k_ = nearest_transfer(q[u_], np.asarray(normals)[u_], np.asarray(is_virtual)[u_], previous,
                                      max_distance)
        T_real[u_], T_full[u_], known[u_] = r_, f_, k_
    return T_real, T_full, known
