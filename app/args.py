"""argparse types shared by the `probeless` commands and the benchmarks: a bad value ends in
argparse's usage line and one error line naming the option, exit status 2, before anything runs
(a count of 0 would otherwise run nothing, or everything)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Iterable

#: smallest image side `probeless synth` renders (core.synth.sequences.generate's limit)
MIN_SIDE = 8


def count(s: str) -> int:
    """A number of frames (or of anything): an integer >= 1."""
    try:
        v = int(s)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {s!r}")
    return v


def index(s: str) -> int:
    """A frame index or a seed: an integer >= 0."""
    try:
        v = int(s)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {s!r}")
    return v


def size(s: str) -> tuple[int, int]:
    """'WxH' -> (width, height), both integers >= MIN_SIDE."""
    try:
        w, h = (int(v) for v in str(s).lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH, e.g. 640x480, got {s!r}") from None
    if min(w, h) < MIN_SIDE:
        raise argparse.ArgumentTypeError(f"width and height must be >= {MIN_SIDE} pixels, got {s!r}")
    return w, h


def positive(s: str) -> float:
    """A finite number > 0 (milliseconds, metres, units per metre)."""
    try:
        v = float(s)
    except ValueError:
        v = math.nan
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {s!r}")
    return v


def names(known: Iterable[str], what: str) -> Callable[[str], list[str]]:
    """A comma-separated list of names, each one of `known` (what: "preset", "sequence", ...)."""
    known = tuple(known)

    def parse(s: str) -> list[str]:
        got = [n.strip() for n in str(s).split(",") if n.strip()]
        bad = [n for n in got if n not in known]
        if bad or not got:
            shown = ", ".join(repr(n) for n in bad) if bad else "none"
            raise argparse.ArgumentTypeError(
                f"unknown {what} {shown}; known: {', '.join(known)} (comma-separated)")
        return got

    return parse
