//! Planner options: the request's free-form `options` object with typed, validated
//! getters whose errors name the field (`options.capture_radius`), and the work bound
//! every planner shares: [`MAX_TRAJECTORY_POINTS`] simulation steps or trajectory
//! points per request ([`Options::steps_within`]).

use crate::error::ValidationError;
use serde_json::{Map, Value};

/// Most simulation steps, and so trajectory points, one planning request may ask for
/// (`time_limit / dt` and the like), checked up front by every planner. Bounds the work
/// and the answer: a point costs 48 B in memory and about 130 B of JSON, so the
/// answer of the largest request stays near 6.5 MB of JSON and well under 64 MiB of
/// peak allocation (`tests/bounded_work.rs`).
pub const MAX_TRAJECTORY_POINTS: usize = 50_000;

/// The `options` object of a request.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Options(pub Map<String, Value>);

impl Options {
    /// Wraps a JSON object.
    pub fn new(map: Map<String, Value>) -> Self {
        Self(map)
    }

    fn field(name: &str) -> String {
        format!("options.{name}")
    }

    /// A number in `[min, max]`, or `default` when absent.
    ///
    /// # Errors
    /// Not a number, or out of range.
    pub fn f64_in(
        &self,
        name: &str,
        default: f64,
        min: f64,
        max: f64,
    ) -> Result<f64, ValidationError> {
        match self.0.get(name) {
            None | Some(Value::Null) => Ok(default),
            Some(Value::Number(n)) => {
                let v = n.as_f64().unwrap_or(f64::NAN);
                crate::error::in_range(&Self::field(name), v, min, max)
            }
            Some(_) => Err(ValidationError::new(Self::field(name), "must be a number")),
        }
    }

    /// An optional number in `[min, max]`.
    ///
    /// # Errors
    /// Not a number, or out of range.
    pub fn opt_f64_in(
        &self,
        name: &str,
        min: f64,
        max: f64,
    ) -> Result<Option<f64>, ValidationError> {
        match self.0.get(name) {
            None | Some(Value::Null) => Ok(None),
            _ => self.f64_in(name, 0.0, min, max).map(Some),
        }
    }

    /// A whole number in `[min, max]`, or `default` when absent.
    ///
    /// # Errors
    /// Not a whole number, or out of range.
    pub fn usize_in(
        &self,
        name: &str,
        default: usize,
        min: usize,
        max: usize,
    ) -> Result<usize, ValidationError> {
        match self.0.get(name) {
            None | Some(Value::Null) => Ok(default),
            Some(Value::Number(n)) => match n.as_u64() {
                Some(v) if (min as u64..=max as u64).contains(&v) => Ok(v as usize),
                _ => Err(ValidationError::new(
                    Self::field(name),
                    format!("must be a whole number in [{min}, {max}]"),
                )),
            },
            Some(_) => Err(ValidationError::new(
                Self::field(name),
                "must be a whole number",
            )),
        }
    }

    /// Checks that a run of `span` seconds in steps of `step` seconds takes at most
    /// `max_steps` steps; the number of steps (`⌈span / step⌉`) when it does.
    ///
    /// # Errors
    /// A [`ValidationError`] naming `options.{span_name}` when the request set it or
    /// set neither, else `options.{step_name}` (the one the client did set).
    pub fn steps_within(
        &self,
        step_name: &str,
        step: f64,
        span_name: &str,
        span: f64,
        max_steps: usize,
    ) -> Result<usize, ValidationError> {
        // A relative tolerance so that exact multiples are not rounded one step up.
        let steps = (span / step * (1.0 - 1e-12)).ceil();
        if steps.is_finite() && steps <= max_steps as f64 {
            return Ok(steps.max(0.0) as usize);
        }
        let given = |name: &str| !matches!(self.0.get(name), None | Some(Value::Null));
        let field = if given(step_name) && !given(span_name) {
            step_name
        } else {
            span_name
        };
        Err(ValidationError::new(
            Self::field(field),
            format!(
                "{span_name} / {step_name} = {span} s / {step} s is {steps} steps; at most \
                 {max_steps} are allowed (raise {step_name} or lower {span_name})"
            ),
        ))
    }

    /// A boolean, or `default` when absent.
    ///
    /// # Errors
    /// Not a boolean.
    pub fn bool_or(&self, name: &str, default: bool) -> Result<bool, ValidationError> {
        match self.0.get(name) {
            None | Some(Value::Null) => Ok(default),
            Some(Value::Bool(b)) => Ok(*b),
            Some(_) => Err(ValidationError::new(
                Self::field(name),
                "must be true or false",
            )),
        }
    }

    /// One of `allowed` strings, or `default` when absent.
    ///
    /// # Errors
    /// Not a string, or not one of `allowed`.
    pub fn choice<'a>(
        &self,
        name: &str,
        default: &'a str,
        allowed: &[&'a str],
    ) -> Result<&'a str, ValidationError> {
        match self.0.get(name) {
            None | Some(Value::Null) => Ok(default),
            Some(Value::String(s)) => allowed.iter().copied().find(|a| a == s).ok_or_else(|| {
                ValidationError::new(
                    Self::field(name),
                    format!("`{s}` is not one of {}", allowed.join(", ")),
                )
            }),
            Some(_) => Err(ValidationError::new(Self::field(name), "must be a string")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts(j: &str) -> Options {
        Options::new(serde_json::from_str(j).unwrap())
    }

    #[test]
    fn steps_within_names_the_field_the_client_set() {
        let o = opts(r#"{"dt": 0.0001, "time_limit": 3600}"#);
        let e = o
            .steps_within("dt", 1e-4, "time_limit", 3600.0, MAX_TRAJECTORY_POINTS)
            .unwrap_err();
        assert_eq!(e.field, "options.time_limit");
        assert!(e.message.contains("36000000 steps"), "{}", e.message);
        let o = opts(r#"{"time_limit": 3600}"#);
        let e = o
            .steps_within("dt", 0.01, "time_limit", 3600.0, MAX_TRAJECTORY_POINTS)
            .unwrap_err();
        assert_eq!(e.field, "options.time_limit");
        // Only the step given (a default span): the step is named.
        let e = opts(r#"{"dt": 0.0001}"#)
            .steps_within("dt", 1e-4, "time_limit", 60.0, MAX_TRAJECTORY_POINTS)
            .unwrap_err();
        assert_eq!(e.field, "options.dt");
        assert_eq!(
            opts("{}").steps_within("dt", 0.01, "time_limit", 60.0, MAX_TRAJECTORY_POINTS),
            Ok(6000)
        );
        assert_eq!(
            opts("{}").steps_within("dt", 0.01, "time_limit", 500.0, MAX_TRAJECTORY_POINTS),
            Ok(MAX_TRAJECTORY_POINTS)
        );
        assert!(opts("{}")
            .steps_within("dt", 0.0, "time_limit", 1.0, 10)
            .is_err());
    }
}
