//! The planning service. The flow is one-way, top to bottom:
//!
//! - [`server`]: `pursuit serve` ([`server::run`]) opens the service and starts its
//!   transports;
//! - transports, thin over the handler: HTTP ([`http`], axum, with [`sse`] and
//!   [`openapi`]) and Zenoh ([`zenoh`]);
//! - [`handler`]: the one request-handling layer ([`Service`]), persistence of
//!   registrations and missions ([`store`], redb), the live event bus ([`events`]);
//! - [`fleet`]: the per-vehicle actors, solving through the [`scheduler`] and
//!   publishing [`outputs`];
//! - [`vehicle_state`]: the pure per-vehicle state machine, with [`mission`] (mission
//!   status, history and revisions: `ETag` / `If-Match`).
//!
//! Also here: [`ui`], the live map page served at `GET /ui`.
//!
//! Beside the flow: [`config`] (flags, file and defaults; plain data, no transport) and
//! [`telemetry`] (metrics).

pub mod config;
pub mod events;
#[cfg(test)]
mod fault_tests;
pub mod fleet;
pub mod handler;
pub mod http;
pub mod mission;
pub mod openapi;
pub mod outputs;
pub mod scheduler;
pub mod server;
pub mod sse;
pub mod store;
pub mod telemetry;
pub mod ui;
pub mod vehicle_state;
pub mod zenoh;

pub use config::ServiceConfig;
pub use handler::{Output, Service};
