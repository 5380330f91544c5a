//! `summary.json`: the numbers of one run that the paper reports, plus, for multi-process
//! runs, latency, deadline and safe-stop statistics.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;

use arm_control::motion::{Abort, Tracking};
use arm_control::record::RunRecord;
use serde::{Deserialize, Deserializer, Serialize};

/// The shared summary types `summary.json` is made of, re-exported so that its readers (the
/// benchmarks) need this crate only.
pub use arm_schema::{HostJitter, LatencySummary, LoopCost, ParamChangeRecord, SafeStop};

/// Window at the end of a run over which the steady-state error is taken [s].
pub const STEADY_STATE_WINDOW_S: f64 = 5.0;
/// Window at the end of a run over which the NDO RMS error is taken [s].
pub const NDO_RMS_WINDOW_S: f64 = 10.0;

/// The host's figures of one run: the preflight's wake-up jitter (the launcher's
/// `arm_ipc::preflight::measure`, written flat into `summary.json`'s `host` object) and
/// the steal while this run ran.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Host {
    /// The preflight's measurement, its fields at the top level of `host`.
    #[serde(flatten)]
    pub preflight: HostJitter,
    /// Hypervisor steal while this run ran \[% of all CPU time\] (/proc/stat before and after).
    #[serde(default)]
    pub steal_pct_during_run: Option<f64>,
}

#[cfg(test)]
impl Host {
    /// A preflight of 1 s at 1 kHz that saw one 21 ms pause: the tests' fixture.
    pub(crate) fn example() -> Self {
        Self {
            preflight: HostJitter {
                duration_s: 1.0,
                period_ns: 1_000_000,
                wakeups: 1000,
                late_p50_ns: 52_000,
                late_p99_ns: 180_000,
                late_p9999_ns: 9_200_000,
                late_max_ns: 21_000_000,
                late_over_period: 1,
                late_over_period_ns: vec![21_000_000],
                steal_pct: Some(0.5),
                cpus: vec![0],
            },
            steal_pct_during_run: None,
        }
    }
}

/// A stale-command stop at cycle 9634 after 20.3 ms of host stall: the tests' fixture.
#[cfg(test)]
pub(crate) fn example_stale_stop() -> SafeStop {
    SafeStop {
        fault: arm_schema::Fault::StaleCommand,
        cycle: 9634,
        last_good_cycle: 9612,
        time_to_safe_ns: 22_400_000,
        host_stall_ns: 20_300_000,
        stale_ticks: 2,
        at_mono_ns: 0,
        detail: "no fresh valid torque command for 2 periods".into(),
    }
}

/// A loop of 2 s that used 12.5 % of a core and allocated 3 times: the tests' fixture.
#[cfg(test)]
pub(crate) fn example_loop_cost() -> LoopCost {
    LoopCost {
        cpu_pct: 12.5,
        cpu_s: 0.25,
        wall_s: 2.0,
        allocs_in_loop: 3,
        loop_thread_allocs: 2,
        allocs_per_cycle: 0.0015,
        allocs_in_iceoryx2_loan: 2,
        own_allocs_per_cycle: 0.0,
        alloc_counting: true,
    }
}

/// What the processes of a run found invalid (`invalid_inputs` of `summary.json`). Any of it
/// makes the run not completed: the loop ran on, or stopped for, data it could not use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct InvalidInputs {
    /// Sensor readings the driver refused (non-finite, or a jump beyond the speed limit):
    /// `invalid_readings` of `driver_summary.json`; the first is a `sensor_invalid` safe stop.
    pub sensor_readings: u64,
    /// Estimates the estimator published flagged invalid (its input or its result was not
    /// finite): `invalid_inputs` of `estimator_summary.json`.
    pub estimator: u64,
    /// Commands the controller published flagged invalid (answers to invalid estimates):
    /// `invalid_inputs` of `controller_summary.json`.
    pub controller: u64,
    /// Flagged commands the driver took for no command (`flagged_commands`).
    pub flagged_commands: u64,
    /// Outputs the loop's other stages (of a `--topology` beyond the default loop)
    /// published flagged invalid, together.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub other_stages: u64,
}

fn is_zero(v: &u64) -> bool {
    *v == 0
}

impl InvalidInputs {
    /// Whether anything was invalid.
    pub fn any(&self) -> bool {
        self.sensor_readings
            + self.estimator
            + self.controller
            + self.flagged_commands
            + self.other_stages
            > 0
    }

    /// "sensor readings R, estimator E, controller C, flagged commands F" (and "other
    /// stages O" when there are any).
    pub fn describe(&self) -> String {
        let mut s = format!(
            "sensor readings {}, estimator {}, controller {}, flagged commands {}",
            self.sensor_readings, self.estimator, self.controller, self.flagged_commands
        );
        if self.other_stages > 0 {
            s += &format!(", other stages {}", self.other_stages);
        }
        s
    }
}

/// Contents of `summary.json`.
///
/// Non-finite floats are written as `null` by serde_json; reading `null` back into an `f64`
/// field gives NaN, so a summary of a diverged run still round-trips. A run that ended in the
/// safe state or did not complete has `completed: false` and `null` steady-state and NDO
/// errors (see [`Summary::withhold_control_result`]): figures over samples after a safe stop
/// describe the safe action, not the controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Scenario name (e.g. "paper_two_link").
    pub scenario: String,
    /// Whether NDO compensation was on.
    pub ndo: bool,
    /// Loop rate [Hz].
    pub rate_hz: f64,
    /// Number of control cycles recorded.
    pub cycles: u64,
    /// Number of links n.
    pub n_links: usize,
    /// LQR gain K, rows = inputs (eq. 48 convention), columns = the 4n states.
    pub lqr_gain: Vec<Vec<f64>>,
    /// State observer gain G^T of eq. (49), row by row.
    pub observer_gain: Vec<Vec<f64>>,
    /// NDO gain c used.
    #[serde(deserialize_with = "f64_or_nan")]
    pub ndo_c: f64,
    /// Lower bound on c from the paper's formula (eq. 32/36/40).
    #[serde(deserialize_with = "f64_or_nan")]
    pub ndo_c_bound_paper: f64,
    /// Numerically tight lower bound on c.
    #[serde(deserialize_with = "f64_or_nan")]
    pub ndo_c_bound_tight: f64,
    /// Per link: max |q_L,i − setpoint_rad_i| over the last [`STEADY_STATE_WINDOW_S`] [rad].
    #[serde(deserialize_with = "vec_f64_or_nan")]
    pub steady_state_error_rad: Vec<f64>,
    /// The link setpoint the steady-state error is taken from [rad]: the configured one, or
    /// the last live `lqr.setpoint_rad` change's.
    #[serde(default)]
    pub setpoint_rad: Vec<f64>,
    /// Per channel (links then motors): RMS of f - f_hat over the last [`NDO_RMS_WINDOW_S`]
    /// [N m].
    #[serde(deserialize_with = "vec_f64_or_nan")]
    pub ndo_rms_error: Vec<f64>,
    /// Execution mode of a multi-process run (absent for the in-process simulator).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<String>,
    /// Latency percentiles per measured path: the driver's hops, `loop` and `tick_late`,
    /// and `estimator_compute` / `controller_compute`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latency_ns: Option<BTreeMap<String, LatencySummary>>,
    /// Number of cycles whose deadline was missed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub deadline_misses: Option<u64>,
    /// Of the deadline misses, those on ticks the host started late (it did not run the
    /// driver in time): misses the host caused, not the stack.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub deadline_misses_host: Option<u64>,
    /// Number of sensor samples lost between processes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lost_samples: Option<u64>,
    /// Per process (`plant`, `estimator`, `controller`): CPU use and heap allocations of its
    /// loop, as each process measured it (the `process` of its summary file).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub processes: Option<BTreeMap<String, LoopCost>>,
    /// Driver-specific counters (e.g. rejected datagrams of the UDP bridge).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub driver_counters: Option<BTreeMap<String, u64>>,
    /// Invalid inputs the processes counted (multi-process runs): any makes `completed`
    /// false.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub invalid_inputs: Option<InvalidInputs>,
    /// Safe stop, if one happened (always written; `null` when nothing happened).
    #[serde(default)]
    pub safe_stop: Option<SafeStop>,
    /// Whether the run completed cleanly: every process finished normally, the arm never
    /// entered its safe state and no process found an input invalid (`invalid_inputs`). Only then are `steady_state_error_rad` and `ndo_rms_error`
    /// computed (else `null`). Summaries written before this field existed read as `true`.
    #[serde(default = "yes")]
    pub completed: bool,
    /// The host's preflight jitter and the steal during this run (real-time runs with the
    /// preflight on).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub host: Option<Host>,
    /// Live parameter changes (`arm-param set`, `--param-script`) and the cycle each took
    /// effect at, in order; the gains and bounds above are those the run started with.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub param_changes: Vec<ParamChangeRecord>,
    /// How the arm followed its motion reference, and each goal's result (runs with
    /// `[motion]` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tracking: Option<TrackingSummary>,
    /// Live parameter changes committed but never applied (the run ended before their cycle,
    /// or a change before them made them invalid), with the reason.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub param_unapplied: Vec<arm_schema::UnappliedChangeRecord>,
    /// Clients' live changes refused before anything changed (the estimator's record).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub param_refused: Vec<arm_schema::RefusedChangeRecord>,
    /// Human-readable warnings (design and run).
    #[serde(default)]
    pub warnings: Vec<String>,
}

fn yes() -> bool {
    true
}

fn f64_or_nan<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn vec_f64_or_nan<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
    Ok(Vec::<Option<f64>>::deserialize(d)?
        .into_iter()
        .map(|x| x.unwrap_or(f64::NAN))
        .collect())
}

/// The design quantities a [`Summary`] reports, as plain numbers.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DesignInfo {
    /// LQR gain K, rows = inputs.
    pub lqr_gain: Vec<Vec<f64>>,
    /// Observer gain G^T, row by row.
    pub observer_gain: Vec<Vec<f64>>,
    /// NDO gain c used.
    pub ndo_c: f64,
    /// Paper-formula bound on c.
    pub ndo_c_bound_paper: f64,
    /// Tight bound on c.
    pub ndo_c_bound_tight: f64,
    /// The link setpoint the design regulates to [rad] (n entries).
    pub setpoint_rad: Vec<f64>,
    /// Design warnings, copied into [`Summary::warnings`].
    pub warnings: Vec<String>,
}

impl From<&arm_control::design::Design> for DesignInfo {
    fn from(d: &arm_control::design::Design) -> Self {
        // Inherent methods and `Index` of the matrix type: no direct faer dependency needed.
        let lqr = &d.lqr_gain;
        let obs = &d.observer_gain;
        Self {
            lqr_gain: (0..lqr.nrows())
                .map(|i| (0..lqr.ncols()).map(|j| lqr[(i, j)]).collect())
                .collect(),
            observer_gain: (0..obs.nrows())
                .map(|i| (0..obs.ncols()).map(|j| obs[(i, j)]).collect())
                .collect(),
            ndo_c: d.ndo_c,
            ndo_c_bound_paper: d.ndo_c_bound_paper,
            ndo_c_bound_tight: d.ndo_c_bound_tight,
            setpoint_rad: d.x_op[..d.n].to_vec(),
            warnings: d.warnings.clone(),
        }
    }
}

/// The motion of a run, judged on its records: `tracking_*_rad` per link from the first
/// goal's start to the last goal's end, and every goal's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackingSummary {
    /// Start of the first goal [s].
    pub from_s: f64,
    /// End of the last goal's reference [s].
    pub to_s: f64,
    /// RMS of |q_L − q_d| per link over the span [rad].
    #[serde(deserialize_with = "vec_f64_or_nan")]
    pub tracking_rms_rad: Vec<f64>,
    /// Largest |q_L − q_d| per link over the span [rad].
    #[serde(deserialize_with = "vec_f64_or_nan")]
    pub tracking_max_rad: Vec<f64>,
    /// The goals in the order given.
    pub goals: Vec<GoalResult>,
    /// The last abort on a path tolerance, if one happened.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub aborted: Option<AbortSummary>,
    /// Every goal event, in cycle order (accepted, refused, declined, started, preempted,
    /// succeeded, goal_tolerance_missed, aborted).
    #[serde(default)]
    pub events: Vec<GoalEventRecord>,
}

/// An abort on a path tolerance: the arm held where it was, under control.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AbortSummary {
    /// When [s].
    pub t_s: f64,
    /// The joint beyond its tolerance (0-based).
    pub joint: usize,
    /// How far it was from its reference [rad].
    pub error_rad: f64,
    /// Where the arm held since [rad].
    pub hold_rad: Vec<f64>,
}

/// One goal: as planned, and how it ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GoalResult {
    /// Its number in the run: the scenario's goals first (their index in `[[motion.goal]]`),
    /// then the live ones in the order they took effect.
    pub index: usize,
    /// Given while the loop ran (`arm-move`, a script).
    #[serde(default)]
    pub live: bool,
    /// A cancel.
    pub cancel: bool,
    /// Its reference's start and end [s].
    pub start_s: f64,
    /// When its reference reached the goal [s].
    pub end_s: f64,
    /// The goal [rad].
    pub goal_rad: Vec<f64>,
    /// The factor its timing was stretched by to fit the torque budget.
    pub slowdown: f64,
    /// Peak reference speed per joint [rad/s].
    pub peak_vel_rad_s: Vec<f64>,
    /// Peak feed-forward torque per joint [N m].
    pub peak_torque_nm: Vec<f64>,
    /// `succeeded`, `preempted`, `aborted` (its path tolerance: see `aborted`), `not_started`
    /// (an abort came first), `superseded` (a later goal replaced it before it started),
    /// `path_tolerance_exceeded`, `goal_tolerance_missed` or `unfinished` (the run ended
    /// first).
    pub result: String,
    /// What happened: which joint, by how much, when.
    pub detail: String,
}

/// One goal event of a run, in `summary.json` (the same as on `/arm/motion` in `run.mcap`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GoalEventRecord {
    /// The cycle it happened at (accepted: the cycle the goal took effect at; refused: the
    /// loop's cycle then, if it ran).
    pub cycle: Option<u64>,
    /// `accepted`, `refused`, `declined`, `started`, `preempted`, `succeeded`,
    /// `goal_tolerance_missed` or `aborted`.
    pub event: String,
    /// The goal's number (absent for a refused or declined live goal).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal: Option<usize>,
    /// What happened, or the goal.
    pub detail: String,
}

impl GoalEventRecord {
    /// The record of a watch event at cycle `k` of motion `t`.
    pub fn of_watch(k: u64, e: &arm_control::motion::GoalEvent, t: &Tracking) -> Self {
        use arm_control::motion::GoalEvent as E;
        let l = t.limits();
        let (event, goal, detail) = match *e {
            E::Started { goal } => ("started", goal, String::new()),
            E::Preempted { goal, by } => ("preempted", goal, format!("by goal {by}")),
            E::Succeeded { goal } => ("succeeded", goal, String::new()),
            E::GoalToleranceMissed { goal, joint, error } => (
                "goal_tolerance_missed",
                goal,
                format!(
                    "joint {joint} was {error:.4} rad from the goal (tolerance {})",
                    l.goal_tolerance[joint]
                ),
            ),
            E::Aborted { goal, joint, error } => (
                "aborted",
                goal,
                format!(
                    "joint {joint} was {error:.4} rad off its reference (path tolerance {}); \
                     held there under control",
                    l.path_tolerance[joint]
                ),
            ),
        };
        Self {
            cycle: Some(k),
            event: event.into(),
            goal: Some(goal),
            detail,
        }
    }
}

impl TrackingSummary {
    /// The motion of `run` as its stages ran it (`r`, [`crate::replay`]), judged on the run's
    /// records; `changes`: the live goals' accepted, declined and refused events.
    pub fn of(
        run: &RunRecord,
        r: &crate::replay::Replay,
        changes: Vec<GoalEventRecord>,
    ) -> Option<Self> {
        let t = &r.tracking;
        let (from_s, to_s) = t.motion_span()?;
        let (rms, max) = run.tracking_error(from_s, to_s);
        let rate = run.rate_hz;
        let aborted = r.aborts.last().map(|(a, _)| AbortSummary {
            t_s: a.cycle as f64 / rate,
            joint: a.joint,
            error_rad: a.error,
            hold_rad: a.hold[..run.n].to_vec(),
        });
        let mut goals: Vec<GoalResult> = t
            .goals()
            .iter()
            .map(|g| goal_result(run, t, g, &r.aborts))
            .chain(t.superseded().iter().map(|(g, by)| {
                let mut res = goal_result(run, t, g, &[]);
                res.result = "superseded".into();
                res.detail = format!("replaced by goal {by} before it started");
                res
            }))
            .collect();
        goals.sort_by_key(|g| g.index);
        let mut events = changes;
        events.extend(
            r.events
                .iter()
                .map(|(k, e)| GoalEventRecord::of_watch(*k, e, t)),
        );
        events.extend(r.unplanned.iter().map(|(k, why)| GoalEventRecord {
            cycle: Some(*k),
            event: "replay_failed".into(),
            goal: None,
            detail: format!("the live goal could not be planned again from the records: {why}"),
        }));
        events.sort_by_key(|e| e.cycle.unwrap_or(0));
        Some(Self {
            from_s,
            to_s,
            tracking_rms_rad: rms,
            tracking_max_rad: max,
            goals,
            aborted,
            events,
        })
    }
}

/// Whether goal `g` held its path tolerance and reached its goal tolerance in time.
fn goal_result(
    run: &RunRecord,
    t: &Tracking,
    g: &arm_control::motion::GoalRun,
    aborts: &[(Abort, Option<u64>)],
) -> GoalResult {
    let (n, l, p) = (run.n, t.limits(), &g.planned);
    let end = g.preempted_at.unwrap_or(p.end);
    let outcome = |result: &str, detail: String| GoalResult {
        index: g.index,
        live: g.live,
        cancel: g.cancel,
        start_s: p.start,
        end_s: p.end,
        goal_rad: p.goal.clone(),
        slowdown: p.slowdown,
        peak_vel_rad_s: p.peak_vel.clone(),
        peak_torque_nm: p.peak_torque.clone(),
        result: result.to_owned(),
        detail,
    };
    if let Some((result, detail)) = abort_outcome(aborts, p, end, run.rate_hz, l, n) {
        return outcome(result, detail);
    }
    let path = run
        .records
        .iter()
        .filter(|r| r.t >= p.start && r.t < end)
        .find_map(|r| {
            (0..n)
                .find(|&j| (r.q_l[j] - r.qd[j]).abs() > l.path_tolerance[j])
                .map(|j| (r.t, j, (r.q_l[j] - r.qd[j]).abs()))
        });
    let (result, detail) = if let Some((at, j, e)) = path {
        (
            "path_tolerance_exceeded",
            format!(
                "joint {j} was {e:.4} rad off its reference at t = {at:.3} s (tolerance {})",
                l.path_tolerance[j]
            ),
        )
    } else if let Some(at) = g.preempted_at {
        ("preempted", format!("by the next goal at t = {at:.3} s"))
    } else {
        let deadline = p.end + l.goal_time;
        let inside = |r: &&arm_control::record::CycleRecord| {
            (0..n).all(|j| (r.q_l[j] - p.goal[j]).abs() <= l.goal_tolerance[j])
        };
        let window = || {
            run.records
                .iter()
                .filter(|r| r.t >= p.end && r.t <= deadline)
        };
        match window().find(inside) {
            Some(r) => (
                "succeeded",
                format!("inside the goal tolerance at t = {:.3} s", r.t),
            ),
            None if run.records.last().is_none_or(|r| r.t < deadline) => (
                "unfinished",
                format!("the run ended before t = {deadline:.3} s"),
            ),
            None => {
                let last = window().next_back().copied().unwrap_or_default();
                let (j, e) = (0..n)
                    .map(|j| (j, (last.q_l[j] - p.goal[j]).abs()))
                    .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
                (
                    "goal_tolerance_missed",
                    format!(
                        "joint {j} was {e:.4} rad from the goal at t = {deadline:.3} s \
                         (tolerance {})",
                        l.goal_tolerance[j]
                    ),
                )
            }
        }
    };
    outcome(result, detail)
}

/// What an abort of `aborts` decides for the goal planned `p` that runs until `end`: not
/// started (an abort before it that no goal resumed from) or aborted (one while it ran).
fn abort_outcome(
    aborts: &[(Abort, Option<u64>)],
    p: &arm_control::motion::plan::PlannedGoal,
    end: f64,
    rate: f64,
    l: &arm_control::goal::Limits,
    n: usize,
) -> Option<(&'static str, String)> {
    let at = |c: u64| c as f64 / rate;
    // An abort before its start that no goal resumed from before it: it never started.
    if let Some((a, _)) = aborts
        .iter()
        .find(|(a, resumed)| at(a.cycle) < p.start && resumed.is_none_or(|c| at(c) > p.start))
    {
        return Some((
            "not_started",
            format!(
                "the motion was aborted at t = {:.3} s, before it",
                at(a.cycle)
            ),
        ));
    }
    if let Some((a, _)) = aborts
        .iter()
        .find(|(a, _)| p.start <= at(a.cycle) && at(a.cycle) < end)
    {
        return Some((
            "aborted",
            format!(
                "joint {} was {:.4} rad off its reference at t = {:.3} s (tolerance {}); the \
                 arm held at {:?} under control",
                a.joint,
                a.error,
                at(a.cycle),
                l.path_tolerance[a.joint],
                &a.hold[..n]
            ),
        ));
    }
    None
}

impl Summary {
    /// Summary of an in-process run: run statistics from `run`, gains and bounds from
    /// `design`; multi-process keys empty (fill them in afterwards if needed).
    pub fn from_run(run: &RunRecord, scenario: &str, design: &DesignInfo) -> Self {
        let setpoint = if design.setpoint_rad.len() == run.n {
            design.setpoint_rad.clone()
        } else {
            vec![0.0; run.n]
        };
        let mut s = Self {
            scenario: scenario.to_string(),
            ndo: run.ndo,
            rate_hz: run.rate_hz,
            cycles: run.records.len() as u64,
            n_links: run.n,
            lqr_gain: design.lqr_gain.clone(),
            observer_gain: design.observer_gain.clone(),
            ndo_c: design.ndo_c,
            ndo_c_bound_paper: design.ndo_c_bound_paper,
            ndo_c_bound_tight: design.ndo_c_bound_tight,
            // Both set below, from the setpoint.
            steady_state_error_rad: Vec::new(),
            setpoint_rad: Vec::new(),
            ndo_rms_error: run.ndo_rms_error(NDO_RMS_WINDOW_S),
            mode: None,
            latency_ns: None,
            deadline_misses: None,
            lost_samples: None,
            deadline_misses_host: None,
            processes: None,
            driver_counters: None,
            invalid_inputs: None,
            safe_stop: None,
            completed: true,
            host: None,
            param_changes: Vec::new(),
            tracking: None,
            param_unapplied: Vec::new(),
            param_refused: Vec::new(),
            warnings: design.warnings.clone(),
        };
        s.set_setpoint(run, &setpoint);
        s
    }

    /// Takes the steady-state error of `run` from `setpoint` (the design's, or a live change's).
    pub fn set_setpoint(&mut self, run: &RunRecord, setpoint: &[f64]) {
        self.steady_state_error_rad = run.steady_state_error(STEADY_STATE_WINDOW_S, setpoint);
        self.setpoint_rad = setpoint.to_vec();
    }

    /// Marks the run as not completed cleanly: `completed` false, steady-state and NDO
    /// errors `null` (they would be taken over samples after the stop), and a warning saying
    /// why there is no control result (`why`, else the safe stop's [`describe_safe_stop`]).
    pub fn withhold_control_result(&mut self, why: Option<&str>) {
        self.completed = false;
        self.steady_state_error_rad.fill(f64::NAN);
        self.ndo_rms_error.fill(f64::NAN);
        let reason = match (why, &self.safe_stop) {
            (Some(w), _) => w.to_owned(),
            (None, Some(st)) => describe_safe_stop(st),
            (None, None) => "run did not complete".to_owned(),
        };
        self.warnings.push(format!("{reason}: no control result"));
    }
}

/// "run ended in the safe state at cycle K (fault F, after S ms of host stall)".
pub fn describe_safe_stop(st: &SafeStop) -> String {
    let stall = if st.host_stall_ns > 0 {
        format!(
            ", after {:.1} ms of host stall",
            st.host_stall_ns as f64 / 1e6
        )
    } else {
        ", no host stall measured".to_owned()
    };
    format!(
        "run ended in the safe state at cycle {} (fault {}{stall})",
        st.cycle, st.fault
    )
}

/// Time of the safe stop from the start of the run \[s\]: cycle / rate.
pub fn safe_stop_time_s(st: &SafeStop, rate_hz: f64) -> f64 {
    st.cycle as f64 / rate_hz
}

/// Writes `summary` to `path` as pretty-printed JSON (with a final newline).
pub fn write_summary(path: &Path, summary: &Summary) -> io::Result<()> {
    let mut w = BufWriter::new(File::create(path)?);
    serde_json::to_writer_pretty(&mut w, summary).map_err(io::Error::other)?;
    w.write_all(b"\n")?;
    w.flush()
}

/// Reads a `summary.json` written by [`write_summary`].
pub fn read_summary(path: &Path) -> io::Result<Summary> {
    let text = std::fs::read_to_string(path)?;
    serde_json::from_str(&text).map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use arm_control::record::CycleRecord;
    use arm_schema::Fault;

    fn run() -> RunRecord {
        let records = (0..2000)
            .map(|k| {
                let t = k as f64 / 100.0;
                let mut r = CycleRecord {
                    seq: k,
                    t,
                    ..CycleRecord::default()
                };
                r.q_l[0] = 0.5 * (-t).exp();
                r.q_l[1] = -0.01;
                r.f_l[0] = 1.0;
                r.fhat_l[0] = 0.9;
                r
            })
            .collect();
        RunRecord {
            n: 2,
            rate_hz: 100.0,
            ndo: true,
            reference: false,
            records,
        }
    }

    fn design() -> DesignInfo {
        DesignInfo {
            lqr_gain: vec![vec![1.0; 8], vec![2.0; 8]],
            observer_gain: vec![vec![0.5; 4]; 8],
            ndo_c: 10.0,
            ndo_c_bound_paper: 4.0,
            ndo_c_bound_tight: 2.0,
            setpoint_rad: vec![0.0, 0.0],
            warnings: vec!["w".into()],
        }
    }

    #[test]
    fn the_steady_state_error_is_taken_from_the_designs_setpoint_or_a_later_one() {
        let r = run();
        let mut d = design();
        d.setpoint_rad = vec![0.1, 0.0];
        let mut s = Summary::from_run(&r, "paper_two_link", &d);
        assert_eq!(s.setpoint_rad, [0.1, 0.0]);
        // Link 1 is within 1e-6 of zero over the last 5 s, so 0.1 from the setpoint.
        assert!((s.steady_state_error_rad[0] - 0.1).abs() < 1e-6, "{s:?}");
        assert!((s.steady_state_error_rad[1] - 0.01).abs() < 1e-15);
        s.set_setpoint(&r, &[0.0, -0.01]);
        assert_eq!(s.setpoint_rad, [0.0, -0.01]);
        assert!(s.steady_state_error_rad[0] < 1e-6);
        assert_eq!(s.steady_state_error_rad[1], 0.0);
    }

    #[test]
    fn from_run_fills_statistics() {
        let s = Summary::from_run(&run(), "paper_two_link", &design());
        assert_eq!(s.cycles, 2000);
        assert_eq!(s.n_links, 2);
        assert!(s.ndo);
        assert_eq!(s.steady_state_error_rad.len(), 2);
        assert!((s.steady_state_error_rad[1] - 0.01).abs() < 1e-15);
        assert_eq!(s.ndo_rms_error.len(), 4);
        assert!((s.ndo_rms_error[0] - 0.1).abs() < 1e-12);
        assert_eq!(s.warnings, vec!["w".to_string()]);
    }

    #[test]
    fn json_keys_and_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("summary.json");
        let mut s = Summary::from_run(&run(), "paper_two_link", &design());
        write_summary(&path, &s).unwrap();
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let obj = v.as_object().unwrap();
        for key in [
            "scenario",
            "ndo",
            "rate_hz",
            "cycles",
            "n_links",
            "lqr_gain",
            "observer_gain",
            "ndo_c",
            "ndo_c_bound_paper",
            "ndo_c_bound_tight",
            "steady_state_error_rad",
            "setpoint_rad",
            "ndo_rms_error",
            "safe_stop",
            "completed",
            "warnings",
        ] {
            assert!(obj.contains_key(key), "missing {key}");
        }
        assert!(obj["safe_stop"].is_null());
        for key in [
            "mode",
            "latency_ns",
            "deadline_misses",
            "lost_samples",
            "host",
        ] {
            assert!(!obj.contains_key(key), "unexpected {key}");
        }
        assert_eq!(read_summary(&path).unwrap(), s);

        s.mode = Some("multi_process".into());
        s.latency_ns = Some(BTreeMap::from([(
            "sensor_to_command".to_string(),
            LatencySummary {
                p50_ns: 1,
                p90_ns: 2,
                p99_ns: 3,
                p999_ns: 4,
                p9999_ns: 5,
                max_ns: 6,
                count: 7,
                saturated: 0,
            },
        )]));
        s.deadline_misses = Some(0);
        s.lost_samples = Some(1);
        s.safe_stop = Some(SafeStop {
            fault: Fault::CommandStall,
            cycle: 10,
            last_good_cycle: 9,
            time_to_safe_ns: 1000,
            host_stall_ns: 0,
            stale_ticks: 0,
            at_mono_ns: 0,
            detail: "controller late".into(),
        });
        write_summary(&path, &s).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("\"p9999_ns\": 5"));
        assert!(text.contains("\"fault\": \"command_stall\""));
        assert!(text.ends_with("}\n"));
        assert_eq!(read_summary(&path).unwrap(), s);
    }

    /// `host` keeps the preflight's fields at its top level (flattened) next to the run's
    /// steal; `latency_ns` and `processes` are the schema's types, key for key.
    #[test]
    fn host_latency_and_processes_keys() {
        let mut s = Summary::from_run(&run(), "x", &design());
        s.host = Some(Host {
            steal_pct_during_run: Some(0.25),
            ..Host::example()
        });
        s.latency_ns = Some(BTreeMap::from([("loop".into(), LatencySummary::default())]));
        let cost = example_loop_cost();
        s.processes = Some(BTreeMap::from([("driver".into(), cost)]));
        let v = serde_json::to_value(&s).unwrap();
        let keys = |v: &serde_json::Value| -> Vec<String> {
            let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
            k.sort();
            k
        };
        assert_eq!(
            keys(&v["host"]),
            [
                "cpus",
                "duration_s",
                "late_max_ns",
                "late_over_period",
                "late_over_period_ns",
                "late_p50_ns",
                "late_p9999_ns",
                "late_p99_ns",
                "period_ns",
                "steal_pct",
                "steal_pct_during_run",
                "wakeups"
            ]
        );
        assert_eq!(v["host"]["steal_pct_during_run"], 0.25);
        assert_eq!(
            keys(&v["latency_ns"]["loop"]),
            [
                "count",
                "max_ns",
                "p50_ns",
                "p90_ns",
                "p9999_ns",
                "p999_ns",
                "p99_ns",
                "saturated"
            ]
        );
        assert_eq!(v["processes"]["driver"]["cpu_pct"], 12.5);
        let back: Summary = serde_json::from_value(v).unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn a_safe_stopped_run_has_no_control_result() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("summary.json");
        let mut s = Summary::from_run(&run(), "x", &design());
        assert!(s.completed);
        s.safe_stop = Some(example_stale_stop());
        s.withhold_control_result(None);
        assert!(!s.completed);
        assert!(s.steady_state_error_rad.iter().all(|e| e.is_nan()));
        assert!(s.ndo_rms_error.iter().all(|e| e.is_nan()));
        assert_eq!(
            s.warnings.last().unwrap(),
            "run ended in the safe state at cycle 9634 (fault stale_command, after 20.3 ms \
             of host stall): no control result"
        );
        s.host = Some(Host::example());
        write_summary(&path, &s).unwrap();
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(v["completed"], false);
        assert!(v["steady_state_error_rad"][0].is_null());
        assert!(v["ndo_rms_error"][3].is_null());
        assert_eq!(v["safe_stop"]["cycle"], 9634);
        assert_eq!(v["host"]["late_max_ns"], 21_000_000);
        assert!(v["host"]["steal_pct_during_run"].is_null());
        let back = read_summary(&path).unwrap();
        assert!(!back.completed);
        assert_eq!(back.host, s.host);
        assert!(back.steady_state_error_rad[0].is_nan());

        // A process failure without a safe stop names itself; no stall, no stall figure.
        let mut f = Summary::from_run(&run(), "x", &design());
        f.withhold_control_result(Some("run did not complete (controller failed)"));
        assert_eq!(
            f.warnings.last().unwrap(),
            "run did not complete (controller failed): no control result"
        );
        let mut st = example_stale_stop();
        st.host_stall_ns = 0;
        assert_eq!(
            describe_safe_stop(&st),
            "run ended in the safe state at cycle 9634 (fault stale_command, no host stall \
             measured)"
        );
        assert!((safe_stop_time_s(&st, 1000.0) - 9.634).abs() < 1e-12);
    }

    #[test]
    fn invalid_inputs_are_written_when_known_and_described() {
        let mut s = Summary::from_run(&run(), "x", &design());
        let v = serde_json::to_value(&s).unwrap();
        assert!(v.get("invalid_inputs").is_none());
        let none = InvalidInputs::default();
        assert!(!none.any());
        let bad = InvalidInputs {
            sensor_readings: 3,
            estimator: 2,
            controller: 2,
            flagged_commands: 1,
            other_stages: 0,
        };
        assert!(bad.any());
        let other = InvalidInputs {
            other_stages: 1,
            ..InvalidInputs::default()
        };
        assert!(other.any());
        assert!(
            other.describe().ends_with("other stages 1"),
            "{}",
            other.describe()
        );
        assert_eq!(
            bad.describe(),
            "sensor readings 3, estimator 2, controller 2, flagged commands 1"
        );
        s.invalid_inputs = Some(bad);
        let v = serde_json::to_value(&s).unwrap();
        assert_eq!(v["invalid_inputs"]["sensor_readings"], 3);
        assert_eq!(v["invalid_inputs"]["flagged_commands"], 1);
        let back: Summary = serde_json::from_value(v).unwrap();
        assert_eq!(back.invalid_inputs, Some(bad));
    }

    #[test]
    fn old_summaries_without_completed_read_as_completed() {
        let s = Summary::from_run(&run(), "x", &design());
        let mut v = serde_json::to_value(&s).unwrap();
        v.as_object_mut().unwrap().remove("completed");
        let back: Summary = serde_json::from_value(v).unwrap();
        assert!(back.completed);
        assert_eq!(back.host, None);
    }

    #[test]
    fn nan_survives_as_null() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("summary.json");
        let mut s = Summary::from_run(&run(), "x", &design());
        s.steady_state_error_rad[0] = f64::NAN;
        s.ndo_c_bound_tight = f64::INFINITY;
        write_summary(&path, &s).unwrap();
        let back = read_summary(&path).unwrap();
        assert!(back.steady_state_error_rad[0].is_nan());
        assert!(back.ndo_c_bound_tight.is_nan());
        assert_eq!(back.steady_state_error_rad[1], s.steady_state_error_rad[1]);
    }
}
