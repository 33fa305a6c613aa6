"""core.reconstruction: sub-voxel raycast accuracy on known planes, tracking on a rendered room,
given poses, bad frames, loss and recovery, weight cap (dynamic geometry), mesh, TSDF view,
save/load, device errors, memory bound, track_recording and the trajectory metrics."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import core.reconstruction.fusion as fusion
import core.reconstruction.raycast as raycast
from app.commands.track import track_recording
from core.config import ConfigError, ReconstructionConfig
from core.frames import FrameError, Intrinsics, RGBDFrame
from core.metrics.trajectory import ate, rpe, umeyama
from core.reconstruction.device import ReconstructionError, default_device
from core.reconstruction.raycast import Raycaster
from core.reconstruction.reconstruction import Reconstruction
from tests.support.box_room import BoxRoom, arc_path, look_pose, sequence

VS = 0.0075
#: the issue's acceptance: mean raycast error on known planes below 0.1 voxel.
PLANE_MEAN_TOL_VOX = 0.1
#: ATE RMSE target on synthetic sequences (issue), metres.
ATE_TOL = 0.01
INTR_S = Intrinsics(131.25, 131.25, 79.5, 59.5, 160, 120)  # 160x120, 525 at 640
INTR_M = Intrinsics(262.5, 262.5, 159.5, 119.5, 320, 240)


def _cfg(**kw) -> ReconstructionConfig:
    base = dict(block_count=8000, tracking_scale=1.0, mesh_every=3)
    base.update(kw)
    return ReconstructionConfig(**base)


def _plane_frame(n, d, intr=INTR_S, index=0, pose=None) -> RGBDFrame:
    """Camera-frame plane n.p = d (n unit) as a depth image; colour a ramp."""
    u, v = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, float)], -1)
    depth = (d / (rays @ n)).astype(np.float32)
    col = np.zeros((intr.height, intr.width, 3), np.uint8)
    col[..., 0] = (u * 255 // intr.width).astype(np.uint8)
    col[..., 1] = 128
    return RGBDFrame(col, depth, index / 30.0, intr, index, world_from_camera=np.eye(4) if pose is None else pose)


def _interior(h, w, b=10):
    m = np.zeros((h, w), bool)
    m[b:-b, b:-b] = True
    return m


# -- sub-voxel accuracy -----------------------------------------------------------------------------
def _plane_errors(refine: bool, shift: float | None = None, monkeypatch=None):
    if shift is not None:
        monkeypatch.setattr(fusion, "INTEGRATE_PIXEL_SHIFT", shift)
    errs = {}
    for tilt in (0.0, 17.0, 35.0):
        for frac in (0.0, 0.25, 0.5, 0.75):
            a = np.radians(tilt)
            n = np.array([np.sin(a) * 0.8, np.sin(a) * 0.6, np.cos(a)])
            d = 0.6 + frac * VS
            rec = Reconstruction(_cfg(block_count=1500), INTR_S)
            rec.raycaster.refine = refine
            f = _plane_frame(n, d)
            r = rec.process(f, pose=np.eye(4))
            m = r.maps.valid & _interior(120, 160)
            assert m.mean() > 0.6
            errs[(tilt, frac)] = float(np.mean(r.maps.depth[m] - f.depth[m]) / VS)
    return errs


def test_raycast_planes_subvoxel_accuracy():
    """Known planes at 4 sub-voxel offsets and 3 tilts: |mean error| < 0.1 voxel after the fix;
    Open3D's raw hits are off by 0.5-1.5 voxel on the same planes (the measured defect)."""
    fixed = _plane_errors(refine=True)
    raw = _plane_errors(refine=False)
    worst = max(abs(e) for e in fixed.values())
    assert worst < PLANE_MEAN_TOL_VOX, fixed
    assert max(abs(e) for e in raw.values()) > 0.4, raw


def test_integrate_half_pixel_shift_matters(monkeypatch):
    """Without the +0.5 px principal-point shift in integrate, a tilted plane comes out biased."""
    no_shift = _plane_errors(refine=True, shift=0.0, monkeypatch=monkeypatch)
    assert max(abs(no_shift[(t, f)]) for t in (17.0, 35.0) for f in (0.0, 0.5)) > 0.08


def test_maps_conventions():
    """Points = camera centre + depth * pixel ray (world); normals unit and facing the camera."""
    from scipy.spatial.transform import Rotation

    rec = Reconstruction(_cfg(tracking_scale=0.5), INTR_M)
    P = np.eye(4)
    P[:3, :3] = Rotation.from_rotvec([0.1, -0.25, 0.05]).as_matrix()
    P[:3, 3] = (0.1, -0.05, 0.2)
    n = np.array([0.2, 0.1, 1.0]) / np.linalg.norm([0.2, 0.1, 1.0])
    f = _plane_frame(n, 0.8, INTR_M, pose=P)
    r = rec.process(f, pose=P)
    m = r.maps
    assert m.depth.shape == (240, 320) and m.points.shape == (240, 320, 3)
    assert m.depth.dtype == np.float32 and m.normals.dtype == np.float32 and m.valid.dtype == bool
    assert m.colors is not None and m.colors.shape == (240, 320, 3)
    v = m.valid & _interior(240, 320, 16)
    assert v.mean() > 0.6
    cam_pts = (m.points[v] - P[:3, 3]) @ P[:3, :3]  # world -> camera
    np.testing.assert_allclose(cam_pts[:, 2], m.depth[v], atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(m.normals[v], axis=1), 1.0, atol=1e-4)
    assert np.all(np.sum(m.normals[v] * (P[:3, 3] - m.points[v]), axis=1) > 0)
    # the plane: n.p_cam = 0.8; world normals = -R n (towards the camera)
    # Open3D's block-skipping march lands a few rays on the wrong voxel run (seen: 116 of 59648
    # pixels up to 4.4 voxels off in one of many runs, block-order dependent): bound the share
    err = np.abs(cam_pts @ n - 0.8)
    assert np.mean(err < VS * 0.25) > 0.995
    assert np.median(err) < VS * 0.05
    assert np.median(m.normals[v] @ (P[:3, :3] @ n)) < -0.99
    # fused colour is linear RGB in [0, 1]
    assert 0.1 < np.median(m.colors[v][:, 1]) < 0.4  # sRGB 128 -> linear 0.216


# -- tracking ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def room_seq():
    frames, room_from_world = sequence(BoxRoom(), arc_path(14), INTR_M, noise=0.001, seed=1)
    return frames, room_from_world


def _first_and_second_raycast(frame):
    rec = Reconstruction(_cfg(tracking_scale=0.5), INTR_M)
    first = rec.process(frame, pose=np.eye(4)).maps
    second = rec.raycaster.upsample(*rec.raycaster.raycast_low(np.eye(4)), np.eye(4))
    return first, second


def test_first_raycast_of_a_model_is_complete(room_seq, monkeypatch):
    """Open3D 0.20's ray_cast sizes its range-map fragment buffer only after a call that needed
    more; that call loses the fragments beyond it (Raycaster.reserve_fragments).
    The first raycast of a new model, the worst case (the buffer starts at 133 fragments), must
    see as much as a second raycast of the same model, pixel for pixel."""
    frame = room_seq[0][0]
    first, second = _first_and_second_raycast(frame)
    assert second.valid.mean() > 0.5
    assert np.array_equal(first.valid, second.valid)
    assert np.array_equal(first.depth, second.depth)
    # the defect is there without the reservation (so this test can fail): measured 25-30 % of
    # the pixels missing here, a different count from run to run
    monkeypatch.setattr(Raycaster, "reserve_fragments", lambda self, *a: None)
    first, second = _first_and_second_raycast(frame)
    assert first.valid.sum() < 0.9 * second.valid.sum()


@pytest.mark.slow
def test_range_fragment_buffer_is_sized_before_the_raycast(room_seq, capfd, tmp_path):
    """Raycaster.reserve_fragments makes a grid's first ray_cast a throwaway one
    whose view makes Open3D allocate a fragment buffer for range_fragment_bound's worst case
    of the whole grid, so that no real ray_cast overflows it (an overflowing call loses part of
    its range map, and the throwaway calls that overflowed it on purpose could hang:
    docs/NOTES.md). The growth path (a buffer that is too small) is checked as well.

    On the room's views and on close-ups (the camera moved to 0.12-0.37 m from what it looks
    at): the fragment count Open3D prints when a buffer is too small is within
    range_fragment_bound; with the reservation the real call prints no overflow and finds the
    same pixels as a second call; and the buffer the first call allocates is exactly
    range_buffer_capacity (48,133 here: capacity - 1 one-fragment blocks fit, capacity + 5 do
    not, and Open3D says it had `capacity`)."""
    import re

    import open3d as o3d
    import open3d.core as o3c

    frames = room_seq[0]
    rec = Reconstruction(_cfg(), INTR_M)
    for f in frames[:6]:
        rec.process(f, pose=f.world_from_camera)
    il = rec.intr_low
    path = str(tmp_path / "grid.npz")
    rec.volume.vbg.save(path)
    views = []
    for i, f in enumerate(frames[:6]):
        P = f.world_from_camera.copy()
        views.append(P)
        Q = P.copy()
        h, w = f.depth.shape
        d = float(np.median(f.depth[h // 2 - 4:h // 2 + 4, w // 2 - 4:w // 2 + 4]))
        Q[:3, 3] += P[:3, 2] * (d - 0.12 - 0.05 * i)  # 0.12-0.37 m short of what it looks at
        views.append(Q)
    assert raycast.range_buffer_capacity(16) == 133
    assert raycast.range_buffer_capacity(raycast.range_buffer_view(10**5)) >= 10**5
    counted = []

    def real(keys, extr):
        capfd.readouterr()
        d1 = rec.raycaster.ray_cast_blocks(keys, extr, il.width, il.height, ["depth"])["depth"].numpy()
        d2 = rec.raycaster.ray_cast_blocks(keys, extr, il.width, il.height, ["depth"])["depth"].numpy()
        said = capfd.readouterr().out
        assert "full range map" not in said, said[-300:]
        assert (d1 > 0).sum() > 0 and np.array_equal(d1 > 0, d2 > 0)

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Warning)
    try:
        for P in views:
            keys = rec.volume.frustum_keys(P)
            n = int(keys.shape[0])
            extr = o3c.Tensor(np.linalg.inv(P), o3c.float64)
            # a buffer of 133: a call that needs more says how many fragments it needed
            rec.volume.vbg = o3d.t.geometry.VoxelBlockGrid.load(path)
            rec.raycaster.one_block_ray_cast(16)  # its first call: a buffer of 133
            capfd.readouterr()
            rec.raycaster.ray_cast_blocks(keys, extr, il.width, il.height, ["depth"])
            need = re.search(r"allocated 133 fragments but needed (\d+)", capfd.readouterr().out)
            if need:  # (a close-up may need fewer)
                counted.append((n, int(need.group(1))))
                assert counted[-1][1] <= raycast.range_fragment_bound(n, il.width, il.height)
            # the reservation on a new grid: its first ray_cast sizes the buffer
            rec.volume.vbg = o3d.t.geometry.VoxelBlockGrid.load(path)
            rec.raycaster.reserve_fragments(n, il.width, il.height)
            cap = rec.raycaster.fragment_capacity
            assert cap > raycast.range_fragment_bound(rec.cfg.block_count, il.width, il.height)
            real(keys, extr)
            if P is views[0]:  # the buffer is as large as range_buffer_capacity says
                capfd.readouterr()
                rec.raycaster.one_block_ray_cast(16, cap - 1)
                assert "full range map" not in capfd.readouterr().out
                rec.raycaster.one_block_ray_cast(16, cap + 5)
                assert f"allocated {cap} fragments but needed {cap + 5}" in capfd.readouterr().out
            # the growth path: a grid whose buffer is 133
            rec.volume.vbg = o3d.t.geometry.VoxelBlockGrid.load(path)
            rec.raycaster.one_block_ray_cast(16)  # its first call: a buffer of 133
            rec.raycaster.fragment_grid, rec.raycaster.fragment_capacity = rec.volume.vbg, 133
            rec.raycaster.reserve_fragments(n, il.width, il.height)
            assert rec.raycaster.fragment_capacity > raycast.range_fragment_bound(n, il.width, il.height)
            real(keys, extr)
    finally:
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    assert len(counted) >= 6, counted


@pytest.mark.slow
def test_tracking_room_ate_below_1cm(room_seq):
    frames, _ = room_seq
    rec = Reconstruction(_cfg(tracking_scale=0.5), INTR_M)
    states, est = [], []
    for f in frames:
        r = rec.process(f)
        states.append(r.state)
        est.append(r.world_from_camera)
    assert states[0] == "initial" and all(s == "tracking" for s in states[1:]), states
    gt = np.array([f.world_from_camera for f in frames])
    res = ate(gt, np.array(est))
    assert res["rmse"] < ATE_TOL, res
    assert np.linalg.norm(est[-1][:3, 3] - gt[-1][:3, 3]) < ATE_TOL  # also without alignment


def test_given_poses_skip_odometry(room_seq):
    frames, _ = room_seq
    rec = Reconstruction(_cfg(tracking_scale=0.5), INTR_M)
    for i, f in enumerate(frames[:3]):
        r = rec.process(f, pose=f.world_from_camera)
        assert r.state == ("initial" if i == 0 else "tracking")
        np.testing.assert_array_equal(r.world_from_camera, f.world_from_camera)
    with pytest.raises(ValueError):
        rec.process(frames[3], pose=np.full((4, 4), 2.0))


def test_bad_frames_never_crash_and_are_not_used(room_seq, rng):
    frames, _ = room_seq
    rec = Reconstruction(_cfg(tracking_scale=0.5), INTR_M)
    rec.process(frames[0])
    rec.process(frames[1])
    good_pose = rec.pose.copy()
    blocks = rec.vbg.hashmap().size()
    f = frames[2]
    bad = [
        f.with_(depth=np.zeros_like(f.depth)),
        f.with_(depth=rng.uniform(0.0, 5.0, f.depth.shape).astype(np.float32)),
        f.with_(depth=np.where(rng.random(f.depth.shape) < 0.5, np.nan, 1.0).astype(np.float32)),
        f.with_(depth=np.full_like(f.depth, np.inf)),
    ]
    for b in bad:
        r = rec.process(b)
        assert r.state == "lost", r.info
        np.testing.assert_array_equal(r.world_from_camera, good_pose)
        assert rec.vbg.hashmap().size() == blocks  # not integrated
        assert np.all(np.isfinite(r.maps.depth))
    r = rec.process(f)
    assert r.state in ("recovered", "tracking")
    assert np.linalg.norm(r.world_from_camera[:3, 3] - f.world_from_camera[:3, 3]) < ATE_TOL
    # a bad first frame leaves the model empty and is not a crash
    rec2 = Reconstruction(_cfg(tracking_scale=0.5), INTR_M)
    r = rec2.process(bad[0])
    assert r.state == "initial" and not r.maps.valid.any()


def test_lost_then_relocalised_when_camera_returns(room_seq):
    frames, room_from_world = room_seq
    rec = Reconstruction(_cfg(tracking_scale=0.5), INTR_M)
    for f in frames[:4]:
        assert rec.process(f).state != "lost"
    # the camera turns away: looks at the side wall, far from the model seen so far
    room = BoxRoom()
    away = look_pose((0.0, 0.0, 0.0), target=(-3.0, 0.3, -0.5))
    d, c = room.render(away, INTR_M)
    r = rec.process(RGBDFrame(c, d, 1.0, INTR_M, 99))
    assert r.state == "lost", r.info
    assert "reason" in r.info
    # back near the last good view
    r = rec.process(frames[4])
    assert r.state == "recovered", r.info
    assert np.linalg.norm(r.world_from_camera[:3, 3] - frames[4].world_from_camera[:3, 3]) < ATE_TOL


# -- dynamic geometry -------------------------------------------------------------------------------
def _box_removed(cap: float, frames_after: int) -> float:
    """Static camera; a box face at 0.8 m in front of a wall at 1.0 m for 25 frames, then the box
    is taken away. Returns the raycast's median depth in the old box region after
    `frames_after` frames of the bare wall (0.8 = old box still there, 1.0 = change shown)."""
    rec = Reconstruction(_cfg(weight_cap=cap, block_count=1500), INTR_S)
    wall = _plane_frame(np.array([0, 0, 1.0]), 1.0)
    d = wall.depth.copy()
    d[40:80, 50:110] = 0.8
    boxed = wall.with_(depth=d)
    for _ in range(25):
        rec.process(boxed, pose=np.eye(4))
    for _ in range(frames_after):
        r = rec.process(wall, pose=np.eye(4))
    return float(np.median(r.maps.depth[45:75, 55:105]))


@pytest.mark.slow
def test_weight_cap_lets_a_removed_object_vanish_within_a_few_frames():
    assert abs(_box_removed(cap=5.0, frames_after=6) - 1.0) < 2 * VS
    # without a cap the old box surface still dominates after the same number of frames
    assert abs(_box_removed(cap=1000.0, frames_after=6) - 0.8) < 2 * VS


def test_weight_is_capped():
    rec = Reconstruction(_cfg(weight_cap=4.0), INTR_S)
    wall = _plane_frame(np.array([0, 0, 1.0]), 1.0)
    for _ in range(7):
        rec.process(wall, pose=np.eye(4))
    v = rec.tsdf_view()
    assert v.weight.max() == 4.0


# -- mesh, TSDF view, save/load -----------------------------------------------------------------------
def test_mesh_refresh_and_tsdf_view_on_known_plane():
    rec = Reconstruction(_cfg(mesh_every=3), INTR_S)
    n = np.array([0.3, 0.0, 1.0]) / np.linalg.norm([0.3, 0.0, 1.0])
    f = _plane_frame(n, 0.7)
    rec.process(f, pose=np.eye(4))
    m = rec.mesh()
    v0 = rec.mesh_version
    assert v0 == 1 and m.triangle.indices.shape[0] > 100
    verts = m.vertex.positions.numpy()
    assert np.abs(verts @ n - 0.7).mean() < 0.1 * VS
    # frames that fuse nothing leave the model, so the mesh, as it was
    for _ in range(4):
        r = rec.process(f, pose=np.eye(4), integrate=False)
    assert rec.mesh_version == v0 and r.ms["mesh"] == 0
    for i in range(3):
        r = rec.process(f, pose=np.eye(4))
        assert rec.mesh_version == v0 + (i == 2)  # after mesh_every fused frames
    assert r.ms["mesh"] > 0
    view = rec.tsdf_view()
    assert view.voxel_offset == 0.0 and view.block_resolution == rec.cfg.block_resolution
    # sampling on the plane gives ~0, one voxel in front gives ~ +voxel (projective, along z)
    u = np.random.default_rng(0).uniform(-0.1, 0.1, (200, 2))
    on = np.column_stack([u, (0.7 - u[:, 0] * n[0]) / n[2]])
    s, ok = view.sample(on)
    assert ok.mean() > 0.9
    assert np.abs(s[ok]).mean() < 0.1 * VS
    s2, ok2 = view.sample(on - n * VS)
    assert np.median(s2[ok2]) == pytest.approx(VS / n[2], rel=0.15)


@pytest.mark.slow
def test_save_load_roundtrip(tmp_path, room_seq):
    frames, _ = room_seq
    rec = Reconstruction(_cfg(tracking_scale=0.5), INTR_M)
    for f in frames[:3]:
        rec.process(f)
    rec.save(tmp_path / "rec")
    rec2 = Reconstruction.load(tmp_path / "rec", rec.cfg)
    np.testing.assert_array_equal(rec2.pose, rec.pose)
    a = rec.raycaster.raycast_low(rec.pose)[0]
    b = rec2.raycaster.raycast_low(rec2.pose)[0]
    # the reloaded hash map orders its blocks differently, and Open3D's raycast starts (and so its
    # hit before refinement) depend on that order: equal within a fraction of a millimetre, but
    # at a few silhouette pixels the ray stops at another surface (measured: 1-9 of 19,200 pixels
    # up to 2.8 cm apart in about one run in eight)
    np.testing.assert_array_equal(a > 0, b > 0)
    assert np.mean(np.abs(a - b) > 1e-3) < 1e-3
    assert np.mean(np.abs(a - b) > 1e-5) < 0.01
    r = rec2.process(frames[3])
    assert r.state == "tracking"
    assert np.linalg.norm(r.world_from_camera[:3, 3] - frames[3].world_from_camera[:3, 3]) < ATE_TOL
    with pytest.raises(ReconstructionError):
        Reconstruction.load(tmp_path / "rec", dataclasses.replace(rec.cfg, voxel_size=0.01))
    with pytest.raises(FrameError, match="not a saved reconstruction"):
        Reconstruction.load(tmp_path / "nothing", rec.cfg)


# -- configuration, memory --------------------------------------------------------------------------
def test_device_choice_is_explicit():
    import open3d.core as o3c

    if not o3c.cuda.is_available():
        with pytest.raises(ReconstructionError, match="CUDA"):
            Reconstruction(_cfg(device="CUDA:0"), INTR_S)
        assert default_device() == "CPU:0"
    else:  # pragma: no cover - only on CUDA builds
        assert default_device() == "CUDA:0"
    with pytest.raises(ConfigError, match="device"):
        Reconstruction(_cfg(device="TPU:0"), INTR_S)


def test_memory_is_bounded_by_block_count():
    rec = Reconstruction(_cfg(block_count=60), INTR_S)
    mb = rec.memory_bytes()
    f = _plane_frame(np.array([0, 0, 1.0]), 0.9)
    for _ in range(2):
        r = rec.process(f, pose=np.eye(4))
    assert rec.vbg.hashmap().size() <= 60
    assert rec.memory_bytes() == mb
    assert rec.blocks_full and r.info.get("blocks_full")
    big = Reconstruction(_cfg(block_count=120), INTR_S).memory_bytes()
    assert big > mb


def test_wrong_frame_size_is_an_error():
    rec = Reconstruction(_cfg(), INTR_S)
    with pytest.raises(Exception, match="160x120"):
        rec.process(_plane_frame(np.array([0, 0, 1.0]), 1.0, INTR_M))


# -- recordings and trajectory metrics ------------------------------------------------------------------
@pytest.mark.slow
def test_track_recording_writes_tum_and_mesh(tmp_path, room_seq):
    from core.io.recordings import RecordingWriter, open_recording, read_tum_trajectory

    frames, _ = room_seq
    with RecordingWriter(tmp_path / "rec", INTR_M, depth_scale=5000.0, sensor="synthetic") as w:
        for f in frames[:6]:
            w.write(f)
    src = open_recording(tmp_path / "rec")
    res = track_recording(src, _cfg(tracking_scale=0.5), tmp_path / "t.txt", tmp_path / "m.ply", progress=False)
    assert res["frames"] == 6 and res["states"].get("lost", 0) == 0
    # the arc moves less than 15 cm: one anchor, every tracked frame held to it
    assert res["anchors"] == 1 and res["anchored"] == 5, (res["anchors"], res["anchored"])
    assert set(res["ms"]) >= {"track", "integrate", "raycast", "mesh"}
    t, P = read_tum_trajectory(tmp_path / "t.txt")
    assert len(t) == 6
    gt = np.array([f.world_from_camera for f in frames[:6]])
    assert ate(gt, P)["rmse"] < ATE_TOL
    assert (tmp_path / "m.ply").stat().st_size > 1000
    res2 = track_recording(src, _cfg(tracking_scale=0.5), progress=False, count=3, use_recording_poses=True)
    np.testing.assert_allclose(res2["poses"], gt[:3], atol=1e-6)


def test_ate_rpe_against_evo(rng):
    """Our Umeyama-aligned ATE and RPE agree with the evo package."""
    from scipy.spatial.transform import Rotation

    n = 30
    gt = np.tile(np.eye(4), (n, 1, 1))
    gt[:, :3, 3] = np.cumsum(rng.normal(0, 0.01, (n, 3)), axis=0)
    gt[:, :3, :3] = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.02, (n, 3)), axis=0)).as_matrix()
    off = np.eye(4)
    off[:3, :3] = Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix()
    off[:3, 3] = (0.5, -0.1, 0.2)
    noise = np.tile(np.eye(4), (n, 1, 1))
    noise[:, :3, 3] = rng.normal(0, 0.003, (n, 3))
    est = np.einsum("ij,njk,nkl->nil", off, gt, noise)
    ours = ate(gt, est)
    T = umeyama(est[:, :3, 3], gt[:, :3, 3])
    assert ours["rmse"] < 0.01 and np.allclose(T, ours["align"])
    try:
        from evo.core import metrics, sync  # noqa: F401
        from evo.core.trajectory import PoseTrajectory3D
    except ImportError:  # pragma: no cover
        pytest.skip("evo not installed")
    ts = np.arange(n, dtype=float)
    tg = PoseTrajectory3D(poses_se3=list(gt), timestamps=ts)
    te = PoseTrajectory3D(poses_se3=list(est), timestamps=ts)
    te.align(tg, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((tg, te))
    assert ours["rmse"] == pytest.approx(ape.get_statistic(metrics.StatisticsType.rmse), rel=1e-6)
    tg2 = PoseTrajectory3D(poses_se3=list(gt), timestamps=ts)
    te2 = PoseTrajectory3D(poses_se3=list(est), timestamps=ts)
    r = metrics.RPE(metrics.PoseRelation.translation_part, 1, metrics.Unit.frames, all_pairs=False)
    r.process_data((tg2, te2))
    assert rpe(gt, est)["trans_rmse"] == pytest.approx(r.get_statistic(metrics.StatisticsType.rmse), rel=1e-6)


# -- shared fixtures: synthetic sequences and real data ---------------------------------------------
@pytest.mark.slow
def test_synth_dynamic_sequence_tracks_and_shows_the_new_box(synth_seq):
    """core.synth.sequences's `dynamic` sequence (a box drops onto the table mid-sequence): ATE < 1 cm and
    the model seen from the last pose agrees with the last depth frame (the box is in it)."""
    from core.io.recordings import open_recording

    src = open_recording(synth_seq("dynamic"))
    cfg = _cfg(tracking_scale=1.0, weight_cap=10.0)
    res = track_recording(src, cfg, progress=False)
    assert res["states"].get("lost", 0) == 0, res["states"]
    gt = np.array([src[i].world_from_camera for i in range(len(src))])
    assert ate(gt, res["poses"])["rmse"] < ATE_TOL
    rec = res["reconstruction"]
    last = src[len(src) - 1]
    r = rec.process(last, pose=last.world_from_camera)
    m = r.maps.valid & (last.depth > 0)
    diff = np.abs(r.maps.depth[m] - last.depth[m])
    assert m.mean() > 0.5 and np.percentile(diff, 90) < 3 * VS, np.percentile(diff, [50, 90, 99])


def test_redwood_sample_against_trajectory_log(shared_data):
    from core.io.recordings import open_recording

    src = open_recording(shared_data / "open3d_redwood_sample")
    res = track_recording(src, _cfg(tracking_scale=0.5), progress=False)
    gt = np.array([src[i].world_from_camera for i in range(len(src))])
    assert res["states"].get("lost", 0) == 0
    assert ate(gt, res["poses"])["rmse"] < ATE_TOL


def test_real_room_never_crashes(shared_data):
    """Real sensor data (holes, 65535, noise): every frame gets a state, nothing raises."""
    from core.io.recordings import open_recording

    src = open_recording(shared_data / "real_room_tum")
    res = track_recording(src, _cfg(tracking_scale=0.5), progress=False, count=6)
    assert res["frames"] == 6
    assert set(res["states"]) <= {"initial", "tracking", "lost", "recovered"}
    assert np.all(np.isfinite(res["poses"]))


@pytest.mark.slow
def test_floor_of_the_reconstruction(room_seq):
    """The fused room's floor (core.reconstruction.floor on the mesh) within 2 degrees and 1 cm of the truth."""
    frames, room_from_world = room_seq
    rec = Reconstruction(_cfg(tracking_scale=0.5), INTR_M)
    for f in frames[:3]:
        rec.process(f, pose=f.world_from_camera)
    fl = rec.floor()
    assert fl is not None
    world_from_room = np.linalg.inv(room_from_world)
    n_true = world_from_room[:3, :3] @ np.array([0.0, -1.0, 0.0])
    assert np.degrees(np.arccos(min(1.0, fl.normal @ n_true))) < 2.0
    p_floor = world_from_room[:3, :3] @ np.array([0.0, BoxRoom().floor_y(), 0.0]) + world_from_room[:3, 3]
    assert abs(fl.normal @ p_floor - fl.offset) < 0.01

