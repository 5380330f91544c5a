//! Helpers of the process tests: binaries, child guards, the emulator's address, scenarios.
#![allow(clippy::unwrap_used, dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Mutex, MutexGuard, Once};
use std::time::{Duration, Instant};

/// `target/debug` (or wherever cargo put this package's binaries); builds estimator,
/// controller and launcher once if they are not there (`scripts/test.sh` builds them up
/// front).
pub fn bin_dir() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_BIN_EXE_arm-driver-udp"))
        .parent()
        .unwrap()
        .to_path_buf();
    static BUILD: Once = Once::new();
    BUILD.call_once(|| {
        if ["arm-estimator", "arm-controller", "arm-launch"]
            .iter()
            .any(|b| !dir.join(b).exists())
        {
            let st = Command::new(env!("CARGO"))
                .args([
                    "build",
                    "-p",
                    "arm-estimator",
                    "-p",
                    "arm-controller",
                    "-p",
                    "arm-launch",
                ])
                .status()
                .unwrap();
            assert!(st.success(), "building estimator and controller failed");
        }
    });
    dir
}

/// The process tests of one file run one at a time (realtime loops on 2 cores).
pub fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// A fresh directory for one test.
pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("arm-udp-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The iceoryx2 domain of one test: its own, fixed (as the launcher's system tests do), so
/// a crashed run's leftovers are cleaned by the next run and no per-run files accumulate.
pub fn domain(name: &str) -> String {
    format!("udp_{name}")
}

/// The paper scenario with `replace` applied, written to `dir/scenario.toml`.
pub fn scenario(dir: &Path, replace: &[(&str, &str)]) -> PathBuf {
    let mut text = arm_control::config::PAPER_TWO_LINK_TOML.to_owned();
    for (from, to) in replace {
        assert!(text.contains(from), "{from:?} not in the paper scenario");
        text = text.replace(from, to);
    }
    let p = dir.join("scenario.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// The driver's watchdog for realtime tests that are not about it: 1000 periods (1 s at
/// 1 kHz). The bridge ticks on the robot's clock and counts wall-clock periods, so a host
/// pause of a few tens of ms of the bridge, estimator or controller is rightly a stale
/// command for it; a test about the protocol or a killed peer must not stop on that.
pub const LONG_WATCHDOG_PERIODS: u32 = 1000;

/// [`scenario`], with `safety.command_timeout_periods = periods` whatever the shipped
/// default is.
pub fn scenario_with_watchdog(dir: &Path, periods: u32, replace: &[(&str, &str)]) -> PathBuf {
    let p = scenario(dir, replace);
    let text = std::fs::read_to_string(&p).unwrap();
    let key = "command_timeout_periods";
    assert_eq!(
        text.lines()
            .filter(|l| l.trim_start().starts_with(key))
            .count(),
        1,
        "one {key} line in the paper scenario"
    );
    let text: Vec<String> = text
        .lines()
        .map(|l| {
            if l.trim_start().starts_with(key) {
                format!("{key} = {periods}")
            } else {
                l.to_owned()
            }
        })
        .collect();
    std::fs::write(&p, text.join("\n") + "\n").unwrap();
    let s = arm_control::config::Scenario::from_file(&p).unwrap();
    assert_eq!(s.safety.command_timeout_periods, periods);
    p
}

/// A child process killed (SIGKILL) on drop if still running, so a failed test leaves none.
pub struct Kid {
    pub name: String,
    pub child: Child,
}

impl Kid {
    /// Spawns `bin_dir()/name` with `args`, stderr into `dir/<log>.err`.
    pub fn spawn(name: &str, args: &[&str], dir: &Path, log: &str) -> Self {
        let err = std::fs::File::create(dir.join(format!("{log}.err"))).unwrap();
        let child = Command::new(bin_dir().join(name))
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::from(err))
            .spawn()
            .unwrap_or_else(|e| panic!("spawning {name}: {e}"));
        Self {
            name: name.to_owned(),
            child,
        }
    }

    /// Waits at most `limit` for the exit.
    pub fn wait_for(&mut self, limit: Duration) -> ExitStatus {
        let t = Instant::now();
        loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                return st;
            }
            assert!(
                t.elapsed() < limit,
                "{} did not exit within {limit:?}",
                self.name
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Sends `sig` (e.g. "TERM", "KILL").
    pub fn signal(&self, sig: &str) {
        let st = Command::new("kill")
            .args([&format!("-{sig}"), &self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(st.success());
    }
}

impl Drop for Kid {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Starts `arm-robot-emu --bind 127.0.0.1:0 ARGS`, reads its `listening ADDR` line.
pub fn spawn_emulator(args: &[&str], dir: &Path) -> (Kid, std::net::SocketAddr) {
    let err = std::fs::File::create(dir.join("emu.err")).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_arm-robot-emu"))
        .args(["--bind", "127.0.0.1:0"])
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::from(err))
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let kid = Kid {
        name: "arm-robot-emu".to_owned(),
        child,
    };
    let addr = line
        .strip_prefix("listening ")
        .unwrap_or_else(|| {
            panic!(
                "first stdout line {line:?}, stderr: {}",
                read(dir, "emu.err")
            )
        })
        .trim()
        .parse()
        .unwrap();
    (kid, addr)
}

/// Waits until the CSV log `path` has at least `rows` data rows; panics with `diag()` after
/// `limit` (a bound for a broken run, not a timing criterion).
pub fn wait_rows(path: &Path, rows: usize, limit: Duration, diag: impl Fn() -> String) {
    let t = Instant::now();
    loop {
        let n = std::fs::read_to_string(path)
            .map(|s| s.lines().count().saturating_sub(1))
            .unwrap_or(0);
        if n >= rows {
            return;
        }
        assert!(
            t.elapsed() < limit,
            "{} has {n} < {rows} rows after {limit:?}\n{}",
            path.display(),
            diag()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits until the file `path` contains `needle`; panics after `limit`.
pub fn wait_text(path: &Path, needle: &str, limit: Duration) {
    let t = Instant::now();
    loop {
        let text = std::fs::read_to_string(path).unwrap_or_default();
        if text.contains(needle) {
            return;
        }
        assert!(
            t.elapsed() < limit,
            "{} never said {needle:?} within {limit:?}:\n{text}",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// `dir/name` as text ("" if missing).
pub fn read(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(name)).unwrap_or_default()
}

/// `dir/name` as JSON.
pub fn json(path: &Path) -> serde_json::Value {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}
