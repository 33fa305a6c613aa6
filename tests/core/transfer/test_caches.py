"""core.transfer.caches: image-cache reprojection lookup (exact for a static camera, depth-test rejection),
change regions, world-space visibility-state flags (voxel and block cells), validation cameras."""

from __future__ import annotations

import numpy as np
import pytest

from core.directions import fibonacci_sphere
from core.transfer.caches import (
    CacheValidator,
    ChangeRegion,
    ImageCache,
    WorldVisibilityCache,
    encode_flags,
)
from core.transfer.sampler import VirtualBuffers
from core.transfer.selection import select_samples
from core.transfer.visibility import primary_raycast
from tests.core.transfer.test_visibility import (
    make_intr,
    make_maps,
    make_pose,
    make_real_mesh,
    make_virtual,
)

L = 0.10


def _filled_cache(pose, w=80, h=60):
    intr = make_intr(w, h)
    maps = make_maps(make_real_mesh(), intr, pose)
    vb = VirtualBuffers.from_meshes([make_virtual()], intr, pose, maps.depth)
    s = select_samples(4, True, 2, intr, pose, maps, vb, fibonacci_sphere(81), L)
    c = ImageCache(np.arange(20, dtype=np.int32))
    rng = np.random.default_rng(0)
    flags = rng.random((len(s), 20)) < 0.3
    codes = np.ascontiguousarray(encode_flags(flags, ~flags, np.ones_like(flags)).T)
    c.fill_codes(0, intr, pose, s.index_image, 4, s.grid_index, s.depth, s.points, s.is_virtual,
                 codes, 0, np.zeros((0, 2, 3), np.float32))
    return c, s, intr, maps


def test_static_lookup_is_exact():
    pose = make_pose()
    c, s, _, _ = _filled_cache(pose)
    e = c.lookup(s.points, s.is_virtual, 0.02)
    assert np.array_equal(e, np.arange(len(s)))


def test_a_cache_of_a_frame_without_samples_gives_no_entries():
    """A frame without valid depth (a covered lens) fills its cache with nothing; the next frame's
    lookups find no entry instead of indexing an empty cache."""
    pose = make_pose()
    _, s, intr, _ = _filled_cache(pose)
    empty = ImageCache(np.arange(20, dtype=np.int32))
    none_i = np.full((intr.height, intr.width), -1, np.int32)
    empty.fill_codes(0, intr, pose, none_i, 4, np.full((15, 20), -1, np.int32),
                     np.zeros(0, np.float32), np.zeros((0, 3), np.float32), np.zeros(0, bool),
                     np.zeros((20, 0), np.uint8), 0, np.zeros((0, 2, 3), np.float32))
    assert empty.filled
    assert np.array_equal(empty.lookup(s.points, s.is_virtual, 0.02), np.full(len(s), -1))


def test_depth_test_rejects_changed_surface_and_type():
    pose = make_pose()
    c, s, _, _ = _filled_cache(pose)
    moved = s.points + (s.points - pose[:3, 3]) * 0.05  # 5 % further along the view ray: > 2 cm
    assert (c.lookup(moved, s.is_virtual, 0.02) < 0).all()
    assert (c.lookup(s.points, ~s.is_virtual, 0.02) < 0).all()
    assert (ImageCache(np.arange(3)).lookup(s.points, s.is_virtual, 0.02) < 0).all()


def test_moved_camera_finds_nearest_entries():
    c, s, intr, _ = _filled_cache(make_pose())
    pose2 = make_pose(eye=(0.02, 0.0, 0.0))
    maps2 = make_maps(make_real_mesh(), intr, pose2)
    s2 = select_samples(4, False, 2, intr, pose2, maps2, None, fibonacci_sphere(81), L)
    e = c.lookup(s2.points, s2.is_virtual, 0.02)
    ok = e >= 0
    assert ok.mean() > 0.6
    # accepted entries are near the query points (nearest entry within a couple of grid cells)
    d = np.linalg.norm(c.points[e[ok]] - s2.points[ok], axis=1)
    assert np.median(d) < 0.03


def test_change_region_and_invalidation():
    c, s, _, _ = _filled_cache(make_pose())
    centre = np.array([[0.0, 0.6, 1.5]], np.float32)
    reg = ChangeRegion.from_points(centre, L)
    inside = np.linalg.norm(s.points - centre, axis=1) <= L
    assert reg.contains(s.points)[inside].all()
    n = c.invalidate(reg)
    assert n >= inside.sum() > 0
    e = c.lookup(s.points, s.is_virtual, 0.02)
    assert (e[inside] < 0).all()
    assert len(ChangeRegion.from_points(np.full((2, 3), np.nan), L)) == 0


@pytest.mark.parametrize("cell", ["voxel", "block"])
def test_world_cache_flags(cell):
    wc = WorldVisibilityCache(0.0075, cell, 0.05)
    p = np.array([[0.0, 0.6, 1.0], [1.0, 0.6, 1.0], [np.nan, 0, 0]], np.float32)
    assert not wc.lookup(p).any()
    wc.update(p[:2], np.array([0.0, 0.5], np.float32))
    assert wc.lookup(p).tolist() == [True, False, False]
    # an occluded observation in the same cell removes the flag for good
    wc.update(p[:1] + 0.001, np.array([0.2], np.float32))
    assert not wc.lookup(p[:1]).any()
    wc.update(np.array([[0.0, 0.6, 1.3]], np.float32), np.array([0.04], np.float32))
    assert wc.lookup(np.array([[0.0, 0.6, 1.3]], np.float32)).all()
    cleared = wc.clear(ChangeRegion.from_points(np.array([[0.0, 0.62, 1.3]]), L))
    assert cleared == 1 and len(wc) == 0
    with pytest.raises(ValueError):
        WorldVisibilityCache(0.0075, "pixel")


def test_validator_sees_an_inserted_object():
    intr = make_intr(160, 120)
    pose = make_pose()
    val = CacheValidator(threshold=0.02)
    before = make_real_mesh()

    def render_of(mesh):
        return lambda ci, T: primary_raycast(mesh, ci, T)

    def bounds(m):
        v = m.vertex.positions.numpy()
        return v.min(0), v.max(0)

    first = val.validate(render_of(before), bounds(before), intr, pose)
    assert len(first) > 0  # first mesh: all its visible surface is new
    again = val.validate(render_of(before), bounds(before), intr, pose)
    assert len(again) == 0
    new_box = ((0.1, 0.1, 0.1), (0.3, 0.55, 1.5))
    after = make_real_mesh(extra=[new_box])
    ch = val.validate(render_of(after), bounds(after), intr, pose)
    assert len(ch) > 0
    dist = np.linalg.norm(np.maximum(np.abs(ch - np.array(new_box[1])) - 0.05, 0), axis=1)
    # new surface points lie on the box; the old ones are the floor it now hides (behind it)
    assert np.mean(dist < 0.02) > 0.5
    assert ChangeRegion.from_points(ch, L).contains(np.array([new_box[1]])).all()
    # a far-away point is not in the change region
    assert not ChangeRegion.from_points(ch, L).contains(np.array([[-0.8, 0.6, 1.2]])).any()


@pytest.mark.parametrize("cell", ["voxel", "block"])
def test_world_cache_matches_set_reference(cell):
    """The sorted-key store agrees with a plain Python-set reference over random updates/clears."""
    rng = np.random.default_rng(1)
    wc = WorldVisibilityCache(0.0075, cell, 0.05)
    unocc, occ = set(), set()
    for it in range(6):
        p = (rng.random((400, 3)) * 0.3).astype(np.float32)
        f = np.where(rng.random(400) < 0.7, 0.0, 0.5).astype(np.float32)
        wc.update(p, f)
        k = wc.keys(p)
        unocc |= set(k[f <= 0.05].tolist())
        occ |= set(k[f > 0.05].tolist())
        if it == 3:
            reg = ChangeRegion.from_points(np.array([[0.1, 0.1, 0.1]]), L)
            wc.clear(reg)
            ks = np.array(sorted(unocc | occ), np.int64)
            c = np.stack([(ks >> 42) & 0x1FFFFF, (ks >> 21) & 0x1FFFFF, ks & 0x1FFFFF], 1) - (1 << 20)
            gone = set(ks[reg.contains((c + 0.5) * wc.cell)].tolist())
            unocc -= gone
            occ -= gone
        q = (rng.random((500, 3)) * 0.3).astype(np.float32)
        ref = np.array([kk in unocc and kk not in occ for kk in wc.keys(q).tolist()])
        assert np.array_equal(wc.lookup(q), ref)
        assert len(wc) == len(unocc - occ)
        assert np.array_equal(wc.flagged, np.array(sorted(unocc - occ), np.int64))
