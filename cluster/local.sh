#!/usr/bin/env bash
# A multi-node Ray cluster on this machine, plus an MLflow tracking server for it.
#
#   cluster/local.sh start     # Ray head + $WORKERS worker nodes + MLflow server, all on 127.0.0.1
#   cluster/local.sh status    # which of them are alive (and `ray status`)
#   cluster/local.sh stop      # stops every process it started, by process group, then SIGKILL
#   cluster/local.sh kill-worker I   # SIGKILL worker node I (failure drills)
#
# Each node is its own `ray start --block` process (own CPU count, own temp dir, own ports),
# started in its own session so that stopping it by its process-group id stops its raylet and
# workers too. Every node gets --node-ip-address 127.0.0.1 and the MLflow server and Ray's
# dashboard bind 127.0.0.1, but Ray 2.61 binds its GCS, raylet, worker and agent servers to
# all interfaces whatever the node address: the cluster's auth token (RAY_AUTH_MODE=token)
# is what refuses other hosts (cluster/README.md "What listens"). Settings (environment
# variables):
#   CAST_CLUSTER_DIR  state folder: pids, logs, MLflow store, auth token  (/tmp/cast_cluster)
#                     (Ray's node temp dirs: /tmp/castray-<hash of this path>/)
#   WORKERS           worker nodes                                        (1)
#   HEAD_CPUS         CPUs of the head node                               (1)
#   WORKER_CPUS       CPUs of each worker node                            (1)
#   RAY_PORT          head GCS port                                       (6390)
#   DASHBOARD_PORT    Ray dashboard / Jobs API port                       (8265)
#   MLFLOW_PORT       MLflow server port                                  (5055)
#   PORT_BASE         first of the per-node agent/metrics ports           (21000)
# After `start`, "$CAST_CLUSTER_DIR/env" holds RAY_ADDRESS, RAY_AUTH_TOKEN_PATH (the cluster's
# auth token) and MLFLOW_TRACKING_URI; `set -a; . "$CAST_CLUSTER_DIR/env"; set +a`, then
#   cast-rllib submit tune_configs/smoke.yaml --address "$RAY_ADDRESS" --mlflow-uri "$MLFLOW_TRACKING_URI"
set -euo pipefail

DIR="${CAST_CLUSTER_DIR:-/tmp/cast_cluster}"
WORKERS="${WORKERS:-1}"
HEAD_CPUS="${HEAD_CPUS:-1}"
WORKER_CPUS="${WORKER_CPUS:-1}"
RAY_PORT="${RAY_PORT:-6390}"
DASHBOARD_PORT="${DASHBOARD_PORT:-8265}"
MLFLOW_PORT="${MLFLOW_PORT:-5055}"
PORT_BASE="${PORT_BASE:-21000}"
HOST=127.0.0.1
# Ray's unix sockets live under each node's temp dir and must stay < 108 bytes: keep the temp
# dirs short (/tmp/castray-<hash of DIR>/h, /w1, ...) whatever the length of $DIR.
RAY_TMP="/tmp/castray-$(printf '%s' "$DIR" | md5sum | cut -c1-8)"
BIN="$(dirname "$(command -v python)")"
RAY="${RAY_BIN:-$BIN/ray}"
MLFLOW="${MLFLOW_BIN:-$BIN/mlflow}"

die() { echo "local.sh: $*" >&2; exit 1; }

alive() { [[ -f "$1" ]] && kill -0 "$(cat "$1")" 2>/dev/null; }

# node_ports INDEX: distinct agent/metrics/worker ports per node on one host.
node_ports() {
  local b=$((PORT_BASE + 100 * $1))
  echo "--node-manager-port $((b)) --object-manager-port $((b + 1))" \
       "--dashboard-agent-listen-port $((b + 2)) --dashboard-agent-grpc-port $((b + 3))" \
       "--metrics-export-port $((b + 4)) --runtime-env-agent-port $((b + 5))" \
       "--min-worker-port $((b + 10)) --max-worker-port $((b + 99))"
}

# launch NAME CMD...: start CMD in its own session, in the background, pid -> NAME.pid
launch() {
  local name="$1"; shift
  setsid "$@" >"$DIR/$name.log" 2>&1 < /dev/null &
  echo $! > "$DIR/$name.pid"
}

wait_for() {  # wait_for WHAT SECONDS NAME CMD...: NAME's process must stay alive meanwhile
  local what="$1" secs="$2" name="$3"; shift 3
  for _ in $(seq 1 "$((secs * 2))"); do
    if "$@" >/dev/null 2>&1; then return 0; fi
    alive "$DIR/$name.pid" || die "$what exited at start: see $DIR/$name.log"
    sleep 0.5
  done
  die "$what did not come up within ${secs}s (logs in $DIR)"
}

http_ok() { python - "$1" <<'EOF'
import os, sys, urllib.request
request = urllib.request.Request(sys.argv[1])
token_path = os.environ.get("RAY_AUTH_TOKEN_PATH")
if token_path and os.path.exists(token_path):
    request.add_header("Authorization", "Bearer " + open(token_path).read().strip())
urllib.request.urlopen(request, timeout=2).read()
EOF
}

nodes_alive() {  # nodes_alive N: the cluster reports N alive nodes
  python - "$HOST:$RAY_PORT" "$1" <<'EOF'
import sys, ray
ray.init(address=sys.argv[1], logging_level="ERROR", log_to_driver=False)
n = sum(1 for node in ray.nodes() if node["Alive"])
sys.exit(0 if n >= int(sys.argv[2]) else 1)
EOF
}

start() {
  [[ -x "$RAY" ]] || die "ray not found at $RAY (activate the project's venv)"
  [[ -x "$MLFLOW" ]] || die "mlflow not found at $MLFLOW (activate the project's venv)"
  if alive "$DIR/head.pid"; then die "a cluster is already running from $DIR (stop it first)"; fi
  mkdir -p "$DIR"
  export RAY_USAGE_STATS_ENABLED=0
  # Ray 2.61 clusters require a token (RAY_AUTH_MODE=token): one per cluster, in $DIR, so
  # that ~/.ray is left alone. Clients find it through RAY_AUTH_TOKEN_PATH (see "$DIR/env").
  export RAY_AUTH_TOKEN_PATH="$DIR/auth_token"
  [[ -s "$RAY_AUTH_TOKEN_PATH" ]] || (umask 077 && python -c \
    "import secrets; print(secrets.token_hex(32))" > "$RAY_AUTH_TOKEN_PATH")
  launch head "$RAY" start --head --block --node-ip-address "$HOST" --port "$RAY_PORT" \
    --num-cpus "$HEAD_CPUS" --temp-dir "$RAY_TMP/h" --include-dashboard true \
    --dashboard-host "$HOST" --dashboard-port "$DASHBOARD_PORT" \
    $(node_ports 0) --disable-usage-stats
  wait_for "the Ray head" 90 head http_ok "http://$HOST:$DASHBOARD_PORT/api/version"
  for i in $(seq 1 "$WORKERS"); do
    launch "worker_$i" "$RAY" start --block --address "$HOST:$RAY_PORT" \
      --node-ip-address "$HOST" --num-cpus "$WORKER_CPUS" --temp-dir "$RAY_TMP/w$i" \
      $(node_ports "$i") --disable-usage-stats
  done
  if (( WORKERS > 0 )); then
    wait_for "$WORKERS worker node(s)" 90 "worker_$WORKERS" nodes_alive $((WORKERS + 1))
  fi
  mkdir -p "$DIR/mlartifacts"
  launch mlflow "$MLFLOW" server --host "$HOST" --port "$MLFLOW_PORT" --workers 1 \
    --backend-store-uri "sqlite:///$DIR/mlflow.db" --artifacts-destination "$DIR/mlartifacts"
  wait_for "the MLflow server" 90 mlflow http_ok "http://$HOST:$MLFLOW_PORT/health"
  cat > "$DIR/env" <<EOF
RAY_ADDRESS=http://$HOST:$DASHBOARD_PORT
RAY_GCS_ADDRESS=$HOST:$RAY_PORT
RAY_AUTH_TOKEN_PATH=$RAY_AUTH_TOKEN_PATH
MLFLOW_TRACKING_URI=http://$HOST:$MLFLOW_PORT
EOF
  echo "cluster up: head ($HEAD_CPUS CPU) + $WORKERS worker(s) x $WORKER_CPUS CPU, MLflow server"
  cat "$DIR/env"
}

# stop_one NAME: SIGTERM its process group, wait, then SIGKILL what is left.
stop_one() {
  local pidfile="$DIR/$1.pid" pid
  [[ -f "$pidfile" ]] || return 0
  pid="$(cat "$pidfile")"
  if kill -0 "$pid" 2>/dev/null || pgrep -g "$pid" >/dev/null 2>&1; then
    kill -TERM -- "-$pid" 2>/dev/null || true
    for _ in $(seq 1 40); do
      pgrep -g "$pid" >/dev/null 2>&1 || break
      sleep 0.25
    done
    kill -KILL -- "-$pid" 2>/dev/null || true
    for _ in $(seq 1 40); do
      pgrep -g "$pid" >/dev/null 2>&1 || break
      sleep 0.25
    done
    pgrep -g "$pid" >/dev/null 2>&1 && echo "local.sh: process group $pid of $1 survived SIGKILL" >&2
  fi
  rm -f "$pidfile"
}

stop() {
  [[ -d "$DIR" ]] || { echo "nothing to stop in $DIR"; return 0; }
  stop_one mlflow
  for f in "$DIR"/worker_*.pid; do [[ -e "$f" ]] && stop_one "$(basename "$f" .pid)"; done
  stop_one head
  rm -f "$DIR/env"
  echo "cluster in $DIR stopped"
}

status() {
  local any=1
  for f in "$DIR"/*.pid; do
    [[ -e "$f" ]] || continue
    any=0
    if alive "$f"; then echo "$(basename "$f" .pid): running (pid $(cat "$f"))"
    else echo "$(basename "$f" .pid): dead"; fi
  done
  [[ $any -eq 0 ]] || { echo "no cluster in $DIR"; return 1; }
  export RAY_AUTH_TOKEN_PATH="$DIR/auth_token"
  alive "$DIR/head.pid" && "$RAY" status --address "$HOST:$RAY_PORT" || true
}

kill_worker() {
  local pidfile="$DIR/worker_$1.pid"
  [[ -f "$pidfile" ]] || die "no worker $1 in $DIR"
  kill -KILL -- "-$(cat "$pidfile")" 2>/dev/null || true
  echo "worker $1 killed"
}

case "${1:-}" in
  start) start ;;
  stop) stop ;;
  status) status ;;
  kill-worker) kill_worker "${2:?kill-worker needs a worker index}" ;;
  *) echo "usage: $0 start|stop|status|kill-worker I" >&2; exit 2 ;;
esac
