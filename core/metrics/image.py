"""Image metrics for the evaluation (the paper's section 5), pure numpy: how the AR images differ.

Images are (H, W, 3) uint8 sRGB, masks (H, W) bool; differences are in 8-bit levels (0..255) of
the sRGB-encoded images, as the paper compares the displayed AR images.

- `sad`, `msad`: sum of absolute differences per frame; median over frames (the paper's MSAD).
- `quality`: 100 % x (1 - mean absolute difference / 255) over a mask (100 % = identical).
- `region_mask`: the region affected by virtual content (dilated virtual pixels plus pixels where
  either AR image differs from the camera image).
- `flip_map`, `flip_stats`: NVIDIA FLIP (LDR) mean error and fraction of pixels above a threshold.
- `image_change`: frame-to-frame change of the AR image (flicker).
"""

from __future__ import annotations

import flip_evaluator
import numpy as np

from core.frames import check_same_shape, check_shape
from core.masks import dilate
from core.tolerances import TOL

#: FLIP visibility threshold. FLIP errors lie in [0, 1]; 0.1 is well above what 8-bit rounding and
#: +-2 levels of noise produce (tests/core/metrics/test_metrics.py checks: no pixel above it), while a visible
#: shadow edge or shading change of ~10 levels in mid grey gives errors of 0.1..0.3. The fraction
#: above it stands in for the paper's "probability of detection > 75 %" columns of HDR-VDP-2.
FLIP_THRESHOLD = 0.1


def _img(name: str, a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    check_shape(name, a, (None, None, 3))
    if a.dtype != np.uint8:
        raise ValueError(f"{name} must be uint8 sRGB, got {a.dtype}")
    return a


def abs_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a, b : (H, W, 3) uint8 -> (H, W, 3) int16 absolute differences, 8-bit levels."""
    a, b = _img("a", a), _img("b", b)
    check_same_shape(a, b, "images")
    return np.abs(a.astype(np.int16) - b.astype(np.int16))


def sad(a: np.ndarray, b: np.ndarray) -> int:
    """Sum of absolute differences over all pixels and channels, 8-bit levels (int)."""
    return int(abs_diff(a, b).sum(dtype=np.int64))


def msad(per_frame_sad: np.ndarray) -> float:
    """Median over frames of per-frame SAD values (F,) -> float (the paper's MSAD)."""
    v = np.asarray(per_frame_sad, dtype=np.float64)
    if v.ndim != 1 or len(v) == 0:
        raise ValueError(f"msad needs a non-empty (F,) array, got shape {v.shape}")
    return float(np.median(v))


def quality(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Normalised quality 100 % x (1 - mean |a - b| / 255) over `mask` (H, W) bool (None = all).

    Returns 100.0 for identical images and for an empty mask (nothing affected, nothing wrong).
    """
    d = abs_diff(a, b)
    if mask is None:
        return float(100.0 * (1.0 - d.mean(dtype=np.float64) / 255.0))
    mask = np.asarray(mask, dtype=bool)
    check_shape("mask", mask, d.shape[:2])
    n = int(mask.sum())
    if n == 0:
        return 100.0
    return float(100.0 * (1.0 - d[mask].mean(dtype=np.float64) / 255.0))


def differs(ar: np.ndarray, camera: np.ndarray, levels: int | None = None) -> np.ndarray:
    """(H, W) bool: pixels where any channel of `ar` differs from `camera` by more than `levels`
    8-bit levels (default TOL.eval_differs_levels)."""
    levels = TOL.eval_differs_levels if levels is None else levels
    return abs_diff(ar, camera).max(axis=2) > levels


def region_mask(
    virtual_mask: np.ndarray,
    camera: np.ndarray,
    ars: tuple[np.ndarray, ...] | list[np.ndarray],
    radius: int | None = None,
) -> np.ndarray:
    """Region affected by virtual content: virtual pixels dilated by `radius` (default ~1/80 of the
    width, at least 2 px) OR pixels where any of the AR images `ars` differs from the camera image.

    virtual_mask : (H, W) bool; camera : (H, W, 3) uint8; ars : AR images (H, W, 3) uint8.
    """
    camera = _img("camera", camera)
    vm = np.asarray(virtual_mask, dtype=bool)
    check_shape("virtual_mask", vm, camera.shape[:2])
    r = max(2, round(camera.shape[1] / 80)) if radius is None else radius
    m = dilate(vm, r)
    for a in ars:
        m |= differs(a, camera)
    return m


def flip_map(reference: np.ndarray, test: np.ndarray) -> np.ndarray:
    """LDR FLIP error map (H, W) float32 in [0, 1] of uint8 sRGB images (default 67 px/degree)."""
    reference, test = _img("reference", reference), _img("test", test)
    check_same_shape(reference, test, "images")
    ref = reference.astype(np.float32) / 255.0
    tst = test.astype(np.float32) / 255.0
    err, _mean, _params = flip_evaluator.evaluate(ref, tst, "LDR", applyMagma=False)
    return np.asarray(err, dtype=np.float32).reshape(reference.shape[:2])


def flip_stats(
    reference: np.ndarray,
    test: np.ndarray,
    mask: np.ndarray | None = None,
    threshold: float = FLIP_THRESHOLD,
) -> tuple[float, float]:
    """(mean FLIP error, fraction of pixels with error > threshold) over `mask` (None = all).
    An empty mask gives (0, 0)."""
    e = flip_map(reference, test)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        check_shape("mask", mask, e.shape)
        e = e[mask]
    if e.size == 0:
        return 0.0, 0.0
    return float(e.mean(dtype=np.float64)), float((e > threshold).mean())


def image_change(prev: np.ndarray, cur: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Frame-to-frame change of the AR image: mean absolute difference in 8-bit levels over
    `mask` (None = all pixels)."""
    d = abs_diff(prev, cur)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        check_shape("mask", mask, d.shape[:2])
        if not mask.any():
            return 0.0
        d = d[mask]
    return float(d.mean(dtype=np.float64))
