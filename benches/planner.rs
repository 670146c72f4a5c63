//! Planner benchmarks: the paper's heuristic over the five Table 1 frequencies, and what one
//! candidate timing costs scored on the path dynamics a, b, c against a full inverse dynamics.

use std::hint::black_box;
use std::path::Path;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use peppermill::{
    OptimalSettings, PathGrid, PathTable, PmcConfig, Schedule, adept_cycle, evaluate,
    heuristic_schedule, optimal_schedule, tau_max,
};

const SAMPLES: usize = 3000;

fn config() -> PmcConfig {
    PmcConfig::load(
        &Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/..")).join("rt-config/pmc.toml"),
    )
    .unwrap()
}

fn heuristic_all_frequencies(c: &mut Criterion) {
    let cfg = config();
    let mut g = c.benchmark_group("heuristic");
    g.sample_size(10).measurement_time(Duration::from_secs(8));
    g.bench_function("all_five_frequencies_3000_samples", |b| {
        b.iter(|| {
            let mut peak_sum = 0.0;
            for f in [1.0, 2.0, 3.0, 4.0, 5.0] {
                let cycle = adept_cycle(&cfg.adept, f);
                let base = Schedule::unscheduled(&cycle, SAMPLES);
                let table = PathTable::at_nodes(&cfg.robot, &cycle, &base, &cfg.workspace).unwrap();
                let r = heuristic_schedule(&base, &table, &cfg.heuristic, SAMPLES);
                peak_sum += r.iterations.last().map_or(0.0, |i| i.tau_peak_nm);
            }
            black_box(peak_sum)
        })
    });
    g.finish();
}

fn candidate_cost(c: &mut Criterion) {
    let cfg = config();
    let cycle = adept_cycle(&cfg.adept, 1.0);
    let base = Schedule::unscheduled(&cycle, SAMPLES);
    let table = PathTable::at_nodes(&cfg.robot, &cycle, &base, &cfg.workspace).unwrap();
    let mut g = c.benchmark_group("one_candidate_3000_samples");
    g.sample_size(20);
    g.bench_function("on_path_dynamics_abc", |b| {
        b.iter(|| {
            let mut peak = 0.0f64;
            for (leg, pts) in base.legs.iter().zip(&table.legs) {
                for (n, pd) in leg.nodes.iter().zip(pts) {
                    let sd2 = n.sd * n.sd;
                    let tau: [f64; 4] =
                        std::array::from_fn(|j| pd.a[j] * n.sdd + pd.b[j] * sd2 + pd.c[j]);
                    peak = peak.max(tau_max(&tau));
                }
            }
            black_box(peak)
        })
    });
    g.bench_function("full_inverse_dynamics", |b| {
        b.iter(|| black_box(evaluate(&cfg.robot, &cycle, &base, SAMPLES).unwrap().peak))
    });
    g.finish();
}

fn optimal_schedule_cost(c: &mut Criterion) {
    let cfg = config();
    let cycle = adept_cycle(&cfg.adept, 1.0);
    let mut g = c.benchmark_group("optimal_1hz");
    g.sample_size(20);
    // 1000 grid points per cycle (500 intervals per leg) and per leg (the default).
    for per_leg in [500usize, 1000] {
        let grid = PathGrid::new(&cfg.robot, &cycle, per_leg, &cfg.workspace).unwrap();
        g.bench_function(format!("topp_ra_bisection_{per_leg}_per_leg"), |b| {
            b.iter(|| {
                let r = optimal_schedule(&grid, 1.0, &OptimalSettings::default()).unwrap();
                black_box(r.bound_nm)
            })
        });
        g.bench_function(format!("path_grid_{per_leg}_per_leg"), |b| {
            b.iter(|| {
                black_box(PathGrid::new(&cfg.robot, &cycle, per_leg, &cfg.workspace).unwrap())
            })
        });
    }
    let base = Schedule::unscheduled(&cycle, SAMPLES);
    g.bench_function("heuristic_3000_samples_for_comparison", |b| {
        b.iter(|| {
            let table = PathTable::at_nodes(&cfg.robot, &cycle, &base, &cfg.workspace).unwrap();
            black_box(
                heuristic_schedule(&base, &table, &cfg.heuristic, SAMPLES)
                    .iterations
                    .len(),
            )
        })
    });
    g.finish();
}

criterion_group!(
    benches,
    heuristic_all_frequencies,
    candidate_cost,
    optimal_schedule_cost
);
criterion_main!(benches);
