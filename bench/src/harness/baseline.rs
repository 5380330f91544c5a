//! The IPC baselines of `arm-bench run`: the bare iceoryx2 ring and ping-pong
//! (`ring-stage`) and the Unix-socket ring (`uds-stage`), each stage its own process, and
//! how their result files fold into one report entry.
//!
//! Ring and UDS stages get the launcher's SCHED_FIFO steps in paced runs ([`stage_rt`]).

use std::path::Path;
use std::process::{Child, ExitStatus};
use std::time::{Duration, Instant};

use anyhow::Result;
use arm_ipc::WaitStrategy;
use serde_json::{json, Value};

use super::host::{read_steal, steal_pct};
use super::procs::{log_tail, read_json, wait_children, WaitLimits};
use super::settings::{strategy_name, Placement};
use super::Harness;
use crate::role::RoleResult;
use crate::run::{names, Run};

/// The SCHED_FIFO priority of ring/UDS stage `role` on base priority `base`, stepped like the
/// launcher's: A (driver's seat) base + 2, C (controller's) base + 1, B (estimator's) base;
/// 0 (ordinary scheduling) for all when `base` is 0.
pub(super) fn stage_rt(base: u8, role: &str) -> u8 {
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
pub(super) fn stage_rt_json(base: u8) -> Value {
    json!({
        "base": base,
        "a": stage_rt(base, "a"),
        "b": stage_rt(base, "b"),
        "c": stage_rt(base, "c"),
    })
}

/// `--rate-hz R --cycles N`: what the head of a ring runs.
fn head_args(rate: f64, cycles: u64) -> [String; 4] {
    [
        "--rate-hz".into(),
        rate.to_string(),
        "--cycles".into(),
        cycles.to_string(),
    ]
}

fn strings(a: &[&str]) -> Vec<String> {
    a.iter().map(|s| s.to_string()).collect()
}

impl Harness {
    /// Arguments of one `ring-stage` role (`a`, `b`, `c` or `pong`) writing its result into
    /// `dir`; the head's rate and cycles are added by the caller.
    pub(super) fn ring_stage_args(
        &self,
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
            &self.args.domain,
            "--cpu",
            &cpu.to_string(),
            "--wait",
            &strategy_name(s),
            "--spin-us",
            &self.args.spin_us.to_string(),
            "--result",
            &dir.join(format!("{role}.json")).display().to_string(),
        ])
    }

    /// Arguments of one `uds-stage` role (`a`, `b` or `c`) with its sockets and result in
    /// `dir`.
    pub(super) fn uds_stage_args(role: &str, cpu: usize, rt: u8, dir: &Path) -> Vec<String> {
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

    /// Starts the three stages of a ring: B and C in `order`, then the head (which waits
    /// for them); `args` gives a role's arguments on a core. Returns them as A, B, C.
    fn spawn_ring(
        &self,
        dir: &Path,
        cores: [usize; 3],
        head: [String; 4],
        order: [&str; 2],
        args: impl Fn(&str, usize) -> Vec<String>,
    ) -> Result<Vec<Child>> {
        let mut stages = Vec::new();
        for role in order {
            let cpu = if role == "b" { cores[1] } else { cores[2] };
            let log = dir.join(format!("{role}.log"));
            stages.push((role, self.spawn_self(&args(role, cpu), &log)?));
        }
        stages.sort_by_key(|(role, _)| *role);
        let mut a_args = args("a", cores[0]);
        a_args.extend(head);
        let a = self.spawn_self(&a_args, &dir.join("a.log"))?;
        Ok(std::iter::once(a)
            .chain(stages.into_iter().map(|(_, c)| c))
            .collect())
    }

    /// The bare iceoryx2 ring of the same configuration.
    pub(super) fn ring(
        &mut self,
        s: WaitStrategy,
        p: Placement,
        rate: f64,
        cycles: u64,
    ) -> Result<()> {
        let dir = self.next_dir("ring")?;
        let base = self.default.rt_for(s);
        let head = head_args(rate, cycles);
        // Like the launcher's plant: the head rings B ahead of each sample where B cannot
        // run before the head blocks (one core, B at the lower SCHED_FIFO priority).
        let wake_ahead = s == WaitStrategy::Futex && p == Placement::SameCore && base > 0;
        let children = self.spawn_ring(&dir, p.cores(), head, ["b", "c"], |role, cpu| {
            let mut a = self.ring_stage_args(s, role, cpu, stage_rt(base, role), &dir);
            if role == "a" && wake_ahead {
                a.push("--wake-ahead".into());
            }
            a
        })?;
        let mut run = Run::new(
            names::ICEORYX2_RING,
            &strategy_name(s),
            p.name(),
            "realtime",
        );
        if s == WaitStrategy::SpinBlock {
            run.extra.insert("spin_us".into(), json!(self.args.spin_us));
        }
        if wake_ahead {
            run.extra.insert("wake_ahead".into(), json!(true));
        }
        self.push_ring(run, &dir, children, base, rate, cycles)
    }

    /// The UDS ring (blocking reads).
    pub(super) fn uds(&mut self, p: Placement, rate: f64, cycles: u64) -> Result<()> {
        let dir = self.next_dir("uds")?;
        let base = self.default.rt_priority;
        let head = head_args(rate, cycles);
        let children = self.spawn_ring(&dir, p.cores(), head, ["c", "b"], |role, cpu| {
            Self::uds_stage_args(role, cpu, stage_rt(base, role), &dir)
        })?;
        let run = Run::new(names::UDS_RING, "blocking", p.name(), "realtime");
        self.push_ring(run, &dir, children, base, rate, cycles)
    }

    /// Waits for a paced three-stage ring on base priority `base` and pushes its entry.
    fn push_ring(
        &mut self,
        mut run: Run,
        dir: &Path,
        children: Vec<Child>,
        base: u8,
        rate: f64,
        cycles: u64,
    ) -> Result<()> {
        run.rate_hz = Some(rate);
        run.extra.insert("rt_priority".into(), stage_rt_json(base));
        let timeout = Duration::from_secs_f64(2.0 * cycles as f64 / rate + 60.0);
        let limits = WaitLimits::new(timeout);
        let ok = self.collect_roles(&mut run, dir, children, &["a", "b", "c"], limits)?;
        self.push(run, dir, ok)
    }

    /// The bare iceoryx2 ping-pong, back to back.
    pub(super) fn pingpong(&mut self, s: WaitStrategy, p: Placement, cycles: u64) -> Result<()> {
        let dir = self.next_dir("pingpong")?;
        let [ping_cpu, pong_cpu] = p.pair();
        let max_s = 10.0f64.min(cycles as f64 / 1000.0).max(1.0);
        let base = |role: &str, cpu: usize| self.ring_stage_args(s, role, cpu, 0, &dir);
        let pong = self.spawn_self(&base("pong", pong_cpu), &dir.join("pong.log"))?;
        let mut a_args = base("a", ping_cpu);
        a_args.extend(strings(&[
            "--pingpong",
            "--rate-hz",
            "0",
            "--cycles",
            &cycles.to_string(),
            "--max-s",
            &max_s.to_string(),
        ]));
        let a = self.spawn_self(&a_args, &dir.join("a.log"))?;
        let placement = if ping_cpu == pong_cpu {
            "same-core"
        } else {
            "spread"
        };
        let mut run = Run::new(
            names::ICEORYX2_PINGPONG,
            &strategy_name(s),
            placement,
            "unpaced",
        );
        run.extra
            .insert("cores".into(), json!({"ping": ping_cpu, "pong": pong_cpu}));
        run.extra.insert("time_limit_s".into(), json!(max_s));
        run.extra.insert(
            "rt_priority".into(),
            json!("0: unpaced, like lockstep (a saturated SCHED_FIFO pair would starve its cores)"),
        );
        let limits = WaitLimits::new(Duration::from_secs_f64(max_s + 60.0));
        let ok = self.collect_roles(&mut run, &dir, vec![a, pong], &["a", "pong"], limits)?;
        run.deadline_miss_ratio = None;
        run.deadline_misses = None;
        self.push(run, &dir, ok)
    }

    /// Waits for role processes (`children`, in the order of `roles`) and folds their
    /// results into `run`. Whether all of them finished and reported.
    pub(super) fn collect_roles(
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

    #[test]
    fn stages_step_like_the_launcher() {
        assert_eq!(
            ["a", "b", "c"].map(|r| stage_rt(20, r)),
            [22, 20, 21],
            "driver seat highest, then controller, then estimator"
        );
        assert_eq!(["a", "b", "c"].map(|r| stage_rt(0, r)), [0, 0, 0]);
        assert_eq!(stage_rt(98, "a"), 99);
    }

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
