//! `arm-controller` as a task: LQR state feedback (eq. 45-50) plus NDO compensation
//! u = u_c − f̂1 − f̂2 (eq. 19) of [`arm_control::stack::Controller`] fed with state estimates
//! and answering each with a torque command, as an [`arm_stage::Stage`]. The process
//! (`main.rs`) is this task run by [`arm_stage::stage_main`]; anything else that turns
//! estimates into commands (the driver checker) uses the same [`ControllerTask`].
//!
//! A command is never computed from invalid state: an estimate flagged
//! [`StateEstimate::FLAG_INVALID_INPUT`], or one holding a non-finite value, is answered with a
//! command flagged [`TorqueCommand::FLAG_INVALID_INPUT`] whose torques are NaN (never the last
//! good torque held as if fresh), and counted. A driver takes it for no command.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_control::goal::GOAL_PARAM;
use arm_control::live::{listing, LiveParam};
use arm_control::motion::live::{goal_listing, prepare_goal, previous_goal, AbortCell, Swap};
use arm_control::motion::Tracking;
use arm_control::stack::Controller;
use arm_schema::Role;
use arm_stage::params::{ParamSet, Prepared};
use arm_stage::records::ControllerRow;
use arm_stage::Stage;
use shared_types::{SampleHeader, StateEstimate, TorqueCommand, MAX_LINKS};
use std::sync::Arc;
use tracing::{info, warn};

/// NDO compensation switch (`--ndo on|off`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum OnOff {
    /// Compensation on.
    On,
    /// Compensation off (LQR only).
    Off,
}

/// The controller's own command-line options (`#[command(flatten)]` into `arm-controller`'s).
#[derive(Debug, Clone, Default, PartialEq, Eq, clap::Args)]
pub struct ControllerOptions {
    /// NDO compensation (eq. 19); default: the scenario's `ndo.compensation`.
    #[arg(long, value_enum)]
    pub ndo: Option<OnOff>,
    /// Ask the driver to leave its safe state: while estimates say the driver is safe, flag
    /// the commands `REARM`. For a controller (re)joining a running driver; an explicit
    /// operator decision, never the default.
    #[arg(long)]
    pub rearm: bool,
    /// Test hook: replace the torque of joint 1 at these cycles, `KIND@CYCLE` with KIND
    /// `nan`, `inf` or `big` (1e9 N m), comma-separated, to exercise the driver's refusal.
    #[arg(long, hide = true, value_delimiter = ',')]
    pub inject_invalid_for_test: Vec<String>,
}

/// A test hook's replacement of joint 1's torque at one cycle (`--inject-invalid-for-test`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Injection {
    /// Sequence number of the command to change.
    pub cycle: u64,
    /// Torque sent instead \[N m\] (NaN, inf or 1e9).
    pub torque_nm: f64,
}

/// Parses `--inject-invalid-for-test` entries `KIND@CYCLE`, KIND `nan`, `inf` or `big`.
pub fn parse_injections(items: &[String]) -> Result<Vec<Injection>> {
    let kinds = [("nan", f64::NAN), ("inf", f64::INFINITY), ("big", 1e9)];
    let parsed = arm_ipc::parse_kind_at_cycle(items, &kinds).map_err(anyhow::Error::msg)?;
    Ok(parsed
        .into_iter()
        .map(|(cycle, torque_nm)| Injection { cycle, torque_nm })
        .collect())
}

/// The controller stage: state estimate in, torque command out.
#[derive(Debug, Clone)]
pub struct ControllerTask {
    n: usize,
    ctl: Controller,
    /// The controller as built, for [`Stage::reset`].
    fresh: Controller,
    /// Commands published flagged invalid since start (resets included).
    invalid: u64,
    rearm: bool,
    rearm_requests: u64,
    injections: Vec<Injection>,
    /// What it was built from, where live changes start.
    params: ControllerParams,
    /// The set point, logged as the reference when there is no motion.
    setpoint: [f64; MAX_LINKS],
    /// The abort the loop last told its parameter thread of (its cycle).
    told_abort: Option<u64>,
}

/// The controller's live parameters: the scenario (with the compensation setting it runs)
/// and design.
#[derive(Debug, Clone)]
pub struct ControllerParams {
    scenario: Scenario,
    design: Design,
    /// The motion in force, which every controller it builds tracks.
    tracking: Option<Arc<Tracking>>,
    /// The last live goal's text (empty: none yet).
    goal: String,
    /// Where the loop holds after an abort, and which motion it runs.
    abort: Arc<AbortCell>,
}

/// The controller of `d`, tracking `tracking`'s reference if there is one.
fn build(d: &Design, compensation: bool, tracking: Option<&Arc<Tracking>>) -> Controller {
    let ctl = Controller::new(d, compensation);
    match tracking {
        Some(t) => ctl.with_tracking(t.clone()),
        None => ctl,
    }
}

/// What the controller's loop swaps in for a live change: the controller of the new design
/// and a fresh copy for [`Stage::reset`], built off the loop.
// It always travels boxed (the stage's `Tuning` is a `Box` of it), so the variants' sizes
// cost nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum ControllerTuning {
    /// A new design.
    Design {
        /// The controller of it.
        ctl: Controller,
        /// A fresh copy.
        fresh: Controller,
    },
    /// A live goal: a new motion.
    Motion(Swap),
}

impl ParamSet for ControllerParams {
    type Tuning = Box<ControllerTuning>;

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
                tuning: Box::new(ControllerTuning::Motion(p.swap)),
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
        let ctl = build(
            &c.design,
            c.scenario.ndo.compensation,
            self.tracking.as_ref(),
        );
        Ok(Prepared {
            notes: String::new(),
            tuning: Box::new(ControllerTuning::Design {
                fresh: ctl.clone(),
                ctl,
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
}

impl ControllerTask {
    /// The controller of design `d` for scenario `s`. `compensation`: subtract the NDO's
    /// estimate (eq. 19; overrides the scenario's). `rearm`: flag commands `REARM` while
    /// estimates say the driver is in its safe state. `injections`: test hook, torques to
    /// send instead at given cycles (normally empty).
    pub fn new(
        s: &Scenario,
        d: &Design,
        compensation: bool,
        rearm: bool,
        injections: Vec<Injection>,
    ) -> Self {
        Self::tracking(s, d, None, compensation, rearm, injections)
    }

    /// [`Self::new`], tracking the reference of `tracking` (the scenario's motion).
    pub fn tracking(
        s: &Scenario,
        d: &Design,
        tracking: Option<Arc<Tracking>>,
        compensation: bool,
        rearm: bool,
        injections: Vec<Injection>,
    ) -> Self {
        let ctl = build(d, compensation, tracking.as_ref());
        let mut setpoint = [0.0; MAX_LINKS];
        setpoint[..d.n].copy_from_slice(&d.x_op[..d.n]);
        let mut scenario = s.clone();
        scenario.ndo.compensation = compensation;
        Self {
            n: d.n,
            fresh: ctl.clone(),
            ctl,
            invalid: 0,
            rearm,
            rearm_requests: 0,
            injections,
            params: ControllerParams {
                scenario,
                design: d.clone(),
                tracking,
                goal: String::new(),
                abort: AbortCell::shared(),
            },
            setpoint,
            told_abort: None,
        }
        .with_generation()
    }

    fn with_generation(self) -> Self {
        let g = self.params.tracking.as_ref().map_or(0, |t| t.generation());
        self.params.abort.set_generation(g);
        self
    }

    /// Loads the scenario (`None`: the paper's) and designs the LQR, with `options` (`--ndo`
    /// overrides the scenario's `ndo.compensation`): what `arm-controller --config` does.
    pub fn from_config(config: Option<&Path>, options: &ControllerOptions) -> Result<Self> {
        let s = Scenario::load(config).context("loading the scenario")?;
        let d = Design::new(&s).context("designing the LQR controller")?;
        let compensation = options.ndo.map_or(s.ndo.compensation, |v| v == OnOff::On);
        let injections = parse_injections(&options.inject_invalid_for_test)?;
        let rearm = options.rearm;
        let tracking = Tracking::of_scenario(&s, &d)
            .context("planning the scenario's motion")?
            .map(Arc::new);
        info!(
            n = s.n(),
            compensation,
            rearm,
            goals = tracking.as_ref().map_or(0, |t| t.goals().len()),
            "controller designed"
        );
        Ok(Self::tracking(
            &s,
            &d,
            tracking,
            compensation,
            rearm,
            injections,
        ))
    }

    /// Whether the NDO compensation is on.
    pub fn compensation(&self) -> bool {
        self.ctl.compensation
    }

    /// Commands flagged `REARM` so far.
    pub fn rearm_requests(&self) -> u64 {
        self.rearm_requests
    }
}

impl Stage for ControllerTask {
    type Input = StateEstimate;
    type Output = TorqueCommand;
    type Row = ControllerRow;
    const ROLE: Role = Role::Controller;
    const UPSTREAM: Role = Role::Estimator;
    const INPUT_NAME: &'static str = "estimates";

    fn n(&self) -> usize {
        self.n
    }

    fn step(&mut self, e: &StateEstimate, o: &mut TorqueCommand) -> ControllerRow {
        let n = self.n;
        let k = e.header.seq;
        // The maths takes x̃ and f̂ contiguous; the sample has their parts apart.
        let mut x_tilde = [0.0; 4 * MAX_LINKS];
        x_tilde[..n].copy_from_slice(&e.link_pos_rad[..n]);
        x_tilde[n..2 * n].copy_from_slice(&e.motor_pos_rad[..n]);
        x_tilde[2 * n..3 * n].copy_from_slice(&e.link_vel_hat_rad_s[..n]);
        x_tilde[3 * n..4 * n].copy_from_slice(&e.motor_vel_hat_rad_s[..n]);
        let mut f_hat = [0.0; 2 * MAX_LINKS];
        f_hat[..n].copy_from_slice(&e.f_hat_link_nm[..n]);
        f_hat[n..2 * n].copy_from_slice(&e.f_hat_motor_nm[..n]);
        // A flagged estimate is not computed with at all; the maths refuses a non-finite one
        // (and would hold its last command), and an overflow shows in the result.
        let invalid = e.header.has(StateEstimate::FLAG_INVALID_INPUT) || {
            let c = self.ctl.step_at(k, &x_tilde[..4 * n], &f_hat[..2 * n]);
            o.torque_nm[..n].copy_from_slice(&c.u[..n]);
            o.u_c_nm[..n].copy_from_slice(&c.u_c[..n]);
            c.invalid_input || c.u[..n].iter().chain(&c.u_c[..n]).any(|v| !v.is_finite())
        };
        let aborted = self.ctl.monitor().aborted.map(|a| a.cycle);
        if aborted != self.told_abort {
            self.params
                .abort
                .publish(self.ctl.monitor().aborted.as_ref());
            self.told_abort = aborted;
        }
        if invalid {
            self.invalid += 1;
            o.torque_nm[..n].fill(f64::NAN);
            o.u_c_nm[..n].fill(f64::NAN);
        } else if let Some(i) = self.injections.iter().find(|i| i.cycle == k) {
            warn!(
                seq = k,
                value = i.torque_nm,
                "test hook: sending an invalid torque"
            );
            o.torque_nm[0] = i.torque_nm;
        }
        let rearm = self.rearm && !invalid && e.header.has(StateEstimate::FLAG_DRIVER_SAFE);
        if rearm {
            self.rearm_requests += 1;
            if self.rearm_requests == 1 {
                info!(seq = k, "driver in its safe state: requesting a re-arm");
            }
        }
        o.header = SampleHeader::new(n as u32, k);
        o.header.set(TorqueCommand::FLAG_REARM, rearm);
        o.header
            .set(TorqueCommand::FLAG_COMPENSATION_ON, self.ctl.compensation);
        o.header.set(TorqueCommand::FLAG_INVALID_INPUT, invalid);
        o.sim_time_s = e.sim_time_s;
        o.t_sensor_publish_ns = e.t_sensor_publish_ns;
        o.t_est_receive_ns = e.t_receive_ns;
        o.t_est_publish_ns = e.t_publish_ns;
        let mut row = ControllerRow {
            n: n as u32,
            seq: k,
            u: [0.0; MAX_LINKS],
            u_c: [0.0; MAX_LINKS],
            qd: self.setpoint,
            compute_ns: 0,
        };
        if self.ctl.is_tracking() {
            for j in 0..n {
                row.qd[j] = self.ctl.reference().r.q[j][0];
            }
        }
        o.reference_rad[..n].copy_from_slice(&row.qd[..n]);
        row.u[..n].copy_from_slice(&o.torque_nm[..n]);
        row.u_c[..n].copy_from_slice(&o.u_c_nm[..n]);
        row
    }

    fn reset(&mut self) {
        self.ctl.clone_from(&self.fresh);
    }

    /// Commands published flagged invalid: answers to flagged or non-finite estimates.
    fn invalid_inputs(&self) -> u64 {
        self.invalid
    }

    fn counters(&self) -> BTreeMap<String, u64> {
        BTreeMap::from([
            ("compensation".to_owned(), u64::from(self.ctl.compensation)),
            ("rearm_requests".to_owned(), self.rearm_requests),
        ])
    }

    type Params = ControllerParams;

    fn params(&self) -> ControllerParams {
        self.params.clone()
    }

    fn retune(&mut self, t: &mut Box<ControllerTuning>) -> Result<(), &'static str> {
        match &mut **t {
            ControllerTuning::Design { ctl, fresh } => {
                ctl.take_state_from(&self.ctl);
                std::mem::swap(&mut self.ctl, ctl);
                std::mem::swap(&mut self.fresh, fresh);
            }
            ControllerTuning::Motion(swap) => {
                swap.check(self.ctl.tracking().map(|t| &**t), self.ctl.monitor())?;
                let resume = swap.resumes();
                self.ctl.swap_tracking(&mut swap.next, resume);
                self.fresh.swap_tracking(&mut swap.fresh, false);
                self.params
                    .abort
                    .set_generation(self.ctl.tracking().map_or(0, |t| t.generation()));
                if resume {
                    self.params.abort.publish(None);
                    self.told_abort = None;
                }
            }
        }
        Ok(())
    }

    /// The controller changes with the estimator: at the first estimate computed with a
    /// change, so both stages switch at the same cycle.
    fn upstream_epoch(e: &StateEstimate) -> Option<u32> {
        Some(e.header.param_epoch)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn paper() -> Design {
        Design::new(&Scenario::paper_two_link()).unwrap()
    }

    /// Estimates spread around the operating point, with some disturbance estimate.
    fn estimates(n: usize, count: u64) -> Vec<StateEstimate> {
        (0..count)
            .map(|k| {
                let v = |i: usize, scale: f64| ((k as f64 + 1.0) * (i as f64 + 1.3)).sin() * scale;
                let mut e = StateEstimate {
                    header: SampleHeader::new(n as u32, k),
                    sim_time_s: k as f64 * 1e-3,
                    t_sensor_publish_ns: 10 + k,
                    t_receive_ns: 20 + k,
                    t_publish_ns: 30 + k,
                    ..StateEstimate::default()
                };
                for i in 0..n {
                    e.link_pos_rad[i] = v(i, 1.0);
                    e.motor_pos_rad[i] = v(i + 2, 1.0);
                    e.link_vel_hat_rad_s[i] = v(i + 4, 3.0);
                    e.motor_vel_hat_rad_s[i] = v(i + 6, 3.0);
                    e.f_hat_link_nm[i] = v(i + 8, 5.0);
                    e.f_hat_motor_nm[i] = v(i + 10, 0.5);
                }
                e
            })
            .collect()
    }

    fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn a_step_gives_bit_for_bit_what_the_arm_control_controller_gives() {
        let d = paper();
        let n = d.n;
        for compensation in [true, false] {
            let mut task = ControllerTask::new(
                &Scenario::paper_two_link(),
                &d,
                compensation,
                false,
                Vec::new(),
            );
            let mut direct = Controller::new(&d, compensation);
            for e in estimates(n, 50) {
                let mut o = TorqueCommand::default();
                let row = task.step(&e, &mut o);
                let mut x = [0.0; 4 * MAX_LINKS];
                for i in 0..n {
                    x[i] = e.link_pos_rad[i];
                    x[n + i] = e.motor_pos_rad[i];
                    x[2 * n + i] = e.link_vel_hat_rad_s[i];
                    x[3 * n + i] = e.motor_vel_hat_rad_s[i];
                }
                let mut f = [0.0; 2 * MAX_LINKS];
                f[..n].copy_from_slice(&e.f_hat_link_nm[..n]);
                f[n..2 * n].copy_from_slice(&e.f_hat_motor_nm[..n]);
                let c = direct.step(&x[..4 * n], &f[..2 * n]);
                assert_eq!(bits(&o.torque_nm[..n]), bits(&c.u[..n]));
                assert_eq!(bits(&o.u_c_nm[..n]), bits(&c.u_c[..n]));
                assert!(o.torque_nm[n..].iter().all(|v| *v == 0.0));
                assert_eq!(bits(&row.u[..n]), bits(&c.u[..n]));
                assert_eq!(bits(&row.u_c[..n]), bits(&c.u_c[..n]));
                assert_eq!(
                    o.header,
                    {
                        let mut h = SampleHeader::new(n as u32, e.header.seq);
                        h.set(TorqueCommand::FLAG_COMPENSATION_ON, compensation);
                        h
                    },
                    "flags: compensation only"
                );
                assert_eq!(o.sim_time_s.to_bits(), e.sim_time_s.to_bits());
                assert_eq!(
                    (
                        o.t_sensor_publish_ns,
                        o.t_est_receive_ns,
                        o.t_est_publish_ns
                    ),
                    (e.t_sensor_publish_ns, e.t_receive_ns, e.t_publish_ns)
                );
                assert_eq!(o.torque_nm[0] == o.u_c_nm[0], !compensation);
            }
        }
    }

    #[test]
    fn rearm_is_flagged_only_when_asked_for_and_the_driver_is_safe() {
        let d = paper();
        let mut safe = estimates(d.n, 4);
        for e in &mut safe[2..] {
            e.header.set(StateEstimate::FLAG_DRIVER_SAFE, true);
        }
        for rearm in [false, true] {
            let mut task =
                ControllerTask::new(&Scenario::paper_two_link(), &d, true, rearm, Vec::new());
            let flags: Vec<bool> = safe
                .iter()
                .map(|e| {
                    let mut o = TorqueCommand::default();
                    task.step(e, &mut o);
                    o.header.has(TorqueCommand::FLAG_REARM)
                })
                .collect();
            assert_eq!(flags, [false, false, rearm, rearm]);
            assert_eq!(task.rearm_requests(), if rearm { 2 } else { 0 });
            assert_eq!(task.counters()["rearm_requests"], task.rearm_requests());
            assert_eq!(task.counters()["compensation"], 1);
        }
    }

    #[test]
    fn injections_replace_joint_1_at_their_cycle_only() {
        let d = paper();
        let inj = parse_injections(&["nan@1".into(), "big@3".into(), "inf@4".into()]).unwrap();
        assert_eq!(
            inj[1],
            Injection {
                cycle: 3,
                torque_nm: 1e9
            }
        );
        let mut task = ControllerTask::new(&Scenario::paper_two_link(), &d, true, false, inj);
        let mut plain =
            ControllerTask::new(&Scenario::paper_two_link(), &d, true, false, Vec::new());
        for e in estimates(d.n, 6) {
            let (mut a, mut b) = (TorqueCommand::default(), TorqueCommand::default());
            let row = task.step(&e, &mut a);
            plain.step(&e, &mut b);
            let u1 = a.torque_nm[0];
            match e.header.seq {
                1 => assert!(u1.is_nan()),
                3 => assert_eq!(u1, 1e9),
                4 => assert_eq!(u1, f64::INFINITY),
                _ => assert_eq!(u1.to_bits(), b.torque_nm[0].to_bits()),
            }
            assert_eq!(
                row.u[0].to_bits(),
                u1.to_bits(),
                "the log shows what was sent"
            );
            assert_eq!(a.torque_nm[1].to_bits(), b.torque_nm[1].to_bits());
            assert_eq!(bits(&a.u_c_nm), bits(&b.u_c_nm));
        }
        assert!(parse_injections(&["nan".into()]).is_err());
        assert!(parse_injections(&["zero@3".into()]).is_err());
        assert!(parse_injections(&["nan@x".into()]).is_err());
    }

    #[test]
    fn an_invalid_estimate_gives_a_flagged_command_without_a_torque_and_is_counted() {
        let d = paper();
        let n = d.n;
        let est = estimates(n, 4);
        for rearm in [false, true] {
            let mut task =
                ControllerTask::new(&Scenario::paper_two_link(), &d, true, rearm, Vec::new());
            let mut first = TorqueCommand::default();
            task.step(&est[0], &mut first);
            assert!(first.torque_nm[..n].iter().all(|v| v.is_finite()));
            // A non-finite estimate, and a flagged one whose values look fine (a held one).
            let mut nan = est[1];
            nan.f_hat_motor_nm[1] = f64::NAN;
            let mut flagged = est[2];
            flagged.header.set(StateEstimate::FLAG_INVALID_INPUT, true);
            for bad in [&mut nan, &mut flagged] {
                bad.header.set(StateEstimate::FLAG_DRIVER_SAFE, true);
            }
            for (i, bad) in [nan, flagged].iter().enumerate() {
                let mut o = TorqueCommand::default();
                let row = task.step(bad, &mut o);
                assert!(o.header.has(TorqueCommand::FLAG_INVALID_INPUT), "{o:?}");
                assert!(!o.header.has(TorqueCommand::FLAG_REARM), "no re-arm on it");
                assert_eq!(o.header.seq, bad.header.seq);
                assert!(
                    o.torque_nm[..n]
                        .iter()
                        .chain(&o.u_c_nm[..n])
                        .all(|v| v.is_nan()),
                    "not the last torque held as if fresh: {o:?}"
                );
                assert!(row.u[..n].iter().all(|v| v.is_nan()), "the log shows it");
                assert_eq!(task.invalid_inputs(), i as u64 + 1);
            }
            assert_eq!(task.rearm_requests(), 0);
            // The next good estimate is answered as before.
            let mut o = TorqueCommand::default();
            task.step(&est[3], &mut o);
            assert!(!o.header.has(TorqueCommand::FLAG_INVALID_INPUT));
            assert!(o.torque_nm[..n].iter().all(|v| v.is_finite()));
            task.reset();
            task.step(&nan, &mut o);
            assert_eq!(task.invalid_inputs(), 3, "counted across the reset");
        }
    }
}
