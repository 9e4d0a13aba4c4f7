//! Replication of registrations and missions between the instances that share one
//! Zenoh prefix (scale-out, `api/zenoh.md` "Scale-out"): the records they exchange and
//! the last-writer-wins bookkeeping.
//!
//! Each accepted change (a registration, a deletion, a mission, a cancellation) is
//! stamped with a [`Version`]: a hybrid timestamp `t` (µs; the larger of the wall clock
//! and one more than every version this instance has seen, so a change made after
//! seeing another is newer than it even across skewed clocks) and the instance id that
//! made it. Versions are ordered by `(t, instance)`: every instance applies a record
//! only when its version is newer than the one it holds for that vehicle and field, so
//! all end with the same last writer. A deletion is a record with `config: null` (a
//! tombstone, remembered so an older registration arriving late does not bring the
//! vehicle back); a cancelled mission is `mission: null`.
//!
//! Entries an instance restored from its own database carry the version
//! [`Version::restored`] (`t` = 0): any replicated change is newer.
//!
//! Pure bookkeeping: the caller passes the clock.

use super::vehicle_state::{Mission, VehicleConfig};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// The version of one replicated record (see the module doc).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct Version {
    /// Hybrid timestamp, µs since the Unix epoch.
    pub t: u64,
    /// The instance that made the change.
    pub instance: String,
}

impl Version {
    /// The version of an entry restored from the local database (older than any
    /// replicated change).
    pub fn restored() -> Self {
        Self {
            t: 0,
            instance: String::new(),
        }
    }
}

/// `P/fleet/vehicles/{id}/config`: a vehicle's configuration, or its deletion (`null`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConfigRecord {
    pub version: Version,
    /// Boxed: a configuration is large, a [`Change`] of a mission small (the JSON is
    /// the same).
    pub config: Option<Box<VehicleConfig>>,
}

/// `P/fleet/vehicles/{id}/mission`: a vehicle's mission, or its cancellation (`null`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissionRecord {
    pub version: Version,
    pub mission: Option<Mission>,
}

/// One replicated change of one vehicle.
#[derive(Debug, Clone, PartialEq)]
pub enum Change {
    Config(String, ConfigRecord),
    Mission(String, MissionRecord),
}

impl Change {
    /// The vehicle it concerns.
    pub fn vehicle(&self) -> &str {
        match self {
            Change::Config(v, _) | Change::Mission(v, _) => v,
        }
    }

    /// The version it carries.
    pub fn version(&self) -> &Version {
        match self {
            Change::Config(_, r) => &r.version,
            Change::Mission(_, r) => &r.version,
        }
    }

    /// The record it replaces.
    pub fn field(&self) -> Field {
        match self {
            Change::Config(..) => Field::Config,
            Change::Mission(..) => Field::Mission,
        }
    }
}

/// Which record of a vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Field {
    Config,
    Mission,
}

/// The versions this instance holds, per vehicle and field, and its hybrid clock.
#[derive(Debug, Default)]
pub struct Versions {
    held: HashMap<(String, Field), Version>,
    last_t: u64,
}

impl Versions {
    /// A version for a change this instance makes at wall time `now_us`.
    pub fn stamp(&mut self, instance: &str, now_us: u64) -> Version {
        self.last_t = now_us.max(self.last_t.saturating_add(1));
        Version {
            t: self.last_t,
            instance: instance.to_string(),
        }
    }

    /// Whether a record of `field` of `vehicle` at `version` is newer than the held
    /// one (or none is held).
    pub fn is_newer(&self, vehicle: &str, field: Field, version: &Version) -> bool {
        self.held
            .get(&(vehicle.to_string(), field))
            .is_none_or(|held| version > held)
    }

    /// Records `version` as held (and advances the clock past it).
    pub fn hold(&mut self, vehicle: &str, field: Field, version: Version) {
        self.last_t = self.last_t.max(version.t);
        self.held.insert((vehicle.to_string(), field), version);
    }

    /// The held version of `field` of `vehicle`.
    pub fn held(&self, vehicle: &str, field: Field) -> Option<&Version> {
        self.held.get(&(vehicle.to_string(), field))
    }

    /// Every vehicle with a held version of `field` (tombstones included).
    pub fn vehicles(&self, field: Field) -> Vec<String> {
        let mut v: Vec<String> = self
            .held
            .keys()
            .filter(|(_, f)| *f == field)
            .map(|(id, _)| id.clone())
            .collect();
        v.sort();
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn last_writer_wins_in_every_order() {
        let mut a = Versions::default();
        let v1 = a.stamp("a", 1_000);
        // The clock goes backwards: the stamp still grows.
        let v2 = a.stamp("a", 500);
        assert!(v2 > v1);
        let mut b = Versions::default();
        b.hold("r1", Field::Config, v2.clone());
        // A change made after seeing v2, on a clock far behind, is newer than v2.
        let v3 = b.stamp("b", 10);
        assert!(v3 > v2);
        // Two replicas applying {v1, v2, v3} in any order end with v3.
        for order in [[&v1, &v2, &v3], [&v3, &v1, &v2], [&v2, &v3, &v1]] {
            let mut r = Versions::default();
            for v in order {
                if r.is_newer("r1", Field::Config, v) {
                    r.hold("r1", Field::Config, (*v).clone());
                }
            }
            assert_eq!(r.held("r1", Field::Config), Some(&v3));
        }
        // Same `t`: the instance id decides, the same way everywhere.
        let x = Version {
            t: 7,
            instance: "a".into(),
        };
        let y = Version {
            t: 7,
            instance: "b".into(),
        };
        assert!(y > x);
        // Restored entries lose to any replicated change; fields are independent.
        let mut r = Versions::default();
        r.hold("r1", Field::Mission, Version::restored());
        assert!(r.is_newer("r1", Field::Mission, &x));
        assert!(!r.is_newer("r1", Field::Mission, &Version::restored()));
        assert!(r.is_newer("r1", Field::Config, &Version::restored()));
        assert_eq!(r.vehicles(Field::Mission), vec!["r1".to_string()]);
    }

    #[test]
    fn records_round_trip_as_json() {
        let rec = MissionRecord {
            version: Version {
                t: 3,
                instance: "a".into(),
            },
            mission: None,
        };
        let json = serde_json::to_string(&rec).unwrap();
        assert_eq!(json, r#"{"version":{"t":3,"instance":"a"},"mission":null}"#);
        assert_eq!(serde_json::from_str::<MissionRecord>(&json).unwrap(), rec);
    }
}
