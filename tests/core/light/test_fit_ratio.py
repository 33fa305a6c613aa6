"""core.light.fit.solve's albedo ratio bound (light.albedo_ratio_max): off it leaves the fit as it
was, on it keeps every cluster's albedo within the bound of the brightest's, per channel."""

from __future__ import annotations

import numpy as np

from core.light import fit


def _stats(rng, albedos, n=400, nb=9):
    """ClusterStats-like sums for clusters of the given albedos (k, 3) under one random light."""
    light = np.abs(rng.normal(size=(nb, 3))) * np.linspace(1.0, 0.2, nb)[:, None]
    A, b, S = [], [], []
    for a in albedos:
        T = rng.normal(size=(n, nb))
        T[:, 0] = np.abs(T[:, 0]) + 2.0
        c = np.asarray(a) * (T @ light) * (1 + 0.01 * rng.normal(size=(n, 3)))
        A.append(T.T @ T)
        b.append(T.T @ c)
        S.append((c * c).sum(0))
    return np.array(A), np.array(b), np.array(S)


def _solve(A, b, S, ratio_max):
    k, nb = A.shape[0], A.shape[1]
    a0 = np.full((k, 3), 0.5)
    reg = np.diag(np.r_[0.0, np.full(nb - 1, 1e-4)])
    return fit.solve(A, b, S, a0, a0.copy(), np.full(k, 1e-6), reg, np.ones(k), 0.5, 8,
                     ratio_max=ratio_max)


def test_ratio_bound_holds_and_off_is_the_plain_fit():
    rng = np.random.default_rng(4)
    true = np.array([[0.8, 0.7, 0.6], [0.02, 0.03, 0.025], [0.4, 0.4, 0.4]])
    A, b, S = _stats(rng, true)
    l0, a0, _, _ = _solve(A, b, S, 0.0)
    # unbounded: the true ratios (40, 23, 24) come back within a few per cent
    assert np.allclose(a0[0] / a0[1], true[0] / true[1], rtol=0.05)
    for R in (8.0, 3.0):
        _, a, _, _ = _solve(A, b, S, R)
        ratio = a.max(0) / a.min(0)
        assert np.all(ratio <= R * (1 + 1e-9)), (R, ratio)
        assert np.all(ratio >= 0.9 * R)  # the dark cluster sits at the bound, not above it
    # a bound the data never reach changes nothing
    l1, a1, _, _ = _solve(A, b, S, 1000.0)
    assert np.allclose(a1, a0) and np.allclose(l1, l0)
