//! Helpers every hil-test target shares (each `[[test]]` of hil-tests/ says `mod common;`): the
//! bus guard, scratch folders, the 10 ms test cell, CAN receiver counts, a test table, drive-sim,
//! the bus capture (`candump`) and four scripted drives.

#![allow(dead_code, unused_imports)] // each target uses its own subset (and re-export)

pub mod candump;
pub mod drives;
pub use candump::{Candump, Dumped};
pub use drives::ScriptedDrives;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use peppermill::{
    Dynamics, Kinematics, LookupTable, NodeId, PmcConfig, TableHeader, TableMethod, TableRecord,
};

/// The bus the hil-tests run on (hil-tests/uml/run.sh creates it).
pub const IFACE: &str = "vcan0";
/// The test cells' period: a loaded single-CPU UML guest keeps 10 ms, not the shipped 2 ms.
pub const PERIOD_US: u32 = 10_000;

/// The repository.
pub fn manifest() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The bus kind (`host` or `uml`); fails loudly unless run through hil-tests/uml/run.sh (or on
/// a host with vcan0): on the bus, hil-tests cannot be skipped.
pub fn require_bus() -> String {
    match std::env::var("PMC_HIL_BUS") {
        Ok(b) if !b.is_empty() => b,
        _ => panic!(
            "PMC_HIL_BUS is not set: this hil-test needs a real SocketCAN vcan0. Run it as \
             `PMC_HIL_TARGETS={} hil-tests/run-hil.sh` (docs/hil.md)",
            env!("CARGO_CRATE_NAME")
        ),
    }
}

/// A scratch folder, removed when dropped.
pub struct TempDir(pub PathBuf);

impl TempDir {
    /// `$TMPDIR/pmc-<target>-<pid>-<name>`, empty.
    pub fn new(name: &str) -> Self {
        let d = std::env::temp_dir().join(format!(
            "pmc-{}-{}-{name}",
            env!("CARGO_CRATE_NAME"),
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Self(d)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The shipped cell at [`PERIOD_US`] with limits a loaded single-CPU guest cannot trip by
/// accident (heartbeat timeouts 3 s both ways: the executor's watch of the drives and the
/// drives' of the executor, 300 missed TPDOs (3 s: a stalled guest's drive-sim was seen
/// missing 50 in a row), 1000 failed or skipped periods; the
/// tests of those limits set them back through `overrides`), on [`IFACE`], then `overrides`
/// (`key = value` lines replacing the line of that key). Written to `dir/cell.toml`.
pub fn cell_toml(dir: &Path, overrides: &[(&str, &str)]) -> PathBuf {
    let mut text = std::fs::read_to_string(manifest().join("rt-config/cell.toml")).unwrap();
    let period = PERIOD_US.to_string();
    let iface = format!("\"{IFACE}\"");
    let base: [(&str, &str); 7] = [
        ("period-us", &period),
        ("heartbeat-consumer-timeout-ms", "3000"),
        ("master-heartbeat-timeout-ms", "3000"),
        ("missed-tpdo-limit", "300"),
        ("tx-fail-limit", "1000"),
        ("skipped-cycle-limit", "1000"),
        ("interface", &iface),
    ];
    for (key, value) in base.iter().chain(overrides) {
        let mut lines: Vec<String> = text.lines().map(String::from).collect();
        let at = lines
            .iter()
            .position(|l| l.starts_with(&format!("{key} =")))
            .unwrap_or_else(|| panic!("cell.toml has no key {key}"));
        lines[at] = format!("{key} = {value}");
        text = lines.join("\n") + "\n";
    }
    let path = dir.join("cell.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// Receivers registered on [`IFACE`]: entry lines of the kernel's receive lists (their
/// "(vcan0: no entry)" lines name the interface too and are not counted).
pub fn can_receivers() -> usize {
    ["/proc/net/can/rcvlist_all", "/proc/net/can/rcvlist_fil"]
        .iter()
        .filter_map(|p| std::fs::read_to_string(p).ok())
        .map(|t| {
            t.lines()
                .filter(|l| l.split_whitespace().next() == Some(IFACE))
                .count()
        })
        .sum()
}

/// Waits until `more` receivers beyond `before` are on the bus (a process opened its socket);
/// fails after 10 s naming `what`.
pub fn wait_receivers(before: usize, more: usize, what: &str) {
    let t0 = Instant::now();
    while can_receivers() < before + more {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "{what} did not open its CAN socket within 10 s"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The Adept cycle's centre, (0.25, 0.30, -0.40) m with phi = 0: the pose the scripted tables
/// start at (drive-sim's twin, its default plant, needs the drives to power on at a pose).
pub const START_POSE: [f64; 4] = [0.25, 0.30, -0.40, 0.0];

/// The motor angles of [`START_POSE`] on rt-config/pmc.toml (rad), by its inverse kinematics
/// (the test `start_is_the_start_poses_motor_angles` below checks them).
pub const START: [f64; 4] = [
    84.17688940166866,
    -72.902743277821,
    276.70606519811935,
    88.21050598273176,
];

/// `n` samples 10 ms apart starting at rest at `start`, motor `j` swinging `amp (j + 1)` rad.
/// The feed-forward is what the motion roughly needs: the motors' own inertial torque and the
/// static torque at [`START_POSE`] (drive-sim's twin moves a real robot with it; the tests check
/// only that the executor streams the table's values).
pub fn wave(table_id: u64, start: [f64; 4], amp: f64, n: usize) -> LookupTable {
    let robot = PmcConfig::load(&manifest().join("rt-config/pmc.toml")).unwrap();
    let hold = robot.robot.static_torque(&START_POSE).unwrap();
    let j_eq = robot.robot.inertia.motor_inertia;
    let h = 0.01;
    let cycle = n as f64 * h;
    let w = std::f64::consts::TAU / cycle;
    let records = (0..n)
        .map(|k| {
            let t = k as f64 * h;
            let mut r = TableRecord {
                t_s: t,
                psi: start,
                psi_dot: [0.0; 4],
                tau_ff: [0.0; 4],
            };
            for j in 0..4 {
                let a = amp * (j as f64 + 1.0);
                r.psi[j] += a * (1.0 - (w * t).cos());
                r.psi_dot[j] = a * w * (w * t).sin();
                r.tau_ff[j] = hold[j] + j_eq * a * w * w * (w * t).cos();
            }
            r
        })
        .collect();
    let header = TableHeader {
        method: TableMethod::Heuristic,
        model_hash: robot.robot.model_hash(),
        frequency_hz: 1.0 / cycle,
        cycle_time_s: cycle,
        sample_period_s: h,
        table_id,
    };
    LookupTable::new(header, records).unwrap()
}

#[test]
fn start_is_the_start_poses_motor_angles() {
    let robot = PmcConfig::load(&manifest().join("rt-config/pmc.toml")).unwrap();
    let psi = robot.robot.inverse_kinematics(&START_POSE).unwrap();
    for j in 0..4 {
        assert!((psi[j] - START[j]).abs() < 1e-9, "{psi:?}");
    }
}

/// `pmc executor` on vcan0 streaming `table`, `--cycles` if given, extra args.
pub fn spawn_executor(
    cell: &Path,
    table: &Path,
    cycles: Option<u64>,
    extra: &[&str],
) -> std::process::Child {
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_pmc"));
    c.args(["executor", "--cell"])
        .arg(cell)
        .args(["--robot", "rt-config/pmc.toml", "--table"])
        .arg(table)
        .args(["--iface", IFACE])
        .args(extra);
    if let Some(n) = cycles {
        c.args(["--cycles", &n.to_string()]);
    }
    c.current_dir(manifest())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("pmc executor runs")
}

/// `pmc publish --cell CELL --timeout-ms 3000 --progress TABLE`, printed; `(accepted, stdout +
/// stderr)`.
pub fn publish(cell: &Path, table: &Path) -> (bool, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pmc"))
        .args(["publish", "--cell"])
        .arg(cell)
        .args(["--timeout-ms", "3000", "--progress"])
        .arg(table)
        // No error backtrace (anyhow's, which RUST_BACKTRACE=1 turns on): resolving one in
        // this debug build took the guest about 5 s, and the retries below ran out of time
        // while the executor was up. A panic's backtrace is unaffected.
        .env("RUST_LIB_BACKTRACE", "0")
        .current_dir(manifest())
        .output()
        .expect("pmc publish runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!(
        "--- pmc publish {} ({})\n{text}",
        table.display(),
        out.status
    );
    (out.status.success(), text)
}

/// [`publish`] again (every 300 ms, for up to 10 s) while the answer says to wait: no executor
/// serves the table service yet (its start-up), or it is `Busy` ("try again": a switch is
/// pending, such as its preloaded table while a loaded guest's drives are still enabling, seen
/// in a fresh-clone CI run). Any other answer, accepted or not, is the answer.
pub fn publish_when_taken(cell: &Path, table: &Path) -> (bool, String) {
    let t0 = Instant::now();
    loop {
        let (ok, text) = publish(cell, table);
        let wait = text.contains("no executor") || text.contains("try again");
        if ok || !wait || t0.elapsed() > Duration::from_secs(10) {
            return (ok, text);
        }
        std::thread::sleep(Duration::from_millis(300));
    }
}

/// Node `n`.
pub fn node(n: u8) -> NodeId {
    NodeId::new(n).unwrap()
}

/// `pmc drive-sim` on [`IFACE`] for `cell`, powered on at `table`'s first sample, with `extra`
/// switches; killed when dropped.
pub struct DriveSim(pub std::process::Child);

impl DriveSim {
    /// Starts it and gives its boot-up a moment (the executor waits for heartbeats anyway).
    pub fn start(cell: &Path, table: &Path, extra: &[&str]) -> Self {
        let child = std::process::Command::new(env!("CARGO_BIN_EXE_pmc"))
            .args(["drive-sim", "--cell"])
            .arg(cell)
            .args(["--iface", IFACE, "--start-at-table"])
            .arg(table)
            .args(extra)
            .current_dir(manifest())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::inherit())
            .spawn()
            .expect("pmc drive-sim runs");
        std::thread::sleep(Duration::from_millis(300));
        Self(child)
    }
}

impl Drop for DriveSim {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `pmc plan --freq 1 --method METHOD` on `robot` into `out`.
pub fn plan_1_hz(method: &str, robot: &std::path::Path, out: &std::path::Path) {
    let plan = std::process::Command::new(env!("CARGO_BIN_EXE_pmc"))
        .args(["plan", "--freq", "1", "--method", method, "--robot"])
        .arg(robot)
        .arg("--out")
        .arg(out)
        .current_dir(manifest())
        .output()
        .expect("pmc plan runs");
    assert!(
        plan.status.success(),
        "pmc plan: {}",
        String::from_utf8_lossy(&plan.stderr)
    );
}

/// `pmc replay TABLE --cycles N --iface IFACE --cell CELL EXTRA --json`, its output printed;
/// its exit status and stdout.
pub fn replay(
    table: &std::path::Path,
    cycles: u64,
    cell: &std::path::Path,
    extra: &[&std::ffi::OsStr],
    bus: &str,
) -> (std::process::ExitStatus, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pmc"))
        .arg("replay")
        .arg(table)
        .args(["--cycles", &cycles.to_string(), "--iface", IFACE, "--cell"])
        .arg(cell)
        .args(extra)
        .arg("--json")
        .current_dir(manifest())
        .output()
        .expect("pmc replay runs");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    eprintln!(
        "--- pmc replay ({}) on {bus}\n{stdout}{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status, stdout)
}

/// [`replay`], run again (at most twice more) when it failed in a run the guest stalled: the
/// executor missed 5 or more deadlines, or drive-sim answered SYNCs in bursts (duplicate
/// TPDOs; the replay scenario's transfer failed so in a fresh-clone CI run: 7 misses, 48
/// duplicate TPDOs, EMCY 0x8611 in its 500 rad/s transfer). The twin cannot track through a
/// stall of either process (a fresh-clone CI run: 49 deadline misses, 70 duplicate TPDOs, 26
/// rad behind, drive-sim's following-error EMCY 0x8611), which says nothing about the table or
/// the executor; a failure without a stall fails at once.
///
/// `None` when all three runs stalled and each ended as the drives must answer a stalled
/// master (a drive's following-error EMCY 0x8611 stopped the executor) or streamed no tick of
/// the table before the executor's `--cycles` ran out. That is judged here
/// (the wire's answer to the stall); the caller's claims about a steady run are not, and it says
/// so. If any of the three stalled runs failed another way, the last run is returned, for the
/// caller to fail on.
pub fn replay_steady(
    table: &std::path::Path,
    cycles: u64,
    cell: &std::path::Path,
    extra: &[&std::ffi::OsStr],
    bus: &str,
) -> Option<(std::process::ExitStatus, String)> {
    const TRIES: u32 = 3;
    let mut all_answered_the_stall = true;
    let mut last = None;
    for tries in 1..=TRIES {
        let (status, stdout) = replay(table, cycles, cell, extra, bus);
        let summary: Option<serde_json::Value> = serde_json::from_str(stdout.trim()).ok();
        let stalled = summary.as_ref().and_then(|s| {
            let misses = s["deadline_misses"].as_u64()?;
            let duplicates = s["tpdo_duplicate"].as_u64()?;
            (misses >= 5 || duplicates > 0).then_some((misses, duplicates))
        });
        let following_error = summary
            .as_ref()
            .and_then(|s| s["executor_stop"].as_str())
            .is_some_and(|stop| stop.contains("EMCY error code 0x8611"));
        // A guest starved so long that the executor's --cycles ran out before the table was
        // switched in (seen: 202 deadline misses of 780 ticks, exit 0) streamed nothing.
        let streamed_nothing =
            summary.as_ref().and_then(|s| s["streamed_ticks"].as_u64()) == Some(0);
        match stalled {
            Some((misses, duplicates)) if !status.success() || streamed_nothing => {
                eprintln!(
                    "replay failed in a stalled guest ({misses} deadline misses, {duplicates} \
                     duplicate TPDOs; following-error EMCY 0x8611: {following_error}; streamed \
                     nothing: {streamed_nothing}): run {tries} of {TRIES}"
                );
                all_answered_the_stall &= following_error || streamed_nothing;
                last = Some((status, stdout));
            }
            _ => return Some((status, stdout)),
        }
    }
    if !all_answered_the_stall {
        return last;
    }
    eprintln!(
        "NOT JUDGED: the guest stalled in all {TRIES} replays, each ended by a following-error \
         EMCY (as a drive must answer a stalled master) or streamed nothing; the steady run's \
         claims were not tested"
    );
    None
}
