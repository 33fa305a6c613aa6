"""benchmarks/bench_gil.py: its tick counter tells a call that releases the GIL from one that holds it."""

from __future__ import annotations

import time

from tests.conftest import load_benchmark


def test_ticks_tell_released_from_held():
    bg = load_benchmark("bench_gil")
    ms, n = bg.ticks_during(lambda: time.sleep(0.08))  # sleep releases the GIL
    assert ms >= 75 and n >= 0.3 * ms
    # pure Python holds it but for the interpreter's switch interval (5 ms): at most 0.2 per ms
    ms, n = bg.ticks_during(lambda: sum(i * i for i in range(3_000_000)))
    assert n <= 0.25 * ms + 3, (ms, n)
