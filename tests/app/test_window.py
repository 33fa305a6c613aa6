"""The live window's sizing (no display needed): the size it opens at, the letterbox, and the
cursor-to-image mapping through it."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from app.window import LiveApp, letterbox, window_size


@pytest.mark.parametrize(
    "image, screen, expect",
    [
        ((320, 240), None, (960, 720)),  # scaled up to the minimum width, aspect kept
        ((320, 240), (800, 600), (720, 540)),  # but within 90 % of the screen
        ((640, 480), (1920, 1080), (960, 720)),
        ((1280, 720), (1920, 1080), (1280, 720)),  # large enough: unchanged
        ((1920, 1080), (1920, 1080), (1728, 972)),  # larger than the screen: scaled down
    ],
)
def test_window_size(image, screen, expect):
    w, h = window_size(image, screen)
    assert (w, h) == expect
    assert abs(w / h - image[0] / image[1]) < 0.01


def test_letterbox_keeps_aspect_and_centres():
    assert letterbox((320, 240), (720, 540)) == (0, 0, 720, 540)
    assert letterbox((320, 240), (1000, 540)) == (140, 0, 720, 540)  # pillar box
    assert letterbox((640, 240), (640, 480)) == (0, 120, 640, 240)  # letter box


def test_cursor_maps_through_the_letterbox():
    app = SimpleNamespace(image_size=(320, 240), win_size=(1000, 540))
    u, v = LiveApp.window_to_image(app, 140 + 360, 270)  # the window's centre of the image
    assert (u, v) == (160.0, 120.0)
    assert LiveApp.window_to_image(app, 140, 0) == (0.0, 0.0)
    assert LiveApp.window_to_image(app, 0, 0)[0] < 0  # in the border: outside the image
