//! Motion in the in-process loop: the shipped tracking scenarios meet the paper's regulation
//! claim while the arm moves (with the NDO; without it the same figure is far worse), a run
//! with `[motion]` but no goal is the regulation run bit for bit, and the reference is
//! planned the same way twice.
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;
use std::sync::Arc;

use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_control::goal::MotionConfig;
use arm_control::motion::Tracking;
use arm_control::sim::{simulate_tracking, simulate_with};

fn shipped(name: &str) -> Scenario {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../config")
        .join(name);
    Scenario::load(Some(&p)).unwrap()
}

/// Largest |q − q_d| per link from the first move's start to the last goal's end, NDO on
/// and off.
fn tracking_max(s: &Scenario) -> (Vec<f64>, Vec<f64>) {
    let d = Design::new(s).unwrap();
    let t = Arc::new(Tracking::of_scenario(s, &d).unwrap().unwrap());
    let (a, b) = t.motion_span().unwrap();
    let on = simulate_tracking(s, &d, Some(t.clone()), true);
    let off = simulate_tracking(s, &d, Some(t), false);
    (on.tracking_error(a, b).1, off.tracking_error(a, b).1)
}

#[test]
fn the_paper_arm_tracks_its_path_within_0_02_rad_with_the_ndo() {
    let s = shipped("paper_tracking.toml");
    let d = Design::new(&s).unwrap();
    let t = Tracking::of_scenario(&s, &d).unwrap().unwrap();
    let g = &t.goals()[0];
    // Planned against the torque budget: slowed down, and no faster than the NDO's bound.
    assert!(g.planned.slowdown > 1.5, "{}", g.planned.slowdown);
    assert!(g.planned.peak_vel.iter().all(|&v| v <= 1.0));
    assert!(g.planned.start >= 3.0);
    let (on, off) = tracking_max(&s);
    for j in 0..2 {
        assert!(on[j] < 0.02, "link {j}: {} rad with the NDO", on[j]);
        assert!(off[j] > 5.0 * on[j], "link {j}: {} rad without it", off[j]);
    }
}

#[test]
fn three_links_track_their_path_within_0_02_rad() {
    let s = shipped("three_link_tracking.toml");
    let (on, _) = tracking_max(&s);
    assert_eq!(on.len(), 3);
    assert!(on.iter().all(|&e| e < 0.02), "{on:?}");
}

#[test]
fn motion_without_goals_is_the_regulation_run_bit_for_bit() {
    let mut s = Scenario::paper_two_link();
    s.timing.duration_s = 3.0;
    let d = Design::new(&s).unwrap();
    let plain = simulate_with(&s, &d, true);
    s.motion = Some(
        toml::from_str::<MotionConfig>(
            "soft_min_rad = [-3.0]\nsoft_max_rad = [3.0]\nmax_vel_rad_s = [1.0]\n\
             max_acc_rad_s2 = [2.0]\nmax_jerk_rad_s3 = [10.0]\n",
        )
        .unwrap(),
    );
    s.validate().unwrap();
    let t = Tracking::of_scenario(&s, &d).unwrap().map(Arc::new);
    assert!(t.is_some());
    let tracked = simulate_tracking(&s, &d, t, true);
    assert_eq!(plain.records.len(), tracked.records.len());
    for (a, b) in plain.records.iter().zip(&tracked.records) {
        assert_eq!(
            (a.u, a.fhat_l, a.dq_l_hat),
            (b.u, b.fhat_l, b.dq_l_hat),
            "cycle {}",
            a.seq
        );
    }
}

#[test]
fn a_scenario_goal_that_cannot_be_planned_refuses_the_scenario_with_the_reason() {
    let mut s = shipped("paper_tracking.toml");
    s.motion.as_mut().unwrap().goals[0].waypoints[1].q_rad = vec![1.0, 3.5];
    let d = Design::new(&s).unwrap();
    let e = Tracking::of_scenario(&s, &d).unwrap_err().to_string();
    assert!(
        e.contains("motion.goal[0]") && e.contains("joint 1") && e.contains("soft limits"),
        "{e}"
    );
}

/// Each goal event is reported at the one cycle it happened, by both stages alike; a cycle
/// whose input was refused (a NaN reading) reports none, not the last cycle's again.
#[test]
fn each_goal_event_is_reported_once_by_both_stages_even_around_a_refused_input() {
    use arm_control::stack::{Controller, Estimator, Plant};
    let s = shipped("paper_tracking.toml");
    let d = Design::new(&s).unwrap();
    let t = Arc::new(Tracking::of_scenario(&s, &d).unwrap().unwrap());
    let n = s.n();
    let mut plant = Plant::new(&s);
    let mut est = Estimator::new(&d, &s).with_tracking(t.clone());
    let mut ctl = Controller::new(&d, true).with_tracking(t);
    let mut u = [0.0; 16];
    let (mut from_est, mut from_ctl) = (Vec::new(), Vec::new());
    // The first goal starts at 3 s; a NaN reading comes at the cycle right after.
    for k in 0..3200u64 {
        let x = plant.state();
        let mut y = [0.0; 32];
        y[..n].copy_from_slice(&x[..n]);
        y[n..2 * n].copy_from_slice(&x[n..2 * n]);
        if k == 3001 {
            y[0] = f64::NAN;
        }
        let e = *est.step_at(k, &y[..2 * n], &u[..n]);
        from_est.extend(est.monitor().events().map(|ev| (k, ev)));
        if !e.invalid_input {
            let c = ctl.step_at(k, &e.x_tilde[..4 * n], &e.f_hat[..2 * n]);
            u[..n].copy_from_slice(&c.u[..n]);
            from_ctl.extend(ctl.monitor().events().map(|ev| (k, ev)));
        }
        plant.step(&u[..n]);
    }
    let started = arm_control::motion::GoalEvent::Started { goal: 0 };
    assert_eq!(from_est, [(3000, started)]);
    assert_eq!(from_ctl, from_est);
}
