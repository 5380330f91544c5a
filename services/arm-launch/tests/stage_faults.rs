#![allow(clippy::unwrap_used)]
//! The stage loop (`arm_stage::stage`) of the estimator and the controller under faults,
//! with the real processes over real iceoryx2: a failed send is counted and the run goes on,
//! and every way a stage stops leaves its typed summary (`arm_schema::StageSummary`).

mod common;

use std::collections::HashMap;
use std::path::Path;
use std::time::Duration;

use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_control::stack::Estimator;
use arm_schema::{Role, StopReason};
use common::{
    csv_rows, scenario_with, serial, stage_summary, start_stack, tmp, wait_log, wait_rows, Proc,
};

type Row = HashMap<String, f64>;

fn seqs(rows: &[Row]) -> Vec<u64> {
    rows.iter().map(|r| r["seq"] as u64).collect()
}

/// The estimator's rows are, bit for bit, what `arm_control`'s estimator computes from the
/// samples the driver published (positions of driver.csv row k, torque of row k − 1): its
/// state followed every input, those whose estimate could not be sent included.
fn assert_estimates_follow_every_sample(cfg: &Path, driver: &[Row], est: &[Row]) {
    let s = Scenario::from_file(cfg).unwrap();
    let d = Design::new(&s).unwrap();
    let n = s.n();
    let mut e = Estimator::new(&d, &s);
    for r in est {
        let k = r["seq"] as usize;
        let col = |row: &Row, name: &str, i: usize| row[&format!("{name}{}", i + 1)];
        let mut y = vec![0.0; 2 * n];
        for i in 0..n {
            y[i] = col(&driver[k], "qL", i);
            y[n + i] = col(&driver[k], "qa", i);
        }
        let u: Vec<f64> = (0..n)
            .map(|i| {
                if k == 0 {
                    0.0
                } else {
                    col(&driver[k - 1], "u", i)
                }
            })
            .collect();
        let want = e.step(&y, &u);
        for i in 0..n {
            for (name, got, want) in [
                ("dqL_hat", col(r, "dqL_hat", i), want.x_tilde[2 * n + i]),
                ("dqa_hat", col(r, "dqa_hat", i), want.x_tilde[3 * n + i]),
                ("fhat_L", col(r, "fhat_L", i), want.f_hat[i]),
                ("fhat_a", col(r, "fhat_a", i), want.f_hat[n + i]),
            ] {
                assert_eq!(
                    got.to_bits(),
                    want.to_bits(),
                    "estimator.csv seq {k} {name}{i}"
                );
            }
        }
    }
}

#[test]
fn a_failed_send_is_counted_by_the_stage_and_the_run_goes_on() {
    let _s = serial();
    let d = tmp("stage-sendfail");
    let cfg = scenario_with(&d, 20.0, &[]);
    // Send attempt i of a stage answers its i-th input (row i of its log): the estimator
    // fails to send its answers 300, 301 and 700, the controller its answer 200.
    let (mut est, mut ctl, mut driver) = start_stack(
        &cfg,
        "stg_sendfail",
        &d,
        "realtime",
        &["--fail-sends-for-test", "300,301,700"],
        &["--fail-sends-for-test", "200"],
        &["--cycles", "1500"],
    );
    driver.wait_ok(Duration::from_secs(60));
    est.wait_ok(Duration::from_secs(10));
    ctl.wait_ok(Duration::from_secs(10));
    let e = stage_summary(&d, Role::Estimator);
    let c = stage_summary(&d, Role::Controller);
    assert_eq!(e.send_failures, 3, "{e:#?}");
    assert_eq!(c.send_failures, 1, "{c:#?}");
    assert_eq!(e.stop_reason, StopReason::DriverFinished, "{e:#?}");
    assert_eq!(c.stop_reason, StopReason::UpstreamFinished, "{c:#?}");
    assert!(
        c.lost_samples >= 3,
        "the 3 unsent estimates are gaps: {c:#?}"
    );
    assert!(est.log_text().contains("send failure injected for a test"));

    // Each stage stepped every input it got, the ones it could not answer included: the
    // estimator all 1500 samples (unless the host made it miss some) ...
    let est_rows = csv_rows(&d.join("estimator.csv"));
    let est_seqs = seqs(&est_rows);
    assert_eq!(e.cycles, est_seqs.len() as u64);
    assert_eq!(e.cycles + e.lost_samples, 1500, "{e:#?}");
    let unsent_estimates = [est_seqs[300], est_seqs[301], est_seqs[700]];
    let ctl_seqs = seqs(&csv_rows(&d.join("controller.csv")));
    assert_eq!(c.cycles, ctl_seqs.len() as u64);
    let unsent_command = ctl_seqs[200];
    // ... the controller never saw the estimates that were not sent.
    for k in unsent_estimates {
        assert!(
            !ctl_seqs.contains(&k),
            "controller answered unsent estimate {k}"
        );
    }

    // The run went on to the end, the driver holding the previous torque for each tick
    // without a command: a deadline miss, never the safe state.
    let driver_rows = csv_rows(&d.join("driver.csv"));
    assert_eq!(seqs(&driver_rows), (0..1500).collect::<Vec<_>>());
    assert!(
        driver_rows.iter().all(|r| r["flags"] as u32 & 2 == 0),
        "no safe state"
    );
    for k in unsent_estimates.into_iter().chain([unsent_command]) {
        let (r, before) = (&driver_rows[k as usize], &driver_rows[k as usize - 1]);
        assert_eq!(
            r["flags"] as u32 & 1,
            1,
            "tick {k} is a deadline miss: {r:?}"
        );
        assert!(
            r["cmd_seq"] < k as f64,
            "tick {k} applied no command of its own: {r:?}"
        );
        assert_eq!(r["u1"].to_bits(), before["u1"].to_bits(), "held at {k}");
    }
    let applied = driver_rows
        .iter()
        .filter(|r| r["cmd_seq"] == r["seq"])
        .count();
    assert!(applied > 1400, "the other ticks were served: {applied}");
    assert_estimates_follow_every_sample(&cfg, &driver_rows, &est_rows);
}

#[test]
fn stages_write_their_summaries_when_the_driver_vanishes() {
    let _s = serial();
    let d = tmp("stage-vanish");
    let cfg = scenario_with(&d, 20.0, &[]);
    // The estimator stops for the lost driver; the controller, told to wait for another
    // driver, stops because the estimator feeding it left.
    let (mut est, mut ctl, mut driver) = start_stack(
        &cfg,
        "stg_vanish",
        &d,
        "realtime",
        &[],
        &["--on-driver-loss", "wait"],
        &[],
    );
    wait_rows(&d.join("driver.csv"), 300, Duration::from_secs(30));
    driver.kill9();
    est.wait_ok(Duration::from_secs(10));
    ctl.wait_ok(Duration::from_secs(10));
    // (What the estimator says about the driver is checked in faults.rs.)
    let e = stage_summary(&d, Role::Estimator);
    assert_eq!(
        (e.stop_reason, e.cycles >= 300),
        (StopReason::DriverLost, true),
        "{e:#?}"
    );
    let c = stage_summary(&d, Role::Controller);
    assert_eq!(c.stop_reason, StopReason::UpstreamFinished, "{c:#?}");
    assert!(c.cycles >= 300, "{c:#?}");
    assert_eq!((e.send_failures, c.send_failures), (0, 0));
    assert_eq!(c.counters.get("compensation"), Some(&1), "{c:#?}");
}

#[test]
fn a_stage_stopped_by_a_signal_before_any_input_writes_its_summary() {
    let _s = serial();
    let d = tmp("stage-signal");
    let cfg = scenario_with(&d, 1.0, &[]);
    let mut ctl = Proc::start("arm-controller", &cfg, "stg_signal", &d, &[]);
    wait_log(&ctl, "waiting for estimates", Duration::from_secs(20));
    ctl.signal(nix::sys::signal::Signal::SIGTERM);
    ctl.wait_ok(Duration::from_secs(10));
    let c = stage_summary(&d, Role::Controller);
    assert_eq!(c.stop_reason, StopReason::Signal, "{c:#?}");
    assert_eq!((c.cycles, c.lost_samples, c.refused_inputs), (0, 0, 0));
}

#[test]
fn a_stage_refusing_every_sample_stops_failing_and_writes_its_summary() {
    let _s = serial();
    let d = tmp("stage-contract");
    let cfg = scenario_with(&d, 1.0, &[]);
    // The driver stamps its samples with another contract version: the estimator counts
    // and skips each, and gives up after its peer timeout (0.5 s) without a good one.
    let (mut est, mut ctl, mut driver) = start_stack(
        &cfg,
        "stg_contract",
        &d,
        "lockstep",
        &[],
        &[],
        &["--contract-version-for-test", "99"],
    );
    let st = est.wait(Duration::from_secs(20));
    assert_eq!(st.code(), Some(1), "{}", est.log_text());
    assert!(est
        .log_text()
        .contains("arm-estimator: error: contract_violation"));
    let e = stage_summary(&d, Role::Estimator);
    assert_eq!(e.stop_reason, StopReason::ContractViolation, "{e:#?}");
    assert!(e.stop_detail.contains("contract v99"), "{e:#?}");
    assert!(e.refused_inputs >= 1, "{e:#?}");
    assert_eq!((e.cycles, e.send_failures), (0, 0), "{e:#?}");
    // The others are no part of this test: stop them.
    for p in [&mut ctl, &mut driver] {
        p.signal(nix::sys::signal::Signal::SIGTERM);
        p.wait(Duration::from_secs(20));
    }
}
