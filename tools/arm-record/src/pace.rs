//! How long the recorder sleeps between two drains of its queues ([`DrainPace`]).
//!
//! Each wake-up of a vCPU that halted between drains costs the recorder more than the few
//! samples it then finds, so it sleeps long while its queues fill slowly (a 1 kHz loop wakes
//! it a few dozen times a second instead of hundreds) and not at all while a drain finds them
//! filling; a loop faster than the shortest sleep allows (lockstep) is drained until a drain
//! finds nothing. A sleep is bounded by the fastest rate the queues have filled at so far: at
//! that rate it fills at most a sixteenth of a queue (twice that once, while the rate is first
//! measured), so the rest absorbs a host pause. Until the first samples the rate is unknown,
//! and it sleeps the shortest: a lockstep loop starts at full speed.

use std::time::Duration;

use shared_types::{EVENT_BUFFER_SIZE, RECORDER_BUFFER_SIZE};

/// A drain that found more than `capacity / BUSY` samples in a queue drains again at once,
/// and no sleep is longer than `capacity / BUSY` samples at the fastest rate seen.
const BUSY: usize = 16;

/// The fullest queue a drain found, at the sample queues' scale: `samples` of the fullest
/// sample queue (of `RECORDER_BUFFER_SIZE`), `events` of the fullest event queue (of the
/// shorter `EVENT_BUFFER_SIZE`), so that a burst of events paces the drains as a sample queue
/// filling as far would.
pub fn fullest(samples: usize, events: usize) -> usize {
    samples.max(events * RECORDER_BUFFER_SIZE / EVENT_BUFFER_SIZE)
}

/// The recorder's sleep between drains, between a shortest and a longest.
#[derive(Debug, Clone, Copy)]
pub struct DrainPace {
    min: Duration,
    max: Duration,
    sleep: Duration,
    /// The fastest a queue has filled [samples/s], if any has.
    fastest: Option<f64>,
}

impl DrainPace {
    /// Starts at `min`; `max` is at least `min`.
    pub fn new(min: Duration, max: Duration) -> Self {
        Self {
            min,
            max: max.max(min),
            sleep: min,
            fastest: None,
        }
    }

    /// After a drain that found `batch` samples in its fullest queue of `capacity`, `since`
    /// the previous drain, which a sleep followed (`after_sleep`) or not: how long to sleep
    /// now (`None`: drain again at once).
    pub fn next(
        &mut self,
        batch: usize,
        capacity: usize,
        since: Duration,
        after_sleep: bool,
    ) -> Option<Duration> {
        if batch > 0 {
            // Over at least the shortest sleep: a drain at once after another, or a burst,
            // says little of the rate over a sleep.
            let rate = batch as f64 / since.max(self.min).as_secs_f64();
            self.fastest = Some(self.fastest.map_or(rate, |f| f.max(rate)));
        }
        if batch > capacity / BUSY {
            self.sleep = (self.sleep / 2).max(self.min);
            return None;
        }
        let sixteenth = (capacity / BUSY) as f64;
        if batch > 0
            && self
                .fastest
                .is_some_and(|rate| rate * self.min.as_secs_f64() > sixteenth)
        {
            // Faster than even the shortest sleep allows (lockstep): drain until a drain
            // finds nothing.
            return None;
        }
        let longest = self.fastest.map_or(self.min, |rate| {
            Duration::from_secs_f64(sixteenth / rate).clamp(self.min, self.max)
        });
        // Only a drain after a sleep says how slowly the queues fill: one at once after
        // another finds them empty at any rate.
        if after_sleep {
            self.sleep *= 2;
        }
        self.sleep = self.sleep.min(longest);
        Some(self.sleep)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CAP: usize = 1024;
    const DRAIN_COST_S: f64 = 20e-6;

    /// Runs the pace against a loop that starts after `idle_s` and then publishes `rate_hz`
    /// samples a second for `secs`; returns the sleeps per second in the second half, the
    /// largest batch any drain found, and the last sleep.
    fn run(idle_s: f64, rate_hz: f64, secs: f64) -> (f64, usize, Duration) {
        let mut pace = DrainPace::new(Duration::from_millis(5), Duration::from_millis(50));
        let published = |t: f64| ((t - idle_s).max(0.0) * rate_hz).floor() as usize;
        let (mut t, mut last_drain, mut after_sleep) = (0.0, 0.0, false);
        let (mut late_sleeps, mut worst, mut last) = (0u32, 0, Duration::ZERO);
        while t < idle_s + secs {
            let batch = published(t) - published(last_drain);
            let since = Duration::from_secs_f64(t - last_drain);
            last_drain = t;
            worst = worst.max(batch);
            t += DRAIN_COST_S;
            match pace.next(batch, CAP, since, after_sleep) {
                Some(s) => {
                    t += s.as_secs_f64();
                    if t > idle_s + secs / 2.0 {
                        late_sleeps += 1;
                    }
                    last = s;
                    after_sleep = true;
                }
                None => after_sleep = false,
            }
        }
        (f64::from(late_sleeps) / (secs / 2.0), worst, last)
    }

    #[test]
    fn events_count_at_the_sample_queues_scale() {
        assert_eq!(fullest(3, 0), 3);
        // A sixteenth of an event queue is a sixteenth of a sample queue: past it, a drain
        // again at once, as for samples.
        let sixteenth = EVENT_BUFFER_SIZE / BUSY;
        assert_eq!(fullest(0, sixteenth), RECORDER_BUFFER_SIZE / BUSY);
        let mut pace = DrainPace::new(Duration::from_millis(5), Duration::from_millis(50));
        let at = |e| fullest(0, e);
        let since = Duration::from_millis(50);
        assert!(pace
            .next(at(sixteenth + 1), RECORDER_BUFFER_SIZE, since, true)
            .is_none());
        assert_eq!(fullest(10, 1), RECORDER_BUFFER_SIZE / EVENT_BUFFER_SIZE);
    }

    #[test]
    fn a_1_khz_loop_settles_at_the_longest_sleep() {
        let (per_s, worst, last) = run(1.0, 1_000.0, 4.0);
        assert_eq!(last, Duration::from_millis(50));
        assert!((19.0..=21.0).contains(&per_s), "{per_s} sleeps/s");
        assert!(worst <= CAP / BUSY + 1, "{worst}");
    }

    #[test]
    fn faster_loops_sleep_shorter_and_fill_a_queue_little() {
        for rate in [2_000.0, 5_000.0, 10_000.0, 20_000.0] {
            let (_, worst, last) = run(1.0, rate, 4.0);
            // Twice a sixteenth at most, once: the first drain of the loop's samples may
            // cover less than its sleep and take the rate for lower than it is.
            assert!(worst <= 2 * CAP / BUSY, "{rate} Hz: a drain found {worst}");
            let bound = Duration::from_secs_f64((CAP / BUSY) as f64 / rate);
            assert!(
                last <= bound.max(Duration::from_millis(5)),
                "{rate} Hz slept {last:?}"
            );
        }
    }

    #[test]
    fn a_lockstep_loop_after_an_idle_start_loses_nothing() {
        // The recorder waits for the loop without learning to sleep long: the lockstep loop
        // then fills a queue in 23 ms, and the first drain finds it far from full.
        for rate in [45_000.0, 100_000.0] {
            let (_, worst, _) = run(2.0, rate, 1.0);
            assert!(worst <= CAP / 2, "{rate} Hz: a drain found {worst}");
        }
    }

    #[test]
    fn a_loop_that_was_fast_once_keeps_the_sleep_short() {
        let mut pace = DrainPace::new(Duration::from_millis(5), Duration::from_millis(50));
        let ms = Duration::from_millis;
        assert_eq!(pace.next(225, CAP, ms(5), true), None);
        // A few samples found at once after: drained until none is left.
        assert_eq!(pace.next(10, CAP, Duration::from_micros(300), false), None);
        // The loop pauses (a lockstep stall): the sleep stays the shortest.
        for _ in 0..20 {
            assert_eq!(pace.next(0, CAP, ms(5), true), Some(ms(5)));
        }
    }

    #[test]
    fn a_sample_found_at_once_after_a_long_pause_does_not_shorten_the_sleep_for_good() {
        let mut pace = DrainPace::new(Duration::from_millis(5), Duration::from_millis(50));
        let ms = Duration::from_millis;
        for _ in 0..10 {
            pace.next(50, CAP, ms(50), true);
        }
        assert_eq!(pace.next(50, CAP, ms(50), true), Some(ms(50)));
        // The recorder's core paused 120 ms: the drain finds 170, and the next one, at once,
        // one more in 100 µs.
        assert_eq!(pace.next(170, CAP, ms(170), true), None);
        assert_eq!(
            pace.next(1, CAP, Duration::from_micros(100), false),
            Some(ms(25))
        );
        for _ in 0..4 {
            pace.next(25, CAP, ms(25), true);
        }
        assert_eq!(pace.next(50, CAP, ms(50), true), Some(ms(50)));
    }

    #[test]
    fn the_longest_sleep_is_at_least_the_shortest() {
        let mut pace = DrainPace::new(Duration::from_millis(100), Duration::from_millis(50));
        let s = Duration::from_millis(100);
        for _ in 0..10 {
            assert_eq!(pace.next(1, CAP, s, true), Some(s));
        }
    }
}
