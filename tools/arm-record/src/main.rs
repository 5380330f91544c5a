//! `arm-record`: an iceoryx2 onlooker of the loop. Subscribes to every role's output service
//! of the loop's topology (`arm/sensor`, `arm/estimate` and `arm/command` in the default
//! loop) with queues of its own ([`RECORDER_BUFFER_SIZE`]: a second of samples at 1 kHz), and
//! to `arm/params/changes` (the live parameter changes as they took effect), drains them
//! (every few dozen milliseconds at 1 kHz, without pause in lockstep: [`arm_record::pace`])
//! and writes `run.mcap` (see [`arm_record`]).
//!
//! After each drain it publishes through which cycle it has every channel's samples
//! (`arm/record/progress`, [`shared_types::record`]): a lockstep driver, which has no
//! deadline, waits for it rather than outrun the recorder's queues.
//!
//! It never slows a real-time loop: no publisher waits for a subscriber (safe overflow), the
//! recorder neither rings nor waits on the loop's doorbells (a second waiter would make every ring
//! wake a process on the other core), it runs at ordinary priority on the core the launcher
//! gives it, and JSON, zstd and the file are its own thread's work.

use std::fs::{self, File};
use std::io::BufWriter;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use arm_ipc::{
    create_node, init_tracing, onlooker_event_subscribers, onlooker_subscriber_at, parse_domain,
    pin_to_cpu, raise_ordinary_priority, stop_requested, LoopMeter,
};
use arm_record::pace::{fullest, DrainPace};
use arm_record::{channels_of, Recorder, COUNTS_FILE};
use arm_schema::{Contract as Kind, Topology};
use clap::Parser;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use shared_types::motion::MotionEvent;
use shared_types::params::ParamChange;
use shared_types::record::{open_record_progress_service, RecordProgress};
use shared_types::{
    Contract, Ipc, SampleHeader, SensorSample, StateEstimate, TorqueCommand, RECORDER_BUFFER_SIZE,
};
use tracing::{error, info, warn};

/// Records the loop's samples and events into an MCAP file.
#[derive(Debug, Parser)]
#[command(name = "arm-record", version)]
struct Args {
    /// iceoryx2 domain of the run to record.
    #[arg(long, value_name = "NAME", default_value = "arm", value_parser = parse_domain)]
    domain: String,
    /// The loop's topology (as given to `arm-launch --topology`): its services are recorded.
    /// Default: the default loop.
    #[arg(long, value_name = "FILE")]
    topology: Option<PathBuf>,
    /// The MCAP file to write (`record.json` with the counts goes next to it).
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Created once the subscribers exist: samples published after that are all recorded.
    #[arg(long, value_name = "FILE")]
    ready_file: Option<PathBuf>,
    /// Core to run on (keep it off the loop's core).
    #[arg(long)]
    cpu: Option<usize>,
    /// Put every topic under this prefix (`/arm1/arm/sensor`, ...): one arm of a launch of
    /// several (`arm-launch --arms`).
    #[arg(long, value_name = "PREFIX", default_value = "", value_parser = parse_prefix)]
    topic_prefix: String,
    /// Shortest sleep between two drains of the queues [ms]. The recorder sleeps longer, up
    /// to `--poll-max-ms`, while its queues fill slowly, and not at all while they fill.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..=500))]
    poll_ms: u64,
    /// Longest sleep between two drains [ms] (at least `--poll-ms`).
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u64).range(1..=500))]
    poll_max_ms: u64,
    /// After the driver's final sample, stop once nothing arrived for this long [ms].
    #[arg(long, default_value_t = 300)]
    linger_ms: u64,
}

/// A topic prefix: empty, or `/` and a name of letters, digits, `-`, `_` (no trailing `/`).
fn parse_prefix(s: &str) -> Result<String, String> {
    let name = s.strip_prefix('/').unwrap_or(s);
    if s.is_empty() {
        return Ok(String::new());
    }
    if name.is_empty()
        || !name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(format!(
            "`{s}`: a topic prefix is `/` and letters, digits, `-` or `_`"
        ));
    }
    Ok(format!("/{name}"))
}

fn main() -> ExitCode {
    init_tracing();
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            error!("{e:#}");
            ExitCode::FAILURE
        }
    }
}

/// One recorded service's subscriber.
enum Sub {
    Sensor(Subscriber<Ipc, SensorSample, ()>),
    Estimate(Subscriber<Ipc, StateEstimate, ()>),
    Command(Subscriber<Ipc, TorqueCommand, ()>),
}

fn subscriber<T: Contract>(
    node: &iceoryx2::node::Node<Ipc>,
    service: &'static str,
) -> Result<Subscriber<Ipc, T, ()>> {
    onlooker_subscriber_at::<T>(node, service).with_context(|| format!("subscribing to {service}"))
}

impl Sub {
    fn open(node: &iceoryx2::node::Node<Ipc>, service: &str, kind: Kind) -> Result<Self> {
        // Leaked once per service at start-up: the endpoint errors name services as
        // `&'static str`, and the names live as long as the process.
        let service: &'static str = Box::leak(service.to_owned().into_boxed_str());
        Ok(match kind {
            Kind::SensorSample => Self::Sensor(subscriber(node, service)?),
            Kind::StateEstimate => Self::Estimate(subscriber(node, service)?),
            Kind::TorqueCommand => Self::Command(subscriber(node, service)?),
        })
    }

    /// Records every queued sample of sample channel `ch`; how many there were.
    fn drain<W: std::io::Write + std::io::Seek>(
        &self,
        ch: usize,
        rec: &mut Recorder<W>,
    ) -> Result<u64> {
        match self {
            Self::Sensor(s) => drain(s, |x| rec.sensor_on(ch, x)),
            Self::Estimate(s) => drain(s, |x| rec.estimate_on(ch, x)),
            Self::Command(s) => drain(s, |x| rec.command_on(ch, x)),
        }
    }
}

/// Receives every queued sample of `sub` into `put`; how many there were.
fn drain<T: Contract>(
    sub: &Subscriber<Ipc, T, ()>,
    mut put: impl FnMut(&T) -> Result<(), arm_record::RecordError>,
) -> Result<u64> {
    let mut n = 0;
    while let Some(sample) = sub
        .receive()
        .map_err(|e| anyhow::anyhow!("receiving a sample: {e:?}"))?
    {
        put(&sample)?;
        n += 1;
    }
    Ok(n)
}

/// The recorder's iceoryx2 ports.
struct Ports {
    subs: Vec<Sub>,
    changes: Subscriber<Ipc, ParamChange, ()>,
    motion: Subscriber<Ipc, MotionEvent, ()>,
    progress: Publisher<Ipc, RecordProgress, ()>,
    /// The progress last published.
    published: Option<u64>,
    progress_failures: u64,
}

impl Ports {
    /// Subscribes to every role's output of `topology` and to the event services, and
    /// publishes the progress.
    fn open(node: &iceoryx2::node::Node<Ipc>, topology: &Topology) -> Result<Self> {
        let subs = topology
            .roles()
            .iter()
            .map(|r| Sub::open(node, &r.output.service, r.output.contract))
            .collect::<Result<Vec<_>>>()?;
        let (changes, motion) = onlooker_event_subscribers(node)?;
        let progress = open_record_progress_service(node)
            .context("opening arm/record/progress")?
            .publisher_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("publishing arm/record/progress: {e:?}"))?;
        Ok(Self {
            subs,
            changes,
            motion,
            progress,
            published: None,
            progress_failures: 0,
        })
    }

    /// Records every queued sample and event into `rec`: how many samples there were, and
    /// the fullest queue at the sample queues' scale (`pace::fullest`).
    fn drain<W: std::io::Write + std::io::Seek>(
        &self,
        rec: &mut Recorder<W>,
    ) -> Result<(u64, usize)> {
        let (mut got, mut batch) = (0, 0);
        for (ch, sub) in self.subs.iter().enumerate() {
            let n = sub.drain(ch, rec)?;
            got += n;
            batch = batch.max(n);
        }
        let (mut param_events, mut goal_events) = (0, 0);
        while let Some(c) = self
            .changes
            .receive()
            .map_err(|e| anyhow::anyhow!("receiving arm/params/changes: {e:?}"))?
        {
            rec.param_change(&c)?;
            param_events += 1;
        }
        while let Some(e) = self
            .motion
            .receive()
            .map_err(|e| anyhow::anyhow!("receiving arm/motion: {e:?}"))?
        {
            rec.motion_event(&e)?;
            goal_events += 1;
        }
        Ok((
            got,
            fullest(batch as usize, usize::max(param_events, goal_events)),
        ))
    }

    /// Publishes through which cycle the recording has every channel, if that moved.
    fn publish_progress(&mut self, through: Option<u64>) {
        if through == self.published {
            return;
        }
        self.published = through;
        let Some(seq) = through else { return };
        let sent = self.progress.send_copy(RecordProgress {
            header: SampleHeader::new(0, seq),
        });
        if let Err(e) = sent {
            // A lockstep driver then waits for its stall timeout and goes on without the
            // recorder: reported there; the recording stays whole until then.
            self.progress_failures += 1;
            if self.progress_failures == 1 {
                warn!("cannot publish arm/record/progress: {e:?}");
            }
        }
    }
}

fn run(a: &Args) -> Result<()> {
    if let Err(e) = pin_to_cpu(a.cpu) {
        warn!("{e}; recording unpinned");
    }
    // In a lockstep run the loop publishes tens of thousands of samples a second while the
    // CSV writers share this core: at nice 0 they left the recorder too little of it, and
    // 3 of 20 lockstep recordings lost samples.
    raise_ordinary_priority();
    let topology = match &a.topology {
        Some(p) => Topology::load(p)?,
        None => Topology::default_loop(),
    };
    let mut channels = channels_of(&topology);
    for c in &mut channels {
        c.topic = format!("{}{}", a.topic_prefix, c.topic);
    }
    let (node, _) = create_node(&a.domain, "arm-record").context("creating the node")?;
    let mut ports = Ports::open(&node, &topology)?;
    let file = File::create(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let mut rec = Recorder::with_prefix(
        BufWriter::with_capacity(1 << 20, file),
        &channels,
        &a.topic_prefix,
    )?;
    if let Some(r) = &a.ready_file {
        fs::write(r, b"").with_context(|| format!("writing {}", r.display()))?;
    }
    info!(out = %a.out.display(), buffer = RECORDER_BUFFER_SIZE, "recording");
    let meter = LoopMeter::start();
    let mut pace = DrainPace::new(
        Duration::from_millis(a.poll_ms),
        Duration::from_millis(a.poll_max_ms),
    );
    let linger = Duration::from_millis(a.linger_ms);
    let (mut last_new, mut after_sleep) = (Instant::now(), false);
    let mut last_drain = Instant::now();
    loop {
        let stopping = stop_requested();
        let since = last_drain.elapsed();
        last_drain = Instant::now();
        let (got, batch) = ports.drain(&mut rec)?;
        if got > 0 {
            last_new = Instant::now();
        }
        ports.publish_progress(rec.recorded_through());
        // Stopped (the launcher, Ctrl-C): the queues were drained once more above.
        if stopping || (rec.saw_final_sample() && last_new.elapsed() > linger) {
            break;
        }
        // A lockstep loop publishes tens of thousands of samples a second: while the
        // drains find the queues filling, there is no sleep between them (`pace`).
        after_sleep = match pace.next(batch, RECORDER_BUFFER_SIZE, since, after_sleep) {
            Some(sleep) => {
                std::thread::sleep(sleep);
                true
            }
            None => false,
        };
    }
    let mut counts = rec.finish()?;
    counts.cpu_pct = meter.finish(0, 0).cpu_pct;
    let path = a.out.with_file_name(COUNTS_FILE);
    fs::write(&path, serde_json::to_vec_pretty(&counts)?)
        .with_context(|| format!("writing {}", path.display()))?;
    if counts.missing.iter().any(|&m| m > 0) {
        warn!(?counts.missing, "samples absent from the recording (sensor, estimate, command)");
    }
    info!(
        sensor = counts.sensor,
        estimate = counts.estimate,
        command = counts.command,
        events = counts.events,
        cpu_pct = counts.cpu_pct,
        "recording complete"
    );
    Ok(())
}
