//! Bounds on the intercept time and the well-posedness check of the boundary value
//! problem.
//!
//! - [`lower_bound`]: the earliest time a point moving at `v_max` from the pursuer's
//!   position can meet the target (closed form for a constant-velocity target, safe
//!   root finding for a turning one). No admissible unicycle trajectory meets the
//!   target earlier, whatever the weights.
//! - [`meeting_window`]: the whole interval of such times for a constant-velocity
//!   target (a target faster than `v_max` escapes after its end).
//! - [`turn_then_run_time`]: the earliest time at which "turn in place at `ω_max`, then
//!   run straight at `v_max`" meets the target: an upper bound on the minimum time and a
//!   feasible construction used for initial guesses.
//! - [`well_posed`]: the Bailey–Shampine–Waltman existence–uniqueness interval of the
//!   two-point boundary value problem on `[0, T]` ([`bsw_interval`]), with the Lipschitz
//!   bounds of the state–costate right-hand side it rests on.

use crate::model::{wrap_angle, TargetMotion, Vec2};
use serde_json::{json, Value};

/// Most sphere-tracing steps of the turning-target root search.
const MAX_TRACE_STEPS: usize = 200_000;

/// Earliest `t ≥ 0` with `‖p_tgt(t) − p0‖ ≤ v_max·t` (s), or `None` when there is none
/// (a target at least as fast as `v_max` running away), or the input is not finite.
///
/// Constant velocity: the smaller non-negative root of
/// `(‖v‖² − v_max²)t² + 2(r0·v)t + ‖r0‖² = 0`, `r0 = p_tgt(0) − p0`.
/// Turning target: the target stays on a circle, so a meeting time always exists; the
/// first root of `f(t) = ‖p_tgt(t) − p0‖ − v_max·t` is found by sphere tracing
/// (`f` is Lipschitz with constant `s + v_max`, so a step of `f(t)/(s + v_max)` can never
/// jump over a root), which returns the *earliest* root to within `1e-12` relative.
pub fn lower_bound(pursuer_pos: Vec2, v_max: f64, target: &TargetMotion) -> Option<f64> {
    if !(v_max > 0.0 && v_max.is_finite() && pursuer_pos.iter().all(|c| c.is_finite()))
        || target.validate().is_err()
    {
        return None;
    }
    if target.turn_rate.abs() < 1e-9 {
        return meeting_window(pursuer_pos, v_max, target).map(|w| w.0);
    }
    let r0 = (target.position(0.0) - pursuer_pos).norm();
    if r0 == 0.0 {
        return Some(0.0);
    }
    let s = target.speed();
    let lip = s + v_max;
    let f = |t: f64| (target.position(t) - pursuer_pos).norm() - v_max * t;
    let tol = 1e-12 * (1.0 + r0);
    let mut t = 0.0;
    let mut ft = r0;
    for _ in 0..MAX_TRACE_STEPS {
        if ft <= tol {
            return Some(t);
        }
        t += ft / lip;
        ft = f(t);
    }
    // Extremely tangential meeting: no root lies before `t`, so `t` is still a valid
    // (slightly conservative) lower bound.
    Some(t)
}

/// For a constant-velocity target: the interval `[t1, t2]` of times at which a point
/// moving at `v_max` from `pursuer_pos` can be where the target is (`t2 = ∞` for a
/// target slower than `v_max`); `None` if there is no such time. Ignores `turn_rate`.
pub fn meeting_window(pursuer_pos: Vec2, v_max: f64, target: &TargetMotion) -> Option<(f64, f64)> {
    let r0 = target.position(0.0) - pursuer_pos;
    let v = Vec2::new(target.vx, target.vy);
    let a = v.norm_squared() - v_max * v_max;
    let b = 2.0 * r0.dot(&v);
    let c = r0.norm_squared();
    if c == 0.0 {
        return Some((0.0, if a <= 0.0 { f64::INFINITY } else { 0.0 }));
    }
    let scale = v.norm_squared() + v_max * v_max;
    if a.abs() <= 1e-12 * scale {
        // Equal speeds: b t + c ≤ 0.
        return (b < 0.0).then(|| (-c / b, f64::INFINITY));
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return None; // only possible for a > 0: never close enough
    }
    let sq = disc.sqrt();
    // Stable roots.
    let q = -0.5 * (b + b.signum() * sq);
    let (r1, r2) = if q == 0.0 {
        (0.0, 0.0)
    } else {
        let (x, y) = (q / a, c / q);
        (x.min(y), x.max(y))
    };
    if a < 0.0 {
        // Slower target: g(t) = a t² + b t + c ≤ 0 for t ≥ r2 (r1 < 0 < r2).
        Some((r2.max(0.0), f64::INFINITY))
    } else if r2 < 0.0 || b >= 0.0 {
        None
    } else {
        Some((r1.max(0.0), r2))
    }
}

/// Heading change (rad, ≥ 0) needed to face `q` from `p` with heading `theta`, turning
/// the shorter way (`long_way = false`) or the other way.
pub fn turn_angle(p: Vec2, theta: f64, q: Vec2, long_way: bool) -> f64 {
    let d = q - p;
    if d.norm() < 1e-12 {
        return 0.0;
    }
    let b = wrap_angle(d.y.atan2(d.x) - theta).abs();
    if long_way {
        std::f64::consts::TAU - b
    } else {
        b
    }
}

/// Earliest `t ∈ (0, t_max]` at which turning in place at `omega_max` (the shorter or the
/// longer way) and then running straight at `v_max` reaches `p_tgt(t)`, or `None`.
/// Found by a grid scan and bisection on `t − turn/ω_max − dist/v_max`.
pub fn turn_then_run_time(
    p0: Vec2,
    theta0: f64,
    v_max: f64,
    omega_max: f64,
    target: &TargetMotion,
    long_way: bool,
    t_max: f64,
) -> Option<f64> {
    let g = |t: f64| {
        let q = target.position(t);
        t - turn_angle(p0, theta0, q, long_way) / omega_max - (q - p0).norm() / v_max
    };
    let n = 2000;
    let mut prev_t = 0.0;
    if g(0.0) >= 0.0 {
        return Some(0.0);
    }
    for i in 1..=n {
        let t = t_max * i as f64 / n as f64;
        if g(t) >= 0.0 {
            let (mut lo, mut hi) = (prev_t, t);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if g(mid) >= 0.0 {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            return Some(hi);
        }
        prev_t = t;
    }
    None
}

/// Inputs of the well-posedness check, in physical units.
#[derive(Debug, Clone, Copy)]
pub struct WellPosedInput {
    pub wd: f64,
    pub wv: f64,
    pub v_max: f64,
    pub omega_max: f64,
    /// Horizon `[0, T]` (s).
    pub horizon: f64,
    /// Bound on `‖λ_p‖` over the region (from the solution, with a margin).
    pub lambda_p: f64,
    /// Bound on `|λθ|` over the region.
    pub lambda_theta: f64,
}

/// The well-posedness (existence–uniqueness) check of the Pontryagin boundary value
/// problem on `[0, T]` (thesis ch. 8).
///
/// **Checked bound** (`bound = "bailey_shampine_waltman"`): eliminating the costates
/// gives the thesis' pair of second-order equations for the position (its (8.7)),
/// `p̈ = f(t, p, ṗ)`, whose acceleration grows with the tracking error at rate
/// `K = wd/wv` (`λ̇_p = −2wd(p − p_tgt)` acting through `v* = −λ_p·e/(2wv)`) and
/// turns the velocity at rate `|ω| ≤ ω_max`, so `f` is Lipschitz in `p` with `K` and
/// in `ṗ` with `L = ω_max`. Bailey–Shampine–Waltman: the two-point problem
/// `p(0) = p0`, `p(T) = p_tgt(T)` then has exactly one solution when `T < α(K, L)`,
/// with `α = 2/√(4K−L²)·arccos(L/(2√K))` (`4K > L²`), `2/L` (`4K = L²`),
/// `2/√(L²−4K)·artanh(√(L²−4K)/L)` (`4K < L²`), `∞` for `K = 0`.
/// `value = T/α`, `holds = value < 1`. The condition is sufficient only: failing it
/// does not mean the problem is ill posed, just that this bound cannot certify it —
/// long horizons fail it, as the thesis notes.
///
/// Also reported (not the criterion): `lipschitz.K`, the ∞-norm Lipschitz constant of
/// the full state–costate right-hand side with the clamped control laws on the region
/// `‖λ_p‖ ≤ Λp, |λθ| ≤ Λθ` (so every costate guess has a unique flow), and
/// `picard_green`, the contraction factor of the splitting `F = A z + b + N` around the
/// free-heading linear pursuer (a cruder certificate that rarely holds, because the
/// lateral costate channel couples at order one whatever `T`).
///
/// `wv = 0` makes the control law discontinuous (bang–bang): not Lipschitz, reported as
/// such (`holds = false`, `value = null`).
pub fn well_posed(inp: &WellPosedInput) -> Value {
    let WellPosedInput {
        wd,
        wv,
        v_max,
        omega_max,
        horizon,
        lambda_p,
        lambda_theta,
    } = *inp;
    if wv <= 0.0 {
        return json!({
            "bound": "bailey_shampine_waltman",
            "holds": false,
            "lipschitz": null,
            "value": null,
            "note": "wv = 0: the optimal control is bang-bang, the state-costate right-hand side is not Lipschitz",
        });
    }
    let inv = 1.0 / (2.0 * wv);
    // Partial-derivative bounds of F (rows: x, y, θ, λx, λy, λθ).
    // ẋ = v cosθ, v = clamp(−λ·e/(2wv)): |∂/∂θ| ≤ v_max + Λp/(2wv), |∂/∂λx|+|∂/∂λy| ≤ √2/(2wv).
    let row_p = v_max + lambda_p * inv + std::f64::consts::SQRT_2 * inv;
    // θ̇ = clamp(−λθ/(2wv)).
    let row_theta = inv;
    // λ̇x = −2wd(x − xt).
    let row_lp = 2.0 * wd;
    // λ̇θ = v(λx sinθ − λy cosθ): ∂/∂θ ≤ Λp(v_max + Λp/(2wv)), ∂/∂λ ≤ √2(v_max + Λp/(2wv)).
    let row_lt = (lambda_p + std::f64::consts::SQRT_2) * (v_max + lambda_p * inv);
    let k = row_p.max(row_theta).max(row_lp).max(row_lt);

    // Remainder N = F − A z − b: p rows v e + λ_p/(2wv); θ row ω* + λθ/(2wv); λθ row as F.
    let n_p = (v_max + lambda_p * inv) + 1.21 * inv;
    let n_theta = inv; // zero where unsaturated, slope 1/(2wv) where saturated
    let n_k = n_p.max(n_theta).max(row_lt);
    let gamma = green_norm(wd, wv, horizon);
    let q = n_k * gamma;

    let kk = wd / wv;
    let ll = omega_max;
    let alpha = bsw_interval(kk, ll);
    let ratio = if alpha.is_infinite() {
        0.0
    } else {
        horizon.max(0.0) / alpha
    };
    let holds = ratio < 1.0 && ratio.is_finite();
    json!({
        "bound": "bailey_shampine_waltman",
        "statement": "p'' = f(t,p,p') with |df/dp| <= K = wd/wv, |df/dp'| <= L = omega_max: p(0), p(T) fixed has a unique solution if T < alpha(K, L)",
        "horizon": horizon,
        "k": kk,
        "l": ll,
        "max_horizon": if alpha.is_finite() { json!(alpha) } else { Value::Null },
        "value": ratio,
        "threshold": 1.0,
        "holds": holds,
        "lipschitz": {
            "K": k,
            "row_bounds": {"position": row_p, "heading": row_theta, "lambda_p": row_lp, "lambda_theta": row_lt},
            "region": {"lambda_p_max": lambda_p, "lambda_theta_max": lambda_theta, "v_max": v_max, "omega_max": omega_max},
            "ivp_sensitivity_growth": (k * horizon).min(700.0).exp(),
        },
        "picard_green": {
            "remainder_lipschitz": n_k,
            "green_norm": gamma,
            "value": q,
            "holds": q < 1.0 && q.is_finite(),
        },
    })
}

/// The Bailey–Shampine–Waltman interval length `α(K, L)` (s) below which
/// `y'' = f(t, y, y')`, Lipschitz with `K` in `y` and `L` in `y'`, has a unique solution
/// for any two-point (Dirichlet) data. `∞` when `K = 0`.
pub fn bsw_interval(k: f64, l: f64) -> f64 {
    let (k, l) = (k.max(0.0), l.max(0.0));
    if k == 0.0 {
        return f64::INFINITY;
    }
    let d = 4.0 * k - l * l;
    let scale = 4.0 * k + l * l;
    if d.abs() <= 1e-12 * scale {
        2.0 / l
    } else if d > 0.0 {
        2.0 / d.sqrt() * (l / (2.0 * k.sqrt())).acos()
    } else {
        let r = (-d).sqrt();
        2.0 / r * (r / l).atanh()
    }
}

/// `sup_t ∫₀ᵀ ‖G(t, s)‖∞ ds` for the reference linear BVP (per axis
/// `p' = −μ/(2wv)`, `μ' = −2wd p`, `p(0) = p(T) = 0`; heading `θ' = −λθ/(2wv)`,
/// `λθ' = 0`, `θ(0) = λθ(T) = 0`), by quadrature of the closed-form Green's functions.
fn green_norm(wd: f64, wv: f64, t_end: f64) -> f64 {
    if t_end.is_nan() || t_end <= 0.0 {
        return 0.0;
    }
    // Midpoint rule on 64 cells (a diagnostic: the kink of G at s = t costs O(1/n)).
    let n = 64;
    let c = 1.0 / (2.0 * wv);
    // Heading block: z = (θ, λθ); λθ(t) = −∫ₜᵀ f2, θ(t) = ∫₀ᵗ (f1 − c λθ).
    // G rows: θ: f1 weight 1 on s<t, f2 weight c·min(s,t)... ∫|G| ds ≤ t + c·t·(T) ; λθ row: T − t.
    let heading = (1.0 + c * t_end) * t_end;
    // Position block via the fundamental matrix of [[0, −c], [−2wd, 0]].
    let k2 = 2.0 * wd * c; // = wd/wv
    let k = k2.sqrt();
    let phi = |t: f64| -> [[f64; 2]; 2] {
        if k < 1e-12 {
            [[1.0, -c * t], [0.0, 1.0]]
        } else {
            let (ch, sh) = ((k * t).cosh(), (k * t).sinh());
            [[ch, -c * sh / k], [-2.0 * wd * sh / k, ch]]
        }
    };
    let mul = |a: [[f64; 2]; 2], b: [[f64; 2]; 2]| -> [[f64; 2]; 2] {
        let mut r = [[0.0; 2]; 2];
        for i in 0..2 {
            for j in 0..2 {
                r[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j];
            }
        }
        r
    };
    let inv2 = |a: [[f64; 2]; 2]| -> Option<[[f64; 2]; 2]> {
        let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
        (det.abs() > 1e-300 && det.is_finite()).then(|| {
            [
                [a[1][1] / det, -a[0][1] / det],
                [-a[1][0] / det, a[0][0] / det],
            ]
        })
    };
    // BCs: B0 = [[1,0],[0,0]], B1 = [[0,0],[1,0]] → Q = B0 + B1 Φ(T).
    let pt = phi(t_end);
    let q = [[1.0, 0.0], [pt[0][0], pt[0][1]]];
    let Some(qi) = inv2(q) else {
        return f64::INFINITY;
    };
    let b0 = [[1.0, 0.0], [0.0, 0.0]];
    let b1 = [[0.0, 0.0], [1.0, 0.0]];
    // G(t, s) = Φ(t) Q⁻¹ B0 Φ(s)⁻¹ for s < t, −Φ(t) Q⁻¹ B1 Φ(T) Φ(s)⁻¹ otherwise: the
    // right factors depend on s only, the left ones on t only (computed once each).
    let mut right = Vec::with_capacity(n);
    for j in 0..n {
        let s = t_end * (j as f64 + 0.5) / n as f64;
        let Some(phs_inv) = inv2(phi(s)) else {
            return f64::INFINITY;
        };
        right.push((mul(b0, phs_inv), mul(mul(b1, pt), phs_inv)));
    }
    let mut worst: f64 = heading;
    for i in 0..=n {
        let t = t_end * i as f64 / n as f64;
        let left = mul(phi(t), qi);
        let mut acc = [0.0_f64; 2];
        for (j, (before, after)) in right.iter().enumerate() {
            let s = t_end * (j as f64 + 0.5) / n as f64;
            // The sign of the s ≥ t branch does not change the absolute values.
            let g = mul(left, if s < t { *before } else { *after });
            for r in 0..2 {
                acc[r] += (g[r][0].abs() + g[r][1].abs()) * t_end / n as f64;
            }
        }
        worst = worst.max(acc[0]).max(acc[1]);
    }
    worst
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_velocity_lower_bound_matches_formula() {
        // Target 3 m ahead moving away at 0.5, v_max 1: 3 + 0.5 t = t → t = 6.
        let tg = TargetMotion::constant_velocity(3.0, 0.0, 0.5, 0.0);
        let t = lower_bound(Vec2::zeros(), 1.0, &tg).unwrap();
        assert!((t - 6.0).abs() < 1e-12);
        // Crossing target: (3, 0) moving (0, 0.6), v_max 1: 9 + 0.36t² = t² → t = 3/0.8.
        let tg = TargetMotion::constant_velocity(3.0, 0.0, 0.0, 0.6);
        let t = lower_bound(Vec2::zeros(), 1.0, &tg).unwrap();
        assert!((t - 3.75).abs() < 1e-12);
        // Faster target running away: none.
        let tg = TargetMotion::constant_velocity(3.0, 0.0, 2.0, 0.0);
        assert!(lower_bound(Vec2::zeros(), 1.0, &tg).is_none());
        // Faster target coming closer: window.
        let tg = TargetMotion::constant_velocity(10.0, 1.0, -2.0, 0.0);
        let (t1, t2) = meeting_window(Vec2::zeros(), 1.0, &tg).unwrap();
        for t in [t1, t2] {
            assert!(((tg.position(t)).norm() - t).abs() < 1e-9);
        }
        assert!(t1 < t2 && t2.is_finite());
    }

    #[test]
    fn turning_lower_bound_is_the_first_root() {
        let tg = TargetMotion {
            x: 4.0,
            y: 0.0,
            vx: 0.0,
            vy: 1.5,
            turn_rate: 0.5,
        };
        let t = lower_bound(Vec2::zeros(), 1.0, &tg).unwrap();
        assert!((tg.position(t).norm() - t).abs() < 1e-9);
        // No earlier meeting on a fine grid.
        for i in 0..10_000 {
            let s = t * i as f64 / 10_000.0;
            assert!(tg.position(s).norm() > s - 1e-9);
        }
        // Nearly straight turning agrees with the closed form.
        let a = TargetMotion {
            turn_rate: 1e-7,
            ..TargetMotion::constant_velocity(3.0, 0.0, 0.0, 0.6)
        };
        let t = lower_bound(Vec2::zeros(), 1.0, &a).unwrap();
        assert!((t - 3.75).abs() < 1e-5);
    }

    #[test]
    fn turn_then_run_is_after_lower_bound() {
        let tg = TargetMotion::constant_velocity(-3.0, 0.0, 0.0, 0.3);
        let lb = lower_bound(Vec2::zeros(), 1.0, &tg).unwrap();
        let t = turn_then_run_time(Vec2::zeros(), 0.0, 1.0, 1.0, &tg, false, 100.0).unwrap();
        assert!(t >= lb);
    }

    #[test]
    fn well_posed_short_horizon_holds_long_fails() {
        let base = WellPosedInput {
            wd: 1.0,
            wv: 1.0,
            v_max: 1.0,
            omega_max: 1.0,
            horizon: 0.05,
            lambda_p: 1.0,
            lambda_theta: 0.5,
        };
        let short = well_posed(&base);
        assert_eq!(short["holds"], true);
        let long = well_posed(&WellPosedInput {
            horizon: 20.0,
            ..base
        });
        assert_eq!(long["holds"], false);
        assert!(long["value"].as_f64().unwrap() > short["value"].as_f64().unwrap());
        // K = wd/wv = 1, L = 1: α = 2/√3·arccos(1/2) = 2π/(3√3).
        let alpha = 2.0 * std::f64::consts::PI / (3.0 * 3f64.sqrt());
        assert!((short["max_horizon"].as_f64().unwrap() - alpha).abs() < 1e-12);
        assert!((short["value"].as_f64().unwrap() - 0.05 / alpha).abs() < 1e-12);
        let bang = well_posed(&WellPosedInput { wv: 0.0, ..base });
        assert_eq!(bang["holds"], false);
        assert!(bang["value"].is_null());
    }

    #[test]
    fn bsw_interval_is_continuous_across_its_cases() {
        // L = 0: α = 2/√(4K)·arccos(0) = π/(2√K); the three cases meet at 4K = L².
        let k = 2.0;
        assert!((bsw_interval(k, 0.0) - std::f64::consts::PI / (2.0 * k.sqrt())).abs() < 1e-12);
        let l = 2.0 * k.sqrt();
        let at = bsw_interval(k, l);
        assert!((at - 2.0 / l).abs() < 1e-12);
        assert!((bsw_interval(k, l * (1.0 + 1e-6)) - at).abs() < 1e-5);
        assert!((bsw_interval(k, l * (1.0 - 1e-6)) - at).abs() < 1e-5);
        assert!(bsw_interval(0.0, 3.0).is_infinite());
    }
}
