//! Live parameters: the request-response service `arm/params` on which `arm-param` (or the
//! launcher's change script) reads and changes parameters of the running stages, and the
//! publish-subscribe service `arm/params/changes` on which the estimator announces each
//! change once it took effect (the recorder writes it into `run.mcap`).
//!
//! Every stage that has parameters (the estimator and the controller) is a server on
//! `arm/params`; a request reaches all of them and each answers, so a client sees every
//! stage's answer. A change is two-phase, so that both stages change at the same cycle:
//!
//! 1. [`ParamOp::Prepare`] `name = value`: each stage validates the change against the same
//!    rules as the config file (ranges, the NDO gain bound, the number of links), designs what
//!    it needs off the loop (a new LQR or observer), and answers with the change's epoch, or
//!    refuses with the reason;
//! 2. [`ParamOp::Commit`] that epoch (or [`ParamOp::Abort`] it if any stage refused), first
//!    to the controller, then to the estimator: the estimator applies it at the first sensor
//!    sample with `seq >= at_cycle` (the next one without `at_cycle`) and stamps its
//!    estimates with the epoch ([`crate::SampleHeader::param_epoch`]); the controller, which
//!    holds the change by then, applies it at the first estimate carrying that epoch.
//!
//! Text travels in fixed-size, zero-padded UTF-8 byte arrays ([`put_text`], [`text`]):
//! shared memory holds no pointers.

use iceoryx2::node::Node;
use iceoryx2::prelude::{ServiceName, ZeroCopySend};
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};

use crate::samples::{SampleHeader, CONTRACT_VERSION};
use crate::services::{Ipc, ServiceOpenError, EVENT_BUFFER_SIZE};

/// Request-response service of the live parameters.
pub const PARAMS_SERVICE: &str = "arm/params";
/// Publish-subscribe service announcing each change once it took effect.
pub const PARAM_CHANGES_SERVICE: &str = "arm/params/changes";
/// Event service a client notifies after each request, so that the stages' parameter
/// threads sleep until there is one instead of polling on the loop's core.
pub const PARAMS_WAKE_SERVICE: &str = "arm/params/wake";

/// Bytes of a parameter name.
pub const PARAM_NAME_LEN: usize = 32;
/// Bytes of a parameter value (a goal's waypoints travel as one).
pub const PARAM_VALUE_LEN: usize = 1024;
/// Bytes of a response's text (a listing or a refusal's reason).
pub const PARAM_TEXT_LEN: usize = 1024;

/// `at_cycle` meaning "the next cycle".
pub const NEXT_CYCLE: u64 = u64::MAX;

/// What a [`ParamRequest`] asks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ParamOp {
    /// The current values, the stage's cycle and epochs.
    Get = 1,
    /// Validate and design `name = value`; answer with its epoch.
    Prepare = 2,
    /// Apply the prepared change `epoch` at `at_cycle`.
    Commit = 3,
    /// Forget the prepared change `epoch`.
    Abort = 4,
}

impl ParamOp {
    /// The op of a request's `op` field (`None`: a value this build does not know).
    pub fn from_u32(v: u32) -> Option<Self> {
        [Self::Get, Self::Prepare, Self::Commit, Self::Abort]
            .into_iter()
            .find(|o| *o as u32 == v)
    }
}

/// A request on `arm/params`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("arm::ParamRequest@v6")]
#[repr(C)]
pub struct ParamRequest {
    /// [`CONTRACT_VERSION`] of the client.
    pub contract_version: u32,
    /// A [`ParamOp`] as `u32` (an enum read from shared memory could be invalid).
    pub op: u32,
    /// Change epoch, for `Commit` and `Abort`.
    pub epoch: u32,
    /// The stage addressed ([`ROLE_ESTIMATOR`], [`ROLE_CONTROLLER`]), 0 for every stage. The
    /// others answer without acting.
    pub role: u32,
    /// `Commit`: the first cycle the change may take effect at ([`NEXT_CYCLE`]: the next).
    pub at_cycle: u64,
    /// Chosen by the client per request and echoed in the answer: a client takes only the
    /// answers to its own requests. iceoryx2 gives a new client the connection slot of one
    /// that exited, with request numbers counted from the same start, so a stage's late answer
    /// to a client that gave up would otherwise answer the next client's request.
    pub nonce: u64,
    /// `Prepare`: the parameter's name, e.g. `ndo.c`.
    pub name: [u8; PARAM_NAME_LEN],
    /// `Prepare`: its new value as text, e.g. `30` or `0.2,0`.
    pub value: [u8; PARAM_VALUE_LEN],
}

impl ParamRequest {
    /// A request `op` with everything else empty.
    pub fn new(op: ParamOp) -> Self {
        Self {
            contract_version: CONTRACT_VERSION,
            op: op as u32,
            epoch: 0,
            role: 0,
            at_cycle: NEXT_CYCLE,
            nonce: 0,
            name: [0; PARAM_NAME_LEN],
            value: [0; PARAM_VALUE_LEN],
        }
    }
}

/// Whether a stage accepted a request.
pub mod status {
    /// Done.
    pub const OK: u32 = 0;
    /// Refused; the response's text says why.
    pub const REFUSED: u32 = 1;
}

/// A stage's answer on `arm/params`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("arm::ParamResponse@v6")]
#[repr(C)]
pub struct ParamResponse {
    /// [`CONTRACT_VERSION`] of the stage.
    pub contract_version: u32,
    /// The answering stage's role: [`ROLE_ESTIMATOR`] or [`ROLE_CONTROLLER`].
    pub role: u32,
    /// [`status::OK`] or [`status::REFUSED`].
    pub status: u32,
    /// `Prepare`: the change's epoch. Otherwise the last epoch prepared.
    pub epoch: u32,
    /// The epoch in effect on the stage's loop.
    pub applied_epoch: u32,
    /// The last epoch the loop declined at its cycle (0: none): a change valid only at its
    /// own cycle (a goal) that reached the loop later, or whose basis the loop no longer had.
    pub declined_epoch: u32,
    /// The cycle at which `applied_epoch` took effect (0 for the start configuration).
    pub applied_cycle: u64,
    /// The last cycle the stage's loop computed ([`NEXT_CYCLE`]: none yet).
    pub cycle: u64,
    /// The request's [`ParamRequest::nonce`].
    pub nonce: u64,
    /// `Get`: the values, one `name = value` per line. `REFUSED`: the reason.
    pub text: [u8; PARAM_TEXT_LEN],
}

/// [`ParamResponse::role`] of the estimator.
pub const ROLE_ESTIMATOR: u32 = 1;
/// [`ParamResponse::role`] of the controller.
pub const ROLE_CONTROLLER: u32 = 2;

impl Default for ParamResponse {
    fn default() -> Self {
        Self {
            contract_version: CONTRACT_VERSION,
            role: 0,
            status: status::OK,
            epoch: 0,
            applied_epoch: 0,
            declined_epoch: 0,
            applied_cycle: 0,
            cycle: NEXT_CYCLE,
            nonce: 0,
            text: [0; PARAM_TEXT_LEN],
        }
    }
}

/// A change that took effect, published on `arm/params/changes` by the estimator.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("arm::ParamChange@v6")]
#[repr(C)]
pub struct ParamChange {
    /// `seq` = the cycle it took effect at, `param_epoch` = its epoch.
    pub header: SampleHeader,
    /// Plant time of that cycle \[s\].
    pub sim_time_s: f64,
    /// The parameter.
    pub name: [u8; PARAM_NAME_LEN],
    /// Its new value.
    pub value: [u8; PARAM_VALUE_LEN],
    /// Its value before.
    pub previous: [u8; PARAM_VALUE_LEN],
}

impl Default for ParamChange {
    fn default() -> Self {
        Self {
            header: SampleHeader::default(),
            sim_time_s: 0.0,
            name: [0; PARAM_NAME_LEN],
            value: [0; PARAM_VALUE_LEN],
            previous: [0; PARAM_VALUE_LEN],
        }
    }
}

/// Writes `s` into `buf`, zero-padded, cut at a character boundary if longer. Returns false
/// if it was cut.
pub fn put_text(buf: &mut [u8], s: &str) -> bool {
    let mut end = s.len().min(buf.len());
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    buf.fill(0);
    buf[..end].copy_from_slice(&s.as_bytes()[..end]);
    end == s.len()
}

/// The text in `buf`, up to its first 0 (invalid UTF-8 replaced).
pub fn text(buf: &[u8]) -> String {
    let end = buf.iter().position(|b| *b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..end]).into_owned()
}

/// Port factory of `arm/params`.
pub type ParamsService = request_response::PortFactory<Ipc, ParamRequest, (), ParamResponse, ()>;
/// Port factory of `arm/params/changes`.
pub type ParamChangesService = publish_subscribe::PortFactory<Ipc, ParamChange, ()>;

fn name(service: &'static str) -> Result<ServiceName, ServiceOpenError> {
    ServiceName::new(service).map_err(|source| ServiceOpenError::InvalidName { service, source })
}

/// Opens (or creates) `arm/params`: up to 4 servers (the stages) and 4 clients, every
/// request answered by each server, at most 4 requests in flight per client.
pub fn open_params_service(node: &Node<Ipc>) -> Result<ParamsService, ServiceOpenError> {
    node.service_builder(&name(PARAMS_SERVICE)?)
        .request_response::<ParamRequest, ParamResponse>()
        .max_servers(4)
        .max_clients(4)
        .max_nodes(16)
        .max_active_requests_per_client(4)
        .max_response_buffer_size(4)
        .open_or_create()
        .map_err(|e| ServiceOpenError::Params {
            service: PARAMS_SERVICE,
            reason: format!("{e:?}"),
        })
}

/// Opens (or creates) `arm/params/wake`: clients notify, the stages' parameter threads
/// listen.
pub fn open_params_wake_service(
    node: &Node<Ipc>,
) -> Result<event::PortFactory<Ipc>, ServiceOpenError> {
    node.service_builder(&name(PARAMS_WAKE_SERVICE)?)
        .event()
        .max_notifiers(4)
        .max_listeners(4)
        .max_nodes(16)
        .disable_deadline()
        .disable_notifier_created_event()
        .disable_notifier_dropped_event()
        .disable_notifier_dead_event()
        .open_or_create()
        .map_err(|e| ServiceOpenError::Params {
            service: PARAMS_WAKE_SERVICE,
            reason: format!("{e:?}"),
        })
}

/// Opens (or creates) `arm/params/changes`: one publisher (the estimator), queues of
/// [`EVENT_BUFFER_SIZE`].
pub fn open_param_changes_service(
    node: &Node<Ipc>,
) -> Result<ParamChangesService, ServiceOpenError> {
    node.service_builder(&name(PARAM_CHANGES_SERVICE)?)
        .publish_subscribe::<ParamChange>()
        .history_size(0)
        .subscriber_max_buffer_size(EVENT_BUFFER_SIZE)
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(true)
        .max_publishers(1)
        .max_subscribers(4)
        .max_nodes(16)
        .open_or_create()
        .map_err(|e| ServiceOpenError::Params {
            service: PARAM_CHANGES_SERVICE,
            reason: format!("{e:?}"),
        })
}

// Layout pins, as for the samples.
const _: () = {
    use core::mem::{offset_of, size_of};
    assert!(offset_of!(ParamRequest, at_cycle) == 16);
    assert!(offset_of!(ParamRequest, nonce) == 24);
    assert!(offset_of!(ParamRequest, name) == 32);
    assert!(offset_of!(ParamRequest, value) == 32 + PARAM_NAME_LEN);
    assert!(size_of::<ParamRequest>() == 32 + PARAM_NAME_LEN + PARAM_VALUE_LEN);
    assert!(offset_of!(ParamResponse, applied_cycle) == 24);
    assert!(offset_of!(ParamResponse, cycle) == 32);
    assert!(offset_of!(ParamResponse, nonce) == 40);
    assert!(offset_of!(ParamResponse, text) == 48);
    assert!(size_of::<ParamResponse>() == 48 + PARAM_TEXT_LEN);
    assert!(offset_of!(ParamChange, sim_time_s) == 24);
    assert!(offset_of!(ParamChange, name) == 32);
    assert!(size_of::<ParamChange>() == 32 + PARAM_NAME_LEN + 2 * PARAM_VALUE_LEN);
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_round_trips_and_is_cut_at_a_character_boundary() {
        let mut b = [0xffu8; 8];
        assert!(put_text(&mut b, "ndo.c"));
        assert_eq!(text(&b), "ndo.c");
        assert_eq!(&b[5..], &[0, 0, 0]);
        // "é" is two bytes: 7 bytes of "abcdeé…" would split it.
        assert!(!put_text(&mut b, "abcdeéé"));
        assert_eq!(text(&b), "abcdeé");
        assert!(put_text(&mut b, ""));
        assert_eq!(text(&b), "");
    }

    #[test]
    fn ops_round_trip_and_unknown_ones_are_none() {
        for op in [
            ParamOp::Get,
            ParamOp::Prepare,
            ParamOp::Commit,
            ParamOp::Abort,
        ] {
            assert_eq!(ParamOp::from_u32(op as u32), Some(op));
        }
        assert_eq!(ParamOp::from_u32(0), None);
        assert_eq!(ParamOp::from_u32(99), None);
    }
}
