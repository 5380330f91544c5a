//! After a run: the three processes' CSV logs merged into the run record and `timing.csv`,
//! and their summary files (`driver_summary.json` as [`DriverSummary`], the stages' as
//! [`StageSummary`]) into the run's [`Summary`]. A missing or unreadable summary file is a
//! warning in `summary.json` (and, for the driver's, an incomplete run), never a 0.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::fs;
use std::path::Path;

use anyhow::{bail, Context, Result};
use arm_control::config::Scenario;
use arm_control::live::{parse_angles, LiveParam};
use arm_control::record::{CycleRecord, RunRecord};
use arm_ipc::csv_row::read_log;
use arm_ipc::RunMode;
use arm_report::summary::{DesignInfo, Summary};
use arm_schema::{DriverSummary, ParamChangeRecord, StageSummary, StopReason, Topology};
use serde::de::DeserializeOwned;

use crate::args::value_name;
use crate::supervise::log_tail;

/// One run, merged.
#[derive(Debug)]
pub struct Merged {
    /// Every cycle the driver logged, with the estimator's answer where it gave one.
    pub run: RunRecord,
    /// The run's `summary.json`.
    pub summary: Summary,
    /// Whether the driver finished its run (`Err`: why not).
    pub driver_done: Result<(), String>,
}

/// Merges the process logs in `dir` into the run record, `timing.csv` and the summary.
pub fn merge(
    mode: RunMode,
    topology: &Topology,
    s: &Scenario,
    info: &DesignInfo,
    dir: &Path,
    ndo: bool,
) -> Result<Merged> {
    let logs = Logs::read(dir, topology)?;
    let (records, timing) = logs.merge(s.n())?;
    fs::write(dir.join("timing.csv"), timing).context("writing timing.csv")?;
    let run = RunRecord {
        n: s.n(),
        rate_hz: s.timing.rate_hz,
        ndo,
        reference: s.motion.is_some(),
        records,
    };
    let mut summary = Summary::from_run(&run, &s.name, info);
    summary.mode = Some(value_name(&mode));
    let driver_done = add_process_summaries(&mut summary, dir, topology);
    follow_live_setpoint(&mut summary, &run);
    if !summary.param_changes.is_empty() {
        fs::write(dir.join(PARAMS_CSV), params_csv(&summary.param_changes))
            .context("writing params.csv")?;
    }
    if run.records.is_empty() {
        bail_if_empty(dir, &topology.driver().name)?;
    }
    Ok(Merged {
        run,
        summary,
        driver_done,
    })
}

/// A CSV log: its header and rows.
type Log = (Vec<String>, Vec<Vec<f64>>);

/// The three per-cycle logs of one run (a stage's missing log reads as empty).
struct Logs {
    driver: Log,
    estimator: Log,
    controller: Log,
}

/// Where the driver log's column groups start.
struct DriverCols {
    /// `qL1`: q_L, q_a, dq_L, dq_a follow, n each.
    state: usize,
    /// `f_L1`: f_L then f_a.
    f: usize,
    /// `u1`.
    u: usize,
    /// `lat_pe_ns`: the four latencies.
    lat: usize,
    /// `flags`.
    flags: usize,
}

impl Logs {
    /// The driver's, the estimator's and the controller's logs, by the names `topology`
    /// gives them (`run.csv` is made of these three; other stages' logs stay their own).
    fn read(dir: &Path, topology: &Topology) -> Result<Self> {
        let log_of = |name: &str| {
            topology
                .role(name)
                .map(|r| dir.join(&r.log))
                .with_context(|| {
                    format!("the topology has no role {name:?}, whose log run.csv is made of")
                })
        };
        let driver_log = dir.join(&topology.driver().log);
        let driver = if driver_log.exists() {
            read_log(&driver_log).with_context(|| format!("reading {}", driver_log.display()))?
        } else {
            (Vec::new(), Vec::new())
        };
        Ok(Self {
            driver,
            estimator: read_log(&log_of("estimator")?).unwrap_or_default(),
            controller: read_log(&log_of("controller")?).unwrap_or_default(),
        })
    }

    /// One record per driver row and the text of `timing.csv`.
    fn merge(&self, n: usize) -> Result<(Vec<CycleRecord>, String)> {
        let mut timing = String::from(
            "seq,lat_pe_ns,lat_ec_ns,lat_cp_ns,loop_ns,est_compute_ns,ctl_compute_ns,flags\n",
        );
        let (ph, prows) = &self.driver;
        if prows.is_empty() {
            return Ok((Vec::new(), timing));
        }
        let cols = DriverCols {
            state: col(ph, "qL1")?,
            f: col(ph, "f_L1")?,
            u: col(ph, "u1")?,
            lat: col(ph, "lat_pe_ns")?,
            flags: col(ph, "flags")?,
        };
        let (eh, erows) = &self.estimator;
        let (ch, crows) = &self.controller;
        let ecol = opt_col(eh, "dqL_hat1")?;
        let est_compute = opt_col(eh, "compute_ns")?;
        let ctl_compute = opt_col(ch, "compute_ns")?;
        let ctl_qd = opt_col(ch, "qd1")?;
        let est = by_seq(erows);
        let ctl = by_seq(crows);
        let mut records = Vec::with_capacity(prows.len());
        for p in prows {
            let seq = p[0] as u64;
            let e = est.get(&seq).copied();
            let mut r = record(p, &cols, e.map(|e| &e[ecol..]), n);
            match ctl.get(&seq) {
                Some(c) => r.qd[..n].copy_from_slice(&c[ctl_qd..ctl_qd + n]),
                None => r.qd[..n].fill(f64::NAN),
            }
            records.push(r);
            let ec = e.map_or(-1.0, |e| e[est_compute]);
            let cc = ctl.get(&seq).map_or(-1.0, |c| c[ctl_compute]);
            let l = &p[cols.lat..cols.lat + 4];
            let _ = writeln!(
                timing,
                "{seq},{},{},{},{},{ec},{cc},{}",
                l[0], l[1], l[2], l[3], p[cols.flags]
            );
        }
        Ok((records, timing))
    }
}

/// The rows of a stage's log by the sequence number they answer (the last row wins).
fn by_seq(rows: &[Vec<f64>]) -> HashMap<u64, &Vec<f64>> {
    rows.iter().map(|r| (r[0] as u64, r)).collect()
}

/// The record of driver row `p`, with the estimator's row `est` from its `dqL_hat1` column
/// on (`None`: the estimator never answered this sample).
fn record(p: &[f64], c: &DriverCols, est: Option<&[f64]>, n: usize) -> CycleRecord {
    let mut r = CycleRecord {
        seq: p[0] as u64,
        t: p[1],
        ..CycleRecord::default()
    };
    let s = c.state;
    r.q_l[..n].copy_from_slice(&p[s..s + n]);
    r.q_a[..n].copy_from_slice(&p[s + n..s + 2 * n]);
    r.dq_l[..n].copy_from_slice(&p[s + 2 * n..s + 3 * n]);
    r.dq_a[..n].copy_from_slice(&p[s + 3 * n..s + 4 * n]);
    r.f_l[..n].copy_from_slice(&p[c.f..c.f + n]);
    r.f_a[..n].copy_from_slice(&p[c.f + n..c.f + 2 * n]);
    r.u[..n].copy_from_slice(&p[c.u..c.u + n]);
    match est {
        Some(e) => {
            r.dq_l_hat[..n].copy_from_slice(&e[..n]);
            r.dq_a_hat[..n].copy_from_slice(&e[n..2 * n]);
            r.fhat_l[..n].copy_from_slice(&e[2 * n..3 * n]);
            r.fhat_a[..n].copy_from_slice(&e[3 * n..4 * n]);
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
    r
}

fn col(header: &[String], name: &str) -> Result<usize> {
    header
        .iter()
        .position(|h| h == name)
        .with_context(|| format!("log column {name} missing"))
}

/// [`col`] of a log that may be empty (then 0: it has no rows to index).
fn opt_col(header: &[String], name: &str) -> Result<usize> {
    if header.is_empty() {
        Ok(0)
    } else {
        col(header, name)
    }
}

/// Reads `dir/name` as `T`: `Ok(None)` if there is no such file, `Err(why)` if it cannot be
/// read or does not parse as `T`.
fn read_summary_file<T: DeserializeOwned>(dir: &Path, name: &str) -> Result<Option<T>, String> {
    let text = match fs::read_to_string(dir.join(name)) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(format!("{name} unreadable: {e}")),
    };
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| format!("{name} does not parse: {e}"))
}

/// Adds the figures of the processes' summary files in `dir` to `summary`: latency, CPU,
/// lost samples, deadline misses, safe stop. Returns whether the driver finished its run.
fn add_process_summaries(
    summary: &mut Summary,
    dir: &Path,
    topology: &Topology,
) -> Result<(), String> {
    summary.latency_ns = Some(Default::default());
    summary.processes = Some(Default::default());
    summary.lost_samples = Some(0);
    summary.invalid_inputs = Some(Default::default());
    let driver_file = &topology.driver().summary;
    let driver_done = match read_summary_file::<DriverSummary>(dir, driver_file) {
        Ok(Some(p)) => add_driver(summary, p),
        Ok(None) => {
            summary
                .warnings
                .push(format!("{driver_file} missing: the driver did not finish"));
            Err(format!("{driver_file} missing"))
        }
        Err(why) => {
            summary.warnings.push(format!("{why}: no driver figures"));
            Err(why)
        }
    };
    let mut changes = Vec::new();
    let mut unapplied = Vec::new();
    let mut refused = Vec::new();
    for stage in topology.stages() {
        let file = &stage.summary;
        match read_summary_file::<StageSummary>(dir, file) {
            Ok(Some(st)) => {
                changes.push(st.param_changes.clone());
                unapplied.push(st.param_unapplied.clone());
                refused.push(st.param_refused.clone());
                add_stage(summary, &stage.name, file, st);
            }
            Ok(None) => summary
                .warnings
                .push(format!("{file} missing: that process did not finish")),
            Err(why) => summary
                .warnings
                .push(format!("{why}: no {} figures", stage.name)),
        }
    }
    add_param_changes(summary, &changes);
    // Both stages refuse alike; the estimator's list (the first stage) says it.
    summary.param_refused = refused.into_iter().next().unwrap_or_default();
    if let Some(i) = summary.invalid_inputs.filter(|i| i.any()) {
        summary
            .warnings
            .push(format!("invalid inputs: {}", i.describe()));
    }
    add_unapplied(summary, &unapplied);
    driver_done
}

/// Changes committed but never applied: the estimator's list (it decides the cycle) and any
/// the controller alone holds, each with a warning.
fn add_unapplied(summary: &mut Summary, per_stage: &[Vec<arm_schema::UnappliedChangeRecord>]) {
    let mut all: Vec<arm_schema::UnappliedChangeRecord> = Vec::new();
    for c in per_stage.iter().flatten() {
        if !all.iter().any(|a| a.epoch == c.epoch) {
            all.push(c.clone());
        }
    }
    for c in &all {
        summary.warnings.push(format!(
            "live change {} = {} (epoch {}) for cycle {} was committed but not applied: {}",
            c.name, c.value, c.epoch, c.at_cycle, c.reason
        ));
    }
    summary.param_unapplied = all;
}

/// The run's live parameter changes in `summary.json`: the estimator's (it decides the
/// cycle), with a warning if the controller did not switch at the same cycles.
fn add_param_changes(summary: &mut Summary, per_stage: &[Vec<ParamChangeRecord>]) {
    let Some(first) = per_stage.first() else {
        return;
    };
    summary.param_changes = first.clone();
    let at = |v: &[ParamChangeRecord]| v.iter().map(|c| (c.epoch, c.cycle)).collect::<Vec<_>>();
    if let Some(other) = per_stage.get(1) {
        if at(first) != at(other) {
            summary.warnings.push(format!(
                "parameter changes (epoch, cycle): estimator {:?}, controller {:?}: the \
                 stages did not switch together",
                at(first),
                at(other)
            ));
        }
    }
}

/// After a live `lqr.setpoint_rad` change the arm is regulated to the new setpoint, so the
/// steady-state error is taken from the last one. (The stages accepted it, so it parses; if
/// it did not, the configured setpoint stays, with a warning.)
fn follow_live_setpoint(summary: &mut Summary, run: &RunRecord) {
    let name = LiveParam::LqrSetpoint.name();
    let Some(last) = summary.param_changes.iter().rev().find(|c| c.name == name) else {
        return;
    };
    match parse_angles(&last.value).filter(|q| q.len() == run.n) {
        Some(q) => summary.set_setpoint(run, &q),
        None => {
            let w = format!(
                "{name} = {:?} (epoch {}) is not {} link angles: the steady-state error is \
                 taken from the configured setpoint",
                last.value, last.epoch, run.n
            );
            summary.warnings.push(w);
        }
    }
}

/// The changes' file in a run's folder.
pub const PARAMS_CSV: &str = "params.csv";

/// `params.csv`: one row per change, values quoted (a setpoint has commas).
fn params_csv(changes: &[ParamChangeRecord]) -> String {
    let mut out = String::from("epoch,cycle,t,name,value,previous\n");
    for c in changes {
        let _ = writeln!(
            out,
            "{},{},{},{},\"{}\",\"{}\"",
            c.epoch, c.cycle, c.sim_time_s, c.name, c.value, c.previous
        );
    }
    out
}

/// The driver's part of the summary; `Err` when it stopped before completing its run.
fn add_driver(summary: &mut Summary, p: DriverSummary) -> Result<(), String> {
    summary
        .latency_ns
        .get_or_insert_default()
        .extend(p.latency_ns);
    summary.deadline_misses = Some(p.deadline_misses);
    summary.deadline_misses_host = Some(p.deadline_misses_host);
    if !p.has_truth {
        // A hardware driver does not know the disturbance: no estimation error to report.
        summary.ndo_rms_error.fill(f64::NAN);
        summary
            .warnings
            .push("the driver reports no true disturbance: ndo_rms_error is null".into());
    }
    summary
        .processes
        .get_or_insert_default()
        .insert("driver".to_owned(), p.process);
    if !p.driver_counters.is_empty() {
        summary.driver_counters = Some(p.driver_counters);
    }
    *summary.lost_samples.get_or_insert(0) += p.lost_commands;
    let invalid = summary.invalid_inputs.get_or_insert_default();
    invalid.sensor_readings = p.invalid_readings;
    invalid.flagged_commands = p.flagged_commands;
    summary.safe_stop = p.safe_stop;
    match p.stop_reason {
        StopReason::Completed => Ok(()),
        r => Err(format!("the driver stopped: {r}")),
    }
}

/// A stage's part of the summary: its compute time as `latency_ns["<role>_compute"]`, its
/// CPU, its lost samples, its invalid inputs.
fn add_stage(summary: &mut Summary, role: &str, file: &str, st: StageSummary) {
    if st.role != role {
        summary
            .warnings
            .push(format!("{file} was written by the {}", st.role));
    }
    summary
        .latency_ns
        .get_or_insert_default()
        .insert(format!("{role}_compute"), st.compute_ns);
    summary
        .processes
        .get_or_insert_default()
        .insert(role.to_owned(), st.process);
    *summary.lost_samples.get_or_insert(0) += st.lost_samples;
    let invalid = summary.invalid_inputs.get_or_insert_default();
    match role {
        "estimator" => invalid.estimator = st.invalid_inputs,
        "controller" => invalid.controller = st.invalid_inputs,
        _ => invalid.other_stages += st.invalid_inputs,
    }
}

/// An empty run is an error if the driver said why (its log's tail).
fn bail_if_empty(dir: &Path, driver: &str) -> Result<()> {
    let tail = log_tail(&dir.join(format!("{driver}.log")), 6);
    if tail.trim().is_empty() {
        return Ok(());
    }
    bail!(
        "no cycles were logged in {}; driver log:\n{tail}",
        dir.display()
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use arm_driver::DriverRow;
    use arm_schema::Role;
    use arm_schema::{Fault, LatencySummary, LoopCost, SafeStop};
    use arm_stage::records::{ControllerRow, EstimatorRow};
    use std::collections::BTreeMap;

    fn cost(cpu_pct: f64) -> LoopCost {
        LoopCost {
            cpu_pct,
            cpu_s: 0.5,
            wall_s: 2.0,
            allocs_in_loop: 4,
            loop_thread_allocs: 3,
            allocs_per_cycle: 1.0,
            allocs_in_iceoryx2_loan: 3,
            own_allocs_per_cycle: 0.0,
            alloc_counting: true,
        }
    }

    fn lat(p50_ns: u64) -> LatencySummary {
        LatencySummary {
            p50_ns,
            max_ns: 2 * p50_ns,
            count: 3,
            ..Default::default()
        }
    }

    fn driver_summary() -> DriverSummary {
        DriverSummary {
            cycles: 3,
            deadline_misses: 2,
            deadline_misses_host: 1,
            lost_commands: 5,
            latency_ns: BTreeMap::from([("loop".into(), lat(80_000))]),
            process: cost(10.0),
            has_truth: true,
            ..DriverSummary::empty("sim", 1)
        }
    }

    fn stage_summary(role: Role, lost: u64) -> StageSummary {
        StageSummary {
            role: role.as_str().to_owned(),
            cycles: 3,
            lost_samples: lost,
            refused_inputs: 0,
            send_failures: 0,
            invalid_inputs: 0,
            compute_ns: lat(if role == Role::Estimator { 4000 } else { 6000 }),
            log_dropped: 0,
            stop_reason: StopReason::DriverFinished,
            stop_detail: String::new(),
            samples_without_wakeup: 0,
            counters: BTreeMap::new(),
            process: cost(if role == Role::Estimator { 20.0 } else { 30.0 }),
            param_changes: Vec::new(),
            param_unapplied: Vec::new(),
            param_refused: Vec::new(),
        }
    }

    fn write_json<T: serde::Serialize>(dir: &Path, name: &str, v: &T) {
        fs::write(dir.join(name), serde_json::to_string_pretty(v).unwrap()).unwrap();
    }

    /// Three driver rows (seq 0..3), the estimator answering 0 and 2, the controller all.
    fn write_logs(dir: &Path, n: usize) {
        let mut driver = DriverRow::header(n) + "\n";
        for k in 0..3u64 {
            let mut r = DriverRow::zeroed(n);
            r.seq = k;
            r.t = k as f64 * 1e-3;
            for (i, x) in r.x[..4 * n].iter_mut().enumerate() {
                *x = k as f64 + i as f64 / 10.0;
            }
            r.f[..2 * n].fill(0.5);
            r.u[..n].fill(-1.25);
            r.cmd_seq = k;
            r.flags = if k == 1 {
                DriverRow::FLAG_DEADLINE_MISS
            } else {
                0
            };
            r.latency_ns = [1, 2, 3, 10 + k];
            DriverRow::format(&r, &mut driver);
            driver.push('\n');
        }
        fs::write(dir.join("driver.csv"), driver).unwrap();
        let mut est = EstimatorRow::header(n) + "\n";
        for k in [0u64, 2] {
            let r = EstimatorRow {
                n: n as u32,
                seq: k,
                dq_hat: [0.25; 2 * shared_types::MAX_LINKS],
                f_hat: [0.75; 2 * shared_types::MAX_LINKS],
                compute_ns: 400 + k,
                invalid: 0,
            };
            EstimatorRow::format(&r, &mut est);
            est.push('\n');
        }
        fs::write(dir.join("estimator.csv"), est).unwrap();
        let mut ctl = ControllerRow::header(n) + "\n";
        for k in 0..3u64 {
            let r = ControllerRow {
                n: n as u32,
                seq: k,
                u: [-1.25; shared_types::MAX_LINKS],
                u_c: [-1.0; shared_types::MAX_LINKS],
                qd: [0.5; shared_types::MAX_LINKS],
                compute_ns: 600 + k,
            };
            ControllerRow::format(&r, &mut ctl);
            ctl.push('\n');
        }
        fs::write(dir.join("controller.csv"), ctl).unwrap();
    }

    fn merged(dir: &Path) -> Merged {
        let s = Scenario::paper_two_link();
        merge(
            RunMode::Lockstep,
            &Topology::default_loop(),
            &s,
            &DesignInfo::default(),
            dir,
            true,
        )
        .unwrap()
    }

    fn change(epoch: u32, name: &str, value: &str) -> ParamChangeRecord {
        ParamChangeRecord {
            epoch,
            cycle: 10 * u64::from(epoch),
            sim_time_s: f64::from(epoch),
            name: name.into(),
            value: value.into(),
            previous: String::new(),
        }
    }

    #[test]
    fn the_steady_state_error_follows_the_last_live_setpoint() {
        // The arm holds (0.2, 0.3) for the last 10 s.
        let records = (0..100)
            .map(|k| {
                let mut r = CycleRecord {
                    seq: k,
                    t: k as f64 * 0.1,
                    ..CycleRecord::default()
                };
                r.q_l[..2].copy_from_slice(&[0.2, 0.3]);
                r
            })
            .collect();
        let run = RunRecord {
            n: 2,
            rate_hz: 10.0,
            ndo: true,
            reference: false,
            records,
        };
        let design = DesignInfo {
            setpoint_rad: vec![0.0, 0.0],
            ..DesignInfo::default()
        };
        let mut s = Summary::from_run(&run, "x", &design);
        assert!((s.steady_state_error_rad[1] - 0.3).abs() < 1e-15);
        // No setpoint change: nothing moves.
        s.param_changes = vec![change(1, "ndo.c", "30")];
        follow_live_setpoint(&mut s, &run);
        assert_eq!(s.setpoint_rad, [0.0, 0.0]);
        // The last setpoint change counts, later changes of other parameters do not.
        s.param_changes.extend([
            change(2, "lqr.setpoint_rad", "0.1,0"),
            change(3, "lqr.setpoint_rad", "0.2,0.3"),
            change(4, "ndo.compensation", "off"),
        ]);
        follow_live_setpoint(&mut s, &run);
        assert_eq!(s.setpoint_rad, [0.2, 0.3]);
        assert_eq!(s.steady_state_error_rad, [0.0, 0.0]);
        // A value that is not one angle per link changes nothing, with a warning.
        s.param_changes.push(change(5, "lqr.setpoint_rad", "0.2"));
        follow_live_setpoint(&mut s, &run);
        assert_eq!(s.setpoint_rad, [0.2, 0.3]);
        assert!(
            s.warnings.last().unwrap().contains("is not 2 link angles"),
            "{:?}",
            s.warnings
        );
    }

    #[test]
    fn logs_and_typed_summaries_merge_into_the_run_and_its_summary() {
        let d = tempfile::tempdir().unwrap();
        write_logs(d.path(), 2);
        write_json(d.path(), "driver_summary.json", &driver_summary());
        write_json(
            d.path(),
            "estimator_summary.json",
            &stage_summary(Role::Estimator, 1),
        );
        write_json(
            d.path(),
            "controller_summary.json",
            &stage_summary(Role::Controller, 2),
        );
        let m = merged(d.path());
        assert_eq!(m.driver_done, Ok(()));
        let recs = &m.run.records;
        assert_eq!(recs.len(), 3);
        assert_eq!(
            (recs[2].seq, recs[2].t, recs[2].q_l[1], recs[2].dq_a[1]),
            (2, 2e-3, 2.1, 2.7)
        );
        assert_eq!((recs[1].f_a[1], recs[1].u[0]), (0.5, -1.25));
        assert_eq!((recs[0].dq_l_hat[0], recs[2].fhat_a[1]), (0.25, 0.75));
        // Seq 1 was never answered by the estimator: NaN, not 0.
        assert!(recs[1].dq_l_hat[0].is_nan() && recs[1].fhat_a[1].is_nan());
        let timing = fs::read_to_string(d.path().join("timing.csv")).unwrap();
        let lines: Vec<&str> = timing.lines().collect();
        assert_eq!(
            lines,
            [
                "seq,lat_pe_ns,lat_ec_ns,lat_cp_ns,loop_ns,est_compute_ns,ctl_compute_ns,flags",
                "0,1,2,3,10,400,600,0",
                "1,1,2,3,11,-1,601,1",
                "2,1,2,3,12,402,602,0",
            ]
        );
        let s = &m.summary;
        assert_eq!(s.mode.as_deref(), Some("lockstep"));
        assert_eq!(s.lost_samples, Some(5 + 1 + 2));
        assert_eq!(
            (s.deadline_misses, s.deadline_misses_host),
            (Some(2), Some(1))
        );
        let l = s.latency_ns.as_ref().unwrap();
        assert_eq!(l["loop"], lat(80_000));
        assert_eq!(l["estimator_compute"].p50_ns, 4000);
        assert_eq!(l["controller_compute"].max_ns, 12_000);
        let p = s.processes.as_ref().unwrap();
        assert_eq!(
            (
                p["driver"].cpu_pct,
                p["estimator"].cpu_pct,
                p["controller"].cpu_pct
            ),
            (10.0, 20.0, 30.0)
        );
        assert_eq!(s.safe_stop, None);
        assert_eq!(s.invalid_inputs, Some(Default::default()));
        assert_eq!(s.driver_counters, None);
        assert!(s.warnings.is_empty(), "{:?}", s.warnings);
    }

    #[test]
    fn a_safe_stop_counters_and_a_driver_without_truth_are_carried_over() {
        let d = tempfile::tempdir().unwrap();
        write_logs(d.path(), 2);
        let stop = SafeStop {
            fault: Fault::ControllerLost,
            cycle: 2,
            last_good_cycle: 1,
            time_to_safe_ns: 2_000_000,
            host_stall_ns: 0,
            stale_ticks: 2,
            at_mono_ns: 7,
            detail: "controller died".into(),
        };
        let mut p = driver_summary();
        p.safe_stop = Some(stop.clone());
        p.safe_events = vec![stop.clone()];
        p.has_truth = false;
        p.driver_counters = BTreeMap::from([("bad_datagrams".into(), 4)]);
        p.stop_reason = StopReason::CommandStall;
        p.invalid_readings = 9;
        p.flagged_commands = 2;
        write_json(d.path(), "driver_summary.json", &p);
        // The controller's file under the estimator's name: said, and still merged.
        write_json(
            d.path(),
            "estimator_summary.json",
            &stage_summary(Role::Controller, 0),
        );
        let m = merged(d.path());
        assert_eq!(
            m.driver_done,
            Err("the driver stopped: command_stall".to_owned())
        );
        let s = &m.summary;
        assert_eq!(s.safe_stop, Some(stop));
        let inv = s.invalid_inputs.unwrap();
        assert_eq!(
            (inv.sensor_readings, inv.flagged_commands, inv.controller),
            (9, 2, 0)
        );
        assert_eq!(inv.estimator, 0, "the estimator's file is the controller's");
        assert_eq!(
            s.driver_counters,
            Some(BTreeMap::from([("bad_datagrams".into(), 4)]))
        );
        assert!(s.ndo_rms_error.iter().all(|e| e.is_nan()));
        let w = s.warnings.join("\n");
        assert!(w.contains("no true disturbance"), "{w}");
        assert!(
            w.contains("estimator_summary.json was written by the controller"),
            "{w}"
        );
        assert!(
            w.contains("controller_summary.json missing: that process did not finish"),
            "{w}"
        );
        assert!(
            w.contains(
                "invalid inputs: sensor readings 9, estimator 0, controller 0, flagged commands 2"
            ),
            "{w}"
        );
    }

    #[test]
    fn the_stages_invalid_inputs_are_carried_over() {
        let d = tempfile::tempdir().unwrap();
        write_logs(d.path(), 2);
        write_json(d.path(), "driver_summary.json", &driver_summary());
        let mut est = stage_summary(Role::Estimator, 0);
        est.invalid_inputs = 5;
        let mut ctl = stage_summary(Role::Controller, 0);
        ctl.invalid_inputs = 4;
        write_json(d.path(), "estimator_summary.json", &est);
        write_json(d.path(), "controller_summary.json", &ctl);
        let s = merged(d.path()).summary;
        let inv = s.invalid_inputs.unwrap();
        assert_eq!((inv.estimator, inv.controller), (5, 4));
        assert!(s
            .warnings
            .iter()
            .any(|w| w.contains("estimator 5, controller 4")));
    }

    #[test]
    fn a_missing_or_unparsable_summary_is_a_warning_and_an_incomplete_run_not_a_zero() {
        let d = tempfile::tempdir().unwrap();
        write_logs(d.path(), 2);
        let m = merged(d.path());
        assert_eq!(m.driver_done, Err("driver_summary.json missing".to_owned()));
        assert_eq!(m.summary.deadline_misses, None);
        assert!(m.summary.warnings[0].contains("driver_summary.json missing"));

        // A renamed field is a parse error naming the field, not a silent 0.
        let mut v = serde_json::to_value(driver_summary()).unwrap();
        let o = v.as_object_mut().unwrap();
        let misses = o.remove("deadline_misses").unwrap();
        o.insert("missed_deadlines".into(), misses);
        write_json(d.path(), "driver_summary.json", &v);
        fs::write(d.path().join("controller_summary.json"), "{\"role\": ").unwrap();
        let m = merged(d.path());
        let why = m.driver_done.unwrap_err();
        assert!(
            why.starts_with("driver_summary.json does not parse"),
            "{why}"
        );
        assert!(why.contains("deadline_misses"), "{why}");
        assert_eq!(m.summary.deadline_misses, None);
        let w = m.summary.warnings.join("\n");
        assert!(w.contains("no driver figures"), "{w}");
        assert!(
            w.contains("controller_summary.json does not parse")
                && w.contains("no controller figures"),
            "{w}"
        );
    }

    #[test]
    fn an_empty_run_is_an_error_only_when_the_plant_said_why() {
        let d = tempfile::tempdir().unwrap();
        let m = merged(d.path());
        assert!(m.run.records.is_empty());
        fs::write(d.path().join("driver.log"), "error: no robot\n").unwrap();
        let s = Scenario::paper_two_link();
        let e = merge(
            RunMode::Realtime,
            &Topology::default_loop(),
            &s,
            &DesignInfo::default(),
            d.path(),
            true,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("no cycles were logged") && e.contains("no robot"),
            "{e}"
        );
    }
}
