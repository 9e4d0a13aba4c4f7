//! Intercept-time prediction shared by the obstacle planners (`barrier`, `decoupled`):
//! the earliest time a point moving at a given speed can meet the target.
//!
//! This is the same quantity as [`crate::plan::intercept::lower_bound`], computed here
//! from any start time and for any speed (the MPC predicts at a cruise speed below
//! `v_max`), with a guaranteed-safe root search for manoeuvring targets.

use crate::model::{wrap_angle, State, TargetMotion, Vec2};

/// Most root-search steps of [`earliest_meeting`].
const MAX_STEPS: usize = 20_000;

/// Earliest `T ≥ 0` (s) at which a point leaving `p` at absolute time `t0` with constant
/// `speed` (m/s) can be where the target is at `t0 + T`, i.e. the first root of
/// `‖p_tgt(t0 + T) − p‖ = speed·T`. `None` when no meeting happens before `t_max`
/// (s, relative), or for a non-positive / non-finite speed with the target not at `p`.
///
/// Constant-velocity targets use the closed form; turning targets use a safe
/// "sphere-tracing" search (steps of `f/L` with `L = speed + target speed`, which cannot
/// skip a root) polished to 1e-10 s.
pub fn earliest_meeting(
    p: Vec2,
    speed: f64,
    target: &TargetMotion,
    t0: f64,
    t_max: f64,
) -> Option<f64> {
    let d0 = (target.position(t0) - p).norm();
    if d0 <= 1e-12 {
        return Some(0.0);
    }
    if !(speed > 0.0 && speed.is_finite() && t_max.is_finite()) {
        return None;
    }
    if target.turn_rate.abs() < 1e-9 {
        // |r + w T| = s T  ⇔  (w·w − s²) T² + 2 r·w T + r·r = 0
        let r = target.position(t0) - p;
        let w = target.velocity(t0);
        let a = w.norm_squared() - speed * speed;
        let b = 2.0 * r.dot(&w);
        let c = r.norm_squared();
        let t = if a.abs() < 1e-12 {
            if b < 0.0 {
                Some(-c / b)
            } else {
                None
            }
        } else {
            let disc = b * b - 4.0 * a * c;
            if disc < 0.0 {
                None
            } else {
                let sq = disc.sqrt();
                let r1 = (-b - sq) / (2.0 * a);
                let r2 = (-b + sq) / (2.0 * a);
                let (lo, hi) = if r1 < r2 { (r1, r2) } else { (r2, r1) };
                if lo >= 0.0 {
                    Some(lo)
                } else if hi >= 0.0 {
                    Some(hi)
                } else {
                    None
                }
            }
        };
        return t.filter(|t| *t <= t_max && t.is_finite());
    }
    let lip = speed + target.speed();
    let f = |t: f64| (target.position(t0 + t) - p).norm() - speed * t;
    let mut t = 0.0;
    let mut ft = d0;
    for _ in 0..MAX_STEPS {
        if ft <= 1e-10 {
            return Some(t);
        }
        let step = (ft / lip).max(1e-9);
        t += step;
        if t > t_max {
            return None;
        }
        ft = f(t);
    }
    None
}

/// Predicted time (s from now) for a point leaving `s` at `speed` to meet `target`, plus
/// `turn_share` times the time to turn onto that line of sight at `omega_max` (`1e4`
/// when it cannot meet it). The free-time objective starts from `speed = v_max`,
/// `turn_share = 0.5` (rather short than long: a short horizon grows fast under the
/// terminal pull); the thesis objective's detour rule uses the cruise speed and the
/// whole turn.
pub fn predict_intercept(
    s: &State,
    speed: f64,
    omega_max: f64,
    target: &TargetMotion,
    turn_share: f64,
) -> f64 {
    match earliest_meeting(s.position(), speed, target, 0.0, 1e4) {
        Some(tm) => {
            let aim = target.position(tm) - s.position();
            let turn = wrap_angle(aim.y.atan2(aim.x) - s.theta).abs() / omega_max;
            tm + turn_share * turn
        }
        None => 1e4,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stationary_target_is_distance_over_speed() {
        let tg = TargetMotion::stationary(3.0, 4.0);
        let t = earliest_meeting(Vec2::zeros(), 2.0, &tg, 0.0, 100.0).unwrap();
        assert!((t - 2.5).abs() < 1e-12);
    }

    #[test]
    fn faster_target_running_away_is_never_met() {
        let tg = TargetMotion::constant_velocity(1.0, 0.0, 2.0, 0.0);
        assert!(earliest_meeting(Vec2::zeros(), 1.0, &tg, 0.0, 100.0).is_none());
    }

    #[test]
    fn turning_target_root_is_a_meeting() {
        let tg = TargetMotion {
            x: 2.0,
            y: 1.0,
            vx: 0.0,
            vy: 0.5,
            turn_rate: 0.4,
        };
        let t = earliest_meeting(Vec2::new(-1.0, 0.0), 1.0, &tg, 0.5, 100.0).unwrap();
        let d = (tg.position(0.5 + t) - Vec2::new(-1.0, 0.0)).norm();
        assert!((d - t).abs() < 1e-8);
        // no earlier meeting on a fine grid
        for i in 0..1000 {
            let s = t * i as f64 / 1000.0;
            let ds = (tg.position(0.5 + s) - Vec2::new(-1.0, 0.0)).norm();
            assert!(ds > s - 1e-9);
        }
    }
}
