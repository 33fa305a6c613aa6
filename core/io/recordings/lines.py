"""The line-oriented text files of the layouts (frames.txt, rgb.txt, depth.txt, associations.txt,
groundtruth.txt, rgbd.match, trajectory.log): (line number, stripped text) of the lines that
carry data, and the warning for timestamps that do not increase along them.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from core.io.recordings.source import RecordingWarning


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


def _read_lines_all(path: Path) -> list[tuple[int, str]]:
    """Like _read_lines but keeps an unterminated last line (files not written by us)."""
    text = path.read_text(errors="replace")
    return [
        (n + 1, s.strip())
        for n, s in enumerate(text.split("\n"))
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
