//! The wake-path floor: what waking the next process costs, variant by variant, with
//! everything else held fixed. Three processes A → B → C → A (the plant's, estimator's and
//! controller's seats), all on core 0, forward one 1 KiB `#[repr(C)]` payload ([`Payload`]:
//! stamps + filler, copied out of and written into shared memory like a real sample). A
//! paces like the plant ([`crate::pace::Pacer`], 1 kHz) or runs unpaced (next sample as
//! soon as the answer is back) and records the round trip; each role records its CPU
//! ([`crate::meter::Meter`]). The loops are [`crate::relay`]'s, as in the other rings.
//!
//! The variants ([`Variant`]) differ only in how the receiver is woken:
//!
//! | variant | payload | wake |
//! |---|---|---|
//! | `futex` | slots in one POSIX shm segment | one futex word per hop ([`arm_doorbell`]) |
//! | `eventfd` | slots in one POSIX shm segment | one eventfd per stage, blocking `read` |
//! | `uds` | stream socket | blocking `read` (the existing UDS ring, [`crate::uds`]) |
//! | `ix2-doorbell` | iceoryx2 pub-sub | doorbell (the existing ring, `--wait futex`) |
//! | `ix2-event-select` | iceoryx2 pub-sub | default event, `select` on its fd (ring, `--wait event`) |
//! | `ix2-event-blocking` | iceoryx2 pub-sub | default event, `Listener::blocking_wait` |
//! | `ix2-event-timed` | iceoryx2 pub-sub | default event, `Listener::timed_wait(period)` |
//! | `ix2-sem-blocking` | iceoryx2 pub-sub | semaphore event ([`SemIpc`]), `blocking_wait` |
//! | `ix2-sem-timed` | iceoryx2 pub-sub | semaphore event, `timed_wait(period)` |
//!
//! `arm-bench floor-stage` runs the variants marked as its own ([`Variant::native`]); the
//! other three are the existing `uds-stage` and `ring-stage` roles, which the harness
//! spawns for them so that the floor and the baselines are the same code.
//!
//! Stop protocol: the head's last message carries [`FLAG_STOP`]; each stage passes it on and
//! ends. Before the clock starts a hello ([`HELLO`]) goes once around the ring.
//!
//! Blocking variants (`eventfd`, `*-blocking`) wait without a deadline, also in the head: an
//! answer that comes after its tick is taken late (counted as after-deadline), never missed.

use std::os::fd::{AsRawFd, OwnedFd};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use arm_doorbell::{Doorbell, Wake};
use arm_ipc::monotonic_ns;
use iceoryx2::node::{Node, NodeBuilder, NodeState};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{
    CallbackProgression, FileName, NodeName, SemanticString, ServiceName, ZeroCopySend,
};
use iceoryx2::service::port_factory::event::PortFactory as EventService;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2_bb_posix::permission::Permission;
use iceoryx2_bb_posix::shared_memory::{
    CreationMode, SharedMemory, SharedMemoryBuilder, SharedMemoryCreationError,
};

use crate::relay::{
    run_forward, run_head, wait_connected, Answer, Forward, Got, Head, HeadArgs, Inbound, SeatArgs,
    RING_HOPS,
};
use crate::ring::Stage;
use crate::role::{write_json, RoleResult};

/// Size of the forwarded payload.
pub const PAYLOAD_BYTES: usize = 1024;

/// `seq` of the start-up hello.
pub const HELLO: u64 = u64::MAX - 1;

/// `flags` bit of the head's last message: pass it on and end.
pub const FLAG_STOP: u64 = 1;

/// XORed into `seq` to give [`Payload::check`].
const CHECK: u64 = 0x5a5a_a5a5_0f0f_f0f0;

/// Payload slots per hop in the shm segment, read in order (a queue, like the iceoryx2
/// subscriber's): a writer more than four messages ahead of its reader would overwrite one
/// unread; the ring has one message per hop in flight, two after a missed deadline.
const SLOTS: usize = 4;

/// Hops, in ring order; index into the shm segment.
const HOPS: [&str; 3] = ["ab", "bc", "ca"];

/// How long the hello may take to come around (start-up).
const HELLO_WITHIN: Duration = Duration::from_secs(15);

/// The forwarded sample: stamps, a check word and filler, 1 KiB.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("arm-bench::FloorPayload@v1")]
#[repr(C)]
pub struct Payload {
    /// Cycle number, or [`HELLO`].
    pub seq: u64,
    /// [`FLAG_STOP`].
    pub flags: u64,
    /// A published (monotonic ns).
    pub t_a_pub_ns: u64,
    /// B received.
    pub t_b_rx_ns: u64,
    /// B published.
    pub t_b_pub_ns: u64,
    /// C received.
    pub t_c_rx_ns: u64,
    /// C published.
    pub t_c_pub_ns: u64,
    /// `seq ^ CHECK`: the head checks the payload came back whole.
    pub check: u64,
    /// Written by the head each cycle (all `seq`), copied along by B and C.
    pub filler: [u64; 120],
}

const _: () = assert!(size_of::<Payload>() == PAYLOAD_BYTES);

impl Payload {
    /// The head's message `seq`, stamped now, filler written.
    pub fn new(seq: u64) -> Self {
        Self {
            seq,
            flags: 0,
            t_a_pub_ns: monotonic_ns(),
            t_b_rx_ns: 0,
            t_b_pub_ns: 0,
            t_c_rx_ns: 0,
            t_c_pub_ns: 0,
            check: seq ^ CHECK,
            filler: [seq; 120],
        }
    }

    /// Whether the message came back as the head wrote it.
    pub fn intact(&self) -> bool {
        self.check == self.seq ^ CHECK && self.filler.iter().all(|&w| w == self.seq)
    }

    fn is_stop(&self) -> bool {
        self.flags & FLAG_STOP != 0
    }
}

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

/// Arguments of `arm-bench floor-stage`.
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
    /// Where to write this process's [`RoleResult`] (JSON).
    #[arg(long)]
    pub result: PathBuf,
}

impl FloorArgs {
    fn slice(&self) -> Duration {
        Duration::from_micros(self.slice_us.max(1))
    }

    /// Index of this role's inbox hop (`HOPS`) and of its outbox hop.
    fn hops(&self) -> Result<(usize, usize)> {
        Ok(match self.role {
            Stage::A => (2, 0),
            Stage::B => (0, 1),
            Stage::C => (1, 2),
            Stage::Pong => bail!("the wake-path floor is a ring of roles a, b and c"),
        })
    }
}

/// The names of the shm resources of ring `id` (for cleaning up after it).
pub fn shm_names(id: &str) -> Vec<String> {
    let mut v = vec![format!("{id}.slots")];
    v.extend(HOPS.iter().map(|h| format!("{id}.{h}.bell")));
    v
}

/// Removes the shm resources of ring `id` (those that exist).
pub fn remove_shm(id: &str) {
    for n in shm_names(id) {
        if n.ends_with(".bell") {
            let _ = arm_doorbell::remove(&n);
        } else if let Ok(f) = FileName::new(n.as_bytes()) {
            let _ = SharedMemory::remove(&f);
        }
    }
}

/// Three eventfds (A's, B's, C's inbox), blocking and *inheritable* (no `EFD_CLOEXEC`): a
/// ring's processes spawned while they are open get them, numbers passed in `--eventfds`.
pub fn inheritable_eventfds() -> Result<Vec<nix::sys::eventfd::EventFd>> {
    use nix::sys::eventfd::{EfdFlags, EventFd};
    (0..3)
        .map(|_| EventFd::from_value_and_flags(0, EfdFlags::empty()).context("creating an eventfd"))
        .collect()
}

/// What a stage needs of its transport.
trait Link {
    /// Whether the ring is connected (the head waits for it before the hello).
    fn ready(&self) -> bool {
        true
    }
    /// Sends `p` to the next stage: writes it, then wakes the receiver.
    fn send(&mut self, p: &Payload) -> Result<()>;
    /// The next message from the previous stage, waiting until `until` at most; blocking
    /// variants wait as long as it takes. `Ok(None)`: the time passed, or a signal.
    fn recv(&mut self, until: Instant) -> Result<Option<Payload>>;
}

/// Runs one stage and writes its result.
pub fn run_floor(args: &FloorArgs) -> Result<()> {
    args.seat.take()?;
    // Installs the SIGINT/SIGTERM latch (iceoryx2's handler) before anything blocks.
    let _ = arm_ipc::stop_requested();
    let result = match args.variant {
        Variant::Futex => {
            let mut l = ShmLink::open(args, false)?;
            stage(args, &mut l)?
        }
        Variant::Eventfd => {
            let mut l = ShmLink::open(args, true)?;
            stage(args, &mut l)?
        }
        Variant::Ix2EventBlocking | Variant::Ix2EventTimed => {
            let (node, _) = arm_ipc::create_node(&args.domain, &node_name(args))
                .context("creating the iceoryx2 node")?;
            let mut l = Ix2Link::open(args, node)?;
            stage(args, &mut l)?
        }
        Variant::Ix2SemBlocking | Variant::Ix2SemTimed => {
            let node = sem_node(args)?;
            let mut l = Ix2Link::open(args, node)?;
            stage(args, &mut l)?
        }
        Variant::Uds | Variant::Ix2Doorbell | Variant::Ix2EventSelect => bail!(
            "--variant {} is run by `arm-bench {}`, not floor-stage",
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

fn stage<L: Link>(args: &FloorArgs, link: &mut L) -> Result<RoleResult> {
    match args.role {
        Stage::A => {
            connect(link)?;
            run_head(&mut FloorHead(link), &args.head, RING_HOPS)
        }
        Stage::B => run_forward(
            &mut FloorStage::new(link, |p, t_rx| {
                p.t_b_rx_ns = t_rx;
                p.t_b_pub_ns = monotonic_ns();
            }),
            "b",
        ),
        Stage::C => run_forward(
            &mut FloorStage::new(link, |p, t_rx| {
                p.t_c_rx_ns = t_rx;
                p.t_c_pub_ns = monotonic_ns();
            }),
            "c",
        ),
        Stage::Pong => bail!("the wake-path floor is a ring of roles a, b and c"),
    }
}

/// Waits for the ring to connect and a hello to come around it.
fn connect<L: Link>(link: &mut L) -> Result<()> {
    wait_connected(|| link.ready())?;
    link.send(&Payload::new(HELLO))?;
    let t0 = Instant::now();
    loop {
        let until = Instant::now() + Duration::from_millis(200);
        if let Some(p) = link.recv(until)? {
            if p.seq == HELLO {
                return Ok(());
            }
        }
        if arm_ipc::stop_requested() {
            bail!("stopped before the ring started");
        }
        if t0.elapsed() > HELLO_WITHIN {
            bail!("the hello did not come around the ring within {HELLO_WITHIN:?} (a stage starved or died)");
        }
    }
}

/// `None` from a [`Link`]: a stop request, or the time passed.
fn nothing<T>() -> Got<T> {
    if arm_ipc::stop_requested() {
        Got::End("signal")
    } else {
        Got::Timeout
    }
}

/// The head on a [`Link`]: checks each answer's payload, and keeps reading past a deadline
/// (blocking variants take a late answer late instead of missing it).
struct FloorHead<'a, L>(&'a mut L);

impl<L: Link> Head for FloorHead<'_, L> {
    fn publish(&mut self, k: u64) -> Result<()> {
        self.0.send(&Payload::new(k)).context("sending to b")
    }

    fn answer(&mut self, until: Instant) -> Result<Got<Answer>> {
        let Some(a) = self.0.recv(until)? else {
            return Ok(nothing());
        };
        let t_rx = monotonic_ns();
        Ok(Got::Msg(Answer {
            seq: a.seq,
            lat: [
                a.t_b_rx_ns.saturating_sub(a.t_a_pub_ns),
                a.t_c_rx_ns.saturating_sub(a.t_b_pub_ns),
                t_rx.saturating_sub(a.t_c_pub_ns),
                t_rx.saturating_sub(a.t_a_pub_ns),
            ],
            intact: a.intact(),
        }))
    }

    fn stop(&mut self, done: u64) {
        let mut stop = Payload::new(done);
        stop.flags = FLAG_STOP;
        let _ = self.0.send(&stop);
    }

    fn reads_past_deadline(&self) -> bool {
        true
    }
}

/// B or C on a [`Link`]: every message received is stamped (`stamp`) and passed on whole.
struct FloorStage<'a, L, F> {
    link: &'a mut L,
    msg: Payload,
    stamp: F,
}

impl<'a, L: Link, F: Fn(&mut Payload, u64)> FloorStage<'a, L, F> {
    fn new(link: &'a mut L, stamp: F) -> Self {
        Self {
            link,
            msg: bytemuck::Zeroable::zeroed(),
            stamp,
        }
    }
}

impl<L: Link, F: Fn(&mut Payload, u64)> Forward for FloorStage<'_, L, F> {
    fn recv(&mut self, timeout: Duration) -> Result<Got<Inbound>> {
        let Some(p) = self.link.recv(Instant::now() + timeout)? else {
            return Ok(nothing());
        };
        let t_rx = monotonic_ns();
        self.msg = p;
        Ok(Got::Msg(if p.is_stop() {
            Inbound::Stop
        } else if p.seq == HELLO {
            Inbound::Hello
        } else {
            Inbound::Data(t_rx)
        }))
    }

    fn pass_on(&mut self) -> Result<()> {
        self.link
            .send(&self.msg)
            .context("passing on a hello or stop")
    }

    fn forward(&mut self, t_rx: u64) -> Result<()> {
        (self.stamp)(&mut self.msg, t_rx);
        self.link.send(&self.msg).context("forwarding a message")
    }
}

// ---------------------------------------------------------------------------------------
// futex and eventfd: payload slots in one POSIX shm segment.

/// The shm segment of a ring: `HOPS × SLOTS` payload slots.
struct Slots {
    shm: SharedMemory,
}

impl Slots {
    const SIZE: usize = HOPS.len() * SLOTS * PAYLOAD_BYTES;

    /// Opens `<id>.slots`, creating it (zeroed, owner-only) if this process is first.
    fn open(id: &str) -> Result<Self> {
        let name = format!("{id}.slots");
        let file = FileName::new(name.as_bytes())
            .map_err(|e| anyhow!("invalid shm name {name:?}: {e:?}"))?;
        let mut attempt = 0;
        loop {
            let res = SharedMemoryBuilder::new(&file)
                .creation_mode(CreationMode::OpenOrCreate)
                .size(Self::SIZE)
                .permission(Permission::OWNER_READ_WRITE)
                .zero_memory(true)
                .has_ownership(false)
                .create();
            match res {
                Ok(shm) if shm.size() >= Self::SIZE => return Ok(Self { shm }),
                Ok(shm) => bail!(
                    "/dev/shm/{name} is {} bytes, not {}",
                    shm.size(),
                    Self::SIZE
                ),
                // Another stage created it and has not sized it yet.
                Err(SharedMemoryCreationError::SizeDoesNotFit) if attempt < 500 => {
                    attempt += 1;
                    std::thread::sleep(Duration::from_millis(1));
                }
                Err(e) => bail!("cannot create or open /dev/shm/{name}: {e:?}"),
            }
        }
    }

    fn range(hop: usize, n: u64) -> std::ops::Range<usize> {
        let off = (hop * SLOTS + (n % SLOTS as u64) as usize) * PAYLOAD_BYTES;
        off..off + PAYLOAD_BYTES
    }

    /// Writes message `n` of `hop`.
    fn write(&mut self, hop: usize, n: u64, p: &Payload) {
        self.shm.as_mut_slice()[Self::range(hop, n)].copy_from_slice(bytemuck::bytes_of(p));
    }

    /// Copies message `n` of `hop` out.
    fn read(&self, hop: usize, n: u64) -> Payload {
        bytemuck::pod_read_unaligned(&self.shm.as_slice()[Self::range(hop, n)])
    }
}

/// How a shm ring wakes its receivers.
enum ShmWake {
    /// A doorbell per hop: its counter is also the hop's message count (one writer each).
    /// (Boxed: a doorbell carries its segment's name, over 600 bytes.)
    Futex {
        inbox: Box<Doorbell>,
        next: Box<Doorbell>,
    },
    /// An eventfd per stage; the counts are kept locally.
    Eventfd { inbox: OwnedFd, next: OwnedFd },
}

struct ShmLink {
    slots: Slots,
    wake: ShmWake,
    in_hop: usize,
    out_hop: usize,
    /// Messages sent on the outbox hop.
    sent: u64,
    /// Messages taken from the inbox hop (the next one is in slot `received % SLOTS`).
    received: u64,
    /// eventfd: messages announced (read from the eventfd) but not taken yet.
    pending: u64,
}

impl ShmLink {
    fn open(args: &FloorArgs, eventfd: bool) -> Result<Self> {
        let (in_hop, out_hop) = args.hops()?;
        let wake = if eventfd {
            let fds = &args.eventfds;
            if fds.len() != 3 || fds.iter().any(|&f| f < 0) {
                bail!("--eventfds needs the three inherited eventfds of a, b and c");
            }
            let mut sorted = fds.clone();
            sorted.sort_unstable();
            sorted.dedup();
            if sorted.len() != 3 {
                bail!("--eventfds {fds:?}: the three must differ");
            }
            // fds[i] is the inbox of stage i (A = 0, B = 1, C = 2), which is also the index of
            // the stage's outbox hop (ab = 0, bc = 1, ca = 2).
            let me = out_hop;
            let next = (out_hop + 1) % 3;
            ShmWake::Eventfd {
                inbox: adopt_eventfd(fds[me])?,
                next: adopt_eventfd(fds[next])?,
            }
        } else {
            let bell = |hop: usize| {
                let name = format!("{}.{}.bell", args.id, HOPS[hop]);
                Doorbell::open(&name).with_context(|| format!("opening doorbell {name}"))
            };
            ShmWake::Futex {
                inbox: Box::new(bell(in_hop)?),
                next: Box::new(bell(out_hop)?),
            }
        };
        Ok(Self {
            slots: Slots::open(&args.id)?,
            wake,
            in_hop,
            out_hop,
            sent: 0,
            received: 0,
            pending: 0,
        })
    }
}

impl Link for ShmLink {
    fn send(&mut self, p: &Payload) -> Result<()> {
        match &self.wake {
            ShmWake::Futex { next, .. } => {
                // This stage is the hop's only writer: the counter is the message count.
                let n = u64::from(next.seen());
                self.slots.write(self.out_hop, n, p);
                next.ring();
            }
            ShmWake::Eventfd { next, .. } => {
                self.slots.write(self.out_hop, self.sent, p);
                nix::unistd::write(next, &1u64.to_ne_bytes()).context("writing the eventfd")?;
            }
        }
        self.sent += 1;
        Ok(())
    }

    fn recv(&mut self, until: Instant) -> Result<Option<Payload>> {
        match &self.wake {
            ShmWake::Futex { inbox, .. } => loop {
                // The counter is the number of messages written (modulo 2^32).
                let w = inbox.seen();
                if w != self.received as u32 {
                    let p = self.slots.read(self.in_hop, self.received);
                    self.received += 1;
                    return Ok(Some(p));
                }
                if Instant::now() >= until {
                    return Ok(None);
                }
                if inbox.wait_until(w, until) == Wake::Interrupted {
                    return Ok(None);
                }
            },
            ShmWake::Eventfd { inbox, .. } => {
                if self.pending == 0 {
                    let mut buf = [0u8; 8];
                    match nix::unistd::read(inbox.as_raw_fd(), &mut buf) {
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
        let (in_hop, out_hop) = args.hops()?;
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
            .then(|| args.slice());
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
    fn variants_round_trip_their_names_and_the_payload_is_one_kib() {
        for v in Variant::ALL {
            assert_eq!(Variant::from_name(v.name()), Some(v));
            let pv = clap::ValueEnum::to_possible_value(&v).expect("named");
            assert_eq!(pv.get_name(), v.name());
        }
        assert_eq!(
            Variant::ALL.iter().filter(|v| v.native()).count(),
            6,
            "uds, ix2-doorbell and ix2-event-select are the existing stages"
        );
        let p = Payload::new(7);
        assert!(p.intact());
        assert_eq!(bytemuck::bytes_of(&p).len(), PAYLOAD_BYTES);
        let mut q = p;
        q.filler[119] = 8;
        assert!(!q.intact());
    }

    #[test]
    fn slots_of_different_hops_and_messages_do_not_overlap() {
        let mut seen = std::collections::BTreeSet::new();
        for hop in 0..3 {
            for n in 0..SLOTS as u64 {
                let r = Slots::range(hop, n);
                assert!(r.end <= Slots::SIZE);
                assert!(seen.insert(r.start));
                assert_eq!(Slots::range(hop, n + SLOTS as u64), r);
            }
        }
    }
}
