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
    /// `arm-driver-ethercat` on the bus of `arm-ecat-emu`, which the checker starts per
    /// session in the network namespace of the emulated bus.
    Ethercat(EcatNet),
    /// Any executable speaking the driver contract.
    Path(PathBuf),
}

/// The emulated EtherCAT bus a checker run uses (`scripts/ecat-net.sh up` made it).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EcatNet {
    /// The driver's interface.
    pub master: String,
    /// The emulator's interface, inside `netns`.
    pub emu: String,
    /// The network namespace of the emulator's end.
    pub netns: String,
}

impl EcatNet {
    /// The network `scripts/ecat-net.sh up --name NAME` makes.
    pub fn named(name: &str) -> Self {
        Self {
            master: format!("ecm-{name}"),
            emu: format!("ece-{name}"),
            netns: format!("arm-ecat-{name}"),
        }
    }
}

impl DriverKind {
    /// `sim`, `udp`, `ethercat` (on the network `ecat_net` names), or anything else as a
    /// path.
    pub fn parse(s: &str, ecat_net: &str) -> Self {
        match s {
            "sim" => Self::Sim,
            "udp" => Self::Udp,
            "ethercat" => Self::Ethercat(EcatNet::named(ecat_net)),
            p => Self::Path(PathBuf::from(p)),
        }
    }

    /// The executable to start, looked up in `bin_dir` for `sim` and `udp`.
    pub fn executable(&self, bin_dir: &Path) -> PathBuf {
        match self {
            Self::Sim => bin_dir.join("arm-driver-sim"),
            Self::Udp => bin_dir.join("arm-driver-udp"),
            Self::Ethercat(_) => bin_dir.join("arm-driver-ethercat"),
            Self::Path(p) => p.clone(),
        }
    }
}

/// Binary name of the robot emulator the UDP driver talks to.
pub const ROBOT_EMU: &str = "arm-robot-emu";
/// Binary name of the emulated EtherCAT drives.
pub const ECAT_EMU: &str = "arm-ecat-emu";

/// What every session of one checker run shares.
#[derive(Debug, Clone)]
pub struct Env {
    /// Driver under test.
    pub driver: DriverKind,
    /// Where `arm-driver-sim`, `arm-driver-udp` and `arm-robot-emu` are.
    pub bin_dir: PathBuf,
    /// Extra arguments for the driver (`--driver-arg`).
    pub driver_args: Vec<String>,
    /// Extra arguments for the emulator of `DriverKind::Udp` or `DriverKind::Ethercat`
    /// (`--robot-arg`).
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
