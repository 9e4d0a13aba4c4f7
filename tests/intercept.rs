use pursuit::model::{Limits, State, TargetMotion};
use pursuit::plan::intercept::*;
use pursuit::plan::Weights;

fn lim(v: f64, w: f64) -> Limits { Limits { v_max: v, omega_max: w, a_max: None, alpha_max: None } }

#[test]
fn explore() {
    let cases: Vec<(&str, State, Limits, TargetMotion, Weights, Option<f64>)> = vec![
        ("closed", State::at_rest(0.0, 0.0, 0.0), lim(3.0, 2.0), TargetMotion::stationary(2.0, 0.0), Weights::default(), None),
        ("behind", State::at_rest(0.0, 0.0, 0.0), lim(1.0, 1.0), TargetMotion::constant_velocity(-3.0, 0.5, 0.0, 0.3), Weights::default(), None),
        ("behind-exact", State::at_rest(0.0, 0.0, 0.0), lim(1.0, 1.0), TargetMotion::constant_velocity(-3.0, 0.0, -0.2, 0.0), Weights::default(), None),
        ("crossing", State::at_rest(0.0, 0.0, 0.0), lim(1.0, 1.0), TargetMotion::constant_velocity(4.0, -3.0, 0.0, 0.7), Weights::default(), None),
        ("fast-y", State::at_rest(0.0, 0.0, 0.0), lim(1.0, 1.5), TargetMotion::constant_velocity(5.0, -2.0, -1.0, 1.2), Weights::default(), None),
        ("turning", State::at_rest(0.0, 0.0, 0.5), lim(1.0, 1.0), TargetMotion { x: 3.0, y: 2.0, vx: 0.5, vy: 0.0, turn_rate: 0.4 }, Weights::default(), None),
        ("far", State::at_rest(0.0, 0.0, 0.0), lim(1.0, 1.0), TargetMotion::constant_velocity(30.0, 20.0, -0.3, 0.1), Weights::default(), None),
        ("wd10", State::at_rest(0.0, 0.0, 0.0), lim(1.0, 1.0), TargetMotion::constant_velocity(4.0, -3.0, 0.0, 0.7), Weights { wd: 10.0, ..Weights::default() }, None),
        ("wv10", State::at_rest(0.0, 0.0, 0.0), lim(1.0, 1.0), TargetMotion::constant_velocity(4.0, -3.0, 0.0, 0.7), Weights { wv: 10.0, ..Weights::default() }, None),
        ("wt0-moving", State::at_rest(0.0, 0.0, 0.0), lim(1.0, 1.0), TargetMotion::constant_velocity(3.0, 0.0, 0.3, 0.0), Weights { wt: 0.0, ..Weights::default() }, None),
        ("fixed8", State::at_rest(0.0, 0.0, 0.0), lim(1.0, 1.0), TargetMotion::constant_velocity(4.0, -3.0, 0.0, 0.7), Weights::default(), Some(8.0)),
        ("fixed-short", State::at_rest(0.0, 0.0, 0.0), lim(1.0, 1.0), TargetMotion::constant_velocity(4.0, -3.0, 0.0, 0.7), Weights::default(), Some(3.0)),
        ("fixed-behind-tight", State::at_rest(0.0, 0.0, 0.0), lim(1.0, 1.0), TargetMotion::stationary(-2.0, 0.0), Weights::default(), Some(2.5)),
    ];
    for (name, st, l, tg, w, h) in cases {
        let mut p = InterceptProblem::new(st, l, tg, w);
        p.horizon = h;
        let t0 = std::time::Instant::now();
        let s = solve(&p).unwrap();
        let el = t0.elapsed().as_secs_f64();
        println!("{name:20} {:?} feas={} T={:?} lb={:?} J={:.5} pol={} why={} it={} starts={} err={:.2e} dI-T={:?} H={:?} tr={:?} {:.2}s reason={:?}",
            s.status, s.feasible, s.t_intercept, s.lower_bound, s.cost.total, s.solver["polished"], s.solver["polish"]["why"], s.solver["direct"]["iterations"],
            s.solver["direct"]["starts"].as_array().map(|a| a.iter().map(|x| format!("[{} T={:.3} J={:.4} c={} it={}]", x["guess"], x["t"].as_f64().unwrap_or(0.0), x["cost"].as_f64().unwrap_or(0.0), x["converged"], x["iterations"])).collect::<Vec<_>>().join(" ")).unwrap_or_default(),
            s.residuals.trajectory_final_error, s.residuals.direct_indirect_t, s.residuals.hamiltonian_variation, s.residuals.transversality, el, s.reason);
    }
}

#[test]
fn explore_one() {
    let which = std::env::var("CASE").unwrap_or_default();
    let (st, l, tg, w, h) = match which.as_str() {
        "turning" => (State::at_rest(0.0, 0.0, 0.5), lim(1.0, 1.0), TargetMotion { x: 3.0, y: 2.0, vx: 0.5, vy: 0.0, turn_rate: 0.4 }, Weights::default(), None),
        "far" => (State::at_rest(0.0, 0.0, 0.0), lim(1.0, 1.0), TargetMotion::constant_velocity(30.0, 20.0, -0.3, 0.1), Weights::default(), None),
        "fixed8" => (State::at_rest(0.0, 0.0, 0.0), lim(1.0, 1.0), TargetMotion::constant_velocity(4.0, -3.0, 0.0, 0.7), Weights::default(), Some(8.0)),
        _ => return,
    };
    let mut p = InterceptProblem::new(st, l, tg, w);
    p.horizon = h;
    p.settings.polish = std::env::var("POLISH").is_ok();
    let s = solve(&p).unwrap();
    let tr = &s.trajectory;
    let step = (tr.len() / 40).max(1);
    for q in tr.iter().step_by(step) {
        println!("t={:.3} x={:.3} y={:.3} th={:.3} v={:.4} w={:.4}", q.t, q.x, q.y, q.theta, q.v, q.omega);
    }
}

#[test]
fn explore_json() {
    let which = std::env::var("CASE").unwrap_or_default();
    let (st, l, tg, w, h) = match which.as_str() {
        "far" => (State::at_rest(0.0, 0.0, 0.0), lim(1.0, 1.0), TargetMotion::constant_velocity(30.0, 20.0, -0.3, 0.1), Weights::default(), None),
        _ => return,
    };
    let mut p = InterceptProblem::new(st, l, tg, w);
    p.horizon = h;
    let t0 = std::time::Instant::now();
    let s = solve(&p).unwrap();
    println!("{:.2}s {}", t0.elapsed().as_secs_f64(), serde_json::to_string_pretty(&s.solver).unwrap());
}
