//! Helpers of the process tests: binaries, child guards, the emulator's address, scenarios.
#![allow(clippy::unwrap_used, dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::Duration;

#[allow(unused_imports)] // not every test file uses every helper
pub use arm_testkit::{json, serial, wait_rows, wait_text};

/// `target/debug` (or wherever cargo put this package's binaries); builds estimator,
/// controller, launcher and robot emulator if they are not there (`scripts/test.sh` builds
/// them up front).
pub fn bin_dir() -> PathBuf {
    arm_testkit::bin_dir(
        env!("CARGO_BIN_EXE_arm-driver-udp"),
        &[
            "arm-estimator",
            "arm-controller",
            "arm-launch",
            "arm-robot-emu",
        ],
    )
}

/// A fresh directory for one test.
pub fn tmp(name: &str) -> arm_testkit::TmpDir {
    arm_testkit::tmp("arm-driver-udp", name)
}

/// The iceoryx2 domain of one test: its own, fixed (as the launcher's system tests do), so
/// a crashed run's leftovers are cleaned by the next run and no per-run files accumulate.
pub fn domain(name: &str) -> String {
    format!("udp_{name}")
}

/// The paper scenario with `replace` applied, written to `dir/scenario.toml`.
pub fn scenario(dir: &Path, replace: &[(&str, &str)]) -> PathBuf {
    arm_testkit::paper_scenario(dir, replace)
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
        let mut status = None;
        arm_testkit::wait_until(
            limit,
            || {
                status = self.child.try_wait().unwrap();
                status.is_some()
            },
            || format!("{} did not exit", self.name),
        );
        status.unwrap()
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
    let mut child = Command::new(bin_dir().join("arm-robot-emu"))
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

/// `dir/name` as text ("" if missing).
pub fn read(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(name)).unwrap_or_default()
}
