//! `arm-estimator`: state observer (eq. 49-51) and NDO (eq. 17-22) as a process. Wakes on each
//! sensor sample, estimates velocities and disturbances from the measured positions and the
//! torque the plant actually applied, and publishes a state estimate answering that sample.

use arm_estimator::{parse_injections, EstimatorTask};
use arm_ipc::{CommonArgs, OnDriverLoss};
use arm_stage::{stage_main, StageArgs, StageOptions};
use clap::Parser;

arm_ipc::counting_allocator!();

/// State observer + nonlinear disturbance observer.
#[derive(Debug, Parser)]
#[command(name = "arm-estimator", version)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    #[command(flatten)]
    names: StageArgs,
    /// Check the driver's liveness when no sensor sample arrived for this long [s].
    #[arg(long, default_value_t = 0.5)]
    driver_timeout_s: f64,
    /// When the driver is lost (its node dead or gone): stop, or wait for it to come back.
    #[arg(long, value_enum, default_value_t = OnDriverLoss::Stop)]
    on_driver_loss: OnDriverLoss,
    /// Test hook: the sensor samples of these cycles reach the maths with link 1's position
    /// NaN, `nan@CYCLE`, comma-separated, to exercise the flagged estimates and commands.
    #[arg(long, hide = true, value_delimiter = ',')]
    inject_invalid_for_test: Vec<String>,
}

fn main() -> std::process::ExitCode {
    let a = Args::parse();
    let options =
        StageOptions::new(a.driver_timeout_s, a.on_driver_loss).with_names(a.names.clone());
    stage_main(&a.common, options, || -> anyhow::Result<EstimatorTask> {
        let injections = parse_injections(&a.inject_invalid_for_test)?;
        EstimatorTask::from_config(a.common.config.as_deref())?
            .with_injections(injections)
            .with_motion_events(&a.common.domain)
    })
}
