//! The executor's reads of a v2 table, cycle and motion, allocate nothing: `setpoint_at`,
//! `command_at` and `path_terms_at` over many ticks, counted by a global allocator.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use pmc_table::{
    LookupTable, PathRecord, TableHeader, TableKind, TableMethod, TableRecord, decode, encode,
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

/// A v2 table of `kind`, 100 samples over 0.5 s: a cosine move at rest at both ends.
fn table(kind: TableKind) -> LookupTable {
    let (n, duration) = (100, 0.5);
    let intervals = if kind == TableKind::Motion { n - 1 } else { n };
    let h = duration / intervals as f64;
    let w = std::f64::consts::PI / duration;
    let (mut records, mut path) = (Vec::new(), Vec::new());
    for k in 0..n {
        let t = k as f64 * h;
        let s = 0.5 * (1.0 - (w * t).cos());
        let s_dot = 0.5 * w * (w * t).sin();
        records.push(TableRecord {
            t_s: t,
            psi: [s; 4],
            psi_dot: [s_dot; 4],
            tau_ff: [0.1 * s; 4],
        });
        path.push(PathRecord {
            s,
            s_dot,
            s_ddot: 0.5 * w * w * (w * t).cos(),
            dpsi_ds: [1.0; 4],
            a: [0.01; 4],
            b: [0.0; 4],
            c: [0.1 * s; 4],
        });
    }
    let header = TableHeader {
        method: TableMethod::None,
        model_hash: 1,
        frequency_hz: 1.0 / duration,
        cycle_time_s: duration,
        sample_period_s: h,
        table_id: 1,
    };
    let table = LookupTable::with_path(header, kind, records, path).unwrap();
    decode(&encode(&table)).unwrap()
}

#[test]
fn setpoint_command_and_path_terms_allocate_nothing() {
    let tables = [table(TableKind::Cycle), table(TableKind::Motion)];
    let mut sink = 0.0;
    let before = ALLOCATIONS.with(Cell::get);
    for table in &tables {
        for tick in 0..10_000u32 {
            let t = f64::from(tick) * 0.001;
            sink += table.setpoint_at(t).psi[0] + table.command_at(t, 0.001).tau_ff[1];
            let p = table.path_terms_at(t).unwrap_or_default();
            sink += p.s + p.s_dot + p.a[2] + p.b[3] + p.c[0];
        }
        for t in [-1.0, -1e-18, f64::NAN, f64::INFINITY, 1e12] {
            sink += table.command_at(t, 0.001).tau_ff[0];
            sink += table.path_terms_at(t).unwrap_or_default().s_ddot;
        }
    }
    let after = ALLOCATIONS.with(Cell::get);
    assert_eq!(after - before, 0, "a read allocated");
    assert!(sink.is_finite());
    // The counter does count: one boxed value is one allocation.
    let boxed = std::hint::black_box(Box::new(sink));
    assert_eq!(ALLOCATIONS.with(Cell::get) - after, 1);
    drop(boxed);
}
