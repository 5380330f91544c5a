"""Table of scripts/bench-bridge.sh: the loop alone and with the bridge attached (alternating
pairs of one run), the bridge's CPU, the telemetry's latency and loss on the other host, and
the host's jitter of the same session."""
import json
import statistics
import sys
from pathlib import Path

work, pairs, cycles, domain, out = (
    Path(sys.argv[1]),
    int(sys.argv[2]),
    int(sys.argv[3]),
    sys.argv[4],
    Path(sys.argv[5]),
)
LEAVES = ("sensor", "estimate", "command")


def us(ns):
    return round(ns / 1000.0, 1)


def pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))] if xs else None


def loop_of(run):
    d = json.loads((run / "ndo_on" / "driver_summary.json").read_text())
    cpu = {
        r: json.loads((run / "ndo_on" / f"{r}_summary.json").read_text())["process"]["cpu_pct"]
        for r in ("driver", "estimator", "controller")
    }
    lat = d["latency_ns"]["loop"]
    stop = d.get("safe_stop")
    b = run / "ndo_on" / "bridge.json"
    return {
        "loop_p50_us": us(lat["p50_ns"]),
        "loop_p99_us": us(lat["p99_ns"]),
        "loop_p9999_us": us(lat["p9999_ns"]),
        "loop_max_us": us(lat["max_ns"]),
        "loop_cpu_pct": round(sum(cpu.values()), 2),
        "driver_cpu_pct": round(cpu["driver"], 2),
        "deadline_misses": d["deadline_misses"],
        "deadline_misses_host": d["deadline_misses_host"],
        "safe_stop": None if stop is None else stop["fault"],
        "bridge": json.loads(b.read_text()) if b.exists() else None,
    }


def telemetry(name):
    """Latency and loss of what the zenoh listener got, per leaf; Foxglove's counts."""
    per = {leaf: [] for leaf in LEAVES}
    for line in (work / f"{name}.zenoh").read_text().splitlines():
        rx, key, body = line.split(" ", 2)
        leaf = key.rsplit("/", 1)[-1]
        if leaf in per:
            m = json.loads(body)
            per[leaf].append((m["seq"], int(rx) - m["t_publish_ns"]))
    res = {}
    for leaf, got in per.items():
        seqs = sorted(s for s, _ in got)
        lat = [l for _, l in got]
        step = min((b - a for a, b in zip(seqs, seqs[1:]) if b > a), default=1)
        expected = (seqs[-1] - seqs[0]) // step + 1 if seqs else 0
        res[leaf] = {
            "received": len(got),
            "expected_in_span": expected,
            "lost": expected - len(set(seqs)),
            "latency_p50_us": us(pct(lat, 0.5)) if lat else None,
            "latency_p99_us": us(pct(lat, 0.99)) if lat else None,
            "latency_p9999_us": us(pct(lat, 0.9999)) if lat else None,
            "latency_max_us": us(max(lat)) if lat else None,
        }
    fox = {}
    for line in (work / f"{name}.foxglove").read_text().splitlines():
        t = json.loads(line)["topic"]
        fox[t] = fox.get(t, 0) + 1
    res["foxglove_messages"] = fox
    return res


alone = [loop_of(work / f"alone-{p}") for p in range(1, pairs + 1)]
bridged = [loop_of(work / f"bridged-{p}") for p in range(1, pairs + 1)]
decimated = loop_of(work / "decimated")
jitter = {w: json.loads((work / f"jitter-{w}.json").read_text()) for w in ("before", "after")}


def med(runs, key):
    return round(statistics.median(r[key] for r in runs), 2)


report = {
    "pairs": pairs,
    "cycles": cycles,
    "alone": alone,
    "bridged": bridged,
    "decimated_100hz": decimated,
    "telemetry": {
        **{f"bridged-{p}": telemetry(f"bridged-{p}") for p in range(1, pairs + 1)},
        "decimated": telemetry("decimated"),
    },
    "median": {
        k: {"alone": med(alone, k), "bridged": med(bridged, k)}
        for k in ("loop_p50_us", "loop_p99_us", "loop_cpu_pct", "driver_cpu_pct")
    },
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

m = report["median"]
rows = [
    "| | loop alone | loop + bridge (every sample) | change |",
    "|---|---|---|---|",
]
for k, label in (
    ("loop_p50_us", "loop p50 [µs]"),
    ("loop_p99_us", "loop p99 [µs]"),
    ("loop_cpu_pct", "loop CPU, 3 processes [% of a core]"),
    ("driver_cpu_pct", "driver CPU [% of a core]"),
):
    a, b = m[k]["alone"], m[k]["bridged"]
    rows.append(f"| {label} | {a} | {b} | {100 * (b - a) / a:+.1f} % |")
bcpu = statistics.median(r["bridge"]["cpu_pct"] for r in bridged)
dcpu = decimated["bridge"]["cpu_pct"]
tel = [report["telemetry"][f"bridged-{p}"] for p in range(1, pairs + 1)]
dec = report["telemetry"]["decimated"]


def tel_row(label, t):
    s = t["sensor"]
    lost = sum(t[l]["lost"] for l in LEAVES)
    got = sum(t[l]["received"] for l in LEAVES)
    return (
        f"| {label} | {s['latency_p50_us']} | {s['latency_p99_us']} | {s['latency_max_us']} "
        f"| {lost} of {got + lost} |"
    )


lines = [
    f"# Bridge benchmark ({pairs} alternating pairs of {cycles} cycles at 1 kHz, realtime)",
    "",
    "Produced by `scripts/bench-bridge.sh`. Loop: median of the pairs' runs, same session.",
    "",
    *rows,
    "",
    f"Bridge CPU (helper core): {bcpu:.1f} % of a core forwarding every sample "
    f"(3 channels at 1 kHz to zenoh and Foxglove, 50 Hz of 3D frames), {dcpu:.1f} % decimated "
    "to 100 Hz.",
    "",
    "Telemetry on the other host (publication by the loop to receipt by eclipse-zenoh's "
    "Python client behind the veth pair; loss over all three channels within the span heard):",
    "",
    "| run | sensor p50 [µs] | p99 [µs] | max [µs] | lost |",
    "|---|---|---|---|---|",
    *[tel_row(f"every sample, pair {i + 1}", t) for i, t in enumerate(tel)],
    tel_row("decimated to 100 Hz", dec),
    "",
    "Host jitter in the same session (arm-bench jitter, 5 s before and after): "
    + ", ".join(
        f"{w}: p99 {j['p99_us']} µs, max {j['max_us']} µs"
        for w, j in report["host_jitter"].items()
    )
    + ".",
    "",
]
out.with_suffix(".md").write_text("\n".join(lines))
print("\n".join(lines))
