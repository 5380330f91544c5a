//! A process started by `arm-launch` dies with it: a launcher killed with SIGKILL cannot
//! stop its children, so each child asks the kernel for SIGTERM when its parent dies
//! (`PR_SET_PDEATHSIG`) and stops as on Ctrl-C (logs flushed, the driver's final sample).
//!
//! The launcher passes its pid in [`LAUNCHER_PID_ENV`]. The kernel only signals a child
//! whose parent dies after the request: a launcher that died before it is caught by
//! comparing `getppid()` with that pid once the request is in place.

use nix::errno::Errno;
use nix::sys::prctl::set_pdeathsig;
use nix::sys::signal::{kill, Signal};
use nix::unistd::{getppid, Pid};

/// The environment variable with the launcher's pid, set by `arm-launch` for its children.
pub const LAUNCHER_PID_ENV: &str = "ARM_LAUNCHER_PID";

/// What [`die_with_launcher`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Parent {
    /// Not started by a launcher (no or no valid [`LAUNCHER_PID_ENV`]).
    NoLauncher,
    /// Started by a launcher that still runs; SIGTERM is due when it dies.
    Watched,
    /// A launcher's grandchild (it inherited the variable): nothing to do.
    NotItsChild,
    /// The launcher died before this process could watch it.
    LauncherGone,
}

/// Reads [`LAUNCHER_PID_ENV`] and, in a child of that launcher, requests SIGTERM on its
/// death. Exits the process (status 1) if the launcher is already gone. Called once at start
/// by every service (from [`init_tracing`](crate::init_tracing)).
pub fn die_with_launcher() {
    let launcher = std::env::var(LAUNCHER_PID_ENV)
        .ok()
        .and_then(|v| v.trim().parse::<i32>().ok());
    if watch_parent(launcher) == Parent::LauncherGone {
        eprintln!(
            "{}: the launcher (pid {}) is gone; exiting",
            crate::process_name(),
            launcher.unwrap_or(0)
        );
        std::process::exit(1);
    }
}

/// The decision of [`die_with_launcher`] for `launcher` (the variable's pid).
fn watch_parent(launcher: Option<i32>) -> Parent {
    let Some(pid) = launcher.filter(|&p| p > 1) else {
        return Parent::NoLauncher;
    };
    if getppid().as_raw() == pid {
        if let Err(e) = set_pdeathsig(Signal::SIGTERM) {
            eprintln!("{}: PR_SET_PDEATHSIG: {e}", crate::process_name());
        }
        // The launcher may have died between the first look and the request.
        return if getppid().as_raw() == pid {
            Parent::Watched
        } else {
            Parent::LauncherGone
        };
    }
    // Reparented already, or a grandchild: only a launcher that no longer exists is a loss.
    match kill(Pid::from_raw(pid), None) {
        Err(Errno::ESRCH) => Parent::LauncherGone,
        _ => Parent::NotItsChild,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_parent_is_watched_only_when_it_is_the_launcher() {
        assert_eq!(watch_parent(None), Parent::NoLauncher);
        assert_eq!(watch_parent(Some(1)), Parent::NoLauncher);
        // The test's parent is the launcher: watched (and the request is cleared again, so
        // the test process is not signalled when cargo exits).
        let ppid = getppid().as_raw();
        assert_eq!(watch_parent(Some(ppid)), Parent::Watched);
        set_pdeathsig(None).unwrap();
        // Our own pid: alive, and not our parent.
        let me = std::process::id() as i32;
        assert_eq!(watch_parent(Some(me)), Parent::NotItsChild);
        // A pid that does not exist (beyond the kernel's pid_max).
        assert_eq!(watch_parent(Some(i32::MAX)), Parent::LauncherGone);
    }
}
