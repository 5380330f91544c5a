#!/usr/bin/env bash
# The main job: builds (release) and runs the paper's two-link scenario through the three
# processes (driver, estimator, controller over iceoryx2), NDO on and off, and writes
# run.csv, timing.csv, summary.json per run plus the paper's plots to the output folder.
#
# Usage: scripts/run.sh [--config FILE] [--out DIR] [--ndo on|off|both]
#                       [--mode realtime|lockstep] [--placement same-core|driver-alone|spread|none]
#                       [--wait futex|event|yield|busy|spin-block] [--in-process]
#                       [--driver sim|udp|ethercat|PATH] [--driver-addr HOST:PORT|IFACE] ...
# Every option is passed to arm-launch; `scripts/run.sh --help` lists them all.
#
# --driver ethercat without --driver-addr (and without [driver.ethercat] interface) runs on
# emulated CiA 402 drives: this script makes their network (scripts/ecat-net.sh, needs root),
# starts arm-ecat-emu on its far end on the driver's CPU, and removes both at exit.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh >&2
cargo build --release --quiet -p arm-launch -p arm-driver-sim -p arm-estimator -p arm-controller \
    -p arm-driver-udp -p arm-robot-emu -p arm-record -p arm-top -p arm-param \
    -p arm-driver-ethercat -p arm-ecat-emu -p arm-bridge
# Where cargo put the build: a CARGO_TARGET_DIR shared with other checkouts, or ./target.
bin="${CARGO_TARGET_DIR:-target}/release"

driver=sim addr="" mode=realtime config=""
args=("$@")
for ((i = 0; i < ${#args[@]}; i++)); do
    case "${args[i]}" in
        --driver) driver="${args[i + 1]:-}" ;;
        --driver=*) driver="${args[i]#--driver=}" ;;
        --driver-addr) addr="${args[i + 1]:-}" ;;
        --driver-addr=*) addr="${args[i]#--driver-addr=}" ;;
        --mode) mode="${args[i + 1]:-}" ;;
        --mode=*) mode="${args[i]#--mode=}" ;;
        --config) config="${args[i + 1]:-}" ;;
        --config=*) config="${args[i]#--config=}" ;;
    esac
done
if [[ "$driver" != ethercat || -n "$addr" ]] \
    || { [[ -n "$config" ]] && grep -Eq '^\s*interface\s*=' "$config"; }; then
    exec "$bin/arm-launch" "$@"
fi

# The emulated bus.
net=run
bash scripts/ecat-net.sh up --name "$net" >/dev/null
emu_pid=""
cleanup() {
    [[ -n "$emu_pid" ]] && kill -INT "$emu_pid" 2>/dev/null && wait "$emu_pid" 2>/dev/null || true
    bash scripts/ecat-net.sh down --name "$net"
}
trap cleanup EXIT
emu_args=(--interface "ece-$net" --mode "$mode" --cpu 0 --rt-priority 30)
[[ -n "$config" ]] && emu_args+=(--config "$config")
ip netns exec "arm-ecat-$net" "$bin/arm-ecat-emu" "${emu_args[@]}" \
    > /dev/null 2> "${TMPDIR:-/tmp}/arm-ecat-emu-$$.log" &
emu_pid=$!
for _ in $(seq 100); do
    grep -q "drives answering" "${TMPDIR:-/tmp}/arm-ecat-emu-$$.log" 2>/dev/null && break
    kill -0 "$emu_pid" 2>/dev/null || { cat "${TMPDIR:-/tmp}/arm-ecat-emu-$$.log" >&2; exit 1; }
    sleep 0.05
done
echo "run.sh: emulated EtherCAT drives on ece-$net (log ${TMPDIR:-/tmp}/arm-ecat-emu-$$.log)" >&2
status=0
"$bin/arm-launch" "$@" --driver-addr "ecm-$net" || status=$?
exit "$status"
