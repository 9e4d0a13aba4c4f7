//! Study `observer`: the chapter-6 estimation case studies on the simulated robot
//! ([`crate::sim::SimRobot`], noisy quantised encoders, drifting IMU, late and dropped
//! camera fixes), every observer started 0.25 m and 0.15 rad off.
//!
//! | case | what | look for |
//! |---|---|---|
//! | `linear-velocity` | straight run with speed changes (accelerate, cruise, brake, accelerate) | slip ratio follows traction demand |
//! | `turning` | constant-radius turn, speed ramped up and down | slip angle changes sign (understeer → oversteer) |
//! | `slip-model` | S-curves with speed changes on a slippery floor | EKF with the slip model beats random-walk slip and no slip |
//! | `gains` | Luenberger pole speed-ups `k`, EKF noise scalings | faster poles converge sooner but pass more noise |
//!
//! Rows: `case, observer, rmse_position, rmse_heading, rmse_slip_ratio,
//! rmse_slip_angle, converged_s` (RMSE after the first `RMSE_SKIP_S` seconds;
//! `converged_s` = first time after which the position error stays below
//! `CONVERGED_M`). Seeded: every run is reproducible.

use super::plot::{xy_plot, Figure, Series};
use super::{StudyOutput, Table};
use crate::estimate::{
    LuenbergerConfig, LuenbergerObserver, NoiseConfig, ObserverConfig, ObserverPoles, ProcessNoise,
    SlipEstimation, SlipModel, VehicleObserver,
};
use crate::model::{wrap_angle, State};
use crate::sim::{SimParams, SimRobot, TruthState};
use crate::wire::{Estimate, Observation};
use serde_json::json;

/// Simulation step, s.
pub(crate) const SIM_DT: f64 = 0.01;
/// RMSE is computed after this time, s (the initial transient is in `converged_s`).
pub const RMSE_SKIP_S: f64 = 1.0;
/// Position error below which an observer counts as converged, m.
pub const CONVERGED_M: f64 = 0.03;

/// An observer under study.
#[derive(Debug, Clone)]
pub(crate) enum AnyObserver {
    Ekf(Box<VehicleObserver>),
    Linear(Box<LuenbergerObserver>),
}

impl AnyObserver {
    fn update(&mut self, obs: &Observation) -> Option<Estimate> {
        match self {
            Self::Ekf(o) => o.update(obs).ok(),
            Self::Linear(o) => o.update(obs).ok(),
        }
    }
}

/// A simulated run: truth and each observer's estimates at every step.
#[derive(Debug, Clone, Default)]
pub(crate) struct Run {
    pub truth: Vec<TruthState>,
    pub estimates: Vec<Vec<Estimate>>,
}

/// Drives `robot` open loop with `command(t)` for `duration` seconds, feeding every
/// observer the sensor frames.
pub(crate) fn run_open_loop(
    robot: &mut SimRobot,
    duration: f64,
    command: &dyn Fn(f64) -> (f64, f64),
    observers: &mut [AnyObserver],
) -> Run {
    let steps = (duration / SIM_DT).round() as usize;
    let mut run = Run {
        truth: Vec::with_capacity(steps),
        estimates: vec![Vec::with_capacity(steps); observers.len()],
    };
    for _ in 0..steps {
        let (v, w) = command(robot.time());
        let frame = robot.step(v, w, SIM_DT);
        let obs = frame.to_observation();
        for (o, est) in observers.iter_mut().zip(run.estimates.iter_mut()) {
            if let Some(e) = o.update(&obs) {
                est.push(e);
            } else if let Some(prev) = est.last().cloned() {
                est.push(prev);
            }
        }
        run.truth.push(robot.truth());
    }
    run
}

/// Error statistics of one estimate series against the truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorStats {
    pub rmse_position: f64,
    pub rmse_heading: f64,
    pub rmse_slip_ratio: f64,
    pub rmse_slip_angle: f64,
    /// First time after which the position error stays below [`CONVERGED_M`].
    pub converged_s: Option<f64>,
}

/// Errors of `est` against `truth` (same length and times).
pub fn error_stats(truth: &[TruthState], est: &[Estimate]) -> ErrorStats {
    let mut n = 0usize;
    let (mut p, mut h, mut s, mut b) = (0.0, 0.0, 0.0, 0.0);
    let mut converged: Option<f64> = None;
    for (tr, e) in truth.iter().zip(est) {
        let dp = (tr.x - e.x).hypot(tr.y - e.y);
        if dp < CONVERGED_M {
            converged.get_or_insert(tr.t);
        } else {
            converged = None;
        }
        if tr.t < RMSE_SKIP_S {
            continue;
        }
        n += 1;
        p += dp * dp;
        h += wrap_angle(tr.theta - e.theta).powi(2);
        s += (tr.slip_ratio - e.slip_ratio).powi(2);
        b += (tr.slip_angle - e.slip_angle).powi(2);
    }
    let k = 1.0 / n.max(1) as f64;
    ErrorStats {
        rmse_position: (p * k).sqrt(),
        rmse_heading: (h * k).sqrt(),
        rmse_slip_ratio: (s * k).sqrt(),
        rmse_slip_angle: (b * k).sqrt(),
        converged_s: converged,
    }
}

/// Piecewise-linear interpolation through `(t, value)` knots (held beyond the ends).
pub(crate) fn knots(points: &[(f64, f64)], t: f64) -> f64 {
    match points {
        [] => 0.0,
        [(_, v)] => *v,
        _ => {
            if t <= points[0].0 {
                return points[0].1;
            }
            for w in points.windows(2) {
                let ((t0, v0), (t1, v1)) = (w[0], w[1]);
                if t <= t1 {
                    return v0 + (v1 - v0) * (t - t0) / (t1 - t0).max(1e-12);
                }
            }
            points[points.len() - 1].1
        }
    }
}

/// The speed schedule of `linear-velocity`: accelerate, cruise, brake, accelerate, stop.
const SPEED_CHANGES: [(f64, f64); 10] = [
    (0.5, 0.0),
    (2.5, 1.0),
    (6.0, 1.0),
    (6.7, 0.3),
    (9.0, 0.3),
    (9.6, 1.2),
    (13.0, 1.2),
    (14.2, 0.0),
    (15.0, 0.0),
    (16.0, 0.0),
];
/// Turn radius of `turning`, m.
const TURN_RADIUS: f64 = 0.6;
/// Speed schedule of `turning`.
const TURN_SPEEDS: [(f64, f64); 6] = [
    (0.5, 0.0),
    (2.0, 0.3),
    (7.0, 1.0),
    (10.0, 1.0),
    (15.0, 0.3),
    (16.0, 0.3),
];

/// A named case: surface, duration, command profile.
pub(crate) struct Case {
    pub name: &'static str,
    pub surface: SlipModel,
    pub duration: f64,
    pub command: fn(f64) -> (f64, f64),
}

fn linear_velocity_cmd(t: f64) -> (f64, f64) {
    (knots(&SPEED_CHANGES, t), 0.0)
}

fn turning_cmd(t: f64) -> (f64, f64) {
    let v = knots(&TURN_SPEEDS, t);
    (v, v / TURN_RADIUS)
}

fn s_curve_cmd(t: f64) -> (f64, f64) {
    let v = knots(
        &[
            (0.5, 0.0),
            (2.0, 0.9),
            (8.0, 0.9),
            (9.0, 0.4),
            (12.0, 0.4),
            (13.0, 1.1),
            (16.0, 1.1),
        ],
        t,
    );
    let w = 1.4 * (std::f64::consts::TAU * t / 6.0).sin();
    (v, w)
}

pub(crate) fn cases() -> [Case; 3] {
    [
        Case {
            name: "linear-velocity",
            surface: SlipModel::slippery(),
            duration: 16.0,
            command: linear_velocity_cmd,
        },
        Case {
            name: "turning",
            surface: SlipModel::slippery(),
            duration: 16.0,
            command: turning_cmd,
        },
        Case {
            name: "slip-model",
            surface: SlipModel::slippery(),
            duration: 16.0,
            command: s_curve_cmd,
        },
    ]
}

/// The observers' common initial-estimate offset from the truth.
pub(crate) fn offset_start(truth: &State) -> State {
    State {
        x: truth.x + 0.2,
        y: truth.y - 0.15,
        theta: truth.theta + 0.15,
        ..*truth
    }
}

/// The EKF configuration for `surface` with the given slip handling.
pub(crate) fn ekf_config(surface: SlipModel, mode: SlipEstimation) -> ObserverConfig {
    ObserverConfig {
        slip: surface,
        slip_estimation: mode,
        ..ObserverConfig::default()
    }
}

fn luenberger_config(surface: SlipModel, speedup: f64) -> LuenbergerConfig {
    LuenbergerConfig {
        slip: surface,
        poles: ObserverPoles {
            speedup,
            ..ObserverPoles::default()
        },
        ..LuenbergerConfig::default()
    }
}

struct Contender {
    label: String,
    observer: AnyObserver,
}

fn contenders_for(case: &Case, start: &State) -> Vec<Contender> {
    let ekf = |label: &str, cfg: ObserverConfig| Contender {
        label: label.to_string(),
        observer: AnyObserver::Ekf(Box::new(VehicleObserver::with_initial(cfg, start, 0.0))),
    };
    let lin = |label: String, cfg: LuenbergerConfig| Contender {
        label,
        observer: AnyObserver::Linear(Box::new(LuenbergerObserver::new(cfg, start, 0.0))),
    };
    let s = case.surface;
    match case.name {
        "slip-model" => vec![
            ekf("ekf-slip-model", ekf_config(s, SlipEstimation::Model)),
            ekf(
                "ekf-slip-model-dry-params",
                ekf_config(SlipModel::default(), SlipEstimation::Model),
            ),
            ekf(
                "ekf-random-walk-slip",
                ekf_config(s, SlipEstimation::RandomWalk),
            ),
            ekf("ekf-no-slip", ekf_config(s, SlipEstimation::Off)),
            ekf(
                "ekf-no-slip-inflated-q",
                ObserverConfig {
                    process: ProcessNoise {
                        position: 1e-3,
                        heading: 1e-3,
                        ..ProcessNoise::default()
                    },
                    ..ekf_config(s, SlipEstimation::Off)
                },
            ),
            lin("luenberger-k3".into(), luenberger_config(s, 3.0)),
            lin(
                "luenberger-no-slip".into(),
                LuenbergerConfig {
                    slip_states: false,
                    ..luenberger_config(s, 3.0)
                },
            ),
        ],
        _ => vec![
            ekf("ekf-slip-model", ekf_config(s, SlipEstimation::Model)),
            ekf("ekf-no-slip", ekf_config(s, SlipEstimation::Off)),
            lin("luenberger-k3".into(), luenberger_config(s, 3.0)),
        ],
    }
}

fn gain_contenders(surface: SlipModel, start: &State) -> Vec<Contender> {
    let mut out = Vec::new();
    for k in [1.0, 2.0, 3.0, 5.0, 8.0] {
        out.push(Contender {
            label: format!("luenberger-k{k}"),
            observer: AnyObserver::Linear(Box::new(LuenbergerObserver::new(
                luenberger_config(surface, k),
                start,
                0.0,
            ))),
        });
    }
    for (name, scale) in [("ekf-R×0.3", 0.3), ("ekf-R×1", 1.0), ("ekf-R×3", 3.0)] {
        let cfg = ObserverConfig {
            noise: NoiseConfig::default().scaled(scale),
            ..ekf_config(surface, SlipEstimation::Model)
        };
        out.push(Contender {
            label: name.to_string(),
            observer: AnyObserver::Ekf(Box::new(VehicleObserver::with_initial(cfg, start, 0.0))),
        });
    }
    out
}

const SEED: u64 = 6;

fn row(case: &str, observer: &str, s: &ErrorStats) -> serde_json::Value {
    json!({
        "case": case,
        "observer": observer,
        "rmse_position": s.rmse_position,
        "rmse_heading": s.rmse_heading,
        "rmse_slip_ratio": s.rmse_slip_ratio,
        "rmse_slip_angle": s.rmse_slip_angle,
        "converged_s": s.converged_s,
    })
}

fn plots_for(case: &str, labels: &[String], run: &Run, out: &mut Vec<(String, String)>) {
    let tr = &run.truth;
    let mut path = vec![Series::line(
        "truth",
        tr.iter().map(|s| (s.x, s.y)).collect(),
        0,
    )];
    let mut ratio = vec![Series::line(
        "truth",
        tr.iter().map(|s| (s.t, s.slip_ratio)).collect(),
        0,
    )];
    let mut angle = vec![Series::line(
        "truth",
        tr.iter().map(|s| (s.t, s.slip_angle)).collect(),
        0,
    )];
    let mut err = Vec::new();
    for (i, (label, est)) in labels.iter().zip(&run.estimates).enumerate() {
        let c = i + 1;
        path.push(Series::line(
            label.clone(),
            est.iter().map(|e| (e.x, e.y)).collect(),
            c,
        ));
        ratio.push(Series::line(
            label.clone(),
            est.iter().map(|e| (e.t, e.slip_ratio)).collect(),
            c,
        ));
        angle.push(Series::line(
            label.clone(),
            est.iter().map(|e| (e.t, e.slip_angle)).collect(),
            c,
        ));
        err.push(Series::line(
            label.clone(),
            tr.iter()
                .zip(est)
                .map(|(t, e)| (t.t, (t.x - e.x).hypot(t.y - e.y)))
                .collect(),
            c,
        ));
    }
    let title = format!("observer {case}: true vs estimated path");
    out.push((
        format!("observer-{case}-path.svg"),
        xy_plot(&Figure::map(&title), &path, &[]),
    ));
    let title = format!("observer {case}: slip ratio");
    out.push((
        format!("observer-{case}-slip-ratio.svg"),
        xy_plot(&Figure::new(&title, "t (s)", "slip ratio s"), &ratio, &[]),
    ));
    let title = format!("observer {case}: slip angle");
    out.push((
        format!("observer-{case}-slip-angle.svg"),
        xy_plot(
            &Figure::new(&title, "t (s)", "slip angle β (rad)"),
            &angle,
            &[],
        ),
    ));
    let title = format!("observer {case}: position error");
    out.push((
        format!("observer-{case}-position-error.svg"),
        xy_plot(&Figure::new(&title, "t (s)", "|p − p̂| (m)"), &err, &[]),
    ));
}

/// Runs the study.
///
/// # Errors
/// None in practice (the signature matches the other studies).
pub fn run() -> anyhow::Result<StudyOutput> {
    let mut table = Table::new(
        "Chapter 6: observers on the simulated robot (slippery floor, noisy sensors, camera 10 Hz with 50 ms latency and 5% dropouts)",
        &[
            "case",
            "observer",
            "rmse_position",
            "rmse_heading",
            "rmse_slip_ratio",
            "rmse_slip_angle",
            "converged_s",
        ],
    );
    let mut plots = Vec::new();
    let start_truth = State::default();
    let start = offset_start(&start_truth);
    let mut sign_note = String::new();
    for case in cases() {
        let params = SimParams {
            slip: case.surface,
            ..SimParams::default()
        };
        let mut robot = SimRobot::new(params, start_truth, SEED);
        let contenders = contenders_for(&case, &start);
        let labels: Vec<String> = contenders.iter().map(|c| c.label.clone()).collect();
        let mut observers: Vec<AnyObserver> = contenders.into_iter().map(|c| c.observer).collect();
        let run = run_open_loop(&mut robot, case.duration, &case.command, &mut observers);
        for (label, est) in labels.iter().zip(&run.estimates) {
            table.push(row(case.name, label, &error_stats(&run.truth, est)));
        }
        if case.name == "turning" {
            let max = run
                .truth
                .iter()
                .map(|s| s.slip_angle)
                .fold(f64::MIN, f64::max);
            let min = run
                .truth
                .iter()
                .map(|s| s.slip_angle)
                .fold(f64::MAX, f64::min);
            // the first time the true slip angle turns from positive to negative
            let mut was_positive = false;
            let crossing = run.truth.iter().find_map(|s| {
                was_positive |= s.slip_angle > 1e-3;
                (was_positive && s.slip_angle < -1e-3).then_some((s.t, s.ground_speed))
            });
            let crossing = crossing.map_or("never".to_string(), |(t, u)| {
                format!(
                    "at t = {t:.2} s (ground speed {u:.2} m/s, lateral acceleration {:.2} m/s²)",
                    u * u / TURN_RADIUS
                )
            });
            sign_note = format!(
                "turning: true slip angle ranges over [{min:.3}, {max:.3}] rad — positive (understeer side) at low lateral acceleration, negative (oversteer) beyond a_os = {:.2} m/s²; it first turns negative {crossing}",
                case.surface.oversteer_lateral_accel
            );
        }
        plots_for(case.name, &labels, &run, &mut plots);
    }
    // gains: observer pole choices on the S-curve run
    {
        let surface = SlipModel::slippery();
        let params = SimParams {
            slip: surface,
            ..SimParams::default()
        };
        let mut robot = SimRobot::new(params, start_truth, SEED);
        let contenders = gain_contenders(surface, &start);
        let labels: Vec<String> = contenders.iter().map(|c| c.label.clone()).collect();
        let mut observers: Vec<AnyObserver> = contenders.into_iter().map(|c| c.observer).collect();
        let run = run_open_loop(&mut robot, 16.0, &s_curve_cmd, &mut observers);
        for (label, est) in labels.iter().zip(&run.estimates) {
            table.push(row("gains", label, &error_stats(&run.truth, est)));
        }
        plots_for("gains", &labels, &run, &mut plots);
    }
    table.notes = vec![
        format!("RMSE after t = {RMSE_SKIP_S} s; converged_s: first time after which the position error stays below {CONVERGED_M} m (— never). Every observer starts 0.25 m / 0.15 rad off."),
        "ekf-slip-model: EKF on [x,y,θ,v,ω,s,β,a,b_g] with the slip propagation model; -dry-params: same filter with the dry-floor slip parameters (model mismatch); random-walk-slip: s, β without the propagation model; no-slip: plain unicycle EKF (its biased predictions get camera fixes gated, then re-localised); -inflated-q: no-slip with 100× position/heading process noise (the usual fix for model error).".into(),
        "luenberger-kK: observer poles s_i = −K·ω_c(1 + 0.3 i), ω_c = 2 rad/s (the controller's), z_i = e^{s_i T}, T = 0.1 s; encoders as inputs, camera as output, no IMU.".into(),
        "ekf-R×c: measurement noise levels scaled by c (smaller R = larger Kalman gain).".into(),
        sign_note,
    ];
    Ok(StudyOutput {
        tables: vec![table],
        plots,
    })
}
