//! The operator's commands to the RT thread (stop on the path, resume, stop at the cycle's end,
//! speed override): one word each way, lock-free and allocation-free on the RT side.
//!
//! ```text
//!  non-RT  --- command (AtomicU64: seq 24 | code 8 | K as f32 32, Release) -->  RT
//!  sender  <-- outcome (AtomicU64: seq 24 | outcome 8, Release) -------------   RT
//! ```
//!
//! A command is one word, so the RT thread never reads half of one. The sender numbers its
//! commands; the RT thread acts on a sequence number it has not seen yet (at most one per tick)
//! and writes the outcome under the same number. A command sent before the RT thread took the
//! previous one replaces it (the latest operator's word counts); its sender sees the replaced
//! number's outcome never appear, and `ControlSender::outcome` tells which number was decided.
//!
//! The RT thread takes a command by swapping its word for 0 (`compare_exchange`, no loop), so a
//! sender that gives up waiting can withdraw a command exactly (`ControlSender::withdraw`): it is
//! either taken (and decided) or withdrawn (and never acted on), never both. `K` crosses as an
//! `f32`, rounded to stay within `[OVERRIDE_MIN, 1]` when it was within it as an `f64`.

use core::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// Smallest speed override: 1 %. Below it the cell is better stopped (`stop`).
pub const OVERRIDE_MIN: f64 = 0.01;

/// What the operator asks of the running cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ControlCommand {
    /// A controlled stop along the path (IEC 60204-1 category 2): decelerate to rest on the
    /// path, then hold there, power kept.
    Stop,
    /// Accelerate along the path back to the schedule (at the current override).
    Resume,
    /// Run to the end of the current cycle, then hold at the table's start.
    StopAtCycleEnd,
    /// Speed override `K`, `OVERRIDE_MIN <= K <= 1`: table time runs at `K` times real time.
    Override(f64),
}

impl ControlCommand {
    /// The byte that codes the command's kind on the wire and in the mailbox.
    pub const fn code(&self) -> u8 {
        match self {
            Self::Stop => 1,
            Self::Resume => 2,
            Self::StopAtCycleEnd => 3,
            Self::Override(_) => 4,
        }
    }

    /// The command of `code` with override `k` (ignored for the others); `None` for no code.
    pub fn from_code(code: u8, k: f64) -> Option<Self> {
        Some(match code {
            1 => Self::Stop,
            2 => Self::Resume,
            3 => Self::StopAtCycleEnd,
            4 => Self::Override(k),
            _ => return None,
        })
    }

    /// The name used by `pmc ctl`.
    pub const fn name(&self) -> &'static str {
        match self {
            Self::Stop => "stop",
            Self::Resume => "resume",
            Self::StopAtCycleEnd => "stop-at-cycle-end",
            Self::Override(_) => "override",
        }
    }
}

/// How the RT thread decided on a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ControlOutcome {
    /// Taken: the loop acts on it from this tick.
    Accepted,
    /// The running table has no path data (a v1 table): it cannot be re-timed, so neither an
    /// override nor a stop on the path is possible. Re-plan it (`pmc plan` writes v2).
    NoPathData,
    /// No table is running: nothing to stop, resume or slow down.
    NotRunning,
    /// The override is outside `[OVERRIDE_MIN, 1]` or not finite.
    OverrideOutOfRange,
    /// The drives are being quick-stopped or disabled: the cell takes no commands.
    Stopping,
    /// Resume while the cell is not stopped (nothing to resume).
    NotStopped,
    /// Stop at the cycle's end, but the running table is not at rest at its start: holding
    /// there would jump the speed. Stop on the path instead (`pmc ctl stop`).
    NoRestAtCycleEnd,
}

impl core::fmt::Display for ControlCommand {
    /// `stop`, `resume`, `stop-at-cycle-end`, `override 0.5`.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Override(k) => write!(f, "override {k}"),
            other => f.write_str(other.name()),
        }
    }
}

impl ControlOutcome {
    /// Every outcome, in code order.
    pub const ALL: [Self; 7] = [
        Self::Accepted,
        Self::NoPathData,
        Self::NotRunning,
        Self::OverrideOutOfRange,
        Self::Stopping,
        Self::NotStopped,
        Self::NoRestAtCycleEnd,
    ];

    /// The byte that codes it.
    pub const fn code(self) -> u8 {
        match self {
            Self::Accepted => 1,
            Self::NoPathData => 2,
            Self::NotRunning => 3,
            Self::OverrideOutOfRange => 4,
            Self::Stopping => 5,
            Self::NotStopped => 6,
            Self::NoRestAtCycleEnd => 7,
        }
    }

    /// The outcome of `code`.
    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|o| o.code() == code)
    }

    /// What an operator reads.
    pub const fn text(self) -> &'static str {
        match self {
            Self::Accepted => "accepted",
            Self::NoPathData => {
                "refused: the running table has no path data (format v1); re-plan it with pmc plan"
            }
            Self::NotRunning => "refused: no table is running",
            Self::OverrideOutOfRange => "refused: the override must be within [0.01, 1]",
            Self::Stopping => "refused: the drives are being stopped",
            Self::NotStopped => "refused: the cell is not stopped, nothing to resume",
            Self::NoRestAtCycleEnd => {
                "refused: the table is not at rest at its cycle's end; stop on the path instead"
            }
        }
    }
}

impl core::fmt::Display for ControlOutcome {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.text())
    }
}

const SEQ_MASK: u64 = 0xFF_FFFF;

/// `k` as the mailbox's `f32`: the nearest one, moved one step inwards if rounding took an
/// override within `[OVERRIDE_MIN, 1]` outside it (`0.01` has no `f32` and rounds below it).
fn override_f32(k: f64) -> f32 {
    let k32 = k as f32;
    if (OVERRIDE_MIN..=1.0).contains(&k) && f64::from(k32) < OVERRIDE_MIN {
        // Positive and finite: the next larger f32 is the next bit pattern.
        f32::from_bits(k32.to_bits() + 1)
    } else {
        k32
    }
}

struct Shared {
    command: AtomicU64,
    outcome: AtomicU64,
}

/// The non-RT side: sends commands, reads their outcomes.
pub struct ControlSender {
    shared: Arc<Shared>,
    next_seq: u32,
    /// The last word stored, for [`ControlSender::withdraw`].
    last_word: u64,
}

/// The RT side: takes at most one new command per call, reports its outcome.
pub struct ControlReceiver {
    shared: Arc<Shared>,
    seen_seq: u32,
}

impl core::fmt::Debug for ControlReceiver {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ControlReceiver")
            .field("seen_seq", &self.seen_seq)
            .finish()
    }
}

/// A connected pair (allocates: call before the RT thread starts).
pub fn control_mailbox() -> (ControlSender, ControlReceiver) {
    let shared = Arc::new(Shared {
        command: AtomicU64::new(0),
        outcome: AtomicU64::new(0),
    });
    (
        ControlSender {
            shared: Arc::clone(&shared),
            next_seq: 1,
            last_word: 0,
        },
        ControlReceiver {
            shared,
            seen_seq: 0,
        },
    )
}

impl ControlSender {
    /// Posts `cmd`; returns its sequence number (1 to 2^24 - 1, wrapping, never 0).
    pub fn send(&mut self, cmd: ControlCommand) -> u32 {
        let seq = self.next_seq;
        self.next_seq = if u64::from(seq) >= SEQ_MASK {
            1
        } else {
            seq + 1
        };
        let k = match cmd {
            ControlCommand::Override(k) => override_f32(k),
            _ => 0.0,
        };
        let word = (u64::from(seq) << 40) | (u64::from(cmd.code()) << 32) | u64::from(k.to_bits());
        // SYNC POINT: Release pairs with the Acquire load in `ControlReceiver::poll`.
        self.shared.command.store(word, Ordering::Release);
        self.last_word = word;
        seq
    }

    /// Takes back command `seq` if the RT thread has not taken it yet: `true` if withdrawn (it
    /// will never be acted on), `false` if it was taken (its outcome comes), replaced by a later
    /// command, or is not the last one sent.
    pub fn withdraw(&mut self, seq: u32) -> bool {
        let word = self.last_word;
        if seq == 0 || (word >> 40) as u32 != seq {
            return false;
        }
        // SYNC POINT: AcqRel on the command word; the receiver's take is a compare_exchange of
        // the same word, so exactly one of the two succeeds.
        self.shared
            .command
            .compare_exchange(word, 0, Ordering::AcqRel, Ordering::Acquire)
            .is_ok()
    }

    /// The outcome of command `seq`, once the RT thread decided on it (`None` before, or if a
    /// later command replaced it before the RT thread took it).
    pub fn outcome(&self, seq: u32) -> Option<ControlOutcome> {
        // SYNC POINT: Acquire pairs with the Release store in `ControlReceiver::report`.
        let word = self.shared.outcome.load(Ordering::Acquire);
        if (word >> 8) & SEQ_MASK != u64::from(seq) {
            return None;
        }
        ControlOutcome::from_code((word & 0xFF) as u8)
    }
}

impl ControlReceiver {
    /// A receiver no sender can reach (for a loop that takes no commands).
    pub fn detached() -> Self {
        control_mailbox().1
    }

    /// The newest command, if it was not taken before. One atomic load when there is none, and
    /// one `compare_exchange` to take one; no allocation, no loop.
    pub fn poll(&mut self) -> Option<(u32, ControlCommand)> {
        // SYNC POINT: Acquire pairs with the Release store in `ControlSender::send`.
        let word = self.shared.command.load(Ordering::Acquire);
        let seq = (word >> 40) as u32;
        if seq == 0 || seq == self.seen_seq {
            return None;
        }
        // SYNC POINT: the take; pairs with `ControlSender::withdraw`'s compare_exchange of the
        // same word (exactly one succeeds). Fails when the sender withdrew or replaced the
        // command since the load: the replacement is taken at the next call.
        if self
            .shared
            .command
            .compare_exchange(word, 0, Ordering::AcqRel, Ordering::Relaxed)
            .is_err()
        {
            return None;
        }
        self.seen_seq = seq;
        let code = ((word >> 32) & 0xFF) as u8;
        let k = f64::from(f32::from_bits(word as u32));
        match ControlCommand::from_code(code, k) {
            Some(cmd) => Some((seq, cmd)),
            None => {
                // No sender writes an unknown code; were one there, refuse it visibly.
                self.report(seq, ControlOutcome::OverrideOutOfRange);
                None
            }
        }
    }

    /// Reports the outcome of command `seq`. One atomic store.
    pub fn report(&self, seq: u32, outcome: ControlOutcome) {
        let word = ((u64::from(seq) & SEQ_MASK) << 8) | u64::from(outcome.code());
        // SYNC POINT: Release pairs with the Acquire load in `ControlSender::outcome`.
        self.shared.outcome.store(word, Ordering::Release);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_command_is_taken_once_and_its_outcome_reaches_the_sender() {
        let (mut tx, mut rx) = control_mailbox();
        assert_eq!(rx.poll(), None);
        let seq = tx.send(ControlCommand::Override(0.5));
        assert_eq!(tx.outcome(seq), None);
        assert_eq!(rx.poll(), Some((seq, ControlCommand::Override(0.5))));
        assert_eq!(rx.poll(), None, "taken once");
        rx.report(seq, ControlOutcome::Accepted);
        assert_eq!(tx.outcome(seq), Some(ControlOutcome::Accepted));
        let next = tx.send(ControlCommand::Stop);
        assert_ne!(next, seq);
        assert_eq!(
            tx.outcome(next),
            None,
            "the old outcome is not the new one's"
        );
    }

    #[test]
    fn the_latest_command_replaces_one_not_yet_taken() {
        let (mut tx, mut rx) = control_mailbox();
        let first = tx.send(ControlCommand::Stop);
        let second = tx.send(ControlCommand::Resume);
        assert_eq!(rx.poll(), Some((second, ControlCommand::Resume)));
        rx.report(second, ControlOutcome::NotStopped);
        assert_eq!(tx.outcome(first), None);
        assert_eq!(tx.outcome(second), Some(ControlOutcome::NotStopped));
    }

    #[test]
    fn a_withdrawn_command_is_never_taken_and_a_taken_one_cannot_be_withdrawn() {
        let (mut tx, mut rx) = control_mailbox();
        let first = tx.send(ControlCommand::Resume);
        assert!(tx.withdraw(first));
        assert_eq!(rx.poll(), None, "withdrawn before the RT thread took it");
        assert!(!tx.withdraw(first), "already withdrawn");
        let second = tx.send(ControlCommand::Stop);
        assert!(!tx.withdraw(first), "not the last one sent");
        assert_eq!(rx.poll(), Some((second, ControlCommand::Stop)));
        assert!(!tx.withdraw(second), "taken");
        rx.report(second, ControlOutcome::Accepted);
        assert_eq!(tx.outcome(second), Some(ControlOutcome::Accepted));
        assert_eq!(rx.poll(), None);
    }

    #[test]
    fn an_override_within_the_range_stays_within_it_as_f32() {
        let (mut tx, mut rx) = control_mailbox();
        for k in [OVERRIDE_MIN, 0.37, 1.0] {
            tx.send(ControlCommand::Override(k));
            let Some((_, ControlCommand::Override(got))) = rx.poll() else {
                panic!("no override");
            };
            assert!((OVERRIDE_MIN..=1.0).contains(&got), "{k} -> {got}");
            assert!((got - k).abs() <= 1e-7 * k, "{k} -> {got}");
        }
        assert_eq!(override_f32(1.5), 1.5);
        assert!(override_f32(f64::NAN).is_nan());
        assert_eq!(override_f32(0.005), 0.005);
        assert_eq!(ControlCommand::Override(0.5).to_string(), "override 0.5");
        assert_eq!(
            ControlCommand::StopAtCycleEnd.to_string(),
            "stop-at-cycle-end"
        );
    }

    #[test]
    fn codes_round_trip() {
        for c in [
            ControlCommand::Stop,
            ControlCommand::Resume,
            ControlCommand::StopAtCycleEnd,
            ControlCommand::Override(0.25),
        ] {
            assert_eq!(ControlCommand::from_code(c.code(), 0.25), Some(c));
        }
        assert_eq!(ControlCommand::from_code(0, 1.0), None);
        for o in ControlOutcome::ALL {
            assert_eq!(ControlOutcome::from_code(o.code()), Some(o));
        }
    }
}
