//! The `.pmct` reader on any bytes: `decode` never panics, and a table it accepts is canonical
//! (`encode(decode(b)) == b`), holds only finite values within the format's limit on the uniform
//! grid, interpolates to finite setpoints, and goes through the executor's cell checks without
//! a panic; for a format v2 table also its path data (finite, interpolating to finite terms) and
//! its kind (a motion holds its last sample past its end). Each input is decoded twice: as it
//! is, and with its length field and CRC made to match, at the record length of the version it
//! claims (so mutations reach the content checks behind the CRC, v1 and v2 alike).

#![no_main]

use std::path::Path;
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use pmc_config::CellConfig;
use pmc_table::{
    TABLE_CRC_LEN, TABLE_HEADER_LEN, TABLE_RECORD_LEN, TABLE_RECORD_LEN_V2, TABLE_VALUE_LIMIT,
    TableKind, decode, encode, validate_for_cell,
};

const CELL: &str = include_str!("../../rt-config/cell.toml");

fn cell() -> &'static CellConfig {
    static CELL_CONFIG: OnceLock<CellConfig> = OnceLock::new();
    CELL_CONFIG.get_or_init(|| CellConfig::parse(CELL, Path::new("cell.toml")).unwrap())
}

/// `bytes` with the sample count set to what its length holds (whole records only) and the CRC
/// recomputed.
fn resealed(bytes: &[u8]) -> Option<Vec<u8>> {
    if bytes.len() < TABLE_HEADER_LEN + TABLE_CRC_LEN {
        return None;
    }
    let record_len = match u16::from_le_bytes([bytes[4], bytes[5]]) {
        2 => TABLE_RECORD_LEN_V2,
        _ => TABLE_RECORD_LEN,
    };
    let records = (bytes.len() - TABLE_HEADER_LEN - TABLE_CRC_LEN) / record_len;
    let mut b = bytes[..TABLE_HEADER_LEN + records * record_len].to_vec();
    b[48..52].copy_from_slice(&(records as u32).to_le_bytes());
    let crc = crc32fast::hash(&b);
    b.extend_from_slice(&crc.to_le_bytes());
    Some(b)
}

fn check(bytes: &[u8]) {
    let Ok(table) = decode(bytes) else {
        return;
    };
    assert_eq!(encode(&table), bytes, "an accepted table is canonical");
    let h = table.header();
    assert!(h.cycle_time_s.is_finite() && h.cycle_time_s > 0.0);
    assert!(h.sample_period_s.is_finite() && h.sample_period_s > 0.0);
    assert!(table.sample_count() >= 2);
    let mut previous = f64::NEG_INFINITY;
    for r in table.records() {
        assert!(r.t_s.is_finite() && r.t_s > previous, "times increase");
        previous = r.t_s;
        for v in r.psi.iter().chain(&r.psi_dot).chain(&r.tau_ff) {
            assert!(v.is_finite() && v.abs() <= TABLE_VALUE_LIMIT, "{v}");
        }
    }
    for k in 0..8 {
        let t = h.cycle_time_s * (k as f64 / 3.0 - 0.5);
        let sp = table.setpoint_at(t);
        let values = sp.psi.iter().chain(&sp.psi_dot).chain(&sp.tau_ff);
        assert!(
            values.clone().all(|v| v.is_finite()),
            "setpoint at {t}: {sp:?}"
        );
    }
    if let Some(path) = table.path() {
        assert_eq!(path.len(), table.sample_count());
        for p in path {
            let scalars = [p.s, p.s_dot, p.s_ddot];
            let motors = p.dpsi_ds.iter().chain(&p.a).chain(&p.b).chain(&p.c);
            for v in scalars.iter().chain(motors) {
                assert!(v.is_finite() && v.abs() <= TABLE_VALUE_LIMIT, "{v}");
            }
        }
        for k in 0..8 {
            let t = h.cycle_time_s * (k as f64 / 3.0 - 0.5);
            let p = table
                .path_terms_at(t)
                .expect("a table with path data has terms");
            let scalars = [p.s, p.s_dot, p.s_ddot];
            let motors = p.a.iter().chain(&p.b).chain(&p.c);
            assert!(
                scalars.iter().chain(motors).all(|v| v.is_finite()),
                "path terms at {t}: {p:?}"
            );
        }
    }
    if table.kind() == TableKind::Motion {
        let last = table.records()[table.sample_count() - 1];
        let after = table.setpoint_at(2.0 * h.cycle_time_s);
        assert_eq!(
            after.psi, last.psi,
            "a motion holds its last sample past its end"
        );
    }
    let _ = validate_for_cell(&table, cell(), h.model_hash);
}

fuzz_target!(|bytes: &[u8]| {
    check(bytes);
    if let Some(b) = resealed(bytes) {
        check(&b);
    }
});
