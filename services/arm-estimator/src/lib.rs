//! `arm-estimator` as a task: the state observer (eq. 49-51) and NDO (eq. 17-22) of
//! [`arm_control::stack::Estimator`] fed with sensor samples and answering each with a state
//! estimate, as an [`arm_stage::Stage`]. The process (`main.rs`) is this task run by
//! [`arm_stage::stage_main`]; anything else that feeds sensor samples to the estimator
//! (the driver checker) uses the same [`EstimatorTask`].
//!
//! An estimate is never computed from invalid state: when the sensor sample holds a
//! non-finite value, or the estimate itself came out non-finite (the NDO ran away), it is
//! published flagged [`StateEstimate::FLAG_INVALID_INPUT`] with NaN in place of every value,
//! so that no reader takes a held estimate for a fresh one, and it is counted.

pub mod events;

use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result};
use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_control::goal::GOAL_PARAM;
use arm_control::live::{listing, LiveParam};
use arm_control::motion::live::{goal_listing, prepare_goal, previous_goal, AbortCell, Swap};
use arm_control::motion::Tracking;
use arm_control::stack::{Estimate, Estimator};
use arm_schema::Role;
use arm_stage::params::{ParamSet, Prepared};
use arm_stage::records::EstimatorRow;
use arm_stage::Stage;
use events::{EventMsg, EventTx};
use shared_types::motion::MotionEventKind;
use shared_types::{SampleHeader, SensorSample, StateEstimate, MAX_LINKS};
use tracing::{info, warn};

/// The estimator stage: sensor sample in, state estimate out.
#[derive(Debug, Clone)]
pub struct EstimatorTask {
    n: usize,
    est: Estimator,
    /// The estimator as built, for [`Stage::reset`].
    fresh: Estimator,
    /// Estimates published flagged invalid since start (resets included).
    invalid: u64,
    /// Test hook: sensor samples to corrupt before the maths sees them.
    injections: Vec<u64>,
    /// NDO resets (a non-finite state) counted by estimators before the last reset, and the
    /// current estimator's count last logged.
    ndo_resets_before: u64,
    ndo_resets_logged: u64,
    /// What it was built from, where live changes start.
    params: EstimatorParams,
    /// The abort the loop last told its parameter thread of (its cycle).
    told_abort: Option<u64>,
}

/// The estimator's live parameters: the scenario and design it runs (every live parameter
/// is validated on it, so `arm-param` gets the same answer from every stage).
#[derive(Debug, Clone)]
pub struct EstimatorParams {
    scenario: Scenario,
    design: Design,
    /// The motion in force (the scenario's, then with each live goal), which every estimator
    /// it builds observes about.
    tracking: Option<Arc<Tracking>>,
    /// The last live goal's text (empty: none yet).
    goal: String,
    /// Where the loop holds after an abort, and which motion it runs.
    abort: Arc<AbortCell>,
    /// Goal events to `arm/motion` (`None`: not published, e.g. in tests).
    events: Option<EventTx>,
}

/// The estimator of `d` for `s`, observing about `tracking`'s reference if there is one.
fn build(d: &Design, s: &Scenario, tracking: Option<&Arc<Tracking>>) -> Estimator {
    let est = Estimator::new(d, s);
    match tracking {
        Some(t) => est.with_tracking(t.clone()),
        None => est,
    }
}

/// What the estimator's loop swaps in for a live change: the estimator of the new design and
/// a fresh copy of it for [`Stage::reset`], both built off the loop.
// It always travels boxed (the stage's `Tuning` is a `Box` of it), so the variants' sizes
// cost nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum EstimatorTuning {
    /// A new design.
    Design {
        /// The estimator of it.
        est: Estimator,
        /// A fresh copy.
        fresh: Estimator,
    },
    /// A live goal: a new motion.
    Motion(Swap),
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
        let mut out = listing(&self.scenario, &self.design);
        out.push_str(&goal_listing(self.tracking.as_deref(), &self.goal));
        out
    }

    fn prepare(&self, name: &str, value: &str, at_cycle: u64) -> Result<Prepared<Self>, String> {
        if name == GOAL_PARAM {
            let (p, text) = prepare_goal(
                &self.scenario,
                self.tracking.as_deref(),
                &self.abort,
                value,
                at_cycle,
            )?;
            return Ok(Prepared {
                notes: p.description,
                tuning: Box::new(EstimatorTuning::Motion(p.swap)),
                name: GOAL_PARAM.to_owned(),
                previous: previous_goal(&self.goal),
                value: text.clone(),
                exact_cycle: true,
                next: Self {
                    tracking: Some(p.tracking),
                    goal: text,
                    ..self.clone()
                },
            });
        }
        let c = LiveParam::change(&self.scenario, name, value).map_err(|e| e.to_string())?;
        let est = build(&c.design, &c.scenario, self.tracking.as_ref());
        Ok(Prepared {
            notes: new_warnings(&self.design, &c.design),
            tuning: Box::new(EstimatorTuning::Design {
                fresh: est.clone(),
                est,
            }),
            name: c.param.name().to_owned(),
            previous: c.previous,
            value: c.value,
            exact_cycle: false,
            next: Self {
                scenario: c.scenario,
                design: c.design,
                ..self.clone()
            },
        })
    }

    fn refused(&self, name: &str, value: &str, cycle: Option<u64>, why: &str) {
        if name == GOAL_PARAM {
            self.event(MotionEventKind::Refused, cycle.unwrap_or(0), 0, || {
                format!("{value}: {why}")
            });
        }
    }

    fn committed(&self, epoch: u32, at_cycle: u64, name: &str, value: &str) {
        if name == GOAL_PARAM {
            self.event(MotionEventKind::Accepted, at_cycle, epoch, || {
                value.to_owned()
            });
        }
    }

    fn declined(&self, epoch: u32, cycle: u64, name: &str, value: &str, why: &str) {
        if name == GOAL_PARAM {
            self.event(MotionEventKind::Declined, cycle, epoch, || {
                format!("{value}: {why}")
            });
        }
    }
}

impl EstimatorParams {
    fn event(&self, kind: MotionEventKind, cycle: u64, epoch: u32, text: impl FnOnce() -> String) {
        if let Some(tx) = &self.events {
            tx.send(EventMsg::Change {
                kind,
                cycle,
                epoch,
                text: text(),
            });
        }
    }
}

impl EstimatorTask {
    /// The estimator of design `d`, starting from the scenario's x̂(0), holding the set
    /// point (see [`Self::tracking`] for a scenario's motion).
    pub fn new(d: &Design, s: &Scenario) -> Self {
        Self::tracking(d, s, None)
    }

    /// [`Self::new`], observing about the reference of `tracking` (the scenario's motion).
    pub fn tracking(d: &Design, s: &Scenario, tracking: Option<Arc<Tracking>>) -> Self {
        let est = build(d, s, tracking.as_ref());
        Self {
            n: d.n,
            fresh: est.clone(),
            est,
            invalid: 0,
            injections: Vec::new(),
            ndo_resets_before: 0,
            ndo_resets_logged: 0,
            params: EstimatorParams {
                scenario: s.clone(),
                design: d.clone(),
                tracking,
                goal: String::new(),
                abort: AbortCell::shared(),
                events: None,
            },
            told_abort: None,
        }
        .with_generation()
    }

    fn with_generation(self) -> Self {
        let g = self.est.tracking().map_or(0, |t| t.generation());
        self.params.abort.set_generation(g);
        self
    }

    /// Tells the parameter thread of a new abort and the event channel of the cycle's goal
    /// events. Allocation-free (the events' motion is shared, not copied).
    #[inline]
    fn after_watch(&mut self, smp: &SensorSample) {
        let m = self.est.monitor();
        let aborted = m.aborted.map(|a| a.cycle);
        if aborted != self.told_abort {
            self.params.abort.publish(m.aborted.as_ref());
            self.told_abort = aborted;
        }
        if let (Some(tx), Some(t)) = (&self.params.events, self.est.tracking()) {
            for event in m.events() {
                tx.send(EventMsg::Goal {
                    k: smp.header.seq,
                    t_s: smp.sim_time_s,
                    event,
                    tracking: t.clone(),
                });
            }
        }
    }

    /// Publishes the goal events on `domain`'s `arm/motion` (the process does; tests that
    /// run the task in process need not). Announces the scenario's goals as accepted.
    pub fn with_motion_events(mut self, domain: &str) -> Result<Self> {
        let Some(t) = self.params.tracking.clone() else {
            return Ok(self);
        };
        let tx = events::spawn(domain).context("starting the motion event thread")?;
        for g in t.goals() {
            tx.send(EventMsg::Change {
                kind: MotionEventKind::Accepted,
                cycle: (g.planned.start / t.dt()).round() as u64,
                epoch: 0,
                text: format!(
                    "goal {} of the scenario: t = {:.3} .. {:.3} s, to {:?}",
                    g.index, g.planned.start, g.planned.end, g.planned.goal
                ),
            });
        }
        self.params.events = Some(tx);
        Ok(self)
    }

    /// Loads the scenario (`None`: the paper's), designs observer and NDO, logs the design's
    /// warnings: what `arm-estimator --config` does.
    pub fn from_config(config: Option<&Path>) -> Result<Self> {
        let s = Scenario::load(config).context("loading the scenario")?;
        let d = Design::new(&s).context("designing observer and NDO")?;
        for w in &d.warnings {
            warn!("{w}");
        }
        let tracking = Tracking::of_scenario(&s, &d)
            .context("planning the scenario's motion")?
            .map(Arc::new);
        info!(
            n = s.n(),
            c = d.ndo_c,
            goals = tracking.as_ref().map_or(0, |t| t.goals().len()),
            "estimator designed"
        );
        Ok(Self::tracking(&d, &s, tracking))
    }
}

impl EstimatorTask {
    /// Test hook (`--inject-invalid-for-test`): the sensor samples of these cycles reach the
    /// maths with link 1's position NaN, as if the driver had sent it.
    pub fn with_injections(mut self, cycles: Vec<u64>) -> Self {
        self.injections = cycles;
        self
    }
}

/// Parses `--inject-invalid-for-test` entries `nan@CYCLE`.
pub fn parse_injections(items: &[String]) -> Result<Vec<u64>> {
    let parsed = arm_ipc::parse_kind_at_cycle(items, &[("nan", ())]).map_err(anyhow::Error::msg)?;
    Ok(parsed.into_iter().map(|(cycle, ())| cycle).collect())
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
        if self.injections.contains(&smp.header.seq) {
            warn!(
                seq = smp.header.seq,
                "test hook: link 1's position reaches the estimator as NaN"
            );
            y[0] = f64::NAN;
        }
        let e = *self
            .est
            .step_at(smp.header.seq, &y[..2 * n], &smp.applied_torque_nm[..n]);
        self.after_watch(smp);
        // A held estimate (invalid input) or one that came out non-finite: not an estimate.
        let invalid = e.invalid_input
            || e.x_tilde[..4 * n]
                .iter()
                .chain(&e.x_hat[..4 * n])
                .chain(&e.f_hat[..2 * n])
                .any(|v| !v.is_finite());
        let e = if invalid {
            self.invalid += 1;
            Estimate {
                x_tilde: [f64::NAN; 4 * MAX_LINKS],
                x_hat: [f64::NAN; 4 * MAX_LINKS],
                f_hat: [f64::NAN; 2 * MAX_LINKS],
                invalid_input: true,
            }
        } else {
            e
        };
        o.header = SampleHeader::new(n as u32, smp.header.seq);
        o.header.set(StateEstimate::FLAG_INVALID_INPUT, invalid);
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
            invalid: u32::from(invalid),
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
        self.est.clone_from(&self.fresh);
    }

    /// Estimates published flagged invalid: inputs with a non-finite value, and estimates
    /// that came out non-finite.
    fn invalid_inputs(&self) -> u64 {
        self.invalid
    }

    fn counters(&self) -> std::collections::BTreeMap<String, u64> {
        let mut c = std::collections::BTreeMap::from([(
            "ndo_resets".to_owned(),
            self.ndo_resets_before + self.est.ndo_resets(),
        )]);
        if let Some(tx) = &self.params.events {
            // Goal events the channel had no room for (never expected: it holds 256).
            c.insert("motion_events_lost".to_owned(), tx.lost());
        }
        c
    }

    type Params = EstimatorParams;

    fn params(&self) -> EstimatorParams {
        self.params.clone()
    }

    fn retune(&mut self, t: &mut Box<EstimatorTuning>) -> Result<(), &'static str> {
        match &mut **t {
            EstimatorTuning::Design { est, fresh } => {
                est.take_state_from(&self.est);
                std::mem::swap(&mut self.est, est);
                std::mem::swap(&mut self.fresh, fresh);
            }
            EstimatorTuning::Motion(swap) => {
                swap.check(self.est.tracking().map(|t| &**t), self.est.monitor())?;
                let resume = swap.resumes();
                self.est.swap_tracking(&mut swap.next, resume);
                self.fresh.swap_tracking(&mut swap.fresh, false);
                self.params
                    .abort
                    .set_generation(self.est.tracking().map_or(0, |t| t.generation()));
                if resume {
                    self.params.abort.publish(None);
                    self.told_abort = None;
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use arm_control::stack::{Controller, Plant};

    /// Sensor samples of the paper scenario's closed loop (driver, estimator, controller of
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
    fn the_driver_safe_flag_is_forwarded_and_an_invalid_input_flagged_nan_and_counted() {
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
        let n = s.n();
        // Not the last good estimate held as if it were fresh: nothing to compute from.
        for v in [
            &o.link_pos_rad,
            &o.motor_pos_rad,
            &o.link_vel_hat_rad_s,
            &o.motor_vel_hat_rad_s,
            &o.link_pos_hat_rad,
            &o.motor_pos_hat_rad,
            &o.f_hat_link_nm,
            &o.f_hat_motor_nm,
        ] {
            assert!(v[..n].iter().all(|x| x.is_nan()), "{o:?}");
        }
        assert!(row.dq_hat[..2 * n].iter().all(|x| x.is_nan()));
        assert!(good.f_hat_link_nm[..n].iter().all(|x| x.is_finite()));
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
    fn an_estimate_that_comes_out_non_finite_is_flagged_not_published_as_valid() {
        let (s, d) = paper();
        let mut task = EstimatorTask::new(&d, &s);
        let smp = samples(&s, &d, 3);
        let mut o = StateEstimate::default();
        task.step(&smp[0], &mut o);
        // Finite input the maths cannot take: its estimate overflows.
        let mut huge = smp[1];
        huge.link_pos_rad[0] = f64::MAX;
        huge.motor_pos_rad[0] = -f64::MAX;
        task.step(&huge, &mut o);
        assert!(o.header.has(StateEstimate::FLAG_INVALID_INPUT), "{o:?}");
        assert!(o.f_hat_link_nm[0].is_nan());
        assert_eq!(task.invalid_inputs(), 1);
    }

    #[test]
    fn the_test_hook_corrupts_the_input_of_its_cycles_only() {
        let (s, d) = paper();
        assert_eq!(
            parse_injections(&["nan@2".into(), "nan@5".into()]).unwrap(),
            [2, 5]
        );
        assert!(parse_injections(&["inf@2".into()]).is_err());
        assert!(parse_injections(&["nan@x".into()]).is_err());
        let mut task = EstimatorTask::new(&d, &s).with_injections(vec![2]);
        let flagged: Vec<bool> = samples(&s, &d, 4)
            .iter()
            .map(|x| {
                let mut o = StateEstimate::default();
                task.step(x, &mut o);
                o.header.has(StateEstimate::FLAG_INVALID_INPUT)
            })
            .collect();
        assert_eq!(flagged, [false, false, true, false]);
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
