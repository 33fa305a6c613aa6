"""Operations on (H, W) bool image masks (True = the pixel is in)."""

from __future__ import annotations

import cv2
import numpy as np


def dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    """(H, W) bool mask dilated by a (2r+1) square, r = `radius` pixels >= 0 -> a new (H, W) bool
    array (a copy when there is nothing to grow: radius 0 or an empty mask)."""
    mask = np.asarray(mask, dtype=bool)
    if radius < 0:
        raise ValueError(f"dilation radius must be >= 0, got {radius}")
    if radius == 0 or not mask.any():
        return mask.copy()
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    return cv2.dilate(mask.astype(np.uint8), k) > 0
