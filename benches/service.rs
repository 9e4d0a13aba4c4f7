//! Service benchmarks: latency of the request-handling layer (what both transports
//! call) for one-shot solves and observation updates, of the pure per-vehicle state
//! machine, and of the service-level replan path: an observation of a vehicle with a
//! mission on `decoupled`, answered with its replan (`vehicle/replan_*`: cold = the
//! mission set anew before each observation; warm = the vehicle's replanner continuing,
//! each pose taken one update period along the previous plan). A table of their p50 /
//! p99 and the cold/warm ratio prints at the end.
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

    replan_path(c, &rt, &service);
    rt.block_on(service.shutdown());
}

/// The pose and control `dt` seconds along `plan` (a `/v1/vehicles/{id}/observations`
/// answer's plan), or the start when there is none.
fn along(plan: &serde_json::Value, t: f64) -> (f64, f64, f64, f64, f64) {
    let t0 = plan["t0"].as_f64().unwrap_or(0.0);
    let traj: Vec<pursuit::model::TrajectoryPoint> =
        serde_json::from_value(plan["trajectory"].clone()).unwrap_or_default();
    match pursuit::model::trajectory::sample(&traj, t - t0) {
        Some(p) => (p.x, p.y, p.theta, p.v, p.omega),
        None => (0.0, 0.0, 0.0, 0.0, 0.0),
    }
}

fn pose_observation(t: f64, plan: &serde_json::Value) -> Vec<u8> {
    let (x, y, theta, v, omega) = along(plan, t);
    serde_json::to_vec(&Observation {
        t,
        odometry: Some(Odometry { v, omega }),
        pose: Some(PoseFix {
            x,
            y,
            theta,
            t: None,
        }),
        ..Observation::default()
    })
    .unwrap()
}

fn replan_path(c: &mut Criterion, rt: &tokio::runtime::Runtime, service: &Service) {
    const PERIOD: f64 = 0.1;
    let vehicle = serde_json::to_vec(&json!({
        "limits": {"v_max": 1, "omega_max": 2}, "planner": "decoupled",
        "update_period": PERIOD, "link_timeout": 30.0}))
    .unwrap();
    let mission = |t: f64| {
        serde_json::to_vec(&json!({"t": t,
            "target": {"x": 4, "y": 1.5, "vx": 0.1, "vy": 0.2},
            "obstacles": [{"shape": "circle", "x": 2.0, "y": 0.9, "radius": 0.3}]}))
        .unwrap()
    };
    rt.block_on(service.put_vehicle("replan", &vehicle))
        .expect("registered");
    let mut t = 0.0;
    let mut plan = serde_json::Value::Null;
    let observe = |t: f64, plan: &serde_json::Value| {
        let start = std::time::Instant::now();
        let r = rt
            .block_on(service.observe("replan", &pose_observation(t, plan), false))
            .expect("observed");
        (start.elapsed().as_secs_f64() * 1e3, r["plan"].clone())
    };
    let mut cold_ms = Vec::new();
    let mut warm_ms = Vec::new();
    let restart = |t: &mut f64, plan: &mut serde_json::Value| {
        *t += PERIOD;
        rt.block_on(service.put_mission("replan", &mission(*t)))
            .expect("mission");
        *plan = serde_json::Value::Null;
        observe(*t, plan)
    };
    c.bench_function("vehicle/replan_decoupled_cold", |b| {
        b.iter(|| {
            let (ms, p) = restart(&mut t, &mut plan);
            cold_ms.push(ms);
            plan = p;
        })
    });
    let mut steps = 0;
    c.bench_function("vehicle/replan_decoupled_warm", |b| {
        b.iter_custom(|iters| {
            let mut total = std::time::Duration::ZERO;
            for _ in 0..iters {
                // a new pursuit every 40 replans (untimed)
                if steps % 40 == 0 {
                    let (_, p) = restart(&mut t, &mut plan);
                    plan = p;
                }
                steps += 1;
                t += PERIOD;
                let (ms, p) = observe(t, &plan);
                total += std::time::Duration::from_secs_f64(ms / 1e3);
                warm_ms.push(ms);
                if !p.is_null() {
                    plan = p;
                }
            }
            total
        })
    });
    let view = service.get_vehicle("replan").expect("vehicle");
    let q = |v: &[f64], p: f64| {
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        s.get(((p * (s.len().max(1) - 1) as f64).round()) as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    println!();
    println!("| service replan path (decoupled, one disc) | p50 ms | p99 ms | samples |");
    println!("|---|---|---|---|");
    println!(
        "| cold (new mission) | {:.3} | {:.3} | {} |",
        q(&cold_ms, 0.5),
        q(&cold_ms, 0.99),
        cold_ms.len()
    );
    println!(
        "| warm (replanner continues) | {:.3} | {:.3} | {} |",
        q(&warm_ms, 0.5),
        q(&warm_ms, 0.99),
        warm_ms.len()
    );
    println!(
        "cold/warm (p50): {:.1}x; vehicle replans {} of which warm {}",
        q(&cold_ms, 0.5) / q(&warm_ms, 0.5),
        view["replans"],
        view["warm_replans"]
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
