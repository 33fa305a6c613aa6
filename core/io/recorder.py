"""Record a frame source (a live sensor, or any recording) into the native recording layout through
core.io.recordings.RecordingWriter (`probeless record --sensor S OUT`)."""

from __future__ import annotations

import sys
from pathlib import Path

from tqdm import tqdm

from core.io.recordings import FrameSource, RecordingWriter


def record(
    sensor_source: FrameSource,
    out_dir: str | Path,
    frames: int | None = None,
    progress: bool = True,
    depth_scale: float = 1000.0,
) -> int:
    """Write `frames` frames (None = until the stream ends or Ctrl-C) of `sensor_source` to
    `out_dir` as a native recording; returns the number written.

    meta.json gets `sensor` (the live backend's name, else the source's format) and, for live
    sources, their `recording_meta()` (device, settings, what was locked). Depth is stored as
    uint16 at `depth_scale` units per metre (1000 = millimetres). The output folder is created only
    once the first frame has arrived, so a sensor that fails at once leaves nothing behind.
    Ctrl-C (KeyboardInterrupt) ends the recording cleanly: every frame written so far is listed.
    The source is not closed (its owner closes it).
    """
    if frames is not None and (
        not isinstance(frames, int) or isinstance(frames, bool) or frames < 1
    ):
        raise ValueError(f"frames must be a positive int or None (until stopped), got {frames!r}")
    out_dir = Path(out_dir)
    if (out_dir / "frames.txt").exists():
        raise FileExistsError(
            f"{out_dir}: already holds a recording (frames.txt exists); choose a new folder"
        )
    sensor = getattr(sensor_source, "sensor", None) or getattr(sensor_source, "format", "unknown")
    meta = sensor_source.recording_meta() if hasattr(sensor_source, "recording_meta") else {}
    bar = _progress(frames, out_dir) if progress else None
    writer = None
    try:
        for frame in sensor_source.frames(count=frames):
            if writer is None:
                writer = RecordingWriter(
                    out_dir,
                    frame.intrinsics,
                    depth_scale=depth_scale,
                    sensor=str(sensor),
                    meta=meta,
                )
            writer.write(frame)
            if bar is not None:
                bar.update(1)
    except KeyboardInterrupt:
        pass
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
    return 0 if writer is None else writer.count


def _progress(total: int | None, out_dir: Path):
    return tqdm(
        total=total, unit="frame", desc=f"recording {out_dir}", file=sys.stderr, dynamic_ncols=True
    )
