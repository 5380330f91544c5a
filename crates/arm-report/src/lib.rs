//! # arm-report: from a run to the paper's results
//!
//! Turns one control run ([`arm_control::record::RunRecord`], from the in-process simulator
//! or the multi-process launcher) into the artefacts a reader compares with the paper:
//!
//! * [`csv`]: `run.csv`, one row per control cycle, shortest round-trip numbers so equal runs
//!   give byte-identical files, and a reader that restores the run bit-exactly;
//! * [`summary`]: `summary.json` (steady-state error, NDO RMS error, gains and NDO gain
//!   bounds, and for multi-process runs latency, deadline misses, lost samples, safe stop,
//!   the host's preflight jitter); a run that ended in the safe state or did not complete
//!   has `completed: false` and no control result;
//! * [`plots`]: PNG figures reproducing Fig. 4-15 of the paper (disturbances and their NDO
//!   estimates, link angles, speeds, torques, with vs without NDO), a safe stop marked;
//! * [`table`]: the results table, our numbers next to the paper's.
//!
//! ```no_run
//! use std::path::Path;
//! # fn demo(on: &arm_control::record::RunRecord, off: &arm_control::record::RunRecord,
//! #         design: &arm_report::summary::DesignInfo) -> Result<(), Box<dyn std::error::Error>> {
//! use arm_report::{csv::write_run_csv, plots::plot_runs, summary::*, table::results_table};
//! let out = Path::new("out/paper_two_link");
//! std::fs::create_dir_all(out.join("ndo"))?;
//! write_run_csv(&out.join("ndo/run.csv"), on)?;
//! let s_on = Summary::from_run(on, "paper_two_link", design);
//! let s_off = Summary::from_run(off, "paper_two_link", design);
//! write_summary(&out.join("ndo/summary.json"), &s_on)?;
//! plot_runs(&out.join("plots"), Some(on), Some(off))?;
//! println!("{}", results_table(&[s_on, s_off]));
//! # Ok(()) }
//! ```
#![warn(missing_docs)]

pub mod csv;
pub mod plots;
pub mod replay;
pub mod summary;
pub mod table;
