"""The frame-source interface every recording and live sensor implements, and the warning for a
recording that is off but still readable.

A source yields `RGBDFrame`s: color (H, W, 3) uint8 sRGB, depth (H, W) float32 metres with
0 = invalid, timestamp in seconds as recorded, the source's intrinsics, and when the source has
them the world_from_camera pose, the ground-truth SH light (16, 3) and the exposure.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from core.frames import Intrinsics, RGBDFrame


class RecordingWarning(UserWarning):
    """Something about a recording is off but it can still be read (message says what)."""


class FrameSource:
    """A sequence of RGBDFrames (recordings; live sensors subclass it too).

    Subclasses set `self._intrinsics`, `self._timestamps` ((n,) float64 s), `format` and implement
    `_load(i) -> RGBDFrame`. Indexing is positional (0 .. len-1); `frame.index` is the frame's
    index in its source (the native layout's frames.txt index, the TUM/Redwood pair number).
    """

    format: str = "unknown"

    def __init__(self) -> None:
        self._intrinsics: Intrinsics | None = None
        self._timestamps = np.zeros(0, dtype=np.float64)
        self.path: Path | None = None
        #: human-readable remarks about how the source was read (e.g. invented timestamps).
        self.notes: list[str] = []

    # -- contract -------------------------------------------------------------------------------
    @property
    def intrinsics(self) -> Intrinsics:
        return self._intrinsics

    @property
    def timestamps(self) -> np.ndarray:
        """(n,) float64 seconds as recorded."""
        return self._timestamps

    @property
    def has_poses(self) -> bool:
        return False

    @property
    def has_light(self) -> bool:
        return False

    def __len__(self) -> int:
        return len(self._timestamps)

    def __getitem__(self, i: int) -> RGBDFrame:
        n = len(self)
        if not isinstance(i, (int, np.integer)):
            raise TypeError(f"frame index must be an int, got {type(i).__name__}")
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"frame {i} out of range (recording has {n} frames)")
        return self._load(int(i))

    def _load(self, i: int) -> RGBDFrame:  # pragma: no cover - abstract
        raise NotImplementedError

    def __iter__(self) -> Iterator[RGBDFrame]:
        return self.frames()

    def frames(
        self, start: int = 0, count: int | None = None, loop: bool = False, realtime: bool = False
    ) -> Iterator[RGBDFrame]:
        """Frames start .. start+count-1 (positions); `loop` repeats that range forever; `realtime`
        paces the frames at their recorded timestamps (a frame that is late is not dropped;
        timestamps that go backwards count as no delay)."""
        n = len(self)
        if start < 0 or (n and start >= n) or (not n and start):
            raise IndexError(f"start {start} out of range (recording has {n} frames)")
        if count is not None and count < 0:
            raise ValueError(f"count must be >= 0, got {count}")
        stop = n if count is None else min(n, start + count)
        if stop <= start:
            return
        # monotone schedule: recorded times with backward steps flattened
        sched = np.maximum.accumulate(self.timestamps[start:stop]) if realtime else None
        while True:
            t0 = time.monotonic()
            for k, i in enumerate(range(start, stop)):
                if realtime:
                    wait = t0 + (sched[k] - sched[0]) - time.monotonic()
                    if wait > 0:
                        time.sleep(wait)
                yield self[i]
            if not loop:
                return

    def close(self) -> None:
        """Release resources (files, devices). Recordings hold none between frames."""

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.format} {self.path} frames={len(self)}>"
