//! The OpenAPI document, generated from the code: the schemas come from the wire types
//! (`utoipa::ToSchema` derives in [`crate::wire`], [`crate::model`] and the service's
//! vehicle types), the operations from the `#[utoipa::path]` annotations of the HTTP
//! handlers, which are registered with the router and the document in one step
//! (`utoipa_axum::routes!` in [`super::http`]), so a route cannot exist without its
//! documentation. The shared error answers (`application/problem+json`) are named
//! responses (`components.responses`), referenced by each operation through the
//! marker types here. Served at `/openapi.json`; checked in as `api/openapi.json` (a
//! test fails when they differ: regenerate with `pursuit openapi > api/openapi.json`).

use std::collections::BTreeMap;
use utoipa::openapi::header::HeaderBuilder;
use utoipa::openapi::response::{Response, ResponseBuilder};
use utoipa::openapi::schema::{ObjectBuilder, Ref, Type};
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::openapi::{ContentBuilder, OpenApi, RefOr};
use utoipa::{IntoParams, Modify};

/// The `If-Match` header of a mission write.
#[derive(Debug, IntoParams)]
#[into_params(parameter_in = Header)]
pub struct MissionIfMatch {
    /// Conditional write: the mission's `ETag` as last read (`"m12"`; several
    /// comma-separated). A mission written meanwhile answers `412 precondition-failed`
    /// and nothing changes. `*` or no header: unconditional (as without ETags).
    #[param(rename = "If-Match")]
    pub if_match: Option<String>,
}

/// The vehicle id path parameter.
#[derive(Debug, IntoParams)]
#[into_params(parameter_in = Path)]
pub struct VehicleId {
    /// Vehicle id, 1–64 characters of `A–Z a–z 0–9 _ - .` (also its Zenoh key chunk).
    #[param(pattern = r"^[A-Za-z0-9_.-]{1,64}$")]
    pub id: String,
}

/// One shared problem answer: (status, component name, description, extra header).
struct ProblemAnswer {
    status: u16,
    name: &'static str,
    description: &'static str,
    header: Option<(&'static str, &'static str, Type)>,
}

const PROBLEM_ANSWERS: &[ProblemAnswer] = &[
    ProblemAnswer {
        status: 400,
        name: "BadRequest",
        description: "`malformed-json` (or `bad-request`); `invalid-parameter` with `field` naming the query parameter or header (`limit`, `cursor`, `include`, `If-Match`).",
        header: None,
    },
    ProblemAnswer {
        status: 401,
        name: "Unauthorized",
        description: "`unauthorized` (auth is on and the bearer token is missing or wrong).",
        header: Some((
            "WWW-Authenticate",
            "`Bearer realm=\"pursuit\"`.",
            Type::String,
        )),
    },
    ProblemAnswer {
        status: 404,
        name: "NotFound",
        description: "`not-found`: unknown vehicle (or vehicle without mission).",
        header: None,
    },
    ProblemAnswer {
        status: 412,
        name: "PreconditionFailed",
        description:
            "`precondition-failed` (`field` `If-Match`): `If-Match` does not match the mission's current `ETag` (it was written meanwhile); nothing was changed.",
        header: None,
    },
    ProblemAnswer {
        status: 413,
        name: "PayloadTooLarge",
        description: "`payload-too-large`: body larger than `max_body_bytes`.",
        header: None,
    },
    ProblemAnswer {
        status: 415,
        name: "UnsupportedMediaType",
        description: "`unsupported-media-type`: `Content-Type` is not JSON.",
        header: None,
    },
    ProblemAnswer {
        status: 422,
        name: "Invalid",
        description: "`invalid-field`, with `field` naming it.",
        header: None,
    },
    ProblemAnswer {
        status: 503,
        name: "Unavailable",
        description:
            "`overloaded`, `shutting-down`, `storage-unavailable`, `unavailable`, `not-ready`.",
        header: Some((
            "Retry-After",
            "Seconds (`--retry-after`, default 1).",
            Type::Integer,
        )),
    },
    ProblemAnswer {
        status: 504,
        name: "DeadlineExceeded",
        description: "`deadline-exceeded`: the solve did not finish within `solve_deadline`.",
        header: None,
    },
];

fn problem_response(a: &ProblemAnswer) -> Response {
    let content = ContentBuilder::new()
        .schema(Some(Ref::from_schema_name("Problem")))
        .build();
    let mut b = ResponseBuilder::new()
        .description(a.description)
        .content("application/problem+json", content);
    if let Some((name, description, ty)) = &a.header {
        b = b.header(
            *name,
            HeaderBuilder::new()
                .description(Some(*description))
                .schema(ObjectBuilder::new().schema_type(ty.clone()))
                .build(),
        );
    }
    b.build()
}

fn refs(statuses: &[u16]) -> BTreeMap<String, RefOr<Response>> {
    statuses
        .iter()
        .filter_map(|s| PROBLEM_ANSWERS.iter().find(|a| a.status == *s))
        .map(|a| {
            (
                a.status.to_string(),
                RefOr::Ref(Ref::from_response_name(a.name)),
            )
        })
        .collect()
}

macro_rules! problem_set {
    ($ty:ident, [$($s:literal),*], $doc:literal) => {
        #[doc = $doc]
        #[derive(Debug)]
        pub struct $ty;

        impl utoipa::IntoResponses for $ty {
            fn responses() -> BTreeMap<String, RefOr<Response>> {
                refs(&[$($s),*])
            }
        }
    };
}

problem_set!(
    SolveProblems,
    [400, 401, 413, 415, 422, 503, 504],
    "The problems of a one-shot solve."
);
problem_set!(
    RegisterProblems,
    [400, 401, 413, 415, 422, 503],
    "The problems of `PUT /v1/vehicles/{id}`."
);
problem_set!(
    WriteProblems,
    [400, 401, 404, 413, 415, 422, 503],
    "The problems of a write to a registered vehicle."
);
problem_set!(
    MissionWriteProblems,
    [400, 401, 404, 412, 413, 415, 422, 503],
    "The problems of a mission write (with `If-Match`)."
);
problem_set!(
    ReadProblems,
    [401, 404, 422],
    "The problems of a read of one vehicle."
);
problem_set!(
    DeleteProblems,
    [401, 404, 422, 503],
    "The problems of a delete."
);
problem_set!(
    MissionDeleteProblems,
    [400, 401, 404, 412, 422, 503],
    "The problems of a mission cancel (with `If-Match`)."
);
problem_set!(
    ListProblems,
    [400, 401, 422],
    "The problems of a listing or stream (`limit`, `cursor`, `include`; `types`, `Last-Event-ID`)."
);
problem_set!(NotReady, [503], "Not ready (shutting down).");

/// Adds the bearer security scheme, the shared problem responses and the overview.
struct Components;

impl Modify for Components {
    fn modify(&self, openapi: &mut OpenApi) {
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearerAuth",
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .description(Some(
                        "Required on `/v1` when the server has auth tokens configured.",
                    ))
                    .build(),
            ),
        );
        for a in PROBLEM_ANSWERS {
            components
                .responses
                .insert(a.name.to_string(), RefOr::T(problem_response(a)));
        }
        openapi.info.description = Some(include_str!("../../api/openapi-description.md").into());
    }
}

/// The document's frame: info, servers, tags, components; the paths are added by the
/// router ([`super::http::openapi_document`]).
#[derive(utoipa::OpenApi)]
#[openapi(
    info(
        title = "pursuit planning service",
        license(name = "Apache-2.0", identifier = "Apache-2.0")
    ),
    servers((url = "http://127.0.0.1:8080")),
    tags(
        (name = "planning", description = "One-shot solves."),
        (name = "vehicles", description = "Registered vehicles, missions, observations, plans."),
        (name = "events", description = "Server-sent events."),
        (name = "operations", description = "Health, metrics, this document.")
    ),
    components(schemas(crate::wire::Problem)),
    modifiers(&Components)
)]
pub struct ApiDoc;

/// The document as pretty JSON with a trailing newline (the form of `api/openapi.json`).
pub fn to_pretty_json(doc: &serde_json::Value) -> String {
    let mut s =
        serde_json::to_string_pretty(doc).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"));
    s.push('\n');
    s
}

/// The body of `/livez` and `/readyz`.
#[derive(Debug, serde::Serialize, utoipa::ToSchema)]
pub struct Status {
    /// `alive` or `ready`.
    pub status: String,
}

/// Operation links of the stateful workflow (register → mission → observation → plan):
/// `(from operation, answer status, link name, to operation)`; each passes the vehicle
/// id of the request path on.
const LINKS: &[(&str, &str, &str, &str)] = &[
    ("putVehicle", "201", "PutMission", "putMission"),
    ("putVehicle", "201", "Observe", "observe"),
    ("putVehicle", "201", "GetVehicle", "getVehicle"),
    ("putVehicle", "200", "PutMission", "putMission"),
    ("putVehicle", "200", "GetPlan", "getPlan"),
    ("putMission", "200", "GetMission", "getMission"),
    ("putMission", "200", "Observe", "observe"),
    ("observe", "200", "GetPlan", "getPlan"),
    ("observe", "200", "GetVehicle", "getVehicle"),
    ("putMission", "200", "CancelMission", "cancelMission"),
    ("getVehicle", "200", "DeleteVehicle", "deleteVehicle"),
];

/// Completes the router's document (as JSON: utoipa 5 spells a link's `operationId`
/// wrongly): the operation [`LINKS`].
pub fn add_links(doc: &mut serde_json::Value) {
    let Some(paths) = doc.get_mut("paths").and_then(|p| p.as_object_mut()) else {
        return;
    };
    for item in paths.values_mut() {
        let Some(item) = item.as_object_mut() else {
            continue;
        };
        for op in item.values_mut() {
            let Some(id) = op
                .get("operationId")
                .and_then(|v| v.as_str())
                .map(str::to_string)
            else {
                continue;
            };
            for (from, status, name, to) in LINKS {
                if *from != id {
                    continue;
                }
                if let Some(r) = op.pointer_mut(&format!("/responses/{status}")) {
                    r["links"][*name] = serde_json::json!({
                        "operationId": to,
                        "parameters": {"id": "$request.path.id"}
                    });
                }
            }
        }
    }
}
