//! Service benchmarks: latency of the request-handling layer (what both transports
//! call) for one-shot solves and observation updates, and of the pure per-vehicle state
//! machine.
//!
//! Run: `cargo bench --bench service`.

use criterion::{criterion_group, criterion_main, Criterion};
use pursuit::service::config::{RequestLimits, VehicleDefaults};
use pursuit::service::vehicle_state::{VehicleConfig, VehicleState};
use pursuit::service::{Service, ServiceConfig};
use pursuit::wire::{Observation, Odometry, PoseFix};
use serde_json::json;
use std::hint::black_box;

fn observation(t: f64) -> Observation {
    Observation {
        t,
        odometry: Some(Odometry { v: 0.3, omega: 0.1 }),
        pose: Some(PoseFix {
            x: 0.3 * t,
            y: 0.0,
            theta: 0.1 * t,
            t: None,
        }),
        ..Observation::default()
    }
}

fn bench(c: &mut Criterion) {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let service = rt
        .block_on(Service::open(ServiceConfig::default()))
        .expect("service");

    let intercept = serde_json::to_vec(&json!({
        "pursuer": {"x": 0, "y": 0, "theta": 0}, "limits": {"v_max": 1, "omega_max": 2},
        "target": {"x": 3, "y": 1, "vx": 0, "vy": 0.2}}))
    .unwrap();
    c.bench_function("handler/intercept_time", |b| {
        b.iter(|| black_box(rt.block_on(service.intercept_time(&intercept))).is_ok())
    });

    let plan = serde_json::to_vec(&json!({
        "pursuer": {"x": 0, "y": 0, "theta": 0}, "limits": {"v_max": 1, "omega_max": 2},
        "target": {"x": 3, "y": 1, "vx": 0, "vy": 0.2}, "planner": "pure-pursuit"}))
    .unwrap();
    c.bench_function("handler/plan_pure_pursuit", |b| {
        b.iter(|| black_box(rt.block_on(service.plan(&plan))).is_ok())
    });

    c.bench_function("handler/reject_malformed", |b| {
        b.iter(|| black_box(rt.block_on(service.plan(b"{\"pursuer\":"))).is_err())
    });

    // A vehicle without a mission: every observation is an estimate update, no solve.
    let vehicle = serde_json::to_vec(&json!({"limits": {"v_max": 1, "omega_max": 2}})).unwrap();
    rt.block_on(service.put_vehicle("bench", &vehicle))
        .expect("registered");
    let mut t = 0.0;
    c.bench_function("handler/observe", |b| {
        b.iter(|| {
            t += 0.01;
            let body = serde_json::to_vec(&observation(t)).unwrap();
            black_box(rt.block_on(service.observe("bench", &body, false))).is_ok()
        })
    });

    let defaults = VehicleDefaults::default();
    let limits = RequestLimits::default();
    let mut state = VehicleState::new(
        "bench",
        VehicleConfig::default_for(&defaults),
        None,
        &defaults,
        &limits,
    )
    .expect("state");
    let mut t = 0.0;
    c.bench_function("state/observe_and_poll", |b| {
        b.iter(|| {
            t += 0.01;
            let e = state.observe(&observation(t), t).is_ok();
            black_box((e, state.poll().is_some()))
        })
    });

    rt.block_on(service.shutdown());
}

criterion_group!(benches, bench);
criterion_main!(benches);
