//! The vehicle's watchdog: decides, at every control tick, whether the latest plan may
//! be tracked or the vehicle must brake to a stop.
//!
//! Failsafe rules (in the spirit of ros2_control's `diff_drive_controller` command
//! timeout and PX4's offboard-loss failsafe): brake when there is **no plan**, when the
//! plan is **stale** (the clock is past its `valid_until` plus a grace period, or past
//! the end of its trajectory), when the service says **`stopped`** (link lost, no
//! mission) or **`infeasible`**, and when the plan is **invalid** (empty trajectory,
//! non-finite numbers, non-increasing times). Plans are ordered by `(epoch, seq)`
//! ([`crate::wire::signing::is_newer`]: the service's epoch grows with each of its
//! starts), never by `t0`: a plan not newer than the one held is ignored, so a late
//! duplicate never revives a stopped vehicle and a forged `t0` wins nothing. A plan
//! whose `t0` lies further in the future than [`WatchdogConfig::max_future`] is
//! refused.
//!
//! Time is passed in (seconds on the vehicle's clock, the clock of the observations'
//! `t`), so the state machine is pure and tested with a fake clock. [`Brake`] turns a
//! "brake" decision into a deceleration-limited ramp of `(v, ω)` to zero.

use crate::wire::Plan;
use serde::{Deserialize, Serialize};

/// Why the watchdog brakes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BrakeReason {
    /// No plan received yet.
    NoPlan,
    /// The plan's `valid_until` (plus grace) or its trajectory's end has passed.
    Stale,
    /// The service published a `stopped` plan.
    Stopped,
    /// The service published an `infeasible` plan.
    Infeasible,
    /// The plan is malformed (empty, NaN, times not increasing).
    Invalid,
    /// Commanded by the operator or on shutdown.
    Commanded,
}

impl BrakeReason {
    /// A short name (`no-plan`, `stale`, ...).
    pub fn as_str(&self) -> &'static str {
        match self {
            BrakeReason::NoPlan => "no-plan",
            BrakeReason::Stale => "stale",
            BrakeReason::Stopped => "stopped",
            BrakeReason::Infeasible => "infeasible",
            BrakeReason::Invalid => "invalid",
            BrakeReason::Commanded => "commanded",
        }
    }
}

/// What to do at this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decision<'a> {
    /// Track this plan.
    Track(&'a Plan),
    /// Brake to zero.
    Brake(BrakeReason),
}

/// Outcome of offering a plan to the watchdog.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Accepted {
    /// The plan replaces the held one.
    New,
    /// Ignored: not newer than the held plan.
    Old,
    /// Held, but it is invalid: the vehicle brakes until a valid plan arrives.
    Invalid,
    /// Refused: its `t0` is further ahead of the vehicle's clock than
    /// [`WatchdogConfig::max_future`] (the held plan stays).
    Future,
}

/// Watchdog settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct WatchdogConfig {
    /// Extra time past `valid_until` a plan is still tracked, s (default 0.1: about one
    /// missed camera frame).
    pub grace: f64,
    /// Largest `t0` ahead of the vehicle's clock accepted, s (default 1: the service
    /// plans from observations, whose times are the vehicle's past).
    pub max_future: f64,
}

impl Default for WatchdogConfig {
    fn default() -> Self {
        Self {
            grace: 0.1,
            max_future: 1.0,
        }
    }
}

/// The watchdog state machine (see the module doc).
#[derive(Debug, Clone, Default)]
pub struct Watchdog {
    config: WatchdogConfig,
    plan: Option<Plan>,
    epoch: u64,
    invalid: bool,
    commanded_stop: bool,
    last: Option<BrakeReason>,
}

/// Whether a plan's trajectory is usable: non-empty, finite, strictly increasing times
/// starting at or after 0, finite `t0`/`valid_until`.
pub fn plan_is_valid(plan: &Plan) -> bool {
    if !plan.t0.is_finite() || plan.valid_until.is_nan() || plan.trajectory.is_empty() {
        return false;
    }
    let finite = plan.trajectory.iter().all(|p| {
        p.t.is_finite()
            && p.x.is_finite()
            && p.y.is_finite()
            && p.theta.is_finite()
            && p.v.is_finite()
            && p.omega.is_finite()
    });
    finite && plan.trajectory[0].t >= -1e-9 && plan.trajectory.windows(2).all(|w| w[1].t > w[0].t)
}

impl Watchdog {
    /// A watchdog holding no plan.
    pub fn new(config: WatchdogConfig) -> Self {
        Self {
            config,
            ..Self::default()
        }
    }

    /// The plan held (valid or not).
    pub fn plan(&self) -> Option<&Plan> {
        self.plan.as_ref()
    }

    /// Offers a plan of epoch 0 without a clock check (tests, plans without a seal):
    /// [`Self::accept_at`]`(0, plan, None)`.
    pub fn accept(&mut self, plan: Plan) -> Accepted {
        self.accept_at(0, plan, None)
    }

    /// Offers a received plan of service epoch `epoch` at vehicle time `now` (s; `None`
    /// skips the future check). It replaces the held plan when `(epoch, seq)` is newer
    /// and its `t0` is at most [`WatchdogConfig::max_future`] ahead of `now`.
    pub fn accept_at(&mut self, epoch: u64, plan: Plan, now: Option<f64>) -> Accepted {
        if let Some(held) = &self.plan {
            if !crate::wire::signing::is_newer(epoch, plan.seq, self.epoch, held.seq) {
                return Accepted::Old;
            }
        }
        if let Some(now) = now {
            // NaN `t0` or `now` falls through to the validity check (held, braking).
            if plan.t0 > now + self.config.max_future.max(0.0) {
                return Accepted::Future;
            }
        }
        self.invalid = !plan_is_valid(&plan);
        self.epoch = epoch;
        self.plan = Some(plan);
        if self.invalid {
            Accepted::Invalid
        } else {
            Accepted::New
        }
    }

    /// Latches a commanded stop (operator, shutdown) until [`Self::resume`].
    pub fn command_stop(&mut self) {
        self.commanded_stop = true;
    }

    /// Clears a commanded stop.
    pub fn resume(&mut self) {
        self.commanded_stop = false;
    }

    /// Forgets the plan (e.g. the link to the service was lost): brake until a new
    /// plan arrives.
    pub fn forget(&mut self) {
        self.plan = None;
        self.invalid = false;
    }

    /// The decision at time `now` (vehicle clock, s). NaN `now` brakes.
    pub fn decide(&mut self, now: f64) -> Decision<'_> {
        let reason = self.brake_reason(now);
        self.last = reason;
        match (reason, &self.plan) {
            (None, Some(p)) => Decision::Track(p),
            (Some(r), _) => Decision::Brake(r),
            (None, None) => Decision::Brake(BrakeReason::NoPlan),
        }
    }

    /// The reason of the last [`Self::decide`] that braked (`None` while tracking).
    pub fn last_brake_reason(&self) -> Option<BrakeReason> {
        self.last
    }

    fn brake_reason(&self, now: f64) -> Option<BrakeReason> {
        if self.commanded_stop {
            return Some(BrakeReason::Commanded);
        }
        let Some(plan) = &self.plan else {
            return Some(BrakeReason::NoPlan);
        };
        if self.invalid || !now.is_finite() {
            return Some(BrakeReason::Invalid);
        }
        match plan.mode.as_str() {
            "stopped" => return Some(BrakeReason::Stopped),
            "infeasible" => return Some(BrakeReason::Infeasible),
            _ => {}
        }
        let end = plan.t0 + plan.trajectory.last().map_or(0.0, |p| p.t);
        let grace = self.config.grace.max(0.0);
        if now > plan.valid_until + grace || now > end + grace {
            return Some(BrakeReason::Stale);
        }
        None
    }
}

/// Braking decelerations used to ramp `(v, ω)` to zero.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Brake {
    /// Linear deceleration, m/s² (default 2).
    pub decel: f64,
    /// Angular deceleration, rad/s² (default 8).
    pub yaw_decel: f64,
}

impl Default for Brake {
    fn default() -> Self {
        Self {
            decel: 2.0,
            yaw_decel: 8.0,
        }
    }
}

impl Brake {
    /// The next command when braking from `(v, ω)` over `dt` seconds: each moves
    /// toward zero by at most its deceleration times `dt`, never past zero. Non-finite
    /// inputs give an immediate zero.
    pub fn step(&self, v: f64, omega: f64, dt: f64) -> (f64, f64) {
        let dt = if dt.is_finite() { dt.max(0.0) } else { 0.0 };
        let toward_zero = |x: f64, rate: f64| {
            if !x.is_finite() || !rate.is_finite() || rate <= 0.0 {
                return 0.0;
            }
            let d = rate * dt;
            // A relative tolerance so that exact multiples of the step end at zero.
            if x.abs() <= d * (1.0 + 1e-9) {
                0.0
            } else {
                x - d * x.signum()
            }
        };
        (
            toward_zero(v, self.decel),
            toward_zero(omega, self.yaw_decel),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{trajectory::rollout, State};

    fn plan(seq: u64, t0: f64, valid_for: f64, mode: &str) -> Plan {
        let traj = rollout(&State::at_rest(0.0, 0.0, 0.0), 0.0, &[(0.5, 0.0); 20], 0.1);
        Plan {
            vehicle: "r1".into(),
            seq,
            t0,
            valid_until: t0 + valid_for,
            mode: mode.into(),
            trajectory: traj,
        }
    }

    #[test]
    fn no_plan_brakes() {
        let mut w = Watchdog::new(WatchdogConfig::default());
        assert_eq!(w.decide(0.0), Decision::Brake(BrakeReason::NoPlan));
    }

    #[test]
    fn fresh_plan_tracks_then_goes_stale() {
        let mut w = Watchdog::new(WatchdogConfig::default());
        assert_eq!(w.accept(plan(1, 10.0, 0.5, "tracking")), Accepted::New);
        assert!(matches!(w.decide(10.0), Decision::Track(_)));
        assert!(matches!(w.decide(10.55), Decision::Track(_)));
        assert_eq!(w.decide(10.61), Decision::Brake(BrakeReason::Stale));
        assert_eq!(w.last_brake_reason(), Some(BrakeReason::Stale));
        // A new plan revives it.
        assert_eq!(w.accept(plan(2, 10.6, 0.5, "tracking")), Accepted::New);
        assert!(matches!(w.decide(10.7), Decision::Track(_)));
        assert_eq!(w.last_brake_reason(), None);
    }

    #[test]
    fn trajectory_end_is_stale_even_if_valid_until_is_later() {
        let mut w = Watchdog::new(WatchdogConfig {
            grace: 0.0,
            ..WatchdogConfig::default()
        });
        w.accept(plan(1, 0.0, 100.0, "tracking")); // trajectory ends at 2.0
        assert!(matches!(w.decide(1.99), Decision::Track(_)));
        assert_eq!(w.decide(2.01), Decision::Brake(BrakeReason::Stale));
    }

    #[test]
    fn stopped_and_infeasible_brake() {
        let mut w = Watchdog::new(WatchdogConfig::default());
        w.accept(plan(1, 0.0, 1.0, "tracking"));
        w.accept(plan(2, 0.2, 1.0, "stopped"));
        assert_eq!(w.decide(0.3), Decision::Brake(BrakeReason::Stopped));
        w.accept(plan(3, 0.4, 1.0, "infeasible"));
        assert_eq!(w.decide(0.5), Decision::Brake(BrakeReason::Infeasible));
    }

    #[test]
    fn old_plans_are_ignored_but_restarted_service_is_followed() {
        let mut w = Watchdog::new(WatchdogConfig::default());
        w.accept_at(7, plan(5, 1.0, 1.0, "stopped"), Some(1.0));
        // A late duplicate of an older tracking plan must not revive the vehicle.
        assert_eq!(
            w.accept_at(7, plan(4, 0.8, 1.0, "tracking"), Some(1.0)),
            Accepted::Old
        );
        assert_eq!(w.decide(1.1), Decision::Brake(BrakeReason::Stopped));
        // A later `t0` alone wins nothing.
        assert_eq!(
            w.accept_at(7, plan(5, 1.5, 1.0, "tracking"), Some(1.0)),
            Accepted::Old
        );
        // A plan of an older service run neither, whatever its seq.
        assert_eq!(
            w.accept_at(6, plan(99, 1.2, 1.0, "tracking"), Some(1.2)),
            Accepted::Old
        );
        // A restarted service (later epoch) starts again at seq 1.
        assert_eq!(
            w.accept_at(8, plan(1, 1.2, 1.0, "tracking"), Some(1.2)),
            Accepted::New
        );
        assert!(matches!(w.decide(1.3), Decision::Track(_)));
    }

    #[test]
    fn plans_from_the_future_are_refused() {
        let mut w = Watchdog::new(WatchdogConfig::default());
        w.accept_at(1, plan(1, 10.0, 1.0, "tracking"), Some(10.0));
        assert_eq!(
            w.accept_at(1, plan(2, 1e6, 1e9, "tracking"), Some(10.1)),
            Accepted::Future
        );
        assert_eq!(w.plan().unwrap().seq, 1);
        assert!(matches!(w.decide(10.2), Decision::Track(_)));
        // Within the tolerance it is taken.
        assert_eq!(
            w.accept_at(1, plan(3, 10.9, 1.0, "tracking"), Some(10.1)),
            Accepted::New
        );
    }

    #[test]
    fn nan_and_malformed_plans_brake() {
        let mut w = Watchdog::new(WatchdogConfig::default());
        let mut p = plan(1, 0.0, 1.0, "tracking");
        p.trajectory[3].omega = f64::NAN;
        assert_eq!(w.accept(p), Accepted::Invalid);
        assert_eq!(w.decide(0.1), Decision::Brake(BrakeReason::Invalid));
        let mut p = plan(2, 0.0, 1.0, "tracking");
        p.trajectory.clear();
        assert_eq!(w.accept(p), Accepted::Invalid);
        assert_eq!(w.decide(0.1), Decision::Brake(BrakeReason::Invalid));
        let mut p = plan(3, 0.0, 1.0, "tracking");
        p.trajectory[2].t = p.trajectory[1].t;
        assert_eq!(w.accept(p), Accepted::Invalid);
        w.accept(plan(4, 0.0, 1.0, "tracking"));
        assert_eq!(w.decide(f64::NAN), Decision::Brake(BrakeReason::Invalid));
        assert!(matches!(w.decide(0.1), Decision::Track(_)));
    }

    #[test]
    fn commanded_stop_and_forget() {
        let mut w = Watchdog::new(WatchdogConfig::default());
        w.accept(plan(1, 0.0, 1.0, "tracking"));
        w.command_stop();
        assert_eq!(w.decide(0.1), Decision::Brake(BrakeReason::Commanded));
        w.resume();
        assert!(matches!(w.decide(0.1), Decision::Track(_)));
        w.forget();
        assert_eq!(w.decide(0.1), Decision::Brake(BrakeReason::NoPlan));
    }

    #[test]
    fn brake_ramps_to_zero_without_overshoot() {
        let b = Brake {
            decel: 2.0,
            yaw_decel: 4.0,
        };
        let (mut v, mut w) = (1.0, -1.0);
        let mut steps = 0;
        while (v, w) != (0.0, 0.0) {
            let (nv, nw) = b.step(v, w, 0.1);
            assert!(nv <= v && nv >= 0.0);
            assert!(nw >= w && nw <= 0.0);
            (v, w) = (nv, nw);
            steps += 1;
            assert!(steps < 100);
        }
        assert_eq!(steps, 5); // 1 m/s at 2 m/s² in 0.1 s steps
        assert_eq!(b.step(f64::NAN, 1.0, 0.1).0, 0.0);
        assert_eq!(b.step(1.0, 1.0, f64::NAN), (1.0, 1.0));
    }
}
