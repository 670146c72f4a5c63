//! hil-tests of what the executor configures in real CSP drives and of the drives' watch on
//! the master (issue 11), on a real kernel CAN bus (vcan0 in the UML guest, docs/hil.md):
//! the dictionary after start-up, read back over SDO by the test itself (not from the
//! executor's log); the executor SIGKILLed in Operation Enabled, caught by every drive's 0x1016
//! heartbeat watch (EMCY 0x8130, the 0x6007 quick stop); and a cell file's SDO write that the
//! drive aborts, which stops the start-up before any PDO.
//!
//! ```sh
//! cargo test --test hil_drive_config --no-run
//! PMC_HIL_TARGETS=hil_drive_config hil-tests/run-hil.sh
//! ```

mod common;
use common::*;

use std::path::{Path, PathBuf};
use std::process::{Child, Output};
use std::time::{Duration, Instant};

use peppermill::{CanBus, InterfaceName, SdoAbortCode, SdoRequest, SdoResponse, write_file};

/// The master's heartbeat watch of the test cell: the shipped 3 x 100 ms.
/// The drives' watch of the master's heartbeat, the shipped 300 ms (the other hil-tests give
/// a loaded guest 3 s).
const MASTER_TIMEOUT_MS: f64 = 300.0;

fn write_table(dir: &Path) -> PathBuf {
    let p = dir.join("wave.pmct");
    write_file(&p, &wave(0x11, START, 0.2, 100)).unwrap();
    p
}

/// The test cell with `sdo` (`[[drives.sdo]]` tables) added to `[drives]`.
fn cell_with_sdo(dir: &Path, sdo: &str) -> PathBuf {
    let cell = cell_toml(dir, &[("master-heartbeat-timeout-ms", "300")]);
    let text = std::fs::read_to_string(&cell).unwrap();
    let text = text.replacen("\n[rt]", &format!("\n{sdo}\n[rt]"), 1);
    std::fs::write(&cell, text).unwrap();
    cell
}

/// `pmc executor` on vcan0 streaming `table`, without iceoryx2.
fn executor(cell: &Path, table: &Path, cycles: Option<u64>) -> Child {
    spawn_executor(cell, table, cycles, &["--no-ipc"])
}

fn finish(child: Child) -> (bool, String) {
    let out: Output = child.wait_with_output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!("--- executor ({})\n{text}", out.status);
    (out.status.success(), text)
}

/// The test's own SDO client on the bus (a second master, as a commissioning tool is).
struct SdoClient(CanBus);

impl SdoClient {
    fn open() -> Self {
        let bus = CanBus::open(InterfaceName::new(IFACE).unwrap(), false).unwrap();
        bus.set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        Self(bus)
    }

    /// Uploads `index:sub` from node `n`: the value, or the drive's abort code. A drive that
    /// does not answer within 5 s fails the test (a bound for a dead drive, not a timing check).
    fn upload(&self, n: u8, index: u16, sub: u8) -> Result<u32, SdoAbortCode> {
        let request = SdoRequest::Upload {
            index,
            subindex: sub,
        };
        self.0.write(&request.encode(node(n))).unwrap();
        let t0 = Instant::now();
        loop {
            assert!(
                t0.elapsed() < Duration::from_secs(5),
                "node {n}: no SDO answer for 0x{index:04X}:{sub:02X}"
            );
            let Ok(frame) = self.0.read() else { continue };
            if frame.id() != 0x580 + u16::from(n) {
                continue;
            }
            match SdoResponse::decode(&frame) {
                Ok((_, SdoResponse::Upload(v))) if (v.index(), v.subindex()) == (index, sub) => {
                    return Ok(v.value());
                }
                Ok((_, SdoResponse::Abort(a))) if (a.index, a.subindex) == (index, sub) => {
                    return Err(a.code);
                }
                _ => {}
            }
        }
    }

    fn statusword(&self, n: u8) -> u16 {
        self.upload(n, 0x6041, 0).unwrap() as u16
    }
}

/// `true` for a statusword in Operation Enabled (CiA 402: xxxx xxxx x01x 0111).
fn operation_enabled(sw: u16) -> bool {
    sw & 0x6F == 0x27
}

/// `true` for Switch On Disabled (xxxx xxxx x1xx 0000).
fn switch_on_disabled(sw: u16) -> bool {
    sw & 0x4F == 0x40
}

/// The TPDO1 statusword of node `n` in a dumped frame, if it is one.
fn tpdo_statusword(f: &Dumped, n: u8) -> Option<u16> {
    (f.1 == 0x180 + u16::from(n) && f.2.len() == 8).then(|| u16::from_le_bytes([f.2[0], f.2[1]]))
}

#[test]
#[ignore = "needs a CAN bus: hil-tests/run-hil.sh"]
fn after_start_up_every_drive_holds_the_sync_period_the_masters_watch_and_the_cell_files_objects() {
    require_bus();
    let dir = TempDir::new("dictionary");
    let table = write_table(&dir.0);
    // Two vendor writes: a following error window for every drive, a following error time out
    // for nodes 2 and 3 only.
    let cell = cell_with_sdo(
        &dir.0,
        "[[drives.sdo]]\nindex = 0x6065\nsub-index = 0\ntype = \"u32\"\nvalue = 123456\n\n\
         [[drives.sdo]]\nindex = 0x6066\nsub-index = 0\ntype = \"u16\"\nvalue = 77\nnodes = [2, 3]\n",
    );
    let sim = DriveSim::start(&cell, &table, &[]);
    let (ok, log) = finish(executor(&cell, &table, Some(30)));
    assert!(ok, "the executor's run with the extra SDOs failed");
    assert!(log.contains("master node 127"), "{log}");
    // The executor is gone; the drives stay powered and answer SDO in Pre-Operational.
    let sdo = SdoClient::open();
    for n in 1..=4u8 {
        // 10 ms: 10 x 10^-3 s (the index as INTEGER8: -3 = 0xFD).
        assert_eq!(sdo.upload(n, 0x60C2, 1), Ok(10), "node {n} 0x60C2:01");
        assert_eq!(sdo.upload(n, 0x60C2, 2), Ok(0xFD), "node {n} 0x60C2:02");
        assert_eq!(sdo.upload(n, 0x1006, 0), Ok(10_000), "node {n} 0x1006");
        // The master's node ID 127 in bits 23..16, its heartbeat timeout 300 ms below.
        assert_eq!(
            sdo.upload(n, 0x1016, 1),
            Ok(127 << 16 | 300),
            "node {n} 0x1016:01"
        );
        assert_eq!(
            sdo.upload(n, 0x6007, 0),
            Ok(3),
            "node {n} 0x6007 quick stop"
        );
        assert_eq!(sdo.upload(n, 0x6065, 0), Ok(123_456), "node {n} 0x6065");
        let t = sdo.upload(n, 0x6066, 0).unwrap();
        if n == 2 || n == 3 {
            assert_eq!(t, 77, "node {n} 0x6066");
        } else {
            assert_ne!(t, 77, "node {n} got a write meant for nodes 2 and 3");
        }
    }
    drop(sim);
}

#[test]
#[ignore = "needs a CAN bus: hil-tests/run-hil.sh"]
fn a_killed_executor_is_caught_by_every_drives_heartbeat_watch_with_emcy_8130_and_a_quick_stop() {
    require_bus();
    let dir = TempDir::new("killed");
    let table = write_table(&dir.0);
    let cell = cell_toml(&dir.0, &[("master-heartbeat-timeout-ms", "300")]);
    // The drives' own SYNC watchdog off: what stops them here must be the heartbeat watch.
    let sim = DriveSim::start(&cell, &table, &["--sync-timeout-ms", "0"]);
    let dump = Candump::start(&dir.0);
    let mut exec = executor(&cell, &table, None);
    dump.wait_syncs(50);
    // Every drive in Operation Enabled, by its own TPDOs on the wire. Waited for, not read
    // after a fixed count of SYNCs: a fresh-clone CI run's guest stalled drive-sim there, and
    // node 1's last TPDO after 50 SYNCs still said Switched On (0x233).
    let t0 = std::time::Instant::now();
    loop {
        let frames = dump.frames();
        let states: Vec<Option<u16>> = (1..=4u8)
            .map(|n| frames.iter().rev().find_map(|f| tpdo_statusword(f, n)))
            .collect();
        if states.iter().all(|sw| sw.is_some_and(operation_enabled)) {
            break;
        }
        if t0.elapsed() > std::time::Duration::from_secs(20) {
            let _ = exec.kill();
            panic!("not every node in Operation Enabled before the kill: {states:x?}");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    exec.kill().unwrap();
    let _ = exec.wait();
    // Wait for the four EMCYs (a bound for drives that never react, not a timing check).
    let emcy = |f: &Dumped| {
        (0x081..=0x084).contains(&f.1) && f.2.len() == 8 && f.2[0] == 0x30 && f.2[1] == 0x81
    };
    let t0 = Instant::now();
    while dump.frames().iter().filter(|f| emcy(f)).count() < 4 {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "not every drive sent EMCY 0x8130 within 10 s of the kill"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let frames = dump.finish();
    let last_heartbeat = frames
        .iter()
        .rposition(|f| f.1 == 0x77F)
        .expect("the master's heartbeat on the wire");
    let last_sync = frames.iter().rposition(|f| f.1 == 0x080).unwrap();
    let period_s = f64::from(PERIOD_US) / 1e6;
    for n in 1..=4u8 {
        let at = frames
            .iter()
            .position(|f| f.1 == 0x080 + u16::from(n) && emcy(f))
            .unwrap();
        assert!(at > last_heartbeat, "node {n}: EMCY before the master died");
        let e = &frames[at].2;
        // Error register: generic (bit 0) and communication (bit 4).
        assert_eq!(e[2] & 0x11, 0x11, "node {n} error register {:#04x}", e[2]);
        let after_ms = (frames[at].0 - frames[last_heartbeat].0) * 1e3;
        let periods = (frames[at].0 - frames[last_sync].0) / period_s;
        eprintln!(
            "node {n}: EMCY 0x8130 {after_ms:.1} ms after the master's last heartbeat, \
             {periods:.1} periods after its last SYNC (watch {MASTER_TIMEOUT_MS} ms)"
        );
        // Never before the watch's time: a drive that reacts early has no watch at all. (No
        // upper bound: a stalled guest only delays it; the 10 s bound above catches none.)
        assert!(
            after_ms >= MASTER_TIMEOUT_MS - 2.0,
            "node {n}: EMCY {after_ms:.1} ms after the last heartbeat, before the 300 ms watch"
        );
        // No other EMCY before it: the heartbeat watch, not the RPDO timeout, caught the loss.
        assert!(
            !frames[last_sync..at]
                .iter()
                .any(|f| f.1 == 0x080 + u16::from(n)),
            "node {n}: another EMCY first"
        );
    }
    // The 0x6007 reaction (quick stop, then Switch On Disabled): read over SDO.
    let sdo = SdoClient::open();
    for n in 1..=4u8 {
        let t0 = Instant::now();
        let mut sw = sdo.statusword(n);
        while !switch_on_disabled(sw) {
            assert!(
                t0.elapsed() < Duration::from_secs(5),
                "node {n}: statusword {sw:#06x}, not Switch On Disabled after the quick stop"
            );
            std::thread::sleep(Duration::from_millis(50));
            sw = sdo.statusword(n);
        }
        // Not by a fault: the quick stop of 0x6007 = 3 ends without one.
        assert_eq!(sw & 0x0008, 0, "node {n} in Fault: {sw:#06x}");
    }
    drop(sim);
}

#[test]
#[ignore = "needs a CAN bus: hil-tests/run-hil.sh"]
fn a_cell_file_sdo_the_drive_aborts_stops_the_start_up_before_any_pdo_naming_drive_object_and_code()
{
    require_bus();
    let dir = TempDir::new("aborted");
    let table = write_table(&dir.0);
    // 0x2FFF is no object of the drive: it aborts with 0x06020000.
    let cell = cell_with_sdo(
        &dir.0,
        "[[drives.sdo]]\nindex = 0x2FFF\nsub-index = 0\ntype = \"u16\"\nvalue = 7\nnodes = [3]\n",
    );
    let sim = DriveSim::start(&cell, &table, &[]);
    let dump = Candump::start(&dir.0);
    let (ok, log) = finish(executor(&cell, &table, Some(30)));
    let frames = dump.finish();
    assert!(
        !ok,
        "the executor ran although node 3 aborted its SDO write"
    );
    assert!(
        log.contains(
            "drive psi_2L (node 3): the cell file's SDO write of 7 (u16) to 0x2FFF:00 was \
             aborted with code 0x06020000"
        ),
        "{log}"
    );
    // The write went out to node 3 and was aborted on the wire.
    let request = frames
        .iter()
        .position(|f| f.1 == 0x603 && f.2[0] == 0x2B && f.2[1..4] == [0xFF, 0x2F, 0x00])
        .expect("the write of 0x2FFF:00 to node 3 on the wire");
    assert!(
        frames[request..]
            .iter()
            .any(|f| f.1 == 0x583 && f.2[0] == 0x80 && f.2[4..8] == [0x00, 0x00, 0x02, 0x06]),
        "node 3's abort 0x06020000 on the wire"
    );
    // Nothing cyclic ever: no SYNC, no RPDO, no TPDO; and node 4 was never configured.
    let cyclic =
        |id: u16| id == 0x080 || (0x181..=0x184).contains(&id) || (0x201..=0x204).contains(&id);
    assert!(
        !frames.iter().any(|f| cyclic(f.1)),
        "a SYNC or PDO went out after the abort"
    );
    assert!(
        !frames.iter().any(|f| f.1 == 0x604),
        "node 4 was configured after node 3 aborted"
    );
    drop(sim);
}
