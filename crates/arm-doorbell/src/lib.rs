//! A doorbell: one futex word in a named POSIX shared-memory segment, rung by a sender after
//! each sample and waited on by receivers, in any process.
//!
//! iceoryx2 carries the samples (zero-copy, dead-node detection, the contract checks); this
//! crate only wakes the receiver. It exists because iceoryx2 0.10's events are slower or
//! coarser than the floor of a blocking wake (`docs/design/wake-path.md`):
//! the default event is a Unix datagram socket (a `sendto`, then `select` + two `recvfrom`
//! to drain it), whose own timed wait is rounded up to the kernel tick; the semaphore event
//! is a futex underneath, but its timed wait polls with `nanosleep`. A futex wake is one
//! `FUTEX_WAKE` on the sender's side and one `FUTEX_WAIT` with an exact (hrtimer) timeout on
//! the receiver's. No crate offers a cross-process futex in named shared memory, so the
//! protocol (about twenty lines) is written here on `linux-futex` (the syscall) and
//! iceoryx2's `SharedMemory` (the segment).
//!
//! # Protocol (no lost wake-ups)
//! The word is a ring counter. A receiver reads it ([`Doorbell::seen`]) *before* it polls
//! for data; if the poll finds nothing it waits for the word to differ from what it read
//! ([`Doorbell::wait`]). A sender publishes first, then increments the word and wakes every
//! waiter ([`Doorbell::ring`]). If the ring came after the receiver's read, the kernel sees
//! the changed word at `FUTEX_WAIT` and returns at once; if it came before, the poll that
//! follows the read sees the data (the publish happens before the increment, the read of
//! the increment before the poll). Either way the receiver does not sleep on a sample.
//!
//! # Ringing ahead
//! A sender whose receiver cannot run before the sender blocks (on its core at a lower
//! `SCHED_FIFO` priority) can ring once *before* its data ([`Doorbell::ring_ahead`]), where
//! the wake-up's syscall is off the data's path, and then as usual after it. The ring after
//! the data skips its syscall when the ring ahead woke every counted sleeper and no receiver
//! has gone to sleep since. A receiver counts itself as a sleeper, then takes a sleep ticket
//! (a counter that only grows), then sleeps; the ring ahead reads the tickets, then the
//! sleepers. So a receiver that could still be asleep at the second ring either took its
//! ticket after the ring ahead read them (the tickets differ: the ring makes its syscall),
//! or was counted by the ring ahead, and then the kernel woke as many waiters as were
//! counted only if it was among them. A receiver that ran early (another core) finds no
//! data, takes a new ticket and sleeps, and the ring after the data wakes it.
//!
//! # Lifetime
//! The segment is never removed by the processes that use it: a receiver that outlives a
//! sender (a driver restarted under a running estimator) must find the same word when the
//! new sender opens it. A segment left by a crashed run is reused as it is (its content is
//! only a counter); [`remove`] is for whoever knows the domain is idle (the launcher, after
//! its run).
//!
//! # Ownership
//! `/dev/shm` is writable by every user, so another user can create a doorbell's name
//! before our first process does and then write into the word (a zero in the sleepers'
//! count suppresses every wake-up). A new segment is created exclusively, owner-only; an
//! existing one is used only if it is a regular file owned by this process's effective user
//! with no group or other permission bits. The check is made on an opened descriptor
//! (`fstat`), once before mapping (for a clear error) and once on the descriptor that is
//! mapped (so a file swapped in between is caught too); names are opened with
//! `O_NOFOLLOW`. A stale segment of our own crashed run passes (same owner) and is reused.

use std::cell::Cell;
use std::ptr::NonNull;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use iceoryx2_bb_container::semantic_string::SemanticString;
use iceoryx2_bb_posix::access_mode::AccessMode;
use iceoryx2_bb_posix::file_descriptor::FileDescriptorManagement;
use iceoryx2_bb_posix::file_type::FileType;
use iceoryx2_bb_posix::permission::Permission;
use iceoryx2_bb_posix::shared_memory::{
    CreationMode, SharedMemory, SharedMemoryBuilder, SharedMemoryCreationError,
};
use iceoryx2_bb_system_types::file_name::FileName;
use linux_futex::{Futex, Shared, TimedWaitError};

/// Marks a segment as a doorbell of this layout ("ARMB").
const MAGIC: u32 = 0x4152_4d42;
/// Layout version, stored next to the magic: a segment of another layout is refused.
const LAYOUT: u32 = 1;
/// The futex word sits on its own cache line, away from the header.
const WORD_OFFSET: usize = 64;
/// Receivers that wait on the sender's *other* wake-up (an iceoryx2 event), on the futex
/// word's cache line, which the sender has just touched.
const OTHERS_OFFSET: usize = 68;
/// Receivers inside `FUTEX_WAIT` right now: a ring with none skips the `FUTEX_WAKE` syscall
/// (spinning receivers, lockstep runs).
const SLEEPERS_OFFSET: usize = 72;
/// Sleeps begun so far (wrapping): what a ring ahead compares its successor against (module
/// docs). Zero in a segment an older build made, which is as good a start as any.
const TICKETS_OFFSET: usize = 76;
/// Size of the segment.
const SIZE: usize = 128;
/// How long to wait for a segment another process is creating (it is created, then sized).
const OPEN_RETRY: Duration = Duration::from_millis(1);
/// Attempts at opening a segment that is still being created.
const OPEN_ATTEMPTS: u32 = 200;

/// Failure to open a doorbell.
#[derive(Debug, thiserror::Error)]
pub enum DoorbellError {
    /// The name is not a valid shared-memory name.
    #[error("invalid doorbell name {0:?}")]
    InvalidName(String),
    /// The segment could not be created or opened.
    #[error("doorbell {name:?}: cannot create or open /dev/shm/{name}: {source:?}")]
    Open {
        /// Segment name.
        name: String,
        /// iceoryx2's error.
        source: SharedMemoryCreationError,
    },
    /// A file of that name exists but is not ours to use (another user's, too open, or not a
    /// regular file): refused, never adopted.
    #[error("doorbell /dev/shm/{name} is {problem}: owner {owner}, mode {:04o}, while this process runs as {euid}. Only a regular file of this user with no group or other access (0600) is used. Unless you know who made it, another local user may be trying to take over the loop's wake-ups (an attack): find out who, then remove it (`rm /dev/shm/{name}`) while no run of the domain is active", mode & 0o7777)]
    NotOurs {
        /// Segment name.
        name: String,
        /// What is wrong.
        problem: Unsafe,
        /// Its owner ([`describe_uid`]).
        owner: String,
        /// Its `st_mode` (type and permission bits).
        mode: u32,
        /// This process's effective user ([`describe_uid`]).
        euid: String,
    },
    /// An existing file of that name could not be inspected.
    #[error("doorbell /dev/shm/{name}: cannot inspect the existing file: {source}")]
    Inspect {
        /// Segment name.
        name: String,
        /// The error of `open`/`fstat`.
        source: std::io::Error,
    },
    /// A segment of that name exists but is not a doorbell of this layout.
    #[error("doorbell {name:?}: /dev/shm/{name} is not a doorbell of layout {LAYOUT} (magic {magic:#x}, layout {layout}); stop the domain's processes and remove it")]
    Foreign {
        /// Segment name.
        name: String,
        /// Magic found.
        magic: u32,
        /// Layout found.
        layout: u32,
    },
}

/// What is wrong with an existing segment that is not ours to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unsafe {
    /// A symbolic link, a directory or anything but a regular file.
    NotARegularFile,
    /// Owned by another user than this process's effective user.
    ForeignOwner,
    /// Ours, but group or other permission bits are set.
    TooOpen,
}

impl std::fmt::Display for Unsafe {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::NotARegularFile => "not a regular file",
            Self::ForeignOwner => "owned by another user",
            Self::TooOpen => "accessible to group or others",
        })
    }
}

/// Whether a file of owner `uid` and mode `mode` (`st_mode`, type bits included) may be
/// used as our shared memory by a process of effective user `euid`: a regular file, owned
/// by `euid`, with no group or other permission bits.
pub fn check_owner(uid: u32, mode: u32, euid: u32) -> Result<(), Unsafe> {
    const S_IFMT: u32 = 0o170_000;
    const S_IFREG: u32 = 0o100_000;
    if mode & S_IFMT != S_IFREG {
        Err(Unsafe::NotARegularFile)
    } else if uid != euid {
        Err(Unsafe::ForeignOwner)
    } else if mode & 0o077 != 0 {
        Err(Unsafe::TooOpen)
    } else {
        Ok(())
    }
}

/// `"uid 65534 (nobody)"`, or just the uid when it has no name.
pub fn describe_uid(uid: u32) -> String {
    match nix::unistd::User::from_uid(nix::unistd::Uid::from_raw(uid)) {
        Ok(Some(u)) => format!("uid {uid} ({})", u.name),
        _ => format!("uid {uid}"),
    }
}

/// The futex word at `offset` of `shm`. Dereferencing it is sound while `shm` lives: the
/// mapping is page-aligned and `offset` a multiple of 4 inside it, so the pointer is aligned
/// for `Futex` (a `repr(transparent)` `AtomicU32`) and in bounds; the memory is only ever
/// accessed atomically (here and in every other process), so shared references are sound.
fn word_at(shm: &SharedMemory, offset: usize) -> NonNull<Futex<Shared>> {
    assert!(offset.is_multiple_of(4) && offset + 4 <= shm.size().min(SIZE));
    // SAFETY: `offset + 4 <= size` (asserted), so the result stays inside the mapping.
    unsafe { shm.base_address().add(offset) }.cast()
}

/// How a [`Doorbell::wait`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// The bell was rung (during the wait, or between [`Doorbell::seen`] and the wait).
    Rung,
    /// The timeout passed without a ring.
    TimedOut,
    /// A signal interrupted the wait.
    Interrupted,
}

/// A futex word in shared memory (see the module docs for the protocol).
#[derive(Debug)]
pub struct Doorbell {
    /// The futex word, resolved once: `SharedMemory::base_address` is not free, and the
    /// word is touched on every send and wait.
    word: NonNull<Futex<Shared>>,
    shm: SharedMemory,
    /// Registered with [`register_other_waiter`](Self::register_other_waiter).
    other_waiter: bool,
    /// Set by a [`ring_ahead`](Self::ring_ahead) that woke every counted sleeper: the sleep
    /// tickets it read. The next [`ring`](Self::ring) skips its syscall while they are the
    /// same.
    ahead: Cell<Option<u32>>,
    /// `FUTEX_WAKE` syscalls this handle made.
    wake_calls: Cell<u64>,
}

impl Doorbell {
    /// Opens the doorbell `name` (a file name under `/dev/shm`), creating it owner-only if it
    /// does not exist. Several processes may do this at the same time.
    pub fn open(name: &str) -> Result<Self, DoorbellError> {
        let file =
            FileName::new(name.as_bytes()).map_err(|_| DoorbellError::InvalidName(name.into()))?;
        let mut attempt = 0;
        let shm = loop {
            // Before mapping: a clear refusal of a file that is not ours.
            precheck(name)?;
            let res = SharedMemoryBuilder::new(&file)
                .creation_mode(CreationMode::OpenOrCreate)
                .size(SIZE)
                .permission(Permission::OWNER_READ_WRITE)
                .zero_memory(true)
                .has_ownership(false)
                .create();
            match res {
                Ok(shm) => break shm,
                // Another process created it and has not sized it yet.
                Err(SharedMemoryCreationError::SizeDoesNotFit) if attempt < OPEN_ATTEMPTS => {
                    attempt += 1;
                    std::thread::sleep(OPEN_RETRY);
                }
                Err(source) => {
                    return Err(DoorbellError::Open {
                        name: name.into(),
                        source,
                    })
                }
            }
        };
        // On the descriptor that is mapped: whatever the name pointed to at the check above.
        let meta = shm.metadata().map_err(|e| DoorbellError::Inspect {
            name: name.into(),
            source: std::io::Error::other(format!("{e:?}")),
        })?;
        let mode = meta.permission().bits() | file_type_bits(meta.file_type());
        verdict(name, meta.uid().value(), mode)?;
        let word = word_at(&shm, WORD_OFFSET);
        let bell = Self {
            word,
            shm,
            other_waiter: false,
            ahead: Cell::new(None),
            wake_calls: Cell::new(0),
        };
        bell.claim(name)?;
        Ok(bell)
    }

    /// Writes the header into a new (zeroed) segment, or checks an existing one's.
    fn claim(&self, name: &str) -> Result<(), DoorbellError> {
        let magic = self.header(0);
        let layout = self.header(1);
        // A zero layout is a new segment (or one whose creator is about to write it).
        let _ = layout.compare_exchange(0, LAYOUT, Ordering::AcqRel, Ordering::Acquire);
        let _ = magic.compare_exchange(0, MAGIC, Ordering::AcqRel, Ordering::Acquire);
        let (m, l) = (
            magic.load(Ordering::Acquire),
            layout.load(Ordering::Acquire),
        );
        if m != MAGIC || l != LAYOUT {
            return Err(DoorbellError::Foreign {
                name: name.into(),
                magic: m,
                layout: l,
            });
        }
        Ok(())
    }

    fn header(&self, index: usize) -> &std::sync::atomic::AtomicU32 {
        &self.futex_at(4 * index).value
    }

    fn futex_at(&self, offset: usize) -> &Futex<Shared> {
        let ptr = word_at(&self.shm, offset);
        // SAFETY: see `word_at`; the borrow cannot outlive `self.shm`.
        unsafe { ptr.as_ref() }
    }

    fn futex(&self) -> &Futex<Shared> {
        // SAFETY: `word` points into `self.shm` (see `word_at`), which lives as long as
        // `self`; the borrow cannot outlive `self`.
        unsafe { self.word.as_ref() }
    }

    /// The ring counter, to pass to [`wait`](Self::wait). Read it *before* polling for data.
    pub fn seen(&self) -> u32 {
        self.futex().value.load(Ordering::SeqCst)
    }

    /// Rings: increments the counter and wakes every waiter. Call it *after* publishing.
    /// Returns how many waiters the kernel woke. Without sleeping waiters no syscall is made:
    /// a waiter counts itself before it sleeps, and the kernel's check of the word then sees
    /// this increment (both sides are sequentially consistent: either the ring sees the
    /// count, or the waiter's `FUTEX_WAIT` sees the new word and returns at once).
    ///
    /// After a [`ring_ahead`](Self::ring_ahead) that woke every sleeper, no syscall is made
    /// either while no receiver has begun a sleep since (module docs).
    pub fn ring(&self) -> i32 {
        let f = self.futex();
        f.value.fetch_add(1, Ordering::SeqCst);
        if let Some(tickets) = self.ahead.take() {
            if self.futex_at(TICKETS_OFFSET).value.load(Ordering::SeqCst) == tickets {
                return 0;
            }
        }
        if self.futex_at(SLEEPERS_OFFSET).value.load(Ordering::SeqCst) == 0 {
            return 0;
        }
        self.wake()
    }

    /// Rings *before* publishing, for a sender whose receivers cannot run before it blocks
    /// (module docs); [`ring`](Self::ring) after publishing then skips its syscall if this
    /// one woke every sleeper and none has gone to sleep since. Returns how many waiters the
    /// kernel woke.
    pub fn ring_ahead(&self) -> i32 {
        let f = self.futex();
        f.value.fetch_add(1, Ordering::SeqCst);
        // Tickets first, then sleepers: the reverse of a receiver's order (module docs).
        let tickets = self.futex_at(TICKETS_OFFSET).value.load(Ordering::SeqCst);
        let counted = self.futex_at(SLEEPERS_OFFSET).value.load(Ordering::SeqCst);
        let woken = if counted == 0 { 0 } else { self.wake() };
        let all = u32::try_from(woken).is_ok_and(|w| w == counted);
        self.ahead.set(all.then_some(tickets));
        woken
    }

    fn wake(&self) -> i32 {
        self.wake_calls.set(self.wake_calls.get() + 1);
        self.futex().wake(i32::MAX)
    }

    /// `FUTEX_WAKE` syscalls this handle has made.
    pub fn wake_calls(&self) -> u64 {
        self.wake_calls.get()
    }

    /// Counts this receiver as one that waits on the sender's *other* wake-up instead of
    /// this doorbell, until this `Doorbell` is dropped, so that senders skip that wake-up
    /// while nobody uses it. A process that dies registered leaves the count high: senders
    /// then keep sending the other wake-up, which costs time but loses nothing.
    pub fn register_other_waiter(&mut self) {
        if !self.other_waiter {
            self.futex_at(OTHERS_OFFSET)
                .value
                .fetch_add(1, Ordering::SeqCst);
            self.other_waiter = true;
        }
    }

    /// Whether any receiver waits on the sender's other wake-up
    /// ([`register_other_waiter`](Self::register_other_waiter)).
    pub fn has_other_waiters(&self) -> bool {
        self.futex_at(OTHERS_OFFSET).value.load(Ordering::SeqCst) > 0
    }

    /// Sleeps until the counter differs from `seen` (returns at once if it already does), or
    /// `timeout` passes. The timeout is a kernel high-resolution timer: exact to the timer
    /// slack (50 µs for ordinary threads, 0 for real-time ones), not rounded to the tick.
    pub fn wait(&self, seen: u32, timeout: Duration) -> Wake {
        self.sleep(|f| f.wait_for(seen, timeout))
    }

    /// [`wait`](Self::wait) until the instant `deadline` (`FUTEX_WAIT_BITSET` with an
    /// absolute `CLOCK_MONOTONIC` time, the clock of [`Instant`]). The kernel's timer then
    /// expires exactly at `deadline`, not at the syscall's entry plus a timeout: a caller that
    /// has already armed a timer for the same instant adds no earlier timer, so the kernel
    /// neither reprograms the clock-event device when this wait starts nor when a ring ends
    /// it (on a VM each reprogramming is a trap to the hypervisor).
    pub fn wait_until(&self, seen: u32, deadline: Instant) -> Wake {
        self.sleep(|f| f.wait_bitset_until(seen, u32::MAX, deadline))
    }

    /// Counts this receiver as a sleeper around `wait`, and maps its result.
    fn sleep(&self, wait: impl FnOnce(&Futex<Shared>) -> Result<(), TimedWaitError>) -> Wake {
        // A process that dies in here leaves the count high: rings then always make the
        // syscall, which costs time but loses nothing.
        let sleepers = &self.futex_at(SLEEPERS_OFFSET).value;
        sleepers.fetch_add(1, Ordering::SeqCst);
        // The ticket after the count (module docs, "Ringing ahead").
        self.futex_at(TICKETS_OFFSET)
            .value
            .fetch_add(1, Ordering::SeqCst);
        let r = wait(self.futex());
        let _ = sleepers.fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| n.checked_sub(1));
        match r {
            Ok(()) | Err(TimedWaitError::WrongValue) => Wake::Rung,
            Err(TimedWaitError::TimedOut) => Wake::TimedOut,
            Err(TimedWaitError::Interrupted) => Wake::Interrupted,
        }
    }
}

impl Drop for Doorbell {
    fn drop(&mut self) {
        if self.other_waiter {
            let _ = self.futex_at(OTHERS_OFFSET).value.fetch_update(
                Ordering::SeqCst,
                Ordering::SeqCst,
                |n| n.checked_sub(1),
            );
        }
    }
}

/// The type bits of `st_mode` for iceoryx2's file type (only "regular or not" matters).
fn file_type_bits(t: FileType) -> u32 {
    match t {
        FileType::File => 0o100_000,
        _ => 0,
    }
}

/// [`check_owner`] against this process's effective user, as a [`DoorbellError`].
fn verdict(name: &str, uid: u32, mode: u32) -> Result<(), DoorbellError> {
    let euid = nix::unistd::geteuid().as_raw();
    check_owner(uid, mode, euid).map_err(|problem| DoorbellError::NotOurs {
        name: name.into(),
        problem,
        owner: describe_uid(uid),
        mode,
        euid: describe_uid(euid),
    })
}

/// Checks an existing `/dev/shm/name` (opened with `O_NOFOLLOW`, then `fstat` of that
/// descriptor); a missing one is fine (it will be created exclusively).
fn precheck(name: &str) -> Result<(), DoorbellError> {
    use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
    let path = format!("/dev/shm/{name}");
    let flags = (nix::fcntl::OFlag::O_NOFOLLOW | nix::fcntl::OFlag::O_NONBLOCK).bits();
    let inspect = |source| DoorbellError::Inspect {
        name: name.into(),
        source,
    };
    match std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(flags)
        .open(&path)
    {
        Ok(file) => {
            let meta = file.metadata().map_err(inspect)?;
            verdict(name, meta.uid(), meta.mode())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        // A symbolic link (`ELOOP`), or a file we may not even read: say whose it is.
        Err(e) => match std::fs::symlink_metadata(&path) {
            Ok(meta) => {
                verdict(name, meta.uid(), meta.mode())?;
                Err(inspect(e))
            }
            Err(_) => Err(inspect(e)),
        },
    }
}

/// Removes the doorbell `name`. Only safe when no process of its domain runs: a receiver
/// still waiting on the old segment would never hear a sender that opens a new one.
/// `Ok(false)` if it did not exist.
pub fn remove(name: &str) -> Result<bool, DoorbellError> {
    let file =
        FileName::new(name.as_bytes()).map_err(|_| DoorbellError::InvalidName(name.into()))?;
    SharedMemory::remove(&file).map_err(|e| DoorbellError::Open {
        name: name.into(),
        source: e.into(),
    })
}

/// Opens `name` read-only to tell whether it exists (for tests and cleanup reports).
pub fn exists(name: &str) -> bool {
    FileName::new(name.as_bytes()).is_ok_and(|file| {
        SharedMemoryBuilder::new(&file)
            .open_existing(AccessMode::Read)
            .is_ok()
    })
}

#[cfg(test)]
mod tests {
    extern crate iceoryx2_bb_loggers;

    use super::*;
    use std::sync::atomic::AtomicU64;
    use std::sync::Arc;

    fn unique(tag: &str) -> String {
        format!("arm-doorbell-test.{tag}.{}", std::process::id())
    }

    struct Cleanup(String);
    impl Drop for Cleanup {
        fn drop(&mut self) {
            let _ = remove(&self.0);
        }
    }

    #[test]
    fn two_mappings_share_the_word() {
        let name = unique("share");
        let _c = Cleanup(name.clone());
        let a = Doorbell::open(&name).expect("create");
        let b = Doorbell::open(&name).expect("open");
        let before = b.seen();
        a.ring();
        a.ring();
        assert_eq!(b.seen(), before.wrapping_add(2));
        // The counter moved past `before`, so waiting on it returns at once.
        assert_eq!(b.wait(before, Duration::from_secs(10)), Wake::Rung);
    }

    #[test]
    fn wait_times_out_without_a_ring() {
        let name = unique("timeout");
        let _c = Cleanup(name.clone());
        let bell = Doorbell::open(&name).expect("open");
        let start = Instant::now();
        assert_eq!(
            bell.wait(bell.seen(), Duration::from_millis(5)),
            Wake::TimedOut
        );
        // Lower bound only: the kernel never returns early; how late it is is the host's.
        assert!(start.elapsed() >= Duration::from_millis(5));
    }

    #[test]
    fn wait_until_ends_at_its_deadline_or_at_once_when_rung() {
        let name = unique("until");
        let _c = Cleanup(name.clone());
        let bell = Doorbell::open(&name).expect("open");
        let seen = bell.seen();
        // A deadline already past: no sleep.
        assert_eq!(bell.wait_until(seen, Instant::now()), Wake::TimedOut);
        let deadline = Instant::now() + Duration::from_millis(5);
        assert_eq!(bell.wait_until(seen, deadline), Wake::TimedOut);
        // The absolute time is the kernel's and Instant's clock: never before the deadline.
        assert!(Instant::now() >= deadline);
        bell.ring();
        let far = Instant::now() + Duration::from_secs(60);
        assert_eq!(bell.wait_until(seen, far), Wake::Rung);
        assert!(Instant::now() < far);
    }

    #[test]
    fn a_ring_wakes_a_sleeping_waiter_in_another_mapping() {
        let name = unique("wake");
        let _c = Cleanup(name.clone());
        let tx = Doorbell::open(&name).expect("tx");
        // Each thread maps the segment itself, as each process does (and a mapping is not
        // `Send`).
        let n = name.clone();
        let waiter = std::thread::spawn(move || {
            let rx = Doorbell::open(&n).expect("rx");
            rx.wait(rx.seen(), Duration::from_secs(60))
        });
        // Ring until the waiter is gone: a ring before it sleeps also ends the wait (the
        // word changed), so this never depends on timing.
        while !waiter.is_finished() {
            tx.ring();
            std::thread::yield_now();
        }
        assert_eq!(waiter.join().expect("join"), Wake::Rung);
    }

    const RACE_ROUNDS: u64 = 20_000;

    /// The receiver of the contention tests, in its own mapping of `name`: reads `seen`,
    /// polls `data` and waits with a long timeout, until it has seen `RACE_ROUNDS`. Returns
    /// the waits that timed out: a lost wake-up leaves a wait asleep for its whole timeout.
    fn race_receiver(name: String, data: Arc<AtomicU64>) -> std::thread::JoinHandle<u64> {
        std::thread::spawn(move || {
            let rx = Doorbell::open(&name).expect("rx");
            let (mut got, mut timeouts) = (0, 0u64);
            while got < RACE_ROUNDS {
                let seen = rx.seen();
                let now = data.load(Ordering::SeqCst);
                if now > got {
                    got = now;
                    continue;
                }
                // Both kinds of wait, alternately: relative and absolute timeout.
                let wake = if got % 2 == 0 {
                    rx.wait(seen, Duration::from_secs(10))
                } else {
                    rx.wait_until(seen, Instant::now() + Duration::from_secs(10))
                };
                if wake == Wake::TimedOut {
                    timeouts += 1;
                }
            }
            timeouts
        })
    }

    /// The protocol under contention: a sender publishes a counter then rings, against
    /// [`race_receiver`] in another mapping.
    #[test]
    fn no_wake_up_is_lost_under_contention() {
        let name = unique("race");
        let _c = Cleanup(name.clone());
        let tx = Doorbell::open(&name).expect("tx");
        let data = Arc::new(AtomicU64::new(0));
        let receiver = race_receiver(name.clone(), data.clone());
        for i in 1..=RACE_ROUNDS {
            data.store(i, Ordering::SeqCst);
            tx.ring();
            if i % 64 == 0 {
                std::thread::yield_now();
            }
        }
        assert_eq!(
            receiver.join().expect("join"),
            0,
            "a wait slept through a ring"
        );
    }

    /// The same with a ring ahead of each publish: the receiver in another thread runs
    /// whenever it likes, so it often wakes on the ring ahead, finds nothing and sleeps
    /// again, which the ring after the data must not skip.
    #[test]
    fn no_wake_up_is_lost_when_ringing_ahead() {
        let name = unique("ahead-race");
        let _c = Cleanup(name.clone());
        let tx = Doorbell::open(&name).expect("tx");
        let data = Arc::new(AtomicU64::new(0));
        let receiver = race_receiver(name.clone(), data.clone());
        let mut skipped = 0u64;
        for i in 1..=RACE_ROUNDS {
            tx.ring_ahead();
            data.store(i, Ordering::SeqCst);
            let calls = tx.wake_calls();
            tx.ring();
            skipped += u64::from(tx.wake_calls() == calls);
            if i % 64 == 0 {
                std::thread::yield_now();
            }
        }
        assert_eq!(
            receiver.join().expect("join"),
            0,
            "a wait slept through a ring"
        );
        // Not an assertion on timing: only that the skip is reachable at all.
        assert!(
            skipped > 0,
            "no ring after a ring ahead skipped its syscall"
        );
    }

    /// A sleeper whom the ring ahead woke needs no second wake-up while it has not gone back
    /// to sleep; once it has (a new ticket), the ring after the ring ahead wakes it.
    #[test]
    fn the_ring_after_a_ring_ahead_skips_only_while_nobody_went_back_to_sleep() {
        let name = unique("ahead");
        let _c = Cleanup(name.clone());
        let tx = Doorbell::open(&name).expect("tx");
        let tickets = |d: &Doorbell| d.futex_at(TICKETS_OFFSET).value.load(Ordering::SeqCst);
        let until_ticket_after = |t: u32| {
            while tickets(&tx) == t {
                std::thread::yield_now();
            }
        };
        // Retried until the ring ahead finds the waiter inside the kernel (it counts itself
        // before it sleeps, so a ring can come in between): a precondition, not a timing.
        loop {
            let (go, gate) = std::sync::mpsc::channel::<()>();
            let n = name.clone();
            let before = tickets(&tx);
            let waiter = std::thread::spawn(move || {
                let rx = Doorbell::open(&n).expect("rx");
                let first = rx.wait(rx.seen(), Duration::from_secs(60));
                gate.recv().expect("gate");
                let second = rx.wait(rx.seen(), Duration::from_secs(60));
                (first, second)
            });
            until_ticket_after(before);
            std::thread::sleep(Duration::from_millis(5));
            if tx.ring_ahead() == 1 {
                // Woken, held at the gate: the ring after the data makes no syscall.
                let calls = tx.wake_calls();
                assert_eq!(tx.ring(), 0);
                assert_eq!(tx.wake_calls(), calls);
                // A ring ahead, then the waiter sleeps again: the ring after must wake it.
                tx.ring_ahead();
                let t = tickets(&tx);
                go.send(()).expect("go");
                until_ticket_after(t);
                let calls = tx.wake_calls();
                tx.ring();
                assert_eq!(tx.wake_calls(), calls + 1);
                assert_eq!(waiter.join().expect("join"), (Wake::Rung, Wake::Rung));
                return;
            }
            go.send(()).expect("go");
            while !waiter.is_finished() {
                tx.ring();
                std::thread::yield_now();
            }
            waiter.join().expect("join");
        }
    }

    #[test]
    fn a_foreign_segment_is_refused_and_remove_reports_existence() {
        let name = unique("foreign");
        let _c = Cleanup(name.clone());
        let bell = Doorbell::open(&name).expect("open");
        bell.header(1).store(LAYOUT + 1, Ordering::SeqCst);
        match Doorbell::open(&name) {
            Err(DoorbellError::Foreign { layout, .. }) => assert_eq!(layout, LAYOUT + 1),
            other => panic!("expected Foreign, got {other:?}"),
        }
        drop(bell);
        assert!(exists(&name));
        assert!(remove(&name).expect("remove"));
        assert!(!exists(&name));
        assert!(!remove(&name).expect("remove again"));
    }

    #[test]
    fn other_waiters_are_counted_across_mappings() {
        let name = unique("others");
        let _c = Cleanup(name.clone());
        let tx = Doorbell::open(&name).expect("tx");
        let rx = Doorbell::open(&name).expect("rx");
        assert!(!tx.has_other_waiters());
        let mut a = Doorbell::open(&name).expect("a");
        let mut b = Doorbell::open(&name).expect("b");
        a.register_other_waiter();
        a.register_other_waiter(); // counted once per doorbell
        b.register_other_waiter();
        assert!(tx.has_other_waiters());
        drop(a);
        assert!(tx.has_other_waiters());
        drop(b);
        assert!(!tx.has_other_waiters());
        drop(rx);
    }

    #[test]
    fn a_ring_without_sleepers_makes_no_syscall_and_one_with_a_sleeper_wakes_it() {
        let name = unique("sleepers");
        let _c = Cleanup(name.clone());
        let tx = Doorbell::open(&name).expect("tx");
        assert_eq!(tx.ring(), 0);
        let n = name.clone();
        let waiter = std::thread::spawn(move || {
            let rx = Doorbell::open(&n).expect("rx");
            rx.wait(rx.seen(), Duration::from_secs(60))
        });
        // Ring until the waiter is gone; at least one ring either woke it or changed the
        // word before it slept (never timing-dependent).
        while !waiter.is_finished() {
            tx.ring();
            std::thread::yield_now();
        }
        assert_eq!(waiter.join().expect("join"), Wake::Rung);
        assert_eq!(tx.futex_at(SLEEPERS_OFFSET).value.load(Ordering::SeqCst), 0);
    }

    #[test]
    fn check_owner_takes_only_our_regular_owner_only_files() {
        const REG: u32 = 0o100_000;
        assert_eq!(check_owner(7, REG | 0o600, 7), Ok(()));
        assert_eq!(check_owner(7, REG | 0o400, 7), Ok(()));
        assert_eq!(
            check_owner(65534, REG | 0o600, 7),
            Err(Unsafe::ForeignOwner)
        );
        assert_eq!(check_owner(7, REG | 0o640, 7), Err(Unsafe::TooOpen));
        assert_eq!(check_owner(7, REG | 0o606, 7), Err(Unsafe::TooOpen));
        // Root is not exempt: a root process does not adopt another user's file either.
        assert_eq!(
            check_owner(65534, REG | 0o600, 0),
            Err(Unsafe::ForeignOwner)
        );
        assert_eq!(
            check_owner(7, 0o120_000 | 0o777, 7),
            Err(Unsafe::NotARegularFile)
        );
        assert_eq!(
            check_owner(7, 0o040_000 | 0o700, 7),
            Err(Unsafe::NotARegularFile)
        );
    }

    /// A file created under the name before the doorbell, as another user would.
    fn squat(name: &str, mode: u32) -> std::path::PathBuf {
        use std::os::unix::fs::PermissionsExt;
        let path = std::path::PathBuf::from(format!("/dev/shm/{name}"));
        std::fs::write(&path, [0u8; SIZE]).expect("create the squatter's file");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).expect("chmod");
        path
    }

    fn expect_not_ours(name: &str, want: Unsafe) -> String {
        match Doorbell::open(name) {
            Err(e @ DoorbellError::NotOurs { problem, .. }) if problem == want => e.to_string(),
            other => panic!("expected NotOurs({want:?}), got {other:?}"),
        }
    }

    #[test]
    fn an_existing_file_open_to_others_is_refused_not_adopted() {
        let name = unique("open-to-others");
        let _c = Cleanup(name.clone());
        let path = squat(&name, 0o666);
        let msg = expect_not_ours(&name, Unsafe::TooOpen);
        assert!(msg.contains(&format!("/dev/shm/{name}")), "{msg}");
        assert!(msg.contains("mode 0666"), "{msg}");
        // Nothing was written into it.
        assert_eq!(std::fs::read(&path).expect("read"), vec![0u8; SIZE]);
    }

    #[test]
    fn a_file_of_another_user_is_refused_naming_its_owner() {
        // Giving a file to another user needs root; without it this test cannot test.
        assert!(
            nix::unistd::geteuid().is_root(),
            "this test must run as root (it gives a file to user nobody)"
        );
        let nobody = nix::unistd::User::from_name("nobody")
            .expect("user database")
            .expect("this test needs the user nobody");
        let name = unique("foreign-owner");
        let _c = Cleanup(name.clone());
        let path = squat(&name, 0o600);
        std::os::unix::fs::chown(&path, Some(nobody.uid.as_raw()), None).expect("chown");
        let msg = expect_not_ours(&name, Unsafe::ForeignOwner);
        assert!(
            msg.contains(&format!("uid {} (nobody)", nobody.uid)),
            "{msg}"
        );
        assert!(msg.contains("rm /dev/shm/"), "{msg}");
        assert_eq!(std::fs::read(&path).expect("read"), vec![0u8; SIZE]);
    }

    #[test]
    fn a_symbolic_link_is_refused() {
        let name = unique("symlink");
        let target = unique("symlink-target");
        let _c = Cleanup(name.clone());
        let _t = Cleanup(target.clone());
        let _bell = Doorbell::open(&target).expect("target");
        std::os::unix::fs::symlink(format!("/dev/shm/{target}"), format!("/dev/shm/{name}"))
            .expect("symlink");
        expect_not_ours(&name, Unsafe::NotARegularFile);
    }

    #[test]
    fn our_own_stale_segment_is_reused_with_its_counter() {
        let name = unique("stale");
        let _c = Cleanup(name.clone());
        let first = Doorbell::open(&name).expect("create");
        first.ring();
        let seen = first.seen();
        // The process "dies" without removing it; the next run's process opens it again.
        drop(first);
        let again = Doorbell::open(&name).expect("reuse our own stale segment");
        assert_eq!(again.seen(), seen);
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(format!("/dev/shm/{name}"))
            .expect("stat")
            .permissions()
            .mode();
        assert_eq!(mode & 0o777, 0o600);
    }

    #[test]
    fn invalid_names_are_errors() {
        assert!(matches!(
            Doorbell::open("a/b"),
            Err(DoorbellError::InvalidName(_))
        ));
    }
}
