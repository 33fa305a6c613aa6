"""app.hud: the floor's state is a line of its own ("looking for the floor" until placed)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from app.hud import hud


def test_floor_state_line():
    light = SimpleNamespace(bands=4, fallback=False, dominant_direction=np.zeros(3))
    img = np.zeros((240, 320, 3), np.uint8)
    res = SimpleNamespace(state="tracking", light=light, ms={"track": 1.0}, floor_state="")
    plain = hud(img, res, "ART4")
    looking = hud(img, SimpleNamespace(**{**res.__dict__, "floor_state": "looking for the floor"}), "ART4")
    placed = hud(img, SimpleNamespace(**{**res.__dict__, "floor_state": "placed"}), "ART4")
    assert (looking != plain).any() and (looking != placed).any()
    # one line more: the last line (the ms) moves down
    rows = lambda a: np.flatnonzero(a.max(axis=(1, 2)) > 0)  # noqa: E731
    assert rows(looking).max() > rows(plain).max()
