//! Integration tests of the barrier MPC (`"planner":"barrier"`): reduction to the
//! intercept solution without obstacles (2 % on `T*`), avoidance of a moving obstacle on
//! a collision course, a wall across the line of sight and a target slipping behind a
//! disc (the detour seed), a success rate on random scenes, randomised scenes checked
//! independently, the thesis objective still selectable, bad options rejected with
//! the field named, and no heap allocation in a real-time step after the first.

#[path = "barrier_scenes/mod.rs"]
mod barrier_scenes;
#[path = "obstacle_check/mod.rs"]
mod obstacle_check;

use obstacle_check::{
    arc, independent_check, limits_hold, min_true_clearance, request, scene, segment_distance,
    SceneRanges,
};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};
use pursuit::model::trajectory::check_consistency;
use pursuit::model::{Obstacle, TrajectoryPoint};
use pursuit::plan::intercept::{self, InterceptProblem};
use pursuit::plan::{plan, Weights};
use pursuit::wire::PlanRequest;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    /// Heap allocations made by the current thread (see [`CountingAlloc`]).
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

/// The system allocator, counting the allocations of each thread (tests run on
/// several threads; each counts only its own).
struct CountingAlloc;

// SAFETY: every call is forwarded unchanged to the system allocator.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        System.alloc_zeroed(layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        System.realloc(ptr, layout, new_size)
    }
}

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

/// Largest distance from any point of `a` (finely sampled) to the polyline of `b`.
fn path_distance(a: &[TrajectoryPoint], b: &[TrajectoryPoint]) -> f64 {
    let seg = |px: f64, py: f64| {
        b.windows(2)
            .map(|w| segment_distance(px, py, (w[0].x, w[0].y), (w[1].x, w[1].y)))
            .fold(f64::INFINITY, f64::min)
    };
    let mut worst: f64 = 0.0;
    for w in a.windows(2) {
        for k in 0..4 {
            let tau = (w[1].t - w[0].t) * k as f64 / 4.0;
            let (x, y) = arc(w[0].x, w[0].y, w[0].theta, w[0].v, w[0].omega, tau);
            worst = worst.max(seg(x, y));
        }
    }
    worst
}

const FREE: &str = r#"{
  "pursuer": {"x": 0, "y": 0, "theta": 0},
  "limits": {"v_max": 1, "omega_max": 2},
  "target": {"x": 4, "y": 1.5, "vx": 0.1, "vy": 0.2},
  "planner": "barrier"
}"#;

/// An obstacle-free case: pursuer x, y, θ; target x, y, vx, vy, turn rate.
type FreeCase = (f64, f64, f64, f64, f64, f64, f64, f64);

/// Obstacle-free cases.
const FREE_CASES: [FreeCase; 5] = [
    (0.0, 0.0, 0.0, 4.0, 1.5, 0.1, 0.2, 0.0),
    (0.0, 0.0, 3.0, 3.0, 0.5, 0.0, 0.0, 0.0),
    (0.0, 0.0, 1.5, 5.0, -2.0, -0.3, 0.2, 0.0),
    (1.0, -1.0, 0.0, 6.0, 2.0, 0.0, -0.3, 0.3),
    (0.0, 0.0, -2.0, -3.0, 3.0, 0.4, 0.0, 0.0),
];

/// Without obstacles the barrier terms vanish and the MPC solves DESIGN.md's intercept
/// problem (time + tracking + effort, free terminal time): on varied cases (target
/// behind, moving away, turning) the closed-loop intercept time is within 2 % of the
/// free-time optimum `T*` of `intercept::solve`, and the closed-loop path stays within
/// 0.1 m of the optimal one.
#[test]
fn no_obstacle_matches_the_intercept_optimum() {
    for (i, &(px, py, th, tx, ty, vx, vy, w)) in FREE_CASES.iter().enumerate() {
        let json = format!(
            r#"{{"pursuer": {{"x": {px}, "y": {py}, "theta": {th}}},
            "limits": {{"v_max": 1, "omega_max": 2}},
            "target": {{"x": {tx}, "y": {ty}, "vx": {vx}, "vy": {vy}, "turn_rate": {w}}},
            "planner": "barrier"}}"#
        );
        let req = request(&json);
        let resp = plan(&req).unwrap();
        assert_eq!(resp.status, "intercepted", "case {i}: {:?}", resp.metrics);
        let t_mpc = resp.metrics.t_intercept.unwrap();
        let target = req.target.unwrap();
        let free = intercept::solve(&InterceptProblem::new(
            req.pursuer,
            req.limits,
            target,
            Weights::default(),
        ))
        .unwrap();
        let t_star = free.t_intercept.expect("intercept solvable");
        eprintln!(
            "case {i}: T_mpc {t_mpc:.4} T* {t_star:.4} ratio {:.4}",
            t_mpc / t_star
        );
        assert!(
            (t_mpc - t_star).abs() <= 0.02 * t_star,
            "case {i}: T_mpc {t_mpc} vs T* {t_star}"
        );
        if i == 0 {
            let d1 = path_distance(&resp.trajectory, &free.trajectory);
            let d2 = path_distance(&free.trajectory, &resp.trajectory);
            assert!(d1.max(d2) < 0.1, "paths differ by {d1} / {d2} m");
            assert_eq!(resp.metrics.min_clearance, None);
            assert_eq!(resp.solver["speed_barrier"], "box");
            assert_eq!(resp.solver["workspace_builds"], 1);
        }
    }
}

const CROSSING: &str = r#"{
  "pursuer": {"x": 0, "y": 0, "theta": 0},
  "limits": {"v_max": 1, "omega_max": 2},
  "target": {"x": 5, "y": 0, "vx": 0, "vy": 0},
  "obstacles": [{"shape": "circle", "x": 2.6, "y": -2.6, "radius": 0.3, "vx": 0, "vy": 1.0}],
  "planner": "barrier",
  "options": {"horizon_steps": 16, "time_limit": 25}
}"#;

#[test]
fn moving_obstacle_on_a_collision_course_is_avoided() {
    // The straight intercept (no avoidance) hits the moving disc…
    let mut straight = request(CROSSING);
    straight.planner = "intercept".into();
    let s = plan(&straight).unwrap();
    assert!(
        s.metrics.collisions >= 1,
        "not a collision course: {:?}",
        s.metrics
    );
    // …the barrier MPC does not.
    let req = request(CROSSING);
    let r = plan(&req).unwrap();
    assert_eq!(r.status, "intercepted", "{:?}", r.metrics);
    assert_eq!(r.metrics.collisions, 0);
    let own = min_true_clearance(&r.trajectory, &req.obstacles);
    assert!(own > 0.0, "own clearance check {own}");
    assert!((own - r.metrics.min_clearance.unwrap()).abs() < 5e-3);
    let (err, ok) = check_consistency(&r.trajectory, &req.limits, 1e-9);
    assert!(err < 1e-9 && ok);
    limits_hold(&r.trajectory, &req.limits).unwrap();
    assert_eq!(r.solver["workspace_builds"], 1, "workspace rebuilt");
    let steps = r.solver["per_step"].as_array().unwrap();
    assert!(!steps.is_empty() && steps.iter().all(|s| s["solve_ms"].is_number()));
}

/// Thirteen discs, four moving (`scenarios/obstacles-populated.json`): the linearised
/// obstacle constraints cover enough neighbours that the real-time steps keep finding
/// strictly feasible iterates (at most 5 % braking steps), and the run intercepts
/// without a collision that an independent check would find.
#[test]
fn populated_scene_stays_strictly_feasible() {
    let req = request(include_str!("../scenarios/obstacles-populated.json"));
    assert!(req.obstacles.len() >= 10);
    let r = plan(&req).unwrap();
    assert_eq!(r.status, "intercepted", "{:?}", r.metrics);
    let steps = r.solver["steps"].as_u64().unwrap();
    let braking = r.solver["braking_steps"].as_u64().unwrap();
    assert!(20 * braking <= steps, "{braking} braking of {steps} steps");
    let own = min_true_clearance(&r.trajectory, &req.obstacles);
    assert!(own > 0.0 && (own - r.metrics.min_clearance.unwrap()).abs() < 5e-3);
    limits_hold(&r.trajectory, &req.limits).unwrap();
}

#[test]
fn bad_options_are_rejected_with_the_field_named() {
    let cases = [
        (r#""update_period": -0.1"#, "options.update_period"),
        (r#""horizon_steps": 2"#, "options.horizon_steps"),
        (r#""sqp_iterations": "many""#, "options.sqp_iterations"),
        (r#""influence_distance": 0"#, "options.influence_distance"),
        (r#""warm_start": 3"#, "options.warm_start"),
        (r#""speed_barrier": "quadratic""#, "options.speed_barrier"),
        (
            r#""acceleration_weight": -1"#,
            "options.acceleration_weight",
        ),
        (
            r#""update_period": 0.01, "time_limit": 3000"#,
            "options.time_limit",
        ),
    ];
    for (opt, field) in cases {
        let json = FREE.replace(
            r#""planner": "barrier""#,
            &format!(r#""planner": "barrier", "options": {{{opt}}}"#),
        );
        let err = plan(&request(&json)).unwrap_err();
        assert_eq!(err.field, field, "{opt}");
    }
    let mut no_target = request(FREE);
    no_target.target = None;
    assert_eq!(plan(&no_target).unwrap_err().field, "target");
    let mut nan = request(FREE);
    nan.obstacles = vec![Obstacle::circle(1.0, f64::NAN, 0.2)];
    assert_eq!(plan(&nan).unwrap_err().field, "obstacles[0].y");
}

/// Random scenes of 3–8 discs (about half moving, some turning targets): no run
/// collides, at least 11 of 12 intercept (measured: 11; the twelfth, a target behind a
/// cluster of seven discs, times out without collision), and every run passes the
/// independent check.
#[test]
fn random_scenes_are_intercepted_without_collision() {
    let reqs = barrier_scenes::random_scenes(12, 0x0ba5_5e12, r#""time_limit": 30"#);
    let (mut ok, mut collided_runs) = (0, 0);
    for (i, req) in reqs.iter().enumerate() {
        let r = plan(req).unwrap();
        let collided = r.status == "collided";
        eprintln!(
            "scene {i}: {} T {:?} clearance {:?} braking steps {}",
            r.status, r.metrics.t_intercept, r.metrics.min_clearance, r.solver["braking_steps"]
        );
        independent_check(req, &r, collided).unwrap_or_else(|e| panic!("scene {i}: {e}"));
        collided_runs += usize::from(collided || r.metrics.collisions > 0);
        if r.status == "intercepted" && r.metrics.collisions == 0 {
            ok += 1;
        }
    }
    assert_eq!(collided_runs, 0, "runs with a collision");
    // All 12 since `options.reseed` (on by default); without it scene 8 (a target
    // behind a cluster of seven discs) times out at rest.
    assert!(
        ok >= 12,
        "{ok} of {} intercepted collision-free",
        reqs.len()
    );
}

/// A wall of four discs across the line of sight, the target behind it and the
/// pursuer facing away: every guidance seed crosses the wall, and before the detour
/// seed the only strictly feasible one was standing still, where one SQP iteration per
/// step stayed (a timeout at rest). Now the run goes round the wall's end no later than
/// turning in place and then driving the tangent path at `v_max` would.
#[test]
fn a_wall_across_the_line_of_sight_is_gone_round() {
    let req = request(
        r#"{"pursuer": {"x": 0, "y": 0, "theta": 3.14159},
        "limits": {"v_max": 1, "omega_max": 2},
        "target": {"x": 5, "y": 0, "vx": 0, "vy": 0},
        "obstacles": [
          {"shape": "circle", "x": 2.5, "y": -1.05, "radius": 0.35},
          {"shape": "circle", "x": 2.5, "y": -0.35, "radius": 0.35},
          {"shape": "circle", "x": 2.5, "y": 0.35, "radius": 0.35},
          {"shape": "circle", "x": 2.5, "y": 1.05, "radius": 0.35}],
        "planner": "barrier", "options": {"time_limit": 30}}"#,
    );
    let r = plan(&req).unwrap();
    assert_eq!(r.status, "intercepted", "{:?}", r.metrics);
    independent_check(&req, &r, false).unwrap();
    // the wall's buffered end is at y = ±1.5: tangent path 2·√(2.5² + 1.5²), and a
    // half turn in place at ω_max
    let bound = 2.0 * (2.5f64.powi(2) + 1.5f64.powi(2)).sqrt() + std::f64::consts::PI / 2.0;
    let t = r.metrics.t_intercept.unwrap();
    assert!(t <= bound, "T {t} against {bound}");
}

/// A random scene of the bench's second set (`-- more`, scene 19) where the pursuer
/// reaches the target just as it slips into the buffer of the static disc the pursuer
/// is pressed against, and comes out on the far side: before, the plan's horizon ran
/// out in that near miss and every later step was a cold start on an expired horizon
/// (standing still to the time limit). Now it is chased round the disc and caught.
#[test]
fn a_target_slipping_behind_a_disc_at_the_capture_is_chased_round_it() {
    let req = barrier_scenes::random_scenes(20, 0x5eed_2027, "").remove(19);
    let r = plan(&req).unwrap();
    assert_eq!(r.status, "intercepted", "{:?}", r.metrics);
    independent_check(&req, &r, false).unwrap();
    let t = r.metrics.t_intercept.unwrap();
    // the disc's far side is about a half circumference (r 0.36 + buffer) away, the
    // target out of its buffer there after 7.5 s
    assert!(t < 10.0, "T {t}");
    // never at rest for a whole second before the capture
    let mut still_since: Option<f64> = None;
    for p in &r.trajectory {
        if p.v.abs() < 1e-6 {
            let s = *still_since.get_or_insert(p.t);
            assert!(p.t - s < 1.0, "at rest from {s} s to {} s", p.t);
        } else {
            still_since = None;
        }
    }
}

/// The thesis' chapter-5 formulation stays selectable (`speed_barrier: "log"`): it
/// intercepts the obstacle-free case, reports itself, and keeps `v < v_max`.
#[test]
fn log_speed_barrier_is_selectable() {
    let json = FREE.replace(
        r#""planner": "barrier""#,
        r#""planner": "barrier", "options": {"speed_barrier": "log"}"#,
    );
    let r = plan(&request(&json)).unwrap();
    assert_eq!(r.status, "intercepted", "{:?}", r.metrics);
    assert_eq!(r.solver["speed_barrier"], "log");
    assert_eq!(
        r.solver["initial_intercept_prediction"]["source"],
        "intercept-solve"
    );
    assert!(r.metrics.peak_velocity < 1.0);
}

/// Randomised scenes: up to three obstacles (the first possibly a triangle), moving or
/// not, between the pursuer and the target, with slew limits or without.
fn case() -> impl Strategy<Value = PlanRequest> {
    let ranges = SceneRanges {
        target_dist: 3.0..5.0,
        target_speed: 0.3,
        lateral: 0.6,
        radius: 0.15..0.4,
        obstacle_speed: 0.4,
        count: 1..4,
        polygons: true,
        rates: true,
    };
    scene(
        ranges,
        "barrier",
        r#""horizon_steps": 12, "time_limit": 20"#,
    )
}

proptest! {
    #![proptest_config(Config {
        cases: 16,
        rng_seed: RngSeed::Fixed(0x0ba5_5e11),
        failure_persistence: None,
        ..Config::default()
    })]

    /// Whatever the planner reports, an independent check of the returned trajectory
    /// agrees: no collision reported ⇒ our own fine sampling finds none; limits and
    /// the ZOH convention hold at every point.
    #[test]
    fn randomised_scenes_agree_with_an_independent_check(req in case()) {
        let r = plan(&req).unwrap();
        let collided = r.status == "collided";
        independent_check(&req, &r, collided)?;
        if collided {
            prop_assert!(r.metrics.collisions > 0);
        }
        prop_assert!(["intercepted", "timeout", "collided"].contains(&r.status.as_str()));
    }
}

/// The success rate on the randomised scenes of [`case`] (drawn by the same seeded
/// runner): no run collides and at least 39 of 40 intercept (measured: 40; 39 before
/// the detour seed, one timeout).
#[test]
fn randomised_scenes_success_rate() {
    use proptest::strategy::ValueTree;
    use proptest::test_runner::TestRunner;
    let mut runner = TestRunner::new(Config {
        rng_seed: RngSeed::Fixed(0x0ba5_5e13),
        failure_persistence: None,
        ..Config::default()
    });
    let (mut intercepted, mut collided) = (0, 0);
    let total = 40;
    for i in 0..total {
        let req = case().new_tree(&mut runner).unwrap().current();
        let r = plan(&req).unwrap();
        eprintln!("case {i}: {} T {:?}", r.status, r.metrics.t_intercept);
        collided += usize::from(r.status == "collided" || r.metrics.collisions > 0);
        intercepted += usize::from(r.status == "intercepted");
    }
    eprintln!("intercepted {intercepted} of {total}, collided {collided}");
    assert_eq!(collided, 0, "runs with a collision");
    assert!(intercepted >= 39, "{intercepted} of {total} intercepted");
}

/// Heap allocations of one clarabel re-solve after a data update (clarabel 0.11's
/// `solve` rebuilds its sub-timer maps: one small allocation per call).
fn clarabel_resolve_allocations() -> usize {
    use clarabel::algebra::CscMatrix;
    use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, SupportedConeT};
    let p = CscMatrix::new(2, 2, vec![0, 1, 2], vec![0, 1], vec![1.0, 1.0]);
    let a = CscMatrix::new(1, 2, vec![0, 1, 2], vec![0, 0], vec![1.0, 1.0]);
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .build()
        .unwrap();
    let cones = [SupportedConeT::NonnegativeConeT(1)];
    let mut s = DefaultSolver::new(&p, &[-1.0, -1.0], &a, &[0.5], &cones, settings).unwrap();
    s.solve();
    let b = vec![0.3];
    let before = allocations();
    s.update_b(&b).unwrap();
    s.solve();
    allocations() - before
}

/// The real-time step allocates nothing after the first: closed loops of
/// `BarrierMpc::step` on random scenes (warm, guided and braking steps alike),
/// counting this thread's heap allocations around `set_world` + `step`. With the
/// default structured QP solver a step allocates nothing at all; with clarabel it may
/// make only the allocations of its clarabel solves (measured: one per solve, in
/// clarabel's timers).
#[test]
fn steps_after_the_first_allocate_nothing_but_clarabel_timers() {
    use pursuit::model::unicycle::exact_step;
    use pursuit::plan::barrier::{BarrierMpc, MpcConfig, QpSettings, QpSolver};
    let per_solve = clarabel_resolve_allocations();
    assert!(per_solve <= 1, "clarabel re-solve: {per_solve} allocations");
    let reqs = barrier_scenes::random_scenes(4, 0x000a_110c, "");
    for (solver, allowed) in [(QpSolver::Riccati, 0), (QpSolver::Clarabel, per_solve)] {
        let (mut steps, mut over) = (0, 0);
        for req in &reqs {
            let target = req.target.unwrap();
            let cfg = MpcConfig {
                qp: QpSettings {
                    solver,
                    ..QpSettings::default()
                },
                ..MpcConfig::default()
            };
            let mut mpc = BarrierMpc::new(
                cfg,
                req.limits,
                Weights::default(),
                target,
                req.obstacles.clone(),
            );
            let mut s = req.pursuer;
            let mut obstacles = req.obstacles.clone();
            for i in 0..120 {
                let t0 = 0.1 * i as f64;
                let tgt = target.shifted(t0);
                for (o, o0) in obstacles.iter_mut().zip(&req.obstacles) {
                    *o = o0.shifted(t0);
                }
                let before = allocations();
                mpc.set_world(&tgt, &obstacles);
                let rep = mpc.step(&s, t0, (s.v, s.omega), 0.1, 8.0);
                let made = allocations() - before;
                if i > 0 {
                    steps += 1;
                    over += usize::from(made > rep.iterations * allowed);
                }
                let (v, w) = if rep.feasible {
                    mpc.controls()[0]
                } else {
                    (0.0, 0.0)
                };
                s = exact_step(&s, v, w, 0.1);
                s.v = v;
                s.omega = w;
            }
        }
        assert!(steps >= 400);
        assert_eq!(
            over, 0,
            "{solver:?}: {over} of {steps} steps allocated more than {allowed} per QP solve"
        );
    }
}

/// The dev diagnostics' settings: environment variable `name` parsed, or `default`.
fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

/// `req` with `options.<key>` set to `value`.
fn with_option(req: &PlanRequest, key: &str, value: serde_json::Value) -> PlanRequest {
    let mut r = req.clone();
    r.options
        .get_or_insert_with(Default::default)
        .insert(key.into(), value);
    r
}

/// The barrier plan of `req` with the QP solver `solver` (`"riccati"` or `"clarabel"`).
fn plan_with_solver(req: &PlanRequest, solver: &str) -> pursuit::wire::PlanResponse {
    plan(&with_option(req, "qp_solver", serde_json::json!(solver))).unwrap()
}

/// Dev diagnostic (run with `--ignored --nocapture`; `BARRIER_SCENE=i` picks scene `i`
/// of the bench's scenes): the closed loops of the two QP solvers side by side, step
/// by step — the flown positions' distance and each step's seed, horizon, cost and
/// feasibility — from the first step where they part.
#[test]
#[ignore]
fn dev_riccati_and_clarabel_loops_step_by_step() {
    let i: usize = env_or("BARRIER_SCENE", 14);
    let req = barrier_scenes::random_scenes(i + 1, 0x5eed_2026, "").remove(i);
    let (a, b) = (
        plan_with_solver(&req, "riccati"),
        plan_with_solver(&req, "clarabel"),
    );
    eprintln!(
        "scene {i}: riccati {} T {:?}, clarabel {} T {:?}",
        a.status, a.metrics.t_intercept, b.status, b.metrics.t_intercept
    );
    let (sa, sb) = (
        a.solver["per_step"].as_array().unwrap(),
        b.solver["per_step"].as_array().unwrap(),
    );
    let mut parted = false;
    for k in 0..sa.len().max(sb.len()) {
        let (pa, pb) = (a.trajectory.get(k), b.trajectory.get(k));
        let d = match (pa, pb) {
            (Some(p), Some(q)) => ((p.x - q.x).powi(2) + (p.y - q.y).powi(2)).sqrt(),
            _ => f64::NAN,
        };
        parted |= d.is_nan() || d >= 1e-6;
        if parted {
            let f = |s: Option<&serde_json::Value>| {
                s.map_or("—".to_string(), |s| {
                    format!(
                        "{} T {:.4} J {} it {} qp {} {} {}",
                        s["seed"],
                        s["horizon"].as_f64().unwrap_or(f64::NAN),
                        s["cost"],
                        s["iterations"],
                        s["qp_iterations"],
                        s["status"],
                        s["feasible"]
                    )
                })
            };
            let v = |p: Option<&TrajectoryPoint>| {
                p.map_or("—".into(), |p| {
                    format!("({:.3},{:.3}) v {:.3} w {:.3}", p.x, p.y, p.v, p.omega)
                })
            };
            eprintln!(
                "step {k}: |Δp| {d:.2e}\n  riccati  {} | {}\n  clarabel {} | {}",
                v(pa),
                f(sa.get(k)),
                v(pb),
                f(sb.get(k))
            );
        }
    }
}

/// `options.acceleration_weight` (the plan's `wa ∫ a² dt`) smooths the speed: on the
/// `crossing` scenario (no `a_max`; without the term the pursuer drops from 1.0 to
/// 0.5 m/s within one 0.04 s piece to let a disc pass) the closed loop with the term
/// has less than half the rms acceleration, still intercepts within 3 % of the time
/// and without collision.
#[test]
fn acceleration_weight_smooths_the_speed() {
    let base = request(include_str!("../scenarios/obstacles-crossing.json"));
    let run = |wa: f64| {
        let req = with_option(&base, "acceleration_weight", serde_json::json!(wa));
        let r = plan(&req).unwrap();
        assert_eq!(r.status, "intercepted", "wa {wa}: {:?}", r.metrics);
        assert_eq!(r.metrics.collisions, 0, "wa {wa}");
        limits_hold(&r.trajectory, &req.limits).unwrap();
        (
            r.metrics.t_intercept.unwrap(),
            r.metrics.rms_acceleration,
            r.solver["workspace_builds"].as_u64(),
        )
    };
    let (t0, a0, _) = run(0.0);
    let (t1, a1, builds) = run(10.0);
    eprintln!("wa 0: T {t0:.3} rms a {a0:.3}; wa 10: T {t1:.3} rms a {a1:.3}");
    assert!(a1 < 0.5 * a0, "rms acceleration {a1} vs {a0}");
    assert!((t1 - t0).abs() <= 0.03 * t0, "T {t1} vs {t0}");
    assert_eq!(builds, Some(1));
}

/// Dev diagnostic (run with `--ignored --nocapture`; `BARRIER_SCENES=n`, default 20,
/// `BARRIER_SEED`, default the bench's `0x5eed_2026`; its `-- more` set is 40 of
/// `0x5eed_2027`): the closed-loop intercept time of the bench's random scenes with and
/// without `options.reseed`, with the steps that did not start from the warm seed.
#[test]
#[ignore]
fn dev_reseed_on_and_off() {
    let n: usize = env_or("BARRIER_SCENES", 20);
    let seed: u64 = std::env::var("BARRIER_SEED")
        .ok()
        .and_then(|s| u64::from_str_radix(s.trim_start_matches("0x"), 16).ok())
        .unwrap_or(0x5eed_2026);
    for (i, req) in barrier_scenes::random_scenes(n, seed, "")
        .into_iter()
        .enumerate()
    {
        let run = |reseed: bool| {
            let a = plan(&with_option(&req, "reseed", serde_json::json!(reseed))).unwrap();
            let seeds = &a.solver["seed_counts"];
            let warm = seeds["warm"].as_u64().unwrap_or(0);
            let all: u64 = seeds
                .as_object()
                .map_or(0, |m| m.values().filter_map(|v| v.as_u64()).sum());
            (
                a.status,
                a.metrics.t_intercept.unwrap_or(f64::NAN),
                a.metrics.collisions,
                all - warm,
            )
        };
        let (off, on) = (run(false), run(true));
        eprintln!(
            "scene {i:2}: off {} T {:.3} coll {} non-warm {} | on {} T {:.3} coll {} non-warm {} | on/off {:.3}",
            off.0, off.1, off.2, off.3, on.0, on.1, on.2, on.3, on.1 / off.1
        );
    }
}
