"""Global relocalisation (core.reconstruction.relocalise + Reconstruction): keyframes, ranking, recovery after a
jump back to a place seen long before, persistence."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from core.config import load_config
from core.io.recordings import open_recording
from core.reconstruction.reconstruction import Reconstruction
from core.reconstruction.relocalise import KeyframeDB, dissimilarity, small_image


def _pose(t=(0.0, 0.0, 0.0), yaw_deg=0.0):
    a = math.radians(yaw_deg)
    P = np.eye(4)
    P[:3, :3] = [[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]]
    P[:3, 3] = t
    return P


def _view(rng, shift=0):
    """A textured 120x160 view (colour 0..1, depth 1..2 m); `shift` pans it by pixels."""
    base = rng.random((120, 200, 3)).astype(np.float32)
    depth = np.linspace(1.0, 2.0, 200, dtype=np.float32)[None].repeat(120, 0)
    return depth[:, shift:shift + 160].copy(), base[:, shift:shift + 160].copy()


def test_keyframes_are_spread_and_ranked(rng):
    db = KeyframeDB(capacity=10, min_translation=0.15, min_rotation=math.radians(15))
    d, c = _view(rng)
    assert db.maybe_add(_pose(), d, c, 0)
    assert not db.maybe_add(_pose((0.05, 0, 0)), d, c, 1)  # too near the first
    assert not db.maybe_add(_pose(yaw_deg=10), d, c, 2)
    assert db.maybe_add(_pose((0.2, 0, 0)), d, c, 3)
    assert db.maybe_add(_pose(yaw_deg=20), d, c, 4)
    assert len(db) == 3
    # an unrelated image ranks below the identical one; a nearly identical one scores near 0
    other_d, other_c = _view(np.random.default_rng(99))
    db2 = KeyframeDB(capacity=10)
    db2.maybe_add(_pose(), other_d * 1.5, other_c, 0)
    db2.maybe_add(_pose((1.0, 0, 0)), d, c, 1)
    best = db2.candidates(d, c, k=2)
    assert best[0][1].frame == 1 and best[0][0] < 1e-6
    assert len(best) == 1 or best[1][0] > 0.5
    g1, d1 = small_image(d, c)
    g2, d2 = small_image(*_view(np.random.default_rng(7)))
    assert dissimilarity(g1, d1, g1, d1) == pytest.approx(0.0, abs=1e-6)
    assert dissimilarity(g1, d1, g2, d2) > 0.5
    # the keyframes near an already tried pose are skipped
    assert all(kf.frame != 1 for _, kf in db2.candidates(d, c, k=2, exclude_near=_pose((1.0, 0, 0))))


def test_capacity_replaces_the_most_redundant(rng):
    db = KeyframeDB(capacity=3, min_translation=0.1, min_rotation=math.radians(5))
    d, c = _view(rng)
    for i, x in enumerate((0.0, 1.0, 1.12, 3.0)):
        db.maybe_add(_pose((x, 0, 0)), d, c, i)
    assert len(db) == 3
    xs = sorted(float(k.pose[0, 3]) for k in db.keyframes)
    assert xs[0] == 0.0 and xs[-1] == 3.0  # the spread survives; one of the close pair went


def test_black_or_empty_frames_do_not_break_it():
    db = KeyframeDB()
    z = np.zeros((120, 160), np.float32)
    assert not db.maybe_add(np.eye(4), z, np.zeros((120, 160, 3), np.float32), 0)  # no depth
    assert db.candidates(z, np.zeros((120, 160, 3), np.float32)) == []
    d = np.ones((120, 160), np.float32)
    assert db.maybe_add(np.eye(4), d, np.zeros((120, 160, 3), np.float32), 0)  # black: finite
    assert all(np.isfinite(k.grey).all() for k in db.keyframes)


@pytest.fixture(scope="module")
def cam_move(synth_seq):
    src = open_recording(synth_seq("cam-move", "uniform", 30, (320, 240)))
    return src, list(src.frames())


def _run(src, frames, keyframes: int):
    cfg = dataclasses.replace(load_config().reconstruction, relocalise_keyframes=keyframes)
    rec = Reconstruction(cfg, src.intrinsics)
    for f in frames:
        r = rec.process(f)
        assert r.state != "lost", (f.index, r.info)
    # the camera is covered (no depth), then is back where the sequence started, 0.3 m away
    assert rec.process(dataclasses.replace(frames[0], depth=np.zeros_like(frames[0].depth))).state == "lost"
    return rec, rec.process(frames[0])


@pytest.mark.slow
def test_global_relocalisation_after_a_jump_back(cam_move, tmp_path):
    src, frames = cam_move
    P0 = np.linalg.inv(frames[0].world_from_camera)  # tracking's world = the first camera
    jump = np.linalg.norm((P0 @ frames[-1].world_from_camera)[:3, 3])
    assert jump > 0.25  # beyond what frame-to-model odometry recovers from the last pose
    # without keyframes the pose is not found: lost (the wide re-track from the last good pose
    # does not reach it; seen in every run), or at worst a wrong pose
    _, r = _run(src, frames, keyframes=0)
    off = np.linalg.norm(r.world_from_camera[:3, 3] - (P0 @ frames[0].world_from_camera)[:3, 3])
    assert r.state == "lost" or off > 0.05, (r.state, off, r.info)
    # with keyframes: recovered at the right pose, from the first keyframe
    rec, r = _run(src, frames, keyframes=200)
    assert r.state == "recovered", r.info
    assert r.info["relocalised_from"] == 0
    err = np.linalg.norm(r.world_from_camera[:3, 3] - (P0 @ frames[0].world_from_camera)[:3, 3])
    assert err < 0.01, err
    assert 2 <= len(rec.keyframes) <= 5  # one per ~15 cm of a 0.3 m path
    # tracking goes on from there, against a model that the rest of the pass re-fused with its
    # drift (frame 29's own error was 9-10 mm in repeated runs; frames 2 and 4 came out 8-10 mm
    # off after the jump, Open3D's raycast varying from run to run): 1.5 cm
    r = rec.process(frames[2])
    assert r.state == "tracking", r.info
    assert np.linalg.norm(r.world_from_camera[:3, 3] - (P0 @ frames[2].world_from_camera)[:3, 3]) < 0.015
    # the keyframes are saved with the reconstruction
    rec.save(tmp_path / "rec")
    rec2 = Reconstruction.load(tmp_path / "rec", rec.cfg)
    assert len(rec2.keyframes) == len(rec.keyframes)
    np.testing.assert_array_equal(rec2.keyframes.keyframes[0].pose, rec.keyframes.keyframes[0].pose)
    np.testing.assert_array_equal(rec2.keyframes.keyframes[-1].grey, rec.keyframes.keyframes[-1].grey)
