#!/usr/bin/env bash
# CPU profiles of the configurations behind the benchmark goals: a system-wide
# `perf record -e cpu-clock --call-graph dwarf` of the running stack, summarised per process
# and activity by scripts/profile_report.py into one Markdown file.
#
# Usage: scripts/profile.sh [--out FILE] [--seconds S]
#   --out FILE    Markdown report (default bench/results/profile.md)
#   --seconds S   recording length per configuration (default 4)
# Needs perf (installed from Debian's linux-perf if missing) and root or
# kernel.perf_event_paranoid <= 0 for a system-wide recording. cpu-clock is a software
# event, so it works on VMs without hardware counters. Sampling frequencies are odd (3331,
# 997 Hz) so that they do not alias with the 1 kHz loop.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
out="$root/bench/results/profile.md"
secs=4
while [[ $# -gt 0 ]]; do
    case "$1" in
        --out) out="$2"; shift 2 ;;
        --seconds) secs="$2"; shift 2 ;;
        -h|--help) sed -n 2,12p "$0"; exit 0 ;;
        *) echo "profile.sh: unknown option $1" >&2; exit 2 ;;
    esac
done
[[ "$out" == /* ]] || out="$PWD/$out"

bash "$root/scripts/setup.sh" >&2
if ! command -v perf >/dev/null; then
    echo "profile.sh: installing linux-perf" >&2
    apt-get install -y -q linux-perf >&2
fi
(cd "$root" && cargo build --release --quiet --workspace --bins)
bin="${CARGO_TARGET_DIR:-$root/target}/release"
work="$(mktemp -d /tmp/arm-profile.XXXXXX)"
trap 'rm -rf "$work"' EXIT

# name | freq | seconds from the launch to the recording | launcher arguments | what it explains
cases=(
    "default|3331|2|--mode realtime --cycles $(( (secs + 4) * 1000 ))|CPU of the launcher default (futex wake, same core, SCHED_FIFO 20-22) at 1 kHz"
    "low-latency|997|2|--mode realtime --low-latency --cycles $(( (secs + 4) * 1000 ))|the low-latency option (yield, spread over both cores) at 1 kHz: where its CPU and hand-offs go"
    "arms-8|997|8|--mode realtime --arms 8 --cycles $(( (secs + 12) * 1000 ))|eight arms at 1 kHz in one launch (each in the default placement, on alternate cores, staggered phases): where the k-arm case's CPU goes"
    "lockstep-default|997|2|--mode lockstep --cycles 400000|lockstep with its default wait (yield, same core)"
    "lockstep-event|997|2|--mode lockstep --wait event --cycles 200000|lockstep with event wake (the default before the profile)"
)

{
    echo "# CPU profiles of the stack"
    echo
    echo "Made by \`scripts/profile.sh --seconds $secs\` on $(date -u +%Y-%m-%d), $(nproc) × $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), kernel $(uname -r), release build."
    echo "Each section: \`perf record -a -e cpu-clock --call-graph dwarf\` for $secs s of a running \`arm-launch\`, 2 s after its start (8 s for eight arms);"
    echo "CPU in % of one core; each sample is filed under the first activity (scripts/profile_report.py) any frame of its call stack matches."
    echo
} > "$out.tmp"

for c in "${cases[@]}"; do
    IFS='|' read -r name freq delay largs what <<< "$c"
    echo "profile.sh: $name ($what)" >&2
    dir="$work/$name"
    # shellcheck disable=SC2086 # largs is a list of arguments
    "$bin/arm-launch" --out "$dir" --ndo on --no-plots --domain "prof$$" $largs \
        > "$work/$name.log" 2>&1 &
    pid=$!
    # Until the loop runs: several arms start one after another.
    sleep "$delay"
    if ! kill -0 "$pid" 2>/dev/null; then
        echo "profile.sh: arm-launch for $name ended early; its log:" >&2
        tail -20 "$work/$name.log" >&2
        exit 1
    fi
    perf record -q -a -e cpu-clock -F "$freq" --call-graph dwarf,16384 -o "$work/$name.data" \
        -- sleep "$secs" > /dev/null 2>&1
    wait "$pid"
    summary="$dir/ndo_on/summary.json"
    [[ -e "$summary" ]] || summary="$dir/arm0/ndo_on/summary.json"
    {
        echo "## $name: $what"
        echo
        echo "\`arm-launch --ndo on $largs\`"
        echo
        perf script -i "$work/$name.data" 2> /dev/null |
            python3 "$root/scripts/profile_report.py" --seconds "$secs" \
                --freq "$freq" --summary "$summary"
        echo
    } >> "$out.tmp"
    rm -f "$work/$name.data"
done
mv "$out.tmp" "$out"
echo "profile.sh: wrote $out" >&2
