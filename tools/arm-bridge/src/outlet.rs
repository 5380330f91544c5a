//! Where the bridge sends what it takes off the loop: zenoh publishers under
//! `arm/<domain>/…` and Foxglove live channels, the same JSON bytes on both (the objects of
//! `run.mcap`'s channels), plus the 3D frames and scene for Foxglove.
//!
//! Everything here runs on the bridge's own core, off the loop: serialising, zenoh's and the
//! WebSocket server's threads. zenoh publishers drop instead of blocking when the network
//! backs up (`CongestionControl::Drop`), so a slow or lost link costs samples on the link,
//! never time in the bridge's drain.

use std::sync::Arc;

use arm_record::events::SensorEvents;
use arm_record::messages::{schema_of, CommandMsg, EstimateMsg, EventMsg, MotionMsg, SensorMsg};
use arm_record::{COMMAND_TOPIC, ESTIMATE_TOPIC, EVENT_TOPIC, SENSOR_TOPIC};
use foxglove::messages::{FrameTransforms, SceneUpdate};
use foxglove::{Channel, ChannelBuilder, RawChannel, Schema};
use serde::Serialize;
use shared_types::motion::MotionEvent;
use shared_types::params::ParamChange;
use shared_types::remote::{key, Leaf};
use shared_types::{SensorSample, StateEstimate, TorqueCommand};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

use crate::decimate::Decimator;
use crate::scene::Arm;

/// The telemetry leaves with a publisher, in this order.
const PUBLISHED: [Leaf; 6] = [
    Leaf::Sensor,
    Leaf::Estimate,
    Leaf::Command,
    Leaf::Events,
    Leaf::Motion,
    Leaf::Summary,
];

/// What was forwarded, per leaf of [`PUBLISHED`], and the 3D frames.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Forwarded {
    /// Sensor samples.
    pub sensor: u64,
    /// Estimates.
    pub estimate: u64,
    /// Commands.
    pub command: u64,
    /// Loop events.
    pub events: u64,
    /// Goal events.
    pub motion: u64,
    /// Summaries.
    pub summary: u64,
    /// Frame-transform messages (Foxglove).
    pub transforms: u64,
    /// Samples taken off the loop but not forwarded (`--rate`).
    pub decimated: u64,
}

impl Forwarded {
    fn bump(&mut self, leaf: Leaf) {
        match leaf {
            Leaf::Sensor => self.sensor += 1,
            Leaf::Estimate => self.estimate += 1,
            Leaf::Command => self.command += 1,
            Leaf::Events => self.events += 1,
            Leaf::Motion => self.motion += 1,
            Leaf::Summary => self.summary += 1,
            Leaf::Params | Leaf::Bridge => {}
        }
    }
}

/// The zenoh side: a publisher per telemetry leaf and the bridge's liveliness token.
pub struct ZenohOut {
    pubs: Vec<zenoh::pubsub::Publisher<'static>>,
    _alive: zenoh::liveliness::LivelinessToken,
}

impl ZenohOut {
    /// Publishers of `domain` on `session`.
    pub fn declare(session: &zenoh::Session, domain: &str) -> zenoh::Result<Self> {
        let pubs = PUBLISHED
            .iter()
            .map(|l| {
                session
                    .declare_publisher(key(domain, *l))
                    .congestion_control(CongestionControl::Drop)
                    .wait()
            })
            .collect::<zenoh::Result<Vec<_>>>()?;
        let alive = session
            .liveliness()
            .declare_token(key(domain, Leaf::Bridge))
            .wait()?;
        Ok(Self {
            pubs,
            _alive: alive,
        })
    }
}

/// The Foxglove side: a channel per `run.mcap` channel, the frames and the scene.
pub struct LiveOut {
    channels: Vec<Option<Arc<RawChannel>>>,
    tf: Channel<FrameTransforms>,
    scene: Channel<SceneUpdate>,
}

/// Foxglove's topic of a leaf (`run.mcap`'s), `None` for what only zenoh carries.
fn topic(leaf: Leaf) -> Option<&'static str> {
    match leaf {
        Leaf::Sensor => Some(SENSOR_TOPIC),
        Leaf::Estimate => Some(ESTIMATE_TOPIC),
        Leaf::Command => Some(COMMAND_TOPIC),
        Leaf::Events => Some(EVENT_TOPIC),
        Leaf::Motion => Some("/arm/motion"),
        _ => None,
    }
}

/// Foxglove topic of the frames.
pub const TF_TOPIC: &str = "/tf";
/// Foxglove topic of the arm's geometry.
pub const SCENE_TOPIC: &str = "/arm/scene";

impl LiveOut {
    /// The channels, on the SDK's default context (which the WebSocket server serves).
    pub fn declare() -> Result<Self, foxglove::FoxgloveError> {
        let schema = |leaf: Leaf| -> (&'static str, Vec<u8>) {
            match leaf {
                Leaf::Sensor => ("arm.SensorSample", schema_of::<SensorMsg>()),
                Leaf::Estimate => ("arm.StateEstimate", schema_of::<EstimateMsg>()),
                Leaf::Command => ("arm.TorqueCommand", schema_of::<CommandMsg>()),
                Leaf::Events => ("arm.Event", schema_of::<EventMsg>()),
                _ => ("arm.MotionEvent", schema_of::<MotionMsg>()),
            }
        };
        let channels = PUBLISHED
            .iter()
            .map(|&l| {
                topic(l)
                    .map(|t| {
                        let (name, data) = schema(l);
                        ChannelBuilder::new(t)
                            .message_encoding("json")
                            .schema(Schema::new(name, "jsonschema", data))
                            .build_raw()
                    })
                    .transpose()
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            channels,
            tf: Channel::new(TF_TOPIC),
            scene: Channel::new(SCENE_TOPIC),
        })
    }
}

/// The bridge's outputs, fed sample by sample.
pub struct Outlet {
    zenoh: Option<ZenohOut>,
    live: Option<LiveOut>,
    keep: [Decimator; 3],
    frames: Decimator,
    arm: Arm,
    buf: Vec<u8>,
    sensor_events: SensorEvents,
    events: Vec<EventMsg>,
    scene_at_s: f64,
    final_sample: bool,
    /// What went out.
    pub forwarded: Forwarded,
}

impl Outlet {
    /// Outputs to `zenoh` and `live`, samples at most `rate_hz`, Foxglove's frames at most
    /// `frames_hz`, for an arm of geometry `arm`.
    pub fn new(
        zenoh: Option<ZenohOut>,
        live: Option<LiveOut>,
        rate_hz: Option<f64>,
        frames_hz: f64,
        arm: Arm,
    ) -> Self {
        Self {
            zenoh,
            live,
            keep: std::array::from_fn(|_| Decimator::new(rate_hz)),
            frames: Decimator::new(Some(frames_hz)),
            arm,
            buf: Vec::with_capacity(4096),
            sensor_events: SensorEvents::default(),
            events: Vec::new(),
            scene_at_s: f64::NEG_INFINITY,
            final_sample: false,
            forwarded: Forwarded::default(),
        }
    }

    /// Whether the driver's final sample went by.
    pub fn saw_final_sample(&self) -> bool {
        self.final_sample
    }

    fn send(&mut self, leaf: Leaf, msg: &impl Serialize) {
        self.buf.clear();
        if serde_json::to_writer(&mut self.buf, msg).is_err() {
            return;
        }
        let i = PUBLISHED.iter().position(|l| *l == leaf);
        if let (Some(z), Some(i)) = (&self.zenoh, i) {
            // A put only fails once the session is closed; the stats show what went out.
            if z.pubs[i].put(self.buf.as_slice()).wait().is_err() {
                return;
            }
        }
        if let (Some(l), Some(i)) = (&self.live, i) {
            if let Some(c) = &l.channels[i] {
                c.log(&self.buf);
            }
        }
        self.forwarded.bump(leaf);
    }

    fn flush_events(&mut self) {
        for e in std::mem::take(&mut self.events) {
            self.send(Leaf::Events, &e);
        }
    }

    /// A sensor sample: its events always, the sample and the frames if kept.
    pub fn sensor(&mut self, s: &SensorSample) {
        self.sensor_events.on_sample(s, &mut self.events);
        self.flush_events();
        if s.header.has(SensorSample::FLAG_STOPPING) {
            self.final_sample = true;
            return;
        }
        let t = s.sim_time_s;
        if !self.keep[0].keep(t) {
            self.forwarded.decimated += 1;
            return;
        }
        self.send(Leaf::Sensor, &SensorMsg::of(s));
        if let Some(l) = &self.live {
            if self.frames.keep(t) {
                let n = (s.header.n_links as usize).min(shared_types::MAX_LINKS);
                let tfs = self.arm.transforms(
                    &s.link_pos_rad[..n],
                    &s.motor_pos_rad[..n],
                    s.t_publish_ns,
                );
                l.tf.log(&tfs);
                self.forwarded.transforms += 1;
                // Again every second, for viewers who connect later.
                if t - self.scene_at_s >= 1.0 || t < self.scene_at_s {
                    l.scene.log(&self.arm.scene(s.t_publish_ns));
                    self.scene_at_s = t;
                }
            }
        }
    }

    /// A state estimate.
    pub fn estimate(&mut self, e: &StateEstimate) {
        if self.keep[1].keep(e.sim_time_s) {
            self.send(Leaf::Estimate, &EstimateMsg::of(e));
        } else {
            self.forwarded.decimated += 1;
        }
    }

    /// A torque command.
    pub fn command(&mut self, c: &TorqueCommand) {
        if self.keep[2].keep(c.sim_time_s) {
            self.send(Leaf::Command, &CommandMsg::of(c));
        } else {
            self.forwarded.decimated += 1;
        }
    }

    /// A live parameter change that took effect (never decimated).
    pub fn param_change(&mut self, c: &ParamChange) {
        self.send(Leaf::Events, &arm_record::events::param_change(c));
    }

    /// A goal event (never decimated).
    pub fn motion(&mut self, e: &MotionEvent) {
        self.send(Leaf::Motion, &MotionMsg::of(e));
    }

    /// A summary (zenoh only).
    pub fn summary(&mut self, s: &impl Serialize) {
        self.send(Leaf::Summary, s);
    }
}
