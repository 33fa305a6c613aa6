"""The reconstruction of the real room, one frame at a time (KinectFusion style, Open3D's tensor
API): track the frame against the model (core.reconstruction.tracking), fuse it into the TSDF
volume (core.reconstruction.fusion), raycast the model from the new pose and upsample the maps
to the frame's resolution (core.reconstruction.raycast); plus the model's mesh, its floor, and
save / load.

Data form: frames (core.frames.RGBDFrame) at the reconstruction's intrinsics; poses
world_from_camera (4, 4) float64, the world being the first frame's camera (identity) unless
poses are given; tracking works on the frame downsampled to `tracking_scale`.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d

from core.config import ReconstructionConfig
from core.frames import SRGB8_TO_LINEAR, FrameError, Intrinsics, RGBDFrame
from core.geometry import is_rigid
from core.reconstruction.anchors import pose_distance
from core.reconstruction.device import ReconstructionError, resolve_device
from core.reconstruction.floor import detect_floor
from core.reconstruction.fusion import TSDFVolume
from core.reconstruction.raycast import UPSAMPLE_DEPTH_JUMP, CastView, Raycaster, RaycastMaps
from core.reconstruction.tracking import Tracker
from core.reconstruction.tsdf import TSDFView
from core.reconstruction.warp import CARRY_MAX_ROTATION_DEG, CARRY_MAX_TRANSLATION

#: a frame needs at least this fraction of valid depth pixels to be tracked or integrated.
MIN_VALID_DEPTH_FRACTION = 0.02
#: a raycast deferred to its schedule slot (`process(raycast=False)`) is carried across at most
#: this many fusions since it was cast
MAX_DEFERRED_FUSIONS = 1


@dataclass
class TrackResult:
    """state : "initial" | "tracking" | "lost" | "recovered".
    world_from_camera : (4, 4) float64; for a lost frame the last good pose.
    maps : raycast from world_from_camera.  ms : per-stage milliseconds.
    info : diagnostics (fitness, inlier_rmse, reason of a failure, blocks, ...)."""

    state: str
    world_from_camera: np.ndarray
    maps: RaycastMaps
    ms: dict
    info: dict = field(default_factory=dict)


def _ms_since(t: float) -> float:
    """Milliseconds since time.perf_counter() was `t`."""
    return (time.perf_counter() - t) * 1e3


def downsample_depth(depth: np.ndarray, k: int, max_jump: float) -> np.ndarray:
    """(H, W) float32 metres -> (H//k, W//k): mean of each k x k block when all its pixels are
    valid and within `max_jump` metres of each other, else 0. Pixel-centre exact for
    `Intrinsics.scaled(1/k)`."""
    if k == 1:
        return depth
    h, w = depth.shape[0] // k * k, depth.shape[1] // k * k
    parts = [depth[i:h:k, j:w:k] for i in range(k) for j in range(k)]
    mx = parts[0].copy()
    mn = parts[0].copy()
    sm = parts[0].astype(np.float32)
    for q in parts[1:]:
        np.maximum(mx, q, out=mx)
        np.minimum(mn, q, out=mn)
        sm = sm + q
    ok = (mn > 0) & (mx - mn < max_jump)
    return np.where(ok, sm / np.float32(k * k), 0.0).astype(np.float32)


class Reconstruction:
    """Frame-to-model tracking + TSDF fusion + raycast (see the module docstring).

    Its stages: `tracker` (core.reconstruction.tracking.Tracker: pose, keyframes, anchors),
    `volume` (core.reconstruction.fusion.TSDFVolume: the voxel grid) and `raycaster`
    (core.reconstruction.raycast.Raycaster: the model seen from a pose, its settings `refine`,
    `refine_steps`, `lowres_normals`)."""

    def __init__(self, cfg: ReconstructionConfig, intrinsics: Intrinsics):
        cfg.validate("ReconstructionConfig")
        # Open3D's per-frame INFO / WARNING lines ("Could not generate full range map", the
        # raycast's reallocations): errors only
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        self.cfg = cfg
        self.intrinsics = intrinsics.validate("Reconstruction intrinsics")
        self.device = resolve_device(cfg.device)
        self.intr_low = intrinsics.scaled(cfg.tracking_scale)
        self.volume = TSDFVolume(cfg, intrinsics, self.device)
        self.raycaster = Raycaster(self.volume, cfg, intrinsics, self.intr_low)
        self.tracker = Tracker(cfg, self.intr_low, self.device, self.raycaster.raycast_low)
        self._start()

    # -- state ------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Empty model, no pose."""
        self.volume.reset()
        self.raycaster.reset()
        self.tracker.reset()
        self._start()

    def _start(self) -> None:
        """No frame processed, no mesh extracted."""
        self.frames = 0
        self.integrated = 0
        self.last_integrated = -1  # the frame number (`frames`) last fused into the model
        self._view: CastView | None = None  # the last raycast (carry_raycast)
        self._mesh = None
        self._mesh_wanted = False
        self._mesh_integrated = -1  # `integrated` when the mesh was last extracted
        self.mesh_version = 0
        self.last_mesh_ms = 0.0

    @property
    def vbg(self) -> o3d.t.geometry.VoxelBlockGrid:
        """The voxel grid (`volume.vbg`)."""
        return self.volume.vbg

    @property
    def blocks_full(self) -> bool:
        """Whether a frame found no room for new blocks (`volume.blocks_full`)."""
        return self.volume.blocks_full

    @property
    def pose(self) -> np.ndarray | None:
        """The last good world_from_camera (4, 4) float64, None before the first frame."""
        return self.tracker.pose

    @property
    def keyframes(self):
        """The relocalisation keyframes (core.reconstruction.relocalise.KeyframeDB)."""
        return self.tracker.keyframes

    @property
    def anchors(self):
        """The depth anchors (core.reconstruction.anchors.AnchorSet)."""
        return self.tracker.anchors

    # -- the frame --------------------------------------------------------------------------------
    def process(self, frame: RGBDFrame, pose: np.ndarray | None = None,
                integrate: bool = True, mesh: bool = True, raycast: bool = True) -> TrackResult:
        """Track (or take `pose`, world_from_camera (4,4)), integrate (skipped when lost, or when
        `integrate` is False: the frame's pose still becomes the last good one), raycast, and
        refresh the mesh when it is due (`mesh()`) and `mesh` allows it on this frame. With
        `raycast` False the last raycast may be carried although up to MAX_DEFERRED_FUSIONS
        frames were fused since (a schedule's raycast slot is later; see `_raycast`).

        Never raises on bad frame content (empty / garbage depth): such a frame is "lost" (or, as
        the very first frame, leaves the model empty with state "initial").
        """
        ms = {"track": 0.0, "integrate": 0.0, "raycast": 0.0, "mesh": 0.0}
        t = time.perf_counter()
        depth, color, depth_low, color_low = self._prepare(frame)
        enough = (depth > 0).mean() >= MIN_VALID_DEPTH_FRACTION
        state, world_from_camera, info = self._track(frame, pose, enough, depth_low, color_low)
        ms["track"] = _ms_since(t)

        use = state != "lost" and enough
        if use:
            if integrate or self.integrated == 0:
                t = time.perf_counter()
                info.update(self.volume.integrate(depth, color, world_from_camera))
                ms["integrate"] = _ms_since(t)
                self.integrated += 1
                self.last_integrated = self.frames
            self.tracker.accept(world_from_camera, state, depth_low, color_low, self.frames,
                                relocalised="relocalised_from" in info, tracked=pose is None,
                                timestamp=frame.timestamp)
        else:
            self.tracker.reject(state, world_from_camera)

        t = time.perf_counter()
        maps = self._raycast(new_target=use, info=info, index=frame.index, defer=not raycast)
        ms["raycast"] = _ms_since(t)

        self.frames += 1
        if use and mesh and self._mesh_due():
            self._extract_mesh()
            ms["mesh"] = self.last_mesh_ms
        info["blocks"] = self.volume.blocks()
        return TrackResult(state, self.pose.copy(), maps, ms, info)

    def _prepare(self, frame: RGBDFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Frame -> (depth (H,W) float32 m clipped to [depth_min, depth_max], colour (H,W,3)
        float32 linear, and both at the tracking resolution)."""
        if frame.intrinsics.width != self.intrinsics.width or frame.intrinsics.height != self.intrinsics.height:
            raise FrameError(
                f"frame {frame.index}: {frame.intrinsics.width}x{frame.intrinsics.height} does not "
                f"match the reconstruction's {self.intrinsics.width}x{self.intrinsics.height}"
            )
        d = np.asarray(frame.depth, np.float32)
        d = np.where(np.isfinite(d) & (d >= self.cfg.depth_min) & (d <= self.cfg.depth_max), d, 0)
        depth, color = d.astype(np.float32), SRGB8_TO_LINEAR[frame.color]
        return (depth, color, *self._low(depth, color))

    def _low(self, depth: np.ndarray, color: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Full-resolution depth and colour at the tracking resolution (`intr_low`)."""
        down = self.raycaster.down
        if down == 1:
            return depth, color
        w, h = self.intr_low.width, self.intr_low.height
        if down:
            dl = downsample_depth(depth, down, UPSAMPLE_DEPTH_JUMP * self.cfg.voxel_size)
            dl = dl[:h, :w]
        else:
            dl = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
        cl = cv2.resize(color, (w, h), interpolation=cv2.INTER_AREA)
        return np.ascontiguousarray(dl), np.ascontiguousarray(cl)

    def _track(self, frame: RGBDFrame, given: np.ndarray | None, enough: bool,
               depth_low: np.ndarray, color_low: np.ndarray) -> tuple[str, np.ndarray, dict]:
        """The frame's (state, world_from_camera, info): the `given` pose (a rigid 4x4, else
        ValueError), the last pose for a model's first frame, else tracked against the model;
        "lost" without enough valid depth."""
        info: dict = {}
        if given is not None:
            pose = np.asarray(given, np.float64)
            if not is_rigid(pose):
                raise ValueError(f"frame {frame.index}: given pose is not a rigid 4x4 transform")
            state = "initial" if self.integrated == 0 else "tracking"
            if not enough:
                state, info["reason"] = "lost", "too little valid depth"
            return state, pose, info
        if self.integrated == 0 or self.tracker.target is None:
            if not enough:
                info["reason"] = "too little valid depth"
            return "initial", np.eye(4) if self.pose is None else self.pose.copy(), info
        if not enough:
            info["reason"] = "too little valid depth"
            return "lost", self.pose.copy(), info
        return self.tracker.track(depth_low, color_low, frame.timestamp)

    def _raycast(self, new_target: bool, info: dict, index: int, defer: bool = False) -> RaycastMaps:
        """The model seen from the last good pose, at the frame's resolution; with `new_target`
        its low-resolution raycast becomes the next frame's odometry target. When nothing was
        fused since the last raycast (with `defer`, at most MAX_DEFERRED_FUSIONS frames), with
        `carry_raycast`, that raycast's maps warped to the pose (core.reconstruction.warp) while
        the camera is near where it was cast, and the target those maps shrunk to the tracking
        resolution (info["raycast_from"]: the index of the frame it was cast on, `index` being
        this one's)."""
        pose, view = self.pose, self._view
        if self._carry_ok(view, pose, defer):
            info["raycast_from"] = view.frame
            maps = self.raycaster.carry(view, pose)
            if new_target:  # the carried maps at the tracking resolution
                rc = self.raycaster
                dl, _, cl, vl = rc.shrink(maps, pose) if rc.down else rc.carry_low(view, pose)
                self.tracker.set_target(dl, cl, vl)
            return maps
        dl, nl, cl, vl = self.raycaster.raycast_low(pose)
        if new_target:
            self.tracker.set_target(dl, cl, vl)
        maps = self.raycaster.upsample(dl, nl, cl, vl, pose)
        self._view = CastView(maps, pose.copy(), self.integrated, int(index))
        return maps

    def _carry_ok(self, view: CastView | None, pose: np.ndarray, defer: bool = False) -> bool:
        """Whether the last raycast can stand in for one from `pose` (see `_raycast`): nothing
        fused since it was cast, or with `defer` at most MAX_DEFERRED_FUSIONS frames."""
        if not self.cfg.carry_raycast or view is None:
            return False
        behind = self.integrated - view.integrated
        if behind > (MAX_DEFERRED_FUSIONS if defer else 0):
            return False
        t, r = pose_distance(view.pose, pose)
        return t <= CARRY_MAX_TRANSLATION and math.degrees(r) <= CARRY_MAX_ROTATION_DEG

    # -- the model --------------------------------------------------------------------------------
    def _mesh_due(self) -> bool:
        """Whether `mesh()` was asked for and `mesh_every` frames were fused since it was
        extracted (the model changes only by fusion: a frame that fuses nothing would give the
        same mesh again)."""
        return self._mesh_wanted and self.integrated - self._mesh_integrated >= self.cfg.mesh_every

    def _extract_mesh(self) -> None:
        t = time.perf_counter()
        self._mesh = self.volume.extract_mesh()
        self._mesh_integrated = self.integrated
        self.mesh_version += 1
        self.last_mesh_ms = (time.perf_counter() - t) * 1e3

    def mesh(self, refresh: bool = True) -> o3d.t.geometry.TriangleMesh:
        """Triangle mesh of the model (world), refreshed after every `mesh_every` fused frames
        from the first call on (extraction time in `last_mesh_ms` and in `TrackResult.ms["mesh"]`);
        with `refresh` False a due refresh waits (the first extraction does not)."""
        self._mesh_wanted = True
        if self._mesh is None or refresh and self._mesh_due():
            self._extract_mesh()
        return self._mesh

    def floor(self, up_hint: np.ndarray | None = None):
        """core.reconstruction.floor.detect_floor on the model's mesh vertices (world):
        FloorPlane | None. up_hint defaults to the first camera's -y (world -y); the normal faces
        the last pose."""
        m = self.mesh()
        if "positions" not in m.vertex or m.vertex.positions.shape[0] == 0:
            return None
        pts = m.vertex.positions.cpu().numpy()
        centre = None if self.pose is None else self.pose[:3, 3]
        return detect_floor(pts, up_hint=up_hint, camera_centre=centre)

    def tsdf_view(self, with_color: bool = False) -> TSDFView:
        """Numpy snapshot of the TSDF blocks (re-fetch after every integrate)."""
        return self.volume.tsdf_view(with_color)

    def memory_bytes(self) -> int:
        """Bytes held by the voxel grid, bounded by `block_count` whatever the scene."""
        return self.volume.memory_bytes()

    # -- persistence ------------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """Write the voxel grid (vbg.npz), the last pose (state.json), the relocalisation keyframes
        (keyframes.npz) and the depth anchors (anchors.npz, when there are any) into `path`."""
        p = Path(path)
        p.mkdir(parents=True, exist_ok=True)
        self.vbg.save(str(p / "vbg.npz"))
        prev = self.tracker.prev_pose
        state = {
            "pose": None if self.pose is None else self.pose.tolist(),
            "prev_pose": None if prev is None else prev.tolist(),
            "intrinsics": self.intrinsics.to_open3d_json(),
            "voxel_size": self.cfg.voxel_size,
            "block_resolution": self.cfg.block_resolution,
            "frames": self.frames,
            "integrated": self.integrated,
        }
        (p / "state.json").write_text(json.dumps(state, indent=1))
        np.savez_compressed(p / "keyframes.npz", **self.keyframes.to_arrays())
        if len(self.anchors):
            np.savez_compressed(p / "anchors.npz", **self.anchors.to_arrays())
        elif (p / "anchors.npz").is_file():  # an earlier save's anchors are not this model's
            (p / "anchors.npz").unlink()

    @staticmethod
    def load(path: str | Path, cfg: ReconstructionConfig) -> Reconstruction:
        """Resume a saved reconstruction (the next frame is tracked against the saved model from
        the saved pose)."""
        p = Path(path)
        try:
            state = json.loads((p / "state.json").read_text())
        except (FileNotFoundError, json.JSONDecodeError) as e:
            raise FrameError(f"{p}: not a saved reconstruction ({e})") from None
        if abs(state["voxel_size"] - cfg.voxel_size) > 1e-9 or state["block_resolution"] != cfg.block_resolution:
            raise ReconstructionError(
                f"{p}: saved with voxel_size={state['voxel_size']}, block_resolution="
                f"{state['block_resolution']}; config has {cfg.voxel_size}, {cfg.block_resolution}"
            )
        rec = Reconstruction(cfg, Intrinsics.from_open3d_json(state["intrinsics"], str(p)))
        vbg = o3d.t.geometry.VoxelBlockGrid.load(str(p / "vbg.npz"))
        rec.volume.vbg = vbg.to(rec.device) if rec.device != vbg.hashmap().device else vbg
        tr = rec.tracker
        tr.pose = None if state["pose"] is None else np.array(state["pose"], np.float64)
        tr.prev_pose = None if state["prev_pose"] is None else np.array(state["prev_pose"], np.float64)
        rec.frames = int(state["frames"])
        rec.integrated = int(state["integrated"])
        if (p / "keyframes.npz").is_file():  # older saves have none
            with np.load(p / "keyframes.npz") as a:
                tr.keyframes.load_arrays(a)
        if (p / "anchors.npz").is_file():  # written only with depth anchors on (anchor_blend > 0)
            with np.load(p / "anchors.npz") as a:
                tr.anchors.load_arrays(a)
        if tr.pose is not None and rec.integrated > 0:
            dl, _, cl, vl = rec.raycaster.raycast_low(tr.pose)
            tr.set_target(dl, cl, vl)
        return rec
