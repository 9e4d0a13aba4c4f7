//! Guidance baselines (chapter 3): pure pursuit, PPN and TPN in closed loop.
//!
//! (Work in progress: the API is stable.)

use super::{PlanOutcome, Scene};
use crate::error::ValidationError;
use crate::model::{Limits, State, TargetMotion, TrajectoryPoint};

/// The guidance laws.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Law {
    PurePursuit,
    Ppn,
    Tpn,
}

/// A closed-loop guidance run.
#[derive(Debug, Clone, PartialEq)]
pub struct GuidanceRun {
    /// ZOH trajectory, ending at capture or at the time limit.
    pub trajectory: Vec<TrajectoryPoint>,
    /// Capture time (s), if captured.
    pub t_intercept: Option<f64>,
    /// Distance to the target at the end (m).
    pub final_error: f64,
    /// Closed-loop steps taken.
    pub steps: usize,
}

/// Simulates `law` in closed loop (work in progress).
#[allow(clippy::too_many_arguments)]
pub fn simulate(
    law: Law,
    nav_constant: f64,
    pursuer: &State,
    limits: &Limits,
    target: &TargetMotion,
    capture_radius: f64,
    dt: f64,
    time_limit: f64,
) -> GuidanceRun {
    let _ = (law, nav_constant, limits, capture_radius, dt, time_limit);
    let p = TrajectoryPoint::from_state(0.0, pursuer);
    GuidanceRun {
        final_error: (target.position(0.0) - pursuer.position()).norm(),
        trajectory: vec![p],
        t_intercept: None,
        steps: 0,
    }
}

/// Plans `scene` with `law`.
///
/// # Errors
/// Not available yet.
pub fn plan(_scene: &Scene, _law: Law) -> Result<PlanOutcome, ValidationError> {
    Err(ValidationError::new(
        "planner",
        "guidance baselines are not available in this build yet",
    ))
}
