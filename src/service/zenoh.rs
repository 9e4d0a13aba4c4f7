//! The Zenoh transport of the service: a thin layer over [`Service`].
//!
//! **Entry points for `pursuit serve`** (`super::server`):
//! - its settings ([`ZenohSettings`], [`ZenohArgs`]) are plain configuration, defined in
//!   [`super::config::zenoh_settings`] and re-exported here;
//! - run it next to HTTP with [`run`]`(&settings, service.clone(), shutdown_future)`,
//!   which opens the session, serves until `shutdown_future` completes, publishes the
//!   outputs still pending (the farewell `stopped` plans of [`Service::shutdown`], so
//!   call that first), then closes the session. (When `settings.enabled` is false, [`run`] just waits for shutdown.)
//!   [`serve`] does the same on a session the caller opened (tests, the demo).
//!
//! What [`serve`] does on prefix `P` (default `pursuit`, see `api/zenoh.md`):
//! - `P/vehicles/*/observations` → [`Service::observe_all`]`(id, payloads, true)`, in order
//!   per vehicle (one bounded queue per vehicle; when a vehicle floods faster than the
//!   service keeps up, the oldest queued observation is dropped — latest wins — and
//!   counted, never queued without bound);
//! - `P/vehicles/*/mission` → [`Service::put_mission`] (through the same queue; beyond
//!   a few queued missions the oldest is dropped, latest wins);
//! - liveliness tokens `P/vehicles/*/alive` (subscriber with history, so tokens that
//!   existed before the service started count) → [`Service::link_up`] /
//!   [`Service::link_lost`], through the same per-vehicle queue as the observations so
//!   a loss is handled after the observations that preceded it;
//! - [`Service::outputs`] → `P/vehicles/{id}/plan` and `P/vehicles/{id}/estimate`;
//! - queryables `P/plan` and `P/intercept-time`: request payload = HTTP body, reply =
//!   the HTTP answer JSON, or an error reply carrying the problem JSON;
//! - a problem caused by something a vehicle or fleet manager *put* (bad observation,
//!   bad mission) is published on `P/vehicles/{id}/problem` (there is no reply channel
//!   for a put).
//!
//! With scale-out ([`ServeOptions::scale_out`], `--scale-out`) several instances share
//! the prefix ([`super::cluster`]): registrations and missions are replicated, and
//! only a vehicle's owner (rendezvous hashing over the live instances'
//! `P/services/{instance}` tokens, [`super::ownership`]) replans it and publishes its
//! plans (with an `"instance"` field naming the publisher), estimates and problems.

use super::config::zenoh_settings::validate_prefix;
pub use super::config::zenoh_settings::{ZenohArgs, ZenohMode, ZenohSettings, DEFAULT_PREFIX};
use super::handler::{vehicle_limit, Service};
use crate::wire::signing::{PlanKey, Seal};
use crate::wire::Problem;
use ::zenoh::bytes::Encoding;
use ::zenoh::qos::{CongestionControl, Priority};
use ::zenoh::sample::SampleKind;
use ::zenoh::Session;
use std::collections::HashMap;
use std::collections::VecDeque;
use std::future::Future;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use tokio::sync::Notify;

/// Observations queued per vehicle before the oldest is dropped (latest wins).
const OBSERVATION_QUEUE: usize = 256;
/// Missions queued per vehicle before the oldest is dropped (latest wins).
const MISSION_QUEUE: usize = 16;

/// The key expressions of the contract under one prefix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    prefix: String,
}

impl Keys {
    /// Keys under `prefix` (e.g. `pursuit`).
    pub fn new(prefix: &str) -> Self {
        Self {
            prefix: prefix.trim_end_matches('/').to_string(),
        }
    }

    /// The prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// `P/vehicles/{id}/{leaf}`.
    pub fn vehicle(&self, id: &str, leaf: &str) -> String {
        format!("{}/vehicles/{id}/{leaf}", self.prefix)
    }

    /// `P/vehicles/*/{leaf}`: one leaf of every vehicle.
    pub fn all_vehicles(&self, leaf: &str) -> String {
        format!("{}/vehicles/*/{leaf}", self.prefix)
    }

    /// `P/vehicles/{id}/observations`.
    pub fn observations(&self, id: &str) -> String {
        self.vehicle(id, "observations")
    }

    /// `P/vehicles/{id}/plan`.
    pub fn plan(&self, id: &str) -> String {
        self.vehicle(id, "plan")
    }

    /// `P/vehicles/{id}/estimate`.
    pub fn estimate(&self, id: &str) -> String {
        self.vehicle(id, "estimate")
    }

    /// `P/vehicles/{id}/alive` (liveliness token).
    pub fn alive(&self, id: &str) -> String {
        self.vehicle(id, "alive")
    }

    /// `P/vehicles/{id}/mission`.
    pub fn mission(&self, id: &str) -> String {
        self.vehicle(id, "mission")
    }

    /// `P/vehicles/{id}/problem`.
    pub fn problem(&self, id: &str) -> String {
        self.vehicle(id, "problem")
    }

    /// Queryable `P/plan`.
    pub fn plan_query(&self) -> String {
        format!("{}/plan", self.prefix)
    }

    /// Queryable `P/intercept-time`.
    pub fn intercept_query(&self) -> String {
        format!("{}/intercept-time", self.prefix)
    }

    /// `P/services/{instance}`: a service instance's liveliness token (scale-out).
    pub fn service(&self, instance: &str) -> String {
        format!("{}/services/{instance}", self.prefix)
    }

    /// `P/services/*`: every instance's token.
    pub fn all_services(&self) -> String {
        format!("{}/services/*", self.prefix)
    }

    /// The instance id in `P/services/{instance}`.
    pub fn service_id<'k>(&self, key: &'k str) -> Option<&'k str> {
        let id = key
            .strip_prefix(self.prefix.as_str())?
            .strip_prefix("/services/")?;
        (!id.is_empty() && !id.contains('/')).then_some(id)
    }

    /// `P/fleet/vehicles/{id}/config` or `…/mission`: a replicated record.
    pub fn fleet_record(&self, id: &str, field: super::replica::Field) -> String {
        let leaf = match field {
            super::replica::Field::Config => "config",
            super::replica::Field::Mission => "mission",
        };
        format!("{}/fleet/vehicles/{id}/{leaf}", self.prefix)
    }

    /// `P/fleet/sync`: a starting instance asks the others to put their records again.
    pub fn fleet_sync(&self) -> String {
        format!("{}/fleet/sync", self.prefix)
    }

    /// `P/fleet/vehicles/**`: every replicated record.
    pub fn fleet_all(&self) -> String {
        format!("{}/fleet/vehicles/**", self.prefix)
    }

    /// The vehicle id and field of `P/fleet/vehicles/{id}/{config|mission}`.
    pub fn fleet_key<'k>(&self, key: &'k str) -> Option<(&'k str, super::replica::Field)> {
        let rest = key
            .strip_prefix(self.prefix.as_str())?
            .strip_prefix("/fleet/vehicles/")?;
        let (id, leaf) = rest.split_once('/')?;
        let field = match leaf {
            "config" => super::replica::Field::Config,
            "mission" => super::replica::Field::Mission,
            _ => return None,
        };
        (!id.is_empty()).then_some((id, field))
    }

    /// The vehicle id in `P/vehicles/{id}/...`, if `key` has that shape.
    pub fn vehicle_id<'k>(&self, key: &'k str) -> Option<&'k str> {
        let rest = key.strip_prefix(self.prefix.as_str())?;
        let rest = rest.strip_prefix("/vehicles/")?;
        let id = rest.split('/').next()?;
        (!id.is_empty()).then_some(id)
    }
}

/// The JSON media type of every payload.
pub fn json_encoding() -> Encoding {
    Encoding::APPLICATION_JSON
}

/// The media type of error replies.
pub fn problem_encoding() -> Encoding {
    Encoding::from("application/problem+json")
}

/// Opens a session from `settings` and [`serve`]s `service` on it until `shutdown`
/// completes; then closes the session. With `settings.enabled == false` it only waits
/// for `shutdown`.
///
/// # Errors
/// When the session cannot be opened or the declarations fail.
pub async fn run<F>(settings: &ZenohSettings, service: Service, shutdown: F) -> anyhow::Result<()>
where
    F: Future<Output = ()> + Send,
{
    if !settings.enabled {
        shutdown.await;
        return Ok(());
    }
    let signer = PlanSigner::new(settings.read_plan_signing_key()?);
    let session = settings.open().await?;
    tracing::info!(zid = %session.zid(), prefix = %settings.prefix, epoch = signer.epoch(), signed = signer.signs(), "Zenoh session open");
    let options = ServeOptions {
        signer,
        publishers: settings.publishers.unwrap_or(DEFAULT_PUBLISHERS),
        scale_out: settings.scale_out.then(|| ScaleOut {
            instance: settings.instance_id.clone(),
        }),
    };
    let result = serve_options(&session, &settings.prefix, service, options, shutdown).await;
    if let Err(e) = session.close().await {
        tracing::warn!("closing the Zenoh session: {e}");
    }
    result
}

/// Serves `service` on an open `session` under `prefix` until `shutdown` completes
/// (see the module doc for the keys). The session stays open. The outputs the service
/// sent before `shutdown` completed are published before this returns: complete
/// `shutdown` after [`Service::shutdown`] so the vehicles get their farewell `stopped`
/// plans.
///
/// Plans carry an epoch-only seal (no key: [`serve_signed`] signs).
///
/// # Errors
/// When the prefix is invalid or a declaration fails.
pub async fn serve<F>(
    session: &Session,
    prefix: &str,
    service: Service,
    shutdown: F,
) -> anyhow::Result<()>
where
    F: Future<Output = ()> + Send,
{
    serve_signed(session, prefix, service, PlanSigner::new(None), shutdown).await
}

/// [`serve`], sealing every published plan with `signer`.
///
/// # Errors
/// When the prefix is invalid or a declaration fails.
pub async fn serve_signed<F>(
    session: &Session,
    prefix: &str,
    service: Service,
    signer: PlanSigner,
    shutdown: F,
) -> anyhow::Result<()>
where
    F: Future<Output = ()> + Send,
{
    serve_with(
        session,
        prefix,
        service,
        signer,
        shutdown,
        DEFAULT_PUBLISHERS,
    )
    .await
}

/// [`serve_signed`] with `publisher_threads` Zenoh publisher threads.
///
/// # Errors
/// As [`serve`].
pub async fn serve_with<F>(
    session: &Session,
    prefix: &str,
    service: Service,
    signer: PlanSigner,
    shutdown: F,
    publisher_threads: usize,
) -> anyhow::Result<()>
where
    F: Future<Output = ()> + Send,
{
    let options = ServeOptions {
        signer,
        publishers: publisher_threads,
        scale_out: None,
    };
    serve_options(session, prefix, service, options, shutdown).await
}

/// Scale-out on one prefix with other instances (`api/zenoh.md`, "Scale-out").
#[derive(Debug, Clone, Default)]
pub struct ScaleOut {
    /// This instance's id; `None`: the session's Zenoh id.
    pub instance: Option<String>,
}

/// How [`serve_options`] serves.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// Seals (and signs) every published plan.
    pub signer: PlanSigner,
    /// Zenoh publisher threads.
    pub publishers: usize,
    /// Share the prefix with other instances; `None`: this instance serves every
    /// vehicle it hears.
    pub scale_out: Option<ScaleOut>,
}

impl Default for ServeOptions {
    fn default() -> Self {
        Self {
            signer: PlanSigner::new(None),
            publishers: DEFAULT_PUBLISHERS,
            scale_out: None,
        }
    }
}

/// [`serve`] with every option: signing, publisher threads, scale-out.
///
/// # Errors
/// As [`serve`]; with scale-out, an invalid instance id or a service on which
/// scale-out is already on.
pub async fn serve_options<F>(
    session: &Session,
    prefix: &str,
    service: Service,
    options: ServeOptions,
    shutdown: F,
) -> anyhow::Result<()>
where
    F: Future<Output = ()> + Send,
{
    validate_prefix(prefix)?;
    let keys = Keys::new(prefix);
    let ServeOptions {
        signer,
        publishers: publisher_threads,
        scale_out,
    } = options;
    let zerr = |what: &str, e: ::zenoh::Error| anyhow::anyhow!("declaring {what}: {e}");

    let missions = session
        .declare_subscriber(keys.all_vehicles("mission"))
        .await
        .map_err(|e| zerr("the mission subscriber", e))?;
    let alive = session
        .liveliness()
        .declare_subscriber(keys.all_vehicles("alive"))
        .history(true)
        .await
        .map_err(|e| zerr("the liveliness subscriber", e))?;
    let plan_q = session
        .declare_queryable(keys.plan_query())
        .await
        .map_err(|e| zerr("the plan queryable", e))?;
    let intercept_q = session
        .declare_queryable(keys.intercept_query())
        .await
        .map_err(|e| zerr("the intercept-time queryable", e))?;
    let cluster = match scale_out {
        Some(so) => {
            let instance = so.instance.unwrap_or_else(|| session.zid().to_string());
            super::config::zenoh_settings::validate_instance_id(&instance)?;
            let c = super::cluster::Cluster::start(session, &keys, &service, &instance, &signer)
                .await?;
            Some(c)
        }
        None => None,
    };
    let publishers = Publishers::start(session, &keys, &service, &signer, publisher_threads);

    let intake = Arc::new(Intake {
        workers: Mutex::new(HashMap::new()),
        max_workers: service.config().limits.max_vehicles,
        max_payload: service.config().limits.max_body_bytes,
        refused: AtomicU64::new(0),
        dropped: AtomicU64::new(0),
        session: session.clone(),
        keys: keys.clone(),
        service: service.clone(),
        runtime: tokio::runtime::Handle::current(),
    });
    let max_payload = intake.max_payload;
    // Observations are taken on Zenoh's receive thread, straight into each vehicle's
    // queue: through a task of its own (a channel and one loop) the intake shared the
    // runtime with every vehicle's tasks and fell seconds behind at a thousand
    // vehicles' 10 Hz, the channel full and the receive thread blocked on it.
    let observations = {
        let intake = intake.clone();
        session
            .declare_subscriber(keys.all_vehicles("observations"))
            .callback(move |sample| intake.observation(&sample))
            .await
            .map_err(|e| zerr("the observation subscriber", e))?
    };
    let mut shutdown = std::pin::pin!(shutdown);
    loop {
        tokio::select! {
            () = &mut shutdown => break,
            s = alive.recv_async() => {
                let Ok(sample) = s else { break };
                let Some(id) = keys.vehicle_id(sample.key_expr().as_str()) else { continue };
                let event = match sample.kind() {
                    SampleKind::Put => {
                        tracing::info!(vehicle = id, "liveliness token up");
                        VehicleEvent::LinkUp
                    }
                    SampleKind::Delete => {
                        tracing::warn!(vehicle = id, "liveliness token lost");
                        VehicleEvent::LinkLost
                    }
                };
                // Through the vehicle's queue, so it is handled after the observations
                // that arrived before it. Link events are never dropped.
                if let Some(w) = intake.worker(id) {
                    w.push(event);
                }
            }
            s = missions.recv_async() => {
                let Ok(sample) = s else { break };
                intake.mission(&sample);
            }
            q = plan_q.recv_async() => {
                let Ok(query) = q else { break };
                let service = service.clone();
                tokio::spawn(async move {
                    let answer = match query_body(&query, max_payload) {
                        Ok(body) => service.plan(&body).await,
                        Err(p) => Err(p),
                    };
                    reply(&query, answer).await;
                });
            }
            q = intercept_q.recv_async() => {
                let Ok(query) = q else { break };
                let service = service.clone();
                tokio::spawn(async move {
                    let answer = match query_body(&query, max_payload) {
                        Ok(body) => service.intercept_time(&body).await,
                        Err(p) => Err(p),
                    };
                    reply(&query, answer).await;
                });
            }
        }
    }
    let undeclare = |what: &str, r: ::zenoh::Result<()>| {
        if let Err(e) = r {
            tracing::debug!("undeclaring {what}: {e}");
        }
    };
    // No observation is taken after this.
    undeclare("observations", observations.undeclare().await);
    // The workers finish what is queued, then end.
    for q in intake.lock_workers().values() {
        q.close();
    }
    // Whatever the service sent before `shutdown` completed (above all the farewell
    // `stopped` plans of `Service::shutdown`) still goes out on this session.
    publishers.stop(FLUSH_TIMEOUT).await;
    // Scale-out: the token goes last, after the last plans (the others take over).
    if let Some(c) = cluster {
        c.stop().await;
    }
    undeclare("missions", missions.undeclare().await);
    undeclare("liveliness", alive.undeclare().await);
    undeclare("plan queryable", plan_q.undeclare().await);
    undeclare("intercept queryable", intercept_q.undeclare().await);
    Ok(())
}

/// The intake of Zenoh events into each vehicle's [`EventQueue`] (one worker task per
/// vehicle id seen, at most `max_workers` of them: events of further ids are refused,
/// a `vehicle-limit` problem on their problem key). Observations come in on Zenoh's
/// receive thread ([`Intake::observation`]), so nothing in it blocks or awaits.
struct Intake {
    workers: Mutex<HashMap<String, Arc<EventQueue>>>,
    max_workers: usize,
    max_payload: usize,
    refused: AtomicU64,
    /// Observations dropped from full vehicle queues.
    dropped: AtomicU64,
    session: Session,
    keys: Keys,
    service: Service,
    /// The service's runtime (the workers and the problems published run there).
    runtime: tokio::runtime::Handle,
}

impl Intake {
    fn lock_workers(&self) -> std::sync::MutexGuard<'_, HashMap<String, Arc<EventQueue>>> {
        self.workers.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// `id`'s queue, its worker started on first use; `None` past the vehicle limit.
    fn worker(&self, id: &str) -> Option<Arc<EventQueue>> {
        let mut workers = self.lock_workers();
        if let Some(w) = workers.get(id) {
            return Some(w.clone());
        }
        if workers.len() >= self.max_workers {
            let n = self.refused.fetch_add(1, Ordering::Relaxed) + 1;
            if n.is_power_of_two() {
                tracing::warn!(
                    vehicle = id,
                    refused = n,
                    "vehicle limit reached: Zenoh events refused"
                );
            }
            return None;
        }
        let _runtime = self.runtime.enter();
        let w = spawn_vehicle_worker(
            self.session.clone(),
            self.keys.clone(),
            self.service.clone(),
            id.to_string(),
        );
        workers.insert(id.to_string(), w.clone());
        Some(w)
    }

    /// One observation sample, on Zenoh's receive thread: into its vehicle's queue
    /// (the oldest queued one dropped when full), or refused ([`Self::accept`]).
    fn observation(&self, sample: &::zenoh::sample::Sample) {
        let Some((id, w, body)) = self.accept(sample) else {
            return;
        };
        if w.push(VehicleEvent::Observation(body)) {
            let dropped = self.dropped.fetch_add(1, Ordering::Relaxed) + 1;
            if dropped.is_power_of_two() {
                tracing::warn!(
                    vehicle = id,
                    dropped,
                    "observation queue full, dropping the oldest"
                );
            }
        }
    }

    /// One mission sample: into its vehicle's queue, in order with the vehicle's
    /// observations (latest wins), or refused ([`Self::accept`]).
    fn mission(&self, sample: &::zenoh::sample::Sample) {
        if let Some((_, w, body)) = self.accept(sample) {
            w.push(VehicleEvent::Mission(body));
        }
    }

    /// A sample's vehicle id, that vehicle's queue and the payload; `None` when the key
    /// names no vehicle, or when refused with its problem published: a payload over
    /// `--max-body-bytes` (413), a new vehicle beyond the vehicle limit (503, at most
    /// once per power of two of refusals, so a flood does not become one).
    fn accept<'s>(
        &self,
        sample: &'s ::zenoh::sample::Sample,
    ) -> Option<(&'s str, Arc<EventQueue>, Vec<u8>)> {
        let id = self.keys.vehicle_id(sample.key_expr().as_str())?;
        let len = sample.payload().len();
        if len > self.max_payload {
            self.publish_later(id, payload_too_large(len, self.max_payload));
            return None;
        }
        let Some(w) = self.worker(id) else {
            if self.refused.load(Ordering::Relaxed).is_power_of_two() {
                self.publish_later(id, vehicle_limit(self.max_workers));
            }
            return None;
        };
        Some((id, w, sample.payload().to_bytes().into_owned()))
    }

    /// Publishes `p` on `id`'s problem key from the runtime (not the caller's thread).
    fn publish_later(&self, id: &str, p: Problem) {
        let (session, keys, id) = (self.session.clone(), self.keys.clone(), id.to_string());
        self.runtime.spawn(async move {
            publish_problem(&session, &keys, &id, &p).await;
        });
    }
}

/// What a vehicle's worker handles, in arrival order.
enum VehicleEvent {
    Observation(Vec<u8>),
    Mission(Vec<u8>),
    LinkUp,
    LinkLost,
}

/// One vehicle's bounded event queue, in arrival order. Observations beyond
/// [`OBSERVATION_QUEUE`] and missions beyond [`MISSION_QUEUE`] drop their *oldest*
/// queued peer (latest wins); link events are never dropped (at most one per token
/// change).
#[derive(Default)]
struct EventQueue {
    state: Mutex<QueueState>,
    notify: Notify,
}

#[derive(Default)]
struct QueueState {
    items: VecDeque<VehicleEvent>,
    closed: bool,
}

impl EventQueue {
    fn lock(&self) -> std::sync::MutexGuard<'_, QueueState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Queues `event`; `true` when an older event was dropped to make room.
    fn push(&self, event: VehicleEvent) -> bool {
        let dropped = {
            let mut q = self.lock();
            let (is_same, cap): (fn(&VehicleEvent) -> bool, usize) = match event {
                VehicleEvent::Observation(_) => (
                    |e| matches!(e, VehicleEvent::Observation(_)),
                    OBSERVATION_QUEUE,
                ),
                VehicleEvent::Mission(_) => {
                    (|e| matches!(e, VehicleEvent::Mission(_)), MISSION_QUEUE)
                }
                _ => (|_| false, usize::MAX),
            };
            let dropped = if q.items.iter().filter(|e| is_same(e)).count() >= cap {
                let oldest = q.items.iter().position(is_same);
                oldest.and_then(|i| q.items.remove(i)).is_some()
            } else {
                false
            };
            q.items.push_back(event);
            dropped
        };
        self.notify.notify_one();
        dropped
    }

    /// The next event; `None` once closed and empty.
    async fn pop(&self) -> Option<VehicleEvent> {
        loop {
            {
                let mut q = self.lock();
                if let Some(e) = q.items.pop_front() {
                    return Some(e);
                }
                if q.closed {
                    return None;
                }
            }
            // `notify_one` stores a permit when nobody waits: no lost wake-up.
            self.notify.notified().await;
        }
    }

    /// The observations at the front of the queue, up to the first other event and at
    /// most `max`.
    fn pop_observations(&self, max: usize) -> Vec<Vec<u8>> {
        let mut q = self.lock();
        let mut out = Vec::new();
        while out.len() < max && matches!(q.items.front(), Some(VehicleEvent::Observation(_))) {
            if let Some(VehicleEvent::Observation(b)) = q.items.pop_front() {
                out.push(b);
            }
        }
        out
    }

    fn close(&self) {
        self.lock().closed = true;
        self.notify.notify_one();
    }
}

fn spawn_vehicle_worker(
    session: Session,
    keys: Keys,
    service: Service,
    id: String,
) -> Arc<EventQueue> {
    let queue = Arc::new(EventQueue::default());
    let rx = queue.clone();
    // Missions are stored (a database write) and then applied: on a task of their own,
    // in their order, so the observations behind one do not wait for the store (a
    // thousand vehicles' first missions at once: seconds, and links timed out). Each
    // still goes after the observations that came before it.
    let missions = Arc::new(EventQueue::default());
    {
        let (session, keys, service, id, missions) = (
            session.clone(),
            keys.clone(),
            service.clone(),
            id.clone(),
            missions.clone(),
        );
        tokio::spawn(async move {
            while let Some(event) = missions.pop().await {
                if let VehicleEvent::Mission(body) = event {
                    if let Err(p) = service.put_mission(&id, &body).await {
                        tracing::warn!(vehicle = %id, code = %p.code, "rejected mission: {}", p.detail);
                        publish_problem(&session, &keys, &id, &p).await;
                    }
                }
            }
        });
    }
    tokio::spawn(async move {
        while let Some(event) = rx.pop().await {
            match event {
                VehicleEvent::Observation(body) => {
                    // With those queued right behind it, to the actor together (a
                    // backlog is not worked off one round trip each); in order with
                    // the vehicle's other events, every answer awaited before them.
                    let mut bodies = vec![body];
                    // As many as the actor's own queue holds (none dropped there).
                    bodies.extend(rx.pop_observations(super::fleet::OBSERVATION_QUEUE - 1));
                    // No reply goes back: the answer is not turned into JSON.
                    for answer in service.observe_all(&id, &bodies, true).await {
                        if let Err(p) = answer {
                            tracing::debug!(vehicle = %id, code = %p.code, "rejected observation: {}", p.detail);
                            // Scale-out: the vehicle's owner answers, once.
                            if service.ownership().owns(&id) {
                                publish_problem(&session, &keys, &id, &p).await;
                            }
                        }
                    }
                }
                VehicleEvent::Mission(body) => {
                    missions.push(VehicleEvent::Mission(body));
                }
                VehicleEvent::LinkUp => service.link_up(&id).await,
                VehicleEvent::LinkLost => service.link_lost(&id).await,
            }
        }
        // Closed: the missions handed over still go in, then that task ends too.
        missions.close();
    });
    queue
}

/// The query's payload, refused `413 payload-too-large` beyond `max` bytes.
#[allow(clippy::result_large_err)] // the contract's problem type, by value as elsewhere
fn query_body(query: &::zenoh::query::Query, max: usize) -> Result<Vec<u8>, Problem> {
    let Some(p) = query.payload() else {
        return Ok(Vec::new());
    };
    if p.len() > max {
        return Err(payload_too_large(p.len(), max));
    }
    Ok(p.to_bytes().into_owned())
}

fn payload_too_large(len: usize, max: usize) -> Problem {
    Problem::new(
        413,
        "payload-too-large",
        "Payload too large",
        format!("the payload has {len} bytes; at most {max} are accepted (--max-body-bytes)"),
    )
}

async fn reply(query: &::zenoh::query::Query, answer: Result<serde_json::Value, Problem>) {
    let result = match answer {
        Ok(v) => {
            let body = serde_json::to_vec(&v).unwrap_or_default();
            query
                .reply(query.key_expr().clone(), body)
                .encoding(json_encoding())
                .await
        }
        Err(p) => {
            let body = serde_json::to_vec(&p).unwrap_or_default();
            query.reply_err(body).encoding(problem_encoding()).await
        }
    };
    if let Err(e) = result {
        tracing::warn!(key = %query.key_expr(), "replying to a query: {e}");
    }
}

async fn publish_problem(session: &Session, keys: &Keys, id: &str, p: &Problem) {
    let body = serde_json::to_vec(p).unwrap_or_default();
    if let Err(e) = session
        .put(keys.problem(id), body)
        .encoding(problem_encoding())
        .await
    {
        tracing::debug!(vehicle = id, "publishing a problem: {e}");
    }
}

/// Longest wait at shutdown for the outbox to empty.
const FLUSH_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(2);

/// How long a publisher thread waits for pending outputs before it looks again whether
/// the outbox was closed (a quiet period is not the end).
pub const PUBLISHER_IDLE_WAIT: std::time::Duration = std::time::Duration::from_secs(1);

/// Default number of Zenoh publisher threads.
pub const DEFAULT_PUBLISHERS: usize = 2;

/// The publisher threads: each takes the next vehicle's pending outputs from the
/// service's [`Outbox`](super::outputs::Outbox) and puts them (blocking Zenoh puts, off
/// the async runtime, so publishing never holds up intake). Plans go at priority
/// `DataHigh` (ahead of estimates; its queue is deepened by
/// [`ZenohSettings::to_config`]), express, congestion `Drop`: a link that stops reading loses its
/// copies (after Zenoh's `wait_before_drop`) instead of stalling the publishers and
/// with them every other vehicle; the outbox makes good a lost terminal plan by handing
/// it out again while current. Estimates: priority `Data`, congestion `Drop`.
struct Publishers {
    outbox: Arc<super::outputs::Outbox>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

/// Most vehicles whose output keys [`DeclaredKeys`] keeps declared; past it the cache
/// starts again (vehicles come and go: the keys of deleted ones would pile up).
pub const MAX_DECLARED_VEHICLES: usize = 8192;

/// The plan, estimate and observation keys of each vehicle, declared to the session
/// once (`Session::declare_keyexpr`). Zenoh's router caches a message's route only on
/// a resource of its tables: a put on an undeclared key, and an incoming sample whose
/// key has no resource (the service subscribes to observations by a wildcard), is
/// matched against every subscription and resource of the session, each time. At 200
/// vehicles that matching of the outputs was a tenth of the service's CPU; at 1000,
/// that of the incoming observations a third (on Zenoh's receive thread, which then
/// fell seconds behind). A declared key's route is computed once and cached; the
/// observation key is declared only for that (nothing is put on it).
struct DeclaredKeys {
    by_vehicle: Mutex<HashMap<String, Arc<VehicleKeys>>>,
    /// Most vehicles kept ([`MAX_DECLARED_VEHICLES`]).
    limit: usize,
}

/// One vehicle's declared keys.
struct VehicleKeys {
    plan: ::zenoh::key_expr::KeyExpr<'static>,
    estimate: ::zenoh::key_expr::KeyExpr<'static>,
    /// Held declared, never put on: the incoming observations' routes are cached on it.
    observations: ::zenoh::key_expr::KeyExpr<'static>,
}

impl DeclaredKeys {
    fn new(limit: usize) -> Self {
        Self {
            by_vehicle: Mutex::new(HashMap::new()),
            limit: limit.max(1),
        }
    }

    /// `vehicle`'s keys, declared on first use; `None` when Zenoh refuses to declare
    /// them (then the caller puts on the plain keys).
    fn get(&self, session: &Session, keys: &Keys, vehicle: &str) -> Option<Arc<VehicleKeys>> {
        use ::zenoh::Wait as _;
        let mut map = self.by_vehicle.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(k) = map.get(vehicle) {
            return Some(k.clone());
        }
        if map.len() >= self.limit {
            for (_, k) in map.drain() {
                if let Ok(k) = Arc::try_unwrap(k) {
                    let _ = session.undeclare(k.plan).wait();
                    let _ = session.undeclare(k.estimate).wait();
                    let _ = session.undeclare(k.observations).wait();
                }
            }
        }
        let declare = |key: String| session.declare_keyexpr(key).wait().ok();
        let k = Arc::new(VehicleKeys {
            plan: declare(keys.plan(vehicle))?,
            estimate: declare(keys.estimate(vehicle))?,
            observations: declare(keys.observations(vehicle))?,
        });
        map.insert(vehicle.to_string(), k.clone());
        Some(k)
    }
}

impl Publishers {
    fn start(
        session: &Session,
        keys: &Keys,
        service: &Service,
        signer: &PlanSigner,
        n: usize,
    ) -> Self {
        let outbox = service.outbox().clone();
        outbox.reopen();
        let declared = Arc::new(DeclaredKeys::new(MAX_DECLARED_VEHICLES));
        let threads = (0..n.max(1))
            .filter_map(|k| {
                let (session, keys, outbox) = (session.clone(), keys.clone(), outbox.clone());
                let declared = declared.clone();
                let (service, signer) = (service.clone(), signer.clone());
                std::thread::Builder::new()
                    .name(format!("pursuit-zenoh-pub-{k}"))
                    .spawn(move || loop {
                        // `None` is an idle wait that ran out, or the end: a quiet
                        // fleet (nothing pending for a while) must not end the
                        // publishers.
                        match outbox.take(PUBLISHER_IDLE_WAIT) {
                            Some((vehicle, pending)) => {
                                let out_keys = declared.get(&session, &keys, &vehicle);
                                publish_pending(
                                    &session,
                                    &keys,
                                    out_keys.as_deref(),
                                    &service,
                                    &signer,
                                    &vehicle,
                                    pending,
                                );
                                outbox.done(&vehicle);
                            }
                            None if outbox.is_closed() => break,
                            None => {}
                        }
                    })
                    .map_err(|e| tracing::error!("starting a Zenoh publisher thread: {e}"))
                    .ok()
            })
            .collect();
        Self { outbox, threads }
    }

    /// Publishes what is pending (up to `timeout`), then ends the threads.
    async fn stop(self, timeout: std::time::Duration) {
        let outbox = self.outbox.clone();
        let flushed = tokio::task::spawn_blocking(move || outbox.flush(timeout))
            .await
            .unwrap_or(false);
        if !flushed {
            tracing::warn!("Zenoh outputs still pending at shutdown");
        }
        self.outbox.close();
        let threads = self.threads;
        let _ = tokio::task::spawn_blocking(move || {
            for t in threads {
                let _ = t.join();
            }
        })
        .await;
    }
}

/// A plan's JSON text (encoded once, [`super::outputs::EncodedPlan`]) as published by
/// scale-out instance `instance`: one more field, `"instance"` (who planned it; vehicles
/// ignore it), spliced in before the closing brace without encoding the plan again.
/// `None` (or a text that is not a JSON object): the plan's text alone.
pub fn published_plan(json: &str, instance: Option<&str>) -> Vec<u8> {
    let (Some(instance), Some(head)) = (instance, json.strip_suffix('}')) else {
        return json.as_bytes().to_vec();
    };
    let name = serde_json::to_string(instance).unwrap_or_else(|_| "\"\"".into());
    let sep = if head.trim_end().ends_with('{') {
        ""
    } else {
        ","
    };
    format!("{head}{sep}\"instance\":{name}}}").into_bytes()
}

fn publish_pending(
    session: &Session,
    keys: &Keys,
    declared: Option<&VehicleKeys>,
    service: &Service,
    signer: &PlanSigner,
    vehicle: &str,
    pending: super::outputs::Pending,
) {
    use ::zenoh::Wait as _;
    let tel = service.telemetry();
    let ownership = service.ownership();
    // Scale-out: only the vehicle's owner publishes, sealing with the epoch it took
    // the vehicle at (a hand-over between the plan and this put drops it).
    let Some(epoch) = ownership.epoch(vehicle, signer.epoch()) else {
        return;
    };
    let instance = ownership.me();
    if let Some(out) = pending.plan {
        // Encoded once when it was made (`EncodedPlan`, the `serialize` stage; with
        // scale-out the publisher's name is spliced in); the plan's seal (epoch,
        // signature over the exact bytes) rides as the attachment.
        let body = published_plan(&out.plan.json, instance.as_deref());
        let seal = signer.seal_at(vehicle, epoch, &body);
        let put = match declared {
            Some(k) => session.put(k.plan.clone(), body),
            None => session.put(keys.plan(vehicle), body),
        };
        let r = put
            .attachment(seal)
            .encoding(json_encoding())
            .congestion_control(CongestionControl::Drop)
            .priority(Priority::DataHigh)
            .express(true)
            .wait();
        if let Err(e) = r {
            tracing::warn!(vehicle, "publishing a plan: {e}");
        }
        if !out.resend {
            let done = std::time::Instant::now();
            tel.stage("publish", done.saturating_duration_since(out.queued));
            if let Some(obs) = out.observed {
                tel.stage("total", done.saturating_duration_since(obs));
            }
        }
    }
    if let Some(estimate) = pending.estimate {
        if let Ok(body) = serde_json::to_vec(&estimate) {
            let put = match declared {
                Some(k) => session.put(k.estimate.clone(), body),
                None => session.put(keys.estimate(vehicle), body),
            };
            let r = put
                .encoding(json_encoding())
                .congestion_control(CongestionControl::Drop)
                .priority(Priority::Data)
                .wait();
            if let Err(e) = r {
                tracing::debug!(vehicle, "publishing an estimate: {e}");
            }
        }
    }
}

/// How the service seals the plans it publishes (`crate::wire::signing`): its epoch
/// (its start time, µs since the Unix epoch, so a restarted service's plans are newer)
/// and, with a master key, an HMAC-SHA256 signature under each vehicle's derived key.
#[derive(Debug, Clone)]
pub struct PlanSigner {
    master: Option<PlanKey>,
    epoch: u64,
}

impl PlanSigner {
    /// A signer whose epoch is now (µs since the Unix epoch, at least 1).
    pub fn new(master: Option<PlanKey>) -> Self {
        let micros = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(1, |d| d.as_micros() as u64);
        Self::with_epoch(master, micros.max(1))
    }

    /// A signer with a given epoch (tests).
    pub fn with_epoch(master: Option<PlanKey>, epoch: u64) -> Self {
        Self { master, epoch }
    }

    /// The epoch.
    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// Whether plans are signed.
    pub fn signs(&self) -> bool {
        self.master.is_some()
    }

    /// The seal bytes of `payload`, a plan of `vehicle`.
    pub fn seal(&self, vehicle: &str, payload: &[u8]) -> Vec<u8> {
        self.seal_at(vehicle, self.epoch, payload)
    }

    /// The seal bytes of `payload`, a plan of `vehicle`, with `epoch` (scale-out: the
    /// epoch this instance took the vehicle at) instead of the service's.
    pub fn seal_at(&self, vehicle: &str, epoch: u64, payload: &[u8]) -> Vec<u8> {
        let key = self.vehicle_key(vehicle);
        Seal::new(key.as_ref(), vehicle, epoch, payload).encode()
    }

    /// The key of `vehicle`'s plans (derived from the master key), when plans are
    /// signed.
    pub fn vehicle_key(&self, vehicle: &str) -> Option<PlanKey> {
        self.master.as_ref().map(|m| m.for_vehicle(vehicle))
    }
}

impl ZenohSettings {
    /// Reads [`Self::plan_signing_key`], when set.
    ///
    /// # Errors
    /// When the file cannot be read or is not a hex key.
    pub fn read_plan_signing_key(&self) -> anyhow::Result<Option<PlanKey>> {
        let Some(path) = &self.plan_signing_key else {
            return Ok(None);
        };
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("reading plan signing key {}: {e}", path.display()))?;
        PlanKey::from_hex(&text)
            .map(Some)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
    }
}

/// A free TCP port on 127.0.0.1 (bind to port 0, read it, release it), for loopback
/// endpoints in tests and the demo.
///
/// # Errors
/// When no socket can be bound.
pub fn free_loopback_port() -> std::io::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(l.local_addr()?.port())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        z: ZenohArgs,
    }

    #[tokio::test]
    async fn vehicle_event_queue_is_bounded_latest_wins_and_keeps_order() {
        let q = EventQueue::default();
        q.push(VehicleEvent::LinkUp);
        let extra = 10;
        let mut dropped = 0;
        for k in 0..OBSERVATION_QUEUE + extra {
            dropped += usize::from(q.push(VehicleEvent::Observation(k.to_string().into())));
        }
        for k in 0..MISSION_QUEUE + 1 {
            dropped += usize::from(q.push(VehicleEvent::Mission(format!("m{k}").into())));
        }
        q.push(VehicleEvent::LinkLost);
        assert_eq!(dropped, extra + 1);
        q.close();
        let mut seen = Vec::new();
        while let Some(e) = q.pop().await {
            seen.push(match e {
                VehicleEvent::Observation(b) | VehicleEvent::Mission(b) => {
                    String::from_utf8(b).unwrap()
                }
                VehicleEvent::LinkUp => "up".into(),
                VehicleEvent::LinkLost => "lost".into(),
            });
        }
        assert_eq!(seen.len(), 1 + OBSERVATION_QUEUE + MISSION_QUEUE + 1);
        assert_eq!(seen[0], "up");
        // The newest observations, in order; the oldest went first.
        assert_eq!(seen[1], extra.to_string());
        assert_eq!(
            seen[OBSERVATION_QUEUE],
            (OBSERVATION_QUEUE + extra - 1).to_string()
        );
        assert_eq!(seen[OBSERVATION_QUEUE + 1], "m1");
        assert_eq!(seen.last().map(String::as_str), Some("lost"));
    }

    /// A vehicle's worker takes the observations at the front of its queue together:
    /// at most the batch size, never past another event (a mission, a link event),
    /// which stays for after them.
    #[tokio::test]
    async fn queued_observations_are_taken_together_up_to_the_next_other_event() {
        let q = EventQueue::default();
        for k in 0..5 {
            q.push(VehicleEvent::Observation(format!("o{k}").into()));
        }
        q.push(VehicleEvent::Mission("m".into()));
        q.push(VehicleEvent::Observation("o5".into()));
        let text = |v: Vec<Vec<u8>>| -> Vec<String> {
            v.into_iter()
                .map(|b| String::from_utf8(b).unwrap())
                .collect()
        };
        assert_eq!(text(q.pop_observations(3)), ["o0", "o1", "o2"]);
        assert_eq!(text(q.pop_observations(10)), ["o3", "o4"]);
        assert!(q.pop_observations(10).is_empty(), "not past the mission");
        assert!(matches!(q.pop().await, Some(VehicleEvent::Mission(_))));
        assert_eq!(text(q.pop_observations(10)), ["o5"]);
    }

    #[test]
    fn keys_round_trip_ids() {
        let k = Keys::new("site/a");
        assert_eq!(k.observations("r1"), "site/a/vehicles/r1/observations");
        assert_eq!(k.vehicle_id("site/a/vehicles/r1/observations"), Some("r1"));
        assert_eq!(k.vehicle_id("site/a/vehicles//plan"), None);
        assert_eq!(k.vehicle_id("other/vehicles/r1/plan"), None);
        assert_eq!(k.plan_query(), "site/a/plan");
        // Scale-out keys.
        use crate::service::replica::Field;
        assert_eq!(k.service("i-1"), "site/a/services/i-1");
        assert_eq!(k.service_id("site/a/services/i-1"), Some("i-1"));
        assert_eq!(k.service_id("site/a/services/"), None);
        assert_eq!(k.service_id("site/a/services/x/y"), None);
        let rec = k.fleet_record("r1", Field::Mission);
        assert_eq!(rec, "site/a/fleet/vehicles/r1/mission");
        assert_eq!(k.fleet_key(&rec), Some(("r1", Field::Mission)));
        assert_eq!(
            k.fleet_key("site/a/fleet/vehicles/r1/config"),
            Some(("r1", Field::Config))
        );
        assert_eq!(k.fleet_key("site/a/fleet/vehicles/r1/other"), None);
        assert_eq!(k.fleet_key("site/a/fleet/vehicles/r1"), None);
    }

    #[test]
    fn a_published_plan_names_its_instance_only_with_scale_out() {
        let plan = crate::wire::Plan {
            vehicle: "r1".into(),
            seq: 3,
            t0: 1.0,
            valid_until: 2.0,
            mode: "tracking".into(),
            trajectory: Vec::new(),
        };
        let encoded = crate::service::outputs::EncodedPlan::new(plan.clone());
        let plain = published_plan(&encoded.json, None);
        assert_eq!(plain, serde_json::to_vec(&plan).unwrap());
        let named = published_plan(&encoded.json, Some("a"));
        let v: serde_json::Value = serde_json::from_slice(&named).unwrap();
        assert_eq!(v["instance"], "a");
        // Vehicles read it as the same plan.
        let back: crate::wire::Plan = serde_json::from_slice(&named).unwrap();
        assert_eq!(back, plan);
        // Not an object (a plan that could not be encoded): left alone.
        assert_eq!(published_plan("null", Some("a")), b"null");
        assert_eq!(published_plan("{}", Some("a")), br#"{"instance":"a"}"#);
    }

    #[test]
    fn instance_ids_are_checked() {
        use crate::service::config::zenoh_settings::validate_instance_id;
        assert!(validate_instance_id("site-a.1_x").is_ok());
        for bad in ["", "a/b", "a*", &"x".repeat(65)] {
            let e = validate_instance_id(bad).unwrap_err().to_string();
            assert!(e.contains("--instance-id"), "{e}");
        }
        let cli = Cli::parse_from(["x", "--instance-id", "a"]);
        let e = cli.z.to_settings().validate().unwrap_err().to_string();
        assert!(e.contains("needs --scale-out"), "{e}");
        let cli = Cli::parse_from(["x", "--scale-out", "--instance-id", "a"]);
        let s = cli.z.to_settings();
        assert!(s.validate().is_ok() && s.scale_out);
        assert_eq!(s.instance_id.as_deref(), Some("a"));
    }

    #[test]
    fn config_from_settings() {
        let s = ZenohSettings {
            mode: Some(ZenohMode::Client),
            listen: vec!["tcp/127.0.0.1:7999".into()],
            connect: vec!["tcp/127.0.0.1:7447".into(), "tcp/10.0.0.1:7447".into()],
            multicast_scouting: Some(false),
            ..ZenohSettings::default()
        };
        let c = s.to_config().unwrap();
        assert_eq!(c.get_json("mode").unwrap(), "\"client\"");
        let connect = c.get_json("connect/endpoints").unwrap();
        assert!(connect.contains("tcp/10.0.0.1:7447"), "{connect}");
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(
            c.get_json("transport/link/tx/queue/size/data_high")
                .unwrap(),
            crate::service::config::zenoh_settings::PLAN_QUEUE_BATCHES.to_string()
        );
        let timeout = c.get_json("connect/timeout_ms").unwrap();
        assert!(timeout.contains("\"client\":-1"), "{timeout}");
    }

    #[test]
    fn config_file_connect_timeout_wins() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("z.json5");
        std::fs::write(
            &path,
            r#"{ mode: "client", connect: { timeout_ms: 2000 } }"#,
        )
        .unwrap();
        let s = ZenohSettings {
            config_file: Some(path),
            ..ZenohSettings::default()
        };
        let c = s.to_config().unwrap();
        assert_eq!(c.get_json("connect/timeout_ms").unwrap(), "2000");
    }

    #[test]
    fn bad_values_are_errors() {
        let s = ZenohSettings {
            connect: vec!["nonsense".into()],
            ..ZenohSettings::default()
        };
        assert!(s.to_config().is_err());
        let s = ZenohSettings {
            prefix: "a/*".into(),
            ..ZenohSettings::default()
        };
        assert!(s.to_config().is_err());
        let s = ZenohSettings {
            config_file: Some("/nonexistent/zenoh.json5".into()),
            ..ZenohSettings::default()
        };
        assert!(s.to_config().is_err());
    }

    #[test]
    fn config_file_is_the_base_and_flags_override() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("z.json5");
        std::fs::write(
            &path,
            r#"{ mode: "client", connect: { endpoints: ["tcp/192.168.1.1:7447"] },
                 transport: { auth: { usrpwd: { user: "pursuit", password: "secret" } } } }"#,
        )
        .unwrap();
        let cli = Cli::parse_from([
            "x",
            "--zenoh-config",
            path.to_str().unwrap(),
            "--zenoh-mode",
            "peer",
            "--no-multicast-scouting",
        ]);
        let s = cli.z.to_settings();
        let c = s.to_config().unwrap();
        assert_eq!(c.get_json("mode").unwrap(), "\"peer\"");
        assert!(c
            .get_json("connect/endpoints")
            .unwrap()
            .contains("192.168.1.1"));
        assert!(c
            .get_json("transport/auth/usrpwd/user")
            .unwrap()
            .contains("pursuit"));
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
    }

    #[test]
    fn repeatable_flags() {
        let cli = Cli::parse_from([
            "x",
            "--zenoh-connect",
            "tcp/a:1",
            "--zenoh-connect",
            "tcp/b:2",
            "--zenoh-listen",
            "tcp/0.0.0.0:7447",
        ]);
        let s = cli.z.to_settings();
        assert_eq!(s.connect, vec!["tcp/a:1", "tcp/b:2"]);
        assert_eq!(s.listen, vec!["tcp/0.0.0.0:7447"]);
        assert!(s.enabled);
        assert_eq!(s.prefix, "pursuit");
    }

    #[test]
    fn settings_deserialize_with_defaults() {
        let s: ZenohSettings =
            serde_json::from_str(r#"{"mode":"router","connect":["tcp/x:1"]}"#).unwrap();
        assert_eq!(s.mode, Some(ZenohMode::Router));
        assert!(s.enabled);
        assert_eq!(s.prefix, "pursuit");
    }

    /// Each vehicle's output keys are declared once and reused; past the limit the
    /// cache starts again; a put on a declared key reaches a wildcard subscriber.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn output_keys_are_declared_once_per_vehicle_within_the_limit() {
        use ::zenoh::Wait as _;
        let port = free_loopback_port().unwrap();
        let session = ZenohSettings::loopback_listener(port).open().await.unwrap();
        let keys = Keys::new("t");
        let declared = DeclaredKeys::new(2);
        let a = declared.get(&session, &keys, "a").expect("declared");
        assert_eq!(a.plan.as_str(), keys.plan("a"));
        assert_eq!(a.estimate.as_str(), keys.estimate("a"));
        assert_eq!(a.observations.as_str(), keys.observations("a"));
        let again = declared.get(&session, &keys, "a").unwrap();
        assert!(Arc::ptr_eq(&a, &again), "declared again");
        declared.get(&session, &keys, "b").unwrap();
        assert_eq!(declared.by_vehicle.lock().unwrap().len(), 2);
        // A third vehicle: the cache starts again with it.
        declared.get(&session, &keys, "c").unwrap();
        let held: Vec<String> = declared
            .by_vehicle
            .lock()
            .unwrap()
            .keys()
            .cloned()
            .collect();
        assert_eq!(held, vec!["c".to_string()]);
        let sub = session
            .declare_subscriber(keys.all_vehicles("plan"))
            .await
            .unwrap();
        let c = declared.get(&session, &keys, "c").unwrap();
        session.put(c.plan.clone(), "p").wait().unwrap();
        let got = tokio::time::timeout(std::time::Duration::from_secs(10), sub.recv_async())
            .await
            .unwrap()
            .unwrap();
        assert_eq!(got.key_expr().as_str(), keys.plan("c"));
        session.close().await.unwrap();
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn two_loopback_sessions_talk() {
        let port = free_loopback_port().unwrap();
        let a = ZenohSettings::loopback_listener(port).open().await.unwrap();
        let b = ZenohSettings::loopback_connector(port)
            .open()
            .await
            .unwrap();
        let sub = a.declare_subscriber("t/x").await.unwrap();
        let live = a
            .liveliness()
            .declare_subscriber("t/alive/*")
            .history(true)
            .await
            .unwrap();
        let token = b.liveliness().declare_token("t/alive/b").await.unwrap();
        let t = std::time::Duration::from_secs(10);
        let s = tokio::time::timeout(t, live.recv_async())
            .await
            .unwrap()
            .unwrap();
        assert_eq!(s.kind(), SampleKind::Put);
        // Publications may be declared before the subscriber's interest propagated:
        // repeat until one arrives.
        let got = tokio::time::timeout(t, async {
            loop {
                b.put("t/x", "hello").await.unwrap();
                if let Ok(Ok(s)) =
                    tokio::time::timeout(std::time::Duration::from_millis(200), sub.recv_async())
                        .await
                {
                    break s.payload().try_to_string().unwrap().into_owned();
                }
            }
        })
        .await
        .unwrap();
        assert_eq!(got, "hello");
        drop(token);
        b.close().await.unwrap();
        let s = tokio::time::timeout(t, live.recv_async())
            .await
            .unwrap()
            .unwrap();
        assert_eq!(s.kind(), SampleKind::Delete);
        a.close().await.unwrap();
    }
}
