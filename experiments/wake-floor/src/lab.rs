//! `wake-floor run`: the experiment. Every wake variant ([`crate::variants`]) runs three
//! processes on core 0, at [`RATE_HZ`] for `--cycles` cycles (SCHED_FIFO stepped like the
//! loop's) and unpaced (ordinary scheduling, at most [`UNPACED_MAX_S`]); then twice more
//! unpaced under `strace -f -c`, [`STRACE_CYCLES`] cycles, for its syscalls per hop. Entries
//! go into a report of the bench's shape (`bench::run::Report`), JSON plus a Markdown table.

use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Result;
use arm_ipc::WaitStrategy;
use serde_json::{json, Value};

use std::process::Child;

use anyhow::Context;
use arm_ipc::launch::DEFAULT_RT_PRIORITY;
use bench::floor::{remove_shm, PAYLOAD_BYTES};
use bench::harness::procs::{
    log_error, log_tail, read_json, remove_csvs, spawn, tmp_path, WaitLimits,
};
use bench::harness::roles::{collect_roles, ring_stage_args, uds_stage_args};
use bench::report::one_line;
use bench::role::RoleResult;
use bench::run::{names, Report, Run};
use bench::topology::{stage_rt, stage_rt_json, DEFAULT_RATE_HZ};

use crate::strace::{per_hop, top, Counts, STRACE};
use crate::variants::{inheritable_eventfds, Variant};

/// The paced rate of the floor (the loop's default rate).
pub const RATE_HZ: f64 = DEFAULT_RATE_HZ;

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

/// Arguments of `wake-floor run`.
#[derive(Debug, Clone, clap::Args)]
pub struct LabArgs {
    /// Cycles of each paced run and the most of each unpaced one.
    #[arg(long, default_value_t = 20_000)]
    pub cycles: u64,
    /// The variants to run (default: all).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub variants: Vec<Variant>,
    /// Output JSON; the Markdown table goes next to it with extension .md.
    #[arg(long, default_value = "experiments/wake-floor/results/latest.json")]
    pub out: PathBuf,
    /// iceoryx2 domain of the runs.
    #[arg(long, default_value = "armfloor", value_parser = arm_ipc::parse_domain)]
    pub domain: String,
    /// Keep every run's folder (logs) under the work folder.
    #[arg(long)]
    pub keep_work: bool,
}

/// The experiment's state.
struct Lab {
    args: LabArgs,
    me: PathBuf,
    work: PathBuf,
    report: Report,
    /// Number of the last run folder.
    idx: usize,
    failures: usize,
    /// The launcher's SCHED_FIFO base priority, which paced rings step from.
    rt_priority: u8,
}

/// Runs the experiment and writes its report.
pub fn run_lab(args: LabArgs) -> Result<()> {
    let me = std::env::current_exe().context("locating wake-floor")?;
    let work = std::env::temp_dir().join(format!("wake-floor-{}", std::process::id()));
    std::fs::create_dir_all(&work).with_context(|| format!("creating {}", work.display()))?;
    let bin_dir = me.parent().map(Path::to_path_buf).unwrap_or_default();
    let mut report = Report {
        machine: bench::harness::host::machine(&bin_dir),
        ..Report::default()
    };
    report.settings.insert("wake_floor".into(), settings(&args));
    let t0 = std::time::Instant::now();
    let mut lab = Lab {
        args,
        me,
        work,
        report,
        idx: 0,
        failures: 0,
        rt_priority: DEFAULT_RT_PRIORITY,
    };
    lab.wake_floor()?;
    lab.report.machine.load_avg_end = bench::harness::host::read_loadavg();
    lab.report.total_wall_s = t0.elapsed().as_secs_f64();
    crate::report::ratios(&mut lab.report);
    lab.write(true)?;
    if lab.failures == 0 && !lab.args.keep_work {
        let _ = std::fs::remove_dir_all(&lab.work);
    } else {
        eprintln!("wake-floor: run folders kept in {}", lab.work.display());
    }
    println!("{}", crate::report::markdown(&lab.report));
    Ok(())
}

/// The report's description of the runs.
fn settings(a: &LabArgs) -> Value {
    json!({
        "variants": variants(a).iter().map(|v| v.name()).collect::<Vec<_>>(),
        "rate_hz": RATE_HZ,
        "cycles": a.cycles,
        "unpaced": format!("same cycles, at most {UNPACED_MAX_S} s, ordinary scheduling"),
        "placement": "all three processes on core 0",
        "rt_priority": "paced: SCHED_FIFO A base+2, C base+1, B base (base = the launcher's --rt-priority)",
        "syscalls": "strace -f -c, unpaced, (calls(3000) − calls(1000)) / (3 × 2000)",
    })
}

/// The variants to run.
fn variants(a: &LabArgs) -> Vec<Variant> {
    if a.variants.is_empty() {
        Variant::ALL.to_vec()
    } else {
        a.variants.clone()
    }
}

impl Lab {
    /// A new numbered run folder `NNN-kind` under the work folder.
    fn next_dir(&mut self, kind: &str) -> Result<PathBuf> {
        self.idx += 1;
        let d = self.work.join(format!("{:03}-{kind}", self.idx));
        std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
        Ok(d)
    }

    /// Adds an entry, prints its line, tidies its folder and writes the report so far.
    fn push(&mut self, run: Run, dir: &Path, ok: bool) -> Result<()> {
        eprintln!("[{:>3}] {}", self.idx, one_line(&run));
        if ok && !self.args.keep_work {
            let _ = std::fs::remove_dir_all(dir);
        } else {
            if !ok {
                self.failures += 1;
                eprintln!("      (logs kept in {})", dir.display());
            }
            remove_csvs(dir);
        }
        self.report.runs.push(run);
        self.write(false)
    }

    /// Writes the report so far (`<out>.tmp`) or the final one with its Markdown.
    fn write(&self, last: bool) -> Result<()> {
        let out = &self.args.out;
        if let Some(d) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
        }
        let text = serde_json::to_string_pretty(&self.report)?;
        if last {
            std::fs::write(out, text).with_context(|| format!("writing {}", out.display()))?;
            let md = out.with_extension("md");
            std::fs::write(&md, crate::report::markdown(&self.report))
                .with_context(|| format!("writing {}", md.display()))?;
            let _ = std::fs::remove_file(tmp_path(out));
        } else {
            std::fs::write(tmp_path(out), text)?;
        }
        Ok(())
    }

    /// Starts `wake-floor args` (a role of this binary) with its output in `log`.
    fn spawn_self(&self, args: &[String], log: &Path) -> Result<Child> {
        spawn(&self.me, args, log)
    }

    /// Runs the floor: for each variant the paced and the unpaced entry, the latter with the
    /// syscalls per hop.
    fn wake_floor(&mut self) -> Result<()> {
        let have_strace = Path::new(STRACE).exists();
        if !have_strace {
            eprintln!("wake-floor: warning: {STRACE} not found: the wake-path floor's syscalls per hop are n/a");
        }
        let n = self.args.cycles;
        for v in variants(&self.args) {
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
            stage_rt(self.rt_priority, role)
        } else {
            0
        };
        let mut a = match v {
            Variant::Uds => uds_stage_args(role, 0, rt, dir),
            Variant::Ix2Doorbell => {
                ring_stage_args(&self.args.domain, 20, WaitStrategy::Futex, role, 0, rt, dir)
            }
            Variant::Ix2EventSelect => {
                ring_stage_args(&self.args.domain, 20, WaitStrategy::Event, role, 0, rt, dir)
            }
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
        let children = self.spawn_ring(v, mode, &dir, &id, &fdlist)?;
        let mut run = self.floor_entry(v, mode);
        let limits = WaitLimits {
            timeout: Duration::from_secs_f64(1.5 * mode.expected_s() + 30.0),
            after_head: Some(HEAD_GRACE),
            kill_after: Duration::from_secs(5),
        };
        let ok = collect_roles(&mut run, &dir, children, &["a", "b", "c"], limits)?;
        drop(efds);
        remove_shm(&id);
        let ok = settle(&mut run, &dir, ok, v, mode);
        Ok((run, dir, ok))
    }

    /// Starts the three stages of a ring of `v` (under `strace` if `mode` says so).
    fn spawn_ring(
        &self,
        v: Variant,
        mode: Mode,
        dir: &Path,
        id: &str,
        fdlist: &str,
    ) -> Result<Vec<Child>> {
        let mut children = Vec::new();
        for role in ["a", "b", "c"] {
            let args = self.floor_role_args(v, role, dir, id, fdlist, mode);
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
        Ok(children)
    }

    /// The entry of a ring of `v` before its figures are in.
    fn floor_entry(&self, v: Variant, mode: Mode) -> Run {
        let mode_name = if mode.rate.is_some() {
            "realtime"
        } else {
            "unpaced"
        };
        let mut run = Run::new(names::OLD_WAKE_FLOOR, v.name(), "same-core", mode_name);
        run.rate_hz = mode.rate;
        run.extra.insert("wake".into(), json!(v.describe()));
        run.extra
            .insert("cores".into(), json!({"a": 0, "b": 0, "c": 0}));
        run.extra.insert(
            "rt_priority".into(),
            if mode.rate.is_some() {
                stage_rt_json(self.rt_priority)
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
        run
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

/// Completes a ring's entry after its processes ended: what a failed role said first (the
/// log tails in the warnings are noisy), whether every stage forwarded every message, no
/// deadlines when unpaced. Whether the ring went well.
fn settle(run: &mut Run, dir: &Path, ok: bool, v: Variant, mode: Mode) -> bool {
    let said: Vec<String> = ["a", "b", "c"]
        .iter()
        .filter_map(|r| log_error(&dir.join(format!("{r}.log"))).map(|e| format!("{r}: {e}")))
        .collect();
    if !said.is_empty() {
        run.warnings.insert(0, said.join("; "));
    }
    check_forwarded(run, dir, ok);
    if mode.rate.is_none() {
        run.deadline_misses = None;
        run.deadline_miss_ratio = None;
    }
    let ok = ok && run.cycles > 0;
    if !ok {
        run.extra.insert("failed".into(), json!(true));
        if let Some(h) = v.failure_hint().filter(|_| mode.rate.is_some()) {
            run.warnings.push(format!("likely cause: {h}"));
        }
    }
    ok
}
