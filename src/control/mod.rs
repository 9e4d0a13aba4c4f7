//! Closed-loop trajectory tracking (chapter 6): the feedback controller that stabilises
//! an open-loop plan from the estimated state.
//!
//! - [`tracking`]: [`TrackingController`], robot-frame error, linearised error dynamics,
//!   gains by pole placement of `A − BK` from one knob ([`TrackingGains`]), and the
//!   slip feed-forward ([`SlipFeedForward`]) that corrects the command for the estimated
//!   wheel slip.

pub mod tracking;

pub use tracking::{SlipFeedForward, TrackingController, TrackingError, TrackingGains};
