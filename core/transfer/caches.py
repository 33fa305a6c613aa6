"""Visibility caches of the radiance-transfer sampler.

- `ImageCache` (step 3): one per interleaved direction subset, aligned to the image of the frame
  that filled it. Stores that frame's pose, the sample pixels (nearest-entry lookup map), camera
  depth, world point, real/virtual flag and the per-ray flags of its subset. `lookup` reprojects
  the current frame's points into the cache camera, takes the nearest entry and rejects it when the
  depth differs by more than a threshold (disocclusion, dynamic change) or the entry was
  invalidated.
- `WorldVisibilityCache` (section 3.3): one flag per voxel or per block meaning "no more than a
  small fraction of the visibility rays is blocked by the real scene here"; flagged real points get
  the closed-form unoccluded T_real without tracing. Real occluders only: virtual occluders are
  always traced separately.
- `CacheValidator`: cache-validation cameras (one overhead over the volume, one following the user)
  raycast the real mesh whenever it changes and compare with their stored depth (ping-pong); the
  world points where the surface changed are returned as a `ChangeRegion`, which clears world
  flags and image-cache entries within ray reach.

Arrays: points (M, 3) float32 world metres; flags (M, n_s) bool.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.frames import Intrinsics
from core.geometry import look_at
from core.tolerances import TOL

#: cells per block edge for the per-block world cache (Open3D block resolution default).
BLOCK_VOXELS = 16


def _pack(k: np.ndarray) -> np.ndarray:
    """(M, 3) int64 cell coordinates -> (M,) int64 keys (21 bits per axis, offset for negatives)."""
    k = k.astype(np.int64) + (1 << 20)
    return (k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2]


def _cell_keys(points: np.ndarray, cell: float) -> np.ndarray:
    return _pack(np.floor(np.asarray(points, np.float64) / cell).astype(np.int64))


_NEIGH = np.array([[a, b, c] for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)], np.int64)


@dataclass
class ChangeRegion:
    """World points where the real surface changed, quantised to cells of edge `reach` metres and
    dilated by one cell: any point within `reach` of a changed point falls in `keys`.

    keys : (K,) int64 sorted unique; reach : metres."""

    keys: np.ndarray
    reach: float

    @staticmethod
    def from_points(points: np.ndarray, reach: float) -> ChangeRegion:
        p = np.asarray(points, np.float64).reshape(-1, 3)
        p = p[np.isfinite(p).all(axis=1)]
        if len(p) == 0:
            return ChangeRegion(np.zeros(0, np.int64), reach)
        c = np.unique(np.floor(p / reach).astype(np.int64), axis=0)
        k = (c[:, None, :] + _NEIGH[None]).reshape(-1, 3)
        return ChangeRegion(np.unique(_pack(k)), reach)

    def __len__(self) -> int:
        return len(self.keys)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(M,) bool: point lies within `reach` of a changed point (conservative superset)."""
        p = np.asarray(points, np.float64).reshape(-1, 3)
        if len(self.keys) == 0 or len(p) == 0:
            return np.zeros(len(p), bool)
        ok = np.isfinite(p).all(axis=1)
        out = np.zeros(len(p), bool)
        out[ok] = np.isin(_cell_keys(p[ok], self.reach), self.keys)
        return out


def _project(points: np.ndarray, camera_from_world: np.ndarray, intr: Intrinsics):
    pc = points @ camera_from_world[:3, :3].T + camera_from_world[:3, 3]
    z = pc[:, 2]
    ok = np.isfinite(z) & (z > TOL.depth_min_valid)
    zs = np.where(ok, z, 1.0)
    u = np.rint(intr.fx * pc[:, 0] / zs + intr.cx)
    v = np.rint(intr.fy * pc[:, 1] / zs + intr.cy)
    ok &= (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
    u = np.where(ok, u, 0).astype(np.int64)
    v = np.where(ok, v, 0).astype(np.int64)
    return u, v, z.astype(np.float32), ok


#: per-ray code bits stored by `ImageCache` (uint8): the flag is known (n·ω > 0 at fill time),
#: blocked by the real scene, blocked by virtual objects.
CODE_RESOLVED = np.uint8(1)
CODE_REAL = np.uint8(2)
CODE_VIRTUAL = np.uint8(4)


def encode_flags(blocked_real: np.ndarray, blocked_virtual: np.ndarray, resolved: np.ndarray) -> np.ndarray:
    """(M, n) bool x3 -> (M, n) uint8 codes (CODE_* bits; blocked bits only where resolved)."""
    r = np.asarray(resolved, bool)
    c = r.astype(np.uint8)
    c |= (np.asarray(blocked_real, bool) & r).astype(np.uint8) << 1
    c |= (np.asarray(blocked_virtual, bool) & r).astype(np.uint8) << 2
    return c


class ImageCache:
    """Cache of one direction subset, filled by one frame (see the module docstring).

    subset : (n_s,) int32 direction indices this cache holds. The ray flags are one
    direction-major (n_s, Mc) uint8 `codes` array (CODE_* bits; column = entry).
    """

    def __init__(self, subset: np.ndarray):
        self.subset = np.asarray(subset, np.int32)
        self.filled = False
        self.frame = -1
        self.virtual_version = -1
        self.virtual_bounds = np.zeros((0, 2, 3), np.float32)

    def fill_codes(
        self,
        frame: int,
        intr: Intrinsics,
        world_from_camera: np.ndarray,
        index_image: np.ndarray,
        spacing: int,
        grid_index: np.ndarray,
        depth: np.ndarray,
        points: np.ndarray,
        is_virtual: np.ndarray,
        codes: np.ndarray,
        virtual_version: int,
        virtual_bounds: np.ndarray,
    ) -> None:
        """Store one frame's samples.

        index_image : (H, W) int32 sample index per sampled pixel (-1 none); grid_index :
        (Hg, Wg) int32; spacing : n; depth (M,) f32 camera z; points (M, 3) f32 world;
        is_virtual (M,) bool; codes : (n_s, M) uint8 flags of this cache's subset, direction-major
        (`encode_flags(blocked_real, blocked_virtual, resolved).T`, CODE_* bits), kept without a
        copy (the caller hands it over). index_image and grid_index are kept by reference too:
        the sampler builds new ones every frame."""
        # nearest entry: a dense pixel maps to itself, every other pixel of a grid cell to the
        # cell's sample (resolved in `lookup`: index_image first, then grid_index[v // n, u // n]).
        self.index_image = index_image
        self.grid_index = grid_index
        self.spacing = int(spacing)
        self.intr = intr
        self.world_from_camera = np.asarray(world_from_camera, np.float64).copy()
        self.camera_from_world = np.linalg.inv(self.world_from_camera).astype(np.float32)
        self.depth = depth.astype(np.float32, copy=True)
        self.points = points.astype(np.float32, copy=True)
        self.is_virtual = is_virtual.copy()
        self.codes = np.asarray(codes, np.uint8)
        self.entry_valid = np.ones(len(depth), bool)
        self.frame = int(frame)
        self.virtual_version = int(virtual_version)
        self.virtual_bounds = np.asarray(virtual_bounds, np.float32).copy()
        self.filled = True

    @property
    def lut(self) -> np.ndarray:
        """(H, W) int32 nearest entry of every pixel (-1 = none); built on demand (tests)."""
        h, w = self.index_image.shape
        n = self.spacing
        g = np.repeat(np.repeat(self.grid_index, n, axis=0), n, axis=1)[:h, :w]
        return np.where(self.index_image >= 0, self.index_image, g).astype(np.int32)

    @property
    def blocked_real(self) -> np.ndarray:
        """(Mc, n_s) bool."""
        return ((self.codes & CODE_REAL) != 0).T

    @property
    def blocked_virtual(self) -> np.ndarray:
        """(Mc, n_s) bool."""
        return ((self.codes & CODE_VIRTUAL) != 0).T

    @property
    def resolved(self) -> np.ndarray:
        """(Mc, n_s) bool."""
        return ((self.codes & CODE_RESOLVED) != 0).T

    def lookup(
        self, points: np.ndarray, is_virtual: np.ndarray, depth_threshold: float
    ) -> np.ndarray:
        """Nearest cache entry of each point, or -1 when rejected.

        points : (M, 3) float32 world; is_virtual : (M,) bool (entries must match);
        depth_threshold : metres (|z in cache camera - cached depth| must not exceed it).
        Returns (M,) int64 entry index or -1."""
        m = len(points)
        if not self.filled or m == 0 or len(self.depth) == 0:  # a frame without samples
            return np.full(m, -1, np.int64)
        u, v, z, ok = _project(points, self.camera_from_world, self.intr)
        e = self.index_image[v, u].astype(np.int64)
        n = self.spacing
        g = self.grid_index[v // n, u // n]
        e = np.where(e >= 0, e, g)
        e[~ok] = -1
        ok &= e >= 0
        es = np.where(ok, e, 0)
        ok &= self.entry_valid[es]
        ok &= np.abs(z - self.depth[es]) <= depth_threshold
        ok &= self.is_virtual[es] == is_virtual
        return np.where(ok, e, -1)

    def invalidate(self, region: ChangeRegion) -> int:
        """Reject the entries whose points lie in `region`. Returns the number invalidated."""
        if not self.filled or len(region) == 0:
            return 0
        hit = region.contains(self.points) & self.entry_valid
        self.entry_valid &= ~hit
        return int(hit.sum())

    def invalidate_near_boxes(self, bounds: np.ndarray, reach: float) -> int:
        """Reject entries within `reach` metres of any (min, max) box of bounds (O, 2, 3)."""
        if not self.filled or len(bounds) == 0:
            return 0
        hit = np.zeros(len(self.points), bool)
        for lo, hi in np.asarray(bounds, np.float32):
            d = np.maximum(np.maximum(lo - self.points, self.points - hi), 0.0)
            hit |= (d * d).sum(axis=1) <= reach * reach
        hit &= self.entry_valid
        self.entry_valid &= ~hit
        return int(hit.sum())


class WorldVisibilityCache:
    """Section 3.3: per-cell "unoccluded by the real scene" flags.

    cell : "voxel" (edge voxel_size) or "block" (edge BLOCK_VOXELS * voxel_size).
    A cell is flagged when at least one full visibility vector was observed in it with blocked
    fraction <= `fraction` and none above; an observation above the fraction blocks the cell until
    a change clears it. Updates are visible from the next `lookup` (the next frame).

    Storage: one sorted unique (K,) int64 array of cell keys that were observed and a (K,) uint8
    state per key (bit 0: an unoccluded observation, bit 1: an occluded one; flagged = state 1).
    Lookups are one `searchsorted`; updates touch only the new keys (np.insert of the few
    unseen cells, no re-sort or set operation over all K keys).
    """

    _UNOCC = np.uint8(1)
    _OCC = np.uint8(2)

    def __init__(self, voxel_size: float, cell: str = "voxel", fraction: float = 0.05):
        if cell not in ("voxel", "block"):
            raise ValueError(f"WorldVisibilityCache: cell must be voxel or block, got {cell!r}")
        self.cell_kind = cell
        self.cell = float(voxel_size) * (1 if cell == "voxel" else BLOCK_VOXELS)
        self.fraction = float(fraction)
        self._keys = np.zeros(0, np.int64)  # sorted unique observed cell keys
        self._state = np.zeros(0, np.uint8)  # per key: bit 0 unoccluded seen, bit 1 occluded seen
        self._n_flagged = 0

    def __len__(self) -> int:
        return self._n_flagged

    @property
    def flagged(self) -> np.ndarray:
        """(F,) int64 sorted keys of the flagged cells."""
        return self._keys[self._state == self._UNOCC]

    @property
    def unoccluded(self) -> np.ndarray:
        """(U,) int64 sorted keys with an unoccluded observation."""
        return self._keys[(self._state & self._UNOCC) != 0]

    @property
    def occluded(self) -> np.ndarray:
        """(O,) int64 sorted keys with an occluded observation."""
        return self._keys[(self._state & self._OCC) != 0]

    def keys(self, points: np.ndarray) -> np.ndarray:
        return _cell_keys(points, self.cell)

    def _find(self, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions of keys k in self._keys: (pos (P,) int64 clipped, found (P,) bool)."""
        n = len(self._keys)
        if n == 0:
            return np.zeros(len(k), np.int64), np.zeros(len(k), bool)
        pos = np.searchsorted(self._keys, k)
        np.minimum(pos, n - 1, out=pos)
        return pos, self._keys[pos] == k

    def lookup_keys(self, keys: np.ndarray) -> np.ndarray:
        """keys : (M,) int64 from `keys` (finite points) -> (M,) bool flagged."""
        if self._n_flagged == 0 or len(keys) == 0:
            return np.zeros(len(keys), bool)
        pos, found = self._find(keys)
        return found & (self._state[pos] == self._UNOCC)

    def lookup(self, points: np.ndarray) -> np.ndarray:
        """points : (M, 3) float32 world -> (M,) bool flagged (non-finite points: False)."""
        p = np.asarray(points, np.float32).reshape(-1, 3)
        out = np.zeros(len(p), bool)
        if self._n_flagged == 0 or len(p) == 0:
            return out
        ok = np.isfinite(p).all(axis=1)
        pos, found = self._find(self.keys(p[ok]))
        out[ok] = found & (self._state[pos] == self._UNOCC)
        return out

    def update(self, points: np.ndarray, blocked_fraction: np.ndarray) -> None:
        """Record observations. points : (M, 3) float32 world real surface points with a full
        visibility vector; blocked_fraction : (M,) float32 share of their traced (n·ω > 0) real
        rays that were blocked."""
        p = np.asarray(points, np.float32).reshape(-1, 3)
        f = np.asarray(blocked_fraction, np.float32).reshape(-1)
        ok = np.isfinite(p).all(axis=1) & np.isfinite(f)
        if not ok.any():
            return
        self.update_keys(self.keys(p[ok]), f[ok])

    def update_keys(self, k: np.ndarray, blocked_fraction: np.ndarray) -> None:
        """`update` with the cell keys (M,) int64 of finite points and finite fractions (M,)."""
        occ = np.asarray(blocked_fraction) > self.fraction
        new_keys, new_bits = [], []
        for sel, bit in ((~occ, self._UNOCC), (occ, self._OCC)):
            uk = np.unique(k[sel])
            if len(uk) == 0:
                continue
            pos, found = self._find(uk)
            self._state[pos[found]] |= bit
            new_keys.append(uk[~found])
            new_bits.append(np.full(int((~found).sum()), bit, np.uint8))
        nk = np.concatenate(new_keys) if new_keys else np.zeros(0, np.int64)
        if len(nk):
            nb = np.concatenate(new_bits)
            order = np.argsort(nk, kind="stable")
            nk, nb = nk[order], nb[order]
            first = np.r_[True, nk[1:] != nk[:-1]]
            # a key new in both sets: OR its bits (duplicates are adjacent after the sort)
            grp = np.cumsum(first) - 1
            bits = np.zeros(int(first.sum()), np.uint8)
            np.bitwise_or.at(bits, grp, nb)
            nk = nk[first]
            ins = np.searchsorted(self._keys, nk)
            self._keys = np.insert(self._keys, ins, nk)
            self._state = np.insert(self._state, ins, bits)
        self._n_flagged = int(np.count_nonzero(self._state == self._UNOCC))

    def clear(self, region: ChangeRegion) -> int:
        """Forget all cells whose centre lies in `region` (both observation kinds: a changed
        surface is re-learnt). Returns the number of flags cleared."""
        if len(region) == 0 or len(self._keys) == 0:
            return 0
        n0 = self._n_flagged
        keys = self._keys
        c = np.stack([(keys >> 42) & 0x1FFFFF, (keys >> 21) & 0x1FFFFF, keys & 0x1FFFFF], 1) - (1 << 20)
        centres = (c.astype(np.float64) + 0.5) * self.cell
        # a cell is cleared when any part of it can be in reach: test its centre against the
        # region grown by half a cell diagonal (the region is already dilated by one cell of
        # edge `reach`, which covers it while cell <= reach).
        keep = ~region.contains(centres)
        self._keys = keys[keep]
        self._state = self._state[keep]
        self._n_flagged = int(np.count_nonzero(self._state == self._UNOCC))
        return n0 - self._n_flagged


@dataclass
class _ValidationCamera:
    intr: Intrinsics
    world_from_camera: np.ndarray | None = None
    depth: np.ndarray | None = None  # (H, W) float32, the stored ping-pong buffer
    points: np.ndarray | None = None  # (H, W, 3) float32 world


@dataclass
class CacheValidator:
    """Cache-validation cameras (section 3.3).

    overhead : a camera above the real mesh's bounding box looking down (world up = -y, docs/DESIGN.md),
    placed at the first mesh and re-placed when the box grows; follower : the user's camera at
    reduced resolution. On every real-mesh change each camera raycasts the new mesh from its stored
    pose and compares with its stored depth (ping-pong); pixels differing by more than
    `threshold` metres (or gaining/losing a surface) give the changed world points (old and new).
    """

    threshold: float = 0.02
    overhead_size: int = 128
    follower_scale: float = 0.125
    overhead: _ValidationCamera | None = None
    follower: _ValidationCamera | None = None
    bbox: np.ndarray | None = field(default=None)

    def _place_overhead(self, lo: np.ndarray, hi: np.ndarray) -> _ValidationCamera:
        c = (lo + hi) / 2.0
        ext = float(np.max(hi - lo)) * 0.5 + 0.05
        fov_half = np.deg2rad(35.0)
        dist = ext / np.tan(fov_half) + (hi[1] - lo[1]) * 0.5
        eye = c + np.array([0.0, -dist, 0.0])  # up = -y
        s = self.overhead_size
        f = (s / 2.0) / np.tan(fov_half)
        intr = Intrinsics(f, f, (s - 1) / 2.0, (s - 1) / 2.0, s, s)
        return _ValidationCamera(intr, look_at(eye, c, np.array([0.0, 0.0, 1.0])))

    def validate(self, render, bounds: tuple[np.ndarray, np.ndarray] | None,
                 intr: Intrinsics, world_from_camera: np.ndarray) -> np.ndarray:
        """Compare the stored depth maps with the new mesh.

        render : callable (Intrinsics, world_from_camera) -> dict(depth, points) raycasting the
        new real mesh; bounds : (lo (3,), hi (3,)) of the new mesh or None (no mesh);
        intr, world_from_camera : the user camera. Returns changed world points (P, 3) float32."""
        changed = []
        cams = []  # (camera, compare with its stored depth)
        if bounds is not None:
            lo, hi = (np.asarray(b, np.float64) for b in bounds)
            grown = self.bbox is not None and (np.any(lo < self.bbox[0] - 0.1) or np.any(hi > self.bbox[1] + 0.1))
            if self.overhead is None or grown:
                # a new overhead view has nothing to compare with: it only stores (the follower
                # still compares, and it sees all surfaces on the first mesh).
                self.overhead = self._place_overhead(lo, hi)
                self.bbox = np.stack([lo, hi])
                cams.append((self.overhead, False))
            else:
                cams.append((self.overhead, True))
        if self.follower is None:
            self.follower = _ValidationCamera(intr.scaled(self.follower_scale))
        if self.follower.world_from_camera is None:
            self.follower.world_from_camera = np.asarray(world_from_camera, np.float64).copy()
        cams.append((self.follower, True))
        for cam, compare in cams:
            r = render(cam.intr, cam.world_from_camera)
            d_new = r["depth"]
            p_new = r["points"]
            if compare:
                if cam.depth is None:  # first mesh: every surface is new
                    diff = d_new > 0
                else:
                    diff = np.abs(d_new - cam.depth) > self.threshold
                    diff |= (d_new > 0) != (cam.depth > 0)
                    changed.append(cam.points[diff & (cam.depth > 0)])
                changed.append(p_new[diff & (d_new > 0)])
            cam.depth = d_new
            cam.points = p_new
        # the follower moves on to the user's current pose for the next comparison
        f = self.follower
        f.world_from_camera = np.asarray(world_from_camera, np.float64).copy()
        r = render(f.intr, f.world_from_camera)
        f.depth, f.points = r["depth"], r["points"]
        return np.concatenate(changed).astype(np.float32) if changed else np.zeros((0, 3), np.float32)
