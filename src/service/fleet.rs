//! Per-vehicle actors: one tokio task per vehicle owning its [`VehicleState`], fed by a
//! bounded command channel and a bounded, latest-wins observation queue, running its
//! solves off the async reactor (on the shared [`ReplanPool`], each replan bounded by
//! the remaining validity of the vehicle's current plan) and publishing plans and
//! estimates to the service's [`Outbox`] (latest value per vehicle) and output channel. Each actor keeps one
//! [`Replanner`] for its vehicle (built by [`replanner`] for the configured planner):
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

// Problems are returned by value across the transports (the contract type).
#![allow(clippy::result_large_err)]

use super::outputs::{Outbox, Output};
use super::ownership::Ownership;
use super::scheduler::ReplanPool;
use super::telemetry::Telemetry;
use super::vehicle_state::{
    Action, LinkLossCause, Mission, PlanJob, SolveFailure, VehicleConfig, VehicleState,
};
use crate::error::ValidationError;
use crate::plan::replan::{replanner, Replan, ReplanInput, Replanner};
use crate::plan::PlannerKind;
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

/// The service's monotonic clock, in seconds since the service started.
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    start: tokio::time::Instant,
}

impl Default for Clock {
    fn default() -> Self {
        Self {
            start: tokio::time::Instant::now(),
        }
    }
}

impl Clock {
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
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mission: Option<Mission>,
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
    /// Replans answered since the vehicle was registered.
    pub replans: u64,
    /// Of them, those the vehicle's replanner warm-started from its previous plan.
    pub warm_replans: u64,
}

fn view_of(s: &VehicleState) -> VehicleView {
    VehicleView {
        id: s.id().to_string(),
        config: s.config().clone(),
        mission: s.mission().cloned(),
        mode: s.mode().to_string(),
        link: s.link().as_str().to_string(),
        update_period: s.update_period(),
        estimate: s.estimate().cloned(),
        plan: (s.plan().seq > 0).then(|| s.plan().clone()),
        last_failure: s.last_failure().map(str::to_string),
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

fn unavailable() -> Problem {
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
    SetMission(Mission, oneshot::Sender<()>),
    /// Cancel the mission; answers whether there was one.
    CancelMission(oneshot::Sender<bool>),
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
    /// Which vehicles this instance replans (all, without scale-out).
    pub ownership: Arc<Ownership>,
}

/// A handle on one vehicle's actor.
#[derive(Clone)]
pub struct VehicleHandle {
    commands: mpsc::Sender<Command>,
    observations: Arc<ObservationQueue>,
    view: watch::Receiver<VehicleView>,
    telemetry: Arc<Telemetry>,
}

impl VehicleHandle {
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

    /// Replaces the mission.
    ///
    /// # Errors
    /// 503 when the actor stopped.
    pub async fn set_mission(&self, mission: Mission) -> Result<(), Problem> {
        let (tx, rx) = oneshot::channel();
        self.commands
            .send(Command::SetMission(mission, tx))
            .await
            .map_err(|_| unavailable())?;
        rx.await.map_err(|_| unavailable())
    }

    /// Cancels the mission (publishing a `stopped` plan); whether there was one.
    ///
    /// # Errors
    /// 503 when the actor stopped.
    pub async fn cancel_mission(&self) -> Result<bool, Problem> {
        let (tx, rx) = oneshot::channel();
        self.commands
            .send(Command::CancelMission(tx))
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
        let mut v: Vec<VehicleView> = self.lock().values().map(|(h, _)| h.view()).collect();
        v.sort_by(|a, b| a.id.cmp(&b.id));
        v
    }

    /// Number of vehicles by plan mode.
    pub fn modes(&self) -> BTreeMap<String, usize> {
        let mut m = BTreeMap::new();
        for (h, _) in self.lock().values() {
            *m.entry(h.view.borrow().mode.clone()).or_insert(0) += 1;
        }
        m
    }

    /// Starts the actor of a new vehicle (replacing nothing: the caller checked).
    pub fn spawn(&self, state: VehicleState) -> VehicleHandle {
        let id = state.id().to_string();
        let (cmd_tx, cmd_rx) = mpsc::channel(COMMAND_QUEUE);
        let (view_tx, view_rx) = watch::channel(view_of(&state));
        let observations = Arc::new(ObservationQueue::new());
        let handle = VehicleHandle {
            commands: cmd_tx,
            observations: observations.clone(),
            view: view_rx,
            telemetry: self.ctx.telemetry.clone(),
        };
        // A root span: the actor outlives the request that created it.
        let span = tracing::info_span!(parent: None, "vehicle", id = %id);
        let task = tokio::spawn(
            Actor {
                state,
                ctx: self.ctx.clone(),
                view: view_tx,
                waiters: Vec::new(),
                observations: observations.clone(),
                replanner: Arc::default(),
                observed: None,
                solve_observed: None,
                owner_generation: None,
            }
            .run(cmd_rx)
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

struct Actor {
    state: VehicleState,
    ctx: Arc<ActorContext>,
    view: watch::Sender<VehicleView>,
    waiters: Vec<Waiter>,
    observations: Arc<ObservationQueue>,
    /// The vehicle's replanner, its warm state between replans; locked by the (single)
    /// solve in flight, so a solve that missed its deadline still hands it on.
    replanner: Arc<Mutex<Option<WarmReplanner>>>,
    /// When the latest accepted observation arrived.
    observed: Option<Instant>,
    /// When the observation the solve in flight answers arrived.
    solve_observed: Option<Instant>,
    /// The [`Ownership`] generation the state's ownership was last synced at.
    owner_generation: Option<u64>,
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
            replanner: replanner(job.kind, &job.scene)?,
        });
    }
    let w = guard.as_mut().expect("just set");
    if job.cold {
        w.replanner.reset();
    }
    let scene = &job.scene;
    w.replanner
        .replan(&ReplanInput {
            t0: job.t0,
            state: scene.pursuer,
            aim: scene.aim,
            obstacles: &scene.obstacles,
        })
        .map(Some)
}

impl Drop for Actor {
    /// However the actor ends (stopped, or a bug), nobody waits on it forever.
    fn drop(&mut self) {
        self.observations.close();
    }
}

impl Actor {
    async fn run(mut self, mut commands: mpsc::Receiver<Command>) {
        let obs = self.observations.clone();
        let (solved_tx, mut solved_rx) =
            mpsc::channel::<(Box<PlanJob>, Result<Replan, SolveFailure>)>(2);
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
                Some((job, result)) = solved_rx.recv() => {
                    self.sync_owner();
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
                    let now = self.ctx.clock.now();
                    if !self.waiters.is_empty() {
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
            Command::SetMission(m, reply) => {
                self.state.set_mission(m);
                let _ = reply.send(());
            }
            Command::CancelMission(reply) => {
                let had = self.state.mission().is_some();
                let plan = self.state.cancel_mission();
                if let Some(p) = plan {
                    self.publish(p);
                }
                let _ = reply.send(had);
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

    fn observation(
        &mut self,
        p: PendingObservation,
        solved_tx: &mpsc::Sender<(Box<PlanJob>, Result<Replan, SolveFailure>)>,
    ) {
        match self.state.observe(&p.obs, self.ctx.clock.now()) {
            Err(e) => {
                self.ctx.telemetry.observation("rejected");
                if let Some(r) = p.reply {
                    let _ = r.send(Err(Problem::from_validation(&e)));
                }
            }
            Ok(estimate) => {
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
    fn drive(&mut self, solved_tx: &mpsc::Sender<(Box<PlanJob>, Result<Replan, SolveFailure>)>) {
        // Each poll either starts the (single) solve or publishes; bounded anyway.
        for _ in 0..4 {
            match self.state.poll() {
                None => return,
                Some(Action::Publish(plan)) => self.publish(plan),
                Some(Action::Solve(job)) => {
                    let pool = self.ctx.replans.clone();
                    let tx = solved_tx.clone();
                    let warm = self.replanner.clone();
                    let deadline = Instant::now() + self.replan_budget(&job);
                    self.solve_observed = self.observed;
                    let span = tracing::info_span!("replan",
                        vehicle = %self.state.id(), planner = job.kind.as_str(),
                        t0 = job.t0, cold = job.cold);
                    tokio::spawn(
                        async move {
                            let kind = job.kind;
                            let solve_job = job.clone();
                            let result = pool
                                .solve(kind.as_str(), deadline, move || {
                                    replan_job(&warm, &solve_job)
                                })
                                .await
                                .and_then(|(r, _)| r.ok_or(SolveFailure::Overloaded));
                            match &result {
                                Ok(r) => tracing::debug!(status = %r.status, "replan solved"),
                                Err(f) => tracing::warn!(failure = ?f, "replan failed"),
                            }
                            let _ = tx.send((job, result)).await;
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
        self.ctx
            .outbox
            .plan(plan.clone(), self.solve_observed.take());
        let _ = self.ctx.outputs.send(Output::Plan(plan));
        self.answer_waiters();
    }

    fn refresh_view(&self) {
        self.view.send_replace(view_of(&self.state));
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
