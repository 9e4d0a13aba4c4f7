//! The real robot as a [`pursuit::vehicle::Robot`]: wheels over UDP to its
//! microcontroller (`api/robot-udp.md`) and, optionally, the overhead camera's marker
//! detections arriving as JSON datagrams from an external detector.
//!
//! Sockets are non-blocking `std::net::UdpSocket`s drained at every `read`, so the
//! control loop never waits on the network.

use crate::protocol::{
    CommandMsg, SeqTracker, TelemetryMsg, WheelOdometry, CMD_STOP, TEL_IMU_VALID,
};
use pursuit::estimate::RobotGeometry;
use pursuit::vehicle::camera::{CameraConfig, CameraFrontEnd, MarkerDetection, MarkerMap};
use pursuit::vehicle::Robot;
use pursuit::wire::{Imu, Observation, Wheels};
use serde::Deserialize;
use std::net::{SocketAddr, UdpSocket};

/// Settings of [`UdpRobot`].
#[derive(Debug, Clone)]
pub struct UdpRobotConfig {
    /// The microcontroller's address.
    pub robot: SocketAddr,
    /// Local address for the robot link (default `0.0.0.0:0`).
    pub bind: SocketAddr,
    /// Wheel radius and track width, to turn `(v, ω)` into wheel speeds.
    pub geometry: RobotGeometry,
    /// Command timeout asked of the robot, ms.
    pub timeout_ms: u16,
    /// Where marker detections arrive, with the camera and marker registry.
    pub camera: Option<(SocketAddr, CameraConfig)>,
    /// The only sender accepted on the camera socket (`None`: any, with a warning).
    pub camera_source: Option<SocketAddr>,
}

/// One camera datagram: a frame of detections, or a single detection.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum CameraDatagram {
    /// `{"t"?, "latency"?, "markers": [...]}`.
    Frame {
        /// Capture time on the vehicle clock, s.
        #[serde(default)]
        t: Option<f64>,
        /// Seconds between capture and sending (used when `t` is absent).
        #[serde(default)]
        latency: Option<f64>,
        /// The markers seen.
        markers: Vec<MarkerDetection>,
    },
    /// One marker.
    Single(MarkerDetection),
}

/// Counters of the UDP link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct UdpStats {
    /// Commands sent.
    pub commands_sent: u64,
    /// Telemetry reports accepted.
    pub telemetry: u64,
    /// Datagrams rejected (bad CRC, length, old sequence number).
    pub rejected: u64,
    /// Camera datagrams used.
    pub camera_frames: u64,
    /// Camera datagrams that were not valid JSON detections, or came from another
    /// sender than the configured source.
    pub camera_rejected: u64,
    /// Robot reboots seen (a new boot id in its telemetry).
    pub robot_reboots: u64,
    /// Last command `seq` the robot acknowledged.
    pub acked: u32,
}

/// The robot behind UDP (see the module doc).
pub struct UdpRobot {
    sock: UdpSocket,
    robot: SocketAddr,
    geometry: RobotGeometry,
    timeout_ms: u16,
    seq: u32,
    session: u32,
    last_t: f64,
    tel_seqs: SeqTracker,
    odometry: WheelOdometry,
    camera: Option<(UdpSocket, CameraFrontEnd)>,
    camera_source: Option<SocketAddr>,
    stats: UdpStats,
}

impl UdpRobot {
    /// Binds the sockets.
    ///
    /// # Errors
    /// When a socket cannot be bound or the camera configuration is invalid.
    pub fn new(config: &UdpRobotConfig) -> anyhow::Result<Self> {
        let sock = UdpSocket::bind(config.bind)?;
        sock.set_nonblocking(true)?;
        let camera = match &config.camera {
            Some((addr, cfg)) => {
                let map = MarkerMap::new(cfg).map_err(|e| anyhow::anyhow!("camera config: {e}"))?;
                let s = UdpSocket::bind(addr)?;
                s.set_nonblocking(true)?;
                if config.camera_source.is_none() {
                    tracing::warn!(
                        "camera detections accepted from any sender (set --camera-udp-source)"
                    );
                }
                Some((s, CameraFrontEnd::new(map)))
            }
            None => None,
        };
        Ok(Self {
            sock,
            robot: config.robot,
            geometry: config.geometry,
            timeout_ms: config.timeout_ms,
            seq: 0,
            session: session_nonce(),
            last_t: 0.0,
            tel_seqs: SeqTracker::default(),
            odometry: WheelOdometry::default(),
            camera,
            camera_source: config.camera_source,
            stats: UdpStats::default(),
        })
    }

    /// The local address of the robot link.
    ///
    /// # Errors
    /// When the socket has none.
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.sock.local_addr()
    }

    /// The camera socket's address, if any.
    pub fn camera_addr(&self) -> Option<SocketAddr> {
        self.camera.as_ref().and_then(|(s, _)| s.local_addr().ok())
    }

    /// Link counters.
    pub fn stats(&self) -> UdpStats {
        self.stats
    }

    /// Sends a stop command (flag `stop`) right away.
    pub fn stop(&mut self) {
        self.send(0.0, 0.0, CMD_STOP);
    }

    fn send(&mut self, left: f64, right: f64, flags: u8) {
        self.seq = self.seq.wrapping_add(1);
        let msg = CommandMsg {
            flags,
            seq: self.seq,
            t: self.last_t,
            left: left as f32,
            right: right as f32,
            timeout_ms: self.timeout_ms,
            session: self.session,
        };
        match self.sock.send_to(&msg.encode(), self.robot) {
            Ok(_) => self.stats.commands_sent += 1,
            Err(e) => tracing::debug!("sending a wheel command: {e}"),
        }
    }
}

impl Robot for UdpRobot {
    fn command(&mut self, v: f64, omega: f64) {
        if !(v.is_finite() && omega.is_finite()) {
            self.stop();
            return;
        }
        let (l, r) = self.geometry.wheels_from_body(v, omega);
        self.send(l, r, 0);
    }

    fn read(&mut self, t: f64) -> Observation {
        self.last_t = t;
        let mut obs = Observation {
            t,
            ..Observation::default()
        };
        let mut buf = [0u8; 512];
        loop {
            match self.sock.recv_from(&mut buf) {
                Ok((n, from)) => {
                    if from != self.robot {
                        self.stats.rejected += 1;
                        continue;
                    }
                    let Ok(m) = TelemetryMsg::decode(&buf[..n]) else {
                        self.stats.rejected += 1;
                        continue;
                    };
                    if self.tel_seqs.is_new_session(m.boot) {
                        // The robot rebooted: its counters, encoders and clock start
                        // over; so does the tracking of them.
                        tracing::warn!(boot = m.boot, "the robot rebooted: resynchronizing");
                        self.stats.robot_reboots += 1;
                        self.odometry = WheelOdometry::default();
                    }
                    if !self.tel_seqs.accept_in(m.boot, m.seq) {
                        self.stats.rejected += 1;
                        continue;
                    }
                    self.stats.telemetry += 1;
                    self.stats.acked = m.ack;
                    if let Some((l, r)) = self.odometry.update(&m) {
                        obs.wheels = Some(Wheels { left: l, right: r });
                    }
                    if m.flags & TEL_IMU_VALID != 0 {
                        obs.imu = Some(Imu {
                            ax: m.ax as f64,
                            ay: m.ay as f64,
                            wz: m.wz as f64,
                        });
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) => {
                    tracing::debug!("robot link: {e}");
                    break;
                }
            }
        }
        if let Some((sock, front)) = self.camera.as_mut() {
            let mut buf = [0u8; 65_536];
            loop {
                match sock.recv_from(&mut buf) {
                    Ok((_, from)) if self.camera_source.is_some_and(|s| s != from) => {
                        self.stats.camera_rejected += 1;
                    }
                    Ok((n, _)) => match serde_json::from_slice::<CameraDatagram>(&buf[..n]) {
                        Ok(CameraDatagram::Frame {
                            t: tc,
                            latency,
                            markers,
                        }) => {
                            let capture = tc.unwrap_or(t - latency.unwrap_or(0.0).max(0.0));
                            front.apply(capture.min(t), &markers, &mut obs);
                            self.stats.camera_frames += 1;
                        }
                        Ok(CameraDatagram::Single(d)) => {
                            front.apply(t, std::slice::from_ref(&d), &mut obs);
                            self.stats.camera_frames += 1;
                        }
                        Err(_) => self.stats.camera_rejected += 1,
                    },
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                    Err(e) => {
                        tracing::debug!("camera link: {e}");
                        break;
                    }
                }
            }
        }
        obs
    }
}

/// A session nonce for this bridge run: random (std's per-process hasher keys, mixed
/// with the clock), never 0.
pub fn session_nonce() -> u32 {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos()),
    );
    h.write_u32(std::process::id());
    (h.finish() as u32).max(1)
}
