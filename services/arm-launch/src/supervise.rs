//! One run's processes: start the recorder (unless `--no-record`), then estimator,
//! controller and driver with their arguments, then watch them. If one of the loop's three
//! fails (exits with an error, is killed or is stopped), its log's tail is the run's error
//! and the others are stopped (SIGTERM): at once if it is the driver; if it is the estimator
//! or the controller, once the driver's watchdog has put the arm in its safe state for it
//! (see `Watch::run`). Ctrl-C / SIGTERM to the launcher is forwarded as SIGINT; whatever
//! ignores the stop for 5 s is killed, so no process outlives the launcher (and if the
//! launcher itself is killed, its children get SIGTERM: `arm_ipc::parent`). The recorder is an onlooker: its failure is
//! a warning, never the loop's end, and it is stopped once the loop's processes have exited.

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use arm_ipc::parent::LAUNCHER_PID_ENV;
use arm_ipc::{RunMode, WaitStrategy};
use arm_schema::{Fault, RoleSpec, Topology};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;

use crate::args::{value_name, Args};
use crate::placement::{stage_priority, Pins};
use crate::script::ParamScript;

/// How long a process may take to stop after SIGINT/SIGTERM before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(5);

/// How long the driver may take to say why commands went stale after a stage failed,
/// before the launcher stops the run anyway: a hang guard, far beyond the driver's
/// watchdog and its search for the cause.
const PEER_FAULT_GRACE: Duration = Duration::from_secs(30);

/// How long the recorder may take to subscribe before the run goes on without it.
const RECORDER_READY: Duration = Duration::from_secs(10);

/// The recording of a run, in its folder.
pub const RECORDING_FILE: &str = "run.mcap";

/// How one run's processes ended.
#[derive(Debug, Default)]
pub struct Outcome {
    /// Why the run did not end normally (a loop process failed, or the user interrupted).
    pub failure: Option<String>,
    /// What went wrong with the recording (the run itself is unaffected).
    pub recorder: Option<String>,
    /// What went wrong with another onlooker (the bridge; the run itself is unaffected).
    pub onlookers: Option<String>,
    /// The failure was the estimator's or the controller's while the driver ran: the
    /// driver's safe stop, if it has one, is the run's end.
    pub peer_failed: bool,
    /// What the launcher saw the driver do about it.
    pub peer_note: Option<String>,
}

/// Starts the processes of one run (logs in `dir`) and waits for them.
pub fn supervise(
    args: &Args,
    topology: &Topology,
    config: &Path,
    dir: &Path,
    ndo: bool,
    script: Option<&ParamScript>,
    stop: &AtomicBool,
) -> Result<Outcome> {
    let bin_dir = match &args.bin_dir {
        Some(d) => d.clone(),
        None => std::env::current_exe()?
            .parent()
            .map(Path::to_path_buf)
            .context("locating the service binaries")?,
    };
    let pins = Pins::of_args(args, topology);
    let mut children: Vec<(String, Child)> = Vec::new();
    let mut recorder_note = None;
    let mut onlookers = Vec::new();
    let mut recording = false;
    if !args.no_record {
        match start_recorder(args, &bin_dir, dir, pins.spare_core()) {
            Ok(child) => {
                onlookers.push(child);
                recording = true;
            }
            Err(e) => recorder_note = Some(format!("no recording: {e:#}")),
        }
    }
    if args.bridge {
        match start_bridge(args, &bin_dir, config, dir, pins.spare_core()) {
            Ok(child) => onlookers.push(child),
            Err(e) => eprintln!("arm-launch: no bridge: {e:#}"),
        }
    }
    let driver = topology.driver();
    // The stages first, in data-flow order, so that each is subscribed before the driver's
    // first sample (services keep no history).
    for stage in topology.stages() {
        let mut a = service_args(args, config, dir, pins.of(&stage.name), stage);
        a.extend(role_args(stage, ndo));
        let exe = binary(&bin_dir, &stage.binary);
        children.push(spawn(dir, &stage.name, exe, a)?);
    }
    if let Some(script) = script {
        // Scheduled by cycle before the driver's first sample, so the run does not depend
        // on when the changes arrive.
        if let Err(e) = script.apply(&args.domain) {
            let mut watch = Watch::new(children, onlookers, dir, &driver.name);
            watch.failure = Some(format!("the parameter script failed: {e:#}"));
            let mut outcome = watch.run(dir, stop)?;
            outcome.recorder = recorder_note.or(outcome.recorder);
            return Ok(outcome);
        }
    }
    let mut drv_args = service_args(args, config, dir, pins.of(&driver.name), driver);
    drv_args.extend(role_args(driver, ndo));
    if wake_ahead(args, &pins) {
        drv_args.push("--wake-ahead".into());
    }
    if recording && args.mode == RunMode::Lockstep {
        // No deadline to keep: the loop waits for the recorder rather than outrun its queues.
        drv_args.push("--await-recorder".into());
    }
    let (driver_exe, driver_args) = driver_command(args, driver, &bin_dir, drv_args)?;
    children.push(spawn(dir, &driver.name, driver_exe, driver_args)?);
    let mut outcome = Watch::new(children, onlookers, dir, &driver.name).run(dir, stop)?;
    outcome.recorder = recorder_note.or(outcome.recorder);
    Ok(outcome)
}

/// A text field of a role.
type Field = fn(&RoleSpec) -> &str;

/// A role's executable: an absolute path as given; a name, or a relative path, from the
/// launcher's folder (`--bin-dir`), so a topology file works from any working directory.
fn binary(bin_dir: &Path, name: &str) -> PathBuf {
    bin_dir.join(name)
}

/// What a role gets beyond the common arguments: the table's `args` (`{ndo}` is `on` or
/// `off`), and its services and file names where its row differs from the default loop's
/// row of that name (a role the default loop does not have gets them all), so that the
/// default loop's command lines stay those every driver knows.
fn role_args(role: &RoleSpec, ndo: bool) -> Vec<String> {
    let ndo = if ndo { "on" } else { "off" };
    let mut v: Vec<String> = role.args.iter().map(|a| a.replace("{ndo}", ndo)).collect();
    let default = Topology::default_loop();
    let known = default.role(&role.name);
    let differs = |get: Field| known.is_none_or(|k| get(k) != get(role));
    let named: [(&str, Field); 6] = [
        ("--role-name", |r| &r.name),
        ("--input-service", |r| &r.input.service),
        ("--output-service", |r| &r.output.service),
        ("--node-name", |r| &r.node),
        ("--log-name", |r| &r.log),
        ("--summary-name", |r| &r.summary),
    ];
    for (flag, get) in named {
        if differs(get) {
            v.extend([flag.to_owned(), get(role).to_owned()]);
        }
    }
    v
}

/// Starts `arm-record` into `dir/run.mcap` on `cpu` and waits until it has subscribed, so
/// that it records the driver's first sample. A recorder that exits or does not get ready
/// is stopped and the run goes on without it.
fn start_recorder(
    args: &Args,
    bin_dir: &Path,
    dir: &Path,
    cpu: Option<usize>,
) -> Result<(String, Child)> {
    let mut a: Vec<String> = vec![
        "--out".into(),
        dir.join(RECORDING_FILE).display().to_string(),
    ];
    if let Some(name) = &args.arm_name {
        // One arm of several: its topics are its own when recordings are viewed together.
        a.extend(["--topic-prefix".into(), format!("/{name}")]);
    }
    start_onlooker(args, bin_dir, dir, cpu, ("recorder", "arm-record"), a)
}

/// Starts `arm-bridge` for this run (stats in `dir/bridge.json`), like the recorder: an
/// onlooker that never fails the run.
fn start_bridge(
    args: &Args,
    bin_dir: &Path,
    config: &Path,
    dir: &Path,
    cpu: Option<usize>,
) -> Result<(String, Child)> {
    let config = fs::canonicalize(config).unwrap_or_else(|_| config.to_path_buf());
    let mut a: Vec<String> = vec![
        "--stats".into(),
        dir.join(BRIDGE_STATS_FILE).display().to_string(),
        "--config".into(),
        config.display().to_string(),
    ];
    a.extend(args.bridge_args.iter().cloned());
    start_onlooker(args, bin_dir, dir, cpu, ("bridge", "arm-bridge"), a)
}

/// The bridge's stats in a run's folder.
pub const BRIDGE_STATS_FILE: &str = "bridge.json";

/// Starts onlooker `exe` as `name` with `extra` arguments (and the domain, topology, core
/// and a ready file) and waits until it has subscribed. One that exits or does not get ready
/// is stopped, and the run goes on without it.
fn start_onlooker(
    args: &Args,
    bin_dir: &Path,
    dir: &Path,
    cpu: Option<usize>,
    (name, exe): (&str, &str),
    extra: Vec<String>,
) -> Result<(String, Child)> {
    let ready = dir.join(format!("{name}.ready"));
    let _ = fs::remove_file(&ready);
    let mut a: Vec<String> = vec![
        "--domain".into(),
        args.domain.clone(),
        "--ready-file".into(),
        ready.display().to_string(),
    ];
    a.extend(extra);
    if let Some(c) = cpu {
        a.extend(["--cpu".into(), c.to_string()]);
    }
    if let Some(t) = &args.topology {
        // Absolute, like the binaries' paths: the onlooker watches the same loop.
        let t = fs::canonicalize(t).unwrap_or_else(|_| t.clone());
        a.extend(["--topology".into(), t.display().to_string()]);
    }
    let (name, mut child) = spawn(dir, name, bin_dir.join(exe), a)?;
    let t0 = Instant::now();
    while !ready.exists() {
        let exited = child.try_wait()?;
        if exited.is_some() || t0.elapsed() > RECORDER_READY {
            let _ = child.kill();
            let _ = child.wait();
            let why = exited.map_or_else(
                || format!("not subscribed after {} s", RECORDER_READY.as_secs()),
                |st| format!("exited ({st})"),
            );
            let tail = log_tail(&dir.join(format!("{name}.log")), 4);
            anyhow::bail!("the {name} {why}:\n{tail}");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = fs::remove_file(&ready);
    Ok((name, child))
}

/// The arguments every service gets: config, domain, log folder, mode, wait, priority and
/// core of its role.
fn service_args(
    args: &Args,
    config: &Path,
    dir: &Path,
    cpu: Option<usize>,
    role: &RoleSpec,
) -> Vec<String> {
    let mut v: Vec<String> = vec![
        "--config".into(),
        config.display().to_string(),
        "--domain".into(),
        args.domain.clone(),
        "--log-dir".into(),
        dir.display().to_string(),
        "--mode".into(),
        value_name(&args.mode),
        "--wait".into(),
        value_name(&args.wait_strategy()),
        "--spin-us".into(),
        args.spin_us.to_string(),
        "--rt-priority".into(),
        stage_priority(args.effective_rt_priority(), role).to_string(),
    ];
    if let Some(c) = cpu {
        v.push("--cpu".into());
        v.push(c.to_string());
    }
    v
}

/// Whether the simulated plant rings the estimator's doorbell ahead of each sample (the
/// driver's `--wake-ahead`): only where the estimator cannot run before the driver blocks for
/// its command, that is both pinned to one core, the driver at the higher SCHED_FIFO priority,
/// the estimator sleeping on the doorbell. Other drivers get it as a `--driver-arg`.
fn wake_ahead(args: &Args, pins: &Pins) -> bool {
    args.driver == "sim"
        && args.mode == RunMode::Realtime
        && args.wait_strategy() == WaitStrategy::Futex
        && args.effective_rt_priority() > 0
        && pins.driver().is_some()
        && pins.driver() == pins.of("estimator")
}

/// The driver's executable (`--driver`) and its arguments: `common` plus `--cycles`, the
/// UDP bridge's robot address and the `--driver-arg`s.
fn driver_command(
    args: &Args,
    driver: &RoleSpec,
    bin_dir: &Path,
    mut common: Vec<String>,
) -> Result<(PathBuf, Vec<String>)> {
    if let Some(c) = args.cycles {
        common.extend(["--cycles".into(), c.to_string()]);
    }
    let exe = match args.driver.as_str() {
        "sim" => binary(bin_dir, &driver.binary),
        "udp" => {
            let addr = args
                .driver_addr
                .as_ref()
                .context("--driver udp needs --driver-addr HOST:PORT (the robot controller)")?;
            common.extend(["--robot-addr".into(), addr.clone()]);
            bin_dir.join("arm-driver-udp")
        }
        "ethercat" => {
            // The bus's interface: --driver-addr, else the scenario's [driver.ethercat].
            if let Some(iface) = &args.driver_addr {
                common.extend(["--interface".into(), iface.clone()]);
            }
            bin_dir.join("arm-driver-ethercat")
        }
        path => PathBuf::from(path),
    };
    common.extend(args.driver_args.iter().cloned());
    Ok((exe, common))
}

/// Starts `exe` with stdout and stderr into `dir/<name>.log`. The child gets the launcher's
/// pid (so that it dies with the launcher, `arm_ipc::parent`) and `NO_COLOR` (its log
/// is a file: no terminal colour codes in it).
fn spawn(dir: &Path, name: &str, exe: PathBuf, args: Vec<String>) -> Result<(String, Child)> {
    let path = dir.join(format!("{name}.log"));
    let log = fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?;
    let child = Command::new(&exe)
        .args(args)
        .env(LAUNCHER_PID_ENV, std::process::id().to_string())
        .env("NO_COLOR", "1")
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting {} (build with scripts/run.sh)", exe.display()))?;
    Ok((name.to_owned(), child))
}

/// Whether process `pid` is stopped (SIGSTOP, a debugger): state `T` or `t` in
/// `/proc/<pid>/stat`. `Child::try_wait` does not report a stopped child.
fn process_stopped(pid: u32) -> bool {
    let Ok(stat) = fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return false;
    };
    // The state follows the command name in parentheses, which may itself contain ')'.
    stat.rfind(')')
        .and_then(|i| stat[i + 1..].trim_start().chars().next())
        .is_some_and(|c| c == 'T' || c == 't')
}

/// The faults the driver names once it found why commands went stale
/// (`arm_driver::peers`): the end of the launcher's wait after a stage failed.
const PEER_FAULTS: [Fault; 4] = [
    Fault::ControllerLost,
    Fault::EstimatorLost,
    Fault::ControllerStopped,
    Fault::EstimatorStopped,
];

/// The peer fault the driver's log names (the SDK logs the fault as the field `fault=...`
/// when it enters the safe state or learns its cause), if any.
pub fn named_peer_fault(log: &str) -> Option<Fault> {
    strip_ansi(log).lines().find_map(|l| {
        PEER_FAULTS
            .into_iter()
            .find(|f| l.contains(&format!("fault={}", f.as_str())))
    })
}

/// A loop stage (estimator or controller) failed while the driver runs: the driver is left
/// to notice it itself; see [`Watch::run`].
#[derive(Debug)]
struct PeerFailure {
    since: Instant,
}

/// What the onlookers' ends say: the recorder's, and the others'.
#[derive(Debug, Default)]
struct OnlookerNotes {
    recorder: Vec<String>,
    others: Vec<String>,
}

/// The running processes of one run and what became of them.
struct Watch {
    children: Vec<(String, Child)>,
    /// Processes that only look on (the recorder): never the run's failure, stopped when
    /// the loop's processes are done.
    onlookers: Vec<(String, Child)>,
    status: HashMap<String, ExitStatus>,
    /// Processes found stopped (SIGSTOP): continued when the run is stopped, so that they
    /// take the stop and none is left behind.
    stopped: Vec<String>,
    /// Why the run did not end normally (the first failure, or the interrupt).
    failure: Option<String>,
    /// The failure is a stage's, and the driver has been left to put the arm in its safe
    /// state before the run is stopped.
    peer: Option<PeerFailure>,
    /// What the launcher saw of the driver's reaction to a stage's failure.
    peer_note: Option<String>,
    /// Whether the others were told to stop.
    forwarded: bool,
    /// When they were told (for the kill after [`STOP_GRACE`]).
    term_sent: Option<Instant>,
    /// The driver's name among the children (the topology's driver role).
    driver: String,
    /// The driver's log (`<driver>.log`), watched after a stage failed.
    driver_log: PathBuf,
}

impl Watch {
    fn new(
        children: Vec<(String, Child)>,
        onlookers: Vec<(String, Child)>,
        dir: &Path,
        driver: &str,
    ) -> Self {
        Self {
            children,
            onlookers,
            status: HashMap::new(),
            stopped: Vec::new(),
            failure: None,
            peer: None,
            peer_note: None,
            forwarded: false,
            term_sent: None,
            driver: driver.to_owned(),
            driver_log: dir.join(format!("{driver}.log")),
        }
    }

    /// Polls until every process has exited; how the run ended.
    ///
    /// A failed (dead or stopped) estimator or controller is a fault of the loop, and the
    /// driver's stale-command watchdog is what puts the arm in its safe state for it: the
    /// launcher lets the watchdog act first instead of stopping the driver. Stopping it at
    /// once (as this did) made the driver take its clean-shutdown path before its watchdog
    /// tripped, so a lost controller ended as an interrupted run with no safe stop. Telling
    /// the driver to stop "as a fault" would need a second way into the safe state, beside
    /// the watchdog, in every driver; the watchdog already names the cause (`controller_lost`,
    /// `estimator_stopped`, ...), the same as without a launcher. So the launcher waits until
    /// the driver exits by itself or its log names that fault, bounded by
    /// [`PEER_FAULT_GRACE`] should the driver never say, and only then stops the rest.
    fn run(mut self, dir: &Path, stop: &AtomicBool) -> Result<Outcome> {
        while self.status.len() < self.children.len() {
            if stop.load(Ordering::SeqCst) && !self.forwarded {
                self.forwarded = true;
                self.failure.get_or_insert_with(|| {
                    "interrupted (SIGINT/SIGTERM): stopped all processes; logs kept".into()
                });
                self.signal_all(Signal::SIGINT);
                self.term_sent = Some(Instant::now());
            }
            self.reap(dir)?;
            if self.failure.is_some() && !self.forwarded && self.driver_is_done_with_peer() {
                self.forwarded = true;
                self.signal_all(Signal::SIGTERM);
                self.term_sent = Some(Instant::now());
            }
            // Processes that ignore the stop for 5 s are killed, so none is left behind.
            if self.term_sent.is_some_and(|t| t.elapsed() > STOP_GRACE) {
                self.signal_all(Signal::SIGKILL);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let notes = self.stop_onlookers(dir)?;
        let join = |v: Vec<String>| (!v.is_empty()).then(|| v.join("\n"));
        Ok(Outcome {
            failure: self.failure,
            recorder: join(notes.recorder),
            onlookers: join(notes.others),
            peer_failed: self.peer.is_some(),
            peer_note: self.peer_note,
        })
    }

    /// Whether the run may be stopped now: at once unless a stage failed; after a stage
    /// failed, once the driver exited or named the fault, or after [`PEER_FAULT_GRACE`].
    fn driver_is_done_with_peer(&mut self) -> bool {
        let Some(p) = &self.peer else {
            return true;
        };
        if self.status.contains_key(&self.driver) {
            return true;
        }
        let log = fs::read_to_string(&self.driver_log).unwrap_or_default();
        if let Some(f) = named_peer_fault(&log) {
            let note = format!(
                "the driver put the arm in its safe state ({f}); the launcher then stopped the \
                 run"
            );
            eprintln!("arm-launch: {note}");
            self.peer_note = Some(note);
            return true;
        }
        if p.since.elapsed() > PEER_FAULT_GRACE {
            let note = format!(
                "the driver did not name the fault within {PEER_FAULT_GRACE:?}; the launcher \
                 stopped the run"
            );
            eprintln!("arm-launch: {note}");
            self.peer_note = Some(note);
            return true;
        }
        false
    }

    /// Lets the onlookers finish what they saw (SIGINT; the recorder drains its queues and
    /// closes its file), killing any that takes longer than [`STOP_GRACE`]. What went wrong,
    /// if anything.
    fn stop_onlookers(&mut self, dir: &Path) -> Result<OnlookerNotes> {
        let mut notes = OnlookerNotes::default();
        for (name, child) in &mut self.onlookers {
            let mut st = child.try_wait()?;
            if st.is_none() {
                let _ = kill(Pid::from_raw(child.id() as i32), Signal::SIGINT);
                let t0 = Instant::now();
                while st.is_none() && t0.elapsed() < STOP_GRACE {
                    std::thread::sleep(Duration::from_millis(10));
                    st = child.try_wait()?;
                }
            }
            let mut note = None;
            let st = match st {
                Some(st) => st,
                None => {
                    let _ = child.kill();
                    note = Some(format!("{name} did not stop within {STOP_GRACE:?}; killed"));
                    child.wait()?
                }
            };
            if !st.success() && note.is_none() {
                let tail = log_tail(&dir.join(format!("{name}.log")), 4);
                note = Some(format!("{name} failed ({st}):\n{tail}"));
            }
            let to = if name == "recorder" {
                &mut notes.recorder
            } else {
                &mut notes.others
            };
            to.extend(note);
        }
        Ok(notes)
    }

    /// Records the processes that exited or were stopped; the first to fail becomes the
    /// failure. A stage's failure while the driver runs is left to the driver first.
    fn reap(&mut self, dir: &Path) -> Result<()> {
        let mut failed = None;
        let driver_running = !self.status.contains_key(&self.driver);
        for (name, child) in self.children.iter_mut() {
            if self.status.contains_key(name) {
                continue;
            }
            if let Some(st) = child.try_wait()? {
                self.status.insert(name.clone(), st);
                if !st.success() && self.failure.is_none() && failed.is_none() {
                    let tail = log_tail(&dir.join(format!("{name}.log")), 6);
                    failed = Some((name.clone(), format!("{name} failed ({st}):\n{tail}")));
                }
            } else if !self.stopped.contains(name) && process_stopped(child.id()) {
                self.stopped.push(name.clone());
                if self.failure.is_none() && failed.is_none() {
                    let what = format!(
                        "{name} (pid {}) is stopped (SIGSTOP or a debugger)",
                        child.id()
                    );
                    failed = Some((name.clone(), what));
                }
            }
        }
        if let Some((name, msg)) = failed {
            eprintln!("arm-launch: {}", msg.lines().next().unwrap_or(""));
            if *name != self.driver && driver_running && !self.forwarded {
                self.peer = Some(PeerFailure {
                    since: Instant::now(),
                });
            }
            self.failure = Some(msg);
        }
        Ok(())
    }

    /// Sends `sig` to every loop process still running; a stopped one is continued after a
    /// stop signal, so that it acts on it.
    fn signal_all(&self, sig: Signal) {
        for (name, child) in &self.children {
            if !self.status.contains_key(name) {
                let pid = Pid::from_raw(child.id() as i32);
                let _ = kill(pid, sig);
                if self.stopped.contains(name) && sig != Signal::SIGKILL {
                    let _ = kill(pid, Signal::SIGCONT);
                }
            }
        }
    }
}

/// `s` without terminal escape sequences (colour codes of a process that logs in colour).
pub fn strip_ansi(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut chars = s.chars().peekable();
    while let Some(c) = chars.next() {
        if c != '\u{1b}' {
            out.push(c);
            continue;
        }
        // CSI: ESC [ parameters, then a final byte in '@'..='~'; other escapes: ESC, any
        // intermediate bytes (' '..='/'), then one final byte.
        if chars.peek() == Some(&'[') {
            chars.next();
            for c in chars.by_ref() {
                if ('@'..='~').contains(&c) {
                    break;
                }
            }
        } else {
            for c in chars.by_ref() {
                if !(' '..='/').contains(&c) {
                    break;
                }
            }
        }
    }
    out
}

/// The last `lines` lines of a log, indented, for an error message (colour codes removed:
/// it goes into `summary.json`).
pub fn log_tail(path: &Path, lines: usize) -> String {
    let text = strip_ansi(&fs::read_to_string(path).unwrap_or_default());
    let v: Vec<&str> = text.lines().collect();
    v[v.len().saturating_sub(lines)..]
        .iter()
        .map(|l| format!("    {l}"))
        .collect::<Vec<_>>()
        .join("\n")
}

/// Removes the doorbells and node counter of `domain` once none of its processes runs
/// (another client, e.g. a recorder, may still be attached: then they stay). How many
/// files were removed.
pub fn remove_idle_domain_leftovers(domain: &str) -> usize {
    let Ok(config) = arm_ipc::domain_config(domain) else {
        return 0;
    };
    let idle = arm_ipc::list_peers(&config)
        .is_ok_and(|peers| peers.iter().all(|p| p.state != arm_ipc::PeerState::Alive));
    if idle {
        arm_ipc::remove_domain_leftovers(domain)
    } else {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::args::parse;

    #[test]
    fn the_default_loop_gets_its_usual_arguments_and_a_new_row_all_its_names() {
        let t = Topology::default_loop();
        assert_eq!(
            role_args(t.role("controller").unwrap(), true),
            ["--ndo", "on"]
        );
        assert_eq!(
            role_args(t.role("controller").unwrap(), false),
            ["--ndo", "off"]
        );
        assert!(role_args(t.role("estimator").unwrap(), true).is_empty());
        assert!(role_args(t.driver(), true).is_empty());
        let mut filter = t.role("estimator").unwrap().clone();
        filter.name = "filter".into();
        filter.node = "arm-filter".into();
        filter.input.service = "arm/estimate".into();
        filter.output.service = "arm/estimate/filtered".into();
        filter.log = "filter.csv".into();
        filter.summary = "filter_summary.json".into();
        assert_eq!(
            role_args(&filter, true).join(" "),
            "--role-name filter --input-service arm/estimate --output-service \
             arm/estimate/filtered --node-name arm-filter --log-name filter.csv --summary-name filter_summary.json"
        );
        let mut ctl = t.role("controller").unwrap().clone();
        ctl.input.service = "arm/estimate/filtered".into();
        assert_eq!(
            role_args(&ctl, false).join(" "),
            "--ndo off --input-service arm/estimate/filtered"
        );
    }

    #[test]
    fn each_role_gets_its_priority_step_and_core() {
        let t = Topology::default_loop();
        let role = |n: &str| t.role(n).unwrap();
        let a = parse(&["--domain", "d", "--rt-priority", "30"]);
        let est = service_args(
            &a,
            Path::new("c.toml"),
            Path::new("o"),
            Some(1),
            role("estimator"),
        );
        assert_eq!(
            est.join(" "),
            "--config c.toml --domain d --log-dir o --mode realtime --wait futex --spin-us 20 \
             --rt-priority 30 --cpu 1"
        );
        let drv = service_args(
            &a,
            Path::new("c.toml"),
            Path::new("o"),
            None,
            role("driver"),
        );
        assert!(drv.join(" ").ends_with("--rt-priority 32"), "{drv:?}");
        let lock = parse(&["--mode", "lockstep"]);
        let ctl = service_args(
            &lock,
            Path::new("c"),
            Path::new("o"),
            None,
            role("controller"),
        );
        assert!(
            ctl.join(" ")
                .contains("--mode lockstep --wait yield --spin-us 20 --rt-priority 0"),
            "{ctl:?}"
        );
    }

    #[test]
    fn the_driver_wakes_ahead_only_on_the_estimators_core_above_it_and_on_the_doorbell() {
        use arm_ipc::launch::Placement;
        let same = Pins::preset(&Topology::default_loop(), Placement::SameCore);
        assert!(wake_ahead(&parse(&[]), &same));
        assert!(!wake_ahead(
            &parse(&[]),
            &Pins::preset(&Topology::default_loop(), Placement::Spread)
        ));
        assert!(!wake_ahead(
            &parse(&[]),
            &Pins::preset(&Topology::default_loop(), Placement::DriverAlone)
        ));
        assert!(!wake_ahead(
            &parse(&[]),
            &Pins::preset(&Topology::default_loop(), Placement::None)
        ));
        for other in [
            &["--rt-priority", "0"][..],
            &["--wait", "event"],
            &["--wait", "yield"],
            &["--mode", "lockstep"],
            &["--driver", "udp"],
        ] {
            assert!(!wake_ahead(&parse(other), &same), "{other:?}");
        }
    }

    #[test]
    fn the_driver_is_the_simulator_the_udp_bridge_or_a_path() {
        let bin = Path::new("/b");
        let (exe, a) = driver_command(
            &parse(&["--cycles", "7", "--driver-arg=--x"]),
            Topology::default_loop().driver(),
            bin,
            vec!["c".into()],
        )
        .unwrap();
        assert_eq!(
            (exe, a),
            (
                bin.join("arm-driver-sim"),
                vec!["c".into(), "--cycles".into(), "7".into(), "--x".into()]
            )
        );
        let udp = parse(&["--driver", "udp", "--driver-addr", "127.0.0.1:9"]);
        let (exe, a) =
            driver_command(&udp, Topology::default_loop().driver(), bin, vec![]).unwrap();
        assert_eq!(exe, bin.join("arm-driver-udp"));
        assert_eq!(a, ["--robot-addr", "127.0.0.1:9"]);
        let e = driver_command(
            &parse(&["--driver", "udp"]),
            Topology::default_loop().driver(),
            bin,
            vec![],
        )
        .unwrap_err();
        assert!(e.to_string().contains("--driver-addr"), "{e}");
        let (exe, _) = driver_command(
            &parse(&["--driver", "/opt/my-arm"]),
            Topology::default_loop().driver(),
            bin,
            vec![],
        )
        .unwrap();
        assert_eq!(exe, PathBuf::from("/opt/my-arm"));
    }

    #[test]
    fn the_drivers_log_names_a_peer_fault_not_a_stale_command() {
        let entry = "[arm-driver-sim]  WARN no fresh valid torque command for 20 periods → safe \
                     state fault=stale_command cycle=900";
        assert_eq!(named_peer_fault(entry), None);
        let named = format!(
            "{entry}\n[arm-driver-sim]  WARN no fresh valid torque command for 20 periods \
             (arm-controller (pid 7) is dead) \x1b[3mfault\x1b[0m\x1b[2m=\x1b[0mcontroller_lost"
        );
        assert_eq!(named_peer_fault(&named), Some(Fault::ControllerLost));
        assert_eq!(
            named_peer_fault("x fault=estimator_stopped y"),
            Some(Fault::EstimatorStopped)
        );
        assert_eq!(
            strip_ansi("\x1b[1;31mred\x1b[0m plain \x1b(B"),
            "red plain "
        );
    }

    #[test]
    fn a_stopped_process_is_seen_stopped() {
        let mut c = Command::new("sleep").arg("30").spawn().unwrap();
        let pid = Pid::from_raw(c.id() as i32);
        assert!(!process_stopped(c.id()));
        kill(pid, Signal::SIGSTOP).unwrap();
        let t0 = Instant::now();
        while !process_stopped(c.id()) {
            assert!(t0.elapsed() < Duration::from_secs(20), "never seen stopped");
            std::thread::sleep(Duration::from_millis(5));
        }
        kill(pid, Signal::SIGKILL).unwrap();
        c.wait().unwrap();
    }

    #[test]
    fn log_tail_keeps_the_last_lines_indented() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("x.log");
        fs::write(&p, "a\nb\n\x1b[33mWARN\x1b[0m c\n").unwrap();
        assert_eq!(log_tail(&p, 2), "    b\n    WARN c");
        assert_eq!(log_tail(&d.path().join("none.log"), 2), "");
    }
}
