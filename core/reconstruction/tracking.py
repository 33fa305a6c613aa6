"""Camera tracker: frame-to-model odometry with its failure checks, recovery, global
relocalisation against keyframes and the depth-anchor blend against drift.

A frame is tracked (Open3D `rgbd_odometry_multi_scale`, point-to-plane by default) against the
model raycast from the last good pose. It fails on a singular system, a non-rigid result,
fitness < MIN_FITNESS, inlier RMSE > MAX_INLIER_RMSE or a step beyond MAX_STEP_TRANSLATION /
MAX_STEP_ROTATION (limits per FRAME_INTERVAL, scaled by the time since the last good frame, so a
dropped frame is not a failure). When the configured point-to-plane term fails a check and the
hybrid (depth + colour) term from the same prediction passes them, the frame is "tracking" (on
smooth, rippled real depth the depth-only term slides); the next frame tries the configured
term first again. Otherwise the frame is re-tracked from the last good pose with the hybrid
term and wide, coarse settings ("recovered"), else global relocalisation
(core.reconstruction.relocalise) tries the keyframes most like it, or it is "lost" (the last
good pose is kept and each following frame is tried the same way). A well-tracked pose is moved
`anchor_blend` of the way to the pose tracked against the nearest depth anchor
(core.reconstruction.anchors).

Data form: low-resolution frames at the tracking scale, depth (h, w) float32 metres (0 =
invalid) and colour (h, w, 3) float32 linear; poses world_from_camera (4, 4) float64. The model
is seen through one callable, `model_view(world_from_camera) -> (depth, normals, colour,
valid)` (the low-resolution raycast, core.reconstruction.raycast.Raycaster.raycast_low).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numpy as np
import open3d as o3d
import open3d.core as o3c

from core.config import ReconstructionConfig
from core.frames import Intrinsics
from core.geometry import is_rigid, rotation_angle
from core.reconstruction.anchors import AnchorSet, blend_poses, pose_distance
from core.reconstruction.device import k_tensor, rgbd_image
from core.reconstruction.relocalise import KeyframeDB

# -- named thresholds (each with its reason) ------------------------------------------------------
#: odometry fitness (fraction of source pixels with a correspondence) below this = failure; a
#: frame that overlaps the model by less than a fifth cannot be trusted.
MIN_FITNESS = 0.2
#: odometry inlier RMSE above this = failure, metres (sensor noise at 3 m is ~1-2 cm).
MAX_INLIER_RMSE = 0.03
#: largest plausible camera motion in FRAME_INTERVAL (hand-held at 30 Hz), metres / radians; a
#: longer gap since the last good frame allows proportionally more (at most MAX_GAP_FACTOR times).
MAX_STEP_TRANSLATION = 0.15
MAX_STEP_ROTATION = math.radians(20.0)
#: the frame interval the step limits are given for, seconds (30 Hz).
FRAME_INTERVAL = 1.0 / 30.0
#: a gap counts at most this many frame intervals (a paused recording is not a licence to jump).
MAX_GAP_FACTOR = 4.0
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
#: the finest level take about half the time of (10, 6, 4) for the same drift; docs/NOTES.md).
ANCHOR_ITERATIONS = (3,)

METHODS = {
    "point_to_plane": o3d.t.pipelines.odometry.Method.PointToPlane,
    "hybrid": o3d.t.pipelines.odometry.Method.Hybrid,
    "intensity": o3d.t.pipelines.odometry.Method.Intensity,
}


def scale_motion(step: np.ndarray, k: float) -> np.ndarray:
    """The rigid motion `step` (4, 4) scaled by `k` in time: rotation angle times k about the same
    axis, translation times k (constant velocity over a k times longer gap)."""
    out = np.eye(4)
    rvec, _ = cv2.Rodrigues(np.ascontiguousarray(step[:3, :3], np.float64))
    out[:3, :3], _ = cv2.Rodrigues(rvec * k)
    out[:3, 3] = step[:3, 3] * k
    return out


def as_target(depth_l: np.ndarray, color_l: np.ndarray, valid_l: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A low-res raycast as an odometry target: (depth (h, w), colour (h, w, 3) float32 zeroed
    where not valid)."""
    return depth_l, np.where(valid_l[..., None], color_l, 0).astype(np.float32)


class Tracker:
    """The camera's pose from frame to frame (see the module docstring).

    State: `pose` (the last good world_from_camera or None), `prev_pose` (the good pose before
    it: the motion model), `target` (the odometry target: the model seen from `pose`),
    `lost_frames`, `keyframes` (core.reconstruction.relocalise.KeyframeDB) and `anchors`
    (core.reconstruction.anchors.AnchorSet)."""

    def __init__(self, cfg: ReconstructionConfig, intr_low: Intrinsics, device: o3c.Device,
                 model_view: Callable[[np.ndarray], tuple]):
        self.cfg = cfg
        self.device = device
        self.method = METHODS[cfg.odometry]
        self.model_view = model_view
        self._K_low = k_tensor(intr_low)
        self.reset()

    def reset(self) -> None:
        """No pose, no target, no keyframes or anchors."""
        c = self.cfg
        self.pose: np.ndarray | None = None  # last good world_from_camera
        self.prev_pose: np.ndarray | None = None  # the good pose before it (motion model)
        self.target = None  # low-res raycast (depth, colour) from self.pose: odometry target
        self.lost_frames = 0
        self.timestamp: float | None = None  # of the last good frame, seconds
        self.prev_timestamp: float | None = None  # of the good frame before it
        self.keyframes = KeyframeDB(c.relocalise_keyframes)
        self.anchors = AnchorSet(c.anchors if c.anchor_blend > 0 else 0)

    def set_target(self, depth_l: np.ndarray, color_l: np.ndarray, valid_l: np.ndarray) -> None:
        """The model's low-res raycast from `pose` becomes the next frame's odometry target."""
        self.target = as_target(depth_l, color_l, valid_l)

    def accept(self, pose: np.ndarray, state: str, depth_low: np.ndarray, color_low: np.ndarray,
               frame: int, relocalised: bool, tracked: bool, timestamp: float | None = None) -> None:
        """`pose` of a frame that was integrated becomes the last good one; the one before it
        feeds the motion model (not across a relocalisation or from the initial frame). The frame
        becomes a keyframe and, when its pose was `tracked` here (not given) in state "initial"
        or "tracking", a depth anchor, each when far enough from the stored ones."""
        if relocalised:
            self.prev_pose = None  # no motion model across a relocalisation
        elif self.pose is not None and state != "initial":
            self.prev_pose = self.pose
            self.prev_timestamp = self.timestamp
        self.pose = pose
        self.timestamp = timestamp
        self.keyframes.maybe_add(pose, depth_low, color_low, frame)
        if state in ("initial", "tracking") and tracked:
            self.anchors.maybe_add(pose, depth_low, color_low, frame)
        self.lost_frames = 0

    def reject(self, state: str, pose: np.ndarray) -> None:
        """A frame that was not integrated (lost, or an initial frame without depth): counts as
        lost when lost; its pose is kept only while there is none."""
        self.lost_frames += 1 if state == "lost" else 0
        if self.pose is None:
            self.pose = pose

    def odometry(self, src, src_depth, init: np.ndarray, coarse: bool, method=None,
                 target=None, iterations=None) -> tuple[np.ndarray | None, dict]:
        """Odometry of `src` (low-res depth `src_depth`) against `target` (default: the stored
        one); returns (target_from_source or None, info). `iterations`: Gauss-Newton steps per
        pyramid level, finest first (default: the fine or the coarse settings)."""
        method = self.method if method is None else method
        target = self.target if target is None else target
        crit = o3d.t.pipelines.odometry.OdometryConvergenceCriteria
        if coarse:
            steps, params = (20, 20, 10), o3d.t.pipelines.odometry.OdometryLossParams(0.15, 0.1, 0.2)
        else:
            steps, params = (10, 6, 4), o3d.t.pipelines.odometry.OdometryLossParams(0.07, 0.05, 0.1)
        criteria = [crit(int(k)) for k in (steps if iterations is None else iterations)]
        tgt = rgbd_image(*target, self.device)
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
        if not is_rigid(T):
            info["reason"] = "non-rigid or non-finite transform"
            return None, info
        if fit < MIN_FITNESS:
            info["reason"] = f"fitness {fit:.3f} < {MIN_FITNESS}"
            return None, info
        if res.inlier_rmse > MAX_INLIER_RMSE:
            info["reason"] = f"inlier rmse {res.inlier_rmse:.4f} m > {MAX_INLIER_RMSE}"
            return None, info
        return T, info

    def gap_factor(self, timestamp: float | None) -> float:
        """How many FRAME_INTERVALs lie between the last good frame and `timestamp` (seconds), in
        [1, MAX_GAP_FACTOR]; 1 without timestamps."""
        if timestamp is None or self.timestamp is None:
            return 1.0
        return float(np.clip((timestamp - self.timestamp) / FRAME_INTERVAL, 1.0, MAX_GAP_FACTOR))

    def predict(self, timestamp: float | None) -> np.ndarray:
        """The constant-velocity prediction of the frame at `timestamp` (seconds), target_from_source
        (4, 4): the last good step scaled to the time since the last good frame (identity without a
        motion model or after a lost frame)."""
        if self.prev_pose is None or self.lost_frames:
            return np.eye(4)
        step = np.linalg.inv(self.prev_pose) @ self.pose
        if timestamp is not None and self.timestamp is not None and self.prev_timestamp is not None:
            dt_prev = self.timestamp - self.prev_timestamp
            if dt_prev > 0:
                step = scale_motion(step, float(np.clip((timestamp - self.timestamp) / dt_prev,
                                                        0.0, MAX_GAP_FACTOR)))
        if np.linalg.norm(step[:3, 3]) < MAX_STEP_TRANSLATION * self.gap_factor(timestamp):
            return step
        return np.eye(4)

    def plausible(self, T: np.ndarray, factor: float) -> bool:
        """Whether the step T (4, 4) is within `factor` times the per-frame-interval limits."""
        return (np.linalg.norm(T[:3, 3]) <= MAX_STEP_TRANSLATION * factor
                and rotation_angle(T[:3, :3]) <= MAX_STEP_ROTATION * factor)

    def checked(self, src, depth_low, init, coarse, method, factor) -> tuple[np.ndarray | None, dict]:
        """`odometry` plus the plausible-motion check (`plausible` with `factor`)."""
        T, info = self.odometry(src, depth_low, init, coarse=coarse, method=method)
        if T is not None and not self.plausible(T, factor):
            info["reason"] = (f"implausible motion {np.linalg.norm(T[:3, 3]) * 100:.1f} cm / "
                              f"{math.degrees(rotation_angle(T[:3, :3])):.1f} deg "
                              f"(limit x{factor:.1f} of a 30 Hz frame)")
            T = None
        return T, info

    def track(self, depth_low: np.ndarray, color_low: np.ndarray,
              timestamp: float | None = None) -> tuple[str, np.ndarray, dict]:
        """-> (state, world_from_camera, info); the pose is the last good one when lost.
        timestamp : seconds (the step limits and the motion model scale with the gap)."""
        src = rgbd_image(depth_low, color_low, self.device)
        init = self.predict(timestamp)
        gap = self.gap_factor(timestamp)
        was_lost = self.lost_frames > 0
        # recovery uses the hybrid (depth + colour) term: point-to-plane alone is degenerate on a
        # single wall or floor, while it is the more accurate on well-conditioned geometry
        # (measured: docs/NOTES.md)
        hybrid = METHODS["hybrid"]
        rec_method = hybrid if self.cfg.odometry == "point_to_plane" else self.method
        if was_lost:
            # the limits grow with the time since the last good frame (the lost frames' count
            # without timestamps), up to MAX_GAP_FACTOR intervals; relocalisation takes the rest
            lost_gap = (gap if timestamp is not None and self.timestamp is not None
                        else min(1.0 + self.lost_frames, MAX_GAP_FACTOR))
            T, info = self.checked(src, depth_low, init, True, rec_method, lost_gap)
            info["first_try"] = f"the {self.lost_frames} frame(s) before it were lost"
            info["after_lost"] = self.lost_frames
            if T is not None:
                return "recovered", self.pose @ T, info
        else:
            T, info = self.checked(src, depth_low, init, False, self.method, gap)
            if T is None and rec_method is not self.method:
                # point-to-plane failed a check: the hybrid term from the same prediction
                T, info2 = self.checked(src, depth_low, init, False, hybrid, gap)
                info2["first_try"] = info.get("reason")
                info = info2
                if T is not None:
                    info["term"] = "hybrid"
            if T is not None:
                return "tracking", self.anchored(src, depth_low, self.pose @ T, info), info
            # recovery: re-track from the last good pose with coarse, wide-basin settings
            T, info2 = self.checked(src, depth_low, np.eye(4), True, rec_method, gap)
            info2["first_try"] = info.get("first_try") or info.get("reason")
            info2.setdefault("second_try", info.get("reason"))
            info = info2
            if T is not None:
                return "recovered", self.pose @ T, info
        P = self.relocalise(src, depth_low, color_low, info)
        if P is not None:
            return "recovered", P, info
        return "lost", self.pose.copy(), info

    def anchored(self, src, depth_low, pose: np.ndarray, info: dict) -> np.ndarray:
        """The tracked `pose` moved cfg.anchor_blend of the way to the pose tracked against the
        nearest depth anchor (core.reconstruction.anchors); unchanged without one, when that
        tracking fails, or when the two disagree by more than ANCHOR_MAX_TRANSLATION /
        ANCHOR_MAX_ROTATION. Sets info["anchor"] (the anchor's frame) and info["anchor_mm"] (how
        far the two poses were apart), or info["anchor_skip"] (why not)."""
        a = self.anchors.nearest(pose) if len(self.anchors) else None
        if a is None:
            return pose
        T, inf = self.odometry(src, depth_low, np.linalg.inv(a.pose) @ pose, coarse=False,
                               method=self.method, target=self.anchors.target(a),
                               iterations=ANCHOR_ITERATIONS)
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

    def relocalise(self, src, depth_low, color_low, info: dict) -> np.ndarray | None:
        """Global relocalisation (core.reconstruction.relocalise): track the frame against the
        model seen from the keyframes whose small images resemble it most (those near the last
        good pose were already tried); -> world_from_camera or None. Sets
        info["relocalised_from"] (the keyframe's frame number) on success, info["relocalise"] on
        failure."""
        if not len(self.keyframes):
            return None
        cands = self.keyframes.candidates(depth_low, color_low, RELOCALISE_CANDIDATES, exclude_near=self.pose)
        if not cands:
            info["relocalise"] = "no similar keyframe"
            return None
        tried = []
        for score, kf in cands:
            dl, _, cl, vl = self.model_view(kf.pose)
            if not vl.any():
                continue
            T, inf = self.odometry(src, depth_low, np.eye(4), coarse=True, method=METHODS["hybrid"],
                                   target=as_target(dl, cl, vl))
            tried.append(kf.frame)
            if T is not None and (
                np.linalg.norm(T[:3, 3]) <= RELOCALISE_MAX_TRANSLATION
                and rotation_angle(T[:3, :3]) <= RELOCALISE_MAX_ROTATION
            ):
                info.update(inf)
                info.pop("reason", None)
                info["relocalised_from"] = kf.frame
                info["dissimilarity"] = float(score)
                return kf.pose @ T
        info["relocalise"] = f"tried keyframes {tried}: none tracked"
        return None
