"""core.transfer.selection: grid cell centres, adaptive dense pixels only where virtual content is in view,
virtual edges, real pixels hit by rays from virtual objects, bad input."""

from __future__ import annotations

import warnings

import numpy as np

from core.directions import fibonacci_sphere
from core.transfer.sampler import VirtualBuffers
from core.transfer.selection import grid_pixels, select_samples, virtual_edge_mask
from tests.core.transfer.test_visibility import (
    VIRT_BOX,
    make_intr,
    make_maps,
    make_pose,
    make_real_mesh,
    make_virtual,
)

L = 0.10
DIRS = fibonacci_sphere(81)


def _frame(w=160, h=120, with_virtual=True):
    intr = make_intr(w, h)
    pose = make_pose()
    maps = make_maps(make_real_mesh(), intr, pose)
    vb = VirtualBuffers.from_meshes([make_virtual()] if with_virtual else [], intr, pose, maps.depth)
    return intr, pose, maps, vb


def test_grid_pixels_follow_interfaces():
    ys, xs = grid_pixels(120, 160, 4)
    assert len(ys) == 30 and len(xs) == 40
    assert ys[0] == 2 and xs[1] == 6
    ys, xs = grid_pixels(10, 10, 4)  # ceil(10/4) = 3 cells, last centre clamped to 9
    assert ys.tolist() == [2, 6, 9]


def test_no_dense_pixels_without_virtual_content():
    intr, pose, maps, vb = _frame(with_virtual=False)
    s = select_samples(4, True, 2, intr, pose, maps, vb, DIRS, L)
    assert len(s.dense_index) == 0 and not s.dense_mask.any()
    assert len(s) == int((s.grid_index >= 0).sum())


def test_dense_pixels_at_virtual_edges_and_nearby_real_surfaces():
    intr, pose, maps, vb = _frame()
    assert vb.mask.any()
    s = select_samples(4, True, 2, intr, pose, maps, vb, DIRS, L)
    d = s.dense_index
    assert len(d) > 0
    dv = s.is_virtual[d]
    assert dv.any() and (~dv).any()
    # dense virtual pixels are non-occluded virtual pixels
    px = s.pixels[d]
    assert vb.mask[px[dv, 1], px[dv, 0]].all()
    # every silhouette pixel of the virtual object is dense
    edge = virtual_edge_mask(vb.depth, vb.normals, vb.mask, 0)
    assert s.dense_mask[edge].all()
    # dense real pixels lie within reach of the virtual box (plus dilation slack)
    lo = np.asarray(VIRT_BOX[1]) - np.asarray(VIRT_BOX[0]) / 2
    hi = np.asarray(VIRT_BOX[1]) + np.asarray(VIRT_BOX[0]) / 2
    p = s.points[d][~dv]
    dist = np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0), axis=1)
    slack = 0.5 * 8 * 2.0 / intr.fx  # half the coarse segment-sample spacing (8 px) at <= 2 m
    assert (dist <= L + slack).all(), dist.max()
    # the floor right next to the box (contact shadow region) is dense
    ring = dist < 0.03
    assert ring.sum() > 20
    # non-adaptive: grid only
    s2 = select_samples(4, False, 2, intr, pose, maps, vb, DIRS, L)
    assert len(s2.dense_index) == 0


def test_samples_consistent_with_buffers():
    intr, pose, maps, vb = _frame()
    s = select_samples(1, False, 2, intr, pose, maps, vb, DIRS, L)
    valid = maps.valid | vb.mask
    assert len(s) == int(valid.sum())
    x, y = s.pixels[:, 0], s.pixels[:, 1]
    assert np.array_equal(s.is_virtual, vb.mask[y, x])
    r = ~s.is_virtual
    assert np.allclose(s.points[r], maps.points[y[r], x[r]])
    assert np.allclose(np.linalg.norm(s.normals, axis=1), 1.0, atol=1e-5)
    assert s.points.dtype == np.float32 and s.pixels.dtype == np.int32


def test_bad_input_nan_points_zero_normals():
    intr, pose, maps, vb = _frame(80, 60)
    maps.points[:10] = np.nan
    maps.normals[10:20] = 0.0
    vb.normals[vb.mask] = np.nan  # broken virtual normals: those pixels drop out
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s = select_samples(2, True, 2, intr, pose, maps, vb, DIRS, L)
    assert np.isfinite(s.points).all() and np.isfinite(s.normals).all()
    assert (s.pixels[:, 1] >= 20).all()
    assert not s.is_virtual.any()


def test_edge_mask_crop_equals_full_image():
    """virtual_edge_mask works on the virtual pixels' bounding box: same result as the whole image
    (also for an object touching the image border)."""
    from core.transfer.selection import _edge_mask_full

    intr, pose, maps, vb = _frame()
    cols = np.flatnonzero(vb.mask.any(axis=0))
    for shift in (0, int(cols[len(cols) // 2])):  # second: the object is cut by the left border
        d = np.roll(vb.depth, -shift, axis=1)
        n = np.roll(vb.normals, -shift, axis=1)
        m = np.roll(vb.mask, -shift, axis=1)
        if shift:
            d[:, -shift:], m[:, -shift:] = 0.0, False
        mm = m & (d > 0) & np.isfinite(d)
        for r in (0, 2):
            assert np.array_equal(virtual_edge_mask(d, n, m, r), _edge_mask_full(d, n, mm, r))
        assert virtual_edge_mask(d, n, m, 2)[:, 0].any() == bool(shift)
