"""Read-only numpy view of a sparse block TSDF (Open3D VoxelBlockGrid) and trilinear sampling.

Data form: `TSDFView` holds B allocated blocks of R^3 voxels each.

Voxel-centre convention (measured on Open3D 0.20, tested in tests/core/reconstruction/test_tsdf.py): voxel (x, y, z) of
the block with integer key k = (kx, ky, kz) has its sample point ("centre") at world position

    ((k * R + (x, y, z)) + voxel_offset) * voxel_size,   voxel_offset = 0.0 for Open3D,

i.e. Open3D samples the TSDF at integer multiples of voxel_size (the voxel's corner in a
"cell" picture, not the cell centre). A voxel grid index g = p / voxel_size - voxel_offset is then
continuous with voxel (floor(g)) and its 7 neighbours as the trilinear corners.

Values: `tsdf` is the signed distance in metres (Open3D stores it divided by the truncation
distance; the view multiplies back), positive in front of the surface (free space, camera side),
negative behind, clamped to [-trunc, trunc]. `weight` counts observations (capped by the
reconstruction's weight cap); weight 0 = never observed, such voxels are invalid for sampling.

The view is a snapshot: the hash map of the voxel grid can reallocate on integration, so fetch a
new view (`Reconstruction.tsdf_view()`) after every integrate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.frames import check_shape

#: offset of Open3D's voxel sample point from `index * voxel_size`, in voxels (measured: 0).
OPEN3D_VOXEL_OFFSET = 0.0
#: a dense block-key lookup table is used while its bounding box has at most this many cells
#: (int32 each: 16 M cells = 64 MB); beyond it sampling falls back to a sorted-key search.
_DENSE_LUT_MAX_CELLS = 16_000_000

_CORNERS = np.array(
    [[dx, dy, dz] for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)], dtype=np.int64
)


class BlockLookup:
    """Maps integer block coordinates (M, 3) to a row in the block arrays (-1 = not allocated).

    keys : (B, 3) int block coordinates; rows : (B,) int64 row of each key in the value arrays.
    Dense table over the keys' bounding box when it is small (the usual room case), else a sorted
    search over packed 64-bit keys.
    """

    def __init__(self, keys: np.ndarray, rows: np.ndarray | None = None):
        keys = np.asarray(keys, dtype=np.int64).reshape(-1, 3)
        rows = np.arange(len(keys), dtype=np.int64) if rows is None else np.asarray(rows, np.int64)
        self.n = len(keys)
        self.keys = keys
        self.rows = rows
        self._nbr = None
        if self.n == 0:
            self.kmin = np.zeros(3, np.int64)
            self.dims = np.zeros(3, np.int64)
            self.lut = None
            return
        self.kmin = keys.min(axis=0)
        self.dims = keys.max(axis=0) - self.kmin + 1
        if int(np.prod(self.dims)) <= _DENSE_LUT_MAX_CELLS:
            self.lut = np.full(tuple(self.dims), -1, dtype=np.int64)
            k = keys - self.kmin
            self.lut[k[:, 0], k[:, 1], k[:, 2]] = rows
            self.sorted = None
        else:
            self.lut = None
            packed = self._pack(keys)
            order = np.argsort(packed)
            self.sorted = packed[order]
            self.sorted_rows = rows[order]

    def neighbours(self) -> np.ndarray:
        """(max_row + 2, 8) int64: row of the block at key + (dx, dy, dz), code dx*4 + dy*2 + dz;
        -1 where not allocated; the last row is a dummy for "no block" (all -1)."""
        if self._nbr is None:
            size = (int(self.rows.max()) + 2) if self.n else 1
            nbr = np.full((size, 8), -1, dtype=np.int64)
            for code, c in enumerate(_CORNERS):
                nbr[self.rows, code] = self.find(self.keys + c)
            self._nbr = nbr
        return self._nbr

    @staticmethod
    def _pack(k: np.ndarray) -> np.ndarray:
        # 21 bits per axis, offset so negatives fit (block coords stay far inside +-2^20).
        k = k + (1 << 20)
        return (k[..., 0] << 42) | (k[..., 1] << 21) | k[..., 2]

    def find(self, blocks: np.ndarray) -> np.ndarray:
        """blocks : (..., 3) int64 -> (...,) int64 rows, -1 where not allocated."""
        if self.n == 0:
            return np.full(blocks.shape[:-1], -1, dtype=np.int64)
        if self.lut is not None:
            k = blocks - self.kmin
            inside = np.all((k >= 0) & (k < self.dims), axis=-1)
            kc = np.where(inside[..., None], k, 0)
            out = self.lut[kc[..., 0], kc[..., 1], kc[..., 2]]
            return np.where(inside, out, -1)
        packed = self._pack(blocks)
        pos = np.searchsorted(self.sorted, packed)
        pos = np.minimum(pos, len(self.sorted) - 1)
        hit = self.sorted[pos] == packed
        return np.where(hit, self.sorted_rows[pos], -1)


def trilinear_blocks(
    points: np.ndarray,
    lookup: BlockLookup,
    values: np.ndarray,
    weights: np.ndarray,
    R: int,
    voxel_size: float,
    voxel_offset: float,
    layout: str = "xyz",
    scale: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Trilinear interpolation of per-voxel values stored in blocks.

    points : (M, 3) float world metres.
    values, weights : flat per-voxel arrays, row r's voxel (x, y, z) at
        r*R^3 + x*R^2 + y*R + z (layout "xyz", the TSDFView layout) or
        r*R^3 + z*R^2 + y*R + x (layout "zyx", Open3D's own buffer layout).
    scale : factor applied to the interpolated value (Open3D stores tsdf / trunc).
    Returns (value (M,) float32, valid (M,) bool): valid where all 8 corners are allocated and
    observed (weight > 0); value is 0 where invalid.

    One block lookup per point (the base corner's block); the other corners come from the
    lookup's per-block neighbour table (a corner leaves the base block only at local index R-1).
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    m = len(p)
    if lookup.n == 0 or m == 0:
        return np.zeros(m, dtype=np.float32), np.zeros(m, dtype=bool)
    g = p * (1.0 / voxel_size) - voxel_offset
    i0f = np.floor(g)
    f = (g - i0f).astype(np.float32)
    i0 = i0f.astype(np.int64)
    blk = np.floor_divide(i0, R)
    loc = i0 - blk * R
    row0 = lookup.find(blk)
    nbr = lookup.neighbours()
    row0 = np.where(row0 >= 0, row0, nbr.shape[0] - 1)  # the dummy row: all neighbours -1
    R3 = R * R * R
    if layout == "xyz":
        strides = (R * R, R, 1)
    else:
        strides = (1, R, R * R)
    # per axis: (offset code bit, local index) of the low (0) and high (1) corner
    lo = [loc[:, a] for a in range(3)]
    hi_raw = [loc[:, a] + 1 for a in range(3)]
    ovf = [(h == R).astype(np.int64) for h in hi_raw]
    hi = [h - o * R for h, o in zip(hi_raw, ovf)]
    wlo = [1.0 - f[:, a] for a in range(3)]
    whi = [f[:, a] for a in range(3)]
    acc = np.zeros(m, dtype=np.float32)
    valid = np.ones(m, dtype=bool)
    for c in _CORNERS:
        code = 0
        off = 0
        wgt = None
        for a in range(3):
            if c[a]:
                code = code + ovf[a] * (4 >> a)
                off = off + hi[a] * strides[a]
                wa = whi[a]
            else:
                off = off + lo[a] * strides[a]
                wa = wlo[a]
            wgt = wa if wgt is None else wgt * wa
        row = nbr[row0, code]
        ok = row >= 0
        flat = np.where(ok, row * R3 + off, 0)
        ok &= weights[flat] > 0
        valid &= ok
        acc += wgt * values[flat]
    acc *= np.float32(scale)
    acc[~valid] = 0.0
    return acc, valid


@dataclass
class TSDFView:
    """Snapshot of the TSDF blocks as numpy arrays (see the module docstring for conventions).

    keys : (B, 3) int32 block coordinates.
    tsdf : (B, R, R, R) float32 signed distance, metres, indexed [b, x, y, z], positive in front.
    weight : (B, R, R, R) float32 observation weight, 0 = unobserved.
    voxel_size : metres.  block_resolution : R.  trunc : truncation distance, metres.
    voxel_offset : sample point of voxel index i is (i + voxel_offset) * voxel_size (Open3D: 0).
    color : optional (B, R, R, R, 3) float32 linear RGB fused colour, or None.
    """

    keys: np.ndarray
    tsdf: np.ndarray
    weight: np.ndarray
    voxel_size: float
    block_resolution: int
    trunc: float
    voxel_offset: float = OPEN3D_VOXEL_OFFSET
    color: np.ndarray | None = None
    _lookup: BlockLookup | None = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        R = int(self.block_resolution)
        check_shape("TSDFView.keys", self.keys, (None, 3))
        B = self.keys.shape[0]
        check_shape("TSDFView.tsdf", self.tsdf, (B, R, R, R), np.float32)
        check_shape("TSDFView.weight", self.weight, (B, R, R, R), np.float32)
        if self.voxel_size <= 0 or self.trunc <= 0:
            raise ValueError("TSDFView: voxel_size and trunc must be > 0 metres")

    @property
    def lookup(self) -> BlockLookup:
        if self._lookup is None:
            self._lookup = BlockLookup(self.keys)
        return self._lookup

    @property
    def num_blocks(self) -> int:
        return int(self.keys.shape[0])

    def voxel_centres(self, b: int) -> np.ndarray:
        """World positions of block b's voxels: (R, R, R, 3) float64 metres, indexed [x, y, z]."""
        R = self.block_resolution
        ix = np.stack(np.meshgrid(*(np.arange(R),) * 3, indexing="ij"), axis=-1)
        return (self.keys[b].astype(np.float64) * R + ix + self.voxel_offset) * self.voxel_size

    def sample(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Trilinear TSDF at world points.

        points : (M, 3) float world metres.
        Returns (tsdf (M,) float32 metres, valid (M,) bool); valid needs all 8 surrounding voxels
        allocated and observed; tsdf is 0 where not valid.
        """
        p = np.asarray(points)
        check_shape("points", p, (None, 3))
        return trilinear_blocks(
            p,
            self.lookup,
            self.tsdf.reshape(-1),
            self.weight.reshape(-1),
            self.block_resolution,
            self.voxel_size,
            self.voxel_offset,
            "xyz",
        )

    def gradient(self, points: np.ndarray, step: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Central-difference TSDF gradient (unit normal direction, pointing to free space).

        points : (M, 3) world metres; step : metres (default one voxel).
        Returns (normals (M, 3) float32 unit, valid (M,) bool).
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        h = self.voxel_size if step is None else float(step)
        grad = np.zeros((len(p), 3), np.float32)
        valid = np.ones(len(p), bool)
        for a in range(3):
            e = np.zeros(3)
            e[a] = h
            sp, vp = self.sample(p + e)
            sm, vm = self.sample(p - e)
            grad[:, a] = (sp - sm) / (2 * h)
            valid &= vp & vm
        n = np.linalg.norm(grad, axis=1)
        valid &= n > 1e-3
        grad /= np.maximum(n, 1e-12)[:, None]
        grad[~valid] = 0
        return grad, valid

    @staticmethod
    def from_voxel_block_grid(
        vbg, voxel_size: float, trunc: float, with_color: bool = False
    ) -> TSDFView:
        """Copy the active blocks of an Open3D `VoxelBlockGrid` (attrs tsdf, weight[, color]).

        voxel_size : metres (the grid's). trunc : the truncation distance (metres) used in
        integrate: Open3D stores tsdf / trunc.
        """
        hm = vbg.hashmap()
        act = hm.active_buf_indices().cpu().numpy().astype(np.int64)
        keys = hm.key_tensor().cpu().numpy()[act].astype(np.int32)
        R = int(vbg.attribute("tsdf").shape[1])
        ts = vbg.attribute("tsdf").cpu().numpy().reshape(-1, R, R, R)
        wt = vbg.attribute("weight").cpu().numpy().reshape(-1, R, R, R)
        tsdf = np.ascontiguousarray(ts[act].transpose(0, 3, 2, 1))
        tsdf *= np.float32(trunc)
        weight = np.ascontiguousarray(wt[act].transpose(0, 3, 2, 1))
        color = None
        if with_color:
            col = vbg.attribute("color").cpu().numpy().reshape(-1, R, R, R, 3)
            color = np.ascontiguousarray(col[act].transpose(0, 3, 2, 1, 4)).astype(np.float32)
        return TSDFView(keys, tsdf, weight, float(voxel_size), R, float(trunc), OPEN3D_VOXEL_OFFSET, color)
