//! A run's motion as its stages ran it, rebuilt after the run: the scenario's motion with
//! each live goal spliced in at the cycle it took effect (from the hold of an abort when the
//! loop held at one), and the goal events of every cycle, by the stages' own watch
//! ([`Tracking::at_measured`]) replayed on the link angles they were given. The stages plan
//! deterministically, so this is the motion they ran, bit for bit.

use arm_control::config::Scenario;
use arm_control::motion::{live, Abort, GoalEvent, Monitor, RefNow, Tracking};
use arm_control::record::RunRecord;

/// The motion of a run and what its watch saw.
#[derive(Debug, Clone)]
pub struct Replay {
    /// The motion in force at the run's end.
    pub tracking: Tracking,
    /// Every goal event, with its cycle.
    pub events: Vec<(u64, GoalEvent)>,
    /// Every abort, with the cycle a goal resumed the motion after it (if one did).
    pub aborts: Vec<(Abort, Option<u64>)>,
    /// Live goals that could not be planned again (the run's records differ from what the
    /// stages saw): the cycle and why.
    pub unplanned: Vec<(u64, String)>,
}

/// Replays `run` on the scenario `s`'s motion `t0`, with the live goals `live` (the cycle
/// each took effect at and its text, in order).
pub fn replay(run: &RunRecord, t0: &Tracking, s: &Scenario, live: &[(u64, String)]) -> Replay {
    let mut t = t0.clone();
    let mut m = Monitor::default();
    let mut now = RefNow::default();
    let mut out = Replay {
        tracking: t0.clone(),
        events: Vec::new(),
        aborts: Vec::new(),
        unplanned: Vec::new(),
    };
    let mut next = live.iter().peekable();
    for r in &run.records {
        while let Some((k, text)) = next.next_if(|e| e.0 <= r.seq) {
            match live::plan(s, &t, text, *k, m.aborted) {
                Ok(p) => {
                    if p.swap.resumes() {
                        if let Some(a) = out.aborts.last_mut() {
                            a.1 = Some(*k);
                        }
                        m.resume();
                    }
                    t = (*p.tracking).clone();
                }
                Err(why) => out.unplanned.push((*k, why)),
            }
        }
        if t.at_measured(r.seq, &r.q_l[..run.n], &mut m, &mut now) {
            if let Some(a) = m.aborted {
                out.aborts.push((a, None));
            }
        }
        out.events.extend(m.events().map(|e| (r.seq, e)));
    }
    out.tracking = t;
    out
}
