//! `arm-driver`: the driver SDK. A driver is the process on the arm's side of the wire
//! contract (see `docs/driver-contract.md`): it publishes a [`SensorSample`] every tick and
//! applies the [`TorqueCommand`] answering it. Implement [`Driver`] for your arm (read the
//! sensors, write the torques, enter the safe state) and call [`driver_main`]; the SDK does
//! the rest once, for every driver:
//!
//! - the iceoryx2 services, stale shared-memory cleanup and the start-up handshake;
//! - the timing loop (`realtime` on the host clock or on the hardware's clock, `lockstep`);
//! - validation of every command (contract version, NaN/inf, per-joint torque limits with
//!   reject or clamp, a command flagged invalid input is no command), per-joint position
//!   limits;
//! - a check of every sensor reading: a non-finite position or velocity, or a position jump
//!   beyond `safety.speed_limit_rad_s`, is a sensor fault (`sensor_invalid`, the safe state);
//! - the stale-command watchdog and the safe state (zero torque or hold), re-arm on a
//!   command flagged [`TorqueCommand::FLAG_REARM`];
//! - the per-cycle CSV log (off the loop thread), latency histograms, CPU and allocation
//!   cost, and `driver_summary.json` ([`DriverSummary`]) with what happened (`safe_stop`);
//! - whichever way the loop ends (its last tick, a signal, a driver error, a panic): the safe
//!   state unless the run finished cleanly, the final `FLAG_STOPPING` sample and
//!   [`Driver::shutdown`].
//!
//! A driver reads only the [`DriverConfig`] sections of the scenario file (`[arm] n_links`,
//! `[timing]`, `[safety]`); it does not depend on the math crate.
//!
//! The simulated arm (`arm-driver-sim`) is one implementation; `arm-driver-udp` (a UDP bridge
//! to a robot controller) is another.
//!
//! ```no_run
//! use arm_driver::{driver_main, Driver, DriverArgs, DriverError, SafeAction, SensorReading};
//! use clap::Parser;
//!
//! #[derive(Parser)]
//! struct Args {
//!     #[command(flatten)]
//!     driver: DriverArgs,
//! }
//! impl AsRef<DriverArgs> for Args {
//!     fn as_ref(&self) -> &DriverArgs { &self.driver }
//! }
//!
//! struct MyArm { n: usize }
//! impl Driver for MyArm {
//!     fn name(&self) -> &'static str { "my-arm" }
//!     fn n_links(&self) -> usize { self.n }
//!     fn read_sensors(&mut self, _k: u64, out: &mut SensorReading) -> Result<(), DriverError> {
//!         out.link_pos_rad[..self.n].fill(0.0); // read your encoders here
//!         out.motor_pos_rad[..self.n].fill(0.0);
//!         Ok(())
//!     }
//!     fn write_torques(&mut self, _k: u64, torque_nm: &[f64]) -> Result<(), DriverError> {
//!         let _ = torque_nm; // send to your amplifiers here (already validated)
//!         Ok(())
//!     }
//!     fn enter_safe_state(&mut self, _action: SafeAction) -> Result<(), DriverError> {
//!         Ok(()) // e.g. engage brakes; the SDK also writes the safe torque every tick
//!     }
//! }
//!
//! fn main() {
//!     driver_main::<Args, _>(|_args, config| Ok(MyArm { n: config.n() }));
//! }
//! ```

mod clock;
mod config;
mod gate;
mod guard;
mod peers;
pub mod phase;
mod recorder;
mod row;
mod runner;
mod safety;
mod sensor;
mod summary;
mod tick;
mod watchdog;

pub use arm_schema::config::{OverLimit, SafeAction, SafetyConfig, PAPER_TWO_LINK_TOML};
pub use arm_schema::{DriverSummary, Fault, Role, SafeStop, StopReason};
pub use config::{DriverConfig, DriverConfigError};
pub use row::DriverRow;
pub use runner::{driver_main, run_driver, DriverArgs};
use shared_types::MAX_LINKS;
pub use shared_types::{SensorSample, TorqueCommand};

/// What the driver reads from the arm each tick. Slices beyond `n_links` are ignored.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorReading {
    /// Link (joint output) positions q \[rad\].
    pub link_pos_rad: [f64; MAX_LINKS],
    /// Motor positions θ, reflected to the link side \[rad\].
    pub motor_pos_rad: [f64; MAX_LINKS],
    /// Link velocities [rad/s] (0 if the hardware does not report them).
    pub link_vel_rad_s: [f64; MAX_LINKS],
    /// Motor velocities [rad/s] (0 if the hardware does not report them).
    pub motor_vel_rad_s: [f64; MAX_LINKS],
    /// The arm's own clock at the reading \[s\] (simulation time, or the hardware's stamp).
    pub arm_time_s: f64,
    /// The true state and disturbances are known (simulators only): the velocities are exact
    /// and `f_*_nm` hold the applied disturbance.
    pub has_truth: bool,
    /// Applied link disturbance \[N m\] (when `has_truth`).
    pub f_link_nm: [f64; MAX_LINKS],
    /// Applied motor disturbance \[N m\] (when `has_truth`).
    pub f_motor_nm: [f64; MAX_LINKS],
}

impl Default for SensorReading {
    fn default() -> Self {
        Self {
            link_pos_rad: [0.0; MAX_LINKS],
            motor_pos_rad: [0.0; MAX_LINKS],
            link_vel_rad_s: [0.0; MAX_LINKS],
            motor_vel_rad_s: [0.0; MAX_LINKS],
            arm_time_s: 0.0,
            has_truth: false,
            f_link_nm: [0.0; MAX_LINKS],
            f_motor_nm: [0.0; MAX_LINKS],
        }
    }
}

/// Who keeps the loop's time in `realtime` mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clock {
    /// The SDK ticks on the host's monotonic clock at the configured rate (simulators, and
    /// hardware that accepts commands at any time).
    Host,
    /// The hardware does: [`Driver::read_sensors`] blocks until the hardware's next cycle
    /// (e.g. a robot controller that streams its state at its own rate and expects an answer
    /// before its next cycle). The SDK does not sleep between ticks.
    Hardware,
}

/// How the arm's time passes: what the stale-command watchdog counts.
///
/// The watchdog's rule is Franka FCI's: isolated late commands are tolerated (the previous
/// torque is held, a deadline miss counted), and a run of `safety.command_timeout_periods`
/// periods without a fresh valid command puts the arm in its safe state. The periods are the
/// arm's: a stop is about how long the arm moved on an old command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ArmTime {
    /// A physical arm: it moves on the wall clock whether the driver runs or not, so the
    /// watchdog counts wall-clock periods. A driver the host paused for 30 ms has let the arm
    /// run 30 periods on an old command, and trips at once when it runs again.
    #[default]
    WallClock,
    /// An arm simulated in the driver's own process: it advances one period per tick the
    /// driver runs and stands still while the process is stopped, so the watchdog counts the
    /// driver's ticks. A host pause of the whole machine is then no stale command.
    DriverTicks,
}

/// A driver's failure. Any error ends the run: the SDK enters the safe state, logs the fault
/// in `safe_stop`, tells the peers the run is over and exits non-zero.
#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    /// The hardware did not deliver a reading in time.
    #[error("no sensor reading within {0:?}")]
    Timeout(std::time::Duration),
    /// Anything else (I/O, protocol, hardware fault): what the driver was doing, and the
    /// error underneath if there is one (kept as the [`source`](std::error::Error::source),
    /// so `{:#}` of the run's error shows the whole chain).
    #[error("{context}")]
    Fault {
        /// What failed, in words (e.g. "receiving a STATE (robot at 127.0.0.1:4000)").
        context: String,
        /// Why, if another error says so.
        #[source]
        source: Option<Box<dyn std::error::Error + Send + Sync>>,
    },
    /// A fault of the hardware the driver can name (e.g. `fieldbus_frame_lost`): the safe
    /// stop records it under that name instead of `driver_fault`.
    #[error("{context}")]
    Named {
        /// Which fault.
        fault: Fault,
        /// What happened, in words.
        context: String,
    },
}

impl DriverError {
    /// A fault caused by `source` while doing `context`.
    pub fn fault(
        context: impl Into<String>,
        source: impl Into<Box<dyn std::error::Error + Send + Sync>>,
    ) -> Self {
        DriverError::Fault {
            context: context.into(),
            source: Some(source.into()),
        }
    }

    /// A named hardware fault (see [`Fault`]'s `fieldbus_*`).
    pub fn named(fault: Fault, context: impl Into<String>) -> Self {
        DriverError::Named {
            fault,
            context: context.into(),
        }
    }

    /// The fault the safe stop records for this error: the named one, else `driver_fault`.
    pub fn fault_kind(&self) -> Fault {
        match self {
            DriverError::Named { fault, .. } => *fault,
            _ => Fault::DriverFault,
        }
    }

    /// A fault with no error underneath (the hardware said so).
    pub fn message(context: impl Into<String>) -> Self {
        DriverError::Fault {
            context: context.into(),
            source: None,
        }
    }
}

/// One arm. The SDK calls, each tick k: [`read_sensors`](Driver::read_sensors) once, then
/// [`write_torques`](Driver::write_torques) once with the torque to apply until the next
/// tick: the fresh command's (validated: finite, within limits), the held previous one when
/// the command is late, or the safe torque; then [`between_ticks`](Driver::between_ticks)
/// once, before tick k + 1's reading.
pub trait Driver {
    /// Short name for logs and the node name (`arm-driver-<name>`; the simulator is `sim`).
    fn name(&self) -> &'static str;

    /// Number of links.
    fn n_links(&self) -> usize;

    /// Who keeps time in `realtime` mode. Default: the host.
    fn clock(&self) -> Clock {
        Clock::Host
    }

    /// How the arm's time passes, for the stale-command watchdog. Default: the wall clock
    /// (a physical arm); a simulator in the driver's process says [`ArmTime::DriverTicks`].
    fn arm_time(&self) -> ArmTime {
        ArmTime::WallClock
    }

    /// Reads tick `k`'s sensors into `out`. With [`Clock::Hardware`] this blocks until the
    /// hardware's sample for the tick arrives (and should time out after a few periods).
    fn read_sensors(&mut self, k: u64, out: &mut SensorReading) -> Result<(), DriverError>;

    /// Applies `torque_nm` (one per joint, already validated) from now until the next call.
    fn write_torques(&mut self, k: u64, torque_nm: &[f64]) -> Result<(), DriverError>;

    /// Work for the rest of tick `k`, after its torque is written and before tick k + 1's
    /// [`read_sensors`](Driver::read_sensors): a simulated arm integrates its model over
    /// the period here. In `realtime` on the host clock the SDK calls it at the start of
    /// the short spin before tick k + 1, where the work takes the place of spinning and
    /// costs no CPU of its own, when the tick's remaining work has fit there with room to
    /// spare (otherwise, and in lockstep, right after the torque is written). Default:
    /// nothing. A physical arm should not need it.
    fn between_ticks(&mut self, k: u64) -> Result<(), DriverError> {
        let _ = k;
        Ok(())
    }

    /// The torque the arm actually takes of `commanded` (the one just written), into `out`:
    /// e.g. clamped to the drive's own peak torque. The next sensor sample reports it as
    /// `applied_torque_nm`, so that an estimator does not read the drive's saturation as a
    /// disturbance (an NDO would otherwise wind up against the limit). Default: all of it.
    fn accepted_torque(&self, commanded: &[f64], out: &mut [f64]) {
        out.copy_from_slice(commanded);
    }

    /// Called every few milliseconds while the SDK waits for the estimator and controller to
    /// connect, before the first tick: hardware that must see traffic to stay up (a
    /// fieldbus's process-data watchdog, a drive's communication timeout) gets it here.
    /// An error ends the start-up. Default: nothing.
    fn idle(&mut self) -> Result<(), DriverError> {
        Ok(())
    }

    /// Called once when the SDK enters the safe state, as soon as it decides to (it does not
    /// wait for the tick); the SDK writes the safe torque from then on (zeros for
    /// `ZeroTorque`, the last applied torque for `HoldLast`). Also called, before
    /// [`shutdown`](Driver::shutdown), when the loop ends any other way than cleanly (a
    /// driver or receive error, a panic) and the arm is not in its safe state yet.
    fn enter_safe_state(&mut self, action: SafeAction) -> Result<(), DriverError>;

    /// Called once when a re-arm command takes the arm out of the safe state.
    fn leave_safe_state(&mut self) -> Result<(), DriverError> {
        Ok(())
    }

    /// The actuators' torque resolution per joint \[N m\] for `driver_summary.json`: what
    /// [`accepted_torque`](Driver::accepted_torque) rounds to. Default: none (exact).
    fn torque_step_nm(&self) -> Vec<f64> {
        Vec::new()
    }

    /// The most torque each joint's actuator applies \[N m\], for `driver_summary.json`.
    /// Default: none (no limit but `safety.torque_limit_nm`).
    fn torque_peak_nm(&self) -> Vec<f64> {
        Vec::new()
    }

    /// Driver-specific counters for `driver_summary.json` (e.g. rejected datagrams), read
    /// once at the end.
    fn counters(&self) -> Vec<(&'static str, u64)> {
        Vec::new()
    }

    /// Called once after the last tick, whichever way the loop ended (completed, a signal, a
    /// fault, a panic), after the final sample: release the hardware.
    fn shutdown(&mut self) -> Result<(), DriverError> {
        Ok(())
    }
}
