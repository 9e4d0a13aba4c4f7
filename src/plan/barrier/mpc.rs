//! One shrinking-horizon step of the integrated log-barrier controller (chapter 5).
//!
//! **Cost over the horizon** (stages `k = 0..N−1` of length `h_k`, node `k+1` at time
//! `t_{k+1}`, controls `(v_k, ω_k)` held over stage `k`):
//!
//! ```text
//! J = Σ_k h_k [ wd‖p_{k+1} − p_tgt(t_{k+1})‖²
//!             + wb ( −ln(1 − (ω_k/ω_max)²) + Σ_j φ(s_j,k+1) )
//!             + wv ( −ln(1 − (v_k/v_max)²) ) ]
//!     + w_T (√(‖p_N − p_tgt(t_N)‖² + δ²) − δ),   w_T = terminal_weight · wd
//! ```
//!
//! The terminal term stands for the intercept condition `p(T) = p_tgt(T)` at the
//! predicted intercept: a pseudo-Huber penalty of width `δ` (the capture radius), i.e.
//! quadratic with curvature `w_T/δ` near the target (a firm pull into the capture
//! radius, no creeping) and linear (slope `w_T`) far from it, so that while the target
//! is far the terminal pull does not swamp the obstacle barrier.
//!
//! with the obstacle margin `s = (d − r_rep)/d_inf` (distance `d` to the moving
//! representative centre predicted at its velocity, `r_rep` its radius with buffer,
//! `d_inf` the influence distance) and `φ(s) = −ln s + s − 1` for `s < 1`, `0` beyond:
//! the `−ln s` barrier plus a linear term that makes it vanish with zero slope at the edge
//! of the influence zone (C¹). Every barrier grows without bound as its normalised margin
//! closes. The speed margin is `1 − (v/v_max)²` rather than `1 − v/v_max`: its barrier is
//! ≈ `(v/v_max)²` at low speed (the classical quadratic control energy, so no dead band
//! around the target) and unbounded at `v_max`; it mirrors the steering barrier.
//!
//! **Horizon.** The first stage lasts exactly one update period (it is what the closed
//! loop applies); the others grow geometrically so that the horizon ends at the
//! predicted intercept `t_end`; when `t_end − t` is short the stages shrink to a floor.
//!
//! **Solver.** Sequential quadratic programming on the exact (arc) dynamics: roll out
//! the controls, linearise the dynamics around the rollout, model the cost by a convex
//! quadratic (Gauss–Newton on tracking, second-order barrier models linearised in the
//! distance — each a PSD rank-one term — and the exact Hessians of the control barriers),
//! and solve the QP with clarabel under box, slew-rate, trust-region and linearised
//! obstacle constraints (`d̄ + n̂·δp ≥ r + τ(d̄ − r)`, a fraction-to-the-boundary rule on
//! the K nearest obstacles of each node; the norm is convex so the linearisation is
//! conservative). A backtracking line search on the *true* nonlinear cost keeps strict
//! margin feasibility (an iterate that enters any representative circle at a node, or on
//! fine sub-samples of the applied first stage, has infinite cost). When no candidate is
//! strictly feasible (e.g. a moving obstacle has already entered the buffer) the step is
//! solved on a relaxed barrier (quadratic extension below `s = δ`) until a feasible
//! iterate appears. The QP workspace is built once and its data overwritten afterwards.
//!
//! **Warm start.** The previous solution shifted in time (each new stage takes the old
//! control in force at its midpoint) competes with a few guidance rollouts (heading for
//! the predicted meeting point, with heading offsets that break the symmetry in front of
//! an obstacle); the cheapest strictly feasible one seeds the SQP.

use super::predict::earliest_meeting;
use super::qp::{status_name, Pattern, QpWorkspace};
use crate::model::unicycle::exact_step;
use crate::model::{wrap_angle, Limits, Obstacle, State, TargetMotion, Vec2};
use crate::plan::Weights;

/// Margin below which the relaxed obstacle barrier switches to its quadratic extension.
const RELAX_DELTA: f64 = 1e-3;
/// Controls stay this fraction inside their magnitude limits (barrier domain).
const LIMIT_SHRINK: f64 = 1e-4;
/// Fraction of the current obstacle margin the QP may not consume in one iteration.
const FRACTION_TO_BOUNDARY: f64 = 0.1;
/// Largest relative motion between two checks of the applied stage (m).
const FINE_CHECK_STEP: f64 = 0.01;

/// Settings of the MPC (SI units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MpcConfig {
    /// Number of stages `N`.
    pub horizon_steps: usize,
    /// Length of the first stage = closed-loop update period (s).
    pub update_period: f64,
    /// Shortest later stage (s).
    pub min_stage: f64,
    /// Influence distance `d_inf` of the obstacle barrier beyond the buffer (m).
    pub influence_distance: f64,
    /// Terminal weight factor: `w_T = terminal_weight · wd` (1/m·… see module doc).
    pub terminal_weight: f64,
    /// Width `δ` of the pseudo-Huber terminal penalty (m), the capture radius.
    pub terminal_width: f64,
    /// Most SQP iterations per step.
    pub sqp_iterations: usize,
    /// Obstacle constraint slots per node (the K nearest obstacles).
    pub obstacle_slots: usize,
    /// Seed with the shifted previous solution.
    pub warm_start: bool,
    /// Reuse the clarabel workspace between solves.
    pub reuse_workspace: bool,
}

impl Default for MpcConfig {
    fn default() -> Self {
        Self {
            horizon_steps: 24,
            update_period: 0.1,
            min_stage: 0.001,
            influence_distance: 1.0,
            terminal_weight: 20.0,
            terminal_width: 0.05,
            sqp_iterations: 4,
            obstacle_slots: 8,
            warm_start: true,
            reuse_workspace: true,
        }
    }
}

/// What one MPC step produced.
#[derive(Debug, Clone, PartialEq)]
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
    pub seed: String,
    /// Horizon length (s).
    pub horizon: f64,
    /// Predicted positions of the solution's nodes (m).
    pub predicted: Vec<Vec2>,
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

/// `∫₀ʰ (cos, sin)(θ + ωτ) dτ` and its derivative in `ω`.
fn arc_terms(theta: f64, omega: f64, h: f64) -> (f64, f64, f64, f64) {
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

impl Default for SqpOutcome {
    fn default() -> Self {
        Self {
            cost: f64::INFINITY,
            merit: Merit::Relaxed,
            iterations: 0,
            qp_iterations: 0,
            status: "not_run",
        }
    }
}

impl SqpOutcome {
    fn add(&mut self, o: &SqpOutcome) {
        self.iterations += o.iterations;
        self.qp_iterations += o.qp_iterations;
        self.status = o.status;
    }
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
    /// Dynamics entries per stage: [x1, x0, th0→x, v→x, w→x, y1, y0, th0→y, v→y, w→y,
    /// t1, t0, w→t]; `usize::MAX` where absent (stage 0 has no previous state).
    dyn_ids: Vec<[usize; 13]>,
    box_ids: Vec<[usize; 4]>,
    box_row: usize,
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

impl Layout {
    fn build(
        n: usize,
        k_slots: usize,
        rate_v: bool,
        rate_w: bool,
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
            dyn_ids: vec![],
            box_ids: vec![],
            box_row: 3 * n,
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
        }
        for k in 0..n {
            let r = 3 * k;
            let mut ids = [NONE; 13];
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

/// The previous solution: controls, absolute stage start times, stage lengths.
type PreviousSolution = (Vec<(f64, f64)>, Vec<f64>, Vec<f64>);

/// The MPC of one planning run: configuration, scene, buffers and the QP workspace.
pub struct BarrierMpc {
    cfg: MpcConfig,
    limits: Limits,
    wd: f64,
    wb: f64,
    wv: f64,
    target: TargetMotion,
    obstacles: Vec<Obstacle>,
    radii: Vec<f64>,
    obstacle_speed: f64,
    // per-step data
    h: Vec<f64>,
    t_node: Vec<f64>,
    tgt: Vec<Vec2>,
    centers: Vec<Vec2>,
    t0: f64,
    x0: State,
    u_prev: (f64, f64),
    // iterates
    u: Vec<(f64, f64)>,
    xs: Vec<State>,
    u_try: Vec<(f64, f64)>,
    xs_try: Vec<State>,
    prev: Option<PreviousSolution>,
    trust: f64,
    layout: Layout,
    ws: QpWorkspace,
}

impl BarrierMpc {
    /// An MPC for one run.
    pub fn new(
        cfg: MpcConfig,
        limits: Limits,
        weights: Weights,
        target: TargetMotion,
        obstacles: Vec<Obstacle>,
    ) -> Self {
        let n = cfg.horizon_steps.max(2);
        let k_slots = cfg.obstacle_slots.min(obstacles.len());
        let (layout, pp, ap, m_eq, m_ineq) = Layout::build(
            n,
            k_slots,
            limits.a_max.is_some(),
            limits.alpha_max.is_some(),
        );
        let ws = QpWorkspace::new(5 * n, m_eq, m_ineq, &pp, &ap, cfg.reuse_workspace);
        let radii = obstacles
            .iter()
            .map(|o| o.representative_radius())
            .collect();
        let obstacle_speed = obstacles
            .iter()
            .map(|o| o.velocity().norm())
            .fold(0.0, f64::max);
        Self {
            cfg: MpcConfig {
                horizon_steps: n,
                ..cfg
            },
            limits,
            wd: weights.wd,
            wb: weights.wb,
            wv: weights.wv,
            target,
            radii,
            obstacle_speed,
            h: vec![0.0; n],
            t_node: vec![0.0; n],
            tgt: vec![Vec2::zeros(); n],
            centers: vec![Vec2::zeros(); n * obstacles.len()],
            obstacles,
            t0: 0.0,
            x0: State::default(),
            u_prev: (0.0, 0.0),
            u: vec![(0.0, 0.0); n],
            xs: vec![State::default(); n + 1],
            u_try: vec![(0.0, 0.0); n],
            xs_try: vec![State::default(); n + 1],
            prev: None,
            trust: 0.5,
            layout,
            ws,
        }
    }

    /// Forgets the previous solution (the next step is a cold start).
    pub fn reset(&mut self) {
        self.prev = None;
        self.trust = 0.5;
    }

    /// Clarabel solvers built so far (1 when the workspace is reused).
    pub fn workspace_builds(&self) -> usize {
        self.ws.builds
    }

    fn v_hi(&self) -> f64 {
        self.limits.v_max * (1.0 - LIMIT_SHRINK)
    }
    fn w_hi(&self) -> f64 {
        self.limits.omega_max * (1.0 - LIMIT_SHRINK)
    }
    fn rate_dt(&self, k: usize) -> f64 {
        if k == 0 {
            self.cfg.update_period
        } else {
            self.h[k - 1]
        }
    }

    /// Clamps a control sequence to the box and slew limits, in order.
    fn project(&self, u: &mut [(f64, f64)]) {
        let (vh, wh) = (self.v_hi(), self.w_hi());
        let mut prev = self.u_prev;
        for (k, c) in u.iter_mut().enumerate() {
            let dt = self.rate_dt(k);
            let (mut v, mut w) = self.limits.clamp_with_rates(c.0, c.1, prev.0, prev.1, dt);
            v = v.clamp(0.0, vh);
            w = w.clamp(-wh, wh);
            *c = (v, w);
            prev = *c;
        }
    }

    fn set_horizon(&mut self, t: f64, t_end: f64) {
        let n = self.cfg.horizon_steps;
        let h0 = self.cfg.update_period;
        let floor = self.cfg.min_stage.min(h0);
        let t_rem = (t_end - t).max(h0 + (n - 1) as f64 * floor);
        self.h[0] = h0;
        let rest = t_rem - h0;
        if rest <= (n - 1) as f64 * h0 {
            let hk = (rest / (n - 1) as f64).max(floor);
            for k in 1..n {
                self.h[k] = hk;
            }
        } else {
            // h_k = h0·g^k, Σ_{k=1}^{n-1} = rest  → bisection on g > 1.
            let sum = |g: f64| (1..n).map(|k| h0 * g.powi(k as i32)).sum::<f64>();
            let (mut lo, mut hi) = (1.0, 2.0);
            while sum(hi) < rest && hi < 1e3 {
                hi *= 2.0;
            }
            for _ in 0..80 {
                let mid = 0.5 * (lo + hi);
                if sum(mid) < rest {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let g = 0.5 * (lo + hi);
            for k in 1..n {
                self.h[k] = h0 * g.powi(k as i32);
            }
        }
        let m = self.obstacles.len();
        let mut tk = t;
        for k in 0..n {
            tk += self.h[k];
            self.t_node[k] = tk;
            self.tgt[k] = self.target.position(tk);
            for j in 0..m {
                self.centers[k * m + j] = self.obstacles[j].center(tk);
            }
        }
    }

    fn rollout(x0: &State, h: &[f64], u: &[(f64, f64)], xs: &mut [State]) {
        xs[0] = *x0;
        for k in 0..u.len() {
            xs[k + 1] = exact_step(&xs[k], u[k].0, u[k].1, h[k]);
        }
    }

    /// True cost of the controls `u` with states `xs`.
    fn cost(&self, u: &[(f64, f64)], xs: &[State], merit: Merit) -> f64 {
        let n = self.cfg.horizon_steps;
        let m = self.obstacles.len();
        let (vm, wm) = (self.limits.v_max, self.limits.omega_max);
        let d_inf = self.cfg.influence_distance;
        let w_term = self.cfg.terminal_weight * self.wd;
        let delta = self.cfg.terminal_width.max(1e-6);
        let mut j = 0.0;
        for k in 0..n {
            let h = self.h[k];
            let (bv, _, _) = control_barrier(u[k].0 / vm);
            let (bw, _, _) = control_barrier(u[k].1 / wm);
            j += h * (self.wv * bv + self.wb * bw);
            let p = xs[k + 1].position();
            let e2 = (p - self.tgt[k]).norm_squared();
            j += h * self.wd * e2;
            if k + 1 == n {
                j += w_term * ((e2 + delta * delta).sqrt() - delta);
            }
            for o in 0..m {
                let d = (p - self.centers[k * m + o]).norm();
                let s = (d - self.radii[o]) / d_inf;
                let (phi, _, _) = match merit {
                    Merit::Strict => obstacle_barrier(s),
                    Merit::Relaxed => obstacle_barrier_relaxed(s),
                };
                j += h * self.wb * phi;
            }
            if !j.is_finite() {
                return f64::INFINITY;
            }
        }
        if merit == Merit::Strict && m > 0 && !self.first_stage_clear(u[0]) {
            return f64::INFINITY;
        }
        j
    }

    /// Whether the applied first stage stays outside every representative circle on
    /// fine sub-samples.
    fn first_stage_clear(&self, u0: (f64, f64)) -> bool {
        let h0 = self.h[0];
        let reach = (u0.0.abs() + self.obstacle_speed) * h0;
        let n = ((reach / FINE_CHECK_STEP).ceil() as usize).clamp(1, 1000);
        let p0 = self.x0.position();
        for ob in &self.obstacles {
            if ob.representative_distance(p0, self.t0) > reach + 1e-9 {
                continue;
            }
            for i in 1..=n {
                let tau = h0 * i as f64 / n as f64;
                let p = exact_step(&self.x0, u0.0, u0.1, tau).position();
                if ob.representative_distance(p, self.t0 + tau) <= 0.0 {
                    return false;
                }
            }
        }
        true
    }

    fn shifted_previous(&self, t: f64) -> Option<Vec<(f64, f64)>> {
        let (pu, pstart, ph) = self.prev.as_ref()?;
        let mut out = Vec::with_capacity(self.cfg.horizon_steps);
        let mut tk = t;
        for k in 0..self.cfg.horizon_steps {
            let mid = tk + 0.5 * self.h[k];
            let i = pstart
                .iter()
                .zip(ph)
                .position(|(s, h)| mid >= *s && mid < s + h)
                .unwrap_or(pu.len() - 1);
            out.push(pu[i]);
            tk += self.h[k];
        }
        Some(out)
    }

    fn guidance_seed(&self, offset: f64, aim: Vec2, speed: f64) -> Vec<(f64, f64)> {
        let n = self.cfg.horizon_steps;
        let mut u = Vec::with_capacity(n);
        let mut s = self.x0;
        let mut prev = self.u_prev;
        for k in 0..n {
            let off = if k < n / 2 { offset } else { 0.0 };
            let d = aim - s.position();
            let bearing = d.y.atan2(d.x);
            let err = wrap_angle(bearing + off - s.theta);
            let w = err / self.h[k].max(0.3);
            let (v, w) = self.limits.clamp_with_rates(
                speed,
                w.clamp(-0.95 * self.limits.omega_max, 0.95 * self.limits.omega_max),
                prev.0,
                prev.1,
                self.rate_dt(k),
            );
            u.push((v, w));
            prev = (v, w);
            s = exact_step(&s, v, w, self.h[k]);
        }
        u
    }

    /// Solves one MPC step from `state` at time `t` (s), the control in force being
    /// `u_prev`, with the horizon ending at `t_end` (s, clamped below by the minimum
    /// horizon).
    pub fn step(&mut self, state: &State, t: f64, u_prev: (f64, f64), t_end: f64) -> StepReport {
        let n = self.cfg.horizon_steps;
        self.t0 = t;
        self.x0 = *state;
        self.u_prev = self.limits.clamp(u_prev.0, u_prev.1);
        self.set_horizon(t, t_end);

        // Seeds.
        let vm = self.limits.v_max;
        let meet = earliest_meeting(state.position(), 0.8 * vm, &self.target, t, 1e4);
        let aim = match meet {
            Some(tm) => self.target.position(t + tm),
            None => self.tgt[n - 1],
        };
        let mut seeds: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
        if self.cfg.warm_start {
            if let Some(u) = self.shifted_previous(t) {
                seeds.push(("warm".into(), u));
            }
        }
        for &off in &[0.0, 0.5, -0.5, 1.0, -1.0] {
            seeds.push((
                format!("guide{off:+.1}"),
                self.guidance_seed(off, aim, 0.8 * vm),
            ));
        }
        seeds.push(("stop".into(), vec![(0.0, 0.0); n]));
        let mut strict: Option<(f64, usize)> = None;
        let mut relaxed: Option<(f64, usize)> = None;
        for (i, (_, u)) in seeds.iter_mut().enumerate() {
            self.project(u);
            Self::rollout(&self.x0, &self.h, u, &mut self.xs_try);
            let c = self.cost(u, &self.xs_try, Merit::Strict);
            if c.is_finite() {
                if strict.is_none_or(|(b, _)| c < b) {
                    strict = Some((c, i));
                }
            } else {
                let c = self.cost(u, &self.xs_try, Merit::Relaxed);
                if c.is_finite() && relaxed.is_none_or(|(b, _)| c < b) {
                    relaxed = Some((c, i));
                }
            }
        }
        let mut out = SqpOutcome::default();
        let mut chosen: Option<usize> = None;
        // A strictly infeasible seed that is cheaper on the relaxed barrier (typically
        // the shifted previous solution grazing a buffer) is repaired first.
        if let Some((rc, ri)) = relaxed {
            if strict.is_none_or(|(sc, _)| rc < sc) {
                self.u.copy_from_slice(&seeds[ri].1);
                Self::rollout(&self.x0, &self.h, &self.u, &mut self.xs);
                let r = self.sqp(Merit::Relaxed, rc, self.cfg.sqp_iterations);
                out.add(&r);
                let better = r.merit == Merit::Strict && strict.is_none_or(|(sc, _)| r.cost <= sc);
                if better || strict.is_none() {
                    out.cost = r.cost;
                    out.merit = r.merit;
                    chosen = Some(ri);
                }
            }
        }
        if chosen.is_none() {
            if let Some((sc, si)) = strict {
                self.u.copy_from_slice(&seeds[si].1);
                Self::rollout(&self.x0, &self.h, &self.u, &mut self.xs);
                let r = self.sqp(Merit::Strict, sc, self.cfg.sqp_iterations);
                out.add(&r);
                out.cost = r.cost;
                out.merit = r.merit;
                chosen = Some(si);
            }
        }
        let ci = chosen.unwrap_or(seeds.len() - 1);
        if chosen.is_none() {
            self.u.copy_from_slice(&seeds[ci].1);
            Self::rollout(&self.x0, &self.h, &self.u, &mut self.xs);
            out.cost = f64::INFINITY;
            out.merit = Merit::Relaxed;
        }
        let seed = seeds[ci].0.clone();
        let j = out.cost;
        let merit = out.merit;
        let iterations = out.iterations;
        let qp_iterations = out.qp_iterations;
        let last_status = out.status;
        let feasible = merit == Merit::Strict && j.is_finite();
        let mut starts = Vec::with_capacity(n);
        let mut tk = t;
        for k in 0..n {
            starts.push(tk);
            tk += self.h[k];
        }
        self.prev = Some((self.u.clone(), starts, self.h.clone()));
        StepReport {
            v: self.u[0].0,
            omega: self.u[0].1,
            iterations,
            qp_iterations,
            qp_status: last_status,
            cost: j,
            feasible,
            seed,
            horizon: self.h.iter().sum(),
            predicted: self.xs.iter().map(|s| s.position()).collect(),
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
            let out = self.ws.solve();
            iterations += 1;
            qp_iterations += out.iterations as usize;
            last_status = status_name(out.status);
            if !out.usable() {
                self.trust = (self.trust * 0.25).max(0.02);
                break;
            }
            let z = self.ws.x.clone();
            let quad = self.ws_quad(&z);
            let lin: f64 = self.ws.q.iter().zip(&z).map(|(a, b)| a * b).sum();
            let model_decrease = -(lin + quad);
            if model_decrease <= 1e-9 * (1.0 + j.abs()) {
                break;
            }
            let mut accepted = None;
            for &alpha in &[1.0, 0.5, 0.25, 0.1, 0.03] {
                for k in 0..n {
                    self.u_try[k] = (
                        (self.u[k].0 + alpha * z[col_v(k)]).clamp(0.0, self.v_hi()),
                        (self.u[k].1 + alpha * z[col_w(k)]).clamp(-self.w_hi(), self.w_hi()),
                    );
                }
                Self::rollout(&self.x0, &self.h, &self.u_try, &mut self.xs_try);
                let jt = self.cost(&self.u_try, &self.xs_try, merit);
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
                    j = jt;
                    if merit == Merit::Relaxed {
                        let js = self.cost(&self.u, &self.xs, Merit::Strict);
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

    fn ws_quad(&self, z: &[f64]) -> f64 {
        let l = &self.layout;
        let p = &self.ws.p_vals;
        let n = l.n;
        let mut s = 0.0;
        for k in 0..n {
            let (zv, zw) = (z[col_v(k)], z[col_w(k)]);
            let (zx, zy, zt) = (z[col_x(n, k, 0)], z[col_x(n, k, 1)], z[col_x(n, k, 2)]);
            s += 0.5 * (p[l.p_v[k]] * zv * zv + p[l.p_w[k]] * zw * zw);
            s += 0.5 * (p[l.p_xx[k]] * zx * zx + p[l.p_yy[k]] * zy * zy + p[l.p_tt[k]] * zt * zt);
            s += p[l.p_xy[k]] * zx * zy;
        }
        s
    }

    /// Fills the QP data around the current iterate.
    fn assemble(&mut self, merit: Merit) {
        let n = self.cfg.horizon_steps;
        let m = self.obstacles.len();
        let (vm, wm) = (self.limits.v_max, self.limits.omega_max);
        let d_inf = self.cfg.influence_distance;
        let w_term = self.cfg.terminal_weight * self.wd;
        let delta = self.cfg.terminal_width.max(1e-6);
        let (vh, wh) = (self.v_hi(), self.w_hi());
        let tr = self.trust;
        let mu = 1e-6;
        let l = &self.layout;
        let ws = &mut self.ws;
        ws.q.iter_mut().for_each(|x| *x = 0.0);
        ws.b.iter_mut().for_each(|x| *x = 0.0);
        let mut near: Vec<(f64, usize, Vec2, f64)> = Vec::with_capacity(m);
        for k in 0..n {
            let h = self.h[k];
            let (v, w) = self.u[k];
            // control barriers
            let (_, gv, hv) = control_barrier(v / vm);
            let (_, gw, hw) = control_barrier(w / wm);
            ws.p_vals[l.p_v[k]] = h * self.wv * hv / (vm * vm) + mu;
            ws.p_vals[l.p_w[k]] = h * self.wb * hw / (wm * wm) + mu;
            ws.q[col_v(k)] = h * self.wv * gv / vm;
            ws.q[col_w(k)] = h * self.wb * gw / wm;
            // tracking (Gauss–Newton, exact for a quadratic in p)
            let p = self.xs[k + 1].position();
            let e = p - self.tgt[k];
            let wk = h * self.wd;
            let (mut hxx, mut hxy, mut hyy) = (2.0 * wk, 0.0, 2.0 * wk);
            let mut g = 2.0 * wk * e;
            if k + 1 == n {
                // pseudo-Huber terminal penalty: exact (PSD) Hessian
                let rho = (e.norm_squared() + delta * delta).sqrt();
                g += w_term * e / rho;
                let c = w_term / rho;
                let c3 = w_term / (rho * rho * rho);
                hxx += c - c3 * e.x * e.x;
                hxy += -c3 * e.x * e.y;
                hyy += c - c3 * e.y * e.y;
            }
            near.clear();
            for o in 0..m {
                let r = p - self.centers[k * m + o];
                let d = r.norm();
                let nrm = if d > 1e-12 {
                    r / d
                } else {
                    Vec2::new(1.0, 0.0)
                };
                let s = (d - self.radii[o]) / d_inf;
                let (_, g1, h2) = match merit {
                    Merit::Strict => obstacle_barrier(s),
                    Merit::Relaxed => obstacle_barrier_relaxed(s),
                };
                if s < 1.0 && g1.is_finite() && h2.is_finite() {
                    let c1 = h * self.wb * g1 / d_inf;
                    let c2 = h * self.wb * h2 / (d_inf * d_inf);
                    g += c1 * nrm;
                    hxx += c2 * nrm.x * nrm.x;
                    hxy += c2 * nrm.x * nrm.y;
                    hyy += c2 * nrm.y * nrm.y;
                }
                if d > self.radii[o] {
                    near.push((d - self.radii[o], o, nrm, d));
                }
            }
            ws.p_vals[l.p_xx[k]] = hxx + 1e-9;
            ws.p_vals[l.p_xy[k]] = hxy;
            ws.p_vals[l.p_yy[k]] = hyy + 1e-9;
            ws.p_vals[l.p_tt[k]] = 1e-9;
            ws.q[col_x(n, k, 0)] = g.x;
            ws.q[col_x(n, k, 1)] = g.y;
            // obstacle rows: K nearest strictly feasible obstacles
            near.sort_by(|a, b| a.0.total_cmp(&b.0));
            for slot in 0..l.k_slots {
                let idx = k * l.k_slots + slot;
                let ids = l.obs_ids[idx];
                let row = l.obs_row + idx;
                if let Some(&(margin, _, nrm, _)) = near.get(slot) {
                    ws.a_vals[ids[0]] = -nrm.x;
                    ws.a_vals[ids[1]] = -nrm.y;
                    ws.b[row] = (1.0 - FRACTION_TO_BOUNDARY) * margin;
                } else {
                    ws.a_vals[ids[0]] = 0.0;
                    ws.a_vals[ids[1]] = 0.0;
                    ws.b[row] = 1.0;
                }
            }
            // dynamics
            let xk = &self.xs[k];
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
        // slew-rate rows
        let rate_dt: Vec<f64> = (0..n).map(|k| self.rate_dt(k)).collect();
        let fill_rate = |ws: &mut QpWorkspace,
                         rl: &(usize, Vec<[usize; 4]>),
                         lim: f64,
                         get: &dyn Fn(usize) -> f64,
                         prev0: f64| {
            let (base, ids) = rl;
            for k in 0..n {
                let cur = get(k);
                let before = if k == 0 { prev0 } else { get(k - 1) };
                let diff = cur - before;
                let cap = lim * rate_dt[k];
                let id = ids[k];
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
        let u = self.u.clone();
        if let (Some(rl), Some(a)) = (self.layout.rate_v.as_ref(), self.limits.a_max) {
            fill_rate(&mut self.ws, rl, a, &|k| u[k].0, self.u_prev.0);
        }
        if let (Some(rl), Some(a)) = (self.layout.rate_w.as_ref(), self.limits.alpha_max) {
            fill_rate(&mut self.ws, rl, a, &|k| u[k].1, self.u_prev.1);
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
        mpc.set_horizon(1.0, 9.0);
        let total: f64 = mpc.h.iter().sum();
        assert!((total - 8.0).abs() < 1e-9);
        assert!((mpc.h[0] - 0.1).abs() < 1e-12);
        assert!(mpc.h.windows(2).all(|w| w[1] >= w[0] - 1e-12));
        mpc.set_horizon(1.0, 1.05);
        assert!((mpc.h[0] - 0.1).abs() < 1e-12 && mpc.h[1] >= 0.001 - 1e-12);
    }

    #[test]
    fn one_step_heads_for_a_stationary_target() {
        let mut mpc = default_mpc(TargetMotion::stationary(0.0, 4.0));
        let s = State::at_rest(0.0, 0.0, 0.0);
        let r = mpc.step(&s, 0.0, (0.0, 0.0), 5.0);
        assert!(r.feasible && r.iterations >= 1);
        assert!(r.omega > 0.1, "turns left toward +y: {r:?}");
        let last = r.predicted.last().unwrap();
        assert!((last - Vec2::new(0.0, 4.0)).norm() < 0.3, "{last:?}");
    }
}
