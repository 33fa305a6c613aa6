"""Synthetic sequences (core.synth.sequences): names, generation, determinism, ground-truth consistency,
sensor models, the fast transfer paths against their references."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core import synth as S
from core.directions import fibonacci_sphere
from core.frames import srgb_to_linear
from core.io.recordings import open_recording
from core.light import sh
from core.synth import render as SR
from core.synth import room as SS
from core.synth import sequences as SQ
from core.synth import truth as ST
from core.tolerances import TOL

DESIGN_NAMES = {
    "static",
    "light-move",
    "cam-move",
    "both-move",
    "dynamic",
    "handheld",
    "light-switch",
    "emitter",
}
TINY = dict(frames=4, size=(80, 60))


@pytest.fixture(scope="module")
def tiny(synth_seq):
    return lambda name, albedo="uniform": synth_seq(name, albedo, **TINY)


def test_names_match_design():
    assert set(S.SEQUENCES) == DESIGN_NAMES
    assert S.ALBEDOS == ("uniform", "varied")


@pytest.mark.parametrize("name", sorted(DESIGN_NAMES))
def test_every_sequence_generates(tiny, name):
    path = tiny(name, "varied" if name in ("cam-move", "dynamic") else "uniform")
    src = open_recording(path)
    assert src.format == "native" and len(src) == TINY["frames"]
    assert src.has_poses and src.has_light
    f0 = src[0]
    assert f0.color.shape == (60, 80, 3) and f0.color.dtype == np.uint8
    np.testing.assert_allclose(f0.world_from_camera, np.eye(4), atol=1e-9)
    assert f0.light.shape == (16, 3) and np.all(np.isfinite(f0.light))
    valid = f0.depth > 0
    assert valid.mean() > 0.8, "most pixels have a depth"
    assert 0.4 <= np.median(f0.depth[valid]) <= 3.0
    meta = json.loads((path / "meta.json").read_text())
    assert meta["synth"]["name"] == name and meta["synth"]["version"] == S.VERSION
    stats = json.loads((path / "synth.json").read_text())
    assert stats["ms_per_frame"] > 0 and stats["bytes"] > 0


def test_first_pose_identity_and_frame_convention():
    for name in S.SEQUENCES:
        np.testing.assert_array_equal(S.camera_pose(name, 0), np.eye(4))
    # the first camera looks down at the floor: the floor is below (+y) and in front (+z)
    n, d = S.floor_plane()
    assert n[1] < -0.5 and n[2] < 0  # normal points up = towards -y (and back towards the camera)
    assert d == pytest.approx(1.4, abs=1e-9)  # camera 1.4 m above the floor
    m = S.scene_geometry("static")
    floor = np.isin(m.tri_part, [SS.PART_ID["floor_a"], SS.PART_ID["floor_b"]])
    pts = m.vertices[np.unique(m.triangles[floor])].astype(np.float64)
    assert np.abs(pts @ n + d).max() < 1e-5


def test_deterministic_from_seed(tmp_path):
    kw = dict(albedo="uniform", frames=2, size=(48, 36), progress=False)
    a = S.generate("handheld", tmp_path / "a", seed=3, **kw)
    b = S.generate("handheld", tmp_path / "b", seed=3, **kw)
    c = S.generate("handheld", tmp_path / "c", seed=4, **kw)
    for sub in ("color/000001.png", "depth/000001.png", "groundtruth.txt", "light.json"):
        assert (a / sub).read_bytes() == (b / sub).read_bytes(), sub
    assert (a / "color/000001.png").read_bytes() != (c / "color/000001.png").read_bytes()
    assert not np.allclose(S.camera_pose("handheld", 10, 0), S.camera_pose("handheld", 10, 1))
    np.testing.assert_array_equal(
        S.camera_pose("cam-move", 10, 0), S.camera_pose("cam-move", 10, 1)
    )


def test_bad_input_raises(tmp_path):
    with pytest.raises(ValueError, match="unknown synthetic sequence"):
        S.generate("nope", tmp_path / "x")
    with pytest.raises(ValueError, match="albedo"):
        S.ensure_sequence("static", albedo="shiny")
    with pytest.raises(ValueError, match="frames"):
        S.ensure_sequence("static", frames=0)
    with pytest.raises(ValueError, match="size"):
        S.ensure_sequence("static", size=(0, 10))


def _read_truth(path, index):
    src = open_recording(path)
    f = src[index]
    return f, f.world_from_camera, f.light, src.intrinsics


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, albedo, index",
    [("both-move", "varied", 17), ("dynamic", "uniform", 29)],
)
def test_stored_image_matches_brute_force_render(synth_seq, name, albedo, index):
    """Re-render one frame's shading from the STORED pose and light with the slow reference (per
    pixel, a different ray set of 1024 directions, no interpolation) and compare."""
    path = synth_seq(name, albedo)
    f, pose, light, intr = _read_truth(path, index)
    frames = len(open_recording(path))
    mesh = S.scene_geometry(name, index, frames)
    ref, hit = SR.reference_shading(mesh, SS.albedo_table(albedo), light, intr, pose, n_rays=1024)
    err = (srgb_to_linear(f.color) - ref)[hit]
    assert hit.mean() > 0.95
    assert abs(err.mean()) < TOL.synth_shading_bias
    assert np.median(np.abs(err)) < TOL.synth_shading_median
    assert (
        np.abs(err).max(axis=1) > TOL.synth_shading_outlier
    ).mean() < TOL.synth_shading_outlier_frac
    # the image is lit by the light, not saturated: brightest pixels below 1, scene not dark
    assert np.percentile(ref[hit], 99.9) < 0.95 and ref[hit].mean() > 0.1


def test_depth_noise_grows_with_depth(synth_seq):
    """Static camera: two frames differ only by sensor noise; std(d1 - d0)/sqrt(2) per depth bin
    must follow the model (noise + quantisation, within a factor of 2) and grow with depth."""
    path = synth_seq("static")
    src = open_recording(path)
    d0, d1 = src[0].depth, src[1].depth
    both = (d0 > 0) & (d1 > 0)
    model = SR.KinectDepthModel()
    stds = []
    for lo, hi in ((1.0, 1.6), (2.2, 3.0)):
        sel = both & (d0 > lo) & (d0 < hi)
        assert sel.sum() > 500
        z = d0[sel]
        meas = np.std(d1[sel] - d0[sel]) / np.sqrt(2)
        step = z**2 / (model.subpixel * model.focal_px * model.baseline)
        pred = np.sqrt(np.mean(model.sigma(z, np.ones_like(z)) ** 2 + step**2 / 12))
        assert pred / 2 < meas < pred * 2, (lo, hi, meas, pred)
        stds.append(meas)
    assert stds[1] > 2 * stds[0]


def test_depth_holes_grazing_and_range(rng):
    model = SR.KinectDepthModel()
    z = np.array([[1.0, 1.0, 4.5, 0.2, 2.0]], np.float32)
    cos = np.array([[1.0, 0.1, 1.0, 1.0, 0.5]], np.float32)
    out = model.apply(z, cos, rng)
    assert out[0, 0] > 0 and out[0, 4] > 0
    assert out[0, 1] == 0 and out[0, 2] == 0 and out[0, 3] == 0
    assert out.dtype == np.float32


def test_light_switch_goes_off_and_on(tiny):
    src = open_recording(tiny("light-switch"))
    dc = np.array([src[i].light[0].sum() for i in range(len(src))])
    means = np.array([srgb_to_linear(src[i].color).mean() for i in range(len(src))])
    off = dc < 0.5 * dc[0]
    assert not off[0] and off.any() and not off[-1]
    assert means[off].max() < 0.6 * means[~off].min()
    assert dc[off].min() > 0, "the dim sky stays on"


def test_dynamic_object_appears(tiny):
    path = tiny("dynamic", "varied")
    src = open_recording(path)
    n = len(src)
    counts = []
    for i in (0, n - 1):
        f = src[i]
        m = S.scene_geometry("dynamic", i, n)
        p = SR.primary([SR.make_scene(m)], src.intrinsics, f.world_from_camera)
        box = (p.layer >= 0) & (m.tri_part[p.prim] == SS.PART_ID["dropped_box"])
        counts.append(box.mean())
        if box.any():  # the stored depth sees the box
            zb = p.depth[box]
            zs = f.depth.ravel()[box]
            ok = zs > 0
            assert np.median(np.abs(zs[ok] - zb[ok])) < 0.03
    assert counts[0] == 0 and counts[1] > 0.005  # the 16 cm box: ~0.9 % of the view


def test_light_is_rgb_scaled_and_circles():
    n, _ = S.floor_plane()
    ang, az = [], []
    for i in range(0, 300, 30):
        l = S.light_sh("light-move", i, 300, "varied")
        d = sh.dominant_direction(l)
        ang.append(np.degrees(np.arccos(d @ n)))
        az.append(d - (d @ n) * n)
    assert np.ptp(ang) < 2.0, "the light circles at a constant elevation"
    assert np.linalg.norm(az[0] - az[5]) > 0.3, "and its azimuth changes"
    l = S.light_sh("static", 0, 300, "varied")
    assert l[0, 0] > l[0, 1] > l[0, 2], "warm light: red > green > blue"
    for alb in S.ALBEDOS:
        l = S.light_sh("static", 0, 300, alb)
        peak = SS.albedo_table(alb).max() * (sh.unoccluded_transfer(n[None]) @ l).max()
        assert 0.5 < peak <= SQ.BRIGHTEST + 1e-6


def test_transfer_unoccluded_matches_closed_form():
    """Fast transfer of a point with nothing around it vs T_lm = (A_l / pi) Y_lm(n)."""
    far = SS.box((100, 100, 100), (0.1, 0.1, 0.1), 0.0, 0.1, "box_red")
    scene = SR.make_scene(far)
    dirs = SR.fibonacci_sphere(SR.K_TRANSFER)
    nrm = SR.fibonacci_sphere(20)
    T, bits = SR.transfer([scene], np.zeros((20, 3), np.float32), nrm, dirs)
    ref = sh.unoccluded_transfer(nrm.astype(np.float64))
    rel = np.linalg.norm(T - ref, axis=1) / np.linalg.norm(ref, axis=1)
    assert rel.max() < 0.01  # 1024 Fibonacci directions: measured 0.3 %
    assert np.unpackbits(bits, axis=1).sum(1).min() > 400  # about half the sphere visible


def test_moving_object_correction_equals_full_retrace(rng):
    """blocked_delta (re-trace only rays that can meet the object) == full re-trace of the static
    vertices against static + object, on a random subset near and far from the object."""
    st = ST._static_state()
    obj = ST._dynamic_mesh(29, 30)
    osc = SR.make_scene(obj)
    c = obj.vertices.mean(axis=0)
    r = float(np.linalg.norm(obj.vertices - c, axis=1).max()) + 1e-3
    near = np.nonzero(np.linalg.norm(st.mesh.vertices - c, axis=1) < 0.4)[0]
    idx = np.concatenate([rng.choice(near, 300, replace=False), rng.choice(len(st.T), 300)])
    P, N = st.mesh.vertices[idx], st.mesh.normals[idx]
    delta = SR.blocked_delta(osc, c, r, P, N, st.bits[idx], st.dirs, st.clusters)
    full, _ = SR.transfer([st.scene, osc], P, N, st.dirs)
    np.testing.assert_allclose(st.T[idx] + delta, full, atol=1e-5)
    assert np.abs(delta).max() > 0.05, "the object does shadow its neighbourhood"


@pytest.mark.parametrize("name", ["cam-move", "handheld", "dynamic", "both-move"])
def test_camera_paths_trackable_and_in_range(name):
    poses = np.array([S.camera_pose(name, i) for i in range(300)])
    step_t = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    rel = np.einsum("nij,nik->njk", poses[:-1, :3, :3], poses[1:, :3, :3])
    step_r = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert step_t.max() < 0.03 and step_r.max() < 3.0  # per frame at 30 fps
    assert step_t.sum() > 0.2, "the camera does move"
    st = ST._static_state()
    intr = S.intrinsics_for((40, 30))
    for i in range(0, 300, 50):
        p = SR.primary([st.scene], intr, poses[i])
        assert (p.layer >= 0).mean() > 0.99
        assert 0.5 < np.median(p.depth[p.layer >= 0]) < 3.0


def test_scene_meshes_open3d():
    t = S.scene_meshes("dynamic", frame=29, frames=30, albedo="varied")
    assert t.vertex.positions.shape[1] == 3 and "normals" in t.vertex
    assert t.triangle.albedo.shape == (t.triangle.indices.shape[0], 3)
    parts = t.triangle.part.numpy()
    assert (parts == SS.PART_ID["dropped_box"]).any()


def _room_quad_scene(*quads):
    """RaycastingScene of quads given in the room frame (origin, u, v)."""
    R, t = SS.WORLD_FROM_ROOM[:3, :3], SS.WORLD_FROM_ROOM[:3, 3]
    world = []
    for q in quads:
        o, u, v = (np.asarray(a, np.float64) for a in q)
        world.append(SS.quad(R @ o + t, R @ u, R @ v, 0.5, "floor_a"))
    return SR.make_scene(SS.Mesh.concat(world))


def test_probe_light_free_under_a_roof_and_in_the_room():
    probe = (0.0, 0.0, 1.0)
    # a small quad far below the floor blocks only directions where the light is zero
    below = _room_quad_scene(((-0.1, -0.1, -5.0), (0.2, 0, 0), (0, 0.2, 0)))
    free = S.probe_light_sh("light-switch", 40, "uniform", probe, below, n_dirs=40000)
    for f in (0, 20):  # area light on, then off (sky only)
        truth = S.light_sh("light-switch", f, 40, "uniform")
        assert np.abs(free[f] - truth).max() <= 0.02 * np.abs(truth).max()
    # a large roof 0.5 m above the probe (normal down): nothing from above reaches the probe
    roof = _room_quad_scene(((-50, -50, 1.5), (0, 100, 0), (100, 0, 0)))
    shut = S.probe_light_sh("light-switch", 40, "uniform", probe, roof, n_dirs=40000)
    up = S.floor_plane()[0]
    e_free, e_shut = sh.unoccluded_transfer(up[None])[0] @ np.stack([free[0], shut[0]])
    assert e_free @ sh.LUMINANCE > 0 and abs(e_shut @ sh.LUMINANCE) < 0.02 * (e_free @ sh.LUMINANCE)
    # above the table in the room: the walls cut the low sky, not the area light; measured
    # 0.975 of the upward irradiance with the area light on, 0.858 with the sky alone
    room = S.probe_light_sh("light-switch", 40, "uniform")
    dist = np.stack([S.light_sh("light-switch", f, 40, "uniform") for f in range(40)])
    ratio = (room @ sh.LUMINANCE @ sh.unoccluded_transfer(up[None])[0]) / (
        dist @ sh.LUMINANCE @ sh.unoccluded_transfer(up[None])[0])
    on, off = ratio[[0, 39]], ratio[[15, 20]]
    assert np.all((on > 0.95) & (on < 0.99)) and np.all((off > 0.83) & (off < 0.88))


def test_surface_truth_is_the_room_seen_from_the_pose():
    """surface_truth: unit normals facing the camera wherever the room is seen, the upward
    faces (most of them the floor) on flat levels above the floor plane, and points whose
    camera depth is the renderer's (the noiseless depth the recorded one is made from)."""
    intr = S.intrinsics_for((80, 60))
    pose = S.camera_pose("static", 0)
    pts, n, hit = S.surface_truth(intr, pose)
    assert hit.mean() > 0.95 and pts.shape == n.shape == (60, 80, 3)
    np.testing.assert_allclose(np.linalg.norm(n[hit], axis=1), 1.0, atol=1e-5)
    assert not n[~hit].any() and not pts[~hit].any()
    view = pts - pose[:3, 3]
    assert ((n * view).sum(-1)[hit] < 0).mean() > 0.99
    n_floor, d_floor = S.floor_plane()
    floor = hit & (n @ n_floor > 0.9999)
    assert floor.mean() > 0.2
    height = pts[floor] @ n_floor + d_floor  # the floor (0) and the upward faces above it
    assert np.isclose(height, 0.0, atol=1e-4).mean() > 0.5
    assert len(np.unique(np.round(height, 3))) <= 6  # a few flat levels, nothing in between
    p = SR.primary([ST._static_state().scene], intr, pose)
    z_cam = (pts.reshape(-1, 3) - pose[:3, 3]) @ pose[:3, 2]  # camera z = depth
    ok = hit.ravel()
    np.testing.assert_allclose(z_cam[ok], p.depth[ok] * (SR.camera_rays(intr, pose)[ok, 3:] @ pose[:3, 2]),
                               rtol=1e-5, atol=1e-5)


def test_emitter_sequence_shows_its_lamp_where_its_light_is(tiny):
    """`emitter`: the lamp's pixels clip to white and have depth, it hangs where the true light
    comes from (seen from the table), and the lit tops clip too (saturated surfaces)."""
    path = tiny("emitter")
    src = open_recording(path)
    f = src[0]
    lamp = S.lamp_centre_world()
    p = lamp  # first pose: world = camera
    u = src.intrinsics.fx * p[0] / p[2] + src.intrinsics.cx
    v = src.intrinsics.fy * p[1] / p[2] + src.intrinsics.cy
    assert 0 <= u < 80 and 0 <= v < 60
    c = f.color[int(v), int(u)]
    assert np.all(c == 255)
    assert f.depth[int(v), int(u)] == pytest.approx(p[2] - SS.LAMP_RADIUS, abs=0.05)
    top = SS.WORLD_FROM_ROOM @ np.array([*SS.TABLE_CENTRE, SS.TABLE_TOP_Z[1], 1.0])
    d = (lamp - top[:3]) / np.linalg.norm(lamp - top[:3])
    assert sh.dominant_direction(f.light) @ d > 0.97
    # the brightest diffuse surface is above the clipping level
    n = fibonacci_sphere(2000).astype(np.float64)
    peak = SS.albedo_table("uniform").max() * (sh.unoccluded_transfer(n) @ f.light).max()
    assert peak > 1.0
    assert S.has_lamp("emitter") and not S.has_lamp("static")
