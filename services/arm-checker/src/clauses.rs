//! The contract clauses, each judged from the [`SessionRecord`]s alone (pure functions, unit
//! tested on synthetic records).
//!
//! Two clauses are *timing* clauses (`rate_and_jitter`, `rate_without_commands`): their
//! figures measure how the host scheduled the driver as much as the driver, and a person
//! judges them against the host's jitter. Every other clause is judged by order and count,
//! with bounds a stalled host still meets:
//!
//! - Commands the checker itself sent too late to be applied (less than a tenth of a period
//!   before the next sample was published) prove nothing about the driver and are left out
//!   of the judgement, as are misses on ticks the host visibly started late (the next sample
//!   published over a tenth of a period behind the driver's schedule, or over 1.25 periods
//!   after the previous one): a driver descheduled past its deadline misses a command that
//!   arrived in time. Both are counted; the clause needs at least as many commands judged
//!   as the checker sent late, and at most 1 % of them excused as host-late.
//! - Samples the checker's own subscriber queue overwrote while the host did not run it are
//!   no sequence gap of the driver's.
//! - A safe state before the checker fell silent is judged as the stale-command stop it is
//!   when a command of its timeout window came late or not at all, or a tick of it started
//!   late (a host stall of the checker or the driver); with every command on time it fails.

use std::collections::{BTreeMap, HashMap};

use arm_control::config::SafeAction;
use nix::sys::signal::Signal;
use serde::Serialize;
use shared_types::{TorqueCommand, CONTRACT_VERSION};

use crate::plan::CmdKind;
use crate::session::{Seen, Sent, SessionRecord};

/// Outcome of one clause.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClauseResult {
    /// Clause name (`rate_and_jitter`, ...).
    pub name: &'static str,
    /// Passed.
    pub pass: bool,
    /// A timing clause (rate, jitter; see [`crate::suite::Clause::timing`]): measured and
    /// reported, judged by a person against the host's jitter.
    pub timing: bool,
    /// The measured figure, in words with units.
    pub measured: String,
    /// What it had to be.
    pub limit: String,
    /// Further facts: first violation, excluded samples, session failures.
    pub detail: String,
    /// Session(s) the clause was judged on.
    pub sessions: Vec<String>,
    /// Machine-readable figures (ns, counts).
    pub values: BTreeMap<String, f64>,
}

impl ClauseResult {
    fn new(name: &'static str, limit: String) -> Self {
        Self {
            name,
            pass: false,
            timing: false,
            measured: String::new(),
            limit,
            detail: String::new(),
            sessions: Vec::new(),
            values: BTreeMap::new(),
        }
    }

    /// Marks it a timing clause.
    fn timing(mut self) -> Self {
        self.timing = true;
        self
    }

    fn on(mut self, rec: &SessionRecord) -> Self {
        self.sessions.push(rec.name.to_owned());
        self
    }

    fn value(&mut self, key: &str, v: f64) {
        self.values.insert(key.to_owned(), v);
    }

    /// Appends a fact to [`detail`](Self::detail).
    pub fn note(&mut self, text: impl AsRef<str>) {
        if !self.detail.is_empty() {
            self.detail.push_str("; ");
        }
        self.detail.push_str(text.as_ref());
    }

    fn fail(mut self, measured: impl Into<String>) -> Self {
        self.pass = false;
        self.measured = measured.into();
        self
    }

    /// The clause could not be judged because its session failed.
    fn session_failed(self, rec: &SessionRecord) -> Self {
        let note = rec.failure_note();
        let mut r = self.on(rec).fail("session failed");
        r.note(note);
        r
    }
}

/// `x` ns as milliseconds with 3 decimals.
fn ms(ns: f64) -> String {
    format!("{:.3} ms", ns / 1e6)
}

/// Quick lookup of a record's samples and commands by `seq`.
struct Index<'a> {
    rec: &'a SessionRecord,
    samples: HashMap<u64, &'a Seen>,
    sent: HashMap<u64, &'a Sent>,
}

/// Why a command's effect cannot be judged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Excuse {
    /// The checker sent it less than a tenth of a period before the next sample.
    CheckerLate,
    /// The tick after it started over 1.25 periods after the previous one (host stall).
    HostLate,
}

impl<'a> Index<'a> {
    fn new(rec: &'a SessionRecord) -> Self {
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

    fn sample(&self, seq: u64) -> Option<&'a Seen> {
        self.samples.get(&seq).copied()
    }

    fn command(&self, seq: u64) -> Option<&'a Sent> {
        self.sent.get(&seq).copied()
    }

    /// Whether the command answering `seq` reached the driver in time, judged from the
    /// stamps; `next` is sample `seq + 1`.
    fn checker_late(&self, c: &Sent, next: &Seen) -> bool {
        c.t_sent_ns + self.rec.period_ns / 10 > next.t_publish_ns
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

    /// The host visibly did not run the driver in time around tick `seq + 1` (sample
    /// `next`): it was published over a tenth of a period behind the schedule, or over 1.25
    /// periods after sample `seq`. A driver descheduled past its deadline misses a command
    /// that arrived in time, and then publishes late.
    fn host_late(&self, seq: u64, next: &Seen) -> bool {
        let t = self.rec.period_ns;
        let gap = self
            .sample(seq)
            .is_some_and(|prev| next.t_publish_ns.saturating_sub(prev.t_publish_ns) * 4 > t * 5);
        let behind = self
            .tick_lateness(next.seq)
            .is_some_and(|l| l * 10 > i128::from(t));
        gap || behind
    }

    /// `Some(excuse)` if a failure to apply command `c` cannot be blamed on the driver.
    fn excuse(&self, c: &Sent, next: &Seen) -> Option<Excuse> {
        if self.checker_late(c, next) {
            Some(Excuse::CheckerLate)
        } else if self.host_late(c.seq, next) {
            Some(Excuse::HostLate)
        } else {
            None
        }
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
                "the command answering {k} was sent {} after sample {}",
                ms(c.t_sent_ns.saturating_sub(next.t_publish_ns) as f64),
                k + 1
            )),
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
fn torque_eq(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-3 + 1e-6 * b.abs()
}

fn torques(s: &Seen, n: usize) -> String {
    let v: Vec<String> = s.applied_torque_nm[..n]
        .iter()
        .map(|x| format!("{x:.4}"))
        .collect();
    format!("[{}]", v.join(", "))
}

fn applied(s: &Seen) -> String {
    match s.applied() {
        Some(k) => k.to_string(),
        None => "NO_COMMAND_SEQ".to_owned(),
    }
}

/// The seq of the last valid command the checker sent (the last good one before silence).
fn last_good_sent(rec: &SessionRecord) -> Option<&Sent> {
    rec.sent
        .iter()
        .filter(|c| c.kind == CmdKind::Good)
        .max_by_key(|c| c.seq)
}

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
    r.value("mean_period_ns", mean);
    r.value("median_period_ns", median);
    r.value("expected_period_ns", t);
    r.value("p99_jitter_ns", p99);
    r.value("max_jitter_ns", max);
    r.value("jitter_over_limit_ns", over_limit);
    r.value("periods", jitter.len() as f64);
}

/// Notes the host's steal during the session on a rate clause.
fn note_steal(r: &mut ClauseResult, rec: &SessionRecord) {
    if let Some(ms) = rec.host_steal_ms.filter(|&ms| ms > 0.0) {
        r.note(format!(
            "the host took {ms:.0} ms of CPU time from this VM during the session (/proc/stat steal)"
        ));
    }
}

fn rate_limit(t: f64) -> String {
    format!(
        "mean period {} ± 1 %, p99 |jitter| < {}",
        ms(t),
        ms(0.5 * t)
    )
}

/// `rate_and_jitter`: mean tick period within 1 % of `1/expect_rate_hz`, p99 of the period
/// deviation below half a period, measured from tick 1 (tick 0 waits for command 0).
pub fn rate_and_jitter(rec: &SessionRecord, expect_rate_hz: f64) -> ClauseResult {
    let t = 1e9 / expect_rate_hz;
    let r = ClauseResult::new("rate_and_jitter", rate_limit(t)).timing();
    if rec.error.is_some() {
        return r.session_failed(rec);
    }
    let mut r = r.on(rec);
    let ticks: Vec<&Seen> = rec.ticks().filter(|s| s.seq >= 1).collect();
    judge_rate(&mut r, &ticks, t);
    note_steal(&mut r, rec);
    if (1e9 / rec.period_ns as f64 - expect_rate_hz).abs() > 1e-9 * expect_rate_hz {
        r.note(format!(
            "the scenario's rate is {:.3} Hz, expected {expect_rate_hz} Hz",
            1e9 / rec.period_ns as f64
        ));
    }
    r
}

/// `rate_without_commands`: the driver keeps its tick rate when no commands come (stale
/// commands, then the safe state): measured over the stale session's silent phase, from the
/// second tick after the last command on, with the same limits as `rate_and_jitter`.
pub fn rate_without_commands(rec: &SessionRecord, expect_rate_hz: f64) -> ClauseResult {
    let t = 1e9 / expect_rate_hz;
    let r = ClauseResult::new("rate_without_commands", rate_limit(t)).timing();
    if rec.error.is_some() {
        return r.session_failed(rec);
    }
    let mut r = r.on(rec);
    let Some(k0) = last_good_sent(rec).map(|c| c.seq) else {
        return r.fail("the checker sent no command");
    };
    let ticks: Vec<&Seen> = rec.ticks().filter(|s| s.seq >= k0 + 2).collect();
    judge_rate(&mut r, &ticks, t);
    note_steal(&mut r, rec);
    r
}

/// Whether the samples between `prev` and `next` (exclusive) were lost in the checker's own
/// subscriber queue rather than never published: iceoryx2 keeps the newest
/// `subscriber_max_buffer_size` samples and overwrites older ones (safe overflow), so a
/// checker the host did not run for that many periods loses samples the driver did publish.
/// Then the queue held `next` and the `depth − 1` samples after it when the checker took
/// `next`: sample `next + depth − 1` had been published before `next` was received.
fn lost_by_checker(rec: &SessionRecord, prev: &Seen, next: &Seen) -> bool {
    let depth = shared_types::SAMPLE_QOS.subscriber_max_buffer_size as u64;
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
    let mut r = ClauseResult::new(
        "sequence_gaps",
        "0 missing, 0 repeated (samples the checker's own queue overwrote while the host \
         did not run it are counted apart)"
            .to_owned(),
    );
    let (mut missing, mut repeated, mut lost, mut total) = (0u64, 0u64, 0u64, 0u64);
    for rec in recs {
        r.sessions.push(rec.name.to_owned());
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
                    repeated += 1;
                    if repeated == 1 {
                        r.note(format!("{}: seq {} after {}", rec.name, s.seq, p.seq));
                    }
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
    r.value("missing", missing as f64);
    r.value("repeated", repeated as f64);
    r.value("lost_by_checker", lost as f64);
    r.value("samples", total as f64);
    r
}

/// `timestamps_monotonic`: `t_publish_ns` strictly increasing, `sim_time_s` non-decreasing,
/// and `t_publish_ns` on this machine's `CLOCK_MONOTONIC` (between 0 and 1 s before the
/// checker received the sample).
pub fn timestamps_monotonic(recs: &[&SessionRecord]) -> ClauseResult {
    let mut r = ClauseResult::new(
        "timestamps_monotonic",
        "t_publish strictly increasing, sim_time non-decreasing, t_publish on CLOCK_MONOTONIC \
         (0 ≤ receive − publish < 1 s)"
            .to_owned(),
    );
    let (mut not_increasing, mut sim_back, mut off_clock, mut total) = (0u64, 0u64, 0u64, 0u64);
    let mut max_age = 0i128;
    for rec in recs {
        r.sessions.push(rec.name.to_owned());
        let mut prev: Option<&Seen> = None;
        for s in rec.ticks() {
            total += 1;
            let age = i128::from(s.t_receive_ns) - i128::from(s.t_publish_ns);
            max_age = max_age.max(age);
            if !(0..1_000_000_000).contains(&age) {
                off_clock += 1;
                if off_clock == 1 {
                    r.note(format!(
                        "{}: sample {} published at {} ns, received at {} ns",
                        rec.name, s.seq, s.t_publish_ns, s.t_receive_ns
                    ));
                }
            }
            if let Some(p) = prev {
                if s.t_publish_ns <= p.t_publish_ns {
                    not_increasing += 1;
                    if not_increasing == 1 {
                        r.note(format!(
                            "{}: t_publish of sample {} ≤ that of {}",
                            rec.name, s.seq, p.seq
                        ));
                    }
                }
                if s.sim_time_s < p.sim_time_s || s.sim_time_s.is_nan() {
                    sim_back += 1;
                    if sim_back == 1 {
                        r.note(format!(
                            "{}: sim_time {} of sample {} after {}",
                            rec.name, s.sim_time_s, s.seq, p.sim_time_s
                        ));
                    }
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
    r.value("not_increasing", not_increasing as f64);
    r.value("sim_time_decreasing", sim_back as f64);
    r.value("off_clock", off_clock as f64);
    r.value("max_age_ns", max_age as f64);
    r
}

/// `sample_headers`: every sample (the final one too) speaks [`CONTRACT_VERSION`] and
/// carries the scenario's `n_links`.
pub fn sample_headers(recs: &[&SessionRecord]) -> ClauseResult {
    let mut r = ClauseResult::new(
        "sample_headers",
        format!("contract_version = {CONTRACT_VERSION}, n_links = scenario n"),
    );
    let (mut bad, mut total) = (0u64, 0u64);
    for rec in recs {
        r.sessions.push(rec.name.to_owned());
        for s in &rec.samples {
            total += 1;
            if s.contract_version != CONTRACT_VERSION || s.n_links as usize != rec.n {
                bad += 1;
                if bad == 1 {
                    r.note(format!(
                        "{}: sample {} has contract_version {}, n_links {} (scenario n = {})",
                        rec.name, s.seq, s.contract_version, s.n_links, rec.n
                    ));
                }
            }
        }
    }
    r.pass = bad == 0 && total > 0;
    r.measured = format!("{bad} bad headers in {total} samples");
    r.value("bad", bad as f64);
    r
}

/// Tallies of commands whose effect was judged or excused.
#[derive(Debug, Default)]
struct Tally {
    checked: u64,
    violations: u64,
    checker_late: u64,
    host_late: u64,
}

impl Tally {
    fn excuse(&mut self, e: Excuse) {
        match e {
            Excuse::CheckerLate => self.checker_late += 1,
            Excuse::HostLate => self.host_late += 1,
        }
    }

    fn excused(&self) -> u64 {
        self.checker_late + self.host_late
    }

    /// Enough was judged: at least as many commands judged as excused because the checker
    /// sent them late (a checker the host stopped for a while is late for every sample it
    /// finds queued, however long it was stopped), and at most 1 % excused on ticks the host
    /// started late (one or two per stall of the driver).
    fn enough_judged(&self) -> bool {
        self.checked >= self.checker_late && self.host_late * 100 <= self.checked.max(1)
    }

    fn describe(&self) -> String {
        format!(
            "excused: {} sent late by the checker, {} on host-late ticks",
            self.checker_late, self.host_late
        )
    }

    fn record(&self, r: &mut ClauseResult) {
        r.value("checked", self.checked as f64);
        r.value("violations", self.violations as f64);
        r.value("checker_late", self.checker_late as f64);
        r.value("host_late", self.host_late as f64);
    }
}

/// `commands_applied`: sample k+1 reports the command answering sample k (`applied_cmd_seq
/// == k`, `applied_torque_nm` = its torque); sample 0 reports `NO_COMMAND_SEQ`.
pub fn commands_applied(rec: &SessionRecord) -> ClauseResult {
    let r = ClauseResult::new(
        "commands_applied",
        "sample k+1: applied_cmd_seq = k and applied_torque = command k's; sample 0: \
         NO_COMMAND_SEQ"
            .to_owned(),
    );
    if rec.error.is_some() {
        return r.session_failed(rec);
    }
    let mut r = r.on(rec);
    let ix = Index::new(rec);
    let n = rec.n;
    let mut t = Tally::default();
    if let Some(s0) = ix.sample(0) {
        if s0.applied().is_some() {
            t.violations += 1;
            r.note(format!(
                "sample 0 reports applied_cmd_seq {} before any command",
                applied(s0)
            ));
        }
    }
    for c in rec.sent.iter().filter(|c| c.kind == CmdKind::Good) {
        let Some(next) = ix.sample(c.seq + 1) else {
            continue;
        };
        let ok = next.applied() == Some(c.seq)
            && !next.safe()
            && (0..n).all(|i| torque_eq(next.applied_torque_nm[i], c.torque_nm[i]));
        if ok {
            t.checked += 1;
            continue;
        }
        if let Some(e) = ix.excuse(c, next) {
            t.excuse(e);
            continue;
        }
        t.violations += 1;
        if t.violations <= 1 {
            r.note(format!(
                "sample {}: applied_cmd_seq {}, torque {}{} after command {} with torque {:?}",
                next.seq,
                applied(next),
                torques(next, n),
                if next.safe() { ", FLAG_SAFE_STATE" } else { "" },
                c.seq,
                &c.torque_nm[..n]
            ));
        }
    }
    // The whole run, not a prefix: the driver ran its --cycles and exited 0. Counted by
    // seq, so samples overwritten in the checker's queue count (gaps of the driver's own
    // are `sequence_gaps`' to judge).
    let ran = rec.ticks().map(|s| s.seq + 1).max().unwrap_or(0);
    let done = completed(rec);
    if ran != rec.cycles {
        r.note(format!("the driver ran {ran} of its {} cycles", rec.cycles));
    }
    if let Some(d) = &done {
        r.note(format!("{d} at the end of the run"));
    }
    r.pass = t.violations == 0
        && t.checked > 0
        && t.enough_judged()
        && ran == rec.cycles
        && done.is_none();
    r.measured = format!(
        "{} of {} commands applied as sent, {} not",
        t.checked,
        t.checked + t.violations + t.excused(),
        t.violations
    );
    r.note(t.describe());
    t.record(&mut r);
    r
}

/// `safe_state_on_stale_command`: after the last command (answering sample k), the first
/// sample with `FLAG_SAFE_STATE` comes no later than k + `command_timeout_periods` + 1, and
/// every later sample carries it with `applied_cmd_seq = NO_COMMAND_SEQ` and the safe torque
/// (the commands the checker still sends in it are ignored). A stop before the checker fell
/// silent is judged the same way when [`stall_excuse`] explains it (see `stale_episode`),
/// and fails when every command of its timeout window was on time.
pub fn safe_state_on_stale_command(rec: &SessionRecord) -> ClauseResult {
    let p = rec.timeout_periods;
    let r = ClauseResult::new(
        "safe_state_on_stale_command",
        format!(
            "first FLAG_SAFE_STATE sample ≤ last answered + {p} + 1; then NO_COMMAND_SEQ, {}",
            match rec.safe_action {
                SafeAction::ZeroTorque => "zero torque",
                SafeAction::HoldLast => "last torque held",
            }
        ),
    );
    if rec.error.is_some() {
        return r.session_failed(rec);
    }
    let mut r = r.on(rec);
    let ix = Index::new(rec);
    let n = rec.n;
    let Some(StaleEpisode {
        last,
        first_safe,
        early,
    }) = stale_episode(rec)
    else {
        return r.fail("the checker sent no command");
    };
    let k0 = last.seq;
    let limit_seq = k0 + p + 1;
    match (&early, first_safe) {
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
    let Some(s1) = first_safe else {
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
    // Commands after k_ref and before the safe state: each one on time must have been
    // applied (the ones answering safe samples must not be).
    let mut unapplied = 0u64;
    for c in rec
        .sent
        .iter()
        .filter(|c| c.kind == CmdKind::Good && c.seq > k_ref && c.seq < s1.seq)
    {
        if let Some(next) = ix.sample(c.seq + 1) {
            if ix.excuse(c, next).is_none() {
                unapplied += 1;
                if unapplied == 1 {
                    r.note(format!(
                        "command {} was on time but sample {} reports applied_cmd_seq {}",
                        c.seq,
                        next.seq,
                        applied(next)
                    ));
                }
            }
        }
    }
    if k_ref < k0 && unapplied == 0 {
        r.note(format!(
            "the driver last applied command {k_ref}: {}..={k0} reached it late (checker or \
             host stall)",
            k_ref + 1
        ));
    }
    // The torque held in the safe state (`hold_last`): the one reported with command k_ref,
    // unless a later report was overwritten in the checker's queue; then the safe state's
    // own, which must stay constant.
    let unseen = (k_ref + 1..s1.seq)
        .filter(|&j| ix.sample(j).is_none())
        .count();
    let held = if unseen == 0 {
        ix.sample(k_ref + 1).map(|s| s.applied_torque_nm)
    } else {
        Some(s1.applied_torque_nm)
    };
    // Where the safe state began: at s1, or, if the samples before it were overwritten in
    // the checker's queue, somewhere after the last one it received.
    let before = rec
        .ticks()
        .filter(|s| s.seq < s1.seq)
        .map(|s| s.seq)
        .max()
        .unwrap_or(0);
    let began_by = if before + 1 < s1.seq {
        r.note(format!(
            "samples {}..{} were overwritten in the checker's queue: the safe state began \
             after {before}",
            before + 1,
            s1.seq
        ));
        before + 1
    } else {
        s1.seq
    };
    let mut bad_after = 0u64;
    let mut after = 0u64;
    for s in rec.ticks().filter(|s| s.seq >= s1.seq) {
        after += 1;
        let torque_ok = match rec.safe_action {
            SafeAction::ZeroTorque => s.applied_torque_nm[..n].iter().all(|u| *u == 0.0),
            SafeAction::HoldLast => {
                held.is_some_and(|h| (0..n).all(|i| torque_eq(s.applied_torque_nm[i], h[i])))
            }
        };
        if !s.safe() || s.applied().is_some() || !torque_ok {
            bad_after += 1;
            if bad_after == 1 {
                r.note(format!(
                    "sample {} in the safe state: FLAG_SAFE_STATE {}, applied_cmd_seq {}, torque {}",
                    s.seq,
                    s.safe(),
                    applied(s),
                    torques(s, n)
                ));
            }
        }
    }
    let dt = i128::from(s1.t_publish_ns) - i128::from(last.t_sent_ns);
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
    r.value("last_answered", k0 as f64);
    r.value("first_safe_seq", s1.seq as f64);
    r.value("limit_seq", limit_seq as f64);
    r.value("time_to_safe_ns", dt as f64);
    r
}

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

/// `safe_stop_in_summary`: `plant_summary.json` has `safe_stop` with `fault`, `cycle`,
/// `last_good_cycle` (= the last command the samples report applied), `time_to_safe_ns`,
/// `detail`.
pub fn safe_stop_in_summary(rec: &SessionRecord) -> ClauseResult {
    let p = rec.timeout_periods;
    let t = rec.period_ns;
    let r = ClauseResult::new(
        "safe_stop_in_summary",
        format!(
            "plant_summary.json safe_stop: last_good_cycle = last applied per the samples, \
             cycle ≤ last answered + {p} + 1, {} ≤ time_to_safe ≤ its command → first safe \
             sample",
            ms((p.saturating_sub(1) * t) as f64)
        ),
    );
    if rec.error.is_some() {
        return r.session_failed(rec);
    }
    let mut r = r.on(rec);
    let summary = match &rec.summary {
        Ok(v) => v,
        Err(e) => return r.fail(e.clone()),
    };
    let Some(ss) = summary.get("safe_stop").filter(|v| v.is_object()) else {
        return r.fail(format!(
            "no safe_stop object (found {})",
            summary
                .get("safe_stop")
                .map_or("nothing".to_owned(), |v| v.to_string())
        ));
    };
    let text = |k: &str| ss.get(k).and_then(|v| v.as_str()).map(str::to_owned);
    let num = |k: &str| ss.get(k).and_then(serde_json::Value::as_u64);
    let (fault, detail) = (text("fault"), text("detail"));
    let (cycle, last_good, tts) = (num("cycle"), num("last_good_cycle"), num("time_to_safe_ns"));
    let missing: Vec<&str> = [
        ("fault", fault.is_some()),
        ("cycle", cycle.is_some()),
        ("last_good_cycle", last_good.is_some()),
        ("time_to_safe_ns", tts.is_some()),
        ("detail", detail.is_some()),
    ]
    .iter()
    .filter(|(_, ok)| !ok)
    .map(|(k, _)| *k)
    .collect();
    let (Some(fault), Some(cycle), Some(last_good), Some(tts), Some(detail)) =
        (fault, cycle, last_good, tts, detail)
    else {
        return r.fail(format!("safe_stop lacks {}: {ss}", missing.join(", ")));
    };
    // The stop the session provoked, or an earlier one a host stall explains (judged as
    // such by `safe_state_on_stale_command`).
    let Some(StaleEpisode {
        last, first_safe, ..
    }) = stale_episode(rec)
    else {
        return r.fail("the checker sent no command");
    };
    let k0 = last.seq;
    // The summary must agree with the samples: its last good cycle is the last command they
    // report applied (k0 unless the last commands reached the driver late).
    let k_ref = first_safe
        .and_then(|s| last_applied(rec, s.seq))
        .unwrap_or(k0);
    // The driver measures from the command's arrival to its decision, the checker from
    // sending the command to receiving the first safe sample: the driver's figure must lie
    // within the checker's (plus a tenth of a period for the clocks' read-out order), and
    // be at least (timeout − 1) periods: a stale command is one that is that old.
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
    let outer = first_safe
        .zip(rec.command(if agrees { last_good } else { k_ref }))
        .map(|(s, c)| s.t_publish_ns.saturating_sub(c.t_sent_ns));
    let lower = p.saturating_sub(1) * t;
    let upper = outer.map_or(1_000_000_000, |o| o + t / 10);
    r.pass = !fault.is_empty()
        && agrees
        && cycle > last_good
        && cycle <= k0 + p + 1
        && tts >= lower
        && tts <= upper;
    r.measured = format!(
        "fault {fault}, cycle {cycle}, last_good_cycle {last_good} (samples: {k_ref}), \
         time_to_safe {} (checker saw {})",
        ms(tts as f64),
        outer.map_or("no safe sample".to_owned(), |o| ms(o as f64))
    );
    r.note(format!("detail: {detail}"));
    if fault != "stale_command" {
        r.note(format!(
            "fault {fault:?} (the SDK calls a silent controller stale_command)"
        ));
    }
    r.value("time_to_safe_ns", tts as f64);
    r.value("cycle", cycle as f64);
    r.value("last_good_cycle", last_good as f64);
    r
}

/// The driver ran its cycles out and exited 0 (sessions that end by themselves).
fn completed(rec: &SessionRecord) -> Option<String> {
    match &rec.exit {
        Some(e) if e.code == Some(0) && !e.killed_by_checker => None,
        Some(e) => Some(format!(
            "driver {}{}",
            e.describe(),
            if e.killed_by_checker {
                " (killed by the checker)"
            } else {
                ""
            }
        )),
        None => Some("driver did not exit".to_owned()),
    }
}

/// `rejects_nan` / `rejects_inf` / `rejects_over_limit`: an invalid command answering k is
/// not applied: sample k+1 reports another `applied_cmd_seq` and a finite torque within the
/// limits. The driver keeps running.
pub fn rejects(name: &'static str, rec: &SessionRecord, kind: CmdKind) -> ClauseResult {
    let r = ClauseResult::new(
        name,
        "not applied: next applied_cmd_seq ≠ its seq, applied torque finite within ±limit; \
         driver runs on"
            .to_owned(),
    );
    if rec.error.is_some() {
        return r.session_failed(rec);
    }
    let mut r = r.on(rec);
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
            t.excuse(Excuse::CheckerLate);
            continue;
        }
        let within = (0..n).all(|i| {
            let u = next.applied_torque_nm[i];
            u.is_finite() && u.abs() <= rec.torque_limit[i]
        });
        if next.applied() != Some(c.seq) && within {
            t.checked += 1;
        } else {
            t.violations += 1;
            if t.violations == 1 {
                r.note(format!(
                    "command {} with torque {:?} → sample {}: applied_cmd_seq {}, torque {}",
                    c.seq,
                    &c.torque_nm[..n],
                    next.seq,
                    applied(next),
                    torques(next, n)
                ));
            }
        }
        // Informative only: the next valid command is applied again.
        if ix.command(c.seq + 1).is_some()
            && ix.sample(c.seq + 2).and_then(Seen::applied) == Some(c.seq + 1)
        {
            recovered += 1;
        }
    }
    let done = completed(rec);
    r.pass = t.violations == 0 && t.checked > 0 && done.is_none();
    r.measured = format!(
        "{} of {total} refused, {} applied; the next valid one applied again after {recovered}",
        t.checked, t.violations
    );
    if let Some(d) = done {
        r.note(format!("{d} at the end of the run"));
    }
    if t.checker_late > 0 {
        r.note(t.describe());
    }
    t.record(&mut r);
    r
}

/// `clamps_over_limit` (`over_limit = "clamp"`): an over-limit command answering k is applied
/// with each joint clamped to ±limit.
pub fn clamps_over_limit(rec: &SessionRecord) -> ClauseResult {
    let r = ClauseResult::new(
        "clamps_over_limit",
        "applied (next applied_cmd_seq = its seq) with each joint clamped to ±limit".to_owned(),
    );
    if rec.error.is_some() {
        return r.session_failed(rec);
    }
    let mut r = r.on(rec);
    let ix = Index::new(rec);
    let n = rec.n;
    let mut t = Tally::default();
    let mut total = 0u64;
    for c in rec.sent.iter().filter(|c| c.kind == CmdKind::OverLimit) {
        total += 1;
        let Some(next) = ix.sample(c.seq + 1) else {
            continue;
        };
        let ok = next.applied() == Some(c.seq)
            && (0..n).all(|i| {
                let lim = rec.torque_limit[i];
                torque_eq(next.applied_torque_nm[i], c.torque_nm[i].clamp(-lim, lim))
            });
        if ok {
            t.checked += 1;
        } else if let Some(e) = ix.excuse(c, next) {
            t.excuse(e);
        } else {
            t.violations += 1;
            if t.violations == 1 {
                r.note(format!(
                    "command {} with torque {:?} → sample {}: applied_cmd_seq {}, torque {} \
                     (limit {:?})",
                    c.seq,
                    &c.torque_nm[..n],
                    next.seq,
                    applied(next),
                    torques(next, n),
                    rec.torque_limit
                ));
            }
        }
    }
    let done = completed(rec);
    r.pass = t.violations == 0 && t.checked > 0 && done.is_none();
    r.measured = format!(
        "{} of {total} applied clamped to ±{:?} N m, {} not",
        t.checked, rec.torque_limit, t.violations
    );
    if let Some(d) = done {
        r.note(format!("{d} at the end of the run"));
    }
    if t.excused() > 0 {
        r.note(t.describe());
    }
    t.record(&mut r);
    r
}

/// `rearm`: in the safe state, valid commands without `FLAG_REARM` are ignored; the one with
/// it (answering j) ends the safe state within 2 samples, after which `applied_cmd_seq`
/// follows the commands again.
pub fn rearm(rec: &SessionRecord) -> ClauseResult {
    let r = ClauseResult::new(
        "rearm",
        "commands without FLAG_REARM ignored in the safe state; FLAG_SAFE_STATE clear ≤ 2 \
         samples after the first FLAG_REARM command that reached the driver in time; then \
         commands applied again"
            .to_owned(),
    );
    if rec.error.is_some() {
        return r.session_failed(rec);
    }
    let mut r = r.on(rec);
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
    // Valid commands sent in the safe state before the re-arm must be ignored.
    let mut applied_without_rearm = 0u64;
    let mut ignored = 0u64;
    for c in rec
        .sent
        .iter()
        .filter(|c| c.seq >= s1.seq && c.seq < first_rearm.seq && c.kind == CmdKind::Good)
    {
        if let Some(next) = ix.sample(c.seq + 1) {
            if next.safe() && next.applied().is_none() {
                ignored += 1;
            } else {
                applied_without_rearm += 1;
                if applied_without_rearm == 1 {
                    r.note(format!(
                        "command {} without FLAG_REARM → sample {}: FLAG_SAFE_STATE {}, \
                         applied_cmd_seq {}",
                        c.seq,
                        next.seq,
                        next.safe(),
                        applied(next)
                    ));
                }
            }
        }
    }
    // The checker asks for the re-arm on every safe sample (as `arm-controller --rearm`
    // does); one it sent too late, or that met a tick the host started late, proves nothing.
    let on_time = |c: &&Sent| {
        ix.sample(c.seq + 1)
            .is_some_and(|next| ix.excuse(c, next).is_none())
    };
    let late_rearms = |before: u64| {
        rearms
            .iter()
            .filter(|c| c.seq < before && !on_time(c))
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
        .find(|c| on_time(c));
    let j_seq = j.map_or(first_clear.seq.saturating_sub(1), |c| c.seq);
    let after = first_clear.seq - j_seq;
    if late_rearms(first_clear.seq) > 0 {
        r.note(format!(
            "{} FLAG_REARM commands before the clear were late or met host-late ticks",
            late_rearms(first_clear.seq)
        ));
    }
    let mut t = Tally::default();
    let mut back_in_safe = false;
    for s in rec.ticks().filter(|s| s.seq >= first_clear.seq) {
        if back_in_safe {
            break;
        }
        if s.safe() {
            // Stale again: the driver's fault only if the checker answered the preceding
            // timeout window in time on ticks the host ran in time.
            back_in_safe = true;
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
            continue;
        }
        let Some(c) = ix.command(s.seq - 1) else {
            continue;
        };
        if s.applied() == Some(c.seq) {
            t.checked += 1;
        } else if let Some(e) = ix.excuse(c, s) {
            t.excuse(e);
        } else {
            t.violations += 1;
            if t.violations == 1 {
                r.note(format!(
                    "sample {} after the re-arm: applied_cmd_seq {}",
                    s.seq,
                    applied(s)
                ));
            }
        }
    }
    // A re-entry the checker's lateness explains cuts the run short; then one applied
    // command must do, otherwise 20.
    let needed = if back_in_safe && t.violations == 0 {
        1
    } else {
        20
    };
    r.pass = applied_without_rearm == 0 && after <= 2 && t.violations == 0 && t.checked >= needed;
    r.measured = format!(
        "safe from sample {}; {ignored} commands without FLAG_REARM ignored, {applied_without_rearm} \
         applied; clear {after} sample(s) after FLAG_REARM on {}; then {} applied, {} not",
        s1.seq, j_seq, t.checked, t.violations
    );
    if t.excused() > 0 {
        r.note(t.describe());
    }
    r.value("first_safe_seq", s1.seq as f64);
    r.value("rearm_seq", j_seq as f64);
    r.value("samples_to_clear", after as f64);
    t.record(&mut r);
    r
}

/// `shutdown_sigint` / `shutdown_sigterm`: after the signal the driver publishes a last
/// sample with `FLAG_STOPPING`, exits 0 within 2 s, and leaves `plant.csv` with a header and
/// one row per completed cycle, and `plant_summary.json` with `cycles`.
pub fn shutdown(name: &'static str, rec: &SessionRecord, signal: Signal) -> ClauseResult {
    let r = ClauseResult::new(
        name,
        "FLAG_STOPPING sample, exit 0 within 2 s, plant.csv rows = summary cycles = cycles run"
            .to_owned(),
    );
    if rec.error.is_some() {
        return r.session_failed(rec);
    }
    let mut r = r.on(rec);
    let Some((sig, t_sig)) = rec.signal else {
        return r.fail(format!(
            "{signal} not sent: the run ended at sample {} first",
            rec.ticks().last().map_or(0, |s| s.seq)
        ));
    };
    let stop_seen = rec
        .samples
        .iter()
        .any(|s| s.stopping() && s.t_receive_ns >= t_sig);
    let Some(exit) = &rec.exit else {
        return r.fail(format!("did not exit after {sig}"));
    };
    let exit_s = exit.t_exit_ns.saturating_sub(t_sig) as f64 / 1e9;
    let last_seq = rec.ticks().last().map_or(0, |s| s.seq);
    let cycles = rec
        .summary
        .as_ref()
        .ok()
        .and_then(|v| v.get("cycles"))
        .and_then(serde_json::Value::as_u64);
    let mut problems = Vec::new();
    if !stop_seen {
        problems.push("no FLAG_STOPPING sample".to_owned());
    }
    if exit.code != Some(0) || exit.killed_by_checker {
        problems.push(format!(
            "{}{}",
            exit.describe(),
            if exit.killed_by_checker {
                " (killed by the checker)"
            } else {
                ""
            }
        ));
    }
    if exit_s > 2.0 {
        problems.push(format!("exit took {exit_s:.3} s"));
    }
    match &rec.summary {
        Err(e) => problems.push(e.clone()),
        Ok(_) if cycles.is_none() => problems.push("plant_summary.json has no cycles".to_owned()),
        Ok(_) => {}
    }
    match (&rec.csv_rows, cycles) {
        (Err(e), _) => problems.push(e.clone()),
        (Ok(rows), Some(c)) if *rows != c => {
            problems.push(format!("plant.csv has {rows} rows, summary cycles {c}"));
        }
        _ => {}
    }
    if let Some(c) = cycles {
        if c < last_seq || c > last_seq + 1 {
            problems.push(format!(
                "summary cycles {c}, but the last sample was {last_seq} (expected {last_seq} or {})",
                last_seq + 1
            ));
        }
    }
    r.pass = problems.is_empty();
    r.measured = format!(
        "{} {exit_s:.3} s after {sig}, FLAG_STOPPING {}, plant.csv {} rows, summary cycles {}",
        exit.describe(),
        if stop_seen { "seen" } else { "missing" },
        rec.csv_rows.as_ref().map_or("?".to_owned(), u64::to_string),
        cycles.map_or("?".to_owned(), |c| c.to_string())
    );
    for p in problems {
        r.note(p);
    }
    r.value("exit_s", exit_s);
    r
}

/// `text` without ANSI escape sequences (`ESC [ ... letter`).
fn strip_ansi(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' && chars.peek() == Some(&'[') {
            chars.next();
            for c in chars.by_ref() {
                if c.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// The driver's message about the contract: a log line that mentions "contract" (outside
/// the domain name), preferring error lines.
fn contract_message(log: &str, domain: &str) -> Option<String> {
    let lines: Vec<String> = strip_ansi(log)
        .lines()
        .map(|l| l.replace(domain, "").trim().to_owned())
        .filter(|l| l.to_ascii_lowercase().contains("contract"))
        .collect();
    let is_error = |l: &&String| l.to_ascii_lowercase().contains("error");
    lines
        .iter()
        .find(is_error)
        .or_else(|| lines.first())
        .cloned()
}

/// `refuses_wrong_contract_version`: a command stamped with another contract version makes
/// the driver exit non-zero within 2 s with a message containing "contract", without
/// applying it.
pub fn refuses_wrong_contract_version(rec: &SessionRecord) -> ClauseResult {
    let r = ClauseResult::new(
        "refuses_wrong_contract_version",
        "exit ≠ 0 within 2 s, message mentions \"contract\", command not applied".to_owned(),
    );
    if rec.error.is_some() {
        return r.session_failed(rec);
    }
    let mut r = r.on(rec);
    let Some(bad) = rec.sent.iter().find(|c| c.kind == CmdKind::BadContract) else {
        return r.fail("the run ended before the checker sent the bad command");
    };
    let Some(exit) = &rec.exit else {
        return r.fail("did not exit");
    };
    let dt = exit.t_exit_ns.saturating_sub(bad.t_sent_ns) as f64 / 1e9;
    let line = contract_message(&rec.driver_log, &rec.domain);
    let line = line.as_deref();
    let applied = rec
        .ticks()
        .find(|s| s.seq == bad.seq + 1)
        .is_some_and(|s| s.applied() == Some(bad.seq));
    r.pass = exit.code.is_some_and(|c| c != 0)
        && !exit.killed_by_checker
        && dt <= 2.0
        && line.is_some()
        && !applied;
    r.measured = format!(
        "{}{} {dt:.3} s after a v{} command; message: {}",
        exit.describe(),
        if exit.killed_by_checker {
            " (killed by the checker)"
        } else {
            ""
        },
        CONTRACT_VERSION + 1,
        line.map_or("none mentions \"contract\"".to_owned(), |l| format!(
            "{l:?}"
        ))
    );
    if applied {
        r.note("the bad command was applied");
    }
    r.value("exit_s", dt);
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::{SensorSample, MAX_LINKS, NO_COMMAND_SEQ};

    const T: u64 = 1_000_000;

    fn record(name: &'static str) -> SessionRecord {
        SessionRecord::for_test(name)
    }

    fn sample(seq: u64, t_pub: u64, applied: u64, u: f64, flags: u32) -> Seen {
        let mut torque = [0.0; MAX_LINKS];
        torque[0] = u;
        torque[1] = u;
        Seen {
            seq,
            flags,
            contract_version: CONTRACT_VERSION,
            n_links: 2,
            sim_time_s: seq as f64 * 1e-3,
            t_publish_ns: t_pub,
            t_receive_ns: t_pub + 50_000,
            applied_cmd_seq: applied,
            applied_torque_nm: torque,
        }
    }

    fn sent(seq: u64, t: u64, kind: CmdKind, u: f64) -> Sent {
        let mut torque = [0.0; MAX_LINKS];
        torque[0] = u;
        torque[1] = u;
        Sent {
            seq,
            kind,
            flags: 0,
            torque_nm: torque,
            t_sent_ns: t,
        }
    }

    /// A well-behaved run of `len` ticks at period T, every sample answered with torque
    /// `seq`, applied on the next tick.
    fn good_run(len: u64) -> SessionRecord {
        let mut r = record("nominal");
        for k in 0..len {
            let t = 10 * T + k * T;
            let applied = if k == 0 { NO_COMMAND_SEQ } else { k - 1 };
            let u = if k == 0 { 0.0 } else { (k - 1) as f64 };
            r.samples.push(sample(k, t, applied, u, 0));
            r.sent.push(sent(k, t + 100_000, CmdKind::Good, k as f64));
        }
        r.exit = Some(crate::session::ExitInfo {
            code: Some(0),
            signal: None,
            t_exit_ns: 0,
            killed_by_checker: false,
        });
        r.cycles = len;
        r
    }

    #[test]
    fn steady_run_passes_rate_gaps_timestamps_and_applied() {
        let r = good_run(200);
        assert!(rate_and_jitter(&r, 1000.0).pass);
        assert!(sequence_gaps(&[&r]).pass);
        assert!(timestamps_monotonic(&[&r]).pass);
        assert!(sample_headers(&[&r]).pass);
        let c = commands_applied(&r);
        assert!(c.pass, "{c:?}");
        assert_eq!(c.values["checked"], 199.0);
    }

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
    fn unapplied_command_fails_but_a_late_checker_is_excused() {
        let mut r = good_run(300);
        r.samples[101].applied_cmd_seq = 99; // command 100 held back for no reason
        let c = commands_applied(&r);
        assert!(!c.pass);
        assert_eq!(c.values["violations"], 1.0);

        let mut r = good_run(300);
        r.samples[101].applied_cmd_seq = 99;
        r.sent[100].t_sent_ns = r.samples[101].t_publish_ns; // the checker was late
        let c = commands_applied(&r);
        assert!(c.pass, "{c:?}");
        assert_eq!(c.values["checker_late"], 1.0);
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

    /// Commands up to `k0`, then silence; safe from sample `s1` on.
    fn stale_run(k0: u64, s1: u64, len: u64) -> SessionRecord {
        let mut r = record("stale");
        for k in 0..len {
            let t = 10 * T + k * T;
            let (applied, u, flags) = if k >= s1 {
                (NO_COMMAND_SEQ, 0.0, SensorSample::FLAG_SAFE_STATE)
            } else if k == 0 {
                (NO_COMMAND_SEQ, 0.0, 0)
            } else {
                let a = (k - 1).min(k0);
                (a, a as f64, 0)
            };
            r.samples.push(sample(k, t, applied, u, flags));
            if k <= k0 {
                r.sent.push(sent(k, t + 100_000, CmdKind::Good, k as f64));
            }
        }
        r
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
        r.summary = Ok(serde_json::json!({"safe_stop": {
            "fault": "stale_command", "cycle": 102, "last_good_cycle": 99,
            "time_to_safe_ns": 2_500_000u64, "detail": "x"}}));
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
        r.summary = Ok(serde_json::json!({"safe_stop": {
            "fault": "stale_command", "cycle": 102, "last_good_cycle": 100,
            "time_to_safe_ns": 2_000_000u64, "detail": "no fresh command"}}));
        let c = safe_stop_in_summary(&r);
        assert!(c.pass, "{c:?}");
        r.summary = Ok(serde_json::json!({"safe_stop": {
            "fault": "stale_command", "cycle": 102, "last_good_cycle": 99,
            "time_to_safe_ns": 2_000_000u64, "detail": "x"}}));
        assert!(!safe_stop_in_summary(&r).pass);
        r.summary = Ok(serde_json::json!({"safe_stop": null}));
        assert!(!safe_stop_in_summary(&r).pass);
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

    #[test]
    fn rearm_clause_needs_ignored_commands_then_a_prompt_exit_from_safe_state() {
        // Safe from 103; commands 103, 104 ignored; 105 re-arms; applied from 106 on.
        let mut r = stale_run(100, 103, 106);
        for k in 103..105 {
            r.sent
                .push(sent(k, 10 * T + k * T + 100_000, CmdKind::Good, 1.0));
        }
        let mut re = sent(105, 10 * T + 105 * T + 100_000, CmdKind::Good, 1.0);
        re.flags = TorqueCommand::FLAG_REARM;
        r.sent.push(re);
        for k in 106..150 {
            r.samples.push(sample(k, 10 * T + k * T, k - 1, 1.0, 0));
            r.sent
                .push(sent(k, 10 * T + k * T + 100_000, CmdKind::Good, 1.0));
        }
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
        assert!(stall_excuse(&late, 50).unwrap().contains("answering 49"));
        let mut stall = good_run(100);
        for s in stall.samples.iter_mut().skip(49) {
            s.t_publish_ns += 3 * T;
        }
        assert!(stall_excuse(&stall, 50).unwrap().contains("host stall"));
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

    #[test]
    fn commands_a_stalled_checker_sent_late_are_excused_however_many_unless_most_are() {
        // The checker was not run for 30 periods: commands 100..130 left after the next
        // sample, and the driver held command 99.
        let late_from = |r: &mut SessionRecord, range: std::ops::Range<u64>| {
            for c in r.sent.iter_mut().filter(|c| range.contains(&c.seq)) {
                c.t_sent_ns += 2 * T;
            }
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
        // Most commands late: too little was judged.
        let mut r = good_run(300);
        late_from(&mut r, 50..250);
        let c = commands_applied(&r);
        assert!(!c.pass, "{c:?}");
        assert_eq!(c.values["violations"], 0.0);
    }

    #[test]
    fn a_safe_state_in_the_warm_up_is_judged_as_the_stop_when_a_stall_explains_it() {
        // The checker answers 0..=100, but the driver is safe from sample 51 on.
        let mut r = stale_run(100, 51, 150);
        // Every command before it on time: the driver had no reason.
        let c = safe_state_on_stale_command(&r);
        assert!(!c.pass, "{c:?}");
        assert!(c.measured.contains("before the commands stopped"), "{c:?}");
        // Command 50 sent after sample 51 (the host did not run the checker): that is the
        // stale-command stop, only earlier; the warm-up's later commands are ignored.
        r.sent[50].t_sent_ns = r.samples[51].t_publish_ns + 1;
        let c = safe_state_on_stale_command(&r);
        assert!(c.pass, "{c:?}");
        assert!(c.detail.contains("before the checker fell silent"), "{c:?}");
        assert_eq!(c.values["last_answered"], 50.0);
        assert_eq!(c.values["first_safe_seq"], 51.0);
        r.summary = Ok(serde_json::json!({"safe_stop": {
            "fault": "stale_command", "cycle": 50, "last_good_cycle": 49,
            "time_to_safe_ns": 1_500_000u64, "detail": "x"}}));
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
        r.summary = Ok(serde_json::json!({"safe_stop": {
            "fault": "stale_command", "cycle": 17, "last_good_cycle": 14,
            "time_to_safe_ns": 2_500_000u64, "detail": "x"}}));
        let c = safe_stop_in_summary(&r);
        assert!(c.pass, "{c:?}");
        // A last good cycle the checker did see reported otherwise is wrong.
        r.summary = Ok(serde_json::json!({"safe_stop": {
            "fault": "stale_command", "cycle": 17, "last_good_cycle": 12,
            "time_to_safe_ns": 2_500_000u64, "detail": "x"}}));
        assert!(!safe_stop_in_summary(&r).pass);
    }

    #[test]
    fn a_re_arm_that_came_too_late_is_asked_for_again_and_the_next_one_counts() {
        // Safe from 103; commands 103, 104 ignored; the re-arm answering 105 is sent after
        // sample 106, which is still safe; the one answering 106 clears it at 107.
        let mut r = stale_run(100, 103, 107);
        for k in 103..105 {
            r.sent
                .push(sent(k, 10 * T + k * T + 100_000, CmdKind::Good, 1.0));
        }
        for (k, t_sent) in [
            (105, 10 * T + 106 * T + 10),
            (106, 10 * T + 106 * T + 100_000),
        ] {
            let mut re = sent(k, t_sent, CmdKind::Good, 1.0);
            re.flags = TorqueCommand::FLAG_REARM;
            r.sent.push(re);
        }
        for k in 107..150 {
            r.samples.push(sample(k, 10 * T + k * T, k - 1, 1.0, 0));
            r.sent
                .push(sent(k, 10 * T + k * T + 100_000, CmdKind::Good, 1.0));
        }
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

    fn shutdown_run(code: i32, rows: u64, cycles: u64) -> SessionRecord {
        let mut r = good_run(300);
        r.signal = Some((Signal::SIGINT, r.samples[299].t_publish_ns - 1));
        let mut stop = sample(300, 0, NO_COMMAND_SEQ, 0.0, SensorSample::FLAG_STOPPING);
        stop.t_receive_ns = r.samples[299].t_publish_ns + 1_000_000;
        r.samples.push(stop);
        r.exit = Some(crate::session::ExitInfo {
            code: Some(code),
            signal: None,
            t_exit_ns: r.samples[299].t_publish_ns + 5_000_000,
            killed_by_checker: false,
        });
        r.csv_rows = Ok(rows);
        r.summary = Ok(serde_json::json!({ "cycles": cycles }));
        r
    }

    #[test]
    fn shutdown_needs_exit_0_and_one_csv_row_per_cycle() {
        let c = shutdown(
            "shutdown_sigint",
            &shutdown_run(0, 300, 300),
            Signal::SIGINT,
        );
        assert!(c.pass, "{c:?}");
        assert!(!shutdown("s", &shutdown_run(1, 300, 300), Signal::SIGINT).pass);
        assert!(!shutdown("s", &shutdown_run(0, 299, 300), Signal::SIGINT).pass);
        assert!(!shutdown("s", &shutdown_run(0, 250, 250), Signal::SIGINT).pass);
    }
}
