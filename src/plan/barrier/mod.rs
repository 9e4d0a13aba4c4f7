//! Integrated controller with logarithmic barriers (chapter 5), `"planner":"barrier"`.
//!
//! One cost — tracking (`wd`), logarithmic obstacle and steering barriers (`wb`) and a
//! logarithmic speed barrier (`wv`) — minimised by a shrinking-horizon MPC ([`mpc`]):
//! every `options.update_period` seconds the problem is re-solved from the current
//! (simulated) state, warm-started from the shifted previous solution, with moving
//! obstacles predicted forward at their velocity; the first control is applied (zero-order
//! hold, exact arcs, within the limits). [`plan`] returns the closed-loop trajectory of
//! the whole run, which ends at the intercept (capture radius) or at the time limit.
//!
//! The horizon ends at the predicted intercept (the stages shrink down to 1 % of the update
//! period so that the end does not recede as it nears), where a terminal penalty
//! `terminal_weight · wd · ‖p − p_tgt‖²` stands for the intercept condition. The
//! predicted intercept is initially the optimal intercept time of the obstacle-free
//! intercept problem ([`crate::plan::intercept::solve`]; the cruise bound below when it
//! has no solution), so that without obstacles the MPC reproduces the intercept
//! solution. It only shrinks as time passes, except when even a point moving at `v_max`
//! can no longer meet the target by then (a detour): it is then re-predicted as the
//! earliest meeting time at a cruise speed (`options.cruise_speed_fraction · v_max`,
//! default 0.8 — the speed barrier makes `v_max` itself unreachable) plus the time to
//! turn onto the line of sight at `ω_max`.
//!
//! The status is computed from the returned trajectory against the true (moving)
//! obstacle boundaries by [`crate::evaluate::evaluate`]: `collided` when any boundary is
//! crossed, else `intercepted` or `timeout`.
//!
//! Options (all optional): `update_period` (s, 0.1), `horizon_steps` (24),
//! `sqp_iterations` (4), `influence_distance` (m, default `2·v_max/ω_max` clamped to
//! [0.3, 3]), `terminal_weight` (20), `obstacle_slots` (8: linearised obstacle
//! constraints on the nearest obstacles of each node; with 4 the 13-disc `populated`
//! scene spent 53 of 180 steps without a strictly feasible iterate), `warm_start`
//! (true), `cruise_speed_fraction` (0.8), `time_limit` (s, 60), `capture_radius`.

pub mod mpc;
pub mod predict;
mod qp;

pub use mpc::{BarrierMpc, MpcConfig, StepReport};
pub use predict::earliest_meeting;

use super::intercept::{self, InterceptProblem, InterceptSettings};
use super::{PlanOutcome, Scene};
use crate::error::ValidationError;
use crate::evaluate::{evaluate, truncate_at_capture, SUBSAMPLE_STEP};
use crate::model::unicycle::exact_step;
use crate::model::{wrap_angle, State, TargetMotion, TrajectoryPoint};
use serde_json::{json, Map, Value};
use std::time::Instant;

/// Most closed-loop steps of one run (`time_limit / update_period`).
pub const MAX_STEPS: usize = 20_000;

/// Most stage iterations (`steps × horizon_steps × sqp_iterations`) of one run: the
/// MPC's work. The defaults (60 s at 0.1 s, 24 stages, 4 iterations) take 57 600;
/// measured in the dev profile with 256 obstacles, 600 steps took 8 s
/// (`tests/bounded_work.rs`), so this bound keeps the worst request near the default
/// solve deadline only in an optimised build.
pub const MAX_WORK: usize = 100_000;

/// Validated settings of a barrier run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BarrierSettings {
    pub mpc: MpcConfig,
    /// Run length limit (s).
    pub time_limit: f64,
    /// Cruise speed used to predict the intercept, as a fraction of `v_max`.
    pub cruise_speed_fraction: f64,
}

impl BarrierSettings {
    /// Reads the options of `scene`.
    ///
    /// # Errors
    /// [`ValidationError`] naming `options.<name>` for a value out of range, or
    /// `options.time_limit` when the run would exceed [`MAX_STEPS`] steps or
    /// [`MAX_WORK`] stage iterations.
    pub fn from_scene(scene: &Scene) -> Result<Self, ValidationError> {
        let o = &scene.options;
        let l = &scene.limits;
        let d_inf_default = (2.0 * l.v_max / l.omega_max).clamp(0.3, 3.0);
        let update_period = o.f64_in("update_period", 0.1, 0.01, 2.0)?;
        let time_limit = o.f64_in("time_limit", 60.0, 0.01, 3600.0)?;
        let steps = o.steps_within(
            "update_period",
            update_period,
            "time_limit",
            time_limit,
            MAX_STEPS,
        )?;
        let mpc = MpcConfig {
            horizon_steps: o.usize_in("horizon_steps", 24, 4, 120)?,
            update_period,
            min_stage: 0.01 * update_period,
            influence_distance: o.f64_in("influence_distance", d_inf_default, 1e-3, 100.0)?,
            terminal_weight: o.f64_in("terminal_weight", 20.0, 0.0, 1e6)?,
            terminal_width: scene.capture_radius,
            sqp_iterations: o.usize_in("sqp_iterations", 4, 1, 50)?,
            obstacle_slots: o.usize_in("obstacle_slots", 8, 0, 16)?,
            warm_start: o.bool_or("warm_start", true)?,
            reuse_workspace: true,
        };
        // The work of a run: closed-loop steps × horizon stages × SQP iterations.
        let work = steps * mpc.horizon_steps * mpc.sqp_iterations;
        if work > MAX_WORK {
            return Err(ValidationError::new(
                "options.time_limit",
                format!(
                    "time_limit / update_period × horizon_steps × sqp_iterations = {work} \
                     stage iterations; at most {MAX_WORK} are allowed (lower time_limit, \
                     horizon_steps or sqp_iterations, or raise update_period)"
                ),
            ));
        }
        Ok(Self {
            mpc,
            time_limit,
            cruise_speed_fraction: o.f64_in("cruise_speed_fraction", 0.8, 0.05, 1.0)?,
        })
    }
}

/// A closed-loop barrier run.
#[derive(Debug, Clone, PartialEq)]
pub struct BarrierRun {
    /// ZOH trajectory, ending at capture or at the time limit.
    pub trajectory: Vec<TrajectoryPoint>,
    /// Capture time (s), if captured.
    pub t_intercept: Option<f64>,
    /// Per-step reports with the measured solve time (ms).
    pub steps: Vec<(f64, StepReport, f64)>,
    /// Clarabel workspaces built.
    pub workspace_builds: usize,
    /// Initial predicted intercept time (s) and its source.
    pub initial_prediction: (f64, &'static str),
}

/// The free-time optimal intercept time without obstacles (s), if the intercept
/// problem is solved (its solver options are the request's, see
/// [`crate::plan::intercept::InterceptSettings::from_options`]).
fn intercept_time_prediction(scene: &Scene, target: &TargetMotion) -> Option<f64> {
    let mut prob = InterceptProblem::new(scene.pursuer, scene.limits, *target, scene.weights);
    prob.settings = InterceptSettings::from_options(&scene.options).ok()?;
    prob.settings.capture_radius = scene.capture_radius;
    let sol = intercept::solve(&prob).ok()?;
    if sol.feasible {
        sol.t_intercept.filter(|t| t.is_finite() && *t > 0.0)
    } else {
        None
    }
}

/// Predicted intercept time (absolute, s) from `s` at time `t`.
fn predict_intercept(s: &State, t: f64, speed: f64, omega_max: f64, target: &TargetMotion) -> f64 {
    match earliest_meeting(s.position(), speed, target, t, 1e4) {
        Some(tm) => {
            let aim = target.position(t + tm) - s.position();
            let turn = wrap_angle(aim.y.atan2(aim.x) - s.theta).abs() / omega_max;
            t + tm + turn
        }
        None => t + 1e4,
    }
}

/// Runs the MPC in closed loop on `scene` (the target or goal of the scene).
///
/// # Errors
/// [`ValidationError`] when the scene has no target or goal, or for bad options.
pub fn simulate(scene: &Scene, settings: &BarrierSettings) -> Result<BarrierRun, ValidationError> {
    let target = scene.require_target()?;
    let limits = scene.limits;
    let dt = settings.mpc.update_period;
    let cruise = settings.cruise_speed_fraction * limits.v_max;
    let mut mpc = BarrierMpc::new(
        settings.mpc,
        limits,
        scene.weights,
        target,
        scene.obstacles.clone(),
    );
    let mut s = scene.pursuer;
    let mut u_prev = limits.clamp(s.v, s.omega);
    let mut traj = vec![TrajectoryPoint::from_state(0.0, &s)];
    let mut steps = Vec::new();
    let cr = scene.capture_radius;
    let captured_now = |p: crate::model::Vec2, t: f64| (target.position(t) - p).norm() <= cr;
    // Initial prediction: the optimal intercept time without obstacles, when the
    // intercept problem can be solved; else the cruise-speed bound.
    let (mut t_end, source) = match intercept_time_prediction(scene, &target) {
        Some(t) => (t, "intercept-solve"),
        None => (
            predict_intercept(&s, 0.0, cruise, limits.omega_max, &target),
            "cruise-bound",
        ),
    };
    let initial_prediction = (t_end, source);
    let n_steps = ((settings.time_limit / dt) - 1e-9).ceil().max(1.0) as usize;
    let mut captured = captured_now(s.position(), 0.0);
    for i in 0..n_steps {
        if captured {
            break;
        }
        let t = i as f64 * dt;
        // The prediction only recedes when even a point at v_max can no longer meet
        // the target by it (a detour); it is then re-predicted at the cruise speed.
        if predict_intercept(&s, t, limits.v_max, limits.omega_max, &target) > t_end {
            t_end = predict_intercept(&s, t, cruise, limits.omega_max, &target);
        }
        let clock = Instant::now();
        let rep = mpc.step(&s, t, u_prev, t_end);
        let ms = clock.elapsed().as_secs_f64() * 1e3;
        let (v, w) = limits.clamp_with_rates(rep.v, rep.omega, u_prev.0, u_prev.1, dt);
        if let Some(last) = traj.last_mut() {
            last.v = v;
            last.omega = w;
        }
        s.v = v;
        s.omega = w;
        let next = exact_step(&s, v, w, dt);
        // capture inside the segment (fine sub-samples)
        let rel = (v + target.speed()) * dt;
        let nsub = ((rel / SUBSAMPLE_STEP).ceil() as usize).clamp(1, 10_000);
        for j in 1..=nsub {
            let tau = dt * j as f64 / nsub as f64;
            let p = exact_step(&s, v, w, tau).position();
            if captured_now(p, t + tau) {
                captured = true;
                break;
            }
        }
        traj.push(TrajectoryPoint::from_state(t + dt, &next));
        steps.push((t, rep, ms));
        s = next;
        u_prev = (v, w);
    }
    let aim = crate::evaluate::Aim::Target(target);
    let t_intercept = truncate_at_capture(&mut traj, &aim, cr);
    Ok(BarrierRun {
        trajectory: traj,
        t_intercept,
        steps,
        workspace_builds: mpc.workspace_builds(),
        initial_prediction,
    })
}

/// RMS distance to the aim over the points of `traj` (m).
pub fn tracking_error_rms(traj: &[TrajectoryPoint], aim: &crate::evaluate::Aim) -> f64 {
    let e2: Vec<f64> = traj
        .iter()
        .filter_map(|p| aim.position(p.t).map(|a| (a - p.position()).norm_squared()))
        .collect();
    if e2.is_empty() {
        0.0
    } else {
        (e2.iter().sum::<f64>() / e2.len() as f64).sqrt()
    }
}

/// Median and maximum of `xs` (0 for an empty slice).
pub fn p50_max(xs: &[f64]) -> (f64, f64) {
    if xs.is_empty() {
        return (0.0, 0.0);
    }
    let mut v = xs.to_vec();
    v.sort_by(|a, b| a.total_cmp(b));
    (v[v.len() / 2], v[v.len() - 1])
}

/// Plans `scene` with the integrated log-barrier MPC.
///
/// # Errors
/// [`ValidationError`] when the scene has neither target nor goal, or for options out
/// of range (named `options.<name>`).
pub fn plan(scene: &Scene) -> Result<PlanOutcome, ValidationError> {
    let settings = BarrierSettings::from_scene(scene)?;
    let run = simulate(scene, &settings)?;
    let m = evaluate(
        &run.trajectory,
        &scene.aim,
        &scene.obstacles,
        scene.capture_radius,
    );
    let status = if m.collisions > 0 {
        "collided"
    } else if run.t_intercept.is_some() {
        "intercepted"
    } else {
        "timeout"
    };
    let times: Vec<f64> = run.steps.iter().map(|s| s.2).collect();
    let (p50, max) = p50_max(&times);
    let iterations: usize = run.steps.iter().map(|s| s.1.iterations).sum();
    let qp_iterations: usize = run.steps.iter().map(|s| s.1.qp_iterations).sum();
    let infeasible = run.steps.iter().filter(|s| !s.1.feasible).count();
    let mut status_counts = Map::new();
    let mut seed_counts = Map::new();
    for (_, r, _) in &run.steps {
        let e = status_counts
            .entry(r.qp_status.to_string())
            .or_insert(Value::from(0));
        *e = Value::from(e.as_u64().unwrap_or(0) + 1);
        let key = if r.seed == "warm" { "warm" } else { "fresh" };
        let e = seed_counts.entry(key.to_string()).or_insert(Value::from(0));
        *e = Value::from(e.as_u64().unwrap_or(0) + 1);
    }
    let per_step: Vec<Value> = run
        .steps
        .iter()
        .map(|(t, r, ms)| {
            json!({
                "t": t,
                "horizon": r.horizon,
                "iterations": r.iterations,
                "qp_iterations": r.qp_iterations,
                "status": r.qp_status,
                "feasible": r.feasible,
                "cost": if r.cost.is_finite() { Value::from(r.cost) } else { Value::Null },
                "seed": r.seed,
                "solve_ms": ms,
            })
        })
        .collect();
    let c = settings.mpc;
    let solver = json!({
        "method": "shrinking-horizon SQP with log barriers (clarabel QP, line search on the true cost)",
        "horizon_steps": c.horizon_steps,
        "update_period": c.update_period,
        "influence_distance": c.influence_distance,
        "terminal_weight": c.terminal_weight,
        "sqp_iterations_max": c.sqp_iterations,
        "weights": {"wd": scene.weights.wd, "wb": scene.weights.wb, "wv": scene.weights.wv},
        "steps": run.steps.len(),
        "sqp_iterations": iterations,
        "qp_iterations": qp_iterations,
        "relaxed_steps": infeasible,
        "qp_status_counts": status_counts,
        "seed_counts": seed_counts,
        "workspace_builds": run.workspace_builds,
        "initial_intercept_prediction": {"t": run.initial_prediction.0, "source": run.initial_prediction.1},
        "solve_ms_p50": p50,
        "solve_ms_max": max,
        "per_step": per_step,
    });
    let mut extra = Map::new();
    extra.insert("solve_ms_p50".into(), json!(p50));
    extra.insert("solve_ms_max".into(), json!(max));
    extra.insert("mpc_steps".into(), json!(run.steps.len()));
    extra.insert(
        "tracking_error_rms".into(),
        json!(tracking_error_rms(&run.trajectory, &scene.aim)),
    );
    Ok(PlanOutcome {
        status: status.into(),
        trajectory: run.trajectory,
        iterations,
        solver,
        extra_metrics: extra,
    })
}
