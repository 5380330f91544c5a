//! The bare iceoryx2 baselines: a three-process ring A → B → C → A with the loop's own
//! services and payloads (`SensorSample` 944 B, `StateEstimate` 1088 B, `TorqueCommand`
//! 336 B) and a two-process ping-pong A ⇄ pong (`SensorSample` out, `TorqueCommand` back).
//!
//! They use the same [`SampleTx`]/[`SampleRx`] endpoints and [`arm_service::Waiter`] wait
//! strategies as the services and the plant's tick schedule ([`Pacer`]), and only forward
//! the stamps: what is left of the loop's latency is the cost of computing, logging and
//! checking in the real processes.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use arm_service::{
    create_node, monotonic_ns, LatencyRecorder, RecvError, SampleRx, SampleTx, WaitConfig,
    WaitStrategy,
};
use shared_types::{Contract, SampleHeader, SensorSample, StateEstimate, TorqueCommand};

use crate::meter::Meter;
use crate::pace::Pacer;
use crate::role::{pin, write_json, RoleResult};

/// Header flag of `StateEstimate`/`TorqueCommand` that carries the head's stop down the ring.
pub const RING_STOP: u32 = 1 << 30;

/// Links named in the headers (payload sizes do not depend on it).
const N_LINKS: u32 = 2;

/// How long the head waits for one answer before calling it a stall (cycle 0, unpaced).
const STALL: Duration = Duration::from_secs(5);

/// Which part of a ring or ping-pong this process plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Stage {
    /// The head (plant's seat): publishes `SensorSample` k on its tick, waits for
    /// `TorqueCommand` k, records the round trip and the hops.
    A,
    /// `SensorSample` → `StateEstimate` (estimator's seat).
    B,
    /// `StateEstimate` → `TorqueCommand` (controller's seat).
    C,
    /// Ping-pong partner: `SensorSample` → `TorqueCommand`.
    Pong,
}

/// Arguments of `arm-bench ring-stage`.
#[derive(Debug, Clone, clap::Args)]
pub struct StageArgs {
    /// Role of this process.
    #[arg(long, value_enum)]
    pub role: Stage,
    /// iceoryx2 domain of this ring (all stages alike).
    #[arg(long)]
    pub domain: String,
    /// Pin to this core.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority of the loop (0 = ordinary scheduling), as the services take it.
    #[arg(long, default_value_t = 0)]
    pub rt_priority: u8,
    /// Wait strategy of the receiving side.
    #[arg(long, value_enum, default_value_t = WaitStrategy::Event)]
    pub wait: WaitStrategy,
    /// Spin window of `--wait spin-block` [µs].
    #[arg(long, default_value_t = 20)]
    pub spin_us: u64,
    /// Head: tick rate [Hz]; 0 = back to back (next sample as soon as the answer is in).
    #[arg(long, default_value_t = 1000.0)]
    pub rate_hz: f64,
    /// Head: cycles to run.
    #[arg(long, default_value_t = 1000)]
    pub cycles: u64,
    /// Head: stop after this many seconds even if not all cycles ran (0 = no limit).
    #[arg(long, default_value_t = 0.0)]
    pub max_s: f64,
    /// Head: the partner is a ping-pong `pong` (names the hops accordingly).
    #[arg(long)]
    pub pingpong: bool,
    /// Where to write this process's [`RoleResult`] (JSON).
    #[arg(long)]
    pub result: PathBuf,
}

impl StageArgs {
    fn wait_config(&self) -> WaitConfig {
        WaitConfig {
            strategy: self.wait,
            spin: Duration::from_micros(self.spin_us),
        }
    }
}

/// Runs one stage and writes its result.
pub fn run_stage(args: &StageArgs) -> Result<()> {
    pin(args.cpu)?;
    arm_service::set_realtime_priority(Some(args.rt_priority));
    let name = match args.role {
        Stage::A => "bench-a",
        Stage::B => "bench-b",
        Stage::C => "bench-c",
        Stage::Pong => "bench-pong",
    };
    let (node, _) = create_node(&args.domain, name).context("creating the iceoryx2 node")?;
    let result = match args.role {
        Stage::A => head(args, &node)?,
        Stage::B => forward::<SensorSample, StateEstimate>(
            args,
            &node,
            "b",
            |s| s.header.has(SensorSample::FLAG_STOPPING),
            |s, t_rx, o| {
                o.header = SampleHeader::new(N_LINKS, s.header.seq);
                o.sim_time_s = s.sim_time_s;
                o.t_sensor_publish_ns = s.t_publish_ns;
                o.t_receive_ns = t_rx;
                o.link_pos_rad = s.link_pos_rad;
                o.motor_pos_rad = s.motor_pos_rad;
                o.t_publish_ns = monotonic_ns();
            },
        )?,
        Stage::C => forward::<StateEstimate, TorqueCommand>(
            args,
            &node,
            "c",
            |e| e.header.has(RING_STOP),
            |e, t_rx, o| {
                o.header = SampleHeader::new(N_LINKS, e.header.seq);
                o.sim_time_s = e.sim_time_s;
                o.t_sensor_publish_ns = e.t_sensor_publish_ns;
                o.t_est_receive_ns = e.t_receive_ns;
                o.t_est_publish_ns = e.t_publish_ns;
                o.t_receive_ns = t_rx;
                o.t_publish_ns = monotonic_ns();
            },
        )?,
        Stage::Pong => forward::<SensorSample, TorqueCommand>(
            args,
            &node,
            "pong",
            |s| s.header.has(SensorSample::FLAG_STOPPING),
            |s, t_rx, o| {
                o.header = SampleHeader::new(N_LINKS, s.header.seq);
                o.sim_time_s = s.sim_time_s;
                o.t_sensor_publish_ns = s.t_publish_ns;
                o.t_est_receive_ns = t_rx;
                o.t_est_publish_ns = t_rx;
                o.t_receive_ns = t_rx;
                o.t_publish_ns = monotonic_ns();
            },
        )?,
    };
    write_json(&args.result, &result)
}

/// The head: the plant's publish / wait-for-answer / hold-the-tick cycle, forwarding only.
fn head(args: &StageArgs, node: &iceoryx2::prelude::Node<shared_types::Ipc>) -> Result<RoleResult> {
    let mut tx = SampleTx::<SensorSample>::open(node).context("opening arm/sensor")?;
    let mut rx =
        SampleRx::<TorqueCommand>::open(node, args.wait_config()).context("opening arm/command")?;
    let t_connect = Instant::now();
    while tx.subscriber_count() == 0 || rx.publisher_count() == 0 {
        if t_connect.elapsed() > Duration::from_secs(30) {
            bail!("ring/ping-pong partners did not connect within 30 s");
        }
        if arm_service::stop_requested() {
            bail!("stopped before the ring started");
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let pingpong = args.pingpong;
    let mut lat: Vec<LatencyRecorder> = (0..4)
        .map(|_| LatencyRecorder::new())
        .collect::<Result<_, _>>()?;
    let mut pacer = Pacer::new(args.rate_hz);
    let (mut misses, mut late, mut done, mut after) = (0u64, 0u64, 0u64, 0u64);
    let mut stop_reason = "all cycles ran".to_owned();
    let meter = Meter::start();
    let t0 = Instant::now();
    'cycles: for k in 0..args.cycles {
        if args.max_s > 0.0 && t0.elapsed().as_secs_f64() > args.max_s {
            stop_reason = format!("time limit {} s", args.max_s);
            break;
        }
        let t_pub = monotonic_ns();
        tx.send_with(|s| {
            s.header = SampleHeader::new(N_LINKS, k);
            s.t_publish_ns = t_pub;
        })
        .context("publishing a sensor sample")?;
        let until = pacer.deadline(k).unwrap_or_else(|| Instant::now() + STALL);
        let mut answered = false;
        loop {
            let now = Instant::now();
            if now >= until {
                break;
            }
            match rx.recv(until - now) {
                Ok(Some(c)) => {
                    let t_rx = monotonic_ns();
                    match c.header.seq.cmp(&k) {
                        std::cmp::Ordering::Equal => {
                            let l = [
                                c.t_est_receive_ns.saturating_sub(c.t_sensor_publish_ns),
                                c.t_receive_ns.saturating_sub(c.t_est_publish_ns),
                                t_rx.saturating_sub(c.t_publish_ns),
                                t_rx.saturating_sub(c.t_sensor_publish_ns),
                            ];
                            for (r, v) in lat.iter_mut().zip(l) {
                                r.record(v);
                            }
                            answered = true;
                            if pacer.deadline(k).is_some_and(|d| Instant::now() > d) {
                                after += 1;
                            }
                            break;
                        }
                        std::cmp::Ordering::Less => late += 1,
                        std::cmp::Ordering::Greater => {}
                    }
                }
                Ok(None) => {}
                Err(RecvError::Stop) => {
                    stop_reason = "signal".into();
                    break 'cycles;
                }
                Err(e) => return Err(e).context("receiving torque commands"),
            }
        }
        if !answered {
            if pacer.deadline(k).is_some() {
                misses += 1;
            } else {
                stop_reason = format!("no answer to sample {k} within {STALL:?}");
                break;
            }
        }
        done = k + 1;
        pacer.end_cycle(k);
    }
    let cost = meter.finish(done);
    let _ = tx.send_with(|s| {
        s.header = SampleHeader::new(N_LINKS, done);
        s.header.set(SensorSample::FLAG_STOPPING, true);
        s.t_publish_ns = monotonic_ns();
    });
    let mut hops = BTreeMap::new();
    if pingpong {
        hops.insert("ping_to_pong".to_owned(), lat[0].summary().into());
        hops.insert("pong_to_ping".to_owned(), lat[2].summary().into());
    } else {
        hops.insert("plant_to_estimator".to_owned(), lat[0].summary().into());
        hops.insert(
            "estimator_to_controller".to_owned(),
            lat[1].summary().into(),
        );
        hops.insert("controller_to_plant".to_owned(), lat[2].summary().into());
    }
    Ok(RoleResult {
        role: "a".into(),
        cycles: done,
        loop_ns: Some(lat[3].summary().into()),
        hops,
        deadline_misses: misses,
        overruns: pacer.overruns,
        late,
        after_deadline: after,
        corrupt: 0,
        cost,
        stop_reason,
    })
}

/// A forwarding stage: every `I` received is answered by one `O` filled by `fill`; a stop
/// (`is_stop`) is passed on with [`RING_STOP`] and ends the stage.
fn forward<I: Contract, O: Contract>(
    args: &StageArgs,
    node: &iceoryx2::prelude::Node<shared_types::Ipc>,
    role: &str,
    is_stop: impl Fn(&I) -> bool,
    mut fill: impl FnMut(&I, u64, &mut O),
) -> Result<RoleResult> {
    // Subscribe before publishing, as the controller does, so nothing upstream is lost.
    let mut rx = SampleRx::<I>::open(node, args.wait_config()).context("opening input")?;
    let mut tx = SampleTx::<O>::open(node).context("opening output")?;
    let t_start = Instant::now();
    let mut meter: Option<Meter> = None;
    let mut last = Instant::now();
    let mut cycles = 0u64;
    let stop_reason;
    loop {
        match rx.recv(Duration::from_millis(100)) {
            Ok(Some(s)) => {
                let t_rx = monotonic_ns();
                last = Instant::now();
                if meter.is_none() {
                    meter = Some(Meter::start());
                }
                if is_stop(&s) {
                    let _ = tx.send_with(|o| {
                        *o.header_mut() = *s.header();
                        o.header_mut().set(RING_STOP, true);
                    });
                    stop_reason = "head finished".to_owned();
                    break;
                }
                tx.send_with(|o| fill(&s, t_rx, o))
                    .context("forwarding a sample")?;
                cycles += 1;
            }
            Ok(None) => {
                if meter.is_some() && last.elapsed() > Duration::from_secs(3) {
                    stop_reason = "upstream silent for 3 s".to_owned();
                    break;
                }
                if meter.is_none() && t_start.elapsed() > Duration::from_secs(60) {
                    bail!("no sample within 60 s");
                }
            }
            Err(RecvError::Stop) => {
                stop_reason = "signal".to_owned();
                break;
            }
            Err(e) => return Err(e).context("receiving"),
        }
    }
    let cost = meter.unwrap_or_else(Meter::start).finish(cycles);
    Ok(RoleResult {
        role: role.to_owned(),
        cycles,
        cost,
        stop_reason,
        ..RoleResult::default()
    })
}
