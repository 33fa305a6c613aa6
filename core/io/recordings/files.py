"""The reader shared by the three file layouts: `FileRecording`, a frame source over a list of
colour + depth image files (`_Entry` per frame), with the check of the depth scale and the
resolution of the intrinsics (argument or the layout's JSON file).

Frames: color (H, W, 3) uint8 sRGB, depth (H, W) float32 metres with 0 = invalid (NaN/inf/negative,
raw 0 and raw 65535 "saturated" readings, and values outside [TOL.depth_min_valid,
TOL.depth_max_valid] all become 0), timestamp in seconds as recorded, the recording's intrinsics,
and when the recording has them the world_from_camera pose, the ground-truth SH light (16, 3) and
the exposure. Depth scale is in raw units per metre: metres = raw / depth_scale.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.frames import FrameError, Intrinsics, RGBDFrame
from core.io.recordings.images import (
    DEPTH_SATURATED,
    _read_color_file,
    _read_depth_file,
    decode_depth,
)
from core.io.recordings.source import FrameSource, RecordingWarning
from core.tolerances import TOL

#: depth scales tried, in this order, when the median depth is implausible (units per metre).
CANDIDATE_DEPTH_SCALES = (1000.0, 5000.0, 1.0, 10000.0)


@dataclass
class _Entry:
    """One frame of an image-file recording."""

    index: int
    timestamp: float
    color: Path
    depth: Path
    pose: np.ndarray | None = None
    light: np.ndarray | None = None
    exposure: float | None = None
    gravity: np.ndarray | None = None


class FileRecording(FrameSource):
    """Shared reader for recordings stored as colour + depth image files (all three layouts)."""

    def __init__(
        self,
        path: Path,
        fmt: str,
        entries: list[_Entry],
        intrinsics: Intrinsics,
        depth_scale: float,
        intrinsics_source: str,
        check_scale: bool = True,
    ) -> None:
        super().__init__()
        self.path = Path(path)
        self.format = fmt
        if not (np.isfinite(depth_scale) and depth_scale > 0):
            raise FrameError(f"{path}: depth scale must be a positive number, got {depth_scale}")
        self.depth_scale = float(depth_scale)
        self._intrinsics = intrinsics
        self._intrinsics_source = intrinsics_source
        entries, missing = _drop_missing(entries)
        if missing:
            warnings.warn(
                f"{path}: {len(missing)} listed frame(s) have a missing colour or depth file and "
                f"are skipped (first: {missing[0]})",
                RecordingWarning,
                stacklevel=3,
            )
        if not entries:
            raise FrameError(f"{path}: no frames with both colour and depth files ({fmt} layout)")
        self._entries = entries
        self._timestamps = np.array([e.timestamp for e in entries], dtype=np.float64)
        self.skipped = len(missing)
        if check_scale:
            self._check_depth_scale()

    @property
    def has_poses(self) -> bool:
        return any(e.pose is not None for e in self._entries)

    @property
    def has_light(self) -> bool:
        return any(e.light is not None for e in self._entries)

    def _read_raw_depth(self, e: _Entry) -> tuple[np.ndarray, bool]:
        """-> (raw depth, is_integer)."""
        raw = _read_depth_file(e.depth, e.index)
        return raw, np.issubdtype(raw.dtype, np.integer)

    def _check_depth_scale(self) -> None:
        """Warn when the first frame's median valid depth is implausible, naming a likely scale."""
        e = self._entries[0]
        try:
            raw, is_int = self._read_raw_depth(e)
        except FrameError:
            return  # reported when that frame is read
        if not is_int:
            return  # float depth files are metres already
        v = raw[(raw > 0) & (raw != DEPTH_SATURATED)].astype(np.float64)
        if v.size == 0:
            return
        med_raw = float(np.median(v))
        med = med_raw / self.depth_scale
        lo, hi = TOL.depth_min_valid, TOL.depth_max_valid
        if lo <= med <= hi:
            return
        likely = [s for s in CANDIDATE_DEPTH_SCALES if lo <= med_raw / s <= hi]
        hint = (
            f"likely depth scale {likely[0]:g} (median {med_raw / likely[0]:.2f} m); "
            f"pass --depth-scale {likely[0]:g}"
            if likely
            else f"none of the scales {', '.join(f'{s:g}' for s in CANDIDATE_DEPTH_SCALES)} "
            "gives a plausible median"
        )
        warnings.warn(
            f"{self.path}: depth scale {self.depth_scale:g} gives a median depth of {med:.3g} m in "
            f"frame {e.index} ({e.depth.name}), outside [{lo}, {hi}] m; {hint}",
            RecordingWarning,
            stacklevel=4,
        )

    def _load(self, i: int) -> RGBDFrame:
        e = self._entries[i]
        color = _read_color_file(e.color, e.index)
        raw, is_int = self._read_raw_depth(e)
        if color.shape[:2] != raw.shape[:2]:
            raise FrameError(
                f"frame {e.index}: colour {e.color} is {color.shape[1]}x{color.shape[0]} but depth "
                f"{e.depth} is {raw.shape[1]}x{raw.shape[0]}"
            )
        K = self._intrinsics
        if color.shape[:2] != (K.height, K.width):
            raise FrameError(
                f"frame {e.index}: image {e.color} is {color.shape[1]}x{color.shape[0]} but the "
                f"intrinsics ({self._intrinsics_source}) are for {K.width}x{K.height}"
            )
        depth = decode_depth(raw, self.depth_scale if is_int else 1.0)
        return RGBDFrame(
            color=color,
            depth=depth,
            timestamp=float(e.timestamp),
            intrinsics=K,
            index=e.index,
            world_from_camera=None if e.pose is None else e.pose.copy(),
            light=None if e.light is None else e.light.copy(),
            exposure=e.exposure,
            gravity=None if e.gravity is None else e.gravity.copy(),
            meta={"color_file": str(e.color), "depth_file": str(e.depth), "format": self.format},
        )


def _drop_missing(entries: list[_Entry]) -> tuple[list[_Entry], list[str]]:
    keep, missing = [], []
    for e in entries:
        absent = [p for p in (e.color, e.depth) if not p.is_file()]
        if absent:
            missing.append(f"frame {e.index}: {absent[0]}")
        else:
            keep.append(e)
    return keep, missing


def _resolve_intrinsics(intrinsics, candidates: list[Path], folder: Path) -> tuple[Intrinsics, str]:
    """The `intrinsics=` override (Intrinsics or a JSON path) or the first candidate file."""
    if intrinsics is not None:
        if isinstance(intrinsics, Intrinsics):
            return intrinsics.validate("intrinsics argument"), "intrinsics argument"
        p = Path(intrinsics)
        return Intrinsics.load(p), str(p)
    for c in candidates:
        if c.is_file():
            return Intrinsics.load(c), str(c)
    names = ", ".join(c.name for c in candidates)
    raise FrameError(f"{folder}: no intrinsics (looked for {names}); pass --intrinsics FILE")
