//! The command line of `vehicle-bridge`.
//!
//! ```text
//! vehicle-bridge --id pursuer-1 --sim [--zenoh-connect tcp/router:7447 ...]
//! vehicle-bridge --id pursuer-1 --robot-udp 192.168.4.1:9870 \
//!     --camera-udp 0.0.0.0:9871 --camera-config camera.json
//! vehicle-bridge fake-robot --listen 127.0.0.1:9870 [--camera-to 127.0.0.1:9871 --camera-config camera.json]
//! vehicle-bridge --sim --camera render [--camera-config cal.yaml --markers markers.yaml]
//! vehicle-bridge --robot-udp ADDR --camera v4l|files --camera-config cal.yaml --markers markers.yaml
//! vehicle-bridge detect --image frame.png --camera-config cal.yaml [--markers markers.yaml]
//! vehicle-bridge tag-sheet --ids 0-11 --out tags.png
//! vehicle-bridge render-frame --camera-config cal.yaml --tag 0:1,0.5,0.3 --out frame.png
//! ```

use crate::camera_tools::{
    self, load_calibration, load_markers, DetectArgs, RenderFrameArgs, TagSheetArgs,
};
use crate::fake_robot::{FakeRobot, FakeRobotConfig};
use crate::udp_robot::{UdpRobot, UdpRobotConfig};
use crate::vision::detector::DetectorConfig;
use crate::vision::lens::{Calibration, CameraModel};
use crate::vision::markers::{Scene, TagMap};
use crate::vision::render::RenderOptions;
use crate::vision::source::{
    CameraRobot, CameraStats, CameraThread, FileSource, FrameSource, RenderSource, TruthCell,
};
use crate::vision::track::{Tracker, TrackerConfig};
use anyhow::Context;
use clap::{Args, Parser, Subcommand, ValueEnum};
use pursuit::control::TrackingGains;
use pursuit::model::{Limits, State};
use pursuit::service::zenoh::{json_encoding, Keys, ZenohArgs};
use pursuit::sim::SimParams;
use pursuit::vehicle::camera::CameraConfig;
use pursuit::vehicle::{
    link, Autopilot, AutopilotConfig, DeadReckoning, DeadReckoningConfig, LinkOptions, Pacing,
    Robot, SimulatedRobot, Vehicle,
};
use pursuit::wire::signing::PlanKey;
use std::net::SocketAddr;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// `vehicle-bridge`: drives a real or simulated pursuit robot from plans received over
/// Zenoh.
#[derive(Debug, Parser)]
#[command(
    name = "vehicle-bridge",
    version,
    args_conflicts_with_subcommands = true
)]
pub struct Cli {
    /// A helper tool instead of the bridge.
    #[command(subcommand)]
    pub command: Option<Tool>,
    /// The bridge's flags.
    #[command(flatten)]
    pub bridge: BridgeArgs,
}

/// Helper tools.
#[derive(Debug, Subcommand)]
pub enum Tool {
    /// A fake microcontroller: the simulated robot behind the UDP protocol.
    FakeRobot(FakeRobotArgs),
    /// Detect AprilTags in an image and print them (with ground poses) as JSON.
    Detect(DetectArgs),
    /// Write a PNG sheet of printable AprilTags.
    TagSheet(TagSheetArgs),
    /// Render a synthetic camera frame of AprilTags on the ground.
    RenderFrame(RenderFrameArgs),
}

/// Where the bridge's camera frames come from (`--camera`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum CameraKind {
    /// Frames rendered from the simulator's true pose (`--sim` only).
    Render,
    /// Image files or directories (`--frames`), replayed at `--frame-rate`.
    Files,
    /// A V4L2 camera (`--video-device`; needs the `v4l` build feature).
    V4l,
}

/// Flags of the bridge.
#[derive(Debug, Clone, Args)]
pub struct BridgeArgs {
    /// Vehicle id (one Zenoh key chunk).
    #[arg(long, env = "PURSUIT_VEHICLE_ID", default_value = "pursuer-1")]
    pub id: String,
    /// Drive the built-in simulated robot.
    #[arg(long, env = "PURSUIT_SIM", conflicts_with = "robot_udp")]
    pub sim: bool,
    /// Drive the real robot: its microcontroller's UDP address.
    #[arg(long, value_name = "ADDR", env = "PURSUIT_ROBOT_UDP")]
    pub robot_udp: Option<SocketAddr>,
    /// Local UDP address for the robot link.
    #[arg(long, value_name = "ADDR", default_value = "0.0.0.0:0")]
    pub bind: SocketAddr,
    /// Listen for marker detections (JSON datagrams) on this UDP address.
    #[arg(long, value_name = "ADDR", requires = "camera_config")]
    pub camera_udp: Option<SocketAddr>,
    /// Accept camera datagrams only from this address (others are counted and dropped).
    #[arg(long, value_name = "ADDR", requires = "camera_udp")]
    pub camera_udp_source: Option<SocketAddr>,
    /// With `--camera-udp`: camera mount, intrinsics and registered markers (JSON).
    /// With `--camera`: the calibration file (OpenCV / ROS camera_info YAML with a
    /// `mount` section; see api/camera.md).
    #[arg(long, value_name = "FILE")]
    pub camera_config: Option<PathBuf>,
    /// See through a camera with the built-in AprilTag detector.
    #[arg(long, value_enum, conflicts_with = "camera_udp")]
    pub camera: Option<CameraKind>,
    /// With `--camera`: the marker map (YAML or JSON).
    #[arg(long, value_name = "FILE", requires = "camera")]
    pub markers: Option<PathBuf>,
    /// With `--camera files`: image files or directories of PNG / JPEG frames.
    #[arg(long, value_name = "PATH", num_args = 1..)]
    pub frames: Vec<PathBuf>,
    /// With `--camera files`: start again after the last frame.
    #[arg(long)]
    pub loop_frames: bool,
    /// Camera frames per second (`files`, `render`; a V4L2 camera runs at its own rate).
    #[arg(long, default_value_t = 15.0)]
    pub frame_rate: f64,
    /// With `--camera v4l`: the device.
    #[arg(long, value_name = "PATH", default_value = "/dev/video0")]
    pub video_device: PathBuf,
    /// With `--camera v4l`: the frame size.
    #[arg(long, value_name = "WxH", default_value = "1280x720")]
    pub video_size: String,
    /// With `--camera v4l`: the pixel format (MJPG, YUYV or GREY).
    #[arg(long, value_name = "FOURCC", default_value = "MJPG")]
    pub video_format: String,
    /// AprilTag quad search decimation (1 = full resolution, slower; see api/camera.md
    /// for the smallest tag each finds).
    #[arg(long, default_value_t = 2)]
    pub decimate: usize,
    /// Search the whole frame every N frames and, between, only windows around the
    /// last detections (region-of-interest tracking; 1 = every frame whole).
    #[arg(long, value_name = "N", default_value_t = 10)]
    pub full_search_every: u32,
    /// Command timeout the robot applies, ms.
    #[arg(long, default_value_t = 200)]
    pub command_timeout_ms: u16,
    /// Top speed, m/s (match the vehicle's registration in the service).
    #[arg(long, default_value_t = 1.0)]
    pub v_max: f64,
    /// Top turn rate, rad/s.
    #[arg(long, default_value_t = 2.0)]
    pub omega_max: f64,
    /// Natural frequency of the tracking controller, rad/s.
    #[arg(long, default_value_t = 2.0)]
    pub gain: f64,
    /// Control rate, Hz.
    #[arg(long, default_value_t = 50.0)]
    pub control_rate: f64,
    /// Simulation only: simulated seconds per wall-clock second.
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
    /// Simulation only: sensor noise seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Simulation only: initial pose `x,y,theta` (m, m, rad).
    #[arg(long, value_name = "X,Y,THETA", default_value = "0,0,0")]
    pub start: String,
    /// Wheel radius, m (default: the simulator's).
    #[arg(long)]
    pub wheel_radius: Option<f64>,
    /// Track width, m (default: the simulator's).
    #[arg(long)]
    pub track_width: Option<f64>,
    /// Publish this mission (JSON, as `PUT /v1/vehicles/{id}/mission`) on the mission
    /// key until the service answers with a plan.
    #[arg(long, value_name = "FILE")]
    pub mission: Option<PathBuf>,
    /// This vehicle's plan key (64 hex digits, written by `scripts/gen-zenoh-certs`):
    /// only plans signed with it are obeyed. Without it (open development profile)
    /// unsigned plans are obeyed too.
    #[arg(long, value_name = "FILE", env = "PURSUIT_PLAN_KEY")]
    pub plan_key: Option<PathBuf>,
    /// Stop after this many seconds (default: run until Ctrl-C / SIGTERM).
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
    /// Zenoh flags.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// Flags of `vehicle-bridge fake-robot`.
#[derive(Debug, Clone, Args)]
pub struct FakeRobotArgs {
    /// UDP address to listen on for commands.
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:9870")]
    pub listen: SocketAddr,
    /// Sensor noise seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Initial pose `x,y,theta`.
    #[arg(long, value_name = "X,Y,THETA", default_value = "0,0,0")]
    pub start: String,
    /// Also play the overhead camera: send marker detections there.
    #[arg(long, value_name = "ADDR", requires = "camera_config")]
    pub camera_to: Option<SocketAddr>,
    /// Camera and markers used to render the detections (JSON).
    #[arg(long, value_name = "FILE")]
    pub camera_config: Option<PathBuf>,
}

/// Parses `x,y,theta`.
///
/// # Errors
/// When it is not three finite comma-separated numbers.
pub fn parse_pose(s: &str) -> anyhow::Result<State> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("pose `{s}`: expected x,y,theta"))?;
    match v.as_slice() {
        [x, y, th] if v.iter().all(|c| c.is_finite()) => Ok(State::at_rest(*x, *y, *th)),
        _ => anyhow::bail!("pose `{s}`: expected three finite numbers x,y,theta"),
    }
}

fn read_camera_config(path: &Path) -> anyhow::Result<CameraConfig> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// Reads a plan key file (hex).
///
/// # Errors
/// When it cannot be read or is not a key.
pub fn read_plan_key(path: &Path) -> anyhow::Result<PlanKey> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    PlanKey::from_hex(&text).with_context(|| format!("plan key {}", path.display()))
}

/// Runs the command line.
///
/// # Errors
/// Bad flags, files that cannot be read, sockets or a Zenoh session that cannot open.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    match cli.command {
        Some(Tool::FakeRobot(args)) => rt.block_on(fake_robot(args)),
        Some(Tool::Detect(args)) => camera_tools::detect(&args),
        Some(Tool::TagSheet(args)) => camera_tools::tag_sheet_cmd(&args),
        Some(Tool::RenderFrame(args)) => camera_tools::render_frame(&args),
        None => rt.block_on(bridge(cli.bridge)),
    }
}

async fn fake_robot(args: FakeRobotArgs) -> anyhow::Result<()> {
    let mut config = FakeRobotConfig::new(args.listen);
    config.seed = args.seed;
    config.initial = parse_pose(&args.start)?;
    if let (Some(to), Some(path)) = (args.camera_to, &args.camera_config) {
        config.camera = Some((to, read_camera_config(path)?));
    }
    let mut robot = FakeRobot::spawn(config).await?;
    tracing::info!(addr = %robot.addr(), "fake robot listening");
    tokio::select! {
        r = robot.join() => r,
        () = pursuit::service::config::shutdown_signal() => Ok(()),
    }
}

async fn bridge(args: BridgeArgs) -> anyhow::Result<()> {
    if args.sim == args.robot_udp.is_some() {
        anyhow::bail!("give exactly one of --sim or --robot-udp ADDR");
    }
    if !(args.control_rate.is_finite() && args.control_rate > 0.0) {
        anyhow::bail!("--control-rate must be > 0");
    }
    let limits = Limits {
        v_max: args.v_max,
        omega_max: args.omega_max,
        a_max: None,
        alpha_max: None,
    };
    limits
        .validate()
        .map_err(|e| anyhow::anyhow!("--{}", e.to_string().replace('_', "-")))?;
    let mut params = SimParams::default();
    let mut geometry = params.geometry;
    if let Some(r) = args.wheel_radius {
        geometry.wheel_radius = r;
    }
    if let Some(b) = args.track_width {
        geometry.track_width = b;
    }
    geometry
        .validate()
        .map_err(|e| anyhow::anyhow!("robot geometry: {e}"))?;
    params.geometry = geometry;
    let autopilot = Autopilot::new(AutopilotConfig {
        limits,
        gains: TrackingGains::with_natural_frequency(args.gain),
        ..AutopilotConfig::default()
    });
    let estimator = Box::new(DeadReckoning::new(DeadReckoningConfig {
        geometry,
        ..DeadReckoningConfig::default()
    }));
    pursuit::wire::validate_vehicle_id(&args.id).map_err(|e| anyhow::anyhow!("--id: {e}"))?;
    if args.zenoh.plan_signing_key.is_some() {
        anyhow::bail!("--plan-signing-key is the service's master key; a vehicle takes --plan-key");
    }
    let plan_key = args.plan_key.as_deref().map(read_plan_key).transpose()?;
    if plan_key.is_none() {
        tracing::warn!("no --plan-key: unsigned plans are obeyed (development profile)");
    }
    let vision = match args.camera {
        Some(kind) => Some(Vision::load(&args, kind)?),
        None => None,
    };
    let settings = args.zenoh.to_settings();
    let session = settings.open().await?;
    tracing::info!(zid = %session.zid(), id = %args.id, "Zenoh session open");
    let options = LinkOptions {
        id: args.id.clone(),
        prefix: settings.prefix.clone(),
        control_period: 1.0 / args.control_rate,
        t_start: 0.0,
        pacing: Pacing::RealTime {
            time_scale: if args.sim { args.time_scale } else { 1.0 },
        },
        wait_for_service: None,
        plan_key,
    };
    let planning = Arc::new(AtomicBool::new(false));
    if let Some(path) = &args.mission {
        let body = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_slice::<serde_json::Value>(&body)
            .with_context(|| format!("{} is not JSON", path.display()))?;
        let key = Keys::new(&settings.prefix).mission(&args.id);
        let (session, planning) = (session.clone(), planning.clone());
        tokio::spawn(async move {
            while !planning.load(Ordering::Relaxed) {
                if let Err(e) = session
                    .put(&key, body.clone())
                    .encoding(json_encoding())
                    .await
                {
                    tracing::warn!("publishing the mission: {e}");
                }
                tokio::time::sleep(Duration::from_secs(2)).await;
            }
        });
    }
    let duration = args.duration;
    let shutdown = async move {
        match duration {
            Some(d) if d.is_finite() && d >= 0.0 => {
                tokio::select! {
                    () = tokio::time::sleep(Duration::from_secs_f64(d)) => {},
                    () = pursuit::service::config::shutdown_signal() => {},
                }
            }
            _ => pursuit::service::config::shutdown_signal().await,
        }
    };
    let result = if args.sim {
        let initial = parse_pose(&args.start)?;
        let robot = SimulatedRobot::new(params, initial, args.seed, 0.0);
        if let Some(vision) = vision {
            let robot = vision.attach(robot, args.time_scale)?;
            let mut vehicle = Vehicle::new(robot, estimator, autopilot);
            let r = drive(&session, &options, &mut vehicle, shutdown, &planning).await;
            log_camera(vehicle.robot.stats());
            r
        } else {
            let mut vehicle = Vehicle::new(robot, estimator, autopilot);
            drive(&session, &options, &mut vehicle, shutdown, &planning).await
        }
    } else {
        let camera = match (args.camera_udp, &args.camera_config) {
            (Some(addr), Some(path)) => Some((addr, read_camera_config(path)?)),
            _ => None,
        };
        let robot = UdpRobot::new(&UdpRobotConfig {
            robot: args.robot_udp.context("--robot-udp")?,
            bind: args.bind,
            geometry,
            timeout_ms: args.command_timeout_ms,
            camera,
            camera_source: args.camera_udp_source,
        })?;
        if let Some(vision) = vision {
            let robot = vision.attach(robot, 1.0)?;
            let mut vehicle = Vehicle::new(robot, estimator, autopilot);
            let r = drive(&session, &options, &mut vehicle, shutdown, &planning).await;
            vehicle.robot.inner.stop();
            tracing::info!(stats = ?vehicle.robot.inner.stats(), "robot link");
            log_camera(vehicle.robot.stats());
            r
        } else {
            let mut vehicle = Vehicle::new(robot, estimator, autopilot);
            let r = drive(&session, &options, &mut vehicle, shutdown, &planning).await;
            vehicle.robot.stop();
            tracing::info!(stats = ?vehicle.robot.stats(), "robot link");
            r
        }
    };
    if let Err(e) = session.close().await {
        tracing::debug!("closing the Zenoh session: {e}");
    }
    result
}

async fn drive<R: Robot>(
    session: &::zenoh::Session,
    options: &LinkOptions,
    vehicle: &mut Vehicle<R>,
    shutdown: impl std::future::Future<Output = ()>,
    planning: &AtomicBool,
) -> anyhow::Result<()> {
    let mut next_log = 0.0;
    let mut err = EstimateError::default();
    let stats = link::run(session, options, vehicle, shutdown, |tick| {
        if let (Some(e), Some(t)) = (tick.estimate, tick.truth) {
            err.add(&e, &t);
        }
        if let Some(p) = tick.plan {
            planning.store(p.mode != "stopped", Ordering::Relaxed);
        }
        if tick.t >= next_log {
            next_log = tick.t + 1.0;
            let pose = tick.estimate.map(|e| (e.x, e.y, e.theta));
            tracing::info!(
                t = tick.t,
                plan = ?tick.plan.map(|p| (p.seq, p.mode.as_str())),
                brake = ?tick.command.brake.map(|b| b.as_str()),
                v = tick.command.v,
                omega = tick.command.omega,
                estimate = ?pose,
                "vehicle"
            );
        }
        ControlFlow::Continue(())
    })
    .await?;
    tracing::info!(?stats, "vehicle stopped");
    if err.n > 0 {
        tracing::info!(
            ticks = err.n,
            position_rms_m = err.position_rms(),
            position_max_m = err.position_max,
            heading_rms_rad = err.heading_rms(),
            heading_max_rad = err.heading_max,
            "local estimate error against the simulator's truth"
        );
    }
    Ok(())
}

/// The local estimate's error against the simulator's truth, over a run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EstimateError {
    /// Ticks compared.
    pub n: u64,
    /// Sum of squared position errors, m².
    pub position_sq: f64,
    /// Largest position error, m.
    pub position_max: f64,
    /// Sum of squared heading errors, rad².
    pub heading_sq: f64,
    /// Largest heading error, rad.
    pub heading_max: f64,
}

impl EstimateError {
    /// Adds one tick.
    pub fn add(&mut self, estimate: &State, truth: &State) {
        let e = (estimate.x - truth.x).hypot(estimate.y - truth.y);
        let h = pursuit::model::wrap_angle(estimate.theta - truth.theta).abs();
        self.n += 1;
        self.position_sq += e * e;
        self.position_max = self.position_max.max(e);
        self.heading_sq += h * h;
        self.heading_max = self.heading_max.max(h);
    }

    /// RMS position error, m.
    pub fn position_rms(&self) -> f64 {
        (self.position_sq / self.n.max(1) as f64).sqrt()
    }

    /// RMS heading error, rad.
    pub fn heading_rms(&self) -> f64 {
        (self.heading_sq / self.n.max(1) as f64).sqrt()
    }
}

fn log_camera(s: &CameraStats) {
    tracing::info!(
        frames = s.frames,
        pursuer_fixes = s.pursuer_fixes,
        latency_mean_ms = s.latency_mean() * 1e3,
        latency_max_ms = s.latency_max * 1e3,
        fixes_vs_truth = s.compared,
        fix_position_rms_m = s.position_rms(),
        fix_position_max_m = s.position_max,
        fix_heading_rms_rad = s.heading_rms(),
        fix_heading_max_rad = s.heading_max,
        error = s.error.as_deref().unwrap_or(""),
        "camera"
    );
}

/// The camera pipeline of `--camera`: calibration, marker map, detector, source kind.
struct Vision {
    kind: CameraKind,
    model: CameraModel,
    map: TagMap,
    detector: Tracker,
    frames: Vec<PathBuf>,
    loop_frames: bool,
    frame_rate: f64,
    video: (PathBuf, String, String),
}

impl Vision {
    fn load(args: &BridgeArgs, kind: CameraKind) -> anyhow::Result<Self> {
        match (kind, args.sim) {
            (CameraKind::Render, false) => anyhow::bail!("--camera render needs --sim"),
            (CameraKind::Files | CameraKind::V4l, true) => {
                anyhow::bail!("--sim sees through --camera render only")
            }
            _ => {}
        }
        if kind == CameraKind::Files && args.frames.is_empty() {
            anyhow::bail!("--camera files needs --frames PATH...");
        }
        let defaults = kind == CameraKind::Render;
        let model = match &args.camera_config {
            Some(p) => load_calibration(p)?.model,
            None if defaults => {
                Calibration::parse(camera_tools::DEFAULT_CALIBRATION)
                    .map_err(anyhow::Error::msg)?
                    .model
            }
            None => anyhow::bail!("--camera needs --camera-config (the calibration file)"),
        };
        let map = match &args.markers {
            Some(p) => load_markers(p)?,
            None if defaults => {
                TagMap::parse(camera_tools::DEFAULT_MARKERS).map_err(anyhow::Error::msg)?
            }
            None => anyhow::bail!("--camera needs --markers (the marker map)"),
        };
        for (warn, line) in camera_tools::marker_size_report(&model, &map, args.decimate) {
            if warn {
                tracing::warn!("{line}");
            } else {
                tracing::info!("{line}");
            }
        }
        if args.full_search_every == 0 {
            anyhow::bail!("--full-search-every: at least 1");
        }
        let detector = Tracker::new(
            DetectorConfig {
                families: map.families(),
                decimate: args.decimate,
                ..DetectorConfig::default()
            },
            TrackerConfig {
                full_every: args.full_search_every,
                ..TrackerConfig::default()
            },
        )
        .map_err(|e| anyhow::anyhow!("detector: {e}"))?;
        Ok(Self {
            kind,
            model,
            map,
            detector,
            frames: args.frames.clone(),
            loop_frames: args.loop_frames,
            frame_rate: args.frame_rate,
            video: (
                args.video_device.clone(),
                args.video_size.clone(),
                args.video_format.clone(),
            ),
        })
    }

    /// Starts the camera thread and wraps `robot`.
    fn attach<R: Robot>(self, robot: R, time_scale: f64) -> anyhow::Result<CameraRobot<R>> {
        let truth: TruthCell = Arc::default();
        let source: Box<dyn FrameSource> = match self.kind {
            CameraKind::Render => Box::new(RenderSource::new(
                self.model,
                self.map.clone(),
                truth.clone(),
                self.frame_rate,
                RenderOptions {
                    blur: 0.7,
                    noise: 2.0,
                    gradient: 0.25,
                    vignette: 0.3,
                    supersample: 3,
                    ..RenderOptions::default()
                },
            )?),
            CameraKind::Files => Box::new(FileSource::new(
                &self.frames,
                self.frame_rate,
                self.loop_frames,
            )?),
            CameraKind::V4l => v4l_source(&self.video)?,
        };
        tracing::info!(
            camera = ?self.kind,
            size = ?(self.model.width, self.model.height),
            markers = self.map.markers().len(),
            "camera pipeline"
        );
        let render = self.kind == CameraKind::Render;
        let thread = CameraThread::spawn(source, self.detector, self.model, self.map.clone());
        Ok(CameraRobot::new(
            robot,
            thread,
            Scene::new(self.map),
            time_scale,
            render,
            render.then_some(truth),
        ))
    }
}

#[cfg(feature = "v4l")]
fn v4l_source(video: &(PathBuf, String, String)) -> anyhow::Result<Box<dyn FrameSource>> {
    let (w, h) = parse_size(&video.1)?;
    Ok(Box::new(crate::vision::source::V4lSource::open(
        &video.0, w, h, &video.2,
    )?))
}

#[cfg(not(feature = "v4l"))]
fn v4l_source(_video: &(PathBuf, String, String)) -> anyhow::Result<Box<dyn FrameSource>> {
    anyhow::bail!(
        "--camera v4l: this vehicle-bridge was built without the `v4l` feature \
         (cargo build -p vehicle-bridge --features v4l; needs libclang)"
    )
}

/// Parses `WxH`.
///
/// # Errors
/// When it is not two positive integers.
pub fn parse_size(s: &str) -> anyhow::Result<(u32, u32)> {
    let bad = || anyhow::anyhow!("size `{s}`: expected WIDTHxHEIGHT");
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let (w, h): (u32, u32) = (
        w.trim().parse().map_err(|_| bad())?,
        h.trim().parse().map_err(|_| bad())?,
    );
    if w == 0 || h == 0 {
        return Err(bad());
    }
    Ok((w, h))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_poses_and_flags() {
        assert_eq!(
            parse_pose("1, 2,0.5").unwrap(),
            State::at_rest(1.0, 2.0, 0.5)
        );
        assert!(parse_pose("1,2").is_err());
        assert!(parse_pose("1,2,NaN").is_err());
        let cli = Cli::parse_from([
            "vehicle-bridge",
            "--id",
            "r7",
            "--robot-udp",
            "127.0.0.1:9870",
            "--zenoh-connect",
            "tcp/127.0.0.1:7447",
            "--no-multicast-scouting",
        ]);
        assert!(cli.command.is_none());
        assert_eq!(cli.bridge.id, "r7");
        assert_eq!(cli.bridge.zenoh.zenoh_connect, vec!["tcp/127.0.0.1:7447"]);
        assert!(
            Cli::try_parse_from(["vehicle-bridge", "--sim", "--robot-udp", "1.2.3.4:5"]).is_err()
        );
        let cli = Cli::parse_from(["vehicle-bridge", "fake-robot", "--listen", "127.0.0.1:0"]);
        assert!(matches!(cli.command, Some(Tool::FakeRobot(_))));
        let cli = Cli::parse_from(["vehicle-bridge", "--sim", "--camera", "render"]);
        assert_eq!(cli.bridge.camera, Some(CameraKind::Render));
        let cli = Cli::parse_from([
            "vehicle-bridge",
            "detect",
            "--image",
            "f.png",
            "--camera-config",
            "c.yaml",
        ]);
        assert!(matches!(cli.command, Some(Tool::Detect(_))));
        assert!(Cli::try_parse_from(["vehicle-bridge", "--markers", "m.yaml"]).is_err());
        assert_eq!(parse_size("1920x1080").unwrap(), (1920, 1080));
        assert!(parse_size("1920").is_err());
    }
}
