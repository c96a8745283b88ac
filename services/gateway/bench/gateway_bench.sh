#!/usr/bin/env bash
# Gateway benchmarks on loopback (release build; needs python3 with eclipse-zenoh, see
# .ci/install-test-deps.sh). Prints:
#  1. Zenoh delivery latency, classifier publication -> remote Python subscriber, p50/p99:
#     a) state_hz = 1000 (every state goes out within a 1 ms tick: the path's own latency),
#     b) the default state_hz = 10 (includes the wait for the next publication tick).
#  2. Gateway CPU at 4 corners x 200 Hz with 10 Hz publication (simulator, real time).
#  3. GET /metrics at 200 requests/s: p50/p99 latency.
# Usage: services/gateway/bench/gateway_bench.sh [SECONDS]   (default 60 per run)
set -euo pipefail
cd "$(dirname "$0")/../../.."
secs="${1:-60}"
cargo build --release -q -p roadprof -p roadprof-acquisition -p roadprof-observer -p roadprof-classifier -p roadprof-gateway
bin=target/release
work=$(mktemp -d)
pids=()
cleanup() {
    for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
    wait 2>/dev/null || true
    rm -rf "$work"
    rm -f /dev/shm/rgb$$_*
}
trap cleanup EXIT
port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }

run() { # NAME STATE_HZ -> starts up + subscriber, waits, prints results
    local name=$1 hz=$2
    local http zport cfg
    http=$(port); zport=$(port); cfg="$work/$name.toml"
    cat > "$cfg" <<TOML
[pipeline]
vehicle_id = "bench$name"
corners = 4
[iceoryx2]
prefix = "rgb$$_$name"
[gateway.http]
listen = "127.0.0.1:$http"
token = "bench"
[gateway.zenoh]
listen = ["tcp/127.0.0.1:$zport"]
state_hz = $hz
TOML
    "$bin/roadprof" up --config "$cfg" --duration $((secs + 30)) --quiet 2> "$work/$name.up.log" &
    local up=$!; pids+=("$up")
    for _ in $(seq 100); do curl -sf "127.0.0.1:$http/health" >/dev/null && break; sleep 0.2; done
    sleep 2
    python3 examples/python/subscriber.py --connect "tcp/127.0.0.1:$zport" --vehicle "bench$name" \
        --latency --timeout "$secs" > /dev/null 2> "$work/$name.sub.log" &
    local sub=$!; pids+=("$sub")
    local gw
    gw=$(pgrep -P "$up" -f roadprof-gateway | head -1)
    local t0 c0 t1 c1
    sleep 5
    t0=$(date +%s.%N); c0=$(awk '{print $14+$15}' "/proc/$gw/stat")
    sleep $(((secs - 15) / 2))
    t1=$(date +%s.%N); c1=$(awk '{print $14+$15}' "/proc/$gw/stat")
    if [ "$name" = "default" ]; then
        # Settings: the first GET reads every leaf from the services (cache fill), then a PUT of
        # one leaf (one SET round trip per service touched).
        echo "[$name] GET /api/v1/settings (cache fill): $(curl -s -o /dev/null -w '%{time_total}' "127.0.0.1:$http/api/v1/settings") s"
        echo "[$name] GET /api/v1/settings (cached): $(curl -s -o /dev/null -w '%{time_total}' "127.0.0.1:$http/api/v1/settings") s"
        for v in 20 15 20 15 20; do
            echo "[$name] PUT classifier.spatial.max_average_m=$v: $(curl -s -o /dev/null -w '%{http_code} %{time_total}' -X PUT \
                -H 'Authorization: Bearer bench' -H 'content-type: application/json' \
                -d "{\"classifier\":{\"spatial\":{\"max_average_m\":$v}}}" "127.0.0.1:$http/api/v1/settings") s"
        done
        python3 services/gateway/bench/metrics_load.py --port "$http" --rate 200 --duration $(((secs - 15) / 2 - 2))
    fi
    wait "$sub" || true
    echo "[$name: state_hz $hz] $(grep latency "$work/$name.sub.log" || echo 'no latency line')"
    awk -v c0="$c0" -v c1="$c1" -v t0="$t0" -v t1="$t1" -v tck="$(getconf CLK_TCK)" -v n="$name" \
        'BEGIN { printf "[%s] gateway CPU %.2f %% of one core, RSS %s\n", n, 100*(c1-c0)/tck/(t1-t0), "" }'
    grep VmRSS "/proc/$gw/status" || true
    kill -TERM "$up"; wait "$up" || true
}
run fast 1000
run default 10
