//! What the two request-response services (`pmc/<cell>/table`, `pmc/<cell>/control`) share:
//! the error of opening the executor's server, and the client's wait for its one reply.

use std::thread;
use std::time::{Duration, Instant};

use iceoryx2::service::builder::request_response::{
    RequestResponseOpenError, RequestResponseOpenOrCreateError,
};
use iceoryx2::service::port_factory::server::ServerCreateError;

use super::node::{CellNameError, NodeOpenError};

/// How often a client looks for its reply.
const REPLY_POLL: Duration = Duration::from_millis(1);

/// How often a client, while waiting, checks that the executor's process is alive.
const LIVENESS_CHECK: Duration = Duration::from_millis(100);

/// Error of opening an executor's server (`TableServer::open`, `ControlServer::open`).
#[derive(Debug, thiserror::Error)]
pub enum ServerOpenError {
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
        reason: RequestResponseOpenOrCreateError,
    },
    /// The server port cannot be created; `ExceedsMaxSupportedServers` means another executor
    /// already serves this cell.
    #[error("service {service}: cannot create the server: {reason:?}{}", server_hint(*reason))]
    Server {
        /// The service name.
        service: String,
        /// iceoryx2's reason.
        reason: ServerCreateError,
    },
}

fn server_hint(e: ServerCreateError) -> &'static str {
    match e {
        ServerCreateError::ExceedsMaxSupportedServers => {
            " (another executor already serves this cell)"
        }
        _ => "",
    }
}

/// What a client's message adds to iceoryx2's reason for not opening a service.
pub(crate) fn open_hint(e: RequestResponseOpenError) -> &'static str {
    match e {
        RequestResponseOpenError::IncompatibleRequestOrResponseType => {
            " (the executor runs a pmc build with other payload types)"
        }
        RequestResponseOpenError::InsufficientPermissions => {
            " (the executor runs as another user; see docs/ipc.md, Permissions)"
        }
        _ => "",
    }
}

/// How a client's wait ended without a reply.
#[derive(Debug)]
pub(crate) enum NoReply<E> {
    /// The server closed the request or went away.
    Gone,
    /// The timeout passed.
    Timeout,
    /// Receiving failed.
    Failed(E),
}

/// Polls `receive` until it gives the reply, `connected` says the server is gone, or `timeout`
/// passes. A server that drops the request closes the connection; one that dies holding it
/// (SIGKILL, crash) leaves it open, so every [`LIVENESS_CHECK`] `cleanup` removes dead nodes
/// (the dead executor's node takes its server with it). A reply that arrived just before the
/// server closed the request is still taken.
pub(crate) fn wait_for_reply<R, E>(
    timeout: Duration,
    mut receive: impl FnMut() -> Result<Option<R>, E>,
    mut connected: impl FnMut() -> bool,
    mut cleanup: impl FnMut(),
) -> Result<R, NoReply<E>> {
    let deadline = Instant::now() + timeout;
    let mut next_liveness_check = Instant::now() + LIVENESS_CHECK;
    loop {
        if let Some(reply) = receive().map_err(NoReply::Failed)? {
            return Ok(reply);
        }
        let now = Instant::now();
        if now >= next_liveness_check {
            next_liveness_check = now + LIVENESS_CHECK;
            cleanup();
        }
        if !connected() {
            return match receive().map_err(NoReply::Failed)? {
                Some(reply) => Ok(reply),
                None => Err(NoReply::Gone),
            };
        }
        if now >= deadline {
            return Err(NoReply::Timeout);
        }
        thread::sleep(REPLY_POLL.min(deadline - now));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;

    #[test]
    fn the_wait_ends_with_the_reply_the_server_s_going_or_the_timeout() {
        let polls = Cell::new(0);
        let got: Result<u8, NoReply<()>> = wait_for_reply(
            Duration::from_secs(5),
            || {
                polls.set(polls.get() + 1);
                Ok((polls.get() == 3).then_some(7))
            },
            || true,
            || {},
        );
        assert!(matches!(got, Ok(7)));
        // Gone, but the reply came just before: taken.
        let late = Cell::new(false);
        let got: Result<u8, NoReply<()>> = wait_for_reply(
            Duration::from_secs(5),
            || Ok(late.get().then_some(9)),
            || {
                late.set(true);
                false
            },
            || {},
        );
        assert!(matches!(got, Ok(9)));
        let got: Result<u8, NoReply<()>> =
            wait_for_reply(Duration::from_secs(5), || Ok(None), || false, || {});
        assert!(matches!(got, Err(NoReply::Gone)));
        let got: Result<u8, NoReply<()>> =
            wait_for_reply(Duration::from_millis(20), || Ok(None), || true, || {});
        assert!(matches!(got, Err(NoReply::Timeout)));
        let got: Result<u8, NoReply<&str>> =
            wait_for_reply(Duration::from_secs(5), || Err("broken"), || true, || {});
        assert!(matches!(got, Err(NoReply::Failed("broken"))));
    }
}
