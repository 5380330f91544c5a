//! The swap, end to end: the real estimator and controller, unchanged, run against
//! `arm-driver-udp` bridged to `arm-robot-emu` (which injects bad STATEs) instead of the
//! simulator process. Real processes, loopback UDP, iceoryx2 on a unique domain per test.
#![allow(clippy::unwrap_used)]

mod common;

use std::net::SocketAddr;
use std::path::Path;
use std::time::{Duration, Instant};

use arm_control::config::Scenario;
use arm_control::record::RunRecord;
use arm_driver::{DriverSummary, Fault, StopReason};
use common::{
    domain, json, kid, read, scenario_with_watchdog, serial, spawn_emulator, tmp, Kid,
    LONG_WATCHDOG_PERIODS,
};

/// A running stack: emulator, estimator, controller, bridge.
struct Stack {
    emu: Kid,
    est: Kid,
    ctl: Kid,
    drv: Kid,
    /// Last: removed after the processes are gone.
    dir: arm_testkit::TmpDir,
}

/// Starts the stack for `cycles` ticks. In realtime the processes run as they are (they
/// test that the real processes run through the bridge), but what is asserted holds on a
/// host that pauses any of them for tens of ms now and then: the watchdogs (the driver's,
/// counting wall-clock periods on the robot's clock, and the robot's own) are 1000 periods,
/// and the bridge waits up to 1 s for a STATE (default 20 ms: a robot that stops streaming
/// is a driver fault, and a paused emulator looks like one).
fn start(name: &str, mode: &str, cycles: u64, emu_extra: &[&str], drv_extra: &[&str]) -> Stack {
    let dir = tmp(name);
    let cfg = scenario_with_watchdog(&dir, LONG_WATCHDOG_PERIODS, &[]);
    let cfg = cfg.to_str().unwrap().to_owned();
    let stats = dir.join("emu.json");
    let emu_watchdog = LONG_WATCHDOG_PERIODS.to_string();
    let mut emu_args = vec![
        "--config",
        &cfg,
        "--mode",
        mode,
        "--watchdog-periods",
        &emu_watchdog,
        "--stats",
        stats.to_str().unwrap(),
    ];
    emu_args.extend_from_slice(emu_extra);
    let (emu, addr) = spawn_emulator(&emu_args, &dir);
    let dom = domain(name);
    let logs = dir.to_str().unwrap().to_owned();
    let common = [
        "--config",
        &cfg,
        "--domain",
        &dom,
        "--log-dir",
        &logs,
        "--mode",
        mode,
    ];
    let est = kid("arm-estimator", &common, &dir, "estimator");
    let ctl = kid("arm-controller", &common, &dir, "controller");
    let addr_s = addr.to_string();
    let cycles = cycles.to_string();
    let mut drv_args = common.to_vec();
    drv_args.extend_from_slice(&[
        "--robot-addr",
        &addr_s,
        "--cycles",
        &cycles,
        "--robot-timeout-ms",
        "1000",
    ]);
    drv_args.extend_from_slice(drv_extra);
    let drv = kid("arm-driver-udp", &drv_args, &dir, "driver");
    Stack {
        dir,
        emu,
        est,
        ctl,
        drv,
    }
}

impl Stack {
    fn logs(&self) -> String {
        ["driver.err", "emu.err", "estimator.err", "controller.err"]
            .iter()
            .map(|f| format!("--- {f}\n{}", read(&self.dir, f)))
            .collect()
    }

    /// Waits for the bridge (exit 0), then for the others to stop on their own.
    fn finish(&mut self) {
        let st = self.drv.wait_for(Duration::from_secs(30));
        assert!(st.success(), "bridge failed: {st}\n{}", self.logs());
        for k in [&mut self.est, &mut self.ctl, &mut self.emu] {
            let st = k.wait_for(Duration::from_secs(10));
            assert!(st.success(), "{}: {st}", k.name);
        }
    }

    fn summary(&self) -> DriverSummary {
        arm_testkit::read_json(&self.dir.join("driver_summary.json"))
    }

    fn emu_stats(&self) -> serde_json::Value {
        json(&self.dir.join("emu.json"))
    }

    /// driver.csv as (column names, rows).
    fn driver_csv(&self) -> (Vec<String>, Vec<Vec<f64>>) {
        arm_ipc::csv_row::read_log(&self.dir.join("driver.csv")).unwrap()
    }
}

fn col(h: &[String], name: &str) -> usize {
    h.iter().position(|c| c == name).unwrap()
}

fn reference(dir: &Path) -> RunRecord {
    let s = Scenario::from_file(&dir.join("scenario.toml")).unwrap();
    arm_control::sim::simulate(&s, true).unwrap()
}

/// Replays the robot of a realtime run from `driver.csv`: each row is a STATE r the bridge
/// read (robot time t = r / rate, the full state as exact f64 bits) and the torque it sent
/// answering it. The robot applies at tick r either that torque (it arrived in time) or the
/// torque it applied last (a miss, or a STATE the bridge skipped). The emulator's arm is the
/// scenario's [`Plant`](arm_control::stack::Plant), so every STATE the bridge read must be
/// reproduced bit for bit by one of those choices: whatever the host did to the timing,
/// every torque applied was one the stack computed for that tick, or the one before.
/// Returns the number of robot ticks replayed.
fn replay_robot(dir: &Path, h: &[String], rows: &[Vec<f64>]) -> u64 {
    use arm_control::stack::Plant;
    let s = Scenario::from_file(&dir.join("scenario.toml")).unwrap();
    let n = s.n();
    let state_cols: Vec<usize> = ["qL1", "qL2", "qa1", "qa2", "dqL1", "dqL2", "dqa1", "dqa2"]
        .iter()
        .map(|c| col(h, c))
        .collect();
    let (t, u1, u2) = (col(h, "t"), col(h, "u1"), col(h, "u2"));
    // STATE r → (its state bits, the torque sent answering it).
    let mut seen = std::collections::BTreeMap::new();
    for row in rows {
        let r = (row[t] * s.timing.rate_hz).round() as u64;
        let bits: Vec<u64> = state_cols.iter().map(|&c| row[c].to_bits()).collect();
        assert!(
            seen.insert(r, (bits, [row[u1], row[u2]])).is_none(),
            "STATE {r} twice"
        );
    }
    let bits_of =
        |p: &Plant| -> Vec<u64> { p.state()[..4 * n].iter().map(|x| x.to_bits()).collect() };
    let r_max = *seen.keys().last().unwrap();
    assert_eq!(
        seen.get(&0).map(|s| &s.0),
        Some(&bits_of(&Plant::new(&s))),
        "STATE 0"
    );
    // Candidate histories (the choice is ambiguous until the next STATE read).
    let mut branches = vec![(Plant::new(&s), [0.0f64; 2])];
    for r in 0..r_max {
        let mut next = Vec::new();
        for (plant, last_u) in &branches {
            let mut choices = vec![];
            if let Some((_, u)) = seen.get(&r) {
                choices.push(*u);
            }
            // Tick 0 waits for its torque; later ticks may hold the last one.
            if r > 0 {
                choices.push(*last_u);
            }
            for u in choices {
                let mut p = plant.clone();
                p.step(&u[..n]);
                next.push((p, u));
            }
        }
        if let Some((bits, _)) = seen.get(&(r + 1)) {
            next.retain(|(p, _)| &bits_of(p) == bits);
        }
        // Histories that agree on the state and the torque in force are one.
        let mut kept: Vec<(Plant, [f64; 2])> = Vec::new();
        for b in next {
            let same = |k: &(Plant, [f64; 2])| {
                bits_of(&k.0) == bits_of(&b.0) && k.1.map(f64::to_bits) == b.1.map(f64::to_bits)
            };
            if !kept.iter().any(same) {
                kept.push(b);
            }
        }
        assert!(
            !kept.is_empty(),
            "robot tick {r}: neither the torque the bridge sent for STATE {r} nor the one held \
             reproduces STATE {}",
            r + 1
        );
        assert!(kept.len() <= 64, "robot tick {r}: {} histories", kept.len());
        branches = kept;
    }
    r_max
}

fn assert_bridge_rejected_the_injected_faults(s: &DriverSummary) {
    let c = &s.driver_counters;
    let count = |k: &str| {
        *c.get(k)
            .unwrap_or_else(|| panic!("no counter {k} in {c:?}"))
    };
    for k in [
        "rejected_checksum",
        "rejected_truncated",
        "rejected_duplicate",
        "rejected_stale",
    ] {
        assert!(count(k) > 0, "{k} = {} in {c:?}", count(k));
    }
    assert_eq!(count("rejected_malformed"), 0, "{c:?}");
    assert_eq!(count("rejected_nonfinite"), 0, "{c:?}");
    assert_eq!(count("states_read"), 3000, "{c:?}");
}

#[test]
fn udp_bridge_runs_the_unchanged_stack_in_realtime_rejecting_injected_faults() {
    let _s = serial();
    let mut st = start("rt", "realtime", 3000, &["--inject-faults"], &[]);
    st.finish();
    let s = st.summary();
    assert_eq!(s.driver, "udp");
    assert_eq!(s.cycles, 3000);
    assert_eq!(s.stop_reason, StopReason::Completed);
    assert!(s.safe_stop.is_none(), "{:?}", s.safe_stop);
    assert_bridge_rejected_the_injected_faults(&s);
    let e = st.emu_stats();
    for k in [
        "injected_checksum",
        "injected_truncated",
        "injected_duplicate",
        "injected_stale",
    ] {
        assert!(e[k].as_u64().unwrap() >= 10, "{k}: {e}");
    }
    assert_eq!(e["stop_reason"], "bye", "the bridge said BYE");
    assert_eq!(e["hellos"], 1);
    assert_eq!(e["safe_commands"], 0);
    // Every torque the bridge sent was valid: nothing malformed, corrupted or non-finite
    // reached the robot (late or duplicated ones can: the robot refuses them).
    for k in [
        "rejected_malformed",
        "rejected_truncated",
        "rejected_checksum",
        "rejected_nonfinite",
        "rejected_foreign",
        "rejected_unexpected",
    ] {
        assert_eq!(e[k], 0, "{k}: {e}");
    }
    // Every robot tick applied a fresh torque or held the last one (a miss); the watchdog
    // never zeroed it. Most ticks got their torque in time: a host that pauses a process for
    // tens of ms now and then costs tens of misses, not half the run.
    let n = |k: &str| e[k].as_u64().unwrap();
    assert_eq!(n("ticks"), n("torques_applied") + n("misses"), "{e}");
    assert_eq!(n("watchdog_ticks"), 0, "{e}");
    assert!(n("torques_applied") >= 1500, "{e}");
    println!(
        "realtime over UDP: {} of {} robot ticks got their torque in time, {} misses, {} \
         overruns of the emulator",
        n("torques_applied"),
        n("ticks"),
        n("misses"),
        n("overruns")
    );

    // Every robot tick applied the torque the stack computed for it or held the last one,
    // bit for bit the scenario's arm: the realtime run is the simulation's but for the
    // held periods, however many the host caused.
    let (h, rows) = st.driver_csv();
    assert_eq!(rows.len(), 3000);
    let replayed = replay_robot(&st.dir, &h, &rows);
    assert!(
        replayed >= 2999 && replayed <= n("ticks"),
        "{replayed} of {e}"
    );
    // How far the held periods took the arm from the in-process simulation (the robot's
    // clock t indexes it): reported, not asserted; it grows with the misses, i.e. with how
    // the host ran the processes.
    let sim = reference(&st.dir);
    let (t, q1, q2) = (col(&h, "t"), col(&h, "qL1"), col(&h, "qL2"));
    let mut worst = 0.0f64;
    for row in &rows {
        let r = (row[t] * 1000.0).round() as usize;
        let refq = &sim.records[r].q_l;
        worst = worst
            .max((row[q1] - refq[0]).abs())
            .max((row[q2] - refq[1]).abs());
    }
    let last = rows.last().unwrap();
    let r_end = (last[t] * 1000.0).round() as usize;
    println!(
        "realtime over UDP: worst |q_L - q_L,sim| = {worst:.2e} rad; at t = {:.3} s q_L = \
         [{:.4}, {:.4}], simulator [{:.4}, {:.4}]; misses {}",
        last[t],
        last[q1],
        last[q2],
        sim.records[r_end].q_l[0],
        sim.records[r_end].q_l[1],
        s.deadline_misses
    );
    // Converging toward the setpoint (0) from 1.5 rad, as the simulator does.
    assert!(last[q1].abs() < 0.75 && last[q2].abs() < 0.75, "{last:?}");
}

#[test]
fn udp_bridge_in_lockstep_reproduces_the_in_process_simulation_bit_for_bit() {
    let _s = serial();
    let mut st = start("ls", "lockstep", 3000, &["--inject-faults"], &[]);
    st.finish();
    let s = st.summary();
    assert_eq!(s.cycles, 3000);
    assert!(s.safe_stop.is_none());
    assert_eq!(s.deadline_misses, 0);
    assert_bridge_rejected_the_injected_faults(&s);
    assert_eq!(s.driver_counters.get("lost_datagrams"), Some(&0));
    assert_eq!(s.driver_counters.get("states_skipped"), Some(&0));
    // The per-tick path allocates nothing (the few warnings about rejected datagrams do).
    if s.process.alloc_counting {
        let a = s.process.own_allocs_per_cycle;
        assert!(a < 0.1, "{:?}", s.process);
    }
    let e = st.emu_stats();
    assert_eq!(e["torques_applied"], 3000, "{e}");
    assert_eq!(e["misses"], 0, "{e}");

    // Positions and the robot's velocities cross the wire as exact f64 bits: the run is the
    // simulator's, although every 50th STATE is followed by a bad one.
    let (h, rows) = st.driver_csv();
    assert_eq!(rows.len(), 3000);
    let sim = reference(&st.dir);
    let cols: Vec<usize> = ["qL1", "qL2", "qa1", "qa2", "dqL1", "dqL2", "dqa1", "dqa2"]
        .iter()
        .map(|c| col(&h, c))
        .collect();
    for (k, row) in rows.iter().enumerate() {
        let r = &sim.records[k];
        let want = [
            r.q_l[0], r.q_l[1], r.q_a[0], r.q_a[1], r.dq_l[0], r.dq_l[1], r.dq_a[0], r.dq_a[1],
        ];
        for (c, w) in cols.iter().zip(want) {
            assert_eq!(row[*c].to_bits(), w.to_bits(), "cycle {k} {}", h[*c]);
        }
        assert!((row[col(&h, "t")] - r.t).abs() < 1e-12);
    }
}

#[test]
fn launcher_swaps_the_simulator_for_the_udp_bridge_with_one_option() {
    let _s = serial();
    let dir = tmp("launch");
    let stats = dir.join("emu.json");
    // `--ndo both` is two runs, so two sessions; the robot resets to x(0) in between.
    let (mut emu, addr) = spawn_emulator(
        &[
            "--mode",
            "lockstep",
            "--inject-faults",
            "--sessions",
            "2",
            "--stats",
            stats.to_str().unwrap(),
        ],
        &dir,
    );
    let out = dir.join("out");
    let o = std::process::Command::new(common::bin_dir().join("arm-launch"))
        .args(["--driver", "udp", "--driver-addr", &addr.to_string()])
        .args([
            "--mode",
            "lockstep",
            "--cycles",
            "3000",
            "--ndo",
            "both",
            "--no-plots",
        ])
        .args([
            "--domain",
            &domain("launch"),
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(emu.wait_for(Duration::from_secs(10)).success());
    let e = json(&stats);
    assert_eq!(
        (e["sessions"].as_u64(), e["hellos"].as_u64()),
        (Some(2), Some(2)),
        "{e}"
    );
    assert_eq!(e["torques_applied"], 6000, "{e}");
    let s = Scenario::paper_two_link();
    for (run, ndo) in [("ndo_on", true), ("ndo_off", false)] {
        let ps: DriverSummary = arm_testkit::read_json(&out.join(run).join("driver_summary.json"));
        assert_eq!(ps.driver, "udp", "{run}");
        assert_bridge_rejected_the_injected_faults(&ps);
        // The merged run.csv: the estimator's and controller's columns with the robot's
        // positions, the same numbers as the in-process simulation.
        let (h, rows) = arm_ipc::csv_row::read_log(&out.join(run).join("run.csv")).unwrap();
        assert_eq!(rows.len(), 3000, "{run}");
        let sim = arm_control::sim::simulate(&s, ndo).unwrap();
        let c: Vec<usize> = ["qL1", "qL2", "u1", "u2", "fhat_L1", "dqL1_hat"]
            .iter()
            .map(|n| col(&h, n))
            .collect();
        for (k, row) in rows.iter().enumerate() {
            let r = &sim.records[k];
            let want = [
                r.q_l[0],
                r.q_l[1],
                r.u[0],
                r.u[1],
                r.fhat_l[0],
                r.dq_l_hat[0],
            ];
            for (i, w) in c.iter().zip(want) {
                assert_eq!(row[*i].to_bits(), w.to_bits(), "{run} cycle {k} {}", h[*i]);
            }
        }
    }
}

#[test]
fn killing_the_controller_puts_the_robot_in_its_safe_state_through_udp() {
    let _s = serial();
    // Long enough never to end on its own: the bridge is stopped with SIGTERM once the
    // safe state is in the log, so the test waits for events, in order, not for time.
    let mut st = start("kill", "realtime", 600_000, &[], &[]);
    // The loop runs (rows in driver.csv), then SIGKILL the controller.
    common::wait_rows(
        &st.dir.join("driver.csv"),
        500,
        Duration::from_secs(60),
        || st.logs(),
    );
    st.ctl.signal("KILL");
    let _ = st.ctl.wait_for(Duration::from_secs(5));
    // The driver's watchdog trips (1000 periods without a command), and its peer watch
    // names the cause: the controller's node is dead.
    common::wait_text(
        &st.dir.join("driver.err"),
        "controller_lost",
        Duration::from_secs(60),
    );
    st.drv.signal("TERM");
    let code = st.drv.wait_for(Duration::from_secs(30));
    assert!(code.success(), "bridge: {code}\n{}", st.logs());
    let _ = st.est.wait_for(Duration::from_secs(10));
    let _ = st.emu.wait_for(Duration::from_secs(10));

    let s = st.summary();
    let stop = s.safe_stop.as_ref().expect("a safe stop");
    assert_eq!(stop.fault, Fault::ControllerLost, "{stop:?}");
    let cycle = stop.cycle;
    let last_good = stop.last_good_cycle;
    assert!(last_good >= 400 && cycle > last_good, "{stop:?}");
    assert_eq!(s.stop_reason, StopReason::Signal, "{s:?}");
    assert!(
        s.driver_counters.get("safe_sent").is_some_and(|&c| c >= 1),
        "{s:?}"
    );
    let e = st.emu_stats();
    assert!(e["safe_commands"].as_u64().unwrap() >= 1, "{e}");
    assert!(e["safe_ticks"].as_u64().unwrap() >= 1, "{e}");
    assert_eq!(
        e["last_applied_torque_nm"],
        serde_json::json!([0.0, 0.0]),
        "{e}"
    );
    // From the safe stop on (the tick that completed the watchdog's count is already safe),
    // driver.csv shows zero torque applied.
    let (h, rows) = st.driver_csv();
    assert!(
        rows.len() as u64 > cycle,
        "{} rows, safe at {cycle}",
        rows.len()
    );
    let (u1, u2) = (col(&h, "u1"), col(&h, "u2"));
    for row in &rows[cycle as usize..] {
        assert_eq!((row[u1], row[u2]), (0.0, 0.0));
    }
}

#[test]
fn bridge_without_a_robot_fails_fast_with_a_clear_error() {
    // A port nothing listens on.
    let free: SocketAddr = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    let t = Instant::now();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_arm-driver-udp"))
        .args([
            "--domain",
            &domain("norobot"),
            "--robot-addr",
            &free.to_string(),
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(t.elapsed() < Duration::from_secs(10));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("did not answer HELLO (5 attempts"), "{err}");
    assert!(err.contains("connection refused"), "{err}");
}

#[test]
fn bridge_refuses_a_robot_in_another_mode() {
    let _s = serial();
    let dir = tmp("mode");
    let (_emu, addr) = spawn_emulator(&["--mode", "lockstep"], &dir);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_arm-driver-udp"))
        .args([
            "--domain",
            &domain("mode"),
            "--robot-addr",
            &addr.to_string(),
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("runs in lockstep mode, the driver in realtime mode"),
        "{err}"
    );
}
