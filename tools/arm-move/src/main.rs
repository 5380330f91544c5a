//! `arm-move`: gives a running loop goals, over iceoryx2.
//!
//! ```text
//! arm-move to 0.5,0.2                 # as fast as the limits and torque budget allow
//! arm-move to 0.5,0.2 --duration 2    # there 2 s after it starts
//! arm-move path path.toml             # waypoints, optional times and speeds
//! arm-move cancel                     # decelerate within the limits, then hold
//! arm-move status                     # the goals, the loop's time, the last events
//! ```
//!
//! A goal is the live change `motion.goal` on `arm/params`: both stages plan it on the
//! motion in force, for the same cycle (`--lead-s` after the loop's current one, or
//! `--at-s`), and refuse it with the reason (exit code 2) if it leaves a limit, the torque
//! budget or the NDO's speed bound; nothing changes then. Accepted, it takes over at that
//! cycle, continuing position, velocity and acceleration. What happens to goals is announced
//! on `arm/motion` (and recorded in `run.mcap`); `status` shows the last of it. Exit code 1:
//! the loop did not answer.
//!
//! `--connect tcp/HOST:7447 --user NAME --password-file FILE` gives goals from another machine
//! through the loop's `arm-bridge` (a user its access file lists under `command`); `status`
//! then shows the goals and the loop's time, and the events are on `arm-top --connect`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use arm_control::goal::{GoalSpec, Waypoint, GOAL_PARAM};
use arm_control::motion::live::CYCLE_TAG;
use arm_ipc::parse_domain;
use arm_remote::client::{Params, Remote};
use arm_stage::params::{ParamClientError, PARAM_NODE_PREFIX};
use clap::{Parser, Subcommand};
use serde::Deserialize;
use shared_types::motion::{open_motion_service, MotionEventKind, NONE};
use shared_types::params::{text, PARAM_VALUE_LEN};
use shared_types::remote::StageListing;

/// Gives a running arm control loop goals.
#[derive(Debug, Parser)]
#[command(name = "arm-move", version)]
struct Args {
    /// iceoryx2 domain of the run.
    #[arg(long, value_name = "NAME", default_value = "arm", value_parser = parse_domain)]
    domain: String,
    /// How long to wait for the stages' answers [s].
    #[arg(long, default_value_t = 5.0)]
    timeout_s: f64,
    #[command(flatten)]
    remote: Remote,
    #[command(subcommand)]
    command: Command,
}

/// When a goal starts.
#[derive(Debug, Clone, clap::Args)]
struct Start {
    /// Start this long after the loop's current cycle [s]: time for both stages to plan it
    /// and design the gains along it.
    #[arg(long, default_value_t = 0.5)]
    lead_s: f64,
    /// Start at this time of the run [s] instead (the driver's clock).
    #[arg(long)]
    at_s: Option<f64>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Moves to one posture (n comma-separated link angles [rad]).
    To {
        /// The goal, e.g. `0.5,0.2`.
        q: String,
        /// Be there this long after the start [s] (default: as early as the limits allow).
        #[arg(long)]
        duration: Option<f64>,
        #[command(flatten)]
        start: Start,
    },
    /// Follows the waypoints of a TOML file: `[[waypoints]]` with `q_rad`, optional `t_s`
    /// (after the start) and `vel_rad_s`.
    Path {
        /// The file.
        file: PathBuf,
        #[command(flatten)]
        start: Start,
    },
    /// Stops the running goal: decelerates within the limits, then holds.
    Cancel {
        #[command(flatten)]
        start: Start,
    },
    /// Prints the goals, the loop's time and the last goal events.
    Status,
}

/// A path file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PathFile {
    waypoints: Vec<Waypoint>,
}

/// Why `arm-move` failed: the exit code and the message.
struct Failure(u8, String);

impl From<ParamClientError> for Failure {
    fn from(e: ParamClientError) -> Self {
        match e {
            ParamClientError::Refused(_) => Failure(2, e.to_string()),
            _ => Failure(1, e.to_string()),
        }
    }
}

fn refused(why: impl Into<String>) -> Failure {
    Failure(2, why.into())
}

fn main() -> ExitCode {
    let a = Args::parse();
    match run(&a) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure(code, why)) => {
            eprintln!("arm-move: {why}");
            ExitCode::from(code)
        }
    }
}

fn run(a: &Args) -> Result<(), Failure> {
    if !(a.timeout_s.is_finite() && a.timeout_s > 0.0 && a.timeout_s <= 600.0) {
        return Err(refused("--timeout-s must be in (0, 600]"));
    }
    let (goal, start) = match &a.command {
        Command::Status => return status(a),
        Command::To { q, duration, start } => (to(q, *duration)?, start),
        Command::Path { file, start } => (path(file)?, start),
        Command::Cancel { start } => (
            GoalSpec {
                at_s: 0.0,
                waypoints: Vec::new(),
                cancel: true,
            },
            start,
        ),
    };
    let value = goal.to_text();
    if value.len() > PARAM_VALUE_LEN {
        return Err(refused(format!(
            "the goal is {} bytes as text, more than the {PARAM_VALUE_LEN} one change carries: \
             give fewer waypoints per goal",
            value.len()
        )));
    }
    let client = Params::open(&a.remote, &a.domain, &node_name(), timeout(a))?;
    let (cycle_s, now) = loop_time(&client.get()?)?;
    let at = match start.at_s {
        Some(t) if t.is_finite() && t >= 0.0 => (t / cycle_s).ceil() as u64,
        Some(t) => return Err(refused(format!("--at-s {t}: must be a time >= 0"))),
        None if start.lead_s.is_finite() && start.lead_s >= 0.0 => {
            now + (start.lead_s / cycle_s).ceil() as u64
        }
        None => return Err(refused("--lead-s must be >= 0")),
    };
    let out = client.set_exact(GOAL_PARAM, &value, at)?;
    match out.cycle {
        Some(c) => println!(
            "{}: started at cycle {c} (t = {:.3} s, epoch {})",
            out.description,
            c as f64 * cycle_s,
            out.epoch
        ),
        None => println!(
            "{}: accepted for cycle {at} (t = {:.3} s, epoch {})",
            out.description,
            at as f64 * cycle_s,
            out.epoch
        ),
    }
    Ok(())
}

fn node_name() -> String {
    format!("{PARAM_NODE_PREFIX}-move-{}", std::process::id())
}

fn timeout(a: &Args) -> Duration {
    Duration::from_secs_f64(a.timeout_s)
}

/// `to Q [--duration D]`.
fn to(q: &str, duration: Option<f64>) -> Result<GoalSpec, Failure> {
    let mut g = GoalSpec::from_text(q).map_err(refused)?;
    if g.cancel || g.waypoints.len() != 1 || g.waypoints[0].t_s.is_some() {
        return Err(refused(format!(
            "{q:?}: `to` takes one posture (comma-separated angles); use `path` for more"
        )));
    }
    if let Some(d) = duration {
        if !(d.is_finite() && d > 0.0) {
            return Err(refused(format!("--duration {d}: must be > 0")));
        }
        g.waypoints[0].t_s = Some(d);
    }
    Ok(g)
}

/// `path FILE`.
fn path(file: &PathBuf) -> Result<GoalSpec, Failure> {
    let body = std::fs::read_to_string(file)
        .map_err(|e| refused(format!("reading {}: {e}", file.display())))?;
    let p: PathFile =
        toml::from_str(&body).map_err(|e| refused(format!("{}: {e}", file.display())))?;
    if p.waypoints.is_empty() {
        return Err(refused(format!("{}: no [[waypoints]]", file.display())));
    }
    Ok(GoalSpec {
        at_s: 0.0,
        waypoints: p.waypoints,
        cancel: false,
    })
}

/// The loop's cycle period (from the listing) and its latest cycle.
fn loop_time(answers: &[StageListing]) -> Result<(f64, u64), Failure> {
    let cycle_s = answers
        .iter()
        .find_map(|a| {
            a.text
                .lines()
                .find_map(|l| l.strip_prefix(CYCLE_TAG))
                .and_then(|v| v.trim().parse::<f64>().ok())
        })
        .ok_or_else(|| {
            refused(
                "the loop has no motion (its scenario has no [motion] section with the limits \
                 and tolerances goals need)",
            )
        })?;
    let now = answers.iter().filter_map(|a| a.cycle).max().unwrap_or(0);
    Ok((cycle_s, now))
}

/// `status`: the motion lines of the listing, the loop's time, the last events.
fn status(a: &Args) -> Result<(), Failure> {
    let client = Params::open(&a.remote, &a.domain, &node_name(), timeout(a))?;
    let answers = client.get()?;
    let (cycle_s, now) = loop_time(&answers)?;
    println!("loop at cycle {now} (t = {:.3} s)", now as f64 * cycle_s);
    let listing = &answers[0].text;
    for l in listing
        .lines()
        .filter(|l| l.starts_with(GOAL_PARAM) || l.starts_with("# goal"))
    {
        println!("{l}");
    }
    let t_now = now as f64 * cycle_s;
    if let Some((start, end)) = last_span(listing) {
        let progress = if end > start {
            ((t_now - start) / (end - start)).clamp(0.0, 1.0)
        } else {
            1.0
        };
        println!("last goal: {:.0} % of its reference", 100.0 * progress);
    }
    if a.remote.connect.is_some() {
        println!("goal events: arm-top --connect shows them live (arm/<domain>/motion)");
        return Ok(());
    }
    let events = recent_events(&a.domain).map_err(|e| Failure(1, e))?;
    if events.is_empty() {
        println!("no goal events yet");
    }
    for e in events {
        println!("{e}");
    }
    Ok(())
}

/// The span of the last `# goal` line of the listing.
fn last_span(listing: &str) -> Option<(f64, f64)> {
    let l = listing.lines().rfind(|l| l.starts_with("# goal"))?;
    let span = l.split("t = ").nth(1)?;
    let (a, rest) = span.split_once(" .. ")?;
    let b = rest.split_once(" s")?.0;
    Some((a.trim().parse().ok()?, b.trim().parse().ok()?))
}

/// The events `arm/motion` still holds for a new subscriber, one line each.
fn recent_events(domain: &str) -> Result<Vec<String>, String> {
    let (node, _) = arm_ipc::create_node(domain, &node_name()).map_err(|e| e.to_string())?;
    let service = open_motion_service(&node).map_err(|e| e.to_string())?;
    let sub = service
        .subscriber_builder()
        .create()
        .map_err(|e| format!("arm/motion subscriber: {e:?}"))?;
    let mut out = Vec::new();
    // The publisher hands its history over on its next round (every few tens of ms).
    let until = Instant::now() + Duration::from_millis(300);
    while Instant::now() < until {
        while let Ok(Some(s)) = sub.receive() {
            let e = *s;
            let kind = MotionEventKind::from_u32(e.kind).map_or("?", MotionEventKind::as_str);
            let goal = if e.goal == NONE {
                String::new()
            } else {
                format!("goal {} ", e.goal)
            };
            out.push(format!(
                "cycle {:>8}: {goal}{kind} {}",
                e.header.seq,
                text(&e.text)
            ));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(out)
}
