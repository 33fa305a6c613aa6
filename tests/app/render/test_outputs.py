"""Outputs: MP4 via OpenCV, side-by-side and debug views (GPU-free)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from app.render.outputs import (
    VideoWriter,
    debug_mosaic,
    envmap_inset,
    mask_view,
    ratio_view,
    sample_pattern_view,
    shading_view,
    side_by_side,
)
from tests.fixtures_gl import Transfer


def test_mp4_writes_all_frames(tmp_path):
    path = tmp_path / "v.mp4"
    with VideoWriter(path, fps=10) as vw:
        for k in range(5):
            f = np.zeros((48, 64, 3), np.uint8)
            f[:, :, 0] = 50 * k
            vw.write(f)
        with pytest.raises(ValueError, match="differs"):
            vw.write(np.zeros((10, 10, 3), np.uint8))
    assert vw.frames == 5
    cap = cv2.VideoCapture(str(path))
    n = 0
    last = None
    while True:
        ok, fr = cap.read()
        if not ok:
            break
        n += 1
        last = fr
    cap.release()
    assert n == 5
    assert abs(int(last[..., 2].mean()) - 200) < 10  # red channel (BGR index 2) of the last frame
    with pytest.raises(ValueError, match="fps"):
        VideoWriter(tmp_path / "x.mp4", fps=0)


def test_side_by_side_and_mosaic():
    a = np.full((10, 8, 3), 10, np.uint8)
    b = np.full((10, 6, 3), 200, np.uint8)
    s = side_by_side(a, b, gap=2)
    assert s.shape == (10, 16, 3) and (s[:, :8] == 10).all() and (s[:, 10:] == 200).all()
    with pytest.raises(ValueError, match="heights"):
        side_by_side(a, b[:5])
    m = debug_mosaic([a, a, a], cols=2)
    assert m.shape == (20, 16, 3) and (m[10:, 8:] == 0).all()


def test_debug_views():
    h, w, n = 24, 32, 8
    img = np.full((h, w, 3), 200, np.uint8)
    tr = Transfer(n, np.zeros((3, 4, 16), np.float32), np.zeros((3, 4, 16), np.float32),
                  np.ones((3, 4), bool), np.array([[1, 2]], np.int32))
    v = sample_pattern_view(img, tr)
    assert tuple(v[4, 4]) == (0, 255, 0) and tuple(v[20, 28]) == (0, 255, 0)
    assert tuple(v[2, 1]) == (255, 0, 255) and tuple(v[0, 0]) == (100, 100, 100)
    m = np.zeros((h, w), bool)
    m[:5] = True
    mv = mask_view(img, m)
    assert (mv[5:] == 200).all() and (mv[:5] != 200).any()
    S = np.ones((h, w, 3), np.float32)
    known = np.ones((h, w), bool)
    known[0, 0] = False
    sv = shading_view(S, known)
    assert tuple(sv[0, 0]) == (96, 0, 0) and (sv[1:] == 255).all()
    rv = ratio_view(S, S * 0.5)
    assert abs(int(rv[3, 3, 0]) - 188) <= 1  # sRGB of 0.5
    env = np.zeros((16, 32, 3), np.float32)
    env[:, :16] = 1.0
    ins = envmap_inset(img, env, width_fraction=0.5)
    assert ins.shape == img.shape and (ins[-1] == 200).all()
    assert (ins[2:10, 16:30] != 200).any()
