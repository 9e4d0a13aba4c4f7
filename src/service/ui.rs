//! `GET /ui`: the live map, one static HTML page with vanilla JavaScript
//! (`src/service/ui.html`, embedded at build time; no build step, no external assets).
//!
//! The page loads `GET /v1/vehicles?trajectories=true` and then follows `GET
//! /v1/events` (over `fetch`, so that it can send the bearer token, which it takes from
//! the URL fragment `#token=…` or an input box), drawing each vehicle at its estimate,
//! its current plan, its mission's target and obstacles (moving ones with their
//! velocity arrows, advanced to the vehicle's estimate time) and its mode. The route
//! itself is open like `/livez`: the page carries no data, every call it makes is a
//! `/v1` call under the usual auth. Tested in headless Chromium by `scripts/ui-test`.

use axum::http::header::{CACHE_CONTROL, CONTENT_TYPE};
use axum::response::{IntoResponse, Response};

/// The page.
pub const PAGE: &str = include_str!("ui.html");

#[utoipa::path(get, path = "/ui", tag = "operations", operation_id = "ui",
    summary = "The live map: vehicles, estimates, plans, targets, obstacles and modes from the event stream (HTML)", security(()),
    responses((status = 200, description = "The page.", content_type = "text/html", body = String)))]
pub(crate) async fn page() -> Response {
    (
        [
            (CONTENT_TYPE, "text/html; charset=utf-8"),
            (CACHE_CONTROL, "no-cache"),
        ],
        PAGE,
    )
        .into_response()
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_page_is_self_contained() {
        let p = super::PAGE;
        assert!(p.starts_with("<!doctype html>"));
        for needle in [
            "/v1/events",
            "/v1/vehicles",
            "Last-Event-ID",
            "polyline",
            "Authorization",
        ] {
            assert!(p.contains(needle), "{needle}");
        }
        // No external scripts or styles: it runs offline, without a build step.
        assert!(!p.contains("src=\"http") && !p.contains("href=\"http"));
    }
}
