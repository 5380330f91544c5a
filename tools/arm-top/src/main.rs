//! `arm-top`: a live, read-only monitor of running loops. It attaches to each watched
//! domain's sample services as an onlooker (subscriber ports named `onlooker`, queues of its
//! own, no doorbell: the driver neither waits for it nor starts on it, and no publisher ever
//! waits for it), shows per second the sample rates, the hop latencies from the samples'
//! stamps, deadline misses, absent samples, the driver's state, each process's CPU and, with
//! motion, the active goal and its progress (from `arm/motion`), and detaches on `q`.
//!
//! One domain (`--domain NAME`, the default `arm`) gets the full screen ([`view`]); several
//! (`--domain` again, or `--launch DIR`: every arm of the launch's `arms.json`) one panel per
//! arm ([`panels`]), each domain with its own node, subscribers, model and processes.
//!
//! `--connect tcp/HOST:7447` shows the one-domain screen from another machine: the loop's
//! `arm-bridge` computes the window there and publishes it on `arm/<domain>/summary`.
//!
//! [`view`]: arm_top::view
//! [`panels`]: arm_top::panels

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use arm_ipc::{
    create_node, list_peers, onlooker_subscriber_at, parse_domain, pin_to_cpu, stop_requested,
    PeerState,
};
use arm_schema::Topology;
use arm_stage::params::PARAM_NODE_PREFIX;
use arm_top::arms::{self, Arm};
use arm_top::model::{Labels, Model, Snapshot};
use arm_top::panels::{draw_arms, ArmView};
use arm_top::procs::{CpuReader, ProcCpu};
use arm_top::view::{draw, Header};
use clap::Parser;
use iceoryx2::node::Node;
use iceoryx2::port::subscriber::Subscriber;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyModifiers};
use shared_types::motion::{open_motion_service, MotionEvent};
use shared_types::{Contract, Ipc, SensorSample, StateEstimate, TorqueCommand};

/// Live monitor of arm control loops.
#[derive(Debug, Parser)]
#[command(name = "arm-top", version)]
struct Args {
    /// iceoryx2 domain of a run to watch (repeatable: one panel per domain).
    #[arg(long, value_name = "NAME", default_value = "arm", value_parser = parse_domain)]
    domain: Vec<String>,
    /// Watch every arm of a launch: the arms (names and domains) listed in `DIR/arms.json`.
    #[arg(long, value_name = "DIR", conflicts_with = "domain")]
    launch: Option<PathBuf>,
    /// Core to run on (default: the last core, which the default placement leaves to helpers).
    #[arg(long)]
    cpu: Option<usize>,
    /// The loop's topology (as given to `arm-launch --topology`): which services are watched
    /// and what the spans are called. Default: the default loop. The same for every arm.
    #[arg(long, value_name = "FILE")]
    topology: Option<PathBuf>,
    /// Refresh period [ms]: the window of the rates and percentiles.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(100..=10_000))]
    refresh_ms: u64,
    #[command(flatten)]
    remote: arm_remote::Remote,
}

/// The arms to watch: `--launch`'s, else `--domain`'s; one alone with `--connect`.
fn arms_of(a: &Args) -> Result<Vec<Arm>> {
    let arms = match &a.launch {
        Some(dir) => arms::from_launch(dir)?,
        None => arms::from_domains(&a.domain)?,
    };
    if a.remote.connect.is_some() && arms.len() > 1 {
        let domains: Vec<&str> = arms.iter().map(|x| x.domain.as_str()).collect();
        bail!(
            "--connect watches one domain through its bridge, but {} were given ({}): run \
             one arm-top --connect per domain",
            arms.len(),
            domains.join(", ")
        );
    }
    Ok(arms)
}

fn subscriber<T: Contract>(node: &Node<Ipc>, service: &str) -> Result<Subscriber<Ipc, T, ()>> {
    // Leaked once per service at start-up: endpoint errors name services as `&'static str`.
    let service: &'static str = Box::leak(service.to_owned().into_boxed_str());
    onlooker_subscriber_at::<T>(node, service).with_context(|| format!("subscribing to {service}"))
}

fn drain<T: Contract>(sub: &Subscriber<Ipc, T, ()>, mut put: impl FnMut(&T)) -> Result<()> {
    while let Some(s) = sub
        .receive()
        .map_err(|e| anyhow::anyhow!("receiving a sample: {e:?}"))?
    {
        put(&s);
    }
    Ok(())
}

/// One watched domain: its node and ports, its model and its last window.
struct Watched {
    arm: Arm,
    // The ports before the node: fields drop in order, and ports go before their node.
    sensor: Subscriber<Ipc, SensorSample, ()>,
    estimate: Subscriber<Ipc, StateEstimate, ()>,
    command: Subscriber<Ipc, TorqueCommand, ()>,
    motion: Subscriber<Ipc, MotionEvent, ()>,
    node: Node<Ipc>,
    model: Model,
    cpu: CpuReader,
    snap: Snapshot,
    procs: Vec<ProcCpu>,
}

impl Watched {
    /// Attaches to `arm`'s domain.
    fn attach(arm: Arm, labels: &Labels) -> Result<Self> {
        let d = arm.domain.clone();
        let (node, _) =
            create_node(&d, "arm-top").with_context(|| format!("creating the node in {d}"))?;
        let [s, e, c] = &labels.channels;
        let in_domain = || format!("in domain {d}");
        let sensor = subscriber::<SensorSample>(&node, s).with_context(in_domain)?;
        let estimate = subscriber::<StateEstimate>(&node, e).with_context(in_domain)?;
        let command = subscriber::<TorqueCommand>(&node, c).with_context(in_domain)?;
        let motion = open_motion_service(&node)
            .with_context(|| format!("opening arm/motion in domain {d}"))?
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("subscribing to arm/motion in domain {d}: {e:?}"))?;
        let mut model = Model::with_labels(labels.clone());
        Ok(Self {
            arm,
            sensor,
            estimate,
            command,
            motion,
            node,
            snap: model.roll(0.0),
            model,
            cpu: CpuReader::new(),
            procs: Vec::new(),
        })
    }

    /// Takes what the ports hold into the model.
    fn drain(&mut self) -> Result<()> {
        let m = &mut self.model;
        drain(&self.sensor, |s| m.sensor(s))?;
        drain(&self.estimate, |e| m.estimate(e))?;
        drain(&self.command, |c| m.command(c))?;
        while let Some(e) = self
            .motion
            .receive()
            .map_err(|e| anyhow::anyhow!("receiving arm/motion: {e:?}"))?
        {
            m.motion_event(&e);
        }
        Ok(())
    }

    /// Ends the window of `dt` seconds: its snapshot and the domain's processes' CPU.
    fn roll(&mut self, dt: f64) {
        self.snap = self.model.roll(dt);
        let me = std::process::id() as i32;
        let peers: Vec<(String, i32)> = list_peers(self.node.config())
            .unwrap_or_default()
            .into_iter()
            .filter(|p| p.state == PeerState::Alive && p.pid != me)
            // A stage's parameter server is a node of the stage's process.
            .filter(|p| !p.name.starts_with(PARAM_NODE_PREFIX))
            .map(|p| (p.name, p.pid))
            .collect();
        self.procs = self.cpu.read(&peers, dt);
    }
}

fn main() -> Result<()> {
    let a = Args::parse();
    let arms = arms_of(&a)?;
    if a.remote.connect.is_some() {
        return remote(&a, &arms[0].domain);
    }
    let last_core = core_count().checked_sub(1).filter(|&c| c > 0);
    // Pinning is a courtesy to the loop; the monitor works anywhere.
    let _ = pin_to_cpu(a.cpu.or(last_core));
    let topology = match &a.topology {
        Some(p) => Topology::load(p)?,
        None => Topology::default_loop(),
    };
    let labels = Labels::of(&topology);
    let mut watched = arms
        .into_iter()
        .map(|arm| Watched::attach(arm, &labels))
        .collect::<Result<Vec<_>>>()?;
    let mut terminal = ratatui::try_init().context("opening the terminal")?;
    let result = watch(&a, &mut watched, &mut terminal);
    ratatui::restore();
    result
}

fn core_count() -> usize {
    std::thread::available_parallelism().map_or(1, usize::from)
}

fn watch(a: &Args, arms: &mut [Watched], terminal: &mut ratatui::DefaultTerminal) -> Result<()> {
    let (t0, refresh) = (Instant::now(), Duration::from_millis(a.refresh_ms));
    let mut window_start = Instant::now();
    loop {
        for w in arms.iter_mut() {
            w.drain()?;
        }
        let window = window_start.elapsed();
        if window >= refresh {
            window_start = Instant::now();
            // One window for all arms: their rates are over the same time.
            let dt = window.as_secs_f64();
            for w in arms.iter_mut() {
                w.roll(dt);
            }
            let attached_s = t0.elapsed().as_secs_f64();
            terminal.draw(|f| screen(f, attached_s, arms))?;
        }
        if stop_requested() {
            return Ok(());
        }
        // The keyboard, at most 20 ms: the queues hold a second of samples.
        if quit_key(Duration::from_millis(20))? {
            return Ok(());
        }
    }
}

/// One arm: the one-arm screen as it always was; several: a panel each.
fn screen(f: &mut ratatui::Frame<'_>, attached_s: f64, arms: &[Watched]) {
    if let [w] = arms {
        let header = Header {
            domain: w.arm.domain.clone(),
            attached_s,
        };
        draw(f, &header, &w.snap, &w.procs);
        return;
    }
    let views: Vec<ArmView<'_>> = arms
        .iter()
        .map(|w| ArmView {
            name: &w.arm.name,
            domain: &w.arm.domain,
            snap: &w.snap,
            procs: &w.procs,
        })
        .collect();
    draw_arms(f, attached_s, &views);
}

/// `--connect`: the bridge's summaries, drawn as they arrive. Until the bridge answers (not
/// started yet, restarted), the screen says so and the connection is tried again.
fn remote(a: &Args, domain: &str) -> Result<()> {
    let mut terminal = ratatui::try_init().context("opening the terminal")?;
    let result = remote_screen(a, domain, &mut terminal);
    ratatui::restore();
    result
}

fn remote_screen(a: &Args, domain: &str, terminal: &mut ratatui::DefaultTerminal) -> Result<()> {
    use shared_types::remote::{key, Leaf, REMOTE_VERSION};
    use zenoh::Wait;
    let endpoint = a.remote.connect.clone().unwrap_or_default();
    let t0 = Instant::now();
    let waiting = Model::new().roll(1.0);
    let header = |note: &str| Header {
        domain: format!("{domain} via {endpoint}{note}"),
        attached_s: t0.elapsed().as_secs_f64(),
    };
    let session = loop {
        match a.remote.open() {
            Ok(s) => break s,
            Err(e) => {
                let note = format!(" (no bridge yet: {e})");
                terminal.draw(|f| draw(f, &header(&note), &waiting, &[]))?;
                if stop_requested() || quit_key(Duration::from_millis(500))? {
                    return Ok(());
                }
            }
        }
    };
    let sub = session
        .declare_subscriber(key(domain, Leaf::Summary))
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to the summaries: {e}"))?;
    let mut last: Option<arm_top::summary::Summary> = None;
    loop {
        let mut fresh = false;
        while let Ok(Some(sample)) = sub.try_recv() {
            let got: Result<arm_top::summary::Summary, _> =
                serde_json::from_slice(&sample.payload().to_bytes());
            if let Ok(s) = got.as_ref() {
                if s.version != REMOTE_VERSION {
                    anyhow::bail!(
                        "the bridge speaks remote contract version {}, this arm-top \
                         {REMOTE_VERSION}",
                        s.version
                    );
                }
            }
            last = got.ok().or(last.take());
            fresh = true;
        }
        if fresh || last.is_none() {
            let (snap, procs) = last
                .as_ref()
                .map_or((&waiting, &[][..]), |s| (&s.snapshot, &s.procs[..]));
            terminal.draw(|f| draw(f, &header(""), snap, procs))?;
        }
        if stop_requested() || quit_key(Duration::from_millis(50))? {
            return Ok(());
        }
    }
}

/// Whether `q`, Esc or Ctrl-C was pressed within `wait`.
fn quit_key(wait: Duration) -> Result<bool> {
    if event::poll(wait)? {
        if let Event::Key(k) = event::read()? {
            let ctrl_c =
                k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL);
            return Ok(k.code == KeyCode::Char('q') || k.code == KeyCode::Esc || ctrl_c);
        }
    }
    Ok(false)
}
