//! Percentile summaries as the benchmark reports them: the stack's one latency summary type
//! ([`LatencySummary`], also what every process writes), made from an hdrhistogram here.

pub use arm_schema::LatencySummary;

/// The percentiles of `h` (nothing recorded → all zero), clamped to its maximum (the top
/// bucket's edge, within the histogram's 3 significant digits).
pub fn from_histogram(h: &hdrhistogram::Histogram<u64>) -> LatencySummary {
    if h.is_empty() {
        return LatencySummary::default();
    }
    let max = h.max();
    let q = |x: f64| h.value_at_quantile(x).min(max);
    LatencySummary {
        p50_ns: q(0.5),
        p90_ns: q(0.9),
        p99_ns: q(0.99),
        p999_ns: q(0.999),
        p9999_ns: q(0.9999),
        max_ns: max,
        count: h.len(),
        saturated: 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_histogram_are_clamped_to_its_maximum() {
        let mut h = hdrhistogram::Histogram::<u64>::new(3).expect("histogram");
        assert_eq!(from_histogram(&h), LatencySummary::default());
        for v in [1000, 2000, 3000, 1_000_001] {
            h.record(v).expect("record");
        }
        let s = from_histogram(&h);
        assert_eq!(s.count, 4);
        // The histogram keeps 3 significant digits: its maximum is the top bucket's edge.
        assert_eq!(s.max_ns, h.max());
        assert!(s.max_ns.abs_diff(1_000_001) <= 1_000, "{s:?}");
        assert!(s.p50_ns >= 2000 && s.p50_ns < 2010, "{s:?}");
        assert!(s.p9999_ns <= s.max_ns, "{s:?}");
    }
}
