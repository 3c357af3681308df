#!/usr/bin/env bash
# One-time (idempotent) set-up on a fresh machine: system libraries for offscreen MuJoCo
# (EGL on Mesa's software rasteriser) and Chromium for the browser tests, then the
# project's virtual environment. Safe to re-run: it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
want_apt=()
have() { dpkg -s "$1" >/dev/null 2>&1; }
for p in libegl1 libgl1 libgles2 libegl-mesa0 libgl1-mesa-dri; do have "$p" || want_apt+=("$p"); done
if [[ "${STUDIO_BROWSER_TESTS:-1}" == 1 ]]; then have chromium || want_apt+=(chromium); fi
if ((${#want_apt[@]})); then
  echo "bootstrap: apt-get install ${want_apt[*]}" >&2
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq >/dev/null && apt-get install -y -qq --no-install-recommends "${want_apt[@]}" >/dev/null
fi
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null || PY=python3
if [[ ! -x .venv/bin/python ]]; then
  "$PY" -m venv .venv
  .venv/bin/python -m pip install -q --upgrade pip
fi
# torch first and pinned: the CPU build lies on this machine's disk; anything else pulls CUDA.
.venv/bin/python -c "import torch" 2>/dev/null || .venv/bin/pip install -q torch==2.13.0
stamp=.venv/.studio-installed
if [[ ! -f $stamp || pyproject.toml -nt $stamp ]]; then
  .venv/bin/pip install -q -e ".[test]"
  touch "$stamp"
fi
