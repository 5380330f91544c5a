//! `arm-ecat-emu`: emulated CiA 402 EtherCAT drives, one SubDevice per joint, with the
//! scenario's simulated arm behind them, answering frames on a raw socket. A test and demo
//! tool that behaves like hardware: the master cannot tell it from a line of real drives.
//!
//! ```text
//! arm-ecat-emu --interface IFACE [--config FILE] [--mode realtime|lockstep] [--no-dc]
//!              [--fault-at-s T [--fault-joint J]] [--stats FILE] [--rt-priority N]
//! ```
//!
//! The encoders, the gear and the rated torque are the scenario's `[driver.ethercat]` joints
//! (the hardware the driver is configured for); the arm is the scenario's actual arm
//! (`arm_control::stack::Plant`, realism included).
//!
//! Time: in `realtime` the drives keep their own clock: a cycle every period (on SYNC0 when
//! the master configured distributed clocks), the arm integrated over each period with the
//! torque the drive applies, whether frames come or not. In `lockstep` a cycle is the arrival
//! of process data (SM-synchronous), one period of arm time each. Either way the inputs a
//! frame returns are those the drives latched at their last cycle, as on real drives.
//!
//! Each bring-up of the bus from INIT is a new session: the arm starts again from x(0) (like
//! `arm-robot-emu`'s sessions), so `arm-launch --ndo both` runs twice on one emulator.
//! Prints one line on stdout, `answering IFACE`, once it answers; runs until SIGINT/SIGTERM,
//! then writes its counters and events (one JSON line on stderr, and `--stats FILE`).

mod drive;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use arm_cia402::scaling::Scaling;
use arm_control::config::Scenario;
use arm_control::stack::Plant;
use arm_ecat_esc::{AlState, Chain};
use arm_ipc::monotonic_ns;
use arm_rawsock::{RawSocket, ETHERTYPE_ETHERCAT};
use clap::{Parser, ValueEnum};
use drive::{Drive, DriveEvent};
use serde::Serialize;
use shared_types::MAX_LINKS;

/// Emulated CiA 402 EtherCAT drives with the scenario's simulated arm.
#[derive(Debug, Parser)]
#[command(name = "arm-ecat-emu", version)]
struct Args {
    /// The interface to answer on (its other end is the master's).
    #[arg(long, value_name = "IFACE")]
    interface: String,
    /// Scenario (TOML); default: the paper's two-link scenario.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// `realtime`: the drives' own clock. `lockstep`: one cycle per process-data frame.
    #[arg(long, value_enum, default_value_t = Mode::Realtime)]
    mode: Mode,
    /// Drives without distributed clocks (the master then runs them SM-synchronous).
    #[arg(long)]
    no_dc: bool,
    /// Raise a drive fault (0x2310, over-current) at this arm time of each session [s].
    #[arg(long, value_name = "S")]
    fault_at_s: Option<f64>,
    /// The joint whose drive faults.
    #[arg(long, value_name = "J", default_value_t = 0)]
    fault_joint: usize,
    /// Max torque of every drive [‰ of the rated torque] (0x6072).
    #[arg(long, value_name = "PERMILLE", default_value_t = 3000)]
    max_torque_permille: u16,
    /// Write counters and events to this JSON file at exit.
    #[arg(long, value_name = "FILE")]
    stats: Option<PathBuf>,
    /// Run SCHED_FIFO at this priority (1-99; 0: ordinary scheduling), as a drive's clock.
    #[arg(long, value_name = "N", default_value_t = 0)]
    rt_priority: u8,
    /// Pin to this CPU. On the driver's CPU at a priority above the loop's, the emulated drives
    /// answer a frame as soon as it is sent, as hardware does; on another vCPU the answer
    /// waits until the host runs that vCPU (docs/ethercat.md, "Timing").
    #[arg(long, value_name = "N")]
    cpu: Option<usize>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
enum Mode {
    Realtime,
    Lockstep,
}

/// Something a drive did, with when.
#[derive(Debug, Clone, Serialize)]
struct Event {
    kind: &'static str,
    joint: usize,
    session: u64,
    /// Arm time in the session [s].
    arm_time_s: f64,
    /// Time since the drive last received process data [ms] (for the watchdog).
    since_outputs_ms: Option<f64>,
}

/// The counters written at exit.
#[derive(Debug, Default, Serialize)]
struct Stats {
    sessions: u64,
    frames: u64,
    frames_answered: u64,
    frames_ignored: u64,
    cycles: u64,
    /// Cycles run late by a whole period or more (the host did not run the emulator).
    late_cycles: u64,
    events: Vec<Event>,
    /// Torque applied after each drive's watchdog fired, summed |u| [N m] (0: off as it must be).
    torque_after_watchdog_nm: f64,
}

struct Emu {
    mode: Mode,
    chain: Chain,
    drives: Vec<Drive>,
    plant: Plant,
    plant0: Plant,
    n: usize,
    period_ns: u64,
    fault_at_s: Option<f64>,
    fault_joint: usize,
    fault_done: bool,
    in_session: bool,
    /// The arm's brakes are released: from the first cycle every drive is OPERATION ENABLED
    /// in a session, the arm moves (before it, it holds x(0)).
    armed: bool,
    session_cycles: u64,
    watchdog_off: Vec<bool>,
    stats: Stats,
}

impl Emu {
    /// One cycle of every drive at local time `t_ns`, then the arm over one period.
    fn cycle(&mut self, t_ns: u64) {
        let dt = self.period_ns as f64 * 1e-9;
        let arm_time = self.session_cycles as f64 * dt;
        if let Some(at) = self.fault_at_s {
            let running = self.drives.iter().all(Drive::torque_on);
            if !self.fault_done && running && arm_time >= at {
                self.fault_done = true;
                let j = self.fault_joint;
                self.drives[j].fault(drive::ERROR_OVERCURRENT);
                self.event("drive_fault", j, t_ns);
                tracing::warn!(
                    joint = j,
                    arm_time_s = arm_time,
                    "injected drive fault 0x2310"
                );
            }
        }
        let mut u = [0.0; MAX_LINKS];
        for (i, u_i) in u.iter_mut().enumerate().take(self.n) {
            let sd = &mut self.chain.devices[i];
            if let Some(DriveEvent::Watchdog) = self.drives[i].cycle(sd, t_ns) {
                self.watchdog_off[i] = true;
                self.event("watchdog", i, t_ns);
                tracing::warn!(
                    joint = i,
                    "process-data watchdog expired: torque off, SAFE-OP 0x001B"
                );
            }
            *u_i = self.drives[i].applied_nm;
            if self.watchdog_off[i] {
                self.stats.torque_after_watchdog_nm += u_i.abs();
            }
        }
        if self.in_session && self.armed {
            self.plant.step(&u[..self.n]);
            self.session_cycles += 1;
        }
        // The brakes release at the end of the cycle in which every drive became enabled:
        // the arm moves from the next cycle on.
        if !self.armed && self.drives.iter().all(Drive::torque_on) {
            self.armed = true;
            tracing::info!(
                session = self.stats.sessions,
                "every drive enabled: brakes released"
            );
        }
        let mut y = [0.0; 2 * MAX_LINKS];
        self.plant.measure(&mut y);
        let x = self.plant.state();
        for i in 0..self.n {
            let sd = &mut self.chain.devices[i];
            self.drives[i].latch(sd, y[i], y[self.n + i], x[3 * self.n + i]);
        }
        self.stats.cycles += 1;
    }

    fn event(&mut self, kind: &'static str, joint: usize, t_ns: u64) {
        let since = self.chain.devices[joint]
            .last_outputs_ns()
            .map(|l| t_ns.saturating_sub(l) as f64 * 1e-6);
        self.stats.events.push(Event {
            kind,
            joint,
            session: self.stats.sessions,
            arm_time_s: self.session_cycles as f64 * self.period_ns as f64 * 1e-9,
            since_outputs_ms: since,
        });
    }

    /// After a frame: a new session when the bus was brought up again; whether process data
    /// arrived (a lockstep cycle).
    fn after_frame(&mut self) -> bool {
        let mut outputs = false;
        let mut to_preop = false;
        for sd in &mut self.chain.devices {
            let e = sd.take_events();
            outputs |= e.outputs_written;
            to_preop |= e.al_changed && sd.al_state() == AlState::PreOp;
        }
        let all_init_or_pre = self
            .chain
            .devices
            .iter()
            .all(|d| matches!(d.al_state(), AlState::PreOp | AlState::Init));
        if to_preop && all_init_or_pre && !self.in_session_fresh() {
            self.new_session();
        }
        outputs
            && self
                .chain
                .devices
                .iter()
                .all(|d| d.al_state() == AlState::Op)
    }

    fn in_session_fresh(&self) -> bool {
        self.in_session && !self.armed && self.session_cycles == 0
    }

    fn new_session(&mut self) {
        self.stats.sessions += 1;
        self.plant = self.plant0.clone();
        for d in &mut self.drives {
            d.reset();
        }
        self.watchdog_off.fill(false);
        self.fault_done = false;
        self.in_session = true;
        self.armed = false;
        self.session_cycles = 0;
        tracing::info!(
            session = self.stats.sessions,
            "bus brought up: new session, arm at x(0)"
        );
    }
}

fn build(args: &Args) -> Result<Emu> {
    let scenario = Scenario::load(args.config.as_deref()).context("loading the scenario")?;
    let n = scenario.n();
    let mut ecat = scenario.driver.ethercat.clone().unwrap_or_default();
    ecat.arm_gear_ratio = scenario.arm.gear_ratio.clone();
    let joints = ecat.joints(n).map_err(|e| anyhow::anyhow!("{e}"))?;
    if args.fault_joint >= n {
        bail!(
            "--fault-joint {} but the arm has {n} joints",
            args.fault_joint
        );
    }
    if let Some(t) = args.fault_at_s {
        if !(t.is_finite() && t >= 0.0) {
            bail!("--fault-at-s must be a time >= 0, got {t}");
        }
    }
    // Drives in bus order: joint i's drive at its configured position.
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&i| joints[i].subdevice.unwrap_or(i));
    if order
        .iter()
        .enumerate()
        .any(|(pos, &i)| joints[i].subdevice.unwrap_or(i) != pos)
    {
        bail!("the emulator puts the joints' drives at bus positions 0..{n}; [driver.ethercat] joint subdevice must be a permutation of them");
    }
    let mut drives = Vec::with_capacity(n);
    for j in &joints {
        let scaling = Scaling {
            motor_counts_per_rev: j.motor_counts_per_rev,
            link_counts_per_rev: j.link_counts_per_rev,
            gear_ratio: j.gear_ratio.unwrap_or(1.0),
            rated_torque_nm: j.rated_torque_nm.unwrap_or(DEFAULT_RATED_TORQUE_NM),
            motor_zero_counts: j.motor_zero_counts,
            link_zero_counts: j.link_zero_counts,
        };
        drives.push(Drive::new(scaling, args.max_torque_permille));
    }
    let devices = (0..n)
        .map(|i| drives[i].subdevice(i, !args.no_dc))
        .collect();
    let plant = Plant::new(&scenario);
    Ok(Emu {
        mode: args.mode,
        chain: Chain::new(devices),
        drives,
        plant0: plant.clone(),
        plant,
        n,
        period_ns: (1e9 / scenario.timing.rate_hz).round() as u64,
        fault_at_s: args.fault_at_s,
        fault_joint: args.fault_joint,
        fault_done: false,
        in_session: false,
        armed: false,
        session_cycles: 0,
        watchdog_off: vec![false; n],
        stats: Stats::default(),
    })
}

/// The emulated drive's rated torque when the scenario does not give one [N m]: the driver
/// then reads it from 0x6076.
const DEFAULT_RATED_TORQUE_NM: f64 = 5.0;

/// When the next cycle is due after `now`: the next SYNC0 if the master configured
/// distributed clocks, else one period after the last.
fn next_cycle(emu: &Emu, last: u64, now: u64) -> u64 {
    let free_run = last + emu.period_ns;
    let sd = &emu.chain.devices[0];
    let Some(s) = sd.sync0().filter(|s| s.cycle_ns > 0) else {
        return free_run;
    };
    // The registers are the master's to write: any value, so checked arithmetic, and a SYNC0
    // more than a second away is taken as not (yet) meant.
    let sys = sd.system_time_ns(now);
    let cycle = u64::from(s.cycle_ns);
    let next_sys = if sys < s.start_ns {
        Some(s.start_ns)
    } else {
        ((sys - s.start_ns) / cycle)
            .checked_add(1)
            .and_then(|c| c.checked_mul(cycle))
            .and_then(|d| d.checked_add(s.start_ns))
    };
    match next_sys.map(|t| t - sys) {
        Some(wait) if wait <= 1_000_000_000 => now.saturating_add(wait),
        _ => free_run,
    }
}

fn run(args: &Args) -> Result<Stats> {
    let mut emu = build(args)?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("installing a signal flag")?;
    }
    let sock = RawSocket::open(&args.interface, ETHERTYPE_ETHERCAT)
        .with_context(|| format!("opening {}", args.interface))?;
    arm_ipc::pin_to_cpu(args.cpu).context("pinning")?;
    arm_ipc::set_realtime_priority(Some(args.rt_priority));
    {
        // The one line on stdout: the drives answer from now on (what a test waits for).
        use std::io::Write;
        let mut out = std::io::stdout().lock();
        writeln!(out, "answering {}", args.interface).context("writing to stdout")?;
        out.flush().context("flushing stdout")?;
    }
    tracing::info!(
        interface = %args.interface,
        drives = emu.n,
        mode = ?emu.mode,
        dc = !args.no_dc,
        "emulated CiA 402 drives answering"
    );
    let mut buf = vec![0u8; 2048];
    let mut request = vec![0u8; 2048];
    let mut next = monotonic_ns() + emu.period_ns;
    while !stop.load(Ordering::Relaxed) {
        let now = monotonic_ns();
        let wait = match emu.mode {
            Mode::Realtime => Duration::from_nanos(next.saturating_sub(now)),
            Mode::Lockstep => Duration::from_millis(10),
        };
        if let Some(len) = sock.recv(&mut buf, wait).context("receiving")? {
            emu.stats.frames += 1;
            let t = monotonic_ns();
            request[..len].copy_from_slice(&buf[..len]);
            if emu.chain.process_frame(&mut buf[..len], t) {
                let pd = emu.after_frame();
                if pd && emu.mode == Mode::Lockstep {
                    // Lockstep: the frame's outputs move the arm one period before the frame's
                    // inputs are read (the frame passes again, its reply carrying the new
                    // inputs): the simulated driver's timing, where the torque of tick k acts
                    // over [k, k+1) and tick k+1 reads its result. A real bus cannot do this
                    // (its frames carry the inputs latched at the drives' last cycle); realtime
                    // mode is the real bus.
                    emu.cycle(t);
                    buf[..len].copy_from_slice(&request[..len]);
                    emu.chain.process_frame(&mut buf[..len], t);
                    emu.after_frame();
                }
                sock.send(&buf[..len]).context("answering a frame")?;
                emu.stats.frames_answered += 1;
            } else {
                emu.stats.frames_ignored += 1;
            }
        }
        if emu.mode == Mode::Realtime {
            // Every cycle that is due runs, at its own time: the arm lives through periods the
            // host did not run the emulator, and the watchdog counts them.
            let now = monotonic_ns();
            let mut late = false;
            while now >= next {
                emu.cycle(next);
                if late {
                    emu.stats.late_cycles += 1;
                }
                late = true;
                next = next_cycle(&emu, next, next);
            }
        }
    }
    Ok(emu.stats)
}

fn main() {
    arm_ipc::init_tracing();
    let args = Args::parse();
    match run(&args) {
        Ok(stats) => {
            let line = serde_json::to_string(&stats).unwrap_or_default();
            eprintln!("{line}");
            if let Some(p) = &args.stats {
                let text = serde_json::to_string_pretty(&stats).unwrap_or_default();
                if let Err(e) = std::fs::write(p, text) {
                    eprintln!("arm-ecat-emu: error: writing {}: {e}", p.display());
                    std::process::exit(1);
                }
            }
        }
        Err(e) => {
            eprintln!("arm-ecat-emu: error: {e:#}");
            std::process::exit(1);
        }
    }
}
