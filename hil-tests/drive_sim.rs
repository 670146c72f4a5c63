//! hil-tests of `pmc drive-sim`: the real process on a real kernel CAN bus, with this test as
//! the master (NMT, SDO, RPDOs, SYNC) and can-utils' `candump` recording the wire on its own.
//!
//! These tests need `vcan0`: run them through hil-tests/uml/run.sh (docs/hil.md), which sets
//! `PMC_HIL_BUS`. Without it they fail, loudly; they are `#[ignore]`d so that a plain
//! `cargo test` does not run them:
//!
//! ```sh
//! cargo test --test hil_drive_sim --no-run
//! hil-tests/run-hil.sh
//! ```

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use peppermill::{
    CanBus, CanFrame, CanMessage, CellConfig, Cia402State, Emcy, Heartbeat, InterfaceName, Nmt,
    NmtCommand, NmtState, NodeId, Rpdo1, SdoAbortCode, SdoExpedited, SdoRequest, SdoResponse,
    ServoGains, ServoModel, Tpdo1, decode_frame, encode_sync, startup_sdo_writes,
};

const IFACE: &str = "vcan0";

/// Fails the test unless it runs where run.sh put a real bus.
fn require_bus() -> String {
    match std::env::var("PMC_HIL_BUS") {
        Ok(bus) if !bus.is_empty() => bus,
        _ => panic!(
            "PMC_HIL_BUS is not set: this hil-test needs a kernel CAN bus (vcan0). Run it as \
             `hil-tests/run-hil.sh`"
        ),
    }
}

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn cell() -> CellConfig {
    CellConfig::load(&repo().join("rt-config/cell.toml")).expect("rt-config/cell.toml loads")
}

fn scratch(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("pmc-drivesim-hil-{}-{name}", std::process::id()))
}

/// A child process killed on drop (a failing test leaves nothing running).
struct Process {
    child: Child,
    stderr: PathBuf,
}

impl Process {
    fn spawn(cmd: &mut Command, stderr: PathBuf) -> Self {
        let log = fs::File::create(&stderr).expect("stderr file");
        let child = cmd
            .stdin(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {cmd:?}: {e}"));
        Self { child, stderr }
    }

    fn stderr(&self) -> String {
        fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// Sends `signal`; returns the wall-clock time just before (candump's time base).
    fn signal(&self, signal: libc::c_int) -> f64 {
        let pid = libc::pid_t::try_from(self.child.id()).expect("pid fits pid_t");
        let t = wall_clock_s();
        // SAFETY: kill(2) on our own child, which has not been reaped (it is waited for only
        // after this); no memory is involved.
        let r = unsafe { libc::kill(pid, signal) };
        assert_eq!(r, 0, "kill({pid}, {signal})");
        t
    }

    fn wait(&mut self, timeout: Duration) -> std::process::ExitStatus {
        let end = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().expect("try_wait") {
                return status;
            }
            assert!(
                Instant::now() < end,
                "process did not exit within {timeout:?}; stderr:\n{}",
                self.stderr()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn wall_clock_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("clock after 1970")
        .as_secs_f64()
}

fn drive_sim(args: &[&str], name: &str) -> Process {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pmc"));
    cmd.current_dir(repo())
        .args(["drive-sim", "--iface", IFACE])
        // The masters here are scripted, ordinary processes in a loaded guest: a pause of theirs
        // must not look like a lost master (the SYNC timeout has its unit test, and the
        // executor's hil-tests run with it on).
        .args(["--sync-timeout-ms", "0"])
        // These tests check each drive's servo model frame by frame from arbitrary motor
        // angles (no pose of the robot): the ideal plant, one inertia per drive. The twin,
        // drive-sim's default, is under the executor, replay and fault tests.
        .args(["--plant", "ideal"])
        .args(args);
    Process::spawn(&mut cmd, scratch(&format!("{name}.stderr")))
}

/// Receivers registered on `iface` (as hil-tests/uml/selftest.sh counts them).
fn receivers(iface: &str) -> usize {
    let mut n = 0;
    for list in [
        "rcvlist_all",
        "rcvlist_fil",
        "rcvlist_inv",
        "rcvlist_sff",
        "rcvlist_eff",
    ] {
        let text = fs::read_to_string(format!("/proc/net/can/{list}")).unwrap_or_default();
        n += text
            .lines()
            .filter(|l| l.split_whitespace().next() == Some(iface))
            .count();
    }
    n
}

/// `candump -L IFACE`, started and listening. It ends by itself after a second without
/// frames (`-T`), having read everything: stopping it with a signal could leave frames unread
/// in its socket. `-d` reports frames the kernel dropped for it.
fn candump(name: &str) -> (Process, PathBuf) {
    let log = scratch(&format!("{name}.candump"));
    let before = receivers(IFACE);
    let mut cmd = Command::new("candump");
    cmd.args(["-L", "-d", "-r", "1048576", "-T", "1000", IFACE])
        .stdout(fs::File::create(&log).expect("candump log"));
    let p = Process::spawn(&mut cmd, scratch(&format!("{name}.candump.stderr")));
    let end = Instant::now() + Duration::from_secs(5);
    while receivers(IFACE) <= before {
        assert!(
            Instant::now() < end,
            "candump did not bind {IFACE}: {}",
            p.stderr()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    (p, log)
}

/// The test's end of the bus: every frame read is kept, in order.
struct Master {
    bus: CanBus,
    seen: Vec<(Instant, CanFrame)>,
}

impl Master {
    fn open() -> Self {
        let bus = CanBus::open(InterfaceName::new(IFACE).unwrap(), false).expect("open vcan0");
        bus.set_read_timeout(Some(Duration::from_millis(5)))
            .unwrap();
        Self { bus, seen: vec![] }
    }

    fn send(&self, frame: &CanFrame) {
        self.bus
            .write(frame)
            .unwrap_or_else(|e| panic!("write {frame:?}: {e}"));
    }

    /// Reads until `done` holds for a frame or `timeout` passes; returns that frame.
    fn until(
        &mut self,
        timeout: Duration,
        mut done: impl FnMut(&CanFrame) -> bool,
    ) -> Option<CanFrame> {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if let Ok(f) = self.bus.read() {
                self.seen.push((Instant::now(), f));
                if done(&f) {
                    return Some(f);
                }
            }
        }
        None
    }

    /// Reads everything for `d`.
    fn listen(&mut self, d: Duration) -> Vec<CanFrame> {
        let from = self.seen.len();
        self.until(d, |_| false);
        self.seen[from..].iter().map(|x| x.1).collect()
    }

    fn sdo(&mut self, node: NodeId, request: SdoRequest) -> SdoResponse {
        self.send(&request.encode(node));
        let id = 0x580 + u16::from(node.get());
        let f = self
            .until(Duration::from_secs(2), |f| f.id() == id)
            .unwrap_or_else(|| panic!("no SDO response from node {node} to {request:?}"));
        match decode_frame(&f) {
            Ok(CanMessage::SdoResponse(_, r)) => r,
            other => panic!("bad SDO response {f:?}: {other:?}"),
        }
    }

    fn wait_boot_ups(&mut self, nodes: &[NodeId]) {
        let mut missing: Vec<u16> = nodes.iter().map(|n| 0x700 + u16::from(n.get())).collect();
        self.until(Duration::from_secs(20), |f| {
            if f.data() == [0x00] {
                missing.retain(|&id| id != f.id());
            }
            missing.is_empty()
        });
        assert!(missing.is_empty(), "no boot-up from {missing:03X?}");
    }

    /// NMT pre-op, the executor's SDO writes (0x60C2 and 0x1006 = this master's SYNC period
    /// among them, each read back), NMT start, for each node. A CSP drive refuses Enable
    /// Operation unless 0x60C2 is the SYNC period (docs/drive-sim.md), so a master must write it.
    fn start_up(&mut self, nodes: &[NodeId], heartbeat_ms: u16, period_us: u32) {
        let (value, index) = interpolation_pair(period_us);
        let settings = peppermill::DriveSettings {
            heartbeat_producer_ms: heartbeat_ms,
            interpolation: peppermill::InterpolationPeriod { value, index },
            cycle_period_us: period_us,
            ..cell().drive_settings()
        };
        for &n in nodes {
            self.send(
                &Nmt {
                    command: NmtCommand::EnterPreOperational,
                    node: Some(n),
                }
                .encode(),
            );
        }
        for &n in nodes {
            for w in startup_sdo_writes(n, &settings) {
                let r = self.sdo(n, SdoRequest::Download(w));
                assert_eq!(
                    r,
                    SdoResponse::Download {
                        index: w.index(),
                        subindex: w.subindex()
                    },
                    "node {n}"
                );
            }
            for w in [
                SdoExpedited::u8(0x60C2, 1, value),
                SdoExpedited::u8(0x60C2, 2, index as u8),
                SdoExpedited::u32(0x1006, 0, period_us),
            ] {
                let read = SdoRequest::Upload {
                    index: w.index(),
                    subindex: w.subindex(),
                };
                assert_eq!(self.sdo(n, read), SdoResponse::Upload(w), "node {n}");
            }
        }
        for &n in nodes {
            self.send(
                &Nmt {
                    command: NmtCommand::Start,
                    node: Some(n),
                }
                .encode(),
            );
        }
    }

    /// One cycle: the RPDOs in node order, then SYNC; the TPDO1s that came back within
    /// `timeout` (keyed by node).
    fn cycle(
        &mut self,
        rpdos: &[(NodeId, Rpdo1)],
        expect: usize,
        timeout: Duration,
    ) -> BTreeMap<u8, Tpdo1> {
        for (n, r) in rpdos {
            self.send(&r.encode(*n));
        }
        self.send(&encode_sync());
        let mut got = BTreeMap::new();
        self.until(timeout, |f| {
            if let Ok(CanMessage::Tpdo1(n, t)) = decode_frame(f) {
                assert!(got.insert(n.get(), t).is_none(), "two TPDO1 from {n}");
            }
            got.len() >= expect
        });
        got
    }
}

/// 0x60C2 (value, index) for `period_us` exactly, with the largest index that allows it: 2000 us
/// is 2 x 10^-3 s.
fn interpolation_pair(period_us: u32) -> (u8, i8) {
    (-6..=0i8)
        .rev()
        .find_map(|index| {
            let unit = 10u32.pow((index + 6) as u32);
            (period_us % unit == 0 && period_us / unit <= 255)
                .then(|| ((period_us / unit) as u8, index))
        })
        .unwrap_or_else(|| panic!("{period_us} us has no exact 0x60C2"))
}

fn state(t: &Tpdo1) -> Cia402State {
    Cia402State::from_statusword(t.statusword).unwrap_or_else(|e| panic!("TPDO1 statusword: {e}"))
}

/// What the executor sends next for a drive in `s` after `previous` (docs/can-protocol.md).
fn next_controlword(s: Cia402State, previous: u16) -> u16 {
    if s == Cia402State::Fault && previous & 0x80 != 0 {
        return 0x00; // the fault reset acts on a rising edge of bit 7
    }
    s.command_to_enable().map_or(previous, |c| c.controlword())
}

/// The drive-sim's torque actual for one sample, recomputed from the wire values with the
/// documented model (docs/drive-sim.md).
fn expected_torque_permille(
    gains: &ServoGains,
    rated_nm: f64,
    peak_nm: f64,
    rpdo: &Rpdo1,
    previous_target: i32,
    actual: i32,
    previous_actual: i32,
) -> f64 {
    let u = gains.tracking_torque_nm(
        rpdo.target_position_counts,
        previous_target,
        actual,
        previous_actual,
    );
    let max_nm = ((peak_nm / rated_nm * 1000.0).round() * rated_nm / 1000.0).min(peak_nm);
    let tau =
        (f64::from(rpdo.torque_offset_permille) * rated_nm / 1000.0 + u).clamp(-max_nm, max_nm);
    tau * 1000.0 / rated_nm
}

/// Start-up, enable, 100 cycles of motion with feed-forward, a hold; the TPDOs checked
/// against the documented model, the wire checked from candump's log, the exit checked.
#[test]
#[ignore = "needs a CAN bus: run through hil-tests/uml/run.sh"]
fn drive_sim_follows_the_master_on_a_real_bus() {
    let bus_kind = require_bus();
    eprintln!("bus: {bus_kind}");
    let cell = cell();
    let nodes: Vec<NodeId> = cell.drives.iter().map(|d| d.node_id).collect();
    let start_rad = [1.0, -2.0, 160.0, 3.0];
    let start: Vec<i32> = cell
        .drives
        .iter()
        .zip(start_rad)
        .map(|(d, psi)| d.units.rad_to_counts(psi).unwrap())
        .collect();
    const SYNCS: u32 = 200;
    const MOTION: u32 = 100;

    let (dump, dump_log) = candump("follow");
    let mut m = Master::open();
    let positions = start_rad.map(|p| p.to_string()).join(",");
    // This master's feed-forward is a constant offset, not the motion's torque: the tracking
    // loop must accelerate the motor inertia itself (docs/drive-sim.md, "The load").
    let mut sim = drive_sim(
        &[
            "--exit-after-syncs",
            &SYNCS.to_string(),
            "--position-rad",
            &positions,
            "--servo-feed-forward-without-inertia",
        ],
        "follow",
    );
    m.wait_boot_ups(&nodes);

    // SDO: the start-up writes, reads of the process values, two refusals.
    m.start_up(&nodes, 20, cell.rt.period_us);
    for (n, &p0) in nodes.iter().zip(&start) {
        let read = |index| SdoRequest::Upload { index, subindex: 0 };
        let r = m.sdo(*n, read(0x6064));
        assert_eq!(
            r,
            SdoResponse::Upload(SdoExpedited::u32(0x6064, 0, p0 as u32)),
            "node {n}"
        );
        let r = m.sdo(*n, read(0x6061));
        assert_eq!(r, SdoResponse::Upload(SdoExpedited::u8(0x6061, 0, 8)));
        let r = m.sdo(*n, read(0x6041));
        assert_eq!(r, SdoResponse::Upload(SdoExpedited::u16(0x6041, 0, 0x0250)));
    }
    let r = m.sdo(
        nodes[0],
        SdoRequest::Upload {
            index: 0x2000,
            subindex: 0,
        },
    );
    assert!(
        matches!(r, SdoResponse::Abort(a) if a.code == SdoAbortCode::NO_OBJECT),
        "{r:?}"
    );
    let w = SdoExpedited::u8(0x1600, 0, 0);
    let r = m.sdo(nodes[0], SdoRequest::Download(w));
    assert!(
        matches!(r, SdoResponse::Abort(a) if a.code == SdoAbortCode::DEVICE_STATE),
        "{r:?}"
    );

    // Cyclic: enable, then a one-revolution S-curve with a feed-forward, then hold.
    let gains = ServoGains::new(
        &ServoModel::DEFAULT,
        cell.drives[0].units.counts_per_rev(),
        f64::from(cell.rt.period_us) * 1e-6,
    );
    let rev = cell.drives[0].units.counts_per_rev() as i32;
    let mut cw = [0x06u16; 4];
    let mut prev_target = start.clone();
    let mut prev_actual = start.clone();
    let mut enabled_at = None;
    let mut max_lag = 0i64;
    let mut last = BTreeMap::new();
    let mut tpdos_seen = 0;
    for k in 1..=SYNCS {
        let mut rpdos = vec![];
        for (i, &n) in nodes.iter().enumerate() {
            let (target, offset) = match enabled_at {
                Some(e) if k > e => {
                    let s = (f64::from(k - e) / f64::from(MOTION)).min(1.0);
                    let target = start[i]
                        + (f64::from(rev) * (1.0 - (s * std::f64::consts::PI).cos()) / 2.0) as i32;
                    let offset = if s < 1.0 {
                        (150.0 * (2.0 * std::f64::consts::PI * s).sin()) as i16
                    } else {
                        40
                    };
                    (target, offset)
                }
                _ => (start[i], 0),
            };
            rpdos.push((
                n,
                Rpdo1 {
                    controlword: cw[i],
                    target_position_counts: target,
                    torque_offset_permille: offset,
                },
            ));
        }
        let got = m.cycle(&rpdos, 4, Duration::from_secs(5));
        assert_eq!(got.len(), 4, "cycle {k}: TPDO1 only from {:?}", got.keys());
        tpdos_seen += got.len();
        for (i, (n, rpdo)) in rpdos.iter().enumerate() {
            let t = got[&n.get()];
            let s = state(&t);
            if enabled_at.is_some() {
                assert_eq!(s, Cia402State::OperationEnabled, "node {n} cycle {k}");
                assert_eq!(t.statusword, 0x1237, "node {n} cycle {k}");
            }
            let expect = expected_torque_permille(
                &gains,
                cell.drives[i].units.rated_torque_nm(),
                cell.drives[i].peak_torque_nm,
                rpdo,
                prev_target[i],
                t.position_actual_counts,
                prev_actual[i],
            );
            if s == Cia402State::OperationEnabled {
                assert!(
                    (f64::from(t.torque_actual_permille) - expect).abs() <= 1.0,
                    "node {n} cycle {k}: torque actual {} per mille, model {expect:.2}",
                    t.torque_actual_permille
                );
                max_lag = max_lag.max(
                    (i64::from(rpdo.target_position_counts) - i64::from(t.position_actual_counts))
                        .abs(),
                );
            } else {
                assert_eq!(t.torque_actual_permille, 0);
                assert_eq!(t.position_actual_counts, start[i], "held while not enabled");
            }
            prev_target[i] = rpdo.target_position_counts;
            prev_actual[i] = t.position_actual_counts;
            cw[i] = next_controlword(s, cw[i]);
        }
        if enabled_at.is_none()
            && got
                .values()
                .all(|t| state(t) == Cia402State::OperationEnabled)
        {
            enabled_at = Some(k);
        }
        last = got;
    }
    let enabled_at = enabled_at.expect("all four drives reached Operation Enabled");
    assert_eq!(
        enabled_at, 3,
        "shutdown, switch on, enable operation: one SYNC each"
    );
    // The motion ended 97 cycles (0.19 s) before: on target, exactly; torque back to the offset.
    for (i, t) in &last {
        let idx = nodes.iter().position(|n| n.get() == *i).unwrap();
        assert_eq!(t.position_actual_counts, start[idx] + rev, "node {i}");
        assert_eq!(t.torque_actual_permille, 40, "node {i}");
    }
    // Lag while moving: about a / wn^2 (here 774 rad/s^2 peak: 0.08 rad, 1600 counts).
    assert!(
        max_lag > 100 && max_lag < 3000,
        "largest lag {max_lag} counts"
    );
    assert_eq!(tpdos_seen, 4 * SYNCS as usize);

    // The sim ends by itself after the last SYNC and sends nothing more.
    let status = sim.wait(Duration::from_secs(10));
    assert!(
        status.success(),
        "drive-sim: {status}; stderr:\n{}",
        sim.stderr()
    );
    let after = m.listen(Duration::from_millis(300));
    assert!(after.is_empty(), "frames after the exit: {after:?}");
    let log = sim.stderr();
    assert!(log.contains(&format!("answered {SYNCS} SYNCs")), "{log}");
    assert!(
        log.contains("CiA 402 SwitchedOn -> OperationEnabled"),
        "{log}"
    );
    // Heartbeats at the 20 ms written to 0x1017, operational once started.
    let hb = m
        .seen
        .iter()
        .filter(|(_, f)| {
            matches!(decode_frame(f), Ok(CanMessage::Heartbeat(_, Heartbeat { state })) if state == NmtState::Operational)
        })
        .count();
    assert!(hb >= 4, "{hb} operational heartbeats");

    // The wire as candump saw it, checked with string operations only.
    let text = stop_candump(dump, &dump_log);
    check_candump_log(&text, &start, SYNCS);
}

/// Waits for candump to end (a second after the bus fell silent) and returns its log.
fn stop_candump(mut dump: Process, log: &Path) -> String {
    dump.wait(Duration::from_secs(20));
    let text = fs::read_to_string(log).expect("candump log");
    assert!(!text.contains("DROPCOUNT"), "candump lost frames:\n{text}");
    text
}

/// candump -L lines `(1700000000.123456) vcan0 181#3102...` as (time, frame).
fn candump_frames(text: &str) -> Vec<(f64, &str)> {
    text.lines()
        .filter_map(|l| {
            let mut w = l.split_whitespace();
            let t = w
                .next()?
                .trim_matches(|c| c == '(' || c == ')')
                .parse()
                .ok()?;
            Some((t, w.nth(1)?))
        })
        .collect()
}

fn check_candump_log(text: &str, start: &[i32], syncs: u32) {
    let frames: Vec<&str> = candump_frames(text).into_iter().map(|x| x.1).collect();
    assert!(
        frames.len() > 9 * syncs as usize,
        "{} frames logged",
        frames.len()
    );
    // The first four frames on the bus are the boot-ups, in node order.
    assert_eq!(
        frames[..4],
        ["701#00", "702#00", "703#00", "704#00"],
        "{text}"
    );
    let id = |f: &str| f.split('#').next().unwrap_or("").to_string();
    // Without heartbeats, the cyclic part repeats: RPDO x4, SYNC, TPDO x4.
    let no_heartbeats: Vec<&str> = frames
        .iter()
        .copied()
        .filter(|f| !f.starts_with("70"))
        .collect();
    let first_sync = no_heartbeats
        .iter()
        .position(|f| *f == "080#")
        .expect("a SYNC");
    let cyclic = &no_heartbeats[first_sync - 4..];
    let pattern = [
        "201", "202", "203", "204", "080", "181", "182", "183", "184",
    ];
    assert_eq!(
        cyclic.len(),
        pattern.len() * syncs as usize,
        "cyclic frames"
    );
    for (k, chunk) in cyclic.chunks(pattern.len()).enumerate() {
        let ids: Vec<String> = chunk.iter().map(|f| id(f)).collect();
        assert_eq!(ids, pattern, "cycle {}", k + 1);
        for f in &chunk[5..] {
            assert_eq!(f.len(), 4 + 16, "TPDO1 of 8 bytes: {f}");
        }
    }
    assert_eq!(
        frames.iter().filter(|f| **f == "080#").count(),
        syncs as usize
    );
    // First TPDO1 of each drive: Ready To Switch On (0x0231), the start position, no torque.
    for (i, &p) in start.iter().enumerate() {
        let le: String = p.to_le_bytes().iter().map(|b| format!("{b:02X}")).collect();
        assert_eq!(cyclic[5 + i], format!("18{}#3102{le}0000", i + 1));
    }
}

/// The fault switches on the wire: a heartbeat stops, an EMCY and Fault then a fault reset, a
/// drive goes silent, a drive refuses Operation Enabled; SIGTERM ends it cleanly.
#[test]
#[ignore = "needs a CAN bus: run through hil-tests/uml/run.sh"]
fn drive_sim_fault_switches_on_a_real_bus() {
    require_bus();
    let cell = cell();
    let nodes: Vec<NodeId> = cell.drives.iter().map(|d| d.node_id).collect();
    let n = |i: usize| nodes[i].get();
    let (dump, dump_log) = candump("faults");
    let mut m = Master::open();
    let mut sim = drive_sim(
        &[
            "--position-rad",
            "0,0,160,0",
            "--fault-stop-heartbeat",
            &format!("{}@#20", n(0)),
            "--fault-emcy",
            &format!("{}@#30:0x2310", n(1)),
            "--fault-silent",
            &format!("{}@0.3", n(2)),
            "--fault-refuse-enable",
            &n(3).to_string(),
        ],
        "faults",
    );
    m.wait_boot_ups(&nodes);
    m.start_up(&nodes, 10, cell.rt.period_us);
    let start: Vec<i32> = cell
        .drives
        .iter()
        .zip([0.0, 0.0, 160.0, 0.0])
        .map(|(d, psi)| d.units.rad_to_counts(psi).unwrap())
        .collect();
    let mut cw = [0x06u16; 4];
    let mut history: Vec<BTreeMap<u8, Tpdo1>> = vec![];
    let mut node1_tpdo20_at = None;
    let mut silent_since = None;
    for k in 1..=1000u32 {
        let rpdos: Vec<(NodeId, Rpdo1)> = nodes
            .iter()
            .enumerate()
            .map(|(i, &node)| {
                (
                    node,
                    Rpdo1 {
                        controlword: cw[i],
                        target_position_counts: start[i],
                        torque_offset_permille: 0,
                    },
                )
            })
            .collect();
        let expect = if silent_since.is_some() { 3 } else { 4 };
        let got = m.cycle(&rpdos, expect, Duration::from_millis(300));
        if k == 20 {
            assert!(got.contains_key(&n(0)));
            let tpdo = 0x180 + u16::from(n(0));
            node1_tpdo20_at = m.seen.iter().rposition(|(_, f)| f.id() == tpdo);
        }
        for (i, node) in nodes.iter().enumerate() {
            if let Some(t) = got.get(&node.get()) {
                cw[i] = next_controlword(state(t), cw[i]);
            }
        }
        if !got.contains_key(&n(2)) {
            silent_since.get_or_insert(k);
        } else {
            assert!(
                silent_since.is_none(),
                "node {} answered again at {k}",
                n(2)
            );
        }
        history.push(got);
        std::thread::sleep(Duration::from_millis(2));
        if k >= 60 && silent_since.is_some_and(|s| k >= s + 5) {
            break;
        }
    }
    let silent_since = silent_since.expect("node 3 went silent");
    let cycles = history.len();
    assert!(cycles >= 60, "{cycles} cycles");

    // Node 1: heartbeats before SYNC 20, none after its TPDO of SYNC 20.
    let hb_of = |node: u8, frames: &[(Instant, CanFrame)]| {
        frames
            .iter()
            .filter(|(_, f)| f.id() == 0x700 + u16::from(node) && f.data() != [0x00])
            .count()
    };
    let cut = node1_tpdo20_at.unwrap();
    assert!(
        hb_of(n(0), &m.seen[..cut]) >= 1,
        "node 1 heartbeats before SYNC 20"
    );
    assert_eq!(
        hb_of(n(0), &m.seen[cut + 1..]),
        0,
        "node 1 heartbeat after SYNC 20"
    );
    assert!(hb_of(n(1), &m.seen[cut..]) >= 1, "node 2 heartbeats go on");

    // Node 2: EMCY 0x2310 just before its TPDO of SYNC 30; Fault Reaction Active, Fault, the
    // master's fault reset (EMCY 0x0000), and back up to Operation Enabled.
    let emcys: Vec<(usize, Emcy)> = m
        .seen
        .iter()
        .enumerate()
        .filter_map(|(i, (_, f))| match decode_frame(f) {
            Ok(CanMessage::Emcy(node, e)) if node.get() == n(1) => Some((i, e)),
            _ => None,
        })
        .collect();
    assert_eq!(emcys.len(), 2, "{emcys:?}");
    assert_eq!(
        (emcys[0].1.error_code, emcys[0].1.error_register),
        (0x2310, 0x03)
    );
    assert_eq!(emcys[1].1.error_code, 0x0000);
    let next = m.seen[emcys[0].0 + 1].1;
    assert_eq!(next.id(), 0x180 + u16::from(n(1)), "EMCY, then the TPDO1");
    let sw2: Vec<u16> = history.iter().map(|h| h[&n(1)].statusword).collect();
    assert_eq!(sw2[28], 0x1237);
    assert_eq!(sw2[29], 0x021F, "SYNC 30: Fault Reaction Active");
    assert_eq!(sw2[30], 0x0218, "SYNC 31: Fault");
    assert_eq!(
        *sw2.last().unwrap(),
        0x1237,
        "re-enabled after the fault reset"
    );

    // Node 3: silent for good, also to SDO and NMT, from about 0.3 s after the first SYNC.
    assert!(silent_since > 1, "node 3 answered at first");
    let r = SdoRequest::Upload {
        index: 0x6041,
        subindex: 0,
    };
    m.send(&r.encode(nodes[2]));
    let answered = m.until(Duration::from_millis(300), |f| {
        f.id() == 0x580 + u16::from(n(2)) || f.id() == 0x700 + u16::from(n(2))
    });
    assert!(answered.is_none(), "node 3 answered: {answered:?}");

    // Node 4: never beyond Switched On.
    for h in &history[3..] {
        assert_eq!(h[&n(3)].statusword, 0x0233);
    }

    // SIGTERM while nodes 2 and 4 produce heartbeats every 10 ms: a clean exit, and nothing
    // more on the bus. candump's kernel timestamps tell when each frame was sent; at most the
    // one frame already past its stop check may follow the signal.
    std::thread::sleep(Duration::from_millis(50));
    let t_kill = sim.signal(libc::SIGTERM);
    let status = sim.wait(Duration::from_secs(10));
    assert!(
        status.success(),
        "drive-sim: {status}; stderr:\n{}",
        sim.stderr()
    );
    m.listen(Duration::from_millis(300));
    let text = stop_candump(dump, &dump_log);
    let late: Vec<(f64, &str)> = candump_frames(&text)
        .into_iter()
        .filter(|(t, f)| *t > t_kill && !f.starts_with("000#") && !f.starts_with("080#"))
        .filter(|(_, f)| !f.starts_with("20") && !f.starts_with("60"))
        .collect();
    assert!(late.len() <= 1, "frames after SIGTERM: {late:?}");
    let hb_before = candump_frames(&text)
        .into_iter()
        .filter(|(t, f)| *t <= t_kill && f.starts_with("70"))
        .count();
    assert!(hb_before > 10, "only {hb_before} heartbeats before SIGTERM");
    let log = sim.stderr();
    for line in [
        "node 1: heartbeat stopped (--fault-stop-heartbeat)",
        "node 2: EMCY 0x2310 sent",
        "node 3: silent from now on (--fault-silent)",
        "node 4: refused Enable Operation",
        "SIGINT or SIGTERM received",
    ] {
        assert!(log.contains(line), "no {line:?} in:\n{log}");
    }
    assert!(log.lines().count() < 100, "the log floods:\n{log}");
}
