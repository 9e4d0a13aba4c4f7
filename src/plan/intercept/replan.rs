//! [`InterceptReplanner`]: the intercept planner in a receding-horizon loop.
//!
//! Keeps the previous solution and its continuous extremal (state and costates on the
//! integration grid, terminal time, shooting segments) between replans. A replan `Δt`
//! after the previous one shifts the extremal by `Δt` (nodes at the new segment
//! starts, `T − Δt`, the costates carried over) and goes straight to the indirect
//! shooting Newton from there (see [`super::solve_warm`]); when that does not
//! converge to an admissible extremal near the predicted `T` (or, farther from it, one
//! that passes a cold geometric seed's checks: no costlier than the cheapest
//! turn-then-run guess, not beaten by the other turning direction) — or there is no
//! previous extremal (first replan, `t0` going backwards, after [`Replanner::reset`],
//! a previous answer that was not polished), or nothing left of it (free time, a
//! replan at or past its end: `T − Δt ≤ 0`) — the replan is a cold solve.
//!
//! A pursuer already within the capture radius of its aim is answered `intercepted` at
//! once (the one point of the estimate, which is what a solve's plan cut at the capture
//! comes to), without a solve and keeping the warm state.
//!
//! **Horizon.** `options.horizon` is an absolute terminal time counted from the first
//! replan (after a reset): replanning at `t0` solves with the fixed, shrinking
//! `T = horizon − (t0 − t0_first)`; a horizon that has passed is answered infeasible.
//! Without it the terminal time is free.

use super::{
    Extremal, InterceptProblem, InterceptSettings, InterceptSolution, InterceptStatus, WarmStart,
};
use crate::error::ValidationError;
use crate::evaluate::truncate_at_capture;
use crate::model::Limits;
use crate::plan::replan::{Replan, ReplanInput, Replanner};
use crate::plan::{Budget, Cancel, PlannerKind, Scene, Weights};
use serde_json::json;

/// Warm state carried from one replan to the next.
#[derive(Debug, Clone, PartialEq)]
struct Previous {
    /// `t0` of the previous replan (caller's clock, s).
    t0: f64,
    /// Its solution.
    solution: InterceptSolution,
    /// Its extremal (when the answer was polished): the warm start of the next solve.
    extremal: Option<Extremal>,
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
    /// `t0` of the first replan since construction or the last reset (the origin of
    /// the fixed horizon).
    first_t0: Option<f64>,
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
            first_t0: None,
            previous: None,
        })
    }

    /// A replanner for the problem class of `problem` (its limits, weights, settings,
    /// capture radius; its horizon, if any, counted from the first replan).
    pub fn for_problem(problem: &InterceptProblem) -> Self {
        Self {
            limits: problem.limits,
            weights: problem.weights,
            settings: problem.settings,
            horizon: problem.horizon,
            capture_radius: problem.settings.capture_radius,
            first_t0: None,
            previous: None,
        }
    }

    /// The previous solution, if any (for callers that build on it, e.g. the
    /// decoupled planner's tracking mode).
    pub fn previous(&self) -> Option<&InterceptSolution> {
        self.previous.as_ref().map(|p| &p.solution)
    }

    /// Starts a new pursuit (cold) when time runs backwards, notes the first replan's
    /// `t0`, and returns the fixed horizon left at `t0` (s; ≤ 0 once it has passed),
    /// if the scene has one.
    fn remaining_horizon(&mut self, t0: f64) -> Option<f64> {
        if self.previous.as_ref().is_some_and(|p| t0 < p.t0)
            || self.first_t0.is_some_and(|t| t0 < t)
        {
            self.reset();
        }
        let first = *self.first_t0.get_or_insert(t0);
        self.horizon.map(|h| h - (t0 - first))
    }

    /// The answer when the pursuer is already within the capture radius of the aim at
    /// `t0` (and a fixed horizon has not passed): `intercepted` at once, the plan the
    /// one point of the estimate — which is what a solve's plan, cut at the capture,
    /// comes to. No solve is run and the warm state stays as it was (the service
    /// tracks the target after a capture; the next replan outside the radius starts
    /// from the last solved extremal).
    fn already_captured(&mut self, input: &ReplanInput) -> Option<Replan> {
        let aim = input.aim.position(0.0)?;
        let gap = (input.state.position() - aim).norm();
        let inside = gap <= self.capture_radius;
        if !inside || self.remaining_horizon(input.t0).is_some_and(|h| h <= 0.0) {
            return None;
        }
        Some(Replan {
            status: "intercepted".to_string(),
            trajectory: vec![crate::model::TrajectoryPoint::from_state(0.0, &input.state)],
            t_intercept: Some(0.0),
            iterations: 0,
            warm: self.previous.is_some(),
            solver: json!({ "skipped": "within the capture radius", "gap": gap }),
        })
    }

    /// Solves the intercept problem from `input` (the scene's target; a goal is a
    /// stationary target) and keeps the solution as warm state.
    ///
    /// # Errors
    /// [`ValidationError`] when `input` has no aim or is out of range.
    pub fn solve(&mut self, input: &ReplanInput) -> Result<InterceptSolution, ValidationError> {
        self.solve_cancellable(input, &Cancel::default())
    }

    /// [`Self::solve`], stopping early (answering what it has) once `cancel` is raised.
    ///
    /// # Errors
    /// As [`Self::solve`].
    pub fn solve_cancellable(
        &mut self,
        input: &ReplanInput,
        cancel: &Cancel,
    ) -> Result<InterceptSolution, ValidationError> {
        let target = input.aim.motion().ok_or_else(|| {
            ValidationError::new(
                "target",
                "the intercept planner needs a `target` (or a `goal`)",
            )
        })?;
        // A passed horizon: the smallest admissible one, answered infeasible.
        let horizon = self.remaining_horizon(input.t0).map(|h| h.max(1e-6));
        let problem = InterceptProblem {
            pursuer: input.state,
            limits: self.limits,
            target,
            weights: self.weights,
            horizon,
            settings: self.settings,
        };
        let warm = self.previous.as_ref().and_then(|p| {
            p.extremal.as_ref().map(|e| WarmStart {
                extremal: e,
                shift: input.t0 - p.t0,
            })
        });
        let budget = Budget {
            cancel: cancel.clone(),
            ..Budget::default()
        };
        let (sol, extremal) = super::solve_warm(&problem, warm, &budget)?;
        // A cancelled solve's answer is discarded by its caller (past its deadline):
        // it must not replace the warm state either. Its partial answer is seldom
        // polished, so keeping it would make every later replan cold — and a cold
        // solve on a warm replan's budget is cancelled again, for good.
        if cancel.is_cancelled() && self.previous.is_some() {
            return Ok(sol);
        }
        self.previous = Some(Previous {
            t0: input.t0,
            solution: sol.clone(),
            extremal,
        });
        Ok(sol)
    }
}

impl Replanner for InterceptReplanner {
    fn kind(&self) -> PlannerKind {
        PlannerKind::Intercept
    }

    fn replan(&mut self, input: &ReplanInput) -> Result<Replan, ValidationError> {
        self.replan_cancellable(input, &Cancel::default())
    }

    fn replan_cancellable(
        &mut self,
        input: &ReplanInput,
        cancel: &Cancel,
    ) -> Result<Replan, ValidationError> {
        if let Some(replan) = self.already_captured(input) {
            return Ok(replan);
        }
        let sol = self.solve_cancellable(input, cancel)?;
        let warm = sol.solver["warm"]["accepted"] == true;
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
        let iterations = if warm {
            sol.solver["polish"]["iterations"].as_u64().unwrap_or(0) as usize
        } else {
            sol.solver["direct"]["iterations"].as_u64().unwrap_or(0) as usize
        };
        Ok(Replan {
            status: status.to_string(),
            trajectory,
            t_intercept: captured,
            iterations,
            warm,
            solver: json!({
                "t_optimal": sol.t_intercept, "status": sol.status.as_str(),
                "warm": sol.solver["warm"], "polished": sol.solver["polished"],
            }),
        })
    }

    fn reset(&mut self) {
        self.previous = None;
        self.first_t0 = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::evaluate::Aim;
    use crate::plan::intercept::cases::{named, warm_case};

    /// A replan stopped by its deadline leaves the warm state as it was: the next
    /// replan still warm-starts (`solver.warm.accepted`) from the last finished one.
    #[test]
    fn a_cancelled_replan_keeps_the_warm_state() {
        let (name, problem) = named().into_iter().next().expect("named cases");
        let case = warm_case(&problem, 0.1, 0.01, 7)
            .expect("first replan")
            .expect("a plan to follow");
        let mut replanner = case.replanner.clone();
        let before = replanner.previous.clone();
        assert!(
            before.as_ref().is_some_and(|p| p.extremal.is_some()),
            "{name}: the first replan is polished"
        );
        let cancel = Cancel::new();
        cancel.cancel();
        replanner
            .solve_cancellable(&case.input(), &cancel)
            .expect("a cancelled solve still answers");
        assert_eq!(replanner.previous, before, "{name}: warm state replaced");
        // Uncancelled, the same replan is warm and replaces it.
        let sol = replanner.solve(&case.input()).expect("warm replan");
        assert_eq!(
            sol.solver["warm"]["accepted"],
            json!(true),
            "{name}: {}",
            sol.solver["warm"]
        );
        assert!(replanner.previous.as_ref().is_some_and(|p| p.t0 == case.t0));
    }

    /// A pursuer already within the capture radius is answered `intercepted` at once —
    /// as a solve's plan cut at the capture would be — and the warm state stays; just
    /// outside the radius the replan is solved.
    #[test]
    fn a_pursuer_within_the_capture_radius_is_intercepted_without_a_solve() {
        let mut checked = 0;
        for (name, problem) in named() {
            if problem.horizon.is_some() || problem.settings.capture_radius <= 0.0 {
                continue;
            }
            let mut rp = InterceptReplanner::for_problem(&problem);
            let radius = rp.capture_radius;
            let first = rp
                .replan(&ReplanInput {
                    t0: 0.0,
                    state: problem.pursuer,
                    aim: Aim::Target(problem.target),
                    obstacles: &[],
                })
                .expect("first replan");
            assert!(
                first.solver.get("skipped").is_none(),
                "{name}: first replan"
            );
            let before = rp.previous.clone();
            // 0.5 s on, the pursuer `offset` capture radii behind the target.
            let target = problem.target.shifted(0.5);
            let at = |offset: f64| {
                let p = target.position(0.0);
                let mut state = problem.pursuer;
                state.x = p.x - offset * radius;
                state.y = p.y;
                state
            };
            let inside = ReplanInput {
                t0: 0.5,
                state: at(0.5),
                aim: Aim::Target(target),
                obstacles: &[],
            };
            let answer = rp.replan(&inside).expect("inside");
            assert_eq!(answer.status, "intercepted", "{name}");
            assert_eq!(answer.t_intercept, Some(0.0), "{name}");
            assert_eq!(answer.trajectory.len(), 1, "{name}");
            assert_eq!(answer.trajectory[0].position(), inside.state.position());
            assert_eq!(rp.previous, before, "{name}: warm state replaced");
            // A solve from there, cut at the capture, comes to the same plan.
            let solved = InterceptReplanner::for_problem(&problem)
                .solve(&inside)
                .expect("solve inside");
            let mut cut = solved.trajectory.clone();
            let tc = truncate_at_capture(&mut cut, &inside.aim, radius);
            assert_eq!(tc, Some(0.0), "{name}");
            assert_eq!(cut.len(), 1, "{name}");
            assert!((cut[0].position() - inside.state.position()).norm() < 1e-9);
            // Outside the radius the replan is solved.
            let outside = ReplanInput {
                state: at(3.0),
                ..inside
            };
            let answer = rp.replan(&outside).expect("outside");
            assert!(answer.solver.get("skipped").is_none(), "{name}: outside");
            checked += 1;
        }
        assert!(checked >= 3, "only {checked} named cases checked");
    }

    /// The replan input of a vehicle still at `problem`'s start at `t0`.
    fn held_at_start(
        problem: &InterceptProblem,
        t0: f64,
        target: crate::model::TargetMotion,
    ) -> ReplanInput<'static> {
        ReplanInput {
            t0,
            state: problem.pursuer,
            aim: Aim::Target(target),
            obstacles: &[],
        }
    }

    #[test]
    fn a_replan_past_the_previous_extremal_skips_the_warm_start() {
        // The vehicle held at its start past the whole previous plan: nothing of the
        // extremal is left, the replan is the cold solve (the same answer, to the bit).
        let mut checked = 0;
        for (name, problem) in named() {
            if problem.horizon.is_some() {
                continue;
            }
            let mut rp = InterceptReplanner::for_problem(&problem);
            let input = |t0: f64, target| held_at_start(&problem, t0, target);
            let first = rp.solve(&input(0.0, problem.target)).expect("first");
            let Some(t1) = first.t_intercept else {
                continue;
            };
            let late = 1.1 * t1;
            let target = problem.target.shifted(late);
            let again = rp.solve(&input(late, target)).expect("late");
            let cold = InterceptReplanner::for_problem(&problem)
                .solve(&input(late, target))
                .expect("cold");
            if cold.status != InterceptStatus::Solved {
                // E.g. a fast target that has passed by: infeasible before any solve.
                continue;
            }
            checked += 1;
            assert_eq!(again.solver["warm"]["attempted"], json!(false), "{name}");
            assert_eq!(again.t_intercept, cold.t_intercept, "{name}");
            assert_eq!(again.cost.total, cold.cost.total, "{name}");
            // Just before the end the warm start is still tried.
            let mut rp = InterceptReplanner::for_problem(&problem);
            rp.solve(&input(0.0, problem.target)).expect("first");
            let soon = 0.9 * t1;
            let near_end = rp
                .solve(&input(soon, problem.target.shifted(soon)))
                .expect("near the end");
            assert_eq!(near_end.solver["warm"]["attempted"], json!(true), "{name}");
        }
        assert!(checked >= 5, "only {checked} named cases checked");
    }

    /// A vehicle held up at its start (no plan followed: it braked, or its plans were
    /// late) is replanned `hold` seconds later with the target moved on: its `T` lies
    /// far from the shifted prediction, yet the warm extremal is accepted when it
    /// meets a cold seed's standard — and then it is the cold solve's optimum (or
    /// cheaper).
    #[test]
    fn a_held_up_vehicle_replans_warm_to_the_cold_optimum() {
        use crate::plan::intercept::cases::random;
        let mut cases = named();
        cases.extend(random(12, 5));
        let (mut far, mut accepted, mut by_rule) = (0, 0, 0);
        for (name, problem) in cases {
            if problem.horizon.is_some() {
                continue;
            }
            let mut rp = InterceptReplanner::for_problem(&problem);
            let input = |t0: f64, target| held_at_start(&problem, t0, target);
            let first = rp.solve(&input(0.0, problem.target)).expect("first");
            let (Some(t1), true) = (
                first.t_intercept,
                rp.previous.as_ref().is_some_and(|p| p.extremal.is_some()),
            ) else {
                continue;
            };
            let hold = 0.3 * t1;
            let target = problem.target.shifted(hold);
            let warm = rp.solve(&input(hold, target)).expect("warm");
            let mut cold_rp = InterceptReplanner::for_problem(&problem);
            let cold = cold_rp.solve(&input(hold, target)).expect("cold");
            let (Some(tw), Some(tc)) = (warm.t_intercept, cold.t_intercept) else {
                continue;
            };
            let predicted = t1 - hold;
            if (tc - predicted).abs() <= 0.05 * predicted {
                continue;
            }
            far += 1;
            if warm.solver["warm"]["accepted"] == json!(true) {
                accepted += 1;
                by_rule += usize::from(
                    warm.solver["warm"]["far_from_prediction"]["accepted"] == json!(true),
                );
                assert!(
                    warm.cost.total <= cold.cost.total * (1.0 + 1e-3),
                    "{name}: warm J {} vs cold {}",
                    warm.cost.total,
                    cold.cost.total
                );
                if warm.cost.total >= cold.cost.total * (1.0 - 1e-3) {
                    assert!(
                        (tw - tc).abs() <= 1e-3 * tc,
                        "{name}: warm T {tw} vs cold {tc}"
                    );
                }
            }
        }
        assert!(far >= 10, "only {far} cases far from the prediction");
        assert!(
            2 * accepted >= far && 3 * by_rule >= far,
            "{accepted} of {far} far warm replans accepted, {by_rule} by the seed standard"
        );
    }
}
