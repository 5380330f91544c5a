//! The driver loop, done once for every [`Driver`]: `driver_main` (the whole `main` of a
//! driver binary) and [`run_driver`], which sets up the iceoryx2 ports, the CSV log and the
//! handshake, runs the [`Loop`](crate::tick::Loop) under an
//! [`ExitGuard`](crate::guard::ExitGuard) and writes the run summary.

use std::time::{Duration, Instant};

use crate::row::DriverRow;
use anyhow::{bail, Context, Result};
use arm_ipc::{
    create_node, init_tracing, pin_to_cpu, stop_requested, CommonArgs, CsvLog, LoopMeter, SampleRx,
    SampleTx,
};
use arm_schema::{DriverSummary, StopReason};
use shared_types::{SensorSample, TorqueCommand, CONTRACT_VERSION, MAX_LINKS};
use tracing::{error, info};

use crate::clock::TickClock;
use crate::config::DriverConfig;
use crate::gate::CommandGate;
use crate::guard::ExitGuard;
use crate::peers::PeerWatch;
use crate::recorder::RecorderWait;
use crate::safety::Safety;
use crate::sensor::SensorCheck;
use crate::summary::{self, Latencies, Record};
use crate::tick::{End, Loop, Setup};
use crate::watchdog::Watchdog;
use crate::Driver;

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
    /// Host clock: the most of each period's tail the driver spins (yielding) instead of
    /// sleeping through, so the tick starts on time despite the timer's wake-up latency [µs],
    /// at most a tenth of the period. The driver learns how much of it the timer's wake-up
    /// leaves (enough for 9 ticks in 10) and spins only that, unless `--tick-spin-fixed`.
    #[arg(long, value_name = "US", default_value_t = 50)]
    pub tick_spin_us: u64,
    /// Host clock: spin the whole `--tick-spin-us` before every tick instead of learning it.
    #[arg(long)]
    pub tick_spin_fixed: bool,
    /// Host clock: ring the estimator's doorbell when the spin to the tick starts, ahead of
    /// the sample, so that the sample's own ring makes no syscall and the wake-up leaves the
    /// sample's path. Right only when the estimator shares this core at a lower SCHED_FIFO
    /// priority, so that it cannot run before the driver blocks for its command; `arm-launch`
    /// sets it for `--placement same-core` with real-time priorities. Elsewhere it costs the
    /// estimator a wasted wake-up per tick (and loses nothing).
    #[arg(long)]
    pub wake_ahead: bool,
    /// Host clock, real time: tick k at `NS + k · period` on `CLOCK_MONOTONIC` instead of a
    /// period after tick 0's end, so that drivers given grids of one epoch (a launch of
    /// several arms; their phases folded in) tick at instants known to each other. If tick 0
    /// ends after tick 1 was due, the ticks go to the grid's next instants; the summary's
    /// `tick_grid` says by how many periods, and how far the schedule was off the grid at the
    /// end.
    #[arg(long, value_name = "NS")]
    pub epoch_ns: Option<u64>,
    /// Lockstep: publish a cycle only while the recorder (`arm-record`) has taken all but
    /// half a queue of the samples before it (`arm/record/progress`), so that a recorder
    /// whose core pauses loses nothing; a recorder that does not move for
    /// `--stall-timeout-s` is left behind with a warning. Ignored in real time, where the
    /// loop never waits on an onlooker. `arm-launch` sets it for a recorded lockstep run.
    #[arg(long)]
    pub await_recorder: bool,
    /// Test hook: stamp samples with this contract version to exercise the peers' refusal.
    #[arg(long, hide = true)]
    pub contract_version_for_test: Option<u32>,
}

/// Parses `A`, loads the driver's sections of the scenario ([`DriverConfig`]), builds the
/// driver with `make` and runs it; exits the process with 1 and the error on stderr on
/// failure. The whole `main` of a driver binary. `make` gets the arguments too (the scenario
/// path is `args.as_ref().common.config`, for a driver that reads more of the file).
pub fn driver_main<A, D>(make: impl FnOnce(&A, &DriverConfig) -> Result<D>)
where
    A: clap::Parser + AsRef<DriverArgs>,
    D: Driver,
{
    init_tracing();
    let args = A::parse();
    let result = (|| {
        let d = args.as_ref();
        let config =
            DriverConfig::load(d.common.config.as_deref()).context("loading the scenario")?;
        let mut driver = make(&args, &config).context("starting the driver")?;
        run_driver(&mut driver, &config, d).map(|_| ())
    })();
    if let Err(e) = result {
        error!("{e:#}");
        eprintln!("{}: error: {e:#}", arm_ipc::process_name());
        std::process::exit(1);
    }
}

/// Start-up handshake: waits for the estimator (a sensor subscriber that is not an onlooker
/// such as the recorder) and the controller (command publisher; it subscribes to estimates
/// before it publishes, so nothing the estimator sends is lost). On failure the driver is
/// shut down.
fn wait_for_peers(
    driver: &mut impl Driver,
    tx: &SampleTx<SensorSample>,
    rx: &SampleRx<TorqueCommand>,
    args: &DriverArgs,
) -> Result<()> {
    let t_connect = Instant::now();
    while tx.loop_subscriber_count() == 0 || rx.publisher_count() == 0 {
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
        if let Err(e) = driver.idle() {
            let _ = driver.shutdown();
            return Err(anyhow::Error::new(e).context("keeping the hardware up before the loop"));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}

/// `driver.csv` in `--log-dir`, if given.
fn open_log(args: &DriverArgs, n: usize) -> Result<Option<CsvLog<DriverRow>>> {
    let Some(dir) = &args.common.log_dir else {
        return Ok(None);
    };
    let log = CsvLog::create(
        dir.join("driver.csv"),
        &DriverRow::header(n),
        DriverRow::format,
        1 << 14,
    )
    .context("creating driver.csv")?;
    Ok(Some(log))
}

/// What the loop runs with, from the config, the arguments and the driver.
fn setup(driver: &impl Driver, config: &DriverConfig, args: &DriverArgs) -> Setup {
    let n = config.n();
    let mut position_limit = [f64::INFINITY; MAX_LINKS];
    position_limit[..n].copy_from_slice(config.position_limit());
    Setup {
        n,
        mode: args.common.mode,
        clock: driver.clock(),
        arm_time: driver.arm_time(),
        stall: Duration::from_secs_f64(args.stall_timeout_s),
        stall_timeout_s: args.stall_timeout_s,
        wire_version: args.contract_version_for_test.unwrap_or(CONTRACT_VERSION),
        gate: CommandGate::new(config.torque_limit(), config.safety().over_limit),
        position_limit,
        sensor: SensorCheck::new(
            config.speed_limit(),
            config.safety().sensor_jump_margin_rad,
            config.period(),
            driver.arm_time(),
        ),
        wake_ahead: args.wake_ahead,
        epoch_ns: args.epoch_ns,
        alloc_per_tick_for_test: args.common.alloc_per_cycle_for_test,
    }
}

/// Runs `driver` for the configured run until the last cycle, a signal or a fault; writes
/// `driver.csv` and `driver_summary.json` into `--log-dir`. A driver fault is returned as an
/// error after the logs and summary are written. Whichever way the loop ends, it ends in the
/// final `FLAG_STOPPING` sample and [`Driver::shutdown`], and in the safe state unless the run
/// completed or a signal stopped it (the loop runs under a guard that does this on drop).
pub fn run_driver<D: Driver>(
    driver: &mut D,
    config: &DriverConfig,
    args: &DriverArgs,
) -> Result<DriverSummary> {
    let n = config.n();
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
    if !args.common.fail_sends_for_test.is_empty() {
        sensor_tx.fail_sends_for_test(args.common.fail_sends_for_test.clone());
    }
    let mut cmd_rx = SampleRx::<TorqueCommand>::open(&node, args.common.wait_config())
        .context("opening arm/command")?;
    let recorder = match (args.await_recorder, args.common.mode) {
        (true, arm_ipc::RunMode::Lockstep) => Some(RecorderWait::open(&node)?),
        (true, arm_ipc::RunMode::Realtime) => {
            info!("--await-recorder is for lockstep; in real time the loop waits on no onlooker");
            None
        }
        (false, _) => None,
    };
    let log = open_log(args, n)?;
    let lat = Latencies::new()?;
    wait_for_peers(driver, &sensor_tx, &cmd_rx, args)?;

    let set = setup(driver, config, args);
    // What iceoryx2 allocates per loan, measured on this (the loop's) thread and publisher.
    let allocs_per_loan = sensor_tx.measure_loan_allocations(16, 64);
    let cycles = args.cycles.unwrap_or_else(|| config.cycles());
    let timeout_periods = u64::from(config.safety().command_timeout_periods);
    info!(
        driver = driver.name(),
        mode = ?set.mode,
        clock = ?set.clock,
        arm_time = ?set.arm_time,
        timeout_periods,
        cycles,
        rate_hz = config.rate_hz(),
        n,
        "driver running"
    );
    let mut clock = TickClock::new(config.period(), Duration::from_micros(args.tick_spin_us));
    if args.tick_spin_fixed {
        clock = clock.fixed_spin();
    }
    let watchdog = Watchdog::new(timeout_periods, set.arm_time, clock.period_ns());
    let safety = Safety::new(config.safety().safe_action);
    // From here on, every way out ends in the final sample and `shutdown`.
    let mut g = ExitGuard::new(driver, &mut sensor_tx, safety, watchdog, n);
    let peers = PeerWatch::start(node.config())?;
    let mut lp = Loop::new(set, &mut cmd_rx, clock, peers, log, lat);
    lp.recorder = recorder;
    arm_ipc::set_realtime_priority(Some(args.common.rt_priority));
    let meter = LoopMeter::start();
    let end = lp.run(&mut g, cycles);
    let s = close(g, lp, &end, &meter, cleanup.count(), allocs_per_loan)?;
    finish(s, end, args)
}

/// Closes the guard (safe state unless the loop ended cleanly, final sample, shutdown),
/// flushes `driver.csv` and gathers the summary.
fn close<D: Driver>(
    mut g: ExitGuard<'_, D>,
    mut lp: Loop<'_>,
    end: &End,
    meter: &LoopMeter,
    stale_nodes_removed: usize,
    allocs_per_loan: Option<f64>,
) -> Result<DriverSummary> {
    if end.is_clean() {
        g.finished_cleanly();
    }
    let process = meter.finish_measured(g.cycles, g.tx.loans(), allocs_per_loan);
    info!(
        allocs_per_loan = allocs_per_loan.unwrap_or(f64::NAN),
        loans = g.tx.loans(),
        "iceoryx2's allocations per loan, measured before the loop"
    );
    if g.close().is_err() {
        lp.counters.send_failures += 1;
    }
    if end.reason == StopReason::Signal {
        info!(cycles = g.cycles, "interrupted; logs flushed");
    }
    let log_dropped = match lp.log.take() {
        Some(l) => l.finish().context("flushing driver.csv")?.dropped,
        None => 0,
    };
    Ok(Record {
        driver: g.driver.name(),
        cycles: g.cycles,
        counters: lp.counters,
        stop_reason: end.reason,
        safe_events: g.safety.take_events(),
        latencies: &lp.lat,
        process,
        log_dropped,
        stale_nodes_removed,
        overruns: lp.clock.overruns,
        host_stalls: (lp.clock.stalls, lp.clock.stall_total_ns),
        commands_without_wakeup: lp.cmd_rx.unwoken(),
        driver_counters: g.driver.counters(),
        has_truth: lp.reading.has_truth,
        torque_step_nm: g.driver.torque_step_nm(),
        torque_peak_nm: g.driver.torque_peak_nm(),
        tick_grid: lp.tick_grid(g.cycles),
        recorder_wait: lp.recorder.as_ref().map(RecorderWait::summary),
    }
    .summary())
}

/// Writes the summary and turns how the run ended into the result.
fn finish(s: DriverSummary, end: End, args: &DriverArgs) -> Result<DriverSummary> {
    if let Some(dir) = &args.common.log_dir {
        summary::write(dir, &s)?;
    }
    info!(
        cycles = s.cycles,
        deadline_misses = s.deadline_misses,
        deadline_misses_host = s.deadline_misses_host,
        send_failures = s.send_failures,
        stop_reason = %s.stop_reason,
        cpu_pct = format_args!("{:.1}", s.process.cpu_pct),
        own_allocs_per_cycle = s.process.own_allocs_per_cycle,
        contract = CONTRACT_VERSION,
        "driver done"
    );
    match (end.error, s.stop_reason) {
        (Some(e), _) => Err(e),
        (None, StopReason::CommandStall | StopReason::NoFirstCommand) => {
            let d = s.safe_stop.as_ref().map_or("", |x| x.detail.as_str());
            bail!("stopped in the safe state: {d}")
        }
        (None, _) => Ok(s),
    }
}
