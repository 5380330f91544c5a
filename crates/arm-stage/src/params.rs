//! Live parameters of a stage (see `shared_types::params` for the protocol).
//!
//! Three parts:
//! - [`ParamSet`]: what a stage can change, validated and designed off the loop (the stage
//!   crates implement it on their scenario and design);
//! - the server thread ([`ParamServer::spawn`]): answers `arm/params` requests, prepares
//!   changes, hands committed ones to the loop and, once the loop applied one, records it
//!   (summary, log, `arm/params/changes`) and drops what the loop swapped out;
//! - [`LoopSide`]: the loop's end. Once per cycle it looks for a due change
//!   (`try_recv` on a bounded crossbeam channel: two atomic loads when there is none) and
//!   publishes the cycle it computed in an atomic.
//!
//! The thread never shares a lock with the loop: the channels are only ever polled
//! (`try_recv` / `try_send`, so no waker is registered and no mutex is touched), and the
//! status is plain atomics. It runs at normal priority on the loop's core, so the real-time
//! loop preempts it whenever a sample arrives, and it sleeps on the event service
//! `arm/params/wake`, which a client notifies after each request, for at most [`IDLE`],
//! instead of polling, which cost each stage a measurable share of a core.
//! What the loop swaps in was allocated here; what it swaps out is sent back here to be
//! dropped, so the cycle neither allocates nor frees.
//!
//! [`ParamClient`] is the other side, used by `arm-param` and the launcher's change script.

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use arm_schema::{ParamChangeRecord, RefusedChangeRecord, Role, UnappliedChangeRecord};
use crossbeam_channel::{bounded, Receiver, Sender};
use iceoryx2::prelude::Node;
use shared_types::params::{
    open_param_changes_service, open_params_service, open_params_wake_service, put_text, status,
    text, ParamChange, ParamOp, ParamRequest, ParamResponse, NEXT_CYCLE, PARAM_TEXT_LEN,
    ROLE_CONTROLLER, ROLE_ESTIMATOR,
};
use shared_types::{Ipc, SampleHeader, CONTRACT_VERSION};
use tracing::{info, warn};

use arm_ipc::create_node;

/// Every node of the live-parameter machinery (the stages' servers, `arm-param`, the
/// launcher's script) has a name starting with this, so that tools listing a domain's
/// processes can leave them out (a server's node shares its stage's pid).
pub const PARAM_NODE_PREFIX: &str = "arm-param";

/// Longest sleep of the server thread: it records what the loop applied and notices its
/// stop at least this often.
pub const IDLE: Duration = Duration::from_millis(100);

/// How often a client looks for answers.
const CLIENT_POLL: Duration = Duration::from_micros(200);

/// A prepared change nobody committed for this long is dropped (its client died).
const PREPARED_TIMEOUT: Duration = Duration::from_secs(10);

/// Committed changes a stage may have waiting (a `--param-script` may hold at most this many).
pub const SCHEDULE_DEPTH: usize = 16;

/// What a stage can change while its loop runs. Implementations validate as the config file
/// is validated and build what the loop swaps in; all of it runs off the loop.
pub trait ParamSet: Send + 'static {
    /// What the loop swaps in ([`crate::Stage::retune`]); it gets the old state back.
    type Tuning: Send + 'static;
    /// The current values, `name = value` per line.
    fn listing(&self) -> String;
    /// `name = value` taking effect at cycle `at_cycle`, applied to these values: the values
    /// after it and what the loop swaps in, or why it is refused.
    fn prepare(&self, name: &str, value: &str, at_cycle: u64) -> Result<Prepared<Self>, String>
    where
        Self: Sized;

    /// A client's `name = value` was refused with `why` while the loop was at `cycle` (for
    /// the stage's own record of refusals; chain checks of waiting changes do not call it).
    fn refused(&self, name: &str, value: &str, cycle: Option<u64>, why: &str) {
        let _ = (name, value, cycle, why);
    }

    /// `name = value` was committed as `epoch`, to take effect at `at_cycle`.
    fn committed(&self, epoch: u32, at_cycle: u64, name: &str, value: &str) {
        let _ = (epoch, at_cycle, name, value);
    }

    /// The loop declined `name = value` (`epoch`) at `cycle` with `why`
    /// ([`crate::Stage::retune`]); these values stay in force.
    fn declined(&self, epoch: u32, cycle: u64, name: &str, value: &str, why: &str) {
        let _ = (epoch, cycle, name, value, why);
    }
}

/// The live parameters of a stage that has none (a pass-through filter): every change is
/// refused with that reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NoParams;

impl ParamSet for NoParams {
    type Tuning = ();

    fn listing(&self) -> String {
        String::new()
    }

    fn prepare(&self, name: &str, _value: &str, _at: u64) -> Result<Prepared<Self>, String> {
        Err(format!("{name}: this stage has no live parameters"))
    }
}

/// An accepted change, not yet committed.
#[derive(Debug)]
pub struct Prepared<P: ParamSet> {
    /// The values with the change.
    pub next: P,
    /// What the loop swaps in.
    pub tuning: P::Tuning,
    /// The parameter.
    pub name: String,
    /// Its value before.
    pub previous: String,
    /// Its new value.
    pub value: String,
    /// Anything the user should know (a gain below the paper's bound, say), or empty.
    pub notes: String,
    /// Valid only at its own cycle (a goal planned from the reference there): refused once
    /// that cycle has passed, declined by the loop if it arrives later.
    pub exact_cycle: bool,
}

/// A committed change on its way to the loop.
#[derive(Debug)]
pub struct Scheduled<T> {
    /// Its epoch.
    pub epoch: u32,
    /// The first cycle it may take effect at (a cycle already passed: the next).
    pub at_cycle: u64,
    /// The epoch it was built on: the loop applies it only while that one is in effect, so
    /// that what it swaps in always holds every change before it in cycle order.
    pub base: u32,
    /// Which build of the change this is (a change is rebuilt when one is scheduled before it).
    ticket: u64,
    /// Valid only at `at_cycle` ([`Prepared::exact_cycle`]).
    pub exact_cycle: bool,
    /// What the loop swaps in; after the swap it holds what was swapped out.
    pub tuning: T,
}

/// What the thread sends the loop.
#[derive(Debug)]
enum ToLoop<T> {
    /// A new change.
    Insert(Scheduled<T>),
    /// A change rebuilt on a new base (same epoch), replacing the one the loop holds.
    Replace(Scheduled<T>),
    /// Forget the change of this epoch.
    Cancel(u32),
}

/// What the loop sends back to the server thread.
#[derive(Debug)]
enum FromLoop<T> {
    /// A change took effect (or, `declined` saying why, the loop kept what it had and only
    /// its epoch moved on); `_old` is what the loop swapped out, dropped by the thread.
    Applied {
        epoch: u32,
        ticket: u64,
        cycle: u64,
        sim_time_s: f64,
        declined: Option<&'static str>,
        _old: T,
    },
    /// A build the loop no longer holds (replaced, cancelled, or its change applied already).
    Dropped { ticket: u64, _tuning: T },
}

/// What the loop publishes for the thread (plain atomics, written once per cycle).
#[derive(Debug)]
struct LoopStatus {
    cycle: AtomicU64,
    epoch: AtomicU32,
    applied_cycle: AtomicU64,
    /// The last epoch the loop declined (0: none).
    declined_epoch: AtomicU32,
}

/// The loop's end of a stage's live parameters.
#[derive(Debug)]
pub struct LoopSide<T> {
    schedule: Receiver<ToLoop<T>>,
    back: Sender<FromLoop<T>>,
    /// Committed changes, ordered by (cycle, epoch); fixed capacity, filled from the front.
    queue: [Option<Scheduled<T>>; SCHEDULE_DEPTH],
    len: usize,
    status: Arc<LoopStatus>,
    epoch: u32,
    /// Upstream epochs this stage had no change for (a controller joining a changed run).
    unknown_epochs: u64,
    last_unknown: u32,
}

impl<T> LoopSide<T> {
    fn new(
        schedule: Receiver<ToLoop<T>>,
        back: Sender<FromLoop<T>>,
        status: Arc<LoopStatus>,
    ) -> Self {
        Self {
            schedule,
            back,
            queue: std::array::from_fn(|_| None),
            len: 0,
            status,
            epoch: 0,
            unknown_epochs: 0,
            last_unknown: 0,
        }
    }

    /// The epoch in effect.
    pub fn epoch(&self) -> u32 {
        self.epoch
    }

    /// Times the upstream stage's epoch was ahead of every change this stage had.
    pub fn unknown_epochs(&self) -> u64 {
        self.unknown_epochs
    }

    fn give_back(&self, s: Scheduled<T>) {
        // The channel holds more than can be outstanding; were it full, the build would be
        // dropped here, which frees but does not allocate.
        let _ = self.back.try_send(FromLoop::Dropped {
            ticket: s.ticket,
            _tuning: s.tuning,
        });
    }

    fn position(&self, epoch: u32) -> Option<usize> {
        self.queue[..self.len]
            .iter()
            .position(|s| s.as_ref().is_some_and(|s| s.epoch == epoch))
    }

    fn remove(&mut self, i: usize) -> Option<Scheduled<T>> {
        let s = self.queue[i].take();
        self.queue[i..self.len].rotate_left(1);
        self.len -= 1;
        s
    }

    /// Takes what the thread sent: inserts in (cycle, epoch) order, replaces, cancels.
    /// Allocation-free: the queue is an array, the channel's slots exist already.
    fn drain(&mut self) {
        while let Ok(m) = self.schedule.try_recv() {
            match m {
                ToLoop::Insert(s) => {
                    if self.len == SCHEDULE_DEPTH {
                        // The thread never sends more than fit; refuse rather than lose one.
                        self.give_back(s);
                        continue;
                    }
                    let key = (s.at_cycle, s.epoch);
                    let at = self.queue[..self.len]
                        .iter()
                        .position(|q| q.as_ref().is_some_and(|q| (q.at_cycle, q.epoch) > key))
                        .unwrap_or(self.len);
                    self.queue[at..=self.len].rotate_right(1);
                    self.queue[at] = Some(s);
                    self.len += 1;
                }
                ToLoop::Replace(s) => match self.position(s.epoch) {
                    Some(i) => {
                        if let Some(old) = self.queue[i].replace(s) {
                            self.give_back(old);
                        }
                    }
                    None => self.give_back(s),
                },
                ToLoop::Cancel(epoch) => {
                    if let Some(old) = self.position(epoch).and_then(|i| self.remove(i)) {
                        self.give_back(old);
                    }
                }
            }
        }
    }

    /// The next change due at input `k`: by cycle (`upstream_epoch` `None`, the estimator:
    /// the earliest change whose cycle came, whatever order they were committed in) or when
    /// the upstream stage's samples carry its epoch (the controller). Take it, swap it in,
    /// then call [`Self::applied`].
    #[inline]
    pub fn due(&mut self, k: u64, upstream_epoch: Option<u32>) -> Option<Scheduled<T>> {
        self.drain();
        let at = match upstream_epoch {
            None => self.queue[0]
                .as_ref()
                .is_some_and(|s| s.at_cycle <= k && s.base == self.epoch)
                .then_some(0),
            Some(up) if up == self.epoch => None,
            Some(up) => match self.position(up) {
                Some(i) => self.queue[i]
                    .as_ref()
                    .is_some_and(|s| s.base == self.epoch)
                    .then_some(i),
                None => {
                    if up != self.last_unknown {
                        self.last_unknown = up;
                        self.unknown_epochs += 1;
                        warn!(
                            seq = k,
                            upstream = up,
                            mine = self.epoch,
                            "the upstream stage runs parameter epoch {up}, this stage has no \
                             such change (it joined a run whose parameters were changed): its \
                             values are those it started with"
                        );
                    }
                    None
                }
            },
        };
        at.and_then(|i| self.remove(i))
    }

    /// `s` took effect at cycle `k` (driver time `sim_time_s`); `s.tuning` now holds the old
    /// state, which goes back to the thread to be dropped there. `declined`: the stage kept
    /// its state instead, for that reason; the epoch moves on all the same, so that the
    /// changes after it (built on this epoch) still apply in order.
    pub fn applied(
        &mut self,
        s: Scheduled<T>,
        k: u64,
        sim_time_s: f64,
        declined: Option<&'static str>,
    ) {
        self.epoch = s.epoch;
        self.status.epoch.store(s.epoch, Ordering::Relaxed);
        self.status.applied_cycle.store(k, Ordering::Relaxed);
        if declined.is_some() {
            self.status.declined_epoch.store(s.epoch, Ordering::Relaxed);
        }
        let _ = self.back.try_send(FromLoop::Applied {
            epoch: s.epoch,
            ticket: s.ticket,
            cycle: k,
            sim_time_s,
            declined,
            _old: s.tuning,
        });
    }

    /// Cycle `k` was computed.
    #[inline]
    pub fn cycle_done(&self, k: u64) {
        self.status.cycle.store(k, Ordering::Relaxed);
    }
}

/// The server thread of a stage's live parameters.
#[derive(Debug)]
pub struct ParamServer {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
    records: Arc<Mutex<Records>>,
}

/// What the thread hands to the summary.
#[derive(Debug, Default, Clone)]
struct Records {
    /// Changes applied, in order.
    applied: Vec<ParamChangeRecord>,
    /// Changes dropped after their commit (a change scheduled before them made them invalid).
    dropped: Vec<UnappliedChangeRecord>,
    /// Changes committed and waiting, as of the thread's last round.
    waiting: Vec<UnappliedChangeRecord>,
    /// Clients' changes refused at their `Prepare`.
    refused: Vec<RefusedChangeRecord>,
}

/// What a stage's parameter thread recorded over a run.
#[derive(Debug, Default, Clone)]
pub struct ParamRecords {
    /// Changes applied, in order.
    pub applied: Vec<ParamChangeRecord>,
    /// Changes committed but not applied (dropped ones first, then those still waiting).
    pub unapplied: Vec<UnappliedChangeRecord>,
    /// Clients' changes refused at their `Prepare`.
    pub refused: Vec<RefusedChangeRecord>,
}

/// The server could not start.
#[derive(Debug, thiserror::Error)]
pub enum ParamServerError {
    /// Its node.
    #[error("creating the parameter node: {0}")]
    Node(#[from] arm_ipc::NodeSetupError),
    /// Its services or ports.
    #[error("opening arm/params: {0}")]
    Service(String),
    /// Its thread.
    #[error("starting the parameter thread: {0}")]
    Thread(#[from] std::io::Error),
}

/// Messages the schedule channel holds: every change of a full queue replaced at once, and
/// as many again in flight.
const CHANNEL_DEPTH: usize = 4 * SCHEDULE_DEPTH;

impl ParamServer {
    /// Starts the server of `role` with the values `params` on `domain`; returns it and the
    /// loop's end. The estimator also announces applied changes on `arm/params/changes`.
    /// Waits until the server is listening, so a client started after the stage finds it.
    pub fn spawn<P: ParamSet>(
        domain: &str,
        role: Role,
        params: P,
    ) -> Result<(Self, LoopSide<P::Tuning>), ParamServerError> {
        let (sched_tx, sched_rx) = bounded(CHANNEL_DEPTH);
        let (back_tx, back_rx) = bounded(CHANNEL_DEPTH);
        let status = Arc::new(LoopStatus {
            cycle: AtomicU64::new(NEXT_CYCLE),
            epoch: AtomicU32::new(0),
            applied_cycle: AtomicU64::new(0),
            declined_epoch: AtomicU32::new(0),
        });
        let stop = Arc::new(AtomicBool::new(false));
        let records = Arc::new(Mutex::new(Records::default()));
        let (ready_tx, ready_rx) = bounded(1);
        let thread = Thread {
            role,
            in_force: params,
            in_force_epoch: 0,
            schedule: sched_tx,
            back: back_rx,
            status: Arc::clone(&status),
            stop: Arc::clone(&stop),
            records: Arc::clone(&records),
            outstanding: None,
            plan: Vec::new(),
            retired: Vec::new(),
            next_epoch: 1,
            next_ticket: 1,
            last_declined: None,
        };
        let domain = domain.to_owned();
        let handle = std::thread::Builder::new()
            .name(format!("{}-params", role.as_str()))
            .spawn(move || thread.run(&domain, &ready_tx))?;
        let ready: Result<(), String> = ready_rx
            .recv()
            .unwrap_or_else(|_| Err("the parameter thread ended".into()));
        let server = Self {
            stop,
            handle: Some(handle),
            records,
        };
        ready.map_err(ParamServerError::Service)?;
        Ok((server, LoopSide::new(sched_rx, back_tx, status)))
    }

    /// Stops the thread (after it recorded what the loop applied) and returns the changes
    /// applied, in order.
    pub fn finish(self) -> Vec<ParamChangeRecord> {
        self.finish_with_unapplied().0
    }

    /// [`Self::finish`], and the changes committed but not applied (dropped ones first, then
    /// those still waiting for their cycle).
    pub fn finish_with_unapplied(self) -> (Vec<ParamChangeRecord>, Vec<UnappliedChangeRecord>) {
        let r = self.finish_all();
        (r.applied, r.unapplied)
    }

    /// Stops the thread and returns everything it recorded.
    pub fn finish_all(mut self) -> ParamRecords {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
        let r = self.records.lock().map(|r| r.clone()).unwrap_or_default();
        let mut unapplied = r.dropped;
        unapplied.extend(r.waiting);
        ParamRecords {
            applied: r.applied,
            unapplied,
            refused: r.refused,
        }
    }
}

impl Drop for ParamServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// A committed change not applied yet, as the thread plans it.
struct Planned<P> {
    epoch: u32,
    at_cycle: u64,
    name: String,
    value: String,
    previous: String,
    /// The epoch it is built on.
    base: u32,
    /// The build the loop holds.
    ticket: u64,
    /// Valid only at its cycle.
    exact_cycle: bool,
    /// The values after it.
    params: P,
}

/// A build the loop may still apply although it was replaced (the thread cannot know until
/// the loop answers): what it would put in force.
struct Retired<P> {
    ticket: u64,
    previous: String,
    params: P,
}

/// A prepared change waiting for its commit.
struct Outstanding<P: ParamSet> {
    epoch: u32,
    at_cycle: u64,
    prepared: Prepared<P>,
    since: Instant,
}

struct Thread<P: ParamSet> {
    role: Role,
    /// The values the loop runs (after the last change it applied).
    in_force: P,
    in_force_epoch: u32,
    schedule: Sender<ToLoop<P::Tuning>>,
    back: Receiver<FromLoop<P::Tuning>>,
    status: Arc<LoopStatus>,
    stop: Arc<AtomicBool>,
    records: Arc<Mutex<Records>>,
    outstanding: Option<Outstanding<P>>,
    /// Committed changes the loop has not applied, in the loop's order (cycle, epoch).
    plan: Vec<Planned<P>>,
    retired: Vec<Retired<P>>,
    next_epoch: u32,
    next_ticket: u64,
    /// The listing's line on the last change the loop declined.
    last_declined: Option<String>,
}

fn role_code(role: Role) -> u32 {
    match role {
        Role::Estimator => ROLE_ESTIMATOR,
        Role::Controller => ROLE_CONTROLLER,
        // Neither answers as a stage of the paper's loop (clients ignore role 0).
        Role::Driver | Role::Stage => 0,
    }
}

impl<P: ParamSet> Thread<P> {
    fn run(mut self, domain: &str, ready: &Sender<Result<(), String>>) {
        let opened = (|| {
            let (node, _) = create_node(
                domain,
                &format!("{PARAM_NODE_PREFIX}s-{}", self.role.as_str()),
            )
            .map_err(|e| e.to_string())?;
            let service = open_params_service(&node).map_err(|e| e.to_string())?;
            let server = service
                .server_builder()
                .create()
                .map_err(|e| format!("{e:?}"))?;
            let listener = open_params_wake_service(&node)
                .map_err(|e| e.to_string())?
                .listener_builder()
                .create()
                .map_err(|e| format!("arm/params/wake listener: {e:?}"))?;
            let publisher = if self.role == Role::Estimator {
                let changes = open_param_changes_service(&node).map_err(|e| e.to_string())?;
                Some(
                    changes
                        .publisher_builder()
                        .create()
                        .map_err(|e| format!("{e:?}"))?,
                )
            } else {
                None
            };
            Ok::<_, String>((node, service, server, listener, publisher))
        })();
        let (_node, _service, server, listener, publisher) = match opened {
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
            let stopping = self.stop.load(Ordering::SeqCst);
            self.record_applied(publisher.as_ref());
            self.publish_waiting();
            if stopping {
                return;
            }
            while let Ok(Some(req)) = server.receive() {
                let resp = self.answer(&req);
                if let Err(e) = req.send_copy(resp) {
                    warn!("arm/params: cannot answer a request: {e:?}");
                }
            }
            if let Some(o) = &self.outstanding {
                if o.since.elapsed() > PREPARED_TIMEOUT {
                    warn!(
                        "prepared parameter change {} was never committed: dropped",
                        o.epoch
                    );
                    self.outstanding = None;
                }
            }
            if listener.timed_wait(|_| {}, IDLE).is_err() {
                // Never seen; without the listener, fall back to polling at that pace.
                std::thread::sleep(IDLE);
            }
        }
    }

    /// The waiting changes, for the summary.
    fn publish_waiting(&self) {
        if let Ok(mut r) = self.records.lock() {
            r.waiting = self
                .plan
                .iter()
                .map(|p| UnappliedChangeRecord {
                    epoch: p.epoch,
                    at_cycle: p.at_cycle,
                    name: p.name.clone(),
                    value: p.value.clone(),
                    reason: "its cycle was not reached".into(),
                })
                .collect();
        }
    }

    fn record_applied(
        &mut self,
        publisher: Option<&iceoryx2::port::publisher::Publisher<Ipc, ParamChange, ()>>,
    ) {
        let mut out_of_plan = false;
        while let Ok(msg) = self.back.try_recv() {
            let (epoch, ticket, cycle, sim_time_s, declined) = match msg {
                FromLoop::Dropped { ticket, .. } => {
                    self.retired.retain(|r| r.ticket != ticket);
                    continue;
                }
                FromLoop::Applied {
                    epoch,
                    ticket,
                    cycle,
                    sim_time_s,
                    declined,
                    ..
                } => (epoch, ticket, cycle, sim_time_s, declined),
            };
            let Some(i) = self.plan.iter().position(|m| m.epoch == epoch) else {
                continue;
            };
            out_of_plan |= i != 0;
            let m = self.plan.remove(i);
            if let Some(why) = declined {
                self.record_declined(m, cycle, why);
                out_of_plan = true;
                continue;
            }
            let (previous, params) = if m.ticket == ticket {
                (m.previous, m.params)
            } else if let Some(j) = self.retired.iter().position(|r| r.ticket == ticket) {
                // An older build took effect before its replacement reached the loop.
                out_of_plan = true;
                let r = self.retired.remove(j);
                (r.previous, r.params)
            } else {
                (m.previous, m.params)
            };
            self.in_force = params;
            self.in_force_epoch = epoch;
            info!(
                epoch,
                cycle, "{} = {} (was {previous}) in effect from cycle {cycle}", m.name, m.value,
            );
            if let Some(p) = publisher {
                let mut c = ParamChange {
                    header: SampleHeader::new(0, cycle),
                    sim_time_s,
                    ..ParamChange::default()
                };
                c.header.param_epoch = epoch;
                put_text(&mut c.name, &m.name);
                put_text(&mut c.value, &m.value);
                put_text(&mut c.previous, &previous);
                if let Err(e) = p.send_copy(c) {
                    warn!("arm/params/changes: {e:?}");
                }
            }
            if let Ok(mut r) = self.records.lock() {
                r.applied.push(ParamChangeRecord {
                    epoch,
                    cycle,
                    sim_time_s,
                    name: m.name,
                    value: m.value,
                    previous,
                });
            }
        }
        if out_of_plan {
            self.resync();
        }
    }

    /// The loop declined `m` at `cycle`: the values in force stay, its epoch is the base of
    /// what follows, and every change planned on top of it is rebuilt on those values.
    fn record_declined(&mut self, m: Planned<P>, cycle: u64, why: &str) {
        self.in_force_epoch = m.epoch;
        for later in &mut self.plan {
            if later.base == m.epoch {
                later.base = STALE_BASE;
            }
        }
        warn!(
            epoch = m.epoch,
            cycle, "{} = {} declined by the loop at cycle {cycle}: {why}", m.name, m.value
        );
        self.in_force
            .declined(m.epoch, cycle, &m.name, &m.value, why);
        self.last_declined = Some(format!(
            "{DECLINED_TAG}{} at cycle {cycle}: {why}\n",
            m.epoch
        ));
        if let Ok(mut r) = self.records.lock() {
            r.dropped.push(UnappliedChangeRecord {
                epoch: m.epoch,
                at_cycle: m.at_cycle,
                name: m.name,
                value: m.value,
                reason: format!("declined by the loop at cycle {cycle}: {why}"),
            });
        }
    }

    /// Rebuilds every planned change whose base is no longer the change before it (one was
    /// scheduled before it, or the loop applied changes in another order than planned), and
    /// sends the rebuilds; a change that is no longer valid on its new base is cancelled and
    /// recorded as dropped.
    fn resync(&mut self) {
        let mut i = 0;
        while i < self.plan.len() {
            let base = if i == 0 {
                self.in_force_epoch
            } else {
                self.plan[i - 1].epoch
            };
            if self.plan[i].base == base {
                i += 1;
                continue;
            }
            let on = if i == 0 {
                &self.in_force
            } else {
                &self.plan[i - 1].params
            };
            let rebuilt = on.prepare(
                &self.plan[i].name,
                &self.plan[i].value,
                self.plan[i].at_cycle,
            );
            match rebuilt {
                Ok(p) => {
                    let ticket = self.next_ticket;
                    self.next_ticket += 1;
                    let m = &mut self.plan[i];
                    let s = Scheduled {
                        epoch: m.epoch,
                        at_cycle: m.at_cycle,
                        base,
                        ticket,
                        exact_cycle: m.exact_cycle,
                        tuning: p.tuning,
                    };
                    if self.schedule.try_send(ToLoop::Replace(s)).is_err() {
                        warn!(
                            "arm/params: the loop's schedule is full; rebuild of epoch {} lost",
                            m.epoch
                        );
                    }
                    let old_params = std::mem::replace(&mut m.params, p.next);
                    let old_previous = std::mem::replace(&mut m.previous, p.previous);
                    self.retired.push(Retired {
                        ticket: m.ticket,
                        previous: old_previous,
                        params: old_params,
                    });
                    m.ticket = ticket;
                    m.base = base;
                    i += 1;
                }
                Err(why) => {
                    let m = self.plan.remove(i);
                    let _ = self.schedule.try_send(ToLoop::Cancel(m.epoch));
                    warn!(
                        epoch = m.epoch,
                        "{} = {} scheduled for cycle {} dropped: a change before it made it \
                         invalid: {why}",
                        m.name,
                        m.value,
                        m.at_cycle
                    );
                    if let Ok(mut r) = self.records.lock() {
                        r.dropped.push(UnappliedChangeRecord {
                            epoch: m.epoch,
                            at_cycle: m.at_cycle,
                            name: m.name,
                            value: m.value,
                            reason: format!("a change before it made it invalid: {why}"),
                        });
                    }
                }
            }
        }
    }

    /// Where a change for `at_cycle` goes in the plan: after every change due at or before it.
    fn slot(&self, at_cycle: u64) -> usize {
        self.plan.partition_point(|m| m.at_cycle <= at_cycle)
    }

    /// The listing in force, the changes waiting (one `# pending:` line each) and the last
    /// change the loop declined.
    fn listing(&self) -> String {
        let mut out = self.in_force.listing();
        if let Some(d) = &self.last_declined {
            out.push_str(d);
        }
        for m in &self.plan {
            out.push_str(&format!(
                "# pending: {} = {} from cycle {} (epoch {})\n",
                m.name, m.value, m.at_cycle, m.epoch
            ));
        }
        out
    }

    fn answer(&mut self, req: &ParamRequest) -> ParamResponse {
        let mut r = ParamResponse {
            role: role_code(self.role),
            epoch: self.next_epoch - 1,
            applied_epoch: self.status.epoch.load(Ordering::Relaxed),
            applied_cycle: self.status.applied_cycle.load(Ordering::Relaxed),
            cycle: self.status.cycle.load(Ordering::Relaxed),
            declined_epoch: self.status.declined_epoch.load(Ordering::Relaxed),
            nonce: req.nonce,
            ..ParamResponse::default()
        };
        if req.contract_version != CONTRACT_VERSION {
            refuse(
                &mut r,
                &format!(
                    "the client speaks contract v{}, this stage v{CONTRACT_VERSION}; rebuild \
                     all arm tools from the same commit",
                    req.contract_version
                ),
            );
            return r;
        }
        if req.role != 0 && req.role != r.role {
            // Addressed to the other stage.
            return r;
        }
        match ParamOp::from_u32(req.op) {
            Some(ParamOp::Get) => self.answer_get(&mut r),
            Some(ParamOp::Prepare) => self.answer_prepare(req, &mut r),
            Some(ParamOp::Commit) => match self.outstanding.take() {
                Some(o) if o.epoch == req.epoch => {
                    if let Err(why) = self.commit(o) {
                        refuse(&mut r, &why);
                        return r;
                    }
                    r.epoch = req.epoch;
                }
                other => {
                    self.outstanding = other;
                    refuse(&mut r, &format!("no prepared change {}", req.epoch));
                }
            },
            Some(ParamOp::Abort) => {
                if self
                    .outstanding
                    .as_ref()
                    .is_some_and(|o| o.epoch == req.epoch)
                {
                    self.outstanding = None;
                }
            }
            None => refuse(&mut r, &format!("unknown request {}", req.op)),
        }
        r
    }

    /// A `Get`: the listing, cut on a line boundary (and saying so) if it does not fit.
    fn answer_get(&self, r: &mut ParamResponse) {
        let text = self.listing();
        if !put_text(&mut r.text, &text) {
            // Cut: say so on the last line that fits.
            let keep = PARAM_TEXT_LEN.saturating_sub(40);
            let mut cut = keep.min(text.len());
            while !text.is_char_boundary(cut) {
                cut -= 1;
            }
            let head = text[..cut].rsplit_once('\n').map_or("", |(h, _)| h);
            put_text(
                &mut r.text,
                &format!("{head}\n# (more pending changes not shown)\n"),
            );
        }
    }

    /// A `Prepare`: refused while another change is outstanding, else prepared and held
    /// until its `Commit` or `Abort`.
    fn answer_prepare(&mut self, req: &ParamRequest, r: &mut ParamResponse) {
        if let Some(o) = &self.outstanding {
            refuse(
                r,
                &format!(
                    "another change (epoch {}) is being made; try again",
                    o.epoch
                ),
            );
            return;
        }
        let (name, value) = (text(&req.name), text(&req.value));
        match self.prepare(&name, &value, req.at_cycle) {
            Ok(p) if p.exact_cycle && self.passed(req.at_cycle) => {
                let why = format!(
                    "its cycle {} has passed (the loop is at {}): give it a later one",
                    req.at_cycle,
                    self.status.cycle.load(Ordering::Relaxed)
                );
                self.record_refused(&name, &value, &why);
                refuse(r, &why);
            }
            Ok(p) => {
                r.epoch = self.next_epoch;
                let mut msg = format!("{} = {} (was {})", p.name, p.value, p.previous);
                if !p.notes.is_empty() {
                    msg.push_str("; ");
                    msg.push_str(&p.notes);
                }
                put_text(&mut r.text, &msg);
                self.outstanding = Some(Outstanding {
                    epoch: self.next_epoch,
                    at_cycle: req.at_cycle,
                    prepared: p,
                    since: Instant::now(),
                });
            }
            Err(why) => {
                self.record_refused(&name, &value, &why);
                refuse(r, &why);
            }
        }
    }

    /// Whether the loop computed cycle `at` already.
    fn passed(&self, at: u64) -> bool {
        let now = self.status.cycle.load(Ordering::Relaxed);
        now != NEXT_CYCLE && now >= at
    }

    fn record_refused(&self, name: &str, value: &str, why: &str) {
        let now = self.status.cycle.load(Ordering::Relaxed);
        let cycle = (now != NEXT_CYCLE).then_some(now);
        self.in_force.refused(name, value, cycle, why);
        if let Ok(mut r) = self.records.lock() {
            r.refused.push(RefusedChangeRecord {
                cycle,
                name: name.to_owned(),
                value: value.to_owned(),
                reason: why.to_owned(),
            });
        }
    }

    /// `name = value` from `at_cycle` on: prepared on the values in force at that cycle (the
    /// changes planned before it included), and every change planned after it checked on top
    /// of it, so that a commit cannot make a waiting change invalid.
    fn prepare(&self, name: &str, value: &str, at_cycle: u64) -> Result<Prepared<P>, String> {
        if at_cycle == NEXT_CYCLE {
            return Err(format!(
                "at_cycle {NEXT_CYCLE} is reserved; give a cycle below it (the client resolves \
                 \"the next cycle\" to a number)"
            ));
        }
        if self.plan.len() >= SCHEDULE_DEPTH {
            return Err(format!(
                "{SCHEDULE_DEPTH} changes are already waiting for their cycle (the most a stage \
                 holds); wait until one took effect"
            ));
        }
        let at = self.slot(at_cycle);
        let on = if at == 0 {
            &self.in_force
        } else {
            &self.plan[at - 1].params
        };
        let p = on.prepare(name, value, at_cycle)?;
        let mut chain = None::<P>;
        for m in &self.plan[at..] {
            let base = chain.as_ref().unwrap_or(&p.next);
            match base.prepare(&m.name, &m.value, m.at_cycle) {
                Ok(next) => chain = Some(next.next),
                Err(why) => {
                    return Err(format!(
                        "it would make the change waiting for cycle {} ({} = {}, epoch {}) \
                         invalid: {why}",
                        m.at_cycle, m.name, m.value, m.epoch
                    ))
                }
            }
        }
        Ok(p)
    }

    /// Sends a prepared change to the loop in its place of the plan, and rebuilds the ones
    /// after it.
    fn commit(&mut self, o: Outstanding<P>) -> Result<(), String> {
        if o.prepared.exact_cycle && self.passed(o.at_cycle) {
            return Err(format!(
                "its cycle {} passed before the commit (the loop is at {}): give it a later one",
                o.at_cycle,
                self.status.cycle.load(Ordering::Relaxed)
            ));
        }
        let at = self.slot(o.at_cycle);
        // The new change and a rebuild of each one after it.
        let needed = 1 + self.plan.len() - at;
        if CHANNEL_DEPTH - self.schedule.len() < needed {
            return Err("the loop is not taking changes (its schedule is full)".into());
        }
        let base = if at == 0 {
            self.in_force_epoch
        } else {
            self.plan[at - 1].epoch
        };
        let ticket = self.next_ticket;
        self.next_ticket += 1;
        let Prepared {
            next,
            tuning,
            name,
            previous,
            value,
            exact_cycle,
            ..
        } = o.prepared;
        let s = Scheduled {
            epoch: o.epoch,
            at_cycle: o.at_cycle,
            base,
            ticket,
            exact_cycle,
            tuning,
        };
        if self.schedule.try_send(ToLoop::Insert(s)).is_err() {
            return Err("too many changes waiting for their cycle".into());
        }
        self.in_force.committed(o.epoch, o.at_cycle, &name, &value);
        self.plan.insert(
            at,
            Planned {
                epoch: o.epoch,
                at_cycle: o.at_cycle,
                name,
                value,
                previous,
                base,
                ticket,
                exact_cycle,
                params: next,
            },
        );
        self.next_epoch += 1;
        self.resync();
        self.publish_waiting();
        Ok(())
    }
}

/// One stage's answer, decoded.
#[derive(Debug, Clone, PartialEq)]
pub struct Answer {
    /// Who answered.
    pub role: Role,
    /// Accepted.
    pub ok: bool,
    /// The change's epoch (`Prepare`), else the last prepared one.
    pub epoch: u32,
    /// The epoch in effect on its loop.
    pub applied_epoch: u32,
    /// The cycle that epoch took effect at.
    pub applied_cycle: u64,
    /// The last epoch its loop declined (0: none).
    pub declined_epoch: u32,
    /// Its loop's last cycle (`None`: none yet).
    pub cycle: Option<u64>,
    /// The listing, a change's description, or the reason of a refusal.
    pub text: String,
}

impl Answer {
    fn of(r: &ParamResponse) -> Option<Self> {
        let role = match r.role {
            ROLE_ESTIMATOR => Role::Estimator,
            ROLE_CONTROLLER => Role::Controller,
            _ => return None,
        };
        Some(Self {
            role,
            ok: r.status == status::OK,
            epoch: r.epoch,
            applied_epoch: r.applied_epoch,
            applied_cycle: r.applied_cycle,
            declined_epoch: r.declined_epoch,
            cycle: (r.cycle != NEXT_CYCLE).then_some(r.cycle),
            text: text(&r.text),
        })
    }
}

/// Why a client request failed.
#[derive(Debug, thiserror::Error)]
pub enum ParamClientError {
    /// Node or service.
    #[error("{0}")]
    Setup(String),
    /// Not both stages answered.
    #[error("{0}")]
    NoAnswer(String),
    /// A stage refused.
    #[error("{0}")]
    Refused(String),
}

/// What [`ParamClient::set`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct SetOutcome {
    /// The change's epoch.
    pub epoch: u32,
    /// `name = value (was …)` and any notes.
    pub description: String,
    /// The cycle it took effect at on both stages (`None`: it is scheduled for a cycle not
    /// reached yet, or the loop is not running).
    pub cycle: Option<u64>,
}

/// A client of `arm/params`: what `arm-param` and the launcher's change script use.
pub struct ParamClient {
    _node: Node<Ipc>,
    client: iceoryx2::port::client::Client<Ipc, ParamRequest, (), ParamResponse, ()>,
    wake: iceoryx2::port::notifier::Notifier<Ipc>,
    timeout: Duration,
    /// The next request's [`ParamRequest::nonce`]: unique to this client (its pid and start
    /// time in the high bits), counting per request.
    nonce: AtomicU64,
}

impl std::fmt::Debug for ParamClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ParamClient").finish_non_exhaustive()
    }
}

/// A planned change's base after the change it was built on was declined: rebuilt on the
/// values in force by the next resync (no epoch is this).
const STALE_BASE: u32 = u32::MAX;

/// How the listing starts its line on a declined change (`# declined: epoch 3 at …`).
const DECLINED_TAG: &str = "# declined: epoch ";

/// Both stages that hold live parameters.
const STAGES: [Role; 2] = [Role::Estimator, Role::Controller];

impl ParamClient {
    /// A client on `domain`; each request waits up to `timeout` for the stages' answers.
    pub fn open(
        domain: &str,
        node_name: &str,
        timeout: Duration,
    ) -> Result<Self, ParamClientError> {
        let (node, _) =
            create_node(domain, node_name).map_err(|e| ParamClientError::Setup(e.to_string()))?;
        let service =
            open_params_service(&node).map_err(|e| ParamClientError::Setup(e.to_string()))?;
        let client = service
            .client_builder()
            .create()
            .map_err(|e| ParamClientError::Setup(format!("arm/params client: {e:?}")))?;
        let wake = open_params_wake_service(&node)
            .map_err(|e| ParamClientError::Setup(e.to_string()))?
            .notifier_builder()
            .create()
            .map_err(|e| ParamClientError::Setup(format!("arm/params/wake notifier: {e:?}")))?;
        let started = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        let base = (u64::from(std::process::id()) << 40) ^ (started << 20);
        Ok(Self {
            _node: node,
            client,
            wake,
            timeout,
            nonce: AtomicU64::new(base),
        })
    }

    /// Sends `req` and collects the stages' answers until both answered or the timeout
    /// passed (then what arrived). A `Get` is sent again while it reached fewer servers
    /// than there are stages: a server connects to a new client when it next polls.
    fn collect(&self, mut req: ParamRequest) -> Result<Vec<Answer>, ParamClientError> {
        let deadline = Instant::now() + self.timeout;
        let mut answers: Vec<Answer> = Vec::new();
        loop {
            req.nonce = self.nonce.fetch_add(1, Ordering::Relaxed);
            let pending = self
                .client
                .send_copy(req)
                .map_err(|e| ParamClientError::Setup(format!("sending to arm/params: {e:?}")))?;
            // A failed wake-up only delays the answer to the servers' next idle round.
            let _ = self.wake.notify();
            let sent = Instant::now();
            answers.clear();
            loop {
                while let Ok(Some(resp)) = pending.receive() {
                    if resp.nonce != req.nonce {
                        // A late answer to another client's request (see the nonce's doc).
                        continue;
                    }
                    if let Some(a) = Answer::of(&resp) {
                        if !answers.iter().any(|b| b.role == a.role) {
                            answers.push(a);
                        }
                    }
                }
                let complete = STAGES.iter().all(|r| answers.iter().any(|a| a.role == *r));
                if complete || Instant::now() > deadline {
                    answers.sort_by_key(|a| a.role != Role::Estimator);
                    return Ok(answers);
                }
                let resend = req.op == ParamOp::Get as u32
                    && pending.number_of_server_connections() < STAGES.len()
                    && sent.elapsed() > Duration::from_millis(20);
                if resend {
                    break;
                }
                std::thread::sleep(CLIENT_POLL);
            }
        }
    }

    /// [`Self::collect`], failing unless both stages answered.
    fn ask(&self, req: ParamRequest) -> Result<Vec<Answer>, ParamClientError> {
        let answers = self.collect(req)?;
        let missing: Vec<&str> = STAGES
            .iter()
            .filter(|r| !answers.iter().any(|a| a.role == **r))
            .map(|r| r.as_str())
            .collect();
        if missing.is_empty() {
            Ok(answers)
        } else {
            Err(ParamClientError::NoAnswer(format!(
                "no answer from the {} on arm/params within {:?}: is the loop running on \
                 this --domain?",
                missing.join(" and the "),
                self.timeout
            )))
        }
    }

    fn abort(&self, answers: &[Answer]) {
        for a in answers.iter().filter(|a| a.ok) {
            let mut abort = ParamRequest::new(ParamOp::Abort);
            abort.epoch = a.epoch;
            let _ = self.collect(abort);
        }
    }

    /// Both stages' values and loop state.
    pub fn get(&self) -> Result<Vec<Answer>, ParamClientError> {
        self.ask(ParamRequest::new(ParamOp::Get))
    }

    /// Sets `name = value` on both stages: prepared on both (validated, designed), then
    /// committed to take effect at `at_cycle` (`None`: the next cycle). Waits up to the
    /// timeout for it to take effect when it is due now.
    pub fn set(
        &self,
        name: &str,
        value: &str,
        at_cycle: Option<u64>,
    ) -> Result<SetOutcome, ParamClientError> {
        self.set_inner(name, value, at_cycle, false)
    }

    /// [`Self::set`] for a change valid only at its own cycle (a goal): both stages must
    /// describe what they prepared alike (the same plan on the same basis), else it is
    /// aborted on both; the loop may still decline it at its cycle, which is an error here.
    pub fn set_exact(
        &self,
        name: &str,
        value: &str,
        at_cycle: u64,
    ) -> Result<SetOutcome, ParamClientError> {
        self.set_inner(name, value, Some(at_cycle), true)
    }

    fn set_inner(
        &self,
        name: &str,
        value: &str,
        at_cycle: Option<u64>,
        agree: bool,
    ) -> Result<SetOutcome, ParamClientError> {
        let mut req = ParamRequest::new(ParamOp::Prepare);
        put_text(&mut req.name, name);
        if !put_text(&mut req.value, value) {
            return Err(ParamClientError::Refused(format!(
                "{name}: value longer than {} bytes",
                req.value.len()
            )));
        }
        if at_cycle == Some(NEXT_CYCLE) {
            return Err(ParamClientError::Refused(format!(
                "--at-cycle {NEXT_CYCLE} is reserved; the last cycle that can be given is {}",
                NEXT_CYCLE - 1
            )));
        }
        // Both stages must be there before anything is prepared. "The next cycle" becomes a
        // number here, the same for both stages, so that both order their waiting changes
        // alike; a cycle already passed takes effect at once.
        let now = self.get()?;
        let at = at_cycle.unwrap_or_else(|| {
            now.iter()
                .filter_map(|a| a.cycle)
                .max()
                .map_or(0, |c| c.saturating_add(1))
        });
        req.at_cycle = at;
        let answers = self.collect(req)?;
        let refusals: Vec<&Answer> = answers.iter().filter(|a| !a.ok).collect();
        let epochs: Vec<u32> = answers.iter().filter(|a| a.ok).map(|a| a.epoch).collect();
        let complete = answers.len() == STAGES.len();
        let differ = agree && answers.windows(2).any(|w| w[0].text != w[1].text);
        if !complete || !refusals.is_empty() || epochs.windows(2).any(|w| w[0] != w[1]) || differ {
            self.abort(&answers);
            if let Some(r) = refusals.first() {
                // Both stages validate with the same rules: one reason says it.
                return Err(ParamClientError::Refused(format!(
                    "{name} = {value} refused: {}",
                    r.text
                )));
            }
            if !complete {
                return Err(ParamClientError::NoAnswer(format!(
                    "{name} = {value}: not every stage answered within {:?}; nothing changed",
                    self.timeout
                )));
            }
            if differ {
                return Err(ParamClientError::Refused(format!(
                    "{name} = {value}: the stages planned it differently ({:?} against {:?}: \
                     one of them saw the motion abort first); nothing changed, try again",
                    answers[0].text, answers[1].text
                )));
            }
            return Err(ParamClientError::Refused(format!(
                "the stages are at different parameter epochs ({epochs:?}): one of them was \
                 restarted after a change; restart the run to change parameters"
            )));
        }
        let epoch = epochs[0];
        let description = answers[0].text.clone();
        // The controller first: it must hold the change before the estimator can stamp an
        // estimate with its epoch, or it would switch a cycle late.
        let mut answers = Vec::new();
        for role in [ROLE_CONTROLLER, ROLE_ESTIMATOR] {
            let mut commit = ParamRequest::new(ParamOp::Commit);
            commit.epoch = epoch;
            commit.role = role;
            commit.at_cycle = at;
            answers = self.ask(commit)?;
            if let Some(r) = answers.iter().find(|a| !a.ok) {
                if role == ROLE_ESTIMATOR {
                    // The controller holds a change the estimator never stamps: harmless,
                    // but say what state the stages are in.
                    return Err(ParamClientError::Refused(format!(
                        "the estimator refused to commit {name} = {value} (the controller \
                         has it and waits for it): {}",
                        r.text
                    )));
                }
                self.abort(&answers);
                return Err(ParamClientError::Refused(format!(
                    "the {} refused to commit {name} = {value}: {}",
                    r.role.as_str(),
                    r.text
                )));
            }
        }
        let cycle = self.wait_applied(epoch, at_cycle, &answers)?;
        Ok(SetOutcome {
            epoch,
            description,
            cycle,
        })
    }

    /// Waits until both stages run `epoch`, if it is due now; its cycle.
    fn wait_applied(
        &self,
        epoch: u32,
        at_cycle: Option<u64>,
        last: &[Answer],
    ) -> Result<Option<u64>, ParamClientError> {
        let running = last.iter().all(|a| a.cycle.is_some());
        let far = at_cycle
            .zip(last.iter().filter_map(|a| a.cycle).max())
            .is_some_and(|(at, now)| at > now.saturating_add(2000));
        if !running || far {
            return Ok(None);
        }
        let deadline = Instant::now() + self.timeout;
        while Instant::now() < deadline {
            let answers = self.get()?;
            if let Some(a) = answers.iter().find(|a| a.declined_epoch == epoch) {
                let tag = format!("{DECLINED_TAG}{epoch} ");
                let why = a
                    .text
                    .lines()
                    .find_map(|l| l.strip_prefix(&tag))
                    .unwrap_or("see its log");
                return Err(ParamClientError::Refused(format!(
                    "epoch {epoch} was declined by the {} ({why}); nothing changed",
                    a.role.as_str(),
                )));
            }
            if answers.iter().all(|a| a.applied_epoch >= epoch) {
                let cycles: Vec<u64> = answers
                    .iter()
                    .filter(|a| a.applied_epoch == epoch)
                    .map(|a| a.applied_cycle)
                    .collect();
                return match cycles.as_slice() {
                    [a, b] if a != b => Err(ParamClientError::Refused(format!(
                        "epoch {epoch} took effect at cycle {a} on the estimator but {b} on \
                         the controller"
                    ))),
                    [a, ..] => Ok(Some(*a)),
                    [] => Ok(None),
                };
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(None)
    }
}

/// Marks `r` refused, with the reason `why`.
fn refuse(r: &mut ParamResponse, why: &str) {
    r.status = status::REFUSED;
    put_text(&mut r.text, why);
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn side() -> (Sender<ToLoop<u32>>, Receiver<FromLoop<u32>>, LoopSide<u32>) {
        let (stx, srx) = bounded(CHANNEL_DEPTH);
        let (btx, brx) = bounded(CHANNEL_DEPTH);
        let status = Arc::new(LoopStatus {
            cycle: AtomicU64::new(NEXT_CYCLE),
            epoch: AtomicU32::new(0),
            applied_cycle: AtomicU64::new(0),
            declined_epoch: AtomicU32::new(0),
        });
        (stx, brx, LoopSide::new(srx, btx, status))
    }

    fn change(epoch: u32, at_cycle: u64, base: u32, tuning: u32) -> Scheduled<u32> {
        Scheduled {
            epoch,
            at_cycle,
            base,
            ticket: u64::from(tuning),
            exact_cycle: false,
            tuning,
        }
    }

    #[test]
    fn by_cycle_changes_are_applied_in_cycle_order_not_in_commit_order() {
        let (tx, back, mut s) = side();
        // A far change, then one for the next cycle built before it (base 0), then the far
        // one rebuilt on top of it.
        tx.send(ToLoop::Insert(change(1, 1_000_000, 0, 100)))
            .unwrap();
        assert!(s.due(9, None).is_none());
        tx.send(ToLoop::Insert(change(2, 10, 0, 200))).unwrap();
        tx.send(ToLoop::Replace(change(1, 1_000_000, 2, 101)))
            .unwrap();
        assert!(s.due(9, None).is_none(), "not before its cycle");
        let mut c = s.due(10, None).unwrap();
        assert_eq!((c.epoch, c.tuning), (2, 200), "the near one first");
        c.tuning = 7; // the old state
        s.applied(c, 10, 0.01, None);
        assert_eq!(s.epoch(), 2);
        // The replaced build came back to be dropped, then the applied change.
        match back.try_recv().unwrap() {
            FromLoop::Dropped { ticket, _tuning } => assert_eq!((ticket, _tuning), (100, 100)),
            other => panic!("{other:?}"),
        }
        match back.try_recv().unwrap() {
            FromLoop::Applied {
                epoch, cycle, _old, ..
            } => assert_eq!((epoch, cycle, _old), (2, 10, 7)),
            other => panic!("{other:?}"),
        }
        assert!(s.due(999_999, None).is_none());
        let c = s.due(1_000_000, None).unwrap();
        assert_eq!(
            (c.epoch, c.tuning),
            (1, 101),
            "the rebuilt far change at its cycle"
        );
        s.applied(c, 1_000_000, 1000.0, None);
        assert!(s.due(1_000_001, None).is_none());
        assert_eq!(s.status.applied_cycle.load(Ordering::Relaxed), 1_000_000);
    }

    #[test]
    fn a_change_built_on_another_base_waits_for_its_rebuild_and_a_cancel_removes_it() {
        let (tx, back, mut s) = side();
        tx.send(ToLoop::Insert(change(1, 5, 3, 10))).unwrap();
        assert!(s.due(50, None).is_none(), "epoch 3 is not in effect: wait");
        tx.send(ToLoop::Replace(change(1, 5, 0, 11))).unwrap();
        let c = s.due(51, None).unwrap();
        assert_eq!(c.tuning, 11);
        s.applied(c, 51, 0.0, None);
        tx.send(ToLoop::Insert(change(2, 60, 1, 20))).unwrap();
        tx.send(ToLoop::Cancel(2)).unwrap();
        assert!(s.due(100, None).is_none());
        let tickets: Vec<u64> = back
            .try_iter()
            .filter_map(|m| match m {
                FromLoop::Dropped { ticket, .. } => Some(ticket),
                FromLoop::Applied { .. } => None,
            })
            .collect();
        assert_eq!(tickets, [10, 20]);
    }

    #[test]
    fn a_full_queue_gives_the_change_back_instead_of_losing_one() {
        let (tx, back, mut s) = side();
        for e in 1..=SCHEDULE_DEPTH as u32 + 1 {
            tx.send(ToLoop::Insert(change(e, 1000 + u64::from(e), 0, e)))
                .unwrap();
        }
        assert!(s.due(0, None).is_none());
        assert_eq!(s.len, SCHEDULE_DEPTH);
        assert!(matches!(
            back.try_recv().unwrap(),
            FromLoop::Dropped { ticket: 17, .. }
        ));
    }

    #[test]
    fn by_epoch_a_change_is_due_when_the_upstream_runs_it_and_an_unknown_one_is_counted() {
        let (tx, _back, mut s) = side();
        tx.send(ToLoop::Insert(change(1, 5000, 0, 1))).unwrap();
        tx.send(ToLoop::Insert(change(2, 10, 0, 2))).unwrap();
        assert!(s.due(50, Some(0)).is_none(), "the cycle does not matter");
        let c = s.due(51, Some(2)).unwrap();
        assert_eq!(c.epoch, 2, "the one the upstream stage switched to");
        s.applied(c, 51, 0.0, None);
        assert!(s.due(52, Some(2)).is_none());
        assert!(
            s.due(53, Some(1)).is_none(),
            "epoch 1's build is on base 0, not 2: it waits for its rebuild"
        );
        assert_eq!(s.unknown_epochs(), 0);
        assert!(s.due(54, Some(9)).is_none());
        assert!(s.due(55, Some(9)).is_none());
        assert_eq!(s.unknown_epochs(), 1, "counted once per unknown epoch");
        assert_eq!(s.epoch(), 2, "keeps what it has");
    }
}
