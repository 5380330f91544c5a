//! `[driver.ethercat]`: how the EtherCAT driver reaches its CiA 402 drives and scales their
//! units. The emulated drives (`arm-ecat-emu`) read the same section as the description of
//! the hardware they stand in for (encoders, gear, rated torque), so one file configures both
//! sides of the bus.

use serde::{Deserialize, Serialize};

use crate::field::FieldError;

/// How the drives' cycle is tied to the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SyncMode {
    /// Distributed clocks: SYNC0 at the loop rate on drives that support it (the others run
    /// SM-synchronous). The default for realtime runs.
    #[default]
    Dc,
    /// SM-synchronous: each drive's cycle is the arrival of its process data (lockstep runs
    /// always use it: there is no wall-clock rate to synchronise to).
    Sm,
}

/// `[driver.ethercat]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EthercatConfig {
    /// The network interface the drives hang off (a raw socket: the driver needs
    /// `CAP_NET_RAW`). Without one, `arm-launch --driver ethercat` uses the emulated drives'
    /// veth pair (`scripts/ecat-net.sh`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub interface: Option<String>,
    /// How the drives' cycle follows the loop (`dc` or `sm`).
    #[serde(default)]
    pub sync: SyncMode,
    /// Longest wait for a process-data frame to come back [µs] before the tick is a
    /// `fieldbus_frame_lost` fault. Default: one period at the configured rate (the frame is
    /// lost when it is not back before the next one would leave).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame_timeout_us: Option<f64>,
    /// The drives' process-data watchdog [ms] (ESC register 0x0420): a drive that receives
    /// no process data for this long removes torque on its own (a master that died or a
    /// cable that was pulled). 0 disables it (not recommended).
    #[serde(default = "EthercatConfig::default_watchdog_ms")]
    pub watchdog_ms: f64,
    /// Longest time from PRE-OP to every drive in OPERATION ENABLED at start-up [ms].
    #[serde(default = "EthercatConfig::default_startup_timeout_ms")]
    pub startup_timeout_ms: f64,
    /// One entry per joint, in joint order (1 entry: the same for every joint).
    #[serde(default = "EthercatConfig::default_joints")]
    pub joint: Vec<EthercatJoint>,
    /// The scenario's `[arm] gear_ratio` (1 or n entries), the joints' default gear; filled in
    /// by whoever reads the scenario.
    #[serde(skip)]
    pub arm_gear_ratio: Vec<f64>,
}

/// One joint's drive: where it is on the bus and how its units scale.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EthercatJoint {
    /// Position of the drive on the bus (0 = first SubDevice after the MainDevice).
    /// Default: the joint's index.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub subdevice: Option<usize>,
    /// Motor encoder counts per motor revolution (0x608F).
    #[serde(default = "EthercatJoint::default_motor_counts")]
    pub motor_counts_per_rev: u32,
    /// Load-side (link) encoder counts per link revolution.
    #[serde(default = "EthercatJoint::default_link_counts")]
    pub link_counts_per_rev: u32,
    /// Motor revolutions per link revolution (0x6091); the model's motor angle is the motor
    /// shaft's angle divided by it. Default: the joint's `[arm] gear_ratio`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gear_ratio: Option<f64>,
    /// Motor rated torque [N m, motor side] (0x6076), the unit of the per-mille target and
    /// actual torques. Absent: read from the drive.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rated_torque_nm: Option<f64>,
    /// Motor encoder count at motor angle 0.
    #[serde(default)]
    pub motor_zero_counts: i32,
    /// Link encoder count at link angle 0.
    #[serde(default)]
    pub link_zero_counts: i32,
    /// The object carrying the load-side encoder in the TxPDO, `"0xIIII:SS"` (default
    /// 0x60E4:01, the first additional position actual value of a dual-encoder drive).
    #[serde(default = "EthercatJoint::default_link_object")]
    pub link_position_object: String,
}

impl Default for EthercatJoint {
    fn default() -> Self {
        Self {
            subdevice: None,
            motor_counts_per_rev: Self::default_motor_counts(),
            link_counts_per_rev: Self::default_link_counts(),
            gear_ratio: None,
            rated_torque_nm: None,
            motor_zero_counts: 0,
            link_zero_counts: 0,
            link_position_object: Self::default_link_object(),
        }
    }
}

impl Default for EthercatConfig {
    fn default() -> Self {
        Self {
            interface: None,
            sync: SyncMode::default(),
            frame_timeout_us: None,
            watchdog_ms: Self::default_watchdog_ms(),
            startup_timeout_ms: Self::default_startup_timeout_ms(),
            joint: Self::default_joints(),
            arm_gear_ratio: Vec::new(),
        }
    }
}

impl EthercatJoint {
    fn default_motor_counts() -> u32 {
        1 << 20
    }
    fn default_link_counts() -> u32 {
        1 << 19
    }
    fn default_link_object() -> String {
        "0x60E4:01".to_owned()
    }

    /// The link encoder's object as (index, subindex).
    pub fn link_object(&self) -> Result<(u16, u8), FieldError> {
        parse_object(&self.link_position_object).ok_or(FieldError::Invalid {
            field: "driver.ethercat.joint.link_position_object".to_owned(),
            value: self.link_position_object.clone(),
            expected: "an object as \"0xIIII:SS\", e.g. \"0x60E4:01\"",
        })
    }
}

fn parse_object(s: &str) -> Option<(u16, u8)> {
    let (i, sub) = s.trim().split_once(':')?;
    let i = i.strip_prefix("0x").or_else(|| i.strip_prefix("0X"))?;
    let sub = sub.strip_prefix("0x").unwrap_or(sub);
    Some((
        u16::from_str_radix(i, 16).ok()?,
        u8::from_str_radix(sub, 16).ok()?,
    ))
}

/// The sections of a scenario file this module reads; serde ignores the others.
#[derive(Deserialize)]
struct ScenarioFile {
    #[serde(default)]
    driver: DriverFile,
    #[serde(default)]
    arm: ArmFile,
}

/// `[arm]`, of which only the gear ratios.
#[derive(Default, Deserialize)]
struct ArmFile {
    #[serde(default)]
    gear_ratio: Vec<f64>,
}

/// `[driver]`, of which only `ethercat` (the other drivers' sections are theirs to check).
#[derive(Default, Deserialize)]
struct DriverFile {
    ethercat: Option<EthercatConfig>,
}

impl EthercatConfig {
    /// `[driver.ethercat]` of a scenario file's text (`None` if absent; not yet validated:
    /// [`validate`](Self::validate) needs the arm's joint count).
    pub fn from_scenario_toml(text: &str) -> Result<Option<Self>, String> {
        let f: ScenarioFile =
            toml::from_str(text).map_err(|e| format!("invalid [driver] section: {e}"))?;
        Ok(f.driver.ethercat.map(|mut e| {
            e.arm_gear_ratio = f.arm.gear_ratio;
            e
        }))
    }

    /// The section of a scenario's text, or its defaults when absent (the `[arm]` gear ratios
    /// filled in either way).
    pub fn from_scenario_toml_or_default(text: &str) -> Result<Self, String> {
        let f: ScenarioFile =
            toml::from_str(text).map_err(|e| format!("invalid [driver] section: {e}"))?;
        let mut e = f.driver.ethercat.unwrap_or_default();
        e.arm_gear_ratio = f.arm.gear_ratio;
        Ok(e)
    }

    fn default_watchdog_ms() -> f64 {
        100.0
    }
    fn default_startup_timeout_ms() -> f64 {
        5000.0
    }
    fn default_joints() -> Vec<EthercatJoint> {
        vec![EthercatJoint::default()]
    }

    /// The joints' entries expanded to `n` (one entry applies to all), with their bus
    /// positions filled in, checked.
    pub fn joints(&self, n: usize) -> Result<Vec<EthercatJoint>, FieldError> {
        let list: Vec<EthercatJoint> = match self.joint.len() {
            1 => vec![self.joint[0].clone(); n],
            len if len == n => self.joint.clone(),
            len => {
                return Err(FieldError::LengthMismatch {
                    field: "driver.ethercat.joint".to_owned(),
                    len,
                    n,
                    expected: n,
                })
            }
        };
        let mut seen = Vec::with_capacity(n);
        let mut out = Vec::with_capacity(n);
        for (i, mut j) in list.into_iter().enumerate() {
            let field = |name: &str| format!("driver.ethercat.joint[{i}].{name}");
            let pos = j.subdevice.unwrap_or(i);
            if seen.contains(&pos) {
                return Err(FieldError::Invalid {
                    field: field("subdevice"),
                    value: pos.to_string(),
                    expected: "a bus position no other joint uses",
                });
            }
            seen.push(pos);
            j.subdevice = Some(pos);
            let arm_gear = match self.arm_gear_ratio.as_slice() {
                [g] => Some(*g),
                g => g.get(i).copied(),
            };
            let gear = j.gear_ratio.or(arm_gear).unwrap_or(1.0);
            j.gear_ratio = Some(gear);
            for (name, v) in [
                ("motor_counts_per_rev", j.motor_counts_per_rev),
                ("link_counts_per_rev", j.link_counts_per_rev),
            ] {
                if v == 0 || v > (1 << 30) {
                    return Err(FieldError::OutOfRange {
                        field: field(name),
                        value: f64::from(v),
                        allowed: "1..=2^30 counts per revolution",
                    });
                }
            }
            if !(gear.is_finite() && (1e-3..=1e4).contains(&gear.abs())) {
                return Err(FieldError::OutOfRange {
                    field: field("gear_ratio"),
                    value: gear,
                    allowed: "1e-3..=1e4 in magnitude (negative: the motor turns the other way)",
                });
            }
            if let Some(t) = j.rated_torque_nm {
                if !(t.is_finite() && t > 0.0 && t <= 4.0e6) {
                    return Err(FieldError::OutOfRange {
                        field: field("rated_torque_nm"),
                        value: t,
                        allowed: "> 0 and <= 4e6 N m (0x6076 holds mN m in 32 bits)",
                    });
                }
            }
            j.link_object()?;
            out.push(j);
        }
        Ok(out)
    }

    /// Checks every field for an arm of `n` joints.
    pub fn validate(&self, n: usize) -> Result<(), FieldError> {
        if let Some(t) = self.frame_timeout_us {
            if !(t.is_finite() && (10.0..=1.0e6).contains(&t)) {
                return Err(FieldError::OutOfRange {
                    field: "driver.ethercat.frame_timeout_us".to_owned(),
                    value: t,
                    allowed: "10..=1e6 µs",
                });
            }
        }
        if !(self.watchdog_ms.is_finite() && (0.0..=6000.0).contains(&self.watchdog_ms)) {
            return Err(FieldError::OutOfRange {
                field: "driver.ethercat.watchdog_ms".to_owned(),
                value: self.watchdog_ms,
                allowed: "0..=6000 ms (the ESC's 16-bit watchdog at 100 µs per count)",
            });
        }
        if !(self.startup_timeout_ms.is_finite()
            && (1.0..=600_000.0).contains(&self.startup_timeout_ms))
        {
            return Err(FieldError::OutOfRange {
                field: "driver.ethercat.startup_timeout_ms".to_owned(),
                value: self.startup_timeout_ms,
                allowed: "1..=600000 ms",
            });
        }
        if let Some(i) = &self.interface {
            if i.is_empty() || i.len() > 15 || i.contains(['/', ' ', '\0']) {
                return Err(FieldError::Invalid {
                    field: "driver.ethercat.interface".to_owned(),
                    value: i.clone(),
                    expected: "a network interface name (1-15 characters, no '/' or spaces)",
                });
            }
        }
        self.joints(n).map(|_| ())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_expand_to_every_joint_in_bus_order() {
        let c: EthercatConfig = toml::from_str("").expect("empty section");
        let j = c.joints(3).expect("valid");
        assert_eq!(j.len(), 3);
        assert_eq!(
            j.iter().map(|j| j.subdevice).collect::<Vec<_>>(),
            [Some(0), Some(1), Some(2)]
        );
        assert_eq!(j[0].link_object().expect("default"), (0x60E4, 1));
        assert_eq!(j[0].gear_ratio, Some(1.0), "no [arm] gear: 1");
    }

    #[test]
    fn the_gear_defaults_to_the_arms() {
        let text = "[arm]\ngear_ratio = [3.0, 5.0]\n[driver.ethercat]\n[[driver.ethercat.joint]]\n";
        let c = EthercatConfig::from_scenario_toml(text)
            .expect("parses")
            .expect("present");
        let j = c.joints(2).expect("valid");
        assert_eq!((j[0].gear_ratio, j[1].gear_ratio), (Some(3.0), Some(5.0)));
        let text = "[arm]\ngear_ratio = [3.0]\n[driver.ethercat]\n[[driver.ethercat.joint]]\ngear_ratio = -2.0\n";
        let c = EthercatConfig::from_scenario_toml(text)
            .expect("parses")
            .expect("present");
        assert_eq!(c.joints(2).expect("valid")[1].gear_ratio, Some(-2.0));
        let c = EthercatConfig::from_scenario_toml_or_default("[arm]\ngear_ratio = [3.0]\n")
            .expect("parses");
        assert_eq!(c.joints(2).expect("valid")[1].gear_ratio, Some(3.0));
    }

    #[test]
    fn bad_values_are_named() {
        let c: EthercatConfig = toml::from_str(
            "[[joint]]\ngear_ratio = 0.0\n[[joint]]\nlink_position_object = \"6064\"\n",
        )
        .expect("parses");
        let e = c.validate(2).err().map(|e| e.to_string());
        assert_eq!(
            e.as_deref(),
            Some("driver.ethercat.joint[0].gear_ratio = 0 is out of range: 1e-3..=1e4 in magnitude (negative: the motor turns the other way)")
        );
        let c: EthercatConfig =
            toml::from_str("[[joint]]\nsubdevice = 1\n[[joint]]\nsubdevice = 1\n").expect("parses");
        assert!(c.validate(2).is_err());
        let c: EthercatConfig = toml::from_str("watchdog_ms = nan").expect("parses");
        assert!(c.validate(2).is_err());
        let c: EthercatConfig = toml::from_str("[[joint]]\n[[joint]]\n").expect("parses");
        assert!(c.validate(3).is_err(), "2 entries for 3 joints");
        let c: EthercatConfig =
            toml::from_str("[[joint]]\nlink_position_object = \"0x60E4\"\n").expect("parses");
        assert!(c.validate(1).is_err());
        assert!(toml::from_str::<EthercatConfig>("frobnicate = 1").is_err());
    }
}
