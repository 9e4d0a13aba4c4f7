//! The vehicle side: tracking the latest plan at control rate on a (simulated or real)
//! robot, publishing observations over Zenoh, and stopping safely when the plan is
//! stale, stopped, invalid or missing.
//!
//! - [`watchdog`]: the failsafe state machine ([`Watchdog`]) and the brake ramp.
//! - [`autopilot`]: [`Autopilot`]: watchdog + [`crate::control::TrackingController`] +
//!   brake, stepped with time passed in.
//! - [`estimator`]: the vehicle's own fast pose estimate ([`DeadReckoning`]: wheel
//!   odometry between camera fixes).
//! - [`robot`]: the [`Robot`] trait and [`SimulatedRobot`] on [`crate::sim::SimRobot`].
//! - [`camera`]: the overhead camera's ground-plane transform and marker fixes.
//! - [`link`]: the Zenoh side ([`link::run`]): liveliness token, observations out, plans
//!   in, real-time or lockstep pacing.
//!
//! Everything but [`link`] is pure.

pub mod autopilot;
pub mod camera;
pub mod estimator;
pub mod link;
pub mod robot;
pub mod watchdog;

pub use autopilot::{Autopilot, AutopilotConfig, Command};
pub use estimator::{DeadReckoning, DeadReckoningConfig, LocalEstimator};
pub use link::{LinkOptions, LinkStats, Pacing, Tick, Vehicle};
pub use robot::{Robot, SimulatedRobot};
pub use watchdog::{Accepted, Brake, BrakeReason, Decision, Watchdog, WatchdogConfig};
