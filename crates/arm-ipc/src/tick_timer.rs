//! [`TickTimer`]: a loop's tick timer armed *before* the loop waits for its answer, so that
//! the wait, which ends at the same instant, adds no earlier kernel timer.
//!
//! A timed futex wait arms a kernel high-resolution timer. When that timer is the earliest on
//! the CPU (the wait for a command due before the next tick is), the kernel reprograms the
//! clock-event device when the wait starts and again when a wake-up cancels it; then the
//! loop's sleep until its tick arms a third. On a VM each reprogramming traps to the
//! hypervisor. Arming the tick's timer first makes the wait's timer a later
//! one: neither its start nor its cancel reprograms anything, and the sleep after the answer
//! waits on the timer already armed (`docs/design/wake-path.md`, measured there).
//!
//! A timerfd, not `clock_nanosleep`: it is armed before the sleep. No crate wraps this
//! pattern; the timer itself is `nix`'s `TimerFd`.
//!
//! A paced loop's timer is periodic ([`TickTimer::with_period`]): the kernel re-arms it at
//! each expiry, in the timer interrupt that already reprograms the clock-event device, so a
//! loop whose schedule holds makes no `timerfd_settime` per tick and no second
//! reprogramming (a trap each on a VM). Only a schedule that moves (an excused stall, an
//! overrun) re-arms it.

use std::os::fd::{AsFd, AsRawFd};
use std::time::{Duration, Instant};

use nix::sys::time::TimeSpec;
use nix::sys::timerfd::{ClockId, Expiration, TimerFd, TimerFlags, TimerSetTimeFlags};

/// How much later than the tick timer a wait meant to end with it ends: the timer's
/// absolute time is converted from an [`Instant`] through a clock reading taken next to one
/// (error below the reading's gap, tens of ns), and the wait must not come first.
const ORDER_MARGIN: Duration = Duration::from_micros(2);

/// A paced loop's spin before each tick (the driver's, the bench's rings') is at most this
/// fraction (1/N) of the period. The driver spins at the highest priority on the core it
/// shares with the estimator and controller, and `sched_yield` does not yield to lower
/// priorities: a 50 µs spin in a 100 µs period (10 kHz) left them half of each period, and
/// once behind they answered old samples late, tick after tick, until the watchdog stopped
/// the arm. A tenth keeps the default 50 µs up to 2 kHz.
pub const MAX_TICK_SPIN_SHARE: u32 = 10;

/// The tick timer: a timerfd on `CLOCK_MONOTONIC` (the clock of [`Instant`]), one-shot or
/// periodic.
#[derive(Debug)]
pub struct TickTimer {
    fd: TimerFd,
    /// An instant and the clock's reading taken right after it: converts instants to the
    /// timer's absolute times (never earlier than the instant, by less than `gap`).
    epoch: (Instant, Duration),
    /// How much later than the tick timer a wait for the same instant ends.
    margin: Duration,
    /// The instant the timer is armed for, until it is waited for (periodic: its next
    /// expiry).
    armed: Option<Instant>,
    /// The period of a periodic timer.
    period: Option<Duration>,
}

impl TickTimer {
    /// A disarmed timer; `None` if the kernel refuses a timerfd (callers then sleep).
    pub fn new() -> Option<Self> {
        let fd = TimerFd::new(ClockId::CLOCK_MONOTONIC, TimerFlags::TFD_CLOEXEC).ok()?;
        // The tightest of a few pairs (a preempted reading is simply not the best).
        let mut best: Option<(Instant, Duration, Duration)> = None;
        for _ in 0..16 {
            let at = Instant::now();
            let ts = nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC).ok()?;
            let gap = at.elapsed();
            if best.is_none_or(|(_, _, g)| gap < g) {
                best = Some((at, Duration::from(ts), gap));
            }
        }
        let (at, ts, gap) = best?;
        Some(Self {
            fd,
            epoch: (at, ts),
            margin: ORDER_MARGIN.max(gap + Duration::from_micros(1)),
            armed: None,
            period: None,
        })
    }

    /// Makes every later [`arm`](Self::arm) periodic: the timer expires at the armed instant
    /// and every `period` after it until re-armed, and a sleep on one expiry leaves it armed
    /// for the next. A zero period stays one-shot.
    pub fn with_period(mut self, period: Duration) -> Self {
        self.period = (!period.is_zero()).then_some(period);
        self
    }

    /// Arms the timer for `at` (replacing any earlier arming); `false` if the kernel refused.
    pub fn arm(&mut self, at: Instant) -> bool {
        let (e, ts) = self.epoch;
        let first = TimeSpec::from_duration(ts + at.saturating_duration_since(e));
        let expiration = match self.period {
            Some(p) => Expiration::IntervalDelayed(first, TimeSpec::from_duration(p)),
            None => Expiration::OneShot(first),
        };
        let ok = self
            .fd
            .set(expiration, TimerSetTimeFlags::TFD_TIMER_ABSTIME)
            .is_ok();
        self.armed = ok.then_some(at);
        ok
    }

    /// Sleeps until the timer armed for `at` expires (at once if it has); `false` if it is
    /// not armed for `at`. A periodic timer is then armed for its next expiry: `at` plus as
    /// many periods as expired, one unless the sleep came later than the next.
    pub fn sleep_until(&mut self, at: Instant) -> bool {
        if self.armed != Some(at) {
            return false;
        }
        self.armed = None;
        let mut expirations = [0u8; 8];
        // The stop signals' handlers restart the read (SA_RESTART, `crate::stop`), so the
        // sleep lasts to the timer, at most a period; a signal whose handler does not restart
        // it ends the sleep early only if it was a stop, else it sleeps on.
        let read = loop {
            match nix::unistd::read(self.fd.as_fd().as_raw_fd(), &mut expirations) {
                Err(nix::errno::Errno::EINTR) if !crate::stop_requested() => {}
                r => break r,
            }
        };
        if let (Ok(8), Some(p)) = (read, self.period) {
            let n = u64::from_ne_bytes(expirations).max(1);
            let ahead = Duration::from_nanos((p.as_nanos() as u64).saturating_mul(n));
            self.armed = at.checked_add(ahead);
        }
        true
    }

    /// The instant the timer is armed for, until it is slept on.
    pub fn armed(&self) -> Option<Instant> {
        self.armed
    }

    /// The end of a wait meant to last until `at`: just after `at` if the timer is armed for
    /// it (the wait must not come first), else `at`.
    pub fn wait_deadline(&self, at: Instant) -> Instant {
        if self.armed == Some(at) {
            at + self.margin
        } else {
            at
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_timer_wakes_at_its_instant_and_a_wait_for_it_ends_after_it() {
        let mut t = TickTimer::new().expect("timerfd");
        let at = Instant::now() + Duration::from_millis(3);
        assert!(!t.sleep_until(at), "not armed yet");
        assert_eq!(t.wait_deadline(at), at);
        assert!(t.arm(at));
        assert_eq!(t.armed(), Some(at));
        assert!(t.wait_deadline(at) > at);
        // Armed for another instant: no margin for that one.
        let other = at + Duration::from_millis(1);
        assert_eq!(t.wait_deadline(other), other);
        assert!(t.sleep_until(at));
        // The kernel's absolute time is never before the instant it was converted from.
        assert!(Instant::now() >= at);
        assert_eq!(t.armed(), None);
        // Re-arming replaces: only the last instant is slept on. The first one is an hour
        // away, so a sleep that returns at all was on the second (no bound on how soon it
        // returns: a host may pause the test for any time); the hang guard only turns a
        // timer still armed for the first instant into a failure instead of a hung test.
        let a = Instant::now() + Duration::from_secs(3600);
        let b = Instant::now() + Duration::from_millis(2);
        assert!(t.arm(a) && t.arm(b));
        assert!(!t.sleep_until(a));
        let (done, woke) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let slept = t.sleep_until(b);
            let _ = done.send((slept, Instant::now()));
        });
        let (slept, at) = woke
            .recv_timeout(Duration::from_secs(60))
            .expect("the timer still armed for the first instant: re-arming did not replace it");
        assert!(slept && at >= b);
    }

    #[test]
    fn a_periodic_timer_stays_armed_for_its_next_expiry_and_counts_the_ones_slept_through() {
        let p = Duration::from_millis(2);
        let mut t = TickTimer::new().expect("timerfd").with_period(p);
        let at = Instant::now() + Duration::from_millis(1);
        assert!(t.arm(at));
        assert!(t.sleep_until(at));
        assert!(Instant::now() >= at);
        // Armed for the next expiry without another arming, so the loop's `arm` for that
        // instant makes no syscall, and a wait for it ends just after it.
        let next = at + p;
        assert_eq!(t.armed(), Some(next));
        assert!(t.wait_deadline(next) > next);
        assert!(t.sleep_until(next));
        assert!(Instant::now() >= next);
        // Slept on late, past two more expiries: the next one after those is armed (the
        // count is the kernel's, so however late the host ran this, armed is in the future
        // of the last expiry the read consumed).
        let due = next + p;
        std::thread::sleep(Duration::from_millis(5));
        let late = Instant::now();
        assert!(t.sleep_until(due));
        let armed = t.armed().expect("still armed");
        assert!(armed > late, "{:?} before the read", late - armed);
        let periods = (armed - due).as_nanos() / p.as_nanos();
        assert_eq!((armed - due).as_nanos() % p.as_nanos(), 0);
        assert!(periods >= 2, "{periods} periods ahead");
        // A zero period is one-shot.
        let mut one = TickTimer::new()
            .expect("timerfd")
            .with_period(Duration::ZERO);
        let at = Instant::now() + Duration::from_millis(1);
        assert!(one.arm(at) && one.sleep_until(at));
        assert_eq!(one.armed(), None);
    }
}
