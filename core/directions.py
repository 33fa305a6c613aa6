"""Visibility directions: spherical-Fibonacci sets fixed in world space, split into k interleaved
subsets that each cover the sphere (docs/DESIGN.md section 2). Functions returning (N, 3) float32 unit
vectors."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) float32 unit directions, equal-area spherical Fibonacci lattice (z from +1 to -1)."""
    if n <= 0:
        raise ValueError(f"fibonacci_sphere: n must be > 0, got {n}")
    i = np.arange(n, dtype=np.float64)
    z = 1.0 - (2.0 * i + 1.0) / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = GOLDEN_ANGLE * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1).astype(np.float32)


def _balance_subsets(dirs: np.ndarray, labels: np.ndarray, k: int, max_iter: int = 500) -> np.ndarray:
    """Deterministic pairwise-swap descent on sum_s |sum of subset s|^2 (sizes are kept).
    dirs : (N, 3) float64; labels : (N,) int -> improved labels (N,) int."""
    labels = labels.copy()
    for _ in range(max_iter):
        sums = np.stack([dirs[labels == s].sum(axis=0) for s in range(k)])
        # swapping i (in a) with j (in b): Sa' = Sa - di + dj, Sb' = Sb - dj + di
        delta = dirs[None, :, :] - dirs[:, None, :]  # [i, j] = dj - di
        Sa = sums[labels][:, None, :]  # subset of i
        Sb = sums[labels][None, :, :]  # subset of j
        old = (Sa**2).sum(-1) + (Sb**2).sum(-1)
        new = ((Sa + delta) ** 2).sum(-1) + ((Sb - delta) ** 2).sum(-1)
        gain = old - new
        gain[labels[:, None] == labels[None, :]] = -np.inf
        i, j = np.unravel_index(np.argmax(gain), gain.shape)
        if not gain[i, j] > 1e-12:
            break
        labels[i], labels[j] = labels[j], labels[i]
    return labels


@lru_cache(maxsize=64)
def _subset_labels_cached(n: int, k: int) -> np.ndarray:
    dirs = fibonacci_sphere(n).astype(np.float64)
    labels = (np.arange(n) % k).astype(np.int64)  # round robin: spread, but unbalanced for large k
    if k > 1:
        labels = _balance_subsets(dirs, labels, k)
    labels = labels.astype(np.int32)
    labels.setflags(write=False)
    return labels


def interleaved_labels(n: int, k: int) -> np.ndarray:
    """(n,) int32 subset id in 0..k-1 of each of the n Fibonacci directions.

    Starts from round robin over the Fibonacci index (each subset spread over the sphere) and
    balances by deterministic pairwise swaps minimising sum_s |Σ_{i in s} ω_i|², so that every
    subset's mean direction is short (each subset covers the whole sphere; subset sizes differ by at
    most one). Deterministic: the same (n, k) always gives the same split. Read-only array."""
    if n <= 0:
        raise ValueError(f"interleaved_labels: n must be > 0, got {n}")
    if not 1 <= k <= n:
        raise ValueError(f"interleaved_labels: k must be in 1..n ({n}), got {k}")
    return _subset_labels_cached(int(n), int(k))


def interleaved_subsets(n: int, k: int) -> list[np.ndarray]:
    """The k interleaved subsets of the n Fibonacci directions: list of k (n_s,) int32 sorted
    direction indices (see `interleaved_labels`)."""
    labels = interleaved_labels(n, k)
    return [np.flatnonzero(labels == s).astype(np.int32) for s in range(k)]


def subset_mean_lengths(n: int, k: int) -> np.ndarray:
    """(k,) float64 length of each subset's mean direction (docs/DESIGN.md section 2 asks < 0.05)."""
    d = fibonacci_sphere(n).astype(np.float64)
    return np.array([np.linalg.norm(d[s].mean(axis=0)) for s in interleaved_subsets(n, k)])
