//! Goal events: the publish-subscribe service `arm/motion`, on which the estimator announces
//! what happens to the run's goals (accepted, refused with the reason, declined, started,
//! preempted, succeeded, missed, aborted). The recorder writes it into `run.mcap`
//! (`/arm/motion`), `arm-top` shows the active goal from it, `arm-move status` reads it.
//! Goals themselves travel as live changes of `motion.goal` on `arm/params` (see
//! [`crate::params`]), so that both stages switch to a new goal at the same cycle.

use iceoryx2::node::Node;
use iceoryx2::prelude::{ServiceName, ZeroCopySend};
use iceoryx2::service::port_factory::publish_subscribe;

use crate::samples::SampleHeader;
use crate::services::{Ipc, ServiceOpenError, EVENT_BUFFER_SIZE};

/// Publish-subscribe service of the goal events.
pub const MOTION_SERVICE: &str = "arm/motion";

/// Bytes of an event's text (the goal, or the reason).
pub const MOTION_TEXT_LEN: usize = 1024;

/// Events a late subscriber (`arm-top`, `arm-move status`) still receives.
pub const MOTION_HISTORY: usize = 16;

/// No goal, joint (in [`MotionEvent`]).
pub const NONE: u32 = u32::MAX;

/// What happened to a goal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum MotionEventKind {
    /// Validated and planned by both stages, committed for its cycle.
    Accepted = 1,
    /// Refused before anything changed (the reason in the text).
    Refused = 2,
    /// Committed, but the loop could not take it at its cycle (the reason in the text).
    Declined = 3,
    /// Its reference started.
    Started = 4,
    /// A later goal took over before it ended.
    Preempted = 5,
    /// Inside its goal tolerance within the goal time.
    Succeeded = 6,
    /// Not inside its goal tolerance by the end of the goal time.
    GoalToleranceMissed = 7,
    /// A joint left its path tolerance; the arm holds where it was, under control.
    Aborted = 8,
}

impl MotionEventKind {
    /// Every kind.
    pub const ALL: [Self; 8] = [
        Self::Accepted,
        Self::Refused,
        Self::Declined,
        Self::Started,
        Self::Preempted,
        Self::Succeeded,
        Self::GoalToleranceMissed,
        Self::Aborted,
    ];

    /// The kind of an event's `kind` field (`None`: a value this build does not know).
    pub fn from_u32(v: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|k| *k as u32 == v)
    }

    /// Its name in logs, `run.mcap` and `summary.json`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Accepted => "accepted",
            Self::Refused => "refused",
            Self::Declined => "declined",
            Self::Started => "started",
            Self::Preempted => "preempted",
            Self::Succeeded => "succeeded",
            Self::GoalToleranceMissed => "goal_tolerance_missed",
            Self::Aborted => "aborted",
        }
    }
}

/// One goal event on `arm/motion`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("arm::MotionEvent@v6")]
#[repr(C)]
pub struct MotionEvent {
    /// `seq` = the cycle it happened at (for a refusal, the loop's cycle then; for an
    /// acceptance, the cycle the goal takes effect at), `param_epoch` = the live change's
    /// epoch for `accepted` and `declined` (else 0).
    pub header: SampleHeader,
    /// Plant time of that cycle \[s\].
    pub sim_time_s: f64,
    /// A [`MotionEventKind`] as `u32`.
    pub kind: u32,
    /// The goal's number in the run ([`NONE`] for a refusal).
    pub goal: u32,
    /// The joint concerned (0-based), or [`NONE`].
    pub joint: u32,
    /// Explicit padding; 0.
    pub _pad: u32,
    /// How far that joint was off \[rad\] (0 when no joint is concerned).
    pub error_rad: f64,
    /// When the goal's reference starts \[s\] (0 when unknown).
    pub start_s: f64,
    /// When it reaches the goal \[s\] (0 when unknown).
    pub end_s: f64,
    /// The goal (its text form) or, refused or declined, the reason.
    pub text: [u8; MOTION_TEXT_LEN],
}

impl Default for MotionEvent {
    fn default() -> Self {
        Self {
            header: SampleHeader::default(),
            sim_time_s: 0.0,
            kind: 0,
            goal: NONE,
            joint: NONE,
            _pad: 0,
            error_rad: 0.0,
            start_s: 0.0,
            end_s: 0.0,
            text: [0; MOTION_TEXT_LEN],
        }
    }
}

/// Port factory of `arm/motion`.
pub type MotionService = publish_subscribe::PortFactory<Ipc, MotionEvent, ()>;

/// Opens (or creates) `arm/motion`: one publisher (the estimator), a history of
/// [`MOTION_HISTORY`] events for late subscribers, queues of [`EVENT_BUFFER_SIZE`].
pub fn open_motion_service(node: &Node<Ipc>) -> Result<MotionService, ServiceOpenError> {
    let name =
        ServiceName::new(MOTION_SERVICE).map_err(|source| ServiceOpenError::InvalidName {
            service: MOTION_SERVICE,
            source,
        })?;
    node.service_builder(&name)
        .publish_subscribe::<MotionEvent>()
        .history_size(MOTION_HISTORY)
        .subscriber_max_buffer_size(EVENT_BUFFER_SIZE)
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(true)
        .max_publishers(1)
        .max_subscribers(4)
        .max_nodes(16)
        .open_or_create()
        .map_err(|e| ServiceOpenError::Params {
            service: MOTION_SERVICE,
            reason: format!("{e:?}"),
        })
}

// Layout pins, as for the samples.
const _: () = {
    use core::mem::{offset_of, size_of};
    assert!(offset_of!(MotionEvent, sim_time_s) == 24);
    assert!(offset_of!(MotionEvent, kind) == 32);
    assert!(offset_of!(MotionEvent, error_rad) == 48);
    assert!(offset_of!(MotionEvent, text) == 72);
    assert!(size_of::<MotionEvent>() == 72 + MOTION_TEXT_LEN);
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_reads_back_and_an_unknown_one_is_none() {
        for k in MotionEventKind::ALL {
            assert_eq!(MotionEventKind::from_u32(k as u32), Some(k));
        }
        assert_eq!(MotionEventKind::from_u32(0), None);
        assert_eq!(MotionEventKind::from_u32(99), None);
    }
}
