//! [`CommandGate`]: what the arm may do with a command answering the current sample. It
//! takes a command flagged [`TorqueCommand::FLAG_INVALID_INPUT`] (computed from invalid state)
//! for no command; it refuses a non-finite torque, and one beyond a joint's limit with `over_limit = "reject"`;
//! it clamps to the limits with `"clamp"`; in the safe state it applies only a command
//! flagged [`TorqueCommand::FLAG_REARM`], and only once the driver has left its safe state.

use arm_schema::config::OverLimit;
use shared_types::{TorqueCommand, MAX_LINKS};
use tracing::{info, warn};

use crate::safety::Safety;
use crate::Driver;

/// What became of a command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Admission {
    /// Not applied: the controller flagged it computed from invalid state. It counts as no
    /// command (it does not feed the watchdog), whatever its torque.
    Flagged,
    /// Not applied: a torque is not finite, or beyond its limit with `over_limit = "reject"`.
    Rejected {
        /// Every torque is finite.
        finite: bool,
        /// Some torque is beyond its limit.
        over_limit: bool,
    },
    /// Valid, but the arm is in its safe state and was not re-armed.
    Ignored,
    /// To be applied.
    Apply {
        /// The torque, clamped to the limits (n entries used).
        torque: [f64; MAX_LINKS],
        /// Some torque was beyond its limit and clamped.
        clamped: bool,
        /// The command re-armed the arm (it left its safe state).
        rearmed: bool,
    },
}

/// Validation, clamping and re-arm of torque commands.
#[derive(Debug, Clone)]
pub struct CommandGate {
    n: usize,
    limits: [f64; MAX_LINKS],
    over_limit: OverLimit,
}

impl CommandGate {
    /// A gate for `limits.len()` joints (at most `MAX_LINKS`) with these torque limits
    /// (finite, > 0).
    pub fn new(limits: &[f64], over_limit: OverLimit) -> Self {
        let n = limits.len().min(MAX_LINKS);
        let mut l = [0.0; MAX_LINKS];
        l[..n].copy_from_slice(&limits[..n]);
        Self {
            n,
            limits: l,
            over_limit,
        }
    }

    /// Judges command `c` (answering tick `k`); a re-arm asks the driver to leave its safe
    /// state and records it in `safety`.
    pub fn admit(
        &self,
        c: &TorqueCommand,
        k: u64,
        safety: &mut Safety,
        driver: &mut impl Driver,
    ) -> Admission {
        if c.header.has(TorqueCommand::FLAG_INVALID_INPUT) {
            return Admission::Flagged;
        }
        let (n, lim) = (self.n, &self.limits[..self.n]);
        let u = &c.torque_nm[..n];
        let finite = u.iter().all(|v| v.is_finite());
        let over_limit = u.iter().zip(lim).any(|(v, l)| v.abs() > *l);
        if !finite || (over_limit && self.over_limit == OverLimit::Reject) {
            return Admission::Rejected { finite, over_limit };
        }
        let mut rearmed = false;
        if safety.is_safe() && c.header.has(TorqueCommand::FLAG_REARM) {
            match driver.leave_safe_state() {
                Err(e) => warn!("the driver refused to leave its safe state: {e}"),
                Ok(()) => {
                    safety.leave();
                    rearmed = true;
                    info!(cycle = k, "re-armed by command {k}: leaving the safe state");
                }
            }
        }
        if safety.is_safe() {
            return Admission::Ignored;
        }
        let mut torque = [0.0; MAX_LINKS];
        for ((t, v), l) in torque.iter_mut().zip(u).zip(lim) {
            *t = v.clamp(-l, *l);
        }
        Admission::Apply {
            torque,
            clamped: over_limit,
            rearmed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::safety::Entry;
    use crate::{DriverError, SafeAction, SensorReading};
    use arm_schema::Fault;
    use shared_types::SampleHeader;

    /// Counts re-arm requests; refuses them while `refuse` is set.
    #[derive(Default)]
    struct Arm {
        refuse: bool,
        leaves: u32,
    }

    impl Driver for Arm {
        fn name(&self) -> &'static str {
            "gate-test"
        }
        fn n_links(&self) -> usize {
            2
        }
        fn read_sensors(&mut self, _: u64, _: &mut SensorReading) -> Result<(), DriverError> {
            Ok(())
        }
        fn write_torques(&mut self, _: u64, _: &[f64]) -> Result<(), DriverError> {
            Ok(())
        }
        fn enter_safe_state(&mut self, _: SafeAction) -> Result<(), DriverError> {
            Ok(())
        }
        fn leave_safe_state(&mut self) -> Result<(), DriverError> {
            self.leaves += 1;
            if self.refuse {
                Err(DriverError::message("brakes still engaged"))
            } else {
                Ok(())
            }
        }
    }

    fn cmd(u: [f64; 2], rearm: bool) -> TorqueCommand {
        let mut c = TorqueCommand {
            header: SampleHeader::new(2, 7),
            ..TorqueCommand::default()
        };
        c.torque_nm[..2].copy_from_slice(&u);
        c.header.set(TorqueCommand::FLAG_REARM, rearm);
        c
    }

    fn applied(a: Admission) -> Option<[f64; 2]> {
        match a {
            Admission::Apply { torque, .. } => Some([torque[0], torque[1]]),
            _ => None,
        }
    }

    #[test]
    fn rejects_non_finite_and_over_limit_torques_or_clamps_them() {
        let (mut s, mut d) = (Safety::new(SafeAction::ZeroTorque), Arm::default());
        let reject = CommandGate::new(&[10.0, 5.0], OverLimit::Reject);
        let clamp = CommandGate::new(&[10.0, 5.0], OverLimit::Clamp);
        let ok = cmd([-10.0, 5.0], false);
        assert_eq!(
            applied(reject.admit(&ok, 7, &mut s, &mut d)),
            Some([-10.0, 5.0])
        );
        let over = cmd([3.0, -6.0], false);
        assert_eq!(
            reject.admit(&over, 7, &mut s, &mut d),
            Admission::Rejected {
                finite: true,
                over_limit: true
            }
        );
        assert_eq!(
            clamp.admit(&over, 7, &mut s, &mut d),
            Admission::Apply {
                torque: {
                    let mut t = [0.0; MAX_LINKS];
                    t[0] = 3.0;
                    t[1] = -5.0;
                    t
                },
                clamped: true,
                rearmed: false
            }
        );
        for bad in [f64::NAN, f64::INFINITY] {
            let c = cmd([bad, 0.0], false);
            for g in [&reject, &clamp] {
                assert!(matches!(
                    g.admit(&c, 7, &mut s, &mut d),
                    Admission::Rejected { finite: false, .. }
                ));
            }
        }
    }

    #[test]
    fn a_command_flagged_invalid_is_never_applied_whatever_its_torque() {
        let g = CommandGate::new(&[10.0, 10.0], OverLimit::Clamp);
        let mut d = Arm::default();
        let mut s = Safety::new(SafeAction::ZeroTorque);
        let mut c = cmd([1.0, -1.0], false);
        c.header.set(TorqueCommand::FLAG_INVALID_INPUT, true);
        assert_eq!(g.admit(&c, 7, &mut s, &mut d), Admission::Flagged);
        // Not a re-arm either.
        s.enter(
            &mut d,
            Entry {
                fault: Fault::SensorInvalid,
                cycle: 3,
                last_good: None,
                trip: None,
                detail: "test".into(),
            },
        );
        c.header.set(TorqueCommand::FLAG_REARM, true);
        assert_eq!(g.admit(&c, 7, &mut s, &mut d), Admission::Flagged);
        assert!(s.is_safe());
        assert_eq!(d.leaves, 0);
    }

    #[test]
    fn in_the_safe_state_only_an_accepted_re_arm_applies() {
        let g = CommandGate::new(&[10.0, 10.0], OverLimit::Reject);
        let mut d = Arm::default();
        let mut s = Safety::new(SafeAction::ZeroTorque);
        s.enter(
            &mut d,
            Entry {
                fault: Fault::PositionLimit,
                cycle: 3,
                last_good: None,
                trip: None,
                detail: "test".into(),
            },
        );
        assert_eq!(
            g.admit(&cmd([1.0, 1.0], false), 7, &mut s, &mut d),
            Admission::Ignored
        );
        assert_eq!(d.leaves, 0);
        d.refuse = true;
        assert_eq!(
            g.admit(&cmd([1.0, 1.0], true), 7, &mut s, &mut d),
            Admission::Ignored
        );
        assert!(s.is_safe());
        d.refuse = false;
        let a = g.admit(&cmd([1.0, 1.0], true), 7, &mut s, &mut d);
        assert!(matches!(a, Admission::Apply { rearmed: true, .. }), "{a:?}");
        assert!(!s.is_safe());
        assert_eq!(d.leaves, 2);
        // A re-arm flag outside the safe state is just a command.
        let a = g.admit(&cmd([1.0, 1.0], true), 8, &mut s, &mut d);
        assert!(
            matches!(a, Admission::Apply { rearmed: false, .. }),
            "{a:?}"
        );
    }
}
