//! Benchmark `barrier_mpc`: time of the shrinking-horizon log-barrier MPC step (SQP
//! with clarabel) in closed loop, on the barrier-weights scene (one static, one moving
//! obstacle), 20 steps of 0.1 s per iteration (divide by 20 for one step):
//!
//! - `warm`: seeded with the shifted previous solution, clarabel workspace reused
//!   (the planner's default);
//! - `cold-seeds`: guidance seeds only (no shifted solution), workspace reused;
//! - `cold`: guidance seeds only and a new clarabel solver for every QP.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use pursuit::model::unicycle::exact_step;
use pursuit::model::{Limits, Obstacle, State, TargetMotion};
use pursuit::plan::barrier::{BarrierMpc, MpcConfig};
use pursuit::plan::Weights;

fn run(cfg: MpcConfig, steps: usize) -> f64 {
    let limits = Limits {
        v_max: 1.0,
        omega_max: 2.0,
        a_max: None,
        alpha_max: None,
    };
    let target = TargetMotion::constant_velocity(-2.0, 4.0, 0.2, 0.05);
    let obstacles = vec![
        Obstacle::circle(-0.5, 2.0, 0.3).with_buffer(0.1),
        Obstacle::circle(1.5, 3.2, 0.25)
            .moving(-0.5, 0.0)
            .with_buffer(0.1),
    ];
    let mut mpc = BarrierMpc::new(cfg, limits, Weights::default(), target, obstacles);
    let mut s = State::at_rest(0.0, 0.0, std::f64::consts::FRAC_PI_2);
    let mut u = (0.0, 0.0);
    let mut cost = 0.0;
    for i in 0..steps {
        let t = i as f64 * cfg.update_period;
        let r = mpc.step(&s, t, u, 5.5);
        cost += r.cost;
        u = (r.v, r.omega);
        s = exact_step(&s, r.v, r.omega, cfg.update_period);
    }
    cost
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("barrier_mpc_20_steps");
    g.sample_size(10);
    let warm = MpcConfig::default();
    let cold_seeds = MpcConfig {
        warm_start: false,
        ..warm
    };
    let cold = MpcConfig {
        warm_start: false,
        reuse_workspace: false,
        ..warm
    };
    for (name, cfg) in [("warm", warm), ("cold-seeds", cold_seeds), ("cold", cold)] {
        g.bench_function(name, |b| b.iter(|| black_box(run(cfg, 20))));
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
