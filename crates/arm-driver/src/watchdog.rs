//! [`Watchdog`]: the stale-command rule. It counts the arm's periods since the last applied
//! command (Franka FCI's rule: isolated late commands are tolerated, a run of
//! `safety.command_timeout_periods` of them is not) and says when the count trips.
//!
//! What a period is depends on the arm ([`ArmTime`]): a physical arm moves on the wall clock,
//! so wall-clock periods count; an arm simulated in the driver's process moves one period per
//! tick, so ticks count, and the wall time beyond them is host stall (reported, not counted).
//! Only an applied command feeds the watchdog: a controller that is always a period late
//! proves it is alive, but the arm would hold an old torque for ever.

use crate::ArmTime;

/// A trip of the watchdog.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Trip {
    /// Periods in a row without a fresh valid command (counting the current one).
    pub stale_ticks: u64,
    /// Of the wall time since the last good command, what the arm did not live through
    /// ([`ArmTime::DriverTicks`]; 0 for a wall-clock arm) [ns].
    pub host_stall_ns: u64,
}

/// The stale-command watchdog.
#[derive(Debug, Clone)]
pub struct Watchdog {
    timeout_periods: u64,
    arm_time: ArmTime,
    period_ns: u64,
    /// (tick, arrival ns) of the last applied command.
    last_good: Option<(u64, u64)>,
}

impl Watchdog {
    /// Trips after `timeout_periods` (>= 1) of the arm's periods of `period_ns`.
    pub fn new(timeout_periods: u64, arm_time: ArmTime, period_ns: u64) -> Self {
        Self {
            timeout_periods,
            arm_time,
            period_ns: period_ns.max(1),
            last_good: None,
        }
    }

    /// Command `k`, arrived at `t_rx_ns`, was applied.
    pub fn fed(&mut self, k: u64, t_rx_ns: u64) {
        self.last_good = Some((k, t_rx_ns));
    }

    /// (tick, arrival ns) of the last applied command.
    pub fn last_good(&self) -> Option<(u64, u64)> {
        self.last_good
    }

    /// [`check`](Self::check) counting ticks only, with no host stall: for lockstep, where
    /// the arm's time is the ticks whatever the arm and the wall clock means nothing.
    pub fn check_ticks(&self, k: u64) -> Option<Trip> {
        let a = self.last_good.map_or(0, |(a, _)| a);
        let stale = k + 1 - a;
        (stale >= self.timeout_periods).then_some(Trip {
            stale_ticks: stale,
            host_stall_ns: 0,
        })
    }

    /// At tick `k`, which applies no fresh command: whether the arm has now gone
    /// `timeout_periods` periods without one. `t_pub_ns` is tick k's sample time (the count
    /// starts there when no command was ever applied), `now_ns` the time of the check.
    pub fn check(&self, k: u64, t_pub_ns: u64, now_ns: u64) -> Option<Trip> {
        let (a, t_a) = self.last_good.unwrap_or((0, t_pub_ns));
        let ticks = k + 1 - a;
        let wall_ns = now_ns.saturating_sub(t_a);
        let p = self.period_ns;
        let stale = match self.arm_time {
            ArmTime::DriverTicks => ticks,
            ArmTime::WallClock => ticks.max((wall_ns + p / 2) / p),
        };
        if stale < self.timeout_periods {
            return None;
        }
        let host_stall_ns = match self.arm_time {
            ArmTime::DriverTicks => wall_ns.saturating_sub(ticks * p),
            ArmTime::WallClock => 0,
        };
        Some(Trip {
            stale_ticks: stale,
            host_stall_ns,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 1_000_000;

    #[test]
    fn a_simulated_arm_counts_ticks_and_reports_the_rest_as_host_stall() {
        let mut w = Watchdog::new(20, ArmTime::DriverTicks, P);
        w.fed(100, 5 * P);
        // Ticks 101..=119 without a command: 19 periods, no trip, however long they took.
        assert_eq!(w.check(118, 0, 500 * P), None);
        // Tick 119 completes the count; the wall time beyond 20 periods is host stall.
        assert_eq!(
            w.check(119, 0, 5 * P + 50 * P),
            Some(Trip {
                stale_ticks: 20,
                host_stall_ns: 30 * P
            })
        );
        // A fresh command resets the count.
        w.fed(119, 55 * P);
        assert_eq!(w.check(120, 0, 56 * P), None);
    }

    #[test]
    fn a_physical_arm_counts_wall_clock_periods() {
        let mut w = Watchdog::new(20, ArmTime::WallClock, P);
        w.fed(100, 0);
        // Two ticks later, but the host stopped the driver for 30 ms: 30 periods.
        assert_eq!(
            w.check(102, 0, 30 * P),
            Some(Trip {
                stale_ticks: 30,
                host_stall_ns: 0
            })
        );
        // Rounded to the nearest period: 19.4 periods do not trip, 19.5 do.
        assert_eq!(w.check(102, 0, 19 * P + 400_000), None);
        assert_eq!(
            w.check(102, 0, 19 * P + 500_000).map(|t| t.stale_ticks),
            Some(20)
        );
    }

    #[test]
    fn in_lockstep_only_ticks_count() {
        let mut w = Watchdog::new(20, ArmTime::WallClock, P);
        w.fed(100, 0);
        assert_eq!(w.check_ticks(118), None);
        assert_eq!(
            w.check_ticks(119),
            Some(Trip {
                stale_ticks: 20,
                host_stall_ns: 0
            })
        );
        assert_eq!(Watchdog::new(3, ArmTime::WallClock, P).check_ticks(1), None);
    }

    #[test]
    fn without_any_applied_command_the_count_starts_at_tick_0() {
        let w = Watchdog::new(3, ArmTime::DriverTicks, P);
        assert_eq!(w.check(1, 7 * P, 8 * P), None);
        assert_eq!(w.check(2, 7 * P, 8 * P).map(|t| t.stale_ticks), Some(3));
    }
}
