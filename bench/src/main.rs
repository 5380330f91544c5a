//! `arm-bench`: the benchmark harness (`run`) and the baseline roles it spawns.
//!
//! ```text
//! arm-bench run [--cycles N] [--out FILE] ...      the whole benchmark (scripts/bench.sh)
//! arm-bench render [--json FILE]                   recompute the ratios of a report, rewrite .md
//! arm-bench ab --a DIR --b DIR [--pairs K]         the default loop from two builds, in pairs
//! arm-bench ring-stage --role a|b|c|pong ...       bare iceoryx2 ring / ping-pong stage
//! arm-bench uds-stage --role a|b|c ...             Unix-domain-socket ring stage
//! arm-bench floor-stage --role a|b|c --id ID       futex floor ring stage
//! arm-bench jitter --seconds S                     host-jitter meter, one thread per core
//! arm-bench witness --seconds S --result F         host-pause witness next to a run
//! arm-bench in-process --n N --cycles C            control-cycle compute, in process
//! arm-bench scenario --n N --rate HZ --out FILE    the closed-loop runs' scenario, as TOML
//! arm-bench sim --cycles C                         in-process simulator throughput
//! arm-bench alloc-probe --domain D --result F      allocations per call of cycle operations
//! ```

use std::path::PathBuf;

use anyhow::Result;
use bench::{compute, floor, harness, jitter, probe, ring, role, uds, witness};
use clap::{Parser, Subcommand};

// Counts heap allocations (one relaxed atomic add each) so that every role can report its
// allocations per cycle.
#[global_allocator]
static GLOBAL: &stats_alloc::StatsAlloc<std::alloc::System> = &stats_alloc::INSTRUMENTED_SYSTEM;

#[derive(Debug, Parser)]
#[command(
    name = "arm-bench",
    version,
    about = "Benchmarks of the arm control stack"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// The whole benchmark: loop, baselines, sweeps; writes JSON + Markdown.
    Run(harness::RunArgs),
    /// Recompute the ratios of a report and rewrite its Markdown table.
    Render(harness::RenderArgs),
    /// The default loop from two folders of binaries, in alternating pairs (before/after).
    Ab(harness::AbArgs),
    /// One stage of the bare iceoryx2 ring or ping-pong.
    RingStage(ring::StageArgs),
    /// One stage of the Unix-domain-socket ring.
    UdsStage(uds::UdsArgs),
    /// One stage of the futex floor ring.
    FloorStage(floor::FloorArgs),
    /// Host-jitter meter.
    Jitter(jitter::JitterArgs),
    /// Host-pause witness next to a run (one SCHED_FIFO 99 thread per core).
    Witness(witness::WitnessArgs),
    /// In-process control-cycle compute for one n.
    InProcess(InProcessArgs),
    /// Writes the scenario the closed-loop runs use for n links at a rate (TOML), for the
    /// several-arms sweep (`scripts/bench.sh arms`).
    Scenario(ScenarioArgs),
    /// In-process simulator throughput (paper scenario).
    Sim(SimArgs),
    /// Heap allocations per call of the operations a service cycle performs.
    AllocProbe(probe::ProbeArgs),
}

#[derive(Debug, clap::Args)]
struct InProcessArgs {
    /// Links.
    #[arg(long, default_value_t = 2)]
    n: usize,
    /// Cycles.
    #[arg(long, default_value_t = 200_000)]
    cycles: u64,
    /// Pin to this core.
    #[arg(long)]
    cpu: Option<usize>,
    /// Result file (JSON); printed to stdout if omitted.
    #[arg(long)]
    result: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
struct ScenarioArgs {
    /// Links.
    #[arg(long, default_value_t = 2)]
    n: usize,
    /// Control rate [Hz].
    #[arg(long, default_value_t = 1000.0)]
    rate: f64,
    /// Duration [s].
    #[arg(long, default_value_t = 10.0)]
    duration_s: f64,
    /// The file to write.
    #[arg(long)]
    out: PathBuf,
}

/// `arm-bench scenario`: the closed-loop runs' scenario (`compute::loop_scenario`) at a
/// rate, with a watchdog of a second's worth of periods, like the harness's own runs.
fn write_scenario(a: &ScenarioArgs) -> Result<()> {
    let mut sc = compute::loop_scenario(a.n);
    sc.timing.rate_hz = a.rate;
    sc.timing.duration_s = a.duration_s;
    sc.safety.command_timeout_periods = (a.rate as u32).max(2);
    std::fs::write(&a.out, toml::to_string(&sc)?)?;
    Ok(())
}

#[derive(Debug, clap::Args)]
struct SimArgs {
    /// Cycles per simulation.
    #[arg(long, default_value_t = 20_000)]
    cycles: u64,
    /// Repeat until this much time has passed [s].
    #[arg(long, default_value_t = 1.0)]
    min_s: f64,
    /// Pin to this core.
    #[arg(long)]
    cpu: Option<usize>,
    /// Result file (JSON); printed to stdout if omitted.
    #[arg(long)]
    result: Option<PathBuf>,
}

fn emit(result: &Option<PathBuf>, v: &impl serde::Serialize) -> Result<()> {
    match result {
        Some(p) => role::write_json(p, v),
        None => {
            println!("{}", serde_json::to_string_pretty(v)?);
            Ok(())
        }
    }
}

fn main() {
    let cli = Cli::parse();
    if !matches!(cli.cmd, Cmd::Run(_) | Cmd::Render(_) | Cmd::Ab(_)) {
        arm_ipc::init_tracing();
    }
    let r = match cli.cmd {
        Cmd::Run(a) => harness::run_harness(a),
        Cmd::Render(a) => harness::render(&a),
        Cmd::Ab(a) => harness::run_ab(a),
        Cmd::RingStage(a) => ring::run_stage(&a),
        Cmd::UdsStage(a) => uds::run_uds(&a),
        Cmd::FloorStage(a) => floor::run_floor(&a),
        Cmd::Jitter(a) => jitter::run_jitter(&a),
        Cmd::Witness(a) => witness::run_witness(&a),
        Cmd::InProcess(a) => role::pin(a.cpu)
            .and_then(|()| compute::measure(a.n, a.cycles))
            .and_then(|r| emit(&a.result, &r)),
        Cmd::AllocProbe(a) => probe::run_probe(&a),
        Cmd::Scenario(a) => write_scenario(&a),
        Cmd::Sim(a) => role::pin(a.cpu)
            .and_then(|()| compute::simulate(a.cycles, a.min_s))
            .and_then(|r| emit(&a.result, &r)),
    };
    if let Err(e) = r {
        eprintln!("arm-bench: error: {e:#}");
        std::process::exit(1);
    }
}
