"""Decoding the image files of a recording: colour to (H, W, 3) uint8 sRGB (RGB order), depth to
the raw (H, W) array of its file (uint16 PNG, float32 metres in EXR / NPY) and raw depth to
(H, W) float32 metres with 0 = invalid.

Depth scale is in raw units per metre (Open3D's convention): metres = raw / depth_scale.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import OpenEXR

from core.frames import FrameError, sanitize_depth
from core.tolerances import TOL

#: raw 16-bit depth value that sensors use for "saturated / no reading"; read as invalid (0).
DEPTH_SATURATED = 65535


def decode_depth(raw: np.ndarray, depth_scale: float) -> np.ndarray:
    """Raw depth -> (H, W) float32 metres, 0 = invalid.

    raw : (H, W) uint16 (units of 1/depth_scale metres; 0 and 65535 are invalid) or float (metres
    when depth_scale = 1). NaN, inf, negative, and depths outside
    [TOL.depth_min_valid, TOL.depth_max_valid] become 0.
    """
    if raw.ndim == 3:
        raw = raw[..., 0]
    d = sanitize_depth(raw, 1.0 / depth_scale)
    if np.issubdtype(raw.dtype, np.integer):
        d[raw == DEPTH_SATURATED] = 0.0
    d[(d < TOL.depth_min_valid) | (d > TOL.depth_max_valid)] = 0.0
    return d


def _read_bytes(path: Path, what: str, index: int) -> np.ndarray:
    """The file's bytes; an unreadable or empty file (a write cut off before its first byte) is a
    FrameError naming the frame and the file."""
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as err:
        raise FrameError(f"frame {index}: cannot read {what} file {path} ({err})") from None
    if data.size == 0:
        raise FrameError(f"frame {index}: {what} file {path} is empty (0 bytes; cut off while written?)")
    return data


def _read_color_file(path: Path, index: int) -> np.ndarray:
    """-> (H, W, 3) uint8 sRGB (RGB order). 16-bit colour is reduced to 8 bit; grey is expanded."""
    img = cv2.imdecode(_read_bytes(path, "colour", index), cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        raise FrameError(
            f"frame {index}: cannot decode colour image {path} (corrupt or not an image)"
        )
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise FrameError(f"frame {index}: colour image {path} has unsupported dtype {img.dtype}")
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    else:
        raise FrameError(f"frame {index}: colour image {path} has {img.shape[2]} channels")
    return np.ascontiguousarray(img)


def _read_depth_file(path: Path, index: int) -> np.ndarray:
    """-> raw (H, W) depth: uint16 (PNG) or float32 metres (EXR, NPY)."""
    suffix = path.suffix.lower()
    if suffix == ".npy":
        try:
            d = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as err:
            raise FrameError(f"frame {index}: cannot decode depth {path} ({err})") from None
    elif suffix == ".exr":
        d = _read_exr(path, index)
    else:
        d = cv2.imdecode(_read_bytes(path, "depth", index), cv2.IMREAD_UNCHANGED)
        if d is None or d.size == 0:
            raise FrameError(
                f"frame {index}: cannot decode depth image {path} (corrupt or not an image)"
            )
    if d.ndim == 3:
        d = d[..., 0]
    if d.ndim != 2:
        raise FrameError(f"frame {index}: depth {path} must be one channel, got shape {d.shape}")
    if d.dtype == np.uint8:
        raise FrameError(f"frame {index}: depth {path} is 8-bit; expected 16-bit or float depth")
    return d


def _read_exr(path: Path, index: int) -> np.ndarray:
    try:
        with OpenEXR.File(str(path)) as f:
            ch = f.channels()
            for name in ("Z", "Y", "R", "depth", "RGB", "RGBA"):
                if name in ch:
                    return np.asarray(ch[name].pixels, dtype=np.float32)
            return np.asarray(next(iter(ch.values())).pixels, dtype=np.float32)
    except Exception as err:  # OpenEXR raises bare RuntimeError/OSError on bad files
        raise FrameError(f"frame {index}: cannot decode depth {path} ({err})") from None
