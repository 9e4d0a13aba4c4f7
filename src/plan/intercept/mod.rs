//! Optimal intercept of a moving target (chapter 3): free or fixed terminal time.
//!
//! The *intercept problem* is
//! `min over v(·), ω(·), T  ∫₀ᵀ [wt + wd‖p − p_tgt(t)‖² + wv(v² + ω²)] dt`
//! subject to the unicycle dynamics, `0 ≤ v ≤ v_max`, `|ω| ≤ ω_max`, the initial pose
//! and `p(T) = p_tgt(T)`; with a `horizon` the terminal time is fixed, `T = horizon`.
//! Units are SI (m, s, rad). Rate limits (`a_max`, `alpha_max`) are not part of the
//! problem (the thesis' formulation); the tracking controller handles them.
//!
//! Method ([`solve`]):
//! 1. [`bounds`]: the lower bound on `T` (a point at `v_max`), infeasibility
//!    (no meeting time; a horizon shorter than the bound) and the unboundedness rule.
//! 2. **Geometric seed** (tried first, on the coarse mesh): the cheapest turn-then-run
//!    guess (and the other turning direction's when competitive) with its adjoint
//!    costates, integrated backward from the terminal conditions, seeds the indirect
//!    shooting of step 4 directly; accepted when the shooting converges to an extremal
//!    no costlier than the guess (`solver.direct.seed`). Otherwise:
//! 3. [`direct`]: multiple shooting on exact arcs with zero-order-hold controls, solved
//!    by a trust-region Sℓ1QP SQP with clarabel, from several cold-start guesses ("turn
//!    in place toward the meeting point, then run", the short and the long way, at the
//!    earliest such time and at the time minimising the guess's own cost); the best
//!    feasible result wins. It runs first on a coarse mesh (`min(nodes, 12)`
//!    intervals), whose solution only seeds the polish; the full `nodes` mesh (and its
//!    refinement) runs only when that polish is not accepted (`solver.direct.coarse`),
//!    each of its starts from the coarse result of the same guess resampled onto it
//!    ([`direct::resample`]; the guess itself when the coarse level did not run it).
//!    On each mesh the starts get a first pass of 30 SQP iterations; when one is cut
//!    there, the cheapest near-feasible iterate is polished at once and kept when its
//!    extremal costs no more than it, otherwise the starts resume
//!    (`solver.direct.first_pass`).
//! 4. [`indirect`]: polish by multiple shooting on the Pontryagin conditions, started
//!    from the transcription's multipliers (`λ_k ≈ −y_{k−1}`); accepted only if it
//!    converges and agrees with the direct solution (T within 5 %, cost not worse by
//!    more than 2 %) or costs less than it, otherwise the direct solution is returned
//!    and `solver.polish` says why. Stiff cases (heading stiffness κT large) get about
//!    κT/4 segments (node guesses interpolated along the direct solution, at most 128)
//!    and a finer RK4 grid; their Newton systems are solved by banded LU ([`band`]).
//!    No polish is tried from a mesh too coarse for the stiffness (κT/N > 24: node
//!    guesses interpolated across a costate growth beyond `e^24` do not converge), so a
//!    stiff case goes from the coarse SQP straight to the full mesh.
//! 5. The answer's trajectory is a zero-order-hold rollout (exact arcs, `output_dt`
//!    steps) from `t = 0` to the intercept at `T`; its final error, the cost split and
//!    every residual are recomputed from it.
//!
//! **Unboundedness rule** (free time, `wt = 0`): the infimum is not attained when the
//! target does not run away. Reported as [`InterceptStatus::Unbounded`] without solving
//! when (a) the target is stationary (any solution for `T` can be slowed down, and
//! waiting at the target costs nothing, so the cost decreases strictly with `T`; for the
//! straight approach `J(T) = wv·k·D²·coth(kT)`), or (b) the target turns and `wd = 0`
//! (it revisits its circle, and the effort to reach a point of it in time `T` is
//! `O(1/T)`); otherwise after solving, when the optimal `T` sits on its upper cap
//! `t_max` (the cost still decreases there). With `wt > 0`, `T* ≤ J(feasible guess)/wt`
//! bounds the search.

mod band;
pub mod bounds;
pub mod cases;
pub mod direct;
pub mod indirect;
pub mod replan;
mod scaling;

pub use replan::InterceptReplanner;

/// Intervals of the coarse direct mesh that seeds the polish first (see [`solve`]).
const COARSE_NODES: usize = 12;

/// Heading stiffness κT per shooting segment aimed at in stiff cases (the costate
/// amplification of one segment stays near `e^STIFF_GROWTH`).
const STIFF_GROWTH: f64 = 4.0;

/// Most shooting segments of a stiff polish.
const MAX_SEGMENTS: usize = 128;

/// RK4 steps per unit of κT of any polish (κ·step ≤ 1/3: the costates grow like
/// `e^{κτ}`, and RK4 follows that growth to 3e-5 per step there), at most
/// `MAX_STIFF_STEPS` over the horizon; `shooting_steps` when that is more.
const STIFF_STEPS_PER_KAPPA_T: f64 = 3.0;
const MAX_STIFF_STEPS: usize = 4000;

/// Largest heading stiffness per direct mesh interval, κT/N, a polish is attempted at:
/// its node guesses between mesh nodes are interpolated, blind to a costate growth of
/// up to `e^(κT/N)` (seed 11 of the varied set: polishes accepted up to κT/N ≈ 19,
/// none converged from 32 up).
const MAX_KAPPA_H: f64 = 24.0;

/// SQP iterations per start of a cold level's first pass (see [`cold_level`]). With
/// exact sensitivities across saturation switches the polish converges from iterates
/// this early (`examples/intercept_percentiles`, seeds 11–13, the sum of the 102
/// cold times: 30 -> 15 iterations 9446 -> 7737 ms, alternated in one sitting; 10 /
/// 15 / 20 iterations 8876 / 7713 / 9011 ms in another; no polish or warm start lost
/// at 15, two more of each on seed 13).
const FIRST_PASS: usize = 15;

/// Largest constraint violation (scaled) of a first-pass iterate that is polished: the
/// polish needs no feasible seed, and its extremal meets the target exactly.
const FIRST_PASS_VIOLATION: f64 = 1e-4;

/// A second start (the other turning direction) is run after a converged one only when
/// its guess's cost is below this multiple of the converged cost.
const OTHER_WAY_RATIO: f64 = 1.5;

pub use bounds::{lower_bound, meeting_window, well_posed, WellPosedInput};

use super::{Budget, PlanOutcome, Scene, Weights};
use crate::error::{finite, in_range, positive, ValidationError};
use crate::evaluate::{truncate_at_capture, Aim};
use crate::model::trajectory::rollout;
use crate::model::unicycle::exact_step;
use crate::model::{Limits, State, TargetMotion, TrajectoryPoint, Vec2};
use crate::wire::{Cost, InterceptRequest, InterceptResponse, Point};
use scaling::Scaled;
use serde::Serialize;
use serde_json::{json, Value};

/// Solver settings, all bounded so that every solve terminates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct InterceptSettings {
    /// Transcription intervals, in `[8, 200]` (default 40).
    pub nodes: usize,
    /// Most SQP iterations per initial guess, in `[1, 1000]` (default 80).
    pub max_iterations: usize,
    /// Most Newton iterations of the indirect polish, in `[0, 500]` (default 40).
    pub max_shooting_iterations: usize,
    /// RK4 steps of the indirect integration over the horizon, in `[100, 100000]`
    /// (default 150; the saturation switches are located exactly within a step, stiff
    /// extremals get at least `3κT`, and the answer's controls are read from the grid
    /// by cubic Hermite interpolation, see `zoh_from_samples`).
    pub shooting_steps: usize,
    /// Tolerance on the transcription's constraint violation, scaled by the initial
    /// range (default 1e-8).
    pub tolerance: f64,
    /// Largest terminal time considered (s), `(0, 1e5]` (default 600).
    pub t_max: f64,
    /// ZOH step of the returned trajectory (s), `[1e-3, 1]` (default 0.02).
    pub output_dt: f64,
    /// Capture radius (m) the returned trajectory must reach at `T` (default 0.05).
    pub capture_radius: f64,
    /// Whether to polish the direct solution by indirect shooting (default true).
    pub polish: bool,
    /// Most initial guesses tried, in `[1, 6]` (default 4).
    pub starts: usize,
    /// Mesh refinement factor applied to the direct solution when the indirect polish
    /// is not accepted (re-solved on `refine × nodes` intervals, at most 200), in
    /// `[1, 4]`; 1 disables it (default 3).
    pub refine: usize,
    /// Whether a cold solve first tries the shooting polish from the geometric
    /// (turn-then-run) seed, skipping the direct SQP when it is accepted (default true).
    pub seed: bool,
}

impl Default for InterceptSettings {
    fn default() -> Self {
        Self {
            nodes: 40,
            max_iterations: 80,
            max_shooting_iterations: 40,
            shooting_steps: 150,
            tolerance: 1e-8,
            t_max: 600.0,
            output_dt: 0.02,
            capture_radius: super::DEFAULT_CAPTURE_RADIUS,
            polish: true,
            starts: 4,
            refine: 3,
            seed: true,
        }
    }
}

impl InterceptSettings {
    /// Checks every setting is in range.
    ///
    /// # Errors
    /// [`ValidationError`] naming `options.<setting>`.
    pub fn validate(&self) -> Result<(), ValidationError> {
        let whole = |name: &str, v: usize, lo: usize, hi: usize| {
            if (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(ValidationError::new(
                    format!("options.{name}"),
                    format!("must be a whole number in [{lo}, {hi}]"),
                ))
            }
        };
        whole("nodes", self.nodes, 8, 200)?;
        whole("max_iterations", self.max_iterations, 1, 1000)?;
        whole(
            "max_shooting_iterations",
            self.max_shooting_iterations,
            0,
            500,
        )?;
        whole("shooting_steps", self.shooting_steps, 100, 100_000)?;
        whole("starts", self.starts, 1, 6)?;
        whole("refine", self.refine, 1, 4)?;
        in_range("options.tolerance", self.tolerance, 1e-14, 1e-3)?;
        in_range("options.t_max", self.t_max, 1e-6, 1e5)?;
        in_range("options.output_dt", self.output_dt, 1e-3, 1.0)?;
        in_range("options.capture_radius", self.capture_radius, 1e-6, 100.0)?;
        Ok(())
    }

    /// Reads the settings from request options (defaults for absent ones).
    ///
    /// # Errors
    /// [`ValidationError`] naming `options.<setting>`.
    pub fn from_options(o: &super::Options) -> Result<Self, ValidationError> {
        let d = Self::default();
        let s = Self {
            nodes: o.usize_in("nodes", d.nodes, 8, 200)?,
            max_iterations: o.usize_in("max_iterations", d.max_iterations, 1, 1000)?,
            max_shooting_iterations: o.usize_in(
                "max_shooting_iterations",
                d.max_shooting_iterations,
                0,
                500,
            )?,
            shooting_steps: o.usize_in("shooting_steps", d.shooting_steps, 100, 100_000)?,
            tolerance: o.f64_in("tolerance", d.tolerance, 1e-14, 1e-3)?,
            t_max: o.f64_in("t_max", d.t_max, 1e-6, 1e5)?,
            output_dt: o.f64_in("output_dt", d.output_dt, 1e-3, 1.0)?,
            capture_radius: o.f64_in("capture_radius", d.capture_radius, 1e-6, 100.0)?,
            polish: o.bool_or("polish", d.polish)?,
            starts: o.usize_in("starts", d.starts, 1, 6)?,
            refine: o.usize_in("refine", d.refine, 1, 4)?,
            seed: o.bool_or("seed", d.seed)?,
        };
        s.validate()?;
        Ok(s)
    }
}

/// A validated intercept problem.
#[derive(Debug, Clone, PartialEq)]
pub struct InterceptProblem {
    pub pursuer: State,
    pub limits: Limits,
    pub target: TargetMotion,
    pub weights: Weights,
    /// Fixed terminal time (s); `None` for free terminal time.
    pub horizon: Option<f64>,
    pub settings: InterceptSettings,
}

impl InterceptProblem {
    /// A free-time problem with default settings.
    pub fn new(pursuer: State, limits: Limits, target: TargetMotion, weights: Weights) -> Self {
        Self {
            pursuer,
            limits,
            target,
            weights,
            horizon: None,
            settings: InterceptSettings::default(),
        }
    }

    /// Checks the problem.
    ///
    /// # Errors
    /// [`ValidationError`] naming the field (`pursuer.x`, `limits.v_max`, `target.vx`,
    /// `weights.wd`, `horizon`, `options.nodes`, …).
    pub fn validate(&self) -> Result<(), ValidationError> {
        self.pursuer.validate().map_err(|e| e.within("pursuer"))?;
        self.limits.validate().map_err(|e| e.within("limits"))?;
        self.target.validate().map_err(|e| e.within("target"))?;
        for (name, w) in [
            ("wt", self.weights.wt),
            ("wd", self.weights.wd),
            ("wv", self.weights.wv),
            ("wb", self.weights.wb),
        ] {
            crate::error::non_negative(&format!("weights.{name}"), w)?;
        }
        if let Some(h) = self.horizon {
            positive("horizon", h)?;
            if h > 1e5 {
                return Err(ValidationError::new("horizon", "must be at most 1e5 s"));
            }
        }
        self.settings.validate()
    }
}

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum InterceptStatus {
    /// Optimality conditions met within tolerance (direct converged; polished when
    /// `solver.polish.accepted`).
    Solved,
    /// No admissible control meets the target (in the horizon).
    Infeasible,
    /// The infimum is only approached as `T → ∞` (see the module doc).
    Unbounded,
    /// Iteration limits reached; the best feasible iterate is returned.
    MaxIterations,
}

impl InterceptStatus {
    /// The wire word.
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::Solved => "solved",
            Self::Infeasible => "infeasible",
            Self::Unbounded => "unbounded",
            Self::MaxIterations => "max_iterations",
        }
    }
}

/// Residuals of the optimality conditions and of the returned trajectory, physical
/// units (m, s, cost units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct Residuals {
    /// `‖p(T) − p_tgt(T)‖` of the solution the trajectory comes from (m).
    pub boundary: f64,
    /// `|λθ(T)|` of the indirect solution (cost per rad).
    pub lambda_theta_t: Option<f64>,
    /// `|H(T) − λ_p(T)·ṗ_tgt(T)|` (free time; cost per second).
    pub transversality: Option<f64>,
    /// Largest `|H(t) − H(0) − ∫₀ᵗ ∂H/∂s ds|` along the indirect path (cost per second);
    /// for a stationary target `H` itself is constant.
    pub hamiltonian_variation: Option<f64>,
    /// `|T_direct − T_indirect|` (s).
    pub direct_indirect_t: Option<f64>,
    /// `|J_direct − J_indirect| / J_indirect`.
    pub direct_indirect_cost: Option<f64>,
    /// Largest dynamics / terminal defect of the transcription (m or rad).
    pub dynamics: f64,
    /// Distance to the target at `T` of the returned ZOH trajectory (m).
    pub trajectory_final_error: f64,
}

/// The result of [`solve`].
#[derive(Debug, Clone, PartialEq)]
pub struct InterceptSolution {
    pub status: InterceptStatus,
    pub feasible: bool,
    pub reason: Option<String>,
    /// Optimal terminal time (s).
    pub t_intercept: Option<f64>,
    pub intercept_point: Option<Vec2>,
    pub lower_bound: Option<f64>,
    /// The cost split, recomputed from the returned trajectory.
    pub cost: Cost,
    /// ZOH trajectory from `t = 0` to the intercept at `T`.
    pub trajectory: Vec<TrajectoryPoint>,
    pub residuals: Residuals,
    pub solver: Value,
    pub well_posed: Value,
}

/// The cost split of a ZOH trajectory against `target` (exact arcs, Simpson's rule
/// with the exact arc midpoint on each segment).
pub fn trajectory_cost(traj: &[TrajectoryPoint], target: &TargetMotion, w: &Weights) -> Cost {
    let mut c = Cost::default();
    let (Some(first), Some(last)) = (traj.first(), traj.last()) else {
        return c;
    };
    c.time = w.wt * (last.t - first.t);
    let d2 = |p: Vec2, t: f64| (p - target.position(t)).norm_squared();
    for s in traj.windows(2) {
        let (a, b) = (&s[0], &s[1]);
        let dt = b.t - a.t;
        if dt <= 0.0 {
            continue;
        }
        c.effort += w.wv * (a.v * a.v + a.omega * a.omega) * dt;
        let m = exact_step(&a.state(), a.v, a.omega, 0.5 * dt);
        c.tracking += w.wd
            * dt
            * (d2(a.position(), a.t)
                + 4.0 * d2(m.position(), a.t + 0.5 * dt)
                + d2(b.position(), b.t))
            / 6.0;
    }
    c.total = c.time + c.tracking + c.effort;
    c
}

/// Shooting segments for `n` transcription intervals (segment starts on direct nodes,
/// so the count divides `n`): about `n/2`, but never fewer than `⌈κT/8⌉` (`kappa_t` =
/// κT, the heading stiffness over the horizon), which keeps the costate amplification
/// of one segment below `e⁸`. The stiffness floor is rounded *up* to a divisor of `n`
/// (fewer segments than it asks would break that guarantee), the `n/2` preference down.
fn shooting_segments(n: usize, kappa_t: f64) -> usize {
    let n = n.max(1);
    let need = if kappa_t.is_finite() && kappa_t > 0.0 {
        ((kappa_t / 8.0).ceil().min(n as f64) as usize).max(1)
    } else {
        // No stiffness estimate (κT = ∞ only without a turn weight, where the
        // shooting polish does not run): no floor.
        1
    };
    let pref = (n / 2).max(1);
    (need..=pref)
        .rev()
        .find(|m| n % m == 0)
        .or_else(|| (need..=n).find(|m| n % m == 0))
        .unwrap_or(n)
}

/// Zero-order-hold controls (physical units) for `n_out` equal intervals from the
/// shooting's samples of the continuous optimum (its integration grid and the
/// saturation switches between grid points): the heading change and the arc length
/// over each interval are matched, so neither heading nor along-track position drifts.
/// Both are read at the intervals' knots by cubic Hermite interpolation between
/// samples, from their values there (the integrated heading and path length `∫v`,
/// [`indirect::Aug`]) and their rates (the optimal `ω*`, `v*`): fourth order in the
/// grid step, the controls being smooth between consecutive samples, where linear
/// interpolation and a trapezoidal path length were second order and dominated the
/// answer's cost error on coarse grids.
fn zoh_from_samples(
    sc: &Scaled,
    samples: &[(f64, indirect::Aug)],
    n_out: usize,
    lim: &Limits,
) -> Vec<(f64, f64)> {
    let k = samples.len();
    if k < 2 {
        return vec![(0.0, 0.0); n_out];
    }
    // (ω*, v*) at each sample: the rates of θ and of the path length.
    let rates: Vec<(f64, f64)> = samples
        .iter()
        .map(|(_, z)| {
            let (v, w) = indirect::controls(sc, z);
            (w, v)
        })
        .collect();
    let t_end = samples[k - 1].0;
    let at = |t: f64| -> (f64, f64) {
        let t = t.clamp(samples[0].0, t_end);
        let i = samples.partition_point(|(ts, _)| *ts <= t).clamp(1, k - 1) - 1;
        let (ta, za) = &samples[i];
        let (tb, zb) = &samples[i + 1];
        let h = tb - ta;
        let a = if h > 0.0 { (t - ta) / h } else { 0.0 };
        let (a2, a3) = (a * a, a * a * a);
        let (h00, h10, h01, h11) = (
            2.0 * a3 - 3.0 * a2 + 1.0,
            a3 - 2.0 * a2 + a,
            3.0 * a2 - 2.0 * a3,
            a3 - a2,
        );
        let hermite =
            |y0: f64, d0: f64, y1: f64, d1: f64| h00 * y0 + h10 * h * d0 + h01 * y1 + h11 * h * d1;
        let ((wa, va), (wb, vb)) = (rates[i], rates[i + 1]);
        (hermite(za[2], wa, zb[2], wb), hermite(za[9], va, zb[9], vb))
    };
    let dt = t_end / n_out as f64;
    (0..n_out)
        .map(|i| {
            let (th0, s0) = at(i as f64 * dt);
            let (th1, s1) = at((i + 1) as f64 * dt);
            // scaled: v in v_max units per scaled time; ω per scaled time.
            let v = (s1 - s0) / dt * lim.v_max;
            let w = (th1 - th0) / (dt * sc.t0);
            lim.clamp(v, w)
        })
        .collect()
}

fn infeasible(
    status: InterceptStatus,
    reason: String,
    lb: Option<f64>,
    start: &State,
    extra: Value,
) -> InterceptSolution {
    InterceptSolution {
        status,
        feasible: false,
        reason: Some(reason),
        t_intercept: None,
        intercept_point: None,
        lower_bound: lb,
        cost: Cost::default(),
        trajectory: vec![TrajectoryPoint::from_state(0.0, start)],
        residuals: Residuals::default(),
        solver: extra,
        well_posed: json!({"bound": "bailey_shampine_waltman", "holds": false, "value": null, "note": "no solution to check"}),
    }
}

/// A polished solution's continuous extremal in physical units: the warm state a
/// replanner carries to the next solve.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Extremal {
    /// Terminal time (s).
    pub t: f64,
    /// Shooting segments a warm replan of it uses (those it was solved with, or for a
    /// geometric seed's extremal those a direct solution's polish would use).
    pub segments: usize,
    /// RK4 steps over the horizon it was solved with.
    pub steps: usize,
    /// `(t, [x, y, θ, λx, λy, λθ])` on the integration grid and at its saturation
    /// switches: position (m), heading (rad), `λ_p` (cost per metre), `λθ` (cost per
    /// radian).
    pub samples: Vec<(f64, [f64; 6])>,
}

impl Extremal {
    fn from_shooting(sc: &Scaled, sr: &indirect::ShootResult) -> Self {
        let lp = sc.j0 / sc.l0;
        Self {
            t: sr.t * sc.t0,
            segments: sr.nodes.len(),
            steps: sr.steps,
            samples: sr
                .samples
                .iter()
                .map(|(t, z)| {
                    (
                        t * sc.t0,
                        [
                            sc.origin.x + z[0] * sc.l0,
                            sc.origin.y + z[1] * sc.l0,
                            z[2],
                            z[3] * lp,
                            z[4] * lp,
                            z[5] * sc.j0,
                        ],
                    )
                })
                .collect(),
        }
    }

    /// The state–costate at `t` (s), linearly interpolated, clamped to `[0, T]`.
    pub fn at(&self, t: f64) -> [f64; 6] {
        let s = &self.samples;
        let Some(last) = s.last() else {
            return [0.0; 6];
        };
        let i = s.partition_point(|(ts, _)| *ts <= t);
        if i == 0 {
            return s[0].1;
        }
        if i >= s.len() {
            return last.1;
        }
        let ((ta, za), (tb, zb)) = (&s[i - 1], &s[i]);
        let a = if tb > ta { (t - ta) / (tb - ta) } else { 0.0 };
        std::array::from_fn(|k| za[k] + a * (zb[k] - za[k]))
    }
}

/// A warm start: the previous solve's extremal, `shift` seconds later.
#[derive(Debug, Clone, Copy)]
pub(crate) struct WarmStart<'a> {
    pub extremal: &'a Extremal,
    /// Time since the previous solve's `t = 0` (s).
    pub shift: f64,
}

/// The `solver.polish` report of an indirect solution.
fn polish_report(sc: &Scaled, sr: &indirect::ShootResult, extra: Value) -> Value {
    let l0 = sr.nodes[0];
    let mut v = json!({
        "attempted": true, "iterations": sr.iterations, "segments": sr.nodes.len(), "steps": sr.steps,
        "t": sr.t * sc.t0, "cost": sr.cost * sc.j0, "residual_norm_scaled": sr.residual_norm,
        "continuity": sr.continuity * sc.l0,
        "jacobian_min_singular_value": sr.jacobian_min_singular, "jacobian_condition": sr.jacobian_condition,
        "lambda0": [l0[3] * sc.j0 / sc.l0, l0[4] * sc.j0 / sc.l0, l0[5] * sc.j0],
    });
    if let (Value::Object(m), Value::Object(e)) = (&mut v, extra) {
        m.extend(e);
    }
    v
}

/// Solves the intercept problem.
///
/// Method: see the module doc. A cold solve: one direct start from the cheapest
/// turn-then-run guess (another for the other turning direction only when competitive,
/// more when none converges) on the coarse mesh, then the indirect polish; the full
/// mesh, its polish and refinement when the coarse polish is not accepted.
///
/// # Errors
/// [`ValidationError`] for non-finite input or out-of-range settings; infeasible and
/// unbounded problems are answers ([`InterceptStatus`]), not errors.
pub fn solve(problem: &InterceptProblem) -> Result<InterceptSolution, ValidationError> {
    solve_within(problem, &Budget::default())
}

/// [`solve`] within `budget`: at most `budget.max_points` trajectory points, and the
/// solve stops early (answering what it has) once `budget.cancel` is raised.
///
/// # Errors
/// As [`solve`].
pub fn solve_within(
    problem: &InterceptProblem,
    budget: &Budget,
) -> Result<InterceptSolution, ValidationError> {
    let mut extremal = None;
    solve_inner(problem, None, &mut extremal, budget)
}

/// [`solve`], warm-started from `warm` when given: the previous extremal shifted in
/// time seeds the indirect shooting directly (no direct transcription); when that
/// Newton solve does not converge to an admissible extremal near the predicted `T`
/// (within 5 %; farther, one that passes [`far_warm_check`]), the cold solve runs. Returns the extremal of a polished answer (the next warm
/// state). Within `budget`, as [`solve_within`].
///
/// # Errors
/// As [`solve`].
pub(crate) fn solve_warm(
    problem: &InterceptProblem,
    warm: Option<WarmStart<'_>>,
    budget: &Budget,
) -> Result<(InterceptSolution, Option<Extremal>), ValidationError> {
    let mut extremal = None;
    let s = solve_inner(problem, warm, &mut extremal, budget)?;
    Ok((s, extremal))
}

fn solve_inner(
    problem: &InterceptProblem,
    warm: Option<WarmStart<'_>>,
    extremal_out: &mut Option<Extremal>,
    budget: &Budget,
) -> Result<InterceptSolution, ValidationError> {
    problem.validate()?;
    let set = problem.settings;
    let lim = problem.limits;
    let tg = problem.target;
    let start = State {
        v: 0.0,
        omega: 0.0,
        ..problem.pursuer
    };
    let p0 = start.position();
    let lb = lower_bound(p0, lim.v_max, &tg);
    let mut w = problem.weights;
    let dist0 = (tg.position(0.0) - p0).norm();
    let base = json!({"method": "multiple-shooting SQP (clarabel) + indirect shooting"});

    let Some(lbv) = lb else {
        return Ok(infeasible(
            InterceptStatus::Infeasible,
            format!(
                "the target (speed {:.3} m/s) is at least as fast as v_max = {:.3} m/s and moves away: no meeting time exists",
                tg.speed(),
                lim.v_max
            ),
            None,
            &start,
            base,
        ));
    };
    let t_cap = problem.horizon.unwrap_or(set.t_max);
    if lbv > t_cap * (1.0 + 1e-12) {
        let why = match problem.horizon {
            Some(h) => format!(
                "horizon {h:.4} s is shorter than the lower bound {lbv:.4} s (earliest meeting at v_max)"
            ),
            None => format!(
                "the earliest possible meeting ({lbv:.4} s) is later than t_max = {:.4} s",
                set.t_max
            ),
        };
        return Ok(infeasible(
            InterceptStatus::Infeasible,
            why,
            lb,
            &start,
            base,
        ));
    }
    let free = problem.horizon.is_none();
    let all_zero = w.wt == 0.0 && w.wd == 0.0 && w.wv == 0.0;
    if free && w.wt == 0.0 && !all_zero {
        if tg.speed() == 0.0 && dist0 > 0.0 {
            return Ok(infeasible(
                InterceptStatus::Unbounded,
                "wt = 0 with a stationary target: the cost decreases strictly as T grows (wait-and-creep), the infimum is only approached as T → ∞".into(),
                lb,
                &start,
                json!({"method": "analytic rule", "rule": "wt = 0, stationary target"}),
            ));
        }
        if tg.turn_rate.abs() >= 1e-9 && w.wd == 0.0 && dist0 > 0.0 {
            return Ok(infeasible(
                InterceptStatus::Unbounded,
                "wt = 0 and wd = 0 with a turning target: the target revisits its circle and the effort to meet it there decays like 1/T, the infimum is only approached as T → ∞".into(),
                lb,
                &start,
                json!({"method": "analytic rule", "rule": "wt = 0, wd = 0, turning target"}),
            ));
        }
    }
    let mut notes: Vec<String> = Vec::new();
    if all_zero {
        notes.push("all weights are zero: every intercept is optimal (cost 0); the minimum-time one is returned".into());
        w.wt = 1.0;
    }
    if dist0 == 0.0 && free {
        // Already on the target: T = 0 is optimal (all running costs are ≥ 0).
        let traj = vec![TrajectoryPoint::from_state(0.0, &start)];
        return Ok(InterceptSolution {
            status: InterceptStatus::Solved,
            feasible: true,
            reason: None,
            t_intercept: Some(0.0),
            intercept_point: Some(p0),
            lower_bound: lb,
            cost: Cost::default(),
            trajectory: traj,
            residuals: Residuals::default(),
            solver: json!({"method": "trivial", "note": "the pursuer starts on the target"}),
            well_posed: json!({"bound": "bailey_shampine_waltman", "holds": true, "value": 0.0, "horizon": 0.0}),
        });
    }

    let l0 = dist0
        .max(lim.v_max * lbv)
        .max(0.1 * lim.v_max * problem.horizon.unwrap_or(0.0))
        .max(1e-3);
    let sc = Scaled::new(p0, start.theta, lim.v_max, lim.omega_max, &tg, &w, l0);
    let n = set.nodes;
    let dset = direct::DirectSettings {
        max_iterations: set.max_iterations,
        tolerance: set.tolerance,
        initial_radius: None,
        cancel: budget.cancel.clone(),
    };
    let to_s = |t: f64| t / sc.t0;
    let lb_s = to_s(lbv);

    // Time bounds and initial guesses.
    let mut hi_s = to_s(set.t_max);
    if tg.turn_rate.abs() < 1e-9 {
        if let Some((_, t2)) = meeting_window(p0, lim.v_max, &tg) {
            if t2.is_finite() {
                hi_s = hi_s.min(to_s(t2));
            }
        }
    }
    let cc = ColdCtx {
        problem,
        sc,
        start,
        lbv,
        lb_s,
        hi_s,
        w,
        dset,
        budget,
    };
    // Warm start: straight to the indirect polish from the shifted extremal.
    let mut warm_json = Value::Null;
    if let Some(ws) = warm {
        // Free time: a replan at or past the previous extremal's end has nothing left
        // of it to start from (its shifted nodes would be extrapolated past its end):
        // in a fleet run (`pursuit bench fleet`, 100 vehicles) such warm starts
        // converged in 53 of 590 replans, the other 537 paid a failed Newton before
        // their cold solve.
        let ended = problem.horizon.is_none() && ws.extremal.t - ws.shift <= 0.0;
        if ended {
            warm_json = json!({"attempted": false, "why": "the previous extremal ended before this replan (predicted T ≤ 0)",
                               "shift": ws.shift, "t_predicted": ws.extremal.t - ws.shift});
        } else if set.polish && w.wv > 0.0 && set.max_shooting_iterations > 0 {
            let ex = ws.extremal;
            let t_pred = problem.horizon.unwrap_or(ex.t - ws.shift);
            let t_s = to_s(t_pred).max(lb_s);
            let m = ex.segments.max(1);
            // Headings continue the previous extremal's, unwrapped onto the estimate.
            let offset = {
                let th = ex.at(ws.shift)[2];
                ((start.theta - th) / std::f64::consts::TAU).round() * std::f64::consts::TAU
            };
            let lp = sc.l0 / sc.j0;
            let nodes: Vec<[f64; 6]> = (0..m)
                .map(|j| {
                    let z = ex.at(ws.shift + j as f64 * t_s * sc.t0 / m as f64);
                    [
                        (z[0] - p0.x) / sc.l0,
                        (z[1] - p0.y) / sc.l0,
                        z[2] + offset,
                        z[3] * lp,
                        z[4] * lp,
                        z[5] / sc.j0,
                    ]
                })
                .collect();
            let sset = indirect::ShootSettings {
                steps: set.shooting_steps.max(ex.steps),
                segments: m,
                max_iterations: set.max_shooting_iterations,
                tolerance: 1e-9,
                cancel: budget.cancel.clone(),
                conditioning: false,
            };
            let sr = indirect::solve(&sc, &nodes, t_s, !free, lb_s * (1.0 - 1e-9), &sset);
            let in_bounds = sr.t >= lb_s * (1.0 - 1e-9) && (!free || sr.t <= hi_s);
            let near = (sr.t - t_s).abs() <= 0.05 * t_s + 1e-9;
            // Far from the prediction (the vehicle braked or was held up, or a new
            // intercept after a capture): held to a cold geometric seed's standard.
            let far = (sr.converged && in_bounds && !near && !(free && w.wt == 0.0))
                .then(|| far_warm_check(&cc, &sr));
            let accepted = sr.converged && in_bounds && (near || far.as_ref().is_some_and(|f| f.0));
            warm_json = json!({
                "attempted": true, "accepted": accepted, "shift": ws.shift, "t_predicted": t_pred,
                "t": sr.t * sc.t0, "cost": sr.cost * sc.j0,
                "iterations": sr.iterations, "residual_norm_scaled": sr.residual_norm,
            });
            if let (Some((_, report)), Value::Object(m)) = (far, &mut warm_json) {
                m.insert("far_from_prediction".into(), report);
            }
            if accepted {
                let polish_json = polish_report(
                    &sc,
                    &sr,
                    json!({"accepted": true, "why": "accepted", "initial_costates": "previous extremal, shifted"}),
                );
                let ctx = Ctx {
                    problem,
                    sc,
                    start,
                    lb,
                    w,
                    all_zero,
                    notes,
                    max_points: budget.max_points,
                    well_posed: false,
                };
                let (sol, ext) = finish(
                    ctx,
                    None,
                    json!({"skipped": "warm start"}),
                    Some(sr),
                    polish_json,
                    Value::Null,
                    warm_json,
                );
                *extremal_out = ext;
                return Ok(sol);
            }
        } else {
            warm_json =
                json!({"attempted": false, "why": "no indirect polish (polish off or wv = 0)"});
        }
    }
    // A coarse mesh first: its direct solution only seeds the polish (the answer is
    // then the continuous extremal); the full mesh runs when that polish is not
    // accepted.
    let coarse_n = COARSE_NODES.min(n);
    let mut coarse_json = Value::Null;
    let mut iterations_before = 0;
    let mut accepted_level = None;
    let mut seed_tried = false;
    let mut coarse_runs = Vec::new();
    if coarse_n < n && set.polish && w.wv > 0.0 && set.max_shooting_iterations > 0 {
        let mut l = cold_level(&cc, coarse_n, true, &[]);
        seed_tried = true;
        if l.polished.is_some() {
            accepted_level = Some(l);
        } else {
            coarse_runs = std::mem::take(&mut l.runs);
            iterations_before = l.iterations;
            coarse_json = json!({
                "nodes": coarse_n, "iterations": l.iterations, "accepted": false,
                "starts": l.starts_json, "polish": l.polish_json, "seed": l.seed_json,
                "first_pass": l.first_pass,
            });
        }
    }
    let Level {
        n,
        tb,
        starts_json,
        skipped,
        best,
        iterations,
        polished,
        polish_json,
        seed_json,
        warm_segments,
        first_pass,
        ..
    } = accepted_level.unwrap_or_else(|| cold_level(&cc, n, !seed_tried, &coarse_runs));
    let iterations_direct = iterations_before + iterations;
    let feas_tol = 1e-6_f64.max(set.tolerance * 10.0);
    if best.is_none() && polished.is_some() {
        // The geometric seed's extremal was accepted: no direct solve ran.
        let ctx = Ctx {
            problem,
            sc,
            start,
            lb,
            w,
            all_zero,
            notes,
            max_points: budget.max_points,
            well_posed: true,
        };
        let (sol, ext) = finish(
            ctx,
            None,
            json!({"skipped": "geometric seed accepted", "seed": seed_json, "iterations": 0}),
            polished,
            polish_json,
            Value::Null,
            warm_json,
        );
        *extremal_out = ext.map(|mut e| {
            e.segments = warm_segments.unwrap_or(e.segments);
            e
        });
        return Ok(sol);
    }
    let Some((mut best, best_label)) = best else {
        let reason = match problem.horizon {
            Some(h) => format!(
                "no admissible control found that meets the target at T = {h:.4} s (lower bound {lbv:.4} s; turning to face the meeting point takes time the horizon does not leave)"
            ),
            None => "no admissible control found that meets the target (it passes by faster than the pursuer can turn and run)".to_string(),
        };
        return Ok(infeasible(
            InterceptStatus::Infeasible,
            reason,
            lb,
            &start,
            json!({"method": "multiple-shooting SQP (clarabel) + indirect shooting", "starts": starts_json}),
        ));
    };
    if free && w.wt == 0.0 && best.t_at_upper {
        return Ok(infeasible(
            InterceptStatus::Unbounded,
            format!(
                "wt = 0: the optimal T reached its cap t_max = {:.1} s with the cost still decreasing; the infimum is only approached as T → ∞",
                set.t_max
            ),
            lb,
            &start,
            json!({"method": "multiple-shooting SQP (clarabel)", "starts": starts_json}),
        ));
    }

    // Mesh refinement of the direct solution when it is the answer.
    let mut refine_json = Value::Null;
    if polished.is_none() && set.refine > 1 {
        let factor = set.refine.min(200 / n).max(1);
        if factor > 1 {
            let g = direct::refine_guess(&best, factor);
            // Costates on the fine mesh: linear interpolation of the coarse ones.
            let warm: Vec<[f64; 3]> = (0..=n * factor)
                .map(|j| {
                    let (k, a) = (j / factor, (j % factor) as f64 / factor as f64);
                    let c0 = best.costates[k.min(n)];
                    let c1 = best.costates[(k + 1).min(n)];
                    [0, 1, 2].map(|i| c0[i] * (1.0 - a) + c1[i] * a)
                })
                .collect();
            let r = direct::solve(&sc, &g, tb, &cc.dset, Some(&warm));
            let accepted = r.violation <= feas_tol && r.cost <= best.cost + 1e-9 * best.cost.abs();
            refine_json = json!({
                "nodes": n * factor, "iterations": r.iterations, "converged": r.converged,
                "t": r.t * sc.t0, "cost": r.cost * sc.j0, "accepted": accepted,
            });
            if accepted {
                best = r;
            }
        }
    }
    let direct_json = json!({
        "best_start": best_label, "t": best.t * sc.t0, "cost": best.cost * sc.j0,
        "violation": best.violation * sc.l0, "iterations": iterations_direct,
        "converged": best.converged, "starts": starts_json, "skipped_starts": skipped,
        "nodes": n, "coarse": coarse_json, "seed": seed_json, "first_pass": first_pass,
    });
    let ctx = Ctx {
        problem,
        sc,
        start,
        lb,
        w,
        all_zero,
        notes,
        max_points: budget.max_points,
        well_posed: true,
    };
    let (sol, ext) = finish(
        ctx,
        Some(&best),
        direct_json,
        polished,
        polish_json,
        refine_json,
        warm_json,
    );
    *extremal_out = ext;
    Ok(sol)
}

/// Whether a converged warm extremal whose `T` lies more than 5 % from the predicted
/// one may stand as the answer, and the report of that check. Such an extremal is
/// held to the standard of a cold solve's geometric seed ([`cold_level`]): it must
/// cost no more than the cheapest turn-then-run guess of the coarse level, and when
/// the other turning direction's cheapest guess is competitive (within
/// [`OTHER_WAY_RATIO`] of its cost) that direction's seed is shot too; the warm
/// extremal stands only when that seed converges to a costlier extremal. Otherwise
/// the cold solve decides.
fn far_warm_check(c: &ColdCtx<'_>, sr: &indirect::ShootResult) -> (bool, Value) {
    let sc = c.sc;
    let free = c.problem.horizon.is_none();
    let n = COARSE_NODES.min(c.problem.settings.nodes);
    let Candidates { tb, cands } = seed_candidates(c, n);
    let Some(cheapest) = cands.iter().map(|x| x.3).reduce(f64::min) else {
        return (
            false,
            json!({"accepted": false, "why": "no turn-then-run guess meets the target"}),
        );
    };
    let within = sr.cost <= cheapest * (1.0 + 1e-9) && sr.t <= tb.hi;
    if !within {
        return (
            false,
            json!({"accepted": false, "why": "costs more than the cheapest turn-then-run guess (or beyond its T bound)",
                   "guess_cost": cheapest * sc.j0}),
        );
    }
    // The warm extremal's turning direction: the sign of its first heading change.
    let th0 = sr.samples.first().map_or(sc.theta0, |(_, z)| z[2]);
    let dir = sr
        .samples
        .iter()
        .map(|(_, z)| z[2] - th0)
        .find(|d| d.abs() > 1e-6)
        .map_or(0.0, f64::signum);
    let mut shot: Vec<Value> = Vec::new();
    for (i, (g, lw, label, gcost)) in cands.iter().enumerate() {
        let first_of_way = cands[..i].iter().all(|x| x.1 != *lw);
        let g_dir = g.controls.first().map_or(0.0, |u| u[1].signum());
        // Its own direction (or a guess that does not turn) is the warm extremal's.
        if !first_of_way || g_dir == 0.0 || g_dir == dir || *gcost >= OTHER_WAY_RATIO * sr.cost {
            continue;
        }
        let seed = geometric_seed(&sc, g, !free);
        let (other, pj, _) = polish(c, &seed, &tb, Some(*gcost), false);
        // (The same extremal reached from the other seed is no rival.)
        let beaten = other
            .as_ref()
            .is_some_and(|o| o.cost < sr.cost * (1.0 - 1e-6));
        shot.push(json!({"guess": label, "guess_cost": gcost * sc.j0, "polish": pj}));
        if other.is_none() || beaten {
            return (
                false,
                json!({"accepted": false, "guess_cost": cheapest * sc.j0, "other_way": shot,
                       "why": if beaten { "the other turning direction's extremal is cheaper" } else { "the other turning direction's seed did not converge" }}),
            );
        }
    }
    (
        true,
        json!({"accepted": true, "guess_cost": cheapest * sc.j0, "other_way": shot}),
    )
}

/// What every mesh level of a cold solve shares ([`cold_level`]).
struct ColdCtx<'a> {
    problem: &'a InterceptProblem,
    sc: Scaled,
    /// The pursuer at rest at its initial pose.
    start: State,
    /// The lower bound on `T` (s) and in scaled time.
    lbv: f64,
    lb_s: f64,
    /// Upper cap on `T` (scaled) before the guesses tighten it.
    hi_s: f64,
    /// The weights solved for.
    w: Weights,
    dset: direct::DirectSettings,
    budget: &'a Budget,
}

/// One mesh level of a cold solve: the direct starts on `n` intervals and the indirect
/// polish of the best feasible one.
struct Level {
    n: usize,
    tb: direct::TimeBounds,
    starts_json: Vec<Value>,
    skipped: Vec<Value>,
    /// The best feasible direct result and its start's label.
    best: Option<(direct::DirectResult, &'static str)>,
    iterations: usize,
    /// The accepted indirect solution.
    polished: Option<indirect::ShootResult>,
    polish_json: Value,
    /// The geometric seed's attempt (`null` when not tried).
    seed_json: Value,
    /// Shooting segments for warm replans of an accepted seed's extremal (`None`: the
    /// ones it was solved with).
    warm_segments: Option<usize>,
    /// The SQP's first pass (`null` when every start converged within it or no
    /// start was truncated): its iteration cap and whether its polish was accepted.
    first_pass: Value,
    /// Every start's direct result (converged or not) with its guess' label: the
    /// next, finer level starts from them ([`direct::resample`]).
    runs: Vec<(direct::DirectResult, &'static str)>,
}

/// A mesh level's turn-then-run starts: the guesses on `n` intervals (each turning
/// direction's guess-cost optimum over `T`, and its earliest meeting when that is far
/// from it; only the short turn unless the target is more than 90° off the heading),
/// with their transcribed costs, the cheapest first and at most `starts` of them, and
/// the time bounds they leave (`T* ≤ J(guess)/wt`).
struct Candidates {
    tb: direct::TimeBounds,
    /// `(guess, long way, label, transcribed cost)`.
    cands: Vec<(direct::Guess, bool, &'static str, f64)>,
}

fn seed_candidates(c: &ColdCtx<'_>, n: usize) -> Candidates {
    let ColdCtx {
        problem,
        sc,
        start,
        lbv,
        lb_s,
        ..
    } = *c;
    let mut hi_s = c.hi_s;
    let set = problem.settings;
    let lim = problem.limits;
    let tg = problem.target;
    let p0 = start.position();
    let to_s = |t: f64| t / sc.t0;
    let bearing = {
        let d = tg.position(lbv) - p0;
        crate::model::wrap_angle(d.y.atan2(d.x) - start.theta).abs()
    };
    let mut guesses: Vec<(f64, bool, &'static str)> = Vec::new();
    let ways: &[bool] = if bearing > std::f64::consts::FRAC_PI_2 {
        &[false, true]
    } else {
        &[false]
    };
    let t_search = set.t_max.min(problem.horizon.unwrap_or(f64::INFINITY));
    match problem.horizon {
        Some(h) => {
            for &lw in ways {
                guesses.push((
                    to_s(h),
                    lw,
                    if lw {
                        "fixed T, long turn"
                    } else {
                        "fixed T, short turn"
                    },
                ));
            }
        }
        None => {
            let mut best_guess_cost = f64::INFINITY;
            for &lw in ways {
                let tf = bounds::turn_then_run_time(
                    p0,
                    start.theta,
                    lim.v_max,
                    lim.omega_max,
                    &tg,
                    lw,
                    t_search,
                )
                .map(|t| to_s(t).max(lb_s));
                let Some(tf) = tf else { continue };
                let tf = tf.max(1e-6);
                // Scan the guess family's own cost over T ≥ tf.
                let mut best = (f64::INFINITY, tf);
                let t_top = hi_s.min(tf * 20.0 + 2.0 * std::f64::consts::PI / sc.w_max);
                for i in 0..30 {
                    let t = tf * (t_top / tf).max(1.0).powf(i as f64 / 29.0);
                    let g = direct::turn_then_run_guess(&sc, n, t, lw);
                    let cst = direct::guess_cost(&sc, &g);
                    if cst < best.0 {
                        best = (cst, t);
                    }
                }
                let g_at_tf = direct::turn_then_run_guess(&sc, n, tf, lw);
                best_guess_cost = best_guess_cost
                    .min(direct::guess_cost(&sc, &g_at_tf))
                    .min(best.0);
                guesses.push((
                    best.1,
                    lw,
                    if lw {
                        "long turn, guess-cost optimum"
                    } else {
                        "short turn, guess-cost optimum"
                    },
                ));
                if (best.1 - tf).abs() > 0.1 * tf {
                    guesses.push((
                        tf * 1.02,
                        lw,
                        if lw {
                            "long turn, earliest"
                        } else {
                            "short turn, earliest"
                        },
                    ));
                }
            }
            if guesses.is_empty() {
                for &lw in ways {
                    guesses.push((
                        (lb_s * 1.5).min(hi_s),
                        lw,
                        "lower bound (turn-then-run never meets)",
                    ));
                }
            }
            if sc.c_t > 0.0 && best_guess_cost.is_finite() {
                // T* ≤ J(feasible guess)/wt, with a margin for the quadrature.
                hi_s = hi_s.min(1.5 * best_guess_cost / sc.c_t + 1.0);
            }
        }
    }
    let tb = direct::TimeBounds {
        lo: lb_s * (1.0 - 1e-9),
        hi: hi_s.max(lb_s * 1.01),
        fixed: problem.horizon.map(to_s),
    };
    // Order: cheapest guess first (its own transcribed cost), limited to `starts`.
    let mut cands: Vec<(direct::Guess, bool, &'static str, f64)> = guesses
        .iter()
        .map(|&(t, lw, label)| {
            let g = direct::turn_then_run_guess(&sc, n, t.clamp(tb.lo, tb.hi), lw);
            let c = direct::guess_cost(&sc, &g);
            (g, lw, label, if c.is_finite() { c } else { f64::INFINITY })
        })
        .collect();
    cands.sort_by(|a, b| a.3.total_cmp(&b.3));
    cands.truncate(set.starts);
    Candidates { tb, cands }
}

/// Runs one mesh level (see [`Level`]): turn-then-run guesses on `n` intervals (the
/// cheapest first, the other turning direction only when competitive), the direct
/// SQP from them, then the polish of the best feasible result. Not polished when no
/// start is feasible or the free `T` with `wt = 0` ends on its cap (unbounded).
/// `prior`: a coarser level's runs ([`Level::runs`]); a start whose guess is among
/// them begins from that result resampled onto this mesh, with its costates as the
/// first multipliers.
fn cold_level(
    c: &ColdCtx<'_>,
    n: usize,
    try_seed: bool,
    prior: &[(direct::DirectResult, &'static str)],
) -> Level {
    let ColdCtx { problem, sc, w, .. } = *c;
    let dset = &c.dset;
    let set = problem.settings;
    let free = problem.horizon.is_none();
    let Candidates { tb, cands } = seed_candidates(c, n);
    // The geometric seed first: shooting from the cheapest guess with its adjoint
    // costates, and from the other turning direction's cheapest guess when that is
    // competitive (as for the SQP starts below); the SQP runs only when a needed seed
    // is not accepted.
    let mut seed_json = Value::Null;
    if try_seed && set.seed && !(free && w.wt == 0.0) {
        let mut tried: Vec<Value> = Vec::new();
        let mut best_seed: Option<(indirect::ShootResult, Value, usize)> = None;
        let mut all_ok = true;
        for (i, (g, lw, label, gcost)) in cands.iter().enumerate() {
            let first_of_way = cands[..i].iter().all(|c| c.1 != *lw);
            if !first_of_way || !gcost.is_finite() {
                continue;
            }
            if let Some((sr, ..)) = &best_seed {
                if *gcost >= OTHER_WAY_RATIO * sr.cost {
                    continue;
                }
            }
            let seed = geometric_seed(&sc, g, !free);
            let (polished, pj, warm_segments) = polish(c, &seed, &tb, Some(*gcost), false);
            tried.push(json!({"guess": label, "guess_cost": gcost * sc.j0, "accepted": polished.is_some(), "polish": pj}));
            match polished {
                Some(sr) => {
                    if best_seed.as_ref().is_none_or(|(b, ..)| sr.cost < b.cost) {
                        best_seed = Some((sr, pj, warm_segments));
                    }
                }
                None => {
                    all_ok = false;
                    break;
                }
            }
        }
        if let (true, Some((sr, pj, warm_segments))) = (all_ok, best_seed) {
            return Level {
                n,
                tb,
                starts_json: Vec::new(),
                skipped: Vec::new(),
                best: None,
                iterations: 0,
                polished: Some(sr),
                polish_json: pj,
                seed_json: json!({"accepted": true, "tried": tried}),
                warm_segments: Some(warm_segments),
                first_pass: Value::Null,
                runs: Vec::new(),
            };
        }
        seed_json = json!({"accepted": false, "tried": tried});
    }
    // A first pass of at most FIRST_PASS SQP iterations per start. When some start
    // did not converge within it, the cheapest first-pass iterate within
    // FIRST_PASS_VIOLATION of feasibility is polished right away: a converged extremal
    // no costlier than that iterate is the answer the remaining iterations would only
    // have seeded more closely (stiff cases crawl through dozens of trust-region steps
    // that change the direct cost by a few per mille). Otherwise the truncated starts
    // resume where they stopped (their iterate, multipliers and trust radius) up to
    // `max_iterations`, as one run, and the level goes on as without a first pass; a
    // coarse level whose mesh is too coarse for the stiffness ([`mesh_too_coarse`])
    // stops there instead (its direct solution would only seed a polish).
    let first_cap = set.max_iterations.min(FIRST_PASS);
    let dset_first = direct::DirectSettings {
        max_iterations: first_cap,
        ..dset.clone()
    };
    let truncated = |r: &direct::DirectResult| {
        first_cap < set.max_iterations && !r.converged && r.iterations >= first_cap
    };
    let mut runs: Vec<(direct::DirectResult, &'static str)> = Vec::new();
    let mut run_ways: Vec<bool> = Vec::new();
    let mut skipped: Vec<Value> = Vec::new();
    for (g, lw, label, gcost) in &cands {
        let best_so_far = runs
            .iter()
            .zip(&run_ways)
            .filter(|((r, _), _)| r.converged && r.violation <= 1e-6_f64.max(set.tolerance * 10.0))
            .map(|((r, _), way)| (r.cost, *way))
            .min_by(|a, b| a.0.total_cmp(&b.0));
        let run = match best_so_far {
            None => true,
            Some((cost, way)) => way != *lw && *gcost < OTHER_WAY_RATIO * cost,
        };
        if run && !c.budget.cancelled() {
            // A coarser level's result from the same guess, resampled on this mesh,
            // starts closer than the guess itself.
            let r = match prior.iter().find(|(_, l)| l == label) {
                Some((pr, _)) => {
                    let t = tb.fixed.unwrap_or(pr.t.clamp(tb.lo, tb.hi));
                    let (g, lam) = direct::resample(pr, n, t);
                    direct::solve(&sc, &g, tb, &dset_first, Some(&lam))
                }
                None => direct::solve(&sc, g, tb, &dset_first, None),
            };
            runs.push((r, label));
            run_ways.push(*lw);
        } else {
            skipped.push(json!({"guess": label, "guess_cost": gcost * sc.j0}));
        }
    }
    let feas_tol = 1e-6_f64.max(set.tolerance * 10.0);
    let pick = |runs: &[(direct::DirectResult, &'static str)], tol: f64| {
        runs.iter()
            .filter(|(r, _)| r.violation <= tol)
            .min_by(|a, b| a.0.cost.total_cmp(&b.0.cost))
            .cloned()
    };
    let starts_report = |runs: &[(direct::DirectResult, &'static str)]| -> Vec<Value> {
        runs.iter()
            .map(|(r, label)| {
                json!({"guess": label, "t": r.t * sc.t0, "cost": r.cost * sc.j0, "violation": r.violation * sc.l0,
                       "iterations": r.iterations, "converged": r.converged, "qp_failures": r.qp_failures})
            })
            .collect()
    };
    let mut first_pass_json = Value::Null;
    if runs.iter().any(|(r, _)| truncated(r)) {
        if let Some((best, label)) = pick(&runs, FIRST_PASS_VIOLATION) {
            if !(free && w.wt == 0.0 && best.t_at_upper) {
                let (polished, pj, _) = polish(c, &best, &tb, None, true);
                if polished.is_some() {
                    return Level {
                        n,
                        tb,
                        starts_json: starts_report(&runs),
                        skipped,
                        iterations: runs.iter().map(|r| r.0.iterations).sum(),
                        best: Some((best, label)),
                        polished,
                        polish_json: pj,
                        seed_json,
                        warm_segments: None,
                        first_pass: json!({"iterations": first_cap, "accepted": true}),
                        runs: Vec::new(),
                    };
                }
                // A coarse level's direct solution only seeds its polish: when the
                // mesh is too coarse for the stiffness to polish at all, the full mesh
                // takes over without the rest of the iterations.
                let hopeless = mesh_too_coarse(heading_stiffness(&sc, &best), best.controls.len());
                first_pass_json = json!({"iterations": first_cap, "accepted": false, "polish": pj});
                if hopeless && n < set.nodes {
                    return Level {
                        n,
                        tb,
                        starts_json: starts_report(&runs),
                        skipped,
                        iterations: runs.iter().map(|r| r.0.iterations).sum(),
                        best: pick(&runs, feas_tol),
                        polished: None,
                        polish_json: json!({"attempted": false}),
                        seed_json,
                        warm_segments: None,
                        first_pass: first_pass_json,
                        runs,
                    };
                }
            }
        }
        for (r, _) in runs.iter_mut() {
            if truncated(r) && !c.budget.cancelled() {
                let g = direct::Guess {
                    states: r.states.clone(),
                    controls: r.controls.clone(),
                    t: r.t,
                };
                let rest = direct::DirectSettings {
                    max_iterations: set.max_iterations - r.iterations,
                    initial_radius: Some(r.final_radius),
                    ..dset.clone()
                };
                let mut more = direct::solve(&sc, &g, tb, &rest, Some(&r.costates));
                more.iterations += r.iterations;
                more.qp_failures += r.qp_failures;
                *r = more;
            }
        }
    }
    let mut level = Level {
        n,
        tb,
        starts_json: starts_report(&runs),
        skipped,
        best: pick(&runs, feas_tol),
        iterations: runs.iter().map(|r| r.0.iterations).sum(),
        polished: None,
        polish_json: json!({"attempted": false}),
        seed_json,
        warm_segments: None,
        first_pass: first_pass_json,
        runs,
    };
    let Some((best, _)) = &level.best else {
        return level;
    };
    if free && w.wt == 0.0 && best.t_at_upper {
        return level;
    }
    let (polished, polish_json, _) = polish(c, best, &tb, None, false);
    level.polished = polished;
    level.polish_json = polish_json;
    level
}

/// A turn-then-run guess as a seed for the shooting polish (scaled units): its states
/// and controls, with the adjoint costates of the guess, integrated backward on its
/// mesh (trapezoidal rule) from `λθ(T) = 0` and `λ_p(T) = −μ e_θ(T)` (the terminal
/// multiplier along the final heading). `μ` makes the final speed the optimal law's,
/// `v = μ/(2c_v)`; with free time it also meets the transversality condition
/// `H(T) = λ_p·ṗ_tgt(T)` (`c_t − c_v v² = −2c_v v (e_θ·ṗ_tgt)`, its positive root,
/// or `μ = (c_t + c_v)/(1 − e_θ·ṗ_tgt)` when that speed exceeds `v_max`).
fn geometric_seed(sc: &Scaled, g: &direct::Guess, fixed: bool) -> direct::DirectResult {
    let n = g.controls.len();
    let h = g.t / n as f64;
    let xn = g.states[n];
    let e = Vec2::new(xn[2].cos(), xn[2].sin());
    let v_end = g.controls.last().map_or(1.0, |c| c[0]);
    let mu = if fixed || sc.c_v <= 0.0 {
        2.0 * sc.c_v.max(1e-12) * v_end.clamp(1e-3, 1.0)
    } else {
        let ev = e.dot(&sc.tgt_vel(g.t));
        let v = ev + (ev * ev + sc.c_t / sc.c_v).sqrt();
        if v <= 1.0 {
            2.0 * sc.c_v * v.max(1e-3)
        } else {
            (sc.c_t + sc.c_v) / (1.0 - ev).max(1e-6)
        }
    };
    let mut costates = vec![[0.0; 3]; n + 1];
    costates[n] = [-mu * e.x, -mu * e.y, 0.0];
    let err = |k: usize| {
        let x = g.states[k];
        Vec2::new(x[0], x[1]) - sc.tgt(k as f64 * h)
    };
    for k in (0..n).rev() {
        let (ea, eb) = (err(k), err(k + 1));
        let l1 = costates[k + 1];
        let lx = l1[0] + h * sc.c_d * (ea.x + eb.x);
        let ly = l1[1] + h * sc.c_d * (ea.y + eb.y);
        let v = g.controls[k][0];
        let rate = |l: [f64; 2], th: f64| v * (l[0] * th.sin() - l[1] * th.cos());
        let lt = l1[2]
            - 0.5 * h * (rate([lx, ly], g.states[k][2]) + rate([l1[0], l1[1]], g.states[k + 1][2]));
        costates[k] = [lx, ly, lt];
    }
    direct::DirectResult {
        states: g.states.clone(),
        controls: g.controls.clone(),
        t: g.t,
        cost: direct::guess_cost(sc, g),
        violation: 0.0,
        iterations: 0,
        converged: false,
        t_at_upper: false,
        costates,
        qp_failures: 0,
        final_radius: 0.0,
    }
}

/// The heading stiffness κT of a direct solution (or seed): with a small turn-effort
/// weight `c_w` the linearised λθ–θ dynamics grow like `exp(κτ)`,
/// `κ = √(‖λ_p‖/(2c_w))` (infinite without a turn weight).
fn heading_stiffness(sc: &Scaled, best: &direct::DirectResult) -> f64 {
    let lam_p_max = best
        .costates
        .iter()
        .fold(0.0_f64, |m, z| m.max(z[0].hypot(z[1])));
    if sc.c_w > 0.0 {
        (lam_p_max / (2.0 * sc.c_w)).sqrt() * best.t
    } else {
        f64::INFINITY
    }
}

/// Whether a mesh of `n` intervals is too coarse for the heading stiffness `kappa_t`
/// ([`heading_stiffness`]) to be polished (see [`MAX_KAPPA_H`]).
fn mesh_too_coarse(kappa_t: f64, n: usize) -> bool {
    kappa_t.is_finite() && kappa_t / n.max(1) as f64 > MAX_KAPPA_H
}

/// The indirect polish of `best` (a direct solution, or a geometric seed whose cost is
/// `seed_cost`): multiple shooting on the Pontryagin conditions from its states and
/// multipliers. Returns the accepted extremal, the `solver.polish` report and the
/// shooting segments warm replans of the extremal use. A direct
/// solution's polish is accepted when it converges within the time bounds and agrees
/// with it (T within 5 %, cost not worse by more than 2 %) or costs less than it; a
/// seed's when it converges
/// within the bounds to a cost not above the seed's own (the seed is feasible, so an
/// extremal costing more is not the optimum); a `first_pass` SQP iterate's (not
/// converged, see [`cold_level`]) only at a cost not above the iterate's. Not attempted
/// when the mesh is too coarse for the stiffness ([`mesh_too_coarse`]).
fn polish(
    c: &ColdCtx<'_>,
    best: &direct::DirectResult,
    tb: &direct::TimeBounds,
    seed_cost: Option<f64>,
    first_pass: bool,
) -> (Option<indirect::ShootResult>, Value, usize) {
    let ColdCtx { problem, sc, w, .. } = *c;
    let set = problem.settings;
    let free = problem.horizon.is_none();
    let n = best.controls.len();
    let mut polish_json = json!({"attempted": false});
    // Indirect polish.
    let mut polished: Option<indirect::ShootResult> = None;
    // Stiffness of the heading subsystem: with a small turn-effort weight c_w the
    // linearised λθ–θ dynamics grow like exp(κτ), κ = √(‖λ_p‖/(2c_w)); shooting is
    // hopeless when the growth per segment exceeds ~e^25.
    let kappa_t = heading_stiffness(&sc, best);
    // Stiff cases: more segments than the mesh has intervals (nodes interpolated
    // along the direct solution), about κT/STIFF_GROWTH of them, and an RK4 grid
    // fine enough for the growth rate κ.
    // A geometric seed is shot with one segment per mesh interval: its nodes pin the
    // Newton iterates to the feasible guess, where half as many segments often do
    // not converge from its rough costates (the replans of its extremal use the count
    // of a direct solution's polish, `warm_segments`).
    let mut segments = if seed_cost.is_some() {
        n
    } else {
        shooting_segments(n, kappa_t)
    };
    let mut steps = set.shooting_steps;
    if kappa_t.is_finite() {
        steps =
            steps.max(((STIFF_STEPS_PER_KAPPA_T * kappa_t).ceil() as usize).min(MAX_STIFF_STEPS));
    }
    let interpolated = kappa_t.is_finite() && kappa_t / segments as f64 > 8.0;
    if interpolated {
        // Never fewer than the mesh gives (which may already exceed MAX_SEGMENTS at
        // `nodes` > 128: `clamp` would panic there).
        segments = ((kappa_t / STIFF_GROWTH).ceil() as usize)
            .min(MAX_SEGMENTS)
            .max(segments);
    }
    let warm_segments = if seed_cost.is_some() {
        let base = shooting_segments(n, kappa_t);
        if kappa_t.is_finite() && kappa_t / base as f64 > 8.0 {
            ((kappa_t / STIFF_GROWTH).ceil() as usize).clamp(base, MAX_SEGMENTS)
        } else {
            base
        }
    } else {
        segments
    };
    let stiff = kappa_t / segments as f64 > 10.0;
    // The node guesses between mesh nodes are interpolated along the direct solution,
    // which says nothing about the costates' growth inside one interval: past
    // e^MAX_KAPPA_H per interval the Newton iteration does not converge from them (a
    // coarse mesh of a stiff case), and a polish would only cost its 100+ segments.
    let hopeless = mesh_too_coarse(kappa_t, n);
    if stiff && w.wv > 0.0 && set.polish {
        polish_json = json!({"attempted": false, "why": "ill-conditioned: turning is cheap relative to tracking (stiff singular arc), growth exp(κT/M) too large for shooting", "kappa_t": kappa_t, "segments": segments});
    } else if hopeless && w.wv > 0.0 && set.polish {
        polish_json = json!({"attempted": false, "why": "mesh too coarse for the stiffness: growth exp(κT/N) over one interval of the direct mesh, beyond what its interpolated node guesses converge from", "kappa_t": kappa_t, "nodes": n, "segments": segments});
    }
    if set.polish && w.wv > 0.0 && set.max_shooting_iterations > 0 && !stiff && !hopeless {
        let sset = indirect::ShootSettings {
            steps,
            segments,
            max_iterations: set.max_shooting_iterations,
            tolerance: 1e-9,
            cancel: c.budget.cancel.clone(),
            conditioning: true,
        };
        let h = best.t / n as f64;
        // Node guesses: the transcription's states and multipliers (λ_k ≈ −y_{k−1}); a
        // second variant takes λθ from the turn rate (λθ = −2c_w ω where unsaturated),
        // far more accurate when turning is cheap relative to tracking. Segment
        // starts between mesh nodes continue the node's exact arc, with multipliers
        // interpolated linearly.
        let node_guess = |from_controls: bool| -> Vec<[f64; 6]> {
            (0..segments)
                .map(|j| {
                    let (k, a) = if interpolated {
                        let tau = j as f64 * best.t / segments as f64;
                        let k = ((tau / h).floor() as usize).min(n - 1);
                        (k, ((tau - k as f64 * h) / h).clamp(0.0, 1.0))
                    } else {
                        (j * (n / segments), 0.0)
                    };
                    let (x, l) = if a > 0.0 {
                        let c = best.controls[k];
                        let x = direct::arc(&best.states[k], c[0], c[1], a * h).next;
                        let (l0, l1) = (best.costates[k], best.costates[k + 1]);
                        (x, [0, 1, 2].map(|i| l0[i] * (1.0 - a) + l1[i] * a))
                    } else {
                        (best.states[k], best.costates[k])
                    };
                    let mut lt = l[2];
                    if from_controls && sc.c_w > 0.0 {
                        let w_here = if a > 0.0 {
                            best.controls[k][1]
                        } else if k == 0 {
                            if n >= 2 {
                                1.5 * best.controls[0][1] - 0.5 * best.controls[1][1]
                            } else {
                                best.controls[0][1]
                            }
                        } else {
                            0.5 * (best.controls[k - 1][1] + best.controls[k.min(n - 1)][1])
                        };
                        if w_here.abs() < 0.98 * sc.w_max {
                            lt = -2.0 * sc.c_w * w_here;
                        }
                    }
                    [x[0], x[1], x[2], l[0], l[1], lt]
                })
                .collect()
        };
        let mut sr = indirect::solve(&sc, &node_guess(false), best.t, !free, tb.lo, &sset);
        let mut variant = "multipliers";
        if !sr.converged && sc.c_w > 0.0 {
            let alt = indirect::solve(&sc, &node_guess(true), best.t, !free, tb.lo, &sset);
            if alt.converged || alt.residual_norm < sr.residual_norm {
                sr = alt;
                variant = "turn-rate costates";
            }
        }
        let dt_rel = (sr.t - best.t).abs() / best.t.max(1e-12);
        let dc_rel = (sr.cost - best.cost) / sr.cost.abs().max(1e-12);
        // A converged extremal (feasible: it meets the target under admissible
        // controls) cheaper than the direct solution is a better answer even when its
        // T differs (the coarse transcription stalled near another extremal).
        let agree = match seed_cost {
            None if first_pass => sr.cost <= best.cost,
            None => (dt_rel <= 0.05 && dc_rel <= 0.02) || sr.cost < best.cost,
            Some(cost) => sr.cost <= cost * (1.0 + 1e-9),
        };
        let in_bounds = sr.t >= tb.lo && (sr.t <= tb.hi || !free);
        let accepted = sr.converged && agree && in_bounds;
        let why = if !sr.converged {
            "shooting did not converge"
        } else if !agree {
            if first_pass {
                "shooting converged to an extremal costing more than the first-pass SQP iterate"
            } else if seed_cost.is_some() {
                "shooting converged to an extremal costing more than the seed"
            } else {
                "shooting converged to a different extremal (T or cost disagree with the direct solution)"
            }
        } else if !in_bounds {
            "shooting left the admissible T range"
        } else {
            "accepted"
        };
        polish_json = polish_report(
            &sc,
            &sr,
            json!({"accepted": accepted, "why": why, "initial_costates": variant, "kappa_t": kappa_t,
                   "from": if seed_cost.is_some() { "geometric seed" } else { "direct solution" }}),
        );
        if accepted {
            polished = Some(sr);
        }
    } else if w.wv == 0.0 {
        polish_json = json!({"attempted": false, "why": "wv = 0: bang-bang / singular controls, the direct solution is returned"});
    }
    (polished, polish_json, warm_segments)
}

/// What [`finish`] needs of a solve besides its results.
struct Ctx<'a> {
    problem: &'a InterceptProblem,
    sc: Scaled,
    start: State,
    lb: Option<f64>,
    /// The weights solved for (all-zero weights replaced by `wt = 1`).
    w: Weights,
    all_zero: bool,
    notes: Vec<String>,
    /// Most trajectory points of the answer.
    max_points: usize,
    /// Whether to compute the well-posedness report (warm replans skip it: their
    /// caller, the replanner, does not return it).
    well_posed: bool,
}

/// The answer from the direct solution `best` (absent for a warm start that went
/// straight to the indirect polish) and the accepted indirect solution `polished`:
/// the ZOH trajectory, its cost and residuals, the well-posedness check, the solver
/// report; with the extremal for a warm start when polished.
fn finish(
    ctx: Ctx<'_>,
    best: Option<&direct::DirectResult>,
    direct_json: Value,
    polished: Option<indirect::ShootResult>,
    polish_json: Value,
    refine_json: Value,
    warm_json: Value,
) -> (InterceptSolution, Option<Extremal>) {
    let Ctx {
        problem,
        sc,
        start,
        lb,
        w,
        all_zero,
        max_points,
        mut notes,
        well_posed: report_well_posed,
    } = ctx;
    let set = problem.settings;
    let lim = problem.limits;
    let tg = problem.target;
    let free = problem.horizon.is_none();
    let p0 = start.position();
    let n = best.map_or(0, |b| b.controls.len());

    // Trajectory.
    let t_phys_direct = best.map(|b| b.t * sc.t0);
    let mut residuals = Residuals {
        dynamics: match (best, &polished) {
            (Some(b), _) => b.violation * sc.l0,
            (None, Some(sr)) => sr.continuity * sc.l0,
            (None, None) => 0.0,
        },
        ..Residuals::default()
    };
    let (traj, t_end, boundary) = match &polished {
        Some(sr) => {
            let t_end = sr.t * sc.t0;
            let n_out = ((t_end / set.output_dt).ceil() as usize).clamp(1, max_points);
            let controls = zoh_from_samples(&sc, &sr.samples, n_out, &lim);
            let traj = rollout(&start, 0.0, &controls, t_end / n_out as f64);
            residuals.lambda_theta_t = Some(sr.lambda_theta_t * sc.j0);
            if free {
                residuals.transversality = Some(sr.transversality * sc.j0 / sc.t0);
            }
            residuals.hamiltonian_variation = Some(sr.h_variation * sc.j0 / sc.t0);
            if let Some(b) = best {
                residuals.direct_indirect_t = t_phys_direct.map(|t| (t_end - t).abs());
                residuals.direct_indirect_cost =
                    Some((b.cost - sr.cost).abs() / sr.cost.abs().max(1e-12));
            }
            (traj, t_end, sr.boundary * sc.l0)
        }
        None => {
            // `finish` is only called without a polished solution with a direct one.
            let Some(best) = best else {
                return (
                    infeasible(
                        InterceptStatus::MaxIterations,
                        "no solution".into(),
                        lb,
                        &start,
                        json!({}),
                    ),
                    None,
                );
            };
            let t_phys_direct = best.t * sc.t0;
            let h = t_phys_direct / n as f64;
            let m = ((h / set.output_dt).ceil() as usize).clamp(1, (max_points / n.max(1)).max(1));
            let mut controls = Vec::with_capacity(n * m);
            for c in &best.controls {
                let (v, om) = lim.clamp(c[0] * lim.v_max, c[1] / sc.t0);
                for _ in 0..m {
                    controls.push((v, om));
                }
            }
            let traj = rollout(&start, 0.0, &controls, h / m as f64);
            let pn = best.states[n];
            let pt = sc.tgt(best.t);
            let boundary = (pn[0] - pt.x).hypot(pn[1] - pt.y) * sc.l0;
            (traj, t_phys_direct, boundary)
        }
    };
    residuals.boundary = boundary;
    // Fixed time: report the horizon exactly (the scaled round trip may differ by ulps).
    let t_end = problem.horizon.unwrap_or(t_end);
    let last = traj.last().map(|p| p.position()).unwrap_or(p0);
    let final_error = (last - tg.position(t_end)).norm();
    residuals.trajectory_final_error = final_error;
    let mut cost = trajectory_cost(&traj, &tg, &w);
    if all_zero {
        cost = Cost::default();
    }
    let status = if best.is_some_and(|b| b.converged) || polished.is_some() {
        InterceptStatus::Solved
    } else {
        InterceptStatus::MaxIterations
    };
    // Well-posedness on [0, T] with costate bounds from the solution.
    let (lp, lt) = match &polished {
        Some(sr) => sr
            .samples
            .iter()
            .fold((0.0_f64, 0.0_f64), |(a, b), (_, z)| {
                (a.max(z[3].hypot(z[4])), b.max(z[5].abs()))
            }),
        None => best.map_or((0.0, 0.0), |best| {
            best.costates.iter().fold((0.0_f64, 0.0_f64), |(a, b), z| {
                (a.max(z[0].hypot(z[1])), b.max(z[2].abs()))
            })
        }),
    };
    let mut well = if report_well_posed {
        well_posed(&WellPosedInput {
            wd: w.wd,
            wv: w.wv,
            v_max: lim.v_max,
            omega_max: lim.omega_max,
            horizon: t_end,
            lambda_p: 1.25 * lp * sc.j0 / sc.l0,
            lambda_theta: 1.25 * lt * sc.j0,
        })
    } else {
        json!({"computed": false, "why": "not computed (warm replans skip it)"})
    };
    if let (true, Some(sr), Value::Object(m)) = (report_well_posed, &polished, &mut well) {
        let computed = sr.jacobian_min_singular.is_finite();
        m.insert(
            "local_uniqueness".into(),
            if !computed {
                json!({"computed": false, "why": "not computed (warm replans skip it)"})
            } else {
            json!({
                "criterion": "shooting Jacobian nonsingular at the solution (implicit function theorem: the extremal is isolated)",
                "min_singular_value": sr.jacobian_min_singular,
                "condition": sr.jacobian_condition,
                "holds": sr.jacobian_min_singular > 1e-10 && sr.jacobian_condition < 1e12,
            })
            },
        );
    }
    if final_error > set.capture_radius {
        notes.push(format!(
            "the returned trajectory ends {final_error:.4} m from the target, outside the capture radius"
        ));
    }
    let solver = json!({
        "method": "multiple-shooting SQP (clarabel) + indirect shooting",
        "nodes": n,
        "scales": {"length": sc.l0, "time": sc.t0, "cost": sc.j0},
        "direct": direct_json,
        "warm": warm_json,
        "polish": polish_json,
        "polished": polished.is_some(),
        "refinement": refine_json,
        "residuals": residuals,
        "status": status.as_str(),
        "notes": notes,
    });
    let extremal = polished.as_ref().map(|sr| Extremal::from_shooting(&sc, sr));
    let ip = tg.position(t_end);
    let solution = InterceptSolution {
        status,
        feasible: true,
        reason: None,
        t_intercept: Some(t_end),
        intercept_point: Some(ip),
        lower_bound: lb,
        cost,
        trajectory: traj,
        residuals,
        solver,
        well_posed: well,
    };
    (solution, extremal)
}

/// Answers an `/v1/intercept-time` request (free time, or fixed with `horizon`).
/// `options` may carry the [`InterceptSettings`] by name.
///
/// # Errors
/// [`ValidationError`] naming the offending field.
pub fn intercept_time(req: &InterceptRequest) -> Result<InterceptResponse, ValidationError> {
    intercept_time_within(req, &Budget::default())
}

/// [`intercept_time`] within `budget` ([`solve_within`]).
///
/// # Errors
/// As [`intercept_time`].
pub fn intercept_time_within(
    req: &InterceptRequest,
    budget: &Budget,
) -> Result<InterceptResponse, ValidationError> {
    let weights = Weights::from_msg(req.weights.as_ref())?;
    if let Some(h) = req.horizon {
        finite("horizon", h)?;
    }
    let options = super::Options::new(req.options.clone().unwrap_or_default());
    let settings = InterceptSettings::from_options(&options)?;
    let problem = InterceptProblem {
        pursuer: req.pursuer,
        limits: req.limits,
        target: req.target,
        weights,
        horizon: req.horizon,
        settings,
    };
    let mut s = solve_within(&problem, budget)?;
    let finite = s.trajectory.iter().all(TrajectoryPoint::is_finite)
        && [s.cost.total, s.cost.time, s.cost.tracking, s.cost.effort]
            .iter()
            .chain(s.t_intercept.iter())
            .chain(s.lower_bound.iter())
            .all(|c| c.is_finite())
        && s.intercept_point
            .is_none_or(|p| p.x.is_finite() && p.y.is_finite());
    if !finite {
        // Answers never carry NaN or infinities: a numerical failure is reported as
        // infeasible with its reason.
        s.feasible = false;
        s.reason = Some(format!(
            "{}: the solver produced non-finite numbers",
            crate::plan::NUMERICAL_FAILURE
        ));
        s.t_intercept = None;
        s.intercept_point = None;
        s.lower_bound = s.lower_bound.filter(|b| b.is_finite());
        s.cost = Cost::default();
        s.trajectory = vec![TrajectoryPoint::from_state(0.0, &req.pursuer)];
    }
    let mut solver = s.solver;
    if let Value::Object(m) = &mut solver {
        m.insert("status".into(), json!(s.status.as_str()));
    }
    Ok(InterceptResponse {
        feasible: s.feasible,
        t_intercept: s.t_intercept,
        intercept_point: s.intercept_point.map(|p| Point { x: p.x, y: p.y }),
        lower_bound: s.lower_bound,
        cost: s.cost,
        trajectory: s.trajectory,
        solver,
        well_posed: s.well_posed,
        reason: s.reason,
    })
}

/// Plans `scene` with the intercept planner (`"planner":"intercept"`): the optimal
/// intercept of the scene's target (a goal is a stationary target), free time or
/// `options.horizon` (s) fixed. Obstacles are not considered (use `decoupled` or
/// `barrier`). The trajectory ends at the first capture (`capture_radius`).
/// Status: `intercepted`, `infeasible`, `unbounded` or `max_iterations`.
///
/// # Errors
/// [`ValidationError`] naming the offending field.
pub fn plan(scene: &Scene) -> Result<PlanOutcome, ValidationError> {
    let target = scene.require_target()?;
    let mut settings = InterceptSettings::from_options(&scene.options)?;
    settings.capture_radius = scene.capture_radius;
    let horizon = scene.options.opt_f64_in("horizon", 1e-6, 1e5)?;
    let problem = InterceptProblem {
        pursuer: scene.pursuer,
        limits: scene.limits,
        target,
        weights: scene.weights,
        horizon,
        settings,
    };
    let s = solve_within(&problem, &scene.budget)?;
    let mut traj = s.trajectory;
    let aim = Aim::Target(target);
    let captured = truncate_at_capture(&mut traj, &aim, scene.capture_radius);
    let status = match s.status {
        InterceptStatus::Solved | InterceptStatus::MaxIterations if s.feasible => {
            if captured.is_some() {
                "intercepted"
            } else {
                "not_intercepted"
            }
        }
        other => other.as_str(),
    };
    let iterations = s.solver["direct"]["iterations"].as_u64().unwrap_or(0) as usize;
    let mut solver = s.solver;
    if let Value::Object(m) = &mut solver {
        m.insert("t_optimal".into(), json!(s.t_intercept));
        m.insert("lower_bound".into(), json!(s.lower_bound));
        m.insert(
            "cost".into(),
            serde_json::to_value(s.cost).unwrap_or(Value::Null),
        );
        m.insert("well_posed".into(), s.well_posed);
        m.insert("feasible".into(), json!(s.feasible));
        if let Some(r) = &s.reason {
            m.insert("reason".into(), json!(r));
        }
        if !scene.obstacles.is_empty() {
            m.insert(
                "note".into(),
                json!("the intercept planner ignores obstacles; use `decoupled` or `barrier`"),
            );
        }
    }
    let mut extra = serde_json::Map::new();
    extra.insert("t_optimal".into(), json!(s.t_intercept));
    extra.insert("lower_bound".into(), json!(s.lower_bound));
    // Metrics describe the returned (capture-cut) trajectory; the optimum's own cost
    // (up to `t_optimal`) is kept beside it.
    let returned = trajectory_cost(&traj, &target, &scene.weights);
    extra.insert("cost_total".into(), json!(returned.total));
    extra.insert("cost_optimal".into(), json!(s.cost.total));
    Ok(PlanOutcome {
        status: status.to_string(),
        trajectory: traj,
        iterations,
        solver,
        extra_metrics: extra,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trajectory_cost_of_a_straight_run() {
        // v = 1 for 2 s toward a stationary target 3 m ahead: ∫(3 − t)² = 26/3.
        let tr = rollout(&State::at_rest(0.0, 0.0, 0.0), 0.0, &[(1.0, 0.0); 4], 0.5);
        let c = trajectory_cost(
            &tr,
            &TargetMotion::stationary(3.0, 0.0),
            &Weights {
                wt: 2.0,
                wd: 1.0,
                wv: 0.5,
                wb: 0.0,
            },
        );
        assert!((c.time - 4.0).abs() < 1e-12);
        assert!((c.tracking - 26.0 / 3.0).abs() < 1e-12);
        assert!((c.effort - 1.0).abs() < 1e-12);
        assert!((c.total - (4.0 + 26.0 / 3.0 + 1.0)).abs() < 1e-12);
    }

    #[test]
    fn shooting_segments_divide_the_mesh() {
        assert_eq!(shooting_segments(40, 0.0), 20);
        assert_eq!(shooting_segments(40, 1e4), 40);
        assert_eq!(shooting_segments(24, 100.0), 24);
        assert_eq!(shooting_segments(9, 0.0), 3);
        for n in 8..60 {
            let m = shooting_segments(n, 50.0);
            assert!(m >= 1 && n % m == 0);
        }
    }

    #[test]
    fn already_on_the_target_is_a_zero_time_intercept() {
        let p = InterceptProblem::new(
            State::at_rest(1.0, 2.0, 0.0),
            Limits::default(),
            TargetMotion::constant_velocity(1.0, 2.0, 0.3, 0.0),
            Weights::default(),
        );
        let s = solve(&p).unwrap();
        assert!(s.feasible);
        assert_eq!(s.t_intercept, Some(0.0));
        assert_eq!(s.cost.total, 0.0);
    }

    #[test]
    fn settings_are_validated_by_name() {
        let o = crate::plan::Options::new(serde_json::from_str(r#"{"output_dt": 5.0}"#).unwrap());
        assert_eq!(
            InterceptSettings::from_options(&o).unwrap_err().field,
            "options.output_dt"
        );
        assert!(InterceptSettings::default().validate().is_ok());
    }
}
