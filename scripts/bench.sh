#!/usr/bin/env bash
# Benchmarks (not part of the test suite): builds release and runs `arm-bench run`, which
# measures the closed loop through the three processes (driver → estimator → controller over
# iceoryx2) at 1, 2, 5 and 10 kHz, every wait strategy × core placement, 2/4/7/16 links and
# lockstep throughput, next to its baselines in the same run (bare iceoryx2 ring and
# ping-pong, the ring over Unix domain sockets, the in-process control cycle, a host-jitter
# meter). Writes JSON (default bench/results/latest.json) and the same as Markdown next to it
# (.md), and prints the Markdown.
#
# Usage: scripts/bench.sh [--cycles N] [--out FILE] [other `arm-bench run` options]
#   --cycles N   sweep length (default 20000: ~31 min on 2 cores; the default configuration's
#                runs get 5 N, its 10 kHz run 50 N = 1,000,000 cycles)
#   --cycles 2000 gives a quick run of ~5 minutes.
# `target/release/arm-bench run --help` lists every option (--strategies, --placements,
# --rates, --links, --long-cycles, --domain, ...).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh >&2
cargo build --release --quiet -p arm-launch -p arm-driver-sim -p arm-estimator -p arm-controller -p bench \
    -p arm-record -p arm-top
exec "${CARGO_TARGET_DIR:-target}/release/arm-bench" run "$@"
