#!/usr/bin/env bash
# Regenerate the bundled sample recording recordings/sample/ with the project's own generator
# (core.synth.sequences): the `cam-move` sequence, varied albedo, 24 frames at 320x240, seed 0 (~4 MB).
# Usage: scripts/make_sample.sh [FRAMES] [WIDTHxHEIGHT]
set -euo pipefail
cd "$(dirname "$0")/.."
FRAMES="${1:-24}"
SIZE="${2:-320x240}"
PY=".venv/bin/python"
[ -x "$PY" ] || PY="python3"
TMP="$(mktemp -d recordings/.sample.XXXXXX)"
trap 'rm -rf "$TMP"' EXIT
"$PY" - "$TMP/rec" "$FRAMES" "$SIZE" <<'PYEOF'
import sys
from core import synth
out, frames, size = sys.argv[1], int(sys.argv[2]), tuple(int(v) for v in sys.argv[3].split("x"))
synth.generate("cam-move", out, albedo="varied", frames=frames, size=size, seed=0)
PYEOF
# keep the README, replace everything else
find recordings/sample -mindepth 1 ! -name README.md -exec rm -rf {} + 2>/dev/null || true
mkdir -p recordings/sample
cp -r "$TMP/rec/." recordings/sample/
du -sh recordings/sample
