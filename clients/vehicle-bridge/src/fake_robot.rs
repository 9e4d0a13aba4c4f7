//! A fake microcontroller: [`pursuit::sim::SimRobot`] behind the robot's UDP protocol,
//! in real time, so the bridge's real-robot path runs (and is tested) on loopback.
//!
//! It does what the firmware must do (`api/robot-udp.md`): accepts command datagrams
//! with a newer `seq` only, drives the wheels at their set-points, stops them when no
//! newer command arrives within the command's timeout, and sends telemetry (cumulative
//! encoder counts, IMU) at `telemetry_hz` to the address of the last valid command.
//! Optionally it also plays the overhead camera and marker detector: it renders the
//! pursuer's marker with [`pursuit::vehicle::camera::MarkerMap::render`] from the true
//! pose and sends detection datagrams to `camera_to` at the camera rate.

use crate::protocol::{
    CommandMsg, SeqTracker, TelemetryMsg, CMD_STOP, TEL_IMU_VALID, TEL_STOPPED, TEL_TIMED_OUT,
};
use pursuit::model::State;
use pursuit::sim::{SimParams, SimRobot, TruthState};
use pursuit::vehicle::camera::{CameraConfig, MarkerMap, MarkerRole};
use std::f64::consts::TAU;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::net::UdpSocket;

/// Settings of the fake microcontroller.
#[derive(Debug, Clone)]
pub struct FakeRobotConfig {
    /// UDP address to listen on for commands.
    pub bind: SocketAddr,
    /// The simulated robot.
    pub params: SimParams,
    /// Initial state.
    pub initial: State,
    /// Sensor noise seed.
    pub seed: u64,
    /// Telemetry rate, Hz (default 50).
    pub telemetry_hz: f64,
    /// Where to send simulated marker detections, with the camera and markers used to
    /// render them.
    pub camera: Option<(SocketAddr, CameraConfig)>,
    /// Side of the pursuer's marker, m (default 0.08).
    pub marker_side: f64,
}

impl FakeRobotConfig {
    /// A fake robot listening on `bind` with default parameters.
    pub fn new(bind: SocketAddr) -> Self {
        Self {
            bind,
            params: SimParams::default(),
            initial: State::default(),
            seed: 1,
            telemetry_hz: 50.0,
            camera: None,
            marker_side: 0.08,
        }
    }
}

/// A running fake microcontroller.
pub struct FakeRobot {
    addr: SocketAddr,
    camera_addr: Option<SocketAddr>,
    truth: Arc<Mutex<TruthState>>,
    commands: Arc<Mutex<u64>>,
    task: tokio::task::JoinHandle<()>,
}

impl FakeRobot {
    /// Binds and starts it on the current tokio runtime.
    ///
    /// # Errors
    /// When the socket cannot be bound or the camera configuration is invalid.
    pub async fn spawn(config: FakeRobotConfig) -> anyhow::Result<Self> {
        let sock = UdpSocket::bind(config.bind).await?;
        let addr = sock.local_addr()?;
        let map = match &config.camera {
            Some((_, c)) => {
                Some(MarkerMap::new(c).map_err(|e| anyhow::anyhow!("camera config: {e}"))?)
            }
            None => None,
        };
        let camera_sock = match &config.camera {
            Some(_) => Some(UdpSocket::bind(SocketAddr::new(config.bind.ip(), 0)).await?),
            None => None,
        };
        let camera_addr = match &camera_sock {
            Some(s) => Some(s.local_addr()?),
            None => None,
        };
        let sim = SimRobot::new(config.params, config.initial, config.seed);
        let truth = Arc::new(Mutex::new(sim.truth()));
        let commands = Arc::new(Mutex::new(0));
        let task = tokio::spawn(firmware(
            sock,
            sim,
            config,
            map,
            camera_sock,
            truth.clone(),
            commands.clone(),
        ));
        Ok(Self {
            addr,
            camera_addr,
            truth,
            commands,
            task,
        })
    }

    /// The address it listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The address its camera datagrams come from, when it plays the camera.
    pub fn camera_addr(&self) -> Option<SocketAddr> {
        self.camera_addr
    }

    /// The simulated robot's true state.
    pub fn truth(&self) -> TruthState {
        *self.truth.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Valid commands applied so far.
    pub fn commands_applied(&self) -> u64 {
        *self.commands.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Runs until the task ends (never, unless aborted).
    ///
    /// # Errors
    /// When the task panicked.
    pub async fn join(&mut self) -> anyhow::Result<()> {
        (&mut self.task)
            .await
            .map_err(|e| anyhow::anyhow!("fake robot: {e}"))
    }
}

impl Drop for FakeRobot {
    fn drop(&mut self) {
        self.task.abort();
    }
}

async fn firmware(
    sock: UdpSocket,
    mut sim: SimRobot,
    config: FakeRobotConfig,
    map: Option<MarkerMap>,
    camera_sock: Option<UdpSocket>,
    truth: Arc<Mutex<TruthState>>,
    commands: Arc<Mutex<u64>>,
) {
    let period = 1.0 / config.telemetry_hz.clamp(1.0, 1000.0);
    let mut tick = tokio::time::interval(Duration::from_secs_f64(period));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let start = tokio::time::Instant::now();
    let geometry = config.params.geometry;
    let ticks_per_rev = config.params.sensors.encoder.ticks_per_rev.max(1);
    let tick_angle = TAU / ticks_per_rev as f64;
    let camera_period = 1.0 / config.params.sensors.camera.rate_hz.max(0.1);
    let pursuer_marker = map
        .as_ref()
        .and_then(|m| m.role(MarkerRole::Pursuer))
        .map(|m| m.id);
    let mut seqs = SeqTracker::default();
    // This power-up's boot id (telemetry), so the host resynchronizes after a reboot.
    let boot = crate::udp_robot::session_nonce();
    let mut peer: Option<SocketAddr> = None;
    let mut setpoint = (0.0f64, 0.0f64);
    let mut last_cmd_at = f64::NEG_INFINITY;
    let mut timeout = 0.2;
    let mut stop_flag = false;
    let mut ack = 0u32;
    let mut tel_seq = 0u32;
    let mut wheel_angle = (0.0f64, 0.0f64);
    let mut last_enc_t = 0.0f64;
    let mut imu = None;
    let mut next_camera = 0.0f64;
    let mut buf = [0u8; 256];
    loop {
        tick.tick().await;
        let now = start.elapsed().as_secs_f64();
        // Commands that arrived since the last tick.
        loop {
            match sock.try_recv_from(&mut buf) {
                Ok((n, from)) => {
                    let Ok(cmd) = CommandMsg::decode(&buf[..n]) else {
                        continue;
                    };
                    // A new host session (the bridge restarted) starts the tracking over.
                    if !seqs.accept_in(cmd.session, cmd.seq) {
                        continue;
                    }
                    peer = Some(from);
                    ack = cmd.seq;
                    last_cmd_at = now;
                    timeout = cmd.timeout();
                    stop_flag = cmd.flags & CMD_STOP != 0;
                    setpoint = if stop_flag {
                        (0.0, 0.0)
                    } else {
                        (cmd.left as f64, cmd.right as f64)
                    };
                    *commands.lock().unwrap_or_else(|e| e.into_inner()) += 1;
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(_) => break,
            }
        }
        let timed_out = now - last_cmd_at > timeout;
        let (l, r) = if timed_out { (0.0, 0.0) } else { setpoint };
        let (v, w) = geometry.body_from_wheels(l, r);
        let frame = sim.step(v, w, now - sim.time());
        if let Some(wh) = frame.wheels {
            // The frame's speed is the tick difference over the encoder period:
            // integrating it back gives the counts.
            let dt = frame.t - last_enc_t;
            wheel_angle.0 += wh.left * dt;
            wheel_angle.1 += wh.right * dt;
            last_enc_t = frame.t;
        }
        if let Some(i) = frame.imu {
            imu = Some(i);
        }
        *truth.lock().unwrap_or_else(|e| e.into_inner()) = sim.truth();
        let Some(to) = peer else { continue };
        let mut flags = 0;
        if timed_out {
            flags |= TEL_TIMED_OUT;
        }
        if stop_flag {
            flags |= TEL_STOPPED;
        }
        let (ax, ay, wz) = match imu {
            Some(i) => {
                flags |= TEL_IMU_VALID;
                (i.ax as f32, i.ay as f32, i.wz as f32)
            }
            None => (0.0, 0.0, 0.0),
        };
        tel_seq = tel_seq.wrapping_add(1);
        let msg = TelemetryMsg {
            flags,
            seq: tel_seq,
            ack,
            t_us: (frame.t * 1e6) as u64,
            enc_left: (wheel_angle.0 / tick_angle).round() as i64 as i32,
            enc_right: (wheel_angle.1 / tick_angle).round() as i64 as i32,
            ax,
            ay,
            wz,
            ticks_per_rev,
            boot,
        };
        let _ = sock.send_to(&msg.encode(), to).await;
        // The overhead camera and its marker detector.
        if let (Some((dest, _)), Some(map), Some(cs), Some(id)) =
            (&config.camera, &map, &camera_sock, pursuer_marker)
        {
            if now >= next_camera {
                next_camera = now + camera_period;
                let s = sim.truth();
                if let Some(d) = map.render(id, s.x, s.y, s.theta, config.marker_side) {
                    let body = serde_json::json!({ "latency": 0.0, "markers": [d] });
                    let _ = cs.send_to(body.to_string().as_bytes(), dest).await;
                }
            }
        }
    }
}
