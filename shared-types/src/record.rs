//! The recorder's progress: the publish-subscribe service `arm/record/progress`, on which
//! `arm-record` says through which cycle it has taken every sample channel's samples out of
//! its queues. A lockstep driver reads it so that it never publishes faster than the recorder
//! records (back-pressure): a lockstep loop has no deadline, and a recorder whose core
//! pauses would otherwise lose the samples its queues cannot hold. A real-time driver never
//! reads it: the loop does not wait on an onlooker.

use iceoryx2::node::Node;
use iceoryx2::prelude::{ServiceName, ZeroCopySend};
use iceoryx2::service::port_factory::publish_subscribe;

use crate::samples::SampleHeader;
use crate::services::{Ipc, ServiceOpenError, RECORDER_BUFFER_SIZE};

/// Publish-subscribe service of the recorder's progress.
pub const RECORD_PROGRESS_SERVICE: &str = "arm/record/progress";

/// How far a lockstep driver may run ahead of the recorder's progress [cycles]: half the
/// recorder's queue, so the other half absorbs the samples in flight while the driver reads
/// a progress that is already behind.
pub const RECORDER_LEAD: u64 = (RECORDER_BUFFER_SIZE / 2) as u64;

/// The recorder's progress on `arm/record/progress`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("arm::RecordProgress@v6")]
#[repr(C)]
pub struct RecordProgress {
    /// `seq` = the last cycle whose samples every sample channel has delivered to the
    /// recorder (recorded, or counted absent); `contract_version` as for every sample.
    pub header: SampleHeader,
}

/// Port factory of `arm/record/progress`.
pub type RecordProgressService = publish_subscribe::PortFactory<Ipc, RecordProgress, ()>;

/// Opens (or creates) `arm/record/progress`: one publisher (the recorder), the latest
/// progress only (a history and a queue of one, overwritten), one reader per driver and
/// tool.
pub fn open_record_progress_service(
    node: &Node<Ipc>,
) -> Result<RecordProgressService, ServiceOpenError> {
    let name = ServiceName::new(RECORD_PROGRESS_SERVICE).map_err(|source| {
        ServiceOpenError::InvalidName {
            service: RECORD_PROGRESS_SERVICE,
            source,
        }
    })?;
    node.service_builder(&name)
        .publish_subscribe::<RecordProgress>()
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
        .enable_safe_overflow(true)
        .max_publishers(1)
        .max_subscribers(2)
        .max_nodes(8)
        .open_or_create()
        .map_err(|e| ServiceOpenError::Params {
            service: RECORD_PROGRESS_SERVICE,
            reason: format!("{e:?}"),
        })
}

// Layout pin, as for the samples.
const _: () = assert!(core::mem::size_of::<RecordProgress>() == 24);
