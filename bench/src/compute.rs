//! Cost of one control cycle (state observer + NDO + LQR with compensation), in process:
//! the compute the estimator and controller processes do per cycle, without any IPC. The
//! plant is stepped too (so the estimator sees realistic inputs) but is not timed.

use std::time::Instant;

use anyhow::{Context, Result};
use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_control::sim::simulate_with;
use arm_control::stack::{Controller, Estimator, Plant};
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use shared_types::MAX_LINKS;

use crate::meter::{Cost, Meter};
use crate::stats::LatencySummary;

/// Cycles not timed at the start (cold caches, first page touches).
pub const WARMUP_CYCLES: u64 = 1000;

/// A valid n-link scenario (1 ≤ n ≤ 16) for benchmarks: equal links whose total length and
/// mass match the paper's two-link arm, stiff joints, LQR/observer weights as in the paper,
/// no disturbances, and the NDO gain accepted even below its bound (it does not change the
/// cost per cycle).
pub fn scenario(n: usize) -> Scenario {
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

/// The scenario the closed-loop runs use for `n` links: the paper's own for n = 2,
/// [`scenario`] otherwise.
pub fn loop_scenario(n: usize) -> Scenario {
    if n == 2 {
        Scenario::paper_two_link()
    } else {
        scenario(n)
    }
}

/// Per-cycle compute of one n.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ComputeResult {
    /// Links.
    pub n_links: usize,
    /// Timed cycles (after [`WARMUP_CYCLES`]).
    pub stats: LatencySummary,
    /// Mean of the timed cycles \[ns\].
    pub mean_ns: f64,
    /// Cycles whose estimator input or command was invalid (expected 0).
    pub invalid: u64,
    /// CPU and allocations over all cycles (warm-up included).
    pub cost: Cost,
}

/// Times `cycles` control cycles (estimator step + controller step) of [`scenario`]`(n)`.
pub fn measure(n: usize, cycles: u64) -> Result<ComputeResult> {
    let s = scenario(n);
    let d = Design::new(&s).context("designing the benchmark scenario")?;
    let mut plant = Plant::new(&s);
    let mut est = Estimator::new(&d, &s);
    let mut ctl = Controller::new(&d, true);
    let mut h = Histogram::<u64>::new_with_bounds(1, 1_000_000_000, 3)?;
    let mut u = [0.0; MAX_LINKS];
    let mut y = [0.0; 2 * MAX_LINKS];
    let mut invalid = 0u64;
    let mut max = 0u64;
    let meter = Meter::start();
    for k in 0..cycles {
        y[..2 * n].copy_from_slice(&plant.state()[..2 * n]);
        let t0 = Instant::now();
        let e = est.step(&y[..2 * n], &u[..n]);
        let c = ctl.step(&e.x_tilde, &e.f_hat);
        let dt = t0.elapsed().as_nanos() as u64;
        u = c.u;
        invalid += u64::from(c.invalid_input || y[..2 * n].iter().any(|v| !v.is_finite()));
        if k >= WARMUP_CYCLES.min(cycles / 2) {
            h.saturating_record(dt.max(1));
            max = max.max(dt);
        }
        plant.step(&u[..n]);
    }
    let cost = meter.finish(cycles);
    let mut stats = crate::stats::from_histogram(&h);
    stats.max_ns = max;
    Ok(ComputeResult {
        n_links: n,
        stats,
        mean_ns: h.mean(),
        invalid,
        cost,
    })
}

/// Throughput of the in-process simulator (`arm_control::sim`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SimResult {
    /// Cycles simulated in total.
    pub cycles: u64,
    /// Wall time of all repetitions \[s\].
    pub wall_s: f64,
    /// `cycles / wall_s`.
    pub cycles_per_s: f64,
    /// How often the scenario was run.
    pub repeats: u32,
    /// CPU and allocations (the simulator records every cycle, so it allocates).
    pub cost: Cost,
}

/// Runs the paper scenario for `cycles` cycles in process, repeated until at least
/// `min_s` seconds (and at least once) have passed.
pub fn simulate(cycles: u64, min_s: f64) -> Result<SimResult> {
    let mut s = Scenario::paper_two_link();
    s.timing.duration_s = cycles as f64 / s.timing.rate_hz;
    let d = Design::new(&s).context("designing the paper scenario")?;
    let per_run = s.cycles();
    let meter = Meter::start();
    let t0 = Instant::now();
    let mut repeats = 0u32;
    while repeats == 0 || t0.elapsed().as_secs_f64() < min_s {
        let run = simulate_with(&s, &d, true);
        std::hint::black_box(&run);
        repeats += 1;
    }
    let wall_s = t0.elapsed().as_secs_f64();
    let total = per_run * u64::from(repeats);
    Ok(SimResult {
        cycles: total,
        wall_s,
        cycles_per_s: total as f64 / wall_s,
        repeats,
        cost: meter.finish(total),
    })
}
