//! The lookup table in memory: a header and its records, valid by construction, and the
//! executor's O(1) interpolating read (the rules and the spline are pmc-proto's `table`).

use pmc_proto::table::{Setpoint, TableHeader, TableRecord, TableValidateError, validate};

/// One cycle of setpoints, sampled uniformly; valid by construction (every constructor checks
/// the rules of docs/table-format.md), which is what lets [`LookupTable::setpoint_at`] index
/// without checks that could fail.
#[derive(Debug, Clone, PartialEq)]
pub struct LookupTable {
    header: TableHeader,
    records: Vec<TableRecord>,
}

impl LookupTable {
    /// A table of `header` and `records`, after checking every rule: positive finite header
    /// quantities within the format's range, `frequency * T = 1`, 2 to [`TABLE_MAX_SAMPLES`]
    /// records, `period * N = T`, every value finite and within [`TABLE_VALUE_LIMIT`], times
    /// increasing and on the grid `k * period`.
    pub fn new(header: TableHeader, records: Vec<TableRecord>) -> Result<Self, TableValidateError> {
        validate(&header, records.iter().copied())?;
        Ok(Self { header, records })
    }

    /// A table of records that already passed [`validate`] with `header` (by
    /// `pmc_proto::table::TableView::parse`).
    pub(crate) fn checked(header: TableHeader, records: Vec<TableRecord>) -> Self {
        Self { header, records }
    }

    /// The header.
    pub fn header(&self) -> &TableHeader {
        &self.header
    }

    /// The records, `N` of them, `t_s` from 0 to `T - T / N`.
    pub fn records(&self) -> &[TableRecord] {
        &self.records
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

    /// The setpoint at cycle time `t_s`, for the executor's cycle: [`pmc_proto::table::setpoint_at`]
    /// on this table's records (always finite, O(1), no allocation, no panic).
    pub fn setpoint_at(&self, t_s: f64) -> Setpoint {
        pmc_proto::table::setpoint_at(&self.header, &self.records, t_s)
    }

    /// What the executor sends at cycle time `t_s` with SYNC period `period_s`: the position of
    /// `t_s`, the feed-forward of the period's middle ([`pmc_proto::table::command_at`]).
    pub fn command_at(&self, t_s: f64, period_s: f64) -> Setpoint {
        pmc_proto::table::command_at(&self.header, &self.records, t_s, period_s)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use pmc_proto::table::{TABLE_MOTORS, TableMethod};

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
}
