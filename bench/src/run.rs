//! One benchmark entry (`runs[]` of the JSON) and the whole report.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::stats::LatencySummary;

/// Entry names of the closed loop and of each baseline.
pub mod names {
    /// The real stack: driver → estimator → controller → driver, three processes.
    pub const LOOP: &str = "loop";
    /// Bare iceoryx2 three-process ring, forwarding only.
    pub const ICEORYX2_RING: &str = "iceoryx2_ring";
    /// Bare iceoryx2 two-process ping-pong (unpaced).
    pub const ICEORYX2_PINGPONG: &str = "iceoryx2_pingpong";
    /// Three-process ring over Unix domain datagram sockets, blocking reads.
    pub const UDS_RING: &str = "uds_ring";
    /// The control cycle's compute (estimator + controller step), in process.
    pub const IN_PROCESS: &str = "in_process";
    /// Host-jitter meter: gaps of a thread spinning on the clock, per core.
    pub const HOST_JITTER: &str = "host_jitter";
    /// The three processes in lockstep (throughput).
    pub const LOCKSTEP: &str = "lockstep";
    /// The in-process simulator (throughput reference of lockstep).
    pub const IN_PROCESS_SIM: &str = "in_process_sim";
    /// The futex floor: three processes on core 0 forwarding through shm slots, one futex
    /// word per hop (`bench::floor`), paced at the loop's default rate.
    pub const FUTEX_FLOOR: &str = "futex_floor";
    /// The name of the wake-path experiment's entries (`experiments/wake-floor`;
    /// `strategy` = wake variant), also in reports from before it moved out of the bench.
    pub const OLD_WAKE_FLOOR: &str = "wake_floor";
    /// `arm-bench ab`: the default loop from the first folder of binaries (`pair` numbers
    /// the pairs).
    pub const AB_A: &str = "ab_a";
    /// `arm-bench ab`: the default loop from the second folder of binaries.
    pub const AB_B: &str = "ab_b";
    /// The launcher's default loop in the side-by-side step: alternating with
    /// [`UDS_PAIRED`] (`pair` numbers the pairs).
    pub const LOOP_PAIRED: &str = "loop_paired";
    /// The UDS ring in the side-by-side step, after the [`LOOP_PAIRED`] run of its pair.
    pub const UDS_PAIRED: &str = "uds_ring_paired";
    /// The onlooker step's default loop alone (no recorder, no monitor); `pair` numbers
    /// the pairs.
    pub const LOOP_ALONE: &str = "loop_alone";
    /// The onlooker step's default loop with the recorder and `arm-top` attached, after the
    /// [`LOOP_ALONE`] run of its pair.
    pub const LOOP_WATCHED: &str = "loop_watched";

    /// The entry name of A/B side `side` (`a` or `b`).
    pub fn ab_side(side: &str) -> &'static str {
        if side == "a" {
            AB_A
        } else {
            AB_B
        }
    }

    /// The side-by-side name of a run kind (`LOOP`, `UDS_RING`); others keep theirs.
    pub fn paired(name: &str) -> &str {
        match name {
            LOOP => LOOP_PAIRED,
            UDS_RING => UDS_PAIRED,
            other => other,
        }
    }
}

/// Ratio of the loop's figures to a baseline's (loop / baseline).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Ratio {
    /// p50 ratio.
    pub p50: Option<f64>,
    /// p99 ratio.
    pub p99: Option<f64>,
    /// p99.99 ratio.
    pub p9999: Option<f64>,
    /// Deadline-miss ratio over the baseline's (host jitter: host-caused misses).
    pub deadline_miss: Option<f64>,
    /// CPU ratio.
    pub cpu: Option<f64>,
}

/// One configuration's figures. Percentiles are of the entry's main distribution: the loop
/// latency (sample k published → command k held by the plant), the ring's round trip, the
/// compute time (in_process) or the host's gaps above 1 µs (host_jitter).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Run {
    /// Kind of entry, see [`names`].
    pub name: String,
    /// Side-by-side step: number of the (loop, UDS ring) pair this run belongs to.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pair: Option<u32>,
    /// Wait strategy (`futex`, `busy`, `yield`, `event`, `spin-block`; `blocking` for
    /// sockets; the wake variant for the experiment's `wake_floor`; `none` where nothing waits).
    pub strategy: String,
    /// Core placement (`same-core`, `driver-alone`, `spread`, or the cores used).
    pub placement: String,
    /// Loop rate \[Hz\]; `null` when unpaced.
    pub rate_hz: Option<f64>,
    /// Links of the scenario; `null` where the payload does not depend on it (IPC baselines).
    pub n_links: Option<usize>,
    /// Cycles measured.
    pub cycles: u64,
    /// Median \[ns\].
    pub p50_ns: Option<u64>,
    /// 90th percentile \[ns\].
    pub p90_ns: Option<u64>,
    /// 99th percentile \[ns\].
    pub p99_ns: Option<u64>,
    /// 99.9th percentile \[ns\].
    pub p999_ns: Option<u64>,
    /// 99.99th percentile \[ns\].
    pub p9999_ns: Option<u64>,
    /// Maximum \[ns\].
    pub max_ns: Option<u64>,
    /// Deadline misses / cycles; `null` where there is no deadline.
    pub deadline_miss_ratio: Option<f64>,
    /// CPU used, in % of one core, all processes of the entry together.
    pub cpu_pct: Option<f64>,
    /// The launcher's default configuration (closed-loop and lockstep entries only).
    pub default: bool,
    /// `realtime`, `lockstep`, `unpaced`, `compute` or `meter`.
    pub mode: String,
    /// Deadline misses counted.
    pub deadline_misses: Option<u64>,
    /// Misses on cycles the host stole from the plant (its tick started late); loop only.
    pub deadline_misses_host: Option<u64>,
    /// (misses − host misses) / cycles; loop only.
    pub deadline_miss_ratio_excl_host: Option<f64>,
    /// Answers taken although they arrived after their deadline (the plant's wait returned
    /// late and it accepted the command): loop from `timing.csv` (loop latency > one
    /// period), rings from the head.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub answers_after_deadline: Option<u64>,
    /// (misses + answers after their deadline) / cycles.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub deadline_miss_ratio_strict: Option<f64>,
    /// Hop latencies.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub hops: BTreeMap<String, LatencySummary>,
    /// Compute time per cycle per process.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub compute: BTreeMap<String, LatencySummary>,
    /// CPU per process, % of one core.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub cpu_pct_by_process: BTreeMap<String, f64>,
    /// Heap allocations per cycle per process (`null`: not counted).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub allocs_per_cycle: BTreeMap<String, Option<f64>>,
    /// Where `cpu_pct` comes from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu_source: Option<String>,
    /// Lockstep / simulator throughput \[cycles/s\].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cycles_per_s: Option<f64>,
    /// Host steal time over the run, % of all CPU time (from /proc/stat).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub host_steal_pct: Option<f64>,
    /// Wall time of the run \[s\], start-up included.
    pub wall_s: f64,
    /// Loop / baseline, per baseline name (closed-loop entries).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub ratio_to: BTreeMap<String, Ratio>,
    /// The run did not finish in time and was stopped; figures cover what ran.
    #[serde(default)]
    pub timed_out: bool,
    /// Anything else worth knowing (warnings, safe stops, lost samples).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
    /// Entry-specific details.
    #[serde(default, skip_serializing_if = "serde_json::Map::is_empty")]
    pub extra: serde_json::Map<String, Value>,
}

impl Run {
    /// An entry with its identifying fields.
    pub fn new(name: &str, strategy: &str, placement: &str, mode: &str) -> Self {
        Self {
            name: name.to_owned(),
            strategy: strategy.to_owned(),
            placement: placement.to_owned(),
            mode: mode.to_owned(),
            ..Self::default()
        }
    }

    /// Sets the percentiles and count from `s`.
    pub fn set_stats(&mut self, s: &LatencySummary) {
        self.p50_ns = Some(s.p50_ns);
        self.p90_ns = Some(s.p90_ns);
        self.p99_ns = Some(s.p99_ns);
        self.p999_ns = Some(s.p999_ns);
        self.p9999_ns = Some(s.p9999_ns);
        self.max_ns = Some(s.max_ns);
    }

    /// True if this is a run of `strategy` + `placement`.
    pub fn is(&self, strategy: &str, placement: &str) -> bool {
        self.strategy == strategy && self.placement == placement
    }

    /// Same rate (both unpaced, or within 0.1 %).
    pub fn same_rate(&self, other: Option<f64>) -> bool {
        match (self.rate_hz, other) {
            (Some(a), Some(b)) => (a - b).abs() <= 1e-3 * a.abs().max(b.abs()),
            (None, None) => true,
            _ => false,
        }
    }
}

/// The machine the figures were taken on.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Machine {
    /// CPU model (/proc/cpuinfo).
    pub cpu_model: String,
    /// Logical cores available to this process.
    pub cores: usize,
    /// Kernel release.
    pub kernel: String,
    /// OS (/etc/os-release).
    pub os: String,
    /// Build profile of the measured binaries (`release` or `debug`).
    pub build_profile: String,
    /// Compiler version, if `rustc` is on the PATH.
    pub rustc: Option<String>,
    /// Commit of the work tree (`git rev-parse HEAD`), if available.
    pub git_commit: Option<String>,
    /// /proc/loadavg at the start.
    pub load_avg_start: String,
    /// /proc/loadavg at the end.
    pub load_avg_end: String,
    /// Host steal over the whole benchmark, % of all CPU time.
    pub host_steal_pct: Option<f64>,
}

/// The whole output file.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Report {
    /// The machine.
    pub machine: Machine,
    /// How the benchmark was run (cycles, filters, domain).
    pub settings: serde_json::Map<String, Value>,
    /// The launcher's default configuration (`strategy`, `placement`, `rt_priority`), from
    /// [`arm_ipc::launch`].
    pub launcher_default: BTreeMap<String, String>,
    /// Every configuration measured.
    pub runs: Vec<Run>,
    /// Allocations per call of the operations of a service cycle, and the real duration of
    /// an iceoryx2 listener's timed wait (`arm-bench alloc-probe`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alloc_probe: Option<crate::probe::ProbeResult>,
    /// `arm-bench ab`: both sides' medians and the median of the per-pair differences.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ab: Option<AbSummary>,
    /// Wall time of the whole benchmark \[s\].
    pub total_wall_s: f64,
}

/// Figures of one side of an A/B comparison (medians over its runs), or the median over the
/// pairs of B − A.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct AbFigures {
    /// Runs (or pairs) the medians are over.
    pub runs: usize,
    /// Median \[ns\].
    pub p50_ns: Option<f64>,
    /// 99th percentile \[ns\].
    pub p99_ns: Option<f64>,
    /// 99.99th percentile \[ns\].
    pub p9999_ns: Option<f64>,
    /// Maximum \[ns\].
    pub max_ns: Option<f64>,
    /// Deadline misses per run.
    pub deadline_misses: Option<f64>,
    /// CPU, % of one core, all processes.
    pub cpu_pct: Option<f64>,
}

/// The result of `arm-bench ab`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct AbSummary {
    /// Folder of side A's binaries.
    pub a_dir: String,
    /// Folder of side B's binaries.
    pub b_dir: String,
    /// Side A, medians over its runs.
    pub a: AbFigures,
    /// Side B, medians over its runs.
    pub b: AbFigures,
    /// Median over the pairs of (B − A); negative: B is lower.
    pub b_minus_a: AbFigures,
}
