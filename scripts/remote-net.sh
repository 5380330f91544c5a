#!/usr/bin/env bash
# A second "machine" for the bridge's remote side: a network namespace joined to this one by
# a veth pair with an IPv4 subnet, so zenoh traffic between the bridge (here) and a remote
# tool (there) really crosses an interface. Needs root (CI runs as root). Tears down exactly
# what it made.
#
# Usage: scripts/remote-net.sh up|down|status [--name NAME] [--subnet N]
#   up      namespace arm-remote-NAME with interface rmr-NAME at 10.77.N.2/24, and rmh-NAME
#           here at 10.77.N.1/24; prints "here=10.77.N.1 there=10.77.N.2 netns=arm-remote-NAME"
#   down    removes them (no error if they are gone)
#   status  exit 0 if the network is up
# NAME: 1-10 letters, digits or '-' (default: 0); N: 0-255 (default: 0). Run a tool there:
#   ip netns exec arm-remote-NAME python3 ...
set -euo pipefail

cmd="${1:-}"
shift || true
name=0
subnet=0
while [[ $# -gt 0 ]]; do
    case "$1" in
        --name) name="${2:-}"; shift 2 ;;
        --name=*) name="${1#--name=}"; shift ;;
        --subnet) subnet="${2:-}"; shift 2 ;;
        --subnet=*) subnet="${1#--subnet=}"; shift ;;
        *) echo "remote-net.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
if ! [[ "$name" =~ ^[A-Za-z0-9-]{1,10}$ ]]; then
    echo "remote-net.sh: --name must be 1-10 letters, digits or '-', got '$name'" >&2
    exit 2
fi
if ! [[ "$subnet" =~ ^[0-9]{1,3}$ ]] || ((subnet > 255)); then
    echo "remote-net.sh: --subnet must be 0-255, got '$subnet'" >&2
    exit 2
fi
ns="arm-remote-$name"
here="rmh-$name"
there="rmr-$name"
here_ip="10.77.$subnet.1"
there_ip="10.77.$subnet.2"

need_root() {
    if [[ $(id -u) -ne 0 ]]; then
        echo "remote-net.sh: creating a network namespace and a veth pair needs root" >&2
        exit 1
    fi
    command -v ip >/dev/null || { echo "remote-net.sh: needs iproute2 (ip)" >&2; exit 1; }
}

case "$cmd" in
    up)
        need_root
        # A stale pair from a crashed run is replaced, not reused half-configured.
        ip link del "$here" 2>/dev/null || true
        ip netns del "$ns" 2>/dev/null || true
        ip netns add "$ns"
        ip link add "$here" type veth peer name "$there"
        ip link set "$there" netns "$ns"
        ip addr add "$here_ip/24" dev "$here"
        ip -n "$ns" addr add "$there_ip/24" dev "$there"
        ip link set "$here" up
        ip -n "$ns" link set lo up
        ip -n "$ns" link set "$there" up
        echo "here=$here_ip there=$there_ip netns=$ns"
        ;;
    down)
        need_root
        ip link del "$here" 2>/dev/null || true
        ip netns del "$ns" 2>/dev/null || true
        ;;
    status)
        ip link show "$here" >/dev/null 2>&1 && ip netns list | grep -qw "$ns"
        ;;
    *)
        echo "usage: scripts/remote-net.sh up|down|status [--name NAME] [--subnet N]" >&2
        exit 2
        ;;
esac
