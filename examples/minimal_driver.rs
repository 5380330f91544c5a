//! A minimal driver: an arm that holds still (its encoders read zero) and accepts every
//! torque. Replace the bodies of `read_sensors`, `write_torques` and `enter_safe_state` with
//! your hardware's calls; the SDK does the timing, watchdog, limits, safe state, logs and
//! summary. Run it in the stack with `scripts/run.sh --driver target/debug/examples/minimal-driver`
//! and check it with `scripts/check-driver.sh --driver target/debug/examples/minimal-driver`.

use arm_driver::{driver_main, Driver, DriverArgs, DriverError, SafeAction, SensorReading};
use clap::Parser;

#[derive(Parser)]
#[command(name = "minimal-driver")]
struct Args {
    #[command(flatten)]
    driver: DriverArgs,
}

impl AsRef<DriverArgs> for Args {
    fn as_ref(&self) -> &DriverArgs {
        &self.driver
    }
}

struct MyArm {
    n: usize,
    /// The last torque written, per joint (what an amplifier would hold).
    torque_nm: Vec<f64>,
}

impl Driver for MyArm {
    fn name(&self) -> &'static str {
        "my-arm"
    }

    fn n_links(&self) -> usize {
        self.n
    }

    fn read_sensors(&mut self, _k: u64, out: &mut SensorReading) -> Result<(), DriverError> {
        // Your encoders here: link-side and motor-side positions [rad].
        out.link_pos_rad[..self.n].fill(0.0);
        out.motor_pos_rad[..self.n].fill(0.0);
        Ok(())
    }

    fn write_torques(&mut self, _k: u64, torque_nm: &[f64]) -> Result<(), DriverError> {
        // Your amplifiers here; the SDK has validated and limited the torques.
        self.torque_nm.copy_from_slice(torque_nm);
        Ok(())
    }

    fn enter_safe_state(&mut self, _action: SafeAction) -> Result<(), DriverError> {
        // Brakes, or a drive's quick stop; the SDK also writes the safe torque every tick.
        self.torque_nm.fill(0.0);
        Ok(())
    }
}

fn main() {
    driver_main::<Args, _>(|_args, config| {
        Ok(MyArm {
            n: config.n(),
            torque_nm: vec![0.0; config.n()],
        })
    });
}
