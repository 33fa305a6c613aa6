"""PROBELESS_DETERMINISTIC=1: tracked runs are bitwise reproducible (core.determinism)."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import pytest

from core import determinism
from tests.conftest import ROOT

# one tracked run in a fresh interpreter: prints the CPUs it may use and a hash of every frame's
# pose and light (the light depends on the poses, the fusion and the sampler's geometry)
RUN = """
import hashlib, os, sys
import numpy as np
sys.path.insert(0, {root!r})
from app.pipeline import Pipeline
from core.config import load_config
from core.io.recordings import open_recording
src = open_recording({path!r})
pipe = Pipeline(load_config(overrides={{"method": "ART4"}}), src.intrinsics, None, poses="track",
                render=False)
h = hashlib.sha256()
for f in src.frames():
    r = pipe.step(f)
    h.update(np.ascontiguousarray(r.world_from_camera).tobytes())
    h.update(np.ascontiguousarray(r.light.sh).tobytes())
print(len(os.sched_getaffinity(0)), h.hexdigest())
"""


def test_requested_reads_the_variable():
    assert determinism.requested({determinism.ENV: "1"})
    assert determinism.requested({determinism.ENV: " True "})
    assert determinism.requested({determinism.ENV: "on"})
    for v in ("", "0", "false", "no", "2"):
        assert not determinism.requested({determinism.ENV: v})
    assert not determinism.requested({})


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="no CPU affinity here")
def test_pin_one_cpu_takes_the_lowest_cpu_and_warns_after_open3d(monkeypatch):
    import open3d  # noqa: F401  (loaded, as in any test process: the warning's case)

    calls = []
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {3, 1, 2})
    monkeypatch.setattr(os, "sched_setaffinity", lambda pid, cpus: calls.append((pid, cpus)))
    with pytest.warns(RuntimeWarning, match="Open3D was imported before core"):
        assert determinism.pin_one_cpu() == 1
    assert calls == [(0, {1})]
    monkeypatch.delitem(sys.modules, "open3d")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert determinism.pin_one_cpu() == 1


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="no CPU affinity here")
def test_deterministic_runs_agree_bitwise(synth_seq):
    """Two processes track and estimate the same 12 frames; with the variable set they agree to
    the last bit. (Without it they differ on a machine with more than one CPU: the poses by 1e-8
    to 3e-5 from the first tracked frame on, from Open3D's parallel reductions; not asserted,
    since on one CPU they agree either way.)"""
    path = synth_seq("light-switch", "uniform", 12, (160, 120))
    env = {**os.environ, determinism.ENV: "1"}
    code = RUN.format(root=str(ROOT), path=str(path))
    outs = []
    for _ in range(2):
        p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                           timeout=300, cwd=ROOT)
        assert p.returncode == 0, p.stderr[-2000:]
        outs.append(p.stdout.split()[-2:])
    assert outs[0][0] == "1"  # pinned to one CPU
    assert outs[0] == outs[1]
