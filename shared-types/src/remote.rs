//! The contract beyond one machine: what `arm-bridge` offers on zenoh and what remote tools
//! (`arm-param --connect`, `arm-top --connect`, any zenoh client) send it.
//!
//! Keys are `arm/<domain>/<leaf>`. Telemetry is JSON, the same objects as `run.mcap`'s
//! channels (`arm-record`'s messages); the summary is `arm-top`'s window. Parameter requests
//! are a query on `arm/<domain>/params` with a [`ParamQuery`] as payload, answered with one
//! [`ParamReply`]. Both carry [`REMOTE_VERSION`]: a bridge refuses a query of another version
//! with the reason, and a tool refuses a reply of another version.

use serde::{Deserialize, Serialize};

/// Version of the remote contract; changes whenever a key or a JSON shape changes.
pub const REMOTE_VERSION: u32 = 1;

/// What the bridge publishes or serves under `arm/<domain>/`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Leaf {
    /// Sensor samples (`arm.SensorSample` JSON).
    Sensor,
    /// State estimates (`arm.StateEstimate` JSON).
    Estimate,
    /// Torque commands (`arm.TorqueCommand` JSON).
    Command,
    /// Loop events (`arm.Event` JSON): safe state, deadline misses, parameter changes.
    Events,
    /// Goal events (`arm.MotionEvent` JSON).
    Motion,
    /// Once per second, what `arm-top` shows (rates, hop latencies, misses, CPU).
    Summary,
    /// The queryable for parameter reads and changes ([`ParamQuery`]).
    Params,
    /// The bridge's liveliness token.
    Bridge,
}

impl Leaf {
    /// Every leaf.
    pub const ALL: [Self; 8] = [
        Self::Sensor,
        Self::Estimate,
        Self::Command,
        Self::Events,
        Self::Motion,
        Self::Summary,
        Self::Params,
        Self::Bridge,
    ];

    /// The key's last chunk.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Sensor => "sensor",
            Self::Estimate => "estimate",
            Self::Command => "command",
            Self::Events => "events",
            Self::Motion => "motion",
            Self::Summary => "summary",
            Self::Params => "params",
            Self::Bridge => "bridge",
        }
    }

    /// Telemetry: what a read-only user may receive.
    pub fn is_telemetry(self) -> bool {
        !matches!(self, Self::Params)
    }
}

/// `arm/<domain>/<leaf>`.
pub fn key(domain: &str, leaf: Leaf) -> String {
    format!("arm/{domain}/{}", leaf.as_str())
}

/// Every key of `domain`: `arm/<domain>/**`.
pub fn domain_keys(domain: &str) -> String {
    format!("arm/{domain}/**")
}

/// A request on `arm/<domain>/params`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamQuery {
    /// [`REMOTE_VERSION`] of the sender.
    pub version: u32,
    /// How long the bridge may wait for the loop's stages [ms]: less than the sender waits
    /// for the reply, so that it hears the loop's answer, or that there was none.
    pub timeout_ms: u32,
    /// What is asked.
    pub op: ParamOp,
}

/// What a [`ParamQuery`] asks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ParamOp {
    /// Both stages' live values and where their loops are (`arm-param get`).
    Get,
    /// `name = value`, from `at_cycle` (none: the next cycle), as `arm-param set`. `exact`:
    /// only at that cycle, with both stages' plans equal (a goal, as `arm-move` gives it).
    Set {
        /// The parameter.
        name: String,
        /// Its new value, as text.
        value: String,
        /// The first cycle it may take effect at.
        at_cycle: Option<u64>,
        /// Valid only at `at_cycle`.
        exact: bool,
    },
}

/// One stage's answer to a [`ParamOp::Get`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageListing {
    /// `estimator` or `controller`.
    pub role: String,
    /// `name = value` per line, with `# pending:` lines for waiting changes.
    pub text: String,
    /// Its loop's last cycle (none yet: `None`).
    pub cycle: Option<u64>,
    /// The parameter epoch in effect.
    pub applied_epoch: u32,
    /// The cycle that epoch took effect at.
    pub applied_cycle: u64,
}

/// The bridge's answer to a [`ParamQuery`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ParamReply {
    /// The stages' listings, estimator first.
    Listing {
        /// [`REMOTE_VERSION`] of the bridge.
        version: u32,
        /// Both stages.
        stages: Vec<StageListing>,
    },
    /// The change was accepted by both stages.
    Set {
        /// [`REMOTE_VERSION`] of the bridge.
        version: u32,
        /// `name = value (was …)`.
        description: String,
        /// Its parameter epoch, as for a local change.
        epoch: u32,
        /// The cycle it took effect at (none: scheduled for a later cycle).
        cycle: Option<u64>,
    },
    /// Refused: by a stage's validation, by the bridge (commands off, wrong version, bad
    /// request), with the reason.
    Refused {
        /// [`REMOTE_VERSION`] of the bridge.
        version: u32,
        /// Why.
        reason: String,
    },
    /// The loop did not answer (stopped, stalled).
    Failed {
        /// [`REMOTE_VERSION`] of the bridge.
        version: u32,
        /// Why.
        reason: String,
    },
}

impl ParamReply {
    /// The sender's version.
    pub fn version(&self) -> u32 {
        match self {
            Self::Listing { version, .. }
            | Self::Set { version, .. }
            | Self::Refused { version, .. }
            | Self::Failed { version, .. } => *version,
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn keys_are_under_the_domain() {
        assert_eq!(key("cell1", Leaf::Sensor), "arm/cell1/sensor");
        assert_eq!(domain_keys("cell1"), "arm/cell1/**");
        assert!(!Leaf::Params.is_telemetry() && Leaf::Summary.is_telemetry());
        let mut names: Vec<_> = Leaf::ALL.iter().map(|l| l.as_str()).collect();
        names.dedup();
        assert_eq!(names.len(), Leaf::ALL.len());
    }
}
