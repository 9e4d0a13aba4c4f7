//! The planning service (being written).

pub mod config;
