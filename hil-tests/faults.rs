//! hil-tests of the executor's fault reactions on a real kernel CAN bus (vcan0 in the UML
//! guest, docs/hil.md): each fault is made for real (drive-sim's fault switches, an SDO write
//! from a second master, `ip link set vcan0 down`, a blocked `plug` qdisc that makes the
//! kernel answer ENOBUFS, SIGSTOP/SIGCONT of the executor, SIGKILL and a restart), and each
//! test asserts the reaction and the time to react in cycles, counted from the bus capture
//! (`candump -L`) or the executor's own summary, never from the wall clock.
//!
//! ```sh
//! cargo test --test hil_faults --no-run
//! PMC_HIL_TARGETS=hil_faults hil-tests/run-hil.sh
//! ```

mod common;
use common::*;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use peppermill::{CanBus, InterfaceName, LookupTable, SdoExpedited, SdoRequest, write_file};

fn pmc() -> &'static str {
    env!("CARGO_BIN_EXE_pmc")
}

fn write_table(dir: &Path, name: &str, t: &LookupTable) -> PathBuf {
    let p = dir.join(format!("{name}.pmct"));
    write_file(&p, t).unwrap();
    p
}

// --- The bus capture -------------------------------------------------------------------------

/// An executor tick on the wire: the index of its SYNC in the dump and its four controlwords.
#[derive(Debug, Clone, Copy)]
struct WireTick {
    sync_at: usize,
    cw: [u16; 4],
}

/// The executor's ticks in a dump: each RPDO1 to nodes 1..4 then SYNC (checked).
fn wire_ticks(dump: &[Dumped]) -> Vec<WireTick> {
    let ours: Vec<usize> = (0..dump.len())
        .filter(|&i| dump[i].1 == 0x080 || (0x201..=0x204).contains(&dump[i].1))
        .collect();
    assert_eq!(ours.len() % 5, 0, "whole ticks only on the wire");
    ours.chunks(5)
        .enumerate()
        .map(|(k, c)| {
            let ids: Vec<u16> = c.iter().map(|&i| dump[i].1).collect();
            assert_eq!(ids, [0x201, 0x202, 0x203, 0x204, 0x080], "candump tick {k}");
            WireTick {
                sync_at: c[4],
                cw: std::array::from_fn(|j| {
                    let d = &dump[c[j]].2;
                    u16::from_le_bytes([d[0], d[1]])
                }),
            }
        })
        .collect()
}

/// The first tick whose four RPDOs all carry the quick stop (0x02), at or after dump index
/// `from`; checks every streaming tick before it (from `from`) was 0x0F.
fn first_quick_stop(ticks: &[WireTick], from: usize) -> usize {
    let k = ticks
        .iter()
        .position(|t| t.sync_at > from && t.cw.iter().any(|&c| c != 0x0F))
        .expect("the executor left 0x0F after the fault");
    assert_eq!(ticks[k].cw, [0x02; 4], "quick stop of every drive at once");
    k
}

/// SYNCs on the wire strictly between dump index `from` and tick `k`'s RPDOs.
fn syncs_between(dump: &[Dumped], from: usize, ticks: &[WireTick], k: usize) -> usize {
    let first_rpdo_of_k = ticks[k].sync_at - 4;
    dump[from + 1..first_rpdo_of_k]
        .iter()
        .filter(|f| f.1 == 0x080)
        .count()
}

/// After the quick stop: every drive 0x02 then 0x00, and NMT pre-operational to each.
fn check_orderly_stop(dump: &[Dumped], ticks: &[WireTick], k: usize) {
    for j in 0..4 {
        let mut cws: Vec<u16> = ticks[k..].iter().map(|t| t.cw[j]).collect();
        cws.dedup();
        assert_eq!(cws, [0x02, 0x00], "drive {}", j + 1);
    }
    let last_sync = ticks.last().unwrap().sync_at;
    let nmt: Vec<&Vec<u8>> = dump[last_sync..]
        .iter()
        .filter(|f| f.1 == 0x000)
        .map(|f| &f.2)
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

// --- Processes -------------------------------------------------------------------------------

struct Run {
    ok: bool,
    stdout: String,
    stderr: String,
}

fn finish(child: Child) -> Run {
    let out: Output = child.wait_with_output().unwrap();
    let r = Run {
        ok: out.status.success(),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    };
    eprintln!("--- executor ({})\n{}{}", out.status, r.stdout, r.stderr);
    r
}

/// The number after `label` on the summary line that starts with `line`.
fn summary_number(stdout: &str, line: &str, label: &str) -> u64 {
    let l = stdout
        .lines()
        .map(str::trim)
        .find(|l| l.starts_with(line))
        .unwrap_or_else(|| panic!("summary has no line {line:?}: {stdout}"));
    let rest = if label.is_empty() {
        &l[line.len()..]
    } else {
        let i = l
            .find(label)
            .unwrap_or_else(|| panic!("{l:?} has no {label:?}"));
        &l[i + label.len()..]
    };
    rest.trim_start_matches(|c: char| !c.is_ascii_digit())
        .split(|c: char| !c.is_ascii_digit())
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no number after {label:?} in {l:?}"))
}

/// The number right after the first `pat` in `text`.
fn number_after(text: &str, pat: &str) -> u64 {
    let i = text
        .find(pat)
        .unwrap_or_else(|| panic!("no {pat:?} in {text}"));
    text[i + pat.len()..]
        .trim_start()
        .split(|c: char| !c.is_ascii_digit())
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no number after {pat:?} in {text}"))
}

fn deadline_misses(stdout: &str) -> u64 {
    summary_number(stdout, "deadline misses", "")
}

/// Checks that the executor stopped on a fault (exit 1) and named it with `reason`.
fn assert_stopped_for(run: &Run, reason: &str) {
    assert!(!run.ok, "a fault exits 1: {}", run.stdout);
    assert!(run.stderr.contains(reason), "{}", run.stderr);
}

/// The executor streaming the wave to drive-sim on a `cell_toml` cell with `overrides`, with
/// drive-sim's `fault` switches, until it stops by itself; returns the run and the wire.
fn drive_sim_fault(name: &str, overrides: &[(&str, &str)], fault: &[&str]) -> (Run, Vec<Dumped>) {
    let dir = TempDir::new(name);
    let cell = cell_toml(&dir.0, overrides);
    let table = write_table(&dir.0, "a", &wave(0xA, START, 0.25, 20));
    let dump = Candump::start(&dir.0);
    let sim = DriveSim::start(&cell, &table, fault);
    let run = finish(spawn_executor(&cell, &table, None, &["--no-ipc"]));
    drop(sim);
    (run, dump.finish())
}

fn sh(script: &str) {
    let st = Command::new("sh").args(["-c", script]).status().unwrap();
    assert!(st.success(), "{script}: {st}");
}

fn signal(child: &Child, sig: &str) {
    let st = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success(), "kill {sig}");
}

/// Brings vcan0 back up and removes any qdisc when dropped, so a failed test leaves the bus
/// usable for the next one.
struct RestoreBus;

impl Drop for RestoreBus {
    fn drop(&mut self) {
        let _ = Command::new("sh")
            .args([
                "-c",
                "tc qdisc del dev vcan0 root 2>/dev/null; ip link set vcan0 up",
            ])
            .status();
    }
}

/// Runs the executor against the scripted drives; once they answered `after_syncs` SYNCs,
/// `fault` runs (given the executor). Returns the run and the SYNCs the drives saw.
fn with_peer(
    cell: &Path,
    table: &LookupTable,
    table_path: &Path,
    cycles: Option<u64>,
    after_syncs: u64,
    fault: impl FnOnce(&Child),
) -> (Run, u64) {
    let stop = AtomicBool::new(false);
    let syncs = AtomicU64::new(0);
    let run = std::thread::scope(|s| {
        let psi = table.records()[0].psi;
        let drives = ScriptedDrives::new(std::array::from_fn(|j| {
            (psi[j] * 131_072.0 / std::f64::consts::TAU).round() as i32
        }))
        .through_errors();
        s.spawn(|| drives.run(&stop, &syncs));
        std::thread::sleep(Duration::from_millis(150));
        let exec = spawn_executor(cell, table_path, cycles, &["--no-ipc"]);
        let t0 = Instant::now();
        while syncs.load(Ordering::Relaxed) < after_syncs {
            assert!(t0.elapsed() < Duration::from_secs(30), "never streamed");
            std::thread::sleep(Duration::from_millis(10));
        }
        fault(&exec);
        let run = finish(exec);
        // Let the drives read what is still queued in their socket.
        std::thread::sleep(Duration::from_millis(200));
        stop.store(true, Ordering::Relaxed);
        run
    });
    (run, syncs.load(Ordering::Relaxed))
}

// --- 1. heartbeat stops ------------------------------------------------------------------------

#[test]
#[ignore = "needs a CAN bus"]
fn a_stopped_heartbeat_quick_stops_all_drives_after_the_consumer_timeout() {
    let _bus = require_bus();
    let (run, dump) = drive_sim_fault(
        "heartbeat",
        &[("heartbeat-consumer-timeout-ms", "500")],
        &["--fault-stop-heartbeat", "1@#60"],
    );
    assert_stopped_for(&run, "drive psi_1L (node 1): no heartbeat for 500 ms");
    let misses = deadline_misses(&run.stdout);
    let ticks = wire_ticks(&dump);
    let last_hb = dump
        .iter()
        .rposition(|f| f.1 == 0x701)
        .expect("node 1 sent heartbeats before the switch");
    let k = first_quick_stop(&ticks, last_hb);
    let n = syncs_between(&dump, last_hb, &ticks, k) as u64;
    eprintln!(
        "MEASURED heartbeat: {n} SYNCs from node 1's last heartbeat to the quick stop \
         (timeout 500 ms = 50 periods; {misses} deadline misses in the run)"
    );
    // The last heartbeat is read in the tick after it came; the drive is lost in the first tick
    // more than 500 ms (50 periods) later: 50 or 51 SYNCs, fewer by the skipped deadlines.
    assert!(n <= 51 && n + misses >= 50, "{n} SYNCs, {misses} misses");
    check_orderly_stop(&dump, &ticks, k);
}

// --- 2. EMCY; leaving Operation Enabled ---------------------------------------------------------

#[test]
#[ignore = "needs a CAN bus"]
fn an_emcy_quick_stops_all_drives_in_the_next_cycle() {
    let _bus = require_bus();
    let (run, dump) = drive_sim_fault("emcy", &[], &["--fault-emcy", "3@#60:0x2310"]);
    assert_stopped_for(&run, "drive psi_2L (node 3): EMCY error code 0x2310");
    let ticks = wire_ticks(&dump);
    let emcy = dump
        .iter()
        .position(|f| f.1 == 0x083 && f.2[..2] == [0x10, 0x23])
        .expect("candump shows node 3's EMCY");
    let k = first_quick_stop(&ticks, emcy);
    let n = syncs_between(&dump, emcy, &ticks, k);
    eprintln!("MEASURED emcy: {n} SYNCs between node 3's EMCY and the quick stop");
    assert_eq!(n, 0, "the quick stop is the next tick's frames");
    check_orderly_stop(&dump, &ticks, k);
}

#[test]
#[ignore = "needs a CAN bus"]
fn a_drive_leaving_operation_enabled_quick_stops_all_drives_in_the_next_cycle() {
    let _bus = require_bus();
    let dir = TempDir::new("left-oe");
    let cell = cell_toml(&dir.0, &[]);
    let table = write_table(&dir.0, "a", &wave(0xA, START, 0.25, 20));
    let dump = Candump::start(&dir.0);
    let sim = DriveSim::start(&cell, &table, &[]);
    let exec = spawn_executor(&cell, &table, None, &["--no-ipc"]);
    dump.wait_syncs(60);
    // A second master (an operator's tool) writes controlword 0x0000 (Disable Voltage) to
    // node 2 by SDO: the drive leaves Operation Enabled for Switch On Disabled at once, with
    // no EMCY.
    let other = CanBus::open(InterfaceName::new(IFACE).unwrap(), false).unwrap();
    let sdo = SdoRequest::Download(SdoExpedited::u16(0x6040, 0, 0x0000)).encode(node(2));
    other.write(&sdo).unwrap();
    let run = finish(exec);
    drop(sim);
    let dump = dump.finish();
    assert_stopped_for(
        &run,
        "drive psi_1R (node 2) left Operation Enabled: now SwitchOnDisabled",
    );
    let ticks = wire_ticks(&dump);
    // Our SDO write (the last SDO request to node 2), then the first TPDO of node 2 that no
    // longer says Operation Enabled (0x1237).
    let sdo_at = dump.iter().rposition(|f| f.1 == 0x602).unwrap();
    let left = sdo_at
        + dump[sdo_at..]
            .iter()
            .position(|f| f.1 == 0x182 && f.2.len() == 8 && f.2[..2] == [0x50, 0x02])
            .expect("node 2 reports Switch On Disabled (0x0250)");
    let before = dump[..left]
        .iter()
        .rposition(|f| f.1 == 0x182)
        .expect("an earlier TPDO of node 2");
    assert_eq!(
        dump[before].2[..2],
        [0x37, 0x12],
        "it was Operation Enabled"
    );
    let k = first_quick_stop(&ticks, left);
    let n = syncs_between(&dump, left, &ticks, k);
    eprintln!(
        "MEASURED left-operation-enabled: {n} SYNCs between node 2's TPDO and the quick stop"
    );
    assert_eq!(n, 0, "the quick stop is the next tick's frames");
    check_orderly_stop(&dump, &ticks, k);
}

// --- 3. a silent drive -----------------------------------------------------------------------

#[test]
#[ignore = "needs a CAN bus"]
fn a_silent_drive_quick_stops_all_drives_after_missed_tpdo_limit_cycles() {
    let _bus = require_bus();
    // The limit is 20 periods (200 ms), not the shipped 3: in the UML guest the whole drive
    // simulator is now and then held up for 5 periods (a CI run, 2026-12-17: all four drives'
    // TPDOs missing 5 in a row before node 3 fell silent), which the exact count below would
    // then measure instead of the fault.
    let (run, dump) = drive_sim_fault(
        "silent",
        &[("missed-tpdo-limit", "20")],
        &["--fault-silent", "3@#60"],
    );
    assert_stopped_for(
        &run,
        "drive psi_2L (node 3): TPDO1 missing 20 cycles in a row",
    );
    let ticks = wire_ticks(&dump);
    let last_tpdo = dump.iter().rposition(|f| f.1 == 0x183).unwrap();
    let k = first_quick_stop(&ticks, last_tpdo);
    let n = syncs_between(&dump, last_tpdo, &ticks, k);
    eprintln!("MEASURED silent: {n} unanswered SYNCs of node 3 before the quick stop (limit 20)");
    // Skipped deadlines send no SYNC and count no miss: exactly the limit.
    assert_eq!(n, 20);
    // The silent node counts as stopped; the three others were quick-stopped and disabled.
    for j in [0, 1, 3] {
        let mut cws: Vec<u16> = ticks[k..].iter().map(|t| t.cw[j]).collect();
        cws.dedup();
        assert_eq!(cws, [0x02, 0x00], "drive {}", j + 1);
    }
}

// --- 4. the CAN interface goes down --------------------------------------------------------------

#[test]
#[ignore = "needs a CAN bus"]
fn a_link_down_for_a_moment_is_counted_and_the_executor_carries_on() {
    let _bus = require_bus();
    let _restore = RestoreBus;
    let dir = TempDir::new("down-up");
    let cell = cell_toml(&dir.0, &[("tx-fail-limit", "50")]);
    let t = wave(0xA, START, 0.25, 20);
    let table = write_table(&dir.0, "a", &t);
    let (run, _) = with_peer(&cell, &t, &table, Some(300), 60, |_| {
        sh("ip link set vcan0 down; sleep 0.1; ip link set vcan0 up");
    });
    assert!(run.ok, "the link came back in time: carry on");
    assert!(
        run.stdout.contains("stopped: --cycles 300 done"),
        "{}",
        run.stdout
    );
    let failed = summary_number(&run.stdout, "tx failed", "");
    let run_max = summary_number(&run.stdout, "tx failed", "at most");
    eprintln!("MEASURED down-up: {failed} cycles with frames not sent, {run_max} in a row");
    assert!(failed >= 1 && run_max >= 1, "the downed link was seen");
    assert!(run_max < 50, "below tx-fail-limit");
    let sent = summary_number(&run.stdout, "frames sent", "");
    let cycles_run = summary_number(&run.stdout, "ticks", "(");
    assert!(sent < 5 * cycles_run && sent >= 5 * (cycles_run - failed));
}

#[test]
#[ignore = "needs a CAN bus"]
fn a_link_down_for_good_ends_the_executor_with_can_down_after_tx_fail_limit_cycles() {
    let _bus = require_bus();
    let _restore = RestoreBus;
    let dir = TempDir::new("down");
    let cell = cell_toml(&dir.0, &[("tx-fail-limit", "20")]);
    let t = wave(0xA, START, 0.25, 20);
    let table = write_table(&dir.0, "a", &t);
    let (run, peer_syncs) = with_peer(&cell, &t, &table, None, 60, |_| {
        sh("ip link set vcan0 down");
    });
    sh("ip link set vcan0 up");
    assert_stopped_for(
        &run,
        "the executor gave the CAN bus up: CanDown: the bus took not all frames for 20 cycles \
         in a row (errno 100: Network is down",
    );
    let failed = summary_number(&run.stdout, "tx failed", "");
    let run_max = summary_number(&run.stdout, "tx failed", "at most");
    let cycles_run = summary_number(&run.stdout, "ticks", "(");
    eprintln!(
        "MEASURED down: gave up after {run_max} failing cycles in a row ({failed} in all); \
         {cycles_run} cycles run, the drives saw {peer_syncs} SYNCs"
    );
    assert_eq!((failed, run_max), (20, 20));
    // Every cycle before the link went down reached the drives; the 20 after it did not (the
    // cycle that was cut in the middle counts as failed, its SYNC did not go out).
    assert_eq!(cycles_run, peer_syncs + 20);
}

// --- 5. the send queue fills (ENOBUFS) -----------------------------------------------------------

/// A `plug` qdisc on vcan0 that holds 160 bytes (10 frames) and releases nothing: the kernel
/// answers every further write with ENOBUFS (the CAN raw socket's answer to a full queue).
const PLUG: &str =
    "tc qdisc add dev vcan0 root plug limit 160 && tc qdisc change dev vcan0 root plug block";

#[test]
#[ignore = "needs a CAN bus"]
fn a_full_transmit_queue_for_a_moment_is_counted_and_the_executor_carries_on() {
    let _bus = require_bus();
    let _restore = RestoreBus;
    let dir = TempDir::new("enobufs-brief");
    let cell = cell_toml(&dir.0, &[("tx-fail-limit", "60")]);
    let t = wave(0xA, START, 0.25, 20);
    let table = write_table(&dir.0, "a", &t);
    let (run, _) = with_peer(&cell, &t, &table, Some(300), 60, |_| {
        sh(&format!("{PLUG}; sleep 0.15; tc qdisc del dev vcan0 root"));
    });
    assert!(run.ok, "the queue drained in time: carry on");
    let failed = summary_number(&run.stdout, "tx failed", "");
    let run_max = summary_number(&run.stdout, "tx failed", "at most");
    eprintln!("MEASURED enobufs-brief: {failed} cycles not all queued, {run_max} in a row");
    assert!(failed >= 1 && run_max < 60);
    assert!(
        run.stdout.contains("stopped: --cycles 300 done"),
        "{}",
        run.stdout
    );
}

#[test]
#[ignore = "needs a CAN bus"]
fn a_full_transmit_queue_for_good_ends_the_executor_like_a_downed_link() {
    let _bus = require_bus();
    let _restore = RestoreBus;
    let dir = TempDir::new("enobufs");
    let cell = cell_toml(&dir.0, &[("tx-fail-limit", "20")]);
    let t = wave(0xA, START, 0.25, 20);
    let table = write_table(&dir.0, "a", &t);
    let (run, _) = with_peer(&cell, &t, &table, None, 60, |_| sh(PLUG));
    sh("tc qdisc del dev vcan0 root");
    assert_stopped_for(
        &run,
        "CanDown: the bus took not all frames for 20 cycles in a row (errno 105: No buffer \
         space available",
    );
    let failed = summary_number(&run.stdout, "tx failed", "");
    let run_max = summary_number(&run.stdout, "tx failed", "at most");
    eprintln!("MEASURED enobufs: gave up after {run_max} cycles in a row ({failed} in all)");
    // The loop never blocked: it went through the 20 failing cycles and ended.
    assert_eq!(run_max, 20);
}

// --- 6. a deadline overrun -----------------------------------------------------------------------

#[test]
#[ignore = "needs a CAN bus"]
fn a_short_overrun_is_counted_skips_ticks_and_doubles_nothing() {
    let _bus = require_bus();
    let dir = TempDir::new("overrun-short");
    let cell = cell_toml(&dir.0, &[("skipped-cycle-limit", "40")]);
    let t = wave(0xA, START, 0.25, 20);
    let table = write_table(&dir.0, "a", &t);
    let dump = Candump::start(&dir.0);
    let (run, _) = with_peer(&cell, &t, &table, Some(200), 60, |exec| {
        signal(exec, "-STOP");
        std::thread::sleep(Duration::from_millis(80));
        signal(exec, "-CONT");
    });
    let dump = dump.finish();
    assert!(run.ok, "below skipped-cycle-limit: carry on");
    let misses = deadline_misses(&run.stdout);
    let at_once = summary_number(&run.stdout, "deadline misses", "at most");
    eprintln!("MEASURED overrun-short: {misses} deadlines missed, {at_once} at once (limit 40)");
    // Stopped for at least 80 ms = 8 periods: at least 7 whole deadlines passed.
    assert!((7..=40).contains(&at_once), "{at_once}");
    // Nothing doubled: every tick on the wire is whole, and sent = 5 x cycles run.
    let ticks = wire_ticks(&dump);
    let cycles_run = summary_number(&run.stdout, "ticks", "(");
    assert_eq!(ticks.len() as u64, cycles_run);
    assert_eq!(
        summary_number(&run.stdout, "frames sent", ""),
        5 * cycles_run
    );
}

#[test]
#[ignore = "needs a CAN bus"]
fn an_overrun_beyond_the_limit_quick_stops_all_drives_in_the_first_cycle_after_it() {
    let _bus = require_bus();
    let dir = TempDir::new("overrun-long");
    let cell = cell_toml(&dir.0, &[("skipped-cycle-limit", "20")]);
    let t = wave(0xA, START, 0.25, 20);
    let table = write_table(&dir.0, "a", &t);
    let dump = Candump::start(&dir.0);
    let (run, _) = with_peer(&cell, &t, &table, None, 60, |exec| {
        signal(exec, "-STOP");
        std::thread::sleep(Duration::from_millis(500));
        signal(exec, "-CONT");
    });
    let dump = dump.finish();
    assert!(!run.ok);
    let skipped = number_after(&run.stderr, "stopped on a fault: overrun:");
    eprintln!("MEASURED overrun-long: {skipped} deadlines skipped at once (limit 20)");
    assert!(
        skipped >= 49, // beyond the limit of 20
        "stopped for 500 ms = 50 periods: {skipped}"
    );
    // On the wire: the longest pause between two SYNCs is the overrun; the tick right after it
    // is the quick stop of every drive, every streaming tick before it 0x0F.
    let ticks = wire_ticks(&dump);
    let gap = (1..ticks.len())
        .max_by(|&a, &b| {
            let d = |i: usize| dump[ticks[i].sync_at].0 - dump[ticks[i - 1].sync_at].0;
            d(a).total_cmp(&d(b))
        })
        .unwrap();
    let k = first_quick_stop(&ticks, ticks[gap - 1].sync_at);
    eprintln!(
        "MEASURED overrun-long: quick stop {} ticks after the gap",
        k - gap
    );
    assert_eq!(k, gap, "the first tick after the overrun quick-stops");
}

/// Where the second executor's start-up begins: the first NMT after the first SYNC (the killed
/// one sent no shutdown NMT).
fn restart_index(dump: &[Dumped]) -> Option<usize> {
    let sync0 = dump.iter().position(|f| f.1 == 0x080)?;
    Some(sync0 + dump[sync0..].iter().position(|f| f.1 == 0x000)?)
}

// --- 7. the executor killed and restarted --------------------------------------------------------

/// The restarted executor's periods: long enough for the hold to settle on a loaded guest (the
/// test waits up to 20 s for it) and for table b to run after it.
const SECOND_CYCLES: u32 = 1000;

/// A child killed (SIGKILL) and reaped when dropped: a failed test leaves no executor running
/// on the bus for the next one.
struct KillOnDrop(Option<std::process::Child>);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

#[test]
#[ignore = "needs a CAN bus"]
fn a_killed_executor_restarts_cleans_its_stale_iceoryx2_node_and_re_enables_the_drives() {
    let _bus = require_bus();
    let dir = TempDir::new("restart");
    let cell = cell_toml(&dir.0, &[]);
    let a = wave(0xA, START, 0.25, 20);
    let pa = write_table(&dir.0, "a", &a);
    let dump = Candump::start(&dir.0);
    let sim = DriveSim::start(&cell, &pa, &[]);
    let first = spawn_executor(&cell, &pa, None, &[]);
    dump.wait_syncs(50);
    signal(&first, "-KILL");
    let first = finish(first);
    assert!(!first.ok, "killed");
    // The drives were left in Operation Enabled somewhere in table a's swing. The new executor
    // holds where they are; a table that starts there must be accepted through its (new)
    // iceoryx2 table service.
    let log = dir.0.join("second.stderr");
    let second = Command::new(pmc())
        .args(["executor", "--cell"])
        .arg(&cell)
        .args([
            "--robot",
            "rt-config/pmc.toml",
            "--iface",
            IFACE,
            "--cycles",
            &SECOND_CYCLES.to_string(),
        ])
        .current_dir(manifest())
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let mut second = KillOnDrop(Some(second));
    // The hold: each drive's position actual once it has settled in Operation Enabled (0x1237)
    // after the second executor's start-up, read from the wire. The executor holds with the
    // static torque of the pose it found (docs/rt.md, "The hold"), but the twin's robot may
    // still move while the drives take over from their brakes (before the hold torque it sagged
    // about 0.6 rad of motor angle at 10 ms); a table must start where it settled.
    // Settled: the last 30 TPDOs (300 ms) within 10 counts of each other. (10 within 50 let a
    // fresh-clone CI run read a pose still creeping ~480 counts/s: the table, built there,
    // started 0.016 rad from where the drives were when the executor decided.)
    let t0 = Instant::now();
    let counts: [i64; 4] = loop {
        let d = dump.frames();
        let found = restart_index(&d).map(|r| {
            (0..4)
                .filter_map(|j| {
                    let p: Vec<i64> = d[r..]
                        .iter()
                        .filter(|f| f.1 == 0x181 + j && f.2.len() == 8 && f.2[..2] == [0x37, 0x12])
                        .map(|f| i64::from(i32::from_le_bytes([f.2[2], f.2[3], f.2[4], f.2[5]])))
                        .collect();
                    let last = p.len().checked_sub(30).map(|k| &p[k..])?;
                    let (lo, hi) = (last.iter().min()?, last.iter().max()?);
                    (hi - lo <= 10).then_some(*last.last()?)
                })
                .collect::<Vec<i64>>()
        });
        if let Some(c) = found.filter(|c| c.len() == 4) {
            break [c[0], c[1], c[2], c[3]];
        }
        let ended = second.0.as_mut().and_then(|c| c.try_wait().ok().flatten());
        if ended.is_some() || t0.elapsed() > Duration::from_secs(20) {
            // What the wire and the executor said, for the next one who reads this failure.
            drop(second);
            let tail = |id: u16| -> Vec<String> {
                let after = restart_index(&d).unwrap_or(d.len());
                let p: Vec<&Dumped> = d[after..].iter().filter(|f| f.1 == id).collect();
                p[p.len().saturating_sub(5)..]
                    .iter()
                    .map(|f| format!("{:02X?}", f.2))
                    .collect()
            };
            panic!(
                "the drives were not enabled again and settled (30 TPDOs within 10 counts in \
                 Operation Enabled, 0x1237) in {:?}; second executor {ended:?}; restart at frame \
                 {:?} of {}; last TPDOs after it: 0x181 {:?} 0x182 {:?} 0x183 {:?} 0x184 {:?}\n\
                 --- second executor's log\n{}",
                t0.elapsed(),
                restart_index(&d),
                d.len(),
                tail(0x181),
                tail(0x182),
                tail(0x183),
                tail(0x184),
                std::fs::read_to_string(&log).unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let second = second.0.take().expect("the second executor");
    let here: [f64; 4] =
        std::array::from_fn(|j| counts[j] as f64 * std::f64::consts::TAU / 131_072.0);
    let pb = write_table(&dir.0, "b", &wave(0xB, here, 0.1, 16));
    let (ok, text) = publish_when_taken(&cell, &pb);
    let out = second.wait_with_output().unwrap();
    let second = Run {
        ok: out.status.success(),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: std::fs::read_to_string(&log).unwrap(),
    };
    eprintln!(
        "--- second executor ({})\n{}{}",
        out.status, second.stdout, second.stderr
    );
    drop(sim);
    let dump = dump.finish();
    assert!(
        ok,
        "the restarted executor's table service takes a table: {text}"
    );
    assert!(text.contains("accepted by the executor"), "{text}");
    assert!(second.ok, "{}", second.stderr);
    assert!(
        second.stderr.contains("iceoryx2: removed the resources of"),
        "the dead executor's node is cleaned: {}",
        second.stderr
    );
    assert!(
        second
            .stdout
            .contains(&format!("{SECOND_CYCLES} in Operation Enabled")),
        "{}",
        second.stdout
    );
    assert!(second.stdout.contains("1 switched in"), "{}", second.stdout);
    // On the wire: the drives' state when the second executor's loop began (its first TPDOs
    // after its first SYNC), and that it enabled them again.
    let restart = restart_index(&dump).expect("the second executor's NMT");
    let first_of_second = restart + dump[restart..].iter().position(|f| f.1 == 0x080).unwrap();
    let states: Vec<u16> = (0x181..=0x184)
        .map(|id| {
            let f = dump[first_of_second..]
                .iter()
                .find(|f| f.1 == id)
                .expect("a TPDO after the restart");
            u16::from_le_bytes([f.2[0], f.2[1]])
        })
        .collect();
    eprintln!("MEASURED restart: statuswords at the second executor's first SYNC {states:04X?}");
    // Per drive, its RPDO1s after the restart (not whole ticks: this test is about the
    // sequence, and a capture under load may lose a frame).
    for j in 0..4 {
        let mut cws: Vec<u16> = dump[restart..]
            .iter()
            .filter(|f| f.1 == 0x201 + j as u16 && f.2.len() == 8)
            .map(|f| u16::from_le_bytes([f.2[0], f.2[1]]))
            .collect();
        cws.dedup();
        assert!(
            cws.windows(3).any(|w| w == [0x06, 0x07, 0x0F]),
            "drive {} enabled again: {cws:02X?}",
            j + 1
        );
    }
}
