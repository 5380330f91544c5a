//! The IPC baselines of `arm-bench run`: the bare iceoryx2 ring and ping-pong
//! (`ring-stage`) and the Unix-socket ring (`uds-stage`), each stage its own process.
//!
//! Ring and UDS stages get the launcher's SCHED_FIFO steps in paced runs ([`stage_rt`]).

use std::path::Path;
use std::process::Child;
use std::time::Duration;

use anyhow::Result;
use arm_ipc::WaitStrategy;
use serde_json::json;

use super::procs::WaitLimits;
use super::roles::{collect_roles, head_args, ring_stage_args, strings, uds_stage_args};
use super::settings::strategy_name;
use super::state::Harness;
use crate::run::{names, Run};
use crate::topology::{stage_rt, stage_rt_json, Placement};

impl Harness {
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
            let mut a = ring_stage_args(
                &self.args.domain,
                self.args.spin_us,
                s,
                role,
                cpu,
                stage_rt(base, role),
                &dir,
            );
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
            uds_stage_args(role, cpu, stage_rt(base, role), &dir)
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
        let ok = collect_roles(&mut run, dir, children, &["a", "b", "c"], limits)?;
        self.push(run, dir, ok)
    }

    /// The bare iceoryx2 ping-pong, back to back.
    pub(super) fn pingpong(&mut self, s: WaitStrategy, p: Placement, cycles: u64) -> Result<()> {
        let dir = self.next_dir("pingpong")?;
        let [ping_cpu, pong_cpu] = p.pair();
        let max_s = 10.0f64.min(cycles as f64 / 1000.0).max(1.0);
        let domain = &self.args.domain;
        let spin = self.args.spin_us;
        let base = |role: &str, cpu: usize| ring_stage_args(domain, spin, s, role, cpu, 0, &dir);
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
        let ok = collect_roles(&mut run, &dir, vec![a, pong], &["a", "pong"], limits)?;
        run.deadline_miss_ratio = None;
        run.deadline_misses = None;
        self.push(run, &dir, ok)
    }
}
