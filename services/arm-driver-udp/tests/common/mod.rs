//! Helpers of the process tests: binaries, child guards, the emulator's address, scenarios.
#![allow(clippy::unwrap_used, dead_code)]

use std::path::{Path, PathBuf};

#[allow(unused_imports)] // not every test file uses every helper
pub use arm_testkit::{json, serial, wait_rows, wait_text, Kid};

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

/// Spawns `bin_dir()/name` with `args`, stderr into `dir/<log>.err`.
pub fn kid(name: &str, args: &[&str], dir: &Path, log: &str) -> Kid {
    Kid::spawn(&bin_dir().join(name), args, dir, log)
}

/// Starts `arm-robot-emu --bind 127.0.0.1:0 ARGS`, reads its `listening ADDR` line.
pub fn spawn_emulator(args: &[&str], dir: &Path) -> (Kid, std::net::SocketAddr) {
    arm_testkit::spawn_emulator(&bin_dir().join("arm-robot-emu"), args, dir)
}

/// `dir/name` as text ("" if missing).
pub fn read(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(name)).unwrap_or_default()
}
