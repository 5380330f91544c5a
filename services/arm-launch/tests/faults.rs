#![allow(clippy::unwrap_used)]
//! Faults with the real processes over real iceoryx2: every failure ends in a defined safe
//! state, is counted and logged, and leaves nothing behind that breaks the next start.

mod common;

use std::time::Duration;

use common::{csv_rows, json, scenario_with, serial, tmp, wait_log, wait_rows, Proc};

/// Estimator and controller, then the driver (`arm-plant`) with `plant_extra`.
fn start_stack(
    cfg: &std::path::Path,
    domain: &str,
    dir: &std::path::Path,
    mode: &str,
    plant_extra: &[&str],
    ctl_extra: &[&str],
    est_extra: &[&str],
) -> (Proc, Proc, Proc) {
    let rt = if mode == "realtime" { "20" } else { "0" };
    // Same core, as the launcher places them: a host stall then hits all three alike and
    // the driver does not blame the controller for it.
    let common = ["--mode", mode, "--rt-priority", rt, "--cpu", "0"];
    let est = Proc::start(
        "arm-estimator",
        cfg,
        domain,
        dir,
        &[&common[..], est_extra].concat(),
    );
    let ctl = Proc::start(
        "arm-controller",
        cfg,
        domain,
        dir,
        &[&common[..], ctl_extra].concat(),
    );
    let plant = Proc::start(
        "arm-plant",
        cfg,
        domain,
        dir,
        &[&common[..], plant_extra].concat(),
    );
    (est, ctl, plant)
}

/// Rows of plant.csv are complete: one per cycle, in order, none lost before the fault.
fn assert_plant_log_complete(
    dir: &std::path::Path,
    cycles: u64,
) -> Vec<std::collections::HashMap<String, f64>> {
    let rows = csv_rows(&dir.join("plant.csv"));
    assert_eq!(rows.len() as u64, cycles, "plant.csv rows vs cycles");
    for (k, r) in rows.iter().enumerate() {
        assert_eq!(r["seq"], k as f64, "plant.csv row {k} out of order");
    }
    rows
}

/// The paper scenario's `safety.command_timeout_periods`: the watchdog's count.
const TIMEOUT_PERIODS: u64 = 20;

/// How a peer is taken out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fault {
    /// `kill -9`: the process is gone; iceoryx2 finds its node dead.
    Kill,
    /// `SIGSTOP`: the process is alive but hung.
    Stop,
}

/// Takes `victim` out mid-run and checks that the driver is in its safe state after exactly
/// the watchdog's count of ticks, names the fault, and loses no row. Judged by tick counts
/// and order only: the simulated arm counts its own ticks, so a host that pauses the test
/// does not change any of it.
fn peer_fault_drives_the_driver_safe(victim: &str, how: Fault, fault: &str, domain: &str) {
    let _s = serial();
    let d = tmp(&format!("{how:?}-{victim}"));
    let cfg = scenario_with(&d, 20.0, &[]);
    assert!(
        std::fs::read_to_string(&cfg)
            .unwrap()
            .contains(&format!("command_timeout_periods = {TIMEOUT_PERIODS}")),
        "the test assumes the paper scenario's watchdog"
    );
    let (mut est, mut ctl, mut plant) = start_stack(
        &cfg,
        domain,
        &d,
        "realtime",
        &["--cycles", "2500"],
        &[],
        &[],
    );
    wait_rows(&d.join("plant.csv"), 800, Duration::from_secs(20));
    {
        let v = if victim == "controller" {
            &mut ctl
        } else {
            &mut est
        };
        match how {
            Fault::Kill => v.kill9(),
            Fault::Stop => v.signal(nix::sys::signal::Signal::SIGSTOP),
        }
    }
    let st = plant.wait(Duration::from_secs(30));
    if how == Fault::Stop {
        let v = if victim == "controller" { &ctl } else { &est };
        v.signal(nix::sys::signal::Signal::SIGCONT);
    }
    assert!(st.success(), "driver: {st:?}\n{}", plant.log_text());
    let s = json(&d, "plant_summary.json");
    let stop = &s["safe_stop"];
    assert_eq!(stop["fault"], fault, "{s:#}");
    let (cycle, last_good) = (
        stop["cycle"].as_u64().unwrap(),
        stop["last_good_cycle"].as_u64().unwrap(),
    );
    eprintln!(
        "{victim} {how:?}: safe at cycle {cycle}, last good {last_good}, {} µs after it \
         ({} µs of it the host's)",
        stop["time_to_safe_ns"].as_u64().unwrap() / 1000,
        stop["host_stall_ns"].as_u64().unwrap() / 1000,
    );
    assert!(last_good >= 700, "the loop ran before the fault: {stop}");
    // The watchdog's count, exactly: the ticks after the last good command held its torque
    // (deadline misses), and the tick that completed the count was already safe.
    assert_eq!(stop["stale_ticks"], TIMEOUT_PERIODS, "{stop}");
    assert_eq!(cycle - last_good + 1, TIMEOUT_PERIODS, "{stop}");
    let detail = stop["detail"].as_str().unwrap();
    match how {
        Fault::Kill => assert!(detail.contains("dead") || detail.contains("left"), "{stop}"),
        Fault::Stop => assert!(detail.contains("is stopped"), "{stop}"),
    }
    assert!(
        plant.log_text().contains("→ safe state"),
        "the run log says what happened"
    );
    assert_eq!(s["safe_events"].as_array().unwrap().len(), 1, "{s:#}");

    // No row is lost; before the fault every command was applied or missed (no safe state),
    // then the held torque, then zero torque to the end.
    let rows = assert_plant_log_complete(&d, 2500);
    for r in &rows[..=last_good as usize] {
        assert_eq!(r["flags"] as u32 & 2, 0, "safe flag before the fault");
        assert!(r["cmd_seq"] == r["seq"] || r["flags"] as u32 & 1 == 1);
    }
    let held = rows[last_good as usize]["u1"];
    for r in &rows[last_good as usize + 1..cycle as usize] {
        assert_eq!(
            r["flags"] as u32 & 3,
            1,
            "a held tick is a miss, not safe: {r:?}"
        );
        assert_eq!((r["cmd_seq"], r["u1"]), (last_good as f64, held));
    }
    for r in &rows[cycle as usize..] {
        assert_eq!(r["flags"] as u32 & 2, 2, "not safe after the fault");
        assert_eq!((r["u1"], r["u2"], r["cmd_seq"]), (0.0, 0.0, -1.0));
    }
    // The survivors stop by themselves (the driver's final sample or a dead peer).
    for p in [&mut est, &mut ctl] {
        if p.running() {
            p.wait(Duration::from_secs(10));
        }
    }
    if how == Fault::Stop {
        return;
    }
    // The dead process's node is cleaned up at the next start, and the log says so.
    let d2 = d.join("next");
    std::fs::create_dir_all(&d2).unwrap();
    let (_e, _c, mut p2) = start_stack(
        &cfg,
        domain,
        &d2,
        "lockstep",
        &["--cycles", "200"],
        &[],
        &[],
    );
    assert!(
        p2.wait(Duration::from_secs(30)).success(),
        "{}",
        p2.log_text()
    );
    // (the driver already removed the dead peer's node when it found it dead)
    let logs = format!(
        "{}{}{}{}",
        plant.log_text(),
        _e.log_text(),
        _c.log_text(),
        p2.log_text()
    );
    assert!(
        logs.contains("removed stale"),
        "no stale-cleanup line:\n{logs}"
    );
}

#[test]
fn controller_sigkill_drives_the_driver_to_zero_torque_within_the_timeout() {
    peer_fault_drives_the_driver_safe("controller", Fault::Kill, "controller_lost", "flt_killctl");
}

#[test]
fn estimator_sigkill_drives_the_driver_to_zero_torque_within_the_timeout() {
    peer_fault_drives_the_driver_safe("estimator", Fault::Kill, "estimator_lost", "flt_killest");
}

#[test]
fn controller_sigstop_drives_the_driver_to_zero_torque_within_the_timeout() {
    peer_fault_drives_the_driver_safe(
        "controller",
        Fault::Stop,
        "controller_stopped",
        "flt_stopctl",
    );
}

#[test]
fn estimator_sigstop_drives_the_driver_to_zero_torque_within_the_timeout() {
    peer_fault_drives_the_driver_safe("estimator", Fault::Stop, "estimator_stopped", "flt_stopest");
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
        let (mut e, mut c, mut p) = start_stack(
            &cfg,
            &format!("flt_inv_{policy}"),
            &d,
            "lockstep",
            &[],
            &["--inject-invalid-for-test", "nan@100,inf@200,big@300"],
            &[],
        );
        assert!(
            p.wait(Duration::from_secs(30)).success(),
            "{}",
            p.log_text()
        );
        e.wait(Duration::from_secs(10));
        c.wait(Duration::from_secs(10));
        let s = json(&d, "plant_summary.json");
        assert_eq!(s["rejected_commands"], expect_rejected, "{s:#}");
        assert_eq!(s["clamped_commands"], expect_clamped, "{s:#}");
        assert!(s["safe_stop"].is_null());
        let rows = assert_plant_log_complete(&d, 1000);
        assert!(rows
            .iter()
            .all(|r| r["u1"].is_finite() && r["u1"].abs() <= 2000.0));
        for k in [100usize, 200] {
            // Rejected: the previous command's torque is held, flagged, not applied.
            assert_eq!(rows[k]["flags"] as u32 & 4, 4, "row {k}");
            assert_eq!(rows[k]["cmd_seq"], (k - 1) as f64, "row {k}");
            assert_eq!(rows[k]["u1"], rows[k - 1]["u1"], "row {k}");
        }
        let big = &rows[300];
        assert_eq!(big["flags"] as u32 & 4, 4);
        if policy == "reject" {
            assert_eq!(big["cmd_seq"], 299.0);
        } else {
            assert_eq!((big["cmd_seq"], big["u1"]), (300.0, 2000.0));
        }
        assert!(p.log_text().contains("torque command rejected"));
    }
}

#[test]
fn a_restarted_controller_rejoins_the_running_driver_after_an_explicit_rearm() {
    let _s = serial();
    let d = tmp("rearm");
    let cfg = scenario_with(&d, 120.0, &[]);
    let domain = "flt_rearm";
    // Sequenced by what the processes log and count, not by sleeps: the driver runs until
    // it is told to stop.
    let (_est, mut ctl, mut plant) = start_stack(&cfg, domain, &d, "realtime", &[], &[], &[]);
    wait_rows(&d.join("plant.csv"), 1000, Duration::from_secs(20));
    ctl.kill9();
    wait_log(&plant, "→ safe state", Duration::from_secs(20));
    // Without --rearm a new controller is ignored: the driver stays safe.
    let d_plain = d.join("plain");
    std::fs::create_dir_all(&d_plain).unwrap();
    let mut plain = Proc::start(
        "arm-controller",
        &cfg,
        domain,
        &d_plain,
        &["--rt-priority", "20", "--cpu", "0"],
    );
    wait_log(&plain, "waiting for estimates", Duration::from_secs(20));
    wait_rows(
        &d_plain.join("controller.csv"),
        200,
        Duration::from_secs(20),
    );
    plain.kill9();
    let d_new = d.join("rejoin");
    std::fs::create_dir_all(&d_new).unwrap();
    let mut again = Proc::start(
        "arm-controller",
        &cfg,
        domain,
        &d_new,
        &["--rearm", "--rt-priority", "20", "--cpu", "0"],
    );
    wait_log(&plant, "re-armed", Duration::from_secs(30));
    wait_rows(&d_new.join("controller.csv"), 3000, Duration::from_secs(60));
    plant.signal(nix::sys::signal::Signal::SIGINT);
    assert!(
        plant.wait(Duration::from_secs(30)).success(),
        "{}",
        plant.log_text()
    );
    again.wait(Duration::from_secs(10));
    let s = json(&d, "plant_summary.json");
    assert_eq!(s["stop_reason"], "signal", "{s:#}");
    let cycles = s["cycles"].as_u64().unwrap();
    // The plain controller's 200 commands answered samples of the safe state.
    assert!(s["ignored_in_safe_state"].as_u64().unwrap() > 50, "{s:#}");
    let events = s["safe_events"].as_array().unwrap();
    assert!(
        !events.is_empty() && events[0]["fault"] == "controller_lost",
        "{s:#}"
    );
    // One re-arm ends the kill's safe state. A rejoined controller that then stalls for a
    // whole watchdog count (its start-up page faults on a loaded machine) trips it again,
    // rightly; `--rearm` re-arms each time. So: every episode after the first is a stale
    // command, each but possibly the last was re-armed, and there are few.
    let rearms = s["rearms"].as_u64().unwrap();
    let n_events = events.len() as u64;
    assert!(rearms >= 1 && rearms <= n_events && n_events <= 10, "{s:#}");
    assert!(
        events[1..]
            .iter()
            .all(|e| e["fault"] == "stale_command" || e["fault"] == "controller_lost"),
        "{s:#}"
    );
    let rows = assert_plant_log_complete(&d, cycles);
    // After the last re-arm the commands are applied again, and the arm is back under control.
    let rearm_row = rows
        .iter()
        .rposition(|r| r["flags"] as u32 & 16 == 16)
        .expect("a re-arm row");
    assert!(
        rearm_row + 100 < rows.len(),
        "re-armed only at row {rearm_row}"
    );
    assert!(rows[rearm_row..]
        .iter()
        .skip(5)
        .all(|r| r["flags"] as u32 & 2 == 0));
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
    assert!(again.log_text().contains("requesting a re-arm"));
    assert!(plant.log_text().contains("re-armed"));
    let cleanup = format!("{}{}", plant.log_text(), again.log_text());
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
    let (mut est, mut ctl, mut plant) =
        start_stack(&cfg, "flt_drvloss", &d, "realtime", &[], &[], &[]);
    wait_rows(&d.join("plant.csv"), 300, Duration::from_secs(20));
    plant.kill9();
    assert!(
        est.wait(Duration::from_secs(10)).success(),
        "{}",
        est.log_text()
    );
    assert!(
        ctl.wait(Duration::from_secs(10)).success(),
        "{}",
        ctl.log_text()
    );
    let e = json(&d, "estimator_summary.json");
    let reason = e["stop_reason"].as_str().unwrap();
    // iceoryx2's node registry says the driver's node is dead (or already cleaned up).
    assert!(
        reason.contains("died") || reason.contains("gone"),
        "{reason}"
    );
    assert!(est.log_text().contains("stopping (--on-driver-loss stop)"));
    let c = json(&d, "controller_summary.json");
    assert!(!c["stop_reason"].as_str().unwrap().is_empty());

    // --on-driver-loss wait: they keep waiting, and a new driver is served from scratch.
    let d2 = d.join("wait");
    std::fs::create_dir_all(&d2).unwrap();
    let wait = ["--on-driver-loss", "wait"];
    let (mut est, mut ctl, mut plant) = start_stack(
        &cfg,
        "flt_drvwait",
        &d2,
        "realtime",
        &["--cycles", "100000"],
        &wait,
        &wait,
    );
    wait_rows(&d2.join("plant.csv"), 300, Duration::from_secs(20));
    plant.kill9();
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
        "arm-plant",
        &cfg,
        "flt_drvwait",
        &d3,
        &["--cycles", "1500", "--cpu", "0", "--rt-priority", "20"],
    );
    assert!(
        plant2.wait(Duration::from_secs(30)).success(),
        "{}",
        plant2.log_text()
    );
    assert!(
        plant2.log_text().contains("removed stale"),
        "the dead driver's node was cleaned up"
    );
    assert!(est.log_text().contains("estimator reset"));
    let s = json(&d3, "plant_summary.json");
    assert!(s["safe_stop"].is_null(), "{s:#}");
    let rows = csv_rows(&d3.join("plant.csv"));
    let last = rows.last().unwrap();
    let first = &rows[0];
    assert!(
        last["qL1"].abs() < first["qL1"].abs() - 0.2,
        "the second run is controlled: {first:?} → {last:?}"
    );
    est.signal(nix::sys::signal::Signal::SIGINT);
    ctl.signal(nix::sys::signal::Signal::SIGINT);
    assert!(est.wait(Duration::from_secs(10)).success());
    assert!(ctl.wait(Duration::from_secs(10)).success());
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
    let (mut e, mut c, mut p) = start_stack(&cfg, "flt_poslim", &d, "lockstep", &[], &[], &[]);
    assert!(
        p.wait(Duration::from_secs(30)).success(),
        "{}",
        p.log_text()
    );
    e.wait(Duration::from_secs(10));
    c.wait(Duration::from_secs(10));
    let s = json(&d, "plant_summary.json");
    let stop = &s["safe_stop"];
    assert_eq!(stop["fault"], "position_limit", "{s:#}");
    let k = stop["cycle"].as_u64().unwrap() as usize;
    assert!(k > 10, "crossed mid-run, not at start: {stop}");
    let rows = assert_plant_log_complete(&d, 5000);
    assert!(
        rows[k]["qL1"] > 1.8 && rows[k - 1]["qL1"] <= 1.8,
        "{:?}",
        rows[k]
    );
    assert!(rows[k..]
        .iter()
        .all(|r| r["flags"] as u32 & 2 == 2 && r["u1"] == 0.0));
    assert!(stop["detail"].as_str().unwrap().contains("link 1"));
}
