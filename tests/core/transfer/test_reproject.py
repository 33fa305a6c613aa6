"""The sampler's reuse of its last result at a new pose (the two-rate loop's fast path) against
the reference: the sampler run fully at that pose."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from core.config import VisibilityConfig, get_method
from core.transfer.reproject import nearest_transfer
from core.transfer.sampler import RadianceTransferSampler
from tests.core.transfer.test_sampler import VOXEL, _inputs, _reference, _rel
from tests.core.transfer.test_visibility import make_pose

VIS = VisibilityConfig()
#: a camera step of 2 cm / about 1 degree (a frame or two of hand motion at 30 fps): the share of
#: reused samples whose T_full is more than REL off the brute-force reference at their own point
#: (the nearest previous sample is up to a grid spacing away; hard shadow edges move with it)
REL = 0.05
BAD_FRACTION = 0.10
#: the share of this pose's samples the previous pose did not see (disocclusions, image border)
UNKNOWN_FRACTION = 0.10


def _pose(f):
    return make_pose(eye=(0.02 * f, -0.01 * f, 0.0), target=(0.0, 0.5, 1.7))


def test_reuse_agrees_with_the_sampler_at_the_new_pose():
    m = dataclasses.replace(get_method("ART4"), world_cache=False, interleave=1)
    smp = RadianceTransferSampler(m, VIS, VOXEL)
    intr, mesh, maps, vb, vms = _inputs(_pose(0))
    prev = smp.process(0, intr, _pose(0), maps, vb, mesh, vms, real_mesh_version=0)
    intr, mesh, maps, vb, vms = _inputs(_pose(1))
    fresh = RadianceTransferSampler(m, VIS, VOXEL).process(1, intr, _pose(1), maps, vb, mesh, vms,
                                                           real_mesh_version=0)
    got = smp.reuse(intr, _pose(1), maps, vb, prev)
    assert got.rays_traced == 0 and set(got.ms) == {"selection", "reuse", "total"}
    # the same samples as the sampler selects at this pose, less the unknown ones
    assert got.stats["reused"] + got.stats["unknown"] == len(fresh.pixels)
    assert got.stats["unknown"] <= UNKNOWN_FRACTION * len(fresh.pixels)
    assert got.is_virtual.any() and (~got.is_virtual).any()
    Tr, Tf = _reference(got, mesh, vms)
    bad_full = (_rel(got.T_full, Tf) > REL).mean()
    bad_real = (_rel(got.T_real, Tr) > REL).mean()
    assert bad_full <= BAD_FRACTION and bad_real <= BAD_FRACTION, (bad_full, bad_real)
    # and it really is the previous frame's transfer, carried: a reused row equals one of prev's
    rows = {r.tobytes() for r in prev.T_full}
    assert all(r.tobytes() in rows for r in got.T_full[:50])
    # grid and dense sets point at known samples only
    assert got.grid_valid.sum() <= fresh.grid_valid.sum()
    assert len(got.dense_pixels) <= len(fresh.dense_pixels)


def test_reuse_at_the_same_pose_is_the_previous_result():
    m = dataclasses.replace(get_method("ART4"), world_cache=False, interleave=1)
    smp = RadianceTransferSampler(m, VIS, VOXEL)
    intr, mesh, maps, vb, vms = _inputs(_pose(0))
    prev = smp.process(0, intr, _pose(0), maps, vb, mesh, vms, real_mesh_version=0)
    got = smp.reuse(intr, _pose(0), maps, vb, prev)
    assert got.stats["unknown"] == 0
    assert np.array_equal(got.pixels, prev.pixels)
    assert np.array_equal(got.T_real, prev.T_real) and np.array_equal(got.T_full, prev.T_full)
    assert np.array_equal(got.grid_valid, prev.grid_valid)
    assert np.array_equal(got.dense_pixels, prev.dense_pixels)


def test_nearest_transfer_keeps_kinds_and_normals_apart():
    class Prev:
        points = np.array([[0, 0, 0], [0.001, 0, 0], [0.002, 0, 0]], np.float32)
        normals = np.array([[0, 1, 0], [0, 1, 0], [1, 0, 0]], np.float32)
        is_virtual = np.array([False, True, False])
        T_real = np.arange(3 * 16, dtype=np.float32).reshape(3, 16)
        T_full = -T_real

    p = np.array([[0.0015, 0, 0], [0.0015, 0, 0], [0.0015, 0, 0], [1, 1, 1]], np.float32)
    n = np.array([[0, 1, 0], [1, 0, 0], [0, 1, 0], [0, 1, 0]], np.float32)
    kind = np.array([False, False, True, False])
    Tr, Tf, known = nearest_transfer(p, n, kind, Prev, max_distance=0.01)
    # real, normal up: sample 0 (sample 2 is nearer but faces +x); real facing +x: sample 2;
    # virtual: the only virtual one; far away: unknown
    assert known.tolist() == [True, True, True, False]
    assert np.array_equal(Tr[:3], Prev.T_real[[0, 2, 1]]) and np.array_equal(Tf[:3], Prev.T_full[[0, 2, 1]])
    assert not Tr[3].any()


def test_the_previous_results_index_is_built_once(rng, monkeypatch):
    """Frames that reuse one sampler result query one set of trees, built on the first of them;
    the answers are those of a fresh build."""
    import core.transfer.reproject as rp

    class Prev:
        points = rng.uniform(-1, 1, (500, 3)).astype(np.float32)
        normals = np.tile(np.array([0, 1, 0], np.float32), (500, 1))
        is_virtual = rng.random(500) < 0.3
        T_real = rng.normal(size=(500, 16)).astype(np.float32)
        T_full = rng.normal(size=(500, 16)).astype(np.float32)

    built = []
    real_tree = rp.cKDTree
    monkeypatch.setattr(rp, "cKDTree", lambda pts: built.append(len(pts)) or real_tree(pts))
    p = rng.uniform(-1, 1, (200, 3)).astype(np.float32)
    n = np.tile(np.array([0, 1, 0], np.float32), (200, 1))
    kind = rng.random(200) < 0.3
    first = nearest_transfer(p, n, kind, Prev, max_distance=0.2)
    assert len(built) == 2  # one tree per kind
    second = nearest_transfer(p + 0.01, n, kind, Prev, max_distance=0.2)
    assert len(built) == 2
    del Prev._reuse_index
    fresh = nearest_transfer(p + 0.01, n, kind, Prev, max_distance=0.2)
    assert all(np.array_equal(a, b) for a, b in zip(second, fresh, strict=True))
    assert first[2].any()


def _plane_samples(intr, pose, rng, spacing, dense_box=None):
    """Samples of a room corner (a wall 2.2 m ahead of the first camera, a floor 0.6 m below it)
    seen from `pose`: pixels every `spacing` plus every pixel in dense_box (x0, y0, x1, y1),
    their points, noisy normals (some turned away: the normal test must pick past them) and
    kinds."""
    ys, xs = np.mgrid[0:intr.height:spacing, 0:intr.width:spacing]
    px = np.stack([xs.ravel(), ys.ravel()], 1)
    if dense_box is not None:
        x0, y0, x1, y1 = dense_box
        dy, dx = np.mgrid[y0:y1, x0:x1]
        px = np.unique(np.concatenate([px, np.stack([dx.ravel(), dy.ravel()], 1)]), axis=0)
    rays_c = np.stack([(px[:, 0] - intr.cx) / intr.fx, (px[:, 1] - intr.cy) / intr.fy, np.ones(len(px))], 1)
    d = rays_c @ pose[:3, :3].T
    o = pose[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_wall = (2.2 - o[2]) / d[:, 2]
        t_floor = (0.6 - o[1]) / d[:, 1]
    t_wall = np.where(t_wall > 0, t_wall, np.inf)
    t_floor = np.where(t_floor > 0, t_floor, np.inf)
    t = np.minimum(t_wall, t_floor)
    ok = np.isfinite(t)
    px, d, t = px[ok], d[ok], t[ok]
    pts = (o + d * t[:, None]).astype(np.float32)
    nrm = np.where((t_floor[ok] < t_wall[ok])[:, None], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0])
    nrm = nrm + rng.normal(0, 0.05, nrm.shape)
    away = rng.random(len(nrm)) < 0.05
    nrm[away] = rng.normal(size=(away.sum(), 3))
    nrm = (nrm / np.linalg.norm(nrm, axis=1, keepdims=True)).astype(np.float32)
    kind = rng.random(len(pts)) < 0.15
    return px.astype(np.int32), pts, nrm, kind


def _prev_result(pts, nrm, kind, rng):
    from types import SimpleNamespace

    return SimpleNamespace(points=pts, normals=nrm, is_virtual=kind,
                           T_real=rng.normal(size=(len(pts), 16)).astype(np.float32),
                           T_full=rng.normal(size=(len(pts), 16)).astype(np.float32))


@pytest.mark.parametrize("step", ["small", "turn", "behind"])
def test_the_projected_search_gives_the_kd_trees_answer(rng, step, monkeypatch):
    """nearest_transfer_projected (the image-binned search) against nearest_transfer (the
    KD-tree reference): the same neighbour for every sample, after a small step, a turn that
    moves previous samples far outside the image (not binned), and with previous samples
    behind the camera (both answered through the fallback where they could matter)."""
    from core.frames import Intrinsics
    from core.transfer.reproject import nearest_transfer_projected

    intr = Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
    p0 = np.eye(4)
    pp, pts, nrm, kind = _plane_samples(intr, p0, rng, 4, dense_box=(300, 200, 380, 300))
    if step == "behind":
        # a hole in the wall the near camera's right edge sees (unknown there), and points
        # behind that camera (not binned)
        hole = (pts[:, 0] > 0.15) & (pts[:, 2] > 2.19)
        pts, nrm, kind = pts[~hole], nrm[~hole], kind[~hole]
        extra = rng.uniform([-1, -0.5, -0.3], [1, 0.5, 0.1], (300, 3)).astype(np.float32)
        pts = np.concatenate([pts, extra])
        nrm = np.concatenate([nrm, np.tile(np.array([[0, 0, -1]], np.float32), (300, 1))])
        kind = np.concatenate([kind, rng.random(300) < 0.15])
    prev = _prev_result(pts, nrm, kind, rng)
    p1 = np.eye(4)
    if step == "small":
        p1 = make_pose(eye=(0.03, -0.01, 0.02), target=(0.1, 0.05, 2.0))
    elif step == "turn":
        p1 = make_pose(eye=(0.0, 0.0, 0.0), target=(0.9, 0.0, 2.0))  # about 24 degrees
    else:
        p1 = make_pose(eye=(0.0, 0.1, 1.85), target=(0.05, 0.1, 2.2))  # 35 cm from the wall
    qpx, q, qn, qk = _plane_samples(intr, p1, rng, 4, dense_box=(250, 150, 330, 260))
    reach = 0.03
    ref = nearest_transfer(q, qn, qk, prev, reach)
    import core.transfer.reproject as rp

    asked = []
    real_ref = rp.nearest_transfer
    monkeypatch.setattr(rp, "nearest_transfer", lambda p, *a: asked.append(len(p)) or real_ref(p, *a))
    got = nearest_transfer_projected(q, qn, qk, qpx, prev, reach, intr, p1)
    assert bool(asked) == (step == "behind")  # near the camera the bound for the unbinned ones is short
    assert np.array_equal(got[2], ref[2])
    # the same neighbour, or (a tie: the samples lie on grids) one exactly as near
    rows = {r.tobytes(): i for i, r in enumerate(prev.T_real)}
    differ = np.flatnonzero(~(got[0] == ref[0]).all(1))
    assert len(differ) <= 0.001 * len(q)
    for i in differ:
        a, b = rows[got[0][i].tobytes()], rows[ref[0][i].tobytes()]
        assert np.linalg.norm(pts[a] - q[i]) == np.linalg.norm(pts[b] - q[i])
        assert np.array_equal(got[1][i], prev.T_full[a])
    assert 0.5 < ref[2].mean() < 1.0  # both known and unknown samples are in the test
