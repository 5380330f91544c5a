//! `arm-top`: a live, read-only monitor of a running loop. It attaches to the domain's three
//! sample services as an onlooker (subscriber ports named `onlooker`, queues of its own, no
//! doorbell: the driver neither waits for it nor starts on it, and no publisher ever waits
//! for it), shows per second the sample rates, the hop latencies from the samples' stamps,
//! deadline misses, absent samples, the driver's state, each process's CPU and, with motion,
//! the active goal and its progress (from `arm/motion`), and detaches on `q`.
//!
//! `--connect tcp/HOST:7447` shows the same screen from another machine: the loop's
//! `arm-bridge` computes the window there and publishes it on `arm/<domain>/summary`.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use arm_ipc::{
    create_node, list_peers, onlooker_subscriber_at, parse_domain, pin_to_cpu, stop_requested,
    PeerState,
};
use arm_schema::Topology;
use arm_stage::params::PARAM_NODE_PREFIX;
use arm_top::model::{Labels, Model};
use arm_top::procs::CpuReader;
use arm_top::view::{draw, Header};
use clap::Parser;
use iceoryx2::port::subscriber::Subscriber;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyModifiers};
use shared_types::motion::{open_motion_service, MotionEvent};
use shared_types::{Contract, Ipc, SensorSample, StateEstimate, TorqueCommand};

/// Live monitor of an arm control loop.
#[derive(Debug, Parser)]
#[command(name = "arm-top", version)]
struct Args {
    /// iceoryx2 domain of the run to watch.
    #[arg(long, value_name = "NAME", default_value = "arm", value_parser = parse_domain)]
    domain: String,
    /// Core to run on (default: the last core, which the default placement leaves to helpers).
    #[arg(long)]
    cpu: Option<usize>,
    /// The loop's topology (as given to `arm-launch --topology`): which services are watched
    /// and what the spans are called. Default: the default loop.
    #[arg(long, value_name = "FILE")]
    topology: Option<std::path::PathBuf>,
    /// Refresh period [ms]: the window of the rates and percentiles.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(100..=10_000))]
    refresh_ms: u64,
    #[command(flatten)]
    remote: arm_remote::Remote,
}

fn subscriber<T: Contract>(
    node: &iceoryx2::node::Node<Ipc>,
    service: &str,
) -> Result<Subscriber<Ipc, T, ()>> {
    // Leaked once per service at start-up: endpoint errors name services as `&'static str`.
    let service: &'static str = Box::leak(service.to_owned().into_boxed_str());
    onlooker_subscriber_at::<T>(node, service).with_context(|| format!("subscribing to {service}"))
}

/// The three watched services' subscribers.
type Subs<'a> = (
    &'a Subscriber<Ipc, SensorSample, ()>,
    &'a Subscriber<Ipc, StateEstimate, ()>,
    &'a Subscriber<Ipc, TorqueCommand, ()>,
    &'a Subscriber<Ipc, MotionEvent, ()>,
);

fn drain<T: Contract>(sub: &Subscriber<Ipc, T, ()>, mut put: impl FnMut(&T)) -> Result<()> {
    while let Some(s) = sub
        .receive()
        .map_err(|e| anyhow::anyhow!("receiving a sample: {e:?}"))?
    {
        put(&s);
    }
    Ok(())
}

fn main() -> Result<()> {
    let a = Args::parse();
    if a.remote.connect.is_some() {
        return remote(&a);
    }
    let last_core = core_count().checked_sub(1).filter(|&c| c > 0);
    // Pinning is a courtesy to the loop; the monitor works anywhere.
    let _ = pin_to_cpu(a.cpu.or(last_core));
    let (node, _) = create_node(&a.domain, "arm-top").context("creating the node")?;
    let topology = match &a.topology {
        Some(p) => Topology::load(p)?,
        None => Topology::default_loop(),
    };
    let labels = Labels::of(&topology);
    let [s, e, c] = &labels.channels;
    let sensor = subscriber::<SensorSample>(&node, s)?;
    let estimate = subscriber::<StateEstimate>(&node, e)?;
    let command = subscriber::<TorqueCommand>(&node, c)?;
    let motion = open_motion_service(&node)
        .context("opening arm/motion")?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("subscribing to arm/motion: {e:?}"))?;
    let mut terminal = ratatui::try_init().context("opening the terminal")?;
    let result = watch(
        &a,
        &node,
        (&sensor, &estimate, &command, &motion),
        labels,
        &mut terminal,
    );
    ratatui::restore();
    result
}

fn core_count() -> usize {
    std::thread::available_parallelism().map_or(1, usize::from)
}

fn watch(
    a: &Args,
    node: &iceoryx2::node::Node<Ipc>,
    (sensor, estimate, command, motion): Subs<'_>,
    labels: Labels,
    terminal: &mut ratatui::DefaultTerminal,
) -> Result<()> {
    let mut model = Model::with_labels(labels);
    let mut cpu = CpuReader::new();
    let (t0, refresh) = (Instant::now(), Duration::from_millis(a.refresh_ms));
    let mut window_start = Instant::now();
    let me = std::process::id() as i32;
    loop {
        drain(sensor, |s| model.sensor(s))?;
        drain(estimate, |e| model.estimate(e))?;
        drain(command, |c| model.command(c))?;
        while let Some(e) = motion
            .receive()
            .map_err(|e| anyhow::anyhow!("receiving arm/motion: {e:?}"))?
        {
            model.motion_event(&e);
        }
        let window = window_start.elapsed();
        if window >= refresh {
            window_start = Instant::now();
            let dt = window.as_secs_f64();
            let snap = model.roll(dt);
            let peers: Vec<(String, i32)> = list_peers(node.config())
                .unwrap_or_default()
                .into_iter()
                .filter(|p| p.state == PeerState::Alive && p.pid != me)
                // A stage's parameter server is a node of the stage's process.
                .filter(|p| !p.name.starts_with(PARAM_NODE_PREFIX))
                .map(|p| (p.name, p.pid))
                .collect();
            let procs = cpu.read(&peers, dt);
            let header = Header {
                domain: a.domain.clone(),
                attached_s: t0.elapsed().as_secs_f64(),
            };
            terminal.draw(|f| draw(f, &header, &snap, &procs))?;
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

/// `--connect`: the bridge's summaries, drawn as they arrive. Until the bridge answers (not
/// started yet, restarted), the screen says so and the connection is tried again.
fn remote(a: &Args) -> Result<()> {
    let mut terminal = ratatui::try_init().context("opening the terminal")?;
    let result = remote_screen(a, &mut terminal);
    ratatui::restore();
    result
}

fn remote_screen(a: &Args, terminal: &mut ratatui::DefaultTerminal) -> Result<()> {
    use shared_types::remote::{key, Leaf, REMOTE_VERSION};
    use zenoh::Wait;
    let endpoint = a.remote.connect.clone().unwrap_or_default();
    let t0 = Instant::now();
    let waiting = Model::new().roll(1.0);
    let header = |note: &str| Header {
        domain: format!("{} via {endpoint}{note}", a.domain),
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
        .declare_subscriber(key(&a.domain, Leaf::Summary))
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
