//! The socket loop of `pmc drive-sim`: the only part of the simulator that touches the bus, the
//! clock or the log. Thin by design: read a frame (or time out), hand it and the time to the
//! pure [`DriveSim`], write what it answers, print its events.
//!
//! One thread. The socket has a read timeout of [`TICK`], so timers (heartbeats, timed
//! faults) run at least that often and a stop request is seen within it.
//!
//! A frame's time is when the kernel took it in (SO_TIMESTAMPNS), not when this loop read it:
//! on a loaded machine the loop may read a burst of queued frames late, and the drives must
//! still see the SYNCs as far apart as the master sent them (the twin judges skipped SYNCs by
//! it). Time never runs backwards for the drives: a frame stamped before the last time they
//! were given gets that time.

#![forbid(unsafe_code)]

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, SystemTime};

use super::sim::{DriveSim, SimFrames};
use pmc_proto::can::InterfaceName;
use pmc_rt::Clock;
use pmc_rt::{CanBus, CanIoError};

/// The loop's read timeout: the longest the simulator goes without running its timers.
pub const TICK: Duration = Duration::from_millis(1);
/// How often a write that finds the transmit queue full is retried, [`WRITE_RETRY_PAUSE`] apart,
/// before the frame is dropped (and counted).
pub const WRITE_RETRIES: u32 = 20;
/// Pause between write retries.
pub const WRITE_RETRY_PAUSE: Duration = Duration::from_micros(200);

/// Why the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveSimExit {
    /// `--exit-after-syncs`: this many SYNCs were answered.
    Syncs(u32),
    /// The stop flag was set (SIGINT or SIGTERM, through `rt`'s signal handlers).
    Stopped,
}

/// The bus failed while the simulator ran.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DriveSimRunError {
    /// The socket could not be set up for the loop.
    #[error("CAN interface {interface}: cannot set the read timeout: {source}")]
    Setup {
        /// The interface.
        interface: InterfaceName,
        /// The error.
        source: CanIoError,
    },
    /// A read failed with an error other than a timeout or an unsupported frame.
    #[error("CAN interface {interface}: read failed: {source}")]
    Read {
        /// The interface.
        interface: InterfaceName,
        /// The error.
        source: CanIoError,
    },
    /// A write failed with an error other than a full transmit queue.
    #[error("CAN interface {interface}: write of 0x{id:03X} failed: {source}")]
    Write {
        /// The interface.
        interface: InterfaceName,
        /// COB-ID of the frame.
        id: u16,
        /// The error.
        source: CanIoError,
    },
}

/// What the loop counted, for its last log line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DriveSimCounts {
    /// Frames read.
    pub frames_in: u64,
    /// Frames written.
    pub frames_out: u64,
    /// Frames dropped because the transmit queue stayed full.
    pub frames_dropped: u64,
    /// Remote, error and 29-bit frames skipped.
    pub unsupported: u64,
}

/// Runs `sim` on `bus` until `--exit-after-syncs` is reached or `stop` is set (by the SIGINT
/// and SIGTERM handlers); state changes go to `log` as `drive-sim: node N: ...` lines. The
/// drives boot at the clock's reading on entry. After either end nothing more is sent.
pub fn run_drive_sim(
    sim: &mut DriveSim,
    bus: &CanBus,
    clock: &impl Clock,
    stop: &AtomicBool,
    log: &mut dyn Write,
) -> Result<(DriveSimExit, DriveSimCounts), DriveSimRunError> {
    let interface = bus.interface();
    bus.set_read_timeout(Some(TICK))
        .map_err(|source| DriveSimRunError::Setup { interface, source })?;
    let start_ns = clock.now_ns();
    let elapsed = || Duration::from_nanos(clock.now_ns().saturating_sub(start_ns));
    let stamped = match bus.enable_receive_timestamps() {
        Ok(()) => true,
        Err(e) => {
            let _ = writeln!(
                log,
                "drive-sim: warning: no kernel receive timestamps ({e}): frames are timed when \
                 read"
            );
            false
        }
    };
    let read = || -> Result<(pmc_proto::can::CanFrame, Option<SystemTime>), CanIoError> {
        if stamped {
            bus.read_timestamped().map(|(f, t)| (f, Some(t)))
        } else {
            bus.read().map(|f| (f, None))
        }
    };
    // The drives' time: a frame's kernel timestamp on the loop's clock, never decreasing.
    let mut last = Duration::ZERO;
    let mut counts = DriveSimCounts::default();
    let boot = sim.on_tick(Duration::ZERO);
    send(bus, &boot, stop, &mut counts, log)?;
    drain_events(sim, log);
    loop {
        if stopped(stop) {
            return Ok((DriveSimExit::Stopped, counts));
        }
        let mut now = None;
        match read() {
            Ok((frame, stamp)) => {
                counts.frames_in += 1;
                let read_at = elapsed();
                let age = stamp
                    .and_then(|t| SystemTime::now().duration_since(t).ok())
                    .unwrap_or(Duration::ZERO);
                last = read_at.saturating_sub(age).max(last);
                now = Some(last);
                let out = sim.on_frame(&frame, last);
                send(bus, &out, stop, &mut counts, log)?;
            }
            // EINTR: a signal came during the read; the top of the loop sees it.
            Err(CanIoError::WouldBlock | CanIoError::TimedOut | CanIoError::Os(4)) => {}
            Err(CanIoError::Unsupported(_)) => counts.unsupported += 1,
            Err(source) => return Err(DriveSimRunError::Read { interface, source }),
        }
        // After a frame, the timers run at its time (more may be queued behind it); after a
        // read that timed out, at the clock's.
        let now = now.unwrap_or_else(|| {
            last = elapsed().max(last);
            last
        });
        let out = sim.on_tick(now);
        send(bus, &out, stop, &mut counts, log)?;
        drain_events(sim, log);
        if sim.finished() {
            return Ok((DriveSimExit::Syncs(sim.syncs_seen()), counts));
        }
    }
}

fn stopped(stop: &AtomicBool) -> bool {
    // SYNC POINT: Relaxed, like the handler's store: the flag carries no other data, and the
    // loop only has to see it within a read timeout.
    stop.load(Ordering::Relaxed)
}

/// Writes `frames` in order, unless a stop was requested: then nothing more is sent.
fn send(
    bus: &CanBus,
    frames: &SimFrames,
    stop: &AtomicBool,
    counts: &mut DriveSimCounts,
    log: &mut dyn Write,
) -> Result<(), DriveSimRunError> {
    for frame in frames {
        if stopped(stop) {
            return Ok(());
        }
        let mut tries = 0;
        loop {
            match bus.write(frame) {
                Ok(()) => {
                    counts.frames_out += 1;
                    break;
                }
                Err(CanIoError::TxQueueFull | CanIoError::WouldBlock) if tries < WRITE_RETRIES => {
                    tries += 1;
                    std::thread::sleep(WRITE_RETRY_PAUSE);
                }
                Err(CanIoError::TxQueueFull | CanIoError::WouldBlock) => {
                    counts.frames_dropped += 1;
                    if counts.frames_dropped == 1 {
                        let _ = writeln!(
                            log,
                            "drive-sim: transmit queue full: dropped {frame:?} (further drops \
                             are counted, not logged)"
                        );
                    }
                    break;
                }
                Err(source) => {
                    return Err(DriveSimRunError::Write {
                        interface: bus.interface(),
                        id: frame.id(),
                        source,
                    });
                }
            }
        }
    }
    Ok(())
}

fn drain_events(sim: &mut DriveSim, log: &mut dyn Write) {
    while let Some((node, event)) = sim.pop_event() {
        let _ = writeln!(log, "drive-sim: node {node}: {event}");
    }
    if let Some(e) = sim.take_twin_stop() {
        let _ = writeln!(
            log,
            "drive-sim: twin: the robot stopped where it was (as against a mechanical stop): {e}"
        );
    }
}

/// The log line for the end of a run.
pub fn exit_message(exit: DriveSimExit, counts: &DriveSimCounts) -> String {
    let why = match exit {
        DriveSimExit::Syncs(n) => format!("answered {n} SYNCs (--exit-after-syncs)"),
        DriveSimExit::Stopped => "SIGINT or SIGTERM received".to_string(),
    };
    let mut line = format!(
        "drive-sim: {why}; exit ({} frames in, {} out",
        counts.frames_in, counts.frames_out
    );
    if counts.frames_dropped > 0 {
        line += &format!(
            ", {} dropped on a full transmit queue",
            counts.frames_dropped
        );
    }
    if counts.unsupported > 0 {
        line += &format!(
            ", {} remote/error/29-bit frames skipped",
            counts.unsupported
        );
    }
    line + ")"
}
