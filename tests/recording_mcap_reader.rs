//! pmc's recordings read by the MCAP project's own Python reader (PyPI `mcap` 1.6, the library
//! Foxglove publishes; tests/mcap_reader_check.py), not by the Rust crate they are written
//! with: the file's structure, CRCs, summary and statistics as an independent implementation
//! reads them, every stored schema a valid JSON Schema, every message valid against its
//! schema, and every message equal to the sample or frame written, field by field, with its
//! log and publish time. The `.part` of a killed recorder is read by the streaming reader.
//!
//! Needs python3 with `mcap` and `jsonschema` (`./run-tests.sh` installs them,
//! scripts/install-test-deps.sh); without them the test fails naming the pip command.

use std::path::{Path, PathBuf};
use std::process::Command;

use peppermill::{
    CAN_SCHEMA_NAME, CAN_TOPIC, RECORDING_PROFILE, RecordedCanFrame, TELEMETRY_SCHEMA_NAME,
    TELEMETRY_SCHEMA_VERSION, TELEMETRY_TOPIC, TelemetryRecorder, TelemetrySample, part_path,
    read_recording, sample_to_json,
};
use serde_json::{Value, json};

const PERIOD_NS: u64 = 2_000_000;

fn dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pmc-mcapread-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Samples with the values a JSON writer gets wrong most easily: -0.0, subnormals, the
/// largest finite, non-finite values (written as strings), u64 beyond 2^53.
fn samples(n: u64) -> Vec<TelemetrySample> {
    let special = [
        -0.0,
        f64::MIN_POSITIVE / 8.0,
        f64::MAX,
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
        1e-17,
        0.1 + 0.2,
    ];
    (0..n)
        .map(|i| {
            let t = i as f64;
            let x = special[i as usize % special.len()];
            TelemetrySample {
                schema_version: TELEMETRY_SCHEMA_VERSION,
                flags: (i % 8) as u32,
                tick: 10_000 + i + i / 50, // a skipped tick every 50
                table_id: 0xFEED_0000_0000_0001,
                table_cycle: i / 100,
                t_cycle_s: (i % 100) as f64 * 0.002,
                psi_set_rad: [t * 0.01, -t * 0.01, x, 1.0 / (t + 7.0)],
                psi_dot_set_rad_s: [t.sin(), t.cos(), 0.0, -1.5],
                tau_ff_nm: [0.3 * t.cos(), x, -0.25, 1.0 / 3.0],
                psi_actual_rad: [t * 0.01 + 1e-5, -t * 0.01, 2.0, 1.0 / (t + 7.0)],
                tau_actual_nm: [0.3 * t.cos() + 0.01, 0.2, -0.26, 0.34],
                margin_nm: [3.8 - (0.3 * t.cos() + 0.01).abs(), 3.6, 3.54, 3.46],
                peak_torque_nm: [3.8; 4],
                deadline_misses: i / 50,
                wake_latency_ns: i * 1013,
                frames_sent: u64::MAX - i,
                frames_received: i * 4,
                can_errors: 0,
                bad_frames: i / 7,
                telemetry_dropped: 0,
                drive_state: [5, 5, 5, (i % 6) as u8],
                tpdo_missing: [0, (i % 2) as u8, 0, 0],
                method: 1,
                path_state: (i % 7) as u8,
                table_kind: 0,
                reserved: [0; 5],
                frequency_hz: 1.0,
                speed_rate: x,
                speed_override: 0.5,
                path_s: t * 1e-3,
            }
        })
        .collect()
}

fn frames(n: u8) -> Vec<RecordedCanFrame> {
    (0..n)
        .map(|i| RecordedCanFrame {
            id: 0x180 + u32::from(i % 4) + 1,
            extended: false,
            fd: false,
            len: i % 9,
            data: (0..i % 9).map(|b| b.wrapping_mul(37)).collect(),
            timestamp_ns: 5_000_000_000 + u64::from(i) * 500_000,
        })
        .collect()
}

fn run_check(path: &Path, stream: bool) -> std::process::Output {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/mcap_reader_check.py");
    let mut cmd = Command::new("python3");
    cmd.arg(script);
    if stream {
        cmd.arg("--stream");
    }
    cmd.arg(path)
        .output()
        .expect("python3 runs (tests/mcap_reader_check.py needs python3 with mcap and jsonschema)")
}

/// The Python reader's view of `path` (`--stream` for a file without summary).
fn python_read(path: &Path, stream: bool) -> Value {
    let out = run_check(path, stream);
    assert!(
        out.status.success(),
        "the MCAP project's reader refused {}: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("mcap_reader_check.py prints one JSON object")
}

fn on_topic<'a>(read: &'a Value, topic: &str) -> Vec<&'a Value> {
    read["messages"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|m| m["topic"] == topic)
        .collect()
}

/// Each telemetry message equals `sent[i]` as pmc encodes it, with its sequence, log time
/// (`receive_ns(i)`) and publish time (`tick * period`).
fn check_telemetry(got: &[&Value], sent: &[TelemetrySample], receive_ns: impl Fn(usize) -> u64) {
    for (i, (m, s)) in got.iter().zip(sent).enumerate() {
        assert_eq!(m["data"], sample_to_json(s), "telemetry message {i}");
        assert_eq!(m["sequence"], i as u64, "message {i}");
        assert_eq!(m["log_time"], receive_ns(i), "message {i}");
        assert_eq!(m["publish_time"], s.tick * PERIOD_NS, "message {i}");
    }
}

#[test]
fn a_finished_recording_reads_back_message_by_message_in_the_mcap_projects_own_reader() {
    let d = dir("finished");
    let path = d.join("rec.mcap");
    let sent = samples(800);
    let can = frames(40);
    let receive_ns = |i: usize| 5_000_000_000 + i as u64 * PERIOD_NS;
    let mut rec = TelemetryRecorder::create(&path, PERIOD_NS).unwrap();
    for (i, s) in sent.iter().enumerate() {
        rec.write_sample(s, receive_ns(i)).unwrap();
        if i % 20 == 0 {
            let f = &can[i / 20];
            rec.write_can_frame(f).unwrap();
        }
    }
    let stats = rec.finish().unwrap();
    assert!(
        stats.flushes >= 1,
        "800 samples over 1.6 s span a periodic flush"
    );

    let read = python_read(&path, false);
    assert_eq!(read["profile"], RECORDING_PROFILE);
    assert_eq!(read["complete"], true);
    assert!(read["library"].as_str().unwrap().starts_with("pmc "));
    assert_eq!(
        read["channels"][TELEMETRY_TOPIC],
        json!({
            "schema": TELEMETRY_SCHEMA_NAME,
            "schema_encoding": "jsonschema",
            "message_encoding": "json",
            "metadata": {
                "period_ns": PERIOD_NS.to_string(),
                "telemetry_schema_version": TELEMETRY_SCHEMA_VERSION.to_string(),
            },
        })
    );
    assert_eq!(read["channels"][CAN_TOPIC]["schema"], CAN_SCHEMA_NAME);
    assert_eq!(read["channels"][CAN_TOPIC]["message_encoding"], "json");

    let telemetry = on_topic(&read, TELEMETRY_TOPIC);
    assert_eq!(telemetry.len(), sent.len());
    check_telemetry(&telemetry, &sent, receive_ns);
    let got_can = on_topic(&read, CAN_TOPIC);
    assert_eq!(got_can.len(), 40);
    for (i, (m, f)) in got_can.iter().zip(&can).enumerate() {
        assert_eq!(
            m["data"],
            json!({"id": f.id, "extended": f.extended, "fd": f.fd, "len": f.len,
                   "data": f.data, "timestamp_ns": f.timestamp_ns}),
            "CAN message {i}"
        );
        assert_eq!(m["log_time"], f.timestamp_ns);
        assert_eq!(m["publish_time"], f.timestamp_ns);
    }
    // Special values as the documented strings, -0.0 as a number with its sign.
    assert_eq!(telemetry[3]["data"]["psi_set_rad"][2], "NaN");
    assert_eq!(telemetry[4]["data"]["tau_ff_nm"][1], "Infinity");
    assert_eq!(telemetry[5]["data"]["tau_ff_nm"][1], "-Infinity");
    let neg_zero = telemetry[0]["data"]["psi_set_rad"][2].as_f64().unwrap();
    assert!(neg_zero == 0.0 && neg_zero.is_sign_negative());

    // The check can fail: one byte flipped in the middle of the file (inside a chunk's
    // compressed data) is refused, naming the chunk's CRC or zstd's check, by both ways of
    // reading.
    let mut bytes = std::fs::read(&path).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xFF;
    let bad = d.join("flipped.mcap");
    std::fs::write(&bad, bytes).unwrap();
    for stream in [false, true] {
        let out = run_check(&bad, stream);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success(),
            "stream {stream}: accepted a flipped byte"
        );
        // The chunk CRC covers the uncompressed data, so a flip that zstd's own frame checks
        // catch fails in the decompression first; which one depends on where the byte lands.
        assert!(
            err.contains("CRCValidationError") || err.contains("Data corruption detected"),
            "stream {stream}: {err}"
        );
    }
}

#[test]
fn a_killed_recorders_part_file_streams_every_flushed_message_in_the_mcap_projects_reader() {
    let d = dir("part");
    let path = d.join("rec.mcap");
    let sent = samples(300);
    let receive_ns = |i: usize| 1_000 + i as u64 * PERIOD_NS;
    let mut rec = TelemetryRecorder::create(&path, PERIOD_NS).unwrap();
    for (i, s) in sent.iter().enumerate().take(250) {
        rec.write_sample(s, receive_ns(i)).unwrap();
    }
    rec.flush(receive_ns(249)).unwrap();
    // 50 more that never reach a flush, then the process is gone (no destructor on SIGKILL).
    for (i, s) in sent.iter().enumerate().skip(250) {
        rec.write_sample(s, receive_ns(i)).unwrap();
    }
    std::mem::forget(rec);

    let read = python_read(&part_path(&path), true);
    assert_eq!(read["complete"], false, "no data end, summary or footer");
    // The 50 unflushed samples' chunk had begun to reach the file (its length not yet written):
    // the reader stops there, on the placeholder length, and on nothing else.
    assert_eq!(read["unfinished_chunk"], true);
    assert_eq!(read["profile"], RECORDING_PROFILE);
    let telemetry = on_topic(&read, TELEMETRY_TOPIC);
    assert_eq!(
        telemetry.len(),
        250,
        "every flushed sample, none of the rest"
    );
    check_telemetry(&telemetry, &sent, receive_ns);
}

/// The other way round: a file the MCAP project's Python writer made. Uncompressed chunks
/// read like pmc's own zstd ones; lz4 chunks (pmc is built without lz4) are refused with an
/// error naming the file and the compression, never read as an empty or cut-short recording.
#[test]
fn a_recording_from_the_mcap_projects_writer_reads_uncompressed_and_refuses_lz4() {
    let d = dir("pywriter");
    let sent = samples(40);
    let jsonl = d.join("samples.jsonl");
    let lines: String = sent
        .iter()
        .map(|s| format!("{}\n", sample_to_json(s)))
        .collect();
    std::fs::write(&jsonl, lines).unwrap();
    let write = |compression: &str| {
        let out_path = d.join(format!("{compression}.mcap"));
        let script = format!(
            r#"
import sys
from mcap.writer import Writer, CompressionType
with open({out:?}, "wb") as f:
    w = Writer(f, compression=CompressionType.{compression})
    w.start(profile="pmc", library="python mcap")
    sid = w.register_schema(name="{schema}", encoding="jsonschema", data=b"{{}}")
    cid = w.register_channel(topic="{topic}", message_encoding="json", schema_id=sid,
                             metadata={{"period_ns": "{period}"}})
    for i, line in enumerate(open({jsonl:?}, "rb")):
        w.add_message(channel_id=cid, log_time=i * {period}, publish_time=i * {period},
                      data=line.rstrip(b"\n"))
    w.finish()
"#,
            out = out_path.display().to_string(),
            jsonl = jsonl.display().to_string(),
            schema = TELEMETRY_SCHEMA_NAME,
            topic = TELEMETRY_TOPIC,
            period = PERIOD_NS,
        );
        let out = Command::new("python3")
            .args(["-c", &script])
            .output()
            .expect("python3 runs (needs the PyPI mcap package: ./run-tests.sh installs it)");
        assert!(
            out.status.success(),
            "the Python writer failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        out_path
    };

    let plain = read_recording(&write("NONE")).expect("uncompressed chunks read");
    assert!(plain.complete);
    assert_eq!(plain.period_ns, Some(PERIOD_NS));
    assert_eq!(plain.samples.len(), sent.len());
    for (a, b) in sent.iter().zip(&plain.samples) {
        assert_eq!(sample_to_json(a), sample_to_json(b));
    }

    let lz4 = write("LZ4");
    let err = read_recording(&lz4)
        .expect_err("lz4 chunks are refused")
        .to_string();
    assert!(
        err.contains(&lz4.display().to_string()) && err.contains("lz4"),
        "{err}"
    );
}
