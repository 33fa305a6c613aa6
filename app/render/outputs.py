"""Video output (MP4, OpenCV VideoWriter, mp4v), side-by-side and debug views; PNG files are
core.images'.

All images are (H, W, 3) uint8 sRGB in RGB order (OpenCV's BGR is handled here); float inputs of
the debug views are linear RGB.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from core.frames import check_shape, linear_to_srgb8
from core.light.envmap import percentile_preview


def _rgb8(name: str, img: np.ndarray) -> np.ndarray:
    """`img` as an array, checked to be (H, W, 3) uint8 (the error names it `name`)."""
    img = np.asarray(img)
    check_shape(name, img, (None, None, 3), np.uint8)
    return img


class VideoWriter:
    """MP4 (mp4v) writer of (H, W, 3) uint8 RGB frames; the size is fixed by the first frame
    (or `size` = (W, H)). A context manager; `.frames` counts written frames."""

    def __init__(self, path: str | Path, fps: float = 30.0, size: tuple[int, int] | None = None,
                 fourcc: str = "mp4v"):
        if fps <= 0:
            raise ValueError(f"VideoWriter: fps must be > 0, got {fps}")
        self.path = Path(path)
        self.fps = float(fps)
        self.fourcc = fourcc
        self.size = size
        self.frames = 0
        self._w = None
        if size is not None:
            self._open(size)

    def _open(self, size):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._w = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*self.fourcc), self.fps,
                                  (int(size[0]), int(size[1])))
        if not self._w.isOpened():
            raise OSError(f"{self.path}: OpenCV VideoWriter could not open ({self.fourcc})")
        self.size = (int(size[0]), int(size[1]))

    def write(self, frame: np.ndarray) -> None:
        """Append one (H, W, 3) uint8 RGB frame of the writer's size."""
        img = _rgb8("video frame", frame)
        if self._w is None:
            self._open((img.shape[1], img.shape[0]))
        if (img.shape[1], img.shape[0]) != self.size:
            raise ValueError(f"video frame {img.shape[1]}x{img.shape[0]} differs from {self.size}")
        self._w.write(np.ascontiguousarray(img[..., ::-1]))
        self.frames += 1

    def close(self) -> None:
        """Finish the file (safe to call twice)."""
        if self._w is not None:
            self._w.release()
            self._w = None

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def side_by_side(left: np.ndarray, right: np.ndarray, gap: int = 0) -> np.ndarray:
    """(H, W1 + gap + W2, 3): e.g. camera | AR. Heights must agree."""
    a, b = _rgb8("left", left), _rgb8("right", right)
    if a.shape[0] != b.shape[0]:
        raise ValueError(f"side_by_side: heights differ ({a.shape[0]} vs {b.shape[0]})")
    parts = [a] + ([np.zeros((a.shape[0], gap, 3), np.uint8)] if gap else []) + [b]
    return np.concatenate(parts, axis=1)


def sample_pattern_view(image: np.ndarray, transfer, dim: float = 0.5) -> np.ndarray:
    """Darkened image with the regular grid samples (green) and the dense samples (magenta)."""
    img = (_rgb8("image", image).astype(np.float32) * dim).astype(np.uint8)
    h, w = img.shape[:2]
    n = int(transfer.spacing)
    gy = np.minimum(np.arange(-(-h // n)) * n + n // 2, h - 1)
    gx = np.minimum(np.arange(-(-w // n)) * n + n // 2, w - 1)
    yy, xx = np.meshgrid(gy, gx, indexing="ij")
    valid = getattr(transfer, "grid_valid", None)
    sel = np.ones(yy.shape, bool) if valid is None else np.asarray(valid, bool)
    img[yy[sel], xx[sel]] = (0, 255, 0)
    dp = getattr(transfer, "dense_pixels", None)
    if dp is not None and len(dp):
        dp = np.asarray(dp)
        img[dp[:, 1], dp[:, 0]] = (255, 0, 255)
    return img


def mask_view(image: np.ndarray, mask: np.ndarray, color=(0, 160, 255), alpha: float = 0.5) -> np.ndarray:
    """Overlay of an (H, W) bool mask, e.g. the visibility-state cache's "unoccluded" pixels."""
    img = _rgb8("image", image)
    m = np.asarray(mask, bool)
    check_shape("mask", m, img.shape[:2])
    out = img.astype(np.float32)
    out[m] = out[m] * (1 - alpha) + np.asarray(color, np.float32) * alpha
    return np.round(out).astype(np.uint8)


def shading_view(shading: np.ndarray, known: np.ndarray | None = None, scale: float | None = None) -> np.ndarray:
    """Linear (H, W, 3) shading map -> uint8 sRGB, scaled so its 99th percentile maps to 1
    (or by `scale`); unknown pixels shown in dark red."""
    s = np.asarray(shading, np.float32)
    check_shape("shading", s, (None, None, 3))
    if scale is None:
        sel = s if known is None else s[np.asarray(known, bool)]
        p = float(np.percentile(sel, 99)) if sel.size else 1.0
        scale = 1.0 / p if p > 0 else 1.0
    out = linear_to_srgb8(np.maximum(s, 0) * scale)
    if known is not None:
        out[~np.asarray(known, bool)] = (96, 0, 0)
    return out


def ratio_view(shading_real: np.ndarray, shading_full: np.ndarray, floor: float = 1e-4) -> np.ndarray:
    """Differential ratio (L.T_full)/(L.T_real) as grey (1 = white; shadows darker)."""
    r = np.clip(np.asarray(shading_full) / np.maximum(np.asarray(shading_real), floor), 0, 1)
    return linear_to_srgb8(r.mean(-1, keepdims=True).repeat(3, -1))


def envmap_inset(image: np.ndarray, envmap: np.ndarray, width_fraction: float = 0.3,
                 corner: str = "top-right", border: int = 2) -> np.ndarray:
    """Paste an environment map (h, w, 3) (float linear, scaled to its max, or uint8 sRGB) into a
    corner of `image`, `width_fraction` of its width, with a white border."""
    img = _rgb8("image", image).copy()
    env = np.asarray(envmap)
    check_shape("envmap", env, (None, None, 3))
    if env.dtype != np.uint8:
        env = percentile_preview(env, 100)
    H, W = img.shape[:2]
    iw = max(4, int(W * width_fraction))
    ih = max(2, int(round(iw * env.shape[0] / env.shape[1])))
    ih = min(ih, H - 2 * border)
    small = cv2.resize(env, (iw, ih), interpolation=cv2.INTER_AREA)
    y0 = border if "top" in corner else H - ih - border
    x0 = W - iw - border if "right" in corner else border
    img[max(0, y0 - border): y0 + ih + border, max(0, x0 - border): x0 + iw + border] = 255
    img[y0: y0 + ih, x0: x0 + iw] = small
    return img


def debug_mosaic(views: list[np.ndarray], cols: int = 2) -> np.ndarray:
    """Tile equally sized (H, W, 3) uint8 views into a grid (row-major, black fill)."""
    if not views:
        raise ValueError("debug_mosaic: no views")
    h, w = views[0].shape[:2]
    for i, v in enumerate(views):
        check_shape(f"view {i}", v, (h, w, 3), np.uint8)
    rows = -(-len(views) // cols)
    out = np.zeros((rows * h, cols * w, 3), np.uint8)
    for i, v in enumerate(views):
        r, c = divmod(i, cols)
        out[r * h: (r + 1) * h, c * w: (c + 1) * w] = v
    return out
