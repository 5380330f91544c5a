//! One session: a fresh iceoryx2 domain, a driver process (plus the robot emulator for the
//! UDP driver) and the checker as its estimator + controller, following a [`Plan`]. Every
//! sample seen and every command sent is recorded ([`SessionRecord`]) for the clause
//! evaluators.
//!
//! The checker opens two nodes, `arm-estimator-checker` (the sensor subscriber) and
//! `arm-controller-checker` (the command publisher), so a driver that tells a dead peer from
//! a silent one by node name (the SDK's `controller_lost` vs `stale_command`) sees both roles
//! alive.

use std::fs;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_controller::ControllerTask;
use arm_estimator::EstimatorTask;
use arm_ipc::{
    create_node, monotonic_ns, stop_requested, RecvError, SampleRx, SampleTx, SendError,
    MAX_DOMAIN_LEN,
};
use arm_stage::Stage;
use shared_types::{
    SampleHeader, SensorSample, StateEstimate, TorqueCommand, CONTRACT_VERSION, MAX_LINKS,
};

pub use crate::env::{DriverKind, EcatNet, Env, ECAT_EMU, ROBOT_EMU};
use crate::plan::{CmdKind, Plan, Reply};
use crate::process::{start_driver, Proc};
use crate::record::{count_csv_rows, read_summary, Seen, Sent, SessionRecord, Stall};

/// One session to run.
#[derive(Debug, Clone)]
pub struct SessionSpec {
    /// Session name (directory and domain suffix).
    pub name: &'static str,
    /// Scenario given to the driver (written to `<dir>/scenario.toml`).
    pub scenario: Scenario,
    /// `--cycles` for the driver.
    pub cycles: u64,
    /// What the checker answers.
    pub plan: Plan,
}

/// The session's iceoryx2 domain: `<tag>-<name>`, cut to [`MAX_DOMAIN_LEN`].
pub fn session_domain(tag: &str, name: &str) -> String {
    let mut d = format!("{tag}-{name}");
    d.truncate(MAX_DOMAIN_LEN);
    d
}

/// Writes `scenario` as TOML and checks that it parses back to the same scenario.
pub fn write_scenario(path: &Path, scenario: &Scenario) -> Result<()> {
    let text = toml::to_string(scenario).context("serialising the scenario to TOML")?;
    let back = Scenario::from_toml_str(&text)
        .with_context(|| format!("the scenario written to {} does not parse", path.display()))?;
    if &back != scenario {
        bail!(
            "the scenario written to {} does not read back identically",
            path.display()
        );
    }
    fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// The checker's estimator + controller, fed like `arm-estimator` / `arm-controller` are.
/// The estimator and controller the stack's own services run ([`EstimatorTask`],
/// [`ControllerTask`]), stepped in-process: the checker answers each sample exactly as
/// `arm-estimator` and `arm-controller` would, without their processes.
struct Core {
    n: usize,
    est: EstimatorTask,
    ctl: ControllerTask,
    estimate: StateEstimate,
    command: TorqueCommand,
}

impl Core {
    fn new(design: &Design, scenario: &Scenario) -> Self {
        Self {
            n: scenario.n(),
            est: EstimatorTask::new(design, scenario),
            ctl: ControllerTask::new(
                scenario,
                design,
                scenario.ndo.compensation,
                false,
                Vec::new(),
            ),
            estimate: StateEstimate::default(),
            command: TorqueCommand::default(),
        }
    }

    /// (u, u_c) answering `s`.
    fn step(&mut self, s: &SensorSample) -> ([f64; MAX_LINKS], [f64; MAX_LINKS]) {
        self.est.step(s, &mut self.estimate);
        self.ctl.step(&self.estimate, &mut self.command);
        let n = self.n;
        let (mut u, mut u_c) = ([0.0; MAX_LINKS], [0.0; MAX_LINKS]);
        u[..n].copy_from_slice(&self.command.torque_nm[..n]);
        u_c[..n].copy_from_slice(&self.command.u_c_nm[..n]);
        (u, u_c)
    }
}

/// Runs one session. Never fails: what went wrong is in [`SessionRecord::error`], so the
/// clauses depending on it fail with the reason.
pub fn run_session(env: &Env, design: &Design, spec: SessionSpec) -> SessionRecord {
    let t0 = Instant::now();
    let cpu0 = arm_ipc::CpuTimes::now();
    let domain = session_domain(&env.tag, spec.name);
    let dir = env.work_dir.join(spec.name);
    let s = &spec.scenario;
    let mut rec = SessionRecord::new(spec.name, domain.clone(), dir.clone(), s, spec.cycles);
    if let Err(e) = drive(env, design, spec, &mut rec) {
        rec.error = Some(format!("{e:#}"));
    }
    // What the domain keeps for its lifetime (iceoryx2's node counter, the doorbells):
    // without this every run leaves them behind.
    arm_ipc::remove_domain_leftovers(&domain);
    rec.summary = read_summary(&dir);
    rec.csv_rows = count_csv_rows(&dir.join("driver.csv"));
    rec.driver_log = fs::read_to_string(dir.join("driver.log")).unwrap_or_default();
    if dir.is_dir() {
        // Best effort: what the checker saw and sent, for looking into a failed clause.
        let _ = fs::write(dir.join("checker_samples.csv"), rec.samples_csv());
        let _ = fs::write(dir.join("checker_commands.csv"), rec.commands_csv());
    }
    rec.wall_s = t0.elapsed().as_secs_f64();
    rec.host_steal_ms = cpu0
        .zip(arm_ipc::CpuTimes::now())
        .map(|(a, b)| a.steal_ms(b));
    rec
}

/// Sets up the session's directory, endpoints and processes, plays the session, and lets
/// the driver exit (or stops it).
fn drive(env: &Env, design: &Design, spec: SessionSpec, rec: &mut SessionRecord) -> Result<()> {
    let dir = rec.dir.clone();
    if dir.exists() {
        fs::remove_dir_all(&dir).with_context(|| format!("clearing {}", dir.display()))?;
    }
    fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let config = dir.join("scenario.toml");
    write_scenario(&config, &spec.scenario)?;

    // Both endpoints exist before the driver starts: it waits for them, and with history 0
    // a subscriber opened later would miss sample 0.
    let (est_node, _) = create_node(&rec.domain, "arm-estimator-checker")
        .context("creating the checker's estimator node")?;
    let (ctl_node, _) = create_node(&rec.domain, "arm-controller-checker")
        .context("creating the checker's controller node")?;
    let mut rx =
        SampleRx::<SensorSample>::open(&est_node, env.wait).context("opening arm/sensor")?;
    let tx = SampleTx::<TorqueCommand>::open(&ctl_node).context("opening arm/command")?;
    let mut procs = start_driver(env, &dir, &config, &rec.domain, spec.cycles)?;

    let mut answer = Answer {
        core: Core::new(design, &spec.scenario),
        plan: spec.plan,
        limits: rec.torque_limit.clone(),
        // As `arm-controller` marks its commands.
        flags: if spec.scenario.ndo.compensation {
            TorqueCommand::FLAG_COMPENSATION_ON
        } else {
            0
        },
        tx,
    };
    let result = exchange(env, &mut rx, &mut answer, &mut procs.driver, rec);

    // Let the driver exit by itself (it published its last sample, got a signal, or
    // failed); kill it if it does not. After a failure of the session, stop it at once.
    let until = if result.is_ok() {
        Instant::now() + env.exit_timeout
    } else {
        Instant::now()
    };
    rec.exit = procs.driver.finish(until);
    if let Some(mut emu) = procs.emulator {
        emu.stop(Duration::from_secs(2));
    }
    drop(rx);
    drop(answer);
    drop(est_node);
    drop(ctl_node);
    result
}

/// The checker's own delays, measured on the thread that answers the samples: the kernel's
/// count of the time the thread waited to run (`run_delay`, the second field of
/// `/proc/thread-self/schedstat`: woken but not yet run, or preempted), read after each
/// answer. What excuses a command the checker sent late is this, never the driver's stamps.
struct StallMeter {
    /// Opened on the measured thread (`thread-self` resolves at open).
    file: Option<fs::File>,
    last: Option<u64>,
}

impl StallMeter {
    fn open() -> Self {
        let file = fs::File::open("/proc/thread-self/schedstat").ok();
        let mut m = Self { file, last: None };
        m.last = m.run_delay();
        m
    }

    fn run_delay(&self) -> Option<u64> {
        use std::os::unix::fs::FileExt as _;
        let mut buf = [0u8; 96];
        let n = self.file.as_ref()?.read_at(&mut buf, 0).ok()?;
        let text = std::str::from_utf8(&buf[..n]).ok()?;
        text.split_whitespace().nth(1)?.parse().ok()
    }

    /// The stall that delayed the answer to a sample received at `t_rx` and answered by
    /// `now` (`now`): the run-queue delay since the last reading plus `t_rx..now`.
    fn stall(&mut self, t_rx: u64, now: u64) -> Stall {
        let rd = self.run_delay();
        let waited = rd.zip(self.last).map_or(0, |(a, b)| a.saturating_sub(b));
        if rd.is_some() {
            self.last = rd;
        }
        Stall {
            end_ns: now,
            ns: waited + now.saturating_sub(t_rx),
        }
    }
}

/// Receives the driver's samples and answers each, until its last sample, its exit, a
/// timeout or a failure.
fn exchange(
    env: &Env,
    rx: &mut SampleRx<SensorSample>,
    answer: &mut Answer,
    driver: &mut Proc,
    rec: &mut SessionRecord,
) -> Result<()> {
    let t_start = Instant::now();
    let mut t_first: Option<Instant> = None;
    // Generous: the driver's own cycle budget plus slack for start-up and safe-state ticks.
    let run_budget = Duration::from_nanos(rec.period_ns).mul_f64(rec.cycles as f64 * 1.5)
        + Duration::from_secs(5);
    let mut meter = StallMeter::open();
    loop {
        if stop_requested() {
            bail!("interrupted (SIGINT/SIGTERM)");
        }
        // After a signal, poll the driver's exit often so the exit time is measured finely.
        let timeout = if rec.signal.is_some() {
            Duration::from_millis(5)
        } else {
            Duration::from_millis(20)
        };
        match rx.recv(timeout) {
            Ok(Some(smp)) => {
                let t_rx = monotonic_ns();
                t_first.get_or_insert_with(Instant::now);
                let over = answer.on_sample(&smp, t_rx, driver, rec)?;
                rec.checker_stalls.push(meter.stall(t_rx, monotonic_ns()));
                if over {
                    return Ok(());
                }
            }
            Ok(None) => {
                if let Some(st) = driver.poll() {
                    if t_first.is_none() {
                        bail!("the driver exited ({st}) before publishing a sample");
                    }
                    return Ok(());
                }
                match t_first {
                    None if t_start.elapsed() > env.connect_timeout => bail!(
                        "no sensor sample within {:?} of starting the driver",
                        env.connect_timeout
                    ),
                    Some(t) if t.elapsed() > run_budget => bail!(
                        "the driver was still running {run_budget:?} after its first sample \
                         (--cycles {})",
                        rec.cycles
                    ),
                    _ => {}
                }
            }
            Err(RecvError::Stop) => bail!("interrupted (SIGINT/SIGTERM)"),
            Err(e) => return Err(e).context("receiving sensor samples"),
        }
    }
}

/// A command to send: what it is meant to be, its torque, header flags and contract version.
struct Cmd {
    kind: CmdKind,
    torque: [f64; MAX_LINKS],
    flags: u32,
    version: u32,
}

/// The checker's answering side: the control core's command for every sample, turned into
/// what the plan says, and the publisher it goes out on.
struct Answer {
    core: Core,
    plan: Plan,
    /// Per-joint torque limits (over-limit injections are factors on them).
    limits: Vec<f64>,
    /// Flags every command carries (`FLAG_COMPENSATION_ON` when the scenario compensates).
    flags: u32,
    tx: SampleTx<TorqueCommand>,
}

impl Answer {
    /// Records sample `smp` (received at `t_rx`), answers it and sends the plan's signal.
    /// `true` when the session is over (the driver's last sample, or the driver gone).
    fn on_sample(
        &mut self,
        smp: &SensorSample,
        t_rx: u64,
        driver: &mut Proc,
        rec: &mut SessionRecord,
    ) -> Result<bool> {
        let seen = Seen::new(smp, t_rx);
        rec.samples.push(seen);
        if seen.stopping() {
            return Ok(true);
        }
        let (u, u_c) = self.core.step(smp);
        let t_est = monotonic_ns();
        let step = self.plan.on_sample(seen.seq, seen.safe());
        if let Some(cmd) = self.command(step.reply, u, rec.n) {
            let sent = self.send(&cmd, smp, &u_c, t_rx, t_est, rec.n);
            let t_sent = monotonic_ns();
            match sent {
                Ok(()) | Err(SendError::Notify(_)) => rec.sent.push(Sent {
                    seq: seen.seq,
                    kind: cmd.kind,
                    flags: cmd.flags,
                    torque_nm: cmd.torque,
                    t_sent_ns: t_sent,
                }),
                Err(e) => return Err(e).context("sending a torque command"),
            }
        }
        if let Some(sig) = step.signal {
            driver.signal(sig);
            rec.signal = Some((sig, monotonic_ns()));
        }
        // Cheap (one waitpid) and bounded: every 256 samples.
        Ok(rec.samples.len().is_multiple_of(256) && driver.poll().is_some())
    }

    /// The command for `reply` when the good torque is `u` (`None`: send nothing).
    fn command(&self, reply: Reply, u: [f64; MAX_LINKS], n: usize) -> Option<Cmd> {
        let cmd = |kind, torque, flags, version| Cmd {
            kind,
            torque,
            flags: flags | self.flags,
            version,
        };
        match reply {
            Reply::Silent => None,
            Reply::Good { rearm } => {
                let f = if rearm { TorqueCommand::FLAG_REARM } else { 0 };
                Some(cmd(CmdKind::Good, u, f, CONTRACT_VERSION))
            }
            Reply::Inject(inj) => {
                let mut t = u;
                for (i, ti) in t.iter_mut().enumerate().take(n) {
                    if inj.link.is_none_or(|l| l == i) {
                        *ti = match inj.kind {
                            CmdKind::OverLimit => inj.value * self.limits[i],
                            _ => inj.value,
                        };
                    }
                }
                Some(cmd(inj.kind, t, 0, CONTRACT_VERSION))
            }
            Reply::BadContract => Some(cmd(CmdKind::BadContract, u, 0, CONTRACT_VERSION + 1)),
        }
    }

    /// Sends `cmd` answering `smp` (received at `t_rx`, computed by `t_est`).
    fn send(
        &mut self,
        cmd: &Cmd,
        smp: &SensorSample,
        u_c: &[f64; MAX_LINKS],
        t_rx: u64,
        t_est: u64,
        n: usize,
    ) -> Result<(), SendError> {
        self.tx.send_with(|c| {
            c.header = SampleHeader::new(n as u32, smp.header.seq);
            c.header.contract_version = cmd.version;
            c.header.flags = cmd.flags;
            c.sim_time_s = smp.sim_time_s;
            c.t_sensor_publish_ns = smp.t_publish_ns;
            c.t_est_receive_ns = t_rx;
            c.t_est_publish_ns = t_est;
            c.t_receive_ns = t_est;
            c.torque_nm[..n].copy_from_slice(&cmd.torque[..n]);
            c.u_c_nm[..n].copy_from_slice(&u_c[..n]);
            let now = monotonic_ns();
            c.compute_ns = now - t_rx;
            c.t_publish_ns = now;
        })
    }
}
