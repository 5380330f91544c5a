//! The control cycle (plant step, estimator step, controller step) allocates nothing on the
//! heap once constructed: counted with an instrumented global allocator.

#![allow(clippy::unwrap_used)]

use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_control::motion::Tracking;
use arm_control::stack::{Controller, Estimator, Plant};
use arm_loop_alloc::{loop_thread_allocations, mark_loop_thread, LoopCounting};
use shared_types::MAX_LINKS;
use std::sync::Arc;

/// Counts per thread: another thread of the test process (the harness's main thread, when it
/// first blocks for the result) may allocate while a window is open, on a host that delays
/// it, so the checks count this thread's allocations and reallocations only.
#[global_allocator]
static GLOBAL: LoopCounting = LoopCounting::new();

/// Every realism knob of the plant on (encoders, friction, actuator).
fn realistic() -> Scenario {
    let mut s = Scenario::paper_two_link();
    let p = &mut s.plant;
    p.sensors.link_counts_per_rev = vec![131072.0];
    p.sensors.motor_counts_per_rev = vec![4096.0];
    p.sensors.link_noise_rad = vec![1e-5];
    p.sensors.motor_noise_rad = vec![1e-5];
    p.friction.link_viscous_nms_rad = vec![1.0];
    p.friction.motor_coulomb_nm = vec![1.0];
    p.actuator.torque_limit_nm = vec![150.0];
    p.actuator.lag_s = 1e-3;
    p.actuator.delay_periods = 1;
    s.validate().unwrap();
    s
}

// One test: the allocator's counters are global, a second test running alongside would count.
#[test]
fn plant_estimator_and_controller_steps_do_not_allocate() {
    let tracking = Scenario::load(Some(
        &std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../../config/paper_tracking.toml"),
    ))
    .unwrap();
    for s in [Scenario::paper_two_link(), realistic(), tracking] {
        cycles_do_not_allocate(s);
    }
}

fn cycles_do_not_allocate(s: Scenario) {
    let d = Design::new(&s).unwrap();
    let n = s.n();
    let mut plant = Plant::new(&s);
    let mut est = Estimator::new(&d, &s);
    let mut ctl = Controller::new(&d, true);
    // With motion: the reference, its feed-forward and the scheduled gains on every cycle.
    if let Some(t) = Tracking::of_scenario(&s, &d).unwrap() {
        let t = Arc::new(t);
        est = est.with_tracking(t.clone());
        ctl = ctl.with_tracking(t);
        // Into the moving part of the path (its first move starts at 3 s).
        for _ in 0..3500 {
            plant.step(&[0.0, 0.0]);
        }
    }
    let mut u = [0.0; MAX_LINKS];
    let mut y = [0.0; 2 * MAX_LINKS];
    let mut f = [0.0; 2 * MAX_LINKS];
    let mut cycle = |plant: &mut Plant, est: &mut Estimator, ctl: &mut Controller| {
        plant.measure(&mut y);
        plant.disturbance(&mut f);
        let k = plant.cycle();
        let e = est.step_at(k, &y[..2 * n], &u[..n]);
        let c = ctl.step_at(k, &e.x_tilde, &e.f_hat);
        u = c.u;
        plant.step(&u[..n]);
    };
    cycle(&mut plant, &mut est, &mut ctl);
    let mut other = Plant::new(&s);
    mark_loop_thread();
    // The counter counts at all (else the checks below could not fail).
    let probe = loop_thread_allocations();
    drop(std::hint::black_box(Box::new(0u64)));
    assert_eq!(loop_thread_allocations(), probe + 1);

    let plant_only = loop_thread_allocations();
    for _ in 0..500 {
        other.step(&[1.0, -1.0]);
    }
    assert_eq!(
        loop_thread_allocations() - plant_only,
        0,
        "Plant::step allocates"
    );

    let before = loop_thread_allocations();
    for _ in 0..2000 {
        cycle(&mut plant, &mut est, &mut ctl);
    }
    // Allocations and reallocations alike.
    assert_eq!(loop_thread_allocations() - before, 0);
    // Still a sane closed loop (the test would be empty if the loop had diverged to NaN).
    assert!(plant.state()[..4 * n].iter().all(|v| v.is_finite()));
}
