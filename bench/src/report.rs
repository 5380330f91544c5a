//! The report's derived figures (ratios of the loop to its baselines, the low-latency pick),
//! its progress lines and its one Markdown table.

use std::fmt::Write as _;

use crate::run::{names, Ratio, Report, Run};

mod markdown;

pub use markdown::markdown;

/// µs with one decimal, `–` if absent.
pub fn us(ns: Option<u64>) -> String {
    ns.map_or("–".into(), |v| format!("{:.1}", v as f64 / 1000.0))
}

/// One decimal, `–` if absent.
pub fn pct(v: Option<f64>) -> String {
    v.map_or("–".into(), |v| format!("{v:.1}"))
}

/// Two decimals, `–` if absent.
pub fn ratio_s(v: Option<f64>) -> String {
    v.map_or("–".into(), |v| format!("{v:.2}"))
}

/// Scientific notation, `0` and `–` as such.
pub fn sci(v: Option<f64>) -> String {
    match v {
        None => "–".into(),
        Some(0.0) => "0".into(),
        Some(v) => format!("{v:.1e}"),
    }
}

/// `1 kHz`, `500 Hz` or `unpaced`.
pub fn rate_s(r: Option<f64>) -> String {
    r.map_or("unpaced".into(), |r| {
        if r >= 1000.0 {
            format!("{} kHz", r / 1000.0)
        } else {
            format!("{r} Hz")
        }
    })
}

/// a / b where both are known and b > 0.
pub fn div(a: Option<u64>, b: Option<u64>) -> Option<f64> {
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
                names::FUTEX_FLOOR => b.placement == l.placement && b.same_rate(l.rate_hz),
                _ => false,
            }
    })
}

const BASELINES: [&str; 6] = [
    names::ICEORYX2_RING,
    names::ICEORYX2_PINGPONG,
    names::UDS_RING,
    names::FUTEX_FLOOR,
    names::IN_PROCESS,
    names::HOST_JITTER,
];

/// Normalises the entries and computes each loop entry's ratios to its baselines.
pub fn finish(rep: &mut Report) {
    for r in &mut rep.runs {
        normalize(r);
    }
    let snapshot = rep.runs.clone();
    for l in rep.runs.iter_mut().filter(|r| r.name == names::LOOP) {
        l.ratio_to.clear();
        for b in BASELINES {
            if let Some(base) = baseline(&snapshot, l, b) {
                l.ratio_to.insert(b.to_owned(), ratio(l, base));
            }
        }
    }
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

/// Normalises an entry read back from JSON:
/// - a closed-loop entry's `cycles` is the number of cycles the driver ran (its
///   tick-lateness histogram has one value per tick after the first), not the rows that
///   made it into the CSV log;
/// - reports from before the wake-path experiment moved out name the futex floor
///   `wake_floor` / `futex` (paced, and unpaced): the paced one is this report's
///   `futex_floor`.
pub fn normalize(run: &mut Run) {
    if run.name == names::OLD_WAKE_FLOOR && run.strategy == "futex" && run.rate_hz.is_some() {
        run.name = names::FUTEX_FLOOR.to_owned();
        run.ratio_to.clear();
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    fn run(name: &str, s: &str, p: &str, p50_us: u64, cpu: f64) -> Run {
        let mut r = Run::new(name, s, p, "realtime");
        r.rate_hz = Some(1000.0);
        r.n_links = (name == names::LOOP).then_some(2);
        r.cycles = 1000;
        r.set_stats(&crate::stats::LatencySummary {
            p50_ns: p50_us * 1000,
            p90_ns: p50_us * 1100,
            p99_ns: p50_us * 1500,
            p999_ns: p50_us * 2000,
            p9999_ns: p50_us * 3000,
            max_ns: p50_us * 4000,
            count: 1000,
            saturated: 0,
        });
        r.cpu_pct = Some(cpu);
        r.deadline_miss_ratio = Some(0.0);
        r
    }

    #[test]
    fn ratios_follow_the_figures_and_the_table_has_every_entry() {
        let mut rep = Report::default();
        let mut d = run(names::LOOP, "event", "same-core", 50, 8.0);
        d.default = true;
        let mut old_floor = run(names::OLD_WAKE_FLOOR, "futex", "same-core", 20, 4.0);
        old_floor
            .ratio_to
            .insert("wake_floor/futex".into(), Ratio::default());
        rep.runs = vec![
            d,
            run(names::ICEORYX2_RING, "event", "same-core", 40, 6.0),
            run(names::LOOP, "yield", "same-core", 10, 100.0),
            run(names::ICEORYX2_RING, "yield", "same-core", 9, 100.0),
            run(names::UDS_RING, "blocking", "same-core", 30, 5.0),
            old_floor,
            run(names::OLD_WAKE_FLOOR, "eventfd", "same-core", 22, 4.0),
        ];
        finish(&mut rep);
        let l = &rep.runs[0];
        assert_eq!(l.ratio_to[names::ICEORYX2_RING].p50, Some(1.25));
        assert_eq!(l.ratio_to[names::UDS_RING].p50, Some(50.0 / 30.0));
        assert_eq!(l.ratio_to[names::FUTEX_FLOOR].p50, Some(2.5));
        assert!(!l.ratio_to.contains_key(names::IN_PROCESS));
        assert_eq!(rep.runs[5].name, names::FUTEX_FLOOR);
        let sweep: Vec<&Run> = rep.runs.iter().filter(|r| r.name == names::LOOP).collect();
        assert_eq!(
            low_latency_pick(&sweep).map(|r| r.strategy.as_str()),
            Some("yield")
        );
        let md = markdown(&rep);
        let rows: Vec<&str> = md.lines().filter(|l| l.starts_with("| ")).collect();
        // Header + the six entries of the product bench; the experiment's eventfd row is not
        // one of them.
        assert_eq!(rows.len(), 7, "{md}");
        assert!(
            md.contains("| loop **default** | event | same-core | 1 kHz | 2 |"),
            "{md}"
        );
        assert!(!md.contains("eventfd"), "{md}");
        assert_eq!(
            md.lines().filter(|l| l.starts_with("|---")).count(),
            1,
            "one table"
        );
    }
}
