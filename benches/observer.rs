//! Benchmark `observer`: the cost of one EKF update of [`VehicleObserver`] (motion data,
//! an in-order camera fix, a 50 ms late fix with re-filtering), of a prediction, and of
//! one Luenberger correction (pole placement included).

use criterion::{black_box, criterion_group, criterion_main, BatchSize, Criterion};
use pursuit::estimate::{LuenbergerConfig, LuenbergerObserver, ObserverConfig, VehicleObserver};
use pursuit::model::State;
use pursuit::sim::{SimParams, SimRobot};
use pursuit::wire::Observation;

/// 3 s of observations from the simulated robot (100 Hz).
fn observations() -> Vec<Observation> {
    let mut robot = SimRobot::new(SimParams::default(), State::default(), 9);
    (0..300)
        .map(|k| {
            let t = k as f64 * 0.01;
            robot.step(0.6, (t * 1.3).sin(), 0.01).to_observation()
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let obs = observations();
    let mut warm = VehicleObserver::with_initial(ObserverConfig::default(), &State::default(), 0.0);
    for o in &obs[..250] {
        let _ = warm.update(o);
    }
    let next = obs[250].clone();
    let t = next.t;
    let mut motion = next.clone();
    motion.pose = None;
    let est = warm.estimate().expect("estimate");
    let fix = |capture: f64| Observation {
        t,
        pose: Some(pursuit::wire::PoseFix {
            x: est.x,
            y: est.y,
            theta: est.theta,
            t: Some(capture),
        }),
        ..Observation::default()
    };
    let in_order = fix(t);
    let late = fix(t - 0.05);
    let mut g = c.benchmark_group("ekf");
    g.bench_function("update wheels+imu", |b| {
        b.iter_batched(
            || warm.clone(),
            |mut o| black_box(o.update(&motion)),
            BatchSize::SmallInput,
        )
    });
    g.bench_function("update camera fix in order", |b| {
        b.iter_batched(
            || warm.clone(),
            |mut o| black_box(o.update(&in_order)),
            BatchSize::SmallInput,
        )
    });
    g.bench_function("update camera fix 50 ms late (re-filter)", |b| {
        b.iter_batched(
            || warm.clone(),
            |mut o| black_box(o.update(&late)),
            BatchSize::SmallInput,
        )
    });
    g.bench_function("predict 0.1 s", |b| {
        b.iter(|| black_box(warm.predict(t + 0.1)))
    });
    g.finish();

    let mut lin = LuenbergerObserver::new(LuenbergerConfig::default(), &State::default(), 0.0);
    for o in &obs[..250] {
        let _ = lin.update(o);
    }
    c.bench_function("luenberger camera fix (with pole placement)", |b| {
        b.iter_batched(
            || lin.clone(),
            |mut o| black_box(o.update(&in_order)),
            BatchSize::SmallInput,
        )
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
