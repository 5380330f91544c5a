//! `arm-check-driver --driver udp`: the UDP bridge `arm-driver-udp` against the robot
//! emulator `arm-robot-emu` passes every clause of the contract, the rate clauses included.
//!
//! The bridge ticks on its hardware's clock, and the "hardware" here is the emulator: it runs
//! SCHED_FIFO (`--robot-arg=--rt-priority`) as a robot controller's clock would, so that its
//! ticks are not as late as the busy host wakes an ordinary process. The bridge itself runs
//! with ordinary scheduling, as the checker starts any driver.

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
    let c = check(
        &dir,
        &[
            "--driver",
            "udp",
            "--robot-arg=--rt-priority",
            "--robot-arg=30",
        ],
    );
    let failed: Vec<String> = c
        .clauses()
        .into_iter()
        .filter(|(_, pass)| !pass)
        .map(|(n, _)| n)
        .collect();
    assert!(failed.is_empty(), "failed: {failed:?}\n{}", c.text());
    assert_eq!(c.clauses().len(), 16, "{}", c.text());
    eprintln!("{}", c.text());
    let _ = std::fs::remove_dir_all(&dir);
}
