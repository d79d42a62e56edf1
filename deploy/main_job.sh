#!/usr/bin/env bash
# The main job on built-in defaults: the stages that exist, end to end.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
echo "== 1. real-time stack: command a posture, compare torques"
bash "$ROOT/deploy/demo_posture.sh"
