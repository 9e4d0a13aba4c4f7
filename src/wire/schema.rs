//! Schema-only types of the OpenAPI document: the string enumerations that travel as
//! plain strings in the wire types (`planner`, `mode`, problem `code`). Each is a named
//! schema (`Planner`, `Mode`, `ProblemCode`) generated from the list the service uses.

use std::borrow::Cow;
use utoipa::openapi::schema::{ObjectBuilder, Schema, Type};
use utoipa::openapi::RefOr;

/// A plan's (and vehicle's) mode.
pub const MODES: [&str; 5] = [
    "tracking",
    "avoiding",
    "intercepted",
    "stopped",
    "infeasible",
];

/// Every stable problem `code` the service answers with.
pub const PROBLEM_CODES: [&str; 19] = [
    "malformed-json",
    "bad-request",
    "unauthorized",
    "not-found",
    "method-not-allowed",
    "payload-too-large",
    "unsupported-media-type",
    "invalid-field",
    "invalid-parameter",
    "precondition-failed",
    "overloaded",
    "shutting-down",
    "storage-unavailable",
    "unavailable",
    "not-ready",
    "deadline-exceeded",
    "not-acceptable",
    "internal",
    "solver-failed",
];

fn string_enum(values: &[&str], description: &str) -> RefOr<Schema> {
    ObjectBuilder::new()
        .schema_type(Type::String)
        .enum_values(Some(values.iter().copied()))
        .description(Some(description))
        .into()
}

macro_rules! string_enum_schema {
    ($ty:ident, $name:literal, $values:expr, $doc:literal) => {
        #[doc = $doc]
        #[derive(Debug, Clone, Copy)]
        pub struct $ty;

        impl utoipa::PartialSchema for $ty {
            fn schema() -> RefOr<Schema> {
                let values: Vec<&str> = $values;
                string_enum(&values, $doc)
            }
        }

        impl utoipa::ToSchema for $ty {
            fn name() -> Cow<'static, str> {
                Cow::Borrowed($name)
            }
        }
    };
}

string_enum_schema!(
    PlannerName,
    "Planner",
    crate::plan::PlannerKind::ALL
        .iter()
        .map(|k| k.as_str())
        .collect(),
    "A planner's wire name."
);
string_enum_schema!(
    ModeName,
    "Mode",
    MODES.to_vec(),
    "`tracking`, `avoiding`, `intercepted`, `stopped` (link lost, no mission or cancelled) or `infeasible`."
);
string_enum_schema!(
    ProblemCode,
    "ProblemCode",
    PROBLEM_CODES.to_vec(),
    "The stable code of a problem."
);
