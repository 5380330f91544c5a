//! Service names, their QoS, and the `open_*` helpers: the only place that spells a service
//! name or sets a QoS value.
//!
//! iceoryx2 fixes a service's QoS when the first process creates it, and every later opener
//! must ask for something compatible, otherwise the open fails
//! (`DoesNotSupportRequestedMinBufferSize`, `IncompatibleOverflowBehavior`, ...). Routing every
//! open through [`open_sample_service`] / [`open_wake_service`] makes all processes ask for the
//! same thing, whichever starts first.
//!
//! Each sample type has two services:
//! - a publish-subscribe service carrying the samples (`arm/sensor`, `arm/estimate`,
//!   `arm/command`), and
//! - an event service (`arm/sensor/wake`, ...) on which the publisher notifies after each
//!   send, so a subscriber can sleep in the kernel instead of spinning.
//!
//! A peer built against another contract version uses another type name (`@v7` against `@v6`) and gets
//! [`ServiceOpenError::ContractMismatch`] at open, whose text says so.

use core::fmt::Debug;

use iceoryx2::node::Node;
use iceoryx2::prelude::{ServiceName, ZeroCopySend};
use iceoryx2::service::builder::event::{EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::ipc;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use iceoryx2::service::service_name::ServiceNameError;

use crate::samples::{SampleHeader, SensorSample, StateEstimate, TorqueCommand, CONTRACT_VERSION};
use crate::MAX_LINKS;

/// The iceoryx2 service flavour every arm process uses: inter-process, single-threaded ports.
pub type Ipc = ipc::Service;

/// Port factory of a sample (publish-subscribe) service carrying `T`.
pub type SampleService<T> = publish_subscribe::PortFactory<Ipc, T, ()>;

/// Port factory of a wake-up (event) service.
pub type WakeService = event::PortFactory<Ipc>;

/// Sensor samples, driver → estimator (and loggers).
pub const SENSOR_SERVICE: &str = "arm/sensor";
/// State estimates, estimator → controller (and loggers).
pub const ESTIMATE_SERVICE: &str = "arm/estimate";
/// Torque commands, controller → driver (and loggers).
pub const COMMAND_SERVICE: &str = "arm/command";
/// Wake-up events sent after every sensor sample.
pub const SENSOR_WAKE_SERVICE: &str = "arm/sensor/wake";
/// Wake-up events sent after every state estimate.
pub const ESTIMATE_WAKE_SERVICE: &str = "arm/estimate/wake";
/// Wake-up events sent after every torque command.
pub const COMMAND_WAKE_SERVICE: &str = "arm/command/wake";

/// QoS of a sample (publish-subscribe) service. See [`SAMPLE_QOS`] for the values and why.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleQos {
    /// Samples a late-joining subscriber receives from the past.
    pub history_size: usize,
    /// Samples a subscriber's queue holds before the oldest is overwritten.
    pub subscriber_max_buffer_size: usize,
    /// Samples a subscriber may hold at once.
    pub subscriber_max_borrowed_samples: usize,
    /// Overwrite the oldest queued sample instead of blocking the publisher when full.
    pub enable_safe_overflow: bool,
    /// Publishers allowed on the service.
    pub max_publishers: usize,
    /// Subscribers allowed on the service.
    pub max_subscribers: usize,
    /// Nodes (processes) allowed to open the service.
    pub max_nodes: usize,
}

/// QoS of every sample service.
///
/// - `history_size` 0: a late joiner must not act on an old tick (a restarted controller would
///   otherwise answer a sample the plant has long moved past).
/// - `subscriber_max_buffer_size` 1024 with safe overflow: the largest queue a subscriber may
///   ask for. The loop's own subscribers ask for [`STAGE_BUFFER_SIZE`]; the recorder asks for
///   [`RECORDER_BUFFER_SIZE`], so that a second without CPU time (the host pausing its vCPU)
///   loses nothing at 1 kHz. The publisher never blocks on a full queue: the real-time side
///   never waits on a reader.
/// - one publisher: exactly one process drives each signal; a second controller commanding the
///   same arm is a fault, and iceoryx2 refuses it at `publisher_builder().create()`.
/// - four subscribers and eight nodes: the loop's subscriber, the recorder and two tools.
pub const SAMPLE_QOS: SampleQos = SampleQos {
    history_size: 0,
    subscriber_max_buffer_size: 1024,
    subscriber_max_borrowed_samples: 2,
    enable_safe_overflow: true,
    max_publishers: 1,
    max_subscribers: 4,
    max_nodes: 8,
};

/// Queue of the loop's own subscribers (estimator, controller, driver, checker). In lockstep
/// each stage answers before the next sample exists, so at most one sample is in flight; 16
/// absorbs start-up bursts. A stage that falls further behind drops the oldest samples
/// instead of answering a backlog the plant has moved past.
pub const STAGE_BUFFER_SIZE: usize = 16;

/// Queue of the recorder's subscribers: one second of samples at 1 kHz.
pub const RECORDER_BUFFER_SIZE: usize = SAMPLE_QOS.subscriber_max_buffer_size;

/// Queue of a subscriber to an event service (`arm/params/changes`, `arm/motion`): events
/// come a few per live change or goal, and the recorder drains them with the samples, at
/// least once per sixteenth of this at the rate they have come (`arm_record::pace`).
pub const EVENT_BUFFER_SIZE: usize = 64;

/// Port name of a subscriber that only looks on (the recorder, a monitor) and never answers.
/// The driver starts its loop once a subscriber *without* this name (the estimator, or a
/// driver checker) is connected: an onlooker that subscribed first must not make it send
/// sample 0 before the estimator can receive it. Unnamed subscribers count as the loop's.
pub const ONLOOKER_PORT: &str = "onlooker";

/// QoS of a wake-up (event) service. See [`WAKE_QOS`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WakeQos {
    /// Notifiers allowed (the sample's single publisher).
    pub max_notifiers: usize,
    /// Listeners allowed (one per subscriber).
    pub max_listeners: usize,
    /// Nodes (processes) allowed to open the service.
    pub max_nodes: usize,
}

/// QoS of every wake-up service: mirrors [`SAMPLE_QOS`] (one notifier = the publisher, one
/// listener per subscriber). Notifier created/dropped/dead events and deadlines are disabled
/// explicitly so that an iceoryx2 config file cannot make peers disagree, and so that a
/// listener wakes only for samples.
pub const WAKE_QOS: WakeQos = WakeQos {
    max_notifiers: 1,
    max_listeners: 4,
    max_nodes: 8,
};

/// A sample type of the wire contract: ties the type to its services and its header.
pub trait Contract: ZeroCopySend + Debug + Copy + Default + Send + 'static {
    /// Name of the publish-subscribe service carrying this type.
    const SERVICE: &'static str;
    /// Name of the event service notified after each sample.
    const WAKE_SERVICE: &'static str;
    /// The versioned iceoryx2 type name (same string as the `#[type_name]` attribute).
    const TYPE_NAME: &'static str;
    /// The sample's header.
    fn header(&self) -> &SampleHeader;
    /// The sample's header, mutable.
    fn header_mut(&mut self) -> &mut SampleHeader;
    /// Plant time `t_k` of the tick it belongs to \[s\].
    fn sim_time_s(&self) -> f64;
}

macro_rules! impl_contract {
    ($t:ty, $service:expr, $wake:expr, $type_name:literal) => {
        impl Contract for $t {
            const SERVICE: &'static str = $service;
            const WAKE_SERVICE: &'static str = $wake;
            const TYPE_NAME: &'static str = $type_name;
            fn header(&self) -> &SampleHeader {
                &self.header
            }
            fn header_mut(&mut self) -> &mut SampleHeader {
                &mut self.header
            }
            fn sim_time_s(&self) -> f64 {
                self.sim_time_s
            }
        }
    };
}

impl_contract!(
    SensorSample,
    SENSOR_SERVICE,
    SENSOR_WAKE_SERVICE,
    "arm::SensorSample@v6"
);
impl_contract!(
    StateEstimate,
    ESTIMATE_SERVICE,
    ESTIMATE_WAKE_SERVICE,
    "arm::StateEstimate@v6"
);
impl_contract!(
    TorqueCommand,
    COMMAND_SERVICE,
    COMMAND_WAKE_SERVICE,
    "arm::TorqueCommand@v6"
);

/// Failure to open (or create) one of the contract's services.
#[derive(Debug, thiserror::Error)]
pub enum ServiceOpenError {
    /// The service exists with another payload type: the peer was built against another
    /// contract version (or another type altogether).
    #[error(
        "{service}: peer speaks a different contract version (expected {expected}); \
         rebuild all arm processes from the same commit"
    )]
    ContractMismatch {
        /// Service name.
        service: &'static str,
        /// The type name this process expects, e.g. `arm::SensorSample@v6`.
        expected: &'static str,
    },
    /// The service exists with a QoS this process does not accept, i.e. it was created by a
    /// process that did not use `shared_types::services` (or another version of it).
    #[error(
        "{service}: existing service has an incompatible QoS ({reason}); it was created by a \
         process built from another version; stop it or use another --domain"
    )]
    QosMismatch {
        /// Service name.
        service: &'static str,
        /// iceoryx2's reason, e.g. `DoesNotSupportRequestedMinBufferSize`.
        reason: &'static str,
    },
    /// Opening or creating the publish-subscribe service failed for another reason.
    #[error("{service}: cannot open or create the sample service: {source:?}")]
    Sample {
        /// Service name.
        service: &'static str,
        /// iceoryx2's error.
        source: PublishSubscribeOpenOrCreateError,
    },
    /// Opening or creating the event service failed for another reason.
    #[error("{service}: cannot open or create the wake-up service: {source:?}")]
    Wake {
        /// Service name.
        service: &'static str,
        /// iceoryx2's error.
        source: EventOpenOrCreateError,
    },
    /// Opening or creating a live-parameter service failed.
    #[error("{service}: cannot open or create the parameter service: {reason}")]
    Params {
        /// Service name.
        service: &'static str,
        /// iceoryx2's error.
        reason: String,
    },
    /// The service name is not a valid iceoryx2 service name (a bug in this file).
    #[error("{service}: invalid service name: {source:?}")]
    InvalidName {
        /// Service name.
        service: &'static str,
        /// iceoryx2's error.
        source: ServiceNameError,
    },
}

impl ServiceOpenError {
    /// True if the peer speaks another contract version.
    pub fn is_contract_mismatch(&self) -> bool {
        matches!(self, Self::ContractMismatch { .. })
    }
}

fn service_name(service: &'static str) -> Result<ServiceName, ServiceOpenError> {
    ServiceName::new(service).map_err(|source| ServiceOpenError::InvalidName { service, source })
}

/// Maps iceoryx2's open-or-create error to ours, picking out the contract mismatch.
fn map_sample_error(
    service: &'static str,
    expected: &'static str,
    e: PublishSubscribeOpenOrCreateError,
) -> ServiceOpenError {
    use PublishSubscribeOpenError as O;
    match e {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(o) => match o {
            O::IncompatibleTypes => ServiceOpenError::ContractMismatch { service, expected },
            O::DoesNotSupportRequestedMinBufferSize => {
                qos(service, "DoesNotSupportRequestedMinBufferSize")
            }
            O::DoesNotSupportRequestedMinHistorySize => {
                qos(service, "DoesNotSupportRequestedMinHistorySize")
            }
            O::DoesNotSupportRequestedMinSubscriberBorrowedSamples => qos(
                service,
                "DoesNotSupportRequestedMinSubscriberBorrowedSamples",
            ),
            O::DoesNotSupportRequestedAmountOfPublishers => {
                qos(service, "DoesNotSupportRequestedAmountOfPublishers")
            }
            O::DoesNotSupportRequestedAmountOfSubscribers => {
                qos(service, "DoesNotSupportRequestedAmountOfSubscribers")
            }
            O::DoesNotSupportRequestedAmountOfNodes => {
                qos(service, "DoesNotSupportRequestedAmountOfNodes")
            }
            O::IncompatibleOverflowBehavior => qos(service, "IncompatibleOverflowBehavior"),
            other => ServiceOpenError::Sample {
                service,
                source: PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(other),
            },
        },
        // Only `IncompatibleTypes` means "other type"; the create-side `*TypeDefinition`
        // variants concern flatbuffer schemas, which this contract does not use.
        other => ServiceOpenError::Sample {
            service,
            source: other,
        },
    }
}

fn qos(service: &'static str, reason: &'static str) -> ServiceOpenError {
    ServiceOpenError::QosMismatch { service, reason }
}

fn map_wake_error(service: &'static str, e: EventOpenOrCreateError) -> ServiceOpenError {
    use EventOpenError as O;
    match e {
        EventOpenOrCreateError::EventOpenError(o) => match o {
            O::DoesNotSupportRequestedAmountOfNotifiers => {
                qos(service, "DoesNotSupportRequestedAmountOfNotifiers")
            }
            O::DoesNotSupportRequestedAmountOfListeners => {
                qos(service, "DoesNotSupportRequestedAmountOfListeners")
            }
            O::DoesNotSupportRequestedAmountOfNodes => {
                qos(service, "DoesNotSupportRequestedAmountOfNodes")
            }
            O::IncompatibleDeadline => qos(service, "IncompatibleDeadline"),
            O::IncompatibleNotifierCreatedEvent => qos(service, "IncompatibleNotifierCreatedEvent"),
            O::IncompatibleNotifierDroppedEvent => qos(service, "IncompatibleNotifierDroppedEvent"),
            O::IncompatibleNotifierDeadEvent => qos(service, "IncompatibleNotifierDeadEvent"),
            other => ServiceOpenError::Wake {
                service,
                source: EventOpenOrCreateError::EventOpenError(other),
            },
        },
        other => ServiceOpenError::Wake {
            service,
            source: other,
        },
    }
}

/// Opens (or creates) the publish-subscribe service of `T` with [`SAMPLE_QOS`].
pub fn open_sample_service<T: Contract>(
    node: &Node<Ipc>,
) -> Result<SampleService<T>, ServiceOpenError> {
    open_sample_service_named::<T>(node, T::SERVICE, T::TYPE_NAME)
}

/// Opens `T`'s sample service under another name (a stage of a `--topology` beyond the
/// default loop publishes `StateEstimate` on its own service, say). Same QoS.
pub fn open_sample_service_at<T: Contract>(
    node: &Node<Ipc>,
    service: &'static str,
) -> Result<SampleService<T>, ServiceOpenError> {
    open_sample_service_named::<T>(node, service, T::TYPE_NAME)
}

/// Opens `service` as a sample service of payload `T`; `expected` names `T` in errors.
/// Separate from [`open_sample_service`] only so tests can open a service name with a type
/// of another contract version.
pub(crate) fn open_sample_service_named<T: ZeroCopySend + Debug + 'static>(
    node: &Node<Ipc>,
    service: &'static str,
    expected: &'static str,
) -> Result<SampleService<T>, ServiceOpenError> {
    let q = SAMPLE_QOS;
    node.service_builder(&service_name(service)?)
        .publish_subscribe::<T>()
        .history_size(q.history_size)
        .subscriber_max_buffer_size(q.subscriber_max_buffer_size)
        .subscriber_max_borrowed_samples(q.subscriber_max_borrowed_samples)
        .enable_safe_overflow(q.enable_safe_overflow)
        .max_publishers(q.max_publishers)
        .max_subscribers(q.max_subscribers)
        .max_nodes(q.max_nodes)
        .open_or_create()
        .map_err(|e| map_sample_error(service, expected, e))
}

/// Opens (or creates) the wake-up event service of `T` with [`WAKE_QOS`].
pub fn open_wake_service<T: Contract>(node: &Node<Ipc>) -> Result<WakeService, ServiceOpenError> {
    open_wake_service_at(node, T::WAKE_SERVICE)
}

/// Opens the wake-up (event) service named `service`, with the QoS every wake service has.
pub fn open_wake_service_at(
    node: &Node<Ipc>,
    service: &'static str,
) -> Result<WakeService, ServiceOpenError> {
    let q = WAKE_QOS;
    node.service_builder(&service_name(service)?)
        .event()
        .max_notifiers(q.max_notifiers)
        .max_listeners(q.max_listeners)
        .max_nodes(q.max_nodes)
        .disable_deadline()
        .disable_notifier_created_event()
        .disable_notifier_dropped_event()
        .disable_notifier_dead_event()
        .open_or_create()
        .map_err(|e| map_wake_error(service, e))
}

/// Opens `arm/sensor`.
pub fn sensor_service(node: &Node<Ipc>) -> Result<SampleService<SensorSample>, ServiceOpenError> {
    open_sample_service::<SensorSample>(node)
}

/// Opens `arm/estimate`.
pub fn estimate_service(
    node: &Node<Ipc>,
) -> Result<SampleService<StateEstimate>, ServiceOpenError> {
    open_sample_service::<StateEstimate>(node)
}

/// Opens `arm/command`.
pub fn command_service(node: &Node<Ipc>) -> Result<SampleService<TorqueCommand>, ServiceOpenError> {
    open_sample_service::<TorqueCommand>(node)
}

/// Opens `arm/sensor/wake`.
pub fn sensor_wake_service(node: &Node<Ipc>) -> Result<WakeService, ServiceOpenError> {
    open_wake_service::<SensorSample>(node)
}

/// Opens `arm/estimate/wake`.
pub fn estimate_wake_service(node: &Node<Ipc>) -> Result<WakeService, ServiceOpenError> {
    open_wake_service::<StateEstimate>(node)
}

/// Opens `arm/command/wake`.
pub fn command_wake_service(node: &Node<Ipc>) -> Result<WakeService, ServiceOpenError> {
    open_wake_service::<TorqueCommand>(node)
}

/// A received header that this process must not interpret.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ContractError {
    /// The writer speaks another contract version. The type name check at open catches this
    /// normally; this catches a writer that reused a type name without bumping it.
    #[error(
        "sample speaks contract v{found}, this process speaks v{expected}; rebuild all arm \
         processes from the same commit"
    )]
    VersionMismatch {
        /// [`CONTRACT_VERSION`] of this process.
        expected: u32,
        /// `contract_version` in the sample.
        found: u32,
    },
    /// The writer is configured for another number of links.
    #[error("sample has n_links = {found}, this process is configured for {expected}; use the same --config everywhere")]
    LinkCountMismatch {
        /// Links this process is configured for.
        expected: usize,
        /// `n_links` in the sample.
        found: u32,
    },
    /// This process is configured for more links than a sample can carry.
    #[error("configured n_links = {n_links} is outside 1..={MAX_LINKS}")]
    InvalidLinkCount {
        /// Links this process is configured for.
        n_links: usize,
    },
}

/// Checks that a received header speaks this contract version and describes `n_links` links.
pub fn check_header(h: &SampleHeader, n_links: usize) -> Result<(), ContractError> {
    if n_links == 0 || n_links > MAX_LINKS {
        return Err(ContractError::InvalidLinkCount { n_links });
    }
    if h.contract_version != CONTRACT_VERSION {
        return Err(ContractError::VersionMismatch {
            expected: CONTRACT_VERSION,
            found: h.contract_version,
        });
    }
    if h.n_links as usize != n_links {
        return Err(ContractError::LinkCountMismatch {
            expected: n_links,
            found: h.n_links,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::sync::atomic::{AtomicU32, Ordering};
    use iceoryx2::config::Config;
    use iceoryx2::prelude::{NodeBuilder, PortFactory};

    /// A node in a domain of its own, so tests never see each other's services. On drop it
    /// also deletes the domain's 16-byte node counter in /dev/shm, which iceoryx2 0.10 keeps
    /// for the domain's lifetime and never removes.
    struct IsolatedNode {
        node: Option<Node<Ipc>>,
        prefix: String,
    }

    impl core::ops::Deref for IsolatedNode {
        type Target = Node<Ipc>;
        fn deref(&self) -> &Node<Ipc> {
            self.node.as_ref().unwrap()
        }
    }

    impl Drop for IsolatedNode {
        fn drop(&mut self) {
            drop(self.node.take());
            if let Ok(entries) = std::fs::read_dir("/dev/shm") {
                for e in entries.flatten() {
                    let name = e.file_name().to_string_lossy().into_owned();
                    if name.starts_with(&self.prefix) && name.ends_with(".global_mgmt") {
                        let _ = std::fs::remove_file(e.path());
                    }
                }
            }
        }
    }

    fn isolated_node() -> IsolatedNode {
        static N: AtomicU32 = AtomicU32::new(0);
        let prefix = format!(
            "armtypes-test-{}-{}.",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        );
        // Built-in defaults: no config-file lookup (and no warning about a missing one).
        let mut config = Config::default();
        config.global.prefix = prefix.as_str().try_into().unwrap();
        let node = NodeBuilder::new().config(&config).create::<Ipc>().unwrap();
        IsolatedNode {
            node: Some(node),
            prefix,
        }
    }

    /// What a peer built against the next contract version would send on `arm/sensor`.
    #[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
    #[type_name("arm::SensorSample@v7")]
    #[repr(C)]
    struct SensorSampleNext {
        header: SampleHeader,
        sim_time_s: f64,
        extra_field: f64,
    }

    #[test]
    fn every_sample_service_carries_the_versioned_type_name() {
        fn check<T: Contract>(node: &Node<Ipc>) {
            let service = open_sample_service::<T>(node).unwrap();
            let name = service
                .static_config()
                .message_type_details()
                .payload
                .type_name();
            assert!(*name == T::TYPE_NAME, "{name:?} != {}", T::TYPE_NAME);
            assert!(T::TYPE_NAME.ends_with(&format!("@v{CONTRACT_VERSION}")));
            assert_eq!(service.name().as_str(), T::SERVICE);
            open_wake_service::<T>(node).unwrap();
        }
        let node = isolated_node();
        check::<SensorSample>(&node);
        check::<StateEstimate>(&node);
        check::<TorqueCommand>(&node);
    }

    #[test]
    fn sample_service_has_the_documented_qos() {
        let node = isolated_node();
        let s = sensor_service(&node).unwrap();
        let c = s.static_config();
        assert_eq!(c.history_size(), SAMPLE_QOS.history_size);
        assert_eq!(
            c.subscriber_max_buffer_size(),
            SAMPLE_QOS.subscriber_max_buffer_size
        );
        assert!(c.has_safe_overflow());
        assert_eq!(c.max_publishers(), 1);
        assert_eq!(c.max_subscribers(), SAMPLE_QOS.max_subscribers);
        assert_eq!(c.max_nodes(), SAMPLE_QOS.max_nodes);
    }

    #[test]
    fn next_version_peer_opening_this_service_is_refused_with_a_contract_version_message() {
        let node = isolated_node();
        let _ours = sensor_service(&node).unwrap();

        let err = open_sample_service_named::<SensorSampleNext>(
            &node,
            SENSOR_SERVICE,
            "arm::SensorSample@v7",
        )
        .map(|_| ())
        .unwrap_err();
        assert!(err.is_contract_mismatch(), "{err:?}");
        let text = err.to_string();
        assert!(text.contains("contract version"), "{text}");
        assert!(text.contains("expected arm::SensorSample@v7"), "{text}");
        assert!(text.contains(SENSOR_SERVICE), "{text}");
    }

    #[test]
    fn process_opening_a_next_version_service_is_refused_with_a_contract_version_message() {
        let node = isolated_node();
        let _next = open_sample_service_named::<SensorSampleNext>(
            &node,
            SENSOR_SERVICE,
            "arm::SensorSample@v7",
        )
        .unwrap();

        let err = sensor_service(&node).map(|_| ()).unwrap_err();
        assert!(err.is_contract_mismatch(), "{err:?}");
        let text = err.to_string();
        assert!(
            text.contains(
                "peer speaks a different contract version (expected arm::SensorSample@v6)"
            ),
            "{text}"
        );
    }

    #[test]
    fn same_size_type_with_another_version_name_is_still_refused() {
        // Only the type name differs: proves the check is on the name, not just the layout.
        #[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
        #[type_name("arm::TorqueCommand@v7")]
        #[repr(C)]
        struct SameLayoutNext(TorqueCommand);
        assert_eq!(
            core::mem::size_of::<SameLayoutNext>(),
            core::mem::size_of::<TorqueCommand>()
        );

        let node = isolated_node();
        let _v1 = command_service(&node).unwrap();
        let err = open_sample_service_named::<SameLayoutNext>(
            &node,
            COMMAND_SERVICE,
            "arm::TorqueCommand@v7",
        )
        .map(|_| ())
        .unwrap_err();
        assert!(err.is_contract_mismatch(), "{err:?}");
    }

    #[test]
    fn service_created_with_another_qos_is_refused_as_qos_mismatch() {
        let node = isolated_node();
        let _foreign = node
            .service_builder(&ServiceName::new(SENSOR_SERVICE).unwrap())
            .publish_subscribe::<SensorSample>()
            .subscriber_max_buffer_size(2)
            .max_publishers(1)
            .create()
            .unwrap();
        let err = sensor_service(&node).map(|_| ()).unwrap_err();
        assert!(
            matches!(err, ServiceOpenError::QosMismatch { .. }),
            "{err:?}"
        );
    }

    #[test]
    fn check_header_accepts_matching_header() {
        assert_eq!(check_header(&SampleHeader::new(2, 5), 2), Ok(()));
    }

    #[test]
    fn check_header_refuses_other_contract_version_naming_both() {
        let mut h = SampleHeader::new(2, 5);
        h.contract_version = CONTRACT_VERSION + 1;
        let err = check_header(&h, 2).unwrap_err();
        assert_eq!(
            err,
            ContractError::VersionMismatch {
                expected: CONTRACT_VERSION,
                found: CONTRACT_VERSION + 1
            }
        );
        let text = err.to_string();
        assert!(
            text.contains(&format!("v{}", CONTRACT_VERSION + 1)),
            "{text}"
        );
        assert!(text.contains(&format!("v{CONTRACT_VERSION}")), "{text}");
    }

    #[test]
    fn check_header_refuses_other_link_count() {
        let err = check_header(&SampleHeader::new(3, 5), 2).unwrap_err();
        assert_eq!(
            err,
            ContractError::LinkCountMismatch {
                expected: 2,
                found: 3
            }
        );
        assert!(err.to_string().contains("n_links = 3"));
    }

    #[test]
    fn check_header_refuses_impossible_configured_link_count() {
        let h = SampleHeader::new(17, 0);
        assert_eq!(
            check_header(&h, MAX_LINKS + 1),
            Err(ContractError::InvalidLinkCount { n_links: 17 })
        );
        assert!(check_header(&SampleHeader::new(0, 0), 0).is_err());
    }
}
