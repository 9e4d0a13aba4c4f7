//! The vehicle's control core: the latest plan, the [`Watchdog`], the
//! [`TrackingController`] and the brake, stepped at control rate with time passed in.
//!
//! Each tick: the watchdog decides; when it lets the plan through, the tracking
//! controller computes `(v, ω)` from the local estimate at `t − plan.t0` on the plan's
//! trajectory; otherwise (or when the estimate is missing or the command is not finite)
//! the brake ramps the last command to zero. Pure.

use super::watchdog::{Accepted, Brake, BrakeReason, Decision, Watchdog, WatchdogConfig};
use crate::control::{TrackingController, TrackingGains};
use crate::model::{Limits, State};
use crate::wire::Plan;
use serde::{Deserialize, Serialize};

/// Settings of the control core.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct AutopilotConfig {
    /// The vehicle's actuation limits.
    pub limits: Limits,
    /// Tracking controller gains.
    pub gains: TrackingGains,
    /// Watchdog settings.
    pub watchdog: WatchdogConfig,
    /// Braking decelerations.
    pub brake: Brake,
}

/// One tick's command.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Command {
    /// Forward speed, m/s.
    pub v: f64,
    /// Turn rate, rad/s.
    pub omega: f64,
    /// Why the vehicle brakes (`None`: tracking the plan).
    pub brake: Option<BrakeReason>,
    /// `seq` of the plan tracked (or held).
    pub plan_seq: Option<u64>,
}

/// The control core (see the module doc).
#[derive(Debug, Clone)]
pub struct Autopilot {
    config: AutopilotConfig,
    watchdog: Watchdog,
    controller: TrackingController,
    last_cmd: (f64, f64),
    last_t: Option<f64>,
    braking: bool,
    plans: u64,
}

impl Autopilot {
    /// A core holding no plan (it brakes until one arrives).
    pub fn new(config: AutopilotConfig) -> Self {
        Self {
            config,
            watchdog: Watchdog::new(config.watchdog),
            controller: TrackingController::new(config.gains, config.limits),
            last_cmd: (0.0, 0.0),
            last_t: None,
            braking: true,
            plans: 0,
        }
    }

    /// The settings.
    pub fn config(&self) -> &AutopilotConfig {
        &self.config
    }

    /// The watchdog (plan held, last brake reason).
    pub fn watchdog(&self) -> &Watchdog {
        &self.watchdog
    }

    /// Mutable watchdog (commanded stop, forget).
    pub fn watchdog_mut(&mut self) -> &mut Watchdog {
        &mut self.watchdog
    }

    /// Plans accepted so far.
    pub fn plans_accepted(&self) -> u64 {
        self.plans
    }

    /// Offers a plan received from the service (epoch 0, no clock check).
    pub fn on_plan(&mut self, plan: Plan) -> Accepted {
        self.on_plan_at(0, plan, None)
    }

    /// Offers a plan of service epoch `epoch` received at vehicle time `now`
    /// ([`Watchdog::accept_at`]).
    pub fn on_plan_at(&mut self, epoch: u64, plan: Plan, now: Option<f64>) -> Accepted {
        let a = self.watchdog.accept_at(epoch, plan, now);
        if matches!(a, Accepted::New | Accepted::Invalid) {
            self.plans += 1;
        }
        a
    }

    /// The command at time `t` (vehicle clock, s) from the local `estimate`.
    pub fn tick(&mut self, t: f64, estimate: Option<&State>) -> Command {
        let dt = match self.last_t {
            Some(t0) if t.is_finite() && t > t0 => t - t0,
            _ => 0.0,
        };
        if t.is_finite() {
            self.last_t = Some(t);
        }
        let mut brake = None;
        let mut cmd = None;
        let plan_seq = match self.watchdog.decide(t) {
            Decision::Track(plan) => {
                match estimate.filter(|e| e.validate().is_ok()) {
                    Some(est) => {
                        if self.braking {
                            // Resume from rest: no rate limit memory of an old plan.
                            self.controller.reset();
                        }
                        let (v, w) = self.controller.command(t - plan.t0, est, &plan.trajectory);
                        if v.is_finite() && w.is_finite() {
                            cmd = Some((v, w));
                        } else {
                            brake = Some(BrakeReason::Invalid);
                        }
                    }
                    None => brake = Some(BrakeReason::Invalid),
                }
                Some(plan.seq)
            }
            Decision::Brake(r) => {
                brake = Some(r);
                self.watchdog.plan().map(|p| p.seq)
            }
        };
        let (v, omega) = match cmd {
            Some(c) => {
                self.braking = false;
                c
            }
            None => {
                self.braking = true;
                self.config.brake.step(self.last_cmd.0, self.last_cmd.1, dt)
            }
        };
        self.last_cmd = (v, omega);
        Command {
            v,
            omega,
            brake,
            plan_seq,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::trajectory::rollout;

    fn straight_plan(seq: u64, t0: f64) -> Plan {
        Plan {
            vehicle: "r".into(),
            seq,
            t0,
            valid_until: t0 + 1.0,
            mode: "tracking".into(),
            trajectory: rollout(&State::at_rest(0.0, 0.0, 0.0), 0.0, &[(0.8, 0.0); 30], 0.1),
        }
    }

    #[test]
    fn tracks_then_brakes_to_zero_when_the_plan_goes_stale() {
        let mut ap = Autopilot::new(AutopilotConfig::default());
        let mut est = State::at_rest(0.0, 0.0, 0.0);
        // No plan: zero command.
        let c = ap.tick(0.0, Some(&est));
        assert_eq!(
            (c.v, c.omega, c.brake),
            (0.0, 0.0, Some(BrakeReason::NoPlan))
        );
        ap.on_plan(straight_plan(1, 0.0));
        let dt = 0.02;
        let mut t = 0.0;
        let mut peak: f64 = 0.0;
        while t < 1.05 {
            t += dt;
            let c = ap.tick(t, Some(&est));
            assert_eq!(c.brake, None);
            est = crate::model::unicycle::exact_step(&est, c.v, c.omega, dt);
            peak = peak.max(c.v);
        }
        assert!(peak > 0.7);
        // valid_until = 1.0, grace 0.1: braking from ~0.8 m/s at 2 m/s² takes 0.4 s.
        let mut stale_v = Vec::new();
        while t < 2.0 {
            t += dt;
            let c = ap.tick(t, Some(&est));
            if c.brake.is_some() {
                assert_eq!(c.brake, Some(BrakeReason::Stale));
                stale_v.push(c.v);
            }
        }
        assert!(stale_v.windows(2).all(|w| w[1] <= w[0]));
        assert_eq!(*stale_v.last().unwrap(), 0.0);
        assert!(stale_v.len() > 10);
    }

    #[test]
    fn missing_or_nan_estimate_brakes() {
        let mut ap = Autopilot::new(AutopilotConfig::default());
        ap.on_plan(straight_plan(1, 0.0));
        let c = ap.tick(0.1, None);
        assert_eq!(c.brake, Some(BrakeReason::Invalid));
        let bad = State {
            x: f64::NAN,
            ..State::default()
        };
        let c = ap.tick(0.2, Some(&bad));
        assert_eq!(c.brake, Some(BrakeReason::Invalid));
        assert_eq!(c.plan_seq, Some(1));
        let c = ap.tick(0.3, Some(&State::at_rest(0.0, 0.0, 0.0)));
        assert_eq!(c.brake, None);
        assert!(c.v > 0.0);
    }

    #[test]
    fn stopped_plan_brakes_immediately() {
        let mut ap = Autopilot::new(AutopilotConfig::default());
        ap.on_plan(straight_plan(1, 0.0));
        let est = State::at_rest(0.0, 0.0, 0.0);
        for k in 1..10 {
            ap.tick(k as f64 * 0.02, Some(&est));
        }
        let mut stop = straight_plan(2, 0.2);
        stop.mode = "stopped".into();
        stop.trajectory.truncate(1);
        assert_eq!(ap.on_plan(stop), Accepted::New);
        let c = ap.tick(0.22, Some(&est));
        assert_eq!(c.brake, Some(BrakeReason::Stopped));
        assert_eq!(ap.plans_accepted(), 2);
    }
}
