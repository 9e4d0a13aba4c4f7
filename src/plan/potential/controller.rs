//! The potential field as a *reactive* controller (an "integrated potential-field
//! controller"): at every control step the well sits at the target's current position
//! and the repulsive terms at the obstacles' current positions; the robot heads down
//! the negative gradient.
//!
//! [`PotentialController::command`] at time `t` (s), with `φ = atan2(−∇U)` the descent
//! heading, `e = wrap(φ − θ)`:
//! - `v = min(v_max, k_v·‖∇U‖ + v̂_target)·max(0, cos e)`, where `v̂_target` is the
//!   target's speed estimated from the positions passed to successive calls (a
//!   feed-forward so a moving target can be closed on; 0 on the first call);
//! - `ω = k_θ·e`;
//! - both clamped to the limits, and when `a_max` / `alpha_max` are set rate limited
//!   from the state's current `(v, ω)` over one control period `dt`.
//!
//! `k_v` = `speed_gain` (m/s per unit of gradient, default 1), `k_θ` = `heading_gain`
//! (1/s, default 2). [`simulate`] closes the loop on a scene (zero-order hold, exact
//! arcs) until capture or the time limit.

use super::field::{FieldParams, PotentialField};
use super::Scene;
use crate::error::ValidationError;
use crate::evaluate::{truncate_at_capture, Aim};
use crate::model::trajectory::extend;
use crate::model::unicycle::exact_step;
use crate::model::{wrap_angle, Limits, Obstacle, State, TrajectoryPoint, Vec2};

/// Default `speed_gain` `k_v`.
pub const DEFAULT_SPEED_GAIN: f64 = 1.0;
/// Default `heading_gain` `k_θ` (1/s).
pub const DEFAULT_HEADING_GAIN: f64 = 2.0;
/// Default reactive time limit (s).
pub const DEFAULT_TIME_LIMIT: f64 = 30.0;

/// Controller gains and control period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerGains {
    pub speed_gain: f64,
    pub heading_gain: f64,
    /// Control period (s), used for the rate limits.
    pub dt: f64,
}

impl Default for ControllerGains {
    fn default() -> Self {
        Self {
            speed_gain: DEFAULT_SPEED_GAIN,
            heading_gain: DEFAULT_HEADING_GAIN,
            dt: super::follow::DEFAULT_DT,
        }
    }
}

/// A reactive potential-field controller; keeps its field allocation and the last
/// target fix between calls.
#[derive(Debug, Clone)]
pub struct PotentialController {
    field: PotentialField,
    limits: Limits,
    gains: ControllerGains,
    last_target: Option<(f64, Vec2)>,
}

impl PotentialController {
    /// A controller on a field with `params`, for a robot with `limits`.
    pub fn new(params: FieldParams, limits: Limits, gains: ControllerGains) -> Self {
        Self {
            field: PotentialField::new(Vec2::zeros(), Vec::new(), params),
            limits,
            gains,
            last_target: None,
        }
    }

    /// Forgets the target history (a new run).
    pub fn reset(&mut self) {
        self.last_target = None;
    }

    /// The field as evaluated at the last call.
    pub fn field(&self) -> &PotentialField {
        &self.field
    }

    /// The control `(v, ω)` to hold from time `t` (s) for a robot in `state`, with the
    /// target at `target_pos` and `obstacles` (positions taken at `t`). Always within
    /// the limits; NaN-safe (a non-finite field gives a stop command).
    pub fn command(
        &mut self,
        t: f64,
        state: &State,
        target_pos: Vec2,
        obstacles: &[Obstacle],
    ) -> (f64, f64) {
        self.field.update(target_pos, obstacles, t);
        let g = self.field.gradient(state.position());
        let v_ff = match self.last_target {
            Some((t0, p0)) if t > t0 + 1e-9 => (target_pos - p0).norm() / (t - t0),
            _ => 0.0,
        };
        self.last_target = Some((t, target_pos));
        let gn = g.norm();
        let (v, w) = if !gn.is_finite() || gn < 1e-12 || !v_ff.is_finite() {
            (0.0, 0.0)
        } else {
            let e = wrap_angle((-g.y).atan2(-g.x) - state.theta);
            let v = (self.gains.speed_gain * gn + v_ff).min(self.limits.v_max) * e.cos().max(0.0);
            (v, self.gains.heading_gain * e)
        };
        self.limits
            .clamp_with_rates(v, w, state.v, state.omega, self.gains.dt)
    }
}

/// A closed-loop reactive run.
#[derive(Debug, Clone, PartialEq)]
pub struct ReactiveResult {
    pub trajectory: Vec<TrajectoryPoint>,
    /// Capture time (s), if the aim was reached within the capture radius.
    pub t_capture: Option<f64>,
    /// Control steps simulated.
    pub steps: usize,
    /// The time limit in force (s).
    pub time_limit: f64,
}

/// Runs [`PotentialController`] on `scene` (target or goal; obstacles move as given)
/// every `gains.dt` seconds until capture or `time_limit` seconds.
///
/// # Errors
/// [`ValidationError`] naming `target` when the scene has neither target nor goal.
pub fn simulate(
    scene: &Scene,
    params: FieldParams,
    gains: ControllerGains,
    time_limit: f64,
) -> Result<ReactiveResult, ValidationError> {
    if matches!(scene.aim, Aim::None) {
        return Err(ValidationError::new(
            "target",
            "planner `potential` needs a `target` or a `goal`",
        ));
    }
    let mut ctrl = PotentialController::new(params, scene.limits, gains);
    let dt = gains.dt;
    let steps = ((time_limit / dt).ceil() as usize).min(super::follow::MAX_STEPS);
    let mut traj = vec![TrajectoryPoint::from_state(0.0, &scene.pursuer)];
    let at = |t: f64| scene.aim.position(t).unwrap_or_else(Vec2::zeros);
    let mut captured = (scene.pursuer.position() - at(0.0)).norm() <= scene.capture_radius;
    let aim_speed = match scene.aim {
        Aim::Target(m) => m.speed(),
        _ => 0.0,
    };
    let mut done = 0;
    while !captured && done < steps {
        let Some(last) = traj.last() else { break };
        let t = last.t;
        let s = last.state();
        let (v, w) = ctrl.command(t, &s, at(t), &scene.obstacles);
        extend(&mut traj, v, w, dt);
        done += 1;
        let n = (((v + aim_speed) * dt / 0.005).ceil() as usize).clamp(1, 1000);
        for j in 1..=n {
            let tau = dt * j as f64 / n as f64;
            let q = exact_step(&s, v, w, tau).position();
            if (q - at(t + tau)).norm() <= scene.capture_radius {
                captured = true;
                break;
            }
        }
    }
    let t_capture = if captured {
        if traj.len() > 1 {
            truncate_at_capture(&mut traj, &scene.aim, scene.capture_radius)
        } else {
            Some(0.0)
        }
    } else {
        None
    };
    Ok(ReactiveResult {
        trajectory: traj,
        t_capture,
        steps: done,
        time_limit,
    })
}
