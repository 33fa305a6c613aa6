"""Camera tracking and TSDF fusion with Open3D's tensor API (frame-to-model, KinectFusion style).

Per frame (`Reconstruction.process`): track the frame against the raycast of the model from the
previous pose (`rgbd_odometry_multi_scale`, point-to-plane by default), integrate it into a
`VoxelBlockGrid` (attrs tsdf, weight, color; blocks only where there is depth; the TSDF weight is
capped so that scene changes show within a few frames), raycast the model from the new pose.

Open3D 0.20 fixes applied here (measured, see tests/test_reconstruction.py):
- Integration truncates the projected voxel position to a pixel (floor instead of round): the
  intrinsics passed to `integrate` have cx, cy shifted by +0.5 px, so floor(u + 0.5) = round(u).
  Measured mean raycast depth bias on planes at 160x120: 17 deg tilt 0.15 -> 0.01-0.02 voxel,
  35 deg 0.43 -> 0.05-0.06 voxel.
- The CPU raycast reads the nearest voxel (floor) while marching, so the hit is 0.5-1.25 voxel
  too far on planes (measured, all offsets and tilts). Each hit is refined by one Newton step
  along the pixel ray from the exact trilinear TSDF value and gradient at the hit (the 8 corners
  from Open3D's `index`/`mask` outputs, the cell origin decoded from the buffer index), then
  `refine_steps` (default 0) more steps with `core.reconstruction.tsdf.trilinear_blocks` on the live buffers.
  Measured mean error afterwards: 0.00 / 0.01-0.02 / 0.05-0.06 voxel at 0 / 17 / 35 deg tilt.
- The raycast skips unallocated space a whole block at a time, so with 16^3 blocks it jumps over
  the thin band of blocks around a surface: 32 % holes on the test room. 8^3 blocks (the config
  default) leave 4 %.
- `integrate` only visits the blocks it is given, so geometry that disappears would stay forever:
  allocated blocks seen in front of the observed depth are fused as free space as well (carving),
  and with the weight cap a removed object vanishes within a few frames (tested).
- The raycast's `normal` output is returned in the camera frame (rotated to world here); on noisy
  depth it is poor, so normals come from the raycast vertex map (core.reconstruction.normals) after upsampling to
  the frame's resolution (`lowres_normals` = True computes them on the low-resolution map: cheaper,
  but measured worse for the light estimate).

Hot per-pixel loops (the Newton refinement, the vertex map and its normals, the weight cap) run
as compiled kernels (core.reconstruction.kernels, numba); their numpy references (`_refine_reference`,
`core.reconstruction.normals.normals_from_points_reference`, ...) are tested to agree.

Tracking: frame-to-model point-to-plane (cfg.odometry); a frame fails on a singular system,
non-rigid result, fitness (inliers / overlapping valid pixels) < MIN_FITNESS, inlier RMSE >
MAX_INLIER_RMSE or a step beyond MAX_STEP_TRANSLATION / MAX_STEP_ROTATION. A failed frame is
re-tracked from the last good pose with the hybrid (depth + colour) term and wide, coarse
settings ("recovered" when that passes), else "lost": not integrated, the last good pose kept, and
each following frame is tried the same way against the model seen from the last good pose
(relocalisation when the camera comes back near it). When that fails too, global relocalisation
(core.reconstruction.relocalise): the keyframes (one every 15 cm / 15 degrees of good tracking, small blurry
grey + depth images, PTAM style) most like the frame are tried, the model raycast from each and
the frame tracked against it; the first that passes the checks gives the pose ("recovered",
info["relocalised_from"] = the keyframe's frame).

Drift (core.reconstruction.anchors): frame-to-model tracking alone walks away from the truth (23 mm over 400
frames of a still camera, 194 mm over 3000 of a camera going back and forth), because the fused
model's raycast is biased against the frames it was fused from. Each well-tracked frame is also
tracked against the nearest depth anchor (a raw low-resolution frame kept with its pose, one per
15 cm / 15 degrees) and moved `anchor_blend` of the way to that pose (info["anchor"] = the
anchor's frame, info["anchor_mm"] = how far the two poses were apart, info["anchor_skip"] = why
not, when the anchor's tracking failed or disagreed by more than ANCHOR_MAX_TRANSLATION /
ANCHOR_MAX_ROTATION).

Raycast resolution: the model is raycast at `tracking_scale` (default 0.5: 320x240 for 640x480)
and upsampled to the frame resolution (bilinear in depth along the full-resolution pixel rays
where the 2x2 low-resolution neighbours are valid and agree within `_UPSAMPLE_DEPTH_JUMP`
voxels, else nearest). The same low-resolution raycast is the target of the next frame's
odometry, so tracking costs one raycast a frame. Measured on cam-move 640x480 (30 frames): scale
0.5 ATE 1.95 mm, scale 1.0 2.74 mm at about 1.7x the cost, hence 0.5.

World frame: the first frame's camera (identity) unless poses are given.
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
import open3d.core as o3c

from core.config import ReconstructionConfig
from core.frames import SRGB8_TO_LINEAR, FrameError, Intrinsics, RGBDFrame
from core.reconstruction.anchors import AnchorSet, blend_poses, pose_distance
from core.reconstruction.floor import detect_floor
from core.reconstruction.kernels import (
    cap_weights,
    normals_from_points,
    points_from_depth,
    refine_hits,
    unique_keys,
)
from core.reconstruction.relocalise import KeyframeDB
from core.reconstruction.tsdf import OPEN3D_VOXEL_OFFSET, BlockLookup, TSDFView, trilinear_blocks
from core.reconstruction.watchdog import guard

# -- named thresholds (each with its reason) ------------------------------------------------------
#: odometry fitness (fraction of source pixels with a correspondence) below this = failure; a
#: frame that overlaps the model by less than a fifth cannot be trusted.
MIN_FITNESS = 0.2
#: odometry inlier RMSE above this = failure, metres (sensor noise at 3 m is ~1-2 cm).
MAX_INLIER_RMSE = 0.03
#: largest plausible camera motion between two frames (hand-held at 30 Hz), metres / radians.
MAX_STEP_TRANSLATION = 0.15
MAX_STEP_ROTATION = math.radians(20.0)
#: a frame needs at least this fraction of valid depth pixels to be tracked or integrated.
MIN_VALID_DEPTH_FRACTION = 0.02
#: low-res depth neighbours further apart than this (in voxels) are an edge: nearest upsampling.
_UPSAMPLE_DEPTH_JUMP = 4.0
#: raycast only where the fused weight reaches this (1 = one observation).
RAYCAST_WEIGHT_THRESHOLD = 1.0
#: mesh extraction keeps voxels with weight above this (Open3D's test is "weight > threshold"):
#: 0.5 = observed at least once.
MESH_WEIGHT_THRESHOLD = 0.5
#: Newton steps whose slope along the ray is flatter than this (sdf metres per metre) are not
#: taken (grazing rays: the step would be unbounded).
_MIN_RAY_SLOPE = 0.05
#: a refined hit may move at most this far from Open3D's hit, voxels (else the hit is kept).
_MAX_REFINE_SHIFT = 4.0
#: additional refinement steps with the numpy trilinear sampler after the free Newton step.
REFINE_STEPS = 0
#: keyframes tried per lost frame by global relocalisation (the most similar small images).
RELOCALISE_CANDIDATES = 3
#: largest correction odometry may make to a keyframe's pose when relocalising, m / rad (the
#: camera is near a keyframe, not anywhere).
RELOCALISE_MAX_TRANSLATION = 0.3
RELOCALISE_MAX_ROTATION = math.radians(30.0)
#: a pose tracked against a depth anchor that differs from the model-tracked one by more than
#: this is not blended in (a bad anchor match, not drift, which is millimetres), m / rad.
ANCHOR_MAX_TRANSLATION = 0.02
ANCHOR_MAX_ROTATION = math.radians(2.0)
#: Gauss-Newton steps per pyramid level (finest first) when tracking against an anchor: the
#: model-tracked pose starts it within millimetres, so no coarse levels are needed (3 steps at
#: the finest level: 12 ms at 320x240 against 23 ms for (10, 6, 4), the same drift; NOTES).
ANCHOR_ITERATIONS = (3,)
#: Open3D 0.20's ray_cast splits each block's projected rectangle on the range map into
#: fragments of RANGE_FRAGMENT x RANGE_FRAGMENT cells (Reconstruction._reserve_range_fragments).
RANGE_FRAGMENT = 16
#: the fragment buffer a new VoxelBlockGrid allocates at its first ray_cast, per whole
#: RANGE_FRAGMENT x RANGE_FRAGMENT tile of that call's range map (measured on Open3D 0.20:
#: 16x16 cells -> 133 fragments, 32x32 -> 533, 100x100 -> 5200, 1024x1024 -> 546133; the
#: 320x240 view at factor 8, 40x30 cells -> 533).
RANGE_FRAGMENTS_PER_TILE = 400 / 3
#: half-pixel shift of the principal point handed to Open3D's integrate (see module docstring).
INTEGRATE_PIXEL_SHIFT = 0.5

_SRGB_LUT = SRGB8_TO_LINEAR

_METHODS = {
    "point_to_plane": o3d.t.pipelines.odometry.Method.PointToPlane,
    "hybrid": o3d.t.pipelines.odometry.Method.Hybrid,
    "intensity": o3d.t.pipelines.odometry.Method.Intensity,
}


def range_map_factor(width: int, height: int) -> int:
    """Down factor of Open3D's raycast range map that divides both image sides.

    Open3D 0.20's CPU ray_cast reads the range map at (x // f, y // f) but sizes it
    (w // f, h // f): with a side not divisible by f the last rows/columns read past the map,
    garbage (t, t_max) pairs follow and a ray can march forever (t + voxel == t in float32).
    Measured here: an 80x60 raycast with f = 8 hung on about 1 frame in 25-40 (as in
    isl-org/Open3D#6821); with f = 4 it never did. So take the largest of 8, 4, 2, 1 that
    divides both."""
    for f in (8, 4, 2, 1):
        if width % f == 0 and height % f == 0:
            return f
    return 1


def range_fragment_bound(blocks: int, width: int, height: int) -> int:
    """The most range-map fragments Open3D 0.20's ray_cast can need for `blocks` blocks in a
    width x height view: each block's rectangle, clipped to the range map of
    (width // f) x (height // f) cells (f = range_map_factor), is split into fragments of
    RANGE_FRAGMENT x RANGE_FRAGMENT cells, so at most ceil(w/f / 16) x ceil(h/f / 16) of them
    (6 at 320x240). tests/test_reconstruction.py checks it against Open3D's own count."""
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


class ReconstructionError(RuntimeError):
    """A configuration the reconstruction cannot run with (e.g. CUDA asked for, not there)."""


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


def resolve_device(name: str) -> o3c.Device:
    """Open3D device for "CPU:0" / "CUDA:N"; CUDA that Open3D does not report is an error."""
    kind = name.split(":")[0].upper()
    if kind == "CUDA":
        if not o3c.cuda.is_available():
            raise ReconstructionError(
                f"reconstruction.device = {name!r} but this Open3D build reports no CUDA device "
                "(open3d.core.cuda.is_available() is False); use device = \"CPU:0\""
            )
        idx = int(name.split(":")[1]) if ":" in name else 0
        if idx >= o3c.cuda.device_count():
            raise ReconstructionError(
                f"reconstruction.device = {name!r}: only {o3c.cuda.device_count()} CUDA device(s)"
            )
    elif kind != "CPU":
        raise ReconstructionError(f"reconstruction.device must be CPU:0 or CUDA:N, got {name!r}")
    return o3c.Device(name)


def default_device() -> str:
    """"CUDA:0" when Open3D reports CUDA, else "CPU:0"."""
    return "CUDA:0" if o3c.cuda.is_available() else "CPU:0"


def _k_tensor(intr: Intrinsics, shift: float = 0.0) -> o3c.Tensor:
    K = intr.K.copy()
    K[0, 2] += shift
    K[1, 2] += shift
    return o3c.Tensor(K, o3c.float64)


def _is_rigid(T: np.ndarray) -> bool:
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return bool(np.allclose(R @ R.T, np.eye(3), atol=1e-3) and abs(np.linalg.det(R) - 1) < 1e-3)


def _rotation_angle(R: np.ndarray) -> float:
    return float(math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))))


def rotate(v: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(..., 3) vectors times the (3, 3) matrix R (v @ R.T). float32 / float64 go through
    OpenCV's `transform` (SIMD): 640x480 in 0.2 ms here, against 69 ms for numpy's matmul with
    an inner size of 3 and 7-9 ms for `rotate_reference`'s three multiply-adds."""
    if v.dtype not in (np.float32, np.float64) or v.size == 0 or v.ndim < 1 or v.shape[-1] != 3:
        return rotate_reference(v, R)
    out = cv2.transform(np.ascontiguousarray(v).reshape(-1, 1, 3), np.asarray(R, v.dtype))
    return out.reshape(v.shape)


def rotate_reference(v: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The reference of `rotate`: three fused multiply-adds in numpy."""
    R = np.asarray(R).astype(v.dtype if v.dtype.kind == "f" else np.float64, copy=False)
    return v[..., 0:1] * R[:, 0] + v[..., 1:2] * R[:, 1] + v[..., 2:3] * R[:, 2]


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


def _ray_dirs(intr: Intrinsics) -> np.ndarray:
    """(H, W, 3) float32 camera-frame ray directions with z = 1 through the pixel centres."""
    u = (np.arange(intr.width, dtype=np.float32) - np.float32(intr.cx)) / np.float32(intr.fx)
    v = (np.arange(intr.height, dtype=np.float32) - np.float32(intr.cy)) / np.float32(intr.fy)
    d = np.empty((intr.height, intr.width, 3), np.float32)
    d[..., 0] = u[None, :]
    d[..., 1] = v[:, None]
    d[..., 2] = 1.0
    return d


class Reconstruction:
    """Frame-to-model tracking + TSDF fusion + raycast (see the module docstring)."""

    def __init__(self, cfg: ReconstructionConfig, intrinsics: Intrinsics):
        cfg.validate("ReconstructionConfig")
        # Open3D's per-frame INFO / WARNING lines ("Could not generate full range map", the
        # raycast's reallocations): errors only
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        self.cfg = cfg
        self.intrinsics = intrinsics.validate("Reconstruction intrinsics")
        self.device = resolve_device(cfg.device)
        self.trunc = cfg.trunc_voxels * cfg.voxel_size
        self.method = _METHODS[cfg.odometry]
        k = 1.0 / cfg.tracking_scale
        self._down = int(round(k)) if abs(k - round(k)) < 1e-6 else 0  # 0: not an integer factor
        self.intr_low = intrinsics.scaled(cfg.tracking_scale)
        self._rays_full = _ray_dirs(intrinsics)
        self._rays_low = _ray_dirs(self.intr_low)
        self._K_low = _k_tensor(self.intr_low)
        self._K_full = _k_tensor(intrinsics)
        self._K_int = _k_tensor(intrinsics, INTEGRATE_PIXEL_SHIFT)
        #: numpy refinement steps after the free Newton step (module constant REFINE_STEPS).
        self.refine_steps = REFINE_STEPS
        #: vertex-map normals computed on the low-resolution raycast (True) or at full size.
        self.lowres_normals = False
        #: sub-voxel refinement of the raycast hits (False = Open3D's raw hits, for comparison).
        self.refine = True
        self.reset()

    # -- state ------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Empty model, no pose."""
        c = self.cfg
        self.vbg = o3d.t.geometry.VoxelBlockGrid(
            ["tsdf", "weight", "color"],
            [o3c.float32, o3c.float32, o3c.float32],
            [[1], [1], [3]],
            c.voxel_size,
            c.block_resolution,
            c.block_count,
            self.device,
        )
        self.pose: np.ndarray | None = None  # last good world_from_camera
        self._prev_pose: np.ndarray | None = None  # the good pose before it (motion model)
        self._target = None  # low-res raycast (depth, colour) from self.pose: odometry target
        self.frames = 0
        self.integrated = 0
        self.lost_frames = 0
        self._mesh = None
        self._mesh_wanted = False
        self._mesh_frame = -1
        self.mesh_version = 0
        self.last_mesh_ms = 0.0
        self.blocks_full = False
        self.keyframes = KeyframeDB(c.relocalise_keyframes)
        self.anchors = AnchorSet(c.anchors if c.anchor_blend > 0 else 0)
        self._range_vbg = None  # the grid whose ray_cast fragment buffer was sized, and ...
        self._range_capacity = 0  # ... for how many fragments (_reserve_range_fragments)

    # -- helpers ----------------------------------------------------------------------------------
    def _prep(self, frame: RGBDFrame) -> tuple[np.ndarray, np.ndarray]:
        """Frame -> (depth (H,W) float32 m clipped to [depth_min, depth_max], colour float32 linear)."""
        if frame.intrinsics.width != self.intrinsics.width or frame.intrinsics.height != self.intrinsics.height:
            raise FrameError(
                f"frame {frame.index}: {frame.intrinsics.width}x{frame.intrinsics.height} does not "
                f"match the reconstruction's {self.intrinsics.width}x{self.intrinsics.height}"
            )
        d = np.asarray(frame.depth, np.float32)
        d = np.where(np.isfinite(d) & (d >= self.cfg.depth_min) & (d <= self.cfg.depth_max), d, 0)
        return d.astype(np.float32), _SRGB_LUT[frame.color]

    def _low(self, depth: np.ndarray, color: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._down == 1:
            return depth, color
        w, h = self.intr_low.width, self.intr_low.height
        if self._down:
            dl = downsample_depth(depth, self._down, _UPSAMPLE_DEPTH_JUMP * self.cfg.voxel_size)
            dl = dl[:h, :w]
        else:
            dl = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
        cl = cv2.resize(color, (w, h), interpolation=cv2.INTER_AREA)
        return np.ascontiguousarray(dl), np.ascontiguousarray(cl)

    def _rgbd(self, depth: np.ndarray, color: np.ndarray):
        return o3d.t.geometry.RGBDImage(
            o3d.t.geometry.Image(o3c.Tensor(color).to(self.device)),
            o3d.t.geometry.Image(o3c.Tensor(depth).to(self.device)),
        )

    # -- tracking ---------------------------------------------------------------------------------
    @staticmethod
    def _as_target(depth_l, color_l, valid_l):
        """A low-res raycast as an odometry target: (depth, colour zeroed where invalid)."""
        return depth_l, np.where(valid_l[..., None], color_l, 0).astype(np.float32)

    def _odometry(self, src, src_depth, init: np.ndarray, coarse: bool, method=None,
                  target=None, iterations=None) -> tuple[np.ndarray | None, dict]:
        """Odometry of `src` (low-res depth `src_depth`) against `target` (default: the stored
        one); returns (target_from_source or None, info). `iterations`: Gauss-Newton steps per
        pyramid level, finest first (default: the fine or the coarse settings)."""
        method = self.method if method is None else method
        target = self._target if target is None else target
        crit = o3d.t.pipelines.odometry.OdometryConvergenceCriteria
        if coarse:
            steps, params = (20, 20, 10), o3d.t.pipelines.odometry.OdometryLossParams(0.15, 0.1, 0.2)
        else:
            steps, params = (10, 6, 4), o3d.t.pipelines.odometry.OdometryLossParams(0.07, 0.05, 0.1)
        criteria = [crit(int(k)) for k in (steps if iterations is None else iterations)]
        tgt = self._rgbd(*target)
        info: dict = {}
        try:
            res = o3d.t.pipelines.odometry.rgbd_odometry_multi_scale(
                src,
                tgt,
                self._K_low,
                o3c.Tensor(init, o3c.float64),
                1.0,
                self.cfg.depth_max,
                criteria,
                method,
                params,
            )
        except Exception as e:  # Open3D raises on a singular system ("tracking failed")
            info["reason"] = f"odometry error: {str(e).splitlines()[0][:120]}"
            return None, info
        T = res.transformation.cpu().numpy().astype(np.float64)
        # Open3D's fitness counts inliers over all pixels: normalise by the valid ones
        overlap = float(np.mean((src_depth > 0) & (target[0] > 0)))
        fit = float(res.fitness) / max(overlap, 1e-6)
        info["fitness"] = fit
        info["inlier_rmse"] = float(res.inlier_rmse)
        if not _is_rigid(T):
            info["reason"] = "non-rigid or non-finite transform"
            return None, info
        if fit < MIN_FITNESS:
            info["reason"] = f"fitness {fit:.3f} < {MIN_FITNESS}"
            return None, info
        if res.inlier_rmse > MAX_INLIER_RMSE:
            info["reason"] = f"inlier rmse {res.inlier_rmse:.4f} m > {MAX_INLIER_RMSE}"
            return None, info
        return T, info

    def _track(self, depth_low, color_low) -> tuple[str, np.ndarray, dict]:
        """-> (state, world_from_camera, info); the pose is the last good one when lost."""
        src = self._rgbd(depth_low, color_low)
        # constant-velocity prediction, as a target_from_source initial guess
        init = np.eye(4)
        if self._prev_pose is not None and self.lost_frames == 0:
            step = np.linalg.inv(self._prev_pose) @ self.pose
            if np.linalg.norm(step[:3, 3]) < MAX_STEP_TRANSLATION:
                init = step
        was_lost = self.lost_frames > 0
        # recovery uses the hybrid (depth + colour) term: point-to-plane alone is degenerate on a
        # single wall or floor (real_room_tum: 6/17 frames lost with point-to-plane recovery,
        # 0/17 with hybrid), while point-to-plane is the more accurate on well-conditioned
        # geometry (synthetic cam-move ATE 2.7 mm vs 4.5 mm hybrid)
        rec_method = _METHODS["hybrid"] if self.cfg.odometry == "point_to_plane" else self.method
        T, info = self._odometry(src, depth_low, init, coarse=was_lost, method=rec_method if was_lost else None)
        if T is not None:
            if (
                np.linalg.norm(T[:3, 3]) > MAX_STEP_TRANSLATION * (1 + self.lost_frames)
                or _rotation_angle(T[:3, :3]) > MAX_STEP_ROTATION * (1 + self.lost_frames)
            ):
                info["reason"] = "implausible motion"
                T = None
        if T is None and not was_lost:
            # recovery: re-track from the last good pose with coarse, wide-basin settings
            T, info2 = self._odometry(src, depth_low, np.eye(4), coarse=True, method=rec_method)
            info2["first_try"] = info.get("reason")
            info = info2
            if T is not None and (
                np.linalg.norm(T[:3, 3]) > MAX_STEP_TRANSLATION
                or _rotation_angle(T[:3, :3]) > MAX_STEP_ROTATION
            ):
                info["reason"] = "implausible motion (recovery)"
                T = None
            if T is not None:
                return "recovered", self.pose @ T, info
        if T is None:
            P = self._relocalise(src, depth_low, color_low, info)
            if P is not None:
                return "recovered", P, info
            return "lost", self.pose.copy(), info
        if was_lost:
            return "recovered", self.pose @ T, info
        return "tracking", self._anchored(src, depth_low, self.pose @ T, info), info

    def _anchored(self, src, depth_low, pose: np.ndarray, info: dict) -> np.ndarray:
        """The tracked `pose` moved cfg.anchor_blend of the way to the pose tracked against the
        nearest depth anchor (core.reconstruction.anchors); unchanged without one, when that tracking fails, or
        when the two disagree by more than ANCHOR_MAX_TRANSLATION / ANCHOR_MAX_ROTATION."""
        a = self.anchors.nearest(pose) if len(self.anchors) else None
        if a is None:
            return pose
        T, inf = self._odometry(src, depth_low, np.linalg.inv(a.pose) @ pose, coarse=False,
                                target=self.anchors.target(a), iterations=ANCHOR_ITERATIONS)
        if T is None:
            info["anchor_skip"] = f"frame {a.frame}: {inf.get('reason')}"
            return pose
        at = a.pose @ T
        dt, dr = pose_distance(pose, at)
        if dt > ANCHOR_MAX_TRANSLATION or dr > ANCHOR_MAX_ROTATION:
            info["anchor_skip"] = f"frame {a.frame}: disagrees by {dt * 1e3:.1f} mm / {math.degrees(dr):.2f} deg"
            return pose
        info["anchor"] = a.frame
        info["anchor_mm"] = dt * 1e3
        return blend_poses(pose, at, self.cfg.anchor_blend)

    def _relocalise(self, src, depth_low, color_low, info: dict) -> np.ndarray | None:
        """Global relocalisation (core.reconstruction.relocalise): track the frame against the model raycast from
        the keyframes whose small images resemble it most (those near the last good pose were
        already tried); -> world_from_camera or None. Sets info["relocalised_from"] (the
        keyframe's frame number) on success, info["relocalise"] on failure."""
        if not len(self.keyframes):
            return None
        cands = self.keyframes.candidates(depth_low, color_low, RELOCALISE_CANDIDATES, exclude_near=self.pose)
        if not cands:
            info["relocalise"] = "no similar keyframe"
            return None
        tried = []
        for score, kf in cands:
            dl, _, cl, vl = self._raycast_low(kf.pose)
            if not vl.any():
                continue
            T, inf = self._odometry(src, depth_low, np.eye(4), coarse=True, method=_METHODS["hybrid"],
                                    target=self._as_target(dl, cl, vl))
            tried.append(kf.frame)
            if T is not None and (
                np.linalg.norm(T[:3, 3]) <= RELOCALISE_MAX_TRANSLATION
                and _rotation_angle(T[:3, :3]) <= RELOCALISE_MAX_ROTATION
            ):
                info.update(inf)
                info.pop("reason", None)
                info["relocalised_from"] = kf.frame
                info["dissimilarity"] = float(score)
                return kf.pose @ T
        info["relocalise"] = f"tried keyframes {tried}: none tracked"
        return None

    # -- integration ------------------------------------------------------------------------------
    def _integrate(self, depth: np.ndarray, color: np.ndarray, world_from_camera: np.ndarray) -> dict:
        extr = o3c.Tensor(np.linalg.inv(world_from_camera), o3c.float64)
        di = o3d.t.geometry.Image(o3c.Tensor(depth).to(self.device))
        ci = o3d.t.geometry.Image(o3c.Tensor(color).to(self.device))
        tv = self.cfg.trunc_voxels
        bc = self.vbg.compute_unique_block_coordinates(di, self._K_full, extr, 1.0, self.cfg.depth_max, tv)
        hm = self.vbg.hashmap()
        info = {"frustum_blocks": int(bc.shape[0])}
        if bc.shape[0] == 0:
            return info
        _, found = hm.find(bc)
        n_new = int(bc.shape[0] - found.to(o3c.int64).sum().item())
        if hm.size() + n_new > self.cfg.block_count:
            # memory bound: fuse only into blocks that exist
            bc = bc[found]
            self.blocks_full = True
            info["blocks_full"] = True
            if bc.shape[0] == 0:
                return info
        carve = self._carve_blocks(depth, world_from_camera)
        if len(carve):
            # existing blocks in front of the observed surface: fused as free space, so that
            # removed or moved geometry fades (with the weight cap) instead of staying forever
            allk = np.concatenate([bc.cpu().numpy().astype(np.int32), carve], axis=0)
            bc = o3c.Tensor(unique_keys(allk)).to(self.device)
            info["carve_blocks"] = int(len(carve))
        self.vbg.integrate(bc, di, ci, self._K_int, self._K_int, extr, 1.0, self.cfg.depth_max, tv)
        # weight cap on the blocks touched by this frame (the only ones whose weight grew)
        buf, _ = self.vbg.hashmap().find(bc)
        w = self.vbg.attribute("weight")
        cap = float(self.cfg.weight_cap)
        if self.device.get_type() == o3c.Device.DeviceType.CPU:
            # in place on the shared buffer (compiled; numpy's gather/scatter: 10-17 ms for ~1000
            # blocks, Open3D's IndexSet: ~500 ms)
            cap_weights(w.numpy().reshape(w.shape[0], -1), buf.numpy(), cap)
        else:
            w2 = w.reshape((w.shape[0], -1))  # a view of the same buffer
            idx = buf.to(o3c.int64)
            w2[idx] = w2[idx].clip(0.0, cap)
        return info

    def _frustum_keys(self, world_from_camera: np.ndarray) -> o3c.Tensor:
        """Allocated block keys (K, 3) int32 whose bounding sphere meets the view frustum between
        depth_min and depth_max: the raycast's range map is built from these only (cost grows
        with the blocks handed over, not with the map)."""
        hm = self.vbg.hashmap()
        keys_t = hm.key_tensor()[hm.active_buf_indices().to(o3c.int64)]
        keys = keys_t.cpu().numpy()
        bs = self.cfg.block_resolution * self.cfg.voxel_size
        rad = 0.87 * bs
        centres = (keys.astype(np.float32) + 0.5) * np.float32(bs)
        cam_from_world = np.linalg.inv(world_from_camera)
        pc = rotate(centres, cam_from_world[:3, :3]) + cam_from_world[:3, 3].astype(np.float32)
        z = pc[:, 2]
        intr = self.intrinsics
        ok = (z > self.cfg.depth_min - rad) & (z < self.cfg.depth_max + rad)
        zs = np.maximum(z, self.cfg.depth_min * 0.5)
        mu = rad * intr.fx / zs
        mv = rad * intr.fy / zs
        u = pc[:, 0] / zs * intr.fx + intr.cx
        v = pc[:, 1] / zs * intr.fy + intr.cy
        ok &= (u > -0.5 - mu) & (u < intr.width - 0.5 + mu) & (v > -0.5 - mv) & (v < intr.height - 0.5 + mv)
        near = z <= self.cfg.depth_min + rad  # blocks around the camera: keep (projection unstable)
        ok |= near & (np.abs(pc[:, 0]) < 2 * rad + z * intr.width / intr.fx) & (np.abs(pc[:, 1]) < 2 * rad + z * intr.height / intr.fy) & (z > -rad)
        return o3c.Tensor(np.ascontiguousarray(keys[ok])).to(self.device)

    def _carve_blocks(self, depth: np.ndarray, world_from_camera: np.ndarray) -> np.ndarray:
        """(K, 3) int32 keys of allocated blocks whose centre is seen in front of the observed
        depth (more than the truncation plus half a block diagonal): free space now."""
        hm = self.vbg.hashmap()
        if hm.size() == 0:
            return np.zeros((0, 3), np.int32)
        keys = hm.key_tensor()[hm.active_buf_indices().to(o3c.int64)].cpu().numpy()
        bs = self.cfg.block_resolution * self.cfg.voxel_size
        centres = (keys.astype(np.float32) + 0.5) * np.float32(bs)
        cam_from_world = np.linalg.inv(world_from_camera)
        pc = rotate(centres, cam_from_world[:3, :3]) + cam_from_world[:3, 3].astype(np.float32)
        z = pc[:, 2]
        intr = self.intrinsics
        ok = z > self.cfg.depth_min
        zs = np.where(ok, z, 1.0)
        u = np.round(pc[:, 0] / zs * intr.fx + intr.cx).astype(np.int64)
        v = np.round(pc[:, 1] / zs * intr.fy + intr.cy).astype(np.int64)
        ok &= (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
        d = np.zeros_like(z)
        d[ok] = depth[v[ok], u[ok]]
        margin = self.trunc + 0.87 * bs
        ok &= (d > 0) & (z < d - margin)
        return keys[ok].astype(np.int32)

    # -- raycast ----------------------------------------------------------------------------------
    def _raycast_low(self, world_from_camera: np.ndarray):
        """Low-res raycast -> (depth (h,w) f32 refined, normals (h,w,3) world, colour (h,w,3), valid)."""
        il = self.intr_low
        hm = self.vbg.hashmap()
        h, w = il.height, il.width
        if hm.size() == 0:
            z = np.zeros((h, w), np.float32)
            return z, np.zeros((h, w, 3), np.float32), np.zeros((h, w, 3), np.float32), z > 0
        extr = o3c.Tensor(np.linalg.inv(world_from_camera), o3c.float64)
        keys = self._frustum_keys(world_from_camera)
        if keys.shape[0] == 0:
            z = np.zeros((h, w), np.float32)
            return z, np.zeros((h, w, 3), np.float32), np.zeros((h, w, 3), np.float32), z > 0
        # the compiled refinement gives the normals too (Open3D's "normal" output costs a third of
        # the raycast); the reference path and the raw hits take Open3D's
        fast = self.refine and self.refine_steps == 0
        attrs = ["depth", "color", "index", "mask"] if fast else ["depth", "normal", "color", "index", "mask"]
        self._reserve_range_fragments(int(keys.shape[0]), w, h)
        out = self._ray_cast(keys, extr, w, h, attrs)
        depth = out["depth"].cpu().numpy()[..., 0].astype(np.float32)
        color = out["color"].cpu().numpy().astype(np.float32)  # fused linear RGB, 0..1
        valid = (depth > 0) & np.isfinite(depth)
        if not fast:
            n = out["normal"].cpu().numpy().astype(np.float32)  # camera frame (Open3D rotates w2c)
            valid &= np.all(np.isfinite(n), axis=-1)
        depth = np.where(valid, depth, 0).astype(np.float32)
        if fast:
            # n: world; a hit in a cell that is not fully observed has no gradient normal: it
            # stays valid with n = 0 and gets the vertex-map normal (or is dropped) in _upsample
            depth, n = self._refine(depth, valid, out, world_from_camera)
        elif valid.any() and self.refine:
            depth = self._refine_reference(depth, valid, out, world_from_camera)
        valid &= depth > 0
        if not fast:
            # face the camera: n . ray < 0 (camera frame), then rotate to world
            flip = np.einsum("hwc,hwc->hw", n, self._rays_low) > 0
            n = np.where(flip[..., None], -n, n)
            nn = np.linalg.norm(n, axis=-1)
            valid &= nn > 0.5
            n = n / np.maximum(nn, 1e-6)[..., None]
            n = rotate(n, world_from_camera[:3, :3])
        if self._down != 1 and self.lowres_normals:
            # vertex-map normals (core.reconstruction.normals) on the low-res map, the same metric baseline as
            # step width/107 at full resolution, a quarter of the pixels (39 vs 217 ms under load)
            C = world_from_camera[:3, 3].astype(np.float32)
            pts = points_from_depth(depth, self._rays_low, world_from_camera[:3, :3], C)
            step = max(1, round(self.intrinsics.width / 107 * il.width / self.intrinsics.width))
            n = np.ascontiguousarray(n, np.float32)
            n, okv = normals_from_points(pts, valid, C, step=step, fallback=n)
            valid &= okv  # counts the fallback
        depth[~valid] = 0
        n[~valid] = 0
        color[~valid] = 0
        return depth, n.astype(np.float32, copy=False), color, valid

    def _ray_cast(self, keys, extr, w: int, h: int, attrs: list[str], K=None, factor=None):
        """Open3D's ray_cast of the blocks `keys` into a w x h view (extr: camera_from_world
        tensor; K: intrinsics tensor, default the low-resolution view's; factor: range-map down
        factor, default range_map_factor) with this reconstruction's depth range and thresholds."""
        K = self._K_low if K is None else K
        factor = range_map_factor(w, h) if factor is None else factor
        with guard(self.cfg.raycast_timeout_s):  # Open3D's ray_cast can hang (core.reconstruction.watchdog)
            return self.vbg.ray_cast(
                keys, K, extr, w, h, attrs, 1.0, self.cfg.depth_min, self.cfg.depth_max,
                RAYCAST_WEIGHT_THRESHOLD, self.cfg.trunc_voxels, factor,
            )

    def _one_block_ray_cast(self, side: int, copies: int = 1) -> None:
        """A throwaway ray_cast of `copies` copies of one block straight ahead, between the depth
        limits, in a side x side view at range-map factor 1 (_reserve_range_fragments): the
        block's [0, bs] in x and y projects onto pixels c..c + side*bs/z, inside the view and
        more than zero wide; at side 16, less than 16 pixels, so one fragment a copy."""
        c = (side - 1) / 2.0
        K = o3c.Tensor(np.array([[side, 0, c], [0, side, c], [0, 0, 1]], np.float64))
        bs = self.cfg.block_resolution * self.cfg.voxel_size
        z = int(math.floor(0.5 * (self.cfg.depth_min + self.cfg.depth_max) / bs))
        keys = o3c.Tensor(np.tile(np.array([[0, 0, z]], np.int32), (copies, 1))).to(self.device)
        self._ray_cast(keys, o3c.Tensor(np.eye(4)), side, side, ["depth"], K=K, factor=1)

    def _reserve_range_fragments(self, blocks: int, w: int, h: int) -> None:
        """Make Open3D's ray_cast of `blocks` blocks into a w x h view build its whole range map.

        Open3D 0.20's ray_cast first projects every block it is given onto the range map and
        splits each rectangle into fragments (at most range_fragment_bound of them), kept in a
        buffer of the VoxelBlockGrid. The grid allocates that buffer at its first ray_cast, for
        RANGE_FRAGMENTS_PER_TILE fragments per 16 x 16 tile of that call's range map (533 for
        the 320x240 view at factor 8), and afterwards resizes it only *after* a call that
        needed more (or exactly as many). Such a call's range map misses the fragments beyond
        the buffer ("Could not generate full range map", an Open3D warning this pipeline
        silences), so its rays find no surface there: measured at 320x240, frame 0 of `static`
        kept 47,900-51,400 of 72,900 pixels, a different part from run to run.

        So the first ray_cast of every grid is a throwaway one, of one block in a square view
        (range_buffer_view) big enough that the buffer it allocates holds the worst case of
        the grid's whole capacity, `cfg.block_count` blocks in view: 246,533 fragments (6 MB)
        for 40,000 blocks at 320x240, in one call of a few ms. No call overflows the buffer
        afterwards. Before (86ea623 and earlier), throwaway calls of the real blocks, repeated,
        overflowed it on purpose to make Open3D resize it, and benchmark runs hung inside them
        (7 of 27, and 5 of 16 on a later day, against none of 56 since; docs/NOTES.md, Open3D's
        raycast hang).

        Should a view still need more (a grid loaded with more blocks than `block_count`), one
        call of that many copies of one block in a 16-pixel view, one fragment each, overflows
        the buffer once to resize it."""
        need = range_fragment_bound(blocks, w, h)
        first = self._range_vbg is not self.vbg
        if not first and need < self._range_capacity:
            return
        if first:  # one copy in a big view: the allocation it makes (a few fragments used)
            most = max(self.cfg.block_count, int(self.vbg.hashmap().size()), blocks)
            side = range_buffer_view(range_fragment_bound(most, w, h) + 1)
            capacity = range_buffer_capacity(side)
            self._one_block_ray_cast(side)
        else:  # one fragment a copy: Open3D resizes the buffer to the copies
            capacity = 2 * need + 1
            self._one_block_ray_cast(RANGE_FRAGMENT, capacity)
        self._range_vbg = self.vbg
        self._range_capacity = capacity

    def _refine(self, depth, valid, out, world_from_camera) -> tuple[np.ndarray, np.ndarray]:
        """Sub-voxel zero crossing along each pixel ray, the compiled kernel (core.reconstruction.kernels) of
        `_refine_reference`'s Newton step -> (depth, world normals from the TSDF gradient)."""
        return refine_hits(
            depth, valid, out["index"].cpu().numpy(), out["mask"].cpu().numpy(),
            self.vbg.attribute("tsdf").cpu().numpy(), self.vbg.hashmap().key_tensor().cpu().numpy(),
            self._rays_low, world_from_camera[:3, :3], world_from_camera[:3, 3],
            self.cfg.voxel_size, self.cfg.block_resolution, OPEN3D_VOXEL_OFFSET, self.trunc,
            _MIN_RAY_SLOPE, _MAX_REFINE_SHIFT,
        )

    def _refine_reference(self, depth, valid, out, world_from_camera) -> np.ndarray:
        """Sub-voxel zero crossing along each pixel ray (see the module docstring; numpy).

        The 8 trilinear corners of Open3D's hit come from its `index` output (corner k at
        dx = k & 1, dy = k >> 1 & 1, dz = k >> 2 & 1); the cell origin is decoded from corner 0's
        buffer index (block key * R + local voxel), so the fractional position is exact."""
        vs = self.cfg.voxel_size
        R_ = self.cfg.block_resolution
        R3 = R_ * R_ * R_
        ts = self.vbg.attribute("tsdf").cpu().numpy().reshape(-1)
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
        keys_all = self.vbg.hashmap().key_tensor().cpu().numpy()
        origin = keys_all[buf].astype(np.int64) * R_ + np.stack([lx, ly, lz], axis=1)
        Rw = world_from_camera[:3, :3]
        C = world_from_camera[:3, 3]
        dw = rotate(self._rays_low.reshape(-1, 3)[sel].astype(np.float64), Rw)  # world ray / unit z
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
        scale = self.trunc / vs
        slope = (gx * dw[:, 0] + gy * dw[:, 1] + gz * dw[:, 2]) * scale  # d sdf / d z along the ray
        ok = (slope < -_MIN_RAY_SLOPE) & observed
        z = np.where(ok, z0 - s0 * self.trunc / np.where(ok, slope, -1.0), z0)
        if self.refine_steps > 0:
            hm = self.vbg.hashmap()
            act = hm.active_buf_indices().cpu().numpy().astype(np.int64)
            lk = BlockLookup(keys_all[act], act)
            wt = self.vbg.attribute("weight").cpu().numpy().reshape(-1)
            for _ in range(self.refine_steps):
                s, oks = trilinear_blocks(
                    C + z[:, None] * dw, lk, ts, wt, R_, vs, OPEN3D_VOXEL_OFFSET, "zyx", self.trunc
                )
                step = ok & oks
                z = np.where(step, z - s / np.where(ok, slope, -1.0), z)
        bad = np.abs(z - z0) > _MAX_REFINE_SHIFT * vs
        z = np.where(bad, z0, z)
        outd = depth.copy()
        outd.reshape(-1)[sel] = z.astype(np.float32)
        return outd

    def _upsample(self, depth_l, normals_l, color_l, valid_l, world_from_camera) -> RaycastMaps:
        """Low-res maps -> RaycastMaps at the frame's resolution (see the module docstring):
        depth bilinear (OpenCV's pixel-centre-aligned resize) where all 4 neighbours are valid and
        it agrees with the nearest neighbour within `_UPSAMPLE_DEPTH_JUMP` voxels, else nearest;
        normals and colours nearest."""
        intr = self.intrinsics
        R = world_from_camera[:3, :3].astype(np.float32)
        C = world_from_camera[:3, 3].astype(np.float32)
        if self._down == 1:
            d, n, c = depth_l, normals_l, color_l
        else:
            size = (intr.width, intr.height)
            near = cv2.resize(depth_l, size, interpolation=cv2.INTER_NEAREST)
            bil = cv2.resize(depth_l, size, interpolation=cv2.INTER_LINEAR)
            vfrac = cv2.resize(valid_l.astype(np.float32), size, interpolation=cv2.INTER_LINEAR)
            smooth = (vfrac > 0.999) & (np.abs(bil - near) < _UPSAMPLE_DEPTH_JUMP * self.cfg.voxel_size)
            d = np.where(smooth, bil, near).astype(np.float32)
            n = cv2.resize(normals_l, size, interpolation=cv2.INTER_NEAREST)
            c = cv2.resize(color_l, size, interpolation=cv2.INTER_NEAREST)
        v = d > 0
        pts = points_from_depth(d, self._rays_full, R, C)
        n = np.ascontiguousarray(n, np.float32)
        if self._down == 1 or not self.lowres_normals:
            # normals from the vertex map (core.reconstruction.normals: the TSDF-gradient normals measured a
            # median 28 degrees off on noisy depth); the gradient's where the vertex map has none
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

    # -- public -----------------------------------------------------------------------------------
    def process(self, frame: RGBDFrame, pose: np.ndarray | None = None) -> TrackResult:
        """Track (or take `pose`, world_from_camera (4,4)), integrate (skipped when lost), raycast.

        Never raises on bad frame content (empty / garbage depth): such a frame is "lost" (or, as
        the very first frame, leaves the model empty with state "initial").
        """
        ms = {"track": 0.0, "integrate": 0.0, "raycast": 0.0, "mesh": 0.0}
        info: dict = {}
        t0 = time.perf_counter()
        depth, color = self._prep(frame)
        depth_low, color_low = self._low(depth, color)
        enough = (depth > 0).mean() >= MIN_VALID_DEPTH_FRACTION
        pose_given = pose
        if pose is not None:
            pose = np.asarray(pose, np.float64)
            if not _is_rigid(pose):
                raise ValueError(f"frame {frame.index}: given pose is not a rigid 4x4 transform")
            state = "initial" if self.integrated == 0 else "tracking"
            if not enough:
                state, info["reason"] = "lost", "too little valid depth"
        elif self.integrated == 0 or self._target is None:
            state, pose = "initial", np.eye(4) if self.pose is None else self.pose.copy()
            if not enough:
                info["reason"] = "too little valid depth"
        elif not enough:
            state, pose, info["reason"] = "lost", self.pose.copy(), "too little valid depth"
        else:
            state, pose, info = self._track(depth_low, color_low)
        ms["track"] = (time.perf_counter() - t0) * 1e3

        use = state != "lost" and enough
        if use:
            t1 = time.perf_counter()
            info.update(self._integrate(depth, color, pose))
            ms["integrate"] = (time.perf_counter() - t1) * 1e3
            self.integrated += 1
            if "relocalised_from" in info:
                self._prev_pose = None  # no motion model across a relocalisation
            elif self.pose is not None and state != "initial":
                self._prev_pose = self.pose
            self.pose = pose
            self.keyframes.maybe_add(pose, depth_low, color_low, self.frames)
            if state in ("initial", "tracking") and pose_given is None:
                self.anchors.maybe_add(pose, depth_low, color_low, self.frames)
            self.lost_frames = 0
        else:
            self.lost_frames += 1 if state == "lost" else 0
            if self.pose is None:
                self.pose = pose

        t2 = time.perf_counter()
        ray_pose = self.pose
        dl, nl, cl, vl = self._raycast_low(ray_pose)
        if use:
            self._target = self._as_target(dl, cl, vl)

        maps = self._upsample(dl, nl, cl, vl, ray_pose)
        ms["raycast"] = (time.perf_counter() - t2) * 1e3
        self.frames += 1
        if self._mesh_wanted and use and self.frames - self._mesh_frame >= self.cfg.mesh_every:
            self._extract_mesh()
            ms["mesh"] = self.last_mesh_ms
        info["blocks"] = int(self.vbg.hashmap().size())
        return TrackResult(state, ray_pose.copy(), maps, ms, info)

    def _extract_mesh(self) -> None:
        t = time.perf_counter()
        if self.vbg.hashmap().size() == 0:
            self._mesh = o3d.t.geometry.TriangleMesh(self.device)
        else:
            self._mesh = self.vbg.extract_triangle_mesh(MESH_WEIGHT_THRESHOLD)
        self._mesh_frame = self.frames
        self.mesh_version += 1
        self.last_mesh_ms = (time.perf_counter() - t) * 1e3

    def mesh(self) -> o3d.t.geometry.TriangleMesh:
        """Triangle mesh of the model (world), refreshed every `mesh_every` processed frames from
        the first call on (extraction time in `last_mesh_ms` and in `TrackResult.ms["mesh"]`)."""
        self._mesh_wanted = True
        if self._mesh is None or self.frames - self._mesh_frame >= self.cfg.mesh_every:
            self._extract_mesh()
        return self._mesh

    def floor(self, up_hint: np.ndarray | None = None):
        """core.reconstruction.floor.detect_floor on the model's mesh vertices (world): FloorPlane | None.
        up_hint defaults to the first camera's -y (world -y); the normal faces the last pose."""
        m = self.mesh()
        if "positions" not in m.vertex or m.vertex.positions.shape[0] == 0:
            return None
        pts = m.vertex.positions.cpu().numpy()
        centre = None if self.pose is None else self.pose[:3, 3]
        return detect_floor(pts, up_hint=up_hint, camera_centre=centre)

    def tsdf_view(self, with_color: bool = False) -> TSDFView:
        """Numpy snapshot of the TSDF blocks (re-fetch after every integrate)."""
        return TSDFView.from_voxel_block_grid(self.vbg, self.cfg.voxel_size, self.trunc, with_color)

    def memory_bytes(self) -> int:
        """Bytes held by the voxel grid: value buffers (allocated for block_count blocks up front)
        plus keys; bounded by `block_count` whatever the scene."""
        hm = self.vbg.hashmap()
        total = hm.key_tensor().num_elements() * 4
        for a in ("tsdf", "weight", "color"):
            t = self.vbg.attribute(a)
            total += t.num_elements() * t.dtype.byte_size()
        return int(total)

    def save(self, path: str | Path) -> None:
        """Write the voxel grid (vbg.npz), the last pose (state.json), the relocalisation keyframes
        (keyframes.npz) and the depth anchors (anchors.npz, when there are any) into `path`."""
        p = Path(path)
        p.mkdir(parents=True, exist_ok=True)
        self.vbg.save(str(p / "vbg.npz"))
        state = {
            "pose": None if self.pose is None else self.pose.tolist(),
            "prev_pose": None if self._prev_pose is None else self._prev_pose.tolist(),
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
        rec.vbg = vbg.to(rec.device) if rec.device != vbg.hashmap().device else vbg
        rec.pose = None if state["pose"] is None else np.array(state["pose"], np.float64)
        rec._prev_pose = None if state["prev_pose"] is None else np.array(state["prev_pose"], np.float64)
        rec.frames = int(state["frames"])
        rec.integrated = int(state["integrated"])
        if (p / "keyframes.npz").is_file():  # absent in reconstructions saved before relocalisation
            with np.load(p / "keyframes.npz") as a:
                rec.keyframes.load_arrays(a)
        if (p / "anchors.npz").is_file():  # written only with depth anchors on (anchor_blend > 0)
            with np.load(p / "anchors.npz") as a:
                rec.anchors.load_arrays(a)
        if rec.pose is not None and rec.integrated > 0:
            dl, nl, cl, vl = rec._raycast_low(rec.pose)
            rec._target = rec._as_target(dl, cl, vl)
        return rec
