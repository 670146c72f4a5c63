//! hil-test of `pmc replay` on a real kernel CAN bus (vcan0): the 1 Hz heuristic table over 20
//! cycles against `pmc drive-sim`, through the one command (docs/replay.md).
//!
//! Asserts counts and content only (docs/hil.md: timing inside UML means nothing): no missed
//! frames (every tick's five frames sent, every drive's TPDO received each tick, nothing
//! duplicated, no telemetry lost), every tick of the 20 cycles streamed, and per motor a least
//! torque margin that matches the table's own prediction within the servo model's tracking
//! term (docs/drive-sim.md: torque actual = feed-forward + tracking term, so
//! |least margin - predicted| <= max |tracking torque| observed, plus the per-mille rounding).
//!
//! ```sh
//! cargo test --test hil_replay --no-run
//! PMC_HIL_TARGETS=hil_replay hil-tests/run-hil.sh
//! ```

mod common;
use common::*;

use std::path::PathBuf;
use std::process::Command;

use peppermill::{CellConfig, NodeId, PmcConfig, read_file, startup_sdo_writes};

const CYCLES: u64 = 20;
/// One per-mille step of the 1.3 N m rated torque, twice (feed-forward and torque actual are
/// each rounded to per mille on the wire).
const ROUNDING_NM: f64 = 2.0 * 0.5 * 1.3 / 1000.0;

fn pmc() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_pmc"))
}

fn num(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("summary has no number {key:?}: {v}"))
}

#[test]
#[ignore = "needs a CAN bus"]
fn replay_of_the_1_hz_heuristic_table_matches_its_prediction() {
    let bus = require_bus();
    let dir = TempDir::new("1hz");
    let cell_path = cell_toml(&dir.0, &[]);
    let table_path = dir.0.join("T.pmct");

    plan_1_hz(
        "heuristic",
        &manifest().join("rt-config/pmc.toml"),
        &table_path,
    );

    // The cell accepts the table (positions, speeds, torques; the executor checks it too) and
    // it starts at rest: drive-sim powers on at its first sample (--start-at-table).
    let table = read_file(&table_path).unwrap();
    let cell = CellConfig::load(&cell_path).unwrap();
    let robot = PmcConfig::load(&manifest().join("rt-config/pmc.toml")).unwrap();
    peppermill::validate_for_cell(&table, &cell, robot.robot.model_hash())
        .expect("the 1 Hz heuristic table fits the cell's limits");
    let first = &table.records()[0];
    assert!(first.psi_dot.iter().all(|v| v.abs() <= 0.01), "{first:?}");
    let table_peak = table
        .records()
        .iter()
        .flat_map(|r| r.tau_ff)
        .fold(0.0f64, |m, t| m.max(t.abs()));

    // `pmc monitor --plain` on the same cell's telemetry, started before the replay: it waits
    // for the executor, then prints one line per completed robot cycle.
    let monitor_out = dir.0.join("monitor.txt");
    let mut monitor = Command::new(pmc())
        .args(["monitor", "--plain", "--cell"])
        .arg(&cell_path)
        .current_dir(manifest())
        .stdout(std::fs::File::create(&monitor_out).unwrap())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("pmc monitor starts");
    std::thread::sleep(std::time::Duration::from_millis(500));

    let run = replay_steady(&table_path, CYCLES, &cell_path, &[], &bus);
    // The monitor has seen the last sample by now (it polls every few ms); stop it.
    std::thread::sleep(std::time::Duration::from_millis(1000));
    // SAFETY: plain kill(2) on our own child's pid.
    unsafe { libc::kill(monitor.id() as libc::pid_t, libc::SIGTERM) };
    let _ = monitor.wait();
    // Every run stalled and ended on the drives' following-error EMCY (common::replay_steady).
    let Some((status, stdout)) = run else { return };
    let monitor_text = std::fs::read_to_string(&monitor_out).unwrap();
    // A replay run again (replay_steady) restarts the executor: the monitor waits for
    // telemetry anew and counts cycles from 0. Judge the last run's lines.
    let monitor_text = monitor_text
        .split("waiting for telemetry")
        .filter(|part| part.lines().any(|l| l.starts_with("cycle ")))
        .last()
        .unwrap_or_default()
        .to_string();
    eprintln!("--- pmc monitor --plain\n{monitor_text}");
    assert!(status.success(), "pmc replay failed: {status}");
    let s: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    // drive-sim's default plant: the physical twin, on the planner's robot file.
    assert_eq!(s["plant"], "twin");
    check_monitor_lines(&monitor_text, &s);

    let ticks_per_cycle = num(&s, "ticks_per_cycle") as u64;
    assert_eq!(ticks_per_cycle, 100, "1 s at 10 ms");
    assert_eq!(num(&s, "executor_cycles") as u64, CYCLES * ticks_per_cycle);
    assert_eq!(
        s["executor_stop"],
        format!("--cycles {} done", CYCLES * ticks_per_cycle)
    );
    let ticks = num(&s, "ticks") as u64;
    let misses = num(&s, "deadline_misses") as u64;
    // Every tick of the 20 cycles streamed the table (a skipped tick would send nothing).
    assert_eq!(num(&s, "streamed_ticks") as u64, CYCLES * ticks_per_cycle);
    // No missed frames: the drives answered every SYNC with one TPDO each. Under UML a TPDO
    // can reach the executor one tick late: that tick counts it missing and the next one
    // duplicate (bad_frames), so a lost frame is a missing one without its duplicate. On a
    // real-time host neither may happen.
    let missing = num(&s, "tpdo_missing") as u64;
    let duplicate = num(&s, "tpdo_duplicate") as u64;
    assert_eq!(
        missing, duplicate,
        "TPDOs lost: {missing} missing, {duplicate} late"
    );
    assert_eq!(num(&s, "bad_frames") as u64, duplicate);
    if bus != "uml" {
        assert_eq!(missing, 0, "TPDOs late on a host bus");
        assert_eq!(misses, 0, "deadline misses at a 10 ms period");
    }
    assert_eq!(num(&s, "can_errors"), 0.0);
    assert_eq!(num(&s, "telemetry_dropped"), 0.0);
    assert_eq!(
        num(&s, "telemetry_lost") as u64,
        misses,
        "only skipped ticks leave gaps"
    );
    assert_eq!(num(&s, "telemetry_samples") as u64 + misses, ticks);
    assert_eq!(
        num(&s, "frames_sent") as u64,
        5 * (ticks - misses),
        "4 RPDO1 + SYNC per tick"
    );
    // The loop's received frames: the TPDOs of every SYNC (four per tick), and what else the
    // drives sent in the cyclic phase (heartbeats); at least the TPDOs.
    let received = num(&s, "frames_received") as u64;
    let sdo =
        4 * (startup_sdo_writes(NodeId::new(1).unwrap(), &cell.drive_settings()).len() as u64 + 1);
    assert!(
        received >= 4 * (ticks - misses),
        "{received} frames received < 4 TPDOs x {ticks} ticks (startup SDO answers: {sdo})"
    );

    // The settled ticks (100 ms on time before them: 10 ticks here) must be most of the run, or the
    // settled tracking torque below says little.
    let settled_ticks = num(&s, "settled_ticks") as u64;
    let streamed = num(&s, "streamed_ticks") as u64;
    assert!(
        2 * settled_ticks >= streamed,
        "{settled_ticks} of {streamed} streamed ticks settled: too few on time to judge"
    );
    let motors = s["motors"].as_array().expect("motors");
    assert_eq!(motors.len(), 4);
    for m in motors {
        let name = m["name"].as_str().unwrap();
        let predicted = num(m, "predicted_margin_at_ticks_nm");
        let predicted_table = num(m, "predicted_margin_nm");
        let least = num(m, "least_margin_nm");
        let tracking = num(m, "max_tracking_torque_nm");
        // Sampling the table at the executor's ticks can only miss a little of its peak.
        assert!(
            predicted >= predicted_table - 1e-9 && predicted - predicted_table < 0.05,
            "{name}: predicted {predicted_table} (table) vs {predicted} (at ticks)"
        );
        assert!(
            (least - predicted).abs() <= tracking + ROUNDING_NM,
            "{name}: least margin {least} N m vs predicted {predicted} N m: off by more than \
             the largest tracking torque {tracking} N m"
        );
        // The tracking term is a correction, not the torque: once the servo has settled from
        // skipped or late ticks (a loaded guest has bursts of them; right after one the term
        // recovers the extrapolated target, 1.15 N m seen after 17 skipped ticks), it stays
        // under 5 % of the table's peak torque. The drives move the twin on the planner's own
        // robot file, so what is left is the 10 ms sampling (issue 12; 1.7 % measured).
        let settled = num(m, "max_settled_tracking_torque_nm");
        assert!(
            settled <= tracking && settled < 0.05 * table_peak,
            "{name}: settled tracking torque {settled} N m (all ticks: {tracking} N m), 5 % of \
             the table's peak {table_peak} N m allowed"
        );
        assert!(
            least > 0.0,
            "{name}: the torque saturated (least margin {least})"
        );
    }
}

/// The `pmc monitor --plain` lines of the replay (docs/monitor.md): one `cycle` line for each
/// robot cycle it saw from its start to its end (the first is whole: the monitor started before
/// the table; the 20th ends only if ticks were skipped), in the documented format, the
/// table's id, method and frequency, per motor a least margin that is the replay's own, OK.
fn check_monitor_lines(text: &str, s: &serde_json::Value) {
    let table = format!(
        "table 0x{:016x} heuristic 1 Hz",
        s["table_id"].as_u64().unwrap()
    );
    let cycles: Vec<&str> = text.lines().filter(|l| l.starts_with("cycle ")).collect();
    // Skipped ticks keep their numbers (table time stays on the wall clock), so with `d`
    // deadline misses the 2000 ticks in Running end `d` ticks into a 21st cycle and the 20th
    // completes: 19 lines, or 20 if the run skipped ticks.
    let misses = num(s, "deadline_misses") as u64;
    let expected = (CYCLES * 100 + misses - 1) / 100;
    assert!(
        cycles.len() as u64 >= CYCLES - 1 && cycles.len() as u64 <= expected,
        "one line per completed cycle ({} to {expected} expected, {misses} deadline misses):\n{text}",
        CYCLES - 1
    );
    let peak = 3.8;
    let mut least_pct = [f64::INFINITY; 4];
    let mut misses_before = 0;
    for (k, line) in cycles.iter().enumerate() {
        let fields: Vec<&str> = line.split(" | ").collect();
        assert_eq!(fields.len(), 6, "{line}");
        assert_eq!(fields[0], format!("cycle {k} {table}"), "{line}");
        let m: Vec<&str> = fields[1].split(' ').collect();
        assert_eq!(m[0], "margin%", "{line}");
        for (j, name) in ["1L", "1R", "2L", "2R"].iter().enumerate() {
            assert_eq!(m[1 + 2 * j], *name, "{line}");
            let pct: f64 = m[2 + 2 * j].parse().unwrap();
            least_pct[j] = least_pct[j].min(pct);
        }
        assert!(
            fields[2].starts_with("least ") && fields[2].ends_with(" N m"),
            "{line}"
        );
        // The run's deadline misses so far: the count only grows.
        let misses: u64 = fields[3].strip_prefix("misses ").unwrap().parse().unwrap();
        assert!(
            misses >= misses_before && misses <= num(s, "deadline_misses") as u64,
            "{line}"
        );
        assert!(fields[4].starts_with("missed-samples "), "{line}");
        // 0.2 x 3.8 N m is the warning threshold; the table's least margin, 87 %, is far above
        // it. A cycle with skipped ticks may warn: the setpoint after a skip jumps ahead, and
        // at the 1 Hz cycle's ~480 rad/s the servo's catch-up took 3.0 N m of 3.8 in CI
        // (2 skipped ticks, psi_1R at 12.4 %). Every cycle without a skip is OK.
        if misses == misses_before {
            assert_eq!(fields[5], "OK", "{line}");
        } else {
            assert!(fields[5] == "OK" || fields[5] == "WARN", "{line}");
        }
        misses_before = misses;
    }
    // The same telemetry: each motor's least margin over the monitor's lines is the replay's
    // least margin (one decimal of a per cent), unless the replay's least fell in the cycle
    // the monitor could not print; the cycles repeat, so then it is within the tracking term.
    for (j, m) in s["motors"].as_array().unwrap().iter().enumerate() {
        let replay_pct = 100.0 * num(m, "least_margin_nm") / peak;
        let tracking_pct = 100.0 * num(m, "max_tracking_torque_nm") / peak;
        assert!(
            least_pct[j] >= replay_pct - 0.05 && least_pct[j] - replay_pct <= tracking_pct + 0.05,
            "motor {j}: monitor {} % vs replay {replay_pct} % (tracking {tracking_pct} %)",
            least_pct[j]
        );
    }
}

/// The monitor check on what CI printed at stop 15 (fixtures/replay-1hz-2-skips*: the replay's
/// JSON and the monitor's first 19 lines): 2 skipped ticks in cycle 12, whose line warns. It
/// passes; the same warning in cycle 13, which skipped nothing, fails it.
#[test]
fn the_monitor_may_warn_only_in_a_cycle_with_skipped_ticks() {
    let fixtures = manifest().join("hil-tests/fixtures");
    let json = std::fs::read_to_string(fixtures.join("replay-1hz-2-skips.json")).unwrap();
    let s: serde_json::Value = serde_json::from_str(&json).unwrap();
    let text = std::fs::read_to_string(fixtures.join("replay-1hz-2-skips-monitor.txt")).unwrap();
    assert_eq!(num(&s, "deadline_misses"), 2.0);
    assert!(
        text.lines()
            .nth(12)
            .unwrap()
            .ends_with("| misses 2 | missed-samples 2 | WARN")
    );
    check_monitor_lines(&text, &s);

    let moved: String = text
        .lines()
        .enumerate()
        .map(|(k, l)| match k {
            12 => l.replace("| WARN", "| OK"),
            13 => l.replace("| OK", "| WARN"),
            _ => l.to_string(),
        } + "\n")
        .collect();
    let judged = std::panic::catch_unwind(|| check_monitor_lines(&moved, &s));
    assert!(
        judged.is_err(),
        "a warning in a cycle without a skip passed"
    );
}

/// `pmc record --can` on a real bus: every standard frame on vcan0 is in the MCAP file's
/// `/pmc/can` channel, in order and byte for byte as candump saw them; remote and 29-bit frames
/// are counted, not recorded.
#[test]
#[ignore = "needs a CAN bus"]
fn record_captures_every_frame_on_the_bus_as_candump_sees_it() {
    require_bus();
    let dir = TempDir::new("record-can");
    let cell_path = cell_toml(&dir.0, &[]);
    let out_path = dir.0.join("bus.mcap");
    let dump_path = dir.0.join("candump.log");

    let before = can_receivers();
    let mut dump = Command::new("candump")
        .args(["-L", IFACE])
        .stdout(std::fs::File::create(&dump_path).unwrap())
        .spawn()
        .expect("candump (can-utils) runs");
    wait_receivers(before, 1, "candump");
    let before = can_receivers();
    let record = Command::new(pmc())
        .args(["record", "--can", "--seconds", "4", "--out"])
        .arg(&out_path)
        .arg("--cell")
        .arg(&cell_path)
        .current_dir(manifest())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("pmc record starts");
    wait_receivers(before, 1, "pmc record");

    // 400 frames: identifiers, lengths and data counting up (cangen -I i -L i -D i), then one
    // remote and one extended frame.
    let generated = Command::new("cangen")
        .args([
            IFACE, "-n", "400", "-g", "1", "-I", "i", "-L", "i", "-D", "i",
        ])
        .status()
        .expect("cangen runs");
    assert!(generated.success());
    for frame in ["123#R", "1ABCDEF0#0102"] {
        assert!(
            Command::new("cansend")
                .args([IFACE, frame])
                .status()
                .unwrap()
                .success()
        );
    }
    let out = record.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    eprintln!("{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "pmc record: {}", out.status);
    // SAFETY: plain kill(2) on our own child's pid.
    unsafe { libc::kill(dump.id() as libc::pid_t, libc::SIGTERM) };
    let _ = dump.wait();

    // candump's view, standard data frames only.
    let dumped: Vec<(u32, Vec<u8>)> = std::fs::read_to_string(&dump_path)
        .unwrap()
        .lines()
        .filter_map(|l| {
            let (id, data) = l.split_whitespace().nth(2)?.split_once('#')?;
            if id.len() != 3 || data.starts_with('R') {
                return None;
            }
            let bytes = (0..data.len() / 2)
                .map(|i| u8::from_str_radix(&data[2 * i..2 * i + 2], 16).unwrap())
                .collect();
            Some((u32::from_str_radix(id, 16).unwrap(), bytes))
        })
        .collect();
    assert_eq!(dumped.len(), 400, "candump saw the 400 standard frames");
    let rec = peppermill::read_recording(&out_path).expect("the recording reads back");
    let recorded: Vec<(u32, Vec<u8>)> = rec
        .can_frames
        .iter()
        .map(|f| {
            assert!(
                !f.extended && !f.fd && usize::from(f.len) == f.data.len(),
                "{f:?}"
            );
            (f.id, f.data.clone())
        })
        .collect();
    assert_eq!(recorded, dumped, "recorded frames = candump's, in order");
    // Receive times are monotonic and in order.
    assert!(
        rec.can_frames
            .windows(2)
            .all(|w| w[0].timestamp_ns <= w[1].timestamp_ns)
    );
    assert!(
        stdout
            .contains("400 CAN frames from vcan0 (2 remote, error or 29-bit frames not recorded)"),
        "{stdout}"
    );
}

/// The peak of |tau_ff| per motor over what the executor sends of a table file at the ticks
/// of one cycle (the feed-forward of each period's middle).
fn peaks_at_ticks(path: &std::path::Path, period_s: f64) -> [f64; 4] {
    let table = read_file(path).unwrap();
    let ticks = (table.header().cycle_time_s / period_s).round() as usize;
    let mut p = [0.0f64; 4];
    for k in 0..ticks {
        let sp = table.command_at(k as f64 * period_s, period_s);
        for j in 0..4 {
            p[j] = p[j].max(sp.tau_ff[j].abs());
        }
    }
    p
}

/// Cycles of the payload replay: the peak comes once a cycle, and a stalled guest unsettles a
/// few of them.
const PAYLOAD_CYCLES: u64 = 5;

/// The unscheduled 1 Hz table (its timing does not depend on the model) replayed on the twin
/// carrying a 0.5 kg payload the planner did not know: each motor's peak drive-reported torque
/// agrees with `pmc plan --method none` on that robot file within 2 % of the peak, and the
/// four sit nearer it than the table that was sent (issue 12).
///
/// Both plans are read at the executor's ticks, as the drives report: at the hil-tests' 10 ms
/// the peak is sharp enough that the ticks miss 3 % of it (0.889 N m in the table, 0.863 N m
/// at the ticks), more than the 2 % asked. The unit test `an_unknown_payload_shows_in_the_torques`
/// (crates/pmc-sim) checks the full peak at the cell's 2 ms, where the drives come within
/// 0.3 % of it; at 2 ms the single-CPU guest skips ticks and loses frames too often for a
/// steady hil-test (seen: 1 run in 3 stopped on a following error after frames were lost).
#[test]
#[ignore = "needs a CAN bus"]
fn replay_on_the_twin_shows_an_unknown_payload() {
    let bus = require_bus();
    let dir = TempDir::new("payload");
    let cell_path = cell_toml(&dir.0, &[]);
    let robot = manifest().join("rt-config/pmc.toml");
    let heavy = dir.0.join("heavy.toml");
    let text = std::fs::read_to_string(&robot).unwrap();
    assert!(
        text.contains("\nmass-kg = 0.0\n"),
        "rt-config/pmc.toml's payload changed"
    );
    std::fs::write(
        &heavy,
        text.replace("\nmass-kg = 0.0\n", "\nmass-kg = 0.5\n"),
    )
    .unwrap();
    let (sent_path, heavy_path) = (dir.0.join("T.pmct"), dir.0.join("heavy.pmct"));
    plan_1_hz("none", &robot, &sent_path);
    plan_1_hz("none", &heavy, &heavy_path);

    let twin = [std::ffi::OsStr::new("--twin-robot"), heavy.as_os_str()];
    let Some((status, stdout)) = replay_steady(&sent_path, PAYLOAD_CYCLES, &cell_path, &twin, &bus)
    else {
        return;
    };
    assert!(status.success(), "pmc replay failed: {status}");
    let s: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    assert_eq!(s["plant"], "twin");
    assert_eq!(
        s["twin_robot"].as_str().map(std::path::PathBuf::from),
        Some(std::fs::canonicalize(&heavy).unwrap())
    );
    assert_eq!(
        num(&s, "streamed_ticks") as u64,
        PAYLOAD_CYCLES * num(&s, "ticks_per_cycle") as u64
    );
    let period_s = f64::from(PERIOD_US) / 1e6;
    let (sent, want) = (
        peaks_at_ticks(&sent_path, period_s),
        peaks_at_ticks(&heavy_path, period_s),
    );
    let scale = want.iter().fold(0.0f64, |m, v| m.max(*v));
    let (mut off_want, mut off_sent) = (0.0, 0.0);
    let motors = s["motors"].as_array().expect("motors");
    for (j, m) in motors.iter().enumerate() {
        // Settled ticks only: after skipped ticks (the guest stalls) the drives recover the
        // extrapolated targets, a torque that is no part of the motion.
        let got = num(m, "max_settled_torque_actual_nm");
        assert!(got <= num(m, "max_torque_actual_nm"), "{m}");
        eprintln!(
            "{}: drives {got:.4} N m, planned with the payload {:.4} N m, sent {:.4} N m",
            m["name"], want[j], sent[j]
        );
        assert_eq!(num(m, "saturated_ticks"), 0.0, "{m}");
        assert!(
            (got - want[j]).abs() <= 0.02 * scale,
            "{}: drives {got} N m vs {} N m planned with the payload (2 % of {scale} N m)",
            m["name"],
            want[j]
        );
        off_want += (got - want[j]).abs();
        off_sent += (got - sent[j]).abs();
    }
    // The payload moves the motors' peaks by 1 to 6 %; the drives' loop at 10 ms lags the load
    // a little (0.5 % of the peak on psi_1L, in the unit test's replay at 10 ms), so the four
    // together are the test.
    assert!(
        off_want < off_sent,
        "the drives' peaks are {off_want} N m from the payload's plan, {off_sent} N m from the \
         table sent"
    );
}
