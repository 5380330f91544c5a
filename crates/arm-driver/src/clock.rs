//! [`TickClock`]: the host-clock schedule of a `realtime` run with [`Clock::Host`]: when tick
//! k begins, holding the loop to it, and the two ways the schedule moves:
//!
//! - re-anchoring, when the driver itself was descheduled past a whole period (an overrun):
//!   the next tick starts now instead of a burst of catch-up ticks;
//! - excusing a host stall of an arm simulated in the driver's process
//!   ([`ArmTime::DriverTicks`]): time the machine did not run the driver is not the arm's,
//!   so the schedule moves by it.
//!
//! Tick times are computed in integer nanoseconds (u128), so no tick count is truncated.
//!
//! One kernel timer per tick: the driver arms its tick timer ([`TickClock::arm`], a timerfd)
//! for the instant it will sleep until *before* it waits for its command, and that wait ends
//! at the same instant ([`TickClock::wait_deadline`]). The command wait's own timer is then
//! never the earliest, so the kernel reprograms the clock-event device neither when the wait
//! starts nor when the command cancels it; after the command the driver sleeps on the timer
//! already armed. On a VM each reprogramming traps to the hypervisor, so the two saved
//! shorten the loop (`docs/design/wake-path.md`, "One kernel timer per tick"). The timer is
//! periodic: while the schedule holds, the kernel re-arms it at each expiry and the loop
//! makes no `timerfd_settime` at all; only a schedule that moves re-arms it.
//!
//! [`Clock::Host`]: crate::Clock::Host
//! [`ArmTime::DriverTicks`]: crate::ArmTime::DriverTicks

use std::time::{Duration, Instant};

use arm_ipc::{SpinTracker, TickTimer, MAX_TICK_SPIN_SHARE};

const NANOS_PER_SEC: u128 = 1_000_000_000;

/// `k` periods of `period_ns`, exact for every k (saturating beyond `u64::MAX` seconds).
pub fn periods(period_ns: u64, k: u64) -> Duration {
    let ns = u128::from(period_ns) * u128::from(k);
    let secs = u64::try_from(ns / NANOS_PER_SEC).unwrap_or(u64::MAX);
    Duration::new(secs, (ns % NANOS_PER_SEC) as u32)
}

/// The host schedule: tick k at `start + k · period`.
#[derive(Debug)]
pub struct TickClock {
    start: Instant,
    period: Duration,
    period_ns: u64,
    /// The tail of each period spent yielding instead of sleeping, learnt from the timer's
    /// wake-up latency ([`SpinTracker`]).
    spin: SpinTracker,
    /// Times the schedule was re-anchored after an overrun.
    pub overruns: u64,
    /// Host stalls excused (the schedule moved by them).
    pub stalls: u64,
    /// Their total [ns].
    pub stall_total_ns: u64,
    /// The tick timer; `None` where the kernel offers none (the loop then sleeps).
    timer: Option<TickTimer>,
    /// Anchored on a grid other drivers share ([`start_on_grid`](Self::start_on_grid)).
    on_grid: bool,
}

impl TickClock {
    /// A schedule of `period`, anchored now (re-anchored by [`start_at`](Self::start_at)),
    /// spinning through the last `spin` of each period at most, and at most
    /// [`MAX_TICK_SPIN_SHARE`] of it; the spin learns how much of that the timer's wake-up
    /// leaves ([`SpinTracker`]) unless [`fixed_spin`](Self::fixed_spin) is called.
    pub fn new(period: Duration, spin: Duration) -> Self {
        Self {
            start: Instant::now(),
            period,
            period_ns: period.as_nanos() as u64,
            spin: SpinTracker::new(spin.min(period / MAX_TICK_SPIN_SHARE), true),
            overruns: 0,
            stalls: 0,
            stall_total_ns: 0,
            timer: TickTimer::new().map(|t| t.with_period(period)),
            on_grid: false,
        }
    }

    /// Keeps the spin at its configured length instead of learning it.
    pub fn fixed_spin(mut self) -> Self {
        self.spin = SpinTracker::new(self.spin.max(), false);
        self
    }

    /// The period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// The period [ns].
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// When tick `k` begins.
    pub fn at(&self, k: u64) -> Instant {
        self.start + periods(self.period_ns, k)
    }

    /// Anchors tick 0 at `t0`. The loop does this once command 0 has arrived (tick 0 waits
    /// like lockstep), so start-up page faults are not deadline misses.
    pub fn start_at(&mut self, t0: Instant) {
        self.start = t0;
    }

    /// Anchors the schedule on a grid other drivers share, tick k due at
    /// `epoch_ns + k · period` (`CLOCK_MONOTONIC`), instead of at tick 0's end: every driver
    /// given the same grid ticks at the same instants. Called after tick 0; if that ended after
    /// tick 1 was due, the ticks go to the grid's next instants, numbered that many periods
    /// behind it, and that count is returned (0: on the grid).
    pub fn start_on_grid(&mut self, epoch_ns: u64) -> u64 {
        let now = arm_ipc::monotonic_ns();
        let late = match now.checked_sub(epoch_ns) {
            // Tick 1 is due at epoch + period: late when that has passed.
            Some(past) if past >= self.period_ns => past / self.period_ns,
            _ => 0,
        };
        let at = epoch_ns.saturating_add(late.saturating_mul(self.period_ns));
        self.start_at(arm_ipc::instant_at_monotonic(at));
        self.on_grid = true;
        late
    }

    /// Where tick `k` is scheduled against grid instant `k + late` of
    /// [`start_on_grid`](Self::start_on_grid) [ns] (host stalls excused and overruns move it).
    pub fn grid_offset_ns(&self, epoch_ns: u64, late: u64, k: u64) -> i64 {
        let due = u128::from(epoch_ns) + u128::from(self.period_ns) * u128::from(late + k);
        (i128::from(arm_ipc::monotonic_at_instant(self.at(k))) - due as i128) as i64
    }

    /// Whether the schedule is on a shared grid: then it is never moved by excused stalls
    /// (see the driver loop) and an overrun skips to the grid's next instant.
    pub fn on_grid(&self) -> bool {
        self.on_grid
    }

    /// Moves the schedule by `stolen`, host time the simulated arm did not live through (and
    /// the tick timer with it).
    pub fn excuse(&mut self, stolen: Duration) {
        self.stalls += 1;
        self.stall_total_ns += stolen.as_nanos() as u64;
        self.start += stolen;
        if let Some(t) = &mut self.timer {
            if let Some(at) = t.armed() {
                t.arm(at + stolen);
            }
        }
    }

    /// When the loop will sleep until after tick `k`, on the schedule: the spin's start
    /// before tick `k + 1`.
    pub fn wake_after(&self, k: u64) -> Instant {
        let next = self.at(k + 1);
        next.checked_sub(self.spin.spin()).unwrap_or(next)
    }

    /// Arms the tick timer for [`wake_after(k)`](Self::wake_after) unless it already is (the
    /// previous tick's [`sleep_to_spin`](Self::sleep_to_spin) arms it before the spin, so this
    /// is a syscall only after a re-anchored or moved schedule). Call it before waiting for
    /// the tick's command, with [`wait_deadline`](Self::wait_deadline) as that wait's end.
    pub fn arm(&mut self, k: u64) {
        let at = self.wake_after(k);
        if let Some(t) = &mut self.timer {
            if t.armed() != Some(at) && !t.arm(at) {
                self.timer = None;
            }
        }
    }

    /// The end of a wait meant to last until `at`: `at` itself, or, if the tick timer is
    /// armed for `at`, just after it, so the wait adds no earlier kernel timer.
    pub fn wait_deadline(&self, at: Instant) -> Instant {
        self.timer.as_ref().map_or(at, |t| t.wait_deadline(at))
    }

    /// When tick `k + 1` begins, seen at `now` after tick k: on the schedule, or `now` if the
    /// driver was descheduled past it by more than a period (the schedule is re-anchored
    /// there and an overrun counted).
    pub fn next_after(&mut self, k: u64, now: Instant) -> Instant {
        let next = self.at(k + 1);
        if now > next + self.period && self.on_grid {
            // On a shared grid the schedule skips to the grid's latest instant instead, so
            // that its phase against the other arms holds.
            self.overruns += 1;
            let behind = ((now - next).as_nanos() / u128::from(self.period_ns.max(1))) as u64;
            self.start += periods(self.period_ns, behind);
            self.at(k + 1)
        } else if now > next + self.period {
            self.overruns += 1;
            self.start = now
                .checked_sub(periods(self.period_ns, k + 1))
                .unwrap_or(self.start);
            now
        } else {
            next
        }
    }

    /// The tail of each period the loop spins through instead of sleeping, now.
    pub fn spin(&self) -> Duration {
        self.spin.spin()
    }

    /// Holds the loop until the spin before tick `k + 1`: sleeps most of the remaining
    /// period and arms that tick's timer. Returns when tick `k + 1` begins; the loop then
    /// yields to it ([`spin_until`](Self::spin_until): the margin covers the timer's wake-up
    /// latency, and what the wake-up leaves of it costs CPU, less whatever work the loop does
    /// there). How late the timer woke is what the spin learns from.
    pub fn sleep_to_spin(&mut self, k: u64) -> Instant {
        let next = self.next_after(k, Instant::now());
        let wake = next.checked_sub(self.spin.spin()).unwrap_or(next);
        let now = Instant::now();
        if wake > now {
            // On the armed timer if the schedule still holds; a re-anchored one sleeps.
            let slept = self.timer.as_mut().is_some_and(|t| t.sleep_until(wake));
            if !slept {
                std::thread::sleep(wake - now);
            }
            // How late the timer woke the loop: what the spin is there to cover.
            self.spin
                .observe(Instant::now().saturating_duration_since(wake));
        }
        // The next tick's timer: the periodic timer is armed for it already unless the
        // schedule moved; a re-arming is done here, where the loop only spins, so its syscall
        // is neither in the tick's start nor in a hop.
        self.arm(k + 1);
        next
    }

    /// Yields until `next`.
    pub fn spin_until(next: Instant) {
        while Instant::now() < next {
            std::thread::yield_now();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_times_do_not_truncate_the_tick_count() {
        // Past 2^32 ticks, `period * (k as u32)` would have wrapped to a few ticks.
        let k = u64::from(u32::MAX) + 7;
        assert_eq!(periods(1_000_000, k), Duration::from_millis(k));
        assert_eq!(periods(1_000, k), Duration::from_micros(k));
        assert_eq!(periods(333_333, 3), Duration::from_nanos(999_999));
        assert_eq!(periods(u64::MAX, u64::MAX).as_secs(), u64::MAX);
        let c = TickClock::new(Duration::from_micros(10), Duration::ZERO);
        let t0 = Instant::now();
        let mut c = TickClock { start: t0, ..c };
        assert_eq!(c.at(k) - t0, Duration::from_micros(10 * k));
        c.excuse(Duration::from_micros(3));
        assert_eq!(c.at(k) - t0, Duration::from_micros(10 * k + 3));
        assert_eq!((c.stalls, c.stall_total_ns), (1, 3000));
    }

    #[test]
    fn the_next_ticks_timer_is_armed_while_spinning_and_moves_with_the_schedule() {
        let mut c = TickClock::new(Duration::from_millis(2), Duration::from_micros(200));
        c.start_at(Instant::now());
        TickClock::spin_until(c.sleep_to_spin(0));
        assert!(Instant::now() >= c.at(1));
        let armed = |c: &TickClock| c.timer.as_ref().and_then(TickTimer::armed);
        // Armed for the end of tick 1, so tick 1's `arm` makes no syscall and its command
        // wait ends just after the timer.
        let w1 = c.wake_after(1);
        assert_eq!(armed(&c), Some(w1));
        c.arm(1);
        assert_eq!(armed(&c), Some(w1));
        assert!(c.wait_deadline(w1) > w1);
        assert_eq!(
            c.wait_deadline(w1 + Duration::from_micros(1)),
            w1 + Duration::from_micros(1)
        );
        // An excused stall moves the schedule and the timer alike.
        c.excuse(Duration::from_micros(300));
        assert_eq!(armed(&c), Some(c.wake_after(1)));
        assert_eq!(c.wake_after(1), w1 + Duration::from_micros(300));
        TickClock::spin_until(c.sleep_to_spin(1));
        assert!(Instant::now() >= c.at(2));
        assert_eq!(armed(&c), Some(c.wake_after(2)));
    }

    #[test]
    fn drivers_on_one_grid_tick_at_its_instants_and_a_late_start_skips_to_the_next() {
        let p = Duration::from_millis(1);
        let now = arm_ipc::monotonic_ns();
        // Due in the future: tick k at epoch + k periods, on the grid.
        let epoch = now + 20_000_000;
        let mut c = TickClock::new(p, Duration::ZERO);
        assert_eq!(c.start_on_grid(epoch), 0);
        let at3 = arm_ipc::monotonic_at_instant(c.at(3));
        assert!(
            at3.abs_diff(epoch + 3_000_000) < 100_000,
            "{at3} vs {}",
            epoch + 3_000_000
        );
        assert!(c.grid_offset_ns(epoch, 0, 3).abs() < 100_000);
        // An excused stall moves this driver off the grid by as much.
        c.excuse(Duration::from_micros(250));
        let off = c.grid_offset_ns(epoch, 0, 3);
        assert!((off - 250_000).abs() < 100_000, "{off}");
        // Tick 1 was due 5.5 periods ago: the ticks take the next instants, 5 periods behind
        // the grid's numbering, still on its phase.
        let epoch = arm_ipc::monotonic_ns() - 6_500_000;
        let mut c = TickClock::new(p, Duration::ZERO);
        assert_eq!(c.start_on_grid(epoch), 6);
        assert!(c.grid_offset_ns(epoch, 6, 1).abs() < 100_000);
        assert!(c.at(1) > Instant::now());
        // Descheduled 3.4 periods past tick 2: tick 2 goes to the grid's instant before now,
        // whole periods later, and the grid's phase holds.
        let now = c.at(2) + Duration::from_micros(3400);
        let next = c.next_after(1, now);
        assert_eq!(next, c.at(2));
        assert!(next <= now && now - next < p, "{:?}", now - next);
        // Off the grid's numbering by whole periods only (to the conversions' error).
        let r = c.grid_offset_ns(epoch, 6, 2).rem_euclid(1_000_000);
        assert!(!(100_000..=900_000).contains(&r), "{r}");
        assert_eq!(c.overruns, 1);
    }

    #[test]
    fn the_spin_is_at_most_a_tenth_of_the_period() {
        let spin = Duration::from_micros(50);
        let wake = |rate_period: Duration| {
            let c = TickClock::new(rate_period, spin);
            c.at(2) - c.wake_after(1)
        };
        // 1 and 2 kHz keep the whole 50 µs; 5 and 10 kHz spin a tenth of their period.
        assert_eq!(wake(Duration::from_millis(1)), spin);
        assert_eq!(wake(Duration::from_micros(500)), spin);
        assert_eq!(wake(Duration::from_micros(200)), Duration::from_micros(20));
        assert_eq!(wake(Duration::from_micros(100)), Duration::from_micros(10));
    }

    #[test]
    fn an_overrun_re_anchors_the_schedule_instead_of_catching_up() {
        let p = Duration::from_millis(1);
        let t0 = Instant::now();
        let mut c = TickClock {
            start: t0,
            ..TickClock::new(p, Duration::ZERO)
        };
        // On time, or less than a period late: the schedule holds.
        assert_eq!(c.next_after(4, t0 + p * 4), t0 + p * 5);
        assert_eq!(c.next_after(4, t0 + p * 6), t0 + p * 5);
        assert_eq!(c.overruns, 0);
        // Descheduled 3 periods past tick 5: tick 5 starts now, and tick 6 a period later.
        let now = t0 + p * 8;
        assert_eq!(c.next_after(4, now), now);
        assert_eq!(c.overruns, 1);
        assert_eq!(c.at(6), now + p);
    }
}
