//! `arm-check-driver --driver udp`: the UDP bridge `arm-driver-udp` against the robot
//! emulator `arm-robot-emu` passes every clause of the contract, the rate clauses included.
//!
//! The bridge ticks on its hardware's clock, and the "hardware" here is the emulator: it runs
//! SCHED_FIFO (`--robot-arg=--rt-priority`) as a robot controller's clock would, so that its
//! ticks are not as late as the busy host wakes an ordinary process. The bridge itself runs
//! with ordinary scheduling, as the checker starts any driver.
//!
//! The host still preempts whole vCPUs now and then (gaps of up to 37 ms seen by the
//! benchmark's jitter meter). A FIFO emulator stalled that long stops streaming: the bridge
//! then rightly faults ("no sensor reading within 20ms"). The emulator counts such stalls
//! itself (`overruns`: a tick more than a period late). Only when a failing run shows one is
//! the check run once more, and the second run must pass every clause.

mod common;

use common::{bin_dir, check, serial, tmp};

#[test]
fn udp_driver_against_the_robot_emulator_passes_every_clause() {
    for b in ["arm-driver-udp", "arm-robot-emu"] {
        assert!(
            bin_dir().join(b).is_file(),
            "{b} not built: run `cargo build --workspace --bins` first (scripts/test.sh does)"
        );
    }
    let _serial = serial();
    let dir = tmp("udp-all");
    let run = || {
        let c = check(
            &dir,
            &[
                "--driver",
                "udp",
                "--robot-arg=--rt-priority",
                "--robot-arg=30",
            ],
        );
        let failed = c.failed();
        (c, failed)
    };
    let (mut c, mut failed) = run();
    if !failed.is_empty() {
        let stalls = emulator_overruns(&dir.join("work"));
        eprintln!("first run failed {failed:?}; emulator overruns per session: {stalls:?}");
        assert!(
            stalls.iter().any(|(_, n)| *n > 0),
            "failed without a host stall of the emulator: {failed:?}\n{}",
            c.text()
        );
        (c, failed) = run();
    }
    assert!(failed.is_empty(), "failed: {failed:?}\n{}", c.text());
    assert_eq!(c.clauses().len(), 16, "{}", c.text());
    eprintln!("{}", c.text());
    let _ = std::fs::remove_dir_all(&dir);
}

/// `(session, overruns)` from each session's `robot-emu.log` (the emulator's final JSON line).
fn emulator_overruns(work: &std::path::Path) -> Vec<(String, u64)> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(work).into_iter().flatten().flatten() {
        let Ok(text) = std::fs::read_to_string(e.path().join("robot-emu.log")) else {
            continue;
        };
        let n = text
            .lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .find_map(|j| j["overruns"].as_u64())
            .unwrap_or(0);
        v.push((e.file_name().to_string_lossy().into_owned(), n));
    }
    v.sort();
    v
}
