//! One slow link must not stall the fleet: a peer subscribed to every output whose link
//! stops reading (a TCP relay that stops reading from the service), beside a healthy
//! fleet. A crate of its own, so that it runs alone: it compares plan rates before and
//! during the stall, which other tests' solves on the same cores would blur.

mod zenoh_harness;

use pursuit::model::{State, TargetMotion};
use pursuit::service::zenoh::{free_loopback_port, ZenohSettings};
use pursuit::vehicle::{link, LinkOptions};
use pursuit::wire::Plan;
use serde_json::json;
use std::ops::ControlFlow;
use std::time::Duration;
use zenoh_harness::{sim_vehicle, Harness, WAIT};

/// A TCP relay between a Zenoh peer and the service that can stop reading from the
/// service (the peer's link then backs up: "a subscriber that stops reading"). Returns
/// its port, the stall switch and a probe of the bytes left unread once stalled.
async fn stallable_relay(
    upstream: u16,
) -> (
    u16,
    std::sync::Arc<std::sync::atomic::AtomicBool>,
    tokio::sync::oneshot::Receiver<usize>,
) {
    use std::sync::atomic::Ordering;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    let stall = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (backlog_tx, backlog_rx) = tokio::sync::oneshot::channel();
    let mut backlog_tx = Some(backlog_tx);
    let stalled = stall.clone();
    tokio::spawn(async move {
        let (client, _) = listener.accept().await.unwrap();
        let socket = tokio::net::TcpSocket::new_v4().unwrap();
        socket.set_recv_buffer_size(4096).unwrap();
        let server = socket
            .connect(([127, 0, 0, 1], upstream).into())
            .await
            .unwrap();
        let (mut cr, mut cw) = client.into_split();
        let (mut sr, mut sw) = server.into_split();
        tokio::spawn(async move {
            let _ = tokio::io::copy(&mut cr, &mut sw).await;
        });
        let mut buf = vec![0u8; 4096];
        loop {
            if stalled.load(Ordering::Relaxed) {
                // Stop reading; after a while, report what piled up unread.
                tokio::time::sleep(Duration::from_secs(4)).await;
                let mut backlog = 0;
                while let Ok(Ok(n)) =
                    tokio::time::timeout(Duration::from_millis(50), sr.read(&mut buf)).await
                {
                    if n == 0 {
                        break;
                    }
                    backlog += n;
                    if backlog > (1 << 20) {
                        break;
                    }
                }
                if let Some(tx) = backlog_tx.take() {
                    let _ = tx.send(backlog);
                }
                std::future::pending::<()>().await;
            }
            match tokio::time::timeout(Duration::from_millis(20), sr.read(&mut buf)).await {
                Ok(Ok(0)) | Ok(Err(_)) => return,
                Ok(Ok(n)) => {
                    if cw.write_all(&buf[..n]).await.is_err() {
                        return;
                    }
                }
                Err(_) => {}
            }
        }
    });
    (port, stall, backlog_rx)
}

/// Plans and estimates never wait on one slow link: with a peer subscribed to every
/// output whose link stops reading, the other vehicles keep getting plans (increasing
/// `seq`, at the rate they had before), and a `stopped` plan still arrives.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_subscriber_that_stops_reading_does_not_stall_the_fleet() {
    use std::collections::HashMap;
    use std::sync::{Arc, Mutex};
    let port = free_loopback_port().unwrap();
    let mut settings = ZenohSettings::loopback_listener(port);
    // A small send buffer: a link that stops reading backs up within moments.
    settings.listen = vec![format!("tcp/127.0.0.1:{port}#so_sndbuf=8192")];
    let h = Harness::start_on(port, settings).await;
    let service = h.service.clone();
    let ids = ["slow-a", "slow-b", "slow-c"];
    for id in ids {
        // A planner that costs next to nothing, with plans of a few tens of kB (5 s of
        // trajectory): what is under test is the transport, not how a loaded machine
        // shares its cores among solves or serializes 60 s trajectories.
        let body = json!({"limits": {"v_max": 1.0, "omega_max": 2.0}, "planner": "pure-pursuit",
            "options": {"time_limit": 5.0}, "update_period": 0.1});
        service
            .put_vehicle(id, body.to_string().as_bytes())
            .await
            .unwrap();
        let mission = json!({"target": TargetMotion::constant_velocity(30.0, 5.0, 0.0, -0.2)});
        service
            .put_mission(id, mission.to_string().as_bytes())
            .await
            .unwrap();
    }
    // The slow peer, through the relay, subscribed to everything.
    let (relay, stall, backlog) = stallable_relay(port).await;
    let slow = ZenohSettings::loopback_connector(relay)
        .open()
        .await
        .unwrap();
    let slow_seen = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let seen = slow_seen.clone();
    let _slow_sub = slow
        .declare_subscriber("pursuit/**")
        .callback(move |_| {
            seen.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        })
        .await
        .unwrap();
    // The fleet on its own (healthy) session; every plan it receives is logged.
    let fleet = ZenohSettings::loopback_connector(port)
        .open()
        .await
        .unwrap();
    type PlanLog = HashMap<String, Vec<(u64, String, std::time::Instant)>>;
    let log: Arc<Mutex<PlanLog>> = Arc::default();
    let l = log.clone();
    // The observer of every plan is a session of its own, as a fleet manager's is.
    let observer = ZenohSettings::loopback_connector(port)
        .open()
        .await
        .unwrap();
    let _plans = observer
        .declare_subscriber("pursuit/vehicles/*/plan")
        .callback(move |s| {
            if let Ok(p) = serde_json::from_slice::<Plan>(&s.payload().to_bytes()) {
                l.lock()
                    .unwrap()
                    .entry(p.vehicle.clone())
                    .or_default()
                    .push((p.seq, p.mode, std::time::Instant::now()));
            }
        })
        .await
        .unwrap();
    let mut tasks = Vec::new();
    // When each vehicle first held a `stopped` plan (what it obeys, not only what an
    // observer heard).
    let held_stopped: Arc<Mutex<HashMap<String, std::time::Instant>>> = Arc::default();
    // Each vehicle's last tick and the plan it held then (for the failure message).
    type LastTick = HashMap<String, (std::time::Instant, Option<(u64, String)>)>;
    let last_tick: Arc<Mutex<LastTick>> = Arc::default();
    for (k, id) in ids.iter().enumerate() {
        let s = fleet.clone();
        let options = LinkOptions::new(*id);
        let held = held_stopped.clone();
        let last = last_tick.clone();
        tasks.push(tokio::spawn(async move {
            let mut v = sim_vehicle(State::at_rest(0.0, k as f64, 0.0), 5 + k as u64);
            link::run(&s, &options, &mut v, std::future::pending::<()>(), |tick| {
                last.lock().unwrap().insert(
                    options.id.clone(),
                    (
                        std::time::Instant::now(),
                        tick.plan.map(|p| (p.seq, p.mode.clone())),
                    ),
                );
                if tick.plan.is_some_and(|p| p.mode == "stopped") {
                    held.lock()
                        .unwrap()
                        .entry(options.id.clone())
                        .or_insert_with(std::time::Instant::now);
                }
                ControlFlow::Continue(())
            })
            .await
        }));
    }
    let count = |from: std::time::Instant, to: std::time::Instant| -> Vec<usize> {
        let log = log.lock().unwrap();
        ids.iter()
            .map(|id| {
                log.get(*id).map_or(0, |v| {
                    v.iter().filter(|(_, _, t)| *t >= from && *t < to).count()
                })
            })
            .collect()
    };
    // Before: every vehicle replanned, the slow peer hears everything.
    tokio::time::sleep(Duration::from_secs(3)).await;
    let a0 = std::time::Instant::now();
    tokio::time::sleep(Duration::from_secs(3)).await;
    let a1 = std::time::Instant::now();
    let before = count(a0, a1);
    assert!(
        slow_seen.load(std::sync::atomic::Ordering::Relaxed) > 0,
        "the slow peer is subscribed"
    );
    assert!(
        before.iter().all(|&n| n >= 5),
        "plans before the stall: {before:?}"
    );
    // The slow peer's link stops reading.
    stall.store(true, std::sync::atomic::Ordering::Relaxed);
    tokio::time::sleep(Duration::from_secs(1)).await;
    let b0 = std::time::Instant::now();
    tokio::time::sleep(Duration::from_secs(3)).await;
    // A stopped plan still gets through to its vehicle.
    let cancelled = std::time::Instant::now();
    service.cancel_mission("slow-c").await.unwrap();
    // The cancel is committed (database first): from here on the plan is the
    // transport's to deliver.
    let committed = std::time::Instant::now();
    // Wait for the stopped plan (an event), at most 3 s; then the rest of a second.
    let stopped_seen = || {
        log.lock()
            .unwrap()
            .get("slow-c")
            .is_some_and(|v| v.iter().any(|(_, m, t)| m == "stopped" && *t >= cancelled))
    };
    while !stopped_seen() && cancelled.elapsed() < Duration::from_secs(3) {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    tokio::time::sleep(Duration::from_secs(1).saturating_sub(cancelled.elapsed())).await;
    let b1 = std::time::Instant::now();
    let during = count(b0, b1);
    let unread = tokio::time::timeout(WAIT, backlog).await.unwrap().unwrap();
    assert!(unread > 0, "the slow link did back up");
    for (k, id) in ids.iter().enumerate() {
        let want = before[k] * 4 / 3 / 2;
        assert!(
            during[k] >= want,
            "{id}: {} plans in 4 s while the slow link stalled, {} in 3 s before",
            during[k],
            before[k]
        );
    }
    {
        let log = log.lock().unwrap();
        for id in ids {
            let seqs: Vec<u64> = log[id].iter().map(|(s, _, _)| *s).collect();
            assert!(
                seqs.windows(2).all(|w| w[1] >= w[0]),
                "{id}: seq never goes back: {seqs:?}"
            );
        }
        let obeyed = held_stopped
            .lock()
            .unwrap()
            .get("slow-c")
            .map(|t| t.saturating_duration_since(committed));
        assert!(
            obeyed.is_some_and(|d| d < Duration::from_millis(500)),
            "the vehicle held its stopped plan after the cancel was committed: {obeyed:?} \
             (its last tick, s after the commit, and plan then: {:?})",
            last_tick.lock().unwrap().get("slow-c").map(|(t, p)| (
                t.saturating_duration_since(committed).as_secs_f64(),
                p.clone()
            ))
        );
        let stopped = log["slow-c"]
            .iter()
            .find(|(_, m, t)| m == "stopped" && *t >= cancelled)
            .map(|(_, _, t)| t.saturating_duration_since(committed));
        assert!(
            stopped.is_some_and(|d| d < Duration::from_millis(500)),
            "stopped plan after the cancel was committed ({:?} after the call): {stopped:?}",
            committed - cancelled
        );
    }
    for t in tasks {
        t.abort();
    }
    let _ = fleet.close().await;
    let _ = slow.close().await;
    h.stop().await;
}
