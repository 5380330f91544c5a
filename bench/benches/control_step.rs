//! The control step in process: one estimator step plus one controller step of the paper
//! scenario (observer + NDO + LQR with compensation), what the estimator and controller
//! processes compute per cycle, without IPC. The driver's measurements come from a
//! closed-loop trajectory recorded before timing, so only the two steps are timed.
//!
//! `cargo bench -p bench --bench control_step`

use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_control::stack::{Controller, Estimator, Plant};
use criterion::{criterion_group, criterion_main, Criterion};
use shared_types::MAX_LINKS;

/// Measurements recorded ahead and replayed in a ring.
const TRAJECTORY: usize = 2000;

fn control_step(c: &mut Criterion) {
    let s = Scenario::paper_two_link();
    let n = s.arm.n_links;
    let d = match Design::new(&s) {
        Ok(d) => d,
        Err(e) => panic!("the paper scenario must design: {e}"),
    };
    // The closed loop once, to record what the estimator sees.
    let mut plant = Plant::new(&s);
    let mut est = Estimator::new(&d, &s);
    let mut ctl = Controller::new(&d, true);
    let mut u = [0.0; MAX_LINKS];
    let mut ys = Vec::with_capacity(TRAJECTORY);
    for _ in 0..TRAJECTORY {
        let mut y = [0.0; 2 * MAX_LINKS];
        y[..2 * n].copy_from_slice(&plant.state()[..2 * n]);
        let e = est.step(&y[..2 * n], &u[..n]);
        u = ctl.step(&e.x_tilde, &e.f_hat).u;
        plant.step(&u[..n]);
        ys.push(y);
    }
    let mut est = Estimator::new(&d, &s);
    let mut ctl = Controller::new(&d, true);
    let mut u = [0.0; MAX_LINKS];
    let mut k = 0;
    c.bench_function("paper scenario: estimator + controller step", |b| {
        b.iter(|| {
            let y = &ys[k % TRAJECTORY];
            k += 1;
            let e = est.step(std::hint::black_box(&y[..2 * n]), &u[..n]);
            u = ctl.step(&e.x_tilde, &e.f_hat).u;
            std::hint::black_box(&u);
        })
    });
}

criterion_group!(benches, control_step);
criterion_main!(benches);
