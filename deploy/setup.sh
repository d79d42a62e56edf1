#!/usr/bin/env bash
# One command on a fresh machine: install everything into .venv, then run the main job end to end
# on its built-in defaults (deploy/main_job.sh). Set AHL_SKIP_MAIN_JOB=1 to only install.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
PYTHON="${PYTHON:-python3}"

if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
# torch first and pinned: the CPU build on disk. An unpinned torch pulls a multi-GB CUDA build.
.venv/bin/python -m pip install -q "torch==2.13.0"
.venv/bin/python -m pip install -q -e ".[dev]"

# Headless Chromium for the browser check of the Rerun web viewer (Debian package).
if ! command -v chromium >/dev/null 2>&1; then
  if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  else
    echo "warning: chromium missing and cannot be installed here (need root + apt-get): the browser test will fail" >&2
  fi
fi

if [ "${AHL_SKIP_MAIN_JOB:-0}" != 1 ]; then
  bash deploy/main_job.sh
fi
echo "setup done: run the tests with  .venv/bin/python -m pytest -q"
