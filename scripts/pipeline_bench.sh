#!/usr/bin/env bash
# Pipeline benchmarks (figures for the docs, not tests). Run from the workspace root after
#   cargo build --release -p roadprof
# (`roadprof up` runs every service as `roadprof service <name>`).
#
#   scripts/pipeline_bench.sh latency [SECONDS]  # 4 corners x 1 kHz: end-to-end latency p50/p99/max
#   scripts/pipeline_bench.sh cpu [SECONDS]      # 4 corners x 200 Hz: CPU % of one core and RSS per service
#   scripts/pipeline_bench.sh soak [SECONDS]     # 4 corners x 1 kHz: samples lost (default 600 s)
#
# Latency = RoadState.t_ns - RoadState.source_t_ns: from the acquisition publishing a sample to
# the classifier publishing the state it triggered (both CLOCK_MONOTONIC). Lost samples = gaps in
# the states' seq (seq is the acquisition's sample counter, carried through every stage).
set -euo pipefail
B=${B:-target/release}
mode=${1:-latency}
id="bench$$"
common=(--vehicle-id "$id" --iox-prefix "rpb${$}_")
out=$(mktemp -d)
trap 'rm -rf "$out"; rm -f /dev/shm/rpb${$}_*' EXIT

# At 1 kHz the default (Kalman) observer's steady-state gain does not converge (the core's
# DARE, see the report), so the 1 kHz runs use the paper's observer; override with CONFIG=FILE.
printf '[pipeline]\nobserver = "paper"\n' > "$out/paper.toml"

run_pipeline() { # rate_hz duration_s [config]
  "$B/roadprof" tap states --latency --until-end --timeout 60 --out /dev/null "${common[@]}" 2>"$out/tap.err" &
  tap=$!
  for _ in $(seq 100); do grep -q subscribed "$out/tap.err" && break; sleep 0.1; done
  local cfg=()
  [ -n "${3:-}" ] && cfg=(--config "$3")
  "$B/roadprof" up "${cfg[@]}" --sample-rate "$1" --duration "$2" --corners 4 --quiet "${common[@]}" 2>"$out/up.err" &
  up=$!
}

case "$mode" in
  latency|soak)
    secs=${2:-$([ "$mode" = soak ] && echo 600 || echo 70)}
    run_pipeline 1000 "$secs" "${CONFIG:-$out/paper.toml}"
    wait "$up" || { cat "$out/up.err"; exit 1; }
    wait "$tap" || true
    grep -h "latency\|rows from" "$out/tap.err"
    grep -h "state seq gaps" "$out/up.err"
    echo "expected states: $((4 * (secs * 1000 + 1)))"
    ;;
  cpu)
    secs=${2:-60}
    run_pipeline 200 $((secs + 15)) "${CONFIG:-}"
    sleep 10
    pids=$(pgrep -f "roadprof(-| service )(acquisition|observer|classifier) .*--vehicle-id $id" || true)
    tck=$(getconf CLK_TCK)
    declare -A t0
    for p in $pids; do t0[$p]=$(awk '{print $14+$15}' "/proc/$p/stat"); done
    sleep "$secs"
    for p in $pids; do
      t1=$(awk '{print $14+$15}' "/proc/$p/stat")
      name=$(tr '\0' ' ' < "/proc/$p/cmdline" | awk '{print ($2 == "service") ? $3 : $1}' | xargs basename)
      rss=$(awk '/VmRSS/{print $2}' "/proc/$p/status")
      hwm=$(awk '/VmHWM/{print $2}' "/proc/$p/status")
      awk -v n="$name" -v a="${t0[$p]}" -v b="$t1" -v t="$tck" -v s="$secs" -v r="$rss" -v h="$hwm" \
        'BEGIN{printf "%-22s CPU %5.2f %% of one core   RSS %6.1f MB (peak %6.1f MB)\n", n, 100*(b-a)/t/s, r/1024, h/1024}'
    done
    wait "$up"; wait "$tap" || true
    grep -h "state seq gaps" "$out/up.err"
    ;;
  *) echo "usage: $0 latency|cpu|soak [SECONDS]" >&2; exit 2 ;;
esac
