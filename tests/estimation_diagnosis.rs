//! Diagnosis of the adaptive EKF on the independent dynamic robot: which sensor limits
//! it against re-anchored odometry. Prints a table; run with
//! `cargo test --workspace --test estimation_diagnosis -- --ignored --nocapture`.

use pursuit::estimate::{NoiseConfig, ObserverConfig, ProcessNoise, SlipEstimation, SlipModel};
use pursuit::model::State;
use pursuit::sim::SensorParams;
use pursuit::study::observer::{score_variant, score_variant_on, RobotKind, Variant};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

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
