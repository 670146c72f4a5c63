//! The table hand-off over iceoryx2 request-response, `pmc/<cell>/table`: the planner's
//! [`publish_table`] and the executor's [`TableServer`]. The edge: ports, shared memory and,
//! in `publish_table`, the clock for its timeout. docs/ipc.md has the protocol.
//!
//! One request carries the exact `.pmct` bytes as a `[u8]` slice with a [`TableRequestHeader`];
//! the executor decodes them itself (CRC included) and answers with one [`TableReply`], routed
//! by iceoryx2 to the client that asked. The executor creates the service; the planner only
//! opens it, so a planner alone never leaves one behind.

use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::port::client::RequestSendError;
use iceoryx2::port::server::Server;
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::prelude::{Node, PortFactory};
use iceoryx2::service::builder::request_response::RequestResponseOpenError;
use iceoryx2::service::port_factory::client::ClientCreateError;
use iceoryx2::service::port_factory::request_response::PortFactory as RequestResponseFactory;

use super::node::{
    CellNameError, IpcCleanup, NodeOpenError, PmcService, open_node, service_name,
    table_service_name,
};
use super::request_response::{NoReply, ServerOpenError, open_hint, wait_for_reply};
use super::table::{TABLE_IPC_SCHEMA_VERSION, TableRejectReason, TableReply, TableRequestHeader};
use crate::table::{LookupTable, TableDecodeError, decode, encode};

/// Node name of [`publish_table`]'s process.
pub(crate) const PLANNER_NODE: &str = "pmc-planner";
/// Node name of the [`TableServer`]'s process.
pub(crate) const EXECUTOR_NODE: &str = "pmc-executor";

/// Planners that may wait for an answer at the same time; one more is refused by iceoryx2
/// (`ExceedsMaxSupportedClients`) and told the executor is busy.
const MAX_CLIENTS: usize = 4;

type TableServerPort = Server<PmcService, [u8], TableRequestHeader, TableReply, ()>;
type TableActiveRequest = ActiveRequest<PmcService, [u8], TableRequestHeader, TableReply, ()>;
type TableFactory = RequestResponseFactory<PmcService, [u8], TableRequestHeader, TableReply, ()>;

/// Error of [`publish_table`]; the message names the service.
#[derive(Debug, thiserror::Error)]
pub enum TablePublishError {
    /// The cell name cannot name a service.
    #[error(transparent)]
    CellName(#[from] CellNameError),
    /// No iceoryx2 node.
    #[error(transparent)]
    Node(#[from] NodeOpenError),
    /// The service does not exist or has no server: no executor runs for this cell.
    #[error(
        "no executor is listening on service {service}: start `pmc executor` with this cell's \
         rt-config/cell.toml, or check the cell name"
    )]
    NoExecutor {
        /// The service name.
        service: String,
    },
    /// The service exists but cannot be opened (another pmc version, permissions).
    #[error("service {service}: cannot open it: {reason:?}{}", open_hint(*reason))]
    Open {
        /// The service name.
        service: String,
        /// iceoryx2's reason.
        reason: RequestResponseOpenError,
    },
    /// No client port (too many planners at once, no shared memory).
    #[error("service {service}: cannot create a client: {reason:?}{}", client_hint(*reason))]
    Client {
        /// The service name.
        service: String,
        /// iceoryx2's reason.
        reason: ClientCreateError,
    },
    /// No shared memory for the table's bytes.
    #[error("service {service}: cannot loan {len} bytes of shared memory: {reason:?}")]
    Loan {
        /// The service name.
        service: String,
        /// The table's encoded size.
        len: usize,
        /// iceoryx2's reason.
        reason: LoanError,
    },
    /// The request could not be sent.
    #[error("service {service}: cannot send the table: {reason:?}")]
    Send {
        /// The service name.
        service: String,
        /// iceoryx2's reason.
        reason: RequestSendError,
    },
    /// The reply could not be received.
    #[error("service {service}: cannot receive the reply: {reason:?}")]
    Receive {
        /// The service name.
        service: String,
        /// iceoryx2's reason.
        reason: ReceiveError,
    },
    /// The executor's server disappeared before it answered.
    #[error("service {service}: the executor went away before answering request {request_id:#x}")]
    ExecutorGone {
        /// The service name.
        service: String,
        /// The request.
        request_id: u64,
    },
    /// No answer within the timeout.
    #[error(
        "service {service}: the executor did not answer request {request_id:#x} within \
         {timeout_ms} ms (it may still switch to the table; watch its telemetry)"
    )]
    Timeout {
        /// The service name.
        service: String,
        /// The request.
        request_id: u64,
        /// The timeout (ms).
        timeout_ms: u128,
    },
    /// The answer is not one this planner understands.
    #[error("service {service}: the executor's reply {what}")]
    BadReply {
        /// The service name.
        service: String,
        /// What is wrong with it.
        what: String,
    },
}

fn client_hint(e: ClientCreateError) -> &'static str {
    match e {
        ClientCreateError::ExceedsMaxSupportedClients => {
            " (other planners are publishing to this executor; try again)"
        }
        _ => "",
    }
}

/// A request id unique among this host's requests in flight: the process id in the high half,
/// a per-process serial in the low half.
pub(super) fn next_request_id() -> u64 {
    static SERIAL: AtomicU32 = AtomicU32::new(1);
    let serial = SERIAL.fetch_add(1, Ordering::Relaxed);
    (u64::from(std::process::id()) << 32) | u64::from(serial)
}

/// A step [`publish_table_with_progress`] reports as it passes it, in this order. A planner
/// killed between two steps has done the earlier ones only: before [`PublishStep::Sent`] the
/// executor never sees the request; after it the executor holds the whole table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PublishStep {
    /// The node exists; the resources of dead nodes were removed.
    NodeReady {
        /// What the clean-up found.
        cleanup: IpcCleanup,
    },
    /// The service is open and has a server.
    ServiceOpened,
    /// The client port holds a request chunk of the table's size, written with the table.
    RequestWritten {
        /// Its size in bytes.
        bytes: usize,
    },
    /// The request was sent: from here the executor may take the table.
    Sent {
        /// The request's id.
        request_id: u64,
    },
    /// The executor's reply arrived.
    Replied {
        /// The request's id.
        request_id: u64,
    },
}

/// Hands `table` to the executor of `cell` and waits up to `timeout` for its answer.
///
/// Encodes the table, opens `pmc/<cell>/table` (it must exist and have a server, or the error
/// is [`TablePublishError::NoExecutor`]), sends the bytes in one shared-memory sample and
/// returns the executor's [`TableReply`] to this request: accepted or rejected with the reason.
/// A rejection is an `Ok`; an `Err` means there was no answer. Removes the stale resources of
/// dead nodes first.
pub fn publish_table(
    cell: &str,
    table: &LookupTable,
    timeout: Duration,
) -> Result<TableReply, TablePublishError> {
    publish_table_with_progress(cell, table, timeout, |_| {})
}

/// [`publish_table`], calling `progress` at each [`PublishStep`] (`pmc publish --progress`).
pub fn publish_table_with_progress(
    cell: &str,
    table: &LookupTable,
    timeout: Duration,
    mut progress: impl FnMut(PublishStep),
) -> Result<TableReply, TablePublishError> {
    let service = table_service_name(cell)?;
    let bytes = encode(table);
    let (node, cleanup) = open_node(PLANNER_NODE)?;
    progress(PublishStep::NodeReady { cleanup });
    let no_executor = || TablePublishError::NoExecutor {
        service: service.clone(),
    };
    let name = service_name(&service).ok_or_else(no_executor)?;
    let factory = node
        .service_builder(&name)
        .request_response::<[u8], TableReply>()
        .request_user_header::<TableRequestHeader>()
        .open()
        .map_err(|reason| match reason {
            RequestResponseOpenError::DoesNotExist => no_executor(),
            reason => TablePublishError::Open {
                service: service.clone(),
                reason,
            },
        })?;
    if factory.dynamic_config().number_of_servers() == 0 {
        return Err(no_executor());
    }
    progress(PublishStep::ServiceOpened);
    let client = factory
        .client_builder()
        .initial_max_slice_len(bytes.len())
        .max_active_requests(1)
        // One request per client: one chunk of the table's size, not the worst case of three.
        .override_request_preallocation(|_| 1)
        .create()
        .map_err(|reason| TablePublishError::Client {
            service: service.clone(),
            reason,
        })?;
    let request_id = next_request_id();
    let mut request =
        client
            .loan_slice_uninit(bytes.len())
            .map_err(|reason| TablePublishError::Loan {
                service: service.clone(),
                len: bytes.len(),
                reason,
            })?;
    *request.user_header_mut() = TableRequestHeader {
        schema_version: TABLE_IPC_SCHEMA_VERSION,
        sender_pid: std::process::id(),
        request_id,
    };
    let request = request.write_from_slice(&bytes);
    progress(PublishStep::RequestWritten { bytes: bytes.len() });
    let pending = request.send().map_err(|reason| TablePublishError::Send {
        service: service.clone(),
        reason,
    })?;
    if pending.number_of_server_connections() == 0 {
        return Err(no_executor());
    }
    progress(PublishStep::Sent { request_id });
    let receive = || {
        pending
            .receive()
            .map(|r| r.map(|response| *response.payload()))
            .map_err(|reason| TablePublishError::Receive {
                service: service.clone(),
                reason,
            })
    };
    let connected = || pending.is_connected() && factory.dynamic_config().number_of_servers() > 0;
    match wait_for_reply(timeout, receive, connected, || {
        node.try_cleanup_dead_nodes();
    }) {
        Ok(reply) => {
            progress(PublishStep::Replied { request_id });
            check_reply(reply, request_id, &service)
        }
        Err(NoReply::Failed(e)) => Err(e),
        Err(NoReply::Gone) => Err(TablePublishError::ExecutorGone {
            service,
            request_id,
        }),
        Err(NoReply::Timeout) => Err(TablePublishError::Timeout {
            service,
            request_id,
            timeout_ms: timeout.as_millis(),
        }),
    }
}

fn check_reply(
    reply: TableReply,
    request_id: u64,
    service: &str,
) -> Result<TableReply, TablePublishError> {
    let bad = |what: String| TablePublishError::BadReply {
        service: service.to_string(),
        what,
    };
    if reply.schema_version != TABLE_IPC_SCHEMA_VERSION {
        return Err(bad(format!(
            "has schema version {}, but this planner speaks version {TABLE_IPC_SCHEMA_VERSION}",
            reply.schema_version
        )));
    }
    if reply.request_id != request_id {
        return Err(bad(format!(
            "answers request {:#x}, not {request_id:#x}",
            reply.request_id
        )));
    }
    Ok(reply)
}

/// Error of [`TableServer::open`].
pub type TableServerOpenError = ServerOpenError;

/// Error of [`TableServer::reply`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TableReplyError {
    /// No request with this id is waiting (already answered, never received, or its planner
    /// has gone and the request was dropped).
    #[error("no request {request_id:#x} is waiting for a reply")]
    UnknownRequest {
        /// The id.
        request_id: u64,
    },
    /// The planner stopped waiting (timed out or exited) before the reply; nothing was sent.
    #[error("the planner of request {request_id:#x} no longer waits; the reply was not sent")]
    RequesterGone {
        /// The id.
        request_id: u64,
    },
    /// The reply could not be loaned or sent.
    #[error("cannot send the reply to request {request_id:#x}: {reason:?}")]
    Send {
        /// The id.
        request_id: u64,
        /// iceoryx2's reason.
        reason: SendError,
    },
}

/// The executor's end of `pmc/<cell>/table`, for its non-real-time thread: [`TableServer::poll`]
/// takes the next table, [`TableServer::reply`] answers it. Polling never blocks; decoding
/// allocates the table.
pub struct TableServer {
    // Field order is drop order: the ports before the service and the node.
    pending: Vec<(u64, TableActiveRequest)>,
    server: TableServerPort,
    _factory: TableFactory,
    _node: Node<PmcService>,
    service: String,
    cleanup: IpcCleanup,
}

impl std::fmt::Debug for TableServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TableServer")
            .field("service", &self.service)
            .field("pending", &self.pending.len())
            .field("cleanup", &self.cleanup)
            .finish_non_exhaustive()
    }
}

impl TableServer {
    /// Creates (or opens) `pmc/<cell>/table` and its one server, after removing the stale
    /// resources of dead nodes (a crashed executor's included). A second executor of the same
    /// cell is refused ([`TableServerOpenError::Server`]).
    pub fn open(cell: &str) -> Result<Self, TableServerOpenError> {
        let service = table_service_name(cell)?;
        let (node, cleanup) = open_node(EXECUTOR_NODE)?;
        let name = service_name(&service).ok_or_else(|| CellNameError::Invalid {
            name: cell.to_string(),
        })?;
        let factory = node
            .service_builder(&name)
            .request_response::<[u8], TableReply>()
            .request_user_header::<TableRequestHeader>()
            .max_servers(1)
            .max_clients(MAX_CLIENTS)
            .max_active_requests_per_client(1)
            .max_loaned_requests(1)
            .max_response_buffer_size(1)
            // The reply is the only response; it must never wait for a slow planner.
            .enable_safe_overflow_for_responses(true)
            // A request whose planner has gone is dropped, not served.
            .enable_fire_and_forget_requests(false)
            .open_or_create()
            .map_err(|reason| TableServerOpenError::Service {
                service: service.clone(),
                reason,
            })?;
        let server = factory
            .server_builder()
            .backpressure_strategy(iceoryx2::prelude::BackpressureStrategy::DiscardData)
            .create()
            .map_err(|reason| TableServerOpenError::Server {
                service: service.clone(),
                reason,
            })?;
        Ok(Self {
            pending: Vec::with_capacity(MAX_CLIENTS),
            server,
            _factory: factory,
            _node: node,
            service,
            cleanup,
        })
    }

    /// The service name, `pmc/<cell>/table`.
    pub fn service_name(&self) -> &str {
        &self.service
    }

    /// What the removal of dead nodes at [`TableServer::open`] found, for the executor's log.
    pub fn cleanup(&self) -> IpcCleanup {
        self.cleanup
    }

    /// The next table sent, decoded and CRC-checked: `(request_id, table or why the bytes are
    /// no table)`, `None` when nothing waits. The request stays open until
    /// [`TableServer::reply`] answers it; run [`crate::table::validate_for_cell`] on the table first.
    ///
    /// A request of another schema version is answered here (rejected, reason code
    /// `SchemaVersion`) and skipped. Requests whose planner has gone are dropped.
    pub fn poll(&mut self) -> Option<(u64, Result<LookupTable, TableDecodeError>)> {
        self.pending.retain(|(_, r)| r.is_connected());
        loop {
            // A receive error is a broken connection to one planner; the next poll retries.
            let request = self.server.receive().ok()??;
            let header = *request.user_header();
            if header.schema_version != TABLE_IPC_SCHEMA_VERSION {
                let reason = TableRejectReason::SchemaVersion {
                    found: header.schema_version,
                };
                // Best effort: the planner reports the missing reply as a timeout otherwise.
                let _ = request.send_copy(TableReply::rejected(header.request_id, 0, &reason));
                continue;
            }
            let decoded = decode(request.payload());
            // An id already waiting is a planner's bug; answer the newer request only.
            self.pending.retain(|(id, _)| *id != header.request_id);
            self.pending.push((header.request_id, request));
            return Some((header.request_id, decoded));
        }
    }

    /// Answers request `request_id` with `reply` (its `request_id` is set to this one) and
    /// closes the request; [`TableReplyError::RequesterGone`] if its planner no longer waits. Build the reply with [`TableReply::accepted`] or
    /// [`TableReply::rejected`].
    pub fn reply(&mut self, request_id: u64, reply: TableReply) -> Result<(), TableReplyError> {
        let index = self
            .pending
            .iter()
            .position(|(id, _)| *id == request_id)
            .ok_or(TableReplyError::UnknownRequest { request_id })?;
        let (_, request) = self.pending.swap_remove(index);
        if !request.is_connected() {
            return Err(TableReplyError::RequesterGone { request_id });
        }
        let reply = TableReply {
            request_id,
            ..reply
        };
        request
            .send_copy(reply)
            .map_err(|reason| TableReplyError::Send { request_id, reason })
    }

    /// Requests received and not yet answered.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// Whether the planner of request `request_id` still waits for the answer: false once it
    /// has timed out or exited (or for an unknown id). An executor may withdraw a table whose
    /// planner has gone instead of switching to it unannounced.
    pub fn requester_waiting(&self, request_id: u64) -> bool {
        self.pending
            .iter()
            .any(|(id, r)| *id == request_id && r.is_connected())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ipc::TableRejectCode;

    fn cell(tag: &str) -> String {
        format!("unit-{tag}-{}", std::process::id())
    }

    /// Sends `bytes` as a client speaking `schema_version`, runs `serve` (the server, on this
    /// thread) and returns the reply, if any.
    fn raw_request(
        cell: &str,
        schema_version: u32,
        request_id: u64,
        bytes: &[u8],
        serve: impl FnOnce(),
    ) -> Option<TableReply> {
        let (node, _) = open_node(PLANNER_NODE).unwrap();
        let name = service_name(&table_service_name(cell).unwrap()).unwrap();
        let factory = node
            .service_builder(&name)
            .request_response::<[u8], TableReply>()
            .request_user_header::<TableRequestHeader>()
            .open()
            .unwrap();
        let client = factory
            .client_builder()
            .initial_max_slice_len(bytes.len())
            .create()
            .unwrap();
        let mut request = client.loan_slice_uninit(bytes.len()).unwrap();
        *request.user_header_mut() = TableRequestHeader {
            schema_version,
            sender_pid: 0,
            request_id,
        };
        let pending = request.write_from_slice(bytes).send().unwrap();
        serve();
        pending.receive().unwrap().map(|r| *r.payload())
    }

    #[test]
    fn another_schema_version_is_answered_by_poll_and_skipped() {
        let cell = cell("tb-schema");
        let mut server = TableServer::open(&cell).unwrap();
        let reply = raw_request(&cell, 99, 5, b"PMCT", || assert!(server.poll().is_none()));
        let reply = reply.unwrap();
        assert!(!reply.is_accepted());
        assert_eq!(reply.request_id, 5);
        assert_eq!(reply.reject_code(), Some(TableRejectCode::SchemaVersion));
        assert_eq!(
            reply.reason_text(),
            "request schema version = 99, but the executor speaks version 1"
        );
        assert_eq!(server.pending(), 0);
    }

    #[test]
    fn bytes_that_are_no_table_come_out_of_poll_as_the_decode_error() {
        let cell = cell("tb-junk");
        let mut server = TableServer::open(&cell).unwrap();
        let serve = || {
            let (id, decoded) = server.poll().unwrap();
            let e = decoded.unwrap_err();
            assert_eq!(id, 6);
            assert!(matches!(e, TableDecodeError::TooShort { len: 4 }), "{e}");
            assert!(server.requester_waiting(id));
            let reply = TableReply::rejected(0, 0, &TableRejectReason::Decode(e));
            server.reply(id, reply).unwrap();
            assert_eq!(
                server.reply(id, reply),
                Err(TableReplyError::UnknownRequest { request_id: 6 })
            );
        };
        let reply = raw_request(&cell, TABLE_IPC_SCHEMA_VERSION, 6, b"PMCT", serve).unwrap();
        // `reply` set the request id.
        assert_eq!(reply.request_id, 6);
        assert_eq!(reply.reject_code(), Some(TableRejectCode::Decode));
        assert!(reply.reason_text().contains("too short"), "{reply:?}");
    }

    #[test]
    fn publish_table_checks_the_reply() {
        let e = check_reply(
            TableReply {
                schema_version: 2,
                ..TableReply::accepted(1, 0)
            },
            1,
            "pmc/x/table",
        )
        .unwrap_err();
        assert!(e.to_string().contains("schema version 2"), "{e}");
        let e = check_reply(TableReply::accepted(2, 0), 1, "pmc/x/table").unwrap_err();
        assert!(
            e.to_string().contains("answers request 0x2, not 0x1"),
            "{e}"
        );
        assert!(check_reply(TableReply::accepted(1, 0), 1, "pmc/x/table").is_ok());
    }

    #[test]
    fn request_ids_are_unique_and_carry_the_pid() {
        let (a, b) = (next_request_id(), next_request_id());
        assert_ne!(a, b);
        assert_eq!(a >> 32, u64::from(std::process::id()));
    }
}
