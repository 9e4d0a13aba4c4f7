//! Trajectories: time-stamped unicycle states with the control held from each point.
//!
//! **Convention (zero-order hold).** Point `i` carries the state `(x, y, θ)` at `t_i`
//! and the control `(v, ω)` applied over `[t_i, t_{i+1})`; point `i + 1` is the exact
//! unicycle integration of point `i` under that control. So any consumer can recompute
//! the path from the first point and the controls, and [`check_consistency`] verifies it.

use super::unicycle::exact_step;
use super::{Limits, State};
use serde::{Deserialize, Serialize};

/// Which controller produced a segment (decoupled planner), when it matters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum SegmentMode {
    /// Following the intercept / tracking solution.
    Tracking,
    /// Steering around an obstacle.
    Avoiding,
    /// Inside a smoothing-filter window that blends two controllers.
    Blending,
}

/// One point of a trajectory; `t` in seconds from the start of the plan.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct TrajectoryPoint {
    pub t: f64,
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub v: f64,
    pub omega: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<SegmentMode>,
}

impl TrajectoryPoint {
    /// Whether every number of the point is finite (JSON cannot carry the others).
    pub fn is_finite(&self) -> bool {
        [self.t, self.x, self.y, self.theta, self.v, self.omega]
            .iter()
            .all(|c| c.is_finite())
    }

    /// The point at time `t` with state `s` (its `v`, `omega` are the held control).
    pub fn from_state(t: f64, s: &State) -> Self {
        Self {
            t,
            x: s.x,
            y: s.y,
            theta: s.theta,
            v: s.v,
            omega: s.omega,
            mode: None,
        }
    }

    /// The state part.
    pub fn state(&self) -> State {
        State {
            x: self.x,
            y: self.y,
            theta: self.theta,
            v: self.v,
            omega: self.omega,
        }
    }

    /// Position.
    pub fn position(&self) -> super::Vec2 {
        super::Vec2::new(self.x, self.y)
    }
}

/// Builds a trajectory from `start` at time `t0` by holding each `(v, ω)` of `controls`
/// for `dt` seconds. The result has `controls.len() + 1` points; the last point repeats
/// the last control.
pub fn rollout(start: &State, t0: f64, controls: &[(f64, f64)], dt: f64) -> Vec<TrajectoryPoint> {
    let mut out = Vec::with_capacity(controls.len() + 1);
    let mut s = *start;
    for (k, &(v, w)) in controls.iter().enumerate() {
        s.v = v;
        s.omega = w;
        out.push(TrajectoryPoint::from_state(t0 + k as f64 * dt, &s));
        s = exact_step(&s, v, w, dt);
    }
    out.push(TrajectoryPoint::from_state(
        t0 + controls.len() as f64 * dt,
        &s,
    ));
    out
}

/// Appends a point to `traj` by holding the last point's control (or `(v, ω)` when
/// given) for `dt`. Does nothing on an empty trajectory.
pub fn extend(traj: &mut Vec<TrajectoryPoint>, v: f64, omega: f64, dt: f64) {
    if let Some(last) = traj.last_mut() {
        last.v = v;
        last.omega = omega;
        let s = exact_step(&last.state(), v, omega, dt);
        let t = last.t + dt;
        let mode = last.mode;
        let mut p = TrajectoryPoint::from_state(t, &s);
        p.mode = mode;
        traj.push(p);
    }
}

/// The state on `traj` at time `t`, by exact integration from the last point at or
/// before `t` (clamped to the ends). `None` on an empty trajectory.
pub fn sample(traj: &[TrajectoryPoint], t: f64) -> Option<State> {
    let first = traj.first()?;
    if t <= first.t {
        return Some(first.state());
    }
    let last = traj.last()?;
    if t >= last.t {
        return Some(last.state());
    }
    let i = traj.partition_point(|p| p.t <= t).saturating_sub(1);
    let p = &traj[i];
    Some(exact_step(&p.state(), p.v, p.omega, t - p.t))
}

/// Largest position mismatch between each point and the exact integration of its
/// predecessor (m), and whether every control respects `limits` within `tol`.
pub fn check_consistency(traj: &[TrajectoryPoint], limits: &Limits, tol: f64) -> (f64, bool) {
    let mut worst: f64 = 0.0;
    let mut ok = true;
    for w in traj.windows(2) {
        let s = exact_step(&w[0].state(), w[0].v, w[0].omega, w[1].t - w[0].t);
        worst = worst.max((s.x - w[1].x).hypot(s.y - w[1].y));
        ok &= limits.admits(w[0].v, w[0].omega, tol);
    }
    (worst, ok)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rollout_is_consistent_and_sampled() {
        let s = State::at_rest(0.0, 0.0, 0.0);
        let ctrl: Vec<(f64, f64)> = (0..50).map(|k| (0.5, (k as f64 * 0.1).sin())).collect();
        let tr = rollout(&s, 0.0, &ctrl, 0.1);
        assert_eq!(tr.len(), 51);
        let (err, ok) = check_consistency(&tr, &Limits::default(), 1e-9);
        assert!(err < 1e-12 && ok);
        let mid = sample(&tr, 2.05).unwrap();
        let expect = exact_step(&tr[20].state(), tr[20].v, tr[20].omega, 0.05);
        assert!((mid.x - expect.x).abs() < 1e-12);
    }
}
