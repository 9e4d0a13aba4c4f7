//! Turning a search path (a polyline) into a time-parameterised unicycle trajectory.
//!
//! A pure-pursuit controller runs at a fixed control period `dt` (s) and its commands
//! are held over each period and integrated exactly ([`extend`]), so the trajectory
//! obeys the zero-order-hold convention of [`crate::model::trajectory`]:
//! - progress `s` along the polyline is the closest point to the robot within a window
//!   ahead of the previous progress (monotone, so zig-zags are not re-visited);
//! - the look-ahead point lies `lookahead` metres further along the path (the end
//!   vertex once past it); with `α` the bearing of that point relative to the heading
//!   and `L` its distance, the curvature is `κ = 2·sin α / L`;
//! - speed `v = min(v_max, ω_max/|κ|, √(2·b·remaining))` (`b` = `brake_decel`, m/s²), so
//!   `|ω| = |κ|·v ≤ ω_max`: the robot slows in bends and brakes towards the end;
//! - when `|α| > 60°` the robot turns on the spot (`v = 0`, `|ω| ≤ ω_max`);
//! - with `a_max` / `alpha_max` the command is rate limited
//!   ([`Limits::clamp_with_rates`]).
//!
//! The run stops when the robot comes within `capture_radius` of the end vertex (the
//! trajectory is cut at that instant) or after `time_limit` seconds.

use crate::evaluate::{truncate_at_capture, Aim};
use crate::model::trajectory::extend;
use crate::model::unicycle::exact_step;
use crate::model::{wrap_angle, Limits, State, TrajectoryPoint, Vec2};

/// Default control period (s).
pub const DEFAULT_DT: f64 = 0.05;
/// Default look-ahead distance (m).
pub const DEFAULT_LOOKAHEAD: f64 = 0.3;
/// Default braking deceleration when `a_max` is not given (m/s²).
pub const DEFAULT_BRAKE_DECEL: f64 = 1.0;
/// Most control steps of one run.
pub const MAX_STEPS: usize = crate::plan::options::MAX_TRAJECTORY_POINTS;

/// Path-following settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowParams {
    /// Control period (s).
    pub dt: f64,
    /// Look-ahead distance (m).
    pub lookahead: f64,
    /// Run length limit (s); `None`: `20 + 4·(path length + start-to-end)/v_max +
    /// 2π/ω_max`.
    pub time_limit: Option<f64>,
    /// Braking deceleration towards the end (m/s²).
    pub brake_decel: f64,
}

impl Default for FollowParams {
    fn default() -> Self {
        Self {
            dt: DEFAULT_DT,
            lookahead: DEFAULT_LOOKAHEAD,
            time_limit: None,
            brake_decel: DEFAULT_BRAKE_DECEL,
        }
    }
}

/// A followed path.
#[derive(Debug, Clone, PartialEq)]
pub struct FollowResult {
    pub trajectory: Vec<TrajectoryPoint>,
    /// Whether the robot came within the capture radius of the end vertex.
    pub reached: bool,
    /// Time of the last point (s).
    pub t_end: f64,
    /// The time limit in force (s).
    pub time_limit: f64,
}

/// Follows `path` from `start` within `limits`; see the module doc. An empty path is
/// treated as the start point alone.
pub fn follow_path(
    path: &[Vec2],
    start: &State,
    limits: &Limits,
    capture_radius: f64,
    params: &FollowParams,
) -> FollowResult {
    let p0 = start.position();
    let pts: Vec<Vec2> = if path.is_empty() {
        vec![p0]
    } else {
        path.to_vec()
    };
    let end = pts[pts.len() - 1];
    let mut cum = Vec::with_capacity(pts.len());
    let mut acc = 0.0;
    cum.push(0.0);
    for w in pts.windows(2) {
        acc += (w[1] - w[0]).norm();
        cum.push(acc);
    }
    let total = acc;
    let time_limit = params.time_limit.unwrap_or(
        20.0 + 4.0 * (total + (end - p0).norm()) / limits.v_max
            + std::f64::consts::TAU / limits.omega_max,
    );
    let dt = params.dt;
    let steps = ((time_limit / dt).ceil() as usize).min(MAX_STEPS);
    let mut traj = vec![TrajectoryPoint::from_state(0.0, start)];
    let mut reached = (p0 - end).norm() <= capture_radius;
    let mut progress = 0.0;
    let (mut v_prev, mut w_prev) = (start.v, start.omega);
    let window = 2.0 * params.lookahead + 2.0 * limits.v_max * dt;
    for _ in 0..steps {
        if reached {
            break;
        }
        let Some(last) = traj.last() else { break };
        let s = last.state();
        let p = s.position();
        progress = project(&pts, &cum, p, progress, progress + window);
        let look = if progress + params.lookahead >= total {
            end
        } else {
            point_at(&pts, &cum, progress + params.lookahead)
        };
        let to = look - p;
        let dist = to.norm();
        let remaining = (total - progress).max((end - p).norm());
        let v_ref = limits
            .v_max
            .min((2.0 * params.brake_decel * remaining).sqrt());
        let (v, w) = if dist < 1e-9 {
            (0.0, 0.0)
        } else {
            let alpha = wrap_angle(to.y.atan2(to.x) - s.theta);
            if alpha.abs() > std::f64::consts::FRAC_PI_3 {
                (0.0, alpha.signum() * limits.omega_max.min(alpha.abs() / dt))
            } else {
                let kappa = 2.0 * alpha.sin() / dist;
                let v = if kappa.abs() > 1e-12 {
                    v_ref.min(limits.omega_max / kappa.abs())
                } else {
                    v_ref
                };
                (v, kappa * v)
            }
        };
        let (v, w) = limits.clamp_with_rates(v, w, v_prev, w_prev, dt);
        extend(&mut traj, v, w, dt);
        (v_prev, w_prev) = (v, w);
        // Capture anywhere on the held arc.
        let n = ((v * dt / 0.005).ceil() as usize).clamp(1, 1000);
        for j in 1..=n {
            let q = exact_step(&s, v, w, dt * j as f64 / n as f64).position();
            if (q - end).norm() <= capture_radius {
                reached = true;
                break;
            }
        }
    }
    if reached && traj.len() > 1 {
        truncate_at_capture(&mut traj, &Aim::Goal(end), capture_radius);
    }
    let t_end = traj.last().map_or(0.0, |p| p.t);
    FollowResult {
        trajectory: traj,
        reached,
        t_end,
        time_limit,
    }
}

/// Arc-length parameter of the point of the polyline closest to `p`, searched over
/// `[from, to]` (only the segments overlapping that window are visited).
fn project(pts: &[Vec2], cum: &[f64], p: Vec2, from: f64, to: f64) -> f64 {
    let mut best = (f64::INFINITY, from);
    let first = cum.partition_point(|&c| c < from).saturating_sub(1);
    for i in first..pts.len().saturating_sub(1) {
        if cum[i] > to {
            break;
        }
        let (a, b) = (pts[i], pts[i + 1]);
        let ab = b - a;
        let len = ab.norm();
        if len <= 0.0 {
            continue;
        }
        let lo = ((from - cum[i]) / len).clamp(0.0, 1.0);
        let hi = ((to - cum[i]) / len).clamp(0.0, 1.0);
        let u = ((p - a).dot(&ab) / (len * len)).clamp(lo, hi);
        let d = (p - (a + ab * u)).norm();
        if d < best.0 {
            best = (d, cum[i] + u * len);
        }
    }
    best.1.max(from)
}

/// The point at arc length `s` along the polyline.
fn point_at(pts: &[Vec2], cum: &[f64], s: f64) -> Vec2 {
    let i = cum.partition_point(|&c| c <= s).saturating_sub(1);
    if i + 1 >= pts.len() {
        return pts[pts.len() - 1];
    }
    let len = cum[i + 1] - cum[i];
    if len <= 0.0 {
        return pts[i];
    }
    pts[i] + (pts[i + 1] - pts[i]) * ((s - cum[i]) / len)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::trajectory::check_consistency;

    #[test]
    fn follows_an_l_shaped_path_within_limits() {
        let path = [
            Vec2::new(0.0, 0.0),
            Vec2::new(2.0, 0.0),
            Vec2::new(2.0, 2.0),
        ];
        let limits = Limits::default();
        let r = follow_path(
            &path,
            &State::at_rest(0.0, 0.0, 0.0),
            &limits,
            0.05,
            &FollowParams::default(),
        );
        assert!(r.reached);
        let last = r.trajectory.last().unwrap();
        assert!((last.position() - path[2]).norm() <= 0.05 + 1e-9);
        let (err, ok) = check_consistency(&r.trajectory, &limits, 1e-9);
        assert!(err < 1e-9 && ok);
    }

    #[test]
    fn turns_round_when_the_path_is_behind() {
        let path = [Vec2::new(0.0, 0.0), Vec2::new(-1.0, 0.0)];
        let r = follow_path(
            &path,
            &State::at_rest(0.0, 0.0, 0.0),
            &Limits::default(),
            0.05,
            &FollowParams::default(),
        );
        assert!(r.reached);
        assert!(r.trajectory[0].v == 0.0 && r.trajectory[0].omega.abs() > 0.0);
    }
}
