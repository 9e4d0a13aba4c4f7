//! Per-vehicle actors: one tokio task per vehicle owning its [`VehicleState`], fed by a
//! bounded command channel and a bounded, latest-wins observation queue, running its
//! solves off the async reactor (on the shared [`ReplanPool`], each replan bounded by
//! the remaining validity of the vehicle's current plan) and publishing plans and
//! estimates to the service's [`Outbox`] (latest value per vehicle) and output channel. Each actor keeps one
//! [`Replanner`] for its vehicle (built by [`tracking_replanner`] for the configured planner):
//! every replan is answered by it from its warm state; a cold start of the state machine
//! (link loss, new mission, new configuration) resets it or, for another planner or
//! epoch, replaces it.
//!
//! Nothing queues without bound: commands are rare and awaited (bounded channel);
//! observations go to a queue of [`OBSERVATION_QUEUE`] entries that drops its *oldest*
//! entry when full (latest wins; the dropped observation's caller, if any, gets
//! `503 overloaded`); at most one solve per vehicle is in flight, replans that come due
//! meanwhile coalesce into one solve from the latest estimate; callers waiting for a
//! plan are capped at [`MAX_PLAN_WAITERS`].
//!
//! Each actor also keeps its mission's status history ([`MissionHistory`]): whenever
//! the state machine's mission status changes, the transition is recorded (with the
//! wall-clock time) and a `mission` event is published on the event bus.

// Problems are returned by value across the transports (the contract type).
#![allow(clippy::result_large_err)]

use super::events::{EventBus, MissionEvent};
use super::mission::{etag_of, MissionHistory, MissionStatus, MissionTransition, MissionView};
use super::outputs::{EncodedPlan, Outbox, Output};
use super::ownership::Ownership;
use super::scheduler::{ReplanPool, Start};
use super::telemetry::Telemetry;
use super::vehicle_state::{
    Action, LinkLossCause, Mission, PlanJob, SolveFailure, VehicleConfig, VehicleState,
};
use crate::error::ValidationError;
use crate::plan::replan::{tracking_replanner, Replan, ReplanInput, Replanner};
use crate::plan::{Cancel, PlannerKind};
use crate::wire::{Estimate, Observation, Plan, Problem};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::{broadcast, mpsc, oneshot, watch, Notify};
use tokio::task::JoinHandle;
use tracing::Instrument;

/// Observations buffered per vehicle before the oldest is dropped.
pub const OBSERVATION_QUEUE: usize = 32;
/// Most callers waiting for one vehicle's next plan; more get the current plan at once.
pub const MAX_PLAN_WAITERS: usize = 64;
const COMMAND_QUEUE: usize = 16;

/// The service's monotonic clock, in seconds since the service started, and the Unix
/// time of that start (read once: absolute times are mapped through it, so a wall-clock
/// step while running does not move them).
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    start: tokio::time::Instant,
    unix_start: f64,
}

impl Default for Clock {
    fn default() -> Self {
        let unix_start = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        Self {
            start: tokio::time::Instant::now(),
            unix_start,
        }
    }
}

impl Clock {
    /// Unix time (s) of the service's start (service time 0).
    pub fn unix_start(&self) -> f64 {
        self.unix_start
    }

    /// Unix time (s) now, on the service's monotonic clock.
    pub fn unix(&self) -> f64 {
        self.unix_start + self.now()
    }

    /// Seconds since start.
    pub fn now(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// The instant `t` seconds after start.
    pub fn instant(&self, t: f64) -> tokio::time::Instant {
        let t = if t.is_finite() {
            t.clamp(0.0, 1e9)
        } else {
            1e9
        };
        self.start + std::time::Duration::from_secs_f64(t)
    }
}

/// What a vehicle looks like from outside (`GET /v1/vehicles/{id}`).
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
#[schema(as = Vehicle)]
pub struct VehicleView {
    pub id: String,
    pub config: VehicleConfig,
    /// The current mission with its status, `eta`, revision and history (absent
    /// without a mission, also after a cancel).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mission: Option<MissionView>,
    /// The current plan's mode.
    #[schema(value_type = crate::wire::schema::ModeName)]
    pub mode: String,
    /// `unknown`, `up` or `lost`.
    #[schema(value_type = super::vehicle_state::Link)]
    pub link: String,
    /// Replan period in use (s).
    pub update_period: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub estimate: Option<Estimate>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plan: Option<Plan>,
    /// Why the last replan failed, if it did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub last_failure: Option<String>,
    /// Unix time (s) of the vehicle clock's 0, as measured at the first observation of
    /// its current session (how `t_unix` maps to the vehicle's `t`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub clock_epoch: Option<f64>,
    /// The mission's target where the service places it at the estimate's `t` (what
    /// the next replan aims at).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub target: Option<crate::wire::Target>,
    /// Replans answered since the vehicle was registered.
    pub replans: u64,
    /// Of them, those the vehicle's replanner warm-started from its previous plan.
    pub warm_replans: u64,
}

/// The mission of `s` as shown (status from the state machine, transitions from
/// `history`).
fn mission_view_of(s: &VehicleState, history: &MissionHistory) -> Option<MissionView> {
    let (mission, p) = (s.mission()?, s.mission_progress()?);
    let (entries, dropped) = history.of(p.revision);
    Some(MissionView {
        mission: mission.clone(),
        status: p.status,
        eta: p.eta,
        revision: p.revision,
        etag: etag_of(p.revision),
        history: entries,
        history_dropped: dropped,
    })
}

fn view_of(s: &VehicleState, history: &MissionHistory) -> VehicleView {
    VehicleView {
        id: s.id().to_string(),
        config: s.config().clone(),
        mission: mission_view_of(s, history),
        mode: s.mode().to_string(),
        link: s.link().as_str().to_string(),
        update_period: s.update_period(),
        estimate: s.estimate().cloned(),
        plan: (s.plan().seq > 0).then(|| s.plan().clone()),
        last_failure: s.last_failure().map(str::to_string),
        clock_epoch: s.clock_epoch(),
        target: s.mission_target(),
        replans: s.replan_counts().0,
        warm_replans: s.replan_counts().1,
    }
}

/// The answer to one observation: the new estimate and the plan current after it.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct ObserveReply {
    pub estimate: Estimate,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plan: Option<Plan>,
}

type ObserveResult = Result<ObserveReply, Problem>;

struct PendingObservation {
    obs: Observation,
    reply: Option<oneshot::Sender<ObserveResult>>,
    wait_for_plan: bool,
}

/// The bounded latest-wins observation queue of one vehicle.
struct ObservationQueue {
    queue: Mutex<QueueState>,
    notify: Notify,
}

#[derive(Default)]
struct QueueState {
    items: VecDeque<PendingObservation>,
    /// The actor has stopped: pushes are answered `unavailable` at once.
    closed: bool,
}

impl ObservationQueue {
    fn new() -> Self {
        Self {
            queue: Mutex::new(QueueState {
                items: VecDeque::with_capacity(OBSERVATION_QUEUE),
                closed: false,
            }),
            notify: Notify::new(),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, QueueState> {
        self.queue.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn push(&self, p: PendingObservation, telemetry: &Telemetry) {
        let dropped = {
            let mut q = self.lock();
            if q.closed {
                Some((p, unavailable()))
            } else {
                let dropped = if q.items.len() >= OBSERVATION_QUEUE {
                    q.items.pop_front().map(|d| {
                        (
                            d,
                            overloaded_problem("superseded by newer observations of this vehicle"),
                        )
                    })
                } else {
                    None
                };
                q.items.push_back(p);
                dropped
            }
        };
        if let Some((d, problem)) = dropped {
            telemetry.observation("dropped");
            if let Some(r) = d.reply {
                let _ = r.send(Err(problem));
            }
        }
        self.notify.notify_one();
    }

    fn drain(&self) -> Vec<PendingObservation> {
        self.lock().items.drain(..).collect()
    }

    /// Refuses further observations and answers the queued ones `unavailable`.
    fn close(&self) {
        let left: Vec<_> = {
            let mut q = self.lock();
            q.closed = true;
            q.items.drain(..).collect()
        };
        for p in left {
            if let Some(r) = p.reply {
                let _ = r.send(Err(unavailable()));
            }
        }
    }
}

fn overloaded_problem(detail: &str) -> Problem {
    Problem::new(503, "overloaded", "Overloaded", detail)
}

pub(crate) fn unavailable() -> Problem {
    Problem::new(
        503,
        "unavailable",
        "Unavailable",
        "the vehicle's actor has stopped (deleted or shutting down)",
    )
}

enum Command {
    SetConfig(
        Box<VehicleConfig>,
        oneshot::Sender<Result<(), ValidationError>>,
    ),
    /// Set the mission (with its revision); answers it as shown.
    SetMission(Mission, u64, oneshot::Sender<Option<MissionView>>),
    /// Cancel the mission (the cancel's revision); answers it as it was cancelled, when
    /// there was one.
    CancelMission(u64, oneshot::Sender<Option<MissionView>>),
    LinkUp,
    LinkLost,
    /// A plan another instance published for this vehicle (scale-out).
    Follow(Box<Plan>),
    /// Stop the actor; with `farewell`, publish a `stopped` plan first.
    Stop {
        farewell: bool,
    },
}

/// Shared by every actor of one service.
pub struct ActorContext {
    /// Every output, for in-process observers (lossy).
    pub outputs: broadcast::Sender<Output>,
    /// What the transports must deliver (latest value per vehicle).
    pub outbox: Arc<Outbox>,
    pub telemetry: Arc<Telemetry>,
    /// Where replans run.
    pub replans: ReplanPool,
    /// Longest deadline of one replan (the configured solve deadline).
    pub solve_deadline: Duration,
    pub clock: Clock,
    /// Where `mission` events go.
    pub events: EventBus,
    /// Rebuilds a vehicle's state from the store when its actor panicked (`None`: no
    /// longer registered, or the store is closed; the actor then ends). Without it a
    /// panicked actor ends.
    pub restore: Option<Restore>,
    /// Which vehicles this instance replans (all, without scale-out).
    pub ownership: Arc<Ownership>,
}

/// Rebuilds vehicle `id`'s state from the store (a blocking read: called on the
/// blocking pool).
pub type Restore = Arc<dyn Fn(&str) -> Option<VehicleState> + Send + Sync>;

/// Longest pause before restarting an actor that keeps panicking (the pause doubles
/// with each restart that follows a short run, from [`RESTART_PAUSE`]).
pub const MAX_RESTART_PAUSE: Duration = Duration::from_secs(5);
/// Pause before the first restart of a panicked actor.
pub const RESTART_PAUSE: Duration = Duration::from_millis(20);
/// An actor that ran this long before panicking counts as healthy: its next restart
/// pauses [`RESTART_PAUSE`] again.
const HEALTHY_RUN: Duration = Duration::from_secs(10);

/// A handle on one vehicle's actor.
#[derive(Clone)]
pub struct VehicleHandle {
    /// Held while the vehicle's mission is written and handed to its actor (and while
    /// the vehicle is deleted): one vehicle's mission writes in order, every vehicle's
    /// at once (the store commits them together).
    missions: Arc<tokio::sync::Mutex<()>>,
    commands: mpsc::Sender<Command>,
    observations: Arc<ObservationQueue>,
    view: watch::Receiver<VehicleView>,
    telemetry: Arc<Telemetry>,
}

impl VehicleHandle {
    /// The vehicle's mission lock (see the field): taken after the registry's, never
    /// while holding it the other way round.
    pub async fn lock_missions(&self) -> tokio::sync::OwnedMutexGuard<()> {
        self.missions.clone().lock_owned().await
    }

    /// Whether `other` is a handle on the same actor (not one of a vehicle deleted and
    /// registered again under the same id).
    pub fn same(&self, other: &VehicleHandle) -> bool {
        Arc::ptr_eq(&self.missions, &other.missions)
    }

    /// The vehicle as it is now.
    pub fn view(&self) -> VehicleView {
        self.view.borrow().clone()
    }

    /// Queues an observation and waits for its estimate (and, with `wait_for_plan`, the
    /// plan it triggers, when it triggers one).
    ///
    /// # Errors
    /// 422 for an invalid observation, 503 when superseded or the actor stopped.
    pub async fn observe(&self, obs: Observation, wait_for_plan: bool) -> ObserveResult {
        let (tx, rx) = oneshot::channel();
        self.observations.push(
            PendingObservation {
                obs,
                reply: Some(tx),
                wait_for_plan,
            },
            &self.telemetry,
        );
        rx.await.unwrap_or_else(|_| Err(unavailable()))
    }

    /// Queues several observations at once, in order, and waits for each one's
    /// estimate: the actor takes them in one turn (a backlog of a vehicle's
    /// observations is not worked off one round trip each). Answers in the same order.
    pub async fn observe_all(&self, all: Vec<Observation>) -> Vec<ObserveResult> {
        let replies: Vec<_> = all
            .into_iter()
            .map(|obs| {
                let (tx, rx) = oneshot::channel();
                self.observations.push(
                    PendingObservation {
                        obs,
                        reply: Some(tx),
                        wait_for_plan: false,
                    },
                    &self.telemetry,
                );
                rx
            })
            .collect();
        let mut out = Vec::with_capacity(replies.len());
        for rx in replies {
            out.push(rx.await.unwrap_or_else(|_| Err(unavailable())));
        }
        out
    }

    /// Replaces the configuration.
    ///
    /// # Errors
    /// 422 when the actor rejects it, 503 when the actor stopped.
    pub async fn set_config(&self, config: VehicleConfig) -> Result<(), Problem> {
        let (tx, rx) = oneshot::channel();
        self.commands
            .send(Command::SetConfig(Box::new(config), tx))
            .await
            .map_err(|_| unavailable())?;
        match rx.await {
            Ok(Ok(())) => Ok(()),
            Ok(Err(e)) => Err(Problem::from_validation(&e)),
            Err(_) => Err(unavailable()),
        }
    }

    /// Replaces the mission (store `revision`); the mission as shown now (`pending`).
    ///
    /// # Errors
    /// 503 when the actor stopped.
    pub async fn set_mission(
        &self,
        mission: Mission,
        revision: u64,
    ) -> Result<Option<MissionView>, Problem> {
        self.send_mission(mission, revision)
            .await?
            .await
            .map_err(|_| unavailable())
    }

    /// [`Self::set_mission`] in two steps: the command queued to the actor (in order
    /// with the vehicle's other commands), then its answer awaited (a caller holding a
    /// lock releases it in between: the actor's turn can take long under load).
    ///
    /// # Errors
    /// 503 when the actor stopped.
    pub async fn send_mission(
        &self,
        mission: Mission,
        revision: u64,
    ) -> Result<oneshot::Receiver<Option<MissionView>>, Problem> {
        let (tx, rx) = oneshot::channel();
        self.commands
            .send(Command::SetMission(mission, revision, tx))
            .await
            .map_err(|_| unavailable())?;
        Ok(rx)
    }

    /// Cancels the mission (publishing a `stopped` plan; `revision` is the cancel's);
    /// the mission as cancelled (status `cancelled`), `None` when there was none.
    ///
    /// # Errors
    /// 503 when the actor stopped.
    pub async fn cancel_mission(&self, revision: u64) -> Result<Option<MissionView>, Problem> {
        let (tx, rx) = oneshot::channel();
        self.commands
            .send(Command::CancelMission(revision, tx))
            .await
            .map_err(|_| unavailable())?;
        rx.await.map_err(|_| unavailable())
    }

    /// The liveliness token appeared.
    pub async fn link_up(&self) {
        let _ = self.commands.send(Command::LinkUp).await;
    }

    /// The liveliness token disappeared.
    pub async fn link_lost(&self) {
        let _ = self.commands.send(Command::LinkLost).await;
    }

    /// A plan another instance published for this vehicle (scale-out). Never waits:
    /// when the actor's command queue is full the plan is skipped (the next one
    /// follows; the `seq` floor is also kept by [`Ownership`]).
    pub fn follow(&self, plan: Plan) {
        let _ = self.commands.try_send(Command::Follow(Box::new(plan)));
    }
}

/// Every vehicle's actor.
pub struct Fleet {
    ctx: Arc<ActorContext>,
    vehicles: Mutex<HashMap<String, (VehicleHandle, JoinHandle<()>)>>,
}

impl Fleet {
    /// An empty fleet.
    pub fn new(ctx: ActorContext) -> Self {
        Self {
            ctx: Arc::new(ctx),
            vehicles: Mutex::new(HashMap::new()),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<String, (VehicleHandle, JoinHandle<()>)>> {
        self.vehicles.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The service's clock.
    pub fn clock(&self) -> Clock {
        self.ctx.clock
    }

    /// The handle of vehicle `id`.
    pub fn get(&self, id: &str) -> Option<VehicleHandle> {
        self.lock().get(id).map(|(h, _)| h.clone())
    }

    /// Number of vehicles.
    pub fn len(&self) -> usize {
        self.lock().len()
    }

    /// Whether there is none.
    pub fn is_empty(&self) -> bool {
        self.lock().is_empty()
    }

    /// Every vehicle's view, sorted by id.
    pub fn views(&self) -> Vec<VehicleView> {
        self.page(None, usize::MAX).0
    }

    /// At most `limit` views of the vehicles whose id sorts after `after`, by id, and
    /// whether more follow (keyset paging: a vehicle present for the whole walk is seen
    /// exactly once, whatever is added or removed meanwhile).
    pub fn page(&self, after: Option<&str>, limit: usize) -> (Vec<VehicleView>, bool) {
        let mut handles: Vec<(String, VehicleHandle)> = self
            .lock()
            .iter()
            .filter(|(id, _)| after.is_none_or(|a| id.as_str() > a))
            .map(|(id, (h, _))| (id.clone(), h.clone()))
            .collect();
        handles.sort_by(|a, b| a.0.cmp(&b.0));
        let more = handles.len() > limit;
        let views = handles.iter().take(limit).map(|(_, h)| h.view()).collect();
        (views, more)
    }

    /// Number of vehicles by plan mode.
    pub fn modes(&self) -> BTreeMap<String, usize> {
        let mut m = BTreeMap::new();
        for (h, _) in self.lock().values() {
            *m.entry(h.view.borrow().mode.clone()).or_insert(0) += 1;
        }
        m
    }

    /// Starts the actor of a new vehicle (replacing nothing: the caller checked). The
    /// actor runs under a supervisor: should it panic, the vehicle keeps being served by
    /// a fresh actor on the same handle (see [`supervise`]).
    pub fn spawn(&self, mut state: VehicleState) -> VehicleHandle {
        state.set_time_base(self.ctx.clock.unix_start());
        let id = state.id().to_string();
        let (cmd_tx, cmd_rx) = mpsc::channel(COMMAND_QUEUE);
        let mut history = MissionHistory::default();
        if let Some(p) = state.mission_progress() {
            // A restored mission starts again from `pending`.
            history.record(p.revision, transition(&state, p.status, p.since));
        }
        let (view_tx, view_rx) = watch::channel(view_of(&state, &history));
        let observations = Arc::new(ObservationQueue::new());
        let handle = VehicleHandle {
            missions: Arc::new(tokio::sync::Mutex::new(())),
            commands: cmd_tx,
            observations: observations.clone(),
            view: view_rx,
            telemetry: self.ctx.telemetry.clone(),
        };
        // A root span: the actor outlives the request that created it.
        let span = tracing::info_span!(parent: None, "vehicle", id = %id);
        let task = tokio::spawn(
            supervise(
                state,
                self.ctx.clone(),
                Arc::new(view_tx),
                observations,
                cmd_rx,
                history,
            )
            .instrument(span),
        );
        if let Some((old, old_task)) = self.lock().insert(id, (handle.clone(), task)) {
            // Not expected (callers check), but never leak an actor.
            let _ = old.commands.try_send(Command::Stop { farewell: false });
            drop(old_task);
        }
        handle
    }

    /// Stops and removes vehicle `id` (publishing a `stopped` plan); its last view.
    pub async fn remove(&self, id: &str) -> Option<VehicleView> {
        let (h, task) = self.lock().remove(id)?;
        let _ = h.commands.send(Command::Stop { farewell: true }).await;
        let _ = task.await;
        Some(h.view())
    }

    /// Stops every actor and waits for them. With `farewell`, every vehicle whose link
    /// is up gets a last `stopped` plan on the output channel first (its current plan
    /// is terminated rather than left to run until `valid_until`).
    pub async fn stop_all(&self, farewell: bool) {
        let all: Vec<_> = self.lock().drain().collect();
        for (_, (h, _)) in &all {
            let _ = h.commands.send(Command::Stop { farewell }).await;
        }
        for (_, (_, task)) in all {
            let _ = task.await;
        }
    }
}

struct Waiter {
    reply: oneshot::Sender<ObserveResult>,
    estimate: Estimate,
}

/// A finished replan: the job solved (the queued one, or it re-based to the newest
/// estimate), its result, and when the observation it was built from arrived (`None`:
/// the one of the job as queued).
type Solved = (Box<PlanJob>, Result<Replan, SolveFailure>, Option<Instant>);

/// A waiting replan re-based to the newest estimate, and when that observation arrived.
type Requeued = (Box<PlanJob>, Option<Instant>);

struct Actor {
    state: VehicleState,
    ctx: Arc<ActorContext>,
    view: Arc<watch::Sender<VehicleView>>,
    waiters: Vec<Waiter>,
    observations: Arc<ObservationQueue>,
    /// The vehicle's replanner, its warm state between replans; locked by the (single)
    /// solve in flight, so a solve that missed its deadline still hands it on.
    replanner: Arc<Mutex<Option<WarmReplanner>>>,
    /// The solve in flight re-based to the newest estimate, taken by the replan worker
    /// when it starts (see [`VehicleState::refreshed_job`]); with when its observation
    /// arrived.
    queued: Arc<Mutex<Option<Requeued>>>,
    /// The job of the solve in flight as first queued.
    in_flight: Option<Box<PlanJob>>,
    /// When the latest accepted observation arrived.
    observed: Option<Instant>,
    /// When the observation the solve in flight answers arrived.
    solve_observed: Option<Instant>,
    /// The current mission's status transitions.
    history: MissionHistory,
    /// The [`Ownership`] generation the state's ownership was last synced at.
    owner_generation: Option<u64>,
}

/// Service wall-clock time, UNIX seconds.
fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// A transition of `state`'s mission to `status` (vehicle time `t`), stamped now.
fn transition(state: &VehicleState, status: MissionStatus, t: Option<f64>) -> MissionTransition {
    MissionTransition {
        status,
        t: t.or_else(|| state.estimate().map(|e| e.t)),
        at: unix_now(),
        seq: state.plan().seq,
    }
}

/// A replanner and the cold-start epoch and planner it serves.
struct WarmReplanner {
    epoch: u64,
    kind: PlannerKind,
    replanner: Box<dyn Replanner>,
}

/// One replan of `job` on the vehicle's replanner: a new replanner for a new epoch or
/// planner (cold start), a reset one for a cold job. `Ok(None)` when the replanner is
/// still held by an earlier solve that went past its deadline (never wait for it).
///
/// # Errors
/// What the planner rejects.
fn replan_job(
    warm: &Mutex<Option<WarmReplanner>>,
    job: &PlanJob,
    cancel: &Cancel,
) -> Result<Option<Replan>, ValidationError> {
    // A solve that panicked leaves its replanner behind: start cold.
    let mut guard = match warm.try_lock() {
        Ok(g) => g,
        Err(std::sync::TryLockError::Poisoned(poisoned)) => {
            let mut g = poisoned.into_inner();
            *g = None;
            g
        }
        Err(std::sync::TryLockError::WouldBlock) => return Ok(None),
    };
    let reusable = guard
        .as_ref()
        .is_some_and(|w| w.epoch == job.epoch && w.kind == job.kind);
    if !reusable {
        *guard = Some(WarmReplanner {
            epoch: job.epoch,
            kind: job.kind,
            replanner: tracking_replanner(job.kind, &job.scene)?,
        });
    }
    let w = guard.as_mut().expect("just set");
    #[cfg(test)]
    super::scheduler::test_hooks::planner(job.scene.limits.v_max);
    #[cfg(test)]
    super::scheduler::test_hooks::slow_replan(job.scene.limits.v_max, cancel);
    if job.cold {
        w.replanner.reset();
    }
    let scene = &job.scene;
    w.replanner
        .replan_cancellable(
            &ReplanInput {
                t0: job.t0,
                state: scene.pursuer,
                aim: scene.aim,
                obstacles: &scene.obstacles,
            },
            cancel,
        )
        .map(Some)
}

/// Closes the observation queue however the supervisor ends (stopped, or its task
/// dropped at shutdown): nobody waits on the vehicle forever.
struct CloseOnDrop(Arc<ObservationQueue>);

impl Drop for CloseOnDrop {
    fn drop(&mut self) {
        self.0.close();
    }
}

/// A future that turns a panic while polling `F` into `Err(message)` (the inner future
/// is then dropped, never polled again).
struct CatchUnwind<F>(Option<std::pin::Pin<Box<F>>>);

impl<F: std::future::Future> std::future::Future for CatchUnwind<F> {
    type Output = Result<F::Output, String>;

    fn poll(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Self::Output> {
        let Some(inner) = self.0.as_mut() else {
            return std::task::Poll::Ready(Err("polled after a panic".into()));
        };
        match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| inner.as_mut().poll(cx))) {
            Ok(std::task::Poll::Pending) => std::task::Poll::Pending,
            Ok(std::task::Poll::Ready(v)) => std::task::Poll::Ready(Ok(v)),
            Err(panic) => {
                self.0 = None;
                std::task::Poll::Ready(Err(super::scheduler::panic_message(panic)))
            }
        }
    }
}

/// Runs a vehicle's actor until it is stopped. When the actor panics (a bug in the
/// estimator, the state machine or the actor itself), the vehicle keeps being served:
/// its state is rebuilt from the store ([`ActorContext::restore`]: configuration and
/// mission), its last plan stays current (plan numbering continues after it, so the
/// vehicle accepts the next one), its link stays up when it was (the link timeout
/// runs from the restart), and a fresh actor takes over the same handle and queues.
/// Restarts are counted in `pursuit_actor_restarts_total`. A vehicle whose actor keeps
/// panicking is restarted after a pause that doubles up to [`MAX_RESTART_PAUSE`].
/// The observation (or command) being handled when the actor panicked is answered
/// `503 unavailable`; the waiting callers likewise.
async fn supervise(
    mut state: VehicleState,
    ctx: Arc<ActorContext>,
    view: Arc<watch::Sender<VehicleView>>,
    observations: Arc<ObservationQueue>,
    mut commands: mpsc::Receiver<Command>,
    mut history: MissionHistory,
) {
    let _close = CloseOnDrop(observations.clone());
    let mut pause = RESTART_PAUSE;
    loop {
        let started = Instant::now();
        let actor = Actor {
            state,
            ctx: ctx.clone(),
            view: view.clone(),
            waiters: Vec::new(),
            observations: observations.clone(),
            replanner: Arc::default(),
            queued: Arc::default(),
            in_flight: None,
            observed: None,
            solve_observed: None,
            history: std::mem::take(&mut history),
            owner_generation: None,
        };
        let panic = match CatchUnwind(Some(Box::pin(actor.run(&mut commands)))).await {
            Ok(()) => return,
            Err(panic) => panic,
        };
        let last = view.borrow().clone();
        ctx.telemetry.actor_restart();
        tracing::error!(panic = %panic, "vehicle actor panicked; restarting it from the store");
        if started.elapsed() >= HEALTHY_RUN {
            pause = RESTART_PAUSE;
        }
        tokio::time::sleep(pause).await;
        pause = (pause * 2).min(MAX_RESTART_PAUSE);
        let Some(restore) = ctx.restore.clone() else {
            return;
        };
        let id = last.id.clone();
        let restored = tokio::task::spawn_blocking(move || restore(&id))
            .await
            .ok()
            .flatten();
        let Some(mut fresh) = restored else {
            tracing::warn!("vehicle not restarted: no longer in the store");
            return;
        };
        fresh.set_time_base(ctx.clock.unix_start());
        if let Some(plan) = last.plan {
            fresh.resume_plan(plan);
        }
        if last.link == super::vehicle_state::Link::Up.as_str() {
            fresh.link_up(ctx.clock.now());
        }
        // The panicked actor's status history is gone: a restored mission starts
        // again from its current status, as after a service restart.
        if let Some(p) = fresh.mission_progress() {
            history.record(p.revision, transition(&fresh, p.status, p.since));
        }
        view.send_replace(view_of(&fresh, &history));
        state = fresh;
    }
}

impl Actor {
    async fn run(mut self, commands: &mut mpsc::Receiver<Command>) {
        let obs = self.observations.clone();
        let (solved_tx, mut solved_rx) = mpsc::channel::<Solved>(2);
        loop {
            let deadline = self
                .state
                .next_deadline()
                .map(|t| self.ctx.clock.instant(t));
            tokio::select! {
                cmd = commands.recv() => {
                    self.sync_owner();
                    match cmd {
                        None => break,
                        Some(Command::Stop { farewell }) => {
                            if farewell {
                                if let Some(p) = self.state.link_lost() {
                                    self.publish(p);
                                }
                            }
                            break;
                        }
                        Some(c) => self.command(c),
                    }
                },
                () = obs.notify.notified() => {
                    self.sync_owner();
                    for p in obs.drain() {
                        self.observation(p, &solved_tx);
                    }
                }
                Some((job, result, observed)) = solved_rx.recv() => {
                    self.in_flight = None;
                    self.sync_owner();
                    if observed.is_some() {
                        self.solve_observed = observed;
                    }
                    if let Some(plan) = self.state.solved(&job, result) {
                        self.publish(plan);
                    }
                    self.drive(&solved_tx);
                    if !self.state.solving() {
                        // No plan came of it (deadline, overload, stale): answer with
                        // the current one.
                        self.answer_waiters();
                    }
                }
                () = sleep_until(deadline) => {
                    self.sync_owner();
                    // An actor polled late (every core solving) finds its timer and an
                    // observation ready at once, and `select!` picks either: a queued
                    // observation is the link alive, not lost.
                    let queued = obs.drain();
                    let now = self.ctx.clock.now();
                    if !queued.is_empty() {
                        for p in queued {
                            self.observation(p, &solved_tx);
                        }
                    } else if !self.waiters.is_empty() {
                        // The vehicle is waiting for our answer over HTTP: its link is
                        // up, it is our solve that is slow.
                        self.state.touch(now);
                    } else if let Some(p) = self.state.tick(now) {
                        self.ctx.telemetry.link_loss(LinkLossCause::Timeout.as_str());
                        tracing::info!("link lost: no observation for the link timeout");
                        self.publish(p);
                    }
                }
            }
            self.refresh_view();
        }
        self.answer_waiters();
    }

    /// Brings the state's ownership up to date when the owners changed (scale-out).
    fn sync_owner(&mut self) {
        let own = &self.ctx.ownership;
        let g = own.generation();
        if self.owner_generation != Some(g) {
            self.owner_generation = Some(g);
            let id = self.state.id().to_string();
            let owned = own.owns(&id);
            if owned != self.state.owned() {
                tracing::info!(owned, "ownership changed");
            }
            self.state.set_owned(owned, own.seq_floor(&id));
        }
    }

    fn command(&mut self, c: Command) {
        match c {
            Command::SetConfig(config, reply) => {
                let _ = reply.send(self.state.set_config(*config));
            }
            Command::SetMission(m, revision, reply) => {
                self.state.set_mission(m, revision);
                self.refresh_view();
                let _ = reply.send(mission_view_of(&self.state, &self.history));
            }
            Command::CancelMission(revision, reply) => {
                let before = mission_view_of(&self.state, &self.history);
                let plan = self.state.cancel_mission();
                let cancelled = before.map(|mut m| {
                    self.history.record(
                        m.revision,
                        transition(&self.state, MissionStatus::Cancelled, None),
                    );
                    // The cancel is a write of its own (its revision names it).
                    (m.history, m.history_dropped) = self.history.of(m.revision);
                    (m.status, m.eta) = (MissionStatus::Cancelled, None);
                    m.revision = revision;
                    m.etag = etag_of(revision);
                    m
                });
                if let Some(m) = &cancelled {
                    self.publish_mission(m);
                }
                if let Some(p) = plan {
                    self.publish(p);
                }
                let _ = reply.send(cancelled);
            }
            Command::LinkUp => self.state.link_up(self.ctx.clock.now()),
            Command::LinkLost => {
                if let Some(p) = self.state.link_lost() {
                    self.ctx
                        .telemetry
                        .link_loss(LinkLossCause::Liveliness.as_str());
                    tracing::info!("link lost: liveliness token gone");
                    self.publish(p);
                }
            }
            Command::Follow(plan) => self.state.follow(*plan),
            Command::Stop { .. } => {}
        }
    }

    fn observation(&mut self, p: PendingObservation, solved_tx: &mpsc::Sender<Solved>) {
        #[cfg(test)]
        super::scheduler::test_hooks::actor(p.obs.t);
        match self.state.observe(&p.obs, self.ctx.clock.now()) {
            Err(e) => {
                self.ctx.telemetry.observation("rejected");
                if let Some(r) = p.reply {
                    let _ = r.send(Err(Problem::from_validation(&e)));
                }
            }
            Ok(estimate) => {
                #[cfg(test)]
                super::scheduler::test_hooks::stall_actor(p.obs.t);
                self.ctx.telemetry.observation("accepted");
                self.observed = Some(Instant::now());
                self.refresh_view();
                if self.state.owned() {
                    // The owner publishes the estimate; every instance keeps it.
                    self.ctx.outbox.estimate(self.state.id(), estimate.clone());
                }
                let _ = self.ctx.outputs.send(Output::Estimate {
                    vehicle: self.state.id().to_string(),
                    estimate: estimate.clone(),
                });
                let seq_before = self.state.plan().seq;
                if let Some(job) = &self.in_flight {
                    if let Some(fresh) = self.state.refreshed_job(job) {
                        let mut slot = self.queued.lock().unwrap_or_else(|e| e.into_inner());
                        *slot = Some((Box::new(fresh), self.observed));
                    }
                }
                self.drive(solved_tx);
                let Some(reply) = p.reply else { return };
                let fresh = self.state.plan().seq != seq_before;
                if p.wait_for_plan
                    && !fresh
                    && self.state.solving()
                    && self.waiters.len() < MAX_PLAN_WAITERS
                {
                    self.waiters.push(Waiter { reply, estimate });
                } else {
                    let _ = reply.send(Ok(ObserveReply {
                        estimate,
                        plan: self.current_plan(),
                    }));
                }
            }
        }
    }

    fn current_plan(&self) -> Option<Plan> {
        (self.state.plan().seq > 0).then(|| self.state.plan().clone())
    }

    /// Runs what the state machine asks for until it asks for nothing.
    fn drive(&mut self, solved_tx: &mpsc::Sender<Solved>) {
        // Each poll either starts the (single) solve or publishes; bounded anyway.
        for _ in 0..4 {
            match self.state.poll() {
                None => return,
                Some(Action::Publish(plan)) => self.publish(plan),
                Some(Action::Solve(job)) => {
                    let pool = self.ctx.replans.clone();
                    let tx = solved_tx.clone();
                    let warm = self.replanner.clone();
                    let tel = self.ctx.telemetry.clone();
                    let queued = self.queued.clone();
                    *queued.lock().unwrap_or_else(|e| e.into_inner()) = None;
                    self.in_flight = Some(job.clone());
                    let deadline = Instant::now() + self.replan_budget(&job);
                    self.solve_observed = self.observed;
                    let span = tracing::info_span!("replan",
                        vehicle = %self.state.id(), planner = job.kind.as_str(),
                        t0 = job.t0, cold = job.cold);
                    tokio::spawn(
                        async move {
                            let kind = job.kind;
                            let solve_job = job.clone();
                            // Solved when a worker starts it: the job re-based to the
                            // newest estimate if one came meanwhile.
                            let start = if job.cold { Start::Cold } else { Start::Warm };
                            let answer = pool
                                .solve_from(kind.as_str(), start, deadline, move |cancel| {
                                    let fresh =
                                        queued.lock().unwrap_or_else(|e| e.into_inner()).take();
                                    let (job, observed) = match fresh {
                                        Some((j, o)) => (j, o),
                                        None => (solve_job, None),
                                    };
                                    replan_job(&warm, &job, &cancel)
                                        .map(|r| r.map(|r| (r, job, observed)))
                                })
                                .await;
                            let (job, result, observed) = match answer {
                                Ok((Some((r, used, observed)), times)) => {
                                    tel.replan_solve(r.warm, times.solve);
                                    (used, Ok(r), observed)
                                }
                                Ok((None, _)) => (job, Err(SolveFailure::Overloaded), None),
                                Err(f) => (job, Err(f), None),
                            };
                            match &result {
                                Ok(r) => tracing::debug!(status = %r.status, "replan solved"),
                                Err(f) => tracing::warn!(failure = ?f, "replan failed"),
                            }
                            let _ = tx.send((job, result, observed)).await;
                        }
                        .instrument(span),
                    );
                    return;
                }
            }
        }
    }

    /// The time a replan of `job` may take: the remaining validity of the vehicle's
    /// current plan (its `valid_until` past the job's `t0`, both vehicle time), at
    /// least one update period, at most the solve deadline; the solve deadline when no
    /// plan is running (cold start, stopped).
    fn replan_budget(&self, job: &PlanJob) -> Duration {
        let max = self.ctx.solve_deadline;
        let plan = self.state.plan();
        if job.cold || plan.seq == 0 || matches!(plan.mode.as_str(), "stopped" | "infeasible") {
            return max;
        }
        let remaining = plan.valid_until - job.t0;
        let floor = self.state.update_period();
        let secs = remaining.max(floor);
        if secs.is_finite() && secs > 0.0 {
            Duration::from_secs_f64(secs).min(max)
        } else {
            max
        }
    }

    fn publish(&mut self, plan: Plan) {
        self.ctx.telemetry.replan(&plan.mode);
        tracing::debug!(seq = plan.seq, mode = %plan.mode, "plan");
        // Whoever sees the output sees the vehicle in the same state.
        self.refresh_view();
        // Encoded once: the Zenoh payload and the `plan` event share the text.
        let start = Instant::now();
        let plan = Arc::new(EncodedPlan::new(plan));
        self.ctx.telemetry.stage("serialize", start.elapsed());
        self.ctx
            .outbox
            .plan(plan.clone(), self.solve_observed.take());
        let _ = self.ctx.outputs.send(Output::Plan(plan));
        self.answer_waiters();
    }

    /// Publishes the view; records and announces a change of the mission's status.
    fn refresh_view(&mut self) {
        if let Some(p) = self.state.mission_progress() {
            let t = transition(&self.state, p.status, p.since);
            if self.history.record(p.revision, t) {
                if let Some(m) = mission_view_of(&self.state, &self.history) {
                    self.publish_mission(&m);
                }
            }
        }
        self.view.send_replace(view_of(&self.state, &self.history));
    }

    /// A `mission` event for `m`.
    fn publish_mission(&self, m: &MissionView) {
        let e = MissionEvent {
            vehicle: self.state.id().to_string(),
            status: m.status.as_str().to_string(),
            eta: m.eta,
            etag: Some(m.etag.clone()),
            mission: Some(m.clone()),
        };
        self.ctx.events.publish("mission", self.state.id(), &e);
    }

    fn answer_waiters(&mut self) {
        if !self.waiters.is_empty() {
            // The link timeout runs from the answer, not from the observation.
            self.state.touch(self.ctx.clock.now());
        }
        let plan = self.current_plan();
        for w in self.waiters.drain(..) {
            let _ = w.reply.send(Ok(ObserveReply {
                estimate: w.estimate,
                plan: plan.clone(),
            }));
        }
    }
}

async fn sleep_until(deadline: Option<tokio::time::Instant>) {
    match deadline {
        Some(d) => tokio::time::sleep_until(d).await,
        None => std::future::pending().await,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pending(t: f64) -> (PendingObservation, oneshot::Receiver<ObserveResult>) {
        let (tx, rx) = oneshot::channel();
        let obs = Observation {
            t,
            ..Observation::default()
        };
        (
            PendingObservation {
                obs,
                reply: Some(tx),
                wait_for_plan: false,
            },
            rx,
        )
    }

    /// A replan that runs into its deadline is stopped there (the test hook's solve
    /// iterates until its cancellation flag is raised, so it ends only if the pool
    /// raises it), counted as late, and the vehicle keeps its plan; its next
    /// observation brings the next replan. Each observation is answered once its
    /// replan ended (`wait_for_plan`), so the test awaits events, never sleeps.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_replan_past_its_deadline_stops_and_the_next_observation_replans() {
        use super::super::handler::Service;
        use super::super::scheduler::test_hooks::SLOW_V_MAX;
        let mut config = super::super::ServiceConfig::default();
        config.limits.solve_deadline = Duration::from_millis(150);
        config.limits.replan_workers = 1;
        let s = Service::open(config).await.unwrap();
        let vehicle = serde_json::json!({
            "limits": {"v_max": SLOW_V_MAX, "omega_max": 2}, "planner": "intercept",
            "update_period": 0.1, "link_timeout": 600.0});
        s.put_vehicle("slow", vehicle.to_string().as_bytes())
            .await
            .unwrap();
        let mission = serde_json::json!({"target": {"x": 6, "y": 1, "vx": 0.8, "vy": 0}});
        s.put_mission("slow", mission.to_string().as_bytes())
            .await
            .unwrap();
        let misses = |s: &Service| {
            s.metrics_text()
                .lines()
                .find(|l| l.starts_with("pursuit_deadline_misses_total{source=\"replan\"}"))
                .and_then(|l| l.rsplit_once(' ')?.1.parse::<f64>().ok())
                .unwrap_or(0.0)
        };
        let mut plans = Vec::new();
        for k in 0..3 {
            let obs = serde_json::json!({"t": 0.1 * k as f64, "odometry": {"v": 0, "omega": 0},
                "pose": {"x": 0, "y": 0, "theta": 0}});
            let started = Instant::now();
            let reply = s
                .observe("slow", obs.to_string().as_bytes(), false)
                .await
                .unwrap();
            // Answered once its replan was stopped at its deadline (not at once; the
            // timer has millisecond granularity).
            let took = started.elapsed();
            assert!(took >= Duration::from_millis(140), "{took:?}");
            assert_eq!(misses(&s), (k + 1) as f64);
            plans.push(reply["plan"]["seq"].clone());
        }
        // The plan it had stays (none came of the stopped replans).
        assert!(plans.iter().all(|p| *p == plans[0]), "{plans:?}");
        let view = s.vehicle("slow").unwrap();
        assert_eq!(view.last_failure.as_deref(), Some("deadline exceeded"));
        let text = s.metrics_text();
        assert!(
            text.lines().any(|l| l.starts_with("pursuit_solves_total")
                && l.contains("source=\"replan\"")
                && l.contains("outcome=\"deadline-exceeded\"")
                && l.ends_with(" 3")),
            "{text}"
        );
        s.shutdown().await;
    }

    /// An actor held past its link timeout (as when it is polled late under load)
    /// while the vehicle's next observation waits in its queue finds the timer and the
    /// observation ready together: the observation wins, the link is not declared lost.
    /// Six rounds: `select!` picks among ready branches at random, so a timer that can
    /// win shows within them (without the drain: lost in each of four runs).
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_queued_observation_keeps_the_link_of_an_actor_polled_late() {
        use super::super::handler::Service;
        use super::super::scheduler::test_hooks::{STALL, STALLS, STALL_T};
        use std::sync::atomic::Ordering;
        let s = Arc::new(
            Service::open(super::super::ServiceConfig::default())
                .await
                .unwrap(),
        );
        // Link timeout half the stall: the timer is due when the actor comes back.
        let timeout = STALL.as_secs_f64() / 2.0;
        let vehicle = serde_json::json!({
            "limits": {"v_max": 1, "omega_max": 2}, "planner": "pure-pursuit",
            "link_timeout": timeout});
        let obs = |t: f64| {
            serde_json::json!({"t": t, "odometry": {"v": 0, "omega": 0},
                "pose": {"x": 0, "y": 0, "theta": 0}})
            .to_string()
        };
        let losses = |s: &Service| {
            s.metrics_text()
                .lines()
                .filter(|l| l.starts_with("pursuit_link_losses_total"))
                .filter_map(|l| l.rsplit_once(' ')?.1.parse::<f64>().ok())
                .sum::<f64>()
        };
        // A vehicle per round (the hook's time is exact; a vehicle's times increase).
        for round in 0..6 {
            let id = format!("late-{round}");
            s.put_vehicle(&id, vehicle.to_string().as_bytes())
                .await
                .unwrap();
            // The link up.
            s.observe(&id, obs(STALL_T - 0.02).as_bytes(), false)
                .await
                .unwrap();
            let stalls = STALLS.load(Ordering::SeqCst);
            let stalled = {
                let (s, id, body) = (s.clone(), id.clone(), obs(STALL_T));
                tokio::spawn(async move { s.observe(&id, body.as_bytes(), false).await })
            };
            while STALLS.load(Ordering::SeqCst) == stalls {
                tokio::task::yield_now().await;
            }
            // Counted from here: the held observation was accepted (the link fresh),
            // and no timer runs until the actor is back.
            let before = losses(&s);
            // The runtime's timers run on meanwhile (this task's sleep, on the other
            // worker), past the held actor's link deadline: its timer is due at once
            // when the actor comes back, as after a late poll.
            tokio::time::sleep(STALL * 3 / 4).await;
            // Queued while the actor is held; answered once it is back.
            let body = obs(STALL_T + 0.02);
            let next = s.observe(&id, body.as_bytes(), false);
            let (a, b) = tokio::join!(stalled, next);
            a.unwrap().unwrap();
            b.unwrap();
            assert_eq!(losses(&s), before, "round {round}: link declared lost");
            // Gone before its link times out (no later round counts its loss).
            s.delete_vehicle(&id).await.unwrap();
        }
        s.shutdown().await;
    }

    /// Observations handed over together are answered each, in their order: one that
    /// does not parse gets its problem at its place, the others their estimates.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn observations_handed_over_together_are_answered_in_order() {
        use super::super::handler::Service;
        let s = Service::open(super::super::ServiceConfig::default())
            .await
            .unwrap();
        let obs = |t: f64| {
            serde_json::json!({"t": t, "odometry": {"v": 0.1, "omega": 0},
                "pose": {"x": 0, "y": 0, "theta": 0}})
            .to_string()
            .into_bytes()
        };
        let bodies = vec![obs(0.0), b"{not json".to_vec(), obs(0.1), obs(0.2)];
        // An unknown id: registered with the defaults by the first answer.
        let answers = s.observe_all("batch", &bodies, true).await;
        assert_eq!(answers.len(), 4);
        let ts: Vec<Option<f64>> = answers
            .iter()
            .map(|a| a.as_ref().ok().map(|r| r.estimate.t))
            .collect();
        assert_eq!(ts, [Some(0.0), None, Some(0.1), Some(0.2)]);
        assert_eq!(answers[1].as_ref().unwrap_err().status, 400);
        assert!(s.vehicle("batch").is_ok());
        // Not registered and not to be: every answer is the 404.
        let none = s.observe_all("nobody", &bodies[..1], false).await;
        assert_eq!(none[0].as_ref().unwrap_err().status, 404);
        s.shutdown().await;
    }

    #[test]
    fn the_observation_queue_is_bounded_and_the_latest_wins() {
        let q = ObservationQueue::new();
        let tel = Telemetry::new();
        let extra = 5;
        let mut replies = Vec::new();
        for k in 0..OBSERVATION_QUEUE + extra {
            let (p, rx) = pending(k as f64);
            q.push(p, &tel);
            replies.push(rx);
        }
        // The oldest were answered `overloaded` at once; the newest are kept in order.
        for rx in replies.iter_mut().take(extra) {
            let r = rx.try_recv().expect("answered at once");
            assert_eq!(r.unwrap_err().code, "overloaded");
        }
        assert!(replies[extra].try_recv().is_err(), "still queued");
        let kept: Vec<f64> = q.drain().iter().map(|p| p.obs.t).collect();
        assert_eq!(kept.len(), OBSERVATION_QUEUE);
        assert_eq!(kept.first().copied(), Some(extra as f64));
        assert_eq!(
            kept.last().copied(),
            Some((OBSERVATION_QUEUE + extra - 1) as f64)
        );
        assert!(tel
            .render(&BTreeMap::new())
            .contains("pursuit_observations_total{outcome=\"dropped\"} 5"));
        // Closed (actor gone): answered `unavailable`, never queued.
        q.close();
        let (p, mut rx) = pending(99.0);
        q.push(p, &tel);
        assert_eq!(rx.try_recv().unwrap().unwrap_err().code, "unavailable");
        assert!(q.drain().is_empty());
    }
}
