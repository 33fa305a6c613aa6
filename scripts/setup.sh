#!/usr/bin/env bash
# One-time set-up, idempotent: system libraries (apt-get: Open3D needs libusb, headless GL needs
# EGL + Mesa, the OpenNI backend libopenni2-0, the window test Xvfb, `probeless export-web` needs npm
# to vendor three.js and its page test Debian's chromium), the virtual environment at .venv/, the
# pip packages and three.js (npm ci of app/web/package.json into .cache/web). Called by `make demo`
# and `make test`; safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

need=()
command -v npm >/dev/null 2>&1 || need+=(npm)
for pkg in libusb-1.0-0 libegl1 libgl1 libgl1-mesa-dri libglx-mesa0 libgomp1 libopenni2-0 xvfb python3-venv \
           chromium; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" -eq 0 ]; then
    echo "setup: installing system libraries: ${need[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >/dev/null
    apt-get install -y -qq "${need[@]}" >/dev/null
  elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
    echo "setup: installing system libraries with sudo: ${need[*]}"
    sudo apt-get update -qq >/dev/null
    sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
  else
    echo "setup: missing system libraries: ${need[*]}" >&2
    echo "setup: not root and no sudo; run: sudo apt-get install ${need[*]}" >&2
    exit 1
  fi
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $($PY --version)"
  $PY -m venv .venv
fi
stamp=.venv/.probeless-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "setup: installing pip packages into .venv (first time: a few minutes)"
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e ".[dev]"
  touch "$stamp"
fi

# three.js for `probeless export-web`, pinned by app/web/package.json + package-lock.json; the page
# gets a copy, so viewing it needs no network
web=.cache/web
if [ ! -f "$web/node_modules/three/package.json" ] || [ app/web/package-lock.json -nt "$web/.installed" ]; then
  echo "setup: vendoring three.js into $web (npm ci)"
  mkdir -p "$web"
  cp app/web/package.json app/web/package-lock.json "$web/"
  (cd "$web" && npm ci --no-audit --no-fund --loglevel=error >/dev/null)
  touch "$web/.installed"
fi
