//! hil-test of `pmc executor` on a real kernel CAN bus (vcan0): the executor runs as its own
//! process against four scripted CiA 402 drives in this test (SDO server, NMT, heartbeat, a
//! TPDO1 per SYNC, controlword transitions), while `candump` records the wire.
//!
//! Asserts content, order and counts only (docs/hil.md: timing inside UML means nothing): the
//! start-up sequence frame by frame, every tick's RPDO1s to nodes 1..4 then SYNC, each RPDO's
//! target position and torque offset equal to the table at that tick in counts and per mille,
//! the controlword sequence, the orderly shutdown; and, from the candump log with its own
//! parsing (not the project's decoder), the same order and the same bytes.
//!
//! ```sh
//! cargo test --test hil_executor --no-run
//! hil-tests/run-hil.sh
//! ```

mod common;
use common::*;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use peppermill::{
    CanFrame, CanMessage, LookupTable, Nmt, NmtCommand, Rpdo1, SdoRequest, decode_frame,
    startup_sdo_writes, write_file,
};

const CYCLES: u64 = 60;
const COUNTS_PER_REV: f64 = 131_072.0;
const RATED_NM: f64 = 1.3;

/// A 0.2 s cycle of 20 samples 10 ms apart, at rest at its start, for the shipped robot model.
fn table() -> LookupTable {
    wave(0x7AB1E, START, 0.25, 20)
}

fn counts(psi_rad: f64) -> i32 {
    (psi_rad * COUNTS_PER_REV / std::f64::consts::TAU).round() as i32
}

fn executor(cell: &Path, table: &Path, cycles: u64) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_pmc"))
        .args(["executor", "--cell"])
        .arg(cell)
        .args(["--robot", "rt-config/pmc.toml", "--table"])
        .arg(table)
        .args(["--cycles", &cycles.to_string(), "--iface", IFACE])
        .current_dir(manifest())
        .output()
        .expect("pmc executor runs");
    eprintln!(
        "--- executor ({})\n{}{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn deadline_misses(stdout: &str) -> u64 {
    stdout
        .lines()
        .find_map(|l| l.trim().strip_prefix("deadline misses"))
        .and_then(|r| r.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .expect("summary names the deadline misses")
}

/// An RPDO1 as candump shows it, decoded here from the bytes (docs/can-protocol.md,
/// "Frame layouts"): controlword, target position (counts), torque offset (per mille).
type Wire = (u16, i32, i16);

fn wire_rpdo(d: &[u8]) -> Wire {
    assert_eq!(d.len(), 8, "RPDO1 has 8 bytes");
    (
        u16::from_le_bytes([d[0], d[1]]),
        i32::from_le_bytes([d[2], d[3], d[4], d[5]]),
        i16::from_le_bytes([d[6], d[7]]),
    )
}

/// The executor's ticks in a candump log: checks each is RPDO1 to nodes 1..4 then SYNC, and
/// returns the four RPDOs of each.
fn wire_ticks(dump: &[Dumped]) -> Vec<[Wire; 4]> {
    let ours: Vec<&Dumped> = dump
        .iter()
        .filter(|(_, id, _)| *id == 0x080 || (0x201..=0x204).contains(id))
        .collect();
    assert_eq!(ours.len() % 5, 0, "whole ticks only on the wire");
    ours.chunks(5)
        .enumerate()
        .map(|(k, c)| {
            let ids: Vec<u16> = c.iter().map(|(_, id, _)| *id).collect();
            assert_eq!(ids, [0x201, 0x202, 0x203, 0x204, 0x080], "candump tick {k}");
            assert!(c[4].2.is_empty(), "SYNC without data");
            std::array::from_fn(|j| wire_rpdo(&c[j].2))
        })
        .collect()
}

/// The table at executor tick `m`, encoded independently of the crate's `DriveUnits`.
fn expected_at(table: &LookupTable, m: u64) -> [(i32, i16); 4] {
    let period_s = f64::from(PERIOD_US) / 1e6;
    let sp = table.command_at(m as f64 * period_s, period_s);
    std::array::from_fn(|j| {
        (
            counts(sp.psi[j]),
            (sp.tau_ff[j] * 1000.0 / RATED_NM).round() as i16,
        )
    })
}

/// Checks that the ticks streaming the table (all 0x0F, from the first that carries the
/// table's first sample: the hold before sends the static torque, docs/rt.md "The hold") carry
/// the table at consecutive executor ticks from 0, allowing at most `misses` skipped ticks;
/// returns how many.
fn check_streamed(ticks: &[[Wire; 4]], table: &LookupTable, misses: u64) -> u64 {
    let pairs = |t: &[Wire; 4]| -> [(i32, i16); 4] { std::array::from_fn(|j| (t[j].1, t[j].2)) };
    let start = ticks
        .iter()
        .position(|t| t.iter().all(|r| r.0 == 0x0F) && pairs(t) == expected_at(table, 0))
        .expect("the table never started");
    let streamed: Vec<&[Wire; 4]> = ticks[start..]
        .iter()
        .take_while(|t| t.iter().all(|r| r.0 == 0x0F))
        .collect();
    let (mut m, mut skipped) = (0u64, 0u64);
    for (i, t) in streamed.iter().enumerate() {
        let got: [(i32, i16); 4] = std::array::from_fn(|j| (t[j].1, t[j].2));
        while got != expected_at(table, m) {
            m += 1;
            skipped += 1;
            assert!(
                skipped <= misses,
                "table tick {i}: {got:?} is no table value"
            );
        }
        m += 1;
    }
    streamed.len() as u64
}

fn controlwords(ticks: &[[Wire; 4]], j: usize) -> Vec<u16> {
    let mut cws: Vec<u16> = ticks.iter().map(|t| t[j].0).collect();
    cws.dedup();
    cws
}

#[test]
#[ignore = "needs a CAN bus"]
fn executor_streams_a_table_to_scripted_drives_and_stops_in_order() {
    let bus = require_bus();
    let dir = TempDir::new("stream");
    let cell = cell_toml(&dir.0, &[]);
    let table = table();
    let table_path = dir.0.join("wave.pmct");
    write_file(&table_path, &table).unwrap();
    let start_counts: [i32; 4] = std::array::from_fn(|j| counts(START[j]));

    let dump = Candump::start(&dir.0);

    let stop = AtomicBool::new(false);
    let syncs = AtomicU64::new(0);
    let (out, log) = std::thread::scope(|s| {
        let drives = ScriptedDrives::new(start_counts);
        let h = s.spawn(|| drives.run(&stop, &syncs));
        std::thread::sleep(Duration::from_millis(150));
        let out = Command::new(env!("CARGO_BIN_EXE_pmc"))
            .args(["executor", "--cell"])
            .arg(&cell)
            .args(["--robot", "rt-config/pmc.toml", "--table"])
            .arg(&table_path)
            .args(["--cycles", &CYCLES.to_string(), "--iface", IFACE])
            .current_dir(manifest())
            .output()
            .expect("pmc executor runs");
        std::thread::sleep(Duration::from_millis(100));
        stop.store(true, Ordering::Relaxed);
        (out, h.join().unwrap())
    });
    let dump = dump.finish();

    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("PMC_HIL_BUS={bus}\n--- executor stdout\n{stdout}--- executor stderr\n{stderr}");
    assert!(out.status.success(), "pmc executor failed: {}", out.status);
    assert!(
        stdout.contains(&format!("stopped: --cycles {CYCLES} done")),
        "{stdout}"
    );
    assert!(
        stdout.contains(&format!("{CYCLES} in Operation Enabled")),
        "{stdout}"
    );
    let misses = deadline_misses(&stdout);

    // --- The master's heartbeat (its own thread and socket, not ordered with the other
    // frames): node 127, Operational; taken out of the log for the frame-by-frame checks below.
    let master_hb = |f: &CanFrame| f.id() == 0x77F;
    assert!(log.iter().any(master_hb), "no master heartbeat on the bus");
    assert!(
        log.iter()
            .filter(|f| master_hb(f))
            .all(|f| f.data() == [0x05]),
        "the master's heartbeat says Operational"
    );
    let log: Vec<CanFrame> = log.into_iter().filter(|f| !master_hb(f)).collect();

    // --- Start-up, frame by frame: NMT pre-op, 23 SDO writes and the position read per drive,
    // NMT start.
    let cell_cfg = peppermill::CellConfig::load(&cell).unwrap();
    let first_rpdo = log
        .iter()
        .position(|f| (0x201..=0x204).contains(&f.id()))
        .unwrap();
    let last_sync = log.iter().rposition(|f| f.id() == 0x080).unwrap();
    let mut expected = Vec::new();
    let nmt = |command, n| {
        Nmt {
            command,
            node: Some(node(n)),
        }
        .encode()
    };
    for n in 1..=4 {
        expected.push(nmt(NmtCommand::EnterPreOperational, n));
    }
    for n in 1..=4 {
        for w in startup_sdo_writes(node(n), &cell_cfg.drive_settings()) {
            expected.push(SdoRequest::Download(w).encode(node(n)));
        }
        let read = SdoRequest::Upload {
            index: 0x6064,
            subindex: 0,
        };
        expected.push(read.encode(node(n)));
    }
    for n in 1..=4 {
        expected.push(nmt(NmtCommand::Start, n));
    }
    assert_eq!(&log[..first_rpdo], expected.as_slice(), "start-up sequence");

    // --- Every tick: RPDO1 to nodes 1, 2, 3, 4, then SYNC; nothing missing or doubled.
    let cyclic = &log[first_rpdo..=last_sync];
    assert_eq!(cyclic.len() % 5, 0, "whole ticks only");
    let ticks: Vec<[Rpdo1; 4]> = cyclic
        .chunks(5)
        .enumerate()
        .map(|(k, c)| {
            let ids: Vec<u16> = c.iter().map(CanFrame::id).collect();
            assert_eq!(ids, [0x201, 0x202, 0x203, 0x204, 0x080], "tick {k}");
            assert!(c[4].is_empty(), "SYNC without data");
            std::array::from_fn(|j| match decode_frame(&c[j]) {
                Ok(CanMessage::Rpdo1(_, r)) => r,
                other => panic!("tick {k}: {other:?}"),
            })
        })
        .collect();

    // --- Shutdown: NMT pre-operational to each drive after the last SYNC.
    let shutdown: Vec<CanFrame> = (1..=4)
        .map(|n| nmt(NmtCommand::EnterPreOperational, n))
        .collect();
    assert_eq!(&log[last_sync + 1..], shutdown.as_slice(), "shutdown NMT");

    // --- Controlwords per drive: the enable sequence, operation, quick stop, disable.
    for j in 0..4 {
        let mut cws: Vec<u16> = ticks.iter().map(|t| t[j].controlword).collect();
        cws.dedup();
        assert_eq!(cws, [0x00, 0x06, 0x07, 0x0F, 0x02, 0x00], "drive {}", j + 1);
    }

    // --- Content: from its first tick the table is streamed, tick m carrying the table at
    // m x period, in counts and per mille; skipped ticks (deadline misses) may leave gaps.
    let period_s = f64::from(PERIOD_US) / 1e6;
    let expect = |m: u64| -> [(i32, i16); 4] {
        let sp = table.command_at(m as f64 * period_s, period_s);
        std::array::from_fn(|j| {
            (
                counts(sp.psi[j]),
                (sp.tau_ff[j] * 1000.0 / RATED_NM).round() as i16,
            )
        })
    };
    // The ticks before hold the start pose with the static torque there (docs/rt.md, "The
    // hold"), which is not the table's first feed-forward: the table starts at the first tick
    // that carries its first sample, and runs while the controlword is Enable Operation.
    let as_pairs = |t: &[Rpdo1; 4]| -> [(i32, i16); 4] {
        std::array::from_fn(|j| (t[j].target_position_counts, t[j].torque_offset_permille))
    };
    let start = ticks
        .iter()
        .position(|t| t.iter().all(|r| r.controlword == 0x0F) && as_pairs(t) == expect(0))
        .expect("the table never started");
    let streamed: Vec<&[Rpdo1; 4]> = ticks[start..]
        .iter()
        .take_while(|t| t.iter().all(|r| r.controlword == 0x0F))
        .collect();
    let mut m = 0u64;
    let mut skipped = 0;
    for (i, t) in streamed.iter().enumerate() {
        let got: [(i32, i16); 4] =
            std::array::from_fn(|j| (t[j].target_position_counts, t[j].torque_offset_permille));
        while got != expect(m) {
            m += 1;
            skipped += 1;
            assert!(
                skipped <= misses,
                "tick {i} of the table: {got:?} is no table value"
            );
        }
        m += 1;
    }
    assert_eq!(streamed.len() as u64 + skipped, m);
    assert!(
        streamed.len() as u64 + misses >= CYCLES - 1,
        "{} table ticks",
        streamed.len()
    );
    // At the start the drives were at the table's start pose, at rest.
    assert_eq!(streamed[0].map(|r| r.target_position_counts), start_counts);

    // --- The wire, from candump, parsed here: same order, same bytes.
    let wire = wire_ticks(&dump);
    assert_eq!(wire.len(), ticks.len(), "candump saw every RPDO and SYNC");
    for (k, (w, t)) in wire.iter().zip(&ticks).enumerate() {
        let t: [Wire; 4] = std::array::from_fn(|j| {
            (
                t[j].controlword,
                t[j].target_position_counts,
                t[j].torque_offset_permille,
            )
        });
        assert_eq!(*w, t, "tick {k}: candump and the drives' socket disagree");
    }
    assert_eq!(check_streamed(&wire, &table, misses), streamed.len() as u64);
    // The drives answered every SYNC with a TPDO1 each.
    let syncs = dump.iter().filter(|(_, id, _)| *id == 0x080).count();
    let tpdos = dump
        .iter()
        .filter(|(_, id, _)| (0x181..=0x184).contains(id))
        .count();
    assert_eq!(tpdos, 4 * syncs);
}

#[test]
#[ignore = "needs a CAN bus"]
fn executor_streams_a_table_to_pmc_drive_sim() {
    let _bus = require_bus();
    let dir = TempDir::new("drivesim");
    let cell = cell_toml(&dir.0, &[]);
    let table = table();
    let table_path = dir.0.join("wave.pmct");
    write_file(&table_path, &table).unwrap();
    let dump = Candump::start(&dir.0);
    let sim = DriveSim::start(&cell, &table_path, &[]);
    let out = executor(&cell, &table_path, CYCLES);
    drop(sim);
    let dump = dump.finish();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "pmc executor failed: {}", out.status);
    assert!(
        stdout.contains(&format!("stopped: --cycles {CYCLES} done")),
        "{stdout}"
    );
    let misses = deadline_misses(&stdout);
    let ticks = wire_ticks(&dump);
    let streamed = check_streamed(&ticks, &table, misses);
    assert!(streamed + misses >= CYCLES - 1, "{streamed} table ticks");
    for j in 0..4 {
        let cws = controlwords(&ticks, j);
        assert_eq!(
            cws[cws.len() - 3..],
            [0x0F, 0x02, 0x00],
            "drive {}: {cws:02X?}",
            j + 1
        );
        assert!(
            cws.windows(3).any(|w| w == [0x06, 0x07, 0x0F]),
            "drive {}: {cws:02X?}",
            j + 1
        );
    }
    // After the last SYNC: NMT Enter Pre-Operational to each drive, and no more SYNC.
    let last_sync = dump.iter().rposition(|(_, id, _)| *id == 0x080).unwrap();
    let nmt: Vec<&Vec<u8>> = dump[last_sync..]
        .iter()
        .filter(|(_, id, _)| *id == 0x000)
        .map(|(_, _, d)| d)
        .collect();
    assert_eq!(
        nmt,
        [
            &vec![0x80, 1],
            &vec![0x80, 2],
            &vec![0x80, 3],
            &vec![0x80, 4]
        ]
    );
}

#[test]
#[ignore = "needs a CAN bus"]
fn an_emcy_from_one_drive_quick_stops_all_four() {
    let _bus = require_bus();
    let dir = TempDir::new("emcy");
    let cell = cell_toml(&dir.0, &[]);
    let table_path = dir.0.join("wave.pmct");
    write_file(&table_path, &table()).unwrap();
    let dump = Candump::start(&dir.0);
    let sim = DriveSim::start(&cell, &table_path, &["--fault-emcy", "3@#40:0x2310"]);
    let out = executor(&cell, &table_path, 100_000);
    drop(sim);
    let dump = dump.finish();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "a fault must fail the run");
    assert!(
        stderr.contains("drive psi_2L (node 3): EMCY error code 0x2310"),
        "{stderr}"
    );
    // On the wire: the EMCY of node 3, then quick stop (0x02) to all four, then disable (0x00).
    let emcy = dump
        .iter()
        .position(|(_, id, d)| *id == 0x083 && d[..2] == [0x10, 0x23])
        .expect("candump shows node 3's EMCY");
    let after = wire_ticks(&dump[emcy..]);
    let first = after
        .iter()
        .position(|t| t.iter().any(|r| r.0 != 0x0F))
        .unwrap();
    assert!(
        after[first].iter().all(|r| r.0 == 0x02),
        "{:?}",
        after[first]
    );
    for j in 0..4 {
        let cws = controlwords(&after[first..], j);
        assert_eq!(cws, [0x02, 0x00], "drive {}", j + 1);
    }
}

#[test]
#[ignore = "needs a CAN bus"]
fn a_drive_refusing_enable_is_named_with_its_state() {
    let _bus = require_bus();
    let dir = TempDir::new("refuse");
    let cell = cell_toml(&dir.0, &[]);
    let table_path = dir.0.join("wave.pmct");
    write_file(&table_path, &table()).unwrap();
    let sim = DriveSim::start(&cell, &table_path, &["--fault-refuse-enable", "2"]);
    let out = executor(&cell, &table_path, 100);
    drop(sim);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains(
            "drive psi_1R (node 2) did not reach Operation Enabled within 2000 ms: stuck in \
             SwitchedOn"
        ),
        "{stderr}"
    );
}

#[test]
#[ignore = "needs a CAN bus"]
fn a_published_table_switches_in_at_a_boundary_and_a_foreign_pose_is_rejected() {
    let _bus = require_bus();
    let dir = TempDir::new("publish");
    let cell = cell_toml(&dir.0, &[]);
    let a = table();
    let b = wave(0xB, START, 0.1, 16);
    let mut off = START;
    off[2] += 0.5;
    let c = wave(0xC, off, 0.1, 16);
    let paths: Vec<PathBuf> = [("a", &a), ("b", &b), ("c", &c)]
        .iter()
        .map(|(n, t)| {
            let p = dir.0.join(format!("{n}.pmct"));
            write_file(&p, t).unwrap();
            p
        })
        .collect();
    let dump = Candump::start(&dir.0);
    let sim = DriveSim::start(&cell, &paths[0], &[]);
    let exec = Command::new(env!("CARGO_BIN_EXE_pmc"))
        .args(["executor", "--cell"])
        .arg(&cell)
        .args(["--robot", "rt-config/pmc.toml", "--table"])
        .arg(&paths[0])
        .args(["--cycles", "300", "--iface", IFACE])
        .current_dir(manifest())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("pmc executor runs");
    // The executor needs its start-up and the enable sequence first, and its preloaded table a
    // is pending until the drives hold its start: b is published again while the executor says
    // to wait, and so is c (b pending until a's cycle boundary).
    let (ok_b, text_b) = publish_when_taken(&cell, &paths[1]);
    let (ok_c, text_c) = publish_when_taken(&cell, &paths[2]);
    let out = exec.wait_with_output().unwrap();
    drop(sim);
    let dump = dump.finish();
    let stdout = String::from_utf8_lossy(&out.stdout);
    eprintln!(
        "--- executor\n{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success());
    assert!(ok_b, "table b must be accepted: {text_b}");
    assert!(text_b.contains("accepted by the executor"), "{text_b}");
    assert!(!ok_c, "table c must be rejected: {text_c}");
    assert!(text_c.contains("StartPose"), "{text_c}");
    assert!(stdout.contains("2 switched in, 1 refused"), "{stdout}");

    // On the wire: table a from its start, then table b from its start, switched at a's cycle
    // boundary (the tick after a's last sample, a multiple of 20 ticks after a began).
    let misses = deadline_misses(&stdout);
    let ticks = wire_ticks(&dump);
    let got = |t: &[Wire; 4]| -> [(i32, i16); 4] { std::array::from_fn(|j| (t[j].1, t[j].2)) };
    let first_a = ticks
        .iter()
        .position(|t| t[0].0 == 0x0F && got(t) == expected_at(&a, 0))
        .expect("table a starts");
    // a and b start at the same pose with the same torque: b shows from its second tick.
    let first_b = ticks
        .windows(2)
        .position(|w| {
            w[0][0].0 == 0x0F
                && got(&w[0]) == expected_at(&b, 0)
                && got(&w[1]) == expected_at(&b, 1)
        })
        .expect("table b starts");
    assert!(first_b > first_a);
    if misses == 0 {
        assert_eq!((first_b - first_a) % 20, 0, "switch off a's cycle boundary");
        for (m, t) in ticks[first_a..first_b].iter().enumerate() {
            assert_eq!(got(t), expected_at(&a, m as u64), "table a tick {m}");
        }
        for (m, t) in ticks[first_b..]
            .iter()
            .take_while(|t| t[0].0 == 0x0F)
            .enumerate()
        {
            assert_eq!(got(t), expected_at(&b, m as u64), "table b tick {m}");
        }
    }
}

#[test]
#[ignore = "needs a CAN bus"]
fn sigterm_stops_the_drives_in_order() {
    let _bus = require_bus();
    let dir = TempDir::new("sigterm");
    let cell = cell_toml(&dir.0, &[]);
    let table_path = dir.0.join("wave.pmct");
    write_file(&table_path, &table()).unwrap();
    let dump = Candump::start(&dir.0);
    let sim = DriveSim::start(&cell, &table_path, &[]);
    let exec = Command::new(env!("CARGO_BIN_EXE_pmc"))
        .args(["executor", "--no-ipc", "--cell"])
        .arg(&cell)
        .args(["--robot", "rt-config/pmc.toml", "--table"])
        .arg(&table_path)
        .args(["--iface", IFACE])
        .current_dir(manifest())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("pmc executor runs");
    // Wait until it streams (the wire shows SYNCs), then SIGTERM our child by its pid.
    dump.wait_syncs(50);
    let pid = exec.id().to_string();
    let killed = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    assert!(killed.success());
    let out = exec.wait_with_output().unwrap();
    drop(sim);
    let dump = dump.finish();
    let stdout = String::from_utf8_lossy(&out.stdout);
    eprintln!(
        "--- executor\n{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success(),
        "a requested stop exits 0: {}",
        out.status
    );
    assert!(stdout.contains("stopped: stop requested"), "{stdout}");
    let ticks = wire_ticks(&dump);
    for j in 0..4 {
        let cws = controlwords(&ticks, j);
        assert_eq!(
            cws[cws.len() - 3..],
            [0x0F, 0x02, 0x00],
            "drive {}: {cws:02X?}",
            j + 1
        );
    }
    let last_sync = dump.iter().rposition(|(_, id, _)| *id == 0x080).unwrap();
    assert_eq!(
        dump[last_sync..]
            .iter()
            .filter(|(_, id, d)| *id == 0 && d[0] == 0x80)
            .count(),
        4,
        "NMT Enter Pre-Operational to each drive after the last SYNC"
    );
}
