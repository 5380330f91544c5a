//! Step 9 of `arm-bench run`: the wake-path floor ([`crate::floor`]). Every variant runs
//! three processes on core 0, at [`RATE_HZ`] for `--cycles` cycles (SCHED_FIFO stepped like
//! the loop's) and unpaced (ordinary scheduling, at most [`UNPACED_MAX_S`]); then twice more
//! unpaced under `strace -f -c`, [`STRACE_CYCLES`] cycles, for its syscalls per hop.

use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Result;
use arm_ipc::WaitStrategy;
use serde_json::{json, Value};

use super::baseline::{stage_rt, stage_rt_json};
use super::procs::{log_error, log_tail, read_json, spawn, WaitLimits};
use super::Harness;
use crate::floor::{inheritable_eventfds, remove_shm, Variant, PAYLOAD_BYTES};
use crate::role::RoleResult;
use crate::run::{names, Run};
use crate::strace::{per_hop, top, Counts, STRACE};

/// The paced rate of the floor (the loop's default rate).
pub(super) const RATE_HZ: f64 = 1000.0;

/// Time limit of an unpaced run [s].
const UNPACED_MAX_S: f64 = 3.0;

/// Cycles of the two `strace` runs: syscalls per hop = (calls₂ − calls₁) / (3 × 2000).
const STRACE_CYCLES: [u64; 2] = [1000, 3000];

/// Time limit of a `strace` run [s] (tracing makes each syscall cost tens of µs).
const STRACE_MAX_S: f64 = 30.0;

/// How long B and C may outlive their head before they are stopped.
const HEAD_GRACE: Duration = Duration::from_secs(5);

/// How one ring of the floor runs.
#[derive(Debug, Clone, Copy)]
struct Mode {
    /// Paced rate, `None`: unpaced.
    rate: Option<f64>,
    cycles: u64,
    max_s: f64,
    strace: bool,
}

impl Mode {
    fn expected_s(&self) -> f64 {
        match self.rate {
            Some(r) => self.cycles as f64 / r,
            None => self.max_s,
        }
    }
}

/// Every cycle went all the way round: B and C forwarded what A counted (a warning if not;
/// the counts go into `cycles_by_role`).
fn check_forwarded(run: &mut Run, dir: &Path, ok: bool) {
    let counts: Vec<(&str, Option<u64>)> = ["a", "b", "c"]
        .into_iter()
        .map(|role| {
            let r = read_json::<RoleResult>(&dir.join(format!("{role}.json")));
            (role, r.ok().map(|r| r.cycles))
        })
        .collect();
    let by_role: serde_json::Map<String, Value> = counts
        .iter()
        .map(|(role, c)| ((*role).to_owned(), json!(c)))
        .collect();
    if ok && counts.iter().any(|(_, c)| *c != counts[0].1) {
        run.warnings.push(format!(
            "the stages forwarded different numbers of messages: {}",
            Value::Object(by_role.clone())
        ));
    }
    run.extra
        .insert("cycles_by_role".into(), Value::Object(by_role));
}

impl Harness {
    /// Runs the floor: for each variant the paced and the unpaced entry, the latter with the
    /// syscalls per hop.
    pub(super) fn wake_floor(&mut self) -> Result<()> {
        let have_strace = Path::new(STRACE).exists();
        if !have_strace {
            eprintln!("arm-bench: warning: {STRACE} not found: the wake-path floor's syscalls per hop are n/a");
        }
        let n = self.args.cycles;
        for v in Variant::ALL {
            let paced = Mode {
                rate: Some(RATE_HZ),
                cycles: n,
                max_s: 0.0,
                strace: false,
            };
            let (run, dir, ok) = self.floor_ring(v, paced, "floor")?;
            self.push(run, &dir, ok)?;
            let unpaced = Mode {
                rate: None,
                cycles: n,
                max_s: UNPACED_MAX_S,
                strace: false,
            };
            let (extra, warnings) = self.floor_syscalls(v, have_strace)?;
            let (mut run, dir, ok) = self.floor_ring(v, unpaced, "floor")?;
            run.extra.extend(extra);
            run.warnings.extend(warnings);
            self.push(run, &dir, ok)?;
        }
        Ok(())
    }

    /// The arguments of role `role` of variant `v` (the head's include rate and cycles).
    fn floor_role_args(
        &self,
        v: Variant,
        role: &str,
        dir: &Path,
        id: &str,
        eventfds: &str,
        mode: Mode,
    ) -> Vec<String> {
        let rt = if mode.rate.is_some() {
            stage_rt(self.default.rt_priority, role)
        } else {
            0
        };
        let mut a = match v {
            Variant::Uds => Self::uds_stage_args(role, 0, rt, dir),
            Variant::Ix2Doorbell => self.ring_stage_args(WaitStrategy::Futex, role, 0, rt, dir),
            Variant::Ix2EventSelect => self.ring_stage_args(WaitStrategy::Event, role, 0, rt, dir),
            _ => {
                let mut a: Vec<String> = [
                    "floor-stage",
                    "--variant",
                    v.name(),
                    "--role",
                    role,
                    "--id",
                    id,
                    "--domain",
                    &self.args.domain,
                    "--cpu",
                    "0",
                    "--rt-priority",
                    &rt.to_string(),
                    "--slice-us",
                    &((1e6 / RATE_HZ) as u64).to_string(),
                    "--result",
                    &dir.join(format!("{role}.json")).display().to_string(),
                ]
                .iter()
                .map(|s| s.to_string())
                .collect();
                if v == Variant::Eventfd {
                    a.extend(["--eventfds".into(), eventfds.to_owned()]);
                }
                a
            }
        };
        if role == "a" {
            a.extend([
                "--rate-hz".into(),
                mode.rate.unwrap_or(0.0).to_string(),
                "--cycles".into(),
                mode.cycles.to_string(),
                "--max-s".into(),
                mode.max_s.to_string(),
            ]);
        }
        a
    }

    /// Runs one ring of `v`; returns its entry (not yet pushed), folder and whether it went
    /// well (every process finished and reported).
    fn floor_ring(&mut self, v: Variant, mode: Mode, kind: &str) -> Result<(Run, PathBuf, bool)> {
        let dir = self.next_dir(kind)?;
        let id = format!("armfloor-{}-{:03}", std::process::id(), self.idx);
        remove_shm(&id);
        // Open (and inherited by the three processes) until they are done.
        let efds = if v == Variant::Eventfd {
            inheritable_eventfds()?
        } else {
            Vec::new()
        };
        let fdlist = efds
            .iter()
            .map(|e| e.as_raw_fd().to_string())
            .collect::<Vec<_>>()
            .join(",");
        let mut children = Vec::new();
        for role in ["a", "b", "c"] {
            let args = self.floor_role_args(v, role, &dir, &id, &fdlist, mode);
            let log = dir.join(format!("{role}.log"));
            let child = if mode.strace {
                let mut s: Vec<String> = vec![
                    "-f".into(),
                    "-c".into(),
                    "-o".into(),
                    dir.join(format!("strace-{role}.txt")).display().to_string(),
                    "--".into(),
                    self.me.display().to_string(),
                ];
                s.extend(args);
                spawn(Path::new(STRACE), &s, &log)?
            } else {
                self.spawn_self(&args, &log)?
            };
            children.push(child);
        }
        let mode_name = if mode.rate.is_some() {
            "realtime"
        } else {
            "unpaced"
        };
        let mut run = Run::new(names::WAKE_FLOOR, v.name(), "same-core", mode_name);
        run.rate_hz = mode.rate;
        run.extra.insert("wake".into(), json!(v.describe()));
        run.extra
            .insert("cores".into(), json!({"a": 0, "b": 0, "c": 0}));
        run.extra.insert(
            "rt_priority".into(),
            if mode.rate.is_some() {
                stage_rt_json(self.default.rt_priority)
            } else {
                json!(0)
            },
        );
        if v.native() {
            run.extra
                .insert("payload_bytes".into(), json!(PAYLOAD_BYTES));
        }
        if matches!(v, Variant::Ix2EventTimed | Variant::Ix2SemTimed) {
            run.extra
                .insert("timed_wait_us".into(), json!((1e6 / RATE_HZ) as u64));
        }
        if mode.rate.is_none() {
            run.extra.insert("time_limit_s".into(), json!(mode.max_s));
        }
        let limits = WaitLimits {
            timeout: Duration::from_secs_f64(1.5 * mode.expected_s() + 30.0),
            after_head: Some(HEAD_GRACE),
            kill_after: Duration::from_secs(5),
        };
        let mut ok = self.collect_roles(&mut run, &dir, children, &["a", "b", "c"], limits)?;
        drop(efds);
        remove_shm(&id);
        // What a failed role said, first: the log tails in the warnings are noisy.
        let said: Vec<String> = ["a", "b", "c"]
            .iter()
            .filter_map(|r| log_error(&dir.join(format!("{r}.log"))).map(|e| format!("{r}: {e}")))
            .collect();
        if !said.is_empty() {
            run.warnings.insert(0, said.join("; "));
        }
        check_forwarded(&mut run, &dir, ok);
        if mode.rate.is_none() {
            run.deadline_misses = None;
            run.deadline_miss_ratio = None;
        }
        if run.cycles == 0 {
            ok = false;
        }
        if !ok {
            run.extra.insert("failed".into(), json!(true));
            if let Some(h) = v.failure_hint().filter(|_| mode.rate.is_some()) {
                run.warnings.push(format!("likely cause: {h}"));
            }
        }
        Ok((run, dir, ok))
    }

    /// Syscalls per hop of `v` (entry fields, warnings): two unpaced runs under
    /// `strace -f -c`, the difference of their counts over the difference of their hops.
    fn floor_syscalls(
        &mut self,
        v: Variant,
        have_strace: bool,
    ) -> Result<(serde_json::Map<String, Value>, Vec<String>)> {
        let mut run = Run::default();
        run.extra.insert(
            "syscalls_source".into(),
            json!(format!(
                "strace -f -c of all three processes, unpaced, ordinary scheduling: (calls({}) − calls({})) / (3 × {})",
                STRACE_CYCLES[1],
                STRACE_CYCLES[0],
                STRACE_CYCLES[1] - STRACE_CYCLES[0]
            )),
        );
        run.extra.insert("syscalls_per_hop".into(), Value::Null);
        if !have_strace {
            run.warnings
                .push(format!("{STRACE} not found: syscalls per hop n/a"));
            return Ok((run.extra, run.warnings));
        }
        let mut got = Vec::new();
        for cycles in STRACE_CYCLES {
            let mode = Mode {
                rate: None,
                cycles,
                max_s: STRACE_MAX_S,
                strace: true,
            };
            let (r, dir, ok) = self.floor_ring(v, mode, "floor-strace")?;
            let mut sum = Counts::default();
            let mut missing = Vec::new();
            for role in ["a", "b", "c"] {
                match Counts::read(&dir.join(format!("strace-{role}.txt"))) {
                    Some(c) => sum.add(&c),
                    None => missing.push(role),
                }
            }
            let ok = ok && missing.is_empty();
            eprintln!(
                "[{:>3}] wake_floor {:<18} strace {cycles} cycles: {} cycles ran, {} syscalls{}",
                self.idx,
                v.name(),
                r.cycles,
                sum.total(),
                if ok { "" } else { "  (FAILED)" }
            );
            if ok && !self.args.keep_work {
                let _ = std::fs::remove_dir_all(&dir);
            } else if !ok {
                self.failures += 1;
                eprintln!("      (logs kept in {})", dir.display());
                run.warnings.push(format!(
                    "strace run of {cycles} cycles failed ({}{}): {}",
                    if missing.is_empty() {
                        String::new()
                    } else {
                        format!("no summary from {}; ", missing.join(", "))
                    },
                    r.warnings.join("; "),
                    log_tail(&dir.join("a.log"), 3)
                ));
                return Ok((run.extra, run.warnings));
            }
            got.push((r.cycles, sum));
        }
        let [(c1, s1), (c2, s2)] = [&got[0], &got[1]];
        match per_hop(s1, s2, *c1, *c2, 3) {
            Some((total, by)) => {
                run.extra.insert("syscalls_per_hop".into(), json!(total));
                run.extra.insert(
                    "syscalls_top".into(),
                    json!(top(&by, 3)
                        .into_iter()
                        .map(|(k, v)| json!({"syscall": k, "per_hop": v}))
                        .collect::<Vec<_>>()),
                );
                run.extra
                    .insert("syscalls_per_hop_by_name".into(), json!(by));
                run.extra.insert("strace_cycles".into(), json!([c1, c2]));
            }
            None => run.warnings.push(format!(
                "strace runs ran {c1} and {c2} cycles: syscalls per hop n/a"
            )),
        }
        Ok((run.extra, run.warnings))
    }
}
