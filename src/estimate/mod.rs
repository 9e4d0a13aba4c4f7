//! State estimation with wheel slip (chapter 6).
//!
//! - [`slip`]: the slip-augmented kinematics and the first-order slip propagation model
//!   shared by the simulator and the observers.
//! - [`baseline`]: re-anchored wheel odometry and hold-last-fix, the no-filter baselines.
//! - [`ekf`]: the extended Kalman filter on the slip-augmented state
//!   `[x, y, θ, v, ω, s, β, a, b_g, e, ṡ, k_s, k_β]` (slip by the propagation model, as
//!   random walks, as random walks with innovation-adaptive noise, or `inertial`: the
//!   ground velocity integrated from the accelerometer, no slip model).
//! - [`observer`]: [`VehicleObserver`], the contract's observer-update API
//!   (`wire::Observation` in, `wire::Estimate` out) with validation, delayed camera fixes,
//!   a Mahalanobis gate and observability diagnostics. This is what the service keeps per
//!   vehicle.
//! - [`luenberger`]: the linear observer (pole placement of `A − LC` on the discretised
//!   linearised model) and the generic pole-placement routine.
//!
//! Conventions (SI): `v`, `ω` are the *wheel-referenced* speed and turn rate
//! `v = r(ω_R + ω_L)/2`, `ω = r(ω_R − ω_L)/b` (what a controller commands); the ground
//! moves at `v(1 − s)` in the direction `θ + β` and yaws at `ω(1 − s)`.

pub mod baseline;
pub mod ekf;
pub mod luenberger;
pub mod observer;
pub mod slip;

pub use luenberger::{LuenbergerConfig, LuenbergerObserver, ObserverPoles};
pub use observer::{
    AdaptationConfig, NoiseConfig, ObservationLimits, ObserverConfig, ObserverDiagnostics,
    ProcessNoise, SlipEstimation, SpeedReadings, VehicleObserver,
};
pub use slip::SlipModel;

use crate::error::{positive, ValidationError};
use serde::{Deserialize, Serialize};

/// Differential-drive geometry: wheel radius `r` and track width `b` (m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RobotGeometry {
    /// Wheel radius, m (default 0.035).
    pub wheel_radius: f64,
    /// Distance between the wheels' contact points, m (default 0.16).
    pub track_width: f64,
}

impl Default for RobotGeometry {
    fn default() -> Self {
        Self {
            wheel_radius: 0.035,
            track_width: 0.16,
        }
    }
}

impl RobotGeometry {
    /// Checks both lengths are finite and positive.
    ///
    /// # Errors
    /// [`ValidationError`] naming `wheel_radius` or `track_width`.
    pub fn validate(&self) -> Result<(), ValidationError> {
        positive("wheel_radius", self.wheel_radius)?;
        positive("track_width", self.track_width)?;
        Ok(())
    }

    /// Wheel-referenced `(v, ω)` from wheel angular speeds `(ω_L, ω_R)` in rad/s.
    pub fn body_from_wheels(&self, left: f64, right: f64) -> (f64, f64) {
        let r = self.wheel_radius;
        (
            0.5 * r * (right + left),
            r * (right - left) / self.track_width,
        )
    }

    /// Wheel angular speeds `(ω_L, ω_R)` in rad/s for a wheel-referenced `(v, ω)`.
    pub fn wheels_from_body(&self, v: f64, omega: f64) -> (f64, f64) {
        let half = 0.5 * omega * self.track_width;
        (
            (v - half) / self.wheel_radius,
            (v + half) / self.wheel_radius,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wheel_conversion_round_trips() {
        let g = RobotGeometry::default();
        let (l, r) = g.wheels_from_body(0.4, -1.2);
        let (v, w) = g.body_from_wheels(l, r);
        assert!((v - 0.4).abs() < 1e-12 && (w + 1.2).abs() < 1e-12);
        assert!(g.validate().is_ok());
        let bad = RobotGeometry {
            track_width: 0.0,
            ..g
        };
        assert_eq!(bad.validate().unwrap_err().field, "track_width");
    }
}
