#!/usr/bin/env bash
# Installs the system packages the project needs (Debian/Ubuntu, run as root).
#
# Idempotent: a package already installed is left alone, and apt-get runs only when
# something is missing. Later steps add their packages to APT_PACKAGES below, one per line
# with the reason.
#
# Usage: bash scripts/setup.sh
set -euo pipefail

APT_PACKAGES=(
    fonts-dejavu-core   # TrueType font for the PNG plots of arm-report (plotters, ab_glyph)
    strace              # syscalls per hop in the benchmark's wake-path floor (arm-bench run)
    tmux                # the arm-top test reads the monitor's screen from a tmux pane
)

log() { echo "setup.sh: $*"; }

if ! command -v dpkg-query >/dev/null 2>&1 || ! command -v apt-get >/dev/null 2>&1; then
    log "not a Debian system (no dpkg-query/apt-get): install these by hand: ${APT_PACKAGES[*]}" >&2
    exit 1
fi

missing=()
for pkg in "${APT_PACKAGES[@]}"; do
    if dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q '^install ok installed$'; then
        log "$pkg: already installed"
    else
        missing+=("$pkg")
    fi
done

# Python packages (pip), pinned, each checked by its import first.
MCAP_PY_VERSION=1.6.0   # the killed-recorder test reads run.mcap with mcap.reader.make_reader
if python3 -c 'import mcap' >/dev/null 2>&1; then
    log "python mcap: already installed"
elif command -v python3 >/dev/null 2>&1; then
    log "installing python mcap==$MCAP_PY_VERSION"
    python3 -m pip install --quiet "mcap==$MCAP_PY_VERSION"
else
    log "no python3: install the python package mcap==$MCAP_PY_VERSION by hand" >&2
    exit 1
fi

# The bridge's tests use clients that are not ours: eclipse-zenoh (Python) and Foxglove's
# ws-protocol client (node, pinned by tools/arm-bridge/clients/package-lock.json).
ZENOH_PY_VERSION=1.10.2   # the same zenoh release as the bridge's crate
if python3 -c "import importlib.metadata as m; assert m.version('eclipse-zenoh') == '$ZENOH_PY_VERSION'" >/dev/null 2>&1; then
    log "python eclipse-zenoh: already installed"
else
    log "installing python eclipse-zenoh==$ZENOH_PY_VERSION"
    python3 -m pip install --quiet "eclipse-zenoh==$ZENOH_PY_VERSION"
fi
clients="$(dirname "$0")/../tools/arm-bridge/clients"
if ! command -v npm >/dev/null 2>&1; then
    log "no node/npm: install Node.js 20 or later by hand (the bridge's Foxglove test needs it)" >&2
    exit 1
elif [[ -d "$clients/node_modules/@foxglove/ws-protocol" ]]; then
    log "node clients: already installed"
else
    log "installing the node clients (npm ci in tools/arm-bridge/clients)"
    npm ci --prefix "$clients" --omit=dev --no-audit --no-fund --loglevel=error
fi

if ((${#missing[@]} == 0)); then
    log "nothing to install"
    exit 0
fi

if ((EUID != 0)); then
    log "must run as root to install: ${missing[*]}" >&2
    exit 1
fi

log "installing: ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${missing[@]}"
for pkg in "${missing[@]}"; do
    log "$pkg: installed"
done
