//! [`DriverConfig`]: what a driver reads of the scenario file. The same TOML file describes
//! the whole run (arm model, designs, disturbances); a driver needs only the number of links,
//! the loop's timing and the safety limits, so it parses those sections, ignores the others
//! and does not depend on the math crate. The checks are `arm_schema::config`'s, the ones the
//! math crate's `Scenario::validate` runs for the same fields, with the same messages.

use std::path::Path;
use std::time::Duration;

use arm_schema::config::{check_n_links, check_timing, FieldError, SafetyConfig};
use serde::Deserialize;

/// Why the driver's sections of a scenario were refused (the text reads as the math crate's
/// `ConfigError` does, with the cause as the error's source).
#[derive(Debug, thiserror::Error)]
pub enum DriverConfigError {
    /// The file could not be read.
    #[error("cannot read config {path}")]
    Io {
        /// Path given by the user.
        path: std::path::PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// TOML syntax error, a wrong type, a missing or an unknown key of the sections read.
    #[error("invalid config")]
    Parse(#[from] toml::de::Error),
    /// A value out of range or a per-link list of the wrong length.
    #[error(transparent)]
    Invalid(#[from] FieldError),
}

/// The sections of the file the driver reads; serde ignores the rest.
#[derive(Deserialize)]
struct File {
    arm: ArmSection,
    timing: TimingSection,
    #[serde(default)]
    safety: SafetyConfig,
}

#[derive(Deserialize)]
struct ArmSection {
    n_links: usize,
}

#[derive(Deserialize)]
struct TimingSection {
    rate_hz: f64,
    duration_s: f64,
}

/// A validated driver configuration: `[arm] n_links`, `[timing] rate_hz` and `duration_s`,
/// and `[safety]` of a scenario file.
#[derive(Debug, Clone, PartialEq)]
pub struct DriverConfig {
    n_links: usize,
    rate_hz: f64,
    duration_s: f64,
    safety: SafetyConfig,
    torque_limit: Vec<f64>,
    position_limit: Vec<f64>,
    speed_limit: Vec<f64>,
}

impl DriverConfig {
    /// The driver's sections of `path`, or of the shipped paper scenario without a path (what
    /// every driver binary does with its optional `--config`).
    pub fn load(path: Option<&Path>) -> Result<Self, DriverConfigError> {
        match path {
            Some(p) => Self::from_file(p),
            None => Self::from_toml_str(arm_schema::config::PAPER_TWO_LINK_TOML),
        }
    }

    /// Reads and validates the driver's sections of a scenario file.
    pub fn from_file(path: &Path) -> Result<Self, DriverConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| DriverConfigError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::from_toml_str(&text)
    }

    /// Parses and validates the driver's sections of scenario TOML text.
    pub fn from_toml_str(text: &str) -> Result<Self, DriverConfigError> {
        let f: File = toml::from_str(text)?;
        let n = f.arm.n_links;
        check_n_links("arm.n_links", n)?;
        check_timing(f.timing.rate_hz, f.timing.duration_s)?;
        let limits = f.safety.validate(n)?;
        Ok(Self {
            n_links: n,
            rate_hz: f.timing.rate_hz,
            duration_s: f.timing.duration_s,
            safety: f.safety,
            torque_limit: limits.torque_limit_nm,
            position_limit: limits.position_limit_rad,
            speed_limit: limits.speed_limit_rad_s,
        })
    }

    /// Number of links n.
    pub fn n(&self) -> usize {
        self.n_links
    }

    /// Loop rate \[Hz\].
    pub fn rate_hz(&self) -> f64 {
        self.rate_hz
    }

    /// Scenario duration \[s\].
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// Loop period \[s\].
    pub fn dt(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// Loop period.
    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(self.dt())
    }

    /// Number of control cycles in the run (as `Scenario::cycles`).
    pub fn cycles(&self) -> u64 {
        (self.duration_s * self.rate_hz).round() as u64
    }

    /// The `[safety]` section.
    pub fn safety(&self) -> &SafetyConfig {
        &self.safety
    }

    /// Per-joint torque limits \[N m\] (n entries).
    pub fn torque_limit(&self) -> &[f64] {
        &self.torque_limit
    }

    /// Per-link position limits \[rad\] (n entries).
    pub fn position_limit(&self) -> &[f64] {
        &self.position_limit
    }

    /// Per-joint speed limits \[rad/s\] (n entries): the sensor check's bound on a position
    /// reading's move between ticks.
    pub fn speed_limit(&self) -> &[f64] {
        &self.speed_limit
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arm_schema::config::{OverLimit, SafeAction, PAPER_TWO_LINK_TOML};

    /// The config, or the error with its sources as `{:#}` of the run's error shows them.
    fn parse(text: &str) -> Result<DriverConfig, String> {
        DriverConfig::from_toml_str(text).map_err(|e| {
            let mut s = e.to_string();
            let mut src = std::error::Error::source(&e);
            while let Some(c) = src {
                s = format!("{s}: {c}");
                src = c.source();
            }
            s
        })
    }

    #[test]
    fn reads_the_paper_scenario_and_ignores_the_sections_it_does_not_need() {
        let c = DriverConfig::load(None).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(c.n(), 2);
        assert_eq!(c.rate_hz(), 1000.0);
        assert_eq!(c.cycles(), 20_000);
        assert_eq!(c.period(), Duration::from_millis(1));
        assert_eq!(c.torque_limit(), [2000.0, 2000.0]);
        assert_eq!(c.position_limit(), [6.3, 6.3]);
        assert_eq!(c.speed_limit(), [100.0, 100.0]);
        assert_eq!(c.safety().sensor_jump_margin_rad, 0.01);
        assert_eq!(c.safety().command_timeout_periods, 20);
        assert_eq!(c.safety().safe_action, SafeAction::ZeroTorque);
        assert_eq!(c.safety().over_limit, OverLimit::Reject);
        // Sections and arm fields the driver does not read may hold anything.
        let other = PAPER_TWO_LINK_TOML
            .replace("link_mass_kg = [2.0, 2.0]", "link_mass_kg = [2.0, -2.0]")
            .replace("[ndo]", "[ndo]\nnot_a_field = 1");
        assert_eq!(parse(&other).ok(), Some(c));
    }

    #[test]
    fn refuses_the_fields_it_reads() {
        let cases = [
            (
                "n_links = 2",
                "n_links = 0",
                "arm.n_links = 0 is out of range",
            ),
            (
                "rate_hz = 1000.0",
                "rate_hz = 0.0",
                "timing.rate_hz = 0 is out of range",
            ),
            (
                "torque_limit_nm = [2000.0]",
                "torque_limit_nm = [1.0, 2.0, 3.0]",
                "safety.torque_limit_nm has 3 entries",
            ),
            (
                "safe_action = \"zero_torque\"",
                "safe_action = \"brake\"",
                "invalid config",
            ),
            ("[safety]", "[safety]\ntypo = 1", "unknown field `typo`"),
            (
                "[safety]",
                "[safety]\nspeed_limit_rad_s = [1.0, -1.0]",
                "safety.speed_limit_rad_s[1] = -1 is out of range: > 0",
            ),
            (
                "[safety]",
                "[safety]\nsensor_jump_margin_rad = -0.5",
                "safety.sensor_jump_margin_rad = -0.5 is out of range: >= 0",
            ),
        ];
        for (from, to, want) in cases {
            let e = parse(&PAPER_TWO_LINK_TOML.replace(from, to)).err();
            assert!(
                e.as_deref().is_some_and(|e| e.contains(want)),
                "{to}: {e:?}"
            );
        }
        assert!(matches!(
            DriverConfig::load(Some(Path::new("/nonexistent/scenario.toml"))),
            Err(DriverConfigError::Io { .. })
        ));
    }
}
