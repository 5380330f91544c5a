//! `arm-check-driver --driver udp`: the UDP bridge `arm-driver-udp` against the robot
//! emulator `arm-robot-emu` passes every behavioural clause of the contract, and the timing
//! clauses are measured and reported.
//!
//! The bridge ticks on its hardware's clock, and the "hardware" here is the emulator, an
//! ordinary process on a VM whose host pauses a vCPU for milliseconds now and then. Its rate and
//! jitter are the host's as much as the bridge's, so the check runs with `--timing report`
//! (see `check_sim.rs`), and the emulator runs SCHED_FIFO (`--robot-arg=--rt-priority`) as a
//! robot controller's clock would. A robot that stops streaming is a driver fault for the
//! bridge after `--robot-timeout-ms` (default 20 ms); a host pause of the emulator is not
//! what this test is about, so the bridge gets 1 s.

mod common;

use common::{bin_dir, check, serial, tmp};

#[test]
fn udp_driver_against_the_robot_emulator_passes_every_behavioural_clause() {
    for b in ["arm-driver-udp", "arm-robot-emu"] {
        assert!(
            bin_dir().join(b).is_file(),
            "{b} not built: run `cargo build --workspace --bins` first (scripts/test.sh does)"
        );
    }
    let _serial = serial();
    let dir = tmp("udp-all");
    let c = check(
        &dir,
        &[
            "--driver",
            "udp",
            "--robot-arg=--rt-priority",
            "--robot-arg=30",
            "--driver-arg=--robot-timeout-ms",
            "--driver-arg=1000",
            "--timing",
            "report",
        ],
    );
    assert_eq!(c.clauses().len(), 16, "{}", c.text());
    c.assert_behaviour_passed();
    c.assert_timing_reported(&["rate_and_jitter", "rate_without_commands"]);
    assert_eq!(c.code(), Some(0), "{}", c.text());
    eprintln!("{}", c.text());
}
