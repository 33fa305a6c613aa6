"""Albedo clusters: a persistent set of cluster centres in chromaticity space, updated online.

Chromaticity (r, g) = (R, G) / (R + G + B) of linear RGB is invariant to shading and to a global
camera gain, so one albedo lit from different directions keeps one chromaticity (under light of one
colour) and the cluster identities stay consistent from frame to frame and over world space without
any geometry: a surface seen again maps to the same centre. The key colour is the TSDF's fused
colour when the caller gives it (`cluster_hint`, consistent in world space), else the observed
colour. Intensity is deliberately not a key: it is where shading lives, and splitting one albedo by
its shading would hand the light's directional signal to per-cluster albedos.

Functions and the class work on (M, 3) float64/float32 linear RGB rows that passed the estimator's
filters (finite, not black).
"""

from __future__ import annotations

import numpy as np

#: histogram bins per chromaticity unit per radius when seeding a new centre (bin = radius).
_SEED_BIN = 1.0


def chromaticity(rgb: np.ndarray) -> np.ndarray:
    """(M, 3) linear RGB (>= 0) -> (M, 2) float64 chromaticity (r, g); rows with a zero sum -> 1/3."""
    c = np.maximum(np.asarray(rgb, dtype=np.float64), 0.0)
    s = c.sum(axis=1)
    ok = s > 0
    out = np.full((len(c), 2), 1.0 / 3.0)
    out[ok] = c[ok, :2] / s[ok, None]
    return out


class AlbedoClusters:
    """Persistent chromaticity centres (at most `max_clusters`), created from unexplained samples
    and moved slowly by a capped running mean.

    radius : chromaticity distance within which a sample belongs to a centre (also the minimum
        spacing of centres); samples up to `assign_factor * radius` from the nearest centre are
        assigned to it, farther ones are "unclustered" (label -1) and seed new centres.
    min_fraction : a new centre needs this fraction of the frame's samples (and `min_count`).
    """

    def __init__(
        self,
        max_clusters: int,
        radius: float = 0.05,
        min_fraction: float = 0.03,
        min_count: int = 64,
        assign_factor: float = 2.0,
        count_cap: float = 1e6,
    ):
        if max_clusters < 1:
            raise ValueError(f"max_clusters must be >= 1, got {max_clusters}")
        self.max_clusters = int(max_clusters)
        self.radius = float(radius)
        self.min_fraction = float(min_fraction)
        self.min_count = int(min_count)
        self.assign_factor = float(assign_factor)
        self.count_cap = float(count_cap)
        self.centres = np.zeros((self.max_clusters, 2))
        self.counts = np.zeros(self.max_clusters)
        self.n = 0

    def reset(self) -> None:
        self.centres[:] = 0
        self.counts[:] = 0
        self.n = 0

    def _nearest(self, ch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d2 = ((ch[:, None, :] - self.centres[None, : self.n, :]) ** 2).sum(-1)
        k = np.argmin(d2, axis=1)
        return k, np.sqrt(d2[np.arange(len(ch)), k])

    def assign(self, rgb: np.ndarray, update: bool = True) -> np.ndarray:
        """(M, 3) key colours -> (M,) int labels in [0, n) or -1 (unclustered). With update=True,
        centres are created from unexplained samples and moved by the running mean."""
        m = len(rgb)
        if m == 0:
            return np.zeros(0, dtype=np.int64)
        if self.max_clusters == 1:
            if update and self.n == 0:
                self.n = 1
            self.counts[0] = min(self.count_cap, self.counts[0] + m) if update else self.counts[0]
            return np.zeros(m, dtype=np.int64)
        ch = chromaticity(rgb)
        labels = np.full(m, -1, dtype=np.int64)
        if self.n:
            k, d = self._nearest(ch)
            near = d <= self.assign_factor * self.radius
            labels[near] = k[near]
        if update:
            need = max(self.min_count, int(np.ceil(self.min_fraction * m)))
            if self.n == 0:
                need = min(need, m)  # the first centre: whatever the frame has
            for _ in range(self.max_clusters):
                if self.n >= self.max_clusters:
                    break
                if self.n:
                    free = self._nearest(ch)[1] > self.radius
                else:
                    free = np.ones(m, dtype=bool)
                if free.sum() < need:
                    break
                c = self._seed(ch[free], need)
                if c is None:
                    break
                self.centres[self.n] = c
                self.counts[self.n] = 0
                self.n += 1
                k, d = self._nearest(ch)
                near = d <= self.assign_factor * self.radius
                labels[:] = -1
                labels[near] = k[near]
            # capped running mean over the samples well inside each centre
            if self.n:
                k, d = self._nearest(ch)
                inside = d <= self.radius
                cnt = np.bincount(k[inside], minlength=self.n).astype(np.float64)
                sx = np.bincount(k[inside], weights=ch[inside, 0], minlength=self.n)
                sy = np.bincount(k[inside], weights=ch[inside, 1], minlength=self.n)
                has = cnt > 0
                old = self.counts[: self.n]
                tot = old + cnt
                upd = np.stack([sx, sy], axis=1)
                cen = self.centres[: self.n]
                cen[has] = (cen[has] * old[has, None] + upd[has]) / tot[has, None]
                self.counts[: self.n] = np.minimum(self.count_cap, tot)
        return labels

    def _seed(self, ch: np.ndarray, need: int) -> np.ndarray | None:
        """The densest radius-sized chromaticity bin of `ch` as a new centre (mean of the samples
        within radius of the bin's mean), if it has `need` samples and is at least `radius` from
        every existing centre."""
        b = self.radius * _SEED_BIN
        q = np.floor(ch / b).astype(np.int64)
        key = q[:, 0] * 1_000_003 + q[:, 1]
        uniq, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        order = np.argsort(-cnt)
        for j in order[:4]:
            if cnt[j] < max(1, need // 4):
                return None
            c = ch[inv == j].mean(axis=0)
            for _ in range(2):
                sel = np.linalg.norm(ch - c, axis=1) <= self.radius
                if not sel.any():
                    break
                c = ch[sel].mean(axis=0)
            if sel.sum() < need:
                continue
            if self.n and np.min(np.linalg.norm(self.centres[: self.n] - c, axis=1)) < self.radius:
                continue
            return c
        return None


class SpatialSegments:
    """Albedo segments: chromaticity clusters split into spatially connected pieces, persistent in
    world space.

    Chromaticity cannot separate surfaces of the same hue but different brightness (a white wall,
    a grey floor box and dark grey table legs share (r, g) ~ (1/3, 1/3)); one free albedo for all
    of them turns their brightness differences into a false light direction (measured on the
    synthetic `varied` room: 0.41 dot product with refined normals, 0.98 with the true albedos).
    Pieces of one chromaticity cluster that do not touch in space get their own albedo: samples
    are binned into world voxels of size `voxel`; voxels of one chromaticity label that are 26-
    neighbours are connected (graph connected components). A voxel -> segment map is kept in world
    space so a surface seen again keeps its segment; a component that touches known voxels takes
    their most frequent segment. Components with fewer than `min_count` samples in the frame get
    -1 (unclustered) unless they touch a known segment. At most `max_segments` segments; when full,
    new components of a label join that label's largest segment.
    """

    def __init__(self, voxel: float, max_segments: int, min_count: int = 16):
        if not voxel > 0:
            raise ValueError(f"voxel must be > 0, got {voxel}")
        if max_segments < 1:
            raise ValueError(f"max_segments must be >= 1, got {max_segments}")
        self.voxel = float(voxel)
        self.voxel_used: float | None = None  # fixed at the first frame (sample density)
        self.max_segments = int(max_segments)
        self.min_count = int(min_count)
        self.keys = np.zeros(0, np.int64)  # sorted (voxel, label) keys
        self.seg = np.zeros(0, np.int64)
        self.seg_label = np.zeros(0, np.int64)  # chromaticity label of each segment
        self.seg_count = np.zeros(0)
        self.n = 0

    _OFF = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                     if (i, j, k) > (0, 0, 0)], np.int64)  # 13 forward neighbours

    @staticmethod
    def _key(q: np.ndarray, lab: np.ndarray) -> np.ndarray:
        q = q + 1_000_000  # non-negative within +-10 km at 1 cm voxels
        return ((q[..., 0] * 2_097_152 + q[..., 1]) * 2_097_152 + q[..., 2]) * 64 + lab

    def assign(self, points: np.ndarray, labels: np.ndarray, update: bool = True) -> np.ndarray:
        """points (m, 3) world metres, labels (m,) chromaticity labels (-1 passes through) ->
        (m,) int64 segment ids in [0, n) or -1."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        m = len(labels)
        out = np.full(m, -1, np.int64)
        ok = labels >= 0
        if not ok.any():
            return out
        idx = np.flatnonzero(ok)
        lab = labels[idx].astype(np.int64)
        pts = np.asarray(points, np.float64)[idx]
        if self.voxel_used is None:
            # sparse samples would never touch at `voxel`: at least 2x the median spacing
            from scipy.spatial import cKDTree

            u = np.unique(pts, axis=0)  # duplicate rows must not shrink the spacing
            sub = u[:: max(1, len(u) // 2000)]
            d = cKDTree(u).query(sub, k=2)[0][:, 1] if len(u) > 1 else np.zeros(1)
            self.voxel_used = max(self.voxel, 2.0 * float(np.median(d)))
        q = np.floor(pts / self.voxel_used).astype(np.int64)
        key = self._key(q, lab)
        nodes, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        nq = np.zeros((len(nodes), 3), np.int64)
        nq[inv] = q
        nlab = nodes % 64
        # known segment of each node
        known = np.full(len(nodes), -1, np.int64)
        if len(self.keys):
            p = np.clip(np.searchsorted(self.keys, nodes), 0, len(self.keys) - 1)
            hit = self.keys[p] == nodes
            known[hit] = self.seg[p[hit]]
        if not update:
            return _scatter(out, idx, known[inv])
        # connected components over 26-neighbour voxels of one label
        nb = self._key(nq[:, None, :] + self._OFF[None], nlab[:, None])  # (V, 13)
        p = np.clip(np.searchsorted(nodes, nb), 0, len(nodes) - 1)
        e = nodes[p] == nb
        src = np.broadcast_to(np.arange(len(nodes))[:, None], nb.shape)[e]
        g = coo_matrix((np.ones(len(src)), (src, p[e])), shape=(len(nodes),) * 2)
        ncomp, comp = connected_components(g, directed=False)
        node_seg = np.full(len(nodes), -1, np.int64)
        csize = np.bincount(comp, weights=cnt, minlength=ncomp)
        for c in np.argsort(-csize):
            sel = comp == c
            ks = known[sel]
            ks = ks[ks >= 0]
            if len(ks):
                s = int(np.bincount(ks).argmax())
            elif csize[c] < self.min_count and np.any(self.seg_label == nlab[sel][0]):
                continue  # a small fragment; the label's first segment needs no minimum
            elif self.n < self.max_segments:
                s = self.n
                self.n += 1
                self.seg_label = np.append(self.seg_label, nlab[sel][0])
                self.seg_count = np.append(self.seg_count, 0.0)
            else:
                same = np.flatnonzero(self.seg_label == nlab[sel][0])
                if len(same) == 0:
                    continue
                s = int(same[np.argmax(self.seg_count[same])])
            node_seg[sel] = s
        good = node_seg >= 0
        np.add.at(self.seg_count, node_seg[good], cnt[good])
        # write the voxel -> segment map (new keys inserted, known keys take the new segment)
        nk, ns = nodes[good], node_seg[good]
        if len(self.keys):
            p = np.clip(np.searchsorted(self.keys, nk), 0, len(self.keys) - 1)
            hit = self.keys[p] == nk
            self.seg[p[hit]] = ns[hit]
            nk, ns = nk[~hit], ns[~hit]
        if len(nk):
            keys = np.concatenate([self.keys, nk])
            seg = np.concatenate([self.seg, ns])
            o = np.argsort(keys, kind="stable")
            self.keys, self.seg = keys[o], seg[o]
        return _scatter(out, idx, node_seg[inv])


def _scatter(out: np.ndarray, idx: np.ndarray, vals: np.ndarray) -> np.ndarray:
    out[idx] = vals
    return out
