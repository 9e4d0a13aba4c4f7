//! Mission control over the real HTTP server (axum on 127.0.0.1, ephemeral port, with
//! reqwest): mission `status` / `eta` / `history` driven by a closed-loop simulated
//! vehicle (pending → intercepting → tracking → done; cancelled; infeasible), `ETag` /
//! `If-Match` (a stale tag is `412` and changes nothing; tags survive a restart), and
//! the paged `GET /v1/vehicles` (every vehicle exactly once; bad `limit` / `cursor` /
//! `include` are `400` naming the field).

use pursuit::model::unicycle::exact_step;
use pursuit::model::State;
use pursuit::service::config::ServiceConfig;
use pursuit::service::http::router;
use pursuit::service::Service;
use reqwest::header::HeaderMap;
use reqwest::{Method, StatusCode};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::time::Duration;

/// Generous bound on awaiting one event (only hit when something is broken).
const EVENT_TIMEOUT: Duration = Duration::from_secs(30);

struct Server {
    base: String,
    service: Service,
    client: reqwest::Client,
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<()>,
}

struct Answer {
    status: StatusCode,
    headers: HeaderMap,
    body: Value,
}

impl Answer {
    fn etag(&self) -> String {
        self.headers
            .get("etag")
            .and_then(|h| h.to_str().ok())
            .unwrap_or_else(|| panic!("an ETag header: {:?} {}", self.status, self.body))
            .to_string()
    }

    fn assert_problem(&self, status: u16, code: &str, field: &str) {
        assert_eq!(self.status.as_u16(), status, "{}", self.body);
        assert_eq!(
            self.headers.get("content-type").unwrap(),
            "application/problem+json"
        );
        assert_eq!(self.body["code"], code, "{}", self.body);
        assert_eq!(self.body["field"], field, "{}", self.body);
    }
}

impl Server {
    async fn start(config: ServiceConfig) -> Self {
        let service = Service::open(config).await.expect("service opens");
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (stop, rx) = tokio::sync::oneshot::channel::<()>();
        let app = router(service.clone());
        let task = tokio::spawn(async move {
            axum::serve(listener, app)
                .with_graceful_shutdown(async {
                    let _ = rx.await;
                })
                .await
                .unwrap();
        });
        Self {
            base: format!("http://{addr}"),
            service,
            client: reqwest::Client::new(),
            stop,
            task,
        }
    }

    /// Stops the server; the service first, which ends open event streams (the
    /// graceful HTTP shutdown waits for them).
    async fn stop(self) {
        let _ = self.stop.send(());
        self.service.shutdown().await;
        self.task.await.unwrap();
    }

    async fn send(
        &self,
        method: Method,
        path: &str,
        body: Option<&Value>,
        if_match: Option<&str>,
    ) -> Answer {
        let mut req = self.client.request(method, format!("{}{path}", self.base));
        if let Some(b) = body {
            req = req.json(b);
        }
        if let Some(m) = if_match {
            req = req.header("if-match", m);
        }
        let resp = req.send().await.unwrap();
        let (status, headers) = (resp.status(), resp.headers().clone());
        let text = resp.text().await.unwrap();
        Answer {
            status,
            headers,
            body: serde_json::from_str(&text).unwrap_or(Value::String(text)),
        }
    }

    async fn get(&self, path: &str) -> Answer {
        self.send(Method::GET, path, None, None).await
    }

    async fn put(&self, path: &str, body: &Value) -> Answer {
        self.send(Method::PUT, path, Some(body), None).await
    }

    /// An SSE stream of `path`.
    async fn events(&self, path: &str) -> Events {
        let resp = self
            .client
            .get(format!("{}{path}", self.base))
            .send()
            .await
            .unwrap();
        assert_eq!(resp.status(), 200);
        Events {
            resp,
            buf: String::new(),
        }
    }
}

/// Reads `(event, data)` messages of a server-sent event stream.
struct Events {
    resp: reqwest::Response,
    buf: String,
}

impl Events {
    async fn next(&mut self) -> (String, Value) {
        tokio::time::timeout(EVENT_TIMEOUT, async {
            loop {
                if let Some(end) = self.buf.find("\n\n") {
                    let block: String = self.buf.drain(..end + 2).collect();
                    let (mut event, mut data) = (String::new(), String::new());
                    for line in block.lines() {
                        if let Some(v) = line.strip_prefix("event:") {
                            event = v.trim().to_string();
                        } else if let Some(v) = line.strip_prefix("data:") {
                            data.push_str(v.trim());
                        }
                    }
                    if !data.is_empty() {
                        return (event, serde_json::from_str(&data).expect("JSON data"));
                    }
                    continue;
                }
                let chunk = self.resp.chunk().await.unwrap().expect("stream open");
                self.buf.push_str(&String::from_utf8_lossy(&chunk));
            }
        })
        .await
        .expect("an event within the timeout")
    }
}

fn vehicle(planner: &str, capture_radius: f64) -> Value {
    json!({"limits": {"v_max": 1.0, "omega_max": 2.0, "a_max": 2.0},
           "planner": planner, "update_period": 0.1, "link_timeout": 2.0,
           "options": {"capture_radius": capture_radius}})
}

fn statuses(mission: &Value) -> Vec<String> {
    mission["history"]
        .as_array()
        .unwrap()
        .iter()
        .map(|h| h["status"].as_str().unwrap().to_string())
        .collect()
}

/// A unicycle that follows the plans of the service: each step it posts its pose and
/// odometry, then holds the plan's control (zero-order hold) for `DT`.
struct Sim {
    state: State,
    t: f64,
    plan: Option<Value>,
}

const DT: f64 = 0.05;

impl Sim {
    fn new(x: f64, y: f64, theta: f64) -> Self {
        Self {
            state: State {
                x,
                y,
                theta,
                v: 0.0,
                omega: 0.0,
            },
            t: 0.0,
            plan: None,
        }
    }

    fn control(&self) -> (f64, f64) {
        let Some(p) = &self.plan else {
            return (0.0, 0.0);
        };
        let since = self.t - p["t0"].as_f64().unwrap();
        let mut cmd = (0.0, 0.0);
        for q in p["trajectory"].as_array().unwrap() {
            if q["t"].as_f64().unwrap() <= since + 1e-9 {
                cmd = (q["v"].as_f64().unwrap(), q["omega"].as_f64().unwrap());
            } else {
                break;
            }
        }
        cmd
    }

    /// One observation and one step; the reply's plan.
    async fn step(&mut self, s: &Server, id: &str) -> Value {
        let obs = json!({"t": self.t,
            "pose": {"x": self.state.x, "y": self.state.y, "theta": self.state.theta},
            "odometry": {"v": self.state.v, "omega": self.state.omega}});
        let a = s
            .send(
                Method::POST,
                &format!("/v1/vehicles/{id}/observations"),
                Some(&obs),
                None,
            )
            .await;
        assert_eq!(a.status, 200, "{}", a.body);
        if a.body["plan"].is_object() {
            self.plan = Some(a.body["plan"].clone());
        }
        let (v, w) = self.control();
        self.state = exact_step(&self.state, v, w, DT);
        self.state.v = v;
        self.state.omega = w;
        self.t += DT;
        self.plan.clone().unwrap_or(Value::Null)
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn closed_loop_mission_goes_pending_intercepting_tracking_done() {
    let s = Server::start(ServiceConfig::default()).await;
    let id = "chaser";
    assert_eq!(
        s.put(&format!("/v1/vehicles/{id}"), &vehicle("intercept", 0.15))
            .await
            .status,
        201
    );
    let mut events = s
        .events(&format!("/v1/vehicles/{id}/events?types=mission"))
        .await;
    let mut sim = Sim::new(0.0, 0.0, 0.0);
    for _ in 0..3 {
        sim.step(&s, id).await; // localised, stopped (no mission)
    }
    let mission = json!({"target": {"x": 2.5, "y": 1.0, "vx": 0.1, "vy": 0.0},
                         "t": sim.t, "track_for": 1.0});
    let put = s.put(&format!("/v1/vehicles/{id}/mission"), &mission).await;
    assert_eq!(put.status, 200, "{}", put.body);
    assert_eq!(put.body["status"], "pending");
    assert_eq!(put.body["eta"], Value::Null);
    assert_eq!(put.body["track_for"], 1.0);
    assert_eq!(put.body["etag"], put.etag().as_str(), "header = field");
    assert_eq!(statuses(&put.body), ["pending"]);
    let (kind, pending) = events.next().await;
    assert_eq!(
        (kind.as_str(), pending["status"].as_str()),
        ("mission", Some("pending"))
    );

    // Drive until done; record the eta while intercepting and the capture time.
    let mut first_eta = None;
    let mut captured = None;
    let mut done = None;
    let mut etas_seen = 0;
    while sim.t < 40.0 && done.is_none() {
        sim.step(&s, id).await;
        let m = s.get(&format!("/v1/vehicles/{id}/mission")).await;
        assert_eq!(m.status, 200);
        assert_eq!(
            m.etag(),
            put.etag(),
            "live status changes keep the revision"
        );
        if std::env::var_os("MISSION_TRACE").is_some() {
            eprintln!(
                "t {:.2} {} eta {} pose {:.2},{:.2}",
                sim.t, m.body["status"], m.body["eta"], sim.state.x, sim.state.y
            );
        }
        match m.body["status"].as_str().unwrap() {
            "intercepting" => {
                let eta = m.body["eta"].as_f64().expect("an eta while intercepting");
                assert!(
                    eta >= sim.t - 0.2,
                    "absolute vehicle time: eta {eta} at {}",
                    sim.t
                );
                first_eta.get_or_insert(eta);
                etas_seen += 1;
            }
            "tracking" => {
                captured.get_or_insert(sim.t);
            }
            "done" => done = Some((sim.t, m.body.clone())),
            other => panic!("unexpected status {other}: {}", m.body),
        }
    }
    let (t_done, m) = done.expect("done within 40 s");
    let (first_eta, captured) = (first_eta.unwrap(), captured.expect("tracked"));
    assert!(etas_seen >= 5, "{etas_seen}");
    // The first plan's predicted intercept (~2.7 m at 1 m/s) came true within 1 s.
    assert!(
        (captured - first_eta).abs() < 1.0,
        "predicted {first_eta}, captured at {captured}"
    );
    assert!(t_done - captured >= 1.0 - 0.15, "tracked for track_for");
    assert_eq!(
        statuses(&m),
        ["pending", "intercepting", "tracking", "done"],
        "{m}"
    );
    assert_eq!(m["eta"], Value::Null);
    // The transitions are dated on both clocks.
    let h = m["history"].as_array().unwrap();
    assert!(h
        .windows(2)
        .all(|w| w[0]["at"].as_f64() <= w[1]["at"].as_f64()));
    let t_tracking = h[2]["t"].as_f64().unwrap();
    assert!(
        (t_tracking - captured).abs() < 0.2,
        "{t_tracking} vs {captured}"
    );
    // The vehicle view shows the same mission; the vehicle stops after done.
    for _ in 0..4 {
        sim.step(&s, id).await;
    }
    let v = s.get(&format!("/v1/vehicles/{id}")).await.body;
    assert_eq!(v["mission"]["status"], "done");
    assert_eq!(v["mission"]["etag"], put.etag().as_str());
    assert_eq!(v["mode"], "stopped", "{v}");
    // Every transition came as a `mission` event, in order.
    let mut seen = vec!["pending".to_string()];
    while seen.len() < 4 {
        let (kind, e) = events.next().await;
        assert_eq!(kind, "mission");
        assert_eq!(e["vehicle"], id);
        assert_eq!(e["etag"], put.etag().as_str());
        if e["status"] == "intercepting" {
            assert!(e["eta"].as_f64().is_some(), "{e}");
        }
        seen.push(e["status"].as_str().unwrap().to_string());
    }
    assert_eq!(seen, ["pending", "intercepting", "tracking", "done"]);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unreachable_target_is_infeasible_and_a_cancel_is_cancelled() {
    let s = Server::start(ServiceConfig::default()).await;
    let id = "slow";
    s.put(&format!("/v1/vehicles/{id}"), &vehicle("intercept", 0.05))
        .await;
    let mut sim = Sim::new(0.0, 0.0, 0.0);
    for _ in 0..3 {
        sim.step(&s, id).await;
    }
    // Running away at twice the vehicle's top speed: no intercept exists.
    let runaway = json!({"target": {"x": 3.0, "y": 0.0, "vx": 2.0, "vy": 0.0}, "t": sim.t});
    let put = s.put(&format!("/v1/vehicles/{id}/mission"), &runaway).await;
    assert_eq!(put.status, 200, "{}", put.body);
    let mut status = String::new();
    for _ in 0..20 {
        let plan = sim.step(&s, id).await;
        status = s.get(&format!("/v1/vehicles/{id}/mission")).await.body["status"]
            .as_str()
            .unwrap()
            .to_string();
        if status == "infeasible" {
            assert_eq!(plan["mode"], "infeasible", "{plan}");
            break;
        }
    }
    assert_eq!(status, "infeasible");
    let m = s.get(&format!("/v1/vehicles/{id}/mission")).await;
    assert_eq!(m.body["eta"], Value::Null);
    assert_eq!(statuses(&m.body), ["pending", "infeasible"]);

    // A reachable mission leaves it; the cancel ends it.
    let reachable = json!({"target": {"x": 2.0, "y": 0.5, "vx": 0.0, "vy": 0.0}, "t": sim.t});
    let put = s
        .put(&format!("/v1/vehicles/{id}/mission"), &reachable)
        .await;
    assert_eq!(
        put.body["revision"].as_u64().unwrap(),
        m.body["revision"].as_u64().unwrap() + 1
    );
    for _ in 0..4 {
        sim.step(&s, id).await;
    }
    let before = s.get(&format!("/v1/vehicles/{id}/mission")).await;
    assert_eq!(before.body["status"], "intercepting", "{}", before.body);
    let mut events = s
        .events(&format!("/v1/vehicles/{id}/events?types=mission"))
        .await;
    let cancel = s
        .send(
            Method::DELETE,
            &format!("/v1/vehicles/{id}/mission"),
            None,
            Some(&before.etag()),
        )
        .await;
    assert_eq!(cancel.status, 200, "{}", cancel.body);
    assert_eq!(cancel.body["status"], "cancelled");
    assert_eq!(cancel.body["eta"], Value::Null);
    assert_eq!(cancel.body["target"]["x"], 2.0);
    assert_eq!(
        statuses(&cancel.body),
        ["pending", "intercepting", "cancelled"]
    );
    assert_ne!(cancel.etag(), before.etag(), "a cancel is a write");
    assert_eq!(cancel.body["etag"], cancel.etag().as_str());
    let (kind, e) = events.next().await;
    assert_eq!(
        (kind.as_str(), e["status"].as_str()),
        ("mission", Some("cancelled"))
    );
    assert_eq!(e["mission"]["history"], cancel.body["history"]);
    assert_eq!(
        s.get(&format!("/v1/vehicles/{id}/mission")).await.status,
        404
    );
    assert_eq!(
        s.get(&format!("/v1/vehicles/{id}/plan")).await.body["mode"],
        "stopped"
    );
    // A manager that did not see the cancel cannot overwrite it; one that did can.
    let stale = s
        .send(
            Method::PUT,
            &format!("/v1/vehicles/{id}/mission"),
            Some(&reachable),
            Some(&before.etag()),
        )
        .await;
    stale.assert_problem(412, "precondition-failed", "If-Match");
    assert_eq!(
        s.get(&format!("/v1/vehicles/{id}/mission")).await.status,
        404
    );
    let again = s
        .send(
            Method::PUT,
            &format!("/v1/vehicles/{id}/mission"),
            Some(&reachable),
            Some(&cancel.etag()),
        )
        .await;
    assert_eq!(again.status, 200, "{}", again.body);
    assert_eq!(statuses(&again.body), ["pending"]);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stale_etag_is_412_and_leaves_the_mission_unchanged() {
    let s = Server::start(ServiceConfig::default()).await;
    s.put("/v1/vehicles/m1", &vehicle("pure-pursuit", 0.05))
        .await;
    s.put("/v1/vehicles/fresh", &vehicle("pure-pursuit", 0.05))
        .await;
    let path = "/v1/vehicles/m1/mission";
    let a = json!({"target": {"x": 1.0, "y": 0.0, "vx": 0.0, "vy": 0.0}});
    let b = json!({"target": {"x": 2.0, "y": 0.0, "vx": 0.0, "vy": 0.0}});
    let c = json!({"goal": {"x": 3.0, "y": 3.0}});
    let first = s.put(path, &a).await;
    assert_eq!(first.status, 200);
    let e1 = first.etag();
    assert!(e1.starts_with("\"m") && e1.ends_with('"'), "strong: {e1}");
    assert_eq!(s.get(path).await.etag(), e1);
    // Manager B writes with the tag it read.
    let second = s.send(Method::PUT, path, Some(&b), Some(&e1)).await;
    assert_eq!(second.status, 200, "{}", second.body);
    let e2 = second.etag();
    assert_ne!(e1, e2);
    // Manager A still holds e1: refused, nothing changed.
    for method in [Method::PUT, Method::DELETE] {
        let body = (method == Method::PUT).then_some(&c);
        let stale = s.send(method, path, body, Some(&e1)).await;
        stale.assert_problem(412, "precondition-failed", "If-Match");
        assert!(
            stale.body["detail"].as_str().unwrap().contains(&e2),
            "{}",
            stale.body
        );
        let now = s.get(path).await;
        assert_eq!((now.status.as_u16(), now.etag()), (200, e2.clone()));
        assert_eq!(now.body["target"]["x"], 2.0);
        assert!(now.body.get("goal").is_none());
    }
    // A weak tag never matches (strong comparison); one of several matching does.
    let weak = format!("W/{e2}");
    s.send(Method::PUT, path, Some(&c), Some(&weak))
        .await
        .assert_problem(412, "precondition-failed", "If-Match");
    let listed = s
        .send(
            Method::PUT,
            path,
            Some(&c),
            Some(&format!("\"m999999\", {e2}")),
        )
        .await;
    assert_eq!(listed.status, 200, "{}", listed.body);
    let e3 = listed.etag();
    // `*` and no header: unconditional, as before ETags.
    let star = s.send(Method::PUT, path, Some(&a), Some("*")).await;
    assert_eq!(star.status, 200);
    let plain = s.put(path, &b).await;
    assert_eq!(plain.status, 200);
    assert_ne!(star.etag(), e3);
    assert_ne!(plain.etag(), star.etag());
    // Malformed: 400 naming the header; a tag for a vehicle that never had a mission:
    // 412; unknown vehicle: 404.
    for bad in ["m1", "\"unterminated", ""] {
        s.send(Method::PUT, path, Some(&a), Some(bad))
            .await
            .assert_problem(400, "invalid-parameter", "If-Match");
    }
    assert_eq!(s.get(path).await.etag(), plain.etag(), "still unchanged");
    s.send(
        Method::PUT,
        "/v1/vehicles/fresh/mission",
        Some(&a),
        Some(&e1),
    )
    .await
    .assert_problem(412, "precondition-failed", "If-Match");
    assert_eq!(s.get("/v1/vehicles/fresh/mission").await.status, 404);
    let unknown = s
        .send(
            Method::PUT,
            "/v1/vehicles/nobody/mission",
            Some(&a),
            Some(&e1),
        )
        .await;
    assert_eq!(unknown.status, 404);
    // The DELETE with the current tag works.
    let del = s
        .send(Method::DELETE, path, None, Some(&plain.etag()))
        .await;
    assert_eq!(del.status, 200, "{}", del.body);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn etags_survive_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("etag.redb");
    let s = Server::start(ServiceConfig::with_db(&db)).await;
    s.put("/v1/vehicles/p1", &vehicle("pure-pursuit", 0.05))
        .await;
    s.put("/v1/vehicles/p2", &vehicle("pure-pursuit", 0.05))
        .await;
    let m = json!({"target": {"x": 1.0, "y": 2.0, "vx": 0.0, "vy": 0.1}, "t": 0.0});
    let e1 = s.put("/v1/vehicles/p1/mission", &m).await.etag();
    s.put("/v1/vehicles/p2/mission", &m).await;
    let cancelled = s
        .send(Method::DELETE, "/v1/vehicles/p2/mission", None, None)
        .await
        .etag();
    s.stop().await;

    let s = Server::start(ServiceConfig::with_db(&db)).await;
    let got = s.get("/v1/vehicles/p1/mission").await;
    assert_eq!(got.status, 200);
    assert_eq!(got.etag(), e1, "same revision after the restart");
    assert_eq!(
        got.body["status"], "pending",
        "restored: waiting for the vehicle"
    );
    assert_eq!(statuses(&got.body), ["pending"]);
    assert_eq!(got.body["target"]["y"], 2.0);
    // A tag from before the restart still guards the write ...
    let w = s
        .send(Method::PUT, "/v1/vehicles/p1/mission", Some(&m), Some(&e1))
        .await;
    assert_eq!(w.status, 200, "{}", w.body);
    let e2 = w.etag();
    let rev = |e: &str| e.trim_matches('"')[1..].parse::<u64>().unwrap();
    assert!(
        rev(&e2) > rev(&cancelled),
        "never reused: {e2} after {cancelled}"
    );
    // ... and a stale one is refused.
    s.send(Method::PUT, "/v1/vehicles/p1/mission", Some(&m), Some(&e1))
        .await
        .assert_problem(412, "precondition-failed", "If-Match");
    // The cancelled mission stayed cancelled, and its cancel's tag still names it.
    assert_eq!(s.get("/v1/vehicles/p2/mission").await.status, 404);
    let back = s
        .send(
            Method::PUT,
            "/v1/vehicles/p2/mission",
            Some(&m),
            Some(&cancelled),
        )
        .await;
    assert_eq!(back.status, 200, "{}", back.body);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn paging_25_vehicles_by_10_sees_each_once() {
    let s = Server::start(ServiceConfig::default()).await;
    for k in 0..25 {
        let a = s
            .put(
                &format!("/v1/vehicles/v{k:02}"),
                &vehicle("pure-pursuit", 0.05),
            )
            .await;
        assert_eq!(a.status, 201);
    }
    // One vehicle with a plan (its trajectory only on request).
    s.put(
        "/v1/vehicles/v07/mission",
        &json!({"target": {"x": 2.0, "y": 0.0, "vx": 0.0, "vy": 0.0}}),
    )
    .await;
    let mut sim = Sim::new(0.0, 0.0, 0.0);
    sim.step(&s, "v07").await;

    let walk = |include: &'static str| {
        let s = &s;
        async move {
            let mut seen: BTreeMap<String, usize> = BTreeMap::new();
            let mut pages = Vec::new();
            let mut cursor: Option<String> = None;
            loop {
                let mut path = format!("/v1/vehicles?limit=10{include}");
                if let Some(c) = &cursor {
                    path.push_str(&format!("&cursor={c}"));
                }
                let page = s.get(&path).await;
                assert_eq!(page.status, 200, "{}", page.body);
                let items = page.body["items"].as_array().unwrap().clone();
                pages.push(items.len());
                for v in &items {
                    *seen
                        .entry(v["id"].as_str().unwrap().to_string())
                        .or_default() += 1;
                    if v["id"] == "v07" {
                        assert_eq!(
                            v["plan"]["trajectory"].is_array(),
                            !include.is_empty(),
                            "{v}"
                        );
                        assert_eq!(v["mission"]["status"], "intercepting", "{v}");
                    } else if include.is_empty() {
                        assert!(v.get("plan").is_none());
                    }
                }
                match page.body["next_cursor"].as_str() {
                    Some(c) => cursor = Some(c.to_string()),
                    None => {
                        assert_eq!(page.body["next_cursor"], Value::Null);
                        break;
                    }
                }
            }
            (seen, pages)
        }
    };
    for include in ["", "&include=trajectory"] {
        let (seen, pages) = walk(include).await;
        assert_eq!(pages, [10, 10, 5]);
        assert_eq!(seen.len(), 25);
        assert!(seen.values().all(|n| *n == 1), "{seen:?}");
    }
    // Vehicles added and removed during a walk: the others are each seen once.
    let p1 = s.get("/v1/vehicles?limit=10").await;
    let c1 = p1.body["next_cursor"].as_str().unwrap().to_string();
    s.send(Method::DELETE, "/v1/vehicles/v15", None, None).await;
    s.put("/v1/vehicles/v00a", &vehicle("pure-pursuit", 0.05))
        .await; // sorts before the cursor
    let p2 = s.get(&format!("/v1/vehicles?limit=10&cursor={c1}")).await;
    let ids: Vec<&str> = p2.body["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["id"].as_str().unwrap())
        .collect();
    assert_eq!(
        ids,
        ["v10", "v11", "v12", "v13", "v14", "v16", "v17", "v18", "v19", "v20"]
    );
    // The contract's form: no paging parameter, every vehicle with its plan.
    let all = s.get("/v1/vehicles").await;
    let all = all.body.as_array().expect("an array");
    assert_eq!(all.len(), 25);
    let v07 = all.iter().find(|v| v["id"] == "v07").unwrap();
    assert!(v07["plan"]["trajectory"].as_array().unwrap().len() >= 2);
    // Bad paging input: 400 naming the parameter.
    for (query, field) in [
        ("limit=0", "limit"),
        ("limit=1001", "limit"),
        ("limit=-3", "limit"),
        ("limit=ten", "limit"),
        ("cursor=abc", "cursor"),
        ("cursor=v1.zz", "cursor"),
        ("cursor=v1.", "cursor"),
        ("cursor=v1.2f", "cursor"), // decodes to `/`: not a vehicle id
        ("include=trajectories", "include"),
        ("limit=5&limit=6", "query"),
    ] {
        s.get(&format!("/v1/vehicles?{query}"))
            .await
            .assert_problem(400, "invalid-parameter", field);
    }
    let max = s.get("/v1/vehicles?limit=1000").await;
    assert_eq!(max.body["items"].as_array().unwrap().len(), 25);
    assert_eq!(max.body["next_cursor"], Value::Null);
    s.stop().await;
}

#[test]
fn the_document_describes_mission_control() {
    let doc = pursuit::service::http::openapi_json();
    let state = &doc["components"]["schemas"]["MissionState"];
    let statuses: Vec<&str> = doc["components"]["schemas"]["MissionStatus"]["enum"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(
        statuses,
        [
            "pending",
            "intercepting",
            "tracking",
            "done",
            "infeasible",
            "cancelled"
        ]
    );
    let text = state.to_string();
    for field in ["status", "eta", "revision", "etag", "history"] {
        assert!(
            text.contains(&format!("\"{field}\"")),
            "MissionState.{field}: {state}"
        );
    }
    assert!(text.contains("#/components/schemas/Mission\""), "{state}");
    let track_for = &doc["components"]["schemas"]["Mission"]["properties"]["track_for"];
    assert_eq!(track_for["maximum"].as_f64(), Some(86400.0), "{track_for}");
    for method in ["get", "put", "delete"] {
        let op = &doc["paths"]["/v1/vehicles/{id}/mission"][method];
        assert!(
            op["responses"]["200"]["headers"]["ETag"].is_object(),
            "{method}: ETag header"
        );
        let if_match = op["parameters"]
            .as_array()
            .unwrap()
            .iter()
            .any(|p| p["name"] == "If-Match" && p["in"] == "header");
        assert_eq!(if_match, method != "get", "{method}: If-Match");
        if method != "get" {
            assert_eq!(
                op["responses"]["412"]["$ref"],
                "#/components/responses/PreconditionFailed"
            );
        }
    }
    let list = &doc["paths"]["/v1/vehicles"]["get"];
    let names: Vec<&str> = list["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["limit", "cursor", "include"]);
    let limit = &list["parameters"][0]["schema"];
    assert_eq!(limit["maximum"].as_f64(), Some(1000.0), "{limit}");
    assert_eq!(
        list["responses"]["400"]["$ref"],
        "#/components/responses/BadRequest"
    );
}
