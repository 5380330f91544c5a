//! The wake variants of the experiment: what waking the next process costs, variant by
//! variant, with everything else held fixed. Three processes A → B → C → A (the plant's, estimator's and
//! controller's seats), all on core 0, forward one 1 KiB `#[repr(C)]` payload ([`Payload`]:
//! stamps + filler, copied out of and written into shared memory like a real sample). A
//! paces like the driver (`bench::pace::Pacer`, 1 kHz) or runs unpaced (next sample as
//! soon as the answer is back) and records the round trip; each role records its CPU
//! (`bench::meter::Meter`). The loops are `bench::relay`'s, as in the bench's rings.
//!
//! The variants ([`Variant`]) differ only in how the receiver is woken:
//!
//! | variant | payload | wake |
//! |---|---|---|
//! | `futex` | slots in one POSIX shm segment | one futex word per hop (the bench's futex floor, `bench::floor`) |
//! | `eventfd` | slots in one POSIX shm segment | one eventfd per stage, blocking `read` |
//! | `uds` | stream socket | blocking `read` (the bench's UDS ring, `bench::uds`) |
//! | `ix2-doorbell` | iceoryx2 pub-sub | doorbell (the existing ring, `--wait futex`) |
//! | `ix2-event-select` | iceoryx2 pub-sub | default event, `select` on its fd (ring, `--wait event`) |
//! | `ix2-event-blocking` | iceoryx2 pub-sub | default event, `Listener::blocking_wait` |
//! | `ix2-event-timed` | iceoryx2 pub-sub | default event, `Listener::timed_wait(period)` |
//! | `ix2-sem-blocking` | iceoryx2 pub-sub | semaphore event ([`SemIpc`]), `blocking_wait` |
//! | `ix2-sem-timed` | iceoryx2 pub-sub | semaphore event, `timed_wait(period)` |
//!
//! `wake-floor floor-stage` runs the variants marked as its own ([`Variant::native`]) and the
//! futex floor (the bench's); the other three are the bench's `uds-stage` and `ring-stage`
//! roles (subcommands of this binary too), so that the floor and the baselines are the same
//! code.
//!
//! Stop protocol and hello: `bench::floor`'s.
//!
//! Blocking variants (`eventfd`, `*-blocking`) wait without a deadline, also in the head: an
//! answer that comes after its tick is taken late (counted as after-deadline), never missed.

use std::os::fd::{AsRawFd, OwnedFd};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use bench::floor::{hops, run_stage, Link, Payload, Slots, HOPS};
use bench::relay::{HeadArgs, SeatArgs};
use bench::ring::Stage;
use bench::role::write_json;
use iceoryx2::node::{Node, NodeBuilder, NodeState};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{CallbackProgression, NodeName, ServiceName};
use iceoryx2::service::port_factory::event::PortFactory as EventService;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use iceoryx2::service::port_factory::PortFactory as _;

/// How the receiver of a hop is woken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, clap::ValueEnum)]
pub enum Variant {
    /// Payload in shm, a futex word per hop: the physical floor of a blocking wake.
    #[value(name = "futex")]
    Futex,
    /// Payload in shm, an eventfd per stage (blocking `read`).
    #[value(name = "eventfd")]
    Eventfd,
    /// The UDS ring (stream sockets, blocking reads): `uds-stage`.
    #[value(name = "uds")]
    Uds,
    /// iceoryx2 samples + doorbell: `ring-stage --wait futex`.
    #[value(name = "ix2-doorbell")]
    Ix2Doorbell,
    /// iceoryx2 samples + default event waited with `select`: `ring-stage --wait event`.
    #[value(name = "ix2-event-select")]
    Ix2EventSelect,
    /// iceoryx2 samples + default event, `Listener::blocking_wait`.
    #[value(name = "ix2-event-blocking")]
    Ix2EventBlocking,
    /// iceoryx2 samples + default event, `Listener::timed_wait(period)`.
    #[value(name = "ix2-event-timed")]
    Ix2EventTimed,
    /// iceoryx2 samples + semaphore event, `Listener::blocking_wait`.
    #[value(name = "ix2-sem-blocking")]
    Ix2SemBlocking,
    /// iceoryx2 samples + semaphore event, `Listener::timed_wait(period)`.
    #[value(name = "ix2-sem-timed")]
    Ix2SemTimed,
}

impl Variant {
    /// Every variant, in table order.
    pub const ALL: [Variant; 9] = [
        Variant::Futex,
        Variant::Eventfd,
        Variant::Uds,
        Variant::Ix2Doorbell,
        Variant::Ix2EventSelect,
        Variant::Ix2EventBlocking,
        Variant::Ix2EventTimed,
        Variant::Ix2SemBlocking,
        Variant::Ix2SemTimed,
    ];

    /// The name `--variant` takes (and the `strategy` of its report entries).
    pub fn name(self) -> &'static str {
        match self {
            Self::Futex => "futex",
            Self::Eventfd => "eventfd",
            Self::Uds => "uds",
            Self::Ix2Doorbell => "ix2-doorbell",
            Self::Ix2EventSelect => "ix2-event-select",
            Self::Ix2EventBlocking => "ix2-event-blocking",
            Self::Ix2EventTimed => "ix2-event-timed",
            Self::Ix2SemBlocking => "ix2-sem-blocking",
            Self::Ix2SemTimed => "ix2-sem-timed",
        }
    }

    /// From [`name`](Self::name).
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|v| v.name() == s)
    }

    /// Whether `floor-stage` runs it (the others are `uds-stage` / `ring-stage`).
    pub fn native(self) -> bool {
        !matches!(self, Self::Uds | Self::Ix2Doorbell | Self::Ix2EventSelect)
    }

    /// Whether the receivers block without a timeout.
    pub fn blocking(self) -> bool {
        matches!(
            self,
            Self::Eventfd | Self::Uds | Self::Ix2EventBlocking | Self::Ix2SemBlocking
        )
    }

    /// Why the variant may fail where the others do not, for the report.
    pub fn failure_hint(self) -> Option<&'static str> {
        match self {
            Self::Ix2SemTimed => Some(
                "iceoryx2's semaphore timed_wait (Monotonic clock) is an adaptive wait: up to 10,000 sched_yield calls, then 100 µs sleeps; a SCHED_FIFO waiter yields only to its own priority, so with the loop's stepped priorities on one core the lower-priority stage it waits for never runs (with equal priorities it does)",
            ),
            _ => None,
        }
    }

    /// What carries the payload and what wakes the receiver, for the report.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Futex => "shm slots + futex word per hop (FUTEX_WAKE / FUTEX_WAIT)",
            Self::Eventfd => "shm slots + eventfd per stage (write / blocking read)",
            Self::Uds => "Unix stream sockets, blocking read (uds_ring; loop's payload sizes)",
            Self::Ix2Doorbell => {
                "iceoryx2 pub-sub + doorbell (iceoryx2_ring --wait futex; loop's payloads)"
            }
            Self::Ix2EventSelect => {
                "iceoryx2 pub-sub + default event, select() on its fd (iceoryx2_ring --wait event; loop's payloads)"
            }
            Self::Ix2EventBlocking => "iceoryx2 pub-sub + default event (Unix datagram), Listener::blocking_wait",
            Self::Ix2EventTimed => "iceoryx2 pub-sub + default event (Unix datagram), Listener::timed_wait(period)",
            Self::Ix2SemBlocking => "iceoryx2 pub-sub + semaphore event, Listener::blocking_wait",
            Self::Ix2SemTimed => "iceoryx2 pub-sub + semaphore event, Listener::timed_wait(period)",
        }
    }
}

/// Arguments of `wake-floor floor-stage`.
#[derive(Debug, Clone, clap::Args)]
pub struct FloorArgs {
    /// Wake variant (`uds`, `ix2-doorbell` and `ix2-event-select` are run by `uds-stage` and
    /// `ring-stage`, not here).
    #[arg(long, value_enum)]
    pub variant: Variant,
    /// Role of this process: a (head), b or c.
    #[arg(long, value_enum)]
    pub role: Stage,
    /// Name of this ring's resources (the same for its three processes, fresh for each
    /// ring): shm `<id>.slots` and doorbells `<id>.<hop>.bell`, iceoryx2 services
    /// `floor/<id>/<hop>`.
    #[arg(long, default_value = "armfloor")]
    pub id: String,
    /// iceoryx2 domain (the semaphore variants use `<domain>-sem`: another service type).
    #[arg(long, default_value = "armbench", value_parser = arm_ipc::parse_domain)]
    pub domain: String,
    #[command(flatten)]
    pub seat: SeatArgs,
    #[command(flatten)]
    pub head: HeadArgs,
    /// Timed variants: the timeout of each `timed_wait` [µs] (the loop's period at 1 kHz).
    #[arg(long, default_value_t = 1000)]
    pub slice_us: u64,
    /// eventfd: the eventfds of A, B and C (each stage's inbox), inherited from the process
    /// that created them without `EFD_CLOEXEC`.
    #[arg(long, value_delimiter = ',')]
    pub eventfds: Vec<i32>,
    /// Where to write this process's `bench::role::RoleResult` (JSON).
    #[arg(long)]
    pub result: PathBuf,
}

/// Three eventfds (A's, B's, C's inbox), blocking and *inheritable* (no `EFD_CLOEXEC`): a
/// ring's processes spawned while they are open get them, numbers passed in `--eventfds`.
pub fn inheritable_eventfds() -> Result<Vec<nix::sys::eventfd::EventFd>> {
    use nix::sys::eventfd::{EfdFlags, EventFd};
    (0..3)
        .map(|_| EventFd::from_value_and_flags(0, EfdFlags::empty()).context("creating an eventfd"))
        .collect()
}

/// Runs one stage of variant `args.variant` and writes its result.
pub fn run_floor(args: &FloorArgs) -> Result<()> {
    if args.variant == Variant::Futex {
        return bench::floor::run_floor(&bench::floor::FloorArgs {
            role: args.role,
            id: args.id.clone(),
            seat: args.seat,
            head: args.head,
            result: args.result.clone(),
        });
    }
    args.seat.take()?;
    // Installs the SIGINT/SIGTERM latch (iceoryx2's handler) before anything blocks.
    let _ = arm_ipc::stop_requested();
    let result = match args.variant {
        Variant::Eventfd => {
            let mut l = EventfdLink::open(args)?;
            run_stage(args.role, &args.head, &mut l)?
        }
        Variant::Ix2EventBlocking | Variant::Ix2EventTimed => {
            let (node, _) = arm_ipc::create_node(&args.domain, &node_name(args))
                .context("creating the iceoryx2 node")?;
            let mut l = Ix2Link::open(args, node)?;
            run_stage(args.role, &args.head, &mut l)?
        }
        Variant::Ix2SemBlocking | Variant::Ix2SemTimed => {
            let node = sem_node(args)?;
            let mut l = Ix2Link::open(args, node)?;
            run_stage(args.role, &args.head, &mut l)?
        }
        Variant::Futex | Variant::Uds | Variant::Ix2Doorbell | Variant::Ix2EventSelect => bail!(
            "--variant {} is run by `wake-floor {}`, not floor-stage",
            args.variant.name(),
            if args.variant == Variant::Uds {
                "uds-stage"
            } else {
                "ring-stage"
            }
        ),
    };
    write_json(&args.result, &result)
}

// ---------------------------------------------------------------------------------------
// eventfd: payload slots in the bench's shm segment, an eventfd per stage.

/// A stage's hops in the shm segment, woken by eventfds (the counts are kept locally).
struct EventfdLink {
    slots: Slots,
    inbox: OwnedFd,
    next: OwnedFd,
    in_hop: usize,
    out_hop: usize,
    /// Messages sent on the outbox hop.
    sent: u64,
    /// Messages taken from the inbox hop (the next one is in slot `received % SLOTS`).
    received: u64,
    /// Messages announced (read from the eventfd) but not taken yet.
    pending: u64,
}

impl EventfdLink {
    fn open(args: &FloorArgs) -> Result<Self> {
        let (in_hop, out_hop) = hops(args.role)?;
        let fds = &args.eventfds;
        if fds.len() != 3 || fds.iter().any(|&f| f < 0) {
            bail!("--eventfds needs the three eventfds of A, B and C, got {fds:?}");
        }
        let mut sorted = fds.clone();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.len() != 3 {
            bail!("--eventfds {fds:?}: the three must differ");
        }
        // fds[i] is the inbox of stage i (A = 0, B = 1, C = 2), which is also the index of
        // the stage's outbox hop (ab = 0, bc = 1, ca = 2).
        Ok(Self {
            slots: Slots::open(&args.id)?,
            inbox: adopt_eventfd(fds[out_hop])?,
            next: adopt_eventfd(fds[(out_hop + 1) % 3])?,
            in_hop,
            out_hop,
            sent: 0,
            received: 0,
            pending: 0,
        })
    }
}

impl Link for EventfdLink {
    fn send(&mut self, p: &Payload) -> Result<()> {
        self.slots.write(self.out_hop, self.sent, p);
        nix::unistd::write(&self.next, &1u64.to_ne_bytes()).context("writing the eventfd")?;
        self.sent += 1;
        Ok(())
    }

    fn recv(&mut self, _until: Instant) -> Result<Option<Payload>> {
        if self.pending == 0 {
            let mut buf = [0u8; 8];
            match nix::unistd::read(self.inbox.as_raw_fd(), &mut buf) {
                // The counter: messages written since the last read.
                Ok(8) => self.pending = u64::from_ne_bytes(buf),
                Ok(n) => bail!("eventfd read returned {n} bytes"),
                Err(nix::errno::Errno::EINTR) => return Ok(None),
                Err(e) => return Err(e).context("reading the eventfd"),
            }
        }
        self.pending = self.pending.saturating_sub(1);
        let p = self.slots.read(self.in_hop, self.received);
        self.received += 1;
        Ok(Some(p))
    }
}

/// Takes ownership of eventfd `fd`, inherited from the harness.
#[allow(unsafe_code)]
fn adopt_eventfd(fd: i32) -> Result<OwnedFd> {
    use std::os::fd::FromRawFd;
    // Only an open eventfd of this process is adopted: its /proc entry says what it is.
    let what = std::fs::read_link(format!("/proc/self/fd/{fd}"))
        .with_context(|| format!("--eventfds: descriptor {fd} is not open in this process"))?;
    if what.as_os_str() != "anon_inode:[eventfd]" {
        bail!(
            "--eventfds: descriptor {fd} is {}, not an eventfd",
            what.display()
        );
    }
    // SAFETY: `fd` is open in this process and is an eventfd (checked above). It was
    // inherited across exec from the process that created it for this ring and named it on
    // the command line; nothing else in this process knows or uses that number, and the
    // caller adopts each of the (distinct, checked) numbers once, so the `OwnedFd` is its
    // only owner and closes it exactly once.
    Ok(unsafe { OwnedFd::from_raw_fd(fd) })
}

// ---------------------------------------------------------------------------------------
// iceoryx2: publish-subscribe samples, woken by the service type's event.

/// iceoryx2's `ipc::Service` with one change: its event is the semaphore event
/// (`SemaphoreShmCountingBitSet`, a POSIX semaphore in shared memory) instead of the Unix
/// datagram socket. Copied from `iceoryx2::service::ipc` 0.10.
#[derive(Debug, Clone)]
pub struct SemIpc {}

mod sem_service {
    use core::fmt::Debug;
    use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
    use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
    use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
    use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
    use iceoryx2_cal::{
        arc_sync_policy, bag, dynamic_storage, event, hash, monitoring, reactor,
        resizable_shared_memory, serialize, shared_memory, static_storage, zero_copy_connection,
    };

    use super::SemIpc;

    impl iceoryx2::service::Service for SemIpc {
        type StaticStorage = static_storage::recommended::Ipc;
        type ConfigSerializer = serialize::recommended::Recommended;
        type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
            dynamic_storage::recommended::PersistentIpc<T>;
        type Bag = bag::recommended::Recommended;
        type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
            dynamic_storage::recommended::Ipc<T>;
        type ServiceNameHasher = hash::recommended::Recommended;
        type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
        type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
        type Connection = zero_copy_connection::recommended::Ipc;
        // The one change.
        type Event = event::SemaphoreShmCountingBitSet;
        type Monitoring = monitoring::recommended::Ipc;
        type Reactor = reactor::recommended::Ipc;
        type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> =
            arc_sync_policy::single_threaded::SingleThreaded<T>;
        type BlackboardMgmt<KeyType: Send + Sync + Debug + ZeroCopySend + 'static> =
            dynamic_storage::recommended::Ipc<KeyType>;
        type BlackboardPayload = shared_memory::recommended::Ipc<BumpAllocator>;
        type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
    }

    impl iceoryx2::service::internal::ServiceInternal<SemIpc> for SemIpc {}
}

fn node_name(args: &FloorArgs) -> String {
    format!("floor-{}", args.role.name())
}

/// The domain of the semaphore variants: nodes of another service type get their own, so
/// that the `ipc::Service` processes' dead-node cleanup never handles their resources.
pub fn sem_domain(domain: &str) -> String {
    format!("{domain}-sem")
}

/// A node of [`SemIpc`] in [`sem_domain`], after removing that domain's dead nodes.
fn sem_node(args: &FloorArgs) -> Result<Node<SemIpc>> {
    let domain = sem_domain(&args.domain);
    let config = arm_ipc::domain_config(&domain)?;
    let mut dead = Vec::new();
    let _ = Node::<SemIpc>::list(&config, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    });
    for view in dead {
        let _ = view.try_remove_stale_resources();
    }
    let name = node_name(args);
    let node = NodeBuilder::new()
        .name(&NodeName::new(&name).map_err(|e| anyhow!("node name {name:?}: {e:?}"))?)
        .config(&config)
        .create::<SemIpc>()
        .map_err(|e| anyhow!("creating the iceoryx2 node in {domain}: {e:?}"))?;
    arm_ipc::restrict_to_owner(&domain);
    Ok(node)
}

struct Ix2Link<S: iceoryx2::service::Service> {
    publisher: Publisher<S, Payload, ()>,
    subscriber: Subscriber<S, Payload, ()>,
    notifier: Notifier<S>,
    listener: Listener<S>,
    out_service: PortFactory<S, Payload, ()>,
    out_wake: EventService<S>,
    in_service: PortFactory<S, Payload, ()>,
    /// `Some(period)`: `timed_wait`; `None`: `blocking_wait`.
    slice: Option<Duration>,
    /// Samples may be queued whose notification was consumed already (or never reached
    /// this listener: sent between the subscriber's creation and the listener's), so look
    /// before waiting.
    maybe_more: bool,
    // Dropped after its ports.
    _node: Node<S>,
}

fn ix2_name(s: &str) -> Result<ServiceName> {
    ServiceName::new(s).map_err(|e| anyhow!("service name {s:?}: {e:?}"))
}

impl<S: iceoryx2::service::Service> Ix2Link<S> {
    fn open(args: &FloorArgs, node: Node<S>) -> Result<Self> {
        let (in_hop, out_hop) = hops(args.role)?;
        let pubsub = |hop: usize| -> Result<PortFactory<S, Payload, ()>> {
            let name = format!("floor/{}/{}", args.id, HOPS[hop]);
            node.service_builder(&ix2_name(&name)?)
                .publish_subscribe::<Payload>()
                .history_size(0)
                .subscriber_max_buffer_size(4)
                .subscriber_max_borrowed_samples(2)
                .enable_safe_overflow(true)
                .max_publishers(1)
                .max_subscribers(2)
                .max_nodes(4)
                .open_or_create()
                .map_err(|e| anyhow!("{name}: {e:?}"))
        };
        let wake = |hop: usize| {
            let name = format!("floor/{}/{}/wake", args.id, HOPS[hop]);
            node.service_builder(&ix2_name(&name)?)
                .event()
                .max_notifiers(1)
                .max_listeners(2)
                .max_nodes(4)
                .disable_deadline()
                .disable_notifier_created_event()
                .disable_notifier_dropped_event()
                .disable_notifier_dead_event()
                .open_or_create()
                .map_err(|e| anyhow!("{name}: {e:?}"))
        };
        // Subscribe (and listen) before publishing, so nothing upstream is lost.
        let in_service = pubsub(in_hop)?;
        let subscriber = in_service
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow!("subscriber: {e:?}"))?;
        let listener = wake(in_hop)?
            .listener_builder()
            .create()
            .map_err(|e| anyhow!("listener: {e:?}"))?;
        let out_service = pubsub(out_hop)?;
        let publisher = out_service
            .publisher_builder()
            .create()
            .map_err(|e| anyhow!("publisher: {e:?}"))?;
        let out_wake = wake(out_hop)?;
        let notifier = out_wake
            .notifier_builder()
            .create()
            .map_err(|e| anyhow!("notifier: {e:?}"))?;
        let slice = matches!(args.variant, Variant::Ix2EventTimed | Variant::Ix2SemTimed)
            .then(|| Duration::from_micros(args.slice_us.max(1)));
        Ok(Self {
            publisher,
            subscriber,
            notifier,
            listener,
            out_service,
            out_wake,
            in_service,
            slice,
            maybe_more: true,
            _node: node,
        })
    }

    fn take(&mut self) -> Result<Option<Payload>> {
        Ok(self
            .subscriber
            .receive()
            .map_err(|e| anyhow!("receive: {e:?}"))?
            .map(|s| *s.payload()))
    }
}

impl<S: iceoryx2::service::Service> Link for Ix2Link<S> {
    fn ready(&self) -> bool {
        self.out_service.dynamic_config().number_of_subscribers() > 0
            && self.out_wake.dynamic_config().number_of_listeners() > 0
            && self.in_service.dynamic_config().number_of_publishers() > 0
    }

    fn send(&mut self, p: &Payload) -> Result<()> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| anyhow!("loan: {e:?}"))?;
        sample
            .write_payload(*p)
            .send()
            .map_err(|e| anyhow!("send: {e:?}"))?;
        self.notifier
            .notify()
            .map_err(|e| anyhow!("notify: {e:?}"))?;
        Ok(())
    }

    fn recv(&mut self, until: Instant) -> Result<Option<Payload>> {
        // Each sample comes with one notification, which the wait consumes; a sample queued
        // behind the one taken last has had its notification consumed already.
        if self.maybe_more {
            if let Some(p) = self.take()? {
                return Ok(Some(p));
            }
            self.maybe_more = false;
        }
        loop {
            let waited = match self.slice {
                None => self.listener.blocking_wait(|_| {}),
                Some(slice) => {
                    let now = Instant::now();
                    if now >= until {
                        return Ok(None);
                    }
                    self.listener.timed_wait(|_| {}, slice.min(until - now))
                }
            };
            match waited {
                Ok(_) => {}
                Err(ListenerWaitError::InterruptSignal) => return Ok(None),
                Err(e) => bail!("listener wait: {e:?}"),
            }
            if let Some(p) = self.take()? {
                self.maybe_more = true;
                return Ok(Some(p));
            }
            if arm_ipc::stop_requested() {
                return Ok(None);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variants_round_trip_their_names() {
        for v in Variant::ALL {
            assert_eq!(Variant::from_name(v.name()), Some(v));
            let pv = clap::ValueEnum::to_possible_value(&v).expect("named");
            assert_eq!(pv.get_name(), v.name());
        }
        assert_eq!(
            Variant::ALL.iter().filter(|v| v.native()).count(),
            6,
            "uds, ix2-doorbell and ix2-event-select are the bench's stages"
        );
    }
}
