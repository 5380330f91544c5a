//! The recording's message types: one JSON object per sample, described by a JSON schema.
//!
//! JSON with `jsonschema` is the MCAP encoding Foxglove, Lichtblick and PlotJuggler read
//! without generated code: every field is plottable by its path (`/arm/sensor.link_pos_rad[0]`)
//! and the schema carries the units in the field names and descriptions. Protobuf with
//! Foxglove's `JointState` would be richer in Foxglove's 3D panels, but needs a code generator
//! and maps the paper's link/motor pairs and disturbance estimates onto fields that do not fit
//! them. The cost of JSON (bytes, formatting) is paid by the recorder on its own core; zstd
//! chunks take most of the size away.
//!
//! Arrays hold the `n` used links only. Numbers are the shortest decimal that parses back to
//! the same `f64` (serde_json's `ryu`), so a value read back equals the sample's bit for bit.
//! JSON has no NaN or infinity: such a value is written as `null`.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use shared_types::{SensorSample, StateEstimate, TorqueCommand, NO_COMMAND_SEQ};

/// A sensor sample as recorded on `/arm/sensor`.
#[derive(Debug, Serialize, JsonSchema)]
#[schemars(rename = "arm.SensorSample", deny_unknown_fields)]
pub struct SensorMsg<'a> {
    /// Tick k.
    pub seq: u64,
    /// Plant time t_k = k / rate [s].
    pub sim_time_s: f64,
    /// CLOCK_MONOTONIC time of publication [ns].
    pub t_publish_ns: u64,
    /// The driver is in its safe state.
    pub safe_state: bool,
    /// The driver's last sample.
    pub stopping: bool,
    /// Speeds and disturbances are the simulator's true values.
    pub has_true_state: bool,
    /// seq of the command applied over [t_(k-1), t_k); null when none was (start, safe state).
    pub applied_cmd_seq: Option<u64>,
    /// Measured link angles q_L [rad].
    pub link_pos_rad: &'a [f64],
    /// Measured motor angles q_a [rad].
    pub motor_pos_rad: &'a [f64],
    /// Torque applied over [t_(k-1), t_k) [N m].
    pub applied_torque_nm: &'a [f64],
    /// True link speeds [rad/s] (simulator; 0 on hardware).
    pub link_vel_rad_s: &'a [f64],
    /// True motor speeds [rad/s] (simulator; 0 on hardware).
    pub motor_vel_rad_s: &'a [f64],
    /// Link-side disturbance applied [N m] (simulator; 0 on hardware).
    pub f_link_nm: &'a [f64],
    /// Motor-side disturbance applied [N m] (simulator; 0 on hardware).
    pub f_motor_nm: &'a [f64],
}

impl<'a> SensorMsg<'a> {
    /// The message of sample `s`.
    pub fn of(s: &'a SensorSample) -> Self {
        let n = links(s.header.n_links);
        let h = &s.header;
        Self {
            seq: h.seq,
            sim_time_s: s.sim_time_s,
            t_publish_ns: s.t_publish_ns,
            safe_state: h.has(SensorSample::FLAG_SAFE_STATE),
            stopping: h.has(SensorSample::FLAG_STOPPING),
            has_true_state: h.has(SensorSample::FLAG_HAS_TRUE_STATE),
            applied_cmd_seq: (s.applied_cmd_seq != NO_COMMAND_SEQ).then_some(s.applied_cmd_seq),
            link_pos_rad: &s.link_pos_rad[..n],
            motor_pos_rad: &s.motor_pos_rad[..n],
            applied_torque_nm: &s.applied_torque_nm[..n],
            link_vel_rad_s: &s.link_vel_rad_s[..n],
            motor_vel_rad_s: &s.motor_vel_rad_s[..n],
            f_link_nm: &s.f_link_nm[..n],
            f_motor_nm: &s.f_motor_nm[..n],
        }
    }
}

/// A state estimate as recorded on `/arm/estimate`.
#[derive(Debug, Serialize, JsonSchema)]
#[schemars(rename = "arm.StateEstimate", deny_unknown_fields)]
pub struct EstimateMsg<'a> {
    /// The tick k answered.
    pub seq: u64,
    /// Plant time t_k [s].
    pub sim_time_s: f64,
    /// The sensor sample held NaN/inf; the last good estimate is repeated.
    pub invalid_input: bool,
    /// The sensor sample said the driver is in its safe state.
    pub driver_safe: bool,
    /// Live parameter epoch it was computed with (0: the start configuration).
    pub param_epoch: u32,
    /// Sensor publication to the estimator's receipt [us].
    pub driver_to_estimator_us: f64,
    /// The estimator's computation [us].
    pub compute_us: f64,
    /// CLOCK_MONOTONIC time of publication [ns].
    pub t_publish_ns: u64,
    /// Link angles used as measurement [rad].
    pub link_pos_rad: &'a [f64],
    /// Motor angles used as measurement [rad].
    pub motor_pos_rad: &'a [f64],
    /// Estimated link speeds [rad/s] (observer, eq. 49-51).
    pub link_vel_hat_rad_s: &'a [f64],
    /// Estimated motor speeds [rad/s].
    pub motor_vel_hat_rad_s: &'a [f64],
    /// The observer's link angles [rad].
    pub link_pos_hat_rad: &'a [f64],
    /// The observer's motor angles [rad].
    pub motor_pos_hat_rad: &'a [f64],
    /// NDO link-side disturbance estimate f_hat_1 [N m] (eq. 17-22).
    pub f_hat_link_nm: &'a [f64],
    /// NDO motor-side disturbance estimate f_hat_2 [N m].
    pub f_hat_motor_nm: &'a [f64],
}

impl<'a> EstimateMsg<'a> {
    /// The message of estimate `e`.
    pub fn of(e: &'a StateEstimate) -> Self {
        let n = links(e.header.n_links);
        let h = &e.header;
        Self {
            seq: h.seq,
            sim_time_s: e.sim_time_s,
            invalid_input: h.has(StateEstimate::FLAG_INVALID_INPUT),
            driver_safe: h.has(StateEstimate::FLAG_DRIVER_SAFE),
            param_epoch: h.param_epoch,
            driver_to_estimator_us: us(e.t_receive_ns.saturating_sub(e.t_sensor_publish_ns)),
            compute_us: us(e.compute_ns),
            t_publish_ns: e.t_publish_ns,
            link_pos_rad: &e.link_pos_rad[..n],
            motor_pos_rad: &e.motor_pos_rad[..n],
            link_vel_hat_rad_s: &e.link_vel_hat_rad_s[..n],
            motor_vel_hat_rad_s: &e.motor_vel_hat_rad_s[..n],
            link_pos_hat_rad: &e.link_pos_hat_rad[..n],
            motor_pos_hat_rad: &e.motor_pos_hat_rad[..n],
            f_hat_link_nm: &e.f_hat_link_nm[..n],
            f_hat_motor_nm: &e.f_hat_motor_nm[..n],
        }
    }
}

/// A torque command as recorded on `/arm/command`.
#[derive(Debug, Serialize, JsonSchema)]
#[schemars(rename = "arm.TorqueCommand", deny_unknown_fields)]
pub struct CommandMsg<'a> {
    /// The tick k answered.
    pub seq: u64,
    /// Plant time t_k [s].
    pub sim_time_s: f64,
    /// The NDO compensation is in torque_nm (eq. 19).
    pub compensation_on: bool,
    /// The estimate was invalid; the last good command is repeated.
    pub invalid_input: bool,
    /// Asks a driver in its safe state to resume.
    pub rearm: bool,
    /// Live parameter epoch it was computed with (0: the start configuration).
    pub param_epoch: u32,
    /// Estimate publication to the controller's receipt [us].
    pub estimator_to_controller_us: f64,
    /// The controller's computation [us].
    pub compute_us: f64,
    /// Sensor publication to this command's publication [us].
    pub sensor_to_command_us: f64,
    /// CLOCK_MONOTONIC time of publication [ns].
    pub t_publish_ns: u64,
    /// Torque to apply u [N m] (eq. 1, 19).
    pub torque_nm: &'a [f64],
    /// Its LQR part u_c [N m] (eq. 47).
    pub u_c_nm: &'a [f64],
    /// The link reference q_d it tracks [rad] (the set point when regulating).
    pub reference_rad: &'a [f64],
}

impl<'a> CommandMsg<'a> {
    /// The message of command `c`.
    pub fn of(c: &'a TorqueCommand) -> Self {
        let n = links(c.header.n_links);
        let h = &c.header;
        Self {
            seq: h.seq,
            sim_time_s: c.sim_time_s,
            compensation_on: h.has(TorqueCommand::FLAG_COMPENSATION_ON),
            invalid_input: h.has(TorqueCommand::FLAG_INVALID_INPUT),
            rearm: h.has(TorqueCommand::FLAG_REARM),
            param_epoch: h.param_epoch,
            estimator_to_controller_us: us(c.t_receive_ns.saturating_sub(c.t_est_publish_ns)),
            compute_us: us(c.compute_ns),
            sensor_to_command_us: us(c.t_publish_ns.saturating_sub(c.t_sensor_publish_ns)),
            t_publish_ns: c.t_publish_ns,
            torque_nm: &c.torque_nm[..n],
            u_c_nm: &c.u_c_nm[..n],
            reference_rad: &c.reference_rad[..n],
        }
    }
}

/// What happened to the loop, on `/arm/events`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(rename = "arm.Event", deny_unknown_fields)]
pub struct EventMsg {
    /// The tick the event belongs to.
    pub cycle: u64,
    /// `safe_state`, `rearmed`, `deadline_miss`, `missing_samples`, `final_sample` or
    /// `param_change`.
    pub kind: String,
    /// A sentence for the reader.
    pub detail: String,
}

/// A goal event, on `/arm/motion` (see `shared_types::motion`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(rename = "arm.MotionEvent", deny_unknown_fields)]
pub struct MotionMsg {
    /// The cycle it happened at (an acceptance: the cycle the goal takes effect at; a
    /// refusal: the loop's cycle then).
    pub cycle: u64,
    /// `accepted`, `refused`, `declined`, `started`, `preempted`, `succeeded`,
    /// `goal_tolerance_missed` or `aborted`.
    pub kind: String,
    /// The goal's number in the run (absent for a refusal).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub goal: Option<u32>,
    /// The joint concerned (0-based), if one is.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub joint: Option<u32>,
    /// How far it was off [rad].
    pub error_rad: f64,
    /// The goal's reference span [s] (0 when unknown).
    pub start_s: f64,
    /// When its reference reaches the goal [s].
    pub end_s: f64,
    /// The live change's epoch (accepted, declined), else 0.
    pub param_epoch: u32,
    /// The goal, or the reason.
    pub detail: String,
}

impl MotionMsg {
    /// The message of an event sample.
    pub fn of(e: &shared_types::motion::MotionEvent) -> Self {
        use shared_types::motion::{MotionEventKind, NONE};
        let some = |v: u32| (v != NONE).then_some(v);
        Self {
            cycle: e.header.seq,
            kind: MotionEventKind::from_u32(e.kind)
                .map_or_else(|| format!("unknown({})", e.kind), |k| k.as_str().to_owned()),
            goal: some(e.goal),
            joint: some(e.joint),
            error_rad: e.error_rad,
            start_s: e.start_s,
            end_s: e.end_s,
            param_epoch: e.header.param_epoch,
            detail: shared_types::params::text(&e.text),
        }
    }
}

/// The JSON schema of `T`, as the MCAP schema record's data.
pub fn schema_of<T: JsonSchema>() -> Vec<u8> {
    let schema = schemars::schema_for!(T);
    // A schema of plain derived types always serialises.
    serde_json::to_vec(&schema).unwrap_or_default()
}

/// The header's link count as an array length (a wrong header was refused upstream; the
/// recorder still never indexes past the arrays).
fn links(n: u32) -> usize {
    (n as usize).min(shared_types::MAX_LINKS)
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use shared_types::SampleHeader;

    #[test]
    fn a_sensor_sample_reads_back_bit_for_bit_with_only_its_links() {
        let mut s = SensorSample {
            header: SampleHeader::new(2, 41),
            sim_time_s: 0.041,
            applied_cmd_seq: 40,
            ..SensorSample::default()
        };
        s.header.set(SensorSample::FLAG_SAFE_STATE, true);
        s.link_pos_rad[..2].copy_from_slice(&[0.1 + 0.2, -1e-300]);
        s.link_pos_rad[2] = 9.0; // beyond n: not recorded
        s.f_motor_nm[1] = f64::MIN_POSITIVE;
        let json = serde_json::to_vec(&SensorMsg::of(&s)).unwrap();
        let back: serde_json::Value = serde_json::from_slice(&json).unwrap();
        assert_eq!(
            (back["seq"].as_u64(), back["applied_cmd_seq"].as_u64()),
            (Some(41), Some(40))
        );
        assert_eq!(
            (back["safe_state"].as_bool(), back["stopping"].as_bool()),
            (Some(true), Some(false))
        );
        assert_eq!(
            back["sim_time_s"].as_f64().unwrap().to_bits(),
            0.041f64.to_bits()
        );
        let bits = |v: &serde_json::Value| {
            v.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap().to_bits())
                .collect::<Vec<_>>()
        };
        let want = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back["link_pos_rad"]), want(&s.link_pos_rad[..2]));
        assert_eq!(bits(&back["f_motor_nm"]), want(&s.f_motor_nm[..2]));
        s.applied_cmd_seq = NO_COMMAND_SEQ;
        let v: serde_json::Value = serde_json::to_value(SensorMsg::of(&s)).unwrap();
        assert!(v["applied_cmd_seq"].is_null(), "{v}");
    }

    #[test]
    fn latencies_are_microseconds_from_the_stamps() {
        let c = TorqueCommand {
            header: SampleHeader::new(1, 3),
            t_sensor_publish_ns: 1_000,
            t_est_publish_ns: 20_000,
            t_receive_ns: 29_500,
            t_publish_ns: 31_000,
            compute_ns: 600,
            ..TorqueCommand::default()
        };
        let m = CommandMsg::of(&c);
        assert_eq!(
            (
                m.estimator_to_controller_us,
                m.compute_us,
                m.sensor_to_command_us
            ),
            (9.5, 0.6, 30.0)
        );
        assert_eq!(m.torque_nm.len(), 1);
    }

    #[test]
    fn schemas_name_every_field_of_the_messages() {
        let s: serde_json::Value = serde_json::from_slice(&schema_of::<EstimateMsg>()).unwrap();
        let props = s["properties"].as_object().unwrap();
        for f in [
            "seq",
            "f_hat_link_nm",
            "f_hat_motor_nm",
            "link_vel_hat_rad_s",
        ] {
            assert!(props.contains_key(f), "{f} missing in {s}");
        }
        assert_eq!(s["properties"]["f_hat_link_nm"]["type"], "array");
        assert_eq!(s["title"], "arm.StateEstimate");
    }
}
