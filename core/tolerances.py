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
    #: evaluation: an AR pixel "differs" from the camera pixel when any channel differs by more
    #: than this, 8-bit levels (ratio rendering in float32 + sRGB rounding moves unaffected pixels
    #: by up to 1 level).
    eval_differs_levels: int = 1
    #: evaluation: relative floor of SH norms in relative-change ratios (a dark light would
    #: otherwise turn noise into huge relative changes).
    eval_sh_norm_floor: float = 1e-6
    #: renderer: a virtual fragment is hidden only when the real raycast depth is nearer by more
    #: than this, metres (raycast depth noise; keeps objects resting on a real floor visible at
    #: the contact).
    render_occlusion_margin: float = 0.005
    #: renderer: joint-bilateral weight sum (of at most 1 per tap) below which a pixel's upsampled
    #: shading is "unknown" (no grid sample on the same surface nearby) and a fallback is used.
    render_upsample_weight_min: float = 1e-3


TOL = Tolerances()
