//! The launcher's placement presets and defaults, here so that the launcher's command line
//! and the benchmarks (which report "the default configuration") read one definition
//! instead of the benchmarks parsing `arm-launch --help`. In `arm-ipc` rather than in
//! `arm-launch`: the launcher is a binary the benchmarks cannot link, and the presets need
//! only this crate's [`RunMode`] and [`WaitStrategy`].

use crate::{RunMode, WaitStrategy};

/// Where the three processes run (core_affinity pins).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Placement {
    /// All three on core 0: hand-offs are context switches, no cross-core wake-ups
    /// (the best blocking-wake figures in the latency floor).
    SameCore,
    /// Driver alone on core 1, estimator and controller on core 0.
    DriverAlone,
    /// Driver and controller on core 0, estimator on core 1.
    Spread,
    /// No pinning: the scheduler decides.
    None,
}

impl Placement {
    /// The command-line spelling (`same-core`, ...).
    pub const fn as_str(self) -> &'static str {
        match self {
            Placement::SameCore => "same-core",
            Placement::DriverAlone => "driver-alone",
            Placement::Spread => "spread",
            Placement::None => "none",
        }
    }
}

/// Default SCHED_FIFO base priority of the loop threads (`--rt-priority`).
pub const DEFAULT_RT_PRIORITY: u8 = 20;

/// Default placement (`--placement`), without and with `--low-latency`.
pub const fn default_placement(low_latency: bool) -> Placement {
    if low_latency {
        Placement::Spread
    } else {
        Placement::SameCore
    }
}

/// Default wait (`--wait`): the doorbell futex in realtime (the fastest blocking wake, see
/// docs/wake-path.md), `yield` in lockstep (no idle time to save) and with `--low-latency`.
pub fn default_wait(mode: RunMode, low_latency: bool) -> WaitStrategy {
    if low_latency {
        WaitStrategy::Yield
    } else {
        mode.default_wait()
    }
}
