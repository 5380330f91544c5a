//! `arm-ipc`: the IPC basics every process of the arm loop needs (driver, stages, tools),
//! done once. No stage framework and no parameter code: a hardware driver built on the
//! driver SDK compiles only this.
//!
//! - [`CommonArgs`]: the shared CLI (`--config --domain --cpu --wait --spin-us --log-dir
//!   --mode`), to `#[command(flatten)]` into each binary's args;
//! - [`init_tracing`]: `tracing` to stderr with the process name, iceoryx2's logger at WARN;
//! - [`create_node`]: the domain's iceoryx2 node, after removing what crashed runs left
//!   behind ([`StaleCleanup`]); [`dead_peers`] / [`list_peers`] to watch peers;
//! - [`SampleTx`] / [`SampleRx`]: typed endpoints on the contract's services, with the
//!   [`WaitStrategy`] (`busy`, `yield`, `event`, `spin-block`) implemented by [`Waiter`];
//! - [`stop_requested`] / [`sleep_or_stop`]: SIGINT/SIGTERM, latched for everyone;
//! - [`LatencyRecorder`], [`CsvLog`] (and [`csv_row`], the cells of its rows),
//!   [`monotonic_ns`], [`pin_to_cpu`], [`TickTimer`], [`SpinTracker`], [`LoopMeter`];
//! - [`preflight::measure`]: the host's wake-up jitter before a real-time run;
//! - [`launch`]: the launcher's default placement and wait (read by the benchmarks too).
//!
//! A minimal service loop (an "echo" that answers every sensor sample with a command):
//!
//! ```no_run
//! use std::time::Duration;
//! use arm_ipc::{create_node, init_tracing, RecvError, SampleRx, SampleTx, WaitConfig};
//! use shared_types::{SensorSample, TorqueCommand};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! init_tracing();
//! let (node, _stale) = create_node("arm", "echo")?;
//! let mut rx = SampleRx::<SensorSample>::open(&node, WaitConfig::default())?;
//! let mut tx = SampleTx::<TorqueCommand>::open(&node)?;
//! loop {
//!     match rx.recv(Duration::from_secs(1)) {
//!         Ok(Some(s)) => tx.send_with(|c| {
//!             c.header = s.header;
//!             c.t_sensor_publish_ns = s.t_publish_ns;
//!             c.t_publish_ns = arm_ipc::monotonic_ns();
//!         })?,
//!         Ok(None) => {} // timeout: no driver yet
//!         Err(RecvError::Stop) => break,
//!         Err(e) => return Err(e.into()),
//!     }
//! }
//! # Ok(())
//! # }
//! ```

pub mod affinity;
pub mod args;
pub mod clock;
pub mod csv_log;
pub mod csv_row;
pub mod endpoint;
pub mod host;
pub mod latency;
pub mod launch;
pub mod logging;
pub mod meter;
pub mod node;
pub mod parent;
pub mod preflight;
pub mod stop;
pub mod tick_spin;
pub mod tick_timer;

pub use affinity::{
    pin_helper_thread, pin_to_cpu, raise_ordinary_priority, set_realtime_priority, PinError,
};
pub use args::{
    parse_domain, parse_kind_at_cycle, CommonArgs, RunMode, WaitConfig, WaitStrategy,
    MAX_DOMAIN_LEN,
};
pub use clock::{instant_at_monotonic, monotonic_at_instant, monotonic_ns};
pub use csv_log::{CsvLog, CsvLogError, CsvLogStats, CsvRecord};
pub use endpoint::{
    doorbell_name, onlooker_event_subscribers, onlooker_subscriber, onlooker_subscriber_at,
    EndpointOpenError, RecvError, SampleRx, SampleTx, SendError, Waiter, WakeMark, DOORBELL_SUFFIX,
};
pub use host::CpuTimes;
pub use latency::{LatencyRecorder, LatencySummary};
pub use launch::Placement;
pub use logging::{init_tracing, init_tracing_with, process_name};
pub use meter::{LoopCost, LoopMeter};
pub use node::{check_domain_files, Untrusted};
pub use node::{
    create_node, dead_peers, domain_config, driver_liveness, list_peers, remove_domain_leftovers,
    remove_stale_nodes, restrict_to_owner, sleep_or_stop, DriverLiveness, NodeSetupError,
    OnDriverLoss, Peer, PeerState, StaleCleanup,
};
pub use preflight::{HostJitter, PreflightError};
pub use stop::{request_stop, stop_requested};
pub use tick_spin::SpinTracker;
pub use tick_timer::{TickTimer, MAX_TICK_SPIN_SHARE};
