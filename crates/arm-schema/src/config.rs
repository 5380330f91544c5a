//! The scenario sections a driver reads: its safety limits and what it does at a fault. They
//! live here, not in the math crate, so that a hardware driver parses its config without
//! pulling in the model and the linear algebra.

use serde::{Deserialize, Serialize};

/// What the plant or driver does when it enters its safe state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SafeAction {
    /// Apply zero motor torque (default).
    #[default]
    ZeroTorque,
    /// Hold the last good torque command.
    HoldLast,
}

/// What to do with a torque command that is beyond the per-joint limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum OverLimit {
    /// Reject the command (the previous one stays applied) and count it (default).
    #[default]
    Reject,
    /// Clamp each joint to its limit and count it.
    Clamp,
}

/// Safety limits enforced by the plant / driver.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// Per-joint torque limit |u_i| [N m] (eq. 1 units), > 0; one value or n values.
    pub torque_limit_nm: Vec<f64>,
    /// Per-link position range [rad]: |q_Li| beyond it puts the driver in its safe state.
    pub position_limit_rad: Vec<f64>,
    /// This many of the arm's periods in a row without a fresh valid command put the driver
    /// in its safe state (realtime mode), >= 1. Isolated late commands below it are
    /// tolerated: the previous torque is held and a deadline miss counted.
    #[serde(default = "default_stale_periods")]
    pub command_timeout_periods: u32,
    /// Safe-state action.
    #[serde(default)]
    pub safe_action: SafeAction,
    /// Over-limit handling.
    #[serde(default)]
    pub over_limit: OverLimit,
}

/// Franka FCI's rule at 1 kHz: a run of 20 periods without a command stops the arm.
fn default_stale_periods() -> u32 {
    20
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            torque_limit_nm: vec![1.0e4],
            position_limit_rad: vec![10.0],
            command_timeout_periods: default_stale_periods(),
            safe_action: SafeAction::ZeroTorque,
            over_limit: OverLimit::Reject,
        }
    }
}
