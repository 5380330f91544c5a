//! What a session leaves for the clauses to judge: the samples seen, the commands sent, how
//! the driver ended, and its own files (`driver_summary.json` typed as
//! [`arm_schema::DriverSummary`], the rows of `driver.csv`). The record is also the session's
//! entry in the JSON report (the fields not skipped there).

use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};

use arm_control::config::{SafeAction, Scenario};
use arm_schema::DriverSummary;
use nix::sys::signal::Signal;
use serde::{Serialize, Serializer};
use shared_types::{SensorSample, MAX_LINKS, NO_COMMAND_SEQ};

use crate::plan::CmdKind;

/// A sensor sample as the checker received it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Seen {
    /// `header.seq`.
    pub seq: u64,
    /// `header.flags`.
    pub flags: u32,
    /// `header.contract_version`.
    pub contract_version: u32,
    /// `header.n_links`.
    pub n_links: u32,
    /// `sim_time_s`.
    pub sim_time_s: f64,
    /// `t_publish_ns`.
    pub t_publish_ns: u64,
    /// `monotonic_ns()` right after receiving it.
    pub t_receive_ns: u64,
    /// `applied_cmd_seq`.
    pub applied_cmd_seq: u64,
    /// `applied_torque_nm`.
    pub applied_torque_nm: [f64; MAX_LINKS],
}

impl Seen {
    /// What the checker keeps of `s`, received at `t_receive_ns`.
    pub fn new(s: &SensorSample, t_receive_ns: u64) -> Self {
        Self {
            seq: s.header.seq,
            flags: s.header.flags,
            contract_version: s.header.contract_version,
            n_links: s.header.n_links,
            sim_time_s: s.sim_time_s,
            t_publish_ns: s.t_publish_ns,
            t_receive_ns,
            applied_cmd_seq: s.applied_cmd_seq,
            applied_torque_nm: s.applied_torque_nm,
        }
    }

    /// Carries `flag`.
    pub fn has(&self, flag: u32) -> bool {
        self.flags & flag == flag
    }

    /// The last sample of a run (`FLAG_STOPPING`).
    pub fn stopping(&self) -> bool {
        self.has(SensorSample::FLAG_STOPPING)
    }

    /// In the safe state (`FLAG_SAFE_STATE`).
    pub fn safe(&self) -> bool {
        self.has(SensorSample::FLAG_SAFE_STATE)
    }

    /// Reports a command as applied.
    pub fn applied(&self) -> Option<u64> {
        (self.applied_cmd_seq != NO_COMMAND_SEQ).then_some(self.applied_cmd_seq)
    }
}

/// A command the checker sent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sent {
    /// `header.seq` (the sample answered).
    pub seq: u64,
    /// What it was meant to be.
    pub kind: CmdKind,
    /// `header.flags`.
    pub flags: u32,
    /// `torque_nm` as sent.
    pub torque_nm: [f64; MAX_LINKS],
    /// `monotonic_ns()` right after sending.
    pub t_sent_ns: u64,
}

/// Time the checker's own loop thread was kept from running, as the checker measured it
/// itself: the kernel's run-queue delay of the thread (`/proc/thread-self/schedstat`) since
/// its previous reading, plus its own clock's time from receiving a sample to having sent
/// the answer. Placed just before `end_ns`, where it delayed that answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stall {
    /// `monotonic_ns()` of the reading (after the answer went out).
    pub end_ns: u64,
    /// How long [ns].
    pub ns: u64,
}

/// How the driver process ended.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ExitInfo {
    /// Exit code, if it exited.
    pub code: Option<i32>,
    /// Signal that killed it, if any.
    pub signal: Option<i32>,
    /// `monotonic_ns()` when the checker saw it gone (polled every few ms).
    pub t_exit_ns: u64,
    /// The checker had to kill it (it did not exit by itself in time).
    pub killed_by_checker: bool,
}

impl ExitInfo {
    /// "exit 0", "exit 1", "killed by signal 9".
    pub fn describe(&self) -> String {
        match (self.code, self.signal) {
            (Some(c), _) => format!("exit {c}"),
            (None, Some(s)) => format!("killed by signal {s}"),
            _ => "unknown exit".to_owned(),
        }
    }

    /// [`describe`](Self::describe), plus " (killed by the checker)" if it was.
    pub fn describe_with_killer(&self) -> String {
        let mut s = self.describe();
        if self.killed_by_checker {
            s.push_str(" (killed by the checker)");
        }
        s
    }
}

/// Everything one session produced. Serialised (the fields not skipped) as the session's
/// entry of the JSON report: name, domain, dir, cycles, the numbers of samples and commands,
/// exit, error, wall time and host steal.
#[derive(Debug, Clone, Serialize)]
pub struct SessionRecord {
    /// Session name.
    pub name: &'static str,
    /// iceoryx2 domain used.
    pub domain: String,
    /// The driver's `--log-dir` (config, driver.log, driver.csv, driver_summary.json).
    #[serde(serialize_with = "display")]
    pub dir: PathBuf,
    /// Links n of the scenario.
    #[serde(skip)]
    pub n: usize,
    /// Loop period of the scenario \[ns\].
    #[serde(skip)]
    pub period_ns: u64,
    /// `safety.command_timeout_periods`.
    #[serde(skip)]
    pub timeout_periods: u64,
    /// Per-joint torque limits [N m].
    #[serde(skip)]
    pub torque_limit: Vec<f64>,
    /// `safety.safe_action`.
    #[serde(skip)]
    pub safe_action: SafeAction,
    /// `--cycles` given.
    pub cycles: u64,
    /// Samples in the order received (in the report: how many).
    #[serde(serialize_with = "count")]
    pub samples: Vec<Seen>,
    /// Commands in the order sent (in the report: how many, as `commands`).
    #[serde(rename = "commands", serialize_with = "count")]
    pub sent: Vec<Sent>,
    /// Signal sent to the driver and when (`monotonic_ns()`).
    #[serde(skip)]
    pub signal: Option<(Signal, u64)>,
    /// How the driver ended (None: still running when the checker gave up, then killed).
    pub exit: Option<ExitInfo>,
    /// A failure of the session itself (driver did not start, no sample, checker error).
    pub error: Option<String>,
    /// `driver_summary.json` (Err: why it could not be read; see [`read_summary`]).
    #[serde(skip)]
    pub summary: Result<DriverSummary, String>,
    /// Data rows of `driver.csv` after its header (Err: missing, empty, no header).
    #[serde(skip)]
    pub csv_rows: Result<u64, String>,
    /// The driver's stdout + stderr.
    #[serde(skip)]
    pub driver_log: String,
    /// Wall time of the session \[s\].
    pub wall_s: f64,
    /// CPU time the hypervisor took from this VM during the session \[ms\] (/proc/stat steal,
    /// all CPUs, ±10 ms); `None` where it cannot be read. Reported with the timing clauses,
    /// against which a person judges them.
    pub host_steal_ms: Option<f64>,
    /// The checker's own delays ([`Stall`]), in order: what excuses a command it sent late.
    #[serde(skip)]
    pub checker_stalls: Vec<Stall>,
}

fn display<S: Serializer>(p: &Path, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(&p.display())
}

fn count<T, S: Serializer>(v: &[T], s: S) -> Result<S::Ok, S::Error> {
    s.serialize_u64(v.len() as u64)
}

impl SessionRecord {
    /// An empty record of a session of `cycles` ticks of scenario `s`.
    pub fn new(
        name: &'static str,
        domain: String,
        dir: PathBuf,
        s: &Scenario,
        cycles: u64,
    ) -> Self {
        let capacity = cycles.min(100_000) as usize + 16;
        Self {
            name,
            domain,
            dir,
            n: s.n(),
            period_ns: (s.dt() * 1e9).round() as u64,
            timeout_periods: u64::from(s.safety.command_timeout_periods),
            torque_limit: s.torque_limit(),
            safe_action: s.safety.safe_action,
            cycles,
            samples: Vec::with_capacity(capacity),
            sent: Vec::with_capacity(capacity),
            signal: None,
            exit: None,
            error: None,
            summary: Err("not read".to_owned()),
            csv_rows: Err("not read".to_owned()),
            driver_log: String::new(),
            wall_s: 0.0,
            host_steal_ms: None,
            checker_stalls: Vec::with_capacity(capacity),
        }
    }

    /// An empty record of the paper scenario (2 links at 1 kHz) with a 2-period timeout
    /// (whatever the scenario's default) and ±100 N m torque limits (unit tests).
    #[cfg(test)]
    pub(crate) fn for_test(name: &'static str) -> Self {
        Self {
            torque_limit: vec![100.0, 100.0],
            timeout_periods: 2,
            ..Self::new(
                name,
                "d".into(),
                PathBuf::from("/nonexistent"),
                &Scenario::paper_two_link(),
                0,
            )
        }
    }

    /// Samples without the final `FLAG_STOPPING` one.
    pub fn ticks(&self) -> impl Iterator<Item = &Seen> {
        self.samples.iter().filter(|s| !s.stopping())
    }

    /// The first sample with this `seq` (not the stopping one).
    pub fn sample(&self, seq: u64) -> Option<&Seen> {
        self.ticks().find(|s| s.seq == seq)
    }

    /// The command answering `seq`.
    pub fn command(&self, seq: u64) -> Option<&Sent> {
        self.sent.iter().find(|c| c.seq == seq)
    }

    /// The last lines of the driver's log, for error messages.
    pub fn log_tail(&self, lines: usize) -> String {
        let all: Vec<&str> = self
            .driver_log
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .collect();
        all[all.len().saturating_sub(lines)..].join(" / ")
    }

    /// What went wrong with the session itself, with the driver's last words.
    pub fn failure_note(&self) -> String {
        let mut s = self.error.clone().unwrap_or_default();
        if let Some(e) = &self.exit {
            if !s.is_empty() {
                s.push_str("; ");
            }
            s.push_str(&format!("driver {}", e.describe()));
        }
        let tail = self.log_tail(4);
        if !tail.is_empty() {
            s.push_str(&format!("; driver log ({}): {tail}", self.dir.display()));
        }
        s
    }

    /// The samples as CSV: `seq,flags,t_publish_ns,t_receive_ns,sim_time_s,applied_cmd_seq,
    /// u1..un` (`applied_cmd_seq` empty for `NO_COMMAND_SEQ`).
    pub fn samples_csv(&self) -> String {
        let rows = self.samples.iter().map(|s| {
            let applied = s.applied().map_or(String::new(), |k| k.to_string());
            let fields = format!(
                "{},{},{},{},{},{applied}",
                s.seq, s.flags, s.t_publish_ns, s.t_receive_ns, s.sim_time_s
            );
            (fields, &s.applied_torque_nm)
        });
        csv_table(
            "seq,flags,t_publish_ns,t_receive_ns,sim_time_s,applied_cmd_seq",
            self.n,
            rows,
        )
    }

    /// The commands as CSV: `seq,kind,flags,t_sent_ns,u1..un`.
    pub fn commands_csv(&self) -> String {
        let rows = self.sent.iter().map(|c| {
            let fields = format!("{},{:?},{},{}", c.seq, c.kind, c.flags, c.t_sent_ns);
            (fields, &c.torque_nm)
        });
        csv_table("seq,kind,flags,t_sent_ns", self.n, rows)
    }
}

/// A CSV table: the header `head,u1..un`, then per row its leading fields and its first `n`
/// torques.
fn csv_table<'a>(
    head: &str,
    n: usize,
    rows: impl Iterator<Item = (String, &'a [f64; MAX_LINKS])>,
) -> String {
    let mut out = String::from(head);
    for i in 1..=n {
        let _ = write!(out, ",u{i}");
    }
    out.push('\n');
    for (fields, torque) in rows {
        out.push_str(&fields);
        for u in &torque[..n] {
            let _ = write!(out, ",{u}");
        }
        out.push('\n');
    }
    out
}

/// The driver's `<dir>/driver_summary.json`, typed; Err says why not (missing, or what does
/// not parse: a renamed or missing field is named, never read as 0).
pub fn read_summary(dir: &Path) -> Result<DriverSummary, String> {
    let text = fs::read_to_string(dir.join("driver_summary.json"))
        .map_err(|e| format!("driver_summary.json: {e}"))?;
    serde_json::from_str(&text).map_err(|e| format!("driver_summary.json does not parse: {e}"))
}

/// Data rows of a CSV file with a header line.
pub fn count_csv_rows(path: &Path) -> Result<u64, String> {
    let text = fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header = lines
        .next()
        .ok_or_else(|| format!("{} is empty", path.display()))?;
    let is_number = |f: &str| f.trim().parse::<f64>().is_ok();
    if header.split(',').all(is_number) {
        return Err(format!("{} has no header line", path.display()));
    }
    Ok(lines.count() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp_dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!(
            "arm-check-driver-record-{name}-{}",
            std::process::id()
        ));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn the_csv_files_have_one_row_per_sample_and_command_with_n_torques() {
        let mut r = SessionRecord::for_test("nominal");
        let mut torque = [0.0; MAX_LINKS];
        torque[..3].copy_from_slice(&[1.5, -2.0, 9.0]);
        r.samples.push(Seen {
            seq: 0,
            flags: 0,
            contract_version: 1,
            n_links: 2,
            sim_time_s: 0.0,
            t_publish_ns: 10,
            t_receive_ns: 12,
            applied_cmd_seq: NO_COMMAND_SEQ,
            applied_torque_nm: torque,
        });
        r.sent.push(Sent {
            seq: 0,
            kind: CmdKind::Nan,
            flags: 4,
            torque_nm: torque,
            t_sent_ns: 20,
        });
        assert_eq!(
            r.samples_csv(),
            "seq,flags,t_publish_ns,t_receive_ns,sim_time_s,applied_cmd_seq,u1,u2\n\
             0,0,10,12,0,,1.5,-2\n"
        );
        assert_eq!(
            r.commands_csv(),
            "seq,kind,flags,t_sent_ns,u1,u2\n0,Nan,4,20,1.5,-2\n"
        );
    }

    #[test]
    fn the_report_entry_counts_samples_and_commands_and_leaves_the_rest_out() {
        let mut r = SessionRecord::for_test("nominal");
        r.samples.resize(3, Seen::new(&SensorSample::default(), 0));
        r.wall_s = 1.5;
        let v = serde_json::to_value(&r).unwrap();
        let keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        let mut expected = [
            "name",
            "domain",
            "dir",
            "cycles",
            "samples",
            "commands",
            "exit",
            "error",
            "wall_s",
            "host_steal_ms",
        ];
        expected.sort_unstable();
        assert_eq!(keys, expected);
        assert_eq!(v["samples"], 3);
        assert_eq!(v["commands"], 0);
        assert_eq!(v["dir"], "/nonexistent");
        // The order the report has always had.
        let text = serde_json::to_string(&r).unwrap();
        assert!(text.starts_with(r#"{"name":"nominal","domain":"d","dir":"/nonexistent","cycles":0,"samples":3,"commands":0,"exit":null"#), "{text}");
    }

    #[test]
    fn a_summary_is_read_typed_and_a_missing_field_is_named() {
        let dir = tmp_dir("summary");
        assert!(read_summary(&dir)
            .unwrap_err()
            .starts_with("driver_summary.json: "));
        fs::write(dir.join("driver_summary.json"), r#"{"driver": "sim"}"#).unwrap();
        let e = read_summary(&dir).unwrap_err();
        assert!(e.contains("missing field"), "{e}");
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn csv_rows_need_a_header() {
        let dir = tmp_dir("csv");
        let p = dir.join("driver.csv");
        fs::write(&p, "t,u\n0,1\n1,2\n").unwrap();
        assert_eq!(count_csv_rows(&p), Ok(2));
        fs::write(&p, "0,1\n1,2\n").unwrap();
        assert!(count_csv_rows(&p).unwrap_err().contains("no header"));
        fs::write(&p, "").unwrap();
        assert!(count_csv_rows(&p).unwrap_err().contains("is empty"));
        let _ = fs::remove_dir_all(&dir);
    }
}
