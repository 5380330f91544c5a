//! `arm-controller`: LQR state feedback (eq. 45-50) plus NDO compensation u = u_c − f̂1 − f̂2
//! (eq. 19) as a process. Wakes on each state estimate and publishes the torque command
//! answering the same sensor sample.

use arm_controller::{ControllerOptions, ControllerTask};
use arm_ipc::{CommonArgs, OnDriverLoss};
use arm_stage::{stage_main, StageArgs, StageOptions};
use clap::Parser;

arm_ipc::counting_allocator!();

/// LQR + NDO compensation.
#[derive(Debug, Parser)]
#[command(name = "arm-controller", version)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    #[command(flatten)]
    names: StageArgs,
    #[command(flatten)]
    controller: ControllerOptions,
    /// Check the peers' liveness when no estimate arrived for this long [s].
    #[arg(long, default_value_t = 0.5)]
    peer_timeout_s: f64,
    /// When the driver is lost (its node dead or gone): stop, or wait for it to come back.
    #[arg(long, value_enum, default_value_t = OnDriverLoss::Stop)]
    on_driver_loss: OnDriverLoss,
}

fn main() -> std::process::ExitCode {
    let a = Args::parse();
    let options = StageOptions::new(a.peer_timeout_s, a.on_driver_loss).with_names(a.names.clone());
    stage_main(&a.common, options, || {
        ControllerTask::from_config(a.common.config.as_deref(), &a.controller)
    })
}
