//! Integrated controller with logarithmic barriers (chapter 5), `"planner":"barrier"`.
//!
//! A receding-horizon MPC ([`mpc`]) in which obstacles enter the cost through
//! logarithmic barriers. Every replan runs **one real-time MPC step**
//! ([`BarrierReplanner`], the service's replanner for `barrier`): one SQP iteration
//! (two on a cold start) from the previous solution shifted in time, with the clarabel
//! workspace built once and updated in place. Its plan is the step's predicted horizon
//! trajectory (the ZOH controls of all stages on exact arcs) from `t0`. [`plan`] runs
//! it in the one closed loop ([`crate::plan::replan::closed_loop::run`], a replan every
//! `options.update_period`) and returns the flown trajectory, which ends at the intercept
//! (capture radius) or at the time limit.
//!
//! **Objectives** (`options.speed_barrier`):
//! - `"box"` (default): DESIGN.md's intercept problem — time `wt`, tracking `wd`,
//!   quadratic effort `wv(v² + ω²)`, hard box and slew limits in the QP — plus the
//!   obstacle barriers `wb`; the horizon end `T` is a decision variable of the step
//!   (free terminal time), started from the earliest meeting at a cruise speed and
//!   refined by every step. Without obstacles it reproduces the intercept planner's
//!   `T*`.
//! - `"log"`: the thesis' chapter-5 cost — tracking `wd`, logarithmic obstacle and
//!   steering barriers `wb`, a logarithmic speed barrier `wv` — with the horizon ending
//!   at a predicted intercept: initially the optimal intercept time of the
//!   obstacle-free intercept problem ([`crate::plan::intercept::solve`], inside the
//!   first replan and its `solve_ms`), only shrinking, except when even a point at
//!   `v_max` can no longer meet the target by then (a detour): it is then re-predicted
//!   as the earliest meeting at `options.cruise_speed_fraction · v_max` plus the time to
//!   turn onto the line of sight at `ω_max`.
//!
//! A step without a strictly feasible iterate (e.g. a moving obstacle already inside the
//! buffer) says so: its plan is flown (`status: "relaxed"`) only when its first period
//! stays clear of the buffered circles and no knot is inside a true boundary; otherwise
//! (`status: "braking"`) it brakes to a stop within the slew limits. The run's status is computed from the flown trajectory against the true
//! (moving) obstacle boundaries by [`crate::evaluate::evaluate`]: `collided` when any
//! boundary is crossed, else `intercepted` or `timeout`.
//!
//! Options (all optional): `speed_barrier` (`"box"`), `update_period` (s, 0.1),
//! `horizon_steps` (24), `sqp_iterations` (1 per warm step), `influence_distance` (m,
//! default `2·v_max/ω_max` clamped to [0.3, 3]), `terminal_weight` (20),
//! `obstacle_slots` (3: linearised obstacle constraints on the nearest obstacles of each
//! node), `warm_start` (true), `reseed` (true: a warm step also scores the cold seeds on
//! the re-predicted horizon and starts from the best when it is clearly cheaper, see
//! [`MpcConfig::reseed`]), `cruise_speed_fraction` (0.8), `time_limit` (s, 60),
//! `capture_radius`, `qp_solver` (`"riccati"`: the structured interior point of
//! [`ocp_qp`]; `"clarabel"`: clarabel on the sparse QP, for comparison),
//! `acceleration_weight` (0: the weight `wa` of a `wa ∫ a² dt` term in the step's cost,
//! see [`MpcConfig::acceleration_weight`]).

pub mod detour;
pub mod mpc;
pub mod ocp_qp;
pub mod predict;
mod qp;
pub mod replan;

pub use mpc::{BarrierMpc, MpcConfig, Objective, QpSettings, QpSolver, StepReport};
pub use predict::earliest_meeting;
pub use replan::BarrierReplanner;

use super::replan::closed_loop::{self, LoopSettings};
use super::{PlanOutcome, Scene};
use crate::error::ValidationError;
use crate::evaluate::evaluate;
use crate::model::TrajectoryPoint;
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
            MAX_STEPS.min(scene.budget.max_points),
        )?;
        let objective = match o.choice("speed_barrier", "box", &["box", "log"])? {
            "log" => Objective::LogSpeed,
            _ => Objective::Intercept,
        };
        let mpc = MpcConfig {
            horizon_steps: o.usize_in("horizon_steps", 24, 4, 120)?,
            update_period,
            min_stage: 0.01 * update_period,
            max_horizon: time_limit.max(10.0 * update_period),
            influence_distance: o.f64_in("influence_distance", d_inf_default, 1e-3, 100.0)?,
            terminal_weight: o.f64_in("terminal_weight", 20.0, 0.0, 1e6)?,
            terminal_width: scene.capture_radius,
            sqp_iterations: o.usize_in("sqp_iterations", 1, 1, 50)?,
            obstacle_slots: o.usize_in("obstacle_slots", 3, 0, 16)?,
            warm_start: o.bool_or("warm_start", true)?,
            reseed: o.bool_or("reseed", true)?,
            reuse_workspace: true,
            qp: QpSettings {
                solver: match o.choice("qp_solver", "riccati", &["riccati", "clarabel"])? {
                    "clarabel" => QpSolver::Clarabel,
                    _ => QpSolver::Riccati,
                },
                ..QpSettings::default()
            },
            objective,
            acceleration_weight: o.f64_in(
                "acceleration_weight",
                mpc::DEFAULT_ACCELERATION_WEIGHT,
                0.0,
                1e6,
            )?,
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

/// Increments `map[key]`.
fn count(map: &mut Map<String, Value>, key: &str) {
    let e = map.entry(key.to_string()).or_insert(Value::from(0));
    *e = Value::from(e.as_u64().unwrap_or(0) + 1);
}

/// Plans `scene` with the barrier MPC in closed loop: one real-time step per replan,
/// a replan every `options.update_period` (see the module doc).
///
/// # Errors
/// [`ValidationError`] when the scene has neither target nor goal, or for options out
/// of range (named `options.<name>`).
pub fn plan(scene: &Scene) -> Result<PlanOutcome, ValidationError> {
    let settings = BarrierSettings::from_scene(scene)?;
    scene.require_target()?;
    let mut replanner = BarrierReplanner::new(scene)?.recording();
    let clock = Instant::now();
    let stopwatch = move || clock.elapsed().as_secs_f64();
    let loop_settings = LoopSettings {
        update_period: settings.mpc.update_period,
        time_limit: settings.time_limit,
        capture_radius: scene.capture_radius,
    };
    let run = closed_loop::run(scene, &mut replanner, &loop_settings, Some(&stopwatch))?;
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
    let times = run.solve_ms();
    let (p50, max) = p50_max(&times);
    let steps = replanner.history();
    let iterations: usize = steps.iter().map(|s| s.1.iterations).sum();
    let qp_iterations: usize = steps.iter().map(|s| s.1.qp_iterations).sum();
    let relaxed = steps.iter().filter(|s| !s.1.feasible).count();
    let braking = run.replans.iter().filter(|r| r.status == "braking").count();
    let mut status_counts = Map::new();
    let mut seed_counts = Map::new();
    for (_, r) in steps {
        count(&mut status_counts, r.qp_status);
        count(
            &mut seed_counts,
            if r.seed == "warm" { "warm" } else { "fresh" },
        );
    }
    let per_step: Vec<Value> = steps
        .iter()
        .zip(&run.replans)
        .map(|((t, r), rec)| {
            json!({
                "t": t,
                "horizon": r.horizon,
                "iterations": r.iterations,
                "qp_iterations": r.qp_iterations,
                "status": r.qp_status,
                "feasible": r.feasible,
                "cost": if r.cost.is_finite() { Value::from(r.cost) } else { Value::Null },
                "seed": r.seed,
                "solve_ms": rec.solve_ms,
            })
        })
        .collect();
    let c = settings.mpc;
    let method = match c.objective {
        Objective::Intercept => {
            "real-time iteration: one SQP step per replan (clarabel QP, free terminal time, hard box limits, log obstacle barriers)"
        }
        Objective::LogSpeed => {
            "real-time iteration: one SQP step per replan (clarabel QP, log speed/steering/obstacle barriers, predicted horizon end)"
        }
    };
    let solver = json!({
        "method": method,
        "speed_barrier": match c.objective { Objective::Intercept => "box", Objective::LogSpeed => "log" },
        "horizon_steps": c.horizon_steps,
        "update_period": c.update_period,
        "influence_distance": c.influence_distance,
        "terminal_weight": c.terminal_weight,
        "sqp_iterations_per_step": c.sqp_iterations,
        "weights": {"wt": scene.weights.wt, "wd": scene.weights.wd, "wb": scene.weights.wb, "wv": scene.weights.wv},
        "steps": steps.len(),
        "sqp_iterations": iterations,
        "qp_iterations": qp_iterations,
        "relaxed_steps": relaxed,
        "braking_steps": braking,
        "qp_status_counts": status_counts,
        "seed_counts": seed_counts,
        "workspace_builds": replanner.workspace_builds(),
        "initial_intercept_prediction": replanner.initial_prediction().map(|(t, src)| json!({"t": t, "source": src})),
        "solve_ms_p50": p50,
        "solve_ms_max": max,
        "per_step": per_step,
    });
    let mut extra = Map::new();
    extra.insert("solve_ms_p50".into(), json!(p50));
    extra.insert("solve_ms_max".into(), json!(max));
    extra.insert("mpc_steps".into(), json!(steps.len()));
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
