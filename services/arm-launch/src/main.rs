//! `arm-launch`: starts estimator, controller and plant (or a driver) as three processes for
//! each NDO setting, supervises them, and turns their logs into `run.csv`, `timing.csv`,
//! `summary.json`, the paper's plots and the results table. `scripts/run.sh` calls it.
//!
//! Supervision: if one process fails, the others are stopped and its error is shown; Ctrl-C
//! (SIGINT) or SIGTERM is forwarded, every process flushes its log, and the results of what
//! ran are still written.
//!
//! Before the first real-time run a preflight measures the host's wake-up jitter on the
//! cores the processes use (`arm_service::preflight`) and says whether a host pause could
//! trip the command watchdog. A run that ended in the safe state, or did not complete, gets
//! no control result (`completed: false`, null errors) and a non-zero exit code.

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_control::record::{CycleRecord, RunRecord};
use arm_control::sim::simulate_with;
use arm_report::csv::write_run_csv;
use arm_report::plots::{plot_runs_marked, SafeStopMark, SafeStops};
use arm_report::summary::{
    write_summary, DesignInfo, HostFigures, LatencyStats, SafeStop, Summary,
};
use arm_report::table::results_table;
use arm_service::preflight::{self, HostJitter};
use arm_service::records::read_log;
use arm_service::CpuTimes;
use clap::{Parser, ValueEnum};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;

/// Which NDO settings to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum NdoSel {
    On,
    Off,
    Both,
}

/// Where the three processes run (core_affinity pins).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Placement {
    /// All three on core 0: hand-offs are context switches, no cross-core wake-ups
    /// (the best blocking-wake figures in the latency floor).
    SameCore,
    /// Plant alone on core 1, estimator and controller on core 0.
    PlantAlone,
    /// Plant and controller on core 0, estimator on core 1.
    Spread,
    /// No pinning: the scheduler decides.
    None,
}

/// What the exit status of `arm-launch` means (shown by `--help`).
const EXIT_CODES: &str = "\
Exit status:
  0    every run completed without a safe stop
  1    a process failed or a run did not complete, or an error before or after the runs
  2    invalid command line
  3    a run ended in the safe state (all processes exited normally): its summary.json has
       completed: false and no control result
  130  interrupted (Ctrl-C / SIGTERM); the logs of what ran are kept";

/// Runs the paper's two-link scenario (or any scenario) through plant, estimator and
/// controller processes and writes results and plots.
///
/// Exits 0 only when every run completed without a safe stop; 3 when a run ended in the
/// safe state, 1 when a process failed, 130 on Ctrl-C (see `EXIT_CODES`, printed by --help).
#[derive(Debug, Parser)]
#[command(name = "arm-launch", version, after_help = EXIT_CODES)]
struct Args {
    /// Scenario file (default: config/paper_two_link.toml, built in).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Output folder.
    #[arg(long, default_value = "out")]
    out: PathBuf,
    /// NDO compensation on, off or both (two runs).
    #[arg(long, value_enum, default_value_t = NdoSel::Both)]
    ndo: NdoSel,
    /// `realtime`: plant on the wall clock; `lockstep`: deterministic, as fast as possible.
    #[arg(long, value_enum, default_value_t = arm_service::RunMode::Realtime)]
    mode: arm_service::RunMode,
    /// Run the in-process simulator instead of three processes (the reference).
    #[arg(long)]
    in_process: bool,
    /// How estimator, controller and plant wait for samples. Default: `futex` in realtime
    /// (the fastest blocking wake, see docs/wake-path.md), `yield` in lockstep (no idle
    /// time to save; 1.5-2x the cycles per second of a blocking wake).
    #[arg(long, value_enum)]
    wait: Option<arm_service::WaitStrategy>,
    /// SCHED_FIFO priority of the loop threads (0 = ordinary scheduling): the estimator runs
    /// at N, the controller at N+1, the driver at N+2. Keeps other work on the machine (a
    /// compiler, tests) from delaying the cycle; the steps make each hand-off preempt the
    /// sender, so a stage's logging runs after the driver holds its command, and a runaway
    /// estimator or controller cannot starve the driver's watchdog. Ignored with
    /// `--wait busy|yield` (spinning FIFO threads starve their core-mates and run into the
    /// kernel's RT throttling: ~950 ms stalls measured) and in lockstep (no deadlines; a
    /// saturated FIFO ring would starve the log writers).
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u8).range(0..=97))]
    rt_priority: u8,
    /// Spin window for `--wait spin-block` [µs].
    #[arg(long, default_value_t = 20)]
    spin_us: u64,
    /// CPU placement preset (overridden per process by --cpu-*). Default: `same-core`
    /// (`spread` with --low-latency).
    #[arg(long, value_enum)]
    placement: Option<Placement>,
    /// The benchmark's low-latency option: `--wait yield --placement spread` unless those are
    /// given. Loop p50 ~10 µs instead of ~80 µs, but both cores spin at 100 % and deadline
    /// misses are ~5e-4 instead of ~1e-5 (bench/results/latest.md). Spinning without FIFO on
    /// two cores, a stage can lose its vCPU to the host for 10-40 ms while the simulated arm
    /// runs on; for long runs on a shared VM raise `safety.command_timeout_periods` to 100
    /// (README).
    #[arg(long)]
    low_latency: bool,
    /// Pin the plant to this core.
    #[arg(long)]
    cpu_plant: Option<usize>,
    /// Pin the estimator to this core.
    #[arg(long)]
    cpu_estimator: Option<usize>,
    /// Pin the controller to this core.
    #[arg(long)]
    cpu_controller: Option<usize>,
    /// iceoryx2 domain (resource prefix); separate runs with different domains are isolated.
    #[arg(long, default_value = "arm")]
    domain: String,
    /// The driver on the arm's side: `sim` (the simulated arm, `arm-plant`), `udp` (the UDP
    /// bridge `arm-driver-udp` to the robot controller at `--driver-addr`) or the path of any
    /// executable speaking the driver contract (it gets the same arguments as `arm-plant`).
    #[arg(long, default_value = "sim")]
    driver: String,
    /// For `--driver udp`: the robot controller's UDP address (e.g. 127.0.0.1:30200).
    #[arg(long, value_name = "ADDR")]
    driver_addr: Option<String>,
    /// Extra argument passed to the driver (repeatable).
    #[arg(long = "driver-arg", allow_hyphen_values = true)]
    driver_args: Vec<String>,
    /// Folder with the service binaries (default: next to this executable).
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// Skip the PNG plots.
    #[arg(long)]
    no_plots: bool,
    /// Stop each run after this many cycles (default: the scenario's duration).
    #[arg(long)]
    cycles: Option<u64>,
    /// Skip the preflight host-jitter measurement before the first real-time run.
    #[arg(long)]
    no_preflight: bool,
    /// Length of the preflight host-jitter measurement [s], > 0 and <= 60.
    #[arg(
        long,
        value_name = "SECONDS",
        default_value_t = 1.0,
        value_parser = parse_preflight_s,
        allow_negative_numbers = true
    )]
    preflight_s: f64,
}

/// `--preflight-s`: a number of seconds in (0, 60].
fn parse_preflight_s(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|_| format!("`{s}` is not a number of seconds"))?;
    if v > 0.0 && v <= 60.0 {
        Ok(v)
    } else {
        Err(format!("must be > 0 and <= 60 seconds, got {s}"))
    }
}

fn main() {
    let args = Args::parse();
    match run(args) {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("arm-launch: error: {e:#}");
            std::process::exit(1);
        }
    }
}

/// `--wait`, else `yield` for `--low-latency`, else the mode's default.
fn wait_strategy(args: &Args) -> arm_service::WaitStrategy {
    args.wait.unwrap_or(if args.low_latency {
        arm_service::WaitStrategy::Yield
    } else {
        args.mode.default_wait()
    })
}

/// The SCHED_FIFO priority the loop threads actually get: none for spinning waits (they
/// would starve their core-mates) and in lockstep (no deadlines).
fn effective_rt_priority(args: &Args) -> u8 {
    let wait = wait_strategy(args);
    if matches!(
        wait,
        arm_service::WaitStrategy::Busy | arm_service::WaitStrategy::Yield
    ) || args.mode == arm_service::RunMode::Lockstep
    {
        0
    } else {
        args.rt_priority
    }
}

/// Removes the doorbells and node counter of `domain` once none of its processes runs
/// (another client, e.g. a recorder, may still be attached: then they stay).
fn remove_idle_domain_leftovers(domain: &str) {
    let Ok(config) = arm_service::domain_config(domain) else {
        return;
    };
    let idle = arm_service::list_peers(&config).is_ok_and(|peers| {
        peers
            .iter()
            .all(|p| p.state != arm_service::PeerState::Alive)
    });
    if idle {
        arm_service::remove_domain_leftovers(domain);
    }
}

/// A loop process, for its priority step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Estimator,
    Controller,
    Driver,
}

/// The SCHED_FIFO priority of `role` on base priority `base` (0: ordinary scheduling for
/// all). Downstream runs higher: plant → estimator wakes a lower priority, estimator →
/// controller → driver each wake a higher one, which on one core runs at once. The driver
/// on top keeps its watchdog running whatever the other two do.
fn stage_priority(base: u8, role: Role) -> u8 {
    if base == 0 {
        return 0;
    }
    let step = match role {
        Role::Estimator => 0,
        Role::Controller => 1,
        Role::Driver => 2,
    };
    base.saturating_add(step).min(99)
}

/// The cores the preflight measures for a placement: the distinct pinned cores, plus 0 and
/// 1 (those that exist) where a process is not pinned and may run anywhere.
fn preflight_cpus(cpus: &[Option<usize>; 3], available: &[usize]) -> Vec<usize> {
    let mut v: Vec<usize> = cpus.iter().flatten().copied().collect();
    if cpus.iter().any(Option::is_none) {
        v.extend(available.iter().copied().filter(|&c| c < 2));
    }
    v.sort_unstable();
    v.dedup();
    if v.is_empty() {
        v.push(available.first().copied().unwrap_or(0));
    }
    v
}

/// Whether a host pause can trip the command watchdog. The simulated arm on the core of
/// both its peers is paused with them (its time stands still too), so it cannot; a real
/// arm, or peers on another core (or unpinned), can.
fn preflight_exposed(driver: &str, cpus: &[Option<usize>; 3]) -> bool {
    let [plant, est, ctl] = *cpus;
    driver != "sim" || plant.is_none() || plant != est || plant != ctl
}

/// How a run ended, for the exit code.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum RunEnd {
    /// Completed, no safe stop.
    Clean,
    /// Every process exited normally, but the arm ended in its safe state.
    SafeStop,
    /// Every process exited normally, but the run did not complete (the driver stopped
    /// early or wrote no summary).
    Incomplete,
    /// A process failed.
    Failed,
    /// Ctrl-C / SIGTERM.
    Interrupted,
}

/// The exit code of a sequence of runs: the worst outcome wins (interrupt, failure, safe
/// stop, in that order); 0 only when every run was clean.
fn exit_code(ends: &[RunEnd]) -> i32 {
    // (severity, code)
    let graded = |e: &RunEnd| match e {
        RunEnd::Clean => (0, 0),
        RunEnd::SafeStop => (1, 3),
        RunEnd::Incomplete | RunEnd::Failed => (2, 1),
        RunEnd::Interrupted => (3, 130),
    };
    ends.iter().map(graded).max().map_or(0, |(_, code)| code)
}

/// The preflight's figures as `summary.json` records them, with the steal during the run.
fn host_figures(j: &HostJitter, steal_pct_during_run: Option<f64>) -> HostFigures {
    HostFigures {
        duration_s: j.duration_s,
        period_ns: j.period_ns,
        wakeups: j.wakeups,
        late_p50_ns: j.late_p50_ns,
        late_p99_ns: j.late_p99_ns,
        late_p9999_ns: j.late_p9999_ns,
        late_max_ns: j.late_max_ns,
        late_over_period: j.late_over_period,
        late_over_period_ns: j.late_over_period_ns.clone(),
        steal_pct: j.steal_pct,
        cpus: j.cpus.clone(),
        steal_pct_during_run,
    }
}

/// Measures the host's wake-up jitter on the processes' cores and prints the verdict.
/// `None` when it could not measure (said on stderr; the runs go ahead).
fn run_preflight(args: &Args, scenario: &Scenario) -> Option<HostJitter> {
    let cpus = placement(args);
    let available: Vec<usize> = core_affinity::get_core_ids()
        .unwrap_or_default()
        .iter()
        .map(|c| c.id)
        .collect();
    let measured = preflight_cpus(&cpus, &available);
    let period = Duration::from_secs_f64(scenario.dt());
    let timeout = period * scenario.safety.command_timeout_periods;
    match preflight::measure(
        &measured,
        period,
        Duration::from_secs_f64(args.preflight_s),
        i32::from(stage_priority(effective_rt_priority(args), Role::Driver)),
    ) {
        Ok(j) => {
            let exposed = preflight_exposed(&args.driver, &cpus);
            eprintln!(
                "arm-launch: preflight: {}",
                preflight::verdict(&j, timeout, exposed)
            );
            Some(j)
        }
        Err(e) => {
            eprintln!("arm-launch: preflight: not measured: {e}");
            None
        }
    }
}

fn placement(args: &Args) -> [Option<usize>; 3] {
    // [plant, estimator, controller]
    let chosen = args.placement.unwrap_or(if args.low_latency {
        Placement::Spread
    } else {
        Placement::SameCore
    });
    let preset = match chosen {
        Placement::SameCore => [Some(0), Some(0), Some(0)],
        Placement::PlantAlone => [Some(1), Some(0), Some(0)],
        Placement::Spread => [Some(0), Some(1), Some(0)],
        Placement::None => [None, None, None],
    };
    let cores = core_affinity::get_core_ids().map_or(1, |c| c.len());
    let clamp = |c: Option<usize>| c.filter(|&c| c < cores);
    [
        clamp(args.cpu_plant.or(preset[0])),
        clamp(args.cpu_estimator.or(preset[1])),
        clamp(args.cpu_controller.or(preset[2])),
    ]
}

fn run(args: Args) -> Result<i32> {
    let (scenario, config_path) = match &args.config {
        Some(p) => (
            Scenario::from_file(p).with_context(|| format!("config {}", p.display()))?,
            p.clone(),
        ),
        None => {
            let p = args.out.join("scenario.toml");
            fs::create_dir_all(&args.out)?;
            fs::write(&p, arm_control::config::PAPER_TWO_LINK_TOML)?;
            (Scenario::paper_two_link(), p)
        }
    };
    let design = Design::new(&scenario).context("designing controller, observer and NDO")?;
    for w in &design.warnings {
        eprintln!("arm-launch: warning: {w}");
    }
    let info = DesignInfo::from(&design);
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("installing the Ctrl-C handler")?;
    }
    let settings: Vec<bool> = match args.ndo {
        NdoSel::On => vec![true],
        NdoSel::Off => vec![false],
        NdoSel::Both => vec![true, false],
    };
    // Once, before the first real-time run: lockstep and in-process runs have no deadlines.
    let jitter = if !args.in_process
        && args.mode == arm_service::RunMode::Realtime
        && !args.no_preflight
        && !stop.load(Ordering::SeqCst)
    {
        run_preflight(&args, &scenario)
    } else {
        None
    };
    let mut runs: Vec<RunRecord> = Vec::new();
    let mut summaries = Vec::new();
    let mut ends: Vec<RunEnd> = Vec::new();
    for ndo in settings {
        let dir = args.out.join(if ndo { "ndo_on" } else { "ndo_off" });
        fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let (run, summary) = if args.in_process {
            let run = simulate_with(&scenario, &design, ndo);
            let mut s = Summary::from_run(&run, &scenario.name, &info);
            s.mode = Some("in-process".into());
            (run, s)
        } else {
            for f in [
                "plant.csv",
                "estimator.csv",
                "controller.csv",
                "plant_summary.json",
            ] {
                let _ = fs::remove_file(dir.join(f));
            }
            let before = CpuTimes::now();
            let outcome = supervise(&args, &config_path, &dir, ndo, &stop)?;
            remove_idle_domain_leftovers(&args.domain);
            let steal = before
                .zip(CpuTimes::now())
                .and_then(|(a, b)| a.steal_pct(b));
            let failed = if outcome.is_some() {
                Some(if stop.load(Ordering::SeqCst) {
                    RunEnd::Interrupted
                } else {
                    RunEnd::Failed
                })
            } else {
                None
            };
            if let Some(msg) = &outcome {
                eprintln!("arm-launch: {msg}");
            }
            let (run, mut s, driver_done) = match merge(&args, &scenario, &info, &dir, ndo) {
                Ok(v) => v,
                Err(e) if outcome.is_some() => {
                    eprintln!("arm-launch: no results for this run: {e:#}");
                    ends.extend(failed);
                    return Ok(exit_code(&ends));
                }
                Err(e) => return Err(e),
            };
            s.host = jitter.as_ref().map(|j| host_figures(j, steal));
            let end = failed.unwrap_or(if s.safe_stop.is_some() {
                RunEnd::SafeStop
            } else if driver_done.is_err() {
                RunEnd::Incomplete
            } else {
                RunEnd::Clean
            });
            if let Some(msg) = &outcome {
                s.warnings.push(msg.clone());
            }
            // Figures over samples after a safe stop (or of a run cut short) describe the
            // safe action or a fragment, not the controller: withhold them.
            match end {
                RunEnd::Clean => {}
                RunEnd::SafeStop => s.withhold_control_result(None),
                RunEnd::Incomplete => {
                    let why = driver_done.err().unwrap_or_default();
                    s.withhold_control_result(Some(&format!("run did not complete ({why})")));
                }
                RunEnd::Failed | RunEnd::Interrupted => {
                    let first = outcome.as_deref().and_then(|m| m.lines().next());
                    let why = first.unwrap_or("").trim_end_matches(':');
                    s.withhold_control_result(Some(&format!("run did not complete ({why})")));
                }
            }
            ends.push(end);
            (run, s)
        };
        if args.in_process {
            ends.push(RunEnd::Clean);
        }
        write_run_csv(&dir.join("run.csv"), &run).context("writing run.csv")?;
        write_summary(&dir.join("summary.json"), &summary).context("writing summary.json")?;
        eprintln!(
            "arm-launch: {} cycles with NDO {} → {}",
            run.records.len(),
            if ndo { "on" } else { "off" },
            dir.display()
        );
        runs.push(run);
        summaries.push(summary);
        // A safe stop leaves the processes healthy: the next setting still runs.
        if matches!(ends.last(), Some(RunEnd::Failed | RunEnd::Interrupted)) {
            break;
        }
    }
    if !args.no_plots {
        let on = runs.iter().find(|r| r.ndo);
        let off = runs.iter().find(|r| !r.ndo);
        let mut stops = SafeStops::default();
        for (r, s) in runs.iter().zip(&summaries) {
            let mark = s.safe_stop.as_ref().map(|st| SafeStopMark::new(r, st));
            if r.ndo {
                stops.on = mark;
            } else {
                stops.off = mark;
            }
        }
        if runs.iter().any(|r| !r.records.is_empty()) {
            match plot_runs_marked(&args.out.join("plots"), on, off, &stops) {
                Ok(files) => eprintln!(
                    "arm-launch: {} plots in {}",
                    files.len(),
                    args.out.join("plots").display()
                ),
                Err(e) => eprintln!("arm-launch: plots not written: {e}"),
            }
        }
    }
    println!("{}", results_table(&summaries));
    let code = exit_code(&ends);
    for s in &summaries {
        if let Some(st) = &s.safe_stop {
            let tail = if code == 3 {
                " — exit 3".to_owned()
            } else {
                String::new()
            };
            eprintln!(
                "arm-launch: run ndo_{} ended in the safe state ({} at cycle {}){tail}",
                if s.ndo { "on" } else { "off" },
                st.fault,
                st.cycle
            );
        }
    }
    Ok(code)
}

/// Starts the three processes and waits for them. Returns a message when the run did not
/// end normally (a process failed, or the user interrupted).
fn supervise(
    args: &Args,
    config: &Path,
    dir: &Path,
    ndo: bool,
    stop: &AtomicBool,
) -> Result<Option<String>> {
    let bin_dir = match &args.bin_dir {
        Some(d) => d.clone(),
        None => std::env::current_exe()?
            .parent()
            .map(Path::to_path_buf)
            .context("locating the service binaries")?,
    };
    let cpus = placement(args);
    let wait = wait_strategy(args);
    let common = |cpu: Option<usize>, role: Role| {
        let mut v: Vec<String> = vec![
            "--config".into(),
            config.display().to_string(),
            "--domain".into(),
            args.domain.clone(),
            "--log-dir".into(),
            dir.display().to_string(),
            "--mode".into(),
            args.mode.to_possible_value_name(),
            "--wait".into(),
            wait.to_possible_value_name(),
            "--spin-us".into(),
            args.spin_us.to_string(),
            "--rt-priority".into(),
            stage_priority(effective_rt_priority(args), role).to_string(),
        ];
        if let Some(c) = cpu {
            v.push("--cpu".into());
            v.push(c.to_string());
        }
        v
    };
    let spawn = |name: &str, exe: PathBuf, extra: Vec<String>| -> Result<(String, Child)> {
        let log = fs::File::create(dir.join(format!("{name}.log")))?;
        let child = Command::new(&exe)
            .args(extra)
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .with_context(|| format!("starting {} (build with scripts/run.sh)", exe.display()))?;
        Ok((name.to_owned(), child))
    };
    let mut children: Vec<(String, Child)> = Vec::new();
    let est_args = common(cpus[1], Role::Estimator);
    children.push(spawn("estimator", bin_dir.join("arm-estimator"), est_args)?);
    let mut ctl_args = common(cpus[2], Role::Controller);
    ctl_args.extend(["--ndo".into(), if ndo { "on" } else { "off" }.into()]);
    children.push(spawn(
        "controller",
        bin_dir.join("arm-controller"),
        ctl_args,
    )?);
    let mut plant_args = common(cpus[0], Role::Driver);
    if let Some(c) = args.cycles {
        plant_args.extend(["--cycles".into(), c.to_string()]);
    }
    let plant_exe = match args.driver.as_str() {
        "sim" => bin_dir.join("arm-plant"),
        "udp" => {
            let addr = args
                .driver_addr
                .as_ref()
                .context("--driver udp needs --driver-addr HOST:PORT (the robot controller)")?;
            plant_args.extend(["--robot-addr".into(), addr.clone()]);
            bin_dir.join("arm-driver-udp")
        }
        path => PathBuf::from(path),
    };
    plant_args.extend(args.driver_args.iter().cloned());
    children.push(spawn("plant", plant_exe, plant_args)?);

    let mut status: HashMap<String, ExitStatus> = HashMap::new();
    let mut failure: Option<String> = None;
    let mut forwarded = false;
    let mut term_sent: Option<Instant> = None;
    while status.len() < children.len() {
        if stop.load(Ordering::SeqCst) && !forwarded {
            forwarded = true;
            failure.get_or_insert_with(|| {
                "interrupted (SIGINT/SIGTERM): stopped all processes; logs kept".into()
            });
            signal_all(&children, &status, Signal::SIGINT);
            term_sent = Some(Instant::now());
        }
        for (name, child) in children.iter_mut() {
            if status.contains_key(name) {
                continue;
            }
            if let Some(st) = child.try_wait()? {
                status.insert(name.clone(), st);
                if !st.success() && failure.is_none() {
                    let tail = log_tail(&dir.join(format!("{name}.log")), 6);
                    failure = Some(format!("{name} failed ({st}):\n{tail}"));
                    term_sent = Some(Instant::now());
                }
            }
        }
        if failure.is_some() && !forwarded {
            forwarded = true;
            signal_all(&children, &status, Signal::SIGTERM);
        }
        // Processes that ignore the stop for 5 s are killed, so none is left behind.
        if let Some(t) = term_sent {
            if t.elapsed() > Duration::from_secs(5) {
                signal_all(&children, &status, Signal::SIGKILL);
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(failure)
}

fn signal_all(children: &[(String, Child)], done: &HashMap<String, ExitStatus>, sig: Signal) {
    for (name, child) in children {
        if !done.contains_key(name) {
            let _ = kill(Pid::from_raw(child.id() as i32), sig);
        }
    }
}

fn log_tail(path: &Path, lines: usize) -> String {
    let text = fs::read_to_string(path).unwrap_or_default();
    let v: Vec<&str> = text.lines().collect();
    v[v.len().saturating_sub(lines)..]
        .iter()
        .map(|l| format!("    {l}"))
        .collect::<Vec<_>>()
        .join("\n")
}

trait ValueName {
    fn to_possible_value_name(&self) -> String;
}
impl<T: ValueEnum> ValueName for T {
    fn to_possible_value_name(&self) -> String {
        self.to_possible_value()
            .map(|v| v.get_name().to_owned())
            .unwrap_or_default()
    }
}

fn col(header: &[String], name: &str) -> Result<usize> {
    header
        .iter()
        .position(|h| h == name)
        .with_context(|| format!("log column {name} missing"))
}

/// Merges the three process logs into the run record, `timing.csv` and the summary. The
/// third value says whether the driver finished its run (`Err`: why not).
fn merge(
    args: &Args,
    s: &Scenario,
    info: &DesignInfo,
    dir: &Path,
    ndo: bool,
) -> Result<(RunRecord, Summary, Result<(), String>)> {
    let n = s.n();
    let mut records: Vec<CycleRecord> = Vec::new();
    let plant_log = dir.join("plant.csv");
    let (ph, prows) = if plant_log.exists() {
        read_log(&plant_log).context("reading plant.csv")?
    } else {
        (Vec::new(), Vec::new())
    };
    let (eh, erows) = read_log(&dir.join("estimator.csv")).unwrap_or_default();
    let mut est: HashMap<u64, &Vec<f64>> = HashMap::new();
    for r in &erows {
        est.insert(r[0] as u64, r);
    }
    let (ch, crows) = read_log(&dir.join("controller.csv")).unwrap_or_default();
    let mut ctl: HashMap<u64, &Vec<f64>> = HashMap::new();
    for r in &crows {
        ctl.insert(r[0] as u64, r);
    }
    let mut timing = String::from(
        "seq,lat_pe_ns,lat_ec_ns,lat_cp_ns,loop_ns,est_compute_ns,ctl_compute_ns,flags\n",
    );
    if !prows.is_empty() {
        let base = col(&ph, "qL1")?;
        let fcol = col(&ph, "f_L1")?;
        let ucol = col(&ph, "u1")?;
        let lat = col(&ph, "lat_pe_ns")?;
        let flags = col(&ph, "flags")?;
        let ecol = if eh.is_empty() {
            0
        } else {
            col(&eh, "dqL_hat1")?
        };
        let est_compute = if eh.is_empty() {
            0
        } else {
            col(&eh, "compute_ns")?
        };
        let ctl_compute = if ch.is_empty() {
            0
        } else {
            col(&ch, "compute_ns")?
        };
        for p in &prows {
            let seq = p[0] as u64;
            let mut r = CycleRecord {
                seq,
                t: p[1],
                ..CycleRecord::default()
            };
            r.q_l[..n].copy_from_slice(&p[base..base + n]);
            r.q_a[..n].copy_from_slice(&p[base + n..base + 2 * n]);
            r.dq_l[..n].copy_from_slice(&p[base + 2 * n..base + 3 * n]);
            r.dq_a[..n].copy_from_slice(&p[base + 3 * n..base + 4 * n]);
            r.f_l[..n].copy_from_slice(&p[fcol..fcol + n]);
            r.f_a[..n].copy_from_slice(&p[fcol + n..fcol + 2 * n]);
            r.u[..n].copy_from_slice(&p[ucol..ucol + n]);
            let e = est.get(&seq);
            match e {
                Some(e) => {
                    r.dq_l_hat[..n].copy_from_slice(&e[ecol..ecol + n]);
                    r.dq_a_hat[..n].copy_from_slice(&e[ecol + n..ecol + 2 * n]);
                    r.fhat_l[..n].copy_from_slice(&e[ecol + 2 * n..ecol + 3 * n]);
                    r.fhat_a[..n].copy_from_slice(&e[ecol + 3 * n..ecol + 4 * n]);
                }
                None => {
                    // The estimator never answered this sample: say so with NaN, not zeros.
                    for a in [
                        &mut r.dq_l_hat,
                        &mut r.dq_a_hat,
                        &mut r.fhat_l,
                        &mut r.fhat_a,
                    ] {
                        a[..n].fill(f64::NAN);
                    }
                }
            }
            let ec = e.map_or(-1.0, |e| e[est_compute]);
            let cc = ctl.get(&seq).map_or(-1.0, |c| c[ctl_compute]);
            timing.push_str(&format!(
                "{seq},{},{},{},{},{ec},{cc},{}\n",
                p[lat],
                p[lat + 1],
                p[lat + 2],
                p[lat + 3],
                p[flags]
            ));
            records.push(r);
        }
    }
    fs::write(dir.join("timing.csv"), timing).context("writing timing.csv")?;
    let run = RunRecord {
        n,
        rate_hz: s.timing.rate_hz,
        ndo,
        records,
    };
    let mut summary = Summary::from_run(&run, &s.name, info);
    summary.mode = Some(args.mode.to_possible_value_name());
    let read_json = |name: &str| -> Option<serde_json::Value> {
        let text = fs::read_to_string(dir.join(name)).ok()?;
        serde_json::from_str(&text).ok()
    };
    let stat = |v: &serde_json::Value| LatencyStats {
        p50: v["p50_ns"].as_u64().unwrap_or(0),
        p90: v["p90_ns"].as_u64().unwrap_or(0),
        p99: v["p99_ns"].as_u64().unwrap_or(0),
        p999: v["p999_ns"].as_u64().unwrap_or(0),
        p9999: v["p9999_ns"].as_u64().unwrap_or(0),
        max: v["max_ns"].as_u64().unwrap_or(0),
        count: v["count"].as_u64().unwrap_or(0),
    };
    let mut lat = std::collections::BTreeMap::new();
    let mut processes = std::collections::BTreeMap::new();
    let mut lost = 0;
    let mut driver_done = Err("plant_summary.json missing".to_owned());
    if let Some(p) = read_json("plant_summary.json") {
        driver_done = match p["stop_reason"].as_str() {
            None | Some("completed") => Ok(()),
            Some(r) => Err(format!("the driver stopped: {r}")),
        };
        if let Some(m) = p["latency_ns"].as_object() {
            for (k, v) in m {
                lat.insert(k.clone(), stat(v));
            }
        }
        summary.deadline_misses = p["deadline_misses"].as_u64();
        summary.deadline_misses_host = p["deadline_misses_host"].as_u64();
        if p["has_truth"] == false {
            // A hardware driver does not know the disturbance: no estimation error to report.
            summary.ndo_rms_error.fill(f64::NAN);
            summary
                .warnings
                .push("the driver reports no true disturbance: ndo_rms_error is null".into());
        }
        processes.insert("plant".to_owned(), p["process"].clone());
        if let Some(m) = p["driver_counters"].as_object().filter(|m| !m.is_empty()) {
            summary.driver_counters = Some(
                m.iter()
                    .map(|(k, v)| (k.clone(), v.as_u64().unwrap_or(0)))
                    .collect(),
            );
        }
        lost += p["lost_commands"].as_u64().unwrap_or(0);
        if let Some(ss) = p.get("safe_stop").filter(|v| !v.is_null()) {
            summary.safe_stop = Some(SafeStop {
                fault: ss["fault"].as_str().unwrap_or("").to_owned(),
                cycle: ss["cycle"].as_u64().unwrap_or(0),
                last_good_cycle: ss["last_good_cycle"].as_u64().unwrap_or(0),
                time_to_safe_ns: ss["time_to_safe_ns"].as_u64().unwrap_or(0),
                host_stall_ns: ss["host_stall_ns"].as_u64().unwrap_or(0),
                detail: ss["detail"].as_str().unwrap_or("").to_owned(),
            });
        }
    } else {
        summary
            .warnings
            .push("plant_summary.json missing: the plant did not finish".into());
    }
    for (file, key, name) in [
        ("estimator_summary.json", "estimator_compute", "estimator"),
        (
            "controller_summary.json",
            "controller_compute",
            "controller",
        ),
    ] {
        match read_json(file) {
            Some(v) => {
                lat.insert(key.to_owned(), stat(&v["compute_ns"]));
                processes.insert(name.to_owned(), v["process"].clone());
                lost += v["lost_samples"].as_u64().unwrap_or(0);
            }
            None => summary
                .warnings
                .push(format!("{file} missing: that process did not finish")),
        }
    }
    summary.latency_ns = Some(lat);
    summary.processes = Some(processes);
    summary.lost_samples = Some(lost);
    if run.records.is_empty() {
        bail_if_empty(dir)?;
    }
    Ok((run, summary, driver_done))
}

fn bail_if_empty(dir: &Path) -> Result<()> {
    let tail = log_tail(&dir.join("plant.log"), 6);
    if tail.trim().is_empty() {
        return Ok(());
    }
    bail!(
        "no cycles were logged in {}; plant log:\n{tail}",
        dir.display()
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use arm_service::WaitStrategy;

    fn parse(a: &[&str]) -> Args {
        Args::parse_from(std::iter::once("arm-launch").chain(a.iter().copied()))
    }

    #[test]
    fn defaults_per_mode_and_the_low_latency_shorthand() {
        let a = parse(&[]);
        assert_eq!(wait_strategy(&a), WaitStrategy::Futex);
        assert_eq!(placement(&a), [Some(0), Some(0), Some(0)]);
        assert_eq!(
            wait_strategy(&parse(&["--mode", "lockstep"])),
            WaitStrategy::Yield
        );
        let ll = parse(&["--low-latency"]);
        assert_eq!(wait_strategy(&ll), WaitStrategy::Yield);
        assert_eq!(placement(&ll), [Some(0), Some(1), Some(0)]);
        // Explicit options win over the shorthand.
        let mixed = parse(&[
            "--low-latency",
            "--wait",
            "event",
            "--placement",
            "same-core",
        ]);
        assert_eq!(wait_strategy(&mixed), WaitStrategy::Event);
        assert_eq!(placement(&mixed), [Some(0), Some(0), Some(0)]);
    }

    #[test]
    fn exit_code_is_the_worst_run_end() {
        use RunEnd::*;
        assert_eq!(exit_code(&[]), 0);
        assert_eq!(exit_code(&[Clean, Clean]), 0);
        assert_eq!(exit_code(&[Clean, SafeStop]), 3);
        assert_eq!(exit_code(&[SafeStop, Clean]), 3);
        assert_eq!(exit_code(&[Incomplete, SafeStop]), 1);
        assert_eq!(exit_code(&[SafeStop, Failed]), 1);
        assert_eq!(exit_code(&[Failed, Interrupted]), 130);
        assert_eq!(exit_code(&[SafeStop, Interrupted]), 130);
    }

    #[test]
    fn preflight_cores_and_exposure_follow_the_placement() {
        let avail = [0, 1];
        let same = placement(&parse(&[]));
        assert_eq!(preflight_cpus(&same, &avail), vec![0]);
        assert!(!preflight_exposed("sim", &same));
        assert!(preflight_exposed("udp", &same));
        let spread = [Some(0), Some(1), Some(0)];
        assert_eq!(preflight_cpus(&spread, &avail), vec![0, 1]);
        assert!(preflight_exposed("sim", &spread));
        assert!(preflight_exposed("sim", &[Some(1), Some(0), Some(0)]));
        let none = [None, None, None];
        assert_eq!(preflight_cpus(&none, &avail), vec![0, 1]);
        assert_eq!(preflight_cpus(&none, &[0]), vec![0]);
        assert!(preflight_exposed("sim", &none));
        assert_eq!(
            preflight_cpus(&[Some(3), None, None], &[0, 1, 2, 3]),
            vec![0, 1, 3]
        );
    }

    #[test]
    fn downstream_stages_run_one_priority_step_higher_and_zero_stays_ordinary() {
        assert_eq!(stage_priority(20, Role::Estimator), 20);
        assert_eq!(stage_priority(20, Role::Controller), 21);
        assert_eq!(stage_priority(20, Role::Driver), 22);
        assert_eq!(stage_priority(0, Role::Driver), 0);
        assert_eq!(stage_priority(97, Role::Driver), 99);
        // The base is capped so that the driver's step still fits.
        assert!(Args::try_parse_from(["arm-launch", "--rt-priority", "98"]).is_err());
    }

    #[test]
    fn preflight_options_and_rt_priority() {
        let a = parse(&[]);
        assert!(!a.no_preflight);
        assert_eq!(a.preflight_s, 1.0);
        assert_eq!(effective_rt_priority(&a), 20);
        assert_eq!(parse(&["--preflight-s", "60"]).preflight_s, 60.0);
        assert!(parse(&["--no-preflight"]).no_preflight);
        for bad in ["0", "-1", "60.5", "nan", "x"] {
            let e = Args::try_parse_from(["arm-launch", "--preflight-s", bad]).unwrap_err();
            assert_eq!(e.kind(), clap::error::ErrorKind::ValueValidation, "{bad}");
            assert!(e.to_string().contains("--preflight-s"), "{e}");
        }
        // Spinning waits and lockstep run ordinary, and so does their preflight.
        assert_eq!(effective_rt_priority(&parse(&["--low-latency"])), 0);
        assert_eq!(effective_rt_priority(&parse(&["--mode", "lockstep"])), 0);
        let help = <Args as clap::CommandFactory>::command()
            .render_long_help()
            .to_string();
        assert!(
            help.contains("Exit status:") && help.contains("  3    a run ended in the safe state")
        );
    }

    #[test]
    fn host_figures_copy_the_preflight_and_the_verdict_reads_them() {
        let j = HostJitter {
            duration_s: 60.0,
            period_ns: 1_000_000,
            wakeups: 60_000,
            late_p50_ns: 55_000,
            late_p99_ns: 190_000,
            late_p9999_ns: 9_200_000,
            late_max_ns: 25_000_000,
            late_over_period: 3,
            late_over_period_ns: vec![25_000_000, 21_000_000, 9_200_000],
            steal_pct: None,
            cpus: vec![0],
        };
        let h = host_figures(&j, Some(0.25));
        assert_eq!(
            (
                h.late_p9999_ns,
                h.late_max_ns,
                h.late_over_period,
                h.cpus.clone()
            ),
            (9_200_000, 25_000_000, 3, vec![0])
        );
        assert_eq!(h.steal_pct_during_run, Some(0.25));
        let timeout = Duration::from_millis(20);
        assert_eq!(preflight::trips_per_hour(&j, timeout), Some(120.0));
        assert_eq!(
            preflight::verdict(&j, timeout, true),
            "this host paused 9.2 ms at p99.99 (max 25 ms) in 60.0 s; a 20-period (20 ms) \
             watchdog would trip about every 30 s"
        );
        let same_core = preflight::verdict(&j, timeout, false);
        assert!(
            same_core.contains("cannot trip the 20-period (20 ms) watchdog"),
            "{same_core}"
        );
    }
}
