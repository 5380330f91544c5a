//! Domain and node setup: turns `--domain` into an iceoryx2 config, removes what crashed runs
//! left behind, creates the node, and lists peers.
//!
//! A process killed with SIGKILL leaves its shared memory, its node directory and its slots in
//! every service's dynamic config behind. Left alone, the next run fails to create ports
//! ("exceeds max publishers": the dead publisher still holds the only slot) or opens a
//! half-dead service. iceoryx2 detects dead nodes through their monitor token (a file lock the
//! OS releases when the process dies); [`create_node`] lists the domain's nodes *before*
//! creating its own, calls `DeadNodeView::try_remove_stale_resources()` on each dead one and
//! reports what it removed.
//!
//! Before any of that, [`check_domain_files`] refuses a domain whose files another local user
//! created or can change (`docs/shared-memory-access.md`).

use std::time::Duration;

use arm_schema::Role;
use iceoryx2::config::Config;
use iceoryx2::node::{NodeCleanupFailure, NodeCreationFailure, NodeListFailure, NodeView};
use iceoryx2::prelude::{
    CallbackProgression, FileName, Node, NodeBuilder, NodeName, NodeState, SemanticString,
};
use shared_types::Ipc;

use crate::args::parse_domain;
use crate::stop;

/// Separator between the domain and iceoryx2's own file names. Not allowed in domain names,
/// so one domain's prefix is never a prefix of another's ("a" vs "a-b" → `a.` vs `a-b.`).
const DOMAIN_SEPARATOR: char = '.';

/// Failure to set up a domain or node.
#[derive(Debug, thiserror::Error)]
pub enum NodeSetupError {
    /// The domain is not a valid name.
    #[error("invalid domain {domain:?}: {reason}")]
    InvalidDomain {
        /// The rejected domain.
        domain: String,
        /// Why.
        reason: String,
    },
    /// The node name is not a valid iceoryx2 node name.
    #[error("invalid node name {name:?}")]
    InvalidNodeName {
        /// The rejected name.
        name: String,
    },
    /// Listing the domain's nodes failed.
    #[error("cannot list the nodes of domain {domain:?}: {source:?}; check permissions of /tmp/iceoryx2 and /dev/shm")]
    List {
        /// The domain.
        domain: String,
        /// iceoryx2's error.
        source: NodeListFailure,
    },
    /// A file of the domain (or a directory iceoryx2 keeps it in) belongs to another user
    /// or may be changed by one: refused before anything of it is used.
    #[error("domain {domain:?}: {found}, while this process runs as {euid}. Another local user created or controls it before this run, which lets them stop the domain or disturb its wake-ups (an attack, unless you know who made it). Find out who; then remove it (`rm -r {}`) while no run of the domain is active, or use another --domain", found.path.display())]
    Squatted {
        /// The domain.
        domain: String,
        /// The first file found.
        found: Untrusted,
        /// This process's effective user.
        euid: String,
    },
    /// Creating the node failed.
    #[error("cannot create node {name:?} in domain {domain:?}: {source:?}; check permissions of /tmp/iceoryx2 and /dev/shm")]
    Create {
        /// The domain.
        domain: String,
        /// The node name.
        name: String,
        /// iceoryx2's error.
        source: NodeCreationFailure,
    },
}

/// A file or directory of the domain that this process does not trust (see
/// [`check_domain_files`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Untrusted {
    /// Its path.
    pub path: std::path::PathBuf,
    /// Its owner (`"uid 65534 (nobody)"`).
    pub owner: String,
    /// Its `st_mode` (type and permission bits).
    pub mode: u32,
    /// What is wrong with it.
    pub problem: &'static str,
}

impl std::fmt::Display for Untrusted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} is {} (owner {}, mode {:04o})",
            self.path.display(),
            self.problem,
            self.owner,
            self.mode & 0o7777
        )
    }
}

/// What [`create_node`] found and removed of crashed runs.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StaleCleanup {
    /// Dead nodes whose resources this process removed: `"name (pid N, executable)"`.
    pub removed: Vec<String>,
    /// Dead nodes that could not be removed (permissions, version mismatch); `"name: reason"`.
    pub failed: Vec<String>,
}

impl StaleCleanup {
    /// Number of dead nodes removed.
    pub fn count(&self) -> usize {
        self.removed.len()
    }
}

/// The iceoryx2 config of a domain: iceoryx2's built-in defaults with `global.prefix` set to
/// `"<domain>."`.
///
/// Built-in defaults rather than `Config::global_config()`, so that an iceoryx2 config file on
/// one machine cannot make its processes disagree with another's (and nothing warns about a
/// missing file). Every QoS the contract cares about is set explicitly in `shared_types`.
pub fn domain_config(domain: &str) -> Result<Config, NodeSetupError> {
    let invalid = |reason: String| NodeSetupError::InvalidDomain {
        domain: domain.to_owned(),
        reason,
    };
    parse_domain(domain).map_err(invalid)?;
    let prefix = format!("{domain}{DOMAIN_SEPARATOR}");
    let mut config = Config::default();
    config.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|e| invalid(format!("{e:?}")))?;
    Ok(config)
}

/// Removes the resources of every dead node of `config`'s domain, logging each at WARN.
pub fn remove_stale_nodes(config: &Config) -> Result<StaleCleanup, NodeListFailure> {
    let mut dead = Vec::new();
    Node::<Ipc>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    })?;

    let mut report = StaleCleanup::default();
    for view in dead {
        let who = describe(view.details());
        match view.try_remove_stale_resources() {
            Ok(()) => {
                tracing::warn!(node = %who, "removed stale shared memory of dead node {who}");
                report.removed.push(who);
            }
            // Someone else is on it or was faster: not ours to report.
            Err(
                NodeCleanupFailure::ResourcesAlreadyCleanedUp
                | NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode,
            ) => {}
            Err(e) => {
                tracing::warn!(node = %who, error = ?e, "cannot remove stale resources of dead node {who}");
                report.failed.push(format!("{who}: {e:?}"));
            }
        }
    }
    if !report.removed.is_empty() {
        tracing::warn!(
            count = report.removed.len(),
            "removed stale resources of {} dead node(s)",
            report.removed.len()
        );
    }
    Ok(report)
}

/// Creates the node `name` in `domain`, after removing the resources of the domain's dead
/// nodes (see the module docs). Returns the node and what was removed.
///
/// Also installs the SIGINT/SIGTERM handlers now, so that a Ctrl-C during start-up already
/// ends the process through [`stop_requested`](crate::stop_requested) rather than killing it
/// with its resources held.
pub fn create_node(domain: &str, name: &str) -> Result<(Node<Ipc>, StaleCleanup), NodeSetupError> {
    let config = domain_config(domain)?;
    stop::install();
    check_domain_files(domain)?;
    let stale = remove_stale_nodes(&config).map_err(|source| NodeSetupError::List {
        domain: domain.to_owned(),
        source,
    })?;
    let node_name = NodeName::new(name).map_err(|_| NodeSetupError::InvalidNodeName {
        name: name.to_owned(),
    })?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        .create::<Ipc>()
        .map_err(|source| NodeSetupError::Create {
            domain: domain.to_owned(),
            name: name.to_owned(),
            source,
        })?;
    tracing::info!(domain, node = name, "iceoryx2 node created");
    restrict_to_owner(domain);
    Ok((node, stale))
}

/// Where iceoryx2 0.10 keeps a domain's shared memory (`/dev/shm`) and its sockets,
/// service and node files (`/tmp/iceoryx2`, the default root path).
const RESOURCE_ROOTS: [&str; 2] = ["/dev/shm", "/tmp/iceoryx2"];

/// The directories iceoryx2 0.10 keeps a domain's files in, besides `/dev/shm`: its root
/// path and the service and node directories under it.
const ICEORYX2_DIRS: [&str; 3] = [
    "/tmp/iceoryx2",
    "/tmp/iceoryx2/services",
    "/tmp/iceoryx2/nodes",
];

/// Whether `meta` (from `lstat`) is a directory others cannot change under us: a real
/// directory (not a symbolic link) owned by root or us, writable by group or others only
/// with the sticky bit (then nobody may remove or rename another's entries, as in `/tmp`).
fn dir_problem(meta: &std::fs::Metadata, euid: u32) -> Option<&'static str> {
    use std::os::unix::fs::MetadataExt;
    if !meta.file_type().is_dir() {
        Some("not a directory")
    } else if meta.uid() != 0 && meta.uid() != euid {
        Some("a directory owned by another user")
    } else if meta.mode() & 0o022 != 0 && meta.mode() & 0o1000 == 0 {
        Some("a directory others may write to without the sticky bit")
    } else {
        None
    }
}

/// Checks, before a process of `domain` uses any of it, that every existing file of the
/// domain (`/dev/shm/<domain>.*` and `<domain>.*` under `/tmp/iceoryx2`) is owned by this
/// process's effective user and is no symbolic link, and that the directories holding them
/// cannot be changed by another user ([`dir_problem`]).
///
/// iceoryx2 0.10 opens an existing file of a domain as it finds it; some of its names are
/// fixed by the domain alone (the node counter `…global_mgmt`, whose squatting stops every
/// run of the domain from starting), and the doorbells' names are ours. Another local user
/// can create any of them first in the world-writable `/dev/shm`. This check finds such a
/// file before start; what it cannot close (a file created between this check and
/// iceoryx2's open) is in `docs/shared-memory-access.md`. Our doorbells check their own
/// files on the descriptor they map (`arm_doorbell`).
pub fn check_domain_files(domain: &str) -> Result<(), NodeSetupError> {
    let euid = nix::unistd::geteuid().as_raw();
    let prefix = format!("{domain}{DOMAIN_SEPARATOR}");
    let squatted = |found: Untrusted| NodeSetupError::Squatted {
        domain: domain.to_owned(),
        found,
        euid: arm_doorbell::describe_uid(euid),
    };
    let untrusted = |path: &std::path::Path, meta: &std::fs::Metadata, problem| {
        use std::os::unix::fs::MetadataExt;
        Untrusted {
            path: path.to_owned(),
            owner: arm_doorbell::describe_uid(meta.uid()),
            mode: meta.mode(),
            problem,
        }
    };
    for dir in std::iter::once("/dev/shm").chain(ICEORYX2_DIRS) {
        let path = std::path::Path::new(dir);
        if let Ok(meta) = std::fs::symlink_metadata(path) {
            if let Some(problem) = dir_problem(&meta, euid) {
                return Err(squatted(untrusted(path, &meta, problem)));
            }
        }
    }
    fn walk(
        dir: &std::path::Path,
        prefix: &str,
        euid: u32,
        out: &mut Option<(std::path::PathBuf, std::fs::Metadata, &'static str)>,
    ) {
        use std::os::unix::fs::MetadataExt;
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            if out.is_some() {
                return;
            }
            let path = e.path();
            let Ok(meta) = std::fs::symlink_metadata(&path) else {
                continue;
            };
            let ours = e.file_name().to_string_lossy().starts_with(prefix);
            if ours && meta.file_type().is_symlink() {
                *out = Some((path, meta, "a symbolic link"));
            } else if ours && meta.uid() != euid {
                *out = Some((path, meta, "owned by another user"));
            } else if meta.is_dir() {
                walk(&path, prefix, euid, out);
            }
        }
    }
    for root in RESOURCE_ROOTS {
        let mut found = None;
        walk(std::path::Path::new(root), &prefix, euid, &mut found);
        if let Some((path, meta, problem)) = found {
            return Err(squatted(untrusted(&path, &meta, problem)));
        }
    }
    Ok(())
}

/// Takes group/other access away from the domain's iceoryx2 files. iceoryx2 creates
/// everything owner-only except the domain's global management segment, which it makes
/// world-writable (`0666`) for cross-user setups; a control stack must not let another user
/// of the machine write into it. Returns how many files were changed.
pub fn restrict_to_owner(domain: &str) -> usize {
    use std::os::unix::fs::PermissionsExt;
    fn walk(dir: &std::path::Path, prefix: &str, changed: &mut usize) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let path = e.path();
            let Ok(meta) = std::fs::symlink_metadata(&path) else {
                continue;
            };
            if meta.is_dir() {
                walk(&path, prefix, changed);
                continue;
            }
            let ours = path
                .file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with(prefix));
            let mode = meta.permissions().mode();
            // Another user's file is refused (`check_domain_files`), never made ours.
            let mine =
                std::os::unix::fs::MetadataExt::uid(&meta) == nix::unistd::geteuid().as_raw();
            if ours && mine && !meta.file_type().is_symlink() && mode & 0o077 != 0 {
                let restricted = std::fs::Permissions::from_mode(mode & 0o700);
                match std::fs::set_permissions(&path, restricted) {
                    Ok(()) => *changed += 1,
                    Err(e) => tracing::warn!(
                        file = %path.display(),
                        "cannot restrict iceoryx2 file to its owner: {e}"
                    ),
                }
            }
        }
    }
    let prefix = format!("{domain}.");
    let mut changed = 0;
    for root in RESOURCE_ROOTS {
        walk(std::path::Path::new(root), &prefix, &mut changed);
    }
    if changed > 0 {
        tracing::info!(
            domain,
            changed,
            "restricted iceoryx2 files of the domain to their owner"
        );
    }
    changed
}

/// Removes the files a domain keeps for its whole lifetime: iceoryx2's node counter
/// (`/dev/shm/<domain>.*global_mgmt`, which iceoryx2 0.10 never removes) and the services'
/// doorbells (`/dev/shm/<domain>.*.bell`, which no service removes, see `arm_doorbell`).
/// Only for when no process of the domain runs: a receiver still waiting on a removed
/// doorbell would not hear a sender that creates a new one. Returns how many were removed.
pub fn remove_domain_leftovers(domain: &str) -> usize {
    let prefix = format!("{domain}{DOMAIN_SEPARATOR}");
    let mut removed = 0;
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let kept = name.ends_with(".global_mgmt") || name.ends_with(crate::DOORBELL_SUFFIX);
            // Another user's file stays for `check_domain_files` to report: removing it
            // quietly would hide the attempt.
            let mine = std::fs::symlink_metadata(e.path()).is_ok_and(|m| {
                std::os::unix::fs::MetadataExt::uid(&m) == nix::unistd::geteuid().as_raw()
            });
            if name.starts_with(&prefix) && kept && mine && std::fs::remove_file(e.path()).is_ok() {
                removed += 1;
            }
        }
    }
    removed
}

/// Liveness of a peer node as iceoryx2 sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PeerState {
    /// Its process is running.
    Alive,
    /// Its process died without cleaning up.
    Dead,
    /// This process may not inspect it.
    Inaccessible,
    /// Its resources are inconsistent.
    Undefined,
}

/// A node in the domain.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Peer {
    /// Node name (empty if unknown).
    pub name: String,
    /// Process id (0 if unknown).
    pub pid: i32,
    /// Liveness.
    pub state: PeerState,
}

/// All nodes of `config`'s domain, this process's own included.
pub fn list_peers(config: &Config) -> Result<Vec<Peer>, NodeListFailure> {
    let mut peers = Vec::new();
    Node::<Ipc>::list(config, |state| {
        let (details, state) = match &state {
            NodeState::Alive(v) => (v.details().as_ref(), PeerState::Alive),
            NodeState::Dead(v) => (v.details().as_ref(), PeerState::Dead),
            NodeState::Inaccessible(_) => (None, PeerState::Inaccessible),
            NodeState::Undefined(_) => (None, PeerState::Undefined),
        };
        peers.push(Peer {
            name: details
                .map(|d| d.name().as_str().to_owned())
                .unwrap_or_default(),
            pid: details.map(|d| d.process_id().value()).unwrap_or(0),
            state,
        });
        CallbackProgression::Continue
    })?;
    Ok(peers)
}

/// Names of the dead nodes in `node`'s domain (`"name (pid N, executable)"`). Empty if the
/// list cannot be read. Note that iceoryx2 removes dead nodes whenever any process creates a
/// node or opens a service, so a dead peer may also simply vanish: to watch a peer, check that
/// its name is among the [`PeerState::Alive`] ones of [`list_peers`].
pub fn dead_peers(node: &Node<Ipc>) -> Vec<String> {
    let mut dead = Vec::new();
    let _ = Node::<Ipc>::list(node.config(), |state| {
        if let NodeState::Dead(view) = &state {
            dead.push(describe(view.details()));
        }
        CallbackProgression::Continue
    });
    dead
}

/// Sleeps `period` unless a stop was requested; returns false when the caller should stop.
///
/// Use this instead of a bare `node.wait()`: iceoryx2 consumes the signal when it reports it,
/// and this keeps it latched for [`stop_requested`](crate::stop_requested) and every endpoint.
pub fn sleep_or_stop(node: &Node<Ipc>, period: Duration) -> bool {
    if stop::stop_requested() {
        return false;
    }
    match node.wait(period) {
        Ok(()) => !stop::stop_requested(),
        Err(_) => {
            stop::request_stop();
            false
        }
    }
}

fn describe(details: &Option<iceoryx2::node::NodeDetails>) -> String {
    match details {
        Some(d) => format!(
            "{:?} (pid {}, {})",
            d.name().as_str(),
            d.process_id().value(),
            d.executable()
        ),
        None => "<unknown node>".to_owned(),
    }
}

/// What dead-node detection says about the driver (a node whose name makes it
/// [`Role::Driver`]: `arm-driver` or `arm-driver-<name>`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DriverLiveness {
    /// A driver node is alive.
    Alive,
    /// The driver's process died without cleaning up (iceoryx2 dead-node detection).
    Dead(String),
    /// No driver node at all (it exited, or its dead node was already cleaned up).
    Gone,
}

/// Liveness of the domain's driver, from iceoryx2's node registry.
pub fn driver_liveness(config: &Config) -> DriverLiveness {
    let peers = list_peers(config).unwrap_or_default();
    let drivers = || {
        peers
            .iter()
            .filter(|p| Role::of_node(&p.name) == Some(Role::Driver))
    };
    if drivers().any(|p| p.state == PeerState::Alive) {
        return DriverLiveness::Alive;
    }
    match drivers().find(|p| p.state == PeerState::Dead) {
        Some(p) => DriverLiveness::Dead(format!("{} (pid {})", p.name, p.pid)),
        None => DriverLiveness::Gone,
    }
}

/// What a consumer does when its driver is lost.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum OnDriverLoss {
    /// Finish the run and exit (the default).
    #[default]
    Stop,
    /// Keep waiting for a driver to come back (its samples restart the estimator).
    Wait,
}
