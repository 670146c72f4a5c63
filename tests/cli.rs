//! Whole `pmc` subcommands on real files.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn pmc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pmc"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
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
    String::from_utf8(out.stderr).unwrap()
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pmc-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn reference_toml() -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("rt-config/pmc.toml"))
        .unwrap()
}

/// The model spec's unscheduled peaks (3000 samples a cycle), 1 to 5 Hz.
const SPEC_UNSCHEDULED_NM: [f64; 5] = [0.9161, 3.805, 8.619, 15.36, 24.03];

#[test]
fn table1_reproduces_the_unscheduled_peaks_and_cuts_them_by_40_percent() {
    // The heuristic and the unscheduled peaks do not depend on the optimal and smooth
    // schedulers' grid, which the table also solves (tests/schedulers.rs judges those): a
    // coarse one, 200 intervals a leg instead of 1000, keeps this test's run at about a sixth
    // (at 100 the smooth scheduler finds no timing within its torque-rate limit). The heuristic's
    // peaks are bit for bit those of the reference file (checked once by hand at 3000 samples).
    let dir = scratch("table1");
    let robot = dir.join("pmc.toml");
    let fine = "grid-intervals-per-leg = 1000\n";
    assert!(
        reference_toml().contains(fine),
        "rt-config/pmc.toml's grid changed"
    );
    std::fs::write(
        &robot,
        reference_toml().replace(fine, "grid-intervals-per-leg = 200\n"),
    )
    .unwrap();
    let robot = robot.to_str().unwrap();
    let out = ok_stdout(&["table1", "--json", "--robot", robot]);
    let rows: Vec<serde_json::Value> = serde_json::from_str(&out).unwrap();
    assert_eq!(rows.len(), 5);
    for (row, spec) in rows.iter().zip(SPEC_UNSCHEDULED_NM) {
        let f = row["frequency_hz"].as_f64().unwrap();
        let un = row["tau_peak_unscheduled_nm"].as_f64().unwrap();
        let peak = row["tau_peak_nm"].as_f64().unwrap();
        let red = row["reduction"].as_f64().unwrap();
        assert!(
            (un / spec - 1.0).abs() < 0.005,
            "{f} Hz: unscheduled {un} vs spec {spec}"
        );
        assert!(red >= 0.40, "{f} Hz: reduction {red}");
        assert!((red - (1.0 - peak / un)).abs() < 1e-12);
        assert_eq!(row["method"], "heuristic");
        assert!(row["iterations"].as_u64().unwrap() >= 1);
        assert!(row["paper_original_nm"].as_f64().is_some());
    }
    let md = ok_stdout(&["table1", "--samples", "600", "--robot", robot]);
    assert_eq!(md.lines().count(), 7, "header, rule and five rows:\n{md}");
}

#[test]
fn plan_writes_its_exports_and_figures() {
    let dir = scratch("exports");
    let (tq, pd, figs) = (dir.join("t.csv"), dir.join("pd.csv"), dir.join("figs"));
    let out = ok_stdout(&[
        "plan",
        "--freq",
        "2",
        "--method",
        "heuristic",
        "--samples",
        "1000",
        "--json",
        "--export-torques",
        tq.to_str().unwrap(),
        "--export-path-dynamics",
        pd.to_str().unwrap(),
        "--plot",
        figs.to_str().unwrap(),
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    for key in [
        "frequency_hz",
        "cycle_time_s",
        "method",
        "samples",
        "tau_peak_nm",
        "tau_peak_unscheduled_nm",
        "reduction",
        "iterations",
        "elapsed_ms",
    ] {
        assert!(!v[key].is_null(), "missing {key}");
    }
    assert_eq!(v["cycle_time_s"].as_f64().unwrap(), 0.5);
    let csv = std::fs::read_to_string(&tq).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "t_s,psi1,psi2,psi3,psi4,dpsi1,dpsi2,dpsi3,dpsi4,tau1,tau2,tau3,tau4"
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|c| c.parse().unwrap()).collect())
        .collect();
    assert_eq!(
        rows.len(),
        2 * 1000 + 1,
        "the evaluation grid: twice --samples"
    );
    assert!(
        rows.iter()
            .all(|r| r.len() == 13 && r.iter().all(|v| v.is_finite()))
    );
    let peak = rows
        .iter()
        .flat_map(|r| r[9..13].iter())
        .fold(0.0f64, |m, v| m.max(v.abs()));
    assert!((peak - v["tau_peak_nm"].as_f64().unwrap()).abs() < 1e-12);
    let pdcsv = std::fs::read_to_string(&pd).unwrap();
    assert!(pdcsv.starts_with("s,a1,a2,a3,a4,b1,b2,b3,b4,c1,c2,c3,c4\n"));
    assert_eq!(pdcsv.lines().count(), 502);
    for f in [
        "fig2a_tau_max_unscheduled.svg",
        "fig2b_peak_vs_frequency.svg",
        "fig3_torques.svg",
        "fig4_tau_max.svg",
        "fig5_time_scaling.svg",
        "fig6_pose.svg",
    ] {
        let svg = std::fs::read_to_string(figs.join(f)).unwrap();
        assert!(svg.contains("<svg") && svg.contains("<polyline"), "{f}");
    }
    let text = ok_stdout(&[
        "plan",
        "--freq",
        "2",
        "--method",
        "none",
        "--samples",
        "600",
    ]);
    assert!(
        text.contains("peak |tau|") && text.contains("psi_1R"),
        "{text}"
    );
}

#[test]
fn bad_config_files_get_errors_naming_file_key_and_value() {
    let dir = scratch("badcfg");
    let cases = [
        (
            "arm-length-m = 0.25",
            "arm-length-m = -0.25",
            "geometry.arm-length-m = -0.25",
        ),
        ("[payload]\n", "[payload]\nmass-gram = 3\n", "mass-gram"),
        ("gear-ratio = 30.0\n", "\n", "gear-ratio"),
        ("lift-m = 0.025", "lift-m = \"high\"", "lift-m"),
        (
            "max-iterations = 60",
            "max-iterations = -3",
            "max-iterations",
        ),
    ];
    for (i, (from, to, must)) in cases.iter().enumerate() {
        let text = reference_toml().replacen(from, to, 1);
        assert_ne!(text, reference_toml());
        let path = dir.join(format!("case{i}.toml"));
        std::fs::write(&path, text).unwrap();
        let err = err_text(&["plan", "--freq", "1", "--robot", path.to_str().unwrap()]);
        assert!(
            err.contains(path.to_str().unwrap()) && err.contains(must),
            "case {i}: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
    let err = err_text(&["plan", "--freq", "1", "--robot", "/nonexistent/pmc.toml"]);
    assert!(err.contains("/nonexistent/pmc.toml"), "{err}");
}

#[test]
fn unreachable_cycle_and_bad_requests_are_errors_never_panics() {
    let dir = scratch("unreach");
    let text = reference_toml().replacen(
        "centre-m = [0.25, 0.30, -0.40]",
        "centre-m = [0.25, 0.30, -0.69]",
        1,
    );
    let path = dir.join("far.toml");
    std::fs::write(
        &path,
        text.replacen("z-m = [-0.60, -0.20]", "z-m = [-0.90, -0.20]", 1),
    )
    .unwrap();
    let err = err_text(&["plan", "--freq", "1", "--robot", path.to_str().unwrap()]);
    assert!(
        err.contains("unreachable") && err.contains("-0.690000"),
        "{err}"
    );
    std::fs::write(&path, text).unwrap();
    let err = err_text(&["plan", "--freq", "1", "--robot", path.to_str().unwrap()]);
    assert!(err.contains("leaves the workspace"), "{err}");
    for args in [["--freq", "0"], ["--freq", "nan"], ["--freq", "-2"]] {
        let flag = format!("{}={}", args[0], args[1]);
        let err = err_text(&["plan", &flag]);
        assert!(!err.contains("panicked"), "{err}");
        assert!(err.contains("invalid") || err.contains("must"), "{err}");
    }
    for args in [["--samples", "3"], ["--samples", "x"]] {
        let err = err_text(&["plan", "--freq", "1", args[0], args[1]]);
        assert!(!err.contains("panicked"), "{err}");
        assert!(err.contains("invalid") || err.contains("must"), "{err}");
    }
}

#[test]
fn waypoint_files_plan_with_every_method_and_bad_ones_name_the_waypoint() {
    let example = "rt-config/paths/pick-place.toml";
    let mut peaks = Vec::new();
    for m in ["none", "heuristic", "optimal", "smooth"] {
        let out = ok_stdout(&[
            "plan",
            "--path",
            example,
            "--method",
            m,
            "--samples",
            "600",
            "--json",
        ]);
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        assert!(
            (v["cycle_time_s"].as_f64().unwrap() - 1.0).abs() < 1e-12,
            "{m}"
        );
        peaks.push(v["tau_peak_nm"].as_f64().unwrap());
    }
    assert!(
        peaks[2] <= peaks[1] && peaks[1] <= peaks[0] && peaks[3] <= 1.1 * peaks[2],
        "{peaks:?}"
    );
    // --freq rescales the file's times.
    let out = ok_stdout(&[
        "plan",
        "--path",
        example,
        "--freq",
        "2",
        "--method",
        "none",
        "--samples",
        "600",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["cycle_time_s"].as_f64().unwrap(), 0.5);

    let dir = scratch("waypoints");
    let write = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let far = write(
        "far.toml",
        "[[waypoint]]\nname = \"a\"\npose = [0.2, 0.3, -0.4, 0.0]\nsegment-s = 0.5\n\
         [[waypoint]]\nname = \"deep\"\npose = [0.2, 0.3, -0.9, 0.0]\nsegment-s = 0.5\n",
    );
    let err = err_text(&["plan", "--path", &far, "--method", "none"]);
    assert!(
        err.contains("waypoint 2 (deep)") && err.contains("-0.900000"),
        "{err}"
    );
    let out_of_box = write(
        "box.toml",
        "[[waypoint]]\npose = [0.2, 0.3, -0.4, 0.0]\nsegment-s = 0.5\nvia = [[0.3, 0.3, -0.19, 0.0]]\n\
         [[waypoint]]\npose = [0.3, 0.3, -0.4, 0.0]\nsegment-s = 0.5\n",
    );
    let err = err_text(&["plan", "--path", &out_of_box, "--method", "none"]);
    assert!(
        err.contains("segment 1") && err.contains("outside the workspace"),
        "{err}"
    );
    let typo = write(
        "typo.toml",
        "[[waypoint]]\npose = [0.2, 0.3, -0.4, 0.0]\nsegmnt-s = 0.5\n",
    );
    let err = err_text(&["plan", "--path", &typo, "--method", "none"]);
    assert!(err.contains("segmnt-s") && err.contains(&typo), "{err}");
    let neg = write(
        "neg.toml",
        "[[waypoint]]\npose = [0.2, 0.3, -0.4, 0.0]\nsegment-s = -1\n\
         [[waypoint]]\npose = [0.3, 0.3, -0.4, 0.0]\nsegment-s = 0.5\n",
    );
    let err = err_text(&["plan", "--path", &neg, "--method", "optimal"]);
    assert!(err.contains("segment-s = -1"), "{err}");
}
