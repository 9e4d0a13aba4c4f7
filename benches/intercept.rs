//! Benchmark `intercept`: time per optimal-intercept solve, cold (guesses, SQP with
//! clarabel, indirect polish, ZOH output) and warm (the replanner 0.1 s after a cold
//! replan, with estimate noise: the shifted extremal straight into the shooting
//! Newton), per case of the named set ([`pursuit::plan::intercept::cases`]), with the
//! warm/cold ratio printed side by side; and time per closed-loop guidance run for
//! comparison. Percentiles over the whole varied set:
//! `cargo run --release --example intercept_percentiles`.

use criterion::{black_box, criterion_group, criterion_main, BatchSize, Criterion};
use pursuit::model::{Limits, State, TargetMotion};
use pursuit::plan::guidance::{simulate, Law};
use pursuit::plan::intercept::cases::{named, warm_case};
use pursuit::plan::intercept::solve;
use std::time::Instant;

/// Median wall time (s) of `k` runs of `f`.
fn median_of(k: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..k)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[k / 2]
}

fn intercept(c: &mut Criterion) {
    let cases = named();
    let mut group = c.benchmark_group("intercept_cold");
    group.sample_size(10);
    for (name, p) in &cases {
        group.bench_function(name.as_str(), |b| b.iter(|| solve(black_box(p))));
    }
    group.finish();

    let warm: Vec<_> = cases
        .iter()
        .filter_map(|(name, p)| {
            warm_case(p, 0.1, 0.01, 7)
                .ok()
                .flatten()
                .map(|w| (name.clone(), w))
        })
        .collect();
    let mut group = c.benchmark_group("intercept_warm");
    for (name, w) in &warm {
        let input = w.input();
        group.bench_function(name.as_str(), |b| {
            b.iter_batched(
                || w.replanner.clone(),
                |mut r| r.solve(black_box(&input)),
                BatchSize::SmallInput,
            )
        });
    }
    group.finish();

    // Side by side in one run: cold solve of the replan's problem vs the warm replan.
    eprintln!("\nintercept: cold solve vs warm replan (0.1 s later, noisy estimate), median of 9");
    eprintln!(
        "{:<20} {:>12} {:>12} {:>9}  warm accepted",
        "case", "cold (ms)", "warm (ms)", "ratio"
    );
    for (name, w) in &warm {
        let input = w.input();
        let cold = median_of(9, || {
            black_box(solve(&w.problem).ok());
        });
        let mut accepted = false;
        let warm_t = median_of(9, || {
            let mut r = w.replanner.clone();
            let s = r.solve(&input).ok();
            accepted = s.is_some_and(|s| s.solver["warm"]["accepted"] == true);
        });
        eprintln!(
            "{:<20} {:>12.3} {:>12.3} {:>9.4}  {}",
            name,
            cold * 1e3,
            warm_t * 1e3,
            warm_t / cold,
            accepted
        );
    }

    let mut group = c.benchmark_group("guidance");
    let tg = TargetMotion::constant_velocity(5.0, -3.0, 0.0, 0.6);
    for law in [Law::PurePursuit, Law::Ppn, Law::Tpn] {
        group.bench_function(format!("{law:?}"), |b| {
            b.iter(|| {
                simulate(
                    law,
                    3.0,
                    &State::at_rest(0.0, 0.0, 0.0),
                    &Limits::new(1.0, 1.5),
                    black_box(&tg),
                    0.05,
                    0.01,
                    60.0,
                )
            })
        });
    }
    group.finish();
}

criterion_group!(benches, intercept);
criterion_main!(benches);
