//! Planner `potential` (chapter 2): potential-field path search with first- and
//! second-order steps, turned into a unicycle trajectory; and the same field as a
//! reactive controller for moving targets.
//!
//! - [`field`]: [`PotentialField`] — quadratic attractive well + Khatib repulsion round
//!   representative circles; analytic value, gradient, Hessian.
//! - [`search`]: [`search()`](search::search) with [`Method`] `gd` | `newton` |
//!   `levenberg` | `lm`, outcomes [`Outcome`] (converged, local minimum, indefinite
//!   Hessian, max iterations, stalled), path figures.
//! - [`follow`]: [`follow_path`] — pure pursuit along the search path, rolled out with
//!   the zero-order-hold convention within the limits.
//! - [`controller`]: [`PotentialController`] (`command(t, state, target_pos,
//!   obstacles) -> (v, ω)`) and [`simulate`] — the reactive "integrated potential-field
//!   controller" used as a baseline by the obstacle-methods study.
//!
//! ## How a request is planned ([`solve`], [`plan`])
//! - **goal** (default `mode` `search`): the field is built round the obstacles'
//!   representative circles at `t = 0` (moving obstacles are frozen there; ask for
//!   `"mode":"reactive"` to react to their motion), searched from the pursuer's
//!   position, the goal appended when the search converged, and the path followed.
//!   A failed search still returns the trajectory along the path found so far, with the
//!   failure as `status`.
//! - **target** (always `mode` `reactive`): [`simulate`] until capture or `time_limit`.
//!
//! `status`: the search outcome (`converged`, `local-minimum`, `indefinite-hessian`,
//! `max-iterations`, `stalled`), or `time-limit` when the follower ran out of time;
//! reactive: `intercepted` (target), `converged` (goal) or `time-limit`.
//!
//! ## Options (`options.*`, all optional)
//! | name | default | range | meaning |
//! |---|---|---|---|
//! | `method` | `lm` | `gd`, `newton`, `levenberg`, `lm` | descent method |
//! | `mode` | `search` (goal) / `reactive` (target) | `search`, `reactive` | planning mode |
//! | `attractive_gain` | 1 | (0, 10⁶] | `k_a` of `½k_a‖p − g‖²` |
//! | `repulsive_gain` | 0.1 | [0, 10⁶] | `η` of `½η(1/ρ − 1/ρ₀)²` |
//! | `influence_distance` | 1 m | [10⁻³, 100] | `ρ₀` |
//! | `max_step` | 0.1 m | [10⁻⁴, 100] | longest search step |
//! | `max_iterations` | 2000 | [1, 20000] | search iteration limit |
//! | `grad_tol` | 10⁻³ | [10⁻¹², 1] | critical point: `‖∇U‖ ≤ grad_tol·k_a·‖x − g‖` |
//! | `mu0` | 10⁻³ | [10⁻¹², 10⁶] | τ, initial damping scale |
//! | `stall_window` | 50 | [2, 10000] | iterations without decrease ⇒ stalled |
//! | `dt` | 0.05 s | [10⁻³, 1] | control period (follower, reactive) |
//! | `lookahead` | 0.3 m | [10⁻³, 100] | pure-pursuit look-ahead |
//! | `brake_decel` | `a_max` or 1 m/s² | (0, 10³] | braking towards the goal |
//! | `time_limit` | reactive 30 s; follower from the path length | [0.1, 3600] s | run limit |
//! | `speed_gain` | 1 | [0, 10³] | reactive `k_v` |
//! | `heading_gain` | 2 1/s | (0, 10³] | reactive `k_θ` |
//!
//! ## Figures
//! `solver`: method, mode, outcome, iterations, final gradient norm and value, path
//! vertex count, rejected steps, backtracks, indefinite Newton steps, μ summary
//! (initial / last / min / max / pd_shifts), critical point, detail, the search `path`
//! (`[[x, y], …]`), follower figures and the parameters. `metrics` (extra):
//! `converged`, `outcome`, `search_path_length`, `search_turning`,
//! `search_min_clearance` (search path vs the true boundaries).

pub mod controller;
pub mod field;
pub mod follow;
pub mod search;

pub use controller::{simulate, ControllerGains, PotentialController, ReactiveResult};
pub use field::{FieldEval, FieldParams, Mat2, PotentialField, Repeller};
pub use follow::{follow_path, FollowParams, FollowResult};
pub use search::{
    polyline_clearance, polyline_length, polyline_turning, search, CriticalPoint, Method, Outcome,
    SearchParams, SearchResult,
};

use super::{PlanOutcome, Scene};
use crate::error::ValidationError;
use crate::evaluate::Aim;
use crate::model::Vec2;
use serde_json::{json, Map, Value};

/// Planning mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Offline path search to a goal, then path following.
    Search,
    /// Closed-loop reactive control on the moving field.
    Reactive,
}

/// Every setting of the planner, resolved from `options`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Params {
    pub mode: Mode,
    pub field: FieldParams,
    pub search: SearchParams,
    pub follow: FollowParams,
    pub gains: ControllerGains,
    /// `options.time_limit` as given (s).
    pub time_limit: Option<f64>,
}

impl Params {
    /// Reads and validates the options of `scene` (table in the module doc).
    ///
    /// # Errors
    /// [`ValidationError`] naming `options.<name>` for a value of the wrong type or out
    /// of range, an unknown method or mode, or `mode` `search` with a moving target.
    pub fn from_scene(scene: &Scene) -> Result<Self, ValidationError> {
        let o = &scene.options;
        let method = o.choice("method", "lm", &Method::NAMES)?;
        let method = Method::from_name(method).unwrap_or(Method::LevenbergMarquardt);
        let default_mode = match scene.aim {
            Aim::Target(_) => "reactive",
            _ => "search",
        };
        let mode = match o.choice("mode", default_mode, &["search", "reactive"])? {
            "reactive" => Mode::Reactive,
            _ => Mode::Search,
        };
        if mode == Mode::Search && matches!(scene.aim, Aim::Target(_)) {
            return Err(ValidationError::new(
                "options.mode",
                "`search` needs a fixed `goal`; a moving `target` is planned `reactive`",
            ));
        }
        let field = FieldParams {
            attractive_gain: o.f64_in(
                "attractive_gain",
                field::DEFAULT_ATTRACTIVE_GAIN,
                1e-9,
                1e6,
            )?,
            repulsive_gain: o.f64_in("repulsive_gain", field::DEFAULT_REPULSIVE_GAIN, 0.0, 1e6)?,
            influence_distance: o.f64_in(
                "influence_distance",
                field::DEFAULT_INFLUENCE_DISTANCE,
                1e-3,
                100.0,
            )?,
        };
        let search = SearchParams {
            method,
            max_step: o.f64_in("max_step", search::DEFAULT_MAX_STEP, 1e-4, 100.0)?,
            max_iterations: o.usize_in(
                "max_iterations",
                search::DEFAULT_MAX_ITERATIONS,
                1,
                20_000,
            )?,
            grad_tol: o.f64_in("grad_tol", search::DEFAULT_GRAD_TOL, 1e-12, 1.0)?,
            mu0: o.f64_in("mu0", search::DEFAULT_MU0, 1e-12, 1e6)?,
            stall_window: o.usize_in("stall_window", search::DEFAULT_STALL_WINDOW, 2, 10_000)?,
            ..SearchParams::default()
        };
        let dt = o.f64_in("dt", follow::DEFAULT_DT, 1e-3, 1.0)?;
        let time_limit = o.opt_f64_in("time_limit", 0.1, 3600.0)?;
        if let Some(t) = time_limit {
            o.steps_within("dt", dt, "time_limit", t, scene.budget.max_points)?;
        }
        let brake_default = scene.limits.a_max.unwrap_or(follow::DEFAULT_BRAKE_DECEL);
        let follow = FollowParams {
            dt,
            lookahead: o.f64_in("lookahead", follow::DEFAULT_LOOKAHEAD, 1e-3, 100.0)?,
            time_limit,
            brake_decel: o.f64_in("brake_decel", brake_default, 1e-9, 1e3)?,
        };
        let gains = ControllerGains {
            speed_gain: o.f64_in("speed_gain", controller::DEFAULT_SPEED_GAIN, 0.0, 1e3)?,
            heading_gain: o.f64_in("heading_gain", controller::DEFAULT_HEADING_GAIN, 1e-9, 1e3)?,
            dt,
        };
        Ok(Self {
            mode,
            field,
            search,
            follow,
            gains,
            time_limit,
        })
    }
}

/// An offline search and the trajectory that follows its path.
#[derive(Debug, Clone, PartialEq)]
pub struct SearchRun {
    pub field: PotentialField,
    pub search: SearchResult,
    /// The followed polyline: the search path, plus the goal when converged.
    pub path: Vec<Vec2>,
    pub follow: FollowResult,
}

/// What the planner ran.
#[derive(Debug, Clone, PartialEq)]
pub enum Run {
    Search(Box<SearchRun>),
    Reactive(ReactiveResult),
}

/// The planner's full result: the settings, the run, and the dispatcher's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    pub params: Params,
    pub run: Run,
    pub outcome: PlanOutcome,
}

/// The search field of a goal scene: the well at the goal, the obstacles'
/// representative circles at `t = 0`.
///
/// # Errors
/// [`ValidationError`] naming `goal` when the scene has no fixed goal.
pub fn goal_field(scene: &Scene, params: &FieldParams) -> Result<PotentialField, ValidationError> {
    match scene.aim {
        Aim::Goal(g) => Ok(PotentialField::from_obstacles(
            g,
            &scene.obstacles,
            0.0,
            *params,
        )),
        _ => Err(ValidationError::new(
            "goal",
            "the path search needs a fixed `goal`",
        )),
    }
}

/// Plans `scene` and keeps every intermediate result (field, search, follower).
///
/// # Errors
/// [`ValidationError`] for bad options (`options.<name>`) or a scene with neither
/// `goal` nor `target` (field `goal`). Search failures are outcomes, not errors.
pub fn solve(scene: &Scene) -> Result<Solution, ValidationError> {
    if matches!(scene.aim, Aim::None) {
        return Err(ValidationError::new(
            "goal",
            "planner `potential` needs a `goal` or a `target`",
        ));
    }
    let params = Params::from_scene(scene)?;
    match params.mode {
        Mode::Search => solve_search(scene, params),
        Mode::Reactive => solve_reactive(scene, params),
    }
}

/// Plans `scene` (the dispatcher's entry point).
///
/// # Errors
/// As [`solve`].
pub fn plan(scene: &Scene) -> Result<PlanOutcome, ValidationError> {
    solve(scene).map(|s| s.outcome)
}

fn params_json(p: &Params) -> Value {
    json!({
        "attractive_gain": p.field.attractive_gain,
        "repulsive_gain": p.field.repulsive_gain,
        "influence_distance": p.field.influence_distance,
        "max_step": p.search.max_step,
        "max_iterations": p.search.max_iterations,
        "grad_tol": p.search.grad_tol,
        "mu0": p.search.mu0,
        "stall_window": p.search.stall_window,
        "dt": p.follow.dt,
        "lookahead": p.follow.lookahead,
        "brake_decel": p.follow.brake_decel,
        "speed_gain": p.gains.speed_gain,
        "heading_gain": p.gains.heading_gain,
    })
}

fn finite_or_null(x: f64) -> Value {
    if x.is_finite() {
        json!(x)
    } else {
        Value::Null
    }
}

fn solve_search(scene: &Scene, params: Params) -> Result<Solution, ValidationError> {
    let field = goal_field(scene, &params.field)?;
    let start = scene.pursuer.position();
    let result = search(&field, start, scene.capture_radius, &params.search);
    let mut path = result.path.clone();
    let goal = field.goal();
    if result.converged() {
        if let Some(&last) = path.last() {
            if (last - goal).norm() > 1e-12 && field.segment_is_clear(last, goal) {
                path.push(goal);
            }
        }
    }
    let follow = follow_path(
        &path,
        &scene.pursuer,
        &scene.limits,
        scene.capture_radius,
        &params.follow,
    );
    let status = if result.converged() && !follow.reached {
        "time-limit"
    } else {
        result.outcome.as_str()
    };
    let search_clearance = polyline_clearance(&result.path, &scene.obstacles, 0.0);
    let mu = result.mu.map_or(Value::Null, |m| {
        json!({"initial": m.initial, "last": m.last, "min": m.min, "max": m.max,
               "pd_shifts": m.pd_shifts})
    });
    let solver = json!({
        "method": result.method.as_str(),
        "mode": "search",
        "outcome": result.outcome.as_str(),
        "iterations": result.iterations,
        "final_gradient_norm": finite_or_null(result.final_gradient_norm),
        "final_value": finite_or_null(result.final_value),
        "path_vertices": result.path.len(),
        "rejected_steps": result.rejected_steps,
        "backtracks": result.backtracks,
        "indefinite_steps": result.indefinite_steps,
        "mu": mu,
        "critical_point": result.critical_point.map(|c| c.as_str()),
        "detail": result.detail,
        "obstacles_frozen_at_t0": scene.obstacles.iter().any(|o| o.vx != 0.0 || o.vy != 0.0),
        "path": result.path.iter().map(|p| [p.x, p.y]).collect::<Vec<_>>(),
        "follow": {
            "reached": follow.reached,
            "t_end": follow.t_end,
            "time_limit": follow.time_limit,
        },
        "params": params_json(&params),
    });
    let mut extra = Map::new();
    extra.insert("converged".into(), json!(result.converged()));
    extra.insert("outcome".into(), json!(result.outcome.as_str()));
    extra.insert("search_path_length".into(), json!(result.path_length()));
    extra.insert("search_turning".into(), json!(result.turning()));
    extra.insert(
        "search_min_clearance".into(),
        search_clearance.map_or(Value::Null, finite_or_null),
    );
    let outcome = PlanOutcome {
        status: status.to_string(),
        trajectory: follow.trajectory.clone(),
        iterations: result.iterations,
        solver,
        extra_metrics: extra,
    };
    Ok(Solution {
        params,
        run: Run::Search(Box::new(SearchRun {
            field,
            search: result,
            path,
            follow,
        })),
        outcome,
    })
}

fn solve_reactive(scene: &Scene, params: Params) -> Result<Solution, ValidationError> {
    let time_limit = params.time_limit.unwrap_or(controller::DEFAULT_TIME_LIMIT);
    let r = simulate(scene, params.field, params.gains, time_limit)?;
    let captured = r.t_capture.is_some();
    let status = match (captured, scene.aim) {
        (true, Aim::Target(_)) => "intercepted",
        (true, _) => "converged",
        (false, _) => "time-limit",
    };
    let solver = json!({
        "method": params.search.method.as_str(),
        "mode": "reactive",
        "outcome": status,
        "steps": r.steps,
        "t_capture": r.t_capture,
        "time_limit": r.time_limit,
        "params": params_json(&params),
    });
    let mut extra = Map::new();
    extra.insert("converged".into(), json!(captured));
    extra.insert("outcome".into(), json!(status));
    let outcome = PlanOutcome {
        status: status.into(),
        trajectory: r.trajectory.clone(),
        iterations: r.steps,
        solver,
        extra_metrics: extra,
    };
    Ok(Solution {
        params,
        run: Run::Reactive(r),
        outcome,
    })
}
