//! In-process closed-loop simulator: the reference every multi-process run is compared with.
//!
//! Cycle k (t_k = k dt): the plant's measurement y_k = [q_L; q_a](t_k) (what its encoders
//! report, [`Plant::measure`]) → estimator (with the torque commanded over the previous period)
//! → controller → u_k, delivered by the plant's actuator over [t_k, t_{k+1}). The service
//! processes run the same sequence over shared memory.

use crate::config::Scenario;
use crate::design::{Design, DesignError};
use crate::motion::{MotionError, Tracking};
use crate::record::{CycleRecord, RunRecord};
use crate::stack::{Controller, Estimator, Plant};
use shared_types::MAX_LINKS;
use std::sync::Arc;

/// Fills the plant-side fields of a record: t, seq, the *measured* positions (what the
/// simulated driver publishes and logs, so a multi-process run writes the same run.csv), the
/// exact speeds and the true disturbance (applied profile minus friction).
pub fn plant_fields(plant: &Plant, r: &mut CycleRecord) {
    let n = plant.n();
    let x = plant.state();
    r.seq = plant.cycle();
    r.t = plant.time();
    let mut y = [0.0; 2 * MAX_LINKS];
    plant.measure(&mut y);
    r.q_l[..n].copy_from_slice(&y[..n]);
    r.q_a[..n].copy_from_slice(&y[n..2 * n]);
    r.dq_l[..n].copy_from_slice(&x[2 * n..3 * n]);
    r.dq_a[..n].copy_from_slice(&x[3 * n..4 * n]);
    let mut f = [0.0; 2 * MAX_LINKS];
    plant.disturbance(&mut f);
    r.f_l[..n].copy_from_slice(&f[..n]);
    r.f_a[..n].copy_from_slice(&f[n..2 * n]);
}

/// Why a scenario cannot be simulated.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// Its design failed.
    #[error(transparent)]
    Design(#[from] DesignError),
    /// Its motion was refused.
    #[error(transparent)]
    Motion(#[from] MotionError),
}

/// Runs the scenario with NDO compensation on or off (the NDO runs and reports either way).
pub fn simulate(s: &Scenario, ndo: bool) -> Result<RunRecord, SimError> {
    let d = Design::new(s)?;
    let tracking = Tracking::of_scenario(s, &d)?.map(Arc::new);
    Ok(simulate_tracking(s, &d, tracking, ndo))
}

/// Runs the scenario on an existing design, without its motion.
pub fn simulate_with(s: &Scenario, d: &Design, ndo: bool) -> RunRecord {
    simulate_tracking(s, d, None, ndo)
}

/// Runs the scenario on an existing design and its motion (`None`: holding the set point).
pub fn simulate_tracking(
    s: &Scenario,
    d: &Design,
    tracking: Option<Arc<Tracking>>,
    ndo: bool,
) -> RunRecord {
    let n = s.n();
    let mut plant = Plant::new(s);
    let mut est = Estimator::new(d, s);
    let mut ctl = Controller::new(d, ndo);
    let reference = tracking.is_some();
    if let Some(t) = tracking {
        est = est.with_tracking(t.clone());
        ctl = ctl.with_tracking(t);
    }
    let cycles = s.cycles();
    let mut records = Vec::with_capacity(cycles as usize);
    let mut u_prev = [0.0; MAX_LINKS];
    for _ in 0..cycles {
        let mut r = CycleRecord::default();
        plant_fields(&plant, &mut r);
        // The estimator sees what the record logs: the measured positions.
        let mut y = [0.0; 2 * MAX_LINKS];
        y[..n].copy_from_slice(&r.q_l[..n]);
        y[n..2 * n].copy_from_slice(&r.q_a[..n]);
        let k = plant.cycle();
        let e = est.step_at(k, &y[..2 * n], &u_prev[..n]);
        r.dq_l_hat[..n].copy_from_slice(&e.x_tilde[2 * n..3 * n]);
        r.dq_a_hat[..n].copy_from_slice(&e.x_tilde[3 * n..4 * n]);
        r.fhat_l[..n].copy_from_slice(&e.f_hat[..n]);
        r.fhat_a[..n].copy_from_slice(&e.f_hat[n..2 * n]);
        let c = *ctl.step_at(k, &e.x_tilde, &e.f_hat);
        r.u[..n].copy_from_slice(&c.u[..n]);
        if reference {
            for j in 0..n {
                r.qd[j] = ctl.reference().r.q[j][0];
            }
        }
        plant.step(&c.u[..n]);
        // What the drive reports it applied (its own torque limit), as the driver SDK does.
        plant.accepted_torque(&c.u[..n], &mut u_prev[..n]);
        records.push(r);
    }
    RunRecord {
        n,
        rate_hz: s.timing.rate_hz,
        ndo,
        reference,
        records,
    }
}
