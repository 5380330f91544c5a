//! The summary files each process writes at the end of a run (`estimator_summary.json`,
//! `controller_summary.json`, `driver_summary.json`), typed once here and read back with the
//! same types by the launcher, the benchmarks and the driver checker: a renamed field is a
//! compile error or a parse error, never a silent 0. Faults, stop reasons and roles are
//! enums; their JSON spelling is `snake_case`.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The three roles of a run. Node names are `arm-estimator`, `arm-controller` and
/// `arm-driver-<name>` (every driver, the simulated plant included).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// The state observer and NDO (`arm-estimator`).
    Estimator,
    /// LQR plus NDO compensation (`arm-controller`).
    Controller,
    /// The arm: the simulated plant or a hardware driver (`arm-driver-*`).
    Driver,
    /// Another stage of a `--topology` beyond the default loop (a filter, say): its node,
    /// files and services come from the topology, not from this role.
    Stage,
}

impl Role {
    /// Prefix of this role's iceoryx2 node name.
    pub const fn node_prefix(self) -> &'static str {
        match self {
            Role::Estimator => "arm-estimator",
            Role::Controller => "arm-controller",
            Role::Driver => "arm-driver",
            Role::Stage => "arm-stage",
        }
    }

    /// The role of a node of this stack by its name (`None` for a foreign node).
    pub fn of_node(name: &str) -> Option<Role> {
        [Role::Driver, Role::Estimator, Role::Controller]
            .into_iter()
            .find(|r| {
                let p = r.node_prefix();
                name == p
                    || name
                        .strip_prefix(p)
                        .is_some_and(|rest| rest.starts_with('-'))
            })
    }

    /// Lower-case name as in file names (`estimator`, `controller`, `driver`).
    pub const fn as_str(self) -> &'static str {
        match self {
            Role::Estimator => "estimator",
            Role::Controller => "controller",
            Role::Driver => "driver",
            Role::Stage => "stage",
        }
    }
}

/// Why a driver entered its safe state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Fault {
    /// No fresh valid command within `command_timeout_periods` (peers looked healthy).
    StaleCommand,
    /// The same, with the controller's node found dead (or gone) by iceoryx2.
    ControllerLost,
    /// The same, with the estimator's node found dead (or gone).
    EstimatorLost,
    /// The same, with the controller's process stopped (SIGSTOP, a debugger).
    ControllerStopped,
    /// The same, with the estimator's process stopped.
    EstimatorStopped,
    /// A link left its position range.
    PositionLimit,
    /// Lockstep: no command for the stall timeout.
    CommandStall,
    /// No first command within the stall timeout.
    NoFirstCommand,
    /// The driver's own `read`/`write` failed, or a peer broke the contract.
    DriverFault,
    /// A sensor reading was non-finite (NaN, ±inf) or implausible (a position jump beyond
    /// what `safety.speed_limit_rad_s` allows between two readings).
    SensorInvalid,
    /// Fieldbus: a process-data frame did not come back within the frame timeout.
    FieldbusFrameLost,
    /// Fieldbus: a frame came back with another working counter than the bus's devices
    /// give (a device missing, not in OP, or not exchanging its process data).
    FieldbusWorkingCounter,
    /// Fieldbus: a device left OP (its AL state dropped, e.g. on its own watchdog).
    FieldbusStateLost,
    /// Fieldbus: a drive reported a fault (CiA 402 FAULT; its error code in the detail).
    FieldbusDriveFault,
    /// Fieldbus: the network interface is down (no carrier, or taken down).
    FieldbusLinkDown,
}

impl Fault {
    /// Whether the fault is about commands not arriving (its `time_to_safe_ns` counts from
    /// the last good command).
    pub const fn is_stale(self) -> bool {
        matches!(
            self,
            Fault::StaleCommand
                | Fault::ControllerLost
                | Fault::EstimatorLost
                | Fault::ControllerStopped
                | Fault::EstimatorStopped
                | Fault::CommandStall
        )
    }

    /// The JSON spelling (`stale_command`, ...).
    pub const fn as_str(self) -> &'static str {
        match self {
            Fault::StaleCommand => "stale_command",
            Fault::ControllerLost => "controller_lost",
            Fault::EstimatorLost => "estimator_lost",
            Fault::ControllerStopped => "controller_stopped",
            Fault::EstimatorStopped => "estimator_stopped",
            Fault::PositionLimit => "position_limit",
            Fault::CommandStall => "command_stall",
            Fault::NoFirstCommand => "no_first_command",
            Fault::DriverFault => "driver_fault",
            Fault::SensorInvalid => "sensor_invalid",
            Fault::FieldbusFrameLost => "fieldbus_frame_lost",
            Fault::FieldbusWorkingCounter => "fieldbus_working_counter",
            Fault::FieldbusStateLost => "fieldbus_state_lost",
            Fault::FieldbusDriveFault => "fieldbus_drive_fault",
            Fault::FieldbusLinkDown => "fieldbus_link_down",
        }
    }
}

impl std::fmt::Display for Fault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Why a process's loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// Driver: every cycle of the scenario ran.
    Completed,
    /// SIGINT/SIGTERM.
    Signal,
    /// Driver, lockstep: no command for the stall timeout.
    CommandStall,
    /// Driver: no first command within the stall timeout.
    NoFirstCommand,
    /// Driver: its own `read`/`write` failed, or a peer broke the contract.
    DriverFault,
    /// Estimator / controller: the driver published its final (`FLAG_STOPPING`) sample.
    DriverFinished,
    /// Estimator / controller: the driver's node died or vanished without a final sample
    /// (`--on-driver-loss stop`).
    DriverLost,
    /// Controller: the stage feeding it (the estimator) left after sending samples; it stops
    /// after the driver's final sample or the driver's loss, so the controller follows it.
    UpstreamFinished,
    /// Estimator / controller: its input samples kept breaking the contract (wrong n or
    /// version) for the peer timeout, with none accepted in between.
    ContractViolation,
    /// Estimator / controller: a receive failed (the iceoryx2 connection broke).
    ReceiveFailed,
}

impl StopReason {
    /// The JSON spelling (`completed`, ...).
    pub const fn as_str(self) -> &'static str {
        match self {
            StopReason::Completed => "completed",
            StopReason::Signal => "signal",
            StopReason::CommandStall => "command_stall",
            StopReason::NoFirstCommand => "no_first_command",
            StopReason::DriverFault => "driver_fault",
            StopReason::DriverFinished => "driver_finished",
            StopReason::DriverLost => "driver_lost",
            StopReason::UpstreamFinished => "upstream_finished",
            StopReason::ContractViolation => "contract_violation",
            StopReason::ReceiveFailed => "receive_failed",
        }
    }
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Percentiles of one latency histogram (`arm_ipc::LatencyRecorder`), in nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct LatencySummary {
    /// Median \[ns\].
    pub p50_ns: u64,
    /// 90th percentile \[ns\].
    pub p90_ns: u64,
    /// 99th percentile \[ns\].
    pub p99_ns: u64,
    /// 99.9th percentile \[ns\].
    pub p999_ns: u64,
    /// 99.99th percentile \[ns\].
    pub p9999_ns: u64,
    /// Exact maximum recorded \[ns\] (not bucketed, not clamped).
    pub max_ns: u64,
    /// Number of values recorded.
    pub count: u64,
    /// Values above the histogram's range (10 s), counted in its top bucket.
    #[serde(default)]
    pub saturated: u64,
}

/// CPU and allocation cost of a loop, as written into each service's summary.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LoopCost {
    /// CPU time (user + system, all threads of the process) over wall time, in % of one core.
    pub cpu_pct: f64,
    /// CPU time over the loop [s].
    pub cpu_s: f64,
    /// Wall time of the loop [s].
    pub wall_s: f64,
    /// Heap allocations (all threads, including the CSV writer's) during the loop.
    pub allocs_in_loop: u64,
    /// Of those, the allocations and reallocations made on the loop thread itself.
    #[serde(default)]
    pub loop_thread_allocs: u64,
    /// `allocs_in_loop / cycles`.
    pub allocs_per_cycle: f64,
    /// Of `loop_thread_allocs`, those inside iceoryx2's `loan`: the samples loaned times the
    /// allocations per loan the process measured on its own publisher before its loop (the
    /// services), or one per sample sent (where not measured).
    pub allocs_in_iceoryx2_loan: u64,
    /// `(loop_thread_allocs - allocs_in_iceoryx2_loan) / cycles`: what the stack's own code
    /// allocates per cycle on the loop thread (0 is the goal; `services/arm-launch/tests/
    /// alloc.rs` checks it in the real processes).
    pub own_allocs_per_cycle: f64,
    /// Whether the counting allocator is installed (else the allocation figures are 0).
    pub alloc_counting: bool,
}

/// What the host did to wake-ups during a preflight window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HostJitter {
    /// Length of the measured window \[s\].
    pub duration_s: f64,
    /// Sleep period \[ns\].
    pub period_ns: u64,
    /// Wake-ups measured, all cores together.
    pub wakeups: u64,
    /// Median lateness of a wake-up after its deadline \[ns\].
    pub late_p50_ns: u64,
    /// 99th percentile of the lateness \[ns\].
    pub late_p99_ns: u64,
    /// 99.99th percentile of the lateness \[ns\].
    pub late_p9999_ns: u64,
    /// Exact largest lateness \[ns\].
    pub late_max_ns: u64,
    /// Wake-ups later than one period (the deadlines a loop would have missed).
    pub late_over_period: u64,
    /// How late each of those was \[ns\], largest first, at most `arm_ipc::preflight::MAX_STALLS_KEPT`:
    /// what `arm_ipc::preflight::trips_per_hour` counts against a watchdog timeout.
    #[serde(default)]
    pub late_over_period_ns: Vec<u64>,
    /// Hypervisor steal over the window, % of all CPU time (/proc/stat); `None` off Linux.
    pub steal_pct: Option<f64>,
    /// Cores measured, one thread each.
    pub cpus: Vec<usize>,
}

/// How the arm came to its safe state.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SafeStop {
    /// What caused it.
    pub fault: Fault,
    /// Tick at which the safe state was entered.
    pub cycle: u64,
    /// Tick whose command was the last one applied (0 if none was).
    pub last_good_cycle: u64,
    /// Time from the arrival of the last good command to entering the safe state \[ns\]
    /// (for faults not about commands: from detecting the fault, i.e. ~0).
    pub time_to_safe_ns: u64,
    /// Of `time_to_safe_ns`, the wall time the arm did not live through \[ns\]: for an arm
    /// that counts its driver's ticks, the time beyond the ticks the driver ran (the host
    /// stopped it). 0 for a wall-clock arm and for faults not about commands.
    #[serde(default)]
    pub host_stall_ns: u64,
    /// Ticks in a row without a fresh valid command when the safe state was entered (the
    /// watchdog's count; 0 for faults not about commands).
    #[serde(default)]
    pub stale_ticks: u64,
    /// CLOCK_MONOTONIC instant the safe state was entered \[ns\], to line a stop up with
    /// traces and the other processes' stamps.
    #[serde(default)]
    pub at_mono_ns: u64,
    /// What happened, in words.
    pub detail: String,
}

/// Contents of `estimator_summary.json` and `controller_summary.json`: what every stage
/// between the driver's samples and its commands reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageSummary {
    /// Which stage wrote it: its role's name in the topology (`estimator`).
    pub role: String,
    /// Input samples processed (one output each).
    pub cycles: u64,
    /// Input samples missed (gaps in the sequence numbers).
    pub lost_samples: u64,
    /// Input samples refused for a malformed header (counted and skipped).
    #[serde(default)]
    pub refused_inputs: u64,
    /// Outputs not sent because iceoryx2 could not loan or send a sample (counted and
    /// skipped; the loop went on).
    #[serde(default)]
    pub send_failures: u64,
    /// Inputs the maths flagged invalid (non-finite values).
    pub invalid_inputs: u64,
    /// Compute time of `step` per cycle.
    pub compute_ns: LatencySummary,
    /// Rows the CSV log had to drop.
    pub log_dropped: u64,
    /// Why the loop ended.
    pub stop_reason: StopReason,
    /// The same, in words (e.g. which driver died).
    #[serde(default)]
    pub stop_detail: String,
    /// Samples found only when a blocking wait timed out (lost wake-ups; see
    /// `arm_ipc::Waiter::unwoken`).
    pub samples_without_wakeup: u64,
    /// Stage-specific counters (the controller's `rearm_requests`, `compensation`, ...).
    #[serde(default)]
    pub counters: BTreeMap<String, u64>,
    /// CPU and allocations of the loop.
    pub process: LoopCost,
    /// Live parameter changes the loop applied, in order (`arm/params`).
    #[serde(default)]
    pub param_changes: Vec<ParamChangeRecord>,
    /// Live parameter changes committed but never applied: the run ended before their cycle,
    /// or the stage dropped them (with the reason).
    #[serde(default)]
    pub param_unapplied: Vec<UnappliedChangeRecord>,
    /// Clients' live changes refused before anything changed.
    #[serde(default)]
    pub param_refused: Vec<RefusedChangeRecord>,
}

/// A live parameter change that was committed but did not take effect.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnappliedChangeRecord {
    /// Its epoch.
    pub epoch: u32,
    /// The first cycle it was to take effect at.
    pub at_cycle: u64,
    /// The parameter.
    pub name: String,
    /// Its value.
    pub value: String,
    /// Why it did not take effect.
    pub reason: String,
}

/// A client's live change refused at its `Prepare` (nothing changed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RefusedChangeRecord {
    /// The loop's cycle when it was refused (`None`: before the first).
    pub cycle: Option<u64>,
    /// The parameter.
    pub name: String,
    /// The value asked for.
    pub value: String,
    /// Why it was refused.
    pub reason: String,
}

/// A live parameter change as it took effect on a stage's loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParamChangeRecord {
    /// Its epoch: 1 for the first change of the run, then counting.
    pub epoch: u32,
    /// The first cycle computed with it.
    pub cycle: u64,
    /// Plant time of that cycle \[s\].
    pub sim_time_s: f64,
    /// The parameter, e.g. `ndo.c`.
    pub name: String,
    /// Its new value.
    pub value: String,
    /// Its value before.
    pub previous: String,
}

/// Contents of `driver_summary.json` (every driver writes this file under this name).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DriverSummary {
    /// The driver's `Driver::name`.
    pub driver: String,
    /// Contract version spoken.
    pub contract_version: u32,
    /// Completed ticks.
    pub cycles: u64,
    /// Ticks whose command had not arrived by the deadline (previous torque held).
    pub deadline_misses: u64,
    /// Of those, ticks that started late because the host did not run the driver in time
    /// (its tick began more than a quarter period late): misses the host caused.
    pub deadline_misses_host: u64,
    /// Commands that arrived after their deadline (not applied).
    pub late_commands: u64,
    /// Ticks without an applied answer (misses, rejections, safe state).
    pub lost_commands: u64,
    /// Commands refused (NaN/inf, or beyond a torque limit with `over_limit = "reject"`).
    pub rejected_commands: u64,
    /// Commands clamped to the torque limit (`over_limit = "clamp"`).
    pub clamped_commands: u64,
    /// Valid commands ignored because the arm was in its safe state without a re-arm.
    pub ignored_in_safe_state: u64,
    /// Times a re-arm command left the safe state.
    pub rearms: u64,
    /// Sensor samples not published because iceoryx2 could not loan or send one (counted;
    /// the loop went on and the watchdog decides).
    #[serde(default)]
    pub send_failures: u64,
    /// Sensor readings found non-finite or implausible (each one, in the safe state too;
    /// the first puts the arm in its safe state with `sensor_invalid`).
    #[serde(default)]
    pub invalid_readings: u64,
    /// Commands flagged `FLAG_INVALID_INPUT` (computed from invalid state): not applied, like
    /// no command (they do not feed the watchdog).
    #[serde(default)]
    pub flagged_commands: u64,
    /// The first safe stop of the run (null if none).
    pub safe_stop: Option<SafeStop>,
    /// Every safe-state entry, in order.
    pub safe_events: Vec<SafeStop>,
    /// Hop and loop latency: `driver_to_estimator`, `estimator_to_controller`,
    /// `controller_to_driver`, `loop`; and `tick_late` (how late each tick started).
    pub latency_ns: BTreeMap<String, LatencySummary>,
    /// CPU and allocations of the loop.
    pub process: LoopCost,
    /// Rows the CSV log had to drop.
    pub log_dropped: u64,
    /// Stale iceoryx2 nodes of crashed runs removed at start.
    pub stale_nodes_removed: usize,
    /// Times the driver itself was descheduled past a whole period and re-anchored its clock.
    pub driver_overruns: u64,
    /// Times a simulated arm's driver found itself not run by the host within a tick and
    /// moved the tick's deadline and its schedule by that time.
    pub host_stalls: u64,
    /// The time those stalls moved the schedule by, in all \[ns\].
    pub host_stall_total_ns: u64,
    /// Commands found only when a blocking wait timed out without a wake-up.
    pub commands_without_wakeup: u64,
    /// Driver-specific counters (`Driver::counters`).
    pub driver_counters: BTreeMap<String, u64>,
    /// Whether the driver knows the true state and disturbance (simulators): without it,
    /// disturbance-estimation errors cannot be computed.
    pub has_truth: bool,
    /// The actuators' torque resolution per joint \[N m\] (a drive's per-mille step): the
    /// applied torque is the command rounded to it. Empty: exact.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub torque_step_nm: Vec<f64>,
    /// The most torque each joint's actuator applies \[N m\] (a drive's max torque), beyond
    /// which it saturates below `safety.torque_limit_nm`. Empty: no limit but the safety one.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub torque_peak_nm: Vec<f64>,
    /// The shared tick grid of a launch of several arms (`--epoch-ns`), and where this
    /// driver's ticks fell on it (`None`: the driver anchored its own schedule).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tick_grid: Option<TickGrid>,
    /// How a lockstep driver waited for the recorder (`--await-recorder`; `None`: it did
    /// not, as in real time).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recorder_wait: Option<RecorderWait>,
    /// Why the loop ended (`completed`, `signal`, `command_stall`, `no_first_command`,
    /// `driver_fault`).
    pub stop_reason: StopReason,
}

/// A lockstep driver's waits for the recorder: it publishes a cycle only while the recorder
/// has taken all but half a queue of the samples before it (`arm/record/progress`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RecorderWait {
    /// Ticks that waited for the recorder.
    pub waits: u64,
    /// Time spent waiting, in all \[ms\].
    pub waited_ms: f64,
    /// The recorder did not move for the stall timeout, and the driver went on without it
    /// (the recording then misses samples, and says where).
    pub left_behind: bool,
}

/// A driver's ticks against the grid several arms share: tick k of every arm is due at
/// `epoch_ns + k · period` (plus the arm's phase, folded into its `epoch_ns`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TickGrid {
    /// Tick 0's instant on the grid, `CLOCK_MONOTONIC` \[ns\].
    pub epoch_ns: u64,
    /// The grid's period \[ns\].
    pub period_ns: u64,
    /// Periods the driver's ticks are behind the grid's numbering because tick 0 ended
    /// after tick 1 was due (0: tick k ran at grid instant k).
    pub late_start_periods: u64,
    /// The driver's schedule against the grid at its last tick \[ns\]: what excused host
    /// stalls and overruns moved it by (0: still on the grid).
    pub end_offset_ns: i64,
}

impl DriverSummary {
    /// The summary of driver `driver` before its loop ran: every count 0, no safe stop,
    /// `stop_reason: completed`. Producers and test fixtures fill in from here.
    pub fn empty(driver: impl Into<String>, contract_version: u32) -> Self {
        Self {
            driver: driver.into(),
            contract_version,
            cycles: 0,
            deadline_misses: 0,
            deadline_misses_host: 0,
            late_commands: 0,
            lost_commands: 0,
            rejected_commands: 0,
            clamped_commands: 0,
            ignored_in_safe_state: 0,
            rearms: 0,
            send_failures: 0,
            invalid_readings: 0,
            flagged_commands: 0,
            safe_stop: None,
            safe_events: Vec::new(),
            latency_ns: BTreeMap::new(),
            process: LoopCost::default(),
            log_dropped: 0,
            stale_nodes_removed: 0,
            driver_overruns: 0,
            host_stalls: 0,
            host_stall_total_ns: 0,
            commands_without_wakeup: 0,
            driver_counters: BTreeMap::new(),
            has_truth: false,
            torque_step_nm: Vec::new(),
            torque_peak_nm: Vec::new(),
            tick_grid: None,
            recorder_wait: None,
            stop_reason: StopReason::Completed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roles_are_found_by_node_name_not_by_substring() {
        assert_eq!(Role::of_node("arm-estimator"), Some(Role::Estimator));
        assert_eq!(Role::of_node("arm-controller"), Some(Role::Controller));
        assert_eq!(Role::of_node("arm-driver-sim"), Some(Role::Driver));
        assert_eq!(Role::of_node("arm-driver-udp"), Some(Role::Driver));
        assert_eq!(Role::of_node("arm-estimatorx"), None);
        assert_eq!(Role::of_node("my-arm-controller"), None);
        assert_eq!(Role::of_node("arm-check-driver"), None);
    }

    #[test]
    fn faults_and_stop_reasons_keep_their_json_spelling() {
        for f in [
            Fault::StaleCommand,
            Fault::ControllerLost,
            Fault::EstimatorLost,
            Fault::ControllerStopped,
            Fault::EstimatorStopped,
            Fault::PositionLimit,
            Fault::CommandStall,
            Fault::NoFirstCommand,
            Fault::DriverFault,
            Fault::SensorInvalid,
        ] {
            let json = serde_json::to_string(&f).unwrap_or_default();
            assert_eq!(json, format!("\"{}\"", f.as_str()));
            assert_eq!(serde_json::from_str::<Fault>(&json).ok(), Some(f));
        }
        for r in [
            StopReason::Completed,
            StopReason::Signal,
            StopReason::CommandStall,
            StopReason::NoFirstCommand,
            StopReason::DriverFault,
            StopReason::DriverFinished,
            StopReason::DriverLost,
            StopReason::UpstreamFinished,
            StopReason::ContractViolation,
            StopReason::ReceiveFailed,
        ] {
            let json = serde_json::to_string(&r).unwrap_or_default();
            assert_eq!(json, format!("\"{}\"", r.as_str()));
        }
        assert!(serde_json::from_str::<Fault>("\"stale\"").is_err());
    }
}
