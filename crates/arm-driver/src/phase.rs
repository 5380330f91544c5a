//! Where a hardware-clocked driver's ticks fall on the host clock.
//!
//! With [`Clock::Hardware`](crate::Clock::Hardware) the SDK learns of tick k when
//! `read_sensors` returns: the hardware's tick plus however late the host woke the driver.
//! The tick's command wait must end a little before the hardware's next tick. Anchoring that
//! deadline to the return of `read_sensors` feeds the wake-up latency back into the next tick:
//! a wait that ends late makes the next read late, whose deadline is later again, until the
//! driver is a whole period behind and skips one of the hardware's samples (with ordinary
//! scheduling, where a timed wait overshoots, again and again).
//!
//! [`TickPhase`] instead estimates the hardware's tick as the earliest time consistent with
//! its period over a sliding window: a reading can only come in after its tick, so the
//! earliest of the last [`WINDOW`]..2·[`WINDOW`] readings, carried forward by whole periods,
//! is the tick's time plus the smallest wake-up latency seen. One prompt read per window is
//! enough to hold the phase; a hardware clock that is faster than nominal is followed at once,
//! a slower one (or a phase jump) within two windows, and a host that wakes the driver late on
//! every tick shifts the estimate by that lateness once per window instead of once per tick.

use std::time::{Duration, Instant};

/// Readings per block of the sliding minimum; the window is the current and the previous
/// block.
pub const WINDOW: u32 = 32;

/// Estimates the host time of each hardware tick from the times its readings came in.
/// Constant memory and no allocation (it runs in the loop).
#[derive(Debug, Clone)]
pub struct TickPhase {
    period_ns: i128,
    state: Option<State>,
}

#[derive(Debug, Clone)]
struct State {
    /// Host time of tick 0's reading; offsets are relative to it.
    base: Instant,
    /// Hardware ticks since `base`.
    tick: i128,
    /// min over the current block of (read − base − tick·P) [ns].
    cur_min: i128,
    /// The same over the previous block.
    prev_min: i128,
    in_block: u32,
    /// The last estimate, as an offset from `base` [ns].
    last_est: i128,
}

fn ns(d: Duration) -> i128 {
    d.as_nanos() as i128
}

impl TickPhase {
    /// A tracker for a hardware ticking every `period`.
    pub fn new(period: Duration) -> Self {
        Self {
            period_ns: ns(period).max(1),
            state: None,
        }
    }

    /// The estimated start of the tick whose reading came in at `t_read` (never after
    /// `t_read`). When more than a period passed since the last estimate, the hardware ticked
    /// meanwhile (its samples were skipped, or the host stalled): the tick count moves on by
    /// the whole periods elapsed.
    pub fn observe(&mut self, t_read: Instant) -> Instant {
        let p = self.period_ns;
        let Some(s) = &mut self.state else {
            self.state = Some(State {
                base: t_read,
                tick: 0,
                cur_min: 0,
                prev_min: 0,
                in_block: 1,
                last_est: 0,
            });
            return t_read;
        };
        // Reads before `base` cannot happen with a monotonic clock; saturate to be safe.
        let at = ns(t_read.saturating_duration_since(s.base));
        s.tick += ((at - s.last_est) / p).max(1);
        let offset = at - s.tick * p;
        if s.in_block == WINDOW {
            s.prev_min = s.cur_min;
            s.cur_min = offset;
            s.in_block = 1;
        } else {
            s.cur_min = s.cur_min.min(offset);
            s.in_block += 1;
        }
        let est = (s.tick * p + s.cur_min.min(s.prev_min)).min(at);
        s.last_est = est;
        s.base + Duration::from_nanos(est.max(0) as u64)
    }

    /// Forgets the phase (the hardware restarted its stream).
    pub fn reset(&mut self) {
        self.state = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: Duration = Duration::from_millis(1);

    fn us(d: Duration) -> f64 {
        d.as_secs_f64() * 1e6
    }

    /// Signed difference a − b [µs].
    fn diff_us(a: Instant, b: Instant) -> f64 {
        us(a.saturating_duration_since(b)) - us(b.saturating_duration_since(a))
    }

    #[test]
    fn wake_up_latency_does_not_move_the_phase() {
        // Hardware ticks exactly every P; the reads come 0-300 µs late in a fixed pattern.
        let t0 = Instant::now();
        let mut ph = TickPhase::new(P);
        let lat = [0u64, 300, 120, 40, 280, 10, 200];
        for k in 0..7000u32 {
            let tick = t0 + P * k;
            let read = tick + Duration::from_micros(lat[k as usize % lat.len()]);
            let est = ph.observe(read);
            assert!(est <= read);
            assert_eq!(est, tick, "tick {k}");
        }
    }

    #[test]
    fn follows_a_slower_hardware_clock() {
        // 500 ppm slow (far beyond a crystal's tolerance): a tick every 1.0005 ms, reads
        // 20-200 µs late.
        let t0 = Instant::now();
        let hw = P.mul_f64(1.0005);
        let mut ph = TickPhase::new(P);
        for k in 0..20_000u32 {
            let tick = t0 + hw * k;
            let read = tick + Duration::from_micros(20 + (k as u64 * 37) % 180);
            let err = diff_us(ph.observe(read), tick);
            // Off by at most two windows of drift (0.5 µs per tick) and the smallest latency
            // in the window.
            let drift = 2.0 * WINDOW as f64 * 0.5;
            assert!(
                (-drift..=20.0 + drift + 10.0).contains(&err),
                "tick {k}: estimate {err} µs off"
            );
        }
    }

    #[test]
    fn follows_a_faster_hardware_clock_at_once() {
        let t0 = Instant::now();
        let hw = P.mul_f64(0.99);
        let mut ph = TickPhase::new(P);
        for k in 0..1000u32 {
            let read = t0 + hw * k + Duration::from_micros(30);
            assert_eq!(ph.observe(read), read, "tick {k}");
        }
    }

    #[test]
    fn skipped_ticks_and_phase_jumps() {
        let t0 = Instant::now();
        let mut ph = TickPhase::new(P);
        for k in 0..10u32 {
            ph.observe(t0 + P * k);
        }
        // The host stalled: the next reading is tick 13's, 40 µs late.
        let est = ph.observe(t0 + P * 13 + Duration::from_micros(40));
        assert_eq!(est, t0 + P * 13);
        // The hardware re-anchored its clock 300 µs later: followed within two windows.
        let shift = Duration::from_micros(300);
        let mut k = 14u32;
        while k < 14 + 2 * WINDOW {
            ph.observe(t0 + P * k + shift);
            k += 1;
        }
        assert_eq!(ph.observe(t0 + P * k + shift), t0 + P * k + shift);
        ph.reset();
        let late = t0 + P * 100;
        assert_eq!(ph.observe(late), late);
    }

    #[test]
    fn the_feedback_that_skipped_samples_is_gone() {
        // The loop this models: the command wait ends 0.9 P after the estimated tick and
        // overshoots by 30-300 µs (mean 128 µs, more than the 0.1 P margin); the next read is
        // the later of that and the next tick (+20 µs), and takes the newest tick's reading.
        let overshoot = [40u64, 60, 250, 80, 300, 30, 200, 50, 150, 120];
        for anchored in [false, true] {
            let t0 = Instant::now();
            let mut ph = TickPhase::new(P);
            let mut read = t0;
            let (mut skipped, mut k) = (0u32, 0u32);
            for i in 0..5000 {
                let start = if anchored { ph.observe(read) } else { read };
                let wait_end =
                    start + P.mul_f64(0.9) + Duration::from_micros(overshoot[i % overshoot.len()]);
                read = wait_end.max(t0 + P * (k + 1) + Duration::from_micros(20));
                let newest = (read.duration_since(t0).as_nanos() / P.as_nanos()) as u32;
                skipped += newest - (k + 1);
                k = newest;
            }
            if anchored {
                assert_eq!(skipped, 0);
            } else {
                assert!(skipped > 50, "the old anchoring skipped only {skipped}");
            }
        }
    }
}
