//! One session: a fresh iceoryx2 domain, a driver process (plus the robot emulator for the
//! UDP driver) and the checker as its estimator + controller, following a [`Plan`]. Every
//! sample seen and every command sent is recorded for the clause evaluators.
//!
//! The checker opens two nodes, `arm-estimator-checker` (the sensor subscriber) and
//! `arm-controller-checker` (the command publisher), so a driver that tells a dead peer from
//! a silent one by node name (the SDK's `controller_lost` vs `stale_command`) sees both roles
//! alive.

use std::fs;
use std::io::{BufRead, BufReader, Write as _};
use std::os::unix::process::ExitStatusExt as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use arm_control::config::{SafeAction, Scenario};
use arm_control::design::Design;
use arm_control::stack::{Controller, Estimator};
use arm_service::{
    create_node, monotonic_ns, stop_requested, RecvError, SampleRx, SampleTx, WaitConfig,
    MAX_DOMAIN_LEN,
};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use serde::Serialize;
use shared_types::{
    SampleHeader, SensorSample, TorqueCommand, CONTRACT_VERSION, MAX_LINKS, NO_COMMAND_SEQ,
};

use crate::plan::{CmdKind, Plan, Reply};

/// The driver under test.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DriverKind {
    /// `arm-plant`, the simulated arm.
    Sim,
    /// `arm-driver-udp` bridging to `arm-robot-emu`, which the checker starts per session.
    Udp,
    /// Any executable speaking the driver contract.
    Path(PathBuf),
}

impl DriverKind {
    /// `sim`, `udp`, or anything else as a path.
    pub fn parse(s: &str) -> Self {
        match s {
            "sim" => Self::Sim,
            "udp" => Self::Udp,
            p => Self::Path(PathBuf::from(p)),
        }
    }

    /// The executable to start, looked up in `bin_dir` for `sim` and `udp`.
    pub fn executable(&self, bin_dir: &Path) -> PathBuf {
        match self {
            Self::Sim => bin_dir.join("arm-plant"),
            Self::Udp => bin_dir.join("arm-driver-udp"),
            Self::Path(p) => p.clone(),
        }
    }
}

/// Binary name of the robot emulator the UDP driver talks to.
pub const ROBOT_EMU: &str = "arm-robot-emu";

/// What every session of one checker run shares.
#[derive(Debug, Clone)]
pub struct Env {
    /// Driver under test.
    pub driver: DriverKind,
    /// Where `arm-plant`, `arm-driver-udp` and `arm-robot-emu` are.
    pub bin_dir: PathBuf,
    /// Extra arguments for the driver (`--driver-arg`).
    pub driver_args: Vec<String>,
    /// Extra arguments for the robot emulator of `DriverKind::Udp` (`--robot-arg`).
    pub robot_args: Vec<String>,
    /// Parent of the session directories.
    pub work_dir: PathBuf,
    /// Domain prefix of this run (`chk<pid>`); a session's domain is `<tag>-<session>`.
    pub tag: String,
    /// How the checker waits for sensor samples.
    pub wait: WaitConfig,
    /// How long the driver may take to publish its first sample.
    pub connect_timeout: Duration,
    /// How long the driver may take to exit after its last sample or a signal before the
    /// checker kills it.
    pub exit_timeout: Duration,
}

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

/// A sensor sample as the checker received it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Seen {
    /// `header.seq`.
    pub seq: u64,
    /// `header.flags`.
    pub flags: u32,
    /// `header.contract_version`.
    pub contract_version: u32,
    /// `header.n_links`.
    pub n_links: u32,
    /// `sim_time_s`.
    pub sim_time_s: f64,
    /// `t_publish_ns`.
    pub t_publish_ns: u64,
    /// `monotonic_ns()` right after receiving it.
    pub t_receive_ns: u64,
    /// `applied_cmd_seq`.
    pub applied_cmd_seq: u64,
    /// `applied_torque_nm`.
    pub applied_torque_nm: [f64; MAX_LINKS],
}

impl Seen {
    /// Carries `flag`.
    pub fn has(&self, flag: u32) -> bool {
        self.flags & flag == flag
    }

    /// The last sample of a run (`FLAG_STOPPING`).
    pub fn stopping(&self) -> bool {
        self.has(SensorSample::FLAG_STOPPING)
    }

    /// In the safe state (`FLAG_SAFE_STATE`).
    pub fn safe(&self) -> bool {
        self.has(SensorSample::FLAG_SAFE_STATE)
    }

    /// Reports a command as applied.
    pub fn applied(&self) -> Option<u64> {
        (self.applied_cmd_seq != NO_COMMAND_SEQ).then_some(self.applied_cmd_seq)
    }
}

/// A command the checker sent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sent {
    /// `header.seq` (the sample answered).
    pub seq: u64,
    /// What it was meant to be.
    pub kind: CmdKind,
    /// `header.flags`.
    pub flags: u32,
    /// `torque_nm` as sent.
    pub torque_nm: [f64; MAX_LINKS],
    /// `monotonic_ns()` right after sending.
    pub t_sent_ns: u64,
}

/// How the driver process ended.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ExitInfo {
    /// Exit code, if it exited.
    pub code: Option<i32>,
    /// Signal that killed it, if any.
    pub signal: Option<i32>,
    /// `monotonic_ns()` when the checker saw it gone (polled every few ms).
    pub t_exit_ns: u64,
    /// The checker had to kill it (it did not exit by itself in time).
    pub killed_by_checker: bool,
}

impl ExitInfo {
    /// "exit 0", "exit 1", "killed by signal 9".
    pub fn describe(&self) -> String {
        match (self.code, self.signal) {
            (Some(c), _) => format!("exit {c}"),
            (None, Some(s)) => format!("killed by signal {s}"),
            _ => "unknown exit".to_owned(),
        }
    }
}

/// Everything one session produced.
#[derive(Debug, Clone)]
pub struct SessionRecord {
    /// Session name.
    pub name: &'static str,
    /// iceoryx2 domain used.
    pub domain: String,
    /// The driver's `--log-dir`.
    pub dir: PathBuf,
    /// Links n of the scenario.
    pub n: usize,
    /// Loop period of the scenario [ns].
    pub period_ns: u64,
    /// `safety.command_timeout_periods`.
    pub timeout_periods: u64,
    /// Per-joint torque limits [N m].
    pub torque_limit: Vec<f64>,
    /// `safety.safe_action`.
    pub safe_action: SafeAction,
    /// `--cycles` given.
    pub cycles: u64,
    /// Samples in the order received.
    pub samples: Vec<Seen>,
    /// Commands in the order sent.
    pub sent: Vec<Sent>,
    /// Signal sent to the driver and when (`monotonic_ns()`).
    pub signal: Option<(Signal, u64)>,
    /// How the driver ended (None: still running when the checker gave up, then killed).
    pub exit: Option<ExitInfo>,
    /// A failure of the session itself (driver did not start, no sample, checker error).
    pub error: Option<String>,
    /// `plant_summary.json`, parsed (Err: why not).
    pub summary: std::result::Result<serde_json::Value, String>,
    /// Data rows of `plant.csv` after its header (Err: missing, empty, no header).
    pub csv_rows: std::result::Result<u64, String>,
    /// The driver's stdout + stderr.
    pub driver_log: String,
    /// Wall time of the session [s].
    pub wall_s: f64,
    /// CPU time the hypervisor took from this VM during the session [ms] (/proc/stat steal,
    /// all CPUs, ±10 ms); `None` where it cannot be read. Reported with the timing clauses,
    /// against which a person judges them.
    pub host_steal_ms: Option<f64>,
}

impl SessionRecord {
    /// An empty record of a session of `cycles` ticks of scenario `s`.
    pub fn new(
        name: &'static str,
        domain: String,
        dir: PathBuf,
        s: &Scenario,
        cycles: u64,
    ) -> Self {
        let capacity = cycles.min(100_000) as usize + 16;
        Self {
            name,
            domain,
            dir,
            n: s.n(),
            period_ns: (s.dt() * 1e9).round() as u64,
            timeout_periods: u64::from(s.safety.command_timeout_periods),
            torque_limit: s.torque_limit(),
            safe_action: s.safety.safe_action,
            cycles,
            samples: Vec::with_capacity(capacity),
            sent: Vec::with_capacity(capacity),
            signal: None,
            exit: None,
            error: None,
            summary: Err("not read".to_owned()),
            csv_rows: Err("not read".to_owned()),
            driver_log: String::new(),
            wall_s: 0.0,
            host_steal_ms: None,
        }
    }

    /// An empty record of the paper scenario (2 links at 1 kHz) with a 2-period timeout
    /// (whatever the scenario's default) and ±100 N m torque limits (unit tests).
    #[cfg(test)]
    pub(crate) fn for_test(name: &'static str) -> Self {
        Self {
            torque_limit: vec![100.0, 100.0],
            timeout_periods: 2,
            ..Self::new(
                name,
                "d".into(),
                PathBuf::from("/nonexistent"),
                &Scenario::paper_two_link(),
                0,
            )
        }
    }
}

impl SessionRecord {
    /// Samples without the final `FLAG_STOPPING` one.
    pub fn ticks(&self) -> impl Iterator<Item = &Seen> {
        self.samples.iter().filter(|s| !s.stopping())
    }

    /// The first sample with this `seq` (not the stopping one).
    pub fn sample(&self, seq: u64) -> Option<&Seen> {
        self.ticks().find(|s| s.seq == seq)
    }

    /// The command answering `seq`.
    pub fn command(&self, seq: u64) -> Option<&Sent> {
        self.sent.iter().find(|c| c.seq == seq)
    }

    /// The last lines of the driver's log, for error messages.
    pub fn log_tail(&self, lines: usize) -> String {
        let all: Vec<&str> = self
            .driver_log
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .collect();
        all[all.len().saturating_sub(lines)..].join(" / ")
    }

    /// What went wrong with the session itself, with the driver's last words.
    pub fn failure_note(&self) -> String {
        let mut s = self.error.clone().unwrap_or_default();
        if let Some(e) = &self.exit {
            if !s.is_empty() {
                s.push_str("; ");
            }
            s.push_str(&format!("driver {}", e.describe()));
        }
        let tail = self.log_tail(4);
        if !tail.is_empty() {
            s.push_str(&format!("; driver log ({}): {tail}", self.dir.display()));
        }
        s
    }
}

/// A child process killed (SIGKILL) and reaped on drop unless it is gone already, so no
/// driver or emulator outlives the checker's session.
struct Proc {
    child: Child,
    done: Option<std::process::ExitStatus>,
}

impl Proc {
    fn pid(&self) -> Pid {
        Pid::from_raw(self.child.id() as i32)
    }

    fn poll(&mut self) -> Option<std::process::ExitStatus> {
        if self.done.is_none() {
            self.done = self.child.try_wait().ok().flatten();
        }
        self.done
    }

    fn signal(&self, sig: Signal) {
        if self.done.is_none() {
            let _ = kill(self.pid(), sig);
        }
    }

    /// Waits until it exits or `until`; `Some(status)` if it did.
    fn wait_until(&mut self, until: Instant) -> Option<std::process::ExitStatus> {
        loop {
            if let Some(s) = self.poll() {
                return Some(s);
            }
            if Instant::now() >= until {
                return None;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// SIGTERM, then SIGKILL after `grace`.
    fn stop(&mut self, grace: Duration) -> Option<std::process::ExitStatus> {
        if let Some(s) = self.poll() {
            return Some(s);
        }
        self.signal(Signal::SIGTERM);
        if let Some(s) = self.wait_until(Instant::now() + grace) {
            return Some(s);
        }
        self.signal(Signal::SIGKILL);
        self.wait_until(Instant::now() + Duration::from_secs(2))
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.poll().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn exit_info(status: std::process::ExitStatus, killed_by_checker: bool) -> ExitInfo {
    ExitInfo {
        code: status.code(),
        signal: status.signal(),
        t_exit_ns: monotonic_ns(),
        killed_by_checker,
    }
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

/// Deletes what the domain keeps for its lifetime (iceoryx2's node counter, the doorbells);
/// without this every run leaves them behind.
fn remove_domain_counter(domain: &str) {
    arm_service::remove_domain_leftovers(domain);
}

/// Starts `arm-robot-emu --bind 127.0.0.1:0` and returns it with the address from its first
/// stdout line (`listening 127.0.0.1:PORT`); the rest of its output goes to `robot-emu.log`.
fn start_emulator(env: &Env, dir: &Path, config: &Path) -> Result<(Proc, String)> {
    let exe = env.bin_dir.join(ROBOT_EMU);
    let err_log = fs::File::create(dir.join("robot-emu.log"))?;
    let mut child = Command::new(&exe)
        .args(["--bind", "127.0.0.1:0", "--mode", "realtime", "--config"])
        .arg(config)
        .args(&env.robot_args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(err_log.try_clone()?)
        .spawn()
        .with_context(|| format!("starting {} (build it, or pass --bin-dir)", exe.display()))?;
    let stdout = child.stdout.take().context("emulator stdout")?;
    let mut proc = Proc { child, done: None };
    let (tx, rx) = mpsc::channel();
    let mut log = err_log;
    std::thread::spawn(move || {
        let mut lines = BufReader::new(stdout).lines();
        let first = lines.next();
        let _ = tx.send(first.map(|l| l.unwrap_or_default()));
        // Keep draining so the emulator never blocks on a full pipe.
        for l in lines.map_while(std::result::Result::ok) {
            let _ = writeln!(log, "{l}");
        }
    });
    let first = match rx.recv_timeout(env.connect_timeout) {
        Ok(Some(l)) => l,
        Ok(None) => {
            let st = proc.stop(Duration::from_millis(500));
            bail!(
                "{} closed stdout without printing `listening ADDR` ({})",
                exe.display(),
                st.map_or("still running".to_owned(), |s| s.to_string())
            );
        }
        Err(_) => {
            proc.stop(Duration::from_millis(500));
            bail!(
                "{} printed no `listening ADDR` line within {:?}",
                exe.display(),
                env.connect_timeout
            );
        }
    };
    let addr = first
        .trim()
        .strip_prefix("listening ")
        .map(str::trim)
        .filter(|a| !a.is_empty())
        .with_context(|| {
            format!(
                "{}: expected `listening ADDR`, got {first:?}",
                exe.display()
            )
        })?
        .to_owned();
    Ok((proc, addr))
}

/// The checker's estimator + controller, fed like `arm-estimator` / `arm-controller` are.
struct Core {
    n: usize,
    est: Estimator,
    ctl: Controller,
    compensation: bool,
}

impl Core {
    fn new(design: &Design, scenario: &Scenario) -> Self {
        Self {
            n: scenario.n(),
            est: Estimator::new(design, scenario),
            ctl: Controller::new(design, scenario.ndo.compensation),
            compensation: scenario.ndo.compensation,
        }
    }

    /// (u, u_c) answering `s`.
    fn step(&mut self, s: &SensorSample) -> ([f64; MAX_LINKS], [f64; MAX_LINKS]) {
        let n = self.n;
        let mut y = [0.0; 2 * MAX_LINKS];
        y[..n].copy_from_slice(&s.link_pos_rad[..n]);
        y[n..2 * n].copy_from_slice(&s.motor_pos_rad[..n]);
        let e = self.est.step(&y[..2 * n], &s.applied_torque_nm[..n]);
        let (x_tilde, f_hat) = (e.x_tilde, e.f_hat);
        let c = self.ctl.step(&x_tilde[..4 * n], &f_hat[..2 * n]);
        (c.u, c.u_c)
    }
}

/// Runs one session. Never fails: what went wrong is in [`SessionRecord::error`], so the
/// clauses depending on it fail with the reason.
pub fn run_session(env: &Env, design: &Design, spec: SessionSpec) -> SessionRecord {
    let t0 = Instant::now();
    let cpu0 = arm_service::CpuTimes::now();
    let domain = session_domain(&env.tag, spec.name);
    let dir = env.work_dir.join(spec.name);
    let s = &spec.scenario;
    let mut rec = SessionRecord::new(spec.name, domain.clone(), dir.clone(), s, spec.cycles);
    if let Err(e) = drive(env, design, spec, &mut rec) {
        rec.error = Some(format!("{e:#}"));
    }
    remove_domain_counter(&domain);
    rec.summary = fs::read_to_string(dir.join("plant_summary.json"))
        .map_err(|e| format!("plant_summary.json: {e}"))
        .and_then(|t| {
            serde_json::from_str(&t).map_err(|e| format!("plant_summary.json does not parse: {e}"))
        });
    rec.csv_rows = count_csv_rows(&dir.join("plant.csv"));
    rec.driver_log = fs::read_to_string(dir.join("driver.log")).unwrap_or_default();
    if dir.is_dir() {
        // Best effort: what the checker saw and sent, for looking into a failed clause.
        let _ = fs::write(dir.join("checker_samples.csv"), samples_csv(&rec));
        let _ = fs::write(dir.join("checker_commands.csv"), commands_csv(&rec));
    }
    rec.wall_s = t0.elapsed().as_secs_f64();
    rec.host_steal_ms = cpu0
        .zip(arm_service::CpuTimes::now())
        .map(|(a, b)| a.steal_ms(b));
    rec
}

/// The samples as CSV: `seq,flags,t_publish_ns,t_receive_ns,sim_time_s,applied_cmd_seq,u1..un`
/// (`applied_cmd_seq` empty for `NO_COMMAND_SEQ`).
fn samples_csv(rec: &SessionRecord) -> String {
    let n = rec.n;
    let mut out = String::from("seq,flags,t_publish_ns,t_receive_ns,sim_time_s,applied_cmd_seq");
    for i in 1..=n {
        out.push_str(&format!(",u{i}"));
    }
    out.push('\n');
    for s in &rec.samples {
        out.push_str(&format!(
            "{},{},{},{},{},{}",
            s.seq,
            s.flags,
            s.t_publish_ns,
            s.t_receive_ns,
            s.sim_time_s,
            s.applied().map_or(String::new(), |k| k.to_string())
        ));
        for u in &s.applied_torque_nm[..n] {
            out.push_str(&format!(",{u}"));
        }
        out.push('\n');
    }
    out
}

/// The commands as CSV: `seq,kind,flags,t_sent_ns,u1..un`.
fn commands_csv(rec: &SessionRecord) -> String {
    let n = rec.n;
    let mut out = String::from("seq,kind,flags,t_sent_ns");
    for i in 1..=n {
        out.push_str(&format!(",u{i}"));
    }
    out.push('\n');
    for c in &rec.sent {
        out.push_str(&format!(
            "{},{:?},{},{}",
            c.seq, c.kind, c.flags, c.t_sent_ns
        ));
        for u in &c.torque_nm[..n] {
            out.push_str(&format!(",{u}"));
        }
        out.push('\n');
    }
    out
}

/// Data rows of a CSV file with a header line.
pub fn count_csv_rows(path: &Path) -> std::result::Result<u64, String> {
    let text = fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header = lines
        .next()
        .ok_or_else(|| format!("{} is empty", path.display()))?;
    let is_number = |f: &str| f.trim().parse::<f64>().is_ok();
    if header.split(',').all(is_number) {
        return Err(format!("{} has no header line", path.display()));
    }
    Ok(lines.count() as u64)
}

fn drive(env: &Env, design: &Design, spec: SessionSpec, rec: &mut SessionRecord) -> Result<()> {
    let dir = &rec.dir;
    if dir.exists() {
        fs::remove_dir_all(dir).with_context(|| format!("clearing {}", dir.display()))?;
    }
    fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let config = dir.join("scenario.toml");
    write_scenario(&config, &spec.scenario)?;
    let n = rec.n;
    let limits = rec.torque_limit.clone();
    let period = Duration::from_nanos(rec.period_ns);

    // Both endpoints exist before the driver starts: it waits for them, and with history 0
    // a subscriber opened later would miss sample 0.
    let (est_node, _) = create_node(&rec.domain, "arm-estimator-checker")
        .context("creating the checker's estimator node")?;
    let (ctl_node, _) = create_node(&rec.domain, "arm-controller-checker")
        .context("creating the checker's controller node")?;
    let mut rx =
        SampleRx::<SensorSample>::open(&est_node, env.wait).context("opening arm/sensor")?;
    let mut tx = SampleTx::<TorqueCommand>::open(&ctl_node).context("opening arm/command")?;

    let mut emulator = None;
    let mut driver_args: Vec<String> = vec![
        "--config".into(),
        config.display().to_string(),
        "--domain".into(),
        rec.domain.clone(),
        "--log-dir".into(),
        dir.display().to_string(),
        "--mode".into(),
        "realtime".into(),
        "--wait".into(),
        "event".into(),
        "--cycles".into(),
        spec.cycles.to_string(),
    ];
    if env.driver == DriverKind::Udp {
        let (emu, addr) = start_emulator(env, dir, &config)?;
        emulator = Some(emu);
        driver_args.extend(["--robot-addr".into(), addr]);
    }
    driver_args.extend(env.driver_args.iter().cloned());
    let exe = env.driver.executable(&env.bin_dir);
    let log = fs::File::create(dir.join("driver.log"))?;
    let child = Command::new(&exe)
        .args(&driver_args)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting the driver {}", exe.display()))?;
    let mut driver = Proc { child, done: None };

    let mut core = Core::new(design, &spec.scenario);
    let mut plan = spec.plan;
    let t_start = Instant::now();
    let mut t_first: Option<Instant> = None;
    // Generous: the driver's own cycle budget plus slack for start-up and safe-state ticks.
    let run_budget = period.mul_f64(spec.cycles as f64 * 1.5) + Duration::from_secs(5);
    let result: Result<()> = loop {
        if stop_requested() {
            break Err(anyhow::anyhow!("interrupted (SIGINT/SIGTERM)"));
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
                let seen = Seen {
                    seq: smp.header.seq,
                    flags: smp.header.flags,
                    contract_version: smp.header.contract_version,
                    n_links: smp.header.n_links,
                    sim_time_s: smp.sim_time_s,
                    t_publish_ns: smp.t_publish_ns,
                    t_receive_ns: t_rx,
                    applied_cmd_seq: smp.applied_cmd_seq,
                    applied_torque_nm: smp.applied_torque_nm,
                };
                rec.samples.push(seen);
                if seen.stopping() {
                    break Ok(());
                }
                let (u, u_c) = core.step(&smp);
                let t_est = monotonic_ns();
                let step = plan.on_sample(seen.seq, seen.safe());
                let (kind, torque, flags, version) = match step.reply {
                    Reply::Silent => (None, u, 0, CONTRACT_VERSION),
                    Reply::Good { rearm } => {
                        let f = if rearm { TorqueCommand::FLAG_REARM } else { 0 };
                        (Some(CmdKind::Good), u, f, CONTRACT_VERSION)
                    }
                    Reply::Inject(inj) => {
                        let mut t = u;
                        for i in 0..n {
                            if inj.link.is_none_or(|l| l == i) {
                                t[i] = match inj.kind {
                                    CmdKind::OverLimit => inj.value * limits[i],
                                    _ => inj.value,
                                };
                            }
                        }
                        (Some(inj.kind), t, 0, CONTRACT_VERSION)
                    }
                    Reply::BadContract => (Some(CmdKind::BadContract), u, 0, CONTRACT_VERSION + 1),
                };
                if let Some(kind) = kind {
                    let flags = flags
                        | if core.compensation {
                            TorqueCommand::FLAG_COMPENSATION_ON
                        } else {
                            0
                        };
                    let sent = tx.send_with(|c| {
                        c.header = SampleHeader::new(n as u32, seen.seq);
                        c.header.contract_version = version;
                        c.header.flags = flags;
                        c.sim_time_s = smp.sim_time_s;
                        c.t_sensor_publish_ns = smp.t_publish_ns;
                        c.t_est_receive_ns = t_rx;
                        c.t_est_publish_ns = t_est;
                        c.t_receive_ns = t_est;
                        c.torque_nm[..n].copy_from_slice(&torque[..n]);
                        c.u_c_nm[..n].copy_from_slice(&u_c[..n]);
                        let now = monotonic_ns();
                        c.compute_ns = now - t_rx;
                        c.t_publish_ns = now;
                    });
                    let t_sent = monotonic_ns();
                    match sent {
                        Ok(()) | Err(arm_service::SendError::Notify(_)) => rec.sent.push(Sent {
                            seq: seen.seq,
                            kind,
                            flags,
                            torque_nm: torque,
                            t_sent_ns: t_sent,
                        }),
                        Err(e) => break Err(e).context("sending a torque command"),
                    }
                }
                if let Some(sig) = step.signal {
                    driver.signal(sig);
                    rec.signal = Some((sig, monotonic_ns()));
                }
                // Cheap (one waitpid) and bounded: every 256 samples.
                if rec.samples.len().is_multiple_of(256) && driver.poll().is_some() {
                    break Ok(());
                }
            }
            Ok(None) => {
                if let Some(st) = driver.poll() {
                    if t_first.is_none() {
                        break Err(anyhow::anyhow!(
                            "the driver exited ({st}) before publishing a sample"
                        ));
                    }
                    break Ok(());
                }
                match t_first {
                    None if t_start.elapsed() > env.connect_timeout => {
                        break Err(anyhow::anyhow!(
                            "no sensor sample within {:?} of starting the driver",
                            env.connect_timeout
                        ));
                    }
                    Some(t) if t.elapsed() > run_budget => {
                        break Err(anyhow::anyhow!(
                            "the driver was still running {:?} after its first sample \
                             (--cycles {})",
                            run_budget,
                            spec.cycles
                        ));
                    }
                    _ => {}
                }
            }
            Err(RecvError::Stop) => break Err(anyhow::anyhow!("interrupted (SIGINT/SIGTERM)")),
            Err(e) => break Err(e).context("receiving sensor samples"),
        }
    };

    // Let the driver exit by itself (it published its last sample, got a signal, or
    // failed); kill it if it does not. After a failure of the session, stop it at once.
    let until = if result.is_ok() {
        Instant::now() + env.exit_timeout
    } else {
        Instant::now()
    };
    rec.exit = match driver.wait_until(until) {
        Some(st) => Some(exit_info(st, false)),
        None => driver
            .stop(Duration::from_secs(1))
            .map(|st| exit_info(st, true)),
    };
    if let Some(mut emu) = emulator {
        emu.stop(Duration::from_secs(2));
    }
    drop(rx);
    drop(tx);
    drop(est_node);
    drop(ctl_node);
    result
}
