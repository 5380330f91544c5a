//! `arm-bridge`: a running loop beyond its machine. An onlooker of one domain (subscriber
//! ports named `onlooker`, queues of its own, no doorbell) that forwards the loop's samples
//! and events to zenoh (`arm/<domain>/…`, see `shared_types::remote`) and to Foxglove's live
//! WebSocket protocol, publishes `arm-top`'s window once a second, and serves remote
//! parameter requests through the loop's own `arm/params` service when an access file allows
//! them.
//!
//! ```text
//! arm-bridge --domain arm                                  # loopback only, telemetry
//! arm-bridge --listen tcp/0.0.0.0:7447 --access access.toml # the network, with commands
//! ```
//!
//! It runs on the helper core at ordinary priority. Nothing it does reaches back into the
//! loop: a stopped bridge, a lost network or a slow viewer costs the viewers samples, never
//! the loop a cycle.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use arm_bridge::outlet::{LiveOut, Outlet, ZenohOut};
use arm_bridge::params::{answer, loop_wait, Verdict};
use arm_bridge::scene::Arm;
use arm_bridge::BridgeStats;
use arm_ipc::{
    create_node, list_peers, onlooker_subscriber_at, parse_domain, pin_to_cpu, stop_requested,
    LoopMeter, PeerState,
};
use arm_remote::refusals::{self, Refusals};
use arm_remote::{is_loopback, listener_config, Access, DEFAULT_LISTEN};
use arm_schema::Topology;
use arm_stage::params::{ParamClient, PARAM_NODE_PREFIX};
use arm_top::model::{Labels, Model};
use arm_top::procs::CpuReader;
use arm_top::summary::{Refused, Summary};
use clap::Parser;
use iceoryx2::port::subscriber::Subscriber;
use shared_types::remote::{key, Leaf, REMOTE_VERSION};
use shared_types::{Contract, Ipc, SensorSample, StateEstimate, TorqueCommand};
use tracing::{error, info, warn};
use zenoh::Wait;

/// Forwards a running arm control loop to zenoh and Foxglove.
#[derive(Debug, Parser)]
#[command(name = "arm-bridge", version)]
struct Args {
    /// iceoryx2 domain of the run.
    #[arg(long, value_name = "NAME", default_value = "arm", value_parser = parse_domain)]
    domain: String,
    /// The loop's topology (as given to `arm-launch --topology`). Default: the default loop.
    #[arg(long, value_name = "FILE")]
    topology: Option<PathBuf>,
    /// The run's scenario: the link lengths of the 3D view. Default: the paper's arm.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// zenoh endpoint to listen on (repeatable). Default: loopback only; any other address
    /// exposes the telemetry to whoever reaches it (use --access).
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// Access file: zenoh's user/password dictionary and who may receive telemetry or also
    /// command (see docs/beyond-one-machine.md). Without it, remote commands are refused.
    #[arg(long, value_name = "FILE")]
    access: Option<PathBuf>,
    /// Forward at most this many samples per second of each channel (default: every one).
    #[arg(long, value_name = "HZ")]
    rate: Option<f64>,
    /// Foxglove WebSocket server address (`HOST:PORT`).
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:8765")]
    foxglove: String,
    /// Foxglove's 3D frames per second at most.
    #[arg(long, value_name = "HZ", default_value_t = 50.0)]
    frames_rate: f64,
    /// No Foxglove server.
    #[arg(long)]
    no_foxglove: bool,
    /// No zenoh session.
    #[arg(long)]
    no_zenoh: bool,
    /// Core to run on (default: the last core, which the default placement leaves to helpers).
    #[arg(long)]
    cpu: Option<usize>,
    /// How often the queues are drained [ms].
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=100))]
    poll_ms: u64,
    /// After the driver's final sample, stop once nothing arrived for this long [ms].
    #[arg(long, default_value_t = 300)]
    linger_ms: u64,
    /// Created once everything is up.
    #[arg(long, value_name = "FILE")]
    ready_file: Option<PathBuf>,
    /// Written when it stops: what it forwarded and refused (JSON).
    #[arg(long, value_name = "FILE")]
    stats: Option<PathBuf>,
}

fn main() -> ExitCode {
    let refusals = Arc::new(Refusals::default());
    arm_ipc::init_tracing_with(
        "info,zenoh=warn,zenoh_transport=warn,zenoh_link_tcp=warn",
        Some(Box::new(refusals::layer(refusals.clone()))),
    );
    let a = Args::parse();
    match run(&a, &refusals) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            error!("{e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Checks the options a user can get wrong; the access file, loaded.
fn check(a: &Args) -> Result<Option<Access>> {
    if let Some(r) = a.rate {
        if !(r.is_finite() && r > 0.0 && r <= 1e6) {
            bail!("--rate {r}: must be in (0, 1e6] samples per second");
        }
    }
    if !(a.frames_rate.is_finite() && a.frames_rate > 0.0 && a.frames_rate <= 1000.0) {
        bail!("--frames-rate {}: must be in (0, 1000]", a.frames_rate);
    }
    let access = a.access.as_deref().map(Access::load).transpose()?;
    for e in a.listen.iter().filter(|e| !is_loopback(e)) {
        if access.is_none() {
            warn!(
                endpoint = %e,
                "listening beyond this machine without --access: anyone who reaches it \
                 receives the telemetry; remote commands stay refused"
            );
        }
    }
    Ok(access)
}

fn subscriber<T: Contract>(
    node: &iceoryx2::node::Node<Ipc>,
    service: &str,
) -> Result<Subscriber<Ipc, T, ()>> {
    // Leaked once per service at start-up: endpoint errors name services as `&'static str`.
    let service: &'static str = Box::leak(service.to_owned().into_boxed_str());
    onlooker_subscriber_at::<T>(node, service).with_context(|| format!("subscribing to {service}"))
}

/// Counters the parameter thread shares with the main loop.
#[derive(Debug, Default)]
struct ParamCounts {
    reads: AtomicU64,
    changes: AtomicU64,
    refused: AtomicU64,
}

/// Serves `arm/<domain>/params` until `stop`: each query is decided by [`answer`] and, if
/// sound, forwarded to the loop over its own `arm/params` service. A client is opened per
/// request, as `arm-param` does: one opened before the stages' servers existed would not
/// reach them with a change.
fn serve_params(
    queryable: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    domain: String,
    commands: bool,
    stop: Arc<AtomicBool>,
    counts: Arc<ParamCounts>,
) {
    let mut n = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let Ok(Some(q)) = queryable.recv_timeout(Duration::from_millis(200)) else {
            continue;
        };
        n += 1;
        let name = format!("{PARAM_NODE_PREFIX}-bridge-{}-{n}", std::process::id());
        let payload = q.payload().map(|p| p.to_bytes());
        let wait = loop_wait(payload.as_deref());
        let (reply, verdict) = match ParamClient::open(&domain, &name, wait) {
            Ok(client) => answer(payload.as_deref(), commands, &client),
            Err(e) => (
                shared_types::remote::ParamReply::Failed {
                    version: REMOTE_VERSION,
                    reason: format!("the bridge cannot reach arm/params: {e}"),
                },
                Verdict::RefusedByLoop,
            ),
        };
        match verdict {
            Verdict::Read => counts.reads.fetch_add(1, Ordering::Relaxed),
            Verdict::Changed => {
                info!(?reply, "remote parameter change through the bridge");
                counts.changes.fetch_add(1, Ordering::Relaxed)
            }
            Verdict::RefusedByBridge | Verdict::RefusedByLoop => {
                warn!(?reply, "remote parameter request refused");
                counts.refused.fetch_add(1, Ordering::Relaxed)
            }
        };
        let body = serde_json::to_vec(&reply).unwrap_or_default();
        if let Err(e) = q.reply(q.key_expr().clone(), body).wait() {
            warn!("replying to a parameter request: {e}");
        }
    }
}

/// The zenoh side: session, publishers, liveliness, and the parameter thread.
fn start_zenoh(
    a: &Args,
    access: Option<&Access>,
    stop: &Arc<AtomicBool>,
    counts: &Arc<ParamCounts>,
) -> Result<(zenoh::Session, ZenohOut, std::thread::JoinHandle<()>)> {
    let listen = if a.listen.is_empty() {
        vec![DEFAULT_LISTEN.to_owned()]
    } else {
        a.listen.clone()
    };
    let cfg = listener_config(&listen, access, &a.domain)?;
    let session = zenoh::open(cfg)
        .wait()
        .map_err(|e| anyhow::anyhow!("opening the zenoh session on {listen:?}: {e}"))?;
    let out = ZenohOut::declare(&session, &a.domain)
        .map_err(|e| anyhow::anyhow!("declaring the publishers: {e}"))?;
    let queryable = session
        .declare_queryable(key(&a.domain, Leaf::Params))
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the parameter queryable: {e}"))?;
    let (domain, commands) = (
        a.domain.clone(),
        access.is_some_and(|x| !x.command.is_empty()),
    );
    let (stop, counts) = (stop.clone(), counts.clone());
    let thread = std::thread::Builder::new()
        .name("remote-params".into())
        .spawn(move || serve_params(queryable, domain, commands, stop, counts))
        .context("starting the parameter thread")?;
    info!(?listen, access = access.is_some(), "zenoh up");
    Ok((session, out, thread))
}

fn start_foxglove(a: &Args) -> Result<Option<(foxglove::WebSocketServerHandle, LiveOut)>> {
    if a.no_foxglove {
        return Ok(None);
    }
    let (host, port) = a
        .foxglove
        .rsplit_once(':')
        .and_then(|(h, p)| Some((h.trim_matches(['[', ']']), p.parse::<u16>().ok()?)))
        .with_context(|| format!("--foxglove {}: not HOST:PORT", a.foxglove))?;
    if !is_loopback(&format!("tcp/{}", a.foxglove)) {
        warn!(addr = %a.foxglove, "Foxglove server beyond this machine: it has no authentication");
    }
    let live = LiveOut::declare().context("declaring the Foxglove channels")?;
    let server = foxglove::WebSocketServer::new()
        .name(format!("arm-bridge {}", a.domain))
        .bind(host, port)
        .start_blocking()
        .with_context(|| format!("starting the Foxglove server on {}", a.foxglove))?;
    info!(port = server.port(), "Foxglove live server up");
    Ok(Some((server, live)))
}

fn run(a: &Args, refusals: &Arc<Refusals>) -> Result<()> {
    let access = check(a)?;
    let last_core = std::thread::available_parallelism()
        .map_or(1, usize::from)
        .checked_sub(1)
        .filter(|&c| c > 0);
    // Before zenoh's and the WebSocket server's threads exist: they inherit the core.
    if let Err(e) = pin_to_cpu(a.cpu.or(last_core)) {
        warn!("{e}; bridge unpinned");
    }
    let topology = match &a.topology {
        Some(p) => Topology::load(p)?,
        None => Topology::default_loop(),
    };
    let scenario = arm_control::config::Scenario::load(a.config.as_deref())?;
    let arm = Arm {
        link_length_m: scenario.arm.link_length_m.clone(),
    };
    let (stop, counts) = (
        Arc::new(AtomicBool::new(false)),
        Arc::new(ParamCounts::default()),
    );
    let zenoh = if a.no_zenoh {
        None
    } else {
        Some(start_zenoh(a, access.as_ref(), &stop, &counts)?)
    };
    let live = start_foxglove(a)?;
    let (session, zout, thread) = match zenoh {
        Some((s, o, t)) => (Some(s), Some(o), Some(t)),
        None => (None, None, None),
    };
    let (server, lout) = match live {
        Some((s, l)) => (Some(s), Some(l)),
        None => (None, None),
    };
    let outlet = Outlet::new(zout, lout, a.rate, a.frames_rate, arm);
    let result = pump(a, &topology, outlet, refusals, &counts);
    stop.store(true, Ordering::Relaxed);
    if let Some(t) = thread {
        let _ = t.join();
    }
    if let Some(s) = server {
        s.stop().wait_blocking();
    }
    if let Some(s) = session {
        let _ = s.close().wait();
    }
    result
}

/// The onlooker's loop: drains the loop's queues into the outlet until the run ends.
fn pump(
    a: &Args,
    topology: &Topology,
    mut out: Outlet,
    refusals: &Refusals,
    counts: &ParamCounts,
) -> Result<()> {
    let (node, _) = create_node(&a.domain, "arm-bridge").context("creating the node")?;
    let labels = Labels::of(topology);
    let [s, e, c] = &labels.channels;
    let sensor = subscriber::<SensorSample>(&node, s)?;
    let estimate = subscriber::<StateEstimate>(&node, e)?;
    let command = subscriber::<TorqueCommand>(&node, c)?;
    let (changes, motion) = arm_ipc::onlooker_event_subscribers(&node)?;
    if let Some(r) = &a.ready_file {
        std::fs::write(r, b"").with_context(|| format!("writing {}", r.display()))?;
    }
    let mut model = Model::with_labels(labels);
    let mut cpu = CpuReader::new();
    let meter = LoopMeter::start();
    let (t0, poll, linger) = (
        Instant::now(),
        Duration::from_millis(a.poll_ms),
        Duration::from_millis(a.linger_ms),
    );
    let (mut window_start, mut last_new) = (Instant::now(), Instant::now());
    let mut logged = (0, 0);
    loop {
        let stopping = stop_requested();
        let mut got = 0u64;
        got += drain(&sensor, |x| {
            model.sensor(x);
            out.sensor(x);
        })?;
        got += drain(&estimate, |x| {
            model.estimate(x);
            out.estimate(x);
        })?;
        got += drain(&command, |x| {
            model.command(x);
            out.command(x);
        })?;
        drain(&changes, |x| out.param_change(x))?;
        drain(&motion, |x| {
            model.motion_event(x);
            out.motion(x);
        })?;
        if got > 0 {
            last_new = Instant::now();
        }
        if window_start.elapsed() >= Duration::from_secs(1) {
            let dt = window_start.elapsed().as_secs_f64();
            window_start = Instant::now();
            let refused = Refused {
                denied_messages: refusals.denied(),
                sessions: refusals.sessions(),
                requests: counts.refused.load(Ordering::Relaxed),
            };
            let window = Window {
                node: &node,
                domain: &a.domain,
                attached_s: t0.elapsed().as_secs_f64(),
                dt,
            };
            out.summary(&window.summary(&mut model, &mut cpu, refused));
            let now = (refusals.denied(), refusals.sessions());
            if now != logged {
                warn!(
                    acl_denied = now.0,
                    sessions_refused = now.1,
                    last = %refusals.last(),
                    "zenoh refused remote access"
                );
                logged = now;
            }
        }
        if stopping || (out.saw_final_sample() && last_new.elapsed() > linger) {
            break;
        }
        if got == 0 {
            std::thread::sleep(poll);
        }
    }
    let stats = BridgeStats {
        forwarded: out.forwarded.clone(),
        param_reads: counts.reads.load(Ordering::Relaxed),
        param_changes: counts.changes.load(Ordering::Relaxed),
        param_refused: counts.refused.load(Ordering::Relaxed),
        acl_denied: refusals.denied(),
        sessions_refused: refusals.sessions(),
        cpu_pct: meter.finish(0, 0).cpu_pct,
        run_s: t0.elapsed().as_secs_f64(),
    };
    write_stats(a, &stats)
}

fn write_stats(a: &Args, stats: &BridgeStats) -> Result<()> {
    info!(?stats, "bridge stopped");
    if let Some(p) = &a.stats {
        std::fs::write(p, serde_json::to_vec_pretty(stats)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

/// One summary window of the domain.
struct Window<'a> {
    node: &'a iceoryx2::node::Node<Ipc>,
    domain: &'a str,
    attached_s: f64,
    dt: f64,
}

impl Window<'_> {
    /// What `arm-top` would show for the window, with the domain's processes' CPU.
    fn summary(&self, model: &mut Model, cpu: &mut CpuReader, refused: Refused) -> Summary {
        let peers: Vec<(String, i32)> = list_peers(self.node.config())
            .unwrap_or_default()
            .into_iter()
            // The bridge's own CPU is part of what a remote viewer wants to see.
            .filter(|p| p.state == PeerState::Alive)
            .filter(|p| !p.name.starts_with(PARAM_NODE_PREFIX))
            .map(|p| (p.name, p.pid))
            .collect();
        Summary {
            version: REMOTE_VERSION,
            domain: self.domain.to_owned(),
            attached_s: self.attached_s,
            snapshot: model.roll(self.dt),
            procs: cpu.read(&peers, self.dt),
            refused,
        }
    }
}

/// Receives every queued sample of `sub` into `put`; how many there were.
fn drain<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(
    sub: &Subscriber<Ipc, T, ()>,
    mut put: impl FnMut(&T),
) -> Result<u64> {
    let mut n = 0;
    while let Some(s) = sub
        .receive()
        .map_err(|e| anyhow::anyhow!("receiving a sample: {e:?}"))?
    {
        put(&s);
        n += 1;
    }
    Ok(n)
}
