//! `pmc move-to-start` and `pmc park` on real files, offline: `--from-rad` stands in for the
//! executor's telemetry and `--dry-run` publishes nothing.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use pmc_proto::table::TableKind;

fn pmc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pmc"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env("RUST_BACKTRACE", "0")
        .env("RUST_LIB_BACKTRACE", "0")
        .output()
        .expect("pmc runs")
}

fn ok_stdout(args: &[&str]) -> String {
    let out = pmc(args);
    assert!(
        out.status.success(),
        "pmc {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn err_text(args: &[&str]) -> String {
    let out = pmc(args);
    assert!(!out.status.success(), "pmc {args:?} should have failed");
    assert_eq!(out.status.code(), Some(1), "pmc {args:?}");
    String::from_utf8(out.stderr).unwrap()
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pmc-transfer-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `P1,P2,P3,P4` in Rust's shortest round-trip form: the command reads back the same f64s.
fn rad_list(psi: &[f64; 4]) -> String {
    psi.map(|v| v.to_string()).join(",")
}

/// A 1 Hz heuristic Adept table on a coarse grid (quick to plan).
fn cycle_table(dir: &Path) -> (PathBuf, [f64; 4]) {
    let table = dir.join("adept-1hz.pmct");
    ok_stdout(&[
        "plan",
        "--freq",
        "1",
        "--method",
        "heuristic",
        "--samples",
        "200",
        "--out",
        table.to_str().unwrap(),
    ]);
    let start = pmc_table::read_file(&table).unwrap().records()[0].psi;
    (table, start)
}

#[test]
fn move_to_start_plans_a_motion_table_from_the_given_pose_to_the_tables_start() {
    let dir = scratch("move");
    let (table, start) = cycle_table(&dir);
    let from = start.map(|v| v + 0.3);
    let out = dir.join("transfer.pmct");
    let stdout = ok_stdout(&[
        "move-to-start",
        table.to_str().unwrap(),
        "--from-rad",
        &rad_list(&from),
        "--dry-run",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(stdout.starts_with("transfer from psi = ("), "{stdout}");
    for line in [
        "duration",
        "peak |tau|",
        "of the bound 3.0400 N m",
        "peak speed",
    ] {
        assert!(stdout.contains(line), "{line:?} missing in {stdout}");
    }
    let motion = pmc_table::read_file(&out).unwrap();
    assert_eq!(motion.kind(), TableKind::Motion);
    assert_eq!(motion.format_version(), 2);
    let recs = motion.records();
    let (first, last) = (recs[0], recs[recs.len() - 1]);
    assert_eq!(first.psi, from);
    assert_eq!(last.psi, start);
    assert_eq!((first.psi_dot, last.psi_dot), ([0.0; 4], [0.0; 4]));
    assert_eq!(last.t_s, motion.header().cycle_time_s);
    // The same start again: nothing to move.
    let stdout = ok_stdout(&[
        "move-to-start",
        table.to_str().unwrap(),
        "--from-rad",
        &rad_list(&start),
        "--dry-run",
    ]);
    assert!(stdout.starts_with("already at the start of "), "{stdout}");
}

#[test]
fn an_unreachable_start_or_a_bad_pose_is_a_clear_error() {
    let dir = scratch("bad");
    let (table, start) = cycle_table(&dir);
    let table = table.to_str().unwrap();
    // theta1 2.5 rad further: within every motor's limits, but the elbow cannot reach.
    let from = [start[0] + 75.0, start[1] + 75.0, start[2], start[3]];
    let out = dir.join("never.pmct");
    let e = err_text(&[
        "move-to-start",
        table,
        "--from-rad",
        &rad_list(&from),
        "--dry-run",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        e.contains("no checked motion from psi = (")
            && e.contains("at the start pose (s = 0): forward kinematics did not converge"),
        "{e}"
    );
    assert!(!out.exists());
    let e = err_text(&[
        "move-to-start",
        table,
        "--from-rad",
        "300,0,200,0",
        "--dry-run",
    ]);
    assert!(
        e.contains("motor 0 (psi_1L) psi = 300.000000 rad, outside drives.position-limit-rad"),
        "{e}"
    );
    let e = err_text(&["park", "--from-rad", "1,2,3", "--dry-run"]);
    assert!(
        e.contains("--from-rad takes four angles in rad (psi_1L, psi_1R, psi_2L, psi_2R), not 3"),
        "{e}"
    );
}

#[test]
fn park_goes_to_the_cells_park_pose_or_to_rad_and_needs_one() {
    let dir = scratch("park");
    let (_, start) = cycle_table(&dir);
    let out = dir.join("park.pmct");
    let stdout = ok_stdout(&[
        "park",
        "--from-rad",
        &rad_list(&start),
        "--dry-run",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(stdout.contains("to the park pose"), "{stdout}");
    let cell = pmc_config::CellConfig::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("rt-config/cell.toml"),
    )
    .unwrap();
    let park = cell
        .park_position_rad
        .expect("the shipped cell has a park pose");
    let motion = pmc_table::read_file(&out).unwrap();
    assert_eq!(motion.records().last().unwrap().psi, park);
    // --to-rad wins over the cell's pose.
    let to = start.map(|v| v - 0.2);
    ok_stdout(&[
        "park",
        "--from-rad",
        &rad_list(&start),
        "--to-rad",
        &rad_list(&to),
        "--dry-run",
        "--out",
        out.to_str().unwrap(),
    ]);
    let motion = pmc_table::read_file(&out).unwrap();
    assert_eq!(motion.records().last().unwrap().psi, to);
    // A cell file without a park pose.
    let text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("rt-config/cell.toml"))
            .unwrap();
    let bare: String = text
        .lines()
        .filter(|l| !l.starts_with("park-position-rad ="))
        .map(|l| format!("{l}\n"))
        .collect();
    let bare_cell = dir.join("cell.toml");
    std::fs::write(&bare_cell, bare).unwrap();
    let e = err_text(&[
        "park",
        "--cell",
        bare_cell.to_str().unwrap(),
        "--from-rad",
        &rad_list(&start),
        "--dry-run",
    ]);
    assert!(
        e.contains("no park pose: give --to-rad P1,P2,P3,P4 or set drives.park-position-rad in"),
        "{e}"
    );
}
