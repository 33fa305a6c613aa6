"""The generator of the synthetic sequences: each frame rendered from the true light and geometry
(core.synth.truth, core.synth.render) with sensor noise, written as a native recording with
groundtruth.txt and light.json (`generate`), and generated once into the on-disk cache
(`ensure_sequence`).
"""

from __future__ import annotations

import json
import os
import shutil
import time
import zlib
from pathlib import Path

import numpy as np
from tqdm import tqdm

from core.frames import RGBDFrame
from core.io.recordings import RecordingWriter
from core.synth import render as SR
from core.synth import room as SS
from core.synth.sequences import (
    _SPEC,
    ALBEDOS,
    DEPTH_SCALE,
    LAMP_RGB,
    SEQUENCES,
    VERSION,
    _check,
    cache_root,
    camera_pose,
    has_lamp,
    intrinsics_for,
)
from core.synth.truth import (
    _dynamic_mesh,
    _static_state,
    floor_plane,
    lamp_mesh_world,
    light_sh,
)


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
        self.lamp = None
        if has_lamp(name):
            obj = lamp_mesh_world()
            self.lamp = (SR.make_scene(obj), obj, np.zeros((16, len(obj.vertices)), np.float32))
        self.depth_model = SR.KinectDepthModel()
        self.colour_noise = SR.ColourNoise()

    def _layers(self, frame: int):
        st = self.st
        if self.lamp is not None:
            # the lamp is seen (and gives depth) but lets the light through: the distant light
            # stands for its glow, so it casts no shadow of its own
            osc, obj, Tz = self.lamp
            return [st.scene, osc], [st.mesh, obj], [st.Tt, Tz], ("lamp",)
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
        if self.lamp is not None:
            lin.reshape(-1, 3)[p.layer == 1] = np.asarray(LAMP_RGB, np.float32)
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
            "generator": "core.synth",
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
