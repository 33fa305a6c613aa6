"""The radiance-transfer sampler (paper sections 3.1-3.3): per-sample SH transfer vectors
T_real (real occluders only) and T_full (real + virtual), 16 float32 each.

Per frame (`RadianceTransferSampler.process`):
1. selection: regular grid every n-th pixel + adaptive dense pixels (core.transfer.selection);
2. interleaving: frame f traces direction subset f mod k (core.directions.interleaved_subsets);
3. fusion: the other k-1 subsets come from k image-space caches by reprojection (core.transfer.caches),
   rejected entries are re-traced;
4. world-space visibility-state cache: flagged real points take the closed-form unoccluded T_real
   without real rays (virtual rays are still traced when a virtual object is within reach);
5. projection: T_i = (1/π) Σ_k V_k max(0, n·ω_k) Y_i(ω_k) (4π/N) (docs/DESIGN.md section 2).
Validation cameras raycast the real mesh when its version changes; changed regions clear world
flags and cache entries, effective from the next frame.

Timings in `TransferResult.ms`: selection, fusion (cache reprojection + lookup), trace (visibility
rays), projection (visibility -> SH transfer), cache (cache and world-flag updates), validation,
total (all of it: the `rt` stage of docs/DESIGN.md section 5).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from core.config import MethodConfig, VisibilityConfig, get_method
from core.directions import fibonacci_sphere, interleaved_subsets
from core.frames import Intrinsics, check_shape
from core.light import sh
from core.threads import single_thread_blas
from core.transfer.caches import (
    CODE_REAL,
    CODE_VIRTUAL,
    CacheValidator,
    ChangeRegion,
    ImageCache,
    WorldVisibilityCache,
)
from core.transfer.reproject import nearest_transfer_projected
from core.transfer.selection import Samples, grid_pixels, select_samples
from core.transfer.visibility import VisibilityTester, offset_origins, primary_raycast


@dataclass
class VirtualBuffers:
    """Virtual-content G-buffer for one frame (docs/DESIGN.md section 6).

    depth : (H, W) float32 camera z metres (0 = no virtual); normals : (H, W, 3) float32 world
    unit; mask : (H, W) bool virtual visible in front of the real surface; material_id :
    optional (H, W) int32."""

    depth: np.ndarray
    normals: np.ndarray
    mask: np.ndarray
    material_id: np.ndarray | None = None

    @staticmethod
    def empty(height: int, width: int) -> VirtualBuffers:
        return VirtualBuffers(
            np.zeros((height, width), np.float32),
            np.zeros((height, width, 3), np.float32),
            np.zeros((height, width), bool),
        )

    @staticmethod
    def from_meshes(virtual_meshes, intr: Intrinsics, world_from_camera: np.ndarray,
                    real_depth: np.ndarray | None = None) -> VirtualBuffers:
        """Primary-ray G-buffer of the virtual meshes with Embree (core's stand-in for the GL
        readback). real_depth : (H, W) float32 camera z (0 = none) for the mask test."""
        r = primary_raycast([m for m in virtual_meshes if getattr(m, "visible", True)], intr, world_from_camera)
        mask = r["valid"].copy()
        if real_depth is not None:
            rd = np.asarray(real_depth, np.float32)
            mask &= (rd <= 0) | (r["depth"] < rd)
        mid = np.where(r["valid"], r["geometry_ids"] + 1, 0).astype(np.int32)
        return VirtualBuffers(r["depth"], r["normals"], mask, mid)


@dataclass
class TransferResult:
    """Sampler output for one frame (docs/INTERFACES.md).

    pixels (M, 2) int32 (x, y); is_virtual (M,) bool; points, normals (M, 3) float32 world;
    T_real, T_full (M, 16) float32; spacing n; grid_shape (Hg, Wg); grid_T_real, grid_T_full
    (Hg, Wg, 16) float32; grid_valid (Hg, Wg) bool; dense_pixels (D, 2) int32; dense_T_real,
    dense_T_full (D, 16) float32; rays_traced int; ms dict; stats dict (counters)."""

    pixels: np.ndarray
    is_virtual: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    T_real: np.ndarray
    T_full: np.ndarray
    spacing: int
    grid_shape: tuple[int, int]
    grid_T_real: np.ndarray
    grid_T_full: np.ndarray
    grid_valid: np.ndarray
    dense_pixels: np.ndarray
    dense_T_real: np.ndarray
    dense_T_full: np.ndarray
    rays_traced: int
    ms: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)


def transfer_from_visibility(normals: np.ndarray, dirs: np.ndarray, blocked: np.ndarray | None) -> np.ndarray:
    """T_i = (1/π) Σ_k (1 - blocked_k) max(0, n·ω_k) Y_i(ω_k) (4π/N).

    normals : (M, 3) float32 unit; dirs : (N, 3) float32; blocked : (M, N) bool or None (none
    blocked). Returns (M, 16) float32."""
    N = len(dirs)
    Y = sh.basis(dirs.astype(np.float32))  # (N, 16)
    cos = np.maximum(normals.astype(np.float32) @ dirs.T.astype(np.float32), 0.0)
    if blocked is not None:
        cos = np.where(blocked, 0.0, cos).astype(np.float32)
    return ((cos @ Y) * np.float32(4.0 / N)).astype(np.float32)


def brute_force_transfer(
    points: np.ndarray, normals: np.ndarray, tester: VisibilityTester, dirs: np.ndarray,
    max_length: float, voxel_size: float, vis: VisibilityConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Reference: every direction with n·ω > 0 traced for every point, one direction at a time.
    points, normals : (M, 3) float32 world; dirs : (N, 3). Returns (T_real, T_full) (M, 16) f32."""
    m = len(points)
    Y = sh.basis(dirs.astype(np.float32))
    Tr = np.zeros((m, 16), np.float32)
    Tf = np.zeros((m, 16), np.float32)
    org = offset_origins(points, normals, voxel_size, vis)
    for k, d in enumerate(dirs):
        c = normals @ d
        idx = np.flatnonzero(c > 0)
        if len(idx) == 0:
            continue
        br, bv = tester.test(org[idx], np.broadcast_to(d, (len(idx), 3)), max_length)
        w = c[idx] * np.float32(4.0 / len(dirs))
        Tr[idx] += np.where(br, 0.0, w)[:, None] * Y[k]
        Tf[idx] += np.where(br | bv, 0.0, w)[:, None] * Y[k]
    return Tr, Tf


@dataclass
class _RayState:
    """One frame's per-ray state, direction-major (N directions x M samples) in the natural
    direction order: `codes` (N, M) uint8 CODE_* bits of core.transfer.caches (resolved = the flag
    is known, blocked real, blocked virtual); direction-major makes a subset's flags whole rows
    (cheap fusion and fills). `cos` (N, M) float32 n . direction, `front` cos > 0; `flagged` (M,)
    samples the world cache says are unoccluded (with their cell keys `wkeys`); `near_v` (M,)
    samples within ray reach of a virtual box."""

    s: Samples
    cos: np.ndarray
    front: np.ndarray
    codes: np.ndarray
    flagged: np.ndarray
    wkeys: np.ndarray | None
    near_v: np.ndarray


class RadianceTransferSampler:
    """Stateful per-frame sampler (see module docstring).

    method : MethodConfig or preset name; vis : VisibilityConfig; voxel_size : metres (scales the
    self-intersection offset and the world-cache cells); tester_mode : VisibilityTester mode."""

    def __init__(self, method: MethodConfig | str, vis: VisibilityConfig | None = None,
                 voxel_size: float = 0.0075, tester_mode: str = "split"):
        self.method = get_method(method)
        self.vis = vis or VisibilityConfig()
        self.voxel_size = float(voxel_size)
        self.tester = VisibilityTester(self.vis, mode=tester_mode)
        self.dirs = fibonacci_sphere(self.method.rays)
        self.k = self.method.interleave
        self.subsets = interleaved_subsets(self.method.rays, self.k)
        #: (N, 16) float32 projection weights Y_i(ω_k) (1/π)(4π/N) = Y_i(ω_k) 4/N
        self._Yw = (sh.basis(self.dirs) * np.float32(4.0 / len(self.dirs))).astype(np.float32)
        self._dirs6 = np.zeros((len(self.dirs), 6), np.float32)  # (N, 6): zero origin, direction
        self._dirs6[:, 3:] = self.dirs
        self.caches = [ImageCache(s) for s in self.subsets] if self.k > 1 else []
        self.world = (
            WorldVisibilityCache(self.voxel_size, self.vis.world_cache_cell, self.vis.unoccluded_fraction)
            if self.method.world_cache else None
        )
        self.validator = CacheValidator(threshold=self.vis.cache_depth_threshold)
        self._virtual_version = 0
        self._virtual_bounds = np.zeros((0, 2, 3), np.float32)
        self._pending_change: tuple[ChangeRegion, int] | None = None
        self._last_frame: int | None = None

    def reset(self) -> None:
        self.__init__(self.method, self.vis, self.voxel_size, self.tester.mode)

    # ------------------------------------------------------------------
    def process(
        self,
        frame_index: int,
        intrinsics: Intrinsics,
        world_from_camera: np.ndarray,
        real,
        virtual: VirtualBuffers | None,
        real_mesh,
        virtual_meshes,
        tsdf=None,
        real_mesh_version: int | None = None,
    ) -> TransferResult:
        """One frame. real : RaycastMaps-like (depth, points, normals, valid); virtual :
        VirtualBuffers or None (no virtual content); real_mesh : Open3D mesh or None (no mesh yet:
        nothing real blocks); virtual_meshes : list of core.scene.mesh.VirtualMesh; tsdf : TSDFView for
        the "tsdf" backend; real_mesh_version : the reconstruction's mesh_version (without it the
        mesh object's identity and size decide when to rebuild)."""
        with single_thread_blas():
            return self._process(frame_index, intrinsics, world_from_camera, real, virtual, real_mesh,
                                 virtual_meshes, tsdf, real_mesh_version)

    def reuse(self, intrinsics: Intrinsics, world_from_camera: np.ndarray, real,
              virtual: VirtualBuffers | None, previous: TransferResult) -> TransferResult:
        """The `previous` result at this pose, without tracing (core.transfer.reproject): the
        samples this frame would have, each with the transfer of the nearest previous sample on
        the same surface; samples the previous frame did not see are left out. The caches are not
        touched. ms: selection, reuse, total; stats: reused, unknown."""
        with single_thread_blas():
            t_all = time.perf_counter()
            T_wc = np.asarray(world_from_camera, np.float64)
            check_shape("world_from_camera", T_wc, (4, 4))
            if virtual is None:
                virtual = VirtualBuffers.empty(intrinsics.height, intrinsics.width)
            m = self.method
            t = time.perf_counter()
            s = select_samples(m.spacing, m.adaptive, m.dense_dilate, intrinsics, T_wc, real, virtual,
                               self.dirs, float(m.max_ray_length))
            ms = {"selection": (time.perf_counter() - t) * 1e3}
            t = time.perf_counter()
            # two sample spacings at the farthest sample's depth: the previous samples' density
            far = float(s.depth.max()) if len(s.depth) else 0.0
            reach = max(2.0 * m.spacing * far / min(intrinsics.fx, intrinsics.fy), 2.0 * self.voxel_size)
            T_real, T_full, known = nearest_transfer_projected(s.points, s.normals, s.is_virtual, s.pixels,
                                                               previous, reach, intrinsics, T_wc)
            s = _drop_unknown(s, known)
            ms["reuse"] = (time.perf_counter() - t) * 1e3
            res = self._assemble(s, T_real[known], T_full[known], 0, intrinsics.height, intrinsics.width)
            ms["total"] = (time.perf_counter() - t_all) * 1e3
            res.ms = ms
            res.stats = {"reused": int(known.sum()), "unknown": int((~known).sum())}
            return res

    def _process(self, frame_index, intrinsics, world_from_camera, real, virtual, real_mesh,
                 virtual_meshes, tsdf, real_mesh_version) -> TransferResult:
        """The per-frame steps: scenes, selection (step 1), fusion from the other subsets' caches
        (step 3), tracing of what is still unknown (step 2), SH projection, cache updates and the
        validation cameras (section 3.3)."""
        t_all = time.perf_counter()
        ms: dict[str, float] = {}
        stats: dict[str, int] = {}
        T_wc = np.asarray(world_from_camera, np.float64)
        check_shape("world_from_camera", T_wc, (4, 4))
        if virtual is None:
            virtual = VirtualBuffers.empty(intrinsics.height, intrinsics.width)
        rebuilt = self._set_scenes(real_mesh, real_mesh_version, virtual_meshes, tsdf)
        self._apply_pending_change(stats)

        t = time.perf_counter()
        m = self.method
        s: Samples = select_samples(m.spacing, m.adaptive, m.dense_dilate, intrinsics, T_wc, real,
                                    virtual, self.dirs, float(m.max_ray_length))
        ms["selection"] = (time.perf_counter() - t) * 1e3
        st = self._ray_state(s, stats)

        t = time.perf_counter()
        cur = frame_index % self.k
        self._fuse_caches(st, cur, stats)
        ms["fusion"] = (time.perf_counter() - t) * 1e3

        t = time.perf_counter()
        rays = self._trace(st)
        ms["trace"] = (time.perf_counter() - t) * 1e3

        t = time.perf_counter()
        T_real, T_full = self._project(st)
        ms["projection"] = (time.perf_counter() - t) * 1e3

        t = time.perf_counter()
        self._update_caches(st, frame_index, cur, intrinsics, T_wc)
        ms["cache"] = (time.perf_counter() - t) * 1e3

        t = time.perf_counter()
        if rebuilt:  # effective from the next frame
            stats["changed_points"] = self._detect_change(intrinsics, T_wc, frame_index)
        ms["validation"] = (time.perf_counter() - t) * 1e3

        res = self._assemble(s, T_real, T_full, rays, intrinsics.height, intrinsics.width)
        ms["total"] = (time.perf_counter() - t_all) * 1e3
        res.ms = ms
        res.stats = stats
        self._last_frame = frame_index
        return res

    def _set_scenes(self, real_mesh, real_mesh_version, virtual_meshes, tsdf) -> bool:
        """Hand the frame's real mesh, virtual meshes and TSDF to the visibility tester; a new set
        of virtual meshes bumps the virtual version (the caches drop entries near the old and new
        boxes). Returns whether the real scene was rebuilt."""
        rebuilt = self.tester.set_real_mesh(real_mesh, real_mesh_version)
        old_bounds = self.tester.virtual_bounds.copy()
        old_vid = id(self.tester._virt)
        self.tester.set_virtual_meshes(virtual_meshes)
        if id(self.tester._virt) != old_vid:
            self._virtual_version += 1
            self._virtual_bounds = np.concatenate([old_bounds, self.tester.virtual_bounds])
        if tsdf is not None:
            self.tester.set_tsdf(tsdf)
        return rebuilt

    def _apply_pending_change(self, stats: dict) -> None:
        """Scene changes the validation cameras saw in an earlier frame take effect now: cache
        entries (of that frame and older) and world flags in the changed region go."""
        if self._pending_change is None:
            return
        region, seen = self._pending_change
        for c in self.caches:
            # the change frame itself still used the old world flags: its entries go too
            if c.frame <= seen:
                stats["cache_invalidated"] = stats.get("cache_invalidated", 0) + c.invalidate(region)
        if self.world is not None:
            stats["world_cleared"] = self.world.clear(region)
        self._pending_change = None

    def _ray_state(self, s: Samples, stats: dict) -> _RayState:
        """The frame's per-ray state before any tracing: which directions face each sample, no
        flag known yet, the world cache's unoccluded samples and the samples within ray reach of
        a virtual box."""
        M, N = len(s), len(self.dirs)
        L = float(self.method.max_ray_length)
        cos = self.dirs @ s.normals.T  # (N, M) float32
        front = cos > 0
        codes = np.zeros((N, M), np.uint8)
        flagged = np.zeros(M, bool)
        wkeys = None
        if self.world is not None:
            wkeys = self.world.keys(s.points)
            flagged = self.world.lookup_keys(wkeys) & ~s.is_virtual
        # only points within ray reach of a virtual box can be blocked by virtual objects
        near_v = self.tester.near_virtual(s.points, L + self.voxel_size * self.vis.normal_offset_voxels)
        stats["samples"] = M
        stats["dense"] = len(s.dense_index)
        stats["world_flagged"] = int(flagged.sum())
        return _RayState(s, cos, front, codes, flagged, wkeys, near_v)

    def _fuse_caches(self, st: _RayState, cur: int, stats: dict) -> None:
        """Step 3: the other subsets' image caches give their flags where they reproject onto the
        current samples (depth test); a flag is kept only where its direction faces the surface."""
        if not self.caches or not len(st.s):
            return
        M = len(st.s)
        L = float(self.method.max_ray_length)
        for ci, c in enumerate(self.caches):
            if ci == cur or not c.filled:
                continue
            if c.virtual_version != self._virtual_version:
                c.invalidate_near_boxes(np.concatenate([c.virtual_bounds, self._virtual_bounds]), L)
                c.virtual_version = self._virtual_version
            e = c.lookup(st.s.points, st.s.is_virtual, self.vis.cache_depth_threshold)
            ok = e >= 0
            n_acc = int(np.count_nonzero(ok))
            if n_acc == 0:
                continue
            # the entries' codes of this subset (n_s, M) land as whole rows (subsets disjoint)
            block = np.take(c.codes, np.where(ok, e, 0), axis=1)
            if n_acc < M:
                block *= ok
            st.codes[c.subset] = block
            stats[f"cache{ci}_accepted"] = n_acc
        st.codes *= st.front

    def _trace(self, st: _RayState) -> int:
        """Step 2: trace every facing direction still unknown (the current subset and whatever
        fusion rejected) against the real scene (not where the world cache says unoccluded) and,
        near virtual boxes, the virtual one. Returns the rays traced."""
        s, codes, flagged, front = st.s, st.codes, st.flagged, st.front
        M = len(s)
        L = float(self.method.max_ray_length)
        flat = codes.reshape(-1)
        need = front & (codes == 0)
        org6 = np.zeros((M, 6), np.float32)
        org6[:, :3] = offset_origins(s.points, s.normals, self.voxel_size, self.vis)
        rays = 0
        if self.tester.has_real:
            nr = need & ~flagged if flagged.any() else need
            idx = np.flatnonzero(nr)
            if len(idx):
                br = self.tester.test_packed(self._pack_rays(org6, idx, M), L, real=True)
                flat[idx[br]] |= CODE_REAL
                rays += len(idx)
        if self.tester.has_virtual and st.near_v.any():
            idx = np.flatnonzero(need & st.near_v)
            if len(idx):
                bv = self.tester.test_packed(self._pack_rays(org6, idx, M), L, real=False)
                flat[idx[bv]] |= CODE_VIRTUAL
                rays += len(idx)
        codes |= front  # every facing direction is now known
        if flagged.any():  # closed form: no real occluder
            codes &= np.where(flagged, np.uint8(0xFF ^ CODE_REAL), np.uint8(0xFF))
        return rays

    def _project(self, st: _RayState) -> tuple[np.ndarray, np.ndarray]:
        """The SH transfer vectors (M, 16) float32 of the resolved flags: T_real (real occluders)
        and T_full (real and virtual); the world cache's unoccluded samples get the closed form."""
        s, codes, flagged, near_v = st.s, st.codes, st.flagged, st.near_v
        cosp = np.maximum(st.cos, np.float32(0.0))
        # (16, N) x (N, M) products, transposed once (bool masks: np.where on a uint8 condition
        # is 15x slower than a multiply by a bool array)
        YwT = self._Yw.T
        T_real = np.ascontiguousarray((YwT @ (cosp * ((codes & CODE_REAL) == 0))).T)
        if flagged.any():
            T_real[flagged] = sh.unoccluded_transfer(s.normals[flagged]).astype(np.float32)
        T_full = T_real.copy()
        # T_full = T_real minus what virtual occluders block among the rays real ones left open;
        # only points within reach of a virtual box can be blocked by one (drops stale fused
        # virtual flags elsewhere). Whole-matrix ops: cheaper than gathering the near columns.
        if near_v.any():
            vb_only = (codes & (CODE_REAL | CODE_VIRTUAL)) == CODE_VIRTUAL
            if not near_v.all():
                vb_only &= near_v
            T_full -= (YwT @ (cosp * vb_only)).T
        return T_real, T_full

    def _update_caches(self, st: _RayState, frame_index: int, cur: int, intr: Intrinsics,
                       T_wc: np.ndarray) -> None:
        """The current subset's image cache takes this frame's flags; the world cache learns each
        real sample's blocked fraction (nothing to learn without a mesh)."""
        s, codes = st.s, st.codes
        if self.caches:
            self.caches[cur].fill_codes(
                frame_index, intr, T_wc, s.index_image, s.spacing, s.grid_index, s.depth, s.points,
                s.is_virtual, codes[self.subsets[cur]], self._virtual_version, self.tester.virtual_bounds,
            )
        if self.world is not None and self.tester.has_real:
            real_s = np.flatnonzero(~s.is_virtual & ~st.flagged)
            # per sample: facing directions (all have the resolved bit) and blocked ones; uint16
            # column sums (vectorised along the samples)
            acc_t = np.uint16 if len(self.dirs) <= 32767 else np.uint32
            nf = np.add.reduce(st.front, axis=0, dtype=acc_t)[real_s]
            nb = np.add.reduce(codes & CODE_REAL, axis=0, dtype=acc_t)[real_s] // CODE_REAL
            frac = nb.astype(np.float32) / np.maximum(nf, 1).astype(np.float32)
            self.world.update_keys(st.wkeys[real_s], frac.astype(np.float32))

    def _detect_change(self, intr: Intrinsics, T_wc: np.ndarray, frame_index: int) -> int:
        """After the real scene was rebuilt: the validation cameras look for changed geometry; a
        change invalidates the caches around it from the next frame on. Returns the changed
        points."""
        changed = self._validate(intr, T_wc)
        if len(changed):
            L = float(self.method.max_ray_length)
            self._pending_change = (ChangeRegion.from_points(changed, L + self.voxel_size * 2), frame_index)
        return len(changed)

    def _pack_rays(self, org6: np.ndarray, idx: np.ndarray, m: int) -> np.ndarray:
        """(R, 6) float32 rays for flat direction-major (direction * m + sample) indices idx (R,)
        int64. org6 : (m, 6) float32 origins with zero direction part; rows gathered whole
        (24-byte rows, no strided 3-column writes) and the direction rows (origin part zero)
        added."""
        ki, si = np.divmod(idx, m)
        r = np.take(org6, si, axis=0)
        r += np.take(self._dirs6, ki, axis=0)
        return r

    def _validate(self, intr: Intrinsics, T_wc: np.ndarray) -> np.ndarray:
        sc = self.tester._real.scene
        v, _ = self.tester._real_arrays
        bounds = (v.min(axis=0), v.max(axis=0)) if len(v) else None

        def render(ci, pose):
            return primary_raycast(sc, ci, pose)

        return self.validator.validate(render, bounds, intr, T_wc)

    def _assemble(self, s: Samples, T_real, T_full, rays, h, w) -> TransferResult:
        n = s.spacing
        hg, wg = s.grid_index.shape
        gi = s.grid_index
        gv = gi >= 0
        # one gather each: index -1 (no sample) picks the appended zero row
        zero = np.zeros((1, 16), np.float32)
        gT_r = np.take(np.concatenate([T_real, zero]), gi, axis=0)
        gT_f = np.take(np.concatenate([T_full, zero]), gi, axis=0)
        di = s.dense_index
        return TransferResult(
            pixels=s.pixels,
            is_virtual=s.is_virtual,
            points=s.points,
            normals=s.normals,
            T_real=T_real,
            T_full=T_full,
            spacing=n,
            grid_shape=(hg, wg),
            grid_T_real=gT_r,
            grid_T_full=gT_f,
            grid_valid=gv,
            dense_pixels=s.pixels[di] if len(di) else np.zeros((0, 2), np.int32),
            dense_T_real=T_real[di] if len(di) else np.zeros((0, 16), np.float32),
            dense_T_full=T_full[di] if len(di) else np.zeros((0, 16), np.float32),
            rays_traced=int(rays),
        )


def _drop_unknown(s: Samples, known: np.ndarray) -> Samples:
    """`s` without the samples where `known` is False (indices renumbered; cells and dense pixels
    that pointed at them become -1 / are dropped)."""
    if known.all():
        return s
    new = np.full(len(known) + 1, -1, np.int32)  # old index (or -1 -> last row) -> new index
    new[:-1][known] = np.arange(int(known.sum()), dtype=np.int32)
    di = new[s.dense_index]
    dm = s.dense_mask.copy()
    gone = s.pixels[s.dense_index[di < 0]]
    dm[gone[:, 1], gone[:, 0]] = False
    return Samples(pixels=s.pixels[known], is_virtual=s.is_virtual[known], points=s.points[known],
                   normals=s.normals[known], depth=s.depth[known], index_image=new[s.index_image],
                   grid_index=new[s.grid_index], dense_index=di[di >= 0], dense_mask=dm,
                   spacing=s.spacing)


__all__ = [
    "VirtualBuffers",
    "TransferResult",
    "RadianceTransferSampler",
    "transfer_from_visibility",
    "brute_force_transfer",
    "grid_pixels",
]
