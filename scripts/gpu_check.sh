#!/usr/bin/env bash
# The GPU path on a machine with an NVIDIA GPU, in one go: set-up, the GL tests on NVIDIA's EGL,
# the reconstruction on CUDA:0 against CPU:0 (ATE on a synthetic sequence), bench_live, and one
# JSON of the numbers (scripts/gpu_check.py). Without an NVIDIA GPU it ends with one line.
#   bash scripts/gpu_check.sh [OUT_JSON]      (default: out/gpu_check.json, or $OUT/gpu_check.json)
set -uo pipefail
cd "$(dirname "$0")/.."
if ! command -v nvidia-smi >/dev/null 2>&1 || ! nvidia-smi -L 2>/dev/null | grep -q "^GPU "; then
  echo "gpu_check: no NVIDIA GPU here (nvidia-smi is missing or lists none); nothing was run"
  exit 3
fi
out=${1:-${OUT:-out}/gpu_check.json}
if [ ! -x .venv/bin/python ] || [ ! -f .venv/.probeless-installed ]; then
  bash scripts/setup.sh || { echo "gpu_check: set-up failed (see above)"; exit 1; }
fi
# NVIDIA's EGL through glvnd, where its vendor file is installed (else libglvnd picks what it finds)
for f in /usr/share/glvnd/egl_vendor.d/10_nvidia.json /etc/glvnd/egl_vendor.d/10_nvidia.json; do
  [ -f "$f" ] && export __EGL_VENDOR_LIBRARY_FILENAMES="$f" && break
done
exec .venv/bin/python scripts/gpu_check.py "$out"
