"""core.reconstruction.warp: the last raycast carried to a new pose (reconstruction.carry_raycast).
The compiled warp against its numpy reference, the warp against a real raycast from the new pose
(at the frame's resolution and, as the tracking target, at the tracking resolution), tracking
against the carried target, and the reconstruction's choice of when to carry."""

from __future__ import annotations

import numpy as np
import pytest

from core.config import ReconstructionConfig
from core.frames import Intrinsics
from core.geometry import camera_rays
from core.reconstruction.raycast import UPSAMPLE_DEPTH_JUMP
from core.reconstruction.reconstruction import Reconstruction
from core.reconstruction.warp import (
    CARRY_MAX_TRANSLATION,
    fill_cracks_reference,
    shrink_view,
    shrink_view_reference,
    warp_view,
    warp_view_reference,
)
from tests.support.box_room import BoxRoom, arc_path, sequence

INTR = Intrinsics(262.5, 262.5, 159.5, 119.5, 320, 240)
VS = 0.0075
JUMP = UPSAMPLE_DEPTH_JUMP * VS
#: the warp against a real raycast from the new pose, 0.8-2.4 cm steps on the box room after 6
#: fused frames, both against the room's true depth (measured at 320x240: median error 1.15 mm
#: against the raycast's 1.09-1.13, 95th percentile 9.3-9.4 mm against 8.8-9.5): the warp may
#: add this much to the median, and this factor to the 95th percentile ...
DEPTH_MEDIAN_EXTRA = 0.5e-3
DEPTH_P95_FACTOR = 1.3
#: ... its normals (those of the points the old raycast saw) differ from the new raycast's by
#: less than this median angle (measured 2.2-2.8 degrees: both are vertex-map normals of noisy
#: fused depth) ...
NORMAL_MEDIAN_DEG = 6.0
#: ... and it may leave out, or add, this share of the raycast's pixels (measured 0.5-1.1 % not
#: covered: the border the step uncovers; 1.4-1.8 % more: hits the raycast's weight threshold
#: drops). At the tracking resolution (the target) the warp is the closer of the two: median
#: 1.2 mm against the low raycast's 1.5-1.6, 95th percentile 10.1-11.3 against 10.8-11.6 mm,
#: 0.4-0.5 % not covered.
MISSING_TOL = 0.03


def _cfg(**kw) -> ReconstructionConfig:
    base = dict(block_count=8000, tracking_scale=0.5, mesh_every=3)
    base.update(kw)
    return ReconstructionConfig(**base)


@pytest.fixture(scope="module")
def room_truth():
    box_room = BoxRoom()
    frames, room_from_world = sequence(box_room, arc_path(16, step=0.03), INTR, noise=0.001, seed=3)
    return frames, box_room, room_from_world


@pytest.fixture(scope="module")
def room(room_truth):
    return room_truth[0]


def _points(depth, P):
    return (camera_rays(INTR) * depth[..., None]) @ P[:3, :3].T + P[:3, 3]


def _random_view(rng, h=60, w=80):
    """A slanted plane with a box in front of it, seen from the identity: low-res maps."""
    intr = Intrinsics(70.0, 70.0, (w - 1) / 2, (h - 1) / 2, w, h)
    rays = camera_rays(intr)
    n = np.array([0.2, -0.5, -1.0])
    n /= np.linalg.norm(n)
    depth = (1.6 * n[2] / (rays @ n)).astype(np.float32)  # the plane n.p = 1.6 n_z (z = 1.6 on axis)
    depth[20:35, 30:50] = 0.9 + 0.01 * rng.random((15, 20)).astype(np.float32)
    depth[rng.random((h, w)) < 0.03] = 0  # holes
    normals = np.broadcast_to(n.astype(np.float32), (h, w, 3)).copy()
    normals[20:35, 30:50] = (0, 0, -1)
    color = rng.random((h, w, 3)).astype(np.float32)
    return intr, rays, depth, normals, color


def _step(t, deg, axis=(0.0, 1.0, 0.0)):
    from scipy.spatial.transform import Rotation

    P = np.eye(4)
    P[:3, :3] = Rotation.from_rotvec(np.radians(deg) * np.asarray(axis) / np.linalg.norm(axis)).as_matrix()
    P[:3, 3] = t
    return P


@pytest.mark.parametrize("coarser", [False, True])
def test_compiled_warp_matches_the_numpy_reference(rng, coarser):
    intr, rays, depth, normals, color = _random_view(rng)
    out = Intrinsics(35.0, 35.0, 19.5, 14.5, 40, 30) if coarser else None  # half the resolution
    P0 = _step((0.3, -0.2, 0.1), 7.0, (0.2, 1, 0.4))  # a source pose other than the identity
    for P1 in (_step((0.02, -0.01, 0.03), 2.0), _step((-0.05, 0.0, -0.04), 4.0, (1, 0.3, 0)), np.eye(4)):
        P1 = P0 @ P1
        fast = warp_view(depth, normals, color, P0, P1, rays, intr, JUMP, 0.1, out_intr=out)
        ref = warp_view_reference(depth, normals, color, P0, P1, rays, intr, JUMP, 0.1, out_intr=out)
        assert fast[0].shape == ((30, 40) if coarser else (60, 80))
        for f, r in zip(fast, ref):  # the same float32 inputs and float64 maths: the same bits
            assert np.array_equal(f, r)
        assert fast[3].mean() > 0.8
    # the depth range: points beyond zmax are dropped, as the raycast never returns them
    far = warp_view(depth, normals, color, P0, P0, rays, intr, JUMP, 0.1, zmax=1.0)
    assert far[3].any() and far[0].max() <= 1.0 + JUMP
    assert np.array_equal(far[3], warp_view_reference(depth, normals, color, P0, P0, rays, intr,
                                                      JUMP, 0.1, zmax=1.0)[3])


def test_identity_warp_keeps_the_maps_and_closes_single_holes(rng):
    intr, rays, depth, normals, color = _random_view(rng)
    d, n, c, ok = warp_view(depth, normals, color, np.eye(4), np.eye(4), rays, intr, JUMP, 0.1)
    had = depth > 0
    assert np.allclose(d[had], depth[had], atol=2e-6)
    assert np.array_equal(n[had], normals[had]) and np.array_equal(c[had], color[had])
    # a hole inside the plane, all 8 neighbours present and agreeing: filled from them
    inner = ~had
    inner[:, [0, -1]] = inner[[0, -1], :] = False
    checked = 0
    for y, x in np.argwhere(inner):
        nb = depth[y - 1 : y + 2, x - 1 : x + 2]
        if (nb > 0).sum() == 8 and np.ptp(nb[nb > 0]) < JUMP:
            assert ok[y, x] and d[y, x] == nb[nb > 0].min()
            checked += 1
    assert checked > 10


def test_crack_pass_replaces_background_seen_through_a_gap():
    d = np.full((5, 5), 1.0, np.float32)
    d[2, 2] = 2.0  # background showing through a crack in a surface at 1 m
    d[0, 0] = 0.0
    n = np.zeros((5, 5, 3), np.float32)
    n[..., 2] = -1
    n[2, 2] = (1, 0, 0)
    c = np.zeros((5, 5, 3), np.float32)
    od, on, _ = fill_cracks_reference(d, n, c, JUMP)
    assert od[2, 2] == 1.0 and np.array_equal(on[2, 2], (0, 0, -1))
    assert od[0, 0] == 0.0  # a corner hole has 3 neighbours: not a crack
    # the compiled pass does the same (through warp_view with the identity)
    intr = Intrinsics(4.0, 4.0, 2.0, 2.0, 5, 5)
    wd = warp_view(d, n, c, np.eye(4), np.eye(4), camera_rays(intr), intr, JUMP, 0.1)[0]
    assert wd[2, 2] == pytest.approx(1.0, abs=1e-6) and wd[0, 0] == 0.0


def test_warp_is_nearly_as_close_to_the_room_as_a_raycast_from_the_new_pose(room_truth):
    frames, box_room, room_from_world = room_truth
    rec = Reconstruction(_cfg(), INTR)
    for f in frames[:6]:
        rec.process(f, pose=f.world_from_camera)
    view, rc = rec._view, rec.raycaster
    for f in frames[6:9]:
        P1 = f.world_from_camera
        assert np.linalg.norm((np.linalg.inv(view.pose) @ P1)[:3, 3]) < CARRY_MAX_TRANSLATION
        a = rc.carry(view, P1)
        b = rc.upsample(*rc.raycast_low(P1), P1)
        ok, okt = a.valid, b.valid
        truth, _ = box_room.render(room_from_world @ P1, INTR)
        ew = np.abs(a.depth - truth)[ok & (truth > 0)]
        er = np.abs(b.depth - truth)[okt & (truth > 0)]
        assert np.median(ew) < np.median(er) + DEPTH_MEDIAN_EXTRA
        assert np.percentile(ew, 95) < DEPTH_P95_FACTOR * np.percentile(er, 95)
        assert (okt & ~ok).sum() < MISSING_TOL * okt.sum()
        assert (ok & ~okt).sum() < MISSING_TOL * okt.sum()
        both = ok & okt
        cos = np.sum(a.normals[both] * b.normals[both], axis=-1)
        assert np.median(cos) > np.cos(np.radians(NORMAL_MEDIAN_DEG))
        assert np.allclose(a.points[ok], _points(a.depth, P1)[ok], atol=1e-5)
        # the tracking target: the same maps warped to the tracking resolution, and (what the
        # loop uses) the warped full-resolution maps shrunk to it
        sl = rc.shrink(a, P1)
        dl, nl, _, vl = rc.carry_low(view, P1)
        cl = sl[3] & vl
        assert np.median(np.abs(sl[0] - dl)[cl]) < 0.5e-3 and np.abs(sl[3] != vl).mean() < MISSING_TOL
        dr, _, _, vr = rc.raycast_low(P1)
        il = rc.intr_low
        truth_l, _ = box_room.render(room_from_world @ P1, il)
        ew = np.abs(dl - truth_l)[vl & (truth_l > 0)]
        er = np.abs(dr - truth_l)[vr & (truth_l > 0)]
        assert dl.shape == (il.height, il.width)
        assert np.median(ew) < np.median(er) + DEPTH_MEDIAN_EXTRA
        assert np.percentile(ew, 95) < DEPTH_P95_FACTOR * np.percentile(er, 95)
        assert (vr & ~vl).sum() < MISSING_TOL * vr.sum()


def _poses(frames, carry: bool, fuse_every: int):
    rec = Reconstruction(_cfg(carry_raycast=carry), INTR)
    out, carried = [], []
    for i, f in enumerate(frames):
        r = rec.process(f, integrate=i < 3 or i % fuse_every == 0)
        out.append(r.world_from_camera)
        carried.append("raycast_from" in r.info)
    return np.array(out), carried


def test_tracking_against_a_carried_target_matches_a_fresh_raycast(room):
    """Fusion on one frame in three: with the raycast carried on the two frames between, the
    camera path's error against the truth stays within 1 mm (RMSE) of the path tracked against a
    raycast on every frame, and the two paths within 2 mm and 0.2 degrees of each other (measured:
    RMSE 4.0-4.1 mm carried, 4.3 mm not; Open3D's odometry varies by up to 0.2 mm from run to
    run). Tracking against the old target as if it were seen from the last pose fails this."""
    a, carried = _poses(room, True, 3)
    b, none = _poses(room, False, 3)
    assert not any(none)
    assert carried == [i >= 3 and i % 3 != 0 for i in range(len(room))]
    gt = np.array([f.world_from_camera for f in room])

    def rmse(p):
        return float(np.sqrt(np.mean(np.sum((p[:, :3, 3] - gt[:, :3, 3]) ** 2, axis=1))))

    assert rmse(a) < rmse(b) + 1e-3
    assert np.linalg.norm(a[:, :3, 3] - b[:, :3, 3], axis=1).max() < 2e-3
    rel = np.einsum("nji,njk->nik", a[:, :3, :3], b[:, :3, :3])
    ang = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert ang.max() < 0.2


def test_no_carry_after_fusion_or_a_large_step(room):
    rec = Reconstruction(_cfg(), INTR)
    for f in room[:3]:
        assert "raycast_from" not in rec.process(f, pose=f.world_from_camera).info
    r = rec.process(room[3], pose=room[3].world_from_camera, integrate=False)
    assert r.info["raycast_from"] == 2
    # fused: the model changed, a real raycast
    assert "raycast_from" not in rec.process(room[4], pose=room[4].world_from_camera).info
    # a step beyond the carry's reach: a real raycast
    far = room[5].world_from_camera.copy()
    far[:3, 3] += (CARRY_MAX_TRANSLATION * 1.5, 0, 0)
    assert "raycast_from" not in rec.process(room[5], pose=far, integrate=False).info


def test_a_deferred_raycast_is_carried_across_one_fusion_not_two(room):
    """process(raycast=False): the last raycast stands in although one frame was fused since
    (MAX_DEFERRED_FUSIONS), not two; a frame that asks for it casts."""
    from core.reconstruction.reconstruction import MAX_DEFERRED_FUSIONS

    assert MAX_DEFERRED_FUSIONS == 1
    rec = Reconstruction(_cfg(), INTR)
    for f in room[:3]:
        rec.process(f, pose=f.world_from_camera)
    r = rec.process(room[3], pose=room[3].world_from_camera, raycast=False)  # fuses frame 3
    assert r.info["raycast_from"] == 2
    r = rec.process(room[4], pose=room[4].world_from_camera, integrate=False, raycast=False)
    assert r.info["raycast_from"] == 2  # one fusion behind
    r = rec.process(room[5], pose=room[5].world_from_camera, raycast=False)  # fuses frame 5
    assert "raycast_from" not in r.info  # two behind: cast
    r = rec.process(room[6], pose=room[6].world_from_camera, integrate=False, raycast=True)
    assert r.info["raycast_from"] == 5  # nothing fused since: carried as before


def test_stagger3_defers_the_raycast_to_its_slot():
    """The schedule's raycast slot: stagger3 casts on the light's frame, not after fusion;
    without slots (every-frame) the raycast is due on every frame."""
    from core.config import get_schedule

    s = get_schedule("stagger3")
    due = [s.runs("raycast", f) for f in range(12)]
    assert due == [True] * 10 + [False, True]  # the warm-up, then frame 11 (11 % 3 == 2)
    assert all(get_schedule("every-frame").runs("raycast", f) for f in range(20))


@pytest.mark.parametrize("factor", [1, 2, 3])
def test_shrink_kernel_matches_numpy_reference(rng, factor):
    """shrink_view (compiled) against shrink_view_reference: the same block winners and plane
    depths, on a slanted plane with a box and holes seen from a pose other than the identity."""
    h, w = 60, 80
    intr = Intrinsics(70.0, 70.0, (w - 1) / 2, (h - 1) / 2, w, h)
    rays = camera_rays(intr)
    nplane = np.array([0.2, -0.5, -1.0])
    nplane /= np.linalg.norm(nplane)
    depth = (1.6 * nplane[2] / (rays @ nplane)).astype(np.float32)
    depth[20:35, 30:50] = 0.9 + 0.01 * rng.random((15, 20)).astype(np.float32)
    depth[rng.random((h, w)) < 0.05] = 0
    pose = np.eye(4)
    c, s_ = np.cos(0.3), np.sin(0.3)
    pose[:3, :3] = [[c, 0, s_], [0, 1, 0], [-s_, 0, c]]
    pose[:3, 3] = (0.1, -0.2, 0.3)
    normals = np.tile((pose[:3, :3] @ nplane).astype(np.float32), (h, w, 1))
    normals[20:35, 30:50] = pose[:3, :3] @ np.array([0.0, 0.0, -1.0])
    normals[rng.random((h, w)) < 0.05] = 0  # no normal: the point's own depth
    colour = rng.random((h, w, 3)).astype(np.float32)
    lo = Intrinsics(intr.fx / factor, intr.fy / factor, (intr.cx + 0.5) / factor - 0.5,
                    (intr.cy + 0.5) / factor - 0.5, -(-w // factor), -(-h // factor))
    got = shrink_view(depth, normals, colour, pose, rays, factor, lo, JUMP)
    ref = shrink_view_reference(depth, normals, colour, pose, rays, factor, lo, JUMP)
    assert np.array_equal(got[3], ref[3]) and got[3].mean() > 0.9
    assert np.allclose(got[0], ref[0], atol=1e-6, rtol=0)
    assert np.array_equal(got[1], ref[1]) and np.array_equal(got[2], ref[2])
    if factor == 1:  # each pixel its own point: the same depth (the ray is its own)
        assert np.allclose(got[0], depth, atol=1e-6)
    # the plane correction did something: the block's nearest point is not the pixel's depth
    plane = got[3] & (got[0] > 1.0)
    if factor > 1:
        ys, xs = np.nonzero(plane)
        own = np.array([depth[y * factor:(y + 1) * factor, x * factor:(x + 1) * factor][
            depth[y * factor:(y + 1) * factor, x * factor:(x + 1) * factor] > 0].min() for y, x in zip(ys, xs)])
        assert np.abs(got[0][plane] - own).max() > 1e-4
