//! The planning service: one request-handling layer ([`handler`]) with per-vehicle
//! actors ([`fleet`] over the pure state machine of [`vehicle_state`]), persistence of
//! registrations and missions ([`store`], redb), metrics ([`telemetry`]), and thin
//! transports over it: HTTP ([`http`], axum) and Zenoh ([`zenoh`]). [`config`] holds
//! the `pursuit serve` flags and [`config::run`]; [`ui`] the live map page.

pub mod config;
pub mod events;
pub mod fleet;
pub mod handler;
pub mod http;
pub mod openapi;
pub mod sse;
pub mod store;
pub mod telemetry;
pub mod ui;
pub mod vehicle_state;
pub mod zenoh;

pub use config::ServiceConfig;
pub use handler::{Output, Service};
