//! The control cycle (plant step, estimator step, controller step) allocates nothing on the
//! heap once constructed: counted with an instrumented global allocator.

#![allow(clippy::unwrap_used)]

use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_control::stack::{Controller, Estimator, Plant};
use arm_control::MAX_LINKS;
use stats_alloc::{Region, StatsAlloc, INSTRUMENTED_SYSTEM};
use std::alloc::System;

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

#[test]
fn plant_estimator_and_controller_steps_do_not_allocate() {
    let s = Scenario::paper_two_link();
    let d = Design::new(&s).unwrap();
    let n = s.n();
    let mut plant = Plant::new(&s);
    let mut est = Estimator::new(&d, &s);
    let mut ctl = Controller::new(&d, true);
    let mut u = [0.0; MAX_LINKS];
    let mut y = [0.0; 2 * MAX_LINKS];
    let mut f = [0.0; 2 * MAX_LINKS];
    let mut cycle = |plant: &mut Plant, est: &mut Estimator, ctl: &mut Controller| {
        y[..2 * n].copy_from_slice(&plant.state()[..2 * n]);
        plant.disturbance(&mut f);
        let e = est.step(&y[..2 * n], &u[..n]);
        let c = ctl.step(&e.x_tilde, &e.f_hat);
        u = c.u;
        plant.step(&u[..n]);
    };
    cycle(&mut plant, &mut est, &mut ctl);
    let mut other = Plant::new(&s);
    let plant_only = Region::new(GLOBAL);
    for _ in 0..500 {
        other.step(&[1.0, -1.0]);
    }
    assert_eq!(plant_only.change().allocations, 0, "Plant::step allocates");

    let region = Region::new(GLOBAL);
    for _ in 0..2000 {
        cycle(&mut plant, &mut est, &mut ctl);
    }
    let stats = region.change();
    assert_eq!(stats.allocations, 0, "{stats:?}");
    assert_eq!(stats.reallocations, 0, "{stats:?}");
    // Still a sane closed loop (the test would be empty if the loop had diverged to NaN).
    assert!(plant.state()[..4 * n].iter().all(|v| v.is_finite()));
}
