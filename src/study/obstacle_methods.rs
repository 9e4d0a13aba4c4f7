//! Study `obstacle-methods` (chapters 4–5 comparison): the decoupled controllers, the
//! integrated log-barrier MPC, a reactive potential-field controller and PPN without
//! any avoidance, on four scenarios (`scenarios/obstacles-*.json`): `single-static`
//! (one disc at (−0.5, 2) m), `corridor` (a wall beside the straight path), `crossing`
//! (discs crossing the path) and `populated` (thirteen discs, four moving).
//!
//! Every method is run through the planner dispatcher ([`crate::plan::plan_scene`]), so
//! the metrics are those of the answers: computed from the returned trajectories against
//! the true (moving) obstacle boundaries. Solve times are the planners' own figures
//! (`solve_ms_p50` / `solve_ms_max`: MPC steps for `barrier`, intercept solves and
//! switch plans for `decoupled`); the reactive laws (`potential`, `ppn`) have no solver,
//! so for them the study times the whole run and reports the mean per control step as
//! `solve_ms_p50` (no maximum).

use super::plot::{xy_plot, Disc, Figure, Series};
use super::{StudyOutput, Table};
use crate::model::{Obstacle, Shape, TrajectoryPoint};
use crate::plan::{plan_scene, PlannerKind, Scene};
use crate::wire::{PlanRequest, PlanResponse};
use anyhow::Context;
use serde_json::{json, Value};
use std::time::Instant;

/// The scenarios, by name, with their request files.
pub const SCENARIOS: [(&str, &str); 4] = [
    (
        "single-static",
        include_str!("../../scenarios/obstacles-single-static.json"),
    ),
    (
        "corridor",
        include_str!("../../scenarios/obstacles-corridor.json"),
    ),
    (
        "crossing",
        include_str!("../../scenarios/obstacles-crossing.json"),
    ),
    (
        "populated",
        include_str!("../../scenarios/obstacles-populated.json"),
    ),
];

/// The methods compared, with their row names.
pub const METHODS: [(&str, PlannerKind); 4] = [
    ("decoupled", PlannerKind::Decoupled),
    ("barrier", PlannerKind::Barrier),
    ("potential-field", PlannerKind::Potential),
    ("ppn-no-avoidance", PlannerKind::Ppn),
];

/// Parses a scenario request into a scene.
///
/// # Errors
/// Malformed JSON or an invalid request (with the field named).
pub fn load_scene(name: &str, json: &str) -> anyhow::Result<Scene> {
    let req: PlanRequest =
        serde_json::from_str(json).with_context(|| format!("scenario `{name}`"))?;
    Scene::from_request(&req).map_err(|e| anyhow::anyhow!("scenario `{name}`: {e}"))
}

fn opt_num(v: Option<f64>) -> Value {
    match v {
        Some(x) if x.is_finite() => json!(x),
        _ => Value::Null,
    }
}

/// Discs for a map: the representative circle of every obstacle at `t = 0` (solid for
/// circles, faint for polygons, which are drawn as outlines by [`outline_series`]) and,
/// for moving obstacles, faint discs along their path every second up to `t_end`.
pub fn obstacle_discs(obstacles: &[Obstacle], t_end: f64) -> Vec<Disc> {
    let mut out = Vec::new();
    for o in obstacles {
        let c = o.center0();
        let is_circle = matches!(o.shape, Shape::Circle { .. });
        let r = if is_circle {
            o.body_radius()
        } else {
            o.representative_radius()
        };
        out.push(Disc {
            x: c.x,
            y: c.y,
            r,
            faint: !is_circle,
        });
        if o.velocity().norm() > 0.0 {
            let n = (t_end.ceil() as usize).min(200);
            for k in 1..=n {
                let c = o.center(k as f64);
                out.push(Disc {
                    x: c.x,
                    y: c.y,
                    r: o.body_radius(),
                    faint: true,
                });
            }
        }
    }
    out
}

/// Closed outlines of the polygon obstacles.
pub fn outline_series(obstacles: &[Obstacle]) -> Vec<Series> {
    obstacles
        .iter()
        .filter_map(|o| match &o.shape {
            Shape::Polygon { vertices } => {
                let mut pts: Vec<(f64, f64)> = vertices.iter().map(|v| (v[0], v[1])).collect();
                pts.push(pts[0]);
                Some(Series::line("", pts, 5))
            }
            _ => None,
        })
        .collect()
}

/// The `(t, value)` profiles of a trajectory: speed, acceleration `Δv/Δt`, turn rate.
pub fn profiles(traj: &[TrajectoryPoint]) -> [Vec<(f64, f64)>; 3] {
    let v = traj.iter().map(|p| (p.t, p.v)).collect();
    let a = traj
        .windows(2)
        .filter(|w| w[1].t > w[0].t)
        .map(|w| (w[0].t, (w[1].v - w[0].v) / (w[1].t - w[0].t)))
        .collect();
    let w = traj.iter().map(|p| (p.t, p.omega)).collect();
    [v, a, w]
}

/// Map and profile plots for a set of labelled runs on one scene.
pub fn run_plots(
    prefix: &str,
    title: &str,
    scene: &Scene,
    runs: &[(String, Vec<TrajectoryPoint>)],
) -> Vec<(String, String)> {
    let t_end = runs
        .iter()
        .filter_map(|r| r.1.last().map(|p| p.t))
        .fold(1.0, f64::max);
    let mut series: Vec<Series> = runs
        .iter()
        .enumerate()
        .map(|(i, (name, tr))| {
            Series::line(name.clone(), tr.iter().map(|p| (p.x, p.y)).collect(), i)
        })
        .collect();
    if let Some(tp) = scene.aim.position(0.0) {
        let n = 100;
        let pts = (0..=n)
            .filter_map(|k| scene.aim.position(t_end * k as f64 / n as f64))
            .map(|p| (p.x, p.y))
            .collect();
        series.push(Series::line("target", pts, 7));
        series.push(Series {
            name: String::new(),
            points: vec![(tp.x, tp.y)],
            color: 7,
            faint: false,
            markers: true,
        });
    }
    series.extend(outline_series(&scene.obstacles));
    for (i, (name, tr)) in runs.iter().enumerate() {
        let m = crate::evaluate::evaluate(tr, &scene.aim, &scene.obstacles, scene.capture_radius);
        if let Some(p) = m.t_intercept.and_then(|t| scene.aim.position(t)) {
            series.push(Series::marker(format!("{name} intercept"), (p.x, p.y), i));
        }
    }
    let discs = obstacle_discs(&scene.obstacles, t_end);
    let map_title = format!("{title}: paths (moving obstacles swept, 1 s apart)");
    let mut plots = vec![(
        format!("{prefix}-paths.svg"),
        xy_plot(&Figure::map(&map_title), &series, &discs),
    )];
    let names = ["velocity", "acceleration", "angular-rate"];
    let labels = ["v (m/s)", "dv/dt (m/s²)", "ω (rad/s)"];
    for (k, (name, label)) in names.iter().zip(labels).enumerate() {
        let s: Vec<Series> = runs
            .iter()
            .enumerate()
            .map(|(i, (n, tr))| Series::line(n.clone(), profiles(tr)[k].clone(), i))
            .collect();
        let t = format!("{title}: {name}");
        plots.push((
            format!("{prefix}-{name}.svg"),
            xy_plot(&Figure::new(&t, "t (s)", label), &s, &[]),
        ));
    }
    plots
}

fn solve_figures(resp: &PlanResponse, wall_ms: f64) -> (Value, Value) {
    let p50 = resp.metrics.extra.get("solve_ms_p50").cloned();
    let max = resp.metrics.extra.get("solve_ms_max").cloned();
    match (p50, max) {
        (Some(a), Some(b)) => (a, b),
        _ => {
            let steps = resp.trajectory.len().saturating_sub(1).max(1);
            (json!(wall_ms / steps as f64), Value::Null)
        }
    }
}

/// Runs the study.
///
/// # Errors
/// A scenario that cannot be parsed, or a planner rejecting it.
pub fn run() -> anyhow::Result<StudyOutput> {
    let mut table = Table::new(
        "Obstacle methods (chapters 4-5): decoupled vs barrier MPC vs potential field vs PPN (no avoidance)",
        &[
            "scenario",
            "method",
            "status",
            "t_intercept",
            "min_clearance",
            "collisions",
            "peak_velocity",
            "rms_acceleration",
            "rms_angular_rate",
            "control_effort",
            "solve_ms_p50",
            "solve_ms_max",
        ],
    );
    let mut plots = Vec::new();
    for (name, json) in SCENARIOS {
        let scene = load_scene(name, json)?;
        let mut runs = Vec::new();
        for (method, kind) in METHODS {
            let clock = Instant::now();
            let resp =
                plan_scene(kind, &scene).map_err(|e| anyhow::anyhow!("{name}/{method}: {e}"))?;
            let wall_ms = clock.elapsed().as_secs_f64() * 1e3;
            let m = &resp.metrics;
            let (p50, max) = solve_figures(&resp, wall_ms);
            table.push(json!({
                "scenario": name,
                "method": method,
                "status": resp.status,
                "t_intercept": opt_num(m.t_intercept),
                "min_clearance": opt_num(m.min_clearance),
                "collisions": m.collisions,
                "peak_velocity": m.peak_velocity,
                "rms_acceleration": m.rms_acceleration,
                "rms_angular_rate": m.rms_angular_rate,
                "control_effort": m.control_effort,
                "final_error": m.final_error,
                "solve_ms_p50": p50,
                "solve_ms_max": max,
            }));
            runs.push((method.to_string(), resp.trajectory));
        }
        plots.extend(run_plots(
            &format!("obstacle-methods-{name}"),
            name,
            &scene,
            &runs,
        ));
    }
    table.notes = vec![
        "min_clearance: smallest signed distance to a true obstacle boundary (negative = inside); collisions: boundary penetrations.".into(),
        "decoupled / barrier avoid the representative circles (centroid, farthest vertex, + buffer); the wall's circle covers the straight path, hence their detour in `corridor`.".into(),
        "solve_ms: barrier = per MPC step; decoupled = per intercept solve / switch plan; potential-field and ppn have no solver: mean compute time per control step of the whole run, no max.".into(),
        "Solve times are wall-clock on the machine running the study (build profile matters).".into(),
    ];
    Ok(StudyOutput {
        tables: vec![table],
        plots,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The study's rows carry the issue's fields; the obstacle planners' statuses agree
    /// with the collision counts; PPN without avoidance hits the obstacles that lie on its straight path
    /// (single-static, crossing); every scenario gets a map and three profiles.
    #[test]
    fn rows_carry_the_issue_fields_and_plots_exist() {
        let out = run().unwrap();
        let rows = out.json_rows();
        let rows = rows.as_array().unwrap();
        assert_eq!(rows.len(), SCENARIOS.len() * METHODS.len());
        for r in rows {
            for k in [
                "scenario",
                "method",
                "t_intercept",
                "min_clearance",
                "collisions",
                "peak_velocity",
                "rms_acceleration",
                "rms_angular_rate",
                "solve_ms_p50",
                "solve_ms_max",
            ] {
                assert!(r.get(k).is_some(), "{k} missing in {r}");
            }
            // the obstacle planners name a collision in their status
            if r["method"] == "decoupled" || r["method"] == "barrier" {
                let collided = r["status"].as_str().unwrap().starts_with("colli");
                assert_eq!(collided, r["collisions"].as_u64().unwrap() > 0, "{r}");
            }
        }
        for scenario in ["single-static", "crossing"] {
            let ppn = rows
                .iter()
                .find(|r| r["scenario"] == scenario && r["method"] == "ppn-no-avoidance")
                .unwrap();
            assert!(ppn["collisions"].as_u64().unwrap() > 0, "{ppn}");
        }
        assert_eq!(out.plots.len(), 4 * SCENARIOS.len());
        for (name, _) in SCENARIOS {
            for kind in ["paths", "velocity", "acceleration", "angular-rate"] {
                let file = format!("obstacle-methods-{name}-{kind}.svg");
                assert!(out.plots.iter().any(|p| p.0 == file), "{file}");
            }
        }
    }

    #[test]
    fn scenarios_parse_and_match_their_descriptions() {
        for (name, json) in SCENARIOS {
            let v: Value = serde_json::from_str(json).unwrap();
            assert!(
                v["description"].as_str().is_some_and(|d| !d.is_empty()),
                "{name}"
            );
            let scene = load_scene(name, json).unwrap();
            assert!(
                matches!(scene.aim, crate::evaluate::Aim::Target(_)),
                "{name}"
            );
            assert!(!scene.obstacles.is_empty(), "{name}");
        }
        let single = load_scene(SCENARIOS[0].0, SCENARIOS[0].1).unwrap();
        assert_eq!(
            single.obstacles[0].center0(),
            crate::model::Vec2::new(-0.5, 2.0)
        );
        let populated = load_scene(SCENARIOS[3].0, SCENARIOS[3].1).unwrap();
        assert!(populated.obstacles.len() >= 10);
        assert!(populated
            .obstacles
            .iter()
            .any(|o| o.velocity().norm() > 0.0));
    }
}
