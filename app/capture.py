"""Capture apart from processing. `ReadAhead` reads a recording's frames ahead, every one in
order (playback as fast as possible). For live capture the newest frame wins and stale frames
are dropped:

`ThreadGrabber` reads a frame source in a thread; `ProcessGrabber` in a child process (frames
come back through a pipe). Both keep only the latest frame, so a slow pipeline never works on an
old image and nothing queues up. `ClockedFrames` is for recordings played at their recorded
pace: no thread, the frame due now is read when the pipeline asks for one, so frames that would
be dropped are never read or decoded (a thread decoding every 640x480 frame at 30 fps takes
CPU from the pipeline on 2 cores). Open3D and numpy release the GIL in their heavy calls, but much
of the per-frame work is Python: benchmarks/bench_live.py measures the two against each other.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import threading
import time

import numpy as np


class ReadAhead:
    """Iterate every frame of `frames` (an iterator of RGBDFrame) in order, the next `depth` read
    and decoded in a thread while the caller works on the current one (OpenCV's decoding releases
    the GIL). An error the reader meets is raised where it happened: after the frames read before
    it. `close()` (or leaving the loop) stops the reader; plain iteration of `frames` is the
    reference (tests/app/test_capture.py)."""

    _END = object()

    def __init__(self, frames, depth: int = 2):
        self._it = iter(frames)
        self._q: queue.Queue = queue.Queue(max(1, int(depth)))
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, name="read-ahead", daemon=True)
        self._t.start()

    def _put(self, item) -> bool:
        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _run(self):
        try:
            for f in self._it:
                if not self._put((f, None)):
                    return
        except BaseException as e:  # surfaced to the consumer at this point of the sequence
            self._put((None, e))
            return
        self._put((self._END, None))

    def __iter__(self):
        try:
            while True:
                try:
                    f, err = self._q.get(timeout=0.5)
                except queue.Empty:
                    if self._stop.is_set():
                        return  # closed
                    if self._t.is_alive():
                        continue
                    try:  # the reader ended: what it put last, else nothing more comes
                        f, err = self._q.get_nowait()
                    except queue.Empty:
                        return
                if err is not None:
                    raise err
                if f is self._END:
                    return
                yield f
        finally:
            self.close()

    def close(self) -> None:
        self._stop.set()
        self._t.join(timeout=5)


class ThreadGrabber:
    """Iterate the newest frames of `frames` (an iterator of RGBDFrame) read in a thread."""

    def __init__(self, frames):
        self._it = iter(frames)
        self._cond = threading.Condition()
        self._latest = None
        self._done = False
        self._error: BaseException | None = None
        self.read = 0
        self.dropped = 0
        self._t = threading.Thread(target=self._run, name="capture", daemon=True)
        self._t.start()

    def _run(self):
        try:
            for f in self._it:
                with self._cond:
                    if self._latest is not None:
                        self.dropped += 1
                    self._latest = f
                    self.read += 1
                    self._cond.notify()
        except BaseException as e:  # surfaced to the consumer
            self._error = e
        finally:
            with self._cond:
                self._done = True
                self._cond.notify()

    def __iter__(self):
        while True:
            with self._cond:
                while self._latest is None and not self._done:
                    self._cond.wait(0.5)
                if self._error is not None:
                    raise self._error
                if self._latest is None and self._done:
                    return
                f, self._latest = self._latest, None
            yield f


def _child(make_source, kwargs, conn, stop):
    """Read in a thread, send the newest: while a send blocks (the consumer is busy) the reader
    keeps replacing the pending frame, so stale frames are dropped here, not queued in the pipe."""
    src = make_source()
    grab = ThreadGrabber(src.frames(**kwargs))
    try:
        for f in grab:
            if stop.is_set():
                break
            conn.send(f)
    finally:
        conn.send(("dropped", grab.dropped))
        conn.send(None)
        src.close()


class ProcessGrabber:
    """Like ThreadGrabber, but the source runs in a child process: `make_source` is a picklable
    zero-argument callable returning a FrameSource; `kwargs` go to its frames()."""

    def __init__(self, make_source, **kwargs):
        ctx = mp.get_context("spawn")
        self._recv, send = ctx.Pipe(duplex=False)
        self._stop = ctx.Event()
        self._p = ctx.Process(target=_child, args=(make_source, kwargs, send, self._stop), daemon=True)
        self._p.start()
        self.read = 0
        self.dropped = 0

    def __iter__(self):
        while True:
            f = self._recv.recv()  # block for at least one
            if f is None:
                return
            if isinstance(f, tuple):  # ("dropped", n) from the child's reader
                self.dropped += f[1]
                continue
            self.read += 1
            while self._recv.poll():  # drain: keep only the newest
                g = self._recv.recv()
                if g is None:
                    yield f
                    return
                if isinstance(g, tuple):
                    self.dropped += g[1]
                    continue
                self.read += 1
                self.dropped += 1
                f = g
            yield f

    def close(self):
        self._stop.set()
        self._p.join(2)
        if self._p.is_alive():
            self._p.terminate()


class ClockedFrames:
    """Iterate a seekable FrameSource (len, [i], timestamps) at its recorded pace, newest frame
    first: each step returns the latest frame whose recorded time has come (waiting for the next
    one when the pipeline is faster than the recording); the frames skipped over are counted in
    `dropped`, not read. `loop` starts over (and restarts the clock) at the end."""

    def __init__(self, source, start: int = 0, count: int | None = None, loop: bool = False):
        n = len(source)
        if start < 0 or start >= max(n, 1):
            raise IndexError(f"start {start} out of range (recording has {n} frames)")
        self._src = source
        self._start = start
        self._stop = n if count is None else min(n, start + max(count, 0))
        ts = np.asarray(source.timestamps[start:self._stop], dtype=float)
        self._sched = np.maximum.accumulate(ts) - (ts[0] if len(ts) else 0.0)
        self.loop = loop
        self.read = 0
        self.dropped = 0

    def __iter__(self):
        m = len(self._sched)
        while m:
            t0 = time.monotonic()
            k = -1
            while True:
                el = time.monotonic() - t0
                due = int(np.searchsorted(self._sched, el, side="right")) - 1  # latest due
                nxt = max(due, k + 1)
                if nxt >= m:
                    break
                wait = self._sched[nxt] - el
                if wait > 0:
                    time.sleep(wait)
                self.dropped += nxt - k - 1
                k = nxt
                self.read += 1
                yield self._src[self._start + k]
            self.dropped += m - 1 - k
            if not self.loop:
                return


def paced(frames, fps: float):
    """Re-time an iterator of frames to arrive at `fps` (a camera's pace), never early."""
    t0 = time.perf_counter()
    for i, f in enumerate(frames):
        delay = t0 + i / fps - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        yield f
