"""core.reconstruction.tsdf: the voxel-centre convention against Open3D, trilinear sampling of known planes,
fast lookup vs a slow reference, bad input."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import open3d.core as o3c
import pytest

import core.reconstruction.tsdf as tsdf_mod
from core.reconstruction.tsdf import TSDFView, trilinear_blocks

VS = 0.01
R = 8
TRUNC = 0.04
#: trilinear interpolation of a linear field is exact up to float32 rounding of values ~0.04 m.
EXACT_TOL = 2e-6


def _integrated_plane(depth_m: float, W: int = 64, H: int = 48) -> TSDFView:
    """A fronto-parallel plane at z = depth_m integrated once by Open3D (camera at identity)."""
    dev = o3c.Device("CPU:0")
    vbg = o3d.t.geometry.VoxelBlockGrid(
        ["tsdf", "weight", "color"], [o3c.float32] * 3, [[1], [1], [3]], VS, R, 2000, dev
    )
    K = o3c.Tensor(np.array([[50.0, 0, (W - 1) / 2], [0, 50.0, (H - 1) / 2], [0, 0, 1]]), o3c.float64)
    E = o3c.Tensor(np.eye(4), o3c.float64)
    di = o3d.t.geometry.Image(o3c.Tensor(np.full((H, W), depth_m, np.float32)))
    ci = o3d.t.geometry.Image(o3c.Tensor(np.zeros((H, W, 3), np.float32)))
    bc = vbg.compute_unique_block_coordinates(di, K, E, 1.0, 3.0, TRUNC / VS)
    vbg.hashmap().activate(bc)
    vbg.integrate(bc, di, ci, K, K, E, 1.0, 3.0, TRUNC / VS)
    return TSDFView.from_voxel_block_grid(vbg, VS, TRUNC)


def _analytic_view(normal, offset, extent=3) -> TSDFView:
    """Blocks -extent..extent-1 per axis filled with sdf(p) = n.p - offset clamped to trunc."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    r = np.arange(-extent, extent)
    keys = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3).astype(np.int32)
    view = TSDFView(
        keys,
        np.zeros((len(keys), R, R, R), np.float32),
        np.ones((len(keys), R, R, R), np.float32),
        VS,
        R,
        TRUNC,
    )
    for b in range(len(keys)):  # test set-up only (few blocks)
        c = view.voxel_centres(b)
        view.tsdf[b] = np.clip(c @ n - offset, -TRUNC, TRUNC)
    return view


@pytest.mark.parametrize("d", [0.5034, 0.5111, 0.5275])
def test_voxel_centre_convention_matches_open3d(d):
    """Open3D's stored projective SDF at a voxel equals d - z(voxel centre) for a fronto-parallel
    plane: this pins voxel_offset (0) and the [b, x, y, z] index order."""
    view = _integrated_plane(d)
    assert view.num_blocks > 0
    obs = view.weight > 0
    assert obs.sum() > 1000
    c = np.stack([view.voxel_centres(b) for b in range(view.num_blocks)])
    want = np.clip(d - c[..., 2], -TRUNC, TRUNC)
    near = obs & (np.abs(d - c[..., 2]) < TRUNC * 0.9)
    np.testing.assert_allclose(view.tsdf[near], want[near], atol=1e-5)
    # a wrong offset of half a voxel would show as a 5 mm error
    assert tsdf_mod.OPEN3D_VOXEL_OFFSET == view.voxel_offset == 0.0


def test_sample_fronto_plane_open3d(rng):
    d = 0.5123
    view = _integrated_plane(d)
    p = np.column_stack(
        [rng.uniform(-0.05, 0.05, 500), rng.uniform(-0.05, 0.05, 500), rng.uniform(d - 0.02, d + 0.02, 500)]
    )
    s, ok = view.sample(p)
    assert ok.mean() > 0.95
    np.testing.assert_allclose(s[ok], (d - p[ok, 2]), atol=1e-5)
    # zero crossing of the sampled field is the plane within 0.01 voxel
    z = np.linspace(d - 0.015, d + 0.015, 301)
    sz, okz = view.sample(np.column_stack([np.zeros_like(z), np.zeros_like(z), z]))
    assert okz.all()
    z0 = z[np.argmin(np.abs(sz))]
    assert abs(z0 - d) < 0.01 * VS + (z[1] - z[0])


@pytest.mark.parametrize("normal", [(0, 0, 1), (0.3, -0.2, 1.0), (1.0, 0.5, 0.2)])
def test_sample_tilted_plane_exact(normal, rng):
    """Trilinear interpolation reproduces a linear field exactly, across block borders too."""
    off = 0.0037
    view = _analytic_view(normal, off)
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    p = rng.uniform(-0.12, 0.12, (2000, 3))
    p -= ((p @ n - off) - rng.uniform(-0.02, 0.02, 2000))[:, None] * n  # within 2 cm of the plane
    s, ok = view.sample(p)
    assert ok.all()
    np.testing.assert_allclose(s, p @ n - off, atol=EXACT_TOL)
    g, okg = view.gradient(p[:100] * 0.5)
    assert okg.all()
    np.testing.assert_allclose(g, np.broadcast_to(n, g.shape), atol=1e-4)


def _slow_reference(view: TSDFView, points: np.ndarray):
    """Obviously-correct per-point trilinear interpolation with a dict of blocks."""
    table = {tuple(k): b for b, k in enumerate(view.keys)}
    out, valid = [], []
    for p in points:
        g = p / view.voxel_size - view.voxel_offset
        i0 = np.floor(g).astype(int)
        f = g - i0
        acc, ok = 0.0, True
        for dx in (0, 1):
            for dy in (0, 1):
                for dz in (0, 1):
                    i = i0 + (dx, dy, dz)
                    blk = tuple(i // view.block_resolution)
                    loc = i - np.array(blk) * view.block_resolution
                    if blk not in table or view.weight[table[blk]][tuple(loc)] <= 0:
                        ok = False
                        continue
                    w = (f[0] if dx else 1 - f[0]) * (f[1] if dy else 1 - f[1]) * (f[2] if dz else 1 - f[2])
                    acc += w * view.tsdf[table[blk]][tuple(loc)]
        out.append(acc if ok else 0.0)
        valid.append(ok)
    return np.array(out), np.array(valid)


def test_fast_matches_slow_reference_and_sorted_path(rng, monkeypatch):
    view = _analytic_view((0.2, 0.9, -0.3), 0.01, extent=2)
    view.tsdf += rng.normal(0, 1e-3, view.tsdf.shape).astype(np.float32)  # not a linear field
    view.weight[3, 2, 2, 2] = 0.0  # an unobserved voxel invalidates its neighbours
    p = rng.uniform(-0.17, 0.17, (300, 3))
    p[0] = (view.keys[3] * R + 2.5) * VS  # right next to the unobserved voxel
    p[1] = [5.0, 5.0, 5.0]  # outside every block
    s_ref, v_ref = _slow_reference(view, p)
    s, v = view.sample(p)
    np.testing.assert_array_equal(v, v_ref)
    assert not v[0] and not v[1]
    np.testing.assert_allclose(s, s_ref, atol=1e-6)
    monkeypatch.setattr(tsdf_mod, "_DENSE_LUT_MAX_CELLS", 1)
    view2 = TSDFView(view.keys, view.tsdf, view.weight, VS, R, TRUNC)
    assert view2.lookup.lut is None
    s2, v2 = view2.sample(p)
    np.testing.assert_array_equal(v2, v)
    np.testing.assert_array_equal(s2, s)


def test_zyx_layout_matches_view_layout(rng):
    view = _analytic_view((0.5, 0.1, 1.0), 0.0, extent=1)
    zyx = np.ascontiguousarray(view.tsdf.transpose(0, 3, 2, 1)).reshape(-1)
    wz = np.ascontiguousarray(view.weight.transpose(0, 3, 2, 1)).reshape(-1)
    p = rng.uniform(-0.07, 0.07, (200, 3))
    a, va = view.sample(p)
    b, vb = trilinear_blocks(p, view.lookup, zyx / TRUNC, wz, R, VS, 0.0, "zyx", scale=TRUNC)
    np.testing.assert_array_equal(va, vb)
    np.testing.assert_allclose(a, b, atol=1e-6)


def test_bad_input():
    view = _analytic_view((0, 0, 1), 0.0, extent=1)
    with pytest.raises(ValueError):
        view.sample(np.zeros((4, 2)))
    with pytest.raises(ValueError):
        TSDFView(view.keys, view.tsdf[:, :4], view.weight, VS, R, TRUNC)
    with pytest.raises(ValueError):
        TSDFView(view.keys, view.tsdf, view.weight, 0.0, R, TRUNC)
    empty = TSDFView(
        np.zeros((0, 3), np.int32), np.zeros((0, R, R, R), np.float32), np.zeros((0, R, R, R), np.float32), VS, R, TRUNC
    )
    s, v = empty.sample(np.zeros((3, 3)))
    assert not v.any() and (s == 0).all()
