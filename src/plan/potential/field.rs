//! The artificial potential field of chapter 2: a quadratic attractive well at the goal
//! plus Khatib repulsive terms around each obstacle's representative circle, with
//! analytic value, gradient and 2×2 Hessian.
//!
//! **Attractive term** `U_a(p) = ½·k_a·‖p − g‖²` (`k_a` = `attractive_gain`, 1/s²·… in
//! "potential units" per m²). It is chosen quadratic everywhere: its level curves are
//! concentric circles round the goal and its Hessian `k_a·I` is positive definite, so
//! Newton-type steps are well defined in open space. (A conic far field, `∝ ‖p − g‖`,
//! has zero radial curvature and would make Newton's Hessian singular far from the goal.)
//!
//! **Repulsive term** for an obstacle with representative centre `c` and radius `R`
//! (body radius + buffer), `r = ‖p − c‖`, `ρ = r − R` the distance to the representative
//! boundary, `ρ₀` = `influence_distance`, `η` = `repulsive_gain`:
//!
//! `φ(ρ) = ½·η·(1/ρ − 1/ρ₀)²` for `ρ_min ≤ ρ < ρ₀`, `0` for `ρ ≥ ρ₀`.
//!
//! It is C¹ at `ρ₀` (value and slope vanish; the radial curvature jumps by `η/ρ₀⁴`).
//! Below `ρ_min = 10⁻³·ρ₀` (and inside the representative circle) it continues as its
//! second-order Taylor polynomial at `ρ_min`, so the field stays finite and C² there and
//! still pushes outwards; the searches never step into a representative circle anyway
//! ([`PotentialField::segment_is_clear`]).
//!
//! With `u = (p − c)/r`: `∇φ = φ'(ρ)·u` and `∇²φ = φ''(ρ)·u uᵀ + φ'(ρ)/r·(I − u uᵀ)`.
//! Since `φ' < 0`, the tangential curvature of each repulsive term is negative: near an
//! obstacle the total Hessian can be indefinite, which is what the Newton search reports.

use crate::model::obstacle::point_segment_distance;
use crate::model::{Obstacle, Vec2};
use nalgebra::Matrix2;

/// A 2×2 matrix (Hessians).
pub type Mat2 = Matrix2<f64>;

/// Default `attractive_gain` `k_a`.
pub const DEFAULT_ATTRACTIVE_GAIN: f64 = 1.0;
/// Default `repulsive_gain` `η`.
pub const DEFAULT_REPULSIVE_GAIN: f64 = 0.1;
/// Default `influence_distance` `ρ₀` (m).
pub const DEFAULT_INFLUENCE_DISTANCE: f64 = 1.0;
/// `ρ_min / ρ₀`: where the Khatib profile hands over to its Taylor continuation.
pub const RHO_MIN_FRACTION: f64 = 1e-3;

/// Gains and range of the field.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldParams {
    /// `k_a` of the attractive well (> 0).
    pub attractive_gain: f64,
    /// `η` of every repulsive term (≥ 0; 0 disables repulsion).
    pub repulsive_gain: f64,
    /// `ρ₀`, distance from the representative boundary beyond which an obstacle has no
    /// effect (m, > 0).
    pub influence_distance: f64,
}

impl Default for FieldParams {
    fn default() -> Self {
        Self {
            attractive_gain: DEFAULT_ATTRACTIVE_GAIN,
            repulsive_gain: DEFAULT_REPULSIVE_GAIN,
            influence_distance: DEFAULT_INFLUENCE_DISTANCE,
        }
    }
}

/// A repulsive source: a representative circle (centre, radius including the buffer).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Repeller {
    pub center: Vec2,
    pub radius: f64,
}

impl Repeller {
    /// The representative circle of `o` at time `t` (s).
    pub fn of(o: &Obstacle, t: f64) -> Self {
        Self {
            center: o.center(t),
            radius: o.representative_radius(),
        }
    }
}

/// Value, gradient and Hessian at one point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldEval {
    pub value: f64,
    pub gradient: Vec2,
    pub hessian: Mat2,
}

/// The potential field over the plane (pure; evaluation never allocates).
#[derive(Debug, Clone, PartialEq)]
pub struct PotentialField {
    goal: Vec2,
    repellers: Vec<Repeller>,
    params: FieldParams,
}

impl PotentialField {
    /// A field with its well at `goal` and the given repulsive sources.
    pub fn new(goal: Vec2, repellers: Vec<Repeller>, params: FieldParams) -> Self {
        Self {
            goal,
            repellers,
            params,
        }
    }

    /// A field round the representative circles of `obstacles` at time `t` (s).
    pub fn from_obstacles(goal: Vec2, obstacles: &[Obstacle], t: f64, params: FieldParams) -> Self {
        Self::new(
            goal,
            obstacles.iter().map(|o| Repeller::of(o, t)).collect(),
            params,
        )
    }

    /// Moves the well to `goal` and the sources to `obstacles` at time `t`, reusing the
    /// allocation (reactive control re-evaluates the field every step).
    pub fn update(&mut self, goal: Vec2, obstacles: &[Obstacle], t: f64) {
        self.goal = goal;
        self.repellers.clear();
        self.repellers
            .extend(obstacles.iter().map(|o| Repeller::of(o, t)));
    }

    /// The goal (bottom of the attractive well).
    pub fn goal(&self) -> Vec2 {
        self.goal
    }

    /// The repulsive sources.
    pub fn repellers(&self) -> &[Repeller] {
        &self.repellers
    }

    /// The gains.
    pub fn params(&self) -> &FieldParams {
        &self.params
    }

    /// `U(p)`.
    pub fn value(&self, p: Vec2) -> f64 {
        self.evaluate(p).value
    }

    /// `∇U(p)`.
    pub fn gradient(&self, p: Vec2) -> Vec2 {
        self.evaluate(p).gradient
    }

    /// `∇²U(p)`.
    pub fn hessian(&self, p: Vec2) -> Mat2 {
        self.evaluate(p).hessian
    }

    /// Value, gradient and Hessian at `p` in one pass.
    pub fn evaluate(&self, p: Vec2) -> FieldEval {
        let k = self.params.attractive_gain;
        let d = p - self.goal;
        let mut value = 0.5 * k * d.norm_squared();
        let mut gradient = d * k;
        let mut hessian = Mat2::identity() * k;
        let eta = self.params.repulsive_gain;
        if eta > 0.0 {
            let rho0 = self.params.influence_distance;
            for rep in &self.repellers {
                let rel = p - rep.center;
                let r = rel.norm();
                let rho = r - rep.radius;
                if rho >= rho0 {
                    continue;
                }
                let (phi, d1, d2) = profile(rho, eta, rho0);
                value += phi;
                if r > 1e-12 {
                    let u = rel / r;
                    gradient += u * d1;
                    let uut = u * u.transpose();
                    hessian += uut * d2 + (Mat2::identity() - uut) * (d1 / r);
                } else {
                    // At the very centre the direction is undefined: only the radial
                    // curvature is kept (isotropic), the gradient vanishes.
                    hessian += Mat2::identity() * d2;
                }
            }
        }
        FieldEval {
            value,
            gradient,
            hessian,
        }
    }

    /// Smallest signed distance from `p` to a representative boundary (m; +∞ without
    /// obstacles).
    pub fn representative_clearance(&self, p: Vec2) -> f64 {
        self.repellers
            .iter()
            .map(|r| (p - r.center).norm() - r.radius)
            .fold(f64::INFINITY, f64::min)
    }

    /// Whether the straight step `a → b` keeps out of every representative circle: it
    /// never comes closer to a centre than the circle's radius, or, when `a` is already
    /// inside a circle, than `a` itself (so a search started inside can only move out).
    pub fn segment_is_clear(&self, a: Vec2, b: Vec2) -> bool {
        self.repellers.iter().all(|rep| {
            let need = rep.radius.min((a - rep.center).norm());
            point_segment_distance(rep.center, a, b) >= need - 1e-12
        })
    }
}

/// The radial profile `(φ, φ', φ'')` at `ρ` for `ρ < ρ₀`, with the Taylor continuation
/// below `ρ_min`.
fn profile(rho: f64, eta: f64, rho0: f64) -> (f64, f64, f64) {
    let khatib = |x: f64| {
        let s = 1.0 / x - 1.0 / rho0;
        (
            0.5 * eta * s * s,
            -eta * s / (x * x),
            eta * (3.0 / x - 2.0 / rho0) / (x * x * x),
        )
    };
    let rho_min = RHO_MIN_FRACTION * rho0;
    if rho >= rho_min {
        khatib(rho)
    } else {
        let (f, d1, d2) = khatib(rho_min);
        let h = rho - rho_min;
        (f + d1 * h + 0.5 * d2 * h * h, d1 + d2 * h, d2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field() -> PotentialField {
        PotentialField::new(
            Vec2::new(4.0, 1.0),
            vec![
                Repeller {
                    center: Vec2::new(2.0, 0.5),
                    radius: 0.5,
                },
                Repeller {
                    center: Vec2::new(2.5, 1.8),
                    radius: 0.3,
                },
            ],
            FieldParams::default(),
        )
    }

    #[test]
    fn profile_is_c1_at_influence_edge_and_c2_at_handover() {
        let (f, d1, _) = profile(1.0 - 1e-9, 0.1, 1.0);
        assert!(f.abs() < 1e-15 && d1.abs() < 1e-9);
        let rm = RHO_MIN_FRACTION;
        let a = profile(rm + 1e-12, 0.1, 1.0);
        let b = profile(rm - 1e-12, 0.1, 1.0);
        assert!(((a.0 - b.0) / a.0).abs() < 1e-7);
        assert!(((a.1 - b.1) / a.1).abs() < 1e-6);
        assert!(((a.2 - b.2) / a.2).abs() < 1e-6);
    }

    #[test]
    fn derivatives_match_finite_differences() {
        let f = field();
        let h = 1e-6;
        for &(x, y) in &[(1.2, 0.4), (2.2, 1.3), (2.9, 0.6), (0.0, 0.0), (2.5, 2.3)] {
            let p = Vec2::new(x, y);
            let e = f.evaluate(p);
            for i in 0..2 {
                let mut dp = Vec2::zeros();
                dp[i] = h;
                let fd = (f.value(p + dp) - f.value(p - dp)) / (2.0 * h);
                assert!(
                    (fd - e.gradient[i]).abs() < 1e-5 * (1.0 + fd.abs()),
                    "{p:?}"
                );
                let gd = (f.gradient(p + dp) - f.gradient(p - dp)) / (2.0 * h);
                for j in 0..2 {
                    assert!(
                        (gd[j] - e.hessian[(j, i)]).abs() < 1e-4 * (1.0 + gd[j].abs()),
                        "{p:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn segment_clearance() {
        let f = field();
        assert!(!f.segment_is_clear(Vec2::new(0.0, 0.5), Vec2::new(4.0, 0.5)));
        assert!(f.segment_is_clear(Vec2::new(0.0, -0.5), Vec2::new(4.0, -0.5)));
        // From inside, moving outwards is allowed, deeper is not.
        assert!(f.segment_is_clear(Vec2::new(2.0, 0.2), Vec2::new(2.0, 0.1)));
        assert!(!f.segment_is_clear(Vec2::new(2.0, 0.2), Vec2::new(2.0, 0.3)));
    }
}
