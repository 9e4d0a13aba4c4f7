//! Optimal intercept (chapter 3): closed forms, Pontryagin residuals, direct/indirect
//! agreement, weight effects, fixed vs free terminal time, lower bound, unbounded and
//! infeasible cases, request validation and the planner / CLI entry points.

use pursuit::model::trajectory::check_consistency;
use pursuit::model::{Limits, State, TargetMotion, Vec2};
use pursuit::plan::intercept::{
    intercept_time, lower_bound, solve, InterceptProblem, InterceptSolution, InterceptStatus,
};
use pursuit::plan::Weights;
use pursuit::wire::{parse_json, InterceptRequest, PlanRequest};

/// A problem with modest settings so the suite stays fast in debug builds.
fn problem(st: State, l: Limits, tg: TargetMotion, w: Weights) -> InterceptProblem {
    let mut p = InterceptProblem::new(st, l, tg, w);
    p.settings.nodes = 24;
    p.settings.refine = 1;
    p.settings.shooting_steps = 800;
    p
}

/// [`problem`] from rest at the origin heading along +x, with `v_max` 1 m/s and
/// `omega_max` 1 rad/s.
fn unit_problem(tg: TargetMotion, w: Weights) -> InterceptProblem {
    problem(State::at_rest(0.0, 0.0, 0.0), Limits::new(1.0, 1.0), tg, w)
}

fn crossing() -> InterceptProblem {
    problem(
        State::at_rest(0.0, 0.0, 0.0),
        Limits::new(2.0, 2.0),
        TargetMotion::constant_velocity(3.0, 1.5, -0.2, 0.4),
        Weights::default(),
    )
}

/// Checks what every feasible answer must satisfy, recomputed from the trajectory.
fn check_answer(p: &InterceptProblem, s: &InterceptSolution) {
    assert!(s.feasible, "{:?}", s.reason);
    let t = s.t_intercept.unwrap();
    let lb = s.lower_bound.unwrap();
    assert!(t >= lb - 1e-9, "T {t} < lower bound {lb}");
    let tr = &s.trajectory;
    assert_eq!(tr[0].t, 0.0);
    assert!((tr[0].x - p.pursuer.x).abs() < 1e-12 && (tr[0].y - p.pursuer.y).abs() < 1e-12);
    assert!((tr.last().unwrap().t - t).abs() < 1e-9);
    let (mismatch, within) = check_consistency(tr, &p.limits, 1e-9);
    assert!(
        mismatch < 1e-9 && within,
        "ZOH mismatch {mismatch}, limits {within}"
    );
    let end = tr.last().unwrap().position();
    let err = (end - p.target.position(t)).norm();
    assert!(err < p.settings.capture_radius, "final error {err}");
    let ip = s.intercept_point.unwrap();
    assert!((ip - p.target.position(t)).norm() < 1e-12);
    // The cost split is consistent and recomputable.
    let c = pursuit::plan::intercept::trajectory_cost(tr, &p.target, &p.weights);
    assert!((c.total - s.cost.total).abs() < 1e-9 * (1.0 + c.total));
    assert!((s.cost.time + s.cost.tracking + s.cost.effort - s.cost.total).abs() < 1e-9);
}

#[test]
fn stationary_target_dead_ahead_matches_closed_form() {
    for (w, d, vmax) in [
        (Weights::default(), 2.0, 3.0),
        (
            Weights {
                wt: 1.0,
                wd: 2.0,
                wv: 0.5,
                wb: 0.0,
            },
            1.5,
            4.0,
        ),
    ] {
        let p = problem(
            State::at_rest(1.0, -1.0, 0.0),
            Limits::new(vmax, 2.0),
            TargetMotion::stationary(1.0 + d, -1.0),
            w,
        );
        let s = solve(&p).unwrap();
        check_answer(&p, &s);
        assert_eq!(s.status, InterceptStatus::Solved);
        let k = (w.wd / w.wv).sqrt();
        let t_star = (d * k * (w.wv / w.wt).sqrt()).asinh() / k;
        let t = s.t_intercept.unwrap();
        assert!((t - t_star).abs() < 1e-6, "T {t} vs closed form {t_star}");
        // v stays below v_max (the closed form's premise) and the path is straight.
        assert!(s.trajectory.iter().all(|q| q.v < vmax - 1e-6));
        assert!(s.trajectory.iter().all(|q| (q.y + 1.0).abs() < 1e-9));
        // Free time, autonomous, stationary target: H ≡ 0 along the path.
        let r = s.residuals;
        assert!(r.hamiltonian_variation.unwrap() < 1e-6, "{r:?}");
        assert!(r.transversality.unwrap() < 1e-6, "{r:?}");
        assert!(s.solver["polished"] == true);
    }
}

#[test]
fn crossing_and_behind_targets_converge_with_small_residuals() {
    let cases = [
        crossing(),
        // Target behind the pursuer.
        unit_problem(
            TargetMotion::constant_velocity(-3.0, 0.5, 0.0, 0.3),
            Weights::default(),
        ),
        // Target faster than the pursuer along one axis, coming closer.
        problem(
            State::at_rest(0.0, 0.0, 0.0),
            Limits::new(1.0, 1.5),
            TargetMotion::constant_velocity(5.0, -2.0, -1.0, 1.2),
            Weights::default(),
        ),
        // Manoeuvring target.
        problem(
            State::at_rest(0.0, 0.0, 0.5),
            Limits::new(1.0, 1.0),
            TargetMotion {
                x: 3.0,
                y: 2.0,
                vx: 0.5,
                vy: 0.0,
                turn_rate: 0.4,
            },
            Weights::default(),
        ),
    ];
    for p in cases {
        // The default cold solve (shooting from the geometric seed when it is
        // accepted) and the direct-then-polish route reach the same extremal.
        let seeded = solve(&p).unwrap();
        check_answer(&p, &seeded);
        assert_eq!(seeded.status, InterceptStatus::Solved);
        assert!(
            seeded.solver["polished"] == true,
            "{}",
            seeded.solver["polish"]
        );
        let mut p = p;
        p.settings.seed = false;
        let s = solve(&p).unwrap();
        check_answer(&p, &s);
        assert_eq!(s.status, InterceptStatus::Solved);
        assert!(rel(seeded.t_intercept.unwrap(), s.t_intercept.unwrap()) < 1e-6);
        assert!(rel(seeded.cost.total, s.cost.total) < 1e-6);
        assert!(s.solver["polished"] == true, "{}", s.solver["polish"]);
        // The direct transcription converges on its own from the cold-start guesses
        // (with the polish, a first-pass iterate may already seed the extremal).
        let mut direct_only = p.clone();
        direct_only.settings.polish = false;
        let d = solve(&direct_only).unwrap();
        assert!(
            d.solver["direct"]["converged"] == true,
            "{}",
            d.solver["direct"]
        );
        let r = s.residuals;
        let t = s.t_intercept.unwrap();
        assert!(r.boundary < 1e-6, "{r:?}");
        assert!(r.lambda_theta_t.unwrap() < 1e-6, "{r:?}");
        assert!(r.transversality.unwrap() < 1e-6, "{r:?}");
        // Direct (ZOH, 24 nodes) and indirect (continuous) solutions agree.
        assert!(r.direct_indirect_t.unwrap() < 0.01 * t, "{r:?}");
        assert!(r.direct_indirect_cost.unwrap() < 5e-3, "{r:?}");
        assert!(s.residuals.trajectory_final_error < 1e-3);
    }
}

#[test]
fn weights_effects_on_the_sweep() {
    // Larger wv lengthens T and raises the total cost; larger wd speeds intercept up.
    let mut prev: Option<(f64, f64)> = None;
    for wv in [0.25, 1.0, 4.0] {
        let mut p = crossing();
        p.weights.wv = wv;
        let s = solve(&p).unwrap();
        check_answer(&p, &s);
        let (t, c) = (s.t_intercept.unwrap(), s.cost.total);
        if let Some((tp, cp)) = prev {
            assert!(t > tp, "T not increasing in wv: {tp} -> {t}");
            assert!(c > cp, "cost not increasing in wv: {cp} -> {c}");
        }
        prev = Some((t, c));
    }
    let mut prev_t: Option<f64> = None;
    for wd in [0.25, 1.0, 4.0] {
        let mut p = crossing();
        p.weights.wd = wd;
        let s = solve(&p).unwrap();
        let t = s.t_intercept.unwrap();
        if let Some(tp) = prev_t {
            assert!(t < tp, "T not decreasing in wd: {tp} -> {t}");
        }
        prev_t = Some(t);
    }
}

#[test]
fn fixed_time_at_the_free_optimum_matches_it() {
    let p = crossing();
    let free = solve(&p).unwrap();
    let t = free.t_intercept.unwrap();
    let mut q = crossing();
    q.horizon = Some(t);
    let fixed = solve(&q).unwrap();
    check_answer(&q, &fixed);
    assert!((fixed.t_intercept.unwrap() - t).abs() < 1e-12);
    assert!((fixed.cost.total - free.cost.total).abs() < 1e-5 * free.cost.total);
    // Same path: compare positions at matching times.
    for (a, b) in free.trajectory.iter().zip(&fixed.trajectory).step_by(10) {
        assert!((a.position() - b.position()).norm() < 1e-4);
    }
    // A longer fixed horizon costs more than the free optimum (which is optimal over T).
    q.horizon = Some(t + 1.5);
    let longer = solve(&q).unwrap();
    check_answer(&q, &longer);
    assert!(longer.cost.total > free.cost.total);
}

#[test]
fn lower_bound_formula_and_every_intercept_respects_it() {
    // Closed form: head-on approach of a slower target, (3 + 0.5t = t → 6 s) and a
    // crossing one (9 + 0.36 t² = t² → 3.75 s).
    let lb = lower_bound(
        Vec2::zeros(),
        1.0,
        &TargetMotion::constant_velocity(3.0, 0.0, 0.5, 0.0),
    );
    assert!((lb.unwrap() - 6.0).abs() < 1e-12);
    let lb = lower_bound(
        Vec2::zeros(),
        1.0,
        &TargetMotion::constant_velocity(3.0, 0.0, 0.0, 0.6),
    );
    assert!((lb.unwrap() - 3.75).abs() < 1e-12);
    // Deterministic spread of geometries: T ≥ lower bound every time.
    let mut rnd = pursuit::plan::intercept::cases::uniform_sequence(7);
    for _ in 0..4 {
        let tg = TargetMotion {
            x: 6.0 * rnd() - 3.0,
            y: 6.0 * rnd() - 3.0,
            vx: rnd() - 0.5,
            vy: rnd() - 0.5,
            turn_rate: if rnd() < 0.5 { 0.0 } else { rnd() - 0.5 },
        };
        let p = problem(
            State::at_rest(0.0, 0.0, 6.0 * rnd()),
            Limits::new(1.0, 1.0 + rnd()),
            tg,
            Weights::default(),
        );
        let s = solve(&p).unwrap();
        check_answer(&p, &s);
    }
}

#[test]
fn wt_zero_with_non_escaping_target_is_reported_unbounded() {
    let p = unit_problem(
        TargetMotion::stationary(3.0, 0.0),
        Weights {
            wt: 0.0,
            ..Weights::default()
        },
    );
    let s = solve(&p).unwrap();
    assert_eq!(s.status, InterceptStatus::Unbounded);
    assert!(!s.feasible);
    assert!(s.reason.as_deref().unwrap().contains("T → ∞"));
    // A turning target with wd = 0 revisits its circle: also unbounded.
    let p = unit_problem(
        TargetMotion {
            x: 2.0,
            y: 0.0,
            vx: 0.0,
            vy: 0.5,
            turn_rate: 0.5,
        },
        Weights {
            wt: 0.0,
            wd: 0.0,
            ..Weights::default()
        },
    );
    assert_eq!(solve(&p).unwrap().status, InterceptStatus::Unbounded);
    // wt = 0 with a target moving away has a finite optimum.
    let p = unit_problem(
        TargetMotion::constant_velocity(3.0, 0.0, 0.3, 0.0),
        Weights {
            wt: 0.0,
            ..Weights::default()
        },
    );
    let s = solve(&p).unwrap();
    check_answer(&p, &s);
}

#[test]
fn infeasible_cases_are_answers_not_errors() {
    // Faster target running away: no meeting time, no lower bound.
    let p = unit_problem(
        TargetMotion::constant_velocity(2.0, 0.0, 1.5, 0.0),
        Weights::default(),
    );
    let s = solve(&p).unwrap();
    assert!(!s.feasible && s.status == InterceptStatus::Infeasible);
    assert!(s.lower_bound.is_none() && s.t_intercept.is_none());
    assert!(s.reason.is_some());
    // Horizon shorter than the lower bound.
    let mut p = crossing();
    p.horizon = Some(0.5);
    let s = solve(&p).unwrap();
    assert!(!s.feasible && s.status == InterceptStatus::Infeasible);
    assert!(s.reason.unwrap().contains("lower bound"));
    // Horizon above the lower bound but too short to turn around for a target behind.
    let mut p = unit_problem(TargetMotion::stationary(-2.0, 0.0), Weights::default());
    p.settings.nodes = 16;
    p.settings.starts = 1;
    p.horizon = Some(2.2);
    let s = solve(&p).unwrap();
    assert!(!s.feasible && s.status == InterceptStatus::Infeasible);
    assert!(s.lower_bound.unwrap() <= 2.2);
}

#[test]
fn bad_input_names_the_field() {
    let mut p = crossing();
    p.pursuer.x = f64::NAN;
    assert_eq!(solve(&p).unwrap_err().field, "pursuer.x");
    let mut p = crossing();
    p.weights.wd = -1.0;
    assert_eq!(solve(&p).unwrap_err().field, "weights.wd");
    let mut p = crossing();
    p.horizon = Some(-1.0);
    assert_eq!(solve(&p).unwrap_err().field, "horizon");
    let mut p = crossing();
    p.limits.omega_max = 0.0;
    assert_eq!(solve(&p).unwrap_err().field, "limits.omega_max");
    let req: InterceptRequest = parse_json(
        br#"{"pursuer":{"x":0,"y":0,"theta":0},"limits":{"v_max":1,"omega_max":1},
             "target":{"x":2,"y":0,"vx":0,"vy":0},"options":{"nodes":3}}"#,
    )
    .unwrap();
    assert_eq!(intercept_time(&req).unwrap_err().field, "options.nodes");
    let req: InterceptRequest = parse_json(
        br#"{"pursuer":{"x":0,"y":0,"theta":0},"limits":{"v_max":1,"omega_max":1},
             "target":{"x":2,"y":0,"vx":0,"vy":0},"weights":{"wv":-2}}"#,
    )
    .unwrap();
    assert_eq!(intercept_time(&req).unwrap_err().field, "weights.wv");
}

#[test]
fn scenario_requests_answer_through_the_contract() {
    let with_fast = |body: &str| -> InterceptRequest {
        let mut v: serde_json::Value = serde_json::from_str(body).unwrap();
        v["options"] = serde_json::json!({"nodes": 20, "refine": 1, "shooting_steps": 600});
        serde_json::from_value(v).unwrap()
    };
    let r = intercept_time(&with_fast(include_str!(
        "../scenarios/intercept-behind.json"
    )))
    .unwrap();
    assert!(r.feasible && r.t_intercept.unwrap() >= r.lower_bound.unwrap());
    assert!(r.solver["residuals"]["boundary"].as_f64().unwrap() < 1e-6);
    assert!(r.well_posed["bound"].is_string() && r.well_posed["holds"].is_boolean());
    assert!(r.well_posed["value"].is_number());
    let r = intercept_time(&with_fast(include_str!(
        "../scenarios/intercept-fixed-horizon.json"
    )))
    .unwrap();
    assert!(r.feasible && (r.t_intercept.unwrap() - 4.0).abs() < 1e-12);
    let r = intercept_time(&with_fast(include_str!(
        "../scenarios/intercept-unbounded.json"
    )))
    .unwrap();
    assert!(!r.feasible && r.reason.is_some());
    assert_eq!(r.solver["status"], "unbounded");
    let r = intercept_time(&with_fast(include_str!(
        "../scenarios/intercept-escaping.json"
    )))
    .unwrap();
    assert!(!r.feasible && r.lower_bound.is_none());
    // JSON shape of the contract.
    let v = serde_json::to_value(&r).unwrap();
    for k in [
        "feasible",
        "t_intercept",
        "intercept_point",
        "lower_bound",
        "cost",
        "trajectory",
        "solver",
        "well_posed",
    ] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
}

#[test]
fn intercept_planner_ends_at_capture() {
    let req: PlanRequest = parse_json(
        br#"{"pursuer":{"x":0,"y":0,"theta":0},"limits":{"v_max":1,"omega_max":1.5},
             "target":{"x":4,"y":-1,"vx":0,"vy":0.4},"planner":"intercept",
             "options":{"nodes":20,"refine":1,"capture_radius":0.05}}"#,
    )
    .unwrap();
    let resp = pursuit::plan::plan(&req).unwrap();
    assert_eq!(resp.status, "intercepted");
    let t = resp.metrics.t_intercept.unwrap();
    assert!((resp.trajectory.last().unwrap().t - t).abs() < 1e-9);
    assert!(resp.metrics.final_error <= 0.05 + 1e-9);
    assert!(resp.solver["t_optimal"].as_f64().unwrap() >= t);
    // The metrics' cost is that of the returned (capture-cut) trajectory, recomputed.
    let target = TargetMotion::constant_velocity(4.0, -1.0, 0.0, 0.4);
    let c =
        pursuit::plan::intercept::trajectory_cost(&resp.trajectory, &target, &Weights::default());
    let reported = resp.metrics.extra["cost_total"].as_f64().unwrap();
    assert!((reported - c.total).abs() < 1e-9 * (1.0 + c.total));
    assert!(reported <= resp.metrics.extra["cost_optimal"].as_f64().unwrap() + 1e-9);
    // A goal is a stationary target; options.horizon fixes T.
    let req: PlanRequest = parse_json(
        br#"{"pursuer":{"x":0,"y":0,"theta":0},"limits":{"v_max":1,"omega_max":1.5},
             "goal":{"x":2,"y":1},"planner":"intercept","options":{"nodes":16,"refine":1,"horizon":5}}"#,
    )
    .unwrap();
    let resp = pursuit::plan::plan(&req).unwrap();
    assert_eq!(resp.status, "intercepted");
    assert_eq!(resp.solver["t_optimal"].as_f64().unwrap(), 5.0);
    let req: PlanRequest = parse_json(
        br#"{"pursuer":{"x":0,"y":0,"theta":0},"limits":{"v_max":1,"omega_max":1.5},
             "target":{"x":2,"y":0,"vx":3,"vy":0},"planner":"intercept"}"#,
    )
    .unwrap();
    let resp = pursuit::plan::plan(&req).unwrap();
    assert_eq!(resp.status, "infeasible");
}

#[test]
fn study_sweep_is_monotone_and_polished() {
    // The study's own scenario and sweep (thesis Tables 3.2/3.3): T and the total cost
    // grow with wv, T shrinks as wd grows, every row is solved and polished, and each
    // trajectory ends on the target.
    use pursuit::study::intercept_weights::{solve_with, SWEEP};
    let mut prev_wv: Option<(f64, f64)> = None;
    let mut prev_wd: Option<f64> = None;
    for &x in SWEEP.iter() {
        let r = solve_with(Weights {
            wv: x,
            ..Weights::default()
        })
        .unwrap();
        let s = &r.solution;
        assert_eq!(s.status, InterceptStatus::Solved);
        assert!(s.solver["polished"] == true);
        assert!(s.residuals.trajectory_final_error < 1e-3);
        let (t, c) = (s.t_intercept.unwrap(), s.cost.total);
        if let Some((tp, cp)) = prev_wv {
            assert!(
                t > tp && c > cp,
                "wv = {x}: T {tp} -> {t}, cost {cp} -> {c}"
            );
        }
        prev_wv = Some((t, c));
        let r = solve_with(Weights {
            wd: x,
            ..Weights::default()
        })
        .unwrap();
        let t = r.solution.t_intercept.unwrap();
        if let Some(tp) = prev_wd {
            assert!(t < tp, "wd = {x}: T {tp} -> {t}");
        }
        prev_wd = Some(t);
    }
}

/// A tight cold solve of `p`: finer mesh, every start, finer shooting grid, tighter
/// tolerance.
fn tight(p: &InterceptProblem) -> InterceptSolution {
    let mut q = p.clone();
    q.settings.nodes = 60;
    q.settings.starts = 6;
    q.settings.shooting_steps = 2400;
    q.settings.tolerance = 1e-10;
    // The direct route from every start: independent of the geometric seed.
    q.settings.seed = false;
    solve(&q).unwrap()
}

/// Asserts that `s` is within 0.1 % of the tight solve `t` in T and cost; returns s's T.
fn assert_matches_tight(name: &str, s: &InterceptSolution, t: &InterceptSolution) -> f64 {
    let (ts, tt) = (s.t_intercept.unwrap(), t.t_intercept.unwrap());
    assert!(rel(ts, tt) < 1e-3, "{name}: T {ts} vs tight {tt}");
    assert!(
        rel(s.cost.total, t.cost.total) < 1e-3,
        "{name}: cost {} vs tight {}",
        s.cost.total,
        t.cost.total
    );
    ts
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-12)
}

#[test]
fn warm_replans_match_a_tight_cold_solve() {
    use pursuit::plan::intercept::cases::{named, random, warm_case};
    let mut cases = named();
    cases.extend(random(4, 3));
    let mut warm_accepted = 0;
    let mut n = 0;
    for (name, p) in &cases {
        let Some(w) = warm_case(p, 0.1, 0.01, 5).unwrap() else {
            continue;
        };
        n += 1;
        let mut r = w.replanner.clone();
        let s = r.solve(&w.input()).unwrap();
        if s.solver["warm"]["accepted"] == true {
            warm_accepted += 1;
        }
        let t = tight(&w.problem);
        let ts = assert_matches_tight(name, &s, &t);
        // A fixed horizon shrinks with the time since the first replan.
        if let Some(h) = p.horizon {
            assert!((ts - (h - 0.1)).abs() < 1e-9, "{name}: T {ts}, horizon {h}");
        }
    }
    // Warm starts are the rule, not the exception.
    assert!(
        4 * warm_accepted >= 3 * n,
        "warm start accepted {warm_accepted}/{n}"
    );
}

#[test]
fn random_cases_polish_and_match_a_tight_cold_solve() {
    // Property over random geometries, speeds, limits and weights: the polish is
    // accepted on most of them, and every polished answer (the continuous optimum) is
    // within 0.1 % of a tight cold solve in T and cost. Unpolished answers (stiff
    // cases where shooting is ill-conditioned) are the transcription's optimum and
    // only checked for consistency.
    use pursuit::plan::intercept::cases::random;
    let cases = random(10, 21);
    let mut polished = 0;
    for (name, p) in &cases {
        let s = solve(p).unwrap();
        check_answer(p, &s);
        if s.solver["polished"] != true {
            continue;
        }
        polished += 1;
        let t = tight(p);
        assert_matches_tight(name, &s, &t);
    }
    eprintln!("polished {polished}/{}", cases.len());
    assert!(
        10 * polished >= 7 * cases.len(),
        "polished {polished}/{}",
        cases.len()
    );
}

#[test]
fn the_default_integration_grid_gives_the_answer_of_a_fine_one() {
    // The answer's controls are read from the shooting's samples (150 RK4 steps by
    // default, and the saturation switches between them) by cubic Hermite
    // interpolation of the heading and the path length: its cost, recomputed from the
    // returned trajectory, agrees with the same solve on a grid 16 times finer to
    // 1e-7 (observed 3e-9). Linear interpolation with a trapezoidal path length missed
    // by up to 4e-5 on this grid, Hermite on the grid points alone (switches not
    // sampled) by 7e-6.
    use pursuit::plan::intercept::cases::named;
    let mut compared = 0;
    let mut worst: f64 = 0.0;
    for (name, p) in named() {
        let s = solve(&p).unwrap();
        let mut fine = p.clone();
        fine.settings.shooting_steps = 16 * p.settings.shooting_steps;
        let f = solve(&fine).unwrap();
        if s.solver["polished"] != true || f.solver["polished"] != true {
            continue;
        }
        compared += 1;
        let (ts, tf) = (s.t_intercept.unwrap(), f.t_intercept.unwrap());
        assert!(rel(ts, tf) < 1e-6, "{name}: T {ts} vs fine {tf}");
        let d = rel(s.cost.total, f.cost.total);
        worst = worst.max(d);
        assert!(
            d < 1e-7,
            "{name}: cost {} vs fine {}",
            s.cost.total,
            f.cost.total
        );
    }
    eprintln!("compared {compared}, worst relative cost difference {worst:.2e}");
    assert!(compared >= 8, "compared {compared}");
}

#[test]
fn every_polish_takes_three_steps_per_unit_of_heading_stiffness() {
    // The costates grow like e^{κτ}; a polish on the default grid (150 steps) of an
    // extremal with κT ≈ 317 took 160 steps (κ·step ≈ 2, at RK4's stability edge):
    // its first polish failed and the case took 3.5 times as long. Every polish now
    // integrates with κ·step ≤ 1/3, whether or not its segments are interpolated.
    use pursuit::plan::intercept::cases::random;
    let (name, p) = random(24, 13)
        .into_iter()
        .find(|(n, _)| n == "random_03")
        .unwrap();
    let s = solve(&p).unwrap();
    let polish = &s.solver["polish"];
    assert_eq!(polish["accepted"], true, "{name}: {polish}");
    let steps = polish["steps"].as_f64().unwrap();
    let kappa_t = polish["kappa_t"].as_f64().unwrap();
    assert!(kappa_t > 100.0, "{name}: κT {kappa_t}");
    // (κT of the polished extremal; the steps were set from the direct solution's.)
    assert!(
        steps >= 2.9 * kappa_t,
        "{name}: {steps} steps for κT {kappa_t}"
    );
}
