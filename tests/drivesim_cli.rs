//! `pmc drive-sim` on the command line, where no bus is needed: bad switches and a missing
//! interface are clear errors before anything is sent.

use std::process::{Command, Output};

fn pmc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pmc"))
        .arg("drive-sim")
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env_remove("RUST_BACKTRACE")
        .env_remove("RUST_LIB_BACKTRACE")
        .output()
        .expect("pmc runs")
}

fn err_text(args: &[&str]) -> String {
    let out = pmc(args);
    assert!(!out.status.success(), "pmc drive-sim {args:?} should fail");
    String::from_utf8(out.stderr).unwrap()
}

#[test]
fn fault_switches_are_checked_against_the_cell() {
    let e = err_text(&["--iface", "pmcnosuchcan0", "--fault-emcy", "9@1"]);
    assert!(
        e.contains("--fault-emcy 9: node 9 is not a drive of the cell (node-ids = [1, 2, 3, 4])"),
        "{e}"
    );
    let e = err_text(&["--fault-silent", "2@#1", "--fault-silent", "2@3"]);
    assert!(
        e.contains("--fault-silent is given twice for node 2"),
        "{e}"
    );
}

#[test]
fn malformed_switches_name_the_option() {
    let e = err_text(&["--fault-emcy", "2"]);
    assert!(
        e.contains("--fault-emcy \"2\": needs a time: NODE@SECONDS or NODE@#SYNC, then :CODE"),
        "{e}"
    );
    let e = err_text(&["--fault-stop-heartbeat", "1@-3"]);
    assert!(e.contains("--fault-stop-heartbeat \"1@-3\""), "{e}");
    let e = err_text(&["--fault-refuse-enable", "4@2"]);
    assert!(e.contains("takes a node ID only"), "{e}");
    let e = err_text(&["--position-rad", "1,2"]);
    assert!(e.contains("--position-rad takes one angle or four"), "{e}");
    let e = err_text(&["--servo-damping=-1"]);
    assert!(
        e.contains("servo damping = -1: must be a finite number > 0"),
        "{e}"
    );
    let e = err_text(&["--exit-after-syncs", "0"]);
    assert!(e.contains("--exit-after-syncs"), "{e}");
}

#[test]
fn a_missing_interface_is_named() {
    // The ideal plant: the twin would first refuse the power-on angles 0 (below).
    let e = err_text(&["--iface", "pmcnosuchcan0", "--plant", "ideal"]);
    assert!(
        e.contains("CAN interface pmcnosuchcan0: cannot open"),
        "{e}"
    );
    let e = err_text(&["--iface", "a/b"]);
    assert!(e.contains("--iface \"a/b\""), "{e}");
}

#[test]
fn a_position_outside_int32_counts_is_refused() {
    let e = err_text(&["--position-rad", "1e9"]);
    assert!(e.contains("start position of node 1"), "{e}");
}

#[test]
fn the_twin_needs_a_start_pose_and_its_options_need_the_twin() {
    // Power-on at 0 rad: no pose of the robot. Named, with the way out.
    let e = err_text(&["--iface", "pmcnosuchcan0"]);
    assert!(
        e.contains("the power-on motor angles (0.000000, 0.000000, 0.000000, 0.000000) rad are no pose of the twin's robot"),
        "{e}"
    );
    assert!(
        e.contains("--start-at-table") && e.contains("--plant ideal"),
        "{e}"
    );
    let e = err_text(&["--plant", "ideal", "--twin-robot", "rt-config/pmc.toml"]);
    assert!(e.contains("--twin-robot needs --plant twin"), "{e}");
    let e = err_text(&[
        "--servo-feed-forward-without-inertia",
        "--position-rad",
        "1",
    ]);
    assert!(
        e.contains("--servo-feed-forward-without-inertia needs --plant ideal"),
        "{e}"
    );
    let e = err_text(&["--twin-coulomb-nm", "1,2"]);
    assert!(
        e.contains("--twin-coulomb-nm takes one value or four"),
        "{e}"
    );
    let e = err_text(&["--drive-peak-torque-nm=-1", "--plant", "ideal"]);
    assert!(
        e.contains("--drive-peak-torque-nm -1: must be a finite torque > 0 N m"),
        "{e}"
    );
    let e = err_text(&["--twin-robot", "no/such/robot.toml"]);
    assert!(e.contains("--twin-robot no/such/robot.toml"), "{e}");
}
