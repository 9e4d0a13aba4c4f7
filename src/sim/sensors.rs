//! Sensor models of the simulated robot and what they report.
//!
//! - **Encoders** (per wheel, quadrature): the wheel angle is counted in ticks of
//!   `2π/ticks_per_rev`; every `1/rate_hz` seconds the wheel speed is reported as the
//!   tick difference over the elapsed time (rad/s), so it is quantised and averaged over
//!   the sample period. Unquantised (ideal) encoders report the exact instantaneous
//!   wheel speeds.
//! - **IMU**: body-frame specific force `(a_x, a_y)` (m/s²) and yaw rate `w_z` (rad/s),
//!   each with white noise plus a bias that starts random and drifts as a random walk.
//! - **Camera** (overhead, marker): pose fixes `(x, y, θ)` with white noise, at a lower
//!   rate, delivered `latency_s` after capture (the reading carries its capture time),
//!   occasionally dropped, optionally replaced by an outlier (marker misdetection).
//!
//! Sensors are sampled at the end of a simulation step once they are due, so with a
//! step shorter than their period they run at their own rate.

use crate::model::wrap_angle;
use crate::wire::{self, Observation};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Wheel encoders.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EncoderParams {
    /// Ticks per wheel revolution (quadrature counts), default 1440.
    pub ticks_per_rev: u32,
    /// Sample rate, Hz (default 50).
    pub rate_hz: f64,
    /// Quantise to ticks (false: exact instantaneous wheel speeds, for noise-free runs).
    pub quantised: bool,
}

impl Default for EncoderParams {
    fn default() -> Self {
        Self {
            ticks_per_rev: 1440,
            rate_hz: 50.0,
            quantised: true,
        }
    }
}

/// Inertial measurement unit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ImuParams {
    /// Sample rate, Hz (default 100).
    pub rate_hz: f64,
    /// Gyro white noise per sample, rad/s.
    pub gyro_noise_std: f64,
    /// Standard deviation of the initial gyro bias, rad/s.
    pub gyro_bias_std: f64,
    /// Gyro bias random walk, rad/s/√s.
    pub gyro_bias_walk: f64,
    /// Accelerometer white noise per sample, m/s².
    pub accel_noise_std: f64,
    /// Standard deviation of the initial accelerometer bias, m/s².
    pub accel_bias_std: f64,
    /// Accelerometer bias random walk, m/s²/√s.
    pub accel_bias_walk: f64,
}

impl Default for ImuParams {
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            gyro_noise_std: 0.005,
            gyro_bias_std: 0.02,
            gyro_bias_walk: 0.002,
            accel_noise_std: 0.05,
            accel_bias_std: 0.01,
            accel_bias_walk: 0.002,
        }
    }
}

/// Overhead camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CameraParams {
    /// Frame rate, Hz (default 10).
    pub rate_hz: f64,
    /// Delay from capture to delivery, s (default 0.05).
    pub latency_s: f64,
    /// Position noise, m.
    pub position_std: f64,
    /// Heading noise, rad.
    pub heading_std: f64,
    /// Probability a frame is lost.
    pub dropout_probability: f64,
    /// Probability a delivered fix is an outlier.
    pub outlier_probability: f64,
    /// Size of an outlier's position jump, m.
    pub outlier_jump: f64,
}

impl Default for CameraParams {
    fn default() -> Self {
        Self {
            rate_hz: 10.0,
            latency_s: 0.05,
            position_std: 0.005,
            heading_std: 0.01,
            dropout_probability: 0.05,
            outlier_probability: 0.0,
            outlier_jump: 0.5,
        }
    }
}

/// All sensors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct SensorParams {
    pub encoder: EncoderParams,
    pub imu: ImuParams,
    pub camera: CameraParams,
}

impl SensorParams {
    /// Noise-free sensors: exact wheel speeds, no IMU noise or bias, camera without
    /// noise, latency or dropouts (same rates).
    pub fn ideal() -> Self {
        Self {
            encoder: EncoderParams {
                quantised: false,
                ..EncoderParams::default()
            },
            imu: ImuParams {
                gyro_noise_std: 0.0,
                gyro_bias_std: 0.0,
                gyro_bias_walk: 0.0,
                accel_noise_std: 0.0,
                accel_bias_std: 0.0,
                accel_bias_walk: 0.0,
                ..ImuParams::default()
            },
            camera: CameraParams {
                latency_s: 0.0,
                position_std: 0.0,
                heading_std: 0.0,
                dropout_probability: 0.0,
                outlier_probability: 0.0,
                ..CameraParams::default()
            },
        }
    }

    /// Checks rates are positive, noise levels non-negative, probabilities in [0, 1].
    ///
    /// # Errors
    /// [`crate::ValidationError`] naming e.g. `camera.rate_hz`.
    pub fn validate(&self) -> Result<(), crate::ValidationError> {
        use crate::error::{in_range, non_negative, positive};
        let e = &self.encoder;
        positive("encoder.rate_hz", e.rate_hz)?;
        if e.quantised && e.ticks_per_rev == 0 {
            return Err(crate::ValidationError::new(
                "encoder.ticks_per_rev",
                "must be > 0 when quantised",
            ));
        }
        let i = &self.imu;
        positive("imu.rate_hz", i.rate_hz)?;
        for (f, v) in [
            ("imu.gyro_noise_std", i.gyro_noise_std),
            ("imu.gyro_bias_std", i.gyro_bias_std),
            ("imu.gyro_bias_walk", i.gyro_bias_walk),
            ("imu.accel_noise_std", i.accel_noise_std),
            ("imu.accel_bias_std", i.accel_bias_std),
            ("imu.accel_bias_walk", i.accel_bias_walk),
        ] {
            non_negative(f, v)?;
        }
        let c = &self.camera;
        positive("camera.rate_hz", c.rate_hz)?;
        non_negative("camera.latency_s", c.latency_s)?;
        non_negative("camera.position_std", c.position_std)?;
        non_negative("camera.heading_std", c.heading_std)?;
        in_range(
            "camera.dropout_probability",
            c.dropout_probability,
            0.0,
            1.0,
        )?;
        in_range(
            "camera.outlier_probability",
            c.outlier_probability,
            0.0,
            1.0,
        )?;
        non_negative("camera.outlier_jump", c.outlier_jump)?;
        Ok(())
    }
}

/// Wheel angular speeds from the encoders, rad/s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WheelReading {
    pub left: f64,
    pub right: f64,
}

/// IMU reading: body-frame specific force (m/s²) and yaw rate (rad/s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ImuReading {
    pub ax: f64,
    pub ay: f64,
    pub wz: f64,
}

/// A camera fix and its capture time (s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseReading {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub t_capture: f64,
}

/// What the sensors report at the end of one simulation step (time `t`, s).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct SensorFrame {
    pub t: f64,
    pub wheels: Option<WheelReading>,
    pub imu: Option<ImuReading>,
    pub pose: Option<PoseReading>,
}

impl SensorFrame {
    /// Whether any sensor reported.
    pub fn is_empty(&self) -> bool {
        self.wheels.is_none() && self.imu.is_none() && self.pose.is_none()
    }

    /// The contract's `Observation`: `t`, `wheels` (rad/s), `imu`, and `pose` with
    /// `pose.t` = capture time.
    pub fn to_observation(&self) -> Observation {
        Observation {
            t: self.t,
            wheels: self.wheels.map(|w| wire::Wheels {
                left: w.left,
                right: w.right,
            }),
            imu: self.imu.map(|i| wire::Imu {
                ax: i.ax,
                ay: i.ay,
                wz: i.wz,
            }),
            pose: self.pose.map(|p| wire::PoseFix {
                x: p.x,
                y: p.y,
                theta: p.theta,
                t: Some(p.t_capture),
            }),
            ..Observation::default()
        }
    }
}

/// What the sensors see of a robot body at one instant (the robot model computes it,
/// the [`SensorSuite`] turns it into readings).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BodySample {
    /// Time, s.
    pub t: f64,
    /// Pose of the camera marker / reference point (m, m, rad).
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    /// Accumulated wheel angles `(left, right)`, rad.
    pub wheel_angle: (f64, f64),
    /// Wheel angular speeds `(left, right)`, rad/s.
    pub wheel_speed: (f64, f64),
    /// True body-frame specific force at the IMU `(forward, left)`, m/s².
    pub specific_force: (f64, f64),
    /// True yaw rate, rad/s.
    pub yaw_rate: f64,
}

#[derive(Debug, Clone, Copy)]
struct PendingFix {
    deliver_at: f64,
    reading: PoseReading,
}

/// The sensors of a simulated robot with their state: the seeded random stream, the IMU
/// biases (random walks), the sample schedules and the camera fixes in flight. Shared by
/// every robot model of [`crate::sim`], so each reports exactly the same kind of data.
#[derive(Debug, Clone)]
pub struct SensorSuite {
    params: SensorParams,
    rng: ChaCha8Rng,
    gyro_bias: f64,
    accel_bias: (f64, f64),
    next_encoder: f64,
    last_encoder: (f64, f64, f64),
    next_imu: f64,
    next_camera: f64,
    pending: VecDeque<PendingFix>,
}

impl SensorSuite {
    /// Sensors with `params`, their random stream seeded by `seed` (the initial IMU
    /// biases are drawn first).
    pub fn new(params: SensorParams, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let imu = params.imu;
        let gyro_bias = imu.gyro_bias_std * rng.sample::<f64, _>(StandardNormal);
        let accel_bias = (
            imu.accel_bias_std * rng.sample::<f64, _>(StandardNormal),
            imu.accel_bias_std * rng.sample::<f64, _>(StandardNormal),
        );
        Self {
            params,
            rng,
            gyro_bias,
            accel_bias,
            next_encoder: 0.0,
            last_encoder: (0.0, 0.0, 0.0),
            next_imu: 0.0,
            next_camera: 0.0,
            pending: VecDeque::new(),
        }
    }

    /// The parameters.
    pub fn params(&self) -> &SensorParams {
        &self.params
    }

    /// The current gyro bias, rad/s.
    pub fn gyro_bias(&self) -> f64 {
        self.gyro_bias
    }

    fn normal(&mut self) -> f64 {
        self.rng.sample::<f64, _>(StandardNormal)
    }

    /// Lets the IMU biases walk for `dt` seconds.
    pub fn drift(&mut self, dt: f64) {
        let imu = self.params.imu;
        let sq = dt.max(0.0).sqrt();
        self.gyro_bias += imu.gyro_bias_walk * sq * self.normal();
        self.accel_bias.0 += imu.accel_bias_walk * sq * self.normal();
        self.accel_bias.1 += imu.accel_bias_walk * sq * self.normal();
    }

    /// The readings due at `body.t` (see the module docs).
    pub fn sample(&mut self, body: &BodySample) -> SensorFrame {
        let eps = 1e-9;
        let t = body.t;
        let sensors = self.params;
        let mut frame = SensorFrame {
            t,
            ..SensorFrame::default()
        };
        // encoders
        if t + eps >= self.next_encoder {
            let (t0, pl0, pr0) = self.last_encoder;
            let (al, ar) = body.wheel_angle;
            let (pl, pr) = if sensors.encoder.quantised {
                let tick = std::f64::consts::TAU / sensors.encoder.ticks_per_rev as f64;
                ((al / tick).floor() * tick, (ar / tick).floor() * tick)
            } else {
                (al, ar)
            };
            if !sensors.encoder.quantised {
                frame.wheels = Some(WheelReading {
                    left: body.wheel_speed.0,
                    right: body.wheel_speed.1,
                });
            } else if t > t0 + eps {
                frame.wheels = Some(WheelReading {
                    left: (pl - pl0) / (t - t0),
                    right: (pr - pr0) / (t - t0),
                });
            }
            self.last_encoder = (t, pl, pr);
            self.next_encoder = advance(self.next_encoder, 1.0 / sensors.encoder.rate_hz, t);
        }
        // IMU
        if t + eps >= self.next_imu {
            let (ax, ay) = body.specific_force;
            let imu = sensors.imu;
            let n = (self.normal(), self.normal(), self.normal());
            frame.imu = Some(ImuReading {
                ax: ax + self.accel_bias.0 + imu.accel_noise_std * n.0,
                ay: ay + self.accel_bias.1 + imu.accel_noise_std * n.1,
                wz: body.yaw_rate + self.gyro_bias + imu.gyro_noise_std * n.2,
            });
            self.next_imu = advance(self.next_imu, 1.0 / imu.rate_hz, t);
        }
        // camera: capture, then deliver what is due
        let cam = sensors.camera;
        if t + eps >= self.next_camera {
            self.next_camera = advance(self.next_camera, 1.0 / cam.rate_hz, t);
            let dropped = self.rng.random::<f64>() < cam.dropout_probability;
            let outlier = self.rng.random::<f64>() < cam.outlier_probability;
            let n = (self.normal(), self.normal(), self.normal());
            if !dropped {
                let mut reading = PoseReading {
                    x: body.x + cam.position_std * n.0,
                    y: body.y + cam.position_std * n.1,
                    theta: wrap_angle(body.theta + cam.heading_std * n.2),
                    t_capture: t,
                };
                if outlier {
                    let dir = std::f64::consts::TAU * self.rng.random::<f64>();
                    reading.x += cam.outlier_jump * dir.cos();
                    reading.y += cam.outlier_jump * dir.sin();
                }
                self.pending.push_back(PendingFix {
                    deliver_at: t + cam.latency_s,
                    reading,
                });
            }
        }
        while let Some(p) = self.pending.front() {
            if p.deliver_at <= t + eps {
                frame.pose = Some(p.reading);
                self.pending.pop_front();
            } else {
                break;
            }
        }
        frame
    }
}

/// The next sample time after `t` on the grid `next + k·period`.
fn advance(next: f64, period: f64, t: f64) -> f64 {
    let mut n = next + period;
    if n <= t {
        n += ((t - n) / period).floor() * period + period;
    }
    n
}
