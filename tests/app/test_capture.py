"""Capture apart from processing: the newest frame wins, nothing queues, errors surface; read-ahead
keeps every frame in order."""

import functools
import time

import pytest

from app.capture import ClockedFrames, ProcessGrabber, ReadAhead, ThreadGrabber, paced
from core.io.recordings import open_recording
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


@pytest.mark.slow
def test_process_grabber_drops_when_the_consumer_is_slow():
    make = functools.partial(open_recording, ROOT / "recordings" / "sample")
    g = ProcessGrabber(make, start=0, count=24, realtime=True)  # 30 fps from the timestamps
    got = [f.index for f in _slow_consumer(g, 0.2)]  # a 5 fps pipeline
    g.close()
    assert got == sorted(got) and got[-1] == 23
    assert g.dropped >= 10


class _Seekable:
    """A recording stand-in: frames are their indices, 100 fps timestamps, reads counted."""

    def __init__(self, n, fps=100.0):
        self.timestamps = [i / fps for i in range(n)]
        self.reads = []

    def __len__(self):
        return len(self.timestamps)

    def __getitem__(self, i):
        self.reads.append(i)
        return i


def test_clocked_frames_read_only_what_is_used():
    src = _Seekable(40)  # 0.4 s at 100 fps
    g = ClockedFrames(src)
    got = _slow_consumer(g, 0.05)  # a 20 fps pipeline
    assert got == sorted(got) and len(set(got)) == len(got)
    assert got[-1] == 39  # the last frame is not lost
    assert src.reads == got  # nothing read that was dropped
    assert len(got) + g.dropped == 40 and g.dropped > 20
    # newest first: after a 50 ms pause the frame taken is ~5 frames on (loaded machine: >= 3)
    assert min(b - a for a, b in zip(got[1:-1], got[2:-1])) >= 3


def test_clocked_frames_keep_pace_and_everything_when_fast():
    src = _Seekable(10, fps=20.0)
    t = time.monotonic()
    got = _slow_consumer(ClockedFrames(src, start=2, count=6), 0.0)
    assert got == [2, 3, 4, 5, 6, 7]
    assert time.monotonic() - t >= 5 / 20.0 - 0.01  # at the recorded pace, never early


def test_clocked_frames_loop_and_range_errors():
    src = _Seekable(5, fps=1000.0)
    it = iter(ClockedFrames(src, loop=True))
    got = [next(it) for _ in range(12)]
    assert got[0] == 0 and got == sorted(got[:got.index(0, 1)]) + got[got.index(0, 1):]
    assert got.count(0) >= 2  # started over
    with pytest.raises(IndexError):
        ClockedFrames(src, start=5)


def test_read_ahead_gives_every_frame_in_order_as_plain_reading_does():
    """The bundled recording through ReadAhead with a slow consumer: the same frames, bitwise,
    in the same order, as iterating the recording."""
    src = open_recording(ROOT / "recordings" / "sample")
    plain = list(src.frames(count=6))
    got = _slow_consumer(ReadAhead(src.frames(count=6)), 0.02)
    assert [f.index for f in got] == [f.index for f in plain]
    assert all((a.color == b.color).all() and (a.depth == b.depth).all() for a, b in zip(got, plain, strict=True))


def test_read_ahead_raises_the_readers_error_after_the_frames_before_it():
    def frames():
        yield from range(5)
        raise ValueError("frame 5: broken.png: not an image")

    got = []
    with pytest.raises(ValueError, match="frame 5"):
        for f in ReadAhead(frames()):
            got.append(f)
    assert got == [0, 1, 2, 3, 4]


def test_read_ahead_stops_reading_when_closed():
    """Leaving the loop early: the reader stops within `depth` frames of the consumer."""
    read = []

    def frames():
        for i in range(1000):
            read.append(i)
            yield i

    r = ReadAhead(frames(), depth=2)
    for f in r:
        if f == 3:
            break
    r.close()
    assert not r._t.is_alive()
    assert len(read) <= 3 + 1 + 2 + 1  # the frame handed over, the queue, one in the reader's hand


def test_read_ahead_iterated_again_ends_instead_of_waiting():
    r = ReadAhead(iter(range(3)))
    assert list(r) == [0, 1, 2]
    t = time.perf_counter()
    assert list(r) == [] and time.perf_counter() - t < 2.0
