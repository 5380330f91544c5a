//! The clock ethercrab's timers run on, without a timer thread.
//!
//! ethercrab's `std` build arms an `async-io` timer for every frame's timeout: a registration
//! in async-io's reactor, which allocates and wakes async-io's own thread, once per
//! process-data exchange. Built without `std`, ethercrab uses `embassy-time`, whose time source
//! is a driver the program provides. This is that driver: `now` is the monotonic clock, and a
//! timer's wake-up is immediate (`schedule_wake` wakes the waker at once), because whoever polls
//! ethercrab's futures polls them again anyway: the EtherCAT driver's loop after every frame or
//! receive timeout, a test's executor at once. No thread, no allocation, no syscall beyond
//! reading the clock.
//!
//! Link it into every binary that uses ethercrab (depending on it and calling
//! [`ethercat_now`] does).

use std::sync::OnceLock;
use std::task::Waker;
use std::time::Instant;

/// The time driver: microsecond ticks (embassy-time's default rate) since the first use.
struct MonotonicDriver;

fn epoch() -> Instant {
    static EPOCH: OnceLock<Instant> = OnceLock::new();
    *EPOCH.get_or_init(Instant::now)
}

impl embassy_time_driver::Driver for MonotonicDriver {
    fn now(&self) -> u64 {
        let ticks_per_us = embassy_time_driver::TICK_HZ / 1_000_000;
        epoch().elapsed().as_micros() as u64 * ticks_per_us.max(1)
    }

    fn schedule_wake(&self, _at: u64, waker: &Waker) {
        waker.wake_by_ref();
    }
}

embassy_time_driver::time_driver_impl!(static DRIVER: MonotonicDriver = MonotonicDriver);

/// Nanoseconds on the monotonic clock, for ethercrab's distributed-clock arithmetic (its
/// `std::ethercat_now`, which needs `std`).
pub fn ethercat_now() -> u64 {
    epoch().elapsed().as_nanos() as u64
}

#[cfg(test)]
mod tests {
    use super::*;
    use embassy_time_driver::Driver as _;

    #[test]
    fn the_clock_is_monotonic_and_in_microsecond_ticks() {
        assert_eq!(embassy_time_driver::TICK_HZ, 1_000_000);
        let a = DRIVER.now();
        std::thread::sleep(std::time::Duration::from_millis(2));
        let b = DRIVER.now();
        assert!(b >= a + 2000, "{a} then {b}");
        let t0 = ethercat_now();
        assert!(ethercat_now() >= t0);
    }
}
