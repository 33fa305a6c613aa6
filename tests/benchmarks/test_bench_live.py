"""benchmarks/bench_live.py and bench_schedules.py run end to end on a short synthetic sequence and
write JSON whose numbers hang together (the timings themselves are measured, not tested)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import ROOT


def _run(script: str, *argv: str) -> None:
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *argv], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]


@pytest.mark.slow
def test_bench_live_rows_per_schedule_and_mode(tmp_path):
    out = tmp_path / "live.json"
    _run("bench_live.py", "--frames", "16", "--size", "160x120", "--modes", "serial,clocked",
         "--schedules", "every-frame,stagger3", "--json", str(out))
    rows = json.loads(out.read_text())["rows"]
    assert [(r["schedule"], r["mode"]) for r in rows] == [
        ("every-frame", "serial"), ("every-frame", "clocked"), ("stagger3", "serial"), ("stagger3", "clocked")]
    for r in rows:
        assert r["processed"] + r["dropped"] == r["offered"] == 15, r
        assert r["fps"] > 0 and r["median_ms"]["total"] > 0
    for r in rows:
        if r["mode"] == "serial":
            assert r["dropped"] == 0 and 0 < r["p50_ms"] <= r["p90_ms"]
    # the stagger3 loop runs the light on one frame in three: its median light stage is ~0
    ef, st = rows[0]["median_ms"], rows[2]["median_ms"]
    assert ef["light"] > 1.0 and st["light"] < 0.1 * ef["light"]


@pytest.mark.slow
def test_bench_schedules_compares_with_every_frame(tmp_path):
    out, png = tmp_path / "s.json", tmp_path / "s.png"
    _run("bench_schedules.py", "--frames", "14", "--size", "160x120", "--sequences", "static",
         "--schedules", "every-frame,alternate", "--json", str(out), "--plot", str(png))
    rows = json.loads(out.read_text())["rows"]
    assert [r["schedule"] for r in rows] == ["every-frame", "alternate"]
    for r in rows:
        assert r["dot"] > 0.9, r  # the static room's light is found
        assert 0 < r["quality_vs_rm"] <= 100 and r["ate_mm"] < 20 and r["fps"] > 0
    assert png.stat().st_size > 10_000
