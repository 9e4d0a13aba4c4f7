//! Study `observer`: the chapter-6 estimation case studies, every case run on two
//! robots side by side — `kinematic` ([`crate::sim::SimRobot`], the slip propagation model
//! the `ekf-slip-model` filter itself predicts with) and `dynamic`
//! ([`crate::sim::DynamicRobot`], a rigid body with motors and tyre forces on a floor
//! with friction patches and ramps, [`Floor::patchy`], written independently of the
//! observers). Both with noisy quantised encoders, drifting IMU, late and dropped camera
//! fixes; every observer started 0.25 m and 0.15 rad off.
//!
//! | case | what | look for |
//! |---|---|---|
//! | `linear-velocity` | straight run with speed changes (accelerate, cruise, brake, accelerate) | slip ratio follows traction demand (and, dynamic, the patch at 3–5 m) |
//! | `turning` | constant-radius turn, speed ramped up and down | slip angle changes sign (kinematic); half the circle on a slippery band (dynamic) |
//! | `slip-model` | S-curves with speed changes | which slip handling holds on which robot |
//! | `gains` | Luenberger pole speed-ups `k`, EKF noise scalings | faster poles converge sooner but pass more noise |
//!
//! Every case × robot also has the two baselines of [`crate::estimate::baseline`]:
//! `odometry-reanchored` (wheel odometry re-anchored at each fix's capture time) and
//! `hold-last-fix`.
//!
//! Rows: `case, robot, observer, rmse_position, vs_reanchored, rmse_heading,
//! rmse_slip_ratio, rmse_slip_angle, converged_s, slip_follow_s, nees_pose, nis_pose`
//! (RMSE after the first `RMSE_SKIP_S` seconds; see [`ErrorStats`] for the others).
//! Seeded: every run is reproducible.

use super::plot::{xy_plot, Figure, Series};
use super::{StudyOutput, Table};
use crate::estimate::baseline::{HoldLastFix, ReanchoredOdometry};
use crate::estimate::{
    LuenbergerConfig, LuenbergerObserver, NoiseConfig, ObserverConfig, ObserverPoles, ProcessNoise,
    RobotGeometry, SlipEstimation, SlipModel, VehicleObserver,
};
use crate::model::{wrap_angle, State};
use crate::sim::{
    DynamicParams, DynamicRobot, Floor, Plant, SensorFrame, SensorParams, SimParams, SimRobot,
    TruthState,
};
use crate::wire::{Estimate, Observation};
use nalgebra::{Matrix3, Vector3};
use serde_json::json;

/// Simulation step, s.
pub(crate) const SIM_DT: f64 = 0.01;
/// RMSE is computed after this time, s (the initial transient is in `converged_s`).
pub const RMSE_SKIP_S: f64 = 1.0;
/// RMS position error (over the trailing [`CONVERGED_WINDOW_S`]) below which an
/// observer counts as converged, m.
pub const CONVERGED_M: f64 = 0.02;
/// RMS heading error (over the trailing [`CONVERGED_WINDOW_S`]) below which an observer
/// counts as converged, rad.
pub const CONVERGED_RAD: f64 = 0.02;
/// Window of the trailing RMS errors of the convergence test, s (the camera's noise
/// averages out over it; single noisy samples do not reset convergence).
pub const CONVERGED_WINDOW_S: f64 = 0.5;
/// Slip-ratio error within which the slip counts as followed.
pub const SLIP_FOLLOW: f64 = 0.03;
/// A change of the true slip ratio by more than [`SLIP_FOLLOW`] within this time is an
/// abrupt change, s.
pub const SLIP_CHANGE_WINDOW_S: f64 = 0.3;
/// How long after an abrupt change the slip is scored (or until the next change), s.
pub const SLIP_SCORE_WINDOW_S: f64 = 3.0;

/// An observer (or baseline) under study.
#[derive(Debug, Clone)]
pub(crate) enum AnyObserver {
    Ekf(Box<VehicleObserver>),
    Linear(Box<LuenbergerObserver>),
    Reanchored(Box<ReanchoredOdometry>),
    HoldFix(HoldLastFix),
}

impl AnyObserver {
    fn update(&mut self, obs: &Observation) -> Option<Estimate> {
        match self {
            Self::Ekf(o) => o.update(obs).ok(),
            Self::Linear(o) => o.update(obs).ok(),
            Self::Reanchored(o) => o.update(obs),
            Self::HoldFix(o) => o.update(obs),
        }
    }

    /// Mean NIS of the accepted camera fixes (EKF only).
    fn mean_nis(&self) -> Option<f64> {
        match self {
            Self::Ekf(o) => o.diagnostics().mean_pose_nis,
            _ => None,
        }
    }
}

/// A simulated run: truth and each observer's estimates at every step.
#[derive(Debug, Clone, Default)]
pub struct Run {
    pub truth: Vec<TruthState>,
    pub estimates: Vec<Vec<Estimate>>,
}

/// Drives `robot` open loop with `command(t)` for `duration` seconds, feeding every
/// observer the sensor frames.
pub(crate) fn run_open_loop(
    robot: &mut dyn Plant,
    duration: f64,
    command: &dyn Fn(f64) -> (f64, f64),
    observers: &mut [AnyObserver],
) -> Run {
    run_open_loop_with(robot, duration, command, observers, &|o| o)
}

/// [`run_open_loop`] with every observation passed through `transform` first (the
/// diagnosis removes a sensor that way).
pub(crate) fn run_open_loop_with(
    robot: &mut dyn Plant,
    duration: f64,
    command: &dyn Fn(f64) -> (f64, f64),
    observers: &mut [AnyObserver],
    transform: &dyn Fn(Observation) -> Observation,
) -> Run {
    let steps = (duration / SIM_DT).round() as usize;
    let mut run = Run {
        truth: Vec::with_capacity(steps),
        estimates: vec![Vec::with_capacity(steps); observers.len()],
    };
    for _ in 0..steps {
        let (v, w) = command(robot.time());
        let frame = robot.step(v, w, SIM_DT);
        let obs = transform(frame.to_observation());
        for (o, est) in observers.iter_mut().zip(run.estimates.iter_mut()) {
            if let Some(e) = o.update(&obs) {
                est.push(e);
            } else if let Some(prev) = est.last().cloned() {
                est.push(prev);
            } else {
                // a baseline before its first fix: nothing known, scored as the origin
                est.push(Estimate {
                    t: frame.t,
                    x: 0.0,
                    y: 0.0,
                    theta: 0.0,
                    v: 0.0,
                    omega: 0.0,
                    slip_ratio: 0.0,
                    slip_angle: 0.0,
                    covariance: Vec::new(),
                });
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
    /// First time after which the position error's RMS over the trailing
    /// [`CONVERGED_WINDOW_S`] stays below [`CONVERGED_M`] and the heading error's below
    /// [`CONVERGED_RAD`] to the end of the run (`None`: never).
    pub converged_s: Option<f64>,
    /// Number of abrupt changes of the true slip ratio (by more than [`SLIP_FOLLOW`]
    /// within [`SLIP_CHANGE_WINDOW_S`]), each starting at least that long after the
    /// previous one's end.
    pub slip_changes: usize,
    /// The worst, over those changes, of the time from the change until the slip-ratio
    /// error stays within [`SLIP_FOLLOW`] for the rest of its scoring window
    /// ([`SLIP_SCORE_WINDOW_S`] or to the next change); `None` when some change was
    /// never followed (or there was none).
    pub slip_follow_s: Option<f64>,
    /// Mean NEES of `(x, y, θ)` against the estimate's covariance (3 when consistent;
    /// `None` without covariance).
    pub nees_pose: Option<f64>,
}

/// Errors of `est` against `truth` (same length and times).
pub fn error_stats(truth: &[TruthState], est: &[Estimate]) -> ErrorStats {
    let mut n = 0usize;
    let (mut p, mut h, mut s, mut b) = (0.0, 0.0, 0.0, 0.0);
    let (mut nees, mut nees_n) = (0.0, 0usize);
    let converged = converged_time(truth, est);
    for (tr, e) in truth.iter().zip(est) {
        let dp = (tr.x - e.x).hypot(tr.y - e.y);
        let dh = wrap_angle(tr.theta - e.theta);
        if tr.t < RMSE_SKIP_S {
            continue;
        }
        n += 1;
        p += dp * dp;
        h += dh * dh;
        s += (tr.slip_ratio - e.slip_ratio).powi(2);
        b += (tr.slip_angle - e.slip_angle).powi(2);
        if let Some(v) = pose_nees(tr, e) {
            nees += v;
            nees_n += 1;
        }
    }
    let k = 1.0 / n.max(1) as f64;
    let (slip_changes, slip_follow_s) = slip_following(truth, est);
    ErrorStats {
        rmse_position: (p * k).sqrt(),
        rmse_heading: (h * k).sqrt(),
        rmse_slip_ratio: (s * k).sqrt(),
        rmse_slip_angle: (b * k).sqrt(),
        converged_s: converged,
        slip_changes,
        slip_follow_s,
        nees_pose: (nees_n > 0).then(|| nees / nees_n as f64),
    }
}

/// See [`ErrorStats::converged_s`].
fn converged_time(truth: &[TruthState], est: &[Estimate]) -> Option<f64> {
    let window = ((CONVERGED_WINDOW_S / SIM_DT).round() as usize).max(1);
    let sq: Vec<(f64, f64)> = truth
        .iter()
        .zip(est)
        .map(|(tr, e)| {
            let dp = (tr.x - e.x).hypot(tr.y - e.y);
            (dp * dp, wrap_angle(tr.theta - e.theta).powi(2))
        })
        .collect();
    let (mut sp, mut sh) = (0.0, 0.0);
    let mut converged: Option<f64> = None;
    for (k, &(p, h)) in sq.iter().enumerate() {
        sp += p;
        sh += h;
        if k >= window {
            sp -= sq[k - window].0;
            sh -= sq[k - window].1;
        }
        let n = (k + 1).min(window) as f64;
        let ok = k + 1 >= window
            && (sp.max(0.0) / n).sqrt() < CONVERGED_M
            && (sh.max(0.0) / n).sqrt() < CONVERGED_RAD;
        if ok {
            converged.get_or_insert(truth[k].t);
        } else {
            converged = None;
        }
    }
    converged
}

/// `eᵀ P⁻¹ e` of the pose error `e = (x, y, θ)` with the estimate's 3×3 block.
fn pose_nees(tr: &TruthState, e: &Estimate) -> Option<f64> {
    if e.covariance.len() != 49 {
        return None;
    }
    let c = |i: usize, j: usize| e.covariance[i * 7 + j];
    let pm = Matrix3::from_fn(c);
    let err = Vector3::new(tr.x - e.x, tr.y - e.y, wrap_angle(tr.theta - e.theta));
    let chol = pm.cholesky()?;
    Some(err.dot(&chol.solve(&err)))
}

/// See [`ErrorStats::slip_changes`] and [`ErrorStats::slip_follow_s`].
fn slip_following(truth: &[TruthState], est: &[Estimate]) -> (usize, Option<f64>) {
    let lag = (SLIP_CHANGE_WINDOW_S / SIM_DT).round() as usize;
    let mut starts = Vec::new();
    let mut k = lag;
    while k < truth.len() {
        if truth[k].t >= RMSE_SKIP_S
            && (truth[k].slip_ratio - truth[k - lag].slip_ratio).abs() > SLIP_FOLLOW
        {
            starts.push(k - lag);
            k += 2 * lag;
        } else {
            k += 1;
        }
    }
    let mut worst: Option<f64> = Some(0.0);
    for (i, &k0) in starts.iter().enumerate() {
        let t0 = truth[k0].t;
        let end = starts.get(i + 1).map_or(t0 + SLIP_SCORE_WINDOW_S, |&k1| {
            truth[k1].t.min(t0 + SLIP_SCORE_WINDOW_S)
        });
        let mut since: Option<f64> = None;
        for (tr, e) in truth[k0..].iter().zip(&est[k0..]) {
            if tr.t > end {
                break;
            }
            if (tr.slip_ratio - e.slip_ratio).abs() < SLIP_FOLLOW {
                since.get_or_insert(tr.t);
            } else {
                since = None;
            }
        }
        worst = match (worst, since) {
            (Some(w), Some(t)) => Some(w.max(t - t0)),
            _ => None,
        };
    }
    (starts.len(), if starts.is_empty() { None } else { worst })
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
pub fn offset_start(truth: &State) -> State {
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
    let mut out = match case.name {
        "slip-model" => vec![
            ekf("ekf-inertial", ObserverConfig::inertial()),
            ekf("ekf-adaptive", ekf_config(s, SlipEstimation::Adaptive)),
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
            ekf("ekf-inertial", ObserverConfig::inertial()),
            ekf("ekf-adaptive", ekf_config(s, SlipEstimation::Adaptive)),
            ekf("ekf-slip-model", ekf_config(s, SlipEstimation::Model)),
            ekf("ekf-no-slip", ekf_config(s, SlipEstimation::Off)),
            lin("luenberger-k3".into(), luenberger_config(s, 3.0)),
        ],
    };
    out.extend(baselines());
    out
}

/// The two no-filter baselines.
fn baselines() -> [Contender; 2] {
    [
        Contender {
            label: REANCHORED.into(),
            observer: AnyObserver::Reanchored(Box::new(ReanchoredOdometry::new(
                RobotGeometry::default(),
            ))),
        },
        Contender {
            label: HOLD_FIX.into(),
            observer: AnyObserver::HoldFix(HoldLastFix::new()),
        },
    ]
}

/// Label of the re-anchored odometry baseline.
const REANCHORED: &str = "odometry-reanchored";
/// Label of the hold-last-fix baseline.
const HOLD_FIX: &str = "hold-last-fix";

/// The robot a case runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotKind {
    /// [`SimRobot`] with the case's slip propagation model.
    Kinematic,
    /// [`DynamicRobot`] on [`Floor::patchy`].
    Dynamic,
}

impl RobotKind {
    /// Both, in table order.
    pub const BOTH: [RobotKind; 2] = [RobotKind::Kinematic, RobotKind::Dynamic];

    /// The row label.
    pub fn name(self) -> &'static str {
        match self {
            Self::Kinematic => "kinematic",
            Self::Dynamic => "dynamic",
        }
    }

    /// The robot at `start`, sensors seeded by `seed` (default sensors).
    pub fn build(self, surface: SlipModel, start: State, seed: u64) -> Box<dyn Plant> {
        self.build_with(surface, start, seed, SensorParams::default())
    }

    /// The robot at `start` with `sensors`, seeded by `seed`.
    pub fn build_with(
        self,
        surface: SlipModel,
        start: State,
        seed: u64,
        sensors: SensorParams,
    ) -> Box<dyn Plant> {
        match self {
            Self::Kinematic => Box::new(SimRobot::new(
                SimParams {
                    slip: surface,
                    sensors,
                    ..SimParams::default()
                },
                start,
                seed,
            )),
            Self::Dynamic => Box::new(DynamicRobot::new(
                DynamicParams {
                    floor: Floor::patchy(),
                    sensors,
                    ..DynamicParams::default()
                },
                start,
                seed,
            )),
        }
    }
}

fn gain_contenders(surface: SlipModel, start: &State) -> Vec<Contender> {
    let mut out = vec![Contender {
        label: "ekf-adaptive".into(),
        observer: AnyObserver::Ekf(Box::new(VehicleObserver::with_initial(
            ekf_config(surface, SlipEstimation::Adaptive),
            start,
            0.0,
        ))),
    }];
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
    out.extend(baselines());
    out
}

const SEED: u64 = 6;

/// The columns of the study table.
pub const COLUMNS: [&str; 15] = [
    "case",
    "robot",
    "observer",
    "rmse_position",
    "reanchored_position",
    "hold_fix_position",
    "vs_reanchored",
    "vs_hold_fix",
    "rmse_heading",
    "rmse_slip_ratio",
    "rmse_slip_angle",
    "converged_s",
    "slip_follow_s",
    "nees_pose",
    "nis_pose",
];

/// One scored contender of a case × robot run.
#[derive(Debug, Clone)]
pub struct Scored {
    pub label: String,
    pub stats: ErrorStats,
    /// Mean NIS of the accepted camera fixes (EKF only).
    pub nis_pose: Option<f64>,
}

fn row(
    case: &str,
    robot: RobotKind,
    s: &Scored,
    reanchored: f64,
    hold_fix: f64,
) -> serde_json::Value {
    let st = &s.stats;
    json!({
        "case": case,
        "robot": robot.name(),
        "observer": s.label,
        "rmse_position": st.rmse_position,
        "reanchored_position": reanchored,
        "hold_fix_position": hold_fix,
        "vs_reanchored": st.rmse_position / reanchored.max(1e-12),
        "vs_hold_fix": st.rmse_position / hold_fix.max(1e-12),
        "rmse_heading": st.rmse_heading,
        "rmse_slip_ratio": st.rmse_slip_ratio,
        "rmse_slip_angle": st.rmse_slip_angle,
        "converged_s": st.converged_s,
        "slip_follow_s": st.slip_follow_s,
        "nees_pose": st.nees_pose,
        "nis_pose": s.nis_pose,
    })
}

/// Runs `contenders` on `robot` with `command` for `duration` seconds; the scores and
/// the run (for plots).
fn score(
    robot: &mut dyn Plant,
    duration: f64,
    command: &dyn Fn(f64) -> (f64, f64),
    contenders: Vec<Contender>,
) -> (Vec<Scored>, Run) {
    let labels: Vec<String> = contenders.iter().map(|c| c.label.clone()).collect();
    let mut observers: Vec<AnyObserver> = contenders.into_iter().map(|c| c.observer).collect();
    let run = run_open_loop(robot, duration, command, &mut observers);
    let scored = labels
        .into_iter()
        .zip(&run.estimates)
        .zip(&observers)
        .map(|((label, est), o)| Scored {
            label,
            stats: error_stats(&run.truth, est),
            nis_pose: o.mean_nis(),
        })
        .collect();
    (scored, run)
}

/// The scores of one case on one robot (the study's rows for it), with the run.
pub fn score_case(name: &str, robot: RobotKind) -> Option<(Vec<Scored>, Run)> {
    let start_truth = State::default();
    let start = offset_start(&start_truth);
    if name == "gains" {
        let surface = SlipModel::slippery();
        let mut plant = robot.build(surface, start_truth, SEED);
        return Some(score(
            plant.as_mut(),
            16.0,
            &s_curve_cmd,
            gain_contenders(surface, &start),
        ));
    }
    let case = cases().into_iter().find(|c| c.name == name)?;
    let mut plant = robot.build(case.surface, start_truth, SEED);
    Some(score(
        plant.as_mut(),
        case.duration,
        &case.command,
        contenders_for(&case, &start),
    ))
}

/// One variant of the diagnosis: what the sensors deliver and how the filter is set up.
#[derive(Debug, Clone)]
pub struct Variant {
    /// Row label.
    pub name: &'static str,
    /// The robot's sensors.
    pub sensors: SensorParams,
    /// The filter's configuration.
    pub config: ObserverConfig,
    /// Whether the IMU readings are withheld from the filter.
    pub without_imu: bool,
}

/// The filter's, re-anchored odometry's and hold-last-fix's scores for `case` on
/// `robot` under `variant`, the sensors seeded by `seed` (`None` for an unknown case).
pub fn score_variant(
    case: &str,
    robot: RobotKind,
    variant: &Variant,
    seed: u64,
) -> Option<[ErrorStats; 3]> {
    let case = cases().into_iter().find(|c| c.name == case)?;
    Some(score_variant_on(
        robot,
        case.surface,
        State::default(),
        case.duration,
        &case.command,
        variant,
        seed,
    ))
}

/// [`score_variant`] on any drive: `robot` (kinematic: with `surface`) started at
/// `start`, driven by `command(t)` for `duration` seconds; the filter starts at
/// [`offset_start`] of it.
pub fn score_variant_on(
    robot: RobotKind,
    surface: SlipModel,
    start: State,
    duration: f64,
    command: &dyn Fn(f64) -> (f64, f64),
    variant: &Variant,
    seed: u64,
) -> [ErrorStats; 3] {
    let mut plant = robot.build_with(surface, start, seed, variant.sensors);
    let [reanchored, hold] = baselines();
    let mut observers = vec![
        AnyObserver::Ekf(Box::new(VehicleObserver::with_initial(
            variant.config,
            &offset_start(&start),
            0.0,
        ))),
        reanchored.observer,
        hold.observer,
    ];
    let without_imu = variant.without_imu;
    let strip = move |mut o: Observation| {
        if without_imu {
            o.imu = None;
        }
        o
    };
    let run = run_open_loop_with(plant.as_mut(), duration, command, &mut observers, &strip);
    let s = |i: usize| error_stats(&run.truth, &run.estimates[i]);
    [s(0), s(1), s(2)]
}

/// The truth and the sensor frames of `case` driven open loop on `robot` with
/// `sensors` seeded by `seed`, one per [`SIM_DT`] step (`None` for an unknown case): the
/// raw material for feeding the same observations through other paths (the service).
pub fn case_frames(
    case: &str,
    robot: RobotKind,
    sensors: SensorParams,
    seed: u64,
) -> Option<(Vec<TruthState>, Vec<SensorFrame>)> {
    let case = cases().into_iter().find(|c| c.name == case)?;
    let mut plant = robot.build_with(case.surface, State::default(), seed, sensors);
    let steps = (case.duration / SIM_DT).round() as usize;
    let (mut truth, mut frames) = (Vec::with_capacity(steps), Vec::with_capacity(steps));
    for _ in 0..steps {
        let (v, w) = (case.command)(plant.time());
        frames.push(plant.step(v, w, SIM_DT));
        truth.push(plant.truth());
    }
    Some((truth, frames))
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
        "Chapter 6: observers on two simulated robots side by side (kinematic = the slip model the filter predicts with; dynamic = rigid body, motors, tyre forces, friction patches and ramps), noisy sensors, camera 10 Hz with 50 ms latency and 5% dropouts",
        &COLUMNS,
    );
    let mut plots = Vec::new();
    let mut sign_note = String::new();
    let (mut summary, mut summary_inertial) = (Vec::new(), Vec::new());
    let names = cases().map(|c| c.name);
    for name in names.iter().copied().chain(std::iter::once("gains")) {
        for robot in RobotKind::BOTH {
            let Some((scored, run)) = score_case(name, robot) else {
                continue;
            };
            let baseline = |label: &str| {
                scored
                    .iter()
                    .find(|s| s.label == label)
                    .map_or(f64::NAN, |s| s.stats.rmse_position)
            };
            let (reanchored, hold_fix) = (baseline(REANCHORED), baseline(HOLD_FIX));
            for s in &scored {
                table.push(row(name, robot, s, reanchored, hold_fix));
            }
            for (label, lines) in [
                ("ekf-inertial", &mut summary_inertial),
                ("ekf-adaptive", &mut summary),
            ] {
                if let Some(a) = scored.iter().find(|s| s.label == label) {
                    let st = &a.stats;
                    lines.push(format!(
                        "{name}/{}: {:.1} mm = {:.2}× re-anchored odometry ({:.1} mm), heading {:.4} rad, slip followed within {SLIP_FOLLOW} after {} of {} abrupt changes",
                        robot.name(),
                        1e3 * st.rmse_position,
                        st.rmse_position / reanchored,
                        1e3 * reanchored,
                        st.rmse_heading,
                        st.slip_follow_s.map_or("— (not every change followed)".to_string(), |t| format!("{t:.2} s at worst")),
                        st.slip_changes,
                    ));
                }
            }
            if name == "turning" && robot == RobotKind::Kinematic {
                sign_note = turning_note(&run);
            }
            let labels: Vec<String> = scored.iter().map(|s| s.label.clone()).collect();
            plots_for(
                &format!("{name}-{}", robot.name()),
                &labels,
                &run,
                &mut plots,
            );
        }
    }
    let start_offset = {
        let o = offset_start(&State::default());
        (o.x.hypot(o.y), o.theta)
    };
    let poles = ObserverPoles::default();
    table.notes = vec![
        format!("RMSE after t = {RMSE_SKIP_S} s; reanchored_position, hold_fix_position: the two baselines' rmse_position in the same run, vs_reanchored, vs_hold_fix: rmse_position / those; converged_s: first time after which the RMS position error over the trailing {CONVERGED_WINDOW_S} s stays below {CONVERGED_M} m and the RMS heading error below {CONVERGED_RAD} rad to the end (— never); slip_follow_s: worst time, over the abrupt changes of the true slip ratio (> {SLIP_FOLLOW} within {SLIP_CHANGE_WINDOW_S} s), until the slip-ratio error stays within {SLIP_FOLLOW} for {SLIP_SCORE_WINDOW_S} s or to the next change (— some change never followed, or none); nees_pose: mean (x, y, θ) NEES (3 = consistent); nis_pose: mean camera-fix NIS (3 = consistent). Every observer starts {:.2} m / {:.2} rad off.", start_offset.0, start_offset.1),
        "ekf-inertial: inertial navigation (ObserverConfig::inertial): the ground velocity integrated from the accelerometer (biases estimated), the heading from the gyro, the wheels reading u/(1 − s) and r/(1 − e) with the slip ratio s and the yaw slip e random walks, zero-velocity updates at a standstill; no slip model.".into(),
        "ekf-adaptive: EKF on [x,y,θ,v,ω,s,β,a,b_g,e,ṡ,k_s,k_β] (the slip-rate state ṡ and the traction and cornering compliances k_s, k_β off, their defaults) with s, β and the yaw rate's own slip e (θ̇ = ω(1 − e)) as random walks, their process noise scaled by the camera innovations (innovation-based adaptation), gates on every sensor; ekf-slip-model: the slip propagation model (kinematic robot's own surface parameters); -dry-params: same filter with the dry-floor slip parameters; random-walk-slip: s, β without the propagation model, fixed noise; no-slip: plain unicycle EKF; -inflated-q: no-slip with 100× position/heading process noise.".into(),
        "odometry-reanchored: the camera fix at its capture time, then wheel odometry (no filter, no slip model); hold-last-fix: the last fix as it is.".into(),
        format!("luenberger-kK: observer poles s_i = −K·ω_c(1 + {} i), ω_c = {} rad/s (the controller's), z_i = e^{{s_i T}}, T = {} s; encoders as inputs, camera as output, no IMU.", poles.spread, poles.base_rate, LuenbergerConfig::default().period_s),
        "ekf-R×c: measurement noise levels scaled by c (smaller R = larger Kalman gain).".into(),
        format!("ekf-inertial: {}.", summary_inertial.join("; ")),
        format!("ekf-adaptive: {}.", summary.join("; ")),
        sign_note,
    ];
    Ok(StudyOutput {
        tables: vec![table],
        plots,
    })
}

/// The turning case's note on the true slip angle's sign change (kinematic robot).
fn turning_note(run: &Run) -> String {
    let surface = SlipModel::slippery();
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
    format!(
        "turning (kinematic): true slip angle ranges over [{min:.3}, {max:.3}] rad — positive (understeer side) at low lateral acceleration, negative (oversteer) beyond a_os = {:.2} m/s²; it first turns negative {crossing}",
        surface.oversteer_lateral_accel
    )
}
