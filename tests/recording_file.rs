//! Recordings written from known samples and reopened: sample by sample, every field, bit for
//! bit; the `.part` a killed recorder leaves; CAN frames.

use std::path::PathBuf;

use peppermill::{
    FLUSH_INTERVAL_NS, RecordedCanFrame, TELEMETRY_SCHEMA_VERSION, TelemetryRecorder,
    TelemetrySample, missed_ticks, part_path, read_recording,
};

fn dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pmc-rec-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Every field of a sample as bits, so that comparing two is bit-exact (-0.0, subnormals...).
fn bits(s: &TelemetrySample) -> Vec<u64> {
    let mut v = vec![
        u64::from(s.schema_version),
        u64::from(s.flags),
        s.tick,
        s.table_id,
        s.table_cycle,
        s.t_cycle_s.to_bits(),
    ];
    for a in [
        &s.psi_set_rad,
        &s.psi_dot_set_rad_s,
        &s.tau_ff_nm,
        &s.psi_actual_rad,
        &s.tau_actual_nm,
        &s.margin_nm,
        &s.peak_torque_nm,
    ] {
        v.extend(a.iter().map(|x| x.to_bits()));
    }
    v.extend([
        s.deadline_misses,
        s.wake_latency_ns,
        s.frames_sent,
        s.frames_received,
        s.can_errors,
        s.bad_frames,
        s.telemetry_dropped,
    ]);
    v.extend(s.drive_state.iter().map(|&b| u64::from(b)));
    v.extend(s.tpdo_missing.iter().map(|&b| u64::from(b)));
    v.push(u64::from(s.method));
    v.push(u64::from(s.path_state));
    v.push(u64::from(s.table_kind));
    v.extend(s.reserved.iter().map(|&b| u64::from(b)));
    v.push(s.frequency_hz.to_bits());
    v.push(s.speed_rate.to_bits());
    v.push(s.speed_override.to_bits());
    v.push(s.path_s.to_bits());
    v
}

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        // xorshift64*
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    /// Any f64 but NaN (whose payload JSON does not carry): random bits, plus specials.
    fn f64(&mut self) -> f64 {
        let special = [
            0.0,
            -0.0,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MIN_POSITIVE,
            5e-324,
        ];
        let r = self.next();
        if r % 10 == 0 {
            return special[(r / 10 % special.len() as u64) as usize];
        }
        let x = f64::from_bits(self.next());
        if x.is_nan() { 0.1 + 0.2 } else { x }
    }
    fn f4(&mut self) -> [f64; 4] {
        [self.f64(), self.f64(), self.f64(), self.f64()]
    }
}

/// Random samples with increasing ticks (gaps every 17th).
fn samples(n: usize, seed: u64) -> Vec<TelemetrySample> {
    let mut r = Rng(seed);
    let mut tick = 1000;
    (0..n)
        .map(|i| {
            tick += if i % 17 == 16 { 3 } else { 1 };
            TelemetrySample {
                schema_version: TELEMETRY_SCHEMA_VERSION,
                flags: r.next() as u32,
                tick,
                table_id: r.next(),
                table_cycle: r.next(),
                t_cycle_s: r.f64(),
                psi_set_rad: r.f4(),
                psi_dot_set_rad_s: r.f4(),
                tau_ff_nm: r.f4(),
                psi_actual_rad: r.f4(),
                tau_actual_nm: r.f4(),
                margin_nm: r.f4(),
                peak_torque_nm: r.f4(),
                deadline_misses: r.next(),
                wake_latency_ns: r.next(),
                frames_sent: u64::MAX - r.next() % 3,
                frames_received: r.next(),
                can_errors: r.next(),
                bad_frames: r.next(),
                telemetry_dropped: r.next(),
                drive_state: (r.next() as u32).to_le_bytes(),
                tpdo_missing: (r.next() as u32).to_le_bytes(),
                method: r.next() as u8,
                path_state: r.next() as u8,
                table_kind: r.next() as u8,
                reserved: [r.next() as u8, 0, 0, 0, 255],
                frequency_hz: r.f64(),
                speed_rate: r.f64(),
                speed_override: r.f64(),
                path_s: r.f64(),
            }
        })
        .collect()
}

#[test]
fn a_recording_reopens_sample_by_sample_bit_exact() {
    let d = dir("roundtrip");
    let path = d.join("rec.mcap");
    let sent = samples(3000, 0x9e37_79b9_7f4a_7c15);
    let mut rec = TelemetryRecorder::create(&path, 2_000_000).unwrap();
    assert!(part_path(&path).exists() && !path.exists());
    // 2 ms apart: 6 s of receive time, so periodic flushes happen too.
    for (i, s) in sent.iter().enumerate() {
        rec.write_sample(s, 5_000_000_000 + i as u64 * 2_000_000)
            .unwrap();
    }
    let stats = rec.finish().unwrap();
    assert_eq!(stats.samples, 3000);
    assert!(stats.flushes >= 5, "{stats:?}");
    assert!(path.exists() && !part_path(&path).exists());

    let back = read_recording(&path).unwrap();
    assert!(back.complete);
    assert_eq!(back.period_ns, Some(2_000_000));
    assert_eq!(back.samples.len(), sent.len());
    for (i, (a, b)) in sent.iter().zip(&back.samples).enumerate() {
        assert_eq!(bits(a), bits(b), "sample {i}");
    }
    assert_eq!(back.log_times_ns[10], 5_000_000_000 + 10 * 2_000_000);
    assert_eq!(missed_ticks(&back.samples), missed_ticks(&sent));
    assert_eq!(missed_ticks(&sent), 2 * (3000 / 17) as u64);
}

#[test]
fn the_part_file_of_a_killed_recorder_keeps_every_flushed_chunk() {
    let d = dir("crash");
    let path = d.join("rec.mcap");
    let sent = samples(1000, 7);
    let mut rec = TelemetryRecorder::create(&path, 1_000_000).unwrap();
    for (i, s) in sent.iter().enumerate() {
        rec.write_sample(s, i as u64 * 1_000_000).unwrap();
    }
    rec.flush(1_000_000_000).unwrap();
    // Some more that never reach a flush: lost like the last chunk of a killed process.
    for (i, s) in sent.iter().take(100).enumerate() {
        rec.write_sample(s, 1_000_000_000 + i as u64).unwrap();
    }
    // No destructor runs on SIGKILL; forgetting the writer leaves the file as a kill would.
    std::mem::forget(rec);
    assert!(!path.exists());
    let back = read_recording(&part_path(&path)).unwrap();
    assert!(!back.complete);
    assert!(back.samples.len() >= 1000, "{}", back.samples.len());
    for (i, (a, b)) in sent.iter().zip(&back.samples).enumerate() {
        assert_eq!(bits(a), bits(b), "sample {i}");
    }
}

#[test]
fn a_recorder_whose_source_went_quiet_flushes_within_the_interval() {
    let d = dir("quiet");
    let path = d.join("rec.mcap");
    let sent = samples(50, 3);
    let t0 = 5_000_000_000u64;
    let mut rec = TelemetryRecorder::create(&path, 2_000_000).unwrap();
    for (i, s) in sent.iter().enumerate() {
        rec.write_sample(s, t0 + i as u64 * 2_000_000).unwrap();
    }
    // The idle polls of `pmc record`: not yet a second since the first sample, then one.
    rec.flush_if_due(t0 + FLUSH_INTERVAL_NS - 1).unwrap();
    assert_eq!(rec.stats().flushes, 0);
    rec.flush_if_due(t0 + FLUSH_INTERVAL_NS).unwrap();
    assert_eq!(rec.stats().flushes, 1);
    // Nothing written since: later idle polls close no empty chunk.
    rec.flush_if_due(t0 + 10 * FLUSH_INTERVAL_NS).unwrap();
    assert_eq!(rec.stats().flushes, 1);
    std::mem::forget(rec); // as SIGKILL leaves it
    let back = read_recording(&part_path(&path)).unwrap();
    assert!(!back.complete);
    assert_eq!(back.samples.len(), sent.len());
    for (i, (a, b)) in sent.iter().zip(&back.samples).enumerate() {
        assert_eq!(bits(a), bits(b), "sample {i}");
    }
}

#[test]
fn can_frames_are_recorded_on_their_own_channel() {
    let d = dir("can");
    let path = d.join("rec.mcap");
    let mut rec = TelemetryRecorder::create(&path, 2_000_000).unwrap();
    let frames: Vec<RecordedCanFrame> = (0..20u8)
        .map(|i| RecordedCanFrame {
            id: 0x180 + u32::from(i % 4),
            extended: false,
            fd: false,
            len: i % 9,
            data: (0..i % 9).collect(),
            timestamp_ns: 1_000 + u64::from(i),
        })
        .collect();
    let sent = samples(5, 1);
    rec.write_sample(&sent[0], 999).unwrap();
    for f in &frames {
        rec.write_can_frame(f).unwrap();
    }
    for s in &sent[1..] {
        rec.write_sample(s, 2_000).unwrap();
    }
    assert_eq!(rec.stats().can_frames, 20);
    rec.finish().unwrap();
    let back = read_recording(&path).unwrap();
    assert_eq!(back.can_frames, frames);
    assert_eq!(back.samples.len(), 5);
}

#[test]
fn a_finished_recording_with_a_flipped_byte_is_an_error_not_a_shorter_recording() {
    let d = dir("flip");
    let path = d.join("rec.mcap");
    let sent = samples(3000, 17);
    let mut rec = TelemetryRecorder::create(&path, 2_000_000).unwrap();
    for (i, s) in sent.iter().enumerate() {
        rec.write_sample(s, i as u64 * 2_000_000).unwrap();
        // A chunk a second, as `pmc record` flushes: several chunks to land in.
        rec.flush_if_due(i as u64 * 2_000_000).unwrap();
    }
    rec.finish().unwrap();
    let good = std::fs::read(&path).unwrap();
    assert_eq!(read_recording(&path).unwrap().samples.len(), sent.len());
    // Bytes a tenth to nine tenths into the file: inside the chunks' compressed data, each
    // caught by zstd's frame check or the chunk's CRC. Before, the reader took the first such
    // error for a killed recorder's end and returned the samples before it.
    for tenth in 1..10 {
        let mut bytes = good.clone();
        let at = bytes.len() * tenth / 10;
        bytes[at] ^= 0xFF;
        let bad = d.join(format!("flipped-{tenth}.mcap"));
        std::fs::write(&bad, bytes).unwrap();
        match read_recording(&bad) {
            Err(e) => {
                let text = e.to_string();
                assert!(text.contains(&bad.display().to_string()), "{text}");
            }
            Ok(r) => panic!(
                "byte {at} flipped: read as a recording of {} samples (complete {})",
                r.samples.len(),
                r.complete
            ),
        }
    }
}
