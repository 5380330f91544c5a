//! Host-jitter meter: one thread per core, pinned, spinning on `Instant::now()` for a fixed
//! time and recording every gap between consecutive reads longer than [`GAP_FLOOR_NS`].
//! A gap is time the thread did not run: an interrupt, the guest scheduler, or the host
//! stealing the vCPU. Gaps of a period or more would make a tick late whatever our code did,
//! so they tell host-caused deadline misses apart from ours.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

use crate::meter::{Cost, Meter};
use crate::role::write_json;
use crate::stats::LatencySummary;

/// Gaps at or below this are the loop's own cost (a clock read) and not recorded.
pub const GAP_FLOOR_NS: u64 = 1_000;

/// Thresholds whose exceedances are counted: the periods of 10, 5, 2 and 1 kHz and 50 µs.
pub const THRESHOLDS_NS: [u64; 5] = [50_000, 100_000, 200_000, 500_000, 1_000_000];

/// Arguments of `arm-bench jitter`.
#[derive(Debug, Clone, clap::Args)]
pub struct JitterArgs {
    /// How long each thread spins [s].
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Cores to measure, one pinned thread each (default: all).
    #[arg(long, value_delimiter = ',')]
    pub cpus: Vec<usize>,
    /// Where to write the [`JitterResult`] (JSON).
    #[arg(long)]
    pub result: PathBuf,
}

/// Gaps seen on one core.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct CoreJitter {
    /// The core.
    pub cpu: usize,
    /// Distribution of the gaps above [`GAP_FLOOR_NS`] \[ns\].
    pub gaps: LatencySummary,
    /// Gaps longer than each of [`THRESHOLDS_NS`] (key: threshold in ns).
    pub gaps_over_ns: BTreeMap<u64, u64>,
    /// Sum of the recorded gaps over the wall time, in %.
    pub stolen_pct: f64,
    /// Wall time spun \[s\].
    pub wall_s: f64,
    /// Clock reads.
    pub reads: u64,
}

/// What `arm-bench jitter` reports.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct JitterResult {
    /// One entry per measured core.
    pub per_core: Vec<CoreJitter>,
    /// All cores' gaps together.
    pub all: LatencySummary,
    /// All cores' exceedance counts.
    pub gaps_over_ns: BTreeMap<u64, u64>,
    /// Core-seconds measured (wall time × cores).
    pub core_seconds: f64,
    /// CPU and allocations of the meter itself (≈ 100 % per core).
    pub cost: Cost,
}

fn spin(cpu: usize, dur: Duration) -> Result<(CoreJitter, Histogram<u64>)> {
    let core = core_affinity::CoreId { id: cpu };
    if !core_affinity::set_for_current(core) {
        anyhow::bail!("cannot pin the jitter thread to core {cpu}");
    }
    let mut h = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
    let start = Instant::now();
    let end = start + dur;
    let mut prev = start;
    let mut stolen = 0u64;
    let mut reads = 0u64;
    let mut max_gap = 0u64;
    loop {
        let now = Instant::now();
        reads += 1;
        let gap = (now - prev).as_nanos() as u64;
        if gap > GAP_FLOOR_NS {
            h.saturating_record(gap);
            stolen += gap;
            max_gap = max_gap.max(gap);
        }
        prev = now;
        if now >= end {
            break;
        }
    }
    let wall_s = start.elapsed().as_secs_f64();
    let over = THRESHOLDS_NS
        .iter()
        .map(|&t| (t, over_count(&h, t)))
        .collect();
    let mut gaps = crate::stats::from_histogram(&h);
    gaps.max_ns = max_gap;
    Ok((
        CoreJitter {
            cpu,
            gaps,
            gaps_over_ns: over,
            stolen_pct: 100.0 * stolen as f64 * 1e-9 / wall_s,
            wall_s,
            reads,
        },
        h,
    ))
}

/// Recorded values strictly above `t` (at histogram resolution).
fn over_count(h: &Histogram<u64>, t: u64) -> u64 {
    h.iter_recorded()
        .filter(|v| v.value_iterated_to() > t)
        .map(|v| v.count_at_value())
        .sum()
}

/// `cpus`, or every core of the machine when empty.
pub fn cores_or_all(cpus: &[usize]) -> Vec<usize> {
    if cpus.is_empty() {
        core_affinity::get_core_ids()
            .unwrap_or_default()
            .iter()
            .map(|c| c.id)
            .collect()
    } else {
        cpus.to_vec()
    }
}

/// Runs the meter on the requested cores and writes the result.
pub fn run_jitter(args: &JitterArgs) -> Result<()> {
    let cpus = cores_or_all(&args.cpus);
    let dur = Duration::from_secs_f64(args.seconds);
    let meter = Meter::start();
    let handles: Vec<_> = cpus
        .iter()
        .map(|&cpu| std::thread::spawn(move || spin(cpu, dur)))
        .collect();
    let mut all = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
    let mut per_core = Vec::new();
    for h in handles {
        let (c, hist) = h
            .join()
            .map_err(|_| anyhow::anyhow!("jitter thread panicked"))??;
        all.add(&hist).context("merging histograms")?;
        per_core.push(c);
    }
    let core_seconds = per_core.iter().map(|c| c.wall_s).sum();
    let mut all_stats = crate::stats::from_histogram(&all);
    all_stats.max_ns = per_core.iter().map(|c| c.gaps.max_ns).max().unwrap_or(0);
    let result = JitterResult {
        all: all_stats,
        gaps_over_ns: THRESHOLDS_NS
            .iter()
            .map(|&t| (t, over_count(&all, t)))
            .collect(),
        per_core,
        core_seconds,
        cost: meter.finish(1),
    };
    write_json(&args.result, &result)
}
