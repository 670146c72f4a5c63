//! `.pmct` files on disk: written from a real plan, read back, corrupted, and the executor's
//! read proven allocation-free.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};

use peppermill::{
    LookupTable, Method, PlanRequest, PmcConfig, TABLE_CRC_LEN, TABLE_HEADER_LEN,
    TABLE_RECORD_LEN_V2, TableDecodeError, TableReadError, TableWriteError, encode, plan_adept,
    read_file, table_from_plan, write_file,
};

thread_local! {
    /// Allocations made by the current thread; tests run in parallel, each counts its own.
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count_allocation() {
    // try_with: the allocator can run while the thread's locals are being torn down.
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
}

/// The system allocator, counting allocations per thread.
struct Counting;

// SAFETY: every method forwards to `System` with the caller's arguments unchanged, so the
// `GlobalAlloc` contract holds exactly as it does for `System`; the counter touches no memory
// the allocator hands out.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_allocation();
        // SAFETY: the caller upholds `alloc`'s contract (non-zero size), forwarded as is.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count_allocation();
        // SAFETY: as for `alloc`.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_allocation();
        // SAFETY: `ptr` came from this allocator, i.e. from `System`, with `layout`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from this allocator, i.e. from `System`, with `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// A fresh directory under the system's temp dir, removed with everything in it on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        let dir = std::env::temp_dir().join(format!("pmct-{name}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        Self(dir)
    }

    fn path(&self, file: &str) -> PathBuf {
        self.0.join(file)
    }

    fn entries(&self) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(&self.0)
            .expect("read temp dir")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn config() -> PmcConfig {
    PmcConfig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("rt-config/pmc.toml"))
        .expect("rt-config/pmc.toml loads")
}

/// The Adept cycle at `freq_hz`, heuristic, as a table for a 2 ms executor.
fn real_table(freq_hz: f64) -> LookupTable {
    let cfg = config();
    let req = PlanRequest {
        freq_hz,
        method: Method::Heuristic,
        samples: 600,
    };
    let plan = plan_adept(&cfg, req).expect("plans");
    table_from_plan(&plan, &cfg.robot, 0.002, 0x5eed).expect("tabulates")
}

#[test]
fn a_planned_table_survives_the_file_round_trip() {
    let dir = TempDir::new("round-trip");
    let table = real_table(3.0);
    let path = dir.path("adept-3hz.pmct");
    write_file(&path, &table).unwrap();
    assert_eq!(
        dir.entries(),
        ["adept-3hz.pmct"],
        "no temporary file is left"
    );
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(bytes, encode(&table));
    assert_eq!(
        bytes.len(),
        TABLE_HEADER_LEN + 167 * TABLE_RECORD_LEN_V2 + TABLE_CRC_LEN
    );
    assert_eq!(read_file(&path).unwrap(), table);
}

#[test]
fn writing_replaces_the_old_table_whole() {
    let dir = TempDir::new("replace");
    let path = dir.path("t.pmct");
    let (a, b) = (real_table(1.0), real_table(3.0).with_table_id(2));
    write_file(&path, &a).unwrap();
    write_file(&path, &b).unwrap();
    assert_eq!(read_file(&path).unwrap(), b);
    assert_eq!(dir.entries(), ["t.pmct"]);
}

#[test]
fn a_failed_write_names_the_file_and_leaves_nothing() {
    let dir = TempDir::new("fail");
    let path = dir.path("missing-dir/t.pmct");
    let e = write_file(&path, &real_table(3.0)).unwrap_err();
    assert!(matches!(e, TableWriteError::Io { .. }));
    assert!(
        e.to_string()
            .starts_with(&format!("{}: cannot ", path.display())),
        "{e}"
    );
    assert!(!path.exists());
    assert!(dir.entries().is_empty());
}

#[test]
fn read_errors_name_the_file_field_and_value() {
    let dir = TempDir::new("errors");
    let missing = dir.path("nope.pmct");
    let e = read_file(&missing).unwrap_err();
    assert!(matches!(e, TableReadError::Io { .. }));
    assert!(
        e.to_string()
            .starts_with(&format!("{}: cannot read: ", missing.display()))
    );

    // A NaN torque with a valid CRC: only the content check can catch it.
    let mut bytes = encode(&real_table(3.0));
    // The planner writes format v2: 256-byte records, tau_ff where v1 has it.
    let off = TABLE_HEADER_LEN + 17 * TABLE_RECORD_LEN_V2 + 8 + 24 * 2 + 16;
    bytes[off..off + 8].copy_from_slice(&f64::NAN.to_le_bytes());
    let body = bytes.len() - TABLE_CRC_LEN;
    let crc = crc32fast::hash(&bytes[..body]);
    bytes[body..].copy_from_slice(&crc.to_le_bytes());
    let path = dir.path("table.pmct");
    std::fs::write(&path, &bytes).unwrap();
    let e = read_file(&path).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "{}: sample 17, motor 2 (psi_2L), tau_ff = NaN is not finite",
            path.display()
        )
    );

    // One flipped bit without a new CRC.
    bytes[off] ^= 0x01;
    std::fs::write(&path, &bytes).unwrap();
    match read_file(&path).unwrap_err() {
        TableReadError::Decode {
            path: p,
            source: TableDecodeError::Crc { .. },
        } => assert_eq!(p, path),
        e => panic!("expected a CRC error, got {e}"),
    }

    // Cut short.
    std::fs::write(&path, &bytes[..1000]).unwrap();
    let e = read_file(&path).unwrap_err();
    assert!(matches!(
        e,
        TableReadError::Decode {
            source: TableDecodeError::LengthMismatch { len: 1000, .. },
            ..
        }
    ));

    // Not a table at all.
    let toml =
        "[geometry]\n# r: length of each arm (m).\narm-length-m = 0.25\nforearm-length-m = 0.45\n";
    std::fs::write(&path, toml).unwrap();
    let e = read_file(&path).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "{}: magic = \"[geo\" is not \"PMCT\": not a .pmct lookup table",
            path.display()
        )
    );
    std::fs::write(&path, &toml[..20]).unwrap();
    let e = read_file(&path).unwrap_err();
    assert!(matches!(
        e,
        TableReadError::Decode {
            source: TableDecodeError::TooShort { len: 20 },
            ..
        }
    ));
}

#[test]
fn the_summary_reads_back_from_a_file() {
    let dir = TempDir::new("summary");
    let path = dir.path("t.pmct");
    let table = real_table(3.0);
    write_file(&path, &table).unwrap();
    let summary = read_file(&path).unwrap().summary();
    let stored_crc = {
        let bytes = std::fs::read(&path).unwrap();
        let tail: [u8; 4] = bytes[bytes.len() - 4..].try_into().unwrap();
        u32::from_le_bytes(tail)
    };
    assert_eq!(summary.crc, stored_crc);
    assert_eq!(summary.sample_count, 167);
    assert_eq!(summary.model_hash, config().robot.model_hash());
    let text = summary.to_string();
    assert!(text.contains("method         heuristic\n"), "{text}");
    assert!(text.contains("frequency      3 Hz\n"), "{text}");
    assert!(
        text.contains(&format!("CRC-32         {stored_crc:#010x}\n")),
        "{text}"
    );
}

#[test]
fn setpoint_at_and_command_at_allocate_nothing() {
    let table = real_table(3.0);
    let cycle = table.header().cycle_time_s;
    let mut sink = 0.0;
    let before = ALLOCATIONS.with(Cell::get);
    // Ten seconds of 2 ms executor ticks past many cycle boundaries, and some odd times.
    for tick in 0..10_000u32 {
        let sp = table.setpoint_at(f64::from(tick) * 0.002);
        sink += sp.psi[0] + sp.psi_dot[1] + sp.tau_ff[2];
        // What the executor sends: the feed-forward of the period's middle.
        sink += table.command_at(f64::from(tick) * 0.002, 0.002).tau_ff[3];
    }
    for t in [-cycle, -1e-18, f64::NAN, f64::INFINITY, 1e12] {
        sink += table.setpoint_at(t).psi[3] + table.command_at(t, 0.002).tau_ff[0];
    }
    let after = ALLOCATIONS.with(Cell::get);
    assert_eq!(after - before, 0, "setpoint_at or command_at allocated");
    assert!(sink.is_finite());
    // The counter does count: one boxed value is one allocation.
    let boxed = std::hint::black_box(Box::new(sink));
    assert_eq!(ALLOCATIONS.with(Cell::get) - after, 1);
    drop(boxed);
}
