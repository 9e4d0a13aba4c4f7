//! Indirect shooting on the Pontryagin conditions (scaled units, see
//! [`super::scaling`]).
//!
//! With `H = c_t + c_d‖p − p_tgt‖² + c_v v² + c_w ω² + λx v cosθ + λy v sinθ + λθ ω`:
//! `v* = clamp(−(λx cosθ + λy sinθ)/(2c_v), 0, 1)`, `ω* = clamp(−λθ/(2c_w), ±ω_max)`,
//! `λ̇x = −2c_d(x − x_t)`, `λ̇y = −2c_d(y − y_t)`, `λ̇θ = v(λx sinθ − λy cosθ)`.
//! Unknowns `s = (λx(0), λy(0), λθ(0), T)` (free time) or the first three (fixed time);
//! residuals `p(T) − p_tgt(T)`, `λθ(T)`, and for free time the transversality
//! `H(T) − λ_p(T)·ṗ_tgt(T)`. Solved by a Levenberg–Marquardt-damped Newton method with
//! a central-difference Jacobian and classical RK4 integration on a fine grid.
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

/// One integration of the state–costate system.
#[derive(Debug, Clone)]
pub struct Shot {
    pub end: Aug,
    /// Largest `|H(τ) − H(0) − ∫₀^τ ∂H/∂s ds|` over the grid.
    pub h_variation: f64,
    pub h0: f64,
    pub h_end: f64,
    /// `(τ, z)` at each grid point when recorded.
    pub samples: Vec<(f64, Aug)>,
}

/// Integrates from `lam0` over `[0, t]` with `steps` RK4 steps.
pub fn integrate(sc: &Scaled, lam0: &[f64; 3], t: f64, steps: usize, record: bool) -> Shot {
    let mut z: Aug = [
        0.0,
        0.0,
        sc.theta0,
        lam0[0],
        lam0[1],
        lam0[2],
        0.0,
        0.0,
        0.0,
    ];
    let steps = steps.max(1);
    let dt = t / steps as f64;
    let h0 = hamiltonian(sc, 0.0, &z);
    let mut hv: f64 = 0.0;
    let mut samples = Vec::new();
    if record {
        samples.reserve(steps + 1);
        samples.push((0.0, z));
    }
    for k in 0..steps {
        let tau = k as f64 * dt;
        z = rk4_step(|s, y| rhs(sc, s, y), tau, &z, dt);
        if !z.iter().all(|x| x.is_finite()) {
            return Shot {
                end: [f64::NAN; 9],
                h_variation: f64::INFINITY,
                h0,
                h_end: f64::NAN,
                samples,
            };
        }
        let tn = (k + 1) as f64 * dt;
        let h = hamiltonian(sc, tn, &z);
        hv = hv.max((h - h0 - z[6]).abs());
        if record {
            samples.push((tn, z));
        }
    }
    let h_end = hamiltonian(sc, t, &z);
    Shot {
        end: z,
        h_variation: hv,
        h0,
        h_end,
        samples,
    }
}

/// Settings of the shooting solver.
#[derive(Debug, Clone, Copy)]
pub struct ShootSettings {
    pub steps: usize,
    pub max_iterations: usize,
    pub tolerance: f64,
}

/// Result of [`solve`].
#[derive(Debug, Clone)]
pub struct ShootResult {
    pub converged: bool,
    pub lam0: [f64; 3],
    pub t: f64,
    pub iterations: usize,
    /// Residual components at the end.
    pub residual: Vec<f64>,
    pub shot: Shot,
    /// Smallest singular value of the shooting Jacobian at the end (local uniqueness).
    pub jacobian_min_singular: f64,
    pub jacobian_condition: f64,
}

/// Unknown scales: costates are solved for in control units (`−λ_p/(2c_v)` is a speed,
/// `−λθ/(2c_w)` a turn rate), and `λθ(T)` is measured as the turn rate it commands.
fn scales(sc: &Scaled) -> ([f64; 4], f64) {
    let sv = if sc.c_v > 0.0 { 2.0 * sc.c_v } else { 1.0 };
    let sw = if sc.c_w > 0.0 { 2.0 * sc.c_w } else { 1.0 };
    ([sv, sv, sw, 1.0], sw)
}

fn residual(sc: &Scaled, q: &[f64], fixed_t: Option<f64>, steps: usize) -> (Vec<f64>, Shot) {
    let (u, rw) = scales(sc);
    let lam = [q[0] * u[0], q[1] * u[1], q[2] * u[2]];
    let t = match fixed_t {
        Some(t) => t,
        None => q[3],
    };
    let shot = integrate(sc, &lam, t, steps, false);
    let z = shot.end;
    let pt = sc.tgt(t);
    let mut r = vec![z[0] - pt.x, z[1] - pt.y, z[5] / rw];
    if fixed_t.is_none() {
        let vt = sc.tgt_vel(t);
        r.push(shot.h_end - (z[3] * vt.x + z[4] * vt.y));
    }
    if !r.iter().all(|x| x.is_finite()) {
        r.iter_mut().for_each(|x| *x = 1e6);
    }
    (r, shot)
}

fn norm(r: &[f64]) -> f64 {
    r.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// Solves the shooting problem from `(lam0, t)`; `fixed` keeps `t` fixed.
pub fn solve(
    sc: &Scaled,
    lam0: [f64; 3],
    t: f64,
    fixed: bool,
    t_lo: f64,
    set: &ShootSettings,
) -> ShootResult {
    let nu = if fixed { 3 } else { 4 };
    let fixed_t = fixed.then_some(t);
    let (u, _) = scales(sc);
    let mut s = vec![lam0[0] / u[0], lam0[1] / u[1], lam0[2] / u[2], t];
    s.truncate(nu);
    let (mut r, mut shot) = residual(sc, &s, fixed_t, set.steps);
    let mut rn = norm(&r);
    let mut lm = 1e-8;
    let mut iterations = 0;
    let mut jac = nalgebra::DMatrix::<f64>::zeros(nu, nu);
    let t_floor = t_lo.max(1e-9);
    let compute_jac = |s: &[f64], jac: &mut nalgebra::DMatrix<f64>| {
        for j in 0..nu {
            let eps = 1e-6 * (1.0 + s[j].abs());
            let mut sp = s.to_vec();
            let mut sm = s.to_vec();
            sp[j] += eps;
            sm[j] -= eps;
            let (rp, _) = residual(sc, &sp, fixed_t, set.steps);
            let (rm, _) = residual(sc, &sm, fixed_t, set.steps);
            for i in 0..nu {
                jac[(i, j)] = (rp[i] - rm[i]) / (2.0 * eps);
            }
        }
    };
    while iterations < set.max_iterations && rn > set.tolerance {
        if std::env::var("SHOOT_DEBUG").is_ok() {
            eprintln!("it {iterations} rn {rn:.3e} s {s:?} lm {lm:.1e} r {r:?}");
        }
        iterations += 1;
        compute_jac(&s, &mut jac);
        let jt = jac.transpose();
        let jtj = &jt * &jac;
        let rv = nalgebra::DVector::from_column_slice(&r);
        let jtr = &jt * &rv;
        let mut accepted = false;
        for _ in 0..12 {
            let mut a = jtj.clone();
            let scale = (0..nu).map(|i| jtj[(i, i)]).fold(0.0_f64, f64::max).max(1e-12);
            for i in 0..nu {
                a[(i, i)] += lm * (jtj[(i, i)] + 1e-6 * scale);
            }
            let Some(step) = a.lu().solve(&(-&jtr)) else {
                lm = (lm * 10.0).max(1e-6);
                continue;
            };
            let mut sn: Vec<f64> = s.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
            if !fixed && sn[3] < t_floor {
                sn[3] = 0.5 * (s[3] + t_floor);
            }
            let (rnew, shnew) = residual(sc, &sn, fixed_t, set.steps);
            let nn = norm(&rnew);
            if nn < rn {
                s = sn;
                r = rnew;
                shot = shnew;
                rn = nn;
                lm = (lm * 0.1).max(1e-12);
                accepted = true;
                break;
            }
            lm = (lm * 10.0).max(1e-6);
        }
        if !accepted {
            break;
        }
    }
    compute_jac(&s, &mut jac);
    let sv = jac.clone().singular_values();
    let smin = sv.iter().cloned().fold(f64::INFINITY, f64::min);
    let smax = sv.iter().cloned().fold(0.0_f64, f64::max);
    let t_end = match fixed_t {
        Some(t) => t,
        None => s[3],
    };
    let _ = shot;
    let lam0 = [s[0] * u[0], s[1] * u[1], s[2] * u[2]];
    let shot = integrate(sc, &lam0, t_end, set.steps, true);
    ShootResult {
        converged: rn <= set.tolerance,
        lam0,
        t: t_end,
        iterations,
        residual: r,
        shot,
        jacobian_min_singular: smin,
        jacobian_condition: if smin > 0.0 { smax / smin } else { f64::INFINITY },
    }
}
