//! Independent checks of returned trajectories for the obstacle planners' tests: our own
//! arc integration and our own distance code (circles and polygons, moving at constant
//! velocity), sampled finely; shared by `tests/barrier.rs` and `tests/decoupled.rs`.

#![allow(dead_code)]

use pursuit::model::{Limits, Obstacle, Shape, TrajectoryPoint};
use pursuit::wire::PlanRequest;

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
                let (dx, dy) = (bx - ax, by - ay);
                let l2 = dx * dx + dy * dy;
                let s = if l2 > 0.0 {
                    (((qx - ax) * dx + (qy - ay) * dy) / l2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                best = best.min(((qx - ax - s * dx).powi(2) + (qy - ay - s * dy).powi(2)).sqrt());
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
