"""scripts/gpu_check.sh: one line where there is no NVIDIA GPU; its reconstruction part records
a missing CUDA device as an error and still scores the CPU path."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_without_a_gpu_it_ends_with_one_line(tmp_path):
    fake = tmp_path / "bin"
    fake.mkdir()
    (fake / "nvidia-smi").write_text("#!/bin/sh\necho 'No devices were found'\nexit 6\n")
    (fake / "nvidia-smi").chmod(0o755)
    env = {**os.environ, "PATH": f"{fake}:{os.environ['PATH']}"}
    p = subprocess.run(["bash", str(ROOT / "scripts" / "gpu_check.sh")], capture_output=True, text=True,
                       env=env, timeout=30)
    assert p.returncode == 3, p.stderr
    assert p.stdout.strip().splitlines() == [
        "gpu_check: no NVIDIA GPU here (nvidia-smi is missing or lists none); nothing was run"]
    assert p.stderr == ""


@pytest.mark.slow
def test_reconstruction_part_on_cpu_and_a_missing_cuda_device():
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import gpu_check
    finally:
        sys.path.pop(0)
    try:
        import open3d as o3d
        has_cuda = o3d.core.cuda.is_available()
    except Exception:  # noqa: BLE001
        has_cuda = False
    r = gpu_check.reconstruction(frames=6, size=(160, 120))
    assert 0 <= r["CPU:0"]["ate_mm"] < 20 and r["CPU:0"]["states"].get("lost", 0) == 0
    if has_cuda:
        assert r["ate_difference_mm"] < 1.0
    else:
        assert "CUDA" in r["CUDA:0"]["error"] and "ate_difference_mm" not in r
