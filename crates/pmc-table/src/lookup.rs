//! The lookup table in memory: a header, its kind, its records and (format v2) their path
//! data, valid by construction, and the executor's O(1) interpolating reads (the rules and the
//! spline are pmc-proto's `table`).

use pmc_proto::table::{
    PathRecord, PathTerms, Setpoint, TABLE_FORMAT_VERSION, TABLE_FORMAT_VERSION_2, TableHeader,
    TableKind, TableRecord, TableValidateError, validate, validate_v2,
};

/// A cycle of setpoints, or a one-shot motion, sampled uniformly; valid by construction (every
/// constructor checks the rules of docs/table-format.md), which is what lets
/// [`LookupTable::setpoint_at`] index without checks that could fail.
///
/// A table made by [`LookupTable::new`] is a v1 table: a [`TableKind::Cycle`] without path
/// data. [`LookupTable::with_path`] makes a v2 table of either kind, with one [`PathRecord`]
/// per sample; [`crate::encode`] writes the version the table is.
#[derive(Debug, Clone, PartialEq)]
pub struct LookupTable {
    header: TableHeader,
    kind: TableKind,
    records: Vec<TableRecord>,
    /// One per record in a v2 table, empty in a v1 table.
    path: Vec<PathRecord>,
}

impl LookupTable {
    /// A v1 table (a cycle, no path data) of `header` and `records`, after checking every rule:
    /// positive finite header quantities within the format's range, `frequency * T = 1`, 2 to
    /// [`TABLE_MAX_SAMPLES`] records, `period * N = T`, every value finite and within
    /// [`TABLE_VALUE_LIMIT`], times increasing and on the grid `k * period`.
    ///
    /// [`TABLE_MAX_SAMPLES`]: pmc_proto::table::TABLE_MAX_SAMPLES
    /// [`TABLE_VALUE_LIMIT`]: pmc_proto::table::TABLE_VALUE_LIMIT
    pub fn new(header: TableHeader, records: Vec<TableRecord>) -> Result<Self, TableValidateError> {
        validate(&header, records.iter().copied())?;
        Ok(Self::checked(header, TableKind::Cycle, records, Vec::new()))
    }

    /// A v2 table of `header`, `kind`, `records` and one `path` record per record, after
    /// checking the rules of [`validate_v2`]: those of [`LookupTable::new`], except that a
    /// [`TableKind::Motion`]'s last sample is at `T` (`period * (N - 1) = T`); every path value
    /// finite and within the limit; a motion's first and last samples at rest.
    pub fn with_path(
        header: TableHeader,
        kind: TableKind,
        records: Vec<TableRecord>,
        path: Vec<PathRecord>,
    ) -> Result<Self, TableValidateError> {
        validate_v2(&header, kind, records.iter().copied(), path.iter().copied())?;
        Ok(Self::checked(header, kind, records, path))
    }

    /// A table that already passed [`validate`] (`path` empty, `kind` a cycle) or
    /// [`validate_v2`] with `header` (by `pmc_proto::table::TableView::parse`).
    pub(crate) fn checked(
        header: TableHeader,
        kind: TableKind,
        records: Vec<TableRecord>,
        path: Vec<PathRecord>,
    ) -> Self {
        Self {
            header,
            kind,
            records,
            path,
        }
    }

    /// The header.
    pub fn header(&self) -> &TableHeader {
        &self.header
    }

    /// A cycle (repeats) or a motion (played once).
    pub fn kind(&self) -> TableKind {
        self.kind
    }

    /// The records, `N` of them, `t_s` from 0 to `T - T / N` (a cycle) or to `T` (a motion).
    pub fn records(&self) -> &[TableRecord] {
        &self.records
    }

    /// The path data, one per record, of a v2 table; `None` for a v1 table.
    pub fn path(&self) -> Option<&[PathRecord]> {
        if self.path.is_empty() {
            None
        } else {
            Some(&self.path)
        }
    }

    /// The format version [`crate::encode`] writes: 2 with path data, 1 without.
    pub fn format_version(&self) -> u16 {
        if self.path.is_empty() {
            TABLE_FORMAT_VERSION
        } else {
            TABLE_FORMAT_VERSION_2
        }
    }

    /// `N`, the number of samples (at least 2).
    pub fn sample_count(&self) -> usize {
        self.records.len()
    }

    /// The same table under another identifier.
    pub fn with_table_id(mut self, table_id: u64) -> Self {
        self.header.table_id = table_id;
        self
    }

    /// The setpoint at table time `t_s`, for the executor's cycle:
    /// [`pmc_proto::table::setpoint_at_kind`] on this table's records (a cycle wraps `t_s`, a
    /// motion clamps it to `[0, T]`; always finite, O(1), no allocation, no panic).
    pub fn setpoint_at(&self, t_s: f64) -> Setpoint {
        pmc_proto::table::setpoint_at_kind(&self.header, self.kind, &self.records, t_s)
    }

    /// What the executor sends at table time `t_s` with SYNC period `period_s`: the position of
    /// `t_s`, the feed-forward of the period's middle ([`pmc_proto::table::command_at_kind`]).
    pub fn command_at(&self, t_s: f64, period_s: f64) -> Setpoint {
        pmc_proto::table::command_at_kind(&self.header, self.kind, &self.records, t_s, period_s)
    }

    /// The path data at table time `t_s` ([`pmc_proto::table::path_terms_at`]), `None` for a
    /// table without path data. O(1), no allocation, no panic.
    pub fn path_terms_at(&self, t_s: f64) -> Option<PathTerms> {
        let path = self.path()?;
        let (header, records) = (&self.header, &self.records);
        let terms = pmc_proto::table::path_terms_at(header, self.kind, records, path, t_s);
        Some(terms)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use pmc_proto::table::{TABLE_MOTORS, TableMethod};

    /// The setpoint's three vectors, for comparing setpoints with records.
    fn values(sp: &Setpoint) -> [[f64; 4]; 3] {
        [sp.psi, sp.psi_dot, sp.tau_ff]
    }

    /// The interpolated terms of a path record, as [`PathTerms`].
    fn terms(p: &PathRecord) -> PathTerms {
        PathTerms {
            s: p.s,
            s_dot: p.s_dot,
            s_ddot: p.s_ddot,
            a: p.a,
            b: p.b,
            c: p.c,
        }
    }

    /// A valid synthetic table of `n` samples over `cycle_time_s`, smooth periodic values.
    pub(crate) fn synthetic(n: usize, cycle_time_s: f64) -> LookupTable {
        let period = cycle_time_s / n as f64;
        let w = 2.0 * std::f64::consts::PI / cycle_time_s;
        let records = (0..n)
            .map(|k| {
                let t = k as f64 * period;
                let m = |j: usize| j as f64 + 1.0;
                TableRecord {
                    t_s: t,
                    psi: std::array::from_fn(|j| m(j) * (w * t).sin()),
                    psi_dot: std::array::from_fn(|j| m(j) * w * (w * t).cos()),
                    tau_ff: std::array::from_fn(|j| 0.1 * m(j) * (w * t).cos()),
                }
            })
            .collect();
        let header = TableHeader {
            method: TableMethod::Heuristic,
            model_hash: 0x0123_4567_89ab_cdef,
            frequency_hz: 1.0 / cycle_time_s,
            cycle_time_s,
            sample_period_s: period,
            table_id: 42,
        };
        LookupTable::new(header, records).expect("synthetic table is valid")
    }

    /// Path dynamics of the synthetic tables, smooth in `s`: per motor `a, b, c`.
    fn coefficients(s: f64, j: usize) -> (f64, f64, f64) {
        let m = j as f64 + 1.0;
        (
            0.01 * m * (1.0 + s),
            -0.002 * m * s.cos(),
            0.3 * m + 0.1 * s.sin(),
        )
    }

    /// `synthetic(n, cycle_time_s)` as a v2 cycle: `s = t / T` (one leg), so `s_dot = 1 / T`,
    /// `s_ddot = 0`, `dpsi_ds = psi_dot T`, and `tau_ff = a s_ddot + b s_dot^2 + c`.
    pub(crate) fn synthetic_v2(n: usize, cycle_time_s: f64) -> LookupTable {
        let v1 = synthetic(n, cycle_time_s);
        let s_dot = 1.0 / cycle_time_s;
        let (mut records, mut path) = (Vec::new(), Vec::new());
        for r in v1.records() {
            let s = r.t_s / cycle_time_s;
            let abc: [(f64, f64, f64); 4] = std::array::from_fn(|j| coefficients(s, j));
            path.push(PathRecord {
                s,
                s_dot,
                s_ddot: 0.0,
                dpsi_ds: r.psi_dot.map(|v| v * cycle_time_s),
                a: abc.map(|c| c.0),
                b: abc.map(|c| c.1),
                c: abc.map(|c| c.2),
            });
            let tau_ff = abc.map(|(_, b, c)| b * s_dot * s_dot + c);
            records.push(TableRecord { tau_ff, ..*r });
        }
        LookupTable::with_path(*v1.header(), TableKind::Cycle, records, path)
            .expect("synthetic v2 cycle is valid")
    }

    /// A motion of `n` samples over `duration_s`, from rest to rest: `s = 3u^2 - 2u^3`,
    /// `u = t / T`, motor `j` from `j` rad to `j + (j + 1)` rad along `psi = j + (j + 1) s`.
    pub(crate) fn synthetic_motion(n: usize, duration_s: f64) -> LookupTable {
        let period = duration_s / (n - 1) as f64;
        let (mut records, mut path) = (Vec::new(), Vec::new());
        for k in 0..n {
            let t_s = k as f64 * period;
            let u = t_s / duration_s;
            let s = u * u * (3.0 - 2.0 * u);
            let s_dot = 6.0 * u * (1.0 - u) / duration_s;
            let s_ddot = (6.0 - 12.0 * u) / (duration_s * duration_s);
            let dpsi_ds: [f64; 4] = std::array::from_fn(|j| j as f64 + 1.0);
            let abc: [(f64, f64, f64); 4] = std::array::from_fn(|j| coefficients(s, j));
            records.push(TableRecord {
                t_s,
                psi: std::array::from_fn(|j| j as f64 + dpsi_ds[j] * s),
                psi_dot: dpsi_ds.map(|d| d * s_dot),
                tau_ff: abc.map(|(a, b, c)| a * s_ddot + b * s_dot * s_dot + c),
            });
            path.push(PathRecord {
                s,
                s_dot,
                s_ddot,
                dpsi_ds,
                a: abc.map(|c| c.0),
                b: abc.map(|c| c.1),
                c: abc.map(|c| c.2),
            });
        }
        let header = TableHeader {
            method: TableMethod::None,
            model_hash: 0x0123_4567_89ab_cdef,
            frequency_hz: 1.0 / duration_s,
            cycle_time_s: duration_s,
            sample_period_s: period,
            table_id: 43,
        };
        LookupTable::with_path(header, TableKind::Motion, records, path)
            .expect("synthetic motion is valid")
    }

    #[test]
    fn hermite_error_is_fourth_order_on_a_sine() {
        // synthetic(): psi_j = a sin(w t), a = j + 1. Cubic Hermite errors: value
        // h^4 / 384 max|f|, derivative (sqrt 3 / 216) h^3 max|f|; linear h^2 / 8 max|f''|.
        let (n, cycle) = (100, 1.0);
        let table = synthetic(n, cycle);
        let (h, w) = (cycle / n as f64, 2.0 * std::f64::consts::PI / cycle);
        for k in 0..10 * n {
            let t = k as f64 * cycle / (10 * n) as f64;
            let sp = table.setpoint_at(t);
            for j in 0..TABLE_MOTORS {
                let a = j as f64 + 1.0;
                let f4 = a * w.powi(4);
                assert!((sp.psi[j] - a * (w * t).sin()).abs() <= h.powi(4) / 384.0 * f4 * 1.01);
                let d = (sp.psi_dot[j] - a * w * (w * t).cos()).abs();
                assert!(d <= 3f64.sqrt() / 216.0 * h.powi(3) * f4 * 1.01, "{d:e}");
                let tau = 0.1 * a * (w * t).cos();
                assert!((sp.tau_ff[j] - tau).abs() <= h * h / 8.0 * 0.1 * a * w * w * 1.01);
            }
        }
    }

    #[test]
    fn setpoint_wraps_and_never_fails() {
        let table = synthetic(10, 0.5);
        let at0 = table.setpoint_at(0.0);
        assert_eq!(table.setpoint_at(0.5), at0);
        assert_eq!(table.setpoint_at(-0.5), at0);
        assert_eq!(table.setpoint_at(3.0 * 0.5), at0);
        assert_eq!(table.setpoint_at(f64::NAN), at0);
        assert_eq!(table.setpoint_at(f64::INFINITY), at0);
        let a = table.setpoint_at(0.123);
        let b = table.setpoint_at(0.123 + 7.0 * 0.5);
        for j in 0..TABLE_MOTORS {
            assert!((a.psi[j] - b.psi[j]).abs() < 1e-12);
        }
        for t in [
            -1e-300,
            -1e-17,
            0.5 - 1e-17,
            f64::MAX,
            -f64::MAX,
            1e300,
            0.45 + 1e-9,
        ] {
            let sp = table.setpoint_at(t);
            assert!(
                sp.psi
                    .iter()
                    .chain(&sp.psi_dot)
                    .chain(&sp.tau_ff)
                    .all(|v| v.is_finite())
            );
        }
        // Continuous across the wrap from the last sample to the first.
        let (before, after) = (table.setpoint_at(0.5 - 1e-12), table.setpoint_at(0.0));
        for j in 0..TABLE_MOTORS {
            assert!((before.psi[j] - after.psi[j]).abs() < 1e-9);
            assert!((before.tau_ff[j] - after.tau_ff[j]).abs() < 1e-9);
        }
    }

    #[test]
    fn new_rejects_what_the_rules_forbid() {
        let good = synthetic(20, 1.0);
        let (h, r) = (*good.header(), good.records().to_vec());
        let with = |f: &dyn Fn(&mut TableHeader, &mut Vec<TableRecord>)| {
            let (mut h, mut r) = (h, r.clone());
            f(&mut h, &mut r);
            LookupTable::new(h, r).unwrap_err()
        };
        let e = with(&|_, r| r[17].tau_ff[2] = f64::NAN);
        assert_eq!(
            e.to_string(),
            "sample 17, motor 2 (psi_2L), tau_ff = NaN is not finite"
        );
        let e = with(&|_, r| r[3].t_s = f64::INFINITY);
        assert_eq!(e.to_string(), "sample 3, t = inf is not finite");
        let e = with(&|_, r| r[5].t_s = r[4].t_s);
        assert!(matches!(
            e,
            TableValidateError::TimeNotIncreasing { sample: 5, .. }
        ));
        // Swapped samples: each time is increasing against its predecessor or off the grid.
        let e = with(&|_, r| r.swap(4, 5));
        assert!(matches!(
            e,
            TableValidateError::TimeOffGrid { sample: 4, .. }
        ));
        let e = with(&|_, r| r[6].t_s += 1e-3);
        assert!(matches!(
            e,
            TableValidateError::TimeOffGrid { sample: 6, .. }
        ));
        let e = with(&|_, r| r[2].psi_dot[1] = -2e9);
        assert_eq!(
            e.to_string(),
            "sample 2, motor 1 (psi_1R), psi_dot = -2000000000 exceeds the format's limit of +-1e9"
        );
        let e = with(&|h, _| h.cycle_time_s = -1.0);
        assert_eq!(
            e.to_string(),
            "header: cycle_time_s = -1 is invalid: must be finite and > 0"
        );
        let e = with(&|h, _| h.sample_period_s = 1e-7);
        assert!(matches!(
            e,
            TableValidateError::HeaderValue {
                field: "sample_period_s",
                ..
            }
        ));
        let e = with(&|h, _| h.frequency_hz = 2.0);
        assert!(matches!(e, TableValidateError::FrequencyMismatch { .. }));
        let e = with(&|h, _| h.sample_period_s *= 1.001);
        assert!(matches!(
            e,
            TableValidateError::PeriodMismatch { count: 20, .. }
        ));
        let e = with(&|_, r| r.truncate(1));
        assert!(matches!(e, TableValidateError::SampleCount { count: 1 }));
    }

    #[test]
    fn a_v1_table_is_a_cycle_without_path_data() {
        let t = synthetic(10, 0.5);
        assert_eq!(t.kind(), TableKind::Cycle);
        assert_eq!(t.path(), None);
        assert_eq!(t.format_version(), 1);
        assert_eq!(t.path_terms_at(0.1), None);
        let v2 = synthetic_v2(10, 0.5);
        assert_eq!(v2.format_version(), 2);
        assert_eq!(v2.path().map(<[_]>::len), Some(10));
        // The path data changes nothing of the setpoints.
        assert_eq!(v2.records().len(), t.records().len());
        for k in 0..40 {
            let time = k as f64 * 0.0137;
            assert_eq!(v2.setpoint_at(time).psi, t.setpoint_at(time).psi);
        }
    }

    #[test]
    fn path_terms_are_exact_at_samples_and_linear_between() {
        for table in [synthetic_v2(25, 0.8), synthetic_motion(25, 0.8)] {
            let (records, path) = (table.records(), table.path().unwrap());
            let h = table.header().sample_period_s;
            for (r, p) in records.iter().zip(path) {
                assert_eq!(
                    table.path_terms_at(r.t_s),
                    Some(terms(p)),
                    "{:?}",
                    table.kind()
                );
            }
            // Between samples 6 and 7, at u = 0.25: every field on its straight line.
            let (p0, p1) = (&path[6], &path[7]);
            let got = table.path_terms_at(records[6].t_s + 0.25 * h).unwrap();
            let line = |v0: f64, v1: f64| v0 + 0.25 * (v1 - v0);
            let close = |x: f64, y: f64| (x - y).abs() <= 1e-12 * (1.0 + y.abs());
            assert!(
                close(got.s, line(p0.s, p1.s)),
                "{} {}",
                got.s,
                line(p0.s, p1.s)
            );
            assert!(close(got.s_dot, line(p0.s_dot, p1.s_dot)));
            assert!(close(got.s_ddot, line(p0.s_ddot, p1.s_ddot)));
            for j in 0..TABLE_MOTORS {
                assert!(close(got.a[j], line(p0.a[j], p1.a[j])));
                assert!(close(got.b[j], line(p0.b[j], p1.b[j])));
                assert!(close(got.c[j], line(p0.c[j], p1.c[j])));
            }
        }
    }

    #[test]
    fn the_feed_forward_of_the_path_terms_is_the_records_at_samples() {
        let table = synthetic_motion(40, 1.5);
        for r in table.records() {
            let p = table.path_terms_at(r.t_s).unwrap();
            for j in 0..TABLE_MOTORS {
                let tau = p.a[j] * p.s_ddot + p.b[j] * p.s_dot * p.s_dot + p.c[j];
                assert!((tau - r.tau_ff[j]).abs() < 1e-12, "{tau} {}", r.tau_ff[j]);
            }
        }
    }

    #[test]
    fn a_motion_clamps_and_holds_its_last_sample() {
        let (n, duration) = (21, 2.0);
        let table = synthetic_motion(n, duration);
        let (first, last) = (table.records()[0], table.records()[n - 1]);
        assert_eq!(last.t_s, duration);
        assert_eq!(last.psi_dot, [0.0; 4]);
        let at = |t| values(&table.setpoint_at(t));
        let expected_last = [last.psi, last.psi_dot, last.tau_ff];
        let expected_first = [first.psi, first.psi_dot, first.tau_ff];
        for t in [
            duration,
            duration + 1e-12,
            duration + 0.7,
            1e300,
            f64::INFINITY,
        ] {
            assert_eq!(at(t), expected_last, "t = {t}");
            assert_eq!(
                values(&table.command_at(t, 0.002)),
                expected_last,
                "t = {t}"
            );
        }
        for t in [0.0, -1e-300, -0.5, -f64::INFINITY, f64::NAN] {
            assert_eq!(at(t), expected_first, "t = {t}");
        }
        // No wrap: just before the end it is near the end, not heading back to the start.
        let near_end = at(duration - 1e-6);
        for j in 0..TABLE_MOTORS {
            assert!((near_end[0][j] - last.psi[j]).abs() < 1e-9);
        }
        // The feed-forward half a period ahead of the last tick is the last sample's, held.
        let h = table.header().sample_period_s;
        let sp = table.command_at(duration - 0.25 * h, h);
        assert_eq!(sp.tau_ff, last.tau_ff);
        let p_last = table.path().unwrap()[n - 1];
        for t in [duration, duration + 3.0, f64::INFINITY] {
            assert_eq!(table.path_terms_at(t), Some(terms(&p_last)));
        }
        assert_eq!(
            table.path_terms_at(-1.0),
            Some(terms(&table.path().unwrap()[0]))
        );
    }

    #[test]
    fn a_cycle_wraps_its_path_terms_and_s_runs_on_to_the_end() {
        let (n, cycle) = (16, 0.8);
        let table = synthetic_v2(n, cycle);
        let path = table.path().unwrap();
        assert_eq!(table.path_terms_at(cycle), Some(terms(&path[0])));
        assert_eq!(table.path_terms_at(-cycle), Some(terms(&path[0])));
        assert_eq!(table.path_terms_at(f64::NAN), Some(terms(&path[0])));
        // In the last interval the coefficients head for sample 0's...
        let h = table.header().sample_period_s;
        let t = (n - 1) as f64 * h + 0.5 * h;
        let mid = table.path_terms_at(t).unwrap();
        for j in 0..TABLE_MOTORS {
            let line = 0.5 * (path[n - 1].c[j] + path[0].c[j]);
            assert!((mid.c[j] - line).abs() < 1e-12);
        }
        // ...while s keeps running at s_dot = 1 / T towards 1 instead of back towards 0.
        assert!((mid.s - t / cycle).abs() < 1e-12, "{}", mid.s);
        let end = table.path_terms_at(cycle - 1e-12).unwrap();
        assert!((end.s - 1.0).abs() < 1e-9, "{}", end.s);
    }

    #[test]
    fn path_terms_of_mismatched_or_empty_slices_are_the_default() {
        let table = synthetic_v2(8, 0.5);
        let (h, r, p) = (table.header(), table.records(), table.path().unwrap());
        let read = |records: &[TableRecord], path: &[PathRecord]| {
            pmc_proto::table::path_terms_at(h, TableKind::Cycle, records, path, 0.1)
        };
        assert_eq!(read(r, &p[..7]), PathTerms::default());
        assert_eq!(read(&[], &[]), PathTerms::default());
        assert_eq!(read(&r[..0], p), PathTerms::default());
        assert_ne!(read(r, p), PathTerms::default());
    }

    #[test]
    fn with_path_rejects_what_the_v2_rules_forbid() {
        let motion = synthetic_motion(11, 1.0);
        let (h, r, p) = (
            *motion.header(),
            motion.records().to_vec(),
            motion.path().unwrap().to_vec(),
        );
        type Edit<'a> = &'a dyn Fn(&mut TableHeader, &mut Vec<TableRecord>, &mut Vec<PathRecord>);
        let with = |kind, f: Edit| {
            let (mut h, mut r, mut p) = (h, r.clone(), p.clone());
            f(&mut h, &mut r, &mut p);
            LookupTable::with_path(h, kind, r, p).unwrap_err()
        };
        let motion_with = |f: Edit| with(TableKind::Motion, f);

        let e = motion_with(&|_, r, _| r[0].psi_dot[1] = 0.01);
        assert_eq!(
            e,
            TableValidateError::NotAtRest {
                sample: 0,
                motor: Some(1),
                field: "psi_dot",
                value: 0.01
            }
        );
        assert_eq!(
            e.to_string(),
            "sample 0, motor 1 (psi_1R), psi_dot = 0.01: a motion starts and ends at rest, \
             |psi_dot| <= 1e-6"
        );
        let e = motion_with(&|_, _, p| p[10].s_dot = -2e-6);
        assert_eq!(
            e.to_string(),
            "sample 10, s_dot = -0.000002: a motion starts and ends at rest, |s_dot| <= 1e-6"
        );
        let e = motion_with(&|_, r, _| r[10].psi_dot[3] = 1e-3);
        assert!(matches!(
            e,
            TableValidateError::NotAtRest {
                sample: 10,
                motor: Some(3),
                ..
            }
        ));
        // Within the tolerance is at rest.
        let (mut r2, mut p2) = (r.clone(), p.clone());
        r2[10].psi_dot = [1e-6, -1e-6, 0.0, 5e-7];
        p2[0].s_dot = -1e-6;
        assert!(LookupTable::with_path(h, TableKind::Motion, r2, p2).is_ok());

        // A motion timed like a cycle (N periods for N samples), and a cycle like a motion.
        let e = motion_with(&|h, r, p| {
            r.pop();
            p.pop();
            h.sample_period_s = h.cycle_time_s / 10.0;
            for (k, r) in r.iter_mut().enumerate() {
                r.t_s = k as f64 * h.sample_period_s;
            }
            p[9].s_dot = 0.0;
            r[9].psi_dot = [0.0; 4];
        });
        assert!(
            matches!(
                e,
                TableValidateError::MotionPeriodMismatch {
                    count: 10,
                    cycle_time_s: 1.0,
                    ..
                }
            ),
            "{e}"
        );
        assert_eq!(
            e.to_string(),
            "header: sample_period_s = 0.1 times 9 intervals is 0.9 s, but cycle_time_s = 1: a \
             motion's 10 samples end at T"
        );
        let e = with(TableKind::Cycle, &|_, _, _| {});
        assert!(
            matches!(e, TableValidateError::PeriodMismatch { count: 11, .. }),
            "{e}"
        );

        // Path values: NaN and out of range, scalar and per motor, named.
        let e = motion_with(&|_, _, p| p[5].a[2] = f64::NAN);
        assert!(matches!(
            e,
            TableValidateError::PathNotFinite {
                sample: 5,
                motor: Some(2),
                field: "a",
                value,
            } if value.is_nan()
        ));
        assert_eq!(
            e.to_string(),
            "sample 5, motor 2 (psi_2L), path field a = NaN is not finite"
        );
        let e = motion_with(&|_, _, p| p[3].s_ddot = f64::INFINITY);
        assert_eq!(
            e.to_string(),
            "sample 3, path field s_ddot = inf is not finite"
        );
        let e = motion_with(&|_, _, p| p[4].dpsi_ds[0] = -3e9);
        assert_eq!(
            e.to_string(),
            "sample 4, motor 0 (psi_1L), path field dpsi_ds = -3000000000 exceeds the format's \
             limit of +-1e9"
        );
        let e = motion_with(&|_, _, p| p[7].s = 2e9);
        assert!(matches!(
            e,
            TableValidateError::PathOutOfRange {
                sample: 7,
                motor: None,
                field: "s",
                ..
            }
        ));
        for (field, edit) in [
            (
                "s_dot",
                (|p: &mut PathRecord| p.s_dot = f64::NAN) as fn(&mut PathRecord),
            ),
            ("b", |p| p.b[3] = f64::NAN),
            ("c", |p| p.c[1] = f64::NEG_INFINITY),
        ] {
            let e = motion_with(&|_, _, p| edit(&mut p[2]));
            assert!(
                matches!(e, TableValidateError::PathNotFinite { sample: 2, field: f, .. } if f == field),
                "{e}"
            );
        }
        // A sample's own values are checked before its path data.
        let e = motion_with(&|_, r, p| {
            r[2].tau_ff[0] = f64::NAN;
            p[2].a[0] = f64::NAN;
        });
        assert!(matches!(e, TableValidateError::NotFinite { sample: 2, .. }));

        // One path record per sample.
        let e = motion_with(&|_, _, p| {
            p.pop();
        });
        assert_eq!(
            e,
            TableValidateError::PathCount {
                records: 11,
                path: 10
            }
        );
        assert_eq!(
            e.to_string(),
            "10 path records for 11 samples: a v2 table has one per sample"
        );
        let e = motion_with(&|_, _, p| p.clear());
        assert!(matches!(e, TableValidateError::PathCount { path: 0, .. }));
        // The v1 rules still hold in v2.
        let e = motion_with(&|_, r, _| r[6].t_s += 1e-3);
        assert!(matches!(
            e,
            TableValidateError::TimeOffGrid { sample: 6, .. }
        ));
    }
}
