#![allow(clippy::unwrap_used)]
//! Sensor faults and invalid state with the real processes over real iceoryx2, in lockstep
//! (what happens is decided by cycles, not by time): a reading that cannot be the arm's is a
//! `sensor_invalid` safe stop at its cycle, an invalid estimate gives a flagged command that
//! the driver does not apply, and either makes the run not completed, in `summary.json`, the
//! table and the launcher's exit code.

mod common;

use std::collections::HashMap;
use std::path::Path;
use std::process::Output;
use std::time::Duration;

use arm_report::summary::{read_summary, InvalidInputs};
use arm_schema::{Fault, Role, StopReason};
use common::{
    bin_dir, csv_rows, driver_summary, lockstep_launcher, scenario_with, serial, stage_summary,
    start_stack, tmp,
};

type Row = HashMap<String, f64>;

/// `DriverRow` flags in driver.csv.
const SAFE: u32 = 1 << 1;
const REJECTED: u32 = 1 << 2;

fn flags(r: &Row) -> u32 {
    r["flags"] as u32
}

fn text(o: &Output) -> String {
    format!(
        "status {}\nstdout: {}\nstderr: {}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Runs estimator, controller and driver (with their extra arguments) in lockstep to the end
/// of the scenario; every process exits 0.
fn run_lockstep(cfg: &Path, domain: &str, dir: &Path, est: &[&str], driver: &[&str]) {
    let (mut e, mut c, mut p) = start_stack(cfg, domain, dir, "lockstep", est, &[], driver);
    p.wait_ok(Duration::from_secs(60));
    e.wait_ok(Duration::from_secs(20));
    c.wait_ok(Duration::from_secs(20));
}

/// The paper scenario with the constant link disturbance of 10 N m raised to 1e300: the
/// simulated arm's state is NaN from cycle 1. Through `arm-launch`, as a user runs it.
#[test]
fn a_nan_reading_is_a_sensor_fault_and_the_run_is_not_completed() {
    let _s = serial();
    let d = tmp("sensor-nan-launch");
    let cfg = scenario_with(
        &d,
        1.0,
        &[(
            "{ kind = \"constant\", value = 10.0 }",
            "{ kind = \"constant\", value = 1e300 }",
        )],
    );
    assert!(std::fs::read_to_string(&cfg).unwrap().contains("1e300"));
    let out = d.join("out");
    let o = lockstep_launcher(&bin_dir(), &cfg, &out, "sys_sensor_nan")
        .output()
        .unwrap();
    let all = text(&o);
    assert_eq!(o.status.code(), Some(3), "{all}");
    let s = read_summary(&out.join("ndo_on").join("summary.json")).unwrap();
    assert!(!s.completed, "{s:#?}");
    let stop = s.safe_stop.clone().unwrap_or_else(|| panic!("{s:#?}"));
    assert_eq!(stop.fault, Fault::SensorInvalid, "{stop:?}");
    assert_eq!(stop.cycle, 1, "{stop:?}");
    assert!(
        stop.detail.contains("cycle 1") && stop.detail.contains("NaN"),
        "which value, at which cycle: {stop:?}"
    );
    assert!(stop.detail.contains("position 1"), "which joint: {stop:?}");
    // Every NaN reading after it is counted, and the stages flagged every answer to them.
    let inv = s.invalid_inputs.unwrap_or_else(|| panic!("{s:#?}"));
    assert_eq!(inv.sensor_readings, 999, "{inv:?}");
    assert_eq!(inv.estimator, 999, "{inv:?}");
    assert_eq!(inv.controller, 999, "{inv:?}");
    assert_eq!(inv.flagged_commands, 999, "{inv:?}");
    assert!(
        s.warnings.iter().any(|w| w.starts_with("invalid inputs:")),
        "{:?}",
        s.warnings
    );
    // The printed table says it too.
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("sensor_invalid at cycle 1"), "{all}");
    assert!(stdout.contains("999 / 999 / 999 / 999"), "{all}");
    // The arm was at its safe torque from the faulty reading on.
    let rows = csv_rows(&out.join("ndo_on").join("driver.csv"));
    assert_eq!(rows.len(), 1000);
    assert_eq!(flags(&rows[0]) & SAFE, 0);
    assert!(rows[1..]
        .iter()
        .all(|r| flags(r) & SAFE == SAFE && r["u1"] == 0.0 && r["u2"] == 0.0));
}

/// One corrupted reading of the simulated arm (`--inject-sensor-for-test`) at cycle 300.
fn corrupted_reading(kind: &str, domain: &str) -> (arm_schema::SafeStop, Vec<Row>) {
    let _s = serial();
    let d = tmp(&format!("sensor-{kind}"));
    let cfg = scenario_with(&d, 1.0, &[]);
    let inject = format!("{kind}@300");
    run_lockstep(
        &cfg,
        domain,
        &d,
        &[],
        &["--inject-sensor-for-test", &inject],
    );
    let s = driver_summary(&d);
    assert_eq!(s.stop_reason, StopReason::Completed, "{s:#?}");
    assert_eq!(s.invalid_readings, 1, "{s:#?}");
    let stop = s.safe_stop.clone().unwrap_or_else(|| panic!("{s:#?}"));
    assert_eq!(stop.fault, Fault::SensorInvalid, "{s:#?}");
    assert_eq!(stop.cycle, 300, "{stop:?}");
    assert!(stop.detail.contains("cycle 300"), "{stop:?}");
    let rows = csv_rows(&d.join("driver.csv"));
    assert_eq!(rows.len(), 1000);
    assert!(rows[..300].iter().all(|r| flags(r) & SAFE == 0));
    assert!(rows[300..]
        .iter()
        .all(|r| flags(r) & SAFE == SAFE && r["u1"] == 0.0));
    (stop, rows)
}

#[test]
fn a_nan_in_one_reading_is_a_sensor_fault_at_its_cycle() {
    let (stop, rows) = corrupted_reading("nan", "sys_sensor_nan1");
    assert!(
        stop.detail.contains("link position 1 is NaN"),
        "{}",
        stop.detail
    );
    assert!(rows[300]["qL1"].is_nan(), "driver.csv shows the reading");
}

#[test]
fn a_jump_in_one_reading_is_a_sensor_fault_at_its_cycle() {
    let (stop, rows) = corrupted_reading("jump", "sys_sensor_jump");
    assert!(
        stop.detail.contains("link position 1 jumped") && stop.detail.contains("since cycle 299"),
        "{}",
        stop.detail
    );
    assert!((rows[300]["qL1"] - rows[299]["qL1"]).abs() > 0.9);
}

#[test]
fn an_infinite_velocity_is_a_sensor_fault_at_its_cycle() {
    let (stop, _) = corrupted_reading("inf", "sys_sensor_inf");
    assert!(
        stop.detail.contains("motor velocity 1 is inf"),
        "{}",
        stop.detail
    );
}

/// The estimator's input corrupted (`--inject-invalid-for-test`) at cycles `cycles`: its
/// estimates there are flagged, the controller answers them with flagged commands, and the
/// driver applies none of them.
fn invalid_estimates(cycles: std::ops::Range<u64>, domain: &str, name: &str) -> Vec<Row> {
    let d = tmp(name);
    let cfg = scenario_with(&d, 1.0, &[]);
    let inject: Vec<String> = cycles.clone().map(|k| format!("nan@{k}")).collect();
    let inject = inject.join(",");
    run_lockstep(
        &cfg,
        domain,
        &d,
        &["--inject-invalid-for-test", &inject],
        &[],
    );
    let rows = csv_rows(&d.join("driver.csv"));
    let est = stage_summary(&d, Role::Estimator);
    let ctl = stage_summary(&d, Role::Controller);
    let s = driver_summary(&d);
    let flagged = s.flagged_commands;
    assert_eq!(est.invalid_inputs, cycles.end - cycles.start, "{est:#?}");
    assert_eq!(ctl.invalid_inputs, est.invalid_inputs, "{ctl:#?}");
    assert!(flagged > 0 && flagged <= ctl.invalid_inputs, "{s:#?}");
    assert_eq!(s.invalid_readings, 0, "the sensor was fine: {s:#?}");
    for r in &rows[cycles.start as usize..(cycles.start + flagged) as usize] {
        // Not applied: the previous command's torque held, flagged rejected.
        assert!(r["cmd_seq"] != r["seq"], "{r:?}");
        assert_eq!(flags(r) & REJECTED, REJECTED, "{r:?}");
        assert!(r["u1"].is_finite() && r["u2"].is_finite(), "{r:?}");
    }
    let ctl_rows = csv_rows(&d.join("controller.csv"));
    let k = cycles.start as usize;
    assert!(
        ctl_rows[k]["u1"].is_nan(),
        "no torque in it: {:?}",
        ctl_rows[k]
    );
    rows
}

#[test]
fn an_invalid_estimate_gives_a_flagged_command_the_driver_does_not_apply() {
    let _s = serial();
    let rows = invalid_estimates(400..401, "sys_sensor_est1", "sensor-est1");
    let (before, at, after) = (&rows[399], &rows[400], &rows[401]);
    assert_eq!(before["cmd_seq"], 399.0);
    assert_eq!(at["cmd_seq"], 399.0, "command 400 not applied: {at:?}");
    assert_eq!((at["u1"], at["u2"]), (before["u1"], before["u2"]), "held");
    assert_eq!(after["cmd_seq"], 401.0, "the next good one is: {after:?}");
    assert!(rows.iter().all(|r| flags(r) & SAFE == 0), "one is no fault");
}

#[test]
fn a_run_of_flagged_commands_trips_the_watchdog() {
    let _s = serial();
    let rows = invalid_estimates(400..460, "sys_sensor_estn", "sensor-est-run");
    let first_safe = rows.iter().position(|r| flags(r) & SAFE == SAFE);
    let k = first_safe.unwrap_or_else(|| panic!("never safe"));
    assert!(k > 400 && k < 460, "tripped while they came: {k}");
    assert!(rows[400..k].iter().all(|r| r["cmd_seq"] == 399.0));
}

/// The same through the launcher: a run with one flagged command and no safe stop is still
/// not completed, and exits non-zero. The launcher's estimator is the real one, started by a
/// script that adds the test hook.
#[test]
fn invalid_inputs_without_a_safe_stop_make_the_run_not_completed() {
    use std::os::unix::fs::PermissionsExt;
    let _s = serial();
    let d = tmp("sensor-est-launch");
    let cfg = scenario_with(&d, 1.0, &[]);
    let bins = d.join("bin");
    std::fs::create_dir(&bins).unwrap();
    for e in std::fs::read_dir(bin_dir()).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_file() && e.file_name() != "arm-estimator" {
            std::os::unix::fs::symlink(e.path(), bins.join(e.file_name())).unwrap();
        }
    }
    let script = bins.join("arm-estimator");
    let real = bin_dir().join("arm-estimator");
    std::fs::write(
        &script,
        format!(
            "#!/bin/sh\nexec {} \"$@\" --inject-invalid-for-test nan@200\n",
            real.display()
        ),
    )
    .unwrap();
    std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).unwrap();
    let out = d.join("out");
    let o = lockstep_launcher(&bins, &cfg, &out, "sys_sensor_estl")
        .output()
        .unwrap();
    let all = text(&o);
    assert_eq!(o.status.code(), Some(3), "{all}");
    let s = read_summary(&out.join("ndo_on").join("summary.json")).unwrap();
    assert!(s.safe_stop.is_none(), "{s:#?}");
    assert!(!s.completed, "{s:#?}");
    assert_eq!(
        s.invalid_inputs,
        Some(InvalidInputs {
            sensor_readings: 0,
            estimator: 1,
            controller: 1,
            flagged_commands: 1,
            other_stages: 0,
        })
    );
}
