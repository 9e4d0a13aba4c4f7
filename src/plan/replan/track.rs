//! Tracking after the capture: [`TrackAfterCapture`], the receding-horizon loop's answer
//! once the pursuer has caught its target, and the tracking law it flies
//! ([`extend_tracking`]).
//!
//! A pursuit does not end at the intercept: the vehicle then follows the target. Each
//! replan after the capture used to be a new intercept solve of a gap the size of the
//! estimate's noise (a few centimetres), and each of its plans ended (and braked) at a
//! new capture a fraction of a second ahead: stop-and-go on the target, at the price
//! of a solve per replan. [`TrackAfterCapture`] wraps a planner's replanner:
//!
//! - **capture**: a replan whose pursuer is within the capture radius
//!   (`options.capture_radius`) of the aim — or past the intercept the previous plan
//!   predicted and within the tracking radius — starts *tracking*;
//! - **tracking**: while the gap stays within the tracking radius
//!   (`options.track_radius`, m, default [`TRACK_RADIUS_FACTOR`] × the capture radius,
//!   at least the capture radius), each replan is answered with [`TRACK_PLAN`] seconds
//!   of the tracking law from the estimate, without a solve: status `intercepted` when
//!   within the capture radius (`t_intercept` 0), else `tracking`;
//! - **release**: a gap beyond the tracking radius (the target got away), a tracking
//!   plan that would enter an obstacle's representative disc (buffer included, moving
//!   obstacles moved on), `t0` going backwards or a reset hand the replan back to the
//!   planner, whose next answer is a new intercept (its own warm state, as it was).
//!
//! Before the first capture every replan is the planner's own, unchanged: a closed-loop
//! run that ends at the capture flies exactly what it flew without the wrapper.

use super::{Replan, ReplanInput, Replanner};
use crate::error::ValidationError;
use crate::model::{trajectory, wrap_angle, Limits, Obstacle, TargetMotion, TrajectoryPoint};
use crate::plan::{Cancel, Options, PlannerKind, Scene};
use serde_json::json;

/// Step of the tracking law's zero-order hold (s).
pub const TRACK_DT: f64 = 0.05;
/// Time constant of the tracking law (s): the gap closes and the heading turns onto the
/// line of sight at about this rate.
pub const TRACKING_TIME_CONSTANT: f64 = 0.5;
/// Length of a tracking plan (s).
pub const TRACK_PLAN: f64 = 2.0;
/// Default tracking radius over the capture radius.
pub const TRACK_RADIUS_FACTOR: f64 = 5.0;
/// Largest `options.track_radius` (m).
pub const MAX_TRACK_RADIUS: f64 = 100.0;

/// `options.track_radius` of `options` (m): default [`TRACK_RADIUS_FACTOR`] ×
/// `capture_radius`, range [`capture_radius`, [`MAX_TRACK_RADIUS`]].
///
/// # Errors
/// [`ValidationError`] naming `options.track_radius` when it is not a number or out of
/// that range.
pub fn track_radius(options: &Options, capture_radius: f64) -> Result<f64, ValidationError> {
    let default = (TRACK_RADIUS_FACTOR * capture_radius).min(MAX_TRACK_RADIUS);
    options.f64_in(
        "track_radius",
        default,
        capture_radius.min(MAX_TRACK_RADIUS),
        MAX_TRACK_RADIUS,
    )
}

/// Extends `traj` (times from the plan start, the target's motion from the same
/// origin) by `duration` seconds of closed-loop tracking of `target`: a line-of-sight
/// law that steers onto the target (`ω = heading error / τ`) and matches its speed
/// along the heading plus the gap over τ ([`TRACKING_TIME_CONSTANT`]), within the
/// limits and rate limits, held for [`TRACK_DT`] on exact arcs. Nothing is added to an
/// empty `traj`.
pub fn extend_tracking(
    traj: &mut Vec<TrajectoryPoint>,
    target: &TargetMotion,
    limits: &Limits,
    duration: f64,
) {
    let Some(last) = traj.last() else { return };
    let steps = (duration / TRACK_DT - 1e-9).ceil().clamp(0.0, 10_000.0) as usize;
    let (mut v_prev, mut w_prev) = (last.v, last.omega);
    for _ in 0..steps {
        let p = *traj.last().expect("non-empty");
        let aim = target.position(p.t + TRACK_DT);
        let (dx, dy) = (aim.x - p.x, aim.y - p.y);
        let gap = dx.hypot(dy);
        let err = wrap_angle(dy.atan2(dx) - p.theta);
        let tv = target.velocity(p.t);
        let along = tv.x * p.theta.cos() + tv.y * p.theta.sin();
        let v_cmd = along + gap / TRACKING_TIME_CONSTANT * err.cos().max(0.0);
        let w_cmd = if gap > 1e-6 {
            err / TRACKING_TIME_CONSTANT
        } else {
            0.0
        };
        let (v, w) = limits.clamp_with_rates(v_cmd, w_cmd, v_prev, w_prev, TRACK_DT);
        trajectory::extend(traj, v, w, TRACK_DT);
        (v_prev, w_prev) = (v, w);
    }
}

/// Whether a point of `traj` lies inside an obstacle's representative disc (buffer
/// included) at its time.
fn enters_obstacle(traj: &[TrajectoryPoint], obstacles: &[Obstacle]) -> bool {
    traj.iter().any(|p| {
        obstacles
            .iter()
            .any(|o| o.representative_distance(p.position(), p.t) < 0.0)
    })
}

/// A replanner that tracks the target after its capture (see the module doc).
pub struct TrackAfterCapture {
    inner: Box<dyn Replanner>,
    limits: Limits,
    capture_radius: f64,
    track_radius: f64,
    /// Whether the pursuer is tracking (captured and not released since).
    tracking: bool,
    /// `t0` of the last replan (caller's clock, s).
    last_t0: Option<f64>,
    /// Predicted intercept of the planner's last answer (caller's clock, s).
    predicted_capture: Option<f64>,
}

impl std::fmt::Debug for TrackAfterCapture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrackAfterCapture")
            .field("kind", &self.inner.kind())
            .field("capture_radius", &self.capture_radius)
            .field("track_radius", &self.track_radius)
            .field("tracking", &self.tracking)
            .finish()
    }
}

impl TrackAfterCapture {
    /// Wraps `inner`, a replanner over the problem class of `scene` (its limits,
    /// capture radius and `options.track_radius`).
    ///
    /// # Errors
    /// [`ValidationError`] for `options.track_radius` out of range.
    pub fn new(inner: Box<dyn Replanner>, scene: &Scene) -> Result<Self, ValidationError> {
        Ok(Self {
            inner,
            limits: scene.limits,
            capture_radius: scene.capture_radius,
            track_radius: track_radius(&scene.options, scene.capture_radius)?,
            tracking: false,
            last_t0: None,
            predicted_capture: None,
        })
    }

    /// Whether the last replan left the pursuer tracking.
    pub fn is_tracking(&self) -> bool {
        self.tracking
    }

    /// The tracking answer from `input` (the target's motion `target`, the gap to it
    /// `gap`), or `None` when the plan would enter an obstacle.
    fn track(&self, input: &ReplanInput, target: &TargetMotion, gap: f64) -> Option<Replan> {
        let mut plan = vec![TrajectoryPoint::from_state(0.0, &input.state)];
        extend_tracking(&mut plan, target, &self.limits, TRACK_PLAN);
        if enters_obstacle(&plan, input.obstacles) {
            return None;
        }
        let inside = gap <= self.capture_radius;
        let t_intercept = if inside {
            Some(0.0)
        } else {
            crate::evaluate::evaluate(&plan, &input.aim, &[], self.capture_radius).t_intercept
        };
        Some(Replan {
            status: if inside { "intercepted" } else { "tracking" }.to_string(),
            trajectory: plan,
            t_intercept,
            iterations: 0,
            warm: true,
            solver: json!({
                "tracking": {
                    "gap": gap,
                    "track_radius": self.track_radius,
                    "law": "line of sight, speed matched",
                }
            }),
        })
    }
}

impl Replanner for TrackAfterCapture {
    fn kind(&self) -> PlannerKind {
        self.inner.kind()
    }

    fn replan(&mut self, input: &ReplanInput) -> Result<Replan, ValidationError> {
        self.replan_cancellable(input, &Cancel::default())
    }

    fn replan_cancellable(
        &mut self,
        input: &ReplanInput,
        cancel: &Cancel,
    ) -> Result<Replan, ValidationError> {
        if self.last_t0.is_some_and(|t| input.t0 < t) {
            // The inner replanner starts again by its own rule (time going backwards).
            self.tracking = false;
            self.predicted_capture = None;
        }
        self.last_t0 = Some(input.t0);
        if let Some(target) = input.aim.motion() {
            let gap = (input.state.position() - target.position(0.0)).norm();
            let past_capture = self
                .predicted_capture
                .is_some_and(|tc| input.t0 >= tc - 1e-9);
            if gap <= self.capture_radius || (past_capture && gap <= self.track_radius) {
                self.tracking = true;
            } else if gap > self.track_radius {
                self.tracking = false;
            }
            if self.tracking {
                if let Some(answer) = self.track(input, &target, gap) {
                    return Ok(answer);
                }
                self.tracking = false;
            }
        }
        let answer = self.inner.replan_cancellable(input, cancel)?;
        self.predicted_capture = answer.t_intercept.map(|ti| input.t0 + ti);
        Ok(answer)
    }

    fn reset(&mut self) {
        self.tracking = false;
        self.last_t0 = None;
        self.predicted_capture = None;
        self.inner.reset();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::evaluate::Aim;
    use crate::model::trajectory::{check_consistency, sample};
    use crate::model::State;
    use crate::plan::replan::{replanner, tracking_replanner};
    use crate::wire::PlanRequest;

    /// A scene of `planner`: the pursuer at rest at the origin, a target crossing 3 m
    /// ahead, `options` added.
    fn scene(planner: &str, obstacles: serde_json::Value, options: serde_json::Value) -> Scene {
        let req: PlanRequest = serde_json::from_value(json!({
            "pursuer": {"x": 0.0, "y": 0.0, "theta": 0.0, "v": 0.0, "omega": 0.0},
            "limits": {"v_max": 1.0, "omega_max": 2.0},
            "target": {"x": 3.0, "y": 1.0, "vx": 0.0, "vy": -0.3},
            "obstacles": obstacles,
            "planner": planner,
            "options": options,
        }))
        .expect("request");
        Scene::from_request(&req).expect("scene")
    }

    /// One replan's record of [`fly`].
    struct Flown {
        t0: f64,
        gap: f64,
        tracked: bool,
        status: String,
    }

    /// Flies `rp` for `seconds` at a 0.1 s replan period: the vehicle follows each plan
    /// exactly, the estimate it is replanned from is off by up to `noise` m (a fixed
    /// pseudo-random sequence). Returns one record per replan.
    fn fly(rp: &mut dyn Replanner, scene: &Scene, seconds: f64, noise: f64) -> Vec<Flown> {
        let Aim::Target(target0) = scene.aim else {
            panic!("a target scene")
        };
        let mut state = scene.pursuer;
        let mut u = crate::plan::intercept::cases::uniform_sequence(12345);
        let mut unit = || u() * 2.0 - 1.0;
        let mut out = Vec::new();
        let mut t = 0.0;
        while t < seconds {
            let target = target0.shifted(t);
            let obstacles: Vec<Obstacle> = scene.obstacles.iter().map(|o| o.shifted(t)).collect();
            let mut estimate = state;
            estimate.x += noise * unit();
            estimate.y += noise * unit();
            let input = ReplanInput {
                t0: t,
                state: estimate,
                aim: Aim::Target(target),
                obstacles: &obstacles,
            };
            let answer = rp.replan(&input).expect("replan");
            out.push(Flown {
                t0: t,
                gap: (state.position() - target.position(0.0)).norm(),
                tracked: answer.solver.get("tracking").is_some(),
                status: answer.status.clone(),
            });
            // The vehicle follows the plan from where it truly is (the plan's
            // controls, held); past its end it keeps the last control.
            let mut flown = vec![TrajectoryPoint::from_state(0.0, &state)];
            for w in answer
                .trajectory
                .windows(2)
                .take_while(|w| w[0].t < 0.1 - 1e-9)
            {
                let dt = (w[1].t.min(0.1) - w[0].t).max(0.0);
                trajectory::extend(&mut flown, w[0].v, w[0].omega, dt);
            }
            let last = flown.last().map_or(0.0, |p| p.t);
            if last < 0.1 - 1e-9 {
                let p = answer.trajectory.last().expect("a plan");
                trajectory::extend(&mut flown, p.v, p.omega, 0.1 - last);
            }
            state = sample(&flown, 0.1).expect("flown");
            t += 0.1;
        }
        out
    }

    #[test]
    fn the_tracking_law_follows_the_target_within_the_limits() {
        let target = TargetMotion::constant_velocity(0.0, 0.0, 0.3, 0.1);
        let limits = Limits {
            a_max: Some(2.0),
            ..Limits::default()
        };
        let mut tr = vec![TrajectoryPoint::from_state(
            0.0,
            &State::at_rest(0.0, 0.0, 0.0),
        )];
        extend_tracking(&mut tr, &target, &limits, 3.0);
        let (err, ok) = check_consistency(&tr, &limits, 1e-9);
        assert!(err < 1e-9 && ok);
        let end = tr.last().unwrap();
        assert!((end.t - 3.0).abs() < 1e-9);
        let gap = (end.position() - target.position(end.t)).norm();
        assert!(gap < 0.1, "gap {gap}");
    }

    /// Before the capture the wrapped replanner answers exactly what the planner does.
    #[test]
    fn before_the_capture_the_planner_answers_unchanged() {
        let sc = scene("intercept", json!([]), json!({}));
        let mut bare = replanner(PlannerKind::Intercept, &sc).unwrap();
        let mut wrapped = tracking_replanner(PlannerKind::Intercept, &sc).unwrap();
        let a = fly(bare.as_mut(), &sc, 1.0, 0.0);
        let b = fly(wrapped.as_mut(), &sc, 1.0, 0.0);
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            assert!(!y.tracked, "t0 {}: tracked before the capture", y.t0);
            assert_eq!((x.gap, &x.status), (y.gap, &y.status), "t0 {}", x.t0);
        }
    }

    /// With 2 cm of estimate noise, the planner alone re-solves an intercept at almost
    /// every replan after the capture (the noise puts the estimate outside the 5 cm
    /// radius); wrapped, every replan after the capture is a tracking plan and the
    /// vehicle stays on the target.
    #[test]
    fn after_the_capture_noisy_replans_track_instead_of_solving() {
        let sc = scene("intercept", json!([]), json!({}));
        let radius = track_radius(&sc.options, sc.capture_radius).unwrap();
        assert!((radius - 0.25).abs() < 1e-12);
        let mut bare = replanner(PlannerKind::Intercept, &sc).unwrap();
        let mut wrapped = tracking_replanner(PlannerKind::Intercept, &sc).unwrap();
        let a = fly(bare.as_mut(), &sc, 8.0, 0.02);
        let b = fly(wrapped.as_mut(), &sc, 8.0, 0.02);
        let first = |run: &[Flown]| run.iter().position(|f| f.gap <= 0.05).expect("a capture");
        let (ka, kb) = (first(&a), first(&b));
        assert_eq!(ka, kb, "the same pursuit up to the capture");
        let after = &b[kb + 2..];
        assert!(
            after.len() >= 40,
            "{} replans after the capture",
            after.len()
        );
        let tracked = after.iter().filter(|f| f.tracked).count();
        assert_eq!(
            tracked,
            after.len(),
            "every replan after the capture tracks"
        );
        let worst = after.iter().map(|f| f.gap).fold(0.0, f64::max);
        assert!(worst < 0.15, "worst gap while tracking {worst}");
        let solved = a[ka + 2..]
            .iter()
            .filter(|f| f.status != "intercepted" || f.gap > 0.05)
            .count();
        assert!(
            2 * solved >= a.len() - ka - 2,
            "the bare planner solved only {solved} of {} replans after the capture",
            a.len() - ka - 2
        );
    }

    /// The target getting away beyond the tracking radius, or an obstacle on the
    /// tracking plan, hands the replan back to the planner.
    #[test]
    fn a_target_that_gets_away_or_an_obstacle_releases_the_tracking() {
        let sc = scene("intercept", json!([]), json!({"track_radius": 0.3}));
        let mut rp =
            TrackAfterCapture::new(replanner(PlannerKind::Intercept, &sc).unwrap(), &sc).unwrap();
        let target = TargetMotion::constant_velocity(1.0, 0.0, 0.3, 0.0);
        let at = |x: f64| State {
            x,
            y: 0.0,
            theta: 0.0,
            v: 0.3,
            omega: 0.0,
        };
        let input = |t0: f64, x: f64, obstacles: &'static [Obstacle]| ReplanInput {
            t0,
            state: at(x),
            aim: Aim::Target(target.shifted(t0)),
            obstacles,
        };
        // Captured: within 5 cm of the target.
        let a = rp.replan(&input(0.0, 0.97, &[])).unwrap();
        assert_eq!(a.status, "intercepted");
        assert_eq!(a.t_intercept, Some(0.0));
        assert!(a.solver.get("tracking").is_some() && rp.is_tracking());
        let (err, ok) = check_consistency(&a.trajectory, &sc.limits, 1e-9);
        assert!(err < 1e-9 && ok);
        assert!((a.trajectory.last().unwrap().t - TRACK_PLAN).abs() < 1e-9);
        // 0.2 m behind, within the tracking radius: still tracking.
        let b = rp.replan(&input(0.1, 0.83, &[])).unwrap();
        assert_eq!(b.status, "tracking");
        assert!(b.solver.get("tracking").is_some());
        // 0.5 m behind: released, the planner solves a new intercept.
        let c = rp.replan(&input(0.2, 0.56, &[])).unwrap();
        assert!(c.solver.get("tracking").is_none() && !rp.is_tracking());
        assert_eq!(c.status, "intercepted", "{}", c.solver);
        // Captured again, but an obstacle lies on the tracking plan.
        static WALL: std::sync::LazyLock<[Obstacle; 1]> =
            std::sync::LazyLock::new(|| [Obstacle::circle(1.8, 0.0, 0.2)]);
        let d = rp.replan(&input(0.3, 1.07, &*WALL)).unwrap();
        assert!(d.solver.get("tracking").is_none() && !rp.is_tracking());
    }

    #[test]
    fn a_tracking_radius_below_the_capture_radius_is_refused() {
        let sc = scene("intercept", json!([]), json!({}));
        let bad = scene("intercept", json!([]), json!({"track_radius": 0.01}));
        let err = TrackAfterCapture::new(replanner(PlannerKind::Intercept, &sc).unwrap(), &bad)
            .unwrap_err();
        assert_eq!(err.field, "options.track_radius");
        let err = tracking_replanner(PlannerKind::Decoupled, &bad)
            .err()
            .expect("refused");
        assert_eq!(err.field, "options.track_radius");
    }
}
