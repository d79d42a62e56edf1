#!/usr/bin/env bash
# The paper's six datasets and our four uniform-posture ones (15625 postures each) into data/:
#   deploy/datasets.sh [SAMPLERS] [ARMS]
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
for preset in fixed_0kg fixed_1kg fixed_3kg fixed_5kg random_0_5kg random_5_10kg \
              uniform_0kg uniform_1kg uniform_3kg uniform_5kg; do
  bash "$ROOT/deploy/collect.sh" "$preset" "${1:-1}" "${2:-256}"
done
