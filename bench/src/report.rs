//! Ratios to the baselines, the goals, the recommendation, and the Markdown rendering.

use std::fmt::Write as _;

use crate::run::{names, Goal, Ratio, Recommendation, Report, Run};

mod floor;

pub use floor::VS_FUTEX;

fn us(ns: Option<u64>) -> String {
    ns.map_or("–".into(), |v| format!("{:.1}", v as f64 / 1000.0))
}

fn pct(v: Option<f64>) -> String {
    v.map_or("–".into(), |v| format!("{v:.1}"))
}

fn ratio_s(v: Option<f64>) -> String {
    v.map_or("–".into(), |v| format!("{v:.2}"))
}

fn sci(v: Option<f64>) -> String {
    match v {
        None => "–".into(),
        Some(0.0) => "0".into(),
        Some(v) => format!("{v:.1e}"),
    }
}

fn rate_s(r: Option<f64>) -> String {
    r.map_or("unpaced".into(), |r| {
        if r >= 1000.0 {
            format!("{} kHz", r / 1000.0)
        } else {
            format!("{r} Hz")
        }
    })
}

fn div(a: Option<u64>, b: Option<u64>) -> Option<f64> {
    match (a, b) {
        (Some(a), Some(b)) if b > 0 => Some(a as f64 / b as f64),
        _ => None,
    }
}

fn divf(a: Option<f64>, b: Option<f64>) -> Option<f64> {
    match (a, b) {
        (Some(a), Some(b)) if b > 0.0 => Some(a / b),
        _ => None,
    }
}

/// One progress line per entry.
pub fn one_line(r: &Run) -> String {
    let mut s = format!(
        "{:<17} {:<10} {:<11} {:>8} n={:<2} {:>8} cyc",
        r.name,
        r.strategy,
        r.placement,
        rate_s(r.rate_hz),
        r.n_links.map_or("-".into(), |n| n.to_string()),
        r.cycles
    );
    if r.p50_ns.is_some() {
        let _ = write!(
            s,
            "  p50 {} p99 {} p99.99 {} max {} µs",
            us(r.p50_ns),
            us(r.p99_ns),
            us(r.p9999_ns),
            us(r.max_ns)
        );
    }
    if let Some(m) = r.deadline_miss_ratio {
        let _ = write!(s, "  miss {}", sci(Some(m)));
    }
    if let Some(c) = r.cycles_per_s {
        let _ = write!(s, "  {c:.0} cycles/s");
    }
    let _ = write!(s, "  cpu {} %  ({:.1} s)", pct(r.cpu_pct), r.wall_s);
    if r.timed_out {
        s.push_str("  TIMED OUT");
    }
    if let Some(w) = r.warnings.first() {
        let _ = write!(s, "  ! {}", w.chars().take(200).collect::<String>());
    }
    s
}

fn ratio(l: &Run, b: &Run) -> Ratio {
    Ratio {
        p50: div(l.p50_ns, b.p50_ns),
        p99: div(l.p99_ns, b.p99_ns),
        p9999: div(l.p9999_ns, b.p9999_ns),
        deadline_miss: divf(l.deadline_miss_ratio, b.deadline_miss_ratio),
        cpu: divf(l.cpu_pct, b.cpu_pct),
    }
}

/// The baseline of `name` matching loop entry `l` (same strategy/placement/rate where the
/// baseline has them).
fn baseline<'a>(runs: &'a [Run], l: &Run, name: &str) -> Option<&'a Run> {
    runs.iter().rev().find(|b| {
        b.name == name
            && match name {
                names::ICEORYX2_RING => b.is(&l.strategy, &l.placement) && b.same_rate(l.rate_hz),
                names::UDS_RING => b.placement == l.placement && b.same_rate(l.rate_hz),
                names::ICEORYX2_PINGPONG => b.is(&l.strategy, &l.placement),
                names::IN_PROCESS => b.n_links == l.n_links,
                names::HOST_JITTER => b.same_rate(l.rate_hz),
                _ => false,
            }
    })
}

const BASELINES: [&str; 5] = [
    names::ICEORYX2_RING,
    names::ICEORYX2_PINGPONG,
    names::UDS_RING,
    names::IN_PROCESS,
    names::HOST_JITTER,
];

/// Computes ratios, the recommendation and the goals.
pub fn finish(rep: &mut Report) {
    for r in &mut rep.runs {
        normalize(r);
    }
    let snapshot = rep.runs.clone();
    for l in rep.runs.iter_mut().filter(|r| r.name == names::LOOP) {
        for b in BASELINES {
            if let Some(base) = baseline(&snapshot, l, b) {
                l.ratio_to.insert(b.to_owned(), ratio(l, base));
            }
        }
    }
    floor::ratios(rep);
    rep.recommendation = recommend(rep);
    rep.goals = goals(rep);
}

fn sweep_rate(rep: &Report) -> Option<f64> {
    rep.settings
        .get("rates_hz")
        .and_then(|v| v.as_array())
        .and_then(|a| a.first())
        .and_then(|v| v.as_f64())
}

/// The closed-loop entries of the strategy × placement sweep.
fn sweep(rep: &Report) -> Vec<&Run> {
    let rate = sweep_rate(rep);
    rep.runs
        .iter()
        .filter(|r| r.name == names::LOOP && r.n_links == Some(2) && r.same_rate(rate))
        .filter(|r| !r.timed_out && r.p50_ns.is_some_and(|v| v > 0))
        .collect()
}

/// A low-latency option must still keep its deadlines: at most this deadline-miss ratio
/// (strict, where known).
pub const LOW_LATENCY_MAX_MISS: f64 = 1e-2;

/// The low-latency pick among closed-loop entries of one rate: the lowest p50 among those
/// missing at most [`LOW_LATENCY_MAX_MISS`] of their deadlines (all, if none does).
pub fn low_latency_pick<'a>(sweep: &[&'a Run]) -> Option<&'a Run> {
    let miss = |r: &Run| {
        r.deadline_miss_ratio_strict
            .or(r.deadline_miss_ratio)
            .unwrap_or(1.0)
    };
    let ok: Vec<&Run> = sweep
        .iter()
        .copied()
        .filter(|r| miss(r) <= LOW_LATENCY_MAX_MISS)
        .collect();
    let pool = if ok.is_empty() { sweep.to_vec() } else { ok };
    pool.into_iter().min_by_key(|r| (r.p50_ns, r.p9999_ns))
}

/// Normalises an entry read back from JSON: a closed-loop entry's `cycles` is the number
/// of cycles the plant ran (its tick-lateness histogram has one value per tick after the
/// first), not the rows that made it into the CSV log.
pub fn normalize(run: &mut Run) {
    if run.name != names::LOOP {
        return;
    }
    let ticks = run
        .extra
        .get("tick_late_ns")
        .and_then(|v| v.get("count"))
        .and_then(|v| v.as_u64())
        .map(|c| c + 1);
    if let Some(t) = ticks.filter(|&t| t > run.cycles) {
        run.extra
            .insert("cycles_logged".into(), serde_json::json!(run.cycles));
        run.cycles = t;
        if let Some(m) = run.deadline_misses {
            run.deadline_miss_ratio = Some(m as f64 / t as f64);
            run.deadline_miss_ratio_excl_host = run
                .deadline_misses_host
                .map(|h| m.saturating_sub(h) as f64 / t as f64);
            run.deadline_miss_ratio_strict = run
                .answers_after_deadline
                .map(|a| (m + a) as f64 / t as f64);
        }
    }
}

fn recommend(rep: &Report) -> std::collections::BTreeMap<String, Recommendation> {
    let mut out = std::collections::BTreeMap::new();
    let sw = sweep(rep);
    // A default must leave the machine usable and keep its deadlines: among the
    // configurations that do not spin a core (< 25 % of one core for all three processes),
    // those with p99.99 < 1 ms and a (strict) miss ratio < 1e-3 qualify, and the cheapest
    // wins. (Tails are not compared directly: runs of different lengths resolve p99.99
    // differently, and tails vary 2-5x between runs.) If none qualifies, the lowest p99.99.
    let cheap: Vec<&&Run> = sw
        .iter()
        .filter(|r| r.cpu_pct.is_some_and(|c| c < 25.0))
        .collect();
    let miss = |r: &Run| {
        r.deadline_miss_ratio_strict
            .or(r.deadline_miss_ratio)
            .unwrap_or(1.0)
    };
    let qualified: Vec<&&Run> = cheap
        .iter()
        .copied()
        .filter(|r| r.p9999_ns.is_some_and(|v| v < 1_000_000) && miss(r) < 1e-3)
        .collect();
    let pick = if qualified.is_empty() {
        cheap
            .iter()
            .min_by_key(|r| (r.p9999_ns, r.p50_ns))
            .map(|r| (r, false))
    } else {
        qualified
            .iter()
            .min_by(|a, b| {
                a.cpu_pct
                    .partial_cmp(&b.cpu_pct)
                    .unwrap_or(std::cmp::Ordering::Equal)
            })
            .map(|r| (r, true))
    };
    if let Some((d, ok)) = pick {
        out.insert(
            "default".to_owned(),
            Recommendation {
                strategy: d.strategy.clone(),
                placement: d.placement.clone(),
                why: format!(
                    "{} at {}: p50 {} µs, p99.99 {} µs, miss ratio {} (strict {}), CPU {} %",
                    if ok {
                        "cheapest configuration with p99.99 < 1 ms and a miss ratio < 1e-3 that does not spin a core"
                    } else {
                        "no configuration that does not spin a core kept p99.99 < 1 ms and a miss ratio < 1e-3; lowest p99.99 of those"
                    },
                    rate_s(d.rate_hz),
                    us(d.p50_ns),
                    us(d.p9999_ns),
                    sci(d.deadline_miss_ratio),
                    sci(d.deadline_miss_ratio_strict),
                    pct(d.cpu_pct)
                ),
            },
        );
    }
    if let Some(f) = low_latency_pick(&sw) {
        out.insert(
            "low_latency".to_owned(),
            Recommendation {
                strategy: f.strategy.clone(),
                placement: f.placement.clone(),
                why: format!(
                    "lowest loop p50 among the configurations that keep their deadlines (miss ratio ≤ {LOW_LATENCY_MAX_MISS:.0e}) at {}: p50 {} µs, p99.99 {} µs, max {} µs, miss ratio {} (strict {}), CPU {} %",
                    rate_s(f.rate_hz),
                    us(f.p50_ns),
                    us(f.p9999_ns),
                    us(f.max_ns),
                    sci(f.deadline_miss_ratio),
                    sci(f.deadline_miss_ratio_strict),
                    pct(f.cpu_pct)
                ),
            },
        );
    }
    out
}

fn verdict_max(measured: Option<f64>, limit: f64, unit: &str) -> (Option<bool>, String) {
    match measured {
        None => (None, "not measured".into()),
        Some(m) if m < limit => (Some(true), "met".into()),
        Some(m) if m == limit => (Some(false), "missed: exactly at the limit".into()),
        Some(m) => (
            Some(false),
            if limit > 0.0 {
                format!(
                    "missed by {}{}{unit} ({:.2}x the limit)",
                    fmt_num(m - limit),
                    if unit.is_empty() { "" } else { " " },
                    m / limit
                )
            } else {
                format!("missed by {}", fmt_num(m - limit))
            },
        ),
    }
}

fn verdict_min(measured: Option<f64>, floor: f64, unit: &str) -> (Option<bool>, String) {
    match measured {
        None => (None, "not measured".into()),
        Some(m) if m >= floor => (Some(true), "met".into()),
        Some(m) => (
            Some(false),
            format!(
                "missed by {} {unit} ({:.2}x the target)",
                fmt_num(floor - m),
                m / floor
            ),
        ),
    }
}

fn fmt_num(v: f64) -> String {
    if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else if v.abs() >= 0.01 {
        format!("{v:.2}")
    } else {
        format!("{v:.1e}")
    }
}

fn find_loop<'a>(rep: &'a Report, s: &str, p: &str, rate: f64) -> Option<&'a Run> {
    rep.runs.iter().find(|r| {
        r.name == names::LOOP && r.is(s, p) && r.n_links == Some(2) && r.same_rate(Some(rate))
    })
}

fn goals(rep: &Report) -> Vec<Goal> {
    let mut g = Vec::new();
    let mut push = |goal: &str, config: String, measured: String, v: (Option<bool>, String)| {
        g.push(Goal {
            goal: goal.to_owned(),
            config,
            measured,
            met: v.0,
            verdict: v.1,
        });
    };
    let ds = rep
        .launcher_default
        .get("strategy")
        .cloned()
        .unwrap_or_default();
    let dp = rep
        .launcher_default
        .get("placement")
        .cloned()
        .unwrap_or_default();
    let mut defaults = vec![(ds.clone(), dp.clone(), "launcher default".to_owned())];
    if let Some(r) = rep.recommendation.get("default") {
        if (r.strategy.as_str(), r.placement.as_str()) != (ds.as_str(), dp.as_str()) {
            defaults.push((
                r.strategy.clone(),
                r.placement.clone(),
                "recommended default".to_owned(),
            ));
        }
    }
    for (s, p, label) in &defaults {
        let cfg = format!("{s} + {p} ({label})");
        let l1 = find_loop(rep, s, p, 1000.0);
        let ring = l1.and_then(|l| baseline(&rep.runs, l, names::ICEORYX2_RING));
        let r = l1.zip(ring).and_then(|(l, b)| div(l.p50_ns, b.p50_ns));
        push(
            "1 kHz: loop p50 ≤ 1.3 × bare iceoryx2 ring p50 (same strategy and placement)",
            cfg.clone(),
            format!(
                "{} (loop {} µs, ring {} µs)",
                r.map_or("–".into(), |r| format!("{r:.2}x")),
                us(l1.and_then(|l| l.p50_ns)),
                us(ring.and_then(|b| b.p50_ns))
            ),
            match r {
                None => (None, "not measured".into()),
                Some(r) if r <= 1.3 => (Some(true), "met".into()),
                Some(r) => (
                    Some(false),
                    format!("missed by {:.2}x ({r:.2}x vs 1.3x)", r / 1.3),
                ),
            },
        );
        let p9999 = l1.and_then(|l| l.p9999_ns).map(|v| v as f64 / 1000.0);
        push(
            "1 kHz: loop p99.99 < 1 ms",
            cfg.clone(),
            format!("{} µs", pct(p9999)),
            verdict_max(p9999, 1000.0, "µs"),
        );
        let cpu = l1.and_then(|l| l.cpu_pct);
        push(
            "1 kHz: < 10 % of one core (three processes together)",
            cfg.clone(),
            format!(
                "{} %{}",
                pct(cpu),
                l1.and_then(|l| l.cpu_source.as_deref())
                    .filter(|s| s.starts_with("fallback"))
                    .map_or("", |_| " (fallback: whole launch incl. start-up)")
            ),
            verdict_max(cpu, 10.0, "% of a core"),
        );
        for (rate, limit) in [(1000.0, 1e-4), (5000.0, 1e-3)] {
            let l = find_loop(rep, s, p, rate);
            let (m, note) = match l {
                Some(l) if l.deadline_miss_ratio_excl_host.is_some() => (
                    l.deadline_miss_ratio_excl_host,
                    format!(
                        "{} misses − {} host-stolen in {} cycles",
                        l.deadline_misses.unwrap_or(0),
                        l.deadline_misses_host.unwrap_or(0),
                        l.cycles
                    ),
                ),
                Some(l) => (
                    l.deadline_miss_ratio,
                    format!(
                        "{} misses in {} cycles; host attribution not in summary.json, all misses counted",
                        l.deadline_misses.unwrap_or(0),
                        l.cycles
                    ),
                ),
                None => (None, String::new()),
            };
            push(
                &format!(
                    "{}: deadline-miss ratio < {limit:.0e} excluding host-stolen cycles",
                    rate_s(Some(rate))
                ),
                cfg.clone(),
                format!("{} ({note})", sci(m)),
                verdict_max(m, limit, ""),
            );
            let strict = l.and_then(|l| l.deadline_miss_ratio_strict);
            push(
                &format!(
                    "{}: same, strict: misses + answers taken after their deadline, host misses included",
                    rate_s(Some(rate))
                ),
                cfg.clone(),
                format!(
                    "{} ({} answers after their deadline)",
                    sci(strict),
                    l.and_then(|l| l.answers_after_deadline)
                        .map_or("?".into(), |v| v.to_string())
                ),
                verdict_max(strict, limit, ""),
            );
        }
    }
    if let Some(r) = rep.recommendation.get("low_latency") {
        let cfg = format!("{} + {} (recommended low-latency)", r.strategy, r.placement);
        let l = find_loop(rep, &r.strategy, &r.placement, 1000.0);
        let p50 = l.and_then(|l| l.p50_ns).map(|v| v as f64 / 1000.0);
        push(
            "low-latency, 1 kHz: loop p50 < 20 µs",
            cfg.clone(),
            format!("{} µs", pct(p50)),
            verdict_max(p50, 20.0, "µs"),
        );
        let uds = l.and_then(|l| baseline(&rep.runs, l, names::UDS_RING));
        let x = l.zip(uds).and_then(|(l, u)| div(u.p50_ns, l.p50_ns));
        push(
            "low-latency, 1 kHz: ≥ 5x faster than the UDS ring at p50 (same placement)",
            cfg,
            format!(
                "{} (UDS {} µs, loop {} µs)",
                x.map_or("–".into(), |x| format!("{x:.2}x")),
                us(uds.and_then(|u| u.p50_ns)),
                us(l.and_then(|l| l.p50_ns))
            ),
            match x {
                None => (None, "not measured".into()),
                Some(x) if x >= 5.0 => (Some(true), "met".into()),
                Some(x) => (
                    Some(false),
                    format!("missed by {:.1}x ({x:.2}x vs ≥ 5x)", 5.0 / x),
                ),
            },
        );
    }
    let lock = rep
        .runs
        .iter()
        .filter(|r| r.name == names::LOCKSTEP && r.cycles_per_s.is_some())
        .collect::<Vec<_>>();
    // The launcher's lockstep default is its own (`RunMode::default_wait`), flagged per run.
    let ld = lock.iter().find(|r| r.default);
    let best = lock.iter().max_by(|a, b| {
        a.cycles_per_s
            .partial_cmp(&b.cycles_per_s)
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    if lock.is_empty() {
        push(
            "lockstep through the three processes ≥ 50,000 cycles/s",
            "–".into(),
            "–".into(),
            (None, "not measured".into()),
        );
    }
    for (label, r) in [("launcher default", ld), ("best", best)] {
        if let Some(r) = r {
            push(
                "lockstep through the three processes ≥ 50,000 cycles/s",
                format!("{} + {} ({label})", r.strategy, r.placement),
                format!("{:.0} cycles/s", r.cycles_per_s.unwrap_or(0.0)),
                verdict_min(r.cycles_per_s, 50_000.0, "cycles/s"),
            );
        }
    }
    for (n, limit) in [(2usize, 1.0), (7, 5.0)] {
        let c = rep
            .runs
            .iter()
            .find(|r| r.name == names::IN_PROCESS && r.n_links == Some(n));
        let p50 = c.and_then(|c| c.p50_ns).map(|v| v as f64 / 1000.0);
        push(
            &format!("compute per cycle (estimator + controller, p50) < {limit} µs for n = {n}"),
            "in_process".into(),
            format!(
                "{} µs (p99 {} µs)",
                p50.map_or("–".into(), |v| format!("{v:.2}")),
                us(c.and_then(|c| c.p99_ns))
            ),
            verdict_max(p50, limit, "µs"),
        );
    }
    g
}

fn allocs_s(r: &Run) -> String {
    if r.allocs_per_cycle.is_empty() {
        return "–".into();
    }
    r.allocs_per_cycle
        .values()
        .map(|v| v.map_or("?".into(), |v| format!("{v:.3}")))
        .collect::<Vec<_>>()
        .join(" / ")
}

fn row_stats(r: &Run) -> String {
    format!(
        "{} | {} | {} | {} | {} | {} |",
        us(r.p50_ns),
        us(r.p90_ns),
        us(r.p99_ns),
        us(r.p999_ns),
        us(r.p9999_ns),
        us(r.max_ns)
    )
}

/// The report as Markdown.
pub fn markdown(rep: &Report) -> String {
    let mut s = String::new();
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
        "Launcher default: `--wait {} --placement {}` (rows marked **default**). Latencies in µs; loop = sensor sample k published → command k received by the plant. CPU in % of one core, all processes of the row together. Allocations per cycle: plant / estimator / controller (loop) or per stage.\n",
        rep.launcher_default.get("strategy").map_or("?", String::as_str),
        rep.launcher_default.get("placement").map_or("?", String::as_str)
    );

    // Sweep.
    let rate0 = sweep_rate(rep);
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
            "| {}{} | {} | {} | {} {} | {} | {} | {} | {} | {} | {} | {} |",
            r.strategy,
            if r.default { " **default**" } else { "" },
            r.placement,
            r.cycles,
            row_stats(r),
            sci(r.deadline_miss_ratio),
            sci(r.deadline_miss_ratio_excl_host),
            sci(r.deadline_miss_ratio_strict),
            pct(r.cpu_pct),
            us(ring.and_then(|b| b.p50_ns)),
            ratio_s(r.ratio_to.get(names::ICEORYX2_RING).and_then(|x| x.p50)),
            pct(ring.and_then(|b| b.cpu_pct)),
            allocs_s(r)
        );
    }

    // Rates.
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
            "| {}{} | {} | {} | {} | {} {} | {} | {} | {} | {} | {} | {} |",
            r.strategy,
            if r.default { " **default**" } else { "" },
            r.placement,
            rate_s(r.rate_hz),
            r.cycles,
            row_stats(r),
            sci(r.deadline_miss_ratio),
            sci(r.deadline_miss_ratio_excl_host),
            sci(r.deadline_miss_ratio_strict),
            pct(r.cpu_pct),
            us(ring.and_then(|b| b.p50_ns)),
            us(ring.and_then(|b| b.p9999_ns)),
            sci(ring.and_then(|b| b.deadline_miss_ratio_strict)),
        );
    }

    // Baselines.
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

    floor::section(rep, &mut s);

    // Ratios.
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

    // Hops.
    let _ = writeln!(
        s,
        "\n## Hops and compute at {} (p50 / p99 / p99.99 µs)\n",
        rate_s(rate0)
    );
    let _ = writeln!(s, "| config | plant→estimator | estimator→controller | controller→plant | estimator compute | controller compute | CPU plant / est / ctl % |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    let three = |st: Option<&crate::stats::Stats>| {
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
        let cpu = ["plant", "estimator", "controller", "a", "b", "c"]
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
            three(r.hops.get("plant_to_estimator")),
            three(r.hops.get("estimator_to_controller")),
            three(r.hops.get("controller_to_plant")),
            three(r.compute.get("estimator")),
            three(r.compute.get("controller")),
            cpu
        );
    }

    // Scaling.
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
        let two = |st: Option<&crate::stats::Stats>| {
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

    // Lockstep.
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

    // Allocations.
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
    if let Some(p) = &rep.alloc_probe {
        let _ = writeln!(s, "\nWhere they come from (`arm-bench alloc-probe`, allocations per call after warm-up):\n");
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

    // Goals.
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

    // Recommendation.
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
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::Stats;

    fn run(name: &str, s: &str, p: &str, p50_us: u64, cpu: f64) -> Run {
        let mut r = Run::new(name, s, p, "realtime");
        r.rate_hz = Some(1000.0);
        r.n_links = (name == names::LOOP).then_some(2);
        r.cycles = 1000;
        r.set_stats(&Stats {
            p50_ns: p50_us * 1000,
            p90_ns: p50_us * 1100,
            p99_ns: p50_us * 1500,
            p999_ns: p50_us * 2000,
            p9999_ns: p50_us * 3000,
            max_ns: p50_us * 4000,
            count: 1000,
        });
        r.cpu_pct = Some(cpu);
        r.deadline_miss_ratio = Some(0.0);
        r
    }

    fn report() -> Report {
        let mut rep = Report::default();
        rep.settings
            .insert("rates_hz".into(), serde_json::json!([1000.0]));
        rep.launcher_default
            .insert("strategy".into(), "event".into());
        rep.launcher_default
            .insert("placement".into(), "same-core".into());
        let mut d = run(names::LOOP, "event", "same-core", 50, 8.0);
        d.default = true;
        rep.runs = vec![
            d,
            run(names::ICEORYX2_RING, "event", "same-core", 40, 6.0),
            run(names::LOOP, "yield", "same-core", 10, 100.0),
            run(names::ICEORYX2_RING, "yield", "same-core", 9, 100.0),
            run(names::UDS_RING, "blocking", "same-core", 30, 5.0),
        ];
        rep
    }

    #[test]
    fn ratios_recommendation_and_goals_follow_the_figures() {
        let mut rep = report();
        finish(&mut rep);
        let l = &rep.runs[0];
        assert_eq!(l.ratio_to[names::ICEORYX2_RING].p50, Some(1.25));
        assert_eq!(l.ratio_to[names::UDS_RING].p50, Some(50.0 / 30.0));
        assert!(!l.ratio_to.contains_key(names::IN_PROCESS));
        assert_eq!(rep.recommendation["default"].strategy, "event");
        assert_eq!(rep.recommendation["low_latency"].strategy, "yield");
        let goal = |prefix: &str| {
            rep.goals
                .iter()
                .find(|g| g.goal.starts_with(prefix))
                .unwrap_or_else(|| panic!("no goal {prefix}"))
        };
        assert_eq!(goal("1 kHz: loop p50 ≤ 1.3").met, Some(true));
        assert_eq!(goal("1 kHz: < 10 %").met, Some(true));
        assert_eq!(goal("low-latency, 1 kHz: loop p50").met, Some(true));
        let uds = goal("low-latency, 1 kHz: ≥ 5x");
        assert_eq!(uds.met, Some(false));
        assert!(uds.verdict.contains("3.00x vs ≥ 5x"), "{}", uds.verdict);
        assert_eq!(goal("lockstep").met, None);
        let md = markdown(&rep);
        assert!(md.contains("## Goals") && md.contains("event **default**"));
    }

    #[test]
    fn a_missed_limit_says_by_how_much() {
        assert_eq!(
            verdict_max(Some(5.0), 10.0, "µs"),
            (Some(true), "met".into())
        );
        let (met, v) = verdict_max(Some(15.0), 10.0, "µs");
        assert_eq!(met, Some(false));
        assert!(v.contains("5.00 µs") && v.contains("1.50x"), "{v}");
        assert_eq!(verdict_max(None, 1.0, "").0, None);
        let (met, v) = verdict_min(Some(25_000.0), 50_000.0, "cycles/s");
        assert_eq!(met, Some(false));
        assert!(v.contains("25000 cycles/s") && v.contains("0.50x"), "{v}");
    }
}
