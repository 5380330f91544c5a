//! What every session of one checker run shares ([`Env`]) and the driver under test
//! ([`DriverKind`]): below both [`session`](crate::session) and
//! [`process`](crate::process), which each need them.

use std::path::{Path, PathBuf};
use std::time::Duration;

use arm_ipc::WaitConfig;

/// The driver under test.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DriverKind {
    /// `arm-driver-sim`, the simulated arm.
    Sim,
    /// `arm-driver-udp` bridging to `arm-robot-emu`, which the checker starts per session.
    Udp,
    /// Any executable speaking the driver contract.
    Path(PathBuf),
}

impl DriverKind {
    /// `sim`, `udp`, or anything else as a path.
    pub fn parse(s: &str) -> Self {
        match s {
            "sim" => Self::Sim,
            "udp" => Self::Udp,
            p => Self::Path(PathBuf::from(p)),
        }
    }

    /// The executable to start, looked up in `bin_dir` for `sim` and `udp`.
    pub fn executable(&self, bin_dir: &Path) -> PathBuf {
        match self {
            Self::Sim => bin_dir.join("arm-driver-sim"),
            Self::Udp => bin_dir.join("arm-driver-udp"),
            Self::Path(p) => p.clone(),
        }
    }
}

/// Binary name of the robot emulator the UDP driver talks to.
pub const ROBOT_EMU: &str = "arm-robot-emu";

/// What every session of one checker run shares.
#[derive(Debug, Clone)]
pub struct Env {
    /// Driver under test.
    pub driver: DriverKind,
    /// Where `arm-driver-sim`, `arm-driver-udp` and `arm-robot-emu` are.
    pub bin_dir: PathBuf,
    /// Extra arguments for the driver (`--driver-arg`).
    pub driver_args: Vec<String>,
    /// Extra arguments for the robot emulator of `DriverKind::Udp` (`--robot-arg`).
    pub robot_args: Vec<String>,
    /// Parent of the session directories.
    pub work_dir: PathBuf,
    /// Domain prefix of this run (`chk<pid>`); a session's domain is `<tag>-<session>`.
    pub tag: String,
    /// How the checker waits for sensor samples.
    pub wait: WaitConfig,
    /// How long the driver may take to publish its first sample.
    pub connect_timeout: Duration,
    /// How long the driver may take to exit after its last sample or a signal before the
    /// checker kills it.
    pub exit_timeout: Duration,
}
