//! Random obstacle scenes for the barrier planner's tests and its bench
//! (`benches/barrier_mpc.rs`): 3–8 discs along the line of sight, about half of them
//! moving, targets 4–7 m away, some turning; `v_max` 1 m/s, `ω_max` 2 rad/s. A scene
//! whose start or target sits within 0.1 m of a representative circle is drawn again.

#![allow(dead_code)]

use pursuit::model::{Obstacle, TargetMotion, Vec2};
use pursuit::wire::PlanRequest;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// `count` barrier requests drawn from `seed`, with the request `options` (a JSON
/// object's body).
pub fn random_scenes(count: usize, seed: u64, options: &str) -> Vec<PlanRequest> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    while out.len() < count {
        let th: f64 = rng.random_range(-3.1..3.1);
        let dist: f64 = rng.random_range(4.0..7.0);
        let dir: f64 = rng.random_range(-3.1..3.1);
        let (ux, uy) = (dir.cos(), dir.sin());
        let target = TargetMotion {
            x: dist * ux,
            y: dist * uy,
            vx: rng.random_range(-0.3..0.3),
            vy: rng.random_range(-0.3..0.3),
            turn_rate: if rng.random_bool(0.3) {
                rng.random_range(-0.4..0.4)
            } else {
                0.0
            },
        };
        let k = rng.random_range(3..=8);
        let mut obstacles = Vec::new();
        for _ in 0..k {
            let f: f64 = rng.random_range(0.2..0.8);
            let lat: f64 = rng.random_range(-1.0..1.0);
            let r = rng.random_range(0.15..0.4);
            let mut o = Obstacle::circle(f * dist * ux - lat * uy, f * dist * uy + lat * ux, r);
            if rng.random_bool(0.5) {
                o = o.moving(rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3));
            }
            obstacles.push(o);
        }
        let clear = |p: Vec2| {
            obstacles
                .iter()
                .all(|o| o.representative_distance(p, 0.0) > 0.1)
        };
        if !(clear(Vec2::zeros()) && clear(target.position(0.0))) {
            continue;
        }
        let t = target;
        let json = format!(
            r#"{{"pursuer": {{"x": 0, "y": 0, "theta": {th}}},
            "limits": {{"v_max": 1, "omega_max": 2}},
            "target": {{"x": {}, "y": {}, "vx": {}, "vy": {}, "turn_rate": {}}},
            "planner": "barrier", "options": {{{options}}}}}"#,
            t.x, t.y, t.vx, t.vy, t.turn_rate
        );
        let mut req: PlanRequest = serde_json::from_str(&json).expect("scene request");
        req.obstacles = obstacles;
        out.push(req);
    }
    out
}
