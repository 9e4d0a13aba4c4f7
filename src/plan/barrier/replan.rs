//! [`BarrierReplanner`]: the barrier MPC as a [`Replanner`] — one real-time MPC step
//! per replan.
//!
//! The replanner owns the [`BarrierMpc`] (QP workspace, previous solution) and the
//! predicted horizon end on the caller's clock. Each replan sets the MPC's world to the
//! input's (target and obstacles re-based to `t0`, copied in place), runs one step from
//! the estimate and returns the step's predicted horizon trajectory: the ZOH controls of
//! every stage on exact arcs, `t` from `t0`. A step without a strictly feasible iterate
//! returns a braking plan (`status: "braking"`). A different obstacle count rebuilds the
//! MPC (a cold start); so does a `t0` that goes backwards or a [`Replanner::reset`].
//!
//! With the thesis objective (`options.speed_barrier: "log"`) a cold start solves the
//! obstacle-free intercept problem for the initial horizon end (inside that replan, so
//! its time is in the replan's `solve_ms`).

use super::mpc::{BarrierMpc, Objective, StepReport};
use super::predict::predict_intercept;
use super::BarrierSettings;
use crate::error::ValidationError;
use crate::model::unicycle::exact_step;
use crate::model::{Limits, State, TargetMotion, TrajectoryPoint};
use crate::plan::intercept::{self, InterceptProblem, InterceptSettings};
use crate::plan::replan::{Replan, ReplanInput, Replanner};
use crate::plan::{PlannerKind, Scene, Weights};
use serde_json::json;

/// Whether every knot of a plan (states at the stage ends) is outside the true
/// obstacle boundaries.
fn knots_clear(xs: &[State], h: &[f64], obstacles: &[crate::model::Obstacle]) -> bool {
    let mut t = 0.0;
    h.iter().zip(&xs[1..]).all(|(hk, s)| {
        t += hk;
        obstacles
            .iter()
            .all(|o| o.boundary_distance(s.position(), t) > 0.0)
    })
}

/// Whether the first `period` seconds of the plan (`u`, stages `h`, from `x0`) stay
/// outside every true obstacle boundary, on sub-samples at most 1 cm of relative motion
/// apart.
fn period_clear(
    x0: &State,
    u: &[(f64, f64)],
    h: &[f64],
    period: f64,
    obstacles: &[crate::model::Obstacle],
) -> bool {
    let speed = obstacles
        .iter()
        .map(|o| o.velocity().norm())
        .fold(0.0, f64::max);
    let (mut s, mut t) = (*x0, 0.0);
    for (&(v, w), &hk) in u.iter().zip(h) {
        if t >= period - 1e-12 {
            break;
        }
        let span = hk.min(period - t);
        let m = (((v.abs() + speed) * span / 0.01).ceil() as usize).clamp(1, 1000);
        for i in 1..=m {
            let dt = span * i as f64 / m as f64;
            let p = exact_step(&s, v, w, dt).position();
            if obstacles
                .iter()
                .any(|o| o.boundary_distance(p, t + dt) <= 0.0)
            {
                return false;
            }
        }
        s = exact_step(&s, v, w, hk);
        t += hk;
    }
    true
}

/// How long the control in force `shift` seconds into `plan` (a returned plan, `t`
/// from its start) has been held: since the start of its piece, or `shift` in the
/// first piece (the control may have changed at the plan's start), or since the
/// plan's end past it (the vehicle stops there). `None` for an empty plan.
fn held_in(plan: &[TrajectoryPoint], shift: f64) -> Option<f64> {
    // the piece flown just before `shift` (a piece starting at `shift` is not yet held)
    let i = plan.partition_point(|p| p.t < shift - 1e-9);
    match i {
        0 => None,
        1 => Some(shift),
        _ => Some((shift - plan[i - 1].t).max(1e-9)),
    }
}

/// The barrier planner's replanner (see the module doc).
pub struct BarrierReplanner {
    settings: BarrierSettings,
    limits: Limits,
    weights: Weights,
    capture_radius: f64,
    intercept_settings: Option<InterceptSettings>,
    mpc: Option<BarrierMpc>,
    prev_t0: Option<f64>,
    /// The last returned plan (`t` from `prev_t0`).
    last_plan: Vec<TrajectoryPoint>,
    /// Predicted horizon end on the caller's clock (s).
    t_end: f64,
    initial_prediction: Option<(f64, &'static str)>,
    record: bool,
    history: Vec<(f64, StepReport)>,
    builds: usize,
}

impl BarrierReplanner {
    /// A replanner over the problem class of `scene` (limits, weights, options, capture
    /// radius).
    ///
    /// # Errors
    /// [`ValidationError`] for options out of range (`options.<name>`).
    pub fn new(scene: &Scene) -> Result<Self, ValidationError> {
        let settings = BarrierSettings::from_scene(scene)?;
        let intercept_settings =
            InterceptSettings::from_options(&scene.options)
                .ok()
                .map(|mut s| {
                    s.capture_radius = scene.capture_radius;
                    s
                });
        Ok(Self {
            settings,
            limits: scene.limits,
            weights: scene.weights,
            capture_radius: scene.capture_radius,
            intercept_settings,
            mpc: None,
            prev_t0: None,
            last_plan: Vec::new(),
            t_end: 0.0,
            initial_prediction: None,
            record: false,
            history: Vec::new(),
            builds: 0,
        })
    }

    /// The same replanner keeping every step's report ([`Self::history`]).
    pub fn recording(mut self) -> Self {
        self.record = true;
        self
    }

    /// `(t0, report)` of every step, when recording.
    pub fn history(&self) -> &[(f64, StepReport)] {
        &self.history
    }

    /// Clarabel solvers built so far (one per MPC structure).
    pub fn workspace_builds(&self) -> usize {
        self.builds + self.mpc.as_ref().map_or(0, |m| m.workspace_builds())
    }

    /// The first cold start's predicted horizon (s) and its source.
    pub fn initial_prediction(&self) -> Option<(f64, &'static str)> {
        self.initial_prediction
    }

    /// The MPC, when one was built.
    pub fn mpc(&self) -> Option<&BarrierMpc> {
        self.mpc.as_ref()
    }

    /// The optimal obstacle-free intercept time from `s` (s), if solved.
    fn intercept_time(&self, s: &State, target: &TargetMotion) -> Option<f64> {
        let mut prob = InterceptProblem::new(*s, self.limits, *target, self.weights);
        prob.settings = self.intercept_settings?;
        let sol = intercept::solve(&prob).ok()?;
        sol.feasible
            .then_some(sol.t_intercept)
            .flatten()
            .filter(|t| t.is_finite() && *t > 0.0)
    }

    /// The horizon end for this step (s from `t0`) — a cold start's prediction, or the
    /// thesis objective's shrinking / detour rule.
    fn horizon_end(&mut self, cold: bool, t0: f64, s: &State, target: &TargetMotion) -> f64 {
        let cruise = self.settings.cruise_speed_fraction * self.limits.v_max;
        let wmax = self.limits.omega_max;
        let objective = self.settings.mpc.objective;
        if cold {
            let (t, src) = match objective {
                Objective::LogSpeed => match self.intercept_time(s, target) {
                    Some(t) => (t, "intercept-solve"),
                    None => (
                        predict_intercept(s, cruise, wmax, target, 1.0),
                        "cruise-bound",
                    ),
                },
                Objective::Intercept => (
                    predict_intercept(s, self.limits.v_max, wmax, target, 0.5),
                    "v_max meeting + half turn (refined by every step)",
                ),
            };
            self.initial_prediction.get_or_insert((t, src));
            self.t_end = t0 + t;
            return t;
        }
        let rem = self.t_end - t0;
        if objective == Objective::LogSpeed
            && predict_intercept(s, self.limits.v_max, wmax, target, 1.0) > rem
        {
            let t = predict_intercept(s, cruise, wmax, target, 1.0);
            self.t_end = t0 + t;
            return t;
        }
        rem
    }

    /// A plan that brakes from `s` to a stop within the slew limits, the control in
    /// force having been held `held` seconds.
    fn braking_plan(&self, s: &State, held: f64) -> Vec<TrajectoryPoint> {
        let dt = self.settings.mpc.update_period;
        let mut st = *s;
        let mut out = Vec::new();
        let mut t = 0.0;
        for i in 0..1000 {
            let budget = if i == 0 { held } else { dt };
            let (v, w) = self
                .limits
                .clamp_with_rates(0.0, 0.0, st.v, st.omega, budget);
            st.v = v;
            st.omega = w;
            out.push(TrajectoryPoint::from_state(t, &st));
            st = exact_step(&st, v, w, dt);
            t += dt;
            if v == 0.0 && w == 0.0 {
                break;
            }
        }
        st.v = 0.0;
        st.omega = 0.0;
        out.push(TrajectoryPoint::from_state(t, &st));
        out
    }
}

impl Replanner for BarrierReplanner {
    fn kind(&self) -> PlannerKind {
        PlannerKind::Barrier
    }

    fn replan(&mut self, input: &ReplanInput) -> Result<Replan, ValidationError> {
        let target = input.aim.motion().ok_or_else(|| {
            ValidationError::new(
                "target",
                "the barrier planner needs a `target` (or a `goal`)",
            )
        })?;
        let mut cold = self.prev_t0.is_none_or(|p| input.t0 < p);
        if self
            .mpc
            .as_ref()
            .is_none_or(|m| m.obstacle_count() != input.obstacles.len())
        {
            self.builds += self.mpc.as_ref().map_or(0, |m| m.workspace_builds());
            self.mpc = Some(BarrierMpc::new(
                self.settings.mpc,
                self.limits,
                self.weights,
                target,
                input.obstacles.to_vec(),
            ));
            cold = true;
        }
        let s = input.state;
        // slew budget of the first stage: how long the state's control has been held
        // (the last plan's piece in force; one period on a cold start)
        let period = self.settings.mpc.update_period;
        let held = self
            .prev_t0
            .filter(|_| !cold)
            .and_then(|p| held_in(&self.last_plan, input.t0 - p))
            .unwrap_or(period);
        let t_end = self.horizon_end(cold, input.t0, &s, &target);
        let Some(mpc) = self.mpc.as_mut() else {
            unreachable!("built above");
        };
        if cold {
            mpc.reset();
        }
        mpc.set_world(&target, input.obstacles);
        let rep = mpc.step(&s, input.t0, (s.v, s.omega), held, t_end);
        self.prev_t0 = Some(input.t0);
        if self.settings.mpc.objective == Objective::Intercept {
            self.t_end = input.t0 + rep.horizon;
        }
        // Not strictly feasible (a knot in a buffer, e.g. a moving obstacle came
        // close): the relaxed plan, which pushes out of the buffers, is still flown when
        // its first period stays outside the true boundaries and no knot is inside one
        // (braking in front of a moving obstacle would not avoid it); otherwise the step
        // brakes.
        let usable = rep.feasible
            || (period_clear(&s, mpc.controls(), mpc.stages(), period, input.obstacles)
                && knots_clear(mpc.states(), mpc.stages(), input.obstacles));
        let trajectory = if usable {
            let (u, xs, h) = (mpc.controls(), mpc.states(), mpc.stages());
            let mut out = Vec::with_capacity(xs.len());
            let mut t = 0.0;
            for k in 0..xs.len() {
                let mut st = xs[k];
                let c = u[k.min(u.len() - 1)];
                st.v = c.0;
                st.omega = c.1;
                out.push(TrajectoryPoint::from_state(t, &st));
                if k < h.len() {
                    t += h[k];
                }
            }
            out
        } else {
            self.braking_plan(&s, held)
        };
        let t_intercept =
            (rep.feasible && rep.terminal_error <= self.capture_radius).then_some(rep.horizon);
        if self.record {
            self.history.push((input.t0, rep));
        }
        self.last_plan.clone_from(&trajectory);
        Ok(Replan {
            status: if rep.feasible {
                "solved"
            } else if usable {
                "relaxed"
            } else {
                "braking"
            }
            .into(),
            trajectory,
            t_intercept,
            iterations: rep.iterations,
            warm: !cold,
            solver: json!({
                "seed": rep.seed,
                "sqp_iterations": rep.iterations,
                "qp_iterations": rep.qp_iterations,
                "qp_status": rep.qp_status,
                "feasible": rep.feasible,
                "horizon": rep.horizon,
                "terminal_error": rep.terminal_error,
            }),
        })
    }

    fn reset(&mut self) {
        self.prev_t0 = None;
        if let Some(m) = self.mpc.as_mut() {
            m.reset();
        }
    }
}
