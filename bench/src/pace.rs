//! The plant's tick schedule, copied so that the baseline rings are paced exactly like the
//! real loop (`crates/arm-driver/src/runner.rs`, host clock): cycle 0 waits for its answer without a
//! deadline and anchors the schedule when it ends; cycle k's answer is due at
//! `start + (k+1) period`; after a stall of more than a period the schedule is re-anchored
//! (an overrun) instead of firing catch-up ticks; the tick is held by sleeping until
//! [`TICK_SPIN_MARGIN`] (at most a tenth of the period) before it and yielding through the
//! rest, on a periodic tick timer armed before the cycle's answer is awaited
//! ([`Pacer::arm`], [`arm_ipc::TickTimer`]), the spin learnt from the timer's wake-up
//! latency ([`arm_ipc::SpinTracker`]), as the driver does.

use std::time::{Duration, Instant};

use arm_ipc::{SpinTracker, TickTimer, MAX_TICK_SPIN_SHARE};

/// The most of each period's tail spent yielding instead of sleeping (the driver's value).
pub const TICK_SPIN_MARGIN: Duration = Duration::from_micros(50);

/// Paces a loop at a fixed rate, or not at all (`rate_hz == 0`: back to back).
#[derive(Debug)]
pub struct Pacer {
    period: Option<Duration>,
    start: Instant,
    /// The tick timer (`None` unpaced, or where the kernel offers none: then it sleeps).
    timer: Option<TickTimer>,
    /// The spin before each tick.
    spin: SpinTracker,
    /// Times the schedule was re-anchored after the loop fell more than a period behind.
    pub overruns: u64,
}

impl Pacer {
    /// A schedule at `rate_hz` (0 = unpaced).
    pub fn new(rate_hz: f64) -> Self {
        let period = (rate_hz > 0.0).then(|| Duration::from_secs_f64(1.0 / rate_hz));
        Self {
            period,
            start: Instant::now(),
            timer: period.and_then(|p| TickTimer::new().map(|t| t.with_period(p))),
            spin: SpinTracker::new(
                period.map_or(Duration::ZERO, |p| {
                    TICK_SPIN_MARGIN.min(p / MAX_TICK_SPIN_SHARE)
                }),
                true,
            ),
            overruns: 0,
        }
    }

    /// The spin before each tick: at most [`TICK_SPIN_MARGIN`] and [`MAX_TICK_SPIN_SHARE`] of
    /// the period, learnt as the driver's.
    fn spin(&self) -> Duration {
        self.spin.spin()
    }

    /// Whether the loop is paced.
    pub fn paced(&self) -> bool {
        self.period.is_some()
    }

    fn tick(&self, k: u64) -> Option<Instant> {
        let p = self.period?;
        let ns = p.as_nanos() as u64;
        Some(self.start + Duration::from_nanos(ns.saturating_mul(k + 1)))
    }

    /// Arms the tick timer for the end of cycle `k` (cycle 0 has none: it anchors the
    /// schedule when it ends) unless it already is. Call it before publishing, so that the
    /// answer's wait, which ends later, is not the earliest kernel timer.
    pub fn arm(&mut self, k: u64) {
        if k == 0 {
            return;
        }
        let spin = self.spin();
        if let (Some(next), Some(t)) = (self.tick(k), &mut self.timer) {
            let at = next.checked_sub(spin).unwrap_or(next);
            // `end_cycle` armed it while spinning, unless the schedule moved.
            if t.armed() != Some(at) {
                t.arm(at);
            }
        }
    }

    /// When the answer of cycle `k` is due: `None` for cycle 0 and when unpaced (wait until
    /// it comes, as the plant does).
    pub fn deadline(&self, k: u64) -> Option<Instant> {
        if k == 0 {
            None
        } else {
            self.tick(k)
        }
    }

    /// Ends cycle `k`: anchors the schedule after cycle 0, re-anchors after a stall, and
    /// holds until the next tick; `on_wake` runs when the sleep ends, before the spin.
    pub fn end_cycle(&mut self, k: u64, on_wake: impl FnOnce()) {
        let Some(period) = self.period else { return };
        if k == 0 {
            self.start = Instant::now();
        }
        let Some(next) = self.tick(k) else { return };
        let now = Instant::now();
        let next = if now > next + period {
            self.overruns += 1;
            let ns = period.as_nanos() as u64;
            self.start = now - Duration::from_nanos(ns.saturating_mul(k + 1));
            now
        } else {
            next
        };
        let wake = next.checked_sub(self.spin()).unwrap_or(next);
        let now = Instant::now();
        if wake > now {
            let slept = self.timer.as_mut().is_some_and(|t| t.sleep_until(wake));
            if !slept {
                std::thread::sleep(wake - now);
            }
            self.spin
                .observe(Instant::now().saturating_duration_since(wake));
        }
        // The next cycle's timer, armed while only spinning (the driver does the same).
        self.arm(k + 1);
        on_wake();
        while Instant::now() < next {
            std::thread::yield_now();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cycle_zero_has_no_deadline_and_ticks_are_one_period_apart() {
        let mut p = Pacer::new(1000.0);
        assert!(p.paced());
        assert_eq!(p.deadline(0), None);
        p.end_cycle(0, || {});
        let d1 = p.deadline(1).unwrap();
        let d2 = p.deadline(2).unwrap();
        assert_eq!(d2 - d1, Duration::from_millis(1));
        p.arm(1);
        p.end_cycle(1, || {});
        assert!(Instant::now() >= d1);
        // Without arming, the same hold by sleeping.
        p.end_cycle(2, || {});
        assert!(Instant::now() >= d2);
    }

    #[test]
    fn the_spin_is_the_drivers_at_most_a_tenth_of_the_period() {
        assert_eq!(Pacer::new(1000.0).spin(), TICK_SPIN_MARGIN);
        assert_eq!(Pacer::new(10_000.0).spin(), Duration::from_micros(10));
        assert_eq!(Pacer::new(0.0).spin(), Duration::ZERO);
    }

    #[test]
    fn unpaced_never_waits() {
        let mut p = Pacer::new(0.0);
        assert!(!p.paced());
        assert_eq!(p.deadline(5), None);
        // Structural: without a period there is no schedule to wait for or to re-anchor.
        for k in 0..1000 {
            p.end_cycle(k, || {});
        }
        assert_eq!(p.overruns, 0);
        assert_eq!(p.deadline(1000), None);
    }
}
