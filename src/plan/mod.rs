//! Planners (chapters 2–5) behind one entry point, [`plan`].
//!
//! A request is validated into a [`Scene`] (pursuer, limits, aim, obstacles, weights,
//! options); the chosen planner returns a [`PlanOutcome`] (status, trajectory, solver
//! figures); [`plan`] then computes the contract's metrics from the returned trajectory
//! with [`crate::evaluate`], independently of the planner's own model.
//!
//! - [`potential`]: potential-field path search (GD, Newton, Levenberg, LM).
//! - [`intercept`]: optimal intercept by Pontryagin, free or fixed terminal time.
//! - [`guidance`]: pure pursuit, PPN and TPN baselines.
//! - [`decoupled`]: tracking / anti-collision mode switching with a smoothing filter.
//! - [`barrier`]: integrated log-barrier shrinking-horizon MPC.
//! - [`replan`]: every planner as a warm-started [`replan::Replanner`], and the one
//!   closed loop ([`replan::closed_loop`]) that drives them.

pub mod barrier;
pub mod budget;
pub mod decoupled;
pub mod guidance;
pub mod intercept;
pub mod options;
pub mod potential;
pub mod replan;

pub use budget::{Budget, Cancel};
pub use options::Options;

use crate::error::{non_negative, ValidationError};
use crate::evaluate::{evaluate, Aim};
use crate::model::{Limits, Obstacle, State, TargetMotion, TrajectoryPoint, Vec2};
use crate::wire::{PlanRequest, PlanResponse, WeightsMsg};
use serde_json::{Map, Value};
use std::str::FromStr;

/// Most obstacles accepted in one request.
pub const MAX_OBSTACLES: usize = 256;
/// Default capture radius (m).
pub const DEFAULT_CAPTURE_RADIUS: f64 = 0.05;

/// Cost weights with their defaults: `wt = 1` (time), `wd = 1` (tracking),
/// `wv = 1` (control effort / speed barrier), `wb = 0.3` (obstacle / steering barrier).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Weights {
    pub wt: f64,
    pub wd: f64,
    pub wv: f64,
    pub wb: f64,
}

impl Default for Weights {
    fn default() -> Self {
        Self {
            wt: 1.0,
            wd: 1.0,
            wv: 1.0,
            wb: 0.3,
        }
    }
}

impl Weights {
    /// Resolves optional wire weights against the defaults.
    ///
    /// # Errors
    /// [`ValidationError`] (`weights.wd`, …) for a negative or non-finite weight.
    pub fn from_msg(m: Option<&WeightsMsg>) -> Result<Self, ValidationError> {
        let d = Self::default();
        let Some(m) = m else { return Ok(d) };
        let get = |name: &str, v: Option<f64>, dflt: f64| -> Result<f64, ValidationError> {
            match v {
                Some(v) => non_negative(&format!("weights.{name}"), v),
                None => Ok(dflt),
            }
        };
        Ok(Self {
            wt: get("wt", m.wt, d.wt)?,
            wd: get("wd", m.wd, d.wd)?,
            wv: get("wv", m.wv, d.wv)?,
            wb: get("wb", m.wb, d.wb)?,
        })
    }
}

/// The planners of the contract.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlannerKind {
    Potential,
    Intercept,
    Decoupled,
    Barrier,
    PurePursuit,
    Ppn,
    Tpn,
}

impl PlannerKind {
    /// Every planner, in contract order.
    pub const ALL: [PlannerKind; 7] = [
        Self::Potential,
        Self::Intercept,
        Self::Decoupled,
        Self::Barrier,
        Self::PurePursuit,
        Self::Ppn,
        Self::Tpn,
    ];

    /// The wire name.
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::Potential => "potential",
            Self::Intercept => "intercept",
            Self::Decoupled => "decoupled",
            Self::Barrier => "barrier",
            Self::PurePursuit => "pure-pursuit",
            Self::Ppn => "ppn",
            Self::Tpn => "tpn",
        }
    }
}

impl FromStr for PlannerKind {
    type Err = ValidationError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| {
                ValidationError::new(
                    "planner",
                    format!(
                        "unknown planner `{s}`; one of {}",
                        Self::ALL.map(|k| k.as_str()).join(", ")
                    ),
                )
            })
    }
}

/// A validated planning problem. Times are seconds from the start of the plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    pub pursuer: State,
    pub limits: Limits,
    pub aim: Aim,
    pub obstacles: Vec<Obstacle>,
    pub weights: Weights,
    pub options: Options,
    /// Interception radius (m), `options.capture_radius`.
    pub capture_radius: f64,
    /// The work limits of the solve (most points, cancellation); the default from
    /// [`Scene::from_request`]: [`options::MAX_TRAJECTORY_POINTS`], never cancelled.
    pub budget: Budget,
}

impl Scene {
    /// Validates a plan request into a scene.
    ///
    /// # Errors
    /// [`ValidationError`] naming the field: non-finite or out-of-range numbers, bad
    /// obstacles (`obstacles[i].…`), more than [`MAX_OBSTACLES`] obstacles, both or
    /// neither of `target` / `goal` where the planner needs one.
    pub fn from_request(req: &PlanRequest) -> Result<Self, ValidationError> {
        req.pursuer.validate().map_err(|e| e.within("pursuer"))?;
        req.limits.validate().map_err(|e| e.within("limits"))?;
        let aim = match (&req.target, &req.goal) {
            (Some(_), Some(_)) => {
                return Err(ValidationError::new(
                    "goal",
                    "give either `target` or `goal`, not both",
                ))
            }
            (Some(t), None) => {
                t.validate().map_err(|e| e.within("target"))?;
                Aim::Target(*t)
            }
            (None, Some(g)) => {
                crate::error::bounded("goal.x", g.x, crate::error::MAX_COORDINATE)?;
                crate::error::bounded("goal.y", g.y, crate::error::MAX_COORDINATE)?;
                Aim::Goal(Vec2::new(g.x, g.y))
            }
            (None, None) => Aim::None,
        };
        if req.obstacles.len() > MAX_OBSTACLES {
            return Err(ValidationError::new(
                "obstacles",
                format!(
                    "at most {MAX_OBSTACLES} obstacles, got {}",
                    req.obstacles.len()
                ),
            ));
        }
        for (i, o) in req.obstacles.iter().enumerate() {
            o.validate()
                .map_err(|e| e.within(&format!("obstacles[{i}]")))?;
        }
        let weights = Weights::from_msg(req.weights.as_ref())?;
        let options = Options::new(req.options.clone().unwrap_or_default());
        let capture_radius =
            options.f64_in("capture_radius", DEFAULT_CAPTURE_RADIUS, 1e-6, 100.0)?;
        Ok(Self {
            pursuer: req.pursuer,
            limits: req.limits,
            aim,
            obstacles: req.obstacles.clone(),
            weights,
            options,
            capture_radius,
            budget: Budget::default(),
        })
    }

    /// The target, or a validation error naming `target` for planners that need one.
    ///
    /// # Errors
    /// When the scene has a goal or nothing instead.
    pub fn require_target(&self) -> Result<TargetMotion, ValidationError> {
        self.aim.motion().ok_or_else(|| {
            ValidationError::new("target", "this planner needs a `target` (or a `goal`)")
        })
    }
}

/// What a planner returns; metrics are added by [`plan`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PlanOutcome {
    /// Planner-specific status word (`converged`, `intercepted`, `infeasible`, …).
    pub status: String,
    /// The trajectory (zero-order-hold convention of [`crate::model::trajectory`]).
    pub trajectory: Vec<TrajectoryPoint>,
    /// Solver iterations, for `metrics.iterations`.
    pub iterations: usize,
    /// Solver figures for `solver`.
    pub solver: Value,
    /// Extra planner metrics merged into `metrics`.
    pub extra_metrics: Map<String, Value>,
}

/// Status of an answer whose solver produced non-finite numbers.
pub const NUMERICAL_FAILURE: &str = "numerical-failure";

/// Plans a request with the planner it names.
///
/// # Errors
/// [`ValidationError`] for input that cannot be planned on; solver failures are
/// reported in the answer's `status`, never as errors.
pub fn plan(req: &PlanRequest) -> Result<PlanResponse, ValidationError> {
    let kind: PlannerKind = req.planner.parse()?;
    let scene = Scene::from_request(req)?;
    plan_scene(kind, &scene)
}

/// Plans a validated scene with `kind`.
///
/// # Errors
/// As [`plan`].
pub fn plan_scene(kind: PlannerKind, scene: &Scene) -> Result<PlanResponse, ValidationError> {
    let outcome = match kind {
        PlannerKind::Potential => potential::plan(scene)?,
        PlannerKind::Intercept => intercept::plan(scene)?,
        PlannerKind::Decoupled => decoupled::plan(scene)?,
        PlannerKind::Barrier => barrier::plan(scene)?,
        PlannerKind::PurePursuit => guidance::plan(scene, guidance::Law::PurePursuit)?,
        PlannerKind::Ppn => guidance::plan(scene, guidance::Law::Ppn)?,
        PlannerKind::Tpn => guidance::plan(scene, guidance::Law::Tpn)?,
    };
    Ok(respond(kind, scene, outcome))
}

/// Assembles the answer: metrics from the trajectory against the true obstacles.
/// A trajectory that contains a non-finite number (a solver's numerical failure on
/// extreme input) is cut before it, keeps at least the start state, and the status
/// becomes [`NUMERICAL_FAILURE`]: answers never carry NaN or infinities.
pub fn respond(kind: PlannerKind, scene: &Scene, mut outcome: PlanOutcome) -> PlanResponse {
    if let Some(k) = outcome.trajectory.iter().position(|p| !p.is_finite()) {
        outcome.trajectory.truncate(k);
        if outcome.trajectory.is_empty() {
            outcome
                .trajectory
                .push(TrajectoryPoint::from_state(0.0, &scene.pursuer));
        }
        outcome.status = NUMERICAL_FAILURE.to_string();
    }
    let mut metrics = evaluate(
        &outcome.trajectory,
        &scene.aim,
        &scene.obstacles,
        scene.capture_radius,
    );
    metrics.iterations = outcome.iterations;
    metrics.extra = outcome.extra_metrics;
    // No answer calls a colliding trajectory a success: whatever the planner reported
    // (the guidance baselines ignore obstacles), the recomputed collisions decide.
    let status = if metrics.collisions > 0 && !outcome.status.starts_with("colli") {
        "collided".to_string()
    } else {
        outcome.status
    };
    PlanResponse {
        planner: kind.as_str().to_string(),
        status,
        trajectory: outcome.trajectory,
        metrics,
        solver: outcome.solver,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_trajectories_are_cut_and_reported() {
        let req: PlanRequest = serde_json::from_str(
            r#"{"pursuer":{"x":0,"y":0,"theta":0},"limits":{"v_max":1,"omega_max":1},
                "goal":{"x":3,"y":0},"planner":"ppn"}"#,
        )
        .unwrap();
        let scene = Scene::from_request(&req).unwrap();
        let start = TrajectoryPoint::from_state(0.0, &scene.pursuer);
        let mut bad = start;
        bad.t = 0.1;
        bad.x = f64::NAN;
        let outcome = |trajectory| PlanOutcome {
            status: "converged".into(),
            trajectory,
            iterations: 1,
            solver: Value::Null,
            extra_metrics: Map::new(),
        };
        let r = respond(PlannerKind::Ppn, &scene, outcome(vec![start, bad]));
        assert_eq!(r.status, NUMERICAL_FAILURE);
        assert_eq!(r.trajectory, vec![start]);
        assert!(r.metrics.final_error.is_finite());
        let r = respond(PlannerKind::Ppn, &scene, outcome(vec![bad]));
        assert_eq!(
            (r.status.as_str(), r.trajectory.len()),
            (NUMERICAL_FAILURE, 1)
        );
        assert!(r.trajectory[0].is_finite());
        let r = respond(PlannerKind::Ppn, &scene, outcome(vec![start]));
        assert_eq!(r.status, "converged");
    }
}
