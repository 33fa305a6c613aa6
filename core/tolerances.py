"""Named tolerances used by code and tests, each with its reason (one place, no bare epsilons)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Tolerances:
    #: smallest vector norm treated as a direction; below it a normal is "zero" (float32 noise).
    unit_norm_min: float = 1e-6
    #: denominator floor for differential-rendering ratios (L·T_real), linear radiance units.
    ratio_denominator_min: float = 1e-4
    #: depth values above this are treated as invalid sensor readings, metres.
    depth_max_valid: float = 20.0
    #: depth values below this are treated as invalid sensor readings, metres.
    depth_min_valid: float = 0.05
    #: relative tolerance for "matrix is a rigid transform" checks (float32 poses from files).
    rigid_rtol: float = 1e-4


TOL = Tolerances()
