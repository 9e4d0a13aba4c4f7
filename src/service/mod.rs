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
//! Scale-out (several instances on one Zenoh prefix): [`ownership`] (which instance
//! replans which vehicle, rendezvous hashing over the live instances) and [`replica`]
//! (last-writer-wins replication of registrations and missions), both driven by the
//! Zenoh transport ([`cluster`]).
//!
//! Also here: [`ui`], the live map page served at `GET /ui`.
//!
//! Beside the flow: [`config`] (flags, file and defaults; plain data, no transport) and
//! [`telemetry`] (metrics).

pub mod cluster;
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
pub mod ownership;
pub mod replica;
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
