//! Live events (server-sent events, `GET /v1/events`, `GET /v1/vehicles/{id}/events`).
//!
//! One [`EventBus`] per service numbers every event (`id`, increasing from 1 for the
//! life of the process), keeps the last [`REPLAY_BUFFER`] in a ring buffer for
//! `Last-Event-ID` resume, and fans them out on a tokio broadcast channel of
//! [`CLIENT_QUEUE`] entries per client. Publishing never waits: a client that falls
//! more than [`CLIENT_QUEUE`] events behind is disconnected (its stream ends) and may
//! resume from the buffer with `Last-Event-ID`; a resume from further back than the
//! buffer starts with a `gap` event.
//!
//! Event types (`event:` field; `data:` is JSON, documented as `Event*` schemas):
//! - `plan`: every new plan ([`crate::wire::Plan`]).
//! - `mode`: a vehicle's mode changed (`{vehicle, mode, previous, seq}`).
//! - `estimate`: the observer estimate, at most once per [`ESTIMATE_INTERVAL`] per
//!   vehicle (`{vehicle, estimate}`).
//! - `link`: the link state changed (`{vehicle, link, previous}`).
//! - `mission`: a mission was set, cancelled or its status changed
//!   (`{vehicle, status, eta?, etag?, mission?}`, published by the vehicle actors).
//! - `gap`: the resume point is no longer buffered (`{requested, oldest}`).
//!
//! Heartbeats are SSE comments every [`HEARTBEAT`].

use super::outputs::{EncodedPlan, Output};
use crate::wire::Estimate;
use serde::Serialize;
use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{broadcast, watch};
use utoipa::ToSchema;

/// Events kept for `Last-Event-ID` resume.
pub const REPLAY_BUFFER: usize = 4096;
/// Events a client may fall behind before it is disconnected.
pub const CLIENT_QUEUE: usize = 512;
/// Least wall-clock interval between two `estimate` events of one vehicle.
pub const ESTIMATE_INTERVAL: Duration = Duration::from_millis(200);
/// Interval of the SSE heartbeat comments.
pub const HEARTBEAT: Duration = Duration::from_secs(5);

/// One numbered event.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// Increasing from 1 (the SSE `id`).
    pub id: u64,
    /// `plan`, `mode`, `estimate`, `link`, `mission` or `gap`.
    pub kind: &'static str,
    /// The vehicle it concerns (empty for `gap`).
    pub vehicle: String,
    /// The JSON `data`, serialized once when published: the replay buffer holds
    /// [`REPLAY_BUFFER`] events — most of them plans — and a plan kept as text takes a
    /// fraction of its `Value` tree's memory; every client sends the same text.
    pub data: Arc<str>,
}

/// `mode` event data.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct ModeEvent {
    pub vehicle: String,
    #[schema(value_type = crate::wire::schema::ModeName)]
    pub mode: String,
    /// The mode before (absent for the first plan the service saw).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<crate::wire::schema::ModeName>)]
    pub previous: Option<String>,
    /// The plan that changed it.
    pub seq: u64,
}

/// `estimate` event data.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct EstimateEvent {
    pub vehicle: String,
    pub estimate: Estimate,
}

/// `link` event data.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct LinkEvent {
    pub vehicle: String,
    #[schema(value_type = super::vehicle_state::Link)]
    pub link: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<super::vehicle_state::Link>)]
    pub previous: Option<String>,
}

/// `mission` event data: the mission was set (`status` `pending`), its status changed
/// (`intercepting`, `tracking`, `done`, `infeasible`, `pending` again after a link
/// loss), or it was cancelled (`cancelled`). `mission` is the mission as `GET
/// /v1/vehicles/{id}/mission` answers it (for a cancel: as the cancel answered it).
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct MissionEvent {
    pub vehicle: String,
    /// The mission's new status.
    #[schema(value_type = super::mission::MissionStatus)]
    pub status: String,
    /// The current plan's predicted intercept (vehicle clock, s), when there is one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eta: Option<f64>,
    /// The mission's `ETag`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub etag: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mission: Option<super::mission::MissionView>,
}

/// `gap` event data: events after `requested` up to `oldest` (exclusive) are lost.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct GapEvent {
    pub requested: u64,
    pub oldest: u64,
}

struct Ring {
    next_id: u64,
    events: VecDeque<Arc<Event>>,
}

/// The service's event bus (cheap to clone).
#[derive(Clone)]
pub struct EventBus {
    ring: Arc<Mutex<Ring>>,
    live: broadcast::Sender<Arc<Event>>,
    closed: Arc<watch::Sender<bool>>,
}

impl Default for EventBus {
    fn default() -> Self {
        Self::new()
    }
}

impl std::fmt::Debug for EventBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EventBus").finish_non_exhaustive()
    }
}

impl EventBus {
    /// An empty bus.
    pub fn new() -> Self {
        let (live, _) = broadcast::channel(CLIENT_QUEUE);
        Self {
            ring: Arc::new(Mutex::new(Ring {
                next_id: 1,
                events: VecDeque::with_capacity(REPLAY_BUFFER),
            })),
            live,
            closed: Arc::new(watch::channel(false).0),
        }
    }

    /// Ends every subscription (at shutdown: open event streams must not hold up the
    /// HTTP server's graceful shutdown). Idempotent.
    pub fn close(&self) {
        self.closed.send_replace(true);
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Ring> {
        self.ring.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Numbers, buffers and broadcasts an event, its `data` serialized to JSON text
    /// once; never waits. Returns its id.
    pub fn publish<T: Serialize + ?Sized>(
        &self,
        kind: &'static str,
        vehicle: &str,
        data: &T,
    ) -> u64 {
        // Written as text straight from `data`, not through a `Value` tree first (a
        // tree of maps per plan, built and dropped at every replan of every vehicle);
        // `null` if it cannot be serialized.
        let text = serde_json::to_string(data).unwrap_or_else(|_| "null".into());
        self.publish_text(kind, vehicle, text.into())
    }

    /// [`Self::publish`] of data already serialized as JSON text (a plan's, encoded
    /// once for every output).
    pub fn publish_text(&self, kind: &'static str, vehicle: &str, text: Arc<str>) -> u64 {
        let mut ring = self.lock();
        let event = Arc::new(Event {
            id: ring.next_id,
            kind,
            vehicle: vehicle.to_string(),
            data: text,
        });
        ring.next_id += 1;
        if ring.events.len() >= REPLAY_BUFFER {
            ring.events.pop_front();
        }
        ring.events.push_back(event.clone());
        // Sent under the lock so that live order is id order.
        let _ = self.live.send(event.clone());
        event.id
    }

    /// A subscription: the buffered events after `last_event_id` (with a leading `gap`
    /// event when some were dropped from the buffer), then the live ones.
    pub fn subscribe(&self, last_event_id: Option<u64>) -> Subscription {
        let ring = self.lock();
        let live = self.live.subscribe();
        let mut backlog = VecDeque::new();
        if let Some(last) = last_event_id {
            let oldest = ring.events.front().map_or(ring.next_id, |e| e.id);
            if last + 1 < oldest {
                backlog.push_back(Arc::new(Event {
                    id: oldest - 1,
                    kind: "gap",
                    vehicle: String::new(),
                    data: serde_json::json!({"requested": last, "oldest": oldest})
                        .to_string()
                        .into(),
                }));
            }
            backlog.extend(ring.events.iter().filter(|e| e.id > last).cloned());
        }
        Subscription {
            backlog,
            live,
            last_id: ring.next_id - 1,
            closed: self.closed.subscribe(),
        }
    }

    /// The id of the latest event (0 before the first).
    pub fn last_id(&self) -> u64 {
        self.lock().next_id - 1
    }
}

/// One client's view of the bus.
pub struct Subscription {
    backlog: VecDeque<Arc<Event>>,
    live: broadcast::Receiver<Arc<Event>>,
    /// Live events up to this id are already in the backlog (or older than asked).
    last_id: u64,
    closed: watch::Receiver<bool>,
}

impl Subscription {
    /// The next event; `None` when the client fell behind by more than
    /// [`CLIENT_QUEUE`] events (it must be disconnected) or the bus was closed.
    pub async fn next(&mut self) -> Option<Arc<Event>> {
        if *self.closed.borrow() {
            return None;
        }
        if let Some(e) = self.backlog.pop_front() {
            return Some(e);
        }
        loop {
            let received = tokio::select! {
                r = self.live.recv() => r,
                _ = self.closed.wait_for(|c| *c) => return None,
            };
            match received {
                Ok(e) if e.id <= self.last_id => continue,
                Ok(e) => {
                    self.last_id = e.id;
                    return Some(e);
                }
                Err(_) => return None,
            }
        }
    }
}

/// What the bridge remembers per vehicle to turn outputs into change events.
#[derive(Default)]
struct Seen {
    mode: Option<String>,
    link: Option<String>,
    last_estimate: Option<tokio::time::Instant>,
}

/// Turns the service's outputs into events: every plan, mode and link changes,
/// throttled estimates. `link_of(vehicle)` answers the vehicle's current link state
/// (`None` once it is gone). Ends when the outputs channel closes.
pub async fn bridge(
    mut outputs: broadcast::Receiver<Output>,
    bus: EventBus,
    link_of: impl Fn(&str) -> Option<String> + Send + 'static,
) {
    let mut seen: HashMap<String, Seen> = HashMap::new();
    loop {
        let out = match outputs.recv().await {
            Ok(o) => o,
            Err(broadcast::error::RecvError::Lagged(n)) => {
                tracing::warn!(skipped = n, "event bridge lagged behind the outputs");
                continue;
            }
            Err(broadcast::error::RecvError::Closed) => break,
        };
        let vehicle = match &out {
            Output::Plan(p) => p.vehicle.clone(),
            Output::Estimate { vehicle, .. } => vehicle.clone(),
        };
        let s = seen.entry(vehicle.clone()).or_default();
        if let Some(link) = link_of(&vehicle) {
            if s.link.as_deref() != Some(link.as_str()) {
                let e = LinkEvent {
                    vehicle: vehicle.clone(),
                    link: link.clone(),
                    previous: s.link.replace(link),
                };
                bus.publish("link", &vehicle, &e);
            }
        }
        match out {
            Output::Plan(plan) => publish_plan(&bus, s, &plan),
            Output::Estimate { vehicle, estimate } => {
                let now = tokio::time::Instant::now();
                if s.last_estimate
                    .is_none_or(|t| now.duration_since(t) >= ESTIMATE_INTERVAL)
                {
                    s.last_estimate = Some(now);
                    let e = EstimateEvent {
                        vehicle: vehicle.clone(),
                        estimate,
                    };
                    bus.publish("estimate", &vehicle, &e);
                }
            }
        }
        if link_of(&vehicle).is_none() {
            seen.remove(&vehicle);
        }
    }
}

fn publish_plan(bus: &EventBus, s: &mut Seen, plan: &EncodedPlan) {
    if s.mode.as_deref() != Some(plan.mode.as_str()) {
        let e = ModeEvent {
            vehicle: plan.vehicle.clone(),
            mode: plan.mode.clone(),
            previous: s.mode.replace(plan.mode.clone()),
            seq: plan.seq,
        };
        bus.publish("mode", &plan.vehicle, &e);
    }
    bus.publish_text("plan", &plan.vehicle, plan.json.clone());
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value;

    #[tokio::test]
    async fn resume_replays_after_the_id_and_reports_a_gap() {
        let bus = EventBus::new();
        for k in 0..5 {
            bus.publish("plan", "a", &serde_json::json!({ "k": k }));
        }
        let mut s = bus.subscribe(Some(3));
        assert_eq!(s.next().await.unwrap().id, 4);
        assert_eq!(s.next().await.unwrap().id, 5);
        bus.publish("plan", "a", &Value::Null);
        assert_eq!(s.next().await.unwrap().id, 6);
        // A fresh subscription without Last-Event-ID sees only new events.
        let mut fresh = bus.subscribe(None);
        bus.publish("mode", "b", &Value::Null);
        let e = fresh.next().await.unwrap();
        assert_eq!((e.id, e.kind), (7, "mode"));
        // Resuming from before the buffer: a gap event first.
        for _ in 0..REPLAY_BUFFER {
            bus.publish("plan", "a", &Value::Null);
        }
        let mut old = bus.subscribe(Some(2));
        let gap = old.next().await.unwrap();
        assert_eq!(gap.kind, "gap");
        let first = old.next().await.unwrap();
        let data: Value = serde_json::from_str(&gap.data).expect("gap data is JSON");
        assert_eq!(data["oldest"].as_u64(), Some(first.id));
        assert_eq!(first.id, bus.last_id() - REPLAY_BUFFER as u64 + 1);
    }

    #[tokio::test]
    async fn a_slow_client_is_dropped_and_publishing_never_waits() {
        let bus = EventBus::new();
        let mut slow = bus.subscribe(None);
        for _ in 0..CLIENT_QUEUE + 10 {
            bus.publish("plan", "a", &Value::Null);
        }
        assert!(slow.next().await.is_none(), "lagged client is disconnected");
        // And it can resume from the buffer.
        let mut again = bus.subscribe(Some(0));
        assert_eq!(again.next().await.unwrap().id, 1);
        // Closing ends every subscription at once.
        let mut waiting = bus.subscribe(None);
        bus.close();
        assert!(waiting.next().await.is_none());
    }
}
