//! The HTTP service on a real server (127.0.0.1, ephemeral port) with reqwest: every
//! endpoint, the OpenAPI document against the routes, bad input of each kind, auth on
//! and off, restart persistence, observations → estimate + plan, link loss → `stopped`.

use pursuit::service::config::{RequestLimits, ServiceConfig, VehicleDefaults};
use pursuit::service::handler::SolveFailure;
use pursuit::service::http::{openapi_json, router};
use pursuit::service::{Output, Service};
use reqwest::{Method, StatusCode};
use serde_json::{json, Value};
use std::collections::BTreeSet;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::broadcast;
use tokio::sync::oneshot;

/// Generous bound on awaiting one event (only hit when something is broken).
const EVENT_TIMEOUT: Duration = Duration::from_secs(30);

struct Server {
    base: String,
    service: Service,
    client: reqwest::Client,
    stop: Option<oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<()>>,
}

impl Server {
    async fn start(config: ServiceConfig) -> Self {
        let service = Service::open(config).await.expect("service opens");
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (tx, rx) = oneshot::channel::<()>();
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
            stop: Some(tx),
            task: Some(task),
        }
    }

    async fn stop(mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.task.take() {
            t.await.unwrap();
        }
        self.service.shutdown().await;
    }

    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    async fn call(&self, method: Method, path: &str, body: Option<&Value>) -> (StatusCode, Value) {
        let mut req = self.client.request(method, self.url(path));
        if let Some(b) = body {
            req = req.json(b);
        }
        let resp = req.send().await.unwrap();
        let status = resp.status();
        let text = resp.text().await.unwrap();
        let v = serde_json::from_str(&text).unwrap_or(Value::String(text));
        (status, v)
    }

    async fn raw(&self, method: Method, path: &str, body: &str, ct: &str) -> reqwest::Response {
        self.client
            .request(method, self.url(path))
            .header("content-type", ct)
            .body(body.to_string())
            .send()
            .await
            .unwrap()
    }
}

fn config() -> ServiceConfig {
    ServiceConfig::default()
}

fn vehicle_body() -> Value {
    json!({"limits": {"v_max": 1.0, "omega_max": 2.0, "a_max": 2.0},
           "planner": "pure-pursuit", "update_period": 0.1})
}

fn mission_body() -> Value {
    // Written with every default spelled out, so it reads back identical.
    json!({"target": {"x": 3.0, "y": 1.0, "vx": 0.0, "vy": 0.1, "turn_rate": 0.0},
           "obstacles": [{"shape": "circle", "x": 1.5, "y": -1.0, "radius": 0.2, "vx": 0.0, "vy": 0.0}],
           "t": 0.0})
}

/// A mission as answered, without its live state (`status`, `eta`, `revision`,
/// `etag`, `history`): the mission as written.
fn as_written(m: &Value) -> Value {
    let mut m = m.clone();
    for k in [
        "status",
        "eta",
        "revision",
        "etag",
        "history",
        "history_dropped",
    ] {
        m.as_object_mut().expect("a mission object").remove(k);
    }
    m
}

fn observation(t: f64, x: f64) -> Value {
    json!({"t": t, "odometry": {"v": 0.0, "omega": 0.0}, "pose": {"x": x, "y": 0.0, "theta": 0.0}})
}

fn plan_request() -> Value {
    json!({"pursuer": {"x": 0, "y": 0, "theta": 0}, "limits": {"v_max": 1, "omega_max": 2},
           "target": {"x": 3, "y": 1, "vx": 0, "vy": 0.2}, "planner": "pure-pursuit"})
}

fn intercept_request() -> Value {
    json!({"pursuer": {"x": 0, "y": 0, "theta": 0}, "limits": {"v_max": 1, "omega_max": 2},
           "target": {"x": 3, "y": 1, "vx": 0, "vy": 0.2}})
}

fn assert_problem(status: StatusCode, body: &Value, want: u16, code: &str) {
    let text = body.to_string();
    let body_short = &text[..text.len().min(400)];
    assert_eq!(status.as_u16(), want, "{body_short}");
    assert_eq!(body["code"], code, "{body_short}");
    assert_eq!(body["status"], want, "{body_short}");
    assert!(body["type"].as_str().unwrap().ends_with(code));
    assert!(body["title"].is_string() && body["detail"].is_string());
}

async fn next_plan(
    rx: &mut broadcast::Receiver<Output>,
    pred: impl Fn(&pursuit::wire::Plan) -> bool,
) -> pursuit::wire::Plan {
    tokio::time::timeout(EVENT_TIMEOUT, async {
        loop {
            match rx.recv().await {
                Ok(Output::Plan(p)) if pred(&p) => return p.plan.clone(),
                Ok(_) => {}
                Err(broadcast::error::RecvError::Lagged(_)) => {}
                Err(e) => panic!("outputs closed: {e}"),
            }
        }
    })
    .await
    .expect("plan within the event timeout")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openapi_documents_exactly_the_routes_and_each_answers() {
    let spec: Value = openapi_json().clone();
    assert_eq!(spec["openapi"], "3.1.0");
    let mut documented = BTreeSet::new();
    for (path, item) in spec["paths"].as_object().unwrap() {
        for m in ["get", "put", "post", "delete", "patch", "head", "options"] {
            if item.get(m).is_some() {
                documented.insert((m.to_uppercase(), path.clone()));
            }
        }
    }
    // The routes and their documentation are registered together (utoipa-axum).
    assert!(documented.len() >= 14, "{documented:?}");

    let s = Server::start(config()).await;
    let (st, _) = s
        .call(Method::PUT, "/v1/vehicles/r1", Some(&vehicle_body()))
        .await;
    assert_eq!(st, StatusCode::CREATED);
    let (st, _) = s
        .call(
            Method::PUT,
            "/v1/vehicles/r1/mission",
            Some(&mission_body()),
        )
        .await;
    assert_eq!(st, StatusCode::OK);
    let mut routes: Vec<(&str, &str)> = documented
        .iter()
        .filter(|(_, p)| !p.ends_with("/events")) // streams: tests/events.rs
        .map(|(m, p)| (m.as_str(), p.as_str()))
        .collect();
    // Deletes last, the vehicle's after its mission's.
    routes.sort_by_key(|(m, p)| (*m == "DELETE", *p == "/v1/vehicles/{id}"));
    for (m, p) in routes {
        let path = p.replace("{id}", "r1");
        let body = match (m, p) {
            ("POST", "/v1/plan") => Some(plan_request()),
            ("POST", "/v1/intercept-time") => Some(intercept_request()),
            ("PUT", "/v1/vehicles/{id}") => Some(vehicle_body()),
            ("PUT", "/v1/vehicles/{id}/mission") => Some(mission_body()),
            ("POST", _) => Some(observation(0.0, 0.0)),
            _ => None,
        };
        let (st, v) = s
            .call(
                Method::from_bytes(m.as_bytes()).unwrap(),
                &path,
                body.as_ref(),
            )
            .await;
        assert!(
            st != StatusCode::NOT_FOUND
                && st != StatusCode::METHOD_NOT_ALLOWED
                && !st.is_server_error(),
            "{m} {path} answered {st}: {v}"
        );
    }
    // The served document is the generated one.
    let (st, served) = s.call(Method::GET, "/openapi.json", None).await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!(served, spec);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_shot_endpoints_answer() {
    let s = Server::start(config()).await;
    let (st, v) = s
        .call(Method::POST, "/v1/plan", Some(&plan_request()))
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["planner"], "pure-pursuit");
    assert!(v["trajectory"].as_array().unwrap().len() >= 2);
    assert!(v["metrics"]["path_length"].is_number());
    let (st, v) = s
        .call(
            Method::POST,
            "/v1/intercept-time",
            Some(&intercept_request()),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert!(v["feasible"].is_boolean());
    assert!(v["cost"]["total"].is_number());
    // Same answer in process (what the Zenoh queryable calls).
    let direct = s
        .service
        .plan(serde_json::to_vec(&plan_request()).unwrap().as_slice())
        .await
        .unwrap();
    let (_, again) = s
        .call(Method::POST, "/v1/plan", Some(&plan_request()))
        .await;
    assert_eq!(direct, again);

    let (st, v) = s.call(Method::GET, "/livez", None).await;
    assert_eq!((st, v["status"].as_str()), (StatusCode::OK, Some("alive")));
    let (st, v) = s.call(Method::GET, "/readyz", None).await;
    assert_eq!((st, v["status"].as_str()), (StatusCode::OK, Some("ready")));
    let resp = s.client.get(s.url("/metrics")).send().await.unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    assert!(resp.headers()["content-type"]
        .to_str()
        .unwrap()
        .starts_with("text/plain"));
    let text = resp.text().await.unwrap();
    for needle in [
        "pursuit_http_requests_total{",
        "route=\"/v1/plan\"",
        "pursuit_http_request_duration_seconds_bucket",
        "pursuit_solve_duration_seconds_bucket",
        "planner=\"pure-pursuit\"",
        "pursuit_vehicles{mode=\"tracking\"}",
        "pursuit_link_losses_total",
        "pursuit_deadline_misses_total",
    ] {
        assert!(text.contains(needle), "metrics lack {needle}:\n{text}");
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_gets_its_status_and_code() {
    let s = Server::start(ServiceConfig {
        limits: RequestLimits {
            max_body_bytes: 64 * 1024,
            ..RequestLimits::default()
        },
        ..config()
    })
    .await;
    // Malformed JSON.
    let r = s
        .raw(Method::POST, "/v1/plan", "{not json", "application/json")
        .await;
    assert_eq!(r.headers()["content-type"], "application/problem+json");
    let st = r.status();
    assert_problem(st, &r.json().await.unwrap(), 400, "malformed-json");
    // NaN.
    let nan = r#"{"pursuer":{"x":NaN,"y":0,"theta":0},"limits":{"v_max":1,"omega_max":2},"target":{"x":1,"y":1,"vx":0,"vy":0},"planner":"pure-pursuit"}"#;
    let r = s
        .raw(Method::POST, "/v1/plan", nan, "application/json")
        .await;
    let (st, v) = (r.status(), r.json::<Value>().await.unwrap());
    assert_problem(st, &v, 422, "invalid-field");
    assert_eq!(v["field"], "pursuer.x");
    let r = s
        .raw(
            Method::POST,
            "/v1/intercept-time",
            &nan.replace(",\"planner\":\"pure-pursuit\"", ""),
            "application/json",
        )
        .await;
    let (st, v) = (r.status(), r.json::<Value>().await.unwrap());
    assert_problem(st, &v, 422, "invalid-field");
    assert_eq!(v["field"], "pursuer.x");
    // Negative limits.
    let mut req = plan_request();
    req["limits"]["v_max"] = json!(-1.0);
    let (st, v) = s.call(Method::POST, "/v1/plan", Some(&req)).await;
    assert_problem(st, &v, 422, "invalid-field");
    assert_eq!(v["field"], "limits.v_max");
    let mut req = intercept_request();
    req["limits"]["omega_max"] = json!(-2.0);
    let (st, v) = s.call(Method::POST, "/v1/intercept-time", Some(&req)).await;
    assert_problem(st, &v, 422, "invalid-field");
    assert_eq!(v["field"], "limits.omega_max");
    // Too many obstacles.
    let mut req = plan_request();
    req["obstacles"] = json!(vec![
        json!({"shape":"circle","x":10,"y":10,"radius":0.1});
        257
    ]);
    let (st, v) = s.call(Method::POST, "/v1/plan", Some(&req)).await;
    assert_problem(st, &v, 422, "invalid-field");
    assert_eq!(v["field"], "obstacles");
    // A bad obstacle, a bad planner, a horizon beyond the limit, a missing field.
    let mut req = plan_request();
    req["obstacles"] = json!([{"shape":"circle","x":1,"y":1,"radius":-0.5}]);
    let (st, v) = s.call(Method::POST, "/v1/plan", Some(&req)).await;
    assert_problem(st, &v, 422, "invalid-field");
    assert_eq!(v["field"], "obstacles[0].radius");
    let mut req = plan_request();
    req["planner"] = json!("teleport");
    let (st, v) = s.call(Method::POST, "/v1/plan", Some(&req)).await;
    assert_problem(st, &v, 422, "invalid-field");
    assert_eq!(v["field"], "planner");
    let mut req = intercept_request();
    req["horizon"] = json!(1e9);
    let (st, v) = s.call(Method::POST, "/v1/intercept-time", Some(&req)).await;
    assert_problem(st, &v, 422, "invalid-field");
    assert_eq!(v["field"], "horizon");
    let (st, v) = s
        .call(
            Method::POST,
            "/v1/intercept-time",
            Some(&json!({"pursuer": {"x":0,"y":0,"theta":0}})),
        )
        .await;
    assert_problem(st, &v, 422, "invalid-field");
    assert_eq!(v["field"], "limits");
    // Unknown vehicle.
    for (m, p, b) in [
        (Method::GET, "/v1/vehicles/ghost", None),
        (Method::DELETE, "/v1/vehicles/ghost", None),
        (Method::GET, "/v1/vehicles/ghost/plan", None),
        (Method::GET, "/v1/vehicles/ghost/mission", None),
        (
            Method::PUT,
            "/v1/vehicles/ghost/mission",
            Some(mission_body()),
        ),
        (
            Method::POST,
            "/v1/vehicles/ghost/observations",
            Some(observation(0.0, 0.0)),
        ),
    ] {
        let (st, v) = s.call(m, p, b.as_ref()).await;
        assert_problem(st, &v, 404, "not-found");
    }
    // Bad vehicle id and config.
    let (st, v) = s
        .call(Method::PUT, "/v1/vehicles/bad$id", Some(&vehicle_body()))
        .await;
    assert_problem(st, &v, 422, "invalid-field");
    assert_eq!(v["field"], "id");
    let (st, v) = s
        .call(
            Method::PUT,
            "/v1/vehicles/r1",
            Some(&json!({"limits":{"v_max":0,"omega_max":1}})),
        )
        .await;
    assert_problem(st, &v, 422, "invalid-field");
    assert_eq!(v["field"], "limits.v_max");
    // Oversized body.
    let big = format!("{{\"pad\":\"{}\"}}", "x".repeat(100 * 1024));
    let r = s
        .raw(Method::POST, "/v1/plan", &big, "application/json")
        .await;
    let st = r.status();
    assert_problem(st, &r.json().await.unwrap(), 413, "payload-too-large");
    // Wrong media type, unknown path, wrong method.
    let r = s
        .raw(
            Method::POST,
            "/v1/plan",
            "x=1",
            "application/x-www-form-urlencoded",
        )
        .await;
    let st = r.status();
    assert_problem(st, &r.json().await.unwrap(), 415, "unsupported-media-type");
    let (st, v) = s.call(Method::GET, "/v2/nothing", None).await;
    assert_problem(st, &v, 404, "not-found");
    let (st, v) = s.call(Method::GET, "/v1/plan", None).await;
    assert_problem(st, &v, 405, "method-not-allowed");
    // Mission and observation validation.
    let (st, _) = s
        .call(Method::PUT, "/v1/vehicles/r1", Some(&vehicle_body()))
        .await;
    assert_eq!(st, StatusCode::CREATED);
    let (st, v) = s
        .call(
            Method::PUT,
            "/v1/vehicles/r1/mission",
            Some(&json!({"obstacles": []})),
        )
        .await;
    assert_problem(st, &v, 422, "invalid-field");
    assert_eq!(v["field"], "target");
    let r = s
        .raw(
            Method::POST,
            "/v1/vehicles/r1/observations",
            r#"{"t":0,"pose":{"x":Infinity,"y":0,"theta":0}}"#,
            "application/json",
        )
        .await;
    let (st, v) = (r.status(), r.json::<Value>().await.unwrap());
    assert_problem(st, &v, 422, "invalid-field");
    assert_eq!(v["field"], "pose.x");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn auth_on_guards_v1_and_leaves_probes_open() {
    let s = Server::start(ServiceConfig {
        auth_tokens: vec!["s3cret".into(), "other".into()],
        ..config()
    })
    .await;
    let resp = s.client.get(s.url("/v1/vehicles")).send().await.unwrap();
    assert_eq!(resp.status(), StatusCode::UNAUTHORIZED);
    assert!(resp.headers().contains_key("www-authenticate"));
    let st = resp.status();
    assert_problem(st, &resp.json().await.unwrap(), 401, "unauthorized");
    for auth in ["Bearer nope", "Basic czNjcmV0", "s3cret"] {
        let resp = s
            .client
            .post(s.url("/v1/plan"))
            .header("authorization", auth)
            .json(&plan_request())
            .send()
            .await
            .unwrap();
        assert_eq!(resp.status(), StatusCode::UNAUTHORIZED, "{auth}");
    }
    let resp = s
        .client
        .put(s.url("/v1/vehicles/r1"))
        .bearer_auth("other")
        .json(&vehicle_body())
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), StatusCode::CREATED);
    let resp = s
        .client
        .get(s.url("/v1/vehicles"))
        .bearer_auth("s3cret")
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    for open in ["/livez", "/readyz", "/metrics", "/openapi.json", "/ui"] {
        let resp = s.client.get(s.url(open)).send().await.unwrap();
        assert_eq!(resp.status(), StatusCode::OK, "{open}");
    }
    s.stop().await;

    // Auth off: no header needed.
    let s = Server::start(config()).await;
    let (st, v) = s.call(Method::GET, "/v1/vehicles", None).await;
    assert_eq!((st, v), (StatusCode::OK, json!([])));
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vehicles_crud_and_restart_keeps_vehicles_and_missions() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("pursuit.redb");
    let s = Server::start(ServiceConfig::with_db(&db)).await;
    let (st, v) = s
        .call(Method::PUT, "/v1/vehicles/r1", Some(&vehicle_body()))
        .await;
    assert_eq!(st, StatusCode::CREATED, "{v}");
    assert_eq!(v["id"], "r1");
    assert_eq!(v["config"]["planner"], "pure-pursuit");
    assert_eq!(v["config"]["link_timeout"], 0.5);
    assert_eq!(v["link"], "unknown");
    assert_eq!(v["mode"], "stopped");
    assert!(v["config"].get("publish_horizon").is_none(), "{v}");
    // A publish horizon is kept; one out of range is refused by name, nothing changed.
    let mut body = vehicle_body();
    body["publish_horizon"] = json!(1.5);
    let (st, v) = s.call(Method::PUT, "/v1/vehicles/r1", Some(&body)).await;
    assert_eq!(
        (st, &v["config"]["publish_horizon"]),
        (StatusCode::OK, &json!(1.5))
    );
    body["publish_horizon"] = json!(-1.0);
    let (st, v) = s.call(Method::PUT, "/v1/vehicles/r1", Some(&body)).await;
    assert_problem(st, &v, 422, "invalid-field");
    assert_eq!(v["field"], "publish_horizon");
    let (_, v) = s.call(Method::GET, "/v1/vehicles/r1", None).await;
    assert_eq!(v["config"]["publish_horizon"], 1.5);
    let (st, _) = s
        .call(Method::PUT, "/v1/vehicles/r1", Some(&vehicle_body()))
        .await;
    assert_eq!(st, StatusCode::OK, "replaced");
    let (st, _) = s
        .call(
            Method::PUT,
            "/v1/vehicles/r2",
            Some(&json!({"limits":{"v_max":0.5,"omega_max":1}})),
        )
        .await;
    assert_eq!(st, StatusCode::CREATED);
    let (st, _) = s
        .call(Method::PUT, "/v1/vehicles/gone", Some(&vehicle_body()))
        .await;
    assert_eq!(st, StatusCode::CREATED);
    let (st, m) = s
        .call(
            Method::PUT,
            "/v1/vehicles/r1/mission",
            Some(&mission_body()),
        )
        .await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!(as_written(&m), mission_body());
    assert_eq!(m["status"], "pending");
    let (st, v) = s.call(Method::DELETE, "/v1/vehicles/gone", None).await;
    assert_eq!((st, v["id"].as_str()), (StatusCode::OK, Some("gone")));
    let (st, _) = s.call(Method::GET, "/v1/vehicles/gone", None).await;
    assert_eq!(st, StatusCode::NOT_FOUND);
    // A vehicle registering itself (as over Zenoh) is persisted too.
    s.service
        .observe(
            "self-reg",
            serde_json::to_vec(&observation(0.0, 0.0))
                .unwrap()
                .as_slice(),
            true,
        )
        .await
        .unwrap();
    let (st, list) = s.call(Method::GET, "/v1/vehicles", None).await;
    assert_eq!(st, StatusCode::OK);
    let ids: Vec<&str> = list
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, ["r1", "r2", "self-reg"]);
    let (_, plan) = s.call(Method::GET, "/v1/vehicles/r2/plan", None).await;
    assert_eq!(
        (plan["seq"].as_u64(), plan["mode"].as_str()),
        (Some(0), Some("stopped"))
    );
    s.stop().await;

    // Same file, new service.
    let s = Server::start(ServiceConfig::with_db(&db)).await;
    let (_, list) = s.call(Method::GET, "/v1/vehicles", None).await;
    let ids: Vec<&str> = list
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, ["r1", "r2", "self-reg"]);
    let (st, v) = s.call(Method::GET, "/v1/vehicles/r1", None).await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!(v["config"]["planner"], "pure-pursuit");
    assert_eq!(v["config"]["update_period"], 0.1);
    assert_eq!(as_written(&v["mission"]), mission_body());
    assert!(
        v.get("estimate").is_none() && v.get("plan").is_none(),
        "rebuilt from observations"
    );
    let (_, m) = s.call(Method::GET, "/v1/vehicles/r1/mission", None).await;
    assert_eq!(as_written(&m), mission_body());
    let (_, r2) = s.call(Method::GET, "/v1/vehicles/r2", None).await;
    assert_eq!(r2["config"]["limits"]["v_max"], 0.5);
    assert!(r2.get("mission").is_none());
    assert_eq!(s.service.skipped_entries(), 0);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn observations_give_estimates_and_receding_horizon_plans() {
    let s = Server::start(config()).await;
    let mut rx = s.service.outputs();
    s.call(Method::PUT, "/v1/vehicles/r1", Some(&vehicle_body()))
        .await;
    s.call(
        Method::PUT,
        "/v1/vehicles/r1/mission",
        Some(&mission_body()),
    )
    .await;
    let (st, v) = s
        .call(
            Method::POST,
            "/v1/vehicles/r1/observations",
            Some(&observation(0.0, 0.0)),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert!(v["estimate"]["x"].is_number());
    assert_eq!(v["estimate"]["covariance"].as_array().unwrap().len(), 49);
    let p1 = &v["plan"];
    assert_eq!(p1["seq"], 1, "{v}");
    assert_eq!(p1["vehicle"], "r1");
    assert_eq!(p1["t0"], 0.0);
    assert_eq!(p1["mode"], "tracking", "{v}");
    assert!(p1["valid_until"].as_f64().unwrap() > 0.0);
    assert!(p1["trajectory"].as_array().unwrap().len() >= 2);
    // Published too, with the estimate.
    let published = next_plan(&mut rx, |p| p.seq == 1).await;
    assert_eq!(published.mode, "tracking");
    // Within the update period: no replan, the current plan comes back.
    let (_, v) = s
        .call(
            Method::POST,
            "/v1/vehicles/r1/observations",
            Some(&observation(0.05, 0.02)),
        )
        .await;
    assert_eq!(v["plan"]["seq"], 1);
    // One period later: a new plan from the new estimate.
    let (_, v) = s
        .call(
            Method::POST,
            "/v1/vehicles/r1/observations",
            Some(&observation(0.1, 0.05)),
        )
        .await;
    assert_eq!(v["plan"]["seq"], 2);
    assert_eq!(v["plan"]["t0"], 0.1);
    let (_, plan) = s.call(Method::GET, "/v1/vehicles/r1/plan", None).await;
    assert_eq!(plan["seq"], 2);
    let (_, veh) = s.call(Method::GET, "/v1/vehicles/r1", None).await;
    assert_eq!(
        (veh["link"].as_str(), veh["mode"].as_str()),
        (Some("up"), Some("tracking"))
    );
    assert!(veh["estimate"]["t"].as_f64().unwrap() >= 0.1);
    // A vehicle without a mission is stopped.
    s.call(Method::PUT, "/v1/vehicles/idle", Some(&vehicle_body()))
        .await;
    let (_, v) = s
        .call(
            Method::POST,
            "/v1/vehicles/idle/observations",
            Some(&observation(0.0, 0.0)),
        )
        .await;
    assert_eq!(v["plan"]["mode"], "stopped");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn link_loss_stops_and_reconnect_replans_from_cold_start() {
    let s = Server::start(ServiceConfig {
        vehicles: VehicleDefaults {
            link_timeout: 0.3,
            ..VehicleDefaults::default()
        },
        ..config()
    })
    .await;
    let mut rx = s.service.outputs();
    let mut body = vehicle_body();
    body.as_object_mut().unwrap().remove("update_period");
    s.call(Method::PUT, "/v1/vehicles/r1", Some(&body)).await;
    s.call(
        Method::PUT,
        "/v1/vehicles/r1/mission",
        Some(&mission_body()),
    )
    .await;
    let (_, v) = s
        .call(
            Method::POST,
            "/v1/vehicles/r1/observations",
            Some(&observation(0.0, 0.0)),
        )
        .await;
    let seq = v["plan"]["seq"].as_u64().unwrap();
    // No more observations: the link times out → a stopped plan.
    let stopped = next_plan(&mut rx, |p| p.mode == "stopped").await;
    assert_eq!(stopped.seq, seq + 1);
    assert!(stopped.trajectory.iter().all(|p| p.omega == 0.0));
    assert_eq!(stopped.trajectory.last().map(|p| p.v), Some(0.0));
    let (_, veh) = s.call(Method::GET, "/v1/vehicles/r1", None).await;
    assert_eq!(
        (veh["link"].as_str(), veh["mode"].as_str()),
        (Some("lost"), Some("stopped"))
    );
    // Back: a fresh plan at once.
    let (_, v) = s
        .call(
            Method::POST,
            "/v1/vehicles/r1/observations",
            Some(&observation(5.0, 1.0)),
        )
        .await;
    assert_eq!(v["plan"]["seq"].as_u64(), Some(seq + 2));
    assert_eq!(v["plan"]["t0"], 5.0);
    assert_ne!(v["plan"]["mode"], "stopped");
    // Liveliness loss (Zenoh) does the same.
    s.service.link_lost("r1").await;
    let stopped = next_plan(&mut rx, |p| p.mode == "stopped").await;
    assert_eq!(stopped.seq, seq + 3);
    let text = s.service.metrics_text();
    assert!(
        text.contains("pursuit_link_losses_total{cause=\"timeout\"} 1"),
        "{text}"
    );
    assert!(
        text.contains("pursuit_link_losses_total{cause=\"liveliness\"} 1"),
        "{text}"
    );
    s.stop().await;
}

/// Solver slots held by CPU-bound work (a spin loop on the blocking pool, like a
/// solve) until [`BusySlots::release`].
struct BusySlots {
    release: Arc<AtomicBool>,
    tasks: Vec<tokio::task::JoinHandle<Result<(), SolveFailure>>>,
}

impl BusySlots {
    /// Takes `n` slots of `service`'s solver pool; returns once all `n` are spinning.
    async fn hold(service: &Service, n: usize) -> Self {
        let release = Arc::new(AtomicBool::new(false));
        let (tx, mut started) = tokio::sync::mpsc::unbounded_channel();
        let mut tasks = Vec::new();
        for _ in 0..n {
            let pool = service.solve_pool().clone();
            let (release, tx) = (release.clone(), tx.clone());
            tasks.push(tokio::spawn(async move {
                pool.solve("busy", "request", move || {
                    let _ = tx.send(());
                    let mut x = 1u64;
                    while !release.load(Ordering::Relaxed) {
                        x = std::hint::black_box(
                            x.wrapping_mul(6364136223846793005).wrapping_add(1),
                        );
                    }
                    Ok(())
                })
                .await
            }));
        }
        for _ in 0..n {
            tokio::time::timeout(EVENT_TIMEOUT, started.recv())
                .await
                .expect("busy solve started")
                .unwrap();
        }
        Self { release, tasks }
    }

    /// Ends the work; every held solve must have run to completion.
    async fn release(self) {
        self.release.store(true, Ordering::Relaxed);
        for t in self.tasks {
            t.await.unwrap().expect("busy solve ends normally");
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn load_shedding_and_deadline() {
    // Both solver slots busy: solves are shed with 503 + Retry-After, validation and
    // the probes still answer.
    let s = Server::start(ServiceConfig {
        limits: RequestLimits {
            max_concurrent_solves: 2,
            retry_after: 3,
            ..RequestLimits::default()
        },
        ..config()
    })
    .await;
    let busy = BusySlots::hold(&s.service, 2).await;
    for (path, body) in [
        ("/v1/plan", plan_request()),
        ("/v1/intercept-time", intercept_request()),
    ] {
        let resp = s.client.post(s.url(path)).json(&body).send().await.unwrap();
        assert_eq!(resp.headers()["retry-after"], "3", "{path}");
        let st = resp.status();
        assert_problem(st, &resp.json().await.unwrap(), 503, "overloaded");
    }
    let (st, v) = s.call(Method::POST, "/v1/plan", Some(&json!({}))).await;
    assert_problem(st, &v, 422, "invalid-field");
    let (st, _) = s.call(Method::GET, "/livez", None).await;
    assert_eq!(st, StatusCode::OK);
    busy.release().await;
    // Slots free again: the same request is solved.
    let (st, v) = s
        .call(Method::POST, "/v1/plan", Some(&plan_request()))
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let text = s.service.metrics_text();
    assert!(
        text.contains("outcome=\"overloaded\"") && text.contains("planner=\"intercept-time\""),
        "{text}"
    );
    s.stop().await;

    // A deadline no solve can meet: answered 504, counted.
    let s = Server::start(ServiceConfig {
        limits: RequestLimits {
            solve_deadline: Duration::from_nanos(1),
            ..RequestLimits::default()
        },
        ..config()
    })
    .await;
    let mut req = plan_request();
    req["obstacles"] = json!((0..200)
        .map(|i| json!({"shape":"circle","x": 20.0 + i as f64,"y":-20,"radius":0.3}))
        .collect::<Vec<_>>());
    let (st, v) = s.call(Method::POST, "/v1/plan", Some(&req)).await;
    assert_problem(st, &v, 504, "deadline-exceeded");
    let (st, v) = s
        .call(
            Method::POST,
            "/v1/intercept-time",
            Some(&intercept_request()),
        )
        .await;
    assert_problem(st, &v, 504, "deadline-exceeded");
    let text = s.service.metrics_text();
    assert!(
        text.contains("pursuit_deadline_misses_total{source=\"request\"} 2"),
        "{text}"
    );
    s.stop().await;

    // A solve that never ends on its own: its caller is answered at the deadline, it
    // keeps its slot until it really ends.
    let s = Server::start(ServiceConfig {
        limits: RequestLimits {
            solve_deadline: Duration::from_millis(200),
            max_concurrent_solves: 1,
            ..RequestLimits::default()
        },
        ..config()
    })
    .await;
    let (release_tx, release_rx) = std::sync::mpsc::channel::<()>();
    let r = s
        .service
        .solve_pool()
        .solve("stuck", "request", move || {
            let _ = release_rx.recv();
            Ok(())
        })
        .await;
    assert!(matches!(r, Err(SolveFailure::DeadlineExceeded)), "{r:?}");
    let (st, v) = s
        .call(Method::POST, "/v1/plan", Some(&plan_request()))
        .await;
    assert_problem(st, &v, 503, "overloaded");
    release_tx.send(()).unwrap();
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn livez_answers_while_every_core_is_solving() {
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let s = Server::start(ServiceConfig {
        limits: RequestLimits {
            max_concurrent_solves: cores,
            ..RequestLimits::default()
        },
        ..config()
    })
    .await;
    // Every core spins in a solver slot (CPU-bound, off the reactor).
    let busy = BusySlots::hold(&s.service, cores).await;
    for probe in ["/livez", "/readyz", "/metrics", "/v1/vehicles"] {
        let resp = s.client.get(s.url(probe)).send().await.unwrap();
        assert_eq!(resp.status(), StatusCode::OK, "{probe}");
    }
    let (st, v) = s.call(Method::GET, "/livez", None).await;
    assert_eq!((st, v["status"].as_str()), (StatusCode::OK, Some("alive")));
    busy.release().await;
    s.stop().await;
}

/// A `pursuit serve` child process (the real binary) and the HTTP address it logged.
struct Child {
    child: std::process::Child,
    base: String,
    log: std::sync::mpsc::Receiver<String>,
}

fn strip_ansi(s: &str) -> String {
    let mut out = String::new();
    let mut chars = s.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for d in chars.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

impl Child {
    /// Starts `pursuit serve ARGS` with `env`; returns once it logs its HTTP address.
    fn spawn(args: &[&str], env: &[(&str, String)]) -> Self {
        use std::io::BufRead;
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_pursuit"));
        cmd.arg("serve")
            .args(args)
            .env("RUST_LOG", "info")
            .env("NO_COLOR", "1")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped());
        for (k, v) in env {
            cmd.env(k, v);
        }
        let mut child = cmd.spawn().expect("pursuit serve starts");
        let stderr = child.stderr.take().unwrap();
        let (tx, log) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stderr).lines() {
                let Ok(line) = line else { break };
                if tx.send(strip_ansi(&line)).is_err() {
                    break;
                }
            }
        });
        let mut base = None;
        let mut seen = Vec::new();
        while base.is_none() {
            let line = log
                .recv_timeout(EVENT_TIMEOUT)
                .unwrap_or_else(|e| panic!("no HTTP address logged ({e}): {seen:#?}"));
            seen.push(line.clone());
            if line.contains("HTTP listening") {
                let addr = line
                    .split("addr=")
                    .nth(1)
                    .unwrap()
                    .split_whitespace()
                    .next();
                base = Some(format!("http://{}", addr.unwrap()));
            }
        }
        Self {
            child,
            base: base.unwrap(),
            log,
        }
    }

    /// Waits for a log line containing `needle` (the lines read on the way are dropped).
    fn wait_log(&mut self, needle: &str) {
        let mut seen = Vec::new();
        loop {
            let line = self
                .log
                .recv_timeout(EVENT_TIMEOUT)
                .unwrap_or_else(|e| panic!("no `{needle}` logged ({e}): {seen:#?}"));
            if line.contains(needle) {
                return;
            }
            seen.push(line);
        }
    }

    /// Sends `signal` (`TERM`, `INT`); waits for the exit; the log lines after start.
    fn signal_and_wait(&mut self, signal: &str) -> (std::process::ExitStatus, Vec<String>) {
        let pid = self.child.id().to_string();
        let killed = std::process::Command::new("kill")
            .args([&format!("-{signal}"), &pid])
            .status()
            .unwrap();
        assert!(killed.success());
        let status = self.child.wait().unwrap();
        // Everything it wrote, up to the end of its stderr.
        let mut lines = Vec::new();
        while let Ok(line) = self.log.recv_timeout(EVENT_TIMEOUT) {
            lines.push(line);
        }
        (status, lines)
    }
}

impl Drop for Child {
    /// A failed test leaves no server behind.
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The real binary: settings from the config file, the environment and flags (flag >
/// environment > file), HTTP + Zenoh up, graceful stop on SIGTERM and SIGINT, the
/// database kept across the restart.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pursuit_serve_binary_reads_file_env_flags_and_stops_on_signals() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("pursuit.toml");
    std::fs::write(
        &cfg,
        "http = \"127.0.0.1:9\"\nauth_tokens = [\"filetok\"]\n[limits]\nmax_horizon = 50.0\nmax_obstacles = 100\n[zenoh]\nmode = \"peer\"\nmulticast_scouting = true\n",
    )
    .unwrap();
    let zport = pursuit::service::zenoh::free_loopback_port().unwrap();
    let listen = format!("tcp/127.0.0.1:{zport}");
    let args = [
        "--config",
        cfg.to_str().unwrap(),
        "--http",
        "127.0.0.1:0",
        "--zenoh-listen",
        &listen,
        "--no-multicast-scouting",
    ];
    let env = [
        (
            "PURSUIT_DB",
            dir.path().join("db/p.redb").display().to_string(),
        ),
        ("PURSUIT_MAX_OBSTACLES", "3".to_string()),
    ];
    let client = reqwest::Client::new();
    let mut child = Child::spawn(&args, &env);
    let base = child.base.clone();
    let url = |p: &str| format!("{base}{p}");
    let st = client.get(url("/livez")).send().await.unwrap().status();
    assert_eq!(st, StatusCode::OK);
    // Auth from the file.
    let st = client
        .get(url("/v1/vehicles"))
        .send()
        .await
        .unwrap()
        .status();
    assert_eq!(st, StatusCode::UNAUTHORIZED);
    // Obstacle limit from the environment (over the file's 100), horizon limit from
    // the file.
    let mut req = plan_request();
    req["obstacles"] = json!(vec![
        json!({"shape":"circle","x":10,"y":10,"radius":0.1});
        4
    ]);
    let refused = |path: &'static str, req: Value| {
        let (client, url) = (client.clone(), url(path));
        async move {
            let resp = client
                .post(url)
                .bearer_auth("filetok")
                .json(&req)
                .send()
                .await
                .unwrap();
            let (st, v) = (resp.status(), resp.json::<Value>().await.unwrap());
            assert_problem(st, &v, 422, "invalid-field");
            v["field"].clone()
        }
    };
    assert_eq!(refused("/v1/plan", req).await, "obstacles");
    let mut req = intercept_request();
    req["horizon"] = json!(60.0);
    assert_eq!(refused("/v1/intercept-time", req).await, "horizon");
    let resp = client
        .put(url("/v1/vehicles/r1"))
        .bearer_auth("filetok")
        .json(&vehicle_body())
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), StatusCode::CREATED);
    // The Zenoh session listens where the flag said (it opens beside HTTP: wait for it).
    child.wait_log("Zenoh session open");
    assert!(std::net::TcpStream::connect(("127.0.0.1", zport)).is_ok());
    let (status, log) = child.signal_and_wait("TERM");
    assert!(status.success(), "{status}: {log:?}");
    let text = log.join("\n");
    for needle in ["shutting down", "database closed", "stopped"] {
        assert!(text.contains(needle), "{needle} missing from\n{text}");
    }

    // Restart on the same database (token now from the environment, over the file).
    let mut env = env.to_vec();
    env.push(("PURSUIT_AUTH_TOKEN", "envtok".to_string()));
    let mut child = Child::spawn(&args, &env);
    let base = child.base.clone();
    let url = |p: &str| format!("{base}{p}");
    let get = |token: &'static str| client.get(url("/v1/vehicles/r1")).bearer_auth(token).send();
    assert_eq!(
        get("filetok").await.unwrap().status(),
        StatusCode::UNAUTHORIZED
    );
    let resp = get("envtok").await.unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    let v: Value = resp.json().await.unwrap();
    assert_eq!(v["config"]["planner"], "pure-pursuit");
    let (status, log) = child.signal_and_wait("INT");
    assert!(status.success(), "{status}: {log:?}");
}

/// A registered vehicle keeps one replanner: its first replan after the mission is a
/// cold start, every later one is warm-started from the previous plan (counted in the
/// vehicle's view); a new mission starts cold again.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_vehicle_replans_warm_after_its_first_plan() {
    let service = Service::open(config()).await.unwrap();
    let vehicle = json!({"limits": {"v_max": 1.0, "omega_max": 2.0},
                         "planner": "decoupled", "update_period": 0.1});
    service
        .put_vehicle("warm", vehicle.to_string().as_bytes())
        .await
        .unwrap();
    service
        .put_mission("warm", mission_body().to_string().as_bytes())
        .await
        .unwrap();
    for k in 0..4 {
        let t = 0.1 * k as f64;
        let body = json!({"t": t, "odometry": {"v": 0.5, "omega": 0.0},
                          "pose": {"x": 0.5 * t, "y": 0.0, "theta": 0.0}});
        let r = service
            .observe("warm", body.to_string().as_bytes(), false)
            .await
            .unwrap();
        assert!(r["plan"]["seq"].as_u64().is_some(), "{r}");
    }
    let v = service.get_vehicle("warm").unwrap();
    assert_eq!(v["replans"], 4, "{v}");
    assert_eq!(v["warm_replans"], 3, "{v}");
    service
        .put_mission("warm", mission_body().to_string().as_bytes())
        .await
        .unwrap();
    let body = json!({"t": 0.5, "odometry": {"v": 0.5, "omega": 0.0},
                      "pose": {"x": 0.25, "y": 0.0, "theta": 0.0}});
    service
        .observe("warm", body.to_string().as_bytes(), false)
        .await
        .unwrap();
    let v = service.get_vehicle("warm").unwrap();
    assert_eq!(
        (v["replans"].as_u64(), v["warm_replans"].as_u64()),
        (Some(5), Some(3))
    );
    service.shutdown().await;
}
