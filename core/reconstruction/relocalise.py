"""Global relocalisation: a keyframe database of small blurry images (PTAM's relocaliser).

While tracking is good, `KeyframeDB.maybe_add` keeps a keyframe (world_from_camera pose and a
40x30 "small blurry image": zero-mean, unit-variance grey plus depth) whenever the camera is
further than `min_translation` / `min_rotation` from every stored keyframe, up to `capacity`
keyframes (then the one nearest to another keyframe is replaced, so the set stays spread over
the places seen). When tracking is lost and the camera is no longer near the last good view,
`KeyframeDB.candidates` ranks the keyframes by how much their small image resembles the current
frame's; the caller (core.reconstruction.tracking) raycasts the model from each candidate's pose and
tracks the frame against it from there, accepting the first that passes the odometry checks.

Klein & Murray, "Parallel tracking and mapping for small AR workspaces" (ISMAR 2007) and
"Improving the agility of keyframe-based SLAM" (ECCV 2008) relocalise the same way (grey only);
the depth channel here separates views of similar texture at different distances.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

#: size of the small blurry image (width, height), pixels.
THUMB_SIZE = (40, 30)
#: Gaussian blur of the small image, pixels (PTAM: sigma 2.5 at 40x30).
THUMB_SIGMA = 2.5
#: depth differences are measured in units of this, metres (a small-image pixel's depth noise
#: plus misalignment between nearby views).
DEPTH_SCALE = 0.15
#: a candidate whose dissimilarity exceeds this is not tried (a frame that resembles nothing).
MAX_DISSIMILARITY = 1.5


@dataclass
class Keyframe:
    pose: np.ndarray  # world_from_camera (4, 4) float64
    grey: np.ndarray  # (30, 40) float32, zero mean, unit variance over the whole image
    depth: np.ndarray  # (30, 40) float32 metres, 0 = invalid
    frame: int  # frame number it was taken at


def small_image(depth: np.ndarray, color: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(depth (h, w) metres, colour (h, w, 3) linear 0..1) -> (grey, depth) small blurry images."""
    w, h = THUMB_SIZE
    g = np.asarray(color, np.float32) @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    g = cv2.resize(np.sqrt(np.maximum(g, 0)), (w, h), interpolation=cv2.INTER_AREA)
    g = cv2.GaussianBlur(g, (0, 0), THUMB_SIGMA)
    s = float(g.std())
    g = (g - float(g.mean())) / (s if s > 1e-6 else 1.0)
    d = np.asarray(depth, np.float32)
    valid = (d > 0).astype(np.float32)
    ds = cv2.resize(np.where(d > 0, d, 0).astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
    vs = cv2.resize(valid, (w, h), interpolation=cv2.INTER_AREA)
    dm = np.where(vs > 0.5, ds / np.maximum(vs, 1e-6), 0).astype(np.float32)
    return g.astype(np.float32), dm


def pose_offsets(poses: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, 4, 4) world_from_camera poses against one pose -> (translation m (K,), rotation rad
    (K,))."""
    P = np.asarray(poses, np.float64).reshape(-1, 4, 4)
    t = np.linalg.norm(P[:, :3, 3] - pose[:3, 3], axis=1)
    cos = (np.einsum("kij,ij->k", P[:, :3, :3], pose[:3, :3]) - 1) / 2  # trace(Ra^T Rb)
    return t, np.arccos(np.clip(cos, -1.0, 1.0))


def most_redundant(positions: np.ndarray) -> int:
    """Index of the position (N, 3) nearest to another one: the one a full set replaces."""
    P = np.asarray(positions, np.float64)
    D = np.linalg.norm(P[:, None] - P[None], axis=-1) + np.eye(len(P)) * 1e9
    return int(np.argmin(D.min(axis=1)))


def dissimilarity(grey_a, depth_a, grey_b, depth_b) -> float:
    """Mean squared grey difference (of unit-variance images: 0 same, ~2 unrelated) plus the mean
    squared depth difference in DEPTH_SCALE units where both are valid (capped at 1 per pixel);
    pixels valid in only one image count 1."""
    eg = float(np.mean((grey_a - grey_b) ** 2))
    va, vb = depth_a > 0, depth_b > 0
    both = va & vb
    one = va ^ vb
    n = max(int((va | vb).sum()), 1)
    dd = np.minimum(((depth_a - depth_b)[both] / DEPTH_SCALE) ** 2, 1.0)
    ed = (float(dd.sum()) + float(one.sum())) / n
    return 0.5 * eg + ed


class KeyframeDB:
    """Keyframes for global relocalisation (see the module docstring)."""

    def __init__(self, capacity: int = 200, min_translation: float = 0.15,
                 min_rotation: float = math.radians(15.0)):
        self.capacity = int(capacity)
        self.min_translation = float(min_translation)
        self.min_rotation = float(min_rotation)
        self.keyframes: list[Keyframe] = []

    def __len__(self) -> int:
        return len(self.keyframes)

    def _near(self, pose: np.ndarray) -> np.ndarray:
        """(K,) bool: keyframes within the add distance of `pose` (translation and rotation)."""
        t, ang = pose_offsets(np.array([k.pose for k in self.keyframes]), pose)
        return (t < self.min_translation) & (ang < self.min_rotation)

    def _far_from_all(self, pose: np.ndarray) -> bool:
        return not self.keyframes or not self._near(pose).any()

    def maybe_add(self, pose, depth, color, frame: int) -> bool:
        """Keep a keyframe at `pose` if no stored one is near it; True when added."""
        if self.capacity <= 0 or not self._far_from_all(pose):
            return False
        g, d = small_image(depth, color)
        if not (d > 0).any():
            return False
        kf = Keyframe(np.array(pose, np.float64), g, d, int(frame))
        if len(self.keyframes) < self.capacity:
            self.keyframes.append(kf)
            return True
        # full: replace the keyframe closest to another (the most redundant one)
        self.keyframes[most_redundant(np.array([k.pose[:3, 3] for k in self.keyframes]))] = kf
        return True

    def candidates(self, depth, color, k: int = 3, exclude_near: np.ndarray | None = None):
        """The `k` keyframes most like this frame, as [(dissimilarity, Keyframe)], best first;
        keyframes within the add distance of `exclude_near` (a pose already tried) are skipped."""
        if not self.keyframes:
            return []
        g, d = small_image(depth, color)
        skip = self._near(exclude_near) if exclude_near is not None else np.zeros(len(self), bool)
        scored = []
        for kf, near in zip(self.keyframes, skip):
            if near:
                continue
            s = dissimilarity(g, d, kf.grey, kf.depth)
            if s <= MAX_DISSIMILARITY:
                scored.append((s, kf))
        scored.sort(key=lambda x: x[0])
        return scored[:k]

    # -- persistence (with Reconstruction.save / load) ----------------------------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        n = len(self.keyframes)
        w, h = THUMB_SIZE
        return {
            "poses": np.array([k.pose for k in self.keyframes]).reshape(n, 4, 4),
            "grey": np.array([k.grey for k in self.keyframes], np.float32).reshape(n, h, w),
            "depth": np.array([k.depth for k in self.keyframes], np.float32).reshape(n, h, w),
            "frame": np.array([k.frame for k in self.keyframes], np.int64),
        }

    def load_arrays(self, a) -> None:
        self.keyframes = [
            Keyframe(np.array(p, np.float64), np.array(g, np.float32), np.array(d, np.float32), int(f))
            for p, g, d, f in zip(a["poses"], a["grey"], a["depth"], a["frame"])
        ]
