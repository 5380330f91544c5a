//! `arm-check-driver`: the driver conformance check (`arm-check-driver`, `scripts/check-driver.sh`).
//!
//! It runs a driver process (the simulated arm `arm-driver-sim`, the UDP bridge `arm-driver-udp`
//! with the robot emulator, or any executable) once per [session](session), each in a fresh
//! iceoryx2 domain, and plays estimator + controller itself with the control core
//! (observer + NDO + LQR, [`arm_control::stack`]): it answers every sensor sample like
//! `arm-controller` does, or falls silent, injects NaN/inf/over-limit torques, re-arms,
//! signals the driver, or sends another contract version, as the session's [`Plan`] says.
//! Everything seen and sent is [recorded](record), and each contract [clause](clauses) is
//! judged from those records; the [report](report) is a PASS/FAIL table plus JSON.
//!
//! Modules: [`suite`] (the clause list and the sessions that provoke them), [`plan`] (what
//! the checker answers), [`session`] (one session: endpoints, the answering loop),
//! [`process`] (the driver and emulator processes), [`record`] (what a session leaves),
//! [`clauses`] (the judges), [`report`].
//!
//! ```no_run
//! use arm_check_driver::suite::{evaluate, sessions, SuiteOptions, CLAUSES};
//! use arm_check_driver::session::{run_session, DriverKind, Env};
//! use arm_control::{config::Scenario, design::Design};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let scenario = Scenario::paper_two_link();
//! let design = Design::new(&scenario)?;
//! let opts = SuiteOptions { expect_rate_hz: scenario.timing.rate_hz, rate_window_s: 2.0 };
//! let env = Env {
//!     driver: DriverKind::Sim,
//!     bin_dir: "target/release".into(),
//!     driver_args: vec![],
//!     robot_args: vec![],
//!     work_dir: std::env::temp_dir().join("check"),
//!     tag: format!("chk{}", std::process::id()),
//!     wait: arm_ipc::WaitConfig::default(),
//!     connect_timeout: std::time::Duration::from_secs(15),
//!     exit_timeout: std::time::Duration::from_secs(5),
//! };
//! let all: Vec<_> = CLAUSES.iter().collect();
//! let records: Vec<_> = sessions(&scenario, &all, &opts)
//!     .into_iter()
//!     .map(|spec| run_session(&env, &design, spec))
//!     .collect();
//! for r in evaluate(&all, &records, &opts) {
//!     println!("{} {}", r.name, if r.pass { "PASS" } else { "FAIL" });
//! }
//! # Ok(())
//! # }
//! ```
//!
//! [`Plan`]: plan::Plan

pub mod clauses;
pub mod plan;
pub mod process;
pub mod record;
pub mod report;
pub mod session;
pub mod suite;
