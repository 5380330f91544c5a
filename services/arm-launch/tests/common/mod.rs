//! Helpers of the launcher's system and fault tests: the service binaries, the stack of
//! three processes and their logs, the summary files as their `arm_schema` types. What all
//! services' process tests share is in `arm_testkit`.
#![allow(dead_code, clippy::unwrap_used)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::Duration;

use arm_schema::{DriverSummary, Role, StageSummary};
pub use arm_testkit::serial;

/// The services every test here runs.
const SERVICES: [&str; 8] = [
    "arm-driver-sim",
    "arm-estimator",
    "arm-controller",
    "arm-record",
    "arm-top",
    "arm-param",
    "arm-bridge",
    "arm-move",
];

/// Folder of the service binaries (built if missing; `scripts/test.sh` builds them first).
pub fn bin_dir() -> PathBuf {
    arm_testkit::bin_dir(env!("CARGO_BIN_EXE_arm-launch"), &SERVICES)
}

/// `arm-launch --bin-dir <bins> --config <cfg> --out <out> <extra>`.
pub fn launcher_in(bins: &Path, cfg: &Path, out: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_arm-launch"));
    c.arg("--bin-dir")
        .arg(bins)
        .arg("--config")
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .args(extra);
    c
}

/// `arm-launch` of one lockstep run with the NDO on, no plots and no recording, in `domain`:
/// the command, for more arguments.
pub fn lockstep_launcher(bins: &Path, cfg: &Path, out: &Path, domain: &str) -> Command {
    let mut c = launcher_in(bins, cfg, out, &["--domain", domain]);
    c.args([
        "--mode",
        "lockstep",
        "--ndo",
        "on",
        "--no-plots",
        "--no-record",
    ]);
    c
}

/// A fresh temp folder for test `name`.
pub fn tmp(name: &str) -> arm_testkit::TmpDir {
    arm_testkit::tmp("arm-sys", name)
}

/// The paper scenario with `duration_s` and text replacements applied, written to `dir`.
pub fn scenario_with(dir: &Path, duration_s: f64, replace: &[(&str, &str)]) -> PathBuf {
    let duration = format!("duration_s = {duration_s}");
    let all: Vec<(&str, &str)> = std::iter::once(("duration_s = 20.0", duration.as_str()))
        .chain(replace.iter().copied())
        .collect();
    arm_testkit::paper_scenario(dir, &all)
}

/// One service process with its log file; killed on drop if still running.
pub struct Proc {
    pub name: String,
    pub child: Child,
    pub log: PathBuf,
}

impl Proc {
    /// Starts `bin` with the common arguments (`--config --domain --log-dir`) and `extra`.
    pub fn start(bin: &str, cfg: &Path, domain: &str, dir: &Path, extra: &[&str]) -> Proc {
        let log = dir.join(format!("{bin}.{}.log", std::process::id()));
        let f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)
            .unwrap();
        let child = Command::new(bin_dir().join(bin))
            .args(["--config", cfg.to_str().unwrap(), "--domain", domain])
            .args(["--log-dir", dir.to_str().unwrap()])
            .args(extra)
            .stdin(Stdio::null())
            .stdout(f.try_clone().unwrap())
            .stderr(f)
            .spawn()
            .unwrap();
        Proc {
            name: bin.to_owned(),
            child,
            log,
        }
    }

    pub fn kill9(&mut self) {
        self.signal(nix::sys::signal::Signal::SIGKILL);
        let _ = self.child.wait();
    }

    pub fn signal(&self, sig: nix::sys::signal::Signal) {
        nix::sys::signal::kill(nix::unistd::Pid::from_raw(self.child.id() as i32), sig).unwrap();
    }

    /// Waits up to `timeout` for the exit; panics (after killing it) if it does not exit.
    pub fn wait(&mut self, timeout: Duration) -> ExitStatus {
        let mut status = None;
        arm_testkit::poll_until(timeout, || {
            status = self.child.try_wait().unwrap();
            status.is_some()
        });
        if let Some(st) = status {
            return st;
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        panic!(
            "{} did not exit within {timeout:?}:\n{}",
            self.name,
            self.log_text()
        );
    }

    /// Waits up to `timeout` for a successful exit; panics with the log otherwise.
    pub fn wait_ok(&mut self, timeout: Duration) {
        let st = self.wait(timeout);
        assert!(st.success(), "{}: {st:?}\n{}", self.name, self.log_text());
    }

    /// Whether it is still running.
    pub fn running(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }

    /// Its log without ANSI colours.
    pub fn log_text(&self) -> String {
        strip_ansi(&std::fs::read_to_string(&self.log).unwrap_or_default())
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Estimator, controller and driver (`arm-driver-sim`), started in that order in `mode`, each
/// with its own extra arguments. On core 0, as the launcher places them: a host stall then
/// hits all three alike and the driver does not blame a peer for it; SCHED_FIFO 20 in
/// realtime.
pub fn start_stack(
    cfg: &Path,
    domain: &str,
    dir: &Path,
    mode: &str,
    est: &[&str],
    ctl: &[&str],
    driver: &[&str],
) -> (Proc, Proc, Proc) {
    let rt = if mode == "realtime" { "20" } else { "0" };
    let common = ["--mode", mode, "--rt-priority", rt, "--cpu", "0"];
    let start = |bin: &str, extra: &[&str]| {
        Proc::start(bin, cfg, domain, dir, &[&common[..], extra].concat())
    };
    (
        start("arm-estimator", est),
        start("arm-controller", ctl),
        start("arm-driver-sim", driver),
    )
}

pub fn strip_ansi(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut it = s.chars();
    while let Some(c) = it.next() {
        if c == '\u{1b}' {
            for d in it.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// `dir/driver_summary.json`, as the launcher reads it.
pub fn driver_summary(dir: &Path) -> DriverSummary {
    arm_testkit::read_json(&dir.join("driver_summary.json"))
}

/// `dir/<role>_summary.json` of a stage, as the launcher reads it (and written by `role`).
pub fn stage_summary(dir: &Path, role: Role) -> StageSummary {
    let s: StageSummary =
        arm_testkit::read_json(&dir.join(format!("{}_summary.json", role.as_str())));
    assert_eq!(s.role, role.as_str());
    s
}

/// Rows of a CSV log as maps column → value.
pub fn csv_rows(path: &Path) -> Vec<HashMap<String, f64>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    lines
        .map(|l| {
            header
                .iter()
                .zip(l.split(','))
                .map(|(h, v)| ((*h).to_owned(), v.parse::<f64>().unwrap_or(f64::NAN)))
                .collect()
        })
        .collect()
}

/// Waits until `path` has at least `rows` data rows (or panics after `timeout`).
pub fn wait_rows(path: &Path, rows: usize, timeout: Duration) {
    arm_testkit::wait_rows(path, rows, timeout, String::new);
}

/// Waits until `p`'s log contains `needle` (or panics after `timeout`).
pub fn wait_log(p: &Proc, needle: &str, timeout: Duration) {
    arm_testkit::wait_until(
        timeout,
        || p.log_text().contains(needle),
        || format!("{} never logged {needle:?}:\n{}", p.name, p.log_text()),
    );
}

/// SHA-256 of the paper scenario's lockstep `run.csv`, recorded from the build before the
/// service-skeleton restructuring: a refactor of the loop must not change one byte. A change
/// of the maths or the CSV format that is meant to change the numbers updates these values
/// (and says so in its commit).
pub fn golden_run_csv_sha256(run: &str) -> &'static str {
    match run {
        "ndo_on" => "219bbdd4a627b474cc5ba36a1c3c872d3e32c00909e32bfe9c9848ab098d23b6",
        "ndo_off" => "47077f18c7a22aaa7255d96c073006ce9b103fd2e2718db9bf88e7c89c28e829",
        other => panic!("no recorded run.csv for {other}"),
    }
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The child of `parent` whose command is `name`, from `/proc`.
pub fn child_named(parent: u32, name: &str) -> Option<u32> {
    std::fs::read_dir("/proc").ok()?.find_map(|e| {
        let pid: u32 = e.ok()?.file_name().to_str()?.parse().ok()?;
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
        let (head, tail) = stat.rsplit_once(')')?;
        let comm = head.split_once('(')?.1;
        let mut f = tail.split_whitespace();
        let state = f.next()?;
        let ppid: u32 = f.next()?.parse().ok()?;
        // A killed child stays a zombie until the launcher reaps it.
        (comm == name && ppid == parent && state != "Z").then_some(pid)
    })
}

/// The launcher, stopped (SIGTERM, then SIGKILL) if the test fails before it does.
pub struct Launch(pub std::process::Child);

impl Drop for Launch {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = Command::new("kill")
                .args(["-TERM", &self.0.id().to_string()])
                .status();
            for _ in 0..300 {
                if let Ok(Some(_)) = self.0.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(100));
            }
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// `arm-launch` of the paper scenario of `duration_s` in `dir`, recorded, with `args`, its
/// output discarded; returns it and its recorder's pid once `run.mcap` holds at least
/// `mcap_bytes` (the loop is running).
pub fn launch_recorded(
    dir: &Path,
    duration_s: f64,
    args: &[&str],
    mcap_bytes: u64,
) -> (Launch, u32) {
    let cfg = scenario_with(dir, duration_s, &[]);
    let out = dir.join("out");
    let launch = Launch(
        launcher_in(&bin_dir(), &cfg, &out, args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let launcher = launch.0.id();
    let mcap_path = out.join("ndo_on").join("run.mcap");
    let mut recorder = None;
    arm_testkit::wait_until(
        Duration::from_secs(120),
        || {
            recorder = recorder.or_else(|| child_named(launcher, "arm-record"));
            let size = std::fs::metadata(&mcap_path).map_or(0, |m| m.len());
            recorder.is_some() && size >= mcap_bytes
        },
        || format!("{} did not grow", mcap_path.display()),
    );
    (launch, recorder.unwrap())
}
