"""benchmarks/bench_transfer_model.py's helpers: the cut rays, the part hints."""

from __future__ import annotations

import numpy as np
import pytest

from core.config import load_config
from core.light import sh
from core.synth import render as SR
from core.synth import room as SS
from tests.conftest import load_benchmark


@pytest.fixture(scope="module")
def btm():
    return load_benchmark("bench_transfer_model")


def _scene(*quads):
    return SR.make_scene(SS.Mesh.concat([SS.quad(*q, 0.5, "floor_a") for q in quads]))


def _room_to_world(q):
    """A quad given in the room frame (origin, u, v) -> world frame."""
    R, t = SS.WORLD_FROM_ROOM[:3, :3], SS.WORLD_FROM_ROOM[:3, 3]
    o, u, v = (np.asarray(a, np.float64) for a in q)
    return (R @ o + t, R @ u, R @ v)


def test_limited_transfer_sees_occluders_only_within_its_length(btm):
    # a point on the world's z = 0 plane facing +z, a wide quad 5 cm above it facing down
    scene = _scene(((-5, -5, 0.05), (0, 10, 0), (10, 0, 0)))
    p = np.zeros((1, 3), np.float32)
    n = np.array([[0, 0, 1]], np.float32)
    dirs = SR.fibonacci_sphere(2048).astype(np.float32)
    short = btm._limited_transfer(scene, p, n, dirs, 0.01)
    long = btm._limited_transfer(scene, p, n, dirs, 1.0)
    ref = sh.unoccluded_transfer(n.astype(np.float64))
    assert np.abs(short - ref).max() < 0.02 * np.abs(ref).max()  # the quad is beyond 1 cm
    # within 1 m only grazing rays escape under the 10 x 10 m quad
    assert long[0, 0] < 0.02 * ref[0, 0]


def test_part_hints_are_separate_clusters(btm):
    h = btm._part_hints(len(SS.PARTS))
    chroma = h[:, :2] / h.sum(1, keepdims=True)
    d = np.linalg.norm(chroma[:, None] - chroma[None], axis=2)
    np.fill_diagonal(d, np.inf)
    # the estimator merges keys within cluster_radius (chromaticity units)
    assert d.min() > 2 * load_config().light.cluster_radius
    assert np.all(h > 0)
    with pytest.raises(ValueError):
        btm._part_hints(1000)


@pytest.mark.slow
def test_replayed_pipeline_samples_reproduce_the_pipeline_and_swaps_change_it(btm):
    """The pipeline's own estimator inputs, replayed into a fresh estimator unchanged, give the
    pipeline's light to the bit; swapping in the true normals and transfer at each sample's
    pixel gives another, finite light."""
    # run() registers a long-ray copy (REG8-long); conftest restores the global registry after
    res = btm.run("static", "uniform", 8, (80, 60), "REG8", 1.0)
    rows = {r["transfer"]: r for r in res["rows"] if r["truth"] == "distant"}
    own, pipe = rows["pipeline samples, own T"], rows["pipeline REG8"]
    assert own["phases"] == pipe["phases"]
    swapped = rows["  true 0.10 m transfer"]["phases"][0]
    assert np.isfinite([swapped["dot"], swapped["irr_err"], swapped["irr_err_upward"]]).all()
    assert swapped["irr_err"] != own["phases"][0]["irr_err"]
    for name in ("  normals own, unoccluded", "  normals true, unoccluded"):
        assert np.isfinite(rows[name]["phases"][0]["irr_err"])
