"""benchmarks/bench_contrast.py's helpers: the cut-ray transfer against the synthetic renderer's
own, and the per-band contrast ratio."""

from __future__ import annotations

import numpy as np
import pytest

from core.directions import fibonacci_sphere
from core.light import sh
from core.synth import render as SR
from core.synth import room as SS
from tests.conftest import load_benchmark


@pytest.fixture(scope="module")
def bc():
    return load_benchmark("bench_contrast")


def test_transfer_cut_matches_the_renderer_and_cuts(bc):
    floor = SS.quad((-1, -1, 0), (2, 0, 0), (0, 2, 0), 0.1, "floor_a")
    wall = SS.quad((-1, 0.3, 0), (2, 0, 0), (0, 0, 1), 0.1, "wall_back")
    mesh = SS.Mesh.concat([floor, wall])
    scene = SR.make_scene(mesh)
    dirs = fibonacci_sphere(256).astype(np.float32)
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.25, 0.0], [0.5, -0.5, 0.0]], np.float32) + 1e-3
    nrm = np.tile(np.array([0.0, 0.0, 1.0], np.float32), (3, 1))
    T_ref, _ = SR.transfer([scene], pts, nrm, dirs)
    T_far = bc._transfer_cut(scene, pts, nrm, dirs, 1e6)
    np.testing.assert_allclose(T_far, T_ref, atol=1e-5)
    # cut at 0.10 m the wall 0.3 m away no longer shades the first point, still the second
    T_cut = bc._transfer_cut(scene, pts, nrm, dirs, 0.10)
    # nothing within 0.10 m of the first point: the quadrature of the unblocked hemisphere
    free = (np.maximum(dirs @ nrm[0], 0)[:, None] * sh.basis(dirs.astype(np.float64))).sum(0) * (
        4.0 / len(dirs))
    np.testing.assert_allclose(T_cut[0], free, atol=1e-5)
    assert T_cut[1, 0] < free[0] - 1e-3 and T_ref[0, 0] < free[0] - 1e-3


def test_band_ratio(bc):
    l = sh.directional_light(np.array([0.0, 0.0, 1.0]), 1.0)
    y = l @ sh.LUMINANCE
    assert bc._band_ratio(l, 1) == pytest.approx(np.linalg.norm(y[1:4]) / abs(y[0]))
    assert bc._band_ratio(l * 3.0, 2) == pytest.approx(bc._band_ratio(l, 2))
