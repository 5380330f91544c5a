//! `arm-stage`: the framework of a stage of the loop (estimator, controller, and any stage
//! between the driver's sample and its command), on top of `arm-ipc`.
//!
//! - [`Stage`] / [`stage_main`]: the whole process of a stage around its per-sample step:
//!   header check, sequence, send, log, peer watch, summary;
//! - [`params`]: a stage's live parameters (`arm/params`): the server the stage runs and the
//!   client `arm-param` and the tests use;
//! - [`records`]: the stages' per-cycle CSV rows ([`StageRow`]).
//!
//! A driver does not need any of this: the driver SDK (`arm-driver`) depends on `arm-ipc`
//! only.

pub mod params;
pub mod records;
pub mod stage;

pub use params::NoParams;
pub use records::StageRow;
pub use stage::{
    stage_main, Stage, StageArgs, StageError, StageOptions, StageOutcome, StageOutput, StageRunner,
};
