//! Unit scaling between a CiA 402 drive's integers and the model's SI units.
//!
//! The model's motor angle θ is the motor shaft's angle reflected to the link side (divided
//! by the gear ratio), and its motor torque u is the torque on the link side of the gear
//! (the motor shaft's torque times the gear ratio). The drive counts the motor encoder in
//! counts per motor revolution (0x6064, 0x606C per second), the load-side encoder in counts
//! per link revolution (e.g. 0x60E4:01), and torques in per mille of the motor's rated torque
//! (0x6071, 0x6077; 0x6076 in mN m).

use std::f64::consts::TAU;

/// One joint's conversions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scaling {
    /// Motor encoder counts per motor revolution.
    pub motor_counts_per_rev: u32,
    /// Link encoder counts per link revolution.
    pub link_counts_per_rev: u32,
    /// Motor revolutions per link revolution.
    pub gear_ratio: f64,
    /// Motor rated torque \[N m, motor side\].
    pub rated_torque_nm: f64,
    /// Motor encoder count at θ = 0.
    pub motor_zero_counts: i32,
    /// Link encoder count at q = 0.
    pub link_zero_counts: i32,
}

impl Scaling {
    /// Motor counts → θ \[rad, link side\]. Counts wrap at 2^32 like the drive's register;
    /// the difference to the zero is taken in wrapping arithmetic.
    pub fn motor_rad(&self, counts: i32) -> f64 {
        let rel = counts.wrapping_sub(self.motor_zero_counts);
        f64::from(rel) / f64::from(self.motor_counts_per_rev) * TAU / self.gear_ratio
    }

    /// Motor counts per second → θ̇ \[rad/s, link side\].
    pub fn motor_rad_s(&self, counts_per_s: i32) -> f64 {
        f64::from(counts_per_s) / f64::from(self.motor_counts_per_rev) * TAU / self.gear_ratio
    }

    /// Link counts → q \[rad\].
    pub fn link_rad(&self, counts: i32) -> f64 {
        let rel = counts.wrapping_sub(self.link_zero_counts);
        f64::from(rel) / f64::from(self.link_counts_per_rev) * TAU
    }

    /// θ \[rad, link side\] → the motor encoder's count (rounded, wrapping like the register).
    pub fn motor_counts(&self, theta_rad: f64) -> i32 {
        let c = (theta_rad * self.gear_ratio / TAU * f64::from(self.motor_counts_per_rev)).round();
        wrap(c).wrapping_add(self.motor_zero_counts)
    }

    /// θ̇ \[rad/s\] → motor counts per second (rounded, saturating).
    pub fn motor_counts_s(&self, rad_s: f64) -> i32 {
        (rad_s * self.gear_ratio / TAU * f64::from(self.motor_counts_per_rev)).round() as i32
    }

    /// q \[rad\] → the link encoder's count.
    pub fn link_counts(&self, q_rad: f64) -> i32 {
        let c = (q_rad / TAU * f64::from(self.link_counts_per_rev)).round();
        wrap(c).wrapping_add(self.link_zero_counts)
    }

    /// One per-mille step of torque, on the link side \[N m\]: the resolution of 0x6071.
    pub fn torque_step_nm(&self) -> f64 {
        self.rated_torque_nm * self.gear_ratio.abs() * 1e-3
    }

    /// u \[N m, link side\] → the per-mille target torque (rounded to the nearest step,
    /// saturating at the register's range). `u` must be finite (the SDK validated it).
    pub fn torque_permille(&self, u_nm: f64) -> i16 {
        let pm = (u_nm / self.gear_ratio / self.rated_torque_nm * 1e3).round();
        pm.clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
    }

    /// A per-mille torque → u \[N m, link side\].
    pub fn torque_nm(&self, permille: i16) -> f64 {
        f64::from(permille) * 1e-3 * self.rated_torque_nm * self.gear_ratio
    }
}

/// A rounded count to the register's 32 bits, wrapping (an encoder register rolls over).
fn wrap(c: f64) -> i32 {
    let m = c.rem_euclid(4_294_967_296.0);
    (m as u64 as u32) as i32
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn joint() -> Scaling {
        Scaling {
            motor_counts_per_rev: 1 << 20,
            link_counts_per_rev: 1 << 19,
            gear_ratio: 3.0,
            rated_torque_nm: 5.0,
            motor_zero_counts: 12345,
            link_zero_counts: -777,
        }
    }

    #[test]
    fn closed_form_values() {
        let s = joint();
        // A quarter link revolution: 2^17 link counts, 3/4 motor revolution.
        assert_eq!(s.link_counts(TAU / 4.0), (1 << 17) - 777);
        assert_eq!(s.motor_counts(TAU / 4.0), 3 * (1 << 18) + 12345);
        assert!((s.motor_rad(3 * (1 << 18) + 12345) - TAU / 4.0).abs() < 1e-15);
        // 1 N m on the link is 1/3 N m on the motor, 66.7 ‰ of 5 N m: 67 ‰.
        assert_eq!(s.torque_permille(1.0), 67);
        assert!((s.torque_nm(67) - 1.005).abs() < 1e-12);
        assert!((s.torque_step_nm() - 0.015).abs() < 1e-15);
        assert_eq!(s.torque_permille(1e9), i16::MAX);
        assert_eq!(s.torque_permille(-1e9), i16::MIN);
        let neg = Scaling {
            gear_ratio: -3.0,
            ..s
        };
        assert_eq!(neg.torque_permille(1.0), -67);
    }

    #[test]
    fn counts_wrap_like_the_register() {
        let s = Scaling {
            motor_zero_counts: i32::MAX - 10,
            ..joint()
        };
        let theta = 1.0;
        let c = s.motor_counts(theta);
        assert!(c < 0, "wrapped past i32::MAX");
        assert!((s.motor_rad(c) - theta).abs() < 1e-5);
    }

    proptest! {
        /// Counts round-trip within half a count, torques within half a per-mille step.
        #[test]
        fn round_trips_are_within_half_a_step(q in -20.0f64..20.0, u in -400.0f64..400.0) {
            let s = joint();
            let link_step = TAU / f64::from(s.link_counts_per_rev);
            let motor_step = TAU / f64::from(s.motor_counts_per_rev) / s.gear_ratio;
            prop_assert!((s.link_rad(s.link_counts(q)) - q).abs() <= link_step / 2.0 + 1e-12);
            prop_assert!((s.motor_rad(s.motor_counts(q)) - q).abs() <= motor_step / 2.0 + 1e-12);
            prop_assert!((s.torque_nm(s.torque_permille(u)) - u).abs() <= s.torque_step_nm() / 2.0 + 1e-12);
        }
    }
}
