//! Observers (chapter 6): EKF on the slip-augmented state, Luenberger observer, the
//! observer-update API (validation, late fixes, gate, observability).

use pursuit::estimate::{
    LuenbergerConfig, LuenbergerObserver, NoiseConfig, ObserverConfig, SlipEstimation, SlipModel,
    VehicleObserver,
};
use pursuit::model::{wrap_angle, State};
use pursuit::sim::{SensorParams, SimParams, SimRobot, TruthState};
use pursuit::study::observer::error_stats;
use pursuit::wire::{Estimate, Imu, Observation, PoseFix, Wheels};

const DT: f64 = 0.01;

fn manoeuvre(t: f64) -> (f64, f64) {
    let v = if t < 0.5 {
        0.0
    } else {
        (0.3 + 0.15 * t).min(0.9) - 0.3 * ((t - 6.0).max(0.0) / 2.0).min(1.0)
    };
    (v, 1.2 * (std::f64::consts::TAU * t / 5.0).sin())
}

fn offset(s: &State) -> State {
    State {
        x: s.x + 0.2,
        y: s.y - 0.15,
        theta: s.theta + 0.15,
        ..*s
    }
}

/// Runs the robot with `command`, feeding every observer; returns truth and estimates.
fn run(
    robot: &mut SimRobot,
    secs: f64,
    command: impl Fn(f64) -> (f64, f64),
    ekfs: &mut [VehicleObserver],
) -> (Vec<TruthState>, Vec<Vec<Estimate>>) {
    let mut truth = Vec::new();
    let mut est = vec![Vec::new(); ekfs.len()];
    for _ in 0..(secs / DT).round() as usize {
        let (v, w) = command(robot.time());
        let obs = robot.step(v, w, DT).to_observation();
        for (o, e) in ekfs.iter_mut().zip(est.iter_mut()) {
            e.push(o.update(&obs).expect("simulated observations are valid"));
        }
        truth.push(robot.truth());
    }
    (truth, est)
}

#[test]
fn ekf_on_noise_free_data_recovers_the_truth() {
    let surface = SlipModel::slippery();
    let params = SimParams {
        slip: surface,
        sensors: SensorParams::ideal(),
        ..SimParams::default()
    };
    let mut robot = SimRobot::new(params, State::default(), 1);
    let config = ObserverConfig {
        slip: surface,
        noise: NoiseConfig::default().scaled(0.05),
        ..ObserverConfig::default()
    };
    let mut ekf = [VehicleObserver::with_initial(
        config,
        &offset(&State::default()),
        0.0,
    )];
    let (truth, est) = run(&mut robot, 12.0, manoeuvre, &mut ekf);
    let tail = truth.len() - 200;
    for (t, e) in truth[tail..].iter().zip(&est[0][tail..]) {
        assert!(
            (t.x - e.x).hypot(t.y - e.y) < 5e-3,
            "position at {}: {t:?} {e:?}",
            t.t
        );
        assert!(
            wrap_angle(t.theta - e.theta).abs() < 5e-3,
            "heading at {}",
            t.t
        );
        assert!((t.v - e.v).abs() < 0.01 && (t.omega - e.omega).abs() < 0.02);
        assert!(
            (t.slip_ratio - e.slip_ratio).abs() < 0.01,
            "slip ratio at {}: {} vs {}",
            t.t,
            t.slip_ratio,
            e.slip_ratio
        );
        assert!(
            (t.slip_angle - e.slip_angle).abs() < 0.01,
            "slip angle at {}: {} vs {}",
            t.t,
            t.slip_angle,
            e.slip_angle
        );
    }
}

#[test]
fn slip_model_lowers_the_rmse_on_a_slipping_run() {
    let surface = SlipModel::slippery();
    let params = SimParams {
        slip: surface,
        ..SimParams::default()
    };
    let mut robot = SimRobot::new(params, State::default(), 2);
    let cfg = |mode| ObserverConfig {
        slip: surface,
        slip_estimation: mode,
        ..ObserverConfig::default()
    };
    let start = offset(&State::default());
    let mut ekfs = [
        VehicleObserver::with_initial(cfg(SlipEstimation::Model), &start, 0.0),
        VehicleObserver::with_initial(cfg(SlipEstimation::Off), &start, 0.0),
    ];
    let (truth, est) = run(&mut robot, 10.0, manoeuvre, &mut ekfs);
    let with = error_stats(&truth, &est[0]);
    let without = error_stats(&truth, &est[1]);
    assert!(
        with.rmse_position < without.rmse_position,
        "{with:?} vs {without:?}"
    );
    assert!(with.rmse_slip_ratio < without.rmse_slip_ratio);
    assert!(with.rmse_slip_angle < without.rmse_slip_angle);
    assert!(with.converged_s.is_some());
}

#[test]
fn luenberger_error_decays_at_the_placed_rate() {
    let params = SimParams {
        slip: SlipModel::slippery(),
        sensors: SensorParams::ideal(),
        ..SimParams::default()
    };
    let start = State {
        v: 0.5,
        ..State::default()
    };
    let mut robot = SimRobot::new(params, start, 3);
    let config = LuenbergerConfig {
        slip: params.slip,
        ..LuenbergerConfig::default()
    };
    let mut obs = LuenbergerObserver::new(config, &offset(&start), 0.0);
    let z = obs.discrete_poles();
    let zmax = z.iter().copied().fold(0.0, f64::max);
    let mut norms = Vec::new();
    for _ in 0..300 {
        let frame = robot.step(0.5, 0.0, DT);
        let e = obs.update(&frame.to_observation()).unwrap();
        if frame.pose.is_some() {
            let t = robot.truth();
            let err = [
                t.x - e.x,
                t.y - e.y,
                wrap_angle(t.theta - e.theta),
                t.slip_ratio - e.slip_ratio,
                t.slip_angle - e.slip_angle,
            ];
            norms.push(err.iter().map(|v| v * v).sum::<f64>().sqrt());
        }
    }
    // per-fix contraction over fixes 4..12 (after the fast modes, before round-off)
    let rate = (norms[12] / norms[4]).powf(1.0 / 8.0);
    assert!(
        (rate - zmax).abs() < 0.15 * zmax,
        "measured {rate}, placed {zmax}; norms {norms:?}"
    );
    assert!(norms[20] < 1e-3 * norms[0]);
}

fn moving_observer() -> (VehicleObserver, f64) {
    let mut robot = SimRobot::new(SimParams::default(), State::default(), 4);
    let mut o = VehicleObserver::new(ObserverConfig::default());
    for _ in 0..200 {
        let f = robot.step(0.5, 0.3, DT);
        o.update(&f.to_observation()).unwrap();
    }
    (o, robot.time())
}

#[test]
fn invalid_observations_are_rejected_with_the_field_named_and_change_nothing() {
    let (mut o, t) = moving_observer();
    assert!(o.is_localised());
    let before = (o.estimate(), o.diagnostics());
    let base = Observation {
        t: t + 0.01,
        ..Observation::default()
    };
    let cases: Vec<(Observation, &str)> = vec![
        (
            Observation {
                wheels: Some(Wheels {
                    left: f64::NAN,
                    right: 0.0,
                }),
                ..base.clone()
            },
            "wheels.left",
        ),
        (
            Observation {
                imu: Some(Imu {
                    ax: 0.0,
                    ay: 0.0,
                    wz: f64::INFINITY,
                }),
                ..base.clone()
            },
            "imu.wz",
        ),
        (
            Observation {
                imu: Some(Imu {
                    ax: 1e6,
                    ay: 0.0,
                    wz: 0.0,
                }),
                ..base.clone()
            },
            "imu.ax",
        ),
        (
            Observation {
                pose: Some(PoseFix {
                    x: 1e12,
                    y: 0.0,
                    theta: 0.0,
                    t: None,
                }),
                ..base.clone()
            },
            "pose.x",
        ),
        (
            Observation {
                pose: Some(PoseFix {
                    x: 0.0,
                    y: 0.0,
                    theta: 0.0,
                    t: Some(t + 1.0),
                }),
                ..base.clone()
            },
            "pose.t",
        ),
        (
            Observation {
                t: f64::NAN,
                ..base.clone()
            },
            "t",
        ),
        (
            Observation {
                t: t - 0.5,
                wheels: Some(Wheels {
                    left: 1.0,
                    right: 1.0,
                }),
                ..base.clone()
            },
            "t",
        ),
    ];
    for (obs, field) in cases {
        let e = o.update(&obs).unwrap_err();
        assert_eq!(e.field, field, "{e}");
        assert_eq!(
            (o.estimate(), o.diagnostics()),
            before,
            "changed by {field}"
        );
    }
    // the Luenberger observer validates the same way
    let mut lin = LuenbergerObserver::new(LuenbergerConfig::default(), &State::default(), 0.0);
    let bad = Observation {
        t: 0.1,
        wheels: Some(Wheels {
            left: 0.0,
            right: f64::NAN,
        }),
        ..Observation::default()
    };
    let before = lin.estimate();
    assert_eq!(lin.update(&bad).unwrap_err().field, "wheels.right");
    assert_eq!(lin.estimate(), before);
}

#[test]
fn without_camera_fixes_the_position_covariance_grows() {
    let mut robot = SimRobot::new(SimParams::default(), State::default(), 5);
    let mut o = VehicleObserver::with_initial(ObserverConfig::default(), &State::default(), 0.0);
    for _ in 0..200 {
        o.update(&robot.step(0.5, 0.4, DT).to_observation())
            .unwrap();
    }
    let mut stds = vec![o.diagnostics().position_std];
    for k in 0..500 {
        let mut obs = robot.step(0.5, 0.4, DT).to_observation();
        obs.pose = None;
        let e = o.update(&obs).unwrap();
        if k % 100 == 99 {
            assert_eq!(e.covariance.len(), 49);
            stds.push((e.covariance[0] + e.covariance[8]).sqrt());
        }
    }
    for w in stds.windows(2) {
        assert!(
            w[1] > w[0],
            "position std must grow without fixes: {stds:?}"
        );
    }
    assert!(stds[5] > 2.0 * stds[0], "{stds:?}");
    let d = o.diagnostics();
    assert!(d.since_last_fix_s.unwrap() > 4.9);
}

#[test]
fn late_fix_equals_in_order_fix() {
    // the same measurements; the camera fix once delivered at its capture time, once
    // 60 ms late (after six later motion readings): re-filtering gives the same answer
    // (`inertial` too: its IMU input is replayed as it was held)
    for config in [ObserverConfig::default(), ObserverConfig::inertial()] {
        late_fix_equals_in_order_fix_with(config);
    }
}

fn late_fix_equals_in_order_fix_with(config: ObserverConfig) {
    let mut params = SimParams::default();
    params.sensors.camera.latency_s = 0.0;
    let mut robot = SimRobot::new(params, State::default(), 6);
    let mut in_order = VehicleObserver::with_initial(config, &State::default(), 0.0);
    let mut late = in_order.clone();
    let mut pending: Vec<Observation> = Vec::new();
    for _ in 0..300 {
        let frame = robot.step(0.6, 0.5, DT).to_observation();
        let mut motion = frame.clone();
        motion.pose = None;
        motion.t += 0.005; // motion data between capture instants: a strict time order
        if let Some(p) = frame.pose {
            let fix = |t| Observation {
                t,
                pose: Some(p),
                ..Observation::default()
            };
            in_order.update(&fix(frame.t)).unwrap();
            pending.push(fix(frame.t + 0.06));
        }
        in_order.update(&motion).unwrap();
        late.update(&motion).unwrap();
        pending.retain(|p| {
            if p.t <= motion.t {
                late.update(p).unwrap();
                false
            } else {
                true
            }
        });
    }
    let now = in_order.estimate().unwrap().t;
    for p in &pending {
        // still in flight: deliver now (a pose-only observation at a later `t` would
        // also advance the estimate to that `t`)
        late.update(&Observation {
            t: now,
            ..p.clone()
        })
        .unwrap();
    }
    let (a, b) = (in_order.estimate().unwrap(), late.estimate().unwrap());
    assert!(late.diagnostics().fixes_late > 10);
    assert_eq!(in_order.diagnostics().fixes_late, 0);
    assert!(
        (a.x - b.x).abs() < 1e-9 && (a.y - b.y).abs() < 1e-9,
        "{a:?} vs {b:?}"
    );
    assert!((a.theta - b.theta).abs() < 1e-9);
    assert!((a.slip_ratio - b.slip_ratio).abs() < 1e-9);
    for (ca, cb) in a.covariance.iter().zip(&b.covariance) {
        assert!((ca - cb).abs() < 1e-9);
    }
}

#[test]
fn turning_slip_angle_changes_sign_and_the_ekf_follows() {
    let surface = SlipModel::slippery();
    let params = SimParams {
        slip: surface,
        ..SimParams::default()
    };
    let mut robot = SimRobot::new(params, State::default(), 7);
    let cfg = ObserverConfig {
        slip: surface,
        ..ObserverConfig::default()
    };
    let mut ekf = [VehicleObserver::with_initial(cfg, &State::default(), 0.0)];
    // constant radius 0.6 m, speed ramped 0.2 → 1.0 m/s: lateral acceleration crosses a_os
    let (truth, est) = run(
        &mut robot,
        8.0,
        |t| {
            let v = (0.2 + 0.1 * t).min(1.0);
            (v, v / 0.6)
        },
        &mut ekf,
    );
    let early = truth.iter().zip(&est[0]).find(|(t, _)| t.t > 2.5).unwrap();
    let late = truth.last().unwrap();
    let late_est = est[0].last().unwrap();
    assert!(
        early.0.slip_angle > 0.01 && early.1.slip_angle > 0.005,
        "{:?}",
        early.0
    );
    assert!(
        late.slip_angle < -0.03 && late_est.slip_angle < -0.02,
        "{late:?} {late_est:?}"
    );
    assert!((late.slip_angle - late_est.slip_angle).abs() < 0.02);
}

#[test]
fn outlier_fix_is_gated() {
    let (mut o, t) = moving_observer();
    let before = o.estimate().unwrap();
    let accepted = o.diagnostics().fixes_accepted;
    let e = o
        .update(&Observation {
            t,
            pose: Some(PoseFix {
                x: before.x + 1.0,
                y: before.y,
                theta: before.theta,
                t: None,
            }),
            ..Observation::default()
        })
        .unwrap();
    assert!((e.x - before.x).abs() < 0.05, "{e:?}");
    let d = o.diagnostics();
    assert_eq!(d.fixes_accepted, accepted);
    assert!(d.fixes_gated >= 1 && d.last_pose_nis.unwrap() > 16.0);
}

#[test]
fn estimate_carries_the_contract_fields() {
    let (o, _) = moving_observer();
    let e = o.estimate().unwrap();
    assert_eq!(e.covariance.len(), 49);
    for i in 0..7 {
        assert!(e.covariance[i * 7 + i] >= 0.0);
        for j in 0..7 {
            assert!((e.covariance[i * 7 + j] - e.covariance[j * 7 + i]).abs() < 1e-12);
        }
    }
    let j = serde_json::to_value(&e).unwrap();
    for k in [
        "t",
        "x",
        "y",
        "theta",
        "v",
        "omega",
        "slip_ratio",
        "slip_angle",
        "covariance",
    ] {
        assert!(j.get(k).is_some(), "{k}");
    }
    let p = o.predict(e.t + 0.5).unwrap();
    assert!(p.t > e.t && p.covariance[0] > e.covariance[0]);
    assert_eq!(o.estimate().unwrap(), e, "predict does not mutate");
}

mod fuzz {
    use super::*;
    use proptest::prelude::*;

    fn value() -> impl Strategy<Value = f64> {
        prop_oneof![
            8 => -5.0..5.0f64,
            1 => -1e4..1e4f64,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
        ]
    }

    /// `(dt, wheels, imu, pose with capture lag)`.
    type RawObservation = (
        f64,
        Option<(f64, f64)>,
        Option<(f64, f64, f64)>,
        Option<(f64, f64, f64, Option<f64>)>,
    );

    fn observation() -> impl Strategy<Value = RawObservation> {
        (
            prop_oneof![8 => 0.0..0.2f64, 1 => -0.5..0.0f64, 1 => 0.0..100.0f64],
            proptest::option::of((value(), value())),
            proptest::option::of((value(), value(), value())),
            proptest::option::of((
                value(),
                value(),
                value(),
                proptest::option::of(-0.3..0.05f64),
            )),
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn never_panics_and_estimates_stay_finite(seq in proptest::collection::vec(observation(), 1..40)) {
            let mut ekf = VehicleObserver::new(ObserverConfig::default());
            let mut lin = LuenbergerObserver::new(LuenbergerConfig::default(), &State::default(), 0.0);
            let mut t = 0.0;
            for (dt, wheels, imu, pose) in seq {
                t += dt;
                let obs = Observation {
                    t,
                    wheels: wheels.map(|(left, right)| Wheels { left, right }),
                    imu: imu.map(|(ax, ay, wz)| Imu { ax, ay, wz }),
                    pose: pose.map(|(x, y, theta, lag)| PoseFix { x, y, theta, t: lag.map(|l| t - l) }),
                    ..Observation::default()
                };
                let before = ekf.estimate();
                match ekf.update(&obs) {
                    Ok(e) => {
                        prop_assert!([e.t, e.x, e.y, e.theta, e.v, e.omega, e.slip_ratio, e.slip_angle].iter().all(|v| v.is_finite()));
                        prop_assert!(e.covariance.iter().all(|v| v.is_finite()));
                    }
                    Err(_) => prop_assert_eq!(ekf.estimate(), before),
                }
                if let Ok(e) = lin.update(&obs) {
                    prop_assert!([e.x, e.y, e.theta, e.slip_ratio, e.slip_angle].iter().all(|v| v.is_finite()));
                }
            }
        }
    }
}

/// Per-fix contraction of the Luenberger error norm `[x, y, θ, s, β]` while `command`
/// drives the robot from `start` (given the estimate), the placed `z_max`, the error
/// norms and the true positions at the fixes.
fn luenberger_contraction(
    start: State,
    mut command: impl FnMut(f64, &State) -> (f64, f64),
) -> (f64, f64, Vec<f64>, Vec<(f64, f64)>) {
    let params = SimParams {
        slip: SlipModel::slippery(),
        sensors: SensorParams::ideal(),
        ..SimParams::default()
    };
    let mut robot = SimRobot::new(params, start, 3);
    let config = LuenbergerConfig {
        slip: params.slip,
        ..LuenbergerConfig::default()
    };
    let mut obs = LuenbergerObserver::new(config, &offset(&start), 0.0);
    let zmax = obs.discrete_poles().iter().copied().fold(0.0, f64::max);
    let mut est = obs.estimate();
    let mut norms = Vec::new();
    let mut path = Vec::new();
    for _ in 0..300 {
        let seen = State {
            x: est.x,
            y: est.y,
            theta: est.theta,
            v: est.v,
            omega: est.omega,
        };
        let (v, w) = command(robot.time(), &seen);
        let frame = robot.step(v, w, DT);
        est = obs.update(&frame.to_observation()).unwrap();
        if frame.pose.is_some() {
            let t = robot.truth();
            let err = [
                t.x - est.x,
                t.y - est.y,
                wrap_angle(t.theta - est.theta),
                t.slip_ratio - est.slip_ratio,
                t.slip_angle - est.slip_angle,
            ];
            norms.push(err.iter().map(|v| v * v).sum::<f64>().sqrt());
            path.push((t.x, t.y));
        }
    }
    let rate = (norms[12] / norms[4]).powf(1.0 / 8.0);
    (rate, zmax, norms, path)
}

#[test]
fn luenberger_convergence_is_independent_of_the_controller() {
    // the estimate drives a tracking controller; the robot starts 0.5 m and 0.3 rad off
    // the plan, so the two gains steer it along different paths while the observer
    // converges: its error must contract at the placed rate either way. (Much higher
    // gains change the wheel speeds faster than the 50 Hz encoder inputs, held between
    // readings, can follow: an input disturbance the IMU-less observer cannot see, which
    // bumps the error — see the Luenberger module docs.)
    use pursuit::control::{TrackingController, TrackingGains};
    use pursuit::study::tracking::{limits, offset_start, reference_plan};
    let plan = reference_plan();
    let start = State {
        v: 0.5,
        ..offset_start()
    };
    let mut rates = Vec::new();
    let mut paths = Vec::new();
    for gain in [0.5, 1.0] {
        let mut ctrl =
            TrackingController::new(TrackingGains::with_natural_frequency(gain), limits());
        let (rate, zmax, norms, path) =
            luenberger_contraction(start, |t, seen| ctrl.command(t, seen, &plan));
        paths.push(path);
        assert!(
            (rate - zmax).abs() < 0.15 * zmax,
            "gain {gain}: measured {rate}, placed {zmax}; norms {norms:?}"
        );
        assert!(norms[20] < 1e-3 * norms[0], "gain {gain}: {norms:?}");
        rates.push(rate);
    }
    assert!((rates[0] - rates[1]).abs() < 0.1 * rates[0], "{rates:?}");
    // the controllers did steer differently while the observers converged
    let apart = paths[0]
        .iter()
        .zip(&paths[1])
        .take(20)
        .map(|(a, b)| (a.0 - b.0).hypot(a.1 - b.1))
        .fold(0.0, f64::max);
    assert!(apart > 0.05, "paths only {apart} m apart");
}

#[test]
fn out_of_order_fixes_equal_in_order_fixes() {
    // two camera fixes delivered swapped (the newer first, then the older one, both
    // late): re-filtering from the history gives the in-order answer
    let mut params = SimParams::default();
    params.sensors.camera.latency_s = 0.0;
    params.sensors.camera.dropout_probability = 0.0;
    let mut robot = SimRobot::new(params, State::default(), 8);
    let mut in_order =
        VehicleObserver::with_initial(ObserverConfig::default(), &State::default(), 0.0);
    let mut swapped = in_order.clone();
    let mut held: Option<Observation> = None;
    let mut swaps = 0;
    for _ in 0..300 {
        let frame = robot.step(0.6, 0.5, DT).to_observation();
        let mut motion = frame.clone();
        motion.pose = None;
        motion.t += 0.005;
        if let Some(p) = frame.pose {
            let fix = Observation {
                t: frame.t,
                pose: Some(p),
                ..Observation::default()
            };
            in_order.update(&fix).unwrap();
            match held.take() {
                // every other fix is held back and delivered after the next one
                None => held = Some(fix),
                Some(older) => {
                    swapped.update(&fix).unwrap();
                    swapped
                        .update(&Observation {
                            t: frame.t,
                            ..older
                        })
                        .unwrap();
                    swaps += 1;
                }
            }
        }
        in_order.update(&motion).unwrap();
        swapped.update(&motion).unwrap();
    }
    if let Some(older) = held {
        let now = swapped.estimate().unwrap().t;
        swapped.update(&Observation { t: now, ..older }).unwrap();
    }
    let (a, b) = (in_order.estimate().unwrap(), swapped.estimate().unwrap());
    assert!(swaps > 10 && swapped.diagnostics().fixes_late > 10);
    assert!(
        (a.x - b.x).abs() < 1e-9 && (a.y - b.y).abs() < 1e-9,
        "{a:?} vs {b:?}"
    );
    assert!((a.theta - b.theta).abs() < 1e-9);
    assert!((a.slip_angle - b.slip_angle).abs() < 1e-9);
    for (ca, cb) in a.covariance.iter().zip(&b.covariance) {
        assert!((ca - cb).abs() < 1e-9);
    }
}

#[test]
fn simulated_camera_outliers_are_gated_and_the_track_holds() {
    // one camera fix in ten is a marker misdetection 0.5 m off
    let mut params = SimParams {
        slip: SlipModel::slippery(),
        ..SimParams::default()
    };
    params.sensors.camera.outlier_probability = 0.1;
    let mut robot = SimRobot::new(params, State::default(), 9);
    let cfg = ObserverConfig {
        slip: params.slip,
        ..ObserverConfig::default()
    };
    let mut ekf = [VehicleObserver::with_initial(cfg, &State::default(), 0.0)];
    let (truth, est) = run(&mut robot, 10.0, manoeuvre, &mut ekf);
    let d = ekf[0].diagnostics();
    let total = d.fixes_accepted + d.fixes_gated;
    assert!(
        d.fixes_gated >= 3 && (d.fixes_gated as f64) < 0.25 * total as f64,
        "{d:?}"
    );
    assert_eq!(d.relocalisations, 0, "outliers never re-localise: {d:?}");
    let stats = error_stats(&truth, &est[0]);
    assert!(stats.rmse_position < 0.01, "{stats:?}");
    let worst = truth
        .iter()
        .zip(&est[0])
        .skip(100)
        .map(|(t, e)| (t.x - e.x).hypot(t.y - e.y))
        .fold(0.0, f64::max);
    assert!(worst < 0.05, "an outlier got through: {worst} m");
}

/// The scores of study case `case` on the dynamic robot, by contender label.
fn dynamic_case(case: &str) -> impl Fn(&str) -> pursuit::study::observer::ErrorStats {
    use pursuit::study::observer::{score_case, RobotKind};
    let (scored, _) = score_case(case, RobotKind::Dynamic).unwrap();
    move |label: &str| {
        scored
            .iter()
            .find(|s| s.label == label)
            .map(|s| s.stats)
            .unwrap()
    }
}

/// On the independent dynamic robot (patch at 3–5 m, ramp at 7–10 m) the adaptive EKF
/// beats wheel odometry re-anchored at each fix, holds the heading and follows the slip
/// after its abrupt changes; the slip-model EKF, scored on a robot it was not modelled
/// on, does not.
#[test]
fn adaptive_ekf_holds_on_the_dynamic_robot() {
    let get = dynamic_case("linear-velocity");
    let (adaptive, model) = (get("ekf-adaptive"), get("ekf-slip-model"));
    let (reanchored, hold) = (get("odometry-reanchored"), get("hold-last-fix"));
    assert!(
        adaptive.rmse_position < 0.75 * reanchored.rmse_position,
        "{adaptive:?} vs {reanchored:?}"
    );
    assert!(adaptive.rmse_position < 0.2 * hold.rmse_position);
    assert!(
        adaptive.rmse_position < 0.2 * model.rmse_position,
        "{model:?}"
    );
    assert!(adaptive.rmse_heading < 0.01, "{adaptive:?}");
    assert!(adaptive.slip_changes >= 2, "{adaptive:?}");
    assert!(
        adaptive.slip_follow_s.is_some_and(|t| t < 1.5),
        "{adaptive:?}"
    );
    assert!(adaptive.rmse_slip_ratio < 0.03, "{adaptive:?}");
    let nees = adaptive.nees_pose.unwrap();
    assert!(nees > 0.3 && nees < 10.0, "NEES {nees}");
}

/// The inertial EKF on the dynamic robot, every study case: below 0.65× re-anchored
/// odometry and below the adaptive EKF (measured 0.63 / 0.55 / 0.50 against 0.69 /
/// 0.69 / 0.65), heading within 0.01 rad, and the slip ratio followed within 0.03 less
/// than 1 s after each abrupt change (0.39 s on `linear-velocity`, where the adaptive EKF
/// took 1.02 s, and at once on `turning`, 2.28 s).
#[test]
fn inertial_ekf_holds_on_the_dynamic_robot() {
    for case in ["linear-velocity", "turning", "slip-model"] {
        let get = dynamic_case(case);
        let (inertial, adaptive) = (get("ekf-inertial"), get("ekf-adaptive"));
        let reanchored = get("odometry-reanchored");
        assert!(
            inertial.rmse_position < 0.65 * reanchored.rmse_position,
            "{case}: {inertial:?} vs {reanchored:?}"
        );
        assert!(
            inertial.rmse_position < adaptive.rmse_position,
            "{case}: {inertial:?} vs {adaptive:?}"
        );
        assert!(inertial.rmse_heading < 0.01, "{case}: {inertial:?}");
        assert!(inertial.rmse_slip_ratio < 0.03, "{case}: {inertial:?}");
        if inertial.slip_changes > 0 {
            assert!(
                inertial.slip_follow_s.is_some_and(|t| t < 1.0),
                "{case}: {inertial:?}"
            );
        }
        let nees = inertial.nees_pose.unwrap();
        assert!(nees > 0.3 && nees < 10.0, "{case}: NEES {nees}");
    }
}

/// A robot standing still with biased inertial sensors: the zero-velocity updates of
/// `inertial` (no wheel tick, no motion) learn the gyro bias and keep the integrated
/// accelerometer from dragging the pose (a 0.03 m/s² bias would move it 15 mm in 1 s).
#[test]
fn inertial_ekf_learns_its_biases_standing_still() {
    let start = State::default();
    let mut o = VehicleObserver::with_initial(ObserverConfig::inertial(), &start, 0.0);
    for k in 1..=100 {
        let t = k as f64 * 0.01;
        o.update(&Observation {
            t,
            wheels: (k % 2 == 0).then_some(Wheels {
                left: 0.0,
                right: 0.0,
            }),
            imu: Some(Imu {
                ax: 0.03,
                ay: -0.02,
                wz: 0.02,
            }),
            ..Observation::default()
        })
        .unwrap();
    }
    let e = o.estimate().unwrap();
    let d = o.diagnostics();
    assert!((d.gyro_bias - 0.02).abs() < 2e-3, "{d:?}");
    assert!(e.x.hypot(e.y) < 1e-3 && e.theta.abs() < 2e-3, "{e:?}");
    assert!(e.v.abs() < 1e-3 && e.omega.abs() < 1e-3, "{e:?}");
}

/// In turns too (the yaw slips unlike the drive on the dynamic robot): the adaptive EKF
/// stays below 0.75× re-anchored odometry and 0.01 rad heading error on the turning and
/// S-curve cases (the stop-9 filter, whose gyro pulled the drive slip, was at 0.88× and
/// 1.38×).
#[test]
fn adaptive_ekf_holds_in_turns_on_the_dynamic_robot() {
    for case in ["turning", "slip-model"] {
        let get = dynamic_case(case);
        let (adaptive, reanchored) = (get("ekf-adaptive"), get("odometry-reanchored"));
        assert!(
            adaptive.rmse_position < 0.75 * reanchored.rmse_position,
            "{case}: {adaptive:?} vs {reanchored:?}"
        );
        assert!(adaptive.rmse_heading < 0.01, "{case}: {adaptive:?}");
        assert!(adaptive.rmse_slip_ratio < 0.03, "{case}: {adaptive:?}");
    }
}
