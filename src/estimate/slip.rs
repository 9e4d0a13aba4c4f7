//! Wheel-slip kinematics and the first-order slip propagation model.
//!
//! **Kinematics.** With the wheel-referenced speed `v = r(ω_R + ω_L)/2` and turn rate
//! `ω = r(ω_R − ω_L)/b`, the slip ratio `s` (longitudinal: ground speed = wheel surface
//! speed · (1 − s); `s > 0` the wheels spin faster than the ground moves, `s < 0` they
//! skid) and the slip angle `β` (between the heading and the ground velocity, positive
//! counter-clockwise):
//!
//! ```text
//! ẋ = v(1 − s) cos(θ + β),   ẏ = v(1 − s) sin(θ + β),   θ̇ = ω(1 − s)
//! ```
//!
//! (both wheels slip by the same ratio, so the yaw rate is reduced like the speed).
//!
//! **Slip propagation.** `s` and `β` relax to steady values with first-order lags,
//!
//! ```text
//! ṡ = (s_ss − s)/τ_s,          s_ss = s_max · tanh((c_a·v̇/g + c_v·|v|)/s_max)
//! β̇ = (β_ss − β)/τ_β,          β_ss = β_max · tanh((c_β·(a_y/g)·(1 − |a_y|/a_os))/β_max)
//! ```
//!
//! with `v̇` the wheel (traction) acceleration, `a_y = v(1 − s)·ω(1 − s)` the lateral
//! (centripetal) acceleration. Traction demand and surface losses raise the slip ratio;
//! the slip angle follows the lateral acceleration with the sign of the turn while
//! `|a_y| < a_os` (the understeer side) and changes sign beyond `a_os` (oversteer: the
//! body's velocity swings to the outside of the turn). The model is phenomenological and
//! calibrated for forward driving; its parameters are in [`SlipModel`]. A discrete-time
//! linearisation of it lets the observers predict the next attainable state.

use crate::error::{non_negative, positive, ValidationError};
use serde::{Deserialize, Serialize};

/// Standard gravity, m/s².
pub const GRAVITY: f64 = 9.81;

/// Smoothing speed of `|v|` near zero, m/s (keeps the model differentiable).
const SPEED_SMOOTHING: f64 = 0.02;

/// Parameters of the slip propagation model (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SlipModel {
    /// Relaxation time constant of the slip ratio `τ_s`, s.
    pub tau_ratio: f64,
    /// Relaxation time constant of the slip angle `τ_β`, s.
    pub tau_angle: f64,
    /// `c_a`: steady slip ratio per g of wheel acceleration.
    pub ratio_per_accel: f64,
    /// `c_v`: steady slip ratio per m/s of wheel speed (surface losses).
    pub ratio_per_speed: f64,
    /// `c_β`: steady slip angle per g of lateral acceleration on the understeer side, rad.
    pub angle_per_lateral_accel: f64,
    /// `a_os`: lateral acceleration at which the steady slip angle changes sign, m/s².
    pub oversteer_lateral_accel: f64,
    /// `s_max`: saturation of the steady slip ratio.
    pub max_ratio: f64,
    /// `β_max`: saturation of the steady slip angle, rad.
    pub max_angle: f64,
}

impl Default for SlipModel {
    /// A dry indoor floor: a few per cent of slip at 1 m/s, a few degrees in turns.
    fn default() -> Self {
        Self {
            tau_ratio: 0.25,
            tau_angle: 0.3,
            ratio_per_accel: 0.5,
            ratio_per_speed: 0.04,
            angle_per_lateral_accel: 0.6,
            oversteer_lateral_accel: 1.0,
            max_ratio: 0.6,
            max_angle: 0.5,
        }
    }
}

impl SlipModel {
    /// A slippery surface (polished floor, loose ground): three times the slip.
    pub fn slippery() -> Self {
        Self {
            ratio_per_accel: 1.2,
            ratio_per_speed: 0.15,
            angle_per_lateral_accel: 1.5,
            oversteer_lateral_accel: 0.8,
            ..Self::default()
        }
    }

    /// Checks the parameters.
    ///
    /// # Errors
    /// [`ValidationError`] naming the offending parameter.
    pub fn validate(&self) -> Result<(), ValidationError> {
        positive("tau_ratio", self.tau_ratio)?;
        positive("tau_angle", self.tau_angle)?;
        non_negative("ratio_per_accel", self.ratio_per_accel)?;
        non_negative("ratio_per_speed", self.ratio_per_speed)?;
        crate::error::finite("angle_per_lateral_accel", self.angle_per_lateral_accel)?;
        positive("oversteer_lateral_accel", self.oversteer_lateral_accel)?;
        crate::error::in_range("max_ratio", self.max_ratio, 1e-6, 0.95)?;
        crate::error::in_range("max_angle", self.max_angle, 1e-6, 1.5)?;
        Ok(())
    }

    /// Steady slip ratio for wheel speed `v` (m/s) and wheel acceleration `accel` (m/s²).
    pub fn steady_ratio(&self, v: f64, accel: f64) -> f64 {
        let speed = (v * v + SPEED_SMOOTHING * SPEED_SMOOTHING).sqrt() - SPEED_SMOOTHING;
        let raw = self.ratio_per_accel * accel / GRAVITY + self.ratio_per_speed * speed;
        self.max_ratio * (raw / self.max_ratio).tanh()
    }

    /// Steady slip angle (rad) for the lateral acceleration `lateral` (m/s²).
    pub fn steady_angle(&self, lateral: f64) -> f64 {
        let raw = self.angle_per_lateral_accel
            * (lateral / GRAVITY)
            * (1.0 - lateral.abs() / self.oversteer_lateral_accel);
        self.max_angle * (raw / self.max_angle).tanh()
    }

    /// `(ṡ, β̇)` for wheel speed `v`, wheel acceleration `accel`, wheel turn rate
    /// `omega` and the current slip `(s, beta)`.
    pub fn slip_rate(&self, v: f64, accel: f64, omega: f64, s: f64, beta: f64) -> (f64, f64) {
        let lateral = lateral_acceleration(v, omega, s);
        (
            (self.steady_ratio(v, accel) - s) / self.tau_ratio,
            (self.steady_angle(lateral) - beta) / self.tau_angle,
        )
    }
}

/// Ground speed `v(1 − s)`, m/s.
pub fn ground_speed(v: f64, s: f64) -> f64 {
    v * (1.0 - s)
}

/// Lateral (centripetal) acceleration `v(1 − s)·ω(1 − s)`, m/s².
pub fn lateral_acceleration(v: f64, omega: f64, s: f64) -> f64 {
    v * omega * (1.0 - s) * (1.0 - s)
}

/// `[ẋ, ẏ, θ̇]` of the slip-augmented kinematics.
pub fn pose_rate(theta: f64, v: f64, omega: f64, s: f64, beta: f64) -> [f64; 3] {
    let u = ground_speed(v, s);
    let (sn, cs) = (theta + beta).sin_cos();
    [u * cs, u * sn, omega * (1.0 - s)]
}

/// Specific force in the body frame `(a_x forward, a_y left)` (m/s², what a planar
/// accelerometer at the centre reads), given the wheel speed and acceleration, the turn
/// rate, the slip and its rates.
///
/// With the body-frame ground velocity `V = u(cos β, sin β)`, `u = v(1 − s)`,
/// `u̇ = v̇(1 − s) − v ṡ` and the yaw rate `r = ω(1 − s)`: `a = V̇ + r × V`.
#[allow(clippy::too_many_arguments)]
pub fn body_acceleration(
    v: f64,
    accel: f64,
    omega: f64,
    s: f64,
    beta: f64,
    s_rate: f64,
    beta_rate: f64,
) -> (f64, f64) {
    let u = ground_speed(v, s);
    let u_rate = accel * (1.0 - s) - v * s_rate;
    let yaw = omega * (1.0 - s);
    let (sn, cs) = beta.sin_cos();
    (
        u_rate * cs - u * sn * (beta_rate + yaw),
        u_rate * sn + u * cs * (beta_rate + yaw),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_slip_reduces_to_unicycle() {
        let r = pose_rate(0.3, 0.8, 1.1, 0.0, 0.0);
        assert!((r[0] - 0.8 * 0.3f64.cos()).abs() < 1e-15);
        assert!((r[1] - 0.8 * 0.3f64.sin()).abs() < 1e-15);
        assert_eq!(r[2], 1.1);
        // straight, constant speed: no acceleration; turning: centripetal v·ω
        assert_eq!(
            body_acceleration(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            (0.0, 0.0)
        );
        let (ax, ay) = body_acceleration(0.5, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0);
        assert!(ax.abs() < 1e-15 && (ay - 1.0).abs() < 1e-15);
    }

    #[test]
    fn slip_ratio_grows_with_traction_and_speed() {
        let m = SlipModel::default();
        assert!(m.steady_ratio(0.0, 0.0).abs() < 1e-12);
        assert!(m.steady_ratio(1.0, 0.0) > 0.0);
        assert!(m.steady_ratio(1.0, 1.0) > m.steady_ratio(1.0, 0.0));
        assert!(m.steady_ratio(1.0, -3.0) < 0.0, "braking skids");
        assert!(m.steady_ratio(1.0, 1e3) <= m.max_ratio);
    }

    #[test]
    fn slip_angle_changes_sign_past_oversteer_threshold() {
        let m = SlipModel::default();
        let a_os = m.oversteer_lateral_accel;
        assert!(m.steady_angle(0.5 * a_os) > 0.0);
        assert!(m.steady_angle(1.5 * a_os) < 0.0);
        assert!(m.steady_angle(-0.5 * a_os) < 0.0);
        assert!(m.steady_angle(-1.5 * a_os) > 0.0);
        assert!(m.steady_angle(a_os).abs() < 1e-12);
    }

    #[test]
    fn relaxation_is_first_order() {
        let m = SlipModel::default();
        let (sd, bd) = m.slip_rate(0.0, 0.0, 0.0, 0.1, -0.2);
        assert!((sd + 0.1 / m.tau_ratio).abs() < 1e-12);
        assert!((bd - 0.2 / m.tau_angle).abs() < 1e-12);
        assert!(SlipModel::slippery().validate().is_ok());
        let bad = SlipModel {
            tau_ratio: 0.0,
            ..m
        };
        assert_eq!(bad.validate().unwrap_err().field, "tau_ratio");
    }
}
