"""core.transfer.visibility: two-flag ray tests (real / virtual), Embree split vs combined, the numpy TSDF
marcher against Embree on the same scene, self-intersection offset, rebuild-on-version, bad input.

Also the small synthetic scenes used by the sampler tests (make_* helpers)."""

from __future__ import annotations

import warnings
from types import SimpleNamespace

import numpy as np
import open3d as o3d
import pytest

from core.config import VisibilityConfig
from core.directions import fibonacci_sphere
from core.frames import Intrinsics
from core.geometry import look_at
from core.reconstruction.tsdf import TSDFView
from core.scene.mesh import VirtualMesh, box
from core.transfer.visibility import VisibilityTester, march_tsdf, offset_origins, primary_raycast

VOXEL = 0.0075
#: marcher vs Embree on the same analytic scene: share of rays whose real flag differs. The two
#: disagree only for rays grazing an edge or ending within half a marcher step of a surface.
MARCH_DISAGREE_MAX = 0.02

# Scene: floor (top at y = 0.6; world up = -y), a real box on it, a back wall; a virtual box.
FLOOR = ((2.0, 0.1, 3.0), (0.0, 0.65, 1.5))
REAL_BOX = ((0.3, 0.3, 0.3), (-0.3, 0.45, 1.8))
WALL = ((2.0, 1.6, 0.1), (0.0, -0.2, 2.6))
VIRT_BOX = ((0.2, 0.2, 0.2), (0.15, 0.5, 1.6))


def make_tmesh(parts) -> o3d.t.geometry.TriangleMesh:
    vs, fs, o = [], [], 0
    for size, centre in parts:
        v, f = box(size, centre)
        vs.append(v)
        fs.append(f + o)
        o += len(v)
    m = o3d.t.geometry.TriangleMesh()
    m.vertex.positions = o3d.core.Tensor(np.concatenate(vs))
    m.triangle.indices = o3d.core.Tensor(np.concatenate(fs).astype(np.int32))
    return m


def make_real_mesh(extra=()):
    return make_tmesh([FLOOR, REAL_BOX, WALL, *extra])


def make_virtual(size_centre=VIRT_BOX):
    v, f = box(*size_centre)
    return VirtualMesh(v, f, name="vbox")


def make_intr(w=160, h=120) -> Intrinsics:
    f = w * 525.0 / 640.0
    return Intrinsics(f, f, (w - 1) / 2.0, (h - 1) / 2.0, w, h)


def make_pose(eye=(0.0, 0.0, 0.0), target=(0.0, 0.5, 1.7)) -> np.ndarray:
    return look_at(np.asarray(eye, float), np.asarray(target, float), np.array([0.0, -1.0, 0.0]))


def make_maps(mesh, intr, pose):
    r = primary_raycast(mesh, intr, pose)
    return SimpleNamespace(depth=r["depth"], points=r["points"], normals=r["normals"], valid=r["valid"], colors=None)


def _box_sdf(p, size, centre):
    q = np.abs(p - np.asarray(centre)) - np.asarray(size) / 2.0
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


def make_tsdf(parts, voxel=0.01, R=8, trunc=0.04, lo=(-0.7, 0.2, 1.2), hi=(0.7, 0.8, 2.3)) -> TSDFView:
    """Analytic TSDF of a union of boxes over the blocks covering [lo, hi] (all observed)."""
    bl = np.floor(np.asarray(lo) / (voxel * R)).astype(int)
    bh = np.floor(np.asarray(hi) / (voxel * R)).astype(int)
    axes = [np.arange(a, b + 1) for a, b in zip(bl, bh)]
    keys = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3).astype(np.int32)
    ix = np.stack(np.meshgrid(*(np.arange(R),) * 3, indexing="ij"), -1)  # (R,R,R,3)
    c = (keys[:, None, None, None, :].astype(np.float64) * R + ix[None]) * voxel
    sdf = np.min([_box_sdf(c, s, ce) for s, ce in parts], axis=0)
    tsdf = np.clip(sdf, -trunc, trunc).astype(np.float32)
    return TSDFView(keys, tsdf, np.ones_like(tsdf), voxel, R, trunc)


@pytest.fixture(scope="module")
def tester():
    t = VisibilityTester(VisibilityConfig())
    t.set_real_mesh(make_real_mesh(), version=0)
    t.set_virtual_meshes([make_virtual()])
    return t


def test_real_and_virtual_flags_are_separate(tester):
    # floor point between the real box (x -0.15) and the virtual box (x 0.05..0.25)
    o = np.array([[-0.08, 0.59, 1.8], [0.0, 0.59, 1.6], [0.0, 0.59, 1.1]], np.float32)
    d = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0]], np.float32)
    br, bv = tester.test(o, d, 0.10)
    assert br.tolist() == [True, False, False]
    assert bv.tolist() == [False, True, False]
    # beyond the maximum length nothing blocks
    br, bv = tester.test(o, d, 0.04)
    assert not br.any() and not bv.any()


def test_flat_floor_does_not_self_intersect(tester):
    p = np.tile(np.array([[0.0, 0.6, 1.1]], np.float32), (81, 1))
    n = np.tile(np.array([[0.0, -1.0, 0.0]], np.float32), (81, 1))
    d = fibonacci_sphere(81)
    up = (d @ n[0]) > 0
    o = offset_origins(p, n, VOXEL, VisibilityConfig())
    br, bv = tester.test(o[up], d[up], 0.10)
    assert not br.any() and not bv.any()


def test_split_and_combined_agree(rng):
    cfg = VisibilityConfig()
    a = VisibilityTester(cfg, mode="split")
    b = VisibilityTester(cfg, mode="combined")
    for t in (a, b):
        t.set_real_mesh(make_real_mesh(), version=0)
        t.set_virtual_meshes([make_virtual()])
    o = (rng.uniform([-0.5, 0.3, 1.3], [0.5, 0.6, 2.0], size=(20000, 3))).astype(np.float32)
    d = rng.normal(size=(20000, 3))
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    ra, va = a.test(o, d, 0.10)
    rb, vb = b.test(o, d, 0.10)
    assert ra.any() and va.any()
    assert np.array_equal(ra, rb) and np.array_equal(va, vb)


def test_real_scene_rebuilt_only_on_version_change():
    t = VisibilityTester(VisibilityConfig())
    m = make_real_mesh()
    assert t.set_real_mesh(m, version=3)
    assert not t.set_real_mesh(make_real_mesh(), version=3)
    assert t.set_real_mesh(m, version=4)
    assert t.real_builds == 2
    # without a version: identity + size
    u = VisibilityTester(VisibilityConfig())
    assert u.set_real_mesh(m) and not u.set_real_mesh(m)


def test_tsdf_marcher_agrees_with_embree(rng):
    parts = [FLOOR, REAL_BOX]
    view = make_tsdf(parts)
    emb = VisibilityTester(VisibilityConfig())
    emb.set_real_mesh(make_tmesh(parts), version=0)
    # surface points: floor around the box, and the box's top and sides
    n_pts = 400
    fp = np.c_[rng.uniform(-0.6, 0.3, n_pts), np.full(n_pts, 0.6), rng.uniform(1.45, 2.15, n_pts)]
    fp = fp[_box_sdf(fp, *REAL_BOX) > 0.005]
    fn = np.tile([0.0, -1.0, 0.0], (len(fp), 1))
    sp = np.c_[np.full(100, -0.15), rng.uniform(0.32, 0.59, 100), rng.uniform(1.66, 1.94, 100)]
    sn = np.tile([1.0, 0.0, 0.0], (100, 1))
    p = np.concatenate([fp, sp]).astype(np.float32)
    n = np.concatenate([fn, sn]).astype(np.float32)
    d = fibonacci_sphere(81)
    pi, ki = np.nonzero(n @ d.T > 0)
    o = offset_origins(p, n, view.voxel_size, VisibilityConfig())[pi]
    a, _ = emb.test(o, d[ki], 0.10)
    b = march_tsdf(view, o, d[ki], 0.10)
    assert a.mean() > 0.05  # the scene really occludes
    disagree = (a != b).mean()
    print(f"marcher vs embree disagreement {disagree:.4f} over {len(o)} rays, blocked {a.mean():.3f}")
    assert disagree <= MARCH_DISAGREE_MAX, disagree
    # same through the tester interface
    t = VisibilityTester(VisibilityConfig(backend="tsdf"))
    t.set_tsdf(view)
    assert np.array_equal(t.test(o[:500], d[ki][:500], 0.10)[0], b[:500])


def test_bad_input_defined_and_silent(tester):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        br, bv = tester.test(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32))
        assert br.shape == (0,) and bv.shape == (0,)
        o = np.array([[np.nan, 0.5, 1.5], [-0.08, 0.59, 1.8]], np.float32)
        d = np.array([[1, 0, 0], [-1, 0, 0]], np.float32)
        br, bv = tester.test(o, d, 0.1)
        assert br.tolist() == [False, True]
        empty = VisibilityTester(VisibilityConfig())
        empty.set_real_mesh(None)
        empty.set_virtual_meshes([])
        br, bv = empty.test(o, d, 0.1)
        assert not br.any() and not bv.any() and not empty.has_real
        assert not march_tsdf(None, o, d, 0.1).any()
    with pytest.raises(ValueError):
        tester.test(np.zeros((2, 3), np.float32), np.zeros((3, 3), np.float32))


def test_primary_raycast_normals_face_camera():
    intr = make_intr(80, 60)
    pose = make_pose()
    r = primary_raycast(make_real_mesh(), intr, pose)
    v = r["valid"]
    assert v.mean() > 0.75
    view = r["points"][v] - pose[:3, 3]
    assert ((r["normals"][v] * view).sum(-1) < 0).all()
    empty = primary_raycast(None, intr, pose)
    assert not empty["valid"].any()
