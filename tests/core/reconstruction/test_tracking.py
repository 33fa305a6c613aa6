"""core.reconstruction.tracking: the step limits and the motion model follow the time between
frames (a dropped frame is not a failure), the hybrid term takes over where point-to-plane fails
its checks, and the real capture real_room_tum keeps tracking."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from core.config import ReconstructionConfig
from core.frames import Intrinsics
from core.geometry import rotation_angle
from core.reconstruction import tracking
from core.reconstruction.reconstruction import Reconstruction
from tests.support.box_room import BoxRoom, look_pose, sequence

INTR_M = Intrinsics(262.5, 262.5, 159.5, 119.5, 320, 240)


def _cfg(**kw) -> ReconstructionConfig:
    base = dict(block_count=8000, tracking_scale=0.5, mesh_every=3)
    base.update(kw)
    return ReconstructionConfig(**base)


def _step(axis, deg, t) -> np.ndarray:
    T = np.eye(4)
    a = np.asarray(axis, float)
    T[:3, :3] = cv2.Rodrigues(a / np.linalg.norm(a) * math.radians(deg))[0]
    T[:3, 3] = t
    return T


def test_scale_motion_is_constant_velocity():
    """Scaling by 2 is the step applied twice, by 1 the step, by 0 the identity."""
    T = _step((0.3, -1.0, 0.2), 4.0, (0.0, 0.0, 0.05))
    T2 = tracking.scale_motion(T, 2.0)
    assert np.allclose(T2[:3, :3], T[:3, :3] @ T[:3, :3], atol=1e-9)
    assert math.isclose(rotation_angle(T2[:3, :3]), 2 * rotation_angle(T[:3, :3]), rel_tol=1e-9)
    assert np.allclose(T2[:3, 3], 2 * T[:3, 3])
    assert np.allclose(tracking.scale_motion(T, 1.0), T, atol=1e-12)
    assert np.allclose(tracking.scale_motion(T, 0.0), np.eye(4), atol=1e-12)


def test_step_limits_scale_with_the_gap():
    """A step of 1.5 x the 30 Hz limit is implausible 33 ms after the last good frame and plausible
    67 ms after it; the gap counts at most MAX_GAP_FACTOR intervals."""
    tr = Reconstruction(_cfg(), INTR_M).tracker
    tr.timestamp = 10.0
    T = _step((0, 1, 0), 0.0, (1.5 * tracking.MAX_STEP_TRANSLATION, 0.0, 0.0))
    assert not tr.plausible(T, tr.gap_factor(10.0 + 1 / 30))
    assert tr.plausible(T, tr.gap_factor(10.0 + 2 / 30))
    assert tr.gap_factor(10.0 + 100.0) == tracking.MAX_GAP_FACTOR
    assert tr.gap_factor(None) == 1.0 and tr.gap_factor(9.0) == 1.0  # no time, or out of order
    R = _step((0, 1, 0), 1.5 * math.degrees(tracking.MAX_STEP_ROTATION), (0, 0, 0))
    assert not tr.plausible(R, 1.0) and tr.plausible(R, 2.0)


def test_prediction_scales_with_the_gap():
    """The motion model of a camera moving 2 cm per 33 ms predicts 4 cm for a 67 ms gap."""
    tr = Reconstruction(_cfg(), INTR_M).tracker
    tr.prev_pose, tr.prev_timestamp = np.eye(4), 0.0
    tr.pose, tr.timestamp = _step((0, 1, 0), 1.0, (0.02, 0.0, 0.0)), 1 / 30
    P = tr.predict(3 / 30)
    assert np.allclose(P[:3, 3], (0.04, 0.0, 0.0), atol=1e-9)
    assert math.isclose(math.degrees(rotation_angle(P[:3, :3])), 2.0, rel_tol=1e-6)
    assert np.allclose(tr.predict(None), tr.pose)  # without time: one step
    tr.lost_frames = 1
    assert np.allclose(tr.predict(3 / 30), np.eye(4))  # no motion model after a lost frame


def test_after_lost_frames_the_limits_follow_the_elapsed_time(monkeypatch):
    """The first try after lost frames allows the motion of the time since the last good frame
    (not that time again per lost frame); without timestamps, one interval per lost frame more."""
    tr = Reconstruction(_cfg(), INTR_M).tracker
    tr.pose, tr.timestamp, tr.lost_frames = np.eye(4), 10.0, 2
    factors = []
    monkeypatch.setattr(tr, "checked", lambda *a: factors.append(a[-1]) or (None, {}))
    monkeypatch.setattr(tr, "relocalise", lambda *a: None)
    depth = np.ones((120, 160), np.float32)
    colour = np.zeros((120, 160, 3), np.float32)
    state, _, info = tr.track(depth, colour, timestamp=10.0 + 3 / 30)
    assert state == "lost" and factors == [pytest.approx(3.0)] and info["after_lost"] == 2
    tr.timestamp, factors[:] = None, []
    tr.track(depth, colour, timestamp=None)
    assert factors == [3.0]
    tr.lost_frames, factors[:] = 10, []  # at most MAX_GAP_FACTOR intervals either way
    tr.track(depth, colour, timestamp=None)
    assert factors == [tracking.MAX_GAP_FACTOR]


@pytest.mark.slow
def test_fast_camera_with_a_dropped_frame_keeps_tracking():
    """A camera sliding 9 cm every 33 ms (near the 30 Hz limit of 15 cm) whose recording drops a
    frame (an 18 cm step in 67 ms, as real_room_tum's 15 fps stretches do): every frame is
    `tracking`, within 1 cm of the truth."""
    room = BoxRoom()
    poses = [look_pose((-0.2 + 0.09 * i, 0.0, -0.3), target=(-0.2 + 0.09 * i, 0.5, 1.5))
             for i in range(6)]
    frames, _ = sequence(room, poses, INTR_M, noise=0.001, seed=3)
    frames = [f for f in frames if f.index != 3]  # dropped: 1/30 s -> 2/30 s gap
    rec = Reconstruction(_cfg(), INTR_M)
    states = []
    for f in frames:
        r = rec.process(f)
        states.append(r.state)
        assert np.linalg.norm(r.world_from_camera[:3, 3] - f.world_from_camera[:3, 3]) < 0.01, (
            f.index, r.info)
    assert states == ["initial"] + ["tracking"] * 4, states


@pytest.mark.slow
def test_real_room_tum_tracks(shared_data):
    """real_room_tum (real depth, 30/15 fps gaps, a camera moving up to ~13 cm a frame): at least
    14 of its 17 frames `tracking`, none lost; each recovered frame names the check that failed."""
    from core.io.recordings import open_recording

    src = open_recording(shared_data / "real_room_tum")
    rec = Reconstruction(ReconstructionConfig(), src.intrinsics)
    states, infos = [], []
    for f in src.frames():
        r = rec.process(f)
        states.append(r.state)
        infos.append(r.info)
    assert len(states) == 17
    assert states.count("tracking") >= 14, states
    assert "lost" not in states, states
    for s, info in zip(states, infos):
        if s == "recovered":
            assert info.get("first_try"), info
