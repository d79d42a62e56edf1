#!/usr/bin/env bash
# One host of a multi-machine deployment (docs/deploy.md). Every host but the router is a Zenoh
# client of the router; started PIDs are recorded and only those are stopped.
#
#   deploy/multihost/host.sh router LISTEN_IP [PORT]          the router host (services.router)
#   deploy/multihost/host.sh sampler ROUTER_IP SID [sim flags] one sampler stack: simulator + PID
#   deploy/multihost/host.sh collector ROUTER_IP [flags]      the collector (foreground; exits when done)
#   deploy/multihost/host.sh stop-all | status
#
# Plain profile: tcp, deploy/zenoh/multihost/{router,client}.json5.
# Secured profile: set AHL_SECURE_DIR to a directory made by deploy/zenoh/secure/make_certs.sh and
# deploy/zenoh/secure/profile.py (router.json5, client-<user>.json5); endpoints become tls/.
# Set AHL_ROUTER_NAME to the name in the router's certificate (default: the router IP).
# Logs and PID files: ${AHL_RUN_DIR:-runs/multihost}. Port: ${AHL_PORT:-7447}.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
PY="${AHL_PYTHON:-$ROOT/.venv/bin/python}"
[ -x "$PY" ] || PY="$(command -v python3)"
RUN="${AHL_RUN_DIR:-$ROOT/runs/multihost}"
PORT="${AHL_PORT:-7447}"
SECURE="${AHL_SECURE_DIR:-}"
SETTINGS="${AHL_SETTINGS:-$ROOT/deploy/config/sampler.toml}"
mkdir -p "$RUN/pids" "$RUN/logs"

proto() { [ -n "$SECURE" ] && echo tls || echo tcp; }
client_conf() {  # client_conf USER
  if [ -n "$SECURE" ]; then echo "$SECURE/client-$1.json5"; else echo "$ROOT/deploy/zenoh/multihost/client.json5"; fi
}
endpoint() { echo "$(proto)/${AHL_ROUTER_NAME:-$1}:$PORT"; }

start() {  # start NAME MODULE ARGS...
  local name="$1" module="$2"; shift 2
  if [ -f "$RUN/pids/$name.pid" ] && kill -0 "$(cat "$RUN/pids/$name.pid")" 2>/dev/null; then
    echo "$name already running"; return 0; fi
  (cd "$ROOT" && PYTHONUNBUFFERED=1 exec "$PY" -m "$module" "$@" >"$RUN/logs/$name.log" 2>&1) &
  echo $! >"$RUN/pids/$name.pid"
  echo "started $name (pid $!, log $RUN/logs/$name.log)"
}

stop() {
  local name="$1" f="$RUN/pids/$1.pid" pid
  [ -f "$f" ] || return 0
  pid="$(cat "$f")"
  if kill -0 "$pid" 2>/dev/null; then
    kill -TERM "$pid"
    for _ in $(seq 100); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    kill -0 "$pid" 2>/dev/null && kill -KILL "$pid"
    echo "stopped $name (pid $pid)"
  fi
  rm -f "$f"
}

case "${1:-}" in
  router)
    ip="${2:?listen IP of this host}"; PORT="${3:-$PORT}"
    conf="$ROOT/deploy/zenoh/multihost/router.json5"; [ -n "$SECURE" ] && conf="$SECURE/router.json5"
    start router services.router --config "$conf" --listen "$(proto)/$ip:$PORT" ;;
  sampler)
    ep="$(endpoint "${2:?router IP}")"; sid="${3:?sampler id}"; shift 3
    profile=(); [ -n "${AHL_PROFILE:-}" ] && profile=(--profile "$AHL_PROFILE")   # sim and PID alike
    start "sim-$sid" services.sim --mode client --config "$(client_conf "sim-$sid")" --connect "$ep" \
      --settings "$SETTINGS" --sampler-id "$sid" "${profile[@]}" "$@"
    start "pid-$sid" services.pid --mode client --config "$(client_conf "pid-$sid")" --connect "$ep" \
      --settings "$SETTINGS" --sampler-id "$sid" "${profile[@]}" ;;
  collector)
    ep="$(endpoint "${2:?router IP}")"; shift 2
    cd "$ROOT" && exec "$PY" -m services.collector --mode client --config "$(client_conf collector)" --connect "$ep" "$@" ;;
  stop-all) for f in "$RUN"/pids/*.pid; do [ -e "$f" ] && stop "$(basename "$f" .pid)"; done; true ;;
  status) for f in "$RUN"/pids/*.pid; do [ -e "$f" ] || continue; n="$(basename "$f" .pid)"
            if kill -0 "$(cat "$f")" 2>/dev/null; then echo "$n running (pid $(cat "$f"))"; else echo "$n dead"; fi; done ;;
  *) sed -n '2,16p' "$0"; exit 2 ;;
esac
