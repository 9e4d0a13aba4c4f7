//! The one closed loop: a simulated pursuer driven by a [`Replanner`].
//!
//! Every `update_period` seconds the replanner is asked for a plan from the current
//! (simulated, exact) state with the world re-based to that instant; the pursuer then
//! holds the plan's zero-order-hold controls on exact unicycle arcs until the next
//! replan, as a vehicle that tracks its plan perfectly would. A plan that ends before
//! the next replan is followed by braking to a stop (`v = ω = 0`), as the vehicle's
//! watchdog does. The run ends at the capture (within the capture radius, located on
//! the held arc) or at the time limit.
//!
//! This is what one-shot `/v1/plan` answers of closed-loop planners (`decoupled`,
//! `barrier`), the studies and the lockstep demo run; the service runs the same
//! replanners on estimates instead of simulated states.

use super::{ReplanInput, Replanner};
use crate::error::{positive, ValidationError};
use crate::evaluate::{truncate_at_capture, Aim, SUBSAMPLE_STEP};
use crate::model::unicycle::exact_step;
use crate::model::{Obstacle, State, TrajectoryPoint};
use crate::plan::Scene;

/// Most replans of one run (`time_limit / update_period`).
pub const MAX_REPLANS: usize = 100_000;

/// Settings of a closed-loop run (s, m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopSettings {
    /// Time between replans (s).
    pub update_period: f64,
    /// Longest run (s).
    pub time_limit: f64,
    /// Capture radius (m).
    pub capture_radius: f64,
}

impl LoopSettings {
    /// Checks the settings.
    ///
    /// # Errors
    /// [`ValidationError`] naming `options.update_period` / `options.time_limit` when
    /// non-positive, non-finite, or when the run would take more than [`MAX_REPLANS`]
    /// replans.
    pub fn validate(&self) -> Result<(), ValidationError> {
        positive("options.update_period", self.update_period)?;
        positive("options.time_limit", self.time_limit)?;
        positive("options.capture_radius", self.capture_radius)?;
        if self.time_limit / self.update_period > MAX_REPLANS as f64 {
            return Err(ValidationError::new(
                "options.update_period",
                format!("time_limit / update_period must be at most {MAX_REPLANS} replans"),
            ));
        }
        Ok(())
    }
}

/// One replan of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplanRecord {
    /// Start of the replan (s from the start of the run).
    pub t0: f64,
    /// The replan's status word.
    pub status: String,
    /// Solver iterations.
    pub iterations: usize,
    /// Whether it was warm-started.
    pub warm: bool,
    /// Predicted intercept (s from the start of the run).
    pub t_intercept: Option<f64>,
    /// Wall time of the replan (ms), when the caller gave a stopwatch.
    pub solve_ms: Option<f64>,
}

/// A closed-loop run.
#[derive(Debug, Clone, PartialEq)]
pub struct ClosedLoopRun {
    /// The flown trajectory (ZOH, exact arcs), from `t = 0` to the capture or the time
    /// limit.
    pub trajectory: Vec<TrajectoryPoint>,
    /// Capture time (s), if captured.
    pub t_intercept: Option<f64>,
    /// Every replan, in order.
    pub replans: Vec<ReplanRecord>,
}

impl ClosedLoopRun {
    /// The replans' wall times (ms), where measured.
    pub fn solve_ms(&self) -> Vec<f64> {
        self.replans.iter().filter_map(|r| r.solve_ms).collect()
    }
}

/// The obstacles of `obstacles` re-based to time `t` (s).
pub fn obstacles_at(obstacles: &[Obstacle], t: f64) -> Vec<Obstacle> {
    obstacles.iter().map(|o| o.shifted(t)).collect()
}

/// `aim` re-based to time `t` (s).
pub fn aim_at(aim: &Aim, t: f64) -> Aim {
    match aim {
        Aim::Target(m) => Aim::Target(m.shifted(t)),
        other => *other,
    }
}

/// Runs `replanner` in closed loop on `scene` (see the module doc). `stopwatch`, when
/// given, returns the caller's wall clock in seconds; each replan is timed with it.
///
/// # Errors
/// [`ValidationError`] for bad settings, or what the replanner rejects.
pub fn run(
    scene: &Scene,
    replanner: &mut dyn Replanner,
    settings: &LoopSettings,
    stopwatch: Option<&dyn Fn() -> f64>,
) -> Result<ClosedLoopRun, ValidationError> {
    settings.validate()?;
    let period = settings.update_period;
    let mut s = scene.pursuer;
    let mut traj = vec![TrajectoryPoint::from_state(0.0, &s)];
    let mut replans = Vec::new();
    let captured = |p: crate::model::Vec2, t: f64| {
        scene
            .aim
            .position(t)
            .is_some_and(|a| (a - p).norm() <= settings.capture_radius)
    };
    let mut done = captured(s.position(), 0.0);
    let n = ((settings.time_limit / period) - 1e-9).ceil().max(1.0) as usize;
    for k in 0..n {
        // Done, or past the caller's deadline (the answer is dropped then).
        if done || scene.budget.cancelled() {
            break;
        }
        let t0 = k as f64 * period;
        let obstacles = obstacles_at(&scene.obstacles, t0);
        let input = ReplanInput {
            t0,
            state: s,
            aim: aim_at(&scene.aim, t0),
            obstacles: &obstacles,
        };
        let started = stopwatch.map(|c| c());
        let rep = replanner.replan(&input)?;
        let solve_ms = stopwatch.zip(started).map(|(c, a)| (c() - a) * 1e3);
        replans.push(ReplanRecord {
            t0,
            status: rep.status.clone(),
            iterations: rep.iterations,
            warm: rep.warm,
            t_intercept: rep.t_intercept.map(|ti| t0 + ti),
            solve_ms,
        });
        let span = period.min(settings.time_limit - t0);
        done = follow(&mut traj, &mut s, &rep.trajectory, t0, span, &captured);
    }
    let t_intercept = truncate_at_capture(&mut traj, &scene.aim, settings.capture_radius);
    Ok(ClosedLoopRun {
        trajectory: traj,
        t_intercept,
        replans,
    })
}

/// Holds `plan`'s controls (times from `t0`) from state `s` for `span` seconds,
/// appending to `traj`; brakes to a stop past the plan's end. Returns whether the aim
/// was captured (the run stops there).
fn follow(
    traj: &mut Vec<TrajectoryPoint>,
    s: &mut State,
    plan: &[TrajectoryPoint],
    t0: f64,
    span: f64,
    captured: &dyn Fn(crate::model::Vec2, f64) -> bool,
) -> bool {
    let mut tau = 0.0;
    while tau < span - 1e-12 {
        // the plan segment holding at tau (none: past the end → stopped)
        let i = plan.partition_point(|p| p.t <= tau + 1e-12);
        let (v, w, mode, until) = if i == 0 || i >= plan.len() {
            (0.0, 0.0, None, span)
        } else {
            let p = &plan[i - 1];
            (p.v, p.omega, p.mode, plan[i].t.min(span))
        };
        let dt = (until - tau).max(1e-12);
        if let Some(last) = traj.last_mut() {
            last.v = v;
            last.omega = w;
            last.mode = mode;
        }
        s.v = v;
        s.omega = w;
        let t_start = t0 + tau;
        let rel = (v.abs() + 10.0) * dt;
        let nsub = ((rel / SUBSAMPLE_STEP).ceil() as usize).clamp(1, 100_000);
        let mut hit = false;
        for j in 1..=nsub {
            let h = dt * j as f64 / nsub as f64;
            if captured(exact_step(s, v, w, h).position(), t_start + h) {
                hit = true;
                break;
            }
        }
        *s = exact_step(s, v, w, dt);
        let mut p = TrajectoryPoint::from_state(t_start + dt, s);
        p.mode = mode;
        traj.push(p);
        tau = until;
        if hit {
            return true;
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Limits, TargetMotion, Vec2};
    use crate::plan::replan::{replanner, Replan};
    use crate::plan::PlannerKind;

    fn scene(target: TargetMotion) -> Scene {
        let req: crate::wire::PlanRequest = serde_json::from_value(serde_json::json!({
            "pursuer": {"x": 0.0, "y": 0.0, "theta": 0.0},
            "limits": {"v_max": 1.0, "omega_max": 2.0},
            "target": {"x": target.x, "y": target.y, "vx": target.vx, "vy": target.vy},
            "planner": "intercept"
        }))
        .unwrap();
        Scene::from_request(&req).unwrap()
    }

    /// A replanner that always drives straight at 1 m/s for 0.05 s (shorter than the
    /// period), so the loop must brake for the rest of each period.
    struct Stutter;
    impl Replanner for Stutter {
        fn kind(&self) -> PlannerKind {
            PlannerKind::PurePursuit
        }
        fn replan(&mut self, input: &ReplanInput) -> Result<Replan, ValidationError> {
            let mut s = input.state;
            s.v = 1.0;
            s.omega = 0.0;
            let end = exact_step(&s, 1.0, 0.0, 0.05);
            Ok(Replan {
                status: "tracking".into(),
                trajectory: vec![
                    TrajectoryPoint::from_state(0.0, &s),
                    TrajectoryPoint::from_state(0.05, &end),
                ],
                ..Replan::default()
            })
        }
        fn reset(&mut self) {}
    }

    #[test]
    fn a_short_plan_is_followed_then_braked() {
        let sc = scene(TargetMotion::stationary(10.0, 0.0));
        let set = LoopSettings {
            update_period: 0.1,
            time_limit: 1.0,
            capture_radius: 0.05,
        };
        let run = run(&sc, &mut Stutter, &set, None).unwrap();
        assert_eq!(run.replans.len(), 10);
        assert_eq!(run.t_intercept, None);
        // half of every period at 1 m/s
        let last = run.trajectory.last().unwrap();
        assert!((last.t - 1.0).abs() < 1e-9);
        assert!((last.x - 0.5).abs() < 1e-9, "x = {}", last.x);
    }

    #[test]
    fn intercept_replans_capture_a_moving_target() {
        let sc = scene(TargetMotion::constant_velocity(3.0, 1.0, 0.2, 0.0));
        let mut rp = replanner(PlannerKind::Intercept, &sc).unwrap();
        let set = LoopSettings {
            update_period: 0.2,
            time_limit: 20.0,
            capture_radius: 0.05,
        };
        let run = run(&sc, rp.as_mut(), &set, None).unwrap();
        let tc = run.t_intercept.expect("captured");
        let last = run.trajectory.last().unwrap();
        let tgt = sc.aim.position(tc).unwrap();
        assert!(((Vec2::new(last.x, last.y) - tgt).norm() - 0.05).abs() < 1e-6);
        // the closed loop on the exact model follows the optimum: it captures no
        // later than the first open-loop plan predicted (plus one replan period)
        let first = run.replans[0].t_intercept.expect("first plan intercepts");
        assert!(tc <= first + 0.2, "captured {tc} vs predicted {first}");
        assert!(run.replans.len() >= 2);
        let _ = Limits::default();
    }

    #[test]
    fn bad_settings_name_the_option() {
        let sc = scene(TargetMotion::stationary(1.0, 0.0));
        let set = LoopSettings {
            update_period: 0.0,
            time_limit: 1.0,
            capture_radius: 0.05,
        };
        assert_eq!(
            run(&sc, &mut Stutter, &set, None).unwrap_err().field,
            "options.update_period"
        );
    }
}
