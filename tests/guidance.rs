//! Guidance baselines (pure pursuit, PPN, TPN): closed-loop capture on straight,
//! crossing and turning targets within the unicycle limits, the planner entry points,
//! timeouts and option validation.

use pursuit::model::trajectory::check_consistency;
use pursuit::model::{Limits, State, TargetMotion};
use pursuit::plan::guidance::{simulate, GuidanceRun, Law};
use pursuit::wire::{parse_json, PlanRequest};

fn lim() -> Limits {
    Limits {
        v_max: 1.0,
        omega_max: 1.5,
        a_max: None,
        alpha_max: None,
    }
}

/// Closed-loop run of `law` (navigation constant `n`) from rest at the origin, heading
/// along +x, under `limits`: capture radius 0.05 m, steps of 0.01 s, `time_limit` in s.
fn from_origin(
    law: Law,
    n: f64,
    limits: &Limits,
    tg: &TargetMotion,
    time_limit: f64,
) -> GuidanceRun {
    let start = State::at_rest(0.0, 0.0, 0.0);
    simulate(law, n, &start, limits, tg, 0.05, 0.01, time_limit)
}

fn targets() -> [(&'static str, TargetMotion); 3] {
    [
        (
            "straight",
            TargetMotion::constant_velocity(4.0, 2.0, 0.3, 0.0),
        ),
        (
            "crossing",
            TargetMotion::constant_velocity(5.0, -3.0, 0.0, 0.6),
        ),
        (
            "turning",
            TargetMotion {
                x: 4.0,
                y: 1.0,
                vx: 0.0,
                vy: 0.5,
                turn_rate: 0.25,
            },
        ),
    ]
}

#[test]
fn every_law_captures_every_target_within_limits() {
    for (name, tg) in targets() {
        let lb =
            pursuit::plan::intercept::lower_bound(pursuit::model::Vec2::zeros(), 1.0, &tg).unwrap();
        for law in [Law::PurePursuit, Law::Ppn, Law::Tpn] {
            let run = from_origin(law, 3.0, &lim(), &tg, 60.0);
            let t = run
                .t_intercept
                .unwrap_or_else(|| panic!("{law:?} missed the {name} target"));
            // Capture within 0.05 m can happen at most 0.05 m (at v_max) before the bound.
            assert!(t >= lb - 0.05 - 1e-9, "{law:?} {name}: {t} < {lb}");
            assert!(run.final_error <= 0.05 + 1e-9);
            let (mismatch, ok) = check_consistency(&run.trajectory, &lim(), 1e-12);
            assert!(mismatch < 1e-9 && ok, "{law:?} {name}");
            assert!((run.trajectory.last().unwrap().t - t).abs() < 1e-12);
            assert!(run.trajectory.iter().all(|p| p.omega.abs() <= 1.5 + 1e-12));
        }
    }
}

#[test]
fn navigation_constant_changes_ppn() {
    let tg = targets()[1].1;
    let a = from_origin(Law::Ppn, 3.0, &lim(), &tg, 60.0);
    let b = from_origin(Law::Ppn, 5.0, &lim(), &tg, 60.0);
    assert!(a.t_intercept.is_some() && b.t_intercept.is_some());
    assert!(a.trajectory[50].theta != b.trajectory[50].theta);
    // N = 0: PPN never turns, the straight line misses a target off the bow.
    let off = targets()[0].1;
    let z = from_origin(Law::Ppn, 0.0, &lim(), &off, 20.0);
    assert!(z.t_intercept.is_none());
    assert!(z.trajectory.iter().all(|p| p.omega == 0.0));
}

#[test]
fn rate_limits_are_respected() {
    let l = Limits {
        a_max: Some(0.5),
        alpha_max: Some(2.0),
        ..lim()
    };
    let tg = targets()[1].1;
    let run = from_origin(Law::Tpn, 3.0, &l, &tg, 60.0);
    assert!(run.t_intercept.is_some());
    for w in run.trajectory.windows(2) {
        let dt = w[1].t - w[0].t;
        if dt > 1e-9 && w.len() == 2 {
            assert!((w[1].v - w[0].v).abs() <= 0.5 * 0.01 + 1e-9);
        }
    }
}

#[test]
fn planners_answer_through_the_contract() {
    for (planner, file) in [
        (
            "pure-pursuit",
            include_str!("../scenarios/guidance-straight.json"),
        ),
        ("ppn", include_str!("../scenarios/guidance-crossing.json")),
        ("tpn", include_str!("../scenarios/guidance-turning.json")),
    ] {
        let mut req: PlanRequest = serde_json::from_str(file).unwrap();
        req.planner = planner.into();
        let resp = pursuit::plan::plan(&req).unwrap();
        assert_eq!(resp.planner, planner);
        assert_eq!(resp.status, "intercepted", "{planner}");
        let t = resp.metrics.t_intercept.unwrap();
        assert!((resp.trajectory.last().unwrap().t - t).abs() < 1e-9);
        assert!(resp.metrics.final_error <= 0.05 + 1e-9);
        assert!(resp.metrics.iterations > 0);
        assert_eq!(resp.solver["nav_constant"], 3.0);
    }
}

#[test]
fn timeout_and_bad_options() {
    let req: PlanRequest = parse_json(
        br#"{"pursuer":{"x":0,"y":0,"theta":0},"limits":{"v_max":1,"omega_max":1},
             "target":{"x":2,"y":0,"vx":2,"vy":0},"planner":"ppn","options":{"time_limit":3}}"#,
    )
    .unwrap();
    let resp = pursuit::plan::plan(&req).unwrap();
    assert_eq!(resp.status, "timeout");
    assert!(resp.metrics.t_intercept.is_none());
    assert!((resp.trajectory.last().unwrap().t - 3.0).abs() < 1e-9);
    let req: PlanRequest = parse_json(
        br#"{"pursuer":{"x":0,"y":0,"theta":0},"limits":{"v_max":1,"omega_max":1},
             "target":{"x":2,"y":0,"vx":0,"vy":0},"planner":"tpn","options":{"nav_constant":-1}}"#,
    )
    .unwrap();
    assert_eq!(
        pursuit::plan::plan(&req).unwrap_err().field,
        "options.nav_constant"
    );
    let req: PlanRequest = parse_json(
        br#"{"pursuer":{"x":0,"y":0,"theta":0},"limits":{"v_max":1,"omega_max":1},
             "planner":"pure-pursuit"}"#,
    )
    .unwrap();
    assert_eq!(pursuit::plan::plan(&req).unwrap_err().field, "target");
}
