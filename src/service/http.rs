//! The HTTP transport (axum): thin routes over [`Service`], each registered together with
//! its OpenAPI operation (`utoipa-axum`, see [`super::openapi`]); the document is served
//! at `/openapi.json` and checked in as `api/openapi.json`.
//!
//! Every error is `application/problem+json` with a stable `code`, including axum's own
//! rejections: bodies are taken as raw bytes (and parsed by [`crate::wire::parse_json`]),
//! an oversized body is `413 payload-too-large`, a non-JSON `Content-Type` is
//! `415 unsupported-media-type`, an unknown path `404 not-found`, a wrong method
//! `405 method-not-allowed`. `503` answers carry `Retry-After`; `401` answers carry
//! `WWW-Authenticate: Bearer`. With auth on, every `/v1` route needs
//! `Authorization: Bearer <token>`; `/livez`, `/readyz`, `/metrics`, `/openapi.json` and `/ui`
//! stay open.
//!
//! Layers: a tracing span per request (tower-http `TraceLayer`), request counts and
//! latencies per route into the service's metrics, the body limit.
//!
//! Mission control ([`super::mission`]): mission answers carry `ETag` (the mission's
//! revision); `PUT` / `DELETE /v1/vehicles/{id}/mission` take `If-Match` (`412
//! precondition-failed` on a mismatch; `*` or no header: unconditional).
//! `GET /v1/vehicles` pages with `limit` / `cursor` / `include` ([`ListQuery`]); without
//! any of them it answers the contract's array of every vehicle.

// Problems are returned by value across the transports (the contract type).
#![allow(clippy::result_large_err)]

use super::fleet::{ObserveReply, VehicleView};
use super::handler::Service;
use super::mission::{IfMatch, MissionView};
use super::openapi::{
    ApiDoc, DeleteProblems, ListProblems, MissionDeleteProblems, MissionIfMatch,
    MissionWriteProblems, NotReady, ReadProblems, RegisterProblems, SolveProblems, Status,
    VehicleId, WriteProblems,
};
use super::vehicle_state::{Mission, VehicleConfigMsg};
use crate::wire::{
    InterceptRequest, InterceptResponse, Observation, Plan, PlanRequest, PlanResponse, Problem,
};
use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, QueryRejection};
use axum::extract::{DefaultBodyLimit, MatchedPath, Path, Query, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, Method, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::Router;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::sync::OnceLock;
use std::time::Instant;
use tower_http::trace::TraceLayer;
use utoipa::OpenApi as _;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// The OpenAPI document (paths from the handlers' annotations, schemas from the wire
/// types), as the router registers them ([`super::openapi`]).
pub fn openapi_document() -> utoipa::openapi::OpenApi {
    api_routes().split_for_parts().1
}

/// The served document: [`openapi_document`] as JSON with the operation links added
/// ([`super::openapi::add_links`]); computed once.
pub fn openapi_json() -> &'static Value {
    static DOC: OnceLock<Value> = OnceLock::new();
    DOC.get_or_init(|| {
        let mut doc = serde_json::to_value(openapi_document()).unwrap_or(Value::Null);
        super::openapi::add_links(&mut doc);
        doc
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

#[utoipa::path(post, path = "/v1/intercept-time", tag = "planning", operation_id = "interceptTime",
    summary = "Optimal intercept of a moving target (free or fixed terminal time)",
    request_body = InterceptRequest, security((), ("bearerAuth" = [])),
    responses((status = 200, description = "The intercept (infeasible or unbounded problems are data, `feasible` false with a `reason`).", body = InterceptResponse), SolveProblems))]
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

#[utoipa::path(post, path = "/v1/plan", tag = "planning", operation_id = "plan",
    summary = "Plan a trajectory with one of the planners",
    request_body = PlanRequest, security((), ("bearerAuth" = [])),
    responses((status = 200, description = "The plan; solver outcomes (infeasible, local minimum, not converged) are reported in `status`.", body = PlanResponse), SolveProblems))]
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

/// Default page size of `GET /v1/vehicles` (when paging).
pub const DEFAULT_PAGE: usize = 100;
/// Largest `limit` of `GET /v1/vehicles`.
pub const MAX_PAGE: usize = 1000;
const CURSOR_PREFIX: &str = "v1.";

/// Query of `GET /v1/vehicles`. With none of these the answer is the contract's array
/// of every vehicle (with plans and trajectories); with any of them, one page.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ListQuery {
    /// Page size, 1–1000 (default 100).
    #[param(value_type = Option<u32>, minimum = 1, maximum = 1000)]
    pub limit: Option<String>,
    /// Where to go on: the `next_cursor` of the previous page (opaque).
    #[param(pattern = r"^v1\.([0-9a-f]{2}){1,64}$")]
    pub cursor: Option<String>,
    /// `trajectory`: include each vehicle's current `plan` (with its trajectory);
    /// without it a page leaves plans out.
    #[param(pattern = r"^trajectory$")]
    pub include: Option<String>,
}

/// One page of `GET /v1/vehicles`.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct VehiclePage {
    /// Vehicles sorted by id (without `plan` unless `include=trajectory`).
    pub items: Vec<VehicleView>,
    /// Pass as `cursor` for the next page; `null` on the last page.
    pub next_cursor: Option<String>,
}

/// The answer of `GET /v1/vehicles`: the contract's array (no paging parameter), or a
/// page.
#[derive(Debug, Serialize, utoipa::ToSchema)]
#[serde(untagged)]
#[allow(dead_code)]
enum VehicleListing {
    /// Every vehicle, with plans and trajectories (no `limit`, `cursor` or `include`).
    All(Vec<VehicleView>),
    /// One page.
    Page(VehiclePage),
}

fn bad_parameter(field: &str, detail: impl Into<String>) -> Problem {
    let mut p = Problem::new(400, "invalid-parameter", "Invalid parameter", detail);
    p.field = Some(field.into());
    p
}

/// The opaque cursor that continues after vehicle `id`.
fn cursor_after(id: &str) -> String {
    let mut c = String::from(CURSOR_PREFIX);
    for b in id.bytes() {
        c.push_str(&format!("{b:02x}"));
    }
    c
}

/// The vehicle id a cursor continues after.
fn parse_cursor(c: &str) -> Result<String, Problem> {
    let bad = || {
        bad_parameter(
            "cursor",
            "not a cursor of this service (pass `next_cursor` back as is)",
        )
    };
    let hex = c.strip_prefix(CURSOR_PREFIX).ok_or_else(bad)?;
    if hex.is_empty() || hex.len() % 2 != 0 {
        return Err(bad());
    }
    let bytes = (0..hex.len())
        .step_by(2)
        .map(|i| {
            hex.get(i..i + 2)
                .and_then(|h| u8::from_str_radix(h, 16).ok())
        })
        .collect::<Option<Vec<u8>>>()
        .ok_or_else(bad)?;
    let id = String::from_utf8(bytes).map_err(|_| bad())?;
    crate::wire::validate_vehicle_id(&id).map_err(|_| bad())?;
    Ok(id)
}

/// Parses the listing query: `None` for the contract's unpaged form, else (after,
/// limit, trajectories).
fn parse_listing(
    q: Result<Query<ListQuery>, QueryRejection>,
) -> Result<Option<(Option<String>, usize, bool)>, Problem> {
    let Query(q) = q.map_err(|e| bad_parameter("query", e.body_text()))?;
    if q.limit.is_none() && q.cursor.is_none() && q.include.is_none() {
        return Ok(None);
    }
    let limit = match &q.limit {
        None => DEFAULT_PAGE,
        Some(l) => l
            .trim()
            .parse::<usize>()
            .ok()
            .filter(|n| (1..=MAX_PAGE).contains(n))
            .ok_or_else(|| {
                bad_parameter(
                    "limit",
                    format!("an integer from 1 to {MAX_PAGE}, got `{l}`"),
                )
            })?,
    };
    let after = q.cursor.as_deref().map(parse_cursor).transpose()?;
    let mut trajectories = false;
    if let Some(inc) = &q.include {
        for part in inc.split(',') {
            match part.trim() {
                "trajectory" => trajectories = true,
                other => {
                    return Err(bad_parameter(
                        "include",
                        format!("unknown `{other}` (known: `trajectory`)"),
                    ))
                }
            }
        }
    }
    Ok(Some((after, limit, trajectories)))
}

#[utoipa::path(get, path = "/v1/vehicles", tag = "vehicles", operation_id = "listVehicles",
    summary = "The registered vehicles, sorted by id; paged with `limit` / `cursor`",
    description = "Without `limit`, `cursor` or `include`: the contract's array of every vehicle, each with its plan and trajectory. With any of them: one page `{items, next_cursor}` of at most `limit` vehicles (default 100, at most 1000) whose `plan` is left out unless `include=trajectory`; follow `next_cursor` until it is `null`. Paging is by id (keyset): a vehicle registered for the whole walk is seen exactly once, whatever is added or removed meanwhile.",
    params(ListQuery), security((), ("bearerAuth" = [])),
    responses((status = 200, description = "The vehicles (array), or one page.", body = VehicleListing), ListProblems))]
async fn list_vehicles(
    State(s): State<Service>,
    query: Result<Query<ListQuery>, QueryRejection>,
) -> Answer {
    let r = parse_listing(query).and_then(|paging| match paging {
        None => s.list_vehicles(),
        Some((after, limit, trajectories)) => {
            let (items, more) = s.vehicle_page(after.as_deref(), limit, trajectories);
            let next_cursor = if more {
                items.last().map(|v| cursor_after(&v.id))
            } else {
                None
            };
            serde_json::to_value(VehiclePage { items, next_cursor })
                .map_err(|e| Problem::new(500, "internal", "Internal error", e.to_string()))
        }
    });
    ok(&s, r)
}

#[utoipa::path(put, path = "/v1/vehicles/{id}", tag = "vehicles", operation_id = "putVehicle",
    summary = "Register or replace a vehicle (persisted before the answer)",
    description = "Replacing a vehicle keeps its mission; the next plan is a cold start (a new observer when its configuration changed).",
    params(VehicleId), request_body = VehicleConfigMsg, security((), ("bearerAuth" = [])),
    responses((status = 200, description = "Replaced.", body = VehicleView),
        (status = 201, description = "Created.", body = VehicleView), RegisterProblems))]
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

#[utoipa::path(get, path = "/v1/vehicles/{id}", tag = "vehicles", operation_id = "getVehicle",
    summary = "One vehicle", params(VehicleId), security((), ("bearerAuth" = [])),
    responses((status = 200, description = "The vehicle.", body = VehicleView), ReadProblems))]
async fn get_vehicle(State(s): State<Service>, id: IdPath) -> Answer {
    let r = id_of(id).and_then(|id| s.get_vehicle(&id));
    ok(&s, r)
}

#[utoipa::path(delete, path = "/v1/vehicles/{id}", tag = "vehicles", operation_id = "deleteVehicle",
    summary = "Remove a vehicle and its mission",
    description = "Removed from the database first; a final `stopped` plan is published (Zenoh) when its link was up. Answers the vehicle as it was.",
    params(VehicleId), security((), ("bearerAuth" = [])),
    responses((status = 200, description = "The removed vehicle.", body = VehicleView), DeleteProblems))]
async fn delete_vehicle(State(s): State<Service>, id: IdPath) -> Answer {
    let r = match id_of(id) {
        Ok(id) => s.delete_vehicle(&id).await,
        Err(p) => Err(p),
    };
    ok(&s, r)
}

/// The `If-Match` precondition of a request (`None`: no header).
fn if_match(headers: &HeaderMap) -> Result<Option<IfMatch>, Problem> {
    let mut values = Vec::new();
    for v in headers.get_all(header::IF_MATCH) {
        values.push(v.to_str().map_err(|_| {
            let mut p = Problem::new(
                400,
                "invalid-parameter",
                "Invalid parameter",
                "If-Match is not visible ASCII",
            );
            p.field = Some("If-Match".into());
            p
        })?);
    }
    if values.is_empty() {
        return Ok(None);
    }
    IfMatch::parse(&values.join(",")).map(Some)
}

/// A mission answer: the JSON with its `ETag` header (from its `etag`).
struct MissionAnswer(Result<Value, Problem>, u64);

impl IntoResponse for MissionAnswer {
    fn into_response(self) -> Response {
        let etag = self
            .0
            .as_ref()
            .ok()
            .and_then(|v| v.get("etag"))
            .and_then(Value::as_str)
            .and_then(|e| HeaderValue::from_str(e).ok());
        let mut r = Answer(self.0.map(|v| (StatusCode::OK, v)), self.1).into_response();
        if let Some(e) = etag {
            r.headers_mut().insert(header::ETAG, e);
        }
        r
    }
}

#[utoipa::path(put, path = "/v1/vehicles/{id}/mission", tag = "vehicles", operation_id = "putMission",
    summary = "Set the vehicle's mission (persisted before the answer); the next plan is a cold start",
    description = "Answers the mission with its status (`pending`), revision and `ETag`. With `If-Match` the write happens only when the mission's current `ETag` is one of those given (`412 precondition-failed` otherwise, nothing changed); the `ETag` of a cancelled mission (the cancel's answer) also matches, until the next write.",
    params(VehicleId, MissionIfMatch), request_body = Mission, security((), ("bearerAuth" = [])),
    responses((status = 200, description = "The mission.", body = MissionView,
        headers(("ETag" = String, description = "The mission's revision as a strong entity tag (`\"m12\"`)."))),
        MissionWriteProblems))]
async fn put_mission(
    State(s): State<Service>,
    id: IdPath,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> MissionAnswer {
    let r = async {
        let id = id_of(id)?;
        let cond = if_match(&headers)?;
        let b = json_body(&headers, body)?;
        s.put_mission_if(&id, &b, cond.as_ref()).await
    }
    .await;
    MissionAnswer(r, s.config().limits.retry_after)
}

#[utoipa::path(delete, path = "/v1/vehicles/{id}/mission", tag = "vehicles", operation_id = "cancelMission",
    summary = "Cancel the mission: the vehicle stops (a `stopped` plan at once) and stays registered",
    description = "Removed from the database first; a `mission` event with status `cancelled` follows. Until a new mission is set every plan is `stopped`; targets in the vehicle's observations do not bring the mission back. Answers the cancelled mission (status `cancelled`; its `ETag` is the cancel's revision). With `If-Match`: only when the mission's current `ETag` is one of those given (`412` otherwise).",
    params(VehicleId, MissionIfMatch), security((), ("bearerAuth" = [])),
    responses((status = 200, description = "The cancelled mission.", body = MissionView,
        headers(("ETag" = String, description = "The cancel's revision as a strong entity tag."))),
        MissionDeleteProblems))]
async fn cancel_mission(State(s): State<Service>, id: IdPath, headers: HeaderMap) -> MissionAnswer {
    let r = async {
        let id = id_of(id)?;
        let cond = if_match(&headers)?;
        s.cancel_mission_if(&id, cond.as_ref()).await
    }
    .await;
    MissionAnswer(r, s.config().limits.retry_after)
}

#[utoipa::path(get, path = "/v1/vehicles/{id}/mission", tag = "vehicles", operation_id = "getMission",
    summary = "The vehicle's mission, with its status, `eta` and history", params(VehicleId), security((), ("bearerAuth" = [])),
    responses((status = 200, description = "The mission.", body = MissionView,
        headers(("ETag" = String, description = "The mission's revision as a strong entity tag (`\"m12\"`): send it as `If-Match` to write conditionally."))),
        ReadProblems))]
async fn get_mission(State(s): State<Service>, id: IdPath) -> MissionAnswer {
    let r = id_of(id).and_then(|id| s.get_mission(&id));
    MissionAnswer(r, s.config().limits.retry_after)
}

#[utoipa::path(post, path = "/v1/vehicles/{id}/observations", tag = "vehicles", operation_id = "observe",
    summary = "Feed one observation; answers the new estimate and the current plan",
    description = "Updates the vehicle's observer. When the observation makes a replan due (once per update period) the answer waits for that plan (bounded by the solve deadline) and carries it; otherwise it carries the current plan (omitted before the first). Over Zenoh an unknown vehicle is registered with the default configuration; over HTTP it is `404`.",
    params(VehicleId), request_body = Observation, security((), ("bearerAuth" = [])),
    responses((status = 200, description = "The estimate and plan.", body = ObserveReply), WriteProblems))]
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

#[utoipa::path(get, path = "/v1/vehicles/{id}/plan", tag = "vehicles", operation_id = "getPlan",
    summary = "The vehicle's current plan (`seq` 0, `stopped`, empty before the first)", params(VehicleId), security((), ("bearerAuth" = [])),
    responses((status = 200, description = "The plan.", body = Plan), ReadProblems))]
async fn get_plan(State(s): State<Service>, id: IdPath) -> Answer {
    let r = id_of(id).and_then(|id| s.get_plan(&id));
    ok(&s, r)
}

#[utoipa::path(get, path = "/livez", tag = "operations", operation_id = "livez",
    summary = "Liveness (always open, answers while every core is solving)", security(()),
    responses((status = 200, description = "Alive.", body = Status)))]
async fn livez() -> Response {
    json_response(StatusCode::OK, &serde_json::json!({"status": "alive"}))
}

#[utoipa::path(get, path = "/readyz", tag = "operations", operation_id = "readyz",
    summary = "Readiness (database open, not shutting down)", security(()),
    responses((status = 200, description = "Ready.", body = Status), NotReady))]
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

#[utoipa::path(get, path = "/metrics", tag = "operations", operation_id = "metrics",
    summary = "Prometheus metrics",
    description = "`pursuit_http_requests_total{route,method,status}`, `pursuit_http_request_duration_seconds{route,method}` (histogram), `pursuit_solve_duration_seconds{planner,source}` (histogram; `source` is `request` or `replan`, `planner` is `intercept-time` for that endpoint), `pursuit_solves_total{planner,source,outcome}`, `pursuit_vehicles{mode}`, `pursuit_replans_total{mode}`, `pursuit_deadline_misses_total{source}`, `pursuit_link_losses_total{cause}` (`liveliness`, `timeout`), `pursuit_observations_total{outcome}` (`accepted`, `rejected`, `dropped`), `pursuit_store_skipped_entries`, `pursuit_replan_stage_seconds{stage}` (histogram; `queue`, `solve`, `serialize`, `publish`, `total`), `pursuit_replan_solve_seconds{start}` (histogram; `warm` or `cold`).",
    security(()),
    responses((status = 200, description = "Prometheus text exposition format 0.0.4.", body = String, content_type = "text/plain")))]
async fn metrics(State(s): State<Service>) -> Response {
    let mut r = s.metrics_text().into_response();
    r.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"),
    );
    r
}

#[utoipa::path(get, path = "/openapi.json", tag = "operations", operation_id = "openapi",
    summary = "This document, as JSON", security(()),
    responses((status = 200, description = "The OpenAPI document.", body = Object)))]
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

/// The `/v1` routes (authenticated) and the open ones, with their documentation.
fn route_sets() -> (OpenApiRouter<Service>, OpenApiRouter<Service>) {
    let v1 = OpenApiRouter::new()
        .routes(routes!(intercept_time))
        .routes(routes!(plan))
        .routes(routes!(list_vehicles))
        .routes(routes!(put_vehicle, get_vehicle, delete_vehicle))
        .routes(routes!(put_mission, get_mission, cancel_mission))
        .routes(routes!(observe))
        .routes(routes!(get_plan))
        .routes(routes!(super::sse::all_events))
        .routes(routes!(super::sse::vehicle_events));
    let open = OpenApiRouter::new()
        .routes(routes!(livez))
        .routes(routes!(readyz))
        .routes(routes!(metrics))
        .routes(routes!(openapi))
        .routes(routes!(super::ui::page));
    (v1, open)
}

/// Every route with its documentation, without layers (for the document).
fn api_routes() -> OpenApiRouter<Service> {
    let (v1, open) = route_sets();
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .merge(v1)
        .merge(open)
}

/// The HTTP application of `service`.
pub fn router(service: Service) -> Router {
    let (v1, open) = route_sets();
    let v1 = v1.route_layer(middleware::from_fn_with_state(service.clone(), auth));
    let (app, _) = OpenApiRouter::with_openapi(ApiDoc::openapi())
        .merge(v1)
        .merge(open)
        .split_for_parts();
    let limit = service.config().limits.max_body_bytes;
    app.fallback(not_found)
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
