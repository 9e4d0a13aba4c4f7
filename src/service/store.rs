//! Persistence of vehicle registrations and missions in an embedded redb database.
//!
//! Two tables keyed by vehicle id, values JSON: `vehicles` (the resolved
//! [`VehicleConfig`]) and `missions` ([`Mission`]), plus `meta` (`schema` = 1). Every
//! write is a committed (durable) transaction that completes before the request that
//! caused it is answered. Estimates and plans are not stored: they are rebuilt from new
//! observations after a restart.
//!
//! On [`Store::load`], an entry that cannot be decoded or fails validation (a corrupt
//! value, a config written by an incompatible version) is skipped with a warning and
//! reported in [`Restored::skipped`]; it is left in the file untouched, never deleted
//! silently. A mission without a vehicle is reported the same way.

use super::config::RequestLimits;
use super::vehicle_state::{validate_id, Mission, VehicleConfig};
use redb::{Database, ReadableTable, TableDefinition};
use std::path::Path;

const VEHICLES: TableDefinition<&str, &[u8]> = TableDefinition::new("vehicles");
const MISSIONS: TableDefinition<&str, &[u8]> = TableDefinition::new("missions");
const META: TableDefinition<&str, u64> = TableDefinition::new("meta");
/// Schema version written in `meta`.
pub const SCHEMA: u64 = 1;

/// A database error (IO, corruption of the file itself, a second process holding it).
#[derive(Debug, thiserror::Error)]
#[error("database: {0}")]
pub struct StoreError(String);

fn err(e: impl std::fmt::Display) -> StoreError {
    StoreError(e.to_string())
}

/// An entry skipped at load.
#[derive(Debug, Clone, PartialEq)]
pub struct Skipped {
    /// `vehicles` or `missions`.
    pub table: &'static str,
    /// The key.
    pub id: String,
    /// Why.
    pub reason: String,
}

/// What [`Store::load`] found.
#[derive(Debug, Clone, Default)]
pub struct Restored {
    /// Vehicles with their missions, sorted by id.
    pub vehicles: Vec<(String, VehicleConfig, Option<Mission>)>,
    /// Entries that could not be restored (kept in the file).
    pub skipped: Vec<Skipped>,
}

/// The redb database of one service.
pub struct Store {
    db: Database,
}

impl std::fmt::Debug for Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Store")
    }
}

impl Store {
    /// Opens `path`, creating it (and its tables) when absent.
    ///
    /// # Errors
    /// [`StoreError`] when the file cannot be opened (permissions, another process
    /// holds it, not a redb file).
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        let db = Database::create(path).map_err(|e| err(format!("{}: {e}", path.display())))?;
        Self::init(db)
    }

    /// A database in memory (tests, benches): nothing survives the process.
    ///
    /// # Errors
    /// [`StoreError`] (not expected).
    pub fn in_memory() -> Result<Self, StoreError> {
        let db = Database::builder()
            .create_with_backend(redb::backends::InMemoryBackend::new())
            .map_err(err)?;
        Self::init(db)
    }

    fn init(db: Database) -> Result<Self, StoreError> {
        let tx = db.begin_write().map_err(err)?;
        {
            tx.open_table(VEHICLES).map_err(err)?;
            tx.open_table(MISSIONS).map_err(err)?;
            let mut meta = tx.open_table(META).map_err(err)?;
            let schema = meta.get("schema").map_err(err)?.map(|v| v.value());
            match schema {
                None => {
                    meta.insert("schema", SCHEMA).map_err(err)?;
                }
                Some(s) if s > SCHEMA => {
                    tracing::warn!(
                        schema = s,
                        "database written by a newer version; unknown entries will be skipped"
                    );
                }
                Some(_) => {}
            }
        }
        tx.commit().map_err(err)?;
        Ok(Self { db })
    }

    fn put(
        &self,
        table: TableDefinition<&str, &[u8]>,
        id: &str,
        value: &[u8],
    ) -> Result<(), StoreError> {
        let tx = self.db.begin_write().map_err(err)?;
        {
            let mut t = tx.open_table(table).map_err(err)?;
            t.insert(id, value).map_err(err)?;
        }
        tx.commit().map_err(err)
    }

    /// Writes (replaces) a vehicle's configuration.
    ///
    /// # Errors
    /// [`StoreError`].
    pub fn put_vehicle(&self, id: &str, config: &VehicleConfig) -> Result<(), StoreError> {
        let bytes = serde_json::to_vec(config).map_err(err)?;
        self.put(VEHICLES, id, &bytes)
    }

    /// Writes (replaces) a vehicle's mission.
    ///
    /// # Errors
    /// [`StoreError`].
    pub fn put_mission(&self, id: &str, mission: &Mission) -> Result<(), StoreError> {
        let bytes = serde_json::to_vec(mission).map_err(err)?;
        self.put(MISSIONS, id, &bytes)
    }

    /// Removes a vehicle's mission (the vehicle stays); whether there was one.
    ///
    /// # Errors
    /// [`StoreError`].
    pub fn delete_mission(&self, id: &str) -> Result<bool, StoreError> {
        let tx = self.db.begin_write().map_err(err)?;
        let existed = {
            let mut m = tx.open_table(MISSIONS).map_err(err)?;
            let existed = m.remove(id).map_err(err)?.is_some();
            existed
        };
        tx.commit().map_err(err)?;
        Ok(existed)
    }

    /// Removes a vehicle and its mission; whether the vehicle was there.
    ///
    /// # Errors
    /// [`StoreError`].
    pub fn delete_vehicle(&self, id: &str) -> Result<bool, StoreError> {
        let tx = self.db.begin_write().map_err(err)?;
        let existed;
        {
            let mut v = tx.open_table(VEHICLES).map_err(err)?;
            existed = v.remove(id).map_err(err)?.is_some();
            let mut m = tx.open_table(MISSIONS).map_err(err)?;
            m.remove(id).map_err(err)?;
        }
        tx.commit().map_err(err)?;
        Ok(existed)
    }

    /// Reads every vehicle and mission back, validating each against `limits`.
    ///
    /// # Errors
    /// [`StoreError`] when the file cannot be read at all; bad entries are skipped.
    pub fn load(&self, limits: &RequestLimits) -> Result<Restored, StoreError> {
        let tx = self.db.begin_read().map_err(err)?;
        let vehicles = tx.open_table(VEHICLES).map_err(err)?;
        let missions = tx.open_table(MISSIONS).map_err(err)?;
        let mut out = Restored::default();
        let mut mission_of = std::collections::BTreeMap::new();
        for item in missions.iter().map_err(err)? {
            let (k, v) = item.map_err(err)?;
            let id = k.value().to_string();
            match serde_json::from_slice::<Mission>(v.value())
                .map_err(|e| e.to_string())
                .and_then(|m| m.validate(limits).map(|()| m).map_err(|e| e.to_string()))
            {
                Ok(m) => {
                    mission_of.insert(id, m);
                }
                Err(reason) => out.skipped.push(Skipped {
                    table: "missions",
                    id,
                    reason,
                }),
            }
        }
        for item in vehicles.iter().map_err(err)? {
            let (k, v) = item.map_err(err)?;
            let id = k.value().to_string();
            let decoded = validate_id(&id).map_err(|e| e.to_string()).and_then(|()| {
                serde_json::from_slice::<VehicleConfig>(v.value())
                    .map_err(|e| e.to_string())
                    .and_then(|c| c.validate(limits).map(|()| c).map_err(|e| e.to_string()))
            });
            match decoded {
                Ok(c) => {
                    let m = mission_of.remove(&id);
                    out.vehicles.push((id, c, m));
                }
                Err(reason) => {
                    mission_of.remove(&id);
                    out.skipped.push(Skipped {
                        table: "vehicles",
                        id,
                        reason,
                    });
                }
            }
        }
        for id in mission_of.into_keys() {
            out.skipped.push(Skipped {
                table: "missions",
                id,
                reason: "mission of an unregistered vehicle".into(),
            });
        }
        for s in &out.skipped {
            tracing::warn!(table = s.table, id = %s.id, reason = %s.reason,
                "database entry skipped (left in the file)");
        }
        Ok(out)
    }

    #[cfg(test)]
    fn put_raw(&self, table: &str, id: &str, bytes: &[u8]) {
        let t = if table == "vehicles" {
            VEHICLES
        } else {
            MISSIONS
        };
        self.put(t, id, bytes).unwrap();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::config::VehicleDefaults;

    #[test]
    fn round_trip_and_corrupt_entries() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.redb");
        let limits = RequestLimits::default();
        let config = VehicleConfig::default_for(&VehicleDefaults::default());
        let mission: Mission =
            serde_json::from_str(r#"{"target":{"x":1,"y":2,"vx":0,"vy":0.1}}"#).unwrap();
        {
            let s = Store::open(&path).unwrap();
            s.put_vehicle("a", &config).unwrap();
            s.put_vehicle("b", &config).unwrap();
            s.put_mission("a", &mission).unwrap();
            s.put_raw("vehicles", "c", b"{not json");
            s.put_raw("missions", "ghost", br#"{"goal":{"x":0,"y":0}}"#);
            assert!(s.delete_vehicle("b").unwrap());
            assert!(!s.delete_vehicle("b").unwrap());
        }
        let s = Store::open(&path).unwrap();
        let r = s.load(&limits).unwrap();
        assert_eq!(r.vehicles.len(), 1);
        assert_eq!(r.vehicles[0].0, "a");
        assert_eq!(r.vehicles[0].1, config);
        assert_eq!(r.vehicles[0].2.as_ref(), Some(&mission));
        let mut skipped: Vec<_> = r.skipped.iter().map(|s| (s.table, s.id.as_str())).collect();
        skipped.sort();
        assert_eq!(skipped, vec![("missions", "ghost"), ("vehicles", "c")]);
        // Skipped entries are still in the file.
        let again = s.load(&limits).unwrap();
        assert_eq!(again.skipped.len(), 2);
    }

    #[test]
    fn in_memory_works() {
        let s = Store::in_memory().unwrap();
        let config = VehicleConfig::default_for(&VehicleDefaults::default());
        s.put_vehicle("x", &config).unwrap();
        assert_eq!(s.load(&RequestLimits::default()).unwrap().vehicles.len(), 1);
    }
}
