//! `arm-plant`: the simulated actual arm as a process. Publishes a sensor sample every tick,
//! applies the torque command answering the previous sample, and keeps the arm safe when
//! commands stop coming or are invalid.
//!
//! Timing modes: `realtime` ticks on the wall clock at the configured rate and holds the last
//! command when a new one misses its deadline (counted); `lockstep` advances only when the
//! command answering the last sample has arrived, which makes the run deterministic.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use arm_control::config::{OverLimit, SafeAction, Scenario};
use arm_control::stack::Plant;
use arm_service::records::PlantRow;
use arm_service::{
    create_node, init_tracing, monotonic_ns, pin_to_cpu, stop_requested, CommonArgs, CsvLog,
    LatencyRecorder, RecvError, RunMode, SampleRx, SampleTx,
};
use arm_types::{check_header, SampleHeader, SensorSample, TorqueCommand, CONTRACT_VERSION};
use clap::Parser;
use serde::Serialize;
use tracing::{error, info, warn};

/// Simulated flexible-joint arm (the actual parameters of the scenario).
#[derive(Debug, Parser)]
#[command(name = "arm-plant", version)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// How long to wait for estimator and controller to connect before giving up [s].
    #[arg(long, default_value_t = 20.0)]
    connect_timeout_s: f64,
    /// Lockstep: how long a missing command may stall the loop before it counts as a fault [s].
    #[arg(long, default_value_t = 5.0)]
    stall_timeout_s: f64,
    /// Stop after this many cycles (default: the scenario's duration).
    #[arg(long)]
    cycles: Option<u64>,
    /// Test hook: stamp samples with this contract version to exercise the peers' refusal.
    #[arg(long, hide = true)]
    contract_version_for_test: Option<u32>,
}

/// What ended the run in a safe state.
#[derive(Debug, Clone, Serialize)]
struct SafeStop {
    fault: String,
    cycle: u64,
    last_good_cycle: u64,
    time_to_safe_ns: u64,
    detail: String,
}

#[derive(Debug, Serialize)]
struct PlantSummary {
    cycles: u64,
    deadline_misses: u64,
    late_commands: u64,
    lost_commands: u64,
    rejected_commands: u64,
    clamped_commands: u64,
    safe_stop: Option<SafeStop>,
    latency_ns: std::collections::BTreeMap<String, arm_service::LatencySummary>,
    log_dropped: u64,
    stale_nodes_removed: usize,
    plant_overruns: u64,
}

fn main() {
    init_tracing();
    if let Err(e) = run(Args::parse()) {
        error!("{e:#}");
        eprintln!("arm-plant: error: {e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> Result<()> {
    let scenario = Scenario::load(args.common.config.as_deref()).context("loading the scenario")?;
    let n = scenario.n();
    pin_to_cpu(args.common.cpu).context("pinning to the requested CPU")?;
    let (node, cleanup) =
        create_node(&args.common.domain, "arm-plant").context("creating the iceoryx2 node")?;
    let mut sensor_tx = SampleTx::<SensorSample>::open(&node).context("opening arm/sensor")?;
    let mut cmd_rx = SampleRx::<TorqueCommand>::open(&node, args.common.wait_config())
        .context("opening arm/command")?;

    let mut log = match &args.common.log_dir {
        Some(dir) => Some(
            CsvLog::create(
                dir.join("plant.csv"),
                &PlantRow::header(n),
                PlantRow::format,
                8192,
            )
            .context("creating plant.csv")?,
        ),
        None => None,
    };
    let mut lat = [
        LatencyRecorder::new()?,
        LatencyRecorder::new()?,
        LatencyRecorder::new()?,
        LatencyRecorder::new()?,
    ];

    // Wait for the estimator (sensor subscriber) and the controller (command publisher; it
    // subscribes to estimates before it publishes, so nothing the estimator sends is lost).
    let t_connect = Instant::now();
    while sensor_tx.subscriber_count() == 0 || cmd_rx.publisher_count() == 0 {
        if stop_requested() {
            info!("stopped before the loop started");
            return Ok(());
        }
        if t_connect.elapsed().as_secs_f64() > args.connect_timeout_s {
            bail!(
                "estimator or controller did not connect within {} s (domain {:?})",
                args.connect_timeout_s,
                args.common.domain
            );
        }
        std::thread::sleep(Duration::from_millis(2));
    }

    let mut plant = Plant::new(&scenario);
    let cycles = args.cycles.unwrap_or_else(|| scenario.cycles());
    let period = Duration::from_secs_f64(scenario.dt());
    let period_ns = period.as_nanos() as u64;
    let limits = scenario.torque_limit();
    let pos_limits = scenario.position_limit();
    let timeout_periods = u64::from(scenario.safety.command_timeout_periods);
    let mode = args.common.mode;
    let wire_version = args.contract_version_for_test.unwrap_or(CONTRACT_VERSION);
    info!(
        ?mode,
        cycles,
        rate_hz = scenario.timing.rate_hz,
        n,
        "plant running"
    );

    let mut u_applied = [0.0; arm_types::MAX_LINKS];
    let mut applied_seq = u64::MAX;
    let mut last_good: Option<(u64, u64)> = None; // (cycle, time of arrival ns)
    let mut safe: Option<SafeStop> = None;
    let mut counts = PlantSummary {
        cycles: 0,
        deadline_misses: 0,
        late_commands: 0,
        lost_commands: 0,
        rejected_commands: 0,
        clamped_commands: 0,
        safe_stop: None,
        latency_ns: Default::default(),
        log_dropped: 0,
        stale_nodes_removed: cleanup.count(),
        plant_overruns: 0,
    };
    // The schedule is anchored when the first command has arrived (cycle 0 waits like
    // lockstep): cold caches and page faults of the first cycle are not deadline misses.
    let mut start = Instant::now();
    let mut overruns = 0u64;
    let mut interrupted = false;

    for k in 0..cycles {
        // Publish y_k with the torque applied over [t_{k-1}, t_k).
        let x = *plant.state();
        let mut f = [0.0; 2 * arm_types::MAX_LINKS];
        plant.disturbance(&mut f);
        let t_pub = monotonic_ns();
        let safe_now = safe.is_some();
        sensor_tx
            .send_with(|s| {
                s.header = SampleHeader::new(n as u32, k);
                s.header.contract_version = wire_version;
                s.header.set(SensorSample::FLAG_HAS_TRUE_STATE, true);
                s.header.set(SensorSample::FLAG_SAFE_STATE, safe_now);
                s.sim_time_s = plant.time();
                s.t_publish_ns = t_pub;
                s.link_pos_rad[..n].copy_from_slice(&x[..n]);
                s.motor_pos_rad[..n].copy_from_slice(&x[n..2 * n]);
                s.link_vel_rad_s[..n].copy_from_slice(&x[2 * n..3 * n]);
                s.motor_vel_rad_s[..n].copy_from_slice(&x[3 * n..4 * n]);
                s.applied_torque_nm[..n].copy_from_slice(&u_applied[..n]);
                s.applied_cmd_seq = applied_seq;
                s.f_link_nm[..n].copy_from_slice(&f[..n]);
                s.f_motor_nm[..n].copy_from_slice(&f[n..2 * n]);
            })
            .context("publishing a sensor sample")?;

        let mut row = PlantRow::zeroed(n);
        row.seq = k;
        row.t = plant.time();
        row.x[..4 * n].copy_from_slice(&x[..4 * n]);
        row.f[..2 * n].copy_from_slice(&f[..2 * n]);

        // Wait for the command answering sample k.
        let deadline = start + period * (k as u32 + 1);
        let stall_deadline = Instant::now() + Duration::from_secs_f64(args.stall_timeout_s);
        let mut answer: Option<(TorqueCommand, u64)> = None;
        loop {
            let now = Instant::now();
            let until = match mode {
                RunMode::Realtime if k > 0 => deadline,
                _ => stall_deadline,
            };
            if now >= until {
                break;
            }
            match cmd_rx.recv(until - now) {
                Ok(Some(c)) => {
                    let t_rx = monotonic_ns();
                    if let Err(e) = check_header(&c.header, n) {
                        bail!("refusing torque commands: {e}");
                    }
                    match c.header.seq.cmp(&k) {
                        std::cmp::Ordering::Equal => {
                            answer = Some((c, t_rx));
                            break;
                        }
                        std::cmp::Ordering::Less => counts.late_commands += 1,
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
                Err(e) => return Err(e).context("receiving torque commands"),
            }
        }
        if interrupted {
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
                // Validate before applying: never apply NaN/inf or over-limit torques.
                let finite = c.torque_nm[..n].iter().all(|v| v.is_finite());
                let over = c.torque_nm[..n]
                    .iter()
                    .zip(&limits)
                    .any(|(v, lim)| v.abs() > *lim);
                if !finite || (over && scenario.safety.over_limit == OverLimit::Reject) {
                    counts.rejected_commands += 1;
                    row.flags |= PlantRow::FLAG_REJECTED;
                    if counts.rejected_commands <= 5 {
                        warn!(seq = k, finite, "torque command rejected (non-finite or beyond limit); previous torque held");
                    }
                } else if safe.is_none() {
                    for i in 0..n {
                        u_applied[i] = c.torque_nm[i].clamp(-limits[i], limits[i]);
                    }
                    if over {
                        counts.clamped_commands += 1;
                        row.flags |= PlantRow::FLAG_REJECTED;
                    }
                    applied_seq = k;
                    last_good = Some((k, t_rx));
                }
            }
            None => {
                if mode == RunMode::Lockstep {
                    let detail = format!(
                        "no command for sample {k} within {} s in lockstep mode",
                        args.stall_timeout_s
                    );
                    enter_safe(&mut safe, "command_stall", k, last_good, period_ns, &detail);
                } else {
                    counts.deadline_misses += 1;
                    row.flags |= PlantRow::FLAG_DEADLINE_MISS;
                }
            }
        }
        // Stale command watchdog and position limits.
        if safe.is_none() {
            let last_cycle = last_good.map_or(0, |(c, _)| c);
            let age = if last_good.is_some() {
                k - last_cycle
            } else {
                k + 1
            };
            if age >= timeout_periods {
                let detail =
                    format!("no fresh torque command for {age} periods (limit {timeout_periods})");
                enter_safe(&mut safe, "stale_command", k, last_good, period_ns, &detail);
            }
            if let Some(i) = (0..n).find(|&i| x[i].abs() > pos_limits[i]) {
                let detail = format!(
                    "link {} at {:.4} rad beyond ±{} rad",
                    i + 1,
                    x[i],
                    pos_limits[i]
                );
                enter_safe(
                    &mut safe,
                    "position_limit",
                    k,
                    last_good,
                    period_ns,
                    &detail,
                );
            }
        }
        if safe.is_some() {
            row.flags |= PlantRow::FLAG_SAFE_STATE;
            applied_seq = u64::MAX;
            if scenario.safety.safe_action == SafeAction::ZeroTorque {
                u_applied = [0.0; arm_types::MAX_LINKS];
            }
        }

        plant.step(&u_applied[..n]);
        row.u[..n].copy_from_slice(&u_applied[..n]);
        row.cmd_seq = applied_seq;
        if let Some(l) = log.as_mut() {
            l.try_log(row);
        }
        counts.cycles = k + 1;

        if mode == RunMode::Realtime && k == 0 {
            start = Instant::now();
        }
        if mode == RunMode::Realtime {
            let deadline = start + period * (k as u32 + 1);
            // If the plant itself was descheduled (host stall) past the next tick, re-anchor
            // the schedule instead of firing a burst of catch-up ticks; counted as overruns.
            let now = Instant::now();
            if now > deadline + period {
                overruns += 1;
                start = now - period * (k as u32 + 1);
            }
            // Hold the tick: sleep most of the remaining period, then yield to the deadline.
            let now = Instant::now();
            if deadline > now + Duration::from_micros(200) {
                std::thread::sleep(deadline - now - Duration::from_micros(150));
            }
            while Instant::now() < deadline {
                std::thread::yield_now();
            }
        }
        if stop_requested() {
            interrupted = true;
            break;
        }
    }

    // Tell estimator and controller the run is over.
    let last = plant.cycle();
    let _ = sensor_tx.send_with(|s| {
        s.header = SampleHeader::new(n as u32, last);
        s.header.set(SensorSample::FLAG_STOPPING, true);
        s.t_publish_ns = monotonic_ns();
    });
    if interrupted {
        info!(cycles = counts.cycles, "interrupted; logs flushed");
    }
    counts.safe_stop = safe;
    counts.plant_overruns = overruns;
    let names = [
        "plant_to_estimator",
        "estimator_to_controller",
        "controller_to_plant",
        "loop",
    ];
    for (name, r) in names.iter().zip(&lat) {
        counts.latency_ns.insert((*name).to_owned(), r.summary());
    }
    if let Some(l) = log.take() {
        let stats = l.finish().context("flushing plant.csv")?;
        counts.log_dropped = stats.dropped;
    }
    counts.lost_commands = counts.cycles.saturating_sub(lat[3].count());
    if let Some(dir) = &args.common.log_dir {
        write_json(&dir.join("plant_summary.json"), &counts)?;
    }
    info!(
        cycles = counts.cycles,
        deadline_misses = counts.deadline_misses,
        contract = CONTRACT_VERSION,
        "plant done"
    );
    Ok(())
}

fn enter_safe(
    safe: &mut Option<SafeStop>,
    fault: &str,
    k: u64,
    last_good: Option<(u64, u64)>,
    period_ns: u64,
    detail: &str,
) {
    let now = monotonic_ns();
    let (last_cycle, t_last) = last_good.unwrap_or((0, now));
    // The safe torque takes effect with this tick's integration step.
    let time_to_safe_ns = now.saturating_sub(t_last);
    warn!(
        fault,
        cycle = k,
        last_good_cycle = last_cycle,
        time_to_safe_us = time_to_safe_ns / 1000,
        "{detail} → safe state"
    );
    let _ = period_ns;
    *safe = Some(SafeStop {
        fault: fault.to_owned(),
        cycle: k,
        last_good_cycle: last_cycle,
        time_to_safe_ns,
        detail: detail.to_owned(),
    });
}

fn write_json(path: &PathBuf, v: &impl Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(v)?;
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}
