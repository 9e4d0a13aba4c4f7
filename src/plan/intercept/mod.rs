//! Optimal intercept (being written).

use super::{PlanOutcome, Scene};
use crate::error::ValidationError;

/// Plans `scene`.
///
/// # Errors
/// Not available yet.
pub fn plan(_scene: &Scene) -> Result<PlanOutcome, ValidationError> {
    Err(ValidationError::new(
        "planner",
        "planner `intercept` is not available in this build yet",
    ))
}

/// Answers an `/v1/intercept-time` request.
///
/// # Errors
/// Not available yet.
pub fn intercept_time(
    _req: &crate::wire::InterceptRequest,
) -> Result<crate::wire::InterceptResponse, ValidationError> {
    Err(ValidationError::new(
        "planner",
        "intercept solver not available in this build yet",
    ))
}
