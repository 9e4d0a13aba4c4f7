//! The Zenoh transport with real sessions on loopback (multicast scouting off, explicit
//! `tcp/127.0.0.1:{free port}` endpoints): queryables answer what the handler answers,
//! a simulated vehicle publishes observations and receives plans, losing its session
//! produces a `stopped` plan and coming back a fresh one, and a closed-loop run over
//! Zenoh reaches the intercept. Every wait is on an event (a sample) with a timeout.

use pursuit::model::{Obstacle, State, TargetMotion};
use pursuit::service::config::Settings;
use pursuit::service::server::serve_on;
use pursuit::service::zenoh::{free_loopback_port, Keys, ZenohSettings};
use pursuit::service::ServiceConfig;
use pursuit::vehicle::{link, LinkOptions};
use pursuit::wire::Plan;
use serde_json::{json, Value};
use std::ops::ControlFlow;
use std::time::Duration;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::Session;

mod zenoh_harness;
use zenoh_harness::{sim_vehicle, Harness, WAIT};

/// The next plan on `sub` that satisfies `pred`.
async fn plan_where(
    sub: &Subscriber<FifoChannelHandler<Sample>>,
    what: &str,
    pred: impl Fn(&Plan) -> bool,
) -> Plan {
    tokio::time::timeout(WAIT, async {
        loop {
            let s = sub.recv_async().await.expect("plan subscriber closed");
            let p: Plan = serde_json::from_slice(&s.payload().to_bytes()).expect("a plan");
            if pred(&p) {
                return p;
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("timed out waiting for {what}"))
}

/// Removes wall-clock measurements (solve times) that differ between two solves.
fn without_timings(mut v: Value) -> Value {
    fn strip(v: &mut Value) {
        match v {
            Value::Object(m) => {
                m.retain(|k, _| {
                    !(k.contains("time_ms")
                        || k.ends_with("_ms")
                        || k.contains("elapsed")
                        || k.contains("wall")
                        || k == "solve_time"
                        || k == "duration_s")
                });
                m.values_mut().for_each(strip);
            }
            Value::Array(a) => a.iter_mut().for_each(strip),
            _ => {}
        }
    }
    strip(&mut v);
    v
}

async fn query(session: &Session, key: &str, body: &[u8]) -> Result<Value, Value> {
    let replies = session
        .get(key)
        .payload(body.to_vec())
        .timeout(WAIT)
        .await
        .unwrap();
    let reply = tokio::time::timeout(WAIT, replies.recv_async())
        .await
        .expect("query timed out")
        .expect("no reply");
    match reply.result() {
        Ok(sample) => Ok(serde_json::from_slice(&sample.payload().to_bytes()).unwrap()),
        Err(err) => Err(serde_json::from_slice(&err.payload().to_bytes()).unwrap()),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn queryables_answer_the_same_json_as_the_handler() {
    let h = Harness::start().await;
    let client = h.peer().await;
    let keys = Keys::new("pursuit");

    let plan_body = json!({
        "pursuer": {"x": 0, "y": 0, "theta": 0},
        "limits": {"v_max": 1, "omega_max": 2},
        "target": {"x": 3, "y": 1, "vx": 0, "vy": 0.2},
        "obstacles": [],
        "planner": "pure-pursuit"
    })
    .to_string();
    let direct = h.service.plan(plan_body.as_bytes()).await.unwrap();
    let over_zenoh = query(&client, &keys.plan_query(), plan_body.as_bytes())
        .await
        .expect("a plan");
    assert_eq!(without_timings(over_zenoh), without_timings(direct));

    let intercept_body = json!({
        "pursuer": {"x": 0, "y": 0, "theta": 0},
        "limits": {"v_max": 1, "omega_max": 2},
        "target": {"x": 2, "y": 0, "vx": 0, "vy": 0}
    })
    .to_string();
    let direct = h
        .service
        .intercept_time(intercept_body.as_bytes())
        .await
        .unwrap();
    let over_zenoh = query(&client, &keys.intercept_query(), intercept_body.as_bytes())
        .await
        .expect("an intercept answer");
    assert_eq!(without_timings(over_zenoh), without_timings(direct));

    // Errors: an error reply carrying the same problem JSON.
    for (key, body, status, field) in [
        (keys.plan_query(), "{not json".to_string(), 400, None),
        (
            keys.plan_query(),
            plan_body.replace("\"v_max\":1", "\"v_max\":-1"),
            422,
            Some("limits.v_max"),
        ),
        (
            keys.intercept_query(),
            intercept_body.replace("\"x\":2", "\"x\":NaN"),
            422,
            Some("target.x"),
        ),
        (keys.plan_query(), String::new(), 400, None),
    ] {
        let direct = match key.ends_with("plan") {
            true => h.service.plan(body.as_bytes()).await,
            false => h.service.intercept_time(body.as_bytes()).await,
        }
        .unwrap_err();
        let problem = query(&client, &key, body.as_bytes())
            .await
            .expect_err("an error reply");
        assert_eq!(problem, serde_json::to_value(&direct).unwrap(), "{body}");
        assert_eq!(problem["status"], status);
        if let Some(f) = field {
            assert_eq!(problem["field"], f);
        }
    }
    client.close().await.unwrap();
    h.stop().await;
}

/// Spawns a real-time simulated vehicle on its own session; returns the session and
/// the task (stop it by closing the session and aborting the task).
async fn spawn_vehicle(
    h: &Harness,
    id: &str,
    start: State,
) -> (
    Session,
    tokio::task::JoinHandle<anyhow::Result<link::LinkStats>>,
) {
    let session = h.peer().await;
    let s = session.clone();
    let options = LinkOptions::new(id);
    let task = tokio::spawn(async move {
        let mut v = sim_vehicle(start, 3);
        link::run(&s, &options, &mut v, std::future::pending::<()>(), |_| {
            ControlFlow::Continue(())
        })
        .await
    });
    (session, task)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vehicle_gets_plans_link_loss_stops_it_and_reconnect_replans() {
    let h = Harness::start().await;
    let keys = Keys::new("pursuit");
    let fleet = h.peer().await;
    let plans = fleet.declare_subscriber(keys.plan("r1")).await.unwrap();
    let problems = fleet.declare_subscriber(keys.problem("r1")).await.unwrap();

    // An unknown vehicle registers itself with its first observations; without a
    // mission its plan is `stopped`.
    let (vs, vt) = spawn_vehicle(&h, "r1", State::at_rest(0.0, 0.0, 0.0)).await;
    let first = plan_where(&plans, "a first (stopped) plan", |_| true).await;
    assert_eq!(first.mode, "stopped");
    assert!(h.service.get_vehicle("r1").is_ok());

    // The fleet manager configures it (HTTP-equivalent call) and puts a mission over
    // Zenoh; an invalid mission is answered on the problem key.
    h.service
        .put_vehicle(
            "r1",
            // A link timeout far beyond the test: only the liveliness token can stop it.
            json!({"limits": {"v_max": 1, "omega_max": 2}, "planner": "pure-pursuit",
                   "link_timeout": 60})
            .to_string()
            .as_bytes(),
        )
        .await
        .unwrap();
    fleet
        .put(
            keys.mission("r1"),
            r#"{"target":{"x":5,"y":0,"vx":0,"vy":NaN}}"#,
        )
        .await
        .unwrap();
    let p = tokio::time::timeout(WAIT, problems.recv_async())
        .await
        .expect("a problem for the bad mission")
        .unwrap();
    let p: Value = serde_json::from_slice(&p.payload().to_bytes()).unwrap();
    assert_eq!(p["status"], 422);
    let mission = json!({"target": {"x": 6, "y": 1, "vx": 0, "vy": 0}, "obstacles": []});
    fleet
        .put(keys.mission("r1"), mission.to_string())
        .await
        .unwrap();
    let tracking = plan_where(&plans, "a tracking plan", |p| {
        p.mode == "tracking" || p.mode == "avoiding"
    })
    .await;
    assert!(tracking.seq > first.seq);
    assert!(tracking.trajectory.len() > 1);
    assert!(tracking.valid_until > tracking.t0);
    // A few more replans follow (receding horizon).
    let later = plan_where(&plans, "a replan", |p| p.seq > tracking.seq + 2).await;
    assert!(later.t0 > tracking.t0);

    // The vehicle's session goes away: its liveliness token disappears and the
    // service terminates the plan.
    vt.abort();
    let _ = vt.await;
    vs.close().await.unwrap();
    let stopped = plan_where(&plans, "the stopped plan after link loss", |p| {
        p.mode == "stopped" && p.seq > later.seq
    })
    .await;
    // The actor publishes the plan, then updates its view: no event to await for the
    // view itself, so poll it briefly.
    let mut link = Value::Null;
    for _ in 0..200 {
        link = h.service.get_vehicle("r1").unwrap()["link"].clone();
        if link == "lost" {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(link, "lost");
    let metrics = h.service.metrics_text();
    assert!(
        metrics.contains("pursuit_link_losses_total{cause=\"liveliness\"} 1"),
        "{metrics}"
    );

    // It comes back (a new session, a new token): a fresh plan from a cold start.
    let (vs2, vt2) = spawn_vehicle(&h, "r1", State::at_rest(0.5, 0.0, 0.0)).await;
    let fresh = plan_where(&plans, "a fresh plan after reconnecting", |p| {
        p.seq > stopped.seq && p.mode != "stopped"
    })
    .await;
    assert!(fresh.trajectory.len() > 1);
    assert_eq!(h.service.get_vehicle("r1").unwrap()["link"], "up");
    vt2.abort();
    let _ = vt2.await;
    vs2.close().await.unwrap();
    fleet.close().await.unwrap();
    h.stop().await;
}

/// The first vehicle of a fleet may come long after the service started (compose starts
/// the router and the service first): a quiet period longer than the publishers' idle
/// wait must not end them. The wait here is the condition under test (no output for
/// a while), not a stand-in for an event.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plans_reach_a_vehicle_that_appears_after_a_quiet_period() {
    let h = Harness::start().await;
    let keys = Keys::new("pursuit");
    let fleet = h.peer().await;
    let plans = fleet.declare_subscriber(keys.plan("late")).await.unwrap();
    tokio::time::sleep(3 * pursuit::service::zenoh::PUBLISHER_IDLE_WAIT).await;
    let (vs, vt) = spawn_vehicle(&h, "late", State::at_rest(0.0, 0.0, 0.0)).await;
    let first = plan_where(&plans, "a first plan after the quiet period", |_| true).await;
    assert_eq!(first.mode, "stopped");
    fleet
        .put(
            keys.mission("late"),
            json!({"target": {"x": 4, "y": 1, "vx": 0, "vy": 0}}).to_string(),
        )
        .await
        .unwrap();
    let moving = plan_where(&plans, "a plan for the mission", |p| p.mode != "stopped").await;
    assert!(moving.seq > first.seq && moving.trajectory.len() > 1);
    vt.abort();
    let _ = vt.await;
    vs.close().await.unwrap();
    fleet.close().await.unwrap();
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn closed_loop_over_zenoh_reaches_the_intercept() {
    let scenario = pursuit::demo::Scenario {
        description: "test: a crossing target and one disc".into(),
        target: TargetMotion::constant_velocity(3.0, 1.5, 0.0, -0.2),
        obstacles: vec![Obstacle::circle(1.5, 0.6, 0.25)],
        time_limit: 20.0,
        ..pursuit::demo::Scenario::default()
    };
    let dir = tempfile::tempdir().unwrap();
    let out = pursuit::demo::run_scenario(&scenario, 11, dir.path(), false)
        .await
        .unwrap();
    assert!(
        out.intercepted,
        "no intercept: final distance {} after {} s",
        out.final_distance, out.sim_time
    );
    assert!(out.plans > 3, "{} plans", out.plans);
    assert_eq!(out.collisions, 0, "min clearance {:?}", out.min_clearance);
    assert!(out.observations > 50);
    // The service's estimate follows the truth.
    assert!(out.estimates > 10);
    assert!(out.estimate_rms.unwrap() < 0.1, "{:?}", out.estimate_rms);
}

/// `POST {base}{path}` with the bearer token; status and JSON body.
async fn http_post(
    client: &reqwest::Client,
    url: String,
    token: Option<&str>,
    body: &str,
) -> (u16, Value) {
    let mut req = client
        .post(url)
        .header("content-type", "application/json")
        .body(body.to_string());
    if let Some(t) = token {
        req = req.bearer_auth(t);
    }
    let resp = req.send().await.unwrap();
    let status = resp.status().as_u16();
    (status, resp.json().await.unwrap())
}

async fn http_put(client: &reqwest::Client, url: String, token: &str, body: &Value) -> u16 {
    client
        .put(url)
        .bearer_auth(token)
        .json(body)
        .send()
        .await
        .unwrap()
        .status()
        .as_u16()
}

/// The whole of `pursuit serve` ([`serve_on`]: HTTP + Zenoh + database, auth on): the
/// fleet manager registers over HTTP, a simulated vehicle gets plans over Zenoh, HTTP
/// and the queryable answer the same JSON, shutdown sends the vehicle a farewell
/// `stopped` plan before the session closes, and a restart on the same database
/// keeps the vehicle and its mission.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pursuit_serve_http_and_zenoh_shutdown_and_restart() {
    let dir = tempfile::tempdir().unwrap();
    let token = "t0ken";
    let keys = Keys::new("pursuit");
    // The test's session (fleet manager and vehicle) listens; the service connects to
    // it, so it is there before the service starts.
    let port = free_loopback_port().unwrap();
    let site = ZenohSettings::loopback_listener(port).open().await.unwrap();
    let plans = site.declare_subscriber(keys.plan("r1")).await.unwrap();
    let settings = Settings {
        http: "127.0.0.1:0".parse().unwrap(),
        service: ServiceConfig {
            auth_tokens: vec![token.into()],
            ..ServiceConfig::with_db(dir.path().join("serve.redb"))
        },
        zenoh: ZenohSettings::loopback_connector(port),
    };
    let start = |settings: Settings| async move {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let base = format!("http://{}", listener.local_addr().unwrap());
        let (stop, rx) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(serve_on(listener, settings, async move {
            let _ = rx.await;
        }));
        (base, stop, task)
    };
    let client = reqwest::Client::new();
    let (base, stop, task) = start(settings.clone()).await;

    // Register over HTTP (auth on).
    let vehicle = json!({"limits": {"v_max": 1, "omega_max": 2}, "planner": "pure-pursuit",
                         "update_period": 0.1});
    let unauthorized = client
        .put(format!("{base}/v1/vehicles/r1"))
        .json(&vehicle)
        .send()
        .await
        .unwrap();
    assert_eq!(unauthorized.status().as_u16(), 401);
    let url = format!("{base}/v1/vehicles/r1");
    assert_eq!(http_put(&client, url, token, &vehicle).await, 201);
    // A target running away: no intercept while the test runs.
    let mission = json!({"target": {"x": 4, "y": 1, "vx": 0.8, "vy": 0}, "obstacles": []});
    let url = format!("{base}/v1/vehicles/r1/mission");
    assert_eq!(http_put(&client, url, token, &mission).await, 200);

    // A simulated vehicle on the site session: observations out, plans in.
    let vehicle_task = {
        let s = site.clone();
        let options = LinkOptions {
            wait_for_service: Some(WAIT),
            ..LinkOptions::new("r1")
        };
        tokio::spawn(async move {
            let mut v = sim_vehicle(State::at_rest(0.0, 0.0, 0.0), 5);
            link::run(&s, &options, &mut v, std::future::pending::<()>(), |_| {
                ControlFlow::Continue(())
            })
            .await
        })
    };
    let tracking = plan_where(&plans, "a tracking plan", |p| p.mode == "tracking").await;
    let replan = plan_where(&plans, "a replan", |p| p.seq > tracking.seq).await;
    assert!(replan.t0 > tracking.t0);

    // The same request over HTTP and over the queryable: the same JSON, answers and
    // problems alike.
    let plan_body = json!({"pursuer": {"x": 0, "y": 0, "theta": 0},
        "limits": {"v_max": 1, "omega_max": 2}, "target": {"x": 3, "y": 1, "vx": 0, "vy": 0.2},
        "planner": "pure-pursuit"})
    .to_string();
    let intercept_body = json!({"pursuer": {"x": 0, "y": 0, "theta": 0},
        "limits": {"v_max": 1, "omega_max": 2}, "target": {"x": 2, "y": 0, "vx": 0, "vy": 0}})
    .to_string();
    for (path, key, body) in [
        ("/v1/plan", keys.plan_query(), plan_body.clone()),
        ("/v1/intercept-time", keys.intercept_query(), intercept_body),
        (
            "/v1/plan",
            keys.plan_query(),
            plan_body.replace("\"v_max\":1", "\"v_max\":-1"),
        ),
        ("/v1/plan", keys.plan_query(), "{oops".to_string()),
    ] {
        let (status, over_http) =
            http_post(&client, format!("{base}{path}"), Some(token), &body).await;
        let over_zenoh = query(&site, &key, body.as_bytes()).await;
        match over_zenoh {
            Ok(z) => {
                assert_eq!(status, 200, "{over_http}");
                assert_eq!(without_timings(z), without_timings(over_http), "{path}");
            }
            Err(problem) => {
                assert_eq!(problem, over_http, "{path} {body}");
                assert_eq!(problem["status"], status);
            }
        }
    }
    let metrics = client
        .get(format!("{base}/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(
        metrics.contains("pursuit_replans_total{mode=\"tracking\"}"),
        "{metrics}"
    );
    assert!(
        metrics.contains("pursuit_vehicles{mode=\"tracking\"} 1"),
        "{metrics}"
    );
    // Every replan's solve is counted by its start: the first one cold, two or more in all.
    let solves = |start: &str| -> f64 {
        let key = format!("pursuit_replan_solve_seconds_count{{start=\"{start}\"}} ");
        metrics
            .lines()
            .find_map(|l| l.strip_prefix(key.as_str()))
            .map_or(0.0, |v| v.trim().parse().unwrap_or(0.0))
    };
    assert!(solves("cold") >= 1.0, "{metrics}");
    assert!(solves("cold") + solves("warm") >= 2.0, "{metrics}");

    // Shutdown while the vehicle's link is up: its plan is terminated over Zenoh.
    let last = h_seq(&plans);
    stop.send(()).unwrap();
    task.await.unwrap().expect("serve ends cleanly");
    let farewell = plan_where(&plans, "the farewell stopped plan", |p| {
        p.mode == "stopped" && p.seq > last.max(replan.seq)
    })
    .await;
    assert_eq!(farewell.trajectory.last().map(|p| p.v), Some(0.0));
    vehicle_task.abort();
    let _ = vehicle_task.await;

    // Restart on the same database: the vehicle and its mission are back.
    let (base, stop, task) = start(settings).await;
    let v: Value = client
        .get(format!("{base}/v1/vehicles/r1"))
        .bearer_auth(token)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(v["config"]["planner"], "pure-pursuit");
    assert_eq!(v["mission"]["target"]["vx"], 0.8);
    stop.send(()).unwrap();
    task.await.unwrap().expect("serve ends cleanly");
    site.close().await.unwrap();
}

/// The highest plan seq already received on `plans` (drains what is queued).
fn h_seq(plans: &Subscriber<FifoChannelHandler<Sample>>) -> u64 {
    let mut seq = 0;
    while let Ok(Some(s)) = plans.try_recv() {
        if let Ok(p) = serde_json::from_slice::<Plan>(&s.payload().to_bytes()) {
            seq = seq.max(p.seq);
        }
    }
    seq
}
