"""The HUD: legible scale at any image size, the dominant direction marked on the env-map inset
where the inset is brightest (the equirect layout and up of core.light.envmap), and the floor's
state as a line of its own ("looking for the floor" until placed)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from app.hud import MIN_TEXT_SCALE, env_inset, hud, inset_width, text_scale
from core.light import envmap
from core.light import sh as shm


def test_text_scale_and_inset_width():
    assert text_scale(240) == MIN_TEXT_SCALE and text_scale(540) == MIN_TEXT_SCALE
    assert text_scale(1500) == pytest.approx(1.0)
    assert inset_width(320) == 128 and inset_width(1280) == 256


@pytest.mark.parametrize("up", [None, (0.0, -0.9, -0.44)])
def test_marker_sits_on_the_brightest_part_of_the_inset(up):
    upv = None if up is None else np.array(up) / np.linalg.norm(up)
    d = np.array([0.7, -0.5, -0.5])
    d /= np.linalg.norm(d)
    l = shm.directional_light(d, 4.0)
    l[0] += 0.2
    light = SimpleNamespace(sh=l, bands=4, fallback=False, dominant_direction=d)
    res = SimpleNamespace(state="tracking", light=light, ms={})
    ins = env_inset(light, 256, upv)
    assert ins.shape == (128, 256, 3)
    img = hud(np.zeros((600, 800, 3), np.uint8), res, "ART4", None, ins, up=upv)
    y0, x0 = 600 - 128 - 4, 800 - 256 - 4
    marked = (img[y0 : y0 + 128, x0 : x0 + 256] != ins).any(-1)
    ys, xs = np.nonzero(marked)
    assert len(ys) > 5
    lum = envmap.radiance_equirect(l, 256, 128, upv) @ shm.LUMINANCE  # the inset's linear map
    py, px = np.unravel_index(np.argmax(lum), lum.shape)
    assert abs(ys.mean() - py) < 6 and min(abs(xs.mean() - px), 256 - abs(xs.mean() - px)) < 6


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


def test_env_inset_is_made_again_only_when_the_light_changes(monkeypatch):
    """A held light (the schedule keeps it between estimator runs) is not redrawn: the same
    read-only array comes back; another light, width or up makes a new one."""
    import app.hud as hud_mod

    made = []
    monkeypatch.setattr(hud_mod, "_last_inset", [None, None])  # cold, whatever ran before
    real = envmap.radiance_equirect
    monkeypatch.setattr(hud_mod.envmap, "radiance_equirect", lambda *a, **k: made.append(1) or real(*a, **k))
    l = shm.directional_light(np.array([0.0, -1.0, 0.0]), 2.0)
    a = env_inset(SimpleNamespace(sh=l), 64)
    b = env_inset(SimpleNamespace(sh=l.copy()), 64)
    assert a is b and len(made) == 1 and not a.flags.writeable
    c = env_inset(SimpleNamespace(sh=l * 2), 64)
    assert c is not a and len(made) == 2
    env_inset(SimpleNamespace(sh=l * 2), 32)
    env_inset(SimpleNamespace(sh=l * 2), 32, np.array([0.0, 0.0, 1.0]))
    assert len(made) == 4
