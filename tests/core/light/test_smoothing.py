"""Output smoothing of the light (core.light.smoothing.AdaptiveSmoother): an exponential smoother on a
still signal, a pass-through on a moving or jumping one."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

from core.light.smoothing import AdaptiveSmoother


def _run(sm, xs):
    out = [sm(x) for x in xs]
    return np.array([o[0] for o in out]), np.array([o[1] for o in out])


def test_still_signal_is_an_exponential_smoother(rng):
    """Within `near` the smoother is the exponential smoother y_f = y_{f-1} + w (x_f - y_{f-1})
    started at x_0: against scipy's lfilter of the same recursion. White noise of std s then
    steps by w / sqrt(2 - w) times the input's steps (0.149 for w = 0.2)."""
    base = rng.standard_normal((16, 3))
    xs = base[None] * (1 + 0.001 * rng.standard_normal((3000, 16, 3)))
    y, a = _run(AdaptiveSmoother(0.2, 0.02, 0.05), xs)
    assert a[0] == 1.0 and np.all(a[1:] == 0.2)
    flat = xs.reshape(len(xs), -1)
    ref, _ = lfilter([0.2], [1.0, -0.8], flat[1:], axis=0, zi=0.8 * flat[:1])
    np.testing.assert_allclose(y[1:].reshape(len(xs) - 1, -1), ref, rtol=0, atol=1e-12)
    ratio = np.linalg.norm(np.diff(y, axis=0)) / np.linalg.norm(np.diff(xs, axis=0))
    assert abs(ratio - 0.2 / np.sqrt(1.8)) < 0.01, ratio
    np.testing.assert_allclose(y[100:].mean(0), base, rtol=0, atol=2e-4 * np.abs(base).max())


def test_jump_beyond_far_passes_through():
    x0 = np.ones((16, 3))
    sm = AdaptiveSmoother(0.2, 0.02, 0.05)
    sm(x0)
    y, a = sm(1.1 * x0)  # relative departure 0.1 > far
    assert a == 1.0 and np.array_equal(y, 1.1 * x0)
    y, a = sm(1.135 * x0)  # 0.035 / 1.1 = 0.0318: between near and far, weight linear in it
    r = 0.035 / 1.1
    assert a == pytest.approx(0.2 + 0.8 * (r - 0.02) / 0.03)
    np.testing.assert_allclose(y, (1.1 + a * 0.035) * x0)


def test_steady_ramp_lags_where_weight_times_departure_is_the_speed():
    """A signal growing by v = 3 % per frame: in the steady state the output grows at the same
    rate, so a(r) r = v for its departure r from the last output; with (0.2, 0.02, 0.05) r =
    0.0403 and the output is the input of 0.34 frames before (the exponential smoother of weight
    0.2 alone: r = 0.15, 3.7 frames)."""
    v = 0.03
    xs = [np.full((16, 3), (1 + v) ** f) for f in range(200)]
    y, a = _run(AdaptiveSmoother(0.2, 0.02, 0.05), xs)
    r = np.linalg.norm(xs[-1] - y[-2]) / np.linalg.norm(y[-2])
    r_ss = (-(0.2 - 0.8 * 0.02 / 0.03) + np.sqrt((0.2 - 0.8 * 0.02 / 0.03) ** 2
                                                 + 4 * 0.8 / 0.03 * v)) / (2 * 0.8 / 0.03)
    assert r == pytest.approx(r_ss, rel=0.02)
    assert 0.04 < r_ss < 0.041
    lag = np.log(xs[-1][0, 0] / y[-1][0, 0]) / np.log(1 + v)
    assert 0.3 < lag < 0.4, lag


def test_weight_one_reset_and_bad_input():
    rng = np.random.default_rng(0)
    xs = rng.standard_normal((5, 16, 3))
    y, a = _run(AdaptiveSmoother(1.0, 0.02, 0.05), xs)
    assert np.array_equal(y, xs) and np.all(a == 1.0)
    sm = AdaptiveSmoother(0.2, 0.02, 0.05)
    sm(xs[0])
    bad = xs[1].copy()
    bad[3, 1] = np.nan
    y, a = sm(bad)  # a non-finite input passes (the estimator replaces it) and forgets the past
    assert a == 1.0 and sm.x is None
    y, a = sm(xs[2])
    assert a == 1.0 and np.array_equal(y, xs[2])
    sm.reset()
    assert np.array_equal(sm(xs[3])[0], xs[3])
    for args in ((0.0, 0.02, 0.05), (1.5, 0.02, 0.05), (0.2, 0.05, 0.05), (0.2, -0.1, 0.05)):
        with pytest.raises(ValueError, match="AdaptiveSmoother"):
            AdaptiveSmoother(*args)
