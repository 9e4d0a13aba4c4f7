//! Which service instance replans which vehicle when several `pursuit serve` instances
//! share one Zenoh prefix (scale-out, `api/zenoh.md` "Scale-out").
//!
//! - **Rendezvous hashing** ([`weight`], [`owner_of`]): vehicle `v` belongs to the live
//!   instance `i` with the largest weight `w(i, v)` = the first 8 bytes (big-endian) of
//!   `SHA-256("pursuit/hrw/v1\0" ‖ i ‖ "\0" ‖ v)`, ties broken by the larger instance
//!   id. Every instance computes the same owner from the same set of live instances;
//!   when an instance leaves, only its vehicles move (each to its own runner-up), and
//!   when one joins it takes only the vehicles it now wins.
//! - **Live instances**: the liveliness tokens `P/services/{instance}` the transport
//!   sees, plus this instance itself. Until the transport has read the tokens that
//!   existed before it started ([`Ownership::set_ready`]) an instance owns nothing, so
//!   a starting instance never plans a vehicle another instance already plans.
//! - **Plan epochs**: the seal epoch of an owned vehicle's plans
//!   ([`Ownership::epoch`]) is fixed when this instance takes the vehicle: the larger of
//!   the service's epoch, the wall clock (µs since the Unix epoch) and one more than the
//!   largest epoch seen on the vehicle's plans ([`Ownership::saw_plan`]). So the new
//!   owner's plans are newer, by the vehicle's `(epoch, seq)` order, than the previous
//!   owner's — even when the previous owner started later — and its `seq` continues
//!   from the largest `seq` seen ([`Ownership::seq_floor`]).
//! - A single instance (scale-out off, [`Ownership::single`]) owns every vehicle and
//!   seals with the service's epoch, as before scale-out existed.
//!
//! [`weight`] and [`owner_of`] are pure; [`Ownership`] is the shared, locked view the
//! Zenoh transport updates and the vehicle actors and publishers read (a generation
//! counter lets the actors cache their answer).

use std::collections::{BTreeSet, HashMap};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::RwLock;

/// Domain separation of the rendezvous weight.
const DOMAIN: &[u8] = b"pursuit/hrw/v1\0";

/// The rendezvous weight of `instance` for `vehicle` (see the module doc).
pub fn weight(instance: &str, vehicle: &str) -> u64 {
    let mut ctx = ring::digest::Context::new(&ring::digest::SHA256);
    ctx.update(DOMAIN);
    ctx.update(instance.as_bytes());
    ctx.update(b"\0");
    ctx.update(vehicle.as_bytes());
    let d = ctx.finish();
    let mut w = [0u8; 8];
    w.copy_from_slice(&d.as_ref()[..8]);
    u64::from_be_bytes(w)
}

/// The owner of `vehicle` among `instances`: the largest [`weight`], ties broken by the
/// larger id; `None` without instances.
pub fn owner_of<'a>(
    instances: impl IntoIterator<Item = &'a str>,
    vehicle: &str,
) -> Option<&'a str> {
    instances
        .into_iter()
        .max_by_key(|i| (weight(i, vehicle), *i))
}

/// The wall clock in µs since the Unix epoch (at least 1).
pub fn now_micros() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(1, |d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX))
        .max(1)
}

#[derive(Debug, Default)]
struct State {
    /// This instance's id; `None`: scale-out off (own everything).
    me: Option<String>,
    /// Live instances (this one included).
    live: BTreeSet<String>,
    /// The tokens that existed at start have been read.
    ready: bool,
    /// The epoch of each vehicle this instance owns, fixed when it took it.
    epochs: HashMap<String, u64>,
    /// The largest `(epoch, seq)` seen on each vehicle's plans from other instances.
    seen: HashMap<String, (u64, u64)>,
}

/// The shared ownership view (see the module doc).
#[derive(Debug, Default)]
pub struct Ownership {
    state: RwLock<State>,
    generation: AtomicU64,
    /// Most vehicles whose seen plans are remembered.
    max_seen: usize,
}

impl Ownership {
    /// Scale-out off: this instance owns every vehicle.
    pub fn single(max_vehicles: usize) -> Self {
        Self {
            max_seen: max_vehicles,
            ..Self::default()
        }
    }

    fn read(&self) -> std::sync::RwLockReadGuard<'_, State> {
        self.state.read().unwrap_or_else(|e| e.into_inner())
    }

    fn write(&self) -> std::sync::RwLockWriteGuard<'_, State> {
        self.state.write().unwrap_or_else(|e| e.into_inner())
    }

    /// Turns scale-out on as instance `me`: until [`Self::set_ready`], this instance
    /// owns nothing.
    pub fn enable(&self, me: &str) {
        let mut s = self.write();
        s.me = Some(me.to_string());
        s.live = BTreeSet::from([me.to_string()]);
        s.ready = false;
        s.epochs.clear();
        drop(s);
        self.bump();
    }

    /// Whether scale-out is on.
    pub fn enabled(&self) -> bool {
        self.read().me.is_some()
    }

    /// This instance's id, with scale-out on.
    pub fn me(&self) -> Option<String> {
        self.read().me.clone()
    }

    /// The live instances, sorted (empty with scale-out off).
    pub fn live(&self) -> Vec<String> {
        let s = self.read();
        if s.me.is_none() {
            return Vec::new();
        }
        s.live.iter().cloned().collect()
    }

    /// Whether another live instance is known (then a shutting-down instance leaves its
    /// vehicles to it rather than stopping them).
    pub fn others_live(&self) -> bool {
        let s = self.read();
        s.me.is_some() && s.live.len() > 1
    }

    /// Changes with every change of the owners.
    pub fn generation(&self) -> u64 {
        self.generation.load(Ordering::Acquire)
    }

    fn bump(&self) {
        self.generation.fetch_add(1, Ordering::AcqRel);
    }

    /// The instances that existed at start are known: ownership starts.
    pub fn set_ready(&self) {
        self.write().ready = true;
        self.bump();
    }

    /// Instance `id` is live (its token appeared).
    pub fn join(&self, id: &str) {
        let changed = self.write().live.insert(id.to_string());
        if changed {
            self.after_change();
        }
    }

    /// Instance `id` left (its token disappeared). This instance never leaves its own
    /// view.
    pub fn leave(&self, id: &str) {
        let changed = {
            let mut s = self.write();
            s.me.as_deref() != Some(id) && s.live.remove(id)
        };
        if changed {
            self.after_change();
        }
    }

    /// Drops the epochs of vehicles no longer owned (a vehicle taken again gets a new
    /// epoch), then lets the actors know.
    fn after_change(&self) {
        {
            let mut guard = self.write();
            let s = &mut *guard;
            if let Some(me) = s.me.clone() {
                let live = &s.live;
                s.epochs
                    .retain(|v, _| owner_of(live.iter().map(String::as_str), v) == Some(&me));
            }
        }
        self.bump();
    }

    fn owns_in(s: &State, vehicle: &str) -> bool {
        match &s.me {
            None => true,
            Some(me) => {
                s.ready && owner_of(s.live.iter().map(String::as_str), vehicle) == Some(me.as_str())
            }
        }
    }

    /// Whether this instance replans `vehicle` now.
    pub fn owns(&self, vehicle: &str) -> bool {
        Self::owns_in(&self.read(), vehicle)
    }

    /// The owner of `vehicle` now (`None` with scale-out off or before ready).
    pub fn owner(&self, vehicle: &str) -> Option<String> {
        let s = self.read();
        s.me.as_ref()?;
        if !s.ready {
            return None;
        }
        owner_of(s.live.iter().map(String::as_str), vehicle).map(str::to_string)
    }

    /// The seal epoch of `vehicle`'s plans when this instance owns it (fixed at the
    /// first call after it took the vehicle, see the module doc); `None` when another
    /// instance owns it. `service_epoch`: the service's own epoch (the answer with
    /// scale-out off).
    pub fn epoch(&self, vehicle: &str, service_epoch: u64) -> Option<u64> {
        {
            let s = self.read();
            if s.me.is_none() {
                return Some(service_epoch);
            }
            if !Self::owns_in(&s, vehicle) {
                return None;
            }
            if let Some(e) = s.epochs.get(vehicle) {
                return Some(*e);
            }
        }
        let mut s = self.write();
        if !Self::owns_in(&s, vehicle) {
            return None;
        }
        let seen = s.seen.get(vehicle).map_or(0, |(e, _)| e.saturating_add(1));
        let epoch = service_epoch.max(now_micros()).max(seen);
        Some(*s.epochs.entry(vehicle.to_string()).or_insert(epoch))
    }

    /// A plan of `vehicle` published by another instance, sealed with `epoch`, numbered
    /// `seq`.
    pub fn saw_plan(&self, vehicle: &str, epoch: u64, seq: u64) {
        let mut s = self.write();
        let max = self.max_seen.max(1);
        if s.seen.len() >= max && !s.seen.contains_key(vehicle) {
            return;
        }
        let e = s.seen.entry(vehicle.to_string()).or_insert((0, 0));
        *e = (e.0.max(epoch), e.1.max(seq));
    }

    /// The largest `seq` seen on `vehicle`'s plans from other instances (0: none).
    pub fn seq_floor(&self, vehicle: &str) -> u64 {
        self.read().seen.get(vehicle).map_or(0, |(_, q)| *q)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rendezvous_moves_only_the_leavers_vehicles() {
        let vehicles: Vec<String> = (0..400).map(|k| format!("r{k}")).collect();
        let three = ["a", "b", "c"];
        let owners3: Vec<&str> = vehicles
            .iter()
            .map(|v| owner_of(three, v).unwrap())
            .collect();
        // Roughly even: each instance gets a fair share (expected 133 of 400).
        for i in three {
            let n = owners3.iter().filter(|o| **o == i).count();
            assert!((90..=180).contains(&n), "{i} owns {n} of 400");
        }
        // `c` leaves: the vehicles of `a` and `b` stay where they were.
        for (v, o) in vehicles.iter().zip(&owners3) {
            let o2 = owner_of(["a", "b"], v).unwrap();
            if *o != "c" {
                assert_eq!(o2, *o, "{v} moved although its owner stayed");
            }
        }
        // Order of the instances does not matter; no instance, no owner.
        assert_eq!(owner_of(["c", "a", "b"], "r7"), owner_of(three, "r7"));
        assert_eq!(owner_of([], "r7"), None);
        // The weight is fixed by the formula (SHA-256 based), not by this process.
        assert_eq!(weight("a", "r1"), weight("a", "r1"));
        assert_ne!(weight("a", "r1"), weight("a", "r2"));
    }

    #[test]
    fn single_instance_owns_everything_with_the_service_epoch() {
        let o = Ownership::single(16);
        assert!(o.owns("r1"));
        assert_eq!(o.epoch("r1", 42), Some(42));
        assert!(!o.others_live());
        assert!(o.live().is_empty());
    }

    #[test]
    fn scale_out_owns_nothing_until_ready_then_its_share() {
        let o = Ownership::single(16);
        o.enable("a");
        assert!(!o.owns("r1"), "not ready yet");
        assert_eq!(o.epoch("r1", 5), None);
        let g = o.generation();
        o.set_ready();
        assert_ne!(o.generation(), g);
        assert!(o.owns("r1"), "alone: everything");
        o.join("b");
        assert!(o.others_live());
        let mine: Vec<String> = (0..50)
            .map(|k| format!("r{k}"))
            .filter(|v| o.owns(v))
            .collect();
        assert!(!mine.is_empty() && mine.len() < 50, "{} of 50", mine.len());
        for v in &mine {
            assert_eq!(o.owner(v).as_deref(), Some("a"));
        }
        o.leave("a"); // never leaves its own view
        assert_eq!(o.live(), vec!["a".to_string(), "b".to_string()]);
        o.leave("b");
        assert!(o.owns("r1") && !o.others_live());
    }

    #[test]
    fn a_taken_vehicle_gets_an_epoch_newer_than_everything_seen() {
        let o = Ownership::single(16);
        o.enable("a");
        o.set_ready();
        o.join("b");
        let theirs = (0..50)
            .map(|k| format!("r{k}"))
            .find(|v| !o.owns(v))
            .unwrap();
        // `b` seals with an epoch far in the future (its clock is ahead).
        let far = now_micros() + 3_600_000_000;
        o.saw_plan(&theirs, far, 17);
        o.saw_plan(&theirs, far - 1, 12);
        assert_eq!(o.seq_floor(&theirs), 17);
        assert_eq!(o.epoch(&theirs, 1), None);
        o.leave("b");
        let e = o.epoch(&theirs, 1).unwrap();
        assert!(e > far, "{e} ≤ {far}");
        assert_eq!(o.epoch(&theirs, 1), Some(e), "fixed while owned");
        // `b` comes back and takes it; when `a` takes it again it is a new epoch.
        o.join("b");
        assert_eq!(o.epoch(&theirs, 1), None);
        o.saw_plan(&theirs, e + 10, 30);
        o.leave("b");
        assert!(o.epoch(&theirs, 1).unwrap() > e + 10);
    }
}
