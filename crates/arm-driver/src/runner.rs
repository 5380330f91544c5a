//! The driver loop, done once for every [`Driver`]: handshake, timing, command validation,
//! watchdog, safe state, re-arm, logging and the run summary.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use arm_control::config::{OverLimit, SafeAction, Scenario};
use arm_service::records::PlantRow;
use arm_service::{
    create_node, init_tracing, list_peers, monotonic_ns, pin_to_cpu, remove_stale_nodes,
    stop_requested, CommonArgs, CsvLog, LatencyRecorder, LatencySummary, LoopCost, LoopMeter,
    PeerState, RecvError, RunMode, SampleRx, SampleTx,
};
use serde::Serialize;
use shared_types::{
    check_header, SampleHeader, SensorSample, TorqueCommand, CONTRACT_VERSION, MAX_LINKS,
    NO_COMMAND_SEQ,
};
use tracing::{error, info, warn};

use crate::phase::TickPhase;
use crate::{ArmTime, Clock, Driver, SensorReading};

/// How far past its timeout a wait may return before the difference counts as time the host
/// did not run the process (wake-up latency on this machine class is far below this).
const HOST_STALL_SLACK: Duration = Duration::from_micros(300);

/// For how many ticks after commands went stale the driver keeps looking for a dead peer.
const CAUSE_RECHECK_TICKS: u64 = 500;

/// Arguments every driver binary takes (`#[command(flatten)]` them into its own `Args`).
#[derive(Debug, Clone, clap::Args)]
pub struct DriverArgs {
    /// The arguments all services share (`--config --domain --cpu --wait --log-dir --mode`).
    #[command(flatten)]
    pub common: CommonArgs,
    /// How long to wait for estimator and controller to connect before giving up [s].
    #[arg(long, default_value_t = 20.0)]
    pub connect_timeout_s: f64,
    /// How long the first command (and, in lockstep, any command) may take before the run is
    /// stopped in the safe state [s].
    #[arg(long, default_value_t = 5.0)]
    pub stall_timeout_s: f64,
    /// Stop after this many cycles (default: the scenario's duration).
    #[arg(long)]
    pub cycles: Option<u64>,
    /// Host clock: the tail of each period the driver spins (yielding) instead of sleeping
    /// through, so the tick starts on time despite the timer's wake-up latency [µs]; costs
    /// about this much CPU per period.
    #[arg(long, value_name = "US", default_value_t = 50)]
    pub tick_spin_us: u64,
    /// Test hook: stamp samples with this contract version to exercise the peers' refusal.
    #[arg(long, hide = true)]
    pub contract_version_for_test: Option<u32>,
}

/// How the arm came to its safe state.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SafeStop {
    /// `stale_command` (no fresh valid command within the timeout), `controller_lost` /
    /// `estimator_lost` (the same, with the peer's node found dead by iceoryx2),
    /// `controller_stopped` / `estimator_stopped` (the same, with the peer's process stopped,
    /// e.g. by SIGSTOP or a debugger), `position_limit`, `command_stall` (lockstep),
    /// `no_first_command`, `driver_fault`.
    pub fault: String,
    /// Tick at which the safe state was entered.
    pub cycle: u64,
    /// Tick whose command was the last one applied (0 if none was).
    pub last_good_cycle: u64,
    /// Time from the arrival of the last good command to entering the safe state [ns]
    /// (for faults not about commands: from detecting the fault, i.e. ~0).
    pub time_to_safe_ns: u64,
    /// Of `time_to_safe_ns`, the wall time the arm did not live through [ns]: for an arm that
    /// counts its driver's ticks ([`ArmTime::DriverTicks`]), the time beyond the ticks the
    /// driver ran (the host stopped it). 0 for a wall-clock arm and for faults not about
    /// commands.
    pub host_stall_ns: u64,
    /// Ticks in a row without a fresh valid command when the safe state was entered (the
    /// watchdog's count; 0 for faults not about commands).
    pub stale_ticks: u64,
    /// CLOCK_MONOTONIC instant the safe state was entered [ns], to line a stop up with
    /// traces and the other processes' stamps.
    pub at_mono_ns: u64,
    /// What happened, in words.
    pub detail: String,
}

/// Contents of `plant_summary.json` (every driver writes this file under this name).
#[derive(Debug, Clone, Serialize)]
pub struct DriverSummary {
    /// The driver's [`Driver::name`].
    pub driver: String,
    /// Contract version spoken.
    pub contract_version: u32,
    /// Completed ticks.
    pub cycles: u64,
    /// Ticks whose command had not arrived by the deadline (previous torque held).
    pub deadline_misses: u64,
    /// Of those, ticks that started late because the host did not run the driver in time
    /// (its tick began more than a quarter period late): misses the host caused.
    pub deadline_misses_host: u64,
    /// Commands that arrived after their deadline (not applied).
    pub late_commands: u64,
    /// Ticks without an applied answer (misses, rejections, safe state).
    pub lost_commands: u64,
    /// Commands refused (NaN/inf, or beyond a torque limit with `over_limit = "reject"`).
    pub rejected_commands: u64,
    /// Commands clamped to the torque limit (`over_limit = "clamp"`).
    pub clamped_commands: u64,
    /// Valid commands ignored because the arm was in its safe state without a re-arm.
    pub ignored_in_safe_state: u64,
    /// Times a re-arm command left the safe state.
    pub rearms: u64,
    /// The first safe stop of the run (null if none).
    pub safe_stop: Option<SafeStop>,
    /// Every safe-state entry, in order.
    pub safe_events: Vec<SafeStop>,
    /// Hop and loop latency [ns]: `plant_to_estimator`, `estimator_to_controller`,
    /// `controller_to_plant`, `loop`; and `tick_late` (how late each tick started: after the
    /// host schedule, or after the hardware tick as estimated by [`TickPhase`]).
    pub latency_ns: BTreeMap<String, LatencySummary>,
    /// CPU and allocations of the loop.
    pub process: LoopCost,
    /// Rows the CSV log had to drop.
    pub log_dropped: u64,
    /// Stale iceoryx2 nodes of crashed runs removed at start.
    pub stale_nodes_removed: usize,
    /// Times the driver itself was descheduled past a whole period and re-anchored its clock.
    pub plant_overruns: u64,
    /// Times a simulated arm's driver found itself not run by the host within a tick (its
    /// wait returned, or its computation took, more than 300 µs longer than asked) and moved
    /// the tick's deadline and its schedule by that time ([`ArmTime::DriverTicks`]).
    pub host_stalls: u64,
    /// The time those stalls moved the schedule by, in all [ns].
    pub host_stall_total_ns: u64,
    /// Commands found only when a blocking wait timed out without a wake-up
    /// (`arm_service::Waiter::unwoken`).
    pub commands_without_wakeup: u64,
    /// Driver-specific counters ([`Driver::counters`]).
    pub driver_counters: BTreeMap<String, u64>,
    /// Whether the driver knows the true state and disturbance (simulators): without it,
    /// disturbance-estimation errors cannot be computed.
    pub has_truth: bool,
    /// Why the loop ended: `completed`, `signal`, `command_stall`, `no_first_command`,
    /// `driver_fault`.
    pub stop_reason: String,
}

/// Parses `A`, loads the scenario, builds the driver with `make` and runs it; exits the
/// process with 1 and the error on stderr on failure. The whole `main` of a driver binary.
pub fn driver_main<A, D>(make: impl FnOnce(&A, &Scenario) -> Result<D>)
where
    A: clap::Parser + AsRef<DriverArgs>,
    D: Driver,
{
    init_tracing();
    let args = A::parse();
    let result = (|| {
        let d = args.as_ref();
        let scenario =
            Scenario::load(d.common.config.as_deref()).context("loading the scenario")?;
        let mut driver = make(&args, &scenario).context("starting the driver")?;
        run_driver(&mut driver, &scenario, d).map(|_| ())
    })();
    if let Err(e) = result {
        error!("{e:#}");
        eprintln!("{}: error: {e:#}", arm_service::process_name());
        std::process::exit(1);
    }
}

/// Safe-state bookkeeping: the current episode and the history.
struct Safety {
    current: Option<SafeStop>,
    events: Vec<SafeStop>,
    action: SafeAction,
    /// Wall time beyond the arm's time of the pending stale stop (set just before it).
    host_stall: Duration,
    /// The watchdog's count of the pending stale stop (set just before it).
    stale_ticks: u64,
}

impl Safety {
    fn is_safe(&self) -> bool {
        self.current.is_some()
    }

    /// Enters the safe state now (tells the driver at once) unless already in it.
    fn enter(
        &mut self,
        driver: &mut impl Driver,
        fault: &str,
        k: u64,
        last_good: Option<(u64, u64)>,
        detail: String,
    ) {
        if self.current.is_some() {
            return;
        }
        let now = monotonic_ns();
        let (last_cycle, t_last) = last_good.unwrap_or((0, now));
        let (time_to_safe_ns, host_stall_ns, stale_ticks) = match fault {
            "stale_command" | "command_stall" => (
                now.saturating_sub(t_last),
                self.host_stall.as_nanos() as u64,
                self.stale_ticks,
            ),
            _ => (0, 0, 0),
        };
        if let Err(e) = driver.enter_safe_state(self.action) {
            error!("the driver failed to enter its safe state: {e}");
        }
        warn!(
            fault,
            cycle = k,
            last_good_cycle = last_cycle,
            time_to_safe_us = time_to_safe_ns / 1000,
            host_stall_us = host_stall_ns / 1000,
            stale_ticks,
            action = ?self.action,
            "{detail} → safe state"
        );
        let stop = SafeStop {
            fault: fault.to_owned(),
            cycle: k,
            last_good_cycle: last_cycle,
            time_to_safe_ns,
            host_stall_ns,
            stale_ticks,
            at_mono_ns: now,
            detail,
        };
        self.events.push(stop.clone());
        self.current = Some(stop);
    }
}

impl Safety {
    /// Names the fault of the current episode once its cause is known (after the fact, so
    /// finding it out does not delay the safe state).
    fn explain(&mut self, fault: &str, detail: String) {
        warn!(fault, "{detail}");
        for stop in self.current.iter_mut().chain(self.events.last_mut()) {
            stop.fault = fault.to_owned();
            stop.detail.clone_from(&detail);
        }
    }
}

/// Whether process `pid` is stopped (SIGSTOP, a debugger): state `T` or `t` in
/// `/proc/<pid>/stat`. A stopped process is alive to iceoryx2, but it will not answer.
fn process_stopped(pid: i32) -> bool {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return false;
    };
    // The state follows the command name in parentheses, which may itself contain ')'.
    stat.rfind(')')
        .and_then(|i| stat[i + 1..].trim_start().chars().next())
        .is_some_and(|c| c == 'T' || c == 't')
}

/// Why commands went stale: a peer whose iceoryx2 node is dead or whose process is
/// stopped, if any.
fn stale_fault(config: &iceoryx2::config::Config) -> (&'static str, String) {
    let peers = list_peers(config).unwrap_or_default();
    let dead = |role: &str| {
        peers
            .iter()
            .find(|p| p.name.contains(role) && p.state != PeerState::Alive)
            .map(|p| format!("{} (pid {}) is dead", p.name, p.pid))
    };
    let alive = |role: &str| {
        peers
            .iter()
            .any(|p| p.name.contains(role) && p.state == PeerState::Alive)
    };
    let dead_ctl = dead("arm-controller");
    let dead_est = dead("arm-estimator");
    if dead_ctl.is_some() || dead_est.is_some() {
        // Remove the dead peer's resources at once, so a restarted one finds a clean service.
        let _ = remove_stale_nodes(config);
    }
    if let Some(d) = dead_ctl {
        return ("controller_lost", d);
    }
    if let Some(d) = dead_est {
        return ("estimator_lost", d);
    }
    if !alive("arm-controller") {
        return ("controller_lost", "arm-controller has left".to_owned());
    }
    if !alive("arm-estimator") {
        return ("estimator_lost", "arm-estimator has left".to_owned());
    }
    let stopped = |role: &str| {
        peers
            .iter()
            .find(|p| p.name.contains(role) && p.pid > 0 && process_stopped(p.pid))
            .map(|p| format!("{} (pid {}) is stopped", p.name, p.pid))
    };
    if let Some(d) = stopped("arm-controller") {
        return ("controller_stopped", d);
    }
    if let Some(d) = stopped("arm-estimator") {
        return ("estimator_stopped", d);
    }
    (
        "stale_command",
        "estimator and controller are alive".to_owned(),
    )
}

/// Runs `driver` for the scenario until the last cycle, a signal or a fault; writes
/// `plant.csv` and `plant_summary.json` into `--log-dir`. A driver fault is returned as an
/// error after the logs and summary are written.
pub fn run_driver<D: Driver>(
    driver: &mut D,
    scenario: &Scenario,
    args: &DriverArgs,
) -> Result<DriverSummary> {
    let n = scenario.n();
    if driver.n_links() != n {
        bail!(
            "the driver has {} links, the scenario {n}",
            driver.n_links()
        );
    }
    pin_to_cpu(args.common.cpu).context("pinning to the requested CPU")?;
    let node_name = format!("arm-driver-{}", driver.name());
    let (node, cleanup) =
        create_node(&args.common.domain, &node_name).context("creating the iceoryx2 node")?;
    let mut sensor_tx = SampleTx::<SensorSample>::open(&node).context("opening arm/sensor")?;
    let mut cmd_rx = SampleRx::<TorqueCommand>::open(&node, args.common.wait_config())
        .context("opening arm/command")?;

    let mut log = match &args.common.log_dir {
        Some(dir) => Some(
            CsvLog::create(
                dir.join("plant.csv"),
                &PlantRow::header(n),
                PlantRow::format,
                1 << 14,
            )
            .context("creating plant.csv")?,
        ),
        None => None,
    };
    let mut lat: [LatencyRecorder; 5] = [
        LatencyRecorder::new()?,
        LatencyRecorder::new()?,
        LatencyRecorder::new()?,
        LatencyRecorder::new()?,
        LatencyRecorder::new()?,
    ];

    // Start-up handshake: wait for the estimator (sensor subscriber) and the controller
    // (command publisher; it subscribes to estimates before it publishes, so nothing the
    // estimator sends is lost).
    let t_connect = Instant::now();
    while sensor_tx.subscriber_count() == 0 || cmd_rx.publisher_count() == 0 {
        if stop_requested() {
            info!("stopped before the loop started");
            let _ = driver.shutdown();
            bail!("interrupted before estimator and controller connected");
        }
        if t_connect.elapsed().as_secs_f64() > args.connect_timeout_s {
            let _ = driver.shutdown();
            bail!(
                "estimator or controller did not connect within {} s (domain {:?})",
                args.connect_timeout_s,
                args.common.domain
            );
        }
        std::thread::sleep(Duration::from_millis(2));
    }

    let cycles = args.cycles.unwrap_or_else(|| scenario.cycles());
    let period = Duration::from_secs_f64(scenario.dt());
    let limits = scenario.torque_limit();
    let pos_limits = scenario.position_limit();
    let period_ns = period.as_nanos() as u64;
    // The watchdog counts the arm's periods without a fresh valid command (see `ArmTime`).
    let timeout_periods = u64::from(scenario.safety.command_timeout_periods);
    let arm_time = driver.arm_time();
    let stall = Duration::from_secs_f64(args.stall_timeout_s);
    let mode = args.common.mode;
    let clock = driver.clock();
    let wire_version = args.contract_version_for_test.unwrap_or(CONTRACT_VERSION);
    info!(
        driver = driver.name(),
        ?mode,
        ?clock,
        ?arm_time,
        timeout_periods,
        cycles,
        rate_hz = scenario.timing.rate_hz,
        n,
        "driver running"
    );

    let mut reading = SensorReading::default();
    let mut u_applied = [0.0; MAX_LINKS];
    let mut applied_seq = NO_COMMAND_SEQ;
    // (cycle, arrival ns) of the last applied command. Only an applied command feeds the
    // watchdog: a controller that is always a period late proves it is alive, but the arm
    // would hold an old torque for ever.
    let mut last_good: Option<(u64, u64)> = None;
    let mut safety = Safety {
        current: None,
        events: Vec::with_capacity(8),
        action: scenario.safety.safe_action,
        host_stall: Duration::ZERO,
        stale_ticks: 0,
    };
    let mut s = DriverSummary {
        driver: driver.name().to_owned(),
        contract_version: CONTRACT_VERSION,
        cycles: 0,
        deadline_misses: 0,
        deadline_misses_host: 0,
        late_commands: 0,
        lost_commands: 0,
        rejected_commands: 0,
        clamped_commands: 0,
        ignored_in_safe_state: 0,
        rearms: 0,
        safe_stop: None,
        safe_events: Vec::new(),
        latency_ns: BTreeMap::new(),
        process: LoopMeter::start().finish(0, 0),
        log_dropped: 0,
        stale_nodes_removed: cleanup.count(),
        plant_overruns: 0,
        commands_without_wakeup: 0,
        host_stalls: 0,
        host_stall_total_ns: 0,
        driver_counters: BTreeMap::new(),
        has_truth: false,
        stop_reason: "completed".to_owned(),
    };
    let mut fault: Option<anyhow::Error> = None;
    // Tick at which commands went stale with both peers still alive (cause not yet known).
    let mut cause_pending: Option<u64> = None;
    // Host clock: the schedule is anchored once the first command has arrived (cycle 0 waits
    // like lockstep), so start-up page faults are not deadline misses.
    let mut start = Instant::now();
    // Finding out why commands went stale lists the domain's nodes (milliseconds): a helper
    // thread does it on request so the loop keeps its period in the safe state.
    let (watch_req, watch_rx) = crossbeam_channel::bounded::<()>(1);
    let (watch_tx, watch_ans) = crossbeam_channel::bounded::<(&'static str, String)>(1);
    let watch_cfg = node.config().clone();
    std::thread::Builder::new()
        .name("peer-watch".into())
        .spawn(move || {
            arm_service::pin_helper_thread();
            for () in watch_rx {
                if watch_tx.send(stale_fault(&watch_cfg)).is_err() {
                    break;
                }
            }
        })
        .context("starting the peer-watch thread")?;
    arm_service::set_realtime_priority(Some(args.common.rt_priority));
    let meter = LoopMeter::start();
    let mut phase = TickPhase::new(period);
    let tick_spin = Duration::from_micros(args.tick_spin_us);

    for k in 0..cycles {
        let scheduled = tick_time(start, period_ns, k);
        if let Err(e) = driver.read_sensors(k, &mut reading) {
            safety.enter(
                driver,
                "driver_fault",
                k,
                last_good,
                format!("reading sensors: {e}"),
            );
            s.stop_reason = "driver_fault".to_owned();
            fault = Some(anyhow::Error::new(e).context(format!("reading sensors at tick {k}")));
            break;
        }
        let t_read = Instant::now();
        let t_pub = monotonic_ns();
        // When the tick began: on the host's schedule, or where the hardware's ticks fall
        // (estimated; tick 0's reading waits for the first command, so the phase starts at 1).
        let tick_start = match (mode, clock) {
            (RunMode::Realtime, Clock::Host) => scheduled,
            (RunMode::Realtime, Clock::Hardware) if k > 0 => phase.observe(t_read),
            _ => t_read,
        };
        // How late this tick started; a tick the host did not run in time excuses its miss.
        let late = t_read.saturating_duration_since(tick_start);
        let mut host_late = if mode == RunMode::Realtime && k > 0 {
            lat[4].record(late.as_nanos() as u64);
            late > period / 4
        } else {
            false
        };
        // A simulated arm keeps its time in the driver's ticks: time the machine did not run
        // this process is not the arm's, so it moves the schedule (and this tick's deadline)
        // instead of eating the peers' period; the peers on its core lost that time too.
        // Bounded by the re-anchoring below, which takes over past a whole period.
        let sim_clock = mode == RunMode::Realtime
            && clock == Clock::Host
            && arm_time == ArmTime::DriverTicks
            && k > 0;
        let mut excuse = |stolen: Duration,
                          deadline: Option<(&mut Instant, &mut Instant)>,
                          start: &mut Instant| {
            s.host_stalls += 1;
            s.host_stall_total_ns += stolen.as_nanos() as u64;
            if let Some((deadline, spin_from)) = deadline {
                *deadline += stolen;
                *spin_from += stolen;
            }
            *start += stolen;
        };
        if sim_clock && late > HOST_STALL_SLACK {
            excuse(late, None, &mut start);
        }
        let in_safe = safety.is_safe();
        let r = &reading;
        // Command k is sent after sample k, so it rings after this mark: the first wait
        // below sleeps at once instead of polling an empty queue first.
        let mut mark = Some(cmd_rx.mark());
        sensor_tx
            .send_with(|smp| {
                smp.header = SampleHeader::new(n as u32, k);
                smp.header.contract_version = wire_version;
                smp.header
                    .set(SensorSample::FLAG_HAS_TRUE_STATE, r.has_truth);
                smp.header.set(SensorSample::FLAG_SAFE_STATE, in_safe);
                smp.sim_time_s = r.arm_time_s;
                smp.t_publish_ns = t_pub;
                smp.link_pos_rad[..n].copy_from_slice(&r.link_pos_rad[..n]);
                smp.motor_pos_rad[..n].copy_from_slice(&r.motor_pos_rad[..n]);
                smp.link_vel_rad_s[..n].copy_from_slice(&r.link_vel_rad_s[..n]);
                smp.motor_vel_rad_s[..n].copy_from_slice(&r.motor_vel_rad_s[..n]);
                smp.applied_torque_nm[..n].copy_from_slice(&u_applied[..n]);
                smp.applied_cmd_seq = applied_seq;
                smp.f_link_nm[..n].copy_from_slice(&r.f_link_nm[..n]);
                smp.f_motor_nm[..n].copy_from_slice(&r.f_motor_nm[..n]);
            })
            .context("publishing a sensor sample")?;

        let mut row = PlantRow::zeroed(n);
        row.seq = k;
        row.t = r.arm_time_s;
        row.x[..n].copy_from_slice(&r.link_pos_rad[..n]);
        row.x[n..2 * n].copy_from_slice(&r.motor_pos_rad[..n]);
        row.x[2 * n..3 * n].copy_from_slice(&r.link_vel_rad_s[..n]);
        row.x[3 * n..4 * n].copy_from_slice(&r.motor_vel_rad_s[..n]);
        row.f[..n].copy_from_slice(&r.f_link_nm[..n]);
        row.f[n..2 * n].copy_from_slice(&r.f_motor_nm[..n]);
        if host_late {
            row.flags |= PlantRow::FLAG_HOST_LATE;
        }

        // Wait for the command answering sample k, watching for stale commands meanwhile.
        let mut deadline = match (mode, clock) {
            (RunMode::Realtime, _) if k == 0 => t_read + stall,
            (RunMode::Realtime, Clock::Host) => tick_time(start, period_ns, k + 1),
            // The hardware's next sample ends the tick: stop waiting a little before it, so
            // the next read is not already late. Anchored to the hardware's tick, not to
            // this read, so wake-up latency does not accumulate (see `phase`).
            (RunMode::Realtime, Clock::Hardware) => tick_start + period - period / 10,
            (RunMode::Lockstep, _) => t_read + stall,
        };
        // Host clock: the last `tick_spin` before the next tick is polled, not slept through,
        // so that a tick without a command (the safe state, a miss) still starts on time. A
        // blocking wait up to the tick itself started it late by the wake-up latency: 36-55 µs
        // at p50 and up to 0.9 ms in the safe state, failing the checker's rate clause.
        let mut spin_from = match (mode, clock) {
            (RunMode::Realtime, Clock::Host) if k > 0 => {
                deadline.checked_sub(tick_spin).unwrap_or(deadline)
            }
            _ => deadline,
        };
        if sim_clock {
            // From the tick's read to here the driver only computes (~10-30 µs).
            let stolen = Instant::now().saturating_duration_since(t_read + HOST_STALL_SLACK);
            if !stolen.is_zero() {
                host_late |= stolen > period / 4;
                excuse(stolen, Some((&mut deadline, &mut spin_from)), &mut start);
            }
        }
        let mut answer: Option<(TorqueCommand, u64)> = None;
        let mut interrupted = false;
        loop {
            let now = Instant::now();
            let got = if now >= deadline {
                // The last look before the tick is given up: a command that arrived while
                // this process was not running (the host paused it, or its wake-up came
                // late) is on time for the arm, which has not moved on yet either.
                match cmd_rx.try_recv() {
                    Ok(None) => break,
                    got => got,
                }
            } else if now >= spin_from {
                let got = cmd_rx.try_recv();
                if matches!(got, Ok(None)) {
                    std::thread::yield_now();
                }
                got
            } else {
                let got = match mark.take() {
                    Some(m) => cmd_rx.recv_since(m, spin_from - now),
                    None => cmd_rx.recv(spin_from - now),
                };
                // Returning well after `spin_from` means the host did not run this process
                // (on a shared core the estimator and controller lost that time too): a
                // miss on this tick is the host's.
                let stolen = Instant::now().saturating_duration_since(spin_from + HOST_STALL_SLACK);
                host_late |= stolen > period / 4;
                if sim_clock && !stolen.is_zero() {
                    excuse(stolen, Some((&mut deadline, &mut spin_from)), &mut start);
                }
                got
            };
            match got {
                Ok(Some(c)) => {
                    let t_rx = monotonic_ns();
                    if let Err(e) = check_header(&c.header, n) {
                        safety.enter(
                            driver,
                            "driver_fault",
                            k,
                            last_good,
                            format!("refusing torque commands: {e}"),
                        );
                        fault = Some(anyhow::anyhow!("refusing torque commands: {e}"));
                        break;
                    }
                    match c.header.seq.cmp(&k) {
                        std::cmp::Ordering::Equal => {
                            answer = Some((c, t_rx));
                            break;
                        }
                        std::cmp::Ordering::Less => {
                            s.late_commands += 1;
                        }
                        std::cmp::Ordering::Greater => {
                            warn!(seq = c.header.seq, k, "command from the future ignored");
                        }
                    }
                }
                Ok(None) => {}
                Err(RecvError::Stop) => {
                    interrupted = true;
                    break;
                }
                Err(e) => {
                    fault = Some(anyhow::Error::new(e).context("receiving torque commands"));
                    break;
                }
            }
        }
        if fault.is_some() {
            s.stop_reason = "driver_fault".to_owned();
            break;
        }
        if interrupted {
            s.stop_reason = "signal".to_owned();
            break;
        }

        match answer {
            Some((c, t_rx)) => {
                let l = [
                    c.t_est_receive_ns.saturating_sub(c.t_sensor_publish_ns),
                    c.t_receive_ns.saturating_sub(c.t_est_publish_ns),
                    t_rx.saturating_sub(c.t_publish_ns),
                    t_rx.saturating_sub(c.t_sensor_publish_ns),
                ];
                for (r, v) in lat.iter_mut().zip(l) {
                    r.record(v);
                }
                row.latency_ns = l;
                row.ctl_compute_ns = c.compute_ns;
                let finite = c.torque_nm[..n].iter().all(|v| v.is_finite());
                let over = c.torque_nm[..n]
                    .iter()
                    .zip(&limits)
                    .any(|(v, lim)| v.abs() > *lim);
                if !valid(&c, n, &limits, scenario.safety.over_limit) {
                    s.rejected_commands += 1;
                    row.flags |= PlantRow::FLAG_REJECTED;
                    if s.rejected_commands <= 5 || s.rejected_commands.is_multiple_of(1000) {
                        warn!(
                            seq = k,
                            finite,
                            over_limit = over,
                            rejected = s.rejected_commands,
                            "torque command rejected (non-finite or beyond the limit); previous torque held"
                        );
                    }
                } else {
                    let rearm = c.header.has(TorqueCommand::FLAG_REARM);
                    if safety.is_safe() && rearm {
                        if let Err(e) = driver.leave_safe_state() {
                            warn!("the driver refused to leave its safe state: {e}");
                        } else {
                            safety.current = None;
                            s.rearms += 1;
                            row.flags |= PlantRow::FLAG_REARMED;
                            info!(cycle = k, "re-armed by command {k}: leaving the safe state");
                        }
                    }
                    if safety.is_safe() {
                        s.ignored_in_safe_state += 1;
                    } else {
                        for i in 0..n {
                            u_applied[i] = c.torque_nm[i].clamp(-limits[i], limits[i]);
                        }
                        if over {
                            s.clamped_commands += 1;
                            row.flags |= PlantRow::FLAG_REJECTED;
                        }
                        applied_seq = k;
                        last_good = Some((k, t_rx));
                    }
                }
            }
            None => {
                if mode == RunMode::Lockstep || k == 0 {
                    let (f, reason) = if k == 0 && mode == RunMode::Realtime {
                        ("no_first_command", "no first command")
                    } else {
                        ("command_stall", "no command")
                    };
                    let detail =
                        format!("{reason} for sample {k} within {} s", args.stall_timeout_s);
                    safety.enter(driver, f, k, last_good, detail);
                    s.stop_reason = f.to_owned();
                } else if !safety.is_safe() {
                    // (In the safe state no command is expected: not a miss.)
                    s.deadline_misses += 1;
                    if host_late {
                        s.deadline_misses_host += 1;
                    }
                    row.flags |= PlantRow::FLAG_DEADLINE_MISS;
                }
            }
        }
        let applied = applied_seq == k && !safety.is_safe();
        if mode == RunMode::Realtime && k > 0 && !applied && !safety.is_safe() {
            // The watchdog: how many of the arm's periods the torque in force has been
            // without a fresh valid command, counting this one (see `ArmTime`).
            let (a, t_a) = last_good.unwrap_or((0, t_pub));
            let ticks = k + 1 - a;
            let wall_ns = monotonic_ns().saturating_sub(t_a);
            let stale = match arm_time {
                ArmTime::DriverTicks => ticks,
                ArmTime::WallClock => ticks.max((wall_ns + period_ns / 2) / period_ns),
            };
            if stale >= timeout_periods {
                // Safe first, then find out why (listing the nodes takes milliseconds).
                safety.host_stall = match arm_time {
                    ArmTime::DriverTicks => {
                        Duration::from_nanos(wall_ns.saturating_sub(ticks * period_ns))
                    }
                    ArmTime::WallClock => Duration::ZERO,
                };
                safety.stale_ticks = stale;
                let detail = format!("no fresh valid torque command for {stale} periods");
                safety.enter(driver, "stale_command", k, last_good, detail);
                let _ = watch_req.try_send(());
                cause_pending = Some(k);
            }
        }
        if !safety.is_safe() {
            if let Some(i) = (0..n).find(|&i| reading.link_pos_rad[i].abs() > pos_limits[i]) {
                let detail = format!(
                    "link {} at {:.4} rad beyond ±{} rad",
                    i + 1,
                    reading.link_pos_rad[i],
                    pos_limits[i]
                );
                safety.enter(driver, "position_limit", k, last_good, detail);
            }
        }
        if safety.is_safe() {
            row.flags |= PlantRow::FLAG_SAFE_STATE;
            applied_seq = NO_COMMAND_SEQ;
            if safety.action == SafeAction::ZeroTorque {
                u_applied = [0.0; MAX_LINKS];
            }
        }

        if let Err(e) = driver.write_torques(k, &u_applied[..n]) {
            safety.enter(
                driver,
                "driver_fault",
                k,
                last_good,
                format!("writing torques: {e}"),
            );
            s.stop_reason = "driver_fault".to_owned();
            fault = Some(anyhow::Error::new(e).context(format!("writing torques at tick {k}")));
            break;
        }
        row.u[..n].copy_from_slice(&u_applied[..n]);
        row.cmd_seq = applied_seq;
        if let Some(l) = log.as_mut() {
            l.log(row, args.common.mode == arm_service::RunMode::Lockstep);
        }
        s.cycles = k + 1;
        if let Some(k0) = cause_pending {
            // The peer watcher's verdict; a peer killed a moment ago may still look alive,
            // so ask again every 50 ticks for a while (each look costs the watcher ~1 ms of
            // CPU, which an unpinned loop thread would otherwise feel).
            if let Ok((f, why)) = watch_ans.try_recv() {
                let periods = safety.stale_ticks;
                safety.explain(
                    f,
                    format!("no fresh valid torque command for {periods} periods ({why})"),
                );
                if f != "stale_command" {
                    cause_pending = None;
                }
            }
            if !safety.is_safe() || k - k0 > CAUSE_RECHECK_TICKS {
                cause_pending = None;
            } else if (k - k0) % 50 == 0 {
                let _ = watch_req.try_send(());
            }
        }
        if s.stop_reason != "completed" {
            // A stalled lockstep run or a missing first command ends the run (safe state).
            break;
        }

        if mode == RunMode::Realtime && clock == Clock::Host {
            if k == 0 {
                start = Instant::now();
            }
            let next = tick_time(start, period_ns, k + 1);
            // If the driver itself was descheduled past the next tick (host stall), re-anchor
            // the schedule instead of firing a burst of catch-up ticks; counted as overruns.
            let now = Instant::now();
            let next = if now > next + period {
                s.plant_overruns += 1;
                start = now - Duration::from_nanos(period_ns * (k + 1));
                now
            } else {
                next
            };
            // Hold the tick: sleep most of the remaining period, then yield to the tick (the
            // margin covers the timer's wake-up latency, at its own length in CPU per period).
            let now = Instant::now();
            if next > now + tick_spin {
                std::thread::sleep(next - now - tick_spin);
            }
            while Instant::now() < next {
                std::thread::yield_now();
            }
        }
        if stop_requested() {
            s.stop_reason = "signal".to_owned();
            break;
        }
    }
    s.process = meter.finish(s.cycles, sensor_tx.sent());
    s.commands_without_wakeup = cmd_rx.unwoken();
    s.has_truth = reading.has_truth;

    // Tell estimator and controller the run is over.
    let last = s.cycles;
    let _ = sensor_tx.send_with(|smp| {
        smp.header = SampleHeader::new(n as u32, last);
        smp.header.set(SensorSample::FLAG_STOPPING, true);
        smp.header
            .set(SensorSample::FLAG_SAFE_STATE, safety.is_safe());
        smp.t_publish_ns = monotonic_ns();
    });
    if let Err(e) = driver.shutdown() {
        warn!("driver shutdown: {e}");
    }
    if s.stop_reason == "signal" {
        info!(cycles = s.cycles, "interrupted; logs flushed");
    }
    let names = [
        "plant_to_estimator",
        "estimator_to_controller",
        "controller_to_plant",
        "loop",
        "tick_late",
    ];
    for (name, r) in names.iter().zip(&lat) {
        s.latency_ns.insert((*name).to_owned(), r.summary());
    }
    if let Some(l) = log.take() {
        let stats = l.finish().context("flushing plant.csv")?;
        s.log_dropped = stats.dropped;
    }
    s.lost_commands = s.cycles.saturating_sub(lat[3].count());
    s.safe_stop = safety.events.first().cloned();
    s.safe_events = safety.events;
    s.driver_counters = driver
        .counters()
        .into_iter()
        .map(|(k, v)| (k.to_owned(), v))
        .collect();
    if let Some(dir) = &args.common.log_dir {
        write_json(&dir.join("plant_summary.json"), &s)?;
    }
    info!(
        cycles = s.cycles,
        deadline_misses = s.deadline_misses,
        deadline_misses_host = s.deadline_misses_host,
        stop_reason = %s.stop_reason,
        cpu_pct = format_args!("{:.1}", s.process.cpu_pct),
        own_allocs_per_cycle = s.process.own_allocs_per_cycle,
        contract = CONTRACT_VERSION,
        "driver done"
    );
    match fault {
        Some(e) => Err(e),
        None if s.stop_reason == "command_stall" || s.stop_reason == "no_first_command" => {
            let d = s.safe_stop.as_ref().map_or("", |x| x.detail.as_str());
            bail!("stopped in the safe state: {d}")
        }
        None => Ok(s),
    }
}

/// When tick `k` of a schedule anchored at `start` begins (u64 nanoseconds: a `Duration`
/// times `k as u32` would wrap after 2^32 ticks).
fn tick_time(start: Instant, period_ns: u64, k: u64) -> Instant {
    start + Duration::from_nanos(period_ns.saturating_mul(k))
}

/// A command the arm may apply: finite, and within the torque limits unless they clamp.
fn valid(c: &TorqueCommand, n: usize, limits: &[f64], over_limit: OverLimit) -> bool {
    c.torque_nm[..n]
        .iter()
        .zip(limits)
        .all(|(v, lim)| v.is_finite() && (over_limit == OverLimit::Clamp || v.abs() <= *lim))
}

fn write_json(path: &Path, v: &impl Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(v)?;
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}
