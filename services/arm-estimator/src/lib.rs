//! `arm-estimator` as a task: the state observer (eq. 49-51) and NDO (eq. 17-22) of
//! [`arm_control::stack::Estimator`] fed with sensor samples and answering each with a state
//! estimate, as an [`arm_service::Stage`]. The process (`main.rs`) is this task run by
//! [`arm_service::stage_main`]; anything else that feeds sensor samples to the estimator
//! (the driver checker) uses the same [`EstimatorTask`].

use std::path::Path;

use anyhow::{Context, Result};
use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_control::live::{listing, LiveParam};
use arm_control::stack::Estimator;
use arm_schema::Role;
use arm_service::params::{ParamSet, Prepared};
use arm_service::records::EstimatorRow;
use arm_service::Stage;
use shared_types::{SampleHeader, SensorSample, StateEstimate, MAX_LINKS};
use tracing::{info, warn};

/// The estimator stage: sensor sample in, state estimate out.
#[derive(Debug, Clone)]
pub struct EstimatorTask {
    n: usize,
    est: Estimator,
    /// The estimator as built, for [`Stage::reset`].
    fresh: Estimator,
    /// Invalid inputs counted by estimators before the last reset.
    invalid_before: u64,
    /// NDO resets (a non-finite state) counted by estimators before the last reset, and the
    /// current estimator's count last logged.
    ndo_resets_before: u64,
    ndo_resets_logged: u64,
    /// What it was built from, where live changes start.
    params: EstimatorParams,
}

/// The estimator's live parameters: the scenario and design it runs (every live parameter
/// is validated on it, so `arm-param` gets the same answer from every stage).
#[derive(Debug, Clone)]
pub struct EstimatorParams {
    scenario: Scenario,
    design: Design,
}

/// What the estimator's loop swaps in for a live change: the estimator of the new design and
/// a fresh copy of it for [`Stage::reset`], both built off the loop.
#[derive(Debug)]
pub struct EstimatorTuning {
    est: Estimator,
    fresh: Estimator,
}

/// Warnings of `new` that `old` did not have (a gain below the paper's bound, say).
pub fn new_warnings(old: &Design, new: &Design) -> String {
    new.warnings
        .iter()
        .filter(|w| !old.warnings.contains(w))
        .cloned()
        .collect::<Vec<_>>()
        .join("; ")
}

impl ParamSet for EstimatorParams {
    type Tuning = Box<EstimatorTuning>;

    fn listing(&self) -> String {
        listing(&self.scenario, &self.design)
    }

    fn prepare(&self, name: &str, value: &str) -> Result<Prepared<Self>, String> {
        let c = LiveParam::change(&self.scenario, name, value).map_err(|e| e.to_string())?;
        let est = Estimator::new(&c.design, &c.scenario);
        Ok(Prepared {
            notes: new_warnings(&self.design, &c.design),
            tuning: Box::new(EstimatorTuning {
                fresh: est.clone(),
                est,
            }),
            name: c.param.name().to_owned(),
            previous: c.previous,
            value: c.value,
            next: Self {
                scenario: c.scenario,
                design: c.design,
            },
        })
    }
}

impl EstimatorTask {
    /// The estimator of design `d`, starting from the scenario's x̂(0).
    pub fn new(d: &Design, s: &Scenario) -> Self {
        let est = Estimator::new(d, s);
        Self {
            n: d.n,
            fresh: est.clone(),
            est,
            invalid_before: 0,
            ndo_resets_before: 0,
            ndo_resets_logged: 0,
            params: EstimatorParams {
                scenario: s.clone(),
                design: d.clone(),
            },
        }
    }

    /// Loads the scenario (`None`: the paper's), designs observer and NDO, logs the design's
    /// warnings: what `arm-estimator --config` does.
    pub fn from_config(config: Option<&Path>) -> Result<Self> {
        let s = Scenario::load(config).context("loading the scenario")?;
        let d = Design::new(&s).context("designing observer and NDO")?;
        for w in &d.warnings {
            warn!("{w}");
        }
        info!(n = s.n(), c = d.ndo_c, "estimator designed");
        Ok(Self::new(&d, &s))
    }
}

impl Stage for EstimatorTask {
    type Input = SensorSample;
    type Output = StateEstimate;
    type Row = EstimatorRow;
    const ROLE: Role = Role::Estimator;
    const UPSTREAM: Role = Role::Driver;
    const INPUT_NAME: &'static str = "sensor samples";

    fn n(&self) -> usize {
        self.n
    }

    fn is_final(input: &SensorSample) -> bool {
        input.header.has(SensorSample::FLAG_STOPPING)
    }

    fn step(&mut self, smp: &SensorSample, o: &mut StateEstimate) -> EstimatorRow {
        let n = self.n;
        // The maths takes y = [q_L; q_a] contiguous; the sample has them apart.
        let mut y = [0.0; 2 * MAX_LINKS];
        y[..n].copy_from_slice(&smp.link_pos_rad[..n]);
        y[n..2 * n].copy_from_slice(&smp.motor_pos_rad[..n]);
        let e = self.est.step(&y[..2 * n], &smp.applied_torque_nm[..n]);
        o.header = SampleHeader::new(n as u32, smp.header.seq);
        o.header
            .set(StateEstimate::FLAG_INVALID_INPUT, e.invalid_input);
        o.header.set(
            StateEstimate::FLAG_DRIVER_SAFE,
            smp.header.has(SensorSample::FLAG_SAFE_STATE),
        );
        o.sim_time_s = smp.sim_time_s;
        o.t_sensor_publish_ns = smp.t_publish_ns;
        o.link_pos_rad[..n].copy_from_slice(&e.x_tilde[..n]);
        o.motor_pos_rad[..n].copy_from_slice(&e.x_tilde[n..2 * n]);
        o.link_vel_hat_rad_s[..n].copy_from_slice(&e.x_tilde[2 * n..3 * n]);
        o.motor_vel_hat_rad_s[..n].copy_from_slice(&e.x_tilde[3 * n..4 * n]);
        o.link_pos_hat_rad[..n].copy_from_slice(&e.x_hat[..n]);
        o.motor_pos_hat_rad[..n].copy_from_slice(&e.x_hat[n..2 * n]);
        o.f_hat_link_nm[..n].copy_from_slice(&e.f_hat[..n]);
        o.f_hat_motor_nm[..n].copy_from_slice(&e.f_hat[n..2 * n]);
        let mut row = EstimatorRow {
            n: n as u32,
            seq: smp.header.seq,
            dq_hat: [0.0; 2 * MAX_LINKS],
            f_hat: [0.0; 2 * MAX_LINKS],
            compute_ns: 0,
            invalid: u32::from(e.invalid_input),
        };
        row.dq_hat[..2 * n].copy_from_slice(&e.x_tilde[2 * n..4 * n]);
        row.f_hat[..2 * n].copy_from_slice(&e.f_hat[..2 * n]);
        let resets = self.est.ndo_resets();
        if resets != self.ndo_resets_logged {
            // Rare (a fault): the log line's cost is paid only then.
            self.ndo_resets_logged = resets;
            warn!(
                seq = smp.header.seq,
                resets, "the NDO's state went non-finite and was reset to f_hat = 0"
            );
        }
        row
    }

    fn reset(&mut self) {
        self.ndo_resets_before += self.est.ndo_resets();
        self.ndo_resets_logged = 0;
        self.invalid_before += self.est.invalid_inputs;
        self.est.clone_from(&self.fresh);
    }

    fn invalid_inputs(&self) -> u64 {
        self.invalid_before + self.est.invalid_inputs
    }

    fn counters(&self) -> std::collections::BTreeMap<String, u64> {
        std::collections::BTreeMap::from([(
            "ndo_resets".to_owned(),
            self.ndo_resets_before + self.est.ndo_resets(),
        )])
    }

    type Params = EstimatorParams;

    fn params(&self) -> EstimatorParams {
        self.params.clone()
    }

    fn retune(&mut self, t: &mut Box<EstimatorTuning>) {
        t.est.take_state_from(&self.est);
        std::mem::swap(&mut self.est, &mut t.est);
        std::mem::swap(&mut self.fresh, &mut t.fresh);
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use arm_control::stack::{Controller, Plant};

    /// Sensor samples of the paper scenario's closed loop (plant, estimator, controller of
    /// arm-control run in process), `count` of them.
    fn samples(s: &Scenario, d: &Design, count: u64) -> Vec<SensorSample> {
        let n = s.n();
        let mut plant = Plant::new(s);
        let mut est = Estimator::new(d, s);
        let mut ctl = Controller::new(d, true);
        let mut u = [0.0; MAX_LINKS];
        let mut out = Vec::new();
        for k in 0..count {
            let x = plant.state();
            let mut smp = SensorSample {
                header: SampleHeader::new(n as u32, k),
                sim_time_s: plant.time(),
                ..SensorSample::default()
            };
            smp.link_pos_rad[..n].copy_from_slice(&x[..n]);
            smp.motor_pos_rad[..n].copy_from_slice(&x[n..2 * n]);
            smp.applied_torque_nm[..n].copy_from_slice(&u[..n]);
            out.push(smp);
            let mut y = [0.0; 2 * MAX_LINKS];
            y[..2 * n].copy_from_slice(&x[..2 * n]);
            let e = *est.step(&y[..2 * n], &u[..n]);
            u = ctl.step(&e.x_tilde[..4 * n], &e.f_hat[..2 * n]).u;
            plant.step(&u[..n]);
        }
        out
    }

    fn paper() -> (Scenario, Design) {
        let s = Scenario::paper_two_link();
        let d = Design::new(&s).unwrap();
        (s, d)
    }

    fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn a_step_gives_bit_for_bit_what_the_arm_control_estimator_gives() {
        let (s, d) = paper();
        let n = s.n();
        let mut task = EstimatorTask::new(&d, &s);
        let mut direct = Estimator::new(&d, &s);
        let mut moved = false;
        for smp in samples(&s, &d, 300) {
            let mut o = StateEstimate::default();
            let row = task.step(&smp, &mut o);
            let mut y = [0.0; 2 * MAX_LINKS];
            y[..n].copy_from_slice(&smp.link_pos_rad[..n]);
            y[n..2 * n].copy_from_slice(&smp.motor_pos_rad[..n]);
            let e = direct.step(&y[..2 * n], &smp.applied_torque_nm[..n]);
            let x = &e.x_tilde;
            assert_eq!(o.header.seq, smp.header.seq);
            assert_eq!(o.header.n_links, n as u32);
            assert_eq!(o.header.flags, 0);
            assert_eq!(o.sim_time_s.to_bits(), smp.sim_time_s.to_bits());
            assert_eq!(bits(&o.link_pos_rad[..n]), bits(&x[..n]));
            assert_eq!(bits(&o.motor_pos_rad[..n]), bits(&x[n..2 * n]));
            assert_eq!(bits(&o.link_vel_hat_rad_s[..n]), bits(&x[2 * n..3 * n]));
            assert_eq!(bits(&o.motor_vel_hat_rad_s[..n]), bits(&x[3 * n..4 * n]));
            assert_eq!(bits(&o.link_pos_hat_rad[..n]), bits(&e.x_hat[..n]));
            assert_eq!(bits(&o.motor_pos_hat_rad[..n]), bits(&e.x_hat[n..2 * n]));
            assert_eq!(bits(&o.f_hat_link_nm[..n]), bits(&e.f_hat[..n]));
            assert_eq!(bits(&o.f_hat_motor_nm[..n]), bits(&e.f_hat[n..2 * n]));
            assert!(
                o.link_pos_rad[n..].iter().all(|v| *v == 0.0),
                "unused entries 0"
            );
            assert_eq!(bits(&row.dq_hat[..2 * n]), bits(&x[2 * n..4 * n]));
            assert_eq!(bits(&row.f_hat[..2 * n]), bits(&e.f_hat[..2 * n]));
            assert_eq!(
                (row.seq, row.invalid, row.compute_ns),
                (smp.header.seq, 0, 0)
            );
            moved |= o.f_hat_link_nm[0] != 0.0 && o.link_vel_hat_rad_s[0] != 0.0;
        }
        assert!(
            moved,
            "the estimates moved: the comparison compared something"
        );
    }

    #[test]
    fn the_driver_safe_flag_is_forwarded_and_an_invalid_input_held_flagged_and_counted() {
        let (s, d) = paper();
        let mut task = EstimatorTask::new(&d, &s);
        let smp = samples(&s, &d, 3);
        let mut good = StateEstimate::default();
        task.step(&smp[0], &mut good);
        let mut bad = smp[1];
        bad.link_pos_rad[1] = f64::NAN;
        bad.header.set(SensorSample::FLAG_SAFE_STATE, true);
        let mut o = StateEstimate::default();
        let row = task.step(&bad, &mut o);
        assert!(o.header.has(StateEstimate::FLAG_INVALID_INPUT));
        assert!(o.header.has(StateEstimate::FLAG_DRIVER_SAFE));
        assert_eq!(row.invalid, 1);
        assert_eq!(o.header.seq, 1);
        assert_eq!(bits(&o.f_hat_link_nm), bits(&good.f_hat_link_nm), "held");
        assert_eq!(task.invalid_inputs(), 1);
        let mut o = StateEstimate::default();
        task.step(&smp[2], &mut o);
        assert_eq!(o.header.flags, 0);
        assert_eq!(task.invalid_inputs(), 1);
    }

    #[test]
    fn reset_starts_over_like_a_new_task_and_keeps_counting_invalid_inputs() {
        let (s, d) = paper();
        let smp = samples(&s, &d, 200);
        let mut task = EstimatorTask::new(&d, &s);
        let mut nan = smp[0];
        nan.motor_pos_rad[0] = f64::INFINITY;
        let mut o = StateEstimate::default();
        task.step(&nan, &mut o);
        for x in &smp[..150] {
            task.step(x, &mut o);
        }
        task.reset();
        let mut fresh = EstimatorTask::new(&d, &s);
        for x in &smp[..50] {
            let (mut a, mut b) = (StateEstimate::default(), StateEstimate::default());
            task.step(x, &mut a);
            fresh.step(x, &mut b);
            assert_eq!(a, b, "seq {}", x.header.seq);
        }
        assert_eq!(task.invalid_inputs(), 1);
    }

    #[test]
    fn only_the_final_sample_is_final() {
        let mut s = SensorSample::default();
        assert!(!EstimatorTask::is_final(&s));
        s.header.set(SensorSample::FLAG_SAFE_STATE, true);
        assert!(!EstimatorTask::is_final(&s));
        s.header.set(SensorSample::FLAG_STOPPING, true);
        assert!(EstimatorTask::is_final(&s));
    }
}
