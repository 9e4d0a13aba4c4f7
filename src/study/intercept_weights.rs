//! Study `intercept-weights` (thesis Tables 3.2 / 3.3): the optimal intercept of
//! `scenarios/intercept-weights.json` (compiled in) for a sweep of the tracking weight
//! `wd` and of the control-effort weight `wv` around `wt = wd = wv = 1`, with the
//! intercept time, the total cost and its time / tracking / effort parts, and the final
//! error of the returned trajectory. One SVG per sweep shows the intercept paths.
//!
//! What to look for: a larger `wd` speeds the intercept up (the pursuer closes in
//! harder), a larger `wv` lengthens it and raises the total cost.

use super::plot::{xy_plot, Figure, Series};
use super::{StudyOutput, Table};
use crate::plan::intercept::{self, InterceptProblem, InterceptSettings};
use crate::plan::{Options, Weights};
use crate::wire::InterceptRequest;
use anyhow::Context;
use serde_json::json;

/// The scenario (a `/v1/intercept-time` request).
pub const SCENARIO: &str = include_str!("../../scenarios/intercept-weights.json");

/// Swept values of `wd` (with `wt = wv = 1`) and of `wv` (with `wt = wd = 1`).
pub const SWEEP: [f64; 6] = [0.25, 0.5, 1.0, 2.0, 4.0, 8.0];

/// One row of the sweep.
#[derive(Debug, Clone)]
pub struct Row {
    pub weights: Weights,
    pub solution: intercept::InterceptSolution,
}

/// Solves the scenario for one set of weights.
///
/// # Errors
/// The compiled-in scenario does not parse or validate.
pub fn solve_with(weights: Weights) -> anyhow::Result<Row> {
    let req: InterceptRequest =
        serde_json::from_str(SCENARIO).context("scenario is not an intercept request")?;
    let settings =
        InterceptSettings::from_options(&Options::new(req.options.clone().unwrap_or_default()))?;
    let problem = InterceptProblem {
        pursuer: req.pursuer,
        limits: req.limits,
        target: req.target,
        weights,
        horizon: req.horizon,
        settings,
    };
    let solution = intercept::solve(&problem)?;
    Ok(Row { weights, solution })
}

/// Runs the study.
///
/// # Errors
/// A compiled-in scenario that fails to parse or validate (a build defect).
pub fn run() -> anyhow::Result<StudyOutput> {
    let mut out = StudyOutput::default();
    let req: InterceptRequest = serde_json::from_str(SCENARIO)?;
    let columns = [
        "sweep",
        "wt",
        "wd",
        "wv",
        "t_intercept",
        "lower_bound",
        "cost_total",
        "cost_time",
        "cost_tracking",
        "cost_effort",
        "final_error",
        "status",
        "polished",
    ];
    for (sweep, title) in [
        (
            "wd",
            "Intercept vs tracking weight wd (wt = wv = 1; thesis Table 3.2 counterpart)",
        ),
        (
            "wv",
            "Intercept vs control-effort weight wv (wt = wd = 1; thesis Table 3.3 counterpart)",
        ),
    ] {
        let mut table = Table::new(title, &columns);
        let mut series = Vec::new();
        let mut intercepts = Vec::new();
        for (i, &x) in SWEEP.iter().enumerate() {
            let w = if sweep == "wd" {
                Weights {
                    wd: x,
                    ..Weights::default()
                }
            } else {
                Weights {
                    wv: x,
                    ..Weights::default()
                }
            };
            let row = solve_with(w)?;
            let s = &row.solution;
            table.push(json!({
                "sweep": sweep,
                "wt": w.wt, "wd": w.wd, "wv": w.wv,
                "t_intercept": s.t_intercept,
                "lower_bound": s.lower_bound,
                "cost_total": s.cost.total,
                "cost_time": s.cost.time,
                "cost_tracking": s.cost.tracking,
                "cost_effort": s.cost.effort,
                "final_error": s.residuals.trajectory_final_error,
                "status": s.status.as_str(),
                "polished": s.solver["polished"],
            }));
            series.push(Series::line(
                format!("{sweep} = {x}"),
                s.trajectory.iter().map(|p| (p.x, p.y)).collect(),
                i,
            ));
            if let Some(p) = s.intercept_point {
                intercepts.push(Series::marker(
                    format!("{sweep} = {x} intercept"),
                    (p.x, p.y),
                    i,
                ));
            }
        }
        let t_end = table
            .rows
            .iter()
            .filter_map(|r| r.get("t_intercept").and_then(|v| v.as_f64()))
            .fold(0.0_f64, f64::max);
        let n = 60;
        series.push(Series::line(
            "target",
            (0..=n)
                .map(|k| {
                    let p = req.target.position(t_end * k as f64 / n as f64);
                    (p.x, p.y)
                })
                .collect(),
            7,
        ));
        series.append(&mut intercepts);
        table.notes = vec![
            format!(
                "scenario: {}",
                serde_json::from_str::<serde_json::Value>(SCENARIO)?["description"]
                    .as_str()
                    .unwrap_or("")
            ),
            "t_intercept: optimal terminal time T (s); costs: ∫wt, ∫wd‖p−p_tgt‖², ∫wv(v²+ω²) on the returned trajectory; final_error: distance to the target at T (m)".into(),
            if sweep == "wd" {
                "expected: T decreases as wd grows (closing in harder pays off)".into()
            } else {
                "expected: T and the total cost increase with wv".into()
            },
        ];
        let title = format!("Optimal intercept paths, {sweep} sweep");
        out.plots.push((
            format!("intercept-weights-{sweep}.svg"),
            xy_plot(&Figure::map(&title), &series, &[]),
        ));
        out.tables.push(table);
    }
    Ok(out)
}
