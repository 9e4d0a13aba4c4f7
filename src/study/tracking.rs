//! Study `tracking`: the closed-loop tracking controller's one knob (the natural
//! frequency `a` of the placed poles of `A − BK`) against convergence time and peak
//! control, on a plan of straight segments and arcs started 0.5 m and 0.3 rad off.
//!
//! Feedback settings per gain:
//! - `truth`: the true state of a slip-free robot with ideal sensors — the controller
//!   alone;
//! - `ekf`: the EKF estimate ([`crate::estimate::VehicleObserver`], slip model) on the
//!   slippery floor with noisy sensors and late camera fixes — the whole chapter-6 loop;
//! - `ekf-dynamic` / `ekf-dynamic-slip-aware`: the independent rigid-body robot
//!   ([`crate::sim::DynamicRobot`]) on a uniformly slippery floor ([`slippery_floor`]),
//!   the adaptive EKF's estimate fed back, without and with the slip feed-forward
//!   ([`crate::control::SlipFeedForward`]) — the third table, with the steady part of
//!   the error (`rmse_after_s`, `mean_lag` after [`TRANSIENT_S`]).
//!
//! Rows (`--json`): `gain, settle_s, peak_v, peak_omega, rmse_tracking` for the `truth`
//! feedback; the `ekf` runs are printed as a second table under the first.
//! `settle_s`: first time after which the true position error to the reference stays
//! below [`SETTLE_M`]; `rmse_tracking`: RMS of that error over the run.

use super::observer::SIM_DT;
use super::plot::{xy_plot, Figure, Series};
use super::{StudyOutput, Table};
use crate::control::{SlipFeedForward, TrackingController, TrackingGains};
use crate::estimate::{
    observer::estimate_state, ObserverConfig, SlipEstimation, SlipModel, VehicleObserver,
};
use crate::model::trajectory::rollout;
use crate::model::{Limits, State, TrajectoryPoint};
use crate::sim::{DynamicParams, DynamicRobot, Floor, Plant, SensorParams, SimParams, SimRobot};
use serde_json::json;

/// Position error below which the robot counts as settled on the plan, m.
pub const SETTLE_M: f64 = 0.03;
/// The gains swept (natural frequency, rad/s).
pub const GAINS: [f64; 5] = [0.5, 1.0, 2.0, 4.0, 8.0];
/// The gains of the slip-aware comparison (natural frequency, rad/s).
pub const SLIP_GAINS: [f64; 3] = [1.0, 2.0, 4.0];
/// The steady part of a run starts here, s (`rmse_after_s`, `mean_lag`).
pub const TRANSIENT_S: f64 = 5.0;

/// How the controller sees the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Feedback {
    /// True state, slip-free robot, ideal sensors.
    Truth,
    /// EKF estimate, slippery floor, noisy sensors.
    Ekf,
    /// Adaptive-EKF estimate, dynamic robot on [`slippery_floor`], plain law.
    EkfDynamic,
    /// As [`Feedback::EkfDynamic`] with the slip feed-forward.
    EkfDynamicSlipAware,
    /// Inertial-EKF estimate ([`ObserverConfig::inertial`]), dynamic robot on
    /// [`slippery_floor`], plain law.
    InertialDynamic,
    /// As [`Feedback::InertialDynamic`] with the slip feed-forward.
    InertialDynamicSlipAware,
}

impl Feedback {
    /// The label of the setting.
    pub fn name(self) -> &'static str {
        match self {
            Self::Truth => "truth",
            Self::Ekf => "ekf",
            Self::EkfDynamic => "ekf-dynamic",
            Self::EkfDynamicSlipAware => "ekf-dynamic-slip-aware",
            Self::InertialDynamic => "inertial-dynamic",
            Self::InertialDynamicSlipAware => "inertial-dynamic-slip-aware",
        }
    }
}

/// A uniformly slippery floor for the dynamic robot: μ 0.25, rolling resistance 0.06
/// everywhere (the values of the slippery band of [`Floor::patchy`]).
pub fn slippery_floor() -> Floor {
    Floor {
        mu: 0.25,
        rolling_resistance: 0.06,
        zones: Vec::new(),
    }
}

/// The result of one closed-loop run.
#[derive(Debug, Clone, Default)]
pub struct TrackingRun {
    /// `(t, true x, true y, reference x, reference y, error, v, ω)` per step.
    pub samples: Vec<[f64; 8]>,
    pub settle_s: Option<f64>,
    pub peak_v: f64,
    pub peak_omega: f64,
    pub rmse_tracking: f64,
    /// RMS true position error to the reference from [`TRANSIENT_S`] on, m.
    pub rmse_after_s: f64,
    /// Mean along-track lag (reference ahead of the robot, along the reference heading)
    /// from [`TRANSIENT_S`] on, m.
    pub mean_lag: f64,
    pub final_error: f64,
    /// RMS error of the estimate fed back (position, against the truth) from
    /// [`TRANSIENT_S`] on, m (0 with [`Feedback::Truth`]).
    pub rmse_estimate_after_s: f64,
}

/// The reference plan: 0.5 m/s, straight 3 s, left arc 4 s, straight 3 s, right arc 3 s.
pub fn reference_plan() -> Vec<TrajectoryPoint> {
    let dt = 0.1;
    let mut controls = Vec::new();
    for (secs, w) in [(3.0, 0.0), (4.0, 0.6), (3.0, 0.0), (3.0, -0.6)] {
        let n = (secs / dt) as usize;
        controls.extend(std::iter::repeat_n((0.5, w), n));
    }
    rollout(&State::at_rest(0.0, 0.0, 0.0), 0.0, &controls, dt)
}

/// The offset start: 0.5 m from the plan's first point, heading 0.3 rad off.
pub fn offset_start() -> State {
    State::at_rest(-0.3, 0.4, -0.3)
}

/// The limits of the study.
pub fn limits() -> Limits {
    Limits {
        v_max: 1.0,
        omega_max: 3.0,
        a_max: None,
        alpha_max: None,
    }
}

/// Runs the closed loop with natural frequency `gain` and the given feedback.
pub fn simulate(gain: f64, feedback: Feedback, seed: u64) -> TrackingRun {
    let plan = reference_plan();
    let duration = plan.last().map_or(0.0, |p| p.t);
    let start = offset_start();
    let slippery = SimParams {
        slip: SlipModel::slippery(),
        ..SimParams::default()
    };
    let (mut robot, observer_config): (Box<dyn Plant>, ObserverConfig) = match feedback {
        Feedback::Truth => {
            let params = SimParams {
                slip: SlipModel {
                    ratio_per_accel: 0.0,
                    ratio_per_speed: 0.0,
                    angle_per_lateral_accel: 0.0,
                    ..SlipModel::default()
                },
                sensors: SensorParams::ideal(),
                ..SimParams::default()
            };
            (
                Box::new(SimRobot::new(params, start, seed)),
                ObserverConfig {
                    slip: params.slip,
                    ..ObserverConfig::default()
                },
            )
        }
        Feedback::Ekf => (
            Box::new(SimRobot::new(slippery, start, seed)),
            ObserverConfig {
                slip: slippery.slip,
                ..ObserverConfig::default()
            },
        ),
        Feedback::EkfDynamic
        | Feedback::EkfDynamicSlipAware
        | Feedback::InertialDynamic
        | Feedback::InertialDynamicSlipAware => (
            Box::new(DynamicRobot::new(
                DynamicParams {
                    floor: slippery_floor(),
                    ..DynamicParams::default()
                },
                start,
                seed,
            )),
            if matches!(
                feedback,
                Feedback::InertialDynamic | Feedback::InertialDynamicSlipAware
            ) {
                ObserverConfig::inertial()
            } else {
                ObserverConfig {
                    slip_estimation: SlipEstimation::Adaptive,
                    ..ObserverConfig::default()
                }
            },
        ),
    };
    let mut observer = VehicleObserver::with_initial(observer_config, &start, 0.0);
    let mut ctrl = TrackingController::new(TrackingGains::with_natural_frequency(gain), limits());
    let steps = (duration / SIM_DT).round() as usize;
    let mut run = TrackingRun::default();
    let mut sum_sq = 0.0;
    let (mut steady_sq, mut lag, mut steady_n) = (0.0, 0.0, 0usize);
    let mut estimate_sq = 0.0;
    for _ in 0..steps {
        let t = robot.time();
        let estimate = observer.estimate();
        let seen = match feedback {
            Feedback::Truth => robot.truth().state(),
            _ => estimate.as_ref().map(estimate_state).unwrap_or(start),
        };
        let (v, w) = match (feedback, &estimate) {
            (Feedback::EkfDynamicSlipAware | Feedback::InertialDynamicSlipAware, Some(e)) => {
                ctrl.command_with_slip(t, &seen, SlipFeedForward::of(e), &plan)
            }
            _ => ctrl.command(t, &seen, &plan),
        };
        let frame = robot.step(v, w, SIM_DT);
        // a rejected observation would only leave the estimate as it was
        let _ = observer.update(&frame.to_observation());
        let truth = robot.truth();
        let r = TrackingController::reference(&plan, truth.t).unwrap_or_default();
        let err = (truth.x - r.x).hypot(truth.y - r.y);
        sum_sq += err * err;
        if truth.t >= TRANSIENT_S {
            steady_sq += err * err;
            if feedback != Feedback::Truth {
                if let Some(e) = observer.estimate() {
                    estimate_sq += (truth.x - e.x).powi(2) + (truth.y - e.y).powi(2);
                }
            }
            lag += (r.x - truth.x) * r.theta.cos() + (r.y - truth.y) * r.theta.sin();
            steady_n += 1;
        }
        run.peak_v = run.peak_v.max(v.abs());
        run.peak_omega = run.peak_omega.max(w.abs());
        if err < SETTLE_M {
            run.settle_s.get_or_insert(truth.t);
        } else {
            run.settle_s = None;
        }
        run.final_error = err;
        run.samples
            .push([truth.t, truth.x, truth.y, r.x, r.y, err, v, w]);
    }
    run.rmse_tracking = (sum_sq / steps.max(1) as f64).sqrt();
    run.rmse_after_s = (steady_sq / steady_n.max(1) as f64).sqrt();
    run.mean_lag = lag / steady_n.max(1) as f64;
    run.rmse_estimate_after_s = (estimate_sq / steady_n.max(1) as f64).sqrt();
    run
}

/// One row of the study (the columns exactly).
fn row(gain: f64, r: &TrackingRun) -> serde_json::Value {
    json!({
        "gain": gain,
        "settle_s": r.settle_s,
        "peak_v": r.peak_v,
        "peak_omega": r.peak_omega,
        "rmse_tracking": r.rmse_tracking,
    })
}

/// The feedback law's demand at the offset start before clamping, per gain: the price of
/// a high gain that the limits then cut off.
fn initial_demand_note() -> String {
    let plan = reference_plan();
    let unlimited = Limits {
        v_max: 1e9,
        omega_max: 1e9,
        a_max: None,
        alpha_max: None,
    };
    let parts: Vec<String> = GAINS
        .iter()
        .map(|&a| {
            let mut c =
                TrackingController::new(TrackingGains::with_natural_frequency(a), unlimited);
            let (v, w) = c.command(0.0, &offset_start(), &plan);
            format!("a = {a}: ({v:.2} m/s, {w:.2} rad/s)")
        })
        .collect();
    format!(
        "Unclamped demand at t = 0 (the offset start): {}.",
        parts.join("; ")
    )
}

/// Runs the study.
///
/// # Errors
/// None in practice (the signature matches the other studies).
pub fn run() -> anyhow::Result<StudyOutput> {
    let columns = ["gain", "settle_s", "peak_v", "peak_omega", "rmse_tracking"];
    let mut table = Table::new(
        "Chapter 6: tracking-controller gain (natural frequency a of the poles of A − BK) vs convergence and peak control (controller alone: true state fed back, slip-free robot)",
        &columns,
    );
    let mut ekf_table = Table::new(
        "The whole chapter-6 loop (text only, not in --json): EKF estimate fed back, slippery floor, noisy sensors, late camera fixes",
        &columns,
    );
    let mut plots = Vec::new();
    for feedback in [Feedback::Truth, Feedback::Ekf] {
        let mut paths = Vec::new();
        let mut errors = Vec::new();
        let mut omegas = Vec::new();
        let mut reference_drawn = false;
        for (i, &gain) in GAINS.iter().enumerate() {
            let r = simulate(gain, feedback, 11);
            match feedback {
                Feedback::Truth => table.push(row(gain, &r)),
                _ => ekf_table.push(row(gain, &r)),
            }
            if !reference_drawn {
                paths.push(Series::line(
                    "reference",
                    r.samples.iter().map(|s| (s[3], s[4])).collect(),
                    0,
                ));
                reference_drawn = true;
            }
            let name = format!("a = {gain}");
            paths.push(Series::line(
                name.clone(),
                r.samples.iter().map(|s| (s[1], s[2])).collect(),
                i + 1,
            ));
            errors.push(Series::line(
                name.clone(),
                r.samples.iter().map(|s| (s[0], s[5])).collect(),
                i + 1,
            ));
            omegas.push(Series::line(
                name,
                r.samples.iter().map(|s| (s[0], s[7])).collect(),
                i + 1,
            ));
        }
        let fb = feedback.name();
        let title = format!("tracking ({fb} feedback): paths per gain");
        plots.push((
            format!("tracking-{fb}-paths.svg"),
            xy_plot(&Figure::map(&title), &paths, &[]),
        ));
        let title = format!("tracking ({fb} feedback): position error");
        plots.push((
            format!("tracking-{fb}-error.svg"),
            xy_plot(&Figure::new(&title, "t (s)", "error (m)"), &errors, &[]),
        ));
        let title = format!("tracking ({fb} feedback): turn-rate command");
        plots.push((
            format!("tracking-{fb}-omega.svg"),
            xy_plot(&Figure::new(&title, "t (s)", "ω (rad/s)"), &omegas, &[]),
        ));
    }
    let slip_columns = [
        "gain",
        "feedback",
        "settle_s",
        "rmse_tracking",
        "rmse_after_s",
        "mean_lag",
        "estimate_rmse_after_s",
    ];
    let mut slip_table = Table::new(
        "Slip-aware control (text only, not in --json): dynamic robot on a uniformly slippery floor (μ 0.25, c_rr 0.06), the adaptive (ekf-) or the inertial (inertial-) EKF's estimate fed back, without and with the slip feed-forward",
        &slip_columns,
    );
    let mut lags = Vec::new();
    for gain in SLIP_GAINS {
        for feedback in [
            Feedback::EkfDynamic,
            Feedback::EkfDynamicSlipAware,
            Feedback::InertialDynamic,
            Feedback::InertialDynamicSlipAware,
        ] {
            let r = simulate(gain, feedback, 11);
            lags.push((gain, feedback, r.rmse_after_s, r.mean_lag));
            slip_table.push(json!({
                "gain": gain,
                "feedback": feedback.name(),
                "settle_s": r.settle_s,
                "rmse_tracking": r.rmse_tracking,
                "rmse_after_s": r.rmse_after_s,
                "mean_lag": r.mean_lag,
                "estimate_rmse_after_s": r.rmse_estimate_after_s,
            }));
        }
    }
    let ratios: Vec<String> = lags
        .chunks(2)
        .map(|p| {
            format!(
                "{} a = {}: rmse_after_s {:.1} → {:.1} mm ({:.2}×), mean lag {:.1} → {:.1} mm",
                p[0].1.name(),
                p[0].0,
                1e3 * p[0].2,
                1e3 * p[1].2,
                p[1].2 / p[0].2.max(1e-12),
                1e3 * p[0].3,
                1e3 * p[1].3
            )
        })
        .collect();
    slip_table.notes = vec![
        format!("rmse_after_s, mean_lag: RMS position error and mean along-track lag (reference ahead of the robot) from t = {TRANSIENT_S} s on; estimate_rmse_after_s: RMS position error of the estimate fed back, over the same time; the slip-aware law divides the reference's feed-forward speeds by 1 − ŝ (the feedback terms unchanged)."),
        format!("Without → with the feed-forward: {}.", ratios.join("; ")),
    ];
    table.notes = vec![
        format!("Plan: 0.5 m/s, straight / left arc / straight / right arc (13 s); start 0.5 m and 0.3 rad off; limits v ≤ 1 m/s, |ω| ≤ 3 rad/s; control at 100 Hz."),
        "Poles of A − BK at −2ζa and −ζa ± i a√(1−ζ²), ζ = 0.7: higher a settles sooner but commands more (peaks saturate at the limits).".into(),
        format!("settle_s: first time after which the true position error stays below {SETTLE_M} m (— never)."),
        "peak_v, peak_omega: largest commanded |v|, |ω| after clamping to the limits (the initial transient); rmse_tracking: RMS true position error to the reference over the run.".into(),
        initial_demand_note(),
        "ekf loop: the law commands wheel-referenced (v, ω) with no slip compensation or integral action, so on the slippery floor low gains keep a steady lag ≈ s·v_r/(2ζa) (s ≈ 0.075 at 0.5 m/s: 5.4 cm at a = 0.5, 2.7 cm at a = 1; the final errors measured are 5.3 and 3.0 cm) and settle late or never.".into(),
        ekf_table.render().trim_end().to_string(),
        slip_table.render().trim_end().to_string(),
    ];
    Ok(StudyOutput {
        tables: vec![table],
        plots,
    })
}
