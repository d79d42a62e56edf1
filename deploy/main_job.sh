#!/usr/bin/env bash
# The main job on built-in defaults, end to end: a real-time stack reaches a commanded posture;
# a dataset is sampled through the services and a default model trained (models/default);
# the full hand-guiding stack follows a scripted push and stops after release.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
echo "== 1. real-time stack: command a posture, compare torques"
bash "$ROOT/deploy/demo_posture.sh"
echo "== 2. sample datasets and train the default models (models/default)"
# Models from before artifacts recorded their provenance (robot description) are rebuilt: the
# interaction service refuses a model that does not say which robot it was learned on.
if ! "${AHL_PYTHON:-$ROOT/.venv/bin/python}" -c "import json, sys; m = json.load(open(sys.argv[1])); sys.exit(0 if (m.get('provenance') or {}).get('robot') else 1)" \
     "$ROOT/models/default/fixed_0kg.json" 2>/dev/null; then
  AHL_REBUILD=1 bash "$ROOT/deploy/build_default_model.sh"
fi
echo "== 3. hand guiding: real-time stack, model server, interaction, scripted push"
bash "$ROOT/deploy/demo_handling.sh"
