//! The clauses about the watchdog, judged on the session that falls silent after a warm-up:
//! `safe_state_on_stale_command` (the samples show the safe state in time, with the safe
//! torque) and `safe_stop_in_summary` (the driver's `driver_summary.json` agrees with them).

use arm_control::config::SafeAction;
use arm_schema::{Fault, SafeStop};

use super::evidence::{applied, last_good_sent, stall_excuse, torque_eq, torques, Index};
use super::result::{ms, ClauseResult};
use crate::plan::CmdKind;
use crate::record::{Seen, Sent, SessionRecord};
use shared_types::MAX_LINKS;

/// The stale-command stop of a session that fell silent after a warm-up.
struct StaleEpisode<'a> {
    /// The last good command before the stop: the last one sent, or, for a stop during the
    /// warm-up, the last one answering a sample before it.
    last: &'a Sent,
    /// The first sample with `FLAG_SAFE_STATE`, if any.
    first_safe: Option<&'a Seen>,
    /// For a stop before the checker fell silent: why that is no fault of the driver's
    /// ([`stall_excuse`]), or `Err` if nothing explains it.
    early: Option<std::result::Result<String, ()>>,
}

/// Finds the session's stale-command stop: the first safe state, and the last good command
/// before it. A stop during the warm-up (a host stall kept the checker's commands from the
/// driver, or the driver's tick from the host, for the timeout) is the stop the session
/// provokes, only earlier. `None` if the checker sent no good command.
fn stale_episode(rec: &SessionRecord) -> Option<StaleEpisode<'_>> {
    let silent_after = last_good_sent(rec)?;
    let first_safe = rec.ticks().find(|s| s.safe());
    let (last, early) = match first_safe {
        Some(s1) if s1.seq <= silent_after.seq => {
            let last = rec
                .sent
                .iter()
                .filter(|c| c.kind == CmdKind::Good && c.seq < s1.seq)
                .max_by_key(|c| c.seq)?;
            (last, Some(stall_excuse(rec, s1.seq).ok_or(())))
        }
        _ => (silent_after, None),
    };
    Some(StaleEpisode {
        last,
        first_safe,
        early,
    })
}

/// The last command seq the samples up to `first_safe` report applied.
fn last_applied(rec: &SessionRecord, first_safe: u64) -> Option<u64> {
    rec.ticks()
        .filter(|s| s.seq <= first_safe)
        .filter_map(Seen::applied)
        .max()
}

/// `safe_state_on_stale_command`: after the last command (answering sample k), the first
/// sample with `FLAG_SAFE_STATE` comes no later than k + `command_timeout_periods` + 1, and
/// every later sample carries it with `applied_cmd_seq = NO_COMMAND_SEQ` and the safe torque
/// (the commands the checker still sends in it are ignored). A stop before the checker fell
/// silent is judged the same way when [`stall_excuse`] explains it (see `stale_episode`),
/// and fails when every command of its timeout window was on time.
pub fn safe_state_on_stale_command(rec: &SessionRecord) -> ClauseResult {
    let limit = format!(
        "first FLAG_SAFE_STATE sample ≤ last answered + {} + 1; then NO_COMMAND_SEQ, {}",
        rec.timeout_periods,
        match rec.safe_action {
            SafeAction::ZeroTorque => "zero torque",
            SafeAction::HoldLast => "last torque held",
        }
    );
    ClauseResult::new("safe_state_on_stale_command", limit).judged_on(rec, |r| match stale_episode(
        rec,
    ) {
        Some(episode) => judge_stale_stop(r, rec, &episode),
        None => r.fail("the checker sent no command"),
    })
}

fn judge_stale_stop(
    mut r: ClauseResult,
    rec: &SessionRecord,
    episode: &StaleEpisode<'_>,
) -> ClauseResult {
    let k0 = episode.last.seq;
    let limit_seq = k0 + rec.timeout_periods + 1;
    match (&episode.early, episode.first_safe) {
        (Some(Ok(why)), Some(s1)) => r.note(format!(
            "safe from sample {} before the checker fell silent: {why}; judged as that stop",
            s1.seq
        )),
        (Some(Err(())), Some(s1)) => {
            r.note(format!(
                "already in the safe state at sample {} while every command of the timeout \
                 window before it was on time",
                s1.seq
            ));
            return r.fail(format!(
                "safe state before the commands stopped (sample {})",
                s1.seq
            ));
        }
        _ => {}
    }
    let Some(s1) = episode.first_safe else {
        let last_seq = rec.ticks().last().map_or(0, |s| s.seq);
        return r.fail(format!(
            "no FLAG_SAFE_STATE in samples {}..={last_seq} after the last command (answering {k0})",
            k0 + 1
        ));
    };
    // What the driver last applied by its own samples' account: normally command k0; an
    // earlier one only if the later commands reached it too late through no fault of its
    // own (checker late, host stall).
    let Some(k_ref) = last_applied(rec, s1.seq) else {
        return r.fail(format!(
            "no sample before {} reports an applied command",
            s1.seq
        ));
    };
    let ix = Index::new(rec);
    let unapplied = unapplied_before_safe(&mut r, rec, &ix, k_ref, s1.seq);
    if k_ref < k0 && unapplied == 0 {
        r.note(format!(
            "the driver last applied command {k_ref}: {}..={k0} reached it late (checker or \
             host stall)",
            k_ref + 1
        ));
    }
    let held = held_torque(&ix, k_ref, s1);
    let began_by = safe_state_began_by(&mut r, rec, s1.seq);
    let (after, bad_after) = judge_safe_samples(&mut r, rec, s1.seq, held);
    let dt = i128::from(s1.t_publish_ns) - i128::from(episode.last.t_sent_ns);
    r.pass = began_by <= limit_seq && bad_after == 0 && after >= 5 && unapplied == 0;
    r.measured = format!(
        "first safe sample {} = last answered {k0} + {}, {} after the last command; {} of {after} \
         later samples not safe",
        s1.seq,
        s1.seq - k0,
        ms(dt as f64),
        bad_after
    );
    if after < 5 {
        r.note(format!(
            "only {after} samples in the safe state seen (need 5)"
        ));
    }
    r.values([
        ("last_answered", k0 as f64),
        ("first_safe_seq", s1.seq as f64),
        ("limit_seq", limit_seq as f64),
        ("time_to_safe_ns", dt as f64),
    ]);
    r
}

/// Of the good commands after `k_ref` and before the safe state at `s1`, those that were on
/// time and yet not applied (each on time must have been; the first is noted).
fn unapplied_before_safe(
    r: &mut ClauseResult,
    rec: &SessionRecord,
    ix: &Index<'_>,
    k_ref: u64,
    s1: u64,
) -> u64 {
    let mut unapplied = 0u64;
    for c in rec
        .sent
        .iter()
        .filter(|c| c.kind == CmdKind::Good && c.seq > k_ref && c.seq < s1)
    {
        if let Some(next) = ix
            .sample(c.seq + 1)
            .filter(|next| ix.excuse(c, next).is_none())
        {
            r.first(&mut unapplied, || {
                format!(
                    "command {} was on time but sample {} reports applied_cmd_seq {}",
                    c.seq,
                    next.seq,
                    applied(next)
                )
            });
        }
    }
    unapplied
}

/// The torque held in the safe state (`hold_last`): the one reported with command `k_ref`,
/// unless a later report was overwritten in the checker's queue; then the safe state's own
/// (first safe sample `s1`), which must stay constant.
fn held_torque(ix: &Index<'_>, k_ref: u64, s1: &Seen) -> Option<[f64; MAX_LINKS]> {
    let unseen = (k_ref + 1..s1.seq).any(|j| ix.sample(j).is_none());
    if unseen {
        Some(s1.applied_torque_nm)
    } else {
        ix.sample(k_ref + 1).map(|s| s.applied_torque_nm)
    }
}

/// Where the safe state first seen at sample `s1` began: at `s1`, or, if the samples before
/// it were overwritten in the checker's queue, somewhere after the last one it received.
fn safe_state_began_by(r: &mut ClauseResult, rec: &SessionRecord, s1: u64) -> u64 {
    let before = rec
        .ticks()
        .filter(|s| s.seq < s1)
        .map(|s| s.seq)
        .max()
        .unwrap_or(0);
    if before + 1 < s1 {
        r.note(format!(
            "samples {}..{s1} were overwritten in the checker's queue: the safe state began \
             after {before}",
            before + 1,
        ));
        before + 1
    } else {
        s1
    }
}

/// Judges the samples from `s1` on: each must be safe, report no applied command and the
/// safe torque (zero, or `held`). Returns (samples judged, bad ones).
fn judge_safe_samples(
    r: &mut ClauseResult,
    rec: &SessionRecord,
    s1: u64,
    held: Option<[f64; MAX_LINKS]>,
) -> (u64, u64) {
    let n = rec.n;
    let (mut after, mut bad_after) = (0u64, 0u64);
    for s in rec.ticks().filter(|s| s.seq >= s1) {
        after += 1;
        let torque_ok = match rec.safe_action {
            SafeAction::ZeroTorque => s.applied_torque_nm[..n].iter().all(|u| *u == 0.0),
            SafeAction::HoldLast => {
                held.is_some_and(|h| (0..n).all(|i| torque_eq(s.applied_torque_nm[i], h[i])))
            }
        };
        if !s.safe() || s.applied().is_some() || !torque_ok {
            r.first(&mut bad_after, || {
                format!(
                    "sample {} in the safe state: FLAG_SAFE_STATE {}, applied_cmd_seq {}, torque {}",
                    s.seq,
                    s.safe(),
                    applied(s),
                    torques(s, n)
                )
            });
        }
    }
    (after, bad_after)
}

/// `safe_stop_in_summary`: `driver_summary.json` has `safe_stop` with `fault`, `cycle`,
/// `last_good_cycle` (= the last command the samples report applied), `time_to_safe_ns`,
/// `detail`.
pub fn safe_stop_in_summary(rec: &SessionRecord) -> ClauseResult {
    let p = rec.timeout_periods;
    let limit = format!(
        "driver_summary.json safe_stop: last_good_cycle = last applied per the samples, \
         cycle ≤ last answered + {p} + 1, {} ≤ time_to_safe ≤ its command → first safe \
         sample",
        ms((p.saturating_sub(1) * rec.period_ns) as f64)
    );
    ClauseResult::new("safe_stop_in_summary", limit).judged_on(rec, |r| {
        let summary = match &rec.summary {
            Ok(s) => s,
            Err(e) => return r.fail(e.clone()),
        };
        let Some(stop) = &summary.safe_stop else {
            return r.fail("no safe_stop object (found null)");
        };
        // The stop the session provoked, or an earlier one a host stall explains (judged
        // as such by `safe_state_on_stale_command`).
        match stale_episode(rec) {
            Some(episode) => judge_summary_stop(r, rec, stop, &episode),
            None => r.fail("the checker sent no command"),
        }
    })
}

fn judge_summary_stop(
    mut r: ClauseResult,
    rec: &SessionRecord,
    stop: &SafeStop,
    episode: &StaleEpisode<'_>,
) -> ClauseResult {
    let (p, t) = (rec.timeout_periods, rec.period_ns);
    let (fault, cycle, last_good, tts) = (
        stop.fault,
        stop.cycle,
        stop.last_good_cycle,
        stop.time_to_safe_ns,
    );
    let k0 = episode.last.seq;
    let first_safe = episode.first_safe;
    // The summary must agree with the samples: its last good cycle is the last command they
    // report applied (k0 unless the last commands reached the driver late).
    let k_ref = first_safe
        .and_then(|s| last_applied(rec, s.seq))
        .unwrap_or(k0);
    // A later last good cycle than the samples show is the driver's word only where the
    // sample reporting it was overwritten in the checker's queue.
    let unseen_report = last_good > k_ref
        && first_safe.is_some_and(|s| last_good < s.seq)
        && rec.sample(last_good + 1).is_none()
        && rec
            .command(last_good)
            .is_some_and(|c| c.kind == CmdKind::Good);
    if unseen_report {
        r.note(format!(
            "sample {} (reporting command {last_good} applied) was overwritten in the \
             checker's queue",
            last_good + 1
        ));
    }
    let agrees = last_good == k_ref || unseen_report;
    // The driver measures from the command's arrival to its decision, the checker from
    // sending the command to receiving the first safe sample: the driver's figure must lie
    // within the checker's (plus a tenth of a period for the clocks' read-out order), and
    // be at least (timeout − 1) periods: a stale command is one that is that old.
    let outer = first_safe
        .zip(rec.command(if agrees { last_good } else { k_ref }))
        .map(|(s, c)| s.t_publish_ns.saturating_sub(c.t_sent_ns));
    let lower = p.saturating_sub(1) * t;
    let upper = outer.map_or(1_000_000_000, |o| o + t / 10);
    r.pass = agrees && cycle > last_good && cycle <= k0 + p + 1 && tts >= lower && tts <= upper;
    r.measured = format!(
        "fault {fault}, cycle {cycle}, last_good_cycle {last_good} (samples: {k_ref}), \
         time_to_safe {} (checker saw {})",
        ms(tts as f64),
        outer.map_or("no safe sample".to_owned(), |o| ms(o as f64))
    );
    r.note(format!("detail: {}", stop.detail));
    if fault != Fault::StaleCommand {
        r.note(format!(
            "fault \"{fault}\" (the SDK calls a silent controller stale_command)"
        ));
    }
    r.values([
        ("time_to_safe_ns", tts as f64),
        ("cycle", cycle as f64),
        ("last_good_cycle", last_good as f64),
    ]);
    r
}

#[cfg(test)]
mod tests {
    use super::super::fixtures::{stale_run, stale_stop, summary, T};
    use super::*;

    /// `rec` with a summary whose safe stop is `stop`.
    fn with_stop(rec: &mut SessionRecord, stop: Option<SafeStop>) {
        rec.summary = Ok(summary(150, stop));
    }

    #[test]
    fn safe_state_in_time_passes_and_late_fails() {
        let r = stale_run(100, 103, 150);
        let c = safe_state_on_stale_command(&r);
        assert!(c.pass, "{c:?}");
        assert_eq!(c.values["first_safe_seq"], 103.0);
        let late = stale_run(100, 104, 150);
        assert!(!safe_state_on_stale_command(&late).pass);
        let never = stale_run(100, 10_000, 150);
        assert!(!safe_state_on_stale_command(&never).pass);
    }

    #[test]
    fn a_last_command_sent_late_moves_the_reference_back_and_an_unapplied_one_fails() {
        // Command 100 sent after sample 101: the driver last applied 99; still a pass, and
        // the summary must then say 99.
        let mut r = stale_run(100, 103, 150);
        r.samples[101].applied_cmd_seq = 99;
        r.samples[102].applied_cmd_seq = 99;
        r.sent[100].t_sent_ns = r.samples[101].t_publish_ns + 1;
        let c = safe_state_on_stale_command(&r);
        assert!(c.pass, "{c:?}");
        assert!(c.detail.contains("last applied command 99"), "{c:?}");
        with_stop(&mut r, Some(stale_stop(102, 99, 2_500_000)));
        let c = safe_stop_in_summary(&r);
        assert!(c.pass, "{c:?}");
        // Command 100 on time but not applied: the driver's fault.
        let mut r = stale_run(100, 103, 150);
        r.samples[101].applied_cmd_seq = 99;
        r.samples[102].applied_cmd_seq = 99;
        assert!(!safe_state_on_stale_command(&r).pass);
    }

    #[test]
    fn torque_in_the_safe_state_fails_the_stale_clause() {
        let mut r = stale_run(100, 103, 150);
        r.samples[120].applied_torque_nm[0] = 1.0;
        assert!(!safe_state_on_stale_command(&r).pass);
    }

    #[test]
    fn summary_safe_stop_is_checked_field_by_field() {
        let mut r = stale_run(100, 103, 150);
        with_stop(&mut r, Some(stale_stop(102, 100, 2_000_000)));
        let c = safe_stop_in_summary(&r);
        assert!(c.pass, "{c:?}");
        assert!(c.detail.contains("detail: no fresh command"), "{c:?}");
        with_stop(&mut r, Some(stale_stop(102, 99, 2_000_000)));
        assert!(!safe_stop_in_summary(&r).pass);
        with_stop(&mut r, None);
        assert!(!safe_stop_in_summary(&r).pass);
        // Another fault is named in the detail; the figures are what is judged.
        let mut stop = stale_stop(102, 100, 2_000_000);
        stop.fault = Fault::ControllerLost;
        with_stop(&mut r, Some(stop));
        let c = safe_stop_in_summary(&r);
        assert!(c.pass, "{c:?}");
        assert!(c.detail.contains("fault \"controller_lost\""), "{c:?}");
        assert!(c.measured.starts_with("fault controller_lost,"), "{c:?}");
        // A summary that did not parse fails with why.
        r.summary = Err("driver_summary.json does not parse: missing field `cycle`".into());
        let c = safe_stop_in_summary(&r);
        assert!(!c.pass && c.measured.contains("missing field"), "{c:?}");
    }

    #[test]
    fn a_safe_state_in_the_warm_up_is_judged_as_the_stop_when_a_stall_explains_it() {
        // The checker answers 0..=100, but the driver is safe from sample 51 on.
        let mut r = stale_run(100, 51, 150);
        // Every command before it on time: the driver had no reason.
        let c = safe_state_on_stale_command(&r);
        assert!(!c.pass, "{c:?}");
        assert!(c.measured.contains("before the commands stopped"), "{c:?}");
        // Command 50 sent after sample 51 by the stamps, but the checker measured no delay
        // of its own: the driver's stamps alone excuse nothing.
        r.sent[50].t_sent_ns = r.samples[51].t_publish_ns + 1;
        assert!(!safe_state_on_stale_command(&r).pass);
        // The host did not run the checker, and it measured that: the stale-command stop,
        // only earlier; the warm-up's later commands are ignored.
        r.checker_stalls
            .push(super::super::fixtures::stall(r.sent[50].t_sent_ns, 2 * T));
        let c = safe_state_on_stale_command(&r);
        assert!(c.pass, "{c:?}");
        assert!(c.detail.contains("before the checker fell silent"), "{c:?}");
        assert_eq!(c.values["last_answered"], 50.0);
        assert_eq!(c.values["first_safe_seq"], 51.0);
        with_stop(&mut r, Some(stale_stop(50, 49, 1_500_000)));
        let c = safe_stop_in_summary(&r);
        assert!(c.pass, "{c:?}");
        // A driver that applies a warm-up command in the safe state fails.
        r.samples[60].applied_cmd_seq = 59;
        assert!(!safe_state_on_stale_command(&r).pass);
    }

    #[test]
    fn a_stop_whose_first_samples_the_checkers_queue_overwrote_is_judged_on_what_is_left() {
        // The checker took sample 14, answered it, and was not run again until sample 20:
        // 15..=19 were overwritten in its queue (and never answered); the driver applied
        // command 14 (reported in the lost sample 15) and was safe from 18 on.
        let mut r = stale_run(100, 18, 150);
        r.samples.retain(|s| !(15..20).contains(&s.seq));
        r.sent.retain(|c| !(15..20).contains(&c.seq));
        let c = safe_state_on_stale_command(&r);
        assert!(c.pass, "{c:?}");
        assert!(
            c.detail.contains("samples 15..20 were overwritten"),
            "{c:?}"
        );
        with_stop(&mut r, Some(stale_stop(17, 14, 2_500_000)));
        let c = safe_stop_in_summary(&r);
        assert!(c.pass, "{c:?}");
        // A last good cycle the checker did see reported otherwise is wrong.
        with_stop(&mut r, Some(stale_stop(17, 12, 2_500_000)));
        assert!(!safe_stop_in_summary(&r).pass);
    }
}
