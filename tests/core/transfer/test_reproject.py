"""The sampler's reuse of its last result at a new pose (the two-rate loop's fast path) against
the reference: the sampler run fully at that pose."""

from __future__ import annotations

import dataclasses

import numpy as np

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
