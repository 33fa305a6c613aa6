"""Bitwise-reproducible runs: `PROBELESS_DETERMINISTIC=1` pins the process to one CPU.

Why: Open3D's RGB-D odometry sums its normal equations with parallel reductions whose order
depends on how the work is split between threads. Two runs of the same frames then differ in the
last bits of a pose, and tracking, fusion and the light estimate carry that over a sequence
(docs/LIMITATIONS.md gives the sizes). `OMP_NUM_THREADS=1` does not stop it; one CPU does, and with
the recording's poses every stage is reproducible already.

The pin has to be in place before Open3D is loaded (its thread pool reads the CPU mask then), so
it runs when `core` is first imported, which every entry point of this project does before Open3D:
the CLI, the benchmarks and the tests. One CPU makes a run slower (docs/LIMITATIONS.md says by how
much).
"""

from __future__ import annotations

import os
import sys
import warnings

ENV = "PROBELESS_DETERMINISTIC"


def requested(environ: dict | None = None) -> bool:
    """True when ENV asks for it ("1", "true", "yes", "on"; case-insensitive)."""
    v = (os.environ if environ is None else environ).get(ENV, "")
    return v.strip().lower() in ("1", "true", "yes", "on")


def pin_one_cpu() -> int | None:
    """Restrict this process (and the threads and processes it starts) to the lowest CPU it may
    run on. Returns that CPU, or None where the platform has no CPU affinity (then nothing is
    pinned and a warning says so). Warns when Open3D was imported first: its thread pool then
    keeps the CPUs it found and runs stay unreproducible."""
    if not hasattr(os, "sched_setaffinity"):
        warnings.warn(f"{ENV}: this platform cannot pin a process to one CPU; runs may differ "
                      "in the last bits", RuntimeWarning, stacklevel=2)
        return None
    if "open3d" in sys.modules:
        warnings.warn(f"{ENV}: Open3D was imported before core, so its thread pool already "
                      "uses every CPU; import core first (or set the variable before starting "
                      "Python) for reproducible runs", RuntimeWarning, stacklevel=2)
    cpu = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu
