#!/usr/bin/env bash
# The whole test suite: unit, property and system tests (real processes over real iceoryx2).
# Usage: scripts/test.sh            (also what .ci/run calls)
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# The math library must stay free of IPC.
if cargo tree -p arm-control -e normal | grep -q iceoryx2; then
    echo "arm-control must not depend on iceoryx2" >&2
    exit 1
fi
# A build on a full disk dies deep inside the linker ("No space left on device"); say so
# before spending a quarter of an hour on it. A clean test build takes about NEED_GB.
NEED_GB=${NEED_GB:-8}
target_dir=${CARGO_TARGET_DIR:-target}
mkdir -p "$target_dir"
avail_gb=$(( $(df -Pk "$target_dir" | awk 'NR==2 {print $4}') / 1024 / 1024 ))
if [[ ! -d "$target_dir/debug" ]] && (( avail_gb < NEED_GB )); then
    echo "test.sh: only ${avail_gb} GB free for $target_dir; a clean test build needs about ${NEED_GB} GB" >&2
    exit 1
fi
# The several-arms benchmark's miss classification (which misses are the host's).
PYTHONDONTWRITEBYTECODE=1 python3 -m unittest discover -s bench/arms -p 'test_*.py'
# System tests start the real binaries; build them once up front.
cargo build --workspace --bins --examples
cargo test --workspace -- --test-threads=2
# The EtherCAT driver against its emulated drives over a veth pair, every behavioural clause
# of the driver contract (needs root for the network namespace; CI has it).
bash scripts/check-driver.sh --driver ethercat --timing report
