//! Cold vs warm replans through the replanner factory ([`pursuit::plan::replan`]), for
//! the decoupled and the intercept planners.
//!
//! Each scene is first flown in an exact closed loop ([`closed_loop::run`], 0.1 s
//! period); the replan inputs of that run (state, re-based aim and obstacles at every
//! `t0`) are then replayed:
//! - **cold**: `reset()` then `replan(input)` — a cold start at that point of the run;
//! - **warm**: `replan(input)` right after the replan of the previous input (what the
//!   service's vehicle actor and the closed loop do).
//!
//! After criterion's groups a table prints p50 / p99 of both (ms, from separate timed
//! passes over the whole run) and the cold/warm ratio of the medians.
//!
//! Run: `cargo bench --bench replan` (release).

use criterion::{criterion_group, Criterion};
use pursuit::model::trajectory::sample;
use pursuit::model::Obstacle;
use pursuit::plan::replan::closed_loop::{self, aim_at, obstacles_at, LoopSettings};
use pursuit::plan::replan::{replanner, ReplanInput, Replanner};
use pursuit::plan::{PlannerKind, Scene};
use pursuit::wire::PlanRequest;
use serde_json::json;
use std::hint::black_box;
use std::time::{Duration, Instant};

const PERIOD: f64 = 0.1;

/// The scenes: `(name, request)`.
fn scenes() -> Vec<(&'static str, serde_json::Value)> {
    let base = |obstacles: serde_json::Value| {
        json!({
            "pursuer": {"x": 0, "y": 0, "theta": 0},
            "limits": {"v_max": 1, "omega_max": 2},
            "target": {"x": 4, "y": 1.5, "vx": 0.1, "vy": 0.2},
            "obstacles": obstacles,
        })
    };
    vec![
        ("free", base(json!([]))),
        (
            "one_disc",
            base(json!([{"shape": "circle", "x": 2.0, "y": 0.9, "radius": 0.3}])),
        ),
        (
            "moving_disc",
            base(
                json!([{"shape": "circle", "x": 2.5, "y": -0.5, "radius": 0.25, "vx": 0.0, "vy": 0.3}]),
            ),
        ),
        (
            "demo",
            json!({
                "pursuer": {"x": 0, "y": 0, "theta": 0},
                "limits": {"v_max": 1, "omega_max": 2},
                "target": {"x": 4, "y": 2.5, "vx": 0.1, "vy": -0.2},
                "obstacles": [
                    {"shape": "circle", "x": 2.0, "y": 1.0, "radius": 0.35},
                    {"shape": "polygon", "vertices": [[3.0, 0.0], [3.5, 0.0], [3.5, 0.5], [3.0, 0.5]]}
                ],
            }),
        ),
    ]
}

/// A replan input owned (obstacles by value).
struct Input {
    t0: f64,
    state: pursuit::model::State,
    aim: pursuit::evaluate::Aim,
    obstacles: Vec<Obstacle>,
}

impl Input {
    fn get(&self) -> ReplanInput<'_> {
        ReplanInput {
            t0: self.t0,
            state: self.state,
            aim: self.aim,
            obstacles: &self.obstacles,
        }
    }
}

/// The scene of `req` for `kind`, and the replan inputs of its exact closed loop.
fn setup(kind: PlannerKind, req: &serde_json::Value) -> (Scene, Vec<Input>) {
    let mut req = req.clone();
    req["planner"] = json!(kind.as_str());
    let req: PlanRequest = serde_json::from_value(req).expect("request");
    let scene = Scene::from_request(&req).expect("scene");
    let mut rp = replanner(kind, &scene).expect("replanner");
    let settings = LoopSettings {
        update_period: PERIOD,
        time_limit: 30.0,
        capture_radius: scene.capture_radius,
    };
    let run = closed_loop::run(&scene, rp.as_mut(), &settings, None).expect("run");
    let inputs = run
        .replans
        .iter()
        .filter_map(|r| {
            let p = sample(&run.trajectory, r.t0)?;
            let mut state = p;
            // the control being applied when the replan starts (the previous segment's)
            let before = sample(&run.trajectory, r.t0 - 1e-9).unwrap_or(p);
            state.v = before.v;
            state.omega = before.omega;
            Some(Input {
                t0: r.t0,
                state,
                aim: aim_at(&scene.aim, r.t0),
                obstacles: obstacles_at(&scene.obstacles, r.t0),
            })
        })
        .collect();
    (scene, inputs)
}

/// Times every replan of a pass over `inputs` (ms): cold (reset before each) or warm.
fn pass(rp: &mut dyn Replanner, inputs: &[Input], cold: bool) -> (Vec<f64>, usize) {
    rp.reset();
    let mut out = Vec::with_capacity(inputs.len());
    let mut warm = 0;
    for (i, inp) in inputs.iter().enumerate() {
        if cold {
            rp.reset();
        }
        let start = Instant::now();
        let r = rp.replan(&inp.get()).expect("replan");
        let ms = start.elapsed().as_secs_f64() * 1e3;
        warm += usize::from(r.warm);
        // the warm pass's first replan is the cold start of the run
        if cold || i > 0 {
            out.push(ms);
        }
        black_box(r);
    }
    (out, warm)
}

fn percentile(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    if s.is_empty() {
        return f64::NAN;
    }
    s[((q * (s.len() - 1) as f64).round() as usize).min(s.len() - 1)]
}

fn bench(c: &mut Criterion) {
    let mut rows = Vec::new();
    for kind in [PlannerKind::Decoupled, PlannerKind::Intercept] {
        for (name, req) in scenes() {
            if kind == PlannerKind::Intercept && name != "free" {
                continue; // the intercept planner ignores obstacles
            }
            let (scene, inputs) = setup(kind, &req);
            if inputs.len() < 2 {
                continue;
            }
            let mut rp = replanner(kind, &scene).expect("replanner");
            let mut g = c.benchmark_group(format!("replan/{}/{name}", kind.as_str()));
            g.sample_size(10);
            g.measurement_time(Duration::from_secs(3));
            let mut k = 0usize;
            g.bench_function("cold", |b| {
                b.iter(|| {
                    rp.reset();
                    k = (k + 1) % inputs.len();
                    black_box(rp.replan(&inputs[k].get()).expect("replan"))
                })
            });
            g.bench_function("warm", |b| {
                b.iter_custom(|iters| {
                    let mut total = Duration::ZERO;
                    let mut i = 0usize;
                    rp.reset();
                    rp.replan(&inputs[0].get()).expect("replan");
                    for _ in 0..iters {
                        i += 1;
                        if i == inputs.len() {
                            rp.reset();
                            rp.replan(&inputs[0].get()).expect("replan");
                            i = 1;
                        }
                        let start = Instant::now();
                        black_box(rp.replan(&inputs[i].get()).expect("replan"));
                        total += start.elapsed();
                    }
                    total
                })
            });
            g.finish();
            let (cold, _) = pass(rp.as_mut(), &inputs, true);
            let (warm, n_warm) = pass(rp.as_mut(), &inputs, false);
            rows.push((kind.as_str(), name, cold, warm, n_warm, inputs.len()));
        }
    }
    println!();
    println!(
        "| planner | scene | replans | cold p50 ms | cold p99 ms | warm p50 ms | warm p99 ms | cold/warm (p50) |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for (kind, name, cold, warm, n_warm, n) in rows {
        let (c50, w50) = (percentile(&cold, 0.5), percentile(&warm, 0.5));
        println!(
            "| {kind} | {name} | {n} ({n_warm} warm) | {c50:.3} | {:.3} | {w50:.4} | {:.4} | {:.0}× |",
            percentile(&cold, 0.99),
            percentile(&warm, 0.99),
            c50 / w50
        );
    }
}

/// The kind of a warm decoupled replan, from its `solver` figures: `event` when it
/// re-solved, planned a switch or re-anchored (drift, a changed world), else `carry`.
fn is_event(r: &pursuit::plan::replan::Replan) -> bool {
    let n = |k: &str| r.solver[k].as_u64().unwrap_or(0);
    !r.solver["event"].is_null() || n("intercept_solves") > 0 || n("switch_plans") > 0
}

/// The decoupled scenes of the event table: the bench scenes with obstacles and the
/// four chapter-4 obstacle scenarios.
fn event_scenes() -> Vec<(String, serde_json::Value)> {
    let mut out: Vec<(String, serde_json::Value)> = scenes()
        .into_iter()
        .filter(|(n, _)| *n != "free")
        .map(|(n, r)| (n.to_string(), r))
        .collect();
    for name in ["single-static", "corridor", "crossing", "populated"] {
        let path = format!(
            "{}/scenarios/obstacles-{name}.json",
            env!("CARGO_MANIFEST_DIR")
        );
        let text = std::fs::read_to_string(&path).expect("scenario file");
        out.push((
            name.into(),
            serde_json::from_str(&text).expect("scenario json"),
        ));
    }
    out
}

/// Decoupled replans by kind (ms): cold, warm without event, warm event replans, the
/// same warm replans with every estimate 5 cm off the plan's prediction at every 5th
/// replan (drift events), those with one decision per replan
/// (`options.replan_decisions`), and the [`pursuit::plan::replan::bounded`] replanner
/// with a 2 ms budget (and one decision per replan) run in real time on the drifted
/// inputs (latency seen by the caller).
fn decoupled_events() {
    use pursuit::plan::replan::bounded::Bounded;
    println!();
    println!("Decoupled replans by kind (ms; one run per row, side by side)");
    println!();
    println!(
        "| scene | replans | cold p50 | warm no-event p50 / p99 | event p50 / p99 / max (n) | all warm p99 | drifted all p99 / max (events) | drifted, 1 decision/replan p99 / max | bounded 2 ms p99 / max (carried) | cold/warm p50 | cold/event p50 |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for (name, req) in event_scenes() {
        let (scene, inputs) = setup(PlannerKind::Decoupled, &req);
        if inputs.len() < 2 {
            continue;
        }
        let mut rp = replanner(PlannerKind::Decoupled, &scene).expect("replanner");
        let (cold, _) = pass(rp.as_mut(), &inputs, true);
        // warm, split by kind
        rp.reset();
        rp.replan(&inputs[0].get()).expect("replan");
        let (mut quiet, mut events, mut all) = (Vec::new(), Vec::new(), Vec::new());
        for inp in &inputs[1..] {
            let start = Instant::now();
            let r = rp.replan(&inp.get()).expect("replan");
            let ms = start.elapsed().as_secs_f64() * 1e3;
            all.push(ms);
            if is_event(&r) {
                events.push(ms);
            } else {
                quiet.push(ms);
            }
            black_box(r);
        }
        // drifted estimates: every 5th one 5 cm sideways of the flown state
        let drifted: Vec<Input> = inputs
            .iter()
            .enumerate()
            .map(|(i, inp)| {
                let mut state = inp.state;
                if i % 5 == 4 {
                    state.x -= 0.05 * state.theta.sin();
                    state.y += 0.05 * state.theta.cos();
                }
                Input {
                    t0: inp.t0,
                    state,
                    aim: inp.aim,
                    obstacles: inp.obstacles.clone(),
                }
            })
            .collect();
        rp.reset();
        rp.replan(&drifted[0].get()).expect("replan");
        let (mut noisy, mut noisy_events) = (Vec::new(), 0usize);
        for inp in &drifted[1..] {
            let start = Instant::now();
            let r = rp.replan(&inp.get()).expect("replan");
            noisy.push(start.elapsed().as_secs_f64() * 1e3);
            noisy_events += usize::from(is_event(&r));
        }
        // the same with one decision per replan (`options.replan_decisions`)
        let mut spread_scene = scene.clone();
        spread_scene
            .options
            .0
            .insert("replan_decisions".into(), json!(1));
        let mut spread = replanner(PlannerKind::Decoupled, &spread_scene).expect("replanner");
        let (spread_ms, _) = pass(spread.as_mut(), &drifted, false);
        // the bounded replanner in real time (one replan per period of wall time)
        let inner = replanner(PlannerKind::Decoupled, &spread_scene).expect("replanner");
        let mut bounded = Bounded::new(inner, 0.002).expect("budget");
        bounded.replan(&drifted[0].get()).expect("replan");
        let (mut seen, mut carried) = (Vec::new(), 0usize);
        for inp in &drifted[1..] {
            let start = Instant::now();
            let r = bounded.replan(&inp.get()).expect("replan");
            let elapsed = start.elapsed();
            seen.push(elapsed.as_secs_f64() * 1e3);
            carried += usize::from(!r.solver["carried"].is_null());
            black_box(r);
            std::thread::sleep(Duration::from_secs_f64(PERIOD).saturating_sub(elapsed));
        }
        let p = percentile;
        println!(
            "| {name} | {} | {:.3} | {:.4} / {:.4} | {:.3} / {:.3} / {:.3} ({}) | {:.3} | {:.3} / {:.3} ({noisy_events}) | {:.3} / {:.3} | {:.3} / {:.3} ({carried}) | {:.0}× | {:.1}× |",
            inputs.len(),
            p(&cold, 0.5),
            p(&quiet, 0.5),
            p(&quiet, 0.99),
            p(&events, 0.5),
            p(&events, 0.99),
            p(&events, 1.0),
            events.len(),
            p(&all, 0.99),
            p(&noisy, 0.99),
            p(&noisy, 1.0),
            p(&spread_ms, 0.99),
            p(&spread_ms, 1.0),
            p(&seen, 0.99),
            p(&seen, 1.0),
            p(&cold, 0.5) / p(&quiet, 0.5),
            p(&cold, 0.5) / p(&events, 0.5),
        );
    }
}

criterion_group!(benches, bench);

fn main() {
    if std::env::args().any(|a| a == "--decoupled-events") {
        decoupled_events();
        return;
    }
    benches();
    decoupled_events();
    Criterion::default().configure_from_args().final_summary();
}
