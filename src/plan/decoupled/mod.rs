//! Decoupled controllers (chapter 4), `"planner":"decoupled"`: a tracking mode that
//! follows the optimal intercept solution and an anti-collision mode that steers around
//! the representative obstacle, switched at computed instants with a smoothing filter.
//!
//! The controllers are a state machine stepped on the exact unicycle in
//! ZOH steps of `options.step` (default 0.02 s). [`DecoupledReplanner`] ([`replan`])
//! runs it in a receding-horizon loop: it carries the machine and its predicted future
//! between replans and re-solves only on a real event (drift, a changed world, a
//! switch or a tracking solution running out). [`plan`] is the closed loop
//! ([`closed_loop::run`], a replan every `options.update_period`, default 0.1 s) over
//! that replanner; on the exact model no drift event fires, so the flown run is the
//! controllers' own. The steps:
//!
//! 1. **Tracking.** The intercept problem ([`crate::plan::intercept::solve`]) is solved
//!    from the current state; the pursuer applies its controls. It is re-solved when
//!    resuming tracking, when the solution runs out without capture, and when the state
//!    drifts from it (slew-rate clamping). If no solution is available the pursuer
//!    follows a collision course to the earliest meeting point at `v_max` (reported as
//!    `tracking_fallbacks`).
//! 2. **Detection.** Each new tracking path is checked, finely sub-sampled, against
//!    every representative circle (buffer included; moving obstacles at their velocity).
//!    While a bumpless-transfer ramp into the new solution is running, the checked path
//!    is the simulated ramp-then-solution path the run will actually follow.
//! 3. **First switch `t3`, side and duration `Δ`** are chosen by [`avoid::plan_avoidance`]
//!    before `t3`, by simulating both modes (see there); the anti-collision mode circles
//!    one obstacle or, when its avoidance disc overlaps others of the same velocity at
//!    the conflict time, the whole group's enclosing disc (events report `group`).
//! 4. **Second switch.** At `t3 + Δ` the intercept problem is re-solved from the current
//!    state; if its path would still enter an avoided buffer the switch is postponed in
//!    0.1 s steps (at most to the largest `Δ` examined), so tracking resumes from a state
//!    whose optimal path is clear.
//! 5. **Smoothing filter** ([`smooth`]) at each switch over `[t_s − τ, t_s]`, `τ` from the
//!    control jump and the slew limits. The run is replayed with the same switching
//!    instants and hard switches; the deviation between the two paths and the peak slew
//!    rates of both are reported (`solver.smoothing`): over the whole run
//!    (`peak_slew_*`, which also includes the jumps of tracking re-solves, where no
//!    filter applies) and over the switching windows only (`switch_peak_slew_*`,
//!    `[t_s − τ, t_s]` plus the step at `t_s`, same windows for both runs).
//! 6. Repeats for further obstacles (bounded by `options.max_switches`); the result ends
//!    at the intercept or at `options.time_limit` (60 s).
//!
//! Status: `intercepted` (captured, no boundary crossed), `timeout`, `collided`
//! (a true boundary was crossed although every avoidance was predicted admissible), or
//! `collision-unavoidable` (crossed, and some avoidance had no admissible candidate).
//!
//! The switching figures come from the flown run; the smoothing comparison replays its
//! switching schedule open-loop with hard switches.
//!
//! Options: `step` (s, 0.02), `time_limit` (s, 60), `update_period` (s, 0.1, range
//! [0.01, 2], the closed loop of [`plan`]), `plan_horizon` (s, 3, how far each replan
//! predicts), `orbit_margin` (m, 0.05),
//! `heading_gain` (1/s, default `ω_max / 0.5 rad`), `smoothing` (true), `max_switches`
//! (default `4·obstacles + 4`, at most 40; range [0, 200]), `capture_radius`, and the intercept planner's solver
//! options (`nodes`, `starts`, `polish`, …) for the tracking solves. For the
//! replanner only: `replan_decisions` (most tracking solves and switch plans per replan
//! once the plan covers 1 s; default all, see [`replan`]) and `replan_budget` (s, a
//! wall-clock budget per replan, see [`crate::plan::replan::bounded`]); neither changes
//! the flown run of [`plan`].

pub mod avoid;
pub mod replan;
pub mod smooth;

pub use avoid::{plan_avoidance, AvoidPlan, Avoider, PlanInput};
pub use replan::DecoupledReplanner;

use super::barrier::{earliest_meeting, p50_max};
use super::intercept::{InterceptReplanner, InterceptSettings};
use super::replan::closed_loop::{self, LoopSettings};
use super::replan::ReplanInput;
use super::{Cancel, PlanOutcome, Scene};
use crate::error::ValidationError;
use crate::evaluate::{evaluate, truncate_at_capture, Aim, SUBSAMPLE_STEP};
use crate::model::unicycle::exact_step;
use crate::model::{
    wrap_angle, Limits, Obstacle, SegmentMode, State, TargetMotion, TrajectoryPoint, Vec2,
};
use serde_json::{json, Map, Value};
use std::sync::Arc;
use std::time::Instant;

/// Default closed-loop replan period of [`plan`] (s).
pub const DEFAULT_UPDATE_PERIOD: f64 = 0.1;

/// Seconds on a monotonic wall clock (its origin is the first call), to time solves.
fn wall_seconds() -> f64 {
    static ORIGIN: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    ORIGIN.get_or_init(Instant::now).elapsed().as_secs_f64()
}

/// Most simulation steps of one run: a quarter of
/// [`crate::plan::options::MAX_TRAJECTORY_POINTS`], because the flown trajectory also
/// carries the breakpoints of each replan's plan (about 1.7 points per step measured on
/// a 3600 s chase, `tests/bounded_work.rs`).
pub const MAX_STEPS: usize = crate::plan::options::MAX_TRAJECTORY_POINTS / 4;
/// Most intercept solves of one run.
pub const MAX_SOLVES: usize = 120;

/// Validated settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecoupledSettings {
    /// Simulation / ZOH step (s).
    pub dt: f64,
    /// Run length limit (s).
    pub time_limit: f64,
    /// Orbit margin beyond the representative radius (m).
    pub orbit_margin: f64,
    /// Heading-loop gain of the avoidance controller (1/s).
    pub heading_gain: f64,
    /// Whether the smoothing filter is applied.
    pub smoothing: bool,
    /// Most avoidance episodes.
    pub max_switches: usize,
    /// Settings of the intercept solves (the intercept planner's options: `nodes`,
    /// `starts`, `polish`, …), with the output step and capture radius of this run.
    pub intercept: InterceptSettings,
}

impl DecoupledSettings {
    /// Reads the options of `scene`.
    ///
    /// # Errors
    /// [`ValidationError`] naming `options.<name>`.
    pub fn from_scene(scene: &Scene) -> Result<Self, ValidationError> {
        let o = &scene.options;
        let dt = o.f64_in("step", 0.02, 1e-3, 0.5)?;
        let time_limit = o.f64_in("time_limit", 60.0, 0.01, 3600.0)?;
        let max_steps = MAX_STEPS.min(scene.budget.max_points / 4).max(1);
        o.steps_within("step", dt, "time_limit", time_limit, max_steps)?;
        let n = scene.obstacles.len();
        Ok(Self {
            dt,
            time_limit,
            orbit_margin: o.f64_in("orbit_margin", 0.05, 0.0, 10.0)?,
            heading_gain: o.f64_in("heading_gain", scene.limits.omega_max / 0.5, 1e-3, 1e4)?,
            smoothing: o.bool_or("smoothing", true)?,
            max_switches: o.usize_in("max_switches", (4 * n + 4).min(40), 0, 200)?,
            intercept: InterceptSettings {
                output_dt: dt,
                capture_radius: scene.capture_radius,
                ..InterceptSettings::from_options(o)?
            },
        })
    }
}

/// One avoidance episode.
#[derive(Debug, Clone, PartialEq)]
pub struct SwitchEvent {
    pub obstacle: usize,
    pub plan: AvoidPlan,
    /// When the hazard was detected (s).
    pub t_detect: f64,
    /// Actual first switching instant (s).
    pub t3: f64,
    /// Smoothing window before `t3` (s).
    pub tau_in: f64,
    /// Actual second switching instant (s), if tracking resumed.
    pub t_back: Option<f64>,
    /// Smoothing window before the second switch (s).
    pub tau_out: f64,
    /// 0.1 s postponements of the second switch.
    pub postponements: usize,
}

#[derive(Debug, Clone)]
enum Tracker {
    /// Intercept solution, absolute times.
    Solution(Arc<Vec<TrajectoryPoint>>),
    /// Collision course to the earliest meeting point.
    Course,
}

/// What the controllers plan against: the world at machine time 0, the settings, the
/// warm intercept solver, and the run's counters.
struct Ctx {
    scene: Arc<Scene>,
    target: TargetMotion,
    set: DecoupledSettings,
    /// The tracking solves, warm-started from one another.
    intercept: InterceptReplanner,
    /// Most tracking solves (a budget for one-shot runs); `None`: unbounded.
    max_solves: Option<usize>,
    /// The caller's wall clock (s), to time solves and switch plans; `None`: untimed.
    clock: Option<fn() -> f64>,
    /// Raised when the solve's deadline has passed (the scene's, or a replan's).
    cancel: Cancel,
    solves: usize,
    switch_plans: usize,
    fallbacks: usize,
    solve_ms: Vec<f64>,
    plan_ms: Vec<f64>,
}

impl Ctx {
    /// The context of the decoupled controllers on `scene` (its obstacles and aim at
    /// machine time 0).
    ///
    /// # Errors
    /// [`ValidationError`] when the scene has no aim or for options out of range.
    fn new(scene: Scene, clock: Option<fn() -> f64>) -> Result<Self, ValidationError> {
        let target = scene.require_target()?;
        let set = DecoupledSettings::from_scene(&scene)?;
        // the tracking solves share the run's options, with its step as output step
        let mut tracking = scene.clone();
        tracking
            .options
            .0
            .insert("output_dt".into(), Value::from(set.dt));
        let intercept = InterceptReplanner::new(&tracking)?;
        Ok(Self {
            cancel: scene.budget.cancel.clone(),
            scene: Arc::new(scene),
            target,
            set,
            intercept,
            max_solves: None,
            clock,
            solves: 0,
            switch_plans: 0,
            fallbacks: 0,
            solve_ms: Vec::new(),
            plan_ms: Vec::new(),
        })
    }

    /// Milliseconds since `started` on the clock, if timed.
    fn lap(&self, started: Option<f64>) -> Option<f64> {
        self.clock.zip(started).map(|(c, a)| (c() - a) * 1e3)
    }

    fn limits(&self) -> &Limits {
        &self.scene.limits
    }

    fn solve_tracker(&mut self, s: &State, t: f64) -> Tracker {
        if self.max_solves.is_some_and(|m| self.solves >= m) {
            self.fallbacks += 1;
            return Tracker::Course;
        }
        self.solves += 1;
        let input = ReplanInput {
            t0: t,
            state: *s,
            aim: Aim::Target(self.target.shifted(t)),
            obstacles: &[],
        };
        let started = self.clock.map(|c| c());
        let sol = self.intercept.solve_cancellable(&input, &self.cancel);
        if let Some(ms) = self.lap(started) {
            self.solve_ms.push(ms);
        }
        match sol {
            Ok(sol) if sol.feasible && sol.trajectory.len() >= 2 => {
                let mut traj = sol.trajectory;
                for p in traj.iter_mut() {
                    p.t += t;
                }
                Tracker::Solution(Arc::new(traj))
            }
            _ => {
                self.fallbacks += 1;
                Tracker::Course
            }
        }
    }

    /// Plans the avoidance of the buffer entry at `t_hit` (point `hit_index` of the
    /// predicted tracking `path`) into `obstacle`'s buffer, smoothing windows counted
    /// from `window_from`; records the planning time.
    fn plan_switch(
        &mut self,
        path: &[TrajectoryPoint],
        hit_index: usize,
        t_hit: f64,
        obstacle: usize,
        window_from: Option<f64>,
    ) -> AvoidPlan {
        self.switch_plans += 1;
        let started = self.clock.map(|c| c());
        let (scene, set) = (&*self.scene, &self.set);
        let inp = plan_input(scene, &scene.limits, &self.target, set, window_from);
        let plan = plan_avoidance(&inp, path, hit_index, t_hit, obstacle);
        if let Some(ms) = self.lap(started) {
            self.plan_ms.push(ms);
        }
        plan
    }

    fn course_control(&self, s: &State, t: f64) -> (f64, f64) {
        let l = self.limits();
        let aim = match earliest_meeting(s.position(), l.v_max, &self.target, t, 1e4) {
            Some(tm) => self.target.position(t + tm),
            None => self.target.position(t),
        };
        let d = aim - s.position();
        let err = wrap_angle(d.y.atan2(d.x) - s.theta);
        l.clamp(l.v_max * err.cos().max(0.2), self.set.heading_gain * err)
    }

    /// Tracking control at `t`, or `None` when the solution has run out.
    fn track_control(&self, tr: &Tracker, s: &State, t: f64) -> Option<(f64, f64)> {
        match tr {
            Tracker::Solution(traj) => {
                let last = traj.last()?;
                if t >= last.t - 1e-9 {
                    return None;
                }
                let i = traj.partition_point(|p| p.t <= t + 1e-9).saturating_sub(1);
                Some(self.limits().clamp(traj[i].v, traj[i].omega))
            }
            Tracker::Course => Some(self.course_control(s, t)),
        }
    }

    /// The tracking path predicted from `s` at `t` while a bumpless-transfer `ramp`
    /// `(control before, start, end)` is active: the run's own control law (the ramp's
    /// blend into the tracking control, then the tracking control, slew-clamped from
    /// `u_prev`) simulated until capture, the end of the tracking solution or the time
    /// limit. Without an active ramp, [`Ctx::predict`].
    fn predict_ramped(
        &self,
        tr: &Tracker,
        s: &State,
        t: f64,
        u_prev: (f64, f64),
        ramp: Option<((f64, f64), f64, f64)>,
    ) -> Vec<TrajectoryPoint> {
        let Some((from, start, end)) = ramp.filter(|r| r.2 > t + 1e-9) else {
            return self.predict(tr, s, t);
        };
        let dt = self.set.dt;
        let limits = self.limits();
        let cr = self.scene.capture_radius;
        let mut out = vec![TrajectoryPoint::from_state(t, s)];
        let (mut st, mut tt, mut up) = (*s, t, u_prev);
        let n = (((self.set.time_limit - t) / dt).ceil().max(0.0) as usize).min(20_000);
        for _ in 0..n {
            if (self.target.position(tt) - st.position()).norm() <= cr {
                break;
            }
            let Some(mut u) = self.track_control(tr, &st, tt) else {
                break;
            };
            if tt < end - 1e-9 {
                let span = (end - start).max(1e-9);
                u = smooth::blend(from, u, smooth::mixing((tt - start) / span));
            }
            let (v, w) = limits.clamp_with_rates(u.0, u.1, up.0, up.1, dt);
            if let Some(l) = out.last_mut() {
                l.v = v;
                l.omega = w;
            }
            st = exact_step(&st, v, w, dt);
            tt += dt;
            up = (v, w);
            out.push(TrajectoryPoint::from_state(tt, &st));
        }
        out
    }

    /// The tracking path predicted from `s` at `t` (ZOH points).
    fn predict(&self, tr: &Tracker, s: &State, t: f64) -> Vec<TrajectoryPoint> {
        match tr {
            Tracker::Solution(traj) => {
                let i = traj.partition_point(|p| p.t <= t + 1e-9).saturating_sub(1);
                traj[i..].to_vec()
            }
            Tracker::Course => {
                let dt = self.set.dt;
                let mut out = vec![TrajectoryPoint::from_state(t, s)];
                let mut st = *s;
                let mut tt = t;
                let cr = self.scene.capture_radius;
                let n = (((self.set.time_limit - t) / dt).ceil().max(0.0) as usize).min(20_000);
                for _ in 0..n {
                    if (self.target.position(tt) - st.position()).norm() <= cr {
                        break;
                    }
                    let (v, w) = self.course_control(&st, tt);
                    if let Some(l) = out.last_mut() {
                        l.v = v;
                        l.omega = w;
                    }
                    st = exact_step(&st, v, w, dt);
                    tt += dt;
                    out.push(TrajectoryPoint::from_state(tt, &st));
                }
                out
            }
        }
    }
}

/// First entry of `path` into any representative circle: `(index at or before, t_hit,
/// obstacle)`.
pub fn first_buffer_entry(
    path: &[TrajectoryPoint],
    obstacles: &[Obstacle],
) -> Option<(usize, f64, usize)> {
    let inside = |p: Vec2, t: f64| {
        obstacles
            .iter()
            .position(|o| o.representative_distance(p, t) < 0.0)
    };
    let first = path.first()?;
    if let Some(j) = inside(first.position(), first.t) {
        return Some((0, first.t, j));
    }
    let speed = obstacles
        .iter()
        .map(|o| o.velocity().norm())
        .fold(0.0, f64::max);
    for (i, w) in path.windows(2).enumerate() {
        let (a, b) = (&w[0], &w[1]);
        let h = b.t - a.t;
        let n = (((a.v.abs() + speed) * h / SUBSAMPLE_STEP).ceil() as usize).clamp(1, 1000);
        for k in 1..=n {
            let tau = h * k as f64 / n as f64;
            let p = exact_step(&a.state(), a.v, a.omega, tau).position();
            if let Some(j) = inside(p, a.t + tau) {
                return Some((i, a.t + tau, j));
            }
        }
    }
    None
}

#[derive(Debug, Clone)]
enum Phase {
    Tracking {
        pending: Option<(AvoidPlan, f64, f64)>, // plan, tau_in, blend start
        /// Bumpless transfer after a re-solve: (control before, start, end).
        ramp: Option<((f64, f64), f64, f64)>,
    },
    Avoiding {
        event: usize,
        resume: Option<(Next, f64, f64)>, // next controller, blend start, switch time
        due: f64,
        tau_estimate: f64,
    },
}

/// What follows an avoidance episode.
// One value per running machine, held in its phase: boxing the plan would only add an
// allocation per switch.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
enum Next {
    Track(Tracker),
    Avoid(AvoidPlan),
}

/// How far ahead (s) a buffer entry on a resumed path makes the planner hand over
/// directly to avoiding it (the longest lead examined by [`plan_avoidance`]).
const REACTION_WINDOW: f64 = avoid::LEAD_STEP * avoid::MAX_LEADS as f64;

fn plan_input<'a>(
    scene: &'a Scene,
    limits: &'a Limits,
    target: &'a TargetMotion,
    set: &DecoupledSettings,
    window_from: Option<f64>,
) -> PlanInput<'a> {
    PlanInput {
        obstacles: &scene.obstacles,
        limits,
        target,
        weights: scene.weights,
        dt: set.dt,
        orbit_margin: set.orbit_margin,
        heading_gain: set.heading_gain,
        t_limit: set.time_limit,
        window_from,
    }
}

/// A bumpless-transfer ramp from `from` to the new tracking control `to` starting at
/// `t`, when the jump needs a smoothing window longer than two steps.
fn new_ramp(
    from: (f64, f64),
    to: (f64, f64),
    t: f64,
    limits: &Limits,
    dt: f64,
) -> Option<((f64, f64), f64, f64)> {
    let tau = smooth::window(to.0 - from.0, to.1 - from.1, limits, 0.0);
    (tau > 2.0 * dt).then_some((from, t, t + tau))
}

/// Estimated smoothing window of the second switch of `plan`, due at `due`.
fn resume_tau_estimate(ctx: &Ctx, plan: &AvoidPlan, due: f64, smoothing: bool) -> f64 {
    if !smoothing {
        return 0.0;
    }
    let limits = ctx.scene.limits;
    let rs = plan.resume_state;
    let av = plan.avoider;
    let ur = ctx.course_control(&rs, due);
    let ua = av.control(&rs, due, &limits);
    smooth::window(ur.0 - ua.0, ur.1 - ua.1, &limits, 2.0 * ctx.set.dt)
}

/// Whether the avoider, continued from `s` at `t` for `horizon` s, stays out of the
/// buffer of every obstacle it does not avoid.
fn avoider_stays_clear(ctx: &Ctx, av: &Avoider, s: &State, t: f64, horizon: f64) -> bool {
    let obstacles = &ctx.scene.obstacles;
    let limits = ctx.scene.limits;
    let dt = ctx.set.dt;
    let mut st = *s;
    let mut u_prev = (s.v, s.omega);
    let n = ((horizon / dt).ceil() as usize).min(10_000);
    for i in 0..n {
        let tt = t + i as f64 * dt;
        let (v, w) = av.control(&st, tt, &limits);
        let (v, w) = limits.clamp_with_rates(v, w, u_prev.0, u_prev.1, dt);
        st = exact_step(&st, v, w, dt);
        u_prev = (v, w);
        let p = st.position();
        if obstacles
            .iter()
            .enumerate()
            .any(|(k, o)| !av.members.contains(k) && o.representative_distance(p, tt + dt) < 0.0)
        {
            return false;
        }
    }
    true
}

/// A placeholder avoidance plan for a replayed switch at `t3` from `s`.
fn replay_plan(av: Avoider, t3: f64, s: &State) -> AvoidPlan {
    AvoidPlan {
        avoider: av,
        t_hit: t3,
        t3,
        lead: 0.0,
        t3_index: 0,
        delta: 0.0,
        delta_max: f64::INFINITY,
        cost: 0.0,
        feasible: true,
        min_clearance: 0.0,
        resume_state: *s,
        evaluations: 0,
        tau_in: 0.0,
    }
}

/// A placeholder event for replayed switches.
fn replay_event(av: Avoider, t3: f64, s: &State) -> SwitchEvent {
    SwitchEvent {
        obstacle: av.obstacle,
        plan: replay_plan(av, t3, s),
        t_detect: t3,
        t3,
        tau_in: 0.0,
        t_back: None,
        tau_out: 0.0,
        postponements: 0,
    }
}

/// A schedule to replay without decisions: `(t3, t_back, avoider)` per event.
type Schedule = [(f64, Option<f64>, Avoider)];

struct RunResult {
    trajectory: Vec<TrajectoryPoint>,
    events: Vec<SwitchEvent>,
}

/// The state of the decoupled controllers' run at one instant: everything a step needs
/// (mode, tracking solution, pending or running avoidance, ramps, switch events). A
/// [`Machine`] advances in ZOH steps of `options.step`; the replanner keeps it (and a
/// tape of its predicted future) between replans.
#[derive(Debug, Clone)]
struct Machine {
    /// Time of step 0 (s, machine clock).
    t_base: f64,
    /// Steps since `t_base`.
    i: usize,
    s: State,
    u_prev: (f64, f64),
    events: Vec<SwitchEvent>,
    tracker: Tracker,
    tracker_t0: f64,
    need_check: bool,
    phase: Phase,
    next_replay: usize,
    captured: bool,
}

/// The control a step applied and its segment mode.
#[derive(Debug, Clone, Copy)]
struct Applied {
    v: f64,
    omega: f64,
    mode: SegmentMode,
}

impl Machine {
    /// A run starting from `s0` at machine time `t0`: controls clamped to the limits,
    /// the first tracking solve done.
    fn start(ctx: &mut Ctx, s0: &State, t0: f64) -> Self {
        let limits = ctx.scene.limits;
        let mut s = *s0;
        let (v0, w0) = limits.clamp(s.v, s.omega);
        s.v = v0;
        s.omega = w0;
        let tracker = ctx.solve_tracker(&s, t0);
        let captured = (ctx.target.position(t0) - s.position()).norm() <= ctx.scene.capture_radius;
        Self {
            t_base: t0,
            i: 0,
            s,
            u_prev: (v0, w0),
            events: Vec::new(),
            tracker,
            tracker_t0: t0,
            need_check: true,
            phase: Phase::Tracking {
                pending: None,
                ramp: None,
            },
            next_replay: 0,
            captured,
        }
    }

    /// Machine time of the next step (s).
    fn t(&self, dt: f64) -> f64 {
        self.t_base + self.i as f64 * dt
    }

    /// Whether the run is over (captured, or at the time limit).
    fn done(&self, set: &DecoupledSettings) -> bool {
        self.captured || self.t(set.dt) >= set.time_limit - 1e-9 * set.dt
    }

    /// Continues from `s` (an estimate at machine time `t`): the next step starts there.
    /// A tracking mode re-solves by its own drift rule (drifted from its solution beyond
    /// [`drift_tolerance`], at most once per 0.5 s).
    fn reanchor(&mut self, s: &State, t: f64, ctx: &Ctx) {
        let (v, w) = ctx.scene.limits.clamp(s.v, s.omega);
        self.captured = (ctx.target.position(t) - s.position()).norm() <= ctx.scene.capture_radius;
        self.s = *s;
        self.s.v = v;
        self.s.omega = w;
        self.u_prev = (v, w);
        self.t_base = t;
        self.i = 0;
    }

    /// One ZOH step of the controllers (replaying `replay` without decisions when
    /// given).
    fn step(&mut self, ctx: &mut Ctx, replay: Option<&Schedule>) -> Applied {
        let scene = ctx.scene.clone();
        let limits = scene.limits;
        let dt = ctx.set.dt;
        let cr = scene.capture_radius;
        let smoothing = ctx.set.smoothing && replay.is_none();
        let obstacles = &scene.obstacles;
        let target = ctx.target;
        let drift_tol = drift_tolerance(cr);
        let mut s = self.s;
        let mut u_prev = self.u_prev;
        let mut events = std::mem::take(&mut self.events);
        let mut tracker = std::mem::replace(&mut self.tracker, Tracker::Course);
        let mut tracker_t0 = self.tracker_t0;
        let mut need_check = self.need_check;
        let mut phase = std::mem::replace(
            &mut self.phase,
            Phase::Tracking {
                pending: None,
                ramp: None,
            },
        );
        let mut next_replay = self.next_replay;
        let mut captured = self.captured;
        let t = self.t(dt);
        let mut label = SegmentMode::Tracking;
        let u: (f64, f64);
        let mut next_phase: Option<Phase> = None;
        match &mut phase {
            Phase::Tracking { pending, ramp } => {
                // keep the tracker valid
                let mut tc = ctx.track_control(&tracker, &s, t);
                let drifted = match &tracker {
                    Tracker::Solution(tr) => crate::model::trajectory::sample(tr, t)
                        .map(|p| (p.position() - s.position()).norm() > drift_tol)
                        .unwrap_or(false),
                    Tracker::Course => false,
                };
                let settle = ramp.map_or(tracker_t0, |r| r.2.max(tracker_t0));
                if tc.is_none() || (drifted && t - settle >= 0.5) {
                    let expired = tc.is_none();
                    tracker = ctx.solve_tracker(&s, t);
                    tracker_t0 = t;
                    need_check = replay.is_none();
                    tc = ctx.track_control(&tracker, &s, t);
                    if smoothing && expired {
                        let un = tc.unwrap_or_else(|| ctx.course_control(&s, t));
                        *ramp = new_ramp(u_prev, un, t, &limits, dt);
                    }
                }
                let mut tc = tc.unwrap_or_else(|| ctx.course_control(&s, t));
                if let Some((from, start, end)) = *ramp {
                    if t < end - 1e-9 {
                        let span = (end - start).max(1e-9);
                        tc = smooth::blend(from, tc, smooth::mixing((t - start) / span));
                        label = SegmentMode::Blending;
                    } else {
                        *ramp = None;
                    }
                }
                if let Some(sched) = replay {
                    if pending.is_none() {
                        if let Some(&(t3, _, av)) = sched.get(next_replay) {
                            *pending = Some((replay_plan(av, t3, &s), 0.0, t3));
                        }
                    }
                } else if pending.is_none() && need_check {
                    need_check = false;
                    if events.len() < ctx.set.max_switches && !obstacles.is_empty() {
                        let path = ctx.predict_ramped(&tracker, &s, t, u_prev, *ramp);
                        if let Some((hit_idx, t_hit, j)) = first_buffer_entry(&path, obstacles) {
                            let window_from = smoothing.then_some(t);
                            let plan = ctx.plan_switch(&path, hit_idx, t_hit, j, window_from);
                            let tau_in = plan.tau_in;
                            let start = (plan.t3 - tau_in).max(t);
                            events.push(SwitchEvent {
                                obstacle: j,
                                plan,
                                t_detect: t,
                                t3: plan.t3,
                                tau_in: plan.t3 - start,
                                t_back: None,
                                tau_out: 0.0,
                                postponements: 0,
                            });
                            *pending = Some((plan, tau_in, start));
                        }
                    }
                }
                u = match pending {
                    Some((plan, _, start)) if t >= plan.t3 - 1e-9 => {
                        // first switch
                        let av = plan.avoider;
                        let ev = if replay.is_some() {
                            events.push(SwitchEvent {
                                obstacle: av.obstacle,
                                plan: *plan,
                                t_detect: t,
                                t3: t,
                                tau_in: 0.0,
                                t_back: None,
                                tau_out: 0.0,
                                postponements: 0,
                            });
                            next_replay += 1;
                            events.len() - 1
                        } else {
                            let e = events.len() - 1;
                            events[e].t3 = t;
                            events[e].tau_in = t - *start;
                            e
                        };
                        label = SegmentMode::Avoiding;
                        let ua = av.control(&s, t, &limits);
                        let due = plan.t3 + plan.delta;
                        let tau_estimate = resume_tau_estimate(ctx, plan, due, smoothing);
                        next_phase = Some(Phase::Avoiding {
                            event: ev,
                            resume: None,
                            due,
                            tau_estimate,
                        });
                        ua
                    }
                    Some((plan, _, start)) if smoothing && t >= *start => {
                        label = SegmentMode::Blending;
                        let av = plan.avoider;
                        let ua = av.control(&s, t, &limits);
                        let span = (plan.t3 - *start).max(1e-9);
                        smooth::blend(tc, ua, smooth::mixing((t - *start) / span))
                    }
                    _ => tc,
                };
            }
            Phase::Avoiding {
                event,
                resume,
                due,
                tau_estimate,
            } => {
                let ev = *event;
                let av = events[ev].plan.avoider;
                let ua = av.control(&s, t, &limits);
                let mut out = ua;
                label = SegmentMode::Avoiding;
                if let Some(sched) = replay {
                    let t_back = sched.get(ev).and_then(|e| e.1);
                    if t_back.is_some_and(|tb| t >= tb - 1e-9) {
                        events[ev].t_back = Some(t);
                        match sched.get(ev + 1).filter(|e| e.0 <= t + 1e-9) {
                            Some(&(_, _, avn)) => {
                                events.push(replay_event(avn, t, &s));
                                next_replay = ev + 2;
                                out = avn.control(&s, t, &limits);
                                next_phase = Some(Phase::Avoiding {
                                    event: ev + 1,
                                    resume: None,
                                    due: f64::INFINITY,
                                    tau_estimate: 0.0,
                                });
                            }
                            None => {
                                tracker = ctx.solve_tracker(&s, t);
                                tracker_t0 = t;
                                out = ctx
                                    .track_control(&tracker, &s, t)
                                    .unwrap_or_else(|| ctx.course_control(&s, t));
                                label = SegmentMode::Tracking;
                                next_phase = Some(Phase::Tracking {
                                    pending: None,
                                    ramp: None,
                                });
                            }
                        }
                    }
                } else {
                    if resume.is_none() && t >= *due - *tau_estimate - 1e-9 {
                        let cand = ctx.solve_tracker(&s, t);
                        let path = ctx.predict(&cand, &s, t);
                        let avoided: Vec<Obstacle> =
                            av.members.iter().map(|k| obstacles[k].clone()).collect();
                        let blocked = first_buffer_entry(&path, &avoided).is_some();
                        let plan_j = events[ev].plan;
                        let can_wait = *due + 0.1 <= plan_j.t3 + plan_j.delta_max
                            && avoider_stays_clear(ctx, &av, &s, t, REACTION_WINDOW / 3.0);
                        if blocked && can_wait {
                            *due += 0.1;
                            events[ev].postponements += 1;
                        } else {
                            // another buffer close ahead on the resumed path: hand over
                            // directly to avoiding it when its switch is due now
                            let mut handover = None;
                            if events.len() < ctx.set.max_switches {
                                if let Some((hi, th, k)) = first_buffer_entry(&path, obstacles) {
                                    if th - t <= REACTION_WINDOW {
                                        let window_from = smoothing.then_some(t);
                                        let plan = ctx.plan_switch(&path, hi, th, k, window_from);
                                        if plan.t3 - plan.tau_in <= t + dt + 1e-9 {
                                            handover = Some(plan);
                                        }
                                    }
                                }
                            }
                            match handover {
                                Some(plan) => {
                                    let ub = plan.avoider.control(&s, t, &limits);
                                    let tau = if smoothing {
                                        smooth::window(ub.0 - ua.0, ub.1 - ua.1, &limits, 2.0 * dt)
                                    } else {
                                        0.0
                                    };
                                    events[ev].tau_out = tau;
                                    *resume = Some((Next::Avoid(plan), t, t + tau));
                                }
                                None => {
                                    let uc = ctx
                                        .track_control(&cand, &s, t)
                                        .unwrap_or_else(|| ctx.course_control(&s, t));
                                    let tau = if smoothing {
                                        smooth::window(uc.0 - ua.0, uc.1 - ua.1, &limits, 2.0 * dt)
                                    } else {
                                        0.0
                                    };
                                    let t_switch = (t + tau).max(*due);
                                    events[ev].tau_out = t_switch - t;
                                    *resume = Some((Next::Track(cand), t, t_switch));
                                }
                            }
                        }
                    }
                    if let Some((next, start, t_switch)) = resume {
                        let u_next = match next {
                            Next::Track(c) => ctx
                                .track_control(c, &s, t)
                                .unwrap_or_else(|| ctx.course_control(&s, t)),
                            Next::Avoid(p) => p.avoider.control(&s, t, &limits),
                        };
                        if t >= *t_switch - 1e-9 {
                            events[ev].t_back = Some(t);
                            events[ev].tau_out = t - *start;
                            match next {
                                Next::Track(cand) => {
                                    // second switch: re-solve from the current state
                                    tracker = if *t_switch > *start + 1e-9 {
                                        ctx.solve_tracker(&s, t)
                                    } else {
                                        cand.clone()
                                    };
                                    tracker_t0 = t;
                                    need_check = true;
                                    let un = ctx
                                        .track_control(&tracker, &s, t)
                                        .unwrap_or_else(|| ctx.course_control(&s, t));
                                    // bumpless transfer from the blended control
                                    let ramp = new_ramp(u_next, un, t, &limits, dt);
                                    if ramp.is_some() {
                                        out = u_next;
                                        label = SegmentMode::Blending;
                                    } else {
                                        out = un;
                                        label = SegmentMode::Tracking;
                                    }
                                    next_phase = Some(Phase::Tracking {
                                        pending: None,
                                        ramp,
                                    });
                                }
                                Next::Avoid(plan) => {
                                    events.push(SwitchEvent {
                                        obstacle: plan.avoider.obstacle,
                                        plan: *plan,
                                        t_detect: *start,
                                        t3: t,
                                        tau_in: t - *start,
                                        t_back: None,
                                        tau_out: 0.0,
                                        postponements: 0,
                                    });
                                    out = u_next;
                                    let due = t + plan.delta;
                                    next_phase = Some(Phase::Avoiding {
                                        event: events.len() - 1,
                                        resume: None,
                                        due,
                                        tau_estimate: resume_tau_estimate(
                                            ctx, plan, due, smoothing,
                                        ),
                                    });
                                }
                            }
                        } else {
                            let span = (*t_switch - *start).max(1e-9);
                            out = smooth::blend(ua, u_next, smooth::mixing((t - *start) / span));
                            label = SegmentMode::Blending;
                        }
                    }
                }
                u = out;
            }
        }
        if let Some(np) = next_phase {
            phase = np;
        }
        let (v, w) = limits.clamp_with_rates(u.0, u.1, u_prev.0, u_prev.1, dt);
        s.v = v;
        s.omega = w;
        let next = exact_step(&s, v, w, dt);
        let rel = (v + target.speed()) * dt;
        let nsub = ((rel / SUBSAMPLE_STEP).ceil() as usize).clamp(1, 10_000);
        for k in 1..=nsub {
            let tau = dt * k as f64 / nsub as f64;
            let p = exact_step(&s, v, w, tau).position();
            if (target.position(t + tau) - p).norm() <= cr {
                captured = true;
                break;
            }
        }
        s = next;
        u_prev = (v, w);
        *self = Self {
            t_base: self.t_base,
            i: self.i + 1,
            s,
            u_prev,
            events,
            tracker,
            tracker_t0,
            need_check,
            phase,
            next_replay,
            captured,
        };
        Applied {
            v,
            omega: w,
            mode: label,
        }
    }
}

/// Position drift (m) from the tracking solution, or from the predicted path, beyond
/// which the tracking problem is re-solved: the capture radius, at least 2 cm.
pub fn drift_tolerance(capture_radius: f64) -> f64 {
    capture_radius.max(0.02)
}

/// Runs the controllers open-loop from `ctx`'s scene to the capture or the time limit
/// (the hard-switch replay of a schedule, for the smoothing figures).
fn run(ctx: &mut Ctx, replay: Option<&Schedule>) -> RunResult {
    let s0 = ctx.scene.pursuer;
    let mut m = Machine::start(ctx, &s0, 0.0);
    let mut traj = vec![TrajectoryPoint::from_state(0.0, &m.s)];
    traj[0].mode = Some(SegmentMode::Tracking);
    while !m.done(&ctx.set) {
        let t = m.t(ctx.set.dt);
        let a = m.step(ctx, replay);
        push_step(&mut traj, &a, t + ctx.set.dt, &m.s);
    }
    truncate_at_capture(
        &mut traj,
        &Aim::Target(ctx.target),
        ctx.scene.capture_radius,
    );
    RunResult {
        trajectory: traj,
        events: m.events,
    }
}

/// Appends a step to a ZOH trajectory: the applied control on its last point, the
/// state `s` reached at `t`.
fn push_step(traj: &mut Vec<TrajectoryPoint>, a: &Applied, t: f64, s: &State) {
    if let Some(last) = traj.last_mut() {
        last.v = a.v;
        last.omega = a.omega;
        last.mode = Some(a.mode);
    }
    let mut p = TrajectoryPoint::from_state(t, s);
    p.mode = Some(a.mode);
    traj.push(p);
}

/// Peak slew rates `(max |Δv|/dt, max |Δω|/dt)` of a ZOH trajectory.
pub fn peak_slew(traj: &[TrajectoryPoint]) -> (f64, f64) {
    let mut pv: f64 = 0.0;
    let mut pw: f64 = 0.0;
    for w in traj.windows(2) {
        let h = w[1].t - w[0].t;
        if h > 1e-9 && w.len() == 2 {
            pv = pv.max((w[1].v - w[0].v).abs() / h);
            pw = pw.max((w[1].omega - w[0].omega).abs() / h);
        }
    }
    // the last point repeats the held control; ignore it
    (pv, pw)
}

/// Peak slew rates `(max |Δv|/dt, max |Δω|/dt)` of a ZOH trajectory over the steps
/// that start inside one of the time `windows` `[a, b]` (s).
pub fn peak_slew_in(traj: &[TrajectoryPoint], windows: &[(f64, f64)]) -> (f64, f64) {
    let mut pv: f64 = 0.0;
    let mut pw: f64 = 0.0;
    for w in traj.windows(2) {
        let h = w[1].t - w[0].t;
        let inside = windows
            .iter()
            .any(|&(a, b)| w[0].t >= a - 1e-9 && w[0].t <= b + 1e-9);
        if h > 1e-9 && inside {
            pv = pv.max((w[1].v - w[0].v).abs() / h);
            pw = pw.max((w[1].omega - w[0].omega).abs() / h);
        }
    }
    (pv, pw)
}

/// Max and RMS position deviation between two trajectories at the first one's times
/// over their common time span (m).
pub fn path_deviation(a: &[TrajectoryPoint], b: &[TrajectoryPoint]) -> (f64, f64) {
    let end = match (a.last(), b.last()) {
        (Some(x), Some(y)) => x.t.min(y.t),
        _ => return (0.0, 0.0),
    };
    let mut max: f64 = 0.0;
    let mut sq = 0.0;
    let mut n = 0usize;
    for p in a.iter().filter(|p| p.t <= end + 1e-12) {
        if let Some(q) = crate::model::trajectory::sample(b, p.t) {
            let d = (p.position() - q.position()).norm();
            max = max.max(d);
            sq += d * d;
            n += 1;
        }
    }
    (max, if n > 0 { (sq / n as f64).sqrt() } else { 0.0 })
}

/// Plans `scene` with the decoupled controllers.
///
/// # Errors
/// [`ValidationError`] when the scene has neither target nor goal, or for options out
/// of range (named `options.<name>`).
pub fn plan(scene: &Scene) -> Result<PlanOutcome, ValidationError> {
    scene.require_target()?;
    let set = DecoupledSettings::from_scene(scene)?;
    let loop_settings = LoopSettings {
        update_period: scene
            .options
            .f64_in("update_period", DEFAULT_UPDATE_PERIOD, 0.01, 2.0)?,
        time_limit: set.time_limit,
        capture_radius: scene.capture_radius,
    };
    let mut replanner = DecoupledReplanner::new(scene)?
        .with_clock(wall_seconds)
        .with_solve_budget(MAX_SOLVES);
    let flown = closed_loop::run(scene, &mut replanner, &loop_settings, Some(&wall_seconds))?;
    let (mut ctx, mut events) = match replanner.into_run() {
        Some(run) => run,
        // captured at the start: no replan
        None => (Ctx::new(scene.clone(), Some(wall_seconds))?, Vec::new()),
    };
    ctx.max_solves = Some(MAX_SOLVES);
    // the tape may reach past where the flown run stopped
    let t_end = flown.trajectory.last().map_or(0.0, |p| p.t);
    events.retain(|e| e.t3 <= t_end + 1e-9);
    let replan_ms = flown.solve_ms();
    let warm_replans = flown.replans.iter().filter(|r| r.warm).count();
    let main = RunResult {
        trajectory: flown.trajectory,
        events,
    };
    let schedule: Vec<(f64, Option<f64>, Avoider)> = main
        .events
        .iter()
        .map(|e| (e.t3, e.t_back, e.plan.avoider))
        .collect();
    let hard = if set.smoothing && !schedule.is_empty() {
        Some(run(&mut ctx, Some(&schedule)))
    } else {
        None
    };
    let m = evaluate(
        &main.trajectory,
        &scene.aim,
        &scene.obstacles,
        scene.capture_radius,
    );
    let any_unavoidable = main.events.iter().any(|e| !e.plan.feasible);
    let status = if m.collisions > 0 {
        if any_unavoidable {
            "collision-unavoidable"
        } else {
            "collided"
        }
    } else if m.t_intercept.is_some() {
        "intercepted"
    } else {
        "timeout"
    };
    let (slew_v, slew_w) = peak_slew(&main.trajectory);
    // the switching windows [t_s − τ, t_s] (plus the step at t_s, where an unsmoothed
    // switch jumps)
    let mut windows = Vec::new();
    for e in &main.events {
        windows.push((e.t3 - e.tau_in, e.t3 + set.dt));
        if let Some(tb) = e.t_back {
            windows.push((tb - e.tau_out, tb + set.dt));
        }
    }
    let switch_slew = peak_slew_in(&main.trajectory, &windows);
    let (dev_max, dev_rms, hard_slew, hard_switch_slew) = match &hard {
        Some(h) => {
            let (a, b) = path_deviation(&main.trajectory, &h.trajectory);
            (
                a,
                b,
                Some(peak_slew(&h.trajectory)),
                Some(peak_slew_in(&h.trajectory, &windows)),
            )
        }
        None => (0.0, 0.0, None, None),
    };
    let path_len = m.path_length.max(1e-9);
    let events: Vec<Value> = main
        .events
        .iter()
        .map(|e| {
            json!({
                "obstacle": scene.obstacles[e.obstacle].label(e.obstacle),
                "side": e.plan.avoider.side_name(),
                "t_detect": e.t_detect,
                "t_hit": e.plan.t_hit,
                "lead": e.plan.lead,
                "t3": e.t3,
                "tau_in": e.tau_in,
                "delta": e.plan.delta,
                "delta_max": e.plan.delta_max,
                "t_switch_back_planned": e.plan.t3 + e.plan.delta,
                "t_switch_back": e.t_back,
                "delta_actual": e.t_back.map(|tb| tb - e.t3),
                "tau_out": e.tau_out,
                "postponements": e.postponements,
                "predicted_cost": if e.plan.cost.is_finite() { Value::from(e.plan.cost) } else { Value::Null },
                "predicted_min_buffer_clearance": if e.plan.min_clearance.is_finite() { Value::from(e.plan.min_clearance) } else { Value::Null },
                "feasible": e.plan.feasible,
                "candidates": e.plan.evaluations,
                "orbit_radius": e.plan.avoider.orbit_radius,
                "group": e.plan.avoider.members.iter().map(|k| scene.obstacles[k].label(k)).collect::<Vec<_>>(),
            })
        })
        .collect();
    let mut all_ms = ctx.solve_ms.clone();
    all_ms.extend_from_slice(&ctx.plan_ms);
    let (p50, max) = p50_max(&all_ms);
    let (a_lim, al_lim) = smooth::slew_limits(&scene.limits);
    let first = main.events.first();
    let solver = json!({
        "method": "decoupled tracking / anti-collision modes with computed switching and a quintic smoothing filter",
        "step": set.dt,
        "switches": main.events.len(),
        "events": events,
        "t3": first.map(|e| e.t3),
        "delta": first.map(|e| e.plan.delta),
        "t_switch_back": first.and_then(|e| e.t_back),
        "side": first.map(|e| e.plan.avoider.side_name()),
        "intercept_solves": ctx.solves,
        "replans": {
            "count": replan_ms.len(),
            "warm": warm_replans,
            "update_period": loop_settings.update_period,
            "replan_ms_p50": p50_max(&replan_ms).0,
            "replan_ms_max": p50_max(&replan_ms).1,
        },
        "tracking_fallbacks": ctx.fallbacks,
        "smoothing": {
            "enabled": set.smoothing,
            "mixing": "quintic smoothstep 10s^3 - 15s^4 + 6s^5 over [t_s - tau, t_s]",
            "tau_rule": "tau = (15/8) * max(|dv|/a, |domega|/alpha)",
            "slew_limits": {"a": a_lim, "alpha": al_lim,
                "a_default": scene.limits.a_max.is_none(), "alpha_default": scene.limits.alpha_max.is_none()},
            "max_deviation": dev_max,
            "rms_deviation": dev_rms,
            "max_deviation_percent_of_path": 100.0 * dev_max / path_len,
            "peak_slew_v": slew_v,
            "peak_slew_omega": slew_w,
            "unsmoothed_peak_slew_v": hard_slew.map(|h| h.0),
            "unsmoothed_peak_slew_omega": hard_slew.map(|h| h.1),
            "switch_windows": windows.iter().map(|w| [w.0, w.1]).collect::<Vec<_>>(),
            "switch_peak_slew_v": switch_slew.0,
            "switch_peak_slew_omega": switch_slew.1,
            "unsmoothed_switch_peak_slew_v": hard_switch_slew.map(|h| h.0),
            "unsmoothed_switch_peak_slew_omega": hard_switch_slew.map(|h| h.1),
        },
        "solve_ms_p50": p50,
        "solve_ms_max": max,
        "intercept_solve_ms": ctx.solve_ms,
        "switch_plan_ms": ctx.plan_ms,
    });
    let mut extra = Map::new();
    extra.insert("switches".into(), json!(main.events.len()));
    extra.insert(
        "tracking_error_rms".into(),
        json!(super::barrier::tracking_error_rms(
            &main.trajectory,
            &scene.aim
        )),
    );
    extra.insert("t3".into(), json!(first.map(|e| e.t3)));
    extra.insert("delta".into(), json!(first.map(|e| e.plan.delta)));
    extra.insert("smoothing_max_deviation".into(), json!(dev_max));
    extra.insert("smoothing_rms_deviation".into(), json!(dev_rms));
    extra.insert("peak_slew_v".into(), json!(slew_v));
    extra.insert("peak_slew_omega".into(), json!(slew_w));
    extra.insert("solve_ms_p50".into(), json!(p50));
    extra.insert("solve_ms_max".into(), json!(max));
    Ok(PlanOutcome {
        status: status.into(),
        trajectory: main.trajectory,
        iterations: ctx.solves,
        solver,
        extra_metrics: extra,
    })
}
