//! [`Watchdog`]: the stale-command rule. It counts the arm's periods without a fresh applied
//! command since the last applied one (Franka FCI's rule: isolated late commands are
//! tolerated, a run of `safety.command_timeout_periods` of them is not) and says when the
//! count trips: with the default 20, the 20th period in a row without a fresh applied
//! command is the first in the safe state, after 19 that held the last torque.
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
    /// Periods in a row without a fresh applied command (counting the current one, not the
    /// last good command's own).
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
    /// starts there when no command was ever applied), `now_ns` the time of the check (at or
    /// after tick k's deadline).
    ///
    /// The count is of the periods after the last applied command's own: ticks `a+1..=k`
    /// after command `a`, or `0..=k` when none was ever applied. On the wall clock the check
    /// at tick k's deadline is about `k + 1 - a` periods after command a arrived (it came
    /// in tick a's period), so the periods without one are that, rounded, less command a's
    /// own.
    pub fn check(&self, k: u64, t_pub_ns: u64, now_ns: u64) -> Option<Trip> {
        let p = self.period_ns;
        // (periods without a fresh command by the ticks, the wall time since the count's
        // reference, the periods of it before the count starts)
        let (ticks, wall_ns, before) = match self.last_good {
            Some((a, t_a)) => (k.saturating_sub(a), now_ns.saturating_sub(t_a), 1),
            None => (k + 1, now_ns.saturating_sub(t_pub_ns), 0),
        };
        let wall_periods = ((wall_ns + p / 2) / p).saturating_sub(before);
        let stale = match self.arm_time {
            ArmTime::DriverTicks => ticks,
            ArmTime::WallClock => ticks.max(wall_periods),
        };
        if stale < self.timeout_periods {
            return None;
        }
        let host_stall_ns = match self.arm_time {
            ArmTime::DriverTicks => wall_ns.saturating_sub((ticks + before) * p),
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

    /// The rule as `docs/safety.md` and the driver contract word it: after the last applied
    /// command, the 20th tick in a row without a fresh one is the first in the safe state;
    /// the 19 before it hold the last torque.
    #[test]
    fn the_20th_tick_in_a_row_without_a_fresh_command_trips_after_19_held() {
        let mut w = Watchdog::new(20, ArmTime::DriverTicks, P);
        for k in 0..500 {
            w.fed(k, k * P + P / 10);
        }
        let held = (500..)
            .take_while(|&k| w.check(k, k * P, (k + 1) * P).is_none())
            .count();
        assert_eq!(held, 19, "ticks 500..=518 hold command 499");
        let trip = w.check(519, 519 * P, 520 * P).unwrap();
        assert_eq!(
            trip.stale_ticks, 20,
            "ticks 500..=519 without a fresh command"
        );
    }

    #[test]
    fn a_simulated_arm_counts_ticks_and_reports_the_rest_as_host_stall() {
        let mut w = Watchdog::new(20, ArmTime::DriverTicks, P);
        w.fed(100, 5 * P);
        // Ticks 101..=119 without a command: 19 periods, no trip, however long they took.
        assert_eq!(w.check(119, 0, 500 * P), None);
        // Tick 120 completes the count. Its check comes 21 periods after command 100
        // arrived (in tick 100's period): the wall time beyond that is host stall.
        assert_eq!(
            w.check(120, 0, 5 * P + 51 * P),
            Some(Trip {
                stale_ticks: 20,
                host_stall_ns: 30 * P
            })
        );
        // A fresh command resets the count.
        w.fed(120, 56 * P);
        assert_eq!(w.check(121, 0, 57 * P), None);
    }

    #[test]
    fn a_physical_arm_counts_wall_clock_periods() {
        let mut w = Watchdog::new(20, ArmTime::WallClock, P);
        w.fed(100, 0);
        // Two ticks later, but the host stopped the driver for 30 ms: 30 periods since
        // command 100 arrived, 29 of them after its own.
        assert_eq!(
            w.check(102, 0, 30 * P),
            Some(Trip {
                stale_ticks: 29,
                host_stall_ns: 0
            })
        );
        // Rounded to the nearest period: 20.4 periods since it arrived do not trip, 20.5 do.
        assert_eq!(w.check(102, 0, 20 * P + 400_000), None);
        assert_eq!(
            w.check(102, 0, 20 * P + 500_000).map(|t| t.stale_ticks),
            Some(20)
        );
        // On schedule, the wall clock agrees with the ticks: tick 120's check at its
        // deadline, 21 periods less a command's latency after command 100 arrived.
        assert_eq!(w.check(119, 0, 20 * P - 50_000), None);
        assert_eq!(
            w.check(120, 0, 21 * P - 50_000).map(|t| t.stale_ticks),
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
