//! The command line of `arm-bench run`.

use std::path::PathBuf;

use arm_ipc::WaitStrategy;

use crate::topology::Placement;

/// Arguments of `arm-bench run`.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Sweep length: cycles of each strategy × placement run at 1 kHz, of the baselines, the
    /// scaling and lockstep runs.
    #[arg(long, default_value_t = 20_000)]
    pub cycles: u64,
    /// Cycles of the longest run, the default configuration at the highest rate
    /// (default: 50 × --cycles, i.e. 1,000,000 for a default run).
    #[arg(long)]
    pub long_cycles: Option<u64>,
    /// The default configuration's runs at the other rates get this many × --cycles, so
    /// that its deadline-miss ratios resolve 1e-5.
    #[arg(long, default_value_t = 5)]
    pub default_factor: u64,
    /// Cycles of each in-process compute measurement (default: 10 × --cycles).
    #[arg(long)]
    pub compute_cycles: Option<u64>,
    /// Output JSON; the Markdown goes next to it with extension .md.
    #[arg(long, default_value = "bench/results/latest.json")]
    pub out: PathBuf,
    /// iceoryx2 domain all runs use, one after the other.
    #[arg(long, default_value = "armbench", value_parser = arm_ipc::parse_domain)]
    pub domain: String,
    /// Folder with arm-launch and the binaries it starts (default: next to this executable).
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// Wait strategies to sweep.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [WaitStrategy::Futex, WaitStrategy::Event, WaitStrategy::Yield, WaitStrategy::Busy, WaitStrategy::SpinBlock])]
    pub strategies: Vec<WaitStrategy>,
    /// Placements to sweep.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [Placement::SameCore, Placement::DriverAlone, Placement::Spread])]
    pub placements: Vec<Placement>,
    /// Loop rates [Hz]; the first is the sweep's, the highest gets --long-cycles.
    #[arg(long, value_delimiter = ',', default_values_t = [1000.0, 2000.0, 5000.0, 10000.0])]
    pub rates: Vec<f64>,
    /// Link counts for the scaling runs (2 is the paper's scenario).
    #[arg(long, value_delimiter = ',', default_values_t = [2, 4, 7, 16])]
    pub links: Vec<usize>,
    /// Spin window of spin-block [µs].
    #[arg(long, default_value_t = 20)]
    pub spin_us: u64,
    /// Keep every run's folder (logs, CSVs) under the work folder.
    #[arg(long)]
    pub keep_work: bool,
    /// Skip the futex floor (step 9).
    #[arg(long)]
    pub no_floor: bool,
    /// Side-by-side step: this many alternating pairs of the default loop and the UDS ring
    /// on core 0 at 1 kHz, which judge the loop-vs-UDS goals (0: skip; the goals then use
    /// the single long runs).
    #[arg(long, default_value_t = 5)]
    pub pairs: u32,
    /// Cycles of each run of the side-by-side step.
    #[arg(long, default_value_t = 10_000)]
    pub pair_cycles: u64,
}
