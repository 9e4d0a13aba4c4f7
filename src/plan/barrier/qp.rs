//! A reusable clarabel QP workspace with a fixed sparsity pattern.
//!
//! The MPC's convex subproblem `min ½zᵀPz + qᵀz  s.t.  Az + s = b, s ∈ {0}ᵐ⁰ × ℝ₊ᵐ¹`
//! keeps the same pattern at every SQP iteration and every closed-loop step, so the
//! pattern is declared once ([`Pattern`]), the clarabel [`DefaultSolver`] is built once
//! and afterwards only its numerical data are overwritten (`update_P/q/A/b`), which keeps
//! the symbolic KKT factorisation. Presolve is disabled (it would forbid data updates).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};

/// A list of structural non-zeros `(row, col)`; each gets an *entry id*.
#[derive(Debug, Clone, Default)]
pub(crate) struct Pattern {
    entries: Vec<(usize, usize)>,
}

impl Pattern {
    /// Declares a structural non-zero and returns its entry id.
    pub(crate) fn add(&mut self, row: usize, col: usize) -> usize {
        self.entries.push((row, col));
        self.entries.len() - 1
    }

    /// Number of entries.
    pub(crate) fn len(&self) -> usize {
        self.entries.len()
    }

    /// The CSC matrix (values zero) and, for each entry id, its index in `nzval`.
    fn compile(&self, m: usize, n: usize) -> (CscMatrix<f64>, Vec<usize>) {
        let mut order: Vec<usize> = (0..self.entries.len()).collect();
        order.sort_by_key(|&i| (self.entries[i].1, self.entries[i].0));
        let mut colptr = vec![0usize; n + 1];
        let mut rowval = Vec::with_capacity(order.len());
        let mut map = vec![0usize; order.len()];
        for (nz, &id) in order.iter().enumerate() {
            let (r, c) = self.entries[id];
            colptr[c + 1] += 1;
            rowval.push(r);
            map[id] = nz;
        }
        for c in 0..n {
            colptr[c + 1] += colptr[c];
        }
        let nnz = rowval.len();
        (CscMatrix::new(m, n, colptr, rowval, vec![0.0; nnz]), map)
    }
}

/// Outcome of one QP solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct QpOutcome {
    pub status: SolverStatus,
    pub iterations: u32,
}

impl QpOutcome {
    /// Whether the solution can be used as a step.
    pub(crate) fn usable(&self) -> bool {
        matches!(
            self.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        )
    }
}

/// The QP data (by entry id) and the clarabel solver reused between solves.
pub(crate) struct QpWorkspace {
    n: usize,
    m: usize,
    cones: Vec<SupportedConeT<f64>>,
    p: CscMatrix<f64>,
    a: CscMatrix<f64>,
    p_map: Vec<usize>,
    a_map: Vec<usize>,
    /// Values of `P` (upper triangle) by entry id.
    pub p_vals: Vec<f64>,
    /// Values of `A` by entry id.
    pub a_vals: Vec<f64>,
    /// Linear cost.
    pub q: Vec<f64>,
    /// Constraint right-hand side.
    pub b: Vec<f64>,
    /// Primal solution of the last usable solve.
    pub x: Vec<f64>,
    solver: Option<DefaultSolver<f64>>,
    reuse: bool,
    settings: QpSettings,
    /// Solvers built so far (1 when the workspace is reused).
    pub builds: usize,
}

/// Which interior-point solver runs the MPC's QPs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpSolver {
    /// The structured primal-dual interior point of [`super::ocp_qp`] (Riccati
    /// recursion, `O(N)` per iteration): the default.
    Riccati,
    /// clarabel on the sparse QP (general sparse LDLᵀ of the KKT system).
    Clarabel,
}

/// Interior-point settings of the MPC's QPs.
///
/// `solver` picks the structured interior point (default) or clarabel; `tolerance`
/// and `max_iter` apply to both, the other fields to clarabel only.
///
/// The defaults are tuned for the real-time step (the QP-settings table of
/// `benches/barrier_mpc.rs` measures each):
/// - a `1e-6` tolerance: the step is line-searched on the true cost, so a looser QP only
///   costs model accuracy; `1e-4` took 7.5 instead of 9.0 interior-point iterations per
///   step on the bench scenes with as many captures, but flew the `populated` scene of
///   the obstacle-methods study 12 % slower with 2.4× the rms acceleration, so it is
///   not the default;
/// - no iterative refinement of the KKT solves: in a callgrind profile of the step,
///   refinement (its residual products and extra triangular solves) was about 40 % of
///   clarabel's time; switching it off halves the step's CPU time and left every closed
///   loop of the bench scenes unchanged (same steps, braking steps and capture times);
/// - no equilibration: clarabel keeps the first QP's scaling for every update, and the
///   obstacle rows of that QP may be empty placeholders (on, it took 11.3 iterations).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QpSettings {
    /// The QP solver.
    pub solver: QpSolver,
    /// Gap and feasibility tolerance (absolute and relative).
    pub tolerance: f64,
    /// Most interior-point iterations.
    pub max_iter: u32,
    /// Ruiz equilibration of the first QP's data (kept for the updates).
    pub equilibrate: bool,
    /// Most iterative-refinement passes per KKT solve (clarabel's default is 10; 0
    /// turns refinement off).
    pub refinement_passes: u32,
}

impl Default for QpSettings {
    fn default() -> Self {
        Self {
            solver: QpSolver::Riccati,
            tolerance: 1e-6,
            max_iter: 50,
            equilibrate: false,
            refinement_passes: 0,
        }
    }
}

fn settings(q: &QpSettings) -> DefaultSettings<f64> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        .max_iter(q.max_iter)
        .tol_gap_abs(q.tolerance)
        .tol_gap_rel(q.tolerance)
        .tol_feas(q.tolerance)
        .equilibrate_enable(q.equilibrate)
        .iterative_refinement_enable(q.refinement_passes > 0)
        .iterative_refinement_max_iter(q.refinement_passes.max(1))
        .build()
        .unwrap_or_else(|_| DefaultSettings {
            verbose: false,
            presolve_enable: false,
            max_iter: q.max_iter,
            ..DefaultSettings::default()
        })
}

impl QpWorkspace {
    /// A workspace for `n` variables, `m_eq` equality rows followed by `m_ineq`
    /// inequality rows (`Az ≤ b`); `p_pattern` must be upper-triangular.
    pub(crate) fn new(
        n: usize,
        m_eq: usize,
        m_ineq: usize,
        p_pattern: &Pattern,
        a_pattern: &Pattern,
        reuse: bool,
        settings: QpSettings,
    ) -> Self {
        let m = m_eq + m_ineq;
        let (p, p_map) = p_pattern.compile(n, n);
        let (a, a_map) = a_pattern.compile(m, n);
        let mut cones = Vec::new();
        if m_eq > 0 {
            cones.push(SupportedConeT::ZeroConeT(m_eq));
        }
        if m_ineq > 0 {
            cones.push(SupportedConeT::NonnegativeConeT(m_ineq));
        }
        Self {
            n,
            m,
            cones,
            p_vals: vec![0.0; p_pattern.len()],
            a_vals: vec![0.0; a_pattern.len()],
            p,
            a,
            p_map,
            a_map,
            q: vec![0.0; n],
            b: vec![0.0; m],
            x: vec![0.0; n],
            solver: None,
            reuse,
            settings,
            builds: 0,
        }
    }

    /// Solves the QP with the current data; on a usable status the primal solution is
    /// in [`Self::x`].
    pub(crate) fn solve(&mut self) -> QpOutcome {
        for (id, &nz) in self.p_map.iter().enumerate() {
            self.p.nzval[nz] = self.p_vals[id];
        }
        for (id, &nz) in self.a_map.iter().enumerate() {
            self.a.nzval[nz] = self.a_vals[id];
        }
        let guard = |v: &mut [f64]| {
            for x in v.iter_mut() {
                if !x.is_finite() {
                    *x = 0.0;
                }
            }
        };
        guard(&mut self.p.nzval);
        guard(&mut self.a.nzval);
        guard(&mut self.q);
        for b in self.b.iter_mut() {
            if !b.is_finite() {
                *b = 1e6;
            }
        }
        let mut updated = false;
        if self.reuse {
            if let Some(s) = self.solver.as_mut() {
                updated = s.update_P(&self.p.nzval).is_ok()
                    && s.update_q(&self.q).is_ok()
                    && s.update_A(&self.a.nzval).is_ok()
                    && s.update_b(&self.b).is_ok();
            }
        }
        if !updated {
            match DefaultSolver::new(
                &self.p,
                &self.q,
                &self.a,
                &self.b,
                &self.cones,
                settings(&self.settings),
            ) {
                Ok(s) => {
                    self.solver = Some(s);
                    self.builds += 1;
                }
                Err(_) => {
                    return QpOutcome {
                        status: SolverStatus::NumericalError,
                        iterations: 0,
                    }
                }
            }
        }
        let Some(s) = self.solver.as_mut() else {
            return QpOutcome {
                status: SolverStatus::NumericalError,
                iterations: 0,
            };
        };
        s.solve();
        let out = QpOutcome {
            status: s.solution.status,
            iterations: s.solution.iterations,
        };
        if out.usable()
            && s.solution.x.len() == self.n
            && s.solution.x.iter().all(|v| v.is_finite())
        {
            self.x.copy_from_slice(&s.solution.x);
            out
        } else {
            QpOutcome {
                status: if out.usable() {
                    SolverStatus::NumericalError
                } else {
                    out.status
                },
                ..out
            }
        }
    }

    /// Number of constraint rows.
    #[allow(dead_code)]
    pub(crate) fn rows(&self) -> usize {
        self.m
    }
}

/// The status word used in reports.
pub(crate) fn status_name(s: SolverStatus) -> &'static str {
    match s {
        SolverStatus::Unsolved => "unsolved",
        SolverStatus::Solved => "solved",
        SolverStatus::PrimalInfeasible => "primal_infeasible",
        SolverStatus::DualInfeasible => "dual_infeasible",
        SolverStatus::AlmostSolved => "almost_solved",
        SolverStatus::AlmostPrimalInfeasible => "almost_primal_infeasible",
        SolverStatus::AlmostDualInfeasible => "almost_dual_infeasible",
        SolverStatus::MaxIterations => "max_iterations",
        SolverStatus::MaxTime => "max_time",
        SolverStatus::NumericalError => "numerical_error",
        SolverStatus::InsufficientProgress => "insufficient_progress",
        _ => "other",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// min ½(x² + y²) − x − y  s.t. x + y = 1, x ≤ 0.3  →  x = 0.3, y = 0.7.
    #[test]
    fn small_qp_and_update() {
        let mut pp = Pattern::default();
        let p0 = pp.add(0, 0);
        let p1 = pp.add(1, 1);
        let mut ap = Pattern::default();
        let a0 = ap.add(0, 0);
        let a1 = ap.add(0, 1);
        let a2 = ap.add(1, 0);
        let tight = QpSettings {
            tolerance: 1e-9,
            ..QpSettings::default()
        };
        let mut ws = QpWorkspace::new(2, 1, 1, &pp, &ap, true, tight);
        ws.p_vals[p0] = 1.0;
        ws.p_vals[p1] = 1.0;
        ws.q.copy_from_slice(&[-1.0, -1.0]);
        ws.a_vals[a0] = 1.0;
        ws.a_vals[a1] = 1.0;
        ws.a_vals[a2] = 1.0;
        ws.b.copy_from_slice(&[1.0, 0.3]);
        assert!(ws.solve().usable());
        assert!((ws.x[0] - 0.3).abs() < 1e-6 && (ws.x[1] - 0.7).abs() < 1e-6);
        // Update the bound only: x ≤ 0.1.
        ws.b[1] = 0.1;
        assert!(ws.solve().usable());
        assert!((ws.x[0] - 0.1).abs() < 1e-6 && (ws.x[1] - 0.9).abs() < 1e-6);
        assert_eq!(ws.builds, 1);
    }
}
