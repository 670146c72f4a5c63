//! The operator's commands over iceoryx2 request-response, `pmc/<cell>/control`: `pmc ctl`'s
//! [`send_control`] and the executor's [`ControlServer`], which checks each command, relays it
//! to the RT thread through the control mailbox ([`ControlSender`]) and answers with the RT
//! thread's outcome. The edge: ports, shared memory and, in `send_control`, the clock for its
//! timeout (the server takes the time from its caller). docs/ipc.md has the protocol.
//!
//! The executor creates the service; `pmc ctl` only opens it, so a client alone never leaves one
//! behind and a missing service means no executor. Both sides create their node with
//! `open_node`, so the permission rule of the table service holds here too: only the cell's
//! user, the owner of the iceoryx2 root directory, may send commands.

use std::collections::VecDeque;
use std::fmt;
use std::time::Duration;

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::port::client::RequestSendError;
use iceoryx2::port::server::Server;
use iceoryx2::port::{ReceiveError, SendError};
use iceoryx2::prelude::{BackpressureStrategy, Node, PortFactory};
use iceoryx2::service::builder::request_response::RequestResponseOpenError;
use iceoryx2::service::port_factory::client::ClientCreateError;
use iceoryx2::service::port_factory::request_response::PortFactory as RequestResponseFactory;

use super::control::{
    CONTROL_DECISION_TIMEOUT_MS, CONTROL_IPC_SCHEMA_VERSION, ControlAnswer, ControlReply,
    ControlRequest,
};
use super::node::{
    CellNameError, IpcCleanup, NodeOpenError, PmcService, control_service_name, open_node,
    service_name,
};
use super::request_response::{NoReply, ServerOpenError, open_hint, wait_for_reply};
use super::table_service::next_request_id;
use crate::rt::{ControlCommand, ControlSender};
use pmc_proto::telemetry::TelemetrySample;

/// Node name of the [`ControlServer`]'s process (the executor).
pub(crate) const CONTROL_SERVER_NODE: &str = "pmc-control";
/// Node name of [`send_control`]'s process (`pmc ctl`).
pub(crate) const CTL_NODE: &str = "pmc-ctl";

/// Clients that may wait for an answer at the same time; the executor relays their commands
/// one after the other, in the order received.
const MAX_CLIENTS: usize = 4;

/// `pmc ctl`'s default wait for the executor's answer (ms): above the executor's own
/// [`CONTROL_DECISION_TIMEOUT_MS`], so a loop that does not decide is reported as such.
pub const CONTROL_TIMEOUT_MS: u64 = 3000;

const DECISION_TIMEOUT_NS: u64 = CONTROL_DECISION_TIMEOUT_MS * 1_000_000;

type ControlServerPort = Server<PmcService, ControlRequest, (), ControlReply, ()>;
type ControlActiveRequest = ActiveRequest<PmcService, ControlRequest, (), ControlReply, ()>;
type ControlFactory = RequestResponseFactory<PmcService, ControlRequest, (), ControlReply, ()>;

/// Error of [`send_control`]: no answer came. The message names the service.
#[derive(Debug, thiserror::Error)]
pub enum ControlSendError {
    /// The cell name cannot name a service.
    #[error(transparent)]
    CellName(#[from] CellNameError),
    /// No iceoryx2 node (another user's cell, see docs/ipc.md, Permissions).
    #[error(transparent)]
    Node(#[from] NodeOpenError),
    /// The service does not exist or has no server: no executor runs for this cell.
    #[error(
        "no executor is listening on service {service}: start `pmc executor` (without \
         --no-ipc) with this cell's rt-config/cell.toml, or check the cell name"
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
    /// No client port (too many clients at once, no shared memory).
    #[error("service {service}: cannot create a client: {reason:?}{}", client_hint(*reason))]
    Client {
        /// The service name.
        service: String,
        /// iceoryx2's reason.
        reason: ClientCreateError,
    },
    /// The request could not be sent.
    #[error("service {service}: cannot send the command: {reason:?}")]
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
         {timeout_ms} ms (it answers within {CONTROL_DECISION_TIMEOUT_MS} ms of receiving a \
         command; its non-RT thread may be stalled)"
    )]
    Timeout {
        /// The service name.
        service: String,
        /// The request.
        request_id: u64,
        /// The timeout (ms).
        timeout_ms: u128,
    },
    /// The answer is not one this client understands.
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
            " (other operators are sending commands to this executor; try again)"
        }
        _ => "",
    }
}

/// Sends `command` to the executor of `cell` and waits up to `timeout` for its answer.
///
/// Opens `pmc/<cell>/control` (it must exist and have a server, or the error is
/// [`ControlSendError::NoExecutor`]), sends one [`ControlRequest`] and returns the executor's
/// [`ControlReply`]: accepted, or refused with the reason. A refusal is an `Ok`; an `Err` means
/// there was no answer. The command is sent as given: the executor checks it (an override's
/// `K` included). Removes the stale resources of dead nodes first.
pub fn send_control(
    cell: &str,
    command: ControlCommand,
    timeout: Duration,
) -> Result<ControlReply, ControlSendError> {
    let service = control_service_name(cell)?;
    let (node, _cleanup) = open_node(CTL_NODE)?;
    let no_executor = || ControlSendError::NoExecutor {
        service: service.clone(),
    };
    let name = service_name(&service).ok_or_else(no_executor)?;
    let factory = node
        .service_builder(&name)
        .request_response::<ControlRequest, ControlReply>()
        .open()
        .map_err(|reason| match reason {
            RequestResponseOpenError::DoesNotExist => no_executor(),
            reason => ControlSendError::Open {
                service: service.clone(),
                reason,
            },
        })?;
    if factory.dynamic_config().number_of_servers() == 0 {
        return Err(no_executor());
    }
    let client = factory
        .client_builder()
        .max_active_requests(1)
        .create()
        .map_err(|reason| ControlSendError::Client {
            service: service.clone(),
            reason,
        })?;
    let request = ControlRequest::new(next_request_id(), command);
    let request_id = request.request_id;
    let pending = client
        .send_copy(request)
        .map_err(|reason| ControlSendError::Send {
            service: service.clone(),
            reason,
        })?;
    if pending.number_of_server_connections() == 0 {
        return Err(no_executor());
    }
    let receive = || {
        pending
            .receive()
            .map(|r| r.map(|response| *response.payload()))
            .map_err(|reason| ControlSendError::Receive {
                service: service.clone(),
                reason,
            })
    };
    let connected = || pending.is_connected() && factory.dynamic_config().number_of_servers() > 0;
    match wait_for_reply(timeout, receive, connected, || {
        node.try_cleanup_dead_nodes();
    }) {
        Ok(reply) => check_reply(reply, &request, &service),
        Err(NoReply::Failed(e)) => Err(e),
        Err(NoReply::Gone) => Err(ControlSendError::ExecutorGone {
            service,
            request_id,
        }),
        Err(NoReply::Timeout) => Err(ControlSendError::Timeout {
            service,
            request_id,
            timeout_ms: timeout.as_millis(),
        }),
    }
}

fn check_reply(
    reply: ControlReply,
    request: &ControlRequest,
    service: &str,
) -> Result<ControlReply, ControlSendError> {
    let bad = |what: String| ControlSendError::BadReply {
        service: service.to_string(),
        what,
    };
    if reply.schema_version != CONTROL_IPC_SCHEMA_VERSION {
        return Err(bad(format!(
            "has schema version {}, but this client speaks version {CONTROL_IPC_SCHEMA_VERSION}",
            reply.schema_version
        )));
    }
    if reply.request_id != request.request_id {
        return Err(bad(format!(
            "answers request {:#x}, not {:#x}",
            reply.request_id, request.request_id
        )));
    }
    if reply.command != request.command {
        return Err(bad(format!(
            "answers command code {}, not {}",
            reply.command, request.command
        )));
    }
    Ok(reply)
}

/// Error of [`ControlServer::open`].
pub type ControlServerOpenError = ServerOpenError;

/// Why a reply did not reach its client.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ControlReplyError {
    /// The client stopped waiting (timed out or exited) before the reply; nothing was sent.
    #[error("its sender no longer waits; the reply was not sent")]
    RequesterGone,
    /// The reply could not be loaned or sent.
    #[error("cannot send the reply: {0:?}")]
    Send(SendError),
}

/// What [`ControlServer::serve`] did with one request, for the executor's log.
#[derive(Debug, Clone, PartialEq)]
pub enum ControlEvent {
    /// The request was answered.
    Answered {
        /// Its id.
        request_id: u64,
        /// Its sender's process id.
        sender_pid: u32,
        /// Its command, `None` when it named none this executor knows.
        command: Option<ControlCommand>,
        /// The answer.
        answer: ControlAnswer,
        /// Whether the reply reached the sender.
        delivered: Result<(), ControlReplyError>,
    },
    /// The request's sender left before the command reached the RT thread: dropped, never
    /// acted on.
    Dropped {
        /// Its id.
        request_id: u64,
        /// Its sender's process id.
        sender_pid: u32,
        /// Its command.
        command: ControlCommand,
    },
}

impl fmt::Display for ControlEvent {
    /// `stop (request 0x..., pid 123) accepted`, `override 1.5 (request ...) refused: ...`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Answered {
                request_id,
                sender_pid,
                command,
                answer,
                delivered,
            } => {
                match command {
                    Some(c) => write!(f, "{c}")?,
                    None => f.write_str("a request")?,
                }
                write!(f, " (request {request_id:#x}, pid {sender_pid}) {answer}")?;
                if let Err(e) = delivered {
                    write!(f, "; {e}")?;
                }
                Ok(())
            }
            Self::Dropped {
                request_id,
                sender_pid,
                command,
            } => write!(
                f,
                "{command} (request {request_id:#x}, pid {sender_pid}) dropped: its sender left \
                 before it reached the RT loop"
            ),
        }
    }
}

/// A command waiting for its turn, or for the RT thread's decision.
#[derive(Debug, Clone, Copy)]
struct InFlight {
    request_id: u64,
    seq: u32,
    since_ns: u64,
    /// The RT thread took it (the withdrawal failed): its outcome comes.
    taken: bool,
}

/// The relay between received commands and the RT thread, one command at a time: the mailbox
/// reports only the latest command's outcome, so a second command sent before the first was
/// decided would lose the first one's answer. Pure: the time comes from the caller.
#[derive(Debug, Default)]
struct Relay {
    queue: VecDeque<(u64, ControlCommand)>,
    in_flight: Option<InFlight>,
}

impl Relay {
    fn push(&mut self, request_id: u64, command: ControlCommand) {
        self.queue.push_back((request_id, command));
    }

    /// Removes a command not yet sent; false if it is in flight (or unknown).
    fn remove_queued(&mut self, request_id: u64) -> bool {
        let before = self.queue.len();
        self.queue.retain(|(id, _)| *id != request_id);
        self.queue.len() != before
    }

    fn in_flight(&self) -> Option<u64> {
        self.in_flight.map(|f| f.request_id)
    }

    /// Advances by one decision: the in-flight command's answer once there is one (the RT
    /// thread's outcome, or after [`CONTROL_DECISION_TIMEOUT_MS`] without one, or the loop's
    /// end), else sends the next queued command. Call until `None`.
    fn step(
        &mut self,
        sender: &mut ControlSender,
        now_ns: u64,
        rt_running: bool,
    ) -> Option<(u64, ControlAnswer)> {
        if let Some(f) = self.in_flight.as_mut() {
            let waited_ns = now_ns.saturating_sub(f.since_ns);
            let waited_ms = waited_ns / 1_000_000;
            let answer = if let Some(outcome) = sender.outcome(f.seq) {
                ControlAnswer::Outcome(outcome)
            } else if !f.taken && (!rt_running || waited_ns >= DECISION_TIMEOUT_NS) {
                if sender.withdraw(f.seq) {
                    if rt_running {
                        ControlAnswer::NoAnswer {
                            waited_ms: CONTROL_DECISION_TIMEOUT_MS,
                            taken: false,
                        }
                    } else {
                        ControlAnswer::LoopEnded
                    }
                } else {
                    // Taken meanwhile: its outcome comes (this very tick, normally).
                    f.taken = true;
                    return None;
                }
            } else if f.taken && (!rt_running || waited_ns >= 2 * DECISION_TIMEOUT_NS) {
                ControlAnswer::NoAnswer {
                    waited_ms: if rt_running {
                        2 * CONTROL_DECISION_TIMEOUT_MS
                    } else {
                        waited_ms
                    },
                    taken: true,
                }
            } else {
                return None;
            };
            let id = f.request_id;
            self.in_flight = None;
            return Some((id, answer));
        }
        let (request_id, command) = self.queue.pop_front()?;
        if !rt_running {
            return Some((request_id, ControlAnswer::LoopEnded));
        }
        let seq = sender.send(command);
        self.in_flight = Some(InFlight {
            request_id,
            seq,
            since_ns: now_ns,
            taken: false,
        });
        None
    }
}

/// A received request, open until answered.
struct Held {
    request_id: u64,
    sender_pid: u32,
    command: ControlCommand,
    request: ControlActiveRequest,
}

/// The executor's end of `pmc/<cell>/control`, for its non-real-time thread: each
/// [`ControlServer::serve`] takes the new requests, refuses bad ones at once, relays the others
/// one at a time to the RT thread and answers those it decided. Never blocks.
pub struct ControlServer {
    // Field order is drop order: the ports before the service and the node.
    held: Vec<Held>,
    relay: Relay,
    server: ControlServerPort,
    _factory: ControlFactory,
    _node: Node<PmcService>,
    service: String,
    cleanup: IpcCleanup,
}

impl fmt::Debug for ControlServer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ControlServer")
            .field("service", &self.service)
            .field("pending", &self.held.len())
            .field("cleanup", &self.cleanup)
            .finish_non_exhaustive()
    }
}

fn deliver(request: &ControlActiveRequest, reply: ControlReply) -> Result<(), ControlReplyError> {
    if !request.is_connected() {
        return Err(ControlReplyError::RequesterGone);
    }
    request.send_copy(reply).map_err(ControlReplyError::Send)
}

impl ControlServer {
    /// Creates (or opens) `pmc/<cell>/control` and its one server, after removing the stale
    /// resources of dead nodes. A second executor of the same cell is refused
    /// ([`ControlServerOpenError::Server`]).
    pub fn open(cell: &str) -> Result<Self, ControlServerOpenError> {
        let service = control_service_name(cell)?;
        let (node, cleanup) = open_node(CONTROL_SERVER_NODE)?;
        let name = service_name(&service).ok_or_else(|| CellNameError::Invalid {
            name: cell.to_string(),
        })?;
        let factory = node
            .service_builder(&name)
            .request_response::<ControlRequest, ControlReply>()
            .max_servers(1)
            .max_clients(MAX_CLIENTS)
            .max_active_requests_per_client(1)
            .max_loaned_requests(1)
            .max_response_buffer_size(1)
            // The reply is the only response; it must never wait for a slow client.
            .enable_safe_overflow_for_responses(true)
            // A command whose sender has gone is dropped, not acted on.
            .enable_fire_and_forget_requests(false)
            .open_or_create()
            .map_err(|reason| ControlServerOpenError::Service {
                service: service.clone(),
                reason,
            })?;
        let server = factory
            .server_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|reason| ControlServerOpenError::Server {
                service: service.clone(),
                reason,
            })?;
        Ok(Self {
            held: Vec::with_capacity(MAX_CLIENTS),
            relay: Relay::default(),
            server,
            _factory: factory,
            _node: node,
            service,
            cleanup,
        })
    }

    /// The service name, `pmc/<cell>/control`.
    pub fn service_name(&self) -> &str {
        &self.service
    }

    /// What the removal of dead nodes at [`ControlServer::open`] found, for the executor's log.
    pub fn cleanup(&self) -> IpcCleanup {
        self.cleanup
    }

    /// Requests received and not yet answered (queued or with the RT thread).
    pub fn pending(&self) -> usize {
        self.held.len()
    }

    /// One round, at time `now_ns` (monotonic): drops the queued commands whose sender has
    /// gone; receives every new request, answering a bad one at once (another schema, an
    /// unknown code, an override `K` not finite or outside `[OVERRIDE_MIN, 1]`: it never
    /// reaches the RT thread); sends the next command to the RT thread through `sender` when
    /// none is in flight; answers the one in flight once the RT thread decided it, after
    /// [`CONTROL_DECISION_TIMEOUT_MS`] without a decision (withdrawn if not taken), or when
    /// `rt_running` is false (the loop ended). Replies carry the state of `state`, the latest
    /// telemetry sample. Calls `event` for each request answered or dropped.
    pub fn serve(
        &mut self,
        sender: &mut ControlSender,
        now_ns: u64,
        rt_running: bool,
        state: Option<&TelemetrySample>,
        mut event: impl FnMut(&ControlEvent),
    ) {
        let relay = &mut self.relay;
        self.held.retain(|h| {
            if h.request.is_connected() || !relay.remove_queued(h.request_id) {
                return true;
            }
            event(&ControlEvent::Dropped {
                request_id: h.request_id,
                sender_pid: h.sender_pid,
                command: h.command,
            });
            false
        });
        // A receive error is a broken connection to one client; the next round retries.
        while let Ok(Some(request)) = self.server.receive() {
            let r = *request.payload();
            match r.command() {
                Err(answer) => {
                    let reply = ControlReply::new(r.request_id, r.command, &answer, state);
                    let delivered = deliver(&request, reply);
                    event(&ControlEvent::Answered {
                        request_id: r.request_id,
                        sender_pid: r.sender_pid,
                        command: ControlCommand::from_code(r.command, r.override_k),
                        answer,
                        delivered,
                    });
                }
                Ok(command) => {
                    // An id already waiting is a client's bug: a queued one is replaced by the
                    // newer request; one with the RT thread keeps its place and the newer
                    // request is dropped unanswered (its client sees the request closed).
                    if self.relay.in_flight() == Some(r.request_id) {
                        continue;
                    }
                    self.relay.remove_queued(r.request_id);
                    self.held.retain(|h| h.request_id != r.request_id);
                    self.relay.push(r.request_id, command);
                    self.held.push(Held {
                        request_id: r.request_id,
                        sender_pid: r.sender_pid,
                        command,
                        request,
                    });
                }
            }
        }
        while let Some((id, answer)) = self.relay.step(sender, now_ns, rt_running) {
            let Some(index) = self.held.iter().position(|h| h.request_id == id) else {
                continue;
            };
            let h = self.held.swap_remove(index);
            let reply = ControlReply::new(id, h.command.code(), &answer, state);
            let delivered = deliver(&h.request, reply);
            event(&ControlEvent::Answered {
                request_id: id,
                sender_pid: h.sender_pid,
                command: Some(h.command),
                answer,
                delivered,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ipc::ControlReplyCode;
    use crate::rt::{ControlOutcome, control_mailbox};
    use std::thread;

    const MS: u64 = 1_000_000;

    #[test]
    fn the_relay_sends_one_command_at_a_time_and_answers_with_the_outcome() {
        let (mut tx, mut rx) = control_mailbox();
        let mut relay = Relay::default();
        relay.push(1, ControlCommand::Override(0.5));
        relay.push(2, ControlCommand::Stop);
        assert_eq!(relay.step(&mut tx, 0, true), None);
        let (seq, cmd) = rx.poll().unwrap();
        assert_eq!(cmd, ControlCommand::Override(0.5));
        assert_eq!(rx.poll(), None, "the second waits for the first's outcome");
        assert_eq!(relay.step(&mut tx, 2 * MS, true), None);
        rx.report(seq, ControlOutcome::Accepted);
        assert_eq!(
            relay.step(&mut tx, 4 * MS, true),
            Some((1, ControlAnswer::Outcome(ControlOutcome::Accepted)))
        );
        assert_eq!(relay.step(&mut tx, 4 * MS, true), None);
        let (seq, cmd) = rx.poll().unwrap();
        assert_eq!(cmd, ControlCommand::Stop);
        rx.report(seq, ControlOutcome::NotRunning);
        assert_eq!(
            relay.step(&mut tx, 6 * MS, true),
            Some((2, ControlAnswer::Outcome(ControlOutcome::NotRunning)))
        );
        assert_eq!(relay.step(&mut tx, 6 * MS, true), None);
    }

    #[test]
    fn a_command_the_loop_does_not_take_in_time_is_withdrawn() {
        let (mut tx, mut rx) = control_mailbox();
        let mut relay = Relay::default();
        relay.push(1, ControlCommand::Resume);
        assert_eq!(relay.step(&mut tx, 0, true), None);
        assert_eq!(relay.step(&mut tx, DECISION_TIMEOUT_NS - 1, true), None);
        assert_eq!(
            relay.step(&mut tx, DECISION_TIMEOUT_NS, true),
            Some((
                1,
                ControlAnswer::NoAnswer {
                    waited_ms: CONTROL_DECISION_TIMEOUT_MS,
                    taken: false
                }
            ))
        );
        assert_eq!(rx.poll(), None, "withdrawn: the loop never acts on it");
    }

    #[test]
    fn a_command_taken_at_the_timeout_waits_for_its_outcome() {
        let (mut tx, mut rx) = control_mailbox();
        let mut relay = Relay::default();
        relay.push(1, ControlCommand::Stop);
        relay.step(&mut tx, 0, true);
        let (seq, _) = rx.poll().unwrap();
        // Taken, not yet decided: the withdrawal fails and the relay waits on.
        assert_eq!(relay.step(&mut tx, DECISION_TIMEOUT_NS, true), None);
        rx.report(seq, ControlOutcome::Accepted);
        assert_eq!(
            relay.step(&mut tx, DECISION_TIMEOUT_NS + MS, true),
            Some((1, ControlAnswer::Outcome(ControlOutcome::Accepted)))
        );
        // Taken and never decided: answered after twice the timeout.
        relay.push(2, ControlCommand::Stop);
        relay.step(&mut tx, 0, true);
        rx.poll().unwrap();
        assert_eq!(relay.step(&mut tx, DECISION_TIMEOUT_NS, true), None);
        assert_eq!(
            relay.step(&mut tx, 2 * DECISION_TIMEOUT_NS, true),
            Some((
                2,
                ControlAnswer::NoAnswer {
                    waited_ms: 2 * CONTROL_DECISION_TIMEOUT_MS,
                    taken: true
                }
            ))
        );
    }

    #[test]
    fn when_the_loop_ends_every_command_is_answered() {
        let (mut tx, mut rx) = control_mailbox();
        let mut relay = Relay::default();
        relay.push(1, ControlCommand::Stop);
        relay.push(2, ControlCommand::Resume);
        relay.step(&mut tx, 0, true);
        assert_eq!(
            relay.step(&mut tx, MS, false),
            Some((1, ControlAnswer::LoopEnded))
        );
        assert_eq!(
            relay.step(&mut tx, MS, false),
            Some((2, ControlAnswer::LoopEnded))
        );
        assert_eq!(relay.step(&mut tx, MS, false), None);
        assert_eq!(rx.poll(), None);
        assert!(relay.queue.is_empty() && relay.in_flight.is_none());
    }

    #[test]
    fn a_queued_command_can_be_removed_but_not_one_in_flight() {
        let (mut tx, _rx) = control_mailbox();
        let mut relay = Relay::default();
        relay.push(1, ControlCommand::Stop);
        relay.push(2, ControlCommand::Resume);
        relay.step(&mut tx, 0, true);
        assert_eq!(relay.in_flight(), Some(1));
        assert!(!relay.remove_queued(1));
        assert!(relay.remove_queued(2));
        assert!(relay.queue.is_empty());
    }

    fn cell(tag: &str) -> String {
        format!("unit-{tag}-{}", std::process::id())
    }

    /// Sends `request` as a raw client, runs `serve` (the server, on this thread) until a reply
    /// comes, and returns it.
    fn raw_request(cell: &str, request: ControlRequest, mut serve: impl FnMut()) -> ControlReply {
        let (node, _) = open_node(CTL_NODE).unwrap();
        let name = service_name(&control_service_name(cell).unwrap()).unwrap();
        let factory = node
            .service_builder(&name)
            .request_response::<ControlRequest, ControlReply>()
            .open()
            .unwrap();
        let client = factory.client_builder().create().unwrap();
        let pending = client.send_copy(request).unwrap();
        for _ in 0..1000 {
            serve();
            if let Some(r) = pending.receive().unwrap() {
                return *r.payload();
            }
            thread::sleep(Duration::from_millis(1));
        }
        panic!("no reply");
    }

    #[test]
    fn the_server_refuses_bad_requests_before_the_rt_thread_sees_them() {
        let cell = cell("ctl-bad");
        let mut server = ControlServer::open(&cell).unwrap();
        assert_eq!(server.service_name(), format!("pmc/{cell}/control"));
        let (mut tx, mut rx) = control_mailbox();
        let bad = [
            (
                ControlRequest::new(11, ControlCommand::Override(1.5)),
                ControlReplyCode::Outcome(ControlOutcome::OverrideOutOfRange),
                "refused: override K = 1.5 is outside [0.01, 1]",
            ),
            (
                ControlRequest::new(12, ControlCommand::Override(f64::NAN)),
                ControlReplyCode::Outcome(ControlOutcome::OverrideOutOfRange),
                "refused: override K = NaN is not a finite number",
            ),
            (
                ControlRequest {
                    command: 99,
                    ..ControlRequest::new(13, ControlCommand::Stop)
                },
                ControlReplyCode::UnknownCommand,
                "refused: unknown command code 99",
            ),
            (
                ControlRequest {
                    schema_version: 7,
                    ..ControlRequest::new(14, ControlCommand::Stop)
                },
                ControlReplyCode::SchemaVersion,
                "refused: request schema version = 7",
            ),
        ];
        for (request, code, text) in bad {
            let mut events = Vec::new();
            let reply = raw_request(&cell, request, || {
                server.serve(&mut tx, 0, true, None, |e| events.push(e.clone()));
            });
            assert_eq!(reply.request_id, request.request_id);
            assert_eq!(reply.code(), Some(code));
            assert!(!reply.is_accepted());
            assert!(reply.reason_text().starts_with(text), "{reply:?}");
            assert_eq!(rx.poll(), None, "reached the RT thread: {reply:?}");
            assert_eq!(events.len(), 1, "{events:?}");
            assert!(events[0].to_string().contains(text), "{}", events[0]);
        }
        assert_eq!(server.pending(), 0);
    }

    #[test]
    fn the_server_relays_a_command_and_answers_with_the_outcome_and_the_state() {
        let cell = cell("ctl-ok");
        let mut server = ControlServer::open(&cell).unwrap();
        let (mut tx, mut rx) = control_mailbox();
        let state = TelemetrySample {
            tick: 77,
            speed_override: 0.25,
            speed_rate: 0.5,
            path_state: pmc_proto::telemetry::PATH_OVERRIDE_RAMP,
            ..TelemetrySample::default()
        };
        let mut events = Vec::new();
        let request = ControlRequest::new(21, ControlCommand::Override(0.25));
        let reply = raw_request(&cell, request, || {
            // The RT thread's part: take the command, decide it.
            if let Some((seq, cmd)) = rx.poll() {
                assert_eq!(cmd, ControlCommand::Override(0.25));
                rx.report(seq, ControlOutcome::Accepted);
            }
            server.serve(&mut tx, 0, true, Some(&state), |e| events.push(e.clone()));
        });
        assert!(reply.is_accepted(), "{reply:?}");
        assert_eq!(reply.reason_text(), "accepted");
        assert_eq!(
            (reply.tick, reply.speed_override, reply.speed_rate),
            (77, 0.25, 0.5)
        );
        assert!(reply.has_state());
        assert_eq!(
            events.iter().map(ToString::to_string).collect::<Vec<_>>(),
            [format!(
                "override 0.25 (request 0x15, pid {}) accepted",
                std::process::id()
            )]
        );
        assert_eq!(server.pending(), 0);
    }

    #[test]
    fn send_control_checks_the_reply() {
        let request = ControlRequest::new(5, ControlCommand::Stop);
        let ok = ControlReply::new(
            5,
            1,
            &ControlAnswer::Outcome(ControlOutcome::Accepted),
            None,
        );
        assert!(check_reply(ok, &request, "pmc/x/control").is_ok());
        let e = check_reply(
            ControlReply {
                schema_version: 2,
                ..ok
            },
            &request,
            "pmc/x/control",
        )
        .unwrap_err();
        assert!(e.to_string().contains("schema version 2"), "{e}");
        let e = check_reply(
            ControlReply {
                request_id: 6,
                ..ok
            },
            &request,
            "pmc/x/control",
        )
        .unwrap_err();
        assert!(
            e.to_string().contains("answers request 0x6, not 0x5"),
            "{e}"
        );
        let e =
            check_reply(ControlReply { command: 2, ..ok }, &request, "pmc/x/control").unwrap_err();
        assert!(e.to_string().contains("command code 2, not 1"), "{e}");
    }

    #[test]
    fn without_an_executor_send_control_says_so() {
        let cell = cell("ctl-none");
        let e = send_control(&cell, ControlCommand::Stop, Duration::from_millis(100)).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!(
                "no executor is listening on service pmc/{cell}/control: start `pmc executor` \
                 (without --no-ipc) with this cell's rt-config/cell.toml, or check the cell name"
            )
        );
    }
}
