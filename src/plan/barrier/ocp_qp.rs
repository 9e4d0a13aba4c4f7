//! A structured interior-point solver for optimal-control QPs (Riccati recursion).
//!
//! **Problem** (`N` stages, states `x_k ∈ ℝ^NX` at the nodes `k = 0..N` with `x_0`
//! given, inputs `u_k ∈ ℝ^NU` on the stages `k = 0..N−1`, one scalar parameter `p`
//! shared by all stages):
//!
//! ```text
//! min  Σ_{k<N} ½u_kᵀR_k u_k + r_kᵀu_k + u_kᵀS_k x_k
//!    + Σ_{1≤k≤N} ½x_kᵀQ_k x_k + q_kᵀx_k + p·m_kᵀx_k  +  ½ P_p p² + q_p p
//! s.t. x_{k+1} = A_k x_k + B_k u_k + g_k p + c_k          (k = 0..N−1)
//!      c_iᵀ x_k + d_iᵀ u_k ≤ e_i      for the rows i of stage k (k = 0..N; no u at N)
//!      p_lo ≤ p ≤ p_hi                 (or p fixed)
//! ```
//!
//! The cost must be strictly convex in the inputs (`R_k + BᵀPB ≻ 0` along the
//! recursion, e.g. `R_k ≻ 0` and `Q_k ⪰ 0`).
//!
//! **Method.** A primal-dual interior-point method with Mehrotra's predictor–corrector
//! (slacks `s ≥ 0`, multipliers `λ ≥ 0` of the inequalities, `y` of the dynamics),
//! started by CVXOPT's rule (one least-squares solve with unit scaling, then shifted
//! into the positive orthant). Every Newton system is the KKT system of an
//! equality-constrained LQ problem — the inequalities enter as the stage Hessian terms
//! `Σ (λ_i/s_i)[c_i; d_i][c_i; d_i]ᵀ` — and is solved by a Riccati recursion in
//! `O(N·(NX+NU)³)`; the parameter is eliminated by a Schur complement (one extra
//! Riccati solve for its column per iteration). A factorisation serves the predictor
//! and the corrector.
//!
//! **Statuses.** `Solved` when the primal and dual residuals and the duality gap are
//! below the tolerance (relative to the data, as clarabel measures them); `PrimalInfeasible` when the
//! multipliers have grown into a Farkas certificate (`‖Eᵀy + Gᵀλ‖ ≤ 10⁻⁷·|eᵀy + hᵀλ|`
//! with a negative dual objective `eᵀy + hᵀλ`, checked on every iterate; `10⁻⁴` when the
//! solve stops on a numerical failure or the iteration limit); `AlmostSolved` when it
//! stops so within 100× the tolerance; `MaxIterations`; `NumericalError` when a
//! Riccati step loses positive definiteness even with a small diagonal shift.
//!
//! All buffers are allocated by [`OcpIpm::new`]; [`OcpIpm::solve`] allocates nothing.

// index loops over stages and rows read as the formulas they implement
#![allow(clippy::needless_range_loop)]

use nalgebra::{Cholesky, SMatrix, SVector};

/// One inequality row of a stage: `cxᵀ x_k + duᵀ u_k ≤ bound`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row<const NX: usize, const NU: usize> {
    pub cx: SVector<f64, NX>,
    pub du: SVector<f64, NU>,
    pub bound: f64,
}

impl<const NX: usize, const NU: usize> Default for Row<NX, NU> {
    fn default() -> Self {
        Self {
            cx: SVector::zeros(),
            du: SVector::zeros(),
            bound: 1.0,
        }
    }
}

/// The data of a structured QP (module doc); every field is overwritten in place.
#[derive(Debug, Clone)]
pub struct OcpQp<const NX: usize, const NU: usize> {
    /// Number of stages `N`.
    pub n: usize,
    /// The given initial state.
    pub x0: SVector<f64, NX>,
    /// Dynamics `A_k`, `B_k`, parameter column `g_k`, offset `c_k` (`k = 0..N−1`).
    pub a: Vec<SMatrix<f64, NX, NX>>,
    pub b: Vec<SMatrix<f64, NX, NU>>,
    pub g: Vec<SVector<f64, NX>>,
    pub c: Vec<SVector<f64, NX>>,
    /// Input cost `R_k`, `r_k`, cross term `S_k` (`k = 0..N−1`; `S_0` meets the fixed `x_0`).
    pub r: Vec<SMatrix<f64, NU, NU>>,
    pub ru: Vec<SVector<f64, NU>>,
    pub s: Vec<SMatrix<f64, NU, NX>>,
    /// State cost `Q_k`, `q_k`, parameter cross term `m_k` (`k = 0..N`; index 0 unused).
    pub q: Vec<SMatrix<f64, NX, NX>>,
    pub qx: Vec<SVector<f64, NX>>,
    pub m: Vec<SVector<f64, NX>>,
    /// Parameter cost `P_p`, `q_p`.
    pub p_hess: f64,
    pub p_lin: f64,
    /// Parameter bounds (either may be infinite); ignored when `p_fixed` is set.
    pub p_lo: f64,
    pub p_hi: f64,
    /// A fixed parameter value (no parameter decision).
    pub p_fixed: Option<f64>,
    /// Inequality rows, stage by stage (see [`Self::rows_of`]).
    pub rows: Vec<Row<NX, NU>>,
    row_start: Vec<usize>,
}

impl<const NX: usize, const NU: usize> OcpQp<NX, NU> {
    /// A QP of `n` stages with `rows_per_stage[k]` inequality rows at stage `k`
    /// (`k = 0..=n`); all data zero, rows `0 ≤ 1`, parameter fixed at 0.
    ///
    /// # Panics
    /// When `rows_per_stage.len() != n + 1` or `n == 0`.
    pub fn new(n: usize, rows_per_stage: &[usize]) -> Self {
        assert!(
            n > 0 && rows_per_stage.len() == n + 1,
            "OcpQp::new: rows per stage 0..=n"
        );
        let mut row_start = Vec::with_capacity(n + 2);
        let mut acc = 0;
        row_start.push(0);
        for &r in rows_per_stage {
            acc += r;
            row_start.push(acc);
        }
        Self {
            n,
            x0: SVector::zeros(),
            a: vec![SMatrix::identity(); n],
            b: vec![SMatrix::zeros(); n],
            g: vec![SVector::zeros(); n],
            c: vec![SVector::zeros(); n],
            r: vec![SMatrix::identity(); n],
            ru: vec![SVector::zeros(); n],
            s: vec![SMatrix::zeros(); n],
            q: vec![SMatrix::zeros(); n + 1],
            qx: vec![SVector::zeros(); n + 1],
            m: vec![SVector::zeros(); n + 1],
            p_hess: 1.0,
            p_lin: 0.0,
            p_lo: f64::NEG_INFINITY,
            p_hi: f64::INFINITY,
            p_fixed: Some(0.0),
            rows: vec![Row::default(); acc],
            row_start,
        }
    }

    /// Index range of the rows of stage `k` in [`Self::rows`].
    pub fn rows_of(&self, k: usize) -> std::ops::Range<usize> {
        self.row_start[k]..self.row_start[k + 1]
    }

    /// Number of stage rows.
    pub fn row_count(&self) -> usize {
        self.rows.len()
    }
}

/// Settings of [`OcpIpm`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IpmSettings {
    /// Relative tolerance on the residuals and the gap.
    pub tolerance: f64,
    /// Most interior-point iterations.
    pub max_iter: u32,
}

impl Default for IpmSettings {
    fn default() -> Self {
        Self {
            tolerance: 1e-6,
            max_iter: 50,
        }
    }
}

/// Outcome of [`OcpIpm::solve`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IpmStatus {
    Solved,
    /// Stopped by a numerical failure or the iteration limit at an iterate within
    /// 100× the tolerance.
    AlmostSolved,
    PrimalInfeasible,
    MaxIterations,
    NumericalError,
}

/// The primal-dual iterate: inputs, states (`x[0]` is the given `x_0`), parameter,
/// dynamics multipliers, stage-row and parameter-row slacks and multipliers.
#[derive(Debug, Clone)]
struct Iterate<const NX: usize, const NU: usize> {
    u: Vec<SVector<f64, NU>>,
    x: Vec<SVector<f64, NX>>,
    p: f64,
    y: Vec<SVector<f64, NX>>,
    s: Vec<f64>,
    lam: Vec<f64>,
}

impl<const NX: usize, const NU: usize> Iterate<NX, NU> {
    fn new(n: usize, m: usize) -> Self {
        Self {
            u: vec![SVector::zeros(); n],
            x: vec![SVector::zeros(); n + 1],
            p: 0.0,
            y: vec![SVector::zeros(); n],
            s: vec![0.0; m],
            lam: vec![0.0; m],
        }
    }
}

/// Riccati factors of one Newton matrix.
#[derive(Debug, Clone)]
struct Factors<const NX: usize, const NU: usize> {
    /// Cost-to-go Hessians `P_k` (`k = 0..N`).
    pp: Vec<SMatrix<f64, NX, NX>>,
    /// Feedback gains `K_k`.
    kk: Vec<SMatrix<f64, NU, NX>>,
    /// Cholesky factors of `R̂_k + B_kᵀP_{k+1}B_k`.
    chol: Vec<Option<Cholesky<f64, nalgebra::Const<NU>>>>,
    /// Scaled stage Hessians `Q̂_k`, `R̂_k`, `Ŝ_k` and the parameter's `P̂_p`.
    qh: Vec<SMatrix<f64, NX, NX>>,
    rh: Vec<SMatrix<f64, NU, NU>>,
    sh: Vec<SMatrix<f64, NU, NX>>,
    ph: f64,
    /// The parameter column's solution and the Schur complement.
    col: Direction<NX, NU>,
    schur: f64,
}

/// A Newton direction (`u`, `x`, `p`, dynamics multipliers `y`).
#[derive(Debug, Clone)]
struct Direction<const NX: usize, const NU: usize> {
    u: Vec<SVector<f64, NU>>,
    x: Vec<SVector<f64, NX>>,
    p: f64,
    y: Vec<SVector<f64, NX>>,
}

impl<const NX: usize, const NU: usize> Direction<NX, NU> {
    /// A placeholder that owns no heap memory (for taking a buffer out of `self`).
    fn empty() -> Self {
        Self {
            u: Vec::new(),
            x: Vec::new(),
            p: 0.0,
            y: Vec::new(),
        }
    }

    fn new(n: usize) -> Self {
        Self {
            u: vec![SVector::zeros(); n],
            x: vec![SVector::zeros(); n + 1],
            p: 0.0,
            y: vec![SVector::zeros(); n],
        }
    }
}

/// The structured interior-point solver: its QP data ([`Self::qp`]) and buffers.
#[derive(Debug, Clone)]
pub struct OcpIpm<const NX: usize, const NU: usize> {
    /// The problem data; overwrite it, then [`Self::solve`].
    pub qp: OcpQp<NX, NU>,
    pub settings: IpmSettings,
    it: Iterate<NX, NU>,
    f: Factors<NX, NU>,
    // residuals: dual (u, x, p), dynamics, inequalities (stage rows then p rows)
    rd_u: Vec<SVector<f64, NU>>,
    rd_x: Vec<SVector<f64, NX>>,
    rd_p: f64,
    re: Vec<SVector<f64, NX>>,
    ri: Vec<f64>,
    // Newton right-hand side and helpers
    rho_u: Vec<SVector<f64, NU>>,
    rho_x: Vec<SVector<f64, NX>>,
    rho_p: f64,
    off: Vec<SVector<f64, NX>>,
    pv: Vec<SVector<f64, NX>>,
    kv: Vec<SVector<f64, NU>>,
    w: Vec<f64>,
    rc: Vec<f64>,
    gdz: Vec<f64>,
    d_aff: Direction<NX, NU>,
    ds_aff: Vec<f64>,
    dl_aff: Vec<f64>,
    ds: Vec<f64>,
    dl: Vec<f64>,
    /// Interior-point iterations of the last solve.
    pub iterations: u32,
}

/// Number of parameter rows (upper, lower bound).
const P_ROWS: usize = 2;

impl<const NX: usize, const NU: usize> OcpIpm<NX, NU> {
    /// A solver for QPs of `n` stages with `rows_per_stage` rows (see [`OcpQp::new`]).
    ///
    /// # Panics
    /// As [`OcpQp::new`].
    pub fn new(n: usize, rows_per_stage: &[usize], settings: IpmSettings) -> Self {
        let qp = OcpQp::new(n, rows_per_stage);
        let m = qp.row_count() + P_ROWS;
        Self {
            qp,
            settings,
            it: Iterate::new(n, m),
            f: Factors {
                pp: vec![SMatrix::zeros(); n + 1],
                kk: vec![SMatrix::zeros(); n],
                chol: vec![None; n],
                qh: vec![SMatrix::zeros(); n + 1],
                rh: vec![SMatrix::zeros(); n],
                sh: vec![SMatrix::zeros(); n],
                ph: 0.0,
                col: Direction::new(n),
                schur: 1.0,
            },
            rd_u: vec![SVector::zeros(); n],
            rd_x: vec![SVector::zeros(); n + 1],
            rd_p: 0.0,
            re: vec![SVector::zeros(); n],
            ri: vec![0.0; m],
            rho_u: vec![SVector::zeros(); n],
            rho_x: vec![SVector::zeros(); n + 1],
            rho_p: 0.0,
            off: vec![SVector::zeros(); n],
            pv: vec![SVector::zeros(); n + 1],
            kv: vec![SVector::zeros(); n],
            w: vec![0.0; m],
            rc: vec![0.0; m],
            gdz: vec![0.0; m],
            d_aff: Direction::new(n),
            ds_aff: vec![0.0; m],
            dl_aff: vec![0.0; m],
            ds: vec![0.0; m],
            dl: vec![0.0; m],
            iterations: 0,
        }
    }

    /// Inputs of the last solve.
    pub fn inputs(&self) -> &[SVector<f64, NU>] {
        &self.it.u
    }

    /// States of the last solve (`[0]` is `x_0`).
    pub fn states(&self) -> &[SVector<f64, NX>] {
        &self.it.x
    }

    /// Parameter of the last solve.
    pub fn parameter(&self) -> f64 {
        self.it.p
    }

    /// Dynamics multipliers of the last solve.
    pub fn dynamics_multipliers(&self) -> &[SVector<f64, NX>] {
        &self.it.y
    }

    /// Multipliers of the stage rows of the last solve.
    pub fn row_multipliers(&self) -> &[f64] {
        &self.it.lam[..self.qp.row_count()]
    }

    fn param_free(&self) -> bool {
        self.qp.p_fixed.is_none()
    }

    /// Whether inequality `i` (stage rows, then the parameter's upper and lower bound)
    /// takes part in the solve.
    fn active(&self, i: usize) -> bool {
        let nr = self.qp.row_count();
        if i < nr {
            return true;
        }
        self.param_free()
            && if i == nr {
                self.qp.p_hi.is_finite()
            } else {
                self.qp.p_lo.is_finite()
            }
    }

    /// `(coefficient of p, bound)` of parameter row `j` (0 upper, 1 lower).
    fn p_row(&self, j: usize) -> (f64, f64) {
        if j == 0 {
            (1.0, self.qp.p_hi)
        } else {
            (-1.0, -self.qp.p_lo)
        }
    }

    /// `G·(u, x, p)` (the `x[0]` term included: zero in a direction).
    fn g_apply(&self, u: &[SVector<f64, NU>], x: &[SVector<f64, NX>], p: f64, out: &mut [f64]) {
        let qp = &self.qp;
        for k in 0..=qp.n {
            for i in qp.rows_of(k) {
                let row = &qp.rows[i];
                let mut v = row.cx.dot(&x[k]);
                if k < qp.n {
                    v += row.du.dot(&u[k]);
                }
                out[i] = v;
            }
        }
        let nr = qp.row_count();
        for j in 0..P_ROWS {
            out[nr + j] = if self.active(nr + j) {
                self.p_row(j).0 * p
            } else {
                0.0
            };
        }
    }

    /// Adds `Gᵀv` (active rows) to `(gu, gx, gp)`.
    fn gt_add(
        &self,
        v: &[f64],
        gu: &mut [SVector<f64, NU>],
        gx: &mut [SVector<f64, NX>],
        gp: &mut f64,
    ) {
        let qp = &self.qp;
        for k in 0..=qp.n {
            for i in qp.rows_of(k) {
                let row = &qp.rows[i];
                if k >= 1 {
                    gx[k] += row.cx * v[i];
                }
                if k < qp.n {
                    gu[k] += row.du * v[i];
                }
            }
        }
        let nr = qp.row_count();
        for j in 0..P_ROWS {
            if self.active(nr + j) {
                *gp += self.p_row(j).0 * v[nr + j];
            }
        }
    }

    /// Residuals at the iterate: dual `rd = Hz + f + Eᵀy + Gᵀλ`, dynamics `re`,
    /// inequalities `ri = Gz + s − h`. Returns the primal objective.
    fn residuals(&mut self) -> f64 {
        let n = self.qp.n;
        let qp = &self.qp;
        let it = &self.it;
        let mut obj = 0.0;
        for k in 0..n {
            let hu = qp.r[k] * it.u[k] + qp.s[k] * it.x[k];
            obj += 0.5 * it.u[k].dot(&(qp.r[k] * it.u[k]))
                + qp.ru[k].dot(&it.u[k])
                + it.u[k].dot(&(qp.s[k] * it.x[k]));
            self.rd_u[k] = hu + qp.ru[k] - qp.b[k].transpose() * it.y[k];
            self.re[k] =
                it.x[k + 1] - qp.a[k] * it.x[k] - qp.b[k] * it.u[k] - qp.g[k] * it.p - qp.c[k];
        }
        self.rd_p = qp.p_hess * it.p + qp.p_lin;
        obj += 0.5 * qp.p_hess * it.p * it.p + qp.p_lin * it.p;
        self.rd_x[0] = SVector::zeros();
        for k in 1..=n {
            let mut g = qp.q[k] * it.x[k] + qp.qx[k] + qp.m[k] * it.p + it.y[k - 1];
            obj += 0.5 * it.x[k].dot(&(qp.q[k] * it.x[k]))
                + qp.qx[k].dot(&it.x[k])
                + it.p * qp.m[k].dot(&it.x[k]);
            self.rd_p += qp.m[k].dot(&it.x[k]) - qp.g[k - 1].dot(&it.y[k - 1]);
            if k < n {
                g += qp.s[k].transpose() * it.u[k] - qp.a[k].transpose() * it.y[k];
            }
            self.rd_x[k] = g;
        }
        let mut ri = std::mem::take(&mut self.ri);
        self.g_apply(&self.it.u, &self.it.x, self.it.p, &mut ri);
        let nr = self.qp.row_count();
        for i in 0..ri.len() {
            if self.active(i) {
                let h = if i < nr {
                    self.qp.rows[i].bound
                } else {
                    self.p_row(i - nr).1
                };
                ri[i] += self.it.s[i] - h;
            } else {
                ri[i] = 0.0;
            }
        }
        self.ri = ri;
        let lam = std::mem::take(&mut self.it.lam);
        let (mut gu, mut gx, mut gp) = (
            std::mem::take(&mut self.rd_u),
            std::mem::take(&mut self.rd_x),
            self.rd_p,
        );
        self.gt_add(&lam, &mut gu, &mut gx, &mut gp);
        self.rd_u = gu;
        self.rd_x = gx;
        self.rd_p = gp;
        self.it.lam = lam;
        obj
    }

    /// Riccati factorisation of the Newton matrix with row weights `w`.
    fn factor(&mut self) -> bool {
        let qp = &self.qp;
        let n = qp.n;
        let f = &mut self.f;
        for k in 0..n {
            f.rh[k] = qp.r[k];
            f.sh[k] = qp.s[k];
        }
        for k in 0..=n {
            f.qh[k] = qp.q[k];
        }
        for k in 0..=n {
            for i in qp.rows_of(k) {
                let row = &qp.rows[i];
                let wi = self.w[i];
                if wi == 0.0 {
                    continue;
                }
                if k < n {
                    f.rh[k] += row.du * (row.du.transpose() * wi);
                    f.sh[k] += row.du * (row.cx.transpose() * wi);
                }
                f.qh[k] += row.cx * (row.cx.transpose() * wi);
            }
        }
        let nr = qp.row_count();
        f.ph = qp.p_hess + self.w[nr] + self.w[nr + 1];
        f.pp[n] = f.qh[n];
        for k in (0..n).rev() {
            let bp = qp.b[k].transpose() * f.pp[k + 1];
            let huu = f.rh[k] + bp * qp.b[k];
            let hux = f.sh[k] + bp * qp.a[k];
            // a Riccati step that lost definiteness to rounding (huge row weights at
            // the end of a solve) is retried with a growing diagonal shift
            let scale = (0..NU).map(|i| huu[(i, i)].abs()).fold(1.0, f64::max);
            let mut shift = 0.0;
            let ch = loop {
                let mut hs = huu;
                for i in 0..NU {
                    hs[(i, i)] += shift;
                }
                if let Some(ch) = Cholesky::new(hs) {
                    break Some(ch);
                }
                if shift > 1e-6 * scale {
                    break None;
                }
                shift = if shift == 0.0 {
                    1e-14 * scale
                } else {
                    shift * 100.0
                };
            };
            let Some(ch) = ch else {
                return false;
            };
            let kk = -ch.solve(&hux);
            if k >= 1 {
                let p =
                    f.qh[k] + qp.a[k].transpose() * f.pp[k + 1] * qp.a[k] + hux.transpose() * kk;
                f.pp[k] = 0.5 * (p + p.transpose());
            }
            f.kk[k] = kk;
            f.chol[k] = Some(ch);
        }
        if self.param_free() {
            // the parameter's column: linear terms m_k, offsets g_k
            for k in 0..n {
                self.rho_u[k] = SVector::zeros();
                self.off[k] = qp.g[k];
            }
            for k in 0..=n {
                self.rho_x[k] = qp.m[k];
            }
            let mut col = std::mem::replace(&mut self.f.col, Direction::empty());
            let ok = self.lq_solve(&mut col);
            let mut schur = self.f.ph;
            for k in 1..=n {
                schur += self.qp.m[k].dot(&col.x[k]) - self.qp.g[k - 1].dot(&col.y[k - 1]);
            }
            self.f.col = col;
            self.f.schur = schur;
            if !ok || schur.is_nan() || schur <= 0.0 || !schur.is_finite() {
                return false;
            }
        }
        true
    }

    /// Solves the LQ problem with linear terms `rho_u`, `rho_x`, offsets `off` and
    /// `Δx_0 = 0` on the current factors into `d` (parameter step 0).
    fn lq_solve(&mut self, d: &mut Direction<NX, NU>) -> bool {
        let n = self.qp.n;
        let qp = &self.qp;
        let f = &self.f;
        self.pv[n] = self.rho_x[n];
        for k in (0..n).rev() {
            let t = f.pp[k + 1] * self.off[k] + self.pv[k + 1];
            let gu = self.rho_u[k] + qp.b[k].transpose() * t;
            let Some(ch) = f.chol[k].as_ref() else {
                return false;
            };
            self.kv[k] = -ch.solve(&gu);
            if k >= 1 {
                self.pv[k] = self.rho_x[k] + qp.a[k].transpose() * t + f.kk[k].transpose() * gu;
            }
        }
        d.x[0] = SVector::zeros();
        for k in 0..n {
            d.u[k] = f.kk[k] * d.x[k] + self.kv[k];
            d.x[k + 1] = qp.a[k] * d.x[k] + qp.b[k] * d.u[k] + self.off[k];
            d.y[k] = -(f.pp[k + 1] * d.x[k + 1] + self.pv[k + 1]);
        }
        d.p = 0.0;
        true
    }

    /// Newton direction for `ρ = rd + Gᵀ(w∘ri − rc/s)` and the dynamics residual:
    /// `[Ĥ Eᵀ; E 0]·(Δz, Δy) = −(ρ, re)`.
    fn newton(&mut self, rc_over_s: bool, d: &mut Direction<NX, NU>) -> bool {
        let n = self.qp.n;
        for k in 0..n {
            self.rho_u[k] = self.rd_u[k];
            self.off[k] = -self.re[k];
        }
        for k in 0..=n {
            self.rho_x[k] = self.rd_x[k];
        }
        self.rho_p = self.rd_p;
        let mut v = std::mem::take(&mut self.gdz);
        for i in 0..v.len() {
            v[i] = if self.active(i) {
                let mut t = self.w[i] * self.ri[i];
                if rc_over_s {
                    t -= self.rc[i] / self.it.s[i];
                }
                t
            } else {
                0.0
            };
        }
        let (mut gu, mut gx, mut gp) = (
            std::mem::take(&mut self.rho_u),
            std::mem::take(&mut self.rho_x),
            self.rho_p,
        );
        self.gt_add(&v, &mut gu, &mut gx, &mut gp);
        self.rho_u = gu;
        self.rho_x = gx;
        self.rho_p = gp;
        self.gdz = v;
        // the LQ solve minimises ½ΔᵀĤΔ + ρᵀΔ, i.e. Ĥ Δ + … = −ρ
        if !self.lq_solve(d) {
            return false;
        }
        if self.param_free() {
            let mut num = self.rho_p;
            for k in 1..=n {
                num += self.qp.m[k].dot(&d.x[k]) - self.qp.g[k - 1].dot(&d.y[k - 1]);
            }
            let dp = -num / self.f.schur;
            let col = &self.f.col;
            for k in 0..n {
                d.u[k] += col.u[k] * dp;
                d.x[k + 1] += col.x[k + 1] * dp;
                d.y[k] += col.y[k] * dp;
            }
            d.p = dp;
        }
        true
    }

    /// `Δs = −ri − GΔz`, `Δλ = w∘(GΔz + ri) − rc/s` for a direction.
    fn slack_steps(&mut self, d: &Direction<NX, NU>, ds: &mut [f64], dl: &mut [f64]) {
        let mut gdz = std::mem::take(&mut self.gdz);
        self.g_apply(&d.u, &d.x, d.p, &mut gdz);
        for i in 0..gdz.len() {
            if self.active(i) {
                ds[i] = -self.ri[i] - gdz[i];
                dl[i] = self.w[i] * (gdz[i] + self.ri[i]) - self.rc[i] / self.it.s[i];
            } else {
                ds[i] = 0.0;
                dl[i] = 0.0;
            }
        }
        self.gdz = gdz;
    }

    /// Largest `α ≤ 1` keeping `s + αΔs ≥ 0` and `λ + αΔλ ≥ 0`.
    fn max_step(&self, ds: &[f64], dl: &[f64]) -> f64 {
        let mut a: f64 = 1.0;
        for i in 0..ds.len() {
            if !self.active(i) {
                continue;
            }
            if ds[i] < 0.0 {
                a = a.min(-self.it.s[i] / ds[i]);
            }
            if dl[i] < 0.0 {
                a = a.min(-self.it.lam[i] / dl[i]);
            }
        }
        a
    }

    fn norm_inf<const D: usize>(v: &[SVector<f64, D>]) -> f64 {
        v.iter().map(|x| x.amax()).fold(0.0, f64::max)
    }

    /// Whether the multipliers are a Farkas certificate of primal infeasibility:
    /// `‖Eᵀy + Gᵀλ‖ ≤ ε·|eᵀy + hᵀλ|` with `eᵀy + hᵀλ < 0`.
    fn infeasibility_certificate(&mut self, eps: f64) -> bool {
        let n = self.qp.n;
        let qp = &self.qp;
        let it = &self.it;
        // dual objective part: eᵀy + hᵀλ (e_0 includes A_0 x_0; h of stage 0 less cx·x_0)
        let mut t = 0.0;
        for k in 0..n {
            let mut e = qp.c[k];
            if k == 0 {
                e += qp.a[0] * qp.x0;
            }
            t += e.dot(&it.y[k]);
        }
        let nr = qp.row_count();
        for i in 0..nr {
            let mut h = qp.rows[i].bound;
            if i < qp.rows_of(0).end {
                h -= qp.rows[i].cx.dot(&qp.x0);
            }
            t += h * it.lam[i];
        }
        for j in 0..P_ROWS {
            if self.active(nr + j) {
                t += self.p_row(j).1 * it.lam[nr + j];
            }
        }
        if t.is_nan() || t >= 0.0 {
            return false;
        }
        // Eᵀy + Gᵀλ
        for k in 0..n {
            self.rho_u[k] = -(qp.b[k].transpose() * it.y[k]);
        }
        self.rho_x[0] = SVector::zeros();
        let mut gp = 0.0;
        for k in 1..=n {
            let mut g = it.y[k - 1];
            if k < n {
                g -= qp.a[k].transpose() * it.y[k];
            }
            gp -= qp.g[k - 1].dot(&it.y[k - 1]);
            self.rho_x[k] = g;
        }
        let (mut gu, mut gx) = (
            std::mem::take(&mut self.rho_u),
            std::mem::take(&mut self.rho_x),
        );
        self.gt_add(&self.it.lam, &mut gu, &mut gx, &mut gp);
        let res = Self::norm_inf(&gu).max(Self::norm_inf(&gx)).max(gp.abs());
        self.rho_u = gu;
        self.rho_x = gx;
        res <= eps * (-t)
    }

    /// Solves the QP in [`Self::qp`]; the solution is in [`Self::inputs`],
    /// [`Self::states`], [`Self::parameter`].
    pub fn solve(&mut self) -> IpmStatus {
        let n = self.qp.n;
        let m = self.it.s.len();
        let tol = self.settings.tolerance;
        self.iterations = 0;
        // data scales for the relative criteria
        let mut scale_p: f64 = 1.0;
        let mut scale_d: f64 = 1.0;
        for k in 0..n {
            scale_p = scale_p.max(self.qp.c[k].amax());
            scale_d = scale_d.max(self.qp.ru[k].amax());
        }
        for k in 1..=n {
            scale_d = scale_d.max(self.qp.qx[k].amax());
        }
        scale_d = scale_d.max(self.qp.p_lin.abs());
        for r in &self.qp.rows {
            if r.bound.is_finite() {
                scale_p = scale_p.max(r.bound.abs());
            }
        }
        // start: z = 0 (x_0 given), y = λ = s = 0, one solve with unit weights
        let it = &mut self.it;
        it.x[0] = self.qp.x0;
        for k in 0..n {
            it.u[k] = SVector::zeros();
            it.x[k + 1] = SVector::zeros();
            it.y[k] = SVector::zeros();
        }
        it.p = self.qp.p_fixed.unwrap_or(0.0);
        it.s.iter_mut().for_each(|v| *v = 0.0);
        it.lam.iter_mut().for_each(|v| *v = 0.0);
        let mut m_active = 0;
        for i in 0..m {
            self.w[i] = if self.active(i) {
                m_active += 1;
                1.0
            } else {
                0.0
            };
            self.rc[i] = 0.0;
        }
        self.residuals();
        if !self.factor() {
            return IpmStatus::NumericalError;
        }
        let mut d = std::mem::replace(&mut self.d_aff, Direction::empty());
        // rc = 0 and s = 0: the unit-weight least-squares step
        let ok = self.newton(false, &mut d);
        if !ok {
            self.d_aff = d;
            return IpmStatus::NumericalError;
        }
        self.apply(&d, 1.0);
        self.it.y.copy_from_slice(&d.y);
        let mut gz = std::mem::take(&mut self.gdz);
        self.g_apply(&self.it.u, &self.it.x, self.it.p, &mut gz);
        let nr = self.qp.row_count();
        let (mut smin, mut lmin) = (f64::INFINITY, f64::INFINITY);
        for i in 0..m {
            if !self.active(i) {
                self.it.s[i] = 1.0;
                self.it.lam[i] = 0.0;
                continue;
            }
            let h = if i < nr {
                self.qp.rows[i].bound
            } else {
                self.p_row(i - nr).1
            };
            self.it.s[i] = h - gz[i];
            self.it.lam[i] = gz[i] - h;
            smin = smin.min(self.it.s[i]);
            lmin = lmin.min(self.it.lam[i]);
        }
        self.gdz = gz;
        if m_active > 0 {
            let shift_s = if smin < 1e-8 { 1.0 - smin } else { 0.0 };
            let shift_l = if lmin < 1e-8 { 1.0 - lmin } else { 0.0 };
            for i in 0..m {
                if self.active(i) {
                    self.it.s[i] += shift_s;
                    self.it.lam[i] += shift_l;
                }
            }
        }
        let mut ds_aff = std::mem::take(&mut self.ds_aff);
        let mut dl_aff = std::mem::take(&mut self.dl_aff);
        let mut ds = std::mem::take(&mut self.ds);
        let mut dl = std::mem::take(&mut self.dl);
        let mut near = false;
        let status = loop {
            let obj = self.residuals();
            let gap: f64 = (0..m)
                .filter(|&i| self.active(i))
                .map(|i| self.it.s[i] * self.it.lam[i])
                .sum();
            let res_p = Self::norm_inf(&self.re).max(
                (0..m)
                    .filter(|&i| self.active(i))
                    .map(|i| self.ri[i].abs())
                    .fold(0.0, f64::max),
            );
            let res_d = Self::norm_inf(&self.rd_u)
                .max(Self::norm_inf(&self.rd_x[1..]))
                .max(if self.param_free() {
                    self.rd_p.abs()
                } else {
                    0.0
                });
            if !(obj.is_finite() && gap.is_finite() && res_p.is_finite() && res_d.is_finite()) {
                near = false;
                break IpmStatus::NumericalError;
            }
            let within = |f: f64| {
                res_p <= f * tol * scale_p
                    && res_d <= f * tol * scale_d
                    && (m_active == 0 || gap <= f * tol * obj.abs().max(1.0))
            };
            if within(1.0) {
                break IpmStatus::Solved;
            }
            near = within(100.0);
            if m_active > 0 && self.infeasibility_certificate(1e-7) {
                break IpmStatus::PrimalInfeasible;
            }
            if self.iterations >= self.settings.max_iter {
                break IpmStatus::MaxIterations;
            }
            self.iterations += 1;
            let mu = gap / m_active.max(1) as f64;
            for i in 0..m {
                if self.active(i) {
                    self.w[i] = self.it.lam[i] / self.it.s[i];
                    self.rc[i] = self.it.s[i] * self.it.lam[i];
                } else {
                    self.w[i] = 0.0;
                    self.rc[i] = 0.0;
                }
            }
            if !self.factor() {
                break IpmStatus::NumericalError;
            }
            // predictor
            if !self.newton(true, &mut d) {
                break IpmStatus::NumericalError;
            }
            self.slack_steps(&d, &mut ds_aff, &mut dl_aff);
            let a_aff = self.max_step(&ds_aff, &dl_aff);
            let mut mu_aff = 0.0;
            for i in 0..m {
                if self.active(i) {
                    mu_aff +=
                        (self.it.s[i] + a_aff * ds_aff[i]) * (self.it.lam[i] + a_aff * dl_aff[i]);
                }
            }
            mu_aff /= m_active.max(1) as f64;
            let sigma = (mu_aff / mu).clamp(0.0, 1.0).powi(3);
            // corrector
            for i in 0..m {
                if self.active(i) {
                    self.rc[i] = self.it.s[i] * self.it.lam[i] + ds_aff[i] * dl_aff[i] - sigma * mu;
                }
            }
            if !self.newton(true, &mut d) {
                break IpmStatus::NumericalError;
            }
            self.slack_steps(&d, &mut ds, &mut dl);
            let alpha = (0.99 * self.max_step(&ds, &dl)).min(1.0);
            self.apply(&d, alpha);
            for k in 0..n {
                self.it.y[k] += d.y[k] * alpha;
            }
            for i in 0..m {
                if self.active(i) {
                    self.it.s[i] += alpha * ds[i];
                    self.it.lam[i] += alpha * dl[i];
                }
            }
        };
        let status = match status {
            IpmStatus::NumericalError | IpmStatus::MaxIterations if near => IpmStatus::AlmostSolved,
            // stopped while the multipliers diverge: a looser certificate
            IpmStatus::NumericalError | IpmStatus::MaxIterations
                if m_active > 0 && self.infeasibility_certificate(1e-4) =>
            {
                IpmStatus::PrimalInfeasible
            }
            st => st,
        };
        self.d_aff = d;
        self.ds_aff = ds_aff;
        self.dl_aff = dl_aff;
        self.ds = ds;
        self.dl = dl;
        status
    }

    /// `z += α·d` (inputs, states `1..=N`, parameter).
    fn apply(&mut self, d: &Direction<NX, NU>, alpha: f64) {
        let n = self.qp.n;
        for k in 0..n {
            self.it.u[k] += d.u[k] * alpha;
            self.it.x[k + 1] += d.x[k + 1] * alpha;
        }
        if self.param_free() {
            self.it.p += d.p * alpha;
        }
    }
}

#[cfg(test)]
mod tests {
    //! The structured solver against clarabel on random QPs of the same structure.
    use super::*;
    use clarabel::algebra::CscMatrix;
    use clarabel::solver::{
        DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
    };
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const NX: usize = 3;
    const NU: usize = 2;

    fn rnd(rng: &mut ChaCha8Rng, a: f64) -> f64 {
        rng.random_range(-a..a)
    }

    /// A random strictly convex QP of `n` stages with `rows` rows per stage, feasible
    /// by construction (the bounds hold with a random slack at a random rollout), or
    /// made infeasible by a contradictory pair of rows at a random stage.
    fn random_qp(
        rng: &mut ChaCha8Rng,
        n: usize,
        rows: usize,
        free_p: bool,
        infeasible: bool,
    ) -> OcpQp<NX, NU> {
        let mut per = vec![rows; n + 1];
        let bad = rng.random_range(1..n);
        if infeasible {
            per[bad] += 2;
        }
        let mut qp = OcpQp::<NX, NU>::new(n, &per);
        qp.x0 = SVector::from_fn(|_, _| rnd(rng, 1.0));
        for k in 0..n {
            qp.a[k] = SMatrix::identity() + SMatrix::from_fn(|_, _| rnd(rng, 0.2));
            qp.b[k] = SMatrix::from_fn(|_, _| rnd(rng, 1.0));
            qp.g[k] = SVector::from_fn(|_, _| rnd(rng, 0.3));
            qp.c[k] = SVector::from_fn(|_, _| rnd(rng, 0.2));
        }
        // joint stage Hessians [Q S'; S R] = M Mᵀ + 0.1 I
        for k in 0..=n {
            let mm = SMatrix::<f64, 5, 5>::from_fn(|_, _| rnd(rng, 1.0));
            let w = mm * mm.transpose() + SMatrix::<f64, 5, 5>::identity() * 0.1;
            qp.q[k] = w.fixed_view::<NX, NX>(0, 0).into_owned();
            qp.qx[k] = SVector::from_fn(|_, _| rnd(rng, 1.0));
            qp.m[k] = SVector::from_fn(|_, _| rnd(rng, 0.05));
            if k < n {
                qp.r[k] = w.fixed_view::<NU, NU>(NX, NX).into_owned();
                qp.s[k] = w.fixed_view::<NU, NX>(NX, 0).into_owned();
                qp.ru[k] = SVector::from_fn(|_, _| rnd(rng, 1.0));
            }
        }
        qp.q[0] = SMatrix::zeros();
        qp.p_hess = 1.0 + n as f64;
        qp.p_lin = rnd(rng, 1.0);
        // a feasible point
        let pf = rnd(rng, 0.5);
        let mut x = qp.x0;
        let mut xs = vec![x];
        let mut us = vec![];
        for k in 0..n {
            let u = SVector::<f64, NU>::from_fn(|_, _| rnd(rng, 1.0));
            x = qp.a[k] * x + qp.b[k] * u + qp.g[k] * pf + qp.c[k];
            xs.push(x);
            us.push(u);
        }
        for k in 0..=n {
            for (j, i) in qp.rows_of(k).enumerate() {
                let cx = SVector::<f64, NX>::from_fn(|_, _| rnd(rng, 1.0));
                let du = if k < n {
                    SVector::<f64, NU>::from_fn(|_, _| rnd(rng, 1.0))
                } else {
                    SVector::zeros()
                };
                let val = cx.dot(&xs[k]) + if k < n { du.dot(&us[k]) } else { 0.0 };
                let bound = if infeasible && k == bad && j >= rows {
                    f64::NAN // set below
                } else {
                    val + rng.random_range(0.01..0.5)
                };
                qp.rows[i] = Row { cx, du, bound };
            }
        }
        if infeasible {
            let r0 = qp.rows_of(bad).start + rows;
            let cx = SVector::<f64, NX>::from_fn(|_, _| rnd(rng, 1.0));
            qp.rows[r0] = Row {
                cx,
                du: SVector::zeros(),
                bound: 0.3,
            };
            qp.rows[r0 + 1] = Row {
                cx: -cx,
                du: SVector::zeros(),
                bound: -0.4,
            };
        }
        if free_p {
            qp.p_fixed = None;
            qp.p_lo = pf - rng.random_range(0.01..0.5);
            qp.p_hi = if rng.random_bool(0.3) {
                f64::INFINITY
            } else {
                pf + rng.random_range(0.01..0.5)
            };
        } else {
            qp.p_fixed = Some(pf);
        }
        qp
    }

    fn csc(dense: &[Vec<f64>], rows: usize, cols: usize) -> CscMatrix<f64> {
        let mut colptr = vec![0];
        let mut rowval = vec![];
        let mut nzval = vec![];
        for c in 0..cols {
            for r in 0..rows {
                if dense[r][c] != 0.0 {
                    rowval.push(r);
                    nzval.push(dense[r][c]);
                }
            }
            colptr.push(rowval.len());
        }
        CscMatrix::new(rows, cols, colptr, rowval, nzval)
    }

    /// The same QP for clarabel: variables `[u_0..u_{N−1}, x_1..x_N, p]`; returns the
    /// status, objective and solution.
    fn clarabel_solve(qp: &OcpQp<NX, NU>) -> (SolverStatus, f64, Vec<f64>) {
        let n = qp.n;
        let nv = n * NU + n * NX + 1;
        let cu = |k: usize, i: usize| k * NU + i;
        let cx = |k: usize, i: usize| n * NU + (k - 1) * NX + i; // k ≥ 1
        let cp = nv - 1;
        let mut p = vec![vec![0.0; nv]; nv];
        let mut q = vec![0.0; nv];
        // upper triangle: an off-diagonal pair is entered once
        let add = |p: &mut Vec<Vec<f64>>, a: usize, b: usize, v: f64| {
            let (r, c) = if a <= b { (a, b) } else { (b, a) };
            p[r][c] += v;
        };
        for k in 0..n {
            for i in 0..NU {
                for j in i..NU {
                    add(&mut p, cu(k, i), cu(k, j), qp.r[k][(i, j)]);
                }
                q[cu(k, i)] += qp.ru[k][i];
                for j in 0..NX {
                    if k == 0 {
                        q[cu(0, i)] += qp.s[0][(i, j)] * qp.x0[j];
                    } else {
                        add(&mut p, cu(k, i), cx(k, j), qp.s[k][(i, j)]);
                    }
                }
            }
        }
        for k in 1..=n {
            for i in 0..NX {
                for j in i..NX {
                    add(&mut p, cx(k, i), cx(k, j), qp.q[k][(i, j)]);
                }
                q[cx(k, i)] += qp.qx[k][i];
                add(&mut p, cx(k, i), cp, qp.m[k][i]);
            }
        }
        p[cp][cp] += qp.p_hess;
        q[cp] += qp.p_lin;
        let mut a = vec![];
        let mut bvec = vec![];
        for k in 0..n {
            for i in 0..NX {
                let mut row = vec![0.0; nv];
                row[cx(k + 1, i)] = 1.0;
                if k >= 1 {
                    for j in 0..NX {
                        row[cx(k, j)] -= qp.a[k][(i, j)];
                    }
                }
                for j in 0..NU {
                    row[cu(k, j)] -= qp.b[k][(i, j)];
                }
                row[cp] -= qp.g[k][i];
                let mut rhs = qp.c[k][i];
                if k == 0 {
                    rhs += (qp.a[0] * qp.x0)[i];
                }
                a.push(row);
                bvec.push(rhs);
            }
        }
        let mut n_eq = a.len();
        if let Some(pf) = qp.p_fixed {
            let mut row = vec![0.0; nv];
            row[cp] = 1.0;
            a.push(row);
            bvec.push(pf);
            n_eq += 1;
        }
        for k in 0..=n {
            for i in qp.rows_of(k) {
                let r = &qp.rows[i];
                let mut row = vec![0.0; nv];
                let mut rhs = r.bound;
                for j in 0..NX {
                    if k == 0 {
                        rhs -= r.cx[j] * qp.x0[j];
                    } else {
                        row[cx(k, j)] = r.cx[j];
                    }
                }
                if k < n {
                    for j in 0..NU {
                        row[cu(k, j)] = r.du[j];
                    }
                }
                a.push(row);
                bvec.push(rhs);
            }
        }
        if qp.p_fixed.is_none() {
            for (coef, bound) in [(1.0, qp.p_hi), (-1.0, -qp.p_lo)] {
                if bound.is_finite() {
                    let mut row = vec![0.0; nv];
                    row[cp] = coef;
                    a.push(row);
                    bvec.push(bound);
                }
            }
        }
        let m = a.len();
        let pm = csc(&p, nv, nv);
        let am = csc(&a, m, nv);
        let cones = [
            SupportedConeT::ZeroConeT(n_eq),
            SupportedConeT::NonnegativeConeT(m - n_eq),
        ];
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .tol_gap_abs(1e-10)
            .tol_gap_rel(1e-10)
            .tol_feas(1e-10)
            .build()
            .unwrap();
        let mut s = DefaultSolver::new(&pm, &q, &am, &bvec, &cones, settings).unwrap();
        s.solve();
        (s.solution.status, s.solution.obj_val, s.solution.x.clone())
    }

    fn ours(qp: &OcpQp<NX, NU>) -> (IpmStatus, OcpIpm<NX, NU>) {
        let per: Vec<usize> = (0..=qp.n).map(|k| qp.rows_of(k).len()).collect();
        let mut ipm = OcpIpm::<NX, NU>::new(
            qp.n,
            &per,
            IpmSettings {
                tolerance: 1e-9,
                max_iter: 60,
            },
        );
        ipm.qp = qp.clone();
        let st = ipm.solve();
        (st, ipm)
    }

    fn objective(qp: &OcpQp<NX, NU>, ipm: &OcpIpm<NX, NU>) -> f64 {
        let (u, x, p) = (ipm.inputs(), ipm.states(), ipm.parameter());
        let mut j = 0.5 * qp.p_hess * p * p + qp.p_lin * p;
        for k in 0..qp.n {
            j += 0.5 * u[k].dot(&(qp.r[k] * u[k]))
                + qp.ru[k].dot(&u[k])
                + u[k].dot(&(qp.s[k] * x[k]));
        }
        for k in 1..=qp.n {
            j += 0.5 * x[k].dot(&(qp.q[k] * x[k])) + qp.qx[k].dot(&x[k]) + p * qp.m[k].dot(&x[k]);
        }
        j
    }

    #[test]
    fn matches_clarabel_on_random_feasible_qps() {
        let mut rng = ChaCha8Rng::seed_from_u64(0x0c9_51e7);
        let mut iters = vec![];
        let mut almost = 0;
        for case in 0..60 {
            let n = rng.random_range(2..30);
            let rows = rng.random_range(0..5);
            let free_p = case % 3 != 0;
            let qp = random_qp(&mut rng, n, rows, free_p, false);
            let (cs, cobj, cx) = clarabel_solve(&qp);
            assert_eq!(cs, SolverStatus::Solved, "case {case}: clarabel");
            let (st, ipm) = ours(&qp);
            assert!(
                matches!(st, IpmStatus::Solved | IpmStatus::AlmostSolved),
                "case {case} (n {n}, rows {rows}, p free {free_p}): {st:?}"
            );
            almost += usize::from(st == IpmStatus::AlmostSolved);
            iters.push(ipm.iterations);
            let obj = objective(&qp, &ipm);
            assert!(
                (obj - cobj).abs() <= 1e-6 * (1.0 + cobj.abs()),
                "case {case}: objective {obj} vs clarabel {cobj}"
            );
            let mut err: f64 = 0.0;
            for k in 0..n {
                for i in 0..NU {
                    err = err.max((ipm.inputs()[k][i] - cx[k * NU + i]).abs());
                }
                for i in 0..NX {
                    err = err.max((ipm.states()[k + 1][i] - cx[n * NU + k * NX + i]).abs());
                }
            }
            err = err.max((ipm.parameter() - cx[cx.len() - 1]).abs());
            assert!(err < 1e-5, "case {case}: solution differs by {err}");
        }
        let worst = iters.iter().max().copied().unwrap_or(0);
        assert!(worst <= 30, "iterations {iters:?}");
        assert!(almost <= 6, "{almost} of 60 only almost solved");
    }

    #[test]
    fn detects_infeasible_qps() {
        let mut rng = ChaCha8Rng::seed_from_u64(0x1bad);
        for case in 0..20 {
            let n = rng.random_range(3..25);
            let qp = random_qp(&mut rng, n, 2, case % 2 == 0, true);
            let (cs, _, _) = clarabel_solve(&qp);
            assert_eq!(cs, SolverStatus::PrimalInfeasible, "case {case}: clarabel");
            let (st, ipm) = ours(&qp);
            assert_eq!(
                st,
                IpmStatus::PrimalInfeasible,
                "case {case} (n {n}) after {} iterations",
                ipm.iterations
            );
        }
    }

    #[test]
    fn no_rows_is_one_riccati_solve() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let qp = random_qp(&mut rng, 12, 0, true, false);
        let mut qp = qp;
        qp.p_lo = f64::NEG_INFINITY;
        qp.p_hi = f64::INFINITY;
        let (cs, cobj, _) = clarabel_solve(&qp);
        assert_eq!(cs, SolverStatus::Solved);
        let (st, ipm) = ours(&qp);
        assert_eq!(st, IpmStatus::Solved);
        assert_eq!(ipm.iterations, 0);
        assert!((objective(&qp, &ipm) - cobj).abs() < 1e-8 * (1.0 + cobj.abs()));
    }
}
