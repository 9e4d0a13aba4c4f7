//! The one request-handling layer of the service. HTTP ([`super::http`]) and Zenoh
//! ([`super::zenoh`]) are thin transports over [`Service`]: they pass raw JSON bodies
//! in and get JSON values or [`Problem`]s out, so the same request gives the same answer
//! on both.
//!
//! - One-shot solves (`plan`, `intercept_time`) are validated on the async side (so bad
//!   input is answered even under load), then run on the blocking pool through the
//!   [`SolvePool`]: at most `max_concurrent_solves` at once (more are shed with
//!   `503 overloaded`), each bounded by the solve deadline (`504 deadline-exceeded`).
//! - Vehicles, missions and observations go to the per-vehicle actors of
//!   [`super::fleet`]; registrations and missions are written to the [`Store`] before
//!   the call returns.
//!
//! Problem codes: `malformed-json` 400, `invalid-field` 422 (with `field`),
//! `not-found` 404, `payload-too-large` 413, `unauthorized` 401, `overloaded` 503,
//! `deadline-exceeded` 504, `unavailable` / `storage-unavailable` / `shutting-down` 503,
//! `internal` 500 (a bug, never caused by input). Transports add their own
//! (`method-not-allowed` 405, `unsupported-media-type` 415).

// Problems are returned by value across the transports (the contract type).
#![allow(clippy::result_large_err)]

use super::config::ServiceConfig;
use super::events::EventBus;
use super::fleet::{ActorContext, Clock, Fleet, VehicleHandle, VehicleView};
use super::mission::IfMatch;
use super::ownership::{now_micros, Ownership};
use super::replica::{Change, ConfigRecord, Field, MissionRecord, Version, Versions};
use super::store::{MissionWrite, Store, StoreError};
use super::telemetry::Telemetry;
use super::vehicle_state::{
    validate_id, validate_obstacles, Mission, VehicleConfig, VehicleConfigMsg, VehicleState,
};
use crate::error::ValidationError;
use crate::plan::{Budget, PlannerKind, Scene};
use crate::wire::{self, InterceptRequest, Observation, PlanRequest, Problem};
use serde_json::Value;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, RwLock};
use std::time::Duration;
use tokio::sync::broadcast;

pub use super::outputs::{Outbox, Output, OUTPUT_CHANNEL};
pub use super::scheduler::{solve_problem, ReplanPool, SolvePool};
pub use super::vehicle_state::SolveFailure;

fn not_found(id: &str) -> Problem {
    Problem::new(
        404,
        "not-found",
        "Not found",
        format!("no vehicle `{id}` is registered"),
    )
}

fn no_mission(id: &str) -> Problem {
    Problem::new(
        404,
        "not-found",
        "Not found",
        format!("vehicle `{id}` has no mission"),
    )
}

fn storage_problem(e: &StoreError) -> Problem {
    tracing::error!("{e}");
    Problem::new(
        503,
        "storage-unavailable",
        "Storage unavailable",
        "the database could not be written; nothing was changed",
    )
}

/// The problem refusing a vehicle beyond `--max-vehicles` (HTTP and Zenoh alike).
pub(crate) fn vehicle_limit(max: usize) -> Problem {
    Problem::new(
        503,
        "vehicle-limit",
        "Vehicle limit reached",
        format!("this instance serves at most {max} vehicles (--max-vehicles)"),
    )
}

fn shutting_down() -> Problem {
    Problem::new(
        503,
        "shutting-down",
        "Shutting down",
        "the service is shutting down",
    )
}

fn to_json<T: serde::Serialize>(v: &T) -> Result<Value, Problem> {
    serde_json::to_value(v)
        .map_err(|e| Problem::new(500, "internal", "Internal error", e.to_string()))
}

fn validation(e: ValidationError) -> Problem {
    Problem::from_validation(&e)
}

struct Inner {
    config: ServiceConfig,
    store: RwLock<Option<Arc<Store>>>,
    fleet: Arc<Fleet>,
    solver: SolvePool,
    replans: ReplanPool,
    telemetry: Arc<Telemetry>,
    outputs: broadcast::Sender<Output>,
    outbox: Arc<Outbox>,
    events: EventBus,
    registry: tokio::sync::Mutex<()>,
    shutting_down: AtomicBool,
    skipped_entries: usize,
    ownership: Arc<Ownership>,
    /// Scale-out: the replication of registrations and missions (set once by the
    /// Zenoh transport).
    replica: std::sync::OnceLock<Replica>,
}

/// This instance's side of the replication ([`super::replica`]).
struct Replica {
    instance: String,
    versions: std::sync::Mutex<Versions>,
    changes: broadcast::Sender<Change>,
}

impl Replica {
    fn versions(&self) -> std::sync::MutexGuard<'_, Versions> {
        self.versions.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Capacity of the channel of local changes to replicate (a transport that lags
/// republishes every record).
pub const CHANGE_CHANNEL: usize = 1024;

impl Drop for Inner {
    /// The replan workers end with the last handle on the service.
    fn drop(&mut self) {
        self.replans.close();
    }
}

/// The planning service: one-shot solves, vehicles, missions, observations.
/// Cheap to clone (an `Arc`).
#[derive(Clone)]
pub struct Service {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for Service {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Service").finish_non_exhaustive()
    }
}

impl Service {
    /// Opens (or creates) the database (`config.db`; in memory when `None`) and
    /// restores the vehicles and missions it holds (entries that cannot be restored are
    /// skipped with a warning and left in the file). Must run inside a tokio runtime.
    ///
    /// # Errors
    /// When the database cannot be opened or read.
    pub async fn open(config: ServiceConfig) -> anyhow::Result<Service> {
        let db = config.db.clone();
        let limits = config.limits.clone();
        let (store, restored) = tokio::task::spawn_blocking(move || {
            let store = match &db {
                Some(p) => Store::open(p)?,
                None => Store::in_memory()?,
            };
            let restored = store.load(&limits)?;
            Ok::<_, StoreError>((store, restored))
        })
        .await??;
        let telemetry = Arc::new(Telemetry::new());
        Telemetry::spawn_upkeep(&telemetry, super::telemetry::UPKEEP_PERIOD);
        telemetry.store_skipped(restored.skipped.len());
        let solver = SolvePool::new(
            config.limits.max_concurrent_solves,
            config.limits.solve_deadline,
            telemetry.clone(),
        );
        let (outputs, _) = broadcast::channel(OUTPUT_CHANNEL);
        let outbox = Arc::new(Outbox::new());
        let replans = ReplanPool::new(
            config.limits.replan_workers,
            config.limits.max_vehicles,
            telemetry.clone(),
        );
        let events = EventBus::new();
        let store = Arc::new(store);
        let ownership = Arc::new(Ownership::single(config.limits.max_vehicles));
        let fleet = Fleet::new(ActorContext {
            ownership: ownership.clone(),
            outputs: outputs.clone(),
            outbox: outbox.clone(),
            telemetry: telemetry.clone(),
            replans: replans.clone(),
            solve_deadline: config.limits.solve_deadline,
            clock: Clock::default(),
            events: events.clone(),
            restore: Some(restore_from(&store, &config)),
        });
        let mut restored_count = 0;
        for (id, vc, mission) in restored.vehicles {
            if fleet.len() >= config.limits.max_vehicles {
                tracing::warn!(id = %id, max = config.limits.max_vehicles, "vehicle not restored: vehicle limit");
                continue;
            }
            let revision = mission.as_ref().map_or(0, |m| m.revision);
            let mission = mission.map(|m| m.mission);
            match VehicleState::new(&id, vc, mission, &config.vehicles, &config.limits) {
                Ok(state) => {
                    let state = state.with_mission_revision(revision);
                    fleet.spawn(state);
                    restored_count += 1;
                }
                Err(e) => tracing::warn!(id = %id, "vehicle not restored: {e}"),
            }
        }
        let fleet = Arc::new(fleet);
        {
            let fleet = Arc::downgrade(&fleet);
            tokio::spawn(super::events::bridge(
                outputs.subscribe(),
                events.clone(),
                move |id| Some(fleet.upgrade()?.get(id)?.view().link),
            ));
        }
        tracing::info!(
            vehicles = restored_count,
            skipped = restored.skipped.len(),
            db = ?config.db,
            "service open"
        );
        Ok(Service {
            inner: Arc::new(Inner {
                store: RwLock::new(Some(store)),
                fleet,
                solver,
                replans,
                telemetry,
                outputs,
                outbox,
                events,
                registry: tokio::sync::Mutex::new(()),
                shutting_down: AtomicBool::new(false),
                skipped_entries: restored.skipped.len(),
                ownership,
                replica: std::sync::OnceLock::new(),
                config,
            }),
        })
    }

    /// The configuration in use.
    pub fn config(&self) -> &ServiceConfig {
        &self.inner.config
    }

    /// The metrics registry.
    pub fn telemetry(&self) -> &Telemetry {
        &self.inner.telemetry
    }

    /// The solver pool every solve of this service goes through (bounded concurrency,
    /// deadline). In-process callers may run their own CPU-bound work through it: it
    /// counts against `max_concurrent_solves` like a solve (tests use this to hold
    /// every slot).
    pub fn solve_pool(&self) -> &SolvePool {
        &self.inner.solver
    }

    /// Database entries skipped at start (left in the file).
    pub fn skipped_entries(&self) -> usize {
        self.inner.skipped_entries
    }

    /// Whether the service accepts work (database open, not shutting down).
    pub fn ready(&self) -> bool {
        !self.inner.shutting_down.load(Ordering::Relaxed)
            && self
                .inner
                .store
                .read()
                .map(|s| s.is_some())
                .unwrap_or(false)
    }

    /// Checks an `Authorization` header value against the configured tokens (always
    /// passes when auth is off).
    ///
    /// # Errors
    /// `401 unauthorized` when the header is missing, not `Bearer`, or the token is
    /// unknown.
    pub fn authorize(&self, authorization: Option<&str>) -> Result<(), Problem> {
        let tokens = &self.inner.config.auth_tokens;
        if tokens.is_empty() {
            return Ok(());
        }
        let given = authorization.and_then(|h| {
            let (scheme, token) = h.trim().split_once(' ')?;
            scheme.eq_ignore_ascii_case("bearer").then(|| token.trim())
        });
        match given {
            Some(t)
                if tokens
                    .iter()
                    .any(|k| constant_time_eq(k.as_bytes(), t.as_bytes())) =>
            {
                Ok(())
            }
            Some(_) => Err(Problem::new(
                401,
                "unauthorized",
                "Unauthorized",
                "the bearer token is not valid",
            )),
            None => Err(Problem::new(
                401,
                "unauthorized",
                "Unauthorized",
                "an `Authorization: Bearer <token>` header is required",
            )),
        }
    }

    fn check_horizon(&self, field: &str, h: Option<f64>) -> Result<(), Problem> {
        if let Some(h) = h {
            crate::error::in_range(field, h, 0.0, self.inner.config.limits.max_horizon)
                .map_err(validation)?;
        }
        Ok(())
    }

    fn options_horizon(options: Option<&serde_json::Map<String, Value>>) -> Option<f64> {
        options
            .and_then(|o| o.get("horizon"))
            .and_then(Value::as_f64)
    }

    /// `POST /v1/plan` and the `pursuit/plan` queryable: validates the request (with
    /// the service's obstacle and horizon limits), then solves it.
    ///
    /// # Errors
    /// The problem to answer with (400, 422, 503, 504).
    pub async fn plan(&self, body: &[u8]) -> Result<Value, Problem> {
        let req: PlanRequest = wire::parse_json(body)?;
        let limits = &self.inner.config.limits;
        validate_obstacles(&req.obstacles, limits.max_obstacles, "obstacles")
            .map_err(validation)?;
        self.check_horizon(
            "options.horizon",
            Self::options_horizon(req.options.as_ref()),
        )?;
        let kind: PlannerKind = req.planner.parse().map_err(validation)?;
        let scene = Scene::from_request(&req).map_err(validation)?;
        let max_points = limits.max_points;
        let answer = self
            .inner
            .solver
            .solve_cancellable(kind.as_str(), "request", move |cancel| {
                #[cfg(test)]
                super::scheduler::test_hooks::planner(scene.limits.v_max);
                let scene = Scene {
                    budget: Budget::new(max_points, cancel),
                    ..scene
                };
                crate::plan::plan_scene(kind, &scene)
            })
            .await
            .map_err(|f| solve_problem(&f, limits.solve_deadline))?;
        to_json(&answer)
    }

    /// `POST /v1/intercept-time` and the `pursuit/intercept-time` queryable.
    ///
    /// # Errors
    /// The problem to answer with (400, 422, 503, 504).
    pub async fn intercept_time(&self, body: &[u8]) -> Result<Value, Problem> {
        let req: InterceptRequest = wire::parse_json(body)?;
        let limits = &self.inner.config.limits;
        self.check_horizon("horizon", req.horizon)?;
        self.check_horizon(
            "options.horizon",
            Self::options_horizon(req.options.as_ref()),
        )?;
        req.pursuer
            .validate()
            .map_err(|e| validation(e.within("pursuer")))?;
        req.limits
            .validate()
            .map_err(|e| validation(e.within("limits")))?;
        req.target
            .validate()
            .map_err(|e| validation(e.within("target")))?;
        let max_points = limits.max_points;
        let answer = self
            .inner
            .solver
            .solve_cancellable("intercept-time", "request", move |cancel| {
                #[cfg(test)]
                super::scheduler::test_hooks::planner(req.limits.v_max);
                let budget = Budget::new(max_points, cancel);
                crate::plan::intercept::intercept_time_within(&req, &budget)
            })
            .await
            .map_err(|f| solve_problem(&f, limits.solve_deadline))?;
        to_json(&answer)
    }

    async fn with_store<T: Send + 'static>(
        &self,
        f: impl FnOnce(&Store) -> Result<T, StoreError> + Send + 'static,
    ) -> Result<T, Problem> {
        if self.inner.shutting_down.load(Ordering::Relaxed) {
            return Err(shutting_down());
        }
        let store = self
            .inner
            .store
            .read()
            .ok()
            .and_then(|s| s.clone())
            .ok_or_else(shutting_down)?;
        match tokio::task::spawn_blocking(move || f(&store)).await {
            Ok(Ok(v)) => Ok(v),
            Ok(Err(e)) => Err(storage_problem(&e)),
            Err(e) => Err(Problem::new(
                500,
                "internal",
                "Internal error",
                e.to_string(),
            )),
        }
    }

    fn check_vehicle_limit(&self) -> Result<(), Problem> {
        let max = self.inner.config.limits.max_vehicles;
        if self.inner.fleet.len() >= max {
            return Err(vehicle_limit(max));
        }
        Ok(())
    }

    fn handle(&self, id: &str) -> Result<VehicleHandle, Problem> {
        self.inner.fleet.get(id).ok_or_else(|| not_found(id))
    }

    /// `PUT /v1/vehicles/{id}`: registers (`true`: created) or replaces (`false`) a
    /// vehicle; answers the vehicle. Written to the database first.
    ///
    /// # Errors
    /// 400 / 422 (field named: `id`, `limits.v_max`, `planner`, …), 503.
    pub async fn put_vehicle(&self, id: &str, body: &[u8]) -> Result<(bool, Value), Problem> {
        validate_id(id).map_err(validation)?;
        let msg: VehicleConfigMsg = wire::parse_json(body)?;
        let config = msg
            .resolve(&self.inner.config.vehicles, &self.inner.config.limits)
            .map_err(validation)?;
        let _guard = self.inner.registry.lock().await;
        let (sid, sc) = (id.to_string(), config.clone());
        self.with_store(move |s| s.put_vehicle(&sid, &sc)).await?;
        let created = match self.inner.fleet.get(id) {
            Some(h) => {
                h.set_config(config.clone()).await?;
                false
            }
            None => {
                self.check_vehicle_limit()?;
                let state = VehicleState::new(
                    id,
                    config.clone(),
                    None,
                    &self.inner.config.vehicles,
                    &self.inner.config.limits,
                )
                .map_err(validation)?;
                self.inner.fleet.spawn(state);
                true
            }
        };
        self.replicate_config(id, Some(config));
        let view = self.handle(id)?.view();
        Ok((created, to_json(&view)?))
    }

    /// `GET /v1/vehicles` without paging parameters (the contract's form): every
    /// vehicle, sorted by id, with its plan and trajectory.
    ///
    /// # Errors
    /// Not expected (serialisation).
    pub fn list_vehicles(&self) -> Result<Value, Problem> {
        to_json(&self.inner.fleet.views())
    }

    /// One page of `GET /v1/vehicles`: at most `limit` vehicles whose id sorts after
    /// `after`, by id, and whether more follow. Without `trajectories` the vehicles'
    /// `plan`s (and their trajectories) are left out.
    pub fn vehicle_page(
        &self,
        after: Option<&str>,
        limit: usize,
        trajectories: bool,
    ) -> (Vec<VehicleView>, bool) {
        let (mut views, more) = self.inner.fleet.page(after, limit);
        if !trajectories {
            for v in &mut views {
                v.plan = None;
            }
        }
        (views, more)
    }

    /// `GET /v1/vehicles/{id}`.
    ///
    /// # Errors
    /// 404 for an unknown vehicle.
    pub fn get_vehicle(&self, id: &str) -> Result<Value, Problem> {
        to_json(&self.handle(id)?.view())
    }

    /// The vehicle's view (for in-process callers).
    ///
    /// # Errors
    /// 404 for an unknown vehicle.
    pub fn vehicle(&self, id: &str) -> Result<VehicleView, Problem> {
        Ok(self.handle(id)?.view())
    }

    /// `DELETE /v1/vehicles/{id}`: removes the vehicle and its mission (database
    /// first), publishes a final `stopped` plan, answers the vehicle as it was.
    ///
    /// # Errors
    /// 404 for an unknown vehicle, 503.
    pub async fn delete_vehicle(&self, id: &str) -> Result<Value, Problem> {
        let _guard = self.inner.registry.lock().await;
        // After a mission write under way for it.
        let _missions = self.handle(id)?.lock_missions().await;
        let sid = id.to_string();
        self.with_store(move |s| s.delete_vehicle(&sid)).await?;
        let view = self
            .inner
            .fleet
            .remove(id)
            .await
            .ok_or_else(|| not_found(id))?;
        self.replicate_config(id, None);
        to_json(&view)
    }

    /// `PUT /v1/vehicles/{id}/mission` and `pursuit/vehicles/{id}/mission`: replaces
    /// the mission unconditionally (see [`Self::put_mission_if`]).
    ///
    /// # Errors
    /// 400 / 422 (`target`, `obstacles`, `obstacles[i].radius`, …), 404, 503.
    pub async fn put_mission(&self, id: &str, body: &[u8]) -> Result<Value, Problem> {
        self.put_mission_if(id, body, None).await
    }

    /// `PUT /v1/vehicles/{id}/mission` with an optional `If-Match` precondition:
    /// replaces the mission (database first, with its next revision); the next plan is a
    /// cold start. Answers the mission as shown (`MissionState`: status `pending`,
    /// `etag`), and a `mission` event follows.
    ///
    /// # Errors
    /// 400 / 422 (`target`, `obstacles`, `obstacles[i].radius`, `track_for`, …), 404,
    /// 412 when `if_match` refuses the current revision (nothing changed), 503.
    pub async fn put_mission_if(
        &self,
        id: &str,
        body: &[u8],
        if_match: Option<&IfMatch>,
    ) -> Result<Value, Problem> {
        let mut mission: Mission = wire::parse_json(body)?;
        mission
            .validate(&self.inner.config.limits)
            .map_err(validation)?;
        // The registry only to find the vehicle; then its own mission lock, so the
        // missions of different vehicles are written at once (and committed together).
        let h = {
            let _registry = self.inner.registry.lock().await;
            self.handle(id)?
        };
        let guard = h.lock_missions().await;
        if !self.inner.fleet.get(id).is_some_and(|now| now.same(&h)) {
            // Deleted (perhaps registered again) while this waited.
            return Err(not_found(id));
        }
        // The absolute time base, stored with the mission (see `Mission::t_unix`).
        if mission.t_unix.is_none() {
            mission.t_unix = match mission.t {
                None => Some(self.inner.fleet.clock().unix()),
                Some(t) => h.view().clock_epoch.map(|epoch| epoch + t),
            };
        }
        let (sid, sm, cond) = (id.to_string(), mission.clone(), if_match.cloned());
        let written = self
            .with_store(move |s| {
                s.put_mission_if(&sid, &sm, |cur| cond.is_none_or(|c| c.admits(cur)))
            })
            .await?;
        let revision = match (written, if_match) {
            (MissionWrite::Written(r), _) => r,
            (MissionWrite::Refused(cur), Some(c)) => return Err(c.failed(cur)),
            (other, _) => {
                return Err(Problem::new(
                    500,
                    "internal",
                    "Internal error",
                    format!("mission write refused: {other:?}"),
                ))
            }
        };
        // Queued to the actor in the store's order; its answer awaited without the
        // lock (the actor's turn can take long under load).
        let answer = h.send_mission(mission.clone(), revision).await?;
        // Replicated in the same order (scale-out: last writer wins).
        self.replicate_mission(id, Some(mission));
        drop(guard);
        let view = answer.await.map_err(|_| super::fleet::unavailable())?;
        to_json(&view)
    }

    /// `DELETE /v1/vehicles/{id}/mission` and a `null` mission over Zenoh: cancels the
    /// mission unconditionally (see [`Self::cancel_mission_if`]).
    ///
    /// # Errors
    /// 404 for an unknown vehicle or one without a mission, 503.
    pub async fn cancel_mission(&self, id: &str) -> Result<Value, Problem> {
        self.cancel_mission_if(id, None).await
    }

    /// `DELETE /v1/vehicles/{id}/mission` with an optional `If-Match` precondition:
    /// cancels the mission (database first; the cancel takes the next revision). The
    /// vehicle stays registered and gets a `stopped` plan at once; its observations do
    /// not bring the mission back. Answers the cancelled mission (status `cancelled`,
    /// the cancel's `etag`); a `mission` event follows.
    ///
    /// # Errors
    /// 404 for an unknown vehicle or one without a mission, 412 when `if_match`
    /// refuses the current revision (nothing changed), 503.
    pub async fn cancel_mission_if(
        &self,
        id: &str,
        if_match: Option<&IfMatch>,
    ) -> Result<Value, Problem> {
        let _guard = self.inner.registry.lock().await;
        let h = self.handle(id)?;
        let _missions = h.lock_missions().await;
        if h.view().mission.is_none() {
            return Err(no_mission(id));
        }
        let (sid, cond) = (id.to_string(), if_match.cloned());
        let written = self
            .with_store(move |s| {
                s.delete_mission_if(&sid, |cur| cond.is_none_or(|c| c.admits(cur)))
            })
            .await?;
        let revision = match (written, if_match) {
            (MissionWrite::Written(r), _) => r,
            (MissionWrite::Refused(cur), Some(c)) => return Err(c.failed(cur)),
            _ => return Err(no_mission(id)),
        };
        let cancelled = h.cancel_mission(revision).await?;
        self.replicate_mission(id, None);
        match cancelled {
            Some(m) => to_json(&m),
            None => Err(no_mission(id)),
        }
    }

    /// `GET /v1/vehicles/{id}/mission`.
    ///
    /// # Errors
    /// 404 for an unknown vehicle or one without a mission.
    pub fn get_mission(&self, id: &str) -> Result<Value, Problem> {
        match self.handle(id)?.view().mission {
            Some(m) => to_json(&m),
            None => Err(no_mission(id)),
        }
    }

    /// `GET /v1/vehicles/{id}/plan`: the current plan (a `stopped` plan with `seq` 0
    /// before the first one).
    ///
    /// # Errors
    /// 404 for an unknown vehicle.
    pub fn get_plan(&self, id: &str) -> Result<Value, Problem> {
        let v = self.handle(id)?.view();
        match v.plan {
            Some(p) => to_json(&p),
            None => to_json(&wire::Plan {
                vehicle: id.to_string(),
                seq: 0,
                t0: 0.0,
                valid_until: 0.0,
                mode: v.mode,
                trajectory: Vec::new(),
            }),
        }
    }

    /// `POST /v1/vehicles/{id}/observations` (`register_unknown = false`: 404 for an
    /// unknown vehicle; waits for the plan this observation triggers, if it triggers
    /// one, bounded by the solve deadline) and `pursuit/vehicles/{id}/observations`
    /// (`true`: an unknown vehicle is registered — and persisted — with the default
    /// configuration; returns as soon as the estimate is updated, the plan follows on
    /// [`Self::outputs`]). Answers `{"estimate", "plan"?}`.
    ///
    /// # Errors
    /// 400 / 422 (`t`, `pose.x`, `obstacles[0].radius`, `id`, …), 404, 503.
    pub async fn observe(
        &self,
        id: &str,
        body: &[u8],
        register_unknown: bool,
    ) -> Result<Value, Problem> {
        to_json(&self.observe_reply(id, body, register_unknown).await?)
    }

    /// [`Self::observe`]'s answer before it is turned into JSON.
    ///
    /// # Errors
    /// As [`Self::observe`].
    pub async fn observe_reply(
        &self,
        id: &str,
        body: &[u8],
        register_unknown: bool,
    ) -> Result<super::fleet::ObserveReply, Problem> {
        let obs: Observation = wire::parse_json(body)?;
        let h = self.observed_vehicle(id, register_unknown).await?;
        h.observe(obs, !register_unknown).await
    }

    /// The vehicle an observation is for: registered with the defaults when unknown
    /// and `register_unknown`, else 404.
    async fn observed_vehicle(
        &self,
        id: &str,
        register_unknown: bool,
    ) -> Result<VehicleHandle, Problem> {
        match self.inner.fleet.get(id) {
            Some(h) => Ok(h),
            None if register_unknown => self.register_default(id).await,
            None => Err(not_found(id)),
        }
    }

    /// [`Self::observe_reply`] of several observations of one vehicle, in order (a
    /// Zenoh vehicle's backlog): queued to its actor together, each answered (a body
    /// that does not parse, or that the actor refuses, its problem; the rest go on).
    pub async fn observe_all(
        &self,
        id: &str,
        bodies: &[Vec<u8>],
        register_unknown: bool,
    ) -> Vec<Result<super::fleet::ObserveReply, Problem>> {
        // Each body parsed; `None` marks one the actor answers.
        let mut valid = Vec::with_capacity(bodies.len());
        let mut refused: Vec<Option<Problem>> = Vec::with_capacity(bodies.len());
        for b in bodies {
            match wire::parse_json::<Observation>(b) {
                Ok(o) => {
                    valid.push(o);
                    refused.push(None);
                }
                Err(p) => refused.push(Some(p)),
            }
        }
        let h = match self.observed_vehicle(id, register_unknown).await {
            Ok(h) => h,
            Err(p) => return bodies.iter().map(|_| Err(p.clone())).collect(),
        };
        let mut answers = h.observe_all(valid).await.into_iter();
        refused
            .into_iter()
            .map(|r| match r {
                Some(p) => Err(p),
                None => answers
                    .next()
                    .unwrap_or_else(|| Err(super::fleet::unavailable())),
            })
            .collect()
    }

    async fn register_default(&self, id: &str) -> Result<VehicleHandle, Problem> {
        validate_id(id).map_err(validation)?;
        let _guard = self.inner.registry.lock().await;
        if let Some(h) = self.inner.fleet.get(id) {
            return Ok(h);
        }
        self.check_vehicle_limit()?;
        let config = VehicleConfig::default_for(&self.inner.config.vehicles);
        let (sid, sc) = (id.to_string(), config.clone());
        self.with_store(move |s| s.put_vehicle(&sid, &sc)).await?;
        let state = VehicleState::new(
            id,
            config.clone(),
            None,
            &self.inner.config.vehicles,
            &self.inner.config.limits,
        )
        .map_err(validation)?;
        tracing::info!(id, "vehicle registered with the default configuration");
        let handle = self.inner.fleet.spawn(state);
        // Scale-out: every instance that hears the vehicle registers it; its owner
        // replicates the registration (the others' stay unversioned, so it wins).
        if self.inner.ownership.owns(id) {
            self.replicate_config(id, Some(config));
        }
        Ok(handle)
    }

    /// The vehicle's liveliness token appeared (unknown vehicles are ignored: they
    /// register with their first observation).
    pub async fn link_up(&self, id: &str) {
        if let Some(h) = self.inner.fleet.get(id) {
            h.link_up().await;
        }
    }

    /// The vehicle's liveliness token disappeared: a `stopped` plan is published and
    /// the next plan starts from a cold start.
    pub async fn link_lost(&self, id: &str) {
        if let Some(h) = self.inner.fleet.get(id) {
            h.link_lost().await;
        }
    }

    /// Every plan and estimate, for in-process observers (a new receiver sees what is
    /// sent from now on; lossy: a slow receiver skips). A transport delivers
    /// [`Self::outbox`] instead.
    pub fn outputs(&self) -> broadcast::Receiver<Output> {
        self.inner.outputs.subscribe()
    }

    /// What a transport must publish: the latest plan and estimate of each vehicle
    /// (see [`Outbox`]). One transport takes from it.
    pub fn outbox(&self) -> &Arc<Outbox> {
        &self.inner.outbox
    }

    /// The replan scheduler.
    pub fn replan_pool(&self) -> &ReplanPool {
        &self.inner.replans
    }

    /// The live event bus (`/v1/events`).
    pub fn events(&self) -> &EventBus {
        &self.inner.events
    }

    /// The Prometheus text exposition.
    pub fn metrics_text(&self) -> String {
        self.inner.telemetry.render(&self.inner.fleet.modes())
    }

    /// Which vehicles this instance replans (scale-out; all of them otherwise).
    pub fn ownership(&self) -> &Arc<Ownership> {
        &self.inner.ownership
    }

    /// A plan another instance published for vehicle `id` (scale-out): its `seq` is
    /// a floor for this instance's next plan; unknown vehicles are ignored.
    pub fn follow_plan(&self, id: &str, plan: wire::Plan) {
        if let Some(h) = self.inner.fleet.get(id) {
            h.follow(plan);
        }
    }

    /// Turns scale-out on as instance `instance` (once; the Zenoh transport does it):
    /// ownership by rendezvous hashing ([`Self::ownership`], owning nothing until the
    /// transport declares it ready) and replication of every registration and mission
    /// change, answered as the receiver of the changes to publish. The vehicles and
    /// missions already held get the version [`Version::restored`].
    ///
    /// # Errors
    /// When scale-out is already on.
    pub fn enable_scale_out(&self, instance: &str) -> anyhow::Result<broadcast::Receiver<Change>> {
        let (changes, rx) = broadcast::channel(CHANGE_CHANNEL);
        let mut versions = Versions::default();
        for v in self.inner.fleet.views() {
            versions.hold(&v.id, Field::Config, Version::restored());
            if v.mission.is_some() {
                versions.hold(&v.id, Field::Mission, Version::restored());
            }
        }
        let replica = Replica {
            instance: instance.to_string(),
            versions: std::sync::Mutex::new(versions),
            changes,
        };
        self.inner
            .replica
            .set(replica)
            .map_err(|_| anyhow::anyhow!("scale-out is already on for this service"))?;
        self.inner.ownership.enable(instance);
        Ok(rx)
    }

    /// Stamps a local change (the registry lock held) and hands it to the transport.
    fn replicate(&self, change: impl FnOnce(Version) -> Change) {
        let Some(r) = self.inner.replica.get() else {
            return;
        };
        let c = {
            let mut versions = r.versions();
            let v = versions.stamp(&r.instance, now_micros());
            let c = change(v.clone());
            versions.hold(c.vehicle(), c.field(), v);
            c
        };
        let _ = r.changes.send(c);
    }

    /// [`Self::replicate`] of vehicle `id`'s configuration (`None`: its deletion).
    fn replicate_config(&self, id: &str, config: Option<VehicleConfig>) {
        self.replicate(|version| {
            Change::Config(
                id.to_string(),
                ConfigRecord {
                    version,
                    config: config.map(Box::new),
                },
            )
        });
    }

    /// [`Self::replicate`] of vehicle `id`'s mission (`None`: its cancellation).
    fn replicate_mission(&self, id: &str, mission: Option<Mission>) {
        self.replicate(|version| {
            Change::Mission(id.to_string(), MissionRecord { version, mission })
        });
    }

    /// Every record this instance holds (what a starting instance catches up with, and
    /// what a lagging transport republishes): each vehicle's configuration and mission
    /// (when it has one or had one) and the deletions it remembers. Empty without
    /// scale-out.
    pub fn replica_snapshot(&self) -> Vec<Change> {
        let Some(r) = self.inner.replica.get() else {
            return Vec::new();
        };
        let versions = r.versions();
        let mut out = Vec::new();
        let held = |id: &str, f: Field| {
            versions
                .held(id, f)
                .cloned()
                .unwrap_or_else(Version::restored)
        };
        let views = self.inner.fleet.views();
        for v in &views {
            out.push(Change::Config(
                v.id.clone(),
                ConfigRecord {
                    version: held(&v.id, Field::Config),
                    config: Some(Box::new(v.config.clone())),
                },
            ));
            if v.mission.is_some() || versions.held(&v.id, Field::Mission).is_some() {
                out.push(Change::Mission(
                    v.id.clone(),
                    MissionRecord {
                        version: held(&v.id, Field::Mission),
                        mission: v.mission.as_ref().map(|m| m.mission.clone()),
                    },
                ));
            }
        }
        for id in versions.vehicles(Field::Config) {
            if views.binary_search_by(|v| v.id.as_str().cmp(&id)).is_err() {
                out.push(Change::Config(
                    id.clone(),
                    ConfigRecord {
                        version: held(&id, Field::Config),
                        config: None,
                    },
                ));
            }
        }
        out
    }

    /// Applies a change replicated from another instance when it is newer than what
    /// this instance holds (last writer wins, [`super::replica`]): registers, replaces
    /// or deletes the vehicle, or replaces or cancels its mission, in the database first
    /// as for a local change, but not replicated again. `Ok(false)`: older (ignored),
    /// a mission of an unknown vehicle, or scale-out off.
    ///
    /// # Errors
    /// An invalid record (422, the field named), the vehicle limit (503
    /// `vehicle-limit`), storage (503).
    pub async fn apply_change(&self, change: Change) -> Result<bool, Problem> {
        let Some(r) = self.inner.replica.get() else {
            return Ok(false);
        };
        let _guard = self.inner.registry.lock().await;
        let (id, field, version) = (
            change.vehicle().to_string(),
            change.field(),
            change.version().clone(),
        );
        validate_id(&id).map_err(validation)?;
        if !r.versions().is_newer(&id, field, &version) {
            return Ok(false);
        }
        match change {
            Change::Config(
                _,
                ConfigRecord {
                    config: Some(config),
                    ..
                },
            ) => {
                let config = *config;
                config
                    .validate(&self.inner.config.limits)
                    .map_err(validation)?;
                let existing = self.inner.fleet.get(&id);
                if existing.is_none() {
                    self.check_vehicle_limit()?;
                }
                let (sid, sc) = (id.clone(), config.clone());
                self.with_store(move |s| s.put_vehicle(&sid, &sc)).await?;
                match existing {
                    Some(h) => h.set_config(config).await?,
                    None => {
                        let state = VehicleState::new(
                            &id,
                            config,
                            None,
                            &self.inner.config.vehicles,
                            &self.inner.config.limits,
                        )
                        .map_err(validation)?;
                        self.inner.fleet.spawn(state);
                    }
                }
            }
            Change::Config(_, ConfigRecord { config: None, .. }) => {
                if let Some(h) = self.inner.fleet.get(&id) {
                    let _missions = h.lock_missions().await;
                    let sid = id.clone();
                    self.with_store(move |s| s.delete_vehicle(&sid)).await?;
                    self.inner.fleet.remove(&id).await;
                }
            }
            Change::Mission(_, MissionRecord { mission, .. }) => {
                let Some(h) = self.inner.fleet.get(&id) else {
                    return Ok(false);
                };
                let _missions = h.lock_missions().await;
                // Unconditional writes (the version decided): each takes this
                // instance's next revision, and the actor publishes the `mission`
                // event as for a local write.
                match mission {
                    Some(m) => {
                        m.validate(&self.inner.config.limits).map_err(validation)?;
                        let (sid, sm) = (id.clone(), m.clone());
                        let revision = self.with_store(move |s| s.put_mission(&sid, &sm)).await?;
                        h.set_mission(m, revision).await?;
                    }
                    None => {
                        let sid = id.clone();
                        let written = self
                            .with_store(move |s| s.delete_mission_if(&sid, |_| true))
                            .await?;
                        if let MissionWrite::Written(revision) = written {
                            h.cancel_mission(revision).await?;
                        }
                    }
                }
            }
        }
        r.versions().hold(&id, field, version);
        Ok(true)
    }

    /// Stops the vehicle actors and closes the database (waiting up to 5 s for
    /// in-flight writes). Every vehicle whose link is up is sent a last `stopped` plan
    /// on [`Self::outputs`] first: a transport must keep publishing the outputs until
    /// this returns (the Zenoh transport drains them before its session closes).
    /// Afterwards every call that needs the database answers `503 shutting-down`.
    /// Idempotent.
    pub async fn shutdown(&self) {
        if self.inner.shutting_down.swap(true, Ordering::SeqCst) {
            return;
        }
        self.inner.events.close();
        // Scale-out: with another instance live, it takes the vehicles over (when this
        // instance's token disappears); they are not stopped.
        let farewell = !self.inner.ownership.others_live();
        self.inner.fleet.stop_all(farewell).await;
        self.inner.replans.close();
        let store = self.inner.store.write().ok().and_then(|mut s| s.take());
        if let Some(mut store) = store {
            for _ in 0..500 {
                match Arc::try_unwrap(store) {
                    Ok(s) => {
                        drop(s);
                        tracing::info!("database closed");
                        return;
                    }
                    Err(s) => {
                        store = s;
                        tokio::time::sleep(Duration::from_millis(10)).await;
                    }
                }
            }
            tracing::warn!("database still in use at shutdown");
        }
    }
}

/// How a panicked vehicle actor gets its state back: the vehicle's configuration and
/// mission as stored (a weak reference: the store still closes at shutdown).
fn restore_from(store: &Arc<Store>, config: &ServiceConfig) -> super::fleet::Restore {
    let store = Arc::downgrade(store);
    let (defaults, limits) = (config.vehicles.clone(), config.limits.clone());
    Arc::new(move |id: &str| {
        let restored = store.upgrade()?.load(&limits).ok()?;
        let (_, vc, mission) = restored.vehicles.into_iter().find(|(v, _, _)| v == id)?;
        let revision = mission.as_ref().map_or(0, |m| m.revision);
        let mission = mission.map(|m| m.mission);
        VehicleState::new(id, vc, mission, &defaults, &limits)
            .ok()
            .map(|s| s.with_mission_revision(revision))
    })
}

/// Compares the SHA-256 digests of `a` and `b` in constant time (`subtle`): neither the
/// contents nor the length of a token leak through timing.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    use subtle::ConstantTimeEq;
    let digest = |x: &[u8]| ring::digest::digest(&ring::digest::SHA256, x);
    digest(a).as_ref().ct_eq(digest(b).as_ref()).into()
}
