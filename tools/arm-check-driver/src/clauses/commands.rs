//! The clauses about what the driver does with each command: `commands_applied` (good
//! commands applied on the next tick), `rejects_*` (invalid ones never applied) and
//! `clamps_over_limit`.

use super::evidence::{applied, completed, stolen_periods, torque_eq, torques, Index, Tally};
use super::result::ClauseResult;
use crate::plan::CmdKind;
use crate::record::{Seen, Sent, SessionRecord};

/// Judges each of `cmds` by the sample after it: as meant (`ok`), excused, or a violation
/// (the first one noted with `what`). Returns how many commands there were.
fn judge_each<'a>(
    r: &mut ClauseResult,
    ix: &Index<'_>,
    t: &mut Tally,
    cmds: impl Iterator<Item = &'a Sent>,
    ok: impl Fn(&Sent, &Seen) -> bool,
    what: impl Fn(&Sent, &Seen) -> String,
) -> u64 {
    let mut total = 0;
    for c in cmds {
        total += 1;
        let Some(next) = ix.sample(c.seq + 1) else {
            continue;
        };
        if ok(c, next) {
            t.checked += 1;
        } else if let Some(e) = ix.excuse(c, next) {
            t.excuse(e);
        } else {
            r.first(&mut t.violations, || what(c, next));
        }
    }
    total
}

/// Concludes a clause judged command by command: it passes with no violation, something
/// judged, `also` and a driver that ran its cycles out; notes how the driver ended
/// otherwise, and the excuses if `excuses`.
fn conclude(
    mut r: ClauseResult,
    rec: &SessionRecord,
    t: &Tally,
    also: bool,
    measured: String,
    excuses: bool,
) -> ClauseResult {
    let done = completed(rec);
    r.pass = t.violations == 0 && t.checked > 0 && also && done.is_none();
    r.measured = measured;
    if let Some(d) = done {
        r.note(format!("{d} at the end of the run"));
    }
    if excuses {
        r.note(t.describe());
    }
    t.record(&mut r);
    r
}

/// `commands_applied`: sample k+1 reports the command answering sample k (`applied_cmd_seq
/// == k`, `applied_torque_nm` = its torque); sample 0 reports `NO_COMMAND_SEQ`.
pub fn commands_applied(rec: &SessionRecord) -> ClauseResult {
    let limit = "sample k+1: applied_cmd_seq = k and applied_torque = command k's; sample 0: \
                 NO_COMMAND_SEQ";
    ClauseResult::new("commands_applied", limit).judged_on(rec, |mut r| {
        let ix = Index::new(rec);
        let n = rec.n;
        let act = Actuators::of(rec);
        let mut t = Tally::default();
        if let Some(s0) = ix.sample(0).filter(|s0| s0.applied().is_some()) {
            r.first(&mut t.violations, || {
                format!(
                    "sample 0 reports applied_cmd_seq {} before any command",
                    applied(s0)
                )
            });
        }
        let good = rec.sent.iter().filter(|c| c.kind == CmdKind::Good);
        judge_each(
            &mut r,
            &ix,
            &mut t,
            good,
            |c, next| {
                next.applied() == Some(c.seq)
                    && !next.safe()
                    && (0..n).all(|i| act.applied_eq(i, next.applied_torque_nm[i], c.torque_nm[i]))
            },
            |c, next| {
                format!(
                    "sample {}: applied_cmd_seq {}, torque {}{} after command {} with torque {:?}",
                    next.seq,
                    applied(next),
                    torques(next, n),
                    if next.safe() { ", FLAG_SAFE_STATE" } else { "" },
                    c.seq,
                    &c.torque_nm[..n]
                )
            },
        );
        // The whole run, not a prefix: the driver ran its --cycles and exited 0. Counted by
        // seq, so samples overwritten in the checker's queue count (gaps of the driver's own
        // are `sequence_gaps`' to judge).
        let ran = rec.ticks().map(|s| s.seq + 1).max().unwrap_or(0);
        if ran != rec.cycles {
            r.note(format!("the driver ran {ran} of its {} cycles", rec.cycles));
        }
        let measured = format!(
            "{} of {} commands applied as sent, {} not",
            t.checked,
            t.checked + t.violations + t.excused(),
            t.violations
        );
        let also = t.enough_judged(stolen_periods(rec)) && ran == rec.cycles;
        conclude(r, rec, &t, also, measured, true)
    })
}

/// `rejects_nan` / `rejects_inf` / `rejects_over_limit`: an invalid command answering k is
/// not applied: sample k+1 reports another `applied_cmd_seq` and a finite torque within the
/// limits. The driver keeps running.
pub fn rejects(name: &'static str, rec: &SessionRecord, kind: CmdKind) -> ClauseResult {
    let limit = "not applied: next applied_cmd_seq ≠ its seq, applied torque finite within \
                 ±limit; driver runs on";
    ClauseResult::new(name, limit).judged_on(rec, |mut r| {
        let ix = Index::new(rec);
        let n = rec.n;
        let mut t = Tally::default();
        let (mut total, mut recovered) = (0u64, 0u64);
        for c in rec.sent.iter().filter(|c| c.kind == kind) {
            total += 1;
            let Some(next) = ix.sample(c.seq + 1) else {
                r.note(format!("no sample after the command answering {}", c.seq));
                continue;
            };
            if ix.sample(c.seq).is_some_and(Seen::safe) {
                r.note(format!("sample {} already in the safe state", c.seq));
                continue;
            }
            if ix.checker_late(c, next) {
                t.excuse(ix.late_excuse(c, next));
                continue;
            }
            let within = (0..n).all(|i| {
                let u = next.applied_torque_nm[i];
                u.is_finite() && u.abs() <= rec.torque_limit[i]
            });
            if next.applied() != Some(c.seq) && within {
                t.checked += 1;
            } else {
                r.first(&mut t.violations, || {
                    format!(
                        "command {} with torque {:?} → sample {}: applied_cmd_seq {}, torque {}",
                        c.seq,
                        &c.torque_nm[..n],
                        next.seq,
                        applied(next),
                        torques(next, n)
                    )
                });
            }
            // Informative only: the next valid command is applied again.
            if ix.command(c.seq + 1).is_some()
                && ix.sample(c.seq + 2).and_then(Seen::applied) == Some(c.seq + 1)
            {
                recovered += 1;
            }
        }
        let measured = format!(
            "{} of {total} refused, {} applied; the next valid one applied again after \
             {recovered}",
            t.checked, t.violations
        );
        let excuses = t.excused() > 0;
        let also = t.enough_judged(stolen_periods(rec));
        conclude(r, rec, &t, also, measured, excuses)
    })
}

/// `clamps_over_limit` (`over_limit = "clamp"`): an over-limit command answering k is applied
/// with each joint clamped to ±limit.
pub fn clamps_over_limit(rec: &SessionRecord) -> ClauseResult {
    let limit = "applied (next applied_cmd_seq = its seq) with each joint clamped to ±limit";
    ClauseResult::new("clamps_over_limit", limit).judged_on(rec, |mut r| {
        let ix = Index::new(rec);
        let n = rec.n;
        let lim = &rec.torque_limit;
        let act = Actuators::of(rec);
        let mut t = Tally::default();
        let over = rec.sent.iter().filter(|c| c.kind == CmdKind::OverLimit);
        let total = judge_each(
            &mut r,
            &ix,
            &mut t,
            over,
            |c, next| {
                next.applied() == Some(c.seq)
                    && (0..n).all(|i| {
                        let clamped = c.torque_nm[i].clamp(-lim[i], lim[i]);
                        act.applied_eq(i, next.applied_torque_nm[i], clamped)
                    })
            },
            |c, next| {
                format!(
                    "command {} with torque {:?} → sample {}: applied_cmd_seq {}, torque {} \
                     (limit {lim:?})",
                    c.seq,
                    &c.torque_nm[..n],
                    next.seq,
                    applied(next),
                    torques(next, n),
                )
            },
        );
        let measured = format!(
            "{} of {total} applied clamped to ±{lim:?} N m, {} not",
            t.checked, t.violations
        );
        let excuses = t.excused() > 0;
        conclude(r, rec, &t, true, measured, excuses)
    })
}

/// What the driver's summary says its actuators do to a torque: round it to a step (a drive's
/// per-mille unit) and saturate at a peak below the safety limit. A command counts as applied
/// as sent when the applied torque is the command so rounded and saturated.
struct Actuators {
    step: Vec<f64>,
    peak: Vec<f64>,
}

impl Actuators {
    fn of(rec: &SessionRecord) -> Self {
        match &rec.summary {
            Ok(s) => Self {
                step: s.torque_step_nm.clone(),
                peak: s.torque_peak_nm.clone(),
            },
            Err(_) => Self {
                step: Vec::new(),
                peak: Vec::new(),
            },
        }
    }

    /// `applied` is `commanded` as joint `i`'s actuator takes it.
    fn applied_eq(&self, i: usize, applied: f64, commanded: f64) -> bool {
        let peak = self.peak.get(i).copied().unwrap_or(f64::INFINITY);
        let want = commanded.clamp(-peak, peak);
        let step = self.step.get(i).copied().unwrap_or(0.0);
        (applied - want).abs() <= step / 2.0 + 1e-9 * want.abs().max(1.0)
            || torque_eq(applied, want)
    }
}

#[cfg(test)]
mod tests {
    use super::super::fixtures::{good_run, stall, T};
    use super::*;

    #[test]
    fn unapplied_command_fails_but_a_late_checker_is_excused() {
        let mut r = good_run(300);
        r.samples[101].applied_cmd_seq = 99; // command 100 held back for no reason
        let c = commands_applied(&r);
        assert!(!c.pass);
        assert_eq!(c.values["violations"], 1.0);

        // The checker was late, and measured its own delay (not run for 0.9 periods).
        let mut r = good_run(300);
        r.samples[101].applied_cmd_seq = 99;
        r.sent[100].t_sent_ns = r.samples[101].t_publish_ns;
        r.checker_stalls
            .push(stall(r.sent[100].t_sent_ns, 9 * T / 10));
        let c = commands_applied(&r);
        assert!(c.pass, "{c:?}");
        assert_eq!(c.values["checker_late"], 1.0);
        // No delay of its own measured: late by the driver's stamps alone, one of 299
        // (within 1 %): excused as such.
        r.checker_stalls.clear();
        let c = commands_applied(&r);
        assert!(c.pass, "{c:?}");
        assert_eq!(c.values["checker_late"], 0.0);
        assert_eq!(c.values["checker_late_unmeasured"], 1.0);
        // A measured delay shorter than the lateness does not account for it.
        r.checker_stalls.push(stall(r.sent[100].t_sent_ns, T / 20));
        let c = commands_applied(&r);
        assert_eq!(c.values["checker_late_unmeasured"], 1.0);
    }

    /// A driver that does not apply its commands on half the ticks and stamps those ticks'
    /// samples as published before the command came (so that the checker looks late):
    /// the checker measured no delay of its own, so the stamps excuse nothing.
    #[test]
    fn a_driver_whose_stamps_make_half_its_commands_late_fails() {
        let mut r = good_run(300);
        for k in 150..299usize {
            let next = &mut r.samples[k + 1];
            next.t_publish_ns = r.sent[k].t_sent_ns - 1;
            next.applied_cmd_seq = 149;
            next.applied_torque_nm[..2].fill(149.0);
        }
        let c = commands_applied(&r);
        assert!(!c.pass, "{c:?}");
        assert_eq!(c.values["violations"], 0.0, "{c:?}");
        assert_eq!(c.values["checker_late_unmeasured"], 149.0, "{c:?}");
        assert!(c.detail.contains("149 late by the stamps alone"), "{c:?}");
        // Even with a host that took a little from the VM (10 periods): still too many.
        r.host_steal_ms = Some(10.0);
        assert!(!commands_applied(&r).pass);
        // The same stamps with the checker's own delays measured around each of those
        // commands: the checker was late, and the driver is not to blame.
        for k in 150..299usize {
            let end = r.sent[k].t_sent_ns;
            r.checker_stalls.push(stall(end, T));
        }
        let c = commands_applied(&r);
        assert_eq!(c.values["checker_late"], 149.0, "{c:?}");
        assert!(c.pass, "{c:?}");
    }

    #[test]
    fn a_miss_on_a_tick_published_behind_schedule_is_excused_as_host_late() {
        // Sample 101 published 0.3 periods late (the driver was descheduled past its
        // deadline) and reporting command 99: excused.
        let mut r = good_run(300);
        r.samples[101].applied_cmd_seq = 99;
        r.samples[101].t_publish_ns += 3 * T / 10;
        let c = commands_applied(&r);
        assert!(c.pass, "{c:?}");
        assert_eq!(c.values["host_late"], 1.0);
        // On schedule: the driver's fault.
        let mut r = good_run(300);
        r.samples[101].applied_cmd_seq = 99;
        r.samples[101].t_publish_ns += T / 20;
        assert!(!commands_applied(&r).pass);
    }

    #[test]
    fn a_miss_after_a_tick_that_came_late_is_excused_as_host_late() {
        // Sample 101 published 0.4 periods late (the host or the hardware stalled), answered
        // at once, and the command not applied on tick 102: excused. Sample 102 is back on
        // schedule, so only the answered tick shows the stall.
        let late = |by: u64| {
            let mut r = good_run(300);
            r.samples[101].t_publish_ns += by;
            r.sent[101].t_sent_ns += by;
            r.samples[102].applied_cmd_seq = 100;
            r
        };
        let c = commands_applied(&late(4 * T / 10));
        assert!(c.pass, "{c:?}");
        assert_eq!(c.values["host_late"], 1.0);
        // A fifth of a period late leaves the command most of the period: the driver's fault.
        let c = commands_applied(&late(2 * T / 10));
        assert!(!c.pass, "{c:?}");
        assert_eq!(c.values["violations"], 1.0);
    }

    #[test]
    fn a_driver_that_dies_half_way_fails_commands_applied() {
        let mut r = good_run(300);
        r.samples.truncate(150);
        r.exit.as_mut().unwrap().code = Some(101);
        let c = commands_applied(&r);
        assert!(!c.pass, "{c:?}");
        assert!(c.detail.contains("150 of its 300 cycles"), "{c:?}");
    }

    #[test]
    fn wrong_applied_torque_fails_commands_applied() {
        let mut r = good_run(50);
        r.samples[30].applied_torque_nm[1] += 0.5;
        assert!(!commands_applied(&r).pass);
    }

    #[test]
    fn commands_a_stalled_checker_sent_late_are_excused_however_many_unless_most_are() {
        // The checker was not run from just after command `start - 1` until sample `end`:
        // the commands answering `start..end` left in a burst after sample `end`, and the
        // driver held command `start - 1` until then. The checker measured the stall.
        let late_from = |r: &mut SessionRecord, range: std::ops::Range<u64>| {
            let woke = r.samples[range.end as usize].t_publish_ns + 20_000;
            let stalled = woke - r.sent[range.start as usize - 1].t_sent_ns;
            for (j, c) in r
                .sent
                .iter_mut()
                .filter(|c| range.contains(&c.seq))
                .enumerate()
            {
                c.t_sent_ns = woke + j as u64 * 2_000;
            }
            r.checker_stalls.push(stall(woke, stalled));
            for s in r
                .samples
                .iter_mut()
                .filter(|s| (range.start + 1..range.end + 1).contains(&s.seq))
            {
                s.applied_cmd_seq = range.start - 1;
                s.applied_torque_nm[..2].fill((range.start - 1) as f64);
            }
        };
        let mut r = good_run(300);
        late_from(&mut r, 100..130);
        let c = commands_applied(&r);
        assert!(c.pass, "{c:?}");
        assert_eq!(c.values["checker_late"], 30.0);
        assert_eq!(c.values["checker_late_unmeasured"], 0.0);
        // The same burst without the stall measured: the stamps alone, 30 of 270.
        r.checker_stalls.clear();
        let c = commands_applied(&r);
        assert!(!c.pass, "{c:?}");
        assert_eq!(c.values["checker_late_unmeasured"], 30.0);
        // Most commands late: too little was judged.
        let mut r = good_run(300);
        late_from(&mut r, 50..250);
        let c = commands_applied(&r);
        assert!(!c.pass, "{c:?}");
        assert_eq!(c.values["violations"], 0.0);
    }

    #[test]
    fn applied_nan_command_fails_rejects() {
        let mut r = good_run(200);
        r.sent[100].kind = CmdKind::Nan;
        r.sent[100].torque_nm[0] = f64::NAN;
        // Refused: sample 101 holds command 99.
        r.samples[101].applied_cmd_seq = 99;
        r.samples[101].applied_torque_nm[0] = 99.0;
        r.samples[101].applied_torque_nm[1] = 99.0;
        let c = rejects("rejects_nan", &r, CmdKind::Nan);
        assert!(c.pass, "{c:?}");
        // Applied: the driver passed the NaN on.
        r.samples[101].applied_cmd_seq = 100;
        r.samples[101].applied_torque_nm[0] = f64::NAN;
        assert!(!rejects("rejects_nan", &r, CmdKind::Nan).pass);
    }

    #[test]
    fn clamp_must_apply_exactly_the_limit() {
        let mut r = good_run(200);
        r.sent[100].kind = CmdKind::OverLimit;
        r.sent[100].torque_nm[0] = 150.0;
        r.sent[100].torque_nm[1] = -150.0;
        r.samples[101].applied_torque_nm[0] = 100.0;
        r.samples[101].applied_torque_nm[1] = -100.0;
        let c = clamps_over_limit(&r);
        assert!(c.pass, "{c:?}");
        r.samples[101].applied_torque_nm[1] = -150.0;
        assert!(!clamps_over_limit(&r).pass);
    }
}
