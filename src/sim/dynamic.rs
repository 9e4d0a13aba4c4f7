//! [`DynamicRobot`]: a rigid-body differential-drive robot on a floor whose friction
//! varies with position — the independent truth model the observers are scored on.
//! Nothing here uses [`crate::estimate::slip`]: slip *emerges* from motor torques, tyre
//! forces and inertia.
//!
//! **Body.** Planar rigid body of mass `m` and yaw inertia `I` (about the centre of
//! mass, which sits `d` ahead of the wheel axle). The reference point (camera marker,
//! IMU, reported pose) is the axle centre; its body-frame velocity is `(u, w)` (forward,
//! left) and the yaw rate `r`. With the wheel forces `F_{x,i}`, `F_{y,i}` at the
//! contacts `(0, ±b/2)` and the floor's resistance `F_res` at the axle:
//!
//! ```text
//! m (u̇ − r (w + r d)) = F_xL + F_xR + F_res
//! m (ẇ + d ṙ + r u)   = F_yL + F_yR
//! I ṙ                 = (b/2)(F_xR − F_xL) − d (F_yL + F_yR)
//! ```
//!
//! (a free caster carries the rest of the weight and no side force).
//!
//! **Motors.** Each wheel is driven by a DC motor (torque constant = back-EMF constant
//! `k` at the wheel, winding resistance `R`, supply `V_max`) under a PI speed loop:
//! `V = clamp(K_p e + K_i ∫e, ±V_max)`, `e = ω* − ω` (the integral is frozen while the
//! voltage saturates), torque `τ = k (V − k ω)/R`; the wheel `J ω̇ = τ − r F_x − c ω`.
//! The targets `ω*_{L,R} = (v ∓ ω b/2)/r` come from the wheel-referenced command (scaled
//! together below `max_wheel_speed`).
//!
//! **Tyres.** Longitudinal slip `κ` and lateral slip `α` (tangent of the slip angle) of
//! each wheel follow first-order relaxation (relaxation length `σ`):
//! `σ κ̇ = (r ω − u_i) − |u_i| κ`, `σ α̇ = w − |u_i| α`, with `u_i = u ∓ r b/2` the
//! contact's forward speed (steady state: `κ = (rω − u_i)/|u_i|`, `α = w/|u_i|`). The
//! force is a Pacejka magic formula on the combined slip
//! `ρ = √(κ² + (B_y α / B_x)²)`: `F = μ N sin(C atan(B_x ρ))`, split
//! `F_x = F κ/ρ`, `F_y = −F (B_y α/B_x)/ρ`, with `μ` the floor's friction at that
//! wheel's contact point and `N` the wheel's load.
//!
//! **Floor.** [`Floor`]: a base friction `μ` and rolling resistance `c_rr` (loose
//! ground, a resistance `−c_rr m g tanh(u/0.01)` on the body), changed inside
//! rectangular [`FrictionZone`]s — abruptly at the edge (`ramp = 0`, a patch) or
//! linearly over `ramp` metres inside it (a ramp in μ).
//!
//! **Truth reported.** The slip ratio `s = (v − u)/v` (`v = r(ω_R + ω_L)/2`, the
//! denominator kept at least 0.05 m/s) and slip angle `β = atan2(w, max(|u|, 0.05))`,
//! so the kinematic definitions (ground speed `v(1 − s)`, velocity direction `θ + β`)
//! hold at the reference point; the yaw rate is `r` itself (not `ω(1 − s)`).
//!
//! Integrated with RK4 in sub-steps of at most `max_substep` (1 ms by default: the
//! tyre-wheel modes are fast). The same [`SensorSuite`] as [`super::SimRobot`] produces
//! the readings.

use super::robot::{step_length, substeps, wheel_targets, TruthState};
use super::sensors::{BodySample, SensorFrame, SensorParams, SensorSuite};
use super::Plant;
use crate::error::{in_range, non_negative, positive, ValidationError};
use crate::estimate::RobotGeometry;
use crate::model::unicycle::rk4_step;
use crate::model::{wrap_angle, State};
use serde::{Deserialize, Serialize};

/// Standard gravity, m/s².
const G: f64 = 9.81;
/// Speed below which the reported slip ratio / angle use this floor, m/s.
const SLIP_SPEED_FLOOR: f64 = 0.05;

/// A rectangle of the floor with its own friction and rolling resistance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FrictionZone {
    /// Extent, m.
    pub x_min: f64,
    pub x_max: f64,
    pub y_min: f64,
    pub y_max: f64,
    /// Friction coefficient inside.
    pub mu: f64,
    /// Rolling resistance coefficient inside.
    pub rolling_resistance: f64,
    /// Width of the linear transition inside the edges, m (0: abrupt).
    pub ramp: f64,
}

impl FrictionZone {
    /// How much of the zone's value applies at `(x, y)`, in `[0, 1]`.
    pub fn weight(&self, x: f64, y: f64) -> f64 {
        let inside = (x - self.x_min)
            .min(self.x_max - x)
            .min(y - self.y_min)
            .min(self.y_max - y);
        if inside < 0.0 {
            0.0
        } else if self.ramp <= 0.0 {
            1.0
        } else {
            (inside / self.ramp).min(1.0)
        }
    }
}

/// Friction over the floor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Floor {
    /// Friction coefficient outside every zone (default 0.8, rubber on a dry floor).
    pub mu: f64,
    /// Rolling resistance outside every zone (default 0.02).
    pub rolling_resistance: f64,
    /// Zones, applied in order (a later zone blends over an earlier one).
    pub zones: Vec<FrictionZone>,
}

impl Default for Floor {
    fn default() -> Self {
        Self {
            mu: 0.8,
            rolling_resistance: 0.02,
            zones: Vec::new(),
        }
    }
}

impl Floor {
    /// `(μ, c_rr)` at `(x, y)`.
    pub fn at(&self, x: f64, y: f64) -> (f64, f64) {
        let (mut mu, mut rr) = (self.mu, self.rolling_resistance);
        for z in &self.zones {
            let k = z.weight(x, y);
            mu += k * (z.mu - mu);
            rr += k * (z.rolling_resistance - rr);
        }
        (mu, rr)
    }

    /// The studies' floor: dry (μ 0.8) with a polished, dusty patch `3 ≤ x ≤ 5`
    /// (μ 0.2, c_rr 0.08, abrupt edges), a ramp down to μ 0.3 over `7 ≤ x ≤ 10` (1 m
    /// transitions) and a slippery band `y ≥ 0.6` (μ 0.25, c_rr 0.06, abrupt).
    pub fn patchy() -> Self {
        let zone = |x_min, x_max, y_min, y_max, mu, rolling_resistance, ramp| FrictionZone {
            x_min,
            x_max,
            y_min,
            y_max,
            mu,
            rolling_resistance,
            ramp,
        };
        Self {
            zones: vec![
                zone(3.0, 5.0, -50.0, 50.0, 0.2, 0.08, 0.0),
                zone(7.0, 10.0, -50.0, 50.0, 0.3, 0.05, 1.0),
                zone(-50.0, 50.0, 0.6, 50.0, 0.25, 0.06, 0.0),
            ],
            ..Self::default()
        }
    }

    /// Checks the coefficients.
    ///
    /// # Errors
    /// [`ValidationError`] naming `mu`, `rolling_resistance`, `zones[i].mu`, ...
    pub fn validate(&self) -> Result<(), ValidationError> {
        in_range("mu", self.mu, 0.01, 3.0)?;
        in_range("rolling_resistance", self.rolling_resistance, 0.0, 1.0)?;
        for (i, z) in self.zones.iter().enumerate() {
            let f = |e: ValidationError| e.within(&format!("zones[{i}]"));
            in_range("mu", z.mu, 0.01, 3.0).map_err(f)?;
            in_range("rolling_resistance", z.rolling_resistance, 0.0, 1.0).map_err(f)?;
            non_negative("ramp", z.ramp).map_err(f)?;
            for (n, v) in [
                ("x_min", z.x_min),
                ("x_max", z.x_max),
                ("y_min", z.y_min),
                ("y_max", z.y_max),
            ] {
                crate::error::finite(n, v).map_err(f)?;
            }
        }
        Ok(())
    }
}

/// DC motor and its speed loop (values at the wheel, gearbox included).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MotorParams {
    /// Torque constant = back-EMF constant, N·m/A = V·s/rad (default 0.25).
    pub constant: f64,
    /// Winding resistance, Ω (default 2).
    pub resistance: f64,
    /// Supply voltage, V (default 12).
    pub supply: f64,
    /// Proportional gain of the speed loop, V per rad/s (default 1).
    pub speed_p: f64,
    /// Integral gain of the speed loop, V per rad (default 20).
    pub speed_i: f64,
    /// Wheel + rotor inertia at the wheel, kg·m² (default 4e-4).
    pub inertia: f64,
    /// Bearing viscous friction, N·m·s/rad (default 1e-4).
    pub friction: f64,
}

impl Default for MotorParams {
    fn default() -> Self {
        Self {
            constant: 0.25,
            resistance: 2.0,
            supply: 12.0,
            speed_p: 1.0,
            speed_i: 20.0,
            inertia: 4e-4,
            friction: 1e-4,
        }
    }
}

/// Tyre force law (magic formula on combined slip) and relaxation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TyreParams {
    /// Longitudinal stiffness factor `B_x` (default 10).
    pub stiffness_long: f64,
    /// Lateral stiffness factor `B_y` (default 7).
    pub stiffness_lat: f64,
    /// Shape factor `C` (default 1.5).
    pub shape: f64,
    /// Relaxation length `σ`, m (default 0.01).
    pub relaxation_length: f64,
}

impl Default for TyreParams {
    fn default() -> Self {
        Self {
            stiffness_long: 10.0,
            stiffness_lat: 7.0,
            shape: 1.5,
            relaxation_length: 0.01,
        }
    }
}

/// Parameters of [`DynamicRobot`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DynamicParams {
    pub geometry: RobotGeometry,
    /// Mass, kg (default 3).
    pub mass: f64,
    /// Yaw inertia about the centre of mass, kg·m² (default 0.025).
    pub yaw_inertia: f64,
    /// Centre of mass ahead of the axle, m (default 0.03).
    pub com_ahead: f64,
    /// Share of the weight on the driven wheels (default 0.8; the caster takes the rest).
    pub axle_load_share: f64,
    pub motor: MotorParams,
    pub tyre: TyreParams,
    pub floor: Floor,
    /// Largest wheel angular speed commanded, rad/s (default 40).
    pub max_wheel_speed: f64,
    /// Largest RK4 sub-step, s (default 0.001).
    pub max_substep: f64,
    pub sensors: SensorParams,
}

impl Default for DynamicParams {
    fn default() -> Self {
        Self {
            geometry: RobotGeometry::default(),
            mass: 3.0,
            yaw_inertia: 0.025,
            com_ahead: 0.03,
            axle_load_share: 0.8,
            motor: MotorParams::default(),
            tyre: TyreParams::default(),
            floor: Floor::default(),
            max_wheel_speed: 40.0,
            max_substep: 0.001,
            sensors: SensorParams::default(),
        }
    }
}

impl DynamicParams {
    /// Checks every parameter.
    ///
    /// # Errors
    /// [`ValidationError`] naming e.g. `mass`, `motor.resistance`, `floor.zones[0].mu`.
    pub fn validate(&self) -> Result<(), ValidationError> {
        self.geometry.validate().map_err(|e| e.within("geometry"))?;
        positive("mass", self.mass)?;
        positive("yaw_inertia", self.yaw_inertia)?;
        in_range("com_ahead", self.com_ahead, -0.5, 0.5)?;
        in_range("axle_load_share", self.axle_load_share, 0.05, 1.0)?;
        let m = &self.motor;
        let f = |e: ValidationError| e.within("motor");
        positive("constant", m.constant).map_err(f)?;
        positive("resistance", m.resistance).map_err(f)?;
        positive("supply", m.supply).map_err(f)?;
        non_negative("speed_p", m.speed_p).map_err(f)?;
        non_negative("speed_i", m.speed_i).map_err(f)?;
        positive("inertia", m.inertia).map_err(f)?;
        non_negative("friction", m.friction).map_err(f)?;
        let t = &self.tyre;
        let f = |e: ValidationError| e.within("tyre");
        positive("stiffness_long", t.stiffness_long).map_err(f)?;
        positive("stiffness_lat", t.stiffness_lat).map_err(f)?;
        in_range("shape", t.shape, 0.1, 2.0).map_err(f)?;
        in_range("relaxation_length", t.relaxation_length, 1e-4, 1.0).map_err(f)?;
        self.floor.validate().map_err(|e| e.within("floor"))?;
        positive("max_wheel_speed", self.max_wheel_speed)?;
        in_range("max_substep", self.max_substep, 1e-5, 0.005)?;
        self.sensors.validate().map_err(|e| e.within("sensors"))?;
        Ok(())
    }
}

// Integration state layout.
const X: usize = 0;
const Y: usize = 1;
const TH: usize = 2;
const U: usize = 3;
const W: usize = 4;
const R: usize = 5;
const WL: usize = 6;
const WR: usize = 7;
const KL: usize = 8;
const KR: usize = 9;
const AL: usize = 10;
const AR: usize = 11;
const IL: usize = 12;
const IR: usize = 13;
const PL: usize = 14;
const PR: usize = 15;
const N: usize = 16;

/// The rigid-body robot. See the module docs.
#[derive(Debug, Clone)]
pub struct DynamicRobot {
    params: DynamicParams,
    q: [f64; N],
    t: f64,
    target: (f64, f64),
    sensors: SensorSuite,
}

/// Wheel and body forces at one state.
struct Forces {
    /// `(F_xL, F_xR, F_yL, F_yR)`, N.
    wheel: [f64; 4],
    /// Motor torques `(τ_L, τ_R)`, N·m.
    torque: (f64, f64),
    /// Whether each speed loop's voltage saturates.
    saturated: (bool, bool),
    /// Floor resistance on the body, N.
    resistance: f64,
}

impl DynamicRobot {
    /// A robot at `initial` (its `v`, `omega` set the wheel and body speeds, no slip) at
    /// time 0, the sensors seeded by `seed`. Invalid parameters are replaced by the
    /// defaults (call [`DynamicParams::validate`] first to report them).
    pub fn new(params: DynamicParams, initial: State, seed: u64) -> Self {
        let params = if params.validate().is_ok() {
            params
        } else {
            DynamicParams::default()
        };
        let initial = if initial.validate().is_ok() {
            initial
        } else {
            State::default()
        };
        let g = params.geometry;
        let (wl, wr) = g.wheels_from_body(initial.v, initial.omega);
        let m = params.motor;
        let mut q = [0.0; N];
        q[X] = initial.x;
        q[Y] = initial.y;
        q[TH] = initial.theta;
        q[U] = initial.v;
        q[R] = initial.omega;
        q[WL] = wl;
        q[WR] = wr;
        if m.speed_i > 0.0 {
            // the integral holding the back-EMF of the initial speed
            q[IL] = m.constant * wl / m.speed_i;
            q[IR] = m.constant * wr / m.speed_i;
        }
        let sensors = SensorSuite::new(params.sensors, seed);
        Self {
            params,
            q,
            t: 0.0,
            target: (wl, wr),
            sensors,
        }
    }

    /// The parameters in use.
    pub fn params(&self) -> &DynamicParams {
        &self.params
    }

    /// `(μ, c_rr)` under the left and the right wheel now.
    pub fn friction_under_wheels(&self) -> ((f64, f64), (f64, f64)) {
        let (l, r) = self.contacts(&self.q);
        (
            self.params.floor.at(l.0, l.1),
            self.params.floor.at(r.0, r.1),
        )
    }

    /// World positions of the left and right contact points.
    fn contacts(&self, q: &[f64; N]) -> ((f64, f64), (f64, f64)) {
        let h = 0.5 * self.params.geometry.track_width;
        let (sn, cs) = q[TH].sin_cos();
        (
            (q[X] - h * sn, q[Y] + h * cs),
            (q[X] + h * sn, q[Y] - h * cs),
        )
    }

    fn forces(&self, q: &[f64; N]) -> Forces {
        let p = &self.params;
        let m = p.motor;
        let ty = p.tyre;
        let load = 0.5 * p.axle_load_share * p.mass * G;
        let (cl, cr) = self.contacts(q);
        let (mu_l, rr_l) = p.floor.at(cl.0, cl.1);
        let (mu_r, rr_r) = p.floor.at(cr.0, cr.1);
        let tyre = |kappa: f64, alpha: f64, mu: f64| -> (f64, f64) {
            let lat = ty.stiffness_lat / ty.stiffness_long * alpha;
            let rho = kappa.hypot(lat);
            if rho < 1e-12 {
                return (0.0, 0.0);
            }
            let f = mu * load * (ty.shape * (ty.stiffness_long * rho).atan()).sin();
            (f * kappa / rho, -f * lat / rho)
        };
        let (fxl, fyl) = tyre(q[KL], q[AL], mu_l);
        let (fxr, fyr) = tyre(q[KR], q[AR], mu_r);
        let motor = |target: f64, omega: f64, integral: f64| -> (f64, bool) {
            let e = target - omega;
            let raw = m.speed_p * e + m.speed_i * integral;
            let volts = raw.clamp(-m.supply, m.supply);
            let torque = m.constant * (volts - m.constant * omega) / m.resistance;
            (torque, raw.abs() > m.supply)
        };
        let (tl, sl) = motor(self.target.0, q[WL], q[IL]);
        let (tr, sr) = motor(self.target.1, q[WR], q[IR]);
        let rr = 0.5 * (rr_l + rr_r);
        Forces {
            wheel: [fxl, fxr, fyl, fyr],
            torque: (tl, tr),
            saturated: (sl, sr),
            resistance: -rr * p.mass * G * (q[U] / 0.01).tanh(),
        }
    }

    /// Time derivative of the integration state under the current wheel targets.
    fn rhs(&self, q: &[f64; N]) -> [f64; N] {
        let p = &self.params;
        let (rw, h) = (p.geometry.wheel_radius, 0.5 * p.geometry.track_width);
        let (sigma, d) = (p.tyre.relaxation_length, p.com_ahead);
        let f = self.forces(q);
        let [fxl, fxr, fyl, fyr] = f.wheel;
        let (u, w, r) = (q[U], q[W], q[R]);
        let (sn, cs) = q[TH].sin_cos();
        let fy = fyl + fyr;
        let r_dot = (h * (fxr - fxl) - d * fy) / p.yaw_inertia;
        let w_dot = fy / p.mass - d * r_dot - r * u;
        let u_dot = (fxl + fxr + f.resistance) / p.mass + r * (w + r * d);
        let m = p.motor;
        let wl_dot = (f.torque.0 - rw * fxl - m.friction * q[WL]) / m.inertia;
        let wr_dot = (f.torque.1 - rw * fxr - m.friction * q[WR]) / m.inertia;
        let (ul, ur) = (u - r * h, u + r * h);
        let relax = |slip_speed: f64, contact: f64, state: f64| {
            (slip_speed - contact.abs() * state) / sigma
        };
        let il_dot = if f.saturated.0 {
            0.0
        } else {
            self.target.0 - q[WL]
        };
        let ir_dot = if f.saturated.1 {
            0.0
        } else {
            self.target.1 - q[WR]
        };
        [
            u * cs - w * sn,
            u * sn + w * cs,
            r,
            u_dot,
            w_dot,
            r_dot,
            wl_dot,
            wr_dot,
            relax(rw * q[WL] - ul, ul, q[KL]),
            relax(rw * q[WR] - ur, ur, q[KR]),
            relax(w, ul, q[AL]),
            relax(w, ur, q[AR]),
            il_dot,
            ir_dot,
            q[WL],
            q[WR],
        ]
    }

    fn sample_sensors(&mut self) -> SensorFrame {
        let q = self.q;
        let d = self.rhs(&q);
        let body = BodySample {
            t: self.t,
            x: q[X],
            y: q[Y],
            theta: q[TH],
            wheel_angle: (q[PL], q[PR]),
            wheel_speed: (q[WL], q[WR]),
            specific_force: (d[U] - q[R] * q[W], d[W] + q[R] * q[U]),
            yaw_rate: q[R],
        };
        self.sensors.sample(&body)
    }
}

impl Plant for DynamicRobot {
    /// A non-finite command stops the wheels; a non-finite or negative `dt` passes no
    /// time; `dt` is clamped to [`super::robot::MAX_STEP`].
    fn step(&mut self, cmd_v: f64, cmd_omega: f64, dt: f64) -> SensorFrame {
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

    fn truth(&self) -> TruthState {
        let q = &self.q;
        let g = &self.params.geometry;
        let (v, omega) = g.body_from_wheels(q[WL], q[WR]);
        let den = if v < 0.0 {
            -(v.abs().max(SLIP_SPEED_FLOOR))
        } else {
            v.max(SLIP_SPEED_FLOOR)
        };
        TruthState {
            t: self.t,
            x: q[X],
            y: q[Y],
            theta: wrap_angle(q[TH]),
            v,
            omega,
            slip_ratio: (v - q[U]) / den,
            slip_angle: q[W].atan2(q[U].abs().max(SLIP_SPEED_FLOOR)),
            ground_speed: q[U],
            yaw_rate: q[R],
            wheel_left: q[WL],
            wheel_right: q[WR],
            gyro_bias: self.sensors.gyro_bias(),
        }
    }

    fn time(&self) -> f64 {
        self.t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ideal(floor: Floor) -> DynamicParams {
        DynamicParams {
            floor,
            sensors: SensorParams::ideal(),
            ..DynamicParams::default()
        }
    }

    #[test]
    fn cruises_at_the_commanded_speed_with_little_slip_on_a_dry_floor() {
        let mut r = DynamicRobot::new(ideal(Floor::default()), State::default(), 1);
        for _ in 0..300 {
            r.step(0.5, 0.0, 0.01);
        }
        let t = r.truth();
        assert!((t.v - 0.5).abs() < 0.01, "{t:?}");
        assert!(t.slip_ratio > 0.0 && t.slip_ratio < 0.02, "{t:?}");
        assert!(t.y.abs() < 1e-9 && t.theta.abs() < 1e-9, "{t:?}");
        assert!((t.ground_speed - t.v * (1.0 - t.slip_ratio)).abs() < 1e-9);
    }

    #[test]
    fn a_slippery_patch_raises_the_slip_ratio_abruptly() {
        let mut r = DynamicRobot::new(ideal(Floor::patchy()), State::default(), 2);
        let mut before = 0.0;
        let mut on_patch = 0.0;
        while r.time() < 12.0 {
            r.step(0.6, 0.0, 0.01);
            let t = r.truth();
            if t.x > 2.5 && t.x < 2.9 {
                before = t.slip_ratio;
            }
            if t.x > 3.5 && t.x < 4.5 {
                on_patch = t.slip_ratio;
            }
        }
        assert!(on_patch > before + 0.03, "{before} → {on_patch}");
    }

    #[test]
    fn turning_yaws_less_than_the_wheels_say_and_the_body_side_slips() {
        let mut r = DynamicRobot::new(ideal(Floor::default()), State::default(), 3);
        for _ in 0..400 {
            r.step(0.8, 1.5, 0.01);
        }
        let t = r.truth();
        assert!(t.yaw_rate > 1.0 && t.yaw_rate < t.omega, "{t:?}");
        assert!(t.slip_angle.abs() > 1e-3, "{t:?}");
    }

    #[test]
    fn reproducible_and_robust_to_bad_input() {
        let run = |seed| {
            let mut r = DynamicRobot::new(DynamicParams::default(), State::default(), seed);
            let f: Vec<SensorFrame> = (0..100).map(|_| r.step(0.4, 0.3, 0.01)).collect();
            (f, r.truth())
        };
        assert_eq!(run(4), run(4));
        let mut r = DynamicRobot::new(DynamicParams::default(), State::default(), 4);
        let f = r.step(f64::NAN, 0.0, f64::INFINITY);
        assert_eq!(f.t, 0.0);
        let bad = DynamicParams {
            mass: -1.0,
            ..DynamicParams::default()
        };
        assert_eq!(bad.validate().unwrap_err().field, "mass");
    }
}
