//! A reproducible set of varied intercept problems, shared by the benchmarks, the
//! accuracy tests and the percentile example: named geometries (stationary ahead and
//! behind, crossing, receding, approaching, turning, heavy weights, fixed horizon) and
//! random ones (headings, ranges, speeds, limits, weights, turning targets, fixed
//! horizons) from a seeded generator. Pure: no IO, no clock.

use super::bounds::turn_then_run_time;
use super::{InterceptProblem, InterceptReplanner, InterceptSolution};
use crate::error::ValidationError;
use crate::evaluate::Aim;
use crate::model::unicycle::exact_step;
use crate::model::{Limits, State, TargetMotion, Vec2};
use crate::plan::replan::ReplanInput;
use crate::plan::Weights;

fn weights(wt: f64, wd: f64, wv: f64) -> Weights {
    Weights {
        wt,
        wd,
        wv,
        wb: 0.0,
    }
}

/// A feasible fixed horizon (s): `factor` times the turn-then-run meeting time.
fn horizon_for(p: &InterceptProblem, factor: f64) -> Option<f64> {
    turn_then_run_time(
        p.pursuer.position(),
        p.pursuer.theta,
        p.limits.v_max,
        p.limits.omega_max,
        &p.target,
        false,
        p.settings.t_max,
    )
    .map(|t| factor * t.max(1e-3))
}

/// The named geometries (default settings).
pub fn named() -> Vec<(String, InterceptProblem)> {
    let w = Weights::default();
    let at = |x: f64, y: f64, th: f64| State::at_rest(x, y, th);
    let mut v: Vec<(&str, InterceptProblem)> = vec![
        (
            "stationary_ahead",
            InterceptProblem::new(
                at(0.0, 0.0, 0.0),
                Limits::new(3.0, 2.0),
                TargetMotion::stationary(2.0, 0.0),
                w,
            ),
        ),
        (
            "stationary_behind",
            InterceptProblem::new(
                at(0.0, 0.0, 0.0),
                Limits::new(1.0, 1.0),
                TargetMotion::stationary(-3.0, 0.4),
                w,
            ),
        ),
        (
            "crossing",
            InterceptProblem::new(
                at(0.0, 0.0, 0.0),
                Limits::new(2.0, 2.0),
                TargetMotion::constant_velocity(3.0, 1.5, -0.2, 0.4),
                w,
            ),
        ),
        (
            "behind_moving",
            InterceptProblem::new(
                at(0.0, 0.0, 0.0),
                Limits::new(1.0, 1.0),
                TargetMotion::constant_velocity(-3.0, 0.5, 0.0, 0.3),
                w,
            ),
        ),
        (
            "receding",
            InterceptProblem::new(
                at(0.0, 0.0, 0.3),
                Limits::new(1.5, 1.5),
                TargetMotion::constant_velocity(4.0, 1.0, 0.8, 0.2),
                w,
            ),
        ),
        (
            "approaching_fast",
            InterceptProblem::new(
                at(0.0, 0.0, 0.0),
                Limits::new(1.0, 1.5),
                TargetMotion::constant_velocity(5.0, -2.0, -1.0, 1.2),
                w,
            ),
        ),
        (
            "turning",
            InterceptProblem::new(
                at(0.0, 0.0, 0.5),
                Limits::new(1.0, 1.0),
                TargetMotion {
                    x: 3.0,
                    y: 2.0,
                    vx: 0.5,
                    vy: 0.0,
                    turn_rate: 0.4,
                },
                w,
            ),
        ),
        (
            "heavy_wd",
            InterceptProblem::new(
                at(0.0, 0.0, 1.0),
                Limits::new(1.5, 2.0),
                TargetMotion::constant_velocity(4.0, -1.0, 0.2, 0.3),
                weights(1.0, 8.0, 1.0),
            ),
        ),
        (
            "heavy_wv",
            InterceptProblem::new(
                at(0.0, 0.0, -0.5),
                Limits::new(1.5, 2.0),
                TargetMotion::constant_velocity(3.0, 2.0, -0.3, 0.1),
                weights(1.0, 1.0, 8.0),
            ),
        ),
    ];
    let mut fixed = InterceptProblem::new(
        at(0.0, 0.0, 0.0),
        Limits::new(2.0, 2.0),
        TargetMotion::constant_velocity(3.0, 1.5, -0.2, 0.4),
        w,
    );
    fixed.horizon = Some(4.0);
    v.push(("fixed_horizon", fixed));
    v.into_iter().map(|(n, p)| (n.to_string(), p)).collect()
}

/// A reproducible pseudo-random sequence in `[0, 1)` from `seed` (a 64-bit LCG, the
/// top 53 bits of each state): the generator of [`random`] and of the crate's seeded
/// test and example sequences.
pub fn uniform_sequence(seed: u64) -> impl FnMut() -> f64 {
    let mut state = seed;
    move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// `count` random problems from `seed` (default settings): pursuer heading uniform,
/// range 1.5–25 m in any direction, `v_max` 0.5–3 m/s, `ω_max` 0.5–3 rad/s, target
/// speed up to 0.8 `v_max`, a third of them turning (|rate| ≤ 0.5 rad/s), weights
/// `wt` 0.2–2, `wd` 0–8, `wv` 0.1–8, one in five with a fixed horizon 1.1–1.6 times
/// the turn-then-run meeting time.
pub fn random(count: usize, seed: u64) -> Vec<(String, InterceptProblem)> {
    let mut u = uniform_sequence(seed ^ 0x9e37_79b9_7f4a_7c15);
    let tau = std::f64::consts::TAU;
    (0..count)
        .map(|i| {
            let v_max = 0.5 + 2.5 * u();
            let omega_max = 0.5 + 2.5 * u();
            let range = 1.5 + 23.5 * u();
            let bearing = tau * u();
            let p = Vec2::new(range * bearing.cos(), range * bearing.sin());
            let speed = 0.8 * v_max * u();
            let course = tau * u();
            let turn_rate = if u() < 1.0 / 3.0 {
                (u() - 0.5) * 1.0
            } else {
                0.0
            };
            let tg = TargetMotion {
                x: p.x,
                y: p.y,
                vx: speed * course.cos(),
                vy: speed * course.sin(),
                turn_rate,
            };
            let w = weights(0.2 + 1.8 * u(), 8.0 * u(), 0.1 + 7.9 * u());
            let mut prob = InterceptProblem::new(
                State::at_rest(0.0, 0.0, tau * u() - std::f64::consts::PI),
                Limits::new(v_max, omega_max),
                tg,
                w,
            );
            if u() < 0.2 {
                prob.horizon = horizon_for(&prob, 1.1 + 0.5 * u());
            }
            (format!("random_{i:02}"), prob)
        })
        .collect()
}

/// The varied set: [`named`] then [`random`]`(count, seed)`.
pub fn varied(count: usize, seed: u64) -> Vec<(String, InterceptProblem)> {
    let mut v = named();
    v.extend(random(count, seed));
    v
}

/// A warm-replan scenario: the replanner after its cold replan of a case at `t0 = 0`,
/// and the estimate `dt` later — the pursuer advanced `dt` along the plan, with
/// estimate noise — with the target re-based to that time.
#[derive(Debug, Clone)]
pub struct WarmCase {
    /// The replanner holding the first replan's warm state.
    pub replanner: InterceptReplanner,
    /// The first (cold) replan's solution.
    pub first: InterceptSolution,
    /// `t0` of the second replan (s).
    pub t0: f64,
    /// The noisy estimate at `t0`.
    pub state: State,
    /// The target re-based to `t0`.
    pub target: TargetMotion,
    /// The problem the second replan solves (for a cold reference solve).
    pub problem: InterceptProblem,
}

impl WarmCase {
    /// The second replan's input.
    pub fn input(&self) -> ReplanInput<'static> {
        ReplanInput {
            t0: self.t0,
            state: self.state,
            aim: Aim::Target(self.target),
            obstacles: &[],
        }
    }
}

/// The state `dt` along a zero-order-hold trajectory (its last point beyond the end).
fn along(traj: &[crate::model::TrajectoryPoint], dt: f64) -> State {
    let i = traj.partition_point(|p| p.t <= dt).saturating_sub(1);
    let p = &traj[i];
    let s = exact_step(&p.state(), p.v, p.omega, (dt - p.t).max(0.0));
    State {
        v: p.v,
        omega: p.omega,
        ..s
    }
}

/// The warm scenario of `problem` ([`WarmCase`]): the estimate `dt` s along the first
/// plan, off by up to `noise` m in position (and `noise` rad in heading), drawn from
/// `seed`. `None` when the first replan has no trajectory to follow.
///
/// # Errors
/// [`ValidationError`] from the replanner.
pub fn warm_case(
    problem: &InterceptProblem,
    dt: f64,
    noise: f64,
    seed: u64,
) -> Result<Option<WarmCase>, ValidationError> {
    let mut replanner = InterceptReplanner::for_problem(problem);
    let first = replanner.solve(&ReplanInput {
        t0: 0.0,
        state: problem.pursuer,
        aim: Aim::Target(problem.target),
        obstacles: &[],
    })?;
    if !first.feasible || first.trajectory.len() < 2 {
        return Ok(None);
    }
    let mut r = random(1, seed);
    let jitter = r.pop().map(|(_, p)| p.target).unwrap_or(problem.target);
    // Three numbers in [−1, 1] from the generator's target position and speed.
    let unit = |x: f64| (x / 25.0).clamp(-1.0, 1.0);
    let mut state = along(&first.trajectory, dt);
    state.x += noise * unit(jitter.x);
    state.y += noise * unit(jitter.y);
    state.theta += noise * unit(jitter.vx.signum() * 25.0 * jitter.vy.abs().min(1.0));
    let target = problem.target.shifted(dt);
    let mut next = problem.clone();
    next.pursuer = state;
    next.target = target;
    next.horizon = problem.horizon.map(|h| h - dt);
    Ok(Some(WarmCase {
        replanner,
        first,
        t0: dt,
        state,
        target,
        problem: next,
    }))
}
