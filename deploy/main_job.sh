#!/usr/bin/env bash
# The main job on built-in defaults, end to end, on the ur5 robot profile (friction, current-based
# torque sensing, command latency; shared/ur5/profiles.py): a real-time stack reaches a commanded
# posture; datasets are sampled through the services and the default models trained; the full
# hand-guiding stack follows a scripted push and stops after release.
#   deploy/main_job.sh [--profile ur5|ideal|ur5_cb3]
# Models: models/default (ur5), models/default-<profile> for the others.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${AHL_PYTHON:-$ROOT/.venv/bin/python}"
PROFILE="${AHL_PROFILE:-ur5}"
while [ $# -gt 0 ]; do
  case "$1" in
    --profile) PROFILE="${2:?--profile needs a name}"; shift 2 ;;
    --profile=*) PROFILE="${1#--profile=}"; shift ;;
    *) echo "usage: $0 [--profile ur5|ideal|ur5_cb3]" >&2; exit 2 ;;
  esac
done
export AHL_PROFILE="$PROFILE"
MODELS="$ROOT/models/default"
[ "$PROFILE" = ur5 ] || MODELS="$ROOT/models/default-$PROFILE"
export AHL_MODEL_DIR="${AHL_MODEL_DIR:-$MODELS}"
echo "== robot profile: $PROFILE (models: $AHL_MODEL_DIR)"
echo "== 1. real-time stack: command a posture, compare torques"
bash "$ROOT/deploy/demo_posture.sh"
echo "== 2. sample datasets and train the default models"
# Models that do not record the robot profile they were learned on, or record another, are rebuilt:
# the interaction service refuses a model of another robot.
if ! "$PY" -c "import json, sys; m = json.load(open(sys.argv[1])); r = (m.get('provenance') or {}).get('robot') or {}; sys.exit(0 if (r.get('profile') or {}).get('name') == sys.argv[2] else 1)" \
     "$AHL_MODEL_DIR/fixed_0kg.json" "$PROFILE" 2>/dev/null; then
  AHL_REBUILD=1 bash "$ROOT/deploy/build_default_model.sh" "$AHL_MODEL_DIR"
fi
echo "== 3. hand guiding: real-time stack, model server, interaction, scripted push"
bash "$ROOT/deploy/demo_handling.sh"
