#!/usr/bin/env bash
# Collect one dataset preset with N sampler stacks of K arms on this machine.
#   deploy/collect.sh PRESET [SAMPLERS] [ARMS] [extra collector flags...]
# e.g. deploy/collect.sh fixed_0kg         -> data/fixed_0kg (15625 postures)
# SAMPLERS and ARMS default to deploy/config/collect.toml (2 stacks of 512 arms: the fastest layout
# measured on a 2-core machine, docs/benchmarks.md).
# Resumes when data/PRESET already holds part of the dataset. AHL_RECORD=FILE.rrd records sampler s0.
# Data: ${AHL_DATA_DIR:-data}/PRESET; logs and PID files: ${AHL_RUN_DIR:-runs/collect-PRESET}.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${AHL_PYTHON:-$ROOT/.venv/bin/python}"
preset="${1:?preset: fixed_0kg fixed_1kg fixed_3kg fixed_5kg random_0_5kg random_5_10kg uniform_0kg uniform_1kg uniform_3kg uniform_5kg}"
# The machine layout and, per robot profile, the rests per posture (shared/deploy_defaults.py): an arm
# with joint friction (every profile but ideal) is rested at from both sides, each row the centre of
# the friction band with its half-width (docs/data.md). Flags given win over these.
read -r d_samplers d_arms d_sides < <("$PY" -m shared.deploy_defaults "${AHL_PROFILE:-ur5}")
[ -n "${d_sides:-}" ] || { echo "collect.sh: shared.deploy_defaults gave no layout" >&2; exit 1; }
samplers="${2:-$d_samplers}"; arms="${3:-$d_arms}"; shift $(( $# < 3 ? $# : 3 ))
export AHL_RUN_DIR="${AHL_RUN_DIR:-$ROOT/runs/collect-$preset}"
export AHL_HUB_PORT="${AHL_HUB_PORT:-7451}"
DATA="${AHL_DATA_DIR:-$ROOT/data}"
# Stopped (SIGTERM, Ctrl-C) or done: the collector and every stack it started end with this script.
col=""
cleanup() {
  if [ -n "$col" ]; then kill "$col" 2>/dev/null || true; wait "$col" 2>/dev/null || true; fi
  "$ROOT/deploy/ahl" stop-all >/dev/null || true
}
trap cleanup EXIT
trap 'exit 143' TERM INT
"$ROOT/deploy/ahl" hub start >/dev/null
for n in $(seq 0 $((samplers - 1))); do "$ROOT/deploy/ahl" stack start "s$n" --arms "$arms" >/dev/null; done
if [ -n "${AHL_RECORD:-}" ]; then "$ROOT/deploy/ahl" record s0 "$AHL_RECORD" >/dev/null; fi
# In the background and waited for: a signal to this script is handled at once, not after the collector.
"$PY" -m services.collector --connect "tcp/127.0.0.1:$AHL_HUB_PORT" --preset "$preset" \
  --dataset-dir "$DATA/$preset" --min-samplers "$samplers" --sides "$d_sides" "$@" &
col=$!
wait "$col"
col=""
"$PY" -m lab.datacheck "$DATA/$preset"
