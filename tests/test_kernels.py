"""core.kernels: each compiled fast path agrees with its numpy reference."""

from __future__ import annotations

import numpy as np

from core.config import ReconstructionConfig
from core.frames import Intrinsics, backproject
from core.kernels import normals_from_points as normals_fast
from core.normals import normals_from_points_reference
from core.reconstruction import Reconstruction
from core.reconstruction_scene import BoxRoom, arc_path, sequence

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


def test_refine_kernel_matches_reference(monkeypatch):
    """Every raycast of a tracked room sequence: the compiled Newton step gives the reference's
    refined depth, and it is not the identity (hits move by about a voxel)."""
    intr = Intrinsics(262.5, 262.5, 159.5, 119.5, 320, 240)
    frames, _ = sequence(BoxRoom(), arc_path(6), intr, noise=0.001, seed=3)
    rec = Reconstruction(ReconstructionConfig(block_count=8000, tracking_scale=1.0), intr)
    fast = rec._refine
    diffs, moved = [], []

    def both(depth, valid, out, pose):
        a = fast(depth, valid, out, pose)
        b = rec._refine_reference(depth, valid, out, pose)
        diffs.append(float(np.abs(a - b).max()))
        moved.append(float(np.abs(a - depth)[valid].mean()))
        return a

    monkeypatch.setattr(rec, "_refine", both)
    for f in frames:
        rec.process(f)
    assert len(diffs) == len(frames)
    assert max(diffs) < DEPTH_TOL, diffs
    assert min(moved) > 0.1 * rec.cfg.voxel_size, moved
