//! Descent on a [`PotentialField`] from a start point: gradient descent with an Armijo
//! backtracking line search, Newton with the same line search, Levenberg (`H + μI`) and
//! Levenberg–Marquardt (`H + μ·diag|H|`) with μ adapted by the gain ratio.
//!
//! The sequence of accepted iterates is the *search path* that the robot later follows,
//! so every step is limited to `max_step` metres (a robot path step) and no step may
//! enter an obstacle's representative circle ([`PotentialField::segment_is_clear`]).
//!
//! Per iteration (an iteration is one direction computed and tried):
//! - **gd**: `d = −∇U`, first trial `α₀ = min(max_step/‖∇U‖, 1/k_a)` (`1/k_a` is the
//!   exact minimising step on the bare well), halved until the Armijo condition
//!   `U(x + αd) ≤ U(x) + c₁·α·∇Uᵀd` holds (at most `max_backtracks` halvings).
//! - **newton**: `d = −H⁻¹∇U`, shortened to `max_step`, same line search. A singular
//!   Hessian or a Newton direction that is not a descent direction (`∇Uᵀd ≥ 0`, which
//!   can only happen when `H` is indefinite) stops the search with
//!   [`Outcome::IndefiniteHessian`]; it is not silently repaired. Steps taken with an
//!   indefinite `H` whose direction still descends are counted (`indefinite_steps`).
//! - **levenberg** / **lm**: `(H + μD)h = −∇U` with `D = I` (Levenberg) or
//!   `D = diag(max(|H_ii|, 10⁻⁶·k_a))` (Marquardt scaling; the absolute value because a
//!   Hessian diagonal may be negative near obstacles). When `H + μD` is not positive
//!   definite, μ is first raised to twice the smallest value that makes it so (counted as
//!   `pd_shifts`). `h` is shortened to `max_step`; the gain ratio
//!   `ϱ = (U(x) − U(x+h)) / (−∇Uᵀh − ½hᵀHh)` accepts the step when `ϱ > 0` and updates
//!   μ Nielsen-style: `μ ← μ·max(⅓, 1 − (2ϱ − 1)³)`, `ν ← 2` on acceptance, `μ ← μν`,
//!   `ν ← 2ν` on rejection. Initial μ: `τ·max|H_ii|` (Levenberg) or `τ` (LM), `τ` = `mu0`.
//!
//! Termination, checked before every iteration, in this order — every search ends:
//! - [`Outcome::Converged`]: within `capture_radius` of the goal.
//! - [`Outcome::LocalMinimum`]: `‖∇U‖ ≤ grad_tol·k_a·‖x − goal‖`, i.e. the net force is
//!   a negligible fraction of the well's pull — a critical point away from the goal;
//!   [`SearchResult::critical_point`] says whether it is a minimum or a saddle.
//! - [`Outcome::MaxIterations`]: `max_iterations` used up.
//! - [`Outcome::Stalled`]: the potential fell by less than `10⁻⁹·(1 + |U|)` over the last
//!   `stall_window` iterations, the line search found no acceptable step, μ overflowed,
//!   or the field became non-finite.

use super::field::{FieldEval, Mat2, PotentialField};
use crate::model::{wrap_angle, Obstacle, Vec2};
use std::collections::VecDeque;

/// Default `max_step` (m): the longest robot path step per iteration.
pub const DEFAULT_MAX_STEP: f64 = 0.1;
/// Default `max_iterations`.
pub const DEFAULT_MAX_ITERATIONS: usize = 2000;
/// Default relative gradient tolerance `grad_tol`.
pub const DEFAULT_GRAD_TOL: f64 = 1e-3;
/// Default `mu0` (τ).
pub const DEFAULT_MU0: f64 = 1e-3;
/// Default `stall_window` (iterations).
pub const DEFAULT_STALL_WINDOW: usize = 50;

/// The four descent methods.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Method {
    /// First order: steepest descent with Armijo backtracking.
    GradientDescent,
    /// Pure Newton step with Armijo backtracking.
    Newton,
    /// `H + μI`, μ by gain ratio.
    Levenberg,
    /// `H + μ·diag|H|`, μ by gain ratio.
    LevenbergMarquardt,
}

impl Method {
    /// Every method, in the study's order.
    pub const ALL: [Method; 4] = [
        Self::GradientDescent,
        Self::Newton,
        Self::Levenberg,
        Self::LevenbergMarquardt,
    ];
    /// The wire names (`options.method`).
    pub const NAMES: [&'static str; 4] = ["gd", "newton", "levenberg", "lm"];

    /// The wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::GradientDescent => "gd",
            Self::Newton => "newton",
            Self::Levenberg => "levenberg",
            Self::LevenbergMarquardt => "lm",
        }
    }

    /// The method with wire name `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.as_str() == name)
    }
}

/// How a search ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Outcome {
    Converged,
    LocalMinimum,
    IndefiniteHessian,
    MaxIterations,
    Stalled,
}

impl Outcome {
    /// The status word (`converged`, `local-minimum`, `indefinite-hessian`,
    /// `max-iterations`, `stalled`).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Converged => "converged",
            Self::LocalMinimum => "local-minimum",
            Self::IndefiniteHessian => "indefinite-hessian",
            Self::MaxIterations => "max-iterations",
            Self::Stalled => "stalled",
        }
    }
}

/// Nature of a critical point, from the Hessian's eigenvalues.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CriticalPoint {
    Minimum,
    Saddle,
    Maximum,
    Degenerate,
}

impl CriticalPoint {
    /// Classifies a symmetric Hessian.
    pub fn of(h: &Mat2) -> Self {
        let (lo, hi) = sym_eigen(h);
        let tol = 1e-12 * hi.abs().max(lo.abs());
        if lo > tol {
            Self::Minimum
        } else if hi < -tol {
            Self::Maximum
        } else if lo < -tol && hi > tol {
            Self::Saddle
        } else {
            Self::Degenerate
        }
    }

    /// The word used in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Minimum => "minimum",
            Self::Saddle => "saddle",
            Self::Maximum => "maximum",
            Self::Degenerate => "degenerate",
        }
    }
}

/// Search settings (see the module doc for their meaning).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchParams {
    pub method: Method,
    /// Longest step per iteration (m).
    pub max_step: f64,
    pub max_iterations: usize,
    /// Relative gradient tolerance for a critical point away from the goal.
    pub grad_tol: f64,
    /// τ, initial damping scale (Levenberg, LM).
    pub mu0: f64,
    /// Iterations over which no decrease means stalled.
    pub stall_window: usize,
    /// Armijo sufficient-decrease constant `c₁`.
    pub armijo_c1: f64,
    /// Most step halvings per line search.
    pub max_backtracks: usize,
}

impl Default for SearchParams {
    fn default() -> Self {
        Self {
            method: Method::LevenbergMarquardt,
            max_step: DEFAULT_MAX_STEP,
            max_iterations: DEFAULT_MAX_ITERATIONS,
            grad_tol: DEFAULT_GRAD_TOL,
            mu0: DEFAULT_MU0,
            stall_window: DEFAULT_STALL_WINDOW,
            armijo_c1: 1e-4,
            max_backtracks: 60,
        }
    }
}

/// Summary of the damping parameter's history (Levenberg, LM).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MuSummary {
    pub initial: f64,
    pub last: f64,
    pub min: f64,
    pub max: f64,
    /// Times μ was raised to make `H + μD` positive definite.
    pub pd_shifts: usize,
}

/// What a search found.
#[derive(Debug, Clone, PartialEq)]
pub struct SearchResult {
    pub method: Method,
    pub outcome: Outcome,
    /// Start point, then every accepted iterate (m).
    pub path: Vec<Vec2>,
    /// Iterations used (directions computed and tried, including rejected LM steps).
    pub iterations: usize,
    /// Potential and gradient norm at the last iterate.
    pub final_value: f64,
    pub final_gradient_norm: f64,
    /// Gain-ratio rejections (Levenberg, LM).
    pub rejected_steps: usize,
    /// Step halvings in line searches (GD, Newton).
    pub backtracks: usize,
    /// Newton steps taken while the Hessian was indefinite (direction still descending).
    pub indefinite_steps: usize,
    pub mu: Option<MuSummary>,
    /// Nature of the last iterate when the search stopped at a critical point
    /// ([`Outcome::LocalMinimum`]).
    pub critical_point: Option<CriticalPoint>,
    /// A sentence on why the search stopped.
    pub detail: String,
}

impl SearchResult {
    /// Whether the search reached the goal.
    pub fn converged(&self) -> bool {
        self.outcome == Outcome::Converged
    }
    /// Length of the search path (m).
    pub fn path_length(&self) -> f64 {
        polyline_length(&self.path)
    }
    /// Total turning of the search path (rad).
    pub fn turning(&self) -> f64 {
        polyline_turning(&self.path)
    }
}

/// Arc length of a polyline (m).
pub fn polyline_length(path: &[Vec2]) -> f64 {
    path.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

/// Total turning `Σ|Δheading|` between consecutive non-degenerate segments (rad).
pub fn polyline_turning(path: &[Vec2]) -> f64 {
    let mut total = 0.0;
    let mut prev: Option<f64> = None;
    for w in path.windows(2) {
        let d = w[1] - w[0];
        if d.norm() <= 1e-12 {
            continue;
        }
        let h = d.y.atan2(d.x);
        if let Some(p) = prev {
            total += wrap_angle(h - p).abs();
        }
        prev = Some(h);
    }
    total
}

/// Smallest signed distance from a polyline to the *true* boundaries of `obstacles` at
/// time `t` (m), checked every 5 mm; `None` without obstacles.
pub fn polyline_clearance(path: &[Vec2], obstacles: &[Obstacle], t: f64) -> Option<f64> {
    if obstacles.is_empty() || path.is_empty() {
        return None;
    }
    let clear = |p: Vec2| {
        obstacles
            .iter()
            .map(|o| o.boundary_distance(p, t))
            .fold(f64::INFINITY, f64::min)
    };
    let mut best = clear(path[0]);
    for w in path.windows(2) {
        let d = w[1] - w[0];
        let n = ((d.norm() / 0.005).ceil() as usize).clamp(1, 100_000);
        for j in 1..=n {
            best = best.min(clear(w[0] + d * (j as f64 / n as f64)));
        }
    }
    Some(best)
}

/// Eigenvalues `(λ_min, λ_max)` of the symmetric part of a 2×2 matrix.
pub fn sym_eigen(h: &Mat2) -> (f64, f64) {
    let a = h[(0, 0)];
    let c = h[(1, 1)];
    let b = 0.5 * (h[(0, 1)] + h[(1, 0)]);
    let m = 0.5 * (a + c);
    let r = (0.25 * (a - c) * (a - c) + b * b).sqrt();
    (m - r, m + r)
}

/// `−A⁻¹g` for a 2×2 `A`, `None` when `A` is (numerically) singular.
fn solve_neg(a: &Mat2, g: &Vec2) -> Option<Vec2> {
    let det = a.determinant();
    let scale = a.norm_squared();
    if !det.is_finite() || det.abs() <= 1e-14 * scale {
        return None;
    }
    let x = -(a[(1, 1)] * g.x - a[(0, 1)] * g.y) / det;
    let y = -(-a[(1, 0)] * g.x + a[(0, 0)] * g.y) / det;
    let d = Vec2::new(x, y);
    d.iter().all(|v| v.is_finite()).then_some(d)
}

/// Damping state of Levenberg / LM.
struct Damping {
    mu: f64,
    nu: f64,
    summary: MuSummary,
    cap: f64,
    floor: f64,
}

impl Damping {
    fn set(&mut self, mu: f64) {
        self.mu = mu.max(self.floor);
        self.summary.last = self.mu;
        self.summary.min = self.summary.min.min(self.mu);
        self.summary.max = self.summary.max.max(self.mu);
    }
}

enum Step {
    Moved(Vec2, FieldEval),
    Rejected,
    Stop(Outcome, String),
}

/// Descends `field` from `start` with `params.method` until one of the outcomes of the
/// module doc. Pure and bounded: at most `max_iterations` iterations, each with a
/// bounded amount of work.
pub fn search(
    field: &PotentialField,
    start: Vec2,
    capture_radius: f64,
    params: &SearchParams,
) -> SearchResult {
    let goal = field.goal();
    let k = field.params().attractive_gain;
    let mut x = start;
    let mut e = field.evaluate(x);
    let mut res = SearchResult {
        method: params.method,
        outcome: Outcome::MaxIterations,
        path: vec![start],
        iterations: 0,
        final_value: e.value,
        final_gradient_norm: e.gradient.norm(),
        rejected_steps: 0,
        backtracks: 0,
        indefinite_steps: 0,
        mu: None,
        critical_point: None,
        detail: String::new(),
    };
    let mut damping: Option<Damping> = None;
    let mut recent: VecDeque<f64> = VecDeque::with_capacity(params.stall_window + 1);
    loop {
        let dist = (x - goal).norm();
        let gn = e.gradient.norm();
        res.final_value = e.value;
        res.final_gradient_norm = gn;
        if dist <= capture_radius {
            res.outcome = Outcome::Converged;
            res.detail = format!("within {capture_radius} m of the goal");
            break;
        }
        if !e.value.is_finite() || !gn.is_finite() {
            res.outcome = Outcome::Stalled;
            res.detail = "the field is not finite at the iterate".into();
            break;
        }
        if gn <= params.grad_tol * k * dist {
            let cp = CriticalPoint::of(&e.hessian);
            res.outcome = Outcome::LocalMinimum;
            res.critical_point = Some(cp);
            res.detail = format!(
                "gradient {gn:.3e} vanishes {dist:.3} m from the goal (a {} of the field)",
                cp.as_str()
            );
            break;
        }
        if res.iterations >= params.max_iterations {
            res.outcome = Outcome::MaxIterations;
            res.detail = format!("{} iterations used", params.max_iterations);
            break;
        }
        recent.push_back(e.value);
        if recent.len() > params.stall_window {
            let old = recent.pop_front().unwrap_or(e.value);
            if old - e.value <= 1e-9 * (1.0 + e.value.abs()) {
                res.outcome = Outcome::Stalled;
                res.detail = format!(
                    "no decrease of the potential over {} iterations",
                    params.stall_window
                );
                break;
            }
        }
        res.iterations += 1;
        let step = match params.method {
            Method::GradientDescent => {
                let d = -e.gradient;
                let alpha0 = (params.max_step / gn).min(1.0 / k);
                line_step(field, x, &e, d, alpha0, params, &mut res.backtracks)
            }
            Method::Newton => newton_step(field, x, &e, params, &mut res),
            Method::Levenberg | Method::LevenbergMarquardt => {
                let dmp = damping.get_or_insert_with(|| init_damping(params, &e, k));
                damped_step(field, x, &e, params, dmp, k, &mut res.rejected_steps)
            }
        };
        match step {
            Step::Moved(xn, en) => {
                x = xn;
                e = en;
                res.path.push(x);
            }
            Step::Rejected => {}
            Step::Stop(o, why) => {
                res.outcome = o;
                res.detail = why;
                break;
            }
        }
    }
    res.mu = damping.map(|d| d.summary);
    res
}

fn line_step(
    field: &PotentialField,
    x: Vec2,
    e: &FieldEval,
    d: Vec2,
    alpha0: f64,
    params: &SearchParams,
    backtracks: &mut usize,
) -> Step {
    let slope = e.gradient.dot(&d);
    let mut a = alpha0;
    for _ in 0..=params.max_backtracks {
        let xt = x + d * a;
        if field.segment_is_clear(x, xt) {
            let et = field.evaluate(xt);
            if et.value.is_finite() && et.value <= e.value + params.armijo_c1 * a * slope {
                return Step::Moved(xt, et);
            }
        }
        a *= 0.5;
        *backtracks += 1;
    }
    Step::Stop(
        Outcome::Stalled,
        format!(
            "line search found no acceptable step in {} halvings",
            params.max_backtracks
        ),
    )
}

fn newton_step(
    field: &PotentialField,
    x: Vec2,
    e: &FieldEval,
    params: &SearchParams,
    res: &mut SearchResult,
) -> Step {
    let (lo, hi) = sym_eigen(&e.hessian);
    let Some(d) = solve_neg(&e.hessian, &e.gradient) else {
        return Step::Stop(
            Outcome::IndefiniteHessian,
            format!("singular Hessian (eigenvalues {lo:.3e}, {hi:.3e})"),
        );
    };
    let gn = e.gradient.norm();
    let dn = d.norm();
    if e.gradient.dot(&d) >= -1e-12 * gn * dn {
        return Step::Stop(
            Outcome::IndefiniteHessian,
            format!(
                "Newton direction is not a descent direction: Hessian eigenvalues \
                 {lo:.3e}, {hi:.3e} at ({:.3}, {:.3})",
                x.x, x.y
            ),
        );
    }
    if lo <= 0.0 {
        res.indefinite_steps += 1;
    }
    let alpha0 = (params.max_step / dn).min(1.0);
    line_step(field, x, e, d, alpha0, params, &mut res.backtracks)
}

fn scaling(params: &SearchParams, h: &Mat2, k: f64) -> Vec2 {
    match params.method {
        Method::LevenbergMarquardt => {
            let floor = 1e-6 * k;
            Vec2::new(h[(0, 0)].abs().max(floor), h[(1, 1)].abs().max(floor))
        }
        _ => Vec2::new(1.0, 1.0),
    }
}

fn init_damping(params: &SearchParams, e: &FieldEval, k: f64) -> Damping {
    let (mu, cap, floor) = match params.method {
        Method::LevenbergMarquardt => (params.mu0, 1e15, 1e-15),
        _ => {
            let s = e.hessian[(0, 0)].abs().max(e.hessian[(1, 1)].abs()).max(k);
            (params.mu0 * s, 1e15 * s, 1e-15 * k)
        }
    };
    let mu = mu.max(floor);
    Damping {
        mu,
        nu: 2.0,
        summary: MuSummary {
            initial: mu,
            last: mu,
            min: mu,
            max: mu,
            pd_shifts: 0,
        },
        cap,
        floor,
    }
}

fn damped_step(
    field: &PotentialField,
    x: Vec2,
    e: &FieldEval,
    params: &SearchParams,
    dmp: &mut Damping,
    k: f64,
    rejected: &mut usize,
) -> Step {
    let h = &e.hessian;
    let dvec = scaling(params, h, k);
    // Smallest μ making H + μD positive definite: −λ_min(D^{-1/2} H D^{-1/2}).
    let si = Vec2::new(1.0 / dvec.x.sqrt(), 1.0 / dvec.y.sqrt());
    let scaled = Mat2::new(
        h[(0, 0)] * si.x * si.x,
        h[(0, 1)] * si.x * si.y,
        h[(1, 0)] * si.y * si.x,
        h[(1, 1)] * si.y * si.y,
    );
    let (lo, _) = sym_eigen(&scaled);
    if lo + dmp.mu <= 1e-12 * (lo.abs() + dmp.mu) {
        dmp.set(2.0 * (-lo));
        dmp.summary.pd_shifts += 1;
    }
    if dmp.mu > dmp.cap || !dmp.mu.is_finite() {
        return Step::Stop(
            Outcome::Stalled,
            format!("damping μ = {:.3e} exceeded its bound", dmp.mu),
        );
    }
    let a = h + Mat2::from_diagonal(&dvec) * dmp.mu;
    let Some(full) = solve_neg(&a, &e.gradient) else {
        return Step::Stop(Outcome::Stalled, "damped system H + μD is singular".into());
    };
    let scale = (params.max_step / full.norm()).min(1.0);
    let step = full * scale;
    let predicted = -(e.gradient.dot(&step) + 0.5 * step.dot(&(h * step)));
    let xt = x + step;
    let mut gain = f64::NEG_INFINITY;
    let mut trial = None;
    if predicted > 0.0 && field.segment_is_clear(x, xt) {
        let et = field.evaluate(xt);
        if et.value.is_finite() {
            gain = (e.value - et.value) / predicted;
            trial = Some(et);
        }
    }
    match trial {
        Some(et) if gain > 0.0 => {
            let f = 1.0 - (2.0 * gain - 1.0).powi(3);
            dmp.set(dmp.mu * f.max(1.0 / 3.0));
            dmp.nu = 2.0;
            Step::Moved(xt, et)
        }
        _ => {
            *rejected += 1;
            dmp.set(dmp.mu * dmp.nu);
            dmp.nu = (dmp.nu * 2.0).min(1e12);
            if dmp.mu > dmp.cap {
                return Step::Stop(
                    Outcome::Stalled,
                    format!("damping μ = {:.3e} exceeded its bound", dmp.mu),
                );
            }
            Step::Rejected
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::field::{FieldParams, Repeller};
    use super::*;

    #[test]
    fn eigen_of_diagonal_and_rotated() {
        let (lo, hi) = sym_eigen(&Mat2::new(3.0, 0.0, 0.0, -1.0));
        assert_eq!((lo, hi), (-1.0, 3.0));
        let (lo, hi) = sym_eigen(&Mat2::new(2.0, 1.0, 1.0, 2.0));
        assert!((lo - 1.0).abs() < 1e-12 && (hi - 3.0).abs() < 1e-12);
        assert_eq!(
            CriticalPoint::of(&Mat2::new(2.0, 1.0, 1.0, -2.0)),
            CriticalPoint::Saddle
        );
    }

    #[test]
    fn turning_of_a_square_corner() {
        let p = [
            Vec2::new(0.0, 0.0),
            Vec2::new(1.0, 0.0),
            Vec2::new(1.0, 1.0),
            Vec2::new(1.0, 1.0),
            Vec2::new(0.0, 1.0),
        ];
        assert!((polyline_turning(&p) - std::f64::consts::PI).abs() < 1e-12);
        assert!((polyline_length(&p) - 3.0).abs() < 1e-12);
    }

    #[test]
    fn every_method_reaches_the_bare_well() {
        let f = PotentialField::new(Vec2::new(3.0, 4.0), vec![], FieldParams::default());
        for m in Method::ALL {
            let p = SearchParams {
                method: m,
                ..Default::default()
            };
            let r = search(&f, Vec2::zeros(), 0.05, &p);
            assert_eq!(r.outcome, Outcome::Converged, "{m:?}");
            assert!(
                (r.path_length() - (5.0 - (r.path.last().unwrap() - f.goal()).norm())).abs() < 1e-9
            );
            assert!(r.turning() < 1e-9, "{m:?}");
        }
    }

    #[test]
    fn newton_reports_a_non_descent_direction() {
        // Beside an obstacle with the goal along the tangent: the tangential curvature
        // k_a + φ'/r is negative there and the Newton direction climbs.
        let f = PotentialField::new(
            Vec2::new(0.8, 5.0),
            vec![Repeller {
                center: Vec2::new(0.0, 0.0),
                radius: 0.5,
            }],
            FieldParams::default(),
        );
        let p = SearchParams {
            method: Method::Newton,
            ..Default::default()
        };
        let r = search(&f, Vec2::new(0.8, 0.0), 0.05, &p);
        assert_eq!(r.outcome, Outcome::IndefiniteHessian);
        assert!(r.detail.contains("not a descent direction"));
        assert_eq!(r.iterations, 1);
        let lm = search(&f, Vec2::new(0.8, 0.0), 0.05, &SearchParams::default());
        assert_eq!(lm.outcome, Outcome::Converged);
        assert!(lm.mu.unwrap().pd_shifts > 0);
    }
}
