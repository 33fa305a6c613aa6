"""What the per-frame commands (`play`, `estimate`, `demo`, `live`, `track`) share: the frame range
they run, their progress bar, and the summary they print."""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from app.errors import UserError


def progress_bar(total: int, desc: str) -> tqdm:
    """A progress bar counting frames."""
    return tqdm(total=total, desc=desc, unit="frame", dynamic_ncols=True)


def frame_range(source, start: int, count: int | None) -> int:
    """How many frames a run from `start` takes (all the rest when count is None); a start outside
    the recording is a UserError."""
    n = len(source)
    if start < 0 or start >= n:
        raise UserError(f"--start {start} is outside the recording's {n} frames (0..{n - 1})")
    return n - start if count is None else max(0, min(count, n - start))


def summarise(results_ms: list[dict], states: list[str], light=None, extra=None) -> dict:
    """Median ms per stage, FPS, tracking states and the final light direction."""
    keys = sorted({k for m in results_ms for k in m})
    med = {k: float(np.median([m.get(k, 0.0) for m in results_ms])) for k in keys} if results_ms else {}
    out = {"frames": len(results_ms)}
    if "total" in med and med["total"] > 0:
        out["fps"] = 1000.0 / med["total"]
    out["median_ms"] = med
    out["states"] = {s: states.count(s) for s in sorted(set(states))}
    if light is not None:
        d = np.asarray(light.dominant_direction, dtype=float)
        out["dominant_direction"] = "(" + ", ".join(f"{v:+.3f}" for v in d) + ")"
        out["bands"] = int(light.bands)
    if extra:
        out.update(extra)
    return out


def print_summary(summary: dict) -> None:
    """One `key: value` line per entry; a dict value as `key: a=1.00, b=2.00`."""
    for k, v in summary.items():
        if isinstance(v, dict):
            print(f"{k}: " + ", ".join(f"{a}={_fmt(b)}" for a, b in v.items()))
        else:
            print(f"{k}: {_fmt(v)}")


def _fmt(v):
    return f"{v:.2f}" if isinstance(v, float) else str(v)
