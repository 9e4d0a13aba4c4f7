//! The two baselines every observer is scored against (no filter, no slip model):
//!
//! - [`ReanchoredOdometry`]: wheel-odometry dead reckoning re-anchored at each camera
//!   fix's *capture time*: the fix's pose at `t_c`, then exact unicycle arcs with every
//!   wheel reading since `t_c` (each reading is the mean speed over the interval ending
//!   at its time), held to now.
//! - [`HoldLastFix`]: the last camera fix, as it is.
//!
//! Both take the contract's `wire::Observation`s (fixes in any order; the newest capture
//! time wins) and answer an [`Estimate`] without covariance (an empty `covariance`).
//! Pure: time comes in the observations.

use super::RobotGeometry;
use crate::model::unicycle::exact_step;
use crate::model::{wrap_angle, State};
use crate::wire::{Estimate, Observation};
use std::collections::VecDeque;

/// How long wheel readings are kept for re-anchoring, s.
const KEEP_S: f64 = 2.0;

/// An estimate with `state` at `t` and no covariance.
fn estimate_of(t: f64, s: &State) -> Estimate {
    Estimate {
        t,
        x: s.x,
        y: s.y,
        theta: wrap_angle(s.theta),
        v: s.v,
        omega: s.omega,
        slip_ratio: 0.0,
        slip_angle: 0.0,
        covariance: Vec::new(),
    }
}

/// The newest valid camera fix of `obs`: `(capture time, x, y, θ)`.
fn fix_of(obs: &Observation) -> Option<(f64, f64, f64, f64)> {
    let p = obs.pose?;
    let tc = p.t.unwrap_or(obs.t);
    [tc, p.x, p.y, p.theta]
        .iter()
        .all(|v| v.is_finite())
        .then_some((tc, p.x, p.y, p.theta))
}

/// Odometry dead reckoning re-anchored at each fix's capture time (see the module docs).
#[derive(Debug, Clone)]
pub struct ReanchoredOdometry {
    geometry: RobotGeometry,
    /// `(t, v, ω)` of the wheel readings, oldest first.
    readings: VecDeque<(f64, f64, f64)>,
    /// The newest fix `(t_c, pose)`.
    anchor: Option<(f64, State)>,
    t: f64,
}

impl ReanchoredOdometry {
    /// No estimate until the first fix.
    pub fn new(geometry: RobotGeometry) -> Self {
        Self {
            geometry,
            readings: VecDeque::new(),
            anchor: None,
            t: f64::NEG_INFINITY,
        }
    }

    /// Takes one observation; the estimate at the newest time seen (`None` before the
    /// first fix).
    pub fn update(&mut self, obs: &Observation) -> Option<Estimate> {
        if obs.t.is_finite() {
            self.t = self.t.max(obs.t);
        }
        if let Some(w) = obs.wheels {
            let (v, om) = self.geometry.body_from_wheels(w.left, w.right);
            let newer = self.readings.back().is_none_or(|r| obs.t > r.0);
            if v.is_finite() && om.is_finite() && obs.t.is_finite() && newer {
                self.readings.push_back((obs.t, v, om));
            }
        } else if let Some(o) = obs.odometry {
            let newer = self.readings.back().is_none_or(|r| obs.t > r.0);
            if o.v.is_finite() && o.omega.is_finite() && obs.t.is_finite() && newer {
                self.readings.push_back((obs.t, o.v, o.omega));
            }
        }
        while self.readings.front().is_some_and(|r| r.0 < self.t - KEEP_S) {
            self.readings.pop_front();
        }
        if let Some((tc, x, y, th)) = fix_of(obs) {
            if self.anchor.is_none_or(|(ta, _)| tc >= ta) {
                self.anchor = Some((tc, State::at_rest(x, y, th)));
            }
        }
        self.estimate()
    }

    /// The fix re-anchored and dead-reckoned to the newest time.
    pub fn estimate(&self) -> Option<Estimate> {
        let (tc, pose) = self.anchor?;
        let mut s = pose;
        let mut t = tc;
        let (mut v, mut om) = (0.0, 0.0);
        for &(tr, rv, rw) in &self.readings {
            if tr <= tc {
                (v, om) = (rv, rw);
                continue;
            }
            let end = tr.min(self.t);
            s = exact_step(&s, rv, rw, end - t);
            t = end;
            (v, om) = (rv, rw);
        }
        if self.t > t {
            s = exact_step(&s, v, om, self.t - t);
        }
        s.v = v;
        s.omega = om;
        Some(estimate_of(self.t.max(tc), &s))
    }
}

/// The last camera fix, held (see the module docs).
#[derive(Debug, Clone, Default)]
pub struct HoldLastFix {
    fix: Option<(f64, State)>,
    t: f64,
}

impl HoldLastFix {
    /// No estimate until the first fix.
    pub fn new() -> Self {
        Self::default()
    }

    /// Takes one observation; the newest fix (`None` before the first).
    pub fn update(&mut self, obs: &Observation) -> Option<Estimate> {
        if obs.t.is_finite() {
            self.t = self.t.max(obs.t);
        }
        if let Some((tc, x, y, th)) = fix_of(obs) {
            if self.fix.is_none_or(|(tf, _)| tc >= tf) {
                self.fix = Some((tc, State::at_rest(x, y, th)));
            }
        }
        self.fix.map(|(_, s)| estimate_of(self.t, &s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::{PoseFix, Wheels};

    #[test]
    fn reanchors_at_the_capture_time_and_dead_reckons_the_wheels_since() {
        let g = RobotGeometry::default();
        let (l, r) = g.wheels_from_body(0.5, 0.0);
        let mut o = ReanchoredOdometry::new(g);
        let mut hold = HoldLastFix::new();
        for k in 1..=10 {
            let obs = Observation {
                t: 0.02 * k as f64,
                wheels: Some(Wheels { left: l, right: r }),
                ..Observation::default()
            };
            assert!(o.update(&obs).is_none() && hold.update(&obs).is_none());
        }
        // a fix captured at 0.1 s, delivered at 0.2 s: 0.1 s of 0.5 m/s since
        let late = Observation {
            t: 0.2,
            pose: Some(PoseFix {
                x: 1.0,
                y: 2.0,
                theta: 0.0,
                t: Some(0.1),
            }),
            ..Observation::default()
        };
        let e = o.update(&late).unwrap();
        assert!(
            (e.x - 1.05).abs() < 1e-9 && (e.y - 2.0).abs() < 1e-12,
            "{e:?}"
        );
        let h = hold.update(&late).unwrap();
        assert_eq!((h.x, h.t), (1.0, 0.2));
        // an older fix arriving after it changes nothing
        let older = Observation {
            t: 0.2,
            pose: Some(PoseFix {
                x: 9.0,
                y: 9.0,
                theta: 0.0,
                t: Some(0.05),
            }),
            ..Observation::default()
        };
        assert_eq!(o.update(&older).unwrap().x, e.x);
        assert_eq!(hold.update(&older).unwrap().x, 1.0);
    }
}
