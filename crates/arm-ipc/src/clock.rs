//! The one clock all arm processes stamp samples with.

use iceoryx2_bb_posix::clock::{ClockType, Time};

/// `CLOCK_MONOTONIC` now, in nanoseconds.
///
/// The same clock in every process on the machine, so stamps written by one process can be
/// subtracted from stamps taken in another (`std::time::Instant` is monotonic too, but offers
/// no portable way to get at the raw value). Safe code: iceoryx2-bb-posix wraps
/// `clock_gettime`, which goes through the vDSO (no syscall, ~25 ns).
///
/// Returns 0 if the clock cannot be read, which POSIX permits only for an unsupported clock
/// id; Linux always supports `CLOCK_MONOTONIC`.
pub fn monotonic_ns() -> u64 {
    match Time::now_with_clock(ClockType::Monotonic) {
        Ok(t) => t
            .seconds()
            .saturating_mul(1_000_000_000)
            .saturating_add(u64::from(t.nanoseconds())),
        Err(_) => 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_ns_advances_like_instant() {
        use std::time::{Duration, Instant};
        // Both read CLOCK_MONOTONIC, so Instant reads that bracket the two monotonic_ns reads
        // bound their difference from both sides, however long the host pauses in between.
        let a = Instant::now();
        let t0 = monotonic_ns();
        let b = Instant::now();
        std::thread::sleep(Duration::from_millis(20));
        let c = Instant::now();
        let t1 = monotonic_ns();
        let d = Instant::now();
        let dt = t1 - t0;
        assert!(t0 > 0);
        assert!(dt >= 20_000_000, "{dt}");
        assert!(dt >= (c - b).as_nanos() as u64, "{dt} vs inner {:?}", c - b);
        assert!(dt <= (d - a).as_nanos() as u64, "{dt} vs outer {:?}", d - a);
    }
}
