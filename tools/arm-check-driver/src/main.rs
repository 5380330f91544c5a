//! `arm-check-driver`: runs a driver against the checker's own estimator + controller and
//! reports PASS/FAIL per contract clause (a table on stdout, `--json FILE`). Exit status 0
//! only if every clause checked passed (with `--timing report`: every behavioural clause;
//! the timing clauses are then measured and reported only), 1 if one failed, 2 if the check
//! could not run.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use arm_check_driver::clauses::ClauseResult;
use arm_check_driver::record::SessionRecord;
use arm_check_driver::report::{passes, table, timing_note, Report};
use arm_check_driver::session::{run_session, DriverKind, Env, SessionSpec, ECAT_EMU, ROBOT_EMU};
use arm_check_driver::suite::{clause, evaluate, sessions, Clause, SuiteOptions, CLAUSES};
use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_ipc::{stop_requested, WaitConfig, WaitStrategy};
use clap::{Parser, ValueEnum};
use shared_types::CONTRACT_VERSION;

/// Driver conformance check: runs a driver process against this checker's estimator and
/// controller and reports PASS/FAIL per contract clause.
#[derive(Debug, Parser)]
#[command(name = "arm-check-driver", version)]
struct Args {
    /// Driver under test: `sim` (arm-driver-sim), `udp` (arm-driver-udp bridging to
    /// arm-robot-emu, which the checker starts), `ethercat` (arm-driver-ethercat on the
    /// emulated drives of arm-ecat-emu, which the checker starts in the network of
    /// `--ecat-net`), or the path of any executable that speaks
    /// the driver contract. It gets `--config --domain --log-dir --mode realtime --wait
    /// event --cycles N` and the --driver-arg values; SIGINT/SIGTERM go to its pid, so a
    /// wrapper script must `exec` the driver.
    #[arg(long, default_value = "sim", value_name = "sim|udp|ethercat|PATH")]
    driver: String,

    /// `--driver ethercat`: the name of the emulated bus's network (`scripts/ecat-net.sh up
    /// --name NAME`: the driver on ecm-NAME, the drives on ece-NAME in netns arm-ecat-NAME).
    #[arg(long, value_name = "NAME", default_value = "chk")]
    ecat_net: String,

    /// Directory of arm-driver-sim, arm-driver-udp and arm-robot-emu (default: this executable's).
    #[arg(long, value_name = "DIR")]
    bin_dir: Option<PathBuf>,

    /// Scenario (TOML) for the driver and the checker's controller (default: the paper's
    /// two-link scenario). Sessions about torque limits override `safety.over_limit`.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,

    /// Extra argument passed to the driver; repeat for several.
    #[arg(long = "driver-arg", value_name = "ARG", allow_hyphen_values = true)]
    driver_args: Vec<String>,

    /// Extra argument passed to the emulator (`--driver udp` or `ethercat`; e.g.
    /// `--robot-arg=--rt-priority --robot-arg=30` gives it a real-time clock); repeat for
    /// several.
    #[arg(long = "robot-arg", value_name = "ARG", allow_hyphen_values = true)]
    robot_args: Vec<String>,

    /// Also write the results as JSON to this file.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,

    /// Tick rate the driver must keep [Hz] (default: the scenario's `timing.rate_hz`).
    #[arg(long, value_name = "HZ")]
    expect_rate_hz: Option<f64>,

    /// How long the rate and jitter are measured [s].
    #[arg(long, value_name = "S", default_value_t = 2.0)]
    rate_window_s: f64,

    /// What the timing clauses (rate_and_jitter, rate_without_commands) count for. `judge`:
    /// the exit status, like every other clause. `report`: nothing; they are measured and
    /// reported, with the host's steal during their sessions, for a person to judge against
    /// the host's jitter (a VM's host that pauses a vCPU makes a period as long as the pause,
    /// however good the driver). The test suite uses `report`.
    #[arg(long, value_enum, default_value_t = Timing::Judge)]
    timing: Timing,

    /// Check only these clauses (comma-separated or repeated; see --list).
    #[arg(long, value_name = "CLAUSE", value_delimiter = ',')]
    only: Vec<String>,

    /// Directory for the sessions' configs and driver logs (kept). Default: a fresh
    /// directory under the system temp dir, removed when every clause passes.
    #[arg(long, value_name = "DIR")]
    work_dir: Option<PathBuf>,

    /// Keep the default work directory even when every clause passes.
    #[arg(long)]
    keep_logs: bool,

    /// How the checker waits for sensor samples.
    #[arg(long, value_enum, default_value_t = WaitStrategy::Futex)]
    wait: WaitStrategy,

    /// How long a driver may take to publish its first sample [s].
    #[arg(long, value_name = "S", default_value_t = 15.0)]
    connect_timeout_s: f64,

    /// List the clauses and exit.
    #[arg(long)]
    list: bool,
}

/// See `Args::timing`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Timing {
    /// The timing clauses count for the exit status.
    Judge,
    /// The timing clauses are measured and reported only.
    Report,
}

fn main() {
    let args = Args::parse();
    if args.list {
        for c in CLAUSES {
            let kind = if c.timing { "timing" } else { "behaviour" };
            println!("{:<32} {kind:<10} {}", c.name, c.what);
        }
        return;
    }
    match run(args) {
        Ok(true) => {}
        Ok(false) => std::process::exit(1),
        Err(e) => {
            eprintln!("arm-check-driver: error: {e:#}");
            std::process::exit(2);
        }
    }
}

fn executable_dir() -> Result<PathBuf> {
    std::env::current_exe()
        .context("locating this executable")?
        .parent()
        .map(Path::to_path_buf)
        .context("locating this executable's directory")
}

fn run(args: Args) -> Result<bool> {
    let t0 = Instant::now();
    let selected = select(&args.only)?;
    let scenario = Scenario::load(args.config.as_deref()).context("loading the scenario")?;
    let design = Design::new(&scenario).context("designing the checker's observer and LQR")?;
    let expect_rate_hz = args.expect_rate_hz.unwrap_or(scenario.timing.rate_hz);
    if !(expect_rate_hz.is_finite() && expect_rate_hz > 0.0) {
        bail!("--expect-rate-hz must be a positive number");
    }
    if !(args.rate_window_s.is_finite() && args.rate_window_s >= 0.05) {
        bail!("--rate-window-s must be at least 0.05");
    }
    let opts = SuiteOptions {
        expect_rate_hz,
        rate_window_s: args.rate_window_s,
    };
    let (env, owned_work_dir) = environment(&args)?;
    let exe = env.driver.executable(&env.bin_dir);
    let work_dir = env.work_dir.clone();
    eprintln!(
        "arm-check-driver: checking {} ({}) at {expect_rate_hz} Hz; logs in {}",
        args.driver,
        exe.display(),
        work_dir.display()
    );
    let records = run_sessions(&env, &design, sessions(&scenario, &selected, &opts))?;

    let results = evaluate(&selected, &records, &opts);
    let timing_judged = args.timing == Timing::Judge;
    let ok = passes(&results, timing_judged);
    let passed = results.iter().filter(|r| r.pass).count();
    let all_pass = passed == results.len() && !results.is_empty();
    print_results(&results, &records, timing_judged, t0, all_pass, &work_dir);
    if let Some(path) = &args.json {
        let report = Report {
            driver: args.driver.clone(),
            driver_executable: exe.display().to_string(),
            driver_args: args.driver_args.clone(),
            robot_args: args.robot_args.clone(),
            config: args.config.as_ref().map(|p| p.display().to_string()),
            expected_rate_hz: expect_rate_hz,
            contract_version: CONTRACT_VERSION,
            all_pass,
            behaviour_pass: results.iter().all(|r| r.timing || r.pass),
            timing_judged,
            passed,
            failed: results.len() - passed,
            wall_s: t0.elapsed().as_secs_f64(),
            work_dir: work_dir.display().to_string(),
            clauses: results,
            sessions: &records,
        };
        let text = serde_json::to_string_pretty(&report).context("serialising the report")?;
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    if all_pass && owned_work_dir && !args.keep_logs {
        let _ = std::fs::remove_dir_all(&work_dir);
    }
    Ok(ok)
}

/// The clauses `--only` names (all without it), in report order whatever the order given.
fn select(only: &[String]) -> Result<Vec<&'static Clause>> {
    let mut v = Vec::new();
    for name in only {
        let names: Vec<&str> = CLAUSES.iter().map(|c| c.name).collect();
        let c = clause(name)
            .with_context(|| format!("unknown clause {name:?}; clauses: {}", names.join(", ")))?;
        v.push(c);
    }
    Ok(CLAUSES
        .iter()
        .filter(|c| only.is_empty() || v.contains(c))
        .collect())
}

/// What the sessions share, with the driver's (and emulator's) executables checked and the
/// work directory created; and whether that directory is the checker's own (removed after an
/// all-pass run).
fn environment(args: &Args) -> Result<(Env, bool)> {
    let bin_dir = match &args.bin_dir {
        Some(d) => d.clone(),
        None => executable_dir()?,
    };
    let driver = DriverKind::parse(&args.driver, &args.ecat_net);
    let mut needed = vec![driver.executable(&bin_dir)];
    match &driver {
        DriverKind::Udp => needed.push(bin_dir.join(ROBOT_EMU)),
        DriverKind::Ethercat(_) => needed.push(bin_dir.join(ECAT_EMU)),
        _ => {}
    }
    if let Some(p) = needed.iter().find(|p| !p.is_file()) {
        bail!(
            "{} not found (build it, e.g. `cargo build --release --bins`, or pass --bin-dir \
             / --driver PATH)",
            p.display()
        );
    }
    let (work_dir, owned_work_dir) = match &args.work_dir {
        Some(d) => (d.clone(), false),
        None => (
            std::env::temp_dir().join(format!("arm-check-driver-{}", std::process::id())),
            true,
        ),
    };
    std::fs::create_dir_all(&work_dir)
        .with_context(|| format!("creating {}", work_dir.display()))?;
    let env = Env {
        driver,
        bin_dir,
        driver_args: args.driver_args.clone(),
        robot_args: args.robot_args.clone(),
        work_dir,
        tag: format!("chk{}", std::process::id()),
        wait: WaitConfig {
            strategy: args.wait,
            ..WaitConfig::default()
        },
        connect_timeout: Duration::from_secs_f64(args.connect_timeout_s.max(0.1)),
        exit_timeout: Duration::from_secs(5),
    };
    Ok((env, owned_work_dir))
}

/// Runs the sessions one after the other, a line on stderr each; stops on SIGINT/SIGTERM.
fn run_sessions(env: &Env, design: &Design, specs: Vec<SessionSpec>) -> Result<Vec<SessionRecord>> {
    let interrupted = || format!("interrupted; logs in {}", env.work_dir.display());
    let mut records = Vec::new();
    for spec in specs {
        if stop_requested() {
            bail!(interrupted());
        }
        let name = spec.name;
        let rec = run_session(env, design, spec);
        eprintln!(
            "arm-check-driver: session {name:<10} {:>6} samples, {:>6} commands, {:>5.2} s{}",
            rec.samples.len(),
            rec.sent.len(),
            rec.wall_s,
            rec.error
                .as_ref()
                .map_or(String::new(), |e| format!("  ERROR: {e}"))
        );
        records.push(rec);
    }
    if stop_requested() {
        bail!(interrupted());
    }
    Ok(records)
}

/// The clause table, the note on the timing clauses and the closing line, on stdout.
fn print_results(
    results: &[ClauseResult],
    records: &[SessionRecord],
    timing_judged: bool,
    t0: Instant,
    all_pass: bool,
    work_dir: &Path,
) {
    let passed = results.iter().filter(|r| r.pass).count();
    print!("{}", table(results));
    print!("{}", timing_note(results, records, timing_judged));
    let timing_failed: Vec<&str> = results
        .iter()
        .filter(|r| r.timing && !r.pass)
        .map(|r| r.name)
        .collect();
    println!(
        "\n{passed}/{} clauses passed ({:.1} s){}{}",
        results.len(),
        t0.elapsed().as_secs_f64(),
        if !timing_judged && !timing_failed.is_empty() {
            format!(
                "; timing clauses not judged (--timing report): {}",
                timing_failed.join(", ")
            )
        } else {
            String::new()
        },
        if all_pass {
            String::new()
        } else {
            format!("; driver logs in {}", work_dir.display())
        }
    );
}
