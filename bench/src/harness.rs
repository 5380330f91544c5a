//! `arm-bench run`: the benchmark harness. Runs the real stack through `arm-launch` and the
//! baselines as separate `arm-bench` role processes, one configuration after the other on
//! one iceoryx2 domain, and writes the JSON report and its Markdown rendering.
//!
//! Plan (N = `--cycles`, the sweep length):
//! 1. host-jitter meter on every core for N periods of 1 kHz;
//! 2. in-process compute for each n (10 N cycles);
//! 3. at 1 kHz, n = 2: every wait strategy × placement, the closed loop then the bare
//!    iceoryx2 ring of the same configuration (N cycles; the launcher's default gets
//!    `--default-factor` × N);
//! 4. the default configuration at the other rates (`--default-factor` × N; the highest rate
//!    gets `--long-cycles`, 1,000,000 by default), each followed by its ring (N cycles);
//! 5. the lowest-median configuration of step 3 (the low-latency option) at the other rates;
//! 6. the UDS ring at 1 kHz in each placement; then side by side, `--pairs` alternating
//!    runs of the default loop and the UDS ring on core 0 (`--pair-cycles` each), which
//!    judge the loop-vs-UDS goals; `--pairs` alternating runs of the default loop on core 0
//!    without and with its onlookers (the recorder and `arm-top`, which needs tmux); the
//!    iceoryx2 ping-pong for each strategy, on one core and on two;
//! 7. the default configuration for n ≠ 2 (scaling);
//! 8. lockstep through the three processes for each strategy but busy (two spinners always
//!    share a core) on one and two cores, and the in-process simulator;
//! 9. the wake-path floor ([`crate::floor`], `harness/floor.rs`): every wake variant at
//!    1 kHz (N cycles) and unpaced, three processes on core 0, and its syscalls per hop under
//!    `strace` (skipped with `--no-floor`; `--only-floor` runs only it, the host jitter, the
//!    default loop and the UDS ring at 1 kHz on core 0, the side-by-side pairs and the
//!    low-latency loop with its UDS ring).
//!
//! Ring and UDS stages get the launcher's SCHED_FIFO steps in paced runs: A (driver's seat)
//! base + 2, C (controller's) base + 1, B (estimator's) base, so that each hand-off on one
//! core preempts the sender as in the loop; unpaced runs use ordinary scheduling. "The
//! default configuration" is the launcher's own ([`arm_ipc::launch`]).
//!
//! The parts: `settings` (placements, the launcher's defaults, the report's settings),
//! `host` (machine and steal), `procs` (child processes, their logs and typed result
//! files), `closed_loop` (arm-launch runs, read back as `arm_report::summary::Summary` and
//! `arm_schema::DriverSummary`), `baseline` (the IPC rings), `measure` (the single-process
//! measurements) and `floor` (step 9); this file holds the plan.

use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use arm_ipc::WaitStrategy;

use crate::report;
use crate::run::{names, Report, Run};

mod baseline;
mod closed_loop;
mod floor;
mod host;
mod measure;
mod procs;
mod settings;

use closed_loop::LoopRun;
use settings::{strategy_from_name, LauncherDefault};
pub use settings::{strategy_name, Placement};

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
    /// Folder with arm-launch, arm-driver-sim, ... (default: next to this executable).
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
    /// Skip the wake-path floor (step 9).
    #[arg(long, conflicts_with = "only_floor")]
    pub no_floor: bool,
    /// Run only the wake path: host jitter, the default loop and the UDS ring on core 0 at
    /// 1 kHz (--default-factor × --cycles each), the low-latency loop and the UDS ring in
    /// its placement, and the wake-path floor.
    #[arg(long)]
    pub only_floor: bool,
    /// Side-by-side step: this many alternating pairs of the default loop and the UDS ring
    /// on core 0 at 1 kHz, which judge the loop-vs-UDS goals (0: skip; the goals then use
    /// the single long runs).
    #[arg(long, default_value_t = 5)]
    pub pairs: u32,
    /// Cycles of each run of the side-by-side step.
    #[arg(long, default_value_t = 10_000)]
    pub pair_cycles: u64,
}

/// The harness state.
struct Harness {
    args: RunArgs,
    bin_dir: PathBuf,
    me: PathBuf,
    work: PathBuf,
    report: Report,
    /// Number of the last run folder.
    idx: usize,
    /// The launcher's defaults.
    default: LauncherDefault,
    long_cycles: u64,
    failures: usize,
    /// Set while the side-by-side step runs: the pair its runs belong to.
    pairing: Option<u32>,
}

/// Runs the benchmark and writes the report.
pub fn run_harness(args: RunArgs) -> Result<()> {
    let t0 = Instant::now();
    let steal0 = host::read_steal();
    let mut h = Harness::new(args)?;
    h.plan()?;
    h.report.machine.load_avg_end = host::read_loadavg();
    h.report.machine.host_steal_pct = host::steal_pct(steal0, host::read_steal());
    h.report.total_wall_s = t0.elapsed().as_secs_f64();
    report::finish(&mut h.report);
    h.write(true)?;
    if h.failures == 0 && !h.args.keep_work {
        let _ = std::fs::remove_dir_all(&h.work);
    } else {
        eprintln!("arm-bench: run folders kept in {}", h.work.display());
    }
    println!("{}", report::markdown(&h.report));
    eprintln!(
        "arm-bench: {} entries in {:.0} s → {} (+ .md)",
        h.report.runs.len(),
        h.report.total_wall_s,
        h.args.out.display()
    );
    Ok(())
}

/// Arguments of `arm-bench render`.
#[derive(Debug, Clone, clap::Args)]
pub struct RenderArgs {
    /// A report written by `arm-bench run`.
    #[arg(long, default_value = "bench/results/latest.json")]
    pub json: PathBuf,
}

/// Recomputes ratios, goals and recommendation of an existing report, rewrites it and its
/// Markdown, and prints the Markdown.
pub fn render(args: &RenderArgs) -> Result<()> {
    let text = std::fs::read_to_string(&args.json)
        .with_context(|| format!("reading {}", args.json.display()))?;
    let mut rep: Report = serde_json::from_str(&text).context("parsing the report")?;
    report::finish(&mut rep);
    std::fs::write(&args.json, serde_json::to_string_pretty(&rep)?)?;
    let md = report::markdown(&rep);
    std::fs::write(args.json.with_extension("md"), &md)?;
    println!("{md}");
    Ok(())
}

impl Harness {
    /// Checks the arguments and the binaries, creates the work folder and the report's
    /// machine, settings and launcher-default blocks.
    fn new(args: RunArgs) -> Result<Self> {
        let me = std::env::current_exe().context("locating arm-bench")?;
        let bin_dir = match &args.bin_dir {
            Some(d) => d.clone(),
            None => me
                .parent()
                .map(Path::to_path_buf)
                .context("locating the binaries")?,
        };
        let launch = bin_dir.join("arm-launch");
        if !launch.exists() {
            bail!(
                "{} not found: build the workspace's binaries first (scripts/bench.sh does)",
                launch.display()
            );
        }
        if args.rates.is_empty() || args.strategies.is_empty() || args.placements.is_empty() {
            bail!("--rates, --strategies and --placements need at least one value each");
        }
        let work = bin_dir
            .parent()
            .unwrap_or(&bin_dir)
            .join("bench-work")
            .join(format!("{}-{}", args.domain, std::process::id()));
        std::fs::create_dir_all(&work).with_context(|| format!("creating {}", work.display()))?;
        let default = LauncherDefault::of_launcher();
        let long_cycles = args.long_cycles.unwrap_or(50 * args.cycles);
        let mut report = Report {
            machine: host::machine(&bin_dir),
            settings: settings::settings(&args, long_cycles),
            ..Report::default()
        };
        for (k, v) in [
            ("strategy", strategy_name(default.wait)),
            ("placement", default.placement.as_str().to_owned()),
            ("rt_priority", default.rt_priority.to_string()),
        ] {
            report.launcher_default.insert(k.into(), v);
        }
        let h = Self {
            report,
            args,
            bin_dir,
            me,
            work,
            idx: 0,
            default,
            long_cycles,
            failures: 0,
            pairing: None,
        };
        h.announce();
        Ok(h)
    }

    /// Says what runs where, and warns when the machine is busy at the start.
    fn announce(&self) {
        eprintln!(
            "arm-bench: {} / {} cycles (sweep / longest run), launcher default {} + {}, binaries {} ({}), work {}",
            self.args.cycles,
            self.long_cycles,
            self.report.launcher_default["strategy"],
            self.report.launcher_default["placement"],
            self.bin_dir.display(),
            self.report.machine.build_profile,
            self.work.display()
        );
        let load1: f64 = self
            .report
            .machine
            .load_avg_start
            .split_whitespace()
            .next()
            .and_then(|v| v.parse().ok())
            .unwrap_or(0.0);
        if load1 > 0.5 {
            eprintln!("arm-bench: warning: load average {load1:.2} at the start: other work on the machine distorts the figures (compare host_jitter)");
        }
    }

    fn rate0(&self) -> f64 {
        self.args.rates[0]
    }

    fn max_rate(&self) -> f64 {
        self.args.rates.iter().copied().fold(f64::MIN, f64::max)
    }

    /// A realtime (or lockstep) closed loop of n = 2.
    fn loop_at(
        &mut self,
        wait: WaitStrategy,
        placement: Placement,
        rate: f64,
        cycles: u64,
    ) -> Result<()> {
        self.closed_loop(LoopRun {
            wait,
            placement,
            rate,
            n: 2,
            cycles,
            lockstep: false,
            watched: None,
        })
    }

    /// The whole plan (see the module's docs).
    fn plan(&mut self) -> Result<()> {
        let n_cycles = self.args.cycles;
        if self.args.only_floor {
            return self.plan_only_floor();
        }
        // 0. where allocations come from.
        self.alloc_probe()?;
        // 1. host jitter.
        self.jitter((n_cycles as f64 / 1000.0).max(0.5))?;
        // 2. in-process compute.
        let cc = self.args.compute_cycles.unwrap_or(10 * n_cycles).max(100);
        for n in self.args.links.clone() {
            self.in_process(n, cc)?;
        }
        // 3.-5. the loop: sweep, rates, low-latency option.
        self.plan_sweep()?;
        self.plan_rates()?;
        // 6. UDS ring and ping-pong.
        for p in self.args.placements.clone() {
            self.uds(p, self.rate0(), n_cycles)?;
        }
        self.side_by_side()?;
        self.onlookers()?;
        for p in self.pair_placements() {
            for s in self.args.strategies.clone() {
                self.pingpong(s, p, n_cycles)?;
            }
        }
        // 7. scaling.
        if let Some((s, p)) = self.default.config() {
            for n in self.args.links.clone().into_iter().filter(|&n| n != 2) {
                self.closed_loop(LoopRun {
                    wait: s,
                    placement: p,
                    rate: self.rate0(),
                    n,
                    cycles: n_cycles,
                    lockstep: false,
                    watched: None,
                })?;
            }
        }
        // 8. lockstep and the in-process simulator.
        let lockstep_cycles = n_cycles.max(1000);
        self.plan_lockstep(lockstep_cycles)?;
        self.sim(lockstep_cycles)?;
        // 9. the wake-path floor.
        if !self.args.no_floor {
            self.wake_floor()?;
        }
        Ok(())
    }

    /// The wake path alone, like for like in one run: the host's jitter; the default loop
    /// and the UDS ring on core 0 at 1 kHz, both --default-factor × --cycles; the
    /// low-latency loop and the UDS ring in its placement; then the floor.
    fn plan_only_floor(&mut self) -> Result<()> {
        let n_cycles = self.args.cycles;
        self.jitter((n_cycles as f64 / 1000.0).max(0.5))?;
        let (s, _) = self
            .default
            .config()
            .unwrap_or((WaitStrategy::Futex, Placement::SameCore));
        let long = self.args.default_factor.max(1) * n_cycles;
        self.loop_at(s, Placement::SameCore, floor::RATE_HZ, long)?;
        self.uds(Placement::SameCore, floor::RATE_HZ, long)?;
        self.side_by_side()?;
        self.loop_at(
            WaitStrategy::Yield,
            Placement::Spread,
            floor::RATE_HZ,
            n_cycles,
        )?;
        self.uds(Placement::Spread, floor::RATE_HZ, n_cycles)?;
        self.wake_floor()
    }

    /// The default loop and the UDS ring on core 0 at 1 kHz, in `--pairs` alternating runs
    /// of `--pair-cycles` each. This host's speed drifts over minutes (the same build's
    /// medians move by ±30 % between runs), so two long runs one after the other compare
    /// two different hosts; pairs interleaved like this compare like for like, and their
    /// spread shows how far one pair can be trusted.
    fn side_by_side(&mut self) -> Result<()> {
        let (s, _) = self
            .default
            .config()
            .unwrap_or((WaitStrategy::Futex, Placement::SameCore));
        let cycles = self.args.pair_cycles;
        for i in 0..self.args.pairs {
            self.pairing = Some(i);
            let done = self
                .loop_at(s, Placement::SameCore, floor::RATE_HZ, cycles)
                .and_then(|()| self.uds(Placement::SameCore, floor::RATE_HZ, cycles));
            self.pairing = None;
            done?;
        }
        Ok(())
    }

    /// The default loop on core 0 at 1 kHz without and with its onlookers (the recorder,
    /// and `arm-top` attached in a tmux pane), in `--pairs` alternating runs of
    /// `--pair-cycles`: what watching the loop costs it, like for like.
    fn onlookers(&mut self) -> Result<()> {
        let (s, _) = self
            .default
            .config()
            .unwrap_or((WaitStrategy::Futex, Placement::SameCore));
        for i in 0..self.args.pairs {
            for watched in [false, true] {
                self.closed_loop(LoopRun {
                    wait: s,
                    placement: Placement::SameCore,
                    rate: floor::RATE_HZ,
                    n: 2,
                    cycles: self.args.pair_cycles,
                    lockstep: false,
                    watched: Some((i, watched)),
                })?;
            }
        }
        Ok(())
    }

    /// Step 3: strategy × placement at the first rate, each followed by its ring.
    fn plan_sweep(&mut self) -> Result<()> {
        let fac = self.args.default_factor.max(1);
        let rate0 = self.rate0();
        for p in self.args.placements.clone() {
            for s in self.args.strategies.clone() {
                let c = if self.default.is(s, p) {
                    fac * self.args.cycles
                } else {
                    self.args.cycles
                };
                self.loop_at(s, p, rate0, c)?;
                self.ring(s, p, rate0, c)?;
            }
        }
        Ok(())
    }

    /// Steps 4 and 5: the default at the other rates (the highest gets --long-cycles),
    /// then the low-latency option (lowest median of step 3), each followed by its ring.
    fn plan_rates(&mut self) -> Result<()> {
        let n_cycles = self.args.cycles;
        let fac = self.args.default_factor.max(1);
        let max_rate = self.max_rate();
        let others: Vec<f64> = self.args.rates.iter().copied().skip(1).collect();
        let default = self.default.config();
        if let Some((s, p)) = default {
            for &r in &others {
                let c = if r == max_rate {
                    self.long_cycles
                } else {
                    fac * n_cycles
                };
                self.loop_at(s, p, r, c)?;
                self.ring(s, p, r, n_cycles)?;
            }
        }
        if let Some((s, p)) = self.fastest(self.rate0()).filter(|f| Some(*f) != default) {
            for &r in &others {
                self.loop_at(s, p, r, n_cycles)?;
                self.ring(s, p, r, n_cycles)?;
            }
        }
        Ok(())
    }

    /// The placements of the two-process runs (ping-pong, lockstep): one core and two.
    fn pair_placements(&self) -> Vec<Placement> {
        self.args
            .placements
            .iter()
            .copied()
            .filter(|p| matches!(p, Placement::SameCore | Placement::Spread))
            .collect()
    }

    /// Step 8: lockstep through the three processes for each strategy but busy.
    fn plan_lockstep(&mut self, cycles: u64) -> Result<()> {
        for p in self.pair_placements() {
            for s in self.args.strategies.clone() {
                if s == WaitStrategy::Busy {
                    eprintln!("arm-bench: lockstep busy + {} skipped: three spinning processes on two cores put two spinners on one core, which wait a scheduler slice per hand-off (~100 cycles/s)", p.name());
                    continue;
                }
                self.closed_loop(LoopRun {
                    wait: s,
                    placement: p,
                    rate: self.rate0(),
                    n: 2,
                    cycles,
                    lockstep: true,
                    watched: None,
                })?;
            }
        }
        Ok(())
    }

    /// The low-latency option at `rate` (see [`report::low_latency_pick`]).
    fn fastest(&self, rate: f64) -> Option<(WaitStrategy, Placement)> {
        let sweep: Vec<&Run> = self
            .report
            .runs
            .iter()
            .filter(|r| r.name == names::LOOP && r.same_rate(Some(rate)) && r.n_links == Some(2))
            .filter(|r| !r.timed_out && r.p50_ns.is_some_and(|v| v > 0))
            .collect();
        let best = report::low_latency_pick(&sweep)?;
        Some((
            strategy_from_name(&best.strategy)?,
            Placement::from_name(&best.placement)?,
        ))
    }

    /// A new numbered run folder `NNN-kind` under the work folder.
    fn next_dir(&mut self, kind: &str) -> Result<PathBuf> {
        self.idx += 1;
        let d = self.work.join(format!("{:03}-{kind}", self.idx));
        std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
        Ok(d)
    }

    /// Adds an entry, prints its line, tidies its folder and writes the report so far.
    fn push(&mut self, mut run: Run, dir: &Path, ok: bool) -> Result<()> {
        if let Some(i) = self.pairing {
            run.name = names::paired(&run.name).to_owned();
            run.pair = Some(i);
        }
        eprintln!("[{:>3}] {}", self.idx, report::one_line(&run));
        if ok && !self.args.keep_work {
            let _ = std::fs::remove_dir_all(dir);
        } else {
            if !ok {
                self.failures += 1;
                eprintln!("      (logs kept in {})", dir.display());
            }
            procs::remove_csvs(dir);
        }
        self.report.runs.push(run);
        self.write(false)
    }

    /// Writes the report so far (`<out>.tmp`) or the final one.
    fn write(&self, last: bool) -> Result<()> {
        let out = &self.args.out;
        if let Some(d) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
        }
        let text = serde_json::to_string_pretty(&self.report)?;
        if last {
            std::fs::write(out, text).with_context(|| format!("writing {}", out.display()))?;
            let md = out.with_extension("md");
            std::fs::write(&md, report::markdown(&self.report))
                .with_context(|| format!("writing {}", md.display()))?;
            let _ = std::fs::remove_file(procs::tmp_path(out));
        } else {
            std::fs::write(procs::tmp_path(out), text)?;
        }
        Ok(())
    }

    /// Starts `arm-bench args` (a role of this binary) with its output in `log`.
    fn spawn_self(&self, args: &[String], log: &Path) -> Result<Child> {
        procs::spawn(&self.me, args, log)
    }
}
