//! Study `path-search` (thesis Table 2.1): the four descent methods of
//! [`crate::plan::potential`] on a sparse and a populated environment
//! (`scenarios/path-search-sparse.json`, `scenarios/path-search-populated.json`, compiled
//! in), with each method's outcome, iterations, search-path length, turning (the
//! oscillation measure Σ|Δheading|) and minimum clearance to the true obstacle
//! boundaries, plus the followed trajectory's arrival time and clearance. One SVG per
//! environment shows the level curves of the potential (marching squares), the
//! obstacles and the four search paths.

use super::plot::{xy_plot, Disc, Figure, Series};
use super::{StudyOutput, Table};
use crate::model::{Shape, Vec2};
use crate::plan::potential::{self, Method, PotentialField, Run};
use crate::plan::{respond, PlannerKind, Scene};
use crate::wire::PlanRequest;
use anyhow::Context;
use serde_json::json;
use std::collections::HashMap;

/// The sparse environment (a `/v1/plan` request).
pub const SPARSE: &str = include_str!("../../scenarios/path-search-sparse.json");
/// The populated environment (a `/v1/plan` request).
pub const POPULATED: &str = include_str!("../../scenarios/path-search-populated.json");

/// `(name, request JSON)` of the study's environments.
pub const ENVIRONMENTS: [(&str, &str); 2] = [("sparse", SPARSE), ("populated", POPULATED)];

/// The scene of an environment's request with `options.method` set to `method`.
///
/// # Errors
/// The request does not parse or validate.
pub fn scene_for(request_json: &str, method: Method) -> anyhow::Result<Scene> {
    let mut req: PlanRequest =
        serde_json::from_str(request_json).context("scenario is not a plan request")?;
    req.options
        .get_or_insert_with(Default::default)
        .insert("method".into(), json!(method.as_str()));
    Ok(Scene::from_request(&req)?)
}

/// Runs the study.
///
/// # Errors
/// A compiled-in scenario that fails to parse or validate (a build defect).
pub fn run() -> anyhow::Result<StudyOutput> {
    let mut table = Table::new(
        "Path search on the potential field (thesis Table 2.1 counterpart)",
        &[
            "environment",
            "method",
            "outcome",
            "iterations",
            "path_length",
            "turning",
            "min_clearance",
            "t_goal",
            "traj_clearance",
        ],
    );
    let mut out = StudyOutput::default();
    let mut turning: HashMap<(&str, Method), f64> = HashMap::new();
    for (env, text) in ENVIRONMENTS {
        let mut paths = Vec::new();
        let mut field: Option<PotentialField> = None;
        let mut scene0: Option<Scene> = None;
        for method in Method::ALL {
            let scene = scene_for(text, method)?;
            let sol = potential::solve(&scene)?;
            let resp = respond(PlannerKind::Potential, &scene, sol.outcome.clone());
            let Run::Search(run) = &sol.run else {
                anyhow::bail!("environment `{env}` is not a goal scene");
            };
            let s = &run.search;
            let clearance = potential::polyline_clearance(&s.path, &scene.obstacles, 0.0);
            turning.insert((env, method), s.turning());
            table.push(json!({
                "environment": env,
                "method": method.as_str(),
                "outcome": s.outcome.as_str(),
                "converged": s.converged(),
                "iterations": s.iterations,
                "path_length": s.path_length(),
                "turning": s.turning(),
                "min_clearance": clearance,
                "status": resp.status,
                "t_goal": resp.metrics.t_intercept,
                "traj_clearance": resp.metrics.min_clearance,
                "collisions": resp.metrics.collisions,
                "final_gradient_norm": s.final_gradient_norm,
                "rejected_steps": s.rejected_steps,
                "backtracks": s.backtracks,
            }));
            paths.push((method, s.path.clone()));
            field.get_or_insert_with(|| run.field.clone());
            scene0.get_or_insert(scene);
        }
        if let (Some(f), Some(sc)) = (field, scene0) {
            out.plots.push((
                format!("path-search-{env}.svg"),
                plot_environment(env, &f, &sc, &paths),
            ));
        }
    }
    table.notes = notes(&turning);
    out.tables.push(table);
    Ok(out)
}

fn notes(turning: &HashMap<(&str, Method), f64>) -> Vec<String> {
    let mut n = vec![
        "iterations: directions tried (LM/Levenberg rejections included); steps are at most \
         options.max_step = 0.1 m, so a path of L metres needs at least 10·L iterations."
            .to_string(),
        "path_length, turning (Σ|Δheading|, rad) and min_clearance (m, to the true boundaries) \
         are of the search path; t_goal (s) and traj_clearance are of the unicycle trajectory \
         that follows it (pure pursuit, v ≤ v_max, |ω| ≤ ω_max)."
            .to_string(),
    ];
    for env in ["sparse", "populated"] {
        let gd = turning.get(&(env, Method::GradientDescent));
        let lm = turning.get(&(env, Method::LevenbergMarquardt));
        if let (Some(gd), Some(lm)) = (gd, lm) {
            let verdict = if gd > lm {
                "gradient descent zig-zags across the valleys between repulsive terms more than LM, \
                 whose curvature-scaled steps follow the valley floor"
            } else {
                "here gradient descent turned no more than LM"
            };
            n.push(format!(
                "{env}: turning GD {gd:.2} rad vs LM {lm:.2} rad — {verdict}."
            ));
        }
    }
    n.push(
        "newton stops with `indefinite-hessian` when H is indefinite and its direction climbs \
         (near an obstacle the repulsive term's tangential curvature φ'/r is negative); \
         Levenberg/LM shift μ until H + μD is positive definite instead."
            .to_string(),
    );
    n
}

fn plot_environment(
    env: &str,
    field: &PotentialField,
    scene: &Scene,
    paths: &[(Method, Vec<Vec2>)],
) -> String {
    // Bounds: start, goal, obstacles, paths, with a margin.
    let goal = field.goal();
    let mut pts: Vec<Vec2> = vec![scene.pursuer.position(), goal];
    for o in &scene.obstacles {
        let c = o.center0();
        let r = o.representative_radius();
        pts.push(c + Vec2::new(r, r));
        pts.push(c - Vec2::new(r, r));
    }
    for (_, p) in paths {
        pts.extend(p.iter().copied());
    }
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in &pts {
        x0 = x0.min(p.x);
        x1 = x1.max(p.x);
        y0 = y0.min(p.y);
        y1 = y1.max(p.y);
    }
    let m = 0.5;
    let (x0, x1, y0, y1) = (x0 - m, x1 + m, y0 - m, y1 + m);
    let r_max = [(x0, y0), (x0, y1), (x1, y0), (x1, y1)]
        .iter()
        .map(|&(x, y)| (Vec2::new(x, y) - goal).norm())
        .fold(0.0, f64::max);
    let k = field.params().attractive_gain;
    let n_levels = 18;
    let levels: Vec<f64> = (1..=n_levels)
        .map(|i| {
            let r = r_max * i as f64 / n_levels as f64;
            0.5 * k * r * r
        })
        .collect();
    let mut series: Vec<Series> = contours(
        |x, y| field.value(Vec2::new(x, y)),
        (x0, x1, y0, y1),
        (180, 150),
        &levels,
    )
    .into_iter()
    .map(Series::faint)
    .collect();
    for (i, (method, p)) in paths.iter().enumerate() {
        series.push(Series::line(
            method.as_str(),
            p.iter().map(|v| (v.x, v.y)).collect(),
            i,
        ));
    }
    let mut discs = Vec::new();
    for o in &scene.obstacles {
        let c = o.center0();
        discs.push(Disc {
            x: c.x,
            y: c.y,
            r: o.representative_radius(),
            faint: true,
        });
        match &o.shape {
            Shape::Circle { x, y, radius } => discs.push(Disc {
                x: *x,
                y: *y,
                r: *radius,
                faint: false,
            }),
            Shape::Polygon { vertices } => {
                let mut ring: Vec<(f64, f64)> = vertices.iter().map(|v| (v[0], v[1])).collect();
                ring.push(ring[0]);
                series.push(Series {
                    points: ring,
                    color: 5,
                    ..Default::default()
                });
            }
        }
    }
    series.push(Series {
        name: "start / goal".into(),
        points: vec![(scene.pursuer.x, scene.pursuer.y), (goal.x, goal.y)],
        color: 4,
        markers: true,
        faint: false,
    });
    let title = format!("Potential-field path search: {env} environment");
    xy_plot(&Figure::map(&title), &series, &discs)
}

/// Level curves of `f` at `levels` over the box `(x0, x1, y0, y1)` sampled on an
/// `(nx, ny)` grid (marching squares; saddle cells resolved by the cell-centre value),
/// joined into polylines.
pub fn contours(
    f: impl Fn(f64, f64) -> f64,
    bounds: (f64, f64, f64, f64),
    grid: (usize, usize),
    levels: &[f64],
) -> Vec<Vec<(f64, f64)>> {
    let (x0, x1, y0, y1) = bounds;
    let (nx, ny) = (grid.0.max(2), grid.1.max(2));
    let xs: Vec<f64> = (0..nx)
        .map(|i| x0 + (x1 - x0) * i as f64 / (nx - 1) as f64)
        .collect();
    let ys: Vec<f64> = (0..ny)
        .map(|j| y0 + (y1 - y0) * j as f64 / (ny - 1) as f64)
        .collect();
    let cap = |v: f64| if v.is_finite() { v.min(1e12) } else { 1e12 };
    let vals: Vec<f64> = (0..ny)
        .flat_map(|j| (0..nx).map(move |i| (i, j)))
        .map(|(i, j)| cap(f(xs[i], ys[j])))
        .collect();
    let at = |i: usize, j: usize| vals[j * nx + i];
    // Edge keys: (0, i, j) horizontal (i,j)-(i+1,j); (1, i, j) vertical (i,j)-(i,j+1).
    type Key = (u8, usize, usize);
    let mut out = Vec::new();
    for &level in levels {
        let point = |key: Key| -> (f64, f64) {
            let (a, b, pa, pb) = match key {
                (0, i, j) => (at(i, j), at(i + 1, j), (xs[i], ys[j]), (xs[i + 1], ys[j])),
                (_, i, j) => (at(i, j), at(i, j + 1), (xs[i], ys[j]), (xs[i], ys[j + 1])),
            };
            let s = if (b - a).abs() > 0.0 {
                ((level - a) / (b - a)).clamp(0.0, 1.0)
            } else {
                0.5
            };
            (pa.0 + s * (pb.0 - pa.0), pa.1 + s * (pb.1 - pa.1))
        };
        let mut segs: Vec<(Key, Key)> = Vec::new();
        for j in 0..ny - 1 {
            for i in 0..nx - 1 {
                let (a, b, c, d) = (at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1));
                let above = [a > level, b > level, c > level, d > level];
                // bottom, right, top, left
                let edges: [(Key, bool); 4] = [
                    ((0, i, j), above[0] != above[1]),
                    ((1, i + 1, j), above[1] != above[2]),
                    ((0, i, j + 1), above[2] != above[3]),
                    ((1, i, j), above[3] != above[0]),
                ];
                let crossing: Vec<Key> = edges.iter().filter(|e| e.1).map(|e| e.0).collect();
                match crossing.len() {
                    2 => segs.push((crossing[0], crossing[1])),
                    4 => {
                        let centre = 0.25 * (a + b + c + d) > level;
                        let [bottom, right, top, left] =
                            [edges[0].0, edges[1].0, edges[2].0, edges[3].0];
                        if centre == above[0] {
                            segs.push((bottom, right));
                            segs.push((top, left));
                        } else {
                            segs.push((left, bottom));
                            segs.push((right, top));
                        }
                    }
                    _ => {}
                }
            }
        }
        let mut by_key: HashMap<Key, Vec<usize>> = HashMap::new();
        for (s, &(p, q)) in segs.iter().enumerate() {
            by_key.entry(p).or_default().push(s);
            by_key.entry(q).or_default().push(s);
        }
        let mut used = vec![false; segs.len()];
        for s0 in 0..segs.len() {
            if used[s0] {
                continue;
            }
            used[s0] = true;
            let mut chain: std::collections::VecDeque<Key> =
                std::collections::VecDeque::from([segs[s0].0, segs[s0].1]);
            for forward in [true, false] {
                loop {
                    let end = if forward {
                        chain[chain.len() - 1]
                    } else {
                        chain[0]
                    };
                    let next = by_key
                        .get(&end)
                        .and_then(|v| v.iter().copied().find(|&s| !used[s]));
                    let Some(s) = next else { break };
                    used[s] = true;
                    let other = if segs[s].0 == end {
                        segs[s].1
                    } else {
                        segs[s].0
                    };
                    if forward {
                        chain.push_back(other);
                    } else {
                        chain.push_front(other);
                    }
                }
            }
            out.push(chain.into_iter().map(point).collect());
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contours_of_a_paraboloid_are_circles() {
        let c = contours(
            |x, y| x * x + y * y,
            (-2.0, 2.0, -2.0, 2.0),
            (81, 81),
            &[1.0],
        );
        assert_eq!(c.len(), 1);
        assert!(c[0].len() > 40);
        for &(x, y) in &c[0] {
            assert!(((x * x + y * y).sqrt() - 1.0).abs() < 0.01);
        }
        let (a, b) = (c[0][0], c[0][c[0].len() - 1]);
        assert!(
            (a.0 - b.0).abs() < 1e-12 && (a.1 - b.1).abs() < 1e-12,
            "closed ring"
        );
    }
}
