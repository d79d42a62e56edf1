#!/usr/bin/env bash
# Build the default models of the hand-guiding demo into models/default/ (~2-3 min on 2 cores):
#   fixed_0kg          fixed-payload ELM, trained on 8000 uniform postures collected at 0 kg
#   param              parameterised ELM, model space with a readout affine in the payload
#                      (model_space_linear: W(p) = A + p B; the static torque is linear in the payload
#                      mass), trained on 8000 uniform postures at 0 kg and at 3 kg
# Uniform, not the paper's grid: a grid has only n values per joint, and an ELM trained on it is
# accurate at those values only (between them its error reached tens of Nm: docs/handling_results.md).
#   friction_band      (friction profiles: the data is two-sided) the friction band's half-width per
#                      joint as a function of (q, payload), from both datasets: per-posture
#                      thresholds for the interaction service (--band-model, docs/handling.md)
#   payload            (only with AHL_WITH_PREDICTOR=1) payload predictor (q, tau) -> kg, Method I,
#                      on 3000 uniform postures with payloads uniform in 0..5 kg
# Re-running reuses collected data (the collector resumes); set AHL_REBUILD=1 to start over.
# Every model is signed with OUT_DIR/model.key (created when missing, mode 600, git-ignored): the
# interaction service loads only models a key it trusts signed (docs/security.md, "Model keys").
#   deploy/build_default_model.sh [OUT_DIR=models/default]
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${AHL_PYTHON:-$ROOT/.venv/bin/python}"
OUT="${1:-$ROOT/models/default}"
DATA="$OUT/data"
[ "${AHL_REBUILD:-0}" = 1 ] && rm -rf "$OUT"
mkdir -p "$OUT"
export AHL_DATA_DIR="$DATA" AHL_HUB_PORT="${AHL_HUB_PORT:-7461}"
t0=$SECONDS
echo "== collect fixed_0kg (8000 uniform postures)"
AHL_RUN_DIR="$ROOT/runs/build-default-fixed" bash "$ROOT/deploy/collect.sh" fixed_0kg "" "" --generator uniform --count 8000
echo "== collect fixed_3kg (8000 uniform postures at 3 kg)"
AHL_RUN_DIR="$ROOT/runs/build-default-fixed3" bash "$ROOT/deploy/collect.sh" fixed_3kg "" "" --generator uniform --count 8000
echo "== train (signed with $OUT/model.key)"
KEY="$OUT/model.key"
"$PY" -m lab.trainer keygen --key "$KEY" --if-missing
"$PY" -m lab.trainer train --kind fixed --data "$DATA/fixed_0kg" --out "$OUT/fixed_0kg" \
  --hidden 750 --ridge-lambda 1e-5 --eval "$DATA/fixed_0kg" --sign-key "$KEY"
"$PY" -m lab.trainer train --kind model_space_linear --data "$DATA/fixed_0kg" "$DATA/fixed_3kg" --out "$OUT/param" \
  --hidden 750 --ridge-lambda 1e-5 --eval "$DATA/fixed_3kg" --sign-key "$KEY"
if [ "${AHL_PROFILE:-ur5}" != ideal ]; then
  "$PY" -m lab.trainer train --kind friction_band --data "$DATA/fixed_0kg" "$DATA/fixed_3kg" --out "$OUT/friction_band" \
    --hidden 300 --ridge-lambda 1e-4 --eval "$DATA/fixed_3kg" --sign-key "$KEY"
fi
if [ "${AHL_WITH_PREDICTOR:-0}" = 1 ]; then
  AHL_RUN_DIR="$ROOT/runs/build-default-random" bash "$ROOT/deploy/collect.sh" random_0_5kg "" "" --generator uniform --count 3000
  "$PY" -m lab.trainer train --kind payload_predictor --data "$DATA/random_0_5kg" --out "$OUT/payload" \
    --hidden 500 --ridge-lambda 1e-6 --eval "$DATA/random_0_5kg" --sign-key "$KEY"
fi
echo "== models in $OUT ($((SECONDS - t0)) s):"
ls "$OUT"/*.json
# The parameterised model's payload estimate on fresh postures (the eval set's test split).
"$PY" - "$OUT/param.json" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))
e = m["eval_datasets"][0]
print("param model: payload RMSE %.3f kg over %d %s postures of %s" % (m["metrics"]["payload_rmse_kg"], e["rows"], e["split"], e["path"]))
PY
