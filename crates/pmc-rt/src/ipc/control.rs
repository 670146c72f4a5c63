//! The payloads of the control service (`pmc/<cell>/control`): the operator's command and the
//! executor's answer. Pure code: no port, no clock.
//!
//! One [`ControlRequest`] carries one [`ControlCommand`] (its code and, for an override, `K`);
//! the executor answers with one [`ControlReply`]: the [`ControlAnswer`] as a code and a text,
//! and the state its latest telemetry sample showed. Both are `#[repr(C)]`, hold only integers,
//! `f64`s and byte arrays (every bit pattern is a valid value) and carry
//! [`CONTROL_IPC_SCHEMA_VERSION`]; their iceoryx2 type names are fixed (`pmc::ControlRequest`,
//! `pmc::ControlReply`). The executor trusts nothing in a request: [`ControlRequest::command`]
//! checks the schema, the code and `K` before anything reaches the RT thread.

use std::fmt;

use iceoryx2::prelude::ZeroCopySend;

use super::table::{fixed_text, write_fixed};
use crate::rt::{ControlCommand, ControlOutcome, OVERRIDE_MIN};
use pmc_proto::telemetry::{
    PATH_MOTION_DONE, PATH_ON_SCHEDULE, PATH_OVERRIDE_RAMP, PATH_RESUMING, PATH_STOP_AT_CYCLE_END,
    PATH_STOPPED, PATH_STOPPING, TelemetrySample,
};

/// Version of the layouts of [`ControlRequest`] and [`ControlReply`]; bump on any change. The
/// executor refuses a request of another version, `pmc ctl` a reply of another.
pub const CONTROL_IPC_SCHEMA_VERSION: u32 = 1;

/// Bytes of [`ControlReply::reason`].
pub const CONTROL_REASON_LEN: usize = 128;

/// How long the executor waits for the RT thread to decide a command before it withdraws the
/// command and answers [`ControlAnswer::NoAnswer`] (ms): 500 periods at 2 ms.
pub const CONTROL_DECISION_TIMEOUT_MS: u64 = 1000;

/// One command. 32 bytes, no implicit padding.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("pmc::ControlRequest")]
pub struct ControlRequest {
    /// [`CONTROL_IPC_SCHEMA_VERSION`] of the sender.
    pub schema_version: u32,
    /// Process id of the sender, for the executor's log.
    pub sender_pid: u32,
    /// Chosen by the sender (pid << 32 | serial), echoed in [`ControlReply::request_id`].
    pub request_id: u64,
    /// The speed override `K` of an override command (`command` = 4); ignored otherwise.
    pub override_k: f64,
    /// [`ControlCommand::code`]: 1 stop, 2 resume, 3 stop-at-cycle-end, 4 override.
    pub command: u8,
    /// Zero.
    pub reserved: [u8; 7],
}

impl ControlRequest {
    /// The request for `command`.
    pub fn new(request_id: u64, command: ControlCommand) -> Self {
        Self {
            schema_version: CONTROL_IPC_SCHEMA_VERSION,
            sender_pid: std::process::id(),
            request_id,
            override_k: match command {
                ControlCommand::Override(k) => k,
                _ => 0.0,
            },
            command: command.code(),
            reserved: [0; 7],
        }
    }

    /// The command, checked: this schema version, a known code, and for an override a finite
    /// `K` within `[OVERRIDE_MIN, 1]`. The refusal otherwise, to answer at once.
    pub fn command(&self) -> Result<ControlCommand, ControlAnswer> {
        if self.schema_version != CONTROL_IPC_SCHEMA_VERSION {
            return Err(ControlAnswer::SchemaVersion {
                found: self.schema_version,
            });
        }
        let command = ControlCommand::from_code(self.command, self.override_k)
            .ok_or(ControlAnswer::UnknownCommand { code: self.command })?;
        if let ControlCommand::Override(k) = command {
            if !(OVERRIDE_MIN..=1.0).contains(&k) {
                return Err(ControlAnswer::OverrideOutOfRange { k });
            }
        }
        Ok(command)
    }
}

/// An answer's code as sent in [`ControlReply::outcome`]: the RT thread's outcomes keep their
/// own numbers ([`ControlOutcome::code`], 1 to 99, so an outcome added there needs nothing
/// here); the executor's own refusals are 101 and up. Codes are never reused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ControlReplyCode {
    /// The RT thread's outcome, or the executor's check that gives the same reason (an
    /// override out of range: [`ControlOutcome::OverrideOutOfRange`]; the loop ended:
    /// [`ControlOutcome::Stopping`]).
    Outcome(ControlOutcome),
    /// 101: the request names no command this executor knows.
    UnknownCommand,
    /// 102: the request's schema version is not this executor's.
    SchemaVersion,
    /// 103: the RT loop did not decide within [`CONTROL_DECISION_TIMEOUT_MS`].
    NoAnswer,
}

impl ControlReplyCode {
    /// The byte on the wire.
    pub fn to_u8(self) -> u8 {
        match self {
            Self::Outcome(o) => o.code(),
            Self::UnknownCommand => 101,
            Self::SchemaVersion => 102,
            Self::NoAnswer => 103,
        }
    }

    /// The code of a [`ControlReply::outcome`]; `None` for 0 or a number unknown to this build.
    pub fn from_u8(code: u8) -> Option<Self> {
        match code {
            101 => Some(Self::UnknownCommand),
            102 => Some(Self::SchemaVersion),
            103 => Some(Self::NoAnswer),
            c => ControlOutcome::from_code(c).map(Self::Outcome),
        }
    }
}

/// What the executor answers to one command. `Copy`, no `String`: formatted into the reply
/// without allocating.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ControlAnswer {
    /// The RT thread's decision ([`ControlOutcome::Accepted`] among them).
    Outcome(ControlOutcome),
    /// The executor's check: an override `K` that is not finite or outside
    /// `[OVERRIDE_MIN, 1]`; it never reached the RT thread.
    OverrideOutOfRange {
        /// The `K` received.
        k: f64,
    },
    /// The request's command code is none of 1 to 4.
    UnknownCommand {
        /// The code received.
        code: u8,
    },
    /// The request's schema version is not [`CONTROL_IPC_SCHEMA_VERSION`].
    SchemaVersion {
        /// The version received.
        found: u32,
    },
    /// The RT loop did not decide in time.
    NoAnswer {
        /// How long the executor waited (ms): its limit when it gave up, or the wait until the
        /// loop ended.
        waited_ms: u64,
        /// Whether the RT loop took the command (then it may still act on it) or the executor
        /// withdrew it (then it never will).
        taken: bool,
    },
    /// The RT loop has ended (the executor is shutting down); the command was not acted on.
    LoopEnded,
}

impl ControlAnswer {
    /// The stable code sent with the answer.
    pub fn code(&self) -> ControlReplyCode {
        match *self {
            Self::Outcome(o) => ControlReplyCode::Outcome(o),
            Self::OverrideOutOfRange { .. } => {
                ControlReplyCode::Outcome(ControlOutcome::OverrideOutOfRange)
            }
            Self::UnknownCommand { .. } => ControlReplyCode::UnknownCommand,
            Self::SchemaVersion { .. } => ControlReplyCode::SchemaVersion,
            Self::NoAnswer { .. } => ControlReplyCode::NoAnswer,
            Self::LoopEnded => ControlReplyCode::Outcome(ControlOutcome::Stopping),
        }
    }

    /// Whether the command was accepted.
    pub fn is_accepted(&self) -> bool {
        *self == Self::Outcome(ControlOutcome::Accepted)
    }
}

impl fmt::Display for ControlAnswer {
    /// What an operator reads: `accepted`, `refused: ...` or `not answered: ...`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Outcome(o) => write!(f, "{o}"),
            Self::OverrideOutOfRange { k } if k.is_finite() => write!(
                f,
                "refused: override K = {} is outside [{OVERRIDE_MIN}, 1]",
                Short(k)
            ),
            Self::OverrideOutOfRange { k } => {
                write!(f, "refused: override K = {k} is not a finite number")
            }
            Self::UnknownCommand { code } => write!(
                f,
                "refused: unknown command code {code} (1 stop, 2 resume, 3 stop-at-cycle-end, \
                 4 override)"
            ),
            Self::SchemaVersion { found } => write!(
                f,
                "refused: request schema version = {found}, but the executor speaks version \
                 {CONTROL_IPC_SCHEMA_VERSION}"
            ),
            Self::NoAnswer {
                waited_ms,
                taken: false,
            } => write!(
                f,
                "not answered: the RT loop did not answer in {} s; the command was withdrawn \
                 and will not be acted on",
                waited_ms as f64 / 1000.0
            ),
            Self::NoAnswer {
                waited_ms,
                taken: true,
            } => write!(
                f,
                "not answered: the RT loop took the command but did not decide it in {} s; \
                 watch its telemetry",
                waited_ms as f64 / 1000.0
            ),
            Self::LoopEnded => f.write_str(
                "refused: the RT loop has ended (the executor is shutting down); not acted on",
            ),
        }
    }
}

/// An `f64` as typed (`1.5`), in exponent form when very large or small (`-1e300`), so a
/// value fits a reply's reason.
struct Short(f64);

impl fmt::Display for Short {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let a = self.0.abs();
        if a == 0.0 || (1e-6..1e9).contains(&a) {
            write!(f, "{}", self.0)
        } else {
            write!(f, "{:e}", self.0)
        }
    }
}

/// The name of a [`TelemetrySample::path_state`] code, as `pmc monitor` and `pmc ctl` show it.
pub fn path_state_name(code: u8) -> &'static str {
    match code {
        PATH_ON_SCHEDULE => "on schedule",
        PATH_STOPPING => "stopping",
        PATH_STOPPED => "stopped on path",
        PATH_RESUMING => "resuming",
        PATH_STOP_AT_CYCLE_END => "stop at cycle end",
        PATH_MOTION_DONE => "motion done",
        PATH_OVERRIDE_RAMP => "override ramp",
        _ => "unknown",
    }
}

/// The executor's answer to one command. 168 bytes, no implicit padding.
#[repr(C)]
#[derive(Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("pmc::ControlReply")]
pub struct ControlReply {
    /// [`CONTROL_IPC_SCHEMA_VERSION`] of the executor.
    pub schema_version: u32,
    /// [`ControlReplyCode::to_u8`]; read it with [`ControlReply::code`].
    pub outcome: u8,
    /// The request's command code, echoed.
    pub command: u8,
    /// [`TelemetrySample::path_state`] of the sample below.
    pub path_state: u8,
    /// 1 if the state fields come from a telemetry sample (tick `tick`), 0 if the executor had
    /// none yet.
    pub state_known: u8,
    /// The request's [`ControlRequest::request_id`].
    pub request_id: u64,
    /// Tick of the latest telemetry sample the executor had when it answered.
    pub tick: u64,
    /// [`TelemetrySample::speed_rate`] of that sample.
    pub speed_rate: f64,
    /// [`TelemetrySample::speed_override`] of that sample.
    pub speed_override: f64,
    /// The answer as text (`accepted`, `refused: ...`): UTF-8, NUL padded, cut with `...` if
    /// longer. Read it with [`ControlReply::reason_text`].
    pub reason: [u8; CONTROL_REASON_LEN],
}

impl ControlReply {
    /// The reply to request `request_id` (command code `command`) with `answer`, and the state
    /// of `state`, the latest telemetry sample, if any.
    pub fn new(
        request_id: u64,
        command: u8,
        answer: &ControlAnswer,
        state: Option<&TelemetrySample>,
    ) -> Self {
        let mut reply = Self {
            schema_version: CONTROL_IPC_SCHEMA_VERSION,
            outcome: answer.code().to_u8(),
            command,
            path_state: state.map_or(0, |s| s.path_state),
            state_known: u8::from(state.is_some()),
            request_id,
            tick: state.map_or(0, |s| s.tick),
            speed_rate: state.map_or(0.0, |s| s.speed_rate),
            speed_override: state.map_or(0.0, |s| s.speed_override),
            reason: [0; CONTROL_REASON_LEN],
        };
        write_fixed(&mut reply.reason, answer);
        reply
    }

    /// Whether the executor accepted the command (`outcome == 1`; any other byte is a refusal).
    pub fn is_accepted(&self) -> bool {
        self.outcome == ControlOutcome::Accepted.code()
    }

    /// The answer's code, `None` if unknown to this build.
    pub fn code(&self) -> Option<ControlReplyCode> {
        ControlReplyCode::from_u8(self.outcome)
    }

    /// Whether the state fields hold a telemetry sample's values (`state_known == 1`).
    pub fn has_state(&self) -> bool {
        self.state_known == 1
    }

    /// The answer's text up to the first NUL; only its valid UTF-8 prefix if a peer sent
    /// invalid bytes.
    pub fn reason_text(&self) -> &str {
        fixed_text(&self.reason)
    }
}

impl Default for ControlReply {
    fn default() -> Self {
        Self {
            schema_version: 0,
            outcome: 0,
            command: 0,
            path_state: 0,
            state_known: 0,
            request_id: 0,
            tick: 0,
            speed_rate: 0.0,
            speed_override: 0.0,
            reason: [0; CONTROL_REASON_LEN],
        }
    }
}

impl fmt::Debug for ControlReply {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ControlReply")
            .field("schema_version", &self.schema_version)
            .field("outcome", &self.outcome)
            .field("command", &self.command)
            .field("request_id", &format_args!("{:#x}", self.request_id))
            .field("state_known", &self.state_known)
            .field("tick", &self.tick)
            .field("path_state", &self.path_state)
            .field("speed_rate", &self.speed_rate)
            .field("speed_override", &self.speed_override)
            .field("reason", &self.reason_text())
            .finish()
    }
}

// The layouts docs/ipc.md documents, without implicit padding.
const _: () = {
    use std::mem::{align_of, offset_of, size_of};
    assert!(size_of::<ControlRequest>() == 32 && align_of::<ControlRequest>() == 8);
    assert!(offset_of!(ControlRequest, override_k) == 16);
    assert!(offset_of!(ControlRequest, command) == 24);
    assert!(size_of::<ControlReply>() == 40 + CONTROL_REASON_LEN);
    assert!(align_of::<ControlReply>() == 8);
    assert!(offset_of!(ControlReply, request_id) == 8);
    assert!(offset_of!(ControlReply, reason) == 40);
};

#[cfg(test)]
mod tests {
    use super::*;

    fn request(command: u8, k: f64) -> ControlRequest {
        ControlRequest {
            command,
            override_k: k,
            ..ControlRequest::new(7, ControlCommand::Stop)
        }
    }

    #[test]
    fn a_request_carries_its_command_and_checks_it() {
        for cmd in [
            ControlCommand::Stop,
            ControlCommand::Resume,
            ControlCommand::StopAtCycleEnd,
            ControlCommand::Override(0.5),
            ControlCommand::Override(OVERRIDE_MIN),
            ControlCommand::Override(1.0),
        ] {
            let r = ControlRequest::new(9, cmd);
            assert_eq!(r.schema_version, CONTROL_IPC_SCHEMA_VERSION);
            assert_eq!(r.request_id, 9);
            assert_eq!(r.command(), Ok(cmd));
        }
        // K is ignored for the other commands.
        assert_eq!(request(1, f64::NAN).command(), Ok(ControlCommand::Stop));
    }

    #[test]
    fn bad_requests_are_refused_with_the_value() {
        let cases: [(ControlRequest, ControlAnswer, &str); 6] = [
            (
                request(4, 1.5),
                ControlAnswer::OverrideOutOfRange { k: 1.5 },
                "refused: override K = 1.5 is outside [0.01, 1]",
            ),
            (
                request(4, 0.0),
                ControlAnswer::OverrideOutOfRange { k: 0.0 },
                "refused: override K = 0 is outside [0.01, 1]",
            ),
            (
                request(4, -0.5),
                ControlAnswer::OverrideOutOfRange { k: -0.5 },
                "refused: override K = -0.5 is outside [0.01, 1]",
            ),
            (
                request(4, f64::INFINITY),
                ControlAnswer::OverrideOutOfRange { k: f64::INFINITY },
                "refused: override K = inf is not a finite number",
            ),
            (
                request(0, 1.0),
                ControlAnswer::UnknownCommand { code: 0 },
                "refused: unknown command code 0 (1 stop, 2 resume, 3 stop-at-cycle-end, 4 \
                 override)",
            ),
            (
                ControlRequest {
                    schema_version: 9,
                    ..request(1, 0.0)
                },
                ControlAnswer::SchemaVersion { found: 9 },
                "refused: request schema version = 9, but the executor speaks version 1",
            ),
        ];
        for (r, answer, text) in cases {
            assert_eq!(r.command(), Err(answer));
            assert_eq!(answer.to_string(), text);
        }
        let nan = request(4, f64::NAN).command().unwrap_err();
        assert!(matches!(nan, ControlAnswer::OverrideOutOfRange { k } if k.is_nan()));
        assert_eq!(
            nan.to_string(),
            "refused: override K = NaN is not a finite number"
        );
        assert_eq!(
            nan.code(),
            ControlReplyCode::Outcome(ControlOutcome::OverrideOutOfRange)
        );
        assert_eq!(
            ControlAnswer::OverrideOutOfRange { k: -1.0e300 }.to_string(),
            "refused: override K = -1e300 is outside [0.01, 1]"
        );
    }

    #[test]
    fn every_answer_fits_and_codes_round_trip() {
        let mut answers: Vec<ControlAnswer> = ControlOutcome::ALL
            .into_iter()
            .map(ControlAnswer::Outcome)
            .collect();
        answers.extend([
            ControlAnswer::OverrideOutOfRange { k: -1.0e300 },
            ControlAnswer::OverrideOutOfRange { k: f64::NAN },
            ControlAnswer::UnknownCommand { code: 255 },
            ControlAnswer::SchemaVersion { found: u32::MAX },
            ControlAnswer::NoAnswer {
                waited_ms: 1000,
                taken: false,
            },
            ControlAnswer::NoAnswer {
                waited_ms: 2000,
                taken: true,
            },
            ControlAnswer::LoopEnded,
        ]);
        for a in &answers {
            let text = a.to_string();
            assert!(
                text.len() <= CONTROL_REASON_LEN,
                "{} bytes: {text}",
                text.len()
            );
            let r = ControlReply::new(3, 4, a, None);
            assert_eq!(r.reason_text(), text);
            assert_eq!(r.code(), Some(a.code()));
            assert_eq!(r.is_accepted(), a.is_accepted());
            assert_eq!((r.request_id, r.command, r.has_state()), (3, 4, false));
        }
        // The RT thread's outcomes keep their codes on the wire.
        for o in ControlOutcome::ALL {
            assert!(o.code() < 100, "{o:?}");
            assert_eq!(ControlAnswer::Outcome(o).code().to_u8(), o.code());
        }
        for a in &answers {
            assert_eq!(ControlReplyCode::from_u8(a.code().to_u8()), Some(a.code()));
        }
        assert_eq!(ControlReplyCode::UnknownCommand.to_u8(), 101);
        assert_eq!(ControlReplyCode::SchemaVersion.to_u8(), 102);
        assert_eq!(ControlReplyCode::NoAnswer.to_u8(), 103);
        assert_eq!(ControlReplyCode::from_u8(0), None);
        assert_eq!(ControlReplyCode::from_u8(100), None);
        assert_eq!(ControlReplyCode::from_u8(104), None);
        assert!(!ControlReply::default().is_accepted());
        assert_eq!(
            ControlAnswer::NoAnswer {
                waited_ms: 1000,
                taken: false
            }
            .to_string(),
            "not answered: the RT loop did not answer in 1 s; the command was withdrawn and will \
             not be acted on"
        );
    }

    #[test]
    fn a_reply_carries_the_state_of_the_latest_sample() {
        let s = TelemetrySample {
            tick: 1234,
            path_state: PATH_STOPPING,
            speed_rate: 0.25,
            speed_override: 0.5,
            ..TelemetrySample::default()
        };
        let r = ControlReply::new(
            1,
            1,
            &ControlAnswer::Outcome(ControlOutcome::Accepted),
            Some(&s),
        );
        assert!(r.is_accepted() && r.has_state());
        assert_eq!(r.reason_text(), "accepted");
        assert_eq!((r.tick, r.path_state), (1234, PATH_STOPPING));
        assert_eq!((r.speed_rate, r.speed_override), (0.25, 0.5));
        assert_eq!(path_state_name(r.path_state), "stopping");
    }

    #[test]
    fn path_states_have_names() {
        let names: Vec<&str> = (0..=7).map(path_state_name).collect();
        assert_eq!(
            names,
            [
                "on schedule",
                "stopping",
                "stopped on path",
                "resuming",
                "stop at cycle end",
                "motion done",
                "override ramp",
                "unknown"
            ]
        );
    }
}
