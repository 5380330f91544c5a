//! The loop's topology as far as the bench needs it, in one place: which binaries a build
//! folder must hold, the launcher's process names and log files the bench reads back, the
//! hops and compute times of `summary.json`, the core placements and the real-time priority
//! steps the rings copy. Cores and priority steps come from the stack's topology table
//! (`config/topology.toml`, `arm_schema::Topology`); the names below are checked against it.

use arm_ipc::launch;
use arm_schema::Topology;
use clap::ValueEnum;
use serde_json::{json, Value};

/// The launcher, which starts the loop's processes (driver, estimator, controller) from its
/// own folder (its `--bin-dir` default).
pub const LAUNCHER: &str = "arm-launch";
/// The live monitor (the onlooker step).
pub const MONITOR: &str = "arm-top";

/// The loop's processes, driver first, as `summary.json` names them (`processes.*`).
pub const PROCESSES: [&str; 3] = ["driver", "estimator", "controller"];
/// The driver's process name in the summaries of builds before and after the driver rename.
pub const DRIVER_ALIASES: [&str; 2] = ["plant", "driver"];

/// Hop latencies in `summary.json` (`latency_ns.*`), in ring order.
pub const HOPS: [&str; 3] = [
    "driver_to_estimator",
    "estimator_to_controller",
    "controller_to_driver",
];
/// Compute times in `summary.json` (`latency_ns.*`) and the process they belong to.
pub const COMPUTE: [(&str, &str); 2] = [
    ("estimator_compute", "estimator"),
    ("controller_compute", "controller"),
];
/// The loop latency and the tick lateness in `summary.json` (`latency_ns.*`).
pub const LOOP_LATENCY: &str = "loop";
pub const TICK_LATE: &str = "tick_late";

/// The folder of a launch's output the bench reads (`--out DIR --ndo on` writes `DIR/ndo_on`).
pub const RUN_SUBDIR: &str = "ndo_on";
/// The launcher's merged summary.
pub const SUMMARY: &str = "summary.json";
/// The driver's own summary, by the names of builds before and after the driver rename.
pub const DRIVER_SUMMARIES: [&str; 2] = ["plant_summary.json", "driver_summary.json"];
/// Per-cycle timing log (column `loop_ns`).
pub const TIMING_CSV: &str = "timing.csv";

/// The loop's default rate [Hz], at which the floor, the pairs and A/B runs are paced.
pub const DEFAULT_RATE_HZ: f64 = 1000.0;

/// Logical cores this process may run on (at least 1).
pub fn available_cores() -> usize {
    core_affinity::get_core_ids().map_or(1, |c| c.len().max(1))
}

/// Where the three processes (or ring stages A, B, C) run: the launcher's pinned presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Placement {
    /// All on core 0.
    SameCore,
    /// Driver (A) on core 1, estimator and controller (B, C) on core 0.
    DriverAlone,
    /// Plant and controller (A, C) on core 0, estimator (B) on core 1.
    Spread,
}

impl Placement {
    /// The launcher's preset of the same name.
    pub fn launch(self) -> launch::Placement {
        match self {
            Self::SameCore => launch::Placement::SameCore,
            Self::DriverAlone => launch::Placement::DriverAlone,
            Self::Spread => launch::Placement::Spread,
        }
    }

    /// The bench's placement of a launcher preset (`None` for one it does not sweep: no
    /// pinning).
    pub fn from_launch(p: launch::Placement) -> Option<Self> {
        Self::value_variants()
            .iter()
            .copied()
            .find(|b| b.launch() == p)
    }

    /// The name `arm-launch --placement` takes.
    pub fn name(self) -> &'static str {
        self.launch().as_str()
    }

    /// From a launcher name.
    pub fn from_name(s: &str) -> Option<Self> {
        Self::value_variants()
            .iter()
            .copied()
            .find(|p| p.name() == s)
    }

    /// Cores of [driver/A, estimator/B, controller/C] in the topology's preset, clamped to
    /// the cores there are.
    pub fn cores(self) -> [usize; 3] {
        let t = Topology::default_loop();
        let c = PROCESSES.map(|r| t.role(r).and_then(|r| r.core(self.name())).unwrap_or(0));
        let n = available_cores();
        c.map(|x| if x < n { x } else { 0 })
    }

    /// Cores of [ping, pong] for the two-process ping-pong.
    pub fn pair(self) -> [usize; 2] {
        let c = self.cores();
        match self {
            Self::SameCore => [c[0], c[0]],
            Self::DriverAlone | Self::Spread => [c[0], c[1]],
        }
    }
}

/// The SCHED_FIFO priority of ring/UDS stage `role` on base priority `base`, stepped like the
/// launcher's from the topology: A takes the driver's step, B the estimator's, C the
/// controller's; 0 (ordinary scheduling) for all when `base` is 0.
pub fn stage_rt(base: u8, role: &str) -> u8 {
    if base == 0 {
        return 0;
    }
    let seat = match role {
        "a" => PROCESSES[0],
        "b" => PROCESSES[1],
        _ => PROCESSES[2],
    };
    let step = Topology::default_loop()
        .role(seat)
        .map_or(0, |r| r.priority_step);
    base.saturating_add(step).min(99)
}

/// The `rt_priority` of a ring entry: the base and each stage's.
pub fn stage_rt_json(base: u8) -> Value {
    json!({
        "base": base,
        "a": stage_rt(base, "a"),
        "b": stage_rt(base, "b"),
        "c": stage_rt(base, "c"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_names_are_the_topology_tables() {
        let t = Topology::default_loop();
        let names: Vec<&str> = t.roles().iter().map(|r| r.name.as_str()).collect();
        assert_eq!(names, PROCESSES);
        for (key, role) in COMPUTE {
            assert!(t.stages().iter().any(|r| r.name == role), "{role}");
            assert_eq!(key, format!("{role}_compute"));
        }
        assert_eq!(t.driver().summary, DRIVER_SUMMARIES[1]);
        assert_eq!(stage_rt(20, "a"), 20 + t.driver().priority_step);
    }

    #[test]
    fn placements_map_like_the_launcher() {
        let n = available_cores();
        assert_eq!(Placement::SameCore.cores(), [0, 0, 0]);
        if n >= 2 {
            assert_eq!(Placement::DriverAlone.cores(), [1, 0, 0]);
            assert_eq!(Placement::Spread.cores(), [0, 1, 0]);
            assert_eq!(Placement::Spread.pair(), [0, 1]);
        }
        assert_eq!(
            Placement::from_name("driver-alone"),
            Some(Placement::DriverAlone)
        );
        for p in Placement::value_variants() {
            let clap_name = p.to_possible_value().map(|v| v.get_name().to_owned());
            assert_eq!(
                clap_name.as_deref(),
                Some(p.name()),
                "--placements spells it too"
            );
            assert_eq!(Placement::from_launch(p.launch()), Some(*p));
        }
        assert_eq!(Placement::from_launch(launch::Placement::None), None);
    }

    #[test]
    fn stages_step_like_the_launcher() {
        assert_eq!(
            ["a", "b", "c"].map(|r| stage_rt(20, r)),
            [22, 20, 21],
            "driver seat highest, then controller, then estimator"
        );
        assert_eq!(["a", "b", "c"].map(|r| stage_rt(0, r)), [0, 0, 0]);
        assert_eq!(stage_rt(98, "a"), 99);
    }
}
