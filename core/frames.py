"""Frames and camera intrinsics: the data every stage passes around.

Conventions (docs/DESIGN.md section 2): OpenCV camera axes, pixel centres at integer coordinates,
colour 8-bit sRGB on entry, depth float32 metres with 0 = invalid, poses `world_from_camera`.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from core.errors import FrameError
from core.tolerances import TOL


@contextlib.contextmanager
def keep_partial(save: Callable[[str], str | None], bar=None) -> Iterator[None]:
    """Around a per-frame loop whose outputs are written at the end: if the loop stops early (a
    bad frame, any other error, Ctrl-C or a stop signal), `save(reason)` writes what was done so far and returns a
    phrase saying where it is (None: nothing to keep). The phrase is added to the exception as a
    note (the CLI prints it on the error's line) and the exception goes on unchanged. A failing
    `save` only adds a note saying so: the first error is the one reported. `bar` (a progress bar,
    or None) is closed when the loop ends either way, before `save`, so that the error's line
    starts on a line of its own."""
    try:
        try:
            yield
        finally:
            if bar is not None:
                bar.close()
    except (Exception, KeyboardInterrupt) as e:
        if isinstance(e, KeyboardInterrupt):  # Ctrl-C, or a signal the CLI turns into one
            reason = str(e) or "interrupted"
        else:
            reason = str(e) or type(e).__name__
        try:
            kept = save(reason)
        except Exception as e2:  # noqa: BLE001 - reported as a note, the first error goes on
            kept = f"could not keep the frames done so far ({type(e2).__name__}: {e2})"
        if kept:
            e.add_note(kept)
        raise


def check_shape(name: str, a: np.ndarray, shape: tuple, dtype=None) -> None:
    """Check `a` against `shape` (None = any size for that axis) and optional dtype; raise ValueError."""
    if not isinstance(a, np.ndarray):
        raise ValueError(f"{name}: expected numpy array, got {type(a).__name__}")
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {a.shape}")
    if dtype is not None and a.dtype != np.dtype(dtype):
        raise ValueError(f"{name}: expected dtype {np.dtype(dtype)}, got {a.dtype}")


def check_same_shape(a: np.ndarray, b: np.ndarray, what: str = "arrays") -> None:
    """Raise ValueError naming `what` when the two arrays' shapes differ."""
    if a.shape != b.shape:
        raise ValueError(f"{what} differ in shape: {a.shape} vs {b.shape}")


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels; (cx, cy) in the pixel-centre convention (cx = 319.5 is the
    middle of a 640-wide image)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def validate(self, source: str = "intrinsics") -> Intrinsics:
        """Raise FrameError naming `source` when the values are absurd; return self."""
        vals = (self.fx, self.fy, self.cx, self.cy)
        if not all(np.isfinite(v) for v in vals):
            raise FrameError(f"{source}: intrinsics contain NaN/inf: {vals}")
        if self.width <= 0 or self.height <= 0:
            raise FrameError(f"{source}: image size must be positive, got {self.width}x{self.height}")
        if self.fx <= 0 or self.fy <= 0:
            raise FrameError(f"{source}: focal lengths must be > 0, got fx={self.fx}, fy={self.fy}")
        lo, hi = TOL.focal_min_per_side, TOL.focal_max_per_side
        if not (lo <= self.fx / self.width <= hi and lo <= self.fy / self.height <= hi):
            raise FrameError(
                f"{source}: focal lengths fx={self.fx:g}, fy={self.fy:g} px are implausible for a "
                f"{self.width}x{self.height} image (expected {lo:g} to {hi:g} times the image side, "
                f"e.g. about {0.87 * self.width:.0f} for a 60-degree view); are they in pixels?"
            )
        if not (-0.5 <= self.cx <= self.width - 0.5 and -0.5 <= self.cy <= self.height - 0.5):
            raise FrameError(
                f"{source}: principal point ({self.cx}, {self.cy}) lies outside the "
                f"{self.width}x{self.height} image"
            )
        return self

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 camera matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], dtype=np.float64)

    def scaled(self, factor: float) -> Intrinsics:
        """Intrinsics of the image resized by `factor` (e.g. 0.5 for half size), pixel-centre exact."""
        w = int(round(self.width * factor))
        h = int(round(self.height * factor))
        sx, sy = w / self.width, h / self.height
        return Intrinsics(
            self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5, w, h
        )

    def to_open3d_json(self) -> dict:
        """Open3D PinholeCameraIntrinsic JSON (intrinsic_matrix column-major)."""
        return {
            "width": self.width,
            "height": self.height,
            "intrinsic_matrix": [self.fx, 0.0, 0.0, 0.0, self.fy, 0.0, self.cx, self.cy, 1.0],
        }

    @staticmethod
    def from_open3d_json(d: dict, source: str = "intrinsics") -> Intrinsics:
        try:
            m = [float(v) for v in d["intrinsic_matrix"]]
            w, h = int(d["width"]), int(d["height"])
        except (KeyError, TypeError, ValueError) as e:
            raise FrameError(f"{source}: not an Open3D PinholeCameraIntrinsic JSON ({e})") from None
        if len(m) != 9:
            raise FrameError(f"{source}: intrinsic_matrix must have 9 values, got {len(m)}")
        return Intrinsics(m[0], m[4], m[6], m[7], w, h).validate(source)

    @staticmethod
    def load(path: str | Path) -> Intrinsics:
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError:
            raise FrameError(f"{path}: intrinsics file not found") from None
        except json.JSONDecodeError as e:
            raise FrameError(f"{path}: not valid JSON ({e})") from None
        except UnicodeDecodeError:
            raise FrameError(f"{path}: not a text file (intrinsics are Open3D JSON)") from None
        except OSError as e:  # a folder, no permission, ...
            raise FrameError(f"{path}: cannot read intrinsics file ({e.strerror})") from None
        return Intrinsics.from_open3d_json(d, str(path))

    def to_open3d(self):
        """open3d.camera.PinholeCameraIntrinsic (Open3D loads here, not when core.frames does:
        every tool imports this module, few need Open3D's camera type)."""
        import open3d as o3d

        return o3d.camera.PinholeCameraIntrinsic(
            self.width, self.height, self.fx, self.fy, self.cx, self.cy
        )


@dataclass
class RGBDFrame:
    """One RGB-D frame.

    color : (H, W, 3) uint8, sRGB
    depth : (H, W) float32, metres, 0 = invalid (never NaN/inf/negative)
    timestamp : seconds as recorded
    intrinsics : of both images (depth registered to colour)
    index : frame index in its source
    world_from_camera : optional (4, 4) float64 ground-truth / recorded pose
    light : optional (16, 3) float64 ground-truth SH light, world frame
    exposure : optional camera-reported exposure (relative gain), None when unknown
    gravity : optional (3,) float64, m/s^2: the direction gravity pulls (down, towards the floor)
        in this frame's colour camera axes, from the sensor's IMU (the accelerometer's reading
        negated); None without an IMU
    """

    color: np.ndarray
    depth: np.ndarray
    timestamp: float
    intrinsics: Intrinsics
    index: int = 0
    world_from_camera: np.ndarray | None = None
    light: np.ndarray | None = None
    exposure: float | None = None
    meta: dict = field(default_factory=dict)
    gravity: np.ndarray | None = None

    def __post_init__(self):
        h, w = self.intrinsics.height, self.intrinsics.width
        src = f"frame {self.index}"
        if self.color.shape[:2] != self.depth.shape[:2]:
            raise FrameError(
                f"{src}: colour {self.color.shape[1]}x{self.color.shape[0]} and depth "
                f"{self.depth.shape[1]}x{self.depth.shape[0]} differ in size"
            )
        if self.color.shape[:2] != (h, w):
            raise FrameError(
                f"{src}: image {self.color.shape[1]}x{self.color.shape[0]} does not match "
                f"intrinsics {w}x{h}"
            )
        check_shape(f"{src} color", self.color, (h, w, 3), np.uint8)
        check_shape(f"{src} depth", self.depth, (h, w), np.float32)
        if self.gravity is not None:
            g = np.asarray(self.gravity, dtype=np.float64)
            if g.shape != (3,) or not np.all(np.isfinite(g)) or np.linalg.norm(g) < 1e-6:
                raise FrameError(f"{src}: gravity must be a finite non-zero (3,) vector, got {self.gravity!r}")
            self.gravity = g

    def with_(self, **kw) -> RGBDFrame:
        return replace(self, **kw)


def sanitize_depth(depth: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """Raw depth (any numeric dtype) times `scale` -> (H, W) float32 metres; NaN, inf, negative and
    zero become 0 (invalid)."""
    d = np.asarray(depth, dtype=np.float32) * np.float32(scale)
    bad = ~np.isfinite(d) | (d <= 0)
    d[bad] = 0.0
    return d


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB in [0, 1] (or uint8) -> linear, float32."""
    c = np.asarray(c)
    if c.dtype == np.uint8:
        c = c.astype(np.float32) / 255.0
    c = c.astype(np.float32, copy=False)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


#: uint8 sRGB -> float32 linear lookup table (256,): index it with a uint8 image, 1 ms instead of 6.
SRGB8_TO_LINEAR = srgb_to_linear(np.arange(256, dtype=np.uint8))


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """Linear float -> sRGB float in [0, 1] (clipped)."""
    c = np.clip(np.asarray(c, dtype=np.float32), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * np.power(c, 1 / 2.4) - 0.055).astype(
        np.float32
    )


def linear_to_srgb8(c: np.ndarray) -> np.ndarray:
    """Linear float -> uint8 sRGB (rounded)."""
    return np.round(linear_to_srgb(c) * 255.0).astype(np.uint8)


def backproject(depth: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """depth : (H, W) float32 metres -> (H, W, 3) float32 camera-frame points (0 depth -> 0 point)."""
    h, w = depth.shape
    u = np.arange(w, dtype=np.float32)[None, :]
    v = np.arange(h, dtype=np.float32)[:, None]
    x = (u - intr.cx) / intr.fx * depth
    y = (v - intr.cy) / intr.fy * depth
    return np.stack([x, y, depth.astype(np.float32)], axis=-1)


def project(points_cam: np.ndarray, intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """points_cam : (..., 3) camera frame -> (uv (..., 2) float pixel coords, z (...,) metres)."""
    p = np.asarray(points_cam)
    z = p[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intr.fx * p[..., 0] / z + intr.cx
        v = intr.fy * p[..., 1] / z + intr.cy
    return np.stack([u, v], axis=-1), z


def transform_points(a_from_b: np.ndarray, p_b: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (..., 3) points."""
    R = a_from_b[:3, :3].astype(p_b.dtype, copy=False)
    t = a_from_b[:3, 3].astype(p_b.dtype, copy=False)
    return p_b @ R.T + t


def rotate_vectors(a_from_b: np.ndarray, v_b: np.ndarray) -> np.ndarray:
    """Apply the rotation of a (4, 4) transform to (..., 3) vectors."""
    return v_b @ a_from_b[:3, :3].astype(v_b.dtype, copy=False).T
