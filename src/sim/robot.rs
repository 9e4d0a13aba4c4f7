//! [`SimRobot`]: a differential-drive robot with motor lag, wheel slip and sensors.
//!
//! **Commands.** `step(cmd_v, cmd_omega, dt)` takes a wheel-referenced command
//! `(v, ω)` (m/s, rad/s), converts it to wheel speed targets
//! `ω_{L,R}* = (v ∓ ω b/2)/r` (scaled down together if either exceeds
//! `max_wheel_speed`, so the curvature is kept), and the wheels follow with a
//! first-order motor lag `ω̇_i = (ω_i* − ω_i)/τ_m`.
//!
//! **Motion.** The slip-augmented kinematics and the slip propagation model of
//! [`crate::estimate::slip`] with the wheel acceleration `v̇ = r(ω̇_R + ω̇_L)/2` driving the
//! slip ratio. Integrated with RK4 in sub-steps of at most `max_substep`.
//!
//! **Time.** The robot's clock starts at 0 and advances by each `dt` (clamped to
//! `[0, MAX_STEP]`); non-finite commands or `dt` mean "stop" / "no time passes".

use super::sensors::{BodySample, SensorFrame, SensorParams, SensorSuite};
use crate::error::{positive, ValidationError};
use crate::estimate::slip::{body_acceleration, pose_rate, SlipModel};
use crate::estimate::RobotGeometry;
use crate::model::unicycle::rk4_step;
use crate::model::{wrap_angle, State};
use serde::{Deserialize, Serialize};

/// Longest time one `step` advances, s.
pub const MAX_STEP: f64 = 5.0;

/// Wheel speed targets `(ω_L, ω_R)` for a wheel-referenced command, scaled together
/// below `max_wheel_speed` (the curvature is kept); a non-finite command stops.
pub(crate) fn wheel_targets(
    geometry: &RobotGeometry,
    max_wheel_speed: f64,
    cmd_v: f64,
    cmd_omega: f64,
) -> (f64, f64) {
    let (cv, cw) = if cmd_v.is_finite() && cmd_omega.is_finite() {
        (cmd_v, cmd_omega)
    } else {
        (0.0, 0.0)
    };
    let (mut l, mut r) = geometry.wheels_from_body(cv, cw);
    let peak = l.abs().max(r.abs());
    if peak > max_wheel_speed {
        let k = max_wheel_speed / peak;
        l *= k;
        r *= k;
    }
    (l, r)
}

/// A step's length clamped to `[0, MAX_STEP]` (non-finite: 0).
pub(crate) fn step_length(dt: f64) -> f64 {
    if dt.is_finite() {
        dt.clamp(0.0, MAX_STEP)
    } else {
        0.0
    }
}

/// `(count, length)` of the equal RK4 sub-steps of at most `max_substep` in `dt`.
pub(crate) fn substeps(dt: f64, max_substep: f64) -> (usize, f64) {
    let n = (dt / max_substep).ceil().max(1.0) as usize;
    (n, dt / n as f64)
}

/// Parameters of the simulated robot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SimParams {
    pub geometry: RobotGeometry,
    /// The surface's slip behaviour.
    pub slip: SlipModel,
    /// Motor time constant `τ_m`, s (default 0.06; at least 1 ms).
    pub motor_time_constant: f64,
    /// Largest wheel angular speed, rad/s (default 40, i.e. 1.4 m/s at r = 0.035 m).
    pub max_wheel_speed: f64,
    /// Largest RK4 sub-step, s (default 0.005).
    pub max_substep: f64,
    pub sensors: SensorParams,
}

impl Default for SimParams {
    fn default() -> Self {
        Self {
            geometry: RobotGeometry::default(),
            slip: SlipModel::default(),
            motor_time_constant: 0.06,
            max_wheel_speed: 40.0,
            max_substep: 0.005,
            sensors: SensorParams::default(),
        }
    }
}

impl SimParams {
    /// Checks every parameter.
    ///
    /// # Errors
    /// [`ValidationError`] naming e.g. `geometry.wheel_radius`, `slip.tau_ratio`,
    /// `sensors.camera.rate_hz`.
    pub fn validate(&self) -> Result<(), ValidationError> {
        self.geometry.validate().map_err(|e| e.within("geometry"))?;
        self.slip.validate().map_err(|e| e.within("slip"))?;
        crate::error::in_range("motor_time_constant", self.motor_time_constant, 1e-3, 10.0)?;
        positive("max_wheel_speed", self.max_wheel_speed)?;
        crate::error::in_range("max_substep", self.max_substep, 1e-5, 0.1)?;
        self.sensors.validate().map_err(|e| e.within("sensors"))?;
        Ok(())
    }
}

/// The true state of the simulated robot (for scoring estimators).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TruthState {
    /// Time, s.
    pub t: f64,
    pub x: f64,
    pub y: f64,
    /// Heading, wrapped to (−π, π].
    pub theta: f64,
    /// Wheel-referenced speed `r(ω_R + ω_L)/2`, m/s.
    pub v: f64,
    /// Wheel-referenced turn rate `r(ω_R − ω_L)/b`, rad/s.
    pub omega: f64,
    pub slip_ratio: f64,
    pub slip_angle: f64,
    /// Ground speed `v(1 − s)`, m/s.
    pub ground_speed: f64,
    /// Yaw rate `ω(1 − s)`, rad/s.
    pub yaw_rate: f64,
    /// Wheel angular speeds, rad/s.
    pub wheel_left: f64,
    pub wheel_right: f64,
    /// Current gyro bias, rad/s.
    pub gyro_bias: f64,
}

impl TruthState {
    /// The unicycle part as a [`State`].
    pub fn state(&self) -> State {
        State {
            x: self.x,
            y: self.y,
            theta: self.theta,
            v: self.v,
            omega: self.omega,
        }
    }
}

// Integration state layout.
const X: usize = 0;
const Y: usize = 1;
const TH: usize = 2;
const WL: usize = 3;
const WR: usize = 4;
const S: usize = 5;
const B: usize = 6;
const PL: usize = 7;
const PR: usize = 8;
const N: usize = 9;

/// The simulated robot. See the module docs.
#[derive(Debug, Clone)]
pub struct SimRobot {
    params: SimParams,
    q: [f64; N],
    t: f64,
    target: (f64, f64),
    sensors: SensorSuite,
}

impl SimRobot {
    /// A robot at `initial` (its `v`, `omega` set the initial wheel speeds) at time 0,
    /// with the sensors' random streams seeded by `seed`. Invalid parameters are replaced
    /// by the defaults (call [`SimParams::validate`] first to report them).
    pub fn new(params: SimParams, initial: State, seed: u64) -> Self {
        let params = if params.validate().is_ok() {
            params
        } else {
            SimParams::default()
        };
        let initial = if initial.validate().is_ok() {
            initial
        } else {
            State::default()
        };
        let (wl, wr) = params.geometry.wheels_from_body(initial.v, initial.omega);
        let mut q = [0.0; N];
        q[X] = initial.x;
        q[Y] = initial.y;
        q[TH] = initial.theta;
        q[WL] = wl;
        q[WR] = wr;
        Self {
            params,
            q,
            t: 0.0,
            target: (wl, wr),
            sensors: SensorSuite::new(params.sensors, seed),
        }
    }

    /// The parameters in use.
    pub fn params(&self) -> &SimParams {
        &self.params
    }

    /// The robot's clock, s.
    pub fn time(&self) -> f64 {
        self.t
    }

    /// Applies the command `(cmd_v, cmd_omega)` (wheel-referenced, m/s and rad/s) for
    /// `dt` seconds and returns what the sensors report at the end of the step. A
    /// non-finite command stops the wheels; a non-finite or negative `dt` passes no time.
    pub fn step(&mut self, cmd_v: f64, cmd_omega: f64, dt: f64) -> SensorFrame {
        let p = &self.params;
        self.target = wheel_targets(&p.geometry, p.max_wheel_speed, cmd_v, cmd_omega);
        let dt = step_length(dt);
        if dt > 0.0 {
            let (n, h) = substeps(dt, self.params.max_substep);
            for _ in 0..n {
                let rhs = |_t: f64, q: &[f64; N]| self.rhs(q);
                self.q = rk4_step(rhs, self.t, &self.q, h);
                self.t += h;
            }
            self.sensors.drift(dt);
        }
        self.sample_sensors()
    }

    /// The true state now.
    pub fn truth(&self) -> TruthState {
        let q = &self.q;
        let g = &self.params.geometry;
        let (v, w) = g.body_from_wheels(q[WL], q[WR]);
        TruthState {
            t: self.t,
            x: q[X],
            y: q[Y],
            theta: wrap_angle(q[TH]),
            v,
            omega: w,
            slip_ratio: q[S],
            slip_angle: q[B],
            ground_speed: v * (1.0 - q[S]),
            yaw_rate: w * (1.0 - q[S]),
            wheel_left: q[WL],
            wheel_right: q[WR],
            gyro_bias: self.sensors.gyro_bias(),
        }
    }

    /// Time derivative of the integration state under the current wheel targets.
    fn rhs(&self, q: &[f64; N]) -> [f64; N] {
        let p = &self.params;
        let g = &p.geometry;
        let tau = p.motor_time_constant;
        let dwl = (self.target.0 - q[WL]) / tau;
        let dwr = (self.target.1 - q[WR]) / tau;
        let (v, w) = g.body_from_wheels(q[WL], q[WR]);
        let (accel, _) = g.body_from_wheels(dwl, dwr);
        let pr = pose_rate(q[TH], v, w, q[S], q[B]);
        let (ds, db) = p.slip.slip_rate(v, accel, w, q[S], q[B]);
        [pr[0], pr[1], pr[2], dwl, dwr, ds, db, q[WL], q[WR]]
    }

    fn sample_sensors(&mut self) -> SensorFrame {
        let q = self.q;
        let d = self.rhs(&q);
        let g = &self.params.geometry;
        let (v, w) = g.body_from_wheels(q[WL], q[WR]);
        let (accel, _) = g.body_from_wheels(d[WL], d[WR]);
        let (s, b) = (q[S], q[B]);
        let body = BodySample {
            t: self.t,
            x: q[X],
            y: q[Y],
            theta: q[TH],
            wheel_angle: (q[PL], q[PR]),
            wheel_speed: (q[WL], q[WR]),
            specific_force: body_acceleration(v, accel, w, s, b, d[S], d[B]),
            yaw_rate: w * (1.0 - s),
        };
        self.sensors.sample(&body)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reproducible_with_the_same_seed() {
        let run = |seed| {
            let mut r = SimRobot::new(SimParams::default(), State::default(), seed);
            let mut frames = Vec::new();
            for k in 0..200 {
                frames.push(r.step(0.5, 0.3 * (k as f64 * 0.05).sin(), 0.01));
            }
            (frames, r.truth())
        };
        assert_eq!(run(7), run(7));
        assert_ne!(run(7).0, run(8).0);
    }

    #[test]
    fn no_slip_straight_run_matches_unicycle() {
        let mut p = SimParams::default();
        p.slip.ratio_per_accel = 0.0;
        p.slip.ratio_per_speed = 0.0;
        p.sensors = SensorParams::ideal();
        let init = State {
            v: 0.5,
            ..State::default()
        };
        let mut r = SimRobot::new(p, init, 1);
        for _ in 0..100 {
            r.step(0.5, 0.0, 0.01);
        }
        let t = r.truth();
        assert!((t.x - 0.5).abs() < 1e-9 && t.y.abs() < 1e-12, "{t:?}");
    }

    #[test]
    fn sensors_run_at_their_rates_and_camera_is_late() {
        let mut r = SimRobot::new(SimParams::default(), State::default(), 3);
        let (mut wheels, mut imu, mut poses) = (0, 0, 0);
        for _ in 0..1000 {
            let f = r.step(0.4, 0.5, 0.01);
            wheels += f.wheels.is_some() as usize;
            imu += f.imu.is_some() as usize;
            if let Some(p) = f.pose {
                poses += 1;
                assert!((f.t - p.t_capture - 0.05).abs() < 0.011);
            }
        }
        assert!((495..=501).contains(&wheels), "{wheels}");
        assert!((995..=1001).contains(&imu), "{imu}");
        assert!((80..=100).contains(&poses), "{poses}");
    }

    #[test]
    fn encoder_speeds_are_whole_ticks_over_the_sample_period() {
        let mut r = SimRobot::new(SimParams::default(), State::default(), 4);
        let enc = r.params().sensors.encoder;
        let tick = std::f64::consts::TAU / enc.ticks_per_rev as f64;
        let (mut readings, mut last_t) = (0, 0.0);
        for k in 0..300 {
            let f = r.step(0.3 + 0.001 * k as f64, 0.4, 0.01);
            if let Some(w) = f.wheels {
                readings += 1;
                let elapsed = f.t - last_t;
                last_t = f.t;
                for speed in [w.left, w.right] {
                    let ticks = speed * elapsed / tick;
                    assert!((ticks - ticks.round()).abs() < 1e-6, "{ticks} ticks");
                }
            }
        }
        assert!(readings > 100);
    }

    #[test]
    fn imu_bias_drifts_and_noise_is_added() {
        let mut r = SimRobot::new(SimParams::default(), State::default(), 5);
        let b0 = r.truth().gyro_bias;
        assert!(b0 != 0.0, "initial bias drawn");
        let mut wz = Vec::new();
        for _ in 0..1000 {
            if let Some(i) = r.step(0.0, 0.0, 0.01).imu {
                wz.push(i.wz);
            }
        }
        // at rest the gyro reads bias + noise: spread around the drifting bias
        let b1 = r.truth().gyro_bias;
        assert!(b1 != b0, "bias random walk");
        let mean = wz.iter().sum::<f64>() / wz.len() as f64;
        let std = (wz.iter().map(|w| (w - mean).powi(2)).sum::<f64>() / wz.len() as f64).sqrt();
        assert!(
            (mean - 0.5 * (b0 + b1)).abs() < 0.01,
            "{mean} vs {b0}..{b1}"
        );
        assert!(std > 0.5 * r.params().sensors.imu.gyro_noise_std, "{std}");
    }

    #[test]
    fn slip_builds_up_when_accelerating() {
        let mut r = SimRobot::new(SimParams::default(), State::default(), 3);
        r.step(1.0, 0.0, 0.1);
        assert!(r.truth().slip_ratio > 0.0);
        let f = r.step(f64::NAN, 0.0, f64::INFINITY);
        assert_eq!(f.t, r.time());
    }
}
