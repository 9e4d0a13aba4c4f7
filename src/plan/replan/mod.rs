//! Replanners: one receding-horizon loop for every planner.
//!
//! A [`Replanner`] owns a planner's warm state (previous solution, costates, terminal
//! time, solver workspace, decoupled mode and avoidance plan, …) and answers "plan from
//! this estimate at `t0`" ([`Replanner::replan`]) with one warm-started solve. Whatever
//! closes a loop drives a replanner: the service's vehicle actors, `pursuit demo`, the
//! studies' simulated runs and the one-shot `/v1/plan` answers that return a whole
//! simulated pursuit ([`closed_loop`]). No planner simulates its own closed loop.
//!
//! **Time.** Each [`ReplanInput`] is re-based to its own `t0`: the aim and the obstacles
//! are given as they are at `t0` (time 0 of the input), and the returned trajectory's
//! `t` is seconds from `t0`. `t0` itself is on the caller's clock (vehicle time in the
//! service, simulated time in a closed loop); a replanner only uses differences of
//! successive `t0` to shift its warm state. A `t0` that goes backwards, or a call after
//! [`Replanner::reset`], is answered from a cold start.
//!
//! **Cost.** A warm replan is one solve: no closed-loop simulation, no multi-start.
//! Replanners never read a clock; [`closed_loop`] takes the caller's stopwatch.

pub mod bounded;
pub mod closed_loop;
pub mod track;

use super::{decoupled, intercept, plan_scene, Cancel, PlanOutcome, PlannerKind, Scene};
use crate::error::ValidationError;
use crate::evaluate::Aim;
use crate::model::{Obstacle, State, TrajectoryPoint};
use serde_json::{json, Value};

/// What a replan is asked: the estimate at `t0` and the world re-based to `t0`.
#[derive(Debug, Clone, Copy)]
pub struct ReplanInput<'a> {
    /// The estimate's time on the caller's clock (s).
    pub t0: f64,
    /// The estimated pursuer state at `t0`; `v`, `omega` are the control being applied.
    pub state: State,
    /// The aim, with its time 0 at `t0`.
    pub aim: Aim,
    /// The obstacles as they are at `t0` (moving ones move on from there).
    pub obstacles: &'a [Obstacle],
}

/// What a replan returns.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Replan {
    /// The planner's status word (`solved`, `intercepted`, `infeasible`, `timeout`, …),
    /// as in a `/v1/plan` answer.
    pub status: String,
    /// The plan, `t` in seconds from `t0` (zero-order-hold convention of
    /// [`crate::model::trajectory`]); the vehicle follows it until the next replan.
    pub trajectory: Vec<TrajectoryPoint>,
    /// Predicted intercept, seconds from `t0`, when the plan intercepts.
    pub t_intercept: Option<f64>,
    /// Solver iterations of this replan.
    pub iterations: usize,
    /// Whether this replan was warm-started from the previous one.
    pub warm: bool,
    /// Solver figures (planner-specific).
    pub solver: Value,
}

/// A planner with its warm state, driven in a receding-horizon loop.
pub trait Replanner: Send {
    /// The planner this replanner runs.
    fn kind(&self) -> PlannerKind;

    /// Plans from `input` with one (warm-started where possible) solve.
    ///
    /// # Errors
    /// [`ValidationError`] for input that cannot be planned on (the field named);
    /// solver outcomes (infeasible, iteration limits) are reported in
    /// [`Replan::status`], never as errors.
    fn replan(&mut self, input: &ReplanInput) -> Result<Replan, ValidationError>;

    /// [`Self::replan`] under a cooperative deadline: the solve stops early (at its
    /// next iteration or step) once `cancel` is raised, answering what it has, which
    /// the caller then discards. The default ignores the flag (planners whose replans
    /// are one short solve).
    ///
    /// # Errors
    /// As [`Self::replan`].
    fn replan_cancellable(
        &mut self,
        input: &ReplanInput,
        cancel: &Cancel,
    ) -> Result<Replan, ValidationError> {
        let _ = cancel;
        self.replan(input)
    }

    /// Drops the warm state: the next replan is a cold start (link loss, new mission).
    fn reset(&mut self);
}

/// The replanner of `kind` for the problem class of `scene` (limits, weights, options,
/// capture radius); `scene`'s pursuer, aim and obstacles are only defaults, each
/// [`ReplanInput`] brings its own. With `options.replan_budget` (s, range
/// [`bounded::BUDGET_RANGE`]) the replanner runs on a worker thread and answers within
/// that wall-clock budget, with the carried plan when a solve is late
/// ([`bounded::Bounded`]); without it, every replan is answered synchronously.
///
/// # Errors
/// [`ValidationError`] for options out of range (named `options.<name>`).
pub fn replanner(kind: PlannerKind, scene: &Scene) -> Result<Box<dyn Replanner>, ValidationError> {
    let budget = scene.options.opt_f64_in(
        "replan_budget",
        bounded::BUDGET_RANGE.0,
        bounded::BUDGET_RANGE.1,
    )?;
    let inner: Box<dyn Replanner> = match kind {
        PlannerKind::Intercept => Box::new(intercept::InterceptReplanner::new(scene)?),
        PlannerKind::Decoupled => Box::new(decoupled::DecoupledReplanner::new(scene)?),
        PlannerKind::Barrier => Box::new(super::barrier::BarrierReplanner::new(scene)?),
        _ => Box::new(OneShot::new(kind, scene)),
    };
    Ok(match budget {
        Some(b) => Box::new(bounded::Bounded::new(inner, b)?),
        None => inner,
    })
}

/// The replanner of a vehicle that intercepts its target and then tracks it:
/// [`replanner`] of `kind` wrapped in [`track::TrackAfterCapture`] (after a capture,
/// replans within `options.track_radius` fly the tracking law instead of solving a new
/// intercept). What the service's vehicles run; closed loops that end at the capture
/// use [`replanner`].
///
/// # Errors
/// As [`replanner`], and `options.track_radius` out of range.
pub fn tracking_replanner(
    kind: PlannerKind,
    scene: &Scene,
) -> Result<Box<dyn Replanner>, ValidationError> {
    Ok(Box::new(track::TrackAfterCapture::new(
        replanner(kind, scene)?,
        scene,
    )?))
}

/// `scene` with the pursuer, aim and obstacles of `input` (the problem "from `t0`").
pub fn rebased_scene(scene: &Scene, input: &ReplanInput) -> Scene {
    Scene {
        pursuer: input.state,
        aim: input.aim,
        obstacles: input.obstacles.to_vec(),
        ..scene.clone()
    }
}

impl Replan {
    /// A replan from a one-shot planner outcome.
    pub fn from_outcome(outcome: PlanOutcome, t_intercept: Option<f64>, warm: bool) -> Self {
        Self {
            status: outcome.status,
            trajectory: outcome.trajectory,
            t_intercept,
            iterations: outcome.iterations,
            warm,
            solver: outcome.solver,
        }
    }
}

/// A planner without warm state: every replan is a full cold plan of the re-based
/// scene. Right for planners that are cheap from scratch (potential field, guidance
/// laws); the others have replanners of their own.
#[derive(Debug, Clone)]
pub struct OneShot {
    kind: PlannerKind,
    scene: Scene,
}

impl OneShot {
    /// A one-shot replanner of `kind` over the problem class of `scene`.
    pub fn new(kind: PlannerKind, scene: &Scene) -> Self {
        Self {
            kind,
            scene: scene.clone(),
        }
    }
}

impl Replanner for OneShot {
    fn kind(&self) -> PlannerKind {
        self.kind
    }

    fn replan(&mut self, input: &ReplanInput) -> Result<Replan, ValidationError> {
        let scene = rebased_scene(&self.scene, input);
        let resp = plan_scene(self.kind, &scene)?;
        Ok(Replan {
            status: resp.status,
            trajectory: resp.trajectory,
            t_intercept: resp.metrics.t_intercept,
            iterations: resp.metrics.iterations,
            warm: false,
            solver: json!({ "one_shot": resp.solver }),
        })
    }

    fn reset(&mut self) {}
}
