//! Errors for input that cannot be planned on.
//!
//! A [`ValidationError`] names the offending field with a JSON-pointer-like dotted path
//! (`pursuer.theta`, `obstacles[2].vertices`, `options.capture_radius`) so that every
//! transport can turn it into a problem+json answer (HTTP 422) or a CLI error without
//! guessing. Solver outcomes (infeasible, not converged, ...) are *not* errors: they are
//! data in the planners' answers.

use serde::Serialize;

/// A value in a request (or a scenario) is missing, malformed or out of range.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, thiserror::Error)]
#[error("{field}: {message}")]
pub struct ValidationError {
    /// Dotted path of the offending field, e.g. `limits.v_max`.
    pub field: String,
    /// Human-readable reason.
    pub message: String,
}

impl ValidationError {
    /// A new error for `field`.
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            message: message.into(),
        }
    }

    /// The same error with `prefix` prepended to the field path
    /// (`prefix` + `.` + field, or `prefix[i]` style when the field starts with `[`).
    pub fn within(mut self, prefix: &str) -> Self {
        if self.field.is_empty() {
            self.field = prefix.to_string();
        } else if self.field.starts_with('[') {
            self.field = format!("{prefix}{}", self.field);
        } else {
            self.field = format!("{prefix}.{}", self.field);
        }
        self
    }
}

/// Checks that `value` is finite; the error names `field`.
///
/// # Errors
/// [`ValidationError`] when `value` is NaN or infinite.
pub fn finite(field: &str, value: f64) -> Result<f64, ValidationError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(ValidationError::new(field, "must be a finite number"))
    }
}

/// Largest accepted coordinate magnitude (m): positions, obstacle geometry, goals.
pub const MAX_COORDINATE: f64 = 1e6;
/// Largest accepted speed (m/s): pursuer, target and obstacle velocities, `v_max`.
pub const MAX_SPEED: f64 = 1e3;
/// Largest accepted angular rate (rad/s): `omega`, `turn_rate`, `omega_max`.
pub const MAX_RATE: f64 = 1e3;
/// Largest accepted heading magnitude (rad).
pub const MAX_ANGLE: f64 = 1e6;
/// Largest accepted acceleration limit (m/s², rad/s²): `a_max`, `alpha_max`.
pub const MAX_ACCELERATION: f64 = 1e4;
/// Smallest accepted actuation limit (`v_max`, `omega_max`, `a_max`, `alpha_max`).
pub const MIN_LIMIT: f64 = 1e-6;

/// Checks that `value` is finite and `|value| <= max`: beyond the ranges above, a
/// wheeled vehicle's numbers are input errors, and products of them overflow.
///
/// # Errors
/// [`ValidationError`] otherwise.
pub fn bounded(field: &str, value: f64, max: f64) -> Result<f64, ValidationError> {
    finite(field, value)?;
    if value.abs() <= max {
        Ok(value)
    } else {
        Err(ValidationError::new(
            field,
            format!("must be within [-{max:e}, {max:e}]"),
        ))
    }
}

/// Checks that `value` is finite and strictly positive.
///
/// # Errors
/// [`ValidationError`] otherwise.
pub fn positive(field: &str, value: f64) -> Result<f64, ValidationError> {
    finite(field, value)?;
    if value > 0.0 {
        Ok(value)
    } else {
        Err(ValidationError::new(field, "must be > 0"))
    }
}

/// Checks that `value` is finite and `>= 0`.
///
/// # Errors
/// [`ValidationError`] otherwise.
pub fn non_negative(field: &str, value: f64) -> Result<f64, ValidationError> {
    finite(field, value)?;
    if value >= 0.0 {
        Ok(value)
    } else {
        Err(ValidationError::new(field, "must be >= 0"))
    }
}

/// Checks that `value` lies in `[min, max]`.
///
/// # Errors
/// [`ValidationError`] otherwise.
pub fn in_range(field: &str, value: f64, min: f64, max: f64) -> Result<f64, ValidationError> {
    finite(field, value)?;
    if (min..=max).contains(&value) {
        Ok(value)
    } else {
        Err(ValidationError::new(
            field,
            format!("must lie in [{min}, {max}], got {value}"),
        ))
    }
}
