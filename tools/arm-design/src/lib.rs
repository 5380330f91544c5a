//! # arm-design: choosing the NDO gain c for a scenario
//!
//! The library behind the `arm-design` binary (`scripts/design.sh`): it runs the maths of
//! [`arm_control::tuning`] for one scenario and one gain and turns the results into
//!
//! * [`report::DesignReport`]: one serialisable value (`design.json`) with the admissible
//!   window of c (both lower bounds, the loop's upper end), the NDO error-dynamics eigenvalues
//!   over the workspace, the estimation bandwidth and frequency response of every channel, the
//!   measurement noise each gain lets through, the LQR / observer / loop poles and a proposed
//!   c for a target bandwidth, with [`report::render`] for the text on stdout;
//! * [`plot::plot_response`]: `ndo_response.png`, |f̂/f| and its phase per channel over ω,
//!   bandwidths marked.
//!
//! ```no_run
//! use arm_control::config::Scenario;
//! use arm_design::report::{analyse, render, Options};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let r = analyse(&Scenario::paper_two_link(), &Options::default())?;
//! println!("{}", render(&r));
//! assert!(r.verdict.admissible);
//! # Ok(()) }
//! ```
#![warn(missing_docs)]

pub mod plot;
pub mod report;
