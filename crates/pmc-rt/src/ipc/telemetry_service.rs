//! Telemetry over iceoryx2 publish-subscribe, `pmc/<cell>/telemetry`: one
//! [`TelemetrySample`] per executor cycle, from [`TelemetryPublisher`] (the executor's
//! non-real-time telemetry thread) to any number of [`TelemetrySubscriber`]s (monitor,
//! recorders) that come and go.
//!
//! The service overflows safely: a subscriber whose buffer is full loses its oldest sample to
//! the newest, and the publisher never waits for anyone. docs/ipc.md, "Telemetry".

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::port::{LoanError, SendError};
use iceoryx2::prelude::{BackpressureStrategy, Node, ZeroCopySend};
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use super::node::{
    CellNameError, IpcCleanup, NodeOpenError, PmcService, open_node, service_name,
    telemetry_service_name,
};
use pmc_proto::telemetry::{TELEMETRY_SCHEMA_VERSION, TelemetrySample};

use crate::rt::{TelemetrySink, TelemetrySinkError};

/// Node name of the executor's telemetry publisher.
pub(crate) const PUBLISHER_NODE: &str = "pmc-telemetry";
/// Node name of a telemetry subscriber.
pub(crate) const SUBSCRIBER_NODE: &str = "pmc-monitor";

/// Samples each subscriber's buffer holds: 1.024 s at a 1 ms period, 2 s at 2 ms.
pub const TELEMETRY_BUFFER_SAMPLES: usize = 1024;

/// Subscribers the service admits at once.
pub const TELEMETRY_MAX_SUBSCRIBERS: usize = 8;

type Factory = PubSubFactory<PmcService, TelemetryPayload, ()>;

/// A [`TelemetrySample`] as iceoryx2 carries it. The sample's layout is pmc-proto's, which knows
/// nothing of iceoryx2; this wrapper adds the `ZeroCopySend` marker, with the same bytes.
#[repr(transparent)]
#[derive(Debug, Clone, Copy)]
struct TelemetryPayload(TelemetrySample);

// SAFETY: `TelemetrySample` is `#[repr(C)]` plain old data (integers, floats and fixed arrays
// of them, no pointers or references, no padding: the layout assertions below), so it is valid
// to send between processes through shared memory, which is what `ZeroCopySend` requires; the
// wrapper is `#[repr(transparent)]` over it.
unsafe impl ZeroCopySend for TelemetryPayload {
    // SAFETY: the name iceoryx2 compares when a port opens the service, unique to this type:
    // stable across module and crate moves and spellable by readers in other languages
    // (docs/ipc.md).
    unsafe fn type_name() -> &'static str {
        "pmc::TelemetrySample"
    }
}

// The layout docs/ipc.md documents (the struct is `#[repr(C)]` without implicit padding).
const _: () = {
    use std::mem::{align_of, offset_of, size_of};
    assert!(size_of::<TelemetrySample>() == 368 && align_of::<TelemetrySample>() == 8);
    assert!(offset_of!(TelemetrySample, tick) == 8);
    assert!(offset_of!(TelemetrySample, psi_set_rad) == 40);
    assert!(offset_of!(TelemetrySample, deadline_misses) == 264);
    assert!(offset_of!(TelemetrySample, drive_state) == 320);
    assert!(offset_of!(TelemetrySample, frequency_hz) == 336);
    assert!(offset_of!(TelemetrySample, path_state) == 329);
    assert!(offset_of!(TelemetrySample, table_kind) == 330);
    assert!(offset_of!(TelemetrySample, speed_rate) == 344);
    assert!(offset_of!(TelemetrySample, speed_override) == 352);
    assert!(offset_of!(TelemetrySample, path_s) == 360);
    assert!(size_of::<TelemetryPayload>() == size_of::<TelemetrySample>());
};

/// Error of [`TelemetryPublisher::open`] and [`TelemetrySubscriber::open`].
#[derive(Debug, thiserror::Error)]
pub enum TelemetryOpenError {
    /// The cell name cannot name a service.
    #[error(transparent)]
    CellName(#[from] CellNameError),
    /// No iceoryx2 node.
    #[error(transparent)]
    Node(#[from] NodeOpenError),
    /// The service cannot be created or opened.
    #[error("service {service}: cannot create or open it: {reason:?}")]
    Service {
        /// The service name.
        service: String,
        /// iceoryx2's reason.
        reason: PublishSubscribeOpenOrCreateError,
    },
    /// No publisher port; `ExceedsMaxSupportedPublishers` means another executor already
    /// publishes for this cell.
    #[error("service {service}: cannot create the publisher: {reason:?}")]
    Publisher {
        /// The service name.
        service: String,
        /// iceoryx2's reason.
        reason: PublisherCreateError,
    },
    /// No subscriber port; `ExceedsMaxSupportedSubscribers` means
    /// [`TELEMETRY_MAX_SUBSCRIBERS`] are connected.
    #[error("service {service}: cannot create a subscriber: {reason:?}")]
    Subscriber {
        /// The service name.
        service: String,
        /// iceoryx2's reason.
        reason: SubscriberCreateError,
    },
}

/// Error of [`TelemetryPublisher::publish`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum TelemetryPublishError {
    /// No sample could be loaned (cannot happen while subscribers hold at most their borrow
    /// limit; reported, never waited for).
    #[error("cannot loan a telemetry sample: {0:?}")]
    Loan(LoanError),
    /// The sample could not be delivered.
    #[error("cannot send a telemetry sample: {0:?}")]
    Send(SendError),
}

/// The service, identical on both sides so either may create it.
fn open_service(
    node: &Node<PmcService>,
    service: &str,
    cell: &str,
) -> Result<Factory, TelemetryOpenError> {
    let name = service_name(service).ok_or_else(|| CellNameError::Invalid {
        name: cell.to_string(),
    })?;
    node.service_builder(&name)
        .publish_subscribe::<TelemetryPayload>()
        .max_publishers(1)
        .max_subscribers(TELEMETRY_MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(TELEMETRY_BUFFER_SAMPLES)
        .subscriber_max_borrowed_samples(1)
        .history_size(0)
        // A full subscriber buffer drops its oldest sample: the publisher never blocks.
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|reason| TelemetryOpenError::Service {
            service: service.to_string(),
            reason,
        })
}

/// The executor's telemetry publisher. Not for the real-time thread: `loan` allocates on the
/// heap and the port takes a mutex (docs/ipc.md); the RT thread hands samples to the thread
/// that owns this through a lock-free queue.
pub struct TelemetryPublisher {
    // Field order is drop order: the port before the service and the node.
    publisher: Publisher<PmcService, TelemetryPayload, ()>,
    _factory: Factory,
    _node: Node<PmcService>,
    service: String,
    cleanup: IpcCleanup,
}

impl std::fmt::Debug for TelemetryPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TelemetryPublisher")
            .field("service", &self.service)
            .field("cleanup", &self.cleanup)
            .finish_non_exhaustive()
    }
}

impl TelemetryPublisher {
    /// Creates (or opens) `pmc/<cell>/telemetry` and its one publisher, after removing the
    /// stale resources of dead nodes.
    pub fn open(cell: &str) -> Result<Self, TelemetryOpenError> {
        let service = telemetry_service_name(cell)?;
        let (node, cleanup) = open_node(PUBLISHER_NODE)?;
        let factory = open_service(&node, &service, cell)?;
        let publisher = factory
            .publisher_builder()
            .max_loaned_samples(1)
            // Only consulted without safe overflow; set so that no configuration can block.
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|reason| TelemetryOpenError::Publisher {
                service: service.clone(),
                reason,
            })?;
        Ok(Self {
            publisher,
            _factory: factory,
            _node: node,
            service,
            cleanup,
        })
    }

    /// The service name, `pmc/<cell>/telemetry`.
    pub fn service_name(&self) -> &str {
        &self.service
    }

    /// What the removal of dead nodes at [`TelemetryPublisher::open`] found.
    pub fn cleanup(&self) -> IpcCleanup {
        self.cleanup
    }

    /// Publishes `sample` with its `schema_version` set to [`TELEMETRY_SCHEMA_VERSION`]:
    /// loans a slot in shared memory, writes the sample into it and sends it; returns the
    /// number of subscribers it reached (0 when none is connected). Never blocks.
    pub fn publish(&self, sample: &TelemetrySample) -> Result<usize, TelemetryPublishError> {
        let stamped = TelemetrySample {
            schema_version: TELEMETRY_SCHEMA_VERSION,
            ..*sample
        };
        self.publisher
            .loan_uninit()
            .map_err(TelemetryPublishError::Loan)?
            .write_payload(TelemetryPayload(stamped))
            .send()
            .map_err(TelemetryPublishError::Send)
    }
}

/// The executor's publisher thread drains the RT queue into this sink (`rt::drain_telemetry`).
impl TelemetrySink for TelemetryPublisher {
    fn publish(&mut self, sample: &TelemetrySample) -> Result<(), TelemetrySinkError> {
        TelemetryPublisher::publish(self, sample)
            .map(|_| ())
            .map_err(|e| TelemetrySinkError(e.to_string()))
    }
}

/// A telemetry subscriber: [`TelemetrySubscriber::try_recv`] returns the samples in order,
/// copied out of shared memory. A subscriber that reads more slowly than one sample per cycle
/// loses the oldest once [`TELEMETRY_BUFFER_SAMPLES`] wait; gaps show in `tick`.
pub struct TelemetrySubscriber {
    subscriber: Subscriber<PmcService, TelemetryPayload, ()>,
    _factory: Factory,
    _node: Node<PmcService>,
    service: String,
    cleanup: IpcCleanup,
    schema_mismatches: u64,
    receive_errors: u64,
}

impl std::fmt::Debug for TelemetrySubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TelemetrySubscriber")
            .field("service", &self.service)
            .field("schema_mismatches", &self.schema_mismatches)
            .field("receive_errors", &self.receive_errors)
            .finish_non_exhaustive()
    }
}

impl TelemetrySubscriber {
    /// Opens (or creates, when no executor runs yet) `pmc/<cell>/telemetry` and subscribes,
    /// after removing the stale resources of dead nodes. Receives what is published from now
    /// on (no history).
    pub fn open(cell: &str) -> Result<Self, TelemetryOpenError> {
        let service = telemetry_service_name(cell)?;
        let (node, cleanup) = open_node(SUBSCRIBER_NODE)?;
        let factory = open_service(&node, &service, cell)?;
        let subscriber = factory
            .subscriber_builder()
            .buffer_size(TELEMETRY_BUFFER_SAMPLES)
            .create()
            .map_err(|reason| TelemetryOpenError::Subscriber {
                service: service.clone(),
                reason,
            })?;
        Ok(Self {
            subscriber,
            _factory: factory,
            _node: node,
            service,
            cleanup,
            schema_mismatches: 0,
            receive_errors: 0,
        })
    }

    /// The service name, `pmc/<cell>/telemetry`.
    pub fn service_name(&self) -> &str {
        &self.service
    }

    /// What the removal of dead nodes at [`TelemetrySubscriber::open`] found.
    pub fn cleanup(&self) -> IpcCleanup {
        self.cleanup
    }

    /// The oldest sample not yet read, `None` when none waits. Samples of another
    /// [`TELEMETRY_SCHEMA_VERSION`] are skipped and counted
    /// ([`TelemetrySubscriber::schema_mismatches`]); a receive error ends this call and is
    /// counted ([`TelemetrySubscriber::receive_errors`]).
    pub fn try_recv(&mut self) -> Option<TelemetrySample> {
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    let s = sample.payload().0;
                    if s.schema_version == TELEMETRY_SCHEMA_VERSION {
                        return Some(s);
                    }
                    self.schema_mismatches += 1;
                }
                Ok(None) => return None,
                Err(_) => {
                    self.receive_errors += 1;
                    return None;
                }
            }
        }
    }

    /// Samples skipped for another schema version, since open.
    pub fn schema_mismatches(&self) -> u64 {
        self.schema_mismatches
    }

    /// Receive errors (a broken connection to a publisher), since open.
    pub fn receive_errors(&self) -> u64 {
        self.receive_errors
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell(tag: &str) -> String {
        format!("unit-{tag}-{}", std::process::id())
    }

    fn assert_send<T: Send>() {}

    #[test]
    fn ports_move_between_threads() {
        assert_send::<TelemetryPublisher>();
        assert_send::<TelemetrySubscriber>();
        assert_send::<super::super::TableServer>();
    }

    #[test]
    fn samples_arrive_in_order_with_the_schema_version_stamped() {
        let cell = cell("tm-order");
        let publisher = TelemetryPublisher::open(&cell).unwrap();
        let mut subscriber = TelemetrySubscriber::open(&cell).unwrap();
        assert_eq!(subscriber.service_name(), format!("pmc/{cell}/telemetry"));
        for tick in 0..10 {
            let s = TelemetrySample {
                schema_version: 0,
                tick,
                ..TelemetrySample::default()
            };
            assert_eq!(publisher.publish(&s), Ok(1));
        }
        for tick in 0..10 {
            let s = subscriber.try_recv().unwrap();
            assert_eq!((s.tick, s.schema_version), (tick, TELEMETRY_SCHEMA_VERSION));
        }
        assert_eq!(subscriber.try_recv(), None);
    }

    #[test]
    fn another_schema_version_is_skipped_and_counted() {
        let cell = cell("tm-schema");
        let service = telemetry_service_name(&cell).unwrap();
        let (node, _) = open_node(PUBLISHER_NODE).unwrap();
        let factory = open_service(&node, &service, &cell).unwrap();
        let raw = factory.publisher_builder().create().unwrap();
        let mut subscriber = TelemetrySubscriber::open(&cell).unwrap();
        for (tick, version) in [(1, 99), (2, TELEMETRY_SCHEMA_VERSION), (3, 0)] {
            let s = TelemetrySample {
                schema_version: version,
                tick,
                ..TelemetrySample::default()
            };
            raw.send_copy(TelemetryPayload(s)).unwrap();
        }
        assert_eq!(subscriber.try_recv().map(|s| s.tick), Some(2));
        assert_eq!(subscriber.try_recv(), None);
        assert_eq!(subscriber.schema_mismatches(), 2);
    }

    #[test]
    fn a_second_publisher_for_one_cell_is_refused() {
        let cell = cell("tm-two");
        let _first = TelemetryPublisher::open(&cell).unwrap();
        let e = TelemetryPublisher::open(&cell).unwrap_err();
        assert!(matches!(e, TelemetryOpenError::Publisher { .. }), "{e}");
    }
}
