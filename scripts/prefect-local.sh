#!/usr/bin/env bash
# Start a local Prefect server on 127.0.0.1, serve the build-scenario deployments, run one.
#
#   scripts/prefect-local.sh [DEPLOYMENT] [-- extra args for flows.deploy serve]
#   DEPLOYMENT: default (default) or san-francisco
#
# Everything stays on loopback with telemetry off; PREFECT_HOME defaults to .prefect-local/
# in the project.  The server and the runner are stopped (process groups) on exit.
set -euo pipefail
set -m  # background jobs get their own process group: they can be stopped with kill -- -PGID

cd "$(dirname "$0")/.."
DEPLOYMENT="${1:-default}"; shift || true
[ "${1:-}" = "--" ] && shift
PY="${PYTHON:-.venv/bin/python}"
PREFECT="${PREFECT:-.venv/bin/prefect}"
PORT="${PREFECT_PORT:-4200}"

export PREFECT_HOME="${PREFECT_HOME:-$PWD/.prefect-local}"
export PREFECT_SERVER_ANALYTICS_ENABLED=false DO_NOT_TRACK=1 PREFECT_UI_ENABLED="${PREFECT_UI_ENABLED:-false}"
export PREFECT_RUNNER_POLL_FREQUENCY="${PREFECT_RUNNER_POLL_FREQUENCY:-1}"
mkdir -p "$PREFECT_HOME"

SERVER_PID=""; RUNNER_PID=""
cleanup() {
  # runner before server; SIGTERM the whole group, then SIGKILL what is left
  for pid in $RUNNER_PID $SERVER_PID; do
    kill -TERM -- "-$pid" 2>/dev/null || true
    for _ in $(seq 1 20); do kill -0 "$pid" 2>/dev/null || break; sleep 0.5; done
    kill -KILL -- "-$pid" 2>/dev/null || true
  done
}
trap cleanup EXIT INT TERM

"$PREFECT" server start --host 127.0.0.1 --port "$PORT" >"$PREFECT_HOME/server.log" 2>&1 &
SERVER_PID=$!
export PREFECT_API_URL="http://127.0.0.1:$PORT/api"
echo "waiting for $PREFECT_API_URL/health ..."
for _ in $(seq 1 180); do
  curl -sf "$PREFECT_API_URL/health" >/dev/null 2>&1 && break
  kill -0 "$SERVER_PID" 2>/dev/null || { echo "server exited; see $PREFECT_HOME/server.log" >&2; exit 1; }
  sleep 0.5
done
curl -sf "$PREFECT_API_URL/health" >/dev/null || { echo "server not healthy" >&2; exit 1; }

"$PY" -m flows.deploy serve "$@" >"$PREFECT_HOME/serve.log" 2>&1 &
RUNNER_PID=$!
for _ in $(seq 1 120); do
  "$PREFECT" deployment inspect "build-scenario/$DEPLOYMENT" >/dev/null 2>&1 && break
  kill -0 "$RUNNER_PID" 2>/dev/null || { echo "serve exited; see $PREFECT_HOME/serve.log" >&2; exit 1; }
  sleep 1
done

"$PREFECT" deployment run "build-scenario/$DEPLOYMENT" --watch
