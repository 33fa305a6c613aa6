"""benchmarks/bench_light.py: one tiny reconstruction-free run and its summary."""

from __future__ import annotations

import numpy as np

from core.config import load_config
from core.io.recordings import open_recording
from core.synth import ensure_sequence
from tests.conftest import load_benchmark


def test_run_source_scores_direction_and_both_map_errors():
    bl = load_benchmark("bench_light")
    src = open_recording(ensure_sequence("static", "uniform", 4, (80, 60), 0, progress=False))
    rows = bl.run_source(src, load_config().light, 2, 4)
    assert len(rows) == 4
    s = bl.summarise(rows)
    # a still light seen from a still camera: the direction is found (0.93-0.94 on this tiny 80x60
    # run; the full-size sequences score 0.99) and steady from frame to frame
    assert s["fallback_frames"] == 0
    assert s["dot_mean"] > 0.9 and s["dot_std"] < 0.02
    # the radiance-map error carries the truth's band 3, the irradiance error does not
    assert np.isfinite(s["irr_error_median"]) and 0 <= s["irr_error_median"] < s["env_error_median"]
