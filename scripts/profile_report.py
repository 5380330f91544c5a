#!/usr/bin/env python3
"""Summarises a system-wide `perf record --call-graph dwarf -e cpu-clock` of the arm stack.

Reads `perf script` text on stdin and prints Markdown: CPU per process and thread in % of one
core, each process's CPU split into what its call stacks were doing (first matching rule
below, checked against every frame of the sample), and the hottest leaf functions.

Written by hand because perf's own reports group by symbol or by caller, not by the handful
of activities (waiting, notifying, computing, logging) the benchmark goals are about.

Usage: perf script -i FILE | profile_report.py --seconds S --freq F [--cores N]
                                                [--summary summary.json]
"""

import argparse
import collections
import json
import re
import sys

# (category, regex on any frame). Order matters: the first rule that matches wins, so the
# waiting rules come before what they call (iceoryx2, the kernel).
RULES = [
    ("sleep until the tick (timer, clock_nanosleep)", r"clock_nanosleep|thread::sleep|sleep_until"),
    ("arm the next tick's timer (timerfd_settime)", r"TickClock.*::arm|TickTimer.*::arm|timerfd_settime"),
    ("yield spin (sched_yield)", r"yield_now|sched_yield"),
    ("wait for the sample (doorbell futex, event select)", r"Waiter::block|Doorbell.*wait|__select|do_select|Listener.*try_wait"),
    ("busy spin (poll loop)", r"Waiter::spin"),
    ("ring the doorbell (FUTEX_WAKE)", r"Doorbell.*ring|futex_wake"),
    ("notify the peer (iceoryx2 event send)", r"Notifier.*notify|unix_dgram_sendmsg|__sys_sendto"),
    ("arm simulation (RK4, disturbance)", r"arm_control::model|Rk4|arm_control::disturbance|arm_control::realism|Plant.*::step"),
    ("control math (NDO, LQR, observer)", r"arm_control::"),
    ("latency histograms", r"hdrhistogram"),
    ("hand a record to the CSV writer", r"CsvLog|crossbeam_channel|crossbeam_queue"),
    ("iceoryx2 loan ahead (prepare)", r"SampleTx.*prepare|loan_uninit"),
    ("iceoryx2 send", r"SampleMut.*send|Publisher.*send|send_with"),
    ("iceoryx2 receive (and release)", r"Subscriber.*receive|SampleRx|drop_in_place.*Sample"),
    ("iceoryx2 other", r"iceoryx2"),
    ("clock reads", r"clock_gettime|Instant>::now|monotonic_ns"),
    ("loop meters (getrusage)", r"getrusage|LoopMeter"),
]
COMPILED = [(name, re.compile(rx)) for name, rx in RULES]


def parse(stream):
    """Yields (comm, tid, frames) per sample of `perf script` output."""
    header = re.compile(r"^(\S.*?)\s+(\d+)(?:/(\d+))?\s+\[\d+\]\s+[\d.]+:\s+\d+\s+\S+:")
    comm, tid, frames = None, None, []
    for line in stream:
        line = line.rstrip("\n")
        if not line.strip():
            if comm is not None:
                yield comm, tid, frames
            comm, tid, frames = None, None, []
            continue
        m = header.match(line)
        if m:
            if comm is not None:
                yield comm, tid, frames
            comm, tid, frames = m.group(1).strip(), m.group(2), []
            continue
        parts = line.strip().split(None, 1)
        if len(parts) == 2:
            sym = re.sub(r"\+0x[0-9a-f]+.*$", "", parts[1])
            sym = re.sub(r" \(inlined\)$", "", sym)
            frames.append(sym)
    if comm is not None:
        yield comm, tid, frames


# `<role>-params`, cut to the kernel's 15 characters of a thread name.
PARAM_THREAD = re.compile(r"^(estimator|controller)-par")


def process_of(comm):
    """Groups threads into their process by name (`csv:driver.csv` → arm-driver-sim, ...)."""
    m = PARAM_THREAD.match(comm)
    if m:
        return "arm-" + m.group(1)
    if comm.startswith("csv:"):
        stem = comm[4:].split(".")[0]
        return {"driver": "arm-driver-sim", "estimator": "arm-estimator",
                "controller": "arm-controller"}.get(stem, comm)
    return comm


def classify(comm, frames):
    if comm.startswith("csv:"):
        return "CSV writer thread (formats and writes rows)"
    if comm == "peer-watch":
        return "peer-watch thread"
    if PARAM_THREAD.match(comm):
        return "parameter thread (arm/params)"
    text = "\n".join(frames)
    for name, rx in COMPILED:
        if rx.search(text):
            return name
    if frames and frames[0].startswith(("__", "do_", "entry_", "syscall", "exit_to_user")):
        return "other kernel (scheduler, syscall entry)"
    return "other"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, required=True)
    ap.add_argument("--freq", type=float, required=True)
    ap.add_argument("--cores", type=int, default=2)
    ap.add_argument("--top", type=int, default=8)
    ap.add_argument("--summary", help="the run's summary.json: its latencies and CPU are quoted")
    a = ap.parse_args()

    per_core = a.seconds * a.freq  # samples that make 100 % of one core
    by_proc = collections.Counter()
    by_thread = collections.Counter()
    cats = collections.defaultdict(collections.Counter)
    leaves = collections.defaultdict(collections.Counter)
    idle = total = 0
    for comm, _tid, frames in parse(sys.stdin):
        total += 1
        if comm == "swapper":
            idle += 1
            continue
        proc = process_of(comm)
        by_proc[proc] += 1
        by_thread[(proc, comm)] += 1
        cats[proc][classify(comm, frames)] += 1
        leaves[proc][frames[0] if frames else "[unknown]"] += 1

    pct = lambda n: 100.0 * n / per_core
    out = []
    out.append(f"{total} samples over {a.seconds:g} s at {a.freq:g} Hz on {a.cores} cores; "
               f"busy {pct(total - idle):.1f} % of one core in all (idle {pct(idle):.1f} %).")
    out.append("")
    out.append("| process | CPU % of one core | threads |")
    out.append("|---|---|---|")
    arm = [p for p, _ in by_proc.most_common() if p.startswith("arm-") or p.startswith("csv:")]
    rest = sum(n for p, n in by_proc.items() if p not in arm)
    for p in arm:
        threads = ", ".join(f"{c} {pct(n):.2f}" for (pp, c), n in by_thread.most_common()
                            if pp == p)
        out.append(f"| {p} | {pct(by_proc[p]):.2f} | {threads} |")
    out.append(f"| (everything else) | {pct(rest):.2f} | |")
    out.append("")
    for p in arm:
        if p == "arm-launch" or by_proc[p] == 0:
            continue
        out.append(f"**{p}**, {pct(by_proc[p]):.2f} % of one core:")
        out.append("")
        out.append("| activity | % of one core | share |")
        out.append("|---|---|---|")
        for c, n in cats[p].most_common():
            out.append(f"| {c} | {pct(n):.2f} | {100.0 * n / by_proc[p]:.0f} % |")
        hot = "; ".join(f"`{s[:70]}` {100.0 * n / by_proc[p]:.0f} %"
                        for s, n in leaves[p].most_common(a.top))
        out.append("")
        out.append(f"Hottest leaf functions: {hot}.")
        out.append("")
    if a.summary:
        out.extend(summary_lines(a.summary))
    print("\n".join(out))


def summary_lines(path):
    """The run's own figures (arm-launch summary.json), to set the profile against."""
    try:
        with open(path) as f:
            d = json.load(f)
    except (OSError, ValueError) as e:
        return [f"(no summary: {e})", ""]
    lat = d.get("latency_ns", {})
    out = ["The run's own figures (summary.json), p50 / p99 µs:", ""]
    out.append("| loop | driver→estimator | estimator→controller | controller→driver "
               "| estimator compute | controller compute | cycles/s | CPU % (driver / est / ctl) |")
    out.append("|---|---|---|---|---|---|---|---|")
    f = lambda k: (f"{lat[k]['p50_ns'] / 1e3:.1f} / {lat[k]['p99_ns'] / 1e3:.1f}" if k in lat else "–")
    procs = d.get("processes", {})
    cps = "–"
    wall = procs.get("driver", {}).get("wall_s")
    if d.get("mode") == "lockstep" and wall:
        cps = f"{d.get('cycles', 0) / wall:,.0f}"
    cpu = " / ".join(f"{procs[p]['cpu_pct']:.1f}" for p in ("driver", "estimator", "controller")
                     if p in procs)
    out.append(f"| {f('loop')} | {f('driver_to_estimator')} | {f('estimator_to_controller')} "
               f"| {f('controller_to_driver')} | {f('estimator_compute')} "
               f"| {f('controller_compute')} | {cps} | {cpu} |")
    out.append("")
    return out


if __name__ == "__main__":
    main()
