#!/usr/bin/env bash
# A network for the emulated EtherCAT drives: a network namespace holding one end of a veth
# pair (where arm-ecat-emu answers), the other end left in the calling namespace for the
# driver. Needs root (CI runs as root). Tears down exactly what it made.
#
# Usage: scripts/ecat-net.sh up|down|status [--name NAME]
#   up      creates namespace arm-ecat-NAME with interface ece-NAME, and ecm-NAME here;
#           prints "master=ecm-NAME emu=ece-NAME netns=arm-ecat-NAME"
#   down    removes them (no error if they are gone)
#   status  exit 0 if the network is up
# NAME: 1-10 letters, digits or '-' (default: 0). Run the emulator in the namespace:
#   ip netns exec arm-ecat-NAME target/release/arm-ecat-emu --interface ece-NAME ...
set -euo pipefail

cmd="${1:-}"
shift || true
name=0
while [[ $# -gt 0 ]]; do
    case "$1" in
        --name) name="${2:-}"; shift 2 ;;
        --name=*) name="${1#--name=}"; shift ;;
        *) echo "ecat-net.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
if ! [[ "$name" =~ ^[A-Za-z0-9-]{1,10}$ ]]; then
    echo "ecat-net.sh: --name must be 1-10 letters, digits or '-', got '$name'" >&2
    exit 2
fi
ns="arm-ecat-$name"
master="ecm-$name"
emu="ece-$name"

need_root() {
    if [[ $(id -u) -ne 0 ]]; then
        echo "ecat-net.sh: creating a network namespace and a veth pair needs root" >&2
        exit 1
    fi
    command -v ip >/dev/null || { echo "ecat-net.sh: needs iproute2 (ip)" >&2; exit 1; }
}

case "$cmd" in
    up)
        need_root
        # A stale pair from a crashed run is replaced, not reused half-configured.
        ip link del "$master" 2>/dev/null || true
        ip netns del "$ns" 2>/dev/null || true
        ip netns add "$ns"
        ip link add "$master" type veth peer name "$emu"
        ip link set "$emu" netns "$ns"
        # No IPv6 on either end: the link carries EtherCAT frames only (no router
        # solicitations or neighbour discovery in the drives' way).
        sysctl -qw "net.ipv6.conf.$master.disable_ipv6=1" 2>/dev/null || true
        ip netns exec "$ns" sysctl -qw "net.ipv6.conf.$emu.disable_ipv6=1" 2>/dev/null || true
        ip link set "$master" up
        ip -n "$ns" link set lo up
        ip -n "$ns" link set "$emu" up
        echo "master=$master emu=$emu netns=$ns"
        ;;
    down)
        need_root
        ip link del "$master" 2>/dev/null || true
        ip netns del "$ns" 2>/dev/null || true
        ;;
    status)
        ip link show "$master" >/dev/null 2>&1 && ip netns list | grep -qw "$ns"
        ;;
    *)
        echo "usage: scripts/ecat-net.sh up|down|status [--name NAME]" >&2
        exit 2
        ;;
esac
