//! Tests of the simulated drive and the four-drive simulator, without a bus: frames and the time
//! in, frames out.

use core::num::NonZeroU32;
use core::time::Duration;

use super::*;
use pmc_proto::can::{
    CanFrame, CanMessage, Cia402State, DriveUnits, Emcy, Heartbeat, Nmt, NmtCommand, NmtState,
    NodeId, Rpdo1, SdoAbortCode, SdoExpedited, SdoRequest, SdoResponse, SdoSize, Tpdo1,
    decode_frame, encode_sync, startup_sdo_writes,
};

const NODE: u8 = 3;
const CPR: u32 = 131_072;
const RATED_NM: f64 = 1.3;
const PEAK_NM: f64 = 3.8;
const START: i32 = 40_000;

fn node() -> NodeId {
    NodeId::new(NODE).unwrap()
}

fn config() -> SimDriveConfig {
    SimDriveConfig {
        node: node(),
        units: DriveUnits::new(NonZeroU32::new(CPR).unwrap(), RATED_NM).unwrap(),
        peak_torque_nm: PEAK_NM,
        heartbeat_producer_ms: 100,
        period_us: 2000,
        position_counts: START,
        servo: ServoModel::DEFAULT,
        faults: SimFaults::default(),
        sync_timeout: Some(ms(100)),
    }
}

fn ms(t: u64) -> Duration {
    Duration::from_millis(t)
}

/// 0x60C2 = 2 x 10^-3 s and 0x1006 = 2000 us: what a master writes for the 2 ms SYNC of
/// `config()` and of the `Master` harness.
const PERIOD_2MS: [SdoExpedited; 3] = [
    SdoExpedited::u8(0x60C2, 1, 2),
    SdoExpedited::u8(0x60C2, 2, -3i8 as u8),
    SdoExpedited::u32(0x1006, 0, 2000),
];

/// The master's node-ID.
const MASTER: u8 = 127;

/// A heartbeat frame of the master with `state` (any byte).
fn master_heartbeat(state: u8) -> CanFrame {
    CanFrame::new(0x700 + u16::from(MASTER), &[state]).unwrap()
}

fn decoded(frames: &[CanFrame]) -> Vec<CanMessage> {
    frames.iter().map(|f| decode_frame(f).unwrap()).collect()
}

fn nmt(command: NmtCommand, node: Option<NodeId>) -> CanFrame {
    Nmt { command, node }.encode()
}

fn write(index: u16, subindex: u8, value: u32, size: SdoSize) -> CanFrame {
    SdoRequest::Download(SdoExpedited::new(index, subindex, value, size).unwrap()).encode(node())
}

fn read(index: u16, subindex: u8) -> CanFrame {
    SdoRequest::Upload { index, subindex }.encode(node())
}

fn rpdo(controlword: u16, target: i32, offset: i16) -> CanFrame {
    Rpdo1 {
        controlword,
        target_position_counts: target,
        torque_offset_permille: offset,
    }
    .encode(node())
}

/// The one SDO response to `request`.
fn sdo(d: &mut SimDrive, request: CanFrame, now: Duration) -> SdoResponse {
    match decoded(&d.on_frame(&request, now)).as_slice() {
        [CanMessage::SdoResponse(n, r)] if *n == node() => *r,
        other => panic!("expected one SDO response, got {other:?}"),
    }
}

fn abort_code(r: SdoResponse) -> SdoAbortCode {
    match r {
        SdoResponse::Abort(a) => a.code,
        other => panic!("expected an abort, got {other:?}"),
    }
}

fn upload_value(r: SdoResponse) -> (u32, SdoSize) {
    match r {
        SdoResponse::Upload(v) => (v.value(), v.size()),
        other => panic!("expected an upload response, got {other:?}"),
    }
}

/// A master's exchange with one drive, with a clock advancing 2 ms per SYNC.
struct Master {
    drive: SimDrive,
    now: Duration,
}

impl Master {
    fn new(cfg: SimDriveConfig) -> Self {
        let mut drive = SimDrive::new(cfg);
        let boot = drive.on_tick(Duration::ZERO);
        assert_eq!(decoded(&boot).len(), 1);
        Self {
            drive,
            now: Duration::ZERO,
        }
    }

    /// Start-up as a CSP master must do it: NMT pre-op, the executor's SDO writes, 0x60C2 and
    /// 0x1006 = the 2 ms SYNC period, NMT start.
    fn start_up(&mut self, heartbeat_ms: u16) {
        self.start_up_with(heartbeat_ms, &PERIOD_2MS);
    }

    /// Start-up with `extra` written after the executor's writes but its 0x60C2 and 0x1006,
    /// which each test gives in `extra` as it needs (each write must be accepted).
    fn start_up_with(&mut self, heartbeat_ms: u16, extra: &[SdoExpedited]) {
        let now = self.now;
        let pre = self
            .drive
            .on_frame(&nmt(NmtCommand::EnterPreOperational, Some(node())), now);
        assert!(pre.is_empty());
        let settings = pmc_proto::can::DriveSettings {
            heartbeat_producer_ms: heartbeat_ms,
            ..cell().drive_settings()
        };
        let standard = startup_sdo_writes(node(), &settings);
        let not_period = |w: &&SdoExpedited| ![0x60C2, 0x1006].contains(&w.index());
        for w in standard.iter().filter(not_period).chain(extra) {
            let r = sdo(
                &mut self.drive,
                SdoRequest::Download(*w).encode(node()),
                now,
            );
            assert_eq!(
                r,
                SdoResponse::Download {
                    index: w.index(),
                    subindex: w.subindex()
                },
                "{:04X}:{}",
                w.index(),
                w.subindex()
            );
        }
        self.drive.on_frame(&nmt(NmtCommand::Start, None), now);
        assert_eq!(self.drive.nmt_state(), NmtState::Operational);
    }

    /// The master's heartbeat (node 127, operational) at the present time.
    fn heartbeat(&mut self) -> Vec<CanMessage> {
        decoded(&self.drive.on_frame(&master_heartbeat(0x05), self.now))
    }

    /// One cycle: RPDO, SYNC; returns every frame the drive sent, decoded.
    fn cycle(&mut self, controlword: u16, target: i32, offset: i16) -> Vec<CanMessage> {
        self.now += ms(2);
        let mut out = decoded(
            &self
                .drive
                .on_frame(&rpdo(controlword, target, offset), self.now),
        );
        out.extend(decoded(&self.drive.on_frame(&encode_sync(), self.now)));
        out
    }

    /// One cycle; its TPDO1.
    fn tpdo(&mut self, controlword: u16, target: i32, offset: i16) -> Tpdo1 {
        let out = self.cycle(controlword, target, offset);
        tpdo_of(&out).unwrap_or_else(|| panic!("no TPDO1 in {out:?}"))
    }

    /// Drives the state machine to Operation Enabled as the executor does.
    fn enable(&mut self) -> Vec<Cia402State> {
        let mut path = vec![self.drive.cia402_state()];
        let mut cw = 0;
        for _ in 0..10 {
            let state = Cia402State::from_statusword(self.drive.statusword()).unwrap();
            if state == Cia402State::OperationEnabled {
                break;
            }
            cw = state.command_to_enable().map_or(cw, |c| c.controlword());
            let t = self.tpdo(cw, START, 0);
            let s = Cia402State::from_statusword(t.statusword).unwrap();
            if path.last() != Some(&s) {
                path.push(s);
            }
        }
        path
    }
}

fn tpdo_of(out: &[CanMessage]) -> Option<Tpdo1> {
    out.iter().find_map(|m| match m {
        CanMessage::Tpdo1(n, t) if *n == node() => Some(*t),
        _ => None,
    })
}

fn emcy_of(out: &[CanMessage]) -> Vec<Emcy> {
    out.iter()
        .filter_map(|m| match m {
            CanMessage::Emcy(n, e) if *n == node() => Some(*e),
            _ => None,
        })
        .collect()
}

fn heartbeats(d: &mut SimDrive, from_ms: u64, to_ms: u64) -> Vec<(u64, NmtState)> {
    (from_ms..=to_ms)
        .flat_map(|t| {
            decoded(&d.on_tick(ms(t)))
                .into_iter()
                .filter_map(move |m| match m {
                    CanMessage::Heartbeat(_, Heartbeat { state }) => Some((t, state)),
                    _ => None,
                })
        })
        .collect()
}

// ----- NMT ---------------------------------------------------------------------------------

#[test]
fn boots_with_a_boot_up_message_then_heartbeats_pre_operational() {
    let mut d = SimDrive::new(config());
    assert_eq!(d.nmt_state(), NmtState::BootUp);
    let boot = d.on_tick(ms(5));
    assert_eq!(boot.len(), 1);
    assert_eq!((boot[0].id(), boot[0].data()), (0x703, &[0x00][..]));
    assert_eq!(d.nmt_state(), NmtState::PreOperational);
    assert_eq!(d.pop_event(), Some(SimEvent::BootUp));
    // Idempotent for the same time; heartbeat every 100 ms from boot.
    assert!(d.on_tick(ms(5)).is_empty());
    assert_eq!(
        heartbeats(&mut d, 6, 320),
        [
            (105, NmtState::PreOperational),
            (205, NmtState::PreOperational),
            (305, NmtState::PreOperational)
        ]
    );
    // A late caller gets one heartbeat, not a burst.
    assert_eq!(d.on_tick(ms(1000)).len(), 1);
    assert!(d.on_tick(ms(1001)).is_empty());
}

#[test]
fn follows_nmt_commands_addressed_to_it_or_broadcast() {
    let mut d = SimDrive::new(config());
    d.on_tick(Duration::ZERO);
    let other = NodeId::new(4).unwrap();
    d.on_frame(&nmt(NmtCommand::Start, Some(other)), ms(1));
    assert_eq!(d.nmt_state(), NmtState::PreOperational);
    d.on_frame(&nmt(NmtCommand::Start, Some(node())), ms(1));
    assert_eq!(d.nmt_state(), NmtState::Operational);
    d.on_frame(&nmt(NmtCommand::Stop, None), ms(2));
    assert_eq!(d.nmt_state(), NmtState::Stopped);
    // Stopped: heartbeats go on (state 0x04), SDO is not answered.
    assert_eq!(heartbeats(&mut d, 3, 100), [(100, NmtState::Stopped)]);
    assert!(d.on_frame(&read(0x6041, 0), ms(101)).is_empty());
    d.on_frame(&nmt(NmtCommand::EnterPreOperational, None), ms(102));
    assert_eq!(d.nmt_state(), NmtState::PreOperational);
    // Reset communication: boot-up again, 0x1017 and the PDOs back to power-on values.
    assert!(matches!(
        sdo(&mut d, write(0x1017, 0, 20, SdoSize::Two), ms(103)),
        SdoResponse::Download { .. }
    ));
    assert_eq!(d.heartbeat_ms(), 20);
    let out = d.on_frame(&nmt(NmtCommand::ResetCommunication, None), ms(104));
    assert_eq!(
        decoded(&out),
        [CanMessage::Heartbeat(
            node(),
            Heartbeat {
                state: NmtState::BootUp
            }
        )]
    );
    assert_eq!(d.heartbeat_ms(), 100);
    assert_eq!(
        upload_value(sdo(&mut d, read(0x1600, 0), ms(105))),
        (1, SdoSize::One)
    );
    // Reset node from Operational: boot-up, pre-operational, mode back to 0.
    sdo(&mut d, write(0x6060, 0, 8, SdoSize::One), ms(106));
    d.on_frame(&nmt(NmtCommand::Start, None), ms(107));
    let out = d.on_frame(&nmt(NmtCommand::ResetNode, Some(node())), ms(108));
    assert_eq!(out.len(), 1);
    assert_eq!(d.nmt_state(), NmtState::PreOperational);
    assert_eq!(
        upload_value(sdo(&mut d, read(0x6061, 0), ms(109))),
        (0, SdoSize::One)
    );
}

// ----- SDO ---------------------------------------------------------------------------------

#[test]
fn accepts_every_start_up_write_and_reads_the_process_values() {
    let mut m = Master::new(config());
    m.start_up(100);
    let d = &mut m.drive;
    let now = ms(1);
    assert_eq!(
        upload_value(sdo(d, read(0x6041, 0), now)),
        (0x0250, SdoSize::Two)
    );
    assert_eq!(
        upload_value(sdo(d, read(0x6064, 0), now)),
        (START as u32, SdoSize::Four)
    );
    assert_eq!(
        upload_value(sdo(d, read(0x6077, 0), now)),
        (0, SdoSize::Two)
    );
    assert_eq!(
        upload_value(sdo(d, read(0x6060, 0), now)),
        (8, SdoSize::One)
    );
    assert_eq!(
        upload_value(sdo(d, read(0x6061, 0), now)),
        (8, SdoSize::One)
    );
    assert_eq!(
        upload_value(sdo(d, read(0x1600, 2), now)),
        (0x607A_0020, SdoSize::Four)
    );
    assert_eq!(
        upload_value(sdo(d, read(0x1800, 1), now)),
        (0x183, SdoSize::Four)
    );
    assert_eq!(
        upload_value(sdo(d, read(0x6076, 0), now)),
        (1300, SdoSize::Four)
    );
    // 0x60C2 and 0x1006 as the master wrote them; max torque 0x6072 is the peak torque.
    assert_eq!(
        upload_value(sdo(d, read(0x60C2, 1), now)),
        (2, SdoSize::One)
    );
    assert_eq!(
        upload_value(sdo(d, read(0x60C2, 2), now)),
        ((-3i8) as u8 as u32, SdoSize::One)
    );
    assert_eq!(
        upload_value(sdo(d, read(0x1006, 0), now)),
        (2000, SdoSize::Four)
    );
    assert_eq!(upload_value(sdo(d, read(0x6072, 0), now)).0, 2923);
    // The response's wire bytes: 583#4B41600050020000.
    let f = d.on_frame(&read(0x6041, 0), now);
    assert_eq!(f[0].id(), 0x583);
    assert_eq!(f[0].data(), [0x4B, 0x41, 0x60, 0x00, 0x50, 0x02, 0, 0]);
}

#[test]
fn wrong_accesses_get_the_cia301_abort_codes() {
    let mut d = SimDrive::new(config());
    d.on_tick(Duration::ZERO);
    let t = ms(0);
    let cases = [
        (read(0x2000, 0), SdoAbortCode::NO_OBJECT),
        (read(0x6041, 1), SdoAbortCode::NO_SUBINDEX),
        (write(0x6041, 0, 1, SdoSize::Two), SdoAbortCode::READ_ONLY),
        (write(0x6064, 0, 1, SdoSize::Four), SdoAbortCode::READ_ONLY),
        (write(0x1000, 0, 1, SdoSize::Four), SdoAbortCode::READ_ONLY),
        (write(0x2000, 0, 1, SdoSize::Four), SdoAbortCode::NO_OBJECT),
        (
            write(0x6060, 0, 8, SdoSize::Two),
            SdoAbortCode::LENGTH_TOO_HIGH,
        ),
        (
            write(0x1017, 0, 8, SdoSize::One),
            SdoAbortCode::LENGTH_TOO_LOW,
        ),
        (
            write(0x6060, 0, 1, SdoSize::One),
            SdoAbortCode::INVALID_VALUE,
        ),
        (
            write(0x605A, 0, 9, SdoSize::Two),
            SdoAbortCode::INVALID_VALUE,
        ),
        (
            write(0x60C2, 2, 1, SdoSize::One),
            SdoAbortCode::INVALID_VALUE,
        ),
        // PDO mapping while the PDO is valid (power-on: valid at 0x200 + node).
        (
            write(0x1600, 0, 0, SdoSize::One),
            SdoAbortCode::DEVICE_STATE,
        ),
        (
            write(0x1A00, 1, 0x6064_0020, SdoSize::Four),
            SdoAbortCode::DEVICE_STATE,
        ),
        // Only the predefined identifier.
        (
            write(0x1400, 1, 0x8000_0290, SdoSize::Four),
            SdoAbortCode::INVALID_VALUE,
        ),
        (
            write(0x1800, 2, 0, SdoSize::One),
            SdoAbortCode::INVALID_VALUE,
        ),
    ];
    for (request, code) in cases {
        let r = sdo(&mut d, request, t);
        assert_eq!(abort_code(r), code, "{request:?}");
        let SdoResponse::Abort(a) = r else {
            unreachable!()
        };
        assert_eq!(
            (a.index, a.subindex),
            (
                u16::from_le_bytes([request.data()[1], request.data()[2]]),
                request.data()[3]
            )
        );
    }
    // A segmented download initiate: command specifier not supported.
    let seg = CanFrame::new(0x603, &[0x21, 0x00, 0x10, 0, 9, 0, 0, 0]).unwrap();
    assert_eq!(
        abort_code(sdo(&mut d, seg, t)),
        SdoAbortCode::COMMAND_SPECIFIER
    );
    // Wrong length or another node: no answer.
    assert!(
        d.on_frame(&CanFrame::new(0x603, &[0x40]).unwrap(), t)
            .is_empty()
    );
    let other = SdoRequest::Upload {
        index: 0x6041,
        subindex: 0,
    }
    .encode(NodeId::new(4).unwrap());
    assert!(d.on_frame(&other, t).is_empty());
    // A client abort is not answered.
    let abort = SdoRequest::Abort(pmc_proto::can::SdoAbort {
        index: 0x6041,
        subindex: 0,
        code: SdoAbortCode::TIMEOUT,
    })
    .encode(node());
    assert!(d.on_frame(&abort, t).is_empty());
    // Every abort was logged.
    let aborts = std::iter::from_fn(|| d.pop_event())
        .filter(|e| matches!(e, SimEvent::SdoAbort { .. }))
        .count();
    assert_eq!(aborts, 16);
}

// ----- CiA 402 and PDOs --------------------------------------------------------------------

#[test]
fn controlword_sequence_reaches_operation_enabled() {
    let mut m = Master::new(config());
    m.start_up(100);
    let path = m.enable();
    use Cia402State::*;
    assert_eq!(
        path,
        [
            SwitchOnDisabled,
            ReadyToSwitchOn,
            SwitchedOn,
            OperationEnabled
        ]
    );
    // Statuswords as real drives report them; bit 12 (following the target) in CSP.
    let t = m.tpdo(0x0F, START, 0);
    assert_eq!(t.statusword, 0x1237);
    assert_eq!(t.position_actual_counts, START);
    assert_eq!(t.torque_actual_permille, 0);
    // Transition 5, 8, 9 back down; 0x07 shows Switched On 0x0233.
    assert_eq!(m.tpdo(0x07, START, 0).statusword, 0x0233);
    assert_eq!(m.tpdo(0x06, START, 0).statusword, 0x0231);
    assert_eq!(m.tpdo(0x00, START, 0).statusword, 0x0250);
}

#[test]
fn tpdo1_only_on_sync_in_operational_with_the_configured_layout() {
    let mut m = Master::new(config());
    // Pre-operational: SYNC and RPDO do nothing visible; the RPDO is not even applied.
    m.drive.on_frame(&rpdo(0x06, 0, 0), ms(1));
    assert!(m.drive.on_frame(&encode_sync(), ms(1)).is_empty());
    assert_eq!(m.drive.cia402_state(), Cia402State::SwitchOnDisabled);
    // Power-on PDO defaults (CiA 402: TPDO1 = statusword, event-driven) send nothing on SYNC.
    m.drive.on_frame(&nmt(NmtCommand::Start, None), ms(2));
    assert!(m.drive.on_frame(&encode_sync(), ms(3)).is_empty());
    m.drive
        .on_frame(&nmt(NmtCommand::EnterPreOperational, None), ms(4));
    m.start_up(100);
    let out = m.drive.on_frame(&encode_sync(), ms(5));
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].id(), 0x183);
    assert_eq!(out[0].len(), 8);
    // 0x0250 statusword, 40000 = 0x9C40 counts, 0 per mille.
    assert_eq!(out[0].data(), [0x50, 0x02, 0x40, 0x9C, 0, 0, 0, 0]);
    // The RPDO acts at the SYNC, not on arrival (transmission type 1).
    m.drive.on_frame(&rpdo(0x06, START, 0), ms(6));
    assert_eq!(m.drive.cia402_state(), Cia402State::SwitchOnDisabled);
    let t = tpdo_of(&decoded(&m.drive.on_frame(&encode_sync(), ms(6)))).unwrap();
    assert_eq!(t.statusword, 0x0231);
    // Every second SYNC with transmission type 2.
    m.drive
        .on_frame(&nmt(NmtCommand::EnterPreOperational, None), ms(7));
    sdo(&mut m.drive, write(0x1800, 2, 2, SdoSize::One), ms(7));
    m.drive.on_frame(&nmt(NmtCommand::Start, None), ms(7));
    let sent: Vec<usize> = (0..6)
        .map(|k| m.drive.on_frame(&encode_sync(), ms(8 + k)).len())
        .collect();
    assert_eq!(sent, [0, 1, 0, 1, 0, 1]);
}

#[test]
fn a_remapped_tpdo_carries_what_was_mapped() {
    let mut m = Master::new(config());
    let t = ms(1);
    for (i, s, v, size) in [
        (0x1800, 1, 0x8000_0183, SdoSize::Four),
        (0x1800, 2, 1, SdoSize::One),
        (0x1A00, 0, 0, SdoSize::One),
        (0x1A00, 1, 0x6064_0020, SdoSize::Four),
        (0x1A00, 2, 0x6061_0008, SdoSize::Four),
        (0x1A00, 0, 2, SdoSize::One),
        (0x1800, 1, 0x183, SdoSize::Four),
        (0x6060, 0, 8, SdoSize::One),
    ] {
        assert!(matches!(
            sdo(&mut m.drive, write(i, s, v, size), t),
            SdoResponse::Download { .. }
        ));
    }
    m.drive.on_frame(&nmt(NmtCommand::Start, None), t);
    let out = m.drive.on_frame(&encode_sync(), t);
    assert_eq!(out[0].data(), [0x40, 0x9C, 0, 0, 8]);
}

#[test]
fn a_short_rpdo_is_not_processed_and_reported_once() {
    let mut m = Master::new(config());
    m.start_up(100);
    let short = CanFrame::new(0x203, &[0x06, 0x00]).unwrap();
    let out = decoded(&m.drive.on_frame(&short, ms(1)));
    assert_eq!(
        emcy_of(&out),
        [Emcy {
            error_code: EMCY_PDO_LENGTH,
            error_register: 0x11,
            vendor: [0; 5]
        }]
    );
    assert!(m.drive.on_frame(&short, ms(2)).is_empty());
    m.drive.on_frame(&encode_sync(), ms(3));
    assert_eq!(m.drive.cia402_state(), Cia402State::SwitchOnDisabled);
}

// ----- the servo model ---------------------------------------------------------------------

#[test]
fn position_follows_a_step_and_settles_with_torque_back_to_the_offset() {
    let mut m = Master::new(config());
    m.start_up(100);
    m.enable();
    let gains = m.drive.gains();
    let target = START + 5000;
    let offset = 300; // per mille
    let (mut prev_r, mut prev_p) = (START, START);
    let mut peak = i32::MIN;
    for k in 0..500 {
        let t = m.tpdo(0x0F, target, offset);
        // Torque actual = offset + the tracking term of the wire values, within rounding.
        let u = gains.tracking_torque_nm(target, prev_r, t.position_actual_counts, prev_p);
        let expect = (f64::from(offset) + u / RATED_NM * 1000.0).clamp(-2923.1, 2923.1);
        assert!(
            (f64::from(t.torque_actual_permille) - expect).abs() <= 0.5 + 1e-9,
            "cycle {k}: {} vs {expect}",
            t.torque_actual_permille
        );
        peak = peak.max(t.position_actual_counts);
        (prev_r, prev_p) = (target, t.position_actual_counts);
    }
    let t = m.tpdo(0x0F, target, offset);
    assert_eq!(t.position_actual_counts, target);
    assert_eq!(t.torque_actual_permille, offset);
    // A step overshoots by 21 % at wn T = 0.2: the loop's zero, sampled (see servo.rs).
    assert!(peak <= START + 5000 * 122 / 100, "overshoot to {peak}");
}

#[test]
fn a_ramp_is_tracked_and_the_torque_saturates_at_the_peak() {
    let mut m = Master::new(config());
    m.start_up(100);
    m.enable();
    // 20 rad/s = 417 counts per 2 ms.
    let mut last = Tpdo1 {
        statusword: 0,
        position_actual_counts: 0,
        torque_actual_permille: 0,
    };
    let mut target = START;
    for _ in 0..600 {
        target += 417;
        last = m.tpdo(0x0F, target, 0);
    }
    assert!(
        (target - last.position_actual_counts).abs() <= 2,
        "{last:?}"
    );
    // A feed-forward beyond the peak torque: the torque actual stops at 0x6072 = 2923.
    let t = m.tpdo(0x0F, target + 417, 3500);
    assert_eq!(t.torque_actual_permille, 2923);
    let t = m.tpdo(0x0F, target + 834, -3500);
    assert_eq!(t.torque_actual_permille, -2923);
}

#[test]
fn the_model_is_deterministic() {
    let run = || {
        let mut m = Master::new(config());
        m.start_up(100);
        m.enable();
        (0..300)
            .map(|k| {
                let r = START + (10_000.0 * (f64::from(k) * 0.05).sin()) as i32;
                m.tpdo(0x0F, r, (k % 50) as i16)
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(run(), run());
}

#[test]
fn following_error_beyond_the_window_faults_with_emcy_8611() {
    // A target step with no feed-forward for it: the tracking loop alone must move the motor.
    let mut m = Master::new(SimDriveConfig {
        servo: ServoModel {
            inertia_in_feed_forward: false,
            ..ServoModel::DEFAULT
        },
        ..config()
    });
    m.start_up(100);
    m.enable();
    // 0x6065 defaults to one revolution.
    let out = m.cycle(0x0F, START + CPR as i32 + 1, 0);
    assert_eq!(emcy_of(&out)[0].error_code, EMCY_FOLLOWING_ERROR);
    let t = tpdo_of(&out).unwrap();
    assert_eq!(
        Cia402State::from_statusword(t.statusword),
        Ok(Cia402State::FaultReactionActive)
    );
    assert_ne!(t.statusword & pmc_proto::can::SW_CSP_FOLLOWING_ERROR, 0);
    assert_eq!(t.position_actual_counts, START);
}

#[test]
fn quick_stop_brakes_then_switch_on_disabled() {
    let mut m = Master::new(config());
    m.start_up(100);
    m.enable();
    let mut target = START;
    for _ in 0..300 {
        target += 2000; // 48 rad/s
        m.tpdo(0x0F, target, 0);
    }
    let mut states = vec![];
    for _ in 0..20 {
        let t = m.tpdo(0x02, target, 0);
        states.push(Cia402State::from_statusword(t.statusword).unwrap());
    }
    let qs = states
        .iter()
        .filter(|s| **s == Cia402State::QuickStopActive)
        .count();
    // 48 rad/s at 10000 rad/s^2: about 5 ms, three SYNCs, then Switch On Disabled.
    assert!((2..=4).contains(&qs), "{states:?}");
    assert_eq!(states.last(), Some(&Cia402State::SwitchOnDisabled));
}

/// Enabled, then NMT `command` with 0x6007 = `option`: what the drive sent, and its state.
fn nmt_while_enabled(option: i16, command: NmtCommand) -> (Vec<CanMessage>, SimDrive) {
    let mut m = Master::new(config());
    m.start_up_with(
        100,
        &[
            PERIOD_2MS[0],
            PERIOD_2MS[1],
            PERIOD_2MS[2],
            SdoExpedited::u16(0x6007, 0, option as u16),
        ],
    );
    m.enable();
    assert_eq!(m.drive.cia402_state(), Cia402State::OperationEnabled);
    while m.drive.pop_event().is_some() {}
    let out = decoded(&m.drive.on_frame(&nmt(command, None), m.now));
    (out, m.drive)
}

#[test]
fn nmt_ending_the_pdo_connection_while_enabled_takes_the_0x6007_reaction() {
    use Cia402State::*;
    // Power-on 0x6007 is 1 (fault signal), the CiA 402-2 default.
    let mut d = SimDrive::new(config());
    d.on_tick(Duration::ZERO);
    assert_eq!(
        upload_value(sdo(&mut d, read(0x6007, 0), ms(0))),
        (1, SdoSize::Two)
    );
    for (option, state) in [
        (0, OperationEnabled),
        (1, FaultReactionActive),
        (2, SwitchOnDisabled),
        (3, QuickStopActive),
    ] {
        let (out, mut d) = nmt_while_enabled(option, NmtCommand::EnterPreOperational);
        assert_eq!(d.cia402_state(), state, "0x6007 = {option}");
        let codes: Vec<u16> = emcy_of(&out).iter().map(|e| e.error_code).collect();
        let expect: &[u16] = if option == 1 {
            &[EMCY_COMMUNICATION]
        } else {
            &[]
        };
        assert_eq!(codes, expect, "0x6007 = {option}");
        let events: Vec<SimEvent> = std::iter::from_fn(|| d.pop_event()).collect();
        assert!(
            events.contains(&SimEvent::AbortConnection {
                cause: ConnectionLoss::Nmt,
                option,
                from: OperationEnabled
            }),
            "{events:?}"
        );
    }
    // NMT Stopped (CiA 402-2 names it): the reaction, but no EMCY in Stopped.
    let (out, d) = nmt_while_enabled(1, NmtCommand::Stop);
    assert_eq!(d.cia402_state(), FaultReactionActive);
    assert!(emcy_of(&out).is_empty(), "{out:?}");
    // Reset communication, too; a reset node resets the application whatever 0x6007 says.
    let (_, d) = nmt_while_enabled(2, NmtCommand::ResetCommunication);
    assert_eq!(d.cia402_state(), SwitchOnDisabled);
    let (out, d) = nmt_while_enabled(1, NmtCommand::ResetNode);
    assert_eq!(d.cia402_state(), SwitchOnDisabled);
    assert!(emcy_of(&out).is_empty(), "{out:?}");
}

// ----- fault switches ----------------------------------------------------------------------

fn with_faults(faults: SimFaults) -> SimDriveConfig {
    SimDriveConfig { faults, ..config() }
}

#[test]
fn stop_heartbeat_from_power_on_sends_only_the_boot_up() {
    let mut d = SimDrive::new(with_faults(SimFaults {
        stop_heartbeat: Some(SimFaultTrigger::PowerOn),
        ..SimFaults::default()
    }));
    assert_eq!(d.on_tick(Duration::ZERO).len(), 1); // boot-up
    assert!(heartbeats(&mut d, 1, 1000).is_empty());
    // Everything else still works.
    assert!(matches!(
        sdo(&mut d, read(0x6041, 0), ms(1001)),
        SdoResponse::Upload(_)
    ));
}

#[test]
fn stop_heartbeat_after_the_first_sync() {
    let mut d = SimDrive::new(with_faults(SimFaults {
        stop_heartbeat: Some(SimFaultTrigger::AfterFirstSync(ms(250))),
        ..SimFaults::default()
    }));
    d.on_tick(Duration::ZERO);
    assert_eq!(heartbeats(&mut d, 1, 150).len(), 1); // at 100
    d.on_frame(&encode_sync(), ms(150)); // the clock starts: stop at 400
    let hb: Vec<u64> = heartbeats(&mut d, 151, 900).iter().map(|h| h.0).collect();
    assert_eq!(hb, [200, 300]);
    assert!(std::iter::from_fn(|| d.pop_event()).any(|e| e == SimEvent::HeartbeatStopped));
}

#[test]
fn emcy_at_a_sync_then_fault_and_fault_reset() {
    let mut m = Master::new(with_faults(SimFaults {
        emcy: Some((SimFaultTrigger::AtSync(40), 0x2310)),
        ..SimFaults::default()
    }));
    m.start_up(100);
    m.enable();
    let syncs = m.drive.syncs_seen();
    for _ in syncs..39 {
        let t = m.tpdo(0x0F, START, 0);
        assert_eq!(t.statusword, 0x1237);
    }
    // SYNC #40: EMCY first, then the TPDO shows Fault Reaction Active; then Fault.
    let out = m.cycle(0x0F, START, 0);
    assert!(matches!(out[0], CanMessage::Emcy(..)), "{out:?}");
    assert_eq!(
        emcy_of(&out),
        [Emcy {
            error_code: 0x2310,
            error_register: 0x03,
            vendor: [0; 5]
        }]
    );
    assert_eq!(tpdo_of(&out).unwrap().statusword, 0x021F);
    assert_eq!(m.tpdo(0x0F, START, 0).statusword, 0x0218);
    assert_eq!(
        upload_value(sdo(&mut m.drive, read(0x603F, 0), m.now)).0,
        0x2310
    );
    // Fault reset needs the rising edge of bit 7: 0x00 then 0x80. EMCY 0x0000 says so.
    // Fault reset at the rising edge of bit 7 (the 0x0F before had it clear).
    assert_eq!(m.tpdo(0x80, START, 0).statusword, 0x0250);
    let path = m.enable();
    assert_eq!(path.last(), Some(&Cia402State::OperationEnabled));
    // One injection only.
    for _ in 0..50 {
        assert!(emcy_of(&m.cycle(0x0F, START, 0)).is_empty());
    }
}

#[test]
fn fault_reset_sends_emcy_zero() {
    let mut m = Master::new(with_faults(SimFaults {
        emcy: Some((SimFaultTrigger::AtSync(1), 0x1000)),
        ..SimFaults::default()
    }));
    m.start_up(100);
    m.cycle(0x00, START, 0); // SYNC 1: fault
    m.cycle(0x00, START, 0); // Fault
    let out = m.cycle(0x80, START, 0);
    assert_eq!(emcy_of(&out)[0].error_code, 0);
    assert_eq!(tpdo_of(&out).unwrap().statusword, 0x0250);
    assert_eq!(upload_value(sdo(&mut m.drive, read(0x1001, 0), m.now)).0, 0);
}

#[test]
fn emcy_in_seconds_ends_the_fault_reaction_by_itself_without_sync() {
    let mut d = SimDrive::new(with_faults(SimFaults {
        emcy: Some((SimFaultTrigger::AfterFirstSync(ms(100)), 0x4310)),
        ..SimFaults::default()
    }));
    d.on_tick(Duration::ZERO);
    d.on_frame(&encode_sync(), ms(10));
    assert!(emcy_of(&decoded(&d.on_tick(ms(109)))).is_empty());
    let out = decoded(&d.on_tick(ms(110)));
    assert_eq!(emcy_of(&out)[0].error_code, 0x4310);
    assert_eq!(d.cia402_state(), Cia402State::FaultReactionActive);
    d.on_tick(ms(110) + FAULT_REACTION_TIMEOUT);
    assert_eq!(d.cia402_state(), Cia402State::Fault);
}

#[test]
fn silent_stops_answering_everything() {
    let mut m = Master::new(with_faults(SimFaults {
        silent: Some(SimFaultTrigger::AfterFirstSync(ms(50))),
        ..SimFaults::default()
    }));
    m.start_up(10);
    m.enable();
    let mut answered = 0;
    while tpdo_of(&m.cycle(0x0F, START, 0)).is_some() {
        answered += 1;
        assert!(answered < 100);
    }
    assert!(m.drive.is_silent());
    // 50 ms after the first SYNC (2 ms, the first enable cycle): the RPDO of cycle 26 at
    // 52 ms finds the drive silent, so it never counts SYNC 26.
    assert_eq!(m.drive.syncs_seen(), 25);
    let t = m.now;
    assert!(m.drive.on_frame(&read(0x6041, 0), t).is_empty());
    assert!(
        m.drive
            .on_frame(&nmt(NmtCommand::ResetNode, None), t)
            .is_empty()
    );
    assert!(heartbeats(&mut m.drive, t.as_millis() as u64, 2000).is_empty());
}

#[test]
fn refuse_enable_stays_switched_on() {
    let mut m = Master::new(with_faults(SimFaults {
        refuse_enable: true,
        ..SimFaults::default()
    }));
    m.start_up(100);
    let path = m.enable();
    use Cia402State::*;
    assert_eq!(path, [SwitchOnDisabled, ReadyToSwitchOn, SwitchedOn]);
    for _ in 0..20 {
        assert_eq!(m.tpdo(0x0F, START, 0).statusword, 0x0233);
    }
    // 3 + 4 straight from Ready To Switch On is refused too.
    m.tpdo(0x06, START, 0);
    assert_eq!(m.tpdo(0x0F, START, 0).statusword, 0x0233);
    let refusals = std::iter::from_fn(|| m.drive.pop_event())
        .filter(|e| *e == SimEvent::EnableRefused)
        .count();
    assert_eq!(refusals, 2, "logged once per attempt");
}

// ----- the four drives ---------------------------------------------------------------------

fn cell() -> pmc_config::CellConfig {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../rt-config/cell.toml");
    pmc_config::CellConfig::load(&path).unwrap()
}

#[test]
fn four_drives_answer_in_motor_order_and_stop_after_n_syncs() {
    let mut cfg = DriveSimConfig::from_cell(&cell());
    cfg.exit_after_syncs = Some(3);
    let mut sim = DriveSim::new(&cfg);
    let boot: Vec<u16> = sim
        .on_tick(Duration::ZERO)
        .iter()
        .map(CanFrame::id)
        .collect();
    assert_eq!(boot, [0x701, 0x702, 0x703, 0x704]);
    sim.on_frame(&nmt(NmtCommand::EnterPreOperational, None), ms(1));
    for d in cfg.drives {
        for w in startup_sdo_writes(d.node, &cell().drive_settings()) {
            let out = sim.on_frame(&SdoRequest::Download(w).encode(d.node), ms(1));
            assert_eq!(out.len(), 1);
            assert_eq!(out[0].id(), 0x580 + u16::from(d.node.get()));
            assert_eq!(out[0].data()[0], 0x60);
        }
    }
    sim.on_frame(&nmt(NmtCommand::Start, None), ms(2));
    for k in 1..=3 {
        let ids: Vec<u16> = sim
            .on_frame(&encode_sync(), ms(2 + k))
            .iter()
            .map(CanFrame::id)
            .collect();
        assert_eq!(ids, [0x181, 0x182, 0x183, 0x184]);
    }
    assert!(sim.finished());
    assert_eq!(sim.syncs_seen(), 3);
    // Nothing after the end: no TPDO, no heartbeat.
    assert!(sim.on_frame(&encode_sync(), ms(10)).is_empty());
    assert!(sim.on_tick(ms(10_000)).is_empty());
    let (first_node, first) = sim.pop_event().unwrap();
    assert_eq!((first_node.get(), first), (1, SimEvent::BootUp));
}

#[test]
fn fault_switches_must_address_a_drive_of_the_cell_once() {
    let mut cfg = DriveSimConfig::from_cell(&cell());
    let e = cfg
        .add_fault(&SimFaultSwitch::parse_emcy("9@1").unwrap())
        .unwrap_err();
    assert_eq!(
        e.to_string(),
        "--fault-emcy 9: node 9 is not a drive of the cell (node-ids = [1, 2, 3, 4])"
    );
    let s = SimFaultSwitch::parse_silent("2@#5").unwrap();
    cfg.add_fault(&s).unwrap();
    assert_eq!(
        cfg.add_fault(&s).unwrap_err().to_string(),
        "--fault-silent is given twice for node 2"
    );
    assert_eq!(
        cfg.drives[1].faults.silent,
        Some(SimFaultTrigger::AtSync(5))
    );
}

#[test]
fn interpolation_period_powers_on_at_1_ms_and_round_trips() {
    for period_us in [2000, 1628, 10_000] {
        let mut d = SimDrive::new(SimDriveConfig {
            period_us,
            ..config()
        });
        d.on_tick(Duration::ZERO);
        // CiA 402-2 0x60C2: sub 0 = 2, 1 x 10^-3 s as drives ship it, whatever the cell's period.
        assert_eq!(
            upload_value(sdo(&mut d, read(0x60C2, 0), ms(0))),
            (2, SdoSize::One)
        );
        assert_eq!(
            upload_value(sdo(&mut d, read(0x60C2, 1), ms(0))),
            (1, SdoSize::One)
        );
        assert_eq!(
            upload_value(sdo(&mut d, read(0x60C2, 2), ms(0))),
            (-3i8 as u8 as u32, SdoSize::One)
        );
        assert_eq!(d.interpolation_period_us(), 1000);
        // The model steps by the cell's exact period until 0x60C2 is written.
        assert!((d.gains().period_s - f64::from(period_us) * 1e-6).abs() < 1e-15);
    }
    let mut d = SimDrive::new(config());
    d.on_tick(Duration::ZERO);
    let t = ms(0);
    for (sub, value) in [(1, 10), (2, -4i8 as u8)] {
        assert_eq!(
            sdo(&mut d, write(0x60C2, sub, value.into(), SdoSize::One), t),
            SdoResponse::Download {
                index: 0x60C2,
                subindex: sub
            }
        );
    }
    assert_eq!(upload_value(sdo(&mut d, read(0x60C2, 1), t)).0, 10);
    assert_eq!(upload_value(sdo(&mut d, read(0x60C2, 2), t)).0, 0xFC);
    assert_eq!(d.interpolation_period_us(), 1000);
    assert!((d.gains().period_s - 0.001).abs() < 1e-15);
    // Index -6..=0 only, value 0 is no period, sub 0 is read-only; nothing changes.
    for (sub, value, code) in [
        (2, -7i8 as u8, SdoAbortCode::INVALID_VALUE),
        (2, 1, SdoAbortCode::INVALID_VALUE),
        (1, 0, SdoAbortCode::INVALID_VALUE),
        (0, 3, SdoAbortCode::READ_ONLY),
    ] {
        let r = sdo(&mut d, write(0x60C2, sub, value.into(), SdoSize::One), t);
        assert_eq!(abort_code(r), code, "0x60C2:{sub} = {value}");
    }
    assert_eq!(d.interpolation_period_us(), 1000);
    sdo(&mut d, write(0x60C2, 1, 4, SdoSize::One), t);
    assert!((d.gains().period_s - 0.0004).abs() < 1e-15);
}

// ----- strict CSP enable (0x60C2 against 0x1006 or the SYNCs) -------------------------------

/// A master that writes `period` (0x60C2 and 0x1006 as it likes) at start-up, then asks for
/// Operation Enabled; the states it saw and everything the drive sent.
fn enable_with(period: &[SdoExpedited]) -> (Master, Vec<Cia402State>, Vec<CanMessage>) {
    let mut m = Master::new(config());
    m.start_up_with(100, period);
    let mut seen = vec![];
    let mut states = vec![];
    for cw in [0x06, 0x07, 0x0F, 0x0F, 0x0F] {
        let out = m.cycle(cw, START, 0);
        states.push(Cia402State::from_statusword(tpdo_of(&out).unwrap().statusword).unwrap());
        seen.extend(out);
    }
    (m, states, seen)
}

#[test]
fn csp_enable_is_refused_until_0x60c2_is_the_sync_period_of_0x1006() {
    use Cia402State::*;
    // 0x60C2 left at its 1 ms, 0x1006 = 2000 us: transition 4 refused, no EMCY.
    let (mut m, states, seen) = enable_with(&[PERIOD_2MS[2]]);
    assert_eq!(
        states,
        [
            ReadyToSwitchOn,
            SwitchedOn,
            SwitchedOn,
            SwitchedOn,
            SwitchedOn
        ]
    );
    assert!(emcy_of(&seen).is_empty(), "{seen:?}");
    assert_eq!(m.tpdo(0x0F, START, 0).statusword, 0x0233);
    let refusals: Vec<SimEvent> = std::iter::from_fn(|| m.drive.pop_event())
        .filter(|e| matches!(e, SimEvent::EnableRefusedInterpolation { .. }))
        .collect();
    assert_eq!(
        refusals,
        [SimEvent::EnableRefusedInterpolation {
            interpolation_us: 1000,
            sync: SyncPeriod::CycleCommunicationPeriod(2000)
        }],
        "logged once per attempt"
    );
    // The master fixes 0x60C2 (20 x 10^-4 s is 2000 us too): the next Enable Operation works.
    for w in [
        SdoExpedited::u8(0x60C2, 1, 20),
        SdoExpedited::u8(0x60C2, 2, -4i8 as u8),
    ] {
        sdo(&mut m.drive, SdoRequest::Download(w).encode(node()), m.now);
    }
    assert_eq!(m.tpdo(0x0F, START, 0).statusword, 0x1237);

    // Exactly: 0x1006 = 2001 us against 0x60C2 = 2000 us is refused.
    let (_, states, _) = enable_with(&[
        PERIOD_2MS[0],
        PERIOD_2MS[1],
        SdoExpedited::u32(0x1006, 0, 2001),
    ]);
    assert_eq!(states.last(), Some(&SwitchedOn));
    // 0x60C2 and 0x1006 both right: enabled at the third SYNC.
    let (_, states, _) = enable_with(&PERIOD_2MS);
    assert_eq!(states[2..], [OperationEnabled; 3]);
}

#[test]
fn with_0x1006_zero_the_measured_sync_interval_must_be_within_10_percent_of_0x60c2() {
    use Cia402State::*;
    // SYNCs 2 ms apart: 2.2 ms is 9 % off, accepted; 2.3 ms is 13 % off, refused.
    let (_, states, _) = enable_with(&[
        SdoExpedited::u8(0x60C2, 1, 22),
        SdoExpedited::u8(0x60C2, 2, -4i8 as u8),
    ]);
    assert_eq!(states[2], OperationEnabled);
    let (mut m, states, _) = enable_with(&[
        SdoExpedited::u8(0x60C2, 1, 23),
        SdoExpedited::u8(0x60C2, 2, -4i8 as u8),
    ]);
    assert_eq!(states.last(), Some(&SwitchedOn));
    assert!(std::iter::from_fn(|| m.drive.pop_event()).any(|e| e
        == SimEvent::EnableRefusedInterpolation {
            interpolation_us: 2300,
            sync: SyncPeriod::Measured(ms(2))
        }));
    // Before two SYNCs the period is unknown: an Enable Operation by SDO is refused.
    let mut d = SimDrive::new(config());
    d.on_tick(Duration::ZERO);
    for (i, s, v, size) in [
        (0x6060, 0, 8, SdoSize::One),
        (0x60C2, 1, 2, SdoSize::One),
        (0x6040, 0, 0x06, SdoSize::Two),
        (0x6040, 0, 0x07, SdoSize::Two),
        (0x6040, 0, 0x0F, SdoSize::Two),
    ] {
        sdo(&mut d, write(i, s, v, size), ms(1));
    }
    assert_eq!(d.cia402_state(), SwitchedOn);
    d.on_frame(&encode_sync(), ms(2));
    d.on_frame(&encode_sync(), ms(4));
    sdo(&mut d, write(0x6040, 0, 0x0F, SdoSize::Two), ms(5));
    assert_eq!(d.cia402_state(), OperationEnabled);
}

// ----- the objects a master or a cell file writes -----------------------------------------

#[test]
fn the_masters_configuration_objects_exist_with_their_types_and_read_back() {
    // 10 ms as 1 x 10^-2 s or as 10 x 10^-3 s; the heartbeat of node 127; quick stop on a lost
    // connection; a cell file's following error window and max torque.
    for (value, index) in [(1u8, -2i8), (10, -3)] {
        let mut d = SimDrive::new(SimDriveConfig {
            period_us: 10_000,
            ..config()
        });
        d.on_tick(Duration::ZERO);
        d.on_frame(&nmt(NmtCommand::EnterPreOperational, None), ms(1));
        let writes = [
            SdoExpedited::u8(0x60C2, 1, value),
            SdoExpedited::u8(0x60C2, 2, index as u8),
            SdoExpedited::u32(0x1006, 0, 10_000),
            SdoExpedited::u32(0x1016, 1, (u32::from(MASTER) << 16) | 300),
            SdoExpedited::u16(0x6007, 0, 3),
            SdoExpedited::u32(0x6065, 0, 50_000),
            SdoExpedited::u16(0x6066, 0, 10),
            SdoExpedited::u16(0x6072, 0, 2000),
            SdoExpedited::u8(0x1029, 1, 1),
        ];
        for w in writes {
            let r = sdo(&mut d, SdoRequest::Download(w).encode(node()), ms(1));
            assert_eq!(
                r,
                SdoResponse::Download {
                    index: w.index(),
                    subindex: w.subindex()
                }
            );
            let r = sdo(&mut d, read(w.index(), w.subindex()), ms(1));
            assert_eq!(
                r,
                SdoResponse::Upload(w),
                "{:04X}:{}",
                w.index(),
                w.subindex()
            );
        }
        assert_eq!(d.interpolation_period_us(), 10_000);
        assert!((d.gains().period_s - 0.01).abs() < 1e-15);
    }
}

#[test]
fn power_on_values_and_ranges_of_the_new_objects() {
    let mut d = SimDrive::new(config());
    d.on_tick(Duration::ZERO);
    let t = ms(0);
    for (index, sub, value, size) in [
        (0x1006, 0, 0, SdoSize::Four),
        (0x1016, 0, 4, SdoSize::One),
        (0x1016, 1, 0, SdoSize::Four),
        (0x1016, 4, 0, SdoSize::Four),
        (0x1029, 0, 1, SdoSize::One),
        (0x1029, 1, 0, SdoSize::One),
        (0x6007, 0, 1, SdoSize::Two),
        (0x6065, 0, CPR, SdoSize::Four),
        (0x6066, 0, 0, SdoSize::Two),
    ] {
        assert_eq!(
            upload_value(sdo(&mut d, read(index, sub), t)),
            (value, size),
            "{index:04X}:{sub}"
        );
    }
    let entry = |node: u32, time_ms: u32| (node << 16) | time_ms;
    let cases = [
        // 0x1016: reserved bits 31..24, a node watched twice, no sub 5, sub 0 is constant.
        (
            write(0x1016, 1, 0x0100_0000 | entry(127, 300), SdoSize::Four),
            SdoAbortCode::INVALID_VALUE,
        ),
        (
            write(0x1016, 5, 0, SdoSize::Four),
            SdoAbortCode::NO_SUBINDEX,
        ),
        (write(0x1016, 0, 4, SdoSize::One), SdoAbortCode::READ_ONLY),
        (
            write(0x1016, 1, 300, SdoSize::Two),
            SdoAbortCode::LENGTH_TOO_LOW,
        ),
        // 0x1029:01 0..=2; 0x6007 0..=3 (negative: manufacturer-specific, none here).
        (
            write(0x1029, 1, 3, SdoSize::One),
            SdoAbortCode::INVALID_VALUE,
        ),
        (write(0x1029, 0, 1, SdoSize::One), SdoAbortCode::READ_ONLY),
        (
            write(0x6007, 0, 4, SdoSize::Two),
            SdoAbortCode::INVALID_VALUE,
        ),
        (
            write(0x6007, 0, 0xFFFF, SdoSize::Two),
            SdoAbortCode::INVALID_VALUE,
        ),
        (
            write(0x6066, 0, 5, SdoSize::Four),
            SdoAbortCode::LENGTH_TOO_HIGH,
        ),
        (write(0x6067, 0, 5, SdoSize::Four), SdoAbortCode::NO_OBJECT),
    ];
    for (request, code) in cases {
        assert_eq!(abort_code(sdo(&mut d, request, t)), code, "{request:?}");
    }
    let ok = |d: &mut SimDrive, request| {
        assert!(
            matches!(sdo(d, request, t), SdoResponse::Download { .. }),
            "{request:?}"
        );
    };
    ok(&mut d, write(0x1016, 1, entry(127, 300), SdoSize::Four));
    // The same node in another entry: 0x06040043 (CiA 301); with time 0 it is unused, fine.
    assert_eq!(
        abort_code(sdo(
            &mut d,
            write(0x1016, 2, entry(127, 200), SdoSize::Four),
            t
        )),
        SdoAbortCode::PARAMETER_INCOMPATIBLE
    );
    ok(&mut d, write(0x1016, 2, entry(127, 0), SdoSize::Four));
    ok(&mut d, write(0x1016, 3, entry(5, 100), SdoSize::Four));
    // The entry itself may be rewritten for its own node.
    ok(&mut d, write(0x1016, 1, entry(127, 400), SdoSize::Four));
    assert_eq!(
        upload_value(sdo(&mut d, read(0x1016, 1), t)).0,
        entry(127, 400)
    );
    assert_eq!(
        upload_value(sdo(&mut d, read(0x1016, 2), t)).0,
        entry(127, 0)
    );
    ok(&mut d, write(0x1006, 0, 2000, SdoSize::Four));
    ok(&mut d, write(0x1029, 1, 2, SdoSize::One));
    ok(&mut d, write(0x6007, 0, 0, SdoSize::Two));
    ok(&mut d, write(0x6066, 0, 7, SdoSize::Two));
    // Reset communication restores 0x1000..0x1FFF; reset node the drive profile too.
    d.on_frame(&nmt(NmtCommand::ResetCommunication, None), ms(1));
    for (index, sub, value) in [
        (0x1016, 1, 0),
        (0x1006, 0, 0),
        (0x1029, 1, 0),
        (0x6007, 0, 0),
    ] {
        assert_eq!(upload_value(sdo(&mut d, read(index, sub), ms(1))).0, value);
    }
    d.on_frame(&nmt(NmtCommand::ResetNode, None), ms(2));
    assert_eq!(upload_value(sdo(&mut d, read(0x6007, 0), ms(2))).0, 1);
    assert_eq!(upload_value(sdo(&mut d, read(0x6066, 0), ms(2))).0, 0);
}

#[test]
fn the_following_error_check_uses_0x6065_and_0x6066() {
    // A target step with no feed-forward for it: the motor lags for several periods.
    let run = |window: u32, timeout_ms: u16, step: i32| -> Option<usize> {
        let mut m = Master::new(SimDriveConfig {
            servo: ServoModel {
                inertia_in_feed_forward: false,
                ..ServoModel::DEFAULT
            },
            ..config()
        });
        let mut writes = PERIOD_2MS.to_vec();
        writes.extend([
            SdoExpedited::u32(0x6065, 0, window),
            SdoExpedited::u16(0x6066, 0, timeout_ms),
        ]);
        m.start_up_with(100, &writes);
        m.enable();
        (0..6).position(|_| {
            let out = m.cycle(0x0F, START + step, 0);
            emcy_of(&out)
                .iter()
                .any(|e| e.error_code == EMCY_FOLLOWING_ERROR)
        })
    };
    // 0x6066 = 0: at the first sample beyond the window.
    assert_eq!(run(1000, 0, 50_000), Some(0));
    // 5 ms: the error must last longer than that, three samples of 2 ms.
    assert_eq!(run(1000, 5, 50_000), Some(2));
    // A window of one revolution (the power-on value) takes this step.
    assert_eq!(run(CPR, 0, 50_000), None);
    // 0xFFFF_FFFF switches the check off (CiA 402-2 0x6065).
    assert_eq!(run(u32::MAX, 0, 3 * CPR as i32), None);
}

// ----- heartbeat consumer (0x1016), 0x6007, 0x1029 ----------------------------------------

/// A drive whose master writes 0x1016:01 = node 127, 50 ms, 0x6007 = `option` and 0x1029:01
/// = `behaviour` at start-up, sends one heartbeat, and enables it.
fn watched(option: i16, behaviour: u8) -> Master {
    let mut m = Master::new(config());
    let mut writes = PERIOD_2MS.to_vec();
    writes.extend([
        SdoExpedited::u32(0x1016, 1, (u32::from(MASTER) << 16) | 50),
        SdoExpedited::u16(0x6007, 0, option as u16),
        SdoExpedited::u8(0x1029, 1, behaviour),
    ]);
    m.start_up_with(100, &writes);
    assert!(m.heartbeat().is_empty());
    let path = m.enable();
    assert_eq!(path.last(), Some(&Cia402State::OperationEnabled));
    m
}

/// Cycles (RPDO 0x0F, SYNC, 2 ms apart) without a heartbeat of the master until the drive's
/// EMCY 0x8130, and `after` more; everything it sent, and the cycle of the EMCY.
fn until_heartbeat_event(m: &mut Master, after: usize) -> (Vec<Vec<CanMessage>>, usize) {
    let mut cycles = vec![];
    let mut at = None;
    for k in 0..100 {
        let out = m.cycle(0x0F, START, 0);
        if at.is_none() && emcy_of(&out).iter().any(|e| e.error_code == EMCY_HEARTBEAT) {
            at = Some(k);
        }
        cycles.push(out);
        if at.is_some_and(|a| k >= a + after) {
            break;
        }
    }
    (cycles, at.expect("a heartbeat event"))
}

#[test]
fn no_heartbeat_event_before_the_first_heartbeat_after_the_entry_is_set() {
    let mut d = SimDrive::new(config());
    d.on_tick(Duration::ZERO);
    let entry = (u32::from(MASTER) << 16) | 100;
    sdo(&mut d, write(0x1016, 1, entry, SdoSize::Four), ms(1));
    // Ten seconds of silence: the entry waits for its node's first heartbeat.
    for t in 2..10_000 {
        assert!(emcy_of(&decoded(&d.on_tick(ms(t)))).is_empty(), "{t} ms");
    }
    assert_eq!(d.error_register(), 0);
    // A boot-up (0x00) is a heartbeat received: monitoring starts; lost after more than 100 ms.
    assert!(emcy_of(&decoded(&d.on_frame(&master_heartbeat(0x00), ms(10_000)))).is_empty());
    assert!(std::iter::from_fn(|| d.pop_event()).any(|e| e
        == SimEvent::HeartbeatMonitored {
            node: MASTER,
            time_ms: 100
        }));
    assert!(emcy_of(&decoded(&d.on_tick(ms(10_100)))).is_empty());
    let out = decoded(&d.on_tick(ms(10_101)));
    assert_eq!(
        emcy_of(&out),
        [Emcy {
            error_code: EMCY_HEARTBEAT,
            error_register: 0x11,
            vendor: [MASTER, 0, 0, 0, 0]
        }]
    );
    // Once: nothing more while the node stays silent.
    for t in 10_102..11_000 {
        assert!(emcy_of(&decoded(&d.on_tick(ms(t)))).is_empty(), "{t} ms");
    }
    // Another node's heartbeat, or a two-byte frame on 0x77F, does not re-arm it.
    d.on_frame(&CanFrame::new(0x705, &[0x05]).unwrap(), ms(11_000));
    d.on_frame(&CanFrame::new(0x77F, &[0x05, 0]).unwrap(), ms(11_000));
    assert_eq!(d.error_register(), 0x11);
}

#[test]
fn the_heartbeat_event_sends_one_emcy_8130_and_takes_the_0x6007_reaction() {
    use Cia402State::*;
    for (option, states) in [
        (0, &[OperationEnabled, OperationEnabled][..]),
        (1, &[FaultReactionActive, Fault][..]),
        (2, &[SwitchOnDisabled, SwitchOnDisabled][..]),
        (3, &[QuickStopActive, SwitchOnDisabled][..]),
    ] {
        let mut m = watched(option, 1);
        let (cycles, at) = until_heartbeat_event(&mut m, 5);
        // 50 ms of silence after the heartbeat at the start of enabling (3 cycles before).
        assert_eq!(at, 22, "0x6007 = {option}");
        let all: Vec<CanMessage> = cycles.concat();
        assert_eq!(
            emcy_of(&all),
            [Emcy {
                error_code: EMCY_HEARTBEAT,
                error_register: 0x11,
                vendor: [MASTER, 0, 0, 0, 0]
            }],
            "0x6007 = {option}: exactly one EMCY"
        );
        // The TPDO of the event's SYNC shows the reaction, and the next one where it led.
        let seen: Vec<Cia402State> = [at, at + 1]
            .iter()
            .map(|&k| Cia402State::from_statusword(tpdo_of(&cycles[k]).unwrap().statusword))
            .map(Result::unwrap)
            .collect();
        assert_eq!(seen, states, "0x6007 = {option}");
        assert_eq!(
            tpdo_of(&cycles[at - 1]).unwrap().statusword,
            0x1237,
            "0x6007 = {option}"
        );
        // 0x1001: generic and communication; 0x603F: the heartbeat error.
        assert_eq!(
            upload_value(sdo(&mut m.drive, read(0x1001, 0), m.now)).0,
            0x11
        );
        assert_eq!(
            upload_value(sdo(&mut m.drive, read(0x603F, 0), m.now)).0,
            0x8130
        );
        // 0x1029:01 = 1: no NMT state change.
        assert_eq!(m.drive.nmt_state(), NmtState::Operational);
    }
}

#[test]
fn the_heartbeat_event_changes_the_nmt_state_as_0x1029_says() {
    for (behaviour, nmt) in [
        (0, NmtState::PreOperational),
        (1, NmtState::Operational),
        (2, NmtState::Stopped),
    ] {
        let mut m = watched(2, behaviour);
        let (cycles, at) = until_heartbeat_event(&mut m, 2);
        assert_eq!(m.drive.nmt_state(), nmt, "0x1029:01 = {behaviour}");
        assert_eq!(m.drive.cia402_state(), Cia402State::SwitchOnDisabled);
        // The EMCY went out before the state change; TPDOs only while Operational.
        assert_eq!(emcy_of(&cycles[at]).len(), 1);
        let tpdos = cycles[at + 1..]
            .iter()
            .filter(|c| tpdo_of(c).is_some())
            .count();
        assert_eq!(tpdos, if nmt == NmtState::Operational { 2 } else { 0 });
    }
}

#[test]
fn the_next_heartbeat_re_arms_the_heartbeat_event() {
    let mut m = watched(0, 1);
    until_heartbeat_event(&mut m, 0);
    // Any state byte is a heartbeat: the error is gone, EMCY 0x0000 says so (CiA 301).
    let out = m.heartbeat();
    assert_eq!(
        emcy_of(&out),
        [Emcy {
            error_code: 0,
            error_register: 0,
            vendor: [0; 5]
        }]
    );
    assert_eq!(m.drive.error_register(), 0);
    assert!(
        std::iter::from_fn(|| m.drive.pop_event())
            .any(|e| e == SimEvent::HeartbeatResumed { node: MASTER })
    );
    // Monitored again from that heartbeat: a second event after another 50 ms.
    let (cycles, at) = until_heartbeat_event(&mut m, 0);
    assert_eq!(at, 25);
    assert_eq!(emcy_of(&cycles.concat()).len(), 1);
    assert_eq!(m.drive.error_register(), 0x11);
    // A heartbeat every 40 ms keeps it quiet.
    m.heartbeat();
    for k in 0..200 {
        if k % 20 == 0 {
            m.heartbeat();
        }
        assert!(emcy_of(&m.cycle(0x0F, START, 0)).is_empty(), "cycle {k}");
    }
    assert_eq!(m.drive.cia402_state(), Cia402State::OperationEnabled);
}

#[test]
fn a_quick_stop_on_a_lost_master_ends_by_the_drives_own_clock() {
    let mut m = watched(3, 0);
    m.heartbeat();
    let mut target = START;
    for k in 0..100 {
        if k % 20 == 0 {
            m.heartbeat();
        }
        target += 2000; // 48 rad/s
        assert_eq!(m.tpdo(0x0F, target, 0).statusword, 0x1237);
    }
    let moving = m.drive.position_actual_counts();
    // The master dies: no SYNC, no heartbeat; the drive's clock goes on, 1 ms ticks.
    let last = m.now;
    let mut states = vec![];
    for t in 1..=200 {
        m.drive.on_tick(last + ms(t));
        states.push(m.drive.cia402_state());
    }
    use Cia402State::*;
    // Heartbeat lost 50 ms after the last one (40 ms before the master died, so at 11 ms),
    // quick stop, and Switch On Disabled once stopped, with no SYNC; NMT Pre-Operational
    // (0x1029:01 = 0).
    let qs = states.iter().position(|s| *s == QuickStopActive).unwrap();
    assert_eq!(qs, 10, "{states:?}");
    assert!(states[..qs].iter().all(|s| *s == OperationEnabled));
    assert_eq!(states.last(), Some(&SwitchOnDisabled));
    assert_eq!(m.drive.nmt_state(), NmtState::PreOperational);
    // It braked from 48 rad/s: moved on (about 0.1 rad), then stopped.
    let stopped = m.drive.position_actual_counts();
    assert!(stopped > moving + 500, "{moving} -> {stopped}");
    m.drive.on_tick(last + ms(1000));
    assert_eq!(m.drive.position_actual_counts(), stopped);
}

/// `slots` cycles of a motion of per-period target steps `step(k)`; `skip` lists the cycles
/// the master skipped (no RPDO, no SYNC: its tick overran). Returns the TPDO1 per cycle (None
/// where skipped) and the drive.
fn run_with_skips(
    slots: usize,
    skip: &[usize],
    step: impl Fn(usize) -> i32,
) -> (Vec<Option<Tpdo1>>, SimDrive) {
    let mut m = Master::new(config());
    m.start_up(100);
    m.enable();
    let mut out = Vec::new();
    let mut target = START;
    for k in 0..slots {
        target += step(k);
        if skip.contains(&k) {
            m.now += ms(2);
            out.push(None);
            continue;
        }
        out.push(Some(m.tpdo(0x0F, target, 0)));
    }
    (out, m.drive)
}

#[test]
fn a_skipped_sync_is_bridged_by_extrapolating_the_target() {
    // 20 rad/s = 417 counts per 2 ms, then accelerating by 3 counts per period per period.
    let ramp = |k: usize| 417 + 3 * k.saturating_sub(200) as i32;
    let (on_time, drive) = run_with_skips(400, &[], ramp);
    assert_eq!(drive.syncs_missed(), 0, "an accelerating ramp is no skip");
    let (skipped, drive) = run_with_skips(400, &[150, 151, 300], ramp);
    assert_eq!(drive.syncs_missed(), 3);
    // The extrapolation of the last targets is exact on this motion: after the gaps the drive
    // is where it would have been, with the same torque (no kick from the target's jump).
    for k in (0..400).filter(|k| ![150, 151, 300].contains(k)) {
        let (a, b) = (on_time[k].unwrap(), skipped[k].unwrap());
        assert!(
            (a.position_actual_counts - b.position_actual_counts).abs() <= 1
                && (a.torque_actual_permille - b.torque_actual_permille).abs() <= 1,
            "cycle {k}: {a:?} on time vs {b:?} after skips"
        );
    }
}

/// A motor braking hard and turning round within a period is no skip, though a parabola over
/// three periods would fit it (the 1 Hz heuristic table at 10 ms, as measured): nothing is
/// bridged.
#[test]
fn a_sharp_turn_of_the_target_is_no_skip() {
    let mut m = Master::new(config());
    m.start_up(100);
    m.enable();
    let mut target = START;
    let steps = (0..200)
        .map(|_| 417)
        .chain([1000, 3000, 4829, 3009, -1860, -1860]);
    for step in steps {
        target += step;
        m.tpdo(0x0F, target, 0);
    }
    assert_eq!(m.drive.syncs_missed(), 0);
}

#[test]
fn a_slow_motor_does_not_look_for_skipped_syncs() {
    // 50 counts per period: under BRIDGE_MIN_STEP_COUNTS, a skip is taken as one period.
    let (_, drive) = run_with_skips(100, &[50], |_| 50);
    assert_eq!(drive.syncs_missed(), 0);
}

#[test]
fn no_sync_for_the_timeout_in_operation_enabled_is_an_rpdo_timeout_fault() {
    let mut m = Master::new(config());
    m.start_up(100);
    m.enable();
    let last = m.now;
    // 100 ms (config()) is not yet a timeout; a moment later it is.
    assert!(emcy_of(&decoded(&m.drive.on_tick(last + ms(100)))).is_empty());
    let out = decoded(&m.drive.on_tick(last + ms(101)));
    assert_eq!(emcy_of(&out)[0].error_code, EMCY_RPDO_TIMEOUT);
    assert_eq!(m.drive.cia402_state(), Cia402State::FaultReactionActive);
    m.drive.on_tick(last + ms(200));
    assert_eq!(m.drive.cia402_state(), Cia402State::Fault);

    // Switched off: the drive waits for ever.
    let mut m = Master::new(SimDriveConfig {
        sync_timeout: None,
        ..config()
    });
    m.start_up(100);
    m.enable();
    let last = m.now;
    assert!(emcy_of(&decoded(&m.drive.on_tick(last + ms(10_000)))).is_empty());
    assert_eq!(m.drive.cia402_state(), Cia402State::OperationEnabled);
}

/// A smooth motion whose feed-forward is exactly `J a` (a bare motor, as pmc's tables give it
/// with the motor-side inertia inside): the largest tracking term, with the inertia taken as
/// part of the feed-forward (default) and without.
fn tracking_on_a_sinusoid(inertia_in_feed_forward: bool) -> f64 {
    let mut m = Master::new(SimDriveConfig {
        servo: ServoModel {
            inertia_in_feed_forward,
            ..ServoModel::DEFAULT
        },
        ..config()
    });
    m.start_up(100);
    m.enable();
    let units = DriveUnits::new(NonZeroU32::new(CPR).unwrap(), RATED_NM).unwrap();
    // 20 rad amplitude at 2 Hz: 3160 rad/s^2 peak, J a = 0.41 N m = 312 per mille.
    let (amp, w, j) = (20.0, 2.0 * std::f64::consts::TAU, 1.285e-4);
    let mut worst: f64 = 0.0;
    for k in 1..=1000 {
        let t = 0.002 * f64::from(k);
        // Starts at rest: 1 - cos.
        let psi = amp * (1.0 - (w * t).cos());
        let ff_nm = j * amp * w * w * (w * t).cos();
        let target = START + units.rad_to_counts(psi).unwrap();
        let ff = units.nm_to_permille(ff_nm).unwrap();
        let tpdo = m.tpdo(0x0F, target, ff);
        let u = units.permille_to_nm(tpdo.torque_actual_permille) - units.permille_to_nm(ff);
        // After the start's transient: the acceleration steps from 0 to its peak at t = 0.
        if k > 100 {
            worst = worst.max(u.abs());
        }
    }
    assert_eq!(m.drive.syncs_missed(), 0, "a smooth motion is no skip");
    worst
}

#[test]
fn a_feed_forward_with_the_motor_inertia_leaves_only_a_small_tracking_term() {
    let with = tracking_on_a_sinusoid(true);
    let without = tracking_on_a_sinusoid(false);
    // Without: the loop supplies J a itself (0.41 N m peak) plus its transient.
    assert!(without > 0.3, "{without}");
    // With: what is left is the targets' rounding and the period's sampling, a few per mille.
    eprintln!(
        "largest tracking term: {with} N m with the inertia in the feed-forward, {without} without"
    );
    assert!(with < 0.02, "{with} vs {without}");
}
