//! Benchmark `intercept`: time per optimal-intercept solve (cold start: guesses, SQP
//! with clarabel, indirect polish or mesh refinement, ZOH output) on representative
//! geometries, and time per closed-loop guidance run for comparison.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use pursuit::model::{Limits, State, TargetMotion};
use pursuit::plan::guidance::{simulate, Law};
use pursuit::plan::intercept::{solve, InterceptProblem};
use pursuit::plan::Weights;

fn lim(v: f64, w: f64) -> Limits {
    Limits {
        v_max: v,
        omega_max: w,
        a_max: None,
        alpha_max: None,
    }
}

fn cases() -> Vec<(&'static str, InterceptProblem)> {
    let w = Weights::default();
    let mut fixed = InterceptProblem::new(
        State::at_rest(0.0, 0.0, 0.0),
        lim(2.0, 2.0),
        TargetMotion::constant_velocity(3.0, 1.5, -0.2, 0.4),
        w,
    );
    fixed.horizon = Some(4.0);
    vec![
        (
            "closed_form",
            InterceptProblem::new(
                State::at_rest(0.0, 0.0, 0.0),
                lim(3.0, 2.0),
                TargetMotion::stationary(2.0, 0.0),
                w,
            ),
        ),
        (
            "crossing",
            InterceptProblem::new(
                State::at_rest(0.0, 0.0, 0.0),
                lim(2.0, 2.0),
                TargetMotion::constant_velocity(3.0, 1.5, -0.2, 0.4),
                w,
            ),
        ),
        (
            "behind",
            InterceptProblem::new(
                State::at_rest(0.0, 0.0, 0.0),
                lim(1.0, 1.0),
                TargetMotion::constant_velocity(-3.0, 0.5, 0.0, 0.3),
                w,
            ),
        ),
        (
            "turning",
            InterceptProblem::new(
                State::at_rest(0.0, 0.0, 0.5),
                lim(1.0, 1.0),
                TargetMotion {
                    x: 3.0,
                    y: 2.0,
                    vx: 0.5,
                    vy: 0.0,
                    turn_rate: 0.4,
                },
                w,
            ),
        ),
        (
            "far_stiff",
            InterceptProblem::new(
                State::at_rest(0.0, 0.0, 0.0),
                lim(1.0, 1.0),
                TargetMotion::constant_velocity(30.0, 20.0, -0.3, 0.1),
                w,
            ),
        ),
        ("fixed_horizon", fixed),
    ]
}

fn intercept(c: &mut Criterion) {
    let mut group = c.benchmark_group("intercept");
    group.sample_size(10);
    for (name, p) in cases() {
        group.bench_function(name, |b| b.iter(|| solve(black_box(&p))));
    }
    group.finish();
    let mut group = c.benchmark_group("guidance");
    let tg = TargetMotion::constant_velocity(5.0, -3.0, 0.0, 0.6);
    for law in [Law::PurePursuit, Law::Ppn, Law::Tpn] {
        group.bench_function(format!("{law:?}"), |b| {
            b.iter(|| {
                simulate(
                    law,
                    3.0,
                    &State::at_rest(0.0, 0.0, 0.0),
                    &lim(1.0, 1.5),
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
