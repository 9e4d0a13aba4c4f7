//! Core models: the pursuer's state and limits, target motion, obstacles and their
//! representative circles, unicycle integration and trajectories.
//!
//! Everything here is pure (no IO, no clock): time is always an argument. Units are SI
//! (metres, seconds, radians), world frame, θ counter-clockwise from +x.
//!
//! - [`state`]: [`State`], [`Limits`].
//! - [`target`]: [`TargetMotion`] (constant velocity or constant turn, exact).
//! - [`obstacle`]: [`Obstacle`] (circle or polygon, optionally moving) and its
//!   representative circle; signed distances to the true boundary.
//! - [`unicycle`]: exact-arc and RK4 integration of the unicycle.
//! - [`trajectory`]: [`TrajectoryPoint`] and zero-order-hold rollouts.

pub mod obstacle;
pub mod state;
pub mod target;
pub mod trajectory;
pub mod unicycle;

pub use obstacle::{Obstacle, Shape, DEFAULT_BUFFER};
pub use state::{Limits, State};
pub use target::TargetMotion;
pub use trajectory::{SegmentMode, TrajectoryPoint};

/// A 2-D point or vector (metres, or metres per second).
pub type Vec2 = nalgebra::Vector2<f64>;

/// Wraps an angle into (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut r = (a + std::f64::consts::PI).rem_euclid(two_pi) - std::f64::consts::PI;
    if r <= -std::f64::consts::PI {
        r += two_pi;
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn wrap_angle_range() {
        for k in -20..20 {
            let a = k as f64 * 0.7;
            let w = wrap_angle(a);
            assert!(w > -std::f64::consts::PI - 1e-12 && w <= std::f64::consts::PI + 1e-12);
            assert!(
                ((a - w) / std::f64::consts::TAU).fract().abs() < 1e-9
                    || ((a - w) / std::f64::consts::TAU).fract().abs() > 1.0 - 1e-9
            );
        }
    }
}
