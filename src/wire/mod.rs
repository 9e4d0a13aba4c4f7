//! The JSON types of the wire contract (`../shared/CONTRACT.md`, `api/openapi.json`),
//! shared by the CLI, the HTTP and the Zenoh transports.
//!
//! The model types ([`crate::model::State`], [`crate::model::Limits`],
//! [`crate::model::TargetMotion`] as `Target`, [`crate::model::Obstacle`],
//! [`crate::model::TrajectoryPoint`]) serialise directly in the contract's shape; this
//! module adds the request/answer envelopes, observations and estimates, and the
//! problem+json error body. Unknown fields are ignored (the contract is extended by
//! adding optional fields). Everything is SI: metres, seconds, radians.

use crate::model::{Limits, Obstacle, State, TargetMotion, TrajectoryPoint};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use utoipa::ToSchema;

pub mod map_only;
pub mod schema;
pub mod signing;

/// Longest vehicle id, bytes.
pub const MAX_VEHICLE_ID_LEN: usize = 64;

/// The one vehicle-id rule of the service and the vehicle bridge: 1–64 characters of
/// `A–Z a–z 0–9 _ - .` (one Zenoh key chunk, one URL path segment).
///
/// # Errors
/// [`crate::error::ValidationError`] on field `id`.
pub fn validate_vehicle_id(id: &str) -> Result<(), crate::error::ValidationError> {
    let ok = !id.is_empty()
        && id.len() <= MAX_VEHICLE_ID_LEN
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'));
    if ok {
        Ok(())
    } else {
        Err(crate::error::ValidationError::new(
            "id",
            format!("must be 1–{MAX_VEHICLE_ID_LEN} characters of A–Z, a–z, 0–9, `_`, `-`, `.`"),
        ))
    }
}

/// The contract's `Target`.
pub type Target = TargetMotion;

/// A point in the plane (m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(remote = "Self")]
pub struct Point {
    pub x: f64,
    pub y: f64,
}
map_only::map_only!(Point, "a Point object");

/// Weights of the costs, all optional on the wire (defaults in
/// [`crate::plan::Weights`]): `wt` time, `wd` tracking, `wv` control effort / speed
/// barrier, `wb` obstacle / steering barrier.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, ToSchema)]
#[serde(remote = "Self")]
pub struct WeightsMsg {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.0)]
    pub wt: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.0)]
    pub wd: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.0)]
    pub wv: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.0)]
    pub wb: Option<f64>,
}
map_only::map_only!(WeightsMsg, "a Weights object");

/// Body of `POST /v1/plan`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(remote = "Self")]
pub struct PlanRequest {
    pub pursuer: State,
    pub limits: Limits,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<Target>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal: Option<Point>,
    #[serde(default)]
    #[schema(max_items = 256)]
    pub obstacles: Vec<Obstacle>,
    #[schema(value_type = schema::PlannerName)]
    pub planner: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<WeightsMsg>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub options: Option<Map<String, Value>>,
}
map_only::map_only!(PlanRequest, "a PlanRequest object");

/// Metrics of a plan, computed from the returned trajectory
/// ([`crate::evaluate::evaluate`]); planners may add more under `extra`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default, ToSchema)]
pub struct Metrics {
    /// First time within the capture radius of the target (or goal), s; null if never.
    #[schema(required = true)]
    pub t_intercept: Option<f64>,
    /// Distance to the target (or goal) at the last point, m.
    pub final_error: f64,
    /// Arc length of the path, m.
    pub path_length: f64,
    /// Smallest signed distance to any true obstacle boundary, m; null without obstacles.
    #[schema(required = true)]
    pub min_clearance: Option<f64>,
    /// Largest speed, m/s.
    pub peak_velocity: f64,
    /// Number of distinct boundary penetrations (per obstacle, per episode).
    pub collisions: usize,
    /// `∫ (v² + ω²) dt`.
    pub control_effort: f64,
    /// Solver iterations (planner-specific meaning, see `solver`).
    pub iterations: usize,
    /// Total turning `Σ |Δθ|`, rad (oscillation measure).
    pub turning: f64,
    /// RMS of `v̇`, m/s².
    pub rms_acceleration: f64,
    /// RMS of `ω`, rad/s.
    pub rms_angular_rate: f64,
    /// Duration of the trajectory, s.
    pub duration: f64,
    /// Planner-specific extra metrics.
    #[serde(flatten)]
    #[schema(value_type = Object)]
    pub extra: Map<String, Value>,
}

/// Answer of `POST /v1/plan`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct PlanResponse {
    #[schema(value_type = schema::PlannerName)]
    pub planner: String,
    pub status: String,
    pub trajectory: Vec<TrajectoryPoint>,
    pub metrics: Metrics,
    #[schema(value_type = Object)]
    pub solver: Value,
}

/// Body of `POST /v1/intercept-time`; `horizon` given means fixed terminal time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(remote = "Self")]
pub struct InterceptRequest {
    pub pursuer: State,
    pub limits: Limits,
    pub target: Target,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<WeightsMsg>,
    /// Fixed terminal time (s); absent: free terminal time.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.0)]
    pub horizon: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub options: Option<Map<String, Value>>,
}
map_only::map_only!(InterceptRequest, "an InterceptRequest object");

/// The four parts of the intercept cost.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default, ToSchema)]
pub struct Cost {
    pub total: f64,
    pub time: f64,
    pub tracking: f64,
    pub effort: f64,
}

/// Answer of `POST /v1/intercept-time`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct InterceptResponse {
    pub feasible: bool,
    #[schema(required = true)]
    pub t_intercept: Option<f64>,
    #[schema(required = true)]
    pub intercept_point: Option<Point>,
    /// Earliest possible intercept at `v_max` (s).
    #[schema(required = true)]
    pub lower_bound: Option<f64>,
    pub cost: Cost,
    pub trajectory: Vec<TrajectoryPoint>,
    #[schema(value_type = Object)]
    pub solver: Value,
    #[schema(value_type = Object)]
    pub well_posed: Value,
    /// Why the problem is infeasible or unbounded, when it is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

/// Wheel angular speeds (rad/s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(remote = "Self")]
pub struct Wheels {
    pub left: f64,
    pub right: f64,
}
map_only::map_only!(Wheels, "a Wheels object");

/// Body-frame odometry (m/s, rad/s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(remote = "Self")]
pub struct Odometry {
    pub v: f64,
    pub omega: f64,
}
map_only::map_only!(Odometry, "an Odometry object");

/// IMU: body-frame accelerations (m/s², `ax` forward, `ay` left) and yaw rate (rad/s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(remote = "Self")]
pub struct Imu {
    pub ax: f64,
    pub ay: f64,
    pub wz: f64,
}
map_only::map_only!(Imu, "an Imu object");

/// Camera pose fix; `t` is the capture time when it arrives late.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(remote = "Self")]
pub struct PoseFix {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t: Option<f64>,
}
map_only::map_only!(PoseFix, "a PoseFix object");

/// A vehicle's observation at time `t` (s, vehicle clock).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default, ToSchema)]
#[serde(remote = "Self")]
pub struct Observation {
    pub t: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wheels: Option<Wheels>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub odometry: Option<Odometry>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub imu: Option<Imu>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<PoseFix>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<Target>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(max_items = 256)]
    pub obstacles: Option<Vec<Obstacle>>,
}
map_only::map_only!(Observation, "an Observation object");

/// The observer's estimate. `covariance` is the row-major covariance of
/// `[x, y, θ, v, ω, slip_ratio, slip_angle]` (7×7, 49 numbers).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Estimate {
    pub t: f64,
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub v: f64,
    pub omega: f64,
    pub slip_ratio: f64,
    pub slip_angle: f64,
    #[schema(min_items = 49, max_items = 49)]
    pub covariance: Vec<f64>,
}

/// A vehicle's current plan. `t0`, `valid_until` are on the vehicle's clock (the
/// observation `t`); trajectory `t` is relative to `t0`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Plan {
    pub vehicle: String,
    pub seq: u64,
    pub t0: f64,
    pub valid_until: f64,
    /// `tracking`, `avoiding`, `intercepted`, `stopped` or `infeasible`.
    #[schema(value_type = schema::ModeName)]
    pub mode: String,
    pub trajectory: Vec<TrajectoryPoint>,
}

/// RFC 9457 problem details, plus a stable `code` and the offending `field`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Problem {
    #[serde(rename = "type")]
    pub kind: String,
    pub title: String,
    pub status: u16,
    pub detail: String,
    #[schema(value_type = schema::ProblemCode)]
    pub code: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

impl Problem {
    /// A problem with `type` = `https://pursuit.dev/problems/{code}`.
    pub fn new(status: u16, code: &str, title: &str, detail: impl Into<String>) -> Self {
        Self {
            kind: format!("https://pursuit.dev/problems/{code}"),
            title: title.to_string(),
            status,
            detail: detail.into(),
            code: code.to_string(),
            field: None,
        }
    }

    /// The 422 problem for a validation error.
    pub fn from_validation(e: &crate::error::ValidationError) -> Self {
        let mut p = Self::new(422, "invalid-field", "Invalid field", e.to_string());
        p.field = Some(e.field.clone());
        p
    }

    /// The 400 problem for a body that is not the expected JSON.
    pub fn malformed(detail: impl Into<String>) -> Self {
        Self::new(400, "malformed-json", "Malformed JSON", detail)
    }
}

/// Parses a JSON object body into `T`, mapping serde's errors to a 400 problem (not
/// JSON) or a 422 problem naming the field (not an object, wrong type, missing field, or
/// a bare `NaN` / `Infinity` token, which JSON cannot carry but some clients emit).
///
/// # Errors
/// The [`Problem`] to answer with.
#[allow(clippy::result_large_err)]
pub fn parse_json<T: serde::de::DeserializeOwned>(body: &[u8]) -> Result<T, Problem> {
    let value: Value = match serde_json::from_slice(body) {
        Ok(v) => v,
        Err(e) => {
            if let Some(field) = non_finite_field(body) {
                let mut p = Problem::new(
                    422,
                    "invalid-field",
                    "Invalid field",
                    format!("{field}: must be a finite number"),
                );
                p.field = Some(field);
                return Err(p);
            }
            return Err(Problem::malformed(e.to_string()));
        }
    };
    // Every body of the contract is a JSON object (struct fields are objects too: see
    // [`map_only`]).
    if !value.is_object() {
        let mut p = Problem::new(
            422,
            "invalid-field",
            "Invalid field",
            "body: expected a JSON object",
        );
        p.field = Some("body".into());
        return Err(p);
    }
    serde_path_to_error::deserialize::<_, T>(value).map_err(|e| {
        let path = e.path().to_string();
        let msg = e.inner().to_string();
        let mut field = if path == "." { String::new() } else { path };
        if let Some(missing) = msg
            .strip_prefix("missing field `")
            .and_then(|r| r.split('`').next())
        {
            field = if field.is_empty() {
                missing.to_string()
            } else {
                format!("{field}.{missing}")
            };
        }
        let detail = if field.is_empty() {
            msg
        } else {
            format!("{field}: {msg}")
        };
        let mut p = Problem::new(422, "invalid-field", "Invalid field", detail);
        p.field = Some(if field.is_empty() {
            "body".into()
        } else {
            field
        });
        p
    })
}

const NON_FINITE_SENTINEL: &str = "__pursuit_non_finite__";

/// When `body` is JSON except for bare `NaN`, `Infinity` or `-Infinity` number tokens,
/// the dotted path of the first one.
fn non_finite_field(body: &[u8]) -> Option<String> {
    let text = std::str::from_utf8(body).ok()?;
    let mut out = String::with_capacity(text.len() + 16);
    let mut in_string = false;
    let mut escaped = false;
    let mut replaced = false;
    let mut rest = text;
    while let Some(c) = rest.chars().next() {
        if in_string {
            out.push(c);
            if escaped {
                escaped = false;
            } else if c == '\\' {
                escaped = true;
            } else if c == '"' {
                in_string = false;
            }
            rest = &rest[c.len_utf8()..];
            continue;
        }
        if c == '"' {
            in_string = true;
            out.push(c);
            rest = &rest[1..];
            continue;
        }
        let token = ["-Infinity", "+Infinity", "Infinity", "-NaN", "NaN"]
            .into_iter()
            .find(|t| rest.starts_with(t));
        if let Some(t) = token {
            out.push('"');
            out.push_str(NON_FINITE_SENTINEL);
            out.push('"');
            rest = &rest[t.len()..];
            replaced = true;
            continue;
        }
        out.push(c);
        rest = &rest[c.len_utf8()..];
    }
    if !replaced {
        return None;
    }
    let v: Value = serde_json::from_str(&out).ok()?;
    find_sentinel(&v, String::new())
}

fn find_sentinel(v: &Value, path: String) -> Option<String> {
    match v {
        Value::String(s) if s == NON_FINITE_SENTINEL => Some(path),
        Value::Array(a) => a
            .iter()
            .enumerate()
            .find_map(|(i, x)| find_sentinel(x, format!("{path}[{i}]"))),
        Value::Object(m) => m.iter().find_map(|(k, x)| {
            let p = if path.is_empty() {
                k.clone()
            } else {
                format!("{path}.{k}")
            };
            find_sentinel(x, p)
        }),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_vehicle_id_rule() {
        for ok in ["r1", "robot-1.a_b", &"x".repeat(64)] {
            assert!(validate_vehicle_id(ok).is_ok(), "{ok}");
        }
        for bad in [
            "",
            "a/b",
            "a*",
            "a b",
            "é",
            "a$",
            "a?",
            "a#",
            &"x".repeat(65),
        ] {
            assert_eq!(validate_vehicle_id(bad).unwrap_err().field, "id", "{bad}");
        }
    }

    #[test]
    fn plan_request_parses_contract_example() {
        let j = br#"{"pursuer":{"x":0,"y":0,"theta":0},"limits":{"v_max":1,"omega_max":2},
            "goal":{"x":3,"y":1},"obstacles":[{"shape":"circle","x":1,"y":0.5,"radius":0.2}],
            "planner":"potential","options":{"method":"lm"}}"#;
        let r: PlanRequest = parse_json(j).unwrap();
        assert_eq!(r.planner, "potential");
        assert_eq!(r.obstacles.len(), 1);
        assert_eq!(r.pursuer.v, 0.0);
    }

    #[test]
    fn malformed_and_missing() {
        let e = parse_json::<PlanRequest>(b"{not json").unwrap_err();
        assert_eq!(e.status, 400);
        let e = parse_json::<PlanRequest>(br#"{"pursuer":{"x":0,"y":0,"theta":0},"planner":"lm"}"#)
            .unwrap_err();
        assert_eq!(e.status, 422);
        assert_eq!(e.field.as_deref(), Some("limits"));
        let e = parse_json::<PlanRequest>(
            br#"{"pursuer":{"x":0,"y":NaN,"theta":0},"limits":{"v_max":1,"omega_max":1},"planner":"x"}"#,
        )
        .unwrap_err();
        assert_eq!((e.status, e.field.as_deref()), (422, Some("pursuer.y")));
        let e = parse_json::<PlanRequest>(
            br#"{"pursuer":{"x":0,"y":0,"theta":"a"},"limits":{"v_max":1,"omega_max":1},"planner":"x"}"#,
        )
        .unwrap_err();
        assert_eq!((e.status, e.field.as_deref()), (422, Some("pursuer.theta")));
        let e = parse_json::<PlanRequest>(
            br#"{"pursuer":{"x":0,"theta":0},"limits":{"v_max":1,"omega_max":1},"planner":"x"}"#,
        )
        .unwrap_err();
        assert_eq!(e.field.as_deref(), Some("pursuer.y"));
    }
}
