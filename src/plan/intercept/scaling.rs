//! The intercept problem in dimensionless units, shared by the direct and the indirect
//! solvers.
//!
//! Lengths are divided by `L0` (the initial range, at least the distance covered at
//! `v_max` up to the lower bound), times by `T0 = L0 / v_max` and costs by `J0`, with the
//! origin at the pursuer's initial position. Speeds then lie in `[0, 1]`, the scaled
//! turn-rate limit is `ω_max·T0`, and the cost becomes
//! `∫ [c_t + c_d‖p − p_tgt‖² + c_v v² + c_w ω²] dτ`.

use crate::model::{TargetMotion, Vec2};
use crate::plan::Weights;

/// The scaled problem.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scaled {
    pub c_t: f64,
    pub c_d: f64,
    pub c_v: f64,
    pub c_w: f64,
    /// Scaled turn-rate limit `ω_max·T0`.
    pub w_max: f64,
    /// Scaled target motion (origin at the pursuer's initial position).
    pub target: TargetMotion,
    /// Initial heading (rad).
    pub theta0: f64,
    /// Length scale (m).
    pub l0: f64,
    /// Time scale (s).
    pub t0: f64,
    /// Cost scale.
    pub j0: f64,
    /// Pursuer's initial position (m).
    pub origin: Vec2,
}

impl Scaled {
    /// Scales a problem; `l0` must be > 0.
    pub fn new(
        origin: Vec2,
        theta0: f64,
        v_max: f64,
        omega_max: f64,
        target: &TargetMotion,
        w: &Weights,
        l0: f64,
    ) -> Self {
        let t0 = l0 / v_max;
        let raw_t = w.wt * t0;
        let raw_d = w.wd * l0 * l0 * t0;
        let raw_v = w.wv * v_max * v_max * t0;
        let raw_w = w.wv / t0;
        let mut j0 = raw_t + raw_d + raw_v + raw_w;
        if j0.is_nan() || j0 <= 0.0 || !j0.is_finite() {
            j0 = t0.max(1e-300);
        }
        let p = target.position(0.0);
        let st = TargetMotion {
            x: (p.x - origin.x) / l0,
            y: (p.y - origin.y) / l0,
            vx: target.vx / v_max,
            vy: target.vy / v_max,
            turn_rate: target.turn_rate * t0,
        };
        Self {
            c_t: raw_t / j0,
            c_d: raw_d / j0,
            c_v: raw_v / j0,
            c_w: raw_w / j0,
            w_max: omega_max * t0,
            target: st,
            theta0,
            l0,
            t0,
            j0,
            origin,
        }
    }

    /// Scaled target position at scaled time `tau`.
    pub fn tgt(&self, tau: f64) -> Vec2 {
        self.target.position(tau)
    }

    /// Scaled target velocity at scaled time `tau`.
    pub fn tgt_vel(&self, tau: f64) -> Vec2 {
        self.target.velocity(tau)
    }

    /// Scaled target position and velocity at scaled time `tau` (one `sin_cos` for a
    /// turning target; the values of [`tgt`](Self::tgt) and
    /// [`tgt_vel`](Self::tgt_vel)).
    pub fn tgt_pos_vel(&self, tau: f64) -> (Vec2, Vec2) {
        self.target.position_velocity(tau)
    }

    /// Physical position of a scaled point (m).
    pub fn to_world(self, p: Vec2) -> Vec2 {
        self.origin + p * self.l0
    }

    /// Running cost density (scaled).
    pub fn running(&self, p: Vec2, tau: f64, v: f64, w: f64) -> f64 {
        self.c_t
            + self.c_d * (p - self.tgt(tau)).norm_squared()
            + self.c_v * v * v
            + self.c_w * w * w
    }
}
