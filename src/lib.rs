//! # pursuit
//!
//! Optimal guidance and control of wheeled pursuit vehicles, as a library and a service.
//!
//! Layout (data flows one way: observations → estimate → plan → vehicle):
//! - [`model`]: pursuer state and limits, target motion, obstacles, unicycle integration,
//!   trajectories. Pure.
//! - [`plan`]: the planners of chapters 2–5 behind [`plan::plan`]. Pure.
//! - [`evaluate`]: metrics recomputed from any returned trajectory. Pure.
//! - [`control`], [`estimate`]: tracking controller and observers of chapter 6. Pure.
//! - [`sim`]: the simulated robot (slip, sensors) with a step API. Pure, seeded.
//! - [`study`]: the thesis' case studies as tables and SVG plots.
//! - [`vehicle`]: the vehicle side: tracking the latest plan on a (simulated) robot,
//!   publishing observations over Zenoh, watchdog stop.
//! - [`demo`]: the end-to-end demo behind `pursuit demo`.
//! - [`fleet_bench`]: `pursuit bench fleet`, N simulated vehicles against a real service.
//! - [`fault_bench`]: `pursuit bench faults`, a fleet tracking while faults are injected.
//! - [`wire`]: JSON types of the wire contract.
//! - [`service`]: request handling, per-vehicle actors, HTTP and Zenoh transports.
//! - [`error`]: validation errors that name the offending field.

pub mod control;
pub mod demo;
pub mod error;
pub mod estimate;
pub mod evaluate;
pub mod fault_bench;
pub mod fleet_bench;
pub mod model;
pub mod plan;
pub mod service;
pub mod sim;
pub mod study;
pub mod vehicle;
pub mod wire;

pub use error::ValidationError;
