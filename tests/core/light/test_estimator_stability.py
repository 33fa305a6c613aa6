"""Numerical stability of the light estimator at the extremes: every output finite, no numpy
warnings (RuntimeWarnings in core.* are errors, pyproject), degradation flagged."""

from __future__ import annotations

import dataclasses
import time
import warnings

import numpy as np
import pytest

from core.config import LightConfig
from core.light import sh as shm
from core.light.estimator import LightEstimate, LightEstimator
from tests.support.observations import room_light, room_observations

LIGHT = room_light(direction=(0.6, -0.7, -0.4), radiance=(1.6, 1.5, 1.4), ambient=0.2)
#: two estimates of the same data in float32 vs float64 inputs agree to this (relative, SH).
DTYPE_RTOL = 1e-4
#: re-ordering / duplicating rows changes float64 sums only by rounding.
ROUNDING_RTOL = 1e-8


def _finite(e: LightEstimate) -> None:
    assert np.all(np.isfinite(e.sh)) and np.all(np.isfinite(e.dominant_direction))
    assert np.all(np.isfinite(e.dominant_color)) and np.isfinite(e.gain)
    for k in ("residual", "condition_number", "prediction_error"):
        v = e.diagnostics[k]
        assert v is None or not np.isnan(v)


def _update(est, o, colour=None, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return est.update(0, o.colour if colour is None else colour, o.T, o.points, o.normals,
                          o.camera_centre, **kw)


@pytest.mark.parametrize("m", [0, 3, 16, 17])
def test_few_samples_flagged(m):
    o = room_observations(max(m, 1), LIGHT, "uniform", np.random.default_rng(0))
    sl = slice(0, m)
    o = dataclasses.replace(o, colour=o.colour[sl], T=o.T[sl], points=o.points[sl],
                            normals=o.normals[sl])
    e = _update(LightEstimator(), o)
    _finite(e)
    assert e.fallback and e.diagnostics["fallback_reason"]
    # with the evidence threshold lowered the ridge still gives a finite solve
    e = _update(LightEstimator(LightConfig(min_samples=1)), o)
    _finite(e)
    assert e.fallback == (m == 0)


@pytest.mark.slow
def test_million_samples():
    o = room_observations(1_000_000, LIGHT, "uniform", np.random.default_rng(1))
    t = time.perf_counter()
    e = _update(LightEstimator(LightConfig(irls_iterations=1)), o)
    _finite(e)
    assert not e.fallback and e.diagnostics["samples_used"] > 900_000
    assert e.dominant_direction @ shm.dominant_direction(LIGHT) > 0.95
    assert time.perf_counter() - t < 60


def test_all_normals_identical(rng):
    o = room_observations(2000, LIGHT, "uniform", rng, surfaces=("floor",))
    e = _update(LightEstimator(), o)
    _finite(e)
    assert e.bands == 1  # flagged: ambient only
    assert np.allclose(e.sh[1:], 0)


def test_normals_on_one_hemisphere(rng):
    n = rng.standard_normal((3000, 3))
    n[:, 1] = -np.abs(n[:, 1])  # all facing up (-y)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    P = np.zeros_like(n)
    cc = np.array([0.0, -10.0, 0.0])
    T = shm.unoccluded_transfer(n).astype(np.float32)
    col = (0.5 * (T.astype(float) @ LIGHT)).astype(np.float32)
    est = LightEstimator(LightConfig(min_view_cosine=0.0))
    e = est.update(0, col, T, P.astype(np.float32), n.astype(np.float32), cc)
    _finite(e)
    assert 2 <= e.bands <= 3
    assert e.dominant_direction @ shm.dominant_direction(LIGHT) > 0.95


def test_radiance_scaled(rng):
    o = room_observations(3000, LIGHT, "uniform", rng, quantise=False, noise=0.0)
    ref = _update(LightEstimator(LightConfig(black_level=0.0)), o)
    # 1e-6: below the black level -> flagged; with black_level 0 the estimate just scales
    lo = _update(LightEstimator(), o, colour=o.colour * np.float32(1e-6))
    _finite(lo)
    assert lo.fallback
    lo = _update(LightEstimator(LightConfig(black_level=0.0)), o, colour=o.colour * np.float32(1e-6))
    _finite(lo)
    assert not lo.fallback
    assert np.allclose(lo.sh * 1e6, ref.sh, rtol=1e-3, atol=1e-4 * np.abs(ref.sh).max())
    # 1e4: everything saturated -> flagged
    hi = _update(LightEstimator(), o, colour=o.colour * np.float32(1e4))
    _finite(hi)
    assert hi.fallback and hi.diagnostics["rejected"]["saturated"] == len(o.colour)


@pytest.mark.parametrize("value", [0.0, 1.0])
def test_black_and_saturated_frames(rng, value):
    o = room_observations(2000, LIGHT, "uniform", rng)
    est = LightEstimator()
    good = _update(est, o)
    e = _update(est, o, colour=np.full_like(o.colour, value))
    _finite(e)
    assert e.diagnostics["samples_used"] == 0 and e.fallback
    e = _update(LightEstimator(), o, colour=np.full_like(o.colour, value))
    _finite(e)
    assert e.fallback
    assert good.diagnostics["samples_used"] > 0


def test_float32_and_float64_inputs_agree(rng):
    o = room_observations(3000, LIGHT, "varied", rng)
    a = _update(LightEstimator(), o)
    e = LightEstimator().update(0, o.colour.astype(np.float64), o.T.astype(np.float64),
                                o.points.astype(np.float64), o.normals.astype(np.float64),
                                o.camera_centre)
    assert np.allclose(a.sh, e.sh, rtol=DTYPE_RTOL, atol=DTYPE_RTOL * np.abs(a.sh).max())


@pytest.mark.parametrize("which", ["colour", "T", "points", "normals", "hint"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_rows_dropped(rng, which, bad):
    o = room_observations(2000, LIGHT, "varied", rng)
    rows = rng.choice(len(o.colour), 50, replace=False)
    arrs = {"colour": o.colour.copy(), "T": o.T.copy(), "points": o.points.copy(),
            "normals": o.normals.copy(), "hint": o.albedo.copy()}
    arrs[which][rows, rng.integers(0, arrs[which].shape[1], len(rows))] = bad
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        e = LightEstimator().update(0, arrs["colour"], arrs["T"], arrs["points"], arrs["normals"],
                                    o.camera_centre, cluster_hint=arrs["hint"])
    _finite(e)
    keep = np.setdiff1d(np.arange(len(o.colour)), rows)
    if which == "hint":  # a bad hint row keeps its sample (the observed colour clusters it)
        assert e.diagnostics["rejected"]["nonfinite"] == 0
        return
    assert e.diagnostics["rejected"]["nonfinite"] == 50
    ref = LightEstimator().update(0, o.colour[keep], o.T[keep], o.points[keep], o.normals[keep],
                                  o.camera_centre, cluster_hint=o.albedo[keep])
    assert np.allclose(e.sh, ref.sh, rtol=ROUNDING_RTOL, atol=1e-12)


def test_duplicate_rows(rng):
    o = room_observations(2000, LIGHT, "uniform", rng)
    a = _update(LightEstimator(), o)
    d = lambda x: np.concatenate([x, x])  # noqa: E731
    b = LightEstimator().update(0, d(o.colour), d(o.T), d(o.points), d(o.normals), o.camera_centre)
    _finite(b)
    assert np.allclose(a.sh, b.sh, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("kind", ["band0_only", "identical_rows", "zero"])
def test_rank_deficient_transfer(rng, kind):
    o = room_observations(2000, LIGHT, "uniform", rng)
    T = o.T.copy()
    if kind == "band0_only":
        T[:, 1:] = 0
    elif kind == "identical_rows":
        T[:] = T[0]
    else:
        T[:] = 0
    e = LightEstimator().update(0, o.colour, T, o.points, o.normals, o.camera_centre)
    _finite(e)
    if kind != "zero":
        assert e.bands == 1
    else:
        assert e.fallback or e.bands == 1


@pytest.mark.slow
def test_ten_thousand_frames_no_drift():
    """Small frames (64 samples), fast settings: the estimate stays on the truth, the memory and
    the accumulated sums stay bounded, no overflow, no drift of the gain."""
    cfg = LightConfig(irls_iterations=0, als_iterations=1, albedo_clusters=1, min_samples=16)
    est = LightEstimator(cfg)
    rng = np.random.default_rng(7)
    pool = [room_observations(64, LIGHT, "uniform", rng) for _ in range(50)]
    dt = shm.dominant_direction(LIGHT)
    first = None
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for f in range(10_000):
            o = pool[f % len(pool)]
            e = est.update(f, o.colour, o.T, o.points, o.normals, o.camera_centre)
            if f == 200:
                first = e.sh.copy()
    _finite(e)
    assert e.dominant_direction @ dt > 0.95
    assert np.abs(e.sh - first).max() < 0.02 * np.abs(first).max()
    assert abs(e.gain - 1.0) < 0.02
    assert e.diagnostics["memory_frames"] <= 1.0 / (1.0 - cfg.forgetting) + 1e-6
    assert np.all(np.isfinite(est.hist.A)) and est.hist.n.sum() < 64 * 20
