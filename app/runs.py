"""What the per-frame commands (`play`, `estimate`, `demo`, `live`, `track`) share: the frame range
they run, their progress bar, the summary they print, and their output paths (checked before the
first frame, so that no work is lost to a path that cannot be written at the end)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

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


def before_it(n: int) -> str:
    """"the frame before it" / "the N frames before it": what a stopped run kept."""
    return "the frame before it is" if n == 1 else f"the {n} frames before it are"


#: frames left out of the sustained FPS (shader compilation, the model's warm-up)
SUSTAINED_FROM = 10


def frame_timing(frame_ends) -> tuple[float, dict] | None:
    """(sustained FPS: the frames after frame SUSTAINED_FROM over their wall time, {"p50", "p90"}
    of the ms between them) from the time.perf_counter() at which each frame was done; None with
    SUSTAINED_FROM + 1 frames or fewer."""
    if len(frame_ends) <= SUSTAINED_FROM + 1:
        return None
    t = np.asarray(frame_ends[SUSTAINED_FROM:], dtype=float)
    dt = np.diff(t) * 1e3
    return (len(t) - 1) / max(t[-1] - t[0], 1e-9), {"p50": float(np.median(dt)),
                                                     "p90": float(np.percentile(dt, 90))}


def summarise(results_ms: list[dict], states: list[str], light=None, extra=None,
              frame_ends: list[float] | None = None) -> dict:
    """Median ms per stage, FPS, tracking states and the final light direction. frame_ends : the
    time.perf_counter() at which each frame was done (read, processed and written): with more
    than SUSTAINED_FROM + 1 of them, `sustained_fps` is the frames after frame SUSTAINED_FROM over
    their wall time, and `frame_ms` the median and 90th percentile of the time between frames."""
    keys = sorted({k for m in results_ms for k in m})
    med = {k: float(np.median([m.get(k, 0.0) for m in results_ms])) for k in keys} if results_ms else {}
    out = {"frames": len(results_ms)}
    if "total" in med and med["total"] > 0:
        out["fps"] = 1000.0 / med["total"]
    timing = frame_timing(frame_ends) if frame_ends is not None else None
    if timing is not None:
        out["sustained_fps"], out["frame_ms"] = timing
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
    """One `key: value` line per entry; a dict value as `key: a=1.00, b=2.00`; placed pieces
    ({"name", "world_from_object"}) as `name at (x, y, z) m`."""
    for k, v in summary.items():
        if isinstance(v, list) and v and all(isinstance(p, dict) and {"name", "world_from_object"} <= p.keys()
                                             for p in v):
            print(f"{k}: " + ", ".join(
                f"{p['name']} at ({', '.join(f'{row[3]:+.2f}' for row in p['world_from_object'][:3])}) m"
                for p in v))
        elif isinstance(v, dict):
            print(f"{k}: " + ", ".join(f"{a}={_fmt(b)}" for a, b in v.items()))
        else:
            print(f"{k}: {_fmt(v)}")


def _fmt(v):
    return f"{v:.2f}" if isinstance(v, float) else str(v)


def writable_file(path, what: str, example: str) -> Path:
    """`path` as a file a run can write at its end: not a folder, its folder made and writable.
    what : the option, e.g. "--out"; example : a file name to suggest when `path` is a folder.
    A path that cannot be written is an OSError naming it (the CLI prints "PATH: reason")."""
    p = Path(path)
    if p.is_dir():
        raise UserError(f"{what} {p} is a folder; give a file name, e.g. {p / example}")
    if p.parent.exists() and not p.parent.is_dir():
        raise UserError(f"{what} {p}: {p.parent} is a file, not a folder")
    p.parent.mkdir(parents=True, exist_ok=True)
    _probe(p.parent)
    return p


def writable_dir(path, what: str) -> Path:
    """`path` as a folder a run writes into: made when missing, not a file, writable."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UserError(f"{what} {p} is a file; give a folder")
    p.mkdir(parents=True, exist_ok=True)
    _probe(p)
    return p


def _probe(folder: Path) -> None:
    """Create and remove a file in `folder`: whether it can be written, asked of the file system
    itself (permissions, read-only mounts, a full disk)."""
    try:
        fd, name = tempfile.mkstemp(dir=folder, prefix=".probeless-write-test-")
    except OSError as e:
        raise OSError(e.errno, e.strerror, str(folder)) from None
    os.close(fd)
    os.unlink(name)


def clear_earlier(folder, names=(), frames_dir: str | None = None) -> list[str]:
    """A run owns the files it writes into `folder`: earlier copies of `names` and, in
    `frames_dir`, the numbered frames (NNNNNN.png) are removed before its first frame, so that
    another run's files never stand beside its own. Other files are not touched. Returns what was
    removed (relative paths)."""
    folder = Path(folder)
    gone = []
    for n in names:
        f = folder / n
        if f.is_file() or f.is_symlink():
            f.unlink()
            gone.append(n)
    if frames_dir is not None and (folder / frames_dir).is_dir():
        for f in sorted((folder / frames_dir).glob("[0-9][0-9][0-9][0-9][0-9][0-9].png")):
            f.unlink()
            gone.append(f"{frames_dir}/{f.name}")
    return gone
