"""The three ways users run it: demo (headless), playback, and the live window under Xvfb."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import ROOT

SAMPLE = ROOT / "recordings" / "sample"


@pytest.fixture(scope="module")
def demo_out(tmp_path_factory):
    from app.commands.demo import run_demo
    from core.config import load_config

    out = tmp_path_factory.mktemp("demo")
    summary = run_demo(load_config(), out_dir=out, headless=True, start=0, count=6)
    return out, summary


@pytest.mark.slow
def test_demo_writes_every_output(demo_out):
    out, summary = demo_out
    assert (out / "ar.mp4").stat().st_size > 1000
    pngs = sorted((out / "frames").glob("*.png"))
    assert len(pngs) >= 2
    for name in ("envmap.exr", "envmap.png", "envmap_cube.exr", "envmap_cube.png", "envmap_engines.json"):
        assert (out / name).stat().st_size > 0, name
    # the demo finds the floor (its pieces stand on it): the maps' and the engines' up is its normal
    up = np.array(json.loads((out / "envmap_engines.json").read_text())["up"])
    assert abs(np.linalg.norm(up) - 1) < 1e-6 and up @ [0, -1, 0] > 0.5 and not np.allclose(up, [0, -1, 0])
    light = json.loads((out / "light.json").read_text())
    assert light["method"] == "ART4" and len(light["frames"]) == 6
    f0 = light["frames"][-1]
    assert np.asarray(f0["sh"]).shape == (16, 3) and np.all(np.isfinite(f0["sh"]))
    assert abs(np.linalg.norm(f0["dominant_direction"]) - 1) < 1e-3 or f0["fallback"]
    for k in ("track", "integrate", "raycast", "rt", "light"):
        assert k in f0["ms"]
    # the estimator's per-frame diagnostics (issue 5: samples used, residual, condition number,
    # bands, exposure gain), JSON-safe
    d = f0["diagnostics"]
    assert f0["gain"] > 0 and d["gain_source"]
    assert d["samples_used"] > 0 and d["samples_in"] >= d["samples_used"]
    assert set(d["rejected"]) >= {"saturated", "black", "grazing"}
    assert d["residual"] is not None and d["condition_number"] is not None
    assert len(d["band_info"]) == 4 and d["clusters"] >= 1
    assert all(isinstance(v, (int, float, str, bool, list, dict, type(None))) for v in d.values())
    s = json.loads((out / "summary.json").read_text())
    assert s["frames"] == 6 and "median_ms" in s and "dominant_direction" in s
    # the floor in the first camera's frame (normal up, the camera above it) and the pieces' poses
    assert s["floor_state"] == "placed"
    fl = s["floor"]
    assert fl["frame"] == "first camera" and len(fl["seen_in_frames"]) >= 3
    assert abs(np.linalg.norm(fl["normal"]) - 1) < 1e-5 and fl["normal"][1] < -0.5
    assert 0.5 < fl["first_camera_height"] == -fl["offset"] < 2.0
    assert [p["name"] for p in s["pieces"]] == ["side_table", "lamp"]
    for piece in s["pieces"]:
        T = np.asarray(piece["world_from_object"])
        assert T.shape == (4, 4) and np.allclose(T[3], (0, 0, 0, 1))
        # on the floor (which was refined by later frames since: millimetres)
        assert abs(np.asarray(fl["normal"]) @ T[:3, 3] - fl["offset"]) < 0.01
        assert np.asarray(fl["normal"]) @ T[:3, 1] > 0.999  # upright


def test_demo_places_furniture_that_changes_the_image(demo_out):
    import cv2

    out, summary = demo_out
    assert summary["objects"] == "side_table, lamp" and summary["floor_state"] == "placed"
    from core.io.recordings import open_recording

    src = open_recording(SAMPLE)
    last = sorted((out / "frames").glob("*.png"))[-1]
    idx = int(last.stem)
    ar = cv2.cvtColor(cv2.imread(str(last)), cv2.COLOR_BGR2RGB)
    cam = src[idx].color
    diff = np.abs(ar.astype(int) - cam.astype(int)).max(-1)
    assert (diff > 20).mean() > 0.005  # the piece covers part of the view


@pytest.fixture
def xvfb():
    if shutil.which("Xvfb") is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb)")
    for n in range(90, 110):
        if not os.path.exists(f"/tmp/.X{n}-lock"):
            break
    proc = subprocess.Popen(["Xvfb", f":{n}", "-screen", "0", "800x600x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(1.0)
    old = os.environ.get("DISPLAY")
    os.environ["DISPLAY"] = f":{n}"
    yield f":{n}"
    proc.terminate()
    proc.wait(5)
    if old is None:
        os.environ.pop("DISPLAY", None)
    else:
        os.environ["DISPLAY"] = old


LIVE_SCRIPT = r"""
import json, sys
from pathlib import Path
import numpy as np
import glfw
from app.window import LiveApp
from core.config import load_config
from core.io.recordings import open_recording

src = open_recording(sys.argv[1])
app = LiveApp(load_config(), src, scene="shop")
out = {}
try:
    for i in range(4):
        app.frame(src[i])
    out["method_before"] = app.pipe.method.name
    app.on_key(glfw.KEY_1)  # preset switch to RM, effective next frame
    app.frame(src[4])
    out["method_after"] = app.pipe.method.name
    out["shot"] = app.screenshot(sys.argv[2])
    app.out_root = Path(sys.argv[4])
    app.on_key(glfw.KEY_L)  # the light of the last frame, into out_root/light/<time>
    out["light"] = app.exports[-1]
    np.save(sys.argv[3], app.last.virtual_mask)
finally:
    app.close()
print(json.dumps(out))
"""


@pytest.mark.slow
def test_live_window_keys_and_screenshot(xvfb, tmp_path):
    """A real glfw window on Xvfb, in its own process (as users run it): renders frames from a
    recording, switches preset on a key press, and writes a screenshot that differs from the
    camera image where the furniture is."""
    import cv2

    from core.io.recordings import open_recording

    shot, mask = tmp_path / "shot.png", tmp_path / "mask.npy"
    p = subprocess.run([sys.executable, "-c", LIVE_SCRIPT, str(SAMPLE), str(shot), str(mask),
                        str(tmp_path / "out")],
                       cwd=ROOT, capture_output=True, text=True, timeout=300,
                       env={**os.environ, "DISPLAY": xvfb})
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["method_before"] == "ART4" and out["method_after"] == "RM"
    src = open_recording(SAMPLE)
    img = cv2.cvtColor(cv2.imread(out["shot"]), cv2.COLOR_BGR2RGB)
    assert img.shape[:2] == (src.intrinsics.height, src.intrinsics.width)
    assert img.std() > 5
    vm = np.load(mask)
    assert vm.sum() > 50, "the furniture should be in view"
    diff = np.abs(img.astype(int) - src[4].color.astype(int)).max(-1)
    assert np.median(diff[vm]) > 10  # differs from the camera image where the furniture is
    light = Path(out["light"])
    assert light.parent == tmp_path / "out" / "light"
    for name in ("envmap.exr", "envmap_cube.png", "envmap_engines.json", "light.json"):
        assert (light / name).stat().st_size > 0, name
    doc = json.loads((light / "light.json").read_text())
    assert doc["method"] == "RM" and [f["index"] for f in doc["frames"]] == [4]


def test_floor_detection_on_synthetic(synth_seq):
    from core.config import load_config
    from core.io.recordings import open_recording
    from core.reconstruction.floor import detect_floor
    from core.reconstruction.reconstruction import Reconstruction
    from core.synth import floor_plane

    seq = synth_seq("static", "uniform")
    src = open_recording(seq)
    cfg = load_config()
    rec = Reconstruction(cfg.reconstruction, src.intrinsics)
    for i in range(3):
        tr = rec.process(src[i], pose=src[i].world_from_camera)
    fl = detect_floor(tr.maps.points[tr.maps.valid])
    n_true, d_true = floor_plane()
    ang = np.degrees(np.arccos(np.clip(np.dot(fl.normal, n_true), -1, 1)))
    assert ang < 2.0
    assert abs(fl.offset + d_true) < 0.01  # synth: n·x + d = 0; FloorPlane: n·x = offset


def test_json_safe_diagnostics():
    from app.lightfile import json_safe as _json_safe

    v = _json_safe({"a": np.float32(1.5), "b": np.nan, "c": [np.int64(3), np.inf], "d": {"e": True},
                    "f": np.array([1.0, 2.0]), "g": None, "h": "x", "i": np.bool_(False)})
    assert v == {"a": 1.5, "b": None, "c": [3, None], "d": {"e": True}, "f": [1.0, 2.0],
                 "g": None, "h": "x", "i": False}
    json.dumps(v, allow_nan=False)


def test_light_samples_one_per_tile():
    """The adaptive presets add dense samples around virtual objects; the light estimator takes at
    most one sample per spacing x spacing tile (the grid sample, listed first), so the estimate is
    not one of the floor around the object; samples on or under virtual content are left out, and
    the cap takes an even stride."""
    from types import SimpleNamespace

    from app.pipeline import light_sample_indices

    n, w, h = 4, 64, 48
    gy, gx = np.mgrid[0:h:n, 0:w:n]
    grid = np.stack([gx.ravel(), gy.ravel()], 1)
    dense = np.stack(np.meshgrid(np.arange(16, 32), np.arange(8, 24)), -1).reshape(-1, 2)
    px = np.concatenate([grid, dense]).astype(np.int32)
    is_virtual = np.zeros(len(px), bool)
    is_virtual[len(grid):len(grid) + 10] = True  # virtual-surface samples are not real
    tr = SimpleNamespace(pixels=px, is_virtual=is_virtual, spacing=n)
    vmask = np.zeros((h, w), bool)
    vmask[0:4, 0:8] = True  # two grid samples under virtual content
    idx = light_sample_indices(tr, vmask, 0)
    assert len(idx) == len(grid) - 2 and np.all(idx < len(grid))  # only grid samples remain
    tiles = (px[idx, 1] // n) * (w // n) + px[idx, 0] // n
    assert len(np.unique(tiles)) == len(idx)
    assert not vmask[px[idx, 1], px[idx, 0]].any()
    capped = light_sample_indices(tr, vmask, 50)
    assert len(capped) == 50 and np.all(np.diff(capped) > 0)
    # spacing 1 (RM: every pixel its own sample) keeps everything real
    tr1 = SimpleNamespace(pixels=px, is_virtual=is_virtual, spacing=1)
    assert len(light_sample_indices(tr1, np.zeros((h, w), bool), 0)) == len(px) - 10


@pytest.mark.slow
def test_pipeline_gives_the_estimator_the_floor(synth_seq):
    """light.floor_cluster: the pipeline finds the floor on the model's points within the first
    frames and hands it to the estimator, whose floor samples then have a cluster of their own."""
    from app.pipeline import Pipeline
    from core.config import load_config
    from core.io.recordings import open_recording
    from core.synth import floor_plane

    src = open_recording(synth_seq("static", "uniform"))
    pipe = Pipeline(load_config(overrides={"method": "REG8", "light": {"floor_cluster": True}}),
                    src.intrinsics, None, poses="recording", render=False)
    for i in range(3):
        r = pipe.step(src[i])
    est = pipe.estimator
    assert est.has_floor
    n_true, d_true = floor_plane()
    assert np.degrees(np.arccos(min(1.0, abs(float(est.floor.normal @ n_true))))) < 2.0
    assert abs(abs(est.floor.offset) - abs(d_true)) < 0.01
    assert r.light.diagnostics["floor_albedo"] is not None
    off = Pipeline(load_config(overrides={"method": "REG8", "light": {"floor_cluster": False}}),
                   src.intrinsics, None, poses="recording", render=False)
    r = off.step(src[0])
    assert not off.estimator.has_floor and r.light.diagnostics["floor_albedo"] is None


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_readme_library_example_runs(shared_data):
    """The README's "Use it from your own code" block, run as written on two frames of the
    Redwood sample (640x480, fx 525, depth in millimetres: the intrinsics the block names)."""
    import re

    text = (ROOT / "README.md").read_text()
    sec = text.split("## Use it from your own code", 1)[1]
    code = re.search(r"```python\n(.*?)```", sec, re.S).group(1)
    assert "my_colour_and_depth_files" in code
    d = shared_data / "open3d_redwood_sample"
    files = [(str(d / "color" / f"{i:05d}.jpg"), str(d / "depth" / f"{i:05d}.png")) for i in range(2)]
    ns = {"my_colour_and_depth_files": files}
    exec(compile(code, "README.md", "exec"), ns)  # noqa: S102 - the README's own example
    res = ns["res"]
    assert res.ar_image.shape == (480, 640, 3) and res.ar_image.dtype == np.uint8
    assert res.light.sh.shape == (16, 3) and np.isfinite(res.light.sh).all()
    assert res.state in ("tracking", "initial") and abs(np.linalg.norm(res.light.dominant_direction) - 1) < 1e-6


WINDOW_SCRIPT = r"""
import json, sys
import numpy as np
from app.window import LiveApp
from core.config import load_config
from core.io.recordings import open_recording

src = open_recording(sys.argv[1])
app = LiveApp(load_config(), src, scene="shop")
out = {"win": list(app.win_size)}
try:
    for i in range(3):
        app.frame(src[i])
    out["fb"] = list(app.fbo.size)
    out["plain"] = app.screenshot(sys.argv[2] + "/plain.png")
    out["hud"] = app.screenshot(sys.argv[2] + "/hud.png", hud=True)
    np.save(sys.argv[2] + "/ar.npy", app.last_display)
    np.save(sys.argv[2] + "/shown.npy", app.last_window)
    app.hud_in_captures = True  # what `probeless live --hud-in-screenshots` asks for
    out["asked"] = app.screenshot(sys.argv[2] + "/asked.png")
finally:
    app.close()
print(json.dumps(out))
"""


@pytest.mark.slow
def test_live_window_size_and_hud_at_window_resolution(xvfb, tmp_path):
    """Under Xvfb (800x600), a 320x240 recording opens a 720x540 window (scaled, aspect kept, 90 %
    of the screen at most); the window shows the AR image scaled up with the HUD drawn at window
    resolution (capitals >= 11 pixels high); the screenshot is the AR image alone unless the HUD is
    asked for."""
    import cv2

    from app.hud import text_scale
    from app.window import letterbox

    p = subprocess.run([sys.executable, "-c", WINDOW_SCRIPT, str(SAMPLE), str(tmp_path)],
                       cwd=ROOT, capture_output=True, text=True, timeout=300,
                       env={**os.environ, "DISPLAY": xvfb})
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["win"] == [720, 540] and out["fb"] == [720, 540]
    ar = np.load(tmp_path / "ar.npy")
    plain = cv2.cvtColor(cv2.imread(out["plain"]), cv2.COLOR_BGR2RGB)
    assert plain.shape == (240, 320, 3) and np.array_equal(plain, ar)  # no HUD burned in
    shot = cv2.cvtColor(cv2.imread(out["hud"]), cv2.COLOR_BGR2RGB)
    assert shot.shape == (540, 720, 3)
    assert np.array_equal(shot, np.load(tmp_path / "shown.npy"))  # the window shows what we drew
    asked = cv2.cvtColor(cv2.imread(out["asked"]), cv2.COLOR_BGR2RGB)
    assert np.array_equal(asked, shot)
    # the image fills the window (same aspect) and agrees with the AR image scaled up, below the
    # text and left of the inset
    assert letterbox((320, 240), (720, 540)) == (0, 0, 720, 540)
    up = cv2.resize(ar, (720, 540), interpolation=cv2.INTER_LINEAR)
    region = (slice(200, 400), slice(0, 500))
    assert np.abs(shot[region].astype(int) - up[region].astype(int)).max() <= 1
    # the HUD's first line: white text, its glyphs at least 11 pixels high
    white = (shot > 235).all(-1) & ~(up > 235).all(-1)
    s = text_scale(540)
    first = white[: int(34 * s) + 8, : 360]
    rows = np.nonzero(first.any(1))[0]
    assert len(rows) and rows.max() - rows.min() + 1 >= 11, rows
    # legible: each white glyph pixel ringed by dark outline (contrast against any background)
    ring = cv2.dilate(first.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    edge = ring & ~first
    assert (shot[: first.shape[0], : first.shape[1]][edge].max(-1) < 120).mean() > 0.6


@pytest.mark.slow
def test_pipeline_takes_gravity_as_up():
    """Pipeline._gravity: the frame's gravity (camera axes) turned into the world by the tracked
    pose, negated and normalised, is the world's up and the floor's up hint; a lost frame or one
    without gravity changes nothing."""
    from types import SimpleNamespace

    from app.pipeline import Pipeline
    from core.config import load_config
    from core.frames import Intrinsics, RGBDFrame

    intr = Intrinsics(50.0, 50.0, 15.5, 11.5, 32, 24)
    pipe = Pipeline(load_config(), intr, render=False)
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]  # camera pitched 90 degrees
    f = RGBDFrame(np.zeros((24, 32, 3), np.uint8), np.ones((24, 32), np.float32), 0.0, intr,
                  gravity=np.array([0.0, 0.0, 9.81]))  # looking straight down
    pipe._gravity(f, SimpleNamespace(state="tracking", world_from_camera=T))
    np.testing.assert_allclose(pipe.gravity_up, (0.0, 1.0, 0.0), atol=1e-12)
    assert pipe.placement.up_hint is pipe.gravity_up
    pipe._gravity(f.with_(gravity=np.array([9.81, 0, 0])), SimpleNamespace(state="lost", world_from_camera=T))
    pipe._gravity(f.with_(gravity=None), SimpleNamespace(state="tracking", world_from_camera=T))
    np.testing.assert_allclose(pipe.gravity_up, (0.0, 1.0, 0.0), atol=1e-12)
    pipe.close()
