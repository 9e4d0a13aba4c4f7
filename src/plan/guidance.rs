//! Guidance baselines (being written).

use super::{PlanOutcome, Scene};
use crate::error::ValidationError;

/// The guidance laws.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Law {
    PurePursuit,
    Ppn,
    Tpn,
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
