//! One real-time step of the integrated barrier MPC (chapter 5).
//!
//! **Cost over the horizon** (stages `k = 0..N−1` of length `h_k`, node `k` at time
//! `τ_k = h_0 + … + h_{k−1}` from the step's start, controls `(v_k, ω_k)` held over
//! stage `k`, node weights `w_k = (h_{k−1} + h_k)/2`, `h_N = 0`, i.e. the trapezoidal
//! rule on the node terms):
//!
//! ```text
//! intercept objective (default, DESIGN.md's intercept problem):
//! J = wt·T + Σ_k h_k wv(v_k² + ω_k²)
//!          + Σ_{k≥1} w_k [ wd‖p_k − p_tgt(τ_k)‖² + wb Σ_j φ(s_jk) ] + Φ(p_N − p_tgt(T))
//! thesis objective (`speed_barrier: "log"`, chapter 5):
//! J = Σ_k h_k [ wv ψ(v_k/v_max) + wb ψ(ω_k/ω_max) ]
//!          + Σ_{k≥1} w_k [ wd‖p_k − p_tgt(τ_k)‖² + wb Σ_j φ(s_jk) ] + Φ(p_N − p_tgt(T))
//! ```
//!
//! with `T = Σ h_k` the horizon end, the obstacle margin `s = (d − r_rep)/d_inf`
//! (distance `d` to the moving representative centre, `r_rep` its radius with buffer,
//! `d_inf` the influence distance), `φ(s) = −ln s + s − 1` for `s < 1` and `0` beyond
//! (a C¹ log barrier that vanishes at the edge of the influence zone), the control
//! barrier `ψ(r) = −ln(1 − r²)`, and the terminal penalty standing for the intercept
//! condition `p(T) = p_tgt(T)`, `w_T = terminal_weight · wd`, `δ` the capture radius:
//! the pseudo-Huber `Φ(e) = w_T(√(‖e‖² + δ²) − δ)` (quadratic near the target, linear far
//! from it, so that a far target's pull does not swamp the obstacle barrier), plus, with
//! free `T`, `κ‖e‖²` with `κ = max(wd·T, w_T/(8δ))` (`T` at the step's start): a
//! terminal penalty that grew slower than the tracking integral (`≈ wd‖e‖²T/3`) and the
//! barriers would let a far target be given up by shrinking `T`. In the intercept
//! objective the limits `0 ≤ v ≤ v_max`, `|ω| ≤ ω_max` (and the slew limits) are hard
//! box rows of the QP and the only log barriers are the obstacles'.
//!
//! **Free terminal time.** The first stage lasts one update period (what a closed loop
//! applies before the next step); the later stages follow a geometric profile `ĥ_k`
//! ending at the previous step's horizon end and are scaled by one decision variable
//! `σ`: `h_k = σ ĥ_k`. The QP linearises the dynamics, the node times (moving target
//! and obstacles) and the time term in `σ`, so `T` is optimised with the controls
//! (intercept objective); the Gauss–Newton model keeps the coupling of every node's
//! position with `σ` (through the moving target and obstacles) — without it the model
//! is flat along the valley "arrive later, drive slower" and one iteration per step
//! stalls short of the optimal `T`. `T` is bounded below by the earliest meeting of a
//! point at `v_max` (less the capture width), which rules out the degenerate optimum
//! of a soft terminal penalty (stand still and shrink `T`). In the thesis objective
//! `σ = 1` and `T` is the caller's predicted intercept.
//!
//! **Real-time iteration.** A step starts from the previous solution shifted in time
//! (intercept objective: exactly — the elapsed stages dropped, the longest split back to
//! `N`, the same trajectory; thesis objective: re-gridded onto the caller's horizon, each
//! new stage taking the old control in force at its midpoint) and runs `sqp_iterations` (default 1) SQP iterations on the exact (arc)
//! dynamics: linearise around the rollout, model the cost by a convex quadratic
//! (Gauss–Newton on tracking, the barriers' second-order models linearised in the
//! distance, exact Hessians of the control terms), solve the QP with clarabel under box,
//! slew-rate, trust-region and linearised obstacle rows (`d̄ + n̂·δp ≥ r + τ(d̄ − r)`, a
//! fraction-to-the-boundary rule on the K nearest obstacles of each node; conservative
//! since the distance is convex), and line-search on the *true* cost, in which a knot
//! inside a representative circle, or a sub-sample of the applied first period inside
//! one, costs `+∞`. When the shifted solution is not strictly feasible the step also
//! scores guidance rollouts toward the predicted meeting point (driving off at once,
//! or first turning in place, at five heading offsets) and runs twice the
//! iterations (also when the previous plan ended within the shift, a near miss); a
//! cold start (no previous solution: the one-off initial solve) four times. With the
//! free-time objective and obstacles the cold seeds (re-scored by every warm step, see
//! [`MpcConfig::reseed`]) include a detour: the earliest way around the moving circles
//! to the target at `v_max` ([`super::detour`]), followed by a guidance rollout on its
//! own horizon — the only way out when every guidance rollout crosses a buffered
//! circle (a cluster on the line of sight, a target slipping behind a disc). A cold
//! step of the free-time objective (also after a near miss) starts on a horizon no
//! shorter than the re-predicted intercept. When no
//! strictly feasible iterate is found (a moving obstacle
//! has already entered the buffer) the step is solved on a relaxed barrier (quadratic
//! extension below `s = δ`) and reported as not feasible; callers brake.
//!
//! **Allocation.** The QP pattern and the clarabel solver are built once
//! ([`BarrierMpc::new`]); a step only overwrites numbers in preallocated buffers. The
//! only heap allocation of a later step is clarabel's own, one small block per QP solve
//! (its `solve` rebuilds a timer map); `tests/barrier.rs` counts them.

use super::detour::{segment_clear, Departure, DetourSearch, MovingCircle};
use super::ocp_qp::{IpmSettings, IpmStatus, OcpIpm, Row};
use super::predict::{earliest_meeting, predict_intercept};
use super::qp::{status_name, Pattern, QpOutcome, QpWorkspace};
pub use super::qp::{QpSettings, QpSolver};
use crate::model::unicycle::exact_step;
use crate::model::{wrap_angle, Limits, Obstacle, State, TargetMotion, Vec2};
use crate::plan::Weights;
use clarabel::solver::SolverStatus;

/// Margin below which the relaxed obstacle barrier switches to its quadratic extension.
const RELAX_DELTA: f64 = 1e-3;
/// Controls stay this fraction inside their magnitude limits (barrier domain).
const LIMIT_SHRINK: f64 = 1e-4;
/// Fraction of the current obstacle margin the QP may not consume in one iteration.
const FRACTION_TO_BOUNDARY: f64 = 0.1;
/// Largest relative motion between two checks of the applied period (m).
const FINE_CHECK_STEP: f64 = 0.01;
/// Largest change of the stage scale `σ` per iteration, times the trust radius.
const SIGMA_STEP: f64 = 0.5;
/// Floor of the free-time quadratic terminal weight `κ`, as a share of the terminal
/// curvature `w_T/δ` (module doc).
const KAPPA_SHARE: f64 = 0.125;
/// Line-search step lengths.
const ALPHAS: [f64; 5] = [1.0, 0.5, 0.25, 0.1, 0.03];

/// Clearance (m) the detour seed's path keeps beyond the buffered circles, the
/// polygons around them drawn this far out ([`super::detour`]).
const DETOUR_MARGIN: f64 = 0.25;

/// Share of the update period: a shifted plan's first stage that ends less than this
/// short of the period is stretched to it (the next stage shortened).
const SLIVER: f64 = 0.1;

/// Heading error (rad) above which the detour rollout turns in place (below it, it
/// drives at `v cos(error)` while turning).
const DETOUR_TURN_IN_PLACE: f64 = 1.0;

/// A re-scored cold seed replaces the warm one when its cost is below this multiple
/// of the warm seed's (hysteresis: near-ties keep the warm iterate).
pub const RESEED_RATIO: f64 = 0.97;

/// Default weight of the acceleration term ([`MpcConfig::acceleration_weight`],
/// `options.acceleration_weight`).
pub const DEFAULT_ACCELERATION_WEIGHT: f64 = 0.0;

/// Which objective the MPC minimises (module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Objective {
    /// DESIGN.md's intercept problem: time + tracking + quadratic effort, free `T`.
    Intercept,
    /// The thesis' chapter-5 cost: tracking + log speed / steering barriers, `T` given.
    LogSpeed,
}

/// Settings of the MPC (SI units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MpcConfig {
    /// Number of stages `N`.
    pub horizon_steps: usize,
    /// Length of the first stage = closed-loop update period (s).
    pub update_period: f64,
    /// Shortest stage (s).
    pub min_stage: f64,
    /// Longest horizon (s).
    pub max_horizon: f64,
    /// Influence distance `d_inf` of the obstacle barrier beyond the buffer (m).
    pub influence_distance: f64,
    /// Terminal weight factor: `w_T = terminal_weight · wd`.
    pub terminal_weight: f64,
    /// Width `δ` of the pseudo-Huber terminal penalty (m), the capture radius.
    pub terminal_width: f64,
    /// SQP iterations of a warm step (twice as many when the shifted solution is not
    /// strictly feasible, four times on a cold start).
    pub sqp_iterations: usize,
    /// Obstacle constraint slots per node (the K nearest obstacles).
    pub obstacle_slots: usize,
    /// Seed with the shifted previous solution.
    pub warm_start: bool,
    /// On a warm step of the intercept objective, also score the cold seeds on the
    /// horizon re-predicted from the estimate (and the warm controls re-timed to it),
    /// and start from the best of them instead when it costs less than
    /// [`RESEED_RATIO`] times the warm seed: one SQP iteration per step cannot leave a
    /// basin whose horizon is far from the re-predicted one (a detour kept after the
    /// way opened), and the cold seeds are a few rollouts.
    pub reseed: bool,
    /// Reuse the clarabel workspace between solves.
    pub reuse_workspace: bool,
    /// Interior-point settings of the QPs.
    pub qp: QpSettings,
    /// The objective.
    pub objective: Objective,
    /// Weight `wa` (s³/m² per unit cost) of the acceleration term
    /// `wa Σ_k (v_k − v_{k−1})² / Δt_k`: the discrete `wa ∫ a² dt` of the plan as the
    /// trajectory metrics measure it (`v_{−1}` the speed in force, `Δt_k` the time
    /// `v_{k−1}` is held, i.e. the slew budget of stage `k`, floored at the shortest
    /// stage; a start from rest counts too). 0 leaves the term out (and
    /// the structured QP keeps 3 states instead of 5).
    pub acceleration_weight: f64,
}

impl Default for MpcConfig {
    fn default() -> Self {
        Self {
            horizon_steps: 24,
            update_period: 0.1,
            min_stage: 0.001,
            max_horizon: 600.0,
            influence_distance: 1.0,
            terminal_weight: 20.0,
            terminal_width: 0.05,
            sqp_iterations: 1,
            obstacle_slots: 3,
            warm_start: true,
            reseed: true,
            reuse_workspace: true,
            qp: QpSettings::default(),
            objective: Objective::Intercept,
            acceleration_weight: DEFAULT_ACCELERATION_WEIGHT,
        }
    }
}

/// What one MPC step produced (the plan itself: [`BarrierMpc::controls`],
/// [`BarrierMpc::states`], [`BarrierMpc::stages`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// First control of the solution (m/s, rad/s).
    pub v: f64,
    pub omega: f64,
    /// SQP iterations (QP solves).
    pub iterations: usize,
    /// Interior-point iterations of clarabel, summed.
    pub qp_iterations: usize,
    /// Status of the last QP.
    pub qp_status: &'static str,
    /// True cost of the returned solution.
    pub cost: f64,
    /// Whether the solution is strictly feasible for every barrier.
    pub feasible: bool,
    /// Which seed started the SQP (`warm`, `guide+0.5`, `stop`, …).
    pub seed: &'static str,
    /// Horizon length `T` from the step's start (s).
    pub horizon: f64,
    /// Distance from the last node to the target at `T` (m).
    pub terminal_error: f64,
}

/// Margin barrier of the obstacles: `φ(s) = −ln s + s − 1` on `(0, 1)`, 0 for `s ≥ 1`,
/// `+∞` for `s ≤ 0`. Returns `(φ, φ', φ'')`.
pub fn obstacle_barrier(s: f64) -> (f64, f64, f64) {
    if s >= 1.0 {
        (0.0, 0.0, 0.0)
    } else if s <= 0.0 || s.is_nan() {
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY)
    } else {
        (-s.ln() + s - 1.0, 1.0 - 1.0 / s, 1.0 / (s * s))
    }
}

/// [`obstacle_barrier`] relaxed below `s = δ` by its second-order extension (finite
/// everywhere, for starts inside a buffer).
fn obstacle_barrier_relaxed(s: f64) -> (f64, f64, f64) {
    if s >= RELAX_DELTA {
        obstacle_barrier(s)
    } else {
        let (f, g, h) = obstacle_barrier(RELAX_DELTA);
        let ds = s - RELAX_DELTA;
        (f + g * ds + 0.5 * h * ds * ds, g + h * ds, h)
    }
}

/// Control barrier `ψ(r) = −ln(1 − r²)` of a normalised control `r = u/u_max`;
/// returns `(ψ, dψ/dr, d²ψ/dr²)`, `+∞` outside `|r| < 1`.
pub fn control_barrier(r: f64) -> (f64, f64, f64) {
    let m = 1.0 - r * r;
    if m <= 0.0 || m.is_nan() {
        (f64::INFINITY, 0.0, 0.0)
    } else {
        (-m.ln(), 2.0 * r / m, 2.0 * (1.0 + r * r) / (m * m))
    }
}

/// `∫₀ʰ (cos, sin)(θ + ωτ) dτ` and its derivative in `ω`: the exact arc of a unicycle
/// is `p(h) = p(0) + v·(gx, gy)`.
pub fn arc_terms(theta: f64, omega: f64, h: f64) -> (f64, f64, f64, f64) {
    let (s, c) = theta.sin_cos();
    let wh = omega * h;
    if wh.abs() < 1e-3 {
        let gx = h * (c - 0.5 * wh * s - wh * wh / 6.0 * c);
        let gy = h * (s + 0.5 * wh * c - wh * wh / 6.0 * s);
        let dgx = h * h * (-0.5 * s - wh / 3.0 * c + wh * wh / 8.0 * s);
        let dgy = h * h * (0.5 * c - wh / 3.0 * s - wh * wh / 8.0 * c);
        (gx, gy, dgx, dgy)
    } else {
        let (s1, c1) = (theta + wh).sin_cos();
        let gx = (s1 - s) / omega;
        let gy = (c - c1) / omega;
        let dgx = h * c1 / omega - gx / omega;
        let dgy = h * s1 / omega - gy / omega;
        (gx, gy, dgx, dgy)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Merit {
    Strict,
    Relaxed,
}

/// Result of one SQP run.
#[derive(Debug, Clone, Copy)]
struct SqpOutcome {
    cost: f64,
    merit: Merit,
    iterations: usize,
    qp_iterations: usize,
    status: &'static str,
}

/// Entry ids of the QP pattern.
struct Layout {
    n: usize,
    k_slots: usize,
    p_v: Vec<usize>,
    p_w: Vec<usize>,
    p_xx: Vec<usize>,
    p_xy: Vec<usize>,
    p_yy: Vec<usize>,
    p_tt: Vec<usize>,
    /// Cross terms of node `k+1`'s position with `σ` (x, y).
    p_xs: Vec<usize>,
    p_ys: Vec<usize>,
    p_ss: usize,
    /// Cross terms `(v_{k−1}, v_k)` of the acceleration term (`NONE` at `k = 0` or
    /// without it).
    p_dv: Vec<usize>,
    /// Dynamics entries per stage: [x1, x0, th0→x, v→x, w→x, y1, y0, th0→y, v→y, w→y,
    /// t1, t0, w→t, σ→x, σ→y, σ→t]; `usize::MAX` where absent (stage 0 has no previous
    /// state and a fixed length).
    dyn_ids: Vec<[usize; 16]>,
    box_ids: Vec<[usize; 4]>,
    box_row: usize,
    sigma_ids: [usize; 2],
    sigma_row: usize,
    rate_v: Option<(usize, Vec<[usize; 4]>)>,
    rate_w: Option<(usize, Vec<[usize; 4]>)>,
    obs_row: usize,
    obs_ids: Vec<[usize; 2]>,
}

const NONE: usize = usize::MAX;

fn col_v(k: usize) -> usize {
    2 * k
}
fn col_w(k: usize) -> usize {
    2 * k + 1
}
fn col_x(n: usize, k: usize, i: usize) -> usize {
    2 * n + 3 * k + i
}
fn col_s(n: usize) -> usize {
    5 * n
}

impl Layout {
    fn build(
        n: usize,
        k_slots: usize,
        rate_v: bool,
        rate_w: bool,
        accel: bool,
    ) -> (Self, Pattern, Pattern, usize, usize) {
        let mut pp = Pattern::default();
        let mut ap = Pattern::default();
        let mut l = Layout {
            n,
            k_slots,
            p_v: vec![],
            p_w: vec![],
            p_xx: vec![],
            p_xy: vec![],
            p_yy: vec![],
            p_tt: vec![],
            p_xs: vec![],
            p_ys: vec![],
            p_ss: 0,
            p_dv: vec![NONE; n],
            dyn_ids: vec![],
            box_ids: vec![],
            box_row: 3 * n,
            sigma_ids: [0; 2],
            sigma_row: 0,
            rate_v: None,
            rate_w: None,
            obs_row: 0,
            obs_ids: vec![],
        };
        for k in 0..n {
            l.p_v.push(pp.add(col_v(k), col_v(k)));
            l.p_w.push(pp.add(col_w(k), col_w(k)));
            let (cx, cy, ct) = (col_x(n, k, 0), col_x(n, k, 1), col_x(n, k, 2));
            l.p_xx.push(pp.add(cx, cx));
            l.p_xy.push(pp.add(cx, cy));
            l.p_yy.push(pp.add(cy, cy));
            l.p_tt.push(pp.add(ct, ct));
            l.p_xs.push(pp.add(cx, col_s(n)));
            l.p_ys.push(pp.add(cy, col_s(n)));
        }
        l.p_ss = pp.add(col_s(n), col_s(n));
        if accel {
            for k in 1..n {
                l.p_dv[k] = pp.add(col_v(k - 1), col_v(k));
            }
        }
        for k in 0..n {
            let r = 3 * k;
            let mut ids = [NONE; 16];
            ids[0] = ap.add(r, col_x(n, k, 0));
            if k > 0 {
                ids[1] = ap.add(r, col_x(n, k - 1, 0));
                ids[2] = ap.add(r, col_x(n, k - 1, 2));
            }
            ids[3] = ap.add(r, col_v(k));
            ids[4] = ap.add(r, col_w(k));
            ids[5] = ap.add(r + 1, col_x(n, k, 1));
            if k > 0 {
                ids[6] = ap.add(r + 1, col_x(n, k - 1, 1));
                ids[7] = ap.add(r + 1, col_x(n, k - 1, 2));
            }
            ids[8] = ap.add(r + 1, col_v(k));
            ids[9] = ap.add(r + 1, col_w(k));
            ids[10] = ap.add(r + 2, col_x(n, k, 2));
            if k > 0 {
                ids[11] = ap.add(r + 2, col_x(n, k - 1, 2));
            }
            ids[12] = ap.add(r + 2, col_w(k));
            if k > 0 {
                ids[13] = ap.add(r, col_s(n));
                ids[14] = ap.add(r + 1, col_s(n));
                ids[15] = ap.add(r + 2, col_s(n));
            }
            l.dyn_ids.push(ids);
        }
        let mut row = 3 * n;
        for k in 0..n {
            let ids = [
                ap.add(row, col_v(k)),
                ap.add(row + 1, col_v(k)),
                ap.add(row + 2, col_w(k)),
                ap.add(row + 3, col_w(k)),
            ];
            l.box_ids.push(ids);
            row += 4;
        }
        l.sigma_row = row;
        l.sigma_ids = [ap.add(row, col_s(n)), ap.add(row + 1, col_s(n))];
        row += 2;
        let mut rate = |row: &mut usize, col: fn(usize) -> usize| {
            let base = *row;
            let mut v = Vec::with_capacity(n);
            for k in 0..n {
                let mut ids = [NONE; 4];
                ids[0] = ap.add(*row, col(k));
                ids[2] = ap.add(*row + 1, col(k));
                if k > 0 {
                    ids[1] = ap.add(*row, col(k - 1));
                    ids[3] = ap.add(*row + 1, col(k - 1));
                }
                v.push(ids);
                *row += 2;
            }
            (base, v)
        };
        if rate_v {
            l.rate_v = Some(rate(&mut row, col_v));
        }
        if rate_w {
            l.rate_w = Some(rate(&mut row, col_w));
        }
        l.obs_row = row;
        for k in 0..n {
            for _ in 0..k_slots {
                l.obs_ids
                    .push([ap.add(row, col_x(n, k, 0)), ap.add(row, col_x(n, k, 1))]);
                row += 1;
            }
        }
        let m_eq = 3 * n;
        let m_ineq = row - m_eq;
        (l, pp, ap, m_eq, m_ineq)
    }
}

/// A representative circle: centre at the step's start (m), velocity (m/s), radius with
/// buffer (m) — the detour search's moving circle, so the discs go to it as they are.
type Disc = MovingCircle;

/// The MPC of one vehicle: configuration, world, buffers and the QP workspace.
pub struct BarrierMpc {
    cfg: MpcConfig,
    limits: Limits,
    w: Weights,
    target: TargetMotion,
    discs: Vec<Disc>,
    obstacle_speed: f64,
    // per-step data (times from the step's start)
    h: Vec<f64>,
    h_try: Vec<f64>,
    x0: State,
    u_prev: (f64, f64),
    // iterates
    u: Vec<(f64, f64)>,
    xs: Vec<State>,
    u_try: Vec<(f64, f64)>,
    xs_try: Vec<State>,
    u_seed: Vec<(f64, f64)>,
    /// The warm iterate kept while cold seeds are re-scored (see [`MpcConfig::reseed`]).
    u_keep: Vec<(f64, f64)>,
    h_keep: Vec<f64>,
    /// The stages in force while the detour seed is scored on its own horizon.
    h_alt: Vec<f64>,
    /// The detour seed's search.
    detour: DetourSearch,
    z: Vec<f64>,
    near: Vec<(f64, Vec2)>,
    // previous solution: controls, stage lengths, caller time of its start
    prev_u: Vec<(f64, f64)>,
    prev_h: Vec<f64>,
    prev_t0: Option<f64>,
    /// How long the control in force before the step has been held (s): the slew
    /// budget of the first stage.
    rate0: f64,
    /// Quadratic terminal weight of the free-time objective (module doc).
    kappa: f64,
    /// Lower bound on the free horizon end (s from the step's start): the earliest
    /// meeting of a point at `v_max`, less the capture width. Keeps the step from the
    /// degenerate "give up" optimum of a soft terminal penalty (stop, shrink `T`).
    t_lb: f64,
    trust: f64,
    layout: Layout,
    ws: QpWorkspace,
    /// The structured solver (when `cfg.qp.solver` is [`QpSolver::Riccati`]).
    ipm: Option<Structured>,
}

/// The structured interior point on the MPC's QP: states `(x, y, θ)`, and the previous
/// controls `(v, ω)` as two more states when slew limits are rows (a slew row then
/// bounds `u_k` minus a state of node `k`).
enum Structured {
    Plain(OcpIpm<3, 2>),
    Rates(OcpIpm<5, 2>),
}

/// Rows per stage of the structured QP: stage `k < N` the 4 box rows of `u_k` and
/// 2 per slew limit, stages `k ≥ 1` the obstacle slots of node `k`.
fn structured_rows(n: usize, k_slots: usize, rate_rows: usize) -> Vec<usize> {
    (0..=n)
        .map(|k| {
            let controls = if k < n { 4 + rate_rows } else { 0 };
            let obstacles = if k >= 1 { k_slots } else { 0 };
            controls + obstacles
        })
        .collect()
}

/// Copies the QP of `ws` (entry ids of `l`) into the structured form (module doc of
/// [`super::ocp_qp`]): `u_k = (δv_k, δω_k)`, `x_{k+1}` = the clarabel columns of node
/// `k+1` (and `δu_k` as the slew states), `p = δσ`.
fn fill_structured<const NX: usize>(ipm: &mut OcpIpm<NX, 2>, l: &Layout, ws: &QpWorkspace) {
    let n = l.n;
    let (pv, av, q, b) = (&ws.p_vals, &ws.a_vals, &ws.q, &ws.b);
    let at = |id: usize| if id == NONE { 0.0 } else { av[id] };
    let qp = &mut ipm.qp;
    qp.x0 = nalgebra::SVector::zeros();
    for k in 0..n {
        qp.r[k] = nalgebra::Matrix2::new(pv[l.p_v[k]], 0.0, 0.0, pv[l.p_w[k]]);
        qp.ru[k] = nalgebra::Vector2::new(q[col_v(k)], q[col_w(k)]);
        // the acceleration term's (v_{k−1}, v_k) entry: v_{k−1} is slew state 3 of node k
        let mut sk = nalgebra::SMatrix::<f64, 2, NX>::zeros();
        if NX == 5 && l.p_dv[k] != NONE {
            sk[(0, 3)] = pv[l.p_dv[k]];
        }
        qp.s[k] = sk;
        let node = k + 1;
        let mut qk = nalgebra::SMatrix::<f64, NX, NX>::zeros();
        qk[(0, 0)] = pv[l.p_xx[k]];
        qk[(0, 1)] = pv[l.p_xy[k]];
        qk[(1, 0)] = pv[l.p_xy[k]];
        qk[(1, 1)] = pv[l.p_yy[k]];
        qk[(2, 2)] = pv[l.p_tt[k]];
        qp.q[node] = qk;
        let mut qx = nalgebra::SVector::<f64, NX>::zeros();
        let mut mk = nalgebra::SVector::<f64, NX>::zeros();
        for i in 0..3 {
            qx[i] = q[col_x(n, k, i)];
        }
        mk[0] = pv[l.p_xs[k]];
        mk[1] = pv[l.p_ys[k]];
        qp.qx[node] = qx;
        qp.m[node] = mk;
        // dynamics row r: x_{k+1,r} + Σ coeff·(others) = b_r
        let ids = l.dyn_ids[k];
        let mut a = nalgebra::SMatrix::<f64, NX, NX>::zeros();
        let mut bm = nalgebra::SMatrix::<f64, NX, 2>::zeros();
        a[(0, 0)] = -at(ids[1]);
        a[(0, 2)] = -at(ids[2]);
        bm[(0, 0)] = -at(ids[3]);
        bm[(0, 1)] = -at(ids[4]);
        a[(1, 1)] = -at(ids[6]);
        a[(1, 2)] = -at(ids[7]);
        bm[(1, 0)] = -at(ids[8]);
        bm[(1, 1)] = -at(ids[9]);
        a[(2, 2)] = -at(ids[11]);
        bm[(2, 1)] = -at(ids[12]);
        if NX == 5 {
            bm[(3, 0)] = 1.0;
            bm[(4, 1)] = 1.0;
        }
        qp.a[k] = a;
        qp.b[k] = bm;
        let mut g = nalgebra::SVector::<f64, NX>::zeros();
        let mut c = nalgebra::SVector::<f64, NX>::zeros();
        for i in 0..3 {
            g[i] = -at(ids[13 + i]);
            c[i] = b[3 * k + i];
        }
        qp.g[k] = g;
        qp.c[k] = c;
    }
    qp.p_hess = pv[l.p_ss];
    qp.p_lin = q[col_s(n)];
    let (hi, lo) = (b[l.sigma_row], -b[l.sigma_row + 1]);
    qp.p_lo = lo;
    qp.p_hi = hi;
    qp.p_fixed = (hi - lo <= 1e-12).then_some(0.0);
    let e2 = |i: usize, v: f64| {
        let mut d = nalgebra::Vector2::zeros();
        d[i] = v;
        d
    };
    for k in 0..=n {
        let mut i = qp.rows_of(k).start;
        let mut put = |rows: &mut Vec<Row<NX, 2>>, cx: nalgebra::SVector<f64, NX>, du, bound| {
            rows[i] = Row { cx, du, bound };
            i += 1;
        };
        let zx = nalgebra::SVector::<f64, NX>::zeros();
        if k < n {
            let bi = l.box_ids[k];
            let row = l.box_row + 4 * k;
            for j in 0..4 {
                put(&mut qp.rows, zx, e2(j / 2, av[bi[j]]), b[row + j]);
            }
            for (c, rl) in [(0, &l.rate_v), (1, &l.rate_w)] {
                if let Some((base, rids)) = rl {
                    let id = rids[k];
                    for j in 0..2 {
                        let mut cx = zx;
                        if k > 0 && NX == 5 {
                            cx[3 + c] = av[id[1 + 2 * j]];
                        }
                        put(&mut qp.rows, cx, e2(c, av[id[2 * j]]), b[base + 2 * k + j]);
                    }
                }
            }
        }
        if k >= 1 {
            for slot in 0..l.k_slots {
                let idx = (k - 1) * l.k_slots + slot;
                let ids = l.obs_ids[idx];
                let mut cx = zx;
                cx[0] = av[ids[0]];
                cx[1] = av[ids[1]];
                put(
                    &mut qp.rows,
                    cx,
                    nalgebra::Vector2::zeros(),
                    b[l.obs_row + idx],
                );
            }
        }
    }
}

/// Writes the structured solution into `x` (clarabel's columns).
fn read_structured<const NX: usize>(ipm: &OcpIpm<NX, 2>, l: &Layout, x: &mut [f64]) {
    let n = l.n;
    for k in 0..n {
        let u = ipm.inputs()[k];
        x[col_v(k)] = u[0];
        x[col_w(k)] = u[1];
        let s = ipm.states()[k + 1];
        for i in 0..3 {
            x[col_x(n, k, i)] = s[i];
        }
    }
    x[col_s(n)] = ipm.parameter();
}

/// Solves the QP of `ws` with the structured solver; the solution in `ws.x`.
fn solve_structured<const NX: usize>(
    ipm: &mut OcpIpm<NX, 2>,
    l: &Layout,
    ws: &mut QpWorkspace,
) -> QpOutcome {
    fill_structured(ipm, l, ws);
    let st = ipm.solve();
    let status = match st {
        IpmStatus::Solved => SolverStatus::Solved,
        IpmStatus::AlmostSolved => SolverStatus::AlmostSolved,
        IpmStatus::PrimalInfeasible => SolverStatus::PrimalInfeasible,
        IpmStatus::MaxIterations => SolverStatus::MaxIterations,
        IpmStatus::NumericalError => SolverStatus::NumericalError,
    };
    if matches!(st, IpmStatus::Solved | IpmStatus::AlmostSolved) {
        read_structured(ipm, l, &mut ws.x);
    }
    QpOutcome {
        status,
        iterations: ipm.iterations,
    }
}

impl BarrierMpc {
    /// An MPC over `obstacles.len()` obstacles (the QP structure is sized for that
    /// count; [`Self::set_world`] updates the world in place).
    pub fn new(
        cfg: MpcConfig,
        limits: Limits,
        weights: Weights,
        target: TargetMotion,
        obstacles: Vec<Obstacle>,
    ) -> Self {
        let n = cfg.horizon_steps.max(2);
        let k_slots = cfg.obstacle_slots.min(obstacles.len());
        let accel = cfg.acceleration_weight > 0.0;
        let (layout, pp, ap, m_eq, m_ineq) = Layout::build(
            n,
            k_slots,
            limits.a_max.is_some(),
            limits.alpha_max.is_some(),
            accel,
        );
        let ws = QpWorkspace::new(
            5 * n + 1,
            m_eq,
            m_ineq,
            &pp,
            &ap,
            cfg.reuse_workspace,
            cfg.qp,
        );
        let ipm = (cfg.qp.solver == QpSolver::Riccati).then(|| {
            let settings = IpmSettings {
                tolerance: cfg.qp.tolerance,
                max_iter: cfg.qp.max_iter,
            };
            let rate_rows =
                2 * (layout.rate_v.is_some() as usize + layout.rate_w.is_some() as usize);
            let rows = structured_rows(n, k_slots, rate_rows);
            if rate_rows > 0 || accel {
                Structured::Rates(OcpIpm::new(n, &rows, settings))
            } else {
                Structured::Plain(OcpIpm::new(n, &rows, settings))
            }
        });
        let mut mpc = Self {
            cfg: MpcConfig {
                horizon_steps: n,
                ..cfg
            },
            limits,
            w: weights,
            target,
            discs: Vec::with_capacity(obstacles.len()),
            obstacle_speed: 0.0,
            h: vec![0.0; n],
            h_try: vec![0.0; n],
            x0: State::default(),
            u_prev: (0.0, 0.0),
            u: vec![(0.0, 0.0); n],
            xs: vec![State::default(); n + 1],
            u_try: vec![(0.0, 0.0); n],
            xs_try: vec![State::default(); n + 1],
            u_seed: vec![(0.0, 0.0); n],
            u_keep: vec![(0.0, 0.0); n],
            h_keep: vec![0.0; n],
            h_alt: vec![0.0; n],
            detour: DetourSearch::with_capacity(obstacles.len()),
            z: vec![0.0; 5 * n + 1],
            near: Vec::with_capacity(obstacles.len()),
            prev_u: vec![(0.0, 0.0); n],
            prev_h: vec![0.0; n],
            prev_t0: None,
            rate0: cfg.update_period,
            kappa: 0.0,
            t_lb: 0.0,
            trust: 0.5,
            layout,
            ws,
            ipm,
        };
        mpc.set_world(&target, &obstacles);
        mpc
    }

    /// Number of obstacles the QP structure is sized for.
    pub fn obstacle_count(&self) -> usize {
        self.discs.len()
    }

    /// The configuration in force.
    pub fn config(&self) -> &MpcConfig {
        &self.cfg
    }

    /// Sets the world as it is at the next step's start: the target and the obstacles
    /// re-based to that instant (their `t = 0`).
    ///
    /// # Panics
    /// When `obstacles.len()` differs from [`Self::obstacle_count`] after the first
    /// call (the QP structure is sized for it; build a new MPC instead).
    pub fn set_world(&mut self, target: &TargetMotion, obstacles: &[Obstacle]) {
        assert!(
            self.discs.is_empty() || self.discs.len() == obstacles.len(),
            "BarrierMpc::set_world: {} obstacles for a structure of {}",
            obstacles.len(),
            self.discs.len()
        );
        self.target = *target;
        self.discs.clear();
        for o in obstacles {
            self.discs.push(MovingCircle {
                c0: o.center0(),
                vel: o.velocity(),
                r: o.representative_radius(),
            });
        }
        self.obstacle_speed = self.discs.iter().map(|d| d.vel.norm()).fold(0.0, f64::max);
    }

    /// Forgets the previous solution (the next step is a cold start).
    pub fn reset(&mut self) {
        self.prev_t0 = None;
        self.trust = 0.5;
    }

    /// QP solvers built so far (1 when the workspace is reused: the structured
    /// solver is built once by [`Self::new`], clarabel's on the first solve).
    pub fn workspace_builds(&self) -> usize {
        self.ws.builds + usize::from(self.ipm.is_some())
    }

    /// Solves the assembled QP with the configured solver.
    fn solve_qp(&mut self) -> QpOutcome {
        match self.ipm.as_mut() {
            Some(Structured::Plain(ipm)) => solve_structured(ipm, &self.layout, &mut self.ws),
            Some(Structured::Rates(ipm)) => solve_structured(ipm, &self.layout, &mut self.ws),
            None => self.ws.solve(),
        }
    }

    /// Controls of the last solution, one per stage (m/s, rad/s).
    pub fn controls(&self) -> &[(f64, f64)] {
        &self.u
    }

    /// Predicted states of the last solution at the nodes `0..=N`.
    pub fn states(&self) -> &[State] {
        &self.xs
    }

    /// Stage lengths of the last solution (s).
    pub fn stages(&self) -> &[f64] {
        &self.h
    }

    /// Whether the first update period of the last solution stays outside every
    /// representative circle (fine sub-samples).
    pub fn applied_period_clear(&self) -> bool {
        self.applied_clear(&self.u, &self.h)
    }

    fn free_time(&self) -> bool {
        self.cfg.objective == Objective::Intercept
    }
    fn v_hi(&self) -> f64 {
        self.limits.v_max * (1.0 - LIMIT_SHRINK)
    }
    fn w_hi(&self) -> f64 {
        self.limits.omega_max * (1.0 - LIMIT_SHRINK)
    }
    fn rate_dt(h: &[f64], k: usize, period: f64) -> f64 {
        if k == 0 {
            period
        } else {
            h[k - 1]
        }
    }

    /// Clamps a control sequence to the box and slew limits, in order.
    fn project(&self, u: &mut [(f64, f64)]) {
        self.project_on(&self.h, u);
    }

    /// [`Self::project`] on the stages `h` (the slew budget of stage `k ≥ 1` is
    /// `h[k−1]`, so scaling the stages changes it).
    fn project_on(&self, h: &[f64], u: &mut [(f64, f64)]) {
        let (vh, wh) = (self.v_hi(), self.w_hi());
        let mut prev = self.u_prev;
        for (k, c) in u.iter_mut().enumerate() {
            let dt = Self::rate_dt(h, k, self.rate0);
            let (mut v, mut w) = self.limits.clamp_with_rates(c.0, c.1, prev.0, prev.1, dt);
            v = v.clamp(0.0, vh);
            w = w.clamp(-wh, wh);
            *c = (v, w);
            prev = *c;
        }
    }

    /// Stage profile for a horizon of `t_rem` seconds: the first stage one update period
    /// (half the horizon when shorter), the others geometric (or uniform) so that the
    /// stages add up to `t_rem`.
    fn set_horizon(&mut self, t_rem: f64) {
        let n = self.cfg.horizon_steps;
        let floor = self.cfg.min_stage.min(self.cfg.update_period);
        let t_rem = t_rem
            .clamp(n as f64 * floor, self.cfg.max_horizon)
            .max(n as f64 * floor);
        let h0 = self.cfg.update_period.min(0.5 * t_rem).max(floor);
        self.h[0] = h0;
        let rest = (t_rem - h0).max((n - 1) as f64 * floor);
        if rest <= (n - 1) as f64 * h0 {
            let hk = rest / (n - 1) as f64;
            for k in 1..n {
                self.h[k] = hk;
            }
        } else {
            // h_k = h0·g^k, Σ_{k=1}^{n-1} = rest → bisection on g > 1.
            let sum = |g: f64| {
                let mut s = 0.0;
                let mut p = h0;
                for _ in 1..n {
                    p *= g;
                    s += p;
                }
                s
            };
            let (mut lo, mut hi) = (1.0, 2.0);
            while sum(hi) < rest && hi < 1e3 {
                hi *= 2.0;
            }
            for _ in 0..48 {
                let mid = 0.5 * (lo + hi);
                if sum(mid) < rest {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let g = 0.5 * (lo + hi);
            let scale = rest / sum(g);
            let mut p = h0;
            for k in 1..n {
                p *= g;
                self.h[k] = p * scale;
            }
        }
    }

    fn rollout(x0: &State, h: &[f64], u: &[(f64, f64)], xs: &mut [State]) {
        xs[0] = *x0;
        for k in 0..u.len() {
            xs[k + 1] = exact_step(&xs[k], u[k].0, u[k].1, h[k]);
        }
    }

    /// True cost of the controls `u` with stages `h` and states `xs`.
    fn cost(&self, u: &[(f64, f64)], h: &[f64], xs: &[State], merit: Merit) -> f64 {
        let n = self.cfg.horizon_steps;
        let (vm, wm) = (self.limits.v_max, self.limits.omega_max);
        let d_inf = self.cfg.influence_distance;
        let w_term = self.cfg.terminal_weight * self.w.wd;
        let delta = self.cfg.terminal_width.max(1e-6);
        let mut j = 0.0;
        let mut tau = 0.0;
        for k in 0..n {
            let hk = h[k];
            j += match self.cfg.objective {
                Objective::Intercept => {
                    hk * (self.w.wt + self.w.wv * (u[k].0 * u[k].0 + u[k].1 * u[k].1))
                }
                Objective::LogSpeed => {
                    let (bv, _, _) = control_barrier(u[k].0 / vm);
                    let (bw, _, _) = control_barrier(u[k].1 / wm);
                    hk * (self.w.wv * bv + self.w.wb * bw)
                }
            };
            tau += hk;
            let wk = 0.5 * (hk + if k + 1 < n { h[k + 1] } else { 0.0 });
            let p = xs[k + 1].position();
            let e2 = (p - self.target.position(tau)).norm_squared();
            j += wk * self.w.wd * e2;
            if k + 1 == n {
                j += w_term * ((e2 + delta * delta).sqrt() - delta) + self.kappa * e2;
            }
            for d in &self.discs {
                let s = ((p - d.center(tau)).norm() - d.r) / d_inf;
                let (phi, _, _) = match merit {
                    Merit::Strict => obstacle_barrier(s),
                    Merit::Relaxed => obstacle_barrier_relaxed(s),
                };
                j += wk * self.w.wb * phi;
            }
            if !j.is_finite() {
                return f64::INFINITY;
            }
        }
        j += self.acceleration_cost(u, h);
        if merit == Merit::Strict && !self.discs.is_empty() && !self.applied_clear(u, h) {
            return f64::INFINITY;
        }
        j
    }

    /// The acceleration term `wa Σ_k (v_k − v_{k−1})² / Δt_k` of the controls `u` on the
    /// stages `h` ([`MpcConfig::acceleration_weight`]).
    fn acceleration_cost(&self, u: &[(f64, f64)], h: &[f64]) -> f64 {
        let wa = self.cfg.acceleration_weight;
        if wa <= 0.0 {
            return 0.0;
        }
        let mut prev = self.u_prev.0;
        let mut j = 0.0;
        for (k, c) in u.iter().enumerate() {
            let dv = c.0 - prev;
            j += wa * dv * dv / self.accel_dt(h, k);
            prev = c.0;
        }
        j
    }

    /// How long `v_{k−1}` is held before stage `k` (s): the slew budget, floored at the
    /// shortest stage (a control that has just changed).
    fn accel_dt(&self, h: &[f64], k: usize) -> f64 {
        let floor = self.cfg.min_stage.min(self.cfg.update_period);
        Self::rate_dt(h, k, self.rate0).max(floor)
    }

    /// Whether the first update period of the plan (`u`, `h`) stays outside every
    /// representative circle on fine sub-samples.
    fn applied_clear(&self, u: &[(f64, f64)], h: &[f64]) -> bool {
        let mut s = self.x0;
        let mut t = 0.0;
        for k in 0..u.len() {
            if t >= self.cfg.update_period - 1e-12 {
                break;
            }
            let hk = h[k].min(self.cfg.update_period - t);
            let reach = (u[k].0.abs() + self.obstacle_speed) * hk;
            let m = ((reach / FINE_CHECK_STEP).ceil() as usize).clamp(1, 1000);
            let p0 = s.position();
            for d in &self.discs {
                if (p0 - d.center(t)).norm() - d.r > reach + 1e-9 {
                    continue;
                }
                for i in 1..=m {
                    let dt = hk * i as f64 / m as f64;
                    let p = exact_step(&s, u[k].0, u[k].1, dt).position();
                    if (p - d.center(t + dt)).norm() - d.r <= 0.0 {
                        return false;
                    }
                }
            }
            s = exact_step(&s, u[k].0, u[k].1, h[k]);
            t += h[k];
        }
        true
    }

    /// Shifts the previous solution (started at caller time `prev_t0`) to a step
    /// starting at `t0` into `u_seed`, on a new stage profile ending at the previous
    /// horizon end (or at `fixed_end`, s from `t0`). False when there is none to shift.
    fn shift_previous(&mut self, t0: f64, fixed_end: Option<f64>) -> bool {
        let Some(pt0) = self.prev_t0 else {
            return false;
        };
        let shift = t0 - pt0;
        if !(shift >= 0.0 && shift.is_finite()) {
            return false;
        }
        let n = self.cfg.horizon_steps;
        if shift == 0.0 && fixed_end.is_none() {
            // the same instant again: the previous solution as it is
            self.h.copy_from_slice(&self.prev_h);
            self.u_seed.copy_from_slice(&self.prev_u);
            return true;
        }
        if fixed_end.is_none() {
            return self.shift_exactly(shift);
        }
        let t_end = fixed_end.unwrap_or_else(|| self.prev_h.iter().sum::<f64>() - shift);
        self.set_horizon(t_end);
        let mut tk = 0.0;
        let mut i = 0;
        let mut start_i = -shift;
        for k in 0..n {
            let mid = tk + 0.5 * self.h[k];
            while i + 1 < n && mid >= start_i + self.prev_h[i] {
                start_i += self.prev_h[i];
                i += 1;
            }
            self.u_seed[k] = self.prev_u[i];
            tk += self.h[k];
        }
        true
    }

    /// The free-time shift: the previous plan from `shift` seconds on, on its own stages
    /// (the elapsed ones dropped, the one in progress shortened), the longest stages
    /// split in halves back to `N` — the same trajectory, so the real-time iteration
    /// keeps converging across steps. False when the plan ends within `shift`.
    fn shift_exactly(&mut self, shift: f64) -> bool {
        let n = self.cfg.horizon_steps;
        let floor = self.cfg.min_stage.min(self.cfg.update_period);
        let mut rest = shift;
        let mut m = 0;
        for i in 0..n {
            let hi = self.prev_h[i];
            if rest >= hi - 1e-12 {
                rest -= hi;
                continue;
            }
            self.h[m] = hi - rest;
            self.u_seed[m] = self.prev_u[i];
            rest = 0.0;
            m += 1;
        }
        if m == 0 || self.h[..m].iter().sum::<f64>() < n as f64 * floor {
            return false;
        }
        // a tiny first stage is merged into the next (same plan up to its control)
        if m > 1 && self.h[0] < floor {
            self.h[1] += self.h[0];
            for k in 0..m - 1 {
                self.h[k] = self.h[k + 1];
                self.u_seed[k] = self.u_seed[k + 1];
            }
            m -= 1;
        }
        // a first stage ending just short of the update period is stretched to it: the
        // period flown would otherwise end on a sliver of the next control (a speed
        // step held for a few milliseconds)
        let period = self.cfg.update_period;
        let sliver = (SLIVER * period).max(floor);
        if m > 1 && self.h[0] < period && self.h[0] > period - sliver {
            let d = period - self.h[0];
            if self.h[1] - d >= sliver {
                self.h[0] = period;
                self.h[1] -= d;
            }
        }
        while m < n {
            // split the longest stage
            let mut j = 0;
            for k in 1..m {
                if self.h[k] > self.h[j] {
                    j = k;
                }
            }
            for k in (j + 1..m).rev() {
                self.h[k + 1] = self.h[k];
                self.u_seed[k + 1] = self.u_seed[k];
            }
            self.h[j] *= 0.5;
            self.h[j + 1] = self.h[j];
            self.u_seed[j + 1] = self.u_seed[j];
            m += 1;
        }
        true
    }

    /// A guidance rollout toward `aim` at `speed`, heading `offset` (rad) off the line of
    /// sight over the first half; with `turn_first`, turning in place while the heading
    /// error exceeds 0.3 rad (a target behind: from rest the linearised dynamics
    /// cannot turn the path).
    fn guidance_seed(&mut self, offset: f64, aim: Vec2, speed: f64, turn_first: bool) {
        let n = self.cfg.horizon_steps;
        let mut s = self.x0;
        let mut prev = self.u_prev;
        for k in 0..n {
            let off = if k < n / 2 { offset } else { 0.0 };
            let d = aim - s.position();
            let bearing = d.y.atan2(d.x);
            let err = wrap_angle(bearing + off - s.theta);
            let run = if turn_first && err.abs() > 0.3 {
                0.0
            } else {
                speed
            };
            self.seed_stage(k, err, run, &mut s, &mut prev);
        }
    }

    /// One stage `k` of a guidance rollout: steering out the heading error `err` (rad)
    /// over the stage (at least 0.3 s), at speed `run`, within the limits and the slew
    /// rates from `prev`; writes `u_seed[k]` and advances `s` and `prev`.
    fn seed_stage(&mut self, k: usize, err: f64, run: f64, s: &mut State, prev: &mut (f64, f64)) {
        let wm = 0.95 * self.limits.omega_max;
        let w = (err / self.h[k].max(0.3)).clamp(-wm, wm);
        let (v, w) = self.limits.clamp_with_rates(
            run,
            w,
            prev.0,
            prev.1,
            Self::rate_dt(&self.h, k, self.rate0),
        );
        self.u_seed[k] = (v, w);
        *prev = (v, w);
        *s = exact_step(s, v, w, self.h[k]);
    }

    /// Scores the cold-start seeds on the current stages: guidance toward the meeting
    /// point at the cruise speed (with lateral offsets, straight away or turning
    /// first) and stopping (see [`Self::try_seed`]).
    fn cold_seeds(&mut self, state: &State, best: &mut Option<(Merit, f64, &'static str)>) {
        let vm = self.limits.v_max;
        let meet = earliest_meeting(state.position(), 0.8 * vm, &self.target, 0.0, 1e4);
        let t_n: f64 = self.h.iter().sum();
        let aim = match meet {
            Some(tm) => self.target.position(tm),
            None => self.target.position(t_n),
        };
        const OFFSETS: [(f64, &str, &str); 5] = [
            (0.0, "guide+0.0", "turn+0.0"),
            (0.5, "guide+0.5", "turn+0.5"),
            (-0.5, "guide-0.5", "turn-0.5"),
            (1.0, "guide+1.0", "turn+1.0"),
            (-1.0, "guide-1.0", "turn-1.0"),
        ];
        for (off, name, turn_name) in OFFSETS {
            self.guidance_seed(off, aim, 0.8 * vm, false);
            self.try_seed(name, best);
            self.guidance_seed(off, aim, 0.8 * vm, true);
            self.try_seed(turn_name, best);
        }
        if self.free_time() && !self.discs.is_empty() {
            self.detour_seed(state, vm, best);
        }
        self.u_seed.iter_mut().for_each(|c| *c = (0.0, 0.0));
        self.try_seed("stop", best);
    }

    /// The detour seed (scored with the cold seeds of the free-time objective whenever
    /// there are obstacles; the thesis objective's horizon is the caller's): the
    /// earliest way around the moving circles to the target at `speed`
    /// ([`super::detour`], kept [`DETOUR_MARGIN`] off), followed by a guidance rollout
    /// ([`Self::path_seed`]) on its own horizon (the meeting time, the turn in place
    /// onto the way included). The stages in force are restored unless it becomes the
    /// best seed.
    fn detour_seed(
        &mut self,
        state: &State,
        speed: f64,
        best: &mut Option<(Merit, f64, &'static str)>,
    ) {
        let p = state.position();
        let start = Departure {
            heading: state.theta,
            turn_rate: 0.95 * self.limits.omega_max,
            threshold: DETOUR_TURN_IN_PLACE,
        };
        let Some(t_meet) = self.detour.search(
            p,
            start,
            speed,
            &self.target,
            &self.discs,
            DETOUR_MARGIN,
            self.cfg.max_horizon,
        ) else {
            return;
        };
        self.h_alt.copy_from_slice(&self.h);
        self.set_horizon(t_meet);
        self.path_seed(speed);
        self.try_seed("detour", best);
        if !matches!(*best, Some((_, _, "detour"))) {
            self.h.copy_from_slice(&self.h_alt);
        }
    }

    /// A guidance rollout along `self.detour.waypoints` at `speed` into `u_seed`:
    /// at each stage it steers for the farthest waypoint in view (a segment clear of
    /// the buffered circles at that time by a quarter of the detour margin, or the
    /// current waypoint within half a stage's run), turning in place while the
    /// heading error exceeds [`DETOUR_TURN_IN_PLACE`] and otherwise driving at
    /// `speed · cos(error)`; past the last waypoint, for the target itself.
    fn path_seed(&mut self, speed: f64) {
        let n = self.cfg.horizon_steps;
        let mut s = self.x0;
        let mut prev = self.u_prev;
        let mut tau = 0.0;
        let mut j = 0;
        let last = self.detour.waypoints.len() - 1;
        for k in 0..n {
            let p = s.position();
            let in_view = |q: Vec2, discs: &[Disc]| {
                discs
                    .iter()
                    .all(|d| segment_clear(p, q, d.center(tau), d.r + 0.25 * DETOUR_MARGIN))
            };
            let reach = (0.5 * speed * self.h[k]).max(0.1);
            while j < last
                && ((self.detour.waypoints[j] - p).norm() < reach
                    || in_view(self.detour.waypoints[j + 1], &self.discs))
            {
                j += 1;
            }
            let mut aim = self.detour.waypoints[j];
            if j == last && (aim - p).norm() < 0.1 {
                aim = self.target.position(tau + self.h[k]);
            }
            let d = aim - p;
            let err = wrap_angle(d.y.atan2(d.x) - s.theta);
            let run = if err.abs() > DETOUR_TURN_IN_PLACE {
                0.0
            } else {
                speed * err.cos()
            };
            self.seed_stage(k, err, run, &mut s, &mut prev);
            tau += self.h[k];
        }
    }

    /// [`MpcConfig::reseed`]: with a strictly feasible warm seed in `best` (and in
    /// `u`, on the shifted stages `h`), scores the warm controls re-timed to the
    /// horizon re-predicted from `state` (the cold start's prediction: meeting at
    /// `v_max` plus half the turn) and the cold seeds on that horizon, under the same
    /// merit. The best of them replaces the warm seed (its controls in `u`, its stages
    /// in `h`) when strictly feasible and cheaper than [`RESEED_RATIO`] times the warm
    /// cost; otherwise `u` and `h` are restored. Returns whether it replaced it.
    fn reseed(&mut self, state: &State, best: &mut Option<(Merit, f64, &'static str)>) -> bool {
        let Some((Merit::Strict, warm_cost, _)) = *best else {
            return false;
        };
        let t_warm: f64 = self.h.iter().sum();
        let t_alt = predict_intercept(
            state,
            self.limits.v_max,
            self.limits.omega_max,
            &self.target,
            0.5,
        );
        if !(t_alt.is_finite() && t_alt < self.cfg.max_horizon) {
            return false;
        }
        self.u_keep.copy_from_slice(&self.u);
        self.h_keep.copy_from_slice(&self.h);
        self.set_horizon(t_alt);
        let mut alt: Option<(Merit, f64, &'static str)> = None;
        // the warm controls on the re-predicted stages (when they differ)
        if (t_alt - t_warm).abs() > 1e-9 * t_warm.max(1.0) {
            self.u_seed.copy_from_slice(&self.u_keep);
            self.try_seed("retimed", &mut alt);
        }
        self.cold_seeds(state, &mut alt);
        match alt {
            Some((Merit::Strict, c, name)) if c < RESEED_RATIO * warm_cost => {
                *best = Some((Merit::Strict, c, name));
                true
            }
            _ => {
                self.u.copy_from_slice(&self.u_keep);
                self.h.copy_from_slice(&self.h_keep);
                false
            }
        }
    }

    /// Scores `u_seed` (projected); keeps it in `u` when it beats `best` under the
    /// strict merit, or under the relaxed one while no strict seed is known.
    fn try_seed(&mut self, name: &'static str, best: &mut Option<(Merit, f64, &'static str)>) {
        let mut u = std::mem::take(&mut self.u_seed);
        self.project(&mut u);
        Self::rollout(&self.x0, &self.h, &u, &mut self.xs_try);
        let strict = self.cost(&u, &self.h, &self.xs_try, Merit::Strict);
        let cand = if strict.is_finite() {
            Some((Merit::Strict, strict))
        } else {
            let r = self.cost(&u, &self.h, &self.xs_try, Merit::Relaxed);
            r.is_finite().then_some((Merit::Relaxed, r))
        };
        if let Some((m, c)) = cand {
            let better = match best {
                None => true,
                Some((bm, bc, _)) => {
                    (m == Merit::Strict && *bm == Merit::Relaxed) || (m == *bm && c < *bc)
                }
            };
            if better {
                *best = Some((m, c, name));
                self.u.copy_from_slice(&u);
            }
        }
        self.u_seed = u;
    }

    /// Solves one MPC step from `state` at caller time `t0` (s; only differences of
    /// successive `t0` are used, to shift the previous solution), the control in force
    /// being `u_prev`, in the world of the last [`Self::set_world`] (re-based to `t0`).
    /// `held` (s) is how long `u_prev` has been held at `t0`: the slew budget of the
    /// first stage. `t_end` (s from `t0`) is the horizon end of the thesis objective,
    /// and the cold start's guess of the intercept objective (which then optimises it).
    pub fn step(
        &mut self,
        state: &State,
        t0: f64,
        u_prev: (f64, f64),
        held: f64,
        t_end: f64,
    ) -> StepReport {
        let n = self.cfg.horizon_steps;
        self.x0 = *state;
        self.u_prev = self.limits.clamp(u_prev.0, u_prev.1);
        self.rate0 = if held.is_finite() {
            held.max(1e-9)
        } else {
            self.cfg.update_period
        };
        let mut best: Option<(Merit, f64, &'static str)> = None;
        let fixed_end = (!self.free_time()).then_some(t_end);
        // a previous solution that cannot be shifted (its plan ended within the shift)
        // still makes this a step of a running loop: two SQP iterations, not four
        let running = self.cfg.warm_start && self.prev_t0.is_some();
        let warm = self.cfg.warm_start && self.shift_previous(t0, fixed_end);
        if !warm {
            // a free-time cold step (also when the previous plan ended within the
            // shift: a near miss) starts no shorter than the re-predicted intercept,
            // or it would score its seeds on a horizon already over
            let t_cold = if self.free_time() {
                t_end.max(predict_intercept(
                    state,
                    self.limits.v_max,
                    self.limits.omega_max,
                    &self.target,
                    0.5,
                ))
            } else {
                t_end
            };
            self.set_horizon(t_cold);
        }
        self.t_lb = if self.free_time() {
            let vm = self.limits.v_max;
            earliest_meeting(
                state.position(),
                vm,
                &self.target,
                0.0,
                self.cfg.max_horizon,
            )
            .map_or(0.0, |t| (0.98 * t - self.cfg.terminal_width / vm).max(0.0))
        } else {
            0.0
        };
        self.kappa = if self.free_time() {
            (self.w.wd * self.h.iter().sum::<f64>()).max(
                KAPPA_SHARE * self.cfg.terminal_weight * self.w.wd
                    / self.cfg.terminal_width.max(1e-6),
            )
        } else {
            0.0
        };
        if warm {
            self.try_seed("warm", &mut best);
        }
        let warm_ok = matches!(best, Some((Merit::Strict, _, _)));
        let mut reseeded = false;
        if !warm_ok {
            self.cold_seeds(state, &mut best);
        } else if self.cfg.reseed && self.free_time() {
            reseeded = self.reseed(state, &mut best);
        }
        let iters = if warm_ok && !reseeded {
            self.cfg.sqp_iterations
        } else if warm || running {
            2 * self.cfg.sqp_iterations
        } else {
            4 * self.cfg.sqp_iterations
        };
        let (seed, out) = match best {
            Some((m, c, name)) => {
                Self::rollout(&self.x0, &self.h, &self.u, &mut self.xs);
                (name, self.sqp(m, c, iters))
            }
            None => {
                // nothing finite even on the relaxed barrier: stop
                self.u.iter_mut().for_each(|c| *c = (0.0, 0.0));
                let mut u = std::mem::take(&mut self.u);
                self.project(&mut u);
                self.u = u;
                Self::rollout(&self.x0, &self.h, &self.u, &mut self.xs);
                (
                    "stop",
                    SqpOutcome {
                        cost: f64::INFINITY,
                        merit: Merit::Relaxed,
                        iterations: 0,
                        qp_iterations: 0,
                        status: "not_run",
                    },
                )
            }
        };
        let feasible = out.merit == Merit::Strict && out.cost.is_finite();
        self.prev_u.copy_from_slice(&self.u);
        self.prev_h.copy_from_slice(&self.h);
        self.prev_t0 = Some(t0);
        let horizon: f64 = self.h.iter().sum();
        let terminal_error = (self.xs[n].position() - self.target.position(horizon)).norm();
        StepReport {
            v: self.u[0].0,
            omega: self.u[0].1,
            iterations: out.iterations,
            qp_iterations: out.qp_iterations,
            qp_status: out.status,
            cost: out.cost,
            feasible,
            seed,
            horizon,
            terminal_error,
        }
    }

    /// SQP from the current iterate `self.u` (cost `j0` under `merit`).
    fn sqp(&mut self, mut merit: Merit, j0: f64, max_iter: usize) -> SqpOutcome {
        let n = self.cfg.horizon_steps;
        let mut j = j0;
        let mut iterations = 0;
        let mut qp_iterations = 0usize;
        let mut last_status = "not_run";
        for _ in 0..max_iter {
            if !j.is_finite() {
                break;
            }
            self.assemble(merit);
            let out = self.solve_qp();
            iterations += 1;
            qp_iterations += out.iterations as usize;
            last_status = status_name(out.status);
            if !out.usable() {
                self.trust = (self.trust * 0.25).max(0.02);
                break;
            }
            self.z.copy_from_slice(&self.ws.x);
            let quad = self.ws_quad();
            let lin: f64 = self.ws.q.iter().zip(&self.z).map(|(a, b)| a * b).sum();
            let model_decrease = -(lin + quad);
            if model_decrease <= 1e-9 * (1.0 + j.abs()) {
                break;
            }
            let mut accepted = None;
            let ds = self.z[col_s(n)];
            for &alpha in &ALPHAS {
                let sigma = 1.0 + alpha * ds;
                self.h_try[0] = self.h[0];
                for k in 1..n {
                    self.h_try[k] = self.h[k] * sigma;
                }
                for k in 0..n {
                    self.u_try[k] = (
                        self.u[k].0 + alpha * self.z[col_v(k)],
                        self.u[k].1 + alpha * self.z[col_w(k)],
                    );
                }
                // box and slew limits on the trial stages (σ scales the slew budgets)
                let mut u = std::mem::take(&mut self.u_try);
                self.project_on(&self.h_try, &mut u);
                self.u_try = u;
                Self::rollout(&self.x0, &self.h_try, &self.u_try, &mut self.xs_try);
                let jt = self.cost(&self.u_try, &self.h_try, &self.xs_try, merit);
                if jt.is_finite() && jt <= j - 1e-4 * alpha * model_decrease {
                    accepted = Some((alpha, jt));
                    break;
                }
            }
            match accepted {
                Some((alpha, jt)) => {
                    if alpha == 1.0 && j - jt >= 0.5 * model_decrease {
                        self.trust = (self.trust * 2.0).min(1.0);
                    } else if alpha < 0.5 {
                        self.trust = (self.trust * 0.5).max(0.02);
                    }
                    std::mem::swap(&mut self.u, &mut self.u_try);
                    std::mem::swap(&mut self.xs, &mut self.xs_try);
                    std::mem::swap(&mut self.h, &mut self.h_try);
                    j = jt;
                    if merit == Merit::Relaxed {
                        let js = self.cost(&self.u, &self.h, &self.xs, Merit::Strict);
                        if js.is_finite() {
                            merit = Merit::Strict;
                            j = js;
                        }
                    }
                }
                None => {
                    self.trust = (self.trust * 0.25).max(0.02);
                    if self.trust <= 0.02 {
                        break;
                    }
                }
            }
        }
        SqpOutcome {
            cost: j,
            merit,
            iterations,
            qp_iterations,
            status: last_status,
        }
    }

    fn ws_quad(&self) -> f64 {
        let l = &self.layout;
        let p = &self.ws.p_vals;
        let z = &self.z;
        let n = l.n;
        let mut s = 0.0;
        for k in 0..n {
            let (zv, zw) = (z[col_v(k)], z[col_w(k)]);
            let (zx, zy, zt) = (z[col_x(n, k, 0)], z[col_x(n, k, 1)], z[col_x(n, k, 2)]);
            s += 0.5 * (p[l.p_v[k]] * zv * zv + p[l.p_w[k]] * zw * zw);
            s += 0.5 * (p[l.p_xx[k]] * zx * zx + p[l.p_yy[k]] * zy * zy + p[l.p_tt[k]] * zt * zt);
            s += p[l.p_xy[k]] * zx * zy;
            s += (p[l.p_xs[k]] * zx + p[l.p_ys[k]] * zy) * z[col_s(n)];
            if l.p_dv[k] != NONE {
                s += p[l.p_dv[k]] * z[col_v(k - 1)] * zv;
            }
        }
        let zs = z[col_s(n)];
        s + 0.5 * p[l.p_ss] * zs * zs
    }

    /// Fills the QP data around the current iterate (`u`, `h`, `xs`; `σ = 1`).
    fn assemble(&mut self, merit: Merit) {
        let n = self.cfg.horizon_steps;
        let (vm, wm) = (self.limits.v_max, self.limits.omega_max);
        let d_inf = self.cfg.influence_distance;
        let w_term = self.cfg.terminal_weight * self.w.wd;
        let delta = self.cfg.terminal_width.max(1e-6);
        let (vh, wh) = (self.v_hi(), self.w_hi());
        let tr = self.trust;
        let free = self.free_time();
        let kappa = self.kappa;
        let (wt, wd, wv, wb) = (self.w.wt, self.w.wd, self.w.wv, self.w.wb);
        let mu = 1e-6;
        let l = &self.layout;
        let ws = &mut self.ws;
        ws.q.iter_mut().for_each(|x| *x = 0.0);
        ws.b.iter_mut().for_each(|x| *x = 0.0);
        // σ: ∂h_k/∂σ = h_k for k ≥ 1 (σ = 1 at the iterate)
        let scaled: f64 = self.h[1..].iter().sum();
        let mut q_s = if free { wt * scaled } else { 0.0 };
        let mut p_s = 1e-6;
        let mut tau = 0.0;
        // ∂τ_k/∂σ for the node k+1 in the loop
        let mut dtau = 0.0;
        for k in 0..n {
            let h = self.h[k];
            let dh = if k > 0 { h } else { 0.0 };
            let (v, w) = self.u[k];
            match self.cfg.objective {
                Objective::Intercept => {
                    ws.p_vals[l.p_v[k]] = 2.0 * h * wv + mu;
                    ws.p_vals[l.p_w[k]] = 2.0 * h * wv + mu;
                    ws.q[col_v(k)] = 2.0 * h * wv * v;
                    ws.q[col_w(k)] = 2.0 * h * wv * w;
                    q_s += dh * wv * (v * v + w * w);
                }
                Objective::LogSpeed => {
                    let (_, gv, hv) = control_barrier(v / vm);
                    let (_, gw, hw) = control_barrier(w / wm);
                    ws.p_vals[l.p_v[k]] = h * wv * hv / (vm * vm) + mu;
                    ws.p_vals[l.p_w[k]] = h * wb * hw / (wm * wm) + mu;
                    ws.q[col_v(k)] = h * wv * gv / vm;
                    ws.q[col_w(k)] = h * wb * gw / wm;
                }
            }
            tau += h;
            dtau += dh;
            let next = if k + 1 < n { self.h[k + 1] } else { 0.0 };
            let wk = 0.5 * (h + next);
            let dwk = 0.5 * (dh + next);
            // tracking (Gauss–Newton, exact for a quadratic in p)
            let p = self.xs[k + 1].position();
            let e = p - self.target.position(tau);
            let vt = self.target.velocity(tau);
            let mut l_k = wd * e.norm_squared();
            let (mut hxx, mut hxy, mut hyy) = (2.0 * wk * wd, 0.0, 2.0 * wk * wd);
            let mut g = 2.0 * wk * wd * e;
            let mut dl_dt = -2.0 * wd * e.dot(&vt);
            if k + 1 == n {
                // pseudo-Huber terminal penalty: exact (PSD) Hessian
                let rho = (e.norm_squared() + delta * delta).sqrt();
                let c = w_term / rho;
                let c3 = w_term / (rho * rho * rho);
                hxx += c - c3 * e.x * e.x + 2.0 * kappa;
                hxy += -c3 * e.x * e.y;
                hyy += c - c3 * e.y * e.y + 2.0 * kappa;
                let gt = w_term * e / rho + 2.0 * kappa * e;
                g += gt;
                q_s += -gt.dot(&vt) * dtau;
            }
            // Gauss–Newton in σ: the terms depend on p − p_tgt(τ(σ)), so their
            // (p, σ) and (σ, σ) blocks follow from the p-Hessian and the target's
            // velocity: −H·v_tgt·dτ and dτ²·v_tgtᵀ H v_tgt (likewise per obstacle)
            let hv = Vec2::new(hxx * vt.x + hxy * vt.y, hxy * vt.x + hyy * vt.y);
            let mut cross = -dtau * hv;
            p_s += dtau * dtau * vt.dot(&hv);
            self.near.clear();
            for d in &self.discs {
                let r = p - d.center(tau);
                let dist = r.norm();
                let nrm = if dist > 1e-12 {
                    r / dist
                } else {
                    Vec2::new(1.0, 0.0)
                };
                let s = (dist - d.r) / d_inf;
                let (phi, g1, h2) = match merit {
                    Merit::Strict => obstacle_barrier(s),
                    Merit::Relaxed => obstacle_barrier_relaxed(s),
                };
                if s < 1.0 && phi.is_finite() && g1.is_finite() && h2.is_finite() {
                    let c1 = wk * wb * g1 / d_inf;
                    let c2 = wk * wb * h2 / (d_inf * d_inf);
                    g += c1 * nrm;
                    hxx += c2 * nrm.x * nrm.x;
                    hxy += c2 * nrm.x * nrm.y;
                    hyy += c2 * nrm.y * nrm.y;
                    let nv = nrm.dot(&d.vel);
                    cross += -dtau * c2 * nv * nrm;
                    p_s += dtau * dtau * c2 * nv * nv;
                    l_k += wb * phi;
                    dl_dt += -wb * g1 / d_inf * nrm.dot(&d.vel);
                }
                if dist > d.r {
                    self.near.push((dist - d.r, nrm));
                }
            }
            q_s += dwk * l_k + wk * dl_dt * dtau;
            ws.p_vals[l.p_xx[k]] = hxx + 1e-9;
            ws.p_vals[l.p_xy[k]] = hxy;
            ws.p_vals[l.p_yy[k]] = hyy + 1e-9;
            ws.p_vals[l.p_tt[k]] = 1e-9;
            ws.p_vals[l.p_xs[k]] = cross.x;
            ws.p_vals[l.p_ys[k]] = cross.y;
            ws.q[col_x(n, k, 0)] = g.x;
            ws.q[col_x(n, k, 1)] = g.y;
            // obstacle rows: K nearest strictly feasible obstacles
            if l.k_slots > 0 {
                let kk = l.k_slots.min(self.near.len());
                if kk > 0 && kk < self.near.len() {
                    self.near
                        .select_nth_unstable_by(kk - 1, |a, b| a.0.total_cmp(&b.0));
                }
                for slot in 0..l.k_slots {
                    let idx = k * l.k_slots + slot;
                    let ids = l.obs_ids[idx];
                    let row = l.obs_row + idx;
                    if let Some(&(margin, nrm)) = self.near.get(slot).filter(|_| slot < kk) {
                        ws.a_vals[ids[0]] = -nrm.x;
                        ws.a_vals[ids[1]] = -nrm.y;
                        ws.b[row] = (1.0 - FRACTION_TO_BOUNDARY) * margin;
                    } else {
                        ws.a_vals[ids[0]] = 0.0;
                        ws.a_vals[ids[1]] = 0.0;
                        ws.b[row] = 1.0;
                    }
                }
            }
            // dynamics
            let xk = &self.xs[k];
            let th1 = self.xs[k + 1].theta;
            let (gx, gy, dgx, dgy) = arc_terms(xk.theta, w, h);
            let ids = l.dyn_ids[k];
            let set = |vals: &mut Vec<f64>, id: usize, val: f64| {
                if id != NONE {
                    vals[id] = val;
                }
            };
            set(&mut ws.a_vals, ids[0], 1.0);
            set(&mut ws.a_vals, ids[1], -1.0);
            set(&mut ws.a_vals, ids[2], v * gy);
            set(&mut ws.a_vals, ids[3], -gx);
            set(&mut ws.a_vals, ids[4], -v * dgx);
            set(&mut ws.a_vals, ids[5], 1.0);
            set(&mut ws.a_vals, ids[6], -1.0);
            set(&mut ws.a_vals, ids[7], -v * gx);
            set(&mut ws.a_vals, ids[8], -gy);
            set(&mut ws.a_vals, ids[9], -v * dgy);
            set(&mut ws.a_vals, ids[10], 1.0);
            set(&mut ws.a_vals, ids[11], -1.0);
            set(&mut ws.a_vals, ids[12], -h);
            set(&mut ws.a_vals, ids[13], -dh * v * th1.cos());
            set(&mut ws.a_vals, ids[14], -dh * v * th1.sin());
            set(&mut ws.a_vals, ids[15], -dh * w);
            // box ∩ trust region
            let (vlo, vhi) = ((v - tr * vm).max(0.0), (v + tr * vm).min(vh));
            let (wlo, whi) = ((w - tr * wm).max(-wh), (w + tr * wm).min(wh));
            let bi = l.box_ids[k];
            let row = l.box_row + 4 * k;
            ws.a_vals[bi[0]] = 1.0;
            ws.a_vals[bi[1]] = -1.0;
            ws.a_vals[bi[2]] = 1.0;
            ws.a_vals[bi[3]] = -1.0;
            ws.b[row] = (vhi - v).max(0.0);
            ws.b[row + 1] = (v - vlo).max(0.0);
            ws.b[row + 2] = (whi - w).max(0.0);
            ws.b[row + 3] = (w - wlo).max(0.0);
        }
        // σ rows: trust region, shortest stage, longest horizon
        ws.p_vals[l.p_ss] = p_s;
        ws.q[col_s(n)] = q_s;
        ws.a_vals[l.sigma_ids[0]] = 1.0;
        ws.a_vals[l.sigma_ids[1]] = -1.0;
        let (s_lo, s_hi) = if free && scaled > 0.0 {
            let floor = self.cfg.min_stage.min(self.cfg.update_period);
            let shortest = self.h[1..].iter().copied().fold(f64::INFINITY, f64::min);
            let lo = (floor / shortest - 1.0)
                .max((self.t_lb - self.h[0]) / scaled - 1.0)
                .max(-SIGMA_STEP * tr)
                .min(0.0);
            let hi = ((self.cfg.max_horizon - self.h[0]) / scaled - 1.0)
                .min(SIGMA_STEP * tr)
                .max(0.0);
            (lo, hi)
        } else {
            (0.0, 0.0)
        };
        ws.b[l.sigma_row] = s_hi;
        ws.b[l.sigma_row + 1] = -s_lo;
        // slew-rate rows
        let period = self.rate0;
        let fill_rate = |ws: &mut QpWorkspace,
                         rl: &(usize, Vec<[usize; 4]>),
                         lim: f64,
                         get: &dyn Fn(usize) -> f64,
                         prev0: f64| {
            let (base, ids) = rl;
            for (k, &id) in ids.iter().enumerate().take(n) {
                let cur = get(k);
                let before = if k == 0 { prev0 } else { get(k - 1) };
                let diff = cur - before;
                let cap = lim * Self::rate_dt(&self.h, k, period);
                ws.a_vals[id[0]] = 1.0;
                ws.a_vals[id[2]] = -1.0;
                if id[1] != NONE {
                    ws.a_vals[id[1]] = -1.0;
                    ws.a_vals[id[3]] = 1.0;
                }
                ws.b[base + 2 * k] = (cap - diff).max(0.0);
                ws.b[base + 2 * k + 1] = (cap + diff).max(0.0);
            }
        };
        let u = &self.u;
        if let (Some(rl), Some(a)) = (l.rate_v.as_ref(), self.limits.a_max) {
            fill_rate(ws, rl, a, &|k| u[k].0, self.u_prev.0);
        }
        if let (Some(rl), Some(a)) = (l.rate_w.as_ref(), self.limits.alpha_max) {
            fill_rate(ws, rl, a, &|k| u[k].1, self.u_prev.1);
        }
        self.assemble_acceleration();
    }

    /// Adds the acceleration term `wa Σ (v_k − v_{k−1})²/Δt_k` to the assembled QP:
    /// exact in the controls; in `σ` (which scales `Δt_k = h_{k−1}` for `k ≥ 2`) its
    /// gradient and a Gauss–Newton curvature.
    fn assemble_acceleration(&mut self) {
        let wa = self.cfg.acceleration_weight;
        if wa <= 0.0 {
            return;
        }
        let n = self.cfg.horizon_steps;
        let free = self.free_time();
        let l = &self.layout;
        let mut prev = self.u_prev.0;
        for k in 0..n {
            let w = wa / self.accel_dt(&self.h, k);
            let v = self.u[k].0;
            let dv = v - prev;
            let ws = &mut self.ws;
            ws.p_vals[l.p_v[k]] += 2.0 * w;
            ws.q[col_v(k)] += 2.0 * w * dv;
            if k >= 1 {
                ws.p_vals[l.p_v[k - 1]] += 2.0 * w;
                ws.p_vals[l.p_dv[k]] = -2.0 * w;
                ws.q[col_v(k - 1)] -= 2.0 * w * dv;
            }
            if free && k >= 2 {
                ws.q[col_s(n)] -= w * dv * dv;
                ws.p_vals[l.p_ss] += 2.0 * w * dv * dv;
            }
            prev = v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn barriers_grow_without_bound() {
        assert_eq!(obstacle_barrier(1.0).0, 0.0);
        assert_eq!(obstacle_barrier(2.0).0, 0.0);
        assert!(obstacle_barrier(1e-8).0 > 17.0);
        assert!(obstacle_barrier(0.0).0.is_infinite());
        assert!(control_barrier(1.0).0.is_infinite());
        assert!(control_barrier(0.999_999).0 > 13.0);
        // C¹ at the influence edge
        let (f, g, _) = obstacle_barrier(1.0 - 1e-9);
        assert!(f.abs() < 1e-12 && g.abs() < 1e-6);
        // relaxed extension is continuous and finite inside
        let (a, _, _) = obstacle_barrier_relaxed(RELAX_DELTA);
        let (b, _, _) = obstacle_barrier_relaxed(RELAX_DELTA - 1e-12);
        assert!((a - b).abs() < 1e-6);
        assert!(obstacle_barrier_relaxed(-0.5).0.is_finite());
    }

    #[test]
    fn control_barrier_derivatives_match_finite_differences() {
        for &r in &[0.0, 0.3, -0.7, 0.95] {
            let (_, g, h) = control_barrier(r);
            let e = 1e-6;
            let gn = (control_barrier(r + e).0 - control_barrier(r - e).0) / (2.0 * e);
            let hn = (control_barrier(r + e).1 - control_barrier(r - e).1) / (2.0 * e);
            assert!((g - gn).abs() < 1e-5 * (1.0 + g.abs()), "{r}: {g} vs {gn}");
            assert!((h - hn).abs() < 1e-4 * (1.0 + h.abs()), "{r}: {h} vs {hn}");
        }
    }

    #[test]
    fn arc_terms_match_exact_step() {
        for &(th, w, h) in &[
            (0.3, 1.2, 0.4),
            (-2.0, 1e-5, 0.3),
            (1.0, -2.0, 0.1),
            (0.0, 0.0, 0.5),
        ] {
            let s = State::at_rest(0.0, 0.0, th);
            let e = exact_step(&s, 1.0, w, h);
            let (gx, gy, dgx, dgy) = arc_terms(th, w, h);
            assert!((gx - e.x).abs() < 1e-9 && (gy - e.y).abs() < 1e-9);
            let eps = 1e-5;
            let a = exact_step(&s, 1.0, w + eps, h);
            let b = exact_step(&s, 1.0, w - eps, h);
            assert!((dgx - (a.x - b.x) / (2.0 * eps)).abs() < 1e-6);
            assert!((dgy - (a.y - b.y) / (2.0 * eps)).abs() < 1e-6);
        }
    }

    /// An MPC with the default configuration, limits and weights and no obstacles.
    fn default_mpc(target: TargetMotion) -> BarrierMpc {
        BarrierMpc::new(
            MpcConfig::default(),
            Limits::default(),
            Weights::default(),
            target,
            vec![],
        )
    }

    #[test]
    fn horizon_ends_at_t_end() {
        let mut mpc = default_mpc(TargetMotion::stationary(5.0, 0.0));
        mpc.set_horizon(8.0);
        let total: f64 = mpc.h.iter().sum();
        assert!((total - 8.0).abs() < 1e-9);
        assert!((mpc.h[0] - 0.1).abs() < 1e-12);
        assert!(mpc.h.windows(2).all(|w| w[1] >= w[0] - 1e-12));
        mpc.set_horizon(0.05);
        let total: f64 = mpc.h.iter().sum();
        assert!((total - 0.05).abs() < 1e-9 && mpc.h[1] >= 0.001 - 1e-12);
    }

    #[test]
    fn one_step_heads_for_a_stationary_target() {
        let mut mpc = default_mpc(TargetMotion::stationary(0.0, 4.0));
        let s = State::at_rest(0.0, 0.0, 0.0);
        let r = mpc.step(&s, 0.0, (0.0, 0.0), 0.1, 5.0);
        assert!(r.feasible && r.iterations >= 1);
        assert!(r.omega > 0.1, "turns left toward +y: {r:?}");
        // a few real-time steps converge onto the target
        let mut st = s;
        for i in 1..6 {
            let (v, w) = mpc.controls()[0];
            st = exact_step(&st, v, w, 0.1);
            st.v = v;
            st.omega = w;
            mpc.step(&st, 0.1 * i as f64, (v, w), 0.1, 5.0);
        }
        let last = mpc.states().last().unwrap().position();
        assert!((last - Vec2::new(0.0, 4.0)).norm() < 0.1, "{last:?}");
    }
}
