"""Evaluation metrics (paper section 5), pure numpy: how the AR images differ (`image`), how the
estimated light differs from the truth (`light`), how good the tracked trajectory is
(`trajectory`: ATE, RPE), and the speed-quality trade-off (`pareto`). The names below are the
metrics the evaluation and the benchmarks use."""

from core.metrics.image import (
    FLIP_THRESHOLD,
    abs_diff,
    differs,
    flip_map,
    flip_stats,
    image_change,
    msad,
    quality,
    region_mask,
    sad,
)
from core.metrics.light import (
    DIFFUSE_BANDS,
    ENVMAP_SIZE,
    FLICKER_SETTLED,
    band_limited,
    bands_used,
    dominant_directions,
    dot_stats,
    envmap,
    envmap_error,
    envmap_error_floor,
    envmap_errors,
    follow_terms,
    frames_to_follow,
    frames_to_settle,
    irradiance_error,
    irradiance_errors,
    irradiance_sh,
    light_switches,
    settled_flicker,
    sh_intensity,
    sh_irradiance,
    sh_relative_change,
)
from core.metrics.pareto import pareto_front
from core.metrics.trajectory import ate, rpe, umeyama

__all__ = [
    "DIFFUSE_BANDS", "ENVMAP_SIZE", "FLICKER_SETTLED", "FLIP_THRESHOLD", "abs_diff", "ate",
    "band_limited", "bands_used", "differs", "dominant_directions", "dot_stats", "envmap",
    "envmap_error", "envmap_error_floor", "envmap_errors", "flip_map", "flip_stats",
    "follow_terms", "frames_to_follow", "frames_to_settle", "image_change", "irradiance_error",
    "irradiance_errors", "irradiance_sh", "light_switches", "msad", "pareto_front", "quality",
    "region_mask", "rpe", "sad", "settled_flicker", "sh_intensity", "sh_irradiance",
    "sh_relative_change", "umeyama",
]
