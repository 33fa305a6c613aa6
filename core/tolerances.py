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
    #: plausible focal lengths, in image widths (fx) and heights (fy): 0.05 is a 170-degree field
    #: of view, 20 a 3-degree one. Outside, the intrinsics are a typo or the wrong unit, and every
    #: frame would be lost or every ray degenerate.
    focal_min_per_side: float = 0.05
    focal_max_per_side: float = 20.0
    #: smallest voxel the TSDF takes, metres: below a millimetre a room needs billions of voxels
    #: (minutes a frame) and no depth sensor measures that finely.
    voxel_size_min: float = 0.001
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
    #: synthetic frames vs brute-force re-render (linear radiance): |mean error| bound. Sensor noise
    #: is zero-mean; what remains is vertex interpolation and 1024- vs 1024-ray quadrature bias.
    synth_shading_bias: float = 0.003
    #: median |error| bound: colour noise std <= 0.0092 (median |N| = 0.67 std) plus half an sRGB
    #: 8-bit step (<= 0.0045 linear at 0.8) plus quadrature noise of two ray sets (~0.002).
    synth_shading_median: float = 0.01
    #: a pixel is an outlier above this |error| (5 noise std + quantisation); contact lines where
    #: interpolation crosses an occluder are the expected outliers.
    synth_shading_outlier: float = 0.05
    #: allowed fraction of outlier pixels (measured 0.2 % at 80x60).
    synth_shading_outlier_frac: float = 0.01


TOL = Tolerances()
