#!/usr/bin/env bash
# The tracking comparison of the README: config/paper_tracking.toml in-process (deterministic,
# the same numbers as a lockstep run through the three processes), NDO on and off, with the
# feed-forward and the gain schedule each switched off in turn, all on the same planned path.
# Prints one Markdown table: the largest and the RMS tracking error per link over the motion.
#
# Usage: scripts/tracking-study.sh [--config FILE]   (default config/paper_tracking.toml)
set -euo pipefail
cd "$(dirname "$0")/.."
config=config/paper_tracking.toml
if [[ "${1:-}" == --config ]]; then config=$2; fi
cargo build --release --quiet -p arm-launch
launch="${CARGO_TARGET_DIR:-target}/release/arm-launch"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
# variant name | sed expression on the [motion] section
variants=(
  "flatness feed-forward, gains scheduled along the path|"
  "feed-forward off (quasi-static reference)|s/^schedule_step_s = .*/&\nfeed_forward = false/"
  "fixed gains (the start posture's design)|s/^schedule_step_s = .*/schedule_step_s = 0.0/"
)
echo "| $(basename "$config"): variant | NDO | max error, per link [rad] | RMS error, per link [rad] |"
echo "|---|---|---|---|"
for v in "${variants[@]}"; do
  name=${v%%|*}
  expr=${v#*|}
  cfg="$work/scenario.toml"
  if [[ -n "$expr" ]]; then sed "$expr" "$config" > "$cfg"; else cp "$config" "$cfg"; fi
  "$launch" --config "$cfg" --in-process --no-plots --out "$work/out" > "$work/log" 2>&1 || { cat "$work/log" >&2; exit 1; }
  for ndo in on off; do
    python3 - "$work/out/ndo_$ndo/summary.json" "$name" "$ndo" <<'PY'
import json, sys
path, name, ndo = sys.argv[1:]
t = json.load(open(path))["tracking"]
fmt = lambda v: " / ".join("%.4f" % x for x in v)
print(f"| {name} | {ndo} | {fmt(t['tracking_max_rad'])} | {fmt(t['tracking_rms_rad'])} |")
PY
  done
done
