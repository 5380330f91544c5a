//! What the clauses read off a session's records besides the samples themselves: which
//! command answered which sample, whether the checker or the host (not the driver) is to
//! blame for a command not applied ([`Excuse`], [`stall_excuse`]), and the tallies of judged
//! and excused commands.

use std::collections::HashMap;

use super::result::{ms, ClauseResult};
use crate::plan::CmdKind;
use crate::record::{Seen, Sent, SessionRecord};

/// Quick lookup of a record's samples and commands by `seq`.
pub(super) struct Index<'a> {
    rec: &'a SessionRecord,
    samples: HashMap<u64, &'a Seen>,
    sent: HashMap<u64, &'a Sent>,
}

/// Why a command's effect cannot be judged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Excuse {
    /// The checker sent it less than a tenth of a period before the next sample, and its
    /// own measured delays ([`Stall`](crate::record::Stall)) account for all of that lateness.
    CheckerLate,
    /// Sent that late by the stamps, with no delay of the checker's own measured to account
    /// for it: the driver's stamps alone say so. Tolerated only within 1 % of the commands
    /// judged plus what the host took from the VM ([`Tally::enough_judged`]).
    CheckerLateUnmeasured,
    /// The tick after it started over 1.25 periods after the previous one (host stall).
    HostLate,
}

impl<'a> Index<'a> {
    pub(super) fn new(rec: &'a SessionRecord) -> Self {
        let mut samples = HashMap::new();
        for s in rec.ticks() {
            samples.entry(s.seq).or_insert(s);
        }
        let mut sent = HashMap::new();
        for c in &rec.sent {
            sent.entry(c.seq).or_insert(c);
        }
        Self { rec, samples, sent }
    }

    pub(super) fn sample(&self, seq: u64) -> Option<&'a Seen> {
        self.samples.get(&seq).copied()
    }

    pub(super) fn command(&self, seq: u64) -> Option<&'a Sent> {
        self.sent.get(&seq).copied()
    }

    /// Whether the command answering `seq` reached the driver in time, judged from the
    /// stamps; `next` is sample `seq + 1`.
    pub(super) fn checker_late(&self, c: &Sent, next: &Seen) -> bool {
        self.lateness(c, next) > 0
    }

    /// How much later than a tenth of a period before sample `next` the checker sent `c`
    /// [ns] (positive: late).
    fn lateness(&self, c: &Sent, next: &Seen) -> i128 {
        i128::from(c.t_sent_ns) + i128::from(self.rec.period_ns / 10)
            - i128::from(next.t_publish_ns)
    }

    /// Whether the checker's own measured delays account for all of `c`'s lateness: the
    /// stall time it measured in the `lateness + T` before it sent `c` is at least the
    /// lateness (without it, `c` would have gone out in time). A command queued behind a
    /// stall is covered by that stall as long as the stall outlasts its own lateness.
    fn lateness_measured(&self, c: &Sent, next: &Seen) -> bool {
        let late = self.lateness(c, next);
        let to = i128::from(c.t_sent_ns);
        let from = to - late - i128::from(self.rec.period_ns);
        let stalled: i128 = self
            .rec
            .checker_stalls
            .iter()
            .map(|s| {
                let end = i128::from(s.end_ns).min(to);
                let start = (i128::from(s.end_ns) - i128::from(s.ns)).max(from);
                (end - start).max(0)
            })
            .sum();
        stalled >= late
    }

    /// The excuse of a command the checker sent late ([`Self::checker_late`]).
    pub(super) fn late_excuse(&self, c: &Sent, next: &Seen) -> Excuse {
        if self.lateness_measured(c, next) {
            Excuse::CheckerLate
        } else {
            Excuse::CheckerLateUnmeasured
        }
    }

    /// How late sample `seq` was published against the driver's schedule [ns], the
    /// schedule being estimated as the earliest `t_publish − j·T` of the 50 ticks before it
    /// (a driver ticks on a fixed grid and is only ever late, never early).
    fn tick_lateness(&self, seq: u64) -> Option<i128> {
        let t = i128::from(self.rec.period_ns);
        let this = self.sample(seq)?;
        let anchor = (seq.saturating_sub(50)..seq)
            .filter_map(|j| self.sample(j))
            .map(|s| i128::from(s.t_publish_ns) - i128::from(s.seq) * t)
            .min()?;
        Some(i128::from(this.t_publish_ns) - (anchor + i128::from(seq) * t))
    }

    /// The host visibly did not run the driver (or the hardware) in time around tick `seq`
    /// or `seq + 1` (sample `next`): `next` was published over a tenth of a period behind
    /// the schedule, or over 1.25 periods after sample `seq`; or sample `seq` itself over a
    /// quarter period behind (the driver SDK's own host-late rule for a tick). A driver
    /// descheduled past its deadline misses a command that arrived in time, and then
    /// publishes late; a tick that came late leaves its command that much less of the
    /// period, since the deadline stays on the hardware's schedule.
    fn host_late(&self, seq: u64, next: &Seen) -> bool {
        let t = i128::from(self.rec.period_ns);
        let gap = self.sample(seq).is_some_and(|prev| {
            i128::from(next.t_publish_ns.saturating_sub(prev.t_publish_ns)) * 4 > t * 5
        });
        let behind = self.tick_lateness(next.seq).is_some_and(|l| l * 10 > t);
        let answered_late = self.tick_lateness(seq).is_some_and(|l| l * 4 > t);
        gap || behind || answered_late
    }

    /// `Some(excuse)` if a failure to apply command `c` cannot be blamed on the driver
    /// (or, [`Excuse::CheckerLateUnmeasured`], only the driver's stamps say it cannot).
    pub(super) fn excuse(&self, c: &Sent, next: &Seen) -> Option<Excuse> {
        let late = self
            .checker_late(c, next)
            .then(|| self.late_excuse(c, next));
        match late {
            Some(Excuse::CheckerLate) => late,
            _ if self.host_late(c.seq, next) => Some(Excuse::HostLate),
            _ => late,
        }
    }

    /// Command `c` reached the driver in time on a tick the host ran in time (it has a next
    /// sample and no [`Excuse`]).
    pub(super) fn on_time(&self, c: &Sent) -> bool {
        self.sample(c.seq + 1)
            .is_some_and(|next| self.excuse(c, next).is_none())
    }
}

/// Why a safe state first reported by sample `seq` may be the checker's or the host's doing
/// rather than the driver's: a command of the timeout window before it (the last
/// `command_timeout_periods + 1` ticks) missing or sent late, or one of those ticks started
/// late by the host. `None`: every command was on time, so the driver had no reason.
pub fn stall_excuse(rec: &SessionRecord, seq: u64) -> Option<String> {
    let ix = Index::new(rec);
    let window = seq.saturating_sub(rec.timeout_periods + 1)..seq;
    window.clone().find_map(|k| match ix.command(k) {
        // Received and not answered, or not even received (overwritten in the checker's
        // queue while the host did not run it): either way no command came.
        None if ix.sample(k).is_some() => Some(format!("sample {k} was not answered")),
        None => Some(format!(
            "sample {k} was not answered (the checker never received it)"
        )),
        Some(c) => ix.sample(k + 1).and_then(|next| match ix.excuse(c, next) {
            Some(Excuse::CheckerLate) => Some(format!(
                "the command answering {k} was sent {} after sample {} (the checker was \
                 not run)",
                ms(c.t_sent_ns.saturating_sub(next.t_publish_ns) as f64),
                k + 1
            )),
            // Only the driver's stamps say so; believed only when the host took time
            // from the VM during the session.
            Some(Excuse::CheckerLateUnmeasured) if stolen_periods(rec) > 0 => Some(format!(
                "the command answering {k} was sent {} after sample {} (no delay of the \
                 checker measured; the host took {} from the VM)",
                ms(c.t_sent_ns.saturating_sub(next.t_publish_ns) as f64),
                k + 1,
                ms(rec.host_steal_ms.unwrap_or(0.0) * 1e6)
            )),
            Some(Excuse::CheckerLateUnmeasured) => None,
            Some(Excuse::HostLate) => Some(format!(
                "tick {} started {} after tick {k} (host stall)",
                k + 1,
                ms(ix
                    .sample(k)
                    .map_or(0, |p| next.t_publish_ns.saturating_sub(p.t_publish_ns))
                    as f64)
            )),
            None => None,
        }),
    })
}

/// Torques equal up to what a float32 wire format would lose.
pub(super) fn torque_eq(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-3 + 1e-6 * b.abs()
}

/// A sample's applied torques, for notes.
pub(super) fn torques(s: &Seen, n: usize) -> String {
    let v: Vec<String> = s.applied_torque_nm[..n]
        .iter()
        .map(|x| format!("{x:.4}"))
        .collect();
    format!("[{}]", v.join(", "))
}

/// A sample's `applied_cmd_seq`, for notes.
pub(super) fn applied(s: &Seen) -> String {
    match s.applied() {
        Some(k) => k.to_string(),
        None => "NO_COMMAND_SEQ".to_owned(),
    }
}

/// The last valid command the checker sent (the last good one before silence).
pub(super) fn last_good_sent(rec: &SessionRecord) -> Option<&Sent> {
    rec.sent
        .iter()
        .filter(|c| c.kind == CmdKind::Good)
        .max_by_key(|c| c.seq)
}

/// `None` if the driver ran its cycles out and exited 0 (sessions that end by themselves),
/// else how it ended.
pub(super) fn completed(rec: &SessionRecord) -> Option<String> {
    match &rec.exit {
        Some(e) if e.code == Some(0) && !e.killed_by_checker => None,
        Some(e) => Some(format!("driver {}", e.describe_with_killer())),
        None => Some("driver did not exit".to_owned()),
    }
}

/// Tallies of commands whose effect was judged or excused.
#[derive(Debug, Default)]
pub(super) struct Tally {
    /// Commands whose effect was as the contract says.
    pub(super) checked: u64,
    /// Commands whose effect was not, with no excuse.
    pub(super) violations: u64,
    /// Excused: sent too late by the checker, its own measured delays accounting for it.
    pub(super) checker_late: u64,
    /// Sent too late by the stamps, with no delay of the checker's measured to account for
    /// it.
    pub(super) checker_late_unmeasured: u64,
    /// Excused: met a tick the host started late.
    pub(super) host_late: u64,
}

impl Tally {
    pub(super) fn excuse(&mut self, e: Excuse) {
        match e {
            Excuse::CheckerLate => self.checker_late += 1,
            Excuse::CheckerLateUnmeasured => self.checker_late_unmeasured += 1,
            Excuse::HostLate => self.host_late += 1,
        }
    }

    pub(super) fn excused(&self) -> u64 {
        self.checker_late + self.checker_late_unmeasured + self.host_late
    }

    /// Enough was judged, and the excuses are bounded by what the host demonstrably took:
    ///
    /// - commands the checker sent late with its own measured delays accounting for all
    ///   of the lateness (a checker the host stopped for a while is late for every sample it
    ///   finds queued, however long it was stopped): at most as many as were judged;
    /// - commands excused on ticks the host started late, and commands late by the stamps
    ///   with no delay of the checker's measured (only the driver's stamps say they were
    ///   late): together at most 1 % of those judged plus the periods the host took from
    ///   the VM (`stolen_periods`, from /proc/stat steal), one or two per stall of the
    ///   driver on a quiet host, and no more than the host took on a busy one; on a busy
    ///   host that can be more than the plain 1 %.
    ///
    /// So a driver whose stamps make half its commands look late fails. Commands on ticks
    /// that started on time and sent in time are never excused.
    pub(super) fn enough_judged(&self, stolen_periods: u64) -> bool {
        let unmeasured = self.host_late + self.checker_late_unmeasured;
        self.checked >= self.checker_late
            && unmeasured * 100 <= self.checked.max(1) + 100 * stolen_periods
    }

    pub(super) fn describe(&self) -> String {
        format!(
            "excused: {} sent late by the checker (its measured delay), {} late by the \
             stamps alone, {} on host-late ticks",
            self.checker_late, self.checker_late_unmeasured, self.host_late
        )
    }

    /// Records the tallies as the result's figures.
    pub(super) fn record(&self, r: &mut ClauseResult) {
        r.values([
            ("checked", self.checked as f64),
            ("violations", self.violations as f64),
            ("checker_late", self.checker_late as f64),
            (
                "checker_late_unmeasured",
                self.checker_late_unmeasured as f64,
            ),
            ("host_late", self.host_late as f64),
        ]);
    }
}

/// Periods of `rec`'s rate in the CPU time the host took from the VM during its session.
pub(super) fn stolen_periods(rec: &SessionRecord) -> u64 {
    rec.host_steal_ms
        .filter(|ms| ms.is_finite() && *ms > 0.0)
        .map_or(0, |ms| (ms * 1e6 / rec.period_ns.max(1) as f64) as u64)
}

#[cfg(test)]
mod tests {
    use super::super::fixtures::{good_run, stall, T};
    use super::*;

    #[test]
    fn host_late_excuses_are_bounded_by_one_percent_plus_what_the_host_took() {
        let t = Tally {
            checked: 1969,
            violations: 0,
            checker_late: 4,
            checker_late_unmeasured: 0,
            host_late: 27,
        };
        assert!(
            !t.enough_judged(0),
            "27 of 1969 is over 1 % on a quiet host"
        );
        assert!(!t.enough_judged(7));
        assert!(t.enough_judged(8), "19 + 8 stolen periods");
        // Commands late by the driver's stamps alone share that budget.
        let stamps = |n| Tally {
            checked: 1000,
            violations: 0,
            checker_late: 0,
            checker_late_unmeasured: n,
            host_late: 0,
        };
        assert!(stamps(10).enough_judged(0));
        assert!(!stamps(11).enough_judged(0));
        assert!(stamps(11).enough_judged(1));
        let mut r = good_run(10);
        assert_eq!(stolen_periods(&r), 0);
        r.host_steal_ms = Some(530.0);
        assert_eq!(stolen_periods(&r), 530 * 1_000_000 / r.period_ns);
        r.host_steal_ms = Some(f64::NAN);
        assert_eq!(stolen_periods(&r), 0);
    }

    #[test]
    fn safe_state_with_every_command_on_time_has_no_excuse() {
        let r = good_run(100);
        assert_eq!(stall_excuse(&r, 50), None);
        let mut missing = good_run(100);
        missing.sent.retain(|c| c.seq != 48);
        assert!(stall_excuse(&missing, 50)
            .unwrap()
            .contains("48 was not answered"));
        // Samples 40..50 overwritten in the checker's queue: never answered either.
        let mut lost = good_run(100);
        lost.samples.retain(|s| !(40..50).contains(&s.seq));
        lost.sent.retain(|c| !(40..50).contains(&c.seq));
        assert!(stall_excuse(&lost, 50).unwrap().contains("never received"));
        let mut late = good_run(100);
        late.sent[49].t_sent_ns = late.samples[50].t_publish_ns + 10;
        // Late by the driver's stamps alone: no excuse on a host that took nothing.
        assert_eq!(stall_excuse(&late, 50), None);
        late.host_steal_ms = Some(5.0);
        assert!(stall_excuse(&late, 50)
            .unwrap()
            .contains("no delay of the checker"));
        late.host_steal_ms = None;
        // The checker measured that it was not run: its own lateness.
        late.checker_stalls.push(stall(late.sent[49].t_sent_ns, T));
        let why = stall_excuse(&late, 50).unwrap();
        assert!(
            why.contains("answering 49") && why.contains("not run"),
            "{why}"
        );
        let mut stall = good_run(100);
        for s in stall.samples.iter_mut().skip(49) {
            s.t_publish_ns += 3 * T;
        }
        assert!(stall_excuse(&stall, 50).unwrap().contains("host stall"));
    }
}
