"""core.directions: Fibonacci directions, interleaved subsets that each cover the sphere, and the
81-direction quadrature of the unoccluded transfer against the closed form."""

from __future__ import annotations

import numpy as np
import pytest

from core.directions import (
    fibonacci_sphere,
    interleaved_labels,
    interleaved_subsets,
    subset_mean_lengths,
)
from core.light import sh
from core.transfer.sampler import transfer_from_visibility

#: docs/DESIGN.md section 2: each subset's mean direction must be shorter than this.
SUBSET_MEAN_MAX = 0.05
#: issue 4: unoccluded transfer, 81 directions vs closed form, relative L2 of the 16-vector.
UNOCC_MEAN_REL = 0.015
UNOCC_WORST_REL = 0.025


@pytest.mark.parametrize("k", [1, 2, 4, 8])
def test_subsets_cover_the_sphere(k):
    assert subset_mean_lengths(81, k).max() < SUBSET_MEAN_MAX


def test_every_kth_index_fails_at_8_but_balanced_split_passes():
    d = fibonacci_sphere(81).astype(np.float64)
    naive = max(np.linalg.norm(d[i::8].mean(axis=0)) for i in range(8))
    assert naive > 0.4  # docs/DESIGN.md: 0.52
    assert subset_mean_lengths(81, 8).max() < SUBSET_MEAN_MAX


@pytest.mark.parametrize("n,k", [(81, 1), (81, 4), (81, 8), (64, 3), (10, 10)])
def test_subsets_partition_and_are_balanced(n, k):
    subs = interleaved_subsets(n, k)
    assert len(subs) == k
    allidx = np.concatenate(subs)
    assert np.array_equal(np.sort(allidx), np.arange(n))
    sizes = [len(s) for s in subs]
    assert max(sizes) - min(sizes) <= 1
    # deterministic
    assert np.array_equal(interleaved_labels(n, k), interleaved_labels(n, k))


def test_labels_read_only_and_bad_input():
    lab = interleaved_labels(81, 4)
    with pytest.raises(ValueError):
        lab[0] = 1
    with pytest.raises(ValueError):
        interleaved_labels(81, 0)
    with pytest.raises(ValueError):
        interleaved_labels(81, 82)
    with pytest.raises(ValueError):
        fibonacci_sphere(0)


def test_unoccluded_transfer_matches_closed_form(rng):
    n = rng.normal(size=(1000, 3))
    n = (n / np.linalg.norm(n, axis=1, keepdims=True)).astype(np.float32)
    T = transfer_from_visibility(n, fibonacci_sphere(81), None).astype(np.float64)
    C = sh.unoccluded_transfer(n.astype(np.float64))
    rel = np.linalg.norm(T - C, axis=1) / np.linalg.norm(C, axis=1)
    assert rel.mean() <= UNOCC_MEAN_REL, rel.mean()
    assert rel.max() <= UNOCC_WORST_REL, rel.max()


def test_directions_unit_and_float32():
    d = fibonacci_sphere(81)
    assert d.dtype == np.float32 and d.shape == (81, 3)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6)
