"""A stuck call ends the process with a traceback instead of hanging for ever.

Open3D's `VoxelBlockGrid.ray_cast` can fail to return (README Known limitations, docs/NOTES.md;
core.reconstruction.raycast.Raycaster.reserve_fragments avoids the calls where it was seen). It
holds the GIL while it runs, so no Python-level watchdog can act, and a C++ loop cannot be
interrupted. `guard(timeout)` arms Python's faulthandler timer, whose C thread needs no GIL:
when the body has not finished after `timeout` seconds, faulthandler writes "Timeout
(h:mm:ss)!" and every thread's Python stack (ending in the stuck call) to stderr and ends the
process with status 1. Outputs already written stay; the rest are lost.

faulthandler has one such timer per process: a guard replaces any timer armed before it (pytest's
`faulthandler_timeout`, not used here) and cancels it on leaving. Guards do not nest: the
innermost one's timeout applies, and leaving it disarms the timer.
"""

from __future__ import annotations

import faulthandler
import sys
from contextlib import contextmanager


@contextmanager
def guard(timeout: float):
    """Run the body under the faulthandler timer (`timeout` seconds; <= 0: no timer)."""
    if timeout <= 0:
        yield
        return
    err = sys.__stderr__ if sys.__stderr__ is not None else sys.stderr
    try:
        fd_ok = err.fileno() >= 0
    except (AttributeError, OSError, ValueError):  # no real stderr (embedded, redirected)
        fd_ok = False
    if not fd_ok:
        yield
        return
    faulthandler.dump_traceback_later(float(timeout), repeat=False, file=err, exit=True)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()
