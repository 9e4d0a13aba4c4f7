//! Cold-solve and warm-replan latency percentiles of the intercept solver over the
//! varied case set (named geometries + random ones,
//! [`pursuit::plan::intercept::cases`]), with each answer checked against a tight cold
//! solve (80 nodes, every start, no geometric seed, 3000 RK4 steps, tolerance 1e-10): relative
//! differences of `T` and of the cost, polish acceptance.
//!
//! Run: `cargo run --release --example intercept_percentiles [RANDOM_CASES] [SEED]
//! [--no-check] [--verbose] [--only=NAME,NAME]`; `--no-check` skips the tight reference
//! solves (e.g. to profile the solver alone under callgrind), `--verbose` prints each
//! cold solve's polish and direct reports to stderr, `--only` keeps the named cases.

use pursuit::plan::intercept::cases::{varied, warm_case};
use pursuit::plan::intercept::{solve, InterceptProblem, InterceptSolution};
use std::time::Instant;

fn timed<T>(k: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut best = f64::INFINITY;
    let mut out = None;
    for _ in 0..k {
        let s = Instant::now();
        let r = f();
        best = best.min(s.elapsed().as_secs_f64());
        out = Some(r);
    }
    (best, out.expect("k >= 1"))
}

fn tight(p: &InterceptProblem) -> Option<InterceptSolution> {
    let mut q = p.clone();
    q.settings.nodes = 80;
    q.settings.starts = 6;
    q.settings.shooting_steps = 3000;
    q.settings.tolerance = 1e-10;
    // The direct route from every start: independent of the geometric seed.
    q.settings.seed = false;
    solve(&q).ok()
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-12)
}

fn pct(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    let i = ((v.len() as f64 - 1.0) * q).round() as usize;
    v[i.min(v.len() - 1)]
}

fn main() {
    let mut args: Vec<String> = std::env::args().collect();
    let check = !args.iter().any(|a| a == "--no-check");
    let verbose = args.iter().any(|a| a == "--verbose");
    let only: Option<Vec<String>> = args
        .iter()
        .find_map(|a| a.strip_prefix("--only="))
        .map(|l| l.split(',').map(str::to_string).collect());
    args.retain(|a| a != "--no-check" && a != "--verbose" && !a.starts_with("--only="));
    let count = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(24);
    let seed = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(11);
    let mut cases = varied(count, seed);
    if let Some(only) = &only {
        cases.retain(|(name, _)| only.contains(name));
    }
    let (mut cold_t, mut warm_t) = (Vec::new(), Vec::new());
    let (mut polished, mut warm_ok, mut n_warm) = (0, 0, 0);
    let (mut worst_cold, mut worst_warm) = (0.0_f64, 0.0_f64);
    println!(
        "{:<18} {:>9} {:>9} {:>9} {:>10} {:>10} {:>10} {:>10} {:>7}",
        "case", "cold ms", "warm ms", "T (s)", "dT cold", "dJ cold", "dT warm", "dJ warm", "status"
    );
    for (name, p) in &cases {
        eprintln!("CASE {name} cold");
        let (tc, cold) = timed(3, || solve(p).ok());
        let Some(cold) = cold else { continue };
        if verbose {
            eprintln!(
                "{name}: polish {}\n  direct {}",
                cold.solver["polish"], cold.solver["direct"]
            );
        }
        cold_t.push(tc);
        if cold.solver["polished"] == true {
            polished += 1;
        }
        let reference = if check { tight(p) } else { None };
        let (mut d_tc, mut d_jc) = (f64::NAN, f64::NAN);
        if let (Some(r), Some(t), Some(tr)) = (
            &reference,
            cold.t_intercept,
            reference.as_ref().and_then(|r| r.t_intercept),
        ) {
            d_tc = rel(t, tr);
            d_jc = rel(cold.cost.total, r.cost.total);
            if verbose {
                eprintln!(
                    "{name}: cold T {t:.6} cost {:.8e}; tight T {tr:.6} cost {:.8e} (polished {}, best start {}, starts {})",
                    cold.cost.total, r.cost.total, r.solver["polished"],
                    r.solver["direct"]["best_start"], r.solver["direct"]["starts"]
                );
            }
            worst_cold = worst_cold.max(d_tc).max(d_jc);
        }
        let (mut tw, mut d_tw, mut d_jw) = (f64::NAN, f64::NAN, f64::NAN);
        let mut warm_flag = false;
        eprintln!("CASE {name} warm");
        if let Ok(Some(w)) = warm_case(p, 0.1, 0.01, 7) {
            let input = w.input();
            let (t, sol) = timed(5, || w.replanner.clone().solve(&input).ok());
            tw = t;
            warm_t.push(t);
            n_warm += 1;
            if let Some(s) = sol {
                if verbose {
                    eprintln!("{name}: warm {}", s.solver["warm"]);
                }
                if s.solver["warm"]["accepted"] == true {
                    warm_ok += 1;
                    warm_flag = true;
                }
                let reference = if check { tight(&w.problem) } else { None };
                if let (Some(r), Some(ts)) = (reference, s.t_intercept) {
                    if let Some(tr) = r.t_intercept {
                        d_tw = rel(ts, tr);
                        d_jw = rel(s.cost.total, r.cost.total);
                        if verbose {
                            eprintln!(
                                "{name}: warm T {ts:.6} cost {:.8e}; tight T {tr:.6} cost {:.8e}",
                                s.cost.total, r.cost.total
                            );
                        }
                        worst_warm = worst_warm.max(d_tw).max(d_jw);
                    }
                }
            }
        }
        // d: direct converged, p: polished, w: warm start accepted.
        let flags = format!(
            "{}{}{}",
            if cold.solver["direct"]["converged"] == true {
                "d"
            } else {
                "-"
            },
            if cold.solver["polished"] == true {
                "p"
            } else {
                "-"
            },
            if warm_flag { "w" } else { "-" },
        );
        println!(
            "{:<18} {:>9.3} {:>9.3} {:>9.3} {:>10.2e} {:>10.2e} {:>10.2e} {:>10.2e} {:>7}",
            name,
            tc * 1e3,
            tw * 1e3,
            cold.t_intercept.unwrap_or(f64::NAN),
            d_tc,
            d_jc,
            d_tw,
            d_jw,
            flags
        );
    }
    let n = cold_t.len();
    println!();
    println!(
        "cold solve  ({n} cases): p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms; polish accepted {polished}/{n}",
        pct(&mut cold_t, 0.5) * 1e3,
        pct(&mut cold_t, 0.99) * 1e3,
        pct(&mut cold_t, 1.0) * 1e3
    );
    if !warm_t.is_empty() {
        println!(
            "warm replan ({n_warm} cases): p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms; warm start accepted {warm_ok}/{n_warm}",
            pct(&mut warm_t, 0.5) * 1e3,
            pct(&mut warm_t, 0.99) * 1e3,
            pct(&mut warm_t, 1.0) * 1e3
        );
    }
    println!(
        "largest relative difference to the tight cold solve (T or cost): cold {worst_cold:.2e}, warm {worst_warm:.2e}"
    );
}
