//! [`DecoupledReplanner`]: the decoupled controllers (chapter 4) in a receding-horizon
//! loop.
//!
//! The replanner keeps the controllers' state machine — the mode, the tracking (intercept)
//! solution, the pending or running avoidance plan, the smoothing ramps and the switch
//! events — and a *tape*: the machine's predicted future from the last replan, step by
//! step (ZOH steps of `options.step`) over `options.plan_horizon` seconds. A replan
//! from an estimate at `t0`:
//!
//! - **no event** (the estimate is within the drift tolerance of the tape's predicted
//!   state at `t0`, the target and the obstacles are those planned against): the tape is
//!   carried forward — its past is dropped and it is extended by the steps that now fall
//!   inside the horizon. The machine's own decisions on those new steps (a switch, the
//!   second switch's re-solve, a re-solve when the tracking solution runs out) are
//!   taken once, when they first enter the horizon;
//! - **drift** (position beyond [`super::drift_tolerance`] or heading beyond
//!   [`HEADING_TOLERANCE`]): the machine is re-anchored at the estimate and the tape is
//!   re-simulated from there; a tracking mode then re-solves its intercept problem by
//!   its own drift rule (beyond the tolerance from its solution, at most once per 0.5 s;
//!   warm-started, through [`crate::plan::intercept::InterceptReplanner`]) and checks
//!   the new path for hazards;
//! - **world** (the target or the obstacles differ from those planned against by more
//!   than the tolerances): the machine restarts from the estimate against the new world
//!   (the intercept solver stays warm);
//! - **cold** (first replan, after [`Replanner::reset`], or `t0` going backwards): a new
//!   machine.
//!
//! **Decision budget** (`options.replan_decisions`, default none): a replan makes at
//! most that many decisions (tracking solves, switch plans) once its tape reaches
//! [`MIN_COVER`] (at least twice `options.update_period`) ahead; the tape is extended
//! the rest of the way by the next replans. The machine steps the same either way, so
//! the flown run is the same; only an event replan's work is spread over several
//! replans (its plan is shorter meanwhile).
//!
//! The returned plan is the tape from `t0`: the tracking solution with the planned
//! avoidance, as the vehicle is to follow it, until the capture, the time limit or the
//! horizon. In an exact closed loop ([`crate::plan::replan::closed_loop`]) no event ever
//! fires, so the loop flies the controllers' own run step for step.

use super::{drift_tolerance, Applied, Ctx, DecoupledSettings, Machine, Phase, SwitchEvent};
use crate::error::ValidationError;
use crate::evaluate::truncate_at_capture;
use crate::model::unicycle::exact_step;
use crate::model::{wrap_angle, Obstacle, Shape, TargetMotion, TrajectoryPoint};
use crate::plan::replan::{rebased_scene, Replan, ReplanInput, Replanner};
use crate::plan::{Cancel, PlannerKind, Scene};
use serde_json::json;
use std::sync::Arc;

/// Heading drift (rad) from the predicted state beyond which a replan re-anchors.
pub const HEADING_TOLERANCE: f64 = 0.1;
/// Velocity difference (m/s) of the target or an obstacle from the planned one beyond
/// which the world counts as changed.
pub const VELOCITY_TOLERANCE: f64 = 0.05;
/// Default `options.plan_horizon` (s): how far ahead each plan reaches.
pub const DEFAULT_PLAN_HORIZON: f64 = 3.0;
/// Shortest plan (s) a replan with `options.replan_decisions` returns (at least twice
/// `options.update_period`, at most the horizon).
pub const MIN_COVER: f64 = 1.0;

/// One step of the tape: the machine before the step and the control it applied.
#[derive(Debug, Clone)]
struct TapeStep {
    machine: Machine,
    applied: Applied,
}

/// The warm state.
struct Warm {
    ctx: Ctx,
    /// Caller time of machine time 0 (s).
    origin: f64,
    /// Machine time of the last replan (s).
    last_tau: f64,
    /// The predicted steps from the last replan on.
    tape: Vec<TapeStep>,
    /// The machine after the tape.
    end: Machine,
}

/// The decoupled planner's replanner (see the module doc).
pub struct DecoupledReplanner {
    problem: Scene,
    horizon: f64,
    /// Most decisions (tracking solves and switch plans) per replan once the tape
    /// covers `min_cover`; `None`: the whole horizon at once.
    decisions: Option<usize>,
    /// Shortest plan a replan returns (s): twice the update period, at least 1 s.
    min_cover: f64,
    clock: Option<fn() -> f64>,
    max_solves: Option<usize>,
    warm: Option<Warm>,
}

impl std::fmt::Debug for DecoupledReplanner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DecoupledReplanner")
            .field("horizon", &self.horizon)
            .field("warm", &self.warm.is_some())
            .finish()
    }
}

impl DecoupledReplanner {
    /// A replanner over the problem class of `scene` (limits, weights, options, capture
    /// radius; `options.plan_horizon`, s, default [`DEFAULT_PLAN_HORIZON`], range
    /// [0.05, 600]).
    ///
    /// # Errors
    /// [`ValidationError`] for options out of range (`options.<name>`).
    pub fn new(scene: &Scene) -> Result<Self, ValidationError> {
        DecoupledSettings::from_scene(scene)?;
        let horizon = scene
            .options
            .f64_in("plan_horizon", DEFAULT_PLAN_HORIZON, 0.05, 600.0)?;
        let decisions = scene.options.usize_in("replan_decisions", 0, 0, 1000)?;
        let period =
            scene
                .options
                .f64_in("update_period", super::DEFAULT_UPDATE_PERIOD, 0.01, 2.0)?;
        Ok(Self {
            problem: scene.clone(),
            horizon,
            decisions: (decisions > 0).then_some(decisions),
            min_cover: (2.0 * period).max(MIN_COVER).min(horizon),
            clock: None,
            max_solves: None,
            warm: None,
        })
    }

    /// Times the tracking solves and switch plans with the caller's wall clock (s),
    /// reported by [`super::plan`].
    pub fn with_clock(mut self, clock: fn() -> f64) -> Self {
        self.clock = Some(clock);
        self
    }

    /// Caps the tracking solves until the next cold start (a one-shot run's budget);
    /// past it the tracking mode falls back to the collision course.
    pub fn with_solve_budget(mut self, max_solves: usize) -> Self {
        self.max_solves = Some(max_solves);
        self
    }

    /// The switch events of the run so far, including those of the predicted tape.
    pub fn events(&self) -> &[SwitchEvent] {
        self.warm.as_ref().map_or(&[], |w| &w.end.events)
    }

    /// The run's context and events (for the figures of [`super::plan`]).
    pub(super) fn into_run(self) -> Option<(Ctx, Vec<SwitchEvent>)> {
        self.warm.map(|w| (w.ctx, w.end.events))
    }

    fn cold(&self, input: &ReplanInput, cancel: &Cancel) -> Result<Warm, ValidationError> {
        let mut ctx = Ctx::new(rebased_scene(&self.problem, input), self.clock)?;
        ctx.max_solves = self.max_solves;
        ctx.cancel = cancel.clone();
        let end = Machine::start(&mut ctx, &input.state, 0.0);
        Ok(Warm {
            ctx,
            origin: input.t0,
            last_tau: 0.0,
            tape: Vec::new(),
            end,
        })
    }
}

/// The aim of `input` as a target motion (a goal is a stationary target).
fn input_target(input: &ReplanInput) -> Result<TargetMotion, ValidationError> {
    input.aim.motion().ok_or_else(|| {
        ValidationError::new(
            "target",
            "the decoupled planner needs a `target` (or a `goal`)",
        )
    })
}

/// Whether `a` (planned against) and `b` (observed) are the same obstacle within
/// `tol` (m) and [`VELOCITY_TOLERANCE`].
fn same_obstacle(a: &Obstacle, b: &Obstacle, tol: f64) -> bool {
    let shape = match (&a.shape, &b.shape) {
        (Shape::Circle { radius: ra, .. }, Shape::Circle { radius: rb, .. }) => {
            (ra - rb).abs() <= tol
        }
        (Shape::Polygon { vertices: va }, Shape::Polygon { vertices: vb }) => {
            va.len() == vb.len()
                && va
                    .iter()
                    .zip(vb)
                    .all(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1]) <= tol)
        }
        _ => false,
    };
    shape
        && (a.center0() - b.center0()).norm() <= tol
        && (a.velocity() - b.velocity()).norm() <= VELOCITY_TOLERANCE
        && (a.buffer() - b.buffer()).abs() <= 1e-9
}

impl Warm {
    /// Whether the world of `input` (at machine time `tau`) is the one planned against.
    fn same_world(&self, tau: f64, target: &TargetMotion, obstacles: &[Obstacle]) -> bool {
        let tol = drift_tolerance(self.ctx.scene.capture_radius);
        let planned = self.ctx.target.shifted(tau);
        let target_same = (planned.position(0.0) - target.position(0.0)).norm() <= tol
            && (planned.velocity(0.0) - target.velocity(0.0)).norm() <= VELOCITY_TOLERANCE
            && (planned.turn_rate - target.turn_rate).abs() <= 1e-3;
        target_same
            && obstacles.len() == self.ctx.scene.obstacles.len()
            && self
                .ctx
                .scene
                .obstacles
                .iter()
                .zip(obstacles)
                .all(|(a, b)| same_obstacle(&a.shifted(tau), b, tol))
    }

    /// Restarts the machine at machine time `tau` against the world of `input`.
    fn restart(&mut self, input: &ReplanInput, tau: f64) -> Result<(), ValidationError> {
        let target = input_target(input)?;
        let mut world = rebased_scene(&self.ctx.scene, input);
        world.obstacles = input.obstacles.iter().map(|o| o.shifted(-tau)).collect();
        world.aim = crate::evaluate::Aim::Target(target.shifted(-tau));
        self.ctx.set = DecoupledSettings::from_scene(&world)?;
        self.ctx.target = target.shifted(-tau);
        self.ctx.scene = Arc::new(world);
        self.end = Machine::start(&mut self.ctx, &input.state, tau);
        self.tape.clear();
        Ok(())
    }

    /// Carries the tape to machine time `tau`, or re-anchors on the estimate when it
    /// drifted. Returns the event, if any.
    fn carry(&mut self, input: &ReplanInput, tau: f64) -> Option<&'static str> {
        let dt = self.ctx.set.dt;
        let tol = drift_tolerance(self.ctx.scene.capture_radius);
        let close = |p: &crate::model::State| {
            (p.position() - input.state.position()).norm() <= tol
                && wrap_angle(p.theta - input.state.theta).abs() <= HEADING_TOLERANCE
        };
        if self.tape.is_empty() || tau > self.end.t(dt) + 1e-9 {
            // past the tape: the run is over (stand at its end) or the horizon was
            // shorter than the replan period
            self.tape.clear();
            if self.end.done(&self.ctx.set) && close(&self.end.s) {
                return None;
            }
            self.end.reanchor(&input.state, tau, &self.ctx);
            return Some("drift");
        }
        // the step holding at tau (the tape starts at the previous replan, <= tau)
        let k = self
            .tape
            .partition_point(|st| st.machine.t(dt) <= tau + 1e-9)
            .max(1);
        let st = &self.tape[k - 1];
        let t_k = st.machine.t(dt);
        let a = st.applied;
        let predicted = exact_step(&st.machine.s, a.v, a.omega, (tau - t_k).max(0.0));
        if close(&predicted) {
            self.tape.drain(..k - 1);
            return None;
        }
        let mut m = self.tape[k - 1].machine.clone();
        m.reanchor(&input.state, tau, &self.ctx);
        self.end = m;
        self.tape.clear();
        Some("drift")
    }

    /// Extends the tape to machine time `until`; with a `decisions` budget, stops
    /// once that many tracking solves and switch plans were made and the tape reaches
    /// `cover` (the rest is extended by the next replans).
    fn extend(&mut self, until: f64, cover: f64, decisions: Option<usize>) -> usize {
        let dt = self.ctx.set.dt;
        let mut steps = 0;
        let made = |ctx: &Ctx| ctx.solves + ctx.switch_plans;
        let before = made(&self.ctx);
        while !self.end.done(&self.ctx.set)
            && self.end.t(dt) < until - 1e-9
            && !self.ctx.cancel.is_cancelled()
        {
            let spent = decisions.is_some_and(|d| made(&self.ctx) - before >= d);
            if spent && self.end.t(dt) >= cover - 1e-9 {
                break;
            }
            let machine = self.end.clone();
            let applied = self.end.step(&mut self.ctx, None);
            self.tape.push(TapeStep { machine, applied });
            steps += 1;
        }
        steps
    }

    /// The tape from machine time `tau`, times from `tau`.
    fn plan_from(&self, tau: f64) -> Vec<TrajectoryPoint> {
        let dt = self.ctx.set.dt;
        let mut out = Vec::with_capacity(self.tape.len() + 1);
        for st in &self.tape {
            let t_k = st.machine.t(dt);
            let a = st.applied;
            let s = if t_k < tau {
                exact_step(&st.machine.s, a.v, a.omega, tau - t_k)
            } else {
                st.machine.s
            };
            let mut p = TrajectoryPoint::from_state((t_k - tau).max(0.0), &s);
            p.v = a.v;
            p.omega = a.omega;
            p.mode = Some(a.mode);
            out.push(p);
        }
        let mut last = TrajectoryPoint::from_state((self.end.t(dt) - tau).max(0.0), &self.end.s);
        if let Some(a) = self.tape.last().map(|st| st.applied) {
            last.v = a.v;
            last.omega = a.omega;
            last.mode = Some(a.mode);
        }
        out.push(last);
        out
    }
}

impl Replanner for DecoupledReplanner {
    fn kind(&self) -> PlannerKind {
        PlannerKind::Decoupled
    }

    fn replan(&mut self, input: &ReplanInput) -> Result<Replan, ValidationError> {
        // The problem's own flag (a one-shot run's deadline).
        let cancel = self.problem.budget.cancel.clone();
        self.replan_cancellable(input, &cancel)
    }

    fn replan_cancellable(
        &mut self,
        input: &ReplanInput,
        cancel: &Cancel,
    ) -> Result<Replan, ValidationError> {
        let target = input_target(input)?;
        // (solves, switch plans) before this replan, to count its own
        let mut before = (0, 0);
        let (mut w, warm, event) = match self.warm.take() {
            Some(mut w) if input.t0 >= w.origin + w.last_tau - 1e-9 => {
                w.ctx.cancel = cancel.clone();
                before = (w.ctx.solves, w.ctx.switch_plans);
                let tau = input.t0 - w.origin;
                if w.same_world(tau, &target, input.obstacles) {
                    let event = w.carry(input, tau);
                    (w, true, event)
                } else {
                    w.restart(input, tau)?;
                    (w, true, Some("world"))
                }
            }
            _ => (self.cold(input, cancel)?, false, Some("cold")),
        };
        let tau = input.t0 - w.origin;
        let (solves0, plans0) = before;
        let steps = w.extend(tau + self.horizon, tau + self.min_cover, self.decisions);
        w.last_tau = tau;
        let mut trajectory = w.plan_from(tau);
        let cr = w.ctx.scene.capture_radius;
        let captured = if w.end.captured {
            truncate_at_capture(&mut trajectory, &input.aim, cr)
        } else {
            None
        };
        let status = if captured.is_some() {
            "intercepted"
        } else if w.end.done(&w.ctx.set) {
            "timeout"
        } else {
            "solved"
        };
        let t_intercept = captured.or(match &w.end.tracker {
            super::Tracker::Solution(tr) => tr.last().map(|p| p.t - tau),
            super::Tracker::Course => None,
        });
        let mode = match w.end.phase {
            Phase::Tracking { .. } => "tracking",
            Phase::Avoiding { .. } => "avoiding",
        };
        let solves = w.ctx.solves - solves0;
        let solver = json!({
            "event": event,
            "intercept_solves": solves,
            "switch_plans": w.ctx.switch_plans - plans0,
            "steps_simulated": steps,
            "tape_steps": w.tape.len(),
            "mode_at_horizon": mode,
            "switches": w.end.events.len(),
        });
        self.warm = Some(w);
        Ok(Replan {
            status: status.into(),
            trajectory,
            t_intercept,
            iterations: solves,
            warm,
            solver,
        })
    }

    fn reset(&mut self) {
        self.warm = None;
    }
}
