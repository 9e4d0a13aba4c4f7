//! The linear observer: a Luenberger observer on the discretised linearised model, with
//! the poles of `A − LC` placed by a documented rule, and the pole-placement routine.
//!
//! **Model.** State `q = [x, y, θ, s, β]` (with `slip_states = false` only
//! `[x, y, θ]`); the encoders' wheel-referenced `(v, ω)` and their filtered derivative
//! `a` are the *inputs* (held between readings); the camera fix `y = [x, y, θ]` is the
//! output, `C = [I₃ 0]`. The slip-augmented kinematics and slip propagation model of
//! [`crate::estimate::slip`] are integrated with RK4; `A` is the Jacobian of that map
//! over the design period `T` (the camera period) at the current estimate.
//!
//! **Observer (filter form).** At each camera fix `q̂ ← q̂ + L (y − C q̂)`, between fixes
//! `q̂` is propagated by the model. The error then evolves as
//! `e_{k+1} = A (I − LC) e_k = (A − L′C) e_k` with `L′ = A L`, so `L = A⁻¹ L′` where `L′`
//! places the eigenvalues of `A − L′C`.
//!
//! **Pole rule ([`ObserverPoles`]).** Continuous-time poles
//! `s_i = −k·ω_c·(1 + σ·i)`, `i = 0..n−1`: `k` times faster than the controller's
//! natural frequency `ω_c` (default `k = 3`, `ω_c = 2 rad/s`), spread by `σ` so they are
//! distinct, mapped to discrete time by `z_i = e^{s_i T}`. The slowest error mode decays
//! like `z_max^k` per fix, i.e. `e^{−k ω_c t}` — independently of the controller's
//! `A − BK` (tested with the estimate in the loop under two controller gains). What does
//! depend on the drive is the *input disturbance*: the encoder speeds are held between
//! readings and their derivative is filtered, so a controller that changes the wheel
//! speeds much faster than the encoder rate (high gains, saturated commands) feeds the
//! model inputs it lags behind, which shows as bumps in the error after the transient
//! (the EKF, with the IMU, does not rely on them). When the robot barely moves (`|v| < 0.05 m/s`) slip is unobservable and only
//! the pose block is corrected.
//!
//! **Camera latency.** The innovation is formed against the estimate stored at the
//! fix's capture time and the correction is applied to the current estimate (the
//! transition over the latency is taken as identity). No IMU is used. A gap of more
//! than 2 s without observations keeps the pose and resets the slip.
//!
//! **Placement ([`place_observer_poles`]).** For real, distinct `z_i` not eigenvalues of
//! `A`: pick `g_i ∈ ℝᵐ`, set `w_i = (Aᵀ − z_i I)⁻¹ Cᵀ g_i`; then `K = G W⁻¹` gives
//! `(Aᵀ − CᵀK) w_i = z_i w_i`, and `L′ = Kᵀ`. Among deterministic candidate `G`s the one
//! with the best-conditioned eigenvector matrix `W` is kept (the robust-placement
//! criterion of Kautsky–Nichols–Van Dooren).

use super::ekf::{central_column, rk4};
use super::observer::{validate_observation, ObservationLimits};
use super::slip::{pose_rate, SlipModel};
use super::RobotGeometry;
use crate::error::{in_range, positive, ValidationError};
use crate::model::{wrap_angle, State};
use crate::wire::{Estimate, Observation};
use nalgebra::{DMatrix, DVector, SVector};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Why poles could not be placed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlacementError {
    /// `A` is not square, or `C`, `poles` do not match it.
    #[error("dimension mismatch: {0}")]
    Dimensions(String),
    /// The poles are not finite, real and distinct.
    #[error("poles must be finite and distinct")]
    Poles,
    /// No candidate gave an invertible eigenvector matrix (the pair `(A, C)` is not
    /// observable, or a pole coincides with an eigenvalue of `A`).
    #[error("poles cannot be placed: (A, C) not observable or a pole equals an eigenvalue of A")]
    NotPlaceable,
}

/// `L′` with `eig(A − L′C) = poles` (real, distinct) — see the module docs.
///
/// # Errors
/// [`PlacementError`] on mismatched dimensions, repeated or non-finite poles, or when
/// the poles cannot be placed.
pub fn place_observer_poles(
    a: &DMatrix<f64>,
    c: &DMatrix<f64>,
    poles: &[f64],
) -> Result<DMatrix<f64>, PlacementError> {
    let n = a.nrows();
    if a.ncols() != n || c.ncols() != n || poles.len() != n || c.nrows() == 0 {
        return Err(PlacementError::Dimensions(format!(
            "A {}×{}, C {}×{}, {} poles",
            a.nrows(),
            a.ncols(),
            c.nrows(),
            c.ncols(),
            poles.len()
        )));
    }
    if poles.iter().any(|p| !p.is_finite()) {
        return Err(PlacementError::Poles);
    }
    for i in 0..n {
        for j in 0..i {
            if (poles[i] - poles[j]).abs() < 1e-9 {
                return Err(PlacementError::Poles);
            }
        }
    }
    let m = c.nrows();
    let at = a.transpose();
    let ct = c.transpose();
    // (Aᵀ − z_i I)⁻¹ Cᵀ for every pole
    let mut resolvents = Vec::with_capacity(n);
    for &z in poles {
        let shifted = &at - DMatrix::<f64>::identity(n, n) * z;
        let lu = shifted.lu();
        let r = lu.solve(&ct).ok_or(PlacementError::NotPlaceable)?;
        if r.iter().any(|v| !v.is_finite()) {
            return Err(PlacementError::NotPlaceable);
        }
        resolvents.push(r);
    }
    let mut candidates: Vec<DMatrix<f64>> = Vec::with_capacity(17);
    candidates.push(DMatrix::from_fn(m, n, |r, col| (r == col % m) as u8 as f64));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x5eed);
    for _ in 0..16 {
        candidates.push(DMatrix::from_fn(m, n, |_, _| {
            rng.random::<f64>() * 2.0 - 1.0
        }));
    }
    let mut best: Option<(f64, DMatrix<f64>)> = None;
    for g in candidates {
        let mut w = DMatrix::<f64>::zeros(n, n);
        let mut gs = g.clone();
        for (i, res) in resolvents.iter().enumerate() {
            let wi = res * g.column(i);
            let norm = wi.norm();
            if !(norm.is_finite() && norm > 1e-300) {
                continue;
            }
            w.set_column(i, &(wi / norm));
            gs.set_column(i, &(g.column(i) / norm));
        }
        let sv = w.clone().svd(false, false).singular_values;
        let (max, min) = (sv.max(), sv.min());
        let well_conditioned = min > 1e-12 * max.max(1e-300);
        if !well_conditioned {
            continue;
        }
        let cond = max / min;
        if best.as_ref().is_some_and(|(bc, _)| *bc <= cond) {
            continue;
        }
        let Some(w_inv) = w.try_inverse() else {
            continue;
        };
        let k = gs * w_inv;
        best = Some((cond, k.transpose()));
    }
    best.map(|(_, l)| l).ok_or(PlacementError::NotPlaceable)
}

/// The pole-placement rule (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ObserverPoles {
    /// `k`: how many times faster than `base_rate` the slowest observer pole is.
    pub speedup: f64,
    /// `ω_c`: the controller's natural frequency, rad/s.
    pub base_rate: f64,
    /// `σ`: relative spacing of the poles.
    pub spread: f64,
}

impl Default for ObserverPoles {
    fn default() -> Self {
        Self {
            speedup: 3.0,
            base_rate: 2.0,
            spread: 0.3,
        }
    }
}

impl ObserverPoles {
    /// Checks the rule.
    ///
    /// # Errors
    /// [`ValidationError`] naming `speedup`, `base_rate` or `spread`.
    pub fn validate(&self) -> Result<(), ValidationError> {
        positive("speedup", self.speedup)?;
        positive("base_rate", self.base_rate)?;
        in_range("spread", self.spread, 1e-3, 10.0)?;
        Ok(())
    }

    /// The `n` continuous-time poles `s_i = −k ω_c (1 + σ i)`, 1/s.
    pub fn continuous(&self, n: usize) -> Vec<f64> {
        (0..n)
            .map(|i| -self.speedup * self.base_rate * (1.0 + self.spread * i as f64))
            .collect()
    }

    /// The `n` discrete-time poles `z_i = e^{s_i T}` for the period `period` (s).
    pub fn discrete(&self, n: usize, period: f64) -> Vec<f64> {
        self.continuous(n)
            .into_iter()
            .map(|s| (s * period).exp())
            .collect()
    }
}

/// Configuration of the [`LuenbergerObserver`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LuenbergerConfig {
    pub geometry: RobotGeometry,
    /// The slip propagation model (used when `slip_states`).
    pub slip: SlipModel,
    /// Estimate `s`, `β` (true) or only the pose (false).
    pub slip_states: bool,
    pub poles: ObserverPoles,
    /// Design period `T` (the camera period), s (default 0.1).
    pub period_s: f64,
    /// Time constant of the filter that differentiates the encoder speed, s.
    pub accel_filter_s: f64,
    /// Longest RK4 sub-step, s.
    pub max_substep: f64,
    pub limits: ObservationLimits,
}

impl Default for LuenbergerConfig {
    fn default() -> Self {
        Self {
            geometry: RobotGeometry::default(),
            slip: SlipModel::default(),
            slip_states: true,
            poles: ObserverPoles::default(),
            period_s: 0.1,
            accel_filter_s: 0.05,
            max_substep: 0.01,
            limits: ObservationLimits::default(),
        }
    }
}

impl LuenbergerConfig {
    /// Checks the configuration.
    ///
    /// # Errors
    /// [`ValidationError`] naming the field (`poles.speedup`, `period_s`, ...).
    pub fn validate(&self) -> Result<(), ValidationError> {
        self.geometry.validate().map_err(|e| e.within("geometry"))?;
        self.slip.validate().map_err(|e| e.within("slip"))?;
        self.poles.validate().map_err(|e| e.within("poles"))?;
        in_range("period_s", self.period_s, 1e-3, 10.0)?;
        positive("accel_filter_s", self.accel_filter_s)?;
        in_range("max_substep", self.max_substep, 1e-4, 0.5)?;
        Ok(())
    }
}

const NQ: usize = 5;
type Q = SVector<f64, NQ>;
/// Below this speed (m/s) the slip states are not corrected.
const MIN_SLIP_SPEED: f64 = 0.05;
/// History kept for camera latency, s.
const HISTORY_S: f64 = 1.0;
/// Longest gap the model is propagated over, s.
const MAX_GAP_S: f64 = 2.0;

/// The Luenberger observer (see the module docs). Feed it the same observations as the
/// EKF; its estimates carry no covariance (an empty `covariance`).
#[derive(Debug, Clone)]
pub struct LuenbergerObserver {
    config: LuenbergerConfig,
    q: Q,
    t: f64,
    v: f64,
    omega: f64,
    accel: f64,
    last_speed: Option<(f64, f64)>,
    history: VecDeque<(f64, Q)>,
    last_gain: Option<DMatrix<f64>>,
}

impl LuenbergerObserver {
    /// An observer starting at `initial` (pose, `v`, `ω`; no slip) at time `t`. An
    /// invalid `config` is replaced by the default, a non-finite `initial` by rest at
    /// the origin.
    pub fn new(config: LuenbergerConfig, initial: &State, t: f64) -> Self {
        let config = if config.validate().is_ok() {
            config
        } else {
            LuenbergerConfig::default()
        };
        let s = if initial.validate().is_ok() {
            *initial
        } else {
            State::default()
        };
        let t = if t.is_finite() { t } else { 0.0 };
        Self {
            config,
            q: Q::from([s.x, s.y, s.theta, 0.0, 0.0]),
            t,
            v: s.v,
            omega: s.omega,
            accel: 0.0,
            last_speed: None,
            history: VecDeque::with_capacity(128),
            last_gain: None,
        }
    }

    /// The configuration in use.
    pub fn config(&self) -> &LuenbergerConfig {
        &self.config
    }

    /// The number of estimated states (5 with slip, 3 without).
    pub fn dim(&self) -> usize {
        if self.config.slip_states {
            5
        } else {
            3
        }
    }

    /// The placed discrete-time poles `z_i`.
    pub fn discrete_poles(&self) -> Vec<f64> {
        self.config.poles.discrete(self.dim(), self.config.period_s)
    }

    /// The gain `L` of the last correction (`dim × 3`).
    pub fn last_gain(&self) -> Option<&DMatrix<f64>> {
        self.last_gain.as_ref()
    }

    /// The current estimate (empty covariance).
    pub fn estimate(&self) -> Estimate {
        Estimate {
            t: self.t,
            x: self.q[0],
            y: self.q[1],
            theta: wrap_angle(self.q[2]),
            v: self.v,
            omega: self.omega,
            slip_ratio: self.q[3],
            slip_angle: self.q[4],
            covariance: Vec::new(),
        }
    }

    fn rhs(&self, q: &Q) -> Q {
        let pr = pose_rate(q[2], self.v, self.omega, q[3], q[4]);
        let (ds, db) = if self.config.slip_states {
            self.config
                .slip
                .slip_rate(self.v, self.accel, self.omega, q[3], q[4])
        } else {
            (0.0, 0.0)
        };
        Q::from([pr[0], pr[1], pr[2], ds, db])
    }

    fn propagate(&self, q: &Q, dt: f64) -> Q {
        rk4(q, dt, self.config.max_substep, |y| self.rhs(y))
    }

    /// `A` (`dim × dim`) of the discretised linearised model at `q` over the period.
    pub fn linearised(&self, q: &Q, dim: usize) -> DMatrix<f64> {
        let t = self.config.period_s;
        let mut a = DMatrix::<f64>::zeros(dim, dim);
        for j in 0..dim {
            let d = central_column(q, j, |y| self.propagate(y, t));
            for i in 0..dim {
                a[(i, j)] = d[i];
            }
        }
        a
    }

    /// The correction gain `L = A⁻¹ L′` at `q` for `dim` states.
    fn gain(&self, q: &Q, dim: usize) -> Option<DMatrix<f64>> {
        let a = self.linearised(q, dim);
        let c = DMatrix::from_fn(3, dim, |i, j| (i == j) as u8 as f64);
        let poles = self.config.poles.discrete(dim, self.config.period_s);
        let lp = place_observer_poles(&a, &c, &poles).ok()?;
        a.lu().solve(&lp)
    }

    /// Validates and fuses `obs`: wheels / odometry set the inputs, a camera fix corrects
    /// the state. IMU data are ignored.
    ///
    /// # Errors
    /// [`ValidationError`] naming the field, as for the EKF; the observer is unchanged.
    pub fn update(&mut self, obs: &Observation) -> Result<Estimate, ValidationError> {
        validate_observation(obs, &self.config.limits, Some(self.t))?;
        if obs.t > self.t {
            let dt = obs.t - self.t;
            let q = if dt <= MAX_GAP_S {
                self.propagate(&self.q, dt)
            } else {
                // too long without data to dead-reckon: keep the pose, forget the slip
                Q::from([self.q[0], self.q[1], self.q[2], 0.0, 0.0])
            };
            if q.iter().all(|v| v.is_finite()) {
                self.q = q;
            }
            self.t = obs.t;
        }
        let speeds = obs
            .wheels
            .map(|w| self.config.geometry.body_from_wheels(w.left, w.right))
            .or(obs.odometry.map(|o| (o.v, o.omega)));
        if let Some((v, w)) = speeds {
            if let Some((t0, v0)) = self.last_speed {
                let dt = obs.t - t0;
                if dt > 0.0 {
                    let alpha = dt / (self.config.accel_filter_s + dt);
                    self.accel += alpha * ((v - v0) / dt - self.accel);
                }
            }
            self.last_speed = Some((obs.t, v));
            self.v = v;
            self.omega = w;
        }
        if let Some(p) = obs.pose {
            let tc = p.t.unwrap_or(obs.t);
            let at_capture = if tc >= self.t {
                self.q
            } else {
                match self.history.iter().rev().find(|(t, _)| *t <= tc) {
                    Some((_, q)) => *q,
                    None => self.q,
                }
            };
            let dim = if self.config.slip_states && self.v.abs() >= MIN_SLIP_SPEED {
                5
            } else {
                3
            };
            if let Some(l) = self.gain(&at_capture, dim) {
                let r = DVector::from_vec(vec![
                    p.x - at_capture[0],
                    p.y - at_capture[1],
                    wrap_angle(p.theta - at_capture[2]),
                ]);
                let dq = &l * r;
                if dq.iter().all(|v| v.is_finite()) {
                    for i in 0..dim {
                        self.q[i] += dq[i];
                    }
                    self.q[3] = self.q[3].clamp(-0.95, 0.95);
                    self.q[4] = self.q[4].clamp(-1.5, 1.5);
                }
                self.last_gain = Some(l);
            }
        }
        self.history.push_back((self.t, self.q));
        while self
            .history
            .front()
            .is_some_and(|(t, _)| *t < self.t - HISTORY_S)
            || self.history.len() > 1024
        {
            self.history.pop_front();
        }
        Ok(self.estimate())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn eig_sorted(m: &DMatrix<f64>) -> Vec<f64> {
        let e = m.clone().complex_eigenvalues();
        let mut v: Vec<f64> = e
            .iter()
            .map(|c| {
                assert!(c.im.abs() < 1e-8, "complex eigenvalue {c}");
                c.re
            })
            .collect();
        v.sort_by(f64::total_cmp);
        v
    }

    #[test]
    fn places_poles_of_a_mimo_pair() {
        // straight-line unicycle + slip, discretised (T = 0.1), C = [I3 0]
        let t = 0.1;
        let v = 0.5;
        let a = DMatrix::from_row_slice(
            5,
            5,
            &[
                1.0,
                0.0,
                0.0,
                -v * t,
                0.0, //
                0.0,
                1.0,
                v * t,
                0.0,
                v * t, //
                0.0,
                0.0,
                1.0,
                0.0,
                0.0, //
                0.0,
                0.0,
                0.0,
                0.7,
                0.0, //
                0.0,
                0.0,
                0.0,
                0.0,
                0.72,
            ],
        );
        let c = DMatrix::from_fn(3, 5, |i, j| (i == j) as u8 as f64);
        let poles = ObserverPoles::default().discrete(5, t);
        let l = place_observer_poles(&a, &c, &poles).unwrap();
        let got = eig_sorted(&(&a - &l * &c));
        let mut want = poles.clone();
        want.sort_by(f64::total_cmp);
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-8, "{got:?} vs {want:?}");
        }
        // the observer error of the linear system decays at the slowest placed rate
        let acl = &a - &l * &c;
        let mut e = DVector::from_vec(vec![0.3, -0.2, 0.1, 0.05, -0.04]);
        let mut norms = Vec::new();
        for _ in 0..40 {
            e = &acl * e;
            norms.push(e.norm());
        }
        let rate = (norms[39] / norms[29]).powf(0.1);
        let zmax = want.last().copied().unwrap();
        assert!(
            (rate - zmax).abs() < 1e-3 * zmax.max(1.0),
            "{rate} vs {zmax}"
        );
    }

    #[test]
    fn unobservable_or_bad_poles_are_reported() {
        // v = 0: slip does not reach the output
        let a = DMatrix::<f64>::from_diagonal(&DVector::from_vec(vec![1.0, 1.0, 1.0, 0.7, 0.72]));
        let c = DMatrix::from_fn(3, 5, |i, j| (i == j) as u8 as f64);
        let p = ObserverPoles::default().discrete(5, 0.1);
        assert_eq!(
            place_observer_poles(&a, &c, &p),
            Err(PlacementError::NotPlaceable)
        );
        assert_eq!(
            place_observer_poles(&a, &c, &[0.5, 0.5, 0.4, 0.3, 0.2]),
            Err(PlacementError::Poles)
        );
        assert!(matches!(
            place_observer_poles(&a, &c, &[0.5]),
            Err(PlacementError::Dimensions(_))
        ));
    }
}
