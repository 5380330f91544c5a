//! The Markdown rendering of a report, one function per section.

use std::fmt::Write as _;

use super::{
    allocs_s, baseline, divf, find_loop, floor, pct, rate_s, ratio_s, row_stats, sci, sweep_rate,
    us, BASELINES,
};
use crate::run::{names, Report, Run};

/// The report as Markdown: one section after the other.
pub fn markdown(rep: &Report) -> String {
    let mut s = String::new();
    let rate0 = sweep_rate(rep);
    header(rep, &mut s);
    sweep(rep, &mut s, rate0);
    rates(rep, &mut s);
    baselines(rep, &mut s);
    side_by_side(rep, &mut s);
    onlookers(rep, &mut s);
    floor::section(rep, &mut s);
    ratios(rep, &mut s, rate0);
    hops(rep, &mut s, rate0);
    scaling(rep, &mut s, rate0);
    lockstep(rep, &mut s);
    allocations(rep, &mut s, rate0);
    alloc_probe(rep, &mut s);
    goals_table(rep, &mut s);
    recommendation(rep, &mut s);
    warnings(rep, &mut s);
    s
}

/// Title, machine and how to read the tables.
fn header(rep: &Report, s: &mut String) {
    let m = &rep.machine;
    let _ = writeln!(s, "# arm-bench results\n");
    let _ = writeln!(
        s,
        "Machine: {} × {} ({}), kernel {}, {}; binaries: {} build; load {} → {}; host steal over the run {} %. Total {:.0} s.\n",
        m.cores,
        m.cpu_model,
        m.os,
        m.kernel,
        m.rustc.as_deref().unwrap_or("rustc ?"),
        m.build_profile,
        m.load_avg_start,
        m.load_avg_end,
        pct(m.host_steal_pct),
        rep.total_wall_s
    );
    let _ = writeln!(
        s,
        "Launcher default: `--wait {} --placement {}` (rows marked **default**). Latencies in µs; loop = sensor sample k published → command k received by the plant. CPU in % of one core, all processes of the row together. Allocations per cycle: driver / estimator / controller (loop) or per stage.\n",
        rep.launcher_default.get("strategy").map_or("?", String::as_str),
        rep.launcher_default.get("placement").map_or("?", String::as_str)
    );
}

/// A loop row's first cells: configuration (and rate), cycles, percentiles, miss ratios
/// and CPU.
fn loop_cells(r: &Run, with_rate: bool) -> String {
    let rate = if with_rate {
        format!(" {} |", rate_s(r.rate_hz))
    } else {
        String::new()
    };
    format!(
        "| {}{} | {} |{rate} {} | {} {} | {} | {} | {} |",
        r.strategy,
        if r.default { " **default**" } else { "" },
        r.placement,
        r.cycles,
        row_stats(r),
        sci(r.deadline_miss_ratio),
        sci(r.deadline_miss_ratio_excl_host),
        sci(r.deadline_miss_ratio_strict),
        pct(r.cpu_pct),
    )
}

/// The strategy × placement sweep at the first rate, with each configuration's ring.
fn sweep(rep: &Report, s: &mut String, rate0: Option<f64>) {
    let _ = writeln!(
        s,
        "## Closed loop: wait strategy × placement at {}, n = 2\n",
        rate_s(rate0)
    );
    let _ = writeln!(s, "| strategy | placement | cycles | p50 | p90 | p99 | p99.9 | p99.99 | max | miss ratio | miss excl. host | strict miss | CPU % | ring p50 | loop/ring p50 | ring CPU % | allocs/cycle |");
    let _ = writeln!(
        s,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for r in rep
        .runs
        .iter()
        .filter(|r| r.name == names::LOOP && r.n_links == Some(2) && r.same_rate(rate0))
    {
        let ring = baseline(&rep.runs, r, names::ICEORYX2_RING);
        let _ = writeln!(
            s,
            "{} {} | {} | {} | {} |",
            loop_cells(r, false),
            us(ring.and_then(|b| b.p50_ns)),
            ratio_s(r.ratio_to.get(names::ICEORYX2_RING).and_then(|x| x.p50)),
            pct(ring.and_then(|b| b.cpu_pct)),
            allocs_s(r)
        );
    }
}

/// Every configuration run at more than one rate.
fn rates(rep: &Report, s: &mut String) {
    let _ = writeln!(s, "\n## Closed loop at each rate, n = 2\n");
    let _ = writeln!(s, "| strategy | placement | rate | cycles | p50 | p90 | p99 | p99.9 | p99.99 | max | miss ratio | miss excl. host | strict miss | CPU % | ring p50 | ring p99.99 | ring strict miss |");
    let _ = writeln!(
        s,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    let mut rate_rows: Vec<&Run> = rep
        .runs
        .iter()
        .filter(|r| r.name == names::LOOP && r.n_links == Some(2))
        .filter(|r| {
            rep.runs
                .iter()
                .filter(|o| {
                    o.name == names::LOOP && o.n_links == Some(2) && o.is(&r.strategy, &r.placement)
                })
                .count()
                > 1
        })
        .collect();
    rate_rows.sort_by(|a, b| {
        (b.default, &a.strategy, &a.placement)
            .cmp(&(a.default, &b.strategy, &b.placement))
            .then(
                a.rate_hz
                    .partial_cmp(&b.rate_hz)
                    .unwrap_or(std::cmp::Ordering::Equal),
            )
    });
    for r in rate_rows {
        let ring = baseline(&rep.runs, r, names::ICEORYX2_RING);
        let _ = writeln!(
            s,
            "{} {} | {} | {} |",
            loop_cells(r, true),
            us(ring.and_then(|b| b.p50_ns)),
            us(ring.and_then(|b| b.p9999_ns)),
            sci(ring.and_then(|b| b.deadline_miss_ratio_strict)),
        );
    }
}

/// The baseline entries, and the host's jitter in a sentence.
fn baselines(rep: &Report, s: &mut String) {
    let _ = writeln!(s, "\n## Baselines (same run)\n");
    let _ = writeln!(s, "| name | strategy | placement | rate | n | cycles | p50 | p90 | p99 | p99.9 | p99.99 | max | miss ratio | CPU % | allocs/cycle |");
    let _ = writeln!(
        s,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for r in rep
        .runs
        .iter()
        .filter(|r| BASELINES.contains(&r.name.as_str()))
    {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} {} | {} | {} |",
            r.name,
            r.strategy,
            r.placement,
            rate_s(r.rate_hz),
            r.n_links.map_or("–".into(), |n| n.to_string()),
            r.cycles,
            row_stats(r),
            sci(r.deadline_miss_ratio),
            pct(r.cpu_pct),
            allocs_s(r)
        );
    }
    if let Some(j) = rep.runs.iter().find(|r| r.name == names::HOST_JITTER) {
        let _ = writeln!(
            s,
            "\nHost jitter: gaps > 100 µs: {}; stolen % per core: {}; host_jitter's miss ratio = gaps ≥ one period per period spun.",
            j.extra.get("gaps_over_100us").map_or("–".into(), |v| v.to_string()),
            j.extra.get("stolen_pct").map_or("–".into(), |v| v.to_string())
        );
    }
}

/// The side-by-side pairs: the default loop and the UDS ring, alternating.
fn side_by_side(rep: &Report, s: &mut String) {
    let pairs = super::goals::side_by_side(rep);
    if pairs.is_empty() {
        return;
    }
    let _ = writeln!(
        s,
        "\n## Side by side: the default loop and the UDS ring, alternating (core 0, 1 kHz)\n"
    );
    let _ = writeln!(
        s,
        "Each pair runs the loop, then the ring, {} cycles each; the loop-vs-UDS goals take the median over the pairs.\n",
        pairs[0].0.cycles
    );
    let _ = writeln!(s, "| pair | loop p50 | UDS p50 | loop / UDS | loop p99.99 | UDS p99.99 | loop misses (host) | loop CPU % | UDS CPU % | CPU difference |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
    for (l, u) in pairs {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} ({}) | {} | {} | {} |",
            l.pair.unwrap_or(0) + 1,
            us(l.p50_ns),
            us(u.p50_ns),
            ratio_s(super::div(l.p50_ns, u.p50_ns)),
            us(l.p9999_ns),
            us(u.p9999_ns),
            l.deadline_misses.map_or("–".into(), |m| m.to_string()),
            l.deadline_misses_host.map_or("–".into(), |m| m.to_string()),
            pct(l.cpu_pct),
            pct(u.cpu_pct),
            l.cpu_pct
                .zip(u.cpu_pct)
                .map_or("–".into(), |(a, b)| format!("{:+.1}", a - b))
        );
    }
}

/// The onlooker pairs: the default loop alone, then with the recorder and `arm-top`.
fn onlookers(rep: &Report, s: &mut String) {
    let pairs = super::goals::onlooker_pairs(rep);
    if pairs.is_empty() {
        return;
    }
    let _ = writeln!(
        s,
        "\n## Watched: the default loop alone and with the recorder and arm-top attached, alternating (core 0, 1 kHz)\n"
    );
    let _ = writeln!(
        s,
        "Each pair runs the loop alone, then with `arm-record` (core 1) and `arm-top` (in a tmux pane, core 1) attached for the whole run, {} cycles each. CPU is the loop's three processes only.\n",
        pairs[0].0.cycles
    );
    let _ = writeln!(s, "| pair | alone p50 | watched p50 | watched / alone | alone p99.99 | watched p99.99 | misses alone / watched | CPU % alone | CPU % watched | arm-top attached |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
    for (a, w) in pairs {
        let misses = |r: &Run| r.deadline_misses.map_or("–".into(), |m| m.to_string());
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} / {} | {} | {} | {} |",
            a.pair.unwrap_or(0) + 1,
            us(a.p50_ns),
            us(w.p50_ns),
            ratio_s(super::div(w.p50_ns, a.p50_ns)),
            us(a.p9999_ns),
            us(w.p9999_ns),
            misses(a),
            misses(w),
            pct(a.cpu_pct),
            pct(w.cpu_pct),
            if w.extra.get("monitor").and_then(|v| v.as_bool()) == Some(true) {
                "yes"
            } else {
                "no"
            }
        );
    }
}

/// Loop / baseline ratios of the default and the low-latency configuration.
fn ratios(rep: &Report, s: &mut String, rate0: Option<f64>) {
    let _ = writeln!(s, "\n## Loop / baseline ratios at {}\n", rate_s(rate0));
    let _ = writeln!(
        s,
        "| loop config | baseline | p50 | p99 | p99.99 | miss ratio | CPU |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    let mut shown = Vec::new();
    if let Some(d) = rep
        .runs
        .iter()
        .find(|r| r.name == names::LOOP && r.default && r.same_rate(rate0))
    {
        shown.push(d);
    }
    if let Some(rec) = rep.recommendation.get("low_latency") {
        if let Some(l) = find_loop(rep, &rec.strategy, &rec.placement, rate0.unwrap_or(1000.0)) {
            if !shown.iter().any(|x| x.is(&l.strategy, &l.placement)) {
                shown.push(l);
            }
        }
    }
    for l in shown {
        for (b, r) in &l.ratio_to {
            let _ = writeln!(
                s,
                "| {} + {} | {} | {} | {} | {} | {} | {} |",
                l.strategy,
                l.placement,
                b,
                ratio_s(r.p50),
                ratio_s(r.p99),
                ratio_s(r.p9999),
                ratio_s(r.deadline_miss),
                ratio_s(r.cpu)
            );
        }
    }
}

/// Hop latencies, compute times and CPU per process of the loop and ring entries.
fn hops(rep: &Report, s: &mut String, rate0: Option<f64>) {
    let _ = writeln!(
        s,
        "\n## Hops and compute at {} (p50 / p99 / p99.99 µs)\n",
        rate_s(rate0)
    );
    let _ = writeln!(s, "| config | driver→estimator | estimator→controller | controller→driver | estimator compute | controller compute | CPU driver / est / ctl % |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    let three = |st: Option<&crate::stats::LatencySummary>| {
        st.map_or("–".into(), |x| {
            format!(
                "{} / {} / {}",
                us(Some(x.p50_ns)),
                us(Some(x.p99_ns)),
                us(Some(x.p9999_ns))
            )
        })
    };
    for r in rep
        .runs
        .iter()
        .filter(|r| {
            (r.name == names::LOOP || r.name == names::ICEORYX2_RING) && r.n_links != Some(3)
        })
        .filter(|r| r.same_rate(rate0) && r.n_links.unwrap_or(2) == 2)
    {
        let cpu = ["driver", "estimator", "controller", "a", "b", "c"]
            .iter()
            .filter_map(|k| r.cpu_pct_by_process.get(*k))
            .map(|v| format!("{v:.1}"))
            .collect::<Vec<_>>()
            .join(" / ");
        let _ = writeln!(
            s,
            "| {} {} + {} | {} | {} | {} | {} | {} | {} |",
            r.name,
            r.strategy,
            r.placement,
            three(r.hops.get("driver_to_estimator")),
            three(r.hops.get("estimator_to_controller")),
            three(r.hops.get("controller_to_driver")),
            three(r.compute.get("estimator")),
            three(r.compute.get("controller")),
            cpu
        );
    }
}

/// The default configuration and the in-process compute for each number of links.
fn scaling(rep: &Report, s: &mut String, rate0: Option<f64>) {
    let _ = writeln!(
        s,
        "\n## Scaling with the number of links (default configuration, {})\n",
        rate_s(rate0)
    );
    let _ = writeln!(s, "| n | loop p50 | loop p99 | loop p99.99 | miss ratio | CPU % | estimator compute p50 / p99 | controller compute p50 / p99 | in-process compute p50 / p99 / p99.9 | in-process allocs/cycle |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
    let mut ns: Vec<usize> = rep.runs.iter().filter_map(|r| r.n_links).collect();
    ns.sort_unstable();
    ns.dedup();
    for n in ns {
        let l = rep.runs.iter().find(|r| {
            r.name == names::LOOP && r.default && r.n_links == Some(n) && r.same_rate(rate0)
        });
        let c = rep
            .runs
            .iter()
            .find(|r| r.name == names::IN_PROCESS && r.n_links == Some(n));
        if l.is_none() && c.is_none() {
            continue;
        }
        let two = |st: Option<&crate::stats::LatencySummary>| {
            st.map_or("–".into(), |x| {
                format!("{} / {}", us(Some(x.p50_ns)), us(Some(x.p99_ns)))
            })
        };
        let _ = writeln!(
            s,
            "| {n} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            us(l.and_then(|l| l.p50_ns)),
            us(l.and_then(|l| l.p99_ns)),
            us(l.and_then(|l| l.p9999_ns)),
            sci(l.and_then(|l| l.deadline_miss_ratio)),
            pct(l.and_then(|l| l.cpu_pct)),
            two(l.and_then(|l| l.compute.get("estimator"))),
            two(l.and_then(|l| l.compute.get("controller"))),
            c.map_or("–".into(), |c| format!(
                "{} / {} / {}",
                us(c.p50_ns),
                us(c.p99_ns),
                us(c.p999_ns)
            )),
            c.map_or("–".into(), allocs_s)
        );
    }
}

/// Lockstep throughput against the in-process simulator.
fn lockstep(rep: &Report, s: &mut String) {
    let _ = writeln!(s, "\n## Lockstep throughput (paper scenario)\n");
    let _ = writeln!(
        s,
        "| what | strategy | placement | cycles | cycles/s | vs in-process | loop p50 µs | CPU % |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    let sim = rep
        .runs
        .iter()
        .find(|r| r.name == names::IN_PROCESS_SIM)
        .and_then(|r| r.cycles_per_s);
    for r in rep
        .runs
        .iter()
        .filter(|r| r.name == names::LOCKSTEP || r.name == names::IN_PROCESS_SIM)
    {
        let _ = writeln!(
            s,
            "| {}{} | {} | {} | {} | {} | {} | {} | {} |",
            r.name,
            if r.default { " **default**" } else { "" },
            r.strategy,
            r.placement,
            r.cycles,
            r.cycles_per_s.map_or("–".into(), |c| format!("{c:.0}")),
            ratio_s(divf(r.cycles_per_s, sim)),
            us(r.p50_ns),
            pct(r.cpu_pct)
        );
    }
}

/// Allocations per cycle of every entry that counted them.
fn allocations(rep: &Report, s: &mut String, rate0: Option<f64>) {
    let _ = writeln!(s, "\n## Allocations per cycle\n");
    let _ = writeln!(
        s,
        "| entry | strategy | placement | rate | n | allocs/cycle |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for r in rep
        .runs
        .iter()
        .filter(|r| !r.allocs_per_cycle.is_empty() && r.same_rate(rate0))
    {
        let per: Vec<String> = r
            .allocs_per_cycle
            .iter()
            .map(|(k, v)| {
                format!(
                    "{k} {}",
                    v.map_or("not counted".into(), |v| format!("{v:.3}"))
                )
            })
            .collect();
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} |",
            r.name,
            r.strategy,
            r.placement,
            rate_s(r.rate_hz),
            r.n_links.map_or("–".into(), |n| n.to_string()),
            per.join(", ")
        );
    }
}

/// Where the allocations come from, and what a timed wait really blocks (the probe).
fn alloc_probe(rep: &Report, s: &mut String) {
    let Some(p) = &rep.alloc_probe else {
        return;
    };
    let _ = writeln!(
        s,
        "\nWhere they come from (`arm-bench alloc-probe`, allocations per call after warm-up):\n"
    );
    let _ = writeln!(s, "| operation | allocs/call |");
    let _ = writeln!(s, "|---|---|");
    for (k, v) in &p.allocs_per_call {
        let _ = writeln!(s, "| {k} | {v:.2} |");
    }
    if !p.timed_wait_actual.is_empty() {
        let _ = writeln!(s, "\nAn iceoryx2 listener's `timed_wait(T)` with nothing pending really blocks (the event backend uses SO_RCVTIMEO, rounded up to whole kernel ticks):\n");
        let _ = writeln!(s, "| T [µs] | mean [µs] | max [µs] |");
        let _ = writeln!(s, "|---|---|---|");
        let mut rows: Vec<(u64, &crate::probe::TimedWait)> = p
            .timed_wait_actual
            .iter()
            .filter_map(|(k, v)| k.parse().ok().map(|k| (k, v)))
            .collect();
        rows.sort_by_key(|r| r.0);
        for (t, v) in rows {
            let _ = writeln!(s, "| {t} | {:.0} | {:.0} |", v.mean_us, v.max_us);
        }
    }
}

/// The goals with their verdicts.
fn goals_table(rep: &Report, s: &mut String) {
    let _ = writeln!(s, "\n## Goals\n");
    let _ = writeln!(s, "| goal | configuration | measured | verdict |");
    let _ = writeln!(s, "|---|---|---|---|");
    for g in &rep.goals {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} |",
            g.goal,
            g.config,
            g.measured,
            match g.met {
                Some(true) => "**met**".to_owned(),
                Some(false) => format!("**missed**: {}", g.verdict),
                None => g.verdict.clone(),
            }
        );
    }
}

/// What the figures recommend.
fn recommendation(rep: &Report, s: &mut String) {
    let _ = writeln!(s, "\n## What the figures recommend\n");
    for (k, r) in &rep.recommendation {
        let _ = writeln!(
            s,
            "- **{}**: `--wait {} --placement {}` — {}",
            k.replace('_', "-"),
            r.strategy,
            r.placement,
            r.why
        );
    }
}

/// Every entry with warnings, or that timed out.
fn warnings(rep: &Report, s: &mut String) {
    let warned: Vec<&Run> = rep
        .runs
        .iter()
        .filter(|r| !r.warnings.is_empty() || r.timed_out)
        .collect();
    if !warned.is_empty() {
        let _ = writeln!(s, "\n## Warnings\n");
        for r in warned {
            let _ = writeln!(
                s,
                "- {} {} + {} {}{}: {}{}",
                r.name,
                r.strategy,
                r.placement,
                rate_s(r.rate_hz),
                r.n_links.map_or(String::new(), |n| format!(", n = {n}")),
                if r.timed_out { "timed out; " } else { "" },
                r.warnings.join("; ").chars().take(400).collect::<String>()
            );
        }
    }
}
