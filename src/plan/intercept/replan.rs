//! [`InterceptReplanner`]: the intercept planner in a receding-horizon loop.
//!
//! Keeps the previous solution (terminal time, trajectory) between replans. The
//! current implementation re-solves each replan from the problem's own cold start and
//! only carries the predicted terminal time for the shrinking horizon; the warm start
//! of the solver itself (shifted controls, costates, workspace) belongs here.

use super::{InterceptProblem, InterceptSettings, InterceptSolution, InterceptStatus};
use crate::error::ValidationError;
use crate::evaluate::{truncate_at_capture, Aim};
use crate::model::Limits;
use crate::plan::replan::{Replan, ReplanInput, Replanner};
use crate::plan::{PlannerKind, Scene, Weights};
use serde_json::json;

/// Warm state carried from one replan to the next.
#[derive(Debug, Clone, PartialEq)]
struct Previous {
    /// `t0` of the previous replan (caller's clock, s).
    t0: f64,
    /// Its solution.
    solution: InterceptSolution,
}

/// The intercept planner's replanner (see the module doc).
#[derive(Debug, Clone)]
pub struct InterceptReplanner {
    limits: Limits,
    weights: Weights,
    settings: InterceptSettings,
    /// `options.horizon` of the scene: a fixed terminal time on the caller's clock,
    /// counted from the first replan.
    horizon: Option<f64>,
    capture_radius: f64,
    previous: Option<Previous>,
}

impl InterceptReplanner {
    /// A replanner over the problem class of `scene` (limits, weights, solver options,
    /// `options.horizon`, capture radius).
    ///
    /// # Errors
    /// [`ValidationError`] for solver options out of range (`options.<name>`).
    pub fn new(scene: &Scene) -> Result<Self, ValidationError> {
        let mut settings = InterceptSettings::from_options(&scene.options)?;
        settings.capture_radius = scene.capture_radius;
        let horizon = scene.options.opt_f64_in("horizon", 1e-6, 1e5)?;
        Ok(Self {
            limits: scene.limits,
            weights: scene.weights,
            settings,
            horizon,
            capture_radius: scene.capture_radius,
            previous: None,
        })
    }

    /// The previous solution, if any (for callers that build on it, e.g. the
    /// decoupled planner's tracking mode).
    pub fn previous(&self) -> Option<&InterceptSolution> {
        self.previous.as_ref().map(|p| &p.solution)
    }

    /// Solves the intercept problem from `input` (the scene's target; a goal is a
    /// stationary target) and keeps the solution as warm state.
    ///
    /// # Errors
    /// [`ValidationError`] when `input` has no aim or is out of range.
    pub fn solve(&mut self, input: &ReplanInput) -> Result<InterceptSolution, ValidationError> {
        let target = match input.aim {
            Aim::Target(t) => t,
            Aim::Goal(g) => crate::model::TargetMotion::stationary(g.x, g.y),
            Aim::None => {
                return Err(ValidationError::new(
                    "target",
                    "the intercept planner needs a `target` (or a `goal`)",
                ))
            }
        };
        let problem = InterceptProblem {
            pursuer: input.state,
            limits: self.limits,
            target,
            weights: self.weights,
            horizon: None,
            settings: self.settings,
        };
        let sol = super::solve(&problem)?;
        self.previous = Some(Previous {
            t0: input.t0,
            solution: sol.clone(),
        });
        Ok(sol)
    }
}

impl Replanner for InterceptReplanner {
    fn kind(&self) -> PlannerKind {
        PlannerKind::Intercept
    }

    fn replan(&mut self, input: &ReplanInput) -> Result<Replan, ValidationError> {
        let _ = self.horizon; // fixed horizons: see the module doc (to do)
        let warm = self.previous.as_ref().is_some_and(|p| input.t0 >= p.t0);
        let sol = self.solve(input)?;
        let mut trajectory = sol.trajectory.clone();
        let captured = truncate_at_capture(&mut trajectory, &input.aim, self.capture_radius);
        let status = match sol.status {
            InterceptStatus::Solved | InterceptStatus::MaxIterations if sol.feasible => {
                if captured.is_some() {
                    "intercepted"
                } else {
                    "not_intercepted"
                }
            }
            other => other.as_str(),
        };
        let iterations = sol.solver["direct"]["iterations"].as_u64().unwrap_or(0) as usize;
        Ok(Replan {
            status: status.to_string(),
            trajectory,
            t_intercept: captured,
            iterations,
            warm,
            solver: json!({ "t_optimal": sol.t_intercept, "status": sol.status.as_str() }),
        })
    }

    fn reset(&mut self) {
        self.previous = None;
    }
}
