//! The processes of a session: the driver under test and, for the UDP and EtherCAT drivers,
//! their emulator, each a [`Proc`] that is killed and reaped on drop so none outlives the checker.

use std::fs;
use std::io::{BufRead, BufReader, Write as _};
use std::os::unix::process::ExitStatusExt as _;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use arm_ipc::monotonic_ns;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;

use crate::env::{DriverKind, EcatNet, Env, ECAT_EMU, ROBOT_EMU};
use crate::record::ExitInfo;

/// A child process killed (SIGKILL) and reaped on drop unless it is gone already, so no
/// driver or emulator outlives the checker's session.
pub struct Proc {
    child: Child,
    done: Option<ExitStatus>,
}

impl Proc {
    /// Starts `cmd` with stdin closed.
    pub fn spawn(cmd: &mut Command) -> std::io::Result<Self> {
        let child = cmd.stdin(Stdio::null()).spawn()?;
        Ok(Self { child, done: None })
    }

    fn pid(&self) -> Pid {
        Pid::from_raw(self.child.id() as i32)
    }

    /// Its exit status if it has exited (one `waitpid`, not blocking).
    pub fn poll(&mut self) -> Option<ExitStatus> {
        if self.done.is_none() {
            self.done = self.child.try_wait().ok().flatten();
        }
        self.done
    }

    /// Sends `sig` unless it has exited.
    pub fn signal(&self, sig: Signal) {
        if self.done.is_none() {
            let _ = kill(self.pid(), sig);
        }
    }

    /// Waits until it exits or `until`; `Some(status)` if it did.
    pub fn wait_until(&mut self, until: Instant) -> Option<ExitStatus> {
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
    pub fn stop(&mut self, grace: Duration) -> Option<ExitStatus> {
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

    /// Lets it exit by itself until `until`, else stops it (SIGTERM, SIGKILL after 1 s):
    /// how it ended, `None` if it could not be reaped.
    pub fn finish(&mut self, until: Instant) -> Option<ExitInfo> {
        match self.wait_until(until) {
            Some(st) => Some(exit_info(st, false)),
            None => self
                .stop(Duration::from_secs(1))
                .map(|st| exit_info(st, true)),
        }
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

fn exit_info(status: ExitStatus, killed_by_checker: bool) -> ExitInfo {
    ExitInfo {
        code: status.code(),
        signal: status.signal(),
        t_exit_ns: monotonic_ns(),
        killed_by_checker,
    }
}

/// Starts `arm-robot-emu --bind 127.0.0.1:0` and returns it with the address from its first
/// stdout line (`listening 127.0.0.1:PORT`); the rest of its output goes to `robot-emu.log`.
pub fn start_emulator(env: &Env, dir: &Path, config: &Path) -> Result<(Proc, String)> {
    let exe = env.bin_dir.join(ROBOT_EMU);
    let mut cmd = Command::new(&exe);
    cmd.args(["--bind", "127.0.0.1:0", "--mode", "realtime", "--config"])
        .arg(config)
        .args(&env.robot_args);
    start_announced(env, dir, &exe, cmd, "robot-emu.log", "listening ")
}

/// Starts `arm-ecat-emu` on `net`'s emulator end (inside its network namespace), waiting for
/// its `answering IFACE` line; its output goes to `ecat-emu.log`.
pub fn start_ecat_emulator(env: &Env, dir: &Path, config: &Path, net: &EcatNet) -> Result<Proc> {
    let exe = env.bin_dir.join(ECAT_EMU);
    let mut cmd = Command::new("ip");
    cmd.args(["netns", "exec", &net.netns])
        .arg(&exe)
        .args(["--interface", &net.emu, "--mode", "realtime", "--config"])
        .arg(config)
        .args(&env.robot_args);
    let (proc, _) = start_announced(env, dir, &exe, cmd, "ecat-emu.log", "answering ")?;
    Ok(proc)
}

/// Starts `cmd` (the emulator `exe`) and returns it with the rest of its first stdout line,
/// which must start with `prefix`; the rest of its output goes to `dir/log_name`.
fn start_announced(
    env: &Env,
    dir: &Path,
    exe: &Path,
    mut cmd: Command,
    log_name: &str,
    prefix: &str,
) -> Result<(Proc, String)> {
    let err_log = fs::File::create(dir.join(log_name))?;
    let mut proc = Proc::spawn(cmd.stdout(Stdio::piped()).stderr(err_log.try_clone()?))
        .with_context(|| format!("starting {} (build it, or pass --bin-dir)", exe.display()))?;
    let stdout = proc.child.stdout.take().context("emulator stdout")?;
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
    let want = prefix.trim();
    let first = match rx.recv_timeout(env.connect_timeout) {
        Ok(Some(l)) => l,
        Ok(None) => {
            let st = proc.stop(Duration::from_millis(500));
            bail!(
                "{} closed stdout without printing `{want} ...` ({}; see {log_name})",
                exe.display(),
                st.map_or("still running".to_owned(), |s| s.to_string())
            );
        }
        Err(_) => {
            proc.stop(Duration::from_millis(500));
            bail!(
                "{} printed no `{want} ...` line within {:?}",
                exe.display(),
                env.connect_timeout
            );
        }
    };
    let rest = first
        .trim()
        .strip_prefix(prefix)
        .map(str::trim)
        .filter(|a| !a.is_empty())
        .with_context(|| format!("{}: expected `{want} ...`, got {first:?}", exe.display()))?
        .to_owned();
    Ok((proc, rest))
}

/// The driver under test and, for the UDP driver, its robot emulator.
pub struct DriverProcs {
    /// The driver.
    pub driver: Proc,
    /// The emulator (`DriverKind::Udp` and `DriverKind::Ethercat` only).
    pub emulator: Option<Proc>,
}

/// Starts the driver with `--config --domain --log-dir --mode realtime --wait event
/// --cycles`, the emulator's address for the UDP driver, and the user's `--driver-arg`s;
/// its output goes to `<dir>/driver.log`.
pub fn start_driver(
    env: &Env,
    dir: &Path,
    config: &Path,
    domain: &str,
    cycles: u64,
) -> Result<DriverProcs> {
    let mut args: Vec<String> = vec![
        "--config".into(),
        config.display().to_string(),
        "--domain".into(),
        domain.to_owned(),
        "--log-dir".into(),
        dir.display().to_string(),
        "--mode".into(),
        "realtime".into(),
        "--wait".into(),
        "event".into(),
        "--cycles".into(),
        cycles.to_string(),
    ];
    let mut emulator = None;
    match &env.driver {
        DriverKind::Udp => {
            let (emu, addr) = start_emulator(env, dir, config)?;
            emulator = Some(emu);
            args.extend(["--robot-addr".into(), addr]);
        }
        DriverKind::Ethercat(net) => {
            emulator = Some(start_ecat_emulator(env, dir, config, net)?);
            args.extend(["--interface".into(), net.master.clone()]);
        }
        _ => {}
    }
    args.extend(env.driver_args.iter().cloned());
    let exe = env.driver.executable(&env.bin_dir);
    let log = fs::File::create(dir.join("driver.log"))?;
    let driver = Proc::spawn(
        Command::new(&exe)
            .args(&args)
            .stdout(log.try_clone()?)
            .stderr(log),
    )
    .with_context(|| format!("starting the driver {}", exe.display()))?;
    Ok(DriverProcs { driver, emulator })
}
