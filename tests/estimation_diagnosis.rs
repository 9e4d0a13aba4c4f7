//! Diagnosis of the adaptive EKF on the independent dynamic robot: which sensor limits
//! it against re-anchored odometry. Prints a table; run with
//! `cargo test --workspace --test estimation_diagnosis -- --ignored --nocapture`.

use pursuit::estimate::{NoiseConfig, ObserverConfig, ProcessNoise, SlipEstimation, SlipModel};
use pursuit::model::State;
use pursuit::sim::SensorParams;
use pursuit::study::observer::{score_variant, score_variant_on, RobotKind, Variant};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

fn variants() -> Vec<Variant> {
    let base = SensorParams::default();
    let mut out = Vec::new();
    #[allow(clippy::too_many_arguments)]
    let mut push = |name: &'static str,
                    rate: f64,
                    yaw: f64,
                    accel: f64,
                    without_imu: bool,
                    cam: f64,
                    cam_heading: f64,
                    q_pose: f64| {
        let d = ObserverConfig::default();
        out.push(Variant {
            name,
            sensors: base,
            config: ObserverConfig {
                slip: SlipModel::slippery(),
                slip_estimation: SlipEstimation::Adaptive,
                process: ProcessNoise {
                    slip_ratio_rate: rate,
                    yaw_slip: yaw,
                    position: q_pose,
                    heading: q_pose,
                    ..d.process
                },
                noise: NoiseConfig {
                    accel,
                    pose_position: cam,
                    pose_heading: cam_heading,
                    ..d.noise
                },
                ..d
            },
            without_imu,
        });
    };
    push("best", 0.0, 4e-3, 0.3, false, 0.01, 0.02, 1e-5);
    push("slip-rate-state", 0.1, 4e-3, 0.3, false, 0.01, 0.02, 1e-5);
    push("stop9-noise", 0.0, 1e-3, 0.1, false, 0.01, 0.02, 1e-5);
    push("without-imu", 0.0, 4e-3, 0.3, true, 0.01, 0.02, 1e-5);
    push("best-acc0.5", 0.0, 4e-3, 0.5, false, 0.01, 0.02, 1e-5);
    out
}

/// An unseen drive: smooth random speed and turn-rate profiles from `seed`, started at
/// a random pose left of the slippery patch (`x` 3–5 m) so it crosses patch and band.
fn unseen_drive(seed: u64) -> (State, impl Fn(f64) -> (f64, f64)) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut r = |lo: f64, hi: f64| lo + (hi - lo) * rng.random::<f64>();
    let start = State::at_rest(r(0.5, 2.0), r(-1.0, 0.3), r(-0.4, 0.4));
    let ph: [f64; 4] = [r(0.0, 6.3), r(0.0, 6.3), r(0.0, 6.3), r(0.0, 6.3)];
    let (p1, p2, p3) = (r(5.0, 9.0), r(2.0, 4.0), r(3.5, 7.0));
    let (va, wa) = (r(0.2, 0.4), r(0.6, 1.4));
    let command = move |t: f64| {
        let tau = std::f64::consts::TAU;
        let ramp = (t / 1.5).clamp(0.0, 1.0);
        let v = 0.7 + va * (tau * t / p1 + ph[0]).sin() + 0.15 * (tau * t / p2 + ph[1]).sin();
        let w = wa * (tau * t / p3 + ph[2]).sin() + 0.3 * (tau * t / 1.7 + ph[3]).sin();
        (ramp * v, ramp * w)
    };
    (start, command)
}

#[test]
#[ignore = "diagnosis table, prints numbers"]
fn diagnosis_table() {
    println!(
        "variant | scene | ekf mm | reanchored mm | ratio | heading | slip rmse | follow_s | nees"
    );
    for v in variants() {
        let mut ratios = (Vec::new(), Vec::new());
        let mut rows = Vec::new();
        for case in ["linear-velocity", "turning", "slip-model"] {
            let [f, r, _] = score_variant(case, RobotKind::Dynamic, &v, 6).unwrap();
            ratios.0.push(f.rmse_position / r.rmse_position);
            rows.push((case.to_string(), f, r));
        }
        for seed in [101u64, 102, 103] {
            let (start, command) = unseen_drive(seed);
            let [f, r, _] = score_variant_on(
                RobotKind::Dynamic,
                SlipModel::slippery(),
                start,
                16.0,
                &command,
                &v,
                seed,
            );
            ratios.1.push(f.rmse_position / r.rmse_position);
            rows.push((format!("unseen-{seed}"), f, r));
        }
        for (scene, f, r) in rows {
            println!(
                "{} | {scene} | {:.2} | {:.2} | {:.2} | {:.4} | {:.3} | {:?} | {:.2}",
                v.name,
                1e3 * f.rmse_position,
                1e3 * r.rmse_position,
                f.rmse_position / r.rmse_position,
                f.rmse_heading,
                f.rmse_slip_ratio,
                f.slip_follow_s,
                f.nees_pose.unwrap_or(f64::NAN)
            );
        }
        let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
        println!(
            "== {}: mean ratio study cases {:.3}, unseen drives {:.3}",
            v.name,
            mean(&ratios.0),
            mean(&ratios.1)
        );
    }
}

/// The accelerometer during the cruise of `linear-velocity` (3–6 s at 1 m/s) on the
/// dynamic robot with ideal sensors: what the body really does between samples.
#[test]
#[ignore = "diagnosis, prints numbers"]
fn accelerometer_during_cruise() {
    let (truth, frames) = pursuit::study::observer::case_frames(
        "linear-velocity",
        RobotKind::Dynamic,
        SensorParams::ideal(),
        6,
    )
    .unwrap();
    let mut ax = Vec::new();
    let mut ay = Vec::new();
    for (tr, f) in truth.iter().zip(&frames) {
        if tr.t > 3.0 && tr.t < 6.0 {
            if let Some(i) = f.imu {
                ax.push(i.ax);
                ay.push(i.ay);
            }
        }
    }
    let st = |x: &[f64]| {
        let m = x.iter().sum::<f64>() / x.len() as f64;
        let v = x.iter().map(|a| (a - m).powi(2)).sum::<f64>() / x.len() as f64;
        (
            m,
            v.sqrt(),
            x.iter().cloned().fold(0.0f64, |a, b| a.max(b.abs())),
        )
    };
    println!(
        "cruise ax (mean, std, max|.|) {:?}, ay {:?}",
        st(&ax),
        st(&ay)
    );
}

/// Prints the `observer` and `tracking` study tables as `pursuit study` does (for the
/// README without building the binary).
#[test]
#[ignore = "prints the study tables"]
fn print_studies() {
    for name in ["observer", "tracking"] {
        let out = pursuit::study::run(name).unwrap();
        for t in &out.tables {
            println!("{}", t.render());
        }
    }
}

/// Deep-merges `over` into `base` (objects key by key, anything else replaced).
fn merge(base: &mut Value, over: &Value) {
    match (base, over) {
        (Value::Object(b), Value::Object(o)) => {
            for (k, v) in o {
                merge(b.entry(k.clone()).or_insert(Value::Null), v);
            }
        }
        (b, o) => *b = o.clone(),
    }
}

/// The observer configuration of an `EXPLORE_VARIANTS` entry: its partial `"config"`
/// over the adaptive default on the slippery surface, validated.
fn variant_config(v: &Value) -> ObserverConfig {
    let base = ObserverConfig {
        slip: SlipModel::slippery(),
        slip_estimation: SlipEstimation::Adaptive,
        ..ObserverConfig::default()
    };
    let mut j = serde_json::to_value(base).unwrap();
    let empty = Value::Object(Default::default());
    merge(&mut j, v.get("config").unwrap_or(&empty));
    let config: ObserverConfig = serde_json::from_value(j).unwrap();
    config.validate().unwrap();
    config
}

#[test]
#[ignore = "exploration, prints numbers"]
/// Variants as JSON from `EXPLORE_VARIANTS` (a list of `{"name": ..., "config": <partial
/// ObserverConfig over the adaptive default>, "sensors": <partial SensorParams over the
/// default>}`), robot `EXPLORE_ROBOT`, drives
/// `EXPLORE_SEEDS` (default 101,102,103), study cases unless `EXPLORE_CASES=0`.
fn explore() {
    let spec: Value =
        serde_json::from_str(&std::env::var("EXPLORE_VARIANTS").unwrap_or("[{}]".into())).unwrap();
    let robot = match std::env::var("EXPLORE_ROBOT").as_deref() {
        Ok("kinematic") => RobotKind::Kinematic,
        _ => RobotKind::Dynamic,
    };
    let seeds: Vec<u64> = std::env::var("EXPLORE_SEEDS")
        .unwrap_or("101,102,103".into())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    for v in spec.as_array().unwrap() {
        let config = variant_config(v);
        let empty = Value::Object(Default::default());
        let mut sensors = serde_json::to_value(SensorParams::default()).unwrap();
        merge(&mut sensors, v.get("sensors").unwrap_or(&empty));
        let variant = Variant {
            name: "x",
            sensors: serde_json::from_value(sensors).unwrap(),
            config,
            without_imu: v
                .get("without_imu")
                .and_then(Value::as_bool)
                .unwrap_or(false),
        };
        let name = v.get("name").and_then(Value::as_str).unwrap_or("default");
        let mut line = format!("{name:>14}");
        let (mut rs, mut rh, mut worst_f) = (Vec::new(), 0.0f64, 0.0f64);
        let mut push = |scene: &str,
                        f: pursuit::study::observer::ErrorStats,
                        r: pursuit::study::observer::ErrorStats| {
            let ratio = f.rmse_position / r.rmse_position;
            rs.push(ratio);
            rh = rh.max(f.rmse_heading);
            let fol = f.slip_follow_s.unwrap_or(99.0);
            worst_f = worst_f.max(fol);
            line += &format!(
                " | {scene} {:.2}/{:.2}mm {ratio:.2} h{:.4} s{:.3} f{fol:.2} n{:.1}",
                1e3 * f.rmse_position,
                1e3 * r.rmse_position,
                f.rmse_heading,
                f.rmse_slip_ratio,
                f.nees_pose.unwrap_or(f64::NAN)
            );
        };
        if std::env::var("EXPLORE_CASES").as_deref() != Ok("0") {
            for case in ["linear-velocity", "turning", "slip-model"] {
                let [f, r, _] = score_variant(case, robot, &variant, 6).unwrap();
                push(&case[..4], f, r);
            }
        }
        for &seed in &seeds {
            let (start, command) = unseen_drive(seed);
            let [f, r, _] = score_variant_on(
                robot,
                SlipModel::slippery(),
                start,
                16.0,
                &command,
                &variant,
                seed,
            );
            push(&format!("u{seed}"), f, r);
        }
        let mean = rs.iter().sum::<f64>() / rs.len() as f64;
        let max = rs.iter().cloned().fold(0.0, f64::max);
        println!("{line}\n== {name}: mean {mean:.3} max {max:.3} heading max {rh:.4} follow worst {worst_f:.2}");
    }
}

#[test]
#[ignore = "diagnosis, prints a time series"]
/// The error time series of the first `EXPLORE_VARIANTS` config on study case
/// `TRACE_CASE` (default `linear-velocity`), dynamic robot: every 0.25 s the position
/// and heading errors, the true and estimated slip ratio and slip angle.
fn trace() {
    use pursuit::estimate::VehicleObserver;
    let spec: Value =
        serde_json::from_str(&std::env::var("EXPLORE_VARIANTS").unwrap_or("[{}]".into())).unwrap();
    let config = variant_config(&spec.as_array().unwrap()[0]);
    let case = std::env::var("TRACE_CASE").unwrap_or("linear-velocity".into());
    let (truth, frames) = pursuit::study::observer::case_frames(
        &case,
        RobotKind::Dynamic,
        SensorParams::default(),
        6,
    )
    .unwrap();
    let start = pursuit::study::observer::offset_start(&State::default());
    let mut o = VehicleObserver::with_initial(config, &start, 0.0);
    println!("t | err mm | head mrad | s true est | beta true est | u true");
    for (k, (tr, f)) in truth.iter().zip(&frames).enumerate() {
        let e = o.update(&f.to_observation()).unwrap();
        if k % 25 == 24 {
            println!(
                "{:.2} | {:.2} | {:.2} | {:.3} {:.3} | {:.3} {:.3} | {:.3} {:.3}",
                tr.t,
                1e3 * (tr.x - e.x).hypot(tr.y - e.y),
                1e3 * pursuit::model::wrap_angle(tr.theta - e.theta),
                tr.slip_ratio,
                e.slip_ratio,
                tr.slip_angle,
                e.slip_angle,
                tr.v,
                e.v
            );
        }
    }
}
