//! Bad input where the user meets it: every case runs the real `pmc` binary on a real file and
//! asserts the clear error (the file, the field or key, the value), exit status 1 (an error, not
//! the 101 of a panic), and, for tables, that nothing went further: `pmc publish` sends nothing
//! (it checks before any IPC) and `pmc executor` never opens the bus.
//!
//! docs/bad-input.md lists these cases beside the ones tested elsewhere (unit tests of the
//! decoders and loaders, tests/cli.rs, tests/rt_cli.rs, tests/ipc_table.rs, the hil-tests).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use peppermill::{
    LookupTable, PmcConfig, TABLE_CRC_LEN, TABLE_HEADER_LEN, TABLE_RECORD_LEN, TableHeader,
    TableMethod, TableRecord, encode,
};

fn manifest() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn pmc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pmc"))
        .args(args)
        .current_dir(manifest())
        .env_remove("RUST_BACKTRACE")
        .env_remove("RUST_LIB_BACKTRACE")
        .output()
        .expect("pmc runs")
}

/// Runs `pmc args`, asserts it failed as an error (status 1, no panic, nothing on stdout that
/// claims success) and that stderr contains every one of `must`; returns stderr.
fn refused(args: &[&str], must: &[&str]) -> String {
    let out = pmc(args);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(1),
        "pmc {args:?}: expected exit status 1\nstdout: {stdout}\nstderr: {stderr}"
    );
    assert!(
        !stderr.contains("panicked"),
        "pmc {args:?} panicked: {stderr}"
    );
    assert!(
        !stdout.contains("accepted") && !stdout.contains("valid .pmct"),
        "pmc {args:?}: {stdout}"
    );
    for m in must {
        assert!(
            stderr.contains(m),
            "pmc {args:?}: stderr lacks {m:?}:\n{stderr}"
        );
    }
    stderr
}

struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let d = std::env::temp_dir().join(format!("pmc-bad-input-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Self(d)
    }

    /// Writes `bytes` to `name` in this folder; returns the path as a string.
    fn file(&self, name: &str, bytes: impl AsRef<[u8]>) -> String {
        let p = self.0.join(name);
        std::fs::write(&p, bytes).unwrap();
        p.to_str().unwrap().to_string()
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn model_hash() -> u64 {
    PmcConfig::load(&manifest().join("rt-config/pmc.toml"))
        .unwrap()
        .robot
        .model_hash()
}

/// A valid table for the shipped robot and cell: 20 samples of a 0.2 s cycle at rest at its
/// start, well inside the shipped limits (positions, 628.3 rad/s, 3.8 N m).
fn good_table() -> LookupTable {
    let n = 20;
    let h = 0.01;
    let cycle = n as f64 * h;
    let w = std::f64::consts::TAU / cycle;
    let start = [10.0, -10.0, 200.0, 20.0];
    let records = (0..n)
        .map(|k| {
            let t = k as f64 * h;
            TableRecord {
                t_s: t,
                psi: std::array::from_fn(|j| start[j] + 0.5 * (1.0 - (w * t).cos())),
                psi_dot: [0.5 * w * (w * t).sin(); 4],
                tau_ff: [0.5 + 0.3 * (w * t).sin(); 4],
            }
        })
        .collect();
    let header = TableHeader {
        method: TableMethod::Heuristic,
        model_hash: model_hash(),
        frequency_hz: 1.0 / cycle,
        cycle_time_s: cycle,
        sample_period_s: h,
        table_id: 0xBAD1,
    };
    LookupTable::new(header, records).unwrap()
}

/// The byte offset of motor `motor`'s `field` (0 psi, 1 psi_dot, 2 tau_ff) in sample `sample`.
fn value_offset(sample: usize, motor: usize, field: usize) -> usize {
    TABLE_HEADER_LEN + sample * TABLE_RECORD_LEN + 8 + 24 * motor + 8 * field
}

/// Rewrites the trailing CRC, so an edit reaches the checks behind it.
fn reseal(bytes: &mut [u8]) {
    let n = bytes.len() - TABLE_CRC_LEN;
    let crc = crc32fast::hash(&bytes[..n]);
    bytes[n..].copy_from_slice(&crc.to_le_bytes());
}

fn with_f64(mut bytes: Vec<u8>, off: usize, v: f64) -> Vec<u8> {
    bytes[off..off + 8].copy_from_slice(&v.to_le_bytes());
    reseal(&mut bytes);
    bytes
}

/// Every command that reads a table file and refuses this one: `table inspect` (the format),
/// `publish` (format and the cell's limits, before any IPC) and `executor --table` (both, before
/// the bus: the interface named does not exist, so reaching it would show in the message).
fn refused_everywhere(file: &str, format_error: bool, must: &[&str]) {
    let mut m = vec![file];
    m.extend_from_slice(must);
    if format_error {
        refused(&["table", "inspect", file], &m);
    }
    let stderr = refused(&["publish", file, "--timeout-ms", "500"], &m);
    assert!(
        !stderr.contains("no executor"),
        "publish went to IPC: {stderr}"
    );
    let stderr = refused(
        &[
            "executor",
            "--no-ipc",
            "--iface",
            "pmcnosuch0",
            "--table",
            file,
        ],
        &m,
    );
    assert!(
        !stderr.contains("CAN interface"),
        "the bus was touched: {stderr}"
    );
}

#[test]
fn the_good_table_passes_every_command_up_to_the_bus() {
    // The control: without it, the refusals below could come from a broken base table.
    let dir = TempDir::new("good");
    let f = dir.file("good.pmct", encode(&good_table()));
    let out = pmc(&["table", "inspect", &f]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let e = refused(&["publish", &f, "--timeout-ms", "500"], &[]);
    assert!(e.contains("no executor is listening"), "{e}");
    let e = refused(
        &[
            "executor",
            "--no-ipc",
            "--iface",
            "pmcnosuch0",
            "--table",
            &f,
        ],
        &["CAN interface pmcnosuch0: cannot open"],
    );
    assert!(!e.contains("rejected"), "{e}");
}

#[test]
fn malformed_table_files_are_named_with_the_field_and_value() {
    let dir = TempDir::new("tables");
    let good = encode(&good_table());
    let len = good.len();
    assert_eq!(len, 64 + 20 * 104 + 4);

    let f = dir.file("empty.pmct", b"");
    refused_everywhere(&f, true, &["0 bytes is too short for a table"]);

    let f = dir.file("cut.pmct", &good[..len - 50]);
    let cut = format!(
        "{} bytes, but the header's sample count = 20 makes {len} bytes: the table is truncated",
        len - 50
    );
    refused_everywhere(&f, true, &[&cut]);

    let f = dir.file("header-only.pmct", &good[..TABLE_HEADER_LEN]);
    refused_everywhere(&f, true, &["64 bytes is too short for a table"]);

    let mut longer = good.clone();
    longer.extend_from_slice(&[0; 7]);
    let f = dir.file("trailing.pmct", &longer);
    refused_everywhere(&f, true, &["truncated or has trailing bytes"]);

    let mut flipped = good.clone();
    flipped[value_offset(7, 1, 0)] ^= 0x10;
    let f = dir.file("crc.pmct", &flipped);
    refused_everywhere(&f, true, &["CRC-32 = 0x", "the table is corrupt"]);

    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png.resize(200, 0x42);
    let f = dir.file("magic.pmct", &png);
    refused_everywhere(&f, true, &["magic = \"\\x89PNG\" is not \"PMCT\""]);

    let mut b = good.clone();
    b[10] = 7;
    reseal(&mut b);
    let f = dir.file("method.pmct", &b);
    refused_everywhere(&f, true, &["method = 7 is not a method code"]);

    let mut b = good.clone();
    b[48..52].copy_from_slice(&u32::MAX.to_le_bytes());
    let f = dir.file("count.pmct", &b);
    refused_everywhere(
        &f,
        true,
        &["sample count = 4294967295 makes 446676598748 bytes"],
    );

    let f = dir.file(
        "nan.pmct",
        with_f64(good.clone(), value_offset(5, 2, 1), f64::NAN),
    );
    refused_everywhere(
        &f,
        true,
        &["sample 5, motor 2 (psi_2L), psi_dot = NaN is not finite"],
    );

    let f = dir.file(
        "inf.pmct",
        with_f64(good.clone(), value_offset(0, 3, 2), f64::INFINITY),
    );
    refused_everywhere(
        &f,
        true,
        &["sample 0, motor 3 (psi_2R), tau_ff = inf is not finite"],
    );

    let t_off = TABLE_HEADER_LEN + 3 * TABLE_RECORD_LEN;
    let f = dir.file("t-nan.pmct", with_f64(good.clone(), t_off, f64::NAN));
    refused_everywhere(&f, true, &["sample 3, t = NaN is not finite"]);

    let f = dir.file("t-back.pmct", with_f64(good.clone(), t_off, 0.015));
    refused_everywhere(&f, true, &["sample 3, t = 0.015 s is not after sample 2"]);

    let f = dir.file(
        "huge.pmct",
        with_f64(good.clone(), value_offset(9, 0, 0), 2e9),
    );
    refused_everywhere(
        &f,
        true,
        &["sample 9, motor 0 (psi_1L), psi = 2000000000 exceeds the format's limit of +-1e9"],
    );

    let f = dir.file("period.pmct", with_f64(good.clone(), 40, 0.02));
    refused_everywhere(
        &f,
        true,
        &["header: sample_period_s = 0.02 times 20 samples"],
    );

    let f = dir.file("freq.pmct", with_f64(good.clone(), 24, -5.0));
    refused_everywhere(&f, true, &["header: frequency_hz = -5"]);

    // A directory where a file is expected.
    let d = dir.0.to_str().unwrap().to_string();
    refused(&["table", "inspect", &d], &[&d, "cannot read"]);
}

#[test]
fn tables_outside_the_cell_are_refused_naming_sample_motor_value_and_limit() {
    let dir = TempDir::new("limits");
    let good = encode(&good_table());

    // Another robot model.
    let mut b = good.clone();
    let other = model_hash() ^ 0x5A5A;
    b[16..24].copy_from_slice(&other.to_le_bytes());
    reseal(&mut b);
    let f = dir.file("model.pmct", &b);
    refused_everywhere(&f, false, &[&format!("model hash = {other:#018x}")]);
    // ... which the format alone cannot know: inspect shows it.
    let out = pmc(&["table", "inspect", &f]);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains(&format!("{other:#018x}")));

    // Motor 1 (psi_1R, limits [-190, 70] rad) at 75 rad in sample 4: the interpolant of the
    // interval from sample 3 reaches past 70 rad first.
    let f = dir.file(
        "pos.pmct",
        with_f64(good.clone(), value_offset(4, 1, 0), 75.0),
    );
    refused_everywhere(
        &f,
        false,
        &[
            "sample 3, motor 1 (psi_1R): psi may reach 75.0",
            "above the position limit max 70 rad",
        ],
    );
    // Motor 2 (psi_2L, limits [150, 380] rad) below its minimum in sample 0.
    let f = dir.file(
        "pos-lo.pmct",
        with_f64(good.clone(), value_offset(0, 2, 0), 149.0),
    );
    refused_everywhere(
        &f,
        false,
        &[
            "sample 0, motor 2 (psi_2L)",
            "psi = 149.000000 rad is below",
        ],
    );

    // 700 rad/s on motor 3 (limit 628.3 rad/s).
    let f = dir.file(
        "speed.pmct",
        with_f64(good.clone(), value_offset(11, 3, 1), -700.0),
    );
    refused_everywhere(
        &f,
        false,
        &[
            "motor 3 (psi_2R): |psi_dot| = ",
            "exceeds the speed limit 628.3 rad/s",
        ],
    );

    // 4 N m on motor 0 (peak 3.8 N m).
    let f = dir.file(
        "torque.pmct",
        with_f64(good.clone(), value_offset(2, 0, 2), 4.0),
    );
    refused_everywhere(
        &f,
        false,
        &["sample 2, motor 0 (psi_1L): tau_ff = 4.0000 N m exceeds the peak torque 3.8 N m"],
    );
}

/// The shipped file with `from` (which must occur) replaced by `to`.
fn edited(file: &str, from: &str, to: &str) -> String {
    let text = std::fs::read_to_string(manifest().join(file)).unwrap();
    assert!(text.contains(from), "{file} has no {from:?}");
    text.replacen(from, to, 1)
}

#[test]
fn bad_pmc_toml_is_named_with_the_key_and_value() {
    let dir = TempDir::new("pmc");
    let cases: &[(&str, &str, &[&str])] = &[
        (
            "[geometry]\n",
            "[geometry]\narm-length = 0.3\n",
            &["unknown field `arm-length`"],
        ),
        (
            "[scheduler]\n",
            "[schedular]\n",
            &["unknown field `schedular`"],
        ),
        ("arm-mass-kg = 0.47\n", "", &["missing field `arm-mass-kg`"]),
        (
            "gear-ratio = 30.0",
            "gear-ratio = nan",
            &["geometry.gear-ratio = NaN"],
        ),
        (
            "arm-length-m = 0.25",
            "arm-length-m = inf",
            &["geometry.arm-length-m = inf"],
        ),
        (
            "arm-length-m = 0.25",
            "arm-length-m = 0.45",
            &["geometry.forearm-length-m = 0.45", "must differ"],
        ),
        (
            "gear-ratio = 30.0",
            "gear-ratio = 0",
            &["geometry.gear-ratio = 0"],
        ),
        (
            "arm-mass-kg = 0.47",
            "arm-mass-kg = -0.47",
            &["inertia.arm-mass-kg = -0.47"],
        ),
        (
            "z-m = [-0.60, -0.20]",
            "z-m = [-0.20, -0.60]",
            &["workspace.z-m"],
        ),
        (
            "x-m = [0.0, 0.5]",
            "x-m = [0.0]",
            &["invalid length 1, expected an array of length 2"],
        ),
        (
            "lame-exponent = 4.0",
            "lame-exponent = 1.5",
            &["adept-cycle.lame-exponent = 1.5", "must be in [2, 100]"],
        ),
        // Found by this test's probing: m = 1e300 overflowed an integer power and panicked.
        (
            "lame-exponent = 4.0",
            "lame-exponent = 1e300",
            &["adept-cycle.lame-exponent = 1", "must be in [2, 100]"],
        ),
        (
            "window-grid = [",
            "window-grid = [0.5, ",
            &["heuristic.window-grid = 0.5", "must be in [0, 0.5)"],
        ),
        (
            "c-grid = [0.01, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.6, 0.8, 1.0]",
            "c-grid = []",
            &["heuristic.c-grid = []"],
        ),
        (
            "min-scaling = 0.2",
            "min-scaling = 1.0",
            &["heuristic.min-scaling = 1", "must be < 1"],
        ),
        (
            "grid-intervals-per-leg = 1000",
            "grid-intervals-per-leg = 7",
            &["scheduler.grid-intervals-per-leg = 7"],
        ),
        (
            "torque-weights = [1.0, 1.0, 1.0, 1.0]",
            "torque-weights = [1.0, 0.0, 1.0, 1.0]",
            &["scheduler.torque-weights = 0"],
        ),
        (
            "torque-rate-limit-nm-s = 5000.0",
            "torque-rate-limit-nm-s = -1",
            &["scheduler.torque-rate-limit-nm-s = -1"],
        ),
        (
            "max-iterations = 60",
            "max-iterations = 1.5",
            &["max-iterations", "invalid type"],
        ),
        (
            "[payload]\n",
            "[payload]\nmass-kg = 1.0\n",
            &["duplicate key"],
        ),
        ("[inertia]\n", "[inertia\n", &["TOML parse error at line"]),
    ];
    for (i, (from, to, must)) in cases.iter().enumerate() {
        let f = dir.file(
            &format!("pmc{i}.toml"),
            edited("rt-config/pmc.toml", from, to),
        );
        let mut m = vec![f.as_str()];
        m.extend_from_slice(must);
        refused(
            &[
                "plan",
                "--freq",
                "1",
                "--method",
                "none",
                "--samples",
                "100",
                "--robot",
                &f,
            ],
            &m,
        );
    }
    let f = dir.file("empty.toml", "");
    refused(
        &["plan", "--freq", "1", "--robot", &f],
        &[&f, "missing field `geometry`"],
    );
    let f = dir.file("binary.toml", b"\xff\xfe\x00\x01garbage");
    refused(
        &["plan", "--freq", "1", "--robot", &f],
        &[&f, "cannot read", "valid UTF-8"],
    );
    // The executor reads the same file for its model hash.
    let f = dir.file(
        "exec.toml",
        edited("rt-config/pmc.toml", "gear-ratio = 30.0", "gear-ratio = -1"),
    );
    refused(
        &["executor", "--no-ipc", "--robot", &f],
        &[&f, "geometry.gear-ratio = -1"],
    );
}

#[test]
fn bad_cell_toml_is_named_with_the_key_and_value() {
    let dir = TempDir::new("cell");
    let cases: &[(&str, &str, &[&str])] = &[
        ("cpu = 1", "cpu = 1\ncores = 2", &["unknown field `cores`"]),
        ("[monitor]", "[monitors]", &["unknown field `monitors`"]),
        (
            "missed-tpdo-limit = 3\n",
            "",
            &["missing field `missed-tpdo-limit`"],
        ),
        (
            "[can]\n",
            "",
            &["expected one of `can`, `drives`, `rt`, `monitor`"],
        ),
        (
            "period-us = 2000",
            "period-us = 0",
            &["rt.period-us = 0: must be in 100 ..= 1000000"],
        ),
        (
            "period-us = 2000",
            "period-us = 2000.5",
            &["period-us", "invalid type"],
        ),
        (
            "period-us = 2000",
            "period-us = 1000",
            &["rt.period-us = 1000: worst-case bus load 113.8 %"],
        ),
        (
            "period-us = 2000",
            "period-us = 500000",
            &[
                "drives.heartbeat-consumer-timeout-ms = 250",
                "longer than one period",
            ],
        ),
        (
            "peak-torque-nm = 3.8",
            "peak-torque-nm = nan",
            &["drives.peak-torque-nm[0] (psi_1L) = NaN"],
        ),
        (
            "speed-limit-rad-s = 628.3",
            "speed-limit-rad-s = [628.3, 628.3, -1.0, 628.3]",
            &["drives.speed-limit-rad-s[2] (psi_2L) = -1"],
        ),
        (
            "speed-limit-rad-s = 628.3",
            "speed-limit-rad-s = [628.3, 628.3, 628.3]",
            &[
                "speed-limit-rad-s",
                "one value for all four motors, or an array of four",
            ],
        ),
        (
            "position-limit-rad = [[-40.0, 225.0],",
            "position-limit-rad = [[225.0, -40.0],",
            &[
                "drives.position-limit-rad[0] (psi_1L) = [225.0, -40.0]",
                "min < max",
            ],
        ),
        (
            "position-limit-rad = [[-40.0, 225.0],",
            "position-limit-rad = [[-inf, 225.0],",
            &["drives.position-limit-rad[0] (psi_1L) = [-inf, 225.0]"],
        ),
        (
            "node-ids = [1, 2, 3, 4]",
            "node-ids = [1, 2, 0, 4]",
            &["drives.node-ids[2] (psi_2L) = 0"],
        ),
        (
            "node-ids = [1, 2, 3, 4]",
            "node-ids = [4, 2, 3, 4]",
            &["drives.node-ids[3] (psi_2R) = 4: is also the node ID of drives.node-ids[0]"],
        ),
        (
            "counts-per-rev = 131072",
            "counts-per-rev = 4294967296",
            &["drives.counts-per-rev[0] (psi_1L) = 4294967296"],
        ),
        (
            "bitrate-bit-s = 1000000",
            "bitrate-bit-s = 0",
            &["can.bitrate-bit-s = 0"],
        ),
        (
            "interface = \"vcan0\"",
            "interface = \"a-name-far-too-long\"",
            &["can.interface = \"a-name-far-too-long\"", "at most 15"],
        ),
        (
            "margin-warning-fraction = 0.2",
            "margin-warning-fraction = -0.2",
            &["monitor.margin-warning-fraction = -0.2"],
        ),
        (
            "sched-fifo-priority = 80",
            "sched-fifo-priority = 100",
            &["rt.sched-fifo-priority = 100"],
        ),
    ];
    for (i, (from, to, must)) in cases.iter().enumerate() {
        let f = dir.file(
            &format!("cell{i}.toml"),
            edited("rt-config/cell.toml", from, to),
        );
        let mut m = vec![f.as_str()];
        m.extend_from_slice(must);
        let e = refused(&["executor", "--no-ipc", "--cell", &f], &m);
        assert!(!e.contains("CAN interface"), "the bus was touched: {e}");
    }
    // `pmc publish` and `pmc plan --out` read the same file.
    let f = dir.file(
        "pub.toml",
        edited("rt-config/cell.toml", "cpu = 1", "cpu = 1\ncores = 2"),
    );
    let table = dir.file("good.pmct", encode(&good_table()));
    refused(
        &["publish", &table, "--cell", &f],
        &[&f, "unknown field `cores`"],
    );
    let out = dir.0.join("never.pmct");
    refused(
        &[
            "plan",
            "--freq",
            "1",
            "--samples",
            "100",
            "--cell",
            &f,
            "--out",
            out.to_str().unwrap(),
        ],
        &[&f, "unknown field `cores`"],
    );
    assert!(!out.exists(), "a table was written from a bad cell file");
}

#[test]
fn bad_waypoint_files_are_named_with_the_waypoint_key_and_value() {
    let dir = TempDir::new("paths");
    let wp = |pose: &str, extra: &str| {
        format!("[[waypoint]]\nname = \"a\"\npose = {pose}\nsegment-s = 0.5\n{extra}\n")
    };
    let b = "[[waypoint]]\nname = \"b\"\npose = [0.3, 0.3, -0.4, 0.0]\nsegment-s = 0.5\n";
    let ok = "[0.2, 0.3, -0.4, 0.0]";
    let cases: Vec<(String, Vec<&str>)> = vec![
        (
            format!("{}{b}", wp("[0.2, nan, -0.4, 0.0]", "")),
            vec!["waypoint 1 (a): pose = [0.2, NaN, -0.4, 0.0] is not finite"],
        ),
        (
            format!(
                "{}{b}",
                wp(ok, "via = [[0.25, 0.3, -0.4, 0.0], [inf, 0.3, -0.4, 0.0]]")
            ),
            vec!["waypoint 1 (a): via[1] = [inf, 0.3, -0.4, 0.0] is not finite"],
        ),
        (
            format!("{}{b}", wp(ok, "dwell-s = -0.1")),
            vec!["waypoint 1 (a): dwell-s = -0.1 must be in [0, 1e6] s"],
        ),
        (
            format!(
                "{}{b}",
                wp(ok, "").replace("segment-s = 0.5", "segment-s = 0")
            ),
            vec!["waypoint 1 (a): segment-s = 0 must be in [0.001, 1e6] s"],
        ),
        // Found by this test's probing: these gave a NaN schedule error naming no file or key.
        (
            format!(
                "{}{b}",
                wp(ok, "").replace("segment-s = 0.5", "segment-s = 1e-300")
            ),
            vec![
                "waypoint 1 (a): segment-s = 0.000",
                "must be in [0.001, 1e6] s",
            ],
        ),
        (
            format!(
                "{}{b}",
                wp(ok, "").replace("segment-s = 0.5", "segment-s = 1e308")
            ),
            vec![
                "waypoint 1 (a): segment-s = 1000",
                "must be in [0.001, 1e6] s",
            ],
        ),
        (
            format!("{}{b}", wp(ok, "speed = 2")),
            vec!["unknown field `speed`"],
        ),
        (
            format!("{}{b}", wp("[0.2, 0.3, -0.4]", "")),
            vec!["invalid length 3, expected an array of length 4"],
        ),
        (
            b.replace("segment-s = 0.5\n", ""),
            vec!["missing field `segment-s`"],
        ),
        (
            b.to_string(),
            vec!["needs at least 2 [[waypoint]] tables, found 1"],
        ),
        (String::new(), vec!["missing field `waypoint`"]),
        (
            format!("{}{}", wp(ok, ""), wp(ok, "")),
            vec!["waypoint 1 (a): its segment repeats a pose"],
        ),
        (
            format!("{}{b}", wp("[0.2, 0.3, -0.1, 0.0]", "")),
            vec![
                "waypoint 1 (a): pose (0.200000, 0.300000, -0.100000, 0.000000) is outside the workspace box",
            ],
        ),
    ];
    for (i, (text, must)) in cases.iter().enumerate() {
        let f = dir.file(&format!("path{i}.toml"), text);
        let mut m = vec![f.as_str()];
        m.extend(must.iter().copied());
        refused(
            &["plan", "--path", &f, "--method", "none", "--samples", "100"],
            &m,
        );
    }
    // --freq outside what the timing law survives, for the Adept cycle and a path.
    refused(
        &["plan", "--freq", "1e-200"],
        &["frequency (Hz) = 0.000", "must be in [1e-6, 100]"],
    );
    refused(
        &[
            "plan",
            "--path",
            "rt-config/paths/pick-place.toml",
            "--freq",
            "1e300",
        ],
        &["--freq 1000", "must be a frequency in [1e-6, 1000] Hz"],
    );
}
