//! Percentile summaries as the benchmark reports them, from hdrhistogram-backed recorders
//! or from the [`LatencySummary`]s of the processes' summaries.

use arm_service::LatencySummary;
use serde::{Deserialize, Serialize};

/// p50 … max and the count of one latency (or gap, or compute-time) distribution \[ns\].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Stats {
    /// Median \[ns\].
    pub p50_ns: u64,
    /// 90th percentile \[ns\].
    pub p90_ns: u64,
    /// 99th percentile \[ns\].
    pub p99_ns: u64,
    /// 99.9th percentile \[ns\].
    pub p999_ns: u64,
    /// 99.99th percentile \[ns\].
    pub p9999_ns: u64,
    /// Exact maximum \[ns\].
    pub max_ns: u64,
    /// Number of values.
    pub count: u64,
}

impl From<LatencySummary> for Stats {
    fn from(s: LatencySummary) -> Self {
        Self {
            p50_ns: s.p50_ns,
            p90_ns: s.p90_ns,
            p99_ns: s.p99_ns,
            p999_ns: s.p999_ns,
            p9999_ns: s.p9999_ns,
            max_ns: s.max_ns,
            count: s.count,
        }
    }
}

impl Stats {
    /// The percentiles of `h` (nothing recorded → all zero), clamped to its exact maximum.
    pub fn from_histogram(h: &hdrhistogram::Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        let max = h.max();
        let q = |x: f64| h.value_at_quantile(x).min(max);
        Self {
            p50_ns: q(0.5),
            p90_ns: q(0.9),
            p99_ns: q(0.99),
            p999_ns: q(0.999),
            p9999_ns: q(0.9999),
            max_ns: max,
            count: h.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_latency_summary_keeps_its_percentiles_and_count() {
        let l = LatencySummary {
            p50_ns: 5,
            p90_ns: 6,
            p99_ns: 7,
            p999_ns: 8,
            p9999_ns: 9,
            max_ns: 10,
            count: 3,
            saturated: 1,
        };
        let s = Stats::from(l);
        assert_eq!(
            [s.p50_ns, s.p90_ns, s.p99_ns, s.p999_ns, s.p9999_ns, s.max_ns, s.count],
            [5, 6, 7, 8, 9, 10, 3]
        );
        let mut h = hdrhistogram::Histogram::<u64>::new(3).expect("histogram");
        assert_eq!(Stats::from_histogram(&h), Stats::default());
        h.record(1000).expect("record");
        assert_eq!(Stats::from_histogram(&h).max_ns, 1000);
    }
}
