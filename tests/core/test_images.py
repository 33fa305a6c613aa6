"""core.images: PNG files of (H, W, 3) uint8 RGB images (RGB order kept, bad input raises)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from core.images import read_png, write_png


def test_png_roundtrip_keeps_rgb(tmp_path, rng):
    img = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    img[0, 0] = (255, 0, 0)
    p = write_png(tmp_path / "sub" / "a.png", img)
    back = read_png(p)
    assert (back == img).all()
    assert tuple(cv2.imread(str(p))[0, 0]) == (0, 0, 255)  # stored as BGR on disk
    with pytest.raises(ValueError, match="uint8"):
        write_png(tmp_path / "b.png", img.astype(np.float32))
    with pytest.raises(OSError):
        read_png(tmp_path / "missing.png")
