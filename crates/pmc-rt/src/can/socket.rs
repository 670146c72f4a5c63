//! The SocketCAN adapter: the only code here that touches the bus, through the socketcan crate.
//!
//! Thin by design: it converts between [`CanFrame`] and socketcan's frames and maps errors to
//! the `Copy` [`CanIoError`]. [`CanBus::write`] and [`CanBus::read`] allocate nothing and make
//! one system call each (`write`, `read`), so the real-time loop may call them; opening the
//! socket and setting its options happen before the loop.

#![forbid(unsafe_code)]

use std::io;
use std::time::{Duration, SystemTime};

use socketcan::id::FdFlags;
use socketcan::{
    CanAnyFrame, CanDataFrame, CanFdFrame, CanFdSocket, CanSocket, EmbeddedFrame, Frame, Socket,
    SocketOptions, StandardId,
};

use pmc_proto::can::{CanFrame, InterfaceName};

/// The CAN socket could not be opened or configured (before the loop).
#[derive(Debug, thiserror::Error)]
pub enum CanBusOpenError {
    /// Opening or binding the raw CAN socket failed.
    #[error("CAN interface {interface}: cannot open a raw {mode} socket: {error}")]
    Open {
        /// The interface.
        interface: InterfaceName,
        /// "classic CAN" or "CAN FD".
        mode: &'static str,
        /// The OS error.
        error: io::Error,
    },
}

/// A frame the socket read but the codec does not carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UnsupportedFrame {
    /// A remote transmission request (CANopen does not use RTR; CiA AN802).
    Remote,
    /// An error frame reported by the controller (bus error, error passive, bus off, ...).
    Error,
    /// A frame with a 29-bit identifier.
    Extended,
}

/// A CAN read or write failed; `Copy`, for the real-time path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CanIoError {
    /// Non-blocking socket: nothing to read, or the socket's send buffer is full (EAGAIN).
    #[error("CAN socket would block")]
    WouldBlock,
    /// The read timeout expired.
    #[error("CAN read timed out")]
    TimedOut,
    /// The transmit queue of the interface is full (ENOBUFS).
    #[error("CAN transmit queue full (ENOBUFS)")]
    TxQueueFull,
    /// An FD frame was written to a classic socket.
    #[error("CAN FD frame on a classic CAN socket")]
    FdOnClassicBus,
    /// A frame of a kind the codec does not carry was read (the caller skips it).
    #[error("read a CAN frame the codec does not carry: {0:?}")]
    Unsupported(UnsupportedFrame),
    /// Any other OS error, by errno.
    #[error("CAN socket error: errno {0}")]
    Os(i32),
    /// An I/O error without errno.
    #[error("CAN socket error: {0:?}")]
    Io(io::ErrorKind),
}

impl From<io::Error> for CanIoError {
    fn from(e: io::Error) -> Self {
        match (e.kind(), e.raw_os_error()) {
            (io::ErrorKind::WouldBlock, _) => Self::WouldBlock,
            (io::ErrorKind::TimedOut, _) => Self::TimedOut,
            (_, Some(105)) => Self::TxQueueFull, // ENOBUFS on Linux
            (_, Some(errno)) => Self::Os(errno),
            (kind, None) => Self::Io(kind),
        }
    }
}

enum Inner {
    Classic(CanSocket),
    Fd(CanFdSocket),
}

/// A raw SocketCAN socket bound to one interface, classic or FD.
///
/// In FD mode every frame is written as a CAN FD frame with bit rate switch (the bus-load
/// model assumes it); frames of both kinds are read. The kernel does not loop a socket's own
/// frames back to it (`CAN_RAW_RECV_OWN_MSGS` is off by default), but other sockets on the same
/// host see them, so an executor and `pmc drive-sim` talk over one vcan interface.
pub struct CanBus {
    inner: Inner,
    interface: InterfaceName,
}

impl CanBus {
    /// Opens a raw socket on `interface`; `fd` selects a CAN FD socket.
    pub fn open(interface: InterfaceName, fd: bool) -> Result<Self, CanBusOpenError> {
        let err = |mode, error| CanBusOpenError::Open {
            interface,
            mode,
            error,
        };
        let inner = if fd {
            Inner::Fd(CanFdSocket::open(interface.as_str()).map_err(|e| err("CAN FD", e))?)
        } else {
            Inner::Classic(CanSocket::open(interface.as_str()).map_err(|e| err("classic CAN", e))?)
        };
        Ok(Self { inner, interface })
    }

    /// The interface the socket is bound to.
    pub fn interface(&self) -> InterfaceName {
        self.interface
    }

    /// Whether the socket is a CAN FD socket.
    pub fn is_fd(&self) -> bool {
        matches!(self.inner, Inner::Fd(_))
    }

    /// Switches non-blocking mode (reads and writes return [`CanIoError::WouldBlock`]).
    pub fn set_nonblocking(&self, nonblocking: bool) -> Result<(), CanIoError> {
        match &self.inner {
            Inner::Classic(s) => s.set_nonblocking(nonblocking),
            Inner::Fd(s) => s.set_nonblocking(nonblocking),
        }
        .map_err(CanIoError::from)
    }

    /// Receives nothing from now on (an empty kernel filter): for a socket that only sends,
    /// such as the master's heartbeat, so no receive queue fills up behind it.
    pub fn receive_nothing(&self) -> Result<(), CanIoError> {
        match &self.inner {
            Inner::Classic(s) => s.set_filter_drop_all(),
            Inner::Fd(s) => s.set_filter_drop_all(),
        }
        .map_err(CanIoError::from)
    }

    /// Sets the blocking read timeout (`None`: wait forever); an expired read returns
    /// [`CanIoError::WouldBlock`] or [`CanIoError::TimedOut`].
    pub fn set_read_timeout(&self, timeout: Option<Duration>) -> Result<(), CanIoError> {
        match &self.inner {
            Inner::Classic(s) => s.set_read_timeout(timeout),
            Inner::Fd(s) => s.set_read_timeout(timeout),
        }
        .map_err(CanIoError::from)
    }

    /// Writes one frame (one `write` system call). On an FD socket it goes as an FD frame with
    /// bit rate switch; on a classic socket as a classic frame (an FD frame of more than 8
    /// bytes is [`CanIoError::FdOnClassicBus`]).
    pub fn write(&self, frame: &CanFrame) -> Result<(), CanIoError> {
        match &self.inner {
            Inner::Classic(s) => s.write_frame(&to_classic(frame)?)?,
            Inner::Fd(s) => s.write_frame(&to_fd(frame))?,
        }
        Ok(())
    }

    /// Has the kernel stamp each received frame with the time it took it in (SO_TIMESTAMPNS),
    /// for [`read_timestamped`](Self::read_timestamped): when the frame was on the bus, not
    /// when this process got round to reading it.
    pub fn enable_receive_timestamps(&self) -> Result<(), CanIoError> {
        match &self.inner {
            Inner::Classic(s) => s.set_recv_timestamp(true),
            Inner::Fd(s) => s.set_recv_timestamp(true),
        }
        .map_err(CanIoError::from)
    }

    /// Reads one frame with the kernel's receive time (one `recvmsg` system call); needs
    /// [`enable_receive_timestamps`](Self::enable_receive_timestamps).
    pub fn read_timestamped(&self) -> Result<(CanFrame, SystemTime), CanIoError> {
        match &self.inner {
            Inner::Classic(s) => {
                let (f, t) = s.read_frame_with_timestamp()?;
                let f: CanAnyFrame = f.into();
                Ok((from_socketcan(&f)?, t))
            }
            Inner::Fd(s) => {
                let (f, t) = s.read_frame_with_timestamp()?;
                Ok((from_socketcan(&f)?, t))
            }
        }
    }

    /// Reads one frame (one `read` system call); blocking unless set otherwise.
    pub fn read(&self) -> Result<CanFrame, CanIoError> {
        match &self.inner {
            Inner::Classic(s) => {
                let f: CanAnyFrame = s.read_frame()?.into();
                from_socketcan(&f)
            }
            Inner::Fd(s) => from_socketcan(&s.read_frame()?),
        }
    }
}

/// `frame` as a socketcan classic data frame.
fn to_classic(frame: &CanFrame) -> Result<CanDataFrame, CanIoError> {
    if frame.is_fd() && frame.len() > 8 {
        return Err(CanIoError::FdOnClassicBus);
    }
    // CanFrame guarantees id <= 0x7FF and len <= 8 here, so neither constructor fails.
    let id = StandardId::new(frame.id()).ok_or(CanIoError::Io(io::ErrorKind::InvalidInput))?;
    CanDataFrame::new(id, frame.data()).ok_or(CanIoError::Io(io::ErrorKind::InvalidInput))
}

/// `frame` as a socketcan FD frame with bit rate switch.
fn to_fd(frame: &CanFrame) -> CanFdFrame {
    // CanFrame guarantees an 11-bit id and an FD length, so neither constructor fails; the
    // fallbacks keep the function total.
    let id = StandardId::new(frame.id()).unwrap_or(StandardId::ZERO);
    CanFdFrame::with_flags(id, frame.data(), FdFlags::BRS).unwrap_or_default()
}

/// A frame read from the socket as a [`CanFrame`], or why it is not one.
fn from_socketcan(frame: &CanAnyFrame) -> Result<CanFrame, CanIoError> {
    let (extended, id, data, fd) = match frame {
        CanAnyFrame::Normal(f) => (f.is_extended(), f.raw_id(), f.data(), false),
        CanAnyFrame::Fd(f) => (f.is_extended(), f.raw_id(), f.data(), true),
        CanAnyFrame::Remote(_) => return Err(CanIoError::Unsupported(UnsupportedFrame::Remote)),
        CanAnyFrame::Error(_) => return Err(CanIoError::Unsupported(UnsupportedFrame::Error)),
    };
    if extended {
        return Err(CanIoError::Unsupported(UnsupportedFrame::Extended));
    }
    let id = id as u16; // a standard raw id is masked to 11 bits by socketcan
    let built = if fd {
        CanFrame::new_fd(id, data)
    } else {
        CanFrame::new(id, data)
    };
    built.map_err(|_| CanIoError::Io(io::ErrorKind::InvalidData))
}

#[cfg(test)]
mod tests {
    use super::*;
    use pmc_proto::can::{InterfaceNameError, NodeId, Rpdo1};
    use socketcan::{CanRemoteFrame, ExtendedId};

    #[test]
    fn interface_names() {
        assert_eq!(InterfaceName::new("vcan0").unwrap().as_str(), "vcan0");
        assert_eq!(
            InterfaceName::new("can-with-16chars"),
            Err(InterfaceNameError::TooLong(16))
        );
        assert_eq!(InterfaceName::new(""), Err(InterfaceNameError::Empty));
        for bad in ["a/b", "a b", "a:b", ".", ".."] {
            assert_eq!(
                InterfaceName::new(bad),
                Err(InterfaceNameError::Character),
                "{bad}"
            );
        }
    }

    #[test]
    fn frames_convert_both_ways() {
        let f = Rpdo1 {
            controlword: 0x0F,
            target_position_counts: -123_456,
            torque_offset_permille: 777,
        }
        .encode(NodeId::new(2).unwrap());
        let classic = to_classic(&f).unwrap();
        assert_eq!((classic.raw_id(), classic.data()), (0x202, f.data()));
        assert_eq!(from_socketcan(&classic.into()), Ok(f));
        let fd = to_fd(&f);
        assert!(fd.is_brs());
        assert_eq!((fd.raw_id(), fd.data()), (0x202, f.data()));
        assert_eq!(from_socketcan(&fd.into()), Ok(f.to_fd()));
        let big = CanFrame::new_fd(0x123, &[1; 12]).unwrap();
        assert_eq!(to_classic(&big), Err(CanIoError::FdOnClassicBus));
    }

    #[test]
    fn unsupported_frames_are_reported_not_decoded() {
        let ext = CanDataFrame::new(ExtendedId::new(0x1234).unwrap(), &[1]).unwrap();
        assert_eq!(
            from_socketcan(&ext.into()),
            Err(CanIoError::Unsupported(UnsupportedFrame::Extended))
        );
        let rtr = CanRemoteFrame::new_remote(StandardId::new(0x701).unwrap(), 1).unwrap();
        assert_eq!(
            from_socketcan(&rtr.into()),
            Err(CanIoError::Unsupported(UnsupportedFrame::Remote))
        );
    }

    #[test]
    fn opening_a_missing_interface_names_it() {
        let name = InterfaceName::new("pmcnosuchcan0").unwrap();
        let Err(e) = CanBus::open(name, false) else {
            panic!("opened a missing interface");
        };
        assert!(
            e.to_string().starts_with("CAN interface pmcnosuchcan0: "),
            "{e}"
        );
    }

    #[test]
    fn io_errors_map_to_copy_errors() {
        assert_eq!(
            CanIoError::from(io::Error::from(io::ErrorKind::WouldBlock)),
            CanIoError::WouldBlock
        );
        assert_eq!(
            CanIoError::from(io::Error::from_raw_os_error(105)),
            CanIoError::TxQueueFull
        );
        assert_eq!(
            CanIoError::from(io::Error::from_raw_os_error(100)),
            CanIoError::Os(100)
        );
    }
}
