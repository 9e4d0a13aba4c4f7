//! The observer-update API of the contract: [`VehicleObserver`] takes
//! `wire::Observation`s and answers `wire::Estimate`s (with `slip_ratio`, `slip_angle`
//! and the 7×7 covariance of `[x, y, θ, v, ω, s, β]`). The service keeps one per vehicle.
//!
//! **Sensors fused.** `wheels` (angular speeds, rad/s), `odometry` (`v`, `ω`), `imu`
//! (`ax`, `ay`, `wz`; the gyro bias is estimated) and `pose` (camera fix, whose own `t`
//! is its capture time). `target` and `obstacles` are ignored here.
//!
//! **Validation first.** Every number must be finite and within
//! [`ObservationLimits`]; `pose.t` may not be later than `t`; the time of wheel / IMU /
//! odometry data may not go backwards. Any violation is a [`ValidationError`] naming the
//! field (`imu.wz`, `pose.x`, `t`, ...) and leaves the observer exactly as it was.
//!
//! **Delayed and out-of-order camera fixes.** The observer keeps a short history (the
//! last `history_s` seconds) of its posteriors and of the measurements it applied. A fix
//! whose capture time lies before the newest processed time is applied *at its capture
//! time* on the posterior stored there, and every later measurement is re-applied on
//! top (a fixed-lag re-filtering). Fixes older than the history are dropped and counted.
//!
//! **Outliers.** A camera fix whose normalised innovation squared exceeds the
//! chi-square quantile of `gate_probability` (3 degrees of freedom) is rejected and
//! counted; after `gate_reset_after` consecutive rejections the next fix re-localises
//! the filter (the track was lost, not the camera).
//!
//! **Initialisation.** [`VehicleObserver::new`] starts unlocalised: wheel and IMU data
//! are still filtered (speed, turn rate, slip, gyro bias) with an uninformative pose
//! (position σ = 1 km, heading σ = π) until the first camera fix sets the pose directly.
//! [`VehicleObserver::with_initial`] starts localised. A gap longer than `max_gap_s`
//! between observations un-localises the filter again.
//!
//! **Safety.** The slip states are kept within `|s| ≤ 0.95`, `|β| ≤ 1.5 rad`; an update
//! or prediction that would make the mean or covariance non-finite is not applied.
//!
//! **Observability.** Without camera fixes the position and heading are only
//! dead-reckoned and their covariance grows; [`VehicleObserver::diagnostics`] reports
//! the standard deviations, the time since the last accepted fix and the gate counts.

pub use super::ekf::SlipEstimation;
use super::ekf::{self, chi_square_quantile, idx, Cov, Ekf, ProcessModel, StateVec, UpdateOutcome};
use super::slip::SlipModel;
use super::RobotGeometry;
use crate::error::{finite, in_range, positive, ValidationError};
use crate::model::{wrap_angle, State};
use crate::wire::{Estimate, Observation};
use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Measurement noise (standard deviations) the filter assumes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct NoiseConfig {
    /// Wheel angular speed, rad/s (default 0.08: 1440-tick encoders at 50 Hz).
    pub wheel_speed: f64,
    /// Odometry speed, m/s.
    pub odometry_v: f64,
    /// Odometry turn rate, rad/s.
    pub odometry_omega: f64,
    /// Accelerometer, m/s² (default 0.3: includes its unmodelled bias and the body's
    /// vibration — motor speed loops and tyre forces shake a real chassis: the dynamic
    /// robot's ideal accelerometer reads 0.076 m/s² RMS, peaks 0.73, while cruising).
    pub accel: f64,
    /// Gyro, rad/s.
    pub gyro: f64,
    /// Camera position, m.
    pub pose_position: f64,
    /// Camera heading, rad.
    pub pose_heading: f64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            wheel_speed: 0.08,
            odometry_v: 0.01,
            odometry_omega: 0.05,
            accel: 0.3,
            gyro: 0.01,
            pose_position: 0.01,
            pose_heading: 0.02,
        }
    }
}

impl NoiseConfig {
    /// Checks every level is finite and positive.
    ///
    /// # Errors
    /// [`ValidationError`] naming the level.
    pub fn validate(&self) -> Result<(), ValidationError> {
        positive("wheel_speed", self.wheel_speed)?;
        positive("odometry_v", self.odometry_v)?;
        positive("odometry_omega", self.odometry_omega)?;
        positive("accel", self.accel)?;
        positive("gyro", self.gyro)?;
        positive("pose_position", self.pose_position)?;
        positive("pose_heading", self.pose_heading)?;
        Ok(())
    }

    /// Every level multiplied by `k`.
    pub fn scaled(&self, k: f64) -> Self {
        Self {
            wheel_speed: self.wheel_speed * k,
            odometry_v: self.odometry_v * k,
            odometry_omega: self.odometry_omega * k,
            accel: self.accel * k,
            gyro: self.gyro * k,
            pose_position: self.pose_position * k,
            pose_heading: self.pose_heading * k,
        }
    }
}

/// Process noise: spectral densities of the white noise driving each state
/// (variance growth per second, in the state's unit squared per second).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ProcessNoise {
    /// Position, m²/s.
    pub position: f64,
    /// Heading, rad²/s.
    pub heading: f64,
    /// Speed, (m/s)²/s.
    pub speed: f64,
    /// Turn rate, (rad/s)²/s.
    pub turn_rate: f64,
    /// Slip ratio, 1/s.
    pub slip_ratio: f64,
    /// Slip angle, rad²/s.
    pub slip_angle: f64,
    /// Wheel acceleration (jerk), (m/s²)²/s.
    pub accel: f64,
    /// Gyro bias drift, (rad/s)²/s.
    pub gyro_bias: f64,
    /// Yaw slip `e` (only with `adaptive` slip estimation; default 4e-3, the slip
    /// ratio's), 1/s.
    pub yaw_slip: f64,
    /// Slip ratio rate `ṡ` (only with `adaptive` slip estimation; the default 0 keeps `ṡ`
    /// pinned at zero, `s` a plain random walk: on the dynamic robot the rate state did
    /// not lower the position error, see the README's observer diagnosis), 1/s³.
    pub slip_ratio_rate: f64,
    /// Correlation time `τ_ṡ` of the slip ratio rate, s (default 0.3).
    pub slip_rate_correlation_s: f64,
    /// Traction compliance `k_s` (only `adaptive`: the slip ratio is `s + k_s·a`, `a`
    /// the wheel acceleration; the default 0 pins `k_s` at zero: on the dynamic robot it
    /// did not lower the position error), (s²/m)²/s.
    pub traction_compliance: f64,
    /// Cornering compliance `k_β` (only `adaptive`: the slip angle is `β + k_β·a_y`,
    /// `a_y` the lateral acceleration; the default 0 pins `k_β` at zero: 1e-4 lowered the position error on the dynamic
    /// robot by 3–4 %, but with the slip feed-forward in the loop at `a = 4` the
    /// tracking diverged, see the README's observer diagnosis), (rad·s²/m)²/s.
    pub cornering_compliance: f64,
    /// Ground velocity `(u, w)` (only `inertial`: what the integrated accelerometer
    /// misses, its white noise and the body's vibration), (m/s)²/s.
    pub ground_velocity: f64,
    /// Accelerometer bias drift (only `inertial`), (m/s²)²/s.
    pub accel_bias: f64,
}

impl Default for ProcessNoise {
    fn default() -> Self {
        Self {
            position: 1e-5,
            heading: 1e-5,
            speed: 1e-3,
            turn_rate: 4.0,
            slip_ratio: 4e-3,
            slip_angle: 4e-3,
            accel: 25.0,
            gyro_bias: 1e-5,
            yaw_slip: 4e-3,
            slip_ratio_rate: 0.0,
            slip_rate_correlation_s: 0.3,
            traction_compliance: 0.0,
            cornering_compliance: 0.0,
            ground_velocity: 1e-4,
            accel_bias: 4e-6,
        }
    }
}

impl ProcessNoise {
    /// Checks every density is finite and `>= 0`.
    ///
    /// # Errors
    /// [`ValidationError`] naming the density.
    pub fn validate(&self) -> Result<(), ValidationError> {
        use crate::error::non_negative;
        non_negative("position", self.position)?;
        non_negative("heading", self.heading)?;
        non_negative("speed", self.speed)?;
        non_negative("turn_rate", self.turn_rate)?;
        non_negative("slip_ratio", self.slip_ratio)?;
        non_negative("slip_angle", self.slip_angle)?;
        non_negative("accel", self.accel)?;
        non_negative("gyro_bias", self.gyro_bias)?;
        non_negative("yaw_slip", self.yaw_slip)?;
        non_negative("slip_ratio_rate", self.slip_ratio_rate)?;
        non_negative("traction_compliance", self.traction_compliance)?;
        non_negative("cornering_compliance", self.cornering_compliance)?;
        non_negative("ground_velocity", self.ground_velocity)?;
        non_negative("accel_bias", self.accel_bias)?;
        crate::error::in_range(
            "slip_rate_correlation_s",
            self.slip_rate_correlation_s,
            1e-3,
            100.0,
        )?;
        Ok(())
    }
}

/// Initial standard deviations of a localised start ([`VehicleObserver::with_initial`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct InitialUncertainty {
    pub position: f64,
    pub heading: f64,
    pub speed: f64,
    pub turn_rate: f64,
    pub slip_ratio: f64,
    pub slip_angle: f64,
    pub accel: f64,
    pub gyro_bias: f64,
    pub yaw_slip: f64,
    /// Slip ratio rate, 1/s.
    pub slip_rate: f64,
    /// Traction compliance, s²/m.
    pub traction_compliance: f64,
    /// Cornering compliance, rad·s²/m.
    pub cornering_compliance: f64,
    /// Accelerometer bias (`inertial`), m/s².
    pub accel_bias: f64,
}

impl Default for InitialUncertainty {
    fn default() -> Self {
        Self {
            position: 0.3,
            heading: 0.3,
            speed: 0.3,
            turn_rate: 0.5,
            slip_ratio: 0.1,
            slip_angle: 0.1,
            accel: 1.0,
            gyro_bias: 0.05,
            yaw_slip: 0.05,
            slip_rate: 0.1,
            traction_compliance: 0.02,
            cornering_compliance: 0.03,
            accel_bias: 0.05,
        }
    }
}

/// Plausible ranges of observed values; anything outside is rejected as invalid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ObservationLimits {
    /// |t|, s.
    pub max_time: f64,
    /// |wheel angular speed|, rad/s.
    pub max_wheel_speed: f64,
    /// |odometry v|, m/s.
    pub max_speed: f64,
    /// |odometry ω|, |imu wz|, rad/s.
    pub max_turn_rate: f64,
    /// |imu ax|, |imu ay|, m/s².
    pub max_acceleration: f64,
    /// |pose x|, |pose y|, m.
    pub max_position: f64,
    /// |pose θ|, rad.
    pub max_heading: f64,
}

impl Default for ObservationLimits {
    fn default() -> Self {
        Self {
            max_time: 1e9,
            max_wheel_speed: 1000.0,
            max_speed: 50.0,
            max_turn_rate: 50.0,
            max_acceleration: 160.0,
            max_position: 1e6,
            max_heading: 100.0,
        }
    }
}

/// Innovation-based adaptive process noise (`adaptive` slip estimation): after each
/// camera fix the normalised innovation squared per degree of freedom, `NIS/3` (capped
/// at the gate), enters an exponentially weighted mean `n̄ ← n̄ + γ (NIS/3 − n̄)`; the
/// slip states' process noise is multiplied by `clamp(n̄, 1, max_scale)^exponent`. A
/// filter whose innovations are as large as it expects (`n̄ ≈ 1`) keeps the configured
/// noise; one whose fixes keep surprising it (slip changed) opens up its slip states.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AdaptationConfig {
    /// Weight `γ` of the newest fix, in (0, 1] (default 0.3).
    pub forgetting: f64,
    /// Exponent on the mean (default 2).
    pub exponent: f64,
    /// Largest factor on the slip process noise (default 400).
    pub max_scale: f64,
    /// CUSUM threshold of the change detector on the camera innovations, in
    /// innovation standard deviations (the default 0 turns it off: on the dynamic robot
    /// thresholds 2–5 did not lower the error or the slip-following time).
    pub change_threshold: f64,
    /// CUSUM drift (allowance per fix), in innovation standard deviations.
    pub change_drift: f64,
    /// Standard deviation added to the slip state of a detected change.
    pub change_slip_std: f64,
}

impl Default for AdaptationConfig {
    fn default() -> Self {
        Self {
            forgetting: 0.3,
            exponent: 2.0,
            max_scale: 400.0,
            change_threshold: 0.0,
            change_drift: 0.5,
            change_slip_std: 0.03,
        }
    }
}

impl AdaptationConfig {
    /// Checks the settings.
    ///
    /// # Errors
    /// [`ValidationError`] naming `forgetting`, `exponent` or `max_scale`.
    pub fn validate(&self) -> Result<(), ValidationError> {
        in_range("forgetting", self.forgetting, 1e-3, 1.0)?;
        in_range("exponent", self.exponent, 0.0, 4.0)?;
        in_range("max_scale", self.max_scale, 1.0, 1e6)?;
        in_range("change_threshold", self.change_threshold, 0.0, 1e3)?;
        in_range("change_drift", self.change_drift, 0.0, 1e3)?;
        in_range("change_slip_std", self.change_slip_std, 0.0, 1.0)?;
        Ok(())
    }

    /// The noise factor for the mean NIS per degree of freedom `nis_average`.
    pub fn scale(&self, nis_average: f64) -> f64 {
        let base = nis_average.clamp(1.0, self.max_scale);
        base.powf(self.exponent).min(self.max_scale)
    }
}

/// Configuration of a [`VehicleObserver`] (serde, all fields optional with defaults, so
/// a vehicle's configuration can carry it).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ObserverConfig {
    pub geometry: RobotGeometry,
    /// `model` (default), `random-walk`, `off`, `adaptive` or `inertial` (see
    /// [`SlipEstimation`]; [`ObserverConfig::inertial`] for that mode's settings).
    pub slip_estimation: SlipEstimation,
    /// The slip propagation model the filter predicts with.
    pub slip: SlipModel,
    pub noise: NoiseConfig,
    pub process: ProcessNoise,
    pub initial: InitialUncertainty,
    /// Probability mass inside the camera-fix gate (default 0.999).
    pub gate_probability: f64,
    /// Consecutive gated fixes after which the next one re-localises (default 5).
    pub gate_reset_after: u32,
    /// Probability mass inside the gates on wheel, odometry and IMU readings (default
    /// 0.9999); after `gate_reset_after` consecutive rejections of one sensor its next
    /// reading is taken ungated (the filter, not the sensor, is off).
    pub sensor_gate_probability: f64,
    /// Innovation-based adaptation of the slip process noise (`adaptive` mode).
    pub adaptation: AdaptationConfig,
    /// What wheel and odometry readings are (`instantaneous`, the default, or
    /// `interval-mean`: modelling the encoders' averaging raised the position error on
    /// the dynamic robot, see the README's observer diagnosis).
    pub speed_readings: SpeedReadings,
    /// Length of the history kept for delayed fixes, s (default 0.5).
    pub history_s: f64,
    /// Longest gap between observations before the track is considered lost, s
    /// (default 2, at most 60).
    pub max_gap_s: f64,
    /// Longest RK4 sub-step of the prediction, s (default 0.02).
    pub max_substep: f64,
    pub limits: ObservationLimits,
}

impl Default for ObserverConfig {
    fn default() -> Self {
        Self {
            geometry: RobotGeometry::default(),
            slip_estimation: SlipEstimation::Model,
            slip: SlipModel::default(),
            noise: NoiseConfig::default(),
            process: ProcessNoise::default(),
            initial: InitialUncertainty::default(),
            gate_probability: 0.999,
            gate_reset_after: 5,
            sensor_gate_probability: 0.9999,
            adaptation: AdaptationConfig::default(),
            speed_readings: SpeedReadings::Instantaneous,
            history_s: 0.5,
            max_gap_s: 2.0,
            max_substep: 0.02,
            limits: ObservationLimits::default(),
        }
    }
}

impl ObserverConfig {
    /// The `inertial` mode with the settings it was measured with (the observer study
    /// and `tests/estimation_diagnosis.rs`, dynamic robot, three study cases and nine
    /// random drives): the wheels' speed noise 0.2 rad/s (they read the slipping wheel,
    /// not the ground: the accelerometer carries the fast changes), the slip ratio's
    /// random walk 1e-3 /s (the wheels then pin the ground speed between slip changes)
    /// and the yaw slip's 1 /s (a skidding turn's wheel turn rate says little about the
    /// yaw rate, and must not pull the gyro bias). The rest as [`Default`]. See
    /// [`SlipEstimation::Inertial`] for where it fails (a closed loop launching at full
    /// command on a slippery floor).
    pub fn inertial() -> Self {
        let d = Self::default();
        Self {
            slip_estimation: SlipEstimation::Inertial,
            noise: NoiseConfig {
                wheel_speed: 0.2,
                ..d.noise
            },
            process: ProcessNoise {
                slip_ratio: 1e-3,
                yaw_slip: 1.0,
                ..d.process
            },
            ..d
        }
    }

    /// Checks the configuration.
    ///
    /// # Errors
    /// [`ValidationError`] naming the field, e.g. `geometry.wheel_radius`,
    /// `noise.gyro`, `gate_probability`.
    pub fn validate(&self) -> Result<(), ValidationError> {
        self.geometry.validate().map_err(|e| e.within("geometry"))?;
        self.slip.validate().map_err(|e| e.within("slip"))?;
        self.noise.validate().map_err(|e| e.within("noise"))?;
        self.process.validate().map_err(|e| e.within("process"))?;
        let i = &self.initial;
        for (f, v) in [
            ("initial.position", i.position),
            ("initial.heading", i.heading),
            ("initial.speed", i.speed),
            ("initial.turn_rate", i.turn_rate),
            ("initial.slip_ratio", i.slip_ratio),
            ("initial.slip_angle", i.slip_angle),
            ("initial.accel", i.accel),
            ("initial.gyro_bias", i.gyro_bias),
            ("initial.yaw_slip", i.yaw_slip),
            ("initial.slip_rate", i.slip_rate),
            ("initial.accel_bias", i.accel_bias),
            ("initial.traction_compliance", i.traction_compliance),
            ("initial.cornering_compliance", i.cornering_compliance),
        ] {
            positive(f, v)?;
        }
        in_range("gate_probability", self.gate_probability, 0.5, 1.0 - 1e-9)?;
        in_range(
            "sensor_gate_probability",
            self.sensor_gate_probability,
            0.5,
            1.0 - 1e-9,
        )?;
        self.adaptation
            .validate()
            .map_err(|e| e.within("adaptation"))?;
        in_range("history_s", self.history_s, 0.0, 10.0)?;
        in_range("max_gap_s", self.max_gap_s, 1e-3, 60.0)?;
        in_range("max_substep", self.max_substep, 1e-4, 0.5)?;
        let l = &self.limits;
        for (f, v) in [
            ("limits.max_time", l.max_time),
            ("limits.max_wheel_speed", l.max_wheel_speed),
            ("limits.max_speed", l.max_speed),
            ("limits.max_turn_rate", l.max_turn_rate),
            ("limits.max_acceleration", l.max_acceleration),
            ("limits.max_position", l.max_position),
            ("limits.max_heading", l.max_heading),
        ] {
            positive(f, v)?;
        }
        Ok(())
    }

    fn process_model(&self) -> ProcessModel {
        ProcessModel {
            geometry: self.geometry,
            slip: self.slip,
            mode: self.slip_estimation,
            noise: self.process,
            max_substep: self.max_substep,
        }
    }
}

/// What the observer reports about itself (observability, gate counts).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct ObserverDiagnostics {
    /// Whether the pose is known (a camera fix or an initial state was given).
    pub localised: bool,
    /// Time of the estimate, s.
    pub t: Option<f64>,
    /// Capture time of the last accepted camera fix, s.
    pub last_fix_t: Option<f64>,
    /// Time since the last accepted camera fix, s.
    pub since_last_fix_s: Option<f64>,
    /// `√(P_xx + P_yy)`, m.
    pub position_std: f64,
    /// `√P_θθ`, rad.
    pub heading_std: f64,
    pub slip_ratio_std: f64,
    pub slip_angle_std: f64,
    /// Estimated gyro bias, rad/s.
    pub gyro_bias: f64,
    /// Slip is observable only while moving (|v| above 0.05 m/s).
    pub slip_observable: bool,
    pub fixes_accepted: u64,
    pub fixes_gated: u64,
    /// Fixes applied at their capture time before the newest processed time.
    pub fixes_late: u64,
    /// Fixes older than the history, dropped.
    pub fixes_too_old: u64,
    /// Times the pose was set directly from a fix (first fix, lost track).
    pub relocalisations: u64,
    /// Normalised innovation squared of the last camera fix.
    pub last_pose_nis: Option<f64>,
    /// Mean NIS of the accepted camera fixes (3 for a consistent filter).
    pub mean_pose_nis: Option<f64>,
    /// Wheel, odometry and IMU readings rejected by their gates.
    pub wheels_gated: u64,
    pub odometry_gated: u64,
    pub imu_gated: u64,
    /// Current factor on the slip process noise (`adaptive` mode; 1 otherwise).
    pub slip_noise_scale: f64,
    /// Estimated yaw slip `e` (`adaptive` mode; 0 otherwise).
    pub yaw_slip: f64,
    /// Slip changes the innovation change detector has flagged (`adaptive` mode).
    pub slip_changes_detected: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Meas {
    Wheels(f64, f64),
    Odometry(f64, f64),
    Imu(f64, f64, f64),
    Pose(f64, f64, f64),
}

#[derive(Debug, Clone, Copy)]
struct Entry {
    t: f64,
    meas: [Option<Meas>; 3],
    post: Ekf,
}

/// Speed above which slip is reported observable, m/s.
const SLIP_OBSERVABLE_SPEED: f64 = 0.05;
/// Uninformative position σ before the first fix, m.
const UNLOCALISED_POSITION_STD: f64 = 1000.0;
/// Largest number of history entries kept.
const MAX_HISTORY: usize = 2048;
/// Longest sample interval taken for a speed reading, s.
const MAX_READING_INTERVAL_S: f64 = 0.1;

/// What a wheel or odometry speed reading is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SpeedReadings {
    /// The mean over the interval since the previous reading (encoder ticks counted
    /// over the sample period).
    IntervalMean,
    /// The speed at the reading's time (the default).
    #[default]
    Instantaneous,
}

/// The EKF on the slip-augmented state behind the contract's observer-update API (see
/// the module docs).
#[derive(Debug, Clone)]
pub struct VehicleObserver {
    config: ObserverConfig,
    model: ProcessModel,
    gate: f64,
    /// Gates of wheels (2 dof), odometry (2), IMU (3).
    sensor_gates: [f64; 3],
    /// Gate of the gyro alone (1 dof, `inertial`).
    gyro_gate: f64,
    nis_sum: f64,
    ekf: Option<Ekf>,
    localised: bool,
    history: VecDeque<Entry>,
    diag: ObserverDiagnostics,
    consecutive_gated: u32,
    /// Re-applying stored measurements after a late fix (counters are not touched).
    replaying: bool,
}

/// Standard deviation of the zero-velocity update's pseudo-measurement (m/s, rad/s).
const ZERO_MOTION_STD: f64 = 1e-3;

/// Physical range kept for the slip ratio.
const SLIP_RATIO_RANGE: f64 = 0.95;
/// Physical range kept for the slip angle, rad.
const SLIP_ANGLE_RANGE: f64 = 1.5;
/// Range kept for the slip ratio's rate, 1/s.
const SLIP_RATE_RANGE: f64 = 20.0;
/// Range kept for the traction and cornering compliances, s²/m (rad·s²/m).
const COMPLIANCE_RANGE: f64 = 0.5;

impl VehicleObserver {
    /// An unlocalised observer (see the module docs). An invalid `config` is replaced by
    /// the default; use [`VehicleObserver::try_new`] to have it reported.
    pub fn new(config: ObserverConfig) -> Self {
        let config = if config.validate().is_ok() {
            config
        } else {
            ObserverConfig::default()
        };
        Self {
            model: config.process_model(),
            gate: chi_square_quantile(config.gate_probability, 3),
            sensor_gates: [
                chi_square_quantile(config.sensor_gate_probability, 2),
                chi_square_quantile(config.sensor_gate_probability, 2),
                chi_square_quantile(config.sensor_gate_probability, 3),
            ],
            gyro_gate: chi_square_quantile(config.sensor_gate_probability, 1),
            nis_sum: 0.0,
            config,
            ekf: None,
            localised: false,
            history: VecDeque::with_capacity(256),
            diag: ObserverDiagnostics::default(),
            consecutive_gated: 0,
            replaying: false,
        }
    }

    /// An unlocalised observer.
    ///
    /// # Errors
    /// [`ValidationError`] when `config` is invalid.
    pub fn try_new(config: ObserverConfig) -> Result<Self, ValidationError> {
        config.validate()?;
        Ok(Self::new(config))
    }

    /// An observer localised at `state` (pose, `v`, `ω`; no slip) at time `t`, with the
    /// covariance of `config.initial`. A non-finite `state` or `t` gives an unlocalised
    /// observer.
    pub fn with_initial(config: ObserverConfig, state: &State, t: f64) -> Self {
        let mut o = Self::new(config);
        if state.validate().is_err() || !t.is_finite() {
            return o;
        }
        let i = o.config.initial;
        let mut x = StateVec::zeros();
        x[idx::X] = state.x;
        x[idx::Y] = state.y;
        x[idx::THETA] = state.theta;
        x[idx::V] = state.v;
        x[idx::OMEGA] = state.omega;
        let diag = initial_std(&o.config, i.position, i.heading, i.gyro_bias);
        let mut p = Cov::from_diagonal(&diag.component_mul(&diag));
        o.pin_slip(&mut x, &mut p);
        let f = Ekf::new(x, p, t);
        o.ekf = Some(f);
        o.localised = true;
        o.history.push_back(Entry {
            t,
            meas: [None; 3],
            post: f,
        });
        o.refresh_diag();
        o
    }

    /// The configuration in use.
    pub fn config(&self) -> &ObserverConfig {
        &self.config
    }

    /// Whether the pose is known.
    pub fn is_localised(&self) -> bool {
        self.localised
    }

    /// Observability and gate diagnostics.
    pub fn diagnostics(&self) -> ObserverDiagnostics {
        self.diag
    }

    /// Forgets everything (back to the state of [`VehicleObserver::new`]).
    pub fn reset(&mut self) {
        self.ekf = None;
        self.localised = false;
        self.history.clear();
        self.diag = ObserverDiagnostics::default();
        self.consecutive_gated = 0;
        self.nis_sum = 0.0;
    }

    /// The current estimate; `None` before any observation.
    pub fn estimate(&self) -> Option<Estimate> {
        self.ekf.as_ref().map(|f| to_estimate(&self.model, f))
    }

    /// The estimate predicted to time `t` without changing the observer: forward from
    /// the current estimate, or (for an earlier `t` within the history) forward from the
    /// stored posterior at or before `t`. `None` before any observation or for a
    /// non-finite `t`.
    pub fn predict(&self, t: f64) -> Option<Estimate> {
        let f = self.ekf.as_ref()?;
        if !t.is_finite() {
            return None;
        }
        let mut g = if t >= f.t {
            *f
        } else {
            match self.history.iter().rev().find(|e| e.t <= t) {
                Some(e) => e.post,
                None => return Some(to_estimate(&self.model, f)),
            }
        };
        if t - g.t <= self.config.max_gap_s {
            g.predict_to(&self.model, t);
        }
        Some(to_estimate(&self.model, &g))
    }

    /// Validates `obs`, then fuses it and returns the new estimate (at the newest
    /// processed time).
    ///
    /// # Errors
    /// [`ValidationError`] naming the field (`t`, `wheels.left`, `imu.wz`, `pose.x`,
    /// `pose.t`, ...) when a value is non-finite or out of range, when `pose.t` is later
    /// than `t`, or when wheel / odometry / IMU data go back in time (`t`). The observer
    /// is left unchanged.
    pub fn update(&mut self, obs: &Observation) -> Result<Estimate, ValidationError> {
        self.validate(obs)?;
        let t = obs.t;
        let mut motion: [Option<Meas>; 3] = [None; 3];
        if let Some(w) = obs.wheels {
            motion[0] = Some(Meas::Wheels(w.left, w.right));
        }
        if let Some(o) = obs.odometry {
            motion[1] = Some(Meas::Odometry(o.v, o.omega));
        }
        if let Some(i) = obs.imu {
            motion[2] = Some(Meas::Imu(i.ax, i.ay, i.wz));
        }
        let has_motion = motion.iter().any(Option::is_some);
        if self.ekf.is_none() {
            self.start_unlocalised(obs);
        }
        if let Some(p) = obs.pose {
            let tc = p.t.unwrap_or(t);
            self.fuse_pose(tc, p.x, p.y, p.theta);
        }
        let now = self.ekf.map_or(t, |f| f.t);
        if has_motion || t > now {
            self.process_at(t, motion);
        }
        self.prune();
        self.refresh_diag();
        self.estimate()
            .ok_or_else(|| ValidationError::new("t", "no estimate could be formed"))
    }

    fn validate(&self, obs: &Observation) -> Result<(), ValidationError> {
        validate_observation(obs, &self.config.limits, self.ekf.map(|f| f.t))
    }

    /// Zeroes the slip states and their covariance when slip is not estimated.
    fn pin_slip(&self, x: &mut StateVec, p: &mut Cov) {
        let mode = self.config.slip_estimation;
        let mut pinned = Vec::with_capacity(3);
        if mode == SlipEstimation::Off {
            pinned.extend([idx::SLIP_RATIO, idx::SLIP_ANGLE]);
        }
        if !mode.yaw_slip() {
            pinned.push(idx::YAW_SLIP);
        }
        if !mode.slip_rate() || self.config.process.slip_ratio_rate <= 0.0 {
            pinned.push(idx::SLIP_RATE);
        }
        let adaptive = mode == SlipEstimation::Adaptive;
        if mode == SlipEstimation::Inertial {
            // the wheel acceleration is not used; the compliance slots hold the
            // accelerometer biases
            pinned.push(idx::ACCEL);
        } else {
            if !adaptive || self.config.process.traction_compliance <= 0.0 {
                pinned.push(idx::TRACTION);
            }
            if !adaptive || self.config.process.cornering_compliance <= 0.0 {
                pinned.push(idx::CORNERING);
            }
        }
        for i in pinned {
            x[i] = 0.0;
            for j in 0..ekf::N {
                p[(i, j)] = 0.0;
                p[(j, i)] = 0.0;
            }
        }
    }

    fn start_unlocalised(&mut self, obs: &Observation) {
        let i = self.config.initial;
        let t = match obs.pose.and_then(|p| p.t) {
            Some(tc) if tc < obs.t => tc,
            _ => obs.t,
        };
        let diag = initial_std(
            &self.config,
            UNLOCALISED_POSITION_STD,
            std::f64::consts::PI,
            i.gyro_bias,
        );
        let mut x = StateVec::zeros();
        let mut p = Cov::from_diagonal(&diag.component_mul(&diag));
        self.pin_slip(&mut x, &mut p);
        let f = Ekf::new(x, p, t);
        self.ekf = Some(f);
        self.localised = false;
        self.history.clear();
        self.history.push_back(Entry {
            t,
            meas: [None; 3],
            post: f,
        });
    }

    /// Sets the pose of `f` from a fix (first fix, lost track).
    fn relocalise(&mut self, f: &mut Ekf, x: f64, y: f64, theta: f64) {
        let n = self.config.noise;
        f.x[idx::X] = x;
        f.x[idx::Y] = y;
        f.x[idx::THETA] = theta;
        for i in [idx::X, idx::Y, idx::THETA] {
            for j in 0..ekf::N {
                f.p[(i, j)] = 0.0;
                f.p[(j, i)] = 0.0;
            }
        }
        f.p[(idx::X, idx::X)] = n.pose_position * n.pose_position;
        f.p[(idx::Y, idx::Y)] = n.pose_position * n.pose_position;
        f.p[(idx::THETA, idx::THETA)] = n.pose_heading * n.pose_heading;
        self.localised = true;
        self.consecutive_gated = 0;
        self.diag.relocalisations += 1;
        self.diag.last_fix_t = Some(f.t);
    }

    /// The gate for sensor `k` (0 wheels, 1 odometry, 2 IMU) of `f`: none after
    /// `gate_reset_after` consecutive rejections.
    fn sensor_gate(&self, f: &Ekf, k: usize) -> Option<f64> {
        self.gate_unless_reset(f, k, self.sensor_gates[k])
    }

    /// `gate` for sensor `k` of `f`, none after `gate_reset_after` consecutive
    /// rejections of that sensor.
    fn gate_unless_reset(&self, f: &Ekf, k: usize, gate: f64) -> Option<f64> {
        (f.adapt.consecutive_rejects[k] < self.config.gate_reset_after.max(1)).then_some(gate)
    }

    /// The sample interval of a speed reading (`k` 0 wheels, 1 odometry) at `f.t`: the
    /// time since the previous one (at most [`MAX_READING_INTERVAL_S`]), 0 for the first
    /// or with `speed_readings: instantaneous`; books `f.t` as the newest.
    fn reading_interval(&self, f: &mut Ekf, k: usize) -> f64 {
        let last = f.adapt.last_speed_reading_t[k].replace(f.t);
        match (self.config.speed_readings, last) {
            (SpeedReadings::IntervalMean, Some(t0)) => {
                (f.t - t0).clamp(0.0, MAX_READING_INTERVAL_S)
            }
            _ => 0.0,
        }
    }

    /// Books the outcome of a gated motion-sensor update.
    fn count_sensor(&mut self, f: &mut Ekf, k: usize, o: UpdateOutcome) {
        if o.accepted {
            f.adapt.consecutive_rejects[k] = 0;
            return;
        }
        f.adapt.consecutive_rejects[k] += 1;
        if !self.replaying {
            match k {
                0 => self.diag.wheels_gated += 1,
                1 => self.diag.odometry_gated += 1,
                _ => self.diag.imu_gated += 1,
            }
        }
    }

    /// Innovation-based adaptation of the slip process noise after a camera fix.
    fn adapt(&self, f: &mut Ekf, nis: f64) {
        if self.config.slip_estimation != SlipEstimation::Adaptive || !nis.is_finite() {
            return;
        }
        let a = self.config.adaptation;
        let per_dof = nis.min(self.gate) / 3.0;
        let avg = &mut f.adapt.nis_average;
        *avg += a.forgetting * (per_dof - *avg);
        f.adapt.slip_noise_scale = a.scale(*avg);
    }

    /// Change detection on the camera innovations (`adaptive` only): two-sided CUSUMs
    /// of the prior position innovation, normalised by its predicted standard
    /// deviation, along the heading (a slip-ratio change drags the robot short of or
    /// past its prediction) and across it (a slip-angle change). A CUSUM past
    /// [`AdaptationConfig::change_threshold`] opens the covariance of that direction's
    /// slip state (`s`, or `β` and `k_β`) by [`AdaptationConfig::change_slip_std`]²
    /// and restarts.
    fn detect_change(&self, f: &mut Ekf, prior: &Ekf, x: f64, y: f64, pose_std: f64) {
        let a = self.config.adaptation;
        if self.config.slip_estimation != SlipEstimation::Adaptive || a.change_threshold <= 0.0 {
            return;
        }
        let (sn, cs) = prior.x[idx::THETA].sin_cos();
        let (ex, ey) = (x - prior.x[idx::X], y - prior.x[idx::Y]);
        let p = &prior.p;
        let r2 = pose_std * pose_std;
        let dirs = [(cs, sn), (-sn, cs)];
        for (k, (ux, uy)) in dirs.into_iter().enumerate() {
            let var = ux * ux * p[(idx::X, idx::X)]
                + 2.0 * ux * uy * p[(idx::X, idx::Y)]
                + uy * uy * p[(idx::Y, idx::Y)]
                + r2;
            let z = (ux * ex + uy * ey) / var.max(1e-12).sqrt();
            if !z.is_finite() {
                continue;
            }
            let c = &mut f.adapt.cusum[2 * k..2 * k + 2];
            c[0] = (c[0] + z - a.change_drift).max(0.0);
            c[1] = (c[1] - z - a.change_drift).max(0.0);
            if c[0].max(c[1]) > a.change_threshold {
                c[0] = 0.0;
                c[1] = 0.0;
                let add = a.change_slip_std * a.change_slip_std;
                let states: &[usize] = if k == 0 {
                    &[idx::SLIP_RATIO]
                } else {
                    &[idx::SLIP_ANGLE]
                };
                for &i in states {
                    f.p[(i, i)] += add;
                }
                f.adapt.changes_detected += 1;
            }
        }
    }

    /// Applies one measurement to `f`.
    fn apply(&mut self, f: &mut Ekf, m: &Meas) {
        let n = self.config.noise;
        let model = self.model;
        match *m {
            Meas::Wheels(l, r) => {
                let z = SVector::<f64, 2>::new(l, r);
                let rm = SMatrix::<f64, 2, 2>::identity() * (n.wheel_speed * n.wheel_speed);
                let gate = self.sensor_gate(f, 0);
                let dt = self.reading_interval(f, 0);
                let o = f.update(&z, |q| model.h_wheels(q, dt), &rm, &[], gate);
                self.count_sensor(f, 0, o);
                if model.mode == SlipEstimation::Inertial && l == 0.0 && r == 0.0 {
                    Self::zero_motion(f);
                }
            }
            Meas::Odometry(v, w) => {
                let z = SVector::<f64, 2>::new(v, w);
                let rm = SMatrix::<f64, 2, 2>::from_diagonal(&SVector::<f64, 2>::new(
                    n.odometry_v * n.odometry_v,
                    n.odometry_omega * n.odometry_omega,
                ));
                let gate = self.sensor_gate(f, 1);
                let dt = self.reading_interval(f, 1);
                let o = f.update(&z, |q| model.h_odometry(q, dt), &rm, &[], gate);
                self.count_sensor(f, 1, o);
            }
            Meas::Imu(ax, ay, wz) if model.mode == SlipEstimation::Inertial => {
                // the reading is the input from now on (and was the end point of the
                // interval just predicted); the gyro also measures the yaw-rate state
                f.input.record([ax, ay, wz], f.t);
                let z = SVector::<f64, 1>::new(wz);
                let rm = SMatrix::<f64, 1, 1>::new(n.gyro * n.gyro);
                let gate = self.gate_unless_reset(f, 2, self.gyro_gate);
                let o = f.update(&z, |q| model.h_gyro(q), &rm, &[], gate);
                self.count_sensor(f, 2, o);
            }
            Meas::Imu(ax, ay, wz) => {
                let z = SVector::<f64, 3>::new(ax, ay, wz);
                let rm = SMatrix::<f64, 3, 3>::from_diagonal(&SVector::<f64, 3>::new(
                    n.accel * n.accel,
                    n.accel * n.accel,
                    n.gyro * n.gyro,
                ));
                let gate = self.sensor_gate(f, 2);
                let o = f.update(&z, |q| model.h_imu(q), &rm, &[], gate);
                self.count_sensor(f, 2, o);
            }
            Meas::Pose(x, y, th) => {
                if !self.localised {
                    self.relocalise(f, x, y, th);
                    return;
                }
                // keep the heading state continuous: measure relative to it
                let th = f.x[idx::THETA] + wrap_angle(th - f.x[idx::THETA]);
                let z = SVector::<f64, 3>::new(x, y, th);
                let rm = SMatrix::<f64, 3, 3>::from_diagonal(&SVector::<f64, 3>::new(
                    n.pose_position * n.pose_position,
                    n.pose_position * n.pose_position,
                    n.pose_heading * n.pose_heading,
                ));
                let prior = *f;
                let o = f.update(&z, |q| model.h_pose(q), &rm, &[2], Some(self.gate));
                if o.accepted {
                    self.adapt(f, o.nis);
                    self.detect_change(f, &prior, x, y, n.pose_position);
                }
                if self.replaying {
                    return;
                }
                self.diag.last_pose_nis = Some(o.nis);
                if o.accepted {
                    self.consecutive_gated = 0;
                    self.diag.fixes_accepted += 1;
                    self.nis_sum += o.nis;
                    self.diag.last_fix_t = Some(f.t);
                } else {
                    self.diag.fixes_gated += 1;
                    self.consecutive_gated += 1;
                    if self.consecutive_gated > self.config.gate_reset_after {
                        self.relocalise(f, x, y, th);
                    }
                }
            }
        }
    }

    /// `inertial`: both wheels stand still (not a tick), so does the robot: its ground
    /// velocity and yaw rate are zero (a zero-velocity update: the gyro's and the
    /// accelerometer's biases are what they read).
    fn zero_motion(f: &mut Ekf) {
        let z = SVector::<f64, 3>::zeros();
        let rm = SMatrix::<f64, 3, 3>::identity() * (ZERO_MOTION_STD * ZERO_MOTION_STD);
        let h = |q: &StateVec| {
            SVector::<f64, 3>::new(q[idx::GROUND_U], q[idx::GROUND_W], q[idx::YAW_RATE])
        };
        f.update(&z, h, &rm, &[], None);
    }

    /// Predicts `f` to `t`; a gap longer than `max_gap_s` un-localises it instead.
    fn advance(&mut self, f: &mut Ekf, t: f64) {
        let dt = t - f.t;
        if dt <= 0.0 {
            return;
        }
        if dt > self.config.max_gap_s {
            let i = self.config.initial;
            let keep = *f;
            let mut x = keep.x;
            x[idx::ACCEL] = 0.0;
            let diag = initial_std(
                &self.config,
                UNLOCALISED_POSITION_STD,
                std::f64::consts::PI,
                keep.p[(idx::GYRO_BIAS, idx::GYRO_BIAS)].sqrt() + i.gyro_bias,
            );
            let mut p = Cov::from_diagonal(&diag.component_mul(&diag));
            self.pin_slip(&mut x, &mut p);
            *f = Ekf::new(x, p, t);
            self.localised = false;
        } else {
            f.predict_to(&self.model, t);
        }
    }

    /// Advances to `t`, applies `meas` and records the entry.
    fn process_at(&mut self, t: f64, meas: [Option<Meas>; 3]) {
        let Some(mut f) = self.ekf else { return };
        Self::input_ahead(&mut f, t, &meas);
        self.advance(&mut f, t);
        for m in meas.iter().flatten() {
            self.apply(&mut f, m);
        }
        clamp_slip(&mut f, self.config.slip_estimation);
        self.ekf = Some(f);
        if self.history.len() >= MAX_HISTORY {
            self.history.pop_front();
        }
        self.history.push_back(Entry {
            t: f.t,
            meas,
            post: f,
        });
    }

    /// Lets the prediction of `f` to `t` interpolate towards the IMU reading among
    /// `meas` (taken at `t`): the `inertial` input's next point.
    fn input_ahead(f: &mut Ekf, t: f64, meas: &[Option<Meas>; 3]) {
        for m in meas.iter().flatten() {
            if let Meas::Imu(ax, ay, wz) = *m {
                f.input.next = Some(([ax, ay, wz], t));
            }
        }
    }

    fn fuse_pose(&mut self, tc: f64, x: f64, y: f64, theta: f64) {
        let Some(f) = self.ekf else { return };
        let meas = [None, None, Some(Meas::Pose(x, y, theta))];
        if tc >= f.t {
            self.process_at(tc, meas);
            return;
        }
        if !self.localised {
            // first fix arriving late: take it as the pose now (latency ignored once)
            let mut g = f;
            self.relocalise(&mut g, x, y, theta);
            self.ekf = Some(g);
            return;
        }
        // late fix: re-filter from the stored posterior at its capture time
        let Some(i) = self.history.iter().rposition(|e| e.t <= tc) else {
            self.diag.fixes_too_old += 1;
            return;
        };
        self.diag.fixes_late += 1;
        // (up to the capture time as an in-order fix would have been: the IMU reading
        // held, not interpolated towards the next one, so lateness changes nothing)
        let mut g = self.history[i].post;
        self.advance(&mut g, tc);
        for m in meas.iter().flatten() {
            self.apply(&mut g, m);
        }
        clamp_slip(&mut g, self.config.slip_estimation);
        self.history.insert(
            i + 1,
            Entry {
                t: tc,
                meas,
                post: g,
            },
        );
        self.replaying = true;
        for j in i + 2..self.history.len() {
            let e = self.history[j];
            Self::input_ahead(&mut g, e.t, &e.meas);
            self.advance(&mut g, e.t);
            for m in e.meas.iter().flatten() {
                self.apply(&mut g, m);
            }
            clamp_slip(&mut g, self.config.slip_estimation);
            self.history[j].post = g;
        }
        self.replaying = false;
        self.ekf = Some(g);
    }

    fn prune(&mut self) {
        let Some(f) = self.ekf else { return };
        let horizon = f.t - self.config.history_s;
        while self.history.len() > 1 && self.history[1].t <= horizon {
            self.history.pop_front();
        }
    }

    fn refresh_diag(&mut self) {
        let Some(f) = self.ekf else { return };
        let p = &f.p;
        self.diag.localised = self.localised;
        self.diag.t = Some(f.t);
        self.diag.since_last_fix_s = self.diag.last_fix_t.map(|tf| (f.t - tf).max(0.0));
        self.diag.position_std = (p[(idx::X, idx::X)] + p[(idx::Y, idx::Y)]).max(0.0).sqrt();
        self.diag.heading_std = p[(idx::THETA, idx::THETA)].max(0.0).sqrt();
        let t = reported_map(&self.model, &f.x);
        let p7 = t * p * t.transpose();
        self.diag.slip_ratio_std = p7[(5, 5)].max(0.0).sqrt();
        self.diag.slip_angle_std = p7[(6, 6)].max(0.0).sqrt();
        self.diag.gyro_bias = f.x[idx::GYRO_BIAS];
        self.diag.slip_observable = f.x[idx::V].abs() > SLIP_OBSERVABLE_SPEED;
        self.diag.slip_noise_scale = f.adapt.slip_noise_scale;
        self.diag.yaw_slip = f.x[idx::YAW_SLIP];
        self.diag.slip_changes_detected = f.adapt.changes_detected;
        self.diag.mean_pose_nis =
            (self.diag.fixes_accepted > 0).then(|| self.nis_sum / self.diag.fixes_accepted as f64);
    }
}

/// Checks an observation: every number finite and within `limits`, `pose.t` not later
/// than `t`, and — when `last_t` (the newest processed time) is given — wheel, odometry
/// and IMU data not before it.
///
/// # Errors
/// [`ValidationError`] naming the field: `t`, `wheels.left`, `wheels.right`,
/// `odometry.v`, `odometry.omega`, `imu.ax`, `imu.ay`, `imu.wz`, `pose.x`, `pose.y`,
/// `pose.theta`, `pose.t`.
pub fn validate_observation(
    obs: &Observation,
    limits: &ObservationLimits,
    last_t: Option<f64>,
) -> Result<(), ValidationError> {
    let l = limits;
    let t = in_range("t", obs.t, -l.max_time, l.max_time)?;
    if let Some(w) = &obs.wheels {
        in_range("wheels.left", w.left, -l.max_wheel_speed, l.max_wheel_speed)?;
        in_range(
            "wheels.right",
            w.right,
            -l.max_wheel_speed,
            l.max_wheel_speed,
        )?;
    }
    if let Some(o) = &obs.odometry {
        in_range("odometry.v", o.v, -l.max_speed, l.max_speed)?;
        in_range("odometry.omega", o.omega, -l.max_turn_rate, l.max_turn_rate)?;
    }
    if let Some(i) = &obs.imu {
        in_range("imu.ax", i.ax, -l.max_acceleration, l.max_acceleration)?;
        in_range("imu.ay", i.ay, -l.max_acceleration, l.max_acceleration)?;
        in_range("imu.wz", i.wz, -l.max_turn_rate, l.max_turn_rate)?;
    }
    if let Some(p) = &obs.pose {
        in_range("pose.x", p.x, -l.max_position, l.max_position)?;
        in_range("pose.y", p.y, -l.max_position, l.max_position)?;
        in_range("pose.theta", p.theta, -l.max_heading, l.max_heading)?;
        if let Some(tc) = p.t {
            finite("pose.t", tc)?;
            if tc > t + 1e-9 {
                return Err(ValidationError::new(
                    "pose.t",
                    format!("capture time {tc} is later than the observation time {t}"),
                ));
            }
        }
    }
    let has_motion = obs.wheels.is_some() || obs.odometry.is_some() || obs.imu.is_some();
    if let Some(last) = last_t {
        if has_motion && t < last - 1e-9 {
            return Err(ValidationError::new(
                "t",
                format!(
                    "time went backwards: {t} is before the last processed time {}",
                    last
                ),
            ));
        }
    }
    Ok(())
}

/// Initial standard deviations of every state (`position`, `heading`, `gyro_bias` as
/// given, the others from `config.initial`; the `inertial` slots their own).
fn initial_std(config: &ObserverConfig, position: f64, heading: f64, gyro_bias: f64) -> StateVec {
    let i = config.initial;
    let mut d = StateVec::from([
        position,
        position,
        heading,
        i.speed,
        i.turn_rate,
        i.slip_ratio,
        i.slip_angle,
        i.accel,
        gyro_bias,
        i.yaw_slip,
        i.slip_rate,
        i.traction_compliance,
        i.cornering_compliance,
    ]);
    if config.slip_estimation == SlipEstimation::Inertial {
        d[idx::GROUND_W] = i.speed;
        d[idx::ACCEL_BIAS_X] = i.accel_bias;
        d[idx::ACCEL_BIAS_Y] = i.accel_bias;
    }
    d
}

/// Keeps the slip states in their physical ranges.
fn clamp_slip(f: &mut Ekf, mode: SlipEstimation) {
    f.x[idx::SLIP_RATIO] = f.x[idx::SLIP_RATIO].clamp(-SLIP_RATIO_RANGE, SLIP_RATIO_RANGE);
    f.x[idx::YAW_SLIP] = f.x[idx::YAW_SLIP].clamp(-SLIP_RATIO_RANGE, SLIP_RATIO_RANGE);
    if mode == SlipEstimation::Inertial {
        // the slip angle's slot holds the lateral ground speed; the compliances' the
        // accelerometer biases (kept within the same numeric range)
        f.x[idx::ACCEL_BIAS_X] = f.x[idx::ACCEL_BIAS_X].clamp(-COMPLIANCE_RANGE, COMPLIANCE_RANGE);
        f.x[idx::ACCEL_BIAS_Y] = f.x[idx::ACCEL_BIAS_Y].clamp(-COMPLIANCE_RANGE, COMPLIANCE_RANGE);
        return;
    }
    f.x[idx::SLIP_ANGLE] = f.x[idx::SLIP_ANGLE].clamp(-SLIP_ANGLE_RANGE, SLIP_ANGLE_RANGE);
    f.x[idx::SLIP_RATE] = f.x[idx::SLIP_RATE].clamp(-SLIP_RATE_RANGE, SLIP_RATE_RANGE);
    f.x[idx::TRACTION] = f.x[idx::TRACTION].clamp(-COMPLIANCE_RANGE, COMPLIANCE_RANGE);
    f.x[idx::CORNERING] = f.x[idx::CORNERING].clamp(-COMPLIANCE_RANGE, COMPLIANCE_RANGE);
}

/// The map from the filter state to the contract's `[x, y, θ, v, ω, s, β]` (the
/// effective slip of [`ProcessModel::effective_slip`], linearised; `inertial`: the
/// Jacobian of [`ProcessModel::reported`]).
fn reported_map(model: &ProcessModel, q: &StateVec) -> SMatrix<f64, 7, { ekf::N }> {
    if model.mode == SlipEstimation::Inertial {
        return model.reported_jacobian(q);
    }
    let mut t = SMatrix::<f64, 7, { ekf::N }>::zeros();
    for i in 0..7 {
        t[(i, i)] = 1.0;
    }
    if model.mode == SlipEstimation::Adaptive {
        let (s_eff, _) = model.effective_slip(q);
        t[(5, idx::ACCEL)] = q[idx::TRACTION];
        t[(5, idx::TRACTION)] = q[idx::ACCEL];
        t[(6, idx::CORNERING)] =
            q[idx::V] * (1.0 - s_eff) * q[idx::OMEGA] * (1.0 - q[idx::YAW_SLIP]);
    }
    t
}

/// The contract's estimate of a filter state.
fn to_estimate(model: &ProcessModel, f: &Ekf) -> Estimate {
    let t = reported_map(model, &f.x);
    let p7 = t * f.p * t.transpose();
    let r = model.reported(&f.x);
    let mut covariance = Vec::with_capacity(49);
    for i in 0..7 {
        for j in 0..7 {
            covariance.push(p7[(i, j)]);
        }
    }
    Estimate {
        t: f.t,
        x: f.x[idx::X],
        y: f.x[idx::Y],
        theta: wrap_angle(f.x[idx::THETA]),
        v: r[3],
        omega: r[4],
        slip_ratio: r[5],
        slip_angle: r[6],
        covariance,
    }
}

/// The [`State`] part of an estimate.
pub fn estimate_state(e: &Estimate) -> State {
    State {
        x: e.x,
        y: e.y,
        theta: e.theta,
        v: e.v,
        omega: e.omega,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::{Imu, PoseFix, Wheels};

    fn obs(t: f64) -> Observation {
        Observation {
            t,
            ..Observation::default()
        }
    }

    #[test]
    fn first_fix_localises_and_late_fix_is_applied_at_capture_time() {
        let mut o = VehicleObserver::new(ObserverConfig::default());
        assert!(o.estimate().is_none());
        let mut a = obs(0.0);
        a.wheels = Some(Wheels {
            left: 0.0,
            right: 0.0,
        });
        let e = o.update(&a).unwrap();
        assert!(!o.is_localised() && e.covariance[0] > 1e5);
        let mut b = obs(0.1);
        b.pose = Some(PoseFix {
            x: 1.0,
            y: 2.0,
            theta: 0.5,
            t: None,
        });
        let e = o.update(&b).unwrap();
        assert!(o.is_localised());
        assert!((e.x - 1.0).abs() < 1e-12 && (e.theta - 0.5).abs() < 1e-12);
        for k in 2..10 {
            let mut c = obs(0.1 * k as f64);
            c.wheels = Some(Wheels {
                left: 0.0,
                right: 0.0,
            });
            o.update(&c).unwrap();
        }
        let mut late = obs(0.9);
        late.pose = Some(PoseFix {
            x: 1.01,
            y: 2.0,
            theta: 0.5,
            t: Some(0.6),
        });
        let e = o.update(&late).unwrap();
        assert_eq!(o.diagnostics().fixes_late, 1);
        assert!((e.t - 0.9).abs() < 1e-12);
        assert!(e.x > 1.0 && e.x < 1.01);
    }

    #[test]
    fn invalid_fields_are_named_and_change_nothing() {
        let mut o =
            VehicleObserver::with_initial(ObserverConfig::default(), &State::default(), 0.0);
        let before = o.estimate();
        let mut a = obs(0.1);
        a.imu = Some(Imu {
            ax: 0.0,
            ay: f64::NAN,
            wz: 0.0,
        });
        assert_eq!(o.update(&a).unwrap_err().field, "imu.ay");
        let mut b = obs(0.1);
        b.pose = Some(PoseFix {
            x: 0.0,
            y: 0.0,
            theta: 0.0,
            t: Some(0.2),
        });
        assert_eq!(o.update(&b).unwrap_err().field, "pose.t");
        assert_eq!(o.estimate(), before);
        assert!(ObserverConfig {
            gate_probability: 2.0,
            ..ObserverConfig::default()
        }
        .validate()
        .is_err());
    }

    #[test]
    fn config_round_trips_through_json_with_defaults() {
        let c: ObserverConfig =
            serde_json::from_str(r#"{"slip_estimation":"off","geometry":{"wheel_radius":0.05}}"#)
                .unwrap();
        assert_eq!(c.slip_estimation, SlipEstimation::Off);
        assert_eq!(c.geometry.track_width, 0.16);
        let back: ObserverConfig =
            serde_json::from_value(serde_json::to_value(c).unwrap()).unwrap();
        assert_eq!(back, c);
    }
}
