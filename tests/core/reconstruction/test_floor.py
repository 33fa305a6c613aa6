"""core.reconstruction.floor: the floor of a rendered room within 2 degrees and 1 cm; walls are not floors; bad
input."""

from __future__ import annotations

import numpy as np
import pytest

from core.frames import Intrinsics, backproject, transform_points
from core.reconstruction.floor import (
    CONFIRM_FRAMES,
    SAME_PLANE_DEG,
    SAME_PLANE_OFFSET,
    FloorPlane,
    FloorTracker,
    camera_above,
    detect_floor,
)
from core.reconstruction.normals import normals_from_points
from tests.support.box_room import BoxRoom, look_pose

#: acceptance of the issue: floor normal within 2 degrees, offset within 1 cm.
ANGLE_TOL_DEG = 2.0
OFFSET_TOL = 0.01


def _room_points(noise: float, tilt: float = 0.0):
    room = BoxRoom()
    intr = Intrinsics(131.25, 131.25, 79.5, 59.5, 160, 120)
    P = look_pose((0.1, -0.2 + tilt, -0.3))
    depth, _ = room.render(P, intr, noise=noise, rng=np.random.default_rng(3))
    pts = transform_points(P, backproject(depth, intr)).reshape(-1, 3)
    return pts[depth.reshape(-1) > 0], room, P


@pytest.mark.parametrize("noise", [0.0, 0.0015])
def test_floor_of_rendered_room(noise):
    pts, room, P = _room_points(noise)
    fl = detect_floor(pts, camera_centre=P[:3, 3])
    assert fl is not None
    true_n = np.array([0.0, -1.0, 0.0])  # room y points down; floor at y = floor_y
    ang = np.degrees(np.arccos(np.clip(fl.normal @ true_n, -1, 1)))
    assert ang < ANGLE_TOL_DEG
    # plane n.x = offset with n = (0,-1,0) through y = floor_y -> offset = -floor_y
    assert abs(fl.offset - (-room.floor_y())) < OFFSET_TOL
    assert fl.height(P[:3, 3][None])[0] > 0  # the camera is above the floor


def test_floor_in_first_camera_world_and_normal_faces_camera():
    """Points in a rotated world: the floor comes out in that world, normal to the camera side."""
    pts, room, P = _room_points(0.0)
    world_from_room = np.linalg.inv(P)
    w = transform_points(world_from_room, pts)
    fl = detect_floor(w, up_hint=world_from_room[:3, :3] @ np.array([0, -1.0, 0]), camera_centre=np.zeros(3))
    assert fl is not None
    n_true = world_from_room[:3, :3] @ np.array([0, -1.0, 0])
    assert np.degrees(np.arccos(min(1.0, fl.normal @ n_true))) < ANGLE_TOL_DEG
    assert fl.height(np.zeros((1, 3)))[0] > 0.3


def _room_points_normals(noise: float):
    """The rendered room's points and their camera-facing normals (the raycast's kind)."""
    room = BoxRoom()
    intr = Intrinsics(131.25, 131.25, 79.5, 59.5, 160, 120)
    P = look_pose((0.1, -0.2, -0.3))
    depth, _ = room.render(P, intr, noise=noise, rng=np.random.default_rng(3))
    pts = transform_points(P, backproject(depth, intr)).astype(np.float32)
    nrm, ok = normals_from_points(pts, depth > 0, P[:3, 3])
    ok &= depth > 0
    return pts[ok], nrm[ok], room, P


@pytest.mark.parametrize("noise", [0.0, 0.0015])
def test_normal_prefilter_agrees_with_the_reference(noise):
    """With normals, RANSAC sees only the upward-facing points; the floor is the reference's
    (all points) within 0.5 degrees and 3 mm, and both within the acceptance of the true floor."""
    pts, nrm, room, P = _room_points_normals(noise)
    ref = detect_floor(pts, camera_centre=P[:3, 3])
    fast = detect_floor(pts, camera_centre=P[:3, 3], normals=nrm)
    assert ref is not None and fast is not None
    assert np.degrees(np.arccos(min(1.0, ref.normal @ fast.normal))) < 0.5
    assert abs(ref.offset - fast.offset) < 0.003
    assert abs(fast.offset + room.floor_y()) < OFFSET_TOL


def test_normal_prefilter_gives_ransac_nothing_in_a_wall_only_view(rng, monkeypatch):
    """Walls face sideways: with their normals no point reaches RANSAC (the cost of looking for a
    floor while the camera sees only walls); without them it runs and still finds no floor."""
    import core.reconstruction.floor as floor

    calls = []
    real = floor.o3d.geometry.PointCloud.segment_plane
    monkeypatch.setattr(floor.o3d.geometry.PointCloud, "segment_plane",
                        lambda self, *a: calls.append(len(self.points)) or real(self, *a))
    n = 3000
    wall = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), np.full(n, 2.0)])
    side = np.column_stack([np.full(n, 1.0), rng.uniform(-1, 1, n), rng.uniform(0, 2, n)])
    pts = np.concatenate([wall, side])
    nrm = np.concatenate([np.tile([0.0, 0.0, -1.0], (n, 1)), np.tile([-1.0, 0.0, 0.0], (n, 1))])
    assert detect_floor(pts, camera_centre=np.zeros(3), normals=nrm) is None
    assert calls == []
    assert detect_floor(pts, camera_centre=np.zeros(3)) is None
    assert len(calls) >= 1
    with pytest.raises(ValueError):
        detect_floor(pts, normals=nrm[:10])


def test_normal_prefilter_finds_a_floor_whose_normals_are_mostly_missing(rng):
    """A floor of 12,000 points of which 3 % have an (upward) normal, a wall, and a table top with
    good normals that is the biggest candidate plane but too small among all points (600 against
    the 618 needed): the table is set aside and the floor found, as the reference finds it.
    Points with non-finite normals still count."""
    floor = np.column_stack([rng.uniform(-2, 2, 12000), np.full(12000, 1.3), rng.uniform(0.5, 4, 12000)])
    wall = np.column_stack([rng.uniform(-2, 2, 8000), rng.uniform(-1, 0.5, 8000), np.full(8000, 4.0)])
    table = np.column_stack([rng.uniform(0.0, 0.6, 600), np.full(600, 0.8), rng.uniform(1, 1.6, 600)])
    pts = np.concatenate([floor, wall, table])
    nrm = np.zeros_like(pts)
    nrm[:, 0] = 1.0  # sideways: not candidates
    good = np.concatenate([rng.random(12000) < 0.03, np.zeros(8000, bool), np.ones(600, bool)])
    nrm[good] = (0.0, -1.0, 0.0)
    ref = detect_floor(pts, camera_centre=np.zeros(3))
    fast = detect_floor(pts, camera_centre=np.zeros(3), normals=nrm)
    assert ref is not None and fast is not None
    assert abs(ref.offset - fast.offset) < 0.003 and abs(fast.height(np.zeros((1, 3)))[0] - 1.3) < 0.005
    # half the floor without a finite normal: those points still support the floor
    nrm[:12000][~good[:12000] & (rng.random(12000) < 0.5)] = np.nan
    nan = detect_floor(pts, camera_centre=np.zeros(3), normals=nrm)
    assert nan is not None and abs(nan.inliers - ref.inliers) < 0.02 * ref.inliers


def test_degenerate_points_give_no_floor_on_both_paths(rng):
    """Points on a line (no plane through them) give None without normals; with normals, a line of
    upward-facing candidates beside a floor whose normals face sideways gives None, no error."""
    line = np.column_stack([np.linspace(-1, 1, 300), np.full(300, 0.5), np.full(300, 2.0)])
    assert detect_floor(line) is None
    floor = np.column_stack([rng.uniform(-2, 2, 12000), np.full(12000, 1.3), rng.uniform(0.5, 4, 12000)])
    pts = np.concatenate([floor, line])
    nrm = np.concatenate([np.tile([1.0, 0, 0], (12000, 1)), np.tile([0.0, -1.0, 0.0], (300, 1))])
    assert detect_floor(pts, camera_centre=np.zeros(3), normals=nrm) is None


def test_no_floor_in_a_wall_only_cloud(rng):
    wall = np.column_stack([rng.uniform(-1, 1, 3000), rng.uniform(-1, 1, 3000), np.full(3000, 2.0)])
    assert detect_floor(wall) is None


def test_bad_input():
    with pytest.raises(ValueError):
        detect_floor(np.zeros((10, 2)))
    assert detect_floor(np.zeros((0, 3))) is None
    assert detect_floor(np.full((500, 3), np.nan)) is None


def _horizontal(y: float, n: int = 3000, seed: int = 0) -> np.ndarray:
    """A 4 x 4 m horizontal plane at room height y (y down), (n, 3) points."""
    r = np.random.default_rng(seed)
    return np.column_stack([r.uniform(-2, 2, n), np.full(n, y), r.uniform(0, 4, n)])


def test_a_plane_the_camera_is_under_is_never_the_floor():
    """A ceiling 0.6 m above the camera alone is no floor (the old code turned its normal to the
    camera and put the pieces on it); with the floor in view as well, the floor wins; a plane 4 m
    below is not the floor either."""
    cam = np.zeros(3)
    assert detect_floor(_horizontal(-0.6), camera_centre=cam) is None
    both = np.concatenate([_horizontal(-0.6, seed=1), _horizontal(1.4, seed=2)])
    fl = detect_floor(both, camera_centre=cam)
    assert fl is not None and np.allclose(fl.normal, (0, -1, 0), atol=1e-6)
    assert abs(fl.height(cam[None])[0] - 1.4) < 1e-6
    assert detect_floor(_horizontal(4.0), camera_centre=cam) is None
    assert camera_above(fl, cam) and not camera_above(fl, np.array([0.0, 1.5, 0.0]))


def _plane(height: float, tilt_deg: float = 0.0, inliers: int = 1000) -> FloorPlane:
    a = np.radians(tilt_deg)
    return FloorPlane(np.array([np.sin(a), -np.cos(a), 0.0]), -height, inliers, 0.005)


def test_floor_tracker_confirms_over_frames_and_prefers_the_lowest():
    """A plane is the floor once seen in CONFIRM_FRAMES frames; a table top confirmed first gives
    way to the floor once that is confirmed; detections within the tolerances merge, others
    do not."""
    tr = FloorTracker()
    assert tr.floor is None and tr.state == "looking for the floor"
    for i in range(CONFIRM_FRAMES - 1):
        tr.observe(_plane(0.7), i)  # a table top 0.7 m below the camera
        tr.observe(None, i)
    assert tr.floor is None
    tr.observe(_plane(0.7 + SAME_PLANE_OFFSET / 2, tilt_deg=SAME_PLANE_DEG / 2), CONFIRM_FRAMES - 1)
    assert tr.floor is not None and tr.state == "floor found"
    assert tr.floor.frames == tuple(range(CONFIRM_FRAMES))
    mean = 0.7 + SAME_PLANE_OFFSET / 2 / CONFIRM_FRAMES  # inlier-weighted, equal inliers
    assert abs(-tr.floor.offset - mean) < 1e-9
    for i in range(CONFIRM_FRAMES):
        tr.observe(_plane(1.5), 10 + i)  # the floor, seen later
        if i < CONFIRM_FRAMES - 1:
            assert abs(-tr.floor.offset - 0.7) < 0.05
    assert abs(-tr.floor.offset - 1.5) < 1e-9 and tr.floor.frames == (10, 11, 12)
    tr.observe(_plane(1.5, tilt_deg=2 * SAME_PLANE_DEG), 20)
    assert len(tr.hypotheses) == 3


def test_gravity_as_the_up_hint_finds_the_floor_of_a_steeply_tilted_camera():
    """A camera rolled 60 degrees: the floor is beyond MAX_TILT_DEG of its -y, so the default hint
    finds none, while the sensor's gravity (turned into the world) finds it."""
    room = BoxRoom(boxes=())
    intr = Intrinsics(131.25, 131.25, 79.5, 59.5, 160, 120)
    P = look_pose((0.1, -0.2, -0.3), target=(0.1, 0.6, 1.5),
                  down=(np.sin(np.radians(60)), np.cos(np.radians(60)), 0.0))
    depth, _ = room.render(P, intr)
    pts = backproject(depth, intr).reshape(-1, 3)[depth.reshape(-1) > 0]  # world = this camera
    assert detect_floor(pts, camera_centre=np.zeros(3)) is None or abs(
        detect_floor(pts, camera_centre=np.zeros(3)).offset + room.floor_y() + 0.2) > OFFSET_TOL
    gravity_cam = P[:3, :3].T @ np.array([0.0, 9.81, 0.0])  # the room's down in camera axes
    fl = detect_floor(pts, up_hint=-gravity_cam, camera_centre=np.zeros(3))
    assert fl is not None
    assert np.degrees(np.arccos(min(1.0, fl.normal @ (-gravity_cam / 9.81)))) < ANGLE_TOL_DEG
    assert abs(fl.height(np.zeros((1, 3)))[0] - (room.floor_y() + 0.2)) < OFFSET_TOL
