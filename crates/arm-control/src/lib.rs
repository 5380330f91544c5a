//! # arm-control: the science of the stack, with no IPC
//!
//! The paper's n-link planar flexible-joint manipulator (Spong model, eq. 1-5), its nonlinear
//! disturbance observer (NDO, eq. 17-22) with the Lyapunov gain bound (eq. 30-36), the LQR
//! state feedback of eq. (45)-(48), the optimal state observer of eq. (49)-(51) and an
//! in-process closed-loop simulator that every multi-process run is compared with.
//!
//! State order everywhere is eq. (41): `x = [q_L; q_a; dq_L; dq_a]` (4n entries), angles in
//! rad, speeds in rad/s, torques in N m on the joint side of the gear (the `u` of eq. 1,
//! `u = N tau`).
//!
//! Design-time code (Riccati equations, matrix exponentials, the gain bound) uses faer and may
//! allocate. Run-time code (`Plant::step`, `Estimator::step`, `Controller::step`) works on
//! fixed-capacity arrays sized for [`MAX_LINKS`] and never allocates.
//!
//! ```
//! use arm_control::{config::Scenario, sim::simulate};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let mut s = Scenario::paper_two_link();
//! s.timing.duration_s = 0.05;
//! let run = simulate(&s, true)?;
//! assert_eq!(run.records.len(), 50);
//! # Ok(()) }
//! ```
#![warn(missing_docs)]
#![allow(non_snake_case)]
#![forbid(unsafe_code)]
// Numerical kernels index several arrays with one index (M[i][j], rhs[i], x[n + i]); iterator
// chains would hide the maths the docs cite.
#![allow(clippy::needless_range_loop)]

pub mod bound;
pub mod config;
pub mod design;
pub mod disturbance;
pub mod error;
pub mod goal;
pub mod linalg;
pub mod live;
pub mod model;
pub mod motion;
pub mod ndo;
pub mod observer;
pub mod realism;
pub mod record;
pub mod sim;
pub mod stack;
pub mod tuning;

/// Largest state dimension, 4 * `shared_types::MAX_LINKS`.
pub const MAX_STATES: usize = 4 * shared_types::MAX_LINKS;
