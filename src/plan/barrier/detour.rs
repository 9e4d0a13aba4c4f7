//! Earliest way around moving circles to a moving target: the barrier MPC's detour
//! seed.
//!
//! The MPC's cold seeds are guidance rollouts toward the meeting point at a few heading
//! offsets; when every one of them crosses a buffered obstacle (a cluster along the
//! line of sight, or a target passing behind an obstacle the pursuer is pressed
//! against) the only strictly feasible seed is standing still, and one SQP iteration
//! per step cannot leave that basin. [`DetourSearch`] finds the earliest arrival of a
//! point moving at a constant speed along straight segments through the vertices of
//! polygons around the circles (a visibility graph, Dijkstra on arrival time), each
//! segment checked against the circles *as they move* while it is driven, and ending
//! with the earliest meeting of the moving target from a vertex. The MPC then follows
//! the way with a guidance rollout and scores it like any other seed.
//!
//! Pure geometry (m, s): no clock, no allocation once the buffers have grown to the
//! scene.

use crate::model::obstacle::point_segment_distance;
use crate::model::{wrap_angle, TargetMotion, Vec2};
use crate::plan::barrier::predict::earliest_meeting;

/// Vertices of the polygon drawn around each circle.
pub const POLYGON_VERTICES: usize = 8;

/// Most circles a search goes round (the nearest to the straight dash; the search is
/// quadratic in their vertices).
pub const MAX_CIRCLES: usize = 12;

/// A circle moving at constant velocity: centre at `t = 0` (m), velocity (m/s), radius
/// (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MovingCircle {
    pub c0: Vec2,
    pub vel: Vec2,
    pub r: f64,
}

impl MovingCircle {
    /// Centre at time `t` (s).
    pub fn center(&self, t: f64) -> Vec2 {
        self.c0 + self.vel * t
    }
}

/// How the first segment of a way is driven off: turning in place from `heading` (rad)
/// at `turn_rate` (rad/s) until the bearing is within `threshold` (rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Departure {
    pub heading: f64,
    pub turn_rate: f64,
    pub threshold: f64,
}

impl Departure {
    /// Leaves at once whatever the bearing.
    pub const AT_ONCE: Self = Self {
        heading: 0.0,
        turn_rate: f64::INFINITY,
        threshold: 0.0,
    };

    /// Time (s) spent turning in place before driving along `d`.
    pub fn delay(&self, d: Vec2) -> f64 {
        let err = wrap_angle(d.y.atan2(d.x) - self.heading).abs();
        (err - self.threshold).max(0.0) / self.turn_rate
    }
}

/// Reused buffers of the search and its result.
#[derive(Debug, Clone, Default)]
pub struct DetourSearch {
    nodes: Vec<Vec2>,
    arrival: Vec<f64>,
    prev: Vec<usize>,
    done: Vec<bool>,
    /// The circles of the last search (see [`Self::search`]).
    near: Vec<MovingCircle>,
    /// The way found by the last successful [`Self::search`]: the waypoints after the
    /// start, the last one the target where it is met.
    pub waypoints: Vec<Vec2>,
}

/// Whether the segment `a → b` keeps at least `rho` from `c`, except that a circle
/// already holding an end point only needs the segment not to come closer than that
/// end point (a way may leave, or arrive inside, such a circle but not cut across it).
pub fn segment_clear(a: Vec2, b: Vec2, c: Vec2, rho: f64) -> bool {
    let da = (a - c).norm();
    let db = (b - c).norm();
    let need = rho.min(da).min(db) - 1e-9;
    point_segment_distance(c, a, b) >= need
}

/// Whether a point driven at constant velocity from `a` at time `ta` to `b` at `tb`
/// keeps `rho` from the moving circle `c` ([`segment_clear`] in the circle's frame:
/// both motions are linear, so is their difference).
pub fn drive_clear(a: Vec2, ta: f64, b: Vec2, tb: f64, c: &MovingCircle, rho: f64) -> bool {
    segment_clear(a - c.center(ta), b - c.center(tb), Vec2::zeros(), rho)
}

impl DetourSearch {
    /// Buffers for scenes of up to `circles` circles (a search over more grows them).
    pub fn with_capacity(circles: usize) -> Self {
        let v = 1 + POLYGON_VERTICES * circles;
        Self {
            nodes: Vec::with_capacity(v),
            arrival: Vec::with_capacity(v),
            prev: Vec::with_capacity(v),
            done: Vec::with_capacity(v),
            near: Vec::with_capacity(circles),
            waypoints: Vec::with_capacity(v + 1),
        }
    }

    /// Earliest meeting of `target` by a point leaving `from` at time 0 at `speed`
    /// (m/s) along straight segments through the vertices of the polygons (of
    /// [`POLYGON_VERTICES`] sides) circumscribing each circle widened by `margin`,
    /// placed where the circle is when a straight dash from `from` would reach it;
    /// every segment keeps `r + margin/2` from every circle while it is driven (see
    /// [`drive_clear`]). The circles gone round are those within half the straight
    /// dash's length of it (each where it is when the dash would reach it), the
    /// [`MAX_CIRCLES`] nearest; a caller checks its way against all of them. Returns
    /// the meeting time (s), the way in [`Self::waypoints`]; `None` when no meeting
    /// happens before `t_max` on that graph (walled in, or a target too fast). The
    /// first segment leaves after turning in place from `start.heading` until within
    /// `start.threshold` of its bearing, at `start.turn_rate` (how the MPC's rollout
    /// drives off).
    #[allow(clippy::too_many_arguments)]
    pub fn search(
        &mut self,
        from: Vec2,
        start: Departure,
        speed: f64,
        target: &TargetMotion,
        circles: &[MovingCircle],
        margin: f64,
        t_max: f64,
    ) -> Option<f64> {
        if !(speed > 0.0 && speed.is_finite()) {
            return None;
        }
        // a target that a straight dash in open space cannot meet before `t_max` (too
        // fast) is not met round the circles either: one meeting search, not one per
        // vertex (each can take many steps for a turning target)
        let t_dash = earliest_meeting(from, speed, target, 0.0, t_max)?;
        let dash = target.position(t_dash);
        let reach = 0.5 * (dash - from).norm();
        let off_dash = |c: &MovingCircle| {
            point_segment_distance(c.center((c.c0 - from).norm() / speed), from, dash) - c.r
        };
        let mut near = std::mem::take(&mut self.near);
        near.clear();
        near.extend(circles.iter().filter(|c| off_dash(c) <= reach));
        if near.len() > MAX_CIRCLES {
            near.sort_unstable_by(|a, b| off_dash(a).total_cmp(&off_dash(b)));
            near.truncate(MAX_CIRCLES);
        }
        let found = self.search_among(from, start, speed, target, &near, margin, t_max);
        self.near = near;
        found
    }

    /// [`Self::search`] round exactly `circles`.
    #[allow(clippy::too_many_arguments)]
    fn search_among(
        &mut self,
        from: Vec2,
        start: Departure,
        speed: f64,
        target: &TargetMotion,
        circles: &[MovingCircle],
        margin: f64,
        t_max: f64,
    ) -> Option<f64> {
        self.nodes.clear();
        self.nodes.push(from);
        let stretch = 1.0 / (std::f64::consts::PI / POLYGON_VERTICES as f64).cos();
        for (i, c) in circles.iter().enumerate() {
            let t_est = (c.c0 - from).norm() / speed;
            let centre = c.center(t_est);
            let big = (c.r + margin) * stretch;
            for m in 0..POLYGON_VERTICES {
                let a = std::f64::consts::TAU * m as f64 / POLYGON_VERTICES as f64;
                let p = centre + Vec2::new(a.cos(), a.sin()) * big;
                let covered = circles
                    .iter()
                    .enumerate()
                    .any(|(j, cj)| j != i && (p - cj.center(t_est)).norm() < cj.r + 0.5 * margin);
                if !covered {
                    self.nodes.push(p);
                }
            }
        }
        let v = self.nodes.len();
        self.arrival.clear();
        self.arrival.resize(v, f64::INFINITY);
        self.prev.clear();
        self.prev.resize(v, usize::MAX);
        self.done.clear();
        self.done.resize(v, false);
        self.arrival[0] = 0.0;
        let clear = |a: Vec2, ta: f64, b: Vec2, tb: f64| {
            circles
                .iter()
                .all(|c| drive_clear(a, ta, b, tb, c, c.r + 0.5 * margin))
        };
        // standing at `p` from `t0` to `t1`
        let still_clear = |p: Vec2, t0: f64, t1: f64| clear(p, t0, p, t1);
        let mut goal: Option<(f64, usize, Vec2)> = None;
        loop {
            let mut u = usize::MAX;
            let mut tu = f64::INFINITY;
            for i in 0..v {
                if !self.done[i] && self.arrival[i] < tu {
                    tu = self.arrival[i];
                    u = i;
                }
            }
            if u == usize::MAX || goal.is_some_and(|g| tu >= g.0) {
                break;
            }
            self.done[u] = true;
            let pu = self.nodes[u];
            // from the start, the turn in place comes first (the pursuer stands
            // meanwhile); the meeting is then sought from the departure
            let depart = |q: Vec2| if u == 0 { start.delay(q - pu) } else { 0.0 };
            if let Some(m) = earliest_meeting(pu, speed, target, tu, t_max - tu) {
                let q = target.position(tu + m);
                let d = depart(q);
                let m = if d > 0.0 {
                    earliest_meeting(pu, speed, target, tu + d, t_max - tu - d).map(|m| m + d)
                } else {
                    Some(m)
                };
                if let Some(m) = m {
                    let q = target.position(tu + m);
                    let d = depart(q);
                    if goal.is_none_or(|g| tu + m < g.0)
                        && (d == 0.0 || still_clear(pu, tu, tu + d))
                        && clear(pu, tu + d, q, tu + m)
                    {
                        goal = Some((tu + m, u, q));
                    }
                }
            }
            for w in 0..v {
                if self.done[w] {
                    continue;
                }
                let pw = self.nodes[w];
                let d = depart(pw);
                let tw = tu + d + (pw - pu).norm() / speed;
                if tw < self.arrival[w]
                    && tw < t_max
                    && (d == 0.0 || still_clear(pu, tu, tu + d))
                    && clear(pu, tu + d, pw, tw)
                {
                    self.arrival[w] = tw;
                    self.prev[w] = u;
                }
            }
        }
        let (t_meet, last, q) = goal?;
        self.waypoints.clear();
        self.waypoints.push(q);
        let mut i = last;
        while i != 0 {
            self.waypoints.push(self.nodes[i]);
            i = self.prev[i];
        }
        self.waypoints.reverse();
        Some(t_meet)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// [`DetourSearch::search`] at 1 m/s with a 0.1 m margin and 60 s to meet.
    fn unit_dash(
        s: &mut DetourSearch,
        from: Vec2,
        start: Departure,
        tg: &TargetMotion,
        circles: &[MovingCircle],
    ) -> Option<f64> {
        s.search(from, start, 1.0, tg, circles, 0.1, 60.0)
    }

    fn fixed(x: f64, y: f64, r: f64) -> MovingCircle {
        MovingCircle {
            c0: Vec2::new(x, y),
            vel: Vec2::zeros(),
            r,
        }
    }

    #[test]
    fn an_open_line_is_the_straight_dash() {
        let mut s = DetourSearch::default();
        let tg = TargetMotion::stationary(4.0, 0.0);
        let t = s
            .search(
                Vec2::zeros(),
                Departure::AT_ONCE,
                2.0,
                &tg,
                &[fixed(0.0, 2.0, 0.5)],
                0.1,
                60.0,
            )
            .expect("way");
        assert!((t - 2.0).abs() < 1e-9, "{t}");
        assert_eq!(s.waypoints.len(), 1);
        assert!((s.waypoints[0] - Vec2::new(4.0, 0.0)).norm() < 1e-9);
    }

    #[test]
    fn the_first_leg_waits_for_the_turn_in_place() {
        // facing away from a target 4 m ahead: half a turn at 2 rad/s, then the dash;
        // a disc crossing the line at 1 s has gone by then, but blocks a dash at once
        let tg = TargetMotion::stationary(4.0, 0.0);
        let start = Departure {
            heading: std::f64::consts::PI,
            turn_rate: 2.0,
            threshold: 0.0,
        };
        let crossing = MovingCircle {
            c0: Vec2::new(1.0, -1.0),
            vel: Vec2::new(0.0, 1.0),
            r: 0.3,
        };
        let mut s = DetourSearch::default();
        let at_once =
            unit_dash(&mut s, Vec2::zeros(), Departure::AT_ONCE, &tg, &[crossing]).expect("way");
        assert!(at_once > 4.0 + 1e-3 && s.waypoints.len() > 1, "{at_once}");
        let t = unit_dash(&mut s, Vec2::zeros(), start, &tg, &[crossing]).expect("way");
        // the straight dash after the whole turn is admissible (a way through a vertex
        // at a smaller turn may be earlier); the turn is paid on top of the dash
        assert!(t <= 4.0 + std::f64::consts::FRAC_PI_2 + 1e-9, "{t}");
        assert!(t >= at_once + 0.5, "{t} against {at_once} at once");
    }

    #[test]
    fn a_blocking_circle_is_rounded_close_to_the_tangent_path() {
        // circle of radius 1 at (2, 0) between (0, 0) and (4, 0): the shortest way
        // keeping 1 + margin/2 is two tangents and an arc of that radius
        let mut s = DetourSearch::default();
        let (margin, rho) = (0.1, 1.0);
        let c = [fixed(2.0, 0.0, rho)];
        let tg = TargetMotion::stationary(4.0, 0.0);
        let t = s
            .search(
                Vec2::zeros(),
                Departure::AT_ONCE,
                1.0,
                &tg,
                &c,
                margin,
                60.0,
            )
            .expect("way");
        let r: f64 = rho + 0.5 * margin;
        let tangent = (4.0 - r * r).sqrt();
        let arc = r * (std::f64::consts::PI - 2.0 * (tangent / 2.0).atan2(r / 2.0));
        let exact = 2.0 * tangent + arc;
        assert!(
            t > exact - 1e-9,
            "{t} shorter than the tangent path {exact}"
        );
        assert!(t < 1.08 * exact, "{t} against the tangent path {exact}");
        let mut a = Vec2::zeros();
        for &b in &s.waypoints {
            assert!(segment_clear(a, b, c[0].c0, r));
            a = b;
        }
    }

    #[test]
    fn a_crossing_circle_is_avoided_and_one_gone_by_then_is_not() {
        // a disc crossing the line of sight at x = 2 reaches it when a straight dash
        // at 1 m/s would be there (t = 2): the way bends; the same disc two seconds
        // earlier has passed when the pursuer arrives: the straight dash stands
        let tg = TargetMotion::stationary(4.0, 0.0);
        let crossing = |t_cross: f64| MovingCircle {
            c0: Vec2::new(2.0, -0.5 * t_cross),
            vel: Vec2::new(0.0, 0.5),
            r: 0.4,
        };
        let mut s = DetourSearch::default();
        let t = unit_dash(
            &mut s,
            Vec2::zeros(),
            Departure::AT_ONCE,
            &tg,
            &[crossing(2.0)],
        )
        .expect("way");
        assert!(t > 4.0 + 1e-3 && s.waypoints.len() > 1, "{t}");
        let t = unit_dash(
            &mut s,
            Vec2::zeros(),
            Departure::AT_ONCE,
            &tg,
            &[crossing(0.0)],
        )
        .expect("way");
        assert!((t - 4.0).abs() < 1e-9 && s.waypoints.len() == 1, "{t}");
    }

    #[test]
    fn a_start_inside_a_circle_may_leave_it_but_not_cross_it() {
        let c = Vec2::new(0.0, 0.0);
        let a = Vec2::new(0.95, 0.0);
        assert!(segment_clear(a, Vec2::new(3.0, 0.0), c, 1.0));
        assert!(!segment_clear(a, Vec2::new(-3.0, 0.0), c, 1.0));
        let mut s = DetourSearch::default();
        let tg = TargetMotion::stationary(-3.0, 0.0);
        let t =
            unit_dash(&mut s, a, Departure::AT_ONCE, &tg, &[fixed(0.0, 0.0, 1.0)]).expect("way");
        assert!(t > 3.95 + 0.5, "went through: {t}");
    }

    #[test]
    fn a_target_faster_than_the_pursuer_has_no_way() {
        let tg = TargetMotion {
            x: 3.0,
            y: 0.0,
            vx: 1.5,
            vy: 0.0,
            turn_rate: 0.0,
        };
        let mut s = DetourSearch::default();
        let c = [fixed(1.5, 0.0, 0.3)];
        assert_eq!(
            unit_dash(&mut s, Vec2::zeros(), Departure::AT_ONCE, &tg, &c),
            None
        );
    }

    #[test]
    fn a_walled_in_target_has_no_way() {
        // the target inside a ring of overlapping circles
        let ring: Vec<MovingCircle> = (0..12)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / 12.0;
                fixed(3.0 * a.cos(), 3.0 * a.sin(), 1.0)
            })
            .collect();
        let mut s = DetourSearch::default();
        let tg = TargetMotion::stationary(0.0, 0.0);
        assert_eq!(
            unit_dash(&mut s, Vec2::new(6.0, 0.0), Departure::AT_ONCE, &tg, &ring),
            None
        );
    }
}
