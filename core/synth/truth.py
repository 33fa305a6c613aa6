"""Ground truth of the synthetic sequences for the tests and benchmarks of other stages (world =
first camera frame): the light (`light_sh`, and `probe_light_sh` as a probe above the table would
record it), the geometry (`scene_geometry`, `scene_meshes`, `floor_plane`), the true surface at
each pixel (`surface_truth`), and the static room's transfer, computed once and cached on disk.
"""

from __future__ import annotations

import functools
import hashlib
import os
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from core.frames import Intrinsics
from core.light import sh
from core.synth import light as SL
from core.synth import render as SR
from core.synth import room as SS
from core.synth.sequences import _SPEC, _check, cache_root, has_lamp, light_scale, light_spec


def light_sh(name: str, frame: int, frames: int, albedo: str = "uniform") -> np.ndarray:
    """(16, 3) float64 ground-truth SH light (world frame) at `frame` of a `frames`-long sequence.
    Scaled per albedo variant as `light_scale` says (the brightest diffuse surface BRIGHTEST linear,
    BRIGHTEST_LAMP with a lamp)."""
    _check(name, albedo)
    return _project_cached(light_spec(name, frame, frames), light_scale(albedo, name)).copy()


@functools.lru_cache(maxsize=64)
def _project_cached(spec: SL.AreaSky, scale: float) -> np.ndarray:
    return SL.project_world(spec, SS.WORLD_FROM_ROOM, scale)


#: room-frame point (metres) where `probe_light_sh` puts its light probe: 10 cm above the middle of
#: the table top, where the demo's virtual objects stand.
PROBE_ROOM = (0.0, 0.4, 0.85)
#: directions of the probe's quadrature.
_PROBE_DIRS = 20000


def _probe_free_in(scene, probe_room, n_dirs: int) -> tuple[np.ndarray, np.ndarray]:
    """World directions (N, 3) of a Fibonacci quadrature and which of them (N,) bool escape
    `scene` (open3d RaycastingScene, unbounded rays) from `probe_room` (room frame)."""
    d_w = SR.fibonacci_sphere(n_dirs).astype(np.float64)
    origin = (SS.WORLD_FROM_ROOM @ np.r_[np.asarray(probe_room, np.float64), 1.0])[:3]
    rays = np.c_[np.repeat(origin[None], len(d_w), 0), d_w].astype(np.float32)
    free = ~scene.test_occlusions(o3d.core.Tensor(rays)).numpy().astype(bool)
    return d_w, free


@functools.lru_cache(maxsize=8)
def _probe_free_static(probe_room: tuple[float, float, float], n_dirs: int):
    return _probe_free_in(SR.make_scene(_static_mesh_world()), probe_room, n_dirs)


def probe_light_sh(name: str, frames: int, albedo: str = "uniform", probe_room=PROBE_ROOM,
                   scene=None, n_dirs: int = _PROBE_DIRS) -> np.ndarray:
    """(frames, 16, 3) float64 SH (world frame) of the light as a light probe at `probe_room`
    (room frame) records it in each frame: `light_sh`'s light with every direction that `scene`
    (an open3d RaycastingScene; default the static room) blocks from there set to zero. The
    renderer has no interreflection, so walls are black to it.

    This is the incident light a virtual object at that place receives, what a mirror ball or a
    fisheye camera there would measure, and what an estimate from the room's surfaces can recover
    where walls that are never in view cut the distant light. `light_sh` is the distant light
    with nothing in the way."""
    _check(name, albedo, frames)
    if scene is None:
        d_w, free = _probe_free_static(tuple(float(v) for v in probe_room), int(n_dirs))
    else:
        d_w, free = _probe_free_in(scene, probe_room, n_dirs)
    d_room = d_w @ SS.WORLD_FROM_ROOM[:3, :3]
    out = np.empty((frames, 16, 3))
    for f in range(frames):
        vals = SL.radiance_room(light_spec(name, f, frames), d_room) * free[:, None]
        out[f] = sh.project(vals, d_w, 4 * np.pi / len(d_w))
    return out * light_scale(albedo, name)


def _dynamic_mesh(frame: int, frames: int) -> SS.Mesh:
    pose = SS.WORLD_FROM_ROOM @ SS.drop_room_from_object(frame, frames)
    return SS.dropped_box_object_mesh().transformed(pose)


@functools.lru_cache(maxsize=1)
def _static_mesh_world() -> SS.Mesh:
    return SS.static_room_mesh().transformed(SS.WORLD_FROM_ROOM)


def scene_geometry(name: str, frame: int = 0, frames: int = 300) -> SS.Mesh:
    """World-frame triangle soup (core.synth.room.Mesh: vertices, normals, triangles, tri_part)
    of the scene at `frame` (the dropped box included in `dynamic`)."""
    _check(name)
    m = _static_mesh_world()
    if _SPEC[name][2]:
        m = SS.Mesh.concat([m, _dynamic_mesh(frame, frames)])
    if has_lamp(name):
        m = SS.Mesh.concat([m, lamp_mesh_world()])
    return m


def lamp_mesh_world() -> SS.Mesh:
    """The `emitter` sequence's lamp ball (core.synth.room.lamp_mesh), world frame."""
    return SS.lamp_mesh().transformed(SS.WORLD_FROM_ROOM)


def lamp_centre_world() -> np.ndarray:
    """(3,) float64 world position of the `emitter` sequence's lamp."""
    return SS.WORLD_FROM_ROOM[:3, :3] @ np.asarray(SS.LAMP_CENTRE) + SS.WORLD_FROM_ROOM[:3, 3]


def scene_meshes(name: str, frame: int = 0, frames: int = 300, albedo: str = "uniform"):
    """open3d.t.geometry.TriangleMesh of the scene at `frame`, world frame, with vertex "normals"
    (float32), triangle "albedo" (float32 linear RGB) and triangle "part" (int32 id into
    core.synth.room.PARTS)."""
    m = scene_geometry(name, frame, frames)
    alb = SS.albedo_table(albedo)
    t = o3d.t.geometry.TriangleMesh()
    t.vertex.positions = o3d.core.Tensor(m.vertices)
    t.vertex.normals = o3d.core.Tensor(m.normals)
    t.triangle.indices = o3d.core.Tensor(m.triangles)
    t.triangle.albedo = o3d.core.Tensor(alb[m.tri_part])
    t.triangle.part = o3d.core.Tensor(m.tri_part.astype(np.int32))
    return t


def floor_plane() -> tuple[np.ndarray, float]:
    """Ground-truth floor plane in the world frame (the same for every sequence): (normal (3,)
    float64 unit, pointing up into the room; offset d) with normal . x + d = 0 on the floor."""
    return SS.floor_plane_world()


@dataclass
class _Static:
    mesh: SS.Mesh
    scene: object
    T: np.ndarray
    Tt: np.ndarray
    bits: np.ndarray
    dirs: np.ndarray
    clusters: SR.DirectionClusters


@functools.lru_cache(maxsize=1)
def _static_state() -> _Static:
    mesh = _static_mesh_world()
    dirs = SR.fibonacci_sphere(SR.K_TRANSFER)
    h = hashlib.sha1()
    for a in (mesh.vertices, mesh.normals, mesh.triangles, dirs):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(repr(SR.ORIGIN_OFFSET).encode())
    path = cache_root() / f"_transfer-{h.hexdigest()[:16]}.npz"
    scene = SR.make_scene(mesh)
    if path.exists():
        with np.load(path) as z:
            T, bits = z["T"], z["bits"]
    else:
        T, bits = SR.transfer([scene], mesh.vertices, mesh.normals, dirs)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.npz")
        np.savez(tmp, T=T, bits=bits)
        os.replace(tmp, path)
    return _Static(
        mesh, scene, T, np.ascontiguousarray(T.T), bits, dirs, SR.DirectionClusters.build(dirs)
    )


def surface_truth(intr: Intrinsics, world_from_camera: np.ndarray):
    """The static room's true surface seen from `world_from_camera` (the renderer's primary hits;
    not `dynamic`'s moving object): (points (H, W, 3) float32 world, unit normals (H, W, 3)
    float32 world, vertex normals interpolated as the renderer shades, hit (H, W) bool). Pixels
    without a hit have points and normals 0."""
    st = _static_state()
    p = SR.primary([st.scene], intr, world_from_camera)
    hit = p.layer == 0
    idx = np.flatnonzero(hit)
    rays = SR.camera_rays(intr, world_from_camera)[idx]
    pts = np.zeros((len(hit), 3), np.float32)
    nrm = np.zeros((len(hit), 3), np.float32)
    pts[idx] = rays[:, :3] + p.depth[idx, None] * rays[:, 3:]
    tri = st.mesh.triangles[p.prim[idx]]
    n = sum(st.mesh.normals[tri[:, j]] * p.bary[idx, j:j + 1] for j in range(3))
    nrm[idx] = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    h, w = intr.height, intr.width
    return pts.reshape(h, w, 3), nrm.reshape(h, w, 3), hit.reshape(h, w)
