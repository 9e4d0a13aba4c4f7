//! Trajectory-tracking controller with gains by pole placement.
//!
//! **Error.** For a reference `(x_r, y_r, θ_r, v_r, ω_r)` on the plan and the estimated
//! pose `(x, y, θ)`, the error in the robot frame is
//!
//! ```text
//! e_x =  cosθ (x_r − x) + sinθ (y_r − y)
//! e_y = −sinθ (x_r − x) + cosθ (y_r − y)
//! e_θ = wrap(θ_r − θ)
//! ```
//!
//! with dynamics `ė_x = ω e_y − v + v_r cos e_θ`, `ė_y = −ω e_x + v_r sin e_θ`,
//! `ė_θ = ω_r − ω`.
//!
//! **Law.** `v = v_r cos e_θ + k₁ e_x`, `ω = ω_r + k₂ e_y + k₃ e_θ`, i.e. feed-forward plus
//! `u = −K e` on the linearised error dynamics
//!
//! ```text
//! A = [[0, ω_r, 0], [−ω_r, 0, v_r], [0, 0, 0]],   B = [[1, 0], [0, 0], [0, 1]],
//! K = [[k₁, 0, 0], [0, k₂, k₃]]
//! ```
//!
//! whose closed-loop characteristic polynomial is
//! `(s + k₁)(s² + k₃ s + k₂ v_r) + ω_r² (s + k₃)`. With `k₁ = k₃ = 2ζa` and
//! `k₂ = (a² − ω_r²)/v_r` it factors into `(s + 2ζa)(s² + 2ζa s + a²)`: the poles of
//! `A − BK` are placed at `−2ζa` and `−ζa ± i a√(1 − ζ²)` for the one tuning knob `a`
//! (natural frequency, rad/s; the thesis' `m̂`), damping `ζ` fixed. A higher `a`
//! converges faster at the price of a larger initial control. Where the placement is
//! impossible (`|v_r|` below [`TrackingGains::min_reference_speed`] makes `e_y`
//! uncontrollable to first order, or `|ω_r| > a`) `k₂` is bounded instead and
//! [`TrackingController::placed`] reports it. The command is clamped to the limits
//! (including the rate limits `a_max`, `α_max` when given).
//!
//! **Slip feed-forward.** On a slipping floor the ground moves at `v(1 − s)` in the
//! direction `θ + β` and yaws at `ω(1 − s)`, so the plain law leaves a steady lag
//! `≈ s·v_r / k₁`. [`TrackingController::command_with_slip`] takes the observer's slip
//! estimate ([`SlipFeedForward`]): the reference's feed-forward speeds are divided by
//! `1 − s` (only the feed-forward: scaling the feedback too raised the loop gain and, at
//! `a = 4` on the slippery floor, made the wheels spin up — measured in the `tracking`
//! study).

use crate::error::{in_range, positive, ValidationError};
use crate::model::trajectory::sample;
use crate::model::{wrap_angle, Limits, State, TrajectoryPoint};
use serde::{Deserialize, Serialize};

/// The tuning of the tracking controller: one knob (`natural_frequency`) and a fixed
/// damping.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrackingGains {
    /// Natural frequency `a` of the closed-loop error dynamics, rad/s (default 2).
    pub natural_frequency: f64,
    /// Damping ratio `ζ` of the complex pole pair (default 0.7).
    pub damping: f64,
    /// Below this reference speed (m/s) `k₂` is computed with this speed instead.
    pub min_reference_speed: f64,
}

impl Default for TrackingGains {
    fn default() -> Self {
        Self {
            natural_frequency: 2.0,
            damping: 0.7,
            min_reference_speed: 0.05,
        }
    }
}

impl TrackingGains {
    /// Gains with natural frequency `a` (rad/s) and the default damping.
    pub fn with_natural_frequency(a: f64) -> Self {
        Self {
            natural_frequency: a,
            ..Self::default()
        }
    }

    /// Checks the gains.
    ///
    /// # Errors
    /// [`ValidationError`] naming `natural_frequency`, `damping` or
    /// `min_reference_speed`.
    pub fn validate(&self) -> Result<(), ValidationError> {
        positive("natural_frequency", self.natural_frequency)?;
        in_range("damping", self.damping, 0.05, 5.0)?;
        positive("min_reference_speed", self.min_reference_speed)?;
        Ok(())
    }

    /// The gain matrix `K` (2×3, rows for `v` and `ω`) at the reference `(v_r, ω_r)`,
    /// and whether the poles could be placed exactly there.
    pub fn gain_matrix(&self, v_ref: f64, omega_ref: f64) -> ([[f64; 3]; 2], bool) {
        let a = self.natural_frequency;
        let k13 = 2.0 * self.damping * a;
        let mut placed = true;
        let v_eff = if v_ref.abs() < self.min_reference_speed {
            placed = false;
            self.min_reference_speed * if v_ref < 0.0 { -1.0 } else { 1.0 }
        } else {
            v_ref
        };
        let num = a * a - omega_ref * omega_ref;
        let num = if num < 0.0 {
            placed = false;
            0.0
        } else {
            num
        };
        let k2 = num / v_eff;
        ([[k13, 0.0, 0.0], [0.0, k2, k13]], placed)
    }

    /// The designed closed-loop poles `(re, im)`: `−2ζa`, `−ζa ± i a√(1 − ζ²)` (for
    /// `ζ ≥ 1` all three real).
    pub fn design_poles(&self) -> [(f64, f64); 3] {
        let a = self.natural_frequency;
        let z = self.damping;
        if z < 1.0 {
            let wd = a * (1.0 - z * z).sqrt();
            [(-2.0 * z * a, 0.0), (-z * a, wd), (-z * a, -wd)]
        } else {
            let d = a * (z * z - 1.0).sqrt();
            [(-2.0 * z * a, 0.0), (-z * a + d, 0.0), (-z * a - d, 0.0)]
        }
    }
}

/// The tracking error in the robot frame (m, m, rad).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TrackingError {
    pub e_x: f64,
    pub e_y: f64,
    pub e_theta: f64,
}

impl TrackingError {
    /// The error of `state` against the reference pose `reference`.
    pub fn between(reference: &State, state: &State) -> Self {
        let (sn, cs) = state.theta.sin_cos();
        let dx = reference.x - state.x;
        let dy = reference.y - state.y;
        Self {
            e_x: cs * dx + sn * dy,
            e_y: -sn * dx + cs * dy,
            e_theta: wrap_angle(reference.theta - state.theta),
        }
    }

    /// Position error magnitude, m.
    pub fn distance(&self) -> f64 {
        self.e_x.hypot(self.e_y)
    }
}

/// State-feedback trajectory tracker (see the module docs). Keeps the previous command
/// and time for the rate limits; otherwise stateless.
#[derive(Debug, Clone)]
pub struct TrackingController {
    gains: TrackingGains,
    limits: Limits,
    last: Option<(f64, f64, f64)>,
    last_error: TrackingError,
    last_placed: bool,
}

impl TrackingController {
    /// A controller with the given gains and limits (invalid gains are replaced by the
    /// defaults; call [`TrackingGains::validate`] first to report them).
    pub fn new(gains: TrackingGains, limits: Limits) -> Self {
        let gains = if gains.validate().is_ok() {
            gains
        } else {
            TrackingGains::default()
        };
        Self {
            gains,
            limits,
            last: None,
            last_error: TrackingError::default(),
            last_placed: true,
        }
    }

    /// The gains.
    pub fn gains(&self) -> &TrackingGains {
        &self.gains
    }

    /// The limits.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// The error of the last [`command`](Self::command).
    pub fn last_error(&self) -> TrackingError {
        self.last_error
    }

    /// Whether the last command used exactly placed poles.
    pub fn placed(&self) -> bool {
        self.last_placed
    }

    /// Forgets the previous command (rate limits restart from the next one).
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// The reference state on `plan` at time `t` (the plan's own time axis): the exact
    /// zero-order-hold state with its held control; before the plan its first point,
    /// past its end the final pose at rest. `None` on an empty plan.
    pub fn reference(plan: &[TrajectoryPoint], t: f64) -> Option<State> {
        let last = plan.last()?;
        if !t.is_finite() {
            return None;
        }
        if t > last.t {
            let mut s = last.state();
            s.v = 0.0;
            s.omega = 0.0;
            return Some(s);
        }
        sample(plan, t)
    }

    /// The command `(v, ω)` at time `t` (s, on the plan's time axis) from the estimated
    /// state, tracking `plan`. Clamped to the limits (and their rates from the previous
    /// command). An empty plan, or a non-finite estimate, commands a stop.
    pub fn command(&mut self, t: f64, estimate: &State, plan: &[TrajectoryPoint]) -> (f64, f64) {
        self.command_with_slip(t, estimate, SlipFeedForward::default(), plan)
    }

    /// [`command`](Self::command) corrected for the estimated wheel slip (see
    /// [`SlipFeedForward`]): the reference's feed-forward speeds `(v_r cos e_θ, ω_r)` are
    /// divided by `1 − s`, so the ground moves at the planned speeds; the feedback terms
    /// are unchanged. With zero slip it is exactly [`command`](Self::command). A
    /// non-finite slip is taken as zero; the slip angle is not used.
    pub fn command_with_slip(
        &mut self,
        t: f64,
        estimate: &State,
        slip: SlipFeedForward,
        plan: &[TrajectoryPoint],
    ) -> (f64, f64) {
        let finite_estimate = estimate.validate().is_ok();
        let slip = slip.bounded();
        let (v, w) = match Self::reference(plan, t) {
            Some(r) if finite_estimate => {
                let e = TrackingError::between(&r, estimate);
                self.last_error = e;
                let (k, placed) = self.gains.gain_matrix(r.v, r.omega);
                self.last_placed = placed;
                // feed-forward only: the reference's own speeds are raised to make good
                // the slip, the feedback terms keep their gains (scaling them too would
                // raise the loop gain by 1/(1 − s) and, once the wheels spin, feed the
                // spin back into the command)
                let scale = 1.0 / (1.0 - slip.slip_ratio);
                (
                    scale * r.v * e.e_theta.cos() + k[0][0] * e.e_x,
                    scale * r.omega + k[1][1] * e.e_y + k[1][2] * e.e_theta,
                )
            }
            _ => (0.0, 0.0),
        };
        let (v, w) = match self.last {
            Some((t_prev, v_prev, w_prev)) if t > t_prev => {
                self.limits
                    .clamp_with_rates(v, w, v_prev, w_prev, t - t_prev)
            }
            _ => self.limits.clamp(v, w),
        };
        if t.is_finite() {
            self.last = Some((t, v, w));
        }
        (v, w)
    }
}

/// The estimated slip a slip-aware command is corrected for (feed-forward): the ground
/// moves at `v(1 − s)` in the direction `θ + β` and yaws at `ω(1 − s)` for the
/// wheel-referenced `(v, ω)` (the conventions of [`crate::estimate::slip`]).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct SlipFeedForward {
    /// Slip ratio `s` (dimensionless); used within [`MAX_COMPENSATED_SLIP`].
    pub slip_ratio: f64,
    /// Slip angle `β`, rad; used within ±[`MAX_COMPENSATED_ANGLE`].
    pub slip_angle: f64,
}

/// Largest slip ratio compensated. Raising the wheel speed makes good the slip only on
/// the rising side of the tyre's force curve (rubber peaks at a slip of about 0.1–0.2);
/// past it more wheel speed gives *less* force, the slip estimate grows and the
/// compensation would spin the wheels up (measured at `a = 4` in the `tracking` study).
pub const MAX_COMPENSATED_SLIP: f64 = 0.1;
/// Largest slip angle compensated, rad.
pub const MAX_COMPENSATED_ANGLE: f64 = 0.5;

impl SlipFeedForward {
    /// The slip of an observer estimate.
    pub fn of(estimate: &crate::wire::Estimate) -> Self {
        Self {
            slip_ratio: estimate.slip_ratio,
            slip_angle: estimate.slip_angle,
        }
    }

    /// Non-finite values as zero, then clamped to `±MAX_COMPENSATED_SLIP` and
    /// `±MAX_COMPENSATED_ANGLE`.
    fn bounded(self) -> Self {
        let f = |v: f64| if v.is_finite() { v } else { 0.0 };
        Self {
            slip_ratio: f(self.slip_ratio).clamp(-MAX_COMPENSATED_SLIP, MAX_COMPENSATED_SLIP),
            slip_angle: f(self.slip_angle).clamp(-MAX_COMPENSATED_ANGLE, MAX_COMPENSATED_ANGLE),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    #[test]
    fn gains_place_the_poles_of_a_minus_bk() {
        let g = TrackingGains::with_natural_frequency(1.7);
        for &(vr, wr) in &[(0.5, 0.0), (0.8, 0.9), (0.3, -1.2)] {
            let (k, placed) = g.gain_matrix(vr, wr);
            assert!(placed);
            let m = Matrix3::new(
                -k[0][0], wr, 0.0, //
                -wr, 0.0, vr, //
                0.0, -k[1][1], -k[1][2],
            );
            let eig = m.complex_eigenvalues();
            let mut want: Vec<(f64, f64)> = g.design_poles().to_vec();
            for e in eig.iter() {
                let i = want
                    .iter()
                    .enumerate()
                    .min_by(|a, b| {
                        let da = (a.1 .0 - e.re).hypot(a.1 .1 - e.im);
                        let db = (b.1 .0 - e.re).hypot(b.1 .1 - e.im);
                        da.total_cmp(&db)
                    })
                    .map(|(i, _)| i)
                    .unwrap();
                let p = want.remove(i);
                assert!((p.0 - e.re).hypot(p.1 - e.im) < 1e-9, "{e} vs {p:?}");
            }
        }
        assert!(!g.gain_matrix(0.0, 0.0).1);
        assert!(!g.gain_matrix(0.5, 3.0).1);
    }

    #[test]
    fn error_in_robot_frame() {
        let r = State::at_rest(1.0, 1.0, 0.0);
        let s = State::at_rest(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let e = TrackingError::between(&r, &s);
        assert!((e.e_x - 1.0).abs() < 1e-12 && (e.e_y + 1.0).abs() < 1e-12);
        assert!((e.e_theta + std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn empty_plan_or_nan_stops_within_limits() {
        let mut c = TrackingController::new(TrackingGains::default(), Limits::default());
        assert_eq!(c.command(0.0, &State::default(), &[]), (0.0, 0.0));
        let plan = vec![TrajectoryPoint::from_state(
            0.0,
            &State {
                x: 5.0,
                v: 1.0,
                ..State::default()
            },
        )];
        let bad = State {
            x: f64::NAN,
            ..State::default()
        };
        assert_eq!(c.command(0.1, &bad, &plan), (0.0, 0.0));
        let (v, w) = c.command(0.2, &State::default(), &plan);
        assert!(Limits::default().admits(v, w, 1e-12));
    }

    #[test]
    fn slip_feed_forward_scales_the_command_and_is_neutral_without_slip() {
        let plan = vec![
            TrajectoryPoint::from_state(
                0.0,
                &State {
                    v: 0.5,
                    omega: 0.2,
                    ..State::default()
                },
            ),
            TrajectoryPoint::from_state(
                10.0,
                &State {
                    x: 5.0,
                    v: 0.5,
                    omega: 0.2,
                    ..State::default()
                },
            ),
        ];
        let lim = Limits {
            v_max: 10.0,
            omega_max: 10.0,
            a_max: None,
            alpha_max: None,
        };
        let at = State::at_rest(0.0, 0.0, 0.0);
        let mut a = TrackingController::new(TrackingGains::default(), lim);
        let mut b = TrackingController::new(TrackingGains::default(), lim);
        assert_eq!(
            a.command(0.0, &at, &plan),
            b.command_with_slip(0.0, &at, SlipFeedForward::default(), &plan)
        );
        let slip = SlipFeedForward {
            slip_ratio: 0.05,
            slip_angle: 0.0,
        };
        // on the plan (no error): exactly the reference speeds, over 1 − s with slip
        let r = TrackingController::reference(&plan, 0.1).unwrap();
        let (v0, w0) = a.command(0.1, &r, &plan);
        let (v1, w1) = b.command_with_slip(0.1, &r, slip, &plan);
        assert!(
            (v0 - r.v).abs() < 1e-9 && (w0 - r.omega).abs() < 1e-9,
            "{v0} {w0}"
        );
        assert!((v1 - v0 / 0.95).abs() < 1e-9 && (w1 - w0 / 0.95).abs() < 1e-9);
        let wild = SlipFeedForward {
            slip_ratio: f64::NAN,
            slip_angle: 9.0,
        };
        let (v2, w2) = b.command_with_slip(0.2, &at, wild, &plan);
        assert!(v2.is_finite() && w2.is_finite());
    }
}
