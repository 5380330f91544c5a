//! Several arms in one launch (`--arms K`, or `--arm FILE` per arm): each arm is a launch of
//! its own (this program again, one NDO setting at a time) in its own domain
//! (`<domain>0`, `<domain>1`, ...) with its own driver, estimator, controller, recorder and
//! results folder (`<out>/arm0`, ...). A fault in one arm (a dead controller, a safe stop)
//! is that arm's launch's business: the driver's watchdog stops that arm, and the others,
//! other processes in other domains, run on.
//!
//! What the arms share:
//! - **one tick grid** on `CLOCK_MONOTONIC`: every driver gets the same epoch (plus its
//!   arm's phase) and ticks at `epoch + k · period` (`arm-driver-* --epoch-ns`), so cycle k
//!   of every arm falls at the same instant (a coordinated move starts together). Arms on
//!   one core are spread over the period (`--tick-phase staggered`), so that their
//!   hand-offs do not queue behind each other;
//! - **the cores**: arm i runs all its processes on core `i mod cores` (the default
//!   placement of one arm, `same-core`, applied per arm), its recorder on another;
//! - **one host-jitter preflight** over both cores before the runs, in every arm's summary.
//!
//! Afterwards: one results table with a row group per arm, the paper's plots per arm, and
//! `<out>/arms.json` (the arms, their domains, cores, phases, and how each run ended), which
//! `arm-top --launch <out>` reads to show every arm.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use arm_control::config::Scenario;
use arm_ipc::launch::Placement;
use arm_ipc::{monotonic_ns, RunMode};
use arm_report::csv::read_run_csv;
use arm_report::summary::{read_summary, Summary};
use arm_report::table::{results_table_grouped, ArmGroup};
use arm_schema::{DriverSummary, Topology};
use serde::{Deserialize, Serialize};

use crate::args::{Args, TickPhase};

/// The launch's record of its arms (`<out>/arms.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ArmsFile {
    pub arms: Vec<ArmEntry>,
}

/// One arm of the launch.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ArmEntry {
    pub name: String,
    pub domain: String,
    /// The scenario file its processes read.
    pub config: PathBuf,
    /// Its results folder.
    pub out: PathBuf,
    /// The core its loop runs on (`None`: not pinned).
    pub core: Option<usize>,
    /// Its period \[ns\].
    pub period_ns: u64,
    /// Its ticks' offset on the shared grid \[ns\].
    pub phase_ns: u64,
    /// How its runs ended, in order.
    pub runs: Vec<ArmRun>,
}

/// How one arm's run of one NDO setting ended.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ArmRun {
    pub ndo: bool,
    /// Its launch's exit code (see `arm-launch --help`).
    pub exit_code: i32,
    /// Completed without a safe stop.
    pub completed: bool,
    /// What the run's summary says about a safe stop or a failure.
    pub detail: String,
    /// Periods its ticks ran behind the grid's numbering (0: on the grid).
    pub late_start_periods: Option<u64>,
    /// Its schedule against the grid at its last tick \[ns\].
    pub end_offset_ns: Option<i64>,
}

/// The file `arm-top --launch` and the benchmark read.
pub const ARMS_FILE: &str = "arms.json";
/// The preflight's measurement, handed to every arm.
const HOST_JITTER_FILE: &str = "host_jitter.json";

/// Runs every arm for every NDO setting; the exit code is the worst of the arms' (the
/// order of `arm-launch --help`: interrupted, failed, safe stop, clean).
pub fn run(args: &Args) -> Result<i32> {
    let topology = args.topology()?;
    let mut arms = plan(args)?;
    let host_jitter = preflight(args, &topology, &arms)?;
    write_arms(&args.out, &arms)?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("installing the Ctrl-C handler")?;
    }
    let driver_summary = topology.driver().summary.clone();
    for &ndo in args.ndo.settings() {
        // An arm whose launch failed or was interrupted sits out the later settings, as
        // one launch skips them; a safe stop does not (the processes are healthy).
        let active: Vec<usize> = (0..arms.len())
            .filter(|&i| {
                arms[i]
                    .runs
                    .iter()
                    .all(|r| !matches!(r.exit_code, 1 | 2 | 130))
            })
            .collect();
        if active.is_empty() || stop.load(Ordering::SeqCst) {
            break;
        }
        let epoch = monotonic_ns() + margin_ns(args, active.len());
        let mut children = Vec::new();
        for &i in &active {
            let child = spawn_arm(
                args,
                &topology,
                &arms[i],
                ndo,
                epoch,
                host_jitter.as_deref(),
            );
            children.push((i, child?));
        }
        for (i, code) in wait_all(children, &stop) {
            let dir = arms[i].out.join(setting_dir(ndo));
            let run = arm_run(ndo, code, &dir, &driver_summary);
            eprintln!(
                "arm-launch: arm {}: NDO {}: {} (log {})",
                arms[i].name,
                on_off(ndo),
                run.detail,
                dir.join(LAUNCH_LOG).display()
            );
            arms[i].runs.push(run);
        }
        write_arms(&args.out, &arms)?;
    }
    report(args, &arms);
    Ok(worst(
        arms.iter().flat_map(|a| a.runs.iter().map(|r| r.exit_code)),
    ))
}

/// Each arm's log of its launch, in its run's folder.
const LAUNCH_LOG: &str = "launch.log";

fn on_off(ndo: bool) -> &'static str {
    if ndo {
        "on"
    } else {
        "off"
    }
}

fn setting_dir(ndo: bool) -> &'static str {
    if ndo {
        "ndo_on"
    } else {
        "ndo_off"
    }
}

/// The arms: names, domains, scenario files (read and checked here, before anything runs),
/// folders, cores and phases.
fn plan(args: &Args) -> Result<Vec<ArmEntry>> {
    if args
        .placement
        .is_some_and(|p| !matches!(p, Placement::SameCore | Placement::None))
    {
        bail!(
            "with several arms, --placement is same-core (each arm's processes on one core, \
             the arms across the cores) or none"
        );
    }
    fs::create_dir_all(&args.out)
        .with_context(|| format!("creating --out {}", args.out.display()))?;
    let configs = configs(args)?;
    let cores: Vec<usize> = core_affinity::get_core_ids()
        .map(|c| c.iter().map(|c| c.id).collect())
        .filter(|c: &Vec<usize>| !c.is_empty())
        .unwrap_or_else(|| vec![0]);
    let pinned = args.placement != Some(Placement::None);
    let mut arms = Vec::new();
    for (i, config) in configs.into_iter().enumerate() {
        let scenario = Scenario::from_file(&config)
            .with_context(|| format!("arm {i}: config {}", config.display()))?;
        let domain = arm_ipc::parse_domain(&format!("{}{i}", args.domain))
            .map_err(|e| anyhow::anyhow!("arm {i}: domain: {e}"))?;
        arms.push(ArmEntry {
            name: format!("arm{i}"),
            domain,
            config: fs::canonicalize(&config).unwrap_or(config),
            out: args.out.join(format!("arm{i}")),
            core: pinned.then(|| cores[i % cores.len()]),
            period_ns: (scenario.dt() * 1e9).round() as u64,
            phase_ns: 0,
            runs: Vec::new(),
        });
    }
    if args.tick_phase == TickPhase::Staggered {
        stagger(&mut arms);
    }
    Ok(arms)
}

/// The scenario file of each arm: the `--arm` files, or `--arms K` copies of `--config` (the
/// built-in scenario written to `<out>/scenario.toml` without one).
fn configs(args: &Args) -> Result<Vec<PathBuf>> {
    if !args.arms_from.is_empty() {
        for f in &args.arms_from {
            if !f.is_file() {
                bail!("--arm {}: no such scenario file", f.display());
            }
        }
        return Ok(args.arms_from.clone());
    }
    let k = args.arms.unwrap_or(1) as usize;
    let config = match &args.config {
        Some(p) => p.clone(),
        None => {
            let p = args.out.join("scenario.toml");
            fs::write(&p, arm_control::config::PAPER_TWO_LINK_TOML)
                .with_context(|| format!("writing {}", p.display()))?;
            p
        }
    };
    Ok(vec![config; k])
}

/// Spreads the arms of each core evenly over their period: the j-th of m arms on a core
/// ticks j/m of a period after the grid's instants.
fn stagger(arms: &mut [ArmEntry]) {
    let cores: Vec<Option<usize>> = arms.iter().map(|a| a.core).collect();
    for i in 0..arms.len() {
        let same: Vec<usize> = (0..arms.len()).filter(|&j| cores[j] == cores[i]).collect();
        let j = same.iter().position(|&x| x == i).unwrap_or(0) as u64;
        let m = same.len().max(1) as u64;
        arms[i].phase_ns = arms[i].period_ns * j / m;
    }
}

/// The shared start's distance from the launch of the arms' processes: `--start-margin-s`,
/// else a second plus a quarter of one per arm (each arm designs its controller and
/// observer and starts four processes first, the arms side by side on two cores).
fn margin_ns(args: &Args, arms: usize) -> u64 {
    let s = args.start_margin_s.unwrap_or(1.0 + 0.25 * arms as f64);
    (s * 1e9) as u64
}

/// One host-jitter preflight over the cores of all arms, written for the arms to read.
fn preflight(args: &Args, topology: &Topology, arms: &[ArmEntry]) -> Result<Option<PathBuf>> {
    if args.mode != RunMode::Realtime || args.no_preflight {
        return Ok(None);
    }
    let scenario = Scenario::from_file(&arms[0].config)
        .with_context(|| format!("config {}", arms[0].config.display()))?;
    // Every core an arm uses: measured unpinned, which covers cores 0 and 1.
    let mut all = args.clone();
    all.placement = Some(Placement::None);
    let Some(j) = crate::preflight::run_preflight(&all, topology, &scenario) else {
        return Ok(None);
    };
    let path = args.out.join(HOST_JITTER_FILE);
    fs::write(&path, serde_json::to_vec_pretty(&j)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(Some(fs::canonicalize(&path).unwrap_or(path)))
}

fn write_arms(out: &Path, arms: &[ArmEntry]) -> Result<()> {
    let path = out.join(ARMS_FILE);
    let file = ArmsFile {
        arms: arms.to_vec(),
    };
    fs::write(&path, serde_json::to_vec_pretty(&file)?)
        .with_context(|| format!("writing {}", path.display()))
}

/// Options of this launch that are the launch of several arms' own, with whether each takes
/// a value: they are not passed on to the arms' launches, which get their own.
const FLEET_OPTIONS: [(&str, bool); 12] = [
    ("--arms", true),
    ("--arm", true),
    ("--config", true),
    ("--out", true),
    ("--domain", true),
    ("--ndo", true),
    ("--tick-phase", true),
    ("--start-margin-s", true),
    ("--placement", true),
    ("--preflight-s", true),
    ("--no-plots", false),
    ("--no-preflight", false),
];

/// This launch's command line without [`FLEET_OPTIONS`]: what every arm's launch shares.
fn shared_options(argv: &[String]) -> Vec<String> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < argv.len() {
        let a = &argv[i];
        // Options whose value may itself look like an option: passed on whole.
        if matches!(a.as_str(), "--driver-arg" | "--bridge-arg") {
            out.extend(argv[i..(i + 2).min(argv.len())].iter().cloned());
            i += 2;
            continue;
        }
        let (name, inline) = a
            .split_once('=')
            .map_or((a.as_str(), false), |(n, _)| (n, true));
        match FLEET_OPTIONS.iter().find(|(n, _)| *n == name) {
            Some((_, takes)) => i += if *takes && !inline { 2 } else { 1 },
            None => {
                out.push(a.clone());
                i += 1;
            }
        }
    }
    out
}

/// Starts arm `arm`'s launch of one NDO setting, its output in the run's `launch.log`.
fn spawn_arm(
    args: &Args,
    topology: &Topology,
    arm: &ArmEntry,
    ndo: bool,
    epoch: u64,
    host_jitter: Option<&Path>,
) -> Result<Child> {
    let argv: Vec<String> = std::env::args().skip(1).collect();
    let mut a = shared_options(&argv);
    a.extend([
        "--config".into(),
        arm.config.display().to_string(),
        "--out".into(),
        arm.out.display().to_string(),
        "--domain".into(),
        arm.domain.clone(),
        "--ndo".into(),
        on_off(ndo).into(),
        "--arm-name".into(),
        arm.name.clone(),
        "--no-plots".into(),
        "--no-preflight".into(),
    ]);
    if let Some(f) = host_jitter {
        a.extend(["--host-jitter-from".into(), f.display().to_string()]);
    }
    if args.mode == RunMode::Realtime {
        a.push(format!("--driver-arg=--epoch-ns={}", epoch + arm.phase_ns));
    }
    if let Some(c) = arm.core {
        for r in topology.roles() {
            a.extend(["--pin".into(), format!("{}={c}", r.name)]);
        }
    }
    let dir = arm.out.join(setting_dir(ndo));
    fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let log_path = dir.join(LAUNCH_LOG);
    let log =
        fs::File::create(&log_path).with_context(|| format!("creating {}", log_path.display()))?;
    // This very program, even if a rebuild replaced its file since it started.
    Command::new("/proc/self/exe")
        .args(a)
        .env(
            arm_ipc::parent::LAUNCHER_PID_ENV,
            std::process::id().to_string(),
        )
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting arm {}'s launch", arm.name))
}

/// Waits for every arm's launch; on Ctrl-C / SIGTERM asks each to stop (they flush their
/// logs and write what ran). Exit codes by arm index.
fn wait_all(mut children: Vec<(usize, Child)>, stop: &AtomicBool) -> Vec<(usize, i32)> {
    let mut done = Vec::new();
    let mut signalled = false;
    while !children.is_empty() {
        if stop.load(Ordering::SeqCst) && !signalled {
            signalled = true;
            for (_, c) in &children {
                let _ = nix::sys::signal::kill(
                    nix::unistd::Pid::from_raw(c.id() as i32),
                    nix::sys::signal::Signal::SIGINT,
                );
            }
        }
        let mut k = 0;
        while k < children.len() {
            match children[k].1.try_wait() {
                Ok(Some(st)) => {
                    let (i, _) = children.swap_remove(k);
                    done.push((i, exit_of(st)));
                }
                Ok(None) => k += 1,
                Err(_) => {
                    let (i, _) = children.swap_remove(k);
                    done.push((i, 1));
                }
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    done.sort_unstable();
    done
}

fn exit_of(st: std::process::ExitStatus) -> i32 {
    use std::os::unix::process::ExitStatusExt;
    st.code().unwrap_or_else(|| 128 + st.signal().unwrap_or(0))
}

/// How an arm's run ended, from its exit code and what it wrote into `dir`.
fn arm_run(ndo: bool, exit_code: i32, dir: &Path, driver_summary: &str) -> ArmRun {
    let summary = read_summary(&dir.join("summary.json")).ok();
    let grid = fs::read(dir.join(driver_summary))
        .ok()
        .and_then(|b| serde_json::from_slice::<DriverSummary>(&b).ok())
        .and_then(|d| d.tick_grid);
    let detail = match (&summary, exit_code) {
        (Some(s), _) if s.completed && exit_code == 0 => "completed".to_owned(),
        (Some(s), _) if s.safe_stop.is_some() => {
            let st = s
                .safe_stop
                .as_ref()
                .map(arm_report::summary::describe_safe_stop);
            format!("safe stop: {}", st.unwrap_or_default())
        }
        (Some(s), _) => format!(
            "exit {exit_code}: {}",
            s.warnings
                .first()
                .map_or("did not complete", String::as_str)
        ),
        (None, _) => format!("exit {exit_code}, no summary: see its launch.log"),
    };
    ArmRun {
        ndo,
        exit_code,
        completed: summary.as_ref().is_some_and(|s| s.completed) && exit_code == 0,
        detail,
        late_start_periods: grid.map(|g| g.late_start_periods),
        end_offset_ns: grid.map(|g| g.end_offset_ns),
    }
}

/// The worst exit code: interrupted, then failed (1, 2), then a safe stop (3), then clean.
fn worst(codes: impl Iterator<Item = i32>) -> i32 {
    let grade = |c: i32| match c {
        0 => 0,
        3 => 1,
        130 => 3,
        _ => 2,
    };
    codes.max_by_key(|&c| grade(c)).unwrap_or(0)
}

/// The results table with a row group per arm, the plots per arm, and a line per arm.
fn report(args: &Args, arms: &[ArmEntry]) {
    let mut groups = Vec::new();
    for a in arms {
        let summaries: Vec<Summary> = a
            .runs
            .iter()
            .filter_map(|r| read_summary(&a.out.join(setting_dir(r.ndo)).join("summary.json")).ok())
            .collect();
        if !args.no_plots {
            let runs: Vec<_> = a
                .runs
                .iter()
                .filter_map(|r| read_run_csv(&a.out.join(setting_dir(r.ndo)).join("run.csv")).ok())
                .collect();
            let with_runs: Vec<Summary> = summaries
                .iter()
                .filter(|s| runs.iter().any(|r| r.ndo == s.ndo))
                .cloned()
                .collect();
            crate::run::plot(&a.out, &runs, &with_runs);
        }
        groups.push(ArmGroup {
            name: a.name.clone(),
            heading: heading(a),
            rows: grid_rows(a),
            summaries,
        });
    }
    println!("{}", results_table_grouped(&groups));
    for a in arms {
        for r in &a.runs {
            eprintln!(
                "arm-launch: arm {} NDO {}: {}",
                a.name,
                on_off(r.ndo),
                r.detail
            );
        }
    }
}

/// What the table's heading row says about an arm: its domain, core and phase.
fn heading(a: &ArmEntry) -> String {
    let core = a
        .core
        .map_or("unpinned".to_owned(), |c| format!("core {c}"));
    format!(
        "domain {}, {core}, ticks {:.3} ms after the grid's",
        a.domain,
        a.phase_ns as f64 / 1e6
    )
}

/// Where each run's ticks fell on the shared grid.
fn grid_rows(a: &ArmEntry) -> Vec<[String; 3]> {
    a.runs
        .iter()
        .filter_map(|r| {
            let (late, off) = (r.late_start_periods?, r.end_offset_ns?);
            Some([
                "ticks on the shared grid: periods late at the start / offset at the end".into(),
                format!("NDO {}", on_off(r.ndo)),
                format!("{late} / {:+.1} µs", off as f64 / 1e3),
            ])
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(v: &[&str]) -> Vec<String> {
        v.iter().map(|x| (*x).to_owned()).collect()
    }

    #[test]
    fn the_arms_launches_get_the_shared_options_only() {
        let argv = s(&[
            "--arms",
            "4",
            "--mode",
            "realtime",
            "--out=o",
            "--config",
            "c.toml",
            "--no-plots",
            "--cycles",
            "100",
            "--driver-arg",
            "--out",
            "--driver-arg=--x",
            "--tick-phase",
            "aligned",
            "--domain",
            "d",
            "--ndo",
            "on",
        ]);
        assert_eq!(
            shared_options(&argv),
            s(&[
                "--mode",
                "realtime",
                "--cycles",
                "100",
                "--driver-arg",
                "--out",
                "--driver-arg=--x"
            ])
        );
    }

    fn arm(core: Option<usize>) -> ArmEntry {
        ArmEntry {
            name: String::new(),
            domain: String::new(),
            config: PathBuf::new(),
            out: PathBuf::new(),
            core,
            period_ns: 1_000_000,
            phase_ns: 0,
            runs: Vec::new(),
        }
    }

    #[test]
    fn arms_sharing_a_core_spread_over_the_period() {
        let mut arms: Vec<ArmEntry> = (0..5).map(|i| arm(Some(i % 2))).collect();
        stagger(&mut arms);
        let phases: Vec<u64> = arms.iter().map(|a| a.phase_ns).collect();
        // Core 0: arms 0, 2, 4 at thirds; core 1: arms 1, 3 at halves.
        assert_eq!(phases, [0, 0, 333_333, 500_000, 666_666]);
    }

    #[test]
    fn the_worst_exit_code_wins() {
        assert_eq!(worst([0, 0].into_iter()), 0);
        assert_eq!(worst([0, 3, 0].into_iter()), 3);
        assert_eq!(worst([3, 1, 0].into_iter()), 1);
        assert_eq!(worst([1, 130, 3].into_iter()), 130);
        assert_eq!(worst(std::iter::empty()), 0);
    }
}
