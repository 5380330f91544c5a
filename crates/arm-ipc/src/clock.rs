//! The one clock all arm processes stamp samples with.

use iceoryx2_bb_posix::clock::{ClockType, Time};

/// `CLOCK_MONOTONIC` now, in nanoseconds.
///
/// The same clock in every process on the machine, so stamps written by one process can be
/// subtracted from stamps taken in another (`std::time::Instant` is monotonic too, but offers
/// no portable way to get at the raw value). Safe code: iceoryx2-bb-posix wraps
/// `clock_gettime`, which goes through the vDSO (no syscall).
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

/// The [`Instant`](std::time::Instant) of `CLOCK_MONOTONIC` reading `ns`, for schedules
/// another process gave as a raw clock value (`Instant` has no constructor from one). Off
/// by the few nanoseconds between the two reads it is computed from.
pub fn instant_at_monotonic(ns: u64) -> std::time::Instant {
    use std::time::Duration;
    let (then, now) = (std::time::Instant::now(), monotonic_ns());
    if ns >= now {
        then + Duration::from_nanos(ns - now)
    } else {
        then.checked_sub(Duration::from_nanos(now - ns))
            .unwrap_or(then)
    }
}

/// The `CLOCK_MONOTONIC` reading of `t` [ns] (the inverse of [`instant_at_monotonic`]).
pub fn monotonic_at_instant(t: std::time::Instant) -> u64 {
    let (then, now) = (std::time::Instant::now(), monotonic_ns());
    if t >= then {
        now.saturating_add((t - then).as_nanos() as u64)
    } else {
        now.saturating_sub((then - t).as_nanos() as u64)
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

    #[test]
    fn instants_and_clock_readings_convert_both_ways() {
        use std::time::{Duration, Instant};
        let now = monotonic_ns();
        let later = instant_at_monotonic(now + 5_000_000);
        let d = later - Instant::now();
        assert!(
            d <= Duration::from_millis(5) && d >= Duration::from_millis(4),
            "{d:?}"
        );
        let back = monotonic_at_instant(later);
        assert!(
            back.abs_diff(now + 5_000_000) < 200_000,
            "{back} vs {}",
            now + 5_000_000
        );
        let past = monotonic_at_instant(Instant::now() - Duration::from_millis(3));
        assert!(monotonic_ns() - past >= 3_000_000);
    }
}
