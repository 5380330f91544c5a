//! What the loop counts and how it becomes `driver_summary.json` ([`DriverSummary`]).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use arm_ipc::LatencyRecorder;
use arm_schema::{DriverSummary, LoopCost, SafeStop, StopReason};
use shared_types::CONTRACT_VERSION;

/// The loop's event counters (see the fields of [`DriverSummary`] of the same names).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    pub deadline_misses: u64,
    pub deadline_misses_host: u64,
    pub late_commands: u64,
    pub rejected_commands: u64,
    pub clamped_commands: u64,
    pub ignored_in_safe_state: u64,
    pub rearms: u64,
    pub send_failures: u64,
    pub invalid_readings: u64,
    pub flagged_commands: u64,
}

/// Names of the hop latencies in `latency_ns`, in the order of [`Latencies::hops`].
const HOP_NAMES: [&str; 4] = [
    "driver_to_estimator",
    "estimator_to_controller",
    "controller_to_driver",
    "loop",
];

/// The loop's latency histograms.
pub struct Latencies {
    /// Driver → estimator, estimator → controller, controller → driver, the whole loop [ns]
    /// (recorded for each answered tick).
    pub hops: [LatencyRecorder; 4],
    /// How late each tick started (after the host schedule, or the estimated hardware tick).
    pub tick_late: LatencyRecorder,
    /// Real time: tick 0 was answered. Its hops are not in the histograms: tick 0 waits
    /// for the stages' first step (like lockstep, no deadline), so its latency is the
    /// start-up's, not the loop's.
    pub first_tick: bool,
}

impl Latencies {
    /// Empty histograms.
    pub fn new() -> Result<Self> {
        Ok(Self {
            hops: [
                LatencyRecorder::new()?,
                LatencyRecorder::new()?,
                LatencyRecorder::new()?,
                LatencyRecorder::new()?,
            ],
            tick_late: LatencyRecorder::new()?,
            first_tick: false,
        })
    }

    /// Ticks with an answer in time.
    fn answered(&self) -> u64 {
        self.hops[3].count() + u64::from(self.first_tick)
    }
}

/// Everything the summary says, gathered at the end of the run.
pub struct Record<'a> {
    pub driver: &'a str,
    pub cycles: u64,
    pub counters: Counters,
    pub stop_reason: StopReason,
    pub safe_events: Vec<SafeStop>,
    pub latencies: &'a Latencies,
    pub process: LoopCost,
    pub log_dropped: u64,
    pub stale_nodes_removed: usize,
    /// The host clock's re-anchorings and excused stalls (count, total ns).
    pub overruns: u64,
    pub host_stalls: (u64, u64),
    pub commands_without_wakeup: u64,
    pub driver_counters: Vec<(&'static str, u64)>,
    pub has_truth: bool,
    pub torque_step_nm: Vec<f64>,
    pub torque_peak_nm: Vec<f64>,
    pub tick_grid: Option<arm_schema::TickGrid>,
    pub recorder_wait: Option<arm_schema::RecorderWait>,
}

impl Record<'_> {
    /// The summary.
    pub fn summary(self) -> DriverSummary {
        let c = self.counters;
        let mut latency_ns: BTreeMap<String, _> = HOP_NAMES
            .iter()
            .zip(&self.latencies.hops)
            .map(|(name, r)| ((*name).to_owned(), r.summary()))
            .collect();
        latency_ns.insert("tick_late".to_owned(), self.latencies.tick_late.summary());
        DriverSummary {
            driver: self.driver.to_owned(),
            contract_version: CONTRACT_VERSION,
            cycles: self.cycles,
            deadline_misses: c.deadline_misses,
            deadline_misses_host: c.deadline_misses_host,
            late_commands: c.late_commands,
            lost_commands: self.cycles.saturating_sub(self.latencies.answered()),
            rejected_commands: c.rejected_commands,
            clamped_commands: c.clamped_commands,
            ignored_in_safe_state: c.ignored_in_safe_state,
            rearms: c.rearms,
            send_failures: c.send_failures,
            invalid_readings: c.invalid_readings,
            flagged_commands: c.flagged_commands,
            safe_stop: self.safe_events.first().cloned(),
            safe_events: self.safe_events,
            latency_ns,
            process: self.process,
            log_dropped: self.log_dropped,
            stale_nodes_removed: self.stale_nodes_removed,
            driver_overruns: self.overruns,
            host_stalls: self.host_stalls.0,
            host_stall_total_ns: self.host_stalls.1,
            commands_without_wakeup: self.commands_without_wakeup,
            driver_counters: self
                .driver_counters
                .into_iter()
                .map(|(k, v)| (k.to_owned(), v))
                .collect(),
            has_truth: self.has_truth,
            torque_step_nm: self.torque_step_nm,
            torque_peak_nm: self.torque_peak_nm,
            tick_grid: self.tick_grid,
            recorder_wait: self.recorder_wait,
            stop_reason: self.stop_reason,
        }
    }
}

/// Writes `driver_summary.json` into `dir`.
pub fn write(dir: &Path, s: &DriverSummary) -> Result<()> {
    let path = dir.join("driver_summary.json");
    let text = serde_json::to_string_pretty(s)?;
    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
}
