"""core.reconstruction.watchdog: a stuck raycast ends the process with its stack; quick guarded calls pass."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from core.reconstruction.watchdog import guard
from tests.conftest import ROOT

STUCK = r"""
import time
import core.reconstruction.reconstruction as cr
from core.config import ReconstructionConfig
from core.frames import Intrinsics
from tests.support.box_room import BoxRoom, arc_path, sequence

intr = Intrinsics(131.25, 131.25, 79.5, 59.5, 160, 120)
frames, _ = sequence(BoxRoom(), arc_path(2), intr, noise=0.0, seed=1)
rec = cr.Reconstruction(ReconstructionConfig(block_count=4000, raycast_timeout_s=TIMEOUT), intr)
rec.process(frames[0])


class Stuck:  # the grid, with a ray_cast that does not come back for a minute
    def __init__(self, vbg):
        self.vbg = vbg

    def __getattr__(self, k):
        return getattr(self.vbg, k)

    def ray_cast(self, *a, **k):
        time.sleep(60)


rec.volume.vbg = Stuck(rec.volume.vbg)
rec.raycaster.fragment_grid, rec.raycaster.fragment_capacity = rec.volume.vbg, 10**9  # no resizing call: the real one sticks
print("processing", flush=True)
rec.process(frames[1])
print("returned", flush=True)
"""


def test_quick_guarded_calls_pass():
    for _ in range(3):
        with guard(5.0):
            time.sleep(0.01)
    with guard(0):
        pass
    time.sleep(0.05)  # a timer left armed would end this process at 5 s: none is


@pytest.mark.slow
def test_a_stuck_raycast_ends_the_process_with_its_stack():
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-c", STUCK.replace("TIMEOUT", "1.0")], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    took = time.monotonic() - t0
    assert p.returncode == 1, (p.returncode, p.stderr[-2000:])
    assert "processing" in p.stdout and "returned" not in p.stdout
    assert "Timeout (0:00:01)!" in p.stderr and "in ray_cast_blocks" in p.stderr, p.stderr[-2000:]
    assert took < 45  # the stuck call sleeps 60 s: the timer ended it
