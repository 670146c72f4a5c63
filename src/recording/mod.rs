//! MCAP recordings of the executor's telemetry (docs/recording.md).
//!
//! [`TelemetryRecorder`] writes one message per [`TelemetrySample`] on `/pmc/telemetry`
//! (message encoding `json`, schema encoding `jsonschema`, which Foxglove decodes and plots) and
//! optionally raw CAN frames on `/pmc/can`. It writes `FILE.part`, closes every chunk at least
//! once a second ([`FLUSH_INTERVAL_NS`]) and renames the file to `FILE` on [`finish`]
//! (summary, indexes, footer). [`read_recording`] reopens a finished or a crashed recording.
//!
//! [`finish`]: TelemetryRecorder::finish

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::McapError;
use serde_json::{Map, Number, Value};

use pmc_rt::TelemetrySample;

mod records;

/// Topic of the telemetry channel.
pub const TELEMETRY_TOPIC: &str = "/pmc/telemetry";
/// Topic of the raw CAN frame channel.
pub const CAN_TOPIC: &str = "/pmc/can";
/// Schema name of the telemetry channel.
pub const TELEMETRY_SCHEMA_NAME: &str = "pmc.TelemetrySample";
/// Schema name of the CAN channel.
pub const CAN_SCHEMA_NAME: &str = "pmc.CanFrame";
/// The MCAP profile field of pmc recordings (none of the well-known profiles applies).
pub const RECORDING_PROFILE: &str = "pmc";
/// Chunks are closed (and the file flushed) at least this often (ns of receive time).
pub const FLUSH_INTERVAL_NS: u64 = 1_000_000_000;
/// Suffix of the file being written.
pub const PART_SUFFIX: &str = ".part";

/// `[f64; 4]` fields of [`TelemetrySample`], in layout order.
const F64X4: [&str; 7] = [
    "psi_set_rad",
    "psi_dot_set_rad_s",
    "tau_ff_nm",
    "psi_actual_rad",
    "tau_actual_nm",
    "margin_nm",
    "peak_torque_nm",
];
/// `u64` counters after the arrays, in layout order.
const U64_COUNTERS: [&str; 7] = [
    "deadline_misses",
    "wake_latency_ns",
    "frames_sent",
    "frames_received",
    "can_errors",
    "bad_frames",
    "telemetry_dropped",
];

/// Error of the recorder and the reader; names the file.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// File system error.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// MCAP error.
    #[error("{path}: MCAP: {source}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The error.
        source: mcap::McapError,
    },
    /// A telemetry message that does not decode.
    #[error("{path}: message {index} on {TELEMETRY_TOPIC}: {reason}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// Index of the message on its channel.
        index: usize,
        /// What is wrong.
        reason: String,
    },
}

/// One raw CAN frame as recorded on `/pmc/can`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordedCanFrame {
    /// CAN identifier (11 or 29 bit).
    pub id: u32,
    /// Whether the identifier is extended (29 bit).
    pub extended: bool,
    /// Whether it is a CAN FD frame.
    pub fd: bool,
    /// Data length in bytes (0..=8, FD 0..=64); `data.len()`.
    pub len: u8,
    /// The data bytes.
    pub data: Vec<u8>,
    /// When the frame was sent or received (monotonic ns).
    pub timestamp_ns: u64,
}

/// What a recorder wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RecordingStats {
    /// Telemetry messages.
    pub samples: u64,
    /// CAN frame messages.
    pub can_frames: u64,
    /// Chunks closed by periodic flushes.
    pub flushes: u64,
}

/// Writes a recording: `FILE.part` while open, `FILE` after [`TelemetryRecorder::finish`].
pub struct TelemetryRecorder {
    writer: mcap::Writer<BufWriter<File>>,
    telemetry_channel: u16,
    can_channel: Option<u16>,
    telemetry_seq: u32,
    can_seq: u32,
    period_ns: u64,
    last_flush_ns: Option<u64>,
    /// Messages written since the last flush (they are not on disk yet).
    unflushed: bool,
    path: PathBuf,
    part: PathBuf,
    stats: RecordingStats,
}

impl std::fmt::Debug for TelemetryRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TelemetryRecorder")
            .field("path", &self.path)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

/// `FILE.part` for `FILE`.
pub fn part_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_os_string();
    s.push(PART_SUFFIX);
    PathBuf::from(s)
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> RecordingError + '_ {
    move |source| RecordingError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn mcap_err(path: &Path) -> impl FnOnce(mcap::McapError) -> RecordingError + '_ {
    move |source| RecordingError::Mcap {
        path: path.to_path_buf(),
        source,
    }
}

impl TelemetryRecorder {
    /// Creates `path.part` (truncating it) and writes the header, the schema and the
    /// telemetry channel. `period_ns` (the cell's `rt.period-us` in ns) turns a sample's tick
    /// into its publish time, `tick * period_ns`.
    pub fn create(path: &Path, period_ns: u64) -> Result<Self, RecordingError> {
        let part = part_path(path);
        let file = File::create(&part).map_err(io_err(&part))?;
        let mut writer = mcap::WriteOptions::new()
            .profile(RECORDING_PROFILE)
            .library(concat!("pmc ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .create(BufWriter::new(file))
            .map_err(mcap_err(&part))?;
        let schema = serde_json::to_vec(&telemetry_json_schema()).expect("a JSON value");
        let schema_id = writer
            .add_schema(TELEMETRY_SCHEMA_NAME, "jsonschema", &schema)
            .map_err(mcap_err(&part))?;
        let mut metadata = BTreeMap::new();
        metadata.insert("period_ns".to_string(), period_ns.to_string());
        metadata.insert(
            "telemetry_schema_version".to_string(),
            pmc_rt::TELEMETRY_SCHEMA_VERSION.to_string(),
        );
        let telemetry_channel = writer
            .add_channel(schema_id, TELEMETRY_TOPIC, "json", &metadata)
            .map_err(mcap_err(&part))?;
        Ok(Self {
            writer,
            telemetry_channel,
            can_channel: None,
            telemetry_seq: 0,
            can_seq: 0,
            period_ns,
            last_flush_ns: None,
            unflushed: false,
            path: path.to_path_buf(),
            part,
            stats: RecordingStats::default(),
        })
    }

    /// The file being written, `FILE.part`.
    pub fn part_path(&self) -> &Path {
        &self.part
    }

    /// What was written so far.
    pub fn stats(&self) -> RecordingStats {
        self.stats
    }

    /// Writes one sample received at `receive_ns` (monotonic): log time `receive_ns`, publish
    /// time `tick * period_ns`. Closes the chunk and flushes when [`FLUSH_INTERVAL_NS`] passed
    /// since the last flush.
    pub fn write_sample(
        &mut self,
        sample: &TelemetrySample,
        receive_ns: u64,
    ) -> Result<(), RecordingError> {
        let data = serde_json::to_vec(&sample_to_json(sample)).expect("a JSON value");
        let header = mcap::records::MessageHeader {
            channel_id: self.telemetry_channel,
            sequence: self.telemetry_seq,
            log_time: receive_ns,
            publish_time: sample.tick.saturating_mul(self.period_ns),
        };
        self.writer
            .write_to_known_channel(&header, &data)
            .map_err(mcap_err(&self.part))?;
        self.telemetry_seq = self.telemetry_seq.wrapping_add(1);
        self.stats.samples += 1;
        self.unflushed = true;
        self.flush_if_due(receive_ns)
    }

    /// Writes one raw CAN frame on `/pmc/can` (the channel is added with the first frame): log
    /// and publish time `frame.timestamp_ns`.
    pub fn write_can_frame(&mut self, frame: &RecordedCanFrame) -> Result<(), RecordingError> {
        let channel = match self.can_channel {
            Some(c) => c,
            None => {
                let schema = serde_json::to_vec(&can_json_schema()).expect("a JSON value");
                let schema_id = self
                    .writer
                    .add_schema(CAN_SCHEMA_NAME, "jsonschema", &schema)
                    .map_err(mcap_err(&self.part))?;
                let c = self
                    .writer
                    .add_channel(schema_id, CAN_TOPIC, "json", &BTreeMap::new())
                    .map_err(mcap_err(&self.part))?;
                self.can_channel = Some(c);
                c
            }
        };
        let data = serde_json::to_vec(&can_frame_to_json(frame)).expect("a JSON value");
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.can_seq,
            log_time: frame.timestamp_ns,
            publish_time: frame.timestamp_ns,
        };
        self.writer
            .write_to_known_channel(&header, &data)
            .map_err(mcap_err(&self.part))?;
        self.can_seq = self.can_seq.wrapping_add(1);
        self.stats.can_frames += 1;
        self.unflushed = true;
        self.flush_if_due(frame.timestamp_ns)
    }

    /// Closes the chunk and flushes it when messages were written since the last flush and
    /// [`FLUSH_INTERVAL_NS`] passed since that flush (or since the first message). Every write
    /// calls it; a recorder calls it while idle too, so that what it wrote before its source
    /// went quiet reaches the file within the interval, not only with the next message.
    pub fn flush_if_due(&mut self, now_ns: u64) -> Result<(), RecordingError> {
        if !self.unflushed {
            return Ok(());
        }
        match self.last_flush_ns {
            None => self.last_flush_ns = Some(now_ns),
            Some(last) if now_ns.saturating_sub(last) >= FLUSH_INTERVAL_NS => self.flush(now_ns)?,
            Some(_) => {}
        }
        Ok(())
    }

    /// Closes the current chunk and flushes it to the file: a recorder killed after this loses
    /// nothing written before.
    pub fn flush(&mut self, now_ns: u64) -> Result<(), RecordingError> {
        self.writer.flush().map_err(mcap_err(&self.part))?;
        self.last_flush_ns = Some(now_ns);
        self.unflushed = false;
        self.stats.flushes += 1;
        Ok(())
    }

    /// Writes the last chunk, the summary (schemas, channels, statistics, chunk indexes), the
    /// footer and the end magic, syncs the file and renames `FILE.part` to `FILE`.
    pub fn finish(mut self) -> Result<RecordingStats, RecordingError> {
        self.writer.finish().map_err(mcap_err(&self.part))?;
        let file = self
            .writer
            .into_inner()
            .into_inner()
            .map_err(|e| RecordingError::Io {
                path: self.part.clone(),
                source: e.into_error(),
            })?;
        file.sync_all().map_err(io_err(&self.part))?;
        drop(file);
        std::fs::rename(&self.part, &self.path).map_err(io_err(&self.path))?;
        Ok(self.stats)
    }
}

fn f64_json(v: f64) -> Value {
    match Number::from_f64(v) {
        Some(n) => Value::Number(n),
        None if v.is_nan() => Value::String("NaN".into()),
        None if v > 0.0 => Value::String("Infinity".into()),
        None => Value::String("-Infinity".into()),
    }
}

fn json_f64(v: &Value) -> Option<f64> {
    match v {
        Value::Number(n) => n.as_f64(),
        Value::String(s) => match s.as_str() {
            "NaN" => Some(f64::NAN),
            "Infinity" => Some(f64::INFINITY),
            "-Infinity" => Some(f64::NEG_INFINITY),
            _ => None,
        },
        _ => None,
    }
}

fn f64x4(a: &[f64; 4]) -> Value {
    Value::Array(a.iter().map(|&v| f64_json(v)).collect())
}

fn u8s(a: &[u8]) -> Value {
    Value::Array(a.iter().map(|&v| Value::from(v)).collect())
}

/// The JSON object of one sample: every field of [`TelemetrySample`] under its Rust name,
/// integers as JSON integers, `f64` as the shortest decimal that reads back to the same bits
/// (non-finite values as the strings `"NaN"`, `"Infinity"`, `"-Infinity"`), arrays as arrays.
pub fn sample_to_json(s: &TelemetrySample) -> Value {
    let mut m = Map::new();
    m.insert("schema_version".into(), s.schema_version.into());
    m.insert("flags".into(), s.flags.into());
    m.insert("tick".into(), s.tick.into());
    m.insert("table_id".into(), s.table_id.into());
    m.insert("table_cycle".into(), s.table_cycle.into());
    m.insert("t_cycle_s".into(), f64_json(s.t_cycle_s));
    let arrays = [
        &s.psi_set_rad,
        &s.psi_dot_set_rad_s,
        &s.tau_ff_nm,
        &s.psi_actual_rad,
        &s.tau_actual_nm,
        &s.margin_nm,
        &s.peak_torque_nm,
    ];
    for (name, a) in F64X4.iter().zip(arrays) {
        m.insert((*name).into(), f64x4(a));
    }
    let counters = [
        s.deadline_misses,
        s.wake_latency_ns,
        s.frames_sent,
        s.frames_received,
        s.can_errors,
        s.bad_frames,
        s.telemetry_dropped,
    ];
    for (name, v) in U64_COUNTERS.iter().zip(counters) {
        m.insert((*name).into(), v.into());
    }
    m.insert("drive_state".into(), u8s(&s.drive_state));
    m.insert("tpdo_missing".into(), u8s(&s.tpdo_missing));
    m.insert("method".into(), s.method.into());
    m.insert("path_state".into(), s.path_state.into());
    m.insert("table_kind".into(), s.table_kind.into());
    m.insert("reserved".into(), u8s(&s.reserved));
    m.insert("frequency_hz".into(), f64_json(s.frequency_hz));
    m.insert("speed_rate".into(), f64_json(s.speed_rate));
    m.insert("speed_override".into(), f64_json(s.speed_override));
    m.insert("path_s".into(), f64_json(s.path_s));
    Value::Object(m)
}

/// The telemetry schema version whose samples had no path state, table kind, speed rate,
/// override or path parameter (and 7 reserved bytes); [`sample_from_json`] still reads them.
const TELEMETRY_SCHEMA_V1: u32 = 1;

/// Reads back what [`sample_to_json`] wrote, bit for bit.
///
/// A sample of schema version 1 (recordings made before schema 2)
/// reads too, keeping its `schema_version`: its 7 reserved bytes are dropped and the fields it
/// did not have take the values of a cell that knew no override: `path_state` 0 (on
/// schedule), `table_kind` 0 (cycle), `speed_rate` 1, `speed_override` 1, `path_s` 0
/// (docs/recording.md).
pub fn sample_from_json(v: &Value) -> Result<TelemetrySample, String> {
    let m = v.as_object().ok_or("not a JSON object")?;
    let get = |k: &str| m.get(k).ok_or_else(|| format!("no field {k}"));
    let u64f = |k: &str| -> Result<u64, String> {
        get(k)?
            .as_u64()
            .ok_or_else(|| format!("{k}: not an unsigned integer"))
    };
    let u32f = |k: &str| -> Result<u32, String> {
        u32::try_from(u64f(k)?).map_err(|_| format!("{k}: out of range"))
    };
    let f64f = |k: &str| -> Result<f64, String> {
        json_f64(get(k)?).ok_or_else(|| format!("{k}: not a number"))
    };
    let f64a = |k: &str| -> Result<[f64; 4], String> {
        let a = get(k)?
            .as_array()
            .ok_or_else(|| format!("{k}: not an array"))?;
        if a.len() != 4 {
            return Err(format!("{k}: {} values, not 4", a.len()));
        }
        let mut out = [0.0; 4];
        for (o, v) in out.iter_mut().zip(a) {
            *o = json_f64(v).ok_or_else(|| format!("{k}: not a number"))?;
        }
        Ok(out)
    };
    fn u8a<const N: usize>(k: &str, v: Option<&Value>) -> Result<[u8; N], String> {
        let a = v
            .and_then(Value::as_array)
            .ok_or_else(|| format!("{k}: missing or not an array"))?;
        if a.len() != N {
            return Err(format!("{k}: {} values, not {N}", a.len()));
        }
        let mut out = [0u8; N];
        for (o, v) in out.iter_mut().zip(a) {
            *o = v
                .as_u64()
                .and_then(|x| u8::try_from(x).ok())
                .ok_or_else(|| format!("{k}: not a byte"))?;
        }
        Ok(out)
    }
    let schema_version = u32f("schema_version")?;
    let u8f = |k: &str| -> Result<u8, String> {
        u8::try_from(u64f(k)?).map_err(|_| format!("{k}: out of range"))
    };
    let (path_state, table_kind, reserved, speed_rate, speed_override, path_s) =
        if schema_version == TELEMETRY_SCHEMA_V1 {
            u8a::<7>("reserved", m.get("reserved"))?;
            (0, 0, [0; 5], 1.0, 1.0, 0.0)
        } else {
            (
                u8f("path_state")?,
                u8f("table_kind")?,
                u8a("reserved", m.get("reserved"))?,
                f64f("speed_rate")?,
                f64f("speed_override")?,
                f64f("path_s")?,
            )
        };
    Ok(TelemetrySample {
        schema_version,
        flags: u32f("flags")?,
        tick: u64f("tick")?,
        table_id: u64f("table_id")?,
        table_cycle: u64f("table_cycle")?,
        t_cycle_s: f64f("t_cycle_s")?,
        psi_set_rad: f64a(F64X4[0])?,
        psi_dot_set_rad_s: f64a(F64X4[1])?,
        tau_ff_nm: f64a(F64X4[2])?,
        psi_actual_rad: f64a(F64X4[3])?,
        tau_actual_nm: f64a(F64X4[4])?,
        margin_nm: f64a(F64X4[5])?,
        peak_torque_nm: f64a(F64X4[6])?,
        deadline_misses: u64f(U64_COUNTERS[0])?,
        wake_latency_ns: u64f(U64_COUNTERS[1])?,
        frames_sent: u64f(U64_COUNTERS[2])?,
        frames_received: u64f(U64_COUNTERS[3])?,
        can_errors: u64f(U64_COUNTERS[4])?,
        bad_frames: u64f(U64_COUNTERS[5])?,
        telemetry_dropped: u64f(U64_COUNTERS[6])?,
        drive_state: u8a("drive_state", m.get("drive_state"))?,
        tpdo_missing: u8a("tpdo_missing", m.get("tpdo_missing"))?,
        method: u8f("method")?,
        path_state,
        table_kind,
        reserved,
        frequency_hz: f64f("frequency_hz")?,
        speed_rate,
        speed_override,
        path_s,
    })
}

fn can_frame_to_json(f: &RecordedCanFrame) -> Value {
    serde_json::json!({
        "id": f.id,
        "extended": f.extended,
        "fd": f.fd,
        "len": f.len,
        "data": f.data,
        "timestamp_ns": f.timestamp_ns,
    })
}

fn can_frame_from_json(v: &Value) -> Option<RecordedCanFrame> {
    let data: Vec<u8> = v
        .get("data")?
        .as_array()?
        .iter()
        .map(|b| b.as_u64().and_then(|x| u8::try_from(x).ok()))
        .collect::<Option<_>>()?;
    Some(RecordedCanFrame {
        id: u32::try_from(v.get("id")?.as_u64()?).ok()?,
        extended: v.get("extended")?.as_bool()?,
        fd: v.get("fd")?.as_bool()?,
        len: u8::try_from(v.get("len")?.as_u64()?).ok()?,
        data,
        timestamp_ns: v.get("timestamp_ns")?.as_u64()?,
    })
}

fn number_or_string() -> Value {
    serde_json::json!({"type": ["number", "string"], "description": "a number; non-finite values as \"NaN\", \"Infinity\", \"-Infinity\""})
}

/// The JSON Schema (draft 2020-12) of the telemetry messages, stored in the file.
pub fn telemetry_json_schema() -> Value {
    let int = |d: &str| serde_json::json!({"type": "integer", "minimum": 0, "description": d});
    let f4 = |d: &str| {
        serde_json::json!({"type": "array", "items": number_or_string(), "minItems": 4,
            "maxItems": 4, "description": format!("{d}; motors psi_1L, psi_1R, psi_2L, psi_2R")})
    };
    let bytes = |n: usize, d: &str| {
        serde_json::json!({"type": "array", "items": {"type": "integer", "minimum": 0,
            "maximum": 255}, "minItems": n, "maxItems": n, "description": d})
    };
    let mut p = Map::new();
    p.insert(
        "schema_version".into(),
        int("TELEMETRY_SCHEMA_VERSION of the executor"),
    );
    p.insert("flags".into(), int("bit flags (docs/rt.md, Telemetry)"));
    p.insert("tick".into(), int("executor tick (deadline index)"));
    p.insert("table_id".into(), int("id of the table in use, 0 none"));
    p.insert("table_cycle".into(), int("cycles of the table completed"));
    p.insert("t_cycle_s".into(), number_or_string());
    let descr = [
        "commanded motor angles (rad)",
        "commanded motor speeds (rad/s)",
        "feed-forward torques sent (N m)",
        "drive-reported positions (rad)",
        "drive-reported torques (N m)",
        "margin to the peak torque, peak - |tau_actual| (N m)",
        "peak torque limits (N m)",
    ];
    for (name, d) in F64X4.iter().zip(descr) {
        p.insert((*name).into(), f4(d));
    }
    for name in U64_COUNTERS {
        p.insert(name.into(), int(name));
    }
    p.insert("drive_state".into(), bytes(4, "CiA 402 state per drive"));
    p.insert(
        "tpdo_missing".into(),
        bytes(4, "consecutive missing TPDOs per drive"),
    );
    p.insert("method".into(), int("method code of the table"));
    p.insert(
        "path_state".into(),
        int(
            "where the playback is along the path: 0 on schedule, 1 stopping, 2 stopped on \
             path, 3 resuming, 4 stop at cycle end, 5 motion done, 6 override ramp",
        ),
    );
    p.insert(
        "table_kind".into(),
        int("kind of the table in use: 0 cycle, 1 one-shot motion"),
    );
    p.insert("reserved".into(), bytes(5, "padding, zero"));
    p.insert("frequency_hz".into(), number_or_string());
    let described = |d: &str| {
        let mut v = number_or_string();
        v["description"] =
            Value::String(format!("{d}; {}", v["description"].as_str().unwrap_or("")));
        v
    };
    p.insert(
        "speed_rate".into(),
        described("rate of table time against real time: 1 on schedule, 0 stopped on the path"),
    );
    p.insert(
        "speed_override".into(),
        described("speed override K the operator set (pmc ctl override K), 1 unless set"),
    );
    p.insert(
        "path_s".into(),
        described("path parameter s of this tick's setpoint (0 for a v1 table)"),
    );
    let required: Vec<Value> = p.keys().map(|k| Value::String(k.clone())).collect();
    serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": TELEMETRY_SCHEMA_NAME,
        "description": "one executor cycle (src/ipc/telemetry.rs, docs/ipc.md)",
        "type": "object",
        "properties": Value::Object(p),
        "required": required,
    })
}

/// The JSON Schema of the CAN frame messages.
pub fn can_json_schema() -> Value {
    serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": CAN_SCHEMA_NAME,
        "type": "object",
        "properties": {
            "id": {"type": "integer", "minimum": 0, "description": "CAN identifier"},
            "extended": {"type": "boolean", "description": "29-bit identifier"},
            "fd": {"type": "boolean", "description": "CAN FD frame"},
            "len": {"type": "integer", "minimum": 0, "maximum": 64},
            "data": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255}},
            "timestamp_ns": {"type": "integer", "minimum": 0, "description": "monotonic ns"}
        },
        "required": ["id", "extended", "fd", "len", "data", "timestamp_ns"],
    })
}

/// A recording read back.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Recording {
    /// The telemetry samples, in file order.
    pub samples: Vec<TelemetrySample>,
    /// Each sample's log time (monotonic receive time, ns).
    pub log_times_ns: Vec<u64>,
    /// The raw CAN frames, if any.
    pub can_frames: Vec<RecordedCanFrame>,
    /// The period from the channel's metadata (ns), if present.
    pub period_ns: Option<u64>,
    /// Whether the file ended properly (summary, footer, end magic); false for the `.part` of
    /// a killed recorder, whose complete chunks were read.
    pub complete: bool,
}

/// Reopens a recording (finished, or the `.part` a killed recorder left: every complete chunk
/// is read, the record the file ends in is ignored and `complete` is false). Only a file that
/// ends in the middle of a record is read as a killed recorder's: a chunk that fails its CRC or
/// its decompression, or uses a compression pmc is not built with (lz4), is an error naming
/// the file, wherever it lies, never a recording cut short there.
pub fn read_recording(path: &Path) -> Result<Recording, RecordingError> {
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    let complete = records::for_each_record(path, &bytes, false, |_| Ok(())).is_ok();
    let mut rec = Recording {
        complete,
        ..Recording::default()
    };
    let mut channels: BTreeMap<u16, mcap::records::Channel> = BTreeMap::new();
    let walk = records::for_each_record(path, &bytes, true, |record| {
        match record {
            mcap::records::Record::Channel(c) => {
                channels.insert(c.id, c);
            }
            mcap::records::Record::Message { header, data } => {
                let channel = channels.get(&header.channel_id).ok_or_else(|| {
                    mcap_err(path)(McapError::UnknownChannel(
                        header.sequence,
                        header.channel_id,
                    ))
                })?;
                read_message(path, &mut rec, channel, header.log_time, &data)?;
            }
            _ => {}
        }
        Ok(())
    });
    match walk {
        // A killed recorder's file ends inside a record, or in the chunk it was writing, whose
        // length is still the writer's placeholder (u64::MAX, mcap 0.26 `write_placeholder_header`):
        // what came before is the recording. Everything else (a chunk's CRC or decompression
        // failed, lz4) is an error.
        Err(RecordingError::Mcap {
            source:
                McapError::UnexpectedEof
                | McapError::RecordTooLarge {
                    opcode: mcap::records::op::CHUNK,
                    len: u64::MAX,
                },
            ..
        }) if !complete => Ok(rec),
        Err(e) => Err(e),
        Ok(()) => Ok(rec),
    }
}

/// One message of `channel`: a telemetry sample (decoded, or the error naming its index) or a
/// CAN frame; other topics are skipped.
fn read_message(
    path: &Path,
    rec: &mut Recording,
    channel: &mcap::records::Channel,
    log_time: u64,
    data: &[u8],
) -> Result<(), RecordingError> {
    match channel.topic.as_str() {
        TELEMETRY_TOPIC => {
            if rec.period_ns.is_none() {
                rec.period_ns = channel
                    .metadata
                    .get("period_ns")
                    .and_then(|p| p.parse().ok());
            }
            let index = rec.samples.len();
            let decode = |reason: String| RecordingError::Decode {
                path: path.to_path_buf(),
                index,
                reason,
            };
            let v: Value = serde_json::from_slice(data).map_err(|e| decode(e.to_string()))?;
            rec.samples.push(sample_from_json(&v).map_err(decode)?);
            rec.log_times_ns.push(log_time);
        }
        CAN_TOPIC => {
            if let Some(f) = serde_json::from_slice(data)
                .ok()
                .as_ref()
                .and_then(can_frame_from_json)
            {
                rec.can_frames.push(f);
            }
        }
        _ => {}
    }
    Ok(())
}

/// Tick gaps of a sample sequence: the samples missing between consecutive ticks (a tick not
/// greater than the one before, an executor restart, counts nothing).
pub fn missed_ticks(samples: &[TelemetrySample]) -> u64 {
    samples
        .windows(2)
        .map(|w| w[1].tick.saturating_sub(w[0].tick).saturating_sub(1))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> TelemetrySample {
        TelemetrySample {
            schema_version: pmc_rt::TELEMETRY_SCHEMA_VERSION,
            tick: 42,
            path_state: 3,
            table_kind: 1,
            reserved: [0, 0, 0, 0, 9],
            frequency_hz: 1.0,
            speed_rate: 0.25,
            speed_override: 0.5,
            path_s: 0.125,
            ..TelemetrySample::default()
        }
    }

    #[test]
    fn a_schema_2_sample_round_trips_with_its_new_fields() {
        let s = sample();
        assert_eq!(sample_from_json(&sample_to_json(&s)), Ok(s));
        let mut v = sample_to_json(&s);
        v.as_object_mut().unwrap().remove("speed_override");
        assert_eq!(
            sample_from_json(&v),
            Err("no field speed_override".to_string())
        );
    }

    #[test]
    fn a_schema_1_sample_reads_with_the_new_fields_at_their_defaults() {
        // What a schema 1 recorder wrote: no new fields, 7 reserved bytes.
        let mut v = sample_to_json(&sample());
        let m = v.as_object_mut().unwrap();
        for k in [
            "path_state",
            "table_kind",
            "speed_rate",
            "speed_override",
            "path_s",
        ] {
            m.remove(k);
        }
        m.insert("schema_version".into(), 1.into());
        m.insert("reserved".into(), u8s(&[0; 7]));
        let s = sample_from_json(&v).unwrap();
        assert_eq!(s.schema_version, 1);
        assert_eq!((s.tick, s.frequency_hz), (42, 1.0));
        assert_eq!((s.path_state, s.table_kind, s.reserved), (0, 0, [0; 5]));
        assert_eq!((s.speed_rate, s.speed_override, s.path_s), (1.0, 1.0, 0.0));
        // Its reserved bytes are still checked.
        v["reserved"] = u8s(&[0; 5]);
        assert_eq!(
            sample_from_json(&v),
            Err("reserved: 5 values, not 7".to_string())
        );
    }

    #[test]
    fn the_stored_schema_lists_every_field() {
        let schema = telemetry_json_schema();
        let props = schema["properties"].as_object().unwrap();
        let fields = sample_to_json(&sample());
        let mut keys: Vec<&String> = fields.as_object().unwrap().keys().collect();
        let mut names: Vec<&String> = props.keys().collect();
        keys.sort();
        names.sort();
        assert_eq!(names, keys);
        assert_eq!(schema["required"].as_array().unwrap().len(), keys.len());
        assert_eq!(props["reserved"]["minItems"], 5);
    }
}
