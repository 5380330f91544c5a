#![allow(clippy::unwrap_used)]
//! Faults with the real processes over real iceoryx2: every failure ends in a defined safe
//! state, is counted and logged, and leaves nothing behind that breaks the next start.

mod common;

use std::collections::HashMap;
use std::path::Path;
use std::time::Duration;

use arm_schema::{Fault, Role, SafeStop, StopReason};
use common::{
    csv_rows, driver_summary, scenario_with, serial, stage_summary, start_stack, tmp, wait_log,
    wait_rows, Proc,
};
use nix::sys::signal::Signal;

type Row = HashMap<String, f64>;

/// Rows of driver.csv are complete: one per cycle, in order, none lost before the fault.
fn assert_driver_log_complete(dir: &Path, cycles: u64) -> Vec<Row> {
    let rows = csv_rows(&dir.join("driver.csv"));
    assert_eq!(rows.len() as u64, cycles, "driver.csv rows vs cycles");
    for (k, r) in rows.iter().enumerate() {
        assert_eq!(r["seq"], k as f64, "driver.csv row {k} out of order");
    }
    rows
}

/// The bits of a driver.csv row's `flags` column.
fn flags(r: &Row) -> u32 {
    r["flags"] as u32
}

/// The paper scenario's `safety.command_timeout_periods`: the watchdog's count.
const TIMEOUT_PERIODS: u64 = 20;

/// How a peer is taken out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Takeout {
    /// `kill -9`: the process is gone; iceoryx2 finds its node dead.
    Kill,
    /// `SIGSTOP`: the process is alive but hung.
    Stop,
}

/// Takes `victim` out mid-run and checks that the driver is in its safe state after exactly
/// the watchdog's count of ticks, names the fault, and loses no row. Judged by tick counts
/// and order only: the simulated arm counts its own ticks, so a host that pauses the test
/// does not change any of it. The run is long enough never to end by itself first (the
/// kill lands after the loop demonstrably ran, however late); the test stops the driver
/// with SIGINT once its log and rows show the safe state.
fn peer_fault_drives_the_driver_safe(victim: Role, how: Takeout, fault: Fault, domain: &str) {
    let _s = serial();
    let d = tmp(&format!("{how:?}-{}", victim.as_str()));
    let cfg = scenario_with(&d, 20.0, &[]);
    assert!(
        std::fs::read_to_string(&cfg)
            .unwrap()
            .contains(&format!("command_timeout_periods = {TIMEOUT_PERIODS}")),
        "the test assumes the paper scenario's watchdog"
    );
    let (mut est, mut ctl, mut driver) = start_stack(
        &cfg,
        domain,
        &d,
        "realtime",
        &[],
        &[],
        &["--cycles", "600000"],
    );
    wait_rows(&d.join("driver.csv"), 800, Duration::from_secs(20));
    let v = if victim == Role::Controller {
        &mut ctl
    } else {
        &mut est
    };
    match how {
        Takeout::Kill => v.kill9(),
        Takeout::Stop => v.signal(Signal::SIGSTOP),
    }
    wait_log(&driver, "→ safe state", Duration::from_secs(60));
    // Rows of the safe state after the log line (the CSV thread lags the loop).
    let seen = csv_rows(&d.join("driver.csv")).len();
    wait_rows(&d.join("driver.csv"), seen + 200, Duration::from_secs(60));
    assert!(driver.running(), "the driver ran out of cycles first");
    driver.signal(Signal::SIGINT);
    let st = driver.wait(Duration::from_secs(30));
    if how == Takeout::Stop {
        v.signal(Signal::SIGCONT);
    }
    assert!(st.success(), "driver: {st:?}\n{}", driver.log_text());
    let s = driver_summary(&d);
    let stop = s
        .safe_stop
        .clone()
        .unwrap_or_else(|| panic!("no safe stop: {s:#?}"));
    assert_eq!(stop.fault, fault, "{s:#?}");
    eprintln!(
        "{victim:?} {how:?}: safe at cycle {}, last good {}, {} µs after it ({} µs of it the \
         host's)",
        stop.cycle,
        stop.last_good_cycle,
        stop.time_to_safe_ns / 1000,
        stop.host_stall_ns / 1000,
    );
    assert_safe_after_the_watchdogs_count(&stop);
    match how {
        Takeout::Kill => assert!(
            stop.detail.contains("dead") || stop.detail.contains("left"),
            "{stop:?}"
        ),
        Takeout::Stop => assert!(stop.detail.contains("is stopped"), "{stop:?}"),
    }
    assert!(
        driver.log_text().contains("→ safe state"),
        "the run log says what happened"
    );
    assert_eq!(s.safe_events.len(), 1, "{s:#?}");
    assert_eq!(s.stop_reason, StopReason::Signal, "{s:#?}");
    assert_rows_held_then_safe(&assert_driver_log_complete(&d, s.cycles), &stop);
    // The survivors stop by themselves (the driver's final sample or a dead peer).
    for p in [&mut est, &mut ctl] {
        if p.running() {
            p.wait(Duration::from_secs(10));
        }
    }
    if how == Takeout::Kill {
        let earlier = format!("{}{}{}", driver.log_text(), est.log_text(), ctl.log_text());
        next_start_runs_and_logs_the_cleanup(&cfg, domain, &d, &earlier);
    }
}

/// The loop ran before the fault, and the safe state came after exactly the watchdog's
/// count: the ticks after the last good command held its torque (deadline misses, one
/// fewer than the count), and the tick that completed the count was already safe.
fn assert_safe_after_the_watchdogs_count(stop: &SafeStop) {
    assert!(
        stop.last_good_cycle >= 700,
        "the loop ran before the fault: {stop:?}"
    );
    assert_eq!(stop.stale_ticks, TIMEOUT_PERIODS, "{stop:?}");
    assert_eq!(
        stop.cycle - stop.last_good_cycle,
        TIMEOUT_PERIODS,
        "{stop:?}"
    );
}

/// Before the fault every command was applied or missed (no safe state), then the held
/// torque, then zero torque to the end.
fn assert_rows_held_then_safe(rows: &[Row], stop: &SafeStop) {
    let (cycle, last_good) = (stop.cycle as usize, stop.last_good_cycle as usize);
    for r in &rows[..=last_good] {
        assert_eq!(flags(r) & 2, 0, "safe flag before the fault");
        assert!(r["cmd_seq"] == r["seq"] || flags(r) & 1 == 1);
    }
    let held = rows[last_good]["u1"];
    for r in &rows[last_good + 1..cycle] {
        assert_eq!(flags(r) & 3, 1, "a held tick is a miss, not safe: {r:?}");
        assert_eq!((r["cmd_seq"], r["u1"]), (last_good as f64, held));
    }
    for r in &rows[cycle..] {
        assert_eq!(flags(r) & 2, 2, "not safe after the fault");
        assert_eq!((r["u1"], r["u2"], r["cmd_seq"]), (0.0, 0.0, -1.0));
    }
}

/// The dead process's node is cleaned up at the next start (or already was, by the driver
/// that found it dead: `earlier` are the first run's logs), and the log says so.
fn next_start_runs_and_logs_the_cleanup(cfg: &Path, domain: &str, d: &Path, earlier: &str) {
    let d2 = d.join("next");
    std::fs::create_dir_all(&d2).unwrap();
    let (e, c, mut p2) = start_stack(cfg, domain, &d2, "lockstep", &[], &[], &["--cycles", "200"]);
    p2.wait_ok(Duration::from_secs(30));
    let logs = format!("{earlier}{}{}{}", e.log_text(), c.log_text(), p2.log_text());
    assert!(
        logs.contains("removed stale"),
        "no stale-cleanup line:\n{logs}"
    );
}

#[test]
fn controller_sigkill_drives_the_driver_to_zero_torque_within_the_timeout() {
    peer_fault_drives_the_driver_safe(
        Role::Controller,
        Takeout::Kill,
        Fault::ControllerLost,
        "flt_killctl",
    );
}

#[test]
fn estimator_sigkill_drives_the_driver_to_zero_torque_within_the_timeout() {
    peer_fault_drives_the_driver_safe(
        Role::Estimator,
        Takeout::Kill,
        Fault::EstimatorLost,
        "flt_killest",
    );
}

#[test]
fn controller_sigstop_drives_the_driver_to_zero_torque_within_the_timeout() {
    peer_fault_drives_the_driver_safe(
        Role::Controller,
        Takeout::Stop,
        Fault::ControllerStopped,
        "flt_stopctl",
    );
}

#[test]
fn estimator_sigstop_drives_the_driver_to_zero_torque_within_the_timeout() {
    peer_fault_drives_the_driver_safe(
        Role::Estimator,
        Takeout::Stop,
        Fault::EstimatorStopped,
        "flt_stopest",
    );
}

/// Runs the stack in lockstep to the end of the scenario `cfg` (in `dir`, on `domain`, the
/// controller with `ctl_extra`) and returns the driver's log text.
fn run_lockstep_to_the_end(cfg: &Path, domain: &str, dir: &Path, ctl_extra: &[&str]) -> String {
    let (mut e, mut c, mut p) = start_stack(cfg, domain, dir, "lockstep", &[], ctl_extra, &[]);
    p.wait_ok(Duration::from_secs(30));
    e.wait(Duration::from_secs(10));
    c.wait(Duration::from_secs(10));
    p.log_text()
}

#[test]
fn invalid_torques_are_never_applied_rejected_or_clamped_per_config() {
    let _s = serial();
    for (policy, expect_rejected, expect_clamped) in [("reject", 3, 0), ("clamp", 2, 1)] {
        let d = tmp(&format!("invalid-{policy}"));
        let cfg = scenario_with(
            &d,
            1.0,
            &[(
                "over_limit = \"reject\"",
                &format!("over_limit = \"{policy}\""),
            )],
        );
        let inject = ["--inject-invalid-for-test", "nan@100,inf@200,big@300"];
        let log = run_lockstep_to_the_end(&cfg, &format!("flt_inv_{policy}"), &d, &inject);
        let s = driver_summary(&d);
        assert_eq!(s.rejected_commands, expect_rejected, "{s:#?}");
        assert_eq!(s.clamped_commands, expect_clamped, "{s:#?}");
        assert!(s.safe_stop.is_none());
        let rows = assert_driver_log_complete(&d, 1000);
        assert!(rows
            .iter()
            .all(|r| r["u1"].is_finite() && r["u1"].abs() <= 2000.0));
        for k in [100usize, 200] {
            // Rejected: the previous command's torque is held, flagged, not applied.
            assert_eq!(flags(&rows[k]) & 4, 4, "row {k}");
            assert_eq!(rows[k]["cmd_seq"], (k - 1) as f64, "row {k}");
            assert_eq!(rows[k]["u1"], rows[k - 1]["u1"], "row {k}");
        }
        let big = &rows[300];
        assert_eq!(flags(big) & 4, 4);
        if policy == "reject" {
            assert_eq!(big["cmd_seq"], 299.0);
        } else {
            assert_eq!((big["cmd_seq"], big["u1"]), (300.0, 2000.0));
        }
        assert!(log.contains("torque command rejected"));
    }
}

/// After the last re-arm (flag 16) of `rows` the commands are applied again, and the arm is
/// back under control.
fn assert_under_control_after_the_last_rearm(rows: &[Row]) {
    let rearm_row = rows
        .iter()
        .rposition(|r| flags(r) & 16 == 16)
        .expect("a re-arm row");
    assert!(
        rearm_row + 100 < rows.len(),
        "re-armed only at row {rearm_row}"
    );
    assert!(rows[rearm_row..].iter().skip(5).all(|r| flags(r) & 2 == 0));
    let applied = rows[rearm_row..]
        .iter()
        .filter(|r| r["cmd_seq"] == r["seq"])
        .count();
    assert!(applied as f64 > 0.95 * (rows.len() - rearm_row) as f64);
    let last = rows.last().unwrap();
    assert!(
        last["qL1"].abs() < 1.0 && last["qL2"].abs() < 1.5,
        "{last:?}"
    );
}

/// A controller in its own log folder `dir/sub`, on core 0 at SCHED_FIFO 20, with `extra`.
fn start_controller(cfg: &Path, domain: &str, dir: &Path, sub: &str, extra: &[&str]) -> Proc {
    let d = dir.join(sub);
    std::fs::create_dir_all(&d).unwrap();
    let args = [extra, &["--rt-priority", "20", "--cpu", "0"]].concat();
    Proc::start("arm-controller", cfg, domain, &d, &args)
}

#[test]
fn a_restarted_controller_rejoins_the_running_driver_after_an_explicit_rearm() {
    let _s = serial();
    let d = tmp("rearm");
    let cfg = scenario_with(&d, 120.0, &[]);
    let domain = "flt_rearm";
    // Sequenced by what the processes log and count, not by sleeps: the driver runs until
    // it is told to stop.
    let (_est, mut ctl, mut driver) = start_stack(&cfg, domain, &d, "realtime", &[], &[], &[]);
    wait_rows(&d.join("driver.csv"), 1000, Duration::from_secs(20));
    ctl.kill9();
    wait_log(&driver, "→ safe state", Duration::from_secs(20));
    // Without --rearm a new controller is ignored: the driver stays safe.
    let mut plain = start_controller(&cfg, domain, &d, "plain", &[]);
    wait_log(&plain, "waiting for estimates", Duration::from_secs(20));
    wait_rows(
        &d.join("plain/controller.csv"),
        200,
        Duration::from_secs(20),
    );
    plain.kill9();
    let mut again = start_controller(&cfg, domain, &d, "rejoin", &["--rearm"]);
    wait_log(&driver, "re-armed", Duration::from_secs(30));
    wait_rows(
        &d.join("rejoin/controller.csv"),
        3000,
        Duration::from_secs(60),
    );
    driver.signal(Signal::SIGINT);
    driver.wait_ok(Duration::from_secs(30));
    again.wait(Duration::from_secs(10));
    let s = driver_summary(&d);
    assert_eq!(s.stop_reason, StopReason::Signal, "{s:#?}");
    // The plain controller's 200 commands answered samples of the safe state.
    assert!(s.ignored_in_safe_state > 50, "{s:#?}");
    let events = &s.safe_events;
    assert!(
        !events.is_empty() && events[0].fault == Fault::ControllerLost,
        "{s:#?}"
    );
    // One re-arm ends the kill's safe state. A rejoined controller that then stalls for a
    // whole watchdog count (its start-up page faults on a loaded machine) trips it again,
    // rightly; `--rearm` re-arms each time. So: every episode after the first is a stale
    // command, each but possibly the last was re-armed, and there are few.
    let n_events = events.len() as u64;
    assert!(
        s.rearms >= 1 && s.rearms <= n_events && n_events <= 10,
        "{s:#?}"
    );
    assert!(
        events[1..]
            .iter()
            .all(|e| matches!(e.fault, Fault::StaleCommand | Fault::ControllerLost)),
        "{s:#?}"
    );
    assert_under_control_after_the_last_rearm(&assert_driver_log_complete(&d, s.cycles));
    assert!(again.log_text().contains("requesting a re-arm"));
    assert!(driver.log_text().contains("re-armed"));
    let cleanup = format!("{}{}", driver.log_text(), again.log_text());
    assert!(
        cleanup.contains("removed stale"),
        "the dead controller's node was cleaned up"
    );
}

#[test]
fn a_killed_driver_is_detected_by_estimator_and_controller_which_stop_or_wait() {
    let _s = serial();
    let d = tmp("driverloss");
    let cfg = scenario_with(&d, 20.0, &[]);
    // Default: stop, saying why.
    let (mut est, mut ctl, mut driver) =
        start_stack(&cfg, "flt_drvloss", &d, "realtime", &[], &[], &[]);
    wait_rows(&d.join("driver.csv"), 300, Duration::from_secs(20));
    driver.kill9();
    est.wait_ok(Duration::from_secs(10));
    ctl.wait_ok(Duration::from_secs(10));
    let e = stage_summary(&d, Role::Estimator);
    assert_eq!(e.stop_reason, StopReason::DriverLost, "{e:#?}");
    // iceoryx2's node registry says the driver's node is dead (or already cleaned up).
    assert!(
        e.stop_detail.contains("died") || e.stop_detail.contains("gone"),
        "{e:#?}"
    );
    assert!(est.log_text().contains("stopping (--on-driver-loss stop)"));
    // The controller stops too: the driver lost, or the estimator gone before it saw that.
    let c = stage_summary(&d, Role::Controller);
    assert!(
        matches!(
            c.stop_reason,
            StopReason::DriverLost | StopReason::UpstreamFinished
        ),
        "{c:#?}"
    );
    assert!(!c.stop_detail.is_empty(), "{c:#?}");

    // --on-driver-loss wait: they keep waiting, and a new driver is served from scratch.
    let d2 = d.join("wait");
    std::fs::create_dir_all(&d2).unwrap();
    let wait = ["--on-driver-loss", "wait"];
    let (mut est, mut ctl, mut driver) = start_stack(
        &cfg,
        "flt_drvwait",
        &d2,
        "realtime",
        &wait,
        &wait,
        &["--cycles", "100000"],
    );
    wait_rows(&d2.join("driver.csv"), 300, Duration::from_secs(20));
    driver.kill9();
    // That they keep waiting has no event to wait for: look after 2 s.
    std::thread::sleep(Duration::from_millis(2000));
    assert!(est.running() && ctl.running(), "they should wait");
    assert!(
        est.log_text().contains("waiting for a driver"),
        "{}",
        est.log_text()
    );
    let d3 = d2.join("second");
    std::fs::create_dir_all(&d3).unwrap();
    let mut plant2 = Proc::start(
        "arm-driver-sim",
        &cfg,
        "flt_drvwait",
        &d3,
        &["--cycles", "1500", "--cpu", "0", "--rt-priority", "20"],
    );
    plant2.wait_ok(Duration::from_secs(30));
    assert!(
        plant2.log_text().contains("removed stale"),
        "the dead driver's node was cleaned up"
    );
    assert!(est.log_text().contains("estimator reset"));
    let s = driver_summary(&d3);
    assert!(s.safe_stop.is_none(), "{s:#?}");
    let rows = csv_rows(&d3.join("driver.csv"));
    let last = rows.last().unwrap();
    let first = &rows[0];
    assert!(
        last["qL1"].abs() < first["qL1"].abs() - 0.2,
        "the second run is controlled: {first:?} → {last:?}"
    );
    est.signal(Signal::SIGINT);
    ctl.signal(Signal::SIGINT);
    est.wait_ok(Duration::from_secs(10));
    ctl.wait_ok(Duration::from_secs(10));
}

#[test]
fn leaving_the_position_limits_puts_the_driver_in_its_safe_state() {
    let _s = serial();
    let d = tmp("poslimit");
    // Regulate link 1 to 2.0 rad with a limit at 1.8 rad: the limit is crossed mid-run.
    let cfg = scenario_with(
        &d,
        5.0,
        &[
            ("position_limit_rad = [6.3]", "position_limit_rad = [1.8]"),
            (
                "design = \"continuous\"",
                "design = \"continuous\"\nsetpoint_rad = [2.0, 1.5]",
            ),
        ],
    );
    run_lockstep_to_the_end(&cfg, "flt_poslim", &d, &[]);
    let s = driver_summary(&d);
    let stop = s.safe_stop.clone().unwrap_or_else(|| panic!("{s:#?}"));
    assert_eq!(stop.fault, Fault::PositionLimit, "{s:#?}");
    let k = stop.cycle as usize;
    assert!(k > 10, "crossed mid-run, not at start: {stop:?}");
    let rows = assert_driver_log_complete(&d, 5000);
    assert!(
        rows[k]["qL1"] > 1.8 && rows[k - 1]["qL1"] <= 1.8,
        "{:?}",
        rows[k]
    );
    assert!(rows[k..]
        .iter()
        .all(|r| flags(r) & 2 == 2 && r["u1"] == 0.0));
    assert!(stop.detail.contains("link 1"), "{stop:?}");
}
