//! The vehicle's own, fast pose estimate for the tracking controller: wheel odometry
//! dead reckoning between camera fixes, corrected by each fix at its capture time.
//!
//! The service runs the full slip-aware observer ([`crate::estimate`]) on the same
//! observations and replans from it; the vehicle only needs a smooth, low-latency pose
//! at control rate to track the plan, so it uses this complementary filter:
//!
//! - **predict**: exact unicycle arcs with the last wheel-odometry `(v, ω)`
//!   (`v = r(ω_R + ω_L)/2`, `ω = r(ω_R − ω_L)/b`, or the observation's `odometry`);
//! - **correct**: a camera fix captured at `t_c` is compared with the estimate the
//!   filter had at `t_c` (a short history is kept, so late fixes are handled); a
//!   fraction (`position_gain`, `heading_gain`) of that innovation is added to the
//!   current estimate. Fixes farther than `gate` from the prediction are rejected as
//!   outliers, unless `reset_after` of them come in a row (then the filter re-anchors).
//!
//! Pure: time comes in the observations.

use crate::estimate::RobotGeometry;
use crate::model::unicycle::exact_step;
use crate::model::{wrap_angle, State};
use crate::wire::Observation;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// An estimator of the vehicle's own state from its observations.
pub trait LocalEstimator {
    /// Takes one observation (in time order; older ones are ignored).
    fn update(&mut self, obs: &Observation);
    /// The estimate predicted to time `t`; `None` before the first pose fix.
    fn estimate(&self, t: f64) -> Option<State>;
}

/// Settings of [`DeadReckoning`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DeadReckoningConfig {
    /// Wheel radius and track width.
    pub geometry: RobotGeometry,
    /// Fraction of a fix's position innovation applied, in (0, 1] (default 0.5).
    pub position_gain: f64,
    /// Fraction of a fix's heading innovation applied, in (0, 1] (default 0.5).
    pub heading_gain: f64,
    /// Fixes farther than this from the prediction are outliers, m (default 0.5).
    pub gate: f64,
    /// Consecutive outliers after which the filter re-anchors on the fix (default 3).
    pub reset_after: u32,
    /// How far back the history reaches, s (default 1).
    pub history: f64,
}

impl Default for DeadReckoningConfig {
    fn default() -> Self {
        Self {
            geometry: RobotGeometry::default(),
            position_gain: 0.5,
            heading_gain: 0.5,
            gate: 0.5,
            reset_after: 3,
            history: 1.0,
        }
    }
}

/// Odometry dead reckoning with camera-fix corrections (see the module doc).
#[derive(Debug, Clone)]
pub struct DeadReckoning {
    config: DeadReckoningConfig,
    /// Estimate at `t` (its `v`, `omega` are the odometry held since).
    state: Option<State>,
    t: f64,
    /// Odometry known before the first fix.
    odo: (f64, f64),
    history: VecDeque<(f64, State)>,
    outliers: u32,
}

impl DeadReckoning {
    /// A filter with no estimate yet.
    pub fn new(config: DeadReckoningConfig) -> Self {
        Self {
            config,
            state: None,
            t: f64::NEG_INFINITY,
            odo: (0.0, 0.0),
            history: VecDeque::new(),
            outliers: 0,
        }
    }

    /// Number of consecutive rejected fixes.
    pub fn outliers(&self) -> u32 {
        self.outliers
    }

    fn state_at(&self, tc: f64) -> Option<State> {
        // The last history entry at or before tc, propagated to tc.
        let (t0, s0) = self
            .history
            .iter()
            .rev()
            .find(|(t, _)| *t <= tc)
            .copied()
            .or_else(|| self.history.front().copied())?;
        Some(exact_step(&s0, s0.v, s0.omega, (tc - t0).max(0.0)))
    }
}

impl LocalEstimator for DeadReckoning {
    fn update(&mut self, obs: &Observation) {
        let t = obs.t;
        if !t.is_finite() || t < self.t {
            return;
        }
        // Predict to t with the odometry held since the last update.
        if let Some(s) = self.state {
            self.state = Some(exact_step(&s, s.v, s.omega, t - self.t));
        }
        self.t = t;
        // New odometry for the next interval.
        let odo = if let Some(w) = obs.wheels {
            Some(self.config.geometry.body_from_wheels(w.left, w.right))
        } else {
            obs.odometry.map(|o| (o.v, o.omega))
        };
        if let Some((v, w)) = odo.filter(|(v, w)| v.is_finite() && w.is_finite()) {
            self.odo = (v, w);
            if let Some(s) = self.state.as_mut() {
                s.v = v;
                s.omega = w;
            }
        }
        // Correct with a camera fix.
        if let Some(p) = obs.pose {
            let valid = p.x.is_finite() && p.y.is_finite() && p.theta.is_finite();
            let tc = p.t.filter(|tc| tc.is_finite() && *tc <= t).unwrap_or(t);
            match (valid, self.state) {
                (false, _) => {}
                (true, None) => {
                    let anchored = State {
                        x: p.x,
                        y: p.y,
                        theta: p.theta,
                        v: self.odo.0,
                        omega: self.odo.1,
                    };
                    // Fix at tc, propagated to t.
                    self.state = Some(exact_step(&anchored, anchored.v, anchored.omega, t - tc));
                    self.history.clear();
                }
                (true, Some(mut s)) => {
                    let then = self.state_at(tc).unwrap_or(s);
                    let (dx, dy) = (p.x - then.x, p.y - then.y);
                    let dth = wrap_angle(p.theta - then.theta);
                    if dx.hypot(dy) > self.config.gate {
                        self.outliers += 1;
                        if self.outliers >= self.config.reset_after.max(1) {
                            let anchored = State {
                                x: p.x,
                                y: p.y,
                                theta: p.theta,
                                ..s
                            };
                            s = exact_step(&anchored, s.v, s.omega, t - tc);
                            self.history.clear();
                            self.outliers = 0;
                        }
                    } else {
                        self.outliers = 0;
                        let kp = self.config.position_gain.clamp(0.0, 1.0);
                        let kh = self.config.heading_gain.clamp(0.0, 1.0);
                        s.x += kp * dx;
                        s.y += kp * dy;
                        s.theta = wrap_angle(s.theta + kh * dth);
                    }
                    self.state = Some(s);
                }
            }
        }
        if let Some(s) = self.state {
            self.history.push_back((t, s));
            while self
                .history
                .front()
                .is_some_and(|(th, _)| *th < t - self.config.history.max(0.0))
                && self.history.len() > 1
            {
                self.history.pop_front();
            }
        }
    }

    fn estimate(&self, t: f64) -> Option<State> {
        let s = self.state?;
        let dt = if t.is_finite() {
            (t - self.t).max(0.0)
        } else {
            0.0
        };
        let mut out = exact_step(&s, s.v, s.omega, dt);
        out.theta = wrap_angle(out.theta);
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::{PoseFix, Wheels};

    fn wheels_for(g: &RobotGeometry, v: f64, w: f64) -> Wheels {
        let (l, r) = g.wheels_from_body(v, w);
        Wheels { left: l, right: r }
    }

    #[test]
    fn no_estimate_before_a_fix_then_exact_dead_reckoning() {
        let cfg = DeadReckoningConfig::default();
        let g = cfg.geometry;
        let mut f = DeadReckoning::new(cfg);
        f.update(&Observation {
            t: 0.0,
            wheels: Some(wheels_for(&g, 0.4, 0.5)),
            ..Default::default()
        });
        assert!(f.estimate(0.0).is_none());
        f.update(&Observation {
            t: 0.1,
            pose: Some(PoseFix {
                x: 1.0,
                y: 2.0,
                theta: 0.3,
                t: Some(0.1),
            }),
            ..Default::default()
        });
        let mut truth = State {
            x: 1.0,
            y: 2.0,
            theta: 0.3,
            v: 0.4,
            omega: 0.5,
        };
        for k in 2..=30 {
            let t = k as f64 * 0.1;
            f.update(&Observation {
                t,
                wheels: Some(wheels_for(&g, 0.4, 0.5)),
                ..Default::default()
            });
            truth = exact_step(&truth, 0.4, 0.5, 0.1);
        }
        let e = f.estimate(3.0).unwrap();
        assert!((e.x - truth.x).abs() < 1e-9 && (e.y - truth.y).abs() < 1e-9);
        assert!((e.v - 0.4).abs() < 1e-12);
    }

    #[test]
    fn late_fixes_correct_drift_and_outliers_are_gated() {
        let cfg = DeadReckoningConfig::default();
        let g = cfg.geometry;
        let mut f = DeadReckoning::new(cfg);
        // Odometry reads 10% fast (slip): the camera has to pull it back.
        let mut truth = State::at_rest(0.0, 0.0, 0.0);
        f.update(&Observation {
            t: 0.0,
            wheels: Some(wheels_for(&g, 0.55, 0.0)),
            pose: Some(PoseFix {
                x: 0.0,
                y: 0.0,
                theta: 0.0,
                t: Some(0.0),
            }),
            ..Default::default()
        });
        let mut past = vec![(0.0, truth)];
        for k in 1..=200 {
            let t = k as f64 * 0.02;
            truth = exact_step(&truth, 0.5, 0.0, 0.02);
            past.push((t, truth));
            // A fix every 0.1 s, captured 0.04 s earlier.
            let pose = (k % 5 == 0).then(|| {
                let (tc, s) = past[k - 2];
                PoseFix {
                    x: s.x,
                    y: s.y,
                    theta: s.theta,
                    t: Some(tc),
                }
            });
            f.update(&Observation {
                t,
                wheels: Some(wheels_for(&g, 0.55, 0.0)),
                pose,
                ..Default::default()
            });
        }
        let e = f.estimate(4.0).unwrap();
        assert!((e.x - truth.x).abs() < 0.05, "{} vs {}", e.x, truth.x);
        // One outlier is rejected.
        f.update(&Observation {
            t: 4.02,
            pose: Some(PoseFix {
                x: 50.0,
                y: 0.0,
                theta: 0.0,
                t: None,
            }),
            ..Default::default()
        });
        assert_eq!(f.outliers(), 1);
        assert!(f.estimate(4.02).unwrap().x < 3.0);
        // NaN and out-of-order observations are ignored.
        f.update(&Observation {
            t: f64::NAN,
            ..Default::default()
        });
        f.update(&Observation {
            t: 1.0,
            ..Default::default()
        });
        assert!(f.estimate(4.02).unwrap().x.is_finite());
    }
}
