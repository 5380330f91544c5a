//! [`PeerWatch`]: why commands went stale. Listing the domain's nodes takes milliseconds, so
//! a helper thread does it on request and the loop keeps its period in the safe state; the
//! loop names the episode's fault when the answer comes (`controller_lost`, ...). Peers are
//! found by their role ([`Role::of_node`]), not by a substring of their node name.

use anyhow::{Context, Result};
use arm_ipc::{list_peers, remove_stale_nodes, Peer, PeerState};
use arm_schema::{Fault, Role};
use crossbeam_channel::{Receiver, Sender};

/// For how many ticks after commands went stale the driver keeps looking for a dead peer.
const CAUSE_RECHECK_TICKS: u64 = 500;

/// Ticks between two looks while no cause is found (each costs the watcher ~1 ms of CPU,
/// which an unpinned loop thread would otherwise feel).
const CAUSE_RECHECK_EVERY: u64 = 50;

/// Whether process `pid` is stopped (SIGSTOP, a debugger): state `T` or `t` in
/// `/proc/<pid>/stat`. A stopped process is alive to iceoryx2, but it will not answer.
fn process_stopped(pid: i32) -> bool {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return false;
    };
    // The state follows the command name in parentheses, which may itself contain ')'.
    stat.rfind(')')
        .and_then(|i| stat[i + 1..].trim_start().chars().next())
        .is_some_and(|c| c == 'T' || c == 't')
}

/// Why commands went stale, from the domain's nodes: a peer whose node is dead or gone, or
/// whose process is stopped; otherwise `stale_command`. `stopped` tells a stopped pid.
fn classify(peers: &[Peer], stopped: impl Fn(i32) -> bool) -> (Fault, String) {
    let of = |role: Role| {
        peers
            .iter()
            .filter(move |p| Role::of_node(&p.name) == Some(role))
    };
    // Controller first: with both gone, the controller is the one whose commands are missing.
    let roles = [
        (
            Role::Controller,
            Fault::ControllerLost,
            Fault::ControllerStopped,
        ),
        (
            Role::Estimator,
            Fault::EstimatorLost,
            Fault::EstimatorStopped,
        ),
    ];
    for (role, lost, _) in roles {
        if let Some(p) = of(role).find(|p| p.state != PeerState::Alive) {
            return (lost, format!("{} (pid {}) is dead", p.name, p.pid));
        }
    }
    for (role, lost, _) in roles {
        if !of(role).any(|p| p.state == PeerState::Alive) {
            return (lost, format!("{} has left", role.node_prefix()));
        }
    }
    for (role, _, halted) in roles {
        if let Some(p) = of(role).find(|p| p.pid > 0 && stopped(p.pid)) {
            return (halted, format!("{} (pid {}) is stopped", p.name, p.pid));
        }
    }
    (
        Fault::StaleCommand,
        "estimator and controller are alive".to_owned(),
    )
}

/// Looks at the domain once (on the helper thread).
fn stale_fault(config: &iceoryx2::config::Config) -> (Fault, String) {
    let peers = list_peers(config).unwrap_or_default();
    let dead = peers.iter().any(|p| {
        p.state != PeerState::Alive
            && matches!(
                Role::of_node(&p.name),
                Some(Role::Controller | Role::Estimator)
            )
    });
    if dead {
        // Remove the dead peer's resources at once, so a restarted one finds a clean service.
        let _ = remove_stale_nodes(config);
    }
    classify(&peers, process_stopped)
}

/// The loop's side of the helper thread.
pub struct PeerWatch {
    req: Sender<()>,
    ans: Receiver<(Fault, String)>,
    /// (tick the commands went stale, safe-state episode) while the cause is not known.
    pending: Option<(u64, usize)>,
    /// A look was requested and its answer has not come yet.
    outstanding: bool,
}

impl PeerWatch {
    /// Starts the helper thread for the domain of `config`.
    pub fn start(config: &iceoryx2::config::Config) -> Result<Self> {
        let (req, watch_rx) = crossbeam_channel::bounded::<()>(1);
        let (watch_tx, ans) = crossbeam_channel::bounded::<(Fault, String)>(1);
        let cfg = config.clone();
        std::thread::Builder::new()
            .name("peer-watch".into())
            .spawn(move || {
                arm_ipc::pin_helper_thread();
                for () in watch_rx {
                    if watch_tx.send(stale_fault(&cfg)).is_err() {
                        break;
                    }
                }
            })
            .context("starting the peer-watch thread")?;
        Ok(Self {
            req,
            ans,
            pending: None,
            outstanding: false,
        })
    }

    /// Commands went stale at tick `k` (safe-state `episode`): start looking for the cause.
    pub fn ask(&mut self, k: u64, episode: usize) {
        // Drop an answer to an earlier episode that was never read.
        let _ = self.ans.try_recv();
        let _ = self.req.try_send(());
        self.pending = Some((k, episode));
        self.outstanding = true;
    }

    /// At tick `k`: the cause of the pending episode, once the helper has an answer (the
    /// episode, its fault and why). A peer killed a moment ago may still look alive, so while
    /// the answer is `stale_command` it asks again every 50 ticks for a while; it stops
    /// looking once the arm left the safe state (`safe` false). A look still under way is
    /// always waited for: listing a domain right after a peer died has taken a second on a
    /// loaded machine, and the loop only polls for it.
    pub fn poll(&mut self, k: u64, safe: bool) -> Option<(usize, Fault, String)> {
        let (k0, episode) = self.pending?;
        let verdict = self.ans.try_recv().ok();
        if verdict.is_some() {
            self.outstanding = false;
        }
        let found = verdict
            .as_ref()
            .is_some_and(|(f, _)| *f != Fault::StaleCommand);
        if found || !safe || (k - k0 > CAUSE_RECHECK_TICKS && !self.outstanding) {
            self.pending = None;
        } else if k - k0 <= CAUSE_RECHECK_TICKS && (k - k0).is_multiple_of(CAUSE_RECHECK_EVERY) {
            let _ = self.req.try_send(());
            self.outstanding = true;
        }
        verdict.map(|(f, why)| (episode, f, why))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn peer(name: &str, pid: i32, state: PeerState) -> Peer {
        Peer {
            name: name.to_owned(),
            pid,
            state,
        }
    }

    /// A watch whose helper is the test: requests arrive on the returned receiver, answers
    /// are sent on the returned sender.
    fn manual_watch() -> (PeerWatch, Receiver<()>, Sender<(Fault, String)>) {
        let (req, req_rx) = crossbeam_channel::bounded::<()>(1);
        let (ans_tx, ans) = crossbeam_channel::bounded::<(Fault, String)>(1);
        let w = PeerWatch {
            req,
            ans,
            pending: None,
            outstanding: false,
        };
        (w, req_rx, ans_tx)
    }

    #[test]
    fn a_slow_look_is_waited_for_past_the_recheck_window() {
        let (mut w, req_rx, ans_tx) = manual_watch();
        w.ask(100, 0);
        assert!(req_rx.try_recv().is_ok());
        // The helper takes longer than the whole recheck window to answer.
        for k in 101..=100 + CAUSE_RECHECK_TICKS + 400 {
            assert_eq!(w.poll(k, true), None, "tick {k}");
        }
        ans_tx
            .send((Fault::EstimatorLost, "arm-estimator (pid 7) is dead".into()))
            .unwrap();
        let got = w.poll(100 + CAUSE_RECHECK_TICKS + 401, true);
        assert_eq!(got.map(|g| g.1), Some(Fault::EstimatorLost));
        assert!(w.pending.is_none());
    }

    #[test]
    fn alive_answers_are_rechecked_within_the_window_then_given_up() {
        let (mut w, req_rx, ans_tx) = manual_watch();
        w.ask(0, 3);
        let mut looks = 0;
        for k in 1..=2 * CAUSE_RECHECK_TICKS {
            if req_rx.try_recv().is_ok() {
                looks += 1;
                ans_tx
                    .send((
                        Fault::StaleCommand,
                        "estimator and controller are alive".into(),
                    ))
                    .unwrap();
            }
            if let Some((episode, f, _)) = w.poll(k, true) {
                assert_eq!((episode, f), (3, Fault::StaleCommand));
            }
        }
        // The first look and one every 50 ticks up to the window's end, then no more.
        assert_eq!(looks, 1 + CAUSE_RECHECK_TICKS / CAUSE_RECHECK_EVERY);
        assert!(w.pending.is_none());
    }

    #[test]
    fn the_cause_is_found_by_role() {
        let alive = |n: &str, pid| peer(n, pid, PeerState::Alive);
        let none = |_| false;
        let healthy = [
            alive("arm-driver-sim", 1),
            alive("arm-estimator", 2),
            alive("arm-controller", 3),
        ];
        assert_eq!(classify(&healthy, none).0, Fault::StaleCommand);
        let dead = [
            alive("arm-estimator", 2),
            peer("arm-controller", 3, PeerState::Dead),
        ];
        assert_eq!(
            classify(&dead, none),
            (
                Fault::ControllerLost,
                "arm-controller (pid 3) is dead".to_owned()
            )
        );
        // A node whose name merely contains a role's is no peer of that role.
        let foreign = [
            alive("my-arm-controller", 3),
            alive("arm-estimator", 2),
            alive("arm-driver-sim", 1),
        ];
        assert_eq!(
            classify(&foreign, none),
            (Fault::ControllerLost, "arm-controller has left".to_owned())
        );
        assert_eq!(
            classify(&healthy, |pid| pid == 2),
            (
                Fault::EstimatorStopped,
                "arm-estimator (pid 2) is stopped".to_owned()
            )
        );
    }
}
