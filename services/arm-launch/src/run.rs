//! The launcher's sequence: the scenario and its design, the preflight, one run per NDO
//! setting (three processes, or the in-process simulator), each written to
//! `<out>/ndo_on|ndo_off/` (`run.csv`, `summary.json`), then the plots and the results table.

use std::fs;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_control::goal::GOAL_PARAM;
use arm_control::motion::Tracking;
use arm_control::record::RunRecord;
use arm_control::sim::simulate_tracking;
use arm_ipc::preflight::HostJitter;
use arm_ipc::{CpuTimes, RunMode};
use arm_record::RecordCounts;
use arm_report::csv::write_run_csv;
use arm_report::plots::{plot_runs_marked, SafeStopMark, SafeStops};
use arm_report::replay::replay;
use arm_report::summary::{write_summary, DesignInfo, GoalEventRecord, Summary, TrackingSummary};
use arm_report::table::results_table;
use arm_schema::Topology;

use crate::args::Args;
use crate::lock::{lock_domain, DomainLock};
use crate::merge::{merge, Merged};
use crate::outcome::{exit_code, run_end, withhold_unless_clean, RunEnd};
use crate::preflight::{host_figures, run_preflight};
use crate::script::ParamScript;
use crate::supervise::{remove_idle_domain_leftovers, supervise, RECORDING_FILE};

/// What every run of one launch shares.
struct Launch {
    args: Args,
    scenario: Scenario,
    /// The scenario file the services read.
    config_path: PathBuf,
    /// The loop's processes (`--topology`, or the default loop).
    topology: Topology,
    design: Design,
    info: DesignInfo,
    /// Set by Ctrl-C / SIGTERM.
    stop: Arc<AtomicBool>,
    /// The preflight's measurement (real-time runs with the preflight on).
    jitter: Option<HostJitter>,
    /// `--param-script`, validated.
    script: Option<ParamScript>,
    /// The domain, ours for the launch (none for `--in-process`, which uses no domain).
    _lock: Option<DomainLock>,
    /// The gain is outside the sampled loop's window, allowed by the scenario: for the summary.
    gain_warning: Option<String>,
    /// The scenario's motion as the stages plan it (`None` without `[motion]`).
    tracking: Option<Arc<Tracking>>,
}

/// One NDO setting's result.
enum Setting {
    /// A run to write: its record, summary (boxed: it is large) and how it ended.
    Ran(RunRecord, Box<Summary>, RunEnd),
    /// The processes failed and left nothing to merge.
    NoResults(RunEnd),
}

/// Runs every NDO setting of `args`; the exit code (see `EXIT_CODES`).
pub fn run(args: Args) -> Result<i32> {
    let launch = Launch::new(args)?;
    let mut runs: Vec<RunRecord> = Vec::new();
    let mut summaries = Vec::new();
    let mut ends: Vec<RunEnd> = Vec::new();
    for &ndo in launch.args.ndo.settings() {
        let dir = launch.args.out.join(if ndo { "ndo_on" } else { "ndo_off" });
        fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let (run, summary, end) = match launch.setting(&dir, ndo)? {
            Setting::Ran(run, summary, end) => (run, *summary, end),
            Setting::NoResults(end) => {
                ends.push(end);
                return Ok(exit_code(&ends));
            }
        };
        ends.push(end);
        let (csv, json) = (dir.join("run.csv"), dir.join("summary.json"));
        write_run_csv(&csv, &run).with_context(|| format!("writing {}", csv.display()))?;
        write_summary(&json, &summary).with_context(|| format!("writing {}", json.display()))?;
        eprintln!(
            "arm-launch: {} cycles with NDO {} → {}",
            run.records.len(),
            if ndo { "on" } else { "off" },
            dir.display()
        );
        runs.push(run);
        summaries.push(summary);
        if end.stops_the_sequence() {
            break;
        }
    }
    if !launch.args.no_plots {
        plot(&launch.args.out, &runs, &summaries);
    }
    println!("{}", results_table(&summaries));
    let code = exit_code(&ends);
    report_safe_stops(&summaries, code);
    Ok(code)
}

impl Launch {
    /// Reads the scenario (or writes the built-in one to `<out>/scenario.toml` for the
    /// services), designs controller, observer and NDO, installs the Ctrl-C handler and runs
    /// the preflight.
    fn new(args: Args) -> Result<Self> {
        let (scenario, config_path) = match &args.config {
            Some(p) => (
                Scenario::from_file(p).with_context(|| format!("config {}", p.display()))?,
                p.clone(),
            ),
            None => {
                let p = args.out.join("scenario.toml");
                fs::create_dir_all(&args.out)
                    .with_context(|| format!("creating --out {}", args.out.display()))?;
                fs::write(&p, arm_control::config::PAPER_TWO_LINK_TOML)
                    .with_context(|| format!("writing {}", p.display()))?;
                (Scenario::paper_two_link(), p)
            }
        };
        let design = Design::new(&scenario).context("designing controller, observer and NDO")?;
        // Planned here too, before anything starts: a goal the stages would refuse is the
        // scenario's error, and the summary judges the run against the same plan.
        let tracking = Tracking::of_scenario(&scenario, &design)
            .with_context(|| format!("config {}", config_path.display()))?
            .map(Arc::new);
        let topology = args.topology()?;
        // One launch per domain, taken before anything of the domain is touched; then what
        // a launch that was killed left behind (its processes are gone: the lock says so).
        let lock = if args.in_process {
            None
        } else {
            let l = lock_domain(&args.domain)?;
            let removed = remove_idle_domain_leftovers(&args.domain);
            if removed > 0 {
                eprintln!(
                    "arm-launch: removed {removed} file(s) an earlier run of domain `{}` left \
                     behind",
                    args.domain
                );
            }
            Some(l)
        };
        for w in &design.warnings {
            eprintln!("arm-launch: warning: {w}");
        }
        // The gain against the sampled loop's window, as a live change is checked.
        let gain_warning = arm_control::live::scenario_window(&scenario, &design)
            .map_err(|e| anyhow::anyhow!("config {}: {e}", config_path.display()))?;
        if let Some(w) = &gain_warning {
            eprintln!("arm-launch: warning: {w}");
        }
        let info = DesignInfo::from(&design);
        let script = match &args.param_script {
            Some(p) if args.in_process => bail!(
                "--param-script {} needs the processes (it talks to them over arm/params), \
                 not --in-process",
                p.display()
            ),
            Some(p) => Some(ParamScript::load(
                p,
                &scenario,
                args.cycles.unwrap_or_else(|| scenario.cycles()),
            )?),
            None => None,
        };
        let stop = Arc::new(AtomicBool::new(false));
        {
            let stop = stop.clone();
            ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
                .context("installing the Ctrl-C handler")?;
        }
        // Once, before the first real-time run: lockstep and in-process runs have no deadlines.
        let jitter = if let Some(f) = &args.host_jitter_from {
            // One arm of several: the launch measured the host for all of them.
            Some(read_host_jitter(f)?)
        } else if !args.in_process
            && args.mode == RunMode::Realtime
            && !args.no_preflight
            && !stop.load(Ordering::SeqCst)
        {
            run_preflight(&args, &topology, &scenario)
        } else {
            None
        };
        Ok(Self {
            args,
            scenario,
            config_path,
            topology,
            design,
            info,
            stop,
            jitter,
            script,
            _lock: lock,
            gain_warning,
            tracking,
        })
    }

    /// The run of one NDO setting, its logs in `dir`.
    fn setting(&self, dir: &std::path::Path, ndo: bool) -> Result<Setting> {
        let setting = if self.args.in_process {
            let run = simulate_tracking(&self.scenario, &self.design, self.tracking.clone(), ndo);
            let mut s = Summary::from_run(&run, &self.scenario.name, &self.info);
            s.mode = Some("in-process".into());
            s.warnings.extend(self.gain_warning.clone());
            Setting::Ran(run, Box::new(s), RunEnd::Clean)
        } else {
            self.processes(dir, ndo)?
        };
        Ok(self.with_tracking(setting))
    }

    /// A completed run with motion: its tracking and goal results, and its steady-state
    /// error taken about the last goal (where the arm ends), not the start's set point.
    fn with_tracking(&self, setting: Setting) -> Setting {
        let Some(t) = &self.tracking else {
            return setting;
        };
        let Setting::Ran(run, mut s, end) = setting else {
            return setting;
        };
        if s.completed {
            let live: Vec<(u64, String)> = s
                .param_changes
                .iter()
                .filter(|c| c.name == GOAL_PARAM)
                .map(|c| (c.cycle, c.value.clone()))
                .collect();
            let r = replay(&run, t, &self.scenario, &live);
            s.tracking = TrackingSummary::of(&run, &r, goal_changes(&s));
            if let Some(last) = r.tracking.goals().last() {
                s.set_setpoint(&run, &last.planned.goal);
            }
        }
        Setting::Ran(run, s, end)
    }

    /// Three processes for one NDO setting, supervised, then merged.
    fn processes(&self, dir: &std::path::Path, ndo: bool) -> Result<Setting> {
        // A file of the domain that another user made or controls: refused before start.
        arm_ipc::check_domain_files(&self.args.domain)?;
        // A previous run's logs must not be taken for this one's.
        let roles = self.topology.roles();
        let logs = roles
            .iter()
            .flat_map(|r| [r.log.as_str(), r.summary.as_str()]);
        for f in logs.chain([
            RECORDING_FILE,
            arm_record::COUNTS_FILE,
            crate::merge::PARAMS_CSV,
        ]) {
            let _ = fs::remove_file(dir.join(f));
        }
        let before = CpuTimes::now();
        let ended = supervise(
            &self.args,
            &self.topology,
            &self.config_path,
            dir,
            ndo,
            self.script.as_ref(),
            &self.stop,
        )?;
        let outcome = ended.failure;
        remove_idle_domain_leftovers(&self.args.domain);
        let steal = before
            .zip(CpuTimes::now())
            .and_then(|(a, b)| a.steal_pct(b));
        let failed = outcome.as_ref().map(|_| {
            if self.stop.load(Ordering::SeqCst) {
                RunEnd::Interrupted
            } else {
                RunEnd::Failed
            }
        });
        if let Some(msg) = &outcome {
            eprintln!("arm-launch: {msg}");
        }
        let merged = merge(
            self.args.mode,
            &self.topology,
            &self.scenario,
            &self.info,
            dir,
            ndo,
        );
        let Merged {
            run,
            summary: mut s,
            driver_done,
        } = match (merged, failed) {
            (Ok(m), _) => m,
            (Err(e), Some(end)) => {
                eprintln!("arm-launch: no results for this run: {e:#}");
                return Ok(Setting::NoResults(end));
            }
            (Err(e), None) => return Err(e),
        };
        s.host = self.jitter.as_ref().map(|j| host_figures(j, steal));
        // A dead or stopped stage is a fault of the loop: the driver's safe stop for it is
        // how the run ended (exit 3), not a failure of the launch.
        let failed = match failed {
            Some(RunEnd::Failed) if ended.peer_failed && s.safe_stop.is_some() => {
                Some(RunEnd::SafeStop)
            }
            f => f,
        };
        let end = run_end(failed, &s, &driver_done);
        if let Some(msg) = &outcome {
            s.warnings.push(msg.clone());
        }
        if let Some(note) = ended.peer_note {
            s.warnings.push(note);
        }
        if let Some(note) = ended.onlookers {
            // The bridge only looks on: its end is reported, never the run's failure.
            eprintln!("arm-launch: {}", note.lines().next().unwrap_or(""));
            s.warnings.push(format!("onlooker: {note}"));
        }
        s.warnings.extend(self.gain_warning.clone());
        if !self.args.no_record {
            if let Some(w) = recording_warning(dir, ended.recorder) {
                eprintln!("arm-launch: {w}");
                s.warnings.push(w);
            }
        }
        withhold_unless_clean(&mut s, end, driver_done, outcome.as_deref());
        Ok(Setting::Ran(run, Box::new(s), end))
    }
}

/// What the summary should say about the recording in `dir`: the recorder's trouble, or
/// samples absent from `run.mcap` (`None`: complete).
fn recording_warning(dir: &std::path::Path, trouble: Option<String>) -> Option<String> {
    if let Some(t) = trouble {
        return Some(format!("recording: {t}"));
    }
    let path = dir.join(arm_record::COUNTS_FILE);
    let counts: RecordCounts = match fs::read(&path)
        .map_err(anyhow::Error::from)
        .and_then(|b| serde_json::from_slice(&b).map_err(anyhow::Error::from))
    {
        Ok(v) => v,
        Err(e) => return Some(format!("recording: no counts in {}: {e:#}", path.display())),
    };
    let missing: u64 = counts.missing.iter().sum();
    eprintln!(
        "arm-launch: {}: {} sensor samples, {} estimates, {} commands, {} events, {missing} \
         absent; the recorder took {:.1} % of a core",
        dir.join(RECORDING_FILE).display(),
        counts.sensor,
        counts.estimate,
        counts.command,
        counts.events,
        counts.cpu_pct
    );
    (missing > 0).then(|| {
        format!(
            "recording: {missing} sample(s) absent from {} (the events channel says where)",
            dir.join(RECORDING_FILE).display()
        )
    })
}

/// The host jitter a launch of several arms measured for them (`--host-jitter-from`).
fn read_host_jitter(path: &std::path::Path) -> Result<HostJitter> {
    let text = fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_slice(&text).with_context(|| format!("parsing {}", path.display()))
}

/// The paper's figures of the runs into `<out>/plots`, a safe stop marked where a run had one.
pub fn plot(out: &std::path::Path, runs: &[RunRecord], summaries: &[Summary]) {
    let on = runs.iter().find(|r| r.ndo);
    let off = runs.iter().find(|r| !r.ndo);
    let mut stops = SafeStops::default();
    for (r, s) in runs.iter().zip(summaries) {
        let mark = s.safe_stop.as_ref().map(|st| SafeStopMark::new(r, st));
        if r.ndo {
            stops.on = mark;
        } else {
            stops.off = mark;
        }
    }
    if runs.iter().any(|r| !r.records.is_empty()) {
        let dir = out.join("plots");
        match plot_runs_marked(&dir, on, off, &stops) {
            Ok(files) => eprintln!("arm-launch: {} plots in {}", files.len(), dir.display()),
            Err(e) => eprintln!("arm-launch: plots not written: {e}"),
        }
    }
}

/// One line per run that ended in the safe state (and the exit code 3 if that is it).
fn report_safe_stops(summaries: &[Summary], code: i32) {
    for s in summaries {
        if let Some(st) = &s.safe_stop {
            let tail = if code == 3 { " — exit 3" } else { "" };
            eprintln!(
                "arm-launch: run ndo_{} ended in the safe state ({} at cycle {}){tail}",
                if s.ndo { "on" } else { "off" },
                st.fault,
                st.cycle
            );
        }
    }
}

/// The live goals' accepted, declined and refused events of a run's summary.
fn goal_changes(s: &Summary) -> Vec<GoalEventRecord> {
    let accepted = s
        .param_changes
        .iter()
        .filter(|c| c.name == GOAL_PARAM)
        .map(|c| GoalEventRecord {
            cycle: Some(c.cycle),
            event: "accepted".into(),
            goal: None,
            detail: format!("{} (epoch {})", c.value, c.epoch),
        });
    let declined = s
        .param_unapplied
        .iter()
        .filter(|c| c.name == GOAL_PARAM)
        .map(|c| GoalEventRecord {
            cycle: Some(c.at_cycle),
            event: "declined".into(),
            goal: None,
            detail: format!("{}: {}", c.value, c.reason),
        });
    let refused = s
        .param_refused
        .iter()
        .filter(|c| c.name == GOAL_PARAM)
        .map(|c| GoalEventRecord {
            cycle: c.cycle,
            event: "refused".into(),
            goal: None,
            detail: format!("{}: {}", c.value, c.reason),
        });
    accepted.chain(declined).chain(refused).collect()
}
