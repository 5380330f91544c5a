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
# System tests start the real binaries; build them once up front.
cargo build --workspace --bins
cargo test --workspace -- --test-threads=2
