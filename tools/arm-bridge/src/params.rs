//! Remote parameter requests: a [`ParamQuery`] from zenoh, checked, then forwarded to the
//! loop's own `arm/params` service, which validates, schedules and stamps it exactly as it
//! does a local `arm-param` (the stages cannot tell the two apart, and neither can the run's
//! records). The decision is [`answer`], testable without zenoh or a loop.

use arm_remote::client::listing_of;
use arm_stage::params::{Answer, ParamClient, ParamClientError, SetOutcome};
use shared_types::remote::{ParamOp, ParamQuery, ParamReply, REMOTE_VERSION};

/// The loop's parameters as the bridge reaches them (the local client, in the process).
pub trait LoopParams {
    /// Both stages' listings.
    fn get(&self) -> Result<Vec<Answer>, ParamClientError>;
    /// A change; `exact`: at `at_cycle` only.
    fn set(
        &self,
        name: &str,
        value: &str,
        at_cycle: Option<u64>,
        exact: bool,
    ) -> Result<SetOutcome, ParamClientError>;
}

impl LoopParams for ParamClient {
    fn get(&self) -> Result<Vec<Answer>, ParamClientError> {
        ParamClient::get(self)
    }

    fn set(
        &self,
        name: &str,
        value: &str,
        at_cycle: Option<u64>,
        exact: bool,
    ) -> Result<SetOutcome, ParamClientError> {
        match (exact, at_cycle) {
            (true, Some(c)) => self.set_exact(name, value, c),
            _ => ParamClient::set(self, name, value, at_cycle),
        }
    }
}

/// How long the bridge waits for the stages on behalf of a query with `payload`: what the
/// query allows (`timeout_ms`), within [0.1 s, 60 s]; 2 s when it does not say.
pub fn loop_wait(payload: Option<&[u8]>) -> std::time::Duration {
    let asked = payload
        .and_then(|p| serde_json::from_slice::<ParamQuery>(p).ok())
        .map_or(2000, |q| q.timeout_ms);
    std::time::Duration::from_millis(u64::from(asked.clamp(100, 60_000)))
}

/// What became of a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// A read, answered.
    Read,
    /// A change the stages accepted.
    Changed,
    /// Refused by the bridge (commands off, malformed, another version).
    RefusedByBridge,
    /// Refused by a stage's validation, or the loop did not answer.
    RefusedByLoop,
}

fn refused(reason: String) -> ParamReply {
    ParamReply::Refused {
        version: REMOTE_VERSION,
        reason,
    }
}

/// The reply to a query with `payload`; `commands` says whether the bridge accepts remote
/// commands at all (it does only with an access list).
pub fn answer(
    payload: Option<&[u8]>,
    commands: bool,
    params: &dyn LoopParams,
) -> (ParamReply, Verdict) {
    if !commands {
        return (
            refused(
                "remote parameter requests are off: this bridge runs without --access (an \
                 access file naming who may command)"
                    .into(),
            ),
            Verdict::RefusedByBridge,
        );
    }
    let q: ParamQuery = match payload.map(serde_json::from_slice) {
        Some(Ok(q)) => q,
        Some(Err(e)) => {
            return (
                refused(format!("unreadable request: {e}")),
                Verdict::RefusedByBridge,
            )
        }
        None => {
            return (
                refused("a request needs a ParamQuery as JSON payload".into()),
                Verdict::RefusedByBridge,
            )
        }
    };
    if q.version != REMOTE_VERSION {
        return (
            refused(format!(
                "request of remote contract version {}, this bridge speaks {REMOTE_VERSION}",
                q.version
            )),
            Verdict::RefusedByBridge,
        );
    }
    let failed = |e: ParamClientError| match e {
        ParamClientError::Refused(reason) => (refused(reason), Verdict::RefusedByLoop),
        other => (
            ParamReply::Failed {
                version: REMOTE_VERSION,
                reason: other.to_string(),
            },
            Verdict::RefusedByLoop,
        ),
    };
    match q.op {
        ParamOp::Get => match params.get() {
            Ok(a) => (
                ParamReply::Listing {
                    version: REMOTE_VERSION,
                    stages: a.iter().map(listing_of).collect(),
                },
                Verdict::Read,
            ),
            Err(e) => failed(e),
        },
        ParamOp::Set {
            name,
            value,
            at_cycle,
            exact,
        } => {
            if exact && at_cycle.is_none() {
                return (
                    refused("an exact change needs at_cycle".into()),
                    Verdict::RefusedByBridge,
                );
            }
            match params.set(&name, &value, at_cycle, exact) {
                Ok(o) => (
                    ParamReply::Set {
                        version: REMOTE_VERSION,
                        description: o.description,
                        epoch: o.epoch,
                        cycle: o.cycle,
                    },
                    Verdict::Changed,
                ),
                Err(e) => failed(e),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use std::cell::RefCell;

    /// Records what reached the loop's side.
    #[derive(Default)]
    struct Seen(RefCell<Vec<String>>);

    impl LoopParams for Seen {
        fn get(&self) -> Result<Vec<Answer>, ParamClientError> {
            self.0.borrow_mut().push("get".into());
            Ok(Vec::new())
        }
        fn set(
            &self,
            name: &str,
            value: &str,
            at: Option<u64>,
            exact: bool,
        ) -> Result<SetOutcome, ParamClientError> {
            self.0
                .borrow_mut()
                .push(format!("{name}={value}@{at:?}/{exact}"));
            if value == "1e308" {
                return Err(ParamClientError::Refused("ndo.c out of range".into()));
            }
            Ok(SetOutcome {
                epoch: 3,
                description: format!("{name} = {value}"),
                cycle: Some(10),
            })
        }
    }

    fn q(op: ParamOp) -> Vec<u8> {
        serde_json::to_vec(&ParamQuery {
            version: REMOTE_VERSION,
            timeout_ms: 1000,
            op,
        })
        .unwrap()
    }

    fn set(value: &str) -> ParamOp {
        ParamOp::Set {
            name: "ndo.c".into(),
            value: value.into(),
            at_cycle: None,
            exact: false,
        }
    }

    #[test]
    fn nothing_reaches_the_loop_unless_commands_are_on_and_the_request_is_sound() {
        let seen = Seen::default();
        let (r, v) = answer(Some(&q(set("30"))), false, &seen);
        assert_eq!(v, Verdict::RefusedByBridge);
        assert!(matches!(r, ParamReply::Refused { ref reason, .. } if reason.contains("--access")));
        assert_eq!(answer(Some(b"{"), true, &seen).1, Verdict::RefusedByBridge);
        assert_eq!(answer(None, true, &seen).1, Verdict::RefusedByBridge);
        let old = br#"{"version":0,"timeout_ms":100,"op":"get"}"#;
        let (r, _) = answer(Some(old), true, &seen);
        assert!(
            matches!(r, ParamReply::Refused { ref reason, .. } if reason.contains("version 0"))
        );
        let inexact = q(ParamOp::Set {
            name: "motion.goal".into(),
            value: "0,0".into(),
            at_cycle: None,
            exact: true,
        });
        assert_eq!(
            answer(Some(&inexact), true, &seen).1,
            Verdict::RefusedByBridge
        );
        assert!(seen.0.borrow().is_empty());
    }

    #[test]
    fn the_bridge_waits_for_the_loop_within_what_the_query_allows() {
        let wait = |ms: u32| {
            loop_wait(Some(
                &serde_json::to_vec(&ParamQuery {
                    version: REMOTE_VERSION,
                    timeout_ms: ms,
                    op: ParamOp::Get,
                })
                .unwrap(),
            ))
        };
        assert_eq!(wait(2500).as_millis(), 2500);
        assert_eq!(wait(0).as_millis(), 100);
        assert_eq!(wait(u32::MAX).as_millis(), 60_000);
        assert_eq!(loop_wait(Some(b"junk")).as_millis(), 2000);
        assert_eq!(loop_wait(None).as_millis(), 2000);
    }

    #[test]
    fn sound_requests_are_forwarded_and_the_loops_verdict_returned() {
        let seen = Seen::default();
        let (r, v) = answer(Some(&q(set("30"))), true, &seen);
        assert_eq!(v, Verdict::Changed);
        assert_eq!(
            r,
            ParamReply::Set {
                version: REMOTE_VERSION,
                description: "ndo.c = 30".into(),
                epoch: 3,
                cycle: Some(10)
            }
        );
        let (r, v) = answer(Some(&q(set("1e308"))), true, &seen);
        assert_eq!(v, Verdict::RefusedByLoop);
        assert!(matches!(r, ParamReply::Refused { ref reason, .. } if reason.contains("range")));
        assert_eq!(answer(Some(&q(ParamOp::Get)), true, &seen).1, Verdict::Read);
        assert_eq!(
            *seen.0.borrow(),
            ["ndo.c=30@None/false", "ndo.c=1e308@None/false", "get"]
        );
    }
}
