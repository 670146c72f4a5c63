//! `.pmct` files' bytes to and from a [`LookupTable`]: [`encode`] and [`decode`], on pmc-proto's
//! allocation-free layout (`pmc_proto::table`), which this module only collects into memory.

use pmc_proto::table::{
    TABLE_HEADER_LEN, TableDecodeError, TableView, encoded_table_len, encoded_table_len_v2,
    header_bytes, header_bytes_v2, record_bytes, record_bytes_v2,
};

use crate::lookup::LookupTable;

/// The bytes of `table`, [`LookupTable::encoded_len`] of them: format v1 for a table without
/// path data, v2 for one with.
pub fn encode(table: &LookupTable) -> Vec<u8> {
    let mut out = Vec::with_capacity(table.encoded_len());
    out.extend_from_slice(&header_of(table));
    for_each_record(table, |bytes| out.extend_from_slice(bytes));
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// The header bytes of `table`, v1 or v2.
fn header_of(table: &LookupTable) -> [u8; TABLE_HEADER_LEN] {
    let (header, n) = (table.header(), table.sample_count());
    match table.path() {
        None => header_bytes(header, n),
        Some(_) => header_bytes_v2(header, table.kind(), n),
    }
}

/// Hands `sink` every record of `table` as [`encode`] lays them out, v1 or v2.
fn for_each_record(table: &LookupTable, mut sink: impl FnMut(&[u8])) {
    match table.path() {
        None => table.records().iter().for_each(|r| sink(&record_bytes(r))),
        Some(path) => {
            for (r, p) in table.records().iter().zip(path) {
                sink(&record_bytes_v2(r, p));
            }
        }
    }
}

/// The table in `bytes`, v1 or v2: [`TableView::parse`] checks everything docs/table-format.md
/// requires (framing, CRC, codes, every rule of [`LookupTable::new`] or
/// [`LookupTable::with_path`]), then the records are collected. Never panics, whatever the
/// bytes; allocates only after every check passed, so at most as much as the input's size.
pub fn decode(bytes: &[u8]) -> Result<LookupTable, TableDecodeError> {
    let view = TableView::parse(bytes)?;
    Ok(LookupTable::checked(
        *view.header(),
        view.kind(),
        view.records().collect(),
        view.path_records().collect(),
    ))
}

impl LookupTable {
    /// Bytes of this table's encoding: `encoded_table_len(N)` for v1,
    /// `encoded_table_len_v2(N)` for v2.
    pub fn encoded_len(&self) -> usize {
        match self.path() {
            None => encoded_table_len(self.sample_count()),
            Some(_) => encoded_table_len_v2(self.sample_count()),
        }
    }

    /// The CRC-32 that [`encode`] appends to this table (what `pmc table inspect` shows).
    pub fn crc(&self) -> u32 {
        let mut hasher = crc32fast::Hasher::new();
        hasher.update(&header_of(self));
        for_each_record(self, |bytes| hasher.update(bytes));
        hasher.finalize()
    }

    /// A table id from the content and the time of creation: the seconds since the Unix epoch
    /// in the high 32 bits (modulo 2^32, so it wraps in 2106), the CRC-32 of the encoded
    /// records (v1 or v2, as [`encode`] writes them) in the low 32. The clock is the caller's:
    /// this module reads none.
    pub fn derive_table_id(&self, created_unix_s: u64) -> u64 {
        let mut hasher = crc32fast::Hasher::new();
        for_each_record(self, |bytes| hasher.update(bytes));
        (created_unix_s << 32) | u64::from(hasher.finalize())
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;
    use crate::lookup::tests::{synthetic, synthetic_motion, synthetic_v2};
    use pmc_proto::table::*;

    /// `table` packed by hand, field by field at the offsets of docs/table-format.md, without
    /// the codec: what a reader in another language would expect.
    fn packed_by_hand(table: &LookupTable) -> Vec<u8> {
        let h = table.header();
        let v2 = table.path().is_some();
        let mut b = Vec::new();
        b.extend_from_slice(b"PMCT");
        b.extend_from_slice(&(if v2 { 2u16 } else { 1u16 }).to_le_bytes());
        b.extend_from_slice(&64u16.to_le_bytes());
        b.extend_from_slice(&4u16.to_le_bytes());
        b.push(h.method.code());
        b.push(if v2 { table.kind().code() } else { 0 });
        b.extend_from_slice(&0u32.to_le_bytes());
        b.extend_from_slice(&h.model_hash.to_le_bytes());
        for v in [h.frequency_hz, h.cycle_time_s, h.sample_period_s] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b.extend_from_slice(&(table.sample_count() as u32).to_le_bytes());
        b.extend_from_slice(&(if v2 { 256u32 } else { 104u32 }).to_le_bytes());
        b.extend_from_slice(&h.table_id.to_le_bytes());
        assert_eq!(b.len(), 64);
        for (k, r) in table.records().iter().enumerate() {
            let start = b.len();
            b.extend_from_slice(&r.t_s.to_le_bytes());
            for j in 0..4 {
                for v in [r.psi[j], r.psi_dot[j], r.tau_ff[j]] {
                    b.extend_from_slice(&v.to_le_bytes());
                }
            }
            assert_eq!(b.len() - start, 104);
            if let Some(path) = table.path() {
                let p = &path[k];
                for v in [p.s, p.s_dot, p.s_ddot] {
                    b.extend_from_slice(&v.to_le_bytes());
                }
                for j in 0..4 {
                    for v in [p.dpsi_ds[j], p.a[j], p.b[j], p.c[j]] {
                        b.extend_from_slice(&v.to_le_bytes());
                    }
                }
                assert_eq!(b.len() - start, 256);
            }
        }
        let crc = crc32fast::hash(&b);
        b.extend_from_slice(&crc.to_le_bytes());
        b
    }

    #[test]
    fn encode_writes_exactly_the_documented_bytes_in_both_versions() {
        for table in [
            synthetic(3, 0.5),
            synthetic(20, 1.0),
            synthetic_v2(3, 0.5),
            synthetic_motion(3, 0.5),
            synthetic_motion(17, 2.0),
        ] {
            let bytes = encode(&table);
            assert_eq!(bytes, packed_by_hand(&table), "{:?}", table.kind());
            assert_eq!(bytes.len(), table.encoded_len());
            assert_eq!(table.crc(), crc32fast::hash(&bytes[..bytes.len() - 4]));
        }
    }

    #[test]
    fn layout_v2_matches_the_documented_offsets() {
        let table = synthetic_motion(3, 0.5);
        let b = encode(&table);
        assert_eq!(b.len(), 64 + 3 * 256 + 4);
        assert_eq!(TABLE_RECORD_LEN_V2, 256);
        assert_eq!(encoded_table_len_v2(3), b.len());
        let u16_at = |o: usize| u16::from_le_bytes([b[o], b[o + 1]]);
        let u32_at = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().unwrap());
        let f64_at = |o: usize| f64::from_le_bytes(b[o..o + 8].try_into().unwrap());
        assert_eq!(&b[0..4], b"PMCT");
        assert_eq!(u16_at(4), 2);
        assert_eq!(u16_at(6), 64);
        assert_eq!(u16_at(8), 4);
        assert_eq!(b[10], 0);
        assert_eq!(b[11], 1, "kind motion");
        assert_eq!(u32_at(12), 0);
        assert_eq!(f64_at(32), 0.5);
        assert_eq!(f64_at(40), 0.25);
        assert_eq!(u32_at(48), 3);
        assert_eq!(u32_at(52), 256);
        let (r, p) = (&table.records()[1], &table.path().unwrap()[1]);
        let rec = 64 + 256;
        assert_eq!(f64_at(rec), r.t_s);
        for j in 0..4 {
            assert_eq!(f64_at(rec + 8 + 24 * j), r.psi[j]);
            assert_eq!(f64_at(rec + 16 + 24 * j), r.psi_dot[j]);
            assert_eq!(f64_at(rec + 24 + 24 * j), r.tau_ff[j]);
        }
        assert_eq!(f64_at(rec + 104), p.s);
        assert_eq!(f64_at(rec + 112), p.s_dot);
        assert_eq!(f64_at(rec + 120), p.s_ddot);
        for j in 0..4 {
            assert_eq!(f64_at(rec + 128 + 32 * j), p.dpsi_ds[j]);
            assert_eq!(f64_at(rec + 136 + 32 * j), p.a[j]);
            assert_eq!(f64_at(rec + 144 + 32 * j), p.b[j]);
            assert_eq!(f64_at(rec + 152 + 32 * j), p.c[j]);
        }
        // The last sample of a motion is at T.
        assert_eq!(f64_at(64 + 2 * 256), 0.5);
        let cycle = encode(&synthetic_v2(3, 0.5));
        assert_eq!((u16_at(4), cycle[11]), (2, 0));
    }

    #[test]
    fn v1_and_v2_tables_decode_to_what_was_encoded() {
        for table in [
            synthetic(7, 0.5),
            synthetic_v2(7, 0.5),
            synthetic_motion(7, 0.5),
        ] {
            let bytes = encode(&table);
            let back = decode(&bytes).unwrap();
            assert_eq!(back, table);
            assert_eq!(back.format_version(), table.format_version());
            assert_eq!(back.kind(), table.kind());
            assert_eq!(encode(&back), bytes);
            let view = TableView::parse(&bytes).unwrap();
            assert_eq!(view.version(), table.format_version());
            assert_eq!(view.kind(), table.kind());
            assert_eq!(view.sample_count(), 7);
            assert_eq!(
                view.path_records().len(),
                table.path().map_or(0, <[_]>::len)
            );
        }
    }

    #[test]
    fn every_single_byte_corruption_of_a_v2_table_is_detected() {
        let bytes = encode(&synthetic_motion(3, 0.5));
        for i in 0..bytes.len() {
            for mask in [0x01, 0x10, 0x80, 0xff] {
                let mut b = bytes.clone();
                b[i] ^= mask;
                assert!(decode(&b).is_err(), "byte {i} ^ {mask:#04x} went unnoticed");
            }
        }
        for len in 0..bytes.len() {
            assert!(decode(&bytes[..len]).is_err(), "length {len}");
        }
    }

    #[test]
    fn v2_header_and_path_errors_are_named() {
        let good = encode(&synthetic_motion(11, 1.0));
        let edit = |off: usize, bytes: &[u8]| {
            let mut b = good.clone();
            b[off..off + bytes.len()].copy_from_slice(bytes);
            reseal(&mut b);
            decode(&b).unwrap_err()
        };
        let e = edit(11, &[2]);
        assert_eq!(e, TableDecodeError::UnknownKind { code: 2 });
        assert_eq!(
            e.to_string(),
            "kind = 2 (offset 11) is not a table kind code (0 cycle, 1 motion)"
        );
        assert_eq!(
            edit(12, &[1, 0, 0, 0]),
            TableDecodeError::Flags {
                flags: 1,
                version: 2
            }
        );
        assert_eq!(
            edit(52, &104u32.to_le_bytes()),
            TableDecodeError::RecordLength {
                found: 104,
                expected: 256,
                version: 2
            }
        );
        // A v2 table relabelled v1: too long for its 104-byte records.
        let mut b = good.clone();
        b[4] = 1;
        b[52..56].copy_from_slice(&104u32.to_le_bytes());
        reseal(&mut b);
        assert!(matches!(
            decode(&b),
            Err(TableDecodeError::LengthMismatch { .. })
        ));
        // The motion read as a cycle: 11 samples over 1 s are not 11 periods of 0.1 s.
        let e = edit(11, &[0]);
        assert!(matches!(
            e,
            TableDecodeError::Invalid(TableValidateError::PeriodMismatch { count: 11, .. })
        ));
        // A NaN in motor 2's a at sample 5.
        let off = TABLE_HEADER_LEN + 5 * TABLE_RECORD_LEN_V2 + 128 + 32 * 2 + 8;
        let e = edit(off, &f64::NAN.to_le_bytes());
        assert_eq!(
            e.to_string(),
            "sample 5, motor 2 (psi_2L), path field a = NaN is not finite"
        );
        let off = TABLE_HEADER_LEN + 4 * TABLE_RECORD_LEN_V2 + 112;
        let e = edit(off, &f64::INFINITY.to_le_bytes());
        assert_eq!(
            e.to_string(),
            "sample 4, path field s_dot = inf is not finite"
        );
        // Not at rest at the start: motor 3's psi_dot at sample 0.
        let off = TABLE_HEADER_LEN + 16 + 24 * 3;
        let e = edit(off, &0.5f64.to_le_bytes());
        assert!(matches!(
            e,
            TableDecodeError::Invalid(TableValidateError::NotAtRest {
                sample: 0,
                motor: Some(3),
                field: "psi_dot",
                value: 0.5
            })
        ));
        // Nor at the end: s_dot of sample 10.
        let off = TABLE_HEADER_LEN + 10 * TABLE_RECORD_LEN_V2 + 112;
        let e = edit(off, &0.5f64.to_le_bytes());
        assert!(matches!(
            e,
            TableDecodeError::Invalid(TableValidateError::NotAtRest {
                sample: 10,
                motor: None,
                field: "s_dot",
                ..
            })
        ));
    }

    #[test]
    fn the_table_id_of_a_v2_table_covers_its_path_data() {
        let table = synthetic_v2(8, 0.5);
        let bytes = encode(&table);
        let id = table.derive_table_id(7);
        let records = &bytes[TABLE_HEADER_LEN..bytes.len() - TABLE_CRC_LEN];
        assert_eq!(id, (7 << 32) | u64::from(crc32fast::hash(records)));
        let v1 = synthetic(8, 0.5);
        let v1_bytes = encode(&v1);
        let v1_records = &v1_bytes[TABLE_HEADER_LEN..v1_bytes.len() - TABLE_CRC_LEN];
        assert_eq!(
            v1.derive_table_id(7),
            (7 << 32) | u64::from(crc32fast::hash(v1_records))
        );
    }

    /// Rewrites the CRC after a deliberate edit, so the edit reaches the later checks.
    fn reseal(bytes: &mut [u8]) {
        let n = bytes.len() - TABLE_CRC_LEN;
        let crc = crc32fast::hash(&bytes[..n]);
        bytes[n..].copy_from_slice(&crc.to_le_bytes());
    }

    #[test]
    fn layout_matches_the_documented_offsets() {
        let table = synthetic(3, 0.5);
        let b = encode(&table);
        assert_eq!(b.len(), 64 + 3 * 104 + 4);
        assert_eq!(TABLE_RECORD_LEN, 104);
        let u16_at = |o: usize| u16::from_le_bytes([b[o], b[o + 1]]);
        let u32_at = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().unwrap());
        let u64_at = |o: usize| u64::from_le_bytes(b[o..o + 8].try_into().unwrap());
        let f64_at = |o: usize| f64::from_bits(u64_at(o));
        let h = table.header();
        assert_eq!(&b[0..4], b"PMCT");
        assert_eq!(u16_at(4), 1);
        assert_eq!(u16_at(6), 64);
        assert_eq!(u16_at(8), 4);
        assert_eq!(b[10], 1);
        assert_eq!(b[11], 0);
        assert_eq!(u32_at(12), 0);
        assert_eq!(u64_at(16), h.model_hash);
        assert_eq!(f64_at(24), h.frequency_hz);
        assert_eq!(f64_at(32), h.cycle_time_s);
        assert_eq!(f64_at(40), h.sample_period_s);
        assert_eq!(u32_at(48), 3);
        assert_eq!(u32_at(52), 104);
        assert_eq!(u64_at(56), h.table_id);
        let r = &table.records()[2];
        let rec = 64 + 2 * 104;
        assert_eq!(f64_at(rec), r.t_s);
        for j in 0..4 {
            assert_eq!(f64_at(rec + 8 + 24 * j), r.psi[j]);
            assert_eq!(f64_at(rec + 16 + 24 * j), r.psi_dot[j]);
            assert_eq!(f64_at(rec + 24 + 24 * j), r.tau_ff[j]);
        }
        let end = b.len() - 4;
        assert_eq!(u32_at(end), crc32fast::hash(&b[..end]));
        assert_eq!(u32_at(end), table.crc());
    }

    #[test]
    fn every_single_byte_corruption_is_detected() {
        let bytes = encode(&synthetic(3, 0.5));
        for i in 0..bytes.len() {
            for mask in 1..=255u8 {
                let mut b = bytes.clone();
                b[i] ^= mask;
                assert!(decode(&b).is_err(), "byte {i} ^ {mask:#04x} went unnoticed");
            }
        }
    }

    #[test]
    fn every_truncation_and_extension_is_an_error() {
        let bytes = encode(&synthetic(5, 0.5));
        for len in 0..bytes.len() {
            assert!(decode(&bytes[..len]).is_err(), "length {len}");
        }
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(matches!(
            decode(&longer),
            Err(TableDecodeError::LengthMismatch { .. })
        ));
        let e = decode(&bytes[..bytes.len() - 1]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "587 bytes, but the header's sample count = 5 makes 588 bytes: the table is \
             truncated or has trailing bytes"
        );
    }

    #[test]
    fn a_resealed_nan_is_rejected_naming_sample_motor_and_field() {
        let mut bytes = encode(&synthetic(20, 1.0));
        let (sample, motor) = (17, 2);
        let off = TABLE_HEADER_LEN + sample * TABLE_RECORD_LEN + 24 + 24 * motor;
        bytes[off..off + 8].copy_from_slice(&f64::NAN.to_le_bytes());
        reseal(&mut bytes);
        let e = decode(&bytes).unwrap_err();
        // NaN != NaN, so match rather than compare.
        assert!(matches!(
            e,
            TableDecodeError::Invalid(TableValidateError::NotFinite {
                sample: 17,
                motor: 2,
                field: "tau_ff",
                value,
            }) if value.is_nan()
        ));
        assert_eq!(
            e.to_string(),
            "sample 17, motor 2 (psi_2L), tau_ff = NaN is not finite"
        );
        // psi of motor 0 at sample 0: the first value after t.
        let mut bytes = encode(&synthetic(20, 1.0));
        bytes[72..80].copy_from_slice(&f64::NEG_INFINITY.to_le_bytes());
        reseal(&mut bytes);
        let e = decode(&bytes).unwrap_err();
        assert_eq!(
            e.to_string(),
            "sample 0, motor 0 (psi_1L), psi = -inf is not finite"
        );
    }

    #[test]
    fn wrong_magic_version_and_header_fields_are_named() {
        let good = encode(&synthetic(4, 0.5));
        let edit = |off: usize, bytes: &[u8], seal: bool| {
            let mut b = good.clone();
            b[off..off + bytes.len()].copy_from_slice(bytes);
            if seal {
                reseal(&mut b);
            }
            decode(&b).unwrap_err()
        };
        for seal in [false, true] {
            let e = edit(0, b"PMCX", seal);
            assert_eq!(
                e.to_string(),
                "magic = \"PMCX\" is not \"PMCT\": not a .pmct lookup table"
            );
            let e = edit(4, &3u16.to_le_bytes(), seal);
            assert_eq!(e, TableDecodeError::UnsupportedVersion { found: 3 });
            assert_eq!(
                e.to_string(),
                "format version = 3 is not supported: this reader knows versions 1 and 2"
            );
            // A v1 file relabelled v2: its records are too short for v2.
            let e = edit(4, &2u16.to_le_bytes(), seal);
            assert_eq!(
                e,
                TableDecodeError::RecordLength {
                    found: 104,
                    expected: 256,
                    version: 2
                }
            );
            let e = edit(6, &72u16.to_le_bytes(), seal);
            assert_eq!(
                e,
                TableDecodeError::HeaderLength {
                    found: 72,
                    version: 1
                }
            );
            let e = edit(8, &3u16.to_le_bytes(), seal);
            assert_eq!(e, TableDecodeError::MotorCount { found: 3 });
            let e = edit(52, &80u32.to_le_bytes(), seal);
            assert_eq!(
                e,
                TableDecodeError::RecordLength {
                    found: 80,
                    expected: 104,
                    version: 1
                }
            );
            assert_eq!(
                e.to_string(),
                "record length = 80 bytes, but 4 motors make 104-byte records in format version 1"
            );
        }
        assert!(matches!(
            edit(10, &[9], false),
            TableDecodeError::Crc { .. }
        ));
        assert_eq!(
            edit(10, &[9], true),
            TableDecodeError::UnknownMethod { code: 9 }
        );
        assert_eq!(
            edit(11, &[1], true),
            TableDecodeError::Reserved { value: 1 }
        );
        assert_eq!(
            edit(12, &[0, 1, 0, 0], true),
            TableDecodeError::Flags {
                flags: 0x100,
                version: 1
            }
        );
        let e = edit(24, &2.5f64.to_le_bytes(), true);
        assert!(matches!(
            e,
            TableDecodeError::Invalid(TableValidateError::FrequencyMismatch { .. })
        ));
        let e = edit(40, &0.1f64.to_le_bytes(), true);
        assert!(matches!(
            e,
            TableDecodeError::Invalid(TableValidateError::PeriodMismatch { .. })
        ));
        // Sample 2 a copy of sample 1: each record is intact, the time stands still.
        let mut b = good.clone();
        let r1 = TABLE_HEADER_LEN + TABLE_RECORD_LEN;
        b.copy_within(r1..r1 + TABLE_RECORD_LEN, r1 + TABLE_RECORD_LEN);
        reseal(&mut b);
        assert!(matches!(
            decode(&b),
            Err(TableDecodeError::Invalid(
                TableValidateError::TimeNotIncreasing { sample: 2, .. }
            ))
        ));
    }

    #[test]
    fn a_resealed_sample_count_of_zero_or_one_is_rejected() {
        for n in [0u32, 1] {
            let mut b = encode(&synthetic(2, 0.5));
            b.truncate(TABLE_HEADER_LEN + n as usize * TABLE_RECORD_LEN);
            b[48..52].copy_from_slice(&n.to_le_bytes());
            b.extend_from_slice(&[0; 4]);
            reseal(&mut b);
            assert!(matches!(
                decode(&b),
                Err(TableDecodeError::Invalid(
                    TableValidateError::SampleCount { .. }
                ))
            ));
        }
    }

    #[test]
    fn the_table_id_is_time_over_content() {
        let table = synthetic(8, 0.5);
        let id = table.derive_table_id(1_700_000_000);
        assert_eq!(id >> 32, 1_700_000_000);
        // The id is not part of what it is derived from.
        assert_eq!(
            table
                .clone()
                .with_table_id(id)
                .derive_table_id(1_700_000_000),
            id
        );
        assert_ne!(synthetic(9, 0.5).derive_table_id(1_700_000_000), id);
    }

    /// Any value a table may hold: ordinary magnitudes, the limits, zeros of both signs and
    /// subnormals, whose bits must all survive.
    fn finite() -> impl Strategy<Value = f64> {
        use pmc_proto::table::TABLE_VALUE_LIMIT as L;
        prop_oneof![
            -1e3..1e3f64,
            -L..=L,
            Just(L),
            Just(-L),
            Just(-0.0),
            prop::num::f64::SUBNORMAL | prop::num::f64::ZERO,
        ]
    }

    fn motor_vector() -> impl Strategy<Value = [f64; 4]> {
        prop::array::uniform4(finite())
    }

    prop_compose! {
        fn any_table()(
            n in 2usize..40,
            cycle_time_s in 1e-3..1e3f64,
            method in prop::sample::select(TableMethod::ALL.to_vec()),
            model_hash in any::<u64>(),
            table_id in any::<u64>(),
        )(
            values in prop::collection::vec((motor_vector(), motor_vector(), motor_vector()), n),
            n in Just(n), cycle_time_s in Just(cycle_time_s), method in Just(method),
            model_hash in Just(model_hash), table_id in Just(table_id),
        ) -> LookupTable {
            let period = cycle_time_s / n as f64;
            let records = values
                .into_iter()
                .enumerate()
                .map(|(k, (psi, psi_dot, tau_ff))| TableRecord {
                    t_s: k as f64 * period, psi, psi_dot, tau_ff,
                })
                .collect();
            let header = TableHeader {
                method,
                model_hash,
                frequency_hz: 1.0 / cycle_time_s,
                cycle_time_s,
                sample_period_s: period,
                table_id,
            };
            LookupTable::new(header, records).expect("generated tables are valid")
        }
    }

    prop_compose! {
        fn any_table_v2()(
            motion in any::<bool>(),
            n in 2usize..30,
            cycle_time_s in 1e-3..1e3f64,
            method in prop::sample::select(TableMethod::ALL.to_vec()),
            table_id in any::<u64>(),
        )(
            values in prop::collection::vec((motor_vector(), motor_vector(), motor_vector()), n),
            path in prop::collection::vec(
                (finite(), finite(), finite(), [motor_vector(), motor_vector(), motor_vector(), motor_vector()]),
                n,
            ),
            motion in Just(motion), n in Just(n), cycle_time_s in Just(cycle_time_s),
            method in Just(method), table_id in Just(table_id),
        ) -> LookupTable {
            let (kind, intervals) = if motion {
                (TableKind::Motion, n - 1)
            } else {
                (TableKind::Cycle, n)
            };
            let period = cycle_time_s / intervals as f64;
            let mut records: Vec<TableRecord> = values
                .into_iter()
                .enumerate()
                .map(|(k, (psi, psi_dot, tau_ff))| TableRecord {
                    t_s: k as f64 * period, psi, psi_dot, tau_ff,
                })
                .collect();
            let mut path: Vec<PathRecord> = path
                .into_iter()
                .map(|(s, s_dot, s_ddot, [dpsi_ds, a, b, c])| PathRecord {
                    s, s_dot, s_ddot, dpsi_ds, a, b, c,
                })
                .collect();
            if motion {
                for k in [0, n - 1] {
                    records[k].psi_dot = [0.0; 4];
                    path[k].s_dot = 0.0;
                }
            }
            let header = TableHeader {
                method,
                model_hash: 0x5eed,
                frequency_hz: 1.0 / cycle_time_s,
                cycle_time_s,
                sample_period_s: period,
                table_id,
            };
            LookupTable::with_path(header, kind, records, path).expect("generated tables are valid")
        }
    }

    proptest! {
        #[test]
        fn encode_decode_round_trips_v2_bit_for_bit(table in any_table_v2()) {
            let bytes = encode(&table);
            prop_assert_eq!(bytes.len(), encoded_table_len_v2(table.sample_count()));
            let back = decode(&bytes).unwrap();
            prop_assert_eq!(&back, &table);
            prop_assert_eq!(encode(&back), bytes);
        }

        #[test]
        fn reads_of_any_v2_table_are_finite(table in any_table_v2(), t in any::<f64>()) {
            let sp = table.command_at(t, 0.002);
            prop_assert!(sp.psi.iter().chain(&sp.psi_dot).chain(&sp.tau_ff).all(|v| v.is_finite()));
            let p = table.path_terms_at(t).unwrap();
            let motors = p.a.iter().chain(&p.b).chain(&p.c);
            prop_assert!(motors.chain([&p.s, &p.s_dot, &p.s_ddot]).all(|v| v.is_finite()));
        }

        #[test]
        fn decode_never_panics_on_a_v2_table_with_junk(
            table in any_table_v2(),
            edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
            seal in any::<bool>(),
        ) {
            let mut bytes = encode(&table);
            for (i, v) in edits {
                let i = i.index(bytes.len());
                bytes[i] = v;
            }
            if seal {
                reseal(&mut bytes);
            }
            let _ = decode(&bytes);
        }

        #[test]
        fn encode_decode_round_trips_bit_for_bit(table in any_table()) {
            let bytes = encode(&table);
            prop_assert_eq!(bytes.len(), encoded_table_len(table.sample_count()));
            let back = decode(&bytes).unwrap();
            prop_assert_eq!(&back, &table);
            prop_assert_eq!(encode(&back), bytes);
        }

        #[test]
        fn setpoint_is_finite_for_any_table_and_time(table in any_table(), t in any::<f64>()) {
            let sp = table.setpoint_at(t);
            prop_assert!(sp.psi.iter().chain(&sp.psi_dot).chain(&sp.tau_ff).all(|v| v.is_finite()));
        }

        #[test]
        fn decode_never_panics_on_any_bytes(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
            let _ = decode(&bytes);
        }

        #[test]
        fn decode_never_panics_on_a_valid_header_with_junk(
            table in any_table(),
            edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
            seal in any::<bool>(),
        ) {
            let mut bytes = encode(&table);
            for (i, v) in edits {
                let i = i.index(bytes.len());
                bytes[i] = v;
            }
            if seal {
                reseal(&mut bytes);
            }
            let _ = decode(&bytes);
        }
    }
}
