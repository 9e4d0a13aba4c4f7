//! Item 3 of issue 16: the estimation accuracy holds when the observations go through the
//! real service. The independent dynamic robot (`DynamicRobot` on the patchy floor) is
//! driven through the `slip-model` case (S-curves with speed changes across the patch); its readings are sent the way a vehicle
//! sends them — wheel/IMU messages in order as they are sampled, each camera fix as its
//! own message when it is delivered (capture time in `pose.t`, 50 ms camera latency),
//! every message with network jitter and some fixes delayed past the next one
//! (out of order) — to `POST /v1/vehicles/{id}/observations` of a served router on
//! 127.0.0.1, paced in real time. The estimates the service answers are scored against
//! the truth with the same bounds as the in-process study, and must equal, estimate for
//! estimate, an in-process observer fed the same messages in the same order.
//!
//! Over Zenoh the same messages are published (real sessions on loopback) on the
//! vehicle's observation key and the estimates the service publishes are collected:
//! estimates are informative and may be dropped on congestion, so the ones that arrive
//! are scored, and the final estimate must equal the in-process one.

use pursuit::estimate::baseline::ReanchoredOdometry;
use pursuit::estimate::{ObserverConfig, RobotGeometry, VehicleObserver};
use pursuit::service::config::ServiceConfig;
use pursuit::service::http::router;
use pursuit::service::zenoh::{free_loopback_port, serve, Keys, ZenohSettings};
use pursuit::service::Service;
use pursuit::sim::{SensorFrame, SensorParams, TruthState};
use pursuit::study::observer::{case_frames, error_stats, ErrorStats, RobotKind};
use pursuit::wire::{Estimate, Observation, PoseFix};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};
use std::time::Duration;

/// One message as the vehicle sends it.
#[derive(Debug, Clone)]
struct Message {
    /// When it reaches the service, s after the start (vehicle clock + network delay).
    arrival: f64,
    obs: Observation,
    /// The simulation step of a wheel/IMU message (scored there).
    step: Option<usize>,
}

/// Network jitter on every message, s.
const JITTER_S: f64 = 0.004;
/// Probability that a camera fix is held up past the next one.
const LATE_FIX_PROBABILITY: f64 = 0.25;
/// Extra delay of such a fix, s (the next fix comes 0.1 s later).
const LATE_FIX_DELAY_S: (f64, f64) = (0.12, 0.2);

/// The vehicle's messages for `frames`, in the order they reach the service.
fn vehicle_messages(frames: &[SensorFrame], seed: u64) -> Vec<Message> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    let mut last_motion_arrival = f64::NEG_INFINITY;
    for (k, f) in frames.iter().enumerate() {
        let obs = f.to_observation();
        if obs.wheels.is_some() || obs.imu.is_some() {
            // one connection: motion messages keep their order
            let arrival = (f.t + JITTER_S * rng.random::<f64>()).max(last_motion_arrival);
            last_motion_arrival = arrival;
            out.push(Message {
                arrival,
                obs: Observation {
                    pose: None,
                    ..obs.clone()
                },
                step: Some(k),
            });
        }
        if let Some(p) = obs.pose {
            let mut delay = JITTER_S * rng.random::<f64>();
            if rng.random::<f64>() < LATE_FIX_PROBABILITY {
                let (lo, hi) = LATE_FIX_DELAY_S;
                delay += lo + (hi - lo) * rng.random::<f64>();
            }
            out.push(Message {
                arrival: f.t + delay,
                obs: Observation {
                    t: f.t,
                    pose: Some(PoseFix { ..p }),
                    ..Observation::default()
                },
                step: None,
            });
        }
    }
    out.sort_by(|a, b| a.arrival.total_cmp(&b.arrival));
    out
}

/// How many camera fixes arrive after a fix captured later.
fn out_of_order_fixes(messages: &[Message]) -> usize {
    let mut newest = f64::NEG_INFINITY;
    let mut n = 0;
    for m in messages {
        if let Some(tc) = m.obs.pose.and_then(|p| p.t) {
            if tc < newest {
                n += 1;
            }
            newest = newest.max(tc);
        }
    }
    n
}

/// The S-curve case on the dynamic robot seeded by `seed`: truth, frames and the
/// vehicle's messages (at least 10 fixes out of order).
fn scene(seed: u64) -> (Vec<TruthState>, Vec<SensorFrame>, Vec<Message>) {
    let (truth, frames) = case_frames(
        "slip-model",
        RobotKind::Dynamic,
        SensorParams::default(),
        seed,
    )
    .unwrap();
    let messages = vehicle_messages(&frames, seed);
    let late = out_of_order_fixes(&messages);
    assert!(late >= 10, "only {late} fixes out of order");
    (truth, frames, messages)
}

/// The observer the vehicle registers with: `inertial`, the best on the dynamic robot.
fn observer_config() -> ObserverConfig {
    ObserverConfig::inertial()
}

/// The estimate after every wheel/IMU message, as `(step, estimate)`.
type Scored = Vec<(usize, Estimate)>;

/// Scores `(step, estimate)` pairs against the truth at those steps.
fn stats(truth: &[TruthState], est: &Scored) -> ErrorStats {
    let t: Vec<TruthState> = est.iter().map(|(k, _)| truth[*k]).collect();
    let e: Vec<Estimate> = est.iter().map(|(_, e)| e.clone()).collect();
    error_stats(&t, &e)
}

/// An in-process observer fed `messages` in order.
fn in_process(messages: &[Message]) -> Scored {
    let mut o = VehicleObserver::new(observer_config());
    let mut out = Vec::new();
    for m in messages {
        let e = o.update(&m.obs).expect("vehicle messages are valid");
        if let Some(k) = m.step {
            out.push((k, e));
        }
    }
    out
}

/// Re-anchored odometry fed `messages` in order (the baseline, scored at the same steps).
fn reanchored(messages: &[Message], fallback: &Estimate) -> Scored {
    let mut o = ReanchoredOdometry::new(RobotGeometry::default());
    let mut out = Vec::new();
    for m in messages {
        let e = o.update(&m.obs).unwrap_or_else(|| fallback.clone());
        if let Some(k) = m.step {
            out.push((k, e));
        }
    }
    out
}

/// Serves the router on 127.0.0.1 (ephemeral port), sends `messages` paced by their
/// arrival times and returns the estimates the service answered.
async fn through_http(messages: &[Message]) -> Scored {
    let service = Service::open(ServiceConfig::default())
        .await
        .expect("service opens");
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let base = format!("http://{}", listener.local_addr().unwrap());
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let app = router(service.clone());
    let server = tokio::spawn(async move {
        axum::serve(listener, app)
            .with_graceful_shutdown(async {
                let _ = stopped.await;
            })
            .await
            .unwrap();
    });
    let client = reqwest::Client::new();
    // A generous link timeout: the pacing below may fall behind on a loaded machine,
    // and a link loss would reset the observer (a different test).
    let vehicle = json!({
        "limits": {"v_max": 1.5, "omega_max": 3.0},
        "planner": "pure-pursuit",
        "link_timeout": 30.0,
        "observer": serde_json::to_value(observer_config()).unwrap(),
    });
    let r = client
        .put(format!("{base}/v1/vehicles/robot"))
        .json(&vehicle)
        .send()
        .await
        .unwrap();
    assert!(r.status().is_success(), "{}", r.text().await.unwrap());
    let start = tokio::time::Instant::now();
    let mut out = Vec::new();
    for m in messages {
        tokio::time::sleep_until(start + Duration::from_secs_f64(m.arrival.max(0.0))).await;
        let r = client
            .post(format!("{base}/v1/vehicles/robot/observations"))
            .json(&m.obs)
            .send()
            .await
            .unwrap();
        let status = r.status();
        let body: Value = r.json().await.unwrap();
        assert!(status.is_success(), "{status}: {body}");
        if let Some(k) = m.step {
            let e: Estimate = serde_json::from_value(body["estimate"].clone()).unwrap();
            out.push((k, e));
        }
    }
    let _ = stop.send(());
    server.await.unwrap();
    service.shutdown().await;
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn estimates_through_http_hold_the_in_process_bounds() {
    let (truth, frames, messages) = scene(21);
    let late = out_of_order_fixes(&messages);

    // the study's path: every frame as one observation, fixes at their delivery
    let study_order: Vec<Message> = frames
        .iter()
        .enumerate()
        .map(|(k, f)| Message {
            arrival: f.t,
            obs: f.to_observation(),
            step: Some(k),
        })
        .collect();
    let reference = stats(&truth, &in_process(&study_order));
    let local = in_process(&messages);
    let local_stats = stats(&truth, &local);
    let served = through_http(&messages).await;
    assert_eq!(served.len(), local.len());
    for ((k, a), (_, b)) in served.iter().zip(&local) {
        let d = (a.x - b.x).abs() + (a.y - b.y).abs() + (a.theta - b.theta).abs();
        assert!(d < 1e-9, "step {k}: service {a:?} vs in-process {b:?}");
        assert!((a.slip_ratio - b.slip_ratio).abs() < 1e-9, "step {k}");
    }
    let served_stats = stats(&truth, &served);
    let base = reanchored(&messages, &served[0].1);
    let base_stats = stats(&truth, &base);
    println!(
        "out-of-order fixes {late}; position RMSE: study order {:.2} mm, vehicle order in process {:.2} mm, through HTTP {:.2} mm, re-anchored odometry {:.2} mm; heading {:.4} rad; slip ratio RMSE {:.3}, followed after {:?} s",
        1e3 * reference.rmse_position,
        1e3 * local_stats.rmse_position,
        1e3 * served_stats.rmse_position,
        1e3 * base_stats.rmse_position,
        served_stats.rmse_heading,
        served_stats.rmse_slip_ratio,
        served_stats.slip_follow_s,
    );
    // a fix held up arrives after the estimates that needed it: the reordering costs
    // accuracy (measured 4.31 → 4.66 mm with `inertial`, 6.5 → 7.6 mm with the adaptive
    // EKF, seed 21), bounded here by 25 % (+0.3 mm)
    assert!(
        served_stats.rmse_position <= 1.25 * reference.rmse_position + 3e-4,
        "{served_stats:?} vs {reference:?}"
    );
    assert!(
        served_stats.rmse_position <= BOUND_VS_REANCHORED * base_stats.rmse_position,
        "{served_stats:?} vs re-anchored {base_stats:?}"
    );
    assert!(served_stats.rmse_heading < 0.01, "{served_stats:?}");
    assert!(served_stats.rmse_slip_ratio < 0.03, "{served_stats:?}");
}

/// Position RMSE through the service against re-anchored odometry on the same messages:
/// issue 16's target (`inertial` measured 0.44× over HTTP, seed 21, and 0.41× over
/// Zenoh, seed 22; the adaptive EKF was at 0.71× over HTTP).
const BOUND_VS_REANCHORED: f64 = 0.5;

/// Publishes `messages` over Zenoh (loopback sessions) paced by their arrival times;
/// the estimates published back, keyed by their time, and the service's final estimate.
async fn through_zenoh(messages: &[Message]) -> (Vec<Estimate>, Estimate) {
    let service = Service::open(ServiceConfig::default()).await.unwrap();
    let port = free_loopback_port().unwrap();
    let service_session = ZenohSettings::loopback_listener(port).open().await.unwrap();
    let (stop, mut stopped) = tokio::sync::watch::channel(false);
    let task = {
        let (s, svc) = (service_session.clone(), service.clone());
        tokio::spawn(async move {
            serve(&s, "pursuit", svc, async move {
                let _ = stopped.wait_for(|v| *v).await;
            })
            .await
        })
    };
    let vehicle = json!({
        "limits": {"v_max": 1.5, "omega_max": 3.0},
        "planner": "pure-pursuit",
        "link_timeout": 30.0,
        "observer": serde_json::to_value(observer_config()).unwrap(),
    });
    service
        .put_vehicle("robot", vehicle.to_string().as_bytes())
        .await
        .unwrap();
    let keys = Keys::new("pursuit");
    let peer = ZenohSettings::loopback_connector(port)
        .open()
        .await
        .unwrap();
    let estimates = peer
        .declare_subscriber(keys.estimate("robot"))
        .await
        .unwrap();
    // drained while the messages go out (the subscriber's channel is bounded)
    let collector = tokio::spawn(async move {
        let mut got = Vec::new();
        while let Ok(s) = estimates.recv_async().await {
            if let Ok(e) = serde_json::from_slice::<Estimate>(&s.payload().to_bytes()) {
                got.push(e);
            }
        }
        got
    });
    let publisher = peer
        .declare_publisher(keys.observations("robot"))
        .await
        .unwrap();
    // the service's subscriber must be matched before the first message counts
    tokio::time::timeout(Duration::from_secs(30), async {
        while !publisher.matching_status().await.unwrap().matching() {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .expect("the service subscribes to the observations");
    let start = tokio::time::Instant::now();
    for m in messages {
        tokio::time::sleep_until(start + Duration::from_secs_f64(m.arrival.max(0.0))).await;
        publisher
            .put(serde_json::to_vec(&m.obs).unwrap())
            .await
            .unwrap();
    }
    // wait until the service has processed the last motion message
    let last_t = messages
        .iter()
        .rev()
        .find(|m| m.step.is_some())
        .unwrap()
        .obs
        .t;
    let final_estimate = tokio::time::timeout(Duration::from_secs(60), async {
        loop {
            let view = service.get_vehicle("robot").unwrap();
            if let Ok(e) = serde_json::from_value::<Estimate>(view["estimate"].clone()) {
                if e.t >= last_t - 1e-9 {
                    return e;
                }
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .expect("the service processes every observation");
    // the last estimates are on their way: give them a moment, then close
    tokio::time::sleep(Duration::from_millis(500)).await;
    service.shutdown().await;
    let _ = stop.send(true);
    task.await.unwrap().unwrap();
    peer.close().await.unwrap();
    let received = collector.await.unwrap();
    service_session.close().await.unwrap();
    (received, final_estimate)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn estimates_through_zenoh_hold_the_in_process_bounds() {
    let (truth, _, messages) = scene(22);
    let local = in_process(&messages);
    let (received, last) = through_zenoh(&messages).await;
    let (_, want) = local.last().unwrap();
    let d = (last.x - want.x).abs() + (last.y - want.y).abs() + (last.theta - want.theta).abs();
    assert!(d < 1e-9, "service {last:?} vs in-process {want:?}");
    // score what arrived: the estimate answered to each wheel/IMU message, by its time
    let step_of = |t: f64| (t / 0.01).round() as usize - 1;
    let mut by_step: Vec<Option<Estimate>> = vec![None; truth.len()];
    for e in received {
        let k = step_of(e.t);
        if k < truth.len() && (truth[k].t - e.t).abs() < 1e-9 {
            by_step[k] = Some(e);
        }
    }
    let scored: Scored = by_step
        .into_iter()
        .enumerate()
        .filter_map(|(k, e)| e.map(|e| (k, e)))
        .collect();
    assert!(
        scored.len() > truth.len() / 2,
        "only {} of {} estimates arrived",
        scored.len(),
        truth.len()
    );
    let served = stats(&truth, &scored);
    let steps: std::collections::BTreeSet<usize> = scored.iter().map(|(k, _)| *k).collect();
    let mut base = reanchored(&messages, &scored[0].1);
    base.retain(|(k, _)| steps.contains(k));
    let base = stats(&truth, &base);
    let local_stats = stats(&truth, &local);
    println!(
        "zenoh: {} estimates scored; position RMSE {:.2} mm (in process {:.2} mm), re-anchored odometry {:.2} mm; heading {:.4} rad",
        scored.len(),
        1e3 * served.rmse_position,
        1e3 * local_stats.rmse_position,
        1e3 * base.rmse_position,
        served.rmse_heading
    );
    assert!(
        served.rmse_position <= BOUND_VS_REANCHORED * base.rmse_position,
        "{served:?} vs re-anchored {base:?}"
    );
    assert!(served.rmse_heading < 0.01, "{served:?}");
}
