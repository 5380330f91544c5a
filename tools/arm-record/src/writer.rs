//! The MCAP file of one run: a JSON channel per sample service of the loop's topology
//! (`/arm/sensor`, `/arm/estimate`, `/arm/command` in the default loop, and one more per
//! extra stage, named after its service), `/arm/events`, zstd chunks, and the counts of what
//! was written.
//!
//! Every chunk reaches the file whole: it is compressed in memory and written with its real
//! length only when it is complete, then the output is flushed, before the next one starts
//! (the mcap writer's non-seeking mode). The writer's default would write a chunk's header
//! with a placeholder length first and patch it at the chunk's end, so a recorder killed
//! mid-chunk left a file no streaming reader gets past. Now a killed recorder loses at most
//! the chunk it was filling; the summary section is written at a clean finish only, and
//! streaming readers do not need it.
//!
//! Every message's log time is the plant time of its tick (`sim_time_s`, in ns), so the three
//! messages of a cycle line up on Foxglove's timeline, and a lockstep run's recording does not
//! depend on the machine's clock; the publish time is the sender's `CLOCK_MONOTONIC` stamp.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use arm_schema::topology::{Contract, Topology};
use mcap::records::MessageHeader;
use serde::{Deserialize, Serialize};
use shared_types::params::ParamChange;
use shared_types::{SensorSample, StateEstimate, TorqueCommand};

use crate::events::{self, Gaps, SensorEvents};
use crate::messages::{schema_of, CommandMsg, EstimateMsg, EventMsg, SensorMsg};

/// Topics of the recording.
pub const SENSOR_TOPIC: &str = "/arm/sensor";
/// State estimates.
pub const ESTIMATE_TOPIC: &str = "/arm/estimate";
/// Torque commands.
pub const COMMAND_TOPIC: &str = "/arm/command";
/// Events (see [`crate::events`]).
pub const EVENT_TOPIC: &str = "/arm/events";
/// Goal events (`arm/motion`).
pub const MOTION_TOPIC: &str = "/arm/motion";

/// One sample channel of a recording: a service of the loop and what it carries.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SampleChannel {
    /// The MCAP topic: `/` and the service name.
    pub topic: String,
    /// The contract type on the service.
    pub contract: Contract,
}

/// The sample channels of a loop: every role's output, the driver's first.
pub fn channels_of(t: &Topology) -> Vec<SampleChannel> {
    t.roles()
        .iter()
        .map(|r| SampleChannel {
            topic: format!("/{}", r.output.service),
            contract: r.output.contract,
        })
        .collect()
}

/// Per-channel counts of a recording.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ChannelCounts {
    /// The channel's topic.
    pub topic: String,
    /// Messages recorded on it.
    pub messages: u64,
    /// Samples absent between recorded ones.
    pub missing: u64,
}

/// A recording's failure.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The MCAP writer failed (I/O underneath).
    #[error("writing the MCAP file: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A message did not serialise.
    #[error("encoding a message: {0}")]
    Json(#[from] serde_json::Error),
}

/// What a recording holds, written next to it as `record.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RecordCounts {
    /// Sensor samples recorded (on every channel that carries them).
    pub sensor: u64,
    /// State estimates recorded.
    pub estimate: u64,
    /// Torque commands recorded.
    pub command: u64,
    /// Messages on `/arm/events`.
    pub events: u64,
    /// Samples absent between recorded ones, per contract (sensor, estimate, command).
    pub missing: [u64; 3],
    /// The same per sample channel, in the topology's order.
    #[serde(default)]
    pub channels: Vec<ChannelCounts>,
    /// Deadline misses seen in the sensor samples.
    pub deadline_misses: u64,
    /// Whether the driver's final sample was recorded.
    pub final_sample: bool,
    /// Live parameter changes recorded (`param_change` events).
    #[serde(default)]
    pub param_changes: u64,
    /// Goal events recorded (`/arm/motion`).
    #[serde(default)]
    pub motion_events: u64,
    /// The recorder's CPU from subscribing to the closed file [% of one core] (set by the
    /// process, 0 in the library).
    #[serde(default)]
    pub cpu_pct: f64,
}

/// Uncompressed bytes of messages after which the open chunk is closed and flushed to the
/// file: what a killed recorder can lose at most.
pub const CHUNK_BYTES: usize = 256 * 1024;

/// The MCAP writer with its channels and the event trackers.
pub struct Recorder<W: Write + Seek> {
    mcap: mcap::Writer<W>,
    /// Message bytes in the open chunk.
    chunk_fill: usize,
    /// The MCAP channel of each sample channel.
    channels: Vec<u16>,
    specs: Vec<SampleChannel>,
    event_channel: u16,
    motion_channel: u16,
    buf: Vec<u8>,
    events: Vec<EventMsg>,
    sensor_events: SensorEvents,
    gaps: Vec<Gaps>,
    messages: Vec<u64>,
    counts: RecordCounts,
    /// Plant time of the last sensor sample [s].
    last_time_s: f64,
}

impl<W: Write + Seek> Recorder<W> {
    /// A recording of the default loop into `w` (see [`with_channels`](Self::with_channels)).
    pub fn new(w: W) -> Result<Self, RecordError> {
        Self::with_channels(w, &channels_of(&Topology::default_loop()))
    }

    /// A recording of `channels` into `w`, zstd-compressed in the calling thread (no
    /// compression threads: the recorder stays on the core it was given). The first channel
    /// is the driver's: its samples also give the run's events.
    pub fn with_channels(w: W, channels: &[SampleChannel]) -> Result<Self, RecordError> {
        Self::with_prefix(w, channels, "")
    }

    /// Like [`with_channels`](Self::with_channels), every topic (the events' and the goal
    /// events' too) under `prefix` (e.g. `/arm1`: one arm of several, whose recordings can
    /// then be viewed side by side without their topics colliding). The sample channels'
    /// topics are taken as given: prefix them the same way.
    pub fn with_prefix(
        w: W,
        channels: &[SampleChannel],
        prefix: &str,
    ) -> Result<Self, RecordError> {
        let mut mcap = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_threads(0)
            // zstd's fastest level: the recorder must keep up with a lockstep loop.
            .compression_level(1)
            // Chunks are built in memory and written whole (see the module docs); the
            // recorder closes them itself at CHUNK_BYTES, so it can flush after each.
            .disable_seeking(true)
            .chunk_size(None)
            .profile("")
            .library(concat!("arm-record ", env!("CARGO_PKG_VERSION")))
            .create(w)?;
        let meta = BTreeMap::new();
        let mut channel = |topic: &str, name: &str, schema: Vec<u8>| {
            let id = mcap.add_schema(name, "jsonschema", &schema)?;
            mcap.add_channel(id, topic, "json", &meta)
        };
        let ids = channels
            .iter()
            .map(|c| match c.contract {
                Contract::SensorSample => {
                    channel(&c.topic, "arm.SensorSample", schema_of::<SensorMsg>())
                }
                Contract::StateEstimate => {
                    channel(&c.topic, "arm.StateEstimate", schema_of::<EstimateMsg>())
                }
                Contract::TorqueCommand => {
                    channel(&c.topic, "arm.TorqueCommand", schema_of::<CommandMsg>())
                }
            })
            .collect::<Result<Vec<_>, _>>()?;
        let event_channel = channel(
            &format!("{prefix}{EVENT_TOPIC}"),
            "arm.Event",
            schema_of::<EventMsg>(),
        )?;
        let motion_channel = channel(
            &format!("{prefix}{MOTION_TOPIC}"),
            "arm.MotionEvent",
            schema_of::<crate::messages::MotionMsg>(),
        )?;
        Ok(Self {
            mcap,
            chunk_fill: 0,
            channels: ids,
            specs: channels.to_vec(),
            event_channel,
            motion_channel,
            buf: Vec::with_capacity(4096),
            events: Vec::new(),
            sensor_events: SensorEvents::default(),
            gaps: channels.iter().map(|c| Gaps::new(&c.topic)).collect(),
            messages: vec![0; channels.len()],
            counts: RecordCounts::default(),
            last_time_s: 0.0,
        })
    }

    /// The sample channels, in the order given.
    pub fn sample_channels(&self) -> &[SampleChannel] {
        &self.specs
    }

    /// Records a sensor sample on sample channel `ch`. On the driver's channel (the first)
    /// it also gives the events it reveals, and the driver's final sample (no measurement,
    /// only `FLAG_STOPPING`) is an event only, at the last tick's time.
    pub fn sensor_on(&mut self, ch: usize, s: &SensorSample) -> Result<(), RecordError> {
        if ch == 0 {
            self.sensor_events.on_sample(s, &mut self.events);
            if s.header.has(SensorSample::FLAG_STOPPING) {
                return self.flush_events(self.last_time_s);
            }
        }
        let (seq, t) = (s.header.seq, s.sim_time_s);
        self.sample(ch, seq, t, s.t_publish_ns, &SensorMsg::of(s))?;
        if ch == 0 {
            self.last_time_s = t;
        }
        self.counts.sensor += 1;
        self.flush_events(t)
    }

    /// Records a state estimate on sample channel `ch`.
    pub fn estimate_on(&mut self, ch: usize, e: &StateEstimate) -> Result<(), RecordError> {
        let (seq, t) = (e.header.seq, e.sim_time_s);
        self.sample(ch, seq, t, e.t_publish_ns, &EstimateMsg::of(e))?;
        self.counts.estimate += 1;
        self.flush_events(t)
    }

    /// Records a torque command on sample channel `ch`.
    pub fn command_on(&mut self, ch: usize, c: &TorqueCommand) -> Result<(), RecordError> {
        let (seq, t) = (c.header.seq, c.sim_time_s);
        self.sample(ch, seq, t, c.t_publish_ns, &CommandMsg::of(c))?;
        self.counts.command += 1;
        self.flush_events(t)
    }

    fn sample<M: Serialize>(
        &mut self,
        ch: usize,
        seq: u64,
        t: f64,
        publish_ns: u64,
        msg: &M,
    ) -> Result<(), RecordError> {
        self.gaps[ch].on_seq(seq, &mut self.events);
        self.messages[ch] += 1;
        self.put(self.channels[ch], seq, t, publish_ns, msg)
    }

    /// Records a live parameter change as a `param_change` event at the cycle it took
    /// effect.
    pub fn param_change(&mut self, c: &ParamChange) -> Result<(), RecordError> {
        let e = events::param_change(c);
        self.put(self.event_channel, e.cycle, c.sim_time_s, 0, &e)?;
        self.counts.events += 1;
        self.counts.param_changes += 1;
        Ok(())
    }

    /// Records a goal event on `/arm/motion`, at its cycle's time (a refusal, which has no
    /// cycle of its own, at the last sensor sample's).
    pub fn motion_event(
        &mut self,
        e: &shared_types::motion::MotionEvent,
    ) -> Result<(), RecordError> {
        let m = crate::messages::MotionMsg::of(e);
        let t = if e.sim_time_s > 0.0 {
            e.sim_time_s
        } else {
            self.last_time_s
        };
        self.put(self.motion_channel, m.cycle, t, 0, &m)?;
        self.counts.motion_events += 1;
        Ok(())
    }

    /// The last cycle every sample channel has delivered (`None` until each has one): what
    /// the recorder publishes on `arm/record/progress`.
    pub fn recorded_through(&self) -> Option<u64> {
        self.gaps.iter().map(Gaps::last).min().flatten()
    }

    /// Whether the driver's final sample has been seen.
    pub fn saw_final_sample(&self) -> bool {
        self.counts.final_sample
    }

    /// What was recorded so far.
    pub fn counts(&self) -> RecordCounts {
        let mut c = self.counts.clone();
        let kinds = [
            Contract::SensorSample,
            Contract::StateEstimate,
            Contract::TorqueCommand,
        ];
        c.missing = kinds.map(|k| {
            self.specs
                .iter()
                .zip(&self.gaps)
                .filter(|(s, _)| s.contract == k)
                .map(|(_, g)| g.missing)
                .sum()
        });
        c.channels = self
            .specs
            .iter()
            .zip(&self.gaps)
            .zip(&self.messages)
            .map(|((s, g), &messages)| ChannelCounts {
                topic: s.topic.clone(),
                messages,
                missing: g.missing,
            })
            .collect();
        c
    }

    /// Writes the summary and index sections; the file is complete after this.
    pub fn finish(mut self) -> Result<RecordCounts, RecordError> {
        self.mcap.finish()?;
        Ok(self.counts())
    }

    fn flush_events(&mut self, sim_time_s: f64) -> Result<(), RecordError> {
        let events = std::mem::take(&mut self.events);
        for e in &events {
            match e.kind.as_str() {
                events::DEADLINE_MISS => self.counts.deadline_misses += 1,
                events::FINAL_SAMPLE => self.counts.final_sample = true,
                _ => {}
            }
            self.put(self.event_channel, e.cycle, sim_time_s, 0, e)?;
            self.counts.events += 1;
        }
        self.events = events;
        self.events.clear();
        Ok(())
    }

    fn put<M: Serialize>(
        &mut self,
        channel_id: u16,
        seq: u64,
        sim_time_s: f64,
        publish_ns: u64,
        msg: &M,
    ) -> Result<(), RecordError> {
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, msg)?;
        let log_time = (sim_time_s.max(0.0) * 1e9).round() as u64;
        let header = MessageHeader {
            channel_id,
            // MCAP's sequence is 32 bits; the tick wraps there (49 days at 1 kHz).
            sequence: seq as u32,
            log_time,
            publish_time: if publish_ns == 0 {
                log_time
            } else {
                publish_ns
            },
        };
        self.mcap.write_to_known_channel(&header, &self.buf)?;
        self.chunk_fill += self.buf.len();
        if self.chunk_fill >= CHUNK_BYTES {
            // The chunk goes to the file complete, with its length, and leaves the buffers.
            self.mcap.flush()?;
            self.chunk_fill = 0;
        }
        Ok(())
    }
}

/// The records of an MCAP file as a streaming reader walks them: from after the magic, by
/// each record's length, to the last record that is whole (a killed recorder's partial tail
/// is not walked). For checking what a recorder left on disk.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RecordWalk {
    /// Whole records walked.
    pub records: usize,
    /// Chunk records among them.
    pub chunks: usize,
    /// Lengths left at the writer's placeholder (`u64::MAX`): a record length, or a chunk's
    /// length of its compressed records. A file with one does not stream.
    pub placeholders: usize,
}

/// Walks `bytes` (an MCAP file) record by record; see [`RecordWalk`]. Scanning the raw bytes
/// for the placeholder instead would also find it inside compressed chunk data, where zstd
/// writes eight 0xFF bytes in a row now and then.
pub fn walk_records(bytes: &[u8]) -> RecordWalk {
    const MAGIC: usize = 8;
    const CHUNK: u8 = 0x06;
    let u64_at = |i: usize| {
        bytes
            .get(i..i + 8)
            .map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])))
    };
    let mut w = RecordWalk::default();
    let mut i = MAGIC;
    while let (Some(&op), Some(len)) = (bytes.get(i), u64_at(i + 1)) {
        let body = i + 9;
        if len == u64::MAX {
            w.placeholders += 1;
            break;
        }
        let Some(end) = usize::try_from(len).ok().and_then(|l| body.checked_add(l)) else {
            break;
        };
        if end > bytes.len() {
            break;
        }
        w.records += 1;
        if op == CHUNK {
            w.chunks += 1;
            // Start and end time, uncompressed size, CRC; then the compression's name
            // (u32 length and bytes); then the records' length.
            let name_at = body + 28;
            let name_len = bytes.get(name_at..name_at + 4).map_or(0, |b| {
                u32::from_le_bytes(b.try_into().unwrap_or([0; 4])) as usize
            });
            if u64_at(name_at + 4 + name_len) == Some(u64::MAX) {
                w.placeholders += 1;
            }
        }
        i = end;
    }
    w
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use shared_types::SampleHeader;
    use std::io::Cursor;

    /// A writer whose bytes the test can read while the recorder still owns it.
    #[derive(Clone, Default)]
    struct Shared(std::rc::Rc<std::cell::RefCell<Cursor<Vec<u8>>>>);

    impl Write for Shared {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.borrow_mut().write(b)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Seek for Shared {
        fn seek(&mut self, p: std::io::SeekFrom) -> std::io::Result<u64> {
            self.0.borrow_mut().seek(p)
        }
    }

    /// The bytes a killed recorder leaves: all that reached the writer so far, no summary.
    #[test]
    fn an_unfinished_recording_holds_complete_chunks_only() {
        let out = Shared::default();
        let mut rec = Recorder::new(out.clone()).unwrap();
        let len = || out.0.borrow().get_ref().len();
        let mut k = 0u64;
        // Past a few chunks of sensor samples, and into the next.
        while len() < 2 * CHUNK_BYTES / 10 || k < 5000 {
            let s = SensorSample {
                header: SampleHeader::new(2, k),
                sim_time_s: k as f64 * 1e-3,
                ..SensorSample::default()
            };
            rec.sensor_on(0, &s).unwrap();
            k += 1;
        }
        let bytes = out.0.borrow().get_ref().clone();
        drop(rec);
        let mut n = 0u64;
        let mut last = None;
        // A file without its end: the streaming reader must not look for the end magic.
        let opts = mcap::read::Options::IgnoreEndMagic.into();
        for m in mcap::MessageStream::new_with_options(&bytes, opts).unwrap() {
            match m {
                Ok(m) if m.channel.topic == SENSOR_TOPIC => {
                    last = Some(m.sequence);
                    n += 1;
                }
                Ok(_) => {}
                // The end of the data without a footer: the reader stops there.
                Err(mcap::McapError::UnexpectedEof) => break,
                Err(e) => panic!("after {n} messages: {e}"),
            }
        }
        assert!(n > 0 && n < k, "{n} of {k} samples");
        assert_eq!(
            last,
            Some(n as u32 - 1),
            "in order, none lost before the cut"
        );
        let walk = walk_records(&bytes);
        assert!(walk.chunks > 0, "{walk:?}");
        assert_eq!(walk.placeholders, 0, "no placeholder length in the file");
    }

    #[test]
    fn the_walk_finds_placeholder_lengths_and_not_0xff_runs_in_chunk_data() {
        let magic = b"\x89MCAP0\r\n".to_vec();
        let chunk = |records_len: u64, data: &[u8]| {
            let mut body = Vec::new();
            body.extend_from_slice(&[0u8; 28]); // times, uncompressed size, CRC
            body.extend_from_slice(&4u32.to_le_bytes());
            body.extend_from_slice(b"zstd");
            body.extend_from_slice(&records_len.to_le_bytes());
            body.extend_from_slice(data);
            let mut r = vec![0x06];
            r.extend_from_slice(&(body.len() as u64).to_le_bytes());
            r.extend_from_slice(&body);
            r
        };
        let ff = [0xFFu8; 12];
        // Eight 0xFF bytes inside the data, and a cut tail: no placeholder.
        let mut ok = magic.clone();
        ok.extend(chunk(ff.len() as u64, &ff));
        ok.extend(chunk(ff.len() as u64, &ff));
        ok.truncate(ok.len() - 5);
        let w = walk_records(&ok);
        assert_eq!((w.records, w.chunks, w.placeholders), (1, 1, 0), "{w:?}");
        // The chunk's records length left at the placeholder.
        let mut bad = magic.clone();
        bad.extend(chunk(u64::MAX, &ff));
        assert_eq!(walk_records(&bad).placeholders, 1);
        // The record's own length left at the placeholder.
        let mut bad = magic;
        bad.push(0x06);
        bad.extend_from_slice(&u64::MAX.to_le_bytes());
        bad.extend_from_slice(&ff);
        assert_eq!(walk_records(&bad).placeholders, 1);
    }

    #[test]
    fn a_recording_reads_back_with_its_channels_schemas_and_events() {
        let mut rec = Recorder::new(Cursor::new(Vec::new())).unwrap();
        for k in 0..4u64 {
            let mut s = SensorSample {
                header: SampleHeader::new(2, k),
                sim_time_s: k as f64 * 1e-3,
                applied_cmd_seq: k.wrapping_sub(1),
                ..SensorSample::default()
            };
            s.link_pos_rad[0] = k as f64 * 0.5;
            rec.sensor_on(0, &s).unwrap();
            if k != 2 {
                let e = StateEstimate {
                    header: SampleHeader::new(2, k),
                    sim_time_s: s.sim_time_s,
                    ..StateEstimate::default()
                };
                rec.estimate_on(1, &e).unwrap();
            }
        }
        // The driver's final sample: a bare header.
        let mut last = SensorSample {
            header: SampleHeader::new(2, 4),
            ..SensorSample::default()
        };
        last.header.set(SensorSample::FLAG_STOPPING, true);
        rec.sensor_on(0, &last).unwrap();
        let counts = rec.counts();
        assert_eq!((counts.sensor, counts.estimate, counts.command), (4, 3, 0));
        assert_eq!(counts.missing, [0, 1, 0]);
        assert!(counts.final_sample);
        let mut rec = rec;
        rec.mcap.finish().unwrap();
        let bytes = rec.mcap.into_inner().into_inner();
        let mut topics: BTreeMap<String, Vec<(u64, serde_json::Value)>> = BTreeMap::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            assert_eq!(m.channel.message_encoding, "json");
            let schema = m.channel.schema.as_ref().unwrap();
            assert_eq!(schema.encoding, "jsonschema");
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            topics
                .entry(m.channel.topic.clone())
                .or_default()
                .push((m.log_time, v));
        }
        let sensor = &topics[SENSOR_TOPIC];
        assert_eq!(
            sensor.len(),
            4,
            "the final sample is an event, not a measurement"
        );
        assert_eq!(sensor[3].0, 3_000_000, "log time = plant time in ns");
        assert_eq!(sensor[3].1["link_pos_rad"][0], 1.5);
        assert_eq!(topics[ESTIMATE_TOPIC].len(), 3);
        let kinds: Vec<_> = topics[EVENT_TOPIC]
            .iter()
            .map(|(_, v)| v["kind"].as_str().unwrap().to_owned())
            .collect();
        assert_eq!(kinds, ["missing_samples", "final_sample"]);
        assert_eq!(
            topics[EVENT_TOPIC][1].0, 3_000_000,
            "at the last tick's time"
        );
    }
}
