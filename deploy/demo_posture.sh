#!/usr/bin/env bash
# Start a real-time sampler stack, command a posture, print how it got there; stop what it started.
# AHL_RECORD=FILE.rrd also records the run with the Rerun recorder.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${AHL_PYTHON:-$ROOT/.venv/bin/python}"
export AHL_RUN_DIR="${AHL_RUN_DIR:-$ROOT/runs/demo_posture}"
export AHL_HUB_PORT="${AHL_HUB_PORT:-7450}"
trap '"$ROOT/deploy/ahl" stop-all >/dev/null' EXIT
"$ROOT/deploy/ahl" hub start
AHL_SETTINGS="$ROOT/deploy/config/realtime.toml" "$ROOT/deploy/ahl" stack start demo
if [ -n "${AHL_RECORD:-}" ]; then "$ROOT/deploy/ahl" record demo "$AHL_RECORD"; fi
"$PY" "$ROOT/deploy/demo_posture.py" --connect "tcp/127.0.0.1:$AHL_HUB_PORT" --sampler-id demo
