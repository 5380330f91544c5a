//! Typed endpoints on the contract's services: [`SampleTx`] (publisher + wake-ups) and
//! [`SampleRx`] (subscriber + a [`Waiter`]).
//!
//! A sample service carries the data zero-copy; the wake-up lets a receiver sleep in the
//! kernel instead of spinning. After each send the sender rings the service's doorbell (a
//! futex in shared memory, [`arm_doorbell`]) and notifies its iceoryx2 event service, so each
//! receiver may pick its own [`WaitStrategy`] without the sender knowing. The doorbell is the
//! default: it wakes a stage on the same core faster than iceoryx2's socket-based event
//! (`docs/design/wake-path.md`), with an exact timeout.
//!
//! Neither `send_with` nor `recv` allocates: iceoryx2 loans the sample from pre-allocated
//! shared memory and the waits only touch pre-opened futexes and sockets.

use std::time::{Duration, Instant};

use arm_doorbell::{Doorbell, DoorbellError, Wake};
use iceoryx2::port::listener::{Listener, ListenerCreateError, ListenerWaitError};
use iceoryx2::port::notifier::{Notifier, NotifierCreateError, NotifierNotifyError};
use iceoryx2::port::port_name::PortName;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::port::{LoanError, ReceiveError};
use iceoryx2::prelude::{CallbackProgression, Node, PortFactory, SemanticString};
use iceoryx2::sample_mut::SampleMut;
use iceoryx2_bb_posix::file_descriptor_set::{
    FileDescriptorSet, FileDescriptorSetWaitError, FileEvent,
};
use shared_types::{
    open_sample_service_at, open_wake_service_at, Contract, Ipc, ServiceOpenError, ONLOOKER_PORT,
    RECORDER_BUFFER_SIZE, STAGE_BUFFER_SIZE,
};

use crate::args::{WaitConfig, WaitStrategy};
use crate::stop::stop_requested;

/// Longest single block on the event before re-checking for a stop request. A signal usually
/// interrupts the wait at once, but it may be delivered to another thread (the CSV writer);
/// this bounds the delay in that case.
const STOP_POLL: Duration = Duration::from_millis(20);

/// How often spinning strategies look at the clock for a stop request.
const SPIN_STOP_POLL: Duration = Duration::from_millis(1);

/// Failure to open an endpoint.
#[derive(Debug, thiserror::Error)]
pub enum EndpointOpenError {
    /// The service could not be opened (this includes the contract-version check).
    #[error(transparent)]
    Service(#[from] ServiceOpenError),
    /// The publisher could not be created, e.g. another process already publishes.
    #[error("{service}: cannot create publisher: {source:?} (is another process already publishing? only one may)")]
    Publisher {
        /// Service name.
        service: &'static str,
        /// iceoryx2's error.
        source: PublisherCreateError,
    },
    /// The subscriber could not be created.
    #[error("{service}: cannot create subscriber: {source:?}")]
    Subscriber {
        /// Service name.
        service: &'static str,
        /// iceoryx2's error.
        source: SubscriberCreateError,
    },
    /// The wake-up notifier could not be created.
    #[error("{service}: cannot create notifier: {source:?}")]
    Notifier {
        /// Service name.
        service: &'static str,
        /// iceoryx2's error.
        source: NotifierCreateError,
    },
    /// The wake-up listener could not be created.
    #[error("{service}: cannot create listener: {source:?}")]
    Listener {
        /// Service name.
        service: &'static str,
        /// iceoryx2's error.
        source: ListenerCreateError,
    },
    /// The service's doorbell could not be opened.
    #[error("{service}: {source}")]
    Doorbell {
        /// Service name.
        service: &'static str,
        /// The doorbell's error.
        source: DoorbellError,
    },
}

/// Suffix of doorbell segments in `/dev/shm`.
pub const DOORBELL_SUFFIX: &str = ".bell";

/// The doorbell segment of `service` in `node`'s domain: `<domain>.<service>.bell`, with the
/// service's `/` as `_` (so the domain's other files and owner-only rule cover it).
pub fn doorbell_name(node: &Node<Ipc>, service: &str) -> String {
    let prefix = String::from_utf8_lossy(node.config().global.prefix.as_bytes()).into_owned();
    format!("{prefix}{}{DOORBELL_SUFFIX}", service.replace('/', "_"))
}

fn open_doorbell(node: &Node<Ipc>, service: &'static str) -> Result<Doorbell, EndpointOpenError> {
    Doorbell::open(&doorbell_name(node, service))
        .map_err(|source| EndpointOpenError::Doorbell { service, source })
}

/// The wake service of `T`'s samples on `service`: the contract's for its own service,
/// `<service>/wake` for another. Leaked once per endpoint opened (at start-up): the names
/// live as long as the process, and the error types name services as `&'static str`.
fn wake_name<T: Contract>(service: &'static str) -> &'static str {
    if service == T::SERVICE {
        T::WAKE_SERVICE
    } else {
        Box::leak(format!("{service}/wake").into_boxed_str())
    }
}

/// A subscriber to `T`'s samples for a process that only looks on (the recorder, a monitor):
/// a queue of [`RECORDER_BUFFER_SIZE`] samples of its own and the port name [`ONLOOKER_PORT`],
/// so the driver does not take it for the estimator. It has no doorbell and no listener:
/// an onlooker polls, and never makes a ring wake a second process.
pub fn onlooker_subscriber<T: Contract>(
    node: &Node<Ipc>,
) -> Result<Subscriber<Ipc, T, ()>, EndpointOpenError> {
    onlooker_subscriber_at::<T>(node, T::SERVICE)
}

/// [`onlooker_subscriber`] on the service named `service` (a role's output in a
/// `--topology` beyond the default loop).
pub fn onlooker_subscriber_at<T: Contract>(
    node: &Node<Ipc>,
    service: &'static str,
) -> Result<Subscriber<Ipc, T, ()>, EndpointOpenError> {
    // A constant within iceoryx2's port-name rules (the endpoint tests open one).
    #[allow(clippy::expect_used)]
    let name = PortName::new(ONLOOKER_PORT).expect("ONLOOKER_PORT is a valid port name");
    open_sample_service_at::<T>(node, service)?
        .subscriber_builder()
        .buffer_size(RECORDER_BUFFER_SIZE)
        .name(&name)
        .create()
        .map_err(|source| EndpointOpenError::Subscriber { service, source })
}

/// An onlooker's subscribers to the event services (the recorder, the bridge): the live
/// parameter changes as they took effect (`arm/params/changes`) and the goal events
/// (`arm/motion`).
#[allow(clippy::type_complexity)]
pub fn onlooker_event_subscribers(
    node: &Node<Ipc>,
) -> Result<
    (
        Subscriber<Ipc, shared_types::params::ParamChange, ()>,
        Subscriber<Ipc, shared_types::motion::MotionEvent, ()>,
    ),
    EndpointOpenError,
> {
    let changes = shared_types::params::open_param_changes_service(node)?
        .subscriber_builder()
        .create()
        .map_err(|source| EndpointOpenError::Subscriber {
            service: shared_types::params::PARAM_CHANGES_SERVICE,
            source,
        })?;
    let motion = shared_types::motion::open_motion_service(node)?
        .subscriber_builder()
        .create()
        .map_err(|source| EndpointOpenError::Subscriber {
            service: shared_types::motion::MOTION_SERVICE,
            source,
        })?;
    Ok((changes, motion))
}

/// Failure to send a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SendError {
    /// No free sample to loan (all loaned or queued): the caller should count it and skip the
    /// tick.
    #[error("cannot loan a sample: {0:?}")]
    Loan(LoanError),
    /// Delivering the sample failed.
    #[error("cannot send the sample: {0:?}")]
    Send(iceoryx2::port::SendError),
    /// The sample was sent but the wake-up notification failed; event-waiting receivers will
    /// see it only at their next timeout.
    #[error("sample sent, but the wake-up notification failed: {0:?}")]
    Notify(NotifierNotifyError),
    /// A failure injected by [`SampleTx::fail_sends_for_test`] (no sample was loaned).
    #[error("send failure injected for a test")]
    Injected,
}

/// Failure or end of a receive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum RecvError {
    /// SIGINT/SIGTERM received (or [`request_stop`](crate::request_stop) called): the
    /// process should finish and exit. Not a fault.
    #[error("stop requested")]
    Stop,
    /// Receiving from the subscriber failed.
    #[error("receive failed: {0:?}")]
    Receive(ReceiveError),
    /// Waiting on the wake-up event failed.
    #[error("waiting for the wake-up event failed: {0:?}")]
    Wait(ListenerWaitError),
    /// Waiting on the wake-up event's file descriptor failed.
    #[error("waiting for the wake-up event failed: {0:?}")]
    Select(FileDescriptorSetWaitError),
}

/// Publisher of `T` plus the notifier of its wake-up service.
#[derive(Debug)]
pub struct SampleTx<T: Contract> {
    publisher: Publisher<Ipc, T, ()>,
    bell: Doorbell,
    notifier: Notifier<Ipc>,
    service: shared_types::SampleService<T>,
    sent: u64,
    failed: u64,
    attempts: u64,
    /// Send attempts (0-based, ascending) that fail with [`SendError::Injected`].
    inject: Vec<u64>,
    /// The next send's sample, loaned and set to `T::default()` ahead ([`Self::prepare`]).
    next: Option<SampleMut<Ipc, T, ()>>,
    /// Samples loaned from iceoryx2 so far (a send's or a prepare's).
    loans: u64,
}

impl<T: Contract> SampleTx<T> {
    /// Opens `T`'s services and doorbell (creating them if needed) and creates the publisher
    /// and notifier.
    pub fn open(node: &Node<Ipc>) -> Result<Self, EndpointOpenError> {
        Self::open_at(node, T::SERVICE)
    }

    /// [`open`](Self::open) on the service named `name` instead of `T`'s own (a stage of a
    /// `--topology` beyond the default loop).
    pub fn open_at(node: &Node<Ipc>, name: &'static str) -> Result<Self, EndpointOpenError> {
        let service = open_sample_service_at::<T>(node, name)?;
        let bell = open_doorbell(node, name)?;
        let wake_service = wake_name::<T>(name);
        let wake = open_wake_service_at(node, wake_service)?;
        let publisher = service.publisher_builder().create().map_err(|source| {
            EndpointOpenError::Publisher {
                service: name,
                source,
            }
        })?;
        let notifier =
            wake.notifier_builder()
                .create()
                .map_err(|source| EndpointOpenError::Notifier {
                    service: wake_service,
                    source,
                })?;
        Ok(Self {
            publisher,
            bell,
            notifier,
            service,
            sent: 0,
            failed: 0,
            attempts: 0,
            inject: Vec::new(),
            next: None,
            loans: 0,
        })
    }

    /// Measures what iceoryx2 allocates per loan on this publisher, on the calling thread
    /// (which it marks as the loop thread, [`arm_loop_alloc::mark_loop_thread`]): `warm_up`
    /// loans first, then the allocations of `loans` more, each released unsent, per loan.
    /// Call it on the loop thread before the loop, with nothing prepared; the loop's own
    /// allocation figure subtracts this times [`Self::loans`]. `None` without the counting
    /// allocator, or if iceoryx2 refused a loan.
    pub fn measure_loan_allocations(&mut self, warm_up: u32, loans: u32) -> Option<f64> {
        arm_loop_alloc::mark_loop_thread();
        for _ in 0..warm_up {
            drop(self.publisher.loan_uninit().ok()?);
        }
        let before = arm_loop_alloc::loop_thread_allocations();
        for _ in 0..loans {
            // Loaned and set as a send's sample is, then released unsent.
            drop(
                self.publisher
                    .loan_uninit()
                    .ok()?
                    .write_payload(T::default()),
            );
        }
        let n = arm_loop_alloc::loop_thread_allocations() - before;
        let counting = arm_loop_alloc::process_allocations() > 0;
        (counting && loans > 0).then(|| n as f64 / f64::from(loans))
    }

    /// Samples loaned from iceoryx2 so far by sends and prepares (not by
    /// [`Self::measure_loan_allocations`]).
    pub fn loans(&self) -> u64 {
        self.loans
    }

    /// Test hook: the send attempts numbered in `attempts` (0-based) fail with
    /// [`SendError::Injected`] instead of loaning a sample, so that tests can check that a
    /// process counts a failed send and goes on. Set once at start-up (it allocates).
    pub fn fail_sends_for_test(&mut self, mut attempts: Vec<u64>) {
        attempts.sort_unstable();
        attempts.dedup();
        attempts.reverse(); // popped from the back, smallest first
        self.inject = attempts;
    }

    /// Loans the next send's sample now and sets it to `T::default()`, so that the send
    /// itself skips both. On a cold cache (every cycle starts cold after the core idled) the
    /// loan, its allocation and the 1 KiB initialisation cost microseconds, and a stage's
    /// send is on the loop's critical path while the time after it is not. Call it where the
    /// process has time: after the cycle's send (a stage) or after the answer (the driver).
    /// A failed loan is left to the send, which reports it.
    pub fn prepare(&mut self) {
        if self.next.is_none() {
            if let Ok(s) = self.publisher.loan_uninit() {
                self.loans += 1;
                self.next = Some(s.write_payload(T::default()));
            }
        }
    }

    /// Rings the doorbell ahead of the next send, so that the send's own ring, finding the
    /// receivers woken already, makes no syscall (`arm_doorbell`, "Ringing ahead"). Only for
    /// a sender whose receivers cannot run before it blocks: on its core at a lower
    /// `SCHED_FIFO` priority. A receiver that does run early (another core) polls, finds
    /// nothing and sleeps again, and the send wakes it: correct, but a wasted wake-up.
    pub fn wake_ahead(&self) {
        self.bell.ring_ahead();
    }

    /// Takes the prepared sample (or loans one and initialises it to `T::default()`), lets
    /// `f` fill it in place, sends it and wakes the receivers (doorbell first: it is the
    /// default wait).
    pub fn send_with(&mut self, f: impl FnOnce(&mut T)) -> Result<(), SendError> {
        let attempt = self.attempts;
        self.attempts += 1;
        if self.inject.last() == Some(&attempt) {
            self.inject.pop();
            self.failed += 1;
            return Err(SendError::Injected);
        }
        let mut sample = match self.next.take() {
            Some(s) => s,
            None => match self.publisher.loan_uninit() {
                Ok(s) => {
                    self.loans += 1;
                    s.write_payload(T::default())
                }
                Err(e) => {
                    self.failed += 1;
                    return Err(SendError::Loan(e));
                }
            },
        };
        f(sample.payload_mut());
        if let Err(e) = sample.send() {
            self.failed += 1;
            return Err(SendError::Send(e));
        }
        self.sent += 1;
        self.bell.ring();
        // iceoryx2's notify costs a lock and a walk of the listener slots even without
        // listeners; the doorbell knows whether any receiver waits on the event.
        if self.bell.has_other_waiters() {
            self.notifier.notify().map_err(SendError::Notify)?;
        }
        Ok(())
    }

    /// Sends a copy of `value` (see [`send_with`](Self::send_with)).
    pub fn send(&mut self, value: &T) -> Result<(), SendError> {
        self.send_with(|s| *s = *value)
    }

    /// Subscribers currently connected to the sample service (all processes).
    pub fn subscriber_count(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// Subscribers that take part in the loop: all but the onlookers (ports named
    /// [`ONLOOKER_PORT`], e.g. the recorder).
    pub fn loop_subscriber_count(&self) -> usize {
        let mut n = 0;
        self.service.dynamic_config().list_subscribers(|d| {
            if d.subscriber_name.as_str() != ONLOOKER_PORT {
                n += 1;
            }
            CallbackProgression::Continue
        });
        n
    }

    /// Samples sent so far.
    pub fn sent(&self) -> u64 {
        self.sent
    }

    /// Sends that failed (loan, delivery or injected) so far.
    pub fn failed(&self) -> u64 {
        self.failed
    }
}

/// Waits for something a poll function produces, following a [`WaitStrategy`], sleeping on
/// the doorbell (or on an iceoryx2 listener for [`WaitStrategy::Event`]) when it blocks.
pub struct Waiter {
    config: WaitConfig,
    bell: Doorbell,
    /// iceoryx2's event, only for [`WaitStrategy::Event`] (a listener that exists makes every
    /// send cost a datagram, so the other strategies do not create one).
    event: Option<EventWait>,
    /// Samples found by the poll after a wait that timed out without a wake-up.
    unwoken: u64,
}

/// An iceoryx2 listener and its descriptor, waited on with `select`: its timeout is exact to
/// microseconds, whereas the listener's own `timed_wait` (a socket receive timeout) is
/// rounded up to whole kernel ticks.
struct EventWait {
    listener: Listener<Ipc>,
    wake_fd: FileDescriptorSet,
}

impl EventWait {
    fn new(listener: Listener<Ipc>) -> Self {
        let wake_fd = FileDescriptorSet::new();
        if let Ok(guard) = wake_fd.add(&listener) {
            // The guard would remove the descriptor when dropped; the set must keep it for
            // the listener's whole life (both live in this struct, which closes neither).
            std::mem::forget(guard);
        }
        Self { listener, wake_fd }
    }

    /// Sleeps until a notification or `slice`; `Ok(true)` if woken by one.
    fn wait(&self, slice: Duration) -> Result<bool, RecvError> {
        let woken = match self.wake_fd.timed_wait(slice, FileEvent::Read, |_| {}) {
            Ok(ready) => ready > 0,
            Err(FileDescriptorSetWaitError::Interrupt) => true,
            Err(e) => return Err(RecvError::Select(e)),
        };
        // Consume the notifications (non-blocking) so the descriptor is quiet again.
        match self.listener.try_wait(|_| {}) {
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(woken),
            Err(e) => Err(RecvError::Wait(e)),
        }
    }
}

impl std::fmt::Debug for Waiter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Waiter")
            .field("config", &self.config)
            .field("event", &self.event.is_some())
            .field("unwoken", &self.unwoken)
            .finish()
    }
}

impl Waiter {
    /// A waiter on `bell` (the doorbell of what `poll` reads); `listener` (that service's
    /// iceoryx2 event listener) is needed for [`WaitStrategy::Event`] only. Without it, an
    /// `event` waiter falls back to the doorbell.
    pub fn new(bell: Doorbell, listener: Option<Listener<Ipc>>, config: WaitConfig) -> Self {
        Self {
            config,
            bell,
            event: listener.map(EventWait::new),
            unwoken: 0,
        }
    }

    /// Samples a blocking wait found only when it timed out, with no notification: the
    /// signature of a lost wake-up (or of a sample sent just as the wait ended). A receiver
    /// that blocks for long slices would have been late by up to a slice for each.
    pub fn unwoken(&self) -> u64 {
        self.unwoken
    }

    /// The strategy in use.
    pub fn config(&self) -> WaitConfig {
        self.config
    }

    /// A mark for [`wait_since`](Self::wait_since): the doorbell's counter now.
    pub fn mark(&self) -> WakeMark {
        WakeMark(self.bell.seen())
    }

    /// Like [`wait_for`](Self::wait_for), but for something sent after `mark` was taken (the
    /// answer to a sample published after it): a blocking strategy then sleeps at once,
    /// without polling first, since anything sent after the mark also rang after it. What
    /// was already queued at the mark is found only at the next ring or at the timeout.
    pub fn wait_since<R>(
        &mut self,
        mark: WakeMark,
        timeout: Duration,
        poll: impl FnMut() -> Result<Option<R>, RecvError>,
    ) -> Result<Option<R>, RecvError> {
        self.wait_since_until(mark, Instant::now().checked_add(timeout), poll)
    }

    /// [`wait_since`](Self::wait_since) until the instant `deadline` (`None`: no deadline).
    /// With `--wait futex` the doorbell's wait ends exactly there, so a caller that has armed
    /// its own timer for that instant (the driver's tick timer) adds no earlier kernel timer.
    pub fn wait_since_until<R>(
        &mut self,
        mark: WakeMark,
        deadline: Option<Instant>,
        mut poll: impl FnMut() -> Result<Option<R>, RecvError>,
    ) -> Result<Option<R>, RecvError> {
        if self.config.strategy != WaitStrategy::Futex {
            let timeout = deadline.map_or(Duration::MAX, |d| {
                d.saturating_duration_since(Instant::now())
            });
            return self.wait_for(timeout, poll);
        }
        if stop_requested() {
            return Err(RecvError::Stop);
        }
        let expired = |now: Instant| deadline.is_some_and(|d| now >= d);
        self.block(&mut poll, deadline, &expired, Some(mark.0))
    }

    /// Calls `poll` until it yields `Some`, waiting in between according to the strategy,
    /// but never longer than `timeout` in total (`Ok(None)` then). Returns
    /// [`RecvError::Stop`] once a stop is requested. `poll` is called at least once, even
    /// with a zero timeout.
    pub fn wait_for<R>(
        &mut self,
        timeout: Duration,
        mut poll: impl FnMut() -> Result<Option<R>, RecvError>,
    ) -> Result<Option<R>, RecvError> {
        // Read before the first poll, so a futex wait right after it needs no second poll.
        let seen = self.bell.seen();
        if let Some(r) = poll()? {
            return Ok(Some(r));
        }
        if stop_requested() {
            return Err(RecvError::Stop);
        }
        let start = Instant::now();
        // `checked_add` so that `Duration::MAX` means "no timeout" instead of panicking.
        let deadline = start.checked_add(timeout);
        let expired = |now: Instant| deadline.is_some_and(|d| now >= d);

        match self.config.strategy {
            WaitStrategy::Busy | WaitStrategy::Yield => {
                let yield_cpu = self.config.strategy == WaitStrategy::Yield;
                self.spin(&mut poll, deadline, None, yield_cpu)
            }
            WaitStrategy::Futex => self.block(&mut poll, deadline, &expired, Some(seen)),
            WaitStrategy::Event => self.block(&mut poll, deadline, &expired, None),
            WaitStrategy::SpinBlock => {
                let spin_end = start.checked_add(self.config.spin);
                if let Some(r) = self.spin(&mut poll, deadline, spin_end, false)? {
                    return Ok(Some(r));
                }
                if expired(Instant::now()) {
                    return Ok(None);
                }
                self.block(&mut poll, deadline, &expired, None)
            }
        }
    }

    /// Spins on `poll` until it yields, `deadline` passes (→ `None`) or `spin_end` passes
    /// (→ `None`, caller continues).
    fn spin<R>(
        &mut self,
        poll: &mut impl FnMut() -> Result<Option<R>, RecvError>,
        deadline: Option<Instant>,
        spin_end: Option<Instant>,
        yield_cpu: bool,
    ) -> Result<Option<R>, RecvError> {
        let end = match (deadline, spin_end) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
        let mut next_stop_check = Instant::now() + SPIN_STOP_POLL;
        loop {
            if let Some(r) = poll()? {
                return Ok(Some(r));
            }
            if yield_cpu {
                std::thread::yield_now();
            } else {
                core::hint::spin_loop();
            }
            let now = Instant::now();
            if end.is_some_and(|e| now >= e) {
                return Ok(None);
            }
            if now >= next_stop_check {
                if stop_requested() {
                    return Err(RecvError::Stop);
                }
                next_stop_check = now + SPIN_STOP_POLL;
            }
        }
    }

    /// Blocks on the doorbell (or the iceoryx2 event) between polls. `polled`: the doorbell
    /// counter read before a poll that has just found nothing (the first poll is skipped).
    fn block<R>(
        &mut self,
        poll: &mut impl FnMut() -> Result<Option<R>, RecvError>,
        deadline: Option<Instant>,
        expired: &impl Fn(Instant) -> bool,
        mut polled: Option<u32>,
    ) -> Result<Option<R>, RecvError> {
        let mut woken = true;
        loop {
            // The doorbell is read before the poll: a ring after the read makes the wait
            // below return at once, one before it is seen by the poll. An iceoryx2
            // notification that arrives between the poll and the wait stays pending in the
            // listener. Either way: no lost wake-up.
            let seen = match polled.take() {
                Some(seen) => seen,
                None => {
                    let seen = self.bell.seen();
                    if let Some(r) = poll()? {
                        if !woken {
                            self.unwoken += 1;
                        }
                        return Ok(Some(r));
                    }
                    seen
                }
            };
            if stop_requested() {
                return Err(RecvError::Stop);
            }
            let now = Instant::now();
            if expired(now) {
                return Ok(None);
            }
            // The slice's end as an instant: the doorbell's timer expires at the deadline
            // itself, not a syscall's entry later.
            let slice_end = now + STOP_POLL;
            let until = deadline.map_or(slice_end, |d| d.min(slice_end));
            woken = match (&self.event, self.config.strategy) {
                (Some(event), WaitStrategy::Event) => event.wait(until - now)?,
                _ => self.bell.wait_until(seen, until) != Wake::TimedOut,
            };
        }
    }
}

/// A receiver's doorbell counter at some moment ([`SampleRx::mark`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WakeMark(u32);

/// Subscriber of `T` plus the wake-up listener and the wait strategy.
#[derive(Debug)]
pub struct SampleRx<T: Contract> {
    subscriber: Subscriber<Ipc, T, ()>,
    waiter: Waiter,
    service: shared_types::SampleService<T>,
    received: u64,
}

impl<T: Contract> SampleRx<T> {
    /// Opens `T`'s services and doorbell (creating them if needed) and creates the subscriber
    /// (and, for [`WaitStrategy::Event`], the listener).
    ///
    /// The subscriber only sees samples sent after this returns (history 0); a sender that
    /// must not lose the first sample waits for [`SampleTx::subscriber_count`].
    pub fn open(node: &Node<Ipc>, wait: WaitConfig) -> Result<Self, EndpointOpenError> {
        Self::open_at(node, T::SERVICE, wait)
    }

    /// [`open`](Self::open) on the service named `name` instead of `T`'s own (a stage of a
    /// `--topology` beyond the default loop).
    pub fn open_at(
        node: &Node<Ipc>,
        name: &'static str,
        wait: WaitConfig,
    ) -> Result<Self, EndpointOpenError> {
        let service = open_sample_service_at::<T>(node, name)?;
        let wake_service = wake_name::<T>(name);
        let wake = open_wake_service_at(node, wake_service)?;
        // The loop's short queue, not the service's maximum (the recorder's).
        let subscriber = service
            .subscriber_builder()
            .buffer_size(STAGE_BUFFER_SIZE)
            .create()
            .map_err(|source| EndpointOpenError::Subscriber {
                service: name,
                source,
            })?;
        let listener = match wait.strategy {
            WaitStrategy::Event => Some(wake.listener_builder().create().map_err(|source| {
                EndpointOpenError::Listener {
                    service: wake_service,
                    source,
                }
            })?),
            _ => None,
        };
        let mut bell = open_doorbell(node, name)?;
        if listener.is_some() {
            bell.register_other_waiter();
        }
        Ok(Self {
            subscriber,
            waiter: Waiter::new(bell, listener, wait),
            service,
            received: 0,
        })
    }

    /// Next sample in send order, waiting according to the strategy but at most `timeout`.
    /// `Ok(None)` on timeout, [`RecvError::Stop`] after SIGINT/SIGTERM. Copies the sample
    /// out (about 1 KiB) and releases the shared-memory slot at once.
    pub fn recv(&mut self, timeout: Duration) -> Result<Option<T>, RecvError> {
        self.recv_with(None, Instant::now().checked_add(timeout))
    }

    /// The receive of [`recv`](Self::recv) (no mark), [`recv_since`](Self::recv_since) and
    /// [`recv_since_until`](Self::recv_since_until); `deadline` `None`: none.
    fn recv_with(
        &mut self,
        mark: Option<WakeMark>,
        deadline: Option<Instant>,
    ) -> Result<Option<T>, RecvError> {
        let subscriber = &self.subscriber;
        let poll = || {
            subscriber
                .receive()
                .map(|s| s.map(|s| *s.payload()))
                .map_err(RecvError::Receive)
        };
        let got = match mark {
            Some(m) => self.waiter.wait_since_until(m, deadline, poll)?,
            None => {
                let timeout = deadline.map_or(Duration::MAX, |d| {
                    d.saturating_duration_since(Instant::now())
                });
                self.waiter.wait_for(timeout, poll)?
            }
        };
        if got.is_some() {
            self.received += 1;
        }
        Ok(got)
    }

    /// The doorbell's counter now, for [`recv_since`](Self::recv_since). Take it *before*
    /// publishing what the sample to wait for answers.
    pub fn mark(&self) -> WakeMark {
        self.waiter.mark()
    }

    /// [`recv`](Self::recv) for a sample sent after `mark`: with `--wait futex` it sleeps at
    /// once instead of first polling a queue that cannot hold it yet (one iceoryx2 receive
    /// less on the driver's path from publishing to its command). A sample that was
    /// already queued at the mark is returned only at the next ring or at the timeout.
    pub fn recv_since(
        &mut self,
        mark: WakeMark,
        timeout: Duration,
    ) -> Result<Option<T>, RecvError> {
        self.recv_with(Some(mark), Instant::now().checked_add(timeout))
    }

    /// [`recv_since`](Self::recv_since) until the instant `deadline` (see
    /// [`Waiter::wait_since_until`]).
    pub fn recv_since_until(
        &mut self,
        mark: WakeMark,
        deadline: Instant,
    ) -> Result<Option<T>, RecvError> {
        self.recv_with(Some(mark), Some(deadline))
    }

    /// Next sample if one is queued; never waits.
    pub fn try_recv(&mut self) -> Result<Option<T>, RecvError> {
        let got = self
            .subscriber
            .receive()
            .map(|s| s.map(|s| *s.payload()))
            .map_err(RecvError::Receive)?;
        if got.is_some() {
            self.received += 1;
        }
        Ok(got)
    }

    /// Drains the queue and returns the newest sample with the number of older ones skipped
    /// (latest-value semantics for real-time consumers); `None` if the queue was empty.
    pub fn try_recv_latest(&mut self) -> Result<Option<(T, u64)>, RecvError> {
        let mut latest = None;
        let mut skipped = 0;
        while let Some(s) = self.try_recv()? {
            if latest.replace(s).is_some() {
                skipped += 1;
            }
        }
        Ok(latest.map(|s| (s, skipped)))
    }

    /// Publishers currently connected to the sample service.
    pub fn publisher_count(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    /// Samples received so far.
    pub fn received(&self) -> u64 {
        self.received
    }

    /// The wait strategy in use.
    pub fn wait_config(&self) -> WaitConfig {
        self.waiter.config()
    }

    /// Samples found only when a blocking wait timed out ([`Waiter::unwoken`]).
    pub fn unwoken(&self) -> u64 {
        self.waiter.unwoken()
    }
}
