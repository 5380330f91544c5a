//! The futex floor: the baseline the loop's wake path is compared with. Three processes
//! A → B → C → A (the driver's, estimator's and controller's seats), all on core 0, forward
//! one 1 KiB `#[repr(C)]` payload ([`Payload`]: stamps + filler) through slots in one POSIX
//! shm segment ([`Slots`]), and each hop wakes its receiver with one futex word
//! ([`arm_doorbell`]): the physical floor of a blocking wake, with nothing of iceoryx2 in the
//! hop. A paces like the driver ([`crate::pace::Pacer`]) and records the round trip; the
//! loops are [`crate::relay`]'s, as in the other rings.
//!
//! The ring machinery ([`Link`], [`run_stage`], [`Slots`], [`Payload`]) is public so that the
//! wake-path experiment (`experiments/wake-floor`) runs its other wake variants on it.
//!
//! Stop protocol: the head's last message carries [`FLAG_STOP`]; each stage passes it on and
//! ends. Before the clock starts a hello ([`HELLO`]) goes once around the ring.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use arm_doorbell::{Doorbell, Wake};
use arm_ipc::monotonic_ns;
use iceoryx2::prelude::{FileName, SemanticString, ZeroCopySend};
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
pub const SLOTS: usize = 4;

/// Hops, in ring order; index into the shm segment.
pub const HOPS: [&str; 3] = ["ab", "bc", "ca"];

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

    /// Whether this is the head's last message.
    pub fn is_stop(&self) -> bool {
        self.flags & FLAG_STOP != 0
    }
}

/// Arguments of `arm-bench floor-stage`.
#[derive(Debug, Clone, clap::Args)]
pub struct FloorArgs {
    /// Role of this process: a (head), b or c.
    #[arg(long, value_enum)]
    pub role: Stage,
    /// Name of this ring's resources (the same for its three processes, fresh for each
    /// ring): shm `<id>.slots` and doorbells `<id>.<hop>.bell`.
    #[arg(long, default_value = "armfloor")]
    pub id: String,
    #[command(flatten)]
    pub seat: SeatArgs,
    #[command(flatten)]
    pub head: HeadArgs,
    /// Where to write this process's [`RoleResult`] (JSON).
    #[arg(long)]
    pub result: PathBuf,
}

/// Index of `role`'s inbox hop ([`HOPS`]) and of its outbox hop.
pub fn hops(role: Stage) -> Result<(usize, usize)> {
    Ok(match role {
        Stage::A => (2, 0),
        Stage::B => (0, 1),
        Stage::C => (1, 2),
        Stage::Pong => bail!("the floor is a ring of roles a, b and c"),
    })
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

/// What a stage needs of its transport.
pub trait Link {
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

/// Runs one stage of the futex floor and writes its result.
pub fn run_floor(args: &FloorArgs) -> Result<()> {
    args.seat.take()?;
    // Installs the SIGINT/SIGTERM latch (iceoryx2's handler) before anything blocks.
    let _ = arm_ipc::stop_requested();
    let mut link = FutexLink::open(&args.id, args.role)?;
    let result = run_stage(args.role, &args.head, &mut link)?;
    write_json(&args.result, &result)
}

/// Runs stage `role` of a ring on `link`: the head (A) with `head`'s pacing, or a forwarder.
pub fn run_stage<L: Link>(role: Stage, head: &HeadArgs, link: &mut L) -> Result<RoleResult> {
    match role {
        Stage::A => {
            connect(link)?;
            run_head(&mut FloorHead(link), head, RING_HOPS)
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
        Stage::Pong => bail!("the floor is a ring of roles a, b and c"),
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
pub fn nothing<T>() -> Got<T> {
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
// Payload slots in one POSIX shm segment, woken by futex words.

/// The shm segment of a ring: `HOPS × SLOTS` payload slots.
pub struct Slots {
    shm: SharedMemory,
}

impl Slots {
    /// Bytes of the segment.
    pub const SIZE: usize = HOPS.len() * SLOTS * PAYLOAD_BYTES;

    /// Opens `<id>.slots`, creating it (zeroed, owner-only) if this process is first.
    pub fn open(id: &str) -> Result<Self> {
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

    /// The bytes of message `n` of `hop`.
    pub fn range(hop: usize, n: u64) -> std::ops::Range<usize> {
        let off = (hop * SLOTS + (n % SLOTS as u64) as usize) * PAYLOAD_BYTES;
        off..off + PAYLOAD_BYTES
    }

    /// Writes message `n` of `hop`.
    pub fn write(&mut self, hop: usize, n: u64, p: &Payload) {
        self.shm.as_mut_slice()[Self::range(hop, n)].copy_from_slice(bytemuck::bytes_of(p));
    }

    /// Copies message `n` of `hop` out.
    pub fn read(&self, hop: usize, n: u64) -> Payload {
        bytemuck::pod_read_unaligned(&self.shm.as_slice()[Self::range(hop, n)])
    }
}

/// A stage's two hops in the shm segment, each woken by a doorbell whose counter is also the
/// hop's message count (one writer each). (Boxed: a doorbell carries its segment's name,
/// over 600 bytes.)
struct FutexLink {
    slots: Slots,
    inbox: Box<Doorbell>,
    next: Box<Doorbell>,
    in_hop: usize,
    out_hop: usize,
    /// Messages taken from the inbox hop (the next one is in slot `received % SLOTS`).
    received: u64,
}

impl FutexLink {
    fn open(id: &str, role: Stage) -> Result<Self> {
        let (in_hop, out_hop) = hops(role)?;
        let bell = |hop: usize| {
            let name = format!("{id}.{}.bell", HOPS[hop]);
            Doorbell::open(&name).with_context(|| format!("opening doorbell {name}"))
        };
        Ok(Self {
            slots: Slots::open(id)?,
            inbox: Box::new(bell(in_hop)?),
            next: Box::new(bell(out_hop)?),
            in_hop,
            out_hop,
            received: 0,
        })
    }
}

impl Link for FutexLink {
    fn send(&mut self, p: &Payload) -> Result<()> {
        // This stage is the hop's only writer: the counter is the message count.
        let n = u64::from(self.next.seen());
        self.slots.write(self.out_hop, n, p);
        self.next.ring();
        Ok(())
    }

    fn recv(&mut self, until: Instant) -> Result<Option<Payload>> {
        loop {
            // The counter is the number of messages written (modulo 2^32).
            let w = self.inbox.seen();
            if w != self.received as u32 {
                let p = self.slots.read(self.in_hop, self.received);
                self.received += 1;
                return Ok(Some(p));
            }
            if Instant::now() >= until {
                return Ok(None);
            }
            if self.inbox.wait_until(w, until) == Wake::Interrupted {
                return Ok(None);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_payload_is_one_kib_and_checks_itself() {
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
