//! The vehicle's side of Zenoh: declares its liveliness token
//! `P/vehicles/{id}/alive`, publishes its observations on `P/vehicles/{id}/observations`,
//! takes plans from `P/vehicles/{id}/plan`, and runs [`Vehicle`] (robot + local
//! estimate + autopilot) at control rate.
//!
//! Two pacings:
//! - [`Pacing::RealTime`]: the vehicle clock is the wall clock (optionally scaled) —
//!   the bridge on a real or simulated robot.
//! - [`Pacing::Lockstep`]: simulated time advances one control period per tick as fast
//!   as the messages go; whenever the service is due to have replanned (the held plan
//!   is older than one update period plus one tick) the vehicle waits, up to a
//!   timeout, for the next plan. Messages still go over the real Zenoh sessions; only
//!   the solver's wall-clock time is hidden from the simulation. The demo and the
//!   closed-loop tests use it.

use super::autopilot::{Autopilot, Command};
use super::estimator::LocalEstimator;
use super::robot::Robot;
use super::watchdog::Accepted;
use crate::model::State;
use crate::service::zenoh::{json_encoding, Keys};
use crate::wire::signing::{self, PlanKey};
use crate::wire::{Observation, Plan};
use ::zenoh::qos::{CongestionControl, Priority};
use ::zenoh::Session;
use std::future::Future;
use std::ops::ControlFlow;
use std::time::Duration;

/// A vehicle: its robot, its local estimator and its control core.
pub struct Vehicle<R> {
    /// The robot (simulated or real).
    pub robot: R,
    /// The local estimator feeding the tracking controller.
    pub estimator: Box<dyn LocalEstimator + Send>,
    /// Watchdog, tracking controller, brake.
    pub autopilot: Autopilot,
}

impl<R: Robot> Vehicle<R> {
    /// Assembles a vehicle.
    pub fn new(robot: R, estimator: Box<dyn LocalEstimator + Send>, autopilot: Autopilot) -> Self {
        Self {
            robot,
            estimator,
            autopilot,
        }
    }

    /// Reads the robot at `t` and updates the local estimate.
    pub fn sense(&mut self, t: f64) -> Observation {
        let obs = self.robot.read(t);
        self.estimator.update(&obs);
        obs
    }

    /// Computes the command at `t` and sends it to the robot.
    pub fn act(&mut self, t: f64) -> (Command, Option<State>) {
        let est = self.estimator.estimate(t);
        let cmd = self.autopilot.tick(t, est.as_ref());
        self.robot.command(cmd.v, cmd.omega);
        (cmd, est)
    }
}

/// How the vehicle clock advances (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pacing {
    /// Vehicle time = `t_start` + wall-clock time since start × `time_scale`.
    RealTime {
        /// Simulated seconds per wall-clock second (1 for a real robot).
        time_scale: f64,
    },
    /// One control period per tick; wait for the service's replans.
    Lockstep {
        /// The service's update period for this vehicle, s.
        update_period: f64,
        /// Longest wall-clock wait for one plan.
        plan_timeout: Duration,
    },
}

/// Where and how fast the vehicle runs.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkOptions {
    /// Vehicle id ([`crate::wire::validate_vehicle_id`]: the service's rule).
    pub id: String,
    /// Key prefix (default `pursuit`).
    pub prefix: String,
    /// Control period, s (default 0.02).
    pub control_period: f64,
    /// Vehicle time of the first tick, s.
    pub t_start: f64,
    /// Pacing.
    pub pacing: Pacing,
    /// Before the first tick, wait up to this long until the service's observation
    /// subscriber is reachable (Zenoh matching status), so the first observations are
    /// not published into the void. `None`: start at once.
    pub wait_for_service: Option<Duration>,
    /// This vehicle's plan key ([`crate::wire::signing`]): when set, only plans whose
    /// seal verifies under it are offered to the watchdog. `None` (the open
    /// development profile): any plan is, still ordered by its seal's epoch.
    pub plan_key: Option<PlanKey>,
}

impl LinkOptions {
    /// Real-time options for vehicle `id` under prefix `pursuit`.
    pub fn new(id: impl Into<String>) -> Self {
        Self {
            id: id.into(),
            prefix: crate::service::zenoh::DEFAULT_PREFIX.to_string(),
            control_period: 0.02,
            t_start: 0.0,
            pacing: Pacing::RealTime { time_scale: 1.0 },
            wait_for_service: None,
            plan_key: None,
        }
    }
}

/// What the vehicle did at one tick (for the caller's hook: recording, stopping).
#[derive(Debug)]
pub struct Tick<'a> {
    /// Vehicle time, s.
    pub t: f64,
    /// The observation read (and published, when it had any sensor data).
    pub observation: &'a Observation,
    /// The command sent to the robot.
    pub command: Command,
    /// The local estimate used.
    pub estimate: Option<State>,
    /// The robot's true state, when known (simulation).
    pub truth: Option<State>,
    /// The plan held.
    pub plan: Option<&'a Plan>,
}

/// Counters of a run.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkStats {
    /// Control ticks run.
    pub ticks: u64,
    /// Observations published.
    pub observations: u64,
    /// Plans received (valid JSON).
    pub plans_received: u64,
    /// Payloads on the plan key that were not a plan.
    pub bad_plans: u64,
    /// Plans refused: no valid signature (with a plan key), another vehicle's id, or
    /// a `t0` too far in the future.
    pub plans_refused: u64,
    /// Lockstep waits for a plan that timed out.
    pub plan_waits_timed_out: u64,
    /// Vehicle time at the end, s.
    pub t_end: f64,
}

fn has_sensor_data(o: &Observation) -> bool {
    o.wheels.is_some()
        || o.odometry.is_some()
        || o.imu.is_some()
        || o.pose.is_some()
        || o.target.is_some()
        || o.obstacles.is_some()
}

fn validate_id(id: &str) -> anyhow::Result<()> {
    crate::wire::validate_vehicle_id(id).map_err(|e| anyhow::anyhow!("vehicle id `{id}`: {e}"))
}

/// Runs `vehicle` over `session` until `shutdown` completes or `on_tick` breaks; on
/// the way out it brakes the robot (one zero command) and withdraws the liveliness
/// token.
///
/// # Errors
/// When the id or prefix is not a valid key chunk, the control period is not
/// positive, or a Zenoh declaration fails.
pub async fn run<R, F, S>(
    session: &Session,
    options: &LinkOptions,
    vehicle: &mut Vehicle<R>,
    shutdown: S,
    mut on_tick: F,
) -> anyhow::Result<LinkStats>
where
    R: Robot,
    F: FnMut(&Tick<'_>) -> ControlFlow<()>,
    S: Future<Output = ()>,
{
    validate_id(&options.id)?;
    if !(options.control_period.is_finite() && options.control_period > 0.0) {
        anyhow::bail!("control period must be > 0 s");
    }
    let keys = Keys::new(&options.prefix);
    let zerr = |what: &str, e: ::zenoh::Error| anyhow::anyhow!("declaring {what}: {e}");
    let plans = session
        .declare_subscriber(keys.plan(&options.id))
        .await
        .map_err(|e| zerr("the plan subscriber", e))?;
    let token = session
        .liveliness()
        .declare_token(keys.alive(&options.id))
        .await
        .map_err(|e| zerr("the liveliness token", e))?;
    let lockstep = matches!(options.pacing, Pacing::Lockstep { .. });
    let publisher = session
        .declare_publisher(keys.observations(&options.id))
        .encoding(json_encoding())
        .priority(Priority::DataHigh)
        .congestion_control(if lockstep {
            CongestionControl::Block
        } else {
            CongestionControl::Drop
        })
        .await
        .map_err(|e| zerr("the observation publisher", e))?;
    if let Some(wait) = options.wait_for_service {
        if !matching(&publisher).await {
            let listener = publisher
                .matching_listener()
                .await
                .map_err(|e| zerr("a matching listener", e))?;
            // Re-check after declaring the listener (no lost wake-up).
            if !matching(&publisher).await {
                let found = tokio::time::timeout(wait, async {
                    while let Ok(status) = listener.recv_async().await {
                        if status.matching() {
                            return true;
                        }
                    }
                    false
                })
                .await;
                if !matches!(found, Ok(true)) {
                    tracing::warn!(id = %options.id, "no service subscribed to observations yet");
                }
            }
        }
    }

    let mut stats = LinkStats::default();
    let mut shutdown = std::pin::pin!(shutdown);
    let dt = options.control_period;
    let wall_start = tokio::time::Instant::now();
    // Lockstep: vehicle time from which the service is overdue with a replan.
    let mut wait_from = match options.pacing {
        Pacing::Lockstep { update_period, .. } => options.t_start + update_period + dt,
        Pacing::RealTime { .. } => f64::INFINITY,
    };
    let mut k: u64 = 0;
    let result = loop {
        let t = match options.pacing {
            Pacing::Lockstep { .. } => options.t_start + k as f64 * dt,
            Pacing::RealTime { time_scale } => {
                let scale = if time_scale.is_finite() && time_scale > 0.0 {
                    time_scale
                } else {
                    1.0
                };
                let due = wall_start + Duration::from_secs_f64(k as f64 * dt / scale);
                tokio::select! {
                    biased;
                    () = &mut shutdown => break Ok(()),
                    () = tokio::time::sleep_until(due) => {}
                }
                // Ticks missed by a slow host are skipped, not replayed.
                let elapsed = wall_start.elapsed().as_secs_f64() * scale;
                k = k.max((elapsed / dt).floor() as u64);
                options.t_start + elapsed
            }
        };
        k += 1;
        stats.ticks += 1;

        let obs = vehicle.sense(t);
        if has_sensor_data(&obs) {
            let body = serde_json::to_vec(&obs).unwrap_or_default();
            if let Err(e) = publisher.put(body).await {
                tracing::warn!("publishing an observation: {e}");
            } else {
                stats.observations += 1;
            }
        }

        // Plans that arrived meanwhile.
        while let Ok(Some(sample)) = plans.try_recv() {
            offer(vehicle, options, t, &sample, &mut stats);
        }
        if let Pacing::Lockstep {
            update_period,
            plan_timeout,
        } = options.pacing
        {
            let held_t0 = vehicle.autopilot.watchdog().plan().map(|p| p.t0);
            if let Some(t0) = held_t0 {
                wait_from = wait_from.max(t0 + update_period + dt);
            }
            if t + 1e-9 >= wait_from {
                let deadline = tokio::time::Instant::now() + plan_timeout;
                let got = loop {
                    tokio::select! {
                        biased;
                        () = &mut shutdown => break None,
                        r = tokio::time::timeout_at(deadline, plans.recv_async()) => match r {
                            Ok(Ok(sample)) => {
                                if offer(vehicle, options, t, &sample, &mut stats) == Some(true) {
                                    break Some(true);
                                }
                            }
                            Ok(Err(_)) => break None,
                            Err(_) => break Some(false),
                        },
                    }
                };
                match got {
                    None => break Ok(()),
                    Some(true) => {
                        let t0 = vehicle.autopilot.watchdog().plan().map_or(t, |p| p.t0);
                        wait_from = t0 + update_period + dt;
                    }
                    Some(false) => {
                        stats.plan_waits_timed_out += 1;
                        wait_from = t + update_period + dt;
                    }
                }
            }
        }

        let (command, estimate) = vehicle.act(t);
        stats.t_end = t;
        let tick = Tick {
            t,
            observation: &obs,
            command,
            estimate,
            truth: vehicle.robot.truth(),
            plan: vehicle.autopilot.watchdog().plan(),
        };
        if on_tick(&tick).is_break() {
            break Ok(());
        }
        if lockstep {
            // Let the other tasks (the service, Zenoh) run.
            tokio::task::yield_now().await;
            if futures_ready(&mut shutdown) {
                break Ok(());
            }
        }
    };
    vehicle.robot.command(0.0, 0.0);
    if let Err(e) = token.undeclare().await {
        tracing::debug!("undeclaring the liveliness token: {e}");
    }
    if let Err(e) = plans.undeclare().await {
        tracing::debug!("undeclaring the plan subscriber: {e}");
    }
    if let Err(e) = publisher.undeclare().await {
        tracing::debug!("undeclaring the observation publisher: {e}");
    }
    result.map(|()| stats)
}

/// Whether the publisher has a matching subscriber now.
async fn matching(p: &::zenoh::pubsub::Publisher<'_>) -> bool {
    p.matching_status()
        .await
        .map(|m| m.matching())
        .unwrap_or(false)
}

/// Offers a received sample as a plan at vehicle time `now`: `Some(true)` when it
/// replaced the held plan, `Some(false)` when it was older or refused (its seal does
/// not verify under [`LinkOptions::plan_key`], it names another vehicle, or its `t0`
/// is too far ahead), `None` when it was not a plan.
fn offer<R: Robot>(
    vehicle: &mut Vehicle<R>,
    options: &LinkOptions,
    now: f64,
    sample: &::zenoh::sample::Sample,
    stats: &mut LinkStats,
) -> Option<bool> {
    let bytes = sample.payload().to_bytes();
    let seal = sample.attachment().map(|a| a.to_bytes());
    let epoch = match signing::check(
        options.plan_key.as_ref(),
        &options.id,
        &bytes,
        seal.as_deref(),
    ) {
        Ok(epoch) => epoch,
        Err(e) => {
            stats.plans_refused += 1;
            tracing::warn!(id = %options.id, "plan refused: {e}");
            return Some(false);
        }
    };
    match serde_json::from_slice::<Plan>(&bytes) {
        Ok(plan) if plan.vehicle != options.id => {
            stats.plans_refused += 1;
            tracing::warn!(id = %options.id, vehicle = %plan.vehicle, "plan for another vehicle refused");
            Some(false)
        }
        Ok(plan) => {
            stats.plans_received += 1;
            match vehicle.autopilot.on_plan_at(epoch, plan, Some(now)) {
                Accepted::New | Accepted::Invalid => Some(true),
                Accepted::Old => Some(false),
                Accepted::Future => {
                    stats.plans_refused += 1;
                    tracing::warn!(id = %options.id, "plan with a t0 in the future refused");
                    Some(false)
                }
            }
        }
        Err(e) => {
            stats.bad_plans += 1;
            tracing::warn!("not a plan: {e}");
            None
        }
    }
}

/// Polls a future once without blocking; true when it completed.
fn futures_ready<S: Future<Output = ()>>(f: &mut std::pin::Pin<&mut S>) -> bool {
    let waker = std::task::Waker::noop();
    let mut cx = std::task::Context::from_waker(waker);
    f.as_mut().poll(&mut cx).is_ready()
}
