//! The HTTP side of the live events ([`super::events`]): `GET /v1/events` and
//! `GET /v1/vehicles/{id}/events` as `text/event-stream`.
//!
//! Each SSE message has `id:` (the event id), `event:` (its type) and one `data:` line
//! of JSON. A client resumes with the standard `Last-Event-ID` header (browsers'
//! `EventSource` sends it on reconnect) or `?last_event_id=` and may filter with
//! `?types=plan,mode`. Heartbeats are comments (`: heartbeat`) every
//! [`super::events::HEARTBEAT`]. The stream ends when the client falls too far behind
//! (it reconnects and resumes) and when the service shuts down.

// Problems are returned by value across the transports (the contract type).
#![allow(clippy::result_large_err)]

use super::events::{EstimateEvent, GapEvent, LinkEvent, MissionEvent, ModeEvent, HEARTBEAT};
use super::handler::Service;
use super::http::problem_response;
use super::openapi::{ListProblems, ReadProblems, VehicleId};
use crate::wire::{Plan, Problem};
use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use axum::http::HeaderMap;
use axum::response::sse::{Event as SseEvent, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use std::convert::Infallible;
use utoipa::{IntoParams, ToSchema};

/// The event types a client can ask for.
pub const EVENT_TYPES: [&str; 6] = ["plan", "mode", "estimate", "link", "mission", "gap"];

/// Query of the event streams.
#[derive(Debug, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct EventQuery {
    /// Comma-separated event types to receive (`plan`, `mode`, `estimate`, `link`,
    /// `mission`); default all. `gap` is always sent.
    #[param(
        pattern = r"^(plan|mode|estimate|link|mission|gap)(,(plan|mode|estimate|link|mission|gap))*$"
    )]
    pub types: Option<String>,
    /// Resume after this event id (as the `Last-Event-ID` header; the header wins).
    pub last_event_id: Option<u64>,
}

/// The `data` of an event, by `event:` type (documentation only: each message carries
/// exactly one of these).
#[derive(Debug, ToSchema)]
#[allow(dead_code)]
// A schema only (never constructed): the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
pub enum EventData {
    /// `event: plan`.
    #[schema(rename = "plan")]
    Plan(Plan),
    /// `event: mode`.
    #[schema(rename = "mode")]
    Mode(ModeEvent),
    /// `event: estimate` (throttled per vehicle).
    #[schema(rename = "estimate")]
    Estimate(EstimateEvent),
    /// `event: link`.
    #[schema(rename = "link")]
    Link(LinkEvent),
    /// `event: mission`.
    #[schema(rename = "mission")]
    Mission(MissionEvent),
    /// `event: gap`.
    #[schema(rename = "gap")]
    Gap(GapEvent),
}

fn invalid(field: &str, detail: String) -> Problem {
    let mut p = Problem::new(422, "invalid-field", "Invalid field", detail);
    p.field = Some(field.into());
    p
}

/// Parses the filter and the resume point.
fn parse(
    headers: &HeaderMap,
    query: Result<Query<EventQuery>, QueryRejection>,
) -> Result<(Option<Vec<String>>, Option<u64>), Problem> {
    let Query(q) = query.map_err(|e| invalid("query", e.body_text()))?;
    let types = match q.types {
        None => None,
        Some(t) => {
            let list: Vec<String> = t.split(',').map(|s| s.trim().to_string()).collect();
            if let Some(bad) = list.iter().find(|s| !EVENT_TYPES.contains(&s.as_str())) {
                return Err(invalid(
                    "types",
                    format!(
                        "unknown event type `{bad}` (one of {})",
                        EVENT_TYPES.join(", ")
                    ),
                ));
            }
            Some(list)
        }
    };
    let header = match headers.get("last-event-id") {
        None => None,
        Some(v) => Some(
            v.to_str()
                .ok()
                .and_then(|s| s.trim().parse::<u64>().ok())
                .ok_or_else(|| {
                    invalid(
                        "Last-Event-ID",
                        "must be an event id (a non-negative integer)".into(),
                    )
                })?,
        ),
    };
    Ok((types, header.or(q.last_event_id)))
}

fn stream(
    s: &Service,
    vehicle: Option<String>,
    types: Option<Vec<String>>,
    last_event_id: Option<u64>,
) -> Response {
    let sub = s.events().subscribe(last_event_id);
    let events = futures_util::stream::unfold(sub, move |mut sub| {
        let (vehicle, types) = (vehicle.clone(), types.clone());
        async move {
            loop {
                let e = sub.next().await?;
                let wanted = e.kind == "gap"
                    || (vehicle.as_deref().is_none_or(|v| v == e.vehicle)
                        && types.as_ref().is_none_or(|t| t.iter().any(|k| k == e.kind)));
                if wanted {
                    let msg = SseEvent::default()
                        .id(e.id.to_string())
                        .event(e.kind)
                        .data(&*e.data);
                    return Some((Ok::<_, Infallible>(msg), sub));
                }
            }
        }
    });
    let mut r = Sse::new(events)
        .keep_alive(KeepAlive::new().interval(HEARTBEAT).text("heartbeat"))
        .into_response();
    // Proxies must not buffer the stream.
    r.headers_mut().insert(
        "x-accel-buffering",
        axum::http::HeaderValue::from_static("no"),
    );
    r
}

/// `GET /v1/events`.
#[utoipa::path(get, path = "/v1/events", tag = "events", operation_id = "events",
    summary = "Live events of every vehicle (server-sent events)",
    description = "`text/event-stream`: each message has `id`, `event` (`plan`, `mode`, `estimate` (throttled to one per 0.2 s per vehicle), `link`, `mission`, `gap`) and one line of JSON `data` (`EventData`, by type). Resume with `Last-Event-ID` (the last 4096 events are kept; older resume points get a `gap` event first). Heartbeat comments every 5 s. A client that falls 512 events behind is disconnected (reconnect and resume). Without `Last-Event-ID` only new events are sent.",
    params(EventQuery, ("Last-Event-ID" = Option<u64>, Header, description = "Resume after this event id.")),
    security((), ("bearerAuth" = [])),
    responses((status = 200, description = "The event stream.", content_type = "text/event-stream", body = EventData), ListProblems))]
pub async fn all_events(
    State(s): State<Service>,
    headers: HeaderMap,
    query: Result<Query<EventQuery>, QueryRejection>,
) -> Response {
    match parse(&headers, query) {
        Ok((types, last)) => stream(&s, None, types, last),
        Err(p) => problem_response(&p, s.config().limits.retry_after),
    }
}

/// `GET /v1/vehicles/{id}/events`.
#[utoipa::path(get, path = "/v1/vehicles/{id}/events", tag = "events", operation_id = "vehicleEvents",
    summary = "Live events of one vehicle (server-sent events)",
    description = "As `/v1/events`, only this vehicle's events (and `gap`). `404` when the vehicle is not registered when the stream opens.",
    params(VehicleId, EventQuery, ("Last-Event-ID" = Option<u64>, Header, description = "Resume after this event id.")),
    security((), ("bearerAuth" = [])),
    responses((status = 200, description = "The event stream.", content_type = "text/event-stream", body = EventData), ReadProblems))]
pub async fn vehicle_events(
    State(s): State<Service>,
    id: Result<Path<String>, PathRejection>,
    headers: HeaderMap,
    query: Result<Query<EventQuery>, QueryRejection>,
) -> Response {
    let r = id
        .map_err(|e| invalid("id", e.body_text()))
        .and_then(|Path(id)| {
            s.vehicle(&id)?;
            let (types, last) = parse(&headers, query)?;
            Ok((id, types, last))
        });
    match r {
        Ok((id, types, last)) => stream(&s, Some(id), types, last),
        Err(p) => problem_response(&p, s.config().limits.retry_after),
    }
}
