//! From a goal to a reference: the [`Trajectory`] (snap-continuous segments after a hold) and
//! the [`Planner`] that times a goal's segments inside the joint limits and the torque budget,
//! or refuses it with the reason.
//!
//! Timing. Each segment runs from the state the reference has at its start (all five
//! derivatives: a goal that preempts another continues position, velocity, acceleration,
//! jerk and snap) to its waypoint (at rest unless the waypoint gives a speed). Its duration is
//! the waypoint's time if given, else the shortest one (to 0.01 %) whose speed, acceleration
//! and jerk stay inside the limits and whose positions stay inside the soft limits (checked
//! at [`CHECKS`] points per segment), and whose feed-forward fits the torque budget
//! (`|u_d| + reserve <= drive torque` per joint, at [`TORQUE_CHECKS`] points). The whole plan
//! is checked against the budget again, finer; an untimed goal that fails there is slowed down
//! as a whole until it fits. A goal with given times is refused instead, with the slow-down
//! that would fit: its times are the user's contract. A peak link speed above `ndo.max_joint_speed_rad_s` is
//! refused rather than the NDO's gain bound recomputed, because the gain, its bound and the
//! sampled loop's window were designed for that speed before the run.

use crate::goal::{GoalSpec, Limits};
use crate::motion::flat::{FeedForward, RefPoint};
use crate::motion::segment::{JointState, Segment, DERIVS};
use shared_types::MAX_LINKS;

/// Points per segment at which the limits are checked.
pub const CHECKS: usize = 256;

/// Longest segment the planner considers [s].
const MAX_SEGMENT_S: f64 = 3600.0;

/// Largest slow-down the torque budget may impose on an untimed goal.
const MAX_SLOWDOWN: f64 = 50.0;

/// The link reference of a run: a hold at `hold` until the first segment, then contiguous
/// segments, then a hold at the last segment's end.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    n: usize,
    hold: [f64; MAX_LINKS],
    segments: Vec<Segment>,
    /// End of each segment: its own end, or the time a later goal took over.
    ends: Vec<f64>,
}

impl Trajectory {
    /// Holding still at `q` (n).
    pub fn hold(q: &[f64]) -> Self {
        let mut hold = [0.0; MAX_LINKS];
        hold[..q.len()].copy_from_slice(q);
        Self {
            n: q.len(),
            hold,
            segments: Vec::new(),
            ends: Vec::new(),
        }
    }

    /// Number of joints.
    pub fn n(&self) -> usize {
        self.n
    }

    /// The segments in force (each up to its end).
    pub fn segments(&self) -> impl Iterator<Item = (&Segment, f64)> {
        self.segments.iter().zip(self.ends.iter().copied())
    }

    /// When the last segment ends (the start of the final hold); `None` for a pure hold.
    pub fn end(&self) -> Option<f64> {
        self.ends.last().copied()
    }

    /// The joints' states at `t` into `out[..n]`. Allocates nothing.
    #[inline]
    pub fn eval(&self, t: f64, out: &mut [JointState]) {
        let i = self.segments.partition_point(|s| s.t0 <= t);
        if i == 0 {
            for j in 0..self.n {
                out[j] = [self.hold[j], 0.0, 0.0, 0.0, 0.0];
            }
            return;
        }
        let s = &self.segments[i - 1];
        let end = self.ends[i - 1];
        if t >= end {
            // Past this segment's end and before the next goal's start (or the final hold):
            // at its goal exactly, at rest by construction (a goal's last segment ends at
            // rest, and a segment cut short by a later goal is followed by that goal's at
            // once, which the search above would have found).
            for j in 0..self.n {
                out[j] = [s.end()[j][0], 0.0, 0.0, 0.0, 0.0];
            }
            return;
        }
        s.eval(t, out);
    }

    /// This trajectory up to `t`, then `segments` (the first starting at `t`).
    pub fn spliced(&self, t: f64, segments: Vec<Segment>) -> Self {
        let keep = self.segments.partition_point(|s| s.t0 < t);
        let mut out = Self {
            n: self.n,
            hold: self.hold,
            segments: self.segments[..keep].to_vec(),
            ends: self.ends[..keep].to_vec(),
        };
        if let Some(e) = out.ends.last_mut() {
            *e = e.min(t);
        }
        for s in segments {
            out.ends.push(s.t1());
            out.segments.push(s);
        }
        out
    }
}

/// Why a goal was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    /// The goal is malformed (lengths, non-finite values, order of times).
    #[error("{0}")]
    Shape(String),
    /// A waypoint or the path between them leaves the soft limits.
    #[error(
        "joint {joint}: {at} is at {q:.4} rad, outside the soft limits [{lo}, {hi}] \
         (motion.soft_min_rad / soft_max_rad)"
    )]
    SoftLimit {
        /// Joint (0-based).
        joint: usize,
        /// Position reached [rad].
        q: f64,
        /// Where: a waypoint, or the path at a time.
        at: String,
        /// Soft lower limit.
        lo: f64,
        /// Soft upper limit.
        hi: f64,
    },
    /// The link speed exceeds what the NDO's gain bound was computed for.
    #[error(
        "joint {joint}: the goal needs {peak:.3} rad/s, above ndo.max_joint_speed_rad_s = \
         {bound} (the speed the NDO's gain bound of eq. 30 was computed for)"
    )]
    NdoSpeed {
        /// Joint.
        joint: usize,
        /// Peak speed [rad/s].
        peak: f64,
        /// The bound.
        bound: f64,
    },
    /// A timed segment exceeds a limit.
    #[error(
        "joint {joint}: segment {segment} needs {what} {peak:.4}, above the limit {limit} \
         (motion.max_{what}); give it more time"
    )]
    Limit {
        /// Joint.
        joint: usize,
        /// Segment (0-based) of the goal.
        segment: usize,
        /// "vel", "acc" or "jerk".
        what: &'static str,
        /// Peak.
        peak: f64,
        /// Limit.
        limit: f64,
    },
    /// The feed-forward plus the reserve exceeds the drive torque.
    #[error(
        "joint {joint}: the goal needs {need:.2} N m of feed-forward at t = {t:.3} s, plus the \
         reserve {reserve} N m, above the drive torque {limit} N m{hint}"
    )]
    Torque {
        /// Joint.
        joint: usize,
        /// Peak |u_d| [N m].
        need: f64,
        /// When [s].
        t: f64,
        /// `motion.torque_reserve_nm`.
        reserve: f64,
        /// Drive torque.
        limit: f64,
        /// What would fit (for a timed goal: its times stretched by a factor).
        hint: String,
    },
    /// No duration makes a segment fit the limits.
    #[error("segment {segment}: no duration up to {MAX_SEGMENT_S} s fits the limits ({why})")]
    Infeasible {
        /// Segment.
        segment: usize,
        /// The last violation seen.
        why: String,
    },
}

/// A goal planned: the segments that replace the reference from `start` on.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedGoal {
    /// The new segments, the first starting at `start`.
    pub segments: Vec<Segment>,
    /// When it starts [s].
    pub start: f64,
    /// When its reference reaches the goal [s].
    pub end: f64,
    /// The goal position (n) [rad].
    pub goal: Vec<f64>,
    /// Factor its own timing was stretched by to fit the torque budget (1: none).
    pub slowdown: f64,
    /// Peak |q̇_d| per joint [rad/s].
    pub peak_vel: Vec<f64>,
    /// Peak |u_d| per joint [N m].
    pub peak_torque: Vec<f64>,
}

/// A limit violation of one candidate segment.
#[derive(Debug, Clone, PartialEq)]
enum Violation {
    Soft {
        joint: usize,
        q: f64,
        t: f64,
    },
    Ndo {
        joint: usize,
        peak: f64,
    },
    Limit {
        joint: usize,
        what: &'static str,
        peak: f64,
        limit: f64,
    },
    Torque {
        joint: usize,
        need: f64,
        t: f64,
    },
}

/// Points per segment at which the torque budget is checked while timing it (the whole plan
/// is checked again every `budget_step`).
pub const TORQUE_CHECKS: usize = 64;

/// Plans goals for one arm. Design-time code: allocates, runs off the loop.
#[derive(Debug, Clone)]
pub struct Planner {
    n: usize,
    limits: Limits,
    ff: FeedForward,
    /// Spacing of the torque-budget check along a plan [s].
    budget_step: f64,
}

impl Planner {
    /// A planner for an n-link arm with these limits and feed-forward; the torque budget is
    /// checked every `budget_step` seconds (the loop period, or a few).
    pub fn new(limits: Limits, ff: FeedForward, budget_step: f64) -> Self {
        Self {
            n: ff.model().n(),
            limits,
            ff,
            budget_step,
        }
    }

    /// The limits.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// The feed-forward.
    pub fn feed_forward(&self) -> &FeedForward {
        &self.ff
    }

    /// Plans `goal` to start at `start` on the reference `current` (which it continues).
    pub fn plan(
        &self,
        goal: &GoalSpec,
        start: f64,
        current: &Trajectory,
    ) -> Result<PlannedGoal, Refusal> {
        goal.check_shape(self.n, "goal").map_err(Refusal::Shape)?;
        let mut s0 = [[0.0; DERIVS]; MAX_LINKS];
        current.eval(start, &mut s0[..self.n]);
        let mut targets = self.targets(goal, &s0)?;
        let timed = targets.iter().any(|t| t.at.is_some());
        let moving = s0[..self.n]
            .iter()
            .any(|s| s[1..].iter().any(|&d| d != 0.0));
        if moving && !goal.cancel && !timed {
            // From a moving reference a single segment to the first waypoint may fit no
            // duration (a reversal at speed): then the goal starts by braking to rest.
            if let Err(Refusal::Infeasible { .. }) = self.timed(&targets, start, &s0, 1.0) {
                targets.insert(0, Target::brake(&s0[..self.n]));
            }
        }
        let mut slowdown = 1.0;
        let mut planned = match self.timed(&targets, start, &s0, 1.0) {
            Err(Refusal::Torque {
                joint,
                need,
                t,
                reserve,
                limit,
                ..
            }) => {
                let hint = self
                    .fitting_slowdown(current, &targets, start, &s0)
                    .map_or(String::new(), |f| {
                        format!("; its times stretched {f:.2}x would fit")
                    });
                return Err(Refusal::Torque {
                    joint,
                    need,
                    t,
                    reserve,
                    limit,
                    hint,
                });
            }
            r => r?,
        };
        // The segments were timed with the budget checked at their own points; the whole
        // plan is checked again, finer.
        let over = self.budget(current, &planned);
        if let Some(over) = over {
            if timed {
                let hint = self
                    .fitting_slowdown(current, &targets, start, &s0)
                    .map_or(String::new(), |f| {
                        format!("; its times stretched {f:.2}x would fit")
                    });
                return Err(over.refusal(hint));
            }
            slowdown = self
                .fitting_slowdown(current, &targets, start, &s0)
                .ok_or_else(|| {
                    over.refusal(format!("; it does not fit even {MAX_SLOWDOWN}x slower"))
                })?;
            planned = self.timed(&targets, start, &s0, slowdown)?;
        }
        // How much the torque budget slowed the goal: against its timing by the joint limits
        // alone.
        if !timed {
            let free = self.without_budget();
            if let Ok(k) = free.timed(&targets, start, &s0, 1.0) {
                slowdown = (planned.end - start) / (k.end - start).max(f64::MIN_POSITIVE);
            }
        }
        planned.slowdown = slowdown;
        self.peaks(current, &mut planned);
        Ok(planned)
    }

    /// This planner with an unlimited drive: the timing by the joint limits alone.
    fn without_budget(&self) -> Self {
        let mut free = self.clone();
        free.limits.torque.fill(f64::INFINITY);
        free
    }

    /// The goal's waypoints as segment ends; a cancel stops where braking takes it.
    fn targets(&self, goal: &GoalSpec, s0: &[JointState]) -> Result<Vec<Target>, Refusal> {
        if goal.cancel {
            return Ok(vec![Target::brake(&s0[..self.n])]);
        }
        let last = goal.waypoints.len() - 1;
        let mut out = Vec::with_capacity(goal.waypoints.len());
        for (i, w) in goal.waypoints.iter().enumerate() {
            let v = w.vel_rad_s.clone().unwrap_or_else(|| vec![0.0; self.n]);
            if i == last && v.iter().any(|&x| x != 0.0) {
                return Err(Refusal::Shape(
                    "goal.waypoints: the last waypoint is the goal, where the arm comes to rest \
                     (no vel_rad_s)"
                        .into(),
                ));
            }
            for j in 0..self.n {
                let (lo, hi) = (self.limits.soft_min[j], self.limits.soft_max[j]);
                if !(lo..=hi).contains(&w.q_rad[j]) {
                    return Err(Refusal::SoftLimit {
                        joint: j,
                        q: w.q_rad[j],
                        at: format!("waypoint {i}"),
                        lo,
                        hi,
                    });
                }
            }
            out.push(Target {
                end: (0..self.n)
                    .map(|j| [w.q_rad[j], v[j], 0.0, 0.0, 0.0])
                    .collect(),
                at: w.t_s,
                brake: false,
            });
        }
        Ok(out)
    }

    /// Segments through `targets` from `s0` at `start`: untimed ones at their shortest
    /// feasible duration times `stretch`, timed ones to reach their waypoint at its time
    /// (times `stretch`) after `start`.
    fn timed(
        &self,
        targets: &[Target],
        start: f64,
        s0: &[JointState],
        stretch: f64,
    ) -> Result<PlannedGoal, Refusal> {
        let mut segments = Vec::with_capacity(targets.len());
        let mut from: Vec<JointState> = s0[..self.n].to_vec();
        let mut t = start;
        for (i, target) in targets.iter().enumerate() {
            let d = match target.at {
                Some(at) => {
                    let d = at * stretch - (t - start);
                    if d <= 0.0 {
                        return Err(Refusal::Shape(format!(
                            "goal.waypoints: a waypoint's t_s = {at} s comes before the \
                             previous waypoint can be reached ({:.3} s)",
                            t - start
                        )));
                    }
                    d
                }
                None => {
                    let end = |d: f64| target.end_after(&from, d);
                    self.shortest(t, &from, &end, i)? * stretch
                }
            };
            let end = target.end_after(&from, d);
            let seg = Segment::new(t, d, &from, &end);
            if let Some(v) = self.violation(&seg) {
                return Err(self.refusal(v, i));
            }
            t = seg.t1();
            // The next segment starts from exactly this one's end conditions.
            from = end;
            segments.push(seg);
        }
        let goal = from.iter().map(|s| s[0]).collect();
        Ok(PlannedGoal {
            segments,
            start,
            end: t,
            goal,
            slowdown: stretch,
            peak_vel: Vec::new(),
            peak_torque: Vec::new(),
        })
    }

    /// The shortest feasible duration of a segment from `from` at `t0` to `end(d)`.
    fn shortest(
        &self,
        t0: f64,
        from: &[JointState],
        end: &dyn Fn(f64) -> Vec<JointState>,
        index: usize,
    ) -> Result<f64, Refusal> {
        let fits = |d: f64| self.violation(&Segment::new(t0, d, from, &end(d)));
        // Grow until feasible, then bisect between the last infeasible and the first
        // feasible duration.
        let (mut lo, mut hi) = (0.0, 0.02);
        let mut last = fits(hi);
        while let Some(v) = last {
            if hi > MAX_SEGMENT_S {
                return Err(Refusal::Infeasible {
                    segment: index,
                    why: describe(&v),
                });
            }
            lo = hi;
            hi *= 1.15;
            last = fits(hi);
        }
        while hi - lo > 1e-4 * hi {
            let mid = 0.5 * (lo + hi);
            if fits(mid).is_none() {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        Ok(hi)
    }

    /// The first limit a segment violates, if any: the soft limits and the NDO's speed bound
    /// anywhere on it before the joint limits (the reasons a user can act on first).
    fn violation(&self, seg: &Segment) -> Option<Violation> {
        let l = &self.limits;
        let mut s = [[0.0; DERIVS]; MAX_LINKS];
        let at = |k: usize, s: &mut [JointState]| {
            let t = seg.t0 + (k as f64 / CHECKS as f64) * seg.duration;
            seg.eval(t, s);
            t
        };
        for k in 0..=CHECKS {
            let t = at(k, &mut s[..self.n]);
            for j in 0..self.n {
                if !(l.soft_min[j]..=l.soft_max[j]).contains(&s[j][0]) {
                    return Some(Violation::Soft {
                        joint: j,
                        q: s[j][0],
                        t,
                    });
                }
                if s[j][1].abs() > l.ndo_speed[j] {
                    return Some(Violation::Ndo {
                        joint: j,
                        peak: s[j][1].abs(),
                    });
                }
            }
        }
        for k in 0..=CHECKS {
            at(k, &mut s[..self.n]);
            for j in 0..self.n {
                for (d, what, limit) in [
                    (1, "vel", l.vel[j]),
                    (2, "acc", l.acc[j]),
                    (3, "jerk", l.jerk[j]),
                ] {
                    if s[j][d].abs() > limit {
                        return Some(Violation::Limit {
                            joint: j,
                            what,
                            peak: s[j][d].abs(),
                            limit,
                        });
                    }
                }
            }
        }
        self.torque_violation(seg)
    }

    /// The first point of `seg` where |u_d| + reserve exceeds the drive torque.
    fn torque_violation(&self, seg: &Segment) -> Option<Violation> {
        let l = &self.limits;
        if l.torque.iter().all(|t| t.is_infinite()) {
            return None;
        }
        let mut r = RefPoint::default();
        for k in 0..=TORQUE_CHECKS {
            let t = seg.t0 + (k as f64 / TORQUE_CHECKS as f64) * seg.duration;
            self.ff.at(t, |t, o| seg.eval(t, o), &mut r);
            for j in 0..self.n {
                if r.u[j].abs() + l.reserve[j] > l.torque[j] {
                    return Some(Violation::Torque {
                        joint: j,
                        need: r.u[j].abs(),
                        t,
                    });
                }
            }
        }
        None
    }

    /// The first budget violation of `planned` on `current`: the largest excess of
    /// |u_d| + reserve over the drive torque.
    fn budget(&self, current: &Trajectory, planned: &PlannedGoal) -> Option<Over> {
        let traj = current.spliced(planned.start, planned.segments.clone());
        let l = &self.limits;
        let mut worst: Option<(f64, Over)> = None;
        self.scan(&traj, planned.start, planned.end, |r| {
            for j in 0..self.n {
                let excess = r.u[j].abs() + l.reserve[j] - l.torque[j];
                if excess > 0.0 && worst.as_ref().is_none_or(|(w, _)| excess > *w) {
                    worst = Some((
                        excess,
                        Over {
                            joint: j,
                            need: r.u[j].abs(),
                            t: r.t,
                            reserve: l.reserve[j],
                            limit: l.torque[j],
                        },
                    ));
                }
            }
        });
        worst.map(|(_, r)| r)
    }

    /// The smallest stretch (to 1 %) at which the goal fits the budget.
    fn fitting_slowdown(
        &self,
        current: &Trajectory,
        targets: &[Target],
        start: f64,
        s0: &[JointState],
    ) -> Option<f64> {
        let fits = |f: f64| {
            self.timed(targets, start, s0, f)
                .ok()
                .is_some_and(|p| self.budget(current, &p).is_none())
        };
        let (mut lo, mut hi) = (1.0, 1.2);
        while !fits(hi) {
            if hi > MAX_SLOWDOWN {
                return None;
            }
            lo = hi;
            hi *= 1.2;
        }
        while hi - lo > 0.01 * hi {
            let mid = 0.5 * (lo + hi);
            if fits(mid) {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        Some(hi)
    }

    /// Peak speed and feed-forward torque of the planned goal.
    fn peaks(&self, current: &Trajectory, planned: &mut PlannedGoal) {
        let traj = current.spliced(planned.start, planned.segments.clone());
        let (mut v, mut u) = (vec![0.0_f64; self.n], vec![0.0_f64; self.n]);
        self.scan(&traj, planned.start, planned.end, |r| {
            for j in 0..self.n {
                v[j] = v[j].max(r.q[j][1].abs());
                u[j] = u[j].max(r.u[j].abs());
            }
        });
        planned.peak_vel = v;
        planned.peak_torque = u;
    }

    /// The reference of `traj` every `budget_step` from `t0` to `t1` (both included).
    fn scan(&self, traj: &Trajectory, t0: f64, t1: f64, mut each: impl FnMut(&RefPoint)) {
        let steps = ((t1 - t0) / self.budget_step).ceil().max(1.0) as usize;
        let mut r = RefPoint::default();
        for k in 0..=steps {
            let t = (t0 + k as f64 * self.budget_step).min(t1);
            self.ff.at(t, |t, o| traj.eval(t, o), &mut r);
            each(&r);
        }
    }
}

/// The worst excess of a plan over the torque budget.
#[derive(Debug, Clone, Copy)]
struct Over {
    joint: usize,
    need: f64,
    t: f64,
    reserve: f64,
    limit: f64,
}

impl Over {
    fn refusal(self, hint: String) -> Refusal {
        Refusal::Torque {
            joint: self.joint,
            need: self.need,
            t: self.t,
            reserve: self.reserve,
            limit: self.limit,
            hint,
        }
    }
}

/// Where one segment goes.
#[derive(Debug, Clone)]
struct Target {
    /// End states (n).
    end: Vec<JointState>,
    /// When the goal says to be there [s after the goal's start].
    at: Option<f64>,
    /// A cancel's stop: the end is where braking from the start takes each joint.
    brake: bool,
}

impl Target {
    /// Braking from `from` to rest, wherever that ends.
    fn brake(from: &[JointState]) -> Self {
        Self {
            end: from.iter().map(|s| [s[0], 0.0, 0.0, 0.0, 0.0]).collect(),
            at: None,
            brake: true,
        }
    }

    /// The end states for a segment of duration `d` from `from`.
    fn end_after(&self, from: &[JointState], d: f64) -> Vec<JointState> {
        if !self.brake {
            return self.end.clone();
        }
        // Braking to rest: each joint stops where the segment's acceleration is least in the
        // least-squares sense. The segment is A(τ) + Δ B(τ), A ending at rest at the start
        // position and B the unit rest-to-rest step, so the best Δ is −⟨A'', B''⟩ / ⟨B'', B''⟩.
        let at_start: Vec<JointState> = from.iter().map(|s| [s[0], 0.0, 0.0, 0.0, 0.0]).collect();
        let a = Segment::new(0.0, d, from, &at_start);
        let zero = [[0.0; DERIVS]];
        let unit = Segment::new(0.0, d, &zero, &[[1.0, 0.0, 0.0, 0.0, 0.0]]);
        const POINTS: usize = 64;
        (0..from.len())
            .map(|j| {
                let (mut ab, mut bb) = (0.0, 0.0);
                for k in 0..=POINTS {
                    let tau = k as f64 / POINTS as f64;
                    let (aa, b) = (a.derivative_at(j, 2, tau), unit.derivative_at(0, 2, tau));
                    ab += aa * b;
                    bb += b * b;
                }
                [from[j][0] - ab / bb, 0.0, 0.0, 0.0, 0.0]
            })
            .collect()
    }
}

fn describe(v: &Violation) -> String {
    match v {
        Violation::Soft { joint, q, t } => {
            format!("joint {joint} reaches {q:.4} rad at t = {t:.3} s, outside its soft limits")
        }
        Violation::Ndo { joint, peak } => {
            format!("joint {joint} reaches {peak:.3} rad/s, above ndo.max_joint_speed_rad_s")
        }
        Violation::Limit {
            joint,
            what,
            peak,
            limit,
        } => format!("joint {joint} needs {what} {peak:.4} > {limit}"),
        Violation::Torque { joint, need, t } => format!(
            "joint {joint} needs {need:.2} N m of feed-forward at t = {t:.3} s, beyond the \
             drive torque less the reserve"
        ),
    }
}

impl Planner {
    fn refusal(&self, v: Violation, segment: usize) -> Refusal {
        let l = &self.limits;
        match v {
            Violation::Soft { joint, q, t } => Refusal::SoftLimit {
                joint,
                q,
                at: format!("the path at t = {t:.3} s"),
                lo: l.soft_min[joint],
                hi: l.soft_max[joint],
            },
            Violation::Ndo { joint, peak } => Refusal::NdoSpeed {
                joint,
                peak,
                bound: l.ndo_speed[joint],
            },
            Violation::Limit {
                joint,
                what,
                peak,
                limit,
            } => Refusal::Limit {
                joint,
                segment,
                what,
                peak,
                limit,
            },
            Violation::Torque { joint, need, t } => Refusal::Torque {
                joint,
                need,
                t,
                reserve: l.reserve[joint],
                limit: l.torque[joint],
                hint: String::new(),
            },
        }
    }
}
