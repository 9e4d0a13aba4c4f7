//! Unicycle kinematics `ẋ = v cosθ, ẏ = v sinθ, θ̇ = ω`.
//!
//! [`exact_step`] integrates constant controls exactly (arcs of a circle, or a straight
//! segment when ω ≈ 0); [`rk4_step`] integrates any state derivative with classical RK4
//! (used for slip-augmented models).

use super::State;

/// Below this |ω·dt| the arc formula switches to its Taylor form.
const ARC_EPS: f64 = 1e-9;

/// Advances `s` by `dt` seconds under constant `(v, omega)`, exactly. The returned state
/// carries `v`, `omega` as its speed and turn rate.
pub fn exact_step(s: &State, v: f64, omega: f64, dt: f64) -> State {
    let th = s.theta;
    let dth = omega * dt;
    let (dx, dy) = if dth.abs() < ARC_EPS {
        // second-order Taylor of the arc
        let (sn, cs) = th.sin_cos();
        (
            v * dt * (cs - 0.5 * dth * sn),
            v * dt * (sn + 0.5 * dth * cs),
        )
    } else {
        let r = v / omega;
        (
            r * ((th + dth).sin() - th.sin()),
            r * (th.cos() - (th + dth).cos()),
        )
    };
    State {
        x: s.x + dx,
        y: s.y + dy,
        theta: th + dth,
        v,
        omega,
    }
}

/// One classical Runge–Kutta step of `ẏ = f(t, y)` for an `N`-vector state.
pub fn rk4_step<const N: usize>(
    f: impl Fn(f64, &[f64; N]) -> [f64; N],
    t: f64,
    y: &[f64; N],
    dt: f64,
) -> [f64; N] {
    let k1 = f(t, y);
    rk4_step_from(f, t, y, dt, &k1)
}

/// [`rk4_step`] with its first stage `k1 = f(t, y)` given (a caller that evaluates it
/// with what it already knows of `y`): the same arithmetic, so the same result.
pub fn rk4_step_from<const N: usize>(
    f: impl Fn(f64, &[f64; N]) -> [f64; N],
    t: f64,
    y: &[f64; N],
    dt: f64,
    k1: &[f64; N],
) -> [f64; N] {
    let add = |a: &[f64; N], b: &[f64; N], h: f64| {
        let mut r = *a;
        for i in 0..N {
            r[i] += h * b[i];
        }
        r
    };
    let k2 = f(t + 0.5 * dt, &add(y, k1, 0.5 * dt));
    let k3 = f(t + 0.5 * dt, &add(y, &k2, 0.5 * dt));
    let k4 = f(t + dt, &add(y, &k3, dt));
    let mut r = *y;
    for i in 0..N {
        r[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    r
}

/// The unicycle right-hand side for `[x, y, θ]` under constant `(v, ω)`.
pub fn unicycle_rhs(v: f64, omega: f64) -> impl Fn(f64, &[f64; 3]) -> [f64; 3] {
    move |_t, s| [v * s[2].cos(), v * s[2].sin(), omega]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_matches_rk4() {
        let s = State::at_rest(0.3, -0.2, 0.4);
        for &(v, w) in &[(1.0, 0.0), (0.7, 1.3), (0.5, -2.0), (0.2, 1e-12)] {
            let e = exact_step(&s, v, w, 0.8);
            let mut y = [s.x, s.y, s.theta];
            for _ in 0..800 {
                y = rk4_step(unicycle_rhs(v, w), 0.0, &y, 0.001);
            }
            assert!((e.x - y[0]).abs() < 1e-9 && (e.y - y[1]).abs() < 1e-9);
            assert!((e.theta - y[2]).abs() < 1e-12);
        }
    }

    #[test]
    fn full_circle_returns() {
        let s = State::at_rest(1.0, 2.0, 0.0);
        let w = 1.0;
        let e = exact_step(&s, 0.5, w, std::f64::consts::TAU / w);
        assert!((e.x - 1.0).abs() < 1e-12 && (e.y - 2.0).abs() < 1e-12);
    }
}
