#!/usr/bin/env bash
# The main job: builds (release) and runs the paper's two-link scenario through the three
# processes (driver, estimator, controller over iceoryx2), NDO on and off, and writes
# run.csv, timing.csv, summary.json per run plus the paper's plots to the output folder.
#
# Usage: scripts/run.sh [--config FILE] [--out DIR] [--ndo on|off|both]
#                       [--mode realtime|lockstep] [--placement same-core|driver-alone|spread|none]
#                       [--wait futex|event|yield|busy|spin-block] [--in-process]
#                       [--driver sim|udp|PATH] [--driver-addr HOST:PORT] ...
# Every option is passed to arm-launch; `scripts/run.sh --help` lists them all.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh >&2
cargo build --release --quiet -p arm-launch -p arm-driver-sim -p arm-estimator -p arm-controller \
    -p arm-driver-udp -p arm-robot-emu -p arm-record -p arm-top -p arm-param
# Where cargo put the build: a CARGO_TARGET_DIR shared with other checkouts, or ./target.
exec "${CARGO_TARGET_DIR:-target}/release/arm-launch" "$@"
