//! Ratios to the baselines, the goals, the recommendation, and the Markdown rendering.

use std::fmt::Write as _;

use crate::run::{names, Ratio, Recommendation, Report, Run};

mod floor;
mod goals;
mod markdown;

pub use floor::VS_FUTEX;
pub use markdown::markdown;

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
    rep.goals = goals::goals(rep);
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
    if run.name != names::LOOP && run.name != names::LOOP_PAIRED {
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
    // differently, and tails vary severalfold between runs.) If none qualifies, the lowest p99.99.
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

fn find_loop<'a>(rep: &'a Report, s: &str, p: &str, rate: f64) -> Option<&'a Run> {
    rep.runs.iter().find(|r| {
        r.name == names::LOOP && r.is(s, p) && r.n_links == Some(2) && r.same_rate(Some(rate))
    })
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

/// The tests' distribution: percentiles in fixed proportions to a median of `p50_us`.
#[cfg(test)]
fn example_stats(p50_us: u64) -> crate::stats::LatencySummary {
    crate::stats::LatencySummary {
        p50_ns: p50_us * 1000,
        p90_ns: p50_us * 1100,
        p99_ns: p50_us * 1500,
        p999_ns: p50_us * 2000,
        p9999_ns: p50_us * 3000,
        max_ns: p50_us * 4000,
        count: 1000,
        saturated: 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(name: &str, s: &str, p: &str, p50_us: u64, cpu: f64) -> Run {
        let mut r = Run::new(name, s, p, "realtime");
        r.rate_hz = Some(1000.0);
        r.n_links = (name == names::LOOP).then_some(2);
        r.cycles = 1000;
        r.set_stats(&example_stats(p50_us));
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
        // Without side-by-side pairs the long runs judge the loop-vs-UDS goal: 50 vs 30 µs.
        assert_eq!(goal("1 kHz: loop p50 ≤ the blocking UDS").met, Some(false));
    }

    /// Three (loop, UDS ring) pairs whose loop/UDS p50 ratios are 0.9, 1.2 and 0.95 and
    /// whose CPU differences are +1, +3 and +1.5 points.
    fn with_pairs(mut rep: Report) -> Report {
        for (i, (l50, u50, lcpu, ucpu)) in
            [(27, 30, 9.0, 8.0), (36, 30, 11.0, 8.0), (19, 20, 9.5, 8.0)]
                .into_iter()
                .enumerate()
        {
            let mut l = run(names::LOOP_PAIRED, "event", "same-core", l50, lcpu);
            l.n_links = Some(2);
            l.default = true;
            l.pair = Some(i as u32);
            let mut u = run(names::UDS_PAIRED, "blocking", "same-core", u50, ucpu);
            u.pair = Some(i as u32);
            rep.runs.push(l);
            rep.runs.push(u);
        }
        rep
    }

    #[test]
    fn side_by_side_pairs_judge_the_uds_goals_by_their_median() {
        let mut rep = with_pairs(report());
        finish(&mut rep);
        let goal = |prefix: &str| {
            rep.goals
                .iter()
                .find(|g| g.goal.starts_with(prefix))
                .unwrap()
        };
        let p50 = goal("1 kHz: loop p50 ≤ the blocking UDS");
        // Median of 0.9, 1.2, 0.95; the long runs (50 vs 30 µs) are reported, not judged.
        assert_eq!(p50.met, Some(true), "{}", p50.measured);
        assert!(
            p50.measured.starts_with("median 0.95x over 3"),
            "{}",
            p50.measured
        );
        assert!(p50.measured.contains("0.90x to 1.20x"), "{}", p50.measured);
        assert!(
            p50.measured.contains("one long run each: 1.67x"),
            "{}",
            p50.measured
        );
        let cpu = goal("1 kHz: loop CPU within 2 points");
        assert_eq!(cpu.met, Some(true), "{}", cpu.measured);
        assert!(
            cpu.measured.starts_with("median +1.5 points"),
            "{}",
            cpu.measured
        );
        // The paired runs are not the default loop of the other tables and goals.
        assert_eq!(rep.runs[0].ratio_to[names::UDS_RING].p50, Some(50.0 / 30.0));
        let md = markdown(&rep);
        assert!(md.contains("## Side by side"), "{md}");
        assert!(md.contains("| 2 | 36.0 | 30.0 | 1.20 |"), "{md}");

        // An even count takes the mean of the middle two: drop the third pair.
        let mut rep = with_pairs(report());
        rep.runs.truncate(rep.runs.len() - 2);
        finish(&mut rep);
        let p50 = rep
            .goals
            .iter()
            .find(|g| g.goal.starts_with("1 kHz: loop p50 ≤ the blocking UDS"))
            .unwrap();
        assert!(
            p50.measured.starts_with("median 1.05x over 2"),
            "{}",
            p50.measured
        );
        assert_eq!(p50.met, Some(false));
    }
}
