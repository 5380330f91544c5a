//! `arm-controller`: LQR state feedback (eq. 45-50) plus NDO compensation u = u_c − f̂1 − f̂2
//! (eq. 19) as a process. Wakes on each state estimate and publishes the torque command
//! answering the same sensor sample.

use anyhow::{bail, Context, Result};
use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_control::stack::Controller;
use arm_service::records::ControllerRow;
use arm_service::{
    create_node, driver_liveness, init_tracing, monotonic_ns, pin_to_cpu, CommonArgs, CsvLog,
    DriverLiveness, LatencyRecorder, LoopCost, LoopMeter, OnDriverLoss, RecvError, SampleRx,
    SampleTx,
};
use clap::Parser;
use serde::Serialize;
use shared_types::{check_header, SampleHeader, StateEstimate, TorqueCommand, MAX_LINKS};
use std::time::{Duration, Instant};
use tracing::{error, info, warn};

arm_service::counting_allocator!();

/// NDO compensation switch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum OnOff {
    On,
    Off,
}

/// LQR + NDO compensation.
#[derive(Debug, Parser)]
#[command(name = "arm-controller", version)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// NDO compensation (eq. 19); default: the scenario's `ndo.compensation`.
    #[arg(long, value_enum)]
    ndo: Option<OnOff>,
    /// Check the peers' liveness when no estimate arrived for this long [s].
    #[arg(long, default_value_t = 0.5)]
    peer_timeout_s: f64,
    /// When the driver is lost (its node dead or gone): stop, or wait for it to come back.
    #[arg(long, value_enum, default_value_t = OnDriverLoss::Stop)]
    on_driver_loss: OnDriverLoss,
    /// Ask the driver to leave its safe state: while estimates say the driver is safe, flag
    /// the commands `REARM`. For a controller (re)joining a running driver; an explicit
    /// operator decision, never the default.
    #[arg(long)]
    rearm: bool,
    /// Test hook: replace the torque of joint 1 at these cycles, `KIND@CYCLE` with KIND
    /// `nan`, `inf` or `big` (1e9 N m), comma-separated, to exercise the driver's refusal.
    #[arg(long, hide = true, value_delimiter = ',')]
    inject_invalid_for_test: Vec<String>,
}

/// Parses `--inject-invalid-for-test` entries.
fn parse_injections(items: &[String]) -> Result<Vec<(u64, f64)>> {
    items
        .iter()
        .map(|it| {
            let (kind, cycle) = it
                .split_once('@')
                .with_context(|| format!("{it:?}: expected KIND@CYCLE"))?;
            let v = match kind {
                "nan" => f64::NAN,
                "inf" => f64::INFINITY,
                "big" => 1e9,
                _ => bail!("{it:?}: KIND must be nan, inf or big"),
            };
            Ok((
                cycle
                    .parse()
                    .with_context(|| format!("{it:?}: bad cycle"))?,
                v,
            ))
        })
        .collect()
}

#[derive(Debug, Serialize)]
struct ControllerSummary {
    cycles: u64,
    lost_samples: u64,
    invalid_inputs: u64,
    compensation: bool,
    compute_ns: arm_service::LatencySummary,
    log_dropped: u64,
    stop_reason: String,
    /// Samples found only when a blocking wait timed out (lost wake-ups; see
    /// `arm_service::Waiter::unwoken`).
    samples_without_wakeup: u64,
    rearm_requests: u64,
    process: LoopCost,
}

fn main() {
    init_tracing();
    if let Err(e) = run(Args::parse()) {
        error!("{e:#}");
        eprintln!("arm-controller: error: {e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> Result<()> {
    let s = Scenario::load(args.common.config.as_deref()).context("loading the scenario")?;
    let d = Design::new(&s).context("designing the LQR controller")?;
    let compensation = args.ndo.map_or(s.ndo.compensation, |v| v == OnOff::On);
    let n = s.n();
    pin_to_cpu(args.common.cpu).context("pinning to the requested CPU")?;
    let (node, _) =
        create_node(&args.common.domain, "arm-controller").context("creating the iceoryx2 node")?;
    // Subscribe before publishing: the plant takes our publisher as "controller ready".
    let mut rx = SampleRx::<StateEstimate>::open(&node, args.common.wait_config())
        .context("opening arm/estimate")?;
    let mut tx = SampleTx::<TorqueCommand>::open(&node).context("opening arm/command")?;
    let mut log = match &args.common.log_dir {
        Some(dir) => Some(
            CsvLog::create(
                dir.join("controller.csv"),
                &ControllerRow::header(n),
                ControllerRow::format,
                8192,
            )
            .context("creating controller.csv")?,
        ),
        None => None,
    };
    let injections = parse_injections(&args.inject_invalid_for_test)?;
    let mut ctl = Controller::new(&d, compensation);
    let mut compute = LatencyRecorder::new()?;
    let (mut cycles, mut lost) = (0u64, 0u64);
    let mut expected: Option<u64> = None;
    let mut last_sample = Instant::now();
    let mut seen = false;
    let stop_reason;
    let mut rearm_requests = 0u64;
    let mut driver_lost_logged = false;
    info!(
        n,
        compensation,
        rearm = args.rearm,
        "controller waiting for estimates"
    );
    arm_service::set_realtime_priority(Some(args.common.rt_priority));
    let meter = LoopMeter::start();
    loop {
        match rx.recv(Duration::from_millis(100)) {
            Ok(Some(e)) => {
                let t_rx = monotonic_ns();
                seen = true;
                last_sample = Instant::now();
                if let Err(err) = check_header(&e.header, n) {
                    bail!("refusing state estimates: {err}");
                }
                let k = e.header.seq;
                if let Some(x) = expected {
                    lost += k.saturating_sub(x);
                }
                expected = Some(k + 1);
                let mut x_tilde = [0.0; 4 * MAX_LINKS];
                x_tilde[..n].copy_from_slice(&e.link_pos_rad[..n]);
                x_tilde[n..2 * n].copy_from_slice(&e.motor_pos_rad[..n]);
                x_tilde[2 * n..3 * n].copy_from_slice(&e.link_vel_hat_rad_s[..n]);
                x_tilde[3 * n..4 * n].copy_from_slice(&e.motor_vel_hat_rad_s[..n]);
                let mut f_hat = [0.0; 2 * MAX_LINKS];
                f_hat[..n].copy_from_slice(&e.f_hat_link_nm[..n]);
                f_hat[n..2 * n].copy_from_slice(&e.f_hat_motor_nm[..n]);
                let mut c = *ctl.step(&x_tilde[..4 * n], &f_hat[..2 * n]);
                if let Some(&(_, v)) = injections.iter().find(|(at, _)| *at == k) {
                    warn!(seq = k, value = v, "test hook: sending an invalid torque");
                    c.u[0] = v;
                }
                let t_done = monotonic_ns();
                let invalid = c.invalid_input;
                let rearm = args.rearm && e.header.has(StateEstimate::FLAG_DRIVER_SAFE);
                if rearm {
                    rearm_requests += 1;
                    if rearm_requests == 1 {
                        info!(seq = k, "driver in its safe state: requesting a re-arm");
                    }
                }
                tx.send_with(|o| {
                    o.header = SampleHeader::new(n as u32, k);
                    o.header.set(TorqueCommand::FLAG_REARM, rearm);
                    o.header
                        .set(TorqueCommand::FLAG_COMPENSATION_ON, compensation);
                    o.header.set(TorqueCommand::FLAG_INVALID_INPUT, invalid);
                    o.sim_time_s = e.sim_time_s;
                    o.t_sensor_publish_ns = e.t_sensor_publish_ns;
                    o.t_est_receive_ns = e.t_receive_ns;
                    o.t_est_publish_ns = e.t_publish_ns;
                    o.t_receive_ns = t_rx;
                    o.compute_ns = t_done - t_rx;
                    o.torque_nm[..n].copy_from_slice(&c.u[..n]);
                    o.u_c_nm[..n].copy_from_slice(&c.u_c[..n]);
                    o.t_publish_ns = monotonic_ns();
                })
                .context("publishing a torque command")?;
                compute.record(t_done - t_rx);
                cycles += 1;
                if let Some(l) = log.as_mut() {
                    let mut row = ControllerRow {
                        n: n as u32,
                        seq: k,
                        u: [0.0; MAX_LINKS],
                        u_c: [0.0; MAX_LINKS],
                        compute_ns: t_done - t_rx,
                    };
                    row.u[..n].copy_from_slice(&c.u[..n]);
                    row.u_c[..n].copy_from_slice(&c.u_c[..n]);
                    l.log(row, args.common.mode == arm_service::RunMode::Lockstep);
                }
            }
            Ok(None) => {
                // The estimator exits after the plant's final sample; leave with it once
                // its queue is drained (this branch means nothing arrived for 100 ms).
                if seen && rx.publisher_count() == 0 {
                    stop_reason = "estimator finished".to_owned();
                    break;
                }
                if last_sample.elapsed().as_secs_f64() > args.peer_timeout_s {
                    if rx.publisher_count() == 0 && seen {
                        stop_reason = "estimator gone".to_owned();
                        warn!("{stop_reason}; stopping");
                        break;
                    }
                    let why = match driver_liveness(node.config()) {
                        DriverLiveness::Alive => None,
                        DriverLiveness::Dead(who) => Some(format!("driver {who} died")),
                        DriverLiveness::Gone if seen => {
                            Some("driver gone without a final sample".to_owned())
                        }
                        DriverLiveness::Gone => None,
                    };
                    if let Some(why) = why {
                        if args.on_driver_loss == OnDriverLoss::Stop {
                            stop_reason = format!("{why}; stopping (--on-driver-loss stop)");
                            warn!("{stop_reason}");
                            break;
                        }
                        if !driver_lost_logged {
                            warn!("{why}; waiting for a driver (--on-driver-loss wait)");
                            driver_lost_logged = true;
                        }
                    } else {
                        driver_lost_logged = false;
                    }
                }
            }
            Err(RecvError::Stop) => {
                stop_reason = "signal".to_owned();
                break;
            }
            Err(err) => return Err(err).context("receiving state estimates"),
        }
    }
    let dropped = match log.take() {
        Some(l) => l.finish().context("flushing controller.csv")?.dropped,
        None => 0,
    };
    let summary = ControllerSummary {
        cycles,
        lost_samples: lost,
        invalid_inputs: ctl.invalid_inputs,
        compensation,
        compute_ns: compute.summary(),
        log_dropped: dropped,
        stop_reason,
        samples_without_wakeup: rx.unwoken(),
        rearm_requests,
        process: meter.finish(cycles, tx.sent()),
    };
    if let Some(dir) = &args.common.log_dir {
        std::fs::write(
            dir.join("controller_summary.json"),
            serde_json::to_string_pretty(&summary)?,
        )
        .context("writing controller_summary.json")?;
    }
    info!(cycles, lost, "controller done");
    Ok(())
}
