//! The single-process measurements of `arm-bench run`: where allocations come from
//! (`alloc-probe`), the host's jitter (`jitter`), the in-process control-cycle compute
//! (`in-process`) and simulator throughput (`sim`). Each is one `arm-bench` process that
//! writes a typed result file ([`Measured`]).

use std::path::PathBuf;
use std::process::ExitStatus;
use std::time::{Duration, Instant};

use anyhow::Result;
use serde::de::DeserializeOwned;
use serde_json::json;

use super::host::{read_steal, steal_pct};
use super::procs::{log_tail, read_json, status_text, wait_all};
use super::state::Harness;
use crate::compute::{ComputeResult, SimResult};
use crate::jitter::JitterResult;
use crate::probe::ProbeResult;
use crate::report;
use crate::run::{names, Run};

/// One measurement process, finished.
struct Measured<T> {
    /// Its folder (log and result file).
    dir: PathBuf,
    /// Its log.
    log: PathBuf,
    /// The result it wrote, or why there is none.
    result: Result<T, String>,
    timed_out: bool,
    status: Vec<ExitStatus>,
    wall_s: f64,
    host_steal_pct: Option<f64>,
}

impl<T> Measured<T> {
    /// Whether every process exited successfully.
    fn exited_well(&self) -> bool {
        self.status.iter().all(ExitStatus::success)
    }

    /// "`what` failed (status, why): log tail".
    fn failure(&self, what: &str, lines: usize) -> String {
        let why = self.result.as_ref().err().map_or("", String::as_str);
        format!(
            "{what} failed ({}; {why}): {}",
            status_text(&self.status),
            log_tail(&self.log, lines)
        )
    }
}

/// Gaps above `t` ns (the meter counts the thresholds it was built with; for others the
/// next lower known threshold is used, which can only overcount).
fn gaps_over(j: &JitterResult, t: u64) -> u64 {
    j.gaps_over_ns
        .iter()
        .filter(|(k, _)| **k <= t)
        .max_by_key(|(k, _)| **k)
        .map_or(0, |(_, v)| *v)
}

impl Harness {
    /// Runs `arm-bench <args> --result <kind>/<kind>.json` in a new folder `kind` and reads
    /// its result.
    fn measure<T: DeserializeOwned>(
        &mut self,
        kind: &str,
        mut args: Vec<String>,
        timeout: Duration,
    ) -> Result<Measured<T>> {
        let dir = self.next_dir(kind)?;
        let result = dir.join(format!("{kind}.json"));
        let log = dir.join(format!("{kind}.log"));
        args.extend(["--result".into(), result.display().to_string()]);
        let child = self.spawn_self(&args, &log)?;
        let steal0 = read_steal();
        let t = Instant::now();
        let (timed_out, status) = wait_all(vec![child], timeout)?;
        Ok(Measured {
            wall_s: t.elapsed().as_secs_f64(),
            host_steal_pct: steal_pct(steal0, read_steal()),
            result: read_json(&result),
            dir,
            log,
            timed_out,
            status,
        })
    }

    /// Allocations per call of a cycle's operations (the report's `alloc_probe`).
    pub(super) fn alloc_probe(&mut self) -> Result<()> {
        let args = vec![
            "alloc-probe".into(),
            "--domain".into(),
            self.args.domain.clone(),
        ];
        let m = self.measure::<ProbeResult>("probe", args, Duration::from_secs(120))?;
        match &m.result {
            Ok(p) => eprintln!(
                "[{:>3}] alloc-probe: {} operations; timed_wait(100 µs) really took {}",
                self.idx,
                p.allocs_per_call.len(),
                p.timed_wait_actual
                    .get("100")
                    .map_or("?".into(), |t| format!("{:.0} µs", t.mean_us))
            ),
            Err(_) => {
                self.failures += 1;
                eprintln!("[{:>3}] {}", self.idx, m.failure("alloc-probe", 4));
                return Ok(());
            }
        }
        self.report.alloc_probe = m.result.ok();
        if !self.args.keep_work {
            let _ = std::fs::remove_dir_all(&m.dir);
        }
        Ok(())
    }

    /// The host-jitter meter on every core, one entry per loop rate.
    pub(super) fn jitter(&mut self, seconds: f64) -> Result<()> {
        let args = vec!["jitter".into(), "--seconds".into(), seconds.to_string()];
        let timeout = Duration::from_secs_f64(seconds + 60.0);
        let m = self.measure::<JitterResult>("jitter", args, timeout)?;
        let j = match &m.result {
            Ok(j) => j,
            Err(_) => {
                let mut run = Run::new(names::HOST_JITTER, "none", "all-cores", "meter");
                run.warnings.push(m.failure("jitter meter", 6));
                return self.push(run, &m.dir, false);
            }
        };
        for (i, rate) in self.args.rates.clone().into_iter().enumerate() {
            let run = jitter_entry(j, rate, seconds, i == 0, &m);
            eprintln!("[{:>3}] {}", self.idx, report::one_line(&run));
            self.report.runs.push(run);
        }
        if !m.timed_out && m.exited_well() && !self.args.keep_work {
            let _ = std::fs::remove_dir_all(&m.dir);
        }
        self.write(false)
    }

    /// The control cycle's compute for `n` links, in process.
    pub(super) fn in_process(&mut self, n: usize, cycles: u64) -> Result<()> {
        let args = [
            "in-process",
            "--n",
            &n.to_string(),
            "--cycles",
            &cycles.to_string(),
            "--cpu",
            "0",
        ]
        .map(String::from)
        .to_vec();
        let m = self.measure::<ComputeResult>("compute", args, Duration::from_secs(600))?;
        let mut run = Run::new(names::IN_PROCESS, "none", "core 0", "compute");
        run.n_links = Some(n);
        run.wall_s = m.wall_s;
        run.timed_out = m.timed_out;
        let ok = match &m.result {
            Ok(r) => {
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
                m.exited_well()
            }
            Err(_) => {
                run.warnings.push(m.failure("in-process measurement", 6));
                false
            }
        };
        self.push(run, &m.dir, ok)
    }

    /// The in-process simulator's throughput on the paper scenario.
    pub(super) fn sim(&mut self, cycles: u64) -> Result<()> {
        let args = ["sim", "--cycles", &cycles.to_string(), "--cpu", "0"]
            .map(String::from)
            .to_vec();
        let m = self.measure::<SimResult>("sim", args, Duration::from_secs(600))?;
        let mut run = Run::new(names::IN_PROCESS_SIM, "none", "core 0", "in-process");
        run.n_links = Some(2);
        run.wall_s = m.wall_s;
        run.timed_out = m.timed_out;
        let ok = match &m.result {
            Ok(r) => {
                run.cycles = r.cycles;
                run.cycles_per_s = Some(r.cycles_per_s);
                run.cpu_pct = Some(r.cost.cpu_pct);
                run.cpu_source = Some("getrusage(RUSAGE_SELF)".into());
                run.extra.insert("repeats".into(), json!(r.repeats));
                run.extra.insert(
                    "definition".into(),
                    json!("arm_control::sim::simulate_with on the paper scenario (records every cycle)"),
                );
                m.exited_well()
            }
            Err(_) => {
                run.warnings.push(m.failure("simulator run", 6));
                false
            }
        };
        self.push(run, &m.dir, ok)
    }
}

/// The host-jitter entry for loop rate `rate`: the gaps' percentiles, and as "deadline
/// misses" the gaps of a period or more per period spun. `first` carries the per-core detail.
fn jitter_entry<T>(j: &JitterResult, rate: f64, seconds: f64, first: bool, m: &Measured<T>) -> Run {
    let cores: Vec<String> = j.per_core.iter().map(|c| c.cpu.to_string()).collect();
    let mut run = Run::new(
        names::HOST_JITTER,
        "none",
        &format!("cores {}", cores.join(",")),
        "meter",
    );
    run.rate_hz = Some(rate);
    run.set_stats(&j.all);
    run.cycles = j.all.count;
    run.wall_s = m.wall_s;
    run.timed_out = m.timed_out;
    run.host_steal_pct = m.host_steal_pct;
    let periods = j.core_seconds * rate;
    let gaps_over_period = gaps_over(j, (1e9 / rate) as u64);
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
    run.extra
        .insert("gaps_over_100us".into(), json!(gaps_over(j, 100_000)));
    run.extra.insert(
        "stolen_pct".into(),
        json!(j
            .per_core
            .iter()
            .map(|c| (c.cpu.to_string(), c.stolen_pct))
            .collect::<std::collections::BTreeMap<_, _>>()),
    );
    if first {
        run.extra.insert("per_core".into(), json!(j.per_core));
    }
    run
}
