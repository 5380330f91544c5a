//! The sample types exchanged between driver, estimator and controller.
//!
//! Every type here lives in iceoryx2 shared memory and is read by another process, possibly
//! one built from a different commit. So the rules are strict:
//!
//! - `#[repr(C)]`, only numbers and fixed arrays: the layout must not depend on the compiler.
//!   Flags are `u32` bit sets rather than enums, because an invalid enum discriminant written by
//!   a mismatched peer would be undefined behaviour on read.
//! - Padding is explicit (none left today) and the layout is pinned by `const` size/offset assertions,
//!   so a field change that moves bytes fails the build instead of corrupting a peer.
//! - The iceoryx2 type name carries the contract version (`arm::SensorSample@v6`). A peer that
//!   speaks another version fails when it opens the service (`IncompatibleTypes`), instead of
//!   silently reading garbage. Bump [`CONTRACT_VERSION`] *and* every `@vN` together.
//! - Units are in the field names (`_rad`, `_rad_s`, `_nm`, `_s`, `_ns`); the paper's symbols
//!   are in the docs. All arrays are sized [`MAX_LINKS`]; only the first
//!   [`SampleHeader::n_links`] entries are meaningful, the rest are zero.
//! - Time stamps `*_ns` are `CLOCK_MONOTONIC` nanoseconds, the same clock in every process on
//!   the machine (`arm_ipc::monotonic_ns()`); `sim_time_s` is the plant's time
//!   `t_k = k / rate`, which is what the maths uses.
//!
//! The `ZeroCopySend` derive emits an `unsafe impl`; that generated impl is the only unsafe code
//! in this crate. It does not trip the workspace's `forbid(unsafe_code)` (checked with
//! iceoryx2 0.10), so no lint override is needed.

use iceoryx2::prelude::ZeroCopySend;

use crate::MAX_LINKS;

/// Version of this wire contract. It is written into every [`SampleHeader`] and spelled into
/// every type name (`@v6`); both must change together.
pub const CONTRACT_VERSION: u32 = 6;

/// Sequence number meaning "no command": used in [`SensorSample::applied_cmd_seq`] while the
/// plant applies its safe-state torque rather than a controller's command.
pub const NO_COMMAND_SEQ: u64 = u64::MAX;

/// Common first field of every sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("arm::SampleHeader@v6")]
#[repr(C)]
pub struct SampleHeader {
    /// Wire contract version the writer was built with; must equal [`CONTRACT_VERSION`].
    pub contract_version: u32,
    /// Number of links `n` actually used in the arrays (`1..=MAX_LINKS`); entries `n..` are 0.
    pub n_links: u32,
    /// Sequence number. The plant counts ticks `k` from 0; estimator and controller copy the
    /// `seq` of the sensor sample they answer, so one tick has one `seq` across all services.
    pub seq: u64,
    /// Bit set of the sample type's `FLAG_*` constants; unknown bits must be ignored.
    pub flags: u32,
    /// Parameter epoch the sample was computed with: 0 for the configuration the process
    /// started with, then the number of each live parameter change (`arm/params`) in effect.
    /// The estimator stamps its estimates and the controller its commands; the controller
    /// switches to a change exactly at the first estimate carrying its epoch, so both stages
    /// change at the same cycle. Sensor samples carry 0.
    pub param_epoch: u32,
}

impl SampleHeader {
    /// A header of the current contract version with no flags set.
    pub const fn new(n_links: u32, seq: u64) -> Self {
        Self {
            contract_version: CONTRACT_VERSION,
            n_links,
            seq,
            flags: 0,
            param_epoch: 0,
        }
    }

    /// True if every bit of `flag` is set.
    pub const fn has(&self, flag: u32) -> bool {
        self.flags & flag == flag
    }

    /// Sets or clears the bits of `flag`.
    pub fn set(&mut self, flag: u32, on: bool) {
        if on {
            self.flags |= flag;
        } else {
            self.flags &= !flag;
        }
    }
}

impl Default for SampleHeader {
    /// Current contract version, zero links, `seq` 0, no flags.
    fn default() -> Self {
        Self::new(0, 0)
    }
}

/// Joint measurement published by the plant (simulator) or a hardware driver every tick `k`.
///
/// Published on `arm/sensor`. It reports the state at `t_k` and the torque that was applied
/// over `[t_{k-1}, t_k)`, so the estimator can run its prediction with the true input.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("arm::SensorSample@v6")]
#[repr(C)]
pub struct SensorSample {
    /// `seq` = tick `k`; flags are `SensorSample::FLAG_*`.
    pub header: SampleHeader,
    /// Plant time `t_k = k / rate` \[s\].
    pub sim_time_s: f64,
    /// `CLOCK_MONOTONIC` time at which this sample was published \[ns\].
    pub t_publish_ns: u64,
    /// Measured link angles `q_L` \[rad\], eq. (1).
    pub link_pos_rad: [f64; MAX_LINKS],
    /// Measured motor angles `q_a` \[rad\], on the joint side of the gear (eq. (1) units).
    pub motor_pos_rad: [f64; MAX_LINKS],
    /// Torque `u` \[N m\] applied over `[t_{k-1}, t_k)`, joint side, eq. (1) units.
    pub applied_torque_nm: [f64; MAX_LINKS],
    /// `seq` of the [`TorqueCommand`] that produced `applied_torque_nm`, or
    /// [`NO_COMMAND_SEQ`] (`u64::MAX`) when none did (start-up, safe state).
    pub applied_cmd_seq: u64,
    /// True link speeds `q_L'` \[rad/s\]. Only a simulator knows them (for logging and checks);
    /// hardware leaves 0 and clears [`SensorSample::FLAG_HAS_TRUE_STATE`].
    pub link_vel_rad_s: [f64; MAX_LINKS],
    /// True motor speeds `q_a'` \[rad/s\]; simulator only, like `link_vel_rad_s`.
    pub motor_vel_rad_s: [f64; MAX_LINKS],
    /// Disturbance torque applied on the link side \[N m\] over `[t_{k-1}, t_k)`; simulator
    /// only (0 on hardware), the ground truth for the NDO's `f_hat_link_nm`.
    pub f_link_nm: [f64; MAX_LINKS],
    /// Disturbance torque applied on the motor side \[N m\]; simulator only, ground truth for
    /// `f_hat_motor_nm`.
    pub f_motor_nm: [f64; MAX_LINKS],
}

impl SensorSample {
    /// The plant/driver is in its safe state: it ignores commands (stale or missing) and
    /// applies its safe torque until a command with [`TorqueCommand::FLAG_REARM`] arrives.
    pub const FLAG_SAFE_STATE: u32 = 1 << 0;
    /// `link_vel_rad_s`, `motor_vel_rad_s`, `f_link_nm` and `f_motor_nm` hold the true
    /// values (simulator). Cleared by hardware drivers, which leave those fields 0.
    pub const FLAG_HAS_TRUE_STATE: u32 = 1 << 1;
    /// This is the last sample: the plant is shutting down; peers should finish and exit.
    pub const FLAG_STOPPING: u32 = 1 << 2;
}

/// Full state and disturbance estimate, published by the estimator once per sensor sample.
///
/// Published on `arm/estimate`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("arm::StateEstimate@v6")]
#[repr(C)]
pub struct StateEstimate {
    /// `seq` = the [`SensorSample`] `seq` this answers; flags are `StateEstimate::FLAG_*`.
    pub header: SampleHeader,
    /// Plant time `t_k` \[s\] of the sensor sample answered.
    pub sim_time_s: f64,
    /// `t_publish_ns` of the sensor sample answered \[ns\], copied for hop latencies.
    pub t_sensor_publish_ns: u64,
    /// `CLOCK_MONOTONIC` time at which the estimator received the sensor sample \[ns\].
    pub t_receive_ns: u64,
    /// `CLOCK_MONOTONIC` time at which this estimate was published \[ns\].
    pub t_publish_ns: u64,
    /// Time the estimator spent computing this estimate \[ns\].
    pub compute_ns: u64,
    /// Link angles `q_L` \[rad\] used as measurement, part of `x_tilde` of eq. (50).
    pub link_pos_rad: [f64; MAX_LINKS],
    /// Motor angles `q_a` \[rad\] used as measurement, part of `x_tilde` of eq. (50).
    pub motor_pos_rad: [f64; MAX_LINKS],
    /// Estimated link speeds `q_L'^` \[rad/s\], observer eq. (49)-(51).
    pub link_vel_hat_rad_s: [f64; MAX_LINKS],
    /// Estimated motor speeds `q_a'^` \[rad/s\], observer eq. (49)-(51).
    pub motor_vel_hat_rad_s: [f64; MAX_LINKS],
    /// Observer's link angles `q_L^` \[rad\] (its own position states, not the measurement).
    pub link_pos_hat_rad: [f64; MAX_LINKS],
    /// Observer's motor angles `q_a^` \[rad\].
    pub motor_pos_hat_rad: [f64; MAX_LINKS],
    /// Estimated lumped link-side disturbance `f_hat_L` \[N m\], NDO eq. (17)-(22).
    pub f_hat_link_nm: [f64; MAX_LINKS],
    /// Estimated lumped motor-side disturbance `f_hat_a` \[N m\], NDO eq. (17)-(22).
    pub f_hat_motor_nm: [f64; MAX_LINKS],
}

impl StateEstimate {
    /// The sensor sample contained NaN/inf; the estimator held its last good state and this
    /// estimate repeats it.
    pub const FLAG_INVALID_INPUT: u32 = 1 << 0;
    /// The sensor sample said the driver is in its safe state (forwarded for the
    /// controller, which may then ask for a re-arm).
    pub const FLAG_DRIVER_SAFE: u32 = 1 << 1;
}

/// Motor torque command, published by the controller once per state estimate.
///
/// Published on `arm/command`. The plant applies it over `[t_k, t_{k+1})`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("arm::TorqueCommand@v6")]
#[repr(C)]
pub struct TorqueCommand {
    /// `seq` = the [`SensorSample`] `seq` this answers; flags are `TorqueCommand::FLAG_*`.
    pub header: SampleHeader,
    /// Plant time `t_k` \[s\] of the sensor sample answered.
    pub sim_time_s: f64,
    /// `t_publish_ns` of the sensor sample answered \[ns\].
    pub t_sensor_publish_ns: u64,
    /// `t_receive_ns` of the estimate answered (estimator received the sensor sample) \[ns\].
    pub t_est_receive_ns: u64,
    /// `t_publish_ns` of the estimate answered \[ns\].
    pub t_est_publish_ns: u64,
    /// `CLOCK_MONOTONIC` time at which the controller received the estimate \[ns\].
    pub t_receive_ns: u64,
    /// `CLOCK_MONOTONIC` time at which this command was published \[ns\].
    pub t_publish_ns: u64,
    /// Time the controller spent computing this command \[ns\].
    pub compute_ns: u64,
    /// Total torque `u` \[N m\] to apply, joint side, eq. (1) units: `u_c` plus the disturbance
    /// compensation when [`TorqueCommand::FLAG_COMPENSATION_ON`] is set.
    pub torque_nm: [f64; MAX_LINKS],
    /// The LQR part `u_c` \[N m\] of `torque_nm` (eq. (47)), for logging the compensation's share.
    pub u_c_nm: [f64; MAX_LINKS],
    /// The link reference `q_d` \[rad\] the command tracks at this cycle: the motion's
    /// reference, or the set point when the arm regulates. For the record; a driver ignores it.
    pub reference_rad: [f64; MAX_LINKS],
}

impl TorqueCommand {
    /// The NDO disturbance compensation is included in `torque_nm`.
    pub const FLAG_COMPENSATION_ON: u32 = 1 << 0;
    /// The estimate was invalid (NaN/inf or flagged); the controller held its last good
    /// command.
    pub const FLAG_INVALID_INPUT: u32 = 1 << 1;
    /// Asks a plant/driver in its safe state to resume applying commands from this one on.
    pub const FLAG_REARM: u32 = 1 << 2;
}

// Layout pins. A failing assertion means the wire layout changed: bump CONTRACT_VERSION and
// every `@vN`, then update the numbers here.
const _: () = {
    use core::mem::{align_of, offset_of, size_of};
    const A: usize = 8 * MAX_LINKS; // bytes of one [f64; MAX_LINKS]

    assert!(size_of::<SampleHeader>() == 24);
    assert!(align_of::<SampleHeader>() == 8);
    assert!(offset_of!(SampleHeader, contract_version) == 0);
    assert!(offset_of!(SampleHeader, n_links) == 4);
    assert!(offset_of!(SampleHeader, seq) == 8);
    assert!(offset_of!(SampleHeader, flags) == 16);
    assert!(offset_of!(SampleHeader, param_epoch) == 20);

    assert!(align_of::<SensorSample>() == 8);
    assert!(offset_of!(SensorSample, sim_time_s) == 24);
    assert!(offset_of!(SensorSample, t_publish_ns) == 32);
    assert!(offset_of!(SensorSample, link_pos_rad) == 40);
    assert!(offset_of!(SensorSample, motor_pos_rad) == 40 + A);
    assert!(offset_of!(SensorSample, applied_torque_nm) == 40 + 2 * A);
    assert!(offset_of!(SensorSample, applied_cmd_seq) == 40 + 3 * A);
    assert!(offset_of!(SensorSample, link_vel_rad_s) == 48 + 3 * A);
    assert!(offset_of!(SensorSample, motor_vel_rad_s) == 48 + 4 * A);
    assert!(offset_of!(SensorSample, f_link_nm) == 48 + 5 * A);
    assert!(offset_of!(SensorSample, f_motor_nm) == 48 + 6 * A);
    assert!(size_of::<SensorSample>() == 48 + 7 * A); // 944

    assert!(align_of::<StateEstimate>() == 8);
    assert!(offset_of!(StateEstimate, sim_time_s) == 24);
    assert!(offset_of!(StateEstimate, t_sensor_publish_ns) == 32);
    assert!(offset_of!(StateEstimate, t_receive_ns) == 40);
    assert!(offset_of!(StateEstimate, t_publish_ns) == 48);
    assert!(offset_of!(StateEstimate, compute_ns) == 56);
    assert!(offset_of!(StateEstimate, link_pos_rad) == 64);
    assert!(offset_of!(StateEstimate, motor_pos_rad) == 64 + A);
    assert!(offset_of!(StateEstimate, link_vel_hat_rad_s) == 64 + 2 * A);
    assert!(offset_of!(StateEstimate, motor_vel_hat_rad_s) == 64 + 3 * A);
    assert!(offset_of!(StateEstimate, link_pos_hat_rad) == 64 + 4 * A);
    assert!(offset_of!(StateEstimate, motor_pos_hat_rad) == 64 + 5 * A);
    assert!(offset_of!(StateEstimate, f_hat_link_nm) == 64 + 6 * A);
    assert!(offset_of!(StateEstimate, f_hat_motor_nm) == 64 + 7 * A);
    assert!(size_of::<StateEstimate>() == 64 + 8 * A); // 1088

    assert!(align_of::<TorqueCommand>() == 8);
    assert!(offset_of!(TorqueCommand, sim_time_s) == 24);
    assert!(offset_of!(TorqueCommand, t_sensor_publish_ns) == 32);
    assert!(offset_of!(TorqueCommand, t_est_receive_ns) == 40);
    assert!(offset_of!(TorqueCommand, t_est_publish_ns) == 48);
    assert!(offset_of!(TorqueCommand, t_receive_ns) == 56);
    assert!(offset_of!(TorqueCommand, t_publish_ns) == 64);
    assert!(offset_of!(TorqueCommand, compute_ns) == 72);
    assert!(offset_of!(TorqueCommand, torque_nm) == 80);
    assert!(offset_of!(TorqueCommand, u_c_nm) == 80 + A);
    assert!(offset_of!(TorqueCommand, reference_rad) == 80 + 2 * A);
    assert!(size_of::<TorqueCommand>() == 80 + 3 * A); // 464
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_samples_carry_the_current_contract_version_and_zero_data() {
        let s = SensorSample::default();
        assert_eq!(s.header.contract_version, CONTRACT_VERSION);
        assert_eq!(s.header.flags, 0);
        assert!(s.link_pos_rad.iter().all(|&v| v == 0.0));
        assert_eq!(
            StateEstimate::default().header.contract_version,
            CONTRACT_VERSION
        );
        assert_eq!(
            TorqueCommand::default().header.contract_version,
            CONTRACT_VERSION
        );
    }

    #[test]
    fn header_flag_helpers_set_and_clear_single_bits() {
        let mut h = SampleHeader::new(2, 7);
        h.set(SensorSample::FLAG_SAFE_STATE, true);
        h.set(SensorSample::FLAG_STOPPING, true);
        assert!(h.has(SensorSample::FLAG_SAFE_STATE));
        assert!(!h.has(SensorSample::FLAG_HAS_TRUE_STATE));
        h.set(SensorSample::FLAG_SAFE_STATE, false);
        assert_eq!(h.flags, SensorSample::FLAG_STOPPING);
    }
}
