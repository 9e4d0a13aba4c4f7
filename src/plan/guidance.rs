//! Guidance baselines (chapter 3): pure pursuit (line of sight), pure proportional
//! navigation (PPN) and true proportional navigation (TPN), simulated in closed loop on
//! the unicycle with its limits until capture or a time limit.
//!
//! With `r = p_tgt − p` the line of sight (LOS), `λ = atan2(r)` its angle,
//! `λ̇ = (r × ṙ)/‖r‖²` its rate and `V_c = −ṙ·r/‖r‖` the closing speed, the laws command
//! the turn rate (speed is always `v_max`):
//! - pure pursuit: turn toward the LOS as fast as allowed without overshooting it in
//!   one step, `ω = sat(wrap(λ − θ)/dt)`;
//! - PPN: `ω = N·λ̇` (acceleration `N·v·λ̇` normal to the pursuer's velocity);
//! - TPN: acceleration `N·V_c·λ̇` normal to the LOS; its component normal to the
//!   pursuer's velocity is what a unicycle can produce, `ω = N·V_c·λ̇·cos(θ − λ)/v`.
//!
//! Every command is saturated to `|ω| ≤ ω_max` (and to `a_max` / `alpha_max` when
//! given) and held for `dt` seconds on the exact arc (zero-order hold), so the returned
//! trajectory obeys the crate's ZOH convention. Units: SI.

use super::{PlanOutcome, Scene};
use crate::error::ValidationError;
use crate::model::unicycle::exact_step;
use crate::model::{wrap_angle, Limits, State, TargetMotion, TrajectoryPoint, Vec2};
use serde_json::json;

/// Default navigation constant `N`.
pub const DEFAULT_NAV_CONSTANT: f64 = 3.0;
/// Default closed-loop step (s).
pub const DEFAULT_DT: f64 = 0.01;
/// Default time limit (s).
pub const DEFAULT_TIME_LIMIT: f64 = 60.0;
/// Most closed-loop steps of one simulation.
pub const MAX_STEPS: usize = 2_000_000;

/// The guidance laws.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Law {
    PurePursuit,
    Ppn,
    Tpn,
}

impl Law {
    /// The planner name of the law.
    pub fn as_str(&self) -> &'static str {
        match self {
            Law::PurePursuit => "pure-pursuit",
            Law::Ppn => "ppn",
            Law::Tpn => "tpn",
        }
    }
}

/// A closed-loop guidance run.
#[derive(Debug, Clone, PartialEq)]
pub struct GuidanceRun {
    /// ZOH trajectory, ending at the capture instant or at the time limit.
    pub trajectory: Vec<TrajectoryPoint>,
    /// Capture time (s), if captured.
    pub t_intercept: Option<f64>,
    /// Distance to the target at the end (m).
    pub final_error: f64,
    /// Closed-loop steps taken.
    pub steps: usize,
    /// Smallest distance to the target over the run (m).
    pub min_distance: f64,
}

impl GuidanceRun {
    /// `"intercepted"` or `"timeout"`.
    pub fn status(&self) -> &'static str {
        if self.t_intercept.is_some() {
            "intercepted"
        } else {
            "timeout"
        }
    }
}

/// The turn-rate command of `law` (before saturation) at pursuer state `s` (moving at
/// `v`) against the target at `(p_t, v_t)`.
pub fn command(law: Law, nav_constant: f64, s: &State, v: f64, pt: Vec2, vt: Vec2, dt: f64) -> f64 {
    let r = pt - s.position();
    let r2 = r.norm_squared();
    if r2 < 1e-18 {
        return 0.0;
    }
    let e = Vec2::new(s.theta.cos(), s.theta.sin());
    let rdot = vt - v * e;
    let los = r.y.atan2(r.x);
    let los_rate = (r.x * rdot.y - r.y * rdot.x) / r2;
    match law {
        Law::PurePursuit => wrap_angle(los - s.theta) / dt,
        Law::Ppn => nav_constant * los_rate,
        Law::Tpn => {
            let vc = -rdot.dot(&r) / r2.sqrt();
            let a = nav_constant * vc * los_rate;
            // LOS normal n = (−sin λ, cos λ); pursuer normal e⊥ = (−sin θ, cos θ):
            // n·e⊥ = cos(θ − λ).
            a * (s.theta - los).cos() / v.max(1e-9)
        }
    }
}

/// Simulates `law` in closed loop from `pursuer` against `target` with steps of `dt`
/// seconds until the pursuer comes within `capture_radius` (checked on sub-samples of
/// each arc, the capture instant located by bisection on the held arc and the
/// trajectory cut there) or `time_limit` passes.
/// Speed is commanded at `v_max`. Non-finite or non-positive `dt` / `time_limit` give a
/// run of one point; at most [`MAX_STEPS`] steps are taken.
#[allow(clippy::too_many_arguments)]
pub fn simulate(
    law: Law,
    nav_constant: f64,
    pursuer: &State,
    limits: &Limits,
    target: &TargetMotion,
    capture_radius: f64,
    dt: f64,
    time_limit: f64,
) -> GuidanceRun {
    let mut s = *pursuer;
    let d0 = (target.position(0.0) - s.position()).norm();
    let mut traj = vec![TrajectoryPoint::from_state(0.0, &s)];
    if !(dt > 0.0 && dt.is_finite() && time_limit > 0.0 && time_limit.is_finite()) {
        return GuidanceRun {
            trajectory: traj,
            t_intercept: (d0 <= capture_radius).then_some(0.0),
            final_error: d0,
            steps: 0,
            min_distance: d0,
        };
    }
    if d0 <= capture_radius {
        return GuidanceRun {
            trajectory: traj,
            t_intercept: Some(0.0),
            final_error: d0,
            steps: 0,
            min_distance: d0,
        };
    }
    let n_steps = ((time_limit / dt).ceil() as usize).min(MAX_STEPS);
    let mut min_d = d0;
    let mut captured = false;
    let mut steps = 0;
    let (mut v_prev, mut w_prev) = (pursuer.v, pursuer.omega);
    for k in 0..n_steps {
        let t = k as f64 * dt;
        let h = dt.min(time_limit - t).max(0.0);
        if h <= 0.0 {
            break;
        }
        let pt = target.position(t);
        let vt = target.velocity(t);
        let v_cmd = limits.v_max;
        // The law sees the speed the pursuer will actually have this step.
        let (v_now, _) = limits.clamp_with_rates(v_cmd, 0.0, v_prev, w_prev, h);
        let w_cmd = command(law, nav_constant, &s, v_now.max(1e-9), pt, vt, h);
        let (v, w) = limits.clamp_with_rates(v_cmd, w_cmd, v_prev, w_prev, h);
        if let Some(last) = traj.last_mut() {
            last.v = v;
            last.omega = w;
        }
        let next = exact_step(&s, v, w, h);
        steps += 1;
        // Capture check on sub-samples of the arc.
        let rel = (v + target.speed()) * h;
        let subs = ((rel / (0.25 * capture_radius)).ceil() as usize).clamp(1, 1000);
        let dist = |tau: f64| {
            let sp = if tau == h {
                next
            } else {
                exact_step(&s, v, w, tau)
            };
            (target.position(t + tau) - sp.position()).norm()
        };
        let mut prev_tau = 0.0;
        let mut hit = None;
        for j in 1..=subs {
            let tau = if j == subs {
                h
            } else {
                h * j as f64 / subs as f64
            };
            let d = dist(tau);
            min_d = min_d.min(d);
            if d <= capture_radius {
                // The distance crosses the capture radius in (prev_tau, tau]: bisect for
                // the capture instant, keeping the side inside the radius.
                let (mut lo, mut hi) = (prev_tau, tau);
                for _ in 0..80 {
                    let mid = 0.5 * (lo + hi);
                    if dist(mid) <= capture_radius {
                        hi = mid;
                    } else {
                        lo = mid;
                    }
                    if hi - lo <= 1e-15 * (1.0 + t) {
                        break;
                    }
                }
                hit = Some(hi);
                break;
            }
            prev_tau = tau;
        }
        if let Some(tau) = hit {
            captured = true;
            s = if tau == h {
                next
            } else {
                exact_step(&s, v, w, tau)
            };
            traj.push(TrajectoryPoint::from_state(t + tau, &s));
            break;
        }
        s = next;
        traj.push(TrajectoryPoint::from_state(t + h, &s));
        v_prev = v;
        w_prev = w;
    }
    let t_intercept = if captured {
        traj.last().map(|p| p.t)
    } else {
        None
    };
    let end = traj
        .last()
        .copied()
        .unwrap_or_else(|| TrajectoryPoint::from_state(0.0, pursuer));
    let final_error = (target.position(end.t) - end.position()).norm();
    GuidanceRun {
        trajectory: traj,
        t_intercept,
        final_error,
        steps,
        min_distance: min_d,
    }
}

/// Plans `scene` with `law` (`"pure-pursuit"`, `"ppn"`, `"tpn"`): a closed-loop run
/// with `options.nav_constant` (default 3, in `[0, 100]`), `options.dt` (s, default 0.01,
/// in `[1e-4, 0.5]`) and `options.time_limit` (s, default 60, in `(0, 3600]`), with
/// `time_limit / dt` at most [`crate::plan::options::MAX_TRAJECTORY_POINTS`]. A goal is
/// a stationary target; obstacles are not considered. Status `intercepted` or
/// `timeout`.
///
/// # Errors
/// [`ValidationError`] naming `options.<name>` or `target`.
pub fn plan(scene: &Scene, law: Law) -> Result<PlanOutcome, ValidationError> {
    let target = scene.require_target()?;
    let n = scene
        .options
        .f64_in("nav_constant", DEFAULT_NAV_CONSTANT, 0.0, 100.0)?;
    let dt = scene.options.f64_in("dt", DEFAULT_DT, 1e-4, 0.5)?;
    let time_limit = scene
        .options
        .f64_in("time_limit", DEFAULT_TIME_LIMIT, 1e-6, 3600.0)?;
    scene
        .options
        .steps_within("dt", dt, "time_limit", time_limit, scene.budget.max_points)?;
    let run = simulate(
        law,
        n,
        &scene.pursuer,
        &scene.limits,
        &target,
        scene.capture_radius,
        dt,
        time_limit,
    );
    let mut solver = json!({
        "law": law.as_str(),
        "nav_constant": n,
        "dt": dt,
        "time_limit": time_limit,
        "steps": run.steps,
        "final_error": run.final_error,
        "min_distance": run.min_distance,
        "speed": "v_max",
    });
    if !scene.obstacles.is_empty() {
        solver["note"] = json!("guidance baselines ignore obstacles");
    }
    Ok(PlanOutcome {
        status: run.status().to_string(),
        iterations: run.steps,
        trajectory: run.trajectory,
        solver,
        extra_metrics: Default::default(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::trajectory::check_consistency;

    fn lim() -> Limits {
        Limits {
            v_max: 1.0,
            omega_max: 1.5,
            a_max: None,
            alpha_max: None,
        }
    }

    /// Closed-loop run from rest at the origin under [`lim`], capture radius 0.05 m.
    fn from_origin(law: Law, n: f64, tg: &TargetMotion, dt: f64, time_limit: f64) -> GuidanceRun {
        let start = State::at_rest(0.0, 0.0, 0.0);
        simulate(law, n, &start, &lim(), tg, 0.05, dt, time_limit)
    }

    #[test]
    fn pure_pursuit_goes_straight_at_a_target_ahead() {
        let tg = TargetMotion::stationary(3.0, 0.0);
        let run = from_origin(Law::PurePursuit, 3.0, &tg, 0.01, 10.0);
        let t = run.t_intercept.unwrap();
        assert!((t - 2.95).abs() < 1e-6, "{t}");
        assert!(run.trajectory.iter().all(|p| p.y.abs() < 1e-12));
    }

    #[test]
    fn laws_capture_a_crossing_target_and_obey_limits() {
        let tg = TargetMotion::constant_velocity(5.0, -2.0, 0.0, 0.4);
        for law in [Law::PurePursuit, Law::Ppn, Law::Tpn] {
            let run = from_origin(law, 3.0, &tg, 0.01, 60.0);
            assert!(run.t_intercept.is_some(), "{law:?}");
            assert!(run.final_error <= 0.05 + 1e-9);
            let (err, ok) = check_consistency(&run.trajectory, &lim(), 1e-9);
            assert!(err < 1e-9 && ok);
        }
    }

    #[test]
    fn unreachable_target_times_out() {
        let tg = TargetMotion::constant_velocity(2.0, 0.0, 2.0, 0.0);
        let run = from_origin(Law::Ppn, 3.0, &tg, 0.02, 5.0);
        assert!(run.t_intercept.is_none());
        assert_eq!(run.status(), "timeout");
        assert!((run.trajectory.last().unwrap().t - 5.0).abs() < 1e-9);
    }
}
