//! `arm-estimator`: state observer (eq. 49-51) and NDO (eq. 17-22) as a process. Wakes on each
//! sensor sample, estimates velocities and disturbances from the measured positions and the
//! torque the plant actually applied, and publishes a state estimate answering that sample.

use anyhow::{bail, Context, Result};
use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_control::stack::Estimator;
use arm_service::records::EstimatorRow;
use arm_service::{
    create_node, driver_liveness, init_tracing, monotonic_ns, pin_to_cpu, CommonArgs, CsvLog,
    DriverLiveness, LatencyRecorder, LoopCost, LoopMeter, OnDriverLoss, RecvError, SampleRx,
    SampleTx,
};
use clap::Parser;
use serde::Serialize;
use shared_types::{check_header, SampleHeader, SensorSample, StateEstimate, MAX_LINKS};
use std::time::{Duration, Instant};
use tracing::{error, info, warn};

arm_service::counting_allocator!();

/// State observer + nonlinear disturbance observer.
#[derive(Debug, Parser)]
#[command(name = "arm-estimator", version)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Check the driver's liveness when no sensor sample arrived for this long [s].
    #[arg(long, default_value_t = 0.5)]
    plant_timeout_s: f64,
    /// When the driver is lost (its node dead or gone): stop, or wait for it to come back.
    #[arg(long, value_enum, default_value_t = OnDriverLoss::Stop)]
    on_driver_loss: OnDriverLoss,
}

#[derive(Debug, Serialize)]
struct EstimatorSummary {
    cycles: u64,
    lost_samples: u64,
    invalid_inputs: u64,
    compute_ns: arm_service::LatencySummary,
    log_dropped: u64,
    stop_reason: String,
    /// Samples found only when a blocking wait timed out (lost wake-ups; see
    /// `arm_service::Waiter::unwoken`).
    samples_without_wakeup: u64,
    process: LoopCost,
}

fn main() {
    init_tracing();
    if let Err(e) = run(Args::parse()) {
        error!("{e:#}");
        eprintln!("arm-estimator: error: {e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> Result<()> {
    let s = Scenario::load(args.common.config.as_deref()).context("loading the scenario")?;
    let d = Design::new(&s).context("designing observer and NDO")?;
    for w in &d.warnings {
        warn!("{w}");
    }
    let n = s.n();
    pin_to_cpu(args.common.cpu).context("pinning to the requested CPU")?;
    let (node, _) =
        create_node(&args.common.domain, "arm-estimator").context("creating the iceoryx2 node")?;
    let mut rx = SampleRx::<SensorSample>::open(&node, args.common.wait_config())
        .context("opening arm/sensor")?;
    let mut tx = SampleTx::<StateEstimate>::open(&node).context("opening arm/estimate")?;
    let mut log = match &args.common.log_dir {
        Some(dir) => Some(
            CsvLog::create(
                dir.join("estimator.csv"),
                &EstimatorRow::header(n),
                EstimatorRow::format,
                8192,
            )
            .context("creating estimator.csv")?,
        ),
        None => None,
    };
    let mut est = Estimator::new(&d, &s);
    let mut compute = LatencyRecorder::new()?;
    let mut cycles = 0u64;
    let mut lost = 0u64;
    let mut expected: Option<u64> = None;
    let mut last_sample = Instant::now();
    let mut seen_plant = false;
    let mut waiting_for_driver = false;
    let stop_reason;
    info!(n, c = d.ndo_c, "estimator waiting for sensor samples");
    arm_service::set_realtime_priority(Some(args.common.rt_priority));
    let meter = LoopMeter::start();
    loop {
        match rx.recv(Duration::from_millis(100)) {
            Ok(Some(smp)) => {
                let t_rx = monotonic_ns();
                seen_plant = true;
                last_sample = Instant::now();
                if smp.header.has(SensorSample::FLAG_STOPPING) {
                    stop_reason = "plant finished".to_owned();
                    break;
                }
                if let Err(e) = check_header(&smp.header, n) {
                    bail!("refusing sensor samples: {e}");
                }
                let k = smp.header.seq;
                if waiting_for_driver || expected.is_some_and(|e| k + 1 < e) {
                    // A driver (re)started: its arm state has nothing to do with ours.
                    info!(seq = k, "driver samples (re)started: estimator reset");
                    est = Estimator::new(&d, &s);
                    expected = None;
                    waiting_for_driver = false;
                }
                if let Some(e) = expected {
                    lost += k.saturating_sub(e);
                }
                expected = Some(k + 1);
                let mut y = [0.0; 2 * MAX_LINKS];
                y[..n].copy_from_slice(&smp.link_pos_rad[..n]);
                y[n..2 * n].copy_from_slice(&smp.motor_pos_rad[..n]);
                let e = est.step(&y[..2 * n], &smp.applied_torque_nm[..n]);
                let t_done = monotonic_ns();
                let invalid = e.invalid_input;
                let driver_safe = smp.header.has(SensorSample::FLAG_SAFE_STATE);
                tx.send_with(|o| {
                    o.header = SampleHeader::new(n as u32, k);
                    o.header.set(StateEstimate::FLAG_INVALID_INPUT, invalid);
                    o.header.set(StateEstimate::FLAG_DRIVER_SAFE, driver_safe);
                    o.sim_time_s = smp.sim_time_s;
                    o.t_sensor_publish_ns = smp.t_publish_ns;
                    o.t_receive_ns = t_rx;
                    o.compute_ns = t_done - t_rx;
                    o.link_pos_rad[..n].copy_from_slice(&e.x_tilde[..n]);
                    o.motor_pos_rad[..n].copy_from_slice(&e.x_tilde[n..2 * n]);
                    o.link_vel_hat_rad_s[..n].copy_from_slice(&e.x_tilde[2 * n..3 * n]);
                    o.motor_vel_hat_rad_s[..n].copy_from_slice(&e.x_tilde[3 * n..4 * n]);
                    o.link_pos_hat_rad[..n].copy_from_slice(&e.x_hat[..n]);
                    o.motor_pos_hat_rad[..n].copy_from_slice(&e.x_hat[n..2 * n]);
                    o.f_hat_link_nm[..n].copy_from_slice(&e.f_hat[..n]);
                    o.f_hat_motor_nm[..n].copy_from_slice(&e.f_hat[n..2 * n]);
                    o.t_publish_ns = monotonic_ns();
                })
                .context("publishing a state estimate")?;
                compute.record(t_done - t_rx);
                cycles += 1;
                if let Some(l) = log.as_mut() {
                    let mut row = EstimatorRow {
                        n: n as u32,
                        seq: k,
                        dq_hat: [0.0; 2 * MAX_LINKS],
                        f_hat: [0.0; 2 * MAX_LINKS],
                        compute_ns: t_done - t_rx,
                        invalid: u32::from(invalid),
                    };
                    row.dq_hat[..2 * n].copy_from_slice(&e.x_tilde[2 * n..4 * n]);
                    row.f_hat[..2 * n].copy_from_slice(&e.f_hat[..2 * n]);
                    l.log(row, args.common.mode == arm_service::RunMode::Lockstep);
                }
            }
            Ok(None) => {
                // No sample: is the driver still there? (iceoryx2 dead-node detection.)
                if seen_plant
                    && !waiting_for_driver
                    && last_sample.elapsed().as_secs_f64() > args.plant_timeout_s
                {
                    let why = match driver_liveness(node.config()) {
                        DriverLiveness::Alive => None,
                        DriverLiveness::Dead(who) => Some(format!("driver {who} died")),
                        DriverLiveness::Gone => {
                            Some("driver gone without a final sample".to_owned())
                        }
                    };
                    if let Some(why) = why {
                        if args.on_driver_loss == OnDriverLoss::Stop {
                            stop_reason = format!("{why}; stopping (--on-driver-loss stop)");
                            warn!("{stop_reason}");
                            break;
                        }
                        warn!("{why}; waiting for a driver (--on-driver-loss wait)");
                        waiting_for_driver = true;
                    }
                }
            }
            Err(RecvError::Stop) => {
                stop_reason = "signal".to_owned();
                break;
            }
            Err(e) => return Err(e).context("receiving sensor samples"),
        }
    }
    let dropped = match log.take() {
        Some(l) => l.finish().context("flushing estimator.csv")?.dropped,
        None => 0,
    };
    let summary = EstimatorSummary {
        cycles,
        lost_samples: lost,
        invalid_inputs: est.invalid_inputs,
        compute_ns: compute.summary(),
        log_dropped: dropped,
        stop_reason,
        samples_without_wakeup: rx.unwoken(),
        process: meter.finish(cycles, tx.sent()),
    };
    if let Some(dir) = &args.common.log_dir {
        std::fs::write(
            dir.join("estimator_summary.json"),
            serde_json::to_string_pretty(&summary)?,
        )
        .context("writing estimator_summary.json")?;
    }
    info!(cycles, lost, "estimator done");
    Ok(())
}
