"""Thread settings for the numerical code: one BLAS thread for small matrix products."""

from __future__ import annotations

import contextlib
import ctypes
import glob
import os

import numpy as np


def _openblas_local_setter():
    """numpy's bundled OpenBLAS `openblas_set_num_threads_local` (per calling thread, returns the
    previous value), or None when numpy uses another BLAS."""
    try:
        d = os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs")
        for path in sorted(glob.glob(os.path.join(d, "*openblas*.so*"))):
            lib = ctypes.CDLL(path)
            fn = getattr(lib, "openblas_set_num_threads_local", None)
            if fn is not None:
                fn.argtypes = [ctypes.c_int]
                fn.restype = ctypes.c_int
                return fn
    except OSError:
        pass
    return None


_BLAS_LOCAL = _openblas_local_setter()


@contextlib.contextmanager
def single_thread_blas():
    """Run the block with one BLAS thread in the calling thread (restored afterwards). The
    frame loop's matrix products are small (the sampler's (M, 3) x (3, N) and (M, N) x (N, 16),
    the light fit's normal equations): threaded OpenBLAS only adds wake-up cost, and on a loaded
    2-core machine its spinning threads slow them by an order of magnitude or more (docs/NOTES.md).
    No effect without numpy's bundled OpenBLAS."""
    if _BLAS_LOCAL is None:
        yield
        return
    old = _BLAS_LOCAL(1)
    try:
        yield
    finally:
        _BLAS_LOCAL(max(int(old), 1))
