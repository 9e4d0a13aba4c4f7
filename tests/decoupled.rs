//! Integration tests of the decoupled controllers (`"planner":"decoupled"`): reduction
//! to the intercept solution without obstacles, computed switching around a static and
//! a moving obstacle with the mode of every segment, the smoothing filter's figures,
//! randomised scenes checked independently, and bad options rejected with the field
//! named.

#[path = "obstacle_check/mod.rs"]
mod obstacle_check;

use obstacle_check::{
    independent_check, limits_hold, min_true_clearance, request, scene, SceneRanges,
};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};
use pursuit::evaluate::{evaluate, Aim};
use pursuit::model::trajectory::{check_consistency, sample};
use pursuit::model::SegmentMode;
use pursuit::plan::intercept::{self, InterceptProblem, InterceptSettings};
use pursuit::plan::{plan, Weights};
use pursuit::wire::{PlanRequest, PlanResponse};

const FREE: &str = r#"{
  "pursuer": {"x": 0, "y": 0, "theta": 0},
  "limits": {"v_max": 1, "omega_max": 2},
  "target": {"x": 4, "y": 1.5, "vx": 0.1, "vy": 0.2},
  "planner": "decoupled"
}"#;

/// Without obstacles the planner stays in tracking mode and replays the intercept
/// solution: same intercept time within one ZOH step (0.02 s), same path within 1 cm.
#[test]
fn no_obstacle_reduces_to_the_intercept_solution() {
    let req = request(FREE);
    let resp = plan(&req).unwrap();
    assert_eq!(resp.status, "intercepted");
    let mut prob = InterceptProblem::new(
        req.pursuer,
        req.limits,
        req.target.unwrap(),
        Weights::default(),
    );
    prob.settings = InterceptSettings {
        output_dt: 0.02,
        ..InterceptSettings::default()
    };
    let sol = intercept::solve(&prob).unwrap();
    // capture time of the intercept solution's own trajectory (within the capture radius)
    let t_star = evaluate(
        &sol.trajectory,
        &Aim::Target(req.target.unwrap()),
        &[],
        0.05,
    )
    .t_intercept
    .unwrap();
    let t = resp.metrics.t_intercept.unwrap();
    assert!((t - t_star).abs() <= 0.02 + 1e-9, "T {t} vs T* {t_star}");
    for p in &resp.trajectory {
        let q = sample(&sol.trajectory, p.t).unwrap();
        assert!((p.x - q.x).hypot(p.y - q.y) < 0.01, "t = {}", p.t);
        assert_eq!(p.mode, Some(SegmentMode::Tracking));
    }
    assert_eq!(resp.solver["switches"], 0);
}

const STATIC: &str = r#"{
  "pursuer": {"x": 0, "y": 0, "theta": 1.5707963267948966},
  "limits": {"v_max": 1, "omega_max": 2},
  "target": {"x": -2, "y": 4, "vx": 0.2, "vy": 0.05},
  "obstacles": [{"shape": "circle", "x": -0.5, "y": 2, "radius": 0.3, "buffer": 0.1}],
  "planner": "decoupled",
  "options": {"time_limit": 20, "nodes": 24, "starts": 2, "polish": false}
}"#;

#[test]
fn switching_instants_are_computed_and_reported() {
    let req = request(STATIC);
    let r = plan(&req).unwrap();
    assert_eq!(r.status, "intercepted", "{:?}", r.metrics);
    assert_eq!(r.metrics.collisions, 0);
    let ev = &r.solver["events"][0];
    let t3 = ev["t3"].as_f64().unwrap();
    let delta = ev["delta"].as_f64().unwrap();
    let back = ev["t_switch_back"].as_f64().unwrap();
    let t_hit = ev["t_hit"].as_f64().unwrap();
    assert!(t3 <= t_hit && delta > 0.0 && back > t3, "{ev}");
    assert!(["left", "right"].contains(&ev["side"].as_str().unwrap()));
    // modes: tracking, then blending into avoidance, avoiding, blending, tracking
    let modes: Vec<SegmentMode> = r.trajectory.iter().filter_map(|p| p.mode).collect();
    assert!(modes.contains(&SegmentMode::Avoiding) && modes.contains(&SegmentMode::Blending));
    for p in &r.trajectory {
        if p.t > t3 + 1e-9 && p.t < back - ev["tau_out"].as_f64().unwrap() - 1e-9 {
            assert_eq!(p.mode, Some(SegmentMode::Avoiding), "t = {}", p.t);
        }
    }
    // smoothing figures: the filter lowers the peak slew rate of the turn rate
    let sm = &r.solver["smoothing"];
    let (s, h) = (
        sm["peak_slew_omega"].as_f64().unwrap(),
        sm["unsmoothed_peak_slew_omega"].as_f64().unwrap(),
    );
    assert!(s < h, "smoothed {s} vs unsmoothed {h}");
    // over the switching windows the filter lowers the turn-rate slew below the hard
    // switch's jump (not down to the limit: the blended controllers' own controls move
    // during the window, and τ is set from the jump at the window's start)
    let (sw, hw) = (
        sm["switch_peak_slew_omega"].as_f64().unwrap(),
        sm["unsmoothed_switch_peak_slew_omega"].as_f64().unwrap(),
    );
    assert!(sw < hw, "switch windows: smoothed {sw} vs unsmoothed {hw}");
    assert!(sm["max_deviation"].as_f64().unwrap() >= sm["rms_deviation"].as_f64().unwrap());
    assert!(r.metrics.extra.contains_key("smoothing_max_deviation"));
    let own = min_true_clearance(&r.trajectory, &req.obstacles);
    assert!(own > 0.0);
}

const CROSSING: &str = r#"{
  "pursuer": {"x": 0, "y": 0, "theta": 0},
  "limits": {"v_max": 1, "omega_max": 2, "a_max": 2, "alpha_max": 6},
  "target": {"x": 5, "y": 0, "vx": 0, "vy": 0},
  "obstacles": [{"shape": "circle", "x": 2.6, "y": -2.6, "radius": 0.3, "vx": 0, "vy": 1.0}],
  "planner": "decoupled",
  "options": {"time_limit": 25, "nodes": 24, "starts": 2, "polish": false}
}"#;

/// Plans `scene` (a decoupled request) after checking that the intercept solution alone
/// collides in it; asserts a collision-free intercept by the planner's count and ours,
/// the limits and the ZOH convention.
fn avoided(scene: &str) -> PlanResponse {
    let mut straight = request(scene);
    straight.planner = "intercept".into();
    assert!(
        plan(&straight).unwrap().metrics.collisions >= 1,
        "the straight intercept does not collide"
    );
    let req = request(scene);
    let r = plan(&req).unwrap();
    assert_eq!(r.status, "intercepted", "{:?}", r.solver["events"]);
    assert_eq!(r.metrics.collisions, 0);
    assert!(min_true_clearance(&r.trajectory, &req.obstacles) > 0.0);
    limits_hold(&r.trajectory, &req.limits).unwrap();
    let (err, ok) = check_consistency(&r.trajectory, &req.limits, 1e-9);
    assert!(err < 1e-9 && ok);
    r
}

#[test]
fn moving_obstacle_on_a_collision_course_is_avoided() {
    avoided(CROSSING);
}

/// Three static discs in a row across the straight path, overlapping (no gap to thread),
/// the middle one on the path: circling it alone runs into a neighbour's buffer, so the
/// anti-collision mode circles the cluster's enclosing disc and the run ends
/// intercepted with no boundary crossed.
const CLUSTER: &str = r#"{
  "pursuer": {"x": 0, "y": 0, "theta": 0},
  "limits": {"v_max": 1, "omega_max": 2},
  "target": {"x": 5, "y": 0, "vx": 0, "vy": 0},
  "obstacles": [
    {"shape": "circle", "x": 2.5, "y": -0.55, "radius": 0.3},
    {"shape": "circle", "x": 2.5, "y": 0.0, "radius": 0.3},
    {"shape": "circle", "x": 2.5, "y": 0.55, "radius": 0.3}
  ],
  "planner": "decoupled",
  "options": {"time_limit": 20, "nodes": 24, "starts": 2, "polish": false}
}"#;

#[test]
fn a_cluster_of_overlapping_discs_across_the_path_is_passed() {
    let r = avoided(CLUSTER);
    // the avoidance went around the group, not one disc of it
    let events = r.solver["events"].as_array().unwrap();
    assert!(
        events
            .iter()
            .any(|e| e["group"].as_array().is_some_and(|g| g.len() >= 2)),
        "{events:?}"
    );
}

#[test]
fn bad_options_are_rejected_with_the_field_named() {
    let cases = [
        (r#""step": 0"#, "options.step"),
        (r#""orbit_margin": -1"#, "options.orbit_margin"),
        (r#""smoothing": "yes""#, "options.smoothing"),
        (r#""max_switches": -2"#, "options.max_switches"),
        (r#""step": 0.001, "time_limit": 3000"#, "options.time_limit"),
        (r#""nodes": 3"#, "options.nodes"),
    ];
    for (opt, field) in cases {
        let json = FREE.replace(
            r#""planner": "decoupled""#,
            &format!(r#""planner": "decoupled", "options": {{{opt}}}"#),
        );
        let err = plan(&request(&json)).unwrap_err();
        assert_eq!(err.field, field, "{opt}");
    }
    let mut none = request(FREE);
    none.target = None;
    assert_eq!(plan(&none).unwrap_err().field, "target");
}

/// Randomised scenes: up to two circles, moving or not, between the pursuer and the
/// target.
fn case() -> impl Strategy<Value = PlanRequest> {
    let ranges = SceneRanges {
        target_dist: 3.0..4.5,
        target_speed: 0.2,
        lateral: 0.5,
        radius: 0.15..0.35,
        obstacle_speed: 0.3,
        count: 1..3,
        polygons: false,
        rates: false,
    };
    // cheaper intercept solves keep the debug test fast
    scene(
        ranges,
        "decoupled",
        r#""time_limit": 20, "nodes": 16, "starts": 1, "polish": false"#,
    )
}

proptest! {
    #![proptest_config(Config {
        cases: 16,
        rng_seed: RngSeed::Fixed(0xdec0_0b1e),
        failure_persistence: None,
        ..Config::default()
    })]

    #[test]
    fn randomised_scenes_agree_with_an_independent_check(req in case()) {
        let r = plan(&req).unwrap();
        let collided = r.status == "collided" || r.status == "collision-unavoidable";
        independent_check(&req, &r, collided)?;
        prop_assert!(r.trajectory.iter().all(|p| p.mode.is_some()));
    }
}

/// The decoupled replanner carries its plan forward: where no event happened (the
/// state on the predicted path, the world unchanged) a warm replan solves nothing and
/// gives the same plan as a cold replan of the same situation, within the replanner's
/// own drift tolerance (the capture radius, at least 2 cm: what it does not count as
/// an event) — over the tracking part: the cold replan plans a pending avoidance anew
/// from its own instant, the warm one keeps the switch it planned.
#[test]
fn a_warm_replan_without_event_matches_a_cold_replan() {
    use pursuit::plan::replan::closed_loop::{aim_at, obstacles_at};
    use pursuit::plan::replan::{replanner, ReplanInput};
    use pursuit::plan::{PlannerKind, Scene};
    const OFF_PATH: &str = r#"{
      "pursuer": {"x": 0, "y": 0, "theta": 0},
      "limits": {"v_max": 1, "omega_max": 2},
      "target": {"x": 4, "y": 1.5, "vx": 0.1, "vy": 0.2},
      "obstacles": [{"shape": "circle", "x": 1.0, "y": -2.0, "radius": 0.3}],
      "planner": "decoupled"
    }"#;
    for text in [FREE, OFF_PATH] {
        let req = request(text);
        let scene = Scene::from_request(&req).unwrap();
        let mut warm = replanner(PlannerKind::Decoupled, &scene).unwrap();
        let mut cold = replanner(PlannerKind::Decoupled, &scene).unwrap();
        let input = |t0: f64, state| ReplanInput {
            t0,
            state,
            aim: aim_at(&scene.aim, t0),
            obstacles: &[],
        };
        let obstacles0 = obstacles_at(&scene.obstacles, 0.0);
        let first = warm
            .replan(&ReplanInput {
                obstacles: &obstacles0,
                ..input(0.0, scene.pursuer)
            })
            .unwrap();
        assert!(!first.warm);
        // 0.1 s on along the plan (held control of the segment before)
        let t0 = 0.1;
        let p = sample(&first.trajectory, t0).unwrap();
        let before = sample(&first.trajectory, t0 - 1e-9).unwrap();
        let mut s = p;
        (s.v, s.omega) = (before.v, before.omega);
        let obstacles = obstacles_at(&scene.obstacles, t0);
        let inp = ReplanInput {
            obstacles: &obstacles,
            ..input(t0, s)
        };
        let w = warm.replan(&inp).unwrap();
        assert!(w.warm);
        assert_eq!(w.solver["event"], serde_json::Value::Null, "{}", w.solver);
        assert_eq!(w.iterations, 0, "no solve without an event");
        let c = cold.replan(&inp).unwrap();
        assert!(!c.warm);
        let tracking_until = |tr: &[pursuit::model::TrajectoryPoint]| {
            tr.iter()
                .find(|q| q.mode != Some(SegmentMode::Tracking))
                .or(tr.last())
                .unwrap()
                .t
        };
        let horizon = tracking_until(&w.trajectory).min(tracking_until(&c.trajectory));
        assert!(horizon >= 1.0, "plans track for {horizon} s");
        let tol = pursuit::plan::decoupled::drift_tolerance(scene.capture_radius);
        let mut worst: f64 = 0.0;
        for q in w.trajectory.iter().filter(|q| q.t <= horizon) {
            let r = sample(&c.trajectory, q.t).unwrap();
            worst = worst.max((q.x - r.x).hypot(q.y - r.y));
        }
        assert!(
            worst < tol,
            "warm and cold plans {worst} m apart (tolerance {tol} m)"
        );
    }
}

/// A replanner with a real-time budget (`options.replan_budget`) that is never
/// exceeded answers exactly as the synchronous one: the same flown closed loop.
#[test]
fn a_budgeted_replanner_in_time_flies_the_synchronous_run() {
    use pursuit::plan::replan::closed_loop::{self, LoopSettings};
    use pursuit::plan::replan::replanner;
    use pursuit::plan::{PlannerKind, Scene};
    let text = r#"{
      "pursuer": {"x": 0, "y": 0, "theta": 0},
      "limits": {"v_max": 1, "omega_max": 2},
      "target": {"x": 4, "y": 1.5, "vx": 0.1, "vy": 0.2},
      "obstacles": [{"shape": "circle", "x": 2.0, "y": 0.9, "radius": 0.3}],
      "planner": "decoupled"
    }"#;
    let scene = Scene::from_request(&request(text)).unwrap();
    let mut budgeted = scene.clone();
    budgeted
        .options
        .0
        .insert("replan_budget".into(), serde_json::json!(10.0));
    let settings = LoopSettings {
        update_period: 0.1,
        time_limit: 30.0,
        capture_radius: scene.capture_radius,
    };
    let mut plain = replanner(PlannerKind::Decoupled, &scene).unwrap();
    let mut bounded = replanner(PlannerKind::Decoupled, &budgeted).unwrap();
    let a = closed_loop::run(&scene, plain.as_mut(), &settings, None).unwrap();
    let b = closed_loop::run(&scene, bounded.as_mut(), &settings, None).unwrap();
    assert!(a.t_intercept.is_some());
    assert_eq!(a, b);
    let bad = {
        let mut s = scene.clone();
        s.options
            .0
            .insert("replan_budget".into(), serde_json::json!(-1));
        replanner(PlannerKind::Decoupled, &s).err().unwrap()
    };
    assert_eq!(bad.field, "options.replan_budget");
}
