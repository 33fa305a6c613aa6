"""The speed-quality trade-off: which operating points no other beats on both."""

from __future__ import annotations

import numpy as np

from core.frames import check_same_shape


def pareto_front(times: np.ndarray, qualities: np.ndarray) -> np.ndarray:
    """Indices of the Pareto-optimal points (lower time and higher quality are better), sorted
    by time ascending; quality then strictly increases along the front. (P,), (P,) -> (Q,)."""
    t = np.asarray(times, dtype=np.float64)
    q = np.asarray(qualities, dtype=np.float64)
    check_same_shape(t, q, "time and quality arrays")
    order = np.lexsort((-q, t))  # by time, ties: best quality first
    front, best = [], -np.inf
    for i in order:
        if q[i] > best:
            front.append(int(i))
            best = q[i]
    return np.array(front, dtype=np.int64)
