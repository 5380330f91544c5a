//! `shared-types`: the wire contract between the processes of the arm control stack, and
//! nothing else.
//!
//! - [`samples`]: the `#[repr(C)]` payloads (`SensorSample`, `StateEstimate`,
//!   `TorqueCommand`) with their flags and pinned layout;
//! - [`services`]: the service names, their QoS and the `open_*` helpers, so no process spells
//!   a name or sets a QoS by hand, plus [`check_header`];
//! - [`params`]: the live-parameter services `arm/params` (request-response) and
//!   `arm/params/changes`;
//! - [`motion`]: the goal events `arm/motion`;
//! - [`record`]: the recorder's progress `arm/record/progress`, which a lockstep driver waits
//!   for;
//! - [`remote`] (feature `remote`): the contract beyond one machine, zenoh key expressions
//!   and the JSON of remote parameter requests (`arm-bridge`, `arm-param --connect`).
//!
//! ```
//! use shared_types::{check_header, SensorSample, SampleHeader, MAX_LINKS};
//!
//! let mut s = SensorSample::default();
//! s.header = SampleHeader::new(2, 0);
//! s.header.set(SensorSample::FLAG_HAS_TRUE_STATE, true);
//! s.link_pos_rad[0] = 0.1;
//! assert!(check_header(&s.header, 2).is_ok());
//! assert!(check_header(&s.header, 3).is_err());
//! assert_eq!(s.link_pos_rad.len(), MAX_LINKS);
//! ```
//!
//! Opening a service (any process, any start order):
//!
//! ```no_run
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! use iceoryx2::prelude::*;
//! let node = NodeBuilder::new().create::<ipc::Service>()?;
//! let sensor = shared_types::sensor_service(&node)?;
//! let publisher = sensor.publisher_builder().create()?;
//! # Ok(())
//! # }
//! ```
#![warn(missing_docs)]

/// Largest number of links n the stack supports: the fixed-size arrays of the wire samples
/// and the loop's stack buffers are sized by it, and scenarios with more links are refused.
/// Defined here only; every crate imports it as `shared_types::MAX_LINKS`.
pub const MAX_LINKS: usize = 16;

#[cfg(feature = "ipc")]
pub mod motion;
#[cfg(feature = "ipc")]
pub mod params;
#[cfg(feature = "ipc")]
pub mod record;
#[cfg(feature = "remote")]
pub mod remote;
#[cfg(feature = "ipc")]
pub mod samples;
#[cfg(feature = "ipc")]
pub mod services;

#[cfg(feature = "ipc")]
pub use samples::{
    SampleHeader, SensorSample, StateEstimate, TorqueCommand, CONTRACT_VERSION, NO_COMMAND_SEQ,
};
#[cfg(feature = "ipc")]
pub use services::{
    check_header, command_service, command_wake_service, estimate_service, estimate_wake_service,
    open_sample_service, open_sample_service_at, open_wake_service, open_wake_service_at,
    sensor_service, sensor_wake_service, Contract, ContractError, Ipc, SampleQos, SampleService,
    ServiceOpenError, WakeQos, WakeService, COMMAND_SERVICE, COMMAND_WAKE_SERVICE,
    ESTIMATE_SERVICE, ESTIMATE_WAKE_SERVICE, EVENT_BUFFER_SIZE, ONLOOKER_PORT,
    RECORDER_BUFFER_SIZE, SAMPLE_QOS, SENSOR_SERVICE, SENSOR_WAKE_SERVICE, STAGE_BUFFER_SIZE,
    WAKE_QOS,
};
