//! Bench `barrier_mpc` (a bench command printing tables): pursuit's real-time barrier
//! MPC step side by side with the Optimization Engine (OpEn, PANOC), and the barrier
//! planner's closed-loop intercept time against an open-loop reference.
//!
//! Scenes: 20 random scenes (seeded): 3–8 discs along the line of sight, about half
//! moving, targets at 4–7 m, some turning; `v_max` 1 m/s, `ω_max` 2 rad/s.
//!
//! **Steps** (N = 24 and N = 50): the closed loop of pursuit's MPC (one step per 0.1 s,
//! exact arcs). At every step, from the same state and world, OpEn solves the same
//! horizon (the same stage lengths as pursuit's step) with the penalty formulation of
//! OpEn's navigation examples — single shooting in the controls, box constraints on the
//! controls (PANOC's projection), obstacles as the penalty `c·max(0, r² − ‖p − c‖²)²`
//! at the knots, `c = 1000` — and the same tracking, effort and terminal terms,
//! warm-started by shifting its own previous solution (each stage takes the control in
//! force at its midpoint, as pursuit's shift does). Both are timed around the solve
//! only; knots inside an obstacle are counted against the true discs (no buffer).
//!
//! Every solve is timed on the wall clock and on the thread's CPU clock
//! (`CLOCK_THREAD_CPUTIME_ID`): on a loaded machine the wall-clock tail is the
//! scheduler's, the CPU time is the solver's.
//!
//! **QP settings**: pursuit's steps alone at N = 24 under clarabel settings other than
//! the defaults (tolerance, iterative refinement, equilibration, `max_iter`), each with
//! the loop's outcome beside the timings (captures, mean capture time, braking steps,
//! knots inside), so a faster setting that flies a different loop shows it.
//!
//! **Optimality**: the planner's closed loop (`plan`, the one a request runs) against an
//! open-loop reference: the same intercept problem among the same representative
//! circles solved on 100 stages by the same SQP (`sqp_iterations` until converged, the
//! obstacle barrier weight lowered to 1e-3 so that the obstacles act as constraints),
//! from the cold start's seeds (five heading offsets, stop).
//!
//! Run: `cargo bench --bench barrier_mpc` (release). `-- profile` runs only pursuit's
//! steps at N = 24 on the first 5 scenes (no OpEn, no reference): the workload for
//! `valgrind --tool=callgrind`; `-- sweep` only the QP-settings table; `-- steps` the
//! step tables without the closed-loop reference; `-- dump [more] K` prints scene K's
//! request (of the 20, or of the 40 more) as JSON for `pursuit plan --request`
//! (`-- dump more 34 reference`: the reference's nodes);
//! `-- optimality [more]` only the closed-loop tables; `-- seed=<hex> [count]` the
//! closed-loop table on `count` (40) scenes drawn from another seed.

// index loops over stages, states and controls read as the formulas they implement
#![allow(clippy::needless_range_loop)]

use optimization_engine::constraints::Rectangle;
use optimization_engine::panoc::{PANOCCache, PANOCOptimizer};
use optimization_engine::{Problem, SolverError};
use pursuit::model::unicycle::exact_step;
use pursuit::model::{Limits, Obstacle, State, TargetMotion, Vec2};
use pursuit::plan::barrier::mpc::arc_terms;
use pursuit::plan::barrier::{BarrierMpc, MpcConfig, QpSettings, QpSolver};
use pursuit::plan::{plan, Weights};
use pursuit::wire::PlanRequest;

#[path = "../tests/barrier_scenes/mod.rs"]
mod barrier_scenes;
use std::time::Instant;

const DT: f64 = 0.1;
const CAPTURE: f64 = 0.05;
const PENALTY: f64 = 1000.0;

#[derive(Clone)]
struct Case {
    start: State,
    target: TargetMotion,
    obstacles: Vec<Obstacle>,
}

fn limits() -> Limits {
    Limits {
        v_max: 1.0,
        omega_max: 2.0,
        a_max: None,
        alpha_max: None,
    }
}

/// The shared random scenes as cases.
fn scenes(count: usize, seed: u64) -> Vec<(Case, PlanRequest)> {
    barrier_scenes::random_scenes(count, seed, "")
        .into_iter()
        .map(|req| {
            let case = Case {
                start: req.pursuer,
                target: req.target.expect("scene target"),
                obstacles: req.obstacles.clone(),
            };
            (case, req)
        })
        .collect()
}

/// Knots of a plan (states at the stage ends) inside a true disc; the deepest (m).
fn knots_inside(xs: &[State], h: &[f64], obstacles: &[Obstacle]) -> (usize, f64) {
    let mut t = 0.0;
    let (mut n, mut deep) = (0, 0.0f64);
    for k in 0..h.len() {
        t += h[k];
        let p = xs[k + 1].position();
        let d = obstacles
            .iter()
            .map(|o| o.boundary_distance(p, t))
            .fold(f64::INFINITY, f64::min);
        if d < 0.0 {
            n += 1;
            deep = deep.max(-d);
        }
    }
    (n, deep)
}

/// The OpEn MPC: PANOC on the single-shooting problem, its cache and warm start.
struct OpenMpc {
    n: usize,
    cache: PANOCCache,
    u: Vec<f64>,
    h: Vec<f64>,
    prev: Option<(Vec<f64>, Vec<f64>)>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    xs: Vec<State>,
}

/// Data of one OpEn solve.
struct OpenData<'a> {
    x0: State,
    h: &'a [f64],
    tgt: Vec<Vec2>,
    centers: Vec<Vec2>,
    radii: Vec<f64>,
    w: Weights,
    /// pursuit's acceleration term `wa Σ (v_k − v_{k−1})²/Δt_k`, `v_{−1}` held `held` s.
    wa: f64,
    held: f64,
}

impl OpenData<'_> {
    fn node_weight(&self, k: usize) -> f64 {
        0.5 * (self.h[k] + self.h.get(k + 1).copied().unwrap_or(0.0))
    }

    /// Cost and, when `grad` is given, its gradient (adjoint of the exact arcs).
    fn eval(&self, u: &[f64], grad: Option<&mut [f64]>) -> f64 {
        let n = self.h.len();
        let m = self.radii.len();
        let mut xs = Vec::with_capacity(n + 1);
        xs.push(self.x0);
        for k in 0..n {
            xs.push(exact_step(&xs[k], u[2 * k], u[2 * k + 1], self.h[k]));
        }
        let (wd, wv) = (self.w.wd, self.w.wv);
        let w_term = 20.0 * wd;
        let delta = CAPTURE;
        let mut j = 0.0;
        // ∂J/∂v_k of the acceleration term
        let mut gv = vec![0.0; n];
        let floor = 0.01 * DT;
        for k in 0..n {
            let (prev, dt) = if k == 0 {
                (self.x0.v, self.held)
            } else {
                (u[2 * (k - 1)], self.h[k - 1])
            };
            let c = self.wa / dt.max(floor);
            let dv = u[2 * k] - prev;
            j += c * dv * dv;
            gv[k] += 2.0 * c * dv;
            if k > 0 {
                gv[k - 1] -= 2.0 * c * dv;
            }
        }
        // node gradients ∂J/∂p_k
        let mut gp = vec![Vec2::zeros(); n + 1];
        for k in 0..n {
            let (v, w) = (u[2 * k], u[2 * k + 1]);
            j += self.h[k] * wv * (v * v + w * w);
            let p = xs[k + 1].position();
            let e = p - self.tgt[k];
            let wk = self.node_weight(k);
            j += wk * wd * e.norm_squared();
            gp[k + 1] += 2.0 * wk * wd * e;
            if k + 1 == n {
                let rho = (e.norm_squared() + delta * delta).sqrt();
                j += w_term * (rho - delta);
                gp[k + 1] += w_term * e / rho;
            }
            for o in 0..m {
                let r = p - self.centers[k * m + o];
                let hinge = (self.radii[o] * self.radii[o] - r.norm_squared()).max(0.0);
                j += PENALTY * hinge * hinge;
                gp[k + 1] += -4.0 * PENALTY * hinge * r;
            }
        }
        if let Some(g) = grad {
            let (mut lx, mut ly, mut lt) = (0.0, 0.0, 0.0);
            for k in (0..n).rev() {
                lx += gp[k + 1].x;
                ly += gp[k + 1].y;
                let (v, w) = (u[2 * k], u[2 * k + 1]);
                let (gx, gy, dgx, dgy) = arc_terms(xs[k].theta, w, self.h[k]);
                g[2 * k] = 2.0 * self.h[k] * wv * v + lx * gx + ly * gy + gv[k];
                g[2 * k + 1] =
                    2.0 * self.h[k] * wv * w + lx * v * dgx + ly * v * dgy + lt * self.h[k];
                lt += lx * (-v * gy) + ly * (v * gx);
            }
        }
        j
    }
}

impl OpenMpc {
    fn new(n: usize) -> Self {
        let l = limits();
        Self {
            n,
            cache: PANOCCache::new(2 * n, 1e-4, 10),
            u: vec![0.0; 2 * n],
            h: vec![0.0; n],
            prev: None,
            lo: (0..2 * n)
                .map(|i| if i % 2 == 0 { 0.0 } else { -l.omega_max })
                .collect(),
            hi: (0..2 * n)
                .map(|i| if i % 2 == 0 { l.v_max } else { l.omega_max })
                .collect(),
            xs: vec![State::default(); n + 1],
        }
    }

    /// One solve from `x0` with stages `h`, the world re-based to now; the previous
    /// solution shifted by `shift` seconds seeds it.
    fn solve(
        &mut self,
        x0: State,
        h: &[f64],
        target: &TargetMotion,
        obstacles: &[Obstacle],
        shift: f64,
        held: f64,
    ) -> Result<(), SolverError> {
        let n = self.n;
        self.h.copy_from_slice(h);
        // warm start by shifting
        match &self.prev {
            Some((pu, ph)) => {
                let mut tk = 0.0;
                for k in 0..n {
                    let mid = tk + 0.5 * h[k] + shift;
                    let mut start = 0.0;
                    let mut i = 0;
                    while i + 1 < n && mid >= start + ph[i] {
                        start += ph[i];
                        i += 1;
                    }
                    self.u[2 * k] = pu[2 * i];
                    self.u[2 * k + 1] = pu[2 * i + 1];
                    tk += h[k];
                }
            }
            None => {
                for k in 0..n {
                    self.u[2 * k] = 0.5;
                    self.u[2 * k + 1] = 0.0;
                }
            }
        }
        let m = obstacles.len();
        let mut tgt = Vec::with_capacity(n);
        let mut centers = Vec::with_capacity(n * m);
        let mut t = 0.0;
        for &hk in h {
            t += hk;
            tgt.push(target.position(t));
            for o in obstacles {
                centers.push(o.center(t));
            }
        }
        let data = OpenData {
            x0,
            h,
            tgt,
            centers,
            radii: obstacles.iter().map(|o| o.body_radius()).collect(),
            w: Weights::default(),
            wa: MpcConfig::default().acceleration_weight,
            held,
        };
        let cost = |u: &[f64], c: &mut f64| -> Result<(), SolverError> {
            *c = data.eval(u, None);
            Ok(())
        };
        let grad = |u: &[f64], g: &mut [f64]| -> Result<(), SolverError> {
            data.eval(u, Some(g));
            Ok(())
        };
        let bounds = Rectangle::new(Some(&self.lo), Some(&self.hi));
        let problem = Problem::new(&bounds, grad, cost);
        let mut opt = PANOCOptimizer::new(problem, &mut self.cache).with_max_iter(500);
        opt.solve(&mut self.u)?;
        self.xs[0] = x0;
        for k in 0..n {
            self.xs[k + 1] = exact_step(&self.xs[k], self.u[2 * k], self.u[2 * k + 1], h[k]);
        }
        self.prev = Some((self.u.clone(), h.to_vec()));
        Ok(())
    }
}

/// CPU time of the calling thread (s): with the machine loaded, wall-clock tails
/// measure the scheduler, this measures the solver.
#[cfg(target_os = "linux")]
fn thread_cpu_time() -> f64 {
    #[repr(C)]
    struct Timespec {
        tv_sec: i64,
        tv_nsec: i64,
    }
    extern "C" {
        fn clock_gettime(clock: i32, tp: *mut Timespec) -> i32;
    }
    const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
    let mut ts = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec (64-bit Linux layout).
    let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc == 0 {
        ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
    } else {
        f64::NAN
    }
}

/// Without a thread CPU clock: NaN (the CPU columns then read NaN).
#[cfg(not(target_os = "linux"))]
fn thread_cpu_time() -> f64 {
    f64::NAN
}

/// Wall-clock and thread-CPU milliseconds of `f`.
fn timed<R>(f: impl FnOnce() -> R) -> (R, f64, f64) {
    let cpu = thread_cpu_time();
    let clock = Instant::now();
    let r = f();
    let ms = clock.elapsed().as_secs_f64() * 1e3;
    (r, ms, (thread_cpu_time() - cpu) * 1e3)
}

fn quantile(xs: &mut [f64], q: f64) -> f64 {
    xs.sort_by(|a, b| a.total_cmp(b));
    if xs.is_empty() {
        return f64::NAN;
    }
    xs[((xs.len() - 1) as f64 * q).round() as usize]
}

#[derive(Default)]
struct Tally {
    ms: Vec<f64>,
    cpu_ms: Vec<f64>,
    knots: usize,
    plans_inside: usize,
    deepest: f64,
    solves: usize,
}

impl Tally {
    fn add(&mut self, (ms, cpu_ms): (f64, f64), (k, d): (usize, f64)) {
        self.ms.push(ms);
        self.cpu_ms.push(cpu_ms);
        self.knots += k;
        self.plans_inside += usize::from(k > 0);
        self.deepest = self.deepest.max(d);
        self.solves += 1;
    }
}

/// What a closed loop of pursuit's steps did besides its timings.
#[derive(Default)]
struct LoopStats {
    /// Steps without a strictly feasible iterate (the bench brakes).
    braking: usize,
    /// Scenes whose loop reached the capture radius.
    captured: usize,
    /// Closed-loop times of the captured scenes (s).
    t_capture: Vec<f64>,
    /// Interior-point iterations, summed.
    qp_iterations: usize,
}

/// Closed loop of pursuit's MPC (QP settings `qp`, `MpcConfig::reseed` = `reseed`) with
/// OpEn solved beside it at every step when `with_open`.
fn side_by_side(
    cases: &[Case],
    n: usize,
    qp: QpSettings,
    with_open: bool,
    reseed: bool,
) -> (Tally, Tally, LoopStats) {
    let (mut ours, mut open) = (Tally::default(), Tally::default());
    let mut stats = LoopStats::default();
    let cfg = MpcConfig {
        horizon_steps: n,
        update_period: DT,
        min_stage: 0.01 * DT,
        max_horizon: 60.0,
        terminal_width: CAPTURE,
        qp,
        reseed,
        ..MpcConfig::default()
    };
    for c in cases {
        let mut mpc = BarrierMpc::new(
            cfg,
            limits(),
            Weights::default(),
            c.target,
            c.obstacles.clone(),
        );
        let mut om = OpenMpc::new(n);
        let mut s = c.start;
        let guess = (c.target.position(0.0) - s.position()).norm() / 0.8;
        let mut held = DT;
        for i in 0..300 {
            let t0 = i as f64 * DT;
            let target = c.target.shifted(t0);
            let obstacles: Vec<Obstacle> = c.obstacles.iter().map(|o| o.shifted(t0)).collect();
            if (target.position(0.0) - s.position()).norm() <= CAPTURE {
                stats.captured += 1;
                stats.t_capture.push(t0);
                break;
            }
            let (rep, ms, cpu) = timed(|| {
                mpc.set_world(&target, &obstacles);
                mpc.step(&s, t0, (s.v, s.omega), held, guess)
            });
            stats.qp_iterations += rep.qp_iterations;
            if rep.feasible {
                ours.add(
                    (ms, cpu),
                    knots_inside(mpc.states(), mpc.stages(), &obstacles),
                );
            } else {
                ours.add((ms, cpu), (0, 0.0));
                stats.braking += 1;
            }
            if with_open {
                let h = mpc.stages().to_vec();
                let (ok, ms, cpu) =
                    timed(|| om.solve(s, &h, &target, &obstacles, DT, held).is_ok());
                if ok {
                    open.add((ms, cpu), knots_inside(&om.xs, &h, &obstacles));
                }
            }
            if rep.feasible {
                // fly the plan's first period (it may hold more than one stage)
                let (mut t, mut k) = (0.0, 0);
                while t < DT - 1e-12 && k < n {
                    let (v, w) = mpc.controls()[k];
                    let dt = mpc.stages()[k].min(DT - t);
                    held = dt;
                    s.v = v;
                    s.omega = w;
                    s = exact_step(&s, v, w, dt);
                    t += dt;
                    k += 1;
                }
            } else {
                s.v = 0.0;
                s.omega = 0.0;
                s = exact_step(&s, 0.0, 0.0, DT);
                held = DT;
            }
        }
    }
    (ours, open, stats)
}

/// Pursuit's steps alone at N = 24 under clarabel settings other than the defaults:
/// timings beside the loop's outcome (captures, braking steps, knots inside, mean
/// capture time), each variant one closed loop over the same scenes.
fn qp_sweep(cases: &[Case]) {
    let d = QpSettings::default();
    let c = QpSettings {
        solver: QpSolver::Clarabel,
        ..d
    };
    let variants = [
        ("riccati (default)", d),
        (
            "riccati, tolerance 1e-4",
            QpSettings {
                tolerance: 1e-4,
                ..d
            },
        ),
        (
            "riccati, tolerance 1e-8",
            QpSettings {
                tolerance: 1e-8,
                ..d
            },
        ),
        ("clarabel (the previous default: no refinement)", c),
        (
            "clarabel, refinement 10 passes",
            QpSettings {
                refinement_passes: 10,
                ..c
            },
        ),
        (
            "clarabel, tolerance 1e-4",
            QpSettings {
                tolerance: 1e-4,
                ..c
            },
        ),
        ("riccati (default), again (order effects)", d),
    ];
    println!("\n# QP solvers and settings (pursuit alone, N = 24, same scenes)\n");
    println!("| variant | steps | QP iterations / step | p50 ms | p99 ms | CPU p50 ms | CPU p99 ms | captured | mean capture time s | braking steps | knots inside |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for (name, qp) in variants {
        let (mut t, _, st) = side_by_side(cases, 24, qp, false, true);
        let mean_t = st.t_capture.iter().sum::<f64>() / st.t_capture.len().max(1) as f64;
        println!(
            "| {name} | {} | {:.2} | {:.3} | {:.3} | {:.3} | {:.3} | {}/{} | {mean_t:.3} | {} | {} |",
            t.solves,
            st.qp_iterations as f64 / t.solves.max(1) as f64,
            quantile(&mut t.ms, 0.5),
            quantile(&mut t.ms, 0.99),
            quantile(&mut t.cpu_ms, 0.5),
            quantile(&mut t.cpu_ms, 0.99),
            st.captured,
            cases.len(),
            st.braking,
            t.knots
        );
    }
}

/// The open-loop reference of a scene ([`reference_plan`]).
struct Reference {
    /// Intercept time (s), when some start captured.
    t: Option<f64>,
    /// Every start's `(T, terminal miss)` (s, m), for the table.
    starts: Vec<(f64, f64)>,
    /// The earliest capturing solve's nodes `(t, x, y)`.
    nodes: Vec<(f64, f64, f64)>,
}

/// Open-loop reference of `c` among its representative circles: the earliest of three
/// solves started on horizons of 1, 1.5 and 2.5 times the straight-line guess, each
/// counted only when it ends strictly feasible within the capture radius (the closed
/// loop's own capture test; 1 mm of tolerance).
fn reference_plan(c: &Case) -> Reference {
    let cfg = MpcConfig {
        horizon_steps: 100,
        update_period: DT,
        min_stage: 1e-3,
        max_horizon: 60.0,
        terminal_width: CAPTURE,
        terminal_weight: 200.0,
        sqp_iterations: 1,
        ..MpcConfig::default()
    };
    let w = Weights {
        wb: 1e-3,
        ..Weights::default()
    };
    let guess = (c.target.position(0.0) - c.start.position()).norm() / 0.8;
    let mut best: Option<f64> = None;
    let mut tried = Vec::new();
    let mut nodes = Vec::new();
    for factor in [1.0, 1.5, 2.5] {
        let mut mpc = BarrierMpc::new(cfg, limits(), w, c.target, c.obstacles.clone());
        let mut last = None;
        for _ in 0..150 {
            last = Some(mpc.step(&c.start, 0.0, (0.0, 0.0), DT, factor * guess));
        }
        let Some(r) = last else { continue };
        tried.push((r.horizon, r.terminal_error));
        if r.feasible && r.terminal_error <= CAPTURE + 1e-3 && best.is_none_or(|b| r.horizon < b) {
            best = Some(r.horizon);
            let mut t = 0.0;
            nodes.clear();
            for (k, x) in mpc.states().iter().enumerate() {
                nodes.push((t, x.x, x.y));
                t += mpc.stages().get(k).copied().unwrap_or(0.0);
            }
        }
    }
    Reference {
        t: best,
        starts: tried,
        nodes,
    }
}

/// Pursuit's steps only (N = 24, first 5 scenes, no OpEn): the callgrind workload.
fn profile(cases: &[Case]) {
    let (t, _, st) = side_by_side(
        &cases[..5.min(cases.len())],
        24,
        QpSettings::default(),
        false,
        true,
    );
    println!(
        "profile: {} steps, {} QP iterations",
        t.solves, st.qp_iterations
    );
}

/// The machine's load averages (`/proc/loadavg`), reported beside the timings.
fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

fn main() {
    let scenes = scenes(20, 0x5eed_2026);
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "dump") {
        // `-- dump more 34`: one scene's request, for `pursuit plan --request`
        let set = if let Some(seed) = seed_arg(&args) {
            crate::scenes(40, seed)
        } else if args.get(i + 1).map(String::as_str) == Some("more") {
            crate::scenes(40, MORE_SEED)
        } else {
            scenes
        };
        let k: usize = args
            .iter()
            .skip(i + 1)
            .find_map(|a| a.parse().ok())
            .unwrap_or(0);
        match set.get(k) {
            Some((c, _)) if args.iter().any(|a| a == "reference") => {
                // `-- dump more 34 reference`: the reference's nodes as a trajectory
                let r = reference_plan(c);
                let pts: Vec<_> = r
                    .nodes
                    .iter()
                    .map(|(t, x, y)| serde_json::json!({"t": t, "x": x, "y": y}))
                    .collect();
                println!(
                    "{}",
                    serde_json::json!({"t_reference": r.t, "trajectory": pts})
                );
            }
            Some((_, req)) => println!("{}", serde_json::to_string_pretty(req).expect("json")),
            None => eprintln!("no scene {k} (the set has {})", set.len()),
        }
        return;
    }
    println!("load (1 / 5 / 15 min) before: {}", load_average());
    if std::env::args().any(|a| a == "profile") {
        let cases: Vec<Case> = scenes.iter().map(|s| s.0.clone()).collect();
        profile(&cases);
        return;
    }
    if std::env::args().any(|a| a == "sweep") {
        let cases: Vec<Case> = scenes.iter().map(|s| s.0.clone()).collect();
        qp_sweep(&cases);
        return;
    }
    if let Some(seed) = seed_arg(&args) {
        // `-- seed=0x5eed2028 [count]`: the closed-loop table on scenes never tuned on
        let count = args.iter().find_map(|a| a.parse().ok()).unwrap_or(40);
        optimality(
            &crate::scenes(count, seed),
            &format!("{count} scenes of seed {seed:#x}"),
        );
        return;
    }
    if args.iter().any(|a| a == "optimality") {
        closed_loop_tables(&scenes, &args);
        return;
    }
    let cases: Vec<Case> = scenes.iter().map(|s| s.0.clone()).collect();
    println!("# barrier_mpc: 20 random scenes (3–8 discs, half moving, 30 % turning targets)\n");
    println!("| N | solver | solves | p50 ms | p90 ms | p99 ms | max ms | CPU p50 ms | CPU p99 ms | plans with knots inside | knots inside | deepest m |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    let mut ratios = Vec::new();
    let clarabel = QpSettings {
        solver: QpSolver::Clarabel,
        ..QpSettings::default()
    };
    for n in [24, 50] {
        let (mut ours, mut open, stats) =
            side_by_side(&cases, n, QpSettings::default(), true, true);
        let (mut cl, _, cl_stats) = side_by_side(&cases, n, clarabel, false, true);
        let (mut plain, _, plain_stats) =
            side_by_side(&cases, n, QpSettings::default(), false, false);
        let mut q = Vec::new();
        for (name, t) in [
            ("pursuit (riccati)", &mut ours),
            ("OpEn PANOC", &mut open),
            ("pursuit (clarabel)", &mut cl),
            ("pursuit (riccati, reseed off)", &mut plain),
        ] {
            let (p50, p90, p99, max) = (
                quantile(&mut t.ms, 0.5),
                quantile(&mut t.ms, 0.9),
                quantile(&mut t.ms, 0.99),
                quantile(&mut t.ms, 1.0),
            );
            let (c50, c99) = (quantile(&mut t.cpu_ms, 0.5), quantile(&mut t.cpu_ms, 0.99));
            println!(
                "| {n} | {name} | {} | {p50:.3} | {p90:.3} | {p99:.3} | {max:.3} | {c50:.3} | {c99:.3} | {} | {} | {:.3} |",
                t.solves, t.plans_inside, t.knots, t.deepest
            );
            q.push((p50, p99, c50, c99));
        }
        ratios.push((
            n,
            q[1].0 / q[0].0,
            q[1].1 / q[0].1,
            q[1].3 / q[0].3,
            q[2].2 / q[0].2,
            q[2].3 / q[0].3,
            stats,
            cl_stats,
            (q[0].2 / q[3].2, q[0].3 / q[3].3, plain_stats),
        ));
    }
    println!(
        "\nload (1 / 5 / 15 min) after the step tables: {}",
        load_average()
    );
    println!();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    for (n, r50, r99, c99, k50, k99, stats, cl, (s50, s99, plain)) in ratios {
        println!(
            "N = {n}: OpEn/pursuit p50 {r50:.2}, p99 {r99:.2}, CPU p99 {c99:.2}; clarabel/riccati CPU p50 {k50:.2}, CPU p99 {k99:.2}; \
             riccati loop: braking steps {}, captured {}/{}, mean capture {:.3} s; clarabel loop: braking steps {}, captured {}/{}, mean capture {:.3} s",
            stats.braking,
            stats.captured,
            cases.len(),
            mean(&stats.t_capture),
            cl.braking,
            cl.captured,
            cases.len(),
            mean(&cl.t_capture),
        );
        println!(
            "N = {n}: reseed on/off CPU p50 {s50:.2}, CPU p99 {s99:.2}; reseed off loop: braking steps {}, captured {}/{}, mean capture {:.3} s",
            plain.braking,
            plain.captured,
            cases.len(),
            mean(&plain.t_capture),
        );
    }
    qp_sweep(&cases);
    if std::env::args().any(|a| a == "steps") {
        return;
    }
    closed_loop_tables(&scenes, &args);
}

/// Seed of the 40 scenes of `-- more`.
const MORE_SEED: u64 = 0x5eed_2027;

/// The closed-loop table of the 20 scenes, and with `more` of the 40 of [`MORE_SEED`].
fn closed_loop_tables(scenes: &[(Case, PlanRequest)], args: &[String]) {
    optimality(scenes, "the 20 scenes");
    if args.iter().any(|a| a == "more") {
        optimality(
            &crate::scenes(40, MORE_SEED),
            &format!("40 more scenes (seed {MORE_SEED:#x})"),
        );
    }
}

/// The `seed=<hex>` argument (`0x` optional).
fn seed_arg(args: &[String]) -> Option<u64> {
    let hex = args.iter().find_map(|a| a.strip_prefix("seed="))?;
    Some(u64::from_str_radix(hex.trim_start_matches("0x"), 16).expect("seed=<hex>"))
}

/// The closed-loop table: `plan` (default options, Riccati QPs), the same with
/// clarabel's QPs and with `options.reseed: false` against the open-loop reference,
/// with the summary line.
fn optimality(scenes: &[(Case, PlanRequest)], label: &str) {
    println!(
        "\n# closed loop (plan, default options) vs open-loop reference (100 stages): {label}\n"
    );
    println!("| scene | discs | moving | turning | status | T closed loop | T reference | ratio | min clearance | T closed loop, clarabel QPs | T closed loop, reseed off | reference starts: T s / miss m |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    let (mut rs, mut rs_c, mut rs_o) = (Vec::new(), Vec::new(), Vec::new());
    let (mut ok, mut ok_off, mut collisions, mut solver_diff) = (0, 0, 0, 0.0f64);
    for (i, (c, req)) in scenes.iter().enumerate() {
        let resp = plan(req).expect("bench plan");
        let mut req_c = req.clone();
        req_c
            .options
            .get_or_insert_with(Default::default)
            .insert("qp_solver".into(), serde_json::json!("clarabel"));
        let resp_c = plan(&req_c).expect("bench plan");
        let tc_clarabel = resp_c.metrics.t_intercept;
        let mut req_o = req.clone();
        req_o
            .options
            .get_or_insert_with(Default::default)
            .insert("reseed".into(), serde_json::json!(false));
        let resp_o = plan(&req_o).expect("bench plan");
        let tc_off = resp_o.metrics.t_intercept;
        ok_off += usize::from(resp_o.status == "intercepted");
        collisions +=
            resp.metrics.collisions + resp_c.metrics.collisions + resp_o.metrics.collisions;
        let tc = resp.metrics.t_intercept;
        if let Some((a, b)) = tc.zip(tc_clarabel) {
            solver_diff = solver_diff.max((a - b).abs() / b);
        }
        let Reference {
            t: tr,
            starts: tried,
            ..
        } = reference_plan(c);
        let ratio = tc.zip(tr).map(|(a, b)| a / b);
        if let Some(r) = ratio {
            rs.push(r);
        }
        if let Some(r) = tc_clarabel.zip(tr).map(|(a, b)| a / b) {
            rs_c.push(r);
        }
        if let Some(r) = tc_off.zip(tr).map(|(a, b)| a / b) {
            rs_o.push(r);
        }
        if resp.status == "intercepted" {
            ok += 1;
        }
        let starts: Vec<String> = tried
            .iter()
            .map(|(t, e)| format!("{t:.2}/{e:.3}"))
            .collect();
        println!(
            "| {i} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            c.obstacles.len(),
            c.obstacles
                .iter()
                .filter(|o| o.vx != 0.0 || o.vy != 0.0)
                .count(),
            c.target.turn_rate != 0.0,
            resp.status,
            tc.map_or("—".into(), |t| format!("{t:.3}")),
            tr.map_or("—".into(), |t| format!("{t:.3}")),
            ratio.map_or("—".into(), |r| format!("{r:.3}")),
            resp.metrics
                .min_clearance
                .map_or("—".into(), |m| format!("{m:.3}")),
            tc_clarabel.map_or("—".into(), |t| format!("{t:.3}")),
            tc_off.map_or("—".into(), |t| format!("{t:.3}")),
            starts.join(", "),
        );
    }
    let worst = rs.iter().copied().fold(f64::NAN, f64::max);
    let worst_c = rs_c.iter().copied().fold(f64::NAN, f64::max);
    let worst_o = rs_o.iter().copied().fold(f64::NAN, f64::max);
    println!(
        "\nintercepted {ok}/{}; collisions (all three loops) {collisions}; ratio closed loop / reference: median {:.3}, worst {:.3} ({} scenes with both); \
         clarabel loop: median {:.3}, worst {:.3}; largest |T riccati − T clarabel| / T clarabel {solver_diff:.4}; \
         reseed off: intercepted {ok_off}/{}, median {:.3}, worst {:.3} ({} scenes with both)",
        scenes.len(),
        quantile(&mut rs, 0.5),
        worst,
        rs.len(),
        quantile(&mut rs_c, 0.5),
        worst_c,
        scenes.len(),
        quantile(&mut rs_o, 0.5),
        worst_o,
        rs_o.len(),
    );
}
