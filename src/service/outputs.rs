//! What the service publishes: each vehicle's new plans and estimates ([`Output`]), sent
//! by the vehicle actors ([`super::fleet`]) and read by the transports.
//!
//! Two ways out:
//! - [`Outbox`]: what a transport must deliver (the Zenoh publishers read it). **Latest
//!   value per vehicle**: a vehicle's newer plan replaces its older one not yet sent
//!   (and likewise its estimate), so the outbox holds at most one plan and one estimate
//!   per vehicle, never lags, never drops a vehicle's latest plan — its `stopped` plan
//!   included — and a publisher that falls behind only coalesces. Vehicles are served
//!   in the order their outputs became pending (one slow vehicle cannot starve the
//!   others). Terminal plans (`stopped`, `infeasible`) are handed out again after
//!   [`TERMINAL_RESENDS`] while still current, so a copy lost on a congested link is
//!   made good (the vehicle ignores a repeated `seq`).
//! - a broadcast channel of every [`Output`] ([`OUTPUT_CHANNEL`] deep) for in-process
//!   observers (the live event bus, tests): lossy, a slow receiver skips.
//!
//! A plan is encoded once, when it is made ([`EncodedPlan`]): its JSON text is the
//! Zenoh payload and the `plan` event's data alike.

use crate::wire;
use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// Capacity of the output broadcast channel (slow subscribers lag and skip).
pub const OUTPUT_CHANNEL: usize = 1024;

/// Delays (from the first hand-out) after which a terminal plan still current is
/// handed out again.
pub const TERMINAL_RESENDS: [Duration; 2] =
    [Duration::from_millis(100), Duration::from_millis(500)];

/// A plan with its JSON text (`serde_json` of the [`wire::Plan`]), encoded once for
/// every output that carries it. Dereferences to the plan.
#[derive(Debug, Clone, PartialEq)]
pub struct EncodedPlan {
    /// The plan.
    pub plan: wire::Plan,
    /// Its JSON text.
    pub json: Arc<str>,
}

impl EncodedPlan {
    /// Encodes `plan` (`null` if it cannot be serialized, not expected: a plan is plain
    /// data with finite numbers).
    pub fn new(plan: wire::Plan) -> Self {
        let json = serde_json::to_string(&plan).unwrap_or_else(|e| {
            tracing::error!(vehicle = %plan.vehicle, "encoding a plan: {e}");
            "null".into()
        });
        Self {
            plan,
            json: json.into(),
        }
    }
}

impl std::ops::Deref for EncodedPlan {
    type Target = wire::Plan;

    fn deref(&self) -> &wire::Plan {
        &self.plan
    }
}

/// Something the service publishes: a vehicle's new plan or estimate.
#[derive(Debug, Clone)]
pub enum Output {
    /// A new plan (`pursuit/vehicles/{id}/plan`).
    Plan(Arc<EncodedPlan>),
    /// A new estimate (`pursuit/vehicles/{id}/estimate`).
    Estimate {
        vehicle: String,
        estimate: wire::Estimate,
    },
}

/// A plan waiting in the [`Outbox`], with when the observation it answers arrived.
#[derive(Debug, Clone)]
pub struct OutgoingPlan {
    /// The plan.
    pub plan: Arc<EncodedPlan>,
    /// When the observation that led to it was received (for the latency metrics).
    pub observed: Option<Instant>,
    /// When it entered the outbox.
    pub queued: Instant,
    /// A repeated hand-out of a terminal plan.
    pub resend: bool,
}

/// What is pending for one vehicle.
#[derive(Debug, Clone, Default)]
pub struct Pending {
    /// Its latest plan not yet handed out.
    pub plan: Option<OutgoingPlan>,
    /// Its latest estimate not yet handed out.
    pub estimate: Option<wire::Estimate>,
}

#[derive(Default)]
struct OutboxState {
    pending: HashMap<String, Pending>,
    /// Vehicles with something pending, each once, in the order it became pending.
    order: VecDeque<String>,
    /// Terminal plans to hand out again: (due, index into TERMINAL_RESENDS, plan).
    resends: VecDeque<(Instant, usize, Arc<EncodedPlan>)>,
    /// Latest plan `seq` per vehicle (a resend only while still current).
    latest_seq: HashMap<String, u64>,
    /// Vehicles whose outputs a publisher holds now (taken, not yet [`Outbox::done`]):
    /// their newer outputs wait, so one vehicle's plans go out in `seq` order even with
    /// several publishers.
    in_flight: std::collections::HashSet<String>,
    closed: bool,
}

/// The latest-value-per-vehicle outbox (see the module doc). Shared by the actors (who
/// put) and one transport's publishers (who take).
#[derive(Default)]
pub struct Outbox {
    state: Mutex<OutboxState>,
    ready: Condvar,
    idle: Condvar,
}

impl std::fmt::Debug for Outbox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Outbox").finish_non_exhaustive()
    }
}

fn is_terminal(mode: &str) -> bool {
    matches!(mode, "stopped" | "infeasible")
}

impl Outbox {
    /// An empty outbox.
    pub fn new() -> Self {
        Self::default()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, OutboxState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn mark<'a>(s: &'a mut OutboxState, vehicle: &str) -> &'a mut Pending {
        if !s.pending.contains_key(vehicle) {
            s.order.push_back(vehicle.to_string());
        }
        s.pending.entry(vehicle.to_string()).or_default()
    }

    /// A vehicle's new plan (replacing its pending one).
    pub fn plan(&self, plan: Arc<EncodedPlan>, observed: Option<Instant>) {
        let mut s = self.lock();
        s.latest_seq.insert(plan.vehicle.clone(), plan.seq);
        let vehicle = plan.vehicle.clone();
        Self::mark(&mut s, &vehicle).plan = Some(OutgoingPlan {
            plan,
            observed,
            queued: Instant::now(),
            resend: false,
        });
        drop(s);
        self.ready.notify_one();
    }

    /// A vehicle's new estimate (replacing its pending one).
    pub fn estimate(&self, vehicle: &str, estimate: wire::Estimate) {
        let mut s = self.lock();
        Self::mark(&mut s, vehicle).estimate = Some(estimate);
        drop(s);
        self.ready.notify_one();
    }

    /// A vehicle is gone: its bookkeeping (not its pending outputs) is dropped.
    pub fn forget(&self, vehicle: &str) {
        self.lock().latest_seq.remove(vehicle);
    }

    /// Resends now due, re-queued as pending (unless a newer plan superseded them).
    fn due_resends(s: &mut OutboxState, now: Instant) {
        while s.resends.front().is_some_and(|(due, _, _)| *due <= now) {
            let Some((_, k, plan)) = s.resends.pop_front() else {
                break;
            };
            if s.latest_seq.get(&plan.vehicle) != Some(&plan.seq) {
                continue;
            }
            let vehicle = plan.vehicle.clone();
            let p = Self::mark(s, &vehicle);
            if p.plan.is_none() {
                p.plan = Some(OutgoingPlan {
                    plan: plan.clone(),
                    observed: None,
                    queued: now,
                    resend: true,
                });
                if let Some(d) = TERMINAL_RESENDS.get(k + 1) {
                    let wait = *d - TERMINAL_RESENDS[k];
                    let pos = s.resends.partition_point(|(due, _, _)| *due <= now + wait);
                    s.resends.insert(pos, (now + wait, k + 1, plan));
                }
            }
        }
    }

    /// The next vehicle's pending outputs, waiting up to `timeout`; `None` on timeout,
    /// or once closed and empty.
    pub fn take(&self, timeout: Duration) -> Option<(String, Pending)> {
        let until = Instant::now() + timeout;
        let mut s = self.lock();
        loop {
            let now = Instant::now();
            Self::due_resends(&mut s, now);
            let next = s.order.iter().position(|v| !s.in_flight.contains(v));
            if let Some(vehicle) = next.and_then(|i| s.order.remove(i)) {
                s.in_flight.insert(vehicle.clone());
                let pending = s.pending.remove(&vehicle).unwrap_or_default();
                if let Some(p) = pending.plan.as_ref().filter(|p| !p.resend) {
                    if is_terminal(&p.plan.mode) {
                        let pos = s
                            .resends
                            .partition_point(|(due, _, _)| *due <= now + TERMINAL_RESENDS[0]);
                        s.resends
                            .insert(pos, (now + TERMINAL_RESENDS[0], 0, p.plan.clone()));
                    }
                }
                return Some((vehicle, pending));
            }
            if s.closed || now >= until {
                return None;
            }
            let next = s
                .resends
                .front()
                .map_or(until, |(due, _, _)| (*due).min(until));
            let wait = next
                .saturating_duration_since(now)
                .max(Duration::from_micros(100));
            s = self
                .ready
                .wait_timeout(s, wait)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    /// Vehicles with outputs pending now.
    pub fn backlog(&self) -> usize {
        self.lock().order.len()
    }

    /// Waits up to `timeout` until nothing is pending (resends aside); whether it
    /// emptied.
    pub fn flush(&self, timeout: Duration) -> bool {
        let until = Instant::now() + timeout;
        let mut s = self.lock();
        while !s.order.is_empty() || !s.in_flight.is_empty() {
            let now = Instant::now();
            if now >= until {
                return false;
            }
            s = self
                .idle
                .wait_timeout(s, until - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
        true
    }

    /// Wakes every taker; [`Self::take`] answers `None` once empty.
    pub fn close(&self) {
        self.lock().closed = true;
        self.ready.notify_all();
    }

    /// Opens it again for a new transport (after [`Self::close`]).
    pub fn reopen(&self) {
        self.lock().closed = false;
    }

    /// The publisher that took `vehicle`'s outputs ([`Self::take`]) is done with them:
    /// the vehicle's newer outputs may go now. Every `take` that returns a vehicle must
    /// be followed by one `done` for it.
    pub fn done(&self, vehicle: &str) {
        let mut s = self.lock();
        s.in_flight.remove(vehicle);
        // A vehicle is in `order` exactly while it has pending outputs.
        let waiting = s.pending.contains_key(vehicle);
        let idle = s.order.is_empty() && s.in_flight.is_empty();
        drop(s);
        if waiting {
            self.ready.notify_one();
        }
        if idle {
            self.idle.notify_all();
        }
    }

    /// Whether [`Self::close`] was called (and not undone by [`Self::reopen`]).
    pub fn is_closed(&self) -> bool {
        self.lock().closed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(id: &str, seq: u64, mode: &str) -> Arc<EncodedPlan> {
        Arc::new(EncodedPlan::new(wire::Plan {
            vehicle: id.into(),
            seq,
            t0: seq as f64,
            valid_until: seq as f64 + 1.0,
            mode: mode.into(),
            trajectory: Vec::new(),
        }))
    }

    #[test]
    fn a_plan_is_encoded_once_as_its_json() {
        let p = plan("a", 7, "tracking");
        let back: wire::Plan = serde_json::from_str(&p.json).unwrap();
        assert_eq!(back, p.plan);
        assert_eq!(&*p.json, serde_json::to_string(&p.plan).unwrap());
        assert_eq!(p.seq, 7);
    }

    #[test]
    fn latest_value_per_vehicle_in_arrival_order_and_terminal_plans_come_again() {
        let o = Outbox::new();
        // As a publisher does: every take is followed by `done`.
        let take = |timeout| {
            let r = o.take(timeout);
            if let Some((v, _)) = &r {
                o.done(v);
            }
            r
        };
        for seq in 1..=100 {
            o.plan(plan("a", seq, "tracking"), None);
        }
        o.plan(plan("b", 1, "tracking"), None);
        o.plan(plan("a", 101, "stopped"), None);
        let (v, p) = take(Duration::ZERO).unwrap();
        // Only the latest of a's plans, its stopped plan, nothing lost to lag.
        assert_eq!((v.as_str(), p.plan.unwrap().plan.seq), ("a", 101));
        let (v, p) = take(Duration::ZERO).unwrap();
        assert_eq!((v.as_str(), p.plan.unwrap().plan.seq), ("b", 1));
        assert!(take(Duration::ZERO).is_none());
        // The stopped plan comes again while current…
        let (v, p) = take(Duration::from_secs(2)).unwrap();
        let p = p.plan.unwrap();
        assert_eq!((v.as_str(), p.plan.seq, p.resend), ("a", 101, true));
        let (_, p) = take(Duration::from_secs(2)).unwrap();
        assert!(p.plan.unwrap().resend);
        assert!(
            take(Duration::from_millis(700)).is_none(),
            "two resends only"
        );
        // …but not once superseded.
        o.plan(plan("b", 2, "stopped"), None);
        let _ = take(Duration::ZERO).unwrap();
        o.plan(plan("b", 3, "tracking"), None);
        let (_, p) = take(Duration::ZERO).unwrap();
        assert_eq!(p.plan.unwrap().plan.seq, 3);
        assert!(take(Duration::from_millis(300)).is_none());
        assert!(o.flush(Duration::ZERO));
    }

    #[test]
    fn a_vehicle_held_by_one_publisher_waits_while_others_go() {
        let o = Outbox::new();
        o.plan(plan("a", 1, "tracking"), None);
        o.plan(plan("b", 1, "tracking"), None);
        let (v, _) = o.take(Duration::ZERO).unwrap();
        assert_eq!(v, "a");
        // a's next plan comes while a publisher still puts a's first: it waits, b goes.
        o.plan(plan("a", 2, "stopped"), None);
        let (v, _) = o.take(Duration::ZERO).unwrap();
        assert_eq!(v, "b");
        o.done("b");
        assert!(o.take(Duration::ZERO).is_none(), "a is still in flight");
        assert!(!o.flush(Duration::ZERO));
        o.done("a");
        let (v, p) = o.take(Duration::ZERO).unwrap();
        assert_eq!((v.as_str(), p.plan.unwrap().plan.seq), ("a", 2));
        o.done("a");
        assert!(o.flush(Duration::ZERO));
    }
}
