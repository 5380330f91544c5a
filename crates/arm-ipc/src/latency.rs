//! Latency histograms for hop and loop times, allocated once at start-up.

use hdrhistogram::{CreationError, Histogram};

/// Records latencies in nanoseconds into an HDR histogram covering 1 ns..10 s at 3
/// significant digits (~0.1 % resolution).
///
/// Values above 10 s are clamped into the top bucket by `saturating_record`; the exact
/// maximum and the number of clamped values are kept beside the histogram because saturation
/// would otherwise hide exactly the outliers one is looking for.
#[derive(Debug, Clone)]
pub struct LatencyRecorder {
    histogram: Histogram<u64>,
    max_ns: u64,
    saturated: u64,
}

pub use arm_schema::LatencySummary;

impl LatencyRecorder {
    /// Smallest distinguishable value \[ns\].
    pub const LOWEST_NS: u64 = 1;
    /// Largest value recorded without saturation \[ns\] (10 s).
    pub const HIGHEST_NS: u64 = 10_000_000_000;
    /// Significant decimal digits kept.
    pub const SIGNIFICANT_DIGITS: u8 = 3;

    /// Allocates the histogram (~200 KiB); do this at start-up, not in the loop.
    pub fn new() -> Result<Self, CreationError> {
        Ok(Self {
            histogram: Histogram::new_with_bounds(
                Self::LOWEST_NS,
                Self::HIGHEST_NS,
                Self::SIGNIFICANT_DIGITS,
            )?,
            max_ns: 0,
            saturated: 0,
        })
    }

    /// Records one latency. Never allocates, never fails.
    pub fn record(&mut self, ns: u64) {
        if ns > Self::HIGHEST_NS {
            self.saturated += 1;
        }
        self.max_ns = self.max_ns.max(ns);
        self.histogram.saturating_record(ns);
    }

    /// Records `end_ns - start_ns`, or 0 if `end_ns < start_ns` (stamps from a peer that has
    /// not filled them in).
    pub fn record_span(&mut self, start_ns: u64, end_ns: u64) {
        self.record(end_ns.saturating_sub(start_ns));
    }

    /// Number of values recorded.
    pub fn count(&self) -> u64 {
        self.histogram.len()
    }

    /// Exact maximum recorded \[ns\].
    pub fn max_ns(&self) -> u64 {
        self.max_ns
    }

    /// Values that exceeded [`Self::HIGHEST_NS`].
    pub fn saturated(&self) -> u64 {
        self.saturated
    }

    /// The underlying histogram, e.g. to merge or serialise it.
    pub fn histogram(&self) -> &Histogram<u64> {
        &self.histogram
    }

    /// Forgets everything recorded (e.g. after warm-up), keeping the allocation.
    pub fn reset(&mut self) {
        self.histogram.reset();
        self.max_ns = 0;
        self.saturated = 0;
    }

    /// The percentiles. All zero when nothing was recorded.
    pub fn summary(&self) -> LatencySummary {
        let h = &self.histogram;
        if h.is_empty() {
            return LatencySummary::default();
        }
        // A bucket's reported value is its upper edge, which can exceed the exact maximum;
        // clamp so that a summary never reads p99.99 > max.
        let q = |quantile: f64| h.value_at_quantile(quantile).min(self.max_ns);
        LatencySummary {
            p50_ns: q(0.50),
            p90_ns: q(0.90),
            p99_ns: q(0.99),
            p999_ns: q(0.999),
            p9999_ns: q(0.9999),
            max_ns: self.max_ns,
            count: h.len(),
            saturated: self.saturated,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_1_to_10000_us_match_closed_form_within_resolution() {
        let mut r = LatencyRecorder::new().unwrap();
        for us in 1..=10_000u64 {
            r.record(us * 1_000);
        }
        let s = r.summary();
        assert_eq!(s.count, 10_000);
        let close = |got: u64, want: u64| (got as f64 - want as f64).abs() <= want as f64 * 1e-3;
        assert!(close(s.p50_ns, 5_000_000), "{s:?}");
        assert!(close(s.p90_ns, 9_000_000), "{s:?}");
        assert!(close(s.p99_ns, 9_900_000), "{s:?}");
        assert!(close(s.p999_ns, 9_990_000), "{s:?}");
        assert_eq!(s.max_ns, 10_000_000);
        assert!(s.p9999_ns <= s.max_ns, "{s:?}");
        assert_eq!(s.saturated, 0);
    }

    #[test]
    fn percentiles_never_exceed_the_exact_maximum() {
        let mut r = LatencyRecorder::new().unwrap();
        r.record(144_822); // lands in a bucket whose upper edge is above it
        let s = r.summary();
        assert_eq!(
            (s.p50_ns, s.p9999_ns, s.max_ns),
            (144_822, 144_822, 144_822)
        );
    }

    #[test]
    fn values_beyond_10_s_are_counted_as_saturated_and_max_stays_exact() {
        let mut r = LatencyRecorder::new().unwrap();
        r.record(5);
        r.record(60_000_000_000);
        let s = r.summary();
        assert_eq!(s.count, 2);
        assert_eq!(s.saturated, 1);
        assert_eq!(s.max_ns, 60_000_000_000);
    }

    #[test]
    fn empty_summary_is_zero_and_reset_forgets() {
        let mut r = LatencyRecorder::new().unwrap();
        assert_eq!(r.summary(), LatencySummary::default());
        r.record(100);
        r.record_span(10, 5); // clock went "backwards": recorded as 0, not a panic
        assert_eq!(r.count(), 2);
        r.reset();
        assert_eq!(r.summary(), LatencySummary::default());
    }

    #[test]
    fn summary_serialises_with_unit_suffixed_fields() {
        let mut r = LatencyRecorder::new().unwrap();
        r.record(1_000);
        let json = serde_json::to_string(&r.summary()).unwrap();
        assert!(json.contains("\"p9999_ns\":"), "{json}");
        assert!(json.contains("\"count\":1"), "{json}");
    }
}
