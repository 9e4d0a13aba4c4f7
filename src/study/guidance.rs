//! Study `guidance` (thesis Table 3.4): the optimal intercept against the pure-pursuit,
//! PPN and TPN baselines (navigation constant 3, speed `v_max`, closed loop on the same
//! unicycle limits) on a straight, a crossing and a turning target
//! (`scenarios/guidance-{straight,crossing,turning}.json`, compiled in). Each method's
//! plan is scored by the same metrics, computed from its returned trajectory: intercept
//! time (first time within the 0.05 m capture radius), final tracking error, path
//! length, control effort `∫(v² + ω²)dt`, and the intercept cost
//! `∫wt + wd‖p − p_tgt‖² + wv(v² + ω²)` up to the capture. One SVG per scenario.

use super::plot::{xy_plot, Figure, Series};
use super::{StudyOutput, Table};
use crate::plan::intercept::trajectory_cost;
use crate::plan::Weights;
use crate::wire::PlanRequest;
use anyhow::Context;
use serde_json::json;

/// `(name, /v1/plan request)` of the scenarios.
pub const SCENARIOS: [(&str, &str); 3] = [
    (
        "straight",
        include_str!("../../scenarios/guidance-straight.json"),
    ),
    (
        "crossing",
        include_str!("../../scenarios/guidance-crossing.json"),
    ),
    (
        "turning",
        include_str!("../../scenarios/guidance-turning.json"),
    ),
];

/// `(row label, planner)` of the compared methods.
pub const METHODS: [(&str, &str); 4] = [
    ("optimal", "intercept"),
    ("pure-pursuit", "pure-pursuit"),
    ("ppn", "ppn"),
    ("tpn", "tpn"),
];

/// Runs the study.
///
/// # Errors
/// A compiled-in scenario that fails to parse or validate (a build defect).
pub fn run() -> anyhow::Result<StudyOutput> {
    let mut table = Table::new(
        "Optimal intercept vs guidance laws (thesis Table 3.4 counterpart)",
        &[
            "scenario",
            "method",
            "status",
            "t_intercept",
            "final_error",
            "path_length",
            "control_effort",
            "cost_total",
        ],
    );
    let mut out = StudyOutput::default();
    for (name, body) in SCENARIOS {
        let base: PlanRequest =
            serde_json::from_str(body).with_context(|| format!("scenario {name}"))?;
        let target = base
            .target
            .with_context(|| format!("scenario {name} has no target"))?;
        let weights = Weights::from_msg(base.weights.as_ref())?;
        let mut series = Vec::new();
        let mut intercepts = Vec::new();
        let mut t_max: f64 = 0.0;
        for (i, (label, planner)) in METHODS.iter().enumerate() {
            let mut req = base.clone();
            req.planner = (*planner).into();
            let resp = crate::plan::plan(&req)?;
            let m = &resp.metrics;
            let cost = trajectory_cost(&resp.trajectory, &target, &weights);
            table.push(json!({
                "scenario": name,
                "method": label,
                "status": resp.status,
                "t_intercept": m.t_intercept,
                "final_error": m.final_error,
                "path_length": m.path_length,
                "control_effort": m.control_effort,
                "cost_total": cost.total,
            }));
            t_max = t_max.max(m.duration);
            series.push(Series::line(
                *label,
                resp.trajectory.iter().map(|p| (p.x, p.y)).collect(),
                i,
            ));
            if let Some(ti) = m.t_intercept {
                let p = target.position(ti);
                intercepts.push(Series::marker(format!("{label} intercept"), (p.x, p.y), i));
            }
        }
        let n = 80;
        series.push(Series::line(
            "target",
            (0..=n)
                .map(|k| {
                    let p = target.position(t_max * k as f64 / n as f64);
                    (p.x, p.y)
                })
                .collect(),
            7,
        ));
        series.append(&mut intercepts);
        let title = format!("Guidance comparison: {name} target");
        out.plots.push((
            format!("guidance-{name}.svg"),
            xy_plot(&Figure::map(&title), &series, &[]),
        ));
    }
    table.notes = vec![
        "all methods: same unicycle limits, capture radius 0.05 m; baselines at v_max with N = 3; metrics recomputed from each returned trajectory (cut at capture)".into(),
        "cost_total: the intercept objective ∫[wt + wd‖p − p_tgt‖² + wv(v² + ω²)]dt (wt = wd = wv = 1) up to the capture; the optimal plan minimises it".into(),
    ];
    out.tables.push(table);
    Ok(out)
}
