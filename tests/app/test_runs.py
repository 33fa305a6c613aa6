"""app.runs: the summary lines a run prints and the sustained FPS it reports."""

from __future__ import annotations

import numpy as np
import pytest

from app.runs import SUSTAINED_FROM, frame_timing, print_summary, summarise


def test_frame_timing_counts_from_frame_sustained_from():
    """Ten slow warm-up frames, then one frame every 0.1 s with every fifth 0.3 s: the FPS is the
    later frames over their wall time, the p50 / p90 their spacing."""
    ends = list(np.cumsum([1.0] * SUSTAINED_FROM))
    gaps = [0.3 if i % 5 == 4 else 0.1 for i in range(20)]
    ends += list(ends[-1] + np.cumsum(gaps))
    fps, ms = frame_timing(ends)
    t = ends[SUSTAINED_FROM:]
    assert fps == pytest.approx((len(t) - 1) / (t[-1] - t[0]))
    assert ms["p50"] == pytest.approx(100.0) and ms["p90"] == pytest.approx(300.0)
    assert frame_timing(ends[: SUSTAINED_FROM + 1]) is None
    s = summarise([{"total": 100.0}] * len(ends), ["tracking"] * len(ends), frame_ends=ends)
    assert s["sustained_fps"] == pytest.approx(fps) and s["frame_ms"] == ms


def test_print_summary_lines(capsys):
    pose = np.eye(4)
    pose[:3, 3] = (1.045, 0.339, 2.457)
    print_summary({"frames": 3, "fps": 2.345678, "median_ms": {"track": 12.0, "rt": 3.25},
                   "pieces": [{"name": "side_table", "world_from_object": pose.tolist()}],
                   "objects": "none"})
    assert capsys.readouterr().out.splitlines() == [
        "frames: 3", "fps: 2.35", "median_ms: track=12.00, rt=3.25",
        "pieces: side_table at (+1.04, +0.34, +2.46) m", "objects: none"]
