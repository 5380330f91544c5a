"""Several arms on one machine (scripts/bench.sh arms): `arm-launch --arms K` for growing K
until the first K that fails the goal, at 1 kHz with the paper's arm, then the same for the
links per arm (n = 2, 4, 7, 16) and for the rate (1, 2, 5, 10 kHz). Every K is one launch of
the product as users run it (default placement: each arm's processes on one core, arms
alternating cores, staggered ticks; the recorder on), realtime, NDO on.

Per K and arm: the loop latency (sample published -> command received by the driver)
p50 / p99 / p99.99 / max, deadline misses and those on ticks the host started late, CPU of
the arm's three loop processes and of its recorder; per K: the launch's own host-jitter
preflight over both cores and the steal during the run. A K fails when an arm's run did
not complete, or an arm's misses not caused by the host reach 1e-4 of its cycles, or an
arm's p99.99 reaches 1 ms.

Writes JSON (the raw figures) and Markdown (the tables, knees and causes).
"""
import argparse
import bisect
import csv
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

GOAL_MISS_RATIO = 1e-4
GOAL_P9999_NS = 1_000_000


def run_k(bins, work, k, n, rate, cycles, phase, extra):
    """One launch of k arms; its figures."""
    out = work / f"n{n}-r{int(rate)}-k{k}-{phase}"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    cfg = out / "scenario.toml"
    subprocess.run(
        [str(bins / "arm-bench"), "scenario", "--n", str(n), "--rate", str(rate),
         "--duration-s", str(cycles / rate), "--out", str(cfg)],
        check=True,
    )
    if n == 2 and rate == 1000:
        # The paper's own arm and watchdog, as the main job runs it.
        cfg = None
    cmd = [str(bins / "arm-launch"), "--arms", str(k), "--ndo", "on", "--no-plots",
           "--cycles", str(cycles), "--out", str(out), "--domain", "benchk",
           "--tick-phase", phase] + (["--config", str(cfg)] if cfg else []) + extra
    # The host-pause witness on both cores, for the whole launch.
    seconds = 4 + 1.0 + 0.25 * k + cycles / rate + 0.05 * k
    witness = subprocess.Popen(
        [str(bins / "arm-bench"), "witness", "--seconds", f"{seconds:.1f}",
         "--result", str(out / "witness.json")],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.monotonic()
    with open(out / "launch.log", "w") as log:
        code = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT).returncode
    wall = time.monotonic() - t0
    witness.wait()
    gaps = {}
    if (out / "witness.json").exists():
        for c in json.loads((out / "witness.json").read_text())["per_core"]:
            gaps[c["cpu"]] = [(g["due_ns"], g["due_ns"] + g["late_ns"]) for g in c["gaps"]]
    arms = json.loads((out / "arms.json").read_text())["arms"] if (out / "arms.json").exists() else []
    jitter_f = out / "host_jitter.json"
    jitter = json.loads(jitter_f.read_text()) if jitter_f.exists() else None
    runs = [Path(a["out"]) / "ndo_on" for a in arms]
    ticks = [tick_instants(run) for run in runs]
    late = [late_starts(t) for t in ticks]
    per_arm = [arm_figures(run, a, gaps, ticks[i], sorted(
        t for j, b in enumerate(arms) if b["core"] == a["core"] for t in late[j]))
        for i, (run, a) in enumerate(zip(runs, arms))]
    steal = [a["steal_pct"] for a in per_arm if a.get("steal_pct") is not None]
    res = {
        "k": k, "n": n, "rate_hz": rate, "cycles": cycles, "tick_phase": phase,
        "exit_code": code, "wall_s": round(wall, 1), "arms": per_arm,
        "host": None if jitter is None else {
            "preflight_p99_us": jitter["late_p99_ns"] / 1e3,
            "preflight_p9999_us": jitter["late_p9999_ns"] / 1e3,
            "preflight_max_us": jitter["late_max_ns"] / 1e3,
            "witness_gaps": {c: len(v) for c, v in gaps.items()},
            "witness_max_us": max((b - a for v in gaps.values() for a, b in v), default=0) / 1e3,
            "steal_pct_during_run": max(steal) if steal else None,
        },
    }
    res["verdict"] = verdict(res)
    return res


def tick_instants(run):
    """Each row of the arm's timing.csv with the instant its tick was due on the grid
    (`CLOCK_MONOTONIC` ns), or nothing for a run off the grid."""
    try:
        grid = json.loads((run / "driver_summary.json").read_text()).get("tick_grid")
        with open(run / "timing.csv") as f:
            rows = list(csv.DictReader(f))
    except (OSError, ValueError):
        return []
    if not grid:
        return []
    period, late = grid["period_ns"], grid["late_start_periods"]
    return [(int(r["flags"]), grid["epoch_ns"] + (late + int(r["seq"])) * period, period)
            for r in rows]


def late_starts(ticks):
    """When the arm's ticks (`tick_instants`) started over a quarter period late (the row's
    host-late flag): its driver, the highest of the loop's processes on its core, was not
    run then."""
    return [t for flags, t, _ in ticks if flags & 8]


def witnessed(ticks, gaps, late):
    """The arm's misses (`ticks`: its `tick_instants`) the driver did not put on the host,
    split by who saw its core stop
    within a period of the tick (the interval [t_k - period, t_k + period]):
    - the witness: one of its wake-ups on the arm's core came over 200 µs late;
    - a driver: the arm's own driver at the tick before or after, or another arm's driver
      on the same core, started a tick over a quarter period late (`late`, sorted). The
      witness wakes once a millisecond, so a pause between two of its wake-ups, or shorter
      than its 200 µs, escapes it; the drivers on the core are more witnesses, at every
      tick of theirs. Nothing of the loop outranks a driver there but the other drivers,
      whose ticks are tens of microseconds, so a late start is the machine's. A miss right
      after a late tick is the host's too: the late tick's work pushed it back.
    Returns (by the witness, by a driver only)."""
    by_witness = by_driver = 0
    for flags, t, period in ticks:
        if not flags & 1 or flags & 8:
            continue
        lo, hi = t - period, t + period
        if any(a < hi and b > lo for a, b in gaps):
            by_witness += 1
        elif bisect.bisect_right(late, hi) > bisect.bisect_left(late, lo):
            by_driver += 1
    return by_witness, by_driver


def arm_figures(run, arm, gaps, ticks, late):
    """One arm's figures from its run folder; `ticks`: its `tick_instants`; `late`: the late
    tick starts of every arm on its core, its own included (sorted)."""
    f = {"name": arm["name"], "core": arm["core"], "phase_ns": arm["phase_ns"]}
    try:
        s = json.loads((run / "summary.json").read_text())
        d = json.loads((run / "driver_summary.json").read_text())
    except (OSError, ValueError) as e:
        f["error"] = f"no summary: {e}"
        return f
    lat = d["latency_ns"]["loop"]
    procs = s.get("processes") or {}
    rec = run / "record.json"
    grid = d.get("tick_grid") or {}
    seen = witnessed(ticks, gaps.get(arm["core"], []), late)
    f.update({
        "completed": s["completed"],
        "safe_stop": None if not s.get("safe_stop") else s["safe_stop"]["fault"],
        "cycles": d["cycles"],
        "p50_us": lat["p50_ns"] / 1e3, "p99_us": lat["p99_ns"] / 1e3,
        "p9999_us": lat["p9999_ns"] / 1e3, "max_us": lat["max_ns"] / 1e3,
        "misses": d["deadline_misses"], "misses_host": d["deadline_misses_host"],
        "misses_witnessed": seen[0], "misses_core_late": seen[1],
        "cpu_loop_pct": sum(p["cpu_pct"] for p in procs.values()),
        "cpu_by_process": {r: round(p["cpu_pct"], 2) for r, p in procs.items()},
        "cpu_recorder_pct": json.loads(rec.read_text())["cpu_pct"] if rec.exists() else None,
        "steal_pct": (s.get("host") or {}).get("steal_pct_during_run"),
        "tick_late_p50_us": d["latency_ns"]["tick_late"]["p50_ns"] / 1e3,
        "tick_late_p99_us": d["latency_ns"]["tick_late"]["p99_ns"] / 1e3,
        "late_start_periods": grid.get("late_start_periods"),
        "end_offset_us": None if "end_offset_ns" not in grid else grid["end_offset_ns"] / 1e3,
    })
    return f


def own_misses(a):
    """Misses neither the driver, the witness nor the core's late ticks put on the host. The
    driver's host count also covers misses its rows do not flag (a late return from its
    wait), so the others can overlap it: never below 0. (Reports from before the late
    ticks were counted have no `misses_core_late`.)"""
    return max(0, a["misses"] - a["misses_host"] - a["misses_witnessed"]
               - a.get("misses_core_late", 0))


def verdict(r):
    why = []
    if len(r["arms"]) != r["k"]:
        why.append(f"{len(r['arms'])} of {r['k']} arms reported")
    for a in r["arms"]:
        if "error" in a:
            why.append(f"{a['name']}: {a['error']}")
            continue
        if not a["completed"]:
            why.append(f"{a['name']}: did not complete ({a['safe_stop'] or 'no safe stop'})")
        own = own_misses(a)
        if own >= GOAL_MISS_RATIO * max(a["cycles"], 1):
            why.append(f"{a['name']}: {own} misses not caused by the host")
        if a["p9999_us"] * 1e3 >= GOAL_P9999_NS:
            why.append(f"{a['name']}: p99.99 {a['p9999_us']:.0f} us")
    return {"ok": not why, "why": why}


def sweep(bins, work, n, rate, ks, cycles, phase, extra, log):
    rows = []
    for k in ks:
        r = run_k(bins, work, k, n, rate, cycles, phase, extra)
        rows.append(r)
        worst = max((a.get("p9999_us", 0) for a in r["arms"]), default=0)
        log(f"n={n} rate={rate:.0f} k={k}: {'ok' if r['verdict']['ok'] else 'FAIL'} "
            f"worst p99.99 {worst:.0f} us {'; '.join(r['verdict']['why'][:3])}")
        if not r["verdict"]["ok"]:
            break
    return rows


def compute_per_cycle(bins, n):
    """The control cycle's compute in process (estimator + controller work, no IPC)."""
    p = subprocess.run([str(bins / "arm-bench"), "in-process", "--n", str(n), "--cycles", "50000",
                        "--cpu", "1"], capture_output=True, text=True, check=True)
    st = json.loads(p.stdout)["stats"]
    return {"n": n, "p50_us": st["p50_ns"] / 1e3, "p99_us": st["p99_ns"] / 1e3}


def lockstep(bins, work, cycles, log):
    """Lockstep throughput: one arm in its default (yield, one core), one arm with yield
    spread over both cores, and k arms side by side (each on its core) as a parameter sweep
    would run them; cycles per second from each driver's loop wall time."""
    rows = []
    variants = [("one arm, default (yield, same core)", ["--placement", "same-core"], None),
                ("one arm, yield spread over both cores", ["--placement", "spread"], None)]
    variants += [(f"{k} arms side by side, default each", [], k) for k in (2, 4)]
    for name, extra, k in variants:
        out = work / ("lockstep-" + name.split(",")[0].replace(" ", "-"))
        shutil.rmtree(out, ignore_errors=True)
        base = [str(bins / "arm-launch"), "--mode", "lockstep", "--ndo", "on", "--no-plots",
                "--no-record", "--cycles", str(cycles), "--out", str(out), "--domain", "benchl"]
        cmd = base + (["--arms", str(k)] if k else []) + extra
        with open(work / "lockstep.log", "a") as f:
            code = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT).returncode
        runs = sorted(out.glob("arm*/ndo_on")) if k else [out / "ndo_on"]
        per = []
        for r in runs:
            d = json.loads((r / "driver_summary.json").read_text())
            per.append(d["cycles"] / d["process"]["wall_s"])
        rows.append({"variant": name, "arms": k or 1, "exit_code": code,
                     "cycles_per_s_each": [round(x) for x in per],
                     "cycles_per_s_total": round(sum(per))})
        log(f"lockstep {name}: {round(sum(per))} cycles/s")
    return rows


# One-arm launches and bare rings at 1 kHz, alternating, for the CPU floor.
FLOOR_PAIRS = 3


def ring(bins, work, name, wait, cores, rate_hz, cycles, prios=(0, 0, 0), wake_ahead=False):
    """The bare three-process iceoryx2 ring (`arm-bench ring-stage`: the loop's services,
    payloads, doorbell and wait, forwarding only, no computing or logging) on `cores` (A, B,
    C) at `prios`: its cycles per second (wall time of the head) and its CPU, the three
    processes together in % of one core."""
    out = work / ("ring-" + name)
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    dom = f"benchr{os.getpid()}"
    stage = lambda r, c, p: [str(bins / "arm-bench"), "ring-stage", "--role", r,  # noqa: E731
                             "--domain", dom, "--wait", wait, "--cpu", str(c),
                             "--rt-priority", str(p), "--result", str(out / f"{r}.json")]
    with open(out / "stages.log", "w") as f:
        rest = [subprocess.Popen(stage(r, cores[i], prios[i]), stdout=f, stderr=subprocess.STDOUT)
                for i, r in ((1, "b"), (2, "c"))]
        time.sleep(0.5)
        head = stage("a", cores[0], prios[0]) + ["--rate-hz", str(rate_hz), "--cycles",
                                                  str(cycles), "--max-s", "120"]
        head += ["--wake-ahead"] if wake_ahead else []
        code = subprocess.run(head, stdout=f, stderr=subprocess.STDOUT).returncode
        for r in rest:
            r.wait(timeout=60)
    res = {r: json.loads((out / f"{r}.json").read_text()) for r in "abc"}
    a = res["a"]
    return {"exit_code": code, "cycles": a["cycles"],
            "cycles_per_s": a["cycles"] / a["cost"]["wall_s"],
            "cpu_pct": sum(res[r]["cost"]["cpu_pct"] for r in "abc"),
            "p50_us": a["loop_ns"]["p50_ns"] / 1e3}


def floors(bins, work, log):
    """What the loop's three processes cost with no work at all, measured in this run: the
    bare ring paced at 1 kHz as one arm runs (futex doorbell, one core, the launcher's
    SCHED_FIFO steps 20/21/22, the driver's ring ahead) for the CPU per arm; unpaced as
    lockstep runs (yield, ordinary scheduling), on one core and spread, for lockstep's
    ceiling; and the simulator in process (no hand-offs)."""
    f = {"pairs_1khz": []}
    for i in range(FLOOR_PAIRS):
        # Alternating, so that a host that changes over minutes moves both alike.
        arm = run_k(bins, work, 1, 2, 1000.0, 20000, "staggered", [])["arms"][0]
        bare = ring(bins, work, f"1khz-{i}", "futex", (0, 0, 0), 1000, 20000, (22, 20, 21), True)
        f["pairs_1khz"].append({"arm_cpu_pct": arm.get("cpu_loop_pct"),
                                "arm_cpu_by_process": arm.get("cpu_by_process"),
                                "ring_cpu_pct": bare["cpu_pct"], "ring_p50_us": bare["p50_us"],
                                "arm_p50_us": arm.get("p50_us")})
    f["lockstep_one_core"] = ring(bins, work, "ls-one", "yield", (0, 0, 0), 0, 200000)
    f["lockstep_spread"] = ring(bins, work, "ls-spread", "yield", (0, 1, 0), 0, 200000)
    p = subprocess.run([str(bins / "arm-bench"), "sim", "--cycles", "100000", "--cpu", "0"],
                       capture_output=True, text=True, check=True)
    f["in_process_cycles_per_s"] = json.loads(p.stdout)["cycles_per_s"]
    ring_cpu = statistics.median(x["ring_cpu_pct"] for x in f["pairs_1khz"])
    log(f"floors: ring at 1 kHz {ring_cpu:.2f} % CPU; unpaced ring "
        f"{f['lockstep_one_core']['cycles_per_s']:.0f} / {f['lockstep_spread']['cycles_per_s']:.0f} "
        f"cycles/s; in process {f['in_process_cycles_per_s']:.0f}")
    return f


def ab(before, after, work, ks, pairs, cycles, log):
    """Cost per arm of two builds side by side: for each k, `pairs` launches of each build,
    alternating which goes first, same scenario, same placement."""
    rows = []
    for k in ks:
        for i in range(pairs):
            order = [("before", before), ("after", after)]
            for side, bins in order if i % 2 == 0 else order[::-1]:
                r = run_k(bins, work / side, k, 2, 1000.0, cycles, "staggered", [])
                arms = [a for a in r["arms"] if "error" not in a]
                row = {"k": k, "pair": i, "side": side, "bins": str(bins),
                       "exit_code": r["exit_code"], "verdict": r["verdict"],
                       "cpu_per_arm_pct": statistics.mean(a["cpu_loop_pct"] for a in arms),
                       "recorder_per_arm_pct": statistics.mean(
                           a["cpu_recorder_pct"] for a in arms if a["cpu_recorder_pct"] is not None),
                       "p50_us": max(a["p50_us"] for a in arms),
                       "p9999_us": max(a["p9999_us"] for a in arms),
                       "misses_not_host": sum(own_misses(a) for a in arms),
                       "tick_late_p50_us": statistics.median(a["tick_late_p50_us"] for a in arms),
                       "tick_late_p99_us": max(a["tick_late_p99_us"] for a in arms),
                       "host": r["host"]}
                rows.append(row)
                log(f"ab k={k} pair {i} {side}: {row['cpu_per_arm_pct']:.2f} % per arm")
    return rows


def render_ab(rep):
    m = rep["machine"]
    out = ["# Cost per arm: two builds side by side", "",
           f"{m['cores']} × {m['cpu']}, kernel {m['kernel']}, {m['date']}. `scripts/bench.sh arms "
           f"--ab-before DIR`: `arm-launch --arms K` (release, realtime, NDO on, default "
           f"placement, recorder on, {rep['cycles']} cycles per arm at 1 kHz) from each folder "
           "of binaries, alternating which runs first. CPU per arm: the mean over the arms of "
           "their three loop processes, % of one core; latencies in µs, the worst arm's; tick "
           "late: how late the driver's tick began (p50 the arms' median, p99 the worst arm's).",
           "", f"before: `{rep['before']}`; after: `{rep['after']}`.", "",
           "| k | pair | build | CPU per arm [%] | recorder per arm [%] | p50 | p99.99 | misses "
           "not host | tick late p50 / p99 | host preflight p99.99 | verdict |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rep["runs"]:
        h = r["host"] or {}
        out.append(f"| {r['k']} | {r['pair'] + 1} | {r['side']} | {r['cpu_per_arm_pct']:.2f} | "
                   f"{r['recorder_per_arm_pct']:.2f} | {r['p50_us']:.1f} | {r['p9999_us']:.0f} | "
                   f"{r['misses_not_host']} | {r['tick_late_p50_us']:.1f} / "
                   f"{r['tick_late_p99_us']:.0f} | {h.get('preflight_p9999_us', float('nan')):.0f} | "
                   f"{r['verdict']['ok'] and 'ok' or 'fails'} |")
    out += ["", "| k | build | CPU per arm, median [%] | p99.99, median | tick late p50, median |",
            "|---|---|---|---|---|"]
    for k in sorted({r["k"] for r in rep["runs"]}):
        for side in ("before", "after"):
            rs = [r for r in rep["runs"] if r["k"] == k and r["side"] == side]
            med = lambda key: statistics.median(r[key] for r in rs)  # noqa: E731
            out.append(f"| {k} | {side} | **{med('cpu_per_arm_pct'):.2f}** | "
                       f"{med('p9999_us'):.0f} | {med('tick_late_p50_us'):.1f} |")
    return "\n".join(out) + "\n"


def measure_lockstep(report, bins, work, log):
    """Lockstep throughput and the floors, in one go, stamped."""
    report["lockstep"] = lockstep(bins, work, 100000, log)
    report["floors"] = floors(bins, work, log)
    report["lockstep_machine"] = machine()


def write_report(out, report, render_md):
    """The report as JSON at `out`, its Markdown next to it (printed too)."""
    out.write_text(json.dumps(report, indent=1))
    out.with_suffix(".md").write_text(render_md(report))
    print(out.with_suffix(".md").read_text())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", required=True, type=Path)
    ap.add_argument("--work", required=True, type=Path)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--cycles", type=int, default=20000)
    ap.add_argument("--ks", default="1,2,4,6,8,10,12,14,16")
    ap.add_argument("--links", default="2,4,7,16")
    ap.add_argument("--rates", default="1000,2000,5000,10000")
    ap.add_argument("--section-cycles", type=int, default=10000,
                    help="cycles per arm in the links and rate sections (at their rate)")
    ap.add_argument("--phases", default="staggered,aligned",
                    help="tick phases compared at 1 kHz, n = 2")
    ap.add_argument("--render-only", action="store_true",
                    help="rewrite the Markdown of an existing --out report")
    ap.add_argument("--lockstep-only", action="store_true",
                    help="only the lockstep section, added to an existing --out report")
    ap.add_argument("--update", action="store_true",
                    help="re-measure only the --phases given (and, with --links 2, lockstep "
                         "and the floors) in an existing --out report, keeping the rest")
    ap.add_argument("--ab-before", type=Path,
                    help="only the cost per arm of this folder's binaries against --bin's, "
                         "side by side (writes --out)")
    ap.add_argument("--ab-ks", default="1,8")
    ap.add_argument("--ab-pairs", type=int, default=3)
    a = ap.parse_args()
    ks = [int(x) for x in a.ks.split(",")]
    log = lambda m: print(f"bench arms: {m}", file=sys.stderr, flush=True)  # noqa: E731
    a.work.mkdir(parents=True, exist_ok=True)
    if a.render_only:
        report = json.loads(a.out.read_text())
        a.out.with_suffix(".md").write_text(render(report))
        print(a.out.with_suffix(".md").read_text())
        return
    if a.ab_before:
        if a.out.name == "arms.json":
            # scripts/bench.sh passes the scale report's path: the comparison goes next to it.
            a.out = a.out.with_name("arms-ab.json")
        report = {"machine": machine(), "cycles": a.cycles, "before": str(a.ab_before),
                  "after": str(a.bin),
                  "runs": ab(a.ab_before, a.bin, a.work, [int(x) for x in a.ab_ks.split(",")],
                             a.ab_pairs, a.cycles, log)}
        write_report(a.out, report, render_ab)
        return
    if a.lockstep_only:
        report = json.loads(a.out.read_text())
        measure_lockstep(report, a.bin, a.work, log)
        write_report(a.out, report, render)
        return
    report = {"goal": {"miss_ratio_not_host": GOAL_MISS_RATIO, "p9999_us": GOAL_P9999_NS / 1e3},
              "machine": machine(), "cycles": a.cycles, "arms": {}, "links": [], "rates": []}
    if a.update and a.out.exists():
        # Re-measure the sections asked for; keep the others, each with its own stamp.
        old = json.loads(a.out.read_text())
        stamps = old.setdefault("stamps", {})
        for key in list(old["arms"]):
            stamps.setdefault(f"arms/{key}", old["machine"])
        stamps.setdefault("links", old["machine"])
        stamps.setdefault("rates", old["machine"])
        report = old
    for phase in a.phases.split(","):
        report["arms"][phase] = sweep(a.bin, a.work, 2, 1000.0, ks, a.cycles, phase, [], log)
        report.setdefault("stamps", {})[f"arms/{phase}"] = machine()
    if a.update and not any(int(x) != 2 for x in a.links.split(",")):
        measure_lockstep(report, a.bin, a.work, log)
        write_report(a.out, report, render)
        return
    report["links"], report["rates"] = [], []
    for n in [int(x) for x in a.links.split(",") if int(x) != 2]:
        report["links"].append(
            {"n": n, "compute": compute_per_cycle(a.bin, n),
             "runs": sweep(a.bin, a.work, n, 1000.0, ks, a.section_cycles, "staggered", [], log)})
    report["links"].insert(0, {"n": 2, "compute": compute_per_cycle(a.bin, 2), "runs": None})
    for rate in [float(x) for x in a.rates.split(",") if float(x) != 1000.0]:
        cycles = int(a.section_cycles * rate / 1000.0)
        report["rates"].append(
            {"rate_hz": rate,
             "runs": sweep(a.bin, a.work, 2, rate, ks, cycles, "staggered", [], log)})
    report["lockstep"] = lockstep(a.bin, a.work, 100000, log)
    report["floors"] = floors(a.bin, a.work, log)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(report, indent=1))
    md = a.out.with_suffix(".md")
    md.write_text(render(report))
    log(f"wrote {a.out} and {md}")
    print(md.read_text())


def worst(r, key):
    return max((a[key] for a in r["arms"] if key in a), default=float("nan"))


def core_loads(r):
    """Per core: arms on it, and their loop and recorder CPU [% of a core]."""
    loads = {}
    for a in r["arms"]:
        if "error" in a:
            continue
        c = loads.setdefault(a["core"], {"arms": 0, "loop": 0.0, "recorders": 0.0})
        c["arms"] += 1
        c["loop"] += a["cpu_loop_pct"]
        c["recorders"] += a["cpu_recorder_pct"] or 0.0
    return loads


def row(r, lead):
    arms = [a for a in r["arms"] if "error" not in a]
    cyc = sum(a["cycles"] for a in arms) or 1
    own = sum(own_misses(a) for a in arms)
    host = sum(a["misses"] for a in arms) - own
    ratio = max((own_misses(a) / max(a["cycles"], 1) for a in arms), default=0)
    cpu = statistics.mean(a["cpu_loop_pct"] for a in arms) if arms else float("nan")
    rec = [a["cpu_recorder_pct"] for a in arms if a["cpu_recorder_pct"] is not None]
    per_core = max((c["arms"] for c in core_loads(r).values()), default=0)
    h = r["host"] or {}
    cells = lead + [
        str(r["k"]), str(per_core),
        f"{worst(r, 'p50_us'):.1f}", f"{worst(r, 'p99_us'):.1f}", f"{worst(r, 'p9999_us'):.1f}",
        f"{worst(r, 'max_us'):.0f}",
        f"{own} / {host}", f"{ratio:.1e}" if ratio else "0",
        f"{cpu:.2f}", f"{statistics.mean(rec):.2f}" if rec else "–",
        f"{h.get('preflight_p9999_us', float('nan')):.0f} / {h.get('preflight_max_us', float('nan')):.0f}",
        f"{sum(h.get('witness_gaps', {}).values())} / {h.get('witness_max_us', float('nan')):.0f}",
        "–" if h.get("steal_pct_during_run") is None else f"{h['steal_pct_during_run']:.2f}",
        "ok" if r["verdict"]["ok"] else "**fails**: " + "; ".join(r["verdict"]["why"][:2]),
    ]
    del cyc
    return "| " + " | ".join(cells) + " |"


HEAD = ("k | arms per core | p50 | p99 | p99.99 | max | misses not host / host (all arms) | "
        "worst arm's misses not host per cycle | CPU per arm [%] | recorder per arm [%] | "
        "host preflight p99.99 / max | witness: core pauses > 200 µs / longest | steal [%] | "
        "verdict")


def knee(rows):
    """The first k whose worst p99.99 is over twice k = 1's, or that fails; and why."""
    if not rows:
        return None
    if not rows[0]["verdict"]["ok"]:
        return {"k": 1, "cause": "one arm already misses the goal: " + "; ".join(
            rows[0]["verdict"]["why"][:2])}
    base = worst(rows[0], "p9999_us")
    for r in rows[1:]:
        if not r["verdict"]["ok"] or worst(r, "p9999_us") > 2 * base:
            return {"k": r["k"], "cause": cause(r, base)}
    return {"k": None, "cause": f"none up to k = {rows[-1]['k']}: every k met the goal"}


def cause(r, base):
    loads = core_loads(r)
    busiest = max(loads.values(), key=lambda c: c["loop"] + c["recorders"]) if loads else None
    h = r["host"] or {}
    parts = []
    if busiest:
        parts.append(f"busiest core {busiest['loop'] + busiest['recorders']:.0f} % loaded "
                     f"({busiest['arms']} arms: loops {busiest['loop']:.0f} %, recorders "
                     f"{busiest['recorders']:.0f} %)")
    w = worst(r, "p9999_us")
    hp = h.get("preflight_p9999_us")
    load = busiest["loop"] + busiest["recorders"] if busiest else 0
    stopped = [a["name"] for a in r["arms"] if not a.get("completed", False)]
    if load >= 70:
        parts.append("the core is nearly saturated: the arms' hand-offs and the host's pauses "
                     "no longer fit between the ticks"
                     + (f" ({', '.join(stopped[:4])} stopped safe)" if stopped else ""))
    elif hp is not None and w <= 1.5 * hp:
        parts.append(f"worst p99.99 {w:.0f} µs is within 1.5x of the host's own p99.99 "
                     f"({hp:.0f} µs): host pauses")
    else:
        parts.append(f"worst p99.99 {w:.0f} µs against {base:.0f} µs for one arm"
                     + (f" and the host's {hp:.0f} µs" if hp is not None else "")
                     + ": the arms' hand-offs queue behind each other on a core")
    if not r["verdict"]["ok"]:
        parts.append("fails: " + "; ".join(r["verdict"]["why"][:3]))
    return "; ".join(parts)


def section(title, rows, lead_head="", lead=()):
    out = [f"### {title}", ""]
    out.append("| " + (lead_head + " | " if lead_head else "") + HEAD + " |")
    out.append("|" + "---|" * (HEAD.count("|") + 1 + (1 if lead_head else 0)))
    for r in rows:
        out.append(row(r, list(lead)))
    k = knee(rows)
    if k:
        out += ["", f"Knee: {'k = ' + str(k['k']) if k['k'] else 'none'}. {k['cause']}."]
    return out + [""]


def render(rep):
    m = rep["machine"]
    out = [
        "# Several arms on one machine",
        "",
        f"{m['cores']} × {m['cpu']}, kernel {m['kernel']}, commit {m['commit']}, {m['date']}. "
        "`scripts/bench.sh arms`: one `arm-launch --arms K` per row (release, realtime, NDO on, "
        "default placement: each arm's driver, estimator and controller on one core, arms "
        "alternating cores, recorder on the other core). Latencies in µs over every arm's "
        "cycles, the worst arm's figure shown (loop: sample published → command received by "
        "the driver). CPU: the arm's three loop processes, % of one core. Host: the launch's "
        "own preflight over both cores just before the arms started; the witness "
        "(`arm-bench witness`: one SCHED_FIFO 99 thread per core waking every 1 ms, above "
        "every loop process) during the run, its wake-ups later than 200 µs, when the core ran "
        "nothing at all; and the steal during the run. A miss is the host's when its driver "
        "found its own tick or wait late (the driver's count), or when, within a period of "
        "that tick, the witness saw its core stop or a driver on its core (its own at the "
        "tick before or after, or another arm's) started a tick over a quarter period late "
        "(the witness wakes once a millisecond, and a pause between two of its wake-ups "
        "escapes it; the drivers, above every other loop process, see the core at each "
        "of their ticks). Goal per arm: misses not caused by the host < 1e-4 of its "
        "cycles, p99.99 < 1 ms.",
        "",
    ]
    stamps = rep.get("stamps") or {}
    stamp = lambda key: (f" (commit {stamps[key]['commit']}, {stamps[key]['date']})"  # noqa: E731
                         if key in stamps and stamps[key] != rep["machine"] else "")
    for phase, rows in rep["arms"].items():
        out += section(f"Arms at 1 kHz, two links, {phase} ticks ({rep['cycles']} cycles per arm)"
                       + stamp(f"arms/{phase}"), rows)
    comp = {c["n"]: c["compute"] for c in rep["links"]}
    out += ["### Links per arm at 1 kHz", "",
            "| n | compute per cycle in process p50 / p99 [µs] |", "|---|---|"]
    for n, c in sorted(comp.items()):
        out.append(f"| {n} | {c['p50_us']:.2f} / {c['p99_us']:.2f} |")
    out.append("")
    for c in rep["links"]:
        if c["runs"]:
            out += section(f"{c['n']} links per arm, 1 kHz, staggered" + stamp("links"),
                           c["runs"])
    for r in rep["rates"]:
        out += section(f"{r['rate_hz'] / 1000:.0f} kHz, two links, staggered" + stamp("rates"),
                       r["runs"])
    if rep.get("lockstep"):
        lm = rep.get("lockstep_machine")
        when = f" (commit {lm['commit']}, {lm['date']})" if lm and lm != rep["machine"] else ""
        out += ["### Lockstep throughput (paper scenario, 100,000 cycles per arm)" + when, "",
                "| variant | cycles/s per arm | cycles/s, all arms |", "|---|---|---|"]
        for r in rep["lockstep"]:
            each = ", ".join(f"{x:,}" for x in r["cycles_per_s_each"])
            out.append(f"| {r['variant']} | {each} | {r['cycles_per_s_total']:,} |")
        out.append("")
    if rep.get("floors"):
        out += floors_section(rep)
    return "\n".join(out) + "\n"


def floors_section(rep):
    """The floor tables: one arm against the bare ring at 1 kHz, and lockstep's ceiling."""
    f, m = rep["floors"], rep.get("lockstep_machine") or rep["machine"]
    pairs = f["pairs_1khz"]
    med = lambda key: statistics.median(x[key] for x in pairs if x[key] is not None)  # noqa: E731
    arm, bare = med("arm_cpu_pct"), med("ring_cpu_pct")
    out = ["### The floor: the three processes with no work, same run", "",
           f"Commit {m['commit']}, {m['date']}. The bare ring is `arm-bench ring-stage`: three "
           "processes with the loop's services, payloads, doorbell and wait strategy that only "
           "forward the samples (no simulation, estimation, control, checks or logs). At 1 kHz "
           "it runs as one arm does (futex doorbell, all on core 0, SCHED_FIFO 22/20/21, the "
           "driver's ring ahead), alternating with a one-arm launch; CPU of the three "
           "processes in % of one core.", "",
           "| pair | one arm: CPU of its loop (driver / estimator / controller) | bare ring: CPU "
           "| one arm: loop p50 [µs] | bare ring: p50 [µs] |", "|---|---|---|---|---|"]
    for i, x in enumerate(pairs):
        by = x.get("arm_cpu_by_process") or {}
        parts = " / ".join(f"{by[r]:.2f}" for r in ("driver", "estimator", "controller") if r in by)
        out.append(f"| {i + 1} | {x['arm_cpu_pct']:.2f} ({parts}) | {x['ring_cpu_pct']:.2f} | "
                   f"{x['arm_p50_us']:.1f} | {x['ring_p50_us']:.1f} |")
    out += [f"| **median** | **{arm:.2f}** | **{bare:.2f}** | {med('arm_p50_us'):.1f} | "
            f"{med('ring_p50_us'):.1f} |", "",
            f"The hand-offs alone (timer wake, three doorbell wakes and context switches, "
            f"iceoryx2's loan, send and receive) cost {bare:.2f} % of a core at 1 kHz, "
            f"{100 * bare / arm:.0f} % of the arm's {arm:.2f} %; everything the arm computes, "
            f"checks and logs costs the other {arm - bare:.2f} points.", ""]
    ls = next((r for r in rep.get("lockstep") or [] if r["arms"] == 1), None)
    one, spread = f["lockstep_one_core"], f["lockstep_spread"]
    out += ["| unpaced, as fast as it goes | cycles/s |", "|---|---|"]
    if ls:
        out.append(f"| lockstep, {ls['variant']} (above) | {ls['cycles_per_s_total']:,} |")
    out += [f"| bare ring, yield, ordinary scheduling, one core | {one['cycles_per_s']:,.0f} |",
            f"| bare ring, yield, spread over both cores (A, C on 0, B on 1) | "
            f"{spread['cycles_per_s']:,.0f} |",
            f"| simulator in process (no hand-offs) | {f['in_process_cycles_per_s']:,.0f} |", ""]
    if ls:
        out += [f"Lockstep reaches {100 * ls['cycles_per_s_total'] / one['cycles_per_s']:.0f} % "
                f"of the bare ring on its core. Three processes that hand a sample on per stage "
                f"cannot cycle faster than the bare ring: that is lockstep's floor here; the "
                f"in-process simulator does without the hand-offs.", ""]
    return out


def machine():
    cpu = ""
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            cpu = line.split(":", 1)[1].strip()
            break
    rev = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], capture_output=True,
                         text=True).stdout.strip()
    return {"cpu": cpu, "cores": os.cpu_count(), "kernel": os.uname().release, "commit": rev,
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}


if __name__ == "__main__":
    main()
