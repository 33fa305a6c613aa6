"""Which layout a recording folder holds (`detect_format`: native, TUM RGB-D or Open3D/Redwood) and
`open_recording`, which reads it with that layout's reader.
"""

from __future__ import annotations

from pathlib import Path

from core.frames import FrameError
from core.io.recordings.native import read_native
from core.io.recordings.redwood import read_redwood
from core.io.recordings.source import FrameSource
from core.io.recordings.tum import read_tum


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
