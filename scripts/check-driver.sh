#!/usr/bin/env bash
# Driver conformance check: builds (release) and runs arm-check-driver, which runs a driver
# process against its own estimator + controller and prints PASS/FAIL per contract clause
# (rate and jitter, sequence, timestamps, commands applied, safe state on stale commands,
# NaN/inf/over-limit refusal, clamping, re-arm, SIGINT/SIGTERM shutdown, contract version).
# Exit status 0 only when every clause passes (1: a clause failed, 2: the check could not run).
#
# The timing clauses (rate_and_jitter, rate_without_commands) are measured here, not in the
# test suite: they depend on how the host scheduled the driver as much as on the driver. The
# report prints the host's steal during their sessions; judge them against the host's jitter
# (scripts/bench.sh measures it: "host jitter: gaps >= 1 period"). On a VM whose host pauses
# a vCPU for milliseconds, `--timing report` makes the exit status the behavioural clauses'
# only (what scripts/test.sh asserts), the timing clauses still measured and printed.
#
# Usage: scripts/check-driver.sh [--driver sim|udp|ethercat|PATH] [--json FILE] [--config FILE]
#                                [--driver-arg ARG]... [--only CLAUSE,...] [--list]
#                                [--timing judge|report] ...
#   sim   arm-driver-sim, the simulated arm (default)
#   udp   arm-driver-udp bridging to the robot emulator arm-robot-emu (started per session)
#   ethercat  arm-driver-ethercat on emulated CiA 402 drives (arm-ecat-emu, started per session
#         on a veth pair into a network namespace this script makes with scripts/ecat-net.sh
#         and removes at exit; needs root). The drives run on the driver's CPU above the loop's
#         priority, where hardware answers (docs/ethercat.md, "Timing").
#   PATH  any executable speaking the driver contract
# Every option is passed to arm-check-driver; `scripts/check-driver.sh --help` lists them all.
# Relative paths are taken from the directory the script is called from.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"

driver=sim
args=("$@")
for ((i = 0; i < ${#args[@]}; i++)); do
    case "${args[i]}" in
        --driver) driver="${args[i + 1]:-}"; i=$((i + 1)) ;;
        --driver=*) driver="${args[i]#--driver=}" ;;
        --driver-arg) i=$((i + 1)) ;; # its value is the driver's, not ours
    esac
done

(
    cd "$root"
    bash scripts/setup.sh >&2
    cargo build --release --quiet -p arm-check-driver -p arm-driver-sim
    if [[ "$driver" == udp ]]; then
        cargo build --release --quiet -p arm-driver-udp -p arm-robot-emu
    fi
    if [[ "$driver" == ethercat ]]; then
        cargo build --release --quiet -p arm-driver-ethercat -p arm-ecat-emu
    fi
)
target="${CARGO_TARGET_DIR:-target}"
[[ "$target" == /* ]] || target="$root/$target"
if [[ "$driver" != ethercat ]]; then
    exec "$target/release/arm-check-driver" "$@"
fi
net="chk$$"
net="${net:0:10}"
bash "$root/scripts/ecat-net.sh" up --name "$net" >/dev/null
trap 'bash "$root/scripts/ecat-net.sh" down --name "$net"' EXIT
status=0
"$target/release/arm-check-driver" --ecat-net "$net" \
    --driver-arg=--cpu --driver-arg=0 --driver-arg=--rt-priority --driver-arg=20 \
    --robot-arg=--cpu --robot-arg=0 --robot-arg=--rt-priority --robot-arg=30 \
    "$@" || status=$?
exit "$status"
