"""Output smoothing of the estimated light that steps aside when the light moves, numpy.

The light estimator's history forgets with a fixed factor per frame (`light.forgetting`): a short
memory follows a moving light closely but lets each frame's noise through, a long one is steady
but trails a moving light and keeps stale robust weights in the fit. This smoother sits after the
fit, on what is output, and adapts its weight to how far the new estimate departs from the last
output:

    r_f = |x_f - x̂_{f-1}| / |x̂_{f-1}|                          (relative departure, Frobenius)
    a_f = weight + (1 - weight) · clip((r_f - near) / (far - near), 0, 1)
    x̂_f = x̂_{f-1} + a_f (x_f - x̂_{f-1})

A still light's estimate wanders by a few tenths of a percent per frame and stays within `near`
of the output, which then averages it over about (1 - weight) / weight frames more. A moving
light's estimate runs ahead of the output by more than `near` within a frame or two, and the
weight grows with the lead until the output moves as fast as the estimate (a steady lead r with
a(r) r = the estimate's relative change per frame; beyond `far` it is passed through); a switched
light resets the smoother (the estimator calls `reset`). The fit itself never
sees the smoothed light: its predictions, robust weights and change detection use the raw one,
so the smoothing adds no lag to them.

Not a One Euro filter (a cutoff rising with the derivative's speed): a still light's estimate
wanders rather than jitters, so its derivative does not average out, and its speed is close to
that of a slowly moving light.
"""

from __future__ import annotations

import numpy as np


class AdaptiveSmoother:
    """x̂ += a (x - x̂) with the weight a of the module docstring; one call per frame."""

    def __init__(self, weight: float, near: float, far: float):
        if not (0 < weight <= 1 and 0 <= near < far):
            raise ValueError(f"AdaptiveSmoother: need 0 < weight <= 1 and 0 <= near < far, got "
                             f"weight={weight}, near={near}, far={far}")
        self.weight = float(weight)
        self.near = float(near)
        self.far = float(far)
        self.reset()

    def reset(self) -> None:
        """Forget the past: the next input is output unchanged."""
        self.x: np.ndarray | None = None

    def __call__(self, x: np.ndarray, keep: int | None = None) -> tuple[np.ndarray, float]:
        """(smoothed x, the weight a the new input got: 1 = passed through). keep: rows of x from
        this one on are zero in the output and in the state (SH bands the fit no longer uses are
        dropped, not faded out); None = all rows kept."""
        x = np.array(x, dtype=np.float64)
        if keep is not None:
            x[keep:] = 0.0
        if not np.all(np.isfinite(x)):
            self.x = None
            return x, 1.0
        if self.x is None or self.x.shape != x.shape or self.weight >= 1:
            self.x = x
            return x.copy(), 1.0
        scale = float(np.linalg.norm(self.x))
        r = float(np.linalg.norm(x - self.x)) / scale if scale > 0 else np.inf
        a = self.weight + (1.0 - self.weight) * float(
            np.clip((r - self.near) / (self.far - self.near), 0.0, 1.0))
        self.x = self.x + a * (x - self.x)
        if keep is not None:
            self.x[keep:] = 0.0
        return self.x.copy(), a
