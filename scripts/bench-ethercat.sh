#!/usr/bin/env bash
# EtherCAT benchmark: the process-data round trip over the veth pair (the bus alone, the
# emulated drives on the driver's CPU and on the other one), and the loop's latency and CPU
# with arm-driver-ethercat next to arm-driver-sim, in alternating pairs of the same run, with
# the host's jitter measured in the same session. Needs root (network namespace).
#
# Usage: scripts/bench-ethercat.sh [--pairs N] [--cycles N] [--out bench/results/ethercat.json]
# Writes the JSON and a Markdown table next to it (.md).
set -euo pipefail
cd "$(dirname "$0")/.."
pairs=3 cycles=10000 out=bench/results/ethercat.json
while [[ $# -gt 0 ]]; do
    case "$1" in
        --pairs) pairs="$2"; shift 2 ;;
        --cycles) cycles="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        *) echo "bench-ethercat.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
bash scripts/setup.sh >&2
cargo build --release --quiet -p arm-launch -p arm-driver-sim -p arm-estimator -p arm-controller \
    -p arm-record -p arm-driver-ethercat -p arm-ecat-emu -p bench
bin="${CARGO_TARGET_DIR:-target}/release"
work=$(mktemp -d)
net=bench
emu_pid=""
stop_emu() {
    if [[ -n "$emu_pid" ]]; then
        kill -INT "$emu_pid" 2>/dev/null || true
        wait "$emu_pid" 2>/dev/null || true
        emu_pid=""
    fi
}
cleanup() { stop_emu; bash scripts/ecat-net.sh down --name "$net"; rm -rf "$work"; }
trap cleanup EXIT
bash scripts/ecat-net.sh up --name "$net" >/dev/null
start_emu() { # $1: cpu
    ip netns exec "arm-ecat-$net" "$bin/arm-ecat-emu" --interface "ece-$net" --cpu "$1" \
        --rt-priority 30 --stats "$work/emu-$2.json" > /dev/null 2> "$work/emu-$2.log" &
    emu_pid=$!
    for _ in $(seq 100); do
        grep -q "drives answering" "$work/emu-$2.log" 2>/dev/null && return 0
        sleep 0.05
    done
    cat "$work/emu-$2.log" >&2
    return 1
}

echo "bench-ethercat: host jitter (before)" >&2
"$bin/arm-bench" jitter --seconds 5 --result "$work/jitter-before.json" >/dev/null
for placement in same other; do
    cpu=0; [[ "$placement" == other ]] && cpu=1
    start_emu "$cpu" "rt-$placement"
    echo "bench-ethercat: round trips, drives on CPU $cpu, driver on CPU 0" >&2
    taskset -c 0 chrt -f 20 "$bin/arm-driver-ethercat" --interface "ecm-$net" \
        --round-trips 20000 2>/dev/null > "$work/rt-$placement.json"
    stop_emu
done
start_emu 0 loop
for ((p = 1; p <= pairs; p++)); do
    for driver in sim ethercat; do
        echo "bench-ethercat: pair $p, $driver" >&2
        extra=()
        [[ "$driver" == ethercat ]] && extra=(--driver ethercat --driver-addr "ecm-$net")
        "$bin/arm-launch" --ndo on --no-plots --no-record --cycles "$cycles" \
            --domain "benchecat" --out "$work/$driver-$p" "${extra[@]}" > "$work/$driver-$p.log" 2>&1
    done
done
stop_emu
echo "bench-ethercat: host jitter (after)" >&2
"$bin/arm-bench" jitter --seconds 5 --result "$work/jitter-after.json" >/dev/null
python3 bench/ethercat/report.py "$work" "$pairs" "$cycles" "$out"
