//! The clauses about the sample stream itself, judged on every session that ran:
//! `sequence_gaps`, `timestamps_monotonic` and `sample_headers`.

use shared_types::CONTRACT_VERSION;

use super::result::{ms, ClauseResult};
use crate::record::{Seen, SessionRecord};

/// A clause judged on every session of `recs`.
fn on_every_session(
    name: &'static str,
    limit: impl Into<String>,
    recs: &[&SessionRecord],
) -> ClauseResult {
    let mut r = ClauseResult::new(name, limit);
    r.sessions = recs.iter().map(|rec| rec.name.to_owned()).collect();
    r
}

/// Whether the samples between `prev` and `next` (exclusive) were lost in the checker's own
/// subscriber queue rather than never published: iceoryx2 keeps the newest
/// `STAGE_BUFFER_SIZE` samples (the queue it asked for) and overwrites older ones (safe overflow), so a
/// checker the host did not run for that many periods loses samples the driver did publish.
/// Then the queue held `next` and the `depth − 1` samples after it when the checker took
/// `next`: sample `next + depth − 1` had been published before `next` was received.
fn lost_by_checker(rec: &SessionRecord, prev: &Seen, next: &Seen) -> bool {
    let depth = shared_types::STAGE_BUFFER_SIZE as u64;
    // The driver's final (`FLAG_STOPPING`) sample counts: it fills the queue like any other.
    next.seq > prev.seq + 1
        && rec
            .samples
            .iter()
            .find(|s| s.seq == next.seq + depth - 1)
            .is_some_and(|s| s.t_publish_ns <= next.t_receive_ns)
}

/// `sequence_gaps`: every run's samples count 0, 1, 2, … without gaps or repeats. Samples
/// lost in the checker's own queue while the host did not run it (`lost_by_checker`) are
/// counted apart and are no gap of the driver's.
pub fn sequence_gaps(recs: &[&SessionRecord]) -> ClauseResult {
    let mut r = on_every_session(
        "sequence_gaps",
        "0 missing, 0 repeated (samples the checker's own queue overwrote while the host \
         did not run it are counted apart)",
        recs,
    );
    let (mut missing, mut repeated, mut lost, mut total) = (0u64, 0u64, 0u64, 0u64);
    for rec in recs {
        let mut prev: Option<&Seen> = None;
        for s in rec.ticks() {
            total += 1;
            match prev {
                None if s.seq != 0 => {
                    missing += s.seq;
                    r.note(format!("{}: first sample has seq {}", rec.name, s.seq));
                }
                Some(p) if s.seq > p.seq + 1 && lost_by_checker(rec, p, s) => {
                    if lost == 0 {
                        r.note(format!(
                            "{}: samples {}..{} overwritten in the checker's queue (it received \
                             {} {} after {})",
                            rec.name,
                            p.seq + 1,
                            s.seq,
                            s.seq,
                            ms(s.t_receive_ns.saturating_sub(p.t_receive_ns) as f64),
                            p.seq
                        ));
                    }
                    lost += s.seq - p.seq - 1;
                }
                Some(p) if s.seq > p.seq + 1 => {
                    missing += s.seq - p.seq - 1;
                    if missing == s.seq - p.seq - 1 {
                        r.note(format!("{}: seq {} follows {}", rec.name, s.seq, p.seq));
                    }
                }
                Some(p) if s.seq <= p.seq => {
                    r.first(&mut repeated, || {
                        format!("{}: seq {} after {}", rec.name, s.seq, p.seq)
                    });
                }
                _ => {}
            }
            if prev.is_none_or(|p| s.seq > p.seq) {
                prev = Some(s);
            }
        }
    }
    r.pass = missing == 0 && repeated == 0 && total > 0;
    r.measured = format!(
        "{missing} missing, {repeated} repeated in {total} samples of {} runs \
         ({lost} lost in the checker's queue)",
        recs.len()
    );
    r.values([
        ("missing", missing as f64),
        ("repeated", repeated as f64),
        ("lost_by_checker", lost as f64),
        ("samples", total as f64),
    ]);
    r
}

/// `timestamps_monotonic`: `t_publish_ns` strictly increasing, `sim_time_s` non-decreasing,
/// and `t_publish_ns` on this machine's `CLOCK_MONOTONIC` (between 0 and 1 s before the
/// checker received the sample).
pub fn timestamps_monotonic(recs: &[&SessionRecord]) -> ClauseResult {
    let mut r = on_every_session(
        "timestamps_monotonic",
        "t_publish strictly increasing, sim_time non-decreasing, t_publish on CLOCK_MONOTONIC \
         (0 ≤ receive − publish < 1 s)",
        recs,
    );
    let (mut not_increasing, mut sim_back, mut off_clock, mut total) = (0u64, 0u64, 0u64, 0u64);
    let mut max_age = 0i128;
    for rec in recs {
        let mut prev: Option<&Seen> = None;
        for s in rec.ticks() {
            total += 1;
            let age = i128::from(s.t_receive_ns) - i128::from(s.t_publish_ns);
            max_age = max_age.max(age);
            if !(0..1_000_000_000).contains(&age) {
                r.first(&mut off_clock, || {
                    format!(
                        "{}: sample {} published at {} ns, received at {} ns",
                        rec.name, s.seq, s.t_publish_ns, s.t_receive_ns
                    )
                });
            }
            if let Some(p) = prev {
                if s.t_publish_ns <= p.t_publish_ns {
                    r.first(&mut not_increasing, || {
                        format!(
                            "{}: t_publish of sample {} ≤ that of {}",
                            rec.name, s.seq, p.seq
                        )
                    });
                }
                if s.sim_time_s < p.sim_time_s || s.sim_time_s.is_nan() {
                    r.first(&mut sim_back, || {
                        format!(
                            "{}: sim_time {} of sample {} after {}",
                            rec.name, s.sim_time_s, s.seq, p.sim_time_s
                        )
                    });
                }
            }
            prev = Some(s);
        }
    }
    r.pass = not_increasing == 0 && sim_back == 0 && off_clock == 0 && total > 0;
    r.measured = format!(
        "{not_increasing} non-increasing t_publish, {sim_back} decreasing sim_time, {off_clock} \
         off-clock in {total} samples (max publish→receive {})",
        ms(max_age as f64)
    );
    r.values([
        ("not_increasing", not_increasing as f64),
        ("sim_time_decreasing", sim_back as f64),
        ("off_clock", off_clock as f64),
        ("max_age_ns", max_age as f64),
    ]);
    r
}

/// `sample_headers`: every sample (the final one too) speaks [`CONTRACT_VERSION`] and
/// carries the scenario's `n_links`.
pub fn sample_headers(recs: &[&SessionRecord]) -> ClauseResult {
    let mut r = on_every_session(
        "sample_headers",
        format!("contract_version = {CONTRACT_VERSION}, n_links = scenario n"),
        recs,
    );
    let (mut bad, mut total) = (0u64, 0u64);
    for rec in recs {
        for s in &rec.samples {
            total += 1;
            if s.contract_version != CONTRACT_VERSION || s.n_links as usize != rec.n {
                r.first(&mut bad, || {
                    format!(
                        "{}: sample {} has contract_version {}, n_links {} (scenario n = {})",
                        rec.name, s.seq, s.contract_version, s.n_links, rec.n
                    )
                });
            }
        }
    }
    r.pass = bad == 0 && total > 0;
    r.measured = format!("{bad} bad headers in {total} samples");
    r.values([("bad", bad as f64)]);
    r
}

#[cfg(test)]
mod tests {
    use super::super::commands_applied;
    use super::super::fixtures::good_run;
    use super::*;

    #[test]
    fn missing_and_repeated_seq_fail_sequence_gaps() {
        let mut r = good_run(50);
        r.samples.remove(10);
        let c = sequence_gaps(&[&r]);
        assert!(!c.pass);
        assert_eq!(c.values["missing"], 1.0);
        let mut r = good_run(50);
        let dup = r.samples[5];
        r.samples.insert(6, dup);
        assert_eq!(sequence_gaps(&[&r]).values["repeated"], 1.0);
    }

    #[test]
    fn foreign_clock_and_backward_time_fail_timestamps() {
        let mut r = good_run(50);
        r.samples[20].t_publish_ns += 5_000_000_000; // in the future: not our clock
        let c = timestamps_monotonic(&[&r]);
        assert!(!c.pass);
        assert_eq!(c.values["off_clock"], 1.0);
        let mut r = good_run(50);
        r.samples[20].sim_time_s = -1.0;
        assert!(!timestamps_monotonic(&[&r]).pass);
    }

    #[test]
    fn wrong_header_fails_sample_headers() {
        let mut r = good_run(20);
        r.samples[3].contract_version = CONTRACT_VERSION + 1;
        assert!(!sample_headers(&[&r]).pass);
        let mut r = good_run(20);
        r.samples[3].n_links = 3;
        assert!(!sample_headers(&[&r]).pass);
    }

    #[test]
    fn samples_the_checkers_queue_overwrote_are_no_gap_but_a_skipped_seq_is() {
        // The host did not run the checker for 30 periods after it took sample 99: the
        // driver published 100..=129 meanwhile, the queue (16 deep) kept 114..=129, and
        // the checker took them at once when it ran again.
        let mut r = good_run(300);
        let resume = r.samples[129].t_publish_ns + 10_000;
        for s in r
            .samples
            .iter_mut()
            .filter(|s| (114..=129).contains(&s.seq))
        {
            s.t_receive_ns = resume;
        }
        r.samples.retain(|s| !(100..114).contains(&s.seq));
        let c = sequence_gaps(&[&r]);
        assert!(c.pass, "{c:?}");
        assert_eq!(c.values["lost_by_checker"], 14.0);
        assert_eq!(c.values["missing"], 0.0);
        // The driver still ran all its cycles.
        let c = commands_applied(&r);
        assert!(c.pass, "{c:?}");
        // A driver that skips seq 100..=113 while the checker keeps up: a gap.
        let mut r = good_run(300);
        r.samples.retain(|s| !(100..114).contains(&s.seq));
        let c = sequence_gaps(&[&r]);
        assert!(!c.pass, "{c:?}");
        assert_eq!(c.values["missing"], 14.0);
        assert_eq!(c.values["lost_by_checker"], 0.0);
    }
}
