//! What a baseline role process reports back to the harness (one JSON file per process).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::meter::Cost;
use crate::stats::LatencySummary;

/// The outcome of one role process (ring stage, ping-pong side, UDS stage).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct RoleResult {
    /// Role name (`a`, `b`, `c`, `pong`).
    pub role: String,
    /// Cycles (samples forwarded, or round trips completed by the head).
    pub cycles: u64,
    /// Round trip (head only): sample k published → answer k received \[ns\].
    pub loop_ns: Option<LatencySummary>,
    /// Hop latencies seen by the head, named like the loop's.
    #[serde(default)]
    pub hops: BTreeMap<String, LatencySummary>,
    /// Cycles whose answer missed its tick (head, paced runs).
    pub deadline_misses: u64,
    /// Schedule re-anchors after the head fell more than a period behind.
    pub overruns: u64,
    /// Answers to an earlier sample that arrived during a later cycle (discarded).
    pub late: u64,
    /// Answers accepted although they arrived after their deadline (the wait returned late,
    /// as the plant's does, and the answer was taken).
    #[serde(default)]
    pub after_deadline: u64,
    /// Answers that did not come back as they were sent (the wake-path floor checks its
    /// payload; other rings do not).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub corrupt: u64,
    /// CPU and allocations of this process over its loop.
    pub cost: Cost,
    /// Why the loop ended.
    pub stop_reason: String,
}

fn is_zero(v: &u64) -> bool {
    *v == 0
}

/// Writes `v` as pretty JSON to `path`.
pub fn write_json(path: &Path, v: &impl Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(v)?;
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// Pins the calling thread to `cpu` (if any), failing loudly when the core does not exist.
pub fn pin(cpu: Option<usize>) -> Result<()> {
    arm_ipc::pin_to_cpu(cpu).context("pinning to the requested CPU")?;
    Ok(())
}
