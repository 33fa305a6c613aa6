"""Synthetic RGB-D sequences with exact ground truth (docs/DESIGN.md section 4, `probeless synth`).

A procedural room (core.synth.room), an animated area light + dim sky projected into 16 SH
coefficients (core.synth.light), colour rendered from those 16 coefficients with visibility-aware
diffuse transfer traced by Open3D RaycastingScene independently of the project's sampler, and depth
with a Kinect v1 noise model (core.synth.render). Written as a native recording through
core.io.recordings.RecordingWriter with groundtruth.txt (first pose identity) and light.json (world =
first camera frame).

Public API: `SEQUENCES`, `ALBEDOS`, `generate`, `ensure_sequence`, and the truth for tests of other
stages: `camera_pose`, `light_sh`, `scene_geometry`, `scene_meshes`, `floor_plane`,
`intrinsics_for`.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import time
import zlib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import open3d as o3d
from tqdm import tqdm

from core.frames import Intrinsics, RGBDFrame
from core.io.recordings import RecordingWriter
from core.light import sh
from core.synth import light as SL
from core.synth import render as SR
from core.synth import room as SS

#: bump when the generator's output changes (invalidates cached sequences).
VERSION = 3

#: the seven sequences: name -> one-line description (camera / light / geometry).
SEQUENCES: dict[str, str] = {
    "static": "still camera, still light, static geometry (for flicker)",
    "light-move": "still camera, area light circling, static geometry",
    "cam-move": "smooth camera arc, still light, static geometry",
    "both-move": "smooth camera arc, area light circling, static geometry",
    "dynamic": "smooth camera arc, still light, a box drops onto the table mid-sequence",
    "handheld": "jittery hand-held camera, still light, static geometry",
    "light-switch": "still camera, area light switched off and on again (dim sky stays)",
}
#: camera path, light animation and moving object of each sequence.
_SPEC = {
    "static": ("still", "still", False),
    "light-move": ("still", "circle", False),
    "cam-move": ("arc", "still", False),
    "both-move": ("arc", "circle", False),
    "dynamic": ("arc", "still", True),
    "handheld": ("handheld", "still", False),
    "light-switch": ("still", "switch", False),
}
ALBEDOS = ("uniform", "varied")

#: brightest diffuse surface (highest albedo channel, facing the light, unoccluded), linear.
BRIGHTEST = 0.8
#: period of the circling area light, seconds (light-move, both-move).
LIGHT_PERIOD = 10.0
#: light-switch: the area light is off for frames [0.35 N, 0.65 N).
SWITCH_WINDOW = (0.35, 0.65)
#: depth_scale of the written recordings (uint16 millimetres).
DEPTH_SCALE = 1000.0

ROOT = Path(__file__).resolve().parent.parent


def cache_root() -> Path:
    """Folder of cached sequences: $PROBELESS_SYNTH_CACHE or <repo>/.cache/synth."""
    env = os.environ.get("PROBELESS_SYNTH_CACHE")
    return Path(env) if env else ROOT / ".cache" / "synth"


def _check(name: str, albedo: str = "uniform", frames: int = 1, size=(640, 480)) -> None:
    if name not in SEQUENCES:
        raise ValueError(f"unknown synthetic sequence {name!r}; known: {', '.join(SEQUENCES)}")
    if albedo not in ALBEDOS:
        raise ValueError(f"albedo must be one of {ALBEDOS}, got {albedo!r}")
    if not (isinstance(frames, (int, np.integer)) and frames >= 1):
        raise ValueError(f"frames must be an integer >= 1, got {frames!r}")
    if len(size) != 2 or not all(isinstance(s, (int, np.integer)) and s >= 8 for s in size):
        raise ValueError(f"size must be (width, height) integers >= 8, got {size!r}")


def intrinsics_for(size: tuple[int, int]) -> Intrinsics:
    """Kinect-like pinhole: fx = fy = 525 px at 640x480, scaled with the image; centred."""
    w, h = int(size[0]), int(size[1])
    return Intrinsics(525.0 * w / 640.0, 525.0 * h / 480.0, (w - 1) / 2.0, (h - 1) / 2.0, w, h)


def camera_pose(name: str, frame: int, seed: int = 0) -> np.ndarray:
    """(4, 4) float64 ground-truth world_from_camera of `frame` (identity at frame 0)."""
    _check(name)
    T = SS.WORLD_FROM_ROOM @ SS.room_from_camera(_SPEC[name][0], frame / SS.FPS, seed)
    if frame == 0:
        T = np.eye(4)  # exact (the product is identity to rounding)
    return T


def area_on(name: str, frame: int, frames: int) -> bool:
    """Whether the area light is on at `frame` (False only inside light-switch's off window)."""
    if _SPEC[name][1] != "switch":
        return True
    a = max(1, int(SWITCH_WINDOW[0] * frames))
    b = max(int(round(SWITCH_WINDOW[1] * frames)), a + 1)
    return not (a <= frame < b)


def _light_spec(name: str, frame: int, frames: int) -> SL.AreaSky:
    spec = SL.AreaSky()
    kind = _SPEC[name][1]
    if kind == "circle":
        spec = replace(spec, azimuth=spec.azimuth + 2 * np.pi * (frame / SS.FPS) / LIGHT_PERIOD)
    if not area_on(name, frame, frames):
        spec = replace(spec, area_on=0.0)
    return spec


@functools.lru_cache(maxsize=4)
def _light_scale(albedo: str) -> float:
    l0 = SL.project_world(SL.AreaSky(), SS.WORLD_FROM_ROOM)
    return BRIGHTEST / (float(SS.albedo_table(albedo).max()) * SL.peak_unoccluded(l0))


def light_sh(name: str, frame: int, frames: int, albedo: str = "uniform") -> np.ndarray:
    """(16, 3) float64 ground-truth SH light (world frame) at `frame` of a `frames`-long sequence.
    Scaled per albedo variant so the brightest diffuse surface is BRIGHTEST linear."""
    _check(name, albedo)
    return _project_cached(_light_spec(name, frame, frames), albedo).copy()


@functools.lru_cache(maxsize=64)
def _project_cached(spec: SL.AreaSky, albedo: str) -> np.ndarray:
    return SL.project_world(spec, SS.WORLD_FROM_ROOM, _light_scale(albedo))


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
        vals = SL.radiance_room(_light_spec(name, f, frames), d_room) * free[:, None]
        out[f] = sh.project(vals, d_w, 4 * np.pi / len(d_w))
    return out * _light_scale(albedo)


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
    return m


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


# ----------------------------------------------------------------------------------------------
# Static transfer (computed once, cached on disk)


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


class _Renderer:
    """Per-sequence frame renderer: reuses primary visibility while camera and geometry stay, and
    the moving object's transfer while it rests."""

    def __init__(self, name: str, albedo: str, frames: int, size, seed: int):
        self.name, self.frames, self.seed, self.albedo_name = name, frames, seed, albedo
        self.intr = intrinsics_for(size)
        self.st = _static_state()
        self.albedo = SS.albedo_table(albedo)
        self.dynamic = _SPEC[name][2]
        self._prim_key = None
        self._prim = None
        self._dyn_key = None
        self._dyn = None
        self.depth_model = SR.KinectDepthModel()
        self.colour_noise = SR.ColourNoise()

    def _layers(self, frame: int):
        st = self.st
        if not self.dynamic:
            return [st.scene], [st.mesh], [st.Tt], ("static",)
        pose = SS.drop_room_from_object(frame, self.frames)
        key = pose.tobytes()
        if key != self._dyn_key:
            obj = _dynamic_mesh(frame, self.frames)
            osc = SR.make_scene(obj)
            T_obj, _ = SR.transfer([st.scene, osc], obj.vertices, obj.normals, st.dirs)
            c = obj.vertices.mean(axis=0)
            r = float(np.linalg.norm(obj.vertices - c, axis=1).max()) + 1e-3
            delta = SR.blocked_delta(
                osc, c, r, st.mesh.vertices, st.mesh.normals, st.bits, st.dirs, st.clusters
            )
            self._dyn = (
                osc,
                obj,
                np.ascontiguousarray(T_obj.T),
                np.ascontiguousarray((st.T + delta).T),
            )
            self._dyn_key = key
        osc, obj, T_obj, T_st = self._dyn
        return [st.scene, osc], [st.mesh, obj], [T_st, T_obj], ("dyn", key)

    def render(self, frame: int, rng: np.random.Generator):
        """-> (colour (H, W, 3) uint8 sRGB, depth (H, W) float32 m, pose (4, 4), light (16, 3),
        clean linear image (H, W, 3) float32)."""
        pose = camera_pose(self.name, frame, self.seed)
        light = light_sh(self.name, frame, self.frames, self.albedo_name)
        scenes, meshes, transfers, gkey = self._layers(frame)
        pkey = (pose.tobytes(), gkey)
        if pkey != self._prim_key:
            self._prim = SR.primary(scenes, self.intr, pose)
            self._prim_key = pkey
        p = self._prim
        h, w = self.intr.height, self.intr.width
        lin = SR.shade(p, meshes, transfers, self.albedo, light, (h, w))
        colour = self.colour_noise.apply(lin, rng)
        depth = self.depth_model.apply(p.depth.reshape(h, w), p.cos_view.reshape(h, w), rng)
        return colour, depth, pose, light, lin


def _rng(name: str, albedo: str, seed: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), zlib.crc32(name.encode()), ALBEDOS.index(albedo)])


def generate(
    name: str,
    out_dir: str | Path,
    albedo: str = "uniform",
    frames: int = 300,
    size: tuple[int, int] = (640, 480),
    seed: int = 0,
    progress: bool = True,
) -> Path:
    """Write sequence `name` as a native recording into `out_dir` (created; must not already hold
    a recording) with groundtruth.txt and light.json, plus synth.json (generation statistics).
    Deterministic from `seed` (sensor noise, hand-held jitter). Returns the folder."""
    _check(name, albedo, frames, size)
    out = Path(out_dir)
    t0 = time.perf_counter()
    r = _Renderer(name, albedo, frames, size, seed)
    t_setup = time.perf_counter() - t0
    rng = _rng(name, albedo, seed)
    n, d = floor_plane()
    meta = {
        "synth": {
            "generator": "core.synth.sequences",
            "version": VERSION,
            "name": name,
            "albedo": albedo,
            "frames": int(frames),
            "size": [int(size[0]), int(size[1])],
            "seed": int(seed),
            "fps": SS.FPS,
            "floor_plane": {"normal": n.tolist(), "offset": d},
            "description": SEQUENCES[name],
        }
    }
    t1 = time.perf_counter()
    with RecordingWriter(out, r.intr, DEPTH_SCALE, sensor="synthetic", meta=meta) as w:
        it = tqdm(range(frames), desc=f"synth {name}-{albedo}", unit="frame", disable=not progress)
        for i in it:
            colour, depth, pose, light, _ = r.render(i, rng)
            w.write(
                RGBDFrame(
                    colour, depth, i / SS.FPS, r.intr, index=i, world_from_camera=pose, light=light
                )
            )
    t_frames = time.perf_counter() - t1
    size_bytes = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    stats = {
        "setup_s": t_setup,
        "frames_s": t_frames,
        "ms_per_frame": 1000.0 * t_frames / frames,
        "bytes": size_bytes,
    }
    (out / "synth.json").write_text(json.dumps(stats, indent=2) + "\n")
    return out


def sequence_dir(name: str, albedo: str, frames: int, size, seed: int) -> Path:
    """Cache folder of a sequence: <cache>/<name>-<albedo>-<frames>-<W>x<H>-s<seed>."""
    return cache_root() / f"{name}-{albedo}-{frames}-{int(size[0])}x{int(size[1])}-s{seed}"


def _complete(path: Path) -> bool:
    try:
        m = json.loads((path / "meta.json").read_text())
    except (OSError, ValueError):
        return False
    return (path / "synth.json").exists() and m.get("synth", {}).get("version") == VERSION


def ensure_sequence(
    name: str,
    albedo: str = "uniform",
    frames: int = 300,
    size: tuple[int, int] = (640, 480),
    seed: int = 0,
    progress: bool = True,
) -> Path:
    """Generate into the cache once (temp folder renamed when complete) and return the folder."""
    _check(name, albedo, frames, size)
    final = sequence_dir(name, albedo, frames, size, seed)
    if _complete(final):
        return final
    if final.exists():
        shutil.rmtree(final)  # older generator version or an interrupted foreign write
    tmp = final.with_name(f".{final.name}.tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    generate(name, tmp, albedo, frames, size, seed, progress)
    try:
        os.rename(tmp, final)
    except OSError:
        if not _complete(final):  # nobody else finished it: a real error
            raise
        shutil.rmtree(tmp)  # another process won the race
    return final
