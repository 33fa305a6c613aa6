"""Functions on camera rays and rigid transforms (numpy, OpenCV camera axes: x right, y down,
z forward).

Data forms: ray grids are (H, W, 3) with z = 1 (so a distance along the ray is the camera depth
in metres); vectors are (..., 3) float32 or float64; rigid transforms are (4, 4) float64
`a_from_b` matrices and rotations (3, 3).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from core.frames import Intrinsics


def camera_rays(intr: Intrinsics, dtype: type = np.float32) -> np.ndarray:
    """(H, W, 3) camera-frame ray directions with z = 1 through the pixel centres, computed and
    returned in `dtype` (float32 for the hot paths; float64 for a caller that rounds once at
    the end)."""
    u = (np.arange(intr.width, dtype=dtype) - dtype(intr.cx)) / dtype(intr.fx)
    v = (np.arange(intr.height, dtype=dtype) - dtype(intr.cy)) / dtype(intr.fy)
    d = np.empty((intr.height, intr.width, 3), dtype)  # every element written below
    d[..., 0] = u[None, :]
    d[..., 1] = v[:, None]
    d[..., 2] = 1.0
    return d


def rotate(v: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(..., 3) vectors times the (3, 3) matrix R (v @ R.T), in v's dtype. float32 / float64 go
    through OpenCV's `transform` (SIMD), much faster than numpy's matmul with an inner size of 3
    or `rotate_reference`'s three multiply-adds (docs/NOTES.md)."""
    if v.dtype not in (np.float32, np.float64) or v.size == 0 or v.ndim < 1 or v.shape[-1] != 3:
        return rotate_reference(v, R)
    out = cv2.transform(np.ascontiguousarray(v).reshape(-1, 1, 3), np.asarray(R, v.dtype))
    return out.reshape(v.shape)


def rotate_reference(v: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The reference of `rotate`: three multiply-adds in numpy (per output component i,
    v0 R[i, 0] + v1 R[i, 1] + v2 R[i, 2], summed in that order)."""
    R = np.asarray(R).astype(v.dtype if v.dtype.kind == "f" else np.float64, copy=False)
    return v[..., 0:1] * R[:, 0] + v[..., 1:2] * R[:, 1] + v[..., 2:3] * R[:, 2]


def is_rigid(T: np.ndarray) -> bool:
    """Whether T is a finite (4, 4) rigid transform (rotation orthonormal within 1e-3, det +1)."""
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return bool(np.allclose(R @ R.T, np.eye(3), atol=1e-3) and abs(np.linalg.det(R) - 1) < 1e-3)


def rotation_angle(R: np.ndarray) -> float:
    """Angle of the (3, 3) rotation R, radians in [0, pi]."""
    return float(math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))))


def look_at(eye: np.ndarray, target: np.ndarray, up) -> np.ndarray:
    """(4, 4) float64 world_from_camera of a camera at `eye` (3,) looking at `target` (3,), OpenCV
    axes: z towards the target, x = z x up (normalised), y = z x x (so y points away from `up`).
    When z is parallel to `up`, x = z x (1, 0, 0)."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T
