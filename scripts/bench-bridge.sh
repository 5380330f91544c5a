#!/usr/bin/env bash
# Bridge benchmark: the loop alone and with arm-bridge attached (1 kHz, every sample forwarded,
# a zenoh subscriber to all of arm/<domain>/** and a Foxglove client on every channel, both
# on a second "host": a network namespace behind a veth pair), in alternating pairs of one
# run; then the same with the telemetry decimated to 100 Hz. Reports the loop's latency and
# CPU, the bridge's CPU, and the telemetry's latency (sample publication to receipt on the
# other host, one monotonic clock) and loss, with the host's jitter measured in the same
# session. Needs root (network namespace), python3 with eclipse-zenoh and node (setup.sh).
#
# Usage: scripts/bench-bridge.sh [--pairs N] [--cycles N] [--out bench/results/bridge.json]
# Writes the JSON and a Markdown table next to it (.md).
set -euo pipefail
cd "$(dirname "$0")/.."
pairs=3 cycles=10000 out=bench/results/bridge.json
while [[ $# -gt 0 ]]; do
    case "$1" in
        --pairs) pairs="$2"; shift 2 ;;
        --cycles) cycles="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        *) echo "bench-bridge.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
bash scripts/setup.sh >&2
cargo build --release --quiet -p arm-launch -p arm-driver-sim -p arm-estimator -p arm-controller \
    -p arm-record -p arm-bridge -p bench
bin="${CARGO_TARGET_DIR:-target}/release"
clients=tools/arm-bridge/clients
work=$(mktemp -d)
net=bench
subnet=20
here=10.77.$subnet.1
ns=arm-remote-$net
domain=benchbridge
listeners=()
stop_listeners() {
    local pid
    for pid in "${listeners[@]}"; do wait "$pid" 2>/dev/null || true; done
    listeners=()
}
cleanup() {
    for pid in "${listeners[@]}"; do kill "$pid" 2>/dev/null || true; done
    bash scripts/remote-net.sh down --name "$net"
    rm -rf "$work"
}
trap cleanup EXIT
bash scripts/remote-net.sh up --name "$net" --subnet "$subnet" >/dev/null

# The remote viewers, on the helper core (CPU 1) as the bridge: $1 = run name.
start_listeners() {
    ip netns exec "$ns" taskset -c 1 python3 "$clients/zenoh_listen.py" \
        --connect "tcp/$here:7447" --key "arm/$domain/**" --out "$work/$1.zenoh" \
        --idle-s 3 --max-s 300 > /dev/null 2> "$work/$1.zenoh.err" &
    listeners+=($!)
    ip netns exec "$ns" taskset -c 1 node "$clients/foxglove_listen.mjs" \
        --url "ws://$here:8765" --out "$work/$1.foxglove" --idle-s 3 --max-s 300 \
        > /dev/null 2> "$work/$1.foxglove.err" &
    listeners+=($!)
}

run() { # $1 = name, then launcher arguments
    local name=$1; shift
    "$bin/arm-launch" --ndo on --no-plots --no-record --no-preflight --cycles "$cycles" \
        --domain "$domain" --out "$work/$name" "$@" > "$work/$name.log" 2>&1
}

bridged=(--bridge "--bridge-arg=--listen=tcp/$here:7447" "--bridge-arg=--foxglove=$here:8765")
echo "bench-bridge: host jitter (before)" >&2
"$bin/arm-bench" jitter --seconds 5 --result "$work/jitter-before.json" >/dev/null
for ((p = 1; p <= pairs; p++)); do
    echo "bench-bridge: pair $p, alone" >&2
    run "alone-$p"
    echo "bench-bridge: pair $p, bridged (every sample)" >&2
    start_listeners "bridged-$p"
    run "bridged-$p" "${bridged[@]}"
    stop_listeners
done
echo "bench-bridge: decimated to 100 Hz" >&2
start_listeners decimated
run decimated "${bridged[@]}" --bridge-arg=--rate=100
stop_listeners
echo "bench-bridge: host jitter (after)" >&2
"$bin/arm-bench" jitter --seconds 5 --result "$work/jitter-after.json" >/dev/null
python3 bench/bridge/report.py "$work" "$pairs" "$cycles" "$domain" "$out"
