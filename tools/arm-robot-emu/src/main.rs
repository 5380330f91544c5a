//! `arm-robot-emu`: an emulated robot controller speaking FJR1 on loopback, for tests.
//!
//! ```text
//! arm-robot-emu --bind 127.0.0.1:0 [--config FILE] [--mode realtime|lockstep]
//!               [--watchdog-periods N] [--inject-faults] [--sessions N] [--stats FILE]
//!               [--rt-priority N] [--key-file FILE]
//! ```
//!
//! Prints exactly one line on stdout, `listening 127.0.0.1:PORT`, then runs until SIGINT /
//! SIGTERM (exit 0) or the BYE of the last of `--sessions` (default 1); at exit prints its
//! counters as one JSON line on stderr (and into `--stats FILE`).

use std::io::Write;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsFd;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use arm_control::config::Scenario;
use arm_udp::emulator::{EmuConfig, EmuMode, RobotEmulator};
use clap::Parser;
use nix::sys::signal::{SigSet, Signal};
use nix::sys::signalfd::{SfdFlags, SignalFd};

/// Emulated robot controller (FJR1 over UDP, loopback only) simulating the scenario's arm.
#[derive(Debug, Parser)]
#[command(name = "arm-robot-emu", version)]
struct Args {
    /// Address to bind; must be a loopback address (127.0.0.0/8 or ::1). Port 0 picks one.
    #[arg(long, value_name = "ADDR")]
    bind: SocketAddr,
    /// Scenario (TOML); default: the paper's two-link scenario.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// `realtime`: the robot's own clock at the scenario's rate. `lockstep`: one tick per
    /// TORQUE (the bridge must run with `--mode lockstep` too).
    #[arg(long, value_enum, default_value_t = EmuMode::Realtime)]
    mode: EmuMode,
    /// Ticks without a valid torque before the robot's watchdog applies zero torque.
    #[arg(long, value_name = "N", default_value_t = 3)]
    watchdog_periods: u32,
    /// Every --inject-every ticks, also send a bad-CRC, truncated, duplicated or stale STATE
    /// (in turn), to prove the bridge rejects them.
    #[arg(long)]
    inject_faults: bool,
    /// Ticks between injected faults (>= 4).
    #[arg(long, value_name = "N", default_value_t = 50)]
    inject_every: u64,
    /// Lockstep: wait this long for TORQUE r (r >= 1) before counting a miss [ms].
    #[arg(long, value_name = "MS", default_value_t = 5000)]
    lockstep_timeout_ms: u64,
    /// Sessions to serve before exiting; 0: until SIGINT/SIGTERM. After each BYE the arm
    /// is reset to x(0) for the next HELLO (e.g. 2 for `arm-launch --ndo both`).
    #[arg(long, value_name = "N", default_value_t = 1)]
    sessions: u64,
    /// Also write the counters to this JSON file at exit.
    #[arg(long, value_name = "FILE")]
    stats: Option<PathBuf>,
    /// The shared key file (hex, owner-only), instead of the scenario's
    /// `[driver.udp] key_file`.
    #[arg(long, value_name = "FILE")]
    key_file: Option<PathBuf>,
    /// Run SCHED_FIFO at this priority (1-99; 0: ordinary scheduling), as a robot
    /// controller's clock would. Without it the robot's ticks are as late as the host wakes
    /// an ordinary process.
    #[arg(long, value_name = "N", default_value_t = 0)]
    rt_priority: u8,
}

fn run(args: &Args) -> Result<()> {
    if !args.bind.ip().is_loopback() {
        bail!(
            "refusing to bind {}: arm-robot-emu is a test emulator for loopback only \
             (use 127.0.0.1:PORT)",
            args.bind
        );
    }
    if args.watchdog_periods == 0 {
        bail!("--watchdog-periods must be >= 1");
    }
    if args.inject_every < 4 {
        bail!("--inject-every must be >= 4");
    }
    let scenario = Scenario::load(args.config.as_deref()).context("loading the scenario")?;
    let link = arm_udp::link::load(args.config.as_deref(), args.key_file.as_deref())?;
    // SIGINT/SIGTERM arrive on a descriptor the loop polls with the socket (no handler).
    let mut mask = SigSet::empty();
    mask.add(Signal::SIGINT);
    mask.add(Signal::SIGTERM);
    mask.thread_block().context("blocking SIGINT/SIGTERM")?;
    let signals = SignalFd::with_flags(&mask, SfdFlags::SFD_NONBLOCK | SfdFlags::SFD_CLOEXEC)
        .context("creating the signalfd")?;
    let sock = UdpSocket::bind(args.bind).with_context(|| format!("binding {}", args.bind))?;
    let local = sock.local_addr().context("reading the bound address")?;
    let cfg = EmuConfig {
        mode: args.mode,
        watchdog_periods: args.watchdog_periods,
        inject_faults: args.inject_faults,
        inject_every: args.inject_every,
        lockstep_timeout: Duration::from_millis(args.lockstep_timeout_ms),
        sessions: args.sessions,
        key: link.key,
        seq_window: link.seq_window,
    };
    let emu = RobotEmulator::new(cfg, &scenario, sock).context("setting up the socket")?;
    {
        let mut out = std::io::stdout().lock();
        writeln!(out, "listening {local}").context("writing to stdout")?;
        out.flush().context("flushing stdout")?;
    }
    tracing::info!(
        %local,
        mode = ?args.mode,
        n = scenario.n(),
        rate_hz = scenario.timing.rate_hz,
        inject_faults = args.inject_faults,
        "robot emulator listening"
    );
    arm_ipc::set_realtime_priority(Some(args.rt_priority));
    let stats = emu
        .run(Some(signals.as_fd()))
        .context("running the emulator")?;
    let line = serde_json::to_string(&stats).context("serialising the counters")?;
    eprintln!("{line}");
    if let Some(p) = &args.stats {
        std::fs::write(p, serde_json::to_string_pretty(&stats)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

fn main() {
    arm_ipc::init_tracing();
    let args = Args::parse();
    if let Err(e) = run(&args) {
        eprintln!("arm-robot-emu: error: {e:#}");
        std::process::exit(1);
    }
}
