#!/usr/bin/env bash
# The README's figure of the arm live through arm-bridge's Foxglove WebSocket server.
#
# Runs config/paper_tracking.toml in real time, shortened to --duration-s (its tracking goal
# starts at 3 s and the arm's first move ends near 10 s), with the bridge serving Foxglove's
# WebSocket protocol on ws://127.0.0.1:8765 at 200 samples a second per channel. Then it
# opens tools/arm-bridge/clients/viewer in headless Chromium: a small page of ours built on
# Foxglove's own client library (@foxglove/ws-protocol), as Foxglove's web app is not
# reachable offline. The page draws the arm from /tf and strip charts of /arm/sensor,
# /arm/estimate and /arm/command; the screenshot is taken once the run has reached --at-s
# seconds of sim time. The run and the page's local web server are stopped afterwards.
#
# Usage: scripts/bridge-screenshot.sh [--at-s 10] [--duration-s 12] [--out docs/figures/bridge-live.png]
# Needs the release binaries (scripts/run.sh builds them), node/npm and /usr/bin/chromium
# (installed from Debian's packages when missing and run as root).
set -euo pipefail
cd "$(dirname "$0")/.."
at_s=10 duration_s=12 out=docs/figures/bridge-live.png
while [[ $# -gt 0 ]]; do
    case "$1" in
        --at-s) at_s="$2"; shift 2 ;;
        --duration-s) duration_s="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        *) echo "bridge-screenshot.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
awk "BEGIN { exit !($at_s < $duration_s) }" || { echo "bridge-screenshot.sh: --at-s must be below --duration-s" >&2; exit 2; }
log() { echo "bridge-screenshot: $*" >&2; }
bin="${CARGO_TARGET_DIR:-target}/release"
clients=tools/arm-bridge/clients
viewer=$clients/viewer
http_port=8766

for b in arm-launch arm-bridge arm-driver-sim arm-estimator arm-controller arm-record; do
    [[ -x "$bin/$b" ]] || { log "$bin/$b missing: build the release binaries (scripts/run.sh)"; exit 1; }
done
if [[ ! -x /usr/bin/chromium ]]; then
    ((EUID == 0)) || { log "no /usr/bin/chromium: apt-get install chromium"; exit 1; }
    log "installing chromium"
    apt-get install -y -qq chromium >/dev/null
fi
if [[ ! -d $clients/node_modules/esbuild || ! -d $clients/node_modules/playwright-core ]]; then
    log "installing the node clients (npm ci in $clients)"
    npm ci --prefix "$clients" --no-audit --no-fund --loglevel=error
fi
log "bundling $viewer/viewer.js"
"$clients/node_modules/.bin/esbuild" "$viewer/viewer.js" --bundle --format=esm \
    --target=es2022 --minify --log-level=warning --outfile="$viewer/dist/viewer.js"

work=$(mktemp -d)
run_pid= http_pid=
cleanup() {
    # On failure: the run stops cleanly on SIGTERM (forwarded to its processes as SIGINT).
    [[ -n $run_pid ]] && kill -TERM "$run_pid" 2>/dev/null && wait "$run_pid" 2>/dev/null
    [[ -n $http_pid ]] && kill "$http_pid" 2>/dev/null && wait "$http_pid" 2>/dev/null
    rm -rf "$work"
}
trap cleanup EXIT

scenario=$work/paper_tracking.toml
sed "s/^duration_s = 40.0/duration_s = $duration_s/" config/paper_tracking.toml > "$scenario"
grep -q "^duration_s = $duration_s\$" "$scenario" || { log "could not set duration_s"; exit 1; }

python3 -m http.server --bind 127.0.0.1 --directory "$viewer" "$http_port" \
    > "$work/http.log" 2>&1 &
http_pid=$!
for _ in {1..50}; do
    curl -sf -o /dev/null "http://127.0.0.1:$http_port/index.html" && break
    sleep 0.1
done

# --rate=200: headless Chromium, sharing two cores with the 1 kHz loop, falls behind 3000
# JSON messages a second (and the server then drops some); 200 Hz is plenty for the charts.
log "run: paper_tracking, $duration_s s, bridge on ws://127.0.0.1:8765"
"$bin/arm-launch" --config "$scenario" --out "$work/run" --ndo on --no-plots --no-preflight \
    --bridge --bridge-arg=--no-zenoh --bridge-arg=--foxglove=127.0.0.1:8765 \
    --bridge-arg=--rate=200 > "$work/run.log" 2>&1 &
run_pid=$!

# The page connects once the bridge is up (it retries); shoot.mjs waits for the sim time.
mkdir -p "$(dirname "$out")"
node "$viewer/shoot.mjs" --page "http://127.0.0.1:$http_port/index.html?url=ws://127.0.0.1:8765" \
    --out "$out" --at-s "$at_s" --timeout-s "$((duration_s + 30))"

kill "$http_pid" && wait "$http_pid" 2>/dev/null || true
http_pid=
log "waiting for the run to end"
if ! wait "$run_pid"; then
    run_pid=
    log "the run failed:"; tail -20 "$work/run.log" >&2; exit 1
fi
run_pid=
log "wrote $out"
