"""Visibility directions: spherical-Fibonacci sets fixed in world space, split into k interleaved
subsets that each cover the sphere (DESIGN.md section 2). Functions returning (N, 3) float32 unit
vectors."""

from __future__ import annotations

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
