"""The `auto` operating point: pick image spacing n and interleave k per frame to hold a frame-time
budget at the best quality the measured Pareto front allows (the paper has fixed presets only).

The front (from benchmarks/bench_sweep.py or from the evaluation's own preset runs) is a list of
`FrontPoint`s sorted by frame time, quality increasing along it. `AutoPreset` is a feedback
controller over that list:

- it keeps an exponential moving average of the measured frame time at the current point and a
  calibration factor s = measured / front time there (the front was measured on another machine
  or under another load; relative times transfer better than absolute ones);
- above budget x (1 + hysteresis) it jumps down to the best point predicted (s x front time) to
  fit the budget; below the budget it moves up to the best point predicted to fit;
- after every switch it waits `cooldown` frames (caches refill, the moving average restarts)
  before judging again; a point it had to leave because it was too slow is barred for a back-off
  time that doubles each time it happens again (exponential back-off), so a model error never
  makes it oscillate for long.

Use: `auto = AutoPreset(front, budget_ms)`, then per frame `result = auto.step(pipeline, frame)`
(calls `pipeline.step` and `pipeline.set_method(...)`, which takes effect on the next frame), or
`auto.update(frame_ms)` -> MethodConfig when driving the pipeline yourself.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.config import MethodConfig, get_method
from core.metrics import pareto_front


@dataclass(frozen=True)
class FrontPoint:
    """One measured operating point."""

    #: image spacing n, pixels.
    spacing: int
    #: interleave k (visibility subsets).
    interleave: int
    #: median frame time measured for this point, ms.
    frame_ms: float
    #: image quality against RM over the affected region, % (100 = RM).
    quality: float
    #: dense adaptive samples on.
    adaptive: bool = True
    #: rays N.
    rays: int = 81
    #: maximum ray length, metres.
    max_ray_length: float = 0.10

    def method(self, base: MethodConfig | None = None) -> MethodConfig:
        """The MethodConfig for this point, other fields from `base` (default ART4)."""
        base = get_method("ART4") if base is None else base
        m = dataclasses.replace(
            base,
            name=f"auto-n{self.spacing}k{self.interleave}",
            spacing=int(self.spacing),
            interleave=int(self.interleave),
            adaptive=bool(self.adaptive),
            rays=int(self.rays),
            max_ray_length=float(self.max_ray_length),
        )
        m.validate(f"auto preset point {m.name}")
        return m


def front_from_points(points: Sequence[FrontPoint]) -> list[FrontPoint]:
    """The Pareto-optimal subset (lower frame time and higher quality), sorted by time."""
    if not points:
        raise ValueError("no operating points to build a front from")
    idx = pareto_front([p.frame_ms for p in points], [p.quality for p in points])
    return [points[i] for i in idx]


def save_front(points: Sequence[FrontPoint], path: str | Path) -> None:
    Path(path).write_text(json.dumps([dataclasses.asdict(p) for p in points], indent=1))


def load_front(path: str | Path) -> list[FrontPoint]:
    """Read a front JSON (list of FrontPoint fields) and keep its Pareto-optimal points."""
    data = json.loads(Path(path).read_text())
    return front_from_points([FrontPoint(**d) for d in data])


class AutoPreset:
    """Feedback controller over a Pareto front (see the module docstring).

    front : FrontPoints (made Pareto-optimal and time-sorted here); budget_ms : frame-time budget,
    ms; hysteresis : relative band above the budget tolerated before moving down; smoothing :
    EMA weight of the newest frame time (0..1]; cooldown : frames to wait after a switch;
    backoff : initial bar, frames, on a point left for being too slow (doubles per repeat);
    start : initial front index (default: the fastest point, the safe start).
    """

    def __init__(
        self,
        front: Sequence[FrontPoint],
        budget_ms: float,
        hysteresis: float = 0.1,
        smoothing: float = 0.3,
        cooldown: int = 3,
        backoff: int = 30,
        start: int | None = None,
        base: MethodConfig | None = None,
    ):
        if not budget_ms > 0:
            raise ValueError(f"budget_ms must be > 0, got {budget_ms}")
        if not 0 <= hysteresis < 1:
            raise ValueError(f"hysteresis must be in [0, 1), got {hysteresis}")
        if not 0 < smoothing <= 1:
            raise ValueError(f"smoothing must be in (0, 1], got {smoothing}")
        if cooldown < 0 or backoff < 0:
            raise ValueError("cooldown and backoff must be >= 0 frames")
        self.front = front_from_points(list(front))
        self.times = np.array([p.frame_ms for p in self.front], dtype=np.float64)
        if np.any(self.times <= 0):
            raise ValueError("front frame times must be > 0 ms")
        self.budget_ms = float(budget_ms)
        self.hysteresis = hysteresis
        self.smoothing = smoothing
        self.cooldown = cooldown
        self.backoff = backoff
        self.base = base
        self.index = 0 if start is None else int(start)
        if not 0 <= self.index < len(self.front):
            raise ValueError(f"start index {start} outside the front (0..{len(self.front) - 1})")
        self.scale = 1.0  # measured / front time
        self._ema: float | None = None
        self._since_switch = 0
        self._frame = 0
        self._barred_until = np.zeros(len(self.front), dtype=np.int64)
        self._bar_len = np.full(len(self.front), backoff, dtype=np.int64)
        #: per frame: (front index used, measured frame ms).
        self.history: list[tuple[int, float]] = []

    # -- state
    @property
    def current(self) -> FrontPoint:
        return self.front[self.index]

    @property
    def method(self) -> MethodConfig:
        return self.current.method(self.base)

    def predicted_ms(self) -> np.ndarray:
        """(P,) frame times predicted for every front point, ms (front times x calibration)."""
        return self.times * self.scale

    def _best_fitting(self) -> int:
        """Highest-quality point predicted within the budget, never past a barred one (points
        beyond a too-slow point are slower still); the fastest point when none fits."""
        ok = (self.predicted_ms() <= self.budget_ms) & (self._barred_until <= self._frame)
        ok[0] = True  # the fastest point is always allowed: nothing faster to fall back to
        return int(np.cumprod(ok).sum()) - 1

    # -- control
    def update(self, frame_ms: float) -> MethodConfig:
        """Feed the measured time of the frame just run (at `current`); returns the method for the
        next frame."""
        if not np.isfinite(frame_ms) or frame_ms < 0:
            raise ValueError(f"frame time must be finite and >= 0 ms, got {frame_ms}")
        self.history.append((self.index, float(frame_ms)))
        self._frame += 1
        self._since_switch += 1
        if self._since_switch <= self.cooldown:  # caches refill, timing not yet representative
            return self.method
        a = self.smoothing
        self._ema = frame_ms if self._ema is None else a * frame_ms + (1 - a) * self._ema
        self.scale = self._ema / self.times[self.index]
        target = self.index
        if self._ema > self.budget_ms * (1 + self.hysteresis):
            down = self._best_fitting()
            target = min(down, self.index - 1) if self.index > 0 else 0
            if target != self.index:  # leaving for being too slow: bar this point for a while
                self._barred_until[self.index] = self._frame + self._bar_len[self.index]
                self._bar_len[self.index] *= 2
        elif self._ema <= self.budget_ms:
            target = max(self._best_fitting(), self.index)
        if target != self.index:
            self.index = target
            self._ema = None
            self._since_switch = 0
        return self.method

    def step(self, pipeline, frame):
        """Run one frame on `pipeline` at the current point, feed its total time back and set the
        method for the next frame. Returns the FrameResult."""
        if not self.history:
            pipeline.set_method(self.method)
        result = pipeline.step(frame)
        before = self.index
        m = self.update(float(result.ms["total"]))
        if self.index != before:
            pipeline.set_method(m)
        return result
