//! Mission control: a mission's `status` and `eta`, its bounded `history`, and its
//! revision (`ETag` / `If-Match`).
//!
//! **Status** (derived by the pure state machine, [`super::vehicle_state`], from the
//! plans it makes for the mission):
//! - `pending`: no plan pursues the mission yet: just set (or restored after a
//!   restart), or the link was lost and the vehicle is braking until it is heard again;
//! - `intercepting`: the current plan closes on the target (or goal); `eta` is its
//!   predicted intercept;
//! - `tracking`: a replan found the vehicle within the capture radius
//!   (`options.capture_radius`) of the mission's target: it follows it. Stays
//!   `tracking` for this mission while its plans are feasible;
//! - `done`: the mission's end condition holds: a `goal` was reached (within the capture
//!   radius), or a `target` was tracked for `track_for` seconds (vehicle clock) after
//!   its capture. A target mission without `track_for` never ends by itself. From then
//!   on the vehicle gets a `stopped` (braking) plan and the mission stays `done` until
//!   it is replaced or cancelled;
//! - `infeasible`: the current plan for the mission is `infeasible` (the planner found
//!   no plan, or rejected the scene); the next feasible plan leaves it;
//! - `cancelled`: `DELETE /v1/vehicles/{id}/mission` (or a `null` mission over Zenoh).
//!   Terminal: the mission is gone (`GET` answers `404`); the cancel's answer and its
//!   `mission` event carry it last.
//!
//! **`eta`**: the current plan's predicted intercept as an absolute **vehicle-clock**
//! time (s, the time base of `Observation.t` and `Plan.t0`): `plan.t0 + t_intercept`.
//! `null` when the current plan predicts none (`pending`, `infeasible`, `done`, a
//! planner that reports no intercept time).
//!
//! **History**: the status transitions of the current mission, oldest first, at most
//! [`MAX_HISTORY`] (older ones are dropped and counted in `history_dropped`), each with
//! the vehicle-clock time `t` it refers to (absent when the vehicle was never heard)
//! and the service's wall-clock time `at` (UNIX s). Kept in memory: after a restart a
//! restored mission starts again from `pending`.
//!
//! **Revision**: every mission write (set or cancel) takes the next number of one
//! counter kept in the database (never reused, also across vehicles and deletions), so
//! the strong `ETag` `"m<revision>"` survives a restart. The `ETag` identifies the
//! mission as written (`target` / `goal`, `obstacles`, `t`, `track_for`): `status`,
//! `eta` and `history` are live fields that change without a new revision, so that a
//! manager's conditional write is refused only when another write came between.

// Problems are returned by value across the transports (the contract type).
#![allow(clippy::result_large_err)]

use super::vehicle_state::Mission;
use crate::wire::Problem;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use utoipa::ToSchema;

/// Transitions kept per mission.
pub const MAX_HISTORY: usize = 32;

/// A mission's status (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum MissionStatus {
    /// No plan pursues the mission yet (just set, restored, or link lost).
    Pending,
    /// The current plan closes on the target or goal.
    Intercepting,
    /// The vehicle reached the target and follows it.
    Tracking,
    /// The end condition holds (goal reached; target tracked for `track_for`).
    Done,
    /// The current plan for the mission is infeasible.
    Infeasible,
    /// Cancelled (terminal).
    Cancelled,
}

impl MissionStatus {
    /// The wire name.
    pub fn as_str(&self) -> &'static str {
        match self {
            MissionStatus::Pending => "pending",
            MissionStatus::Intercepting => "intercepting",
            MissionStatus::Tracking => "tracking",
            MissionStatus::Done => "done",
            MissionStatus::Infeasible => "infeasible",
            MissionStatus::Cancelled => "cancelled",
        }
    }
}

/// One status transition.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct MissionTransition {
    /// The status entered.
    pub status: MissionStatus,
    /// Vehicle-clock time (s) it refers to: the `t0` of the plan that caused it, or the
    /// latest estimate's time; absent when the vehicle was never heard.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub t: Option<f64>,
    /// Service wall-clock time (UNIX s) at which the service recorded it.
    pub at: f64,
    /// The vehicle's plan `seq` current when it was recorded (0 before the first).
    pub seq: u64,
}

/// The bounded transition history of one mission revision.
#[derive(Debug, Clone, Default)]
pub struct MissionHistory {
    revision: Option<u64>,
    entries: VecDeque<MissionTransition>,
    dropped: u64,
}

impl MissionHistory {
    /// Records `status` for mission `revision` unless it is already the latest entry of
    /// that revision (a new revision starts a new history). Whether it was recorded.
    pub fn record(&mut self, revision: u64, transition: MissionTransition) -> bool {
        if self.revision != Some(revision) {
            self.revision = Some(revision);
            self.entries.clear();
            self.dropped = 0;
        } else if self
            .entries
            .back()
            .is_some_and(|e| e.status == transition.status)
        {
            return false;
        }
        if self.entries.len() >= MAX_HISTORY {
            self.entries.pop_front();
            self.dropped += 1;
        }
        self.entries.push_back(transition);
        true
    }

    /// The transitions of `revision`, oldest first (empty for another revision), and
    /// how many older ones were dropped.
    pub fn of(&self, revision: u64) -> (Vec<MissionTransition>, u64) {
        if self.revision == Some(revision) {
            (self.entries.iter().cloned().collect(), self.dropped)
        } else {
            (Vec::new(), 0)
        }
    }
}

/// A mission as answered by `GET`/`PUT`/`DELETE /v1/vehicles/{id}/mission`, shown in the
/// vehicle view and carried by `mission` events: the mission as written plus its live
/// state.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
#[schema(as = MissionState)]
pub struct MissionView {
    #[serde(flatten)]
    pub mission: Mission,
    /// `pending`, `intercepting`, `tracking`, `done`, `infeasible` or `cancelled`
    /// (derived from the vehicle's plans: `api/http.md`).
    pub status: MissionStatus,
    /// The current plan's predicted intercept, vehicle-clock time (s); `null` when it
    /// predicts none.
    pub eta: Option<f64>,
    /// The mission's revision (increases with every mission write of the service).
    pub revision: u64,
    /// The strong entity tag of this revision (also the `ETag` header): `"m<revision>"`.
    pub etag: String,
    /// Status transitions of this revision, oldest first (at most 32).
    pub history: Vec<MissionTransition>,
    /// Older transitions dropped from `history`.
    #[serde(skip_serializing_if = "is_zero")]
    pub history_dropped: u64,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

/// The strong entity tag of mission `revision` (with its quotes, as in the header).
pub fn etag_of(revision: u64) -> String {
    format!("\"m{revision}\"")
}

/// An `If-Match` precondition.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum IfMatch {
    /// `*`: any current state (today's unconditional behaviour).
    Any,
    /// A list of entity tags; only strong ones can match (RFC 9110 strong comparison).
    Tags(Vec<String>),
}

fn invalid_header(detail: &str) -> Problem {
    let mut p = Problem::new(400, "invalid-parameter", "Invalid parameter", detail);
    p.field = Some("If-Match".into());
    p
}

impl IfMatch {
    /// Parses an `If-Match` header value (`*`, or comma-separated entity tags
    /// `"…"` / `W/"…"`).
    ///
    /// # Errors
    /// `400 invalid-parameter` (field `If-Match`) for a value that is not a list of
    /// entity tags.
    pub fn parse(value: &str) -> Result<IfMatch, Problem> {
        let v = value.trim();
        if v == "*" {
            return Ok(IfMatch::Any);
        }
        let mut tags = Vec::new();
        for part in v.split(',') {
            let tag = part.trim();
            let opaque = tag.strip_prefix("W/").unwrap_or(tag);
            let well_formed = opaque.len() >= 2
                && opaque.starts_with('"')
                && opaque.ends_with('"')
                && !opaque[1..opaque.len() - 1].contains('"');
            if !well_formed {
                return Err(invalid_header(
                    "expected `*` or entity tags such as `\"m12\"` (comma-separated)",
                ));
            }
            tags.push(tag.to_string());
        }
        Ok(IfMatch::Tags(tags))
    }

    /// Whether the precondition holds when the mission's current revision is
    /// `current` (`None`: the vehicle never had a mission). `*` always holds.
    pub fn admits(&self, current: Option<u64>) -> bool {
        match self {
            IfMatch::Any => true,
            IfMatch::Tags(tags) => current.is_some_and(|r| {
                let want = etag_of(r);
                tags.contains(&want)
            }),
        }
    }

    /// The `412 precondition-failed` problem (field `If-Match`) for a mission whose
    /// current revision is `current`.
    pub fn failed(&self, current: Option<u64>) -> Problem {
        let detail = match current {
            Some(r) => format!(
                "If-Match does not match the mission's current ETag {}: it was changed meanwhile; read it again",
                etag_of(r)
            ),
            None => "If-Match names an ETag, but the vehicle has no mission".to_string(),
        };
        let mut p = Problem::new(412, "precondition-failed", "Precondition failed", detail);
        p.field = Some("If-Match".into());
        p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tr(status: MissionStatus, seq: u64) -> MissionTransition {
        MissionTransition {
            status,
            t: Some(seq as f64),
            at: 0.0,
            seq,
        }
    }

    #[test]
    fn history_is_per_revision_deduplicated_and_bounded() {
        let mut h = MissionHistory::default();
        assert!(h.record(3, tr(MissionStatus::Pending, 0)));
        assert!(!h.record(3, tr(MissionStatus::Pending, 1)), "no repeat");
        assert!(h.record(3, tr(MissionStatus::Intercepting, 1)));
        assert_eq!(h.of(3).0.len(), 2);
        assert!(h.of(2).0.is_empty());
        // A new revision starts afresh.
        assert!(h.record(4, tr(MissionStatus::Pending, 2)));
        assert_eq!(h.of(4).0.len(), 1);
        for k in 0..(MAX_HISTORY as u64 + 5) {
            let s = if k % 2 == 0 {
                MissionStatus::Intercepting
            } else {
                MissionStatus::Infeasible
            };
            h.record(4, tr(s, 10 + k));
        }
        let (entries, dropped) = h.of(4);
        assert_eq!(entries.len(), MAX_HISTORY);
        assert_eq!(dropped, 6);
        assert_eq!(entries.last().unwrap().seq, 10 + MAX_HISTORY as u64 + 4);
    }

    #[test]
    fn if_match_parsing_and_strong_comparison() {
        assert_eq!(IfMatch::parse(" * ").unwrap(), IfMatch::Any);
        let m = IfMatch::parse("\"m1\", W/\"m7\", \"m7x\"").unwrap();
        assert!(m.admits(Some(1)));
        assert!(!m.admits(Some(7)), "a weak tag never matches");
        assert!(!m.admits(None));
        assert!(IfMatch::Any.admits(None));
        for bad in ["m1", "\"m1", "\"a\"b\"", "", "\"m1\",,"] {
            let p = IfMatch::parse(bad).unwrap_err();
            assert_eq!(
                (p.status, p.field.as_deref()),
                (400, Some("If-Match")),
                "{bad}"
            );
        }
        let p = m.failed(Some(9));
        assert_eq!((p.status, p.code.as_str()), (412, "precondition-failed"));
        assert!(p.detail.contains("\"m9\""));
        assert_eq!(etag_of(12), "\"m12\"");
    }
}
