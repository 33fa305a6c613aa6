"""core.reconstruction.anchors: pose blending and distance, the anchor set (spacing, nearest, capacity,
persistence), and the drift they hold back in core.reconstruction.tracking."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from core.reconstruction.anchors import AnchorSet, blend_poses, pose_distance


def _pose(rvec, t) -> np.ndarray:
    P = np.eye(4)
    P[:3, :3] = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3, 1))[0]
    P[:3, 3] = t
    return P


def test_pose_distance_and_blend_endpoints(rng):
    a = _pose(rng.normal(size=3) * 0.5, rng.normal(size=3))
    b = _pose(rng.normal(size=3) * 0.5, rng.normal(size=3))
    assert np.allclose(blend_poses(a, b, 0.0), a, atol=1e-12)
    assert np.allclose(blend_poses(a, b, 1.0), b, atol=1e-9)
    t, r = pose_distance(a, b)
    assert t == pytest.approx(np.linalg.norm(a[:3, 3] - b[:3, 3]))
    m = blend_poses(a, b, 0.25)
    tm, rm = pose_distance(a, m)
    # a quarter of the way: a quarter of the angle (geodesic), a quarter of the translation
    assert rm == pytest.approx(0.25 * r, rel=1e-6)
    assert tm == pytest.approx(0.25 * t, rel=1e-6)
    assert pose_distance(m, b)[1] == pytest.approx(0.75 * r, rel=1e-6)
    R = m[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1.0)


def test_anchor_set_spacing_nearest_capacity_and_roundtrip():
    s = AnchorSet(capacity=3, min_translation=0.15, min_rotation=math.radians(15))
    d = np.full((12, 16), 1.5, np.float32)
    c = np.full((12, 16, 3), 0.5, np.float32)
    assert s.maybe_add(np.eye(4), d, c, 0)
    assert not s.maybe_add(_pose([0, 0, 0], [0.1, 0, 0]), d, c, 1)  # within 15 cm: not kept
    assert not s.maybe_add(_pose([0, 0, 0], [0.3, 0, 0]), np.zeros_like(d), c, 2)  # no depth
    assert s.maybe_add(_pose([0, 0, 0], [0.3, 0, 0]), d, c, 3)
    assert s.maybe_add(_pose([0, math.radians(20), 0], [0, 0, 0]), d, c, 4)  # turned 20 degrees
    assert [a.frame for a in s.anchors] == [0, 3, 4]
    assert s.nearest(_pose([0, 0, 0], [0.2, 0, 0])).frame == 3
    assert s.nearest(_pose([0, 0, 0], [0.05, 0, 0])).frame == 0
    assert s.nearest(_pose([0, 0, 0], [0.0, 1.0, 0])) is None
    assert s.maybe_add(_pose([0, 0, 0], [3.0, 0, 0]), d, c, 5)  # full: the most redundant goes
    assert len(s) == 3 and 5 in [a.frame for a in s.anchors]
    assert s.anchors[0].color.dtype == np.uint8 and int(s.anchors[0].color[0, 0, 0]) == 128
    t = AnchorSet(capacity=3)
    t.load_arrays(s.to_arrays())
    assert [a.frame for a in t.anchors] == [a.frame for a in s.anchors]
    assert all(np.array_equal(x.pose, y.pose) and np.array_equal(x.depth, y.depth)
               for x, y in zip(s.anchors, t.anchors))
    assert len(AnchorSet(capacity=0).anchors) == 0 and not AnchorSet(capacity=0).maybe_add(np.eye(4), d, c, 0)


# -- in the reconstruction ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def still_frame():
    from core.frames import Intrinsics
    from tests.support.box_room import BoxRoom, arc_path, sequence

    intr = Intrinsics(262.5, 262.5, 159.5, 119.5, 320, 240)
    frames, _ = sequence(BoxRoom(), arc_path(2), intr, noise=0.001, seed=1)
    return frames[0], intr


def _repeat(frame, intr, repeats: int, **kw):
    """The same frame tracked `repeats` times -> (camera offsets from the first pose, m; infos)."""
    from core.config import ReconstructionConfig
    from core.reconstruction.reconstruction import Reconstruction

    rec = Reconstruction(ReconstructionConfig(block_count=8000, **kw), intr)
    p0, off, infos = None, [], []
    for _ in range(repeats):
        r = rec.process(frame)
        p0 = r.world_from_camera if p0 is None else p0
        off.append(float(np.linalg.norm(r.world_from_camera[:3, 3] - p0[:3, 3])))
        infos.append(r.info)
    return np.array(off), infos, rec


#: a still camera's pose after 40 repeats of one frame, with the default blend 0.5, metres:
#: measured 0.8-0.9 mm (without anchors 3.4-3.6 mm, growing; docs/NOTES.md).
STILL_TOL = 0.0015


@pytest.mark.slow
def test_anchor_holds_a_still_camera(still_frame):
    frame, intr = still_frame
    off, infos, rec = _repeat(frame, intr, 40, anchor_blend=0.5)
    assert len(rec.anchors) == 1 and rec.anchors.anchors[0].frame == 0
    assert all(i.get("anchor") == 0 for i in infos[1:]), [i.get("anchor_skip") for i in infos]
    assert off.max() < STILL_TOL, off
    # blend 1: the pose is the one tracked against the anchor, which is this very frame: exact
    off1, _, _ = _repeat(frame, intr, 10, anchor_blend=1.0)
    assert off1.max() < 1e-4, off1
    # off: no anchors kept, none used
    off0, infos0, rec0 = _repeat(frame, intr, 3, anchor_blend=0.0)
    assert len(rec0.anchors) == 0 and not any("anchor" in i for i in infos0)


def test_an_anchor_that_disagrees_is_not_blended_in(still_frame):
    """An anchor whose pose is 5 cm off (a bad match, not drift) is skipped, with the reason."""
    frame, intr = still_frame
    _, _, rec = _repeat(frame, intr, 1, anchor_blend=1.0)
    rec.anchors.anchors[0].pose = rec.anchors.anchors[0].pose.copy()
    rec.anchors.anchors[0].pose[0, 3] += 0.05
    before = rec.pose.copy()
    r = rec.process(frame)
    assert "anchor" not in r.info and "disagrees by" in r.info["anchor_skip"], r.info
    assert np.linalg.norm(r.world_from_camera[:3, 3] - before[:3, 3]) < 0.01  # the model's pose kept


@pytest.mark.slow
def test_anchors_are_saved_and_loaded(still_frame, tmp_path):
    from core.reconstruction.reconstruction import Reconstruction

    frame, intr = still_frame
    _, _, rec = _repeat(frame, intr, 2, anchor_blend=0.5)
    rec.save(tmp_path / "r")
    back = Reconstruction.load(tmp_path / "r", rec.cfg)
    assert len(back.anchors) == 1
    assert np.array_equal(back.anchors.anchors[0].depth, rec.anchors.anchors[0].depth)
    assert back.process(frame).info.get("anchor") == 0
    # saved again without anchors into the same folder: the old anchors do not come back
    _, _, off = _repeat(frame, intr, 1, anchor_blend=0.0)
    off.save(tmp_path / "r")
    assert not (tmp_path / "r" / "anchors.npz").exists()
