//! The extended Kalman filter on the slip-augmented state.
//!
//! State `q = [x, y, θ, v, ω, s, β, a, b_g, e, ṡ, k_s, k_β]`: pose (m, rad),
//! wheel-referenced speed and turn rate (m/s, rad/s), slip ratio and slip angle, wheel
//! acceleration `a = v̇` (m/s²), the gyro bias `b_g` (rad/s), the yaw slip `e` (the yaw
//! rate's own slip ratio, `Adaptive` only: there `θ̇ = ω(1 − e)`), the slip ratio's rate
//! `ṡ` (1/s) and the traction and cornering compliances `k_s` (s²/m), `k_β`
//! (rad·s²/m).
//!
//! **Inertial navigation** ([`SlipEstimation::Inertial`]) uses no slip model and gives
//! five slots its own states: the ground velocity of the reference point in the body
//! frame `(u, w)` (the `v` and `β` slots), the yaw rate `r` (the `ω` slot) and the
//! accelerometer biases `(b_x, b_y)` (the compliances' slots):
//!
//! ```text
//! ẋ = u cosθ − w sinθ   ẏ = u sinθ + w cosθ   θ̇ = w_z − b_g
//! u̇ = a_x − b_x + (w_z − b_g) w   ẇ = a_y − b_y − (w_z − b_g) u
//! ṙ, ṡ, ė, ḃ = 0 (random walks; s relaxes to 0 at a standstill)
//! ```
//!
//! with the IMU reading `(a_x, a_y, w_z)` the *input* ([`ImuInput`]: interpolated from
//! one reading to the next while the filter advances to it, held otherwise; silent for
//! [`INPUT_STALE_S`], the velocity follows the wheels and the heading `r`). The gyro also
//! measures `r + b_g`; the wheels read `u/(1 − s)` and `r/(1 − e)`; both wheels still (no
//! tick) is a zero-velocity update. Reported: `v = u/(1 − s)`, `ω = r/(1 − e)`, `s` and
//! `β = atan2(w, max(|u|, 0.05))`. Integrating the measured specific force follows the
//! body through every slip change and vibration the tyres make, which no slip model
//! predicts; the camera bounds the drift.
//!
//! **Compliances** (`Adaptive` only, each on when its process noise is positive). A
//! tyre's slip grows with the force it transmits: the drive slip with the traction
//! (`∝` the acceleration), the side slip with the side force (`∝` the lateral
//! acceleration `a_y`). The kinematics then use the *effective* slip
//! `s_eff = s + k_s·a` and `β_eff = β + k_β·a_y`, `a_y = v(1 − s_eff)·ω(1 − e)`
//! ([`ProcessModel::effective_slip`]; that is what the estimate reports), with `k_s`,
//! `k_β` random walks: learnt once, they carry over from one turn (or one speed change)
//! to the next, where a random-walk `β` has to be learnt again at every change of turn
//! direction (and wanders while driving straight).
//! Process model (continuous time, see [`crate::estimate::slip`]):
//!
//! ```text
//! ẋ = v(1−s)cos(θ+β)   ẏ = v(1−s)sin(θ+β)   θ̇ = ω(1−s)   v̇ = a   ω̇ = 0
//! ṡ, β̇ from the slip propagation model      ȧ = 0   ḃ_g = 0   ė = 0   s̈ = −ṡ/τ_ṡ
//! ```
//!
//! plus white process noise on every component ([`ProcessNoise`], spectral densities).
//! Without the slip model ([`SlipEstimation::RandomWalk`]) `s` and `β` are random walks;
//! [`SlipEstimation::Adaptive`] gives the yaw rate its own slip ratio `e` (a random walk:
//! `θ̇ = ω(1 − e)` instead of `ω(1 − s)`, so the gyro does not pull the longitudinal slip
//! in turns, where a robot's yaw slips unlike its drive), makes `s`
//! the integral of its rate (the state `ṡ`, a first-order Gauss–Markov process with
//! correlation time `τ_ṡ` = [`ProcessNoise::slip_rate_correlation_s`], when
//! [`ProcessNoise::slip_ratio_rate`] is positive; the decay keeps `s` from wandering
//! while the robot stands and slip is unobservable) and scales the slip states' process
//! noise by [`Adaptation::slip_noise_scale`] (set from the camera innovations by the
//! observer); with [`SlipEstimation::Off`] the slip states are pinned at zero (the plain
//! unicycle EKF). `e` and `ṡ` are pinned at zero except in `Adaptive`.
//!
//! The slip rate is what lets the accelerometer see a slip change: the ground's forward
//! acceleration is `v̇(1 − s) − v ṡ`, so a wheel speed held by its speed loop while the
//! ground decelerates (a slippery patch) is a slip rate the IMU measures at once, long
//! before the camera's position fixes show it.
//!
//! The prediction integrates the model with RK4 (sub-steps of at most `max_substep`)
//! and propagates the covariance with the transition matrix of the linearisation,
//! `P ← Φ P Φᵀ + Q dt` (`Φ` from the model's Jacobian by central differences: per
//! sub-step `e^{F h}` to fourth order, `F` at the sub-step's midpoint). Updates use the
//! Joseph form and a Mahalanobis gate (normalised innovation squared against a
//! chi-square quantile). A step that would produce a non-finite mean or covariance is
//! not applied.

use super::observer::ProcessNoise;
use super::slip::{body_acceleration, pose_rate, SlipModel};
use super::RobotGeometry;
use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

/// Dimension of the filter state.
pub const N: usize = 13;
/// The filter state vector.
pub type StateVec = SVector<f64, N>;
/// Its covariance.
pub type Cov = SMatrix<f64, N, N>;

/// Indices into the filter state. The `inertial` mode ([`SlipEstimation::Inertial`])
/// gives five slots a meaning of their own (its aliases [`idx::GROUND_U`] ...); every
/// mode pins the slots it does not use at zero.
pub mod idx {
    pub const X: usize = 0;
    pub const Y: usize = 1;
    pub const THETA: usize = 2;
    pub const V: usize = 3;
    pub const OMEGA: usize = 4;
    pub const SLIP_RATIO: usize = 5;
    pub const SLIP_ANGLE: usize = 6;
    pub const ACCEL: usize = 7;
    pub const GYRO_BIAS: usize = 8;
    pub const YAW_SLIP: usize = 9;
    pub const SLIP_RATE: usize = 10;
    /// Traction compliance `k_s` (slip ratio per m/s² of wheel acceleration).
    pub const TRACTION: usize = 11;
    /// Cornering compliance `k_β` (slip angle per m/s² of lateral acceleration, rad).
    pub const CORNERING: usize = 12;
    /// `inertial`: the ground velocity of the reference point along the heading, m/s
    /// (the slot of the wheel-referenced speed, which that mode derives).
    pub const GROUND_U: usize = V;
    /// `inertial`: the ground velocity across the heading (to the left), m/s.
    pub const GROUND_W: usize = SLIP_ANGLE;
    /// `inertial`: the yaw rate `r`, rad/s (the gyro reads `r + b_g`; the wheels'
    /// turn rate is `r/(1 − e)`; the heading integrates the gyro itself while its
    /// readings come, `r` without them).
    pub const YAW_RATE: usize = OMEGA;
    /// `inertial`: the accelerometer biases (forward, left), m/s².
    pub const ACCEL_BIAS_X: usize = TRACTION;
    pub const ACCEL_BIAS_Y: usize = CORNERING;
}
use idx::*;

/// `dt` seconds of `q̇ = rhs(q)` by classical RK4 in `⌈dt / max_substep⌉` equal
/// sub-steps (at least 1, at most 1000); `q` itself when `dt <= 0`.
pub(crate) fn rk4<const D: usize>(
    q: &SVector<f64, D>,
    dt: f64,
    max_substep: f64,
    rhs: impl Fn(&SVector<f64, D>) -> SVector<f64, D>,
) -> SVector<f64, D> {
    if dt <= 0.0 {
        return *q;
    }
    let n = (dt / max_substep).ceil().clamp(1.0, 1000.0) as usize;
    let h = dt / n as f64;
    let mut y = *q;
    for _ in 0..n {
        let k1 = rhs(&y);
        let k2 = rhs(&(y + k1 * (0.5 * h)));
        let k3 = rhs(&(y + k2 * (0.5 * h)));
        let k4 = rhs(&(y + k3 * h));
        y += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
    }
    y
}

/// Column `j` of the Jacobian of `f` at `q` by central differences, with the step
/// `1e-6·max(|q_j|, 1)`.
pub(crate) fn central_column<const D: usize>(
    q: &SVector<f64, D>,
    j: usize,
    f: impl Fn(&SVector<f64, D>) -> SVector<f64, D>,
) -> SVector<f64, D> {
    let h = 1e-6 * q[j].abs().max(1.0);
    let mut qp = *q;
    let mut qm = *q;
    qp[j] += h;
    qm[j] -= h;
    (f(&qp) - f(&qm)) / (2.0 * h)
}

/// The Jacobian of an output `f` (a measurement, the reported state) of the filter
/// state at `q`, by central differences with the step of [`central_column`].
fn output_jacobian<const M: usize>(
    q: &StateVec,
    f: impl Fn(&StateVec) -> SVector<f64, M>,
) -> SMatrix<f64, M, N> {
    let mut m = SMatrix::<f64, M, N>::zeros();
    for j in 0..N {
        let h = 1e-6 * q[j].abs().max(1.0);
        let mut qp = *q;
        let mut qm = *q;
        qp[j] += h;
        qm[j] -= h;
        m.set_column(j, &((f(&qp) - f(&qm)) / (2.0 * h)));
    }
    m
}

/// The Jacobian of `f` at `q` by central differences ([`central_column`] per column).
fn central_jacobian<const D: usize>(
    q: &SVector<f64, D>,
    f: impl Fn(&SVector<f64, D>) -> SVector<f64, D>,
) -> SMatrix<f64, D, D> {
    let mut m = SMatrix::<f64, D, D>::zeros();
    for j in 0..D {
        m.set_column(j, &central_column(q, j, &f));
    }
    m
}

/// How the filter treats the slip states.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SlipEstimation {
    /// `s`, `β` follow the slip propagation model (the chapter-6 observer).
    #[default]
    Model,
    /// `s`, `β` are estimated as random walks (no propagation model).
    RandomWalk,
    /// No slip states: the plain unicycle EKF.
    Off,
    /// `s`, `β` and the yaw slip `e` are random walks whose process noise is
    /// scaled up while the camera innovations are larger than the filter expects
    /// (innovation-based adaptive estimation): for robots the slip model does not fit.
    Adaptive,
    /// Inertial navigation aided by the wheels and the camera, with no slip model: the
    /// ground velocity `(u, w)` of the reference point (body frame) is integrated from
    /// the accelerometer, `u̇ = a_x − b_x + r w`, `ẇ = a_y − b_y − r u` (its readings held
    /// between samples as the input, the biases estimated), the yaw rate `r` is a state
    /// the gyro measures; the wheels read `u/(1 − s)` and `r/(1 − e)` with the slip ratio
    /// `s` and the yaw slip `e` random walks. The slip angle is `atan2(w, |u|)`. The
    /// kinematics hold for any robot whose IMU sits at the reference point; without
    /// IMU readings (none for [`INPUT_STALE_S`]) the velocity only follows the wheels.
    /// **Not for closed loop on a slippery floor yet**: launched at full command on
    /// μ 0.25 (the tracking study's slip-aware rows), the spinning wheels (slip ratio
    /// 0.9) are taken as ground speed before the slip is learnt, the camera fixes are
    /// then gated and the estimate is off by 1–50 cm, where `adaptive` stays at 4 mm.
    Inertial,
}

/// Age of the last accelerometer reading beyond which `inertial` stops integrating it
/// (and lets the ground velocity follow the wheels alone), s.
pub const INPUT_STALE_S: f64 = 0.25;

/// Process noise density of the ground velocity in `inertial` mode while the
/// accelerometer is silent ([`INPUT_STALE_S`]): the robot may accelerate at will,
/// (m/s)²/s.
const STALE_VELOCITY_NOISE: f64 = 4.0;

/// Ground speed below which `inertial` lets the unobservable slip ratio relax to zero
/// (fully at a standstill), m/s, and the time constant of that relaxation, s.
const STILL_SPEED: f64 = 0.05;
const STILL_SLIP_RELAXATION_S: f64 = 0.3;

/// Ground speed below which `inertial` reports the slip angle against this floor, m/s
/// (as the dynamic robot's truth does).
const SLIP_ANGLE_SPEED_FLOOR: f64 = 0.05;

/// The IMU readings the `inertial` mode integrates: the last one (`at`, `t`) and, while
/// the filter advances to the next one's time, that one too (`next`): the input is
/// then interpolated linearly between them (first-order hold), otherwise held.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuInput {
    /// The last reading `(a_x, a_y, w_z)` (m/s², m/s², rad/s) and its time (s; `None`:
    /// no reading yet).
    pub last: [f64; 3],
    pub t: Option<f64>,
    /// The reading the filter is advancing to, with its time.
    pub next: Option<([f64; 3], f64)>,
}

impl ImuInput {
    /// The input `(a_x, a_y, w_z)` at time `now`, `None` when the last reading is older
    /// than [`INPUT_STALE_S`] (or there is none) and no next one is known.
    pub fn at(&self, now: f64) -> Option<[f64; 3]> {
        match (self.t, self.next) {
            (Some(t0), Some((a1, t1))) if t1 > t0 && t1 - t0 <= INPUT_STALE_S => {
                let k = ((now - t0) / (t1 - t0)).clamp(0.0, 1.0);
                Some([0, 1, 2].map(|i| self.last[i] + k * (a1[i] - self.last[i])))
            }
            (_, Some((a1, _))) => Some(a1),
            (Some(t0), None) if now - t0 <= INPUT_STALE_S => Some(self.last),
            _ => None,
        }
    }

    /// Books `reading` at `t` as the last one.
    pub fn record(&mut self, reading: [f64; 3], t: f64) {
        self.last = reading;
        self.t = Some(t);
        self.next = None;
    }
}

impl SlipEstimation {
    /// Whether the yaw slip `e` is estimated (`θ̇ = ω(1 − e)`).
    pub fn yaw_slip(self) -> bool {
        matches!(self, Self::Adaptive | Self::Inertial)
    }

    /// Whether the slip rate `ṡ` can be estimated (it is when the process noise
    /// [`ProcessNoise::slip_ratio_rate`] is positive too).
    pub fn slip_rate(self) -> bool {
        self == Self::Adaptive
    }
}

/// The process model of the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProcessModel {
    pub geometry: RobotGeometry,
    pub slip: SlipModel,
    pub mode: SlipEstimation,
    pub noise: ProcessNoise,
    /// Longest RK4 sub-step, s.
    pub max_substep: f64,
}

impl ProcessModel {
    /// The slip ratio and slip angle the kinematics use at `q`: the states `s`, `β`
    /// themselves, or in `Adaptive` with the compliances `s + k_s·a` and
    /// `β + k_β·a_y`, `a_y = v(1 − s_eff)·ω(1 − e)` the lateral acceleration.
    pub fn effective_slip(&self, q: &StateVec) -> (f64, f64) {
        let (s, b) = (q[SLIP_RATIO], q[SLIP_ANGLE]);
        if self.mode != SlipEstimation::Adaptive {
            return (s, b);
        }
        let s_eff = s + q[TRACTION] * q[ACCEL];
        let lateral = q[V] * (1.0 - s_eff) * q[OMEGA] * (1.0 - q[YAW_SLIP]);
        (s_eff, b + q[CORNERING] * lateral)
    }

    /// `q̇` at `q` at time `t` (only `inertial` reads `input` and `t`).
    pub fn rhs(&self, q: &StateVec, input: &ImuInput, t: f64) -> StateVec {
        if self.mode == SlipEstimation::Inertial {
            return self.inertial_rhs(q, input, t);
        }
        let (th, v, w) = (q[THETA], q[V], q[OMEGA]);
        let (s, b, a) = (q[SLIP_RATIO], q[SLIP_ANGLE], q[ACCEL]);
        let (s_eff, b_eff) = self.effective_slip(q);
        let pr = pose_rate(th, v, w, s_eff, b_eff);
        let (ds, db) = match self.mode {
            SlipEstimation::Model => self.slip.slip_rate(v, a, w, s, b),
            SlipEstimation::Adaptive => (q[SLIP_RATE], 0.0),
            _ => (0.0, 0.0),
        };
        // adaptive: the yaw rate slips by its own ratio `e`, not by `s + e` (a robot's
        // turn slips differently from its drive: inner and outer wheels, side forces)
        let yaw = if self.mode.yaw_slip() {
            w * (1.0 - q[YAW_SLIP])
        } else {
            pr[2]
        };
        let rate_decay = -q[SLIP_RATE] / self.noise.slip_rate_correlation_s.max(1e-3);
        StateVec::from([
            pr[0], pr[1], yaw, a, 0.0, ds, db, 0.0, 0.0, 0.0, rate_decay, 0.0, 0.0,
        ])
    }

    /// `q̇` of the `inertial` mode: the pose moves with the ground velocity `(u, w)`,
    /// which the accelerometer drives, and turns at the gyro's rate (the yaw-rate state
    /// while the IMU is silent).
    fn inertial_rhs(&self, q: &StateVec, input: &ImuInput, t: f64) -> StateVec {
        let (th, u, w) = (q[THETA], q[GROUND_U], q[GROUND_W]);
        let (sn, cs) = th.sin_cos();
        let (fx, fy, r) = match input.at(t) {
            Some([ax, ay, wz]) => (
                ax - q[ACCEL_BIAS_X],
                ay - q[ACCEL_BIAS_Y],
                wz - q[GYRO_BIAS],
            ),
            None => (0.0, 0.0, q[YAW_RATE]),
        };
        let mut d = StateVec::zeros();
        d[X] = u * cs - w * sn;
        d[Y] = u * sn + w * cs;
        d[THETA] = r;
        d[GROUND_U] = fx + r * w;
        d[GROUND_W] = fy - r * u;
        // standing (nearly) still the slip ratio is unobservable: it relaxes to zero
        let still = (1.0 - u.abs() / STILL_SPEED).max(0.0);
        d[SLIP_RATIO] = -still * q[SLIP_RATIO] / STILL_SLIP_RELAXATION_S;
        d
    }

    /// The wheel-referenced `(v, ω)` of the `inertial` state: `u/(1 − s)`, `r/(1 − e)`.
    fn inertial_wheel_body(q: &StateVec) -> (f64, f64) {
        (
            q[GROUND_U] / (1.0 - q[SLIP_RATIO]).max(0.05),
            q[YAW_RATE] / (1.0 - q[YAW_SLIP]).max(0.05),
        )
    }

    /// The contract's `[x, y, θ, v, ω, s, β]` of the filter state `q`.
    pub fn reported(&self, q: &StateVec) -> SVector<f64, 7> {
        if self.mode == SlipEstimation::Inertial {
            let (v, w) = Self::inertial_wheel_body(q);
            let beta = q[GROUND_W].atan2(q[GROUND_U].abs().max(SLIP_ANGLE_SPEED_FLOOR));
            return SVector::<f64, 7>::from([q[X], q[Y], q[THETA], v, w, q[SLIP_RATIO], beta]);
        }
        let (s, b) = self.effective_slip(q);
        SVector::<f64, 7>::from([q[X], q[Y], q[THETA], q[V], q[OMEGA], s, b])
    }

    /// The Jacobian of [`ProcessModel::reported`] at `q` (central differences).
    pub fn reported_jacobian(&self, q: &StateVec) -> SMatrix<f64, 7, N> {
        output_jacobian(q, |y| self.reported(y))
    }

    /// The state after `dt` seconds from time `t` (RK4 sub-steps).
    pub fn step(&self, q: &StateVec, dt: f64, input: &ImuInput, t: f64) -> StateVec {
        self.step_with_jacobian(q, dt, input, t).0
    }

    /// Jacobian `F = ∂q̇/∂q` of the continuous model, by central differences.
    pub fn rhs_jacobian(&self, q: &StateVec, input: &ImuInput, t: f64) -> Cov {
        central_jacobian(q, |y| self.rhs(y, input, t))
    }

    /// The state after `dt` seconds (RK4 sub-steps) and the transition matrix of the
    /// linearisation along the way: per sub-step `h`, `Φ_h = e^{F h}` to fourth order
    /// with `F` at the sub-step's midpoint (Euler half-step), `Φ = Π Φ_h`.
    pub fn step_with_jacobian(
        &self,
        q: &StateVec,
        dt: f64,
        input: &ImuInput,
        t: f64,
    ) -> (StateVec, Cov) {
        let mut phi = Cov::identity();
        if dt <= 0.0 {
            return (*q, phi);
        }
        let n = (dt / self.max_substep).ceil().clamp(1.0, 1000.0) as usize;
        let h = dt / n as f64;
        let eye = Cov::identity();
        let mut y = *q;
        for k in 0..n {
            let t0 = t + k as f64 * h;
            let tm = t0 + 0.5 * h;
            let k1 = self.rhs(&y, input, t0);
            let mid = y + k1 * (0.5 * h);
            let fh = self.rhs_jacobian(&mid, input, tm) * h;
            let phi_h = eye + fh * (eye + fh * (eye + fh * (eye + fh * 0.25) * (1.0 / 3.0)) * 0.5);
            phi = phi_h * phi;
            let k2 = self.rhs(&mid, input, tm);
            let k3 = self.rhs(&(y + k2 * (0.5 * h)), input, tm);
            let k4 = self.rhs(&(y + k3 * h), input, t0 + h);
            y += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
        }
        (y, phi)
    }

    /// Jacobian `Φ = ∂ step(q, dt)/∂q` of the discrete map by central differences
    /// (reference for [`ProcessModel::step_with_jacobian`]).
    pub fn jacobian(&self, q: &StateVec, dt: f64, input: &ImuInput, t: f64) -> Cov {
        central_jacobian(q, |y| self.step(y, dt, input, t))
    }

    /// Discrete process noise for a step of `dt` seconds (`diag(q_c)·dt`), the slip
    /// states' densities multiplied by `slip_scale`.
    pub fn process_cov(&self, dt: f64, slip_scale: f64, input: &ImuInput, t: f64) -> Cov {
        let n = &self.noise;
        if self.mode == SlipEstimation::Inertial {
            let vel = if input.at(t).is_some() {
                n.ground_velocity
            } else {
                STALE_VELOCITY_NOISE
            };
            let mut d = StateVec::zeros();
            d[X] = n.position;
            d[Y] = n.position;
            d[THETA] = n.heading;
            d[GROUND_U] = vel;
            d[GROUND_W] = vel;
            d[YAW_RATE] = n.turn_rate;
            d[SLIP_RATIO] = n.slip_ratio;
            d[YAW_SLIP] = n.yaw_slip;
            d[GYRO_BIAS] = n.gyro_bias;
            d[ACCEL_BIAS_X] = n.accel_bias;
            d[ACCEL_BIAS_Y] = n.accel_bias;
            return Cov::from_diagonal(&d) * dt;
        }
        let slip = self.mode != SlipEstimation::Off;
        let k = if slip_scale.is_finite() {
            slip_scale.max(0.0)
        } else {
            1.0
        };
        let s = |v: f64| if slip { v * k } else { 0.0 };
        let e = if self.mode.yaw_slip() {
            n.yaw_slip * k
        } else {
            0.0
        };
        let rate = if self.mode.slip_rate() {
            n.slip_ratio_rate * k
        } else {
            0.0
        };
        let compliance = |v: f64| {
            if self.mode == SlipEstimation::Adaptive {
                v * k
            } else {
                0.0
            }
        };
        Cov::from_diagonal(&StateVec::from([
            n.position,
            n.position,
            n.heading,
            n.speed,
            n.turn_rate,
            s(n.slip_ratio),
            s(n.slip_angle),
            n.accel,
            n.gyro_bias,
            e,
            rate,
            compliance(n.traction_compliance),
            compliance(n.cornering_compliance),
        ])) * dt
    }

    /// Predicted wheel angular speeds `(ω_L, ω_R)` of a reading that is the mean over
    /// the `interval` seconds ending now (encoder ticks over the sample period: the
    /// speed `lag = interval/2` ago, `v − a·lag`; `interval` 0 for an instantaneous
    /// reading).
    pub fn h_wheels(&self, q: &StateVec, interval: f64) -> SVector<f64, 2> {
        let o = self.h_odometry(q, interval);
        let (l, r) = self.geometry.wheels_from_body(o[0], o[1]);
        SVector::<f64, 2>::new(l, r)
    }

    /// Predicted odometry `(v, ω)`, a mean over `interval` seconds as for
    /// [`ProcessModel::h_wheels`].
    pub fn h_odometry(&self, q: &StateVec, interval: f64) -> SVector<f64, 2> {
        if self.mode == SlipEstimation::Inertial {
            let (v, w) = Self::inertial_wheel_body(q);
            return SVector::<f64, 2>::new(v, w);
        }
        SVector::<f64, 2>::new(q[V] - 0.5 * interval * q[ACCEL], q[OMEGA])
    }

    /// Predicted gyro reading `r + b_g` of the `inertial` state.
    pub fn h_gyro(&self, q: &StateVec) -> SVector<f64, 1> {
        SVector::<f64, 1>::new(q[YAW_RATE] + q[GYRO_BIAS])
    }

    /// Predicted IMU reading `(a_x, a_y, w_z)`.
    pub fn h_imu(&self, q: &StateVec) -> SVector<f64, 3> {
        let d = self.rhs(q, &ImuInput::default(), 0.0);
        let (v, a) = (q[V], q[ACCEL]);
        let (s, b) = self.effective_slip(q);
        // the turn rate whose `ω(1 − s)` is the model's yaw rate
        let w_eff = d[THETA] / (1.0 - s).max(0.05);
        let (ax, ay) = body_acceleration(v, a, w_eff, s, b, d[SLIP_RATIO], d[SLIP_ANGLE]);
        SVector::<f64, 3>::new(ax, ay, d[THETA] + q[GYRO_BIAS])
    }

    /// Predicted camera fix `(x, y, θ)`.
    pub fn h_pose(&self, q: &StateVec) -> SVector<f64, 3> {
        SVector::<f64, 3>::new(q[X], q[Y], q[THETA])
    }
}

/// The outcome of one measurement update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateOutcome {
    /// Normalised innovation squared `νᵀ S⁻¹ ν`.
    pub nis: f64,
    /// Whether the update was applied (passed the gate, `S` positive definite).
    pub accepted: bool,
}

/// Mean, covariance and time of the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ekf {
    pub x: StateVec,
    pub p: Cov,
    pub t: f64,
    /// The adaptive part of the filter (travels with the posterior, so re-filtering after
    /// a late fix repeats it exactly).
    pub adapt: Adaptation,
    /// The accelerometer reading `inertial` integrates (travels with the posterior too).
    pub input: ImuInput,
}

/// Innovation-based adaptation and per-sensor gate state of an [`Ekf`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Adaptation {
    /// Factor on the slip states' process noise (1: as configured).
    pub slip_noise_scale: f64,
    /// Exponentially weighted mean of the camera fixes' NIS per degree of freedom.
    pub nis_average: f64,
    /// Consecutive gated readings of wheels, odometry, IMU.
    pub consecutive_rejects: [u32; 3],
    /// Time of the last wheel and odometry readings, s (their sample intervals).
    pub last_speed_reading_t: [Option<f64>; 2],
    /// CUSUMs of the change detector: along the heading (+, −), across it (+, −).
    pub cusum: [f64; 4],
    /// Slip changes detected so far.
    pub changes_detected: u64,
}

impl Default for Adaptation {
    fn default() -> Self {
        Self {
            slip_noise_scale: 1.0,
            nis_average: 1.0,
            consecutive_rejects: [0; 3],
            last_speed_reading_t: [None; 2],
            cusum: [0.0; 4],
            changes_detected: 0,
        }
    }
}

impl Ekf {
    /// A filter at `x`, `p`, `t` with the configured slip process noise.
    pub fn new(x: StateVec, p: Cov, t: f64) -> Self {
        Self {
            x,
            p,
            t,
            adapt: Adaptation::default(),
            input: ImuInput::default(),
        }
    }

    /// Propagates to `t` (no-op if `t` is not later).
    pub fn predict_to(&mut self, model: &ProcessModel, t: f64) {
        let dt = t - self.t;
        if dt > 0.0 {
            let (x, phi) = model.step_with_jacobian(&self.x, dt, &self.input, self.t);
            let q = model.process_cov(dt, self.adapt.slip_noise_scale, &self.input, self.t);
            let p = phi * self.p * phi.transpose() + q;
            if x.iter().chain(p.iter()).all(|v| v.is_finite()) {
                self.x = x;
                self.p = (p + p.transpose()) * 0.5;
            } else {
                // numerically lost: hold the mean, grow the uncertainty
                self.p += q;
            }
            self.t = t;
        }
    }

    /// Measurement update with `z ≈ h(q) + noise(R)`. Rows listed in `angle_rows`
    /// have their innovation wrapped to (−π, π]. With `gate = Some(χ²)` the update is
    /// skipped when the normalised innovation squared exceeds it.
    pub fn update<const M: usize>(
        &mut self,
        z: &SVector<f64, M>,
        h: impl Fn(&StateVec) -> SVector<f64, M>,
        r: &SMatrix<f64, M, M>,
        angle_rows: &[usize],
        gate: Option<f64>,
    ) -> UpdateOutcome {
        let zhat = h(&self.x);
        let hm = output_jacobian(&self.x, &h);
        let mut nu = z - zhat;
        for &i in angle_rows {
            nu[i] = crate::model::wrap_angle(nu[i]);
        }
        let s = hm * self.p * hm.transpose() + r;
        let Some(chol) = s.cholesky() else {
            return UpdateOutcome {
                nis: f64::INFINITY,
                accepted: false,
            };
        };
        let s_inv_nu = chol.solve(&nu);
        let nis = nu.dot(&s_inv_nu);
        if !nis.is_finite() || gate.is_some_and(|g| nis > g) {
            return UpdateOutcome {
                nis,
                accepted: false,
            };
        }
        // K = P Hᵀ S⁻¹
        let pht = self.p * hm.transpose();
        let k = chol.solve(&pht.transpose()).transpose();
        let x = self.x + k * nu;
        let ikh = Cov::identity() - k * hm;
        let p = ikh * self.p * ikh.transpose() + k * r * k.transpose();
        if !x.iter().chain(p.iter()).all(|v| v.is_finite()) {
            return UpdateOutcome {
                nis,
                accepted: false,
            };
        }
        self.x = x;
        self.p = (p + p.transpose()) * 0.5;
        UpdateOutcome {
            nis,
            accepted: true,
        }
    }
}

/// `erf(x)` (Numerical Recipes' Chebyshev fit of `erfc`, relative error < 1.2e-7).
fn erf(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let erfc = t * poly.exp();
    if x >= 0.0 {
        1.0 - erfc
    } else {
        erfc - 1.0
    }
}

/// CDF of the chi-square distribution with `dof ∈ {1, 2, 3}` degrees of freedom.
fn chi_square_cdf(x: f64, dof: usize) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    match dof {
        1 => erf((x / 2.0).sqrt()),
        2 => 1.0 - (-x / 2.0).exp(),
        _ => erf((x / 2.0).sqrt()) - (2.0 * x / std::f64::consts::PI).sqrt() * (-x / 2.0).exp(),
    }
}

/// The `p`-quantile of the chi-square distribution with `dof ∈ {1, 2, 3}` (clamped into
/// that range) degrees of freedom, by bisection; `p` is clamped to `[0.5, 1 − 1e-9]`.
pub fn chi_square_quantile(p: f64, dof: usize) -> f64 {
    let dof = dof.clamp(1, 3);
    let p = if p.is_finite() {
        p.clamp(0.5, 1.0 - 1e-9)
    } else {
        0.999
    };
    let (mut lo, mut hi) = (0.0, 200.0);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if chi_square_cdf(mid, dof) < p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(mode: SlipEstimation) -> ProcessModel {
        ProcessModel {
            geometry: RobotGeometry::default(),
            slip: SlipModel::default(),
            mode,
            noise: ProcessNoise::default(),
            max_substep: 0.01,
        }
    }

    #[test]
    fn chi_square_quantiles_match_tables() {
        assert!((chi_square_quantile(0.95, 1) - 3.841).abs() < 2e-3);
        assert!((chi_square_quantile(0.99, 2) - 9.210).abs() < 2e-3);
        assert!((chi_square_quantile(0.999, 3) - 16.266).abs() < 5e-3);
        assert!((chi_square_quantile(0.95, 3) - 7.815).abs() < 2e-3);
    }

    #[test]
    fn straight_constant_speed_prediction_is_exact() {
        let m = model(SlipEstimation::Off);
        let mut q = StateVec::zeros();
        q[V] = 0.5;
        let q1 = m.step(&q, 2.0, &ImuInput::default(), 0.0);
        assert!((q1[X] - 1.0).abs() < 1e-12 && q1[Y].abs() < 1e-12);
    }

    #[test]
    fn jacobian_matches_analytic_entries() {
        let m = model(SlipEstimation::Model);
        let mut q = StateVec::zeros();
        q[THETA] = 0.4;
        q[V] = 0.8;
        let dt = 1e-3;
        let phi = m.jacobian(&q, dt, &ImuInput::default(), 0.0);
        // ∂x/∂θ ≈ −v sinθ dt, ∂x/∂v ≈ cosθ dt, ∂θ/∂ω ≈ dt, ∂x/∂s ≈ −v cosθ dt
        assert!((phi[(X, THETA)] + 0.8 * 0.4f64.sin() * dt).abs() < 1e-6);
        assert!((phi[(X, V)] - 0.4f64.cos() * dt).abs() < 1e-6);
        assert!((phi[(THETA, OMEGA)] - dt).abs() < 1e-6);
        assert!((phi[(X, SLIP_RATIO)] + 0.8 * 0.4f64.cos() * dt).abs() < 1e-5);
        assert!((phi[(SLIP_RATIO, SLIP_RATIO)] - (1.0 - dt / 0.25)).abs() < 1e-5);
    }

    #[test]
    fn transition_matrix_matches_the_discrete_jacobian() {
        let m = model(SlipEstimation::Model);
        let q = StateVec::from([
            0.3, -0.2, 0.7, 0.8, 1.1, 0.05, -0.03, 0.4, 0.01, 0.0, 0.0, 0.0, 0.0,
        ]);
        for dt in [0.01, 0.05] {
            let i = ImuInput::default();
            let (y, phi) = m.step_with_jacobian(&q, dt, &i, 0.0);
            assert!((y - m.step(&q, dt, &i, 0.0)).norm() < 1e-14);
            let num = m.jacobian(&q, dt, &i, 0.0);
            assert!(
                (phi - num).abs().max() < 1e-5,
                "{}",
                (phi - num).abs().max()
            );
        }
    }

    /// `inertial`: the pose integrates the ground velocity, which integrates the held
    /// or interpolated accelerometer reading (RK4 is exact on these polynomials).
    #[test]
    fn inertial_prediction_integrates_the_accelerometer() {
        let m = model(SlipEstimation::Inertial);
        let q = StateVec::zeros();
        let dt = 0.2;
        // held: 1 m/s² forward for 0.2 s
        let mut held = ImuInput::default();
        held.record([1.0, 0.0, 0.0], 0.0);
        let y = m.step(&q, dt, &held, 0.0);
        assert!((y[GROUND_U] - 0.2).abs() < 1e-12 && (y[X] - 0.02).abs() < 1e-12);
        // first-order hold: from 0 to 1 m/s² over the interval
        let mut ramp = ImuInput::default();
        ramp.record([0.0, 0.0, 0.0], 0.0);
        ramp.next = Some(([1.0, 0.0, 0.0], dt));
        let y = m.step(&q, dt, &ramp, 0.0);
        assert!((y[GROUND_U] - 0.1).abs() < 1e-12, "{}", y[GROUND_U]);
        assert!((y[X] - dt * dt / 6.0).abs() < 1e-12, "{}", y[X]);
        // a bias is subtracted: reading 1 with bias 1 is no acceleration
        let mut biased = q;
        biased[ACCEL_BIAS_X] = 1.0;
        let y = m.step(&biased, dt, &held, 0.0);
        assert!(y[GROUND_U].abs() < 1e-12);
        // a stale reading is not integrated
        let y = m.step(&q, dt, &held, INPUT_STALE_S + 0.01);
        assert_eq!(y[GROUND_U], 0.0);
    }

    /// `inertial` on a circle: the gyro turns the heading, the centripetal specific force
    /// `a_y = r·u` keeps the velocity along it (radius `u/r`); without it the body slides
    /// straight on while it turns.
    #[test]
    fn inertial_prediction_follows_a_circle_and_a_slide() {
        let m = model(SlipEstimation::Inertial);
        let (u, r, dt) = (1.0, 0.5, 0.2);
        let mut q = StateVec::zeros();
        q[GROUND_U] = u;
        let mut circle = ImuInput::default();
        circle.record([0.0, r * u, r], 0.0);
        let y = m.step(&q, dt, &circle, 0.0);
        let (rad, th) = (u / r, r * dt);
        assert!((y[THETA] - th).abs() < 1e-12);
        assert!((y[X] - rad * th.sin()).abs() < 1e-9, "{}", y[X]);
        assert!((y[Y] - rad * (1.0 - th.cos())).abs() < 1e-9, "{}", y[Y]);
        assert!((y[GROUND_U] - u).abs() < 1e-9 && y[GROUND_W].abs() < 1e-9);
        let mut slide = ImuInput::default();
        slide.record([0.0, 0.0, r], 0.0);
        let y = m.step(&q, dt, &slide, 0.0);
        assert!((y[X] - u * dt).abs() < 1e-9 && y[Y].abs() < 1e-9, "{y:?}");
        assert!((y[GROUND_W] + u * th.sin()).abs() < 1e-9);
    }

    /// `inertial` reports the wheel-referenced speed `u/(1 − s)`, the wheels' turn rate
    /// `r/(1 − e)` and the slip angle `atan2(w, |u|)`, and its transition matrix is the
    /// discrete map's Jacobian.
    #[test]
    fn inertial_reports_wheel_speeds_and_the_slip_angle() {
        let m = model(SlipEstimation::Inertial);
        let mut q = StateVec::zeros();
        q[GROUND_U] = 0.9;
        q[GROUND_W] = 0.09;
        q[YAW_RATE] = 0.8;
        q[SLIP_RATIO] = 0.1;
        q[YAW_SLIP] = 0.2;
        let r = m.reported(&q);
        assert!((r[3] - 1.0).abs() < 1e-12 && (r[4] - 1.0).abs() < 1e-12);
        assert!((r[6] - 0.1f64.atan()).abs() < 1e-12);
        let o = m.h_odometry(&q, 0.0);
        assert!((o[0] - 1.0).abs() < 1e-12 && (o[1] - 1.0).abs() < 1e-12);
        let mut i = ImuInput::default();
        i.record([0.3, 0.5, 0.7], 0.0);
        let (y, phi) = m.step_with_jacobian(&q, 0.05, &i, 0.0);
        assert!((y - m.step(&q, 0.05, &i, 0.0)).norm() < 1e-14);
        let num = m.jacobian(&q, 0.05, &i, 0.0);
        assert!(
            (phi - num).abs().max() < 1e-5,
            "{}",
            (phi - num).abs().max()
        );
    }

    #[test]
    fn update_pulls_toward_measurement_and_gate_rejects() {
        let m = model(SlipEstimation::Model);
        let mut f = Ekf::new(StateVec::zeros(), Cov::identity(), 0.0);
        let r = SMatrix::<f64, 3, 3>::identity() * 1e-4;
        let z = SVector::<f64, 3>::new(0.1, -0.1, 0.05);
        let o = f.update(&z, |q| m.h_pose(q), &r, &[2], None);
        assert!(o.accepted);
        assert!((f.x[X] - 0.1).abs() < 1e-3 && (f.x[Y] + 0.1).abs() < 1e-3);
        let far = SVector::<f64, 3>::new(10.0, 0.0, 0.0);
        let before = f;
        let o = f.update(&far, |q| m.h_pose(q), &r, &[2], Some(16.27));
        assert!(!o.accepted && o.nis > 16.27);
        assert_eq!(f, before);
    }
}
