//! hil-test: random and malformed frames on the real bus while `pmc executor` streams a table to
//! `pmc drive-sim` (vcan0, 10 ms cell, as in hil-tests/executor.rs).
//!
//! Once the executor streams, the test floods the bus, one burst per SYNC it sees, with frames it
//! crafts on its own raw socket, and runs `cangen` (can-utils) beside it for frame kinds the
//! crate's socket cannot send. What is "bad" here (docs/bad-input.md, "Frames on the bus"):
//!
//! - malformed: the drives' own COB-IDs (EMCY 0x80+n, TPDO1 0x180+n, heartbeat 0x700+n, n = 1..4)
//!   with a wrong length, and COB-IDs of services the cell does not use (TIME, PDOs 2..4, LSS,
//!   0x001..0x07F) with any length and bytes;
//! - unexpected: well-formed EMCY, TPDO1 and heartbeat frames of nodes the cell does not have
//!   (5..127), EMCYs with an error code included;
//! - unsupported: 29-bit identifiers (among them 0x00000181, the low bits of a drive's TPDO1)
//!   and remote frames (RTR) on a drive's TPDO1 identifier (`cangen -e`, `cangen -R`).
//!
//! Not sent: well-formed frames with the drives' own IDs (an EMCY with an error code from node 3
//! is a genuine fault, a TPDO1 of 8 bytes is indistinguishable from the drive's), and frames any
//! drive acts on (NMT 0x000, SYNC 0x080, RPDO1 0x200+n, SDO 0x600+n): those come from a second
//! master, not bad data, and no receiver can tell them from real ones.
//!
//! Asserts: the executor runs on through the flood (30 more SYNCs after it, then SIGTERM, and it
//! stops for that reason, in order); its summary counts exactly the malformed, unexpected and
//! unsupported frames sent, and no EMCY; every RPDO it sent, parsed from the candump log here,
//! is the table's value at its tick (candump records only those, filtered in the kernel, and
//! the test fails if it reports a dropped frame).
//!
//! ```sh
//! PMC_HIL_TARGETS=hil_bad_frames bash hil-tests/run-hil.sh
//! ```

mod common;
use common::*;

use std::io::BufRead;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use peppermill::{CanBus, CanFrame, CanIoError, InterfaceName, LookupTable, write_file};

const COUNTS_PER_REV: f64 = 131_072.0;
const RATED_NM: f64 = 1.3;
/// Bursts of crafted frames, one per SYNC seen.
const BURSTS: usize = 150;
/// Frames per burst.
const BURST_LEN: usize = 4;
/// Frames of each `cangen` run.
const CANGEN_FRAMES: usize = 60;

/// 20 samples 10 ms apart at rest at `START`, motor `j` swinging `0.25 (j + 1)` rad.
fn table() -> LookupTable {
    wave(0xBADF, START, 0.25, 20)
}

/// xorshift64*: the flood is random but the same on every run.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
    fn bytes(&mut self, len: usize) -> Vec<u8> {
        (0..len).map(|_| self.next() as u8).collect()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Malformed,
    Unexpected,
}

/// One crafted frame and what the executor must count it as.
fn crafted(rng: &mut Rng) -> (CanFrame, Kind) {
    let drive = 1 + rng.below(4) as u16;
    let other = 5 + rng.below(123) as u16;
    match rng.below(6) {
        // A drive's EMCY, TPDO1 or heartbeat ID with any length but its own.
        0 => {
            let (base, own) = [(0x080, 8), (0x180, 8), (0x700, 1)][rng.below(3) as usize];
            let mut len = rng.below(9) as usize;
            if len == own {
                len = (len + 1 + rng.below(8) as usize) % 9;
            }
            (frame(base + drive, &rng.bytes(len)), Kind::Malformed)
        }
        // A service the cell does not use: 0x001..0x07F, TIME 0x100, PDOs 2..4, LSS 0x7E4/5.
        1 | 2 => {
            let id = match rng.below(4) {
                0 => 0x001 + rng.below(0x7F) as u16,
                1 => 0x100,
                2 => {
                    [0x280, 0x300, 0x380, 0x400, 0x480, 0x500][rng.below(6) as usize]
                        + 1
                        + rng.below(127) as u16
                }
                _ => 0x7E4 + rng.below(2) as u16,
            };
            let len = rng.below(9) as usize;
            (frame(id, &rng.bytes(len)), Kind::Malformed)
        }
        // Well-formed producer frames of nodes the cell does not have.
        3 => (frame(0x080 + other, &rng.bytes(8)), Kind::Unexpected),
        4 => (frame(0x180 + other, &rng.bytes(8)), Kind::Unexpected),
        _ => {
            let state = [0x00, 0x04, 0x05, 0x7F][rng.below(4) as usize];
            (frame(0x700 + other, &[state]), Kind::Unexpected)
        }
    }
}

fn frame(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).unwrap()
}

/// A frame of a `candump -L` log: identifier, 29-bit or not, remote or not, data bytes.
#[derive(Debug)]
struct Logged {
    id: u32,
    extended: bool,
    remote: bool,
    data: Vec<u8>,
}

/// `candump -L` lines, parsed here without the crate ("(1700000000.123456) vcan0 201#0F00...",
/// "00000181#..." for 29-bit identifiers, "181#R" for remote frames).
fn parse_candump(path: &Path) -> Vec<Logged> {
    let file = std::fs::File::open(path).unwrap();
    std::io::BufReader::new(file)
        .lines()
        .map(|l| l.unwrap())
        .filter(|l| !l.trim().is_empty())
        .inspect(|l| assert!(!l.contains("DROPCOUNT"), "candump dropped frames: {l}"))
        .map(|l| {
            let f = l
                .split_whitespace()
                .nth(2)
                .unwrap_or_else(|| panic!("{l:?}"));
            let (id, data) = f.split_once('#').unwrap_or_else(|| panic!("{l:?}"));
            assert!(!data.starts_with('#'), "no CAN FD frame expected: {l:?}");
            let remote = data.starts_with('R');
            let data = if remote { "" } else { data };
            Logged {
                id: u32::from_str_radix(id, 16).unwrap(),
                extended: id.len() == 8,
                remote,
                data: (0..data.len() / 2)
                    .map(|i| u8::from_str_radix(&data[2 * i..2 * i + 2], 16).unwrap())
                    .collect(),
            }
        })
        .collect()
}

/// Our child processes, killed and reaped when dropped.
struct Reaper(Vec<Child>);

impl Drop for Reaper {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Waits for a classic frame with identifier `id` on `bus`, reading everything before it.
fn wait_for(bus: &CanBus, id: u16, deadline: Instant) -> CanFrame {
    loop {
        assert!(Instant::now() < deadline, "no frame 0x{id:03X} in time");
        match bus.read() {
            Ok(f) if f.id() == id => return f,
            Ok(_) | Err(CanIoError::Unsupported(_)) => {}
            Err(CanIoError::WouldBlock | CanIoError::TimedOut) => {}
            Err(e) => panic!("read: {e}"),
        }
    }
}

/// The number after `label` in the executor's summary line `line_start ...`.
fn counter(stdout: &str, line_start: &str, label: &str) -> u64 {
    let line = stdout
        .lines()
        .find(|l| l.trim_start().starts_with(line_start))
        .unwrap_or_else(|| panic!("summary has no {line_start:?} line:\n{stdout}"));
    let words: Vec<&str> = line.split_whitespace().collect();
    let at = words
        .iter()
        .position(|w| w.trim_end_matches([',', ';']) == label)
        .unwrap_or_else(|| panic!("no {label:?} in {line:?}"));
    words[at - 1].parse().unwrap_or_else(|_| panic!("{line:?}"))
}

fn counts(psi_rad: f64) -> i32 {
    (psi_rad * COUNTS_PER_REV / std::f64::consts::TAU).round() as i32
}

/// The table at executor tick `m` in counts and per mille, encoded here, not by the crate.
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

#[test]
#[ignore = "needs a CAN bus"]
fn random_and_malformed_frames_are_counted_and_never_reach_a_setpoint() {
    let _bus = require_bus();
    let dir = TempDir::new("flood");
    let cell = cell_toml(&dir.0, &[]);
    let table = table();
    let table_path = dir.0.join("wave.pmct");
    write_file(&table_path, &table).unwrap();
    let mut children = Reaper(Vec::new());

    let log = dir.0.join("candump.log");
    let before = can_receivers();
    // Only the executor's RPDO1s and SYNCs, filtered in the kernel, with an 8 MiB receive
    // buffer and drops reported (`-d`): recording the whole flood, candump (on the guest's one
    // CPU beside four busy processes) lost frames in two runs of three.
    let filter = format!("{IFACE},080:7FF,201:7FF,202:7FF,203:7FF,204:7FF");
    children.0.push(
        Command::new("candump")
            .args(["-L", "-d", "-r", "8388608", &filter])
            .stdout(std::fs::File::create(&log).unwrap())
            .spawn()
            .expect("candump (can-utils) is needed by this hil-test"),
    );
    let t0 = Instant::now();
    while can_receivers() <= before && t0.elapsed() < Duration::from_secs(3) {
        std::thread::sleep(Duration::from_millis(10));
    }
    children.0.push(
        Command::new(env!("CARGO_BIN_EXE_pmc"))
            .args(["drive-sim", "--cell"])
            .arg(&cell)
            .args(["--iface", IFACE, "--start-at-table"])
            .arg(&table_path)
            .current_dir(manifest())
            .stdout(Stdio::null())
            .spawn()
            .expect("pmc drive-sim runs"),
    );
    std::thread::sleep(Duration::from_millis(300));
    let mut exec = Command::new(env!("CARGO_BIN_EXE_pmc"))
        .args(["executor", "--no-ipc", "--cell"])
        .arg(&cell)
        .args(["--robot", "rt-config/pmc.toml", "--table"])
        .arg(&table_path)
        .args(["--iface", IFACE])
        .current_dir(manifest())
        .stdout(Stdio::piped())
        .spawn()
        .expect("pmc executor runs");

    let bus = CanBus::open(InterfaceName::new(IFACE).unwrap(), false).expect("open vcan0");
    bus.set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    // Streaming: node 1's RPDO1 with controlword 0x0F (Operation Enabled) carrying the table's
    // first sample (the hold before it sends the static torque at the start pose, docs/rt.md
    // "The hold", so a non-zero torque offset alone is no sign of the table).
    let (first_counts, first_permille) = expected_at(&table, 0)[0];
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let f = wait_for(&bus, 0x201, deadline);
        let d = f.data();
        if d[..2] == [0x0F, 0x00]
            && i32::from_le_bytes([d[2], d[3], d[4], d[5]]) == first_counts
            && i16::from_le_bytes([d[6], d[7]]) == first_permille
        {
            break;
        }
    }

    // cangen beside the bursts: 29-bit frames on 0x00000181, and remote frames on 0x181.
    let cangen = |extra: &[&str]| {
        Command::new("cangen")
            .arg(IFACE)
            .args(extra)
            .args(["-g", "20", "-n", &CANGEN_FRAMES.to_string()])
            .spawn()
            .expect("cangen (can-utils) is needed by this hil-test")
    };
    let mut gens = [
        cangen(&["-e", "-I", "181", "-L", "8"]),
        cangen(&["-R", "-I", "181", "-L", "8"]),
    ];
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let (mut malformed, mut unexpected) = (0u64, 0u64);
    let deadline = Instant::now() + Duration::from_secs(300);
    for _ in 0..BURSTS {
        wait_for(&bus, 0x080, deadline);
        for _ in 0..BURST_LEN {
            let (f, kind) = crafted(&mut rng);
            bus.write(&f).expect("flood write");
            match kind {
                Kind::Malformed => malformed += 1,
                Kind::Unexpected => unexpected += 1,
            }
        }
    }
    for g in &mut gens {
        assert!(g.wait().unwrap().success(), "cangen failed");
    }
    // The executor runs on: 30 more cycles after the flood, then an orderly stop.
    for _ in 0..30 {
        wait_for(&bus, 0x080, deadline);
    }
    let killed = Command::new("kill")
        .args(["-TERM", &exec.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let status = exec.wait().unwrap();
    let mut stdout = String::new();
    std::io::Read::read_to_string(&mut exec.stdout.take().unwrap(), &mut stdout).unwrap();
    // SIGTERM, so candump flushes its log before it exits.
    for c in &children.0 {
        let _ = Command::new("kill")
            .args(["-TERM", &c.id().to_string()])
            .status();
    }
    for c in &mut children.0 {
        let _ = c.wait();
    }
    eprintln!("--- executor ({status})\n{stdout}");
    eprintln!(
        "sent: {malformed} malformed, {unexpected} unexpected, 2 x {CANGEN_FRAMES} unsupported"
    );

    assert!(status.success(), "a requested stop exits 0: {status}");
    assert!(stdout.contains("stopped: stop requested"), "{stdout}");
    assert_eq!(
        counter(&stdout, "TPDOs", "malformed"),
        malformed,
        "{stdout}"
    );
    assert_eq!(
        counter(&stdout, "TPDOs", "unexpected"),
        unexpected,
        "{stdout}"
    );
    assert_eq!(
        counter(&stdout, "TPDOs", "unsupported"),
        2 * CANGEN_FRAMES as u64,
        "{stdout}"
    );
    assert_eq!(counter(&stdout, "TPDOs", "EMCY"), 0, "{stdout}");

    // The wire: the flood is there, and every tick is RPDO1 to nodes 1..4 then SYNC carrying
    // the table at consecutive ticks (skipping at most the deadline misses).
    if let Ok(keep) = std::env::var("PMC_BAD_FRAMES_LOG") {
        std::fs::copy(&log, keep).unwrap();
    }
    let dump = parse_candump(&log);
    assert!(
        dump.iter().all(|f| !f.extended && !f.remote),
        "the filter passes only the executor's frames"
    );
    let ours: Vec<&Logged> = dump
        .iter()
        .filter(|f| !f.extended && !f.remote && (f.id == 0x080 || (0x201..=0x204).contains(&f.id)))
        .collect();
    assert_eq!(ours.len() % 5, 0, "whole ticks only on the wire");
    let ticks: Vec<[(u16, i32, i16); 4]> = ours
        .chunks(5)
        .enumerate()
        .map(|(k, c)| {
            let ids: Vec<u32> = c.iter().map(|f| f.id).collect();
            assert_eq!(ids, [0x201, 0x202, 0x203, 0x204, 0x080], "tick {k}");
            std::array::from_fn(|j| {
                let d = &c[j].data;
                assert_eq!(d.len(), 8, "RPDO1 has 8 bytes");
                (
                    u16::from_le_bytes([d[0], d[1]]),
                    i32::from_le_bytes([d[2], d[3], d[4], d[5]]),
                    i16::from_le_bytes([d[6], d[7]]),
                )
            })
        })
        .collect();
    let misses: u64 = stdout
        .lines()
        .find_map(|l| l.trim().strip_prefix("deadline misses"))
        .and_then(|r| r.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .expect("summary names the deadline misses");
    // From the first tick that carries the table's first sample (the hold before it sends the
    // static torque at the start pose, docs/rt.md "The hold"), while Enable Operation.
    let pairs =
        |t: &[(u16, i32, i16); 4]| -> [(i32, i16); 4] { std::array::from_fn(|j| (t[j].1, t[j].2)) };
    let start = ticks
        .iter()
        .position(|t| t.iter().all(|r| r.0 == 0x0F) && pairs(t) == expected_at(&table, 0))
        .expect("the table never started");
    let streamed: Vec<_> = ticks[start..]
        .iter()
        .take_while(|t| t.iter().all(|r| r.0 == 0x0F))
        .collect();
    assert!(
        streamed.len() >= BURSTS + 30,
        "{} streamed ticks",
        streamed.len()
    );
    let (mut m, mut skipped) = (0u64, 0u64);
    for (i, t) in streamed.iter().enumerate() {
        let got: [(i32, i16); 4] = std::array::from_fn(|j| (t[j].1, t[j].2));
        while got != expected_at(&table, m) {
            m += 1;
            skipped += 1;
            assert!(
                skipped <= misses,
                "streamed tick {i}: {got:?} is no table value"
            );
        }
        m += 1;
    }
}
