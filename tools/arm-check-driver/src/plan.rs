//! What the checker answers to each sensor sample of a session: the plans that provoke the
//! contract clauses (answer everything, fall silent, inject invalid torques, re-arm, signal).
//!
//! A plan only decides; the session loop computes the good command (observer + NDO + LQR of
//! the control core) for every sample and turns the decision into a [`TorqueCommand`].
//!
//! [`TorqueCommand`]: shared_types::TorqueCommand

use nix::sys::signal::Signal;
use serde::Serialize;

/// What a command the checker sent was meant to be.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CmdKind {
    /// The control core's torque, valid.
    Good,
    /// A NaN in at least one joint.
    Nan,
    /// An infinity in at least one joint.
    Inf,
    /// Beyond `safety.torque_limit_nm` in at least one joint (finite).
    OverLimit,
    /// A valid torque, but the header carries another contract version.
    BadContract,
}

/// An invalid torque replacing the good one in some joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Injection {
    /// What it is.
    pub kind: CmdKind,
    /// The joint to replace, or `None` for all joints.
    pub link: Option<usize>,
    /// The value written; for [`CmdKind::OverLimit`] a factor on the joint's limit.
    pub value: f64,
}

/// The checker's answer to one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reply {
    /// Send nothing.
    Silent,
    /// The good command, with [`TorqueCommand::FLAG_REARM`](shared_types::TorqueCommand::FLAG_REARM)
    /// if `rearm`.
    Good {
        /// Ask the driver to leave its safe state.
        rearm: bool,
    },
    /// The good command with some joints replaced.
    Inject(Injection),
    /// The good command stamped with `CONTRACT_VERSION + 1`.
    BadContract,
}

/// A reply plus, optionally, a signal to send the driver right after it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// What to send.
    pub reply: Reply,
    /// Signal for the driver process after sending.
    pub signal: Option<Signal>,
}

impl Step {
    const fn reply(reply: Reply) -> Self {
        Self {
            reply,
            signal: None,
        }
    }
    const GOOD: Self = Self::reply(Reply::Good { rearm: false });
}

/// How the checker plays estimator + controller in one session.
#[derive(Debug, Clone, PartialEq)]
pub enum Plan {
    /// Answer every sample with the good command.
    AnswerAll,
    /// Answer samples `0..=last`, then nothing.
    SilentAfter {
        /// Last sample answered.
        last: u64,
    },
    /// Answer `0..=last`, fall silent until a sample carries `FLAG_SAFE_STATE`, answer the
    /// next `ignored` samples with good commands *without* `FLAG_REARM` (the driver must
    /// ignore them), then set `FLAG_REARM` on the good command for as long as the samples
    /// carry `FLAG_SAFE_STATE` (as `arm-controller --rearm` does: a re-arm that reached the
    /// driver too late is simply asked for again), and good commands without it after.
    Rearm {
        /// Last sample answered before falling silent.
        last: u64,
        /// Good commands sent in the safe state before the re-arm.
        ignored: u64,
        /// First sample seen with `FLAG_SAFE_STATE` after `last` (filled in while running).
        first_safe: Option<u64>,
    },
    /// Answer every sample, replacing the command answering each listed `seq`.
    Inject {
        /// `(seq, injection)` pairs.
        at: Vec<(u64, Injection)>,
    },
    /// Answer every sample; after answering the first sample with `seq >= at`, send
    /// `signal` to the driver.
    SignalAt {
        /// Sample after whose answer the signal goes out.
        at: u64,
        /// SIGINT or SIGTERM.
        signal: Signal,
        /// Whether it went out (filled in while running).
        sent: bool,
    },
    /// Answer every sample; the answer to `at` carries another contract version.
    BadContractAt {
        /// Sample answered with the bad version.
        at: u64,
    },
}

impl Plan {
    /// The answer to sample `seq`; `safe` is whether it carries `FLAG_SAFE_STATE`.
    pub fn on_sample(&mut self, seq: u64, safe: bool) -> Step {
        match self {
            Plan::AnswerAll => Step::GOOD,
            Plan::SilentAfter { last } => {
                if seq <= *last {
                    Step::GOOD
                } else {
                    Step::reply(Reply::Silent)
                }
            }
            Plan::Rearm {
                last,
                ignored,
                first_safe,
            } => {
                if seq <= *last {
                    return Step::GOOD;
                }
                let s1 = match *first_safe {
                    Some(s1) => s1,
                    None if safe => {
                        *first_safe = Some(seq);
                        seq
                    }
                    None => return Step::reply(Reply::Silent),
                };
                Step::reply(Reply::Good {
                    rearm: safe && seq >= s1 + *ignored,
                })
            }
            Plan::Inject { at } => match at.iter().find(|(k, _)| *k == seq) {
                Some((_, inj)) => Step::reply(Reply::Inject(*inj)),
                None => Step::GOOD,
            },
            Plan::SignalAt { at, signal, sent } => {
                if !*sent && seq >= *at {
                    *sent = true;
                    Step {
                        reply: Reply::Good { rearm: false },
                        signal: Some(*signal),
                    }
                } else {
                    Step::GOOD
                }
            }
            Plan::BadContractAt { at } => {
                if seq == *at {
                    Step::reply(Reply::BadContract)
                } else {
                    Step::GOOD
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rearm_plan_falls_silent_ignores_then_rearms_while_safe() {
        let mut p = Plan::Rearm {
            last: 2,
            ignored: 2,
            first_safe: None,
        };
        let replies: Vec<Reply> = [
            (0, false),
            (1, false),
            (2, false),
            (3, false),
            (4, false),
            (5, true),
            (6, true),
            (7, true),
            (8, true), // the re-arm answering 7 came too late: asked for again
            (9, false),
            (10, false),
        ]
        .iter()
        .map(|&(k, s)| p.on_sample(k, s).reply)
        .collect();
        let good = Reply::Good { rearm: false };
        let rearm = Reply::Good { rearm: true };
        assert_eq!(
            replies,
            vec![
                good,
                good,
                good,
                Reply::Silent,
                Reply::Silent,
                good,
                good,
                rearm,
                rearm,
                good,
                good
            ]
        );
    }

    #[test]
    fn signal_plan_signals_exactly_once() {
        let mut p = Plan::SignalAt {
            at: 3,
            signal: Signal::SIGINT,
            sent: false,
        };
        let signals: Vec<_> = (0..6).map(|k| p.on_sample(k, false).signal).collect();
        assert_eq!(
            signals,
            vec![None, None, None, Some(Signal::SIGINT), None, None]
        );
    }

    #[test]
    fn silent_plan_answers_up_to_last_only() {
        let mut p = Plan::SilentAfter { last: 1 };
        assert_eq!(p.on_sample(1, false).reply, Reply::Good { rearm: false });
        assert_eq!(p.on_sample(2, false).reply, Reply::Silent);
    }
}
