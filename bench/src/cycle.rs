#![allow(clippy::needless_range_loop)]
//! Cost of one control cycle (state observer + NDO + LQR with compensation), in process, for
//! n = 2, 4, 7 and 16 links, timed per cycle with hdrhistogram. The plant is stepped too (so
//! the estimator sees realistic inputs) but is not timed.
//!
//! `cargo run --release -p arm-bench --bin arm-bench-cycle [-- CYCLES]`

use std::time::Instant;

use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_control::stack::{Controller, Estimator, Plant};
use arm_control::MAX_LINKS;
use hdrhistogram::Histogram;

fn scenario(n: usize) -> Scenario {
    let mut s = Scenario::paper_two_link();
    let a = &mut s.arm;
    a.n_links = n;
    let rep = |v: f64| vec![v; n];
    a.link_mass_kg = rep(2.0);
    a.link_length_m = rep(2.0 / n as f64 * 2.0);
    a.link_com_m = rep(1.0 / n as f64 * 2.0);
    a.link_inertia_kgm2 = rep(0.6667 / n as f64);
    a.joint_stiffness_nm_rad = rep(5000.0);
    a.motor_inertia_kgm2 = rep(0.1);
    a.gear_ratio = rep(3.0);
    s.x0 = [vec![0.1; 2 * n], vec![0.0; 2 * n]].concat();
    s.x_hat0 = s.x0.clone();
    s.lqr.q_diag = rep(20.0).repeat(4);
    s.lqr.r_diag = rep(1.0);
    s.observer.w_diag = [vec![0.0; 2 * n], vec![50.0; 2 * n]].concat();
    s.observer.v_diag = vec![1e-8; 2 * n];
    s.disturbance = Default::default();
    s.ndo.allow_gain_below_bound = true;
    s
}

fn main() {
    let cycles: u64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(200_000);
    println!(
        "| n links | cycles | p50 [ns] | p99 [ns] | p99.9 [ns] | max [ns] | mean [ns] | invalid |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for n in [2usize, 4, 7, 16] {
        let s = scenario(n);
        let d = Design::new(&s).expect("benchmark scenario designs");
        let mut plant = Plant::new(&s);
        let mut invalid = 0u64;
        let mut est = Estimator::new(&d, &s);
        let mut ctl = Controller::new(&d, true);
        let mut h = Histogram::<u64>::new_with_bounds(1, 1_000_000_000, 3).expect("histogram");
        let mut u = [0.0; MAX_LINKS];
        let mut y = [0.0; 2 * MAX_LINKS];
        for k in 0..cycles {
            y[..2 * n].copy_from_slice(&plant.state()[..2 * n]);
            let t0 = Instant::now();
            let e = est.step(&y[..2 * n], &u[..n]);
            let e_invalid = |y: &[f64]| y.iter().any(|v| !v.is_finite());
            let c = ctl.step(&e.x_tilde, &e.f_hat);
            let dt = t0.elapsed().as_nanos() as u64;
            u = c.u;
            invalid += u64::from(c.invalid_input || e_invalid(&y[..2 * n]));
            if k > 1000 {
                h.saturating_record(dt.max(1));
            }
            plant.step(&u[..n]);
        }
        println!(
            "| {n} | {} | {} | {} | {} | {} | {:.0} | {invalid} |",
            h.len(),
            h.value_at_quantile(0.5),
            h.value_at_quantile(0.99),
            h.value_at_quantile(0.999),
            h.max(),
            h.mean()
        );
    }
}
