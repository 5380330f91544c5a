#!/usr/bin/env bash
# Benchmarks (not part of the test suite): builds release and runs `arm-bench run`, which
# measures the closed loop through the three processes (driver → estimator → controller over
# iceoryx2) at 1, 2, 5 and 10 kHz, every wait strategy × core placement, 2/4/7/16 links and
# lockstep throughput, next to its baselines in the same run (bare iceoryx2 ring and
# ping-pong, the ring over Unix domain sockets, the futex floor, the in-process control
# cycle, a host-jitter meter). Writes JSON (default bench/results/latest.json) and one
# Markdown table next to it (.md), and prints the table.
#
# Usage: scripts/bench.sh [--cycles N] [--out FILE] [other `arm-bench run` options]
#   --cycles N   sweep length (default 20000; the default configuration's runs get 5 N, its
#                10 kHz run 50 N); --cycles 2000 gives a quick run.
#        scripts/bench.sh ab --a DIR_A --b DIR_B [--cycles N] [--pairs K] [--out FILE]
#   before/after: the default loop (1 kHz, each build's default wait and placement, real
#   time) from two folders of binaries, e.g. an older commit's target/release copied aside
#   and this one's, K alternating pairs of N cycles in one run with the host jitter of the
#   same run → bench/results/ab.json + .md (both sides and the median of per-pair
#   differences).
#        scripts/bench.sh motion [--pairs K]
#   the loop following config/paper_tracking.toml's path against the same arm regulating
#   (the file without [motion]), same build, in pairs → bench/results/motion.{json,md}.
#        scripts/bench.sh arms [--cycles N] [--ks 1,2,4,...] [--links ...] [--rates ...]
#   several arms on this machine: one `arm-launch --arms K` per K (1 kHz, paper arm, default
#   placement), growing K up to the first that misses the goal (per arm: misses not caused
#   by the host < 1e-4, p99.99 < 1 ms), staggered and aligned ticks; then the same for
#   2/4/7/16 links and 2/5/10 kHz, lockstep throughput and the floors (the bare ring) →
#   bench/results/arms.{json,md} (bench/arms/sweep.py). `arms --ab-before DIR`: CPU per arm
#   of DIR's binaries against this build, side by side → bench/results/arms-ab.{json,md};
#   `arms --update --phases staggered --links 2 --rates 1000`: re-measure only those.
# `target/release/arm-bench run --help` (or `ab --help`) lists every option. The wake-path
# experiment is not here: `cargo run -p wake-floor --release -- run`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh >&2
cargo build --release --quiet -p arm-launch -p arm-driver-sim -p arm-estimator -p arm-controller -p bench \
    -p arm-record -p arm-top
if [[ "${1:-}" == motion ]]; then
    # The loop with a trajectory running against the same arm regulating, in pairs in one
    # run: config/paper_tracking.toml, and the same file without its [motion] section.
    shift
    regulation=$(mktemp --suffix=.toml)
    sed '/^\[motion\]/,$d' config/paper_tracking.toml > "$regulation"
    exec "${CARGO_TARGET_DIR:-target}/release/arm-bench" ab --a "${CARGO_TARGET_DIR:-target}/release" \
        --b "${CARGO_TARGET_DIR:-target}/release" --config-a "$regulation" \
        --config-b config/paper_tracking.toml --cycles 35000 --pairs 3 \
        --out bench/results/motion.json "$@"
fi
if [[ "${1:-}" == arms ]]; then
    shift
    work=$(mktemp -d)
    trap 'rm -rf "$work"' EXIT
    python3 bench/arms/sweep.py --bin "${CARGO_TARGET_DIR:-target}/release" --work "$work" \
        --out bench/results/arms.json "$@"
    exit
fi
if [[ "${1:-}" == ab ]]; then
    shift
    exec "${CARGO_TARGET_DIR:-target}/release/arm-bench" ab "$@"
fi
exec "${CARGO_TARGET_DIR:-target}/release/arm-bench" run "$@"
