//! Planner options: the request's free-form `options` object with typed, validated
//! getters whose errors name the field (`options.capture_radius`).

use crate::error::ValidationError;
use serde_json::{Map, Value};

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
