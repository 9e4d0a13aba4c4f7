//! Indirect shooting on the Pontryagin conditions (scaled units, see
//! [`super::scaling`]).
//!
//! With `H = c_t + c_d‖p − p_tgt‖² + c_v v² + c_w ω² + λx v cosθ + λy v sinθ + λθ ω`:
//! `v* = clamp(−(λx cosθ + λy sinθ)/(2c_v), 0, 1)`, `ω* = clamp(−λθ/(2c_w), ±ω_max)`,
//! `λ̇x = −2c_d(x − x_t)`, `λ̇y = −2c_d(y − y_t)`, `λ̇θ = v(λx sinθ − λy cosθ)`.
//! Multiple shooting on `M` equal segments of `[0, T]`: unknowns `λ(0)`, the full
//! state–costate `z_j` at the start of segments `1..M`, and `T` (free time); residuals
//! the continuity defects `z_{j+1} − Φ_j(z_j)`, `p(T) − p_tgt(T)`, `λθ(T)` and for free
//! time the transversality `H(T) − λ_p(T)·ṗ_tgt(T)`. `M = 1` is single shooting; more
//! segments tame the strong amplification of costate errors when turning is cheap
//! relative to tracking (`ω* = −λθ/(2c_w)` with a small `c_w`). Solved by a
//! Levenberg–Marquardt-damped Newton method with a block central-difference Jacobian
//! and classical RK4 on a fine grid. Costates are solved for in control units
//! (`−λ_p/(2c_v)` a speed, `−λθ/(2c_w)` a turn rate).
//!
//! Along the solution `dH/dτ = ∂H/∂τ = −2c_d(p − p_tgt)·ṗ_tgt`, integrated alongside so
//! that the Hamiltonian's consistency can be reported (for a stationary target `H` is
//! constant, and 0 for free time).

use super::scaling::Scaled;
use crate::model::unicycle::rk4_step;
use crate::model::Vec2;

/// Augmented state: x, y, θ, λx, λy, λθ, ∫∂H/∂τ, tracking cost, effort cost.
pub type Aug = [f64; 9];

/// Optimal controls for the state–costate point `z`.
pub fn controls(sc: &Scaled, z: &[f64]) -> (f64, f64) {
    let (sn, cs) = z[2].sin_cos();
    let v = if sc.c_v > 0.0 {
        (-(z[3] * cs + z[4] * sn) / (2.0 * sc.c_v)).clamp(0.0, 1.0)
    } else if z[3] * cs + z[4] * sn < 0.0 {
        1.0
    } else {
        0.0
    };
    let w = if sc.c_w > 0.0 {
        (-z[5] / (2.0 * sc.c_w)).clamp(-sc.w_max, sc.w_max)
    } else {
        -z[5].signum() * sc.w_max
    };
    let v = if v.is_finite() { v } else { 0.0 };
    let w = if w.is_finite() { w } else { 0.0 };
    (v, w)
}

fn rhs(sc: &Scaled, tau: f64, z: &Aug) -> Aug {
    let (v, w) = controls(sc, z);
    let (sn, cs) = z[2].sin_cos();
    let pt = sc.tgt(tau);
    let vt = sc.tgt_vel(tau);
    let ex = z[0] - pt.x;
    let ey = z[1] - pt.y;
    [
        v * cs,
        v * sn,
        w,
        -2.0 * sc.c_d * ex,
        -2.0 * sc.c_d * ey,
        v * (z[3] * sn - z[4] * cs),
        -2.0 * sc.c_d * (ex * vt.x + ey * vt.y),
        sc.c_d * (ex * ex + ey * ey),
        sc.c_v * v * v + sc.c_w * w * w,
    ]
}

/// The Hamiltonian at `(tau, z)`.
pub fn hamiltonian(sc: &Scaled, tau: f64, z: &[f64]) -> f64 {
    let (v, w) = controls(sc, z);
    let (sn, cs) = z[2].sin_cos();
    let e = Vec2::new(z[0], z[1]) - sc.tgt(tau);
    sc.c_t
        + sc.c_d * e.norm_squared()
        + sc.c_v * v * v
        + sc.c_w * w * w
        + z[3] * v * cs
        + z[4] * v * sn
        + z[5] * w
}

/// Switching functions of the control saturations at `z`: each changes sign exactly
/// where one of `v*`, `ω*` enters or leaves a bound (or, with a zero weight, where the
/// bang-bang control flips), i.e. where the right-hand side loses smoothness.
fn switches(sc: &Scaled, z: &[f64]) -> [f64; 4] {
    let (sn, cs) = z[2].sin_cos();
    let dir = z[3] * cs + z[4] * sn;
    let [s0, s1] = if sc.c_v > 0.0 {
        let a = -dir / (2.0 * sc.c_v);
        [a, a - 1.0]
    } else {
        [dir, dir]
    };
    let [s2, s3] = if sc.c_w > 0.0 {
        let b = -z[5] / (2.0 * sc.c_w);
        [b - sc.w_max, b + sc.w_max]
    } else {
        [z[5], z[5]]
    };
    [s0, s1, s2, s3]
}

fn sign_changed(a: &[f64; 4], b: &[f64; 4]) -> bool {
    a.iter()
        .zip(b.iter())
        .any(|(x, y)| (*x > 0.0) != (*y > 0.0))
}

/// One RK4 step of `dt` from `(tau, y)` that splits at every saturation switch met on
/// the way (located by bisection on the step length), so that each RK4 sub-step sees a
/// smooth right-hand side and keeps its fourth order. Without the split a step across
/// a switch is only first/second order and `H` visibly drifts.
fn step_across_switches(sc: &Scaled, tau: f64, y: &Aug, dt: f64) -> Aug {
    let f = |s: f64, v: &Aug| rhs(sc, s, v);
    let mut t = tau;
    let mut cur = *y;
    let mut left = dt;
    // At most a few switches per step; the last attempt takes the rest regardless.
    for _ in 0..6 {
        let full = rk4_step(f, t, &cur, left);
        let s0 = switches(sc, &cur);
        if !full.iter().all(|x| x.is_finite()) || !sign_changed(&s0, &switches(sc, &full)) {
            return full;
        }
        let (mut lo, mut hi) = (0.0, left);
        for _ in 0..48 {
            let mid = 0.5 * (lo + hi);
            if sign_changed(&s0, &switches(sc, &rk4_step(f, t, &cur, mid))) {
                hi = mid;
            } else {
                lo = mid;
            }
            if hi - lo <= 1e-14 * dt.abs().max(1e-300) {
                break;
            }
        }
        if hi >= left {
            return full;
        }
        cur = rk4_step(f, t, &cur, hi);
        t += hi;
        left -= hi;
    }
    rk4_step(f, t, &cur, left)
}

/// Integrates one segment from `z` (state–costate) over `[ta, tb]` with `steps` RK4
/// steps, accumulators starting at `acc` (∫∂H/∂τ, tracking, effort); records the grid
/// points into `rec` when given.
pub fn integrate_segment(
    sc: &Scaled,
    z: &[f64; 6],
    acc: [f64; 3],
    ta: f64,
    tb: f64,
    steps: usize,
    mut rec: Option<&mut Vec<(f64, Aug)>>,
) -> Aug {
    let mut y: Aug = [z[0], z[1], z[2], z[3], z[4], z[5], acc[0], acc[1], acc[2]];
    let steps = steps.max(1);
    let dt = (tb - ta) / steps as f64;
    if let Some(r) = rec.as_deref_mut() {
        r.push((ta, y));
    }
    for k in 0..steps {
        let tau = ta + k as f64 * dt;
        y = step_across_switches(sc, tau, &y, dt);
        if !y.iter().all(|x| x.is_finite()) {
            return [f64::NAN; 9];
        }
        if let Some(r) = rec.as_deref_mut() {
            r.push((ta + (k + 1) as f64 * dt, y));
        }
    }
    y
}

/// Settings of the shooting solver.
#[derive(Debug, Clone, Copy)]
pub struct ShootSettings {
    /// RK4 steps over the whole horizon.
    pub steps: usize,
    /// Shooting segments `M ≥ 1`.
    pub segments: usize,
    pub max_iterations: usize,
    /// Tolerance on the scaled residual norm.
    pub tolerance: f64,
}

/// Result of [`solve`].
#[derive(Debug, Clone)]
pub struct ShootResult {
    pub converged: bool,
    pub t: f64,
    pub iterations: usize,
    /// Scaled residual norm at the end.
    pub residual_norm: f64,
    /// Unscaled terminal residuals: `‖p(T) − p_tgt(T)‖`, `|λθ(T)|`, transversality.
    pub boundary: f64,
    pub lambda_theta_t: f64,
    pub transversality: f64,
    /// Largest continuity defect between segments (state part).
    pub continuity: f64,
    /// Segment start points.
    pub nodes: Vec<[f64; 6]>,
    /// The concatenated path on a fine uniform grid (accumulators chained).
    pub samples: Vec<(f64, Aug)>,
    /// Largest `|H(τ) − H(0) − ∫₀^τ ∂H/∂s ds|` along the samples.
    pub h_variation: f64,
    /// `c_t T` + tracking + effort (scaled).
    pub cost: f64,
    /// Smallest singular value and condition number of the shooting Jacobian.
    pub jacobian_min_singular: f64,
    pub jacobian_condition: f64,
}

/// Unknown / residual scales for the state–costate components.
fn comp_scales(sc: &Scaled) -> [f64; 6] {
    let sv = if sc.c_v > 0.0 { 2.0 * sc.c_v } else { 1.0 };
    let sw = if sc.c_w > 0.0 { 2.0 * sc.c_w } else { 1.0 };
    [1.0, 1.0, 1.0, sv, sv, sw]
}

struct Ms<'a> {
    sc: &'a Scaled,
    m: usize,
    sps: usize,
    fixed_t: Option<f64>,
    cs: [f64; 6],
}

impl Ms<'_> {
    fn nu(&self) -> usize {
        3 + 6 * (self.m - 1) + usize::from(self.fixed_t.is_none())
    }

    fn t_of(&self, q: &[f64]) -> f64 {
        match self.fixed_t {
            Some(t) => t,
            None => q[q.len() - 1],
        }
    }

    /// Segment start `j` (unscaled) from the unknowns.
    fn node(&self, q: &[f64], j: usize) -> [f64; 6] {
        if j == 0 {
            [
                0.0,
                0.0,
                self.sc.theta0,
                q[0] * self.cs[3],
                q[1] * self.cs[4],
                q[2] * self.cs[5],
            ]
        } else {
            let b = 3 + 6 * (j - 1);
            let mut z = [0.0; 6];
            for i in 0..6 {
                z[i] = q[b + i] * self.cs[i];
            }
            z
        }
    }

    fn seg_end(&self, z: &[f64; 6], j: usize, t: f64) -> Aug {
        let h = t / self.m as f64;
        integrate_segment(
            self.sc,
            z,
            [0.0; 3],
            j as f64 * h,
            (j + 1) as f64 * h,
            self.sps,
            None,
        )
    }

    /// Residual rows of segment `j` given its end point.
    fn seg_rows(&self, q: &[f64], j: usize, end: &Aug, t: f64, out: &mut [f64]) {
        if j + 1 < self.m {
            let next = self.node(q, j + 1);
            for i in 0..6 {
                out[i] = (next[i] - end[i]) / self.cs[i];
            }
        } else {
            let pt = self.sc.tgt(t);
            out[0] = end[0] - pt.x;
            out[1] = end[1] - pt.y;
            out[2] = end[5] / self.cs[5];
            if self.fixed_t.is_none() {
                let vt = self.sc.tgt_vel(t);
                out[3] = hamiltonian(self.sc, t, end) - (end[3] * vt.x + end[4] * vt.y);
            }
        }
    }

    fn rows_of(&self, j: usize) -> std::ops::Range<usize> {
        if j + 1 < self.m {
            6 * j..6 * j + 6
        } else {
            6 * j..self.nu()
        }
    }

    fn residual(&self, q: &[f64]) -> Vec<f64> {
        let t = self.t_of(q);
        let mut r = vec![0.0; self.nu()];
        for j in 0..self.m {
            let z = self.node(q, j);
            let end = self.seg_end(&z, j, t);
            let rows = self.rows_of(j);
            self.seg_rows(q, j, &end, t, &mut r[rows]);
        }
        if !r.iter().all(|x| x.is_finite()) {
            r.iter_mut().for_each(|x| *x = 1e6);
        }
        r
    }

    /// Columns of the unknowns of node `j` (its free components).
    fn cols_of(&self, j: usize) -> std::ops::Range<usize> {
        if j == 0 {
            0..3
        } else {
            3 + 6 * (j - 1)..3 + 6 * j
        }
    }

    fn jacobian(&self, q: &[f64], jac: &mut nalgebra::DMatrix<f64>) {
        jac.fill(0.0);
        let nu = self.nu();
        let free_t = self.fixed_t.is_none();
        for j in 0..self.m {
            let rows = self.rows_of(j);
            let nr = rows.len();
            let mut rp = vec![0.0; nr];
            let mut rm = vec![0.0; nr];
            let mut perturb = |col: usize, jac: &mut nalgebra::DMatrix<f64>| {
                let eps = 1e-6 * (1.0 + q[col].abs());
                let mut qp = q.to_vec();
                let mut qm = q.to_vec();
                qp[col] += eps;
                qm[col] -= eps;
                let (tp, tm) = (self.t_of(&qp), self.t_of(&qm));
                let ep = self.seg_end(&self.node(&qp, j), j, tp);
                let em = self.seg_end(&self.node(&qm, j), j, tm);
                self.seg_rows(&qp, j, &ep, tp, &mut rp);
                self.seg_rows(&qm, j, &em, tm, &mut rm);
                for (a, r) in rows.clone().enumerate() {
                    let v = (rp[a] - rm[a]) / (2.0 * eps);
                    jac[(r, col)] = if v.is_finite() { v } else { 0.0 };
                }
            };
            for col in self.cols_of(j) {
                perturb(col, jac);
            }
            if free_t {
                perturb(nu - 1, jac);
            }
            // The next node enters its continuity rows linearly: ∂/∂q_{j+1} = I.
            if j + 1 < self.m {
                for (a, col) in self.cols_of(j + 1).enumerate() {
                    jac[(rows.start + a, col)] = 1.0;
                }
            }
        }
    }
}

fn norm(r: &[f64]) -> f64 {
    r.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// Solves the multiple-shooting problem from `init` (the state–costate at the start of
/// each of `set.segments` equal segments of `[0, t]`; the first one's state part is
/// replaced by the initial pose). `fixed` keeps `t` fixed; `t_lo` floors it.
pub fn solve(
    sc: &Scaled,
    init: &[[f64; 6]],
    t: f64,
    fixed: bool,
    t_lo: f64,
    set: &ShootSettings,
) -> ShootResult {
    let m = set.segments.clamp(1, init.len().max(1));
    let cs = comp_scales(sc);
    let ms = Ms {
        sc,
        m,
        sps: set.steps.div_ceil(m).max(4),
        fixed_t: fixed.then_some(t),
        cs,
    };
    let nu = ms.nu();
    let mut q = vec![0.0; nu];
    for j in 0..m {
        let z = init.get(j).copied().unwrap_or([0.0; 6]);
        if j == 0 {
            for i in 0..3 {
                q[i] = z[3 + i] / cs[3 + i];
            }
        } else {
            let b = 3 + 6 * (j - 1);
            for i in 0..6 {
                q[b + i] = z[i] / cs[i];
            }
        }
    }
    if !fixed {
        q[nu - 1] = t;
    }
    let t_floor = t_lo.max(1e-9);
    let mut r = ms.residual(&q);
    let mut rn = norm(&r);
    let mut lm = 1e-6;
    let mut iterations = 0;
    let mut jac = nalgebra::DMatrix::<f64>::zeros(nu, nu);
    // Stagnation guard: give up when 6 iterations gain less than a factor 2.
    let mut history: Vec<f64> = Vec::new();
    while iterations < set.max_iterations && rn > set.tolerance {
        history.push(rn);
        if history.len() > 6 && rn > 0.5 * history[history.len() - 7] {
            break;
        }
        iterations += 1;
        ms.jacobian(&q, &mut jac);
        let jt = jac.transpose();
        let jtj = &jt * &jac;
        let rv = nalgebra::DVector::from_column_slice(&r);
        let jtr = &jt * &rv;
        let scale = (0..nu)
            .map(|i| jtj[(i, i)])
            .fold(0.0_f64, f64::max)
            .max(1e-12);
        let mut accepted = false;
        for _ in 0..8 {
            let mut a = jtj.clone();
            for i in 0..nu {
                a[(i, i)] += lm * (jtj[(i, i)] + 1e-6 * scale);
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-&jtr))) else {
                lm = (lm * 10.0).max(1e-6);
                continue;
            };
            let mut qn: Vec<f64> = q.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
            if !fixed && qn[nu - 1] < t_floor {
                qn[nu - 1] = 0.5 * (q[nu - 1] + t_floor);
            }
            let rnew = ms.residual(&qn);
            let nn = norm(&rnew);
            if nn < rn {
                q = qn;
                r = rnew;
                rn = nn;
                lm = (lm * 0.2).max(1e-12);
                accepted = true;
                break;
            }
            lm = (lm * 10.0).max(1e-6);
        }
        if !accepted {
            break;
        }
    }
    ms.jacobian(&q, &mut jac);
    let sv = jac.clone().singular_values();
    let smin = sv.iter().cloned().fold(f64::INFINITY, f64::min);
    let smax = sv.iter().cloned().fold(0.0_f64, f64::max);
    let t_end = ms.t_of(&q);
    let nodes: Vec<[f64; 6]> = (0..m).map(|j| ms.node(&q, j)).collect();
    // Fine concatenated path with chained accumulators.
    let h = t_end / m as f64;
    let mut samples = Vec::with_capacity(m * ms.sps + 1);
    let mut acc = [0.0; 3];
    let mut continuity: f64 = 0.0;
    let mut last = [0.0; 9];
    for (j, z) in nodes.iter().enumerate() {
        if j > 0 {
            continuity = continuity
                .max((z[0] - last[0]).hypot(z[1] - last[1]))
                .max((z[2] - last[2]).abs());
            samples.pop();
        }
        last = integrate_segment(
            sc,
            z,
            acc,
            j as f64 * h,
            (j + 1) as f64 * h,
            ms.sps,
            Some(&mut samples),
        );
        acc = [last[6], last[7], last[8]];
    }
    let h0 = samples
        .first()
        .map(|(t, z)| hamiltonian(sc, *t, z))
        .unwrap_or(0.0);
    let h_variation = samples
        .iter()
        .map(|(t, z)| (hamiltonian(sc, *t, z) - h0 - z[6]).abs())
        .fold(0.0_f64, f64::max);
    let pt = sc.tgt(t_end);
    let vt = sc.tgt_vel(t_end);
    let boundary = (last[0] - pt.x).hypot(last[1] - pt.y);
    let transversality = if fixed {
        0.0
    } else {
        (hamiltonian(sc, t_end, &last) - (last[3] * vt.x + last[4] * vt.y)).abs()
    };
    ShootResult {
        converged: rn <= set.tolerance && last.iter().all(|x| x.is_finite()),
        t: t_end,
        iterations,
        residual_norm: rn,
        boundary,
        lambda_theta_t: last[5].abs(),
        transversality,
        continuity,
        nodes,
        samples,
        h_variation,
        cost: sc.c_t * t_end + last[7] + last[8],
        jacobian_min_singular: smin,
        jacobian_condition: if smin > 0.0 {
            smax / smin
        } else {
            f64::INFINITY
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{TargetMotion, Vec2};
    use crate::plan::Weights;

    fn scaled(target: TargetMotion) -> Scaled {
        Scaled::new(
            Vec2::new(0.5, -0.5),
            0.3,
            1.0,
            1.2,
            &target,
            &Weights {
                wt: 1.0,
                wd: 0.7,
                wv: 0.4,
                wb: 0.0,
            },
            2.0,
        )
    }

    #[test]
    fn hamiltonian_is_conserved_for_a_stationary_target_even_when_saturated() {
        // Autonomous canonical system with H-minimising controls: H is constant along
        // any trajectory, through saturation switches too.
        let sc = scaled(TargetMotion::stationary(2.5, 1.0));
        for lam in [[-0.9, 0.2, 0.05], [0.4, -1.3, -0.6], [-3.0, -2.0, 1.0]] {
            let z0 = [0.0, 0.0, sc.theta0, lam[0], lam[1], lam[2]];
            let mut rec = Vec::new();
            integrate_segment(&sc, &z0, [0.0; 3], 0.0, 1.5, 3000, Some(&mut rec));
            let h0 = hamiltonian(&sc, 0.0, &rec[0].1);
            for (t, z) in &rec {
                assert!((hamiltonian(&sc, *t, z) - h0).abs() < 1e-7);
            }
        }
    }

    #[test]
    fn hamiltonian_rate_matches_its_explicit_time_derivative() {
        let sc = scaled(TargetMotion {
            x: 2.0,
            y: 1.0,
            vx: -0.3,
            vy: 0.2,
            turn_rate: 0.5,
        });
        let z0 = [0.0, 0.0, sc.theta0, -0.8, -0.3, 0.02];
        let mut rec = Vec::new();
        integrate_segment(&sc, &z0, [0.0; 3], 0.0, 1.0, 2000, Some(&mut rec));
        let h0 = hamiltonian(&sc, 0.0, &rec[0].1);
        for (t, z) in &rec {
            assert!((hamiltonian(&sc, *t, z) - h0 - z[6]).abs() < 1e-7);
        }
    }

    #[test]
    fn controls_are_clamped_and_nan_safe() {
        let sc = scaled(TargetMotion::stationary(1.0, 0.0));
        let (v, w) = controls(&sc, &[0.0, 0.0, 0.0, -1e9, 0.0, 1e9]);
        assert_eq!(v, 1.0);
        assert_eq!(w, -sc.w_max);
        let (v, w) = controls(&sc, &[0.0, 0.0, f64::NAN, f64::NAN, 0.0, f64::NAN]);
        assert!(v.is_finite() && w.is_finite());
    }
}
