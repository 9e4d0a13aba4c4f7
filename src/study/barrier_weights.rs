//! Study `barrier-weights` (chapter 5 weight table): the integrated log-barrier MPC on
//! `scenarios/barrier-weights.json` (one static and one moving obstacle) for a set of
//! `(wd, wb, wv)` configurations — tracking, obstacle / steering barrier, speed barrier —
//! reporting peak velocity (PV), minimum safety margin (MSM, to the true boundaries),
//! collisions, intercept time and control effort as they come out of the closed-loop
//! runs (nothing is adjusted per configuration).

use super::obstacle_methods::{load_scene, run_plots};
use super::{StudyOutput, Table};
use crate::plan::{plan_scene, PlannerKind};
use serde_json::{json, Value};

/// The scenario request.
pub const SCENARIO: &str = include_str!("../../scenarios/barrier-weights.json");

/// The configurations `(name, wd, wb, wv)`.
pub const CONFIGS: [(&str, f64, f64, f64); 9] = [
    ("1 default", 1.0, 0.3, 1.0),
    ("2 equal", 1.0, 1.0, 1.0),
    ("3 high wb", 1.0, 3.0, 1.0),
    ("4 high wv", 1.0, 0.3, 3.0),
    ("5 very high wv", 1.0, 0.3, 10.0),
    ("6 low wv", 1.0, 0.3, 0.3),
    ("7 low equal control", 1.0, 0.05, 0.05),
    ("8 very low equal control", 1.0, 0.01, 0.01),
    ("9 high wd", 5.0, 0.3, 1.0),
];

fn opt_num(v: Option<f64>) -> Value {
    match v {
        Some(x) if x.is_finite() => json!(x),
        _ => Value::Null,
    }
}

/// Runs the study.
///
/// # Errors
/// The scenario cannot be parsed, or the planner rejects it.
pub fn run() -> anyhow::Result<StudyOutput> {
    let base = load_scene("barrier-weights", SCENARIO)?;
    let mut table = Table::new(
        "Barrier MPC weights (chapter 5): one static and one moving obstacle",
        &[
            "config",
            "wd",
            "wb",
            "wv",
            "status",
            "peak_velocity",
            "min_clearance",
            "collisions",
            "t_intercept",
            "control_effort",
            "rms_acceleration",
            "rms_angular_rate",
        ],
    );
    let mut runs = Vec::new();
    for (name, wd, wb, wv) in CONFIGS {
        let mut scene = base.clone();
        scene.weights.wd = wd;
        scene.weights.wb = wb;
        scene.weights.wv = wv;
        scene.options.0.insert("speed_barrier".into(), json!("log"));
        let resp = plan_scene(PlannerKind::Barrier, &scene)
            .map_err(|e| anyhow::anyhow!("config {name}: {e}"))?;
        let m = &resp.metrics;
        table.push(json!({
            "config": name,
            "wd": wd,
            "wb": wb,
            "wv": wv,
            "status": resp.status,
            "peak_velocity": m.peak_velocity,
            "min_clearance": opt_num(m.min_clearance),
            "collisions": m.collisions,
            "t_intercept": opt_num(m.t_intercept),
            "control_effort": m.control_effort,
            "final_error": m.final_error,
            "rms_acceleration": m.rms_acceleration,
            "rms_angular_rate": m.rms_angular_rate,
        }));
        runs.push((name.to_string(), resp.trajectory));
    }
    table.notes = vec![
        "PV = peak_velocity (m/s); MSM = min_clearance to the true boundaries (m, negative = inside); effort = ∫(v² + ω²) dt.".into(),
        "Weights: wd tracking, wb obstacle + steering barriers, wv speed barrier; the terminal penalty is terminal_weight·wd.".into(),
    ];
    Ok(StudyOutput {
        tables: vec![table],
        plots: run_plots("barrier-weights", "barrier weights", &base, &runs),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every configuration gives a row with the issue's fields, and `--out` gets the map
    /// (with the moving obstacle swept) and the three profiles.
    #[test]
    fn rows_carry_the_issue_fields_and_plots_exist() {
        let out = run().unwrap();
        let rows = out.json_rows();
        let rows = rows.as_array().unwrap();
        assert_eq!(rows.len(), CONFIGS.len());
        for r in rows {
            for k in [
                "config",
                "wd",
                "wb",
                "wv",
                "peak_velocity",
                "min_clearance",
                "collisions",
                "t_intercept",
                "control_effort",
            ] {
                assert!(r.get(k).is_some(), "{k} missing in {r}");
            }
            let collided = r["status"] == "collided";
            assert_eq!(collided, r["collisions"].as_u64().unwrap() > 0, "{r}");
        }
        let names: Vec<&str> = out.plots.iter().map(|p| p.0.as_str()).collect();
        assert_eq!(
            names,
            [
                "barrier-weights-paths.svg",
                "barrier-weights-velocity.svg",
                "barrier-weights-acceleration.svg",
                "barrier-weights-angular-rate.svg"
            ]
        );
        // two obstacles at t = 0 plus the moving one's swept positions
        assert!(out.plots[0].1.matches("<polygon").count() > 2);
    }
}
