"""The last sampler result carried to a new camera pose: the two-rate frame loop's fast path.

A transfer vector belongs to a surface point, not to a pixel: for a static scene it is the same
whichever camera sees the point. So on a frame where the sampler does not run (app.pipeline's
schedule), the samples are selected at the current pose exactly as the sampler would select them,
and each takes the transfer of the nearest sample of the previous result on the same kind of surface
(real or virtual) with a similar normal. A sample with no such neighbour within `max_distance`
(surface the previous frame did not see) is unknown: left out of the grid and the dense set, so the
renderer fills it from its neighbours. The reference is the sampler itself run at the current pose
(tests/core/transfer/test_reproject.py compares the two).
"""

from __future__ import annotations

import numpy as np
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

