"""Recorded RGB-D sessions: one frame-source interface over the native, TUM RGB-D and Open3D/Redwood
layouts, and the crash-safe writer of the native layout (recordings/README.md is the format).

Every source yields `RGBDFrame`s: color (H, W, 3) uint8 sRGB, depth (H, W) float32 metres with
0 = invalid (NaN/inf/negative, raw 0 and raw 65535 "saturated" readings, and values outside
[TOL.depth_min_valid, TOL.depth_max_valid] all become 0), timestamp in seconds as recorded, the
recording's intrinsics, and when the recording has them the world_from_camera pose, the
ground-truth SH light (16, 3) and the exposure.

Depth scale is in raw units per metre (Open3D's convention): metres = raw / depth_scale.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import OpenEXR
from scipy.spatial.transform import Rotation, Slerp

from core.frames import FrameError, Intrinsics, RGBDFrame, sanitize_depth
from core.tolerances import TOL

#: raw 16-bit depth value that sensors use for "saturated / no reading"; read as invalid (0).
DEPTH_SATURATED = 65535
#: depth scales tried, in this order, when the median depth is implausible (units per metre).
CANDIDATE_DEPTH_SCALES = (1000.0, 5000.0, 1.0, 10000.0)
#: TUM nearest-timestamp pairing of colour and depth (when there is no associations.txt), seconds.
TUM_PAIR_MAX_DT = 0.020
#: a ground-truth pose is used for a frame at most this far outside the ground truth's time span
#: (nearest), seconds; inside the span it is interpolated when the bracketing samples are at most
#: GT_MAX_GAP apart, else the nearest sample within GT_MAX_DT is taken.
GT_MAX_DT = 0.020
GT_MAX_GAP = 0.100
#: frame rate assumed for recordings without timestamps (Open3D/Redwood), frames per second.
DEFAULT_FPS = 30.0
#: timestamps this close are "the same instant" when matching poses to frames, seconds.
TIME_MATCH_EPS = 1e-6

NATIVE_FORMAT = "probeless-native"
NATIVE_VERSION = 1
LIGHT_CONVENTION = (
    "real orthonormal SH, no Condon-Shortley phase, index i = l(l+1)+m, 4 bands (16 coefficients), "
    "linear RGB radiance arriving from direction w (w points towards the light), world frame "
    "(docs/DESIGN.md section 2)"
)

COLOR_EXTS = (".png", ".jpg", ".jpeg")
DEPTH_EXTS = (".png", ".exr", ".npy")


class RecordingWarning(UserWarning):
    """Something about a recording is off but it can still be read (message says what)."""


# ---------------------------------------------------------------------------------------------
# Frame sources
# ---------------------------------------------------------------------------------------------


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
            meta={"color_file": str(e.color), "depth_file": str(e.depth), "format": self.format},
        )


def decode_depth(raw: np.ndarray, depth_scale: float) -> np.ndarray:
    """Raw depth -> (H, W) float32 metres, 0 = invalid.

    raw : (H, W) uint16 (units of 1/depth_scale metres; 0 and 65535 are invalid) or float (metres
    when depth_scale = 1). NaN, inf, negative, and depths outside
    [TOL.depth_min_valid, TOL.depth_max_valid] become 0.
    """
    if raw.ndim == 3:
        raw = raw[..., 0]
    d = sanitize_depth(raw, 1.0 / depth_scale)
    if np.issubdtype(raw.dtype, np.integer):
        d[raw == DEPTH_SATURATED] = 0.0
    d[(d < TOL.depth_min_valid) | (d > TOL.depth_max_valid)] = 0.0
    return d


def _drop_missing(entries: list[_Entry]) -> tuple[list[_Entry], list[str]]:
    keep, missing = [], []
    for e in entries:
        absent = [p for p in (e.color, e.depth) if not p.is_file()]
        if absent:
            missing.append(f"frame {e.index}: {absent[0]}")
        else:
            keep.append(e)
    return keep, missing


def _read_bytes(path: Path, what: str, index: int) -> np.ndarray:
    try:
        return np.fromfile(path, dtype=np.uint8)
    except OSError as err:
        raise FrameError(f"frame {index}: cannot read {what} file {path} ({err})") from None


def _read_color_file(path: Path, index: int) -> np.ndarray:
    """-> (H, W, 3) uint8 sRGB (RGB order). 16-bit colour is reduced to 8 bit; grey is expanded."""
    img = cv2.imdecode(_read_bytes(path, "colour", index), cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        raise FrameError(
            f"frame {index}: cannot decode colour image {path} (corrupt or not an image)"
        )
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise FrameError(f"frame {index}: colour image {path} has unsupported dtype {img.dtype}")
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    else:
        raise FrameError(f"frame {index}: colour image {path} has {img.shape[2]} channels")
    return np.ascontiguousarray(img)


def _read_depth_file(path: Path, index: int) -> np.ndarray:
    """-> raw (H, W) depth: uint16 (PNG) or float32 metres (EXR, NPY)."""
    suffix = path.suffix.lower()
    if suffix == ".npy":
        try:
            d = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as err:
            raise FrameError(f"frame {index}: cannot decode depth {path} ({err})") from None
    elif suffix == ".exr":
        d = _read_exr(path, index)
    else:
        d = cv2.imdecode(_read_bytes(path, "depth", index), cv2.IMREAD_UNCHANGED)
        if d is None or d.size == 0:
            raise FrameError(
                f"frame {index}: cannot decode depth image {path} (corrupt or not an image)"
            )
    if d.ndim == 3:
        d = d[..., 0]
    if d.ndim != 2:
        raise FrameError(f"frame {index}: depth {path} must be one channel, got shape {d.shape}")
    if d.dtype == np.uint8:
        raise FrameError(f"frame {index}: depth {path} is 8-bit; expected 16-bit or float depth")
    return d


def _read_exr(path: Path, index: int) -> np.ndarray:
    try:
        with OpenEXR.File(str(path)) as f:
            ch = f.channels()
            for name in ("Z", "Y", "R", "depth", "RGB", "RGBA"):
                if name in ch:
                    return np.asarray(ch[name].pixels, dtype=np.float32)
            return np.asarray(next(iter(ch.values())).pixels, dtype=np.float32)
    except Exception as err:  # OpenEXR raises bare RuntimeError/OSError on bad files
        raise FrameError(f"frame {index}: cannot decode depth {path} ({err})") from None


def _index_dir(d: Path) -> dict[str, Path]:
    """stem -> file for the image files of a folder (one listdir)."""
    out: dict[str, Path] = {}
    if d.is_dir():
        for p in d.iterdir():
            if not p.name.startswith("."):
                out.setdefault(p.stem, p)
    return out


def _read_lines(path: Path) -> list[tuple[int, str]]:
    """(line number, stripped text) of the newline-terminated, non-comment, non-blank lines. An
    unterminated last line (a writer killed mid-line) is ignored."""
    text = path.read_bytes().decode("utf-8", errors="replace")
    lines = text.split("\n")
    lines = lines[:-1]  # the part after the last newline is either "" or a partial line
    return [
        (n + 1, s.strip())
        for n, s in enumerate(lines)
        if s.strip() and not s.lstrip().startswith("#")
    ]


def _warn_not_increasing(path: Path, lines: list[int], t: np.ndarray) -> None:
    """Timestamps must increase: a non-increasing one is a warning naming its line (the frame is
    kept in file order; realtime playback treats the backward step as no delay)."""
    if len(t) < 2:
        return
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if bad.size:
        j = int(bad[0]) + 1
        warnings.warn(
            f"{path}:{lines[j]}: timestamp {float(t[j])!r} does not increase "
            f"(previous {float(t[j - 1])!r}); "
            f"{bad.size} such line(s), frames kept in file order",
            RecordingWarning,
            stacklevel=4,
        )


# ---------------------------------------------------------------------------------------------
# Poses
# ---------------------------------------------------------------------------------------------


def pose_to_tum(world_from_camera: np.ndarray) -> tuple[float, ...]:
    """(4, 4) -> (tx, ty, tz, qx, qy, qz, qw)."""
    T = np.asarray(world_from_camera, dtype=np.float64)
    q = Rotation.from_matrix(T[:3, :3]).as_quat()  # x, y, z, w
    if q[3] < 0:
        q = -q
    return (*T[:3, 3], *q)


def tum_to_poses(rows: np.ndarray) -> np.ndarray:
    """(n, 7) tx ty tz qx qy qz qw -> (n, 4, 4) float64 world_from_camera."""
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, 7)
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    if len(rows):
        T[:, :3, :3] = Rotation.from_quat(rows[:, 3:7]).as_matrix()
        T[:, :3, 3] = rows[:, :3]
    return T


def read_tum_trajectory(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """TUM trajectory file -> (timestamps (n,) float64 s, world_from_camera (n, 4, 4) float64),
    sorted by time. Malformed lines are an error naming the line; an unterminated last line (a
    writer killed mid-line) is ignored."""
    ts, rows = [], []
    for n, s in _read_lines(path):
        parts = s.split()
        try:
            vals = [float(x) for x in parts]
        except ValueError:
            vals = []
        if len(vals) != 8 or not np.all(np.isfinite(vals)):
            raise FrameError(f"{path}:{n}: expected 'timestamp tx ty tz qx qy qz qw', got {s!r}")
        if np.linalg.norm(vals[4:8]) < TOL.unit_norm_min:
            raise FrameError(f"{path}:{n}: zero quaternion")
        ts.append(vals[0])
        rows.append(vals[1:])
    t = np.array(ts, dtype=np.float64)
    order = np.argsort(t, kind="stable")
    return t[order], tum_to_poses(np.array(rows).reshape(-1, 7)[order])


def poses_at(
    gt_t: np.ndarray,
    gt_T: np.ndarray,
    t: np.ndarray,
    max_dt: float = GT_MAX_DT,
    max_gap: float = GT_MAX_GAP,
) -> list[np.ndarray | None]:
    """Ground-truth poses at times `t`: exact sample when one is within TIME_MATCH_EPS, else
    interpolated (linear translation, slerp rotation) between bracketing samples at most `max_gap`
    apart, else the nearest sample within `max_dt`, else None."""
    out: list[np.ndarray | None] = []
    n = len(gt_t)
    if n == 0:
        return [None] * len(t)
    for ti in np.asarray(t, dtype=np.float64):
        j = int(np.searchsorted(gt_t, ti))
        cand = [k for k in (j - 1, j) if 0 <= k < n]
        near = min(cand, key=lambda k: abs(gt_t[k] - ti))
        dt = abs(gt_t[near] - ti)
        if dt <= TIME_MATCH_EPS:
            out.append(gt_T[near].copy())
        elif 0 < j < n and gt_t[j] - gt_t[j - 1] <= max_gap:
            a, b = j - 1, j
            w = (ti - gt_t[a]) / (gt_t[b] - gt_t[a])
            T = np.eye(4)
            T[:3, 3] = (1 - w) * gt_T[a, :3, 3] + w * gt_T[b, :3, 3]
            rots = Rotation.from_matrix(np.stack([gt_T[a, :3, :3], gt_T[b, :3, :3]]))
            T[:3, :3] = Slerp([0.0, 1.0], rots)([w]).as_matrix()[0]
            out.append(T)
        elif dt <= max_dt:
            out.append(gt_T[near].copy())
        else:
            out.append(None)
    return out


# ---------------------------------------------------------------------------------------------
# Native layout
# ---------------------------------------------------------------------------------------------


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


def read_light_json(path: Path) -> dict[int, np.ndarray]:
    """light.json -> {frame index: (16, 3) float64 SH, world frame}."""
    try:
        d = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise FrameError(f"{path}: cannot read light file ({err})") from None
    if not isinstance(d, dict) or not isinstance(d.get("frames"), dict):
        raise FrameError(f"{path}: expected an object with a 'frames' object")
    out = {}
    for k, v in d["frames"].items():
        a = np.asarray(v, dtype=np.float64)
        if a.shape != (16, 3) or not np.all(np.isfinite(a)):
            raise FrameError(
                f"{path}: frame {k}: expected 16 finite [r, g, b] rows, got shape {a.shape}"
            )
        out[int(k)] = a
    return out


def read_native(path: Path, intrinsics=None, depth_scale: float | None = None) -> FileRecording:
    """Read a native recording folder (meta.json + frames.txt + color/ + depth/)."""
    path = Path(path)
    meta_p = path / "meta.json"
    try:
        meta = json.loads(meta_p.read_text())
    except json.JSONDecodeError as err:
        raise FrameError(f"{meta_p}: not valid JSON ({err})") from None
    if not isinstance(meta, dict):
        raise FrameError(f"{meta_p}: expected a JSON object")
    if intrinsics is None:
        if "intrinsics" not in meta:
            raise FrameError(f"{meta_p}: no 'intrinsics' key; pass --intrinsics FILE")
        K = Intrinsics.from_open3d_json(meta["intrinsics"], f"{meta_p} [intrinsics]")
        ksrc = f"{meta_p} [intrinsics]"
    else:
        K, ksrc = _resolve_intrinsics(intrinsics, [], path)
    if depth_scale is None:
        depth_scale = meta.get("depth_scale", 1000.0)
        if not isinstance(depth_scale, (int, float)) or isinstance(depth_scale, bool):
            raise FrameError(f"{meta_p}: key 'depth_scale' must be a number, got {depth_scale!r}")
    idx_p = path / "frames.txt"
    if not idx_p.is_file():
        raise FrameError(f"{path}: native recording without frames.txt (no frames were written)")
    lines = _read_lines(idx_p)
    colors, depths = _index_dir(path / "color"), _index_dir(path / "depth")
    entries: list[_Entry] = []
    seen: set[int] = set()
    for n, s in lines:
        parts = s.split()
        try:
            if len(parts) not in (2, 3):
                raise ValueError
            idx = int(parts[0])
            ts = float(parts[1])
            exp = float(parts[2]) if len(parts) == 3 else None
            if (
                not np.isfinite(ts)
                or idx < 0
                or (exp is not None and not (np.isfinite(exp) and exp > 0))
            ):
                raise ValueError
        except ValueError:
            raise FrameError(
                f"{idx_p}:{n}: expected 'index timestamp [exposure]', got {s!r}"
            ) from None
        if idx in seen:
            raise FrameError(f"{idx_p}:{n}: frame index {idx} listed twice")
        seen.add(idx)
        stem = f"{idx:06d}"
        entries.append(
            _Entry(
                idx,
                ts,
                colors.get(stem, path / "color" / f"{stem}.png"),
                depths.get(stem, path / "depth" / f"{stem}.png"),
                exposure=exp,
            )
        )
    if not entries:
        raise FrameError(f"{idx_p}: no frames listed")
    _warn_not_increasing(idx_p, [n for n, _ in lines], np.array([e.timestamp for e in entries]))
    gt_p = path / "groundtruth.txt"
    if gt_p.is_file():
        gt_t, gt_T = read_tum_trajectory(gt_p)
        for e, T in zip(
            entries, poses_at(gt_t, gt_T, np.array([e.timestamp for e in entries])), strict=True
        ):
            e.pose = T
    light_p = path / "light.json"
    if light_p.is_file():
        light = read_light_json(light_p)
        for e in entries:
            e.light = light.get(e.index)
    rec = FileRecording(path, "native", entries, K, float(depth_scale), ksrc)
    rec.meta = meta
    return rec


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _atomic_write(path: Path, data: bytes, durable: bool = True) -> None:
    """Write `data` under a temporary name in the same folder, fsync, then rename over `path`."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        if durable:
            f.flush()
            os.fsync(f.fileno())
    os.replace(tmp, path)


class RecordingWriter:
    """Write a native recording, crash-safe (recordings/README.md).

    Per frame: colour and depth PNGs are written under temporary names and renamed into place,
    then the pose is appended to groundtruth.txt and the light rewritten into light.json (temp +
    rename), and only then the frame's line is appended to frames.txt and fsynced. A frame listed
    in frames.txt is therefore whole; a writer killed at any point leaves a recording readable up
    to its last listed frame.

    frames.txt is always flushed and fsynced per frame. `durable=True` also fsyncs every image and
    the folders before the index line (survives power loss, not only a killed process; measured
    about 75 vs 30 ms a frame at 640x480 on the shared 2-core machine).

    Frames are numbered 0, 1, 2, ... in write order (the frame's own `index` is not used).
    Depth is stored as uint16 = round(depth_m * depth_scale); 0 = invalid; depths that do not fit
    (> 65534 units) are stored as 0 (invalid) and counted in `self.clipped`.
    """

    def __init__(
        self,
        path: str | Path,
        intrinsics: Intrinsics,
        depth_scale: float = 1000.0,
        sensor: str = "unknown",
        meta: dict | None = None,
        durable: bool = False,
    ) -> None:
        self.path = Path(path)
        if not (np.isfinite(depth_scale) and depth_scale > 0):
            raise ValueError(f"depth_scale must be > 0 units per metre, got {depth_scale}")
        self.intrinsics = intrinsics.validate(f"RecordingWriter({self.path})")
        self.depth_scale = float(depth_scale)
        self.durable = durable
        if (self.path / "frames.txt").exists():
            raise FileExistsError(f"{self.path}: already holds a recording (frames.txt exists)")
        (self.path / "color").mkdir(parents=True, exist_ok=True)
        (self.path / "depth").mkdir(parents=True, exist_ok=True)
        m = {
            "format": NATIVE_FORMAT,
            "version": NATIVE_VERSION,
            "intrinsics": self.intrinsics.to_open3d_json(),
            "depth_scale": self.depth_scale,
            "sensor": sensor,
            "color_encoding": "png, 8-bit sRGB",
            "depth_encoding": "png, uint16, metres = value / depth_scale, 0 and 65535 = invalid",
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        for k, v in (meta or {}).items():
            if k in m:
                raise ValueError(f"meta key {k!r} is reserved by the native format")
            m[k] = v
        self.meta = m
        _atomic_write(self.path / "meta.json", (json.dumps(m, indent=2) + "\n").encode(), durable)
        self._index = open(self.path / "frames.txt", "a", encoding="utf-8")
        self._gt = None
        self._light: list[str] = []  # '"index":[[r,g,b],...]' per frame with a light
        self._light_head = (
            '{"convention":' + json.dumps(LIGHT_CONVENTION) + ',"frame":"world","frames":{'
        )
        self.count = 0
        self.clipped = 0
        self._last_t: float | None = None
        self._closed = False

    def write(self, frame: RGBDFrame) -> int:
        """Append `frame`; returns its index in the recording."""
        if self._closed:
            raise ValueError(f"{self.path}: writer is closed")
        K = self.intrinsics
        if frame.color.shape != (K.height, K.width, 3) or frame.color.dtype != np.uint8:
            raise FrameError(
                f"{self.path}: frame {frame.index}: colour must be ({K.height}, {K.width}, 3) uint8, "
                f"got {frame.color.shape} {frame.color.dtype}"
            )
        if frame.depth.shape != (K.height, K.width):
            raise FrameError(
                f"{self.path}: frame {frame.index}: depth must be ({K.height}, {K.width}), got {frame.depth.shape}"
            )
        t = float(frame.timestamp)
        if not np.isfinite(t):
            raise FrameError(f"{self.path}: frame {frame.index}: timestamp {t} is not finite")
        if self._last_t is not None and t <= self._last_t:
            raise FrameError(
                f"{self.path}: frame {frame.index}: timestamp {t!r} does not increase (previous {self._last_t!r})"
            )
        i = self.count
        stem = f"{i:06d}"
        fast = [cv2.IMWRITE_PNG_COMPRESSION, 1]  # 2x faster than 3, ~2 % larger on camera images
        ok, color_png = cv2.imencode(".png", cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR), fast)
        d = sanitize_depth(frame.depth) * np.float32(self.depth_scale)
        too_far = d > DEPTH_SATURATED - 1
        self.clipped += int(too_far.sum())
        d[too_far] = 0.0
        ok2, depth_png = cv2.imencode(".png", np.round(d).astype(np.uint16), fast)
        if not (ok and ok2):
            raise FrameError(f"{self.path}: frame {i}: PNG encoding failed")
        _atomic_write(self.path / "color" / f"{stem}.png", color_png.tobytes(), self.durable)
        _atomic_write(self.path / "depth" / f"{stem}.png", depth_png.tobytes(), self.durable)
        if frame.world_from_camera is not None:
            T = np.asarray(frame.world_from_camera, dtype=np.float64)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise FrameError(
                    f"{self.path}: frame {frame.index}: pose must be a finite (4, 4) matrix"
                )
            if self._gt is None:
                self._gt = open(self.path / "groundtruth.txt", "a", encoding="utf-8")
                self._gt.write("# timestamp tx ty tz qx qy qz qw (world_from_camera)\n")
            self._gt.write(" ".join(repr(float(v)) for v in (t, *pose_to_tum(T))) + "\n")
            self._gt.flush()
            if self.durable:
                os.fsync(self._gt.fileno())
        if frame.light is not None:
            L = np.asarray(frame.light, dtype=np.float64)
            if L.shape != (16, 3) or not np.all(np.isfinite(L)):
                raise FrameError(f"{self.path}: frame {frame.index}: light must be finite (16, 3)")
            self._light.append(f'"{i}":' + json.dumps([[float(c) for c in row] for row in L]))
            doc = self._light_head + ",".join(self._light) + "}}"
            _atomic_write(
                self.path / "light.json",
                doc.encode(),
                self.durable,
            )
        if self.durable:
            _fsync_dir(self.path / "color")
            _fsync_dir(self.path / "depth")
        line = f"{i} {t!r}"
        if frame.exposure is not None:
            line += f" {float(frame.exposure)!r}"
        self._index.write(line + "\n")
        self._index.flush()
        os.fsync(self._index.fileno())
        self._last_t = t
        self.count += 1
        return i

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._index.close()
        if self._gt is not None:
            self._gt.close()
        if self.durable:
            _fsync_dir(self.path)

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------
# Format detection
# ---------------------------------------------------------------------------------------------


def detect_format(path: str | Path) -> str:
    """'native', 'tum' or 'redwood'; FrameError (one line naming the folder and what was looked
    for) when none matches."""
    p = Path(path)
    if not p.exists():
        raise FrameError(f"{p}: recording folder does not exist")
    if not p.is_dir():
        raise FrameError(f"{p}: a recording is a folder, this is a file")
    if (p / "meta.json").is_file():
        return "native"
    if (p / "associations.txt").is_file() or (
        (p / "rgb.txt").is_file() and (p / "depth.txt").is_file()
    ):
        return "tum"
    if (p / "color").is_dir() and (p / "depth").is_dir():
        return "redwood"
    what = "empty folder" if not any(p.iterdir()) else "no known layout"
    raise FrameError(
        f"{p}: {what}: looked for meta.json + frames.txt (native), rgb.txt + depth.txt or "
        "associations.txt (TUM RGB-D), color/ + depth/ (Open3D/Redwood)"
    )


def open_recording(
    path: str | Path, intrinsics=None, depth_scale: float | None = None
) -> FrameSource:
    """Open a recording folder in any supported layout.

    intrinsics : None (from the recording), an `Intrinsics`, or a path to an Open3D JSON file
                 (`--intrinsics FILE`)
    depth_scale : None (the layout's: meta.json / TUM 5000 / Redwood 1000) or raw units per metre
                  (`--depth-scale S`)
    """
    fmt = detect_format(path)
    if fmt == "native":
        return read_native(Path(path), intrinsics, depth_scale)
    if fmt == "tum":
        return read_tum(Path(path), intrinsics, depth_scale)
    return read_redwood(Path(path), intrinsics, depth_scale)


def _read_tum_list(path: Path) -> tuple[np.ndarray, list[str], list[int]]:
    """TUM rgb.txt / depth.txt -> (timestamps (n,), file names, line numbers)."""
    ts, names, nums = [], [], []
    for n, s in _read_lines(path):
        parts = s.split()
        try:
            if len(parts) < 2:
                raise ValueError
            t = float(parts[0])
            if not np.isfinite(t):
                raise ValueError
        except ValueError:
            raise FrameError(f"{path}:{n}: expected 'timestamp filename', got {s!r}") from None
        ts.append(t)
        names.append(parts[1])
        nums.append(n)
    return np.array(ts, dtype=np.float64), names, nums


def pair_by_timestamp(
    t_a: np.ndarray, t_b: np.ndarray, max_dt: float = TUM_PAIR_MAX_DT
) -> list[tuple[int, int]]:
    """One-to-one nearest-timestamp pairs (i, j) with |t_a[i] - t_b[j]| <= max_dt, chosen greedily
    by increasing time difference (as TUM's associate.py), returned in order of i."""
    if len(t_a) == 0 or len(t_b) == 0:
        return []
    order_b = np.argsort(t_b, kind="stable")
    sb = t_b[order_b]
    # candidates: the two neighbours in b of each a, and the two neighbours in a of each b
    j = np.searchsorted(sb, t_a)
    cand = []
    for off in (-1, 0):
        jj = np.clip(j + off, 0, len(sb) - 1)
        cand.append(np.stack([np.arange(len(t_a)), order_b[jj]], axis=1))
    c = np.unique(np.concatenate(cand), axis=0)
    dt = np.abs(t_a[c[:, 0]] - t_b[c[:, 1]])
    keep = dt <= max_dt
    c, dt = c[keep], dt[keep]
    used_a, used_b, pairs = set(), set(), []
    for k in np.argsort(dt, kind="stable"):
        a, b = int(c[k, 0]), int(c[k, 1])
        if a not in used_a and b not in used_b:
            used_a.add(a)
            used_b.add(b)
            pairs.append((a, b))
    return sorted(pairs)


def read_tum(path: Path, intrinsics=None, depth_scale: float | None = None) -> FileRecording:
    """Read a TUM RGB-D folder. Pairs from associations.txt when present (either column order:
    the pair whose file is listed in depth.txt or lies under depth/ is the depth), else
    nearest-timestamp pairing within TUM_PAIR_MAX_DT. The frame timestamp is the colour image's.
    Depth scale 5000 unless overridden. groundtruth.txt poses are interpolated to the frame times."""
    path = Path(path)
    K, ksrc = _resolve_intrinsics(
        intrinsics, [path / "intrinsics.json", path / "camera_intrinsic.json"], path
    )
    depth_scale = 5000.0 if depth_scale is None else float(depth_scale)
    rgb_p, dep_p, assoc_p = path / "rgb.txt", path / "depth.txt", path / "associations.txt"
    rgb = _read_tum_list(rgb_p) if rgb_p.is_file() else None
    dep = _read_tum_list(dep_p) if dep_p.is_file() else None
    triples: list[tuple[float, str, str, int]] = []  # (timestamp, colour, depth, line)
    if assoc_p.is_file():
        depth_names = set(dep[1]) if dep else set()
        rgb_names = set(rgb[1]) if rgb else set()
        lines = _read_lines(assoc_p)
        for n, s in lines:
            parts = s.split()
            try:
                if len(parts) < 4:
                    raise ValueError
                ta, tb = float(parts[0]), float(parts[2])
            except ValueError:
                raise FrameError(
                    f"{assoc_p}:{n}: expected 'timestamp file timestamp file', got {s!r}"
                ) from None
            fa, fb = parts[1], parts[3]
            a_is_depth = (
                fa in depth_names
                or fb in rgb_names
                or (
                    not (fb in depth_names or fa in rgb_names)
                    and fa.split("/")[0].lower().startswith("depth")
                )
            )
            if a_is_depth:
                triples.append((tb, fb, fa, n))
            else:
                triples.append((ta, fa, fb, n))
        n_rgb = len(rgb[0]) if rgb else None
        n_dep = len(dep[0]) if dep else None
        if n_rgb is not None and n_dep is not None:
            paired_rgb = {c for _, c, _, _ in triples}
            paired_dep = {d for _, _, d, _ in triples}
            self_note = (
                f"associations.txt: {len(triples)} pairs; {len(set(rgb[1]) - paired_rgb)} colour and "
                f"{len(set(dep[1]) - paired_dep)} depth images unpaired"
            )
        else:
            self_note = f"associations.txt: {len(triples)} pairs"
        ts_lines = [n for *_, n in triples]
        ts_file = assoc_p
    else:
        if rgb is None or dep is None:
            raise FrameError(
                f"{path}: TUM layout needs rgb.txt and depth.txt (or associations.txt)"
            )
        pairs = pair_by_timestamp(rgb[0], dep[0])
        triples = [(rgb[0][a], rgb[1][a], dep[1][b], rgb[2][a]) for a, b in pairs]
        self_note = (
            f"paired by nearest timestamp within {TUM_PAIR_MAX_DT * 1000:g} ms: {len(pairs)} pairs; "
            f"{len(rgb[0]) - len(pairs)} colour and {len(dep[0]) - len(pairs)} depth images unpaired"
        )
        ts_lines = [n for *_, n in triples]
        ts_file = rgb_p
    if not triples:
        raise FrameError(f"{path}: TUM layout without any colour/depth pair")
    t = np.array([x[0] for x in triples], dtype=np.float64)
    _warn_not_increasing(ts_file, ts_lines, t)
    entries = [_Entry(k, x[0], path / x[1], path / x[2]) for k, x in enumerate(triples)]
    gt_p = path / "groundtruth.txt"
    if gt_p.is_file():
        gt_t, gt_T = read_tum_trajectory(gt_p)
        for e, T in zip(entries, poses_at(gt_t, gt_T, t), strict=True):
            e.pose = T
    rec = FileRecording(path, "tum", entries, K, depth_scale, ksrc)
    rec.notes.append(self_note)
    if rec.has_poses:
        n_pose = sum(e.pose is not None for e in rec._entries)
        rec.notes.append(f"groundtruth.txt: poses for {n_pose} of {len(rec)} frames")
    return rec


def read_open3d_log(path: Path) -> dict[int, np.ndarray]:
    """Open3D .log trajectory -> {frame id: (4, 4) float64 world_from_camera}. Each record is a
    line 'id id id+1' (the first number is the frame) then four matrix rows."""
    rows = [(n, s) for n, s in _read_lines_all(path)]
    out: dict[int, np.ndarray] = {}
    if len(rows) % 5:
        raise FrameError(
            f"{path}: {len(rows)} non-blank lines; a .log has 5 per record (header + 4x4)"
        )
    for r in range(0, len(rows), 5):
        n, head = rows[r]
        try:
            fid = int(head.split()[0])
            M = np.array([[float(v) for v in rows[r + k][1].split()] for k in range(1, 5)])
        except (ValueError, IndexError):
            raise FrameError(
                f"{path}:{n}: malformed record (expected 'id id id+1' and 4 rows of 4)"
            ) from None
        if M.shape != (4, 4) or not np.all(np.isfinite(M)):
            raise FrameError(f"{path}:{n}: record {fid}: matrix is not a finite 4x4")
        out[fid] = M
    return out


def _read_lines_all(path: Path) -> list[tuple[int, str]]:
    """Like _read_lines but keeps an unterminated last line (files not written by us)."""
    text = path.read_text(errors="replace")
    return [
        (n + 1, s.strip())
        for n, s in enumerate(text.split("\n"))
        if s.strip() and not s.lstrip().startswith("#")
    ]


def read_redwood(path: Path, intrinsics=None, depth_scale: float | None = None) -> FileRecording:
    """Read an Open3D/Redwood folder: color/ + depth/ paired by rgbd.match ('depth color' per line;
    either order is recognised by folder name) or else by sorted file name; camera_intrinsic.json;
    poses from trajectory.log (world_from_camera, keyed by frame id = pair number). Timestamps are
    not recorded in this layout: frame i gets i / DEFAULT_FPS seconds (noted in `.notes`)."""
    path = Path(path)
    K, ksrc = _resolve_intrinsics(
        intrinsics, [path / "camera_intrinsic.json", path / "intrinsics.json"], path
    )
    depth_scale = 1000.0 if depth_scale is None else float(depth_scale)
    match_p = path / "rgbd.match"
    pairs: list[tuple[Path, Path]] = []
    if match_p.is_file():
        for n, s in _read_lines_all(match_p):
            parts = s.split()
            if len(parts) < 2:
                raise FrameError(f"{match_p}:{n}: expected 'depth_file color_file', got {s!r}")
            a, b = parts[0], parts[1]
            if a.split("/")[0].lower().startswith(("color", "rgb", "image")):
                a, b = b, a
            pairs.append((path / b, path / a))
        how = "rgbd.match"
    else:
        cs = sorted(p for p in (path / "color").iterdir() if p.suffix.lower() in COLOR_EXTS)
        ds = sorted(p for p in (path / "depth").iterdir() if p.suffix.lower() in DEPTH_EXTS)
        if len(cs) != len(ds):
            raise FrameError(
                f"{path}: no rgbd.match and {len(cs)} colour vs {len(ds)} depth images; cannot pair them"
            )
        pairs = list(zip(cs, ds, strict=True))
        how = "sorted file names (no rgbd.match)"
    if not pairs:
        raise FrameError(
            f"{path}: Open3D/Redwood layout without any image (looked in color/ and depth/)"
        )
    entries = [_Entry(k, k / DEFAULT_FPS, c, d) for k, (c, d) in enumerate(pairs)]
    traj_p = path / "trajectory.log"
    if traj_p.is_file():
        poses = read_open3d_log(traj_p)
        for e in entries:
            e.pose = poses.get(e.index)
    rec = FileRecording(path, "redwood", entries, K, depth_scale, ksrc)
    rec.notes.append(f"paired by {how}")
    rec.notes.append(f"no timestamps in this layout: frame i is at i/{DEFAULT_FPS:g} s")
    if traj_p.is_file():
        rec.notes.append(
            f"trajectory.log: poses for {sum(e.pose is not None for e in rec._entries)} of {len(rec)} frames"
        )
    return rec
