//! The real stack in `arm-launch run`s: one scenario file and launch per entry, read back
//! from the launcher's `summary.json` (as [`arm_report::summary::Summary`]), the plant's
//! `plant_summary.json` (as [`arm_schema::DriverSummary`]) and `timing.csv`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitStatus;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use arm_ipc::WaitStrategy;
use arm_report::summary::Summary;
use arm_schema::{DriverSummary, LatencySummary, LoopCost};
use nix::sys::resource::UsageWho;
use serde_json::{json, Value};

use super::host::{read_steal, steal_pct};
use super::procs::{log_tail, read_json, spawn, status_text, wait_all};
use super::settings::strategy_name;
use super::state::Harness;
use crate::compute::loop_scenario;
use crate::meter::cpu_seconds;
use crate::run::{names, Run};
use crate::topology::{self, Placement};

/// One closed-loop configuration.
#[derive(Debug, Clone, Copy)]
pub(super) struct LoopRun {
    pub wait: WaitStrategy,
    pub placement: Placement,
    pub rate: f64,
    pub n: usize,
    pub cycles: u64,
    pub lockstep: bool,
    /// The onlooker step: (pair, with the recorder and `arm-top` attached).
    pub watched: Option<(u32, bool)>,
    /// The A/B step: leave wait strategy, placement and spin window to the launcher, so that
    /// each build runs its own default.
    pub launcher_defaults: bool,
}

impl LoopRun {
    fn mode(&self) -> &'static str {
        if self.lockstep {
            "lockstep"
        } else {
            "realtime"
        }
    }
}

impl Harness {
    /// A realtime closed loop of n = 2.
    pub(super) fn loop_at(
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
            launcher_defaults: false,
        })
    }

    /// The real stack through arm-launch.
    pub(super) fn closed_loop(&mut self, c: LoopRun) -> Result<()> {
        let dir = self.next_dir(if c.lockstep { "lockstep" } else { "loop" })?;
        let args = self.launch_args(&c, &dir)?;
        let expected_s = if c.lockstep {
            c.cycles as f64 / 2000.0
        } else {
            c.cycles as f64 / c.rate
        };
        let timeout = Duration::from_secs_f64(2.0 * expected_s + 60.0);
        let steal0 = read_steal();
        let cpu0 = cpu_seconds(UsageWho::RUSAGE_CHILDREN);
        let t = Instant::now();
        let log = dir.join("launch.log");
        let child = spawn(&self.bin_dir.join(topology::LAUNCHER), &args, &log)?;
        let monitor = match c.watched {
            Some((_, true)) => Some(self.attach_monitor()),
            _ => None,
        };
        let (timed_out, status) = wait_all(vec![child], timeout)?;
        let monitor = monitor.map(|m| m.and_then(|session| detach_monitor(&session)));
        let wall = t.elapsed().as_secs_f64();
        let cpu_children = cpu_seconds(UsageWho::RUSAGE_CHILDREN) - cpu0;
        let mut run = self.loop_entry(&c);
        if let Some((pair, watched)) = c.watched {
            run.name = if watched {
                names::LOOP_WATCHED
            } else {
                names::LOOP_ALONE
            }
            .to_owned();
            run.pair = Some(pair);
            run.extra.insert("recorder".into(), json!(watched));
            match monitor {
                Some(Ok(())) => {
                    run.extra.insert("monitor".into(), json!(true));
                }
                Some(Err(why)) => {
                    run.extra.insert("monitor".into(), json!(false));
                    run.warnings
                        .push(format!("arm-top was not attached: {why}"));
                }
                None => {
                    run.extra.insert("monitor".into(), json!(false));
                }
            }
        }
        run.wall_s = wall;
        run.timed_out = timed_out;
        run.host_steal_pct = steal_pct(steal0, read_steal());
        let out = dir.join("out").join(topology::RUN_SUBDIR);
        let exited_well = status.iter().all(ExitStatus::success);
        let ok = match read_json::<Summary>(&out.join(topology::SUMMARY)) {
            Ok(v) => {
                fill_from_summary(&mut run, &v, c.lockstep, wall, cpu_children);
                plant_cycles(&mut run, &out, c.lockstep);
                if !c.lockstep {
                    strict_misses(&mut run, &out.join(topology::TIMING_CSV), c.rate);
                }
                exited_well && !timed_out
            }
            Err(why) => {
                run.warnings.push(format!(
                    "arm-launch wrote no summary ({}; {why}): {}",
                    status_text(&status),
                    log_tail(&log, 8)
                ));
                false
            }
        };
        if !exited_well {
            run.warnings
                .push(format!("arm-launch exited with {}", status_text(&status)));
        }
        self.push(run, &dir, ok)
    }

    /// Writes the scenario of `c` into `dir` and returns the launcher's arguments.
    fn launch_args(&self, c: &LoopRun, dir: &Path) -> Result<Vec<String>> {
        let mut args: Vec<String> = Vec::new();
        if !c.launcher_defaults {
            let mut sc = loop_scenario(c.n);
            sc.timing.rate_hz = c.rate;
            sc.timing.duration_s = c.cycles as f64 / c.rate;
            sc.safety.command_timeout_periods = (c.rate as u32).max(2);
            let cfg: PathBuf = dir.join("scenario.toml");
            std::fs::write(
                &cfg,
                toml::to_string(&sc).context("serialising the scenario")?,
            )?;
            args.extend(["--config".to_owned(), cfg.display().to_string()]);
        } else if let Some(cfg) = &self.config {
            args.extend(["--config".to_owned(), cfg.display().to_string()]);
        }
        Ok(args
            .into_iter()
            .chain(
                [
                    "--out",
                    &dir.join("out").display().to_string(),
                    "--ndo",
                    "on",
                    "--no-plots",
                    "--cycles",
                    &c.cycles.to_string(),
                    "--mode",
                    c.mode(),
                    "--domain",
                    &self.args.domain,
                ]
                .map(String::from),
            )
            .chain(
                (!c.launcher_defaults)
                    .then(|| {
                        [
                            "--wait",
                            &strategy_name(c.wait),
                            "--spin-us",
                            &self.args.spin_us.to_string(),
                            "--placement",
                            c.placement.name(),
                        ]
                        .map(String::from)
                    })
                    .into_iter()
                    .flatten(),
            )
            // The loop alone, except in the onlooker step's watched runs.
            .chain((!matches!(c.watched, Some((_, true)))).then(|| "--no-record".to_owned()))
            .collect())
    }

    /// Starts `arm-top` on the run's domain in a detached tmux session (it needs a
    /// terminal); the session's name.
    fn attach_monitor(&self) -> Result<String, String> {
        let session = format!("{}-top", self.args.domain);
        let top = self.bin_dir.join(topology::MONITOR);
        let st = std::process::Command::new("tmux")
            .args(["new-session", "-d", "-s", &session, "-x", "120", "-y", "45"])
            .arg(format!("{} --domain {}", top.display(), self.args.domain))
            .status()
            .map_err(|e| format!("starting tmux: {e} (scripts/setup.sh installs it)"))?;
        if st.success() {
            Ok(session)
        } else {
            Err(format!("tmux new-session exited with {st}"))
        }
    }

    /// The entry of `c` before its figures are in.
    fn loop_entry(&self, c: &LoopRun) -> Run {
        let name = if c.lockstep {
            names::LOCKSTEP
        } else {
            names::LOOP
        };
        let mut run = Run::new(name, &strategy_name(c.wait), c.placement.name(), c.mode());
        run.rate_hz = Some(c.rate);
        run.n_links = Some(c.n);
        run.default = if c.lockstep {
            self.default.is_lockstep(c.wait, c.placement)
        } else {
            self.default.is(c.wait, c.placement)
        };
        if c.wait == WaitStrategy::SpinBlock {
            run.extra.insert("spin_us".into(), json!(self.args.spin_us));
        }
        if c.launcher_defaults {
            // Each build's own default, which need not be this build's.
            run.strategy = "launcher-default".into();
            run.placement = "launcher-default".into();
            run.default = true;
        }
        run.extra.insert("cycles_requested".into(), json!(c.cycles));
        let rt = if c.lockstep {
            0
        } else {
            self.default.rt_for(c.wait)
        };
        run.extra.insert("rt_priority".into(), json!(rt));
        run
    }
}

/// Detaches the monitor: `q` to `arm-top`, then the session goes. Err if `arm-top` was no
/// longer running (it failed during the run).
fn detach_monitor(session: &str) -> Result<(), String> {
    let tmux = |args: &[&str]| std::process::Command::new("tmux").args(args).output();
    let alive = tmux(&["list-panes", "-t", session, "-F", "#{pane_current_command}"])
        .map(|o| String::from_utf8_lossy(&o.stdout).contains("arm-top"))
        .unwrap_or(false);
    let _ = tmux(&["send-keys", "-t", session, "q"]);
    std::thread::sleep(Duration::from_millis(300));
    let _ = tmux(&["kill-session", "-t", session]);
    if alive {
        Ok(())
    } else {
        Err("arm-top was not running at the end of the run".into())
    }
}

/// Sets the deadline misses of a loop entry and their ratios over `cycles`.
fn set_misses(run: &mut Run, misses: Option<u64>, host: Option<u64>, cycles: u64) {
    run.deadline_misses = misses;
    run.deadline_misses_host = host;
    if cycles > 0 {
        run.deadline_miss_ratio = misses.map(|m| m as f64 / cycles as f64);
        run.deadline_miss_ratio_excl_host = misses
            .zip(host)
            .map(|(m, h)| m.saturating_sub(h) as f64 / cycles as f64);
    }
}

/// `summary.json` counts the cycles logged to the driver's CSV; the driver's own count
/// includes rows its CSV writer had to drop: that one is the entry's.
fn plant_cycles(run: &mut Run, out: &Path, lockstep: bool) {
    let path = topology::DRIVER_SUMMARIES
        .iter()
        .map(|f| out.join(f))
        .find(|p| p.exists())
        .unwrap_or_else(|| out.join(topology::DRIVER_SUMMARIES[0]));
    match read_json::<DriverSummary>(&path) {
        Ok(p) if p.cycles > run.cycles => {
            run.extra.insert("cycles_logged".into(), json!(run.cycles));
            run.cycles = p.cycles;
            if !lockstep && run.deadline_misses.is_some() {
                set_misses(run, run.deadline_misses, run.deadline_misses_host, p.cycles);
            }
        }
        Ok(_) => {}
        // A missing one is in summary.json's warnings already.
        Err(why) if path.exists() => run.warnings.push(why),
        Err(_) => {}
    }
}

/// Answers taken after their deadline, from `timing.csv`, and the strict miss ratio.
fn strict_misses(run: &mut Run, timing: &Path, rate: f64) {
    let Some(late) = answers_after_period(timing, 1e9 / rate) else {
        return;
    };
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

/// Fills a closed-loop entry from the launcher's `summary.json`.
fn fill_from_summary(run: &mut Run, v: &Summary, lockstep: bool, wall: f64, cpu_children: f64) {
    run.cycles = v.cycles;
    let no_latency = BTreeMap::new();
    let lat = v.latency_ns.as_ref().unwrap_or(&no_latency);
    fill_latency(run, lat);
    if !lockstep {
        set_misses(run, v.deadline_misses, v.deadline_misses_host, v.cycles);
    }
    let tick_late = lat.get(topology::TICK_LATE).copied();
    run.extra.insert(
        "tick_late_ns".into(),
        tick_late.map_or(Value::Null, |s| json!(s)),
    );
    run.extra
        .insert("lost_samples".into(), json!(v.lost_samples));
    let no_processes = BTreeMap::new();
    let procs = v.processes.as_ref().unwrap_or(&no_processes);
    fill_cpu(run, procs, wall, cpu_children);
    if lockstep && v.cycles > 0 {
        fill_throughput(run, driver_cost(procs), wall);
    }
    if let Some(ss) = &v.safe_stop {
        let ss = serde_json::to_value(ss).unwrap_or_default();
        run.warnings.push(format!("safe stop: {ss}"));
    }
    for w in v.warnings.iter().take(5) {
        run.warnings.push(w.chars().take(300).collect());
    }
}

/// The loop's percentiles, the hops and the two stages' compute times.
fn fill_latency(run: &mut Run, lat: &BTreeMap<String, LatencySummary>) {
    if let Some(s) = lat.get(topology::LOOP_LATENCY) {
        run.set_stats(s);
    }
    for k in topology::HOPS {
        if let Some(s) = lat.get(k) {
            run.hops.insert(k.to_owned(), *s);
        }
    }
    for (k, name) in topology::COMPUTE {
        if let Some(s) = lat.get(k) {
            run.compute.insert(name.to_owned(), *s);
        }
    }
}

/// CPU and allocations per process; the entry's CPU is their sum, or, if a process did not
/// report, the launch's whole CPU time over its wall time.
fn fill_cpu(run: &mut Run, procs: &BTreeMap<String, LoopCost>, wall: f64, cpu_children: f64) {
    let mut all_cpu = Some(0.0);
    for p in topology::PROCESSES {
        let cost = if p == topology::PROCESSES[0] {
            driver_cost(procs)
        } else {
            procs.get(p)
        };
        let Some(cost) = cost else {
            all_cpu = None;
            run.allocs_per_cycle.insert(p.to_owned(), None);
            continue;
        };
        run.cpu_pct_by_process.insert(p.to_owned(), cost.cpu_pct);
        all_cpu = all_cpu.map(|a| a + cost.cpu_pct);
        run.allocs_per_cycle.insert(
            p.to_owned(),
            cost.alloc_counting.then_some(cost.allocs_per_cycle),
        );
        run.extra
            .insert(format!("allocs_in_loop_{p}"), json!(cost.allocs_in_loop));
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
}

/// The driver's cost, under its name before or after the driver rename.
fn driver_cost(procs: &BTreeMap<String, LoopCost>) -> Option<&LoopCost> {
    topology::DRIVER_ALIASES.iter().find_map(|k| procs.get(*k))
}

/// Lockstep cycles per second, over the plant's loop (or, without it, the whole launch).
fn fill_throughput(run: &mut Run, plant: Option<&LoopCost>, wall: f64) {
    match plant.map(|p| p.wall_s).filter(|w| *w > 0.0) {
        Some(w) => {
            run.cycles_per_s = Some(run.cycles as f64 / w);
            run.extra.insert(
                "cycles_per_s_source".into(),
                json!("processes.plant.wall_s"),
            );
        }
        None => {
            run.cycles_per_s = Some(run.cycles as f64 / wall);
            run.extra.insert(
                "cycles_per_s_source".into(),
                json!(
                    "whole arm-launch wall time (start-up and log merge included): a lower bound"
                ),
            );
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
