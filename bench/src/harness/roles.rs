//! The role processes of the rings (`ring-stage`, `uds-stage`, `floor-stage` of this binary,
//! or of another that runs the same roles): their command lines, and how their result files
//! fold into one report entry. Public so that the wake-path experiment spawns and reads its
//! rings the same way.

use std::path::Path;
use std::process::{Child, ExitStatus};
use std::time::Instant;

use anyhow::Result;
use arm_ipc::WaitStrategy;
use serde_json::json;

use super::host::{read_steal, steal_pct};
use super::procs::{log_tail, read_json, wait_children, WaitLimits};
use super::settings::strategy_name;
use crate::role::RoleResult;
use crate::run::Run;

/// `--rate-hz R --cycles N`: what the head of a ring runs.
pub fn head_args(rate: f64, cycles: u64) -> [String; 4] {
    [
        "--rate-hz".into(),
        rate.to_string(),
        "--cycles".into(),
        cycles.to_string(),
    ]
}

/// The strings of `a`.
pub fn strings(a: &[&str]) -> Vec<String> {
    a.iter().map(|s| s.to_string()).collect()
}

/// Arguments of one `ring-stage` role (`a`, `b`, `c` or `pong`) on `domain` writing its
/// result into `dir`; the head's rate and cycles are added by the caller.
pub fn ring_stage_args(
    domain: &str,
    spin_us: u64,
    s: WaitStrategy,
    role: &str,
    cpu: usize,
    rt: u8,
    dir: &Path,
) -> Vec<String> {
    strings(&[
        "ring-stage",
        "--rt-priority",
        &rt.to_string(),
        "--role",
        role,
        "--domain",
        domain,
        "--cpu",
        &cpu.to_string(),
        "--wait",
        &strategy_name(s),
        "--spin-us",
        &spin_us.to_string(),
        "--result",
        &dir.join(format!("{role}.json")).display().to_string(),
    ])
}

/// Arguments of one `uds-stage` role (`a`, `b` or `c`) with its sockets and result in `dir`.
pub fn uds_stage_args(role: &str, cpu: usize, rt: u8, dir: &Path) -> Vec<String> {
    strings(&[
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
    ])
}

/// Arguments of one `floor-stage` role (`a`, `b` or `c`) of the futex floor ring `id` on
/// `cpu`, result in `dir`.
pub fn floor_stage_args(role: &str, id: &str, cpu: usize, rt: u8, dir: &Path) -> Vec<String> {
    strings(&[
        "floor-stage",
        "--role",
        role,
        "--id",
        id,
        "--cpu",
        &cpu.to_string(),
        "--rt-priority",
        &rt.to_string(),
        "--result",
        &dir.join(format!("{role}.json")).display().to_string(),
    ])
}

/// Waits for role processes (`children`, in the order of `roles`) and folds their
/// results into `run`. Whether all of them finished and reported.
pub fn collect_roles(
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
        match read_json::<RoleResult>(&dir.join(format!("{role}.json"))) {
            Ok(r) => {
                cpu += r.cost.cpu_pct;
                ok &= fold_role(run, role, st, &r);
            }
            Err(why) => {
                ok = false;
                run.warnings.push(format!(
                    "role {role} ({st}) wrote no result ({why}): {}",
                    log_tail(&dir.join(format!("{role}.log")), 6)
                ));
            }
        }
    }
    run.cpu_pct = Some(cpu);
    run.cpu_source = Some("getrusage(RUSAGE_SELF) of each process over its loop".into());
    Ok(ok)
}

/// Folds one role's result into `run`: its cost, and the head's figures. Whether the role
/// ended well (exited successfully, every answer intact).
fn fold_role(run: &mut Run, role: &str, st: &ExitStatus, r: &RoleResult) -> bool {
    let mut ok = true;
    if !st.success() {
        ok = false;
        run.warnings.push(format!("role {role} exited with {st}"));
    }
    run.cpu_pct_by_process
        .insert(role.to_owned(), r.cost.cpu_pct);
    run.allocs_per_cycle.insert(
        role.to_owned(),
        r.cost.alloc_counting.then_some(r.cost.allocs_per_cycle),
    );
    let Some(l) = &r.loop_ns else {
        return ok;
    };
    run.set_stats(l);
    run.cycles = r.cycles;
    run.hops = r.hops.clone();
    run.deadline_misses = Some(r.deadline_misses);
    run.deadline_miss_ratio = (r.cycles > 0).then(|| r.deadline_misses as f64 / r.cycles as f64);
    run.extra.insert("overruns".into(), json!(r.overruns));
    run.extra.insert("late_answers".into(), json!(r.late));
    if run.rate_hz.is_some() {
        run.answers_after_deadline = Some(r.after_deadline);
        run.deadline_miss_ratio_strict =
            (r.cycles > 0).then(|| (r.deadline_misses + r.after_deadline) as f64 / r.cycles as f64);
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
    ok
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::names;

    #[test]
    fn the_heads_figures_make_the_entry_and_corrupt_answers_fail_it() {
        use std::os::unix::process::ExitStatusExt;
        let good = ExitStatus::from_raw(0);
        let mut run = Run::new(names::UDS_RING, "blocking", "same-core", "realtime");
        run.rate_hz = Some(1000.0);
        let mut head = RoleResult {
            role: "a".into(),
            cycles: 100,
            loop_ns: Some(crate::stats::LatencySummary {
                p50_ns: 7,
                ..Default::default()
            }),
            deadline_misses: 2,
            after_deadline: 3,
            ..Default::default()
        };
        head.cost.cpu_pct = 4.0;
        assert!(fold_role(&mut run, "a", &good, &head));
        assert_eq!((run.cycles, run.p50_ns), (100, Some(7)));
        assert_eq!(run.deadline_miss_ratio, Some(0.02));
        assert_eq!(run.deadline_miss_ratio_strict, Some(0.05));
        assert_eq!(run.cpu_pct_by_process["a"], 4.0);
        head.corrupt = 1;
        assert!(!fold_role(&mut run, "a", &good, &head));
        assert!(!fold_role(
            &mut run,
            "b",
            &ExitStatus::from_raw(256),
            &RoleResult::default()
        ));
        assert!(run
            .warnings
            .iter()
            .any(|w| w == "role b exited with exit status: 1"));
    }
}
