"""Capture apart from processing: the newest frame wins, nothing queues, errors surface."""

import functools
import time

import pytest

from app.capture import ProcessGrabber, ThreadGrabber, paced
from core.recordings import open_recording
from tests.conftest import ROOT


def _slow_consumer(it, delay):
    got = []
    for f in it:
        got.append(f)
        time.sleep(delay)
    return got


def test_thread_grabber_drops_stale_frames():
    frames = paced(range(40), fps=200.0)  # a 200 fps "camera"
    g = ThreadGrabber(frames)
    got = _slow_consumer(g, 0.03)  # a 33 fps pipeline
    assert got == sorted(got) and len(set(got)) == len(got)
    assert got[-1] == 39  # the last frame is not lost
    assert g.dropped > 10 and g.read == 40
    assert len(got) + g.dropped == 40


def test_thread_grabber_keeps_everything_when_fast():
    g = ThreadGrabber(paced(range(10), fps=10.0))  # 100 ms gaps: room for a loaded machine
    assert _slow_consumer(g, 0.0) == list(range(10))


def test_thread_grabber_surfaces_source_errors():
    def bad():
        yield 1
        raise OSError("device unplugged")

    with pytest.raises(OSError, match="unplugged"):
        _slow_consumer(ThreadGrabber(bad()), 0.05)


def test_process_grabber_reads_a_recording():
    make = functools.partial(open_recording, ROOT / "recordings" / "sample")
    g = ProcessGrabber(make, start=0, count=12)
    got = [f.index for f in g]
    g.close()
    assert got == sorted(got) and got[-1] == 11
    assert len(got) + g.dropped == 12


def test_process_grabber_drops_when_the_consumer_is_slow():
    make = functools.partial(open_recording, ROOT / "recordings" / "sample")
    g = ProcessGrabber(make, start=0, count=24, realtime=True)  # 30 fps from the timestamps
    got = [f.index for f in _slow_consumer(g, 0.2)]  # a 5 fps pipeline
    g.close()
    assert got == sorted(got) and got[-1] == 23
    assert g.dropped >= 10
