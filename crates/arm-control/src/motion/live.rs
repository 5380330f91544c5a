//! Live goals: what a stage needs to take a goal while its loop runs (`arm-move`, a
//! script), off the loop and on it.
//!
//! A goal travels as the live change `motion.goal = <text>` ([`crate::goal::GoalSpec::to_text`])
//! for one cycle k. Each stage's parameter thread plans it on the motion in force, at k
//! ([`plan`]); the plan is deterministic, so both stages build the same motion bit for bit
//! and describe it alike (the client checks). Its basis is the motion it was planned on (its
//! [`Tracking::generation`]) and whether the loop held at an abort then: the loop declines a
//! goal whose basis it no longer has ([`Swap::check`]), and both stages see the same angles,
//! so they decline alike. The loop tells the thread where it holds after an abort through an
//! [`AbortCell`]: a goal planned after an abort starts from that hold.

use std::sync::atomic::{fence, AtomicU64, Ordering};
use std::sync::Arc;

use shared_types::MAX_LINKS;

use crate::config::Scenario;
use crate::goal::{GoalSpec, GOAL_PARAM};
use crate::motion::schedule::Blend;
use crate::motion::{Abort, Monitor, MotionError, Tracking};

/// What the loop swaps in for a live goal: the new motion (and a copy for a stage's reset),
/// and the basis it was planned on. After the swap it holds the old motion, dropped off the
/// loop.
#[derive(Debug, Clone)]
pub struct Swap {
    /// The motion with the goal.
    pub next: Option<Arc<Tracking>>,
    /// The same, for the stage's fresh copy.
    pub fresh: Option<Arc<Tracking>>,
    /// [`Tracking::generation`] of the motion it was planned on.
    pub base_generation: u64,
    /// The abort (its cycle) the loop held at when it was planned.
    pub aborted_at: Option<u64>,
}

impl Swap {
    /// Whether the loop, running `current` with the watch `m`, still has this goal's basis.
    /// Allocates nothing.
    #[inline]
    pub fn check(&self, current: Option<&Tracking>, m: &Monitor) -> Result<(), &'static str> {
        if current.map(Tracking::generation) != Some(self.base_generation) {
            return Err(
                "the motion changed after the goal was planned (a goal before it was \
                        declined)",
            );
        }
        if m.aborted.map(|a| a.cycle) != self.aborted_at {
            return Err(
                "the motion was aborted on its path tolerance after the goal was \
                        planned; give it again (it then starts from the hold)",
            );
        }
        Ok(())
    }

    /// Whether the goal resumes the motion after an abort.
    pub fn resumes(&self) -> bool {
        self.aborted_at.is_some()
    }
}

/// A live goal planned: the motion with it, what both stages say about it, and the swap.
#[derive(Debug)]
pub struct Planned {
    /// The motion with the goal.
    pub tracking: Arc<Tracking>,
    /// What the goal is and when it runs, the same words on every stage.
    pub description: String,
    /// What the loop swaps in.
    pub swap: Swap,
}

/// Plans the goal `text` for cycle `k` on the motion `t` of scenario `s`, from the hold of
/// `aborted` if the loop holds at an abort. Design-time: allocates.
pub fn plan(
    s: &Scenario,
    t: &Tracking,
    text: &str,
    k: u64,
    aborted: Option<Abort>,
) -> Result<Planned, String> {
    let goal = GoalSpec::from_text(text)?;
    goal.check_shape(t.trajectory().n(), "motion.goal")?;
    let next = t
        .with_goal(s, &goal, k, aborted.as_ref())
        .map_err(|e| match e {
            MotionError::Refused { why, .. } => why.to_string(),
            other => other.to_string(),
        })?;
    let Some(g) = next.goals().last() else {
        return Err("the goal was planned but is not in the motion".into());
    };
    let p = &g.planned;
    let peak = p
        .peak_vel
        .iter()
        .map(|v| format!("{v:.3}"))
        .collect::<Vec<_>>()
        .join(", ");
    let mut description = format!(
        "goal {}{} from t = {:.3} s to {:.3} s, to [{}], peak speed [{peak}] rad/s",
        g.index,
        if g.cancel { " (cancel)" } else { "" },
        p.start,
        p.end,
        p.goal
            .iter()
            .map(|q| format!("{q:.4}"))
            .collect::<Vec<_>>()
            .join(", "),
    );
    if p.slowdown > 1.0 {
        description.push_str(&format!(
            ", slowed down {:.2}x for the torque budget",
            p.slowdown
        ));
    }
    if let Some(a) = &aborted {
        description.push_str(&format!(
            ", from the hold of the abort at cycle {}",
            a.cycle
        ));
    }
    let tracking = Arc::new(next);
    Ok(Planned {
        swap: Swap {
            next: Some(tracking.clone()),
            fresh: Some(tracking.clone()),
            base_generation: t.generation(),
            aborted_at: aborted.map(|a| a.cycle),
        },
        tracking,
        description,
    })
}

/// `motion.goal = text` for cycle `at_cycle` on the motion `tracking` (`None`: the scenario
/// has no `[motion]`), from the hold if the loop holds at an abort of that very motion: the
/// plan and the goal's canonical text. Shared by both stages, so both plan alike.
pub fn prepare_goal(
    s: &Scenario,
    tracking: Option<&Tracking>,
    abort: &AbortCell,
    text: &str,
    at_cycle: u64,
) -> Result<(Planned, String), String> {
    let Some(t) = tracking else {
        return Err(format!(
            "{GOAL_PARAM}: the scenario has no [motion] section (the limits and tolerances \
             goals are planned and checked with); add one to give goals"
        ));
    };
    let aborted = abort
        .read()
        .filter(|_| abort.generation() == t.generation());
    let p = plan(s, t, text, at_cycle, aborted)?;
    let canonical = GoalSpec::from_text(text)?.to_text();
    Ok((p, canonical))
}

/// A goal's `previous` value: the last live goal, or the scenario's motion.
pub fn previous_goal(goal: &str) -> String {
    if goal.is_empty() {
        "the scenario's".into()
    } else {
        goal.to_owned()
    }
}

/// The listing's motion lines: the last live goal and the goals in force.
pub fn goal_listing(tracking: Option<&Tracking>, goal: &str) -> String {
    let Some(t) = tracking else {
        return String::new();
    };
    let mut out = format!("{GOAL_PARAM} = {}\n", previous_goal(goal));
    out.push_str(&format!("{CYCLE_TAG}{}\n", t.dt()));
    for g in t.goals().iter().rev().take(3).rev() {
        out.push_str(&format!(
            "# goal {}{}: t = {:.3} .. {:.3} s, to {:?}\n",
            g.index,
            if g.live { " (live)" } else { "" },
            g.planned.start,
            g.planned.end,
            g.planned.goal
        ));
    }
    out
}

/// The listing's line giving the cycle period, which `arm-move` converts times with.
pub const CYCLE_TAG: &str = "# motion.cycle_s = ";

/// No abort, in [`AbortCell`]'s cycle.
const NO_ABORT: u64 = u64::MAX;

/// Where a loop holds after an abort, for its parameter thread: a seqlock of atomics, written
/// by the loop (allocation-free, never blocking), read by the thread.
#[derive(Debug)]
pub struct AbortCell {
    /// [`Tracking::generation`] of the motion the loop runs (a goal planned on another is
    /// not planned on what the loop holds at).
    generation: AtomicU64,
    seq: AtomicU64,
    cycle: AtomicU64,
    joint: AtomicU64,
    error: AtomicU64,
    hold: [AtomicU64; MAX_LINKS],
    blend_i: AtomicU64,
    blend_alpha: AtomicU64,
}

impl Default for AbortCell {
    fn default() -> Self {
        Self {
            generation: AtomicU64::new(0),
            seq: AtomicU64::new(0),
            cycle: AtomicU64::new(NO_ABORT),
            joint: AtomicU64::new(0),
            error: AtomicU64::new(0),
            hold: std::array::from_fn(|_| AtomicU64::new(0)),
            blend_i: AtomicU64::new(0),
            blend_alpha: AtomicU64::new(0),
        }
    }
}

impl AbortCell {
    /// A cell shared by a loop and its thread.
    pub fn shared() -> Arc<Self> {
        Arc::new(Self::default())
    }

    /// The loop runs the motion of this generation. Allocates nothing.
    pub fn set_generation(&self, g: u64) {
        self.generation.store(g, Ordering::Release);
    }

    /// The generation of the motion the loop runs.
    pub fn generation(&self) -> u64 {
        self.generation.load(Ordering::Acquire)
    }

    /// The loop holds at `a` (`None`: it does not). Allocates nothing.
    pub fn publish(&self, a: Option<&Abort>) {
        let s = self.seq.load(Ordering::Relaxed);
        self.seq.store(s.wrapping_add(1), Ordering::Relaxed);
        fence(Ordering::Release);
        match a {
            Some(a) => {
                self.joint.store(a.joint as u64, Ordering::Relaxed);
                self.error.store(a.error.to_bits(), Ordering::Relaxed);
                for (c, q) in self.hold.iter().zip(a.hold) {
                    c.store(q.to_bits(), Ordering::Relaxed);
                }
                self.blend_i.store(a.blend.i as u64, Ordering::Relaxed);
                self.blend_alpha
                    .store(a.blend.alpha.to_bits(), Ordering::Relaxed);
                self.cycle.store(a.cycle, Ordering::Relaxed);
            }
            None => self.cycle.store(NO_ABORT, Ordering::Relaxed),
        }
        self.seq.store(s.wrapping_add(2), Ordering::Release);
    }

    /// The abort the loop holds at, if any (a consistent copy).
    pub fn read(&self) -> Option<Abort> {
        loop {
            let s1 = self.seq.load(Ordering::Acquire);
            if s1 % 2 == 1 {
                std::hint::spin_loop();
                continue;
            }
            let cycle = self.cycle.load(Ordering::Relaxed);
            let a = Abort {
                cycle,
                joint: self.joint.load(Ordering::Relaxed) as usize,
                error: f64::from_bits(self.error.load(Ordering::Relaxed)),
                hold: std::array::from_fn(|j| f64::from_bits(self.hold[j].load(Ordering::Relaxed))),
                blend: Blend {
                    i: self.blend_i.load(Ordering::Relaxed) as usize,
                    alpha: f64::from_bits(self.blend_alpha.load(Ordering::Relaxed)),
                },
            };
            fence(Ordering::Acquire);
            if self.seq.load(Ordering::Relaxed) == s1 {
                return (cycle != NO_ABORT).then_some(a);
            }
        }
    }
}
