//! `pursuit bench faults`: a simulated fleet tracking over real Zenoh against the real
//! service while faults are injected in turn, with what each fault cost.
//!
//! The service runs in this process ([`serve_on`], HTTP on loopback, a temporary
//! database), connected as a peer to a Zenoh router of this process (the site). Every
//! vehicle runs as the bridge does ([`crate::vehicle::link::run`] in real time: the
//! simulated robot with noisy sensors, dead reckoning, the tracking controller and the
//! watchdog) on a Zenoh **client** session of its own whose only path to the site is an
//! in-process TCP [`Relay`] (multicast and gossip scouting off), so cutting the relay
//! really cuts its link. Vehicles register themselves with their first observation
//! (planner `--planner`, link timeout `--link-timeout`) and get a mission over Zenoh (a
//! target on a circle, never left behind).
//!
//! The run is a sequence of phases of `--phase` seconds until `--minutes` are over (at
//! least one phase per fault). Each phase injects one fault for `--outage` seconds,
//! restores, waits until the vehicles it hit drive again and tracks steadily to the
//! phase's end; then every registration is checked over HTTP. The faults, in turn:
//!
//! - **subscriber stalled**: a Zenoh peer subscribed to `P/**` stops reading its link
//!   (its relay stops forwarding towards it); the fleet's plan rate must hold;
//! - **bridge killed**: one vehicle's bridge (task and session) is killed and a new one
//!   started `--outage` later (its clock from 0, as a restarted process);
//! - **service restarted**: the service shuts down as on SIGTERM (farewell `stopped`
//!   plans), stays down `--outage`, and starts again on its database;
//! - **link dropped**: one vehicle's relay forwards nothing either way, connections held
//!   (a radio out of range: no TCP reset, the liveliness token stays), then forwards
//!   again. Only the service's link timeout can notice; the vehicle's watchdog must
//!   brake on its stale plan;
//! - **link reset**: one vehicle's relay closes every connection and refuses new ones,
//!   then accepts again (the vehicle's Zenoh client reconnects by itself).
//!
//! Per fault it reports, from the site's view of every plan and observation (a
//! subscriber on the router) and each vehicle's own records (its session's plan
//! subscriber and its control ticks):
//!
//! - plans published to the fleet, **lost** (published while the vehicle's link was up
//!   and never received) and undeliverable (published to the faulted vehicle from 0.1 s
//!   before the fault until its link was back), `seq` gaps (plans the service's
//!   latest-value outbox replaced before sending);
//! - **stale plans executed**: control ticks tracking a plan past its `valid_until` plus
//!   the watchdog's grace (must be 0);
//! - **registrations lost**: vehicles missing, or without their mission, after the
//!   fault (must be 0);
//! - observations of the cut vehicle that reached the site during a cut (0: the fault
//!   was real);
//! - the worst vehicle's plan rate during a stall, as a fraction of one plan per update
//!   period;
//! - time from the fault to the service's `stopped` plan (bound: the link timeout plus
//!   [`STOP_SLACK`]), to the vehicle braking (and why), and from the end of the fault
//!   to the vehicle driving again.
//!
//! Any must-be-0 violated, a `stopped` later than its bound, a cut that let
//! observations through, a vehicle that did not brake on a cut or did not drive again
//! within [`RECOVERY_TIMEOUT`] is a violation: `pursuit bench faults` then exits 1.

use crate::demo::tempfile_dir;
use crate::fleet_bench::http_get;
use crate::model::State;
use crate::service::config::{Settings, VehicleDefaults};
use crate::service::server::serve_on;
use crate::service::zenoh::{free_loopback_port, Keys, ZenohMode, ZenohSettings, DEFAULT_PREFIX};
use crate::service::ServiceConfig;
use crate::sim::SimParams;
use crate::study::Table;
use crate::vehicle::{
    link, Autopilot, AutopilotConfig, BrakeReason, DeadReckoning, DeadReckoningConfig, LinkOptions,
    LinkStats, Pacing, SimulatedRobot, Vehicle,
};
use crate::wire::{signing, Plan};
use anyhow::Context;
use serde::Serialize;
use std::collections::HashSet;
use std::net::SocketAddr;
use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// Allowance over the link timeout for the `stopped` plan after a fault: an observation
/// already in flight at the cut restarts the service's timer, and a loaded host runs
/// that timer late. The service's own bound (last observation heard → `stopped`) is
/// the link timeout.
pub const STOP_SLACK: Duration = Duration::from_millis(100);

/// Longest wait, after a fault ends, for the vehicles it hit to drive again.
pub const RECOVERY_TIMEOUT: Duration = Duration::from_secs(30);

/// Plans published to the faulted vehicle this long before the fault count as in
/// flight at the fault (undeliverable), not lost.
const IN_FLIGHT: Duration = Duration::from_millis(100);

/// The vehicles' control (and observation) period, s.
const CONTROL_PERIOD: f64 = 0.02;

/// Flags of `pursuit bench faults`.
#[derive(Debug, Clone, clap::Args)]
pub struct FaultBenchArgs {
    /// Simulated vehicles (1–100).
    #[arg(long, default_value_t = 5)]
    pub vehicles: usize,
    /// Length of the run, minutes: phases run until it is over, at least one per fault.
    #[arg(long, default_value_t = 3.0)]
    pub minutes: f64,
    /// Seconds per phase (one fault, its outage, recovery, steady tracking); a phase
    /// runs longer when recovery takes longer (up to 30 s).
    #[arg(long, default_value_t = 10.0)]
    pub phase: f64,
    /// How long each fault lasts, s (stall, bridge down, service down, link out); more
    /// than the link timeout plus the update period plus 0.2 s, at most half a phase.
    #[arg(long, default_value_t = 3.0)]
    pub outage: f64,
    /// The vehicles' link timeout, s.
    #[arg(long, default_value_t = 1.0)]
    pub link_timeout: f64,
    /// The vehicles' replan period, s.
    #[arg(long, default_value_t = 0.1)]
    pub update_period: f64,
    /// Planner of every vehicle.
    #[arg(long, default_value = "pure-pursuit")]
    pub planner: String,
    /// Print the report as JSON (every fault occurrence) instead of tables.
    #[arg(long)]
    pub json: bool,
}

impl FaultBenchArgs {
    /// Checks the flags.
    ///
    /// # Errors
    /// A value out of its range, naming the flag.
    pub fn validate(&self) -> anyhow::Result<()> {
        if !(1..=100).contains(&self.vehicles) {
            anyhow::bail!("--vehicles must lie in [1, 100], got {}", self.vehicles);
        }
        for (name, v, lo, hi) in [
            ("--minutes", self.minutes, 0.0, 600.0),
            ("--phase", self.phase, 2.0, 600.0),
            ("--link-timeout", self.link_timeout, 0.1, 10.0),
            ("--update-period", self.update_period, 0.02, 1.0),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                anyhow::bail!("{name} must lie in [{lo}, {hi}], got {v}");
            }
        }
        let min_outage = self.link_timeout + self.update_period + 0.2;
        if !(self.outage.is_finite() && self.outage > min_outage && self.outage <= self.phase / 2.0)
        {
            anyhow::bail!(
                "--outage must exceed --link-timeout + --update-period + 0.2 s ({min_outage} s: \
                 a dropped link must outlast the vehicle's plan) and be at most half of \
                 --phase, got {}",
                self.outage
            );
        }
        self.planner
            .parse::<crate::plan::PlannerKind>()
            .map_err(|e| anyhow::anyhow!("--planner: {e}"))?;
        Ok(())
    }
}

// ---------------------------------------------------------------------------------
// The relay: a vehicle's only path to the site.

/// What a [`Relay`] does with its connections.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum RelayMode {
    /// Forwards both ways.
    Open = 0,
    /// Stops reading what goes to its client (a subscriber that stops reading).
    StallDownstream = 1,
    /// Forwards nothing either way; connections are held open (a link out of range:
    /// neither end is told).
    Silent = 2,
    /// Closes every connection (both directions) and refuses new ones.
    Refuse = 3,
}

impl RelayMode {
    fn from_u8(v: u8) -> Self {
        match v {
            1 => Self::StallDownstream,
            2 => Self::Silent,
            3 => Self::Refuse,
            _ => Self::Open,
        }
    }
}

#[derive(Default)]
struct RelayShared {
    mode: AtomicU8,
    /// Bumped to close every connection accepted before.
    generation: AtomicU64,
    /// Connections accepted and forwarded.
    connections: AtomicU64,
}

impl RelayShared {
    fn mode(&self) -> RelayMode {
        RelayMode::from_u8(self.mode.load(Ordering::SeqCst))
    }
}

/// A TCP relay on `127.0.0.1` in front of one upstream port, for the Zenoh link of one
/// session, that can stall, silence or sever every connection through it. Stopped
/// (all its connections closed) on drop.
pub struct Relay {
    port: u16,
    shared: Arc<RelayShared>,
    accept: tokio::task::JoinHandle<()>,
}

/// How often a relay's pumps look at its mode.
const RELAY_POLL: Duration = Duration::from_millis(10);

impl Relay {
    /// A relay listening on a free loopback port, forwarding to `127.0.0.1:{upstream}`.
    ///
    /// # Errors
    /// When no loopback port can be bound.
    pub async fn start(upstream: u16) -> anyhow::Result<Self> {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .context("binding a relay port")?;
        let port = listener.local_addr()?.port();
        let shared = Arc::new(RelayShared::default());
        let s = shared.clone();
        let accept = tokio::spawn(async move {
            while let Ok((client, _)) = listener.accept().await {
                if s.mode() == RelayMode::Refuse {
                    drop(client);
                    continue;
                }
                let generation = s.generation.load(Ordering::SeqCst);
                let Ok(server) = tokio::net::TcpStream::connect(("127.0.0.1", upstream)).await
                else {
                    continue;
                };
                let _ = client.set_nodelay(true);
                let _ = server.set_nodelay(true);
                s.connections.fetch_add(1, Ordering::Relaxed);
                let (cr, cw) = client.into_split();
                let (sr, sw) = server.into_split();
                tokio::spawn(pump(cr, sw, s.clone(), generation, false));
                tokio::spawn(pump(sr, cw, s.clone(), generation, true));
            }
        });
        Ok(Self {
            port,
            shared,
            accept,
        })
    }

    /// The port to connect to.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// Connections forwarded so far.
    pub fn connections(&self) -> u64 {
        self.shared.connections.load(Ordering::Relaxed)
    }

    /// Switches the mode; [`RelayMode::Refuse`] also closes every connection now.
    pub fn set(&self, mode: RelayMode) {
        self.shared.mode.store(mode as u8, Ordering::SeqCst);
        if mode == RelayMode::Refuse {
            self.shared.generation.fetch_add(1, Ordering::SeqCst);
        }
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.accept.abort();
        self.set(RelayMode::Refuse);
    }
}

/// Copies `r` to `w` while the relay's mode lets it, until either end closes or the
/// relay's generation moves on (then both halves are dropped: the connection closes).
async fn pump(
    mut r: tokio::net::tcp::OwnedReadHalf,
    mut w: tokio::net::tcp::OwnedWriteHalf,
    shared: Arc<RelayShared>,
    generation: u64,
    downstream: bool,
) {
    let mut buf = vec![0u8; 16 * 1024];
    loop {
        if shared.generation.load(Ordering::SeqCst) != generation {
            return;
        }
        let hold = match shared.mode() {
            RelayMode::Open => false,
            RelayMode::StallDownstream => downstream,
            RelayMode::Silent => true,
            RelayMode::Refuse => return,
        };
        if hold {
            tokio::time::sleep(RELAY_POLL).await;
            continue;
        }
        match tokio::time::timeout(RELAY_POLL, r.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => return,
            Ok(Ok(n)) => {
                if w.write_all(&buf[..n]).await.is_err() {
                    return;
                }
            }
            Err(_) => {}
        }
    }
}

// ---------------------------------------------------------------------------------
// The site, the service, the sessions.

/// A Zenoh router on a free loopback port: the site every session of the run meets at.
///
/// # Errors
/// When no port is free or the session cannot open.
pub async fn open_site() -> anyhow::Result<(zenoh::Session, u16)> {
    let port = free_loopback_port().context("finding a free loopback port")?;
    let site = ZenohSettings {
        mode: Some(ZenohMode::Router),
        ..ZenohSettings::loopback_listener(port)
    }
    .open()
    .await?;
    Ok((site, port))
}

/// A Zenoh client whose only path is `tcp/127.0.0.1:{port}` (no scouting of any kind).
///
/// # Errors
/// When the session cannot open.
pub async fn client_session(port: u16) -> anyhow::Result<zenoh::Session> {
    ZenohSettings {
        mode: Some(ZenohMode::Client),
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        multicast_scouting: Some(false),
        gossip: Some(false),
        ..ZenohSettings::default()
    }
    .open()
    .await
}

struct Running {
    http: SocketAddr,
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<anyhow::Result<()>>,
}

/// `pursuit serve` in this process ([`serve_on`] on a loopback HTTP port), which can be
/// shut down (as on SIGTERM) and started again on the same settings and database.
pub struct InProcessService {
    settings: Settings,
    running: Option<Running>,
}

/// Longest wait for the service's queryables to answer over the site.
const STARTUP: Duration = Duration::from_secs(30);

impl InProcessService {
    /// Starts the service and waits until its queryables answer over `site`.
    ///
    /// # Errors
    /// When it does not come up within 30 s or fails to start.
    pub async fn start(settings: Settings, site: &zenoh::Session) -> anyhow::Result<Self> {
        let mut s = Self {
            settings,
            running: None,
        };
        s.start_again(site).await?;
        Ok(s)
    }

    /// The HTTP address while running.
    pub fn http(&self) -> Option<SocketAddr> {
        self.running.as_ref().map(|r| r.http)
    }

    /// Starts the (stopped) service again; waits as [`Self::start`].
    ///
    /// # Errors
    /// As [`Self::start`].
    pub async fn start_again(&mut self, site: &zenoh::Session) -> anyhow::Result<()> {
        if self.running.is_some() {
            anyhow::bail!("the service is running");
        }
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let http = listener.local_addr()?;
        let (stop, rx) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(serve_on(listener, self.settings.clone(), async move {
            let _ = rx.await;
        }));
        self.running = Some(Running { http, stop, task });
        let key = Keys::new(&self.settings.zenoh.prefix).plan_query();
        let started = Instant::now();
        loop {
            if self.running.as_ref().is_some_and(|r| r.task.is_finished()) {
                let r = self.running.take().expect("running");
                return Err(match r.task.await {
                    Ok(Err(e)) => e.context("the service stopped at start"),
                    _ => anyhow::anyhow!("the service stopped at start"),
                });
            }
            let replies = site
                .get(&key)
                .payload("{}")
                .timeout(Duration::from_secs(2))
                .await
                .map_err(|e| anyhow::anyhow!("querying the service: {e}"))?;
            if tokio::time::timeout(Duration::from_secs(2), replies.recv_async())
                .await
                .is_ok_and(|r| r.is_ok())
            {
                return Ok(());
            }
            if started.elapsed() > STARTUP {
                anyhow::bail!("the service's queryables did not answer within {STARTUP:?}");
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Shuts the service down gracefully (farewell plans, database closed) and waits
    /// for it.
    ///
    /// # Errors
    /// When it was not running or its shutdown failed.
    pub async fn shutdown(&mut self) -> anyhow::Result<()> {
        let r = self.running.take().context("the service is not running")?;
        let _ = r.stop.send(());
        r.task.await.context("the service task")?
    }

    /// [`Self::shutdown`] then [`Self::start_again`].
    ///
    /// # Errors
    /// As both.
    pub async fn restart(&mut self, site: &zenoh::Session) -> anyhow::Result<()> {
        self.shutdown().await?;
        self.start_again(site).await
    }
}

// ---------------------------------------------------------------------------------
// The vehicles and what they record.

/// One control tick of a vehicle, as recorded.
#[derive(Debug, Clone, Copy)]
struct TickRecord {
    at: Instant,
    brake: Option<BrakeReason>,
    /// Tracking (not braking) a plan past its `valid_until` plus the watchdog's grace.
    stale_executed: bool,
}

/// A plan as one end saw it.
#[derive(Debug, Clone)]
struct PlanRecord {
    vehicle: usize,
    epoch: u64,
    seq: u64,
    mode: String,
    at: Instant,
}

/// What one vehicle (over all its bridges) recorded.
#[derive(Default)]
pub struct VehicleLog {
    ticks: Mutex<Vec<TickRecord>>,
    received: Mutex<Vec<PlanRecord>>,
}

impl VehicleLog {
    /// Ticks so far, and of them those that tracked a stale plan.
    pub fn tick_counts(&self) -> (u64, u64) {
        let t = self.ticks.lock().unwrap_or_else(|e| e.into_inner());
        (
            t.len() as u64,
            t.iter().filter(|r| r.stale_executed).count() as u64,
        )
    }

    fn first_tick(&self, after: Instant, f: impl Fn(&TickRecord) -> bool) -> Option<TickRecord> {
        let t = self.ticks.lock().unwrap_or_else(|e| e.into_inner());
        t.iter().find(|r| r.at >= after && f(r)).copied()
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// A plan sample of vehicle `k` (id `vehicle`) as a record arriving now, when it is one.
fn read_plan(k: usize, vehicle: &str, sample: &zenoh::sample::Sample) -> Option<PlanRecord> {
    let at = Instant::now();
    let bytes = sample.payload().to_bytes();
    let seal = sample.attachment().map(|a| a.to_bytes());
    let epoch = signing::check(None, vehicle, &bytes, seal.as_deref()).ok()?;
    let plan: Plan = serde_json::from_slice(&bytes).ok()?;
    Some(PlanRecord {
        vehicle: k,
        epoch,
        seq: plan.seq,
        mode: plan.mode,
        at,
    })
}

/// A running bridge: a vehicle on a Zenoh client session of its own.
pub struct Bridge {
    session: zenoh::Session,
    task: tokio::task::JoinHandle<anyhow::Result<LinkStats>>,
    _plans: zenoh::pubsub::Subscriber<()>,
}

impl Bridge {
    /// Starts vehicle `k` (id `id`, robot `params` at `start` with noise `seed`) in
    /// real time on a client session through `127.0.0.1:{port}`, recording into `log`.
    ///
    /// # Errors
    /// When its session or plan subscriber cannot be opened.
    pub async fn start(
        port: u16,
        k: usize,
        id: &str,
        params: SimParams,
        start: State,
        seed: u64,
        log: Arc<VehicleLog>,
    ) -> anyhow::Result<Self> {
        let session = client_session(port).await?;
        let keys = Keys::new(DEFAULT_PREFIX);
        let plans = {
            let (log, id) = (log.clone(), id.to_string());
            session
                .declare_subscriber(keys.plan(&id))
                .callback(move |sample| {
                    if let Some(p) = read_plan(k, &id, &sample) {
                        lock(&log.received).push(p);
                    }
                })
                .await
                .map_err(|e| anyhow::anyhow!("subscribing to plans: {e}"))?
        };
        let options = LinkOptions {
            wait_for_service: Some(Duration::from_secs(20)),
            control_period: CONTROL_PERIOD,
            pacing: Pacing::RealTime { time_scale: 1.0 },
            ..LinkOptions::new(id)
        };
        let sess = session.clone();
        let grace = AutopilotConfig::default().watchdog.grace;
        let task = tokio::spawn(async move {
            let mut vehicle = Vehicle::new(
                SimulatedRobot::new(params, start, seed, 0.0),
                Box::new(DeadReckoning::new(DeadReckoningConfig {
                    geometry: params.geometry,
                    ..DeadReckoningConfig::default()
                })),
                Autopilot::new(AutopilotConfig::default()),
            );
            link::run(
                &sess,
                &options,
                &mut vehicle,
                std::future::pending::<()>(),
                move |tick| {
                    let stale = tick
                        .plan
                        .is_some_and(|p| tick.t > p.valid_until + grace + 1e-9);
                    lock(&log.ticks).push(TickRecord {
                        at: Instant::now(),
                        brake: tick.command.brake,
                        stale_executed: stale && tick.command.brake.is_none(),
                    });
                    ControlFlow::Continue(())
                },
            )
            .await
        });
        Ok(Self {
            session,
            task,
            _plans: plans,
        })
    }

    /// Kills the bridge as a crashed process: its task stops mid-flight and its session
    /// closes.
    pub async fn kill(self) {
        self.task.abort();
        let _ = self.task.await;
        let _ = self.session.close().await;
    }
}

/// Vehicle `k`'s id.
fn vehicle_id(k: usize) -> String {
    format!("fault-{k:03}")
}

/// Vehicle `k`'s mission: a target on a circle of radius 3 m about (2, 0), at
/// 0.5–0.7 m/s (the vehicles' `v_max` is 1 m/s): caught, then tracked for as long as
/// the run lasts.
fn mission(k: usize) -> serde_json::Value {
    let speed = 0.5 + 0.05 * (k % 5) as f64;
    serde_json::json!({
        "target": {"x": 5.0, "y": 0.0, "vx": 0.0, "vy": speed, "turn_rate": speed / 3.0},
        "obstacles": [],
    })
}

// ---------------------------------------------------------------------------------
// Faults, phases and the report.

/// A fault of the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Fault {
    SubscriberStalled,
    BridgeKilled,
    ServiceRestarted,
    LinkDropped,
    LinkReset,
}

impl Fault {
    /// Every fault, in the run's order.
    pub const ALL: [Fault; 5] = [
        Fault::SubscriberStalled,
        Fault::BridgeKilled,
        Fault::ServiceRestarted,
        Fault::LinkDropped,
        Fault::LinkReset,
    ];

    /// Its name in the tables.
    pub fn name(&self) -> &'static str {
        match self {
            Fault::SubscriberStalled => "subscriber stalled",
            Fault::BridgeKilled => "bridge killed",
            Fault::ServiceRestarted => "service restarted",
            Fault::LinkDropped => "link dropped (silent)",
            Fault::LinkReset => "link reset",
        }
    }

    /// Whether it hits one vehicle (which then is offset per round).
    fn vehicle_offset(&self) -> Option<usize> {
        match self {
            Fault::BridgeKilled => Some(0),
            Fault::LinkDropped => Some(1),
            Fault::LinkReset => Some(2),
            _ => None,
        }
    }

    /// Whether the service must send a `stopped` plan for the vehicles it hits.
    fn stops(&self) -> bool {
        *self != Fault::SubscriberStalled
    }

    /// Whether the vehicles it hits must be seen braking (their process lives on).
    fn brakes(&self) -> bool {
        matches!(
            self,
            Fault::ServiceRestarted | Fault::LinkDropped | Fault::LinkReset
        )
    }

    /// Whether it cuts a vehicle's link (no observation may get through).
    fn cuts(&self) -> bool {
        matches!(self, Fault::LinkDropped | Fault::LinkReset)
    }
}

/// The timeline of one phase.
struct Phase {
    fault: Fault,
    vehicle: Option<usize>,
    start: Instant,
    /// The fault's end (restored, restarted).
    end: Instant,
    /// The phase's end (after the registration check).
    window_end: Instant,
    registered: usize,
}

/// What one fault occurrence cost. Times in seconds; `None`: did not happen (or does
/// not apply to this fault).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Occurrence {
    pub fault: Fault,
    /// The vehicle it hit (faults of one vehicle).
    pub vehicle: Option<String>,
    /// Seconds from the run's start.
    pub at: f64,
    /// Plans published in the phase (all vehicles).
    pub plans_published: u64,
    /// Plans published while their vehicle's link was up, never received by it.
    pub plans_lost: u64,
    /// Plans published to the faulted vehicle from just before the fault until its link
    /// was back (not received, and could not be).
    pub plans_undeliverable: u64,
    /// `seq` numbers skipped at the site (latest-value outbox coalescing).
    pub seq_gaps: u64,
    /// Control ticks tracking a stale plan in the phase (must be 0).
    pub stale_executed: u64,
    /// Vehicles unregistered or without their mission after the fault (must be 0).
    pub registrations_lost: u64,
    /// Observations of the cut vehicle that reached the site during a cut.
    pub observations_through_cut: Option<u64>,
    /// Worst vehicle's plans during a stall, per update period.
    pub plan_rate_during_stall: Option<f64>,
    /// Fault → the service's `stopped` plan (worst vehicle hit).
    pub stopped_after: Option<f64>,
    /// Fault → the vehicle braking (worst vehicle hit), and why.
    pub braking_after: Option<f64>,
    pub brake_reason: Option<String>,
    /// End of the fault → the vehicle driving again (worst vehicle hit).
    pub driving_again_after: Option<f64>,
    /// What this occurrence violated.
    pub violations: Vec<String>,
}

/// The result of a run.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FaultReport {
    pub vehicles: usize,
    /// Wall-clock length of the run, s.
    pub seconds: f64,
    pub phase: f64,
    pub outage: f64,
    pub link_timeout: f64,
    pub update_period: f64,
    pub planner: String,
    /// Control ticks of the whole run (all vehicles) and of them stale plans executed.
    pub ticks: u64,
    pub stale_executed: u64,
    /// Plans seen at the site over the whole run.
    pub plans_seen: u64,
    pub occurrences: Vec<Occurrence>,
}

fn secs(d: Duration) -> f64 {
    d.as_secs_f64()
}

impl FaultReport {
    /// Every violation, prefixed with its fault and time.
    pub fn violations(&self) -> Vec<String> {
        let mut out: Vec<String> = self
            .occurrences
            .iter()
            .flat_map(|o| {
                o.violations
                    .iter()
                    .map(move |v| format!("{} at {:.1} s: {v}", o.fault.name(), o.at))
            })
            .collect();
        if self.stale_executed > 0 {
            out.push(format!(
                "{} stale plans executed over the run",
                self.stale_executed
            ));
        }
        out
    }

    /// One row per fault: sums of the counts, worst of the times.
    pub fn summary(&self) -> Table {
        let mut t = Table::new(
            &format!(
                "fault bench: {} vehicles × {} for {:.0} s (phase {} s, outage {} s, link \
                 timeout {} s, update period {} s)",
                self.vehicles,
                self.planner,
                self.seconds,
                self.phase,
                self.outage,
                self.link_timeout,
                self.update_period
            ),
            &[
                "fault",
                "n",
                "plans",
                "lost",
                "undeliverable",
                "seq gaps",
                "stale executed",
                "registrations lost",
                "obs through cut",
                "stall plan rate",
                "stopped after (max s)",
                "braking after (max s)",
                "driving again (max s)",
            ],
        );
        let max = |v: &mut dyn Iterator<Item = Option<f64>>| -> Option<f64> {
            v.flatten().reduce(f64::max)
        };
        for fault in Fault::ALL {
            let os: Vec<&Occurrence> = self
                .occurrences
                .iter()
                .filter(|o| o.fault == fault)
                .collect();
            if os.is_empty() {
                continue;
            }
            let sum = |f: fn(&Occurrence) -> u64| os.iter().map(|&o| f(o)).sum::<u64>();
            let reasons: HashSet<&str> = os
                .iter()
                .filter_map(|o| o.brake_reason.as_deref())
                .collect();
            let mut reasons: Vec<&str> = reasons.into_iter().collect();
            reasons.sort_unstable();
            let braking = max(&mut os.iter().map(|o| o.braking_after))
                .map(|b| format!("{b:.3} ({})", reasons.join(", ")));
            t.push(serde_json::json!({
                "fault": fault.name(),
                "n": os.len(),
                "plans": sum(|o| o.plans_published),
                "lost": sum(|o| o.plans_lost),
                "undeliverable": sum(|o| o.plans_undeliverable),
                "seq gaps": sum(|o| o.seq_gaps),
                "stale executed": sum(|o| o.stale_executed),
                "registrations lost": sum(|o| o.registrations_lost),
                "obs through cut": fault.cuts().then(|| sum(|o| o.observations_through_cut.unwrap_or(0))),
                "stall plan rate": os.iter().filter_map(|o| o.plan_rate_during_stall).reduce(f64::min),
                "stopped after (max s)": max(&mut os.iter().map(|o| o.stopped_after)),
                "braking after (max s)": braking,
                "driving again (max s)": max(&mut os.iter().map(|o| o.driving_again_after)),
            }));
        }
        t.notes.push(format!(
            "{} plans seen at the site; {} stale plans executed in {} control ticks; \
             `stopped` bound: link timeout + {} s",
            self.plans_seen,
            self.stale_executed,
            self.ticks,
            secs(STOP_SLACK)
        ));
        t
    }

    /// One row per fault occurrence.
    pub fn detail(&self) -> Table {
        let mut t = Table::new(
            "fault occurrences",
            &[
                "at (s)",
                "fault",
                "vehicle",
                "plans",
                "lost",
                "undeliverable",
                "seq gaps",
                "stopped after",
                "braking after",
                "driving again",
                "violations",
            ],
        );
        for o in &self.occurrences {
            t.push(serde_json::json!({
                "at (s)": o.at,
                "fault": o.fault.name(),
                "vehicle": o.vehicle,
                "plans": o.plans_published,
                "lost": o.plans_lost,
                "undeliverable": o.plans_undeliverable,
                "seq gaps": o.seq_gaps,
                "stopped after": o.stopped_after,
                "braking after": o.braking_after.map(|b| format!(
                    "{b:.3} ({})", o.brake_reason.as_deref().unwrap_or("?"))),
                "driving again": o.driving_again_after,
                "violations": o.violations.len(),
            }));
        }
        t
    }
}

/// What the site (a subscriber on the router) saw.
struct SiteLog {
    plans: Mutex<Vec<PlanRecord>>,
    observations: Vec<Mutex<Vec<Instant>>>,
    registered: Vec<AtomicBool>,
}

/// Registrations with their mission, from `GET /v1/vehicles`.
async fn registered(http: SocketAddr, ids: &[String]) -> anyhow::Result<usize> {
    let (status, body) =
        tokio::task::spawn_blocking(move || http_get(&http.to_string(), "/v1/vehicles"))
            .await
            .context("the HTTP request task")??;
    if status != 200 {
        anyhow::bail!("GET /v1/vehicles answered {status}: {body}");
    }
    let list: serde_json::Value =
        serde_json::from_str(&body).context("GET /v1/vehicles: not JSON")?;
    Ok(list.as_array().map_or(0, |l| {
        l.iter()
            .filter(|v| {
                v["mission"]["target"].is_object()
                    && v["id"]
                        .as_str()
                        .is_some_and(|id| ids.iter().any(|i| i == id))
            })
            .count()
    }))
}

/// Waits until every vehicle of `which` has a tick driving (no brake) after `after`;
/// `false` on timeout.
async fn until_driving(
    logs: &[Arc<VehicleLog>],
    which: &[usize],
    after: Instant,
    timeout: Duration,
) -> bool {
    let deadline = Instant::now() + timeout;
    loop {
        if which
            .iter()
            .all(|&k| logs[k].first_tick(after, |r| r.brake.is_none()).is_some())
        {
            return true;
        }
        if Instant::now() >= deadline {
            return false;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

fn initial_state(k: usize) -> State {
    State::at_rest(0.0, 0.2 * (k % 5) as f64, 0.0)
}

/// Runs the bench.
///
/// # Errors
/// Bad flags, a service or Zenoh session that does not start, a fleet that never
/// drives before the first fault.
pub async fn run_bench(args: &FaultBenchArgs) -> anyhow::Result<FaultReport> {
    args.validate()?;
    let n = args.vehicles;
    let ids: Vec<String> = (0..n).map(vehicle_id).collect();
    let dir = tempfile_dir()?;
    let (site, site_port) = open_site().await?;
    let keys = Keys::new(DEFAULT_PREFIX);
    let site_log = Arc::new(SiteLog {
        plans: Mutex::new(Vec::new()),
        observations: (0..n).map(|_| Mutex::new(Vec::new())).collect(),
        registered: (0..n).map(|_| AtomicBool::new(false)).collect(),
    });
    let index = {
        let ids = ids.clone();
        move |key: &str, keys: &Keys| -> Option<usize> {
            let id = keys.vehicle_id(key)?;
            ids.iter().position(|i| i == id)
        }
    };
    let (mission_tx, mut mission_rx) = tokio::sync::mpsc::unbounded_channel::<usize>();
    let _plan_monitor = {
        let (log, keys2, index, ids) = (site_log.clone(), keys.clone(), index.clone(), ids.clone());
        site.declare_subscriber(keys.all_vehicles("plan"))
            .callback(move |sample| {
                let Some(k) = index(sample.key_expr().as_str(), &keys2) else {
                    return;
                };
                let Some(p) = read_plan(k, &ids[k], &sample) else {
                    return;
                };
                if !log.registered[k].swap(true, Ordering::SeqCst) {
                    let _ = mission_tx.send(k);
                }
                lock(&log.plans).push(p);
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to plans: {e}"))?
    };
    let _observation_monitor = {
        let (log, keys2, index) = (site_log.clone(), keys.clone(), index.clone());
        site.declare_subscriber(keys.all_vehicles("observations"))
            .callback(move |sample| {
                let at = Instant::now();
                if let Some(k) = index(sample.key_expr().as_str(), &keys2) {
                    lock(&log.observations[k]).push(at);
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to observations: {e}"))?
    };
    // Missions go out once a vehicle is registered (its first plan came).
    let missions = {
        let (site, keys) = (site.clone(), keys.clone());
        tokio::spawn(async move {
            while let Some(k) = mission_rx.recv().await {
                let body = mission(k).to_string();
                if let Err(e) = site.put(keys.mission(&vehicle_id(k)), body).await {
                    tracing::warn!("putting a mission: {e}");
                }
            }
        })
    };

    let settings = Settings {
        http: SocketAddr::from(([127, 0, 0, 1], 0)),
        service: ServiceConfig {
            vehicles: VehicleDefaults {
                planner: args.planner.clone(),
                update_period: Some(args.update_period),
                link_timeout: args.link_timeout,
                ..VehicleDefaults::default()
            },
            ..ServiceConfig::with_db(dir.path().join("faults.redb"))
        },
        zenoh: ZenohSettings::loopback_connector(site_port),
    };
    let mut service = InProcessService::start(settings, &site).await?;

    let run_start = Instant::now();
    let logs: Vec<Arc<VehicleLog>> = (0..n).map(|_| Arc::default()).collect();
    let mut relays = Vec::with_capacity(n);
    let mut bridges: Vec<Option<Bridge>> = Vec::with_capacity(n);
    let mut incarnation = vec![0u64; n];
    let params = SimParams::default();
    for k in 0..n {
        let relay = Relay::start(site_port).await?;
        bridges.push(Some(
            Bridge::start(
                relay.port(),
                k,
                &ids[k],
                params,
                initial_state(k),
                1000 + k as u64,
                logs[k].clone(),
            )
            .await?,
        ));
        relays.push(relay);
    }
    // A peer subscribed to everything, through a relay that can stop reading.
    let stall_relay = Relay::start(site_port).await?;
    let stalled_peer = client_session(stall_relay.port()).await?;
    let _stalled_sub = stalled_peer
        .declare_subscriber(format!("{DEFAULT_PREFIX}/**"))
        .callback(|_| {})
        .await
        .map_err(|e| anyhow::anyhow!("subscribing the stalling peer: {e}"))?;
    let all: Vec<usize> = (0..n).collect();
    if !until_driving(&logs, &all, run_start, Duration::from_secs(60)).await {
        anyhow::bail!("the fleet was not driving within 60 s of its start");
    }
    tokio::time::sleep(Duration::from_secs(2)).await;

    let phase_len = Duration::from_secs_f64(args.phase);
    let outage = Duration::from_secs_f64(args.outage);
    let phases = ((args.minutes * 60.0 / args.phase).ceil() as usize).max(Fault::ALL.len());
    let mut timeline = Vec::with_capacity(phases);
    for i in 0..phases {
        let fault = Fault::ALL[i % Fault::ALL.len()];
        let round = i / Fault::ALL.len();
        let vehicle = fault.vehicle_offset().map(|o| (round + o) % n);
        let hit: Vec<usize> = match (fault, vehicle) {
            (Fault::ServiceRestarted, _) => all.clone(),
            (_, Some(v)) => vec![v],
            _ => Vec::new(),
        };
        let start = Instant::now();
        match (fault, vehicle) {
            (Fault::SubscriberStalled, _) => {
                stall_relay.set(RelayMode::StallDownstream);
                tokio::time::sleep(outage).await;
                stall_relay.set(RelayMode::Open);
            }
            (Fault::BridgeKilled, Some(v)) => {
                if let Some(b) = bridges[v].take() {
                    b.kill().await;
                }
                tokio::time::sleep_until((start + outage).into()).await;
                incarnation[v] += 1;
                let seed = 1000 + v as u64 + 7919 * incarnation[v];
                bridges[v] = Some(
                    Bridge::start(
                        relays[v].port(),
                        v,
                        &ids[v],
                        params,
                        initial_state(v),
                        seed,
                        logs[v].clone(),
                    )
                    .await?,
                );
            }
            (Fault::ServiceRestarted, _) => {
                service.shutdown().await?;
                tokio::time::sleep_until((start + outage).into()).await;
                service.start_again(&site).await?;
            }
            (Fault::LinkDropped, Some(v)) => {
                relays[v].set(RelayMode::Silent);
                tokio::time::sleep(outage).await;
                relays[v].set(RelayMode::Open);
            }
            (Fault::LinkReset, Some(v)) => {
                relays[v].set(RelayMode::Refuse);
                tokio::time::sleep(outage).await;
                relays[v].set(RelayMode::Open);
            }
            _ => unreachable!("faults of one vehicle have one"),
        }
        let end = Instant::now();
        let recovered = until_driving(&logs, &hit, end, RECOVERY_TIMEOUT).await;
        let steady_until = (start + phase_len).max(Instant::now() + Duration::from_secs(1));
        tokio::time::sleep_until(steady_until.into()).await;
        let http = service.http().context("the service is not running")?;
        let registered = registered(http, &ids).await?;
        timeline.push(Phase {
            fault,
            vehicle,
            start,
            end,
            window_end: Instant::now(),
            registered,
        });
        if !recovered {
            tracing::warn!(fault = fault.name(), "vehicles not driving again");
        }
    }
    // Plans in flight reach their vehicles before these stop.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let seconds = run_start.elapsed().as_secs_f64();
    for b in bridges.into_iter().flatten() {
        b.kill().await;
    }
    let _ = stalled_peer.close().await;
    missions.abort();
    service.shutdown().await?;
    let _ = site.close().await;
    drop(relays);

    Ok(analyse(
        args, &timeline, &site_log, &logs, run_start, seconds,
    ))
}

/// The report from the timeline and the records.
fn analyse(
    args: &FaultBenchArgs,
    timeline: &[Phase],
    site: &SiteLog,
    logs: &[Arc<VehicleLog>],
    run_start: Instant,
    seconds: f64,
) -> FaultReport {
    let n = args.vehicles;
    let plans = lock(&site.plans).clone();
    let received: Vec<HashSet<(u64, u64)>> = logs
        .iter()
        .map(|l| lock(&l.received).iter().map(|p| (p.epoch, p.seq)).collect())
        .collect();
    let received_after = |k: usize, after: Instant| -> Option<Instant> {
        lock(&logs[k].received)
            .iter()
            .find(|p| p.at >= after)
            .map(|p| p.at)
    };
    // `seq` numbers skipped before each plan (per vehicle and service epoch).
    let mut last: std::collections::HashMap<(usize, u64), u64> = Default::default();
    let gaps: Vec<u64> = plans
        .iter()
        .map(|p| {
            let prev = last.insert((p.vehicle, p.epoch), p.seq);
            prev.map_or(0, |l| p.seq.saturating_sub(l + 1))
        })
        .collect();
    let bound = args.link_timeout + secs(STOP_SLACK);
    let mut occurrences = Vec::with_capacity(timeline.len());
    for ph in timeline {
        let in_window = |at: Instant| at >= ph.start && at < ph.window_end;
        let hit: Vec<usize> = match (ph.fault, ph.vehicle) {
            (Fault::ServiceRestarted, _) => (0..n).collect(),
            (_, Some(v)) => vec![v],
            _ => Vec::new(),
        };
        // The faulted vehicle's link is back at its first plan after the fault.
        let back = ph
            .vehicle
            .map(|v| received_after(v, ph.end).unwrap_or(ph.window_end));
        let (mut published, mut lost, mut undeliverable, mut seq_gaps) = (0, 0, 0, 0);
        for (p, gap) in plans.iter().zip(&gaps) {
            if !in_window(p.at) {
                continue;
            }
            published += 1;
            seq_gaps += gap;
            if received[p.vehicle].contains(&(p.epoch, p.seq)) {
                continue;
            }
            let cut_off = ph.vehicle == Some(p.vehicle)
                && p.at + IN_FLIGHT >= ph.start
                && back.is_some_and(|b| p.at < b);
            if cut_off {
                undeliverable += 1;
            } else {
                lost += 1;
            }
        }
        let stale_executed: u64 = logs
            .iter()
            .map(|l| {
                lock(&l.ticks)
                    .iter()
                    .filter(|r| in_window(r.at) && r.stale_executed)
                    .count() as u64
            })
            .sum();
        let observations_through_cut = (ph.fault.cuts()).then(|| {
            ph.vehicle.map_or(0, |v| {
                lock(&site.observations[v])
                    .iter()
                    .filter(|&&at| at >= ph.start + IN_FLIGHT && at < ph.end)
                    .count() as u64
            })
        });
        let plan_rate_during_stall = (ph.fault == Fault::SubscriberStalled).then(|| {
            let due = secs(ph.end - ph.start) / args.update_period;
            (0..n)
                .map(|k| {
                    plans
                        .iter()
                        .filter(|p| p.vehicle == k && p.at >= ph.start && p.at < ph.end)
                        .count() as f64
                        / due
                })
                .fold(f64::INFINITY, f64::min)
        });
        let worst = |each: &dyn Fn(usize) -> Option<f64>| -> Option<f64> {
            if hit.is_empty() {
                return None;
            }
            hit.iter()
                .map(|&k| each(k))
                .try_fold(0.0f64, |m, x| x.map(|x| m.max(x)))
        };
        let stopped_after = ph.fault.stops().then(|| {
            worst(&|k| {
                plans
                    .iter()
                    .find(|p| p.vehicle == k && p.at >= ph.start && p.mode == "stopped")
                    .map(|p| secs(p.at - ph.start))
            })
        });
        let mut reasons = Vec::new();
        let braking_after = ph.fault.brakes().then(|| {
            worst(&|k| {
                logs[k]
                    .first_tick(ph.start, |r| r.brake.is_some())
                    .map(|r| secs(r.at - ph.start))
            })
        });
        if ph.fault.brakes() {
            for &k in &hit {
                if let Some(r) = logs[k].first_tick(ph.start, |r| r.brake.is_some()) {
                    let name = r.brake.map_or("?", |b| b.as_str());
                    if !reasons.contains(&name) {
                        reasons.push(name);
                    }
                }
            }
        }
        let driving_again_after = worst(&|k| {
            logs[k]
                .first_tick(ph.end, |r| r.brake.is_none())
                .map(|r| secs(r.at - ph.end))
        });
        let registrations_lost = (n - ph.registered.min(n)) as u64;
        let mut violations = Vec::new();
        if stale_executed > 0 {
            violations.push(format!("{stale_executed} stale plans executed"));
        }
        if registrations_lost > 0 {
            violations.push(format!("{registrations_lost} registrations lost"));
        }
        match stopped_after {
            Some(None) => violations.push("no `stopped` plan".into()),
            Some(Some(s)) if s > bound => {
                violations.push(format!("`stopped` after {s:.3} s > {bound:.3} s"))
            }
            _ => {}
        }
        if braking_after == Some(None) {
            violations.push("a vehicle did not brake".into());
        }
        if !hit.is_empty() && driving_again_after.is_none() {
            violations.push(format!(
                "not driving again within {} s",
                RECOVERY_TIMEOUT.as_secs()
            ));
        }
        if let Some(through) = observations_through_cut.filter(|&o| o > 0) {
            violations.push(format!("{through} observations got through the cut"));
        }
        occurrences.push(Occurrence {
            fault: ph.fault,
            vehicle: ph.vehicle.map(vehicle_id),
            at: secs(ph.start - run_start),
            plans_published: published,
            plans_lost: lost,
            plans_undeliverable: undeliverable,
            seq_gaps,
            stale_executed,
            registrations_lost,
            observations_through_cut,
            plan_rate_during_stall,
            stopped_after: stopped_after.flatten(),
            braking_after: braking_after.flatten(),
            brake_reason: (!reasons.is_empty()).then(|| reasons.join(", ")),
            driving_again_after,
            violations,
        });
    }
    let (ticks, stale_executed) = logs.iter().fold((0, 0), |(t, s), l| {
        let (a, b) = l.tick_counts();
        (t + a, s + b)
    });
    FaultReport {
        vehicles: n,
        seconds,
        phase: args.phase,
        outage: args.outage,
        link_timeout: args.link_timeout,
        update_period: args.update_period,
        planner: args.planner.clone(),
        ticks,
        stale_executed,
        plans_seen: plans.len() as u64,
        occurrences,
    }
}

/// `pursuit bench faults`: runs the bench and prints its tables (or JSON); `Ok(false)`
/// when a must-be-0 or a bound was violated (listed on stderr).
///
/// # Errors
/// As [`run_bench`].
pub fn run(args: FaultBenchArgs) -> anyhow::Result<bool> {
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .try_init();
    args.validate()?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    let report = runtime.block_on(run_bench(&args))?;
    runtime.shutdown_timeout(Duration::from_secs(2));
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("{}", report.summary().render());
        println!("{}", report.detail().render());
    }
    let violations = report.violations();
    for v in &violations {
        eprintln!("violation: {v}");
    }
    Ok(violations.is_empty())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args() -> FaultBenchArgs {
        FaultBenchArgs {
            vehicles: 3,
            minutes: 0.0,
            phase: 4.0,
            outage: 1.5,
            link_timeout: 1.0,
            update_period: 0.1,
            planner: "pure-pursuit".into(),
            json: false,
        }
    }

    #[test]
    fn flags_out_of_range_are_named() {
        args().validate().unwrap();
        let e = FaultBenchArgs {
            outage: 1.0,
            ..args()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("--outage"), "{e}");
        let e = FaultBenchArgs {
            vehicles: 0,
            ..args()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("--vehicles"), "{e}");
        let e = FaultBenchArgs {
            planner: "warp".into(),
            ..args()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("--planner"), "{e}");
    }

    /// A relay forwards, stalls, goes silent both ways and severs: what a client
    /// writes arrives only while it is open, and a reset closes the client's stream.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_relay_cuts_both_directions() {
        let upstream = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let up_port = upstream.local_addr().unwrap().port();
        let relay = Relay::start(up_port).await.unwrap();
        let mut client = tokio::net::TcpStream::connect(("127.0.0.1", relay.port()))
            .await
            .unwrap();
        let (mut server, _) = upstream.accept().await.unwrap();
        let mut buf = [0u8; 8];
        client.write_all(b"up").await.unwrap();
        server.read_exact(&mut buf[..2]).await.unwrap();
        assert_eq!(&buf[..2], b"up");
        server.write_all(b"dn").await.unwrap();
        client.read_exact(&mut buf[..2]).await.unwrap();
        assert_eq!(&buf[..2], b"dn");
        // Silent: nothing either way, the connection stays.
        relay.set(RelayMode::Silent);
        tokio::time::sleep(RELAY_POLL * 3).await;
        client.write_all(b"x").await.unwrap();
        server.write_all(b"y").await.unwrap();
        let quiet = Duration::from_millis(200);
        assert!(tokio::time::timeout(quiet, server.read(&mut buf))
            .await
            .is_err());
        assert!(tokio::time::timeout(quiet, client.read(&mut buf))
            .await
            .is_err());
        // Open again: what was held goes through, in order.
        relay.set(RelayMode::Open);
        server.read_exact(&mut buf[..1]).await.unwrap();
        assert_eq!(&buf[..1], b"x");
        client.read_exact(&mut buf[..1]).await.unwrap();
        assert_eq!(&buf[..1], b"y");
        // Refuse: the connection closes both ways, and new ones are dropped.
        relay.set(RelayMode::Refuse);
        let eof = tokio::time::timeout(Duration::from_secs(2), client.read(&mut buf))
            .await
            .unwrap();
        assert!(matches!(eof, Ok(0) | Err(_)), "{eof:?}");
        let eof = tokio::time::timeout(Duration::from_secs(2), server.read(&mut buf))
            .await
            .unwrap();
        assert!(matches!(eof, Ok(0) | Err(_)), "{eof:?}");
        let mut again = tokio::net::TcpStream::connect(("127.0.0.1", relay.port()))
            .await
            .unwrap();
        let eof = tokio::time::timeout(Duration::from_secs(2), again.read(&mut buf))
            .await
            .unwrap();
        assert!(matches!(eof, Ok(0) | Err(_)), "{eof:?}");
        assert_eq!(relay.connections(), 1);
    }
}
