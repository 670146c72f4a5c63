//! Four scripted CiA 402 drives (nodes 1..4) in the test's own process, as
//! docs/can-protocol.md describes them: boot-up and a heartbeat every 100 ms, an SDO server that
//! accepts every write and answers reads with the position, NMT, the controlword transitions,
//! and a TPDO1 per SYNC that echoes the last RPDO1's target and torque offset once in
//! Operation Enabled. Simpler than drive-sim (no servo, no faults), so a test can compare every
//! frame with the table exactly.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use peppermill::{
    CanBus, CanFrame, CanIoError, CanMessage, Cia402State, Heartbeat, InterfaceName, Nmt,
    NmtCommand, NmtState, Rpdo1, SdoExpedited, SdoRequest, SdoResponse, Tpdo1, decode_frame,
};

use super::{IFACE, node};

/// The drives on [`IFACE`]; [`ScriptedDrives::run`] answers the bus until told to stop.
pub struct ScriptedDrives {
    bus: CanBus,
    nmt: [NmtState; 4],
    state: [Cia402State; 4],
    prev_cw: [u16; 4],
    pending: [Option<Rpdo1>; 4],
    position: [i32; 4],
    torque: [i16; 4],
    log: Vec<CanFrame>,
    through_errors: bool,
}

impl ScriptedDrives {
    /// Drives at `position` counts, in Switch On Disabled and NMT pre-operational; a socket
    /// error fails the test.
    pub fn new(position: [i32; 4]) -> Self {
        let bus = CanBus::open(InterfaceName::new(IFACE).unwrap(), false).expect("open vcan0");
        bus.set_read_timeout(Some(Duration::from_millis(5)))
            .unwrap();
        Self {
            bus,
            nmt: [NmtState::PreOperational; 4],
            state: [Cia402State::SwitchOnDisabled; 4],
            prev_cw: [0; 4],
            pending: [None; 4],
            position,
            torque: [0; 4],
            log: Vec::new(),
            through_errors: false,
        }
    }

    /// Keeps going through socket errors (the link going down and up, a full transmit queue:
    /// the faults under test), where drive-sim would end on a read error.
    pub fn through_errors(mut self) -> Self {
        self.through_errors = true;
        self
    }

    /// Answers the bus until `stop`, counting the SYNCs read in `syncs`; returns every frame
    /// read, in order.
    pub fn run(mut self, stop: &AtomicBool, syncs: &AtomicU64) -> Vec<CanFrame> {
        for j in 0..4 {
            self.heartbeat(j, NmtState::BootUp);
        }
        let mut last_hb = Instant::now();
        while !stop.load(Ordering::Relaxed) {
            if last_hb.elapsed() >= Duration::from_millis(100) {
                for j in 0..4 {
                    self.heartbeat(j, self.nmt[j]);
                }
                last_hb = Instant::now();
            }
            match self.bus.read() {
                Ok(f) => {
                    if f.id() == 0x080 {
                        syncs.fetch_add(1, Ordering::Relaxed);
                    }
                    self.log.push(f);
                    self.handle(&f);
                }
                Err(CanIoError::WouldBlock | CanIoError::TimedOut) => {}
                // ENETDOWN once when the link goes down, EINTR: keep going.
                Err(_) if self.through_errors => std::thread::sleep(Duration::from_millis(1)),
                Err(e) => panic!("scripted drives: read: {e}"),
            }
        }
        self.log
    }

    fn send(&self, f: &CanFrame) {
        match self.bus.write(f) {
            Ok(()) => {}
            Err(_) if self.through_errors => {} // the fault under test
            Err(e) => panic!("scripted drives: write: {e}"),
        }
    }

    fn heartbeat(&self, j: usize, state: NmtState) {
        self.send(&Heartbeat { state }.encode(node(j as u8 + 1)));
    }

    fn handle(&mut self, f: &CanFrame) {
        match decode_frame(f) {
            Ok(CanMessage::Nmt(Nmt { command, node: n })) => {
                for j in 0..4 {
                    if n.is_some_and(|n| n.get() != j as u8 + 1) {
                        continue;
                    }
                    self.nmt[j] = match command {
                        NmtCommand::Start => NmtState::Operational,
                        NmtCommand::Stop => NmtState::Stopped,
                        NmtCommand::EnterPreOperational => NmtState::PreOperational,
                        NmtCommand::ResetNode | NmtCommand::ResetCommunication => {
                            self.heartbeat(j, NmtState::BootUp);
                            NmtState::PreOperational
                        }
                    };
                }
            }
            Ok(CanMessage::SdoRequest(n, req)) => {
                let j = usize::from(n.get() - 1);
                let resp = match req {
                    SdoRequest::Download(w) => SdoResponse::Download {
                        index: w.index(),
                        subindex: w.subindex(),
                    },
                    SdoRequest::Upload { index, subindex } => SdoResponse::Upload(
                        SdoExpedited::u32(index, subindex, self.position[j] as u32),
                    ),
                    SdoRequest::Abort(_) => return,
                };
                self.send(&resp.encode(n));
            }
            Ok(CanMessage::Rpdo1(n, r)) => self.pending[usize::from(n.get() - 1)] = Some(r),
            Ok(CanMessage::Sync) => {
                for j in 0..4 {
                    if self.nmt[j] != NmtState::Operational {
                        continue;
                    }
                    if let Some(r) = self.pending[j].take() {
                        self.state[j] =
                            self.state[j].on_controlword(r.controlword, self.prev_cw[j]);
                        self.prev_cw[j] = r.controlword;
                        if self.state[j] == Cia402State::OperationEnabled {
                            self.position[j] = r.target_position_counts;
                            self.torque[j] = r.torque_offset_permille;
                        }
                    }
                    let t = Tpdo1 {
                        statusword: self.state[j].statusword_bits() | 0x0200,
                        position_actual_counts: self.position[j],
                        torque_actual_permille: self.torque[j],
                    };
                    self.send(&t.encode(node(j as u8 + 1)));
                }
            }
            _ => {}
        }
    }
}
