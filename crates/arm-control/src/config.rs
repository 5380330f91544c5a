//! Scenario configuration: one TOML file describes the arm (nominal and actual), timing, the
//! LQR / observer / NDO designs, the disturbances and the safety limits.
//!
//! [`Scenario::from_toml_str`] parses with `deny_unknown_fields` and then runs
//! [`Scenario::validate`] once; every error names the field, the value and what is allowed.
//! Units are SI and appear in the field names (`_kg`, `_m`, `_nm_rad`, ...).

use serde::{Deserialize, Serialize};
use std::path::Path;

// The range checks are the driver SDK's too: one definition, one set of messages.
use arm_schema::config::{cap_lines, check_each, check_scalar, expand_per_link};

use crate::disturbance::{DisturbanceTerm, Profile};
pub use crate::error::ConfigError;

/// The longest scenario `name` (it is copied into every summary and the results table).
pub const MAX_NAME_CHARS: usize = 256;

/// How much of each line of a TOML error is shown (the parser quotes the offending line).
const MAX_ECHOED_CHARS: usize = 200;

fn default_substeps() -> u32 {
    4
}

/// Physical parameters of an n-link planar flexible-joint arm, eq. (1)-(2), Table 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmParams {
    /// Number of links n, 1..=16.
    pub n_links: usize,
    /// Link masses m_i [kg], > 0.
    pub link_mass_kg: Vec<f64>,
    /// Link lengths L_i [m], > 0.
    pub link_length_m: Vec<f64>,
    /// Distance from joint i to the centre of mass of link i, L_ci [m], in [0, L_i].
    pub link_com_m: Vec<f64>,
    /// Link inertia about its centre of mass I_i [kg m^2], >= 0.
    pub link_inertia_kgm2: Vec<f64>,
    /// Payload mass at the tip m_p [kg], >= 0.
    #[serde(default)]
    pub payload_mass_kg: f64,
    /// Gravity g [m/s^2], >= 0, acting along -y of the arm plane (0 = horizontal arm).
    #[serde(default)]
    pub gravity_m_s2: f64,
    /// Joint stiffness k_i [N m/rad], > 0.
    pub joint_stiffness_nm_rad: Vec<f64>,
    /// Motor rotor inertia J_mi [kg m^2], > 0.
    pub motor_inertia_kgm2: Vec<f64>,
    /// Gear ratio N_i, > 0. The motor-side inertia seen by the joint is J_i = N_i^2 J_mi.
    pub gear_ratio: Vec<f64>,
}

/// Optional overrides of the *actual* arm the simulated plant integrates (model mismatch).
/// Every field left out equals the nominal value.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmOverrides {
    /// Actual link masses [kg].
    pub link_mass_kg: Option<Vec<f64>>,
    /// Actual link lengths [m].
    pub link_length_m: Option<Vec<f64>>,
    /// Actual centre-of-mass distances [m].
    pub link_com_m: Option<Vec<f64>>,
    /// Actual link inertias [kg m^2].
    pub link_inertia_kgm2: Option<Vec<f64>>,
    /// Actual payload [kg].
    pub payload_mass_kg: Option<f64>,
    /// Actual gravity [m/s^2].
    pub gravity_m_s2: Option<f64>,
    /// Actual joint stiffness [N m/rad].
    pub joint_stiffness_nm_rad: Option<Vec<f64>>,
    /// Actual motor inertia [kg m^2].
    pub motor_inertia_kgm2: Option<Vec<f64>>,
    /// Actual gear ratios.
    pub gear_ratio: Option<Vec<f64>>,
    /// What the simulated encoders report (`[plant.sensors]`; default: exact positions).
    #[serde(default)]
    pub sensors: SensorConfig,
    /// Joint friction of the actual arm (`[plant.friction]`; default: none).
    #[serde(default)]
    pub friction: FrictionConfig,
    /// Amplifier and motor limits (`[plant.actuator]`; default: ideal).
    #[serde(default)]
    pub actuator: ActuatorConfig,
}

/// Simulated encoders: quantisation and additive noise of the measured positions the
/// simulated driver publishes. Per-link lists take 1 value (all links) or n values; an empty
/// list means "off". Speeds, the true disturbance and run.csv's truth columns stay exact.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    /// Link-side (output) encoder counts per revolution, >= 2 (e.g. 131072 = 17 bit).
    #[serde(default)]
    pub link_counts_per_rev: Vec<f64>,
    /// Motor-side encoder counts per *motor* revolution, >= 2. The motor turns N times per
    /// joint revolution, so the joint-side step is 2π / (counts · N).
    #[serde(default)]
    pub motor_counts_per_rev: Vec<f64>,
    /// Standard deviation of white Gaussian noise on the link positions [rad], >= 0.
    #[serde(default)]
    pub link_noise_rad: Vec<f64>,
    /// Standard deviation of white Gaussian noise on the motor positions, joint side [rad].
    #[serde(default)]
    pub motor_noise_rad: Vec<f64>,
    /// Seed of the noise generator: a given seed gives the same samples in every run.
    #[serde(default)]
    pub seed: u64,
}

/// Joint friction, joint side of the gear [N m]: viscous `b v` plus a smooth Coulomb term
/// `F_c tanh(v / v_s)` (continuous, so RK4 integrates it without chattering).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionConfig {
    /// Viscous coefficient on the link (output bearing) side [N m s/rad], >= 0.
    #[serde(default)]
    pub link_viscous_nms_rad: Vec<f64>,
    /// Coulomb level on the link side [N m], >= 0.
    #[serde(default)]
    pub link_coulomb_nm: Vec<f64>,
    /// Viscous coefficient on the motor / gear side, joint-side units [N m s/rad], >= 0.
    #[serde(default)]
    pub motor_viscous_nms_rad: Vec<f64>,
    /// Coulomb level on the motor / gear side, joint-side units [N m], >= 0.
    #[serde(default)]
    pub motor_coulomb_nm: Vec<f64>,
    /// Speed v_s of the tanh smoothing [rad/s], > 0: friction reaches 76 % of F_c at v_s.
    #[serde(default = "default_coulomb_smoothing")]
    pub coulomb_smoothing_rad_s: f64,
}

fn default_coulomb_smoothing() -> f64 {
    0.01
}

impl Default for FrictionConfig {
    fn default() -> Self {
        Self {
            link_viscous_nms_rad: Vec::new(),
            link_coulomb_nm: Vec::new(),
            motor_viscous_nms_rad: Vec::new(),
            motor_coulomb_nm: Vec::new(),
            coulomb_smoothing_rad_s: default_coulomb_smoothing(),
        }
    }
}

/// Actuator (amplifier + motor) between the commanded and the delivered joint torque.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorConfig {
    /// Largest joint-side torque the actuator delivers [N m], > 0 (1 or n values; empty =
    /// unlimited). This is physics, not the driver's `[safety]` limit, which rejects or clamps.
    #[serde(default)]
    pub torque_limit_nm: Vec<f64>,
    /// Time constant of a first-order current-loop lag [s], >= 0 (0 = none).
    #[serde(default)]
    pub lag_s: f64,
    /// Transport delay in whole loop periods, 0 or 1: with 1 the command of cycle k acts over
    /// [t_{k+1}, t_{k+2}).
    #[serde(default)]
    pub delay_periods: u32,
}

/// Loop timing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Timing {
    /// Control loop rate [Hz], 1..=100000. Default scenario: 1000.
    pub rate_hz: f64,
    /// Simulated duration [s], > 0.
    pub duration_s: f64,
    /// RK4 substeps of the plant per control period, 1..=1000 (default 4).
    #[serde(default = "default_substeps")]
    pub rk4_substeps: u32,
}

/// Which Riccati problem the LQR gain comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum LqrDesign {
    /// Continuous-time CARE, as the paper did with MATLAB's `lqr` (default).
    #[default]
    Continuous,
    /// Discrete-time DARE of the ZOH-discretised model at the loop rate.
    Discrete,
}

/// LQR weights, eq. (46)-(47). `u` here is the motor torque tau (u = N tau), see [`crate::lqr`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LqrConfig {
    /// Diagonal of Q (4n entries, state order of eq. (41)), >= 0.
    pub q_diag: Vec<f64>,
    /// Diagonal of R (n entries), > 0.
    pub r_diag: Vec<f64>,
    /// Continuous (default) or discrete design.
    #[serde(default)]
    pub design: LqrDesign,
    /// Link angles of the operating point the model is linearised about and the arm is
    /// regulated to [rad] (n entries; default all zero).
    #[serde(default)]
    pub setpoint_rad: Option<Vec<f64>>,
}

/// Optimal state observer weights, eq. (51).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObserverConfig {
    /// Diagonal of the process weight W (4n entries), >= 0.
    pub w_diag: Vec<f64>,
    /// Diagonal of the measurement weight V (2n entries), > 0.
    pub v_diag: Vec<f64>,
    /// Feed the NDO's estimate into the observer model, `x̂' = A x̂ + B u + E f̂ + G(y − C x̂)`
    /// with the disturbance input map E (default false: the paper's observer, which does not
    /// see the disturbance and so carries a bias while one acts).
    #[serde(default)]
    pub use_disturbance_estimate: bool,
}

/// NDO settings, eq. (17)-(22) and (30)-(36).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NdoConfig {
    /// Observer gain c of eq. (20), > 0.
    pub c: f64,
    /// Bound on every link speed |dq_Li| [rad/s] assumed by the gain bound (Assumption 1), > 0.
    /// One value for all links or n values.
    pub max_joint_speed_rad_s: Vec<f64>,
    /// Accept c below the numerically tight bound (the observer may then diverge).
    #[serde(default)]
    pub allow_gain_below_bound: bool,
    /// Run a c outside the admissible window of the sampled loop (`arm_control::live::
    /// window_check`) with a warning instead of refusing the scenario.
    #[serde(default)]
    pub allow_gain_outside_window: bool,
    /// Compensation u = u_c - f_hat1 - f_hat2 (eq. 19) on or off; overridden by `--ndo`.
    #[serde(default = "default_true")]
    pub compensation: bool,
}

fn default_true() -> bool {
    true
}

/// Disturbance profiles per channel, in N m; each channel is a sum of terms.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DisturbanceConfig {
    /// One list of terms per link (f_dis,1), n lists or none.
    #[serde(default)]
    pub link: Vec<Vec<DisturbanceTerm>>,
    /// One list of terms per motor (f_dis,2), n lists or none.
    #[serde(default)]
    pub motor: Vec<Vec<DisturbanceTerm>>,
}

pub use arm_schema::config::{OverLimit, SafeAction, SafetyConfig, PAPER_TWO_LINK_TOML};

impl From<arm_schema::config::FieldError> for ConfigError {
    fn from(e: arm_schema::config::FieldError) -> Self {
        use arm_schema::config::FieldError;
        match e {
            FieldError::OutOfRange {
                field,
                value,
                allowed,
            } => ConfigError::OutOfRange {
                field,
                value,
                allowed,
            },
            FieldError::LengthMismatch {
                field,
                len,
                n,
                expected,
            } => ConfigError::LengthMismatch {
                field,
                len,
                n,
                expected,
            },
            e @ FieldError::Invalid { .. } => ConfigError::Parse(e.to_string()),
        }
    }
}

/// A complete scenario (see `config/paper_two_link.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Scenario name, copied into `summary.json`.
    pub name: String,
    /// Nominal arm: what estimator and controller believe.
    pub arm: ArmParams,
    /// Actual arm the simulated plant integrates (defaults to nominal).
    #[serde(default)]
    pub plant: ArmOverrides,
    /// Loop timing.
    pub timing: Timing,
    /// Initial true state x(0), 4n entries in the order of eq. (41).
    pub x0: Vec<f64>,
    /// Initial observer state x_hat(0), 4n entries.
    pub x_hat0: Vec<f64>,
    /// LQR design.
    pub lqr: LqrConfig,
    /// State observer design.
    pub observer: ObserverConfig,
    /// NDO.
    pub ndo: NdoConfig,
    /// Disturbances applied to the plant.
    #[serde(default)]
    pub disturbance: DisturbanceConfig,
    /// Safety limits of plant and driver.
    #[serde(default)]
    pub safety: SafetyConfig,
    /// Motion: limits, tolerances and goals (`[motion]`); without it the arm holds the set
    /// point.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motion: Option<crate::goal::MotionConfig>,
    /// Settings of particular drivers (`[driver.udp]`), read by those drivers only.
    #[serde(
        default,
        skip_serializing_if = "arm_schema::config::DriverSections::is_empty"
    )]
    pub driver: arm_schema::config::DriverSections,
}

fn check_len(field: &str, len: usize, n: usize, expected: usize) -> Result<(), ConfigError> {
    if len != expected {
        return Err(ConfigError::LengthMismatch {
            field: field.to_string(),
            len,
            n,
            expected,
        });
    }
    Ok(())
}

/// Checks one arm description (nominal or actual).
fn validate_arm(prefix: &str, a: &ArmParams) -> Result<(), ConfigError> {
    let n = a.n_links;
    arm_schema::config::check_n_links(&format!("{prefix}.n_links"), n)?;
    let per_link: [(&str, &Vec<f64>); 7] = [
        ("link_mass_kg", &a.link_mass_kg),
        ("link_length_m", &a.link_length_m),
        ("link_com_m", &a.link_com_m),
        ("link_inertia_kgm2", &a.link_inertia_kgm2),
        ("joint_stiffness_nm_rad", &a.joint_stiffness_nm_rad),
        ("motor_inertia_kgm2", &a.motor_inertia_kgm2),
        ("gear_ratio", &a.gear_ratio),
    ];
    for (name, v) in per_link {
        check_len(&format!("{prefix}.{name}"), v.len(), n, n)?;
    }
    let pos = |x: f64| x > 0.0;
    let nonneg = |x: f64| x >= 0.0;
    check_each(
        &format!("{prefix}.link_mass_kg"),
        &a.link_mass_kg,
        pos,
        "> 0",
    )?;
    check_each(
        &format!("{prefix}.link_length_m"),
        &a.link_length_m,
        pos,
        "> 0",
    )?;
    check_each(
        &format!("{prefix}.link_inertia_kgm2"),
        &a.link_inertia_kgm2,
        nonneg,
        ">= 0",
    )?;
    check_each(
        &format!("{prefix}.joint_stiffness_nm_rad"),
        &a.joint_stiffness_nm_rad,
        pos,
        "> 0",
    )?;
    check_each(
        &format!("{prefix}.motor_inertia_kgm2"),
        &a.motor_inertia_kgm2,
        pos,
        "> 0",
    )?;
    check_each(&format!("{prefix}.gear_ratio"), &a.gear_ratio, pos, "> 0")?;
    for i in 0..n {
        let (lc, l) = (a.link_com_m[i], a.link_length_m[i]);
        if !lc.is_finite() || lc < 0.0 || lc > l {
            return Err(ConfigError::OutOfRange {
                field: format!("{prefix}.link_com_m[{i}]"),
                value: lc,
                allowed: "0 <= L_ci <= L_i (link_length_m)",
            });
        }
    }
    check_scalar(
        &format!("{prefix}.payload_mass_kg"),
        a.payload_mass_kg,
        nonneg,
        ">= 0",
    )?;
    check_scalar(
        &format!("{prefix}.gravity_m_s2"),
        a.gravity_m_s2,
        nonneg,
        ">= 0",
    )?;
    Ok(())
}

impl Scenario {
    /// Reads, parses and validates a scenario file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_toml_str(&text)
    }

    /// The scenario of `path`, or the shipped paper scenario when no path is given (what every
    /// service binary does with its optional `--config`).
    pub fn load(path: Option<&Path>) -> Result<Self, ConfigError> {
        match path {
            Some(p) => Self::from_file(p),
            None => Ok(Self::paper_two_link()),
        }
    }

    /// Parses and validates a scenario from TOML text.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let s: Scenario = toml::from_str(text)
            .map_err(|e| ConfigError::Parse(cap_lines(&e.to_string(), MAX_ECHOED_CHARS)))?;
        s.validate()?;
        Ok(s)
    }

    /// The paper's section 5 scenario, shipped as `config/paper_two_link.toml`.
    pub fn paper_two_link() -> Self {
        #[allow(clippy::expect_used)]
        Self::from_toml_str(PAPER_TWO_LINK_TOML).expect("shipped paper scenario is valid")
    }

    /// Number of links n.
    pub fn n(&self) -> usize {
        self.arm.n_links
    }

    /// Loop period [s].
    pub fn dt(&self) -> f64 {
        1.0 / self.timing.rate_hz
    }

    /// Number of control cycles in the run.
    pub fn cycles(&self) -> u64 {
        (self.timing.duration_s * self.timing.rate_hz).round() as u64
    }

    /// The actual arm: nominal with the `[plant]` overrides applied.
    pub fn actual_arm(&self) -> ArmParams {
        let o = &self.plant;
        let a = &self.arm;
        ArmParams {
            n_links: a.n_links,
            link_mass_kg: o
                .link_mass_kg
                .clone()
                .unwrap_or_else(|| a.link_mass_kg.clone()),
            link_length_m: o
                .link_length_m
                .clone()
                .unwrap_or_else(|| a.link_length_m.clone()),
            link_com_m: o.link_com_m.clone().unwrap_or_else(|| a.link_com_m.clone()),
            link_inertia_kgm2: o
                .link_inertia_kgm2
                .clone()
                .unwrap_or_else(|| a.link_inertia_kgm2.clone()),
            payload_mass_kg: o.payload_mass_kg.unwrap_or(a.payload_mass_kg),
            gravity_m_s2: o.gravity_m_s2.unwrap_or(a.gravity_m_s2),
            joint_stiffness_nm_rad: o
                .joint_stiffness_nm_rad
                .clone()
                .unwrap_or_else(|| a.joint_stiffness_nm_rad.clone()),
            motor_inertia_kgm2: o
                .motor_inertia_kgm2
                .clone()
                .unwrap_or_else(|| a.motor_inertia_kgm2.clone()),
            gear_ratio: o.gear_ratio.clone().unwrap_or_else(|| a.gear_ratio.clone()),
        }
    }

    /// Per-link speed bounds [rad/s] for the NDO gain bound (n entries).
    pub fn max_joint_speed(&self) -> Vec<f64> {
        // validate() guarantees the length is 1 or n.
        expand_per_link(
            "ndo.max_joint_speed_rad_s",
            &self.ndo.max_joint_speed_rad_s,
            self.n(),
        )
        .unwrap_or_else(|_| vec![1.0; self.n()])
    }

    /// Per-joint torque limits [N m] (n entries).
    pub fn torque_limit(&self) -> Vec<f64> {
        expand_per_link(
            "safety.torque_limit_nm",
            &self.safety.torque_limit_nm,
            self.n(),
        )
        .unwrap_or_else(|_| vec![f64::INFINITY; self.n()])
    }

    /// The drive's torque per joint [N m] (n entries): the smallest of the driver's
    /// `safety.torque_limit_nm` and the actuator's `[plant.actuator] torque_limit_nm`.
    pub fn drive_torque_limit(&self) -> Vec<f64> {
        let mut t = self.torque_limit();
        let a = &self.plant.actuator.torque_limit_nm;
        if !a.is_empty() {
            if let Ok(a) = expand_per_link("plant.actuator.torque_limit_nm", a, self.n()) {
                for (t, a) in t.iter_mut().zip(a) {
                    *t = t.min(a);
                }
            }
        }
        t
    }

    /// Per-link position limits [rad] (n entries).
    pub fn position_limit(&self) -> Vec<f64> {
        expand_per_link(
            "safety.position_limit_rad",
            &self.safety.position_limit_rad,
            self.n(),
        )
        .unwrap_or_else(|_| vec![f64::INFINITY; self.n()])
    }

    /// Setpoint link angles [rad] (n entries).
    pub fn setpoint(&self) -> Vec<f64> {
        self.lqr
            .setpoint_rad
            .clone()
            .unwrap_or_else(|| vec![0.0; self.n()])
    }

    /// The disturbance profile of the plant.
    pub fn profile(&self) -> Profile {
        Profile::new(self.n(), &self.disturbance.link, &self.disturbance.motor)
    }

    /// Checks every value once; the error names the field, the value and the allowed range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let name_len = self.name.chars().count();
        if name_len > MAX_NAME_CHARS {
            return Err(ConfigError::TooLong {
                field: "name".into(),
                len: name_len,
                max: MAX_NAME_CHARS,
            });
        }
        validate_arm("arm", &self.arm)?;
        let n = self.n();
        validate_arm("plant", &self.actual_arm())?;
        let t = &self.timing;
        // Shared with the driver SDK, like the safety section below.
        arm_schema::config::check_timing(t.rate_hz, t.duration_s)?;
        if !(1..=1000).contains(&t.rk4_substeps) {
            return Err(ConfigError::OutOfRange {
                field: "timing.rk4_substeps".into(),
                value: t.rk4_substeps as f64,
                allowed: "1 ..= 1000",
            });
        }
        check_len("x0", self.x0.len(), n, 4 * n)?;
        check_len("x_hat0", self.x_hat0.len(), n, 4 * n)?;
        check_each("x0", &self.x0, |_| true, "finite")?;
        check_each("x_hat0", &self.x_hat0, |_| true, "finite")?;
        check_len("lqr.q_diag", self.lqr.q_diag.len(), n, 4 * n)?;
        check_len("lqr.r_diag", self.lqr.r_diag.len(), n, n)?;
        check_each(
            "lqr.q_diag",
            &self.lqr.q_diag,
            |x| x >= 0.0,
            ">= 0 (Q positive semidefinite)",
        )?;
        for (i, &r) in self.lqr.r_diag.iter().enumerate() {
            if !r.is_finite() || r <= 0.0 {
                return Err(ConfigError::NotDefinite {
                    field: format!("lqr.r_diag (entry {i} = {r})"),
                    required: "positive definite",
                    min_eigenvalue: r,
                });
            }
        }
        if let Some(sp) = &self.lqr.setpoint_rad {
            check_len("lqr.setpoint_rad", sp.len(), n, n)?;
            check_each("lqr.setpoint_rad", sp, |_| true, "finite")?;
        }
        check_len("observer.w_diag", self.observer.w_diag.len(), n, 4 * n)?;
        check_len("observer.v_diag", self.observer.v_diag.len(), n, 2 * n)?;
        check_each(
            "observer.w_diag",
            &self.observer.w_diag,
            |x| x >= 0.0,
            ">= 0 (W positive semidefinite)",
        )?;
        for (i, &v) in self.observer.v_diag.iter().enumerate() {
            if !v.is_finite() || v <= 0.0 {
                return Err(ConfigError::NotDefinite {
                    field: format!("observer.v_diag (entry {i} = {v})"),
                    required: "positive definite",
                    min_eigenvalue: v,
                });
            }
        }
        check_scalar("ndo.c", self.ndo.c, |x| x > 0.0, "> 0")?;
        let speeds = expand_per_link(
            "ndo.max_joint_speed_rad_s",
            &self.ndo.max_joint_speed_rad_s,
            n,
        )?;
        check_each("ndo.max_joint_speed_rad_s", &speeds, |x| x > 0.0, "> 0")?;
        let d = &self.disturbance;
        if !d.link.is_empty() {
            check_len("disturbance.link", d.link.len(), n, n)?;
        }
        if !d.motor.is_empty() {
            check_len("disturbance.motor", d.motor.len(), n, n)?;
        }
        for (side, lists) in [("link", &d.link), ("motor", &d.motor)] {
            for (i, terms) in lists.iter().enumerate() {
                for (j, term) in terms.iter().enumerate() {
                    term.validate(&format!("disturbance.{side}[{i}][{j}]"))?;
                }
            }
        }
        validate_realism(&self.plant, n)?;
        // The driver SDK checks this section with the same code (`arm_driver::DriverConfig`).
        self.safety.validate(n)?;
        if let Some(udp) = &self.driver.udp {
            udp.validate()?;
        }
        if let Some(ecat) = &self.driver.ethercat {
            ecat.validate(n)?;
        }
        self.validate_motion(&speeds)
    }

    /// `[motion]`: its limits against the arm's, and every goal's shape (what a goal asks
    /// for is the planner's to judge).
    fn validate_motion(&self, ndo_speeds: &[f64]) -> Result<(), ConfigError> {
        let Some(m) = &self.motion else {
            return Ok(());
        };
        let n = self.n();
        m.limits(
            n,
            &self.drive_torque_limit(),
            &self.position_limit(),
            ndo_speeds,
        )?;
        for (i, g) in m.goals.iter().enumerate() {
            g.check_shape(n, &format!("motion.goal[{i}]"))
                .map_err(ConfigError::Motion)?;
        }
        Ok(())
    }
}

/// A per-link list of `[plant.*]`: empty (off), 1 or n entries, each finite and `ok`.
fn check_optional_per_link(
    field: &str,
    v: &[f64],
    n: usize,
    ok: impl Fn(f64) -> bool,
    allowed: &'static str,
) -> Result<(), ConfigError> {
    if v.is_empty() {
        return Ok(());
    }
    expand_per_link(field, v, n)?;
    check_each(field, v, ok, allowed)?;
    Ok(())
}

/// `[plant.sensors]`, `[plant.friction]` and `[plant.actuator]`.
fn validate_realism(p: &ArmOverrides, n: usize) -> Result<(), ConfigError> {
    let (s, f) = (&p.sensors, &p.friction);
    let counts = [
        ("plant.sensors.link_counts_per_rev", &s.link_counts_per_rev),
        (
            "plant.sensors.motor_counts_per_rev",
            &s.motor_counts_per_rev,
        ),
    ];
    for (field, v) in counts {
        check_optional_per_link(field, v, n, |x| x >= 2.0, ">= 2")?;
    }
    let nonneg = [
        ("plant.sensors.link_noise_rad", &s.link_noise_rad),
        ("plant.sensors.motor_noise_rad", &s.motor_noise_rad),
        (
            "plant.friction.link_viscous_nms_rad",
            &f.link_viscous_nms_rad,
        ),
        ("plant.friction.link_coulomb_nm", &f.link_coulomb_nm),
        (
            "plant.friction.motor_viscous_nms_rad",
            &f.motor_viscous_nms_rad,
        ),
        ("plant.friction.motor_coulomb_nm", &f.motor_coulomb_nm),
    ];
    for (field, v) in nonneg {
        check_optional_per_link(field, v, n, |x| x >= 0.0, ">= 0")?;
    }
    check_optional_per_link(
        "plant.actuator.torque_limit_nm",
        &p.actuator.torque_limit_nm,
        n,
        |x| x > 0.0,
        "> 0",
    )?;
    check_scalar(
        "plant.friction.coulomb_smoothing_rad_s",
        p.friction.coulomb_smoothing_rad_s,
        |x| x > 0.0,
        "> 0",
    )?;
    check_scalar(
        "plant.actuator.lag_s",
        p.actuator.lag_s,
        |x| x >= 0.0,
        ">= 0",
    )?;
    if p.actuator.delay_periods > 1 {
        return Err(ConfigError::OutOfRange {
            field: "plant.actuator.delay_periods".into(),
            value: f64::from(p.actuator.delay_periods),
            allowed: "0 or 1",
        });
    }
    Ok(())
}

#[cfg(test)]
mod name_and_parse_error_tests {
    use super::*;

    #[test]
    fn a_name_too_long_and_a_huge_bad_line_are_refused_briefly() {
        let long = PAPER_TWO_LINK_TOML.replacen(
            "name = \"",
            &format!("name = \"{}", "n".repeat(70_000)),
            1,
        );
        assert_ne!(long, PAPER_TWO_LINK_TOML, "the shipped scenario has a name");
        let e = Scenario::from_toml_str(&long).unwrap_err().to_string();
        assert!(e.starts_with("name is 700"), "{}", &e[..e.len().min(300)]);
        assert!(
            e.ends_with("characters long; at most 256 are allowed"),
            "{e}"
        );

        let bad = format!(
            "{PAPER_TWO_LINK_TOML}\nbroken = [{}",
            "1,".repeat(2_000_000)
        );
        let e = Scenario::from_toml_str(&bad).unwrap_err().to_string();
        assert!(
            e.starts_with("invalid config: "),
            "{}",
            &e[..e.len().min(300)]
        );
        assert!(e.len() < 2_000, "{} bytes echoed", e.len());
        assert!(e.contains("more characters)"), "{e}");
    }
}
