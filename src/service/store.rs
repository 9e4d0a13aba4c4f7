//! Persistence of vehicle registrations and missions in an embedded redb database.
//!
//! Two tables keyed by vehicle id, values JSON: `vehicles` (the resolved
//! [`VehicleConfig`]) and `missions` ([`Mission`]), plus `meta` (`schema` = 1). Every
//! write is committed (durable) before the request that caused it is answered; writes
//! that arrive during a commit share the next one (group commit, [`Store::write`]).
//! Estimates and plans are not stored: they are rebuilt from new observations after a
//! restart.
//!
//! Mission revisions (the `ETag`s of [`super::mission`]): `meta` key `mission_revision`
//! holds the last revision handed out (one counter for every vehicle, so a revision is
//! never reused, also after a vehicle is deleted), and table `mission_revisions`
//! (vehicle id → revision) the revision of each vehicle's latest mission write — a
//! cancel included, which removes the mission but keeps its revision. A conditional
//! write checks and bumps it in the same transaction as the write. Missions written
//! before revisions existed have revision 0. Older versions of the service ignore the
//! new table (a cancelled mission stays deleted for them too).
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
const MISSION_REVISIONS: TableDefinition<&str, u64> = TableDefinition::new("mission_revisions");
const REVISION_KEY: &str = "mission_revision";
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

/// A restored mission and its revision.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredMission {
    pub mission: Mission,
    pub revision: u64,
}

/// The outcome of a conditional mission write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissionWrite {
    /// Written with this new revision.
    Written(u64),
    /// The precondition refused the current revision (`None`: never a mission).
    Refused(Option<u64>),
    /// Nothing to cancel (no mission stored).
    NoMission,
}

/// What [`Store::load`] found.
#[derive(Debug, Clone, Default)]
pub struct Restored {
    /// Vehicles with their missions, sorted by id.
    pub vehicles: Vec<(String, VehicleConfig, Option<StoredMission>)>,
    /// Entries that could not be restored (kept in the file).
    pub skipped: Vec<Skipped>,
}

/// The redb database of one service.
pub struct Store {
    db: Database,
    /// Writes waiting for the next commit ([`Store::write`]).
    pending: std::sync::Mutex<Vec<Box<dyn PendingWrite>>>,
    /// Held by the caller that commits the pending writes.
    committer: std::sync::Mutex<()>,
    /// Group commits made (each one transaction, one or more writes).
    commits: std::sync::atomic::AtomicU64,
}

/// One caller's write, queued for the next group commit.
trait PendingWrite: Send {
    /// Its changes, in the batch's transaction.
    fn run(&mut self, tx: &redb::WriteTransaction) -> Result<(), StoreError>;
    /// Answers its caller: its value once the batch committed, else the batch's error.
    fn finish(self: Box<Self>, committed: Result<(), &StoreError>);
}

struct Write<T, F> {
    f: Option<F>,
    value: Option<T>,
    reply: std::sync::mpsc::SyncSender<Result<T, StoreError>>,
}

impl<T, F> PendingWrite for Write<T, F>
where
    T: Send,
    F: FnOnce(&redb::WriteTransaction) -> Result<T, StoreError> + Send,
{
    fn run(&mut self, tx: &redb::WriteTransaction) -> Result<(), StoreError> {
        let f = self.f.take().ok_or_else(|| err("a write ran twice"))?;
        self.value = Some(f(tx)?);
        Ok(())
    }

    fn finish(self: Box<Self>, committed: Result<(), &StoreError>) {
        let answer = match (committed, self.value) {
            (Ok(()), Some(v)) => Ok(v),
            (Ok(()), None) => Err(err("a write did not run")),
            (Err(e), _) => Err(err(e)),
        };
        let _ = self.reply.send(answer);
    }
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
            tx.open_table(MISSION_REVISIONS).map_err(err)?;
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
        Ok(Self {
            db,
            pending: std::sync::Mutex::new(Vec::new()),
            committer: std::sync::Mutex::new(()),
            commits: std::sync::atomic::AtomicU64::new(0),
        })
    }

    /// Runs `f` in a write transaction and commits it (durably) before returning its
    /// value. **Group commit**: writes that arrive while a commit is under way wait for
    /// it and then go into one transaction together, in their order, with one commit
    /// (a commit is an fsync, milliseconds: one at a time, a thousand vehicles'
    /// registrations and first missions took tens of seconds). Each write sees the
    /// ones before it in the batch. When one fails, the whole batch is aborted and every
    /// write in it answered with that error (nothing of it is stored).
    ///
    /// # Errors
    /// [`StoreError`]: `f`'s, another write's of the same batch, or the commit's.
    fn write<T, F>(&self, f: F) -> Result<T, StoreError>
    where
        T: Send + 'static,
        F: FnOnce(&redb::WriteTransaction) -> Result<T, StoreError> + Send + 'static,
    {
        let (reply, answer) = std::sync::mpsc::sync_channel(1);
        self.lock_pending().push(Box::new(Write {
            f: Some(f),
            value: None,
            reply,
        }));
        {
            // One committer at a time; the pending writes (this one, unless the last
            // committer took it) are this caller's to commit.
            let _committer = self.committer.lock().unwrap_or_else(|e| e.into_inner());
            let batch = std::mem::take(&mut *self.lock_pending());
            if !batch.is_empty() {
                self.commit(batch);
            }
        }
        answer
            .recv()
            .unwrap_or_else(|_| Err(err("a write was dropped unanswered")))
    }

    fn lock_pending(&self) -> std::sync::MutexGuard<'_, Vec<Box<dyn PendingWrite>>> {
        self.pending.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Group commits made so far (fewer than the writes when they were batched).
    pub fn commits(&self) -> u64 {
        self.commits.load(std::sync::atomic::Ordering::Relaxed)
    }

    fn commit(&self, mut batch: Vec<Box<dyn PendingWrite>>) {
        self.commits
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let outcome = (|| {
            let tx = self.db.begin_write().map_err(err)?;
            for w in batch.iter_mut() {
                if let Err(e) = w.run(&tx) {
                    let _ = tx.abort();
                    return Err(e);
                }
            }
            tx.commit().map_err(err)
        })();
        for w in batch {
            w.finish(outcome.as_ref().map(|_| ()));
        }
    }

    fn put(
        &self,
        table: TableDefinition<'static, &'static str, &'static [u8]>,
        id: &str,
        value: &[u8],
    ) -> Result<(), StoreError> {
        let (id, value) = (id.to_string(), value.to_vec());
        self.write(move |tx| {
            let mut t = tx.open_table(table).map_err(err)?;
            t.insert(id.as_str(), value.as_slice()).map_err(err)?;
            Ok(())
        })
    }

    /// Writes (replaces) a vehicle's configuration.
    ///
    /// # Errors
    /// [`StoreError`].
    pub fn put_vehicle(&self, id: &str, config: &VehicleConfig) -> Result<(), StoreError> {
        let bytes = serde_json::to_vec(config).map_err(err)?;
        self.put(VEHICLES, id, &bytes)
    }

    /// Writes (replaces) a vehicle's mission unconditionally; its new revision.
    ///
    /// # Errors
    /// [`StoreError`].
    pub fn put_mission(&self, id: &str, mission: &Mission) -> Result<u64, StoreError> {
        match self.put_mission_if(id, mission, |_| true)? {
            MissionWrite::Written(r) => Ok(r),
            other => Err(err(format!(
                "unconditional mission write refused: {other:?}"
            ))),
        }
    }

    /// One mission write in one transaction: `admits(current revision)` decides,
    /// then the next revision is taken, and `write` changes the `missions` table.
    fn revise(
        &self,
        id: &str,
        admits: impl FnOnce(Option<u64>) -> bool + Send + 'static,
        write: impl FnOnce(&mut redb::Table<'_, &'static str, &'static [u8]>) -> Result<bool, StoreError>
            + Send
            + 'static,
    ) -> Result<MissionWrite, StoreError> {
        let id = id.to_string();
        // A refused or empty write changes nothing in the batch's transaction.
        self.write(move |tx| {
            let mut revisions = tx.open_table(MISSION_REVISIONS).map_err(err)?;
            let current = revisions.get(id.as_str()).map_err(err)?.map(|v| v.value());
            if !admits(current) {
                return Ok(MissionWrite::Refused(current));
            }
            let mut missions = tx.open_table(MISSIONS).map_err(err)?;
            if !write(&mut missions)? {
                return Ok(MissionWrite::NoMission);
            }
            let mut meta = tx.open_table(META).map_err(err)?;
            let last = meta
                .get(REVISION_KEY)
                .map_err(err)?
                .map_or(0, |v| v.value());
            let next = last.max(current.unwrap_or(0)) + 1;
            meta.insert(REVISION_KEY, next).map_err(err)?;
            revisions.insert(id.as_str(), next).map_err(err)?;
            Ok(MissionWrite::Written(next))
        })
    }

    /// Writes (replaces) a vehicle's mission when `admits` accepts its current revision
    /// (`None`: it never had one), taking the next revision.
    ///
    /// # Errors
    /// [`StoreError`].
    pub fn put_mission_if(
        &self,
        id: &str,
        mission: &Mission,
        admits: impl FnOnce(Option<u64>) -> bool + Send + 'static,
    ) -> Result<MissionWrite, StoreError> {
        let bytes = serde_json::to_vec(mission).map_err(err)?;
        let key = id.to_string();
        self.revise(id, admits, move |m| {
            m.insert(key.as_str(), bytes.as_slice()).map_err(err)?;
            Ok(true)
        })
    }

    /// Removes a vehicle's mission (the vehicle stays) when `admits` accepts its current
    /// revision; the cancel takes the next revision (kept: a later conditional write
    /// names it). [`MissionWrite::NoMission`] when there was none.
    ///
    /// # Errors
    /// [`StoreError`].
    pub fn delete_mission_if(
        &self,
        id: &str,
        admits: impl FnOnce(Option<u64>) -> bool + Send + 'static,
    ) -> Result<MissionWrite, StoreError> {
        let key = id.to_string();
        self.revise(id, admits, move |m| {
            Ok(m.remove(key.as_str()).map_err(err)?.is_some())
        })
    }

    /// The revision of the vehicle's latest mission write (`None`: never one).
    ///
    /// # Errors
    /// [`StoreError`].
    pub fn mission_revision(&self, id: &str) -> Result<Option<u64>, StoreError> {
        let tx = self.db.begin_read().map_err(err)?;
        let t = tx.open_table(MISSION_REVISIONS).map_err(err)?;
        let r = t.get(id).map_err(err)?.map(|v| v.value());
        Ok(r)
    }

    /// Removes a vehicle and its mission; whether the vehicle was there.
    ///
    /// # Errors
    /// [`StoreError`].
    pub fn delete_vehicle(&self, id: &str) -> Result<bool, StoreError> {
        let id = id.to_string();
        self.write(move |tx| {
            let mut v = tx.open_table(VEHICLES).map_err(err)?;
            let existed = v.remove(id.as_str()).map_err(err)?.is_some();
            let mut m = tx.open_table(MISSIONS).map_err(err)?;
            m.remove(id.as_str()).map_err(err)?;
            let mut r = tx.open_table(MISSION_REVISIONS).map_err(err)?;
            r.remove(id.as_str()).map_err(err)?;
            Ok(existed)
        })
    }

    /// Reads every vehicle and mission back, validating each against `limits`.
    ///
    /// # Errors
    /// [`StoreError`] when the file cannot be read at all; bad entries are skipped.
    pub fn load(&self, limits: &RequestLimits) -> Result<Restored, StoreError> {
        let tx = self.db.begin_read().map_err(err)?;
        let vehicles = tx.open_table(VEHICLES).map_err(err)?;
        let missions = tx.open_table(MISSIONS).map_err(err)?;
        let revisions = tx.open_table(MISSION_REVISIONS).map_err(err)?;
        let mut out = Restored::default();
        let mut mission_of = std::collections::BTreeMap::new();
        for item in missions.iter().map_err(err)? {
            let (k, v) = item.map_err(err)?;
            let id = k.value().to_string();
            match serde_json::from_slice::<Mission>(v.value())
                .map_err(|e| e.to_string())
                .and_then(|m| m.validate(limits).map(|()| m).map_err(|e| e.to_string()))
            {
                Ok(mission) => {
                    let revision = revisions
                        .get(id.as_str())
                        .map_err(err)?
                        .map_or(0, |v| v.value());
                    mission_of.insert(id, StoredMission { mission, revision });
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

    /// Eight threads writing missions at once on a file (each commit an fsync): every
    /// write answered `Written` with a revision of its own, each vehicle's stored
    /// revision its last, and the writes shared commits (group commit).
    #[test]
    fn concurrent_writes_share_commits_and_keep_their_revisions() {
        let dir = tempfile::tempdir().unwrap();
        let s = std::sync::Arc::new(Store::open(&dir.path().join("g.redb")).unwrap());
        let config = VehicleConfig::default_for(&VehicleDefaults::default());
        let mission: Mission =
            serde_json::from_str(r#"{"target":{"x":1,"y":2,"vx":0,"vy":0.1}}"#).unwrap();
        let (threads, each) = (8, 25);
        let before = s.commits();
        let handles: Vec<_> = (0..threads)
            .map(|k| {
                let (s, config, mission) = (s.clone(), config.clone(), mission.clone());
                std::thread::spawn(move || {
                    let id = format!("v{k}");
                    s.put_vehicle(&id, &config).unwrap();
                    (0..each)
                        .map(|_| match s.put_mission(&id, &mission) {
                            Ok(r) => r,
                            Err(e) => panic!("{e}"),
                        })
                        .collect::<Vec<u64>>()
                })
            })
            .collect();
        let revisions: Vec<Vec<u64>> = handles.into_iter().map(|h| h.join().unwrap()).collect();
        let writes = (threads * (each + 1)) as u64;
        let mut all: Vec<u64> = revisions.iter().flatten().copied().collect();
        all.sort_unstable();
        assert_eq!(all, (1..=(threads * each) as u64).collect::<Vec<_>>());
        for (k, r) in revisions.iter().enumerate() {
            assert!(r.windows(2).all(|w| w[0] < w[1]), "{r:?}");
            assert_eq!(
                s.mission_revision(&format!("v{k}")).unwrap(),
                r.last().copied()
            );
        }
        let commits = s.commits() - before;
        assert!(commits < writes, "{commits} commits for {writes} writes");
        let restored = s.load(&RequestLimits::default()).unwrap();
        assert_eq!(restored.vehicles.len(), threads);
    }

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
        assert_eq!(r.vehicles[0].2.as_ref().map(|m| &m.mission), Some(&mission));
        let mut skipped: Vec<_> = r.skipped.iter().map(|s| (s.table, s.id.as_str())).collect();
        skipped.sort();
        assert_eq!(skipped, vec![("missions", "ghost"), ("vehicles", "c")]);
        // Skipped entries are still in the file.
        let again = s.load(&limits).unwrap();
        assert_eq!(again.skipped.len(), 2);
    }

    #[test]
    fn mission_revisions_are_checked_bumped_and_survive_a_reopen() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.redb");
        let config = VehicleConfig::default_for(&VehicleDefaults::default());
        let mission: Mission =
            serde_json::from_str(r#"{"target":{"x":1,"y":2,"vx":0,"vy":0.1}}"#).unwrap();
        {
            let s = Store::open(&path).unwrap();
            s.put_vehicle("a", &config).unwrap();
            s.put_vehicle("b", &config).unwrap();
            assert_eq!(s.mission_revision("a").unwrap(), None);
            assert_eq!(
                s.put_mission_if("a", &mission, |cur| cur.is_none())
                    .unwrap(),
                MissionWrite::Written(1)
            );
            // A refused write changes nothing.
            assert_eq!(
                s.put_mission_if("a", &mission, |cur| cur == Some(7))
                    .unwrap(),
                MissionWrite::Refused(Some(1))
            );
            assert_eq!(s.put_mission("b", &mission).unwrap(), 2, "one counter");
            assert_eq!(
                s.delete_mission_if("a", |cur| cur == Some(1)).unwrap(),
                MissionWrite::Written(3)
            );
            assert_eq!(
                s.delete_mission_if("a", |_| true).unwrap(),
                MissionWrite::NoMission
            );
            assert_eq!(s.mission_revision("a").unwrap(), Some(3), "the cancel's");
        }
        let s = Store::open(&path).unwrap();
        let r = s.load(&RequestLimits::default()).unwrap();
        let by_id: std::collections::BTreeMap<_, _> = r
            .vehicles
            .iter()
            .map(|(id, _, m)| (id.as_str(), m))
            .collect();
        assert_eq!(by_id["a"], &None, "cancelled stays cancelled");
        assert_eq!(by_id["b"].as_ref().map(|m| m.revision), Some(2));
        assert_eq!(s.mission_revision("a").unwrap(), Some(3));
        // Never reused, also after the vehicle is deleted and registered again.
        assert!(s.delete_vehicle("b").unwrap());
        assert_eq!(s.mission_revision("b").unwrap(), None);
        s.put_vehicle("b", &config).unwrap();
        assert_eq!(s.put_mission("b", &mission).unwrap(), 4);
    }

    #[test]
    fn in_memory_works() {
        let s = Store::in_memory().unwrap();
        let config = VehicleConfig::default_for(&VehicleDefaults::default());
        s.put_vehicle("x", &config).unwrap();
        assert_eq!(s.load(&RequestLimits::default()).unwrap().vehicles.len(), 1);
    }
}
