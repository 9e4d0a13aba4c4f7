//! Recovery from real panics, through the whole of `pursuit serve` (HTTP, Zenoh on
//! loopback, a database): a planner panic is a `503 solver-failed` problem on HTTP and
//! on the queryables, a panicking replan leaves the vehicle served, and a vehicle actor
//! that panics is restarted from the store with its plan numbering continued. The
//! panics come from the `cfg(test)`-only hooks of [`super::scheduler::test_hooks`].
//! And one time base: a mission's moving target is where it should be after the
//! vehicle's bridge (its clock) restarts and after the service restarts.

use super::config::Settings;
use super::scheduler::test_hooks::{PANIC_T, PANIC_V_MAX};
use super::server::serve_on;
use super::zenoh::{free_loopback_port, Keys, ZenohSettings};
use super::ServiceConfig;
use crate::wire::Plan;
use serde_json::{json, Value};
use std::time::Duration;

const WAIT: Duration = Duration::from_secs(30);

struct Serve {
    base: String,
    client: reqwest::Client,
    site: zenoh::Session,
    port: u16,
    settings: Settings,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<anyhow::Result<()>>,
    _dir: tempfile::TempDir,
}

impl Serve {
    /// `pursuit serve` on a fresh database, connected to a Zenoh session of the test
    /// (listening on a free loopback port).
    async fn start() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let port = free_loopback_port().unwrap();
        // A router: it routes between peers that see only it (the fault run's vehicles).
        let site = ZenohSettings {
            mode: Some(super::config::zenoh_settings::ZenohMode::Router),
            ..ZenohSettings::loopback_listener(port)
        }
        .open()
        .await
        .unwrap();
        let settings = Settings {
            http: "127.0.0.1:0".parse().unwrap(),
            service: ServiceConfig::with_db(dir.path().join("faults.redb")),
            zenoh: ZenohSettings::loopback_connector(port),
        };
        let (base, stop, task) = Self::spawn(settings.clone()).await;
        let serve = Self {
            base,
            client: reqwest::Client::new(),
            site,
            port,
            settings,
            stop: Some(stop),
            task,
            _dir: dir,
        };
        serve.until_queryable().await;
        serve
    }

    async fn spawn(
        settings: Settings,
    ) -> (
        String,
        tokio::sync::oneshot::Sender<()>,
        tokio::task::JoinHandle<anyhow::Result<()>>,
    ) {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let base = format!("http://{}", listener.local_addr().unwrap());
        let (stop, rx) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(serve_on(listener, settings, async move {
            let _ = rx.await;
        }));
        (base, stop, task)
    }

    /// Until the service's queryables are reachable over the site session.
    async fn until_queryable(&self) {
        let key = Keys::new("pursuit").plan_query();
        let started = tokio::time::Instant::now();
        loop {
            let replies = self.site.get(&key).payload("{}").await.unwrap();
            if tokio::time::timeout(WAIT, replies.recv_async())
                .await
                .is_ok_and(|r| r.is_ok())
            {
                break;
            }
            assert!(
                started.elapsed() < WAIT,
                "the service's queryables never came up"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Stops the service (gracefully, as on SIGTERM) and starts it again on the same
    /// database and site.
    async fn restart(&mut self) {
        let _ = self.stop.take().unwrap().send(());
        (&mut self.task).await.unwrap().expect("serve ends cleanly");
        let (base, stop, task) = Self::spawn(self.settings.clone()).await;
        (self.base, self.stop, self.task) = (base, Some(stop), task);
        self.until_queryable().await;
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
        let _ = self.stop.take().unwrap().send(());
        self.task.await.unwrap().expect("serve ends cleanly");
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
    // The issue's request (a 164–280 MB answer before the step limit): refused alike on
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

/// A real-time simulated vehicle (its clock from 0, as a freshly started bridge) on a
/// session of its own connected to the site; stop it by aborting the task and closing
/// the session (its liveliness token goes).
async fn start_vehicle(
    s: &Serve,
    id: &str,
) -> (
    zenoh::Session,
    tokio::task::JoinHandle<anyhow::Result<crate::vehicle::link::LinkStats>>,
) {
    fault_vehicle(s.port, id, std::sync::Arc::default()).await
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
    let (session, task) = start_vehicle(&s, "b1").await;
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
    task.abort();
    let _ = task.await;
    session.close().await.unwrap();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let (session, task) = start_vehicle(&s, "b1").await;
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
    task.abort();
    let _ = task.await;
    session.close().await.unwrap();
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
    let (session, task) = start_vehicle(&s, "s1").await;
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
    task.abort();
    let _ = task.await;
    session.close().await.unwrap();
    s.stop().await;
}

/// A TCP relay for one Zenoh link that can stop reading what goes to its client (a
/// subscriber that stops reading). Returns its port and the switch.
async fn relay(upstream: u16) -> (u16, std::sync::Arc<std::sync::atomic::AtomicBool>) {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    let stall = Arc::new(AtomicBool::new(false));
    let stall2 = stall.clone();
    tokio::spawn(async move {
        while let Ok((client, _)) = listener.accept().await {
            let Ok(server) = tokio::net::TcpStream::connect(("127.0.0.1", upstream)).await else {
                return;
            };
            let (cr, cw) = client.into_split();
            let (sr, sw) = server.into_split();
            let pump = |mut r: tokio::net::tcp::OwnedReadHalf,
                        mut w: tokio::net::tcp::OwnedWriteHalf,
                        stall: Option<Arc<AtomicBool>>| async move {
                let mut buf = vec![0u8; 16 * 1024];
                loop {
                    if stall.as_ref().is_some_and(|s| s.load(Ordering::Relaxed)) {
                        tokio::time::sleep(Duration::from_millis(20)).await;
                        continue;
                    }
                    match tokio::time::timeout(Duration::from_millis(20), r.read(&mut buf)).await {
                        Ok(Ok(0)) | Ok(Err(_)) => return,
                        Ok(Ok(n)) => {
                            if w.write_all(&buf[..n]).await.is_err() {
                                return;
                            }
                        }
                        Err(_) => {}
                    }
                }
            };
            tokio::spawn(pump(cr, sw, None));
            tokio::spawn(pump(sr, cw, Some(stall2.clone())));
        }
    });
    (port, stall)
}

/// A client of the router at `tcp/127.0.0.1:{port}`: its only path, so a relay there
/// really is its link.
async fn isolated_peer(port: u16) -> zenoh::Session {
    let config = zenoh::Config::from_json5(&format!(
        r#"{{mode: "client", connect: {{endpoints: ["tcp/127.0.0.1:{port}"]}},
            scouting: {{multicast: {{enabled: false}}}}}}"#
    ))
    .unwrap();
    zenoh::open(config).await.unwrap()
}

/// What one vehicle of the fault run counts at each control tick.
#[derive(Default)]
struct TickCounters {
    ticks: std::sync::atomic::AtomicU64,
    /// Ticks that tracked (no brake) a plan past its `valid_until` plus the watchdog's
    /// grace: a stale plan executed.
    stale_executed: std::sync::atomic::AtomicU64,
}

/// A real-time simulated vehicle of the fault run, connected to `port` (the site or a
/// relay), counting into `counters`.
async fn fault_vehicle(
    port: u16,
    id: &str,
    counters: std::sync::Arc<TickCounters>,
) -> (
    zenoh::Session,
    tokio::task::JoinHandle<anyhow::Result<crate::vehicle::link::LinkStats>>,
) {
    use crate::vehicle::{
        link, Autopilot, AutopilotConfig, DeadReckoning, DeadReckoningConfig, LinkOptions,
        SimulatedRobot, Vehicle,
    };
    use std::sync::atomic::Ordering;
    let session = isolated_peer(port).await;
    let params = crate::sim::SimParams {
        sensors: crate::sim::SensorParams::ideal(),
        ..crate::sim::SimParams::default()
    };
    let options = LinkOptions::new(id);
    let sess = session.clone();
    let grace = AutopilotConfig::default().watchdog.grace;
    let task = tokio::spawn(async move {
        let mut v = Vehicle::new(
            SimulatedRobot::new(params, crate::model::State::at_rest(0.0, 0.0, 0.0), 5, 0.0),
            Box::new(DeadReckoning::new(DeadReckoningConfig {
                geometry: params.geometry,
                ..DeadReckoningConfig::default()
            })),
            Autopilot::new(AutopilotConfig::default()),
        );
        link::run(
            &sess,
            &options,
            &mut v,
            std::future::pending::<()>(),
            move |tick| {
                counters.ticks.fetch_add(1, Ordering::Relaxed);
                let stale = tick
                    .plan
                    .is_some_and(|p| tick.t > p.valid_until + grace + 1e-9);
                if tick.command.brake.is_none() && stale {
                    counters.stale_executed.fetch_add(1, Ordering::Relaxed);
                }
                std::ops::ControlFlow::Continue(())
            },
        )
        .await
    });
    (session, task)
}

type PlanLog = std::sync::Arc<std::sync::Mutex<Vec<(String, u64, String, tokio::time::Instant)>>>;

/// The first plan of `id` in `mode` logged at or after `after`: its arrival. `mode`
/// `moving` is any plan that drives (not `stopped` nor `infeasible`).
async fn logged(
    log: &PlanLog,
    id: &str,
    mode: &str,
    after: tokio::time::Instant,
) -> tokio::time::Instant {
    let started = tokio::time::Instant::now();
    loop {
        if let Some(at) = log
            .lock()
            .unwrap()
            .iter()
            .find(|(v, _, m, at)| {
                let fits = m == mode || (mode == "moving" && m != "stopped" && m != "infeasible");
                v == id && fits && *at >= after
            })
            .map(|e| e.3)
        {
            return at;
        }
        if started.elapsed() >= WAIT {
            let log = log.lock().unwrap();
            let tail: Vec<_> = log
                .iter()
                .filter(|e| e.0 == id)
                .rev()
                .take(8)
                .map(|(_, seq, m, at)| (*seq, m.clone(), at.saturating_duration_since(after)))
                .collect();
            panic!("no `{mode}` plan of {id}; its last plans: {tail:?}");
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// Issue 13 item 7, in part: a fleet tracking in real time (the system runs on real
/// clocks, so simulated time runs at wall-clock rate: `PURSUIT_FAULT_PHASE` seconds per
/// phase, default 4, about 30 s in all, not minutes) while a subscriber stalls, a
/// bridge is killed and restarted and the service restarts on its database. A dropped
/// link is not in it: cutting a TCP relay under a vehicle's session did not stop its
/// observations reaching the service (cause not found). Prints the table of plans, stale plans
/// executed, registrations and time to `stopped` per fault (`--nocapture`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fault_injection_run() {
    use reqwest::Method;
    use std::sync::atomic::Ordering;
    use std::sync::{Arc, Mutex};
    use tokio::time::Instant;
    let phase = Duration::from_secs_f64(
        std::env::var("PURSUIT_FAULT_PHASE")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(4.0),
    );
    let link_timeout = 1.0;
    let run_start = Instant::now();
    let mut s = Serve::start().await;
    let keys = Keys::new("pursuit");
    let log: PlanLog = Arc::new(Mutex::new(Vec::new()));
    let _plans = {
        let (log, keys2) = (log.clone(), keys.clone());
        s.site
            .declare_subscriber(keys.all_vehicles("plan"))
            .callback(move |sample| {
                let Some(id) = keys2.vehicle_id(sample.key_expr().as_str()) else {
                    return;
                };
                if let Ok(p) = serde_json::from_slice::<Plan>(&sample.payload().to_bytes()) {
                    log.lock()
                        .unwrap()
                        .push((id.to_string(), p.seq, p.mode, Instant::now()));
                }
            })
            .await
            .unwrap()
    };
    // A peer subscribed to everything through a relay that can stop reading.
    let (stall_port, stall) = relay(s.port).await;
    let stalled_peer = isolated_peer(stall_port).await;
    let _stalled_sub = stalled_peer
        .declare_subscriber("pursuit/**")
        .callback(|_| {})
        .await
        .unwrap();
    // f0: killed and restarted; f1, f2: run on.
    let ids = ["f0", "f1", "f2"];
    let mut config = vehicle(1.0);
    config["link_timeout"] = json!(link_timeout);
    for id in ids {
        let path = format!("/v1/vehicles/{id}");
        assert_eq!(s.send(Method::PUT, &path, Some(&config)).await.0, 201);
        let m = json!({"target": {"x": 4, "y": 1, "vx": 0.8, "vy": 0.1}});
        assert_eq!(
            s.send(Method::PUT, &format!("{path}/mission"), Some(&m))
                .await
                .0,
            200
        );
    }
    let counters: Vec<Arc<TickCounters>> = ids.iter().map(|_| Arc::default()).collect();
    let mut vehicles = Vec::new();
    for (k, id) in ids.iter().enumerate() {
        vehicles.push(fault_vehicle(s.port, id, counters[k].clone()).await);
    }
    let t = Instant::now();
    for id in ids {
        logged(&log, id, "moving", t).await;
    }
    let plans_in = |from: Instant, to: Instant| -> Vec<usize> {
        let log = log.lock().unwrap();
        ids.iter()
            .map(|id| {
                log.iter()
                    .filter(|(v, _, _, at)| v == id && *at >= from && *at < to)
                    .count()
            })
            .collect()
    };
    let mut rows: Vec<(String, String)> = Vec::new();

    // 1. A subscriber stops reading: the others' plan rate holds.
    let before = Instant::now();
    tokio::time::sleep(phase).await;
    let stall_at = Instant::now();
    stall.store(true, Ordering::Relaxed);
    tokio::time::sleep(phase).await;
    let stall_end = Instant::now();
    stall.store(false, Ordering::Relaxed);
    let (a, b) = (plans_in(before, stall_at), plans_in(stall_at, stall_end));
    rows.push((
        "subscriber stalled".into(),
        format!("plans per vehicle before / during: {a:?} / {b:?}"),
    ));
    for k in 0..ids.len() {
        assert!(
            b[k] * 10 >= a[k] * 7,
            "plans slowed while a subscriber stalled: {a:?} {b:?}"
        );
    }

    // 2. The bridge of f0 is killed, and restarted 1 s later.
    let (session, task) = vehicles.remove(0);
    let kill = Instant::now();
    task.abort();
    let _ = task.await;
    session.close().await.unwrap();
    let stopped_kill = logged(&log, "f0", "stopped", kill).await - kill;
    tokio::time::sleep(Duration::from_secs(1)).await;
    vehicles.insert(0, fault_vehicle(s.port, "f0", counters[0].clone()).await);
    let back = Instant::now();
    let recovered_kill = logged(&log, "f0", "moving", back).await - back;
    rows.push((
        "bridge killed".into(),
        format!(
            "stopped after {:.3} s; tracking again {:.3} s after the restart",
            stopped_kill.as_secs_f64(),
            recovered_kill.as_secs_f64()
        ),
    ));

    // 4. The service restarts on its database.
    tokio::time::sleep(phase / 2).await;
    let restart_at = Instant::now();
    s.restart().await;
    let mut farewell = Duration::ZERO;
    for id in ids {
        farewell = farewell.max(logged(&log, id, "stopped", restart_at).await - restart_at);
    }
    let up = Instant::now();
    let mut recovered = Duration::ZERO;
    for id in ids {
        recovered = recovered.max(logged(&log, id, "moving", up).await - up);
    }
    let (_, list) = s.send(Method::GET, "/v1/vehicles", None).await;
    let registered = list
        .as_array()
        .unwrap()
        .iter()
        .filter(|v| v["mission"]["target"].is_object() && ids.contains(&v["id"].as_str().unwrap()))
        .count();
    rows.push((
        "service restarted".into(),
        format!(
            "every vehicle stopped within {:.3} s (farewell plans); all tracking again {:.3} s after it was back",
            farewell.as_secs_f64(),
            recovered.as_secs_f64()
        ),
    ));
    tokio::time::sleep(phase).await;
    for (session, task) in vehicles {
        task.abort();
        let _ = task.await;
        session.close().await.unwrap();
    }

    // Plans lost: `seq` gaps a subscriber on the service's own site saw (per vehicle and
    // service run; the latest-value outbox may coalesce a plan superseded before it was
    // sent), and no `stopped` missing above.
    let entries = log.lock().unwrap().clone();
    let mut published = 0u64;
    let mut gaps = 0u64;
    for id in ids {
        let mut last: Option<u64> = None;
        for (_, seq, _, at) in entries.iter().filter(|e| e.0 == id) {
            published += 1;
            // A new service run numbers from 1 again.
            if *at >= restart_at && last.is_some_and(|l| *seq <= l) {
                last = None;
            }
            if let Some(l) = last {
                gaps += seq.saturating_sub(l + 1);
            }
            last = Some(last.map_or(*seq, |l| l.max(*seq)));
        }
    }
    let stale: u64 = counters
        .iter()
        .map(|c| c.stale_executed.load(Ordering::Relaxed))
        .sum();
    let ticks: u64 = counters
        .iter()
        .map(|c| c.ticks.load(Ordering::Relaxed))
        .sum();
    println!(
        "| fault injection ({:.0} s, 3 vehicles, link timeout {link_timeout} s) | |",
        run_start.elapsed().as_secs_f64()
    );
    println!("|---|---|");
    for (what, outcome) in &rows {
        println!("| {what} | {outcome} |");
    }
    println!("| plans seen | {published}, seq gaps {gaps} |");
    println!("| stale plans executed | {stale} of {ticks} ticks |");
    println!("| registrations lost | {} |", ids.len() - registered);
    assert_eq!(stale, 0, "stale plans executed");
    assert_eq!(registered, ids.len(), "registrations lost: {list}");
    let bound = Duration::from_secs_f64(link_timeout);
    for (what, dt) in [
        ("bridge killed", stopped_kill),
        ("service restarted", farewell),
    ] {
        assert!(dt <= bound, "{what}: stopped after {dt:?}");
    }
    stalled_peer.close().await.unwrap();
    s.stop().await;
}
