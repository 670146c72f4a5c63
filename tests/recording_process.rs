//! `pmc record` as a child process on a unique cell: this test publishes known samples with
//! `TelemetryPublisher`, the recorder writes them, the recording is reopened and compared
//! sample by sample with what was sent; `pmc report` turns it into SVGs and a summary. A
//! recorder killed with SIGKILL leaves its `.part` file with every sample it had received.

use std::io::{BufRead, BufReader, Lines};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

use peppermill::{
    CellConfig, TELEMETRY_SCHEMA_VERSION, TelemetryPublisher, TelemetrySample, part_path,
    read_recording,
};

const PMC: &str = env!("CARGO_BIN_EXE_pmc");

fn sample(tick: u64) -> TelemetrySample {
    let t = tick as f64;
    TelemetrySample {
        schema_version: TELEMETRY_SCHEMA_VERSION,
        flags: 3,
        tick,
        table_id: 0xabcd,
        table_cycle: tick / 100,
        t_cycle_s: (tick % 100) as f64 * 0.002 + 1e-17,
        psi_set_rad: [t * 0.1, -t * 0.1, 1.0 / (t + 3.0), 0.3],
        psi_dot_set_rad_s: [t.sin(); 4],
        tau_ff_nm: [0.1 * t.cos(), 0.2, -0.3, 1.0 / 3.0],
        psi_actual_rad: [t * 0.1 + 1e-4, -t * 0.1, 1.0 / (t + 3.0), 0.3 - 2e-4],
        tau_actual_nm: [0.1 * t.cos() + 0.01, 0.21, -0.29, 0.3],
        margin_nm: [3.8 - (0.1 * t.cos() + 0.01).abs(), 3.59, 3.51, 3.5],
        peak_torque_nm: [3.8; 4],
        deadline_misses: tick / 50,
        wake_latency_ns: tick * 13,
        frames_sent: tick * 5,
        frames_received: tick * 4,
        can_errors: 0,
        bad_frames: 1,
        telemetry_dropped: 0,
        drive_state: [5; 4],
        tpdo_missing: [0, 1, 0, 0],
        method: 1,
        path_state: (tick % 7) as u8,
        table_kind: 0,
        reserved: [0; 5],
        frequency_hz: 1.0,
        speed_rate: 1.0 - 1e-3 * (tick % 10) as f64,
        speed_override: 0.75,
        path_s: t * 1e-3,
    }
}

/// A scratch folder and the shipped cell renamed to a cell of this test alone (its iceoryx2
/// services are `pmc/<iface>/...`), so that tests running at once do not meet.
fn unique_cell(tag: &str) -> (PathBuf, String, PathBuf, CellConfig) {
    let pid = std::process::id();
    let iface = format!("pmc{tag}{pid}");
    let dir = std::env::temp_dir().join(format!("pmc-recproc-{tag}-{pid}"));
    std::fs::create_dir_all(&dir).unwrap();
    let shipped =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/rt-config/cell.toml"))
            .unwrap();
    let cell_toml = dir.join("cell.toml");
    std::fs::write(
        &cell_toml,
        shipped.replace("interface = \"vcan0\"", &format!("interface = \"{iface}\"")),
    )
    .unwrap();
    let cell = CellConfig::load(&cell_toml).expect("the temp cell file is accepted");
    assert_eq!(cell.can.interface.as_str(), iface);
    (dir, iface, cell_toml, cell)
}

/// `pmc record --out OUT --cell CELL ARGS`, stdout piped; returns it once it printed its
/// "recording" line (its subscriber exists: every later send reaches it).
fn spawn_record(
    out: &Path,
    cell_toml: &Path,
    args: &[&str],
) -> (Child, Lines<BufReader<ChildStdout>>) {
    let mut child = Command::new(PMC)
        .args(["record", "--out"])
        .arg(out)
        .arg("--cell")
        .arg(cell_toml)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let first = lines.next().unwrap().unwrap();
    assert!(first.starts_with("recording pmc/"), "{first}");
    (child, lines)
}

#[test]
fn pmc_record_writes_what_was_published_and_pmc_report_summarises_it() {
    let (dir, iface, cell_toml, cell) = unique_cell("rec");
    let out = dir.join("rec.mcap");
    let n = 600u64;
    // Ticks 100.. with one gap of 2 (ticks 300 and 301 not sent).
    let ticks: Vec<u64> = (100..100 + n + 2)
        .filter(|t| *t != 300 && *t != 301)
        .collect();
    let (mut child, lines) = spawn_record(&out, &cell_toml, &["--cycles", &n.to_string()]);
    let publisher = TelemetryPublisher::open(&iface).unwrap();
    let sent: Vec<TelemetrySample> = ticks.iter().map(|&t| sample(t)).collect();
    for s in &sent {
        assert_eq!(publisher.publish(s), Ok(1), "tick {}", s.tick);
        std::thread::sleep(Duration::from_micros(200));
    }
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > Duration::from_secs(30) {
            child.kill().unwrap();
            panic!("pmc record did not stop after {n} samples");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let rest: Vec<String> = lines.map(|l| l.unwrap()).collect();
    assert!(status.success(), "{rest:?}");
    let last = rest.last().unwrap();
    assert!(last.contains(&format!("recorded {n} samples")), "{last}");
    assert!(last.contains("missed 2 (tick gaps)"), "{last}");
    assert!(!dir.join("rec.mcap.part").exists());

    let rec = read_recording(&out).unwrap();
    assert!(rec.complete);
    assert_eq!(rec.period_ns, Some(u64::from(cell.rt.period_us) * 1000));
    assert_eq!(rec.samples.len(), sent.len());
    for (i, (a, b)) in sent.iter().zip(&rec.samples).enumerate() {
        // PartialEq on floats: none is NaN here, so == is bit-exact but for 0.0 == -0.0.
        assert_eq!(a, b, "sample {i}");
        assert_eq!(a.t_cycle_s.to_bits(), b.t_cycle_s.to_bits());
    }
    assert!(rec.log_times_ns.windows(2).all(|w| w[0] <= w[1]));

    let report = dir.join("report");
    let o = Command::new(PMC)
        .arg("report")
        .arg(&out)
        .arg("--out")
        .arg(&report)
        .arg("--json")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let json: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(json["samples"], n);
    assert_eq!(json["missed_samples"], 2);
    let least_sent = sent
        .iter()
        .map(|s| s.margin_nm[0])
        .fold(f64::INFINITY, f64::min);
    assert_eq!(json["least_margin_nm"][0].as_f64().unwrap(), least_sent);
    assert_eq!(json["least_margin_nm"][3].as_f64().unwrap(), 3.5);
    assert_eq!(
        json["deadline_misses"],
        sent.last().unwrap().deadline_misses - sent[0].deadline_misses
    );
    for f in [
        "torque_psi_1L.svg",
        "torque_psi_1R.svg",
        "torque_psi_2L.svg",
        "torque_psi_2R.svg",
        "margins.svg",
        "tracking_error.svg",
        "tau_max.svg",
        "summary.md",
        "summary.json",
    ] {
        let p = report.join(f);
        let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        if f.ends_with(".svg") {
            assert!(text.contains("<svg") && text.contains("<polyline"), "{f}");
        }
    }
    let md = std::fs::read_to_string(report.join("summary.md")).unwrap();
    assert!(md.contains("| samples | 600 |"), "{md}");
    assert!(md.contains("| psi_2R | 3.500000 |"), "{md}");
}

#[test]
fn a_sigkilled_pmc_record_leaves_every_sample_it_received_in_its_part_file() {
    let (dir, iface, cell_toml, _) = unique_cell("kill");
    let out = dir.join("rec.mcap");
    let part = part_path(&out);
    let (mut child, _lines) = spawn_record(&out, &cell_toml, &["--seconds", "300"]);
    let publisher = TelemetryPublisher::open(&iface).unwrap();
    let sent: Vec<TelemetrySample> = (100..400).map(sample).collect();
    for s in &sent {
        assert_eq!(publisher.publish(s), Ok(1), "tick {}", s.tick);
        std::thread::sleep(Duration::from_micros(200));
    }
    // The source is quiet now: the recorder's idle poll closes the chunk within a second
    // (FLUSH_INTERVAL_NS). Wait until the file on disk holds every sample sent.
    let start = Instant::now();
    loop {
        let on_disk = read_recording(&part).map_or(0, |r| r.samples.len());
        if on_disk == sent.len() {
            break;
        }
        if start.elapsed() > Duration::from_secs(20) {
            child.kill().unwrap();
            panic!(
                "after 20 s of quiet, {on_disk} of {} samples on disk",
                sent.len()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.kill().unwrap(); // SIGKILL: no destructor, no summary, no rename
    let status = child.wait().unwrap();
    assert!(!status.success());
    assert!(!out.exists(), "a killed recorder never renames its .part");

    let rec = read_recording(&part).unwrap();
    assert!(!rec.complete, "no summary, footer or end magic");
    assert_eq!(rec.samples.len(), sent.len());
    for (i, (a, b)) in sent.iter().zip(&rec.samples).enumerate() {
        assert_eq!(a, b, "sample {i}");
    }
    let o = Command::new(PMC)
        .arg("report")
        .arg(&part)
        .arg("--out")
        .arg(dir.join("report"))
        .arg("--json")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let json: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(json["samples"], sent.len());
    assert_eq!(json["complete"], false);
}
