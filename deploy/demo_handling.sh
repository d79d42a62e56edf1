#!/usr/bin/env bash
# Hand-guiding demo: real-time sim + PID + model server + interaction (+ the Rerun recorder when it
# exists), a scripted 30 N push along +x for 1 s, and a report of how far the flange followed and
# whether it stopped after release; then a ramp push (5 N/s) and the force at which the flange started,
# beside the passive friction floor there. Exit code 0 when the step push was followed (>= 15 cm along
# the push) and the arm stopped.
#   deploy/demo_handling.sh            (builds models/default first if it is missing)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${AHL_PYTHON:-$ROOT/.venv/bin/python}"
export AHL_RUN_DIR="${AHL_RUN_DIR:-$ROOT/runs/demo-handling}" AHL_HUB_PORT="${AHL_HUB_PORT:-7463}"
# The robot profile (AHL_PROFILE, default ur5) picks the settings and the default models.
PROFILE="${AHL_PROFILE:-ur5}"
if [ "$PROFILE" = ur5 ]; then DEFAULT_MODELS="$ROOT/models/default"; SETTINGS_FILE=handling.toml
else DEFAULT_MODELS="$ROOT/models/default-$PROFILE"; SETTINGS_FILE="handling-$PROFILE.toml"; fi
export AHL_SETTINGS="${AHL_SETTINGS:-$ROOT/deploy/config/$SETTINGS_FILE}"
[ -f "$AHL_SETTINGS" ] || { echo "no settings $AHL_SETTINGS for profile $PROFILE" >&2; exit 2; }
HUB="tcp/127.0.0.1:$AHL_HUB_PORT"
SID=demo
MODELS="${AHL_MODEL_DIR:-$DEFAULT_MODELS}"
[ -f "$MODELS/fixed_0kg.json" ] || bash "$ROOT/deploy/build_default_model.sh" "$MODELS"
# The interaction service loads only signed models: models built before signing existed are signed
# now with the directory's key (made when missing; re-signing gives the same weights a new release).
KEY="$MODELS/model.key"
"$PY" -m lab.trainer keygen --key "$KEY" --if-missing >/dev/null
"$PY" -m lab.trainer sign --key "$KEY" "$MODELS"/*.json >/dev/null
AHL="$ROOT/deploy/ahl"
trap '"$AHL" stop-all >/dev/null' EXIT
"$AHL" hub start >/dev/null
"$AHL" stack start "$SID" >/dev/null
"$AHL" start model_server services.model_server --settings "$AHL_SETTINGS" --model-dir "$MODELS" >/dev/null
"$AHL" start "interaction-$SID" services.interaction --settings "$AHL_SETTINGS" --sampler-id "$SID" \
  --trust-key-file "$KEY" >/dev/null
# Recorded by default (AHL_RECORD=FILE.rrd to choose the file, AHL_RECORD=0 for none).
RECORD="${AHL_RECORD:-$AHL_RUN_DIR/handling.rrd}"
if [ "$RECORD" != 0 ]; then "$AHL" record "$SID" "$RECORD" >/dev/null; echo "recording to $RECORD"; fi
# Bring the arm into the Table I workspace (teleport), wait for guiding to be active, then push.
"$PY" - "$HUB" "$SID" <<'PY'
import sys, numpy as np, zenoh
from shared import keys
from shared.stack_client import StackClient, wait_alive
from lab.harness import StatsWatch
from shared.zenoh_cli import DEFAULT_ZENOH_CONFIG, zenoh_config
hub, sid = sys.argv[1:3]
with zenoh.open(zenoh_config(DEFAULT_ZENOH_CONFIG, connect=[hub])) as s:
    for k in (keys.alive(sid, "sim"), keys.alive(sid, "pid"), keys.model_alive(), keys.interaction_alive(sid)):
        wait_alive(s, k, 60)
    c = StackClient(s, sid)
    c.wait_state(timeout_s=20)
    c.teleport(np.array([[1.0, -1.2, 1.9, -1.5, 0.3, 0.2]]))
    st = StatsWatch(s, keys.interaction_stats(sid)).wait(lambda x: not x["holding"] and x["target"] and np.allclose(x["target"][0], [1.0, -1.2, 1.9, -1.5, 0.3, 0.2], atol=1e-3), 60)
    print(f"interaction active: model {st['model']} ({st['model_kind']}), thresholds {st['thresholds_nm']} Nm")
PY
set +e
"$PY" -m services.virtual_human --connect "$HUB" --settings "$AHL_SETTINGS" --sampler-id "$SID" --check --log-level WARNING \
  --min-follow-m "${AHL_MIN_FOLLOW_M:-0.15}" > "$AHL_RUN_DIR/push.json"
rc=$?
"$PY" -m services.virtual_human --connect "$HUB" --settings "$AHL_SETTINGS" --sampler-id "$SID" --log-level WARNING \
  --profile ramp --force-n 60 --ramp-s 12 --hold-s 0 --delay-s 1.0 --after-s 2 --release-on-start true \
  > "$AHL_RUN_DIR/ramp.json" || rc=1
set -e
"$PY" - "$AHL_RUN_DIR/push.json" "$AHL_RUN_DIR/ramp.json" "$PROFILE" <<'PY'
import json, sys
import numpy as np
r = json.load(open(sys.argv[1]))
print(f"push: {r['force_n']:.0f} N along {r['direction']} for {r['push_s']:.1f} s")
print(f"flange followed {100 * r['along_push_final_m']:.1f} cm along the push "
      f"(at release {100 * r['along_push_at_release_m']:.1f} cm, {100 * r['after_release_m']:.1f} cm after release)")
print(f"after release: {'STOPPED' if r['stopped'] else 'STILL MOVING'} "
      f"(moved {1000 * r['moved_in_last_half_m']:.2f} mm in the last {r['config']['after_s'] / 2:.1f} s, "
      f"final joint speed {r['final_qd_radps']:.1e} rad/s)")
ramp = json.load(open(sys.argv[2]))
from lab.handling.friction import passive_floor
from shared.ur5.profiles import profile
stiction = profile(sys.argv[3]).stiction_nm
# the floor at the posture the ramp began from: its start, the step push's end
q_start = np.asarray(ramp["q_start"]) if ramp.get("q_start") else None
floor = float(passive_floor(q_start, ramp["direction"], stiction)[0]) if q_start is not None else float("nan")
sf = ramp["start_force_n"]
print(f"ramp push (5 N/s along {ramp['direction']}): the flange started at "
      + ("never (60 N)" if sf is None else f"{sf:.1f} N") + f"; passive friction floor there {floor:.1f} N"
      + ("" if sf is None or not np.isfinite(floor) or floor <= 0 else f" ({sf / floor:.2f} x)"))
PY
exit $rc
