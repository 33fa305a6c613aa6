"""PNG files of images: (H, W, 3) uint8 sRGB in RGB order (OpenCV's BGR is handled here)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from core.frames import check_shape


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 RGB image as PNG (parent folders created). Returns the path.
    Raises ValueError for another shape or dtype, OSError when the file cannot be written."""
    img = np.asarray(image)
    check_shape("image", img, (None, None, 3), np.uint8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.ascontiguousarray(img[..., ::-1])):
        raise OSError(f"{path}: could not write PNG")
    return path


def read_png(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB from a PNG / JPEG file. Raises OSError when it cannot be read."""
    im = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if im is None:
        raise OSError(f"{path}: cannot read image")
    return np.ascontiguousarray(im[..., ::-1])
