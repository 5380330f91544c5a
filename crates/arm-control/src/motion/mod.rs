//! Motion: the reference a flexible-joint arm follows, and the gains along it.
//!
//! - [`segment`]: snap-continuous (degree-9) segments;
//! - [`flat`]: the flatness feed-forward that turns a link reference into the state and
//!   torque references of the nominal model;
//! - [`plan`]: the trajectory and the planner (limits, torque budget, refusals);
//! - [`schedule`]: LQR and observer designs along the path.
//!
//! [`Tracking`] puts them together for a run: built off the loop from the scenario's
//! `[motion]` goals, evaluated on the loop per cycle ([`Tracking::at`], allocation-free).
//! The estimator and the controller each build the same one from the same scenario, so
//! their references agree bit for bit without being sent.

pub mod flat;
pub mod live;
pub mod plan;
pub mod schedule;
pub mod segment;

use crate::config::Scenario;
use crate::design::{Design, DesignError};
use crate::goal::{GoalSpec, Limits};
use flat::{FeedForward, RefPoint};
use plan::{PlannedGoal, Planner, Refusal, Trajectory};
use schedule::{Blend, Schedule};
use shared_types::MAX_LINKS;

/// Why a scenario's motion cannot run.
#[derive(Debug, thiserror::Error)]
pub enum MotionError {
    /// A `[motion]` value is invalid.
    #[error(transparent)]
    Config(#[from] crate::error::ConfigError),
    /// A goal of the scenario was refused.
    #[error("motion.goal[{index}] (at {at_s} s): {why}")]
    Refused {
        /// Its index in `[[motion.goal]]`.
        index: usize,
        /// Its time.
        at_s: f64,
        /// The planner's reason.
        why: Refusal,
    },
    /// A design along the path failed.
    #[error("motion.goal[{index}]: designing the gains along its path failed: {source}")]
    Design {
        /// The goal.
        index: usize,
        /// Why.
        source: DesignError,
    },
}

/// A goal of the run as planned.
#[derive(Debug, Clone, PartialEq)]
pub struct GoalRun {
    /// Its number in the run: the scenario's goals first (their index in `[[motion.goal]]`),
    /// then the live ones in the order they took effect.
    pub index: usize,
    /// Given while the loop ran (`arm-move`, a script), not by the scenario.
    pub live: bool,
    /// A cancel.
    pub cancel: bool,
    /// The plan.
    pub planned: PlannedGoal,
    /// When a later goal took over before this one's end [s].
    pub preempted_at: Option<f64>,
}

/// The reference and gains of one run.
#[derive(Debug, Clone)]
pub struct Tracking {
    dt: f64,
    traj: Trajectory,
    sched: Schedule,
    ff: FeedForward,
    limits: Limits,
    goals: Vec<GoalRun>,
    /// Goals a later one replaced before they started (a live goal replaces everything
    /// planned from its start on), with the number of the goal that replaced them.
    superseded: Vec<(GoalRun, usize)>,
    planner: Planner,
    /// `motion.schedule_step_s`.
    schedule_step: f64,
    /// The number the next goal gets.
    next_index: usize,
}

/// What happened to one of the run's goals at a cycle (see [`Monitor::events`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GoalEvent {
    /// Its reference started.
    Started {
        /// [`GoalRun::index`].
        goal: usize,
    },
    /// A later goal took over before it ended.
    Preempted {
        /// The goal.
        goal: usize,
        /// The goal that took over.
        by: usize,
    },
    /// Every joint was inside its goal tolerance within the goal time after the reference
    /// reached the goal.
    Succeeded {
        /// The goal.
        goal: usize,
    },
    /// Not inside the goal tolerance by the end of the goal time.
    GoalToleranceMissed {
        /// The goal.
        goal: usize,
        /// The joint furthest out (0-based).
        joint: usize,
        /// How far it was from the goal [rad].
        error: f64,
    },
    /// A joint left its path tolerance: the arm holds where it was.
    Aborted {
        /// The goal.
        goal: usize,
        /// The joint (0-based).
        joint: usize,
        /// How far it was from its reference [rad].
        error: f64,
    },
}

/// Most goal events one cycle can have (a goal preempted, the next started, one judged).
pub const EVENTS_PER_CYCLE: usize = 4;

/// What one stage knows of a run's motion beyond the plan: which goals started and were
/// judged, and whether the motion was aborted.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Monitor {
    /// The abort, once a running goal's path tolerance was exceeded.
    pub aborted: Option<Abort>,
    /// Goals (positions in [`Tracking::goals`]) whose reference started.
    started: usize,
    /// Goals judged (succeeded, missed, preempted or aborted), from the first.
    judged: usize,
    /// The events of the last cycle watched.
    events: [Option<GoalEvent>; EVENTS_PER_CYCLE],
}

impl Monitor {
    /// The events of the last cycle [`Tracking::at_measured`] watched.
    pub fn events(&self) -> impl Iterator<Item = GoalEvent> + '_ {
        self.events.iter().flatten().copied()
    }

    fn push(&mut self, e: GoalEvent) {
        if let Some(slot) = self.events.iter_mut().find(|s| s.is_none()) {
            *slot = Some(e);
        }
    }

    /// A cycle the watch did not see (its input was refused): no events of its own.
    pub fn clear_events(&mut self) {
        self.events = [None; EVENTS_PER_CYCLE];
    }

    /// The motion runs again after an abort: a goal planned from the hold took effect.
    pub fn resume(&mut self) {
        self.aborted = None;
    }
}

/// A motion aborted on its path tolerance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Abort {
    /// The cycle it happened at.
    pub cycle: u64,
    /// The first joint found beyond its tolerance.
    pub joint: usize,
    /// How far it was from its reference [rad].
    pub error: f64,
    /// Where the arm holds since (the measured link angles at the abort) [rad].
    pub hold: [f64; MAX_LINKS],
    /// The gains in force at the abort, kept while holding.
    pub blend: Blend,
}

/// The reference at one cycle and where its gains come from.
#[derive(Debug, Clone, Copy, Default)]
pub struct RefNow {
    /// The reference.
    pub r: RefPoint,
    /// The gains' blend.
    pub blend: Blend,
}

impl Tracking {
    /// The motion of scenario `s` (`None` without `[motion]`) on its set point's design `d`:
    /// every goal planned at its cycle, preempting the one before, the gains designed along
    /// each path. Design-time: allocates.
    pub fn of_scenario(s: &Scenario, d: &Design) -> Result<Option<Self>, MotionError> {
        let Some(m) = &s.motion else {
            return Ok(None);
        };
        let n = s.n();
        let limits = m.limits(
            n,
            &s.drive_torque_limit(),
            &s.position_limit(),
            &s.max_joint_speed(),
        )?;
        let ff = FeedForward::new(d.model.clone(), m.feed_forward);
        // The budget is the torque the arm needs, whether the controller feeds it forward or
        // leaves it to the feedback: planned with the feed-forward on either way, so that a
        // run without it follows the same path. Checked at the loop's own sampling or every
        // 2 ms, whichever is coarser: the feed-forward is smooth well below that.
        let planner = Planner::new(
            limits.clone(),
            FeedForward::new(d.model.clone(), true),
            s.dt().max(2e-3),
        );
        let mut t = Self {
            dt: s.dt(),
            traj: Trajectory::hold(&s.setpoint()),
            sched: Schedule::fixed(d),
            ff,
            limits,
            goals: Vec::with_capacity(m.goals.len()),
            superseded: Vec::new(),
            planner,
            schedule_step: m.schedule_step_s,
            next_index: 0,
        };
        for (index, g) in m.goals.iter().enumerate() {
            // The cycle the goal is given at.
            let k = (g.at_s * s.timing.rate_hz).ceil() as u64;
            t.push_goal(s, g, k, false).map_err(|e| match e {
                MotionError::Refused { why, .. } => MotionError::Refused {
                    index,
                    at_s: g.at_s,
                    why,
                },
                other => other,
            })?;
        }
        Ok(Some(t))
    }

    /// This motion with `goal` taking effect at cycle `k` (a live goal): it replaces what was
    /// planned from then on, continuing the reference in force there. `aborted`: the abort
    /// the loop holds at (then the goal starts from that hold, at rest, with the gains held
    /// there). Design-time: allocates; refused with the planner's reason.
    pub fn with_goal(
        &self,
        s: &Scenario,
        goal: &GoalSpec,
        k: u64,
        aborted: Option<&Abort>,
    ) -> Result<Self, MotionError> {
        let mut t = self.clone();
        if let Some(a) = aborted {
            let n = t.traj.n();
            let at = a.cycle as f64 * t.dt;
            // Goals that had not started by the abort never will.
            let (kept, gone): (Vec<_>, Vec<_>) =
                t.goals.drain(..).partition(|g| g.planned.start <= at);
            t.goals = kept;
            let by = t.next_index;
            t.superseded.extend(gone.into_iter().map(|g| (g, by)));
            t.traj = Trajectory::hold(&a.hold[..n]);
            t.sched = t.sched.held(at, a.blend);
        }
        t.push_goal(s, goal, k, true)?;
        Ok(t)
    }

    /// Plans `g` at cycle `k` on the reference as it is and splices it in.
    fn push_goal(
        &mut self,
        s: &Scenario,
        g: &GoalSpec,
        k: u64,
        live: bool,
    ) -> Result<(), MotionError> {
        let start = k as f64 * self.dt;
        let index = self.next_index;
        let planned =
            self.planner
                .plan(g, start, &self.traj)
                .map_err(|why| MotionError::Refused {
                    index,
                    at_s: start,
                    why,
                })?;
        let (kept, gone): (Vec<_>, Vec<_>) =
            self.goals.drain(..).partition(|p| p.planned.start < start);
        self.goals = kept;
        self.superseded.extend(gone.into_iter().map(|p| (p, index)));
        if let Some(prev) = self.goals.last_mut() {
            if prev.planned.end > start {
                prev.preempted_at = Some(start);
            }
        }
        let traj = self.traj.spliced(start, planned.segments.clone());
        let sched = if self.schedule_step > 0.0 {
            let points =
                Schedule::along(s, &self.ff, &traj, (start, planned.end), self.schedule_step)
                    .map_err(|source| MotionError::Design { index, source })?;
            Some(self.sched.spliced(start, points))
        } else {
            None
        };
        self.traj = traj;
        if let Some(sched) = sched {
            self.sched = sched;
        }
        self.goals.push(GoalRun {
            index,
            live,
            cancel: g.cancel,
            planned,
            preempted_at: None,
        });
        self.next_index += 1;
        Ok(())
    }

    /// The reference and blend at cycle `k` (t = k dt, the driver's time) into `out`.
    /// Allocates nothing.
    #[inline]
    pub fn at(&self, k: u64, out: &mut RefNow) {
        let t = k as f64 * self.dt;
        let traj = &self.traj;
        self.ff.at(t, |t, o| traj.eval(t, o), &mut out.r);
        out.blend = self.sched.blend(t);
    }

    /// [`Self::at`] with the goals watched: `q` (n) are the link angles measured at cycle `k`.
    /// The cycle's goal events go to `m` ([`Monitor::events`]): a goal's reference starting,
    /// a goal preempted by the next, a goal judged at its end (inside its goal tolerance
    /// within the goal time, or not). While a goal runs, a joint further than
    /// `motion.path_tolerance_rad` from the reference aborts the motion: from that cycle on
    /// the reference is the hold where the arm was measured (the static equilibrium there,
    /// under control, with the gains in force at the abort), and later goals do not start.
    /// The estimator and the controller see the same angles, so they decide at the same
    /// cycle without being told. Whether this cycle aborted. Allocates nothing.
    #[inline]
    pub fn at_measured(&self, k: u64, q: &[f64], m: &mut Monitor, out: &mut RefNow) -> bool {
        m.events = [None; EVENTS_PER_CYCLE];
        if let Some(a) = &m.aborted {
            self.ff.hold(&a.hold[..self.traj.n()], &mut out.r);
            out.r.t = k as f64 * self.dt;
            out.blend = a.blend;
            return false;
        }
        self.at(k, out);
        let t = out.r.t;
        let n = self.traj.n();
        self.watch_goals(t, q, m);
        let running = self.goals.iter().any(|g| {
            let end = g.preempted_at.unwrap_or(g.planned.end);
            g.planned.start <= t && t < end
        });
        if !running {
            return false;
        }
        let Some((joint, error)) = (0..n)
            .map(|j| (j, (q[j] - out.r.q[j][0]).abs()))
            .find(|&(j, e)| e > self.limits.path_tolerance[j])
        else {
            return false;
        };
        let mut hold = [0.0; MAX_LINKS];
        hold[..n].copy_from_slice(&q[..n]);
        m.aborted = Some(Abort {
            cycle: k,
            joint,
            error,
            hold,
            blend: out.blend,
        });
        if let Some(g) = m.started.checked_sub(1).map(|i| &self.goals[i]) {
            m.push(GoalEvent::Aborted {
                goal: g.index,
                joint,
                error,
            });
        }
        m.judged = m.started;
        self.ff.hold(&q[..n], &mut out.r);
        out.r.t = t;
        true
    }

    /// Starts, preempts and judges the goals at time `t` (see [`Self::at_measured`]).
    #[inline]
    fn watch_goals(&self, t: f64, q: &[f64], m: &mut Monitor) {
        while let Some(g) = self.goals.get(m.started).filter(|g| g.planned.start <= t) {
            if m.judged < m.started {
                m.push(GoalEvent::Preempted {
                    goal: self.goals[m.judged].index,
                    by: g.index,
                });
                m.judged = m.started;
            }
            m.push(GoalEvent::Started { goal: g.index });
            m.started += 1;
        }
        if m.judged == m.started {
            return;
        }
        let g = &self.goals[m.judged];
        let p = &g.planned;
        if g.preempted_at.is_some() || t < p.end {
            return;
        }
        let n = self.traj.n();
        let (joint, error) =
            (0..n)
                .map(|j| (j, (q[j] - p.goal[j]).abs()))
                .fold((0, f64::NEG_INFINITY), |a, b| {
                    if b.1 - self.limits.goal_tolerance[b.0] > a.1 - self.limits.goal_tolerance[a.0]
                    {
                        b
                    } else {
                        a
                    }
                });
        if error <= self.limits.goal_tolerance[joint] {
            m.push(GoalEvent::Succeeded { goal: g.index });
        } else if t > p.end + self.limits.goal_time {
            m.push(GoalEvent::GoalToleranceMissed {
                goal: g.index,
                joint,
                error,
            });
        } else {
            return;
        }
        m.judged += 1;
    }

    /// The gains along the path.
    pub fn schedule(&self) -> &Schedule {
        &self.sched
    }

    /// The link reference.
    pub fn trajectory(&self) -> &Trajectory {
        &self.traj
    }

    /// The limits and tolerances.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// The goals as planned (those in force: see [`Self::superseded`]).
    pub fn goals(&self) -> &[GoalRun] {
        &self.goals
    }

    /// Goals a later one replaced before they started, each with the number of the goal
    /// that replaced it.
    pub fn superseded(&self) -> &[(GoalRun, usize)] {
        &self.superseded
    }

    /// The goal numbered `index` (in force or superseded).
    pub fn goal(&self, index: usize) -> Option<&GoalRun> {
        self.goals
            .iter()
            .chain(self.superseded.iter().map(|(g, _)| g))
            .find(|g| g.index == index)
    }

    /// The cycle period [s].
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Which motion this is in the run's history of goals: the number of goals planned into
    /// it. Both stages apply the same goals, so the same motion has the same generation on
    /// both.
    pub fn generation(&self) -> u64 {
        self.next_index as u64
    }

    /// From the first move's start to the last goal's end [s] (`None` without goals).
    pub fn motion_span(&self) -> Option<(f64, f64)> {
        Some((
            self.goals.first()?.planned.start,
            self.goals.last()?.planned.end,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::goal::{GoalSpec, Waypoint};
    use crate::model::tests::random_arm;
    use crate::model::ArmModel;
    use crate::motion::segment::{JointState, DERIVS};
    use crate::MAX_STATES;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use shared_types::MAX_LINKS;

    fn limits(n: usize) -> Limits {
        Limits {
            soft_min: vec![-2.5; n],
            soft_max: vec![2.5; n],
            vel: vec![1.0; n],
            acc: vec![3.0; n],
            jerk: vec![20.0; n],
            torque: vec![500.0; n],
            reserve: vec![0.0; n],
            path_tolerance: vec![f64::INFINITY; n],
            goal_tolerance: vec![0.01; n],
            goal_time: 1.0,
            ndo_speed: vec![1.2; n],
        }
    }

    fn to(points: &[&[f64]]) -> GoalSpec {
        GoalSpec {
            at_s: 0.0,
            waypoints: points
                .iter()
                .map(|q| Waypoint {
                    q_rad: q.to_vec(),
                    t_s: None,
                    vel_rad_s: None,
                })
                .collect(),
            cancel: false,
        }
    }

    fn planner(model: &ArmModel) -> Planner {
        Planner::new(
            limits(model.n()),
            FeedForward::new(model.clone(), true),
            1e-3,
        )
    }

    /// The feed-forward is exact: ẋ_d (central differences of x_d) = f(x_d, u_d, 0) of the
    /// full nonlinear model, on random arms with gravity and payload. At a segment join the
    /// 5th derivative of q_d jumps, so there the feed-forward's own central difference of τ
    /// is off by O(FD_STEP_S) (a fraction of a mN m); the check samples between joins.
    #[test]
    fn the_reference_satisfies_the_nonlinear_model() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for n in [1, 2, 3, 5] {
            let model = ArmModel::new(&random_arm(&mut rng, n));
            let p = planner(&model);
            let a: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let b: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let traj0 = Trajectory::hold(&vec![0.0; n]);
            let g = p.plan(&to(&[&a, &b]), 0.5, &traj0).unwrap();
            let traj = traj0.spliced(0.5, g.segments.clone());
            let ff = p.feed_forward();
            let x_at = |t: f64| {
                let mut r = RefPoint::default();
                ff.at(t, |t, o| traj.eval(t, o), &mut r);
                r
            };
            let h = 1e-4;
            let mut worst = 0.0f64;
            for k in 0..40 {
                let t = 0.5 + (g.end - 0.5) * (k as f64 + 0.5) / 40.0;
                let (m, c, pl) = (x_at(t - h), x_at(t), x_at(t + h));
                let mut f = [0.0; MAX_STATES];
                model.derivative(&c.x[..4 * n], &c.u[..n], &[0.0; 2 * MAX_LINKS], &mut f);
                for i in 0..4 * n {
                    let fd = (pl.x[i] - m.x[i]) / (2.0 * h);
                    worst = worst.max((fd - f[i]).abs() / (1.0 + f[i].abs()));
                }
            }
            assert!(
                worst < 1e-5,
                "n = {n}: ẋ_d and f(x_d, u_d) differ by {worst}"
            );
        }
    }

    #[test]
    fn a_path_is_snap_continuous_inside_its_limits_and_planned_the_same_twice() {
        let model = ArmModel::new(&random_arm(&mut ChaCha8Rng::seed_from_u64(9), 2));
        let p = planner(&model);
        let goal = to(&[&[0.5, -0.4], &[1.2, 0.3], &[-0.2, 0.0]]);
        let hold = Trajectory::hold(&[0.0, 0.0]);
        let g = p.plan(&goal, 1.0, &hold).unwrap();
        assert_eq!(g, p.plan(&goal, 1.0, &hold).unwrap(), "deterministic");
        assert_eq!(g.segments.len(), 3);
        let traj = hold.spliced(1.0, g.segments.clone());
        // Continuity of all five derivatives at every joint of segments, and at the ends.
        let mut a = [[0.0; DERIVS]; 2];
        let mut b = [[0.0; DERIVS]; 2];
        for t in g.segments.iter().map(|s| s.t0).chain([g.end]) {
            traj.eval(t - 1e-9, &mut a);
            traj.eval(t + 1e-9, &mut b);
            for j in 0..2 {
                for d in 0..DERIVS {
                    assert!((a[j][d] - b[j][d]).abs() < 1e-5, "t = {t}, joint {j}, d{d}");
                }
            }
        }
        // Dense check of the limits (the planner checks at 256 points per segment).
        let l = limits(2);
        for k in 0..=20_000 {
            let t = 1.0 + (g.end - 1.0) * k as f64 / 20_000.0;
            traj.eval(t, &mut a);
            for j in 0..2 {
                assert!(a[j][1].abs() <= l.vel[j] * 1.001, "vel {} at {t}", a[j][1]);
                assert!(a[j][2].abs() <= l.acc[j] * 1.001, "acc {} at {t}", a[j][2]);
                assert!(
                    a[j][3].abs() <= l.jerk[j] * 1.001,
                    "jerk {} at {t}",
                    a[j][3]
                );
            }
        }
        // Shortest: one limit is reached on some segment (within 1 %).
        let peak = g.peak_vel.iter().cloned().fold(0.0, f64::max);
        assert!(peak <= 1.0 + 1e-3);
        // The goal ends at the last waypoint, at rest.
        traj.eval(g.end + 5.0, &mut a);
        assert_eq!([a[0][0], a[1][0]], [-0.2, 0.0]);
        assert!(a.iter().all(|s| s[1..].iter().all(|&d| d == 0.0)));
    }

    #[test]
    fn a_preempting_goal_continues_every_derivative_and_a_cancel_brakes_to_rest() {
        let model = ArmModel::new(&random_arm(&mut ChaCha8Rng::seed_from_u64(11), 2));
        let p = planner(&model);
        let hold = Trajectory::hold(&[0.0, 0.0]);
        let first = p.plan(&to(&[&[1.5, -1.0]]), 0.0, &hold).unwrap();
        let traj = hold.spliced(0.0, first.segments.clone());
        let t_splice = 0.45 * first.end;
        let mut before = [[0.0; DERIVS]; 2];
        traj.eval(t_splice, &mut before);
        assert!(before[0][1].abs() > 0.1, "moving at the splice");
        for goal in [
            to(&[&[-0.5, 0.5]]),
            GoalSpec {
                cancel: true,
                ..to(&[])
            },
        ] {
            let g = p
                .plan(&goal, t_splice, &traj)
                .unwrap_or_else(|e| panic!("cancel {}: {e}", goal.cancel));
            let spliced = traj.spliced(t_splice, g.segments.clone());
            let (mut a, mut b) = ([[0.0; DERIVS]; 2], [[0.0; DERIVS]; 2]);
            spliced.eval(t_splice - 1e-9, &mut a);
            spliced.eval(t_splice + 1e-9, &mut b);
            for j in 0..2 {
                for d in 0..DERIVS {
                    assert!((a[j][d] - before[j][d]).abs() < 1e-5);
                    assert!((b[j][d] - before[j][d]).abs() < 1e-5, "joint {j} d{d}");
                }
            }
            if goal.cancel {
                // Rest at its end, short of the old goal, never back past the splice point.
                spliced.eval(g.end, &mut a);
                for j in 0..2 {
                    assert!(a[j][1..].iter().all(|v| v.abs() < 1e-9));
                    let dir = before[j][1].signum();
                    assert!((a[j][0] - before[j][0]) * dir >= 0.0);
                    assert!((a[j][0] - first.goal[j]) * dir < 0.0, "stops short");
                }
            }
        }
    }

    #[test]
    fn waypoint_times_count_from_the_goal_start_and_speeds_are_passed_through() {
        let model = ArmModel::new(&crate::config::Scenario::paper_two_link().arm);
        let p = planner(&model);
        let hold = Trajectory::hold(&[0.0, 0.0]);
        let mut goal = to(&[&[0.3, 0.0], &[0.6, 0.2], &[0.0, 0.0]]);
        goal.waypoints[1].t_s = Some(5.0);
        goal.waypoints[1].vel_rad_s = Some(vec![0.1, 0.0]);
        let g = p.plan(&goal, 2.0, &hold).unwrap();
        let traj = hold.spliced(2.0, g.segments.clone());
        // The timed waypoint at 2 + 5 s, at its speed.
        let at = g.segments[1].t1();
        assert!((at - 7.0).abs() < 1e-12, "{at}");
        let mut s = [[0.0; DERIVS]; 2];
        traj.eval(at, &mut s);
        assert!(
            (s[0][0] - 0.6).abs() < 1e-9 && (s[0][1] - 0.1).abs() < 1e-9,
            "{s:?}"
        );
        // A time the limits cannot meet after the untimed first segment.
        goal.waypoints[1].t_s = Some(0.5);
        let e = p.plan(&goal, 2.0, &hold).unwrap_err();
        assert!(
            e.to_string().contains("before the previous waypoint"),
            "{e}"
        );
    }

    #[test]
    fn goals_outside_the_limits_are_refused_with_the_reason() {
        let model = ArmModel::new(&random_arm(&mut ChaCha8Rng::seed_from_u64(13), 2));
        let p = planner(&model);
        let hold = Trajectory::hold(&[0.0, 0.0]);
        // A waypoint beyond the soft limit.
        match p.plan(&to(&[&[0.0, 2.7]]), 0.0, &hold) {
            Err(Refusal::SoftLimit { joint: 1, .. }) => {}
            other => panic!("{other:?}"),
        }
        // Timed too fast: 1 rad in 1 s peaks at 2.46 rad/s, above the NDO's speed bound.
        let mut fast = to(&[&[1.0, 0.0]]);
        fast.waypoints[0].t_s = Some(1.0);
        let e = p.plan(&fast, 0.0, &hold).unwrap_err();
        assert!(
            matches!(e, Refusal::NdoSpeed { joint: 0, bound, .. } if bound == 1.2),
            "{e}"
        );
        assert!(e.to_string().contains("ndo.max_joint_speed_rad_s"), "{e}");
        // Timed within the NDO bound but above the planner's speed limit (acceleration and
        // jerk limits wide, so that speed is the one exceeded).
        let mut wide = limits(2);
        (wide.acc, wide.jerk) = (vec![100.0; 2], vec![1000.0; 2]);
        let p = Planner::new(wide, FeedForward::new(model.clone(), true), 1e-3);
        fast.waypoints[0].t_s = Some(2.2);
        let e = p.plan(&fast, 0.0, &hold).unwrap_err();
        assert!(matches!(e, Refusal::Limit { what: "vel", .. }), "{e}");
        // The torque budget: a small drive on the paper's (horizontal) arm, where only
        // the inertial torque needs it.
        let mut l = limits(2);
        l.torque = vec![0.5; 2];
        let paper = ArmModel::new(&crate::config::Scenario::paper_two_link().arm);
        let weak = Planner::new(l, FeedForward::new(paper, true), 1e-3);
        fast.waypoints[0].t_s = Some(4.0);
        let e = weak.plan(&fast, 0.0, &hold).unwrap_err();
        assert!(matches!(e, Refusal::Torque { joint: 0, .. }), "{e}");
        assert!(
            e.to_string().contains("would fit"),
            "timed: the stretch that fits, {e}"
        );
        // Untimed, the same goal is slowed down until it fits.
        let slow = weak.plan(&to(&[&[1.0, 0.0]]), 0.0, &hold).unwrap();
        assert!(slow.slowdown > 1.0);
        assert!(
            slow.peak_torque.iter().all(|&u| u <= 0.5),
            "{:?}",
            slow.peak_torque
        );
    }

    #[test]
    fn a_path_tolerance_abort_holds_where_the_arm_was_and_starts_no_later_goal() {
        let mut s = crate::config::Scenario::paper_two_link();
        s.motion = Some(
            toml::from_str(
                "soft_min_rad = [-3.0]\nsoft_max_rad = [3.0]\nmax_vel_rad_s = [1.0]\n\
                 max_acc_rad_s2 = [2.0]\nmax_jerk_rad_s3 = [10.0]\npath_tolerance_rad = [0.05]\n\
                 [[goal]]\nat_s = 1.0\nwaypoints = [ { q_rad = [0.5, 0.5] } ]\n\
                 [[goal]]\nat_s = 9.0\nwaypoints = [ { q_rad = [0.0, 0.0] } ]\n",
            )
            .unwrap(),
        );
        s.validate().unwrap();
        let d = Design::new(&s).unwrap();
        let t = Tracking::of_scenario(&s, &d).unwrap().unwrap();
        let (mut m, mut now) = (Monitor::default(), RefNow::default());
        // Before the goal an error is no abort; following the reference is none either.
        assert!(!t.at_measured(500, &[0.3, 0.0], &mut m, &mut now));
        t.at(1500, &mut now);
        let on_path = [now.r.q[0][0] + 0.04, now.r.q[1][0]];
        assert!(!t.at_measured(1500, &on_path, &mut m, &mut now));
        // 0.06 rad off on joint 1: aborted, held there.
        t.at(1600, &mut now);
        let off = [now.r.q[0][0], now.r.q[1][0] - 0.06];
        assert!(t.at_measured(1600, &off, &mut m, &mut now));
        let a = m.aborted.unwrap();
        assert_eq!((a.cycle, a.joint), (1600, 1));
        let mut hold = RefNow::default();
        for k in [1601, 5000, 9500, 20_000] {
            assert!(!t.at_measured(k, &[0.0, 0.0], &mut m, &mut hold));
            assert_eq!([hold.r.q[0][0], hold.r.q[1][0]], off, "cycle {k}");
            assert!(hold.r.q[..2]
                .iter()
                .all(|q| q[1..].iter().all(|&d| d == 0.0)));
            assert_eq!(hold.blend, a.blend);
        }
    }

    #[test]
    fn the_schedule_blends_linearly_between_its_points() {
        let s = crate::config::Scenario::paper_two_link();
        let d = Design::new(&s).unwrap();
        let mut sched = Schedule::fixed(&d);
        let p = planner(&d.model);
        let hold = Trajectory::hold(&[0.0, 0.0]);
        let g = p.plan(&to(&[&[0.5, 0.5]]), 1.0, &hold).unwrap();
        let traj = hold.spliced(1.0, g.segments.clone());
        let ff = FeedForward::new(d.model.clone(), true);
        let points = Schedule::along(&s, &ff, &traj, (1.0, g.end), 0.25).unwrap();
        // The first point, at rest at the set point, is the set point's own design.
        assert_eq!(points[0].k, sched.point(0).k);
        assert_eq!(points[0].w, sched.point(0).w);
        sched = sched.spliced(1.0, points);
        assert_eq!(sched.blend(0.5), Blend { i: 0, alpha: 0.0 });
        let (t1, t2) = (sched.point(2).t, sched.point(3).t);
        let b = sched.blend(0.75 * t1 + 0.25 * t2);
        assert_eq!(b.i, 2);
        assert!((b.alpha - 0.25).abs() < 1e-12);
        let last = sched.points().len() - 1;
        assert_eq!(
            sched.blend(g.end + 10.0),
            Blend {
                i: last,
                alpha: 0.0
            }
        );
        let _: [JointState; MAX_LINKS] = [[0.0; DERIVS]; MAX_LINKS];
    }

    /// The paper's arm with a `[motion]` whose first goal (0.5, 0.5) starts at 1 s.
    fn moving(path_tolerance: f64) -> (crate::config::Scenario, Tracking) {
        let mut s = crate::config::Scenario::paper_two_link();
        s.motion = Some(
            toml::from_str(&format!(
                "soft_min_rad = [-3.0]\nsoft_max_rad = [3.0]\nmax_vel_rad_s = [1.0]\n\
                 max_acc_rad_s2 = [2.0]\nmax_jerk_rad_s3 = [10.0]\n\
                 path_tolerance_rad = [{path_tolerance}]\ngoal_time_s = 0.5\n\
                 [[goal]]\nat_s = 1.0\nwaypoints = [ {{ q_rad = [0.5, 0.5] }} ]\n"
            ))
            .unwrap(),
        );
        s.validate().unwrap();
        let d = Design::new(&s).unwrap();
        let t = Tracking::of_scenario(&s, &d).unwrap().unwrap();
        (s, t)
    }

    /// Watches cycles `from..to` of `t` with the arm exactly on its reference; the events.
    fn follow(t: &Tracking, m: &mut Monitor, from: u64, to: u64) -> Vec<(u64, GoalEvent)> {
        let mut out = Vec::new();
        let mut now = RefNow::default();
        for k in from..to {
            let mut r = RefNow::default();
            t.at(k, &mut r);
            let q = [r.r.q[0][0], r.r.q[1][0]];
            t.at_measured(k, &q, m, &mut now);
            out.extend(m.events().map(|e| (k, e)));
        }
        out
    }

    #[test]
    fn a_live_goal_continues_the_reference_and_every_goal_event_is_reported_once() {
        let (s, t) = moving(1.0);
        let mut m = Monitor::default();
        let k = 1800;
        let mut events = follow(&t, &mut m, 0, k);
        assert_eq!(events, [(1000, GoalEvent::Started { goal: 0 })]);
        let live = t
            .with_goal(&s, &GoalSpec::from_text("-0.2,0.1").unwrap(), k, None)
            .unwrap();
        assert_eq!(live.generation(), t.generation() + 1);
        let g = live.goals().last().unwrap();
        assert!(g.live && g.index == 1);
        assert_eq!(live.goals()[0].preempted_at, Some(k as f64 * 1e-3));
        // Position, velocity, acceleration, jerk and snap continue at the splice.
        let (mut a, mut b) = ([[0.0; DERIVS]; 2], [[0.0; DERIVS]; 2]);
        let ts = k as f64 * 1e-3;
        t.trajectory().eval(ts, &mut a);
        live.trajectory().eval(ts, &mut b);
        assert!(a[0][1].abs() > 0.1, "moving at the splice");
        for j in 0..2 {
            for d in 0..DERIVS {
                assert!((a[j][d] - b[j][d]).abs() < 1e-9, "joint {j} d{d}");
            }
        }
        let end = (g.planned.end / 1e-3).ceil() as u64;
        events = follow(&live, &mut m, k, end + 10);
        assert_eq!(
            events,
            [
                (k, GoalEvent::Preempted { goal: 0, by: 1 }),
                (k, GoalEvent::Started { goal: 1 }),
                (end, GoalEvent::Succeeded { goal: 1 }),
            ]
        );
        // A goal replaces what was planned after its start: a later scenario goal too.
        let later = live
            .with_goal(&s, &GoalSpec::from_text("0,0").unwrap(), end + 5000, None)
            .unwrap();
        let replaced = later
            .with_goal(&s, &GoalSpec::from_text("0.1,0").unwrap(), end + 100, None)
            .unwrap();
        assert_eq!(replaced.superseded().len(), 1);
        assert_eq!(replaced.superseded()[0].0.index, 2);
        assert_eq!(replaced.goals().last().unwrap().index, 3);
    }

    #[test]
    fn a_goal_after_an_abort_starts_from_the_hold_and_a_stale_goal_is_declined() {
        let (s, t) = moving(0.05);
        let mut m = Monitor::default();
        let mut now = RefNow::default();
        follow(&t, &mut m, 0, 1500);
        t.at(1500, &mut now);
        let off = [now.r.q[0][0] - 0.06, now.r.q[1][0]];
        assert!(t.at_measured(1500, &off, &mut m, &mut now));
        let ev: Vec<_> = m.events().collect();
        assert!(
            matches!(ev[..], [GoalEvent::Aborted { goal: 0, joint: 0, error }] if error > 0.05),
            "{ev:?}"
        );
        let a = m.aborted.unwrap();
        // Planned on the motion without the abort: the loop declines it.
        let blind = live::plan(&s, &t, "0.2,0.2", 2000, None).unwrap();
        assert!(blind.swap.check(Some(&t), &m).is_err());
        // Planned from the hold: accepted; it starts at rest at the hold.
        let p = live::plan(&s, &t, "0.2,0.2", 2000, Some(a)).unwrap();
        assert_eq!(p.swap.check(Some(&t), &m), Ok(()));
        assert!(p
            .description
            .contains("from the hold of the abort at cycle 1500"));
        let mut st = [[0.0; DERIVS]; 2];
        p.tracking.trajectory().eval(2.0, &mut st);
        assert_eq!([st[0][0], st[1][0]], off);
        assert!(st.iter().all(|j| j[1..].iter().all(|&d| d == 0.0)));
        // Until it starts, the gains are those held at the abort.
        let b = p.tracking.schedule().blend(1.9);
        let held = t.schedule().blend(1.5);
        assert_eq!(p.tracking.schedule().point(b.i).k, {
            let (p0, p1) = (t.schedule().point(held.i), t.schedule().point(held.i + 1));
            p0.k.iter()
                .zip(&p1.k)
                .map(|(x, y)| (1.0 - held.alpha) * x + held.alpha * y)
                .collect::<Vec<_>>()
        });
        // On a motion the loop no longer runs (another generation): declined.
        assert!(p.swap.check(Some(&p.tracking), &m).is_err());
        // The loop resumes: the goal runs and is judged.
        m.resume();
        let events = follow(&p.tracking, &mut m, 2000, 2001);
        assert_eq!(events, [(2000, GoalEvent::Started { goal: 1 })]);
        // The cell hands the abort over whole.
        let cell = live::AbortCell::default();
        assert_eq!(cell.read(), None);
        cell.publish(Some(&a));
        assert_eq!(cell.read(), Some(a));
        cell.publish(None);
        assert_eq!(cell.read(), None);
    }
}
