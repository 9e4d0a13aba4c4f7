//! The pure per-vehicle state machine behind each vehicle actor ([`super::fleet`]):
//! configuration, mission, observer estimate, last plan (warm start), mode and link
//! state, and every decision of the receding-horizon loop.
//!
//! No IO and no clock: the actor passes times in. Two clocks are involved:
//! - the **vehicle clock** (`Observation.t`, s): plans' `t0` / `valid_until` and the
//!   replan period are measured on it;
//! - the **service clock** (`now`, s, monotonic, from the actor): the link timeout is
//!   measured on it, because link loss is precisely the absence of vehicle times.
//!
//! The loop: every observation updates the estimate ([`VehicleState::observe`]); the
//! actor then asks [`VehicleState::poll`] what to do — solve a [`PlanJob`] (at most one
//! in flight per vehicle, once per update period from the current estimate, with the
//! shrinking horizon and the previous plan as warm start) or publish a plan directly
//! (`stopped` without a mission, `infeasible` for a scene the planner rejects). A
//! finished solve comes back through [`VehicleState::solved`], which numbers the plan
//! (`seq`), dates it (`t0`, `valid_until`) and classifies its `mode`. Link loss — the
//! liveliness token gone ([`VehicleState::link_lost`]) or no observation for
//! `link_timeout` ([`VehicleState::tick`]) — publishes a `stopped` (braking) plan,
//! resets the observer and clears the warm start, so the next plan after the vehicle
//! comes back starts from a cold start.

use super::config::{RequestLimits, VehicleDefaults};
use super::mission::MissionStatus;
use crate::error::{finite, in_range, ValidationError};
use crate::estimate::{ObserverConfig, VehicleObserver};
use crate::model::{Limits, Obstacle, SegmentMode, State, TrajectoryPoint};
use crate::plan::replan::track::extend_tracking;
use crate::plan::replan::Replan;
use crate::plan::{PlannerKind, Scene};
use crate::wire::{Estimate, Observation, Plan, PlanRequest, Point, Target, WeightsMsg};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

/// Step of braking trajectories (s).
pub const BRAKING_DT: f64 = 0.05;
/// Smoothing factor of the measured camera period (exponential moving average).
const CAMERA_PERIOD_EMA: f64 = 0.2;
/// A replan is due once this fraction of the update period has elapsed (absorbs
/// jitter in the observation times).
const PERIOD_TOLERANCE: f64 = 0.9;

// The one vehicle-id rule, shared with the vehicle bridge.
pub use crate::wire::{validate_vehicle_id as validate_id, MAX_VEHICLE_ID_LEN as MAX_ID_LEN};

/// A replan that failed without a plan is retried this fraction of an update period
/// later.
const RETRY_FRACTION: f64 = 0.5;

/// Body of `PUT /v1/vehicles/{id}`: everything but `limits` optional.
#[derive(Debug, Clone, PartialEq, Deserialize, utoipa::ToSchema)]
#[schema(as = VehicleConfigRequest)]
pub struct VehicleConfigMsg {
    pub limits: Limits,
    #[serde(default)]
    #[schema(value_type = Option<crate::wire::schema::PlannerName>)]
    pub planner: Option<String>,
    #[serde(default)]
    pub weights: Option<WeightsMsg>,
    #[serde(default)]
    #[schema(value_type = Option<Object>)]
    pub options: Option<Map<String, Value>>,
    #[serde(default)]
    #[schema(value_type = Option<Object>)]
    pub observer: Option<ObserverConfig>,
    #[serde(default)]
    #[schema(minimum = 0.001, maximum = 60.0)]
    pub update_period: Option<f64>,
    #[serde(default)]
    #[schema(minimum = 0.01, maximum = 3600.0)]
    pub link_timeout: Option<f64>,
    #[serde(default)]
    #[schema(minimum = 0.01, maximum = 3600.0)]
    pub publish_horizon: Option<f64>,
}

/// A vehicle's resolved configuration (what is stored and shown as `config`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct VehicleConfig {
    /// Actuation limits.
    pub limits: Limits,
    /// Planner used for its receding-horizon plans.
    #[schema(value_type = crate::wire::schema::PlannerName)]
    pub planner: String,
    /// Cost weights (planner defaults when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<WeightsMsg>,
    /// Planner options (as in `/v1/plan`).
    #[serde(default)]
    #[schema(value_type = Object)]
    pub options: Map<String, Value>,
    /// Observer configuration.
    #[serde(default)]
    #[schema(value_type = Object)]
    pub observer: ObserverConfig,
    /// Replan period (s); absent: the measured camera period.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub update_period: Option<f64>,
    /// No observation for this long (s) means link loss.
    pub link_timeout: f64,
    /// Seconds of trajectory a published plan carries past its `t0`, at least to its
    /// `valid_until` (the vehicle brakes past that, so a fleet at scale needs no more
    /// on the wire); absent: the whole trajectory, to the intercept and on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub publish_horizon: Option<f64>,
}

impl VehicleConfigMsg {
    /// Resolves the optional fields against the service's defaults and validates.
    ///
    /// # Errors
    /// [`ValidationError`] naming the field.
    pub fn resolve(
        self,
        defaults: &VehicleDefaults,
        limits: &RequestLimits,
    ) -> Result<VehicleConfig, ValidationError> {
        let c = VehicleConfig {
            limits: self.limits,
            planner: self.planner.unwrap_or_else(|| defaults.planner.clone()),
            weights: self.weights,
            options: self.options.unwrap_or_default(),
            observer: self.observer.unwrap_or_default(),
            update_period: self.update_period.or(defaults.update_period),
            link_timeout: self.link_timeout.unwrap_or(defaults.link_timeout),
            publish_horizon: self.publish_horizon.or(defaults.publish_horizon),
        };
        c.validate(limits)?;
        Ok(c)
    }
}

impl VehicleConfig {
    /// The configuration of a vehicle that registered itself (defaults only).
    pub fn default_for(defaults: &VehicleDefaults) -> Self {
        Self {
            limits: defaults.limits,
            planner: defaults.planner.clone(),
            weights: None,
            options: Map::new(),
            observer: ObserverConfig::default(),
            update_period: defaults.update_period,
            link_timeout: defaults.link_timeout,
            publish_horizon: defaults.publish_horizon,
        }
    }

    /// Checks every field.
    ///
    /// # Errors
    /// [`ValidationError`] naming the field (`limits.v_max`, `planner`,
    /// `weights.wd`, `options.capture_radius`, `options.track_radius`, `options.horizon`,
    /// `observer…`, `update_period`, `link_timeout`, `publish_horizon`).
    pub fn validate(&self, limits: &RequestLimits) -> Result<(), ValidationError> {
        self.limits.validate().map_err(|e| e.within("limits"))?;
        self.planner.parse::<PlannerKind>()?;
        crate::plan::Weights::from_msg(self.weights.as_ref())?;
        let options = crate::plan::Options::new(self.options.clone());
        let capture_radius = options.f64_in(
            "capture_radius",
            crate::plan::DEFAULT_CAPTURE_RADIUS,
            1e-6,
            100.0,
        )?;
        crate::plan::replan::track::track_radius(&options, capture_radius)?;
        options.opt_f64_in("horizon", 1e-3, limits.max_horizon)?;
        VehicleObserver::try_new(self.observer).map_err(|e| e.within("observer"))?;
        if let Some(p) = self.update_period {
            in_range("update_period", p, 1e-3, 60.0)?;
        }
        in_range("link_timeout", self.link_timeout, 1e-2, 3600.0)?;
        if let Some(h) = self.publish_horizon {
            in_range("publish_horizon", h, 1e-2, 3600.0)?;
        }
        Ok(())
    }
}

/// A vehicle's mission: a target to intercept and track (or a fixed goal), and the
/// known obstacles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Mission {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<Target>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal: Option<Point>,
    #[serde(default)]
    pub obstacles: Vec<Obstacle>,
    /// Vehicle-clock time (s) at which the target's and obstacles' positions hold;
    /// absent: the time of the vehicle's latest observation when the mission arrives.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t: Option<f64>,
    /// With a `target`: the mission is `done` once the vehicle has tracked the target
    /// for this long (s, vehicle clock) after capturing it; the vehicle then stops.
    /// Absent: it tracks until the mission is replaced or cancelled.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.0, maximum = 86400.0)]
    pub track_for: Option<f64>,
    /// Unix time (s, UTC) at which the target's and obstacles' positions hold: the
    /// mission's absolute time base, which survives a restart of the vehicle's clock
    /// (a bridge restart) and of the service. Takes precedence over `t`. The service
    /// sets it when a mission arrives without it: from `t` and the vehicle clock's
    /// epoch when it knows that epoch, else the time of acceptance.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0, maximum = 1e11)]
    pub t_unix: Option<f64>,
}

impl Mission {
    /// Checks the mission.
    ///
    /// # Errors
    /// [`ValidationError`]: neither or both of `target` / `goal`, non-finite numbers,
    /// bad obstacles (`obstacles[i]…`), more than `limits.max_obstacles` obstacles.
    pub fn validate(&self, limits: &RequestLimits) -> Result<(), ValidationError> {
        match (&self.target, &self.goal) {
            (Some(_), Some(_)) => {
                return Err(ValidationError::new(
                    "goal",
                    "give either `target` or `goal`, not both",
                ))
            }
            (None, None) => {
                return Err(ValidationError::new(
                    "target",
                    "a mission needs a `target` (or a `goal`)",
                ))
            }
            (Some(t), None) => t.validate().map_err(|e| e.within("target"))?,
            (None, Some(g)) => {
                finite("goal.x", g.x)?;
                finite("goal.y", g.y)?;
            }
        }
        validate_obstacles(&self.obstacles, limits.max_obstacles, "obstacles")?;
        if let Some(t) = self.t {
            finite("t", t)?;
        }
        if let Some(d) = self.track_for {
            if self.target.is_none() {
                return Err(ValidationError::new(
                    "track_for",
                    "`track_for` needs a `target` (a goal mission ends at the goal)",
                ));
            }
            in_range("track_for", d, 0.0, 86_400.0)?;
        }
        if let Some(t) = self.t_unix {
            in_range("t_unix", t, 0.0, 1e11)?;
        }
        Ok(())
    }
}

/// Checks an obstacle list: count and each obstacle.
///
/// # Errors
/// [`ValidationError`] on `field` or `field[i]…`.
pub fn validate_obstacles(
    obstacles: &[Obstacle],
    max: usize,
    field: &str,
) -> Result<(), ValidationError> {
    if obstacles.len() > max {
        return Err(ValidationError::new(
            field,
            format!("at most {max} obstacles, got {}", obstacles.len()),
        ));
    }
    for (i, o) in obstacles.iter().enumerate() {
        o.validate()
            .map_err(|e| e.within(&format!("{field}[{i}]")))?;
    }
    Ok(())
}

/// The link to the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Link {
    /// Nothing heard since registration (or since the service started).
    Unknown,
    /// Observations arriving (or the liveliness token present).
    Up,
    /// Liveliness token gone, or no observation for `link_timeout`.
    Lost,
}

impl Link {
    /// The wire name.
    pub fn as_str(&self) -> &'static str {
        match self {
            Link::Unknown => "unknown",
            Link::Up => "up",
            Link::Lost => "lost",
        }
    }
}

/// Why the link was lost.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkLossCause {
    /// The vehicle's liveliness token disappeared.
    Liveliness,
    /// No observation for `link_timeout`.
    Timeout,
}

impl LinkLossCause {
    /// Metric label.
    pub fn as_str(&self) -> &'static str {
        match self {
            LinkLossCause::Liveliness => "liveliness",
            LinkLossCause::Timeout => "timeout",
        }
    }
}

/// A solve the actor must run (off the async reactor) and hand back to
/// [`VehicleState::solved`].
#[derive(Debug, Clone)]
pub struct PlanJob {
    /// Cold-start epoch the job belongs to; results of an older epoch are dropped.
    pub epoch: u64,
    /// Vehicle-clock time the plan starts at (the estimate's `t`).
    pub t0: f64,
    /// Planner.
    pub kind: PlannerKind,
    /// The validated scene, re-based to `t0`.
    pub scene: Scene,
    /// Whether this is a cold start (no previous plan to continue): the actor's
    /// replanner is then reset (a new one when the epoch or the planner changed).
    pub cold: bool,
}

/// Why a solve produced no plan.
#[derive(Debug, Clone, PartialEq)]
pub enum SolveFailure {
    /// The planner rejected the scene.
    Invalid(ValidationError),
    /// The solve missed its deadline.
    DeadlineExceeded,
    /// No solver slot was free.
    Overloaded,
    /// The planner failed unexpectedly (a bug).
    Internal(String),
}

/// What [`VehicleState::poll`] asks the actor to do.
#[derive(Debug, Clone)]
pub enum Action {
    /// Run this solve and report with [`VehicleState::solved`].
    Solve(Box<PlanJob>),
    /// Publish this plan (already recorded as current).
    Publish(Plan),
}

/// The progress of a vehicle's current mission (see [`super::mission`] for the
/// statuses), updated with every plan the state machine makes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionProgress {
    /// The mission's revision (the store's; its `ETag`).
    pub revision: u64,
    /// Its status.
    pub status: MissionStatus,
    /// The current plan's predicted intercept, vehicle-clock time (s).
    pub eta: Option<f64>,
    /// Vehicle-clock time (s) the status refers to: the `t0` of the plan that set it,
    /// or the latest estimate's time when the mission was set.
    pub since: Option<f64>,
    /// Vehicle-clock time (s) of the first plan that found the vehicle within the
    /// capture radius of the target (since the mission was set or the link came back).
    pub captured_at: Option<f64>,
}

impl MissionProgress {
    fn new(revision: u64, since: Option<f64>) -> Self {
        Self {
            revision,
            status: MissionStatus::Pending,
            eta: None,
            since,
            captured_at: None,
        }
    }
}

/// The per-vehicle state machine (see the module doc).
#[derive(Debug, Clone)]
pub struct VehicleState {
    id: String,
    config: VehicleConfig,
    mission: Option<Mission>,
    /// Meaningful while `mission` is set.
    progress: MissionProgress,
    mission_t: Option<f64>,
    observer: VehicleObserver,
    estimate: Option<Estimate>,
    sensed_target: Option<(Target, f64)>,
    sensed_obstacles: Option<(Vec<Obstacle>, f64)>,
    link: Link,
    last_heard: Option<f64>,
    plan: Plan,
    /// A plan was made since the last cold start (the replanner has warm state).
    warm: bool,
    /// Replans answered, and those of them warm-started (the replanner's figures).
    replans: u64,
    warm_replans: u64,
    last_replan_t: Option<f64>,
    /// Vehicle time of a replan that failed without a plan (deadline, overload): the
    /// next one is due [`RETRY_FRACTION`] of an update period later.
    retry_after: Option<f64>,
    solving: bool,
    epoch: u64,
    last_pose_t: Option<f64>,
    camera_period: Option<f64>,
    fallback_period: f64,
    max_obstacles: usize,
    /// Most trajectory points of one replan (`RequestLimits::max_points`).
    max_points: usize,
    last_failure: Option<String>,
    /// Unix time (s) of service time 0 ([`Self::set_time_base`]).
    time_base: f64,
    /// Unix time (s) of the vehicle clock's 0, measured at the first observation after
    /// the link came up (or after the vehicle clock went back: a restarted bridge).
    clock_epoch: Option<f64>,
    /// The epoch must be measured again at the next observation.
    resync: bool,
    /// Vehicle time of the latest accepted observation.
    last_obs_t: Option<f64>,
    /// This instance replans the vehicle (scale-out: it is the vehicle's owner; always
    /// with one instance). Without it the state follows observations and the owner's
    /// plans but neither solves nor publishes.
    owned: bool,
    /// The largest `seq` another instance published for this vehicle: this instance's
    /// next plan is numbered above it.
    seq_floor: u64,
}

/// A vehicle clock that goes back by more than this (s) between two observations has
/// restarted: its epoch is measured again.
pub const CLOCK_RESTART: f64 = 0.5;

impl VehicleState {
    /// A vehicle with `config` and an optional `mission`, link unknown, plan `stopped`
    /// (seq 0, not published).
    ///
    /// # Errors
    /// [`ValidationError`] when the observer configuration is rejected.
    pub fn new(
        id: &str,
        config: VehicleConfig,
        mission: Option<Mission>,
        defaults: &VehicleDefaults,
        limits: &RequestLimits,
    ) -> Result<Self, ValidationError> {
        let observer =
            VehicleObserver::try_new(config.observer).map_err(|e| e.within("observer"))?;
        // With an absolute reference, the vehicle time is known once the vehicle
        // clock's epoch is (at the first observation).
        let mission_t = mission
            .as_ref()
            .filter(|m| m.t_unix.is_none())
            .and_then(|m| m.t);
        Ok(Self {
            id: id.to_string(),
            config,
            mission,
            mission_t,
            progress: MissionProgress::new(0, None),
            observer,
            estimate: None,
            sensed_target: None,
            sensed_obstacles: None,
            link: Link::Unknown,
            last_heard: None,
            plan: Plan {
                vehicle: id.to_string(),
                seq: 0,
                t0: 0.0,
                valid_until: 0.0,
                mode: "stopped".into(),
                trajectory: Vec::new(),
            },
            warm: false,
            replans: 0,
            warm_replans: 0,
            last_replan_t: None,
            retry_after: None,
            solving: false,
            epoch: 0,
            last_pose_t: None,
            camera_period: None,
            fallback_period: defaults.fallback_update_period,
            max_obstacles: limits.max_obstacles,
            max_points: limits.max_points,
            last_failure: None,
            time_base: 0.0,
            clock_epoch: None,
            resync: true,
            last_obs_t: None,
            owned: true,
            seq_floor: 0,
        })
    }

    /// Sets the revision of the mission given to [`Self::new`] (a restored one).
    #[must_use]
    pub fn with_mission_revision(mut self, revision: u64) -> Self {
        self.progress.revision = revision;
        self
    }

    /// The vehicle id.
    pub fn id(&self) -> &str {
        &self.id
    }
    /// The current mission's progress (status, `eta`, revision), if there is a mission.
    pub fn mission_progress(&self) -> Option<MissionProgress> {
        self.mission.as_ref().map(|_| self.progress)
    }
    /// The configuration.
    pub fn config(&self) -> &VehicleConfig {
        &self.config
    }
    /// The mission, if any.
    pub fn mission(&self) -> Option<&Mission> {
        self.mission.as_ref()
    }
    /// The link state.
    pub fn link(&self) -> Link {
        self.link
    }
    /// The latest estimate.
    pub fn estimate(&self) -> Option<&Estimate> {
        self.estimate.as_ref()
    }
    /// The current plan (seq 0 = nothing published yet).
    pub fn plan(&self) -> &Plan {
        &self.plan
    }
    /// The current plan's mode.
    pub fn mode(&self) -> &str {
        &self.plan.mode
    }
    /// Whether a solve is in flight.
    pub fn solving(&self) -> bool {
        self.solving
    }
    /// Why the last replan failed (deadline, overload, rejected scene), if it did.
    pub fn last_failure(&self) -> Option<&str> {
        self.last_failure.as_deref()
    }
    /// Replans answered so far, and how many of them the replanner warm-started.
    pub fn replan_counts(&self) -> (u64, u64) {
        (self.replans, self.warm_replans)
    }
    /// Whether this instance replans the vehicle (see [`Self::set_owned`]).
    pub fn owned(&self) -> bool {
        self.owned
    }
    /// The measured camera period (s), once two pose fixes have been seen.
    pub fn camera_period(&self) -> Option<f64> {
        self.camera_period
    }

    /// The replan period (s): configured, else the measured camera period, else the
    /// fallback.
    pub fn update_period(&self) -> f64 {
        self.config
            .update_period
            .or(self.camera_period)
            .unwrap_or(self.fallback_period)
    }

    /// Makes `plan` (this vehicle's last published plan) current again, for a state
    /// rebuilt after its actor failed: the vehicle goes on executing it, and the next
    /// plan is numbered after it (the vehicle ignores a `seq` it has seen). Ignored for
    /// another vehicle's plan or one older than the current one.
    pub fn resume_plan(&mut self, plan: Plan) {
        if plan.vehicle == self.id && plan.seq > self.plan.seq {
            self.plan = plan;
        }
    }

    /// Sets the Unix time (s) of service time 0 (the `now` of [`Self::observe`]): the
    /// vehicle clock's epoch, and so a mission's `t_unix`, are mapped through it.
    pub fn set_time_base(&mut self, unix_at_service_zero: f64) {
        self.time_base = unix_at_service_zero;
    }

    /// Unix time (s) of the vehicle clock's 0, once measured.
    pub fn clock_epoch(&self) -> Option<f64> {
        self.clock_epoch
    }

    /// The mission's target where the service places it at the latest estimate's time
    /// (what the next replan aims at), if there is a mission target and an estimate.
    pub fn mission_target(&self) -> Option<Target> {
        let tg = self.mission.as_ref()?.target?;
        let t = self.estimate.as_ref()?.t;
        Some(tg.shifted(t - self.mission_t.unwrap_or(t)))
    }

    /// The mission's vehicle time from its `t_unix` and the clock epoch, when both are
    /// known.
    fn anchor_mission(&mut self) {
        if let (Some(tu), Some(epoch)) = (
            self.mission.as_ref().and_then(|m| m.t_unix),
            self.clock_epoch,
        ) {
            self.mission_t = Some(tu - epoch);
        }
    }

    /// Drops the warm start and any in-flight result: the next plan is a cold start.
    fn cold_start(&mut self) {
        self.warm = false;
        self.last_replan_t = None;
        self.retry_after = None;
        self.epoch += 1;
    }

    /// Scale-out: whether this instance is the vehicle's owner now. Losing it drops the
    /// warm start and any solve in flight (its result is stale); gaining it starts
    /// cold, due at the next observation, numbered above `seq_floor` (the largest `seq`
    /// another instance published). Without ownership the state keeps its estimate
    /// but [`Self::poll`] solves nothing and link loss publishes nothing.
    pub fn set_owned(&mut self, owned: bool, seq_floor: u64) {
        self.seq_floor = self.seq_floor.max(seq_floor);
        if owned != self.owned {
            self.owned = owned;
            self.cold_start();
        }
    }

    /// A plan another instance published for this vehicle: its `seq` is a floor for
    /// this instance's next plan, and without ownership it becomes the current plan
    /// (what `GET /v1/vehicles/{id}/plan` shows on every instance) and moves the
    /// mission's status on as the owner's own plans do. Plans of another
    /// vehicle or not newer than the current one are ignored.
    pub fn follow(&mut self, plan: Plan) {
        if plan.vehicle != self.id {
            return;
        }
        self.seq_floor = self.seq_floor.max(plan.seq);
        if !self.owned && plan.seq > self.plan.seq {
            // The mission's status moves on with the owner's plans (its `eta` is the
            // owner's alone): a take-over knows a mission already `done`.
            self.note_plan(&plan.mode, plan.t0, None);
            self.plan = plan;
        }
    }

    /// Replaces the configuration; a new observer when its configuration changed; the
    /// next plan is a cold start.
    ///
    /// # Errors
    /// [`ValidationError`] when the observer configuration is rejected (state unchanged).
    pub fn set_config(&mut self, config: VehicleConfig) -> Result<(), ValidationError> {
        if config.observer != self.config.observer {
            self.observer =
                VehicleObserver::try_new(config.observer).map_err(|e| e.within("observer"))?;
            self.estimate = None;
        }
        self.config = config;
        self.cold_start();
        Ok(())
    }

    /// Replaces the mission (its store `revision`; status `pending`); the next plan is
    /// a cold start, due at once.
    pub fn set_mission(&mut self, mut mission: Mission, revision: u64) {
        let latest = self.estimate.as_ref().map(|e| e.t);
        if let (None, Some(t), Some(epoch)) = (mission.t_unix, mission.t, self.clock_epoch) {
            mission.t_unix = Some(epoch + t);
        }
        self.mission_t = match mission.t_unix {
            Some(_) => None,
            None => mission.t.or(latest),
        };
        self.mission = Some(mission);
        self.progress = MissionProgress::new(revision, latest);
        self.anchor_mission();
        // A mission changes what the sensed target means only when it carries its own.
        self.sensed_target = None;
        self.cold_start();
    }

    /// Cancels the mission (the vehicle stays registered): a `stopped` plan to publish
    /// at once (braking from the latest estimate), or `None` without a mission (or without
    /// ownership: the owner publishes it). Until a
    /// new mission arrives every replan is this `stopped` plan; targets sensed in later
    /// observations do not bring the mission back.
    pub fn cancel_mission(&mut self) -> Option<Plan> {
        self.mission.take()?;
        self.mission_t = None;
        self.sensed_target = None;
        self.sensed_obstacles = None;
        self.cold_start();
        // Counted as the replan of this instant: the next one is a period away.
        self.last_replan_t = self.estimate.as_ref().map(|e| e.t);
        // Without ownership the owner publishes it.
        self.owned.then(|| self.stopped_plan("stopped"))
    }

    /// Feeds one observation (received at service time `now`). The link comes up.
    ///
    /// # Errors
    /// [`ValidationError`] for an invalid observation; the state is then unchanged.
    pub fn observe(&mut self, obs: &Observation, now: f64) -> Result<Estimate, ValidationError> {
        if let Some(t) = &obs.target {
            t.validate().map_err(|e| e.within("target"))?;
        }
        if let Some(o) = &obs.obstacles {
            validate_obstacles(o, self.max_obstacles, "obstacles")?;
        }
        let estimate = self.observer.update(obs)?;
        let restarted = self.last_obs_t.is_some_and(|p| obs.t < p - CLOCK_RESTART);
        if self.resync || self.link != Link::Up || restarted {
            self.clock_epoch = Some(self.time_base + now - obs.t);
            self.resync = false;
            self.anchor_mission();
        }
        self.last_obs_t = Some(obs.t);
        if let Some(pose) = &obs.pose {
            let tp = pose.t.unwrap_or(obs.t);
            if let Some(prev) = self.last_pose_t {
                let dt = tp - prev;
                if dt > 1e-4 && dt <= 10.0 {
                    self.camera_period = Some(match self.camera_period {
                        Some(p) => p + CAMERA_PERIOD_EMA * (dt - p),
                        None => dt,
                    });
                }
            }
            self.last_pose_t = Some(tp);
        }
        if let Some(t) = obs.target {
            self.sensed_target = Some((t, obs.t));
        }
        if let Some(o) = &obs.obstacles {
            self.sensed_obstacles = Some((o.clone(), obs.t));
        }
        if self.mission.is_some() && self.mission_t.is_none() {
            self.mission_t = Some(obs.t);
        }
        self.link = Link::Up;
        self.last_heard = Some(now);
        self.estimate = Some(estimate.clone());
        Ok(estimate)
    }

    /// The liveliness token appeared: the link is up, and the link timeout runs from
    /// `now`.
    pub fn link_up(&mut self, now: f64) {
        if self.link != Link::Up {
            self.link = Link::Up;
            // A new session of the vehicle: its clock may have restarted.
            self.resync = true;
        }
        self.last_heard = Some(now);
    }

    /// The link is lost: when it was not already, a `stopped` (braking) plan is made
    /// current and returned for publishing; the observer is reset and the warm start
    /// dropped.
    pub fn link_lost(&mut self) -> Option<Plan> {
        if self.link == Link::Lost {
            return None;
        }
        let was_up = self.link == Link::Up;
        self.link = Link::Lost;
        self.cold_start();
        // A capture must be made again once the vehicle is back.
        self.progress.captured_at = None;
        let plan = (was_up && self.owned).then(|| self.stopped_plan("stopped"));
        self.observer.reset();
        self.estimate = None;
        self.last_pose_t = None;
        self.sensed_target = None;
        self.sensed_obstacles = None;
        self.resync = true;
        plan
    }

    /// Evidence at service time `now` that the link is up without an observation (a
    /// caller waiting on this vehicle's answer): the link timeout restarts from `now`.
    pub fn touch(&mut self, now: f64) {
        if self.link == Link::Up {
            self.last_heard = Some(self.last_heard.map_or(now, |t| t.max(now)));
        }
    }

    /// Service time at which [`Self::tick`] must run next (the link timeout), if any.
    pub fn next_deadline(&self) -> Option<f64> {
        match (self.link, self.last_heard) {
            (Link::Up, Some(t)) => Some(t + self.config.link_timeout),
            _ => None,
        }
    }

    /// Checks the link timeout at service time `now`; a `stopped` plan to publish when
    /// it just expired.
    pub fn tick(&mut self, now: f64) -> Option<Plan> {
        match self.next_deadline() {
            Some(d) if now >= d => self.link_lost(),
            _ => None,
        }
    }

    fn replan_due(&self, t: f64) -> bool {
        if let Some(failed) = self.retry_after {
            // Half an update period later, not with every observation at the control
            // rate: under overload a vehicle whose replan failed does not flood the
            // replan queue.
            return t < failed || t - failed >= RETRY_FRACTION * self.update_period();
        }
        match self.last_replan_t {
            None => true,
            Some(last) => t < last || t - last >= PERIOD_TOLERANCE * self.update_period(),
        }
    }

    /// What to do now: a solve to run, a plan to publish, or nothing (not due, a solve
    /// already in flight, no estimate, or the link not up).
    pub fn poll(&mut self) -> Option<Action> {
        if !self.owned || self.link != Link::Up || self.solving || !self.observer.is_localised() {
            return None;
        }
        let t = self.estimate.as_ref()?.t;
        if !self.replan_due(t) {
            return None;
        }
        self.last_replan_t = Some(t);
        self.retry_after = None;
        if self.mission.is_none() || self.progress.status == MissionStatus::Done {
            if self.plan.seq > 0 && self.plan.mode == "stopped" {
                return None;
            }
            let plan = self.stopped_plan("stopped");
            return Some(Action::Publish(plan));
        }
        match self.job(t) {
            Ok(job) => {
                self.solving = true;
                Some(Action::Solve(Box::new(job)))
            }
            Err(e) => {
                self.last_failure = Some(e.to_string());
                let plan = self.stopped_plan("infeasible");
                Some(Action::Publish(plan))
            }
        }
    }

    /// The solve in flight's `job` re-based to the newest estimate, for a job still
    /// waiting for a replan worker: under overload a queued job's estimate ages while
    /// it waits, and a plan dated from it would reach the vehicle already expired.
    /// `None` when no newer estimate exists or the vehicle was cold-started since.
    pub fn refreshed_job(&self, job: &PlanJob) -> Option<PlanJob> {
        let t = self.estimate.as_ref()?.t;
        if !self.solving || job.epoch != self.epoch || t <= job.t0 || self.mission.is_none() {
            return None;
        }
        let mut fresh = self.job(t).ok()?;
        fresh.cold = job.cold;
        Some(fresh)
    }

    /// Builds the plan request of a replan at vehicle time `t0` from the current
    /// estimate and the mission re-based to `t0`.
    fn job(&self, t0: f64) -> Result<PlanJob, ValidationError> {
        let est = self.estimate.as_ref().expect("job needs an estimate");
        let mission = self.mission.as_ref().expect("job needs a mission");
        let limits = self.config.limits;
        let pursuer = State {
            x: est.x,
            y: est.y,
            theta: est.theta,
            v: est.v.clamp(0.0, limits.v_max),
            omega: est.omega.clamp(-limits.omega_max, limits.omega_max),
        };
        let mission_t = self.mission_t.unwrap_or(t0);
        let (target, goal) = match (self.sensed_target, mission.target, mission.goal) {
            (Some((tg, ts)), Some(_), _) => (Some(tg.shifted(t0 - ts)), None),
            (_, Some(tg), _) => (Some(tg.shifted(t0 - mission_t)), None),
            (_, None, Some(g)) => (None, Some(g)),
            (_, None, None) => (None, None),
        };
        let obstacles = match &self.sensed_obstacles {
            Some((o, ts)) => shift_obstacles(o, t0 - ts),
            None => shift_obstacles(&mission.obstacles, t0 - mission_t),
        };
        let options = self.config.options.clone();
        let req = PlanRequest {
            pursuer,
            limits,
            target,
            goal,
            obstacles,
            planner: self.config.planner.clone(),
            weights: self.config.weights,
            options: Some(options),
        };
        let kind: PlannerKind = req.planner.parse()?;
        let mut scene = Scene::from_request(&req)?;
        scene.budget.max_points = self.max_points;
        Ok(PlanJob {
            epoch: self.epoch,
            t0,
            kind,
            scene,
            cold: !self.warm,
        })
    }

    /// A finished solve. Returns the new plan to publish, or `None` when the job is
    /// stale (a cold start happened meanwhile) or failed without a plan (deadline,
    /// overload: the current plan stays; the next observation retries).
    pub fn solved(&mut self, job: &PlanJob, result: Result<Replan, SolveFailure>) -> Option<Plan> {
        self.solving = false;
        if job.epoch != self.epoch || self.link != Link::Up || !self.owned {
            return None;
        }
        match result {
            Ok(resp) => {
                self.last_failure = None;
                self.replans += 1;
                self.warm_replans += u64::from(resp.warm);
                let mode = classify(&resp, &job.scene, self.update_period());
                let eta = resp.t_intercept.map(|ti| job.t0 + ti);
                if mode == "infeasible" {
                    self.warm = false;
                    self.last_failure = Some(format!("planner status `{}`", resp.status));
                    return Some(self.stopped_plan("infeasible"));
                }
                let validity = self.config.link_timeout + self.update_period();
                self.warm = true;
                let mut trajectory = resp.trajectory;
                let mut duration = trajectory.last().map_or(0.0, |p| p.t);
                // A plan that intercepts ends at the intercept; keep tracking the
                // target after it until the next replan instead of stopping there.
                let ends_at_capture = resp.t_intercept.is_some_and(|ti| ti >= duration - 1e-6);
                if let (true, crate::evaluate::Aim::Target(target)) =
                    (mode == "intercepted" || ends_at_capture, &job.scene.aim)
                {
                    if duration < validity {
                        extend_tracking(
                            &mut trajectory,
                            target,
                            &self.config.limits,
                            validity - duration,
                        );
                        duration = trajectory.last().map_or(0.0, |p| p.t);
                    }
                }
                let valid_for = duration.min(validity);
                if let Some(h) = self.config.publish_horizon {
                    cut_after(&mut trajectory, h.max(valid_for));
                }
                Some(self.make_plan(mode, job.t0, job.t0 + valid_for, trajectory, eta))
            }
            Err(SolveFailure::Invalid(e)) => {
                self.warm = false;
                self.last_failure = Some(e.to_string());
                Some(self.stopped_plan("infeasible"))
            }
            Err(f) => {
                // Retry with the next (newer) estimate, not in a loop on this one.
                self.retry_after = Some(job.t0);
                self.last_failure = Some(match f {
                    SolveFailure::DeadlineExceeded => "deadline exceeded".into(),
                    SolveFailure::Overloaded => "no solver slot free".into(),
                    SolveFailure::Internal(m) => m,
                    SolveFailure::Invalid(_) => unreachable!(),
                });
                None
            }
        }
    }

    /// Makes a plan current (the next `seq`); `eta` is its predicted intercept
    /// (vehicle clock), which with its mode moves the mission's status on.
    fn make_plan(
        &mut self,
        mode: &str,
        t0: f64,
        valid_until: f64,
        trajectory: Vec<TrajectoryPoint>,
        eta: Option<f64>,
    ) -> Plan {
        self.plan = Plan {
            vehicle: self.id.clone(),
            seq: self.plan.seq.max(self.seq_floor) + 1,
            t0,
            valid_until,
            mode: mode.to_string(),
            trajectory,
        };
        self.note_plan(mode, t0, eta);
        self.plan.clone()
    }

    /// The mission status after a plan in `mode` starting at `t0` (see
    /// [`super::mission`]): `infeasible` plans make it `infeasible`, `stopped` ones
    /// (link lost) `pending`; a plan starting within the capture radius makes a goal
    /// mission `done` and a target mission `tracking` (then `done` after `track_for`);
    /// other plans are `intercepting` until the first capture, `tracking` after it.
    /// `done` stays.
    fn note_plan(&mut self, mode: &str, t0: f64, eta: Option<f64>) {
        let Some(mission) = &self.mission else { return };
        let p = &mut self.progress;
        if p.status == MissionStatus::Done {
            p.eta = None;
            return;
        }
        let (status, eta) = match mode {
            "infeasible" => (MissionStatus::Infeasible, None),
            "stopped" => (MissionStatus::Pending, None),
            "intercepted" => {
                p.captured_at.get_or_insert(t0);
                if mission.goal.is_some() {
                    (MissionStatus::Done, None)
                } else {
                    (MissionStatus::Tracking, eta.or(Some(t0)))
                }
            }
            _ if p.captured_at.is_some() => (MissionStatus::Tracking, eta),
            _ => (MissionStatus::Intercepting, eta),
        };
        let status = match (status, mission.track_for, p.captured_at) {
            (MissionStatus::Tracking, Some(d), Some(c)) if t0 - c >= d => MissionStatus::Done,
            (s, ..) => s,
        };
        if status != p.status {
            p.since = Some(t0);
        }
        p.status = status;
        p.eta = if status == MissionStatus::Done {
            None
        } else {
            eta
        };
    }

    /// Makes a braking plan from the latest estimate current, in `mode`.
    fn stopped_plan(&mut self, mode: &str) -> Plan {
        let (t0, trajectory) = match &self.estimate {
            Some(e) => (
                e.t,
                braking_trajectory(
                    &State {
                        x: e.x,
                        y: e.y,
                        theta: e.theta,
                        v: e.v,
                        omega: e.omega,
                    },
                    &self.config.limits,
                ),
            ),
            None => (self.plan.t0, Vec::new()),
        };
        let end = trajectory.last().map_or(t0, |p| t0 + p.t);
        self.make_plan(mode, t0, end, trajectory, None)
    }
}

/// Drops the points of `trajectory` past the first one at or after `horizon` (s from
/// its start), so that it still covers `[0, horizon]`.
fn cut_after(trajectory: &mut Vec<TrajectoryPoint>, horizon: f64) {
    if let Some(i) = trajectory.iter().position(|p| p.t >= horizon - 1e-9) {
        trajectory.truncate(i + 1);
    }
}

/// A braking trajectory from `s`: speed and turn rate go to zero as fast as `a_max` /
/// `alpha_max` allow (at once without them), then the vehicle stands still. Times from
/// 0, step [`BRAKING_DT`].
pub fn braking_trajectory(s: &State, limits: &Limits) -> Vec<TrajectoryPoint> {
    let mut state = *s;
    let (v0, w0) = limits.clamp(state.v, state.omega);
    let (mut v_prev, mut w_prev) = if v0.is_finite() && w0.is_finite() {
        (v0, w0)
    } else {
        (0.0, 0.0)
    };
    let mut out = Vec::new();
    let mut t = 0.0;
    // Bounded: each step removes at least a_max·dt / alpha_max·dt.
    for _ in 0..100_000 {
        let (v, w) = limits.clamp_with_rates(0.0, 0.0, v_prev, w_prev, BRAKING_DT);
        if v_prev == 0.0 && w_prev == 0.0 {
            break;
        }
        state.v = v;
        state.omega = w;
        out.push(TrajectoryPoint::from_state(t, &state));
        state = crate::model::unicycle::exact_step(&state, v, w, BRAKING_DT);
        t += BRAKING_DT;
        (v_prev, w_prev) = (v, w);
        if v == 0.0 && w == 0.0 {
            break;
        }
    }
    if out.last().is_some_and(|p| p.v == 0.0 && p.omega == 0.0) {
        return out;
    }
    state.v = 0.0;
    state.omega = 0.0;
    out.push(TrajectoryPoint::from_state(t, &state));
    out
}

/// Obstacles re-based by `dt` seconds (moving ones advance along their velocity).
pub fn shift_obstacles(obstacles: &[Obstacle], dt: f64) -> Vec<Obstacle> {
    obstacles.iter().map(|o| o.shifted(dt)).collect()
}

/// The plan mode of a planner answer: `infeasible` (empty trajectory or an
/// `infeasible` / `unbounded` status), `intercepted` (already within the capture
/// radius), `avoiding` (a segment within the next update period is marked avoiding or
/// blending), else `tracking`.
pub fn classify(resp: &Replan, scene: &Scene, period: f64) -> &'static str {
    let status = resp.status.to_ascii_lowercase();
    if resp.trajectory.is_empty() || status.contains("infeasible") || status.contains("unbounded") {
        return "infeasible";
    }
    if let Some(aim) = scene.aim.position(0.0) {
        if (scene.pursuer.position() - aim).norm() <= scene.capture_radius {
            return "intercepted";
        }
    }
    let near = resp
        .trajectory
        .iter()
        .take_while(|p| p.t <= period.max(1e-9))
        .any(|p| matches!(p.mode, Some(SegmentMode::Avoiding | SegmentMode::Blending)));
    if near {
        "avoiding"
    } else {
        "tracking"
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::{Odometry, PoseFix};

    fn defaults() -> VehicleDefaults {
        VehicleDefaults::default()
    }

    fn config(update_period: Option<f64>) -> VehicleConfig {
        VehicleConfig {
            update_period,
            ..VehicleConfig::default_for(&defaults())
        }
    }

    fn mission() -> Mission {
        Mission {
            target: Some(Target::constant_velocity(5.0, 0.0, 0.0, 0.2)),
            goal: None,
            obstacles: vec![Obstacle::circle(2.0, 2.0, 0.3).moving(0.1, 0.0)],
            t: Some(0.0),
            track_for: None,
            t_unix: None,
        }
    }

    fn obs(t: f64, x: f64) -> Observation {
        Observation {
            t,
            odometry: Some(Odometry { v: 0.0, omega: 0.0 }),
            pose: Some(PoseFix {
                x,
                y: 0.0,
                theta: 0.0,
                t: None,
            }),
            ..Observation::default()
        }
    }

    fn answer(traj: Vec<TrajectoryPoint>, status: &str, t_intercept: Option<f64>) -> Replan {
        Replan {
            status: status.into(),
            trajectory: traj,
            t_intercept,
            ..Replan::default()
        }
    }

    fn straight(n: usize) -> Vec<TrajectoryPoint> {
        crate::model::trajectory::rollout(
            &State::at_rest(0.0, 0.0, 0.0),
            0.0,
            &vec![(0.5, 0.0); n],
            0.1,
        )
    }

    fn vehicle(update_period: Option<f64>, with_mission: bool) -> VehicleState {
        VehicleState::new(
            "r1",
            config(update_period),
            with_mission.then(mission),
            &defaults(),
            &RequestLimits::default(),
        )
        .unwrap()
    }

    fn expect_job(v: &mut VehicleState) -> Box<PlanJob> {
        match v.poll() {
            Some(Action::Solve(j)) => j,
            other => panic!("expected a solve, got {other:?}"),
        }
    }

    #[test]
    fn replans_once_per_update_period_with_increasing_seq() {
        let mut v = vehicle(Some(0.2), true);
        assert!(v.poll().is_none(), "no estimate yet");
        v.observe(&obs(0.0, 0.0), 100.0).unwrap();
        let job = expect_job(&mut v);
        assert!(job.cold);
        assert_eq!(job.t0, 0.0);
        // Another observation while solving: no second job.
        v.observe(&obs(0.05, 0.0), 100.05).unwrap();
        assert!(v.poll().is_none());
        let p1 = v
            .solved(&job, Ok(answer(straight(40), "converged", Some(3.0))))
            .unwrap();
        assert_eq!((p1.seq, p1.mode.as_str()), (1, "tracking"));
        assert_eq!(p1.t0, 0.0);
        // valid until min(duration 4 s, link_timeout 0.5 + period 0.2).
        assert!((p1.valid_until - 0.7).abs() < 1e-12);
        // Not due before the period has elapsed.
        v.observe(&obs(0.1, 0.05), 100.1).unwrap();
        assert!(v.poll().is_none());
        v.observe(&obs(0.2, 0.1), 100.2).unwrap();
        let job2 = expect_job(&mut v);
        assert!(!job2.cold);
        assert_eq!(job2.t0, 0.2);
        // The service imposes no horizon: the replanner keeps its own warm state.
        assert!(!job2.scene.options.0.contains_key("horizon"));
        // The mission's moving obstacle is re-based to t0 (0.2 s at 0.1 m/s).
        match &job2.scene.obstacles[0].shape {
            crate::model::Shape::Circle { x, .. } => assert!((x - 2.02).abs() < 1e-12),
            s => panic!("{s:?}"),
        }
        let p2 = v
            .solved(&job2, Ok(answer(straight(20), "converged", Some(2.8))))
            .unwrap();
        assert_eq!(p2.seq, 2);
        assert_eq!(v.plan().seq, 2);
    }

    #[test]
    fn a_publish_horizon_cuts_the_published_trajectory_but_never_inside_its_validity() {
        // straight(40): 4 s of points 0.1 s apart; validity 0.5 + 0.2 = 0.7 s.
        let plan_with = |horizon: Option<f64>| {
            let mut v = VehicleState::new(
                "r1",
                VehicleConfig {
                    publish_horizon: horizon,
                    ..config(Some(0.2))
                },
                Some(mission()),
                &defaults(),
                &RequestLimits::default(),
            )
            .unwrap();
            v.observe(&obs(0.0, 0.0), 100.0).unwrap();
            let job = expect_job(&mut v);
            v.solved(&job, Ok(answer(straight(40), "converged", Some(3.0))))
                .unwrap()
        };
        let whole = plan_with(None);
        let cut = plan_with(Some(1.5));
        let short = plan_with(Some(0.05));
        let end = |p: &Plan| p.trajectory.last().unwrap().t;
        assert!((end(&whole) - 4.0).abs() < 1e-9, "{}", end(&whole));
        assert!((end(&cut) - 1.5).abs() < 1e-9, "{}", end(&cut));
        // Shorter than the validity: cut at the validity (0.7 s), not before.
        assert!((end(&short) - 0.7).abs() < 1e-9, "{}", end(&short));
        for p in [&cut, &short] {
            assert_eq!(p.valid_until, whole.valid_until);
            assert_eq!(p.trajectory[..], whole.trajectory[..p.trajectory.len()]);
        }
        // Validated like the other periods.
        let bad = VehicleConfig {
            publish_horizon: Some(0.0),
            ..config(None)
        };
        let e = bad.validate(&RequestLimits::default()).unwrap_err();
        assert_eq!(e.field, "publish_horizon");
    }

    #[test]
    fn without_ownership_nothing_is_solved_or_published_and_seq_continues_on_take_over() {
        let mut v = vehicle(Some(0.2), true);
        v.set_owned(false, 0);
        v.observe(&obs(0.0, 0.0), 100.0).unwrap();
        assert!(v.poll().is_none(), "not the owner: no solve");
        assert!(v.estimate().is_some(), "the estimate still follows");
        // The owner's plans are followed: the current plan and the seq floor.
        let theirs = Plan {
            vehicle: "r1".into(),
            seq: 41,
            t0: 0.0,
            valid_until: 0.7,
            mode: "tracking".into(),
            trajectory: straight(5),
        };
        v.follow(Plan {
            vehicle: "r2".into(),
            seq: 99,
            ..theirs.clone()
        });
        v.follow(theirs.clone());
        assert_eq!(v.plan().seq, 41);
        assert_eq!(
            v.mission_progress().unwrap().status,
            MissionStatus::Intercepting
        );
        // Link loss and cancellation publish nothing without ownership.
        assert!(v.cancel_mission().is_none());
        assert!(v.mission().is_none());
        v.set_mission(mission(), 2);
        assert!(v.link_lost().is_none());
        // Taken over: a cold start numbered above everything the owner published.
        v.observe(&obs(0.1, 0.0), 100.1).unwrap();
        v.set_owned(true, 45);
        let job = expect_job(&mut v);
        assert!(job.cold);
        let p = v
            .solved(&job, Ok(answer(straight(40), "converged", Some(3.0))))
            .unwrap();
        assert_eq!(p.seq, 46);
        // Lost again while solving: the result is stale and not published.
        v.observe(&obs(0.3, 0.0), 100.3).unwrap();
        let job = expect_job(&mut v);
        v.set_owned(false, 0);
        assert!(v
            .solved(&job, Ok(answer(straight(40), "converged", Some(3.0))))
            .is_none());
    }

    #[test]
    fn observations_during_a_solve_coalesce_into_one_replan_from_the_latest() {
        let mut v = vehicle(Some(0.2), true);
        v.observe(&obs(0.0, 0.0), 100.0).unwrap();
        let job = expect_job(&mut v);
        // A slow solve: observations covering three update periods arrive meanwhile.
        for k in 1..=6 {
            let t = 0.1 * k as f64;
            v.observe(&obs(t, 0.05 * k as f64), 100.0 + t).unwrap();
            assert!(v.poll().is_none(), "one solve in flight at most");
        }
        v.solved(&job, Ok(answer(straight(40), "converged", Some(3.0))))
            .unwrap();
        // One replan, from the latest estimate (t = 0.6), not one per missed period.
        let next = expect_job(&mut v);
        assert!((next.t0 - 0.6).abs() < 1e-12, "{}", next.t0);
        assert!(v.poll().is_none());
        v.solved(&next, Ok(answer(straight(30), "converged", Some(2.4))))
            .unwrap();
        assert_eq!(v.plan().seq, 2);
        // Not due again before one period after it.
        v.observe(&obs(0.7, 0.35), 100.7).unwrap();
        assert!(v.poll().is_none());
        v.observe(&obs(0.8, 0.4), 100.8).unwrap();
        assert!((expect_job(&mut v).t0 - 0.8).abs() < 1e-12);
    }

    /// A job still queued is re-based to the newest estimate; the plan of the
    /// re-based job starts at that estimate's time.
    #[test]
    fn a_queued_job_is_refreshed_from_the_newest_estimate() {
        let mut v = vehicle(Some(0.1), true);
        v.observe(&obs(0.0, 0.0), 0.0).unwrap();
        let job = expect_job(&mut v);
        assert!(v.refreshed_job(&job).is_none(), "no newer estimate yet");
        v.observe(&obs(0.02, 0.01), 0.02).unwrap();
        let fresh = v.refreshed_job(&job).expect("a newer estimate");
        assert!((fresh.t0 - 0.02).abs() < 1e-12);
        assert_eq!((fresh.epoch, fresh.cold), (job.epoch, job.cold));
        assert!(fresh.scene.pursuer.x > job.scene.pursuer.x);
        let p = v
            .solved(&fresh, Ok(answer(straight(30), "converged", Some(2.0))))
            .unwrap();
        assert!((p.t0 - 0.02).abs() < 1e-12);
        assert!(v.refreshed_job(&fresh).is_none(), "nothing in flight");
    }

    #[test]
    fn camera_period_sets_the_update_horizon() {
        let mut v = vehicle(None, true);
        assert_eq!(v.update_period(), defaults().fallback_update_period);
        for k in 0..5 {
            v.observe(&obs(k as f64 * 0.25, 0.0), k as f64 * 0.25)
                .unwrap();
        }
        assert!((v.camera_period().unwrap() - 0.25).abs() < 1e-9);
        assert!((v.update_period() - 0.25).abs() < 1e-9);
    }

    #[test]
    fn a_plan_ending_at_capture_is_extended_by_tracking() {
        let mut v = vehicle(Some(0.1), true);
        v.observe(&obs(0.0, 0.0), 0.0).unwrap();
        let job = expect_job(&mut v);
        // Ends at capture after 0.2 s: extended to link_timeout + period = 0.6 s.
        let p = v
            .solved(&job, Ok(answer(straight(2), "intercepted", Some(0.2))))
            .unwrap();
        assert_eq!(p.mode, "tracking");
        assert!((p.valid_until - 0.6).abs() < 1e-9);
        assert!((p.trajectory.last().unwrap().t - 0.6).abs() < 1e-6);
    }

    #[test]
    fn link_timeout_publishes_stopped_then_cold_start() {
        let mut v = vehicle(Some(0.1), true);
        let t_start = 10.0;
        v.observe(&obs(0.0, 0.0), t_start).unwrap();
        let job = expect_job(&mut v);
        v.solved(&job, Ok(answer(straight(30), "converged", Some(2.0))))
            .unwrap();
        assert_eq!(v.next_deadline(), Some(t_start + 0.5));
        assert!(v.tick(t_start + 0.49).is_none());
        let stop = v.tick(t_start + 0.5).expect("stopped plan");
        assert_eq!(stop.mode, "stopped");
        assert_eq!(stop.seq, 2);
        assert!(stop.trajectory.iter().all(|p| p.v == 0.0 && p.omega == 0.0));
        assert_eq!(v.link(), Link::Lost);
        assert!(v.tick(t_start + 5.0).is_none(), "published once");
        v.touch(t_start + 6.0);
        assert_eq!(v.next_deadline(), None, "touch does not revive a lost link");
        assert!(v.poll().is_none());
        // Comes back: cold start.
        v.observe(&obs(3.0, 1.0), t_start + 3.0).unwrap();
        assert_eq!(v.link(), Link::Up);
        let job = expect_job(&mut v);
        assert!(job.cold);
        assert!(!job.scene.options.0.contains_key("horizon"));
        let p = v
            .solved(&job, Ok(answer(straight(10), "converged", None)))
            .unwrap();
        assert_eq!((p.seq, p.mode.as_str()), (3, "tracking"));
    }

    #[test]
    fn liveliness_loss_drops_in_flight_result() {
        let mut v = vehicle(Some(0.1), true);
        v.observe(&obs(0.0, 0.0), 0.0).unwrap();
        let job = expect_job(&mut v);
        let stop = v.link_lost().unwrap();
        assert_eq!((stop.seq, stop.mode.as_str()), (1, "stopped"));
        assert!(v.estimate().is_none());
        // The stale result is dropped.
        assert!(v
            .solved(&job, Ok(answer(straight(10), "converged", None)))
            .is_none());
        assert_eq!(v.plan().mode, "stopped");
        assert!(v.link_lost().is_none());
        v.link_up(1.0);
        assert_eq!(v.next_deadline(), Some(1.5));
    }

    #[test]
    fn braking_with_a_max_decelerates_consistently() {
        let limits = Limits {
            a_max: Some(2.0),
            ..Limits::default()
        };
        let s = State {
            x: 0.0,
            y: 0.0,
            theta: 0.3,
            v: 0.9,
            omega: 0.5,
        };
        let tr = braking_trajectory(&s, &limits);
        assert!(tr.len() > 2);
        assert_eq!(tr.last().unwrap().v, 0.0);
        let (err, ok) = crate::model::trajectory::check_consistency(&tr, &limits, 1e-9);
        assert!(err < 1e-9 && ok);
        for w in tr.windows(2) {
            assert!(w[0].v - w[1].v <= 2.0 * BRAKING_DT + 1e-12);
        }
        assert_eq!(braking_trajectory(&s, &Limits::default()).len(), 1);
        // With a turn-rate limit the turn rate decays too.
        let limits = Limits {
            a_max: Some(2.0),
            alpha_max: Some(4.0),
            ..Limits::default()
        };
        let tr = braking_trajectory(&s, &limits);
        let (err, ok) = crate::model::trajectory::check_consistency(&tr, &limits, 1e-9);
        assert!(err < 1e-9 && ok);
        assert!(tr[0].omega > 0.0 && tr[0].omega <= 0.5);
        for w in tr.windows(2) {
            assert!((w[0].omega - w[1].omega).abs() <= 4.0 * BRAKING_DT + 1e-12);
        }
        let end = tr.last().unwrap();
        assert_eq!((end.v, end.omega), (0.0, 0.0));
    }

    #[test]
    fn no_mission_means_stopped_once() {
        let mut v = vehicle(Some(0.1), false);
        v.observe(&obs(0.0, 0.0), 0.0).unwrap();
        match v.poll() {
            Some(Action::Publish(p)) => assert_eq!((p.seq, p.mode.as_str()), (1, "stopped")),
            other => panic!("{other:?}"),
        }
        v.observe(&obs(0.2, 0.0), 0.2).unwrap();
        assert!(v.poll().is_none());
        v.set_mission(mission(), 1);
        assert!(matches!(v.poll(), Some(Action::Solve(_))));
    }

    #[test]
    fn failures_and_modes() {
        let mut v = vehicle(Some(0.1), true);
        v.observe(&obs(0.0, 0.0), 0.0).unwrap();
        let job = expect_job(&mut v);
        assert!(v
            .solved(&job, Err(SolveFailure::DeadlineExceeded))
            .is_none());
        assert_eq!(v.last_failure(), Some("deadline exceeded"));
        // Not retried on the same estimate (no busy loop under overload), nor on the
        // next one at the control rate ...
        assert!(v.poll().is_none());
        v.observe(&obs(0.01, 0.0), 0.01).unwrap();
        assert!(v.poll().is_none());
        // ... but half an update period later.
        v.observe(&obs(0.06, 0.0), 0.06).unwrap();
        let job = expect_job(&mut v);
        let p = v
            .solved(&job, Ok(answer(Vec::new(), "infeasible", None)))
            .unwrap();
        assert_eq!(p.mode, "infeasible");
        v.observe(&obs(0.2, 0.0), 0.2).unwrap();
        let job = expect_job(&mut v);
        let mut tr = straight(5);
        tr[0].mode = Some(SegmentMode::Avoiding);
        let p = v.solved(&job, Ok(answer(tr, "converged", None))).unwrap();
        assert_eq!(p.mode, "avoiding");
        // Already within the capture radius of the goal.
        v.set_mission(
            Mission {
                target: None,
                goal: Some(Point { x: 0.01, y: 0.0 }),
                obstacles: Vec::new(),
                t: None,
                track_for: None,
                t_unix: None,
            },
            2,
        );
        v.observe(&obs(0.3, 0.0), 0.3).unwrap();
        let job = expect_job(&mut v);
        let p = v
            .solved(&job, Ok(answer(straight(2), "intercepted", Some(0.0))))
            .unwrap();
        assert_eq!(p.mode, "intercepted");
        // A goal reached is a mission done: the vehicle then stops, once.
        let m = v.mission_progress().unwrap();
        assert_eq!(
            (m.status, m.eta, m.revision),
            (MissionStatus::Done, None, 2)
        );
        v.observe(&obs(0.4, 0.0), 0.4).unwrap();
        match v.poll() {
            Some(Action::Publish(p)) => assert_eq!(p.mode, "stopped"),
            other => panic!("{other:?}"),
        }
        v.observe(&obs(0.5, 0.0), 0.5).unwrap();
        assert!(v.poll().is_none());
        assert_eq!(v.mission_progress().unwrap().status, MissionStatus::Done);
    }

    #[test]
    fn mission_status_and_eta_follow_the_plans() {
        let mut v = vehicle(Some(0.1), true);
        let p = v.mission_progress().unwrap();
        assert_eq!(
            (p.status, p.eta, p.since),
            (MissionStatus::Pending, None, None)
        );
        v.observe(&obs(0.0, 0.0), 0.0).unwrap();
        let job = expect_job(&mut v);
        v.solved(&job, Ok(answer(straight(40), "converged", Some(3.0))))
            .unwrap();
        let p = v.mission_progress().unwrap();
        assert_eq!((p.status, p.eta), (MissionStatus::Intercepting, Some(3.0)));
        // The eta is absolute (vehicle clock): t0 + t_intercept.
        v.observe(&obs(0.1, 0.05), 0.1).unwrap();
        let job = expect_job(&mut v);
        v.solved(&job, Ok(answer(straight(20), "converged", Some(2.8))))
            .unwrap();
        let p = v.mission_progress().unwrap();
        assert!((p.eta.unwrap() - 2.9).abs() < 1e-12, "{p:?}");
        assert_eq!(p.since, Some(0.0), "intercepting since the first plan");
        v.observe(&obs(0.2, 0.1), 0.2).unwrap();
        let job = expect_job(&mut v);
        v.solved(&job, Ok(answer(Vec::new(), "infeasible", None)))
            .unwrap();
        let p = v.mission_progress().unwrap();
        assert_eq!(
            (p.status, p.eta, p.since),
            (MissionStatus::Infeasible, None, Some(0.2))
        );
        v.observe(&obs(0.3, 0.1), 0.3).unwrap();
        let job = expect_job(&mut v);
        v.solved(&job, Ok(answer(straight(20), "converged", Some(2.5))))
            .unwrap();
        assert_eq!(
            v.mission_progress().unwrap().status,
            MissionStatus::Intercepting
        );
        // Link lost: braking, waiting for the vehicle.
        v.link_lost().unwrap();
        assert_eq!(v.mission_progress().unwrap().status, MissionStatus::Pending);
        // A new mission is a new revision, pending.
        v.set_mission(mission(), 9);
        let p = v.mission_progress().unwrap();
        assert_eq!((p.status, p.revision), (MissionStatus::Pending, 9));
        assert_eq!(v.cancel_mission().unwrap().mode, "stopped");
        assert!(v.mission_progress().is_none());
    }

    #[test]
    fn a_captured_target_is_tracked_then_done_after_track_for() {
        let mut v = vehicle(Some(0.1), false);
        v.set_mission(
            Mission {
                target: Some(Target::constant_velocity(0.0, 0.0, 0.0, 0.0)),
                goal: None,
                obstacles: Vec::new(),
                t: Some(0.0),
                track_for: Some(0.25),
                t_unix: None,
            },
            4,
        );
        let mut statuses = Vec::new();
        for k in 0..4 {
            let t = 0.1 * k as f64;
            v.observe(&obs(t, 0.0), t).unwrap();
            let job = expect_job(&mut v);
            let p = v
                .solved(&job, Ok(answer(straight(3), "intercepted", Some(0.0))))
                .unwrap();
            assert_eq!(p.mode, "intercepted", "within the capture radius");
            statuses.push(v.mission_progress().unwrap().status);
        }
        use MissionStatus::{Done, Tracking};
        assert_eq!(statuses, [Tracking, Tracking, Tracking, Done]);
        assert_eq!(v.mission_progress().unwrap().since, Some(0.1 * 3.0));
        v.observe(&obs(0.4, 0.0), 0.4).unwrap();
        assert!(matches!(v.poll(), Some(Action::Publish(p)) if p.mode == "stopped"));
    }

    #[test]
    fn invalid_observation_leaves_state_unchanged() {
        let mut v = vehicle(Some(0.1), true);
        v.observe(&obs(0.0, 0.0), 0.0).unwrap();
        let before = v.estimate().cloned();
        let mut bad = obs(0.1, 0.0);
        bad.obstacles = Some(vec![Obstacle::circle(0.0, 0.0, -1.0)]);
        let e = v.observe(&bad, 0.1).unwrap_err();
        assert_eq!(e.field, "obstacles[0].radius");
        assert_eq!(v.estimate().cloned(), before);
    }

    #[test]
    fn config_and_mission_validation() {
        let l = RequestLimits::default();
        let msg: VehicleConfigMsg = serde_json::from_str(
            r#"{"limits":{"v_max":1,"omega_max":2},"planner":"pure-pursuit","link_timeout":0.3}"#,
        )
        .unwrap();
        let c = msg.resolve(&defaults(), &l).unwrap();
        assert_eq!(c.planner, "pure-pursuit");
        assert_eq!(c.link_timeout, 0.3);
        let bad: VehicleConfigMsg =
            serde_json::from_str(r#"{"limits":{"v_max":-1,"omega_max":2}}"#).unwrap();
        assert_eq!(
            bad.resolve(&defaults(), &l).unwrap_err().field,
            "limits.v_max"
        );
        let bad: VehicleConfigMsg =
            serde_json::from_str(r#"{"limits":{"v_max":1,"omega_max":2},"planner":"x"}"#).unwrap();
        assert_eq!(bad.resolve(&defaults(), &l).unwrap_err().field, "planner");
        let m = Mission {
            target: None,
            goal: None,
            obstacles: Vec::new(),
            t: None,
            track_for: None,
            t_unix: None,
        };
        assert_eq!(m.validate(&l).unwrap_err().field, "target");
        let m = Mission {
            obstacles: vec![Obstacle::circle(0.0, 0.0, 1.0); l.max_obstacles + 1],
            ..mission()
        };
        assert_eq!(m.validate(&l).unwrap_err().field, "obstacles");
        assert!(validate_id("robot-1.a_b").is_ok());
        assert!(validate_id("a/b").is_err() && validate_id("").is_err());
    }
}
