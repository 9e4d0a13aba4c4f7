//! Independent checks of returned trajectories for the obstacle planners' tests: our own
//! arc integration and our own distance code (circles and polygons, moving at constant
//! velocity), sampled finely; shared by `tests/barrier.rs` and `tests/decoupled.rs`.

#![allow(dead_code)]

use std::ops::Range;

use proptest::prelude::*;
use proptest::test_runner::TestCaseError;
use pursuit::model::trajectory::check_consistency;
use pursuit::model::{Limits, Obstacle, Shape, TrajectoryPoint};
use pursuit::wire::{PlanRequest, PlanResponse};

/// Position after holding `(v, w)` for `tau` from `(x, y, th)` (exact arc).
pub fn arc(x: f64, y: f64, th: f64, v: f64, w: f64, tau: f64) -> (f64, f64) {
    if (w * tau).abs() < 1e-7 {
        (x + v * tau * th.cos(), y + v * tau * th.sin())
    } else {
        (
            x + v / w * ((th + w * tau).sin() - th.sin()),
            y + v / w * (th.cos() - (th + w * tau).cos()),
        )
    }
}

/// Distance from `(px, py)` to the segment from `a` to `b`.
pub fn segment_distance(px: f64, py: f64, a: (f64, f64), b: (f64, f64)) -> f64 {
    let ((ax, ay), (bx, by)) = (a, b);
    let (dx, dy) = (bx - ax, by - ay);
    let l2 = dx * dx + dy * dy;
    let s = if l2 > 0.0 {
        (((px - ax) * dx + (py - ay) * dy) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    ((px - ax - s * dx).powi(2) + (py - ay - s * dy).powi(2)).sqrt()
}

/// Signed distance from `(px, py)` to the true boundary of `o` at time `t`.
pub fn true_distance(o: &Obstacle, px: f64, py: f64, t: f64) -> f64 {
    let (sx, sy) = (o.vx * t, o.vy * t);
    match &o.shape {
        Shape::Circle { x, y, radius } => {
            ((px - x - sx).powi(2) + (py - y - sy).powi(2)).sqrt() - radius
        }
        Shape::Polygon { vertices } => {
            let (qx, qy) = (px - sx, py - sy);
            let n = vertices.len();
            let mut best = f64::INFINITY;
            let mut crossings = 0;
            for i in 0..n {
                let (ax, ay) = (vertices[i][0], vertices[i][1]);
                let (bx, by) = (vertices[(i + 1) % n][0], vertices[(i + 1) % n][1]);
                best = best.min(segment_distance(qx, qy, (ax, ay), (bx, by)));
                let (dx, dy) = (bx - ax, by - ay);
                if (ay > qy) != (by > qy) && qx < ax + (qy - ay) * dx / dy {
                    crossings += 1;
                }
            }
            if crossings % 2 == 1 {
                -best
            } else {
                best
            }
        }
    }
}

/// Smallest true clearance along `traj` (segments sampled every ≤ 2 mm of relative
/// motion).
pub fn min_true_clearance(traj: &[TrajectoryPoint], obstacles: &[Obstacle]) -> f64 {
    let vo = obstacles
        .iter()
        .map(|o| o.vx.hypot(o.vy))
        .fold(0.0, f64::max);
    let mut best = f64::INFINITY;
    let mut check = |x: f64, y: f64, t: f64| {
        for o in obstacles {
            best = best.min(true_distance(o, x, y, t));
        }
    };
    if let Some(p) = traj.first() {
        check(p.x, p.y, p.t);
    }
    for w in traj.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        let h = b.t - a.t;
        let n = (((a.v.abs() + vo) * h / 0.002).ceil() as usize).clamp(1, 100_000);
        for k in 1..=n {
            let tau = h * k as f64 / n as f64;
            let (x, y) = arc(a.x, a.y, a.theta, a.v, a.omega, tau);
            check(x, y, a.t + tau);
        }
    }
    best
}

/// Checks every control against the limits (magnitudes and, when set, slew rates).
pub fn limits_hold(traj: &[TrajectoryPoint], l: &Limits) -> Result<(), String> {
    let tol = 1e-9;
    for (i, p) in traj.iter().enumerate() {
        if !(p.v >= -tol && p.v <= l.v_max + tol && p.omega.abs() <= l.omega_max + tol) {
            return Err(format!(
                "point {i}: control ({}, {}) outside the limits",
                p.v, p.omega
            ));
        }
    }
    for (i, w) in traj.windows(2).enumerate() {
        let h = w[1].t - w[0].t;
        if h <= 1e-12 {
            continue;
        }
        // the last point repeats the held control of a shortened final segment
        if i + 2 == traj.len() {
            continue;
        }
        if let Some(a) = l.a_max {
            if (w[1].v - w[0].v).abs() > a * h + 1e-7 {
                return Err(format!(
                    "point {i}: |dv| {} > a_max·dt",
                    (w[1].v - w[0].v).abs()
                ));
            }
        }
        if let Some(a) = l.alpha_max {
            if (w[1].omega - w[0].omega).abs() > a * h + 1e-7 {
                return Err(format!("point {i}: |dω| > alpha_max·dt"));
            }
        }
    }
    Ok(())
}

/// A request from JSON.
pub fn request(json: &str) -> PlanRequest {
    serde_json::from_str(json).expect("test request parses")
}

/// Ranges of a randomised obstacle scene (lengths in m, speeds in m/s): the pursuer
/// starts near the origin with any heading, the target stands `target_dist` ahead in any
/// direction, and the obstacles lie along the line between them.
#[derive(Debug, Clone)]
pub struct SceneRanges {
    /// Pursuer–target distance.
    pub target_dist: Range<f64>,
    /// Bound of each target velocity component.
    pub target_speed: f64,
    /// Bound of an obstacle's lateral offset from the pursuer–target line.
    pub lateral: f64,
    /// Obstacle radius (half-size of a polygon).
    pub radius: Range<f64>,
    /// Bound of each velocity component of a moving obstacle.
    pub obstacle_speed: f64,
    /// How many obstacles.
    pub count: Range<usize>,
    /// Whether the first obstacle may be a triangle instead of a circle.
    pub polygons: bool,
    /// Whether slew limits (`a_max` 1.5 m/s², `alpha_max` 6 rad/s²) may be set.
    pub rates: bool,
}

/// Randomised requests for `planner` with the given `options` (a JSON object's body).
pub fn scene(
    ranges: SceneRanges,
    planner: &'static str,
    options: &'static str,
) -> impl Strategy<Value = PlanRequest> {
    let flag = |on: bool| {
        if on {
            any::<bool>().boxed()
        } else {
            Just(false).boxed()
        }
    };
    let (ts, lat, os) = (ranges.target_speed, ranges.lateral, ranges.obstacle_speed);
    (
        (-1.0..1.0f64, -1.0..1.0f64, -3.1..3.1f64),
        (ranges.target_dist, -3.1..3.1f64, -ts..ts, -ts..ts),
        prop::collection::vec(
            (
                0.3..0.7f64,
                -lat..lat,
                ranges.radius,
                -os..os,
                -os..os,
                any::<bool>(),
            ),
            ranges.count,
        ),
        flag(ranges.polygons),
        flag(ranges.rates),
    )
        .prop_map(
            move |((px, py, th), (dist, dir, tvx, tvy), obs, polygon, rate)| {
                let (tx, ty) = (px + dist * dir.cos(), py + dist * dir.sin());
                let (ux, uy) = (dir.cos(), dir.sin());
                let mut obstacles = Vec::new();
                for (i, (f, lat, r, vx, vy, moving)) in obs.into_iter().enumerate() {
                    let cx = px + f * dist * ux - lat * uy;
                    let cy = py + f * dist * uy + lat * ux;
                    let o = if polygon && i == 0 {
                        Obstacle::polygon(vec![
                            [cx - r, cy - r],
                            [cx + r, cy - 0.5 * r],
                            [cx, cy + r],
                        ])
                    } else {
                        Obstacle::circle(cx, cy, r)
                    };
                    obstacles.push(if moving { o.moving(vx, vy) } else { o });
                }
                let rate = if rate {
                    r#", "a_max": 1.5, "alpha_max": 6"#
                } else {
                    ""
                };
                let json = format!(
                    r#"{{"pursuer": {{"x": {px}, "y": {py}, "theta": {th}}},
                    "limits": {{"v_max": 1, "omega_max": 2 {rate}}},
                    "target": {{"x": {tx}, "y": {ty}, "vx": {tvx}, "vy": {tvy}}},
                    "planner": "{planner}",
                    "options": {{{options}}}}}"#
                );
                let mut req = request(&json);
                req.obstacles = obstacles;
                req
            },
        )
}

/// The checks every randomised scene must pass, whatever the planner reports: not
/// `collided` ⇒ no collision counted and our own fine sampling finds none; a penetration
/// deeper than 1 mm ⇒ `collided`; the ZOH convention and the limits hold at every point.
/// Returns our own smallest clearance (m).
///
/// # Errors
/// The first check that fails, as a proptest failure.
pub fn independent_check(
    req: &PlanRequest,
    r: &PlanResponse,
    collided: bool,
) -> Result<f64, TestCaseError> {
    let own = min_true_clearance(&r.trajectory, &req.obstacles);
    if !collided {
        prop_assert_eq!(r.metrics.collisions, 0);
        prop_assert!(
            own >= -1e-6,
            "status {} but own clearance {}",
            r.status,
            own
        );
    }
    if own < -1e-3 {
        prop_assert!(collided, "penetration {} but status {}", own, r.status);
    }
    let (err, ok) = check_consistency(&r.trajectory, &req.limits, 1e-9);
    prop_assert!(err < 1e-9 && ok, "consistency {}", err);
    if let Err(e) = limits_hold(&r.trajectory, &req.limits) {
        prop_assert!(false, "{}", e);
    }
    Ok(own)
}
