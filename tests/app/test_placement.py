"""app.placement: nothing is placed until a floor is confident (a camera that first sees a wall
and almost no floor), then the first piece stands on the floor where the camera sees it whole;
a lower floor confirmed later moves the scene unless the user has moved a piece; summary.json's
floor and pieces."""

from __future__ import annotations

import numpy as np
import pytest

import app.placement as placement
from core.config import ReconstructionConfig
from core.frames import Intrinsics, RGBDFrame
from core.reconstruction.floor import CONFIRM_FRAMES, FloorPlane
from core.reconstruction.reconstruction import Reconstruction
from core.scene.spec import load_scene_spec
from tests.support.box_room import BoxRoom, look_pose

INTR = Intrinsics(131.25, 131.25, 79.5, 59.5, 160, 120)
#: the camera's eye in the box room (y down): 1.3 m above its floor, 1 m from the +x wall.
EYE = np.array([0.6, -0.1, 0.9])


def _pose(pitch_deg: float) -> np.ndarray:
    """room_from_camera looking at the +x wall, pitched down by `pitch_deg`."""
    a = np.radians(pitch_deg)
    return look_pose(EYE, target=EYE + np.array([np.cos(a), np.sin(a), 0.0]))


def _floor_fraction(room: BoxRoom, P: np.ndarray) -> float:
    depth, _ = room.render(P, INTR)
    u, v = np.meshgrid(np.arange(INTR.width), np.arange(INTR.height))
    d = np.stack([(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, np.ones_like(u, float)], -1)
    y = (d @ P[:3, :3].T)[..., 1] * depth + P[1, 3]
    return float(np.mean((depth > 0) & (np.abs(y - room.floor_y()) < 0.01)))


@pytest.mark.slow
def test_nothing_placed_until_the_floor_is_seen_then_on_the_floor():
    """Frames 0-3 see the wall and at most 1 % floor: nothing placed, the state says so. The camera
    then tilts down to the floor: the scene is placed once the floor is confirmed, the first
    piece standing on the true floor (1 cm, 2 degrees) and inside the image of that frame."""
    room = BoxRoom(boxes=())
    pitches = [26, 28, 28, 28, 40, 50, 58, 62, 62, 62, 62]
    rec = Reconstruction(ReconstructionConfig(block_count=8000, tracking_scale=1.0), INTR)
    place = placement.Placement(load_scene_spec("shop"), INTR)
    world_from_room = np.linalg.inv(_pose(pitches[0]))
    placed_at = None
    for i, pitch in enumerate(pitches):
        P = _pose(pitch)
        depth, col = room.render(P, INTR)
        f = RGBDFrame(col, depth, i / 30, INTR, i)
        wfc = world_from_room @ P
        r = rec.process(f, pose=wfc)
        place.step(r.maps, wfc, i)
        if i < 4:
            assert _floor_fraction(room, P) < 0.03  # the premise: almost no floor in view
            assert place.scene is None and place.state == placement.LOOKING, i
        if place.scene is not None and placed_at is None:
            placed_at = i
            assert placement.seen_fraction(place.scene.visible_objects()[0].world_vertices(), INTR, wfc) == 1.0
    assert placed_at is not None and placed_at >= 4 + CONFIRM_FRAMES - 1, placed_at
    assert place.state == placement.PLACED
    up_true = world_from_room[:3, :3] @ np.array([0.0, -1.0, 0.0])
    piece = place.scene.visible_objects()[0]
    up_piece = piece.world_from_object[:3, 1]
    assert np.degrees(np.arccos(min(1.0, up_piece @ up_true))) < 2.0
    origin_room = np.linalg.inv(world_from_room) @ piece.world_from_object[:, 3]
    assert abs(origin_room[1] - room.floor_y()) < 0.01  # its base on the floor
    assert len(place.floor.frames) >= CONFIRM_FRAMES


class _Maps:
    """Enough of a RaycastMaps for Placement.step: valid points (their content is not used)."""

    def __init__(self):
        self.points = np.zeros((2000, 1, 3), np.float32)
        self.valid = np.ones((2000, 1), bool)


def _floor(height):
    return FloorPlane(np.array([0.0, -1.0, 0.0]), -height, 5000, 0.004)


def test_a_lower_floor_replaces_the_scene_until_the_user_moves_a_piece(monkeypatch):
    """A table top confirmed first gets the scene; the floor confirmed later places it again;
    once the user has moved a piece, a yet lower plane does not move it; the placement
    summary names the floor (first camera frame, the frames it was seen in) and the pieces."""
    seen = iter([_floor(0.7)] * CONFIRM_FRAMES + [_floor(1.4)] * CONFIRM_FRAMES
                + [_floor(2.2)] * CONFIRM_FRAMES)
    monkeypatch.setattr(placement, "detect_floor", lambda *a, **k: next(seen))
    built = []

    def fake_place(spec, floor, maps, wfc, intr):
        built.append(-floor.offset)
        return placement.VirtualScene([])

    monkeypatch.setattr(placement, "place_on", fake_place)
    p = placement.Placement(load_scene_spec("shop"), INTR)
    for i in range(CONFIRM_FRAMES):
        p.step(_Maps(), np.eye(4), i)
    assert built == [0.7] and p.state == placement.PLACED
    # once placed, a better floor is looked for on every FLOOR_RETRY-th frame only
    p.step(_Maps(), np.eye(4), placement.FLOOR_RETRY + 1)
    assert len(p.tracker.hypotheses) == 1
    later = [placement.FLOOR_RETRY * (k + 1) for k in range(CONFIRM_FRAMES)]
    for i in later:
        p.step(_Maps(), np.eye(4), i)
    assert built == [0.7, 1.4]
    s = placement.placement_summary("placed", p, p.scene)
    assert s["floor"]["offset"] == -1.4 and s["floor"]["frame"] == "first camera"
    assert s["floor"]["seen_in_frames"] == later
    assert s["pieces"] == []
    p.moved = True
    for i in later:
        p.step(_Maps(), np.eye(4), 100 + i)
    assert built == [0.7, 1.4] and -p.floor.offset == 1.4


def test_reset_forgets_the_old_worlds_floor_and_places_again(monkeypatch):
    """After a reset (a new world) the floor is looked for afresh and the scene placed again on
    the new floor; a scene the user has moved stays as it is."""
    seen = iter([_floor(1.4)] * CONFIRM_FRAMES + [_floor(1.1)] * CONFIRM_FRAMES + [_floor(0.9)] * CONFIRM_FRAMES)
    monkeypatch.setattr(placement, "detect_floor", lambda *a, **k: next(seen))
    monkeypatch.setattr(placement, "place_on", lambda spec, floor, *a: placement.VirtualScene([]))
    p = placement.Placement(load_scene_spec("shop"), INTR)
    for i in range(CONFIRM_FRAMES):
        p.step(_Maps(), np.eye(4), i)
    assert p.state == placement.PLACED and -p.floor.offset == 1.4
    p.reset()
    assert (p.floor, p.scene, p.confident_floor, p.state) == (None, None, None, placement.LOOKING)
    for i in range(CONFIRM_FRAMES):
        p.step(_Maps(), np.eye(4), i)
    assert p.state == placement.PLACED and -p.floor.offset == 1.1
    p.moved = True
    kept = p.scene
    p.reset()
    # the moved scene stays; the old world's floor is not handed on, the new one is looked for
    assert p.scene is kept and p.state == placement.PLACED and p.confident_floor is None
    for i in range(CONFIRM_FRAMES):
        p.step(_Maps(), np.eye(4), placement.FLOOR_RETRY * (i + 1))
    assert p.scene is kept and -p.floor.offset == 0.9 and p.settled


def test_summary_in_the_first_camera_frame():
    """With a world that is not the first camera's (poses from a recording), the floor and the
    poses come out in the first camera's frame: the camera's height stays the same."""
    p = placement.Placement(None, INTR)
    for i in range(CONFIRM_FRAMES):
        p.tracker.observe(_floor(1.3), i)
    first_from_world = np.eye(4)
    first_from_world[:3, 3] = (0.0, 0.5, 0.0)  # the world origin 0.5 m below the first camera
    s = placement.placement_summary(placement.LOOKING, p, None, first_from_world)
    # the world's floor is 1.3 m below the world origin: 1.8 m below the first camera
    assert abs(s["floor"]["first_camera_height"] - 1.8) < 1e-9
    assert "pieces" not in s


@pytest.mark.slow
def test_real_room_tum_never_a_floor_above_the_camera(shared_data):
    """real_room_tum: whatever floor is named is 0.5 to 2 m below the camera and within 40 degrees
    of the first camera's -y; the pieces stand on it or are not placed (this capture's depth holds
    walls only, so placement keeps looking for the floor)."""
    from core.config import load_config
    from core.io.recordings import open_recording

    src = open_recording(shared_data / "real_room_tum")
    rec = Reconstruction(load_config().reconstruction, src.intrinsics)
    place = placement.Placement(load_scene_spec("shop"), src.intrinsics)
    for i, f in enumerate(src.frames()):
        r = rec.process(f)
        place.step(r.maps, r.world_from_camera, i)
        fl = place.confident_floor
        if fl is not None:
            assert 0.5 <= -fl.offset <= 2.0, fl
            assert np.degrees(np.arccos(fl.normal @ (0.0, -1.0, 0.0))) <= 40.0, fl
        if place.scene is None:
            assert place.state in (placement.LOOKING, placement.NO_SPOT)
        else:
            for o in place.scene.visible_objects():
                assert abs(o.world_from_object[:3, 3] @ place.floor.normal - place.floor.offset) < 0.01


def _spot_free_reference(points, floor, spot, radius):
    """spot_free straight from its definition: real points 3 cm to 2 m above the floor within
    `radius` of `spot` along the floor."""
    p = np.asarray(points, np.float64)
    h = p @ floor.normal - floor.offset
    flat = (p - spot) - np.outer(h - (spot @ floor.normal - floor.offset), floor.normal)
    near = np.linalg.norm(flat, axis=1) < radius
    return int(np.count_nonzero(near & (h > placement.CLEARANCE) & (h < 2.0))) < placement.FREE_MAX_POINTS


def test_spot_free_of_the_obstacles_agrees_with_the_reference(rng):
    """A tilted floor with a box-shaped cluster standing on it and noise at floor level: every
    spot gets the reference's answer, and both see the box as taken and open floor as free."""
    n = np.array([0.1, -0.98, 0.15])
    n /= np.linalg.norm(n)
    fl = FloorPlane(n, -1.3, 5000, 0.004)
    t1 = np.cross(n, [1.0, 0, 0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    on = lambda a, b, h: (fl.offset + h) * n + a * t1 + b * t2  # noqa: E731
    floor_pts = np.array([on(a, b, h) for a, b, h in rng.uniform([-2, -2, -0.01], [2, 2, 0.01], (3000, 3))])
    box = np.array([on(a, b, h) for a, b, h in rng.uniform([0.4, 0.4, 0.05], [0.8, 0.8, 0.6], (400, 3))])
    pts = np.concatenate([floor_pts, box])
    obst = placement.obstacles(pts, fl)
    spots = [on(a, b, 0.0) for a, b in rng.uniform(-1.5, 1.5, (200, 2))] + [on(0.6, 0.6, 0.0), on(-1, -1, 0.02)]
    got = [placement.spot_free(obst, fl, s, 0.25) for s in spots]
    assert got == [_spot_free_reference(pts, fl, s, 0.25) for s in spots]
    assert got[-2] is False and got[-1] is True and 0 < sum(got) < len(got)
