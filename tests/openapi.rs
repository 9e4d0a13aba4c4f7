//! The OpenAPI document is generated from the code (utoipa): the checked-in
//! `api/openapi.json` must be exactly what the server serves, and the document must say
//! what the contract says (required fields, ranges, problem answers).
//!
//! After changing a wire type or a route: `PURSUIT_BLESS=1 cargo test --test openapi`
//! rewrites `api/openapi.json`; review and commit the diff.

use pursuit::service::http::openapi_json;
use pursuit::service::openapi::to_pretty_json;
use serde_json::Value;

const CHECKED_IN: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/api/openapi.json");

#[test]
fn the_checked_in_document_is_the_generated_one() {
    let generated = to_pretty_json(openapi_json());
    if std::env::var_os("PURSUIT_BLESS").is_some() {
        std::fs::write(CHECKED_IN, &generated).expect("write api/openapi.json");
    }
    let checked_in = std::fs::read_to_string(CHECKED_IN).expect("api/openapi.json exists");
    if checked_in != generated {
        let first = checked_in
            .lines()
            .zip(generated.lines())
            .position(|(a, b)| a != b)
            .unwrap_or(checked_in.lines().count().min(generated.lines().count()));
        panic!(
            "api/openapi.json differs from the generated document from line {}: \
             run `PURSUIT_BLESS=1 cargo test --test openapi` and commit it",
            first + 1
        );
    }
    let parsed: Value = serde_json::from_str(&checked_in).unwrap();
    assert_eq!(&parsed, openapi_json(), "served = checked in");
}

fn schema<'a>(doc: &'a Value, name: &str) -> &'a Value {
    &doc["components"]["schemas"][name]
}

fn required(doc: &Value, name: &str) -> Vec<String> {
    let mut r: Vec<String> = schema(doc, name)["required"]
        .as_array()
        .unwrap_or_else(|| panic!("{name} has required fields"))
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect();
    r.sort();
    r
}

#[test]
fn the_document_is_faithful_to_the_contract() {
    let doc = openapi_json();
    assert_eq!(doc["openapi"], "3.1.0");
    let s = |v: &[&str]| {
        let mut v: Vec<String> = v.iter().map(|s| s.to_string()).collect();
        v.sort();
        v
    };
    assert_eq!(required(doc, "State"), s(&["x", "y", "theta"]));
    assert_eq!(required(doc, "Limits"), s(&["v_max", "omega_max"]));
    assert_eq!(required(doc, "Target"), s(&["x", "y", "vx", "vy"]));
    assert_eq!(
        required(doc, "PlanRequest"),
        s(&["pursuer", "limits", "planner"])
    );
    assert_eq!(
        required(doc, "InterceptRequest"),
        s(&["pursuer", "limits", "target"])
    );
    assert_eq!(
        required(doc, "InterceptResponse"),
        s(&[
            "feasible",
            "t_intercept",
            "intercept_point",
            "lower_bound",
            "cost",
            "trajectory",
            "solver",
            "well_posed"
        ])
    );
    assert_eq!(
        required(doc, "Plan"),
        s(&["vehicle", "seq", "t0", "valid_until", "mode", "trajectory"])
    );
    assert_eq!(
        required(doc, "Problem"),
        s(&["type", "title", "status", "detail", "code"])
    );
    assert_eq!(required(doc, "Observation"), s(&["t"]));
    for (f, max) in [("v_max", 1e3), ("omega_max", 1e3)] {
        let p = &schema(doc, "Limits")["properties"][f];
        assert_eq!(
            (p["minimum"].as_f64(), p["maximum"].as_f64()),
            (Some(1e-6), Some(max)),
            "Limits.{f}"
        );
    }
    let planners: Vec<&str> = schema(doc, "Planner")["enum"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(
        planners,
        [
            "potential",
            "intercept",
            "decoupled",
            "barrier",
            "pure-pursuit",
            "ppn",
            "tpn"
        ]
    );
    // Problem answers: named responses in problem+json, referenced by the operations.
    for (name, status) in [
        ("BadRequest", "400"),
        ("Unauthorized", "401"),
        ("NotFound", "404"),
        ("PayloadTooLarge", "413"),
        ("Invalid", "422"),
        ("Unavailable", "503"),
    ] {
        let r = &doc["components"]["responses"][name];
        assert!(
            r["content"]["application/problem+json"]["schema"]["$ref"]
                .as_str()
                .is_some_and(|s| s.ends_with("/Problem")),
            "{name}: {r}"
        );
        let put_mission = &doc["paths"]["/v1/vehicles/{id}/mission"]["put"]["responses"];
        if status != "400" || name == "BadRequest" {
            assert_eq!(
                put_mission[status]["$ref"],
                format!("#/components/responses/{name}"),
                "PUT mission {status}"
            );
        }
    }
    assert!(doc["components"]["responses"]["Unavailable"]["headers"]["Retry-After"].is_object());
    assert!(doc["components"]["securitySchemes"]["bearerAuth"].is_object());
    // The stateful links of register → mission → observation → plan.
    let links = &doc["paths"]["/v1/vehicles/{id}"]["put"]["responses"]["201"]["links"];
    assert_eq!(links["PutMission"]["operationId"], "putMission");
    assert_eq!(links["PutMission"]["parameters"]["id"], "$request.path.id");
    // Event streams are documented with their typed data.
    let ev = &doc["paths"]["/v1/events"]["get"]["responses"]["200"]["content"];
    assert!(ev["text/event-stream"].is_object(), "{ev}");
}
