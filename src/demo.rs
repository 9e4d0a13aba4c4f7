//! `pursuit demo`: the end-to-end loop on one machine, no router needed.
//!
//! It starts the planning service in-process ([`Service::open`] on a temporary
//! database), two real Zenoh peers on loopback TCP with multicast scouting off (the
//! service's session listens on `tcp/127.0.0.1:{free port}`, the vehicle's connects to
//! it), serves the service over Zenoh ([`crate::service::zenoh::serve`]), registers a
//! vehicle and its mission (a moving target and obstacles), and runs a simulated
//! vehicle — [`crate::sim::SimRobot`] with noisy encoders, IMU and camera, the local
//! [`DeadReckoning`] estimate, the [`crate::control::TrackingController`] and the
//! watchdog — over Zenoh in closed loop ([`link::run`]). Two pacings:
//! - **lockstep** (default, reproducible): simulated time runs faster than real time,
//!   every message goes over the sessions, the vehicle waits for the service's replans;
//! - **real time** (`--realtime`): simulated time runs with the wall clock and the
//!   vehicle never waits, as on a robot: it ticks at its control rate, publishes its
//!   observations and follows the latest plan it holds; its watchdog brakes on a stale
//!   plan. The summary then says whether the service kept up: `replans_due` (update
//!   periods from the first plan to the end), `plans_received`, `plans_late` (plans that
//!   arrived more than one update period after their `t0`, plus due periods no plan came
//!   for), `stale_braking_ticks` (watchdog braking on a stale plan) and, apart,
//!   `braking_before_first_plan_ticks`.
//!
//! It stops at the intercept (the *true* pursuer within the
//! capture radius of the *true* target) or at the time limit, prints a summary and
//! exits 0 on intercept. The seed fixes the sensor noise; a replan is applied at the
//! first control tick after it arrives, so runs agree to within a tick of message
//! timing rather than bit for bit.
//!
//! A scenario file (`--scenario FILE`, JSON, see [`Scenario`]) replaces the built-in
//! one; `--out DIR` writes an SVG map of the run and the distance to the target over
//! time.

use crate::control::TrackingGains;
use crate::model::{Limits, Obstacle, Shape, State, TargetMotion, Vec2};
use crate::service::zenoh::{free_loopback_port, serve, Keys, ZenohSettings};
use crate::service::{Service, ServiceConfig};
use crate::sim::{SensorParams, SimParams};
use crate::study::plot::{xy_plot, Disc, Figure, Series};
use crate::study::Table;
use crate::vehicle::{
    link, Autopilot, AutopilotConfig, BrakeReason, DeadReckoning, DeadReckoningConfig, LinkOptions,
    Pacing, SimulatedRobot, Vehicle,
};
use crate::wire::{Estimate, Plan, WeightsMsg};
use anyhow::Context;
use serde::{Deserialize, Serialize};
use serde_json::{json, Map, Value};
use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Flags of `pursuit demo`.
#[derive(Debug, Clone, clap::Args)]
pub struct DemoArgs {
    /// Scenario JSON file (default: the built-in scenario; see `scenarios/demo.json`).
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Seed of the simulated sensors' noise.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Simulated time limit, s (default: the scenario's, 30 s built in).
    #[arg(long, value_name = "SECONDS")]
    pub time_limit: Option<f64>,
    /// Write SVG plots of the run into this directory.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print the summary as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Run in real time: simulated time follows the wall clock and the vehicle never
    /// waits for the service (default: lockstep, reproducible).
    #[arg(long)]
    pub realtime: bool,
    /// The service's replan period for the vehicle, s (default: the scenario's).
    #[arg(long, value_name = "SECONDS")]
    pub update_period: Option<f64>,
    /// The planner (default: the scenario's).
    #[arg(long, value_name = "NAME")]
    pub planner: Option<String>,
    /// Wall-clock budget of one replan, s (`options.replan_budget`: a late solve is
    /// answered with the carried plan); `0` answers every replan synchronously. Default
    /// with `--realtime`: the scenario's, else [`REALTIME_BUDGET_SHARE`] of the update
    /// period.
    #[arg(long, value_name = "SECONDS")]
    pub replan_budget: Option<f64>,
}

/// Share of the update period a real-time replan may take by default (the rest is
/// left for the transport and the vehicle's control tick).
pub const REALTIME_BUDGET_SHARE: f64 = 0.4;

fn default_vehicle() -> String {
    "pursuer-1".into()
}
fn default_planner() -> String {
    "barrier".into()
}
fn default_capture_radius() -> f64 {
    0.1
}
fn default_time_limit() -> f64 {
    30.0
}
fn default_update_period() -> f64 {
    0.2
}
fn default_control_period() -> f64 {
    0.02
}
fn default_plan_timeout() -> f64 {
    10.0
}

/// A demo scenario (JSON; unknown fields such as `description` are ignored).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scenario {
    /// What it is.
    #[serde(default)]
    pub description: String,
    /// Vehicle id.
    #[serde(default = "default_vehicle")]
    pub vehicle: String,
    /// Initial pose of the pursuer.
    pub start: State,
    /// The pursuer's limits (registered with the service and used by the vehicle).
    pub limits: Limits,
    /// Planner used for the receding-horizon replans.
    #[serde(default = "default_planner")]
    pub planner: String,
    /// Planner weights.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<WeightsMsg>,
    /// Planner options (the capture radius is added).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub options: Option<Map<String, Value>>,
    /// The target's motion from `t = 0`.
    pub target: TargetMotion,
    /// Obstacles (their motion from `t = 0`).
    #[serde(default)]
    pub obstacles: Vec<Obstacle>,
    /// Intercept = the true pursuer within this distance of the true target, m.
    #[serde(default = "default_capture_radius")]
    pub capture_radius: f64,
    /// Simulated time limit, s.
    #[serde(default = "default_time_limit")]
    pub time_limit: f64,
    /// The service's replan period for the vehicle, s.
    #[serde(default = "default_update_period")]
    pub update_period: f64,
    /// The vehicle's control period, s.
    #[serde(default = "default_control_period")]
    pub control_period: f64,
    /// Longest wall-clock wait for one replan, s.
    #[serde(default = "default_plan_timeout")]
    pub plan_timeout: f64,
    /// Noise-free sensors.
    #[serde(default)]
    pub ideal_sensors: bool,
    /// Natural frequency of the vehicle's tracking controller, rad/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tracking_gain: Option<f64>,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            description: "Built-in demo: a pursuer at the origin intercepts a target \
                          crossing at 0.22 m/s while a disc and a square lie near the \
                          direct line."
                .into(),
            vehicle: default_vehicle(),
            start: State::at_rest(0.0, 0.0, 0.0),
            limits: Limits {
                v_max: 1.0,
                omega_max: 2.0,
                a_max: None,
                alpha_max: None,
            },
            planner: default_planner(),
            weights: None,
            options: None,
            target: TargetMotion::constant_velocity(4.0, 2.5, 0.1, -0.2),
            obstacles: vec![
                Obstacle::circle(2.0, 1.0, 0.35),
                Obstacle::polygon(vec![[3.0, 0.0], [3.5, 0.0], [3.5, 0.5], [3.0, 0.5]]),
            ],
            capture_radius: default_capture_radius(),
            time_limit: default_time_limit(),
            update_period: default_update_period(),
            control_period: default_control_period(),
            plan_timeout: default_plan_timeout(),
            ideal_sensors: false,
            tracking_gain: None,
        }
    }
}

impl Scenario {
    /// Checks the scenario.
    ///
    /// # Errors
    /// [`crate::ValidationError`] naming the field.
    pub fn validate(&self) -> Result<(), crate::ValidationError> {
        use crate::error::{in_range, positive};
        crate::service::vehicle_state::validate_id(&self.vehicle)
            .map_err(|e| crate::ValidationError::new("vehicle", e.message))?;
        self.start.validate().map_err(|e| e.within("start"))?;
        self.limits.validate().map_err(|e| e.within("limits"))?;
        self.target.validate().map_err(|e| e.within("target"))?;
        for (i, o) in self.obstacles.iter().enumerate() {
            o.validate()
                .map_err(|e| e.within(&format!("obstacles[{i}]")))?;
        }
        positive("capture_radius", self.capture_radius)?;
        in_range("time_limit", self.time_limit, 0.1, 600.0)?;
        in_range("update_period", self.update_period, 0.02, 5.0)?;
        in_range("control_period", self.control_period, 0.005, 0.2)?;
        in_range("plan_timeout", self.plan_timeout, 0.1, 120.0)?;
        if let Some(g) = self.tracking_gain {
            in_range("tracking_gain", g, 0.05, 50.0)?;
        }
        Ok(())
    }

    /// Reads a scenario file.
    ///
    /// # Errors
    /// When the file cannot be read, is not a scenario, or is invalid (the field is
    /// named).
    pub fn from_file(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let s: Scenario = crate::wire::parse_json(&text)
            .map_err(|p| anyhow::anyhow!("{}: {}", path.display(), p.detail))?;
        s.validate()
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Ok(s)
    }
}

/// One recorded control tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TracePoint {
    /// Vehicle time, s.
    pub t: f64,
    /// True pursuer state.
    pub pursuer: State,
    /// True target position, m.
    pub target: [f64; 2],
    /// The vehicle's local estimate, when it had one.
    pub local_estimate: Option<[f64; 2]>,
    /// Command sent.
    pub v: f64,
    /// Command sent.
    pub omega: f64,
    /// Whether the watchdog braked.
    pub braking: bool,
}

/// What happened in a run.
#[derive(Debug, Clone, Serialize)]
pub struct DemoOutcome {
    /// Whether the true pursuer came within the capture radius of the true target.
    pub intercepted: bool,
    /// First time it did, s.
    pub t_intercept: Option<f64>,
    /// Distance to the target at the end, m.
    pub final_distance: f64,
    /// Smallest distance from the true pursuer to any true obstacle boundary, m.
    pub min_clearance: Option<f64>,
    /// Boundary penetrations (episodes).
    pub collisions: usize,
    /// Plans received by the vehicle.
    pub plans: u64,
    /// Plans received by mode.
    pub plans_by_mode: BTreeMap<String, u64>,
    /// Service estimates compared with the truth.
    pub estimates: usize,
    /// RMS position error of the service's estimate, m.
    pub estimate_rms: Option<f64>,
    /// Largest position error of the service's estimate, m.
    pub estimate_max: Option<f64>,
    /// RMS heading error of the service's estimate, rad.
    pub estimate_heading_rms: Option<f64>,
    /// RMS position error of the vehicle's local estimate, m.
    pub local_estimate_rms: Option<f64>,
    /// Path length of the true pursuer, m.
    pub path_length: f64,
    /// Ticks the watchdog braked.
    pub braking_ticks: u64,
    /// Observations published.
    pub observations: u64,
    /// Replan waits that timed out.
    pub plan_waits_timed_out: u64,
    /// Simulated time, s.
    pub sim_time: f64,
    /// Wall-clock time, s.
    pub wall_time: f64,
    /// Whether the run was paced in real time (else lockstep).
    pub realtime: bool,
    /// Update periods from the first plan's arrival to the end.
    pub replans_due: u64,
    /// New plans the vehicle received (distinct `seq`).
    pub plans_received: u64,
    /// Plans that arrived more than one update period after their `t0`, plus due
    /// periods for which no plan came.
    pub plans_late: u64,
    /// Largest plan latency (arrival − `t0`, vehicle clock), s.
    pub plan_latency_max: Option<f64>,
    /// Ticks the watchdog braked on a stale plan.
    pub stale_braking_ticks: u64,
    /// Ticks the watchdog braked before the first plan arrived.
    pub braking_before_first_plan_ticks: u64,
    /// Every tick.
    #[serde(skip)]
    pub trace: Vec<TracePoint>,
    /// Plans received (for plotting).
    #[serde(skip)]
    pub plan_log: Vec<Plan>,
}

impl DemoOutcome {
    /// The summary as a text table.
    pub fn table(&self, scenario: &Scenario) -> Table {
        let mut t = Table::new(
            "pursuit demo (closed loop over Zenoh)",
            &["quantity", "value", "unit"],
        );
        let mut row =
            |q: &str, v: Value, u: &str| t.push(json!({"quantity": q, "value": v, "unit": u}));
        row("planner", json!(scenario.planner), "");
        row("intercepted", json!(self.intercepted), "");
        row("time to intercept", json!(self.t_intercept), "s");
        row("final distance to target", json!(self.final_distance), "m");
        row(
            "min clearance (true boundary)",
            json!(self.min_clearance),
            "m",
        );
        row("collisions", json!(self.collisions), "");
        row("replans (plans received)", json!(self.plans), "");
        for (mode, n) in &self.plans_by_mode {
            row(&format!("  plans `{mode}`"), json!(n), "");
        }
        row("service estimate RMS error", json!(self.estimate_rms), "m");
        row("service estimate max error", json!(self.estimate_max), "m");
        row(
            "service heading RMS error",
            json!(self.estimate_heading_rms),
            "rad",
        );
        row(
            "vehicle local estimate RMS error",
            json!(self.local_estimate_rms),
            "m",
        );
        row("path length", json!(self.path_length), "m");
        row("watchdog braking ticks", json!(self.braking_ticks), "");
        row("observations published", json!(self.observations), "");
        row(
            "replan waits timed out",
            json!(self.plan_waits_timed_out),
            "",
        );
        row(
            "pacing",
            json!(if self.realtime {
                "real time"
            } else {
                "lockstep"
            }),
            "",
        );
        row("replans due", json!(self.replans_due), "");
        row("plans received", json!(self.plans_received), "");
        row("plans late", json!(self.plans_late), "");
        row("plan latency max", json!(self.plan_latency_max), "s");
        row(
            "stale-plan braking ticks",
            json!(self.stale_braking_ticks),
            "",
        );
        row(
            "braking ticks before the first plan",
            json!(self.braking_before_first_plan_ticks),
            "",
        );
        row("simulated time", json!(self.sim_time), "s");
        row("wall-clock time", json!(self.wall_time), "s");
        t.notes.push(format!(
            "intercept = true pursuer within {} m of the true target; estimates compared \
             with the simulator's truth at their own time.",
            scenario.capture_radius
        ));
        t
    }

    /// SVG plots: the map of the run and the distance to the target over time.
    pub fn plots(&self, scenario: &Scenario) -> Vec<(String, String)> {
        let path: Vec<(f64, f64)> = self
            .trace
            .iter()
            .map(|p| (p.pursuer.x, p.pursuer.y))
            .collect();
        let target: Vec<(f64, f64)> = self
            .trace
            .iter()
            .map(|p| (p.target[0], p.target[1]))
            .collect();
        let mut series = Vec::new();
        let stride = (self.plan_log.len() / 12).max(1);
        for p in self.plan_log.iter().step_by(stride) {
            if p.mode != "stopped" && p.trajectory.len() > 1 {
                series.push(Series::faint(
                    p.trajectory.iter().map(|q| (q.x, q.y)).collect(),
                ));
            }
        }
        series.push(Series::line("pursuer (true)", path, 0));
        series.push(Series::line("target", target, 1));
        let mut discs = Vec::new();
        for o in &scenario.obstacles {
            match &o.shape {
                Shape::Circle { x, y, radius } => discs.push(Disc {
                    x: *x,
                    y: *y,
                    r: *radius,
                    faint: false,
                }),
                Shape::Polygon { vertices } => {
                    let mut pts: Vec<(f64, f64)> = vertices.iter().map(|v| (v[0], v[1])).collect();
                    if let Some(&first) = pts.first() {
                        pts.push(first);
                    }
                    series.push(Series::line("", pts, 5));
                }
            }
            let c = o.center0();
            discs.push(Disc {
                x: c.x,
                y: c.y,
                r: o.representative_radius(),
                faint: true,
            });
        }
        if let Some(ti) = self.t_intercept {
            if let Some(p) = self.trace.iter().find(|p| p.t >= ti) {
                series.push(Series::marker("intercept", (p.pursuer.x, p.pursuer.y), 2));
            }
        }
        let map = xy_plot(
            &Figure::map("pursuit demo: closed loop over Zenoh"),
            &series,
            &discs,
        );
        let dist: Vec<(f64, f64)> = self
            .trace
            .iter()
            .map(|p| {
                (
                    p.t,
                    (p.pursuer.x - p.target[0]).hypot(p.pursuer.y - p.target[1]),
                )
            })
            .collect();
        let speed: Vec<(f64, f64)> = self.trace.iter().map(|p| (p.t, p.v)).collect();
        let profile = xy_plot(
            &Figure::new("distance to target and commanded speed", "t (s)", "m, m/s"),
            &[
                Series::line("distance to target (m)", dist, 1),
                Series::line("commanded v (m/s)", speed, 0),
            ],
            &[],
        );
        vec![
            ("demo_map.svg".into(), map),
            ("demo_profile.svg".into(), profile),
        ]
    }
}

/// Runs `scenario` end to end (see the module doc) with its database in `db_dir`.
///
/// # Errors
/// When the service, the Zenoh sessions or the vehicle cannot start, or the service
/// rejects the vehicle or mission (the problem is quoted).
pub async fn run_scenario(
    scenario: &Scenario,
    seed: u64,
    db_dir: &Path,
    realtime: bool,
) -> anyhow::Result<DemoOutcome> {
    scenario
        .validate()
        .map_err(|e| anyhow::anyhow!("scenario: {e}"))?;
    let wall = std::time::Instant::now();
    let service = Service::open(ServiceConfig::with_db(db_dir.join("pursuit-demo.redb"))).await?;
    let problem =
        |what: &str, p: crate::wire::Problem| anyhow::anyhow!("{what}: {} ({})", p.detail, p.code);
    // Register the vehicle and its mission (what a fleet manager does over HTTP).
    let mut options = scenario.options.clone().unwrap_or_default();
    options
        .entry("capture_radius")
        .or_insert(json!(scenario.capture_radius));
    if realtime {
        // the vehicle never waits: a late solve is answered with the carried plan
        options
            .entry("replan_budget")
            .or_insert(json!(REALTIME_BUDGET_SHARE * scenario.update_period));
        // the decoupled planner spreads an event's decisions over the next replans
        // (its plans then cover at least 1 s: enough for periods up to 0.5 s)
        if scenario.update_period <= 0.5 {
            options.entry("replan_decisions").or_insert(json!(1));
        }
    }
    let mut vehicle_body = json!({
        "limits": scenario.limits,
        "planner": scenario.planner,
        "options": options,
        "update_period": scenario.update_period,
    });
    if !realtime {
        // Lockstep hides the solver's wall-clock time from the simulation, but not
        // from the service's link timeout (service clock): allow for slow solves.
        vehicle_body["link_timeout"] = json!(scenario.plan_timeout + 5.0);
    }
    if let Some(w) = scenario.weights {
        vehicle_body["weights"] = json!(w);
    }
    service
        .put_vehicle(&scenario.vehicle, vehicle_body.to_string().as_bytes())
        .await
        .map_err(|p| problem("registering the vehicle", p))?;
    let mission = json!({"target": scenario.target, "obstacles": scenario.obstacles});
    service
        .put_mission(&scenario.vehicle, mission.to_string().as_bytes())
        .await
        .map_err(|p| problem("setting the mission", p))?;

    // Two real Zenoh peers on loopback.
    let port = free_loopback_port()?;
    let service_session = ZenohSettings::loopback_listener(port).open().await?;
    let (stop_tx, mut stop_rx) = tokio::sync::watch::channel(false);
    let serve_task = {
        let (session, service) = (service_session.clone(), service.clone());
        tokio::spawn(async move {
            let stop = async move {
                let _ = stop_rx.wait_for(|s| *s).await;
            };
            serve(
                &session,
                crate::service::zenoh::DEFAULT_PREFIX,
                service,
                stop,
            )
            .await
        })
    };
    let vehicle_session = ZenohSettings::loopback_connector(port).open().await?;
    let keys = Keys::new(crate::service::zenoh::DEFAULT_PREFIX);
    let estimates = vehicle_session
        .declare_subscriber(keys.estimate(&scenario.vehicle))
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to estimates: {e}"))?;

    let sensors = if scenario.ideal_sensors {
        SensorParams::ideal()
    } else {
        SensorParams::default()
    };
    let params = SimParams {
        sensors,
        ..SimParams::default()
    };
    let robot = SimulatedRobot::new(params, scenario.start, seed, 0.0);
    let estimator = DeadReckoning::new(DeadReckoningConfig {
        geometry: params.geometry,
        ..DeadReckoningConfig::default()
    });
    let gains = scenario.tracking_gain.map_or_else(
        TrackingGains::default,
        TrackingGains::with_natural_frequency,
    );
    let autopilot = Autopilot::new(AutopilotConfig {
        limits: scenario.limits,
        gains,
        ..AutopilotConfig::default()
    });
    let mut vehicle = Vehicle::new(robot, Box::new(estimator), autopilot);
    let options = LinkOptions {
        id: scenario.vehicle.clone(),
        prefix: crate::service::zenoh::DEFAULT_PREFIX.into(),
        control_period: scenario.control_period,
        t_start: 0.0,
        pacing: if realtime {
            Pacing::RealTime { time_scale: 1.0 }
        } else {
            Pacing::Lockstep {
                update_period: scenario.update_period,
                plan_timeout: Duration::from_secs_f64(scenario.plan_timeout),
            }
        },
        wait_for_service: Some(Duration::from_secs(10)),
        plan_key: None,
    };

    let mut trace: Vec<TracePoint> = Vec::new();
    let mut est_errors: Vec<(f64, f64)> = Vec::new();
    let mut plan_log: Vec<Plan> = Vec::new();
    let mut last_seq = None;
    let mut t_intercept = None;
    let mut timing = PlanTiming::new(scenario.update_period);
    let dt = scenario.control_period;
    let time_limit = scenario.time_limit;
    let stats = link::run(
        &vehicle_session,
        &options,
        &mut vehicle,
        std::future::pending::<()>(),
        |tick| {
            let Some(truth) = tick.truth else {
                return ControlFlow::Break(());
            };
            let tp = scenario.target.position(tick.t);
            trace.push(TracePoint {
                t: tick.t,
                pursuer: truth,
                target: [tp.x, tp.y],
                local_estimate: tick.estimate.map(|e| [e.x, e.y]),
                v: tick.command.v,
                omega: tick.command.omega,
                braking: tick.command.brake.is_some(),
            });
            timing.tick(tick.command.brake);
            if let Some(p) = tick.plan {
                if last_seq != Some(p.seq) {
                    last_seq = Some(p.seq);
                    plan_log.push(p.clone());
                    timing.plan(tick.t, p.t0);
                }
            }
            while let Ok(Some(s)) = estimates.try_recv() {
                if let Ok(e) = serde_json::from_slice::<Estimate>(&s.payload().to_bytes()) {
                    let k = (e.t / dt).round();
                    if k >= 0.0 {
                        if let Some(tp) = trace.get(k as usize).filter(|p| (p.t - e.t).abs() < 1e-6)
                        {
                            let d = (e.x - tp.pursuer.x).hypot(e.y - tp.pursuer.y);
                            let dth = crate::model::wrap_angle(e.theta - tp.pursuer.theta);
                            est_errors.push((d, dth));
                        }
                    }
                }
            }
            if (truth.x - tp.x).hypot(truth.y - tp.y) <= scenario.capture_radius {
                t_intercept = Some(tick.t);
                return ControlFlow::Break(());
            }
            if tick.t >= time_limit {
                return ControlFlow::Break(());
            }
            ControlFlow::Continue(())
        },
    )
    .await;
    // Shut the service down first (the vehicle gets its farewell `stopped` plan over
    // Zenoh), then the transport, then the sessions.
    service.shutdown().await;
    let _ = stop_tx.send(true);
    let served = serve_task.await;
    drop(estimates);
    let _ = vehicle_session.close().await;
    let _ = service_session.close().await;
    let stats = stats?;
    served
        .map_err(|e| anyhow::anyhow!("Zenoh transport task: {e}"))?
        .context("Zenoh transport")?;

    // Score the run from the truth.
    let mut min_clearance: Option<f64> = None;
    let mut collisions = 0;
    let mut inside = vec![false; scenario.obstacles.len()];
    for p in &trace {
        let pos = Vec2::new(p.pursuer.x, p.pursuer.y);
        for (i, o) in scenario.obstacles.iter().enumerate() {
            let d = o.boundary_distance(pos, p.t);
            min_clearance = Some(min_clearance.map_or(d, |m| m.min(d)));
            if d < 0.0 && !inside[i] {
                collisions += 1;
            }
            inside[i] = d < 0.0;
        }
    }
    let path_length = trace
        .windows(2)
        .map(|w| (w[1].pursuer.x - w[0].pursuer.x).hypot(w[1].pursuer.y - w[0].pursuer.y))
        .sum();
    let rms = |v: &mut dyn Iterator<Item = f64>| {
        let (mut s, mut n) = (0.0, 0usize);
        for x in v {
            s += x * x;
            n += 1;
        }
        (n > 0).then(|| (s / n as f64).sqrt())
    };
    let local: Vec<f64> = trace
        .iter()
        .filter_map(|p| {
            p.local_estimate
                .map(|e| (e[0] - p.pursuer.x).hypot(e[1] - p.pursuer.y))
        })
        .collect();
    let mut plans_by_mode = BTreeMap::new();
    for p in &plan_log {
        *plans_by_mode.entry(p.mode.clone()).or_insert(0) += 1;
    }
    let last = trace.last().copied();
    Ok(DemoOutcome {
        intercepted: t_intercept.is_some(),
        t_intercept,
        final_distance: last.map_or(f64::NAN, |p| {
            (p.pursuer.x - p.target[0]).hypot(p.pursuer.y - p.target[1])
        }),
        min_clearance,
        collisions,
        plans: stats.plans_received,
        plans_by_mode,
        estimates: est_errors.len(),
        estimate_rms: rms(&mut est_errors.iter().map(|e| e.0)),
        estimate_max: est_errors.iter().map(|e| e.0).reduce(f64::max),
        estimate_heading_rms: rms(&mut est_errors.iter().map(|e| e.1)),
        local_estimate_rms: rms(&mut local.iter().copied()),
        path_length,
        braking_ticks: trace.iter().filter(|p| p.braking).count() as u64,
        observations: stats.observations,
        plan_waits_timed_out: stats.plan_waits_timed_out,
        sim_time: stats.t_end,
        wall_time: wall.elapsed().as_secs_f64(),
        realtime,
        replans_due: timing.replans_due(stats.t_end),
        plans_received: timing.plans,
        plans_late: timing.late(stats.t_end),
        plan_latency_max: timing.latency_max,
        stale_braking_ticks: timing.stale_ticks,
        braking_before_first_plan_ticks: timing.no_plan_ticks,
        trace,
        plan_log,
    })
}

/// Whether the plans kept up with the update period (vehicle clock, see the module
/// doc).
#[derive(Debug, Clone, Copy, PartialEq)]
struct PlanTiming {
    period: f64,
    first_arrival: Option<f64>,
    plans: u64,
    late_plans: u64,
    latency_max: Option<f64>,
    stale_ticks: u64,
    no_plan_ticks: u64,
}

impl PlanTiming {
    fn new(period: f64) -> Self {
        Self {
            period,
            first_arrival: None,
            plans: 0,
            late_plans: 0,
            latency_max: None,
            stale_ticks: 0,
            no_plan_ticks: 0,
        }
    }

    /// A control tick at `t` with the watchdog's brake reason.
    fn tick(&mut self, brake: Option<BrakeReason>) {
        match brake {
            Some(BrakeReason::Stale) => self.stale_ticks += 1,
            Some(BrakeReason::NoPlan) => self.no_plan_ticks += 1,
            _ => {}
        }
    }

    /// A new plan (`t0` on the vehicle clock) first held at tick `t`.
    fn plan(&mut self, t: f64, t0: f64) {
        self.first_arrival.get_or_insert(t);
        self.plans += 1;
        let latency = t - t0;
        self.latency_max = Some(self.latency_max.map_or(latency, |m| m.max(latency)));
        if latency > self.period + 1e-9 {
            self.late_plans += 1;
        }
    }

    /// Update periods from the first plan's arrival to `t_end` (the first included).
    fn replans_due(&self, t_end: f64) -> u64 {
        self.first_arrival.map_or(0, |t1| {
            ((t_end - t1) / self.period + 1e-9).floor() as u64 + 1
        })
    }

    /// Late plans plus due periods without a plan.
    fn late(&self, t_end: f64) -> u64 {
        self.late_plans + self.replans_due(t_end).saturating_sub(self.plans)
    }
}

/// Runs the demo.
///
/// # Errors
/// When the scenario is invalid, the run cannot start, or the pursuer did not
/// intercept within the time limit (after printing the summary).
pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    let mut scenario = match &args.scenario {
        Some(p) => Scenario::from_file(p)?,
        None => Scenario::default(),
    };
    if let Some(t) = args.time_limit {
        scenario.time_limit = t;
    }
    if let Some(p) = args.update_period {
        scenario.update_period = p;
    }
    if let Some(p) = &args.planner {
        scenario.planner = p.clone();
    }
    if let Some(b) = args.replan_budget {
        let options = scenario.options.get_or_insert_with(Map::new);
        options.insert(
            "replan_budget".into(),
            if b > 0.0 { json!(b) } else { Value::Null },
        );
    }
    scenario
        .validate()
        .map_err(|e| anyhow::anyhow!("scenario: {e}"))?;
    let dir = tempfile_dir()?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let outcome = rt.block_on(run_scenario(
        &scenario,
        args.seed,
        dir.path(),
        args.realtime,
    ));
    drop(rt);
    let outcome = outcome?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&outcome)?);
    } else {
        println!("{}", outcome.table(&scenario).render());
    }
    if let Some(out) = &args.out {
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        for (name, svg) in outcome.plots(&scenario) {
            let p = out.join(name);
            std::fs::write(&p, svg).with_context(|| format!("writing {}", p.display()))?;
            eprintln!("wrote {}", p.display());
        }
    }
    if !outcome.intercepted {
        anyhow::bail!(
            "no intercept within {} s (final distance {:.3} m)",
            scenario.time_limit,
            outcome.final_distance
        );
    }
    Ok(())
}

/// A temporary directory removed on drop (the demo's database; the fleet bench's).
pub(crate) struct TempDir(PathBuf);

impl TempDir {
    pub(crate) fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

pub(crate) fn tempfile_dir() -> anyhow::Result<TempDir> {
    let base = std::env::temp_dir();
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    let dir = base.join(format!("pursuit-demo-{}-{nanos}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(TempDir(dir))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_scenario_is_valid_and_bad_ones_name_the_field() {
        Scenario::default().validate().unwrap();
        let s = Scenario {
            capture_radius: -1.0,
            ..Scenario::default()
        };
        assert_eq!(s.validate().unwrap_err().field, "capture_radius");
        let mut s = Scenario::default();
        s.obstacles[1] = Obstacle::circle(0.0, 0.0, -0.2);
        assert_eq!(s.validate().unwrap_err().field, "obstacles[1].radius");
        let s = Scenario {
            vehicle: "a/b".into(),
            ..Scenario::default()
        };
        assert_eq!(s.validate().unwrap_err().field, "vehicle");
    }

    #[test]
    fn scenario_json_round_trip_with_defaults() {
        let s: Scenario = serde_json::from_str(
            r#"{"description":"x","start":{"x":0,"y":0,"theta":0},
                "limits":{"v_max":1,"omega_max":2},
                "target":{"x":3,"y":0,"vx":0,"vy":0.1}}"#,
        )
        .unwrap();
        assert_eq!(s.planner, "barrier");
        assert_eq!(s.update_period, 0.2);
        assert!(s.obstacles.is_empty());
        s.validate().unwrap();
    }
}
