"""Regression: Open3D 0.20's ray_cast could march forever when the low-res raycast size was not
divisible by the range-map factor (80x60 with factor 8 hung within ~25 frames here)."""

import subprocess
import sys

import pytest

from core.reconstruction.raycast import range_map_factor
from tests.conftest import ROOT

SCRIPT = r"""
import sys
import open3d as o3d
o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
from core.config import load_config
from core.reconstruction.reconstruction import Reconstruction
from core.io.recordings import open_recording
src = open_recording(sys.argv[1])
frames = [src[i] for i in range(min(len(src), 8))]
cfg = load_config().reconstruction
n = 0
for _ in range(12):  # fresh grids: the hang showed up on the first frames of a new grid
    rec = Reconstruction(cfg, src.intrinsics)
    for f in frames:
        rec.process(f, pose=f.world_from_camera)
        n += 1
print("frames", n)
"""


def test_range_map_factor_divides_both_sides():
    assert range_map_factor(320, 240) == 8
    assert range_map_factor(80, 60) == 4
    assert range_map_factor(96, 72) == 8
    assert range_map_factor(81, 61) == 1
    for w, h in ((80, 60), (100, 75), (160, 120), (42, 30)):
        f = range_map_factor(w, h)
        assert w % f == 0 and h % f == 0


@pytest.mark.slow
def test_many_small_raycasts_finish(synth_seq):
    seq = synth_seq("static", "uniform")  # 160x120 -> 80x60 raycasts (tracking_scale 0.5)
    p = subprocess.run([sys.executable, "-c", SCRIPT, str(seq)], cwd=ROOT, capture_output=True,
                       text=True, timeout=240)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "frames 96" in p.stdout
