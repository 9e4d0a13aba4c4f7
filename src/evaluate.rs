//! Metrics computed from a returned trajectory, independently of the planner that made
//! it: interception, final error, path length, clearance to the *true* (moving)
//! obstacle boundaries, collisions, peak velocity, control effort, turning and comfort.
//!
//! Between trajectory points the pursuer moves along the exact unicycle arc of the held
//! control (see [`crate::model::trajectory`]); clearance and capture are checked on
//! sub-samples of each segment fine enough that neither the pursuer nor any obstacle
//! moves more than [`SUBSAMPLE_STEP`] between checks — unless that would take more than
//! [`MAX_CHECKS`] obstacle distance evaluations over the whole trajectory (a very long
//! run among many obstacles), in which case the step grows just enough to stay within
//! that budget, so the evaluation's work is bounded whatever the request.

use crate::model::trajectory::sample;
use crate::model::unicycle::exact_step;
use crate::model::{wrap_angle, Obstacle, TargetMotion, TrajectoryPoint, Vec2};
use crate::wire::Metrics;

/// Largest relative motion (m) between two clearance / capture checks.
pub const SUBSAMPLE_STEP: f64 = 0.005;

/// Most obstacle-distance evaluations (sub-samples × obstacles, plus one per sub-sample
/// for the capture check) of one evaluation.
pub const MAX_CHECKS: f64 = 2e7;

/// What the pursuer is after: a moving target, a fixed goal, or nothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Aim {
    Target(TargetMotion),
    Goal(Vec2),
    None,
}

impl Aim {
    /// The aim's position at time `t`, if any.
    pub fn position(&self, t: f64) -> Option<Vec2> {
        match self {
            Aim::Target(m) => Some(m.position(t)),
            Aim::Goal(g) => Some(*g),
            Aim::None => None,
        }
    }

    /// The aim as a target motion (a goal is a stationary target), if any.
    pub fn motion(&self) -> Option<TargetMotion> {
        match self {
            Aim::Target(m) => Some(*m),
            Aim::Goal(g) => Some(TargetMotion::stationary(g.x, g.y)),
            Aim::None => None,
        }
    }
}

/// Computes the contract's metrics for `traj` (times relative to the scene's `t = 0`).
/// `iterations` is left 0 for the caller to fill.
pub fn evaluate(
    traj: &[TrajectoryPoint],
    aim: &Aim,
    obstacles: &[Obstacle],
    capture_radius: f64,
) -> Metrics {
    let mut m = Metrics::default();
    let Some(first) = traj.first() else {
        return m;
    };
    let last = traj.last().unwrap_or(first);
    m.duration = last.t - first.t;
    m.final_error = aim
        .position(last.t)
        .map(|p| (p - last.position()).norm())
        .unwrap_or(0.0);

    let mut min_clear = f64::INFINITY;
    let mut inside = vec![false; obstacles.len()];
    let obstacle_speed = obstacles
        .iter()
        .map(|o| o.velocity().norm())
        .fold(0.0, f64::max);
    let target_speed = match aim {
        Aim::Target(tm) => tm.speed(),
        _ => 0.0,
    };
    let mut check = |t: f64, p: Vec2, m: &mut Metrics| {
        for (k, o) in obstacles.iter().enumerate() {
            let d = o.boundary_distance(p, t);
            min_clear = min_clear.min(d);
            let now_inside = d < 0.0;
            if now_inside && !inside[k] {
                m.collisions += 1;
            }
            inside[k] = now_inside;
        }
        if m.t_intercept.is_none() {
            if let Some(a) = aim.position(t) {
                if (a - p).norm() <= capture_radius {
                    m.t_intercept = Some(t);
                }
            }
        }
    };
    check(first.t, first.position(), &mut m);

    // The sub-sample step: SUBSAMPLE_STEP, or coarser when the checks would exceed
    // MAX_CHECKS over the whole trajectory.
    let relative_motion: f64 = traj
        .windows(2)
        .map(|w| (w[0].v.abs() + obstacle_speed.max(target_speed)) * (w[1].t - w[0].t).max(0.0))
        .sum();
    let per_sample = (obstacles.len() + 1) as f64;
    let step = SUBSAMPLE_STEP.max(relative_motion * per_sample / MAX_CHECKS);

    let mut effort = 0.0;
    let mut omega_sq = 0.0;
    let mut acc_sq = 0.0;
    for w in traj.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        let dt = (b.t - a.t).max(0.0);
        m.path_length += (b.position() - a.position()).norm().max(a.v.abs() * dt);
        m.peak_velocity = m.peak_velocity.max(a.v);
        m.turning += wrap_angle(b.theta - a.theta).abs();
        effort += (a.v * a.v + a.omega * a.omega) * dt;
        omega_sq += a.omega * a.omega * dt;
        if dt > 0.0 {
            let acc = (b.v - a.v) / dt;
            acc_sq += acc * acc * dt;
        }
        let rel = (a.v.abs() + obstacle_speed.max(target_speed)) * dt;
        if obstacles.is_empty() && !capture_possible(a, aim, capture_radius, &m, rel) {
            // Nothing to check on this segment: no obstacle, and the aim cannot come
            // within the capture radius (or the capture was found already).
            continue;
        }
        let n = ((rel / step).ceil() as usize).clamp(1, 10_000);
        for j in 1..=n {
            let tau = dt * j as f64 / n as f64;
            let s = if j == n {
                b.state()
            } else {
                exact_step(&a.state(), a.v, a.omega, tau)
            };
            let captured = m.t_intercept.is_some();
            check(a.t + tau, Vec2::new(s.x, s.y), &mut m);
            if !captured && m.t_intercept.is_some() {
                let outside = a.t + dt * (j - 1) as f64 / n as f64;
                m.t_intercept = Some(refine_capture(a, aim, capture_radius, outside, a.t + tau));
            }
        }
    }
    m.peak_velocity = m.peak_velocity.max(last.v);
    m.control_effort = effort;
    if m.duration > 0.0 {
        m.rms_angular_rate = (omega_sq / m.duration).sqrt();
        m.rms_acceleration = (acc_sq / m.duration).sqrt();
    }
    m.min_clearance = if obstacles.is_empty() {
        None
    } else {
        Some(min_clear)
    };
    m
}

/// Whether the first capture can lie on the segment held from `a` over which the
/// pursuer and the aim together move at most `rel` metres: not yet captured, and the
/// gap at `a` minus `rel` within the capture radius (the gap shrinks no faster than the
/// two move: `|p(t) − g(t)| ≥ |p(a) − g(a)| − rel`).
fn capture_possible(
    a: &TrajectoryPoint,
    aim: &Aim,
    capture_radius: f64,
    m: &Metrics,
    rel: f64,
) -> bool {
    if m.t_intercept.is_some() {
        return false;
    }
    aim.position(a.t).is_some_and(|g| {
        let gap = (g - a.position()).norm();
        gap - rel <= capture_radius + 1e-9 * (1.0 + gap)
    })
}

/// Locates the capture instant found on the sub-sample grid to within 1e-9 s: bisection
/// on the arc held from point `a` between `outside`, the last sub-sample outside the
/// capture radius, and `inside`, the first within it. The returned instant lies inside
/// the radius (by 1e-9 m at least when the crossing is transversal), so the final point
/// of a truncated plan is a capture.
fn refine_capture(
    a: &TrajectoryPoint,
    aim: &Aim,
    capture_radius: f64,
    outside: f64,
    inside: f64,
) -> f64 {
    let within = |t: f64| {
        let s = exact_step(&a.state(), a.v, a.omega, t - a.t);
        aim.position(t)
            .is_some_and(|g| (g - Vec2::new(s.x, s.y)).norm() <= capture_radius - 1e-9)
    };
    let (mut lo, mut hi) = (outside, inside);
    if !within(hi) {
        return inside;
    }
    for _ in 0..60 {
        if hi - lo < 1e-9 {
            break;
        }
        let mid = 0.5 * (lo + hi);
        if within(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    hi
}

/// Cuts `traj` right after the first point within `capture_radius` of the aim, with
/// the final point placed at the capture instant on the held arc (so a plan that
/// intercepts ends at the intercept). Returns the capture time if any.
pub fn truncate_at_capture(
    traj: &mut Vec<TrajectoryPoint>,
    aim: &Aim,
    capture_radius: f64,
) -> Option<f64> {
    let m = evaluate(traj, aim, &[], capture_radius);
    let tc = m.t_intercept?;
    let keep = traj.partition_point(|p| p.t < tc);
    let s = sample(traj, tc)?;
    traj.truncate(keep);
    let mut p = TrajectoryPoint::from_state(tc, &s);
    if let Some(prev) = traj.last() {
        p.mode = prev.mode;
        if (prev.t - tc).abs() < 1e-12 {
            traj.pop();
        }
    }
    traj.push(p);
    Some(tc)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::trajectory::rollout;
    use crate::model::State;

    /// Without obstacles the segments on which no capture can happen are not
    /// sub-sampled; the capture found is the one of the full sub-sampling (an obstacle
    /// far away keeps every segment sub-sampled on the same grid), to the bit.
    #[test]
    fn skipping_segments_without_a_possible_capture_finds_the_same_capture() {
        let mut unit = crate::plan::intercept::cases::uniform_sequence(99);
        let far = [Obstacle::circle(1e4, 1e4, 0.1)];
        let (mut captured, cases) = (0, 200);
        for _ in 0..cases {
            let s = State::at_rest(0.0, 0.0, unit() * 6.0);
            let controls: Vec<(f64, f64)> = (0..60).map(|_| (unit(), 2.0 * unit() - 1.0)).collect();
            let tr = rollout(&s, 0.0, &controls, 0.05);
            // A target crossing near the path (some turning), or a goal on it.
            let p = tr[10 + (unit() * 40.0) as usize].position();
            let aim = if unit() < 0.2 {
                Aim::Goal(p)
            } else {
                let mut t = TargetMotion::constant_velocity(
                    p.x + 0.3 * unit(),
                    p.y + 0.3 * unit(),
                    0.4 * unit() - 0.2,
                    0.4 * unit() - 0.2,
                );
                if unit() < 0.3 {
                    t.turn_rate = unit() - 0.5;
                }
                Aim::Target(t)
            };
            let radius = 0.02 + 0.2 * unit();
            let pruned = evaluate(&tr, &aim, &[], radius);
            let full = evaluate(&tr, &aim, &far, radius);
            assert_eq!(pruned.t_intercept, full.t_intercept);
            assert_eq!(pruned.final_error, full.final_error);
            assert_eq!(pruned.control_effort, full.control_effort);
            captured += usize::from(pruned.t_intercept.is_some());
        }
        assert!(
            captured >= cases / 4 && captured < cases,
            "{captured} of {cases} captured"
        );
    }

    #[test]
    fn straight_line_metrics() {
        let s = State::at_rest(0.0, 0.0, 0.0);
        let tr = rollout(&s, 0.0, &vec![(1.0, 0.0); 30], 0.1);
        let obs = [Obstacle::circle(1.5, 0.5, 0.3)];
        let m = evaluate(&tr, &Aim::Goal(Vec2::new(3.0, 0.0)), &obs, 0.05);
        assert!((m.path_length - 3.0).abs() < 1e-9);
        assert!((m.min_clearance.unwrap() - 0.2).abs() < 1e-6);
        assert_eq!(m.collisions, 0);
        assert!((m.t_intercept.unwrap() - 2.95).abs() < 1e-8);
        assert!((m.control_effort - 3.0).abs() < 1e-9);
    }

    #[test]
    fn long_runs_among_many_obstacles_stay_within_the_check_budget() {
        // 3600 m in 50 000 segments among 256 discs: 2.8e6 sub-samples at 5 mm would
        // take 7e8 distance checks; the step grows so that at most MAX_CHECKS are made,
        // and the disc on the path is still found (it is far wider than the step).
        let s = State::at_rest(0.0, 0.0, 0.0);
        let tr = rollout(&s, 0.0, &vec![(1.0, 0.0); 50_000], 0.072);
        let mut obs: Vec<Obstacle> = (0..255)
            .map(|k| Obstacle::circle(10.0 * k as f64, 5.0, 0.2))
            .collect();
        obs.push(Obstacle::circle(1800.0, 0.0, 0.3));
        let m = evaluate(&tr, &Aim::None, &obs, 0.05);
        assert_eq!(m.collisions, 1);
        assert!(
            (m.min_clearance.unwrap() + 0.3).abs() < 0.2,
            "{:?}",
            m.min_clearance
        );
        assert!((m.path_length - 3600.0).abs() < 1e-6);
    }

    #[test]
    fn collision_with_moving_obstacle_counted_once() {
        let s = State::at_rest(0.0, 0.0, 0.0);
        let tr = rollout(&s, 0.0, &vec![(1.0, 0.0); 40], 0.1);
        // Crosses the path at x = 2 at t = 2 s, moving in +y.
        let obs = [Obstacle::circle(2.0, -2.0, 0.2).moving(0.0, 1.0)];
        let m = evaluate(&tr, &Aim::None, &obs, 0.05);
        assert_eq!(m.collisions, 1);
        assert!(m.min_clearance.unwrap() < -0.15);
    }

    #[test]
    fn truncation_ends_at_capture() {
        let s = State::at_rest(0.0, 0.0, 0.0);
        let mut tr = rollout(&s, 0.0, &vec![(1.0, 0.0); 40], 0.1);
        let tc = truncate_at_capture(&mut tr, &Aim::Goal(Vec2::new(2.0, 0.0)), 0.05).unwrap();
        let last = tr.last().unwrap();
        assert!((last.t - tc).abs() < 1e-12 && (last.x - 1.95).abs() < 1e-8);
    }
}
