"""core.transfer.sampler: the radiance-transfer sampler end to end on small synthetic scenes.

Properties: a box corner against a 4096-direction brute force; RM equals brute force; static camera
+ static scene: the interleaved caches equal full sampling; moving camera: fused visibility matches
a fresh full trace except at disocclusions; world flags give the closed form; an inserted object
invalidates cache entries and world flags from the frame after the change is seen; bad input."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from core.config import VisibilityConfig, get_method
from core.directions import fibonacci_sphere
from core.light import sh
from core.transfer.sampler import (
    RadianceTransferSampler,
    TransferResult,
    VirtualBuffers,
    brute_force_transfer,
)
from core.transfer.visibility import VisibilityTester
from tests.core.transfer.test_visibility import (
    make_intr,
    make_maps,
    make_pose,
    make_real_mesh,
    make_virtual,
)

VOXEL = 0.0075
VIS = VisibilityConfig()
#: 81-direction quadrature vs 4096 directions for floor points 1-8 cm from a box wall / corner:
#: hard visibility edges make the 81-ray sum coarse (measured worst 8.3 %, mean 4.2 %).
CORNER_WORST_REL = 0.10
CORNER_MEAN_REL = 0.06
#: float32 summation order (per direction vs matrix product) on |T| ~ 1.
SUM_ORDER_ATOL = 2e-5
#: moving camera: share of samples whose fused T_full differs from a fresh full trace by more
#: than MOVE_REL (nearest-entry reprojection at grid spacing 4, disocclusions).
MOVE_REL = 0.05
MOVE_BAD_FRACTION = 0.10


def _inputs(pose, w=80, h=60, extra=(), virtual=True):
    intr = make_intr(w, h)
    mesh = make_real_mesh(extra)
    maps = make_maps(mesh, intr, pose)
    vms = [make_virtual()] if virtual else []
    vb = VirtualBuffers.from_meshes(vms, intr, pose, maps.depth)
    return intr, mesh, maps, vb, vms


def _reference(res: TransferResult, mesh, vms):
    t = VisibilityTester(VIS)
    t.set_real_mesh(mesh, 0)
    t.set_virtual_meshes(vms)
    return brute_force_transfer(res.points, res.normals, t, fibonacci_sphere(81), 0.10, VOXEL, VIS)


def _rel(a, b):
    return np.linalg.norm(a - b, axis=1) / np.maximum(np.linalg.norm(b, axis=1), 1e-6)


def test_box_corner_against_4096_directions():
    t = VisibilityTester(VIS)
    t.set_real_mesh(make_real_mesh(), 0)
    d = np.array([0.01, 0.02, 0.04, 0.06, 0.08], np.float32)
    side = np.c_[-0.15 + d, np.full(5, 0.6), np.full(5, 1.8)]
    corner = np.c_[-0.15 + d, np.full(5, 0.6), 1.65 - d]
    p = np.concatenate([side, corner]).astype(np.float32)
    n = np.tile([0.0, -1.0, 0.0], (10, 1)).astype(np.float32)
    a, _ = brute_force_transfer(p, n, t, fibonacci_sphere(81), 0.10, VOXEL, VIS)
    b, _ = brute_force_transfer(p, n, t, fibonacci_sphere(4096), 0.10, VOXEL, VIS)
    r = _rel(a, b)
    assert r.max() <= CORNER_WORST_REL and r.mean() <= CORNER_MEAN_REL, r
    # occlusion really matters there: far from the closed form
    assert _rel(b, sh.unoccluded_transfer(n)).mean() > 0.2


def test_rm_equals_brute_force():
    pose = make_pose()
    intr, mesh, maps, vb, vms = _inputs(pose)
    smp = RadianceTransferSampler("RM", VIS, VOXEL)
    res = smp.process(0, intr, pose, maps, vb, mesh, vms, real_mesh_version=0)
    assert len(res.pixels) == int((maps.valid | vb.mask).sum())
    Tr, Tf = _reference(res, mesh, vms)
    assert np.allclose(res.T_real, Tr, atol=SUM_ORDER_ATOL)
    assert np.allclose(res.T_full, Tf, atol=SUM_ORDER_ATOL)
    assert res.is_virtual.any() and not np.allclose(res.T_real, res.T_full)
    # grid maps at spacing 1 are the image
    assert res.grid_shape == (60, 80) and res.grid_valid.sum() == len(res.pixels)


def test_static_camera_interleaved_equals_full_sampling():
    pose = make_pose()
    intr, mesh, maps, vb, vms = _inputs(pose)
    m = dataclasses.replace(get_method("ART4"), world_cache=False)
    full = dataclasses.replace(m, interleave=1, name="ART4-full")
    smp = RadianceTransferSampler(m, VIS, VOXEL)
    ref = RadianceTransferSampler(full, VIS, VOXEL).process(0, intr, pose, maps, vb, mesh, vms, real_mesh_version=0)
    rays = []
    for f in range(2 * m.interleave):
        res = smp.process(f, intr, pose, maps, vb, mesh, vms, real_mesh_version=0)
        rays.append(res.rays_traced)
        assert np.array_equal(res.pixels, ref.pixels)
        if f >= m.interleave - 1:
            assert np.array_equal(res.T_real, ref.T_real)
            assert np.array_equal(res.T_full, ref.T_full)
    # after the caches are filled each frame traces about one subset
    assert rays[-1] < 0.4 * ref.rays_traced
    assert len(res.dense_pixels) > 0


def test_moving_camera_fusion_matches_fresh_trace():
    m = dataclasses.replace(get_method("ART4"), world_cache=False)
    smp = RadianceTransferSampler(m, VIS, VOXEL)
    bad = []
    for f in range(8):
        pose = make_pose(eye=(0.01 * f, -0.005 * f, 0.0), target=(0.0, 0.5, 1.7))
        intr, mesh, maps, vb, vms = _inputs(pose)
        res = smp.process(f, intr, pose, maps, vb, mesh, vms, real_mesh_version=0)
        if f >= m.interleave:
            Tr, Tf = _reference(res, mesh, vms)
            bad.append((_rel(res.T_full, Tf) > MOVE_REL).mean())
    assert max(bad) <= MOVE_BAD_FRACTION, bad


def test_world_cache_closed_form_and_never_for_virtual():
    pose = make_pose()
    intr, mesh, maps, vb, vms = _inputs(pose)
    smp = RadianceTransferSampler("ART4", VIS, VOXEL)
    for f in range(6):
        res = smp.process(f, intr, pose, maps, vb, mesh, vms, real_mesh_version=0)
    assert res.stats["world_flagged"] > 0.3 * len(res.pixels)
    flagged = smp.world.lookup(res.points) & ~res.is_virtual
    closed = sh.unoccluded_transfer(res.normals[flagged])
    assert np.allclose(res.T_real[flagged], closed, atol=1e-6)
    # flagged points really are (almost) unoccluded by the real scene
    Tr, Tf = _reference(res, mesh, vms)
    assert np.median(_rel(res.T_real[flagged], Tr[flagged])) < 0.03
    # T_full keeps the virtual occlusion even for flagged points (floor next to the virtual box)
    near = flagged & smp.tester.near_virtual(res.points, 0.05)
    assert near.any()
    assert np.allclose(res.T_full[near], res.T_real[near] - (Tr[near] - Tf[near]), atol=1e-4)
    # virtual samples never take the closed form (they are always traced)
    assert (_rel(res.T_real[res.is_virtual], sh.unoccluded_transfer(res.normals[res.is_virtual])) > 1e-3).all()


def test_inserted_object_invalidates_from_the_next_frame():
    pose = make_pose()
    smp = RadianceTransferSampler("ART4", VIS, VOXEL)
    intr, mesh0, maps0, vb0, vms = _inputs(pose, 160, 120)
    for f in range(6):
        smp.process(f, intr, pose, maps0, vb0, mesh0, vms, real_mesh_version=0)
    new_box = ((0.1, 0.1, 0.1), (-0.05, 0.55, 1.35))
    intr, mesh1, maps1, vb1, vms = _inputs(pose, 160, 120, extra=[new_box])
    seen = smp.process(6, intr, pose, maps1, vb1, mesh1, vms, real_mesh_version=1)
    assert "cache_invalidated" not in seen.stats and seen.stats["changed_points"] > 0

    def near_box(p):
        lo = np.asarray(new_box[1]) - 0.05
        hi = np.asarray(new_box[1]) + 0.05
        return np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0), axis=1) < 0.09

    # the frame that saw the change still used the old flags near the box (effective next frame)
    assert smp.world.lookup(seen.points[near_box(seen.points) & ~seen.is_virtual]).any()
    nxt = smp.process(7, intr, pose, maps1, vb1, mesh1, vms, real_mesh_version=1)
    assert nxt.stats["cache_invalidated"] > 0 and nxt.stats["world_cleared"] > 0
    # near the new box every sample now matches a fresh trace of the new scene
    Tr, Tf = _reference(nxt, mesh1, vms)
    near = near_box(nxt.points)
    assert near.sum() > 10
    assert np.allclose(nxt.T_real[near], Tr[near], atol=SUM_ORDER_ATOL)
    assert np.allclose(nxt.T_full[near], Tf[near], atol=SUM_ORDER_ATOL)


def test_moved_virtual_object_invalidates_nearby_entries():
    pose = make_pose()
    m = dataclasses.replace(get_method("ART4"), world_cache=False)
    smp = RadianceTransferSampler(m, VIS, VOXEL)
    intr, mesh, maps, vb, vms = _inputs(pose)
    for f in range(4):
        smp.process(f, intr, pose, maps, vb, mesh, vms, real_mesh_version=0)
    vm = make_virtual()
    vm.world_from_object[:3, 3] = (0.05, 0.0, 0.0)
    vb2 = VirtualBuffers.from_meshes([vm], intr, pose, maps.depth)
    res = smp.process(4, intr, pose, maps, vb2, mesh, [vm], real_mesh_version=0)
    Tr, Tf = _reference(res, mesh, [vm])
    assert np.allclose(res.T_full, Tf, atol=SUM_ORDER_ATOL)


@pytest.mark.parametrize("name", ["RM", "REG8", "ART4"])
def test_bad_input_defined_and_silent(name):
    pose = make_pose()
    intr, mesh, maps, vb, vms = _inputs(pose, 40, 30)
    smp = RadianceTransferSampler(name, VIS, VOXEL)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # NaN points and zero normals drop out
        maps.points[:5] = np.nan
        maps.normals[5:10] = 0.0
        res = smp.process(0, intr, pose, maps, vb, mesh, vms, real_mesh_version=0)
        assert np.isfinite(res.T_real).all() and np.isfinite(res.T_full).all()
        assert (res.pixels[:, 1] >= 10).all()
        # nothing valid: empty sample set
        empty = type(maps)(depth=np.zeros_like(maps.depth), points=np.zeros_like(maps.points),
                           normals=np.zeros_like(maps.normals), valid=np.zeros_like(maps.valid), colors=None)
        res = smp.process(1, intr, pose, empty, None, mesh, vms, real_mesh_version=0)
        assert res.T_real.shape == (0, 16) and res.dense_T_full.shape == (0, 16)
        assert not res.grid_valid.any() and res.rays_traced == 0
        # no mesh yet, no virtual objects: nothing blocks -> discrete unoccluded transfer
        smp2 = RadianceTransferSampler(name, VIS, VOXEL)
        intr, mesh, maps, _, _ = _inputs(pose, 40, 30, virtual=False)
        res = smp2.process(0, intr, pose, maps, None, None, [])
        assert res.rays_traced == 0
        assert np.allclose(res.T_real, res.T_full)
        assert np.median(_rel(res.T_real, sh.unoccluded_transfer(res.normals))) < 0.02


def test_result_shapes_and_tsdf_backend():
    from tests.core.transfer.test_visibility import FLOOR, REAL_BOX, make_tmesh, make_tsdf

    pose = make_pose()
    intr = make_intr(40, 30)
    mesh = make_tmesh([FLOOR, REAL_BOX])
    maps = make_maps(mesh, intr, pose)
    view = make_tsdf([FLOOR, REAL_BOX], lo=(-0.7, 0.2, 0.9), hi=(0.7, 0.8, 2.3))
    vis = VisibilityConfig(backend="tsdf")
    a = RadianceTransferSampler("REG4", vis, VOXEL).process(0, intr, pose, maps, None, mesh, [], tsdf=view)
    b = RadianceTransferSampler("REG4", VIS, VOXEL).process(0, intr, pose, maps, None, mesh, [])
    assert a.T_real.dtype == np.float32 and a.T_real.shape == (len(a.pixels), 16)
    assert a.grid_T_full.shape == (*a.grid_shape, 16) and a.grid_shape == (8, 10)
    assert np.median(_rel(a.T_real, b.T_real)) < 0.01
    for k in ("selection", "fusion", "trace", "projection", "total"):
        assert k in a.ms
