"""core.reconstruction.floor: the floor of a rendered room within 2 degrees and 1 cm; walls are not floors; bad
input."""

from __future__ import annotations

import numpy as np
import pytest

from core.frames import Intrinsics, backproject, transform_points
from core.reconstruction.floor import detect_floor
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


def test_no_floor_in_a_wall_only_cloud(rng):
    wall = np.column_stack([rng.uniform(-1, 1, 3000), rng.uniform(-1, 1, 3000), np.full(3000, 2.0)])
    assert detect_floor(wall) is None


def test_bad_input():
    with pytest.raises(ValueError):
        detect_floor(np.zeros((10, 2)))
    assert detect_floor(np.zeros((0, 3))) is None
    assert detect_floor(np.full((500, 3), np.nan)) is None
