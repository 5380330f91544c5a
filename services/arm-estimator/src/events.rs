//! The estimator's goal events on `arm/motion` (see `shared_types::motion`).
//!
//! The loop and the parameter thread hand events to a thread of their own through a bounded
//! channel that both only `try_send` to (allocation-free, no lock, never blocking: a full
//! channel drops the event and counts it); the thread polls it and publishes. Only the
//! estimator publishes: it decides the cycle every change takes effect at, and the
//! controller's decisions are the same by construction.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use arm_control::motion::{GoalEvent, Tracking};
use arm_stage::params::PARAM_NODE_PREFIX;
use crossbeam_channel::{bounded, Receiver, Sender, TrySendError};
use shared_types::motion::{open_motion_service, MotionEvent, MotionEventKind, NONE};
use shared_types::params::put_text;
use shared_types::SampleHeader;
use tracing::{info, warn};

/// How often the thread looks for events.
const POLL: Duration = Duration::from_millis(20);

/// Events the channel holds.
const DEPTH: usize = 256;

/// An event on its way to `arm/motion`.
#[derive(Debug)]
pub enum EventMsg {
    /// From the loop: what the goals' watch saw at cycle `k`, on the motion in force.
    Goal {
        /// The cycle.
        k: u64,
        /// Its plant time [s].
        t_s: f64,
        /// What happened.
        event: GoalEvent,
        /// The motion in force (for the goal's span and text).
        tracking: Arc<Tracking>,
    },
    /// From the parameter thread: a live goal accepted (committed), refused or declined.
    Change {
        /// What happened.
        kind: MotionEventKind,
        /// The cycle it concerns (its cycle; for a refusal, the loop's then).
        cycle: u64,
        /// The change's epoch (0: none).
        epoch: u32,
        /// The goal's text, or the reason.
        text: String,
    },
}

/// The sending end, held by the task and its parameters.
#[derive(Debug, Clone)]
pub struct EventTx {
    tx: Sender<EventMsg>,
    lost: Arc<AtomicU64>,
    _thread: Arc<EventThread>,
}

impl EventTx {
    /// Hands `m` to the thread; a full channel drops it (counted). Allocation-free.
    #[inline]
    pub fn send(&self, m: EventMsg) {
        if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) = self.tx.try_send(m) {
            self.lost.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Events dropped because the channel was full.
    pub fn lost(&self) -> u64 {
        self.lost.load(Ordering::Relaxed)
    }
}

#[derive(Debug)]
struct EventThread {
    stop: Arc<AtomicBool>,
    handle: std::sync::Mutex<Option<JoinHandle<()>>>,
}

impl Drop for EventThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.handle.lock().ok().and_then(|mut h| h.take()) {
            let _ = h.join();
        }
    }
}

/// Starts the thread publishing on `domain`'s `arm/motion`.
pub fn spawn(domain: &str) -> anyhow::Result<EventTx> {
    let (tx, rx) = bounded(DEPTH);
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = bounded(1);
    let domain = domain.to_owned();
    let thread_stop = Arc::clone(&stop);
    let handle = std::thread::Builder::new()
        .name("estimator-motion".into())
        .spawn(move || run(&domain, &rx, &thread_stop, &ready_tx))?;
    ready_rx
        .recv()
        .unwrap_or_else(|_| Err("the motion event thread ended".into()))
        .map_err(anyhow::Error::msg)?;
    Ok(EventTx {
        tx,
        lost: Arc::new(AtomicU64::new(0)),
        _thread: Arc::new(EventThread {
            stop,
            handle: std::sync::Mutex::new(Some(handle)),
        }),
    })
}

fn run(
    domain: &str,
    rx: &Receiver<EventMsg>,
    stop: &AtomicBool,
    ready: &Sender<Result<(), String>>,
) {
    let opened = (|| {
        let (node, _) =
            arm_ipc::create_node(domain, &format!("{PARAM_NODE_PREFIX}-motion-estimator"))
                .map_err(|e| e.to_string())?;
        let service = open_motion_service(&node).map_err(|e| e.to_string())?;
        let publisher = service
            .publisher_builder()
            .create()
            .map_err(|e| format!("arm/motion publisher: {e:?}"))?;
        Ok::<_, String>((node, service, publisher))
    })();
    let (_node, _service, publisher) = match opened {
        Ok(o) => {
            let _ = ready.send(Ok(()));
            o
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    loop {
        let stopping = stop.load(Ordering::SeqCst);
        while let Ok(m) = rx.try_recv() {
            let e = sample_of(&m);
            log(&e);
            if let Err(err) = publisher.send_copy(e) {
                warn!("arm/motion: {err:?}");
            }
        }
        if stopping {
            return;
        }
        // Hands the history to subscribers that connected since (`arm-move status`).
        let _ =
            iceoryx2::port::update_connections::UpdateConnections::update_connections(&publisher);
        std::thread::sleep(POLL);
    }
}

/// The wire sample of one event.
pub fn sample_of(m: &EventMsg) -> MotionEvent {
    let mut e = MotionEvent::default();
    match m {
        EventMsg::Goal {
            k,
            t_s,
            event,
            tracking,
        } => {
            let (kind, goal, joint, error) = match *event {
                GoalEvent::Started { goal } => (MotionEventKind::Started, goal, None, 0.0),
                GoalEvent::Preempted { goal, .. } => (MotionEventKind::Preempted, goal, None, 0.0),
                GoalEvent::Succeeded { goal } => (MotionEventKind::Succeeded, goal, None, 0.0),
                GoalEvent::GoalToleranceMissed { goal, joint, error } => (
                    MotionEventKind::GoalToleranceMissed,
                    goal,
                    Some(joint),
                    error,
                ),
                GoalEvent::Aborted { goal, joint, error } => {
                    (MotionEventKind::Aborted, goal, Some(joint), error)
                }
            };
            e.header = SampleHeader::new(tracking.trajectory().n() as u32, *k);
            e.sim_time_s = *t_s;
            e.kind = kind as u32;
            e.goal = goal as u32;
            e.joint = joint.map_or(NONE, |j| j as u32);
            e.error_rad = error;
            if let Some(g) = tracking.goal(goal) {
                e.start_s = g.planned.start;
                e.end_s = g.planned.end;
            }
            let detail = match *event {
                GoalEvent::Preempted { by, .. } => format!("by goal {by}"),
                GoalEvent::Aborted { joint, error, .. } => format!(
                    "joint {joint} was {error:.4} rad off its reference (path tolerance {}); \
                     the arm holds where it was, under control",
                    tracking.limits().path_tolerance[joint]
                ),
                GoalEvent::GoalToleranceMissed { joint, error, .. } => format!(
                    "joint {joint} was {error:.4} rad from the goal at the end of the goal \
                     time (tolerance {})",
                    tracking.limits().goal_tolerance[joint]
                ),
                _ => String::new(),
            };
            put_text(&mut e.text, &detail);
        }
        EventMsg::Change {
            kind,
            cycle,
            epoch,
            text,
        } => {
            e.header = SampleHeader::new(0, *cycle);
            e.header.param_epoch = *epoch;
            e.kind = *kind as u32;
            put_text(&mut e.text, text);
        }
    }
    e
}

fn log(e: &MotionEvent) {
    let kind = MotionEventKind::from_u32(e.kind).map_or("?", MotionEventKind::as_str);
    let text = shared_types::params::text(&e.text);
    if e.goal == NONE {
        info!(cycle = e.header.seq, "motion: {kind}: {text}");
    } else {
        info!(
            cycle = e.header.seq,
            goal = e.goal,
            "motion: goal {} {kind} {text}",
            e.goal
        );
    }
}
