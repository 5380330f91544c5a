//! `arm-driver-sim`: the simulated actual arm (the control core's plant with the configured
//! disturbances) as a driver of the driver SDK. Everything but the physics — timing, the
//! watchdog, limits, safe state, logging — is `arm-driver`'s, exactly as for a hardware
//! driver, so the simulator exercises the same path a real arm does.

use anyhow::{Context, Result};
use arm_control::config::Scenario;
use arm_control::stack::Plant;
use arm_driver::{
    driver_main, ArmTime, Driver, DriverArgs, DriverConfig, DriverError, SafeAction, SensorReading,
};
use clap::Parser;

arm_ipc::counting_allocator!();

/// Simulated flexible-joint arm (the actual parameters of the scenario).
#[derive(Debug, Parser)]
#[command(name = "arm-driver-sim", version)]
struct Args {
    #[command(flatten)]
    driver: DriverArgs,
    /// Test hook: corrupt the reading of one cycle, `KIND@CYCLE` with KIND `nan` (link 1's
    /// position), `inf` (motor 1's velocity) or `jump` (link 1's position 1 rad further),
    /// comma-separated, to exercise the SDK's sensor check.
    #[arg(long, hide = true, value_delimiter = ',')]
    inject_sensor_for_test: Vec<String>,
}

/// A test hook's corruption of one reading (`--inject-sensor-for-test`).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Corruption {
    /// Link 1's position reads NaN.
    Nan,
    /// Motor 1's velocity reads +inf.
    Inf,
    /// Link 1's position reads 1 rad further than it is.
    Jump,
}

/// Parses `--inject-sensor-for-test` entries `KIND@CYCLE`.
fn parse_corruptions(items: &[String]) -> Result<Vec<(u64, Corruption)>> {
    let kinds = [
        ("nan", Corruption::Nan),
        ("inf", Corruption::Inf),
        ("jump", Corruption::Jump),
    ];
    arm_ipc::parse_kind_at_cycle(items, &kinds).map_err(anyhow::Error::msg)
}

impl AsRef<DriverArgs> for Args {
    fn as_ref(&self) -> &DriverArgs {
        &self.driver
    }
}

/// The simulator: sensors are the plant's encoders (measured positions, exact speeds and the
/// true disturbance as truth); the torque written for a tick is integrated over its period
/// through the actuator, between the ticks.
struct SimArm {
    plant: Plant,
    n: usize,
    /// The torque written for the current tick.
    torque: [f64; arm_control::MAX_LINKS],
    /// Whether the current tick's period is still to be integrated.
    pending: bool,
    /// Test hook: readings to corrupt, by cycle.
    corruptions: Vec<(u64, Corruption)>,
}

impl SimArm {
    /// The scenario's actual arm at x(0), nothing written yet.
    fn new(scenario: &Scenario) -> Self {
        Self {
            plant: Plant::new(scenario),
            n: scenario.n(),
            torque: [0.0; arm_control::MAX_LINKS],
            pending: false,
            corruptions: Vec::new(),
        }
    }

    /// Integrates the period of the torque written last, once.
    fn advance(&mut self) {
        if std::mem::take(&mut self.pending) {
            self.plant.step(&self.torque[..self.n]);
        }
    }
}

impl Driver for SimArm {
    fn name(&self) -> &'static str {
        "sim"
    }

    fn n_links(&self) -> usize {
        self.n
    }

    fn arm_time(&self) -> ArmTime {
        // The arm integrates one period per tick: while the host stops this process, it
        // stands still, and no command is stale for that.
        ArmTime::DriverTicks
    }

    fn read_sensors(&mut self, k: u64, out: &mut SensorReading) -> Result<(), DriverError> {
        // The SDK integrates between ticks; this only catches a caller that did not.
        self.advance();
        let n = self.n;
        let x = self.plant.state();
        // Positions as the encoders give them (quantised, noisy); speeds stay exact.
        let mut y = [0.0; 2 * arm_control::MAX_LINKS];
        self.plant.measure(&mut y);
        out.link_pos_rad[..n].copy_from_slice(&y[..n]);
        out.motor_pos_rad[..n].copy_from_slice(&y[n..2 * n]);
        out.link_vel_rad_s[..n].copy_from_slice(&x[2 * n..3 * n]);
        out.motor_vel_rad_s[..n].copy_from_slice(&x[3 * n..4 * n]);
        out.arm_time_s = self.plant.time();
        out.has_truth = true;
        let mut f = [0.0; 2 * arm_driver::MAX_LINKS];
        self.plant.disturbance(&mut f);
        out.f_link_nm[..n].copy_from_slice(&f[..n]);
        out.f_motor_nm[..n].copy_from_slice(&f[n..2 * n]);
        if let Some(&(_, c)) = self.corruptions.iter().find(|(at, _)| *at == k) {
            tracing::warn!(seq = k, kind = ?c, "test hook: corrupting the sensor reading");
            match c {
                Corruption::Nan => out.link_pos_rad[0] = f64::NAN,
                Corruption::Inf => out.motor_vel_rad_s[0] = f64::INFINITY,
                Corruption::Jump => out.link_pos_rad[0] += 1.0,
            }
        }
        Ok(())
    }

    fn write_torques(&mut self, _k: u64, torque_nm: &[f64]) -> Result<(), DriverError> {
        // Integrated in `between_ticks`, where the loop has time to spare.
        self.torque[..self.n].copy_from_slice(&torque_nm[..self.n]);
        self.pending = true;
        Ok(())
    }

    fn between_ticks(&mut self, _k: u64) -> Result<(), DriverError> {
        self.advance();
        Ok(())
    }

    fn accepted_torque(&self, commanded: &[f64], out: &mut [f64]) {
        self.plant.accepted_torque(commanded, out);
    }

    fn enter_safe_state(&mut self, _action: SafeAction) -> Result<(), DriverError> {
        // Nothing to engage: the SDK writes the safe torque into the next integration step.
        Ok(())
    }
}

fn main() {
    driver_main::<Args, _>(|args: &Args, config: &DriverConfig| -> Result<SimArm> {
        // The SDK read the driver's sections; the simulator needs the whole scenario (the
        // actual arm and the disturbances), validated as every other process does.
        let scenario =
            Scenario::load(args.driver.common.config.as_deref()).context("loading the scenario")?;
        debug_assert_eq!(scenario.n(), config.n());
        let mut arm = SimArm::new(&scenario);
        arm.corruptions = parse_corruptions(&args.inject_sensor_for_test)?;
        Ok(arm)
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sim() -> SimArm {
        SimArm::new(&Scenario::paper_two_link())
    }

    /// Readings of ticks 0..50 with `u_k = (k, −k) / 10`, calling `between_ticks` `settles`
    /// times per tick.
    fn readings(settles: usize) -> Vec<SensorReading> {
        let mut arm = sim();
        let mut out = Vec::new();
        for k in 0..50u64 {
            let mut r = SensorReading::default();
            arm.read_sensors(k, &mut r).unwrap();
            out.push(r);
            let u = k as f64 / 10.0;
            arm.write_torques(k, &[u, -u]).unwrap();
            for _ in 0..settles {
                arm.between_ticks(k).unwrap();
            }
        }
        out
    }

    #[test]
    fn each_period_is_integrated_once_whether_or_not_the_sdk_settles_between_ticks() {
        let (settled, unsettled, twice) = (readings(1), readings(0), readings(2));
        assert_eq!(settled, unsettled);
        assert_eq!(settled, twice);
        // And the arm moved: the readings are not all the start.
        assert_ne!(settled[0].link_pos_rad, settled[49].link_pos_rad);
    }

    #[test]
    fn the_test_hook_corrupts_the_reading_of_its_cycle_only() {
        let items = ["nan@1".to_owned(), "jump@2".to_owned(), "inf@3".to_owned()];
        let mut arm = sim();
        arm.corruptions = parse_corruptions(&items).unwrap();
        let mut plain = sim();
        for k in 0..5u64 {
            let (mut a, mut b) = (SensorReading::default(), SensorReading::default());
            arm.read_sensors(k, &mut a).unwrap();
            plain.read_sensors(k, &mut b).unwrap();
            match k {
                1 => assert!(a.link_pos_rad[0].is_nan()),
                2 => assert_eq!(a.link_pos_rad[0], b.link_pos_rad[0] + 1.0),
                3 => assert_eq!(a.motor_vel_rad_s[0], f64::INFINITY),
                _ => assert_eq!(a, b),
            }
            for d in [&mut arm, &mut plain] {
                d.write_torques(k, &[1.0, 1.0]).unwrap();
                d.between_ticks(k).unwrap();
            }
        }
        assert!(parse_corruptions(&["nan".into()]).is_err());
        assert!(parse_corruptions(&["zero@1".into()]).is_err());
        assert!(parse_corruptions(&["nan@x".into()]).is_err());
    }
}
