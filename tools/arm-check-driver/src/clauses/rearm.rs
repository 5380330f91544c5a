//! The clause `rearm`: in the safe state only a command with `FLAG_REARM` resumes control,
//! promptly, and the commands after it are applied again.

use shared_types::TorqueCommand;

use super::evidence::{applied, stall_excuse, Index, Tally};
use super::result::ClauseResult;
use crate::plan::CmdKind;
use crate::record::{Sent, SessionRecord};

/// `rearm`: in the safe state, valid commands without `FLAG_REARM` are ignored; the one with
/// it (answering j) ends the safe state within 2 samples, after which `applied_cmd_seq`
/// follows the commands again.
pub fn rearm(rec: &SessionRecord) -> ClauseResult {
    let limit = "commands without FLAG_REARM ignored in the safe state; FLAG_SAFE_STATE clear \
                 ≤ 2 samples after the first FLAG_REARM command that reached the driver in \
                 time; then commands applied again";
    ClauseResult::new("rearm", limit).judged_on(rec, |r| judge_rearm(r, rec))
}

fn judge_rearm(mut r: ClauseResult, rec: &SessionRecord) -> ClauseResult {
    let ix = Index::new(rec);
    let Some(s1) = rec.ticks().find(|s| s.safe()) else {
        return r.fail("never entered the safe state (stale commands), so nothing to re-arm");
    };
    let rearms: Vec<&Sent> = rec
        .sent
        .iter()
        .filter(|c| c.flags & TorqueCommand::FLAG_REARM != 0)
        .collect();
    let Some(&first_rearm) = rearms.first() else {
        return r.fail(format!(
            "the run ended before the checker sent FLAG_REARM (safe from sample {})",
            s1.seq
        ));
    };
    let (ignored, applied_without_rearm) =
        ignored_before_rearm(&mut r, rec, &ix, s1.seq, first_rearm.seq);
    // The checker asks for the re-arm on every safe sample (as `arm-controller --rearm`
    // does); one it sent too late, or that met a tick the host started late, proves nothing.
    let late_rearms = |before: u64| {
        rearms
            .iter()
            .filter(|c| c.seq < before && !ix.on_time(c))
            .count()
    };
    let Some(first_clear) = rec.ticks().find(|s| s.seq > first_rearm.seq && !s.safe()) else {
        let last_seq = rec.ticks().last().map_or(0, |s| s.seq);
        r.note(format!(
            "{} FLAG_REARM commands sent, {} of them late or on host-late ticks",
            rearms.len(),
            late_rearms(u64::MAX)
        ));
        return r.fail(format!(
            "still in the safe state {} samples after FLAG_REARM on {}",
            last_seq.saturating_sub(first_rearm.seq),
            first_rearm.seq
        ));
    };
    // The re-arm the driver had to act on: the first on time before it cleared (none: it
    // cleared on one the checker's stamps cannot vouch for, which is no fault either).
    let j = rearms
        .iter()
        .copied()
        .filter(|c| c.seq < first_clear.seq)
        .find(|c| ix.on_time(c));
    let j_seq = j.map_or(first_clear.seq.saturating_sub(1), |c| c.seq);
    let after = first_clear.seq - j_seq;
    if late_rearms(first_clear.seq) > 0 {
        r.note(format!(
            "{} FLAG_REARM commands before the clear were late or met host-late ticks",
            late_rearms(first_clear.seq)
        ));
    }
    let (t, back_in_safe) = judge_after_clear(&mut r, rec, &ix, first_clear.seq);
    // A re-entry the checker's lateness explains cuts the run short; then one applied
    // command must do, otherwise 20.
    let needed = if back_in_safe && t.violations == 0 {
        1
    } else {
        20
    };
    r.pass = applied_without_rearm == 0 && after <= 2 && t.violations == 0 && t.checked >= needed;
    r.measured = format!(
        "safe from sample {}; {ignored} commands without FLAG_REARM ignored, \
         {applied_without_rearm} applied; clear {after} sample(s) after FLAG_REARM on {}; then \
         {} applied, {} not",
        s1.seq, j_seq, t.checked, t.violations
    );
    if t.excused() > 0 {
        r.note(t.describe());
    }
    r.values([
        ("first_safe_seq", s1.seq as f64),
        ("rearm_seq", j_seq as f64),
        ("samples_to_clear", after as f64),
    ]);
    t.record(&mut r);
    r
}

/// The valid commands sent in the safe state (from sample `s1`) before the first re-arm:
/// (ignored, applied). They must be ignored; the first applied one is noted.
fn ignored_before_rearm(
    r: &mut ClauseResult,
    rec: &SessionRecord,
    ix: &Index<'_>,
    s1: u64,
    first_rearm: u64,
) -> (u64, u64) {
    let (mut ignored, mut applied_without_rearm) = (0u64, 0u64);
    for c in rec
        .sent
        .iter()
        .filter(|c| c.seq >= s1 && c.seq < first_rearm && c.kind == CmdKind::Good)
    {
        let Some(next) = ix.sample(c.seq + 1) else {
            continue;
        };
        if next.safe() && next.applied().is_none() {
            ignored += 1;
        } else {
            r.first(&mut applied_without_rearm, || {
                format!(
                    "command {} without FLAG_REARM → sample {}: FLAG_SAFE_STATE {}, \
                     applied_cmd_seq {}",
                    c.seq,
                    next.seq,
                    next.safe(),
                    applied(next)
                )
            });
        }
    }
    (ignored, applied_without_rearm)
}

/// Judges the samples from the first clear one (`first_clear`) on: each reports the command
/// answering the sample before it, until the driver is back in its safe state (then a
/// violation unless [`stall_excuse`] explains it). Returns the tally and whether it went back.
fn judge_after_clear(
    r: &mut ClauseResult,
    rec: &SessionRecord,
    ix: &Index<'_>,
    first_clear: u64,
) -> (Tally, bool) {
    let mut t = Tally::default();
    for s in rec.ticks().filter(|s| s.seq >= first_clear) {
        if s.safe() {
            // Stale again: the driver's fault only if the checker answered the preceding
            // timeout window in time on ticks the host ran in time.
            match stall_excuse(rec, s.seq) {
                Some(why) => {
                    t.host_late += 1;
                    r.note(format!("sample {} back in the safe state: {why}", s.seq));
                }
                None => {
                    t.violations += 1;
                    r.note(format!(
                        "sample {} back in the safe state though every command before it was \
                         on time",
                        s.seq
                    ));
                }
            }
            return (t, true);
        }
        let Some(c) = ix.command(s.seq - 1) else {
            continue;
        };
        if s.applied() == Some(c.seq) {
            t.checked += 1;
        } else if let Some(e) = ix.excuse(c, s) {
            t.excuse(e);
        } else {
            r.first(&mut t.violations, || {
                format!(
                    "sample {} after the re-arm: applied_cmd_seq {}",
                    s.seq,
                    applied(s)
                )
            });
        }
    }
    (t, false)
}

#[cfg(test)]
mod tests {
    use super::super::fixtures::{sample, sent, stale_run, T};
    use super::*;
    use shared_types::{SensorSample, NO_COMMAND_SEQ};

    /// Safe from 103 (after commands up to 100); commands 103, 104 ignored; re-arms
    /// answering the samples `rearms` lists, sent at the given times; then clear samples
    /// from `clear` on, each applying the command before it.
    fn rearmed_run(rearms: &[(u64, u64)], clear: u64) -> SessionRecord {
        let at = |k: u64| 10 * T + k * T;
        let mut r = stale_run(100, 103, clear);
        for k in 103..105 {
            r.sent.push(sent(k, at(k) + 100_000, CmdKind::Good, 1.0));
        }
        for &(k, t_sent) in rearms {
            let mut re = sent(k, t_sent, CmdKind::Good, 1.0);
            re.flags = TorqueCommand::FLAG_REARM;
            r.sent.push(re);
        }
        for k in clear..150 {
            r.samples.push(sample(k, at(k), k - 1, 1.0, 0));
            r.sent.push(sent(k, at(k) + 100_000, CmdKind::Good, 1.0));
        }
        r
    }

    #[test]
    fn rearm_clause_needs_ignored_commands_then_a_prompt_exit_from_safe_state() {
        // Safe from 103; commands 103, 104 ignored; 105 re-arms; applied from 106 on.
        let r = rearmed_run(&[(105, 10 * T + 105 * T + 100_000)], 106);
        let c = rearm(&r);
        assert!(c.pass, "{c:?}");
        assert_eq!(c.values["samples_to_clear"], 1.0);
        // A driver that applies command 104 without the re-arm flag fails.
        let mut bad = r.clone();
        bad.samples[105].flags = 0;
        bad.samples[105].applied_cmd_seq = 104;
        assert!(!rearm(&bad).pass);
    }

    #[test]
    fn a_re_arm_that_came_too_late_is_asked_for_again_and_the_next_one_counts() {
        // Safe from 103; commands 103, 104 ignored; the re-arm answering 105 is sent after
        // sample 106, which is still safe; the one answering 106 clears it at 107.
        let r = rearmed_run(
            &[
                (105, 10 * T + 106 * T + 10),
                (106, 10 * T + 106 * T + 100_000),
            ],
            107,
        );
        let c = rearm(&r);
        assert!(c.pass, "{c:?}");
        assert_eq!(c.values["rearm_seq"], 106.0);
        assert_eq!(c.values["samples_to_clear"], 1.0);
        assert!(
            c.detail.contains("1 FLAG_REARM commands before the clear"),
            "{c:?}"
        );
        // The one answering 106 on time, and still safe at 109: the driver's fault.
        let mut slow = r.clone();
        for s in slow
            .samples
            .iter_mut()
            .filter(|s| (107..109).contains(&s.seq))
        {
            s.flags = SensorSample::FLAG_SAFE_STATE;
            s.applied_cmd_seq = NO_COMMAND_SEQ;
        }
        assert!(!rearm(&slow).pass);
    }
}
