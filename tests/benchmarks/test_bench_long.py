"""benchmarks/bench_long.py: the ping-pong order and a short run's windows, table and plot."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import load_benchmark


@pytest.fixture(scope="module")
def bl():
    return load_benchmark("bench_long")


def test_ping_pong_never_jumps(bl):
    order = list(bl.ping_pong(4, 13))
    assert order == [0, 1, 2, 3, 2, 1, 0, 1, 2, 3, 2, 1, 0]
    assert max(abs(a - b) for a, b in zip(order, order[1:])) == 1
    assert list(bl.ping_pong(1, 3)) == [0, 0, 0]


def test_rss_is_a_plausible_number(bl):
    assert 10 < bl.rss_mb() < 1e6


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_short_run_reports_every_window(bl, tmp_path):
    res = bl.main(["--frames", "24", "--every", "8", "--source-frames", "6", "--size", "160x120",
                   "--sequence", "static", "--no-render", "--json", str(tmp_path / "l.json"),
                   "--plot", str(tmp_path / "l.png")])
    ws = res["windows"]
    assert [w["frame"] for w in ws] == [8, 16, 24]
    for w in ws:
        assert w["rss_mb"] > 10 and w["ms"]["total"] > 0 and w["blocks"] > 0
        assert w["lost"] == 0 and np.isfinite(w["dot"])
        assert set(w) >= {"keyframes", "world_cells", "label_cells", "wall_s"}
        assert 0 <= w["step_mm"] < 5 and w["drift_mm"] < 20
    # a still camera in a room it has seen: the model stops growing (+67 of 3,234 blocks on this
    # run, sensor noise at the surfaces' edges) and the light is as good at the end as at the start
    g = res["growth"]
    assert 0 <= g["blocks"] < 0.1 * ws[0]["blocks"]
    assert abs(g["dot"]) < 0.1 and min(w["dot"] for w in ws) > 0.8
    assert json.loads((tmp_path / "l.json").read_text())["frames"] == 24
    assert (tmp_path / "l.png").stat().st_size > 10_000


def test_step_error_is_the_step_against_the_true_step(bl):
    def t(x):
        P = np.eye(4)
        P[0, 3] = x
        return P

    assert bl.step_error_mm(t(0.0), t(0.01), t(0.0), t(0.01)) == pytest.approx(0.0, abs=1e-9)
    assert bl.step_error_mm(t(0.0), t(0.013), t(0.0), t(0.01)) == pytest.approx(3.0)
    # an offset both poses share (drift) is not jitter
    assert bl.step_error_mm(t(0.5), t(0.51), t(0.0), t(0.01)) == pytest.approx(0.0, abs=1e-9)
