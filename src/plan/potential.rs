//! Planner `potential` (being written).

use super::{PlanOutcome, Scene};
use crate::error::ValidationError;

/// Plans `scene`.
///
/// # Errors
/// Not available yet.
pub fn plan(_scene: &Scene) -> Result<PlanOutcome, ValidationError> {
    Err(ValidationError::new(
        "planner",
        "planner `potential` is not available in this build yet",
    ))
}
