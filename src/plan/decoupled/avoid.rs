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
//! **Clusters** ([`cluster`]): obstacles whose avoidance discs (representative radius,
//! buffer included, plus the orbit margin) overlap, directly or through a chain, at the
//! time of the predicted conflict (each centre predicted at its velocity) are avoided as
//! one disc — an enclosing disc of the members' avoidance discs ([`enclosing_disc`],
//! conservative, exact for two discs) — whose radius is the orbit radius. Only obstacles
//! moving at the conflicting obstacle's velocity join its group: such a group is rigid,
//! so its enclosing disc moving at that velocity contains every member's disc at every
//! time, and circling it is as sound as circling one obstacle. A disc that merely
//! crosses a cluster at the conflict time (different velocity) would leave the
//! enclosing disc before or after it, so it is not grouped: it keeps the per-obstacle
//! behaviour and, like every obstacle, is still checked by the admissibility test below.
//! The planner scores both the single-obstacle and the group avoiders and keeps the
//! cheaper admissible one (threading a gap between members is kept when admissible and
//! cheaper). Metrics never use the enclosing disc: they are recomputed from the
//! trajectory against the true obstacles.
//!
//! **Switching plan** ([`plan_avoidance`]): given the predicted tracking path and its
//! first entry into a buffer at `t_hit`, every candidate first switching instant
//! `t3 = t_hit − lead` (leads on a 0.1 s grid), side, and avoidance duration `Δ` (on the
//! simulation grid) is scored by simulating both modes: the tracking path up to `t3`,
//! the avoidance controller over `[t3, t3 + Δ]`, then the straight interception course
//! at `v_max` from the resulting state (after turning onto it at `ω_max`). The score is
//! the intercept cost without effort, `∫ (wt + wd‖p − p_tgt‖²) dt` up to the predicted
//! intercept. A candidate is admissible when the avoidance segment enters no buffer of
//! any obstacle and the resumed straight course does not enter the buffer of any avoided
//! obstacle (every member of a group). The admissible candidate of least score gives `(t3, side, Δ)`; when none is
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

/// Most obstacles a [`Members`] set can hold (indices `0..CAPACITY`), equal to
/// [`crate::plan::MAX_OBSTACLES`]; obstacles of higher index are never grouped.
pub const MEMBERS_CAPACITY: usize = 256;
/// Two velocities closer than this (m/s) count as equal when grouping obstacles.
pub const GROUP_VELOCITY_TOL: f64 = 1e-9;

/// A set of obstacle indices (a bitmask over `0..MEMBERS_CAPACITY`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Members([u64; MEMBERS_CAPACITY / 64]);

impl Members {
    /// The set `{i}` (empty when `i ≥ MEMBERS_CAPACITY`).
    pub fn single(i: usize) -> Self {
        let mut m = Self::default();
        m.insert(i);
        m
    }

    /// Adds `i`; `false` (and nothing added) when `i ≥ MEMBERS_CAPACITY`.
    pub fn insert(&mut self, i: usize) -> bool {
        if i >= MEMBERS_CAPACITY {
            return false;
        }
        self.0[i / 64] |= 1 << (i % 64);
        true
    }

    /// Whether `i` is in the set.
    pub fn contains(&self, i: usize) -> bool {
        i < MEMBERS_CAPACITY && self.0[i / 64] & (1 << (i % 64)) != 0
    }

    /// Number of members.
    pub fn len(&self) -> usize {
        self.0.iter().map(|w| w.count_ones() as usize).sum()
    }

    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The members in increasing order.
    pub fn iter(&self) -> impl Iterator<Item = usize> + '_ {
        (0..MEMBERS_CAPACITY).filter(|&i| self.contains(i))
    }
}

/// The anti-collision controller for one obstacle, or one group of obstacles, and a
/// side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Avoider {
    /// Index of the obstacle whose buffer entry is avoided (the lead member).
    pub obstacle: usize,
    /// The avoided obstacles: `{obstacle}`, or the whole group (see [`cluster`]).
    pub members: Members,
    /// Centre of the avoided disc extrapolated to `t = 0` (m); it moves at `velocity`.
    pub centre0: Vec2,
    /// Velocity of the avoided disc (m/s).
    pub velocity: Vec2,
    /// `+1`: pass on the left of the obstacle (circle it clockwise); `−1`: on the right.
    pub side: f64,
    /// Orbit radius `R` (m): `r_rep + orbit_margin` for one obstacle, the radius of the
    /// enclosing disc of the members' orbit discs for a group.
    pub orbit_radius: f64,
    /// Heading-loop gain (1/s).
    pub heading_gain: f64,
}

impl Avoider {
    /// The avoider of obstacle `j` of `obstacles` alone, orbit `r_rep + orbit_margin`.
    pub fn single(
        obstacles: &[Obstacle],
        j: usize,
        side: f64,
        orbit_margin: f64,
        heading_gain: f64,
    ) -> Self {
        let o = &obstacles[j];
        Self {
            obstacle: j,
            members: Members::single(j),
            centre0: o.center0(),
            velocity: o.velocity(),
            side,
            orbit_radius: o.representative_radius() + orbit_margin,
            heading_gain,
        }
    }

    /// The avoider of a group (see [`cluster`]).
    pub fn group(g: &Cluster, side: f64, heading_gain: f64) -> Self {
        Self {
            obstacle: g.lead,
            members: g.members,
            centre0: g.centre0,
            velocity: g.velocity,
            side,
            orbit_radius: g.radius,
            heading_gain,
        }
    }

    /// Whether this avoider circles a group of more than one obstacle.
    pub fn is_group(&self) -> bool {
        self.members.len() > 1
    }

    /// Centre of the avoided disc at time `t` (s).
    pub fn centre(&self, t: f64) -> Vec2 {
        self.centre0 + self.velocity * t
    }

    /// The side as a word (`left` / `right` of the obstacle, seen from the pursuer).
    pub fn side_name(&self) -> &'static str {
        if self.side > 0.0 {
            "left"
        } else {
            "right"
        }
    }

    /// The control `(v, ω)` at state `s`, time `t` (s), within the magnitude limits.
    pub fn control(&self, s: &State, t: f64, limits: &Limits) -> (f64, f64) {
        let c = self.centre(t);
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
        let vo = self.velocity;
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

/// A group of obstacles avoided as one disc.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cluster {
    /// The obstacle the group was grown from.
    pub lead: usize,
    pub members: Members,
    /// Centre of the enclosing disc extrapolated to `t = 0` (m).
    pub centre0: Vec2,
    /// Common velocity of the members (m/s).
    pub velocity: Vec2,
    /// Radius of the enclosing disc (m), orbit margin included.
    pub radius: f64,
}

/// The smallest disc containing the discs `a` and `b` (`(centre, radius)`, m).
fn merge_discs(a: (Vec2, f64), b: (Vec2, f64)) -> (Vec2, f64) {
    let d = (b.0 - a.0).norm();
    if d + b.1 <= a.1 {
        return a;
    }
    if d + a.1 <= b.1 {
        return b;
    }
    let r = 0.5 * (d + a.1 + b.1);
    (a.0 + (b.0 - a.0) * ((r - a.1) / d), r)
}

/// A disc containing every disc of `discs` (`(centre, radius)`, m): exact for one or
/// two discs; for more, discs are merged one at a time (each merge is the smallest disc
/// containing the running disc and the next one, so the result contains them all),
/// starting from each disc in turn and taking the others farthest first, and the
/// smallest result is kept. Conservative: never smaller than the smallest enclosing
/// disc, not always equal to it.
pub fn enclosing_disc(discs: &[(Vec2, f64)]) -> Option<(Vec2, f64)> {
    let mut best: Option<(Vec2, f64)> = None;
    for (i, &start) in discs.iter().enumerate() {
        let mut rest: Vec<(Vec2, f64)> = discs
            .iter()
            .enumerate()
            .filter(|&(k, _)| k != i)
            .map(|(_, &d)| d)
            .collect();
        let reach = |d: &(Vec2, f64)| (d.0 - start.0).norm() + d.1;
        rest.sort_by(|a, b| reach(b).total_cmp(&reach(a)));
        let disc = rest.into_iter().fold(start, merge_discs);
        if best.is_none_or(|b| disc.1 < b.1) {
            best = Some(disc);
        }
    }
    best
}

/// The group of obstacle `j` at the conflict time `t_hit` (s): the obstacles connected
/// to `j` by overlapping avoidance discs (representative radius + buffer + orbit
/// margin, each centre predicted at its velocity at `t_hit`), counting only obstacles
/// moving at `j`'s velocity (so the group is rigid and its enclosing disc, moving at
/// that velocity, contains every member's disc at every time). `None` when `j` has no
/// such neighbour.
pub fn cluster(obstacles: &[Obstacle], j: usize, t_hit: f64, orbit_margin: f64) -> Option<Cluster> {
    let lead = obstacles.get(j)?;
    let vel = lead.velocity();
    let disc = |k: usize| {
        let o = &obstacles[k];
        (o.center(t_hit), o.representative_radius() + orbit_margin)
    };
    let mut members = Members::single(j);
    if members.is_empty() {
        return None;
    }
    let mut queue = vec![j];
    while let Some(a) = queue.pop() {
        let (ca, ra) = disc(a);
        for (k, o) in obstacles.iter().enumerate() {
            if members.contains(k) || (o.velocity() - vel).norm() > GROUP_VELOCITY_TOL {
                continue;
            }
            let (ck, rk) = disc(k);
            if (ck - ca).norm() < ra + rk && members.insert(k) {
                queue.push(k);
            }
        }
    }
    if members.len() < 2 {
        return None;
    }
    let discs: Vec<(Vec2, f64)> = members.iter().map(disc).collect();
    let (c, r) = enclosing_disc(&discs)?;
    Some(Cluster {
        lead: j,
        members,
        centre0: c - vel * t_hit,
        velocity: vel,
        radius: r + 1e-9,
    })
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
/// Returns `(score, clear_of_avoided)`: whether the course stays out of the buffer of
/// every obstacle of `avoided`.
pub fn resume_prediction(inp: &PlanInput, s: &State, t: f64, avoided: &Members) -> (f64, bool) {
    resume_prediction_unless(inp, s, t, avoided, |_| false)
}

/// [`resume_prediction`], skipping the clearance check (reported `false`) when
/// `enough(score)`: the candidate is scored out already, its clearance cannot matter.
fn resume_prediction_unless(
    inp: &PlanInput,
    s: &State,
    t: f64,
    avoided: &Members,
    enough: impl Fn(f64) -> bool,
) -> (f64, bool) {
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
    if enough(score) {
        return (score, false);
    }
    let clear = avoided
        .iter()
        .filter_map(|k| inp.obstacles.get(k))
        .all(|o| {
            let rel_speed = vmax + o.velocity().norm();
            let nc = ((rel_speed * total / 0.02).ceil() as usize).clamp(4, 5000);
            (0..=nc).all(|i| {
                let tau = total * i as f64 / nc as f64;
                o.representative_distance(pos(tau), t + tau) >= 0.0
            })
        });
    (score, clear)
}

/// Chooses `(t3, side, Δ)` for the first buffer entry of the predicted tracking `path`
/// (ZOH points from the current time; `hit_index` is the point at or before the entry
/// at `t_hit`) into `obstacle`'s buffer). The candidates circle `obstacle` alone and,
/// when it belongs to a [`cluster`] at `t_hit`, also the cluster's enclosing disc; the
/// admissible candidate of least predicted score over both wins.
pub fn plan_avoidance(
    inp: &PlanInput,
    path: &[TrajectoryPoint],
    hit_index: usize,
    t_hit: f64,
    obstacle: usize,
) -> AvoidPlan {
    let dt = inp.dt;
    let w = inp.weights;
    let single = |side| {
        Avoider::single(
            inp.obstacles,
            obstacle,
            side,
            inp.orbit_margin,
            inp.heading_gain,
        )
    };
    let mut avoiders = vec![single(1.0), single(-1.0)];
    if let Some(g) = cluster(inp.obstacles, obstacle, t_hit, inp.orbit_margin) {
        avoiders.push(Avoider::group(&g, 1.0, inp.heading_gain));
        avoiders.push(Avoider::group(&g, -1.0, inp.heading_gain));
    }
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
    let nonneg_weights = w.wt >= 0.0 && w.wd >= 0.0;
    for av in avoiders {
        let orbit = av.orbit_radius;
        for l in 0..=MAX_LEADS {
            let Some(i3) = hit_index.checked_sub(l * lead_stride) else {
                break;
            };
            let p3 = &path[i3];
            let t3 = p3.t;
            let mut s = p3.state();
            let tau_in = match inp.window_from {
                Some(_) => {
                    let ua = av.control(&s, t3, inp.limits);
                    super::smooth::window(ua.0 - p3.v, ua.1 - p3.omega, inp.limits, 2.0 * dt)
                }
                None => 0.0,
            };
            let fits = inp.window_from.is_none_or(|t0| t3 - tau_in >= t0 - 1e-9);
            if !fits && best.is_some() {
                // an unfit candidate only counts while no fitting admissible one exists
                continue;
            }
            let d3 = (s.position() - av.centre(t3)).norm();
            let closing = (inp.limits.v_max - av.velocity.norm()).max(0.25 * inp.limits.v_max);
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
                // with a fitting admissible plan known, only a cheaper fitting one can
                // change the answer (the unfit and fallback slots are then unused)
                let beaten = |score: f64| best.as_ref().is_some_and(|b| running + score >= b.cost);
                let (score, clear) =
                    resume_prediction_unless(inp, s, t, &av.members, |sc| fits && beaten(sc));
                if fits && beaten(score) {
                    return;
                }
                *evaluations += 1;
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
                let (v, om) = av.control(&s, t, inp.limits);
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
                // the score is non-negative: every longer duration is beaten as well
                if nonneg_weights && best.as_ref().is_some_and(|b| running >= b.cost) {
                    break;
                }
            }
        }
    }
    let mut plan = best
        .or(best_unfit)
        .or(fallback.map(|f| f.1))
        .unwrap_or(AvoidPlan {
            avoider: single(1.0),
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
            let av = Avoider::single(std::slice::from_ref(&o), 0, side, 0.05, 6.0);
            let mut s = State::at_rest(-2.0, 0.0, 0.0);
            let mut min_d = f64::INFINITY;
            let mut crossed = false;
            for i in 0..400 {
                let (v, w) = av.control(&s, i as f64 * 0.02, &limits);
                s = exact_step(&s, v, w, 0.02);
                min_d = min_d.min(o.representative_distance(s.position(), 0.0));
                crossed |= s.x > 0.0;
            }
            assert!(min_d > -1e-3, "side {side}: entered the buffer ({min_d})");
            assert!(crossed, "side {side}: did not get past the obstacle");
        }
    }

    #[test]
    fn enclosing_disc_contains_every_disc() {
        let discs = [
            (Vec2::new(0.0, 0.0), 0.5),
            (Vec2::new(1.0, 0.2), 0.3),
            (Vec2::new(0.4, -0.9), 0.4),
            (Vec2::new(0.1, 0.1), 0.1),
        ];
        let (c, r) = enclosing_disc(&discs).unwrap();
        for (p, q) in discs {
            assert!((p - c).norm() + q <= r + 1e-12);
        }
        // two discs: exact
        let (c2, r2) = enclosing_disc(&discs[..2]).unwrap();
        let d = (discs[1].0 - discs[0].0).norm();
        assert!((r2 - 0.5 * (d + 0.8)).abs() < 1e-12, "{c2:?} {r2}");
        assert!(enclosing_disc(&[]).is_none());
    }

    #[test]
    fn clusters_group_overlapping_discs_of_equal_velocity_only() {
        let obstacles = [
            Obstacle::circle(0.0, 0.0, 0.3),
            Obstacle::circle(0.7, 0.0, 0.3),
            Obstacle::circle(1.4, 0.0, 0.3),
            Obstacle::circle(5.0, 0.0, 0.3),
            Obstacle::circle(0.0, 0.7, 0.3).moving(0.5, 0.0),
        ];
        let g = cluster(&obstacles, 0, 0.0, 0.05).unwrap();
        assert_eq!(g.members.iter().collect::<Vec<_>>(), vec![0, 1, 2]);
        assert!(cluster(&obstacles, 3, 0.0, 0.05).is_none());
        assert!(cluster(&obstacles, 4, 0.0, 0.05).is_none());
        let av = Avoider::group(&g, 1.0, 6.0);
        for o in &obstacles[..3] {
            let reach = (o.center(3.0) - av.centre(3.0)).norm() + o.representative_radius() + 0.05;
            assert!(reach <= av.orbit_radius + 1e-9);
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
