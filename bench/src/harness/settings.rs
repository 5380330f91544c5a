//! What the benchmark compares against: the launcher's defaults (read from [`arm_ipc::launch`], the
//! definition the launcher's command line uses), and the `settings` block of the report.

use arm_ipc::launch::{self, default_placement, default_wait, DEFAULT_RT_PRIORITY};
use arm_ipc::{RunMode, WaitStrategy};
use clap::ValueEnum;
use serde_json::{json, Value};

use super::args::RunArgs;
use crate::topology::{Placement, DEFAULT_RATE_HZ};

/// `futex`, `busy`, `yield`, `event` or `spin-block`.
pub fn strategy_name(s: WaitStrategy) -> String {
    s.to_possible_value()
        .map(|v| v.get_name().to_owned())
        .unwrap_or_default()
}

/// The strategy of a [`strategy_name`].
pub(super) fn strategy_from_name(name: &str) -> Option<WaitStrategy> {
    WaitStrategy::value_variants()
        .iter()
        .copied()
        .find(|s| strategy_name(*s) == name)
}

/// What `arm-launch` does without options: the configuration the report calls "default".
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct LauncherDefault {
    /// `--wait` in realtime.
    pub wait: WaitStrategy,
    /// `--wait` in lockstep.
    pub lockstep_wait: WaitStrategy,
    /// `--placement`.
    pub placement: launch::Placement,
    /// `--rt-priority`.
    pub rt_priority: u8,
}

impl LauncherDefault {
    /// The launcher's defaults without `--low-latency`.
    pub fn of_launcher() -> Self {
        Self {
            wait: default_wait(RunMode::Realtime, false),
            lockstep_wait: default_wait(RunMode::Lockstep, false),
            placement: default_placement(false),
            rt_priority: DEFAULT_RT_PRIORITY,
        }
    }

    /// Whether `s` + `p` is the realtime default.
    pub fn is(&self, s: WaitStrategy, p: Placement) -> bool {
        s == self.wait && p.launch() == self.placement
    }

    /// Whether `s` + `p` is the lockstep default.
    pub fn is_lockstep(&self, s: WaitStrategy, p: Placement) -> bool {
        s == self.lockstep_wait && p.launch() == self.placement
    }

    /// The realtime default as a configuration the bench runs (`None` if the launcher's
    /// placement is not one of the bench's).
    pub fn config(&self) -> Option<(WaitStrategy, Placement)> {
        Some((self.wait, Placement::from_launch(self.placement)?))
    }

    /// The SCHED_FIFO base priority the launcher gives a realtime run of `s` (none for busy
    /// and yield: spinning FIFO threads starve their core-mates, so the launcher ignores
    /// `--rt-priority` for them).
    pub fn rt_for(&self, s: WaitStrategy) -> u8 {
        if matches!(s, WaitStrategy::Busy | WaitStrategy::Yield) {
            0
        } else {
            self.rt_priority
        }
    }
}

/// The report's `settings`: how the benchmark was run, and what its entries mean.
pub(super) fn settings(a: &RunArgs, long_cycles: u64) -> serde_json::Map<String, Value> {
    let v = json!({
        "cycles": a.cycles,
        "long_cycles": long_cycles,
        "default_factor": a.default_factor,
        "compute_cycles": a.compute_cycles.unwrap_or(10 * a.cycles),
        "strategies": a.strategies.iter().map(|s| strategy_name(*s)).collect::<Vec<_>>(),
        "placements": a.placements.iter().map(|p| p.name()).collect::<Vec<_>>(),
        "rates_hz": a.rates,
        "links": a.links,
        "spin_us": a.spin_us,
        "domain": a.domain,
        "futex_floor": if a.no_floor { json!(null) } else { json!({
            "rate_hz": DEFAULT_RATE_HZ,
            "cycles": a.cycles,
            "placement": "all three processes on core 0",
            "rt_priority": "SCHED_FIFO A base+2, C base+1, B base (base = the launcher's --rt-priority)",
            "what": "1 KiB payload in shm slots, one futex word per hop (bench::floor)",
        }) },
        "side_by_side": if a.pairs == 0 { json!(null) } else { json!({
            "pairs": a.pairs,
            "cycles_each": a.pair_cycles,
            "what": "the launcher's default loop, then the UDS ring, on core 0 at 1 kHz, alternating; the loop-vs-UDS goals take the median over the pairs",
        }) },
        "onlookers": if a.pairs == 0 { json!(null) } else { json!({
            "pairs": a.pairs,
            "cycles_each": a.pair_cycles,
            "what": "the launcher's default loop on core 0 at 1 kHz alone, then with arm-record and arm-top (tmux) attached, alternating; the onlooker goal takes the median p50 ratio over the pairs",
        }) },
        "scenario": "paper_two_link for n = 2, bench::compute::scenario(n) otherwise; NDO on; [safety] command_timeout_periods raised to 1 s of periods so a host stall does not latch the safe state for the rest of a long run",
        "loop_latency": "sensor sample k published by the plant → torque command k received by the plant (held for the next period)",
        "deadline_miss": "realtime: the command answering sample k had not arrived by tick k+1 (plant holds the last command)",
    });
    match v {
        Value::Object(m) => m,
        _ => serde_json::Map::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_is_the_launchers() {
        let d = LauncherDefault::of_launcher();
        assert_eq!(d.wait, default_wait(RunMode::Realtime, false));
        assert_eq!(d.rt_priority, DEFAULT_RT_PRIORITY);
        let (s, p) = d
            .config()
            .expect("the launcher's default placement is pinned");
        assert!(d.is(s, p));
        assert_eq!(p.launch(), default_placement(false));
        assert_eq!(d.rt_for(WaitStrategy::Busy), 0);
        assert_eq!(d.rt_for(WaitStrategy::Futex), DEFAULT_RT_PRIORITY);
        assert_eq!(strategy_from_name(&strategy_name(s)), Some(s));
    }
}
