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
//! `arm/params/wake`, which a client notifies after each request, for at most [`IDLE`]:
//! polling there every 2 ms cost each stage 0.4 points of a core.
//! What the loop swaps in was allocated here; what it swaps out is sent back here to be
//! dropped, so the cycle neither allocates nor frees.
//!
//! [`ParamClient`] is the other side, used by `arm-param` and the launcher's change script.

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use arm_schema::{ParamChangeRecord, Role};
use crossbeam_channel::{bounded, Receiver, Sender, TryRecvError};
use iceoryx2::prelude::Node;
use shared_types::params::{
    open_param_changes_service, open_params_service, open_params_wake_service, put_text, status,
    text, ParamChange, ParamOp, ParamRequest, ParamResponse, NEXT_CYCLE, ROLE_CONTROLLER,
    ROLE_ESTIMATOR,
};
use shared_types::{Ipc, SampleHeader, CONTRACT_VERSION};
use tracing::{info, warn};

use crate::node::create_node;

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

/// Committed changes the loop may have waiting.
const SCHEDULE_DEPTH: usize = 16;

/// What a stage can change while its loop runs. Implementations validate as the config file
/// is validated and build what the loop swaps in; all of it runs off the loop.
pub trait ParamSet: Send + 'static {
    /// What the loop swaps in ([`crate::Stage::retune`]); it gets the old state back.
    type Tuning: Send + 'static;
    /// The current values, `name = value` per line.
    fn listing(&self) -> String;
    /// `name = value` applied to these values: the values after it and what the loop swaps
    /// in, or why it is refused.
    fn prepare(&self, name: &str, value: &str) -> Result<Prepared<Self>, String>
    where
        Self: Sized;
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
}

/// A committed change on its way to the loop.
#[derive(Debug)]
pub struct Scheduled<T> {
    /// Its epoch.
    pub epoch: u32,
    /// The first cycle it may take effect at ([`NEXT_CYCLE`]: the next).
    pub at_cycle: u64,
    /// What the loop swaps in; after the swap it holds what was swapped out.
    pub tuning: T,
}

/// A change the loop applied, on its way back to the server thread.
#[derive(Debug)]
struct Applied<T> {
    epoch: u32,
    cycle: u64,
    sim_time_s: f64,
    /// What the loop swapped out, dropped by the thread.
    _old: T,
}

/// What the loop publishes for the thread (plain atomics, written once per cycle).
#[derive(Debug)]
struct LoopStatus {
    cycle: AtomicU64,
    epoch: AtomicU32,
    applied_cycle: AtomicU64,
}

/// The loop's end of a stage's live parameters.
#[derive(Debug)]
pub struct LoopSide<T> {
    schedule: Receiver<Scheduled<T>>,
    applied: Sender<Applied<T>>,
    pending: Option<Scheduled<T>>,
    status: Arc<LoopStatus>,
    epoch: u32,
    /// Upstream epochs this stage had no change for (a controller joining a changed run).
    unknown_epochs: u64,
    last_unknown: u32,
}

impl<T> LoopSide<T> {
    /// The epoch in effect.
    pub fn epoch(&self) -> u32 {
        self.epoch
    }

    /// Times the upstream stage's epoch was ahead of every change this stage had.
    pub fn unknown_epochs(&self) -> u64 {
        self.unknown_epochs
    }

    /// The next change due at input `k`: by cycle (`upstream_epoch` `None`, the estimator)
    /// or when the upstream stage's samples carry its epoch (the controller). Take it,
    /// swap it in, then call [`Self::applied`].
    #[inline]
    pub fn due(&mut self, k: u64, upstream_epoch: Option<u32>) -> Option<Scheduled<T>> {
        if self.pending.is_none() {
            match self.schedule.try_recv() {
                Ok(s) => self.pending = Some(s),
                Err(TryRecvError::Empty | TryRecvError::Disconnected) => {}
            }
        }
        let due = match (&self.pending, upstream_epoch) {
            (Some(s), None) => s.at_cycle == NEXT_CYCLE || k >= s.at_cycle,
            (Some(s), Some(up)) => up >= s.epoch,
            (None, _) => false,
        };
        if !due {
            if let Some(up) = upstream_epoch {
                if up > self.epoch && self.pending.is_none() && up != self.last_unknown {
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
            }
            return None;
        }
        self.pending.take()
    }

    /// `s` took effect at cycle `k` (plant time `sim_time_s`); `s.tuning` now holds the old
    /// state, which goes back to the thread to be dropped there.
    pub fn applied(&mut self, s: Scheduled<T>, k: u64, sim_time_s: f64) {
        self.epoch = s.epoch;
        self.status.epoch.store(s.epoch, Ordering::Relaxed);
        self.status.applied_cycle.store(k, Ordering::Relaxed);
        // The channel holds as many as can be scheduled; if it were full the old state
        // would be dropped here, which frees but does not allocate.
        let _ = self.applied.try_send(Applied {
            epoch: s.epoch,
            cycle: k,
            sim_time_s,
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
    changes: Arc<Mutex<Vec<ParamChangeRecord>>>,
}

/// The server could not start.
#[derive(Debug, thiserror::Error)]
pub enum ParamServerError {
    /// Its node.
    #[error("creating the parameter node: {0}")]
    Node(#[from] crate::node::NodeSetupError),
    /// Its services or ports.
    #[error("opening arm/params: {0}")]
    Service(String),
    /// Its thread.
    #[error("starting the parameter thread: {0}")]
    Thread(#[from] std::io::Error),
}

/// A committed change's description, kept until the loop applied it.
#[derive(Debug)]
struct Meta {
    epoch: u32,
    name: String,
    value: String,
    previous: String,
}

impl ParamServer {
    /// Starts the server of `role` with the values `params` on `domain`; returns it and the
    /// loop's end. The estimator also announces applied changes on `arm/params/changes`.
    /// Waits until the server is listening, so a client started after the stage finds it.
    pub fn spawn<P: ParamSet>(
        domain: &str,
        role: Role,
        params: P,
    ) -> Result<(Self, LoopSide<P::Tuning>), ParamServerError> {
        let (sched_tx, sched_rx) = bounded(SCHEDULE_DEPTH);
        let (applied_tx, applied_rx) = bounded(SCHEDULE_DEPTH);
        let status = Arc::new(LoopStatus {
            cycle: AtomicU64::new(NEXT_CYCLE),
            epoch: AtomicU32::new(0),
            applied_cycle: AtomicU64::new(0),
        });
        let stop = Arc::new(AtomicBool::new(false));
        let changes = Arc::new(Mutex::new(Vec::new()));
        let (ready_tx, ready_rx) = bounded(1);
        let thread = Thread {
            role,
            params,
            schedule: sched_tx,
            applied: applied_rx,
            status: Arc::clone(&status),
            stop: Arc::clone(&stop),
            changes: Arc::clone(&changes),
            outstanding: None,
            committed: Vec::new(),
            next_epoch: 1,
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
            changes,
        };
        ready.map_err(ParamServerError::Service)?;
        Ok((
            server,
            LoopSide {
                schedule: sched_rx,
                applied: applied_tx,
                pending: None,
                status,
                epoch: 0,
                unknown_epochs: 0,
                last_unknown: 0,
            },
        ))
    }

    /// Stops the thread (after it recorded what the loop applied) and returns the changes
    /// applied, in order.
    pub fn finish(mut self) -> Vec<ParamChangeRecord> {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
        self.changes.lock().map(|c| c.clone()).unwrap_or_default()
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

struct Thread<P: ParamSet> {
    role: Role,
    /// The values after every committed change.
    params: P,
    schedule: Sender<Scheduled<P::Tuning>>,
    applied: Receiver<Applied<P::Tuning>>,
    status: Arc<LoopStatus>,
    stop: Arc<AtomicBool>,
    changes: Arc<Mutex<Vec<ParamChangeRecord>>>,
    outstanding: Option<(u32, Prepared<P>, Instant)>,
    committed: Vec<Meta>,
    next_epoch: u32,
}

fn role_code(role: Role) -> u32 {
    match role {
        Role::Estimator => ROLE_ESTIMATOR,
        Role::Controller => ROLE_CONTROLLER,
        Role::Driver => 0,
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
            if stopping {
                return;
            }
            while let Ok(Some(req)) = server.receive() {
                let resp = self.answer(&req);
                if let Err(e) = req.send_copy(resp) {
                    warn!("arm/params: cannot answer a request: {e:?}");
                }
            }
            if let Some((epoch, _, since)) = &self.outstanding {
                if since.elapsed() > PREPARED_TIMEOUT {
                    warn!("prepared parameter change {epoch} was never committed: dropped");
                    self.outstanding = None;
                }
            }
            if listener.timed_wait(|_| {}, IDLE).is_err() {
                // Never seen; without the listener, fall back to polling at that pace.
                std::thread::sleep(IDLE);
            }
        }
    }

    fn record_applied(
        &mut self,
        publisher: Option<&iceoryx2::port::publisher::Publisher<Ipc, ParamChange, ()>>,
    ) {
        while let Ok(a) = self.applied.try_recv() {
            let Some(i) = self.committed.iter().position(|m| m.epoch == a.epoch) else {
                continue;
            };
            let m = self.committed.remove(i);
            info!(
                epoch = a.epoch,
                cycle = a.cycle,
                "{} = {} (was {}) in effect from cycle {}",
                m.name,
                m.value,
                m.previous,
                a.cycle
            );
            if let Some(p) = publisher {
                let mut c = ParamChange {
                    header: SampleHeader::new(0, a.cycle),
                    sim_time_s: a.sim_time_s,
                    ..ParamChange::default()
                };
                c.header.param_epoch = a.epoch;
                put_text(&mut c.name, &m.name);
                put_text(&mut c.value, &m.value);
                put_text(&mut c.previous, &m.previous);
                if let Err(e) = p.send_copy(c) {
                    warn!("arm/params/changes: {e:?}");
                }
            }
            if let Ok(mut v) = self.changes.lock() {
                v.push(ParamChangeRecord {
                    epoch: a.epoch,
                    cycle: a.cycle,
                    sim_time_s: a.sim_time_s,
                    name: m.name,
                    value: m.value,
                    previous: m.previous,
                });
            }
        }
    }

    fn answer(&mut self, req: &ParamRequest) -> ParamResponse {
        let mut r = ParamResponse {
            role: role_code(self.role),
            epoch: self.next_epoch - 1,
            applied_epoch: self.status.epoch.load(Ordering::Relaxed),
            applied_cycle: self.status.applied_cycle.load(Ordering::Relaxed),
            cycle: self.status.cycle.load(Ordering::Relaxed),
            ..ParamResponse::default()
        };
        let refuse = |r: &mut ParamResponse, why: &str| {
            r.status = status::REFUSED;
            put_text(&mut r.text, why);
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
            Some(ParamOp::Get) => {
                put_text(&mut r.text, &self.params.listing());
            }
            Some(ParamOp::Prepare) => {
                if let Some((e, _, _)) = &self.outstanding {
                    refuse(
                        &mut r,
                        &format!("another change (epoch {e}) is being made; try again"),
                    );
                    return r;
                }
                match self.params.prepare(&text(&req.name), &text(&req.value)) {
                    Ok(p) => {
                        r.epoch = self.next_epoch;
                        let mut msg = format!("{} = {} (was {})", p.name, p.value, p.previous);
                        if !p.notes.is_empty() {
                            msg.push_str("; ");
                            msg.push_str(&p.notes);
                        }
                        put_text(&mut r.text, &msg);
                        self.outstanding = Some((self.next_epoch, p, Instant::now()));
                    }
                    Err(why) => refuse(&mut r, &why),
                }
            }
            Some(ParamOp::Commit) => match self.outstanding.take() {
                Some((e, p, _)) if e == req.epoch => {
                    let Prepared {
                        next,
                        tuning,
                        name,
                        previous,
                        value,
                        ..
                    } = p;
                    let s = Scheduled {
                        epoch: e,
                        at_cycle: req.at_cycle,
                        tuning,
                    };
                    if self.schedule.try_send(s).is_err() {
                        refuse(&mut r, "too many changes waiting for their cycle");
                        return r;
                    }
                    self.params = next;
                    self.committed.push(Meta {
                        epoch: e,
                        name,
                        value,
                        previous,
                    });
                    self.next_epoch += 1;
                    r.epoch = e;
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
                    .is_some_and(|(e, _, _)| *e == req.epoch)
                {
                    self.outstanding = None;
                }
            }
            None => refuse(&mut r, &format!("unknown request {}", req.op)),
        }
        r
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
}

impl std::fmt::Debug for ParamClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ParamClient").finish_non_exhaustive()
    }
}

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
        Ok(Self {
            _node: node,
            client,
            wake,
            timeout,
        })
    }

    /// Sends `req` and collects the stages' answers until both answered or the timeout
    /// passed (then what arrived). A `Get` is sent again while it reached fewer servers
    /// than there are stages: a server connects to a new client when it next polls.
    fn collect(&self, req: ParamRequest) -> Result<Vec<Answer>, ParamClientError> {
        let deadline = Instant::now() + self.timeout;
        let mut answers: Vec<Answer> = Vec::new();
        loop {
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
        let mut req = ParamRequest::new(ParamOp::Prepare);
        put_text(&mut req.name, name);
        if !put_text(&mut req.value, value) {
            return Err(ParamClientError::Refused(format!(
                "{name}: value longer than {} bytes",
                req.value.len()
            )));
        }
        // Both stages must be there before anything is prepared.
        self.get()?;
        let answers = self.collect(req)?;
        let refusals: Vec<&Answer> = answers.iter().filter(|a| !a.ok).collect();
        let epochs: Vec<u32> = answers.iter().filter(|a| a.ok).map(|a| a.epoch).collect();
        let complete = answers.len() == STAGES.len();
        if !complete || !refusals.is_empty() || epochs.windows(2).any(|w| w[0] != w[1]) {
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
            commit.at_cycle = at_cycle.unwrap_or(NEXT_CYCLE);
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

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn side() -> (
        Sender<Scheduled<u32>>,
        Receiver<Applied<u32>>,
        LoopSide<u32>,
    ) {
        let (stx, srx) = bounded(4);
        let (atx, arx) = bounded(4);
        let status = Arc::new(LoopStatus {
            cycle: AtomicU64::new(NEXT_CYCLE),
            epoch: AtomicU32::new(0),
            applied_cycle: AtomicU64::new(0),
        });
        let s = LoopSide {
            schedule: srx,
            applied: atx,
            pending: None,
            status,
            epoch: 0,
            unknown_epochs: 0,
            last_unknown: 0,
        };
        (stx, arx, s)
    }

    #[test]
    fn by_cycle_a_change_is_due_at_its_cycle_and_changes_wait_in_order() {
        let (tx, applied, mut s) = side();
        tx.send(Scheduled {
            epoch: 1,
            at_cycle: 10,
            tuning: 100,
        })
        .unwrap();
        tx.send(Scheduled {
            epoch: 2,
            at_cycle: NEXT_CYCLE,
            tuning: 200,
        })
        .unwrap();
        assert!(s.due(9, None).is_none());
        let mut c = s.due(10, None).unwrap();
        assert_eq!((c.epoch, c.tuning), (1, 100));
        c.tuning = 7; // the old state
        s.applied(c, 10, 0.01);
        assert_eq!(s.epoch(), 1);
        let a = applied.try_recv().unwrap();
        assert_eq!((a.epoch, a.cycle, a._old), (1, 10, 7));
        let c = s.due(11, None).unwrap();
        assert_eq!(c.epoch, 2, "the next change, due at once");
        s.applied(c, 11, 0.011);
        assert!(s.due(12, None).is_none());
        assert_eq!(s.status.applied_cycle.load(Ordering::Relaxed), 11);
    }

    #[test]
    fn by_epoch_a_change_is_due_when_the_upstream_runs_it_and_an_unknown_one_is_counted() {
        let (tx, _applied, mut s) = side();
        tx.send(Scheduled {
            epoch: 1,
            at_cycle: 5,
            tuning: 1,
        })
        .unwrap();
        assert!(s.due(50, Some(0)).is_none(), "the cycle does not matter");
        let c = s.due(51, Some(1)).unwrap();
        s.applied(c, 51, 0.0);
        assert_eq!(s.unknown_epochs(), 0);
        assert!(s.due(52, Some(2)).is_none());
        assert!(s.due(53, Some(2)).is_none());
        assert_eq!(s.unknown_epochs(), 1, "counted once per unknown epoch");
        assert_eq!(s.epoch(), 1, "keeps what it has");
    }
}
