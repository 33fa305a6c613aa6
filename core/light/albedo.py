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
        spacing of centres); samples farther than `radius` from every centre seed new centres
        when there are enough of them. Each sample is then labelled with its nearest centre when
        within `assign_factor * radius`, else "unclustered" (label -1). The default (infinity)
        labels every sample: the few samples at the tail of one albedo's chromaticity, where a
        warm key light and a cool fill move it with the normal, are the most informative ones.
    min_fraction : a new centre needs this fraction of the frame's samples (and `min_count`).
    """

    def __init__(
        self,
        max_clusters: int,
        radius: float = 0.05,
        min_fraction: float = 0.03,
        min_count: int = 64,
        assign_factor: float = float("inf"),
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


class WorldLabels:
    """Albedo-cluster labels of world-space cells (cubes of `cell` metres), so a surface keeps its
    cluster when the light's colour changes (a warm lamp switched off under a cool sky moves every
    surface's chromaticity by more than a cluster radius) and from frame to frame.

    A cell is relabelled from its key colour each time it is seen until it has been seen labelled
    in `settle` frames; after that its label is kept (settle 0: never, labels come from each
    frame's colour). A settled cell keeps its label when another surface later takes its place
    (an object moved away); `LightEstimator.reset` clears them. Sorted packed int64 keys (21 bits
    per axis) with their labels and counts; lookups are binary searches, insertions one merge per
    frame.
    """

    def __init__(self, cell: float = 0.02, settle: int = 5):
        if not cell > 0:
            raise ValueError(f"cell must be > 0 metres, got {cell!r}")
        self.cell = float(cell)
        self.settle = int(settle)
        self.reset()

    def reset(self) -> None:
        self.keys = np.zeros(0, np.int64)
        self.labels = np.zeros(0, np.int64)
        self.seen = np.zeros(0, np.int32)

    def __len__(self) -> int:
        return len(self.keys)

    def cell_keys(self, points: np.ndarray) -> np.ndarray:
        """(M, 3) world points (metres) -> (M,) packed int64 cell keys; cells beyond +-2^20
        cells of the origin are clamped to the border cell."""
        off = 1 << 20
        q = np.floor(np.asarray(points, np.float64) / self.cell)
        q = np.clip(np.nan_to_num(q, nan=0.0), -off, off - 1).astype(np.int64) + off
        return (q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2]

    def _find(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M,) keys -> (index into the stored cells, hit (M,) bool: the key is stored there)."""
        if len(self.keys) == 0:
            return np.zeros(len(keys), np.int64), np.zeros(len(keys), bool)
        i = np.minimum(np.searchsorted(self.keys, keys), len(self.keys) - 1)
        return i, self.keys[i] == keys

    def lookup(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M,) keys -> (labels (M,) int64, -1 where unknown; settled (M,) bool)."""
        if self.settle <= 0 or len(self.keys) == 0:
            return np.full(len(keys), -1, np.int64), np.zeros(len(keys), bool)
        i, hit = self._find(keys)
        return np.where(hit, self.labels[i], -1), hit & (self.seen[i] >= self.settle)

    def update(self, keys: np.ndarray, labels: np.ndarray) -> None:
        """Record this frame's labels (M,) of cells (M,) that are not settled yet (label -1 rows
        are ignored): each cell takes the label of its last row and counts one more frame."""
        ok = labels >= 0
        if not ok.any() or self.settle <= 0:
            return
        uk, last = np.unique(keys[ok][::-1], return_index=True)
        ul = labels[ok][::-1][last]
        i, hit = self._find(uk)
        j = i[hit]
        fresh = self.seen[j] < self.settle
        self.labels[j[fresh]] = ul[hit][fresh]
        self.seen[j[fresh]] += 1
        new = ~hit
        if new.any():
            pos = np.searchsorted(self.keys, uk[new])
            self.keys = np.insert(self.keys, pos, uk[new])
            self.labels = np.insert(self.labels, pos, ul[new])
            self.seen = np.insert(self.seen, pos, np.ones(int(new.sum()), np.int32))


class FloorCluster:
    """The floor as an albedo cluster of its own.

    Once the caller gives the floor plane (`set`, e.g. core.reconstruction.floor.detect_floor's),
    floor samples (normals within `angle_deg` of its normal, within `distance` metres of it) of
    the floor's colour cluster (the one most of its samples had when first labelled) are labelled
    `label` instead. The floor's own albedo then absorbs what the transfer cannot see and a shared
    albedo would hand to the light's direction: the far-field occlusion of walls out of view or
    beyond the rays (which cut the floor's sky more than anything else's) and interreflection.
    It helps with perfect geometry but costs the whole pipeline (the floor's albedo settles below
    the rest), so `light.floor_cluster` is off by default.
    """

    def __init__(self, label: int, angle_deg: float = 10.0, distance: float = 0.03):
        self.label = int(label)
        self.cos = float(np.cos(np.radians(angle_deg)))
        self.distance = float(distance)
        self.reset()

    def reset(self) -> None:
        self.normal: np.ndarray | None = None
        self.offset = 0.0
        self.colour: int | None = None

    @property
    def known(self) -> bool:
        return self.normal is not None

    def set(self, normal, offset: float) -> None:
        """The floor plane {x : normal . x = offset} (world, normal unit or not, either sign)."""
        n = np.asarray(normal, np.float64).reshape(3)
        norm = float(np.linalg.norm(n))
        if not (np.isfinite(n).all() and np.isfinite(offset) and norm > 0):
            raise ValueError(f"floor plane must be finite with a non-zero normal, got {n}, {offset}")
        self.normal, self.offset, self.colour = n / norm, float(offset) / norm, None

    def on(self, P: np.ndarray, N: np.ndarray) -> np.ndarray:
        """(M,) bool: the samples (points, unit normals (M, 3)) lying on the floor."""
        if self.normal is None or len(P) == 0:
            return np.zeros(len(P), bool)
        n = self.normal
        return (np.abs(np.asarray(N, np.float64) @ n) > self.cos) & (
            np.abs(np.asarray(P, np.float64) @ n - self.offset) < self.distance)

    def labels(self, P: np.ndarray, N: np.ndarray, colour_labels: np.ndarray) -> np.ndarray:
        """(M,) labels: `label` for floor samples of the floor's colour cluster, the colour label
        otherwise (unchanged until the floor is known and has been seen)."""
        out = np.asarray(colour_labels, np.int64).copy()
        on = self.on(P, N)
        if not on.any():
            return out
        if self.colour is None:
            lab = out[on]
            lab = lab[lab >= 0]
            if len(lab) == 0:
                return out
            self.colour = int(np.bincount(lab).argmax())
        out[on & (out == self.colour)] = self.label
        return out
