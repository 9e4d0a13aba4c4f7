//! Direct transcription of the intercept problem: multiple shooting on exact unicycle
//! arcs with zero-order-hold controls, solved by an Sℓ1QP trust-region SQP with clarabel
//! QP subproblems.
//!
//! Decision vector (scaled units, see [`super::scaling`]):
//! `z = [x_0, u_0, x_1, u_1, …, x_{N−1}, u_{N−1}, x_N, T]`, `x_k = (x, y, θ)`,
//! `u_k = (v, ω)` held over `[kh, (k+1)h)`, `h = T/N`. Constraints: `x_0` given,
//! `x_{k+1} = F(x_k, u_k, h)` (the exact arc, so the transcription *is* a valid ZOH
//! trajectory), `p_N = p_tgt(T)`, `0 ≤ v ≤ 1`, `|ω| ≤ ω_max`, `T ∈ [T_lo, T_hi]` (or
//! `T` fixed). Cost: `c_t T + Σ h(c_v v_k² + c_w ω_k²) + c_d ∫‖p − p_tgt‖²` with
//! Simpson's rule on each arc (its midpoint is the exact half-step).
//!
//! Each SQP iteration solves the elastic QP
//! `min gᵀd + ½dᵀBd + μ‖c + Jd‖₁` inside a box trust region, `B` the Hessian of the
//! Lagrangian assembled from per-interval blocks (central differences of analytic
//! gradients), each block projected onto the PSD cone. Steps are accepted on the ratio
//! of actual to predicted reduction of the ℓ1 merit `f + μ‖c‖₁`, with a second-order
//! correction against the Maratos effect. Every loop is bounded by iteration counts.

use super::scaling::Scaled;
use crate::model::Vec2;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT,
    ZeroConeT,
};
use nalgebra::DMatrix;

/// `sin a / a`, `(1 − cos a)/a` and their derivatives, with series near 0.
fn sc_fns(a: f64) -> (f64, f64, f64, f64) {
    if a.abs() < 0.05 {
        let a2 = a * a;
        let s = 1.0 - a2 / 6.0 + a2 * a2 / 120.0 - a2 * a2 * a2 / 5040.0;
        let c = a * (0.5 - a2 / 24.0 + a2 * a2 / 720.0 - a2 * a2 * a2 / 40320.0);
        let ds = a * (-1.0 / 3.0 + a2 / 30.0 - a2 * a2 / 840.0);
        let dc = 0.5 - a2 / 8.0 + a2 * a2 / 144.0 - a2 * a2 * a2 / 5760.0;
        (s, c, ds, dc)
    } else {
        let (sn, cs) = a.sin_cos();
        let s = sn / a;
        let c = (1.0 - cs) / a;
        let ds = (a * cs - sn) / (a * a);
        let dc = (a * sn - 1.0 + cs) / (a * a);
        (s, c, ds, dc)
    }
}

/// One exact arc from `x` under `(v, w)` for `dt`, with its Jacobians with respect to
/// the state, the control and the step length.
#[derive(Debug, Clone, Copy)]
pub struct Arc {
    pub next: [f64; 3],
    pub jx: [[f64; 3]; 3],
    pub ju: [[f64; 2]; 3],
    pub jdt: [f64; 3],
}

/// Exact unicycle arc with derivatives.
pub fn arc(x: &[f64; 3], v: f64, w: f64, dt: f64) -> Arc {
    let a = w * dt;
    let (s, c, ds, dc) = sc_fns(a);
    let (sn, cs) = x[2].sin_cos();
    let gx = cs * s - sn * c;
    let gy = sn * s + cs * c;
    let dgx = cs * ds - sn * dc;
    let dgy = sn * ds + cs * dc;
    let dx = v * dt * gx;
    let dy = v * dt * gy;
    Arc {
        next: [x[0] + dx, x[1] + dy, x[2] + a],
        jx: [[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 1.0]],
        ju: [
            [dt * gx, v * dt * dt * dgx],
            [dt * gy, v * dt * dt * dgy],
            [0.0, dt],
        ],
        jdt: [v * gx + v * dt * w * dgx, v * gy + v * dt * w * dgy, w],
    }
}

/// Settings of the direct solver.
#[derive(Debug, Clone)]
pub struct DirectSettings {
    pub max_iterations: usize,
    /// Constraint tolerance (scaled units).
    pub tolerance: f64,
    /// Initial trust radius (scaled units); `None`: 0.5 cold, 0.05 with warm
    /// multipliers.
    pub initial_radius: Option<f64>,
    /// Raised past the caller's deadline: the SQP stops after its current iteration.
    pub cancel: crate::plan::Cancel,
}

/// The SQP's stopping rule, once the iterate is feasible and the QP step is tiny
/// (`dnorm` in trust-region units): converged when the step was not cut by the trust
/// region (`dnorm < radius/2`, so it is the SQP step itself) or the projected KKT
/// residual is small relative to the gradient. A radius that collapsed after rejected
/// steps gives tiny steps on the region's boundary at a non-stationary point: not
/// converged.
fn stationary(dnorm: f64, radius: f64, kkt: f64, gnorm: f64) -> bool {
    dnorm < 0.5 * radius || kkt <= 1e-5 * (1.0 + gnorm)
}

/// Largest projected component of `∇f + Jᵀy` (the Lagrangian's gradient; at a bound,
/// only the sign a bound multiplier cannot absorb counts). The initial rows carry
/// their own multipliers; a fixed `T` is left out.
fn kkt_residual(
    prob: &Problem<'_>,
    z: &[f64],
    g: &[f64],
    jac: &[(usize, usize, f64)],
    y: &[f64],
) -> f64 {
    let mut gl = g.to_vec();
    for &(r, c, v) in jac {
        gl[c] += v * y[r];
    }
    let it = prob.lay.t();
    let mut worst: f64 = 0.0;
    for (i, &gi) in gl.iter().enumerate() {
        if i == it && prob.fixed_t.is_some() {
            continue;
        }
        let span = 1e-9 * (1.0 + z[i].abs());
        let at_lo = z[i] <= prob.lb[i] + span;
        let at_hi = z[i] >= prob.ub[i] - span;
        let r = if at_lo && at_hi {
            0.0
        } else if at_lo {
            (-gi).max(0.0)
        } else if at_hi {
            gi.max(0.0)
        } else {
            gi.abs()
        };
        worst = worst.max(r);
    }
    worst
}

/// Bounds on the terminal time (scaled).
#[derive(Debug, Clone, Copy)]
pub struct TimeBounds {
    pub lo: f64,
    pub hi: f64,
    pub fixed: Option<f64>,
}

/// A starting point: `N + 1` states, `N` controls, `T`.
#[derive(Debug, Clone)]
pub struct Guess {
    pub states: Vec<[f64; 3]>,
    pub controls: Vec<[f64; 2]>,
    pub t: f64,
}

/// The direct solution (scaled units).
#[derive(Debug, Clone)]
pub struct DirectResult {
    pub states: Vec<[f64; 3]>,
    pub controls: Vec<[f64; 2]>,
    pub t: f64,
    /// Transcribed cost.
    pub cost: f64,
    /// Largest constraint violation.
    pub violation: f64,
    pub iterations: usize,
    pub converged: bool,
    /// `T` ended on its upper bound.
    pub t_at_upper: bool,
    /// Costate estimates at the nodes, `λ_k ≈ −y_{k−1}` (`λ_0` from the initial rows).
    pub costates: Vec<[f64; 3]>,
    pub qp_failures: usize,
    pub final_radius: f64,
}

/// Builds the "turn in place toward `p_tgt(t)`, then run straight" guess with `n`
/// intervals over `t` (scaled), turning the short or the long way.
pub fn turn_then_run_guess(sc: &Scaled, n: usize, t: f64, long_way: bool) -> Guess {
    let q = sc.tgt(t);
    let x0 = [0.0, 0.0, sc.theta0];
    let ang = super::bounds::turn_angle(Vec2::zeros(), sc.theta0, q, false);
    let signed = {
        let d = q;
        let b = crate::model::wrap_angle(d.y.atan2(d.x) - sc.theta0);
        if long_way {
            -(std::f64::consts::TAU - ang) * b.signum()
        } else {
            b
        }
    };
    let t_turn = signed.abs() / sc.w_max;
    let dist = q.norm();
    let speed = if t > t_turn {
        (dist / (t - t_turn)).min(1.0)
    } else {
        1.0
    };
    let h = t / n as f64;
    let mut states = Vec::with_capacity(n + 1);
    let mut controls = Vec::with_capacity(n);
    let mut x = x0;
    states.push(x);
    for k in 0..n {
        let start = k as f64 * h;
        let turn_part = (t_turn - start).clamp(0.0, h);
        let w = signed.signum() * sc.w_max * turn_part / h;
        let v = speed * (1.0 - turn_part / h);
        controls.push([v, w]);
        x = arc(&x, v, w, h).next;
        states.push(x);
    }
    Guess {
        states,
        controls,
        t,
    }
}

/// The same trajectory as `res` on a mesh `factor` times finer (each interval split
/// into `factor` equal ones holding its control): a feasible warm start for a more
/// accurate transcription.
pub fn refine_guess(res: &DirectResult, factor: usize) -> Guess {
    let factor = factor.max(1);
    let n = res.controls.len();
    let h = res.t / (n * factor) as f64;
    let mut states = Vec::with_capacity(n * factor + 1);
    let mut controls = Vec::with_capacity(n * factor);
    states.push(res.states[0]);
    for (k, c) in res.controls.iter().enumerate() {
        let mut x = res.states[k];
        for _ in 0..factor {
            controls.push(*c);
            x = arc(&x, c[0], c[1], h).next;
            states.push(x);
        }
    }
    Guess {
        states,
        controls,
        t: res.t,
    }
}

/// The solution `res` resampled on `n` equal intervals over `t` (scaled; `res.t`
/// clamped into new time bounds): each interval holds the time average of `res`'s
/// controls over the same fraction of the horizon (admissible, the control box is
/// convex), its states are the exact arcs of those controls from `res`'s initial
/// state, and the node costates are `res`'s interpolated linearly in time: a warm
/// start of a finer transcription from a coarser one's solution.
pub fn resample(res: &DirectResult, n: usize, t: f64) -> (Guess, Vec<[f64; 3]>) {
    let n = n.max(1);
    let nc = res.controls.len().max(1);
    let h = t / n as f64;
    let mut states = Vec::with_capacity(n + 1);
    let mut controls = Vec::with_capacity(n);
    let mut x = res.states[0];
    states.push(x);
    for j in 0..n {
        // The fraction [a, b] of the horizon, in coarse intervals.
        let (a, b) = (
            j as f64 * nc as f64 / n as f64,
            (j + 1) as f64 * nc as f64 / n as f64,
        );
        let mut avg = [0.0; 2];
        let mut k = a.floor() as usize;
        while k < nc && (k as f64) < b {
            let overlap = (b.min(k as f64 + 1.0) - a.max(k as f64)).max(0.0);
            let c = res.controls[k];
            avg[0] += overlap * c[0];
            avg[1] += overlap * c[1];
            k += 1;
        }
        let span = b - a;
        let u = [avg[0] / span, avg[1] / span];
        controls.push(u);
        x = arc(&x, u[0], u[1], h).next;
        states.push(x);
    }
    let costates = (0..=n)
        .map(|j| {
            let s = j as f64 * nc as f64 / n as f64;
            let k = (s.floor() as usize).min(nc - 1);
            let al = (s - k as f64).clamp(0.0, 1.0);
            let (c0, c1) = (res.costates[k], res.costates[(k + 1).min(nc)]);
            [0, 1, 2].map(|i| c0[i] * (1.0 - al) + c1[i] * al)
        })
        .collect();
    (
        Guess {
            states,
            controls,
            t,
        },
        costates,
    )
}

/// The transcribed cost of a guess (scaled), ignoring its constraint violation.
pub fn guess_cost(sc: &Scaled, g: &Guess) -> f64 {
    let n = g.controls.len();
    let lay = Layout { n };
    let prob = Problem {
        sc,
        lay,
        lb: Vec::new(),
        ub: Vec::new(),
        fixed_t: None,
    };
    prob.cost(&pack(&lay, g))
}

fn pack(lay: &Layout, g: &Guess) -> Vec<f64> {
    let mut z = vec![0.0; lay.len()];
    for k in 0..=lay.n {
        let i = lay.x(k);
        z[i..i + 3].copy_from_slice(&g.states[k]);
        if k < lay.n {
            let u = lay.u(k);
            z[u] = g.controls[k][0];
            z[u + 1] = g.controls[k][1];
        }
    }
    z[lay.t()] = g.t;
    z
}

/// Index helpers for the decision vector.
#[derive(Debug, Clone, Copy)]
struct Layout {
    n: usize,
}

impl Layout {
    fn x(&self, k: usize) -> usize {
        5 * k
    }
    fn u(&self, k: usize) -> usize {
        5 * k + 3
    }
    fn t(&self) -> usize {
        5 * self.n + 3
    }
    fn len(&self) -> usize {
        5 * self.n + 4
    }
    /// Rows: 3 initial, 3N dynamics, 2 terminal.
    fn rows(&self) -> usize {
        3 + 3 * self.n + 2
    }
}

struct Problem<'a> {
    sc: &'a Scaled,
    lay: Layout,
    lb: Vec<f64>,
    ub: Vec<f64>,
    fixed_t: Option<f64>,
}

impl Problem<'_> {
    fn h(&self, z: &[f64]) -> f64 {
        z[self.lay.t()] / self.lay.n as f64
    }

    fn state(&self, z: &[f64], k: usize) -> [f64; 3] {
        let i = self.lay.x(k);
        [z[i], z[i + 1], z[i + 2]]
    }

    /// Interval block: variables (x_k, u_k, T); value = effort + midpoint tracking
    /// − yᵀF (when `y` given); returns value and gradient.
    fn interval_block(&self, k: usize, w: &[f64; 6], y: Option<&[f64; 3]>) -> (f64, [f64; 6]) {
        let sc = self.sc;
        let n = self.lay.n as f64;
        let tt = w[5];
        let h = tt / n;
        let x = [w[0], w[1], w[2]];
        let (v, om) = (w[3], w[4]);
        let mut g = [0.0; 6];
        // Effort.
        let eff = sc.c_v * v * v + sc.c_w * om * om;
        let mut val = h * eff;
        g[3] += 2.0 * h * sc.c_v * v;
        g[4] += 2.0 * h * sc.c_w * om;
        g[5] += eff / n;
        // Midpoint tracking: (4/6) c_d h |p_mid − p_t(τ_m)|².
        if sc.c_d > 0.0 {
            let half = arc(&x, v, om, 0.5 * h);
            let tau_m = (k as f64 + 0.5) * h;
            let pt = sc.tgt(tau_m);
            let vt = sc.tgt_vel(tau_m);
            let e = [half.next[0] - pt.x, half.next[1] - pt.y];
            let e2 = e[0] * e[0] + e[1] * e[1];
            let wgt = sc.c_d * 4.0 / 6.0;
            val += wgt * h * e2;
            for r in 0..2 {
                let coef = wgt * h * 2.0 * e[r];
                for (gj, jx) in g.iter_mut().zip(half.jx[r].iter()) {
                    *gj += coef * jx;
                }
                g[3] += coef * half.ju[r][0];
                g[4] += coef * half.ju[r][1];
                let dp_dt = half.jdt[r] * 0.5 / n;
                let dpt_dt = [vt.x, vt.y][r] * (k as f64 + 0.5) / n;
                g[5] += coef * (dp_dt - dpt_dt);
            }
            g[5] += wgt * e2 / n;
        }
        if let Some(y) = y {
            let a = arc(&x, v, om, h);
            for (r, &yr) in y.iter().enumerate().take(3) {
                val -= yr * a.next[r];
                for (gj, jx) in g.iter_mut().zip(a.jx[r].iter()) {
                    *gj -= yr * jx;
                }
                g[3] -= yr * a.ju[r][0];
                g[4] -= yr * a.ju[r][1];
                g[5] -= yr * a.jdt[r] / n;
            }
        }
        (val, g)
    }

    /// Node block: variables (x_j, y_j, T); value = c_d m_j h/6 |p_j − p_t(jh)|².
    fn node_block(&self, j: usize, w: &[f64; 3]) -> (f64, [f64; 3]) {
        let sc = self.sc;
        let n = self.lay.n as f64;
        let m = if j == 0 || j == self.lay.n { 1.0 } else { 2.0 };
        let tt = w[2];
        let tau = j as f64 * tt / n;
        let pt = sc.tgt(tau);
        let vt = sc.tgt_vel(tau);
        let e = [w[0] - pt.x, w[1] - pt.y];
        let e2 = e[0] * e[0] + e[1] * e[1];
        let wgt = sc.c_d * m / (6.0 * n);
        let val = wgt * tt * e2;
        let g = [
            2.0 * wgt * tt * e[0],
            2.0 * wgt * tt * e[1],
            wgt * e2 - 2.0 * wgt * tt * (e[0] * vt.x + e[1] * vt.y) * j as f64 / n,
        ];
        (val, g)
    }

    fn interval_vars(&self, z: &[f64], k: usize) -> [f64; 6] {
        let (i, u) = (self.lay.x(k), self.lay.u(k));
        [z[i], z[i + 1], z[i + 2], z[u], z[u + 1], z[self.lay.t()]]
    }

    fn interval_index(&self, k: usize) -> [usize; 6] {
        let (i, u) = (self.lay.x(k), self.lay.u(k));
        [i, i + 1, i + 2, u, u + 1, self.lay.t()]
    }

    fn cost(&self, z: &[f64]) -> f64 {
        let mut f = self.sc.c_t * z[self.lay.t()];
        for k in 0..self.lay.n {
            f += self.interval_block(k, &self.interval_vars(z, k), None).0;
        }
        if self.sc.c_d > 0.0 {
            for j in 0..=self.lay.n {
                let i = self.lay.x(j);
                f += self.node_block(j, &[z[i], z[i + 1], z[self.lay.t()]]).0;
            }
        }
        f
    }

    fn gradient(&self, z: &[f64], g: &mut [f64]) {
        g.iter_mut().for_each(|x| *x = 0.0);
        let it = self.lay.t();
        g[it] += self.sc.c_t;
        for k in 0..self.lay.n {
            let (_, gb) = self.interval_block(k, &self.interval_vars(z, k), None);
            for (a, &ix) in self.interval_index(k).iter().enumerate() {
                g[ix] += gb[a];
            }
        }
        if self.sc.c_d > 0.0 {
            for j in 0..=self.lay.n {
                let i = self.lay.x(j);
                let (_, gb) = self.node_block(j, &[z[i], z[i + 1], z[it]]);
                g[i] += gb[0];
                g[i + 1] += gb[1];
                g[it] += gb[2];
            }
        }
    }

    /// Constraint values (init, dynamics, terminal).
    fn constraints(&self, z: &[f64], c: &mut [f64]) {
        let lay = self.lay;
        let x0 = [0.0, 0.0, self.sc.theta0];
        for r in 0..3 {
            c[r] = z[lay.x(0) + r] - x0[r];
        }
        let h = self.h(z);
        for k in 0..lay.n {
            let xk = self.state(z, k);
            let u = lay.u(k);
            let a = arc(&xk, z[u], z[u + 1], h);
            let nx = lay.x(k + 1);
            for r in 0..3 {
                c[3 + 3 * k + r] = z[nx + r] - a.next[r];
            }
        }
        let pt = self.sc.tgt(z[lay.t()]);
        let xn = lay.x(lay.n);
        c[3 + 3 * lay.n] = z[xn] - pt.x;
        c[3 + 3 * lay.n + 1] = z[xn + 1] - pt.y;
    }

    /// Constraint Jacobian as triplets (row, col, value).
    fn jacobian(&self, z: &[f64], tr: &mut Vec<(usize, usize, f64)>) {
        tr.clear();
        let lay = self.lay;
        let n = lay.n as f64;
        for r in 0..3 {
            tr.push((r, lay.x(0) + r, 1.0));
        }
        let h = self.h(z);
        for k in 0..lay.n {
            let xk = self.state(z, k);
            let u = lay.u(k);
            let a = arc(&xk, z[u], z[u + 1], h);
            let row = 3 + 3 * k;
            for r in 0..3 {
                tr.push((row + r, lay.x(k + 1) + r, 1.0));
                // Every entry, structural zeros included: the QP's sparsity pattern stays
                // fixed across SQP iterations (see [`QpWorkspace`]).
                for j in 0..3 {
                    tr.push((row + r, lay.x(k) + j, -a.jx[r][j]));
                }
                for j in 0..2 {
                    tr.push((row + r, u + j, -a.ju[r][j]));
                }
                tr.push((row + r, lay.t(), -a.jdt[r] / n));
            }
        }
        let row = 3 + 3 * lay.n;
        let vt = self.sc.tgt_vel(z[lay.t()]);
        tr.push((row, lay.x(lay.n), 1.0));
        tr.push((row, lay.t(), -vt.x));
        tr.push((row + 1, lay.x(lay.n) + 1, 1.0));
        tr.push((row + 1, lay.t(), -vt.y));
    }

    /// Hessian of the Lagrangian (upper triangle triplets), blocks projected to PSD.
    fn hessian(&self, z: &[f64], y: &[f64], tr: &mut Vec<(usize, usize, f64)>) {
        tr.clear();
        let lay = self.lay;
        for k in 0..lay.n {
            let w = self.interval_vars(z, k);
            let yk = [y[3 + 3 * k], y[4 + 3 * k], y[5 + 3 * k]];
            let mut hm = DMatrix::<f64>::zeros(6, 6);
            for j in 0..6 {
                let eps = 1e-5 * (1.0 + w[j].abs());
                let mut wp = w;
                let mut wm = w;
                wp[j] += eps;
                wm[j] -= eps;
                let (_, gp) = self.interval_block(k, &wp, Some(&yk));
                let (_, gm) = self.interval_block(k, &wm, Some(&yk));
                for i in 0..6 {
                    hm[(i, j)] = (gp[i] - gm[i]) / (2.0 * eps);
                }
            }
            let hm = project_psd(0.5 * (&hm + hm.transpose()));
            let idx = self.interval_index(k);
            push_upper(tr, &idx, hm.as_slice(), 6);
        }
        let it = lay.t();
        if self.sc.c_d > 0.0 {
            for j in 0..=lay.n {
                let i = lay.x(j);
                let w = [z[i], z[i + 1], z[it]];
                let mut hm = DMatrix::<f64>::zeros(3, 3);
                for c in 0..3 {
                    let eps = 1e-5 * (1.0 + w[c].abs());
                    let mut wp = w;
                    let mut wm = w;
                    wp[c] += eps;
                    wm[c] -= eps;
                    let (_, gp) = self.node_block(j, &wp);
                    let (_, gm) = self.node_block(j, &wm);
                    for r in 0..3 {
                        hm[(r, c)] = (gp[r] - gm[r]) / (2.0 * eps);
                    }
                }
                let hm = project_psd(0.5 * (&hm + hm.transpose()));
                push_upper(tr, &[i, i + 1, it], hm.as_slice(), 3);
            }
        }
        // Terminal constraint term −νᵀ p_tgt(T): second derivative −ν·a_tgt(T).
        let row = 3 + 3 * lay.n;
        let at = self.sc.target.acceleration(z[it]);
        let htt = -(y[row] * at.x + y[row + 1] * at.y);
        tr.push((it, it, htt.max(0.0)));
    }
}

fn push_upper(tr: &mut Vec<(usize, usize, f64)>, idx: &[usize], col_major: &[f64], n: usize) {
    for c in 0..n {
        for r in 0..n {
            let v = col_major[c * n + r];
            let (gi, gj) = (idx[r], idx[c]);
            if gi < gj || r == c {
                tr.push((gi, gj, v));
            }
        }
    }
}

fn project_psd(m: DMatrix<f64>) -> DMatrix<f64> {
    let d = m.nrows();
    if !m.iter().all(|x| x.is_finite()) {
        return DMatrix::zeros(d, d);
    }
    let eig = m.clone().symmetric_eigen();
    if eig.eigenvalues.iter().all(|&v| v >= 0.0) {
        return m;
    }
    let vals = eig.eigenvalues.map(|v| v.max(0.0));
    let q = &eig.eigenvectors;
    q * DMatrix::from_diagonal(&vals) * q.transpose()
}

/// A sparse matrix pattern built from triplets (duplicates summed): the CSC matrix and,
/// for each triplet, the index of its value in `nzval`.
#[derive(Debug, Clone)]
struct Pattern {
    keys: Vec<(usize, usize)>,
    pos: Vec<usize>,
    matrix: CscMatrix<f64>,
}

impl Pattern {
    fn new(m: usize, n: usize, tr: &[(usize, usize, f64)]) -> Self {
        let mut cols: Vec<(usize, usize)> = tr.iter().map(|&(r, c, _)| (c, r)).collect();
        cols.sort_unstable();
        cols.dedup();
        let mut colptr = vec![0; n + 1];
        for &(c, _) in &cols {
            colptr[c + 1] += 1;
        }
        for c in 0..n {
            colptr[c + 1] += colptr[c];
        }
        let rowval = cols.iter().map(|k| k.1).collect();
        let pos = tr
            .iter()
            .map(|&(r, c, _)| cols.binary_search(&(c, r)).unwrap_or(0))
            .collect();
        let mut matrix = CscMatrix::new(m, n, colptr, rowval, vec![0.0; cols.len()]);
        let keys = tr.iter().map(|&(r, c, _)| (r, c)).collect();
        let mut p = Self {
            keys,
            pos,
            matrix: CscMatrix::zeros((0, 0)),
        };
        p.fill(&mut matrix.nzval, tr);
        p.matrix = matrix;
        p
    }

    /// Whether `tr` has exactly this pattern's triplet sequence.
    fn matches(&self, tr: &[(usize, usize, f64)]) -> bool {
        self.keys.len() == tr.len()
            && self
                .keys
                .iter()
                .zip(tr)
                .all(|(k, t)| k.0 == t.0 && k.1 == t.1)
    }

    fn fill(&self, nz: &mut [f64], tr: &[(usize, usize, f64)]) {
        nz.iter_mut().for_each(|x| *x = 0.0);
        for (&p, &(_, _, v)) in self.pos.iter().zip(tr) {
            nz[p] += v;
        }
    }

    /// The values of `tr` in this pattern's `nzval` order.
    fn values(&self, tr: &[(usize, usize, f64)]) -> Vec<f64> {
        let mut nz = vec![0.0; self.matrix.nzval.len()];
        self.fill(&mut nz, tr);
        nz
    }
}

/// A QP in clarabel's form: `min ½xᵀPx + qᵀx` s.t. `Ax + s = b`, `s` in
/// `{0}^nzero × ℝ₊^(rows − nzero)`.
struct QpData {
    n: usize,
    p: Vec<(usize, usize, f64)>,
    q: Vec<f64>,
    a: Vec<(usize, usize, f64)>,
    b: Vec<f64>,
    nzero: usize,
}

/// A clarabel solver kept across the SQP iterations of one solve. Every QP of a kind
/// has the same sparsity pattern (structural zeros are stored), so after the first
/// solve each iteration only overwrites the values (`update_P`, `update_q`,
/// `update_A`, `update_b`): equilibration scaling, the KKT symbolic factorisation and
/// every allocation are made once. A QP of another shape (which a caller never sends)
/// rebuilds the solver.
#[derive(Default)]
struct QpWorkspace {
    solver: Option<(DefaultSolver<f64>, Pattern, Pattern, usize, usize)>,
}

impl QpWorkspace {
    /// Solves `qp`; the primal and dual solutions, or `None` if clarabel fails.
    fn solve(&mut self, qp: &QpData) -> Option<(Vec<f64>, Vec<f64>)> {
        let rows = qp.b.len();
        let reusable = self.solver.as_ref().is_some_and(|(_, pp, pa, nz, m)| {
            *nz == qp.nzero && *m == rows && pp.matches(&qp.p) && pa.matches(&qp.a)
        });
        if reusable {
            let (solver, pp, pa, _, _) = self.solver.as_mut()?;
            let pv = pp.values(&qp.p);
            let av = pa.values(&qp.a);
            solver.update_P(&pv).ok()?;
            solver.update_q(&qp.q).ok()?;
            solver.update_A(&av).ok()?;
            solver.update_b(&qp.b).ok()?;
        } else {
            let pp = Pattern::new(qp.n, qp.n, &qp.p);
            let pa = Pattern::new(rows, qp.n, &qp.a);
            let cones: Vec<SupportedConeT<f64>> =
                vec![ZeroConeT(qp.nzero), NonnegativeConeT(rows - qp.nzero)];
            let settings = DefaultSettings::<f64> {
                verbose: false,
                max_iter: 200,
                presolve_enable: false,
                input_sparse_dropzeros: false,
                ..DefaultSettings::default()
            };
            let solver =
                DefaultSolver::new(&pp.matrix, &qp.q, &pa.matrix, &qp.b, &cones, settings).ok()?;
            self.solver = Some((solver, pp, pa, qp.nzero, rows));
        }
        let (solver, ..) = self.solver.as_mut()?;
        solver.solve();
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            _ => return None,
        }
        let x = &solver.solution.x;
        if !x.iter().all(|v| v.is_finite()) {
            return None;
        }
        Some((x.clone(), solver.solution.z.clone()))
    }
}

struct QpOut {
    d: Vec<f64>,
    /// Duals of all constraint rows (init + elastic).
    y: Vec<f64>,
    /// `‖c + J d‖₁` over the elastic rows.
    lin_violation: f64,
}

/// Solves the elastic trust-region QP in `ws`; `None` if clarabel fails.
#[allow(clippy::too_many_arguments)]
fn solve_qp(
    ws: &mut QpWorkspace,
    nvar: usize,
    rows: usize,
    hess: &[(usize, usize, f64)],
    grad: &[f64],
    jac: &[(usize, usize, f64)],
    c: &[f64],
    dlo: &[f64],
    dhi: &[f64],
    mu: f64,
    fixed_t: Option<(usize, f64)>,
    elastic: bool,
) -> Option<QpOut> {
    let ne = if elastic { rows - 3 } else { 0 };
    let nq = nvar + 2 * ne;
    // P
    let mut ptr: Vec<(usize, usize, f64)> = Vec::with_capacity(hess.len() + nvar);
    ptr.extend_from_slice(hess);
    for i in 0..nvar {
        ptr.push((i, i, 1e-9));
    }
    let mut q = vec![0.0; nq];
    q[..nvar].copy_from_slice(grad);
    for qi in q.iter_mut().skip(nvar) {
        *qi = mu;
    }
    // A, b
    let mut a: Vec<(usize, usize, f64)> = Vec::with_capacity(jac.len() + 6 * nq);
    let mut b: Vec<f64> = Vec::with_capacity(rows + 2 * nq + 1);
    a.extend_from_slice(jac);
    for (r, &cr) in c.iter().enumerate().take(rows) {
        b.push(-cr);
        if elastic && r >= 3 {
            let e = r - 3;
            a.push((r, nvar + e, -1.0));
            a.push((r, nvar + ne + e, 1.0));
        }
    }
    let mut row = rows;
    let mut nzero = rows;
    if let Some((it, dt)) = fixed_t {
        a.push((row, it, 1.0));
        b.push(dt);
        row += 1;
        nzero += 1;
    }
    // Nonnegative rows: slacks ≥ 0, then bounds.
    for e in 0..2 * ne {
        a.push((row, nvar + e, -1.0));
        b.push(0.0);
        row += 1;
    }
    for i in 0..nvar {
        if dhi[i].is_finite() {
            a.push((row, i, 1.0));
            b.push(dhi[i]);
            row += 1;
        }
        if dlo[i].is_finite() {
            a.push((row, i, -1.0));
            b.push(-dlo[i]);
            row += 1;
        }
    }
    let qp = QpData {
        n: nq,
        p: ptr,
        q,
        a,
        b,
        nzero,
    };
    let (x, z) = ws.solve(&qp)?;
    let d = x[..nvar].to_vec();
    let lin_violation = if elastic {
        x[nvar..].iter().map(|s| s.max(0.0)).sum()
    } else {
        0.0
    };
    let y = z[..rows].to_vec();
    Some(QpOut {
        d,
        y,
        lin_violation,
    })
}

/// Solves the transcription from `guess`.
///
/// `warm` optionally gives costates at the guess' nodes (`N + 1` of them, e.g. from a
/// coarser solve interpolated onto this mesh) to start the multipliers from.
pub fn solve(
    sc: &Scaled,
    guess: &Guess,
    tb: TimeBounds,
    set: &DirectSettings,
    warm: Option<&[[f64; 3]]>,
) -> DirectResult {
    let n = guess.controls.len();
    let lay = Layout { n };
    let nv = lay.len();
    let rows = lay.rows();
    let mut lb = vec![f64::NEG_INFINITY; nv];
    let mut ub = vec![f64::INFINITY; nv];
    for k in 0..n {
        let u = lay.u(k);
        lb[u] = 0.0;
        ub[u] = 1.0;
        lb[u + 1] = -sc.w_max;
        ub[u + 1] = sc.w_max;
    }
    let it = lay.t();
    match tb.fixed {
        Some(t) => {
            lb[it] = t;
            ub[it] = t;
        }
        None => {
            lb[it] = tb.lo;
            ub[it] = tb.hi;
        }
    }
    let prob = Problem {
        sc,
        lay,
        lb,
        ub,
        fixed_t: tb.fixed,
    };
    // Initial point, clamped into the bounds.
    let mut z = pack(&lay, guess);
    z[it] = tb.fixed.unwrap_or(guess.t);
    for ((zi, lo), hi) in z.iter_mut().zip(&prob.lb).zip(&prob.ub).take(nv) {
        *zi = zi.clamp(*lo, *hi);
    }
    let x0 = [0.0, 0.0, sc.theta0];
    z[..3].copy_from_slice(&x0);

    let mut c = vec![0.0; rows];
    let mut g = vec![0.0; nv];
    let mut jac = Vec::new();
    let mut hess = Vec::new();
    let mut y = vec![0.0; rows];
    let mut mu: f64 = 10.0;
    if let Some(lam) = warm.filter(|l| l.len() == n + 1) {
        for r in 0..3 {
            y[r] = -lam[0][r];
        }
        for k in 0..n {
            for r in 0..3 {
                y[3 + 3 * k + r] = -lam[k + 1][r];
            }
        }
        y[3 + 3 * n] = lam[n][0];
        y[4 + 3 * n] = lam[n][1];
        let ymax = y.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        mu = mu.max(2.0 * ymax);
    }
    let mut radius: f64 = set
        .initial_radius
        .unwrap_or(if warm.is_some() { 0.05 } else { 0.5 });
    // Trust-region scale per variable (turn rates in units of ω_max, T relative).
    let tr_scale: Vec<f64> = (0..nv)
        .map(|i| {
            if i != it && i < lay.x(n) && i % 5 == 4 {
                sc.w_max.max(1.0)
            } else {
                1.0
            }
        })
        .collect();
    let mut iterations = 0;
    let mut qp_failures = 0;
    let mut converged = false;
    let mut need_model = true;
    let mut f = prob.cost(&z);
    prob.constraints(&z, &mut c);
    let l1 = |c: &[f64]| -> f64 { c[3..].iter().map(|x| x.abs()).sum() };
    let linf = |c: &[f64]| -> f64 { c.iter().fold(0.0_f64, |m, x| m.max(x.abs())) };
    let t_scale = |z: &[f64]| z[it].abs().max(0.5);
    let mut c_trial = vec![0.0; rows];
    let mut c_soc = vec![0.0; rows];
    // One clarabel workspace per QP kind for the whole solve.
    let mut ws_step = QpWorkspace::default();
    let mut ws_soc = QpWorkspace::default();

    while iterations < set.max_iterations && !set.cancel.is_cancelled() {
        iterations += 1;
        if need_model {
            prob.gradient(&z, &mut g);
            prob.jacobian(&z, &mut jac);
            prob.hessian(&z, &y, &mut hess);
            need_model = false;
        }
        // Trust-region box in step space, intersected with the variable bounds.
        let ts = t_scale(&z);
        let mut dlo = vec![0.0; nv];
        let mut dhi = vec![0.0; nv];
        for i in 0..nv {
            let r = radius * tr_scale[i] * if i == it { ts } else { 1.0 };
            dlo[i] = (prob.lb[i] - z[i]).max(-r);
            dhi[i] = (prob.ub[i] - z[i]).min(r);
            if dlo[i] > dhi[i] {
                dlo[i] = dhi[i];
            }
        }
        // Pinned by equality rows: no bound rows.
        for r in 0..3 {
            dlo[r] = f64::NEG_INFINITY;
            dhi[r] = f64::INFINITY;
        }
        if prob.fixed_t.is_some() {
            dlo[it] = f64::NEG_INFINITY;
            dhi[it] = f64::INFINITY;
        }
        let fixed = prob.fixed_t.map(|_| (it, 0.0));
        let Some(qp) = solve_qp(
            &mut ws_step,
            nv,
            rows,
            &hess,
            &g,
            &jac,
            &c,
            &dlo,
            &dhi,
            mu,
            fixed,
            true,
        ) else {
            qp_failures += 1;
            radius *= 0.25;
            if radius < 1e-10 {
                break;
            }
            continue;
        };
        let d = &qp.d;
        // Predicted merit reduction.
        let mut quad = 0.0;
        for &(i, j, v) in &hess {
            let t = v * d[i] * d[j];
            quad += if i == j { 0.5 * t } else { t };
        }
        let lin: f64 = g.iter().zip(d).map(|(a, b)| a * b).sum();
        let pred = -(lin + quad) + mu * (l1(&c) - qp.lin_violation);
        let ts_now = t_scale(&z);
        let dnorm = d.iter().enumerate().fold(0.0_f64, |m, (i, x)| {
            m.max(x.abs() / (tr_scale[i] * if i == it { ts_now } else { 1.0 }))
        });
        let viol = linf(&c);
        if viol <= set.tolerance && (pred <= 1e-9 * (1.0 + f.abs()) || dnorm <= 1e-10) {
            // A tiny step is a KKT point only if the trust region did not cut it, or
            // the first-order residual itself is small: a stalled iterate whose radius
            // collapsed also takes tiny steps.
            let kkt = kkt_residual(&prob, &z, &g, &jac, &qp.y);
            let gnorm = g.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
            if stationary(dnorm, radius, kkt, gnorm) {
                y = qp.y;
                converged = true;
                break;
            }
        }
        let merit = f + mu * l1(&c);
        let mut z_trial: Vec<f64> = z.iter().zip(d).map(|(a, b)| a + b).collect();
        let mut f_trial = prob.cost(&z_trial);
        prob.constraints(&z_trial, &mut c_trial);
        let mut ared = merit - (f_trial + mu * l1(&c_trial));
        let mut rho = if pred > 0.0 { ared / pred } else { -1.0 };
        if rho < 0.1 && viol < 1e-2 {
            // Second-order correction: least-norm step back onto the linearised
            // constraints evaluated at the trial point.
            let mut lo2 = vec![0.0; nv];
            let mut hi2 = vec![0.0; nv];
            for i in 0..nv {
                lo2[i] = prob.lb[i] - z_trial[i];
                hi2[i] = prob.ub[i] - z_trial[i];
                if lo2[i] > hi2[i] {
                    lo2[i] = hi2[i];
                }
            }
            for r in 0..3 {
                lo2[r] = f64::NEG_INFINITY;
                hi2[r] = f64::INFINITY;
            }
            if prob.fixed_t.is_some() {
                lo2[it] = f64::NEG_INFINITY;
                hi2[it] = f64::INFINITY;
            }
            let ident: Vec<(usize, usize, f64)> = (0..nv).map(|i| (i, i, 1.0)).collect();
            let zero = vec![0.0; nv];
            if let Some(corr) = solve_qp(
                &mut ws_soc,
                nv,
                rows,
                &ident,
                &zero,
                &jac,
                &c_trial,
                &lo2,
                &hi2,
                mu,
                fixed,
                false,
            ) {
                let z_soc: Vec<f64> = z_trial.iter().zip(&corr.d).map(|(a, b)| a + b).collect();
                let f_soc = prob.cost(&z_soc);
                prob.constraints(&z_soc, &mut c_soc);
                let ared_soc = merit - (f_soc + mu * l1(&c_soc));
                let rho_soc = if pred > 0.0 { ared_soc / pred } else { -1.0 };
                if rho_soc >= 0.1 {
                    z_trial = z_soc;
                    f_trial = f_soc;
                    c_trial.copy_from_slice(&c_soc);
                    ared = ared_soc;
                    rho = rho_soc;
                }
            }
        }
        let _ = ared;
        if rho >= 0.1 {
            let at_boundary = dnorm >= 0.9 * radius;
            z = z_trial;
            for ((zi, lo), hi) in z.iter_mut().zip(&prob.lb).zip(&prob.ub).take(nv) {
                *zi = zi.clamp(*lo, *hi);
            }
            f = f_trial;
            c.copy_from_slice(&c_trial);
            y = qp.y;
            need_model = true;
            if rho > 0.75 && at_boundary {
                radius = (radius * 2.0).min(8.0);
            }
        } else {
            radius *= 0.3;
        }
        let ymax = y[3..].iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        if ymax > 0.9 * mu {
            mu = (mu * 4.0).min(1e9);
        }
        if radius < 1e-12 {
            break;
        }
    }
    prob.constraints(&z, &mut c);
    let violation = linf(&c);
    let mut costates = Vec::with_capacity(n + 1);
    costates.push([-y[0], -y[1], -y[2]]);
    for k in 0..n {
        costates.push([-y[3 + 3 * k], -y[4 + 3 * k], -y[5 + 3 * k]]);
    }
    let t = z[it];
    let t_at_upper = tb.fixed.is_none() && tb.hi.is_finite() && t >= tb.hi * (1.0 - 1e-6);
    DirectResult {
        states: (0..=n).map(|k| prob.state(&z, k)).collect(),
        controls: (0..n).map(|k| [z[lay.u(k)], z[lay.u(k) + 1]]).collect(),
        t,
        cost: prob.cost(&z),
        violation,
        iterations,
        converged,
        t_at_upper,
        costates,
        qp_failures,
        final_radius: radius,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// SQP settings of the tests (tolerance 1e-8).
    fn settings(max_iterations: usize, initial_radius: Option<f64>) -> DirectSettings {
        DirectSettings {
            max_iterations,
            tolerance: 1e-8,
            initial_radius,
            cancel: Default::default(),
        }
    }

    #[test]
    fn stopping_rule_rejects_a_collapsed_radius() {
        // Tiny step cut by a collapsed radius at a non-stationary point: not converged.
        assert!(!stationary(1e-11, 1e-11, 0.3, 1.0));
        // Tiny step well inside the region (the SQP step itself): converged.
        assert!(stationary(1e-11, 0.2, 0.3, 1.0));
        // Cut by the radius but first-order stationary: converged.
        assert!(stationary(1e-11, 1e-11, 1e-9, 1.0));
    }

    #[test]
    fn stalled_iterate_is_not_reported_converged() {
        use crate::model::TargetMotion;
        use crate::plan::Weights;
        // Target dead ahead: the straight run at constant speed is exactly feasible
        // (and not optimal).
        let tg = TargetMotion::stationary(3.0, 0.0);
        let sc = Scaled::new(Vec2::zeros(), 0.0, 2.0, 2.0, &tg, &Weights::default(), 3.0);
        let g = turn_then_run_guess(&sc, 12, 1.5, false);
        let tb = TimeBounds {
            lo: 0.5,
            hi: 10.0,
            fixed: None,
        };
        // A trust radius that cannot move the guess within the budget: every step is
        // tiny and on the region's boundary, the guess is feasible but not optimal.
        let stalled = settings(4, Some(1e-13));
        let r = solve(&sc, &g, tb, &stalled, None);
        assert!(!r.converged, "stalled iterate reported converged");
        // The same start with a normal radius converges, to a lower cost.
        let normal = settings(80, None);
        let ok = solve(&sc, &g, tb, &normal, None);
        assert!(ok.converged && ok.cost < r.cost);
    }

    #[test]
    fn resampled_coarse_solution_starts_a_finer_mesh_near_its_optimum() {
        use crate::model::TargetMotion;
        use crate::plan::Weights;
        let tg = TargetMotion {
            x: 2.0,
            y: 2.5,
            vx: 0.3,
            vy: -0.2,
            turn_rate: 0.3,
        };
        let w = Weights {
            wt: 1.0,
            wd: 0.5,
            wv: 0.3,
            wb: 0.0,
        };
        let sc = Scaled::new(Vec2::zeros(), 0.0, 1.0, 1.5, &tg, &w, 3.0);
        let tb = TimeBounds {
            lo: 0.5,
            hi: 20.0,
            fixed: None,
        };
        let set = settings(80, None);
        let coarse = solve(
            &sc,
            &turn_then_run_guess(&sc, 12, 3.0, false),
            tb,
            &set,
            None,
        );
        assert!(coarse.converged);
        // An integer ratio: the coarse arcs split, the same trajectory (up to the
        // converged transcription's defects, which the exact arcs do not carry).
        let (g, lam) = resample(&coarse, 24, coarse.t);
        assert_eq!((g.controls.len(), g.states.len(), lam.len()), (24, 25, 25));
        for k in 0..=12 {
            let (x, l) = (g.states[2 * k], lam[2 * k]);
            let (xc, lc) = (coarse.states[k], coarse.costates[k]);
            assert!((0..3).all(|i| (x[i] - xc[i]).abs() < 1e-6 && (l[i] - lc[i]).abs() < 1e-12));
        }
        // 12 → 40: admissible averaged controls, a start the SQP finishes from in
        // fewer iterations than from the guess, at the same optimum.
        let (g, lam) = resample(&coarse, 40, coarse.t);
        for c in &g.controls {
            assert!((0.0..=1.0).contains(&c[0]) && c[1].abs() <= sc.w_max);
        }
        let end = g.states[40];
        let tgt = sc.tgt(coarse.t);
        assert!((end[0] - tgt.x).hypot(end[1] - tgt.y) < 0.05);
        let from_coarse = solve(&sc, &g, tb, &set, Some(&lam));
        let from_guess = solve(
            &sc,
            &turn_then_run_guess(&sc, 40, 3.0, false),
            tb,
            &set,
            None,
        );
        assert!(from_coarse.converged && from_guess.converged);
        assert!(
            from_coarse.iterations < from_guess.iterations,
            "{} vs {} iterations",
            from_coarse.iterations,
            from_guess.iterations
        );
        assert!((from_coarse.cost - from_guess.cost).abs() < 1e-6 * from_guess.cost);
        assert!((from_coarse.t - from_guess.t).abs() < 1e-5 * from_guess.t);
    }

    #[test]
    fn arc_jacobians_match_finite_differences() {
        for &(th, v, w, dt) in &[
            (0.3, 0.8, 1.1, 0.4),
            (-2.0, 0.5, 1e-4, 0.3),
            (1.0, 0.0, -0.7, 0.2),
        ] {
            let x = [0.1, -0.2, th];
            let a = arc(&x, v, w, dt);
            let eps = 1e-6;
            for j in 0..3 {
                let mut xp = x;
                xp[j] += eps;
                let mut xm = x;
                xm[j] -= eps;
                let (p, m) = (arc(&xp, v, w, dt).next, arc(&xm, v, w, dt).next);
                for r in 0..3 {
                    assert!(((p[r] - m[r]) / (2.0 * eps) - a.jx[r][j]).abs() < 1e-7);
                }
            }
            let fd = |f: &dyn Fn(f64) -> [f64; 3], x: f64| {
                let (p, m) = (f(x + eps), f(x - eps));
                [0, 1, 2].map(|r| (p[r] - m[r]) / (2.0 * eps))
            };
            let dv = fd(&|s| arc(&x, s, w, dt).next, v);
            let dw = fd(&|s| arc(&x, v, s, dt).next, w);
            let dd = fd(&|s| arc(&x, v, w, s).next, dt);
            for r in 0..3 {
                assert!((dv[r] - a.ju[r][0]).abs() < 1e-7);
                assert!((dw[r] - a.ju[r][1]).abs() < 1e-7);
                assert!((dd[r] - a.jdt[r]).abs() < 1e-7);
            }
            // Matches the model's exact step.
            let s = crate::model::unicycle::exact_step(
                &crate::model::State::at_rest(x[0], x[1], x[2]),
                v,
                w,
                dt,
            );
            assert!((s.x - a.next[0]).abs() < 1e-12 && (s.y - a.next[1]).abs() < 1e-12);
        }
    }
}
