"""The raycast of the TSDF volume: Open3D's ray_cast at the tracking resolution, sub-voxel
refinement of its hits, and upsampling to the frame's resolution as `RaycastMaps`.

Data form: low-resolution maps at `intr_low` (depth (h, w) float32 metres, 0 = no surface;
normals (h, w, 3) float32 world; colour (h, w, 3) float32 linear; valid (h, w) bool), full
resolution in `RaycastMaps`; poses world_from_camera (4, 4) float64.

Open3D 0.20 workarounds here:
- The CPU raycast reads the nearest voxel while marching, so its hit lies 0.5-1.25 voxel too far
  on planes: each hit is refined by one Newton step along the pixel ray from the exact
  trilinear TSDF value and gradient at the hit (`Raycaster.refine_hits`; the 8 corners from
  Open3D's `index` / `mask` outputs), then `refine_steps` more with
  core.reconstruction.tsdf.trilinear_blocks.
- ray_cast skips unallocated space a whole block at a time, so large blocks jump over the thin
  band around a surface; the config's 8^3 blocks leave 4 % holes on the test room where 16^3
  leave 32 %.
- ray_cast reads its range map out of bounds when a view side is not divisible by the range-map
  factor (a ray can then march for ever): `range_map_factor`.
- ray_cast keeps range-map fragments in a buffer of the grid that it sizes at its first call and
  grows only after a call that overflowed it (that call loses part of its range map):
  `Raycaster.reserve_fragments` sizes it for the worst case first.
- The raycast's `normal` output is the TSDF gradient, poor on noisy depth: the maps' normals come
  from the vertex map (core.reconstruction.normals) at full resolution (`lowres_normals` = True
  computes them on the low-resolution map: cheaper, but worse for the light estimate).

The model is raycast at `tracking_scale` of the frame (the same low-resolution raycast is the next
frame's odometry target, so tracking costs one raycast a frame) and upsampled: depth bilinear
along the full-resolution pixel rays where the 2 x 2 low-resolution neighbours are valid and
agree within UPSAMPLE_DEPTH_JUMP voxels, else nearest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import open3d.core as o3c

from core.config import ReconstructionConfig
from core.frames import Intrinsics
from core.geometry import camera_rays, rotate
from core.reconstruction.device import k_tensor
from core.reconstruction.fusion import TSDFVolume
from core.reconstruction.kernels import normals_from_points, points_from_depth, refine_hits
from core.reconstruction.tsdf import OPEN3D_VOXEL_OFFSET, BlockLookup, trilinear_blocks
from core.reconstruction.warp import shrink_view, warp_view
from core.reconstruction.watchdog import guard

#: low-res depth neighbours further apart than this (in voxels) are an edge: nearest upsampling
#: (and no mean when the frame is downsampled).
UPSAMPLE_DEPTH_JUMP = 4.0
#: raycast only where the fused weight reaches this (1 = one observation).
RAYCAST_WEIGHT_THRESHOLD = 1.0
#: Newton steps whose slope along the ray is flatter than this (sdf metres per metre) are not
#: taken (grazing rays: the step would be unbounded).
MIN_RAY_SLOPE = 0.05
#: a refined hit may move at most this far from Open3D's hit, voxels (else the hit is kept).
MAX_REFINE_SHIFT = 4.0
#: additional refinement steps with the numpy trilinear sampler after the free Newton step.
REFINE_STEPS = 0
#: Open3D 0.20's ray_cast splits each block's projected rectangle on the range map into
#: fragments of RANGE_FRAGMENT x RANGE_FRAGMENT cells (Raycaster.reserve_fragments).
RANGE_FRAGMENT = 16
#: the fragment buffer a new VoxelBlockGrid allocates at its first ray_cast, per whole
#: RANGE_FRAGMENT x RANGE_FRAGMENT tile of that call's range map (measured on Open3D 0.20:
#: 16x16 cells -> 133 fragments, 32x32 -> 533, 100x100 -> 5200, 1024x1024 -> 546133).
RANGE_FRAGMENTS_PER_TILE = 400 / 3


@dataclass
class RaycastMaps:
    """The model seen from a camera, at the frame's full resolution.

    depth : (H, W) float32 metres, 0 = no surface.
    points : (H, W, 3) float32 world metres (0 where not valid).
    normals : (H, W, 3) float32 world, unit, facing the camera (0 where not valid).
    valid : (H, W) bool.
    colors : (H, W, 3) float32 linear RGB fused colour, or None.
    """

    depth: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    valid: np.ndarray
    colors: np.ndarray | None = None


@dataclass
class CastView:
    """A raycast kept for `Raycaster.carry`: its full-resolution maps, the pose it was cast from,
    the model's integration count then and the index of the frame (RGBDFrame.index)."""

    maps: RaycastMaps
    pose: np.ndarray
    integrated: int
    frame: int


def range_map_factor(width: int, height: int) -> int:
    """Down factor of Open3D's raycast range map that divides both image sides.

    Open3D 0.20's CPU ray_cast reads the range map at (x // f, y // f) but sizes it
    (w // f, h // f): with a side not divisible by f the last rows/columns read past the map,
    garbage (t, t_max) pairs follow and a ray can march forever (t + voxel == t in float32; as
    in isl-org/Open3D#6821). So take the largest of 8, 4, 2, 1 that divides both."""
    for f in (8, 4, 2, 1):
        if width % f == 0 and height % f == 0:
            return f
    return 1


def range_fragment_bound(blocks: int, width: int, height: int) -> int:
    """The most range-map fragments Open3D 0.20's ray_cast can need for `blocks` blocks in a
    width x height view: each block's rectangle, clipped to the range map of
    (width // f) x (height // f) cells (f = range_map_factor), is split into fragments of
    RANGE_FRAGMENT x RANGE_FRAGMENT cells, so at most ceil(w/f / 16) x ceil(h/f / 16) of them
    (6 at 320x240). tests/core/reconstruction/test_reconstruction.py checks it against Open3D's own count."""
    f = range_map_factor(width, height)
    per_block = -(-(width // f) // RANGE_FRAGMENT) * -(-(height // f) // RANGE_FRAGMENT)
    return int(blocks) * per_block


def range_buffer_view(capacity: int) -> int:
    """Side in pixels of the square view (range-map factor 1) whose ray_cast, as the first one of
    a new VoxelBlockGrid, makes Open3D 0.20 allocate room for at least `capacity` fragments
    (RANGE_FRAGMENTS_PER_TILE per whole tile of its range map)."""
    tiles = max(1, math.ceil(capacity / RANGE_FRAGMENTS_PER_TILE))
    return RANGE_FRAGMENT * math.ceil(math.sqrt(tiles))


def range_buffer_capacity(side: int) -> int:
    """The fragments Open3D 0.20 allocates at a new grid's first ray_cast of a side x side view
    at range-map factor 1 (range_buffer_view's inverse)."""
    return int((side * side // RANGE_FRAGMENT**2) * RANGE_FRAGMENTS_PER_TILE)


class Raycaster:
    """Raycasts `volume` (read afresh at every call: its grid may be replaced) at `intr_low` and
    upsamples to `intrinsics` (see the module docstring).

    Settings: `refine` (sub-voxel refinement of the hits; False = Open3D's raw hits, for
    comparison), `refine_steps` (numpy refinement steps after the free Newton step),
    `lowres_normals` (vertex-map normals on the low-resolution map instead of at full size).
    State: `fragment_grid` (the grid whose ray_cast fragment buffer was sized) and
    `fragment_capacity` (for how many fragments)."""

    def __init__(self, volume: TSDFVolume, cfg: ReconstructionConfig, intrinsics: Intrinsics,
                 intr_low: Intrinsics):
        self.volume = volume
        self.cfg = cfg
        self.intrinsics = intrinsics
        self.intr_low = intr_low
        k = 1.0 / cfg.tracking_scale
        #: the integer factor from intr_low to intrinsics; 0 when it is not an integer.
        self.down = int(round(k)) if abs(k - round(k)) < 1e-6 else 0
        self.rays_full = camera_rays(intrinsics)
        self.rays_low = camera_rays(intr_low)
        self._K_low = k_tensor(intr_low)
        self.refine_steps = REFINE_STEPS
        self.lowres_normals = False
        self.refine = True
        self.reset()

    def reset(self) -> None:
        """Forget the fragment buffer's size (a new grid sizes its own)."""
        self.fragment_grid = None
        self.fragment_capacity = 0

    def raycast_low(self, world_from_camera: np.ndarray):
        """Low-res raycast -> (depth (h,w) f32 refined, normals (h,w,3) world, colour (h,w,3), valid)."""
        il = self.intr_low
        vbg = self.volume.vbg
        hm = vbg.hashmap()
        h, w = il.height, il.width
        if hm.size() == 0:
            z = np.zeros((h, w), np.float32)
            return z, np.zeros((h, w, 3), np.float32), np.zeros((h, w, 3), np.float32), z > 0
        extr = o3c.Tensor(np.linalg.inv(world_from_camera), o3c.float64)
        keys = self.volume.frustum_keys(world_from_camera)
        if keys.shape[0] == 0:
            z = np.zeros((h, w), np.float32)
            return z, np.zeros((h, w, 3), np.float32), np.zeros((h, w, 3), np.float32), z > 0
        # the compiled refinement gives the normals too (Open3D's "normal" output costs a third of
        # the raycast); the reference path and the raw hits take Open3D's
        fast = self.refine and self.refine_steps == 0
        attrs = ["depth", "color", "index", "mask"] if fast else ["depth", "normal", "color", "index", "mask"]
        self.reserve_fragments(int(keys.shape[0]), w, h)
        out = self.ray_cast_blocks(keys, extr, w, h, attrs)
        depth = out["depth"].cpu().numpy()[..., 0].astype(np.float32)
        color = out["color"].cpu().numpy().astype(np.float32)  # fused linear RGB, 0..1
        valid = (depth > 0) & np.isfinite(depth)
        if not fast:
            n = out["normal"].cpu().numpy().astype(np.float32)  # camera frame (Open3D rotates w2c)
            valid &= np.all(np.isfinite(n), axis=-1)
        depth = np.where(valid, depth, 0).astype(np.float32)
        if fast:
            # n: world; a hit in a cell that is not fully observed has no gradient normal: it
            # stays valid with n = 0 and gets the vertex-map normal (or is dropped) in upsample
            depth, n = self.refine_hits(depth, valid, out, world_from_camera)
        elif valid.any() and self.refine:
            depth = self.refine_hits_reference(depth, valid, out, world_from_camera)
        valid &= depth > 0
        if not fast:
            # face the camera: n . ray < 0 (camera frame), then rotate to world
            flip = np.einsum("hwc,hwc->hw", n, self.rays_low) > 0
            n = np.where(flip[..., None], -n, n)
            nn = np.linalg.norm(n, axis=-1)
            valid &= nn > 0.5
            n = n / np.maximum(nn, 1e-6)[..., None]
            n = rotate(n, world_from_camera[:3, :3])
        if self.down != 1 and self.lowres_normals:
            # vertex-map normals (core.reconstruction.normals) on the low-res map, the same metric
            # baseline as step width/107 at full resolution, a quarter of the pixels
            C = world_from_camera[:3, 3].astype(np.float32)
            pts = points_from_depth(depth, self.rays_low, world_from_camera[:3, :3], C)
            step = max(1, round(self.intrinsics.width / 107 * il.width / self.intrinsics.width))
            n = np.ascontiguousarray(n, np.float32)
            n, okv = normals_from_points(pts, valid, C, step=step, fallback=n)
            valid &= okv  # counts the fallback
        depth[~valid] = 0
        n[~valid] = 0
        color[~valid] = 0
        return depth, n.astype(np.float32, copy=False), color, valid

    def carry(self, view: CastView, world_from_camera: np.ndarray) -> RaycastMaps:
        """`view`'s maps warped to `world_from_camera` at the frame's resolution
        (core.reconstruction.warp.warp_view: each pixel keeps the normal and colour of the
        surface point it shows), without a raycast."""
        d, n, c, v = self._warp(view, world_from_camera, self.intrinsics)
        R = world_from_camera[:3, :3].astype(np.float32)
        C = world_from_camera[:3, 3].astype(np.float32)
        return RaycastMaps(d, points_from_depth(d, self.rays_full, R, C), n, v, c)

    def carry_low(self, view: CastView, world_from_camera: np.ndarray):
        """`view`'s full-resolution maps warped to `world_from_camera` at `intr_low`: (depth,
        normals, colour, valid) as `raycast_low` gives them, without a raycast."""
        return self._warp(view, world_from_camera, self.intr_low)

    def shrink(self, maps: RaycastMaps, world_from_camera: np.ndarray):
        """Frame-resolution maps seen from `world_from_camera` (a carried raycast) at `intr_low`:
        (depth, normals, colour, valid) as `carry_low` gives them, from the maps already warped
        (core.reconstruction.warp.shrink_view; the tracking resolution must divide the frame's,
        `down` > 0)."""
        if not self.down:
            raise ValueError("shrink(): the tracking resolution does not divide the frame's")
        col = maps.colors if maps.colors is not None else np.zeros(maps.depth.shape + (3,), np.float32)
        return shrink_view(maps.depth, maps.normals, col, world_from_camera, self.rays_full, self.down,
                           self.intr_low, UPSAMPLE_DEPTH_JUMP * self.cfg.voxel_size)

    def _warp(self, view: CastView, world_from_camera: np.ndarray, out_intr: Intrinsics):
        """warp_view of `view`'s full-resolution maps to `world_from_camera` at `out_intr`, with
        the upsampling's depth jump and the raycast's depth range."""
        m = view.maps
        col = m.colors if m.colors is not None else np.zeros(m.depth.shape + (3,), np.float32)
        return warp_view(m.depth, m.normals, col, view.pose, world_from_camera, self.rays_full,
                         self.intrinsics, UPSAMPLE_DEPTH_JUMP * self.cfg.voxel_size,
                         self.cfg.depth_min, self.cfg.depth_max, out_intr=out_intr)

    def ray_cast_blocks(self, keys, extr, w: int, h: int, attrs: list[str], K=None, factor=None):
        """Open3D's ray_cast of the blocks `keys` into a w x h view (extr: camera_from_world
        tensor; K: intrinsics tensor, default the low-resolution view's; factor: range-map down
        factor, default range_map_factor) with the configured depth range and thresholds, under
        the watchdog (Open3D's ray_cast can hang: core.reconstruction.watchdog)."""
        K = self._K_low if K is None else K
        factor = range_map_factor(w, h) if factor is None else factor
        with guard(self.cfg.raycast_timeout_s):
            return self.volume.vbg.ray_cast(
                keys, K, extr, w, h, attrs, 1.0, self.cfg.depth_min, self.cfg.depth_max,
                RAYCAST_WEIGHT_THRESHOLD, self.cfg.trunc_voxels, factor,
            )

    def one_block_ray_cast(self, side: int, copies: int = 1) -> None:
        """A throwaway ray_cast of `copies` copies of one block straight ahead, between the depth
        limits, in a side x side view at range-map factor 1 (reserve_fragments): the block's
        [0, bs] in x and y projects onto pixels c..c + side*bs/z, inside the view and more than
        zero wide; at side 16, less than 16 pixels, so one fragment a copy."""
        c = (side - 1) / 2.0
        K = o3c.Tensor(np.array([[side, 0, c], [0, side, c], [0, 0, 1]], np.float64))
        bs = self.cfg.block_resolution * self.cfg.voxel_size
        z = int(math.floor(0.5 * (self.cfg.depth_min + self.cfg.depth_max) / bs))
        keys = o3c.Tensor(np.tile(np.array([[0, 0, z]], np.int32), (copies, 1))).to(self.volume.device)
        self.ray_cast_blocks(keys, o3c.Tensor(np.eye(4)), side, side, ["depth"], K=K, factor=1)

    def reserve_fragments(self, blocks: int, w: int, h: int) -> None:
        """Make Open3D's ray_cast of `blocks` blocks into a w x h view build its whole range map.

        Open3D 0.20's ray_cast first projects every block it is given onto the range map and
        splits each rectangle into fragments (at most range_fragment_bound of them), kept in a
        buffer of the VoxelBlockGrid. The grid allocates that buffer at its first ray_cast, for
        RANGE_FRAGMENTS_PER_TILE fragments per 16 x 16 tile of that call's range map, and
        afterwards resizes it only *after* a call that needed more (or exactly as many). Such a
        call's range map misses the fragments beyond the buffer ("Could not generate full range
        map", an Open3D warning this pipeline silences), so its rays find no surface there.

        So the first ray_cast of every grid is a throwaway one, of one block in a square view
        (range_buffer_view) big enough that the buffer it allocates holds the worst case of
        the grid's whole capacity, `cfg.block_count` blocks in view (246,533 fragments, 6 MB,
        for 40,000 blocks at 320x240), in one call of a few ms; no call overflows the buffer
        afterwards (overflowing it on purpose to make Open3D grow it could hang,
        docs/NOTES.md).

        Should a view still need more (a grid loaded with more blocks than `block_count`), one
        call of that many copies of one block in a 16-pixel view, one fragment each, overflows
        the buffer once to resize it."""
        vbg = self.volume.vbg
        need = range_fragment_bound(blocks, w, h)
        first = self.fragment_grid is not vbg
        if not first and need < self.fragment_capacity:
            return
        if first:  # one copy in a big view: the allocation it makes (a few fragments used)
            most = max(self.cfg.block_count, int(vbg.hashmap().size()), blocks)
            side = range_buffer_view(range_fragment_bound(most, w, h) + 1)
            capacity = range_buffer_capacity(side)
            self.one_block_ray_cast(side)
        else:  # one fragment a copy: Open3D resizes the buffer to the copies
            capacity = 2 * need + 1
            self.one_block_ray_cast(RANGE_FRAGMENT, capacity)
        self.fragment_grid = vbg
        self.fragment_capacity = capacity

    def refine_hits(self, depth, valid, out, world_from_camera) -> tuple[np.ndarray, np.ndarray]:
        """Sub-voxel zero crossing along each pixel ray, the compiled kernel
        (core.reconstruction.kernels.refine_hits) of `refine_hits_reference`'s Newton step ->
        (depth, world normals from the TSDF gradient)."""
        vbg = self.volume.vbg
        return refine_hits(
            depth, valid, out["index"].cpu().numpy(), out["mask"].cpu().numpy(),
            vbg.attribute("tsdf").cpu().numpy(), vbg.hashmap().key_tensor().cpu().numpy(),
            self.rays_low, world_from_camera[:3, :3], world_from_camera[:3, 3],
            self.cfg.voxel_size, self.cfg.block_resolution, OPEN3D_VOXEL_OFFSET, self.volume.trunc,
            MIN_RAY_SLOPE, MAX_REFINE_SHIFT,
        )

    def refine_hits_reference(self, depth, valid, out, world_from_camera) -> np.ndarray:
        """Sub-voxel zero crossing along each pixel ray (see the module docstring; numpy).

        The 8 trilinear corners of Open3D's hit come from its `index` output (corner k at
        dx = k & 1, dy = k >> 1 & 1, dz = k >> 2 & 1); the cell origin is decoded from corner 0's
        buffer index (block key * R + local voxel), so the fractional position is exact."""
        vbg = self.volume.vbg
        trunc = self.volume.trunc
        vs = self.cfg.voxel_size
        R_ = self.cfg.block_resolution
        R3 = R_ * R_ * R_
        ts = vbg.attribute("tsdf").cpu().numpy().reshape(-1)
        sel = np.flatnonzero(valid)
        I = out["index"].cpu().numpy().reshape(-1, 8)[sel]
        M = out["mask"].cpu().numpy().reshape(-1, 8)[sel]
        observed = M.all(axis=1)  # Open3D's mask: corner allocated and weight > 0
        I = np.where(M, I, 0)
        v = ts[I].reshape(-1, 2, 2, 2)  # [n, dz, dy, dx], tsdf / trunc
        i0 = I[:, 0]
        buf = i0 // R3
        loc = i0 - buf * R3
        lz = loc // (R_ * R_)
        ly = (loc // R_) % R_
        lx = loc % R_
        keys_all = vbg.hashmap().key_tensor().cpu().numpy()
        origin = keys_all[buf].astype(np.int64) * R_ + np.stack([lx, ly, lz], axis=1)
        Rw = world_from_camera[:3, :3]
        C = world_from_camera[:3, 3]
        dw = rotate(self.rays_low.reshape(-1, 3)[sel].astype(np.float64), Rw)  # world ray / unit z
        z0 = depth.reshape(-1)[sel].astype(np.float64)
        g = (C + z0[:, None] * dw) / vs - OPEN3D_VOXEL_OFFSET - origin
        f = np.clip(g, 0.0, 1.0).astype(np.float32)
        fx, fy, fz = f[:, 0, None, None], f[:, 1, None], f[:, 2]
        ax = v[..., 0] * (1 - fx) + v[..., 1] * fx  # [n, dz, dy]
        dax = v[..., 1] - v[..., 0]
        by = ax[..., 0] * (1 - fy) + ax[..., 1] * fy  # [n, dz]
        dby = ax[..., 1] - ax[..., 0]
        dxy = dax[..., 0] * (1 - fy) + dax[..., 1] * fy  # [n, dz]
        s0 = by[:, 0] * (1 - fz) + by[:, 1] * fz
        gz = by[:, 1] - by[:, 0]
        gy = dby[:, 0] * (1 - fz) + dby[:, 1] * fz
        gx = dxy[:, 0] * (1 - fz) + dxy[:, 1] * fz
        scale = trunc / vs
        slope = (gx * dw[:, 0] + gy * dw[:, 1] + gz * dw[:, 2]) * scale  # d sdf / d z along the ray
        ok = (slope < -MIN_RAY_SLOPE) & observed
        z = np.where(ok, z0 - s0 * trunc / np.where(ok, slope, -1.0), z0)
        if self.refine_steps > 0:
            hm = vbg.hashmap()
            act = hm.active_buf_indices().cpu().numpy().astype(np.int64)
            lk = BlockLookup(keys_all[act], act)
            wt = vbg.attribute("weight").cpu().numpy().reshape(-1)
            for _ in range(self.refine_steps):
                s, oks = trilinear_blocks(
                    C + z[:, None] * dw, lk, ts, wt, R_, vs, OPEN3D_VOXEL_OFFSET, "zyx", trunc
                )
                step = ok & oks
                z = np.where(step, z - s / np.where(ok, slope, -1.0), z)
        bad = np.abs(z - z0) > MAX_REFINE_SHIFT * vs
        z = np.where(bad, z0, z)
        outd = depth.copy()
        outd.reshape(-1)[sel] = z.astype(np.float32)
        return outd

    def upsample(self, depth_l, normals_l, color_l, valid_l, world_from_camera) -> RaycastMaps:
        """Low-res maps -> RaycastMaps at the frame's resolution (see the module docstring):
        depth bilinear (OpenCV's pixel-centre-aligned resize) where all 4 neighbours are valid and
        it agrees with the nearest neighbour within UPSAMPLE_DEPTH_JUMP voxels, else nearest;
        normals and colours nearest, then normals from the vertex map (unless lowres_normals)."""
        intr = self.intrinsics
        R = world_from_camera[:3, :3].astype(np.float32)
        C = world_from_camera[:3, 3].astype(np.float32)
        if self.down == 1:
            d, n, c = depth_l, normals_l, color_l
        else:
            size = (intr.width, intr.height)
            near = cv2.resize(depth_l, size, interpolation=cv2.INTER_NEAREST)
            bil = cv2.resize(depth_l, size, interpolation=cv2.INTER_LINEAR)
            vfrac = cv2.resize(valid_l.astype(np.float32), size, interpolation=cv2.INTER_LINEAR)
            smooth = (vfrac > 0.999) & (np.abs(bil - near) < UPSAMPLE_DEPTH_JUMP * self.cfg.voxel_size)
            d = np.where(smooth, bil, near).astype(np.float32)
            n = cv2.resize(normals_l, size, interpolation=cv2.INTER_NEAREST)
            c = cv2.resize(color_l, size, interpolation=cv2.INTER_NEAREST)
        v = d > 0
        pts = points_from_depth(d, self.rays_full, R, C)
        n = np.ascontiguousarray(n, np.float32)
        if self.down == 1 or not self.lowres_normals:
            # normals from the vertex map (core.reconstruction.normals: the TSDF-gradient normals
            # are poor on noisy depth); the gradient's where the vertex map has none
            step = max(1, round(intr.width / 107))
            if n is normals_l:
                n = n.copy()  # written in place below
            n, okv = normals_from_points(pts, v, C, step=step, fallback=n)
            none = v & ~okv  # no normal from either (okv counts the fallback): not a surface
            if none.any():
                if d is depth_l:
                    d, c = d.copy(), c.copy()  # the low-res maps are the caller's
                d[none] = 0
                c[none] = 0
                pts[none] = 0
                v &= ~none
        c = c.astype(np.float32, copy=False)
        return RaycastMaps(d, pts, n, v, c)
