//! Warm replans of one pursuit, repeated: the intercept replanner's per-replan cost on
//! the fleet bench's `--retask` problem (a pursuer moving at 0.35 m/s, a crossing
//! target 6 m away), the vehicle following each plan exactly and the estimate it is
//! replanned from off by up to `NOISE` m (a fixed pseudo-random sequence).
//!
//! Run: `cargo run --release --example warm_pursuit [REPS] [NOISE]` (default 100 runs of
//! 50 replans at 0.1 s, noise 0.01 m). Prints the mean wall time of a warm replan and
//! its mean Newton iterations. Compare builds by alternating them on a quiet host.

use pursuit::evaluate::Aim;
use pursuit::model::trajectory::sample;
use pursuit::plan::intercept::cases::uniform_sequence;
use pursuit::plan::intercept::InterceptReplanner;
use pursuit::plan::replan::{ReplanInput, Replanner};
use std::time::Instant;

fn main() {
    let reps: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(100);
    let noise: f64 = std::env::args()
        .nth(2)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0.01);
    let req: pursuit::wire::PlanRequest = serde_json::from_value(serde_json::json!({
        "pursuer": {"x": 0.0, "y": 0.0, "theta": 1.57, "v": 0.35, "omega": 0.0},
        "limits": {"v_max": 1.0, "omega_max": 2.0},
        "target": {"x": -4.4, "y": 4.1, "vx": -0.24, "vy": -0.26},
        "planner": "intercept",
    }))
    .expect("request");
    let scene = pursuit::plan::Scene::from_request(&req).expect("scene");
    let Aim::Target(target0) = scene.aim else {
        unreachable!("a target scene")
    };
    let mut base = InterceptReplanner::new(&scene).expect("replanner");
    let first = base
        .replan(&ReplanInput {
            t0: 0.0,
            state: req.pursuer,
            aim: scene.aim,
            obstacles: &[],
        })
        .expect("first plan");
    let mut u = uniform_sequence(7);
    let mut unit = || u() * 2.0 - 1.0;
    let (mut n, mut total, mut iterations) = (0usize, 0.0, 0usize);
    for _ in 0..reps {
        let mut rp = base.clone();
        let mut plan = first.trajectory.clone();
        let (mut t, mut state) = (0.0, req.pursuer);
        for _ in 0..50 {
            state = sample(&plan, 0.1).unwrap_or(state);
            t += 0.1;
            let mut estimate = state;
            estimate.x += noise * unit();
            estimate.y += noise * unit();
            let input = ReplanInput {
                t0: t,
                state: estimate,
                aim: Aim::Target(target0.shifted(t)),
                obstacles: &[],
            };
            let start = Instant::now();
            let r = rp.replan(&input).expect("replan");
            total += start.elapsed().as_secs_f64();
            n += 1;
            iterations += r.iterations;
            if r.trajectory.len() < 3 {
                break;
            }
            plan = r.trajectory;
        }
    }
    println!(
        "{n} warm replans, mean {:.3} ms, mean Newton iterations {:.2}",
        total / n.max(1) as f64 * 1e3,
        iterations as f64 / n.max(1) as f64
    );
}
