//! Anti-collision mode of the decoupled planner (chapter 4) and the choice of its
//! switching instants.
//!
//! **Controller** ([`Avoider`]): steers around one representative obstacle (circle with
//! buffer, moving at its velocity) on a chosen side. Outside the orbit circle of radius
//! `R = r_rep + orbit_margin` it heads along the tangent from the pursuer to that circle;
//! on or inside it, it follows the circle with an outward correction that grows with the
//! penetration. Directions are taken relative to the obstacle and converted into a
//! ground velocity at `v_max` (so a moving obstacle is circled in its own frame), then
//! tracked by a saturated heading loop.
//!
//! **Switching plan** ([`plan_avoidance`]): given the predicted tracking path and its
//! first entry into a buffer at `t_hit`, every candidate first switching instant
//! `t3 = t_hit − lead` (leads on a 0.1 s grid), side, and avoidance duration `Δ` (on the
//! simulation grid) is scored by simulating both modes: the tracking path up to `t3`,
//! the avoidance controller over `[t3, t3 + Δ]`, then the straight interception course
//! at `v_max` from the resulting state (after turning onto it at `ω_max`). The score is
//! the intercept cost without effort, `∫ (wt + wd‖p − p_tgt‖²) dt` up to the predicted
//! intercept. A candidate is admissible when the avoidance segment enters no buffer of
//! any obstacle and the resumed straight course does not enter the avoided obstacle's
//! buffer. The admissible candidate of least score gives `(t3, side, Δ)`; when none is
//! admissible the candidate with the largest predicted clearance is returned with
//! `feasible = false`.

use super::super::barrier::earliest_meeting;
use super::super::Weights;
use crate::model::unicycle::exact_step;
use crate::model::{wrap_angle, Limits, Obstacle, State, TargetMotion, TrajectoryPoint, Vec2};

/// Lead grid step for the first switching instant (s).
pub const LEAD_STEP: f64 = 0.1;
/// Most lead candidates examined.
pub const MAX_LEADS: usize = 30;
/// Longest avoidance duration examined (s).
pub const MAX_DELTA: f64 = 60.0;
/// Most avoidance durations scored per side and lead.
pub const MAX_DELTA_CANDIDATES: usize = 100;
/// Gain of the outward correction inside the orbit circle.
const RADIAL_GAIN: f64 = 3.0;

/// The anti-collision controller for one obstacle and side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Avoider {
    /// Index of the obstacle in the scene.
    pub obstacle: usize,
    /// `+1`: pass on the left of the obstacle (circle it clockwise); `−1`: on the right.
    pub side: f64,
    /// Orbit radius `R` (m).
    pub orbit_radius: f64,
    /// Heading-loop gain (1/s).
    pub heading_gain: f64,
}

impl Avoider {
    /// The side as a word (`left` / `right` of the obstacle, seen from the pursuer).
    pub fn side_name(&self) -> &'static str {
        if self.side > 0.0 {
            "left"
        } else {
            "right"
        }
    }

    /// The control `(v, ω)` at state `s`, time `t` (s), within the magnitude limits.
    pub fn control(&self, s: &State, t: f64, o: &Obstacle, limits: &Limits) -> (f64, f64) {
        let c = o.center(t);
        let mut r = s.position() - c;
        let mut d = r.norm();
        if d < 1e-9 {
            r = -Vec2::new(s.theta.cos(), s.theta.sin());
            d = 1e-9;
        }
        let rr = self.orbit_radius.max(1e-6);
        let to_centre = (-r.y).atan2(-r.x);
        let ang = if d > rr {
            (rr / d).asin()
        } else {
            std::f64::consts::FRAC_PI_2
                + (RADIAL_GAIN * (rr - d) / rr).min(std::f64::consts::FRAC_PI_2)
        };
        let phi = to_centre + self.side * ang;
        let dir = Vec2::new(phi.cos(), phi.sin());
        let vo = o.velocity();
        let vmax = limits.v_max;
        let b = vo.dot(&dir);
        let disc = b * b - vo.norm_squared() + vmax * vmax;
        let rel = if disc >= 0.0 {
            (-b + disc.sqrt()).max(0.0)
        } else {
            0.0
        };
        let mut vel = vo + dir * rel;
        if vel.norm() < 1e-9 {
            vel = dir * (0.1 * vmax);
        }
        let heading = vel.y.atan2(vel.x);
        let err = wrap_angle(heading - s.theta);
        let w = self.heading_gain * err;
        let v = vel.norm().min(vmax) * (0.35 + 0.65 * err.cos().max(0.0));
        limits.clamp(v, w)
    }
}

/// What [`plan_avoidance`] chose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AvoidPlan {
    pub avoider: Avoider,
    /// When the predicted tracking path would enter the buffer (s).
    pub t_hit: f64,
    /// First switching instant (s) and its lead `t_hit − t3` (s).
    pub t3: f64,
    pub lead: f64,
    /// Index of `t3` on the predicted tracking path.
    pub t3_index: usize,
    /// Optimal avoidance duration (s) and the largest one examined.
    pub delta: f64,
    pub delta_max: f64,
    /// Predicted score `∫ (wt + wd‖e‖²) dt` to the predicted intercept.
    pub cost: f64,
    /// Whether an admissible candidate exists.
    pub feasible: bool,
    /// Predicted smallest distance to any buffer during avoidance (m).
    pub min_clearance: f64,
    /// Predicted state at the second switch.
    pub resume_state: State,
    /// Candidates scored.
    pub evaluations: usize,
    /// Smoothing window before `t3` (s; 0 without smoothing).
    pub tau_in: f64,
}

/// Inputs of the switching plan.
#[derive(Debug, Clone, Copy)]
pub struct PlanInput<'a> {
    pub obstacles: &'a [Obstacle],
    pub limits: &'a Limits,
    pub target: &'a TargetMotion,
    pub weights: Weights,
    /// Simulation step (s).
    pub dt: f64,
    /// Orbit margin beyond the representative radius (m).
    pub orbit_margin: f64,
    /// Heading-loop gain (1/s).
    pub heading_gain: f64,
    /// End of the run (s).
    pub t_limit: f64,
    /// With the smoothing filter: the current time, before which no smoothing window
    /// may start (candidates whose window would not fit are used only if none fits).
    pub window_from: Option<f64>,
}

/// Smallest distance from `p` to any representative circle at time `t` (m).
pub fn buffer_clearance(obstacles: &[Obstacle], p: Vec2, t: f64) -> f64 {
    obstacles
        .iter()
        .map(|o| o.representative_distance(p, t))
        .fold(f64::INFINITY, f64::min)
}

/// Predicted score and clearance of resuming tracking from `s` at `t`: turn onto the
/// straight course to the earliest meeting point at `v_max`, then run along it.
/// Returns `(score, clear_of_obstacle)`.
pub fn resume_prediction(inp: &PlanInput, s: &State, t: f64, obstacle: usize) -> (f64, bool) {
    let vmax = inp.limits.v_max;
    let Some(tm) = earliest_meeting(s.position(), vmax, inp.target, t, inp.t_limit - t + 60.0)
    else {
        return (f64::INFINITY, false);
    };
    let p = s.position();
    let m = inp.target.position(t + tm);
    let seg = m - p;
    let len = seg.norm();
    let dir = if len > 1e-12 {
        seg / len
    } else {
        Vec2::zeros()
    };
    let turn = if len > 1e-12 {
        wrap_angle(seg.y.atan2(seg.x) - s.theta).abs() / inp.limits.omega_max
    } else {
        0.0
    };
    let total = turn + tm;
    let w = inp.weights;
    let pos = |tau: f64| p + dir * (vmax * (tau - turn)).clamp(0.0, len);
    let n = ((total / inp.dt).ceil() as usize).clamp(4, 2000);
    let h = total / n as f64;
    let mut track = 0.0;
    for i in 0..n {
        let tau = (i as f64 + 0.5) * h;
        track += (pos(tau) - inp.target.position(t + tau)).norm_squared() * h;
    }
    let score = w.wt * total + w.wd * track;
    let o = &inp.obstacles[obstacle];
    let rel_speed = vmax + o.velocity().norm();
    let nc = ((rel_speed * total / 0.02).ceil() as usize).clamp(4, 5000);
    let clear = (0..=nc).all(|i| {
        let tau = total * i as f64 / nc as f64;
        o.representative_distance(pos(tau), t + tau) >= 0.0
    });
    (score, clear)
}

/// Chooses `(t3, side, Δ)` for the first buffer entry of the predicted tracking `path`
/// (ZOH points from the current time; `hit_index` is the point at or before the entry
/// at `t_hit` into `obstacle`'s buffer).
pub fn plan_avoidance(
    inp: &PlanInput,
    path: &[TrajectoryPoint],
    hit_index: usize,
    t_hit: f64,
    obstacle: usize,
) -> AvoidPlan {
    let dt = inp.dt;
    let w = inp.weights;
    let o = &inp.obstacles[obstacle];
    let orbit = o.representative_radius() + inp.orbit_margin;
    // running tracking-path score up to each point
    let mut cum = vec![0.0; path.len()];
    for i in 1..path.len() {
        let a = &path[i - 1];
        let h = path[i].t - a.t;
        let e2 = (a.position() - inp.target.position(a.t)).norm_squared();
        cum[i] = cum[i - 1] + (w.wt + w.wd * e2) * h;
    }
    let hit_index = hit_index.min(path.len().saturating_sub(1));
    let lead_stride = ((LEAD_STEP / dt).round() as usize).max(1);
    let delta_stride = lead_stride;
    let mut best: Option<AvoidPlan> = None;
    let mut best_unfit: Option<AvoidPlan> = None;
    let mut fallback: Option<(f64, AvoidPlan)> = None;
    let mut evaluations = 0;
    for side in [1.0, -1.0] {
        let av = Avoider {
            obstacle,
            side,
            orbit_radius: orbit,
            heading_gain: inp.heading_gain,
        };
        for l in 0..=MAX_LEADS {
            let Some(i3) = hit_index.checked_sub(l * lead_stride) else {
                break;
            };
            let p3 = &path[i3];
            let t3 = p3.t;
            let mut s = p3.state();
            let tau_in = match inp.window_from {
                Some(_) => {
                    let ua = av.control(&s, t3, o, inp.limits);
                    super::smooth::window(ua.0 - p3.v, ua.1 - p3.omega, inp.limits, 2.0 * dt)
                }
                None => 0.0,
            };
            let fits = inp.window_from.is_none_or(|t0| t3 - tau_in >= t0 - 1e-9);
            let d3 = (s.position() - o.center(t3)).norm();
            let closing = (inp.limits.v_max - o.velocity().norm()).max(0.25 * inp.limits.v_max);
            let delta_max = ((std::f64::consts::TAU * orbit + 2.0 * d3) / closing + 1.0)
                .min((inp.t_limit - t3).max(0.0))
                .min(MAX_DELTA);
            let n_max = (delta_max / dt).ceil() as usize;
            // at most MAX_DELTA_CANDIDATES durations scored per (side, lead)
            let delta_stride = delta_stride.max(n_max.div_ceil(MAX_DELTA_CANDIDATES));
            let mut running = cum[i3];
            let mut min_clear = buffer_clearance(inp.obstacles, s.position(), t3).max(-1e9);
            let mut u_prev = (p3.v, p3.omega);
            let mut t = t3;
            let consider = |k: usize,
                            s: &State,
                            t: f64,
                            running: f64,
                            min_clear: f64,
                            best: &mut Option<AvoidPlan>,
                            best_unfit: &mut Option<AvoidPlan>,
                            fallback: &mut Option<(f64, AvoidPlan)>,
                            evaluations: &mut usize| {
                *evaluations += 1;
                let (score, clear) = resume_prediction(inp, s, t, obstacle);
                let plan = AvoidPlan {
                    avoider: av,
                    t_hit,
                    t3,
                    lead: t_hit - t3,
                    t3_index: i3,
                    delta: k as f64 * dt,
                    delta_max,
                    cost: running + score,
                    feasible: min_clear >= 0.0 && clear && score.is_finite(),
                    min_clearance: min_clear,
                    resume_state: *s,
                    evaluations: 0,
                    tau_in,
                };
                if plan.feasible {
                    let slot = if fits { best } else { best_unfit };
                    if slot.is_none_or(|b| plan.cost < b.cost) {
                        *slot = Some(plan);
                    }
                } else {
                    let key = if clear {
                        min_clear
                    } else {
                        min_clear.min(0.0) - 1.0
                    };
                    if fallback.as_ref().is_none_or(|f| key > f.0) {
                        *fallback = Some((key, plan));
                    }
                }
            };
            for k in 1..=n_max {
                let (v, om) = av.control(&s, t, o, inp.limits);
                let (v, om) = inp.limits.clamp_with_rates(v, om, u_prev.0, u_prev.1, dt);
                let e2 = (s.position() - inp.target.position(t)).norm_squared();
                running += (w.wt + w.wd * e2) * dt;
                s = exact_step(&s, v, om, dt);
                t += dt;
                u_prev = (v, om);
                min_clear = min_clear.min(buffer_clearance(inp.obstacles, s.position(), t));
                if k % delta_stride == 0 || k == n_max {
                    consider(
                        k,
                        &s,
                        t,
                        running,
                        min_clear,
                        &mut best,
                        &mut best_unfit,
                        &mut fallback,
                        &mut evaluations,
                    );
                }
                if min_clear < 0.0 && fallback.is_some() {
                    break;
                }
            }
        }
    }
    let mut plan = best
        .or(best_unfit)
        .or(fallback.map(|f| f.1))
        .unwrap_or(AvoidPlan {
            avoider: Avoider {
                obstacle,
                side: 1.0,
                orbit_radius: orbit,
                heading_gain: inp.heading_gain,
            },
            t_hit,
            t3: path.first().map(|p| p.t).unwrap_or(0.0),
            lead: 0.0,
            t3_index: 0,
            delta: 0.0,
            delta_max: 0.0,
            cost: f64::INFINITY,
            feasible: false,
            min_clearance: f64::NEG_INFINITY,
            resume_state: path.first().map(|p| p.state()).unwrap_or_default(),
            evaluations: 0,
            tau_in: 0.0,
        });
    plan.evaluations = evaluations;
    plan
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn avoider_circles_a_static_obstacle_outside_its_buffer() {
        let o = Obstacle::circle(0.0, 0.0, 0.4).with_buffer(0.1);
        let limits = Limits::default();
        for side in [1.0, -1.0] {
            let av = Avoider {
                obstacle: 0,
                side,
                orbit_radius: 0.55,
                heading_gain: 6.0,
            };
            let mut s = State::at_rest(-2.0, 0.0, 0.0);
            let mut min_d = f64::INFINITY;
            let mut crossed = false;
            for i in 0..400 {
                let (v, w) = av.control(&s, i as f64 * 0.02, &o, &limits);
                s = exact_step(&s, v, w, 0.02);
                min_d = min_d.min(o.representative_distance(s.position(), 0.0));
                crossed |= s.x > 0.0;
            }
            assert!(min_d > -1e-3, "side {side}: entered the buffer ({min_d})");
            assert!(crossed, "side {side}: did not get past the obstacle");
        }
    }

    #[test]
    fn plan_finds_an_admissible_detour() {
        let obstacles = [Obstacle::circle(0.0, 2.0, 0.3)];
        let limits = Limits::default();
        let target = TargetMotion::stationary(0.0, 4.0);
        let inp = PlanInput {
            obstacles: &obstacles,
            limits: &limits,
            target: &target,
            weights: Weights::default(),
            dt: 0.02,
            orbit_margin: 0.05,
            heading_gain: 6.0,
            t_limit: 30.0,
            window_from: Some(0.0),
        };
        // straight tracking path up the y axis
        let s = State::at_rest(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let path = crate::model::trajectory::rollout(&s, 0.0, &vec![(1.0, 0.0); 200], 0.02);
        let hit = path
            .iter()
            .position(|p| obstacles[0].representative_distance(p.position(), p.t) < 0.0)
            .unwrap();
        let plan = plan_avoidance(&inp, &path, hit - 1, path[hit].t, 0);
        assert!(plan.feasible, "{plan:?}");
        assert!(plan.t3 <= plan.t_hit && plan.t3 >= 0.0);
        assert!(plan.delta > 0.0 && plan.delta < plan.delta_max);
        assert!(plan.min_clearance >= 0.0);
    }
}
