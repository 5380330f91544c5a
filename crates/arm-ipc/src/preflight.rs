//! Preflight host-jitter measurement: before trusting a machine with a real-time run, sleep to
//! absolute deadlines on the cores the loop will use (like `cyclictest`) and see how late the
//! wake-ups come. On a VM the host sometimes takes a vCPU away for 10-30 ms; a pause longer
//! than the driver's command watchdog puts the arm into its safe state, and this says how
//! often to expect that before the run rather than after it.
//!
//! [`measure`] does the measuring; [`trips_per_hour`] and [`verdict`] are pure functions of
//! its result.

use std::time::{Duration, Instant};

use hdrhistogram::Histogram;

use crate::host::CpuTimes;
use crate::PinError;

/// Most wake-ups kept in [`HostJitter::late_over_period_ns`]: enough to count watchdog trips
/// exactly on any host worth running on, small enough for `summary.json`.
pub const MAX_STALLS_KEPT: usize = 1000;

/// Largest lateness the histogram resolves \[ns\] (60 s, the longest window); later wake-ups
/// land in its top bucket, the exact maximum is kept beside it.
const HIGHEST_NS: u64 = 60_000_000_000;

pub use arm_schema::HostJitter;

/// Why the preflight could not measure.
#[derive(Debug, thiserror::Error)]
pub enum PreflightError {
    /// No core was given.
    #[error("preflight needs at least one core")]
    NoCpus,
    /// A zero period cannot be slept to.
    #[error("preflight period must be > 0")]
    ZeroPeriod,
    /// A measuring thread could not be pinned.
    #[error("preflight: {0}")]
    Pin(#[from] PinError),
    /// The histogram could not be created.
    #[error("preflight histogram: {0:?}")]
    Histogram(hdrhistogram::CreationError),
    /// The histograms of two threads could not be merged.
    #[error("preflight histogram merge: {0:?}")]
    Merge(hdrhistogram::AdditionError),
    /// A measuring thread could not be started.
    #[error("starting a preflight thread: {0}")]
    Spawn(std::io::Error),
    /// A measuring thread panicked.
    #[error("a preflight thread panicked")]
    Panicked,
}

/// One thread's record.
struct CoreRecord {
    hist: Histogram<u64>,
    max_ns: u64,
    stalls_ns: Vec<u64>,
}

/// Measures wake-up lateness for `duration` with one thread per core in `cpus`, each pinned
/// there and, if `rt_priority` > 0, under SCHED_FIFO at that priority (a refusal is ignored:
/// the thread then measures what an ordinary thread gets, which is what the loop would get
/// too). Each thread sleeps to the absolute deadlines `start + k * period`; after a pause it
/// skips the deadlines already past (as the driver re-anchors its schedule), so one pause is
/// one late wake-up, not a burst of them.
pub fn measure(
    cpus: &[usize],
    period: Duration,
    duration: Duration,
    rt_priority: i32,
) -> Result<HostJitter, PreflightError> {
    if cpus.is_empty() {
        return Err(PreflightError::NoCpus);
    }
    if period.is_zero() {
        return Err(PreflightError::ZeroPeriod);
    }
    let available = core_affinity::get_core_ids().unwrap_or_default();
    let mut cores = Vec::with_capacity(cpus.len());
    for &cpu in cpus {
        let core = available
            .iter()
            .copied()
            .find(|c| c.id == cpu)
            .ok_or(PinError::NoSuchCpu {
                cpu,
                available: available.len(),
            })?;
        cores.push(core);
    }
    let before = CpuTimes::now();
    let t0 = Instant::now();
    let records: Vec<Result<CoreRecord, PreflightError>> = std::thread::scope(|s| {
        let mut handles = Vec::with_capacity(cores.len());
        for core in &cores {
            let core = *core;
            let h = std::thread::Builder::new()
                .name(format!("preflight-{}", core.id))
                .spawn_scoped(s, move || measure_core(core, period, duration, rt_priority))
                .map_err(PreflightError::Spawn);
            handles.push(h);
        }
        handles
            .into_iter()
            .map(|h| h?.join().map_err(|_| PreflightError::Panicked)?)
            .collect()
    });
    let elapsed = t0.elapsed();
    let steal_pct = before
        .zip(CpuTimes::now())
        .and_then(|(a, b)| a.steal_pct(b));

    let mut hist = new_histogram()?;
    let mut max_ns = 0;
    let mut stalls: Vec<u64> = Vec::new();
    for r in records {
        let r = r?;
        hist.add(&r.hist).map_err(PreflightError::Merge)?;
        max_ns = max_ns.max(r.max_ns);
        stalls.extend(r.stalls_ns);
    }
    let late_over_period = stalls.len() as u64;
    stalls.sort_unstable_by(|a, b| b.cmp(a));
    stalls.truncate(MAX_STALLS_KEPT);
    // A bucket's reported value is its upper edge: clamp so no percentile exceeds the max.
    let q = |quantile: f64| {
        if hist.is_empty() {
            0
        } else {
            hist.value_at_quantile(quantile).min(max_ns)
        }
    };
    Ok(HostJitter {
        duration_s: elapsed.as_secs_f64(),
        period_ns: duration_ns(period),
        wakeups: hist.len(),
        late_p50_ns: q(0.50),
        late_p99_ns: q(0.99),
        late_p9999_ns: q(0.9999),
        late_max_ns: max_ns,
        late_over_period,
        late_over_period_ns: stalls,
        steal_pct,
        cpus: cpus.to_vec(),
    })
}

fn new_histogram() -> Result<Histogram<u64>, PreflightError> {
    Histogram::new_with_bounds(1, HIGHEST_NS, 3).map_err(PreflightError::Histogram)
}

fn duration_ns(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

/// The loop of one measuring thread.
fn measure_core(
    core: core_affinity::CoreId,
    period: Duration,
    duration: Duration,
    rt_priority: i32,
) -> Result<CoreRecord, PreflightError> {
    if !core_affinity::set_for_current(core) {
        return Err(PinError::Refused { cpu: core.id }.into());
    }
    if rt_priority > 0 {
        // Refusal (no CAP_SYS_NICE) is fine: the loop threads would be refused the same way.
        let _ = crate::set_realtime_priority(Some(rt_priority.clamp(1, 99) as u8));
    }
    let mut hist = new_histogram()?;
    let mut max_ns = 0;
    let mut stalls_ns = Vec::new();
    let period_ns = duration_ns(period).max(1);
    let start = Instant::now();
    let end = start + duration;
    let mut k: u64 = 1;
    while let Some(deadline) = k
        .checked_mul(period_ns)
        .and_then(|ns| start.checked_add(Duration::from_nanos(ns)))
        .filter(|&d| d <= end)
    {
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        }
        let woke = Instant::now();
        let late = duration_ns(woke.saturating_duration_since(deadline));
        hist.saturating_record(late);
        max_ns = max_ns.max(late);
        if late > period_ns {
            stalls_ns.push(late);
        }
        let elapsed = duration_ns(woke.saturating_duration_since(start));
        k = (k + 1).max(elapsed / period_ns + 1);
    }
    Ok(CoreRecord {
        hist,
        max_ns,
        stalls_ns,
    })
}

/// Wake-ups later than `timeout`, per hour of measurement; `None` when none was seen (or
/// nothing was measured). Counts [`HostJitter::late_over_period_ns`], so for a timeout under
/// one period, or when more than [`MAX_STALLS_KEPT`] wake-ups were late, it is a lower bound.
pub fn trips_per_hour(j: &HostJitter, timeout: Duration) -> Option<f64> {
    let timeout_ns = duration_ns(timeout);
    let trips = j
        .late_over_period_ns
        .iter()
        .filter(|&&l| l > timeout_ns)
        .count();
    (trips > 0 && j.duration_s > 0.0).then(|| trips as f64 * 3600.0 / j.duration_s)
}

/// A duration in ns for a reader: "850 ns", "92 µs", "9.2 ms", "21 ms", "1.3 s".
fn human_ns(ns: u64) -> String {
    let ns = ns as f64;
    if ns < 1e3 {
        format!("{ns:.0} ns")
    } else if ns < 1e6 {
        format!("{:.0} µs", ns / 1e3)
    } else if ns < 1e7 {
        format!("{:.1} ms", ns / 1e6)
    } else if ns < 1e9 {
        format!("{:.0} ms", ns / 1e6)
    } else {
        format!("{:.1} s", ns / 1e9)
    }
}

/// An interval in seconds for a reader: "4.5 s", "30 s", "12 min", "3.0 h".
fn human_interval(s: f64) -> String {
    if s < 10.0 {
        format!("{s:.1} s")
    } else if s < 120.0 {
        format!("{s:.0} s")
    } else if s < 7200.0 {
        format!("{:.0} min", s / 60.0)
    } else {
        format!("{:.1} h", s / 3600.0)
    }
}

/// One line for a human: how long the host paused wake-ups and what that means for a
/// command watchdog of `timeout`. `exposed` = a host pause can trip the watchdog (a real
/// arm, or the simulated arm on another core than estimator or controller); when false (the
/// simulated arm on one core with its peers) a pause stops the arm with them, and the line
/// says so instead of predicting trips.
pub fn verdict(j: &HostJitter, timeout: Duration, exposed: bool) -> String {
    let window = format!("{:.1} s", j.duration_s);
    if j.wakeups == 0 {
        return format!("no wake-up measured in {window} (window shorter than one period)");
    }
    let period_ns = j.period_ns.max(1);
    let timeout_ns = duration_ns(timeout);
    let periods = timeout_ns as f64 / period_ns as f64;
    let periods = if (periods - periods.round()).abs() < 1e-9 {
        format!("{periods:.0}")
    } else {
        format!("{periods:.1}")
    };
    let watchdog = format!("{periods}-period ({}) watchdog", human_ns(timeout_ns));
    let paused = format!(
        "this host paused {} at p99.99 (max {})",
        human_ns(j.late_p9999_ns),
        human_ns(j.late_max_ns)
    );
    let steal = j
        .steal_pct
        .map_or(String::new(), |s| format!("; steal {s:.1} %"));
    if !exposed {
        return format!(
            "{paused} in {window}; driver, estimator and controller share one core, so a host \
             pause stops the simulated arm with its peers and cannot trip the {watchdog}{steal}"
        );
    }
    match trips_per_hour(j, timeout) {
        Some(rate) => format!(
            "{paused} in {window}; a {watchdog} would trip about every {}{steal}",
            human_interval(3600.0 / rate)
        ),
        None => format!(
            "{paused}; none of {} wake-ups in {window} was later than the {watchdog} \
             (rarer pauses are not ruled out){steal}",
            j.wakeups
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jitter(stalls_ms: &[f64], duration_s: f64) -> HostJitter {
        let stalls: Vec<u64> = stalls_ms.iter().map(|ms| (ms * 1e6) as u64).collect();
        HostJitter {
            duration_s,
            period_ns: 1_000_000,
            wakeups: (duration_s * 1000.0) as u64,
            late_p50_ns: 60_000,
            late_p99_ns: 250_000,
            late_p9999_ns: 9_200_000,
            late_max_ns: stalls.iter().copied().max().unwrap_or(410_000),
            late_over_period: stalls.len() as u64,
            late_over_period_ns: stalls,
            steal_pct: Some(0.5),
            cpus: vec![0],
        }
    }

    #[test]
    fn trips_per_hour_counts_wakeups_later_than_the_timeout() {
        // 60 s window: two wake-ups over 20 ms, one at 9.2 ms.
        let j = jitter(&[21.0, 25.0, 9.2], 60.0);
        let rate = trips_per_hour(&j, Duration::from_millis(20)).unwrap();
        assert!((rate - 120.0).abs() < 1e-9, "{rate}");
        // 2 ms: all three.
        let rate = trips_per_hour(&j, Duration::from_millis(2)).unwrap();
        assert!((rate - 180.0).abs() < 1e-9, "{rate}");
        // Nothing beyond 30 ms, and nothing at all in a clean window.
        assert_eq!(trips_per_hour(&j, Duration::from_millis(30)), None);
        assert_eq!(
            trips_per_hour(&jitter(&[], 1.0), Duration::from_millis(2)),
            None
        );
        // A pause exactly at the timeout does not trip it.
        assert_eq!(
            trips_per_hour(&jitter(&[20.0], 1.0), Duration::from_millis(20)),
            None
        );
    }

    #[test]
    fn verdict_predicts_trips_when_exposed() {
        let j = jitter(&[21.0, 25.0], 60.0);
        let v = verdict(&j, Duration::from_millis(20), true);
        assert_eq!(
            v,
            "this host paused 9.2 ms at p99.99 (max 25 ms) in 60.0 s; a 20-period (20 ms) \
             watchdog would trip about every 30 s; steal 0.5 %"
        );
        let hourly = verdict(&jitter(&[3.0], 3600.0), Duration::from_millis(2), true);
        assert!(
            hourly.ends_with("would trip about every 60 min; steal 0.5 %"),
            "{hourly}"
        );
    }

    #[test]
    fn verdict_says_none_was_late_in_a_clean_window() {
        let mut j = jitter(&[], 1.0);
        j.late_p9999_ns = 92_000;
        j.steal_pct = None;
        let v = verdict(&j, Duration::from_millis(20), true);
        assert_eq!(
            v,
            "this host paused 92 µs at p99.99 (max 410 µs); none of 1000 wake-ups in 1.0 s \
             was later than the 20-period (20 ms) watchdog (rarer pauses are not ruled out)"
        );
    }

    #[test]
    fn verdict_on_one_core_says_a_pause_cannot_trip_the_watchdog() {
        let j = jitter(&[21.0], 1.0);
        let v = verdict(&j, Duration::from_millis(2), false);
        assert!(v.starts_with("this host paused 9.2 ms at p99.99 (max 21 ms) in 1.0 s;"));
        assert!(v.contains("share one core"), "{v}");
        assert!(
            v.contains("cannot trip the 2-period (2.0 ms) watchdog"),
            "{v}"
        );
        assert!(!v.contains("would trip"), "{v}");
    }

    #[test]
    fn verdict_without_wakeups_says_so() {
        let mut j = jitter(&[], 0.0005);
        j.wakeups = 0;
        assert_eq!(
            verdict(&j, Duration::from_millis(2), true),
            "no wake-up measured in 0.0 s (window shorter than one period)"
        );
    }

    #[test]
    fn human_units() {
        assert_eq!(human_ns(850), "850 ns");
        assert_eq!(human_ns(92_400), "92 µs");
        assert_eq!(human_ns(9_240_000), "9.2 ms");
        assert_eq!(human_ns(21_400_000), "21 ms");
        assert_eq!(human_ns(1_300_000_000), "1.3 s");
        assert_eq!(human_interval(4.5), "4.5 s");
        assert_eq!(human_interval(600.0), "10 min");
        assert_eq!(human_interval(36_000.0), "10.0 h");
    }

    #[test]
    fn measure_records_structurally_sound_figures() {
        let cpu = core_affinity::get_core_ids()
            .and_then(|c| c.first().map(|c| c.id))
            .unwrap_or(0);
        let period = Duration::from_millis(1);
        let j = measure(&[cpu], period, Duration::from_millis(50), 0).unwrap();
        // Structural facts only: a stalled host still meets them.
        assert!((1..=50).contains(&j.wakeups), "{j:?}");
        assert!(j.late_p50_ns <= j.late_p99_ns, "{j:?}");
        assert!(j.late_p99_ns <= j.late_p9999_ns, "{j:?}");
        assert!(j.late_p9999_ns <= j.late_max_ns, "{j:?}");
        assert_eq!(j.period_ns, 1_000_000);
        assert_eq!(j.cpus, vec![cpu]);
        assert_eq!(j.late_over_period, j.late_over_period_ns.len() as u64);
        assert!(j.late_over_period <= j.wakeups);
        assert!(matches!(
            measure(&[], period, period, 0),
            Err(PreflightError::NoCpus)
        ));
        assert!(matches!(
            measure(&[100_000], period, period, 0),
            Err(PreflightError::Pin(PinError::NoSuchCpu {
                cpu: 100_000,
                ..
            }))
        ));
    }
}
