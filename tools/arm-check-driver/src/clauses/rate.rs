//! The timing clauses `rate_and_jitter` and `rate_without_commands`: the tick period the
//! driver keeps, with and without commands. Their figures measure how the host scheduled
//! the driver as much as the driver, so they are reported with the host's steal.

use super::evidence::last_good_sent;
use super::result::{ms, ClauseResult};
use crate::record::{Seen, SessionRecord};

/// p-quantile (0..=1) of sorted values (nearest rank).
fn quantile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

/// Judges the tick rate of `ticks` against period `t` [ns]: mean period within 1 %, p99 of
/// |period − t| below t/2. Fills `r`'s pass, measured figure and values.
fn judge_rate(r: &mut ClauseResult, ticks: &[&Seen], t: f64) {
    if ticks.len() < 10 {
        r.pass = false;
        r.measured = format!("only {} ticks to measure", ticks.len());
        return;
    }
    let (first, last) = (ticks[0], ticks[ticks.len() - 1]);
    let dseq = last.seq.saturating_sub(first.seq);
    if dseq == 0 {
        r.pass = false;
        r.measured = "no progress in seq".to_owned();
        return;
    }
    let mean =
        (i128::from(last.t_publish_ns) - i128::from(first.t_publish_ns)) as f64 / dseq as f64;
    let mut periods: Vec<f64> = ticks
        .windows(2)
        .filter(|w| w[1].seq == w[0].seq + 1)
        .map(|w| (i128::from(w[1].t_publish_ns) - i128::from(w[0].t_publish_ns)) as f64)
        .collect();
    let mut jitter: Vec<f64> = periods.iter().map(|p| (p - t).abs()).collect();
    periods.sort_by(f64::total_cmp);
    jitter.sort_by(f64::total_cmp);
    // Unlike the mean, not moved by isolated host stalls: the period the driver keeps.
    let median = quantile(&periods, 0.5);
    let p99 = quantile(&jitter, 0.99);
    let max = jitter.last().copied().unwrap_or(f64::NAN);
    // Time by which the periods overshoot the jitter limit, in all: to hold against the
    // host's steal over the session.
    let over_limit: f64 = jitter.iter().map(|j| (j - 0.5 * t).max(0.0)).sum();
    let err_pct = (mean - t) / t * 100.0;
    r.pass = err_pct.abs() <= 1.0 && p99 < 0.5 * t;
    r.measured = format!(
        "mean {} ({err_pct:+.3} %), median {}, p99 |jitter| {}, max {} over {} periods",
        ms(mean),
        ms(median),
        ms(p99),
        ms(max),
        jitter.len()
    );
    r.values([
        ("mean_period_ns", mean),
        ("median_period_ns", median),
        ("expected_period_ns", t),
        ("p99_jitter_ns", p99),
        ("max_jitter_ns", max),
        ("jitter_over_limit_ns", over_limit),
        ("periods", jitter.len() as f64),
    ]);
}

/// A rate clause judged on `rec`'s ticks from `first_seq` on (`None`: nothing to measure,
/// with why), with the host's steal during the session noted.
fn rate_clause(
    name: &'static str,
    rec: &SessionRecord,
    expect_rate_hz: f64,
    first_seq: impl FnOnce() -> Result<u64, &'static str>,
) -> ClauseResult {
    let t = 1e9 / expect_rate_hz;
    let limit = format!(
        "mean period {} ± 1 %, p99 |jitter| < {}",
        ms(t),
        ms(0.5 * t)
    );
    ClauseResult::new(name, limit)
        .timing()
        .judged_on(rec, |mut r| {
            let from = match first_seq() {
                Ok(seq) => seq,
                Err(why) => return r.fail(why),
            };
            let ticks: Vec<&Seen> = rec.ticks().filter(|s| s.seq >= from).collect();
            judge_rate(&mut r, &ticks, t);
            if let Some(ms) = rec.host_steal_ms.filter(|&ms| ms > 0.0) {
                r.note(format!(
                    "the host took {ms:.0} ms of CPU time from this VM during the session \
                     (/proc/stat steal)"
                ));
            }
            r
        })
}

/// `rate_and_jitter`: mean tick period within 1 % of `1/expect_rate_hz`, p99 of the period
/// deviation below half a period, measured from tick 1 (tick 0 waits for command 0).
pub fn rate_and_jitter(rec: &SessionRecord, expect_rate_hz: f64) -> ClauseResult {
    let mut r = rate_clause("rate_and_jitter", rec, expect_rate_hz, || Ok(1));
    let scenario_hz = 1e9 / rec.period_ns as f64;
    if rec.error.is_none() && (scenario_hz - expect_rate_hz).abs() > 1e-9 * expect_rate_hz {
        r.note(format!(
            "the scenario's rate is {scenario_hz:.3} Hz, expected {expect_rate_hz} Hz"
        ));
    }
    r
}

/// `rate_without_commands`: the driver keeps its tick rate when no commands come (stale
/// commands, then the safe state): measured over the stale session's silent phase, from the
/// second tick after the last command on, with the same limits as `rate_and_jitter`.
pub fn rate_without_commands(rec: &SessionRecord, expect_rate_hz: f64) -> ClauseResult {
    rate_clause("rate_without_commands", rec, expect_rate_hz, || {
        last_good_sent(rec)
            .map(|c| c.seq + 2)
            .ok_or("the checker sent no command")
    })
}

#[cfg(test)]
mod tests {
    use super::super::fixtures::{good_run, stale_run, T};
    use super::super::{commands_applied, sequence_gaps};
    use super::*;

    #[test]
    fn wrong_rate_fails_rate_and_jitter() {
        let r = good_run(200);
        let c = rate_and_jitter(&r, 980.0);
        assert!(!c.pass, "{c:?}");
        assert!(rate_and_jitter(&r, 995.0).pass, "within 1 %");
    }

    #[test]
    fn large_jitter_fails_rate_and_jitter_even_with_the_right_mean() {
        let mut r = good_run(201);
        for s in r.samples.iter_mut().filter(|s| s.seq % 2 == 1) {
            s.t_publish_ns += 600_000; // alternate 1.6 ms / 0.4 ms periods
        }
        let c = rate_and_jitter(&r, 1000.0);
        assert!(!c.pass, "{c:?}");
    }

    #[test]
    fn rate_without_commands_measures_the_silent_phase_only() {
        let mut r = stale_run(100, 103, 200);
        assert!(rate_without_commands(&r, 1000.0).pass);
        // Ticks 8 ms apart once no command comes (a driver sleeping on a coarse timer).
        for s in r.samples.iter_mut().filter(|s| s.seq > 101) {
            s.t_publish_ns += (s.seq - 101) * 7 * T;
        }
        let c = rate_without_commands(&r, 1000.0);
        assert!(!c.pass, "{c:?}");
        assert!((c.values["mean_period_ns"] - 8e6).abs() < 1e3, "{c:?}");
        assert!(rate_and_jitter(&good_run(200), 1000.0).pass);
    }

    #[test]
    fn the_rate_clauses_are_timing_clauses_and_report_the_median_a_stall_does_not_move() {
        // One tick 20 ms late (the host took the driver's vCPU away): the mean period is
        // 10 % long and the clause fails, but the median is the driver's period.
        let mut r = good_run(200);
        for s in r.samples.iter_mut().filter(|s| s.seq >= 100) {
            s.t_publish_ns += 20 * T;
        }
        let c = rate_and_jitter(&r, 1000.0);
        assert!(c.timing && !c.pass, "{c:?}");
        assert_eq!(c.values["median_period_ns"], T as f64);
        assert!(c.values["mean_period_ns"] > 1.09 * T as f64, "{c:?}");
        assert!(rate_without_commands(&stale_run(100, 103, 200), 1000.0).timing);
        assert!(!commands_applied(&r).timing && !sequence_gaps(&[&r]).timing);
    }
}
