"""core.reconstruction.kernels: each compiled fast path agrees with its numpy reference."""

from __future__ import annotations

import numpy as np
import pytest

from core.config import ReconstructionConfig
from core.frames import Intrinsics, backproject
from core.reconstruction.kernels import (
    cap_weights,
    cap_weights_reference,
    points_from_depth,
    points_from_depth_reference,
    unique_keys,
)
from core.reconstruction.kernels import normals_from_points as normals_fast
from core.reconstruction.normals import normals_from_points_reference
from core.reconstruction.reconstruction import Reconstruction
from tests.support.box_room import BoxRoom, arc_path, sequence

#: float32 rounding of the same arithmetic in another order (unit normals).
NORMAL_TOL = 2e-5
#: refined depth, metres: the kernel works in float64 where the reference mixes in float32.
DEPTH_TOL = 2e-6


def _edgy_points(rng, h=120, w=160, step_noise=0.002):
    """A depth map with steps, a slanted plane, noise and holes, as world points."""
    intr = Intrinsics(131.25, 131.25, 79.5, 59.5, w, h)
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    depth = (1.5 + 0.004 * u - 0.002 * v).astype(np.float32)
    depth[:, w // 2 :] -= 0.4  # a depth edge
    depth[h // 3 : h // 2, 20:60] = 0.9  # a box in front
    depth += rng.normal(0, step_noise, depth.shape).astype(np.float32)
    depth[rng.random(depth.shape) < 0.05] = 0  # holes
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    P = backproject(depth, intr) @ R.T.astype(np.float32) + np.float32([0.3, -0.2, 1.0])
    return P.astype(np.float32), depth > 0, R @ np.zeros(3) + np.array([0.3, -0.2, 1.0])


def test_normals_kernel_matches_reference(rng):
    for step in (1, 2, 3, 6):
        for max_jump in (0.05, 0.01):
            P, valid, C = _edgy_points(rng)
            nf, okf = normals_fast(P, valid, C, step=step, max_jump=max_jump)
            nr, okr = normals_from_points_reference(P, valid, C, step=step, max_jump=max_jump)
            assert okr.sum() > 0.05 * valid.sum()  # 0.01 m is about the pixel spacing here
            # a pixel whose neighbour distance equals the jump limit to the last bit may differ
            assert (okf != okr).mean() < 1e-4, (step, max_jump)
            both = okf & okr
            assert np.abs(nf[both] - nr[both]).max() < NORMAL_TOL
            assert np.all(nf[~okf] == 0) and np.all(nr[~okr] == 0)
    # edge cases: nothing valid; a single row; an empty image
    for shape in ((10, 12), (1, 7), (0, 0)):
        P = np.full(shape + (3,), np.nan, np.float32)
        nf, okf = normals_fast(P, np.zeros(shape, bool), np.zeros(3))
        assert not okf.any() and np.all(nf == 0)


@pytest.mark.slow
def test_refine_kernel_matches_reference(monkeypatch):
    """Every raycast of a tracked room sequence: the compiled Newton step gives the reference's
    refined depth, and it is not the identity (hits move by about a voxel)."""
    intr = Intrinsics(262.5, 262.5, 159.5, 119.5, 320, 240)
    frames, _ = sequence(BoxRoom(), arc_path(6), intr, noise=0.001, seed=3)
    rec = Reconstruction(ReconstructionConfig(block_count=8000, tracking_scale=1.0), intr)
    fast = rec.raycaster.refine_hits
    diffs, moved, flips = [], [], []

    def both(depth, valid, out, pose):
        a, n = fast(depth, valid, out, pose)
        b = rec.raycaster.refine_hits_reference(depth, valid, out, pose)
        # a step within float rounding of the 4-voxel limit may be taken by one and not the
        # other (seen once in a fresh clone: 0.02999997 m): such pixels differ by the step itself
        vs = rec.cfg.voxel_size
        at_limit = (np.abs(np.abs(a - depth) - 4 * vs) < 1e-5) | (np.abs(np.abs(b - depth) - 4 * vs) < 1e-5)
        flips.append(int((at_limit & (np.abs(a - b) > DEPTH_TOL)).sum()))
        a_cmp = np.where(at_limit, b, a)
        nn = np.linalg.norm(n[valid], axis=-1)
        # unit where the hit's cell is fully observed (90-99 % of hits measured here), else 0
        assert np.mean(np.abs(nn - 1) < 1e-4) > 0.85
        assert np.all((np.abs(nn - 1) < 1e-4) | (nn == 0))
        diffs.append(float(np.abs(a_cmp - b).max()))
        moved.append(float(np.abs(a - depth)[valid].mean()))
        return a, n

    monkeypatch.setattr(rec.raycaster, "refine_hits", both)
    for f in frames:
        rec.process(f)
    assert len(diffs) == len(frames)
    assert max(diffs) < DEPTH_TOL, diffs
    assert sum(flips) <= 3, flips  # out of about 50,000 refined hits per frame
    assert min(moved) > 0.1 * rec.cfg.voxel_size, moved


def test_normals_fallback_is_kept_where_undefined(rng):
    P, valid, C = _edgy_points(rng)
    fb = rng.normal(size=P.shape).astype(np.float32)
    keep = fb.copy()
    nr, okr = normals_from_points_reference(P, valid, C, step=2)
    n, ok = normals_fast(P, valid, C, step=2, fallback=fb)
    assert n is fb and np.array_equal(ok, valid)  # every valid pixel has a normal from either
    assert np.array_equal(n[~okr], keep[~okr])
    assert np.abs(n[okr] - nr[okr]).max() < NORMAL_TOL
    fb = np.zeros_like(P)  # zero fallback: ok only where the vertex map gives one
    n, ok = normals_fast(P, valid, C, step=2, fallback=fb)
    assert np.array_equal(ok, okr) and np.all(n[~ok] == 0)


def test_points_from_depth_matches_reference(rng):
    h, w = 48, 64
    depth = rng.uniform(0.2, 3.0, (h, w)).astype(np.float32)
    depth[rng.random((h, w)) < 0.2] = 0
    depth[0, 0] = -1.0  # not a surface either
    rays = np.concatenate([rng.normal(0, 0.5, (h, w, 2)), np.ones((h, w, 1))], -1).astype(np.float32)
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    C = rng.normal(size=3)
    a = points_from_depth(depth, rays, R, C)
    b = points_from_depth_reference(depth, rays, R, C)
    assert a.dtype == np.float32 and a.shape == (h, w, 3)
    assert np.abs(a - b).max() < 1e-5
    assert np.all(a[~(depth > 0)] == 0)


def test_cap_weights_matches_reference(rng):
    w = rng.uniform(0, 40, (300, 512)).astype(np.float32)
    rows = rng.choice(300, 120, replace=False)
    a, b = w.copy(), w.copy()
    cap_weights(a, rows, 20.0)
    cap_weights_reference(b, rows, 20.0)
    assert np.array_equal(a, b)
    untouched = np.setdiff1d(np.arange(300), rows)
    assert np.array_equal(a[untouched], w[untouched]) and a[rows].max() <= 20.0


def test_unique_keys_matches_numpy(rng):
    k = rng.integers(-300, 300, (5000, 3)).astype(np.int32)
    k = np.concatenate([k, k[:1000]])  # duplicates
    assert np.array_equal(unique_keys(k), np.unique(k, axis=0))
    far = np.array([[1 << 21, 0, 0], [0, 0, 0], [1 << 21, 0, 0]], np.int32)  # beyond the packing
    assert np.array_equal(unique_keys(far), np.unique(far, axis=0))
    assert unique_keys(np.zeros((0, 3), np.int32)).shape == (0, 3)


def test_refine_kernel_normals_match_open3d_on_tilted_planes():
    """The gradient normals the compiled refinement returns (Open3D's "normal" output is not
    requested on that path) face the camera and agree with Open3D's own normal output (the
    reference path, refine_steps > 0). Both are the projective TSDF's gradient, 4-8 degrees off
    a tilted plane's true normal (measured), which is why the maps use vertex-map normals."""
    from tests.core.reconstruction.test_reconstruction import INTR_S, _interior, _plane_frame

    for tilt in (0.0, 17.0, 35.0):
        a = np.radians(tilt)
        n = np.array([np.sin(a) * 0.8, np.sin(a) * 0.6, np.cos(a)])
        got = []
        for steps in (0, 1):
            rec = Reconstruction(ReconstructionConfig(block_count=1500, tracking_scale=1.0), INTR_S)
            rec.raycaster.refine_steps = steps
            rec.process(_plane_frame(n, 0.6), pose=np.eye(4))
            got.append(rec.raycaster.raycast_low(np.eye(4)))
        (_, nk, _, vk), (_, no, _, vo) = got
        m = vk & vo & _interior(120, 160)
        assert m.mean() > 0.6
        assert np.median(nk[m] @ -n) > np.cos(np.radians(10.0))  # facing the camera
        angle = np.degrees(np.arccos(np.clip(np.sum(nk[m] * no[m], -1), -1, 1)))
        assert np.percentile(angle, 95) < 0.5, (tilt, np.percentile(angle, [50, 95]))
