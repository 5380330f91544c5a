//! `arm-schema`: the data shapes that cross crate and process boundaries without being wire
//! samples. Math (`arm-control`), the wire contract (`shared-types`), the driver SDK, the
//! services, the report and the benchmarks all depend on this crate, and it depends on
//! nothing but serde and toml, so a hardware driver reads its config and a reader of a summary file
//! gets one typed definition instead of a `serde_json::Value`.
//!
//! - [`MAX_LINKS`]: the largest arm the stack supports (sample arrays are sized by it).
//! - [`config`]: the scenario sections a driver needs (safety limits and actions).
//! - [`ethercat`]: `[driver.ethercat]`, the EtherCAT driver's bus and unit scaling.
//! - [`summary`]: the per-process summary JSON files, their faults, stop reasons and roles.
//! - [`topology`]: the loop's processes as data (`config/topology.toml`).

pub mod config;
pub mod ethercat;
mod field;
pub mod summary;
pub mod topology;

pub use config::{OverLimit, SafeAction, SafetyConfig};
pub use summary::{
    DriverSummary, Fault, HostJitter, LatencySummary, LoopCost, ParamChangeRecord, RecorderWait,
    RefusedChangeRecord, Role, SafeStop, StageSummary, StopReason, TickGrid, UnappliedChangeRecord,
};
pub use topology::{Contract, RoleKind, RoleSpec, Topology, TopologyError};
