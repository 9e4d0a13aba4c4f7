//! The HTTP transport (axum): thin routes over [`Service`], documented in
//! `api/openapi.yaml` (served as JSON at `/openapi.json`).
//!
//! Every error is `application/problem+json` with a stable `code`, including axum's own
//! rejections: bodies are taken as raw bytes (and parsed by [`crate::wire::parse_json`]),
//! an oversized body is `413 payload-too-large`, a non-JSON `Content-Type` is
//! `415 unsupported-media-type`, an unknown path `404 not-found`, a wrong method
//! `405 method-not-allowed`. `503` answers carry `Retry-After`; `401` answers carry
//! `WWW-Authenticate: Bearer`. With auth on, every `/v1` route needs
//! `Authorization: Bearer <token>`; `/livez`, `/readyz`, `/metrics` and `/openapi.json`
//! stay open.
//!
//! Layers: a tracing span per request (tower-http `TraceLayer`), request counts and
//! latencies per route into the service's metrics, the body limit.

// Problems are returned by value across the transports (the contract type).
#![allow(clippy::result_large_err)]

use super::handler::Service;
use crate::wire::Problem;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, MatchedPath, Path, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, Method, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post, put};
use axum::Router;
use serde_json::Value;
use std::sync::OnceLock;
use std::time::Instant;
use tower_http::trace::TraceLayer;

/// Every route the server answers, `(method, path)` in OpenAPI path syntax. A test
/// checks this list against `api/openapi.yaml` both ways.
pub const ROUTES: &[(&str, &str)] = &[
    ("POST", "/v1/intercept-time"),
    ("POST", "/v1/plan"),
    ("GET", "/v1/vehicles"),
    ("PUT", "/v1/vehicles/{id}"),
    ("GET", "/v1/vehicles/{id}"),
    ("DELETE", "/v1/vehicles/{id}"),
    ("PUT", "/v1/vehicles/{id}/mission"),
    ("GET", "/v1/vehicles/{id}/mission"),
    ("POST", "/v1/vehicles/{id}/observations"),
    ("GET", "/v1/vehicles/{id}/plan"),
    ("GET", "/livez"),
    ("GET", "/readyz"),
    ("GET", "/metrics"),
    ("GET", "/openapi.json"),
];

/// The OpenAPI document (YAML source).
pub const OPENAPI_YAML: &str = include_str!("../../api/openapi.yaml");

/// The OpenAPI document as JSON (parsed once).
pub fn openapi_json() -> &'static Value {
    static DOC: OnceLock<Value> = OnceLock::new();
    DOC.get_or_init(|| {
        serde_yaml::from_str::<Value>(OPENAPI_YAML).unwrap_or_else(|e| {
            serde_json::json!({"openapi": "3.1.0", "info": {"title": "pursuit",
                "version": env!("CARGO_PKG_VERSION"), "description": format!("api/openapi.yaml does not parse: {e}")},
                "paths": {}})
        })
    })
}

/// A problem as an HTTP response.
pub fn problem_response(p: &Problem, retry_after: u64) -> Response {
    let status = StatusCode::from_u16(p.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
    let body = serde_json::to_vec(p).unwrap_or_default();
    let mut r = (status, body).into_response();
    let h = r.headers_mut();
    h.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/problem+json"),
    );
    if status == StatusCode::SERVICE_UNAVAILABLE {
        h.insert(header::RETRY_AFTER, HeaderValue::from(retry_after));
    }
    if status == StatusCode::UNAUTHORIZED {
        h.insert(
            header::WWW_AUTHENTICATE,
            HeaderValue::from_static("Bearer realm=\"pursuit\""),
        );
    }
    r
}

fn json_response(status: StatusCode, v: &Value) -> Response {
    let body = serde_json::to_vec(v).unwrap_or_default();
    let mut r = (status, body).into_response();
    r.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    r
}

struct Answer(Result<(StatusCode, Value), Problem>, u64);

impl IntoResponse for Answer {
    fn into_response(self) -> Response {
        match self.0 {
            Ok((s, v)) => json_response(s, &v),
            Err(p) => problem_response(&p, self.1),
        }
    }
}

fn ok(s: &Service, r: Result<Value, Problem>) -> Answer {
    Answer(
        r.map(|v| (StatusCode::OK, v)),
        s.config().limits.retry_after,
    )
}

/// The body of a JSON request: rejects non-JSON content types (415) and oversized or
/// unreadable bodies (413 / 400) as problems.
fn json_body(headers: &HeaderMap, body: Result<Bytes, BytesRejection>) -> Result<Bytes, Problem> {
    if let Some(ct) = headers.get(header::CONTENT_TYPE) {
        let ct = ct.to_str().unwrap_or("").to_ascii_lowercase();
        let mime = ct.split(';').next().unwrap_or("").trim();
        if !(mime == "application/json" || mime.ends_with("+json") || mime.is_empty()) {
            return Err(Problem::new(
                415,
                "unsupported-media-type",
                "Unsupported media type",
                format!("expected application/json, got `{mime}`"),
            ));
        }
    }
    body.map_err(|r| {
        if r.status() == StatusCode::PAYLOAD_TOO_LARGE {
            Problem::new(
                413,
                "payload-too-large",
                "Payload too large",
                "the request body exceeds the configured limit (max_body_bytes)",
            )
        } else {
            Problem::new(400, "bad-request", "Bad request", r.body_text())
        }
    })
}

type IdPath = Result<Path<String>, axum::extract::rejection::PathRejection>;

fn id_of(p: IdPath) -> Result<String, Problem> {
    p.map(|Path(id)| id).map_err(|e| {
        let mut pr = Problem::new(422, "invalid-field", "Invalid field", e.body_text());
        pr.field = Some("id".into());
        pr
    })
}

async fn intercept_time(
    State(s): State<Service>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Answer {
    let r = match json_body(&headers, body) {
        Ok(b) => s.intercept_time(&b).await,
        Err(p) => Err(p),
    };
    ok(&s, r)
}

async fn plan(
    State(s): State<Service>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Answer {
    let r = match json_body(&headers, body) {
        Ok(b) => s.plan(&b).await,
        Err(p) => Err(p),
    };
    ok(&s, r)
}

async fn list_vehicles(State(s): State<Service>) -> Answer {
    let r = s.list_vehicles();
    ok(&s, r)
}

async fn put_vehicle(
    State(s): State<Service>,
    id: IdPath,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Answer {
    let r = async {
        let id = id_of(id)?;
        let b = json_body(&headers, body)?;
        let (created, v) = s.put_vehicle(&id, &b).await?;
        Ok((
            if created {
                StatusCode::CREATED
            } else {
                StatusCode::OK
            },
            v,
        ))
    }
    .await;
    Answer(r, s.config().limits.retry_after)
}

async fn get_vehicle(State(s): State<Service>, id: IdPath) -> Answer {
    let r = id_of(id).and_then(|id| s.get_vehicle(&id));
    ok(&s, r)
}

async fn delete_vehicle(State(s): State<Service>, id: IdPath) -> Answer {
    let r = match id_of(id) {
        Ok(id) => s.delete_vehicle(&id).await,
        Err(p) => Err(p),
    };
    ok(&s, r)
}

async fn put_mission(
    State(s): State<Service>,
    id: IdPath,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Answer {
    let r = async {
        let id = id_of(id)?;
        let b = json_body(&headers, body)?;
        s.put_mission(&id, &b).await
    }
    .await;
    ok(&s, r)
}

async fn get_mission(State(s): State<Service>, id: IdPath) -> Answer {
    let r = id_of(id).and_then(|id| s.get_mission(&id));
    ok(&s, r)
}

async fn observe(
    State(s): State<Service>,
    id: IdPath,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Answer {
    let r = async {
        let id = id_of(id)?;
        let b = json_body(&headers, body)?;
        s.observe(&id, &b, false).await
    }
    .await;
    ok(&s, r)
}

async fn get_plan(State(s): State<Service>, id: IdPath) -> Answer {
    let r = id_of(id).and_then(|id| s.get_plan(&id));
    ok(&s, r)
}

async fn livez() -> Response {
    json_response(StatusCode::OK, &serde_json::json!({"status": "alive"}))
}

async fn readyz(State(s): State<Service>) -> Response {
    if s.ready() {
        json_response(StatusCode::OK, &serde_json::json!({"status": "ready"}))
    } else {
        problem_response(
            &Problem::new(
                503,
                "not-ready",
                "Not ready",
                "the service is shutting down",
            ),
            s.config().limits.retry_after,
        )
    }
}

async fn metrics(State(s): State<Service>) -> Response {
    let mut r = s.metrics_text().into_response();
    r.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"),
    );
    r
}

async fn openapi() -> Response {
    json_response(StatusCode::OK, openapi_json())
}

async fn not_found(method: Method, uri: axum::http::Uri) -> Response {
    problem_response(
        &Problem::new(
            404,
            "not-found",
            "Not found",
            format!("no route for {method} {}", uri.path()),
        ),
        0,
    )
}

async fn method_not_allowed(method: Method, uri: axum::http::Uri) -> Response {
    problem_response(
        &Problem::new(
            405,
            "method-not-allowed",
            "Method not allowed",
            format!("{method} is not allowed on {}", uri.path()),
        ),
        0,
    )
}

async fn auth(State(s): State<Service>, req: Request, next: Next) -> Response {
    let header = req
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|h| h.to_str().ok());
    match s.authorize(header) {
        Ok(()) => next.run(req).await,
        Err(p) => problem_response(&p, s.config().limits.retry_after),
    }
}

async fn record(State(s): State<Service>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |m| m.as_str().to_string());
    let method = req.method().as_str().to_string();
    let start = Instant::now();
    let resp = next.run(req).await;
    s.telemetry()
        .http_request(&route, &method, resp.status().as_u16(), start.elapsed());
    resp
}

/// The HTTP application of `service`.
pub fn router(service: Service) -> Router {
    let v1 = Router::new()
        .route("/v1/intercept-time", post(intercept_time))
        .route("/v1/plan", post(plan))
        .route("/v1/vehicles", get(list_vehicles))
        .route(
            "/v1/vehicles/{id}",
            put(put_vehicle).get(get_vehicle).delete(delete_vehicle),
        )
        .route(
            "/v1/vehicles/{id}/mission",
            put(put_mission).get(get_mission),
        )
        .route("/v1/vehicles/{id}/observations", post(observe))
        .route("/v1/vehicles/{id}/plan", get(get_plan))
        .route_layer(middleware::from_fn_with_state(service.clone(), auth));
    let open = Router::new()
        .route("/livez", get(livez))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .route("/openapi.json", get(openapi));
    let limit = service.config().limits.max_body_bytes;
    v1.merge(open)
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(middleware::from_fn_with_state(service.clone(), record))
        .layer(DefaultBodyLimit::max(limit))
        .layer(TraceLayer::new_for_http())
        .with_state(service)
}

/// Serves `service` on `listener` until `shutdown` resolves (graceful: in-flight
/// requests finish).
///
/// # Errors
/// IO errors of the listener.
pub async fn serve(
    listener: tokio::net::TcpListener,
    service: Service,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    axum::serve(listener, router(service))
        .with_graceful_shutdown(shutdown)
        .await
}
