"""app.lightfile's estimate JSON: always in the first camera's frame (docs/DESIGN.md section 5), also
with `--poses recording`, whose pipeline works in the recording's own world (section 2)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.commands.estimate import estimate_recording
from app.commands.play import play
from app.lightfile import in_first_camera
from core.config import load_config
from core.directions import fibonacci_sphere
from core.io.recordings import open_recording, pose_to_tum, read_tum_trajectory
from core.light import sh


def test_in_first_camera_rotates_sh_and_direction_together():
    d = np.array([0.3, -0.8, 0.52])
    d /= np.linalg.norm(d)
    l = sh.directional_light(d, np.array([1.0, 0.9, 0.8])) + 0.2 * sh.directional_light(-d)
    rec = {"sh": l.tolist(), "dominant_direction": sh.dominant_direction(l).tolist(), "bands": 4}
    G = np.eye(4)
    G[:3, :3] = Rotation.from_euler("xyz", [20, 70, -35], degrees=True).as_matrix()
    out = in_first_camera(rec, G)
    R = G[:3, :3]
    assert np.allclose(out["dominant_direction"], R @ sh.dominant_direction(l), atol=1e-5)
    assert np.allclose(sh.dominant_direction(np.array(out["sh"])), out["dominant_direction"],
                       atol=1e-4)
    w = np.random.default_rng(0).normal(size=(50, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    # L'(R w) = L(w): the same light seen from the rotated frame
    assert np.allclose(sh.evaluate(np.array(out["sh"]), w @ R.T), sh.evaluate(l, w), atol=1e-4)
    assert out["bands"] == 4 and rec["sh"] == l.tolist()  # the input record is left alone


def test_light_record_lists_emitters_and_in_first_camera_moves_them():
    from types import SimpleNamespace

    from app.lightfile import light_record
    from core.light.emitters import Emitter

    e = Emitter(np.array([0.0, -1.0, 0.0]), 0.01, np.array([5.0, 4.0, 3.0]),
                np.array([0.1, -1.2, 2.0]), 40)
    light = SimpleNamespace(sh=np.zeros((16, 3)), dominant_direction=np.zeros(3),
                            dominant_color=np.zeros(3), bands=3, fallback=False, gain=1.0,
                            diagnostics={}, emitters=[e])
    res = SimpleNamespace(index=3, timestamp=0.1, state="tracking", light=light, ms={})
    rec = light_record(res)
    assert rec["emitters"] == [{"direction": [0.0, -1.0, 0.0], "solid_angle": 0.01,
                                "colour": [5.0, 4.0, 3.0], "position": [0.1, -1.2, 2.0],
                                "samples": 40}]
    G = np.eye(4)
    G[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    G[:3, 3] = [1.0, 2.0, 3.0]
    out = in_first_camera(rec, G)["emitters"][0]
    assert np.allclose(out["direction"], G[:3, :3] @ [0.0, -1.0, 0.0], atol=1e-6)
    assert np.allclose(out["position"], G[:3, :3] @ [0.1, -1.2, 2.0] + G[:3, 3], atol=1e-6)
    assert out["solid_angle"] == 0.01 and out["colour"] == [5.0, 4.0, 3.0]
    light.emitters = []
    assert light_record(res)["emitters"] == []


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("command", ["estimate", "play"])
def test_recording_poses_in_another_world_give_the_same_json(synth_seq, tmp_path, command):
    """The same synthetic sequence with every pose turned into another world (90 degrees about y,
    which maps the world-aligned voxel grid onto itself): the JSON, in the first camera's frame,
    is the same; without the rotation back its dominant direction would be turned by 90 degrees.
    (A shift of the world moves the voxel grid and the raycast's block order against the scene,
    which alone moves the estimate by a few degrees at this size.)"""
    src_dir = synth_seq("static", frames=8, size=(160, 120))
    moved = tmp_path / "moved"
    shutil.copytree(src_dir, moved)
    t, T = read_tum_trajectory(moved / "groundtruth.txt")
    G = np.eye(4)
    G[:3, :3] = Rotation.from_euler("y", 90, degrees=True).as_matrix()
    with open(moved / "groundtruth.txt", "w") as f:
        for ti, Ti in zip(t, T, strict=True):
            f.write(f"{ti:.6f} " + " ".join(f"{v:.9f}" for v in pose_to_tum(G @ Ti)) + "\n")
    cfg = load_config(overrides={"method": "ART4"})
    out = {}
    for name, d in (("orig", src_dir), ("moved", moved)):
        if command == "estimate":
            js = tmp_path / f"{name}.json"
            estimate_recording(open_recording(d), cfg, out_json=js, poses="recording",
                               progress=False)
        else:  # playback renders too; its light.json follows the same convention
            js = tmp_path / name / "light.json"
            play(open_recording(d), cfg, out_dir=tmp_path / name, poses="recording",
                 progress=False)
        out[name] = json.loads(js.read_text())
    a, b = out["orig"], out["moved"]
    assert a["world"] == b["world"] == "first camera frame" and b["poses"] == "recording"
    assert np.allclose(b["recording_world_from_first_camera"], G @ T[0], atol=1e-6)
    da = np.array(a["frames"][-1]["dominant_direction"])
    db = np.array(b["frames"][-1]["dominant_direction"])
    assert da @ db > 0.98, (da, db)
    assert da @ (G[:3, :3] @ db) < 0.9  # the check can fail: the turn is large
    # the irradiance the light gives every normal (what diffuse shading uses; band 3 has none),
    # not the raw coefficients: the band count is a threshold decision that this small run
    # makes differently in the two worlds (3 or 4 bands at 0.15 / 0.1 Huber thresholds, SH
    # 0.15-0.17 apart while the irradiance is 0.066-0.076 apart)
    la, lb = np.array(a["frames"][-1]["sh"]), np.array(b["frames"][-1]["sh"])
    Tn = sh.unoccluded_transfer(fibonacci_sphere(200).astype(np.float64))
    ea, eb = Tn @ la, Tn @ lb
    assert np.linalg.norm(ea - eb) < 0.1 * np.linalg.norm(ea)


def test_keep_partial_notes_what_was_kept():
    from core.frames import FrameError, keep_partial

    seen = []
    with pytest.raises(FrameError) as e:
        with keep_partial(lambda reason: seen.append(reason) or "kept 3 frames in x.json"):
            raise FrameError("frame 3: bad depth")
    assert seen == ["frame 3: bad depth"] and e.value.__notes__ == ["kept 3 frames in x.json"]
    with pytest.raises(KeyboardInterrupt) as e:
        with keep_partial(lambda reason: seen.append(reason) or "kept"):
            raise KeyboardInterrupt
    assert seen[-1] == "interrupted" and e.value.__notes__ == ["kept"]
    with pytest.raises(FrameError) as e:  # nothing to keep: no note
        with keep_partial(lambda reason: None):
            raise FrameError("frame 0: bad")
    assert not getattr(e.value, "__notes__", None)

    def broken(reason):
        raise OSError("disk full")

    with pytest.raises(FrameError, match="frame 5") as e:  # the first error is the one reported
        with keep_partial(broken):
            raise FrameError("frame 5: bad")
    assert "could not keep" in e.value.__notes__[0] and "disk full" in e.value.__notes__[0]
    with keep_partial(broken):  # no error: save is not called
        pass


@pytest.fixture
def cut_recording(synth_seq, tmp_path):
    """A 6-frame synthetic recording whose frame 4 has a depth image cut off mid-write."""
    d = tmp_path / "cut"
    shutil.copytree(synth_seq("static", frames=6, size=(160, 120)), d)
    png = d / "depth" / "000004.png"
    png.write_bytes(png.read_bytes()[:300])
    return d


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_bad_frame_keeps_what_came_before(cut_recording, tmp_path):
    """estimate, track and play stop at the bad frame with an error naming it, and the frames
    before it are kept: the JSON (marked incomplete), the trajectory, the video."""
    from app.commands.track import track_recording
    from core.frames import FrameError

    cfg = load_config(overrides={"method": "ART4"})
    js = tmp_path / "light.json"
    with pytest.raises(FrameError, match="frame 4") as e:
        estimate_recording(open_recording(cut_recording), cfg, out_json=js, progress=False)
    assert e.value.__notes__ == [f'the 4 frames before it are in {js} ("complete": false)']
    doc = json.loads(js.read_text())
    assert doc["complete"] is False and "frame 4" in doc["stopped"] and len(doc["frames"]) == 4

    traj = tmp_path / "t.txt"
    with pytest.raises(FrameError, match="frame 4") as e:
        track_recording(open_recording(cut_recording), cfg.reconstruction, out_traj=traj,
                        progress=False)
    n_poses = len(traj.read_text().splitlines())
    assert 1 <= n_poses <= 4 and f"({n_poses} poses)" in e.value.__notes__[0]

    out = tmp_path / "play"
    with pytest.raises(FrameError, match="frame 4"):
        play(open_recording(cut_recording), cfg, out_dir=out, progress=False)
    doc = json.loads((out / "light.json").read_text())
    assert doc["complete"] is False and len(doc["frames"]) == 4
    import cv2

    cap = cv2.VideoCapture(str(out / "ar.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 4 and (out / "last.png").is_file()


@pytest.mark.slow
def test_a_whole_run_is_marked_complete(synth_seq, tmp_path):
    js = tmp_path / "light.json"
    estimate_recording(open_recording(synth_seq("static", frames=6, size=(160, 120))),
                       load_config(overrides={"method": "ART4"}), out_json=js, progress=False)
    doc = json.loads(js.read_text())
    assert doc["complete"] is True and "stopped" not in doc and len(doc["frames"]) == 6


def test_write_envmap_writes_maps_and_engine_exports(tmp_path):
    """`--envmap DIR` (and the demo): equirect and cube map as EXR (linear, read back exactly)
    and PNG, and the game-engine SH exports, all with the same up."""
    from app.lightfile import write_envmap
    from core.light import envmap
    from core.light import export as sh_export

    d = np.array([0.3, -0.8, 0.52])
    d /= np.linalg.norm(d)
    l = sh.directional_light(d, np.array([1.0, 0.9, 0.8])) + 0.3 * sh.directional_light(-d)
    up = np.array([0.0, -0.96, -0.28])
    up /= np.linalg.norm(up)
    files = write_envmap(l, tmp_path, floor_normal=up)
    names = [f.rsplit("/", 1)[1] for f in files]
    assert names == ["envmap.exr", "envmap.png", "envmap_cube.exr", "envmap_cube.png",
                     "envmap_engines.json"]
    eq = envmap.read_exr(tmp_path / "envmap.exr")
    assert eq.shape == (128, 256, 3) and np.allclose(eq, envmap.radiance_equirect(l, 256, 128, up=up), atol=1e-6)
    assert eq.min() >= 0  # non-negative radiance (the plain SH of this light rings below 0)
    assert envmap.equirect(l, 256, 128, up=up).min() < 0
    cube = envmap.read_exr(tmp_path / "envmap_cube.exr")
    assert cube.shape == (64, 6 * 64, 3)
    assert np.allclose(cube, envmap.cube_strip(envmap.radiance_cube_map(l, 64, up=up)), atol=1e-6)
    doc = json.loads((tmp_path / "envmap_engines.json").read_text())
    assert doc["world"] == "first camera frame" and np.allclose(doc["up"], up, atol=1e-6)
    le = sh_export.engine_sh(l)[0]  # the estimate, or the least smoothing for positive irradiance
    assert np.allclose(doc["threejs_SphericalHarmonics3"], sh_export.to_threejs(le, up), atol=1e-6)
    assert np.allclose(doc["unity_SphericalHarmonicsL2"], sh_export.to_unity(le, up), atol=1e-6)
    # without a floor: up = -y of the world
    write_envmap(l, tmp_path / "nofloor")
    doc = json.loads((tmp_path / "nofloor" / "envmap_engines.json").read_text())
    assert doc["up"] == [0.0, -1.0, 0.0]
    assert np.allclose(doc["threejs_SphericalHarmonics3"], sh_export.to_threejs(le), atol=1e-6)


@pytest.mark.slow
def test_play_says_which_stages_ran_and_how_fast(synth_seq, tmp_path):
    out = tmp_path / "play"
    cfg = load_config(overrides={"method": "REG8", "schedule": "stagger3"})
    s = play(open_recording(synth_seq("cam-move", frames=14, size=(160, 120))), cfg, out_dir=out,
             progress=False)
    doc = json.loads((out / "summary.json").read_text())
    assert doc["schedule"] == "stagger3" and doc["frames"] == 14
    assert doc["sustained_fps"] > 0 and doc["frame_ms"]["p90"] >= doc["frame_ms"]["p50"] > 0
    frames = json.loads((out / "light.json").read_text())["frames"]
    # warm-up: fusion on the first 10 frames; then one slot each (light on f mod 3 == 2)
    assert [("integrate" in f["ran"]) for f in frames[10:]] == [i % 3 == 0 for i in range(10, 14)]
    assert [f["ages"]["light"] for f in frames[:6]] == [0, 1, 0, 1, 2, 0]
    assert doc["ran"]["light"] == sum("light" in f["ran"] for f in frames) == 5
    assert s["ran"] == doc["ran"]
    # after the warm-up the raycast is carried, from the last frame that cast: stagger3 casts on
    # its raycast slot (f mod 3 == 2) only when something was fused since (not on 11), and
    # carries across the fusion on 12 until the slot on 14
    carried = [(i, f["raycast_from"]) for i, f in enumerate(frames) if "raycast_from" in f]
    assert carried == [(10, 9), (11, 9), (12, 9), (13, 9)] and doc["raycast_carried"] == 4
