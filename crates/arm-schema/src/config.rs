//! The scenario sections a driver reads: its safety limits and what it does at a fault. They
//! live here, not in the math crate, so that a hardware driver parses its config without
//! pulling in the model and the linear algebra. The checks of those sections are here too,
//! so the math crate's `Scenario::validate` and the driver SDK's `DriverConfig` refuse the same
//! values with the same messages.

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
    /// Per-joint torque limit |u_i| \[N m\] (eq. 1 units), > 0; one value or n values.
    pub torque_limit_nm: Vec<f64>,
    /// Per-link position range \[rad\]: |q_Li| beyond it puts the driver in its safe state.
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
    /// Per-joint speed limit \[rad/s\] (link and motor side alike; motor angles are reflected
    /// to the link side), > 0; one value or n values. A position reading that moved further
    /// from the previous one than this allows in the time between them (plus
    /// `sensor_jump_margin_rad`) is a sensor fault (`sensor_invalid`).
    #[serde(default = "default_speed_limit")]
    pub speed_limit_rad_s: Vec<f64>,
    /// What a position reading may move beyond the speed limit's share \[rad\], >= 0: room
    /// for encoder quantisation and noise.
    #[serde(default = "default_jump_margin")]
    pub sensor_jump_margin_rad: f64,
}

/// Franka FCI's rule at 1 kHz: a run of 20 periods without a command stops the arm.
fn default_stale_periods() -> u32 {
    20
}

/// Arm joints move at a few rad/s at most; 100 rad/s (about 950 rpm at the joint) is beyond
/// any arm's joint, so that only a sensor fault (a glitch, a lost count, a wrapped value)
/// crosses it, while the simulated arm's fastest transients stay well inside.
fn default_speed_limit() -> Vec<f64> {
    vec![100.0]
}

/// Hundreds of counts of a 17-bit encoder (step 48 µrad), and more than a step of a 10-bit
/// one (6.1 mrad): quantisation and noise never reach it.
fn default_jump_margin() -> f64 {
    0.01
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            torque_limit_nm: vec![1.0e4],
            position_limit_rad: vec![10.0],
            command_timeout_periods: default_stale_periods(),
            safe_action: SafeAction::ZeroTorque,
            over_limit: OverLimit::Reject,
            speed_limit_rad_s: default_speed_limit(),
            sensor_jump_margin_rad: default_jump_margin(),
        }
    }
}

/// The text of `config/paper_two_link.toml`, the shipped default scenario: every process
/// without `--config` runs it (the math crate parses all of it, a driver its own sections).
pub const PAPER_TWO_LINK_TOML: &str = include_str!("../../../config/paper_two_link.toml");

pub use crate::field::FieldError;

/// Checks that every entry of `v` is finite and passes `ok`; the error names `field[i]`.
pub fn check_each(
    field: &str,
    v: &[f64],
    ok: impl Fn(f64) -> bool,
    allowed: &'static str,
) -> Result<(), FieldError> {
    match v.iter().position(|&x| !x.is_finite() || !ok(x)) {
        Some(i) => Err(FieldError::OutOfRange {
            field: format!("{field}[{i}]"),
            value: v[i],
            allowed,
        }),
        None => Ok(()),
    }
}

/// Checks that `x` is finite and passes `ok`.
pub fn check_scalar(
    field: &str,
    x: f64,
    ok: impl Fn(f64) -> bool,
    allowed: &'static str,
) -> Result<(), FieldError> {
    if !x.is_finite() || !ok(x) {
        return Err(FieldError::OutOfRange {
            field: field.to_owned(),
            value: x,
            allowed,
        });
    }
    Ok(())
}

/// One value for every link, or n values: the n per-link values.
pub fn expand_per_link(field: &str, v: &[f64], n: usize) -> Result<Vec<f64>, FieldError> {
    match v.len() {
        1 => Ok(vec![v[0]; n]),
        l if l == n => Ok(v.to_vec()),
        l => Err(FieldError::LengthMismatch {
            field: field.to_owned(),
            len: l,
            n,
            expected: n,
        }),
    }
}

/// `arm.n_links` (or `plant.n_links`): 1..=[`MAX_LINKS`](shared_types::MAX_LINKS).
pub fn check_n_links(field: &str, n: usize) -> Result<(), FieldError> {
    if !(1..=shared_types::MAX_LINKS).contains(&n) {
        return Err(FieldError::OutOfRange {
            field: field.to_owned(),
            value: n as f64,
            allowed: "1..=16",
        });
    }
    Ok(())
}

/// `timing.rate_hz` (1 ..= 100000) and `timing.duration_s` (0 < duration <= 1e6, and at
/// least one cycle: a run of 0 cycles would wait for ever for its first sample).
pub fn check_timing(rate_hz: f64, duration_s: f64) -> Result<(), FieldError> {
    check_scalar(
        "timing.rate_hz",
        rate_hz,
        |x| (1.0..=100_000.0).contains(&x),
        "1 ..= 100000",
    )?;
    check_scalar(
        "timing.duration_s",
        duration_s,
        |x| x > 0.0 && x <= 1.0e6,
        "0 < duration <= 1e6",
    )?;
    // The run's cycle count is duration x rate, rounded (`Scenario::cycles`).
    check_scalar(
        "timing.duration_s",
        duration_s,
        |x| (x * rate_hz).round() >= 1.0,
        "at least one period (1 / timing.rate_hz): a run of 0 cycles never starts",
    )
}

/// `message` with every line longer than `max_chars` cut there (saying how much was cut): a
/// parser's error echoes the offending line, which may be megabytes long.
pub fn cap_lines(message: &str, max_chars: usize) -> String {
    message
        .lines()
        .map(|l| match l.char_indices().nth(max_chars) {
            Some((i, _)) => format!("{}… ({} more characters)", &l[..i], l[i..].chars().count()),
            None => l.to_owned(),
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// The per-link limits of a valid `[safety]` section for n links.
#[derive(Debug, Clone, PartialEq)]
pub struct SafetyLimits {
    /// Per-joint torque limits \[N m\] (n entries, > 0).
    pub torque_limit_nm: Vec<f64>,
    /// Per-link position limits \[rad\] (n entries, > 0).
    pub position_limit_rad: Vec<f64>,
    /// Per-joint speed limits \[rad/s\] (n entries, > 0).
    pub speed_limit_rad_s: Vec<f64>,
}

impl SafetyConfig {
    /// Checks the section for an arm of `n` links (one limit for all links or n, each
    /// finite and > 0; `command_timeout_periods >= 1`; a finite jump margin >= 0) and
    /// expands the limits per link.
    pub fn validate(&self, n: usize) -> Result<SafetyLimits, FieldError> {
        let tl = expand_per_link("safety.torque_limit_nm", &self.torque_limit_nm, n)?;
        check_each("safety.torque_limit_nm", &tl, |x| x > 0.0, "> 0")?;
        let pl = expand_per_link("safety.position_limit_rad", &self.position_limit_rad, n)?;
        check_each("safety.position_limit_rad", &pl, |x| x > 0.0, "> 0")?;
        if self.command_timeout_periods < 1 {
            return Err(FieldError::OutOfRange {
                field: "safety.command_timeout_periods".into(),
                value: 0.0,
                allowed: ">= 1",
            });
        }
        let sl = expand_per_link("safety.speed_limit_rad_s", &self.speed_limit_rad_s, n)?;
        check_each("safety.speed_limit_rad_s", &sl, |x| x > 0.0, "> 0")?;
        check_scalar(
            "safety.sensor_jump_margin_rad",
            self.sensor_jump_margin_rad,
            |x| x >= 0.0,
            ">= 0",
        )?;
        Ok(SafetyLimits {
            torque_limit_nm: tl,
            position_limit_rad: pl,
            speed_limit_rad_s: sl,
        })
    }
}

/// The `[driver]` sections of a scenario: settings of particular drivers, read by them (and
/// by the robot emulator of the UDP bridge). Absent sections take their defaults.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriverSections {
    /// `[driver.udp]`: the UDP bridge's link to the robot controller.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub udp: Option<UdpLinkConfig>,
    /// `[driver.ethercat]`: the EtherCAT driver's bus, drives and unit scaling.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ethercat: Option<crate::ethercat::EthercatConfig>,
}

impl DriverSections {
    /// True when no driver section is given (the scenario serialises without `[driver]`).
    pub fn is_empty(&self) -> bool {
        self.udp.is_none() && self.ethercat.is_none()
    }
}

/// `[driver.udp]`: how the UDP bridge and the robot trust each other's datagrams.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UdpLinkConfig {
    /// File with the shared HMAC-SHA256 key (hex, at least 32 bytes; owner-only mode). A
    /// relative path is taken from the scenario file's folder. Without it datagrams are not
    /// authenticated: a trusted, isolated link only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub key_file: Option<std::path::PathBuf>,
    /// How far ahead of the last accepted sequence number a datagram may be, in datagrams
    /// (robot ticks), 1..=[`UdpLinkConfig::MAX_SEQ_WINDOW`]. Default
    /// [`UdpLinkConfig::DEFAULT_SEQ_WINDOW`].
    #[serde(default = "UdpLinkConfig::default_seq_window")]
    pub seq_window: u64,
}

impl Default for UdpLinkConfig {
    fn default() -> Self {
        Self {
            key_file: None,
            seq_window: Self::DEFAULT_SEQ_WINDOW,
        }
    }
}

impl UdpLinkConfig {
    /// Default sequence window: a second of ticks at the default 1 kHz. A longer run of lost
    /// STATEs is a broken link, which the driver's timeout ends anyway.
    pub const DEFAULT_SEQ_WINDOW: u64 = 1000;
    /// Largest sequence window accepted.
    pub const MAX_SEQ_WINDOW: u64 = 1_000_000;

    fn default_seq_window() -> u64 {
        Self::DEFAULT_SEQ_WINDOW
    }

    /// Checks the fields (`driver.udp.seq_window`).
    pub fn validate(&self) -> Result<(), FieldError> {
        if !(1..=Self::MAX_SEQ_WINDOW).contains(&self.seq_window) {
            return Err(FieldError::OutOfRange {
                field: "driver.udp.seq_window".to_owned(),
                value: self.seq_window as f64,
                allowed: "1..=1000000 datagrams",
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_expand_per_link_and_are_checked() {
        let s = SafetyConfig {
            torque_limit_nm: vec![5.0],
            position_limit_rad: vec![1.0, 2.0],
            ..SafetyConfig::default()
        };
        let l = s.validate(2).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(l.torque_limit_nm, [5.0, 5.0]);
        assert_eq!(l.position_limit_rad, [1.0, 2.0]);
        let e = s.validate(3).err().map(|e| e.to_string());
        assert_eq!(
            e.as_deref(),
            Some("safety.position_limit_rad has 2 entries but arm.n_links = 3 needs 3")
        );
        let bad = SafetyConfig {
            torque_limit_nm: vec![5.0, -1.0],
            ..s.clone()
        };
        let e = bad.validate(2).err().map(|e| e.to_string());
        assert_eq!(
            e.as_deref(),
            Some("safety.torque_limit_nm[1] = -1 is out of range: > 0")
        );
        let nan = SafetyConfig {
            position_limit_rad: vec![f64::NAN],
            ..s.clone()
        };
        assert!(matches!(
            nan.validate(2),
            Err(FieldError::OutOfRange { ref field, .. }) if field == "safety.position_limit_rad[0]"
        ));
        assert_eq!(l.speed_limit_rad_s, [100.0, 100.0]);
        let slow = SafetyConfig {
            speed_limit_rad_s: vec![0.0, 1.0],
            ..s.clone()
        };
        let e = slow.validate(2).err().map(|e| e.to_string());
        assert_eq!(
            e.as_deref(),
            Some("safety.speed_limit_rad_s[0] = 0 is out of range: > 0")
        );
        for bad in [-1e-3, f64::NAN, f64::INFINITY] {
            let m = SafetyConfig {
                sensor_jump_margin_rad: bad,
                ..s.clone()
            };
            assert!(matches!(
                m.validate(2),
                Err(FieldError::OutOfRange { ref field, .. }) if field == "safety.sensor_jump_margin_rad"
            ));
        }
        let zero = SafetyConfig {
            command_timeout_periods: 0,
            ..s
        };
        let e = zero.validate(2).err().map(|e| e.to_string());
        assert_eq!(
            e.as_deref(),
            Some("safety.command_timeout_periods = 0 is out of range: >= 1")
        );
    }

    #[test]
    fn timing_and_links_are_checked() {
        assert!(check_timing(1000.0, 20.0).is_ok());
        let e = check_timing(0.5, 20.0).err().map(|e| e.to_string());
        assert_eq!(
            e.as_deref(),
            Some("timing.rate_hz = 0.5 is out of range: 1 ..= 100000")
        );
        let e = check_timing(1000.0, 0.0).err().map(|e| e.to_string());
        assert_eq!(
            e.as_deref(),
            Some("timing.duration_s = 0 is out of range: 0 < duration <= 1e6")
        );
        assert!(check_n_links("arm.n_links", shared_types::MAX_LINKS).is_ok());
        let e = check_n_links("arm.n_links", 0).err().map(|e| e.to_string());
        assert_eq!(
            e.as_deref(),
            Some("arm.n_links = 0 is out of range: 1..=16")
        );
    }

    #[test]
    fn a_duration_shorter_than_one_period_is_refused() {
        assert!(check_timing(1000.0, 0.001).is_ok());
        assert!(check_timing(1000.0, 0.0006).is_ok(), "rounds to one cycle");
        for d in [1e-9, 0.0004] {
            let e = check_timing(1000.0, d).unwrap_err().to_string();
            assert!(
                e.starts_with("timing.duration_s = ")
                    && e.contains("at least one period (1 / timing.rate_hz)"),
                "{e}"
            );
        }
    }

    #[test]
    fn long_lines_of_a_message_are_cut() {
        let long = format!("head\n1 | {}\n  |  ^", "x".repeat(40_000));
        let c = cap_lines(&long, 10);
        assert_eq!(c, "head\n1 | xxxxxx… (39994 more characters)\n  |  ^");
        assert_eq!(cap_lines("é", 1), "é");
    }
}
