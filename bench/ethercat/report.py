"""Table of scripts/bench-ethercat.sh: the bus's round trip and the loop with the EtherCAT
driver next to the simulated driver (alternating pairs of one run), and the host's jitter."""
import json
import statistics
import sys
from pathlib import Path

work, pairs, cycles, out = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), Path(sys.argv[4])


def us(ns):
    return round(ns / 1000.0, 1)


def loop_of(run):
    d = json.loads((run / "ndo_on" / "driver_summary.json").read_text())
    lat = d["latency_ns"]["loop"]
    stop = d.get("safe_stop")
    return {
        "loop_p50_us": us(lat["p50_ns"]),
        "loop_p99_us": us(lat["p99_ns"]),
        "loop_p9999_us": us(lat["p9999_ns"]),
        "loop_max_us": us(lat["max_ns"]),
        "driver_cpu_pct": round(d["process"]["cpu_pct"], 1),
        "driver_allocs_per_cycle": round(d["process"]["allocs_per_cycle"], 3),
        "deadline_misses": d["deadline_misses"],
        "deadline_misses_host": d["deadline_misses_host"],
        "safe_stop": None if stop is None else stop["fault"],
        "pd_round_trip_p50_us": us(d["driver_counters"].get("pd_round_trip_p50_ns", 0)),
        "pd_round_trip_p9999_us": us(d["driver_counters"].get("pd_round_trip_p9999_ns", 0)),
    }


runs = {drv: [loop_of(work / f"{drv}-{p}") for p in range(1, pairs + 1)] for drv in ("sim", "ethercat")}
rt = {p: json.loads((work / f"rt-{p}.json").read_text()) for p in ("same", "other")}
jitter = {w: json.loads((work / f"jitter-{w}.json").read_text()) for w in ("before", "after")}


def med(drv, key):
    return statistics.median(r[key] for r in runs[drv])


report = {
    "pairs": pairs,
    "cycles": cycles,
    "round_trip": {
        p: {k: (us(v) if k.endswith("_ns") else v) for k, v in rt[p].items()} for p in rt
    },
    "runs": runs,
    "host_jitter": {
        w: {
            "p99_us": us(j["all"]["p99_ns"]),
            "max_us": us(j["all"]["max_ns"]),
            "gaps_over_ns": j["gaps_over_ns"],
        }
        for w, j in jitter.items()
    },
}
out.parent.mkdir(parents=True, exist_ok=True)
out.write_text(json.dumps(report, indent=2) + "\n")

lines = [
    "# EtherCAT: the bus's round trip and the loop (scripts/bench-ethercat.sh)",
    "",
    "Process-data round trip over the veth pair: 20,000 exchanges one period apart, the drives",
    "held SWITCHED ON, the driver on CPU 0 at SCHED_FIFO 20, the emulated drives at SCHED_FIFO 30.",
    "",
    "| emulated drives on | p50 [µs] | p99 [µs] | p99.99 [µs] | max [µs] |",
    "|---|---|---|---|---|",
]
for p, label in (("same", "the driver's CPU (0)"), ("other", "the other CPU (1)")):
    r = rt[p]
    lines.append(
        f"| {label} | {us(r['pd_round_trip_p50_ns'])} | {us(r['pd_round_trip_p99_ns'])} | "
        f"{us(r['pd_round_trip_p9999_ns'])} | {us(r['pd_round_trip_max_ns'])} |"
    )
lines += [
    "",
    f"The loop, realtime 1 kHz, NDO on, default placement, {cycles} cycles per run, {pairs} "
    "alternating pairs in one session (medians over the pairs; the drives on CPU 0):",
    "",
    "| driver | loop p50 [µs] | p99 [µs] | p99.99 [µs] | max [µs] | driver CPU [%] | "
    "allocations per cycle | safe stops |",
    "|---|---|---|---|---|---|---|---|",
]
for drv in ("sim", "ethercat"):
    stops = sum(1 for r in runs[drv] if r["safe_stop"])
    lines.append(
        f"| {drv} | {med(drv, 'loop_p50_us')} | {med(drv, 'loop_p99_us')} | "
        f"{med(drv, 'loop_p9999_us')} | {med(drv, 'loop_max_us')} | {med(drv, 'driver_cpu_pct')} | "
        f"{med(drv, 'driver_allocs_per_cycle')} | {stops} of {pairs} |"
    )
lines += [
    "",
    "Host jitter in the same session (`arm-bench jitter`, 5 s on each core, before / after):",
    "",
    "| when | p99 [µs] | max [µs] | gaps ≥ 0.5 ms | gaps ≥ 1 ms |",
    "|---|---|---|---|---|",
]
for w, j in jitter.items():
    g = j["gaps_over_ns"]
    lines.append(
        f"| {w} | {us(j['all']['p99_ns'])} | {us(j['all']['max_ns'])} | "
        f"{g.get('500000', 0)} | {g.get('1000000', 0)} |"
    )
out.with_suffix(".md").write_text("\n".join(lines) + "\n")
print(out.with_suffix(".md").read_text())
