"""Visibility-ray testing: for rays (origins (R, 3), unit directions (R, 3) float32, world metres)
and a maximum length (metres), two flags per ray: blocked by the real scene, blocked by virtual
objects.

Backends behind one interface (`VisibilityTester.test`):
- "embree" (fast path): Open3D `RaycastingScene` over the reconstruction mesh (rebuilt only when the
  mesh version changes) and the virtual meshes as separate geometries.
- "tsdf" (reference): a numpy marcher over the TSDF voxel blocks (`core.reconstruction.tsdf.TSDFView`): step along
  each ray, a sign change + -> - of the trilinear TSDF is a hit. Virtual objects are not in the
  TSDF, so the virtual flag always comes from the Embree scene of the virtual meshes.

Also primary-ray helpers (`primary_raycast`) that turn meshes into depth / point / normal maps for
tests and benchmarks (the reconstruction's RaycastMaps and the virtual G-buffer in core's tests).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
import open3d.core as o3c

from core import geometry
from core.config import VisibilityConfig
from core.frames import Intrinsics
from core.tolerances import TOL

#: marcher step, in voxels: half a voxel resolves surfaces one voxel thick and more.
MARCH_STEP_VOXELS = 0.5
#: rays per numpy chunk in the marcher (bounds temporary memory: chunk x steps x 3 float64).
MARCH_CHUNK = 65536


def offset_origins(
    points: np.ndarray, normals: np.ndarray, voxel_size: float, cfg: VisibilityConfig
) -> np.ndarray:
    """Ray origins moved off the surface along the normal by `cfg.normal_offset_voxels` voxels.
    points, normals : (M, 3) float32 world -> (M, 3) float32."""
    off = np.float32(cfg.normal_offset_voxels * voxel_size)
    return (points + normals * off).astype(np.float32, copy=False)


def _mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float32 world vertices and (F, 3) uint32 triangles of an Open3D t-mesh, a legacy mesh,
    a core.scene.mesh.VirtualMesh (posed into world) or a (vertices, triangles) tuple."""
    if mesh is None:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32)
    if hasattr(mesh, "world_vertices"):  # VirtualMesh
        return mesh.world_vertices().astype(np.float32), mesh.triangles.astype(np.uint32)
    if isinstance(mesh, tuple):
        return np.asarray(mesh[0], np.float32), np.asarray(mesh[1], np.uint32)
    if isinstance(mesh, o3d.t.geometry.TriangleMesh):
        if "positions" not in mesh.vertex or "indices" not in mesh.triangle:
            return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32)
        v = mesh.vertex.positions.cpu().numpy().astype(np.float32)
        f = mesh.triangle.indices.cpu().numpy().astype(np.uint32)
        return v, f
    if isinstance(mesh, o3d.geometry.TriangleMesh):
        return np.asarray(mesh.vertices, np.float32), np.asarray(mesh.triangles, np.uint32)
    raise TypeError(f"unsupported mesh type {type(mesh).__name__}")


def _add(scene: o3d.t.geometry.RaycastingScene, v: np.ndarray, f: np.ndarray) -> int | None:
    if len(v) == 0 or len(f) == 0:
        return None
    return int(scene.add_triangles(o3c.Tensor(np.ascontiguousarray(v)), o3c.Tensor(np.ascontiguousarray(f))))


def _rays(origins: np.ndarray, dirs: np.ndarray) -> o3c.Tensor:
    r = np.empty((len(origins), 6), np.float32)
    r[:, :3] = origins
    r[:, 3:] = dirs
    return o3c.Tensor(r)


@dataclass
class _SceneState:
    scene: o3d.t.geometry.RaycastingScene | None = None
    n_triangles: int = 0
    key: object = None


class VisibilityTester:
    """Two-flag visibility testing (real, virtual) with a fast and a reference backend.

    cfg : VisibilityConfig (backend "embree" or "tsdf").
    mode : "split" (one RaycastingScene for the real mesh and one for the virtual meshes, any-hit
        `test_occlusions` in each) or "combined" (one scene with all geometries, `cast_rays` with
        the hit's geometry id; rays whose first hit is virtual get a second real-only test).
        benchmarks/bench_transfer.py measures both; "split" was faster (see its output).
    """

    def __init__(self, cfg: VisibilityConfig | None = None, mode: str = "split"):
        self.cfg = cfg or VisibilityConfig()
        if mode not in ("split", "combined"):
            raise ValueError(f"VisibilityTester: mode must be split or combined, got {mode!r}")
        self.mode = mode
        self._real = _SceneState()
        self._virt = _SceneState()
        self._comb = _SceneState()
        self._real_arrays = (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32))
        self._virt_arrays: list[tuple[np.ndarray, np.ndarray]] = []
        self._virt_bounds = np.zeros((0, 2, 3), np.float32)
        self.tsdf = None
        #: number of real-scene rebuilds so far (the real mesh is rebuilt only on version change).
        self.real_builds = 0

    # ------------------------------------------------------------------ scene set-up
    def set_real_mesh(self, mesh, version: int | None = None) -> bool:
        """Use `mesh` (Open3D t/legacy TriangleMesh, world; None = no mesh yet) for real occluders.
        Rebuilds only when `version` (or, without one, the mesh object's identity and size)
        changed. Returns True when rebuilt."""
        if mesh is None:
            key = None
        elif version is not None:
            key = ("v", int(version))
        else:
            v, f = _mesh_arrays(mesh)
            key = ("id", id(mesh), len(v), len(f))
        if key == self._real.key and (self._real.scene is not None or mesh is None):
            return False
        self._real_arrays = _mesh_arrays(mesh)
        self._real = _SceneState(key=key)
        self._comb = _SceneState()
        v, f = self._real_arrays
        if len(f):
            sc = o3d.t.geometry.RaycastingScene()
            _add(sc, v, f)
            self._real.scene = sc
            self._real.n_triangles = len(f)
        self.real_builds += 1
        return True

    def set_virtual_meshes(self, meshes) -> None:
        """Virtual occluders (list of VirtualMesh or mesh types `_mesh_arrays` takes); invisible
        VirtualMesh objects are skipped. Cheap: virtual scenes are small and rebuilt per call
        only when their posed vertices changed."""
        arrays = []
        for m in meshes or []:
            if getattr(m, "visible", True) is False:
                continue
            v, f = _mesh_arrays(m)
            if len(f):
                arrays.append((v, f))
        same = len(arrays) == len(self._virt_arrays) and all(
            a[0].shape == b[0].shape and a[1].shape == b[1].shape and np.array_equal(a[0], b[0])
            and np.array_equal(a[1], b[1])
            for a, b in zip(arrays, self._virt_arrays)
        )
        if same and (self._virt.scene is not None or not arrays):
            return
        self._virt_arrays = arrays
        self._virt = _SceneState()
        self._comb = _SceneState()
        self._virt_bounds = np.array(
            [[v.min(axis=0), v.max(axis=0)] for v, _ in arrays], dtype=np.float32
        ).reshape(-1, 2, 3)
        if arrays:
            sc = o3d.t.geometry.RaycastingScene()
            for v, f in arrays:
                _add(sc, v, f)
            self._virt.scene = sc
            self._virt.n_triangles = sum(len(f) for _, f in arrays)

    def set_tsdf(self, tsdf) -> None:
        """TSDF for the "tsdf" backend (core.reconstruction.tsdf.TSDFView or None)."""
        self.tsdf = tsdf

    @property
    def has_real(self) -> bool:
        if self.cfg.backend == "tsdf":
            return self.tsdf is not None and self.tsdf.num_blocks > 0
        return self._real.scene is not None

    @property
    def has_virtual(self) -> bool:
        return self._virt.scene is not None

    @property
    def virtual_bounds(self) -> np.ndarray:
        """(O, 2, 3) float32 world AABB (min, max) of each virtual object."""
        return self._virt_bounds

    def near_virtual(self, points: np.ndarray, reach: float) -> np.ndarray:
        """(M,) bool: point within `reach` metres of some virtual object's bounding box (rays of
        that length can hit it). points : (M, 3) float32 world."""
        p = np.asarray(points, np.float32).reshape(-1, 3)
        out = np.zeros(len(p), bool)
        for lo, hi in self._virt_bounds:
            d = np.maximum(np.maximum(lo - p, p - hi), 0.0)
            out |= (d * d).sum(axis=1) <= reach * reach
        return out

    # ------------------------------------------------------------------ queries
    def test(
        self, origins: np.ndarray, dirs: np.ndarray, max_length: float = 0.10,
        real: bool = True, virtual: bool = True,
    ) -> tuple[np.ndarray, np.ndarray]:
        """origins, dirs : (R, 3) float32 world (dirs unit); max_length : metres.
        Returns (blocked_real (R,) bool, blocked_virtual (R,) bool). A flag not asked for
        (`real=False` / `virtual=False`), or whose scene is empty, is all False.
        Non-finite rays are never blocked."""
        o = np.ascontiguousarray(origins, dtype=np.float32).reshape(-1, 3)
        d = np.ascontiguousarray(dirs, dtype=np.float32).reshape(-1, 3)
        if o.shape != d.shape:
            raise ValueError(f"VisibilityTester.test: origins {o.shape} and dirs {d.shape} differ")
        n = len(o)
        br = np.zeros(n, bool)
        bv = np.zeros(n, bool)
        if n == 0:
            return br, bv
        finite = np.isfinite(o).all(axis=1) & np.isfinite(d).all(axis=1)
        if not finite.all():
            idx = np.flatnonzero(finite)
            r2, v2 = self.test(o[idx], d[idx], max_length, real, virtual)
            br[idx], bv[idx] = r2, v2
            return br, bv
        L = float(max_length)
        if self.cfg.backend == "tsdf":
            if real and self.tsdf is not None:
                br = march_tsdf(self.tsdf, o, d, L)
            if virtual and self._virt.scene is not None:
                bv = self._virt.scene.test_occlusions(_rays(o, d), tfar=L).numpy().astype(bool)
            return br, bv
        if self.mode == "combined" and real and virtual and self._real.scene is not None and self._virt.scene is not None:
            return self._test_combined(o, d, L)
        rays = None
        if real and self._real.scene is not None:
            rays = _rays(o, d)
            br = self._real.scene.test_occlusions(rays, tfar=L).numpy().astype(bool)
        if virtual and self._virt.scene is not None:
            rays = _rays(o, d) if rays is None else rays
            bv = self._virt.scene.test_occlusions(rays, tfar=L).numpy().astype(bool)
        return br, bv

    def test_packed(self, rays: np.ndarray, max_length: float, real: bool) -> np.ndarray:
        """Fast path for the sampler: one flag per ray from one scene, no input checks.

        rays : (R, 6) float32 C-contiguous (origin xyz, unit direction xyz), all finite (the
        caller guarantees it); max_length : metres; real : True = blocked by the real scene
        (Embree mesh, or the TSDF marcher for the "tsdf" backend), False = by the virtual
        meshes. Returns (R,) bool (all False when that scene is empty). Same flags as `test`."""
        n = len(rays)
        L = float(max_length)
        if n == 0:
            return np.zeros(0, bool)
        if real and self.cfg.backend == "tsdf":
            if self.tsdf is None:
                return np.zeros(n, bool)
            return march_tsdf(self.tsdf, rays[:, :3], rays[:, 3:], L)
        sc = self._real.scene if real else self._virt.scene
        if sc is None:
            return np.zeros(n, bool)
        r = np.ascontiguousarray(rays, dtype=np.float32)
        return sc.test_occlusions(o3c.Tensor.from_numpy(r), tfar=L).numpy()

    def _test_combined(self, o, d, L):
        if self._comb.scene is None:
            sc = o3d.t.geometry.RaycastingScene()
            _add(sc, *self._real_arrays)  # geometry id 0 = real
            for v, f in self._virt_arrays:
                _add(sc, v, f)
            self._comb.scene = sc
        r = self._comb.scene.cast_rays(_rays(o, d))
        t = r["t_hit"].numpy()
        gid = r["geometry_ids"].numpy()
        hit = t <= L
        br = hit & (gid == 0)
        bv = hit & (gid != 0)
        # first hit virtual: a real occluder may still lie behind it within L
        idx = np.flatnonzero(bv)
        if len(idx):
            br[idx] = self._real.scene.test_occlusions(_rays(o[idx], d[idx]), tfar=L).numpy().astype(bool)
        # first hit real: a virtual occluder may lie behind it within L
        idx = np.flatnonzero(br & ~bv)
        if len(idx):
            bv[idx] = self._virt.scene.test_occlusions(_rays(o[idx], d[idx]), tfar=L).numpy().astype(bool)
        return br, bv

    def first_hit(self, origins: np.ndarray, dirs: np.ndarray, max_length: float) -> tuple[np.ndarray, np.ndarray]:
        """Closest real-scene hit (Embree mesh): (t (R,) float32 metres, inf = none within
        max_length; hit (R,) bool)."""
        o = np.ascontiguousarray(origins, np.float32).reshape(-1, 3)
        d = np.ascontiguousarray(dirs, np.float32).reshape(-1, 3)
        if self._real.scene is None or len(o) == 0:
            return np.full(len(o), np.inf, np.float32), np.zeros(len(o), bool)
        t = self._real.scene.cast_rays(_rays(o, d))["t_hit"].numpy().astype(np.float32)
        hit = t <= max_length
        t[~hit] = np.inf
        return t, hit

    def raycast_real_depth(self, intr: Intrinsics, world_from_camera: np.ndarray) -> np.ndarray:
        """(H, W) float32 camera-z depth of the real mesh from a pinhole camera, 0 = no surface."""
        return primary_raycast(self._real.scene, intr, world_from_camera)["depth"]


def march_tsdf(tsdf, origins: np.ndarray, dirs: np.ndarray, max_length: float,
               step: float | None = None) -> np.ndarray:
    """Reference real-occlusion test on a TSDF (core.reconstruction.tsdf.TSDFView).

    Steps along each ray from t = 0 to max_length (metres) every `step` metres (default half a
    voxel) and reports a hit at the first sign change + -> - between consecutive observed samples
    of the trilinear TSDF. Unobserved space is free. origins, dirs : (R, 3) float32 world.
    Returns blocked (R,) bool."""
    o = np.asarray(origins, np.float32).reshape(-1, 3)
    d = np.asarray(dirs, np.float32).reshape(-1, 3)
    n = len(o)
    out = np.zeros(n, bool)
    if n == 0 or tsdf is None or tsdf.num_blocks == 0:
        return out
    h = float(step) if step else MARCH_STEP_VOXELS * tsdf.voxel_size
    ts = np.arange(0.0, max_length + 0.5 * h, h, dtype=np.float32)
    ts[-1] = min(ts[-1], max_length)
    S = len(ts)
    chunk = max(1, MARCH_CHUNK // S)
    for a in range(0, n, chunk):
        oo, dd = o[a:a + chunk], d[a:a + chunk]
        pts = oo[:, None, :] + ts[None, :, None] * dd[:, None, :]
        val, ok = tsdf.sample(pts.reshape(-1, 3))
        val = val.reshape(len(oo), S)
        ok = ok.reshape(len(oo), S)
        cross = ok[:, :-1] & ok[:, 1:] & (val[:, :-1] > 0) & (val[:, 1:] <= 0)
        out[a:a + chunk] = cross.any(axis=1)
    return out


def camera_rays(intr: Intrinsics, world_from_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel primary rays: (origins (H, W, 3), dirs (H, W, 3)) float32 world, dirs scaled so
    that t equals camera z (depth)."""
    h, w = intr.height, intr.width
    # the camera rays in float32, or in float64 where the intrinsics hold numpy float64 values
    # (as numpy promotes them: the validation cameras' focal length is one)
    dc = geometry.camera_rays(intr, np.result_type(np.float32, intr.cx, intr.fx, intr.cy, intr.fy).type)
    T = np.asarray(world_from_camera, np.float64)
    dw = (dc @ T[:3, :3].T.astype(np.float32)).astype(np.float32)
    ow = np.broadcast_to(T[:3, 3].astype(np.float32), (h, w, 3))
    return np.ascontiguousarray(ow), np.ascontiguousarray(dw)


def primary_raycast(scene_or_meshes, intr: Intrinsics, world_from_camera: np.ndarray) -> dict:
    """Render meshes from a pinhole camera with Embree.

    scene_or_meshes : an Open3D RaycastingScene, a mesh, a list of meshes (any type `_mesh_arrays`
    takes) or None. Returns dict: depth (H, W) float32 camera z metres (0 = none), points (H, W, 3)
    float32 world, normals (H, W, 3) float32 world unit facing the camera, valid (H, W) bool,
    geometry_ids (H, W) int64 (-1 = none)."""
    h, w = intr.height, intr.width
    if isinstance(scene_or_meshes, o3d.t.geometry.RaycastingScene):
        scene = scene_or_meshes
    else:
        meshes = scene_or_meshes if isinstance(scene_or_meshes, (list, tuple)) and not (
            isinstance(scene_or_meshes, tuple) and len(scene_or_meshes) == 2
            and isinstance(scene_or_meshes[0], np.ndarray)) else [scene_or_meshes]
        scene = o3d.t.geometry.RaycastingScene()
        any_geo = False
        for m in meshes:
            if m is None:
                continue
            any_geo |= _add(scene, *_mesh_arrays(m)) is not None
        if not any_geo:
            scene = None
    out = {
        "depth": np.zeros((h, w), np.float32),
        "points": np.zeros((h, w, 3), np.float32),
        "normals": np.zeros((h, w, 3), np.float32),
        "valid": np.zeros((h, w), bool),
        "geometry_ids": np.full((h, w), -1, np.int64),
    }
    if scene is None:
        return out
    o, d = camera_rays(intr, world_from_camera)
    r = scene.cast_rays(_rays(o.reshape(-1, 3), d.reshape(-1, 3)))
    t = r["t_hit"].numpy().reshape(h, w).astype(np.float32)
    valid = np.isfinite(t) & (t > 0)
    n = r["primitive_normals"].numpy().reshape(h, w, 3).astype(np.float32)
    flip = (n * d).sum(axis=-1) > 0
    n[flip] *= -1.0
    nn = np.linalg.norm(n, axis=-1, keepdims=True)
    n = n / np.maximum(nn, TOL.unit_norm_min)
    tt = np.where(valid, t, 0.0).astype(np.float32)
    out["depth"] = tt
    out["points"] = np.where(valid[..., None], o + d * tt[..., None], 0.0).astype(np.float32)
    out["normals"] = np.where(valid[..., None], n, 0.0).astype(np.float32)
    out["valid"] = valid
    gid = r["geometry_ids"].numpy().reshape(h, w).astype(np.int64)
    out["geometry_ids"] = np.where(valid, gid, -1)
    return out

