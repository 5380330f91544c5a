//! [`SensorCheck`]: whether a reading can be the arm's. A reading is refused when a position
//! or velocity it carries is not finite (NaN, ±inf), or when a position moved further from the
//! previous reading than the joint's speed limit allows in the time between them, plus a
//! margin for quantisation and noise (`safety.speed_limit_rad_s`,
//! `safety.sensor_jump_margin_rad`). A refused reading is a sensor fault (`sensor_invalid`):
//! the loop's control would otherwise run on it, open loop at best.
//!
//! Checking allocates nothing; [`Invalid`] says what was wrong when it is displayed.

use std::fmt;
use std::time::{Duration, Instant};

use shared_types::MAX_LINKS;

use crate::{ArmTime, SensorReading};

/// Which quantity of a reading.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    LinkPos,
    MotorPos,
    LinkVel,
    MotorVel,
}

impl Channel {
    fn name(self) -> &'static str {
        match self {
            Channel::LinkPos => "link position",
            Channel::MotorPos => "motor position",
            Channel::LinkVel => "link velocity",
            Channel::MotorVel => "motor velocity",
        }
    }

    fn unit(self) -> &'static str {
        match self {
            Channel::LinkPos | Channel::MotorPos => "rad",
            Channel::LinkVel | Channel::MotorVel => "rad/s",
        }
    }
}

/// What is wrong with a reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Problem {
    /// The value is NaN or infinite.
    NonFinite,
    /// The position moved from `from` (the previous tick's reading) beyond `allowed`.
    Jump {
        from: f64,
        /// What the speed limit and the margin allow \[rad\].
        allowed: f64,
        /// The speed limit \[rad/s\].
        speed_limit: f64,
        /// The time between the readings that the limit was applied to.
        dt: Duration,
    },
}

/// A refused reading: tick `cycle`, joint `joint` (0-based) of `channel` read `value`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Invalid {
    pub cycle: u64,
    pub channel: Channel,
    pub joint: usize,
    pub value: f64,
    pub problem: Problem,
}

impl fmt::Display for Invalid {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (what, j, k) = (self.channel.name(), self.joint + 1, self.cycle);
        match self.problem {
            Problem::NonFinite => write!(
                f,
                "sensor reading of cycle {k}: {what} {j} is {} {}, not a finite value",
                self.value,
                self.channel.unit()
            ),
            Problem::Jump {
                from,
                allowed,
                speed_limit,
                dt,
            } => write!(
                f,
                "sensor reading of cycle {k}: {what} {j} jumped from {from:.6} to {:.6} rad \
                 ({:.6} rad) since cycle {}, beyond the {allowed:.6} rad that \
                 safety.speed_limit_rad_s = {speed_limit} allows in {:.3} ms plus \
                 safety.sensor_jump_margin_rad",
                self.value,
                (self.value - from).abs(),
                k.saturating_sub(1),
                dt.as_secs_f64() * 1e3
            ),
        }
    }
}

/// The previous tick's reading, if it was valid.
#[derive(Debug, Clone, Copy)]
struct Previous {
    cycle: u64,
    at: Instant,
    link: [f64; MAX_LINKS],
    motor: [f64; MAX_LINKS],
}

/// The plausibility check of the readings of one run.
#[derive(Debug, Clone)]
pub struct SensorCheck {
    n: usize,
    speed_limit: [f64; MAX_LINKS],
    margin: f64,
    period: Duration,
    arm_time: ArmTime,
    prev: Option<Previous>,
}

impl SensorCheck {
    /// For `speed_limit.len()` joints (validated: finite, > 0), a margin >= 0 \[rad\], ticks of
    /// `period`, on an arm whose time passes as `arm_time`.
    pub fn new(speed_limit: &[f64], margin: f64, period: Duration, arm_time: ArmTime) -> Self {
        let n = speed_limit.len().min(MAX_LINKS);
        let mut l = [f64::INFINITY; MAX_LINKS];
        l[..n].copy_from_slice(&speed_limit[..n]);
        Self {
            n,
            speed_limit: l,
            margin,
            period,
            arm_time,
            prev: None,
        }
    }

    /// Checks tick `k`'s reading `r`, read at `at`: `None` if it is plausible. A reading
    /// whose previous tick was refused (or is the first) is checked for finite values only.
    pub fn check(&mut self, k: u64, r: &SensorReading, at: Instant) -> Option<Invalid> {
        let n = self.n;
        let bad = |channel: Channel, v: &[f64; MAX_LINKS]| {
            v[..n]
                .iter()
                .position(|x| !x.is_finite())
                .map(|joint| Invalid {
                    cycle: k,
                    channel,
                    joint,
                    value: v[joint],
                    problem: Problem::NonFinite,
                })
        };
        let found = bad(Channel::LinkPos, &r.link_pos_rad)
            .or_else(|| bad(Channel::MotorPos, &r.motor_pos_rad))
            .or_else(|| bad(Channel::LinkVel, &r.link_vel_rad_s))
            .or_else(|| bad(Channel::MotorVel, &r.motor_vel_rad_s))
            .or_else(|| self.jump(k, r, at));
        self.prev = match found {
            Some(_) => None,
            None => Some(Previous {
                cycle: k,
                at,
                link: r.link_pos_rad,
                motor: r.motor_pos_rad,
            }),
        };
        found
    }

    /// A position that moved too far since the previous tick's (valid) reading.
    fn jump(&self, k: u64, r: &SensorReading, at: Instant) -> Option<Invalid> {
        let p = self.prev.as_ref().filter(|p| p.cycle + 1 == k)?;
        // A physical arm moves on the wall clock: a driver the host held up has let it move
        // for longer than a period. A simulated arm moves one period per tick.
        let dt = match self.arm_time {
            ArmTime::DriverTicks => self.period,
            ArmTime::WallClock => self.period.max(at.saturating_duration_since(p.at)),
        };
        let n = self.n;
        for (channel, now, before) in [
            (Channel::LinkPos, &r.link_pos_rad, &p.link),
            (Channel::MotorPos, &r.motor_pos_rad, &p.motor),
        ] {
            for j in 0..n {
                let allowed = self.speed_limit[j] * dt.as_secs_f64() + self.margin;
                if (now[j] - before[j]).abs() > allowed {
                    return Some(Invalid {
                        cycle: k,
                        channel,
                        joint: j,
                        value: now[j],
                        problem: Problem::Jump {
                            from: before[j],
                            allowed,
                            speed_limit: self.speed_limit[j],
                            dt,
                        },
                    });
                }
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: Duration = Duration::from_millis(1);

    fn reading(q: [f64; 2]) -> SensorReading {
        let mut r = SensorReading::default();
        r.link_pos_rad[..2].copy_from_slice(&q);
        r.motor_pos_rad[..2].copy_from_slice(&q);
        r
    }

    /// 10 rad/s at 1 kHz with a margin of 0.001 rad: 0.011 rad per tick.
    fn check(arm_time: ArmTime) -> SensorCheck {
        SensorCheck::new(&[10.0, 10.0], 0.001, P, arm_time)
    }

    #[test]
    fn non_finite_positions_and_velocities_are_refused_naming_the_joint() {
        let t = Instant::now();
        let mut c = check(ArmTime::DriverTicks);
        assert_eq!(c.check(0, &reading([0.0, 0.0]), t), None);
        let mut r = reading([0.0, 0.0]);
        r.link_pos_rad[1] = f64::NAN;
        let e = c.check(1, &r, t).unwrap();
        assert_eq!(
            (e.cycle, e.channel, e.joint, e.problem),
            (1, Channel::LinkPos, 1, Problem::NonFinite)
        );
        assert_eq!(
            e.to_string(),
            "sensor reading of cycle 1: link position 2 is NaN rad, not a finite value"
        );
        for (i, v) in [f64::INFINITY, f64::NEG_INFINITY, f64::NAN]
            .into_iter()
            .enumerate()
        {
            let mut r = reading([0.0, 0.0]);
            match i {
                0 => r.motor_pos_rad[0] = v,
                1 => r.link_vel_rad_s[1] = v,
                _ => r.motor_vel_rad_s[0] = v,
            }
            let e = c.check(2 + i as u64, &r, t).unwrap();
            assert_eq!(e.problem, Problem::NonFinite, "{e}");
            assert!(e.to_string().contains("not a finite value"), "{e}");
        }
        // Entries beyond n are not the arm's.
        let mut r = reading([0.0, 0.0]);
        r.link_pos_rad[2] = f64::NAN;
        assert_eq!(c.check(9, &r, t), None);
    }

    #[test]
    fn a_jump_beyond_the_speed_limit_in_one_period_is_refused() {
        let t = Instant::now();
        let mut c = check(ArmTime::DriverTicks);
        assert_eq!(c.check(0, &reading([0.0, 0.0]), t), None);
        // 0.0109 rad in a tick: at the limit, accepted.
        assert_eq!(c.check(1, &reading([0.0109, -0.0109]), t), None);
        let e = c.check(2, &reading([0.0109, 0.5]), t).unwrap();
        assert_eq!((e.cycle, e.channel, e.joint), (2, Channel::LinkPos, 1));
        let Problem::Jump { from, allowed, .. } = e.problem else {
            panic!("{e:?}")
        };
        assert_eq!(from, -0.0109);
        assert!((allowed - 0.011).abs() < 1e-12);
        let text = e.to_string();
        assert!(
            text.contains("link position 2 jumped from -0.010900 to 0.500000 rad")
                && text.contains("since cycle 1")
                && text.contains("safety.speed_limit_rad_s = 10"),
            "{text}"
        );
        // After a refused reading there is no pair to compare: the next is only checked for
        // finite values, and the one after it against it.
        assert_eq!(c.check(3, &reading([0.5, 0.5]), t), None);
        assert!(c.check(4, &reading([0.0, 0.5]), t).is_some());
        // Nor across a gap in the ticks.
        assert_eq!(c.check(5, &reading([1.0, 1.0]), t), None);
        assert_eq!(c.check(7, &reading([2.0, 2.0]), t), None);
        // A motor jump counts as well.
        let mut r = reading([2.0, 2.0]);
        r.motor_pos_rad[0] = 2.1;
        assert_eq!(
            c.check(8, &r, t).map(|e| e.channel),
            Some(Channel::MotorPos)
        );
    }

    #[test]
    fn a_wall_clock_arm_is_allowed_what_it_moved_while_the_driver_was_held_up() {
        let t = Instant::now();
        for (arm_time, ok) in [(ArmTime::WallClock, true), (ArmTime::DriverTicks, false)] {
            let mut c = check(arm_time);
            assert_eq!(c.check(0, &reading([0.0, 0.0]), t), None);
            // 30 ms later, 0.25 rad further: 10 rad/s.
            let late = t + Duration::from_millis(30);
            assert_eq!(c.check(1, &reading([0.25, 0.0]), late).is_none(), ok);
        }
    }
}
