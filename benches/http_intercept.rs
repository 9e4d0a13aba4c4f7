//! Benchmark `http_intercept`: latency of `POST /v1/intercept-time` as a client meets
//! it — the real service and router on a loopback listener (in-process), one
//! keep-alive HTTP connection (reqwest), JSON in and out — per named case, and
//! p50 / p99 over the varied case set ([`pursuit::plan::intercept::cases`]) printed as
//! a table.
//!
//! Run: `cargo bench --bench http_intercept`.

use criterion::{criterion_group, criterion_main, Criterion};
use pursuit::plan::intercept::cases::{named, varied};
use pursuit::plan::intercept::InterceptProblem;
use pursuit::service::http::router;
use pursuit::service::{Service, ServiceConfig};
use serde_json::{json, Value};
use std::time::Instant;

fn body(p: &InterceptProblem) -> Value {
    let mut b = json!({
        "pursuer": {"x": p.pursuer.x, "y": p.pursuer.y, "theta": p.pursuer.theta},
        "limits": {"v_max": p.limits.v_max, "omega_max": p.limits.omega_max},
        "target": {"x": p.target.x, "y": p.target.y, "vx": p.target.vx, "vy": p.target.vy,
                   "turn_rate": p.target.turn_rate},
        "weights": {"wt": p.weights.wt, "wd": p.weights.wd, "wv": p.weights.wv},
    });
    if let Some(h) = p.horizon {
        b["horizon"] = json!(h);
    }
    b
}

fn bench(c: &mut Criterion) {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let (service, url, stop) = rt.block_on(async {
        let service = Service::open(ServiceConfig::default())
            .await
            .expect("service");
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind");
        let addr = listener.local_addr().expect("addr");
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let app = router(service.clone());
        tokio::spawn(async move {
            let _ = axum::serve(listener, app)
                .with_graceful_shutdown(async {
                    let _ = rx.await;
                })
                .await;
        });
        (service, format!("http://{addr}/v1/intercept-time"), tx)
    });
    let client = reqwest::Client::new();
    let post = |b: &Value| {
        rt.block_on(async {
            let r = client.post(&url).json(b).send().await.expect("sent");
            assert!(r.status().is_success(), "{}", r.status());
            r.bytes().await.expect("body").len()
        })
    };

    let mut group = c.benchmark_group("http_intercept_time");
    group.sample_size(10);
    for (name, p) in named() {
        let b = body(&p);
        group.bench_function(name.as_str(), |bn| bn.iter(|| post(&b)));
    }
    group.finish();

    let mut times: Vec<f64> = varied(24, 11)
        .iter()
        .map(|(_, p)| {
            let b = body(p);
            post(&b); // the first request of a body opens the connection / warms up
            let s = Instant::now();
            post(&b);
            s.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    let q = |x: f64| times[((times.len() as f64 - 1.0) * x).round() as usize] * 1e3;
    eprintln!(
        "\nPOST /v1/intercept-time over keep-alive HTTP, {} varied cases: p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms",
        times.len(),
        q(0.5),
        q(0.99),
        q(1.0)
    );

    let _ = stop.send(());
    rt.block_on(service.shutdown());
}

criterion_group!(benches, bench);
criterion_main!(benches);
