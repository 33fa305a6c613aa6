"""Depth anchors: raw low-resolution frames that hold frame-to-model tracking from drifting.

Frame-to-model tracking (KinectFusion) fuses each frame at its tracked pose and tracks the next
frame against the fused model. The model's raycast is slightly biased against the frames
(Open3D's integration reads the nearest pixel, so steep surfaces are fused as pixel-wide steps),
and each frame moves the camera by that bias; fusing at the moved pose moves the model by the
bias over the weight cap. The loop has no fixed point, so the pose walks by centimetres over
hundreds of frames (benchmarks/bench_long.py; docs/NOTES.md).

An anchor is a frame's own low-resolution depth (and colour) with its tracked pose, kept while
tracking is good, one every `min_translation` / `min_rotation` of camera motion (as keyframe-based
visual odometry keeps them: Kerl et al., "Dense visual SLAM for RGB-D cameras", IROS 2013). It is
raw data, never fused, so it does not move. Each well-tracked frame is also tracked against the
nearest anchor, and its pose moves the fraction `blend` of the way from the model's answer to the
anchor's (a complementary filter: the model's pose is the smoother one from frame to frame, the
anchor's is the one without drift). With a still camera every frame is held to the first frame;
a camera that comes back to where it has been is held to the anchors of its first pass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from core.reconstruction.relocalise import most_redundant, pose_offsets


@dataclass
class Anchor:
    pose: np.ndarray  # world_from_camera (4, 4) float64
    depth: np.ndarray  # (h, w) float32 metres at the tracking resolution, 0 = invalid
    color: np.ndarray  # (h, w, 3) uint8, linear colour x 255 (the odometry's colour term)
    frame: int


def pose_distance(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(translation m, rotation rad) between two world_from_camera poses."""
    t, r = pose_offsets(a[None], b)
    return float(t[0]), float(r[0])


def blend_poses(a: np.ndarray, b: np.ndarray, w: float) -> np.ndarray:
    """The pose the fraction `w` of the way from `a` to `b` (0 -> a, 1 -> b): the rotation along
    the geodesic (a · exp(w · log(a^-1 b))), the translation linearly."""
    R = a[:3, :3].T @ b[:3, :3]
    rvec, _ = cv2.Rodrigues(R)
    Rw, _ = cv2.Rodrigues(rvec * w)
    out = np.eye(4)
    out[:3, :3] = a[:3, :3] @ Rw
    out[:3, 3] = (1.0 - w) * a[:3, 3] + w * b[:3, 3]
    return out


class AnchorSet:
    """Anchors (see the module docstring), at most `capacity`; the most redundant one (nearest to
    another) is replaced when full."""

    def __init__(self, capacity: int = 64, min_translation: float = 0.15,
                 min_rotation: float = math.radians(15.0)):
        self.capacity = int(capacity)
        self.min_translation = float(min_translation)
        self.min_rotation = float(min_rotation)
        self.anchors: list[Anchor] = []

    def __len__(self) -> int:
        return len(self.anchors)

    def nearest(self, pose: np.ndarray) -> Anchor | None:
        """The anchor within the add distance of `pose` with the smallest translation + rotation
        (a radian counted as 1 m), or None."""
        if not self.anchors:
            return None
        t, r = pose_offsets(np.array([a.pose for a in self.anchors]), pose)
        d = np.where((t < self.min_translation) & (r < self.min_rotation), t + r, np.inf)
        k = int(np.argmin(d))
        return self.anchors[k] if np.isfinite(d[k]) else None

    def maybe_add(self, pose, depth, color, frame: int) -> bool:
        """Keep (depth, colour linear 0..1) at `pose` when no anchor is near; True when added."""
        if self.capacity <= 0 or self.nearest(pose) is not None:
            return False
        if not (np.asarray(depth) > 0).any():
            return False
        c8 = np.clip(np.asarray(color, np.float32) * 255.0 + 0.5, 0, 255).astype(np.uint8)
        a = Anchor(np.array(pose, np.float64), np.array(depth, np.float32), c8, int(frame))
        if len(self.anchors) < self.capacity:
            self.anchors.append(a)
            return True
        self.anchors[most_redundant(np.array([k.pose[:3, 3] for k in self.anchors]))] = a
        return True

    def target(self, a: Anchor) -> tuple[np.ndarray, np.ndarray]:
        """(depth, colour float32 0..1) of an anchor, as an odometry target."""
        return a.depth, a.color.astype(np.float32) * (1.0 / 255.0)

    # -- persistence (with Reconstruction.save / load) ----------------------------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        a = self.anchors
        return {
            "poses": np.array([k.pose for k in a], np.float64).reshape(len(a), 4, 4),
            "depth": np.array([k.depth for k in a], np.float32),
            "color": np.array([k.color for k in a], np.uint8),
            "frame": np.array([k.frame for k in a], np.int64),
        }

    def load_arrays(self, arrs) -> None:
        self.anchors = [
            Anchor(np.array(p, np.float64), np.array(d, np.float32), np.array(c, np.uint8), int(f))
            for p, d, c, f in zip(arrs["poses"], arrs["depth"], arrs["color"], arrs["frame"])
        ][: max(self.capacity, 0)]
