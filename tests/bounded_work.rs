//! Bounded work per request: the worst-case requests of every planner, each under the
//! body limit, through [`Service::plan`] — the one handler behind `POST /v1/plan` and
//! the `P/plan` Zenoh queryable — measured with a counting global allocator.
//!
//! Each request either is refused up front with a 422 naming the field (a run of more
//! than `MAX_TRAJECTORY_POINTS` steps) or is answered; no answer may push the peak
//! allocation more than 64 MiB above what was allocated before it, and none may miss
//! the solve deadline (a 504 would mean the planner computes past it). The table of
//! peaks and times is printed (`cargo test --test bounded_work -- --nocapture`).
//!
//! Then the compute: with one solver slot and a short deadline, the heaviest requests
//! each planner allows (the intercept solver at its maximal options, the barrier MPC's
//! largest run) must stop computing soon after the deadline — the pool raises their
//! cancellation flag when it answers `504` — which shows as the slot being free again.
//! And `--max-points` (the limit of the service, below the planners' own bound) is
//! applied to every planner with a 422 naming the option.
//!
//! One test function: the allocator counts every thread of the binary.

use pursuit::plan::options::MAX_TRAJECTORY_POINTS;
use pursuit::service::config::RequestLimits;
use pursuit::service::{Service, ServiceConfig};
use serde_json::{json, Value};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

struct Counting;

static CURRENT: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let now = CURRENT.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        CURRENT.fetch_sub(layout.size(), Ordering::Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            if new_size >= layout.size() {
                let grow = new_size - layout.size();
                let now = CURRENT.fetch_add(grow, Ordering::Relaxed) + grow;
                PEAK.fetch_max(now, Ordering::Relaxed);
            } else {
                CURRENT.fetch_sub(layout.size() - new_size, Ordering::Relaxed);
            }
        }
        p
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

const LIMIT: usize = 64 << 20;

/// 256 discs (the obstacle maximum) on a ring of radius 30 m around the origin, off
/// every path the requests take.
fn obstacles() -> Vec<Value> {
    (0..256)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / 256.0;
            json!({"shape": "circle", "x": 30.0 * a.cos(), "y": 30.0 * a.sin() + 60.0, "radius": 0.2})
        })
        .collect()
}

fn request(planner: &str, options: Value, runaway: bool) -> Value {
    // A target faster than the pursuer never gets caught: the run lasts its whole
    // time limit.
    let target = if runaway {
        json!({"x": 5, "y": 0, "vx": 3, "vy": 0})
    } else {
        json!({"x": 2000, "y": 0, "vx": 0, "vy": 0})
    };
    json!({
        "pursuer": {"x": 0, "y": 0, "theta": 0},
        "limits": {"v_max": 1, "omega_max": 2},
        "target": target,
        "obstacles": obstacles(),
        "planner": planner,
        "options": options,
    })
}

#[test]
fn no_request_allocates_more_than_64_mib_or_misses_the_deadline() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let config = ServiceConfig::default();
        let deadline = config.limits.solve_deadline;
        let max_body = config.limits.max_body_bytes;
        let service = Service::open(config).await.unwrap();
        // The finest step that stays within the step limit over a 3600 s run.
        let dt = 3600.0 / MAX_TRAJECTORY_POINTS as f64;
        let refused = [
            (
                "pure-pursuit",
                json!({"dt": 0.0001, "time_limit": 3600}),
                "options.time_limit",
            ),
            ("ppn", json!({"time_limit": 3600}), "options.time_limit"),
            (
                "potential",
                json!({"dt": 0.001, "time_limit": 3600}),
                "options.time_limit",
            ),
            (
                "decoupled",
                json!({"step": 0.001, "time_limit": 3600}),
                "options.time_limit",
            ),
            ("barrier", json!({"time_limit": 3600}), "options.time_limit"),
            (
                "barrier",
                json!({"time_limit": 60, "horizon_steps": 120, "sqp_iterations": 50}),
                "options.time_limit",
            ),
        ];
        for (planner, options, field) in refused {
            let body = serde_json::to_vec(&request(planner, options, true)).unwrap();
            let p = service.plan(&body).await.unwrap_err();
            assert_eq!(
                (p.status, p.field.as_deref()),
                (422, Some(field)),
                "{planner}: {p:?}"
            );
        }
        let cases = [
            ("pure-pursuit", json!({"dt": dt, "time_limit": 3600}), true),
            ("ppn", json!({"dt": dt, "time_limit": 3600}), true),
            ("tpn", json!({"dt": dt, "time_limit": 3600}), true),
            (
                "potential",
                json!({"dt": dt, "time_limit": 3600, "max_iterations": 20000}),
                false,
            ),
            (
                "potential",
                json!({"dt": dt, "time_limit": 3600, "mode": "reactive"}),
                true,
            ),
            (
                "decoupled",
                json!({"step": 4.0 * dt, "time_limit": 3600}),
                true,
            ),
            (
                "intercept",
                json!({"output_dt": 0.001, "t_max": 100000}),
                false,
            ),
            ("intercept", maximal_intercept(), false),
            // The default run: 600 steps × 24 stages × 4 iterations = 57 600 of the
            // 100 000 stage iterations allowed (the largest allowed run takes about
            // 14 s in the dev profile with 256 obstacles: past the deadline there).
            ("barrier", json!({"time_limit": 60}), true),
        ];
        println!("| planner | options | status | points | peak MiB | s |");
        println!("|---|---|---|---|---|---|");
        for (planner, options, runaway) in cases {
            let req = request(planner, options.clone(), runaway);
            let body = serde_json::to_vec(&req).unwrap();
            assert!(body.len() < max_body);
            let base = CURRENT.load(Ordering::Relaxed);
            PEAK.store(base, Ordering::Relaxed);
            let start = Instant::now();
            let answer = service.plan(&body).await;
            let secs = start.elapsed().as_secs_f64();
            let peak = PEAK.load(Ordering::Relaxed) - base;
            let (status, points) = match &answer {
                Ok(v) => (
                    v["status"].as_str().unwrap_or("?").to_string(),
                    v["trajectory"].as_array().map_or(0, Vec::len),
                ),
                Err(p) => (format!("{} {}", p.status, p.code), 0),
            };
            drop(answer);
            println!(
                "| {planner} | {options} | {status} | {points} | {:.1} | {secs:.2} |",
                peak as f64 / (1 << 20) as f64
            );
            // The steps, the start point and at most one end point.
            assert!(
                points <= MAX_TRAJECTORY_POINTS + 2,
                "{planner}: {points} points"
            );
            assert!(
                peak < LIMIT,
                "{planner} {options}: peak allocation {peak} B ≥ 64 MiB"
            );
            assert!(
                !status.starts_with("504") && !status.starts_with("5"),
                "{planner} {options}: {status} after {secs:.2} s (deadline {deadline:?})"
            );
        }
        service.shutdown().await;
        compute_stops_at_the_deadline().await;
        max_points_is_applied_to_every_planner().await;
    });
}

/// Every intercept setting at the end of its range.
fn maximal_intercept() -> Value {
    json!({"nodes": 200, "max_iterations": 1000, "max_shooting_iterations": 500,
           "shooting_steps": 100000, "starts": 6, "refine": 4, "tolerance": 1e-14,
           "output_dt": 0.001, "t_max": 100000})
}

/// Longest a solve may go on computing after its deadline: the iteration in flight
/// when the flag rises (generous for the dev profile on a loaded machine).
const GRACE: Duration = Duration::from_millis(1500);

async fn compute_stops_at_the_deadline() {
    let deadline = Duration::from_millis(1500);
    let service = Service::open(ServiceConfig {
        limits: RequestLimits {
            solve_deadline: deadline,
            max_concurrent_solves: 1,
            ..RequestLimits::default()
        },
        ..ServiceConfig::default()
    })
    .await
    .unwrap();
    let tiny = serde_json::to_vec(&json!({"pursuer": {"x": 0, "y": 0, "theta": 0},
        "limits": {"v_max": 1, "omega_max": 2}, "goal": {"x": 1, "y": 0},
        "planner": "pure-pursuit"}))
    .unwrap();
    // A target crossing ahead: the intercept is found, the solver has work to do.
    let crossing = json!({"x": 8, "y": -6, "vx": -0.3, "vy": 0.7});
    let mut intercept_time = request("intercept", maximal_intercept(), false);
    intercept_time["target"] = crossing.clone();
    intercept_time.as_object_mut().unwrap().remove("planner");
    intercept_time.as_object_mut().unwrap().remove("obstacles");
    let mut intercept = request("intercept", maximal_intercept(), false);
    intercept["target"] = crossing;
    let heavy = [
        ("plan", "intercept, maximal options", intercept),
        ("intercept-time", "maximal options", intercept_time),
        (
            "plan",
            "barrier, 98 400 of the 100 000 stage iterations",
            request(
                "barrier",
                json!({"time_limit": 60, "horizon_steps": 41, "sqp_iterations": 4}),
                true,
            ),
        ),
    ];
    println!("| request | answer | answered after s | slot free after s |");
    println!("|---|---|---|---|");
    for (route, what, req) in heavy {
        let body = serde_json::to_vec(&req).unwrap();
        let start = Instant::now();
        let answer = match route {
            "plan" => service.plan(&body).await,
            _ => service.intercept_time(&body).await,
        };
        let answered = start.elapsed();
        let outcome = match &answer {
            Ok(_) => "200".to_string(),
            Err(p) => format!("{} {}", p.status, p.code),
        };
        drop(answer);
        // The slot frees when the planner really returns.
        loop {
            match service.plan(&tiny).await {
                Err(p) if p.code == "overloaded" => {
                    tokio::time::sleep(Duration::from_millis(5)).await;
                }
                r => {
                    r.unwrap();
                    break;
                }
            }
            assert!(
                start.elapsed() < Duration::from_secs(120),
                "{what}: slot never freed"
            );
        }
        let freed = start.elapsed();
        println!(
            "| {route}: {what} | {outcome} | {:.2} | {:.2} |",
            answered.as_secs_f64(),
            freed.as_secs_f64()
        );
        assert!(
            outcome == "200" || outcome == "504 deadline-exceeded",
            "{what}: {outcome}"
        );
        assert!(
            answered <= deadline + GRACE,
            "{what}: answered after {answered:?}"
        );
        assert!(
            freed <= deadline + GRACE,
            "{what}: computed for {freed:?} (deadline {deadline:?})"
        );
    }
    service.shutdown().await;
}

async fn max_points_is_applied_to_every_planner() {
    let service = Service::open(ServiceConfig {
        limits: RequestLimits {
            max_points: 1000,
            ..RequestLimits::default()
        },
        ..ServiceConfig::default()
    })
    .await
    .unwrap();
    // 6 000 steps each: over the limit, with the field named.
    for (planner, options, field) in [
        (
            "pure-pursuit",
            json!({"dt": 0.01, "time_limit": 60}),
            "options.time_limit",
        ),
        ("tpn", json!({"dt": 0.01}), "options.dt"),
        (
            "potential",
            json!({"dt": 0.01, "time_limit": 60}),
            "options.time_limit",
        ),
        (
            "decoupled",
            json!({"step": 0.04, "time_limit": 60}),
            "options.time_limit",
        ),
        (
            "barrier",
            json!({"update_period": 0.01, "time_limit": 60}),
            "options.time_limit",
        ),
    ] {
        let body = serde_json::to_vec(&request(planner, options, true)).unwrap();
        let p = service.plan(&body).await.unwrap_err();
        assert_eq!(
            (p.status, p.field.as_deref()),
            (422, Some(field)),
            "{planner}: {p:?}"
        );
    }
    // Within it: answered with at most that many points.
    for (planner, options) in [
        ("pure-pursuit", json!({"dt": 0.01, "time_limit": 9})),
        ("intercept", json!({"output_dt": 0.001})),
    ] {
        let mut req = request(planner, options, false);
        req["target"] = json!({"x": 8, "y": 3, "vx": 0, "vy": 0.2});
        let body = serde_json::to_vec(&req).unwrap();
        let answer = service.plan(&body).await.unwrap();
        let points = answer["trajectory"].as_array().unwrap().len();
        assert!(points <= 1000 + 2, "{planner}: {points} points");
        assert!(points > 100, "{planner}: {points} points");
    }
    service.shutdown().await;
}
