//! The benchmark issue's goals, each judged on the configuration it is about: the
//! launcher's default (and the recommended one, if it differs), the low-latency option,
//! lockstep and the in-process compute.

use super::{baseline, div, find_loop, pct, rate_s, sci, us};
use crate::run::{names, Goal, Report, Run};

/// Met or not, and the verdict in words.
type Verdict = (Option<bool>, String);

/// `measured` must stay below `limit`.
pub(super) fn verdict_max(measured: Option<f64>, limit: f64, unit: &str) -> Verdict {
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

/// `measured` must reach `floor`.
pub(super) fn verdict_min(measured: Option<f64>, floor: f64, unit: &str) -> Verdict {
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

/// A factor `x` must be at most `limit` (`at_most`) or at least `limit`.
fn verdict_factor(x: Option<f64>, limit: f64, at_most: bool) -> Verdict {
    match x {
        None => (None, "not measured".into()),
        Some(x) if (at_most && x <= limit) || (!at_most && x >= limit) => {
            (Some(true), "met".into())
        }
        Some(x) if at_most => (
            Some(false),
            format!("missed by {:.2}x ({x:.2}x vs {limit}x)", x / limit),
        ),
        Some(x) => (
            Some(false),
            format!("missed by {:.1}x ({x:.2}x vs ≥ {limit}x)", limit / x),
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

/// The goals as they are judged.
#[derive(Default)]
struct Goals(Vec<Goal>);

impl Goals {
    fn push(&mut self, goal: &str, config: String, measured: String, v: Verdict) {
        self.0.push(Goal {
            goal: goal.to_owned(),
            config,
            measured,
            met: v.0,
            verdict: v.1,
        });
    }
}

/// Every goal of the report.
pub(super) fn goals(rep: &Report) -> Vec<Goal> {
    let mut g = Goals::default();
    for (s, p, label) in default_configs(rep) {
        let cfg = format!("{s} + {p} ({label})");
        loop_goals(&mut g, rep, &s, &p, &cfg);
        for (rate, limit) in [(1000.0, 1e-4), (5000.0, 1e-3)] {
            miss_goals(&mut g, find_loop(rep, &s, &p, rate), rate, limit, &cfg);
        }
    }
    onlooker_goal(&mut g, rep);
    low_latency_goals(&mut g, rep);
    lockstep_goals(&mut g, rep);
    compute_goals(&mut g, rep);
    g.0
}

/// The launcher's default, and the recommended default if it is another one.
fn default_configs(rep: &Report) -> Vec<(String, String, String)> {
    let get = |k: &str| rep.launcher_default.get(k).cloned().unwrap_or_default();
    let (ds, dp) = (get("strategy"), get("placement"));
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
    defaults
}

/// At 1 kHz: the loop against its bare ring, its tail and its CPU.
fn loop_goals(g: &mut Goals, rep: &Report, s: &str, p: &str, cfg: &str) {
    let l1 = find_loop(rep, s, p, 1000.0);
    let ring = l1.and_then(|l| baseline(&rep.runs, l, names::ICEORYX2_RING));
    let r = l1.zip(ring).and_then(|(l, b)| div(l.p50_ns, b.p50_ns));
    g.push(
        "1 kHz: loop p50 ≤ 1.3 × bare iceoryx2 ring p50 (same strategy and placement)",
        cfg.to_owned(),
        format!(
            "{} (loop {} µs, ring {} µs)",
            r.map_or("–".into(), |r| format!("{r:.2}x")),
            us(l1.and_then(|l| l.p50_ns)),
            us(ring.and_then(|b| b.p50_ns))
        ),
        verdict_factor(r, 1.3, true),
    );
    wake_goals(g, rep, l1, cfg);
    let p9999 = l1.and_then(|l| l.p9999_ns).map(|v| v as f64 / 1000.0);
    g.push(
        "1 kHz: loop p99.99 < 1 ms",
        cfg.to_owned(),
        format!("{} µs", pct(p9999)),
        verdict_max(p9999, 1000.0, "µs"),
    );
    let cpu = l1.and_then(|l| l.cpu_pct);
    g.push(
        "1 kHz: < 10 % of one core (three processes together)",
        cfg.to_owned(),
        format!(
            "{} %{}",
            pct(cpu),
            l1.and_then(|l| l.cpu_source.as_deref())
                .filter(|s| s.starts_with("fallback"))
                .map_or("", |_| " (fallback: whole launch incl. start-up)")
        ),
        verdict_max(cpu, 10.0, "% of a core"),
    );
}

/// The wake path at 1 kHz: the loop against a blocking Unix-socket ring (what a user writes
/// without iceoryx2) in the same placement and run, and iceoryx2's ring against the futex
/// floor (`docs/design/wake-path.md`).
fn wake_goals(g: &mut Goals, rep: &Report, l1: Option<&Run>, cfg: &str) {
    let uds = l1.and_then(|l| baseline(&rep.runs, l, names::UDS_RING));
    let long_r = l1.zip(uds).and_then(|(l, u)| div(l.p50_ns, u.p50_ns));
    let long_cpu = l1
        .and_then(|l| l.cpu_pct)
        .zip(uds.and_then(|u| u.cpu_pct))
        .map(|(l, u)| l - u);
    let long = format!(
        "one long run each: {} (loop {} µs, UDS ring {} µs), CPU {}",
        long_r.map_or("–".into(), |r| format!("{r:.2}x")),
        us(l1.and_then(|l| l.p50_ns)),
        us(uds.and_then(|u| u.p50_ns)),
        long_cpu.map_or("–".into(), |d| format!("{d:+.1} points"))
    );
    // The side-by-side pairs judge, where the run has them: the long runs one after the
    // other also measure how the host drifted in between.
    let pairs = side_by_side(rep);
    let ratios: Vec<f64> = pairs
        .iter()
        .filter_map(|(l, u)| div(l.p50_ns, u.p50_ns))
        .collect();
    let diffs: Vec<f64> = pairs
        .iter()
        .filter_map(|(l, u)| Some(l.cpu_pct? - u.cpu_pct?))
        .collect();
    let (r, measured) = match median(&ratios) {
        Some(m) => (
            Some(m),
            format!(
                "median {m:.2}x over {} alternating pairs ({}); {long}",
                ratios.len(),
                range(&ratios, |v| format!("{v:.2}x"))
            ),
        ),
        None => (long_r, long.clone()),
    };
    g.push(
        "1 kHz: loop p50 ≤ the blocking UDS ring's p50 (same placement, same run)",
        cfg.to_owned(),
        measured,
        verdict_factor(r, 1.0, true),
    );
    let (d, measured) = match median(&diffs) {
        Some(m) => (
            Some(m),
            format!(
                "median {m:+.1} points over {} alternating pairs ({}); {long}",
                diffs.len(),
                range(&diffs, |v| format!("{v:+.1}"))
            ),
        ),
        None => (long_cpu, long),
    };
    g.push(
        "1 kHz: loop CPU within 2 points of the UDS ring's (same placement, same run)",
        cfg.to_owned(),
        measured,
        verdict_max(d, 2.0, "points"),
    );
    let floor = |variant: &str| {
        rep.runs.iter().rev().find(|r| {
            r.name == names::WAKE_FLOOR && r.strategy == variant && r.same_rate(Some(1000.0))
        })
    };
    let (zc, fx) = (floor("ix2-doorbell"), floor("futex"));
    let x = zc.zip(fx).and_then(|(z, f)| div(z.p50_ns, f.p50_ns));
    g.push(
        "1 kHz, one core: zero-copy ring (iceoryx2 + doorbell) p50 ≤ 1.2 × the futex floor",
        "wake-path floor".to_owned(),
        format!(
            "{} (iceoryx2 {} µs, futex {} µs)",
            x.map_or("–".into(), |x| format!("{x:.2}x")),
            us(zc.and_then(|z| z.p50_ns)),
            us(fx.and_then(|f| f.p50_ns))
        ),
        verdict_factor(x, 1.2, true),
    );
}

/// The onlooker step's (loop alone, loop with the recorder and `arm-top`) pairs in order;
/// pairs missing a run are left out.
pub(super) fn onlooker_pairs(rep: &Report) -> Vec<(&Run, &Run)> {
    pairs_of(rep, names::LOOP_ALONE, names::LOOP_WATCHED)
}

/// Watching the loop (the recorder and `arm-top` attached) costs its p50 at most 10 %.
fn onlooker_goal(g: &mut Goals, rep: &Report) {
    let pairs = onlooker_pairs(rep);
    let ratios: Vec<f64> = pairs
        .iter()
        .filter_map(|(a, w)| div(w.p50_ns, a.p50_ns))
        .collect();
    let m = median(&ratios);
    g.push(
        "1 kHz: loop p50 with the recorder and arm-top attached within 10 % of the loop alone (same run)",
        "launcher default, core 0".to_owned(),
        m.map_or("not run".into(), |m| {
            format!(
                "median {m:.2}x over {} alternating pairs ({})",
                ratios.len(),
                range(&ratios, |v| format!("{v:.2}x"))
            )
        }),
        verdict_factor(m, 1.10, true),
    );
}

/// The side-by-side step's (loop, UDS ring) pairs in order; pairs missing a run are left out.
pub(super) fn side_by_side(rep: &Report) -> Vec<(&Run, &Run)> {
    pairs_of(rep, names::LOOP_PAIRED, names::UDS_PAIRED)
}

/// The (`first`, `second`) runs of each pair number, in order.
fn pairs_of<'a>(rep: &'a Report, first: &str, second: &str) -> Vec<(&'a Run, &'a Run)> {
    let of = |name: &str, i: u32| {
        rep.runs
            .iter()
            .find(|r| r.name == name && r.pair == Some(i))
    };
    let mut idx: Vec<u32> = rep
        .runs
        .iter()
        .filter(|r| r.name == first)
        .filter_map(|r| r.pair)
        .collect();
    idx.sort_unstable();
    idx.dedup();
    idx.into_iter()
        .filter_map(|i| of(first, i).zip(of(second, i)))
        .collect()
}

/// The median (the mean of the middle two for an even count).
fn median(v: &[f64]) -> Option<f64> {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(s[n / 2]),
        _ => Some(0.5 * (s[n / 2 - 1] + s[n / 2])),
    }
}

/// "lo-hi" of the values, each written by `f`.
fn range(v: &[f64], f: impl Fn(f64) -> String) -> String {
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    format!("{} to {}", f(lo), f(hi))
}

/// The deadline-miss ratio at `rate` under `limit`: without the host's misses, and strict.
fn miss_goals(g: &mut Goals, l: Option<&Run>, rate: f64, limit: f64, cfg: &str) {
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
    g.push(
        &format!(
            "{}: deadline-miss ratio < {limit:.0e} excluding host-stolen cycles",
            rate_s(Some(rate))
        ),
        cfg.to_owned(),
        format!("{} ({note})", sci(m)),
        verdict_max(m, limit, ""),
    );
    let strict = l.and_then(|l| l.deadline_miss_ratio_strict);
    g.push(
        &format!(
            "{}: same, strict: misses + answers taken after their deadline, host misses included",
            rate_s(Some(rate))
        ),
        cfg.to_owned(),
        format!(
            "{} ({} answers after their deadline)",
            sci(strict),
            l.and_then(|l| l.answers_after_deadline)
                .map_or("?".into(), |v| v.to_string())
        ),
        verdict_max(strict, limit, ""),
    );
}

/// The recommended low-latency configuration: its median, and against the UDS ring.
fn low_latency_goals(g: &mut Goals, rep: &Report) {
    let Some(r) = rep.recommendation.get("low_latency") else {
        return;
    };
    let cfg = format!("{} + {} (recommended low-latency)", r.strategy, r.placement);
    let l = find_loop(rep, &r.strategy, &r.placement, 1000.0);
    let p50 = l.and_then(|l| l.p50_ns).map(|v| v as f64 / 1000.0);
    g.push(
        "low-latency, 1 kHz: loop p50 < 20 µs",
        cfg.clone(),
        format!("{} µs", pct(p50)),
        verdict_max(p50, 20.0, "µs"),
    );
    let uds = l.and_then(|l| baseline(&rep.runs, l, names::UDS_RING));
    let x = l.zip(uds).and_then(|(l, u)| div(u.p50_ns, l.p50_ns));
    g.push(
        "low-latency, 1 kHz: ≥ 5x faster than the UDS ring at p50 (same placement)",
        cfg,
        format!(
            "{} (UDS {} µs, loop {} µs)",
            x.map_or("–".into(), |x| format!("{x:.2}x")),
            us(uds.and_then(|u| u.p50_ns)),
            us(l.and_then(|l| l.p50_ns))
        ),
        verdict_factor(x, 5.0, false),
    );
}

/// Lockstep throughput: the launcher's lockstep default and the best.
fn lockstep_goals(g: &mut Goals, rep: &Report) {
    const GOAL: &str = "lockstep through the three processes ≥ 50,000 cycles/s";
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
        g.push(GOAL, "–".into(), "–".into(), (None, "not measured".into()));
    }
    for (label, r) in [("launcher default", ld), ("best", best)] {
        if let Some(r) = r {
            g.push(
                GOAL,
                format!("{} + {} ({label})", r.strategy, r.placement),
                format!("{:.0} cycles/s", r.cycles_per_s.unwrap_or(0.0)),
                verdict_min(r.cycles_per_s, 50_000.0, "cycles/s"),
            );
        }
    }
}

/// The in-process compute per cycle for n = 2 and n = 7.
fn compute_goals(g: &mut Goals, rep: &Report) {
    for (n, limit) in [(2usize, 1.0), (7, 5.0)] {
        let c = rep
            .runs
            .iter()
            .find(|r| r.name == names::IN_PROCESS && r.n_links == Some(n));
        let p50 = c.and_then(|c| c.p50_ns).map(|v| v as f64 / 1000.0);
        g.push(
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
}

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn factors_are_judged_both_ways_and_say_by_how_much() {
        assert_eq!(verdict_factor(Some(1.3), 1.3, true).0, Some(true));
        assert_eq!(
            verdict_factor(Some(2.6), 1.3, true),
            (Some(false), "missed by 2.00x (2.60x vs 1.3x)".into())
        );
        assert_eq!(verdict_factor(Some(5.0), 5.0, false).0, Some(true));
        assert_eq!(
            verdict_factor(Some(2.5), 5.0, false),
            (Some(false), "missed by 2.0x (2.50x vs ≥ 5x)".into())
        );
        assert_eq!(verdict_factor(None, 5.0, false).0, None);
    }
}
