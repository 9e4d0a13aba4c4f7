//! Recovery from real panics, through the whole of `pursuit serve` (HTTP, Zenoh on
//! loopback, a database): a planner panic is a `503 solver-failed` problem on HTTP and
//! on the queryables, a panicking replan leaves the vehicle served, and a vehicle actor
//! that panics is restarted from the store with its plan numbering continued. The
//! panics come from the `cfg(test)`-only hooks of [`super::scheduler::test_hooks`].
//! And one time base: a mission's moving target is where it should be after the
//! vehicle's bridge (its clock) restarts and after the service restarts. And the short
//! fault-injection run of [`crate::fault_bench`] (`pursuit bench faults`).

use super::config::Settings;
use super::scheduler::test_hooks::{PANIC_T, PANIC_V_MAX};
use super::zenoh::{Keys, ZenohSettings};
use super::ServiceConfig;
use crate::fault_bench::{open_site, Bridge, FaultBenchArgs, InProcessService};
use crate::wire::Plan;
use serde_json::{json, Value};
use std::time::Duration;

const WAIT: Duration = Duration::from_secs(30);

struct Serve {
    base: String,
    client: reqwest::Client,
    site: zenoh::Session,
    port: u16,
    service: InProcessService,
    _dir: tempfile::TempDir,
}

impl Serve {
    /// `pursuit serve` on a fresh database, connected to a Zenoh router of the test
    /// (the site: it routes between clients that see only it, as the fault bench's
    /// vehicles), once its queryables answer.
    async fn start() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let (site, port) = open_site().await.unwrap();
        let settings = Settings {
            http: "127.0.0.1:0".parse().unwrap(),
            service: ServiceConfig::with_db(dir.path().join("faults.redb")),
            zenoh: ZenohSettings::loopback_connector(port),
        };
        let service = InProcessService::start(settings, &site).await.unwrap();
        Self {
            base: format!("http://{}", service.http().unwrap()),
            client: reqwest::Client::new(),
            site,
            port,
            service,
            _dir: dir,
        }
    }

    /// Stops the service (gracefully, as on SIGTERM) and starts it again on the same
    /// database and site.
    async fn restart(&mut self) {
        self.service.restart(&self.site).await.unwrap();
        self.base = format!("http://{}", self.service.http().unwrap());
    }

    async fn send(
        &self,
        method: reqwest::Method,
        path: &str,
        body: Option<&Value>,
    ) -> (u16, Value) {
        let mut req = self.client.request(method, format!("{}{path}", self.base));
        if let Some(b) = body {
            req = req.json(b);
        }
        let resp = req.send().await.unwrap();
        let status = resp.status().as_u16();
        let ct = resp
            .headers()
            .get("content-type")
            .map(|v| v.to_str().unwrap().to_string());
        let text = resp.text().await.unwrap();
        if status >= 400 {
            assert_eq!(ct.as_deref(), Some("application/problem+json"), "{text}");
        }
        (status, serde_json::from_str(&text).unwrap_or(Value::Null))
    }

    async fn metrics(&self) -> String {
        self.client
            .get(format!("{}/metrics", self.base))
            .send()
            .await
            .unwrap()
            .text()
            .await
            .unwrap()
    }

    async fn stop(mut self) {
        self.service.shutdown().await.expect("serve ends cleanly");
        self.site.close().await.unwrap();
    }
}

fn observation(t: f64, x: f64) -> Value {
    json!({"t": t, "odometry": {"v": 0.0, "omega": 0.0},
           "pose": {"x": x, "y": 0.0, "theta": 0.0}})
}

fn vehicle(v_max: f64) -> Value {
    json!({"limits": {"v_max": v_max, "omega_max": 2}, "planner": "pure-pursuit",
           "update_period": 0.1, "link_timeout": 5.0})
}

/// A target running away: no intercept while the test runs.
fn mission() -> Value {
    json!({"target": {"x": 6, "y": 1, "vx": 0.8, "vy": 0}, "obstacles": []})
}

/// Answers of a Zenoh query: the reply JSON or the error reply's problem JSON.
async fn query(session: &zenoh::Session, key: &str, body: &Value) -> Result<Value, Value> {
    let replies = session
        .get(key)
        .payload(body.to_string())
        .timeout(WAIT)
        .await
        .unwrap();
    let reply = tokio::time::timeout(WAIT, replies.recv_async())
        .await
        .expect("query timed out")
        .expect("no reply");
    match reply.result() {
        Ok(s) => Ok(serde_json::from_slice(&s.payload().to_bytes()).unwrap()),
        Err(e) => Err(serde_json::from_slice(&e.payload().to_bytes()).unwrap()),
    }
}

fn counter(metrics: &str, name: &str) -> f64 {
    metrics
        .lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok())
        .unwrap_or(0.0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn planner_panics_are_503_solver_failed_on_http_and_zenoh() {
    let s = Serve::start().await;
    let keys = Keys::new("pursuit");
    let plan = json!({"pursuer": {"x": 0, "y": 0, "theta": 0},
        "limits": {"v_max": PANIC_V_MAX, "omega_max": 2},
        "target": {"x": 3, "y": 1, "vx": 0, "vy": 0.2}, "planner": "pure-pursuit"});
    let intercept = json!({"pursuer": {"x": 0, "y": 0, "theta": 0},
        "limits": {"v_max": PANIC_V_MAX, "omega_max": 2},
        "target": {"x": 2, "y": 0, "vx": 0, "vy": 0}});
    for (path, key, body) in [
        ("/v1/plan", keys.plan_query(), &plan),
        ("/v1/intercept-time", keys.intercept_query(), &intercept),
    ] {
        let (status, problem) = s.send(reqwest::Method::POST, path, Some(body)).await;
        assert_eq!(status, 503, "{path}: {problem}");
        assert_eq!(problem["code"], "solver-failed", "{problem}");
        assert!(problem["detail"]
            .as_str()
            .unwrap()
            .contains("injected planner panic"));
        let over_zenoh = query(&s.site, &key, body).await.unwrap_err();
        assert_eq!(over_zenoh["status"], 503, "{over_zenoh}");
        assert_eq!(over_zenoh["code"], "solver-failed");
        // The service goes on solving: the same request without the panic.
        let mut fine = body.clone();
        fine["limits"]["v_max"] = json!(1.0);
        let (status, answer) = s.send(reqwest::Method::POST, path, Some(&fine)).await;
        assert_eq!(status, 200, "{answer}");
        query(&s.site, &key, &fine)
            .await
            .expect("an answer over Zenoh");
    }
    // The request (a 164–280 MB answer before the step limit): refused alike on
    // both transports, naming the option.
    let huge = json!({"pursuer": {"x": 0, "y": 0, "theta": 0},
        "limits": {"v_max": 1, "omega_max": 2}, "target": {"x": 5, "y": 0, "vx": 3, "vy": 0},
        "planner": "pure-pursuit", "options": {"dt": 0.0001, "time_limit": 3600}});
    let (status, over_http) = s.send(reqwest::Method::POST, "/v1/plan", Some(&huge)).await;
    assert_eq!(status, 422);
    assert_eq!(over_http["field"], "options.time_limit", "{over_http}");
    let over_zenoh = query(&s.site, &keys.plan_query(), &huge).await.unwrap_err();
    assert_eq!(over_zenoh, over_http);
    s.stop().await;
}

/// Posts observations of a vehicle at rest from `t` on, one per 0.1 s of vehicle time
/// (and of wall time), until `done` holds for the answer's plan; the last `t` and plan.
async fn observe_until(
    s: &Serve,
    id: &str,
    mut t: f64,
    done: impl Fn(&Value) -> bool,
) -> (f64, Value) {
    let path = format!("/v1/vehicles/{id}/observations");
    let started = tokio::time::Instant::now();
    loop {
        assert!(started.elapsed() < WAIT, "timed out waiting at t = {t}");
        let (status, reply) = s
            .send(reqwest::Method::POST, &path, Some(&observation(t, 0.0)))
            .await;
        assert_eq!(status, 200, "{reply}");
        if done(&reply["plan"]) {
            return (t, reply["plan"].clone());
        }
        t += 0.1;
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_panicking_replan_or_actor_leaves_the_vehicle_served_over_http() {
    let s = Serve::start().await;
    use reqwest::Method;
    // Replans panic for this vehicle: it is still answered, its failure shown, and a
    // working configuration brings plans.
    assert_eq!(
        s.send(Method::PUT, "/v1/vehicles/r2", Some(&vehicle(PANIC_V_MAX)))
            .await
            .0,
        201
    );
    assert_eq!(
        s.send(Method::PUT, "/v1/vehicles/r2/mission", Some(&mission()))
            .await
            .0,
        200
    );
    let mut t = 0.0;
    for _ in 0..5 {
        let (status, _) = s
            .send(
                Method::POST,
                "/v1/vehicles/r2/observations",
                Some(&observation(t, 0.0)),
            )
            .await;
        assert_eq!(status, 200);
        t += 0.1;
    }
    let (_, view) = s.send(Method::GET, "/v1/vehicles/r2", None).await;
    let failure = view["last_failure"].as_str().unwrap_or_default();
    assert!(failure.contains("injected planner panic"), "{view}");
    assert!(view.get("plan").is_none(), "{view}");
    assert!(s.metrics().await.contains("outcome=\"internal\""));
    assert_eq!(
        s.send(Method::PUT, "/v1/vehicles/r2", Some(&vehicle(1.0)))
            .await
            .0,
        200
    );
    let (_, plan) = observe_until(&s, "r2", t, |p| p["mode"] == "tracking").await;
    assert!(plan["seq"].as_u64().unwrap() >= 1);

    // The actor of r1 panics on one observation: that one is answered 503, the next
    // ones are served by a restarted actor, with its mission from the store and a plan
    // numbered after the last one.
    assert_eq!(
        s.send(Method::PUT, "/v1/vehicles/r1", Some(&vehicle(1.0)))
            .await
            .0,
        201
    );
    assert_eq!(
        s.send(Method::PUT, "/v1/vehicles/r1/mission", Some(&mission()))
            .await
            .0,
        200
    );
    let (t, before) = observe_until(&s, "r1", 0.0, |p| p["mode"] == "tracking").await;
    let seq = before["seq"].as_u64().unwrap();
    let (status, problem) = s
        .send(
            Method::POST,
            "/v1/vehicles/r1/observations",
            Some(&observation(PANIC_T, 0.0)),
        )
        .await;
    assert_eq!(
        (status, problem["code"].as_str()),
        (503, Some("unavailable"))
    );
    let (_, after) = observe_until(&s, "r1", t + 0.1, |p| {
        p["seq"].as_u64().is_some_and(|k| k > seq) && p["mode"] == "tracking"
    })
    .await;
    assert!(after["t0"].as_f64().unwrap() > before["t0"].as_f64().unwrap());
    let (status, view) = s.send(Method::GET, "/v1/vehicles/r1", None).await;
    assert_eq!(status, 200);
    assert_eq!(view["mission"]["target"]["vx"], 0.8, "{view}");
    assert_eq!(view["link"], "up");
    let metrics = s.metrics().await;
    assert_eq!(
        counter(&metrics, "pursuit_actor_restarts_total"),
        1.0,
        "{metrics}"
    );
    // The other vehicle was not touched.
    let (_, r2) = s.send(Method::GET, "/v1/vehicles/r2", None).await;
    assert_eq!(r2["mode"], "tracking");
    s.stop().await;
}

/// Puts observations at 10 Hz (vehicle time from `t`) until a plan satisfying `done`
/// arrives on `plans`.
async fn zenoh_until(
    publisher: &zenoh::pubsub::Publisher<'_>,
    plans: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    t: &mut f64,
    done: impl Fn(&Plan) -> bool,
) -> Plan {
    let started = tokio::time::Instant::now();
    loop {
        assert!(started.elapsed() < WAIT, "timed out at t = {t}");
        publisher
            .put(observation(*t, 0.0).to_string())
            .await
            .unwrap();
        *t += 0.1;
        tokio::time::sleep(Duration::from_millis(100)).await;
        while let Ok(Some(sample)) = plans.try_recv() {
            let p: Plan = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
            if done(&p) {
                return p;
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_panicking_actor_is_restarted_for_a_vehicle_on_zenoh() {
    let s = Serve::start().await;
    let keys = Keys::new("pursuit");
    let plans = s.site.declare_subscriber(keys.plan("z1")).await.unwrap();
    assert_eq!(
        s.send(reqwest::Method::PUT, "/v1/vehicles/z1", Some(&vehicle(1.0)))
            .await
            .0,
        201
    );
    assert_eq!(
        s.send(
            reqwest::Method::PUT,
            "/v1/vehicles/z1/mission",
            Some(&mission())
        )
        .await
        .0,
        200
    );
    let publisher = s
        .site
        .declare_publisher(keys.observations("z1"))
        .await
        .unwrap();
    let mut t = 0.0;
    let before = zenoh_until(&publisher, &plans, &mut t, |p| p.mode == "tracking").await;
    publisher
        .put(observation(PANIC_T, 0.0).to_string())
        .await
        .unwrap();
    let after = zenoh_until(&publisher, &plans, &mut t, |p| {
        p.seq > before.seq && p.mode == "tracking"
    })
    .await;
    assert!(after.t0 > before.t0);
    let metrics = s.metrics().await;
    assert_eq!(
        counter(&metrics, "pursuit_actor_restarts_total"),
        1.0,
        "{metrics}"
    );
    s.stop().await;
}

/// Unix time now (s).
fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// A real-time simulated vehicle with ideal sensors (its clock from 0, as a freshly
/// started bridge) on a session of its own connected to the site; stop it with
/// [`Bridge::kill`] (its session closes: its liveliness token goes).
async fn start_vehicle(s: &Serve, id: &str) -> Bridge {
    let params = crate::sim::SimParams {
        sensors: crate::sim::SensorParams::ideal(),
        ..crate::sim::SimParams::default()
    };
    let start = crate::model::State::at_rest(0.0, 0.0, 0.0);
    Bridge::start(s.port, 0, id, params, start, 5, std::sync::Arc::default())
        .await
        .unwrap()
}

/// The mission target of the tests: from (3, 2) at 0.4 m/s along x.
const TARGET: (f64, f64, f64) = (3.0, 2.0, 0.4);

/// Polls the vehicle until `ready` holds for its view; how far the service's placement
/// of the mission target is from where it truly is now (accepted at Unix time
/// `accepted`), with the view.
async fn target_error(
    s: &Serve,
    id: &str,
    accepted: f64,
    ready: impl Fn(&Value) -> bool,
) -> (f64, Value) {
    let started = tokio::time::Instant::now();
    let mut last = Value::Null;
    loop {
        assert!(
            started.elapsed() < WAIT,
            "timed out waiting for {id}: {last}"
        );
        let (status, view) = s
            .send(reqwest::Method::GET, &format!("/v1/vehicles/{id}"), None)
            .await;
        assert_eq!(status, 200, "{view}");
        let now = unix_now();
        if ready(&view) && view["target"]["x"].is_number() {
            let x = view["target"]["x"].as_f64().unwrap();
            let y = view["target"]["y"].as_f64().unwrap();
            let truth = TARGET.0 + TARGET.2 * (now - accepted);
            return ((x - truth).hypot(y - TARGET.1), view);
        }
        last = view;
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Largest error (m) of the target's placement: the age of the latest estimate (one
/// control period, 0.02 s) and the loopback latencies, at 0.4 m/s, with margin for a
/// loaded machine. Without the absolute time base the error after a restart is the
/// target's travel since its mission was accepted (over 1 m here).
const TARGET_TOLERANCE: f64 = 0.15;

fn target_mission() -> Value {
    json!({"target": {"x": TARGET.0, "y": TARGET.1, "vx": TARGET.2, "vy": 0}})
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_moving_target_is_where_it_should_be_after_a_bridge_restart() {
    use reqwest::Method;
    let s = Serve::start().await;
    let (status, _) = s
        .send(Method::PUT, "/v1/vehicles/b1", Some(&vehicle(1.0)))
        .await;
    assert_eq!(status, 201);
    let accepted = unix_now();
    let (status, stored) = s
        .send(
            Method::PUT,
            "/v1/vehicles/b1/mission",
            Some(&target_mission()),
        )
        .await;
    assert_eq!(status, 200);
    let t_unix = stored["t_unix"].as_f64().expect("stamped at acceptance");
    assert!((t_unix - accepted).abs() < 0.5, "{stored}");
    let bridge = start_vehicle(&s, "b1").await;
    let (before, view) = target_error(&s, "b1", accepted, |v| v["plan"]["seq"].is_u64()).await;
    assert!(
        before < TARGET_TOLERANCE,
        "before the restart: {before} m off; {view}"
    );
    // Two seconds on: the new bridge's clock (from 0) is told apart by its `t`.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let (_, view) = s.send(Method::GET, "/v1/vehicles/b1", None).await;
    let seq = view["plan"]["seq"].as_u64().unwrap();
    let old_t = view["estimate"]["t"].as_f64().unwrap();
    assert!(old_t > 1.5, "{view}");
    // The bridge dies; a new one starts 1.5 s later with its clock at 0 again.
    bridge.kill().await;
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let bridge = start_vehicle(&s, "b1").await;
    let (after, view) = target_error(&s, "b1", accepted, |v| {
        v["link"] == "up"
            && v["plan"]["seq"].as_u64().is_some_and(|k| k > seq)
            && v["estimate"]["t"].as_f64().is_some_and(|t| t < old_t)
    })
    .await;
    println!("target placement error: {before:.3} m before, {after:.3} m after the bridge restart");
    assert!(
        after < TARGET_TOLERANCE,
        "after the bridge restart: {after} m off; {view}"
    );
    bridge.kill().await;
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_moving_target_is_where_it_should_be_after_a_service_restart() {
    use reqwest::Method;
    let mut s = Serve::start().await;
    let (status, _) = s
        .send(Method::PUT, "/v1/vehicles/s1", Some(&vehicle(1.0)))
        .await;
    assert_eq!(status, 201);
    let accepted = unix_now();
    let (status, _) = s
        .send(
            Method::PUT,
            "/v1/vehicles/s1/mission",
            Some(&target_mission()),
        )
        .await;
    assert_eq!(status, 200);
    let bridge = start_vehicle(&s, "s1").await;
    let (before, view) = target_error(&s, "s1", accepted, |v| v["plan"]["seq"].is_u64()).await;
    assert!(
        before < TARGET_TOLERANCE,
        "before the restart: {before} m off; {view}"
    );
    tokio::time::sleep(Duration::from_millis(1000)).await;
    // The service restarts on its database; the vehicle (its clock) runs on.
    s.restart().await;
    let (after, view) = target_error(&s, "s1", accepted, |v| {
        v["link"] == "up" && v["plan"]["seq"].is_u64()
    })
    .await;
    println!(
        "target placement error: {before:.3} m before, {after:.3} m after the service restart"
    );
    assert!(
        after < TARGET_TOLERANCE,
        "after the service restart: {after} m off; {view}"
    );
    assert!(view["mission"]["t_unix"].is_number(), "{view}");
    bridge.kill().await;
    s.stop().await;
}

/// Issue 13 item 7 as a short test: `pursuit bench faults` ([`crate::fault_bench`]) with
/// 3 vehicles, one phase per fault (`PURSUIT_FAULT_PHASE` seconds each, default 4; the
/// system runs on real clocks): a subscriber stalls, a bridge is killed and restarted,
/// the service restarts on its database, a vehicle's link drops silently (only the link
/// timeout can tell) and a link is reset. No stale plan executed, no registration
/// lost, `stopped` within the link timeout (+ 0.1 s) of each fault, no observation
/// through a cut, every vehicle braking and driving again. Prints the tables
/// (`--nocapture`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fault_injection_run() {
    let phase = std::env::var("PURSUIT_FAULT_PHASE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(4.0);
    let args = FaultBenchArgs {
        vehicles: 3,
        minutes: 0.0,
        phase,
        outage: 1.5,
        link_timeout: 1.0,
        update_period: 0.1,
        planner: "pure-pursuit".into(),
        json: false,
    };
    let report = crate::fault_bench::run_bench(&args).await.unwrap();
    println!("{}", report.summary().render());
    println!("{}", report.detail().render());
    assert_eq!(report.occurrences.len(), 5);
    assert!(report.ticks > 0 && report.plans_seen > 0, "{report:?}");
    let violations = report.violations();
    assert!(violations.is_empty(), "{violations:#?}");
    // The dropped link really was cut, and only the link timeout noticed it.
    let dropped = &report.occurrences[3];
    assert_eq!(dropped.observations_through_cut, Some(0));
    let stopped = dropped.stopped_after.unwrap();
    assert!(stopped > 0.5 * args.link_timeout, "{dropped:?}");
    assert_eq!(
        dropped.brake_reason.as_deref(),
        Some("stale"),
        "{dropped:?}"
    );
}
