#!/usr/bin/env bash
# All datasets of docs/results.md for one robot profile, 15625 postures each, into data/PROFILE/:
#   deploy/datasets.sh [--profile ideal|ur5] [SAMPLERS] [ARMS]     (default profile ur5; SAMPLERS and ARMS
#   as deploy/collect.sh: deploy/config/collect.toml)
# The paper's six (fixed_{0,1,3,5}kg, random_0_5kg, random_5_10kg), the four uniform_{0,1,3,5}kg and
# the mass/CoG presets of the payload estimation (cond_5kg_{x,y,z}, random_cog_0_5kg). A complete
# dataset is checked and kept; a partial one is resumed. Every preset is collected even when the check
# of another one (lab.datacheck) reports problems; those are listed at the end (exit status 1).
# Data: ${AHL_DATA_DIR:-data}/PROFILE/PRESET; logs: ${AHL_RUN_DIR:-runs}/datasets-PROFILE-PRESET.log.
set -uo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PROFILE=ur5
if [ "${1:-}" = "--profile" ]; then PROFILE="${2:?--profile ideal|ur5}"; shift 2; fi
RUNS="${AHL_RUN_DIR:-$ROOT/runs}"
export AHL_PROFILE="$PROFILE" AHL_DATA_DIR="${AHL_DATA_DIR:-$ROOT/data}/$PROFILE" AHL_HUB_PORT="${AHL_HUB_PORT:-7491}"
mkdir -p "$RUNS"
failed=()
child=""
# Stopped (SIGTERM, Ctrl-C): the collection under way ends too (collect.sh stops what it started).
trap '[ -n "$child" ] && kill "$child" 2>/dev/null; wait 2>/dev/null; exit 143' TERM INT
for preset in fixed_0kg fixed_1kg fixed_3kg fixed_5kg random_0_5kg random_5_10kg \
              uniform_0kg uniform_1kg uniform_3kg uniform_5kg \
              cond_5kg_x cond_5kg_y cond_5kg_z random_cog_0_5kg; do
  log="$RUNS/datasets-$PROFILE-$preset.log"
  echo "[$PROFILE] $preset" >&2
  AHL_RUN_DIR="$RUNS/datasets-$PROFILE-$preset" \
    bash "$ROOT/deploy/collect.sh" "$preset" "${1:-}" "${2:-}" > "$log" 2>&1 &
  child=$!
  wait "$child" || failed+=("$preset")
  child=""
done
if [ ${#failed[@]} -gt 0 ]; then
  echo "[$PROFILE] collection failed or lab.datacheck reported problems: ${failed[*]} (see $RUNS/datasets-$PROFILE-<preset>.log)" >&2
  exit 1
fi
