//! Percentile summaries as the benchmark reports them, from hdrhistogram-backed recorders
//! or from the `latency_ns` objects of a run's `summary.json`.

use arm_service::LatencySummary;
use serde::{Deserialize, Serialize};
use serde_json::Value;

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
    /// Reads a summary object that spells its keys either `p50` (the launcher's
    /// `summary.json`) or `p50_ns` (the services' own summaries). `None` if it is not an
    /// object or has no median.
    pub fn from_json(v: &Value) -> Option<Self> {
        let o = v.as_object()?;
        let get = |k: &str| {
            o.get(k)
                .or_else(|| o.get(&format!("{k}_ns")))
                .and_then(Value::as_u64)
        };
        Some(Self {
            p50_ns: get("p50")?,
            p90_ns: get("p90").unwrap_or(0),
            p99_ns: get("p99").unwrap_or(0),
            p999_ns: get("p999").unwrap_or(0),
            p9999_ns: get("p9999").unwrap_or(0),
            max_ns: get("max").unwrap_or(0),
            count: o.get("count").and_then(Value::as_u64).unwrap_or(0),
        })
    }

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
    fn both_key_spellings_parse_and_a_missing_median_is_none() {
        let a = serde_json::json!({"p50": 5, "p90": 6, "p99": 7, "p999": 8, "p9999": 9, "max": 10, "count": 3});
        let b = serde_json::json!({"p50_ns": 5, "p90_ns": 6, "p99_ns": 7, "p999_ns": 8, "p9999_ns": 9, "max_ns": 10, "count": 3});
        let s = Stats::from_json(&a).unwrap();
        assert_eq!(s, Stats::from_json(&b).unwrap());
        assert_eq!((s.p50_ns, s.p9999_ns, s.max_ns, s.count), (5, 9, 10, 3));
        assert!(Stats::from_json(&serde_json::json!({"count": 1})).is_none());
        assert!(Stats::from_json(&Value::Null).is_none());
    }
}
