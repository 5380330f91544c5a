//! `wake-floor`: the wake-path floor experiment (`docs/wake-path.md` has the decision it
//! served). What waking the next process costs with a futex, an eventfd, a Unix socket and
//! iceoryx2's events, three processes on core 0, paced and unpaced, with syscalls per hop
//! counted under `strace`.
//!
//! ```text
//! wake-floor run [--cycles N] [--variants V,..] [--out FILE]   the experiment
//! wake-floor floor-stage --variant V --role a|b|c ...         one stage of a native variant
//! wake-floor ring-stage ... / uds-stage ...                   the bench's ring stages
//! ```
//!
//! `cargo run -p wake-floor --release -- run` (not in the workspace's default members).

use anyhow::Result;
use clap::{Parser, Subcommand};

use wake_floor::{lab, variants};

// Counts heap allocations (one relaxed atomic add each) so that every role can report its
// allocations per cycle, as in `arm-bench`.
#[global_allocator]
static GLOBAL: &stats_alloc::StatsAlloc<std::alloc::System> = &stats_alloc::INSTRUMENTED_SYSTEM;

#[derive(Debug, Parser)]
#[command(name = "wake-floor", version, about = "The wake-path floor experiment")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Every wake variant, paced and unpaced, with syscalls per hop; writes JSON + Markdown.
    Run(lab::LabArgs),
    /// One stage of a ring of one wake variant.
    FloorStage(variants::FloorArgs),
    /// One stage of the bench's bare iceoryx2 ring.
    RingStage(bench::ring::StageArgs),
    /// One stage of the bench's Unix-domain-socket ring.
    UdsStage(bench::uds::UdsArgs),
}

fn main() {
    let cli = Cli::parse();
    if !matches!(cli.cmd, Cmd::Run(_)) {
        arm_ipc::init_tracing();
    }
    let r: Result<()> = match cli.cmd {
        Cmd::Run(a) => lab::run_lab(a),
        Cmd::FloorStage(a) => variants::run_floor(&a),
        Cmd::RingStage(a) => bench::ring::run_stage(&a),
        Cmd::UdsStage(a) => bench::uds::run_uds(&a),
    };
    if let Err(e) = r {
        eprintln!("wake-floor: error: {e:#}");
        std::process::exit(1);
    }
}
