#!/usr/bin/env bash
# The NDO gain design tool: for a scenario, the admissible window of the NDO gain c (lower end
# from the Lyapunov bounds of eq. 32/36, upper end from the stability of the whole sampled
# loop), the NDO error-dynamics eigenvalues over the workspace, the estimation bandwidth and
# frequency response |f̂/f| of every channel, the measurement noise each gain lets through,
# the LQR / observer / loop poles, and a proposed c for a target bandwidth. Writes
# design.json and ndo_response.png to the output folder.
#
# Usage: scripts/design.sh [--config FILE] [--c VALUE] [--target-bandwidth RAD_S]
#                          [--postures set-point|path|workspace] [--out DIR] [--no-plots]
# Exit status 2 when the gain checked (--c, else the scenario's ndo.c) is outside the window.
# `scripts/design.sh --help` lists every option.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh >&2
cargo build --release --quiet -p arm-design
exec "${CARGO_TARGET_DIR:-target}/release/arm-design" "$@"
