//! The pursuer's state and its actuation limits.

use super::Vec2;
use crate::error::{
    bounded, in_range, non_negative, ValidationError, MAX_ACCELERATION, MAX_ANGLE, MAX_COORDINATE,
    MAX_RATE, MAX_SPEED, MIN_LIMIT,
};
use serde::{Deserialize, Serialize};

/// Unicycle state: position (m), heading θ (rad, CCW from +x), forward speed `v` (m/s)
/// and turn rate `omega` (rad/s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default, utoipa::ToSchema)]
#[serde(remote = "Self")]
pub struct State {
    #[schema(minimum = -1e6, maximum = 1e6)]
    pub x: f64,
    #[schema(minimum = -1e6, maximum = 1e6)]
    pub y: f64,
    #[schema(minimum = -1e6, maximum = 1e6)]
    pub theta: f64,
    #[serde(default)]
    #[schema(minimum = -1e3, maximum = 1e3)]
    pub v: f64,
    #[serde(default)]
    #[schema(minimum = -1e3, maximum = 1e3)]
    pub omega: f64,
}
crate::wire::map_only::map_only!(State, "a State object");

impl State {
    /// A state at rest.
    pub fn at_rest(x: f64, y: f64, theta: f64) -> Self {
        Self {
            x,
            y,
            theta,
            v: 0.0,
            omega: 0.0,
        }
    }

    /// The position as a vector.
    pub fn position(&self) -> Vec2 {
        Vec2::new(self.x, self.y)
    }

    /// The velocity vector `v·(cosθ, sinθ)`.
    pub fn velocity(&self) -> Vec2 {
        Vec2::new(self.v * self.theta.cos(), self.v * self.theta.sin())
    }

    /// Checks every component is finite and in range: `|x|, |y| ≤`
    /// [`MAX_COORDINATE`], `|θ| ≤` [`MAX_ANGLE`], `|v| ≤` [`MAX_SPEED`], `|ω| ≤`
    /// [`MAX_RATE`].
    ///
    /// # Errors
    /// [`ValidationError`] naming the first offending component.
    pub fn validate(&self) -> Result<(), ValidationError> {
        bounded("x", self.x, MAX_COORDINATE)?;
        bounded("y", self.y, MAX_COORDINATE)?;
        bounded("theta", self.theta, MAX_ANGLE)?;
        bounded("v", self.v, MAX_SPEED)?;
        bounded("omega", self.omega, MAX_RATE)?;
        Ok(())
    }
}

/// Actuation limits: `0 ≤ v ≤ v_max` (m/s), `|ω| ≤ omega_max` (rad/s), optional
/// `|v̇| ≤ a_max` (m/s²) and `|ω̇| ≤ alpha_max` (rad/s²).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(remote = "Self")]
pub struct Limits {
    #[schema(minimum = 1e-6, maximum = 1e3)]
    pub v_max: f64,
    #[schema(minimum = 1e-6, maximum = 1e3)]
    pub omega_max: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1e-6, maximum = 1e4)]
    pub a_max: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1e-6, maximum = 1e4)]
    pub alpha_max: Option<f64>,
}
crate::wire::map_only::map_only!(Limits, "a Limits object");

impl Default for Limits {
    fn default() -> Self {
        Self {
            v_max: 1.0,
            omega_max: 2.0,
            a_max: None,
            alpha_max: None,
        }
    }
}

impl Limits {
    /// Speed and turn-rate limits (m/s, rad/s) without rate limits.
    pub fn new(v_max: f64, omega_max: f64) -> Self {
        Self {
            v_max,
            omega_max,
            a_max: None,
            alpha_max: None,
        }
    }

    /// Checks the limits are finite, positive and in range: `v_max` in
    /// [[`MIN_LIMIT`], [`MAX_SPEED`]], `omega_max` in [[`MIN_LIMIT`], [`MAX_RATE`]],
    /// `a_max` and `alpha_max` in [[`MIN_LIMIT`], [`MAX_ACCELERATION`]].
    ///
    /// # Errors
    /// [`ValidationError`] naming the offending limit.
    pub fn validate(&self) -> Result<(), ValidationError> {
        in_range("v_max", self.v_max, MIN_LIMIT, MAX_SPEED)?;
        in_range("omega_max", self.omega_max, MIN_LIMIT, MAX_RATE)?;
        if let Some(a) = self.a_max {
            in_range("a_max", a, MIN_LIMIT, MAX_ACCELERATION)?;
        }
        if let Some(a) = self.alpha_max {
            in_range("alpha_max", a, MIN_LIMIT, MAX_ACCELERATION)?;
        }
        Ok(())
    }

    /// Clamps a control to `v ∈ [0, v_max]`, `ω ∈ [−ω_max, ω_max]`. NaN becomes 0.
    pub fn clamp(&self, v: f64, omega: f64) -> (f64, f64) {
        let v = if v.is_nan() {
            0.0
        } else {
            v.clamp(0.0, self.v_max)
        };
        let w = if omega.is_nan() {
            0.0
        } else {
            omega.clamp(-self.omega_max, self.omega_max)
        };
        (v, w)
    }

    /// Clamps a control and, when `a_max` / `alpha_max` are set, also limits its change
    /// from `(v_prev, omega_prev)` over `dt` seconds.
    pub fn clamp_with_rates(
        &self,
        v: f64,
        omega: f64,
        v_prev: f64,
        omega_prev: f64,
        dt: f64,
    ) -> (f64, f64) {
        let (mut v, mut w) = self.clamp(v, omega);
        if let Some(a) = self.a_max {
            v = v
                .clamp(v_prev - a * dt, v_prev + a * dt)
                .clamp(0.0, self.v_max);
        }
        if let Some(al) = self.alpha_max {
            w = w
                .clamp(omega_prev - al * dt, omega_prev + al * dt)
                .clamp(-self.omega_max, self.omega_max);
        }
        (v, w)
    }

    /// Whether `(v, ω)` respects the magnitude limits within `tol`.
    pub fn admits(&self, v: f64, omega: f64, tol: f64) -> bool {
        v >= -tol && v <= self.v_max + tol && omega.abs() <= self.omega_max + tol
    }
}

/// Checks a non-negative optional weight or parameter.
///
/// # Errors
/// [`ValidationError`] when present and negative or non-finite.
pub fn optional_non_negative(field: &str, v: Option<f64>) -> Result<(), ValidationError> {
    if let Some(v) = v {
        non_negative(field, v)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_reject_non_positive() {
        let l = Limits {
            v_max: -1.0,
            ..Limits::default()
        };
        assert_eq!(l.validate().unwrap_err().field, "v_max");
        let l = Limits {
            omega_max: f64::NAN,
            ..Limits::default()
        };
        assert_eq!(l.validate().unwrap_err().field, "omega_max");
    }

    #[test]
    fn degenerate_and_huge_numbers_are_out_of_range() {
        for (l, field) in [
            (Limits::new(5e-324, 1.0), "v_max"),
            (Limits::new(4e307, 1.0), "v_max"),
            (Limits::new(1.0, 1e-9), "omega_max"),
        ] {
            assert_eq!(l.validate().unwrap_err().field, field);
        }
        assert!(Limits::new(1e-6, 1e3).validate().is_ok());
        let mut s = State::at_rest(0.0, 3.3e222, 0.0);
        assert_eq!(s.validate().unwrap_err().field, "y");
        s.y = 1e6;
        s.theta = 1.2e189;
        assert_eq!(s.validate().unwrap_err().field, "theta");
        s.theta = -3.0;
        s.v = 2e3;
        assert_eq!(s.validate().unwrap_err().field, "v");
    }

    #[test]
    fn clamp_handles_nan() {
        let l = Limits::default();
        assert_eq!(l.clamp(f64::NAN, f64::NAN), (0.0, 0.0));
        assert_eq!(l.clamp(5.0, -9.0), (1.0, -2.0));
    }
}
