//! Potential-field path search (chapter 2): closed forms, derivative checks, the four
//! methods' behaviour, failure reporting, trajectories and bad input.

use pursuit::model::trajectory::check_consistency;
use pursuit::model::{Limits, Obstacle, State, Vec2};
use pursuit::plan::potential::{
    self, search, CriticalPoint, FieldParams, Method, Outcome, PotentialController, PotentialField,
    Run, SearchParams, SearchResult,
};
use pursuit::plan::{plan, PlannerKind, Scene};
use pursuit::wire::{parse_json, PlanRequest};
use rand::{Rng, SeedableRng};
use serde_json::{json, Value};

const POPULATED: &str = include_str!("../scenarios/path-search-populated.json");
const SPARSE: &str = include_str!("../scenarios/path-search-sparse.json");

fn request(v: Value) -> PlanRequest {
    serde_json::from_value(v).expect("valid request JSON")
}

fn with_method(text: &str, method: &str) -> PlanRequest {
    let mut v: Value = serde_json::from_str(text).unwrap();
    v["options"]["method"] = json!(method);
    request(v)
}

fn search_of(req: &PlanRequest) -> SearchResult {
    let scene = Scene::from_request(req).unwrap();
    match potential::solve(&scene).unwrap().run {
        Run::Search(r) => r.search,
        Run::Reactive(_) => panic!("expected a search"),
    }
}

#[test]
fn no_obstacles_every_method_goes_straight() {
    let (gx, gy) = (6.0, -3.0);
    let heading = f64::atan2(gy, gx);
    for m in Method::NAMES {
        let req = request(json!({
            "pursuer": {"x": 0.0, "y": 0.0, "theta": heading},
            "limits": {"v_max": 1.0, "omega_max": 2.0},
            "goal": {"x": gx, "y": gy}, "obstacles": [],
            "planner": "potential", "options": {"method": m}
        }));
        let s = search_of(&req);
        assert_eq!(s.outcome, Outcome::Converged, "{m}");
        for w in s.path.windows(2) {
            let d = w[1] - w[0];
            assert!(
                (d.y.atan2(d.x) - heading).abs() < 1e-9,
                "{m}: heading changes"
            );
        }
        let dist = (gx * gx + gy * gy).sqrt();
        let left = (s.path.last().unwrap() - Vec2::new(gx, gy)).norm();
        assert!(left <= 0.05);
        assert!((s.path_length() - (dist - left)).abs() < 1e-9, "{m}");
        assert!(s.turning() < 1e-9);
        // The followed trajectory is straight too and ends at the goal.
        let resp = plan(&req).unwrap();
        assert_eq!(resp.status, "converged");
        assert!(resp.metrics.turning < 1e-9, "{m}: {}", resp.metrics.turning);
        assert!(resp.metrics.final_error <= 0.05 + 1e-9);
        assert!((resp.metrics.path_length - (dist - 0.05)).abs() < 0.02);
    }
}

#[test]
fn level_curves_without_obstacles_are_circles() {
    let goal = Vec2::new(1.5, -0.5);
    let f = PotentialField::new(goal, vec![], FieldParams::default());
    for r in [0.1, 1.0, 3.7] {
        let v0 = f.value(goal + Vec2::new(r, 0.0));
        assert!((v0 - 0.5 * r * r).abs() < 1e-12);
        for k in 0..24 {
            let a = k as f64 * 0.2618;
            let p = goal + Vec2::new(r * a.cos(), r * a.sin());
            assert!((f.value(p) - v0).abs() <= 1e-12 * v0.max(1.0));
            // The descent direction points at the goal (orthogonal to the circle).
            let g = f.gradient(p);
            assert!((g - (p - goal)).norm() < 1e-12);
        }
    }
}

#[test]
fn gradient_and_hessian_match_finite_differences() {
    let obstacles = vec![
        Obstacle::circle(2.0, 1.0, 0.5),
        Obstacle::polygon(vec![[4.0, -1.0], [5.0, -1.2], [5.2, 0.3], [4.1, 0.2]]).with_buffer(0.2),
        Obstacle::circle(3.0, 2.6, 0.4).with_buffer(0.0),
    ];
    let params = FieldParams {
        attractive_gain: 0.7,
        repulsive_gain: 0.3,
        influence_distance: 1.2,
    };
    let f = PotentialField::from_obstacles(Vec2::new(6.0, 1.0), &obstacles, 0.0, params);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut inside_zones = 0;
    let h = 1e-6;
    for _ in 0..400 {
        let p = Vec2::new(rng.random_range(0.0..7.0), rng.random_range(-2.0..4.0));
        let rho = f.representative_clearance(p);
        // Skip the kink at ρ₀ and the tiny handover region: the field is C¹ there.
        if rho < 0.02
            || f.repellers().iter().any(|r| {
                ((p - r.center).norm() - r.radius - params.influence_distance).abs() < 1e-3
            })
        {
            continue;
        }
        if rho < params.influence_distance {
            inside_zones += 1;
        }
        let e = f.evaluate(p);
        for i in 0..2 {
            let mut dp = Vec2::zeros();
            dp[i] = h;
            let fd = (f.value(p + dp) - f.value(p - dp)) / (2.0 * h);
            assert!(
                (fd - e.gradient[i]).abs() <= 1e-6 * (1.0 + fd.abs()),
                "gradient at {p:?}: {fd} vs {}",
                e.gradient[i]
            );
            let gd = (f.gradient(p + dp) - f.gradient(p - dp)) / (2.0 * h);
            for j in 0..2 {
                assert!(
                    (gd[j] - e.hessian[(j, i)]).abs() <= 1e-5 * (1.0 + gd[j].abs()),
                    "hessian at {p:?}"
                );
            }
        }
        assert!((e.hessian[(0, 1)] - e.hessian[(1, 0)]).abs() < 1e-9);
    }
    assert!(
        inside_zones > 50,
        "only {inside_zones} samples in influence zones"
    );
}

#[test]
fn every_method_converges_on_a_convex_field() {
    // A stiffer well, an obstacle whose influence stays clear of the way: the field
    // is convex along the whole path.
    let obstacles = [Obstacle::circle(0.0, 6.0, 0.5)];
    for m in Method::ALL {
        for start in [
            Vec2::new(-3.0, -2.0),
            Vec2::new(4.0, 1.0),
            Vec2::new(0.3, -4.0),
        ] {
            let f = PotentialField::from_obstacles(
                Vec2::new(1.0, 0.5),
                &obstacles,
                0.0,
                FieldParams {
                    attractive_gain: 4.0,
                    ..Default::default()
                },
            );
            let p = SearchParams {
                method: m,
                ..Default::default()
            };
            let r = search(&f, start, 0.05, &p);
            assert_eq!(r.outcome, Outcome::Converged, "{m:?} from {start:?}");
            let need = ((start - f.goal()).norm() - 0.05) / p.max_step;
            assert!(
                (r.iterations as f64) <= need.ceil() + 3.0,
                "{m:?}: {} iterations",
                r.iterations
            );
        }
    }
}

#[test]
fn gradient_descent_oscillates_more_than_lm_in_a_populated_field() {
    let gd = search_of(&with_method(POPULATED, "gd"));
    let lm = search_of(&with_method(POPULATED, "lm"));
    assert!(gd.converged() && lm.converged());
    assert!(
        gd.turning() > 1.3 * lm.turning(),
        "turning gd {} lm {}",
        gd.turning(),
        lm.turning()
    );
}

#[test]
fn newton_reports_an_indefinite_hessian() {
    let req = request(json!({
        "pursuer": {"x": 0.8, "y": 0.0, "theta": 1.57},
        "limits": {"v_max": 1.0, "omega_max": 2.0},
        "goal": {"x": 0.8, "y": 5.0},
        "obstacles": [{"shape": "circle", "x": 0.0, "y": 0.0, "radius": 0.4}],
        "planner": "potential", "options": {"method": "newton"}
    }));
    let resp = plan(&req).unwrap();
    assert_eq!(resp.status, "indefinite-hessian");
    assert_eq!(resp.solver["outcome"], "indefinite-hessian");
    assert_eq!(resp.metrics.extra["converged"], false);
    assert!(!resp.trajectory.is_empty());
    let mut lm = req.clone();
    lm.options = Some(json!({"method": "lm"}).as_object().unwrap().clone());
    assert_eq!(plan(&lm).unwrap().status, "converged");
}

#[test]
fn goal_behind_a_wide_obstacle_is_a_reported_local_minimum() {
    for m in Method::NAMES {
        let req = request(json!({
            "pursuer": {"x": 0.0, "y": 0.0, "theta": 0.0},
            "limits": {"v_max": 1.0, "omega_max": 2.0},
            "goal": {"x": 7.0, "y": 0.0},
            "obstacles": [{"shape": "circle", "x": 3.5, "y": 0.0, "radius": 1.5}],
            "planner": "potential", "options": {"method": m}
        }));
        let s = search_of(&req);
        assert_eq!(s.outcome, Outcome::LocalMinimum, "{m}: {}", s.detail);
        assert_eq!(s.critical_point, Some(CriticalPoint::Saddle), "{m}");
        assert!(s.iterations < 2000);
        let last = *s.path.last().unwrap();
        assert!(last.x < 2.0 && last.y.abs() < 1e-9);
        let resp = plan(&req).unwrap();
        assert_eq!(resp.status, "local-minimum");
        assert!(resp.metrics.t_intercept.is_none());
        let (err, ok) = check_consistency(&resp.trajectory, &req.limits, 1e-9);
        assert!(err < 1e-9 && ok);
    }
}

#[test]
fn a_trap_is_reported_not_looped_on() {
    // A cup of three discs open away from the goal: a true local minimum inside.
    let req = request(json!({
        "pursuer": {"x": 0.0, "y": 0.0, "theta": 0.0},
        "limits": {"v_max": 1.0, "omega_max": 2.0},
        "goal": {"x": 6.0, "y": 0.3},
        "obstacles": [
            {"shape": "circle", "x": 1.6, "y": 0.0, "radius": 0.6},
            {"shape": "circle", "x": 1.0, "y": 1.3, "radius": 0.6},
            {"shape": "circle", "x": 1.0, "y": -1.3, "radius": 0.6}
        ],
        "planner": "potential", "options": {"method": "gd", "max_iterations": 500}
    }));
    for m in Method::NAMES {
        let mut r = req.clone();
        r.options
            .as_mut()
            .unwrap()
            .insert("method".into(), json!(m));
        let resp = plan(&r).unwrap();
        assert_ne!(resp.status, "converged", "{m}");
        assert!(resp.metrics.iterations <= 500);
        assert_eq!(resp.metrics.collisions, 0);
    }
}

#[test]
fn planned_trajectories_obey_the_convention_and_limits() {
    for (text, m) in [(SPARSE, "lm"), (POPULATED, "gd"), (SPARSE, "newton")] {
        let mut req = with_method(text, m);
        for limits in [
            req.limits,
            Limits {
                v_max: 0.6,
                omega_max: 1.0,
                a_max: Some(0.8),
                alpha_max: Some(3.0),
            },
        ] {
            req.limits = limits;
            let resp = plan(&req).unwrap();
            assert_eq!(resp.status, "converged", "{m}");
            let (err, ok) = check_consistency(&resp.trajectory, &limits, 1e-9);
            assert!(err < 1e-9 && ok, "{m}: err {err}");
            for w in resp.trajectory.windows(2) {
                let dt = w[1].t - w[0].t;
                assert!(dt > 0.0);
                if let (Some(a), true) = (limits.a_max, w[1].t < resp.trajectory.last().unwrap().t)
                {
                    assert!((w[1].v - w[0].v).abs() <= a * dt + 1e-9);
                }
            }
            assert!(resp.metrics.t_intercept.is_some());
            assert!(resp.metrics.final_error <= 0.05 + 1e-9);
            assert_eq!(resp.metrics.collisions, 0);
            assert!(resp.metrics.peak_velocity <= limits.v_max + 1e-12);
            assert!(resp.metrics.extra["search_min_clearance"].as_f64().unwrap() > 0.0);
            assert_eq!(
                resp.metrics.iterations,
                resp.solver["iterations"].as_u64().unwrap() as usize
            );
        }
    }
}

#[test]
fn moving_target_is_chased_reactively() {
    let req = request(json!({
        "pursuer": {"x": 0.0, "y": 0.0, "theta": 0.0},
        "limits": {"v_max": 1.0, "omega_max": 2.0},
        "target": {"x": 4.0, "y": 2.0, "vx": 0.3, "vy": -0.1},
        "obstacles": [{"shape": "circle", "x": 2.5, "y": 1.0, "radius": 0.4, "vx": 0.05}],
        "planner": "potential"
    }));
    let resp = plan(&req).unwrap();
    assert_eq!(resp.status, "intercepted");
    assert_eq!(resp.solver["mode"], "reactive");
    let t = resp.metrics.t_intercept.unwrap();
    assert!(t > 3.0 && t < 30.0);
    let (err, ok) = check_consistency(&resp.trajectory, &req.limits, 1e-9);
    assert!(err < 1e-9 && ok);
    assert_eq!(resp.metrics.collisions, 0);
    // A goal can be approached reactively too.
    let goal = request(json!({
        "pursuer": {"x": 0.0, "y": 0.0, "theta": 2.0},
        "limits": {"v_max": 1.0, "omega_max": 2.0},
        "goal": {"x": 3.0, "y": -1.0}, "obstacles": [],
        "planner": "potential", "options": {"mode": "reactive", "time_limit": 20.0}
    }));
    let resp = plan(&goal).unwrap();
    assert_eq!(resp.status, "converged");
    assert!(resp.metrics.final_error <= 0.05 + 1e-9);
}

#[test]
fn controller_commands_stay_within_limits() {
    let limits = Limits {
        v_max: 0.8,
        omega_max: 1.5,
        a_max: Some(1.0),
        alpha_max: None,
    };
    let mut c = PotentialController::new(FieldParams::default(), limits, Default::default());
    let obstacles = [Obstacle::circle(1.0, 0.2, 0.3).moving(0.1, 0.0)];
    let s = State {
        x: 0.0,
        y: 0.0,
        theta: 3.0,
        v: 0.5,
        omega: 0.0,
    };
    for (t, target) in [
        (0.0, Vec2::new(5.0, 0.0)),
        (0.05, Vec2::new(5.01, 0.0)),
        (0.1, Vec2::new(f64::NAN, 0.0)),
    ] {
        let (v, w) = c.command(t, &s, target, &obstacles);
        assert!(limits.admits(v, w, 1e-12) && (v - s.v).abs() <= 0.05 + 1e-12);
    }
}

#[test]
fn invalid_input_is_rejected_with_the_field_named() {
    let base = json!({
        "pursuer": {"x": 0.0, "y": 0.0, "theta": 0.0},
        "limits": {"v_max": 1.0, "omega_max": 2.0},
        "goal": {"x": 3.0, "y": 1.0},
        "obstacles": [{"shape": "circle", "x": 1.5, "y": 0.5, "radius": 0.3}],
        "planner": "potential"
    });
    type Edit = Box<dyn Fn(&mut Value)>;
    let cases: Vec<(Edit, &str)> = vec![
        (
            Box::new(|v| v["obstacles"][0]["radius"] = json!(-0.3)),
            "obstacles[0].radius",
        ),
        (
            Box::new(|v| v["options"] = json!({"method": "bfgs"})),
            "options.method",
        ),
        (
            Box::new(|v| v["options"] = json!({"max_step": -1.0})),
            "options.max_step",
        ),
        (
            Box::new(|v| v["options"] = json!({"repulsive_gain": "lots"})),
            "options.repulsive_gain",
        ),
        (
            Box::new(|v| v["options"] = json!({"max_iterations": 0})),
            "options.max_iterations",
        ),
        (
            Box::new(|v| v["options"] = json!({"influence_distance": 0.0})),
            "options.influence_distance",
        ),
        (
            Box::new(|v| v["limits"]["v_max"] = json!(0.0)),
            "limits.v_max",
        ),
        (
            Box::new(|v| {
                v.as_object_mut().unwrap().remove("goal");
            }),
            "goal",
        ),
        (
            Box::new(|v| {
                v["target"] = json!({"x": 1.0, "y": 1.0, "vx": 0.0, "vy": 0.0});
                v.as_object_mut().unwrap().remove("goal");
                v["options"] = json!({"mode": "search"});
            }),
            "options.mode",
        ),
        (Box::new(|v| v["planner"] = json!("potentials")), "planner"),
    ];
    for (edit, field) in cases {
        let mut v = base.clone();
        edit(&mut v);
        let err = plan(&request(v)).unwrap_err();
        assert_eq!(err.field, field, "{err}");
    }
    // A bare NaN token in the body is caught by the parser with the field named.
    let body = r#"{"pursuer":{"x":NaN,"y":0,"theta":0},"limits":{"v_max":1,"omega_max":2},
                  "goal":{"x":1,"y":1},"obstacles":[],"planner":"potential"}"#;
    assert!(parse_json::<PlanRequest>(body.as_bytes()).is_err());
    let scene_err = Scene::from_request(&request(json!({
        "pursuer": {"x": 0.0, "y": 0.0, "theta": 0.0},
        "limits": {"v_max": 1.0, "omega_max": 2.0},
        "goal": {"x": 1.0, "y": 1.0},
        "obstacles": [{"shape": "polygon", "vertices": [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]}],
        "planner": "potential"
    })))
    .unwrap_err();
    assert_eq!(scene_err.field, "obstacles[0].vertices");
    assert_eq!(PlannerKind::Potential.as_str(), "potential");
}

#[test]
fn random_scenes_never_panic_and_stay_consistent() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
    for case in 0..20 {
        let n = rng.random_range(0..8);
        let obstacles: Vec<Value> = (0..n)
            .map(|_| {
                json!({"shape": "circle", "x": rng.random_range(-1.0..6.0),
                       "y": rng.random_range(-3.0..3.0), "radius": rng.random_range(0.1..0.9)})
            })
            .collect();
        let m = Method::NAMES[case % 4];
        let req = request(json!({
            "pursuer": {"x": 0.0, "y": 0.0, "theta": rng.random_range(-3.0..3.0)},
            "limits": {"v_max": rng.random_range(0.2..2.0), "omega_max": rng.random_range(0.5..3.0)},
            "goal": {"x": rng.random_range(2.0..7.0), "y": rng.random_range(-3.0..3.0)},
            "obstacles": obstacles, "planner": "potential",
            "options": {"method": m, "max_iterations": 600}
        }));
        let resp = plan(&req).unwrap();
        assert!(!resp.trajectory.is_empty());
        let (err, ok) = check_consistency(&resp.trajectory, &req.limits, 1e-9);
        assert!(err < 1e-9 && ok, "case {case}");
        assert!(resp.metrics.iterations <= 600);
        assert!(serde_json::to_string(&resp).is_ok());
    }
}
