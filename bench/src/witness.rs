//! Host-pause witness (`arm-bench witness`): next to a running loop, one thread per core,
//! pinned, at `SCHED_FIFO` 99 (above every loop process), wakes on an absolute schedule
//! every `--period-us` and records each wake-up later than `--late-us`, with the instant it
//! was due (`CLOCK_MONOTONIC`). Nothing of ours runs above it, so a late wake-up is time the
//! core did not run at all for it: the host pausing the vCPU, or the kernel. A deadline
//! miss during such a gap on its core is the machine's, not the loop's; the several-arms
//! benchmark (`bench/arms/sweep.py`) classifies the misses the driver could not tell apart
//! itself that way. Unlike the spinning jitter meter it costs a wake-up per period only, so
//! it can run during the measured run.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::role::write_json;

/// Arguments of `arm-bench witness`.
#[derive(Debug, Clone, clap::Args)]
pub struct WitnessArgs {
    /// How long to watch [s].
    #[arg(long)]
    pub seconds: f64,
    /// Cores to watch, one thread each (default: all).
    #[arg(long, value_delimiter = ',')]
    pub cpus: Vec<usize>,
    /// Wake-up period [µs].
    #[arg(long, default_value_t = 1000)]
    pub period_us: u64,
    /// Record wake-ups later than this [µs].
    #[arg(long, default_value_t = 200)]
    pub late_us: u64,
    /// Where to write the [`WitnessResult`] (JSON).
    #[arg(long)]
    pub result: PathBuf,
}

/// One late wake-up.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Gap {
    /// When the wake-up was due, `CLOCK_MONOTONIC` \[ns\].
    pub due_ns: u64,
    /// How late it came \[ns\].
    pub late_ns: u64,
}

/// What one core's thread saw.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct CoreWitness {
    pub cpu: usize,
    /// Whether the thread got `SCHED_FIFO` 99 (without it, it proves nothing).
    pub fifo: bool,
    pub wakeups: u64,
    pub gaps: Vec<Gap>,
    /// The largest lateness seen \[ns\].
    pub max_late_ns: u64,
}

/// What `arm-bench witness` reports.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct WitnessResult {
    pub period_ns: u64,
    pub late_ns: u64,
    pub per_core: Vec<CoreWitness>,
}

fn watch(cpu: usize, a: &WitnessArgs) -> Result<CoreWitness> {
    if !core_affinity::set_for_current(core_affinity::CoreId { id: cpu }) {
        anyhow::bail!("cannot pin the witness to core {cpu}");
    }
    let fifo = arm_ipc::set_realtime_priority(Some(99));
    let period = Duration::from_micros(a.period_us.max(50));
    let floor = a.late_us * 1000;
    let end = Instant::now() + Duration::from_secs_f64(a.seconds);
    let (mut next, mut next_ns) = (Instant::now(), arm_ipc::monotonic_ns());
    let mut w = CoreWitness {
        cpu,
        fifo,
        ..Default::default()
    };
    while next < end {
        next += period;
        next_ns += period.as_nanos() as u64;
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
        let late = Instant::now().saturating_duration_since(next).as_nanos() as u64;
        w.wakeups += 1;
        w.max_late_ns = w.max_late_ns.max(late);
        if late > floor {
            w.gaps.push(Gap {
                due_ns: next_ns,
                late_ns: late,
            });
        }
    }
    Ok(w)
}

/// Runs the witness on the requested cores and writes the result.
pub fn run_witness(a: &WitnessArgs) -> Result<()> {
    let cpus = crate::jitter::cores_or_all(&a.cpus);
    let handles: Vec<_> = cpus
        .iter()
        .map(|&cpu| {
            let a = a.clone();
            std::thread::spawn(move || watch(cpu, &a))
        })
        .collect();
    let mut per_core = Vec::new();
    for h in handles {
        per_core.push(
            h.join()
                .map_err(|_| anyhow::anyhow!("a witness thread panicked"))??,
        );
    }
    let r = WitnessResult {
        period_ns: a.period_us * 1000,
        late_ns: a.late_us * 1000,
        per_core,
    };
    write_json(&a.result, &r).context("writing the witness's result")
}
