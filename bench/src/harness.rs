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
//! 6. the UDS ring at 1 kHz in each placement; the iceoryx2 ping-pong for each strategy,
//!    on one core and on two;
//! 7. the default configuration for n ≠ 2 (scaling);
//! 8. lockstep through the three processes for each strategy but busy (two spinners always
//!    share a core) on one and two cores, and the in-process simulator;
//! 9. the wake-path floor ([`crate::floor`], `harness/floor.rs`): every wake variant at
//!    1 kHz (N cycles) and unpaced, three processes on core 0, and its syscalls per hop under
//!    `strace` (skipped with `--no-floor`; `--only-floor` runs only it and the default loop
//!    at 1 kHz on core 0).
//!
//! Ring and UDS stages get the launcher's SCHED_FIFO steps in paced runs: A (plant's seat)
//! base + 2, C (controller's) base + 1, B (estimator's) base, so that each hand-off on one
//! core preempts the sender as in the loop; unpaced runs use ordinary scheduling.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use arm_service::{CpuTimes, WaitStrategy};
use clap::ValueEnum;
use nix::sys::resource::UsageWho;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use serde_json::{json, Value};

use crate::compute::{loop_scenario, ComputeResult, SimResult};
use crate::jitter::JitterResult;
use crate::meter::cpu_seconds;
use crate::report;
use crate::role::RoleResult;
use crate::run::{names, Machine, Report, Run};
use crate::stats::Stats;

mod floor;

/// Where the three processes (or ring stages A, B, C) run; the launcher's presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Placement {
    /// All on core 0.
    SameCore,
    /// Plant (A) on core 1, estimator and controller (B, C) on core 0.
    PlantAlone,
    /// Plant and controller (A, C) on core 0, estimator (B) on core 1.
    Spread,
}

impl Placement {
    /// The name `arm-launch --placement` takes.
    pub fn name(self) -> &'static str {
        match self {
            Self::SameCore => "same-core",
            Self::PlantAlone => "plant-alone",
            Self::Spread => "spread",
        }
    }

    /// Cores of [plant/A, estimator/B, controller/C], clamped to the cores there are.
    pub fn cores(self) -> [usize; 3] {
        let c = match self {
            Self::SameCore => [0, 0, 0],
            Self::PlantAlone => [1, 0, 0],
            Self::Spread => [0, 1, 0],
        };
        let n = available_cores();
        c.map(|x| if x < n { x } else { 0 })
    }

    /// Cores of [ping, pong] for the two-process ping-pong.
    pub fn pair(self) -> [usize; 2] {
        let c = self.cores();
        match self {
            Self::SameCore => [c[0], c[0]],
            Self::PlantAlone => [c[0], c[1]],
            Self::Spread => [c[0], c[1]],
        }
    }

    /// From a launcher name.
    pub fn from_name(s: &str) -> Option<Self> {
        Self::value_variants()
            .iter()
            .copied()
            .find(|p| p.name() == s)
    }
}

/// `futex`, `busy`, `yield`, `event` or `spin-block`.
pub fn strategy_name(s: WaitStrategy) -> String {
    s.to_possible_value()
        .map(|v| v.get_name().to_owned())
        .unwrap_or_default()
}

fn available_cores() -> usize {
    core_affinity::get_core_ids().map_or(1, |c| c.len().max(1))
}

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
    #[arg(long, default_value = "armbench", value_parser = arm_service::parse_domain)]
    pub domain: String,
    /// Folder with arm-launch, arm-plant, ... (default: next to this executable).
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// Wait strategies to sweep.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [WaitStrategy::Futex, WaitStrategy::Event, WaitStrategy::Yield, WaitStrategy::Busy, WaitStrategy::SpinBlock])]
    pub strategies: Vec<WaitStrategy>,
    /// Placements to sweep.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [Placement::SameCore, Placement::PlantAlone, Placement::Spread])]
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
}

/// The harness state.
struct Harness {
    args: RunArgs,
    bin_dir: PathBuf,
    me: PathBuf,
    work: PathBuf,
    report: Report,
    idx: usize,
    default: (String, String),
    rt_priority: u8,
    long_cycles: u64,
    failures: usize,
}

/// Runs the benchmark and writes the report.
pub fn run_harness(args: RunArgs) -> Result<()> {
    let t0 = Instant::now();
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
    let (dwait, dplace, rt_priority) = launcher_default(&launch);
    let default = (dwait, dplace);
    let long_cycles = args.long_cycles.unwrap_or(50 * args.cycles);
    let steal0 = read_steal();
    let mut h = Harness {
        report: Report {
            machine: machine(&bin_dir),
            ..Report::default()
        },
        args,
        bin_dir,
        me,
        work,
        idx: 0,
        default,
        rt_priority,
        long_cycles,
        failures: 0,
    };
    h.report
        .launcher_default
        .insert("strategy".into(), h.default.0.clone());
    h.report
        .launcher_default
        .insert("placement".into(), h.default.1.clone());
    h.report
        .launcher_default
        .insert("rt_priority".into(), h.rt_priority.to_string());
    h.report.settings = settings(&h);
    eprintln!(
        "arm-bench: {} / {} cycles (sweep / longest run), launcher default {} + {}, binaries {} ({}), work {}",
        h.args.cycles,
        h.long_cycles,
        h.default.0,
        h.default.1,
        h.bin_dir.display(),
        h.report.machine.build_profile,
        h.work.display()
    );
    let load1: f64 = h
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
    h.plan()?;
    h.report.machine.load_avg_end = read_loadavg();
    h.report.machine.host_steal_pct = steal_pct(steal0, read_steal());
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

fn settings(h: &Harness) -> serde_json::Map<String, Value> {
    let a = &h.args;
    let v = json!({
        "cycles": a.cycles,
        "long_cycles": h.long_cycles,
        "default_factor": a.default_factor,
        "compute_cycles": a.compute_cycles.unwrap_or(10 * a.cycles),
        "strategies": a.strategies.iter().map(|s| strategy_name(*s)).collect::<Vec<_>>(),
        "placements": a.placements.iter().map(|p| p.name()).collect::<Vec<_>>(),
        "rates_hz": a.rates,
        "links": a.links,
        "spin_us": a.spin_us,
        "domain": a.domain,
        "wake_floor": if a.no_floor { json!(null) } else { json!({
            "variants": crate::floor::Variant::ALL.iter().map(|v| v.name()).collect::<Vec<_>>(),
            "rate_hz": floor::RATE_HZ,
            "cycles": a.cycles,
            "unpaced": "same cycles, at most 3 s, ordinary scheduling",
            "placement": "all three processes on core 0",
            "rt_priority": "paced: SCHED_FIFO A base+2, C base+1, B base (base = the launcher's --rt-priority)",
            "syscalls": "strace -f -c, unpaced, (calls(3000) − calls(1000)) / (3 × 2000)",
        }) },
        "only_floor": a.only_floor,
        "scenario": "paper_two_link for n = 2, bench::compute::scenario(n) otherwise; NDO on; [safety] command_timeout_periods raised to 1 s of periods so a host stall does not latch the safe state for the rest of a long run",
        "loop_latency": "sensor sample k published by the plant → torque command k received by the plant (held for the next period)",
        "deadline_miss": "realtime: the command answering sample k had not arrived by tick k+1 (plant holds the last command)",
    });
    match v {
        Value::Object(m) => m,
        _ => serde_json::Map::new(),
    }
}

impl Harness {
    fn rate0(&self) -> f64 {
        self.args.rates[0]
    }

    fn max_rate(&self) -> f64 {
        self.args.rates.iter().copied().fold(f64::MIN, f64::max)
    }

    /// The SCHED_FIFO base priority the launcher gives a realtime run of `s` (none for busy
    /// and yield: spinning FIFO threads starve their core-mates, so the launcher ignores
    /// `--rt-priority` for them).
    fn rt_for(&self, s: WaitStrategy) -> u8 {
        if matches!(s, WaitStrategy::Busy | WaitStrategy::Yield) {
            0
        } else {
            self.rt_priority
        }
    }

    fn is_default(&self, s: WaitStrategy, p: Placement) -> bool {
        strategy_name(s) == self.default.0 && p.name() == self.default.1
    }

    fn default_config(&self) -> Option<(WaitStrategy, Placement)> {
        let s = WaitStrategy::value_variants()
            .iter()
            .copied()
            .find(|s| strategy_name(*s) == self.default.0)?;
        Some((s, Placement::from_name(&self.default.1)?))
    }

    fn plan(&mut self) -> Result<()> {
        let n_cycles = self.args.cycles;
        let rate0 = self.rate0();
        if self.args.only_floor {
            // The wake path alone, like for like in one run: the host's jitter; the default
            // loop and the UDS ring on core 0 at 1 kHz, both --default-factor × --cycles; the
            // low-latency loop and the UDS ring in its placement; then the floor.
            self.jitter((n_cycles as f64 / 1000.0).max(0.5))?;
            let (s, _) = self
                .default_config()
                .unwrap_or((WaitStrategy::Futex, Placement::SameCore));
            let long = self.args.default_factor.max(1) * n_cycles;
            self.closed_loop(s, Placement::SameCore, floor::RATE_HZ, 2, long, false)?;
            self.uds(Placement::SameCore, floor::RATE_HZ, long)?;
            self.closed_loop(
                WaitStrategy::Yield,
                Placement::Spread,
                floor::RATE_HZ,
                2,
                n_cycles,
                false,
            )?;
            self.uds(Placement::Spread, floor::RATE_HZ, n_cycles)?;
            return self.wake_floor();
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
        // 3. strategy × placement at the first rate.
        let fac = self.args.default_factor.max(1);
        for p in self.args.placements.clone() {
            for s in self.args.strategies.clone() {
                let c = if self.is_default(s, p) {
                    fac * n_cycles
                } else {
                    n_cycles
                };
                self.closed_loop(s, p, rate0, 2, c, false)?;
                self.ring(s, p, rate0, c)?;
            }
        }
        // 4. the default at the other rates.
        let max_rate = self.max_rate();
        let default = self.default_config();
        if let Some((s, p)) = default {
            for r in self.args.rates.clone().into_iter().skip(1) {
                let c = if r == max_rate {
                    self.long_cycles
                } else {
                    fac * n_cycles
                };
                self.closed_loop(s, p, r, 2, c, false)?;
                self.ring(s, p, r, n_cycles)?;
            }
        }
        // 5. the low-latency option (lowest median of step 3) at the other rates.
        if let Some((s, p)) = self.fastest(rate0) {
            if Some((s, p)) != default {
                for r in self.args.rates.clone().into_iter().skip(1) {
                    self.closed_loop(s, p, r, 2, n_cycles, false)?;
                    self.ring(s, p, r, n_cycles)?;
                }
            }
        }
        // 6. UDS ring and ping-pong.
        for p in self.args.placements.clone() {
            self.uds(p, rate0, n_cycles)?;
        }
        let pairs: Vec<Placement> = self
            .args
            .placements
            .iter()
            .copied()
            .filter(|p| matches!(p, Placement::SameCore | Placement::Spread))
            .collect();
        for p in pairs.clone() {
            for s in self.args.strategies.clone() {
                self.pingpong(s, p, n_cycles)?;
            }
        }
        // 7. scaling.
        if let Some((s, p)) = default {
            for n in self.args.links.clone() {
                if n != 2 {
                    self.closed_loop(s, p, rate0, n, n_cycles, false)?;
                }
            }
        }
        // 8. lockstep and the in-process simulator.
        let lockstep_cycles = n_cycles.max(1000);
        for p in pairs {
            for s in self.args.strategies.clone() {
                if s == WaitStrategy::Busy {
                    eprintln!("arm-bench: lockstep busy + {} skipped: three spinning processes on two cores put two spinners on one core, which wait a scheduler slice per hand-off (~100 cycles/s)", p.name());
                    continue;
                }
                self.closed_loop(s, p, rate0, 2, lockstep_cycles, true)?;
            }
        }
        self.sim(lockstep_cycles)?;
        // 9. the wake-path floor.
        if !self.args.no_floor {
            self.wake_floor()?;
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
        let s = WaitStrategy::value_variants()
            .iter()
            .copied()
            .find(|s| strategy_name(*s) == best.strategy)?;
        Some((s, Placement::from_name(&best.placement)?))
    }

    fn next_dir(&mut self, kind: &str) -> Result<PathBuf> {
        self.idx += 1;
        let d = self.work.join(format!("{:03}-{kind}", self.idx));
        std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
        Ok(d)
    }

    fn push(&mut self, run: Run, dir: &Path, ok: bool) -> Result<()> {
        eprintln!("[{:>3}] {}", self.idx, report::one_line(&run));
        if ok && !self.args.keep_work {
            let _ = std::fs::remove_dir_all(dir);
        } else {
            if !ok {
                self.failures += 1;
                eprintln!("      (logs kept in {})", dir.display());
            }
            remove_csvs(dir);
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
            let _ = std::fs::remove_file(tmp_path(out));
        } else {
            std::fs::write(tmp_path(out), text)?;
        }
        Ok(())
    }

    fn spawn_self(&self, args: &[String], log: &Path) -> Result<Child> {
        spawn(&self.me, args, log)
    }

    /// The real stack through arm-launch.
    fn closed_loop(
        &mut self,
        s: WaitStrategy,
        p: Placement,
        rate: f64,
        n: usize,
        cycles: u64,
        lockstep: bool,
    ) -> Result<()> {
        let dir = self.next_dir(if lockstep { "lockstep" } else { "loop" })?;
        let mut sc = loop_scenario(n);
        sc.timing.rate_hz = rate;
        sc.timing.duration_s = cycles as f64 / rate;
        sc.safety.command_timeout_periods = (rate as u32).max(2);
        let cfg = dir.join("scenario.toml");
        std::fs::write(
            &cfg,
            toml::to_string(&sc).context("serialising the scenario")?,
        )?;
        let sname = strategy_name(s);
        let mode = if lockstep { "lockstep" } else { "realtime" };
        let args: Vec<String> = [
            "--config",
            &cfg.display().to_string(),
            "--out",
            &dir.join("out").display().to_string(),
            "--ndo",
            "on",
            "--no-plots",
            "--cycles",
            &cycles.to_string(),
            "--mode",
            mode,
            "--wait",
            &sname,
            "--spin-us",
            &self.args.spin_us.to_string(),
            "--placement",
            p.name(),
            "--domain",
            &self.args.domain,
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let expected_s = if lockstep {
            cycles as f64 / 2000.0
        } else {
            cycles as f64 / rate
        };
        let timeout = Duration::from_secs_f64(2.0 * expected_s + 60.0);
        let steal0 = read_steal();
        let cpu0 = cpu_seconds(UsageWho::RUSAGE_CHILDREN);
        let t = Instant::now();
        let child = spawn(
            &self.bin_dir.join("arm-launch"),
            &args,
            &dir.join("launch.log"),
        )?;
        let (timed_out, status) = wait_all(vec![child], timeout)?;
        let wall = t.elapsed().as_secs_f64();
        let cpu_children = cpu_seconds(UsageWho::RUSAGE_CHILDREN) - cpu0;
        let name = if lockstep {
            names::LOCKSTEP
        } else {
            names::LOOP
        };
        let mut run = Run::new(name, &sname, p.name(), mode);
        run.rate_hz = Some(rate);
        run.n_links = Some(n);
        run.default = if lockstep {
            s == arm_service::RunMode::Lockstep.default_wait() && p.name() == self.default.1
        } else {
            self.is_default(s, p)
        };
        run.wall_s = wall;
        run.timed_out = timed_out;
        run.host_steal_pct = steal_pct(steal0, read_steal());
        if s == WaitStrategy::SpinBlock {
            run.extra.insert("spin_us".into(), json!(self.args.spin_us));
        }
        run.extra.insert("cycles_requested".into(), json!(cycles));
        run.extra.insert(
            "rt_priority".into(),
            json!(if lockstep { 0 } else { self.rt_for(s) }),
        );
        let summary = dir.join("out").join("ndo_on").join("summary.json");
        let ok = match std::fs::read_to_string(&summary)
            .ok()
            .and_then(|t| serde_json::from_str::<Value>(&t).ok())
        {
            Some(v) => {
                fill_from_summary(&mut run, &v, lockstep, wall, cpu_children);
                // summary.json counts the cycles logged to plant.csv; the plant's own count
                // includes rows its CSV writer had to drop.
                let plant = dir.join("out").join("ndo_on").join("plant_summary.json");
                if let Some(c) = std::fs::read_to_string(plant)
                    .ok()
                    .and_then(|t| serde_json::from_str::<Value>(&t).ok())
                    .and_then(|p| p["cycles"].as_u64())
                    .filter(|&c| c > run.cycles)
                {
                    run.extra.insert("cycles_logged".into(), json!(run.cycles));
                    run.cycles = c;
                    if let (Some(m), false) = (run.deadline_misses, lockstep) {
                        run.deadline_miss_ratio = Some(m as f64 / c as f64);
                        run.deadline_miss_ratio_excl_host = run
                            .deadline_misses_host
                            .map(|h| m.saturating_sub(h) as f64 / c as f64);
                    }
                }
                if !lockstep {
                    let timing = dir.join("out").join("ndo_on").join("timing.csv");
                    if let Some(late) = answers_after_period(&timing, 1e9 / rate) {
                        run.answers_after_deadline = Some(late);
                        run.extra.insert(
                            "answers_after_deadline_source".into(),
                            json!("timing.csv rows with loop_ns > one period (logged rows only)"),
                        );
                        if run.cycles > 0 {
                            run.deadline_miss_ratio_strict = run
                                .deadline_misses
                                .map(|m| (m + late) as f64 / run.cycles as f64);
                        }
                    }
                }
                status.iter().all(ExitStatus::success) && !timed_out
            }
            None => {
                run.warnings.push(format!(
                    "arm-launch wrote no summary ({}): {}",
                    status_text(&status),
                    log_tail(&dir.join("launch.log"), 8)
                ));
                false
            }
        };
        if !status.iter().all(ExitStatus::success) {
            run.warnings
                .push(format!("arm-launch exited with {}", status_text(&status)));
        }
        self.push(run, &dir, ok)
    }

    /// Arguments of one `ring-stage` role (`a`, `b`, `c` or `pong`) writing its result into
    /// `dir`; the head's rate and cycles are added by the caller.
    fn ring_stage_args(
        &self,
        s: WaitStrategy,
        role: &str,
        cpu: usize,
        rt: u8,
        dir: &Path,
    ) -> Vec<String> {
        [
            "ring-stage",
            "--rt-priority",
            &rt.to_string(),
            "--role",
            role,
            "--domain",
            &self.args.domain,
            "--cpu",
            &cpu.to_string(),
            "--wait",
            &strategy_name(s),
            "--spin-us",
            &self.args.spin_us.to_string(),
            "--result",
            &dir.join(format!("{role}.json")).display().to_string(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    }

    /// Arguments of one `uds-stage` role (`a`, `b` or `c`) with its sockets and result in
    /// `dir`.
    fn uds_stage_args(role: &str, cpu: usize, rt: u8, dir: &Path) -> Vec<String> {
        [
            "uds-stage",
            "--rt-priority",
            &rt.to_string(),
            "--role",
            role,
            "--dir",
            &dir.display().to_string(),
            "--cpu",
            &cpu.to_string(),
            "--result",
            &dir.join(format!("{role}.json")).display().to_string(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    }

    /// The bare iceoryx2 ring of the same configuration.
    fn ring(&mut self, s: WaitStrategy, p: Placement, rate: f64, cycles: u64) -> Result<()> {
        let dir = self.next_dir("ring")?;
        let cores = p.cores();
        let sname = strategy_name(s);
        let rt = |role: &str| stage_rt(self.rt_for(s), role);
        let b = self.spawn_self(
            &self.ring_stage_args(s, "b", cores[1], rt("b"), &dir),
            &dir.join("b.log"),
        )?;
        let c = self.spawn_self(
            &self.ring_stage_args(s, "c", cores[2], rt("c"), &dir),
            &dir.join("c.log"),
        )?;
        let mut a_args = self.ring_stage_args(s, "a", cores[0], rt("a"), &dir);
        a_args.extend([
            "--rate-hz".into(),
            rate.to_string(),
            "--cycles".into(),
            cycles.to_string(),
        ]);
        let a = self.spawn_self(&a_args, &dir.join("a.log"))?;
        let timeout = Duration::from_secs_f64(2.0 * cycles as f64 / rate + 60.0);
        let mut run = Run::new(names::ICEORYX2_RING, &sname, p.name(), "realtime");
        run.rate_hz = Some(rate);
        run.extra
            .insert("rt_priority".into(), stage_rt_json(self.rt_for(s)));
        if s == WaitStrategy::SpinBlock {
            run.extra.insert("spin_us".into(), json!(self.args.spin_us));
        }
        let ok = self.collect_roles(&mut run, &dir, vec![a, b, c], &["a", "b", "c"], timeout)?;
        self.push(run, &dir, ok)
    }

    /// The bare iceoryx2 ping-pong, back to back.
    fn pingpong(&mut self, s: WaitStrategy, p: Placement, cycles: u64) -> Result<()> {
        let dir = self.next_dir("pingpong")?;
        let [ping_cpu, pong_cpu] = p.pair();
        let sname = strategy_name(s);
        let max_s = 10.0f64.min(cycles as f64 / 1000.0).max(1.0);
        let base = |role: &str, cpu: usize| self.ring_stage_args(s, role, cpu, 0, &dir);
        let pong = self.spawn_self(&base("pong", pong_cpu), &dir.join("pong.log"))?;
        let mut a_args = base("a", ping_cpu);
        a_args.extend([
            "--pingpong".into(),
            "--rate-hz".into(),
            "0".into(),
            "--cycles".into(),
            cycles.to_string(),
            "--max-s".into(),
            max_s.to_string(),
        ]);
        let a = self.spawn_self(&a_args, &dir.join("a.log"))?;
        let placement = if ping_cpu == pong_cpu {
            "same-core"
        } else {
            "spread"
        };
        let mut run = Run::new(names::ICEORYX2_PINGPONG, &sname, placement, "unpaced");
        run.extra
            .insert("cores".into(), json!({"ping": ping_cpu, "pong": pong_cpu}));
        run.extra.insert("time_limit_s".into(), json!(max_s));
        run.extra.insert(
            "rt_priority".into(),
            json!("0: unpaced, like lockstep (a saturated SCHED_FIFO pair would starve its cores)"),
        );
        let timeout = Duration::from_secs_f64(max_s + 60.0);
        let ok = self.collect_roles(&mut run, &dir, vec![a, pong], &["a", "pong"], timeout)?;
        run.deadline_miss_ratio = None;
        run.deadline_misses = None;
        self.push(run, &dir, ok)
    }

    /// The UDS ring (blocking reads).
    fn uds(&mut self, p: Placement, rate: f64, cycles: u64) -> Result<()> {
        let dir = self.next_dir("uds")?;
        let cores = p.cores();
        let rt = |role: &str| stage_rt(self.rt_priority, role);
        let base = |role: &str, cpu: usize| Self::uds_stage_args(role, cpu, rt(role), &dir);
        let c = self.spawn_self(&base("c", cores[2]), &dir.join("c.log"))?;
        let b = self.spawn_self(&base("b", cores[1]), &dir.join("b.log"))?;
        let mut a_args = base("a", cores[0]);
        a_args.extend([
            "--rate-hz".into(),
            rate.to_string(),
            "--cycles".into(),
            cycles.to_string(),
        ]);
        let a = self.spawn_self(&a_args, &dir.join("a.log"))?;
        let mut run = Run::new(names::UDS_RING, "blocking", p.name(), "realtime");
        run.rate_hz = Some(rate);
        run.extra
            .insert("rt_priority".into(), stage_rt_json(self.rt_priority));
        let timeout = Duration::from_secs_f64(2.0 * cycles as f64 / rate + 60.0);
        let ok = self.collect_roles(&mut run, &dir, vec![a, b, c], &["a", "b", "c"], timeout)?;
        self.push(run, &dir, ok)
    }

    /// Waits for role processes and folds their results into `run`.
    fn collect_roles(
        &self,
        run: &mut Run,
        dir: &Path,
        children: Vec<Child>,
        roles: &[&str],
        timeout: Duration,
    ) -> Result<bool> {
        self.collect_roles_with(run, dir, children, roles, WaitLimits::new(timeout))
    }

    /// [`collect_roles`](Self::collect_roles) with other limits.
    fn collect_roles_with(
        &self,
        run: &mut Run,
        dir: &Path,
        children: Vec<Child>,
        roles: &[&str],
        limits: WaitLimits,
    ) -> Result<bool> {
        let steal0 = read_steal();
        let t = Instant::now();
        let (timed_out, status) = wait_children(children, limits)?;
        run.wall_s = t.elapsed().as_secs_f64();
        run.timed_out = timed_out;
        run.host_steal_pct = steal_pct(steal0, read_steal());
        let mut ok = !timed_out;
        let mut cpu = 0.0;
        for (role, st) in roles.iter().zip(&status) {
            let path = dir.join(format!("{role}.json"));
            let res: Option<RoleResult> = std::fs::read_to_string(&path)
                .ok()
                .and_then(|t| serde_json::from_str(&t).ok());
            let Some(r) = res else {
                ok = false;
                run.warnings.push(format!(
                    "role {role} ({st}) wrote no result: {}",
                    log_tail(&dir.join(format!("{role}.log")), 6)
                ));
                continue;
            };
            if !st.success() {
                ok = false;
                run.warnings.push(format!("role {role} exited with {st}"));
            }
            cpu += r.cost.cpu_pct;
            run.cpu_pct_by_process
                .insert((*role).to_owned(), r.cost.cpu_pct);
            run.allocs_per_cycle.insert(
                (*role).to_owned(),
                r.cost.alloc_counting.then_some(r.cost.allocs_per_cycle),
            );
            if let Some(l) = &r.loop_ns {
                run.set_stats(l);
                run.cycles = r.cycles;
                run.hops = r.hops.clone();
                run.deadline_misses = Some(r.deadline_misses);
                run.deadline_miss_ratio =
                    (r.cycles > 0).then(|| r.deadline_misses as f64 / r.cycles as f64);
                run.extra.insert("overruns".into(), json!(r.overruns));
                run.extra.insert("late_answers".into(), json!(r.late));
                if run.rate_hz.is_some() {
                    run.answers_after_deadline = Some(r.after_deadline);
                    run.deadline_miss_ratio_strict = (r.cycles > 0)
                        .then(|| (r.deadline_misses + r.after_deadline) as f64 / r.cycles as f64);
                }
                run.extra.insert("stop_reason".into(), json!(r.stop_reason));
                if r.corrupt > 0 {
                    ok = false;
                    run.extra.insert("corrupt_answers".into(), json!(r.corrupt));
                    run.warnings.push(format!(
                        "{} answers did not come back as they were sent",
                        r.corrupt
                    ));
                }
            }
        }
        run.cpu_pct = Some(cpu);
        run.cpu_source = Some("getrusage(RUSAGE_SELF) of each process over its loop".into());
        Ok(ok)
    }

    fn jitter(&mut self, seconds: f64) -> Result<()> {
        let dir = self.next_dir("jitter")?;
        let result = dir.join("jitter.json");
        let args: Vec<String> = vec![
            "jitter".into(),
            "--seconds".into(),
            seconds.to_string(),
            "--result".into(),
            result.display().to_string(),
        ];
        let child = self.spawn_self(&args, &dir.join("jitter.log"))?;
        let steal0 = read_steal();
        let t = Instant::now();
        let (timed_out, status) = wait_all(vec![child], Duration::from_secs_f64(seconds + 60.0))?;
        let wall = t.elapsed().as_secs_f64();
        let steal = steal_pct(steal0, read_steal());
        let res: Option<JitterResult> = std::fs::read_to_string(&result)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
        let Some(j) = res else {
            let mut run = Run::new(names::HOST_JITTER, "none", "all-cores", "meter");
            run.warnings.push(format!(
                "jitter meter failed ({}): {}",
                status_text(&status),
                log_tail(&dir.join("jitter.log"), 6)
            ));
            return self.push(run, &dir, false);
        };
        let cores: Vec<String> = j.per_core.iter().map(|c| c.cpu.to_string()).collect();
        let placement = format!("cores {}", cores.join(","));
        let rates = self.args.rates.clone();
        for (i, rate) in rates.iter().enumerate() {
            let period_ns = (1e9 / rate) as u64;
            let over = |h: &JitterResultRef| -> u64 { h.count_over(period_ns) };
            let mut run = Run::new(names::HOST_JITTER, "none", &placement, "meter");
            run.rate_hz = Some(*rate);
            run.set_stats(&j.all);
            run.cycles = j.all.count;
            run.wall_s = wall;
            run.timed_out = timed_out;
            run.host_steal_pct = steal;
            let periods = j.core_seconds * rate;
            let gaps_over_period = over(&JitterResultRef(&j));
            run.deadline_misses = Some(gaps_over_period);
            run.deadline_miss_ratio = (periods > 0.0).then(|| gaps_over_period as f64 / periods);
            run.cpu_pct = Some(j.cost.cpu_pct);
            run.cpu_source = Some("getrusage(RUSAGE_SELF) of the meter".into());
            run.extra.insert(
                "definition".into(),
                json!("percentiles: gaps > 1 µs between consecutive clock reads of a thread pinned to each core; deadline_miss_ratio: gaps ≥ one period per period spun (a gap that long delays a tick whatever the loop does)"),
            );
            run.extra.insert("seconds_per_core".into(), json!(seconds));
            run.extra
                .insert("gaps_over_period".into(), json!(gaps_over_period));
            run.extra.insert(
                "gaps_over_100us".into(),
                json!(JitterResultRef(&j).count_over(100_000)),
            );
            run.extra.insert(
                "stolen_pct".into(),
                json!(j
                    .per_core
                    .iter()
                    .map(|c| (c.cpu.to_string(), c.stolen_pct))
                    .collect::<std::collections::BTreeMap<_, _>>()),
            );
            if i == 0 {
                run.extra.insert("per_core".into(), json!(j.per_core));
            }
            eprintln!("[{:>3}] {}", self.idx, report::one_line(&run));
            self.report.runs.push(run);
        }
        let ok = !timed_out && status.iter().all(ExitStatus::success);
        if ok && !self.args.keep_work {
            let _ = std::fs::remove_dir_all(&dir);
        }
        self.write(false)
    }

    fn alloc_probe(&mut self) -> Result<()> {
        let dir = self.next_dir("probe")?;
        let result = dir.join("probe.json");
        let args: Vec<String> = vec![
            "alloc-probe".into(),
            "--domain".into(),
            self.args.domain.clone(),
            "--result".into(),
            result.display().to_string(),
        ];
        let child = self.spawn_self(&args, &dir.join("probe.log"))?;
        let (_, status) = wait_all(vec![child], Duration::from_secs(120))?;
        self.report.alloc_probe = std::fs::read_to_string(&result)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
        match &self.report.alloc_probe {
            Some(p) => eprintln!(
                "[{:>3}] alloc-probe: {} operations; timed_wait(100 µs) really took {}",
                self.idx,
                p.allocs_per_call.len(),
                p.timed_wait_actual
                    .get("100")
                    .map_or("?".into(), |t| format!("{:.0} µs", t.mean_us))
            ),
            None => {
                self.failures += 1;
                eprintln!(
                    "[{:>3}] alloc-probe failed ({}): {}",
                    self.idx,
                    status_text(&status),
                    log_tail(&dir.join("probe.log"), 4)
                );
                return Ok(());
            }
        }
        if !self.args.keep_work {
            let _ = std::fs::remove_dir_all(&dir);
        }
        Ok(())
    }

    fn in_process(&mut self, n: usize, cycles: u64) -> Result<()> {
        let dir = self.next_dir("compute")?;
        let result = dir.join("compute.json");
        let args: Vec<String> = vec![
            "in-process".into(),
            "--n".into(),
            n.to_string(),
            "--cycles".into(),
            cycles.to_string(),
            "--cpu".into(),
            "0".into(),
            "--result".into(),
            result.display().to_string(),
        ];
        let child = self.spawn_self(&args, &dir.join("compute.log"))?;
        let t = Instant::now();
        let (timed_out, status) = wait_all(vec![child], Duration::from_secs(600))?;
        let mut run = Run::new(names::IN_PROCESS, "none", "core 0", "compute");
        run.n_links = Some(n);
        run.wall_s = t.elapsed().as_secs_f64();
        run.timed_out = timed_out;
        let res: Option<ComputeResult> = std::fs::read_to_string(&result)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
        let ok = match res {
            Some(r) => {
                run.set_stats(&r.stats);
                run.cycles = r.stats.count;
                run.cpu_pct = Some(r.cost.cpu_pct);
                run.cpu_source = Some("getrusage(RUSAGE_SELF)".into());
                run.allocs_per_cycle.insert(
                    "in_process".into(),
                    r.cost.alloc_counting.then_some(r.cost.allocs_per_cycle),
                );
                run.compute.insert("estimator+controller".into(), r.stats);
                run.extra.insert("mean_ns".into(), json!(r.mean_ns));
                run.extra.insert("invalid".into(), json!(r.invalid));
                run.extra.insert(
                    "definition".into(),
                    json!("estimator step + controller step of arm_control::stack, timed per cycle; plant stepped, not timed"),
                );
                status.iter().all(ExitStatus::success)
            }
            None => {
                run.warnings.push(format!(
                    "in-process measurement failed: {}",
                    log_tail(&dir.join("compute.log"), 6)
                ));
                false
            }
        };
        self.push(run, &dir, ok)
    }

    fn sim(&mut self, cycles: u64) -> Result<()> {
        let dir = self.next_dir("sim")?;
        let result = dir.join("sim.json");
        let args: Vec<String> = vec![
            "sim".into(),
            "--cycles".into(),
            cycles.to_string(),
            "--cpu".into(),
            "0".into(),
            "--result".into(),
            result.display().to_string(),
        ];
        let child = self.spawn_self(&args, &dir.join("sim.log"))?;
        let t = Instant::now();
        let (timed_out, status) = wait_all(vec![child], Duration::from_secs(600))?;
        let mut run = Run::new(names::IN_PROCESS_SIM, "none", "core 0", "in-process");
        run.n_links = Some(2);
        run.wall_s = t.elapsed().as_secs_f64();
        run.timed_out = timed_out;
        let res: Option<SimResult> = std::fs::read_to_string(&result)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
        let ok = match res {
            Some(r) => {
                run.cycles = r.cycles;
                run.cycles_per_s = Some(r.cycles_per_s);
                run.cpu_pct = Some(r.cost.cpu_pct);
                run.cpu_source = Some("getrusage(RUSAGE_SELF)".into());
                run.extra.insert("repeats".into(), json!(r.repeats));
                run.extra.insert(
                    "definition".into(),
                    json!("arm_control::sim::simulate_with on the paper scenario (records every cycle)"),
                );
                status.iter().all(ExitStatus::success)
            }
            None => {
                run.warnings.push(format!(
                    "simulator run failed: {}",
                    log_tail(&dir.join("sim.log"), 6)
                ));
                false
            }
        };
        self.push(run, &dir, ok)
    }
}

/// Borrowed jitter result with a threshold query.
struct JitterResultRef<'a>(&'a JitterResult);

impl JitterResultRef<'_> {
    /// Gaps above `t` ns (the meter counts the thresholds it was built with; for others the
    /// next lower known threshold is used, which can only overcount).
    fn count_over(&self, t: u64) -> u64 {
        self.0
            .gaps_over_ns
            .iter()
            .filter(|(k, _)| **k <= t)
            .max_by_key(|(k, _)| **k)
            .map_or(0, |(_, v)| *v)
    }
}

/// Fills a closed-loop entry from the launcher's `summary.json`, tolerating absent fields.
fn fill_from_summary(run: &mut Run, v: &Value, lockstep: bool, wall: f64, cpu_children: f64) {
    let cycles = v["cycles"].as_u64().unwrap_or(0);
    run.cycles = cycles;
    let lat = &v["latency_ns"];
    if let Some(s) = Stats::from_json(&lat["loop"]) {
        run.set_stats(&s);
    }
    for k in [
        "plant_to_estimator",
        "estimator_to_controller",
        "controller_to_plant",
    ] {
        if let Some(s) = Stats::from_json(&lat[k]) {
            run.hops.insert(k.to_owned(), s);
        }
    }
    for (k, name) in [
        ("estimator_compute", "estimator"),
        ("controller_compute", "controller"),
    ] {
        if let Some(s) = Stats::from_json(&lat[k]) {
            run.compute.insert(name.to_owned(), s);
        }
    }
    let misses = v["deadline_misses"].as_u64();
    let host = v["deadline_misses_host"].as_u64();
    if !lockstep {
        run.deadline_misses = misses;
        run.deadline_misses_host = host;
        if cycles > 0 {
            run.deadline_miss_ratio = misses.map(|m| m as f64 / cycles as f64);
            run.deadline_miss_ratio_excl_host = misses
                .zip(host)
                .map(|(m, h)| m.saturating_sub(h) as f64 / cycles as f64);
        }
    }
    if let Some(s) =
        Stats::from_json(&v["tick_late_ns"]).or_else(|| Stats::from_json(&lat["tick_late"]))
    {
        run.extra.insert("tick_late_ns".into(), json!(s));
    } else {
        run.extra.insert("tick_late_ns".into(), Value::Null);
    }
    run.extra
        .insert("lost_samples".into(), v["lost_samples"].clone());
    let procs = &v["processes"];
    let mut all_cpu = Some(0.0);
    for p in ["plant", "estimator", "controller"] {
        let pv = &procs[p];
        match pv["cpu_pct"].as_f64() {
            Some(c) => {
                run.cpu_pct_by_process.insert(p.to_owned(), c);
                all_cpu = all_cpu.map(|a| a + c);
            }
            None => all_cpu = None,
        }
        let counting = pv["alloc_counting"].as_bool().unwrap_or(false);
        run.allocs_per_cycle.insert(
            p.to_owned(),
            if counting {
                pv["allocs_per_cycle"].as_f64()
            } else {
                None
            },
        );
        if let Some(a) = pv["allocs_in_loop"].as_u64() {
            run.extra.insert(format!("allocs_in_loop_{p}"), json!(a));
        }
    }
    match all_cpu {
        Some(c) => {
            run.cpu_pct = Some(c);
            run.cpu_source = Some("summary.json processes.*.cpu_pct (loop only), summed".into());
        }
        None => {
            if wall > 0.0 {
                run.cpu_pct = Some(100.0 * cpu_children / wall);
            }
            run.cpu_source = Some(
                "fallback: getrusage(RUSAGE_CHILDREN) of arm-launch and the services over the whole launch (start-up, design and log merge included); summary.json has no processes.*.cpu_pct"
                    .into(),
            );
        }
    }
    if lockstep && cycles > 0 {
        match procs["plant"]["wall_s"].as_f64().filter(|w| *w > 0.0) {
            Some(w) => {
                run.cycles_per_s = Some(cycles as f64 / w);
                run.extra.insert(
                    "cycles_per_s_source".into(),
                    json!("processes.plant.wall_s"),
                );
            }
            None => {
                run.cycles_per_s = Some(cycles as f64 / wall);
                run.extra.insert(
                    "cycles_per_s_source".into(),
                    json!("whole arm-launch wall time (start-up and log merge included): a lower bound"),
                );
            }
        }
    }
    if let Some(ss) = v.get("safe_stop").filter(|s| !s.is_null()) {
        run.warnings.push(format!("safe stop: {ss}"));
    }
    if let Some(w) = v["warnings"].as_array() {
        for w in w.iter().take(5) {
            if let Some(s) = w.as_str() {
                run.warnings.push(s.chars().take(300).collect());
            }
        }
    }
}

/// Cycles of `timing.csv` whose loop latency exceeds one period (the answer came after its
/// deadline but was taken). `None` if the file or its columns are missing.
fn answers_after_period(timing: &Path, period_ns: f64) -> Option<u64> {
    use std::io::BufRead;
    let f = std::fs::File::open(timing).ok()?;
    let mut lines = std::io::BufReader::new(f).lines();
    let header = lines.next()?.ok()?;
    let col = header.split(',').position(|h| h.trim() == "loop_ns")?;
    let mut late = 0u64;
    for line in lines.map_while(Result::ok) {
        if let Some(v) = line
            .split(',')
            .nth(col)
            .and_then(|x| x.trim().parse::<f64>().ok())
        {
            if v > period_ns {
                late += 1;
            }
        }
    }
    Some(late)
}

/// The SCHED_FIFO priority of ring/UDS stage `role` on base priority `base`, stepped like the
/// launcher's: A (plant's seat) base + 2, C (controller's) base + 1, B (estimator's) base;
/// 0 (ordinary scheduling) for all when `base` is 0.
fn stage_rt(base: u8, role: &str) -> u8 {
    if base == 0 {
        return 0;
    }
    let step = match role {
        "a" => 2,
        "c" => 1,
        _ => 0,
    };
    base.saturating_add(step).min(99)
}

/// The `rt_priority` of a ring entry: the base and each stage's.
fn stage_rt_json(base: u8) -> Value {
    json!({
        "base": base,
        "a": stage_rt(base, "a"),
        "b": stage_rt(base, "b"),
        "c": stage_rt(base, "c"),
    })
}

fn spawn(exe: &Path, args: &[String], log: &Path) -> Result<Child> {
    let f = std::fs::File::create(log).with_context(|| format!("creating {}", log.display()))?;
    Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(f.try_clone()?)
        .stderr(f)
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))
}

/// How [`wait_children`] gives up on children.
#[derive(Debug, Clone, Copy)]
struct WaitLimits {
    /// SIGINT to all after this long.
    timeout: Duration,
    /// SIGINT to the rest this long after the first child (a ring's head) ended.
    after_head: Option<Duration>,
    /// SIGKILL (to the children and their children) this long after the SIGINT.
    kill_after: Duration,
}

impl WaitLimits {
    fn new(timeout: Duration) -> Self {
        Self {
            timeout,
            after_head: None,
            kill_after: Duration::from_secs(30),
        }
    }
}

/// Waits for all `children`; after `timeout` sends SIGINT, 30 s later SIGKILL. A child that
/// fails makes the others get SIGINT too. Returns whether the timeout hit, and the statuses.
fn wait_all(children: Vec<Child>, timeout: Duration) -> Result<(bool, Vec<ExitStatus>)> {
    wait_children(children, WaitLimits::new(timeout))
}

/// [`wait_all`] with other limits. Whether the head-grace or the timeout hit counts as
/// timed out.
fn wait_children(mut children: Vec<Child>, limits: WaitLimits) -> Result<(bool, Vec<ExitStatus>)> {
    let t0 = Instant::now();
    let mut status: Vec<Option<ExitStatus>> = vec![None; children.len()];
    let mut signalled: Option<Instant> = None;
    let mut head_done: Option<Instant> = None;
    let mut timed_out = false;
    let mut killed = false;
    loop {
        for (i, c) in children.iter_mut().enumerate() {
            if status[i].is_none() {
                status[i] = c.try_wait()?;
            }
        }
        if status.iter().all(Option::is_some) {
            break;
        }
        if head_done.is_none() && status.first().is_some_and(Option::is_some) {
            head_done = Some(Instant::now());
        }
        let failed = status.iter().flatten().any(|s| !s.success());
        let head_late = limits
            .after_head
            .zip(head_done)
            .is_some_and(|(g, d)| d.elapsed() > g);
        if signalled.is_none() && (failed || head_late || t0.elapsed() > limits.timeout) {
            timed_out = !failed;
            for (i, c) in children.iter().enumerate() {
                if status[i].is_none() {
                    let _ = kill(Pid::from_raw(c.id() as i32), Signal::SIGINT);
                }
            }
            signalled = Some(Instant::now());
        }
        if !killed && signalled.is_some_and(|s| s.elapsed() > limits.kill_after) {
            for (i, c) in children.iter_mut().enumerate() {
                if status[i].is_none() {
                    // A wrapper (strace) would leave its tracee running: kill that first.
                    for d in descendants(c.id()) {
                        let _ = kill(Pid::from_raw(d as i32), Signal::SIGKILL);
                    }
                    let _ = c.kill();
                }
            }
            killed = true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok((timed_out, status.into_iter().flatten().collect()))
}

/// The processes `pid` started that still run (and theirs), from
/// `/proc/<pid>/task/*/children`.
fn descendants(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    let mut todo = vec![pid];
    while let Some(p) = todo.pop() {
        let Ok(tasks) = std::fs::read_dir(format!("/proc/{p}/task")) else {
            continue;
        };
        for t in tasks.flatten() {
            let text = std::fs::read_to_string(t.path().join("children")).unwrap_or_default();
            for c in text
                .split_whitespace()
                .filter_map(|c| c.parse::<u32>().ok())
            {
                if !out.contains(&c) {
                    out.push(c);
                    todo.push(c);
                }
            }
        }
    }
    out
}

fn status_text(status: &[ExitStatus]) -> String {
    status
        .iter()
        .map(|s| s.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

fn log_tail(path: &Path, lines: usize) -> String {
    let text = strip_ansi(&std::fs::read_to_string(path).unwrap_or_default());
    let v: Vec<&str> = text.lines().collect();
    v[v.len().saturating_sub(lines)..].join(" | ")
}

/// The last `arm-bench: error:` line of a role's log, without the prefix.
fn log_error(path: &Path) -> Option<String> {
    let text = strip_ansi(&std::fs::read_to_string(path).ok()?);
    text.lines().rev().find_map(|l| {
        l.split_once("arm-bench: error: ")
            .map(|(_, e)| e.trim().to_owned())
    })
}

/// `text` without the terminal colour sequences (`ESC [ … m`) of the roles' tracing output.
fn strip_ansi(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' && chars.peek() == Some(&'[') {
            for d in chars.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

fn remove_csvs(dir: &Path) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    for e in rd.flatten() {
        let p = e.path();
        if p.is_dir() {
            remove_csvs(&p);
        } else if p.extension().is_some_and(|x| x == "csv") {
            let _ = std::fs::remove_file(p);
        }
    }
}

fn tmp_path(out: &Path) -> PathBuf {
    let mut s = out.as_os_str().to_owned();
    s.push(".tmp");
    PathBuf::from(s)
}

/// The launcher's default `--wait`, `--placement` and `--rt-priority` (0 when the launcher
/// has no such option), read from `arm-launch --help`.
fn launcher_default(launch: &Path) -> (String, String, u8) {
    let help = Command::new(launch)
        .arg("--help")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
        .unwrap_or_default();
    parse_launcher_help(&help)
}

/// The defaults in a clap `--help` text (see [`launcher_default`]).
fn parse_launcher_help(help: &str) -> (String, String, u8) {
    let find = |opt: &str, fallback: &str| -> String {
        help.find(&format!("--{opt} <"))
            .and_then(|i| {
                let rest = &help[i..];
                // The option's own block ends where the next option starts.
                let end = rest[2..].find("\n      -").map_or(rest.len(), |e| e + 2);
                let block = &rest[..end];
                let d = block.find("[default: ")?;
                let v = &block[d + 10..];
                Some(v[..v.find(']')?].trim().to_owned())
            })
            .unwrap_or_else(|| fallback.to_owned())
    };
    (
        find("wait", "futex"),
        find("placement", "same-core"),
        find("rt-priority", "0").parse().unwrap_or(0),
    )
}

/// The host's steal counters now (see [`arm_service::host`]).
fn read_steal() -> Option<CpuTimes> {
    CpuTimes::now()
}

fn steal_pct(a: Option<CpuTimes>, b: Option<CpuTimes>) -> Option<f64> {
    a?.steal_pct(b?)
}

fn read_loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.trim().to_owned())
        .unwrap_or_default()
}

fn machine(bin_dir: &Path) -> Machine {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let cpu_model = cpuinfo
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split_once(':'))
        .map(|(_, v)| v.trim().to_owned())
        .unwrap_or_else(|| "unknown".into());
    let os = std::fs::read_to_string("/etc/os-release")
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix("PRETTY_NAME="))
        .map(|s| s.trim_matches('"').to_owned())
        .unwrap_or_default();
    let cmd = |c: &str, a: &[&str]| -> Option<String> {
        let o = Command::new(c).args(a).output().ok()?;
        o.status
            .success()
            .then(|| String::from_utf8_lossy(&o.stdout).trim().to_owned())
    };
    let profile = bin_dir
        .file_name()
        .map(|f| f.to_string_lossy().into_owned())
        .filter(|f| f == "release" || f == "debug")
        .unwrap_or_else(|| "unknown".into());
    Machine {
        cpu_model,
        cores: available_cores(),
        kernel: std::fs::read_to_string("/proc/sys/kernel/osrelease")
            .map(|s| s.trim().to_owned())
            .unwrap_or_default(),
        os,
        build_profile: profile,
        rustc: cmd("rustc", &["--version"]),
        git_commit: cmd("git", &["rev-parse", "HEAD"]),
        load_avg_start: read_loadavg(),
        load_avg_end: String::new(),
        host_steal_pct: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn launcher_defaults_are_read_from_long_and_short_help() {
        let long = "Options:\n      --wait <WAIT>\n          How they wait\n\n          Possible values:\n          - busy: spin\n\n          [default: yield]\n\n      --rt-priority <RT_PRIORITY>\n          FIFO\n\n          [default: 20]\n\n      --placement <PLACEMENT>\n          Where\n\n          [default: spread]\n\n      --cycles <CYCLES>\n          Stop\n";
        assert_eq!(
            parse_launcher_help(long),
            ("yield".into(), "spread".into(), 20)
        );
        let short = "      --wait <WAIT>  How [default: event] [possible values: busy, yield]\n      --placement <PLACEMENT>  Where [default: same-core]\n";
        assert_eq!(
            parse_launcher_help(short),
            ("event".into(), "same-core".into(), 0)
        );
        assert_eq!(
            parse_launcher_help(""),
            ("futex".into(), "same-core".into(), 0)
        );
    }

    #[test]
    fn stages_step_like_the_launcher_and_logs_lose_their_colours() {
        assert_eq!(
            ["a", "b", "c"].map(|r| stage_rt(20, r)),
            [22, 20, 21],
            "plant seat highest, then controller, then estimator"
        );
        assert_eq!(["a", "b", "c"].map(|r| stage_rt(0, r)), [0, 0, 0]);
        assert_eq!(stage_rt(98, "a"), 99);
        assert_eq!(
            strip_ansi("\u{1b}[2mtime\u{1b}[0m \u{1b}[32m INFO\u{1b}[0m x"),
            "time  INFO x"
        );
    }

    #[test]
    fn placements_map_like_the_launcher_and_steal_is_a_percentage() {
        let n = available_cores();
        assert_eq!(Placement::SameCore.cores(), [0, 0, 0]);
        if n >= 2 {
            assert_eq!(Placement::PlantAlone.cores(), [1, 0, 0]);
            assert_eq!(Placement::Spread.cores(), [0, 1, 0]);
            assert_eq!(Placement::Spread.pair(), [0, 1]);
        }
        assert_eq!(
            Placement::from_name("plant-alone"),
            Some(Placement::PlantAlone)
        );
        let t = |total, steal| Some(CpuTimes { total, steal });
        assert_eq!(steal_pct(t(100, 5), t(300, 15)), Some(5.0));
        assert_eq!(steal_pct(None, t(1, 1)), None);
    }
}
