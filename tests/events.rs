//! Live events over real HTTP (`pursuit::service::server::serve_on` on 127.0.0.1 with
//! auth on): typed SSE messages for a vehicle's mission, link, estimate, mode and plan;
//! `Last-Event-ID` resume; the per-vehicle stream; bad resume points and unknown
//! vehicles as problems; and an open stream does not hold up the graceful shutdown.

use pursuit::service::config::Settings;
use pursuit::service::server::serve_on;
use pursuit::service::zenoh::ZenohSettings;
use pursuit::service::ServiceConfig;
use serde_json::{json, Value};
use std::time::Duration;

const TOKEN: &str = "events-test-token";
/// Generous bound on awaiting one event (only hit when something is broken).
const EVENT_TIMEOUT: Duration = Duration::from_secs(30);

#[derive(Debug, Clone)]
struct Msg {
    id: u64,
    event: String,
    data: Value,
}

/// Reads SSE messages from a streaming response.
struct Stream {
    resp: reqwest::Response,
    buf: String,
}

impl Stream {
    async fn next(&mut self) -> Option<Msg> {
        tokio::time::timeout(EVENT_TIMEOUT, async {
            loop {
                if let Some(end) = self.buf.find("\n\n") {
                    let block: String = self.buf.drain(..end + 2).collect();
                    let (mut id, mut event, mut data) = (None, String::new(), String::new());
                    for line in block.lines() {
                        if let Some(v) = line.strip_prefix("id:") {
                            id = v.trim().parse().ok();
                        } else if let Some(v) = line.strip_prefix("event:") {
                            event = v.trim().to_string();
                        } else if let Some(v) = line.strip_prefix("data:") {
                            data.push_str(v.trim());
                        }
                    }
                    if let Some(id) = id {
                        return Some(Msg {
                            id,
                            event,
                            data: serde_json::from_str(&data).expect("data is JSON"),
                        });
                    }
                    continue; // a heartbeat comment
                }
                match self.resp.chunk().await.ok()? {
                    Some(c) => self.buf.push_str(&String::from_utf8_lossy(&c)),
                    None => return None,
                }
            }
        })
        .await
        .expect("an event within the timeout")
    }

    async fn until(&mut self, event: &str) -> Msg {
        loop {
            let m = self.next().await.expect("stream open");
            if m.event == event {
                return m;
            }
        }
    }
}

struct Server {
    base: String,
    client: reqwest::Client,
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<anyhow::Result<()>>,
}

impl Server {
    async fn start() -> Self {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let base = format!("http://{}", listener.local_addr().unwrap());
        let service = ServiceConfig {
            auth_tokens: vec![TOKEN.into()],
            ..ServiceConfig::default()
        };
        let settings = Settings {
            http: listener.local_addr().unwrap(),
            service,
            zenoh: ZenohSettings {
                enabled: false,
                ..ZenohSettings::default()
            },
        };
        let (stop, rx) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(serve_on(listener, settings, async {
            let _ = rx.await;
        }));
        let s = Self {
            base,
            client: reqwest::Client::new(),
            stop,
            task,
        };
        for _ in 0..100 {
            if s.client.get(s.url("/readyz")).send().await.is_ok() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        s
    }

    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    async fn call(&self, method: reqwest::Method, path: &str, body: Option<Value>) -> (u16, Value) {
        let mut req = self
            .client
            .request(method, self.url(path))
            .bearer_auth(TOKEN);
        if let Some(b) = body {
            req = req.json(&b);
        }
        let resp = req.send().await.unwrap();
        let status = resp.status().as_u16();
        let text = resp.text().await.unwrap();
        (
            status,
            serde_json::from_str(&text).unwrap_or(Value::String(text)),
        )
    }

    async fn events(&self, path: &str, last_event_id: Option<u64>) -> reqwest::Response {
        let mut req = self.client.get(self.url(path)).bearer_auth(TOKEN);
        if let Some(id) = last_event_id {
            req = req.header("Last-Event-ID", id.to_string());
        }
        req.send().await.unwrap()
    }

    async fn stream(&self, path: &str, last_event_id: Option<u64>) -> Stream {
        let resp = self.events(path, last_event_id).await;
        assert_eq!(resp.status(), 200);
        assert!(resp.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/event-stream"));
        Stream {
            resp,
            buf: String::new(),
        }
    }
}

fn observation(t: f64, x: f64) -> Value {
    json!({"t": t, "odometry": {"v": 0.0, "omega": 0.0}, "pose": {"x": x, "y": 0.0, "theta": 0.0}})
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn typed_events_resume_and_shutdown() {
    use reqwest::Method;
    let s = Server::start().await;
    // Auth applies.
    let r = s.client.get(s.url("/v1/events")).send().await.unwrap();
    assert_eq!(r.status(), 401);
    // Unknown vehicle, bad resume point, unknown type: problems naming the field.
    let r = s.events("/v1/vehicles/nobody/events", None).await;
    assert_eq!(r.status(), 404);
    assert_eq!(r.headers()["content-type"], "application/problem+json");
    let r = s
        .client
        .get(s.url("/v1/events"))
        .bearer_auth(TOKEN)
        .header("Last-Event-ID", "x")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 422);
    assert_eq!(r.json::<Value>().await.unwrap()["field"], "Last-Event-ID");
    let r = s.events("/v1/events?types=plan,bogus", None).await;
    assert_eq!(r.status(), 422);
    assert_eq!(r.json::<Value>().await.unwrap()["field"], "types");

    let mut all = s.stream("/v1/events", None).await;
    let (st, _) = s
        .call(
            Method::PUT,
            "/v1/vehicles/r1",
            Some(
                json!({"limits": {"v_max": 1.0, "omega_max": 2.0, "a_max": 2.0},
                        "planner": "pure-pursuit", "update_period": 0.1}),
            ),
        )
        .await;
    assert_eq!(st, 201);
    let mut one = s.stream("/v1/vehicles/r1/events", None).await;
    let mut plans_only = s.stream("/v1/events?types=plan", None).await;
    let (st, _) = s
        .call(
            Method::PUT,
            "/v1/vehicles/r1/mission",
            Some(json!({"target": {"x": 3.0, "y": 1.0, "vx": 0.0, "vy": 0.1}, "t": 0.0})),
        )
        .await;
    assert_eq!(st, 200);
    let mission = all.until("mission").await;
    assert_eq!(mission.data["vehicle"], "r1");
    assert_eq!(mission.data["status"], "pending");
    assert_eq!(mission.data["mission"]["target"]["x"], 3.0);
    for k in 0..4 {
        let (st, v) = s
            .call(
                Method::POST,
                "/v1/vehicles/r1/observations",
                Some(observation(0.1 * k as f64, 0.0)),
            )
            .await;
        assert_eq!(st, 200, "{v}");
    }
    let mut seen = Vec::new();
    let mut plan = None;
    while plan.is_none() {
        let m = all.next().await.expect("open");
        if m.event == "plan" {
            plan = Some(m.clone());
        }
        seen.push(m);
    }
    let kinds: Vec<&str> = seen.iter().map(|m| m.event.as_str()).collect();
    assert!(
        kinds.contains(&"link") && kinds.contains(&"estimate") && kinds.contains(&"mode"),
        "{kinds:?}"
    );
    let link = seen.iter().find(|m| m.event == "link").unwrap();
    assert_eq!(
        (link.data["vehicle"].as_str(), link.data["link"].as_str()),
        (Some("r1"), Some("up"))
    );
    let est = seen.iter().find(|m| m.event == "estimate").unwrap();
    assert_eq!(
        est.data["estimate"]["covariance"].as_array().unwrap().len(),
        49
    );
    let plan = plan.unwrap();
    assert_eq!(plan.data["vehicle"], "r1");
    assert!(plan.data["seq"].as_u64().unwrap() >= 1);
    assert!(plan.data["trajectory"].as_array().unwrap().len() >= 2);
    let mode = seen.iter().find(|m| m.event == "mode").unwrap();
    assert_eq!(mode.data["mode"], plan.data["mode"]);
    // Ids increase.
    assert!(seen.windows(2).all(|w| w[0].id < w[1].id));
    assert!(mission.id < seen[0].id);
    // The per-vehicle stream saw the same plan; the filtered one only plans.
    assert_eq!(one.until("plan").await.id, plan.id);
    let p = plans_only.next().await.unwrap();
    assert_eq!((p.event.as_str(), p.id), ("plan", plan.id));
    // Resume after the mission event: the same events again, in order.
    let mut resumed = s.stream("/v1/events", Some(mission.id)).await;
    for m in &seen {
        let r = resumed.next().await.unwrap();
        assert_eq!((r.id, &r.event), (m.id, &m.event));
        assert_eq!(r.data, m.data);
    }
    // Shutdown is not held up by the open streams; they end.
    let _ = s.stop.send(());
    tokio::time::timeout(Duration::from_secs(10), s.task)
        .await
        .expect("graceful shutdown with open event streams")
        .unwrap()
        .unwrap();
    while all.next().await.is_some() {}
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancelling_a_mission_stops_the_vehicle_and_keeps_it_registered() {
    use reqwest::Method;
    let s = Server::start().await;
    let mut events = s.stream("/v1/events?types=plan,mission", None).await;
    let (st, _) = s
        .call(
            Method::PUT,
            "/v1/vehicles/c1",
            Some(
                json!({"limits": {"v_max": 1.0, "omega_max": 2.0, "a_max": 2.0},
                        "planner": "pure-pursuit", "update_period": 0.1}),
            ),
        )
        .await;
    assert_eq!(st, 201);
    let (st, v) = s
        .call(Method::DELETE, "/v1/vehicles/c1/mission", None)
        .await;
    assert_eq!(
        (st, v["code"].as_str()),
        (404, Some("not-found")),
        "no mission yet"
    );
    let mission = json!({"target": {"x": 3.0, "y": 1.0, "vx": 0.0, "vy": 0.1}, "t": 0.0});
    assert_eq!(
        s.call(Method::PUT, "/v1/vehicles/c1/mission", Some(mission))
            .await
            .0,
        200
    );
    let mut t = 0.0;
    let mut x = 0.0;
    let moving = loop {
        let (st, v) = s
            .call(
                Method::POST,
                "/v1/vehicles/c1/observations",
                Some(observation(t, x)),
            )
            .await;
        assert_eq!(st, 200, "{v}");
        t += 0.1;
        x += 0.02;
        let p = events.until("plan").await;
        if p.data["mode"] != "stopped" {
            break p;
        }
    };
    let (st, v) = s
        .call(Method::DELETE, "/v1/vehicles/c1/mission", None)
        .await;
    assert_eq!(st, 200, "{v}");
    assert_eq!(v["target"]["x"], 3.0, "answers the cancelled mission");
    // The stopped plan (published by the vehicle's actor) and the `cancelled` mission
    // event (published by the handler) have no order between them: take both.
    let (mut stopped, mut cancelled) = (None, None);
    while stopped.is_none() || cancelled.is_none() {
        let m = events.next().await.expect("stream open");
        match m.event.as_str() {
            "plan" if stopped.is_none() => stopped = Some(m),
            "mission" if cancelled.is_none() => cancelled = Some(m),
            _ => {}
        }
    }
    let (stopped, cancelled) = (stopped.unwrap(), cancelled.unwrap());
    assert_eq!(stopped.data["mode"], "stopped");
    assert!(stopped.data["seq"].as_u64() > moving.data["seq"].as_u64());
    assert_eq!(cancelled.data["status"], "cancelled");
    // Still registered, without a mission.
    let (st, v) = s.call(Method::GET, "/v1/vehicles/c1", None).await;
    assert_eq!(st, 200);
    assert!(v.get("mission").is_none(), "{v}");
    assert_eq!(v["mode"], "stopped");
    assert_eq!(
        s.call(Method::GET, "/v1/vehicles/c1/mission", None).await.0,
        404
    );
    // A live vehicle's next observations (even carrying a target) do not resurrect it.
    for _ in 0..5 {
        let mut obs = observation(t, x);
        obs["target"] = json!({"x": 2.0, "y": 0.0, "vx": 0.0, "vy": 0.0});
        let (st, v) = s
            .call(Method::POST, "/v1/vehicles/c1/observations", Some(obs))
            .await;
        assert_eq!(st, 200, "{v}");
        assert_eq!(v["plan"]["mode"], "stopped", "{v}");
        t += 0.1;
    }
    let (_, v) = s.call(Method::GET, "/v1/vehicles/c1/plan", None).await;
    assert_eq!(v["seq"], stopped.data["seq"], "no new plan after the stop");
    assert_eq!(
        s.call(Method::DELETE, "/v1/vehicles/c1/mission", None)
            .await
            .0,
        404
    );
    let _ = s.stop.send(());
    s.task.await.unwrap().unwrap();
}
