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
//! relative to tracking (`ω* = −λθ/(2c_w)` with a small `c_w`). Solved by Newton's
//! method with a backtracking line search (a Levenberg–Marquardt step, by QR, when the
//! Newton step does not descend), classical RK4 on a fine grid, and the *exact*
//! Jacobian of the discrete shooting map: the variational equations (sensitivities
//! with respect to the segment start and to `T`) are integrated by the same RK4 steps
//! alongside the trajectory, which differentiates the RK4 map itself (no finite
//! differences). The Newton systems are solved by LU with partial pivoting; in Newton's
//! quadratic region (after a full step that shrank the residual fourfold) the next
//! step first reuses that factorisation (a chord step, kept only when it shrinks the
//! residual fourfold too), which saves the variational integration of most of the
//! last iterations. Costates are solved for in control units
//! (`−λ_p/(2c_v)` a speed, `−λθ/(2c_w)` a turn rate).
//!
//! Along the solution `dH/dτ = ∂H/∂τ = −2c_d(p − p_tgt)·ṗ_tgt`, integrated alongside so
//! that the Hamiltonian's consistency can be reported (for a stationary target `H` is
//! constant, and 0 for free time).

use super::band::{self, BandLu};
use super::scaling::Scaled;
use crate::model::unicycle::{rk4_step, rk4_step_from};
use crate::model::Vec2;

/// Augmented state: x, y, θ, λx, λy, λθ, ∫∂H/∂τ, tracking cost, effort cost and the
/// path length `∫v` (scaled; the answer's zero-order hold reads it at its knots).
pub type Aug = [f64; 10];

/// Optimal controls for the state–costate point `z`.
pub fn controls(sc: &Scaled, z: &[f64]) -> (f64, f64) {
    let (sn, cs) = z[2].sin_cos();
    controls_at(sc, z, sn, cs)
}

/// [`controls`] given `(sin θ, cos θ)` of `z`.
fn controls_at(sc: &Scaled, z: &[f64], sn: f64, cs: f64) -> (f64, f64) {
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

/// Saturation modes of the two controls that the *sensitivities* take on a sub-step
/// next to a switch: `−1` at the lower bound, `1` at the upper bound, `0` free, so
/// that a sub-step ending on a switch differentiates one smooth vector field throughout
/// (the one on its own side), and the sub-step after it the other side's. The
/// trajectory itself is always integrated with the clamped law (its right-hand side is
/// continuous across a switch, only its derivative jumps). `None`: the derivative of
/// the clamp at each evaluation (steps that meet no switch).
type Modes = Option<[i8; 2]>;

/// The saturation modes ([`Modes`]) on the side of a switch where the switching values
/// ([`switches`]) are `sw`.
fn modes_of(sw: &[f64; 4]) -> Modes {
    // The sides as [`sign_changed`] tells them (NaN on the non-positive side).
    let positive = |x: f64| x > 0.0;
    let mv = if !positive(sw[0]) {
        -1
    } else if positive(sw[1]) {
        1
    } else {
        0
    };
    let mw = if positive(sw[2]) {
        1
    } else if !positive(sw[3]) {
        -1
    } else {
        0
    };
    Some([mv, mw])
}

/// `(sin θ, cos θ)` of a point's heading `θ = z[2]`: the right-hand sides take it
/// from their caller, which computes it once per point ([`rk4_trig`], [`Point`]).
type Trig = (f64, f64);

fn rhs(sc: &Scaled, tau: f64, z: &Aug, _sensitivity_modes: Modes, (sn, cs): Trig) -> Aug {
    let (v, w) = controls_at(sc, z, sn, cs);
    let (pt, vt) = sc.tgt_pos_vel(tau);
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
        v,
    ]
}

/// The Hamiltonian at `(tau, z)`.
pub fn hamiltonian(sc: &Scaled, tau: f64, z: &[f64]) -> f64 {
    let (sn, cs) = z[2].sin_cos();
    let (v, w) = controls_at(sc, z, sn, cs);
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
    switches_at(sc, z, z[2].sin_cos())
}

/// [`switches`] given the heading's [`Trig`].
fn switches_at(sc: &Scaled, z: &[f64], (sn, cs): Trig) -> [f64; 4] {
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

/// The state–costate part of [`rhs`] (no accumulators).
fn rhs6(
    sc: &Scaled,
    tau: f64,
    z: &[f64; 6],
    _sensitivity_modes: Modes,
    (sn, cs): Trig,
) -> [f64; 6] {
    let (v, w) = controls_at(sc, z, sn, cs);
    let pt = sc.tgt(tau);
    [
        v * cs,
        v * sn,
        w,
        -2.0 * sc.c_d * (z[0] - pt.x),
        -2.0 * sc.c_d * (z[1] - pt.y),
        v * (z[3] * sn - z[4] * cs),
    ]
}

/// [`rhs6`] with its Jacobian `∂f/∂z` (row-major) and its explicit time derivative
/// `∂f/∂τ`. The control laws are clamps, so the Jacobian is piecewise (the saturated
/// control's derivative is zero): taken in the saturation modes `mode` when given
/// (next to a switch, see [`Modes`]), else the clamp's at `z`; the flow stays C¹
/// because the right-hand side is continuous across a switch.
fn rhs_jac(
    sc: &Scaled,
    tau: f64,
    z: &[f64; 6],
    mode: Modes,
    (sn, cs): Trig,
) -> ([f64; 6], [[f64; 6]; 6], [f64; 6]) {
    let (v, w) = controls_at(sc, z, sn, cs);
    let mut dv = [0.0; 6];
    if sc.c_v > 0.0 {
        let raw = -(z[3] * cs + z[4] * sn) / (2.0 * sc.c_v);
        let free = match mode {
            Some([m, _]) => m == 0,
            None => raw > 0.0 && raw < 1.0,
        };
        if free {
            let k = -1.0 / (2.0 * sc.c_v);
            dv[2] = k * (-z[3] * sn + z[4] * cs);
            dv[3] = k * cs;
            dv[4] = k * sn;
        }
    }
    let mut dw = 0.0;
    if sc.c_w > 0.0 {
        let raw = -z[5] / (2.0 * sc.c_w);
        let free = match mode {
            Some([_, m]) => m == 0,
            None => raw.abs() < sc.w_max,
        };
        if free {
            dw = -1.0 / (2.0 * sc.c_w);
        }
    }
    let (pt, vt) = sc.tgt_pos_vel(tau);
    let g = z[3] * sn - z[4] * cs;
    let f = [
        v * cs,
        v * sn,
        w,
        -2.0 * sc.c_d * (z[0] - pt.x),
        -2.0 * sc.c_d * (z[1] - pt.y),
        v * g,
    ];
    let mut j = [[0.0; 6]; 6];
    for c in 0..6 {
        j[0][c] = cs * dv[c];
        j[1][c] = sn * dv[c];
        j[5][c] = g * dv[c];
    }
    j[0][2] -= v * sn;
    j[1][2] += v * cs;
    j[2][5] = dw;
    j[3][0] = -2.0 * sc.c_d;
    j[4][1] = -2.0 * sc.c_d;
    j[5][2] += v * (z[3] * cs + z[4] * sn);
    j[5][3] += v * sn;
    j[5][4] -= v * cs;
    let ft = [0.0, 0.0, 0.0, 2.0 * sc.c_d * vt.x, 2.0 * sc.c_d * vt.y, 0.0];
    (f, j, ft)
}

/// State–costate with its sensitivities: `z` (6), then seven columns of 6,
/// `∂z/∂z_a[c]` (`c < 6`, the segment start) and `∂z/∂T`.
type Var = [f64; 48];

/// Right-hand side of [`Var`]: the variational equations `Ṡ = f_z S` and, for the
/// terminal time (every segment time is proportional to `T`, `τ = T·σ`),
/// `Ṡ_T = f/T + f_z S_T + f_τ·τ/T`. RK4 on this system is the exact derivative of RK4
/// on the trajectory (RK methods commute with differentiation for fixed steps).
fn var_rhs(sc: &Scaled, tau: f64, y: &Var, inv_t: f64, mode: Modes, trig: Trig) -> Var {
    let z = [y[0], y[1], y[2], y[3], y[4], y[5]];
    let (f, j, ft) = rhs_jac(sc, tau, &z, mode, trig);
    let mut out = [0.0; 48];
    out[..6].copy_from_slice(&f);
    // `f_z S` over the pattern of `f_z` ([`rhs_jac`]): rows 0, 1 and 5 depend on
    // (θ, λx, λy), row 2 on λθ, rows 3 and 4 on x and y; the other entries are
    // structurally zero, so skipping them changes no bit of the product.
    for c in 0..7 {
        let b = 6 + 6 * c;
        let col = &y[b..b + 6];
        let (s2, s3, s4) = (col[2], col[3], col[4]);
        out[b] = j[0][2] * s2 + j[0][3] * s3 + j[0][4] * s4;
        out[b + 1] = j[1][2] * s2 + j[1][3] * s3 + j[1][4] * s4;
        out[b + 2] = j[2][5] * col[5];
        out[b + 3] = j[3][0] * col[0];
        out[b + 4] = j[4][1] * col[1];
        out[b + 5] = j[5][2] * s2 + j[5][3] * s3 + j[5][4] * s4;
    }
    for r in 0..6 {
        out[42 + r] += f[r] * inv_t + ft[r] * tau * inv_t;
    }
    out
}

/// The far end `hi` of a bracket `[lo, hi]`, `hi − lo ≤ tol`, of the first sign change
/// of the switching values `s(h)` on `(0, len]` (`s(0) = s0` and `s(len) = s_len`
/// differ in sign in some component), with `s(hi)`: `lo` lies on the side of `s0`,
/// `hi` beyond the switch. Illinois-modified
/// regula falsi on the earliest linear root among the components that differ between
/// the bracket's ends (the switching values are smooth in `h` between switches), with
/// bisection after a dozen evaluations; each evaluation only classifies its point, so
/// the bracket is as safe as plain bisection's and needs far fewer evaluations.
fn first_switch(
    s: impl Fn(f64) -> [f64; 4],
    s0: &[f64; 4],
    s_len: &[f64; 4],
    len: f64,
    tol: f64,
) -> (f64, [f64; 4]) {
    let (mut lo, mut hi) = (0.0, len);
    let mut s_hi = *s_len;
    let (mut f_lo, mut f_hi) = (*s0, *s_len);
    // Which end the last two evaluations replaced (Illinois: the other end's values
    // are halved when the same end moves twice in a row).
    let mut last_side = 0_i8;
    for it in 0..60 {
        if hi - lo <= tol {
            break;
        }
        let width = hi - lo;
        let mut cand = f64::INFINITY;
        if it < 12 {
            for i in 0..4 {
                if (f_lo[i] > 0.0) != (f_hi[i] > 0.0) {
                    let d = f_lo[i] - f_hi[i];
                    if d != 0.0 {
                        cand = cand.min(lo + f_lo[i] / d * width);
                    }
                }
            }
        }
        let mid = if cand > lo && cand < hi {
            cand
        } else {
            0.5 * (lo + hi)
        };
        let sm = s(mid);
        if sign_changed(s0, &sm) {
            hi = mid;
            s_hi = sm;
            f_hi = sm;
            if last_side == 1 {
                f_lo.iter_mut().for_each(|x| *x *= 0.5);
            }
            last_side = 1;
        } else {
            lo = mid;
            f_lo = sm;
            if last_side == -1 {
                f_hi.iter_mut().for_each(|x| *x *= 0.5);
            }
            last_side = -1;
        }
    }
    (hi, s_hi)
}

/// A point of an integration with its heading's [`Trig`] and its switching values
/// ([`switches`]): the next RK4 step starts from it with both known, so each is
/// computed once per point (the same values, one `sin_cos` and one [`switches`] fewer
/// per step than recomputing them at the start of each step).
#[derive(Clone, Copy)]
struct Point<const N: usize> {
    y: [f64; N],
    trig: Trig,
    sw: [f64; 4],
}

impl<const N: usize> Point<N> {
    fn new(sc: &Scaled, y: [f64; N]) -> Self {
        let trig = y[2].sin_cos();
        Self {
            y,
            trig,
            sw: switches_at(sc, &y, trig),
        }
    }

    fn is_finite(&self) -> bool {
        self.y.iter().all(|x| x.is_finite())
    }
}

/// [`rk4_step`] for a right-hand side that takes the heading's [`Trig`], with the
/// start point's given (`trig0`): the same arithmetic, so the same result to the bit.
fn rk4_trig<const N: usize>(
    f: impl Fn(f64, &[f64; N], Trig) -> [f64; N],
    t: f64,
    y: &[f64; N],
    dt: f64,
    trig0: Trig,
) -> [f64; N] {
    let k1 = f(t, y, trig0);
    rk4_step_from(|s, v| f(s, v, v[2].sin_cos()), t, y, dt, &k1)
}

/// One RK4 step of `dt` from `(tau, p)` that splits at every saturation switch met on
/// the way (located by bisection on the step length), so that each RK4 sub-step sees
/// a smooth right-hand side and keeps its fourth order. Without the split a step
/// across a switch is only first/second order and `H` visibly drifts. The sub-steps of
/// a split step take their sensitivities in the saturation modes of their own start
/// ([`Modes`]): the sub-step ending on a switch evaluates its last stages at (or a
/// rounding error beyond) the switch, where the clamp's derivative may already be the
/// far side's, an `O(h/c_w)` error of the sensitivities per switch that stalls Newton
/// on stiff extremals; the trajectory is the same either way. `y` starts with the
/// state–costate (its first six components, integrated by [`rhs6`] for the
/// bisection); `f` is the right-hand side of all of `y` in given modes. A non-finite
/// step is returned as it is (its caller stops there).
fn step_across_switches<const N: usize>(
    sc: &Scaled,
    f: &impl Fn(f64, &[f64; N], Modes, Trig) -> [f64; N],
    tau: f64,
    p: &Point<N>,
    dt: f64,
) -> Point<N> {
    step_recording_switches(sc, f, tau, p, dt, None)
}

/// [`step_across_switches`], pushing each switch point met inside the step (time and
/// value, in order) onto `rec` when given.
fn step_recording_switches<const N: usize>(
    sc: &Scaled,
    f: &impl Fn(f64, &[f64; N], Modes, Trig) -> [f64; N],
    tau: f64,
    p: &Point<N>,
    dt: f64,
    mut rec: Option<&mut Vec<(f64, [f64; N])>>,
) -> Point<N> {
    let head = |y: &[f64; N]| -> [f64; 6] { [y[0], y[1], y[2], y[3], y[4], y[5]] };
    let f6 = |s: f64, v: &[f64; 6]| rhs6(sc, s, v, None, v[2].sin_cos());
    let mut t = tau;
    let mut cur = *p;
    let mut left = dt;
    // The whole step first with the clamp's derivative (as the lanes' shared attempt,
    // [`integrate_lanes`]); once split, every sub-step in its start's modes.
    // At most a few switches per step; the last attempt takes the rest regardless.
    // (`cur.sw`: switching values of a point known to lie on the current side.)
    let mut mode: Modes = None;
    for _ in 0..6 {
        let g = |s: f64, v: &[f64; N], tr: Trig| f(s, v, mode, tr);
        let full_y = rk4_trig(g, t, &cur.y, left, cur.trig);
        if !full_y.iter().all(|x| x.is_finite()) {
            return Point {
                y: full_y,
                trig: (f64::NAN, f64::NAN),
                sw: [f64::NAN; 4],
            };
        }
        let full = Point::new(sc, full_y);
        if !sign_changed(&cur.sw, &full.sw) {
            return full;
        }
        let z0 = head(&cur.y);
        let (hi, s_hi) = first_switch(
            |h| switches(sc, &rk4_step(f6, t, &z0, h)),
            &cur.sw,
            &full.sw,
            left,
            1e-14 * dt.abs().max(1e-300),
        );
        if hi >= left {
            return full;
        }
        let near = modes_of(&cur.sw);
        let y = rk4_trig(|s, v, tr| f(s, v, near, tr), t, &cur.y, hi, cur.trig);
        cur = Point {
            y,
            trig: y[2].sin_cos(),
            sw: s_hi,
        };
        mode = modes_of(&cur.sw);
        t += hi;
        left -= hi;
        if let Some(r) = rec.as_deref_mut() {
            r.push((t, cur.y));
        }
    }
    Point::new(
        sc,
        rk4_trig(|s, v, tr| f(s, v, mode, tr), t, &cur.y, left, cur.trig),
    )
}

/// [`rk4_trig`] of `K` independent points at once (each with its own time, step and
/// start [`Trig`]): the same arithmetic for each, so the same results to the bit, with
/// their stage chains interleaved. One point's chain is a run of dependent
/// `sin_cos` → control law → right-hand side evaluations whose latency, not their
/// arithmetic, bounds it; the others', independent, fill that latency.
fn rk4_trig_lanes<const N: usize, const K: usize>(
    f: impl Fn(f64, &[f64; N], Trig) -> [f64; N],
    t: [f64; K],
    y: [&[f64; N]; K],
    dt: [f64; K],
    trig0: [Trig; K],
) -> [[f64; N]; K] {
    let add = |a: &[f64; N], b: &[f64; N], h: f64| {
        let mut r = *a;
        for i in 0..N {
            r[i] += h * b[i];
        }
        r
    };
    let ev = |t: f64, v: &[f64; N]| f(t, v, v[2].sin_cos());
    let k1: [[f64; N]; K] = std::array::from_fn(|s| f(t[s], y[s], trig0[s]));
    let y2: [[f64; N]; K] = std::array::from_fn(|s| add(y[s], &k1[s], 0.5 * dt[s]));
    let k2: [[f64; N]; K] = std::array::from_fn(|s| ev(t[s] + 0.5 * dt[s], &y2[s]));
    let y3: [[f64; N]; K] = std::array::from_fn(|s| add(y[s], &k2[s], 0.5 * dt[s]));
    let k3: [[f64; N]; K] = std::array::from_fn(|s| ev(t[s] + 0.5 * dt[s], &y3[s]));
    let y4: [[f64; N]; K] = std::array::from_fn(|s| add(y[s], &k3[s], dt[s]));
    let k4: [[f64; N]; K] = std::array::from_fn(|s| ev(t[s] + dt[s], &y4[s]));
    std::array::from_fn(|s| {
        let mut r = *y[s];
        for i in 0..N {
            r[i] += dt[s] / 6.0 * (k1[s][i] + 2.0 * k2[s][i] + 2.0 * k3[s][i] + k4[s][i]);
        }
        r
    })
}

/// `K` independent integrations of `steps` RK4 steps each ([`step_across_switches`]
/// with the right-hand side `f`), lane `s` from `y0[s]` at `ta[s]` with steps of
/// `dt[s]`, advanced in lockstep ([`rk4_trig_lanes`]); a step that meets a switch is
/// taken again alone. The same results, to the bit, as `K` runs of the single loop
/// (`None` for a lane whose integration left the finite numbers).
fn integrate_lanes<const N: usize, const K: usize>(
    sc: &Scaled,
    f: &impl Fn(f64, &[f64; N], Modes, Trig) -> [f64; N],
    y0: [[f64; N]; K],
    ta: [f64; K],
    dt: [f64; K],
    steps: usize,
) -> [Option<[f64; N]>; K] {
    let g = |s: f64, v: &[f64; N], tr: Trig| f(s, v, None, tr);
    let mut p = y0.map(|y| Point::new(sc, y));
    for k in 0..steps {
        let t: [f64; K] = std::array::from_fn(|s| ta[s] + k as f64 * dt[s]);
        let full = rk4_trig_lanes(
            g,
            t,
            std::array::from_fn(|s| &p[s].y),
            dt,
            std::array::from_fn(|s| p[s].trig),
        );
        for s in 0..K {
            // The first attempt of `step_across_switches`, shared; its other cases
            // (a switch met, a non-finite step) go through it alone.
            let fine = full[s]
                .iter()
                .all(|x| x.is_finite())
                .then(|| Point::new(sc, full[s]));
            p[s] = match fine {
                Some(q) if !sign_changed(&p[s].sw, &q.sw) => q,
                _ => step_across_switches(sc, f, t[s], &p[s], dt[s]),
            };
        }
        if p.iter().any(|q| !q.is_finite()) {
            // Finish the finite ones alone.
            return std::array::from_fn(|s| {
                let mut q = p[s];
                for k2 in k + 1..steps {
                    if !q.is_finite() {
                        break;
                    }
                    q = step_across_switches(sc, f, ta[s] + k2 as f64 * dt[s], &q, dt[s]);
                }
                q.is_finite().then_some(q.y)
            });
        }
    }
    p.map(|q| Some(q.y))
}

/// Integrates the state–costate alone over `[ta, tb]` with `steps` RK4 steps (one
/// segment alone: the reference `Ms::integrate_segments` is tested against).
#[cfg(test)]
fn integrate_z(sc: &Scaled, z: &[f64; 6], ta: f64, tb: f64, steps: usize) -> [f64; 6] {
    let f = |s: f64, v: &[f64; 6], m: Modes, tr: Trig| rhs6(sc, s, v, m, tr);
    let steps = steps.max(1);
    let dt = (tb - ta) / steps as f64;
    let mut p = Point::new(sc, *z);
    for k in 0..steps {
        p = step_across_switches(sc, &f, ta + k as f64 * dt, &p, dt);
        if !p.is_finite() {
            return [f64::NAN; 6];
        }
    }
    p.y
}

/// Integrates the state–costate with its sensitivities ([`Var`]) over
/// `[ta, tb] = [σa·T, σb·T]` with `steps` RK4 steps, from `z` (sensitivity to the start
/// the identity, to `T` zero); one segment alone, the reference
/// `Ms::integrate_segments` is tested against.
#[cfg(test)]
fn integrate_var(sc: &Scaled, z: &[f64; 6], ta: f64, tb: f64, t: f64, steps: usize) -> Var {
    let inv_t = if t > 0.0 { 1.0 / t } else { 0.0 };
    let f = |s: f64, v: &Var, m: Modes, tr: Trig| var_rhs(sc, s, v, inv_t, m, tr);
    let steps = steps.max(1);
    let dt = (tb - ta) / steps as f64;
    let mut p = Point::new(sc, var_start(z));
    for k in 0..steps {
        p = step_across_switches(sc, &f, ta + k as f64 * dt, &p, dt);
        if !p.is_finite() {
            return [f64::NAN; 48];
        }
    }
    p.y
}

/// The start of a variational integration from `z`: sensitivities to the start the
/// identity, to `T` zero.
fn var_start(z: &[f64; 6]) -> Var {
    let mut y = [0.0; 48];
    y[..6].copy_from_slice(z);
    for c in 0..6 {
        y[6 + 6 * c + c] = 1.0;
    }
    y
}

/// Segments integrated at once by [`Ms::integrate_segments`].
const LANES: usize = 4;

/// The spans `[j·h, (j+1)·h]` of segments `j .. j + K` (each segment's bounds when it
/// is integrated alone).
fn lane_spans<const K: usize>(j: usize, h: f64) -> ([f64; K], [f64; K]) {
    (
        std::array::from_fn(|s| (j + s) as f64 * h),
        std::array::from_fn(|s| (j + s + 1) as f64 * h),
    )
}

/// Integrates one segment from `z` (state–costate) over `[ta, tb]` with `steps` RK4
/// steps, accumulators starting at `acc` (∫∂H/∂τ, tracking, effort, path length);
/// records the grid points and the saturation switches between them (times
/// increasing, not uniformly spaced) into `rec` when given.
pub fn integrate_segment(
    sc: &Scaled,
    z: &[f64; 6],
    acc: [f64; 4],
    ta: f64,
    tb: f64,
    steps: usize,
    mut rec: Option<&mut Vec<(f64, Aug)>>,
) -> Aug {
    let y: Aug = [
        z[0], z[1], z[2], z[3], z[4], z[5], acc[0], acc[1], acc[2], acc[3],
    ];
    let steps = steps.max(1);
    let dt = (tb - ta) / steps as f64;
    if let Some(r) = rec.as_deref_mut() {
        r.push((ta, y));
    }
    let f = |s: f64, v: &Aug, m: Modes, tr: Trig| rhs(sc, s, v, m, tr);
    let mut p = Point::new(sc, y);
    for k in 0..steps {
        let tau = ta + k as f64 * dt;
        p = step_recording_switches(sc, &f, tau, &p, dt, rec.as_deref_mut());
        if !p.is_finite() {
            return [f64::NAN; 10];
        }
        if let Some(r) = rec.as_deref_mut() {
            r.push((ta + (k + 1) as f64 * dt, p.y));
        }
    }
    p.y
}

/// Settings of the shooting solver.
#[derive(Debug, Clone)]
pub struct ShootSettings {
    /// RK4 steps over the whole horizon.
    pub steps: usize,
    /// Shooting segments `M ≥ 1`.
    pub segments: usize,
    pub max_iterations: usize,
    /// Tolerance on the scaled residual norm.
    pub tolerance: f64,
    /// Raised past the caller's deadline: the Newton iteration stops.
    pub cancel: crate::plan::Cancel,
    /// Report the shooting Jacobian's conditioning at a converged solution (the local
    /// uniqueness check; about 15 % of a warm replan's time, so warm replans skip it).
    pub conditioning: bool,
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
    /// RK4 steps over the horizon (all segments).
    pub steps: usize,
    /// The concatenated path on the integration grid and at the saturation switches
    /// between its points (times increasing; accumulators chained).
    pub samples: Vec<(f64, Aug)>,
    /// Largest `|H(τ) − H(0) − ∫₀^τ ∂H/∂s ds|` along the samples.
    pub h_variation: f64,
    /// `c_t T` + tracking + effort (scaled).
    pub cost: f64,
    /// Smallest singular value and condition number of the shooting Jacobian (at the
    /// last Newton linearisation point); NaN when the solve did not converge.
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

    /// Segment `j`'s end point from `z`, integrated alone (the reference of
    /// [`Self::seg_ends`]).
    #[cfg(test)]
    fn seg_end(&self, z: &[f64; 6], j: usize, t: f64) -> [f64; 6] {
        let h = t / self.m as f64;
        integrate_z(self.sc, z, j as f64 * h, (j + 1) as f64 * h, self.sps)
    }

    /// Every segment's end point (state–costate), as integrated alone.
    fn seg_ends(&self, q: &[f64], t: f64) -> Vec<[f64; 6]> {
        let sc = self.sc;
        let f = |s: f64, v: &[f64; 6], m: Modes, tr: Trig| rhs6(sc, s, v, m, tr);
        self.integrate_segments(t, |j| self.node(q, j), &f)
    }

    /// Every segment's variational integration ([`var_rhs`]), as integrated alone.
    fn seg_vars(&self, q: &[f64], t: f64) -> Vec<Var> {
        let sc = self.sc;
        let inv_t = if t > 0.0 { 1.0 / t } else { 0.0 };
        let f = |s: f64, v: &Var, m: Modes, tr: Trig| var_rhs(sc, s, v, inv_t, m, tr);
        self.integrate_segments(t, |j| var_start(&self.node(q, j)), &f)
    }

    /// Every segment's integration over `[j·h, (j+1)·h]` (`h = T/M`, [`Self::sps`] RK4
    /// steps) from `start(j)` with the right-hand side `f`, [`LANES`] segments at a
    /// time, then two, then one ([`integrate_lanes`]): for each segment the values of
    /// its own integration, all-NaN where that left the finite numbers.
    fn integrate_segments<const N: usize>(
        &self,
        t: f64,
        start: impl Fn(usize) -> [f64; N],
        f: &impl Fn(f64, &[f64; N], Modes, Trig) -> [f64; N],
    ) -> Vec<[f64; N]> {
        let h = t / self.m as f64;
        let mut out = Vec::with_capacity(self.m);
        let mut j = 0;
        while j < self.m {
            let left = self.m - j;
            if left >= LANES {
                out.extend(self.lanes::<N, LANES>(j, h, &start, f));
                j += LANES;
            } else if left >= 2 {
                out.extend(self.lanes::<N, 2>(j, h, &start, f));
                j += 2;
            } else {
                out.extend(self.lanes::<N, 1>(j, h, &start, f));
                j += 1;
            }
        }
        out
    }

    /// Segments `j .. j + K` of [`Self::integrate_segments`].
    fn lanes<const N: usize, const K: usize>(
        &self,
        j: usize,
        h: f64,
        start: &impl Fn(usize) -> [f64; N],
        f: &impl Fn(f64, &[f64; N], Modes, Trig) -> [f64; N],
    ) -> [[f64; N]; K] {
        let steps = self.sps.max(1);
        let (ta, tb) = lane_spans::<K>(j, h);
        let dt = std::array::from_fn(|s| (tb[s] - ta[s]) / steps as f64);
        let y0 = std::array::from_fn(|s| start(j + s));
        integrate_lanes(self.sc, f, y0, ta, dt, steps).map(|y| y.unwrap_or([f64::NAN; N]))
    }

    /// Residual rows of segment `j` given its end point (state–costate).
    fn seg_rows(&self, q: &[f64], j: usize, end: &[f64; 6], t: f64, out: &mut [f64]) {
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
        for (j, end) in self.seg_ends(q, t).iter().enumerate() {
            let rows = self.rows_of(j);
            self.seg_rows(q, j, end, t, &mut r[rows]);
        }
        if !r.iter().all(|x| x.is_finite()) {
            r.iter_mut().for_each(|x| *x = 1e6);
        }
        r
    }

    /// Lower and upper bandwidths of the Jacobian's pattern outside its last row and
    /// column (see [`super::band`]): segment `j`'s rows touch the columns of nodes `j`
    /// and `j + 1` (the last segment's terminal rows those of node `M − 1`).
    fn bandwidths(&self) -> (usize, usize) {
        let last = self.nu() - 1;
        let (mut kl, mut ku) = (0, 0);
        for j in 0..self.m {
            let mut cols = self.cols_of(j);
            if j + 1 < self.m {
                cols.end = self.cols_of(j + 1).end;
            }
            for r in self.rows_of(j).filter(|&r| r < last) {
                for c in cols.clone().filter(|&c| c < last) {
                    if r > c {
                        kl = kl.max(r - c);
                    } else {
                        ku = ku.max(c - r);
                    }
                }
            }
        }
        (kl, ku)
    }

    /// Columns of the unknowns of node `j` (its free components).
    fn cols_of(&self, j: usize) -> std::ops::Range<usize> {
        if j == 0 {
            0..3
        } else {
            3 + 6 * (j - 1)..3 + 6 * j
        }
    }

    /// State–costate component of node `j` that unknown `a` of the node (in
    /// [`Self::cols_of`] order) sets: the costates for node 0, all six otherwise.
    fn comp(j: usize, a: usize) -> usize {
        if j == 0 {
            3 + a
        } else {
            a
        }
    }

    /// The residual and its exact Jacobian at `q`: one integration of the variational
    /// system ([`integrate_var`]) per segment.
    fn residual_and_jacobian(&self, q: &[f64], r: &mut [f64], jac: &mut nalgebra::DMatrix<f64>) {
        jac.fill(0.0);
        let nu = self.nu();
        let t = self.t_of(q);
        let free_t = self.fixed_t.is_none();
        let cs = self.cs;
        let ys = self.seg_vars(q, t);
        for (j, y) in ys.iter().enumerate() {
            let end = [y[0], y[1], y[2], y[3], y[4], y[5]];
            let rows = self.rows_of(j);
            self.seg_rows(q, j, &end, t, &mut r[rows.clone()]);
            // ∂end_i/∂(unknown a of node j) = S[i][comp]·cs[comp]; ∂end_i/∂T = S_T[i].
            let sens = |i: usize, a: usize| {
                let c = Self::comp(j, a);
                y[6 + 6 * c + i] * cs[c]
            };
            let cols = self.cols_of(j);
            if j + 1 < self.m {
                let next = self.cols_of(j + 1).start;
                for i in 0..6 {
                    let row = rows.start + i;
                    for (a, col) in cols.clone().enumerate() {
                        jac[(row, col)] = -sens(i, a) / cs[i];
                    }
                    if free_t {
                        jac[(row, nu - 1)] = -y[42 + i] / cs[i];
                    }
                    jac[(row, next + i)] = 1.0;
                }
            } else {
                let sc = self.sc;
                let vt = sc.tgt_vel(t);
                let row = rows.start;
                for (a, col) in cols.clone().enumerate() {
                    jac[(row, col)] = sens(0, a);
                    jac[(row + 1, col)] = sens(1, a);
                    jac[(row + 2, col)] = sens(5, a) / cs[5];
                }
                if free_t {
                    jac[(row, nu - 1)] = y[42] - vt.x;
                    jac[(row + 1, nu - 1)] = y[43] - vt.y;
                    jac[(row + 2, nu - 1)] = y[47] / cs[5];
                    // Transversality H(T, z(T)) − λ_p·ṗ_tgt(T): ∂H/∂z at the optimal
                    // controls (envelope theorem), explicit ∂/∂T through the target.
                    let (v, w) = controls(sc, &end);
                    let (sn, co) = end[2].sin_cos();
                    let pt = sc.tgt(t);
                    let (ex, ey) = (end[0] - pt.x, end[1] - pt.y);
                    let at = sc.target.acceleration(t);
                    let gh = [
                        2.0 * sc.c_d * ex,
                        2.0 * sc.c_d * ey,
                        v * (-end[3] * sn + end[4] * co),
                        v * co - vt.x,
                        v * sn - vt.y,
                        w,
                    ];
                    for (a, col) in cols.clone().enumerate() {
                        jac[(row + 3, col)] = (0..6).map(|i| gh[i] * sens(i, a)).sum();
                    }
                    let explicit =
                        -2.0 * sc.c_d * (ex * vt.x + ey * vt.y) - (end[3] * at.x + end[4] * at.y);
                    jac[(row + 3, nu - 1)] =
                        (0..6).map(|i| gh[i] * y[42 + i]).sum::<f64>() + explicit;
                }
            }
        }
        if !r.iter().all(|x| x.is_finite()) || !jac.iter().all(|x| x.is_finite()) {
            r.iter_mut().for_each(|x| *x = 1e6);
            jac.fill(0.0);
        }
    }
}

/// Above this many unknowns the Newton and Levenberg–Marquardt systems are solved by
/// banded LU ([`super::band`]) rather than dense LU / QR.
const BAND_MIN_UNKNOWNS: usize = 48;

/// The LU factorisation of a shooting Jacobian: dense, or banded ([`super::band`]).
enum Factor {
    Dense(nalgebra::LU<f64, nalgebra::Dyn, nalgebra::Dyn>),
    Band(BandLu),
}

impl Factor {
    /// Factorises `jac` (banded LU with bandwidths `band` when given); `None` when the
    /// banded elimination meets a zero pivot.
    fn new(jac: &nalgebra::DMatrix<f64>, band: Option<(usize, usize)>) -> Option<Self> {
        match band {
            None => Some(Self::Dense(jac.clone().lu())),
            Some((kl, ku)) => BandLu::new(jac.clone(), kl, ku).map(Self::Band),
        }
    }

    /// The Newton step `J d = −r`; `None` when singular or not finite.
    fn step(&self, rv: &nalgebra::DVector<f64>) -> Option<nalgebra::DVector<f64>> {
        let d = match self {
            Self::Dense(lu) => lu.solve(&(-rv))?,
            Self::Band(lu) => {
                let mut d: Vec<f64> = rv.iter().map(|x| -x).collect();
                lu.solve_mut(&mut d);
                nalgebra::DVector::from_vec(d)
            }
        };
        d.iter().all(|x| x.is_finite()).then_some(d)
    }
}

/// A chord step (the previous iteration's factorised Jacobian at the new residual) is
/// tried after a full Newton step that shrank the residual at least this much (the
/// iterate is then in Newton's quadratic region, where the old Jacobian still
/// contracts); it is kept when it shrinks the residual by [`CHORD_CONTRACTION`].
const CHORD_AFTER: f64 = 0.25;
const CHORD_CONTRACTION: f64 = 0.25;

/// A Levenberg–Marquardt step `min ‖J d + r‖² + μ‖D d‖²` (`D = diag(dcol)`): by QR of
/// the stacked `[J; √μ D]` for small systems; for banded ones by banded LU of the
/// normal equations `(JᵀJ + μD²) d = −Jᵀr`, whose pattern is the band widened to
/// `kl + ku` with the dense border (the damping keeps them well conditioned, and this
/// is only the fallback when the Newton step does not descend).
fn lm_step(
    jac: &nalgebra::DMatrix<f64>,
    band: Option<(usize, usize)>,
    rv: &nalgebra::DVector<f64>,
    dcol: &[f64],
    mu: f64,
) -> Option<nalgebra::DVector<f64>> {
    let nu = jac.ncols();
    match band {
        None => {
            let mut a = nalgebra::DMatrix::<f64>::zeros(2 * nu, nu);
            a.view_mut((0, 0), (nu, nu)).copy_from(jac);
            for c in 0..nu {
                a[(nu + c, c)] = mu.sqrt() * dcol[c];
            }
            let mut b = nalgebra::DVector::<f64>::zeros(2 * nu);
            b.rows_mut(0, nu).copy_from(&(-rv));
            let (qm, rm) = a.qr().unpack();
            rm.solve_upper_triangular(&(qm.transpose() * b))
        }
        Some((kl, ku)) => {
            // Row r's pattern: the band and the dense last column; the last row's
            // entries lie in the band of the last column (the terminal rows touch only
            // node M − 1 and T).
            let last = nu - 1;
            let mut n = nalgebra::DMatrix::<f64>::zeros(nu, nu);
            let mut g = vec![0.0; nu];
            let mut cols: Vec<usize> = Vec::with_capacity(kl + ku + 2);
            for r in 0..nu {
                cols.clear();
                if r == last {
                    cols.extend(last.saturating_sub(kl)..nu);
                } else {
                    cols.extend(r.saturating_sub(kl)..(r + ku + 1).min(last));
                    cols.push(last);
                }
                for &i in &cols {
                    let ji = jac[(r, i)];
                    if ji == 0.0 {
                        continue;
                    }
                    g[i] -= ji * rv[r];
                    for &j in &cols {
                        n[(i, j)] += ji * jac[(r, j)];
                    }
                }
            }
            for i in 0..nu {
                n[(i, i)] += mu * dcol[i] * dcol[i];
            }
            let lu = BandLu::new(n, kl + ku, kl + ku)?;
            lu.solve_mut(&mut g);
            Some(nalgebra::DVector::from_vec(g))
        }
    }
}

/// Smallest and largest singular values of the shooting Jacobian: exact (SVD) for small
/// systems, power / inverse-iteration estimates for banded ones.
fn singular_range(jac: &nalgebra::DMatrix<f64>, band: Option<(usize, usize)>) -> (f64, f64) {
    match band {
        None => {
            let sv = jac.clone().singular_values();
            (
                sv.iter().cloned().fold(f64::INFINITY, f64::min),
                sv.iter().cloned().fold(0.0_f64, f64::max),
            )
        }
        Some((kl, ku)) => {
            let smin = BandLu::new(jac.clone(), kl, ku).map_or(0.0, |lu| lu.min_singular_value(40));
            (smin, band::max_singular_value(jac, 40))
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
    let floor_t = |from: &[f64], to: &mut [f64]| {
        if !fixed && to[nu - 1] < t_floor {
            to[nu - 1] = 0.5 * (from[nu - 1] + t_floor);
        }
    };
    let mut r = vec![0.0; nu];
    let mut jac = nalgebra::DMatrix::<f64>::zeros(nu, nu);
    ms.residual_and_jacobian(&q, &mut r, &mut jac);
    // Large systems (many segments) are solved by banded LU: the pattern (continuity
    // blocks of consecutive nodes, the dense `T` column) is fixed, so its bandwidths
    // are read once (from the pattern, not from values that may vanish).
    let band = (nu > BAND_MIN_UNKNOWNS).then(|| ms.bandwidths());
    let mut rn = norm(&r);
    let mut iterations = 0;
    // Stagnation guard: give up when 6 iterations gain less than a factor 2.
    let mut history: Vec<f64> = Vec::new();
    // The factorisation of `jac`, and whether `jac` belongs to the current iterate.
    let mut factor: Option<Factor> = None;
    let mut fresh = true;
    // Whether the last accepted step was a full Newton step contracting by CHORD_AFTER.
    let mut chord_ok = false;
    while iterations < set.max_iterations && rn > set.tolerance && !set.cancel.is_cancelled() {
        history.push(rn);
        if history.len() > 6 && rn > 0.5 * history[history.len() - 7] {
            break;
        }
        iterations += 1;
        let mut accepted: Option<(Vec<f64>, Vec<f64>, f64)> = None;
        let mut full_newton = false;
        // Chord step: the previous Jacobian's factorisation at the new residual.
        if chord_ok && !fresh {
            let rv = nalgebra::DVector::from_column_slice(&r);
            if let Some(d) = factor.as_ref().and_then(|f| f.step(&rv)) {
                let mut qn: Vec<f64> = q.iter().zip(d.iter()).map(|(a, b)| a + b).collect();
                floor_t(&q, &mut qn);
                let rnew = ms.residual(&qn);
                let nn = norm(&rnew);
                if nn < CHORD_CONTRACTION * rn {
                    accepted = Some((qn, rnew, nn));
                }
            }
        }
        if accepted.is_none() {
            // After an accepted step `jac` belongs to the previous iterate.
            if !fresh {
                ms.residual_and_jacobian(&q, &mut r, &mut jac);
                rn = norm(&r);
                factor = None;
            }
            if factor.is_none() {
                factor = Factor::new(&jac, band);
            }
            let rv = nalgebra::DVector::from_column_slice(&r);
            // Newton step (LU), backtracking on ‖r‖ (Armijo).
            if let Some(d) = factor.as_ref().and_then(|f| f.step(&rv)) {
                let mut alpha = 1.0;
                for _ in 0..12 {
                    let mut qn: Vec<f64> =
                        q.iter().zip(d.iter()).map(|(a, b)| a + alpha * b).collect();
                    floor_t(&q, &mut qn);
                    let rnew = ms.residual(&qn);
                    let nn = norm(&rnew);
                    if nn < (1.0 - 1e-4 * alpha) * rn {
                        full_newton = alpha == 1.0 && nn <= CHORD_AFTER * rn;
                        accepted = Some((qn, rnew, nn));
                        break;
                    }
                    alpha *= 0.5;
                }
            }
            // Fallback: Levenberg–Marquardt steps, min ‖J d + r‖² + μ‖D d‖² by QR of
            // the stacked [J; √μ D] (D the column norms), with growing μ.
            if accepted.is_none() {
                let dcol: Vec<f64> = (0..nu).map(|c| jac.column(c).norm().max(1e-12)).collect();
                for mu in [1e-6_f64, 1e-4, 1e-2, 1.0, 1e2, 1e4] {
                    let Some(d) = lm_step(&jac, band, &rv, &dcol, mu) else {
                        continue;
                    };
                    let mut qn: Vec<f64> = q.iter().zip(d.iter()).map(|(a, b)| a + b).collect();
                    floor_t(&q, &mut qn);
                    let rnew = ms.residual(&qn);
                    let nn = norm(&rnew);
                    if nn < rn {
                        accepted = Some((qn, rnew, nn));
                        break;
                    }
                }
            }
            chord_ok = full_newton;
        }
        let Some((qn, rnew, nn)) = accepted else {
            break;
        };
        q = qn;
        r = rnew;
        rn = nn;
        fresh = false;
    }
    // Conditioning from the Jacobian of the last Newton linearisation (one step, of
    // the converged size, from the solution): re-integrating the variational system
    // at the solution only for this report would cost a Newton iteration.
    // Only a converged solve's conditioning is reported (a failed one's would cost as
    // much as a Newton iteration of a stiff polish, for a report nobody reads).
    let (smin, smax) = if rn <= set.tolerance && set.conditioning {
        singular_range(&jac, band)
    } else {
        (f64::NAN, f64::NAN)
    };
    let t_end = ms.t_of(&q);
    let nodes: Vec<[f64; 6]> = (0..m).map(|j| ms.node(&q, j)).collect();
    // Fine concatenated path with chained accumulators.
    let h = t_end / m as f64;
    let mut samples = Vec::with_capacity(m * ms.sps + 1);
    let mut acc = [0.0; 4];
    let mut continuity: f64 = 0.0;
    let mut last = [0.0; 10];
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
        acc = [last[6], last[7], last[8], last[9]];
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
        steps: m * ms.sps,
        samples,
        h_variation,
        cost: sc.c_t * t_end + last[7] + last[8],
        jacobian_min_singular: smin,
        jacobian_condition: if smin > 0.0 {
            smax / smin
        } else if smin.is_nan() {
            f64::NAN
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

    /// A target turning at 0.5 rad/s.
    fn turning_target() -> TargetMotion {
        TargetMotion {
            x: 2.0,
            y: 1.0,
            vx: -0.3,
            vy: 0.2,
            turn_rate: 0.5,
        }
    }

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
            integrate_segment(&sc, &z0, [0.0; 4], 0.0, 1.5, 3000, Some(&mut rec));
            let h0 = hamiltonian(&sc, 0.0, &rec[0].1);
            for (t, z) in &rec {
                assert!((hamiltonian(&sc, *t, z) - h0).abs() < 1e-7);
            }
        }
    }

    #[test]
    fn hamiltonian_rate_matches_its_explicit_time_derivative() {
        let sc = scaled(turning_target());
        let z0 = [0.0, 0.0, sc.theta0, -0.8, -0.3, 0.02];
        let mut rec = Vec::new();
        integrate_segment(&sc, &z0, [0.0; 4], 0.0, 1.0, 2000, Some(&mut rec));
        let h0 = hamiltonian(&sc, 0.0, &rec[0].1);
        for (t, z) in &rec {
            assert!((hamiltonian(&sc, *t, z) - h0 - z[6]).abs() < 1e-7);
        }
    }

    /// The residual and exact Jacobian at `q`, and the Jacobian's central differences
    /// (step 1e-6).
    fn jacobians(
        ms: &Ms<'_>,
        q: &[f64],
    ) -> (Vec<f64>, nalgebra::DMatrix<f64>, nalgebra::DMatrix<f64>) {
        let nu = ms.nu();
        let mut r = vec![0.0; nu];
        let mut jac = nalgebra::DMatrix::<f64>::zeros(nu, nu);
        ms.residual_and_jacobian(q, &mut r, &mut jac);
        let eps = 1e-6;
        let mut fd = nalgebra::DMatrix::<f64>::zeros(nu, nu);
        for col in 0..nu {
            let (mut qp, mut qm) = (q.to_vec(), q.to_vec());
            qp[col] += eps;
            qm[col] -= eps;
            let (rp, rm) = (ms.residual(&qp), ms.residual(&qm));
            for row in 0..nu {
                fd[(row, col)] = (rp[row] - rm[row]) / (2.0 * eps);
            }
        }
        (r, jac, fd)
    }

    /// Across saturation switches too: with cheap turning (a stiff heading) and coarse
    /// steps, segments whose turn rate leaves and re-enters its bound and whose speed
    /// reaches its bound. The sensitivities of a sub-step ending on a switch used to
    /// take the far side's derivative in their last stages: an error of a few per cent
    /// of the Jacobian per switch (up to half of the `T` column's entries on stiff
    /// extremals), which stalled Newton near the solution.
    #[test]
    fn shooting_jacobian_matches_finite_differences_across_switches() {
        let sc = Scaled::new(
            Vec2::new(0.0, 0.0),
            2.4,
            1.0,
            1.0,
            &turning_target(),
            &Weights {
                wt: 1.0,
                wd: 6.0,
                wv: 0.05,
                wb: 0.0,
            },
            2.5,
        );
        let mut switched = 0;
        for (lam, t) in [([-2.0, 1.5, 0.35], 2.0), ([-1.2, -2.5, -0.4], 2.6)] {
            let ms = Ms {
                sc: &sc,
                m: 3,
                sps: 25,
                fixed_t: None,
                cs: comp_scales(&sc),
            };
            let nu = ms.nu();
            // Nodes on the trajectory from the first one (continuity holds), so the
            // check is at a point Newton would pass through.
            let h = t / 3.0;
            let mut z = [0.0, 0.0, sc.theta0, lam[0], lam[1], lam[2]];
            let mut q: Vec<f64> = (0..3).map(|i| z[3 + i] / ms.cs[3 + i]).collect();
            for j in 1..3 {
                let mut rec = Vec::new();
                let end = integrate_segment(
                    &sc,
                    &z,
                    [0.0; 4],
                    (j - 1) as f64 * h,
                    j as f64 * h,
                    25,
                    Some(&mut rec),
                );
                switched += rec
                    .windows(2)
                    .filter(|w| sign_changed(&switches(&sc, &w[0].1), &switches(&sc, &w[1].1)))
                    .count();
                z = [end[0], end[1], end[2], end[3], end[4], end[5]];
                q.extend((0..6).map(|i| z[i] / ms.cs[i]));
            }
            q.push(t);
            assert_eq!(q.len(), nu);
            let (_, jac, fds) = jacobians(&ms, &q);
            let scale = jac.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
            for col in 0..nu {
                for row in 0..nu {
                    let (fd, ex) = (fds[(row, col)], jac[(row, col)]);
                    // Before: entries off by up to the largest entry itself.
                    assert!(
                        (fd - ex).abs() < 2e-3 * scale,
                        "({row}, {col}): exact {ex} vs central difference {fd} (largest entry {scale})"
                    );
                }
            }
        }
        assert!(
            switched >= 2,
            "the segments must cross switches ({switched})"
        );
    }

    #[test]
    fn exact_shooting_jacobian_matches_finite_differences() {
        let sc = scaled(turning_target());
        for fixed in [false, true] {
            let ms = Ms {
                sc: &sc,
                m: 3,
                sps: 300,
                fixed_t: fixed.then_some(0.3),
                cs: comp_scales(&sc),
            };
            let nu = ms.nu();
            // Unsaturated controls along the way (v ≈ 0.6, |ω| small; segments of
            // 0.1, before the speed reaches its bound).
            let mut q = vec![-0.6, -0.2, 0.05];
            for j in 1..3 {
                let z = [0.06 * j as f64, 0.02 * j as f64, 0.3, -0.6, -0.2, 0.05];
                for (zi, ci) in z.iter().zip(&ms.cs) {
                    q.push(zi / ci);
                }
            }
            if !fixed {
                q.push(0.3);
            }
            assert_eq!(q.len(), nu);
            let (r, jac, fds) = jacobians(&ms, &q);
            let r0 = ms.residual(&q);
            for (a, b) in r.iter().zip(&r0) {
                assert!((a - b).abs() < 1e-12, "{a} vs {b}");
            }
            for col in 0..nu {
                for row in 0..nu {
                    let (fd, ex) = (fds[(row, col)], jac[(row, col)]);
                    assert!(
                        (fd - ex).abs() < 1e-6 * (1.0 + ex.abs()),
                        "fixed {fixed}, ({row}, {col}): exact {ex} vs central difference {fd}"
                    );
                }
            }
        }
    }

    #[test]
    fn segments_in_lanes_are_each_integrated_alone_to_the_bit() {
        // 1 to 7 segments (lanes of four, two and one), node 0 with `v` at its bound
        // and `ω` saturated so that steps meet saturation switches, a turning target.
        let sc = scaled(turning_target());
        let mut switched = 0;
        for m in 1..=7 {
            for sps in [2, 40] {
                let ms = Ms {
                    sc: &sc,
                    m,
                    sps,
                    fixed_t: None,
                    cs: comp_scales(&sc),
                };
                let mut q = vec![-3.0, -2.0, 1.0];
                for j in 1..m {
                    let z = [0.2 * j as f64, 0.1, 0.4, -0.6, -0.2 * j as f64, 0.05];
                    q.extend(z.iter().zip(&ms.cs).map(|(zi, ci)| zi / ci));
                }
                let t = 1.4;
                q.push(t);
                let (ends, vars) = (ms.seg_ends(&q, t), ms.seg_vars(&q, t));
                assert_eq!((ends.len(), vars.len()), (m, m));
                let h = t / m as f64;
                for j in 0..m {
                    let z = ms.node(&q, j);
                    let alone = ms.seg_end(&z, j, t);
                    assert_eq!(
                        ends[j].map(f64::to_bits),
                        alone.map(f64::to_bits),
                        "m {m}, j {j}"
                    );
                    let alone = integrate_var(&sc, &z, j as f64 * h, (j + 1) as f64 * h, t, sps);
                    assert_eq!(
                        vars[j].map(f64::to_bits),
                        alone.map(f64::to_bits),
                        "m {m}, j {j}"
                    );
                    switched +=
                        usize::from(sign_changed(&switches(&sc, &z), &switches(&sc, &alone)));
                }
            }
        }
        assert!(
            switched > 0,
            "no segment meets a switch: the test misses them"
        );
        // A lane that leaves the finite numbers is all NaN; the others are unchanged.
        let f = |s: f64, v: &[f64; 6], m: Modes, tr: Trig| rhs6(&sc, s, v, m, tr);
        let bad = [0.0, 0.0, f64::NAN, -0.6, -0.2, 0.05];
        let good = [0.2, 0.1, 0.4, -0.6, -0.2, 0.05];
        let out = integrate_lanes(&sc, &f, [good, bad], [0.0, 0.7], [0.7 / 40.0; 2], 40);
        assert!(out[1].is_none());
        let alone = integrate_z(&sc, &good, 0.0, 0.7, 40);
        assert_eq!(
            out[0].map(|y| y.map(f64::to_bits)),
            Some(alone.map(f64::to_bits))
        );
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
