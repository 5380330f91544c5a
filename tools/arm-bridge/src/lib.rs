//! `arm-bridge` as a library: which ticks go out ([`decimate`]), the arm in 3D for Foxglove
//! ([`scene`]), the zenoh and Foxglove outputs ([`outlet`]) and the decision on a remote
//! parameter request ([`params`]). The process (`main.rs`) is an onlooker of one domain, as
//! `arm-record` and `arm-top` are: it never slows the loop, and the loop never waits for it.

pub mod decimate;
pub mod outlet;
pub mod params;
pub mod scene;

use serde::Serialize;

/// What the bridge did, written to `--stats` when it stops.
#[derive(Debug, Clone, Default, Serialize)]
pub struct BridgeStats {
    /// Samples and events forwarded.
    pub forwarded: outlet::Forwarded,
    /// Parameter reads answered.
    pub param_reads: u64,
    /// Parameter changes the loop accepted through the bridge.
    pub param_changes: u64,
    /// Requests the bridge or the loop refused.
    pub param_refused: u64,
    /// Messages zenoh's access-control list dropped.
    pub acl_denied: u64,
    /// Sessions zenoh refused at authentication.
    pub sessions_refused: u64,
    /// The bridge's CPU over its run [% of one core].
    pub cpu_pct: f64,
    /// Seconds it ran.
    pub run_s: f64,
}
