//! [`SpinTracker`]: how long the driver spins before each tick, learnt from its timer's
//! wake-up latency.
//!
//! The host-clock driver sleeps on its tick timer until `spin` before the tick, then yields
//! to the tick, so that the tick starts on time although the timer wakes it late. Every
//! microsecond of that spin the timer's wake-up does not use is CPU. How late the timer
//! wakes depends on the host and on the load: on a core that idles between ticks the vCPU
//! halts and wakes tens of microseconds late; on a core that several arms keep busy it
//! wakes within a few. A fixed spin sized for the idle case burns most of itself on the
//! busy core, once per arm per tick. So the spin follows a high quantile of the measured
//! lateness, bounded by the configured spin.
//!
//! The estimate is a stochastic quantile (each wake-up moves it up by `q · step` if it came
//! later than the estimate, down by `(1 − q) · step` if not): no window, no allocation, and
//! a host pause of milliseconds moves it by one step, not to its own size. The applied spin
//! changes only every [`APPLY_EVERY`] ticks, so the periodic tick timer is re-armed at most
//! that often.

use std::time::Duration;

/// The quantile of the wake-up lateness the spin covers: 9 ticks in 10 start on time.
const QUANTILE: f64 = 0.9;

/// The estimate's step per wake-up [ns]: from the 50 µs default down to a busy core's
/// lateness in a few hundred ticks.
const STEP_NS: f64 = 1_000.0;

/// Ticks between changes of the applied spin (each re-arms the tick timer once).
pub const APPLY_EVERY: u32 = 128;

/// The learnt spin, between zero and the configured one.
#[derive(Debug, Clone, Copy)]
pub struct SpinTracker {
    max_ns: f64,
    estimate_ns: f64,
    applied: Duration,
    since_apply: u32,
    adaptive: bool,
}

impl SpinTracker {
    /// Starts at `max` (the configured spin) and learns below it if `adaptive`, else stays.
    pub fn new(max: Duration, adaptive: bool) -> Self {
        let max_ns = max.as_nanos() as f64;
        Self {
            max_ns,
            estimate_ns: max_ns,
            applied: max,
            since_apply: 0,
            adaptive,
        }
    }

    /// The spin to use now.
    pub fn spin(&self) -> Duration {
        self.applied
    }

    /// The configured spin, the most it learns.
    pub fn max(&self) -> Duration {
        Duration::from_nanos(self.max_ns as u64)
    }

    /// Whether it learns.
    pub fn adaptive(&self) -> bool {
        self.adaptive
    }

    /// One wake-up of the tick timer, `late` after the instant it was armed for. Returns
    /// whether the applied spin changed.
    pub fn observe(&mut self, late: Duration) -> bool {
        if !self.adaptive {
            return false;
        }
        let late_ns = late.as_nanos() as f64;
        self.estimate_ns += if late_ns > self.estimate_ns {
            QUANTILE * STEP_NS
        } else {
            -(1.0 - QUANTILE) * STEP_NS
        };
        self.estimate_ns = self.estimate_ns.clamp(0.0, self.max_ns);
        self.since_apply += 1;
        if self.since_apply < APPLY_EVERY {
            return false;
        }
        self.since_apply = 0;
        // Whole microseconds: a change below that is not worth a re-arm.
        let us = (self.estimate_ns / 1_000.0).ceil() as u64;
        let spin = Duration::from_micros(us).min(self.max());
        let changed = spin != self.applied;
        self.applied = spin;
        changed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Feeds `n` wake-ups whose lateness cycles through `pattern` [µs].
    fn feed(t: &mut SpinTracker, pattern: &[u64], n: usize) {
        for i in 0..n {
            t.observe(Duration::from_micros(pattern[i % pattern.len()]));
        }
    }

    #[test]
    fn the_spin_settles_at_the_lateness_nine_wake_ups_in_ten_stay_under() {
        let mut t = SpinTracker::new(Duration::from_micros(50), true);
        assert_eq!(t.spin(), Duration::from_micros(50));
        // Lateness 1..=20 µs, evenly: 18 of 20 values are at most 18 µs, so the 0.9
        // quantile lies between 18 and 19 µs.
        let pattern: Vec<u64> = (1..=20).collect();
        feed(&mut t, &pattern, 160 * APPLY_EVERY as usize);
        let spin = t.spin().as_micros();
        assert!((18..=20).contains(&spin), "{spin} µs");
        // Changes only every APPLY_EVERY wake-ups.
        let before = t.spin();
        for _ in 0..APPLY_EVERY - 1 {
            assert!(!t.observe(Duration::from_micros(49)));
        }
        assert_eq!(t.spin(), before);
    }

    #[test]
    fn the_spin_stays_within_zero_and_the_configured_one() {
        let mut t = SpinTracker::new(Duration::from_micros(50), true);
        // A timer always later than the configured spin: the spin stays at it.
        feed(&mut t, &[80, 2_000, 60], 5_000);
        assert_eq!(t.spin(), Duration::from_micros(50));
        // A timer that is never late: down to no spin at all.
        feed(&mut t, &[0], 20_000);
        assert_eq!(t.spin(), Duration::ZERO);
        // One host pause of milliseconds moves it by a step, not by its size.
        feed(&mut t, &[5_000], 1);
        feed(&mut t, &[0], APPLY_EVERY as usize);
        assert!(t.spin() <= Duration::from_micros(1), "{:?}", t.spin());
    }

    #[test]
    fn a_fixed_spin_does_not_learn() {
        let mut t = SpinTracker::new(Duration::from_micros(50), false);
        feed(&mut t, &[0], 10_000);
        assert_eq!(t.spin(), Duration::from_micros(50));
        assert!(!t.adaptive());
    }
}
