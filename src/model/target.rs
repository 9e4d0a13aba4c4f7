//! Target motion: constant velocity, or constant speed with a constant turn rate.
//!
//! Both are integrated in closed form, so `position(t)` is exact for any `t`.

use super::Vec2;
use crate::error::{bounded, ValidationError, MAX_COORDINATE, MAX_RATE, MAX_SPEED};
use serde::{Deserialize, Serialize};

/// The target's motion from `t = 0`: initial position `(x, y)` (m), initial velocity
/// `(vx, vy)` (m/s), and `turn_rate` (rad/s, CCW positive) by which the velocity vector
/// rotates (0 = straight line).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[schema(as = Target)]
#[serde(remote = "Self")]
pub struct TargetMotion {
    #[schema(minimum = -1e6, maximum = 1e6)]
    pub x: f64,
    #[schema(minimum = -1e6, maximum = 1e6)]
    pub y: f64,
    #[schema(minimum = -1e3, maximum = 1e3)]
    pub vx: f64,
    #[schema(minimum = -1e3, maximum = 1e3)]
    pub vy: f64,
    #[serde(default)]
    #[schema(minimum = -1e3, maximum = 1e3)]
    pub turn_rate: f64,
}
crate::wire::map_only::map_only!(TargetMotion, "a Target object");

const TURN_EPS: f64 = 1e-9;

impl TargetMotion {
    /// A stationary target at `(x, y)`.
    pub fn stationary(x: f64, y: f64) -> Self {
        Self {
            x,
            y,
            vx: 0.0,
            vy: 0.0,
            turn_rate: 0.0,
        }
    }

    /// A target moving in a straight line.
    pub fn constant_velocity(x: f64, y: f64, vx: f64, vy: f64) -> Self {
        Self {
            x,
            y,
            vx,
            vy,
            turn_rate: 0.0,
        }
    }

    /// Checks every component is finite and in range (`|x|, |y| ≤`
    /// [`MAX_COORDINATE`], `|vx|, |vy| ≤` [`MAX_SPEED`], `|turn_rate| ≤` [`MAX_RATE`]).
    ///
    /// # Errors
    /// [`ValidationError`] naming the first offending component.
    pub fn validate(&self) -> Result<(), ValidationError> {
        bounded("x", self.x, MAX_COORDINATE)?;
        bounded("y", self.y, MAX_COORDINATE)?;
        bounded("vx", self.vx, MAX_SPEED)?;
        bounded("vy", self.vy, MAX_SPEED)?;
        bounded("turn_rate", self.turn_rate, MAX_RATE)?;
        Ok(())
    }

    /// The speed (constant), m/s.
    pub fn speed(&self) -> f64 {
        self.vx.hypot(self.vy)
    }

    /// Position at time `t` (s).
    pub fn position(&self, t: f64) -> Vec2 {
        let w = self.turn_rate;
        if w.abs() < TURN_EPS {
            Vec2::new(self.x + self.vx * t, self.y + self.vy * t)
        } else {
            self.turned_position((w * t).sin_cos())
        }
    }

    /// Velocity at time `t` (s).
    pub fn velocity(&self, t: f64) -> Vec2 {
        if self.turn_rate == 0.0 {
            // A straight target (the rotation below by 0 gives the same, at the cost of
            // a `sin_cos` on every evaluation of the shooting's right-hand sides).
            return Vec2::new(self.vx, self.vy);
        }
        self.turned_velocity((self.turn_rate * t).sin_cos())
    }

    /// [`position`](Self::position) and [`velocity`](Self::velocity) at time `t` (s)
    /// together, with one `sin_cos` of the turn angle for both (the same values, to
    /// the bit, as the two calls).
    pub fn position_velocity(&self, t: f64) -> (Vec2, Vec2) {
        let w = self.turn_rate;
        if w.abs() < TURN_EPS {
            return (self.position(t), self.velocity(t));
        }
        let sc = (w * t).sin_cos();
        (self.turned_position(sc), self.turned_velocity(sc))
    }

    /// Position of a turning target whose turn angle `ω·t` has sine and cosine `(s, c)`:
    /// `∫₀ᵗ R(ωτ) v0 dτ = (1/ω) [[s, −(1−c)], [1−c, s]] v0`.
    fn turned_position(&self, (s, c): (f64, f64)) -> Vec2 {
        let w = self.turn_rate;
        let a = s / w;
        let b = (1.0 - c) / w;
        Vec2::new(
            self.x + a * self.vx - b * self.vy,
            self.y + b * self.vx + a * self.vy,
        )
    }

    /// Velocity `R(ωt) v0` of a turning target, given `(sin ωt, cos ωt)`.
    fn turned_velocity(&self, (s, c): (f64, f64)) -> Vec2 {
        Vec2::new(c * self.vx - s * self.vy, s * self.vx + c * self.vy)
    }

    /// Acceleration at time `t` (s): `turn_rate × velocity`.
    pub fn acceleration(&self, t: f64) -> Vec2 {
        let v = self.velocity(t);
        Vec2::new(-self.turn_rate * v.y, self.turn_rate * v.x)
    }

    /// The same motion re-based so that its `t = 0` is this motion's time `t0`.
    pub fn shifted(&self, t0: f64) -> Self {
        let p = self.position(t0);
        let v = self.velocity(t0);
        Self {
            x: p.x,
            y: p.y,
            vx: v.x,
            vy: v.y,
            turn_rate: self.turn_rate,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turning_target_matches_numeric_integration() {
        let m = TargetMotion {
            x: 1.0,
            y: -2.0,
            vx: 0.3,
            vy: 0.4,
            turn_rate: 0.7,
        };
        let n = 20_000;
        let dt = 3.0 / n as f64;
        let mut p = Vec2::new(m.x, m.y);
        for i in 0..n {
            let t = (i as f64 + 0.5) * dt;
            p += m.velocity(t) * dt;
        }
        assert!((p - m.position(3.0)).norm() < 1e-6);
        assert!((m.velocity(2.0).norm() - 0.5).abs() < 1e-12);
    }

    #[test]
    fn position_velocity_is_both_calls_to_the_bit() {
        for turn_rate in [0.0, 1e-12, -0.4, 2.5] {
            let m = TargetMotion {
                x: 1.0,
                y: -2.0,
                vx: 0.3,
                vy: 0.4,
                turn_rate,
            };
            for t in [0.0, 0.37, 5.0, 123.4] {
                let (p, v) = m.position_velocity(t);
                let (p1, v1) = (m.position(t), m.velocity(t));
                for (a, b) in [(p.x, p1.x), (p.y, p1.y), (v.x, v1.x), (v.y, v1.y)] {
                    assert_eq!(a.to_bits(), b.to_bits(), "turn rate {turn_rate}, t {t}");
                }
            }
        }
    }

    #[test]
    fn shifted_is_consistent() {
        let m = TargetMotion {
            x: 0.0,
            y: 0.0,
            vx: 1.0,
            vy: 0.0,
            turn_rate: -0.4,
        };
        let s = m.shifted(1.5);
        assert!((s.position(2.0) - m.position(3.5)).norm() < 1e-12);
    }
}
