//! The bare iceoryx2 baselines: a three-process ring A → B → C → A with the loop's own
//! services and payloads (`SensorSample` 944 B, `StateEstimate` 1088 B, `TorqueCommand`
//! 336 B) and a two-process ping-pong A ⇄ pong (`SensorSample` out, `TorqueCommand` back).
//!
//! They use the same [`SampleTx`]/[`SampleRx`] endpoints and [`arm_ipc::Waiter`] wait
//! strategies as the services and the plant's tick schedule (the shared loops of
//! [`crate::relay`]), and only forward the stamps: what is left of the loop's latency is the
//! cost of computing, logging and checking in the real processes.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use arm_ipc::{create_node, monotonic_ns, RecvError, SampleRx, SampleTx, WaitConfig, WaitStrategy};
use iceoryx2::prelude::Node;
use shared_types::{Contract, Ipc, SampleHeader, SensorSample, StateEstimate, TorqueCommand};

use crate::relay::{
    run_forward, run_head, wait_connected, Answer, Forward, Got, Head, HeadArgs, Inbound, SeatArgs,
    RING_HOPS,
};
use crate::role::write_json;

/// Header flag of `StateEstimate`/`TorqueCommand` that carries the head's stop down the ring.
pub const RING_STOP: u32 = 1 << 30;

/// Links named in the headers (payload sizes do not depend on it).
const N_LINKS: u32 = 2;

/// The hops of the ping-pong (A → pong, pong → A).
const PINGPONG_HOPS: &[(&str, usize)] = &[("ping_to_pong", 0), ("pong_to_ping", 2)];

/// Which part of a ring or ping-pong this process plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Stage {
    /// The head (driver's seat): publishes `SensorSample` k on its tick, waits for
    /// `TorqueCommand` k, records the round trip and the hops.
    A,
    /// `SensorSample` → `StateEstimate` (estimator's seat).
    B,
    /// `StateEstimate` → `TorqueCommand` (controller's seat).
    C,
    /// Ping-pong partner: `SensorSample` → `TorqueCommand`.
    Pong,
}

impl Stage {
    /// The name `--role` takes (`a`, `b`, `c`, `pong`).
    pub fn name(self) -> &'static str {
        match self {
            Stage::A => "a",
            Stage::B => "b",
            Stage::C => "c",
            Stage::Pong => "pong",
        }
    }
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
    #[command(flatten)]
    pub seat: SeatArgs,
    /// Wait strategy of the receiving side.
    #[arg(long, value_enum, default_value_t = WaitStrategy::Event)]
    pub wait: WaitStrategy,
    /// Spin window of `--wait spin-block` [µs].
    #[arg(long, default_value_t = 20)]
    pub spin_us: u64,
    #[command(flatten)]
    pub head: HeadArgs,
    /// Head: the partner is a ping-pong `pong` (names the hops accordingly).
    #[arg(long)]
    pub pingpong: bool,
    /// Head: ring B's doorbell when the spin to each tick starts, as the launcher's plant
    /// does on one core (the driver's `--wake-ahead`).
    #[arg(long)]
    pub wake_ahead: bool,
    /// Where to write this process's `RoleResult` (JSON).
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
    args.seat.take()?;
    let name = format!("bench-{}", args.role.name());
    let (node, _) = create_node(&args.domain, &name).context("creating the iceoryx2 node")?;
    let result = match args.role {
        Stage::A => {
            let hops = if args.pingpong {
                PINGPONG_HOPS
            } else {
                RING_HOPS
            };
            run_head(&mut RingHead::open(args, &node)?, &args.head, hops)?
        }
        Stage::B => {
            let mut b = RingStage::open(args, &node, sensor_stops, estimate_of)?;
            run_forward(&mut b, "b")?
        }
        Stage::C => {
            let mut c = RingStage::open(
                args,
                &node,
                |e: &StateEstimate| e.header.has(RING_STOP),
                command_of,
            )?;
            run_forward(&mut c, "c")?
        }
        Stage::Pong => {
            let mut pong = RingStage::open(args, &node, sensor_stops, pong_of)?;
            run_forward(&mut pong, "pong")?
        }
    };
    write_json(&args.result, &result)
}

/// Whether a sensor sample is the head's last.
fn sensor_stops(s: &SensorSample) -> bool {
    s.header.has(SensorSample::FLAG_STOPPING)
}

/// B: the estimate answering sensor sample `s` (its stamps and positions copied along).
fn estimate_of(s: &SensorSample, t_rx: u64, o: &mut StateEstimate) {
    o.header = SampleHeader::new(N_LINKS, s.header.seq);
    o.sim_time_s = s.sim_time_s;
    o.t_sensor_publish_ns = s.t_publish_ns;
    o.t_receive_ns = t_rx;
    o.link_pos_rad = s.link_pos_rad;
    o.motor_pos_rad = s.motor_pos_rad;
    o.t_publish_ns = monotonic_ns();
}

/// C: the command answering estimate `e` (the stamps so far copied along).
fn command_of(e: &StateEstimate, t_rx: u64, o: &mut TorqueCommand) {
    o.header = SampleHeader::new(N_LINKS, e.header.seq);
    o.sim_time_s = e.sim_time_s;
    o.t_sensor_publish_ns = e.t_sensor_publish_ns;
    o.t_est_receive_ns = e.t_receive_ns;
    o.t_est_publish_ns = e.t_publish_ns;
    o.t_receive_ns = t_rx;
    o.t_publish_ns = monotonic_ns();
}

/// The pong: the command answering sensor sample `s`; it is both seats, so its receive
/// stands for both stages' receive and the estimator's publish.
fn pong_of(s: &SensorSample, t_rx: u64, o: &mut TorqueCommand) {
    o.header = SampleHeader::new(N_LINKS, s.header.seq);
    o.sim_time_s = s.sim_time_s;
    o.t_sensor_publish_ns = s.t_publish_ns;
    o.t_est_receive_ns = t_rx;
    o.t_est_publish_ns = t_rx;
    o.t_receive_ns = t_rx;
    o.t_publish_ns = monotonic_ns();
}

/// The head's ports: the plant's publish / wait-for-answer, forwarding only.
struct RingHead {
    tx: SampleTx<SensorSample>,
    rx: SampleRx<TorqueCommand>,
    wake_ahead: bool,
}

impl RingHead {
    /// Opens the ports and waits for the partners.
    fn open(args: &StageArgs, node: &Node<Ipc>) -> Result<Self> {
        let tx = SampleTx::<SensorSample>::open(node).context("opening arm/sensor")?;
        let rx = SampleRx::<TorqueCommand>::open(node, args.wait_config())
            .context("opening arm/command")?;
        wait_connected(|| tx.subscriber_count() > 0 && rx.publisher_count() > 0)?;
        Ok(Self {
            tx,
            rx,
            wake_ahead: args.wake_ahead,
        })
    }
}

impl Head for RingHead {
    fn wake_ahead(&mut self) {
        if self.wake_ahead {
            self.tx.wake_ahead();
        }
    }

    fn publish(&mut self, k: u64) -> Result<()> {
        let t_pub = monotonic_ns();
        self.tx
            .send_with(|s| {
                s.header = SampleHeader::new(N_LINKS, k);
                s.t_publish_ns = t_pub;
            })
            .context("publishing a sensor sample")
    }

    fn answer(&mut self, until: Instant) -> Result<Got<Answer>> {
        match self
            .rx
            .recv(until.saturating_duration_since(Instant::now()))
        {
            Ok(Some(c)) => {
                let t_rx = monotonic_ns();
                // As the driver does after its answer (`SampleTx::prepare`).
                self.tx.prepare();
                Ok(Got::Msg(Answer {
                    seq: c.header.seq,
                    lat: [
                        c.t_est_receive_ns.saturating_sub(c.t_sensor_publish_ns),
                        c.t_receive_ns.saturating_sub(c.t_est_publish_ns),
                        t_rx.saturating_sub(c.t_publish_ns),
                        t_rx.saturating_sub(c.t_sensor_publish_ns),
                    ],
                    intact: true,
                }))
            }
            Ok(None) => Ok(Got::Timeout),
            Err(RecvError::Stop) => Ok(Got::End("signal")),
            Err(e) => Err(e).context("receiving torque commands"),
        }
    }

    fn stop(&mut self, done: u64) {
        let _ = self.tx.send_with(|s| {
            s.header = SampleHeader::new(N_LINKS, done);
            s.header.set(SensorSample::FLAG_STOPPING, true);
            s.t_publish_ns = monotonic_ns();
        });
    }
}

/// A forwarding stage's ports: every `I` received is answered by one `O` filled by `fill`;
/// a stop (`is_stop`) is passed on with [`RING_STOP`].
struct RingStage<I: Contract, O: Contract, S, F> {
    rx: SampleRx<I>,
    tx: SampleTx<O>,
    /// The sample received last.
    input: Option<I>,
    is_stop: S,
    fill: F,
}

impl<I, O, S, F> RingStage<I, O, S, F>
where
    I: Contract,
    O: Contract,
    S: Fn(&I) -> bool,
    F: FnMut(&I, u64, &mut O),
{
    fn open(args: &StageArgs, node: &Node<Ipc>, is_stop: S, fill: F) -> Result<Self> {
        // Subscribe before publishing, as the controller does, so nothing upstream is lost.
        let rx = SampleRx::<I>::open(node, args.wait_config()).context("opening input")?;
        let tx = SampleTx::<O>::open(node).context("opening output")?;
        Ok(Self {
            rx,
            tx,
            input: None,
            is_stop,
            fill,
        })
    }
}

impl<I, O, S, F> Forward for RingStage<I, O, S, F>
where
    I: Contract,
    O: Contract,
    S: Fn(&I) -> bool,
    F: FnMut(&I, u64, &mut O),
{
    fn recv(&mut self, timeout: Duration) -> Result<Got<Inbound>> {
        match self.rx.recv(timeout) {
            Ok(Some(s)) => {
                let t_rx = monotonic_ns();
                let stop = (self.is_stop)(&s);
                self.input = Some(s);
                Ok(Got::Msg(if stop {
                    Inbound::Stop
                } else {
                    Inbound::Data(t_rx)
                }))
            }
            Ok(None) => Ok(Got::Timeout),
            Err(RecvError::Stop) => Ok(Got::End("signal")),
            Err(e) => Err(e).context("receiving"),
        }
    }

    fn pass_on(&mut self) -> Result<()> {
        if let Some(s) = &self.input {
            let h = *s.header();
            // Best effort: the next stage also ends when its upstream falls silent.
            let _ = self.tx.send_with(|o| {
                *o.header_mut() = h;
                o.header_mut().set(RING_STOP, true);
            });
        }
        Ok(())
    }

    fn forward(&mut self, t_rx: u64) -> Result<()> {
        let Some(s) = &self.input else {
            return Ok(());
        };
        let fill = &mut self.fill;
        let sent = self
            .tx
            .send_with(|o| fill(s, t_rx, o))
            .context("forwarding a sample");
        // As the loop's stages do after their send (`SampleTx::prepare`).
        self.tx.prepare();
        sent
    }
}
