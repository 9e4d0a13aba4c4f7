//! Scale-out with real Zenoh sessions on loopback: two `pursuit serve` instances
//! (in-process services, each on its own session) share the prefix `pursuit` through a
//! Zenoh router, with a fleet of simulated vehicles in closed loop.
//!
//! - A starting instance catches up with every registration and mission (query), later
//!   changes made on either instance reach the other (puts), and each instance persists
//!   them (its database, reopened afterwards, holds the fleet).
//! - Each vehicle is planned by exactly its rendezvous owner; one instance is killed
//!   (its session closed, as a crash): the survivor takes its vehicles over within the
//!   link timeout, every vehicle keeps getting plans with increasing `seq` that it
//!   accepts, and no vehicle ever gets plans from two instances interleaved.
//!
//! Every wait is on an event with a timeout.

use pursuit::model::State;
use pursuit::service::ownership::owner_of;
use pursuit::service::zenoh::{
    free_loopback_port, serve_options, Keys, ScaleOut, ServeOptions, ZenohMode, ZenohSettings,
};
use pursuit::service::{Service, ServiceConfig};
use pursuit::sim::{SensorParams, SimParams};
use pursuit::vehicle::{
    link, Autopilot, AutopilotConfig, DeadReckoning, DeadReckoningConfig, LinkOptions,
    SimulatedRobot, Vehicle,
};
use pursuit::wire::signing::Seal;
use pursuit::wire::Plan;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Session;

const WAIT: Duration = Duration::from_secs(40);
/// The vehicles' link timeout on the services (s): the take-over must come within it.
const LINK_TIMEOUT: f64 = 2.0;

/// Polls `f` every 20 ms until it holds (the state it waits on has no event).
async fn eventually(what: &str, mut f: impl FnMut() -> bool) {
    let start = Instant::now();
    while !f() {
        assert!(start.elapsed() < WAIT, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

fn config() -> ServiceConfig {
    ServiceConfig::default()
}

/// The replicated part of a `MissionState`: the mission itself and its status, without
/// what each instance numbers and stamps on its own (its database's `revision` and
/// `etag`, the `history` of transitions with their wall-clock times).
fn replicated(mut mission: Value) -> Value {
    if let Some(m) = mission.as_object_mut() {
        for local in ["revision", "etag", "history", "history_dropped"] {
            m.remove(local);
        }
    }
    mission
}

/// A client session of the router on `port`: every session of the test (instances,
/// vehicles, the spy) reaches the others through the router only (the test peers of
/// [`ZenohSettings::loopback_connector`] have gossip off, so two of them connected to
/// one router would never hear each other).
fn client(port: u16) -> ZenohSettings {
    ZenohSettings {
        mode: Some(ZenohMode::Client),
        ..ZenohSettings::loopback_connector(port)
    }
}

/// One `pursuit serve` instance: a service with its own database, on its own client
/// session of the router, serving with scale-out as `id`.
struct Instance {
    service: Service,
    session: Session,
    stop: tokio::sync::watch::Sender<bool>,
    task: tokio::task::JoinHandle<anyhow::Result<()>>,
}

impl Instance {
    async fn start(id: &str, port: u16, db: &Path) -> Self {
        let service = Service::open(ServiceConfig {
            db: Some(db.to_path_buf()),
            ..config()
        })
        .await
        .unwrap();
        let session = client(port).open().await.unwrap();
        let (stop, mut rx) = tokio::sync::watch::channel(false);
        let options = ServeOptions {
            scale_out: Some(ScaleOut {
                instance: Some(id.to_string()),
            }),
            ..ServeOptions::default()
        };
        let task = {
            let (s, svc) = (session.clone(), service.clone());
            tokio::spawn(async move {
                serve_options(&s, "pursuit", svc, options, async move {
                    let _ = rx.wait_for(|v| *v).await;
                })
                .await
            })
        };
        Self {
            service,
            session,
            stop,
            task,
        }
    }

    /// A crash as far as the others can tell: the session goes away at once (no
    /// farewell, no hand-over message); then the remains are cleaned up.
    async fn kill(self) {
        self.session.close().await.unwrap();
        let _ = self.stop.send(true);
        let _ = self.task.await;
        self.service.shutdown().await;
    }

    async fn stop(self) {
        self.service.shutdown().await;
        let _ = self.stop.send(true);
        self.task.await.unwrap().unwrap();
        self.session.close().await.unwrap();
    }
}

/// A plan as the fleet saw it on the wire.
#[derive(Debug, Clone)]
struct Seen {
    at: Instant,
    instance: String,
    epoch: u64,
    seq: u64,
    mode: String,
}

fn terminal(mode: &str) -> bool {
    matches!(mode, "stopped" | "infeasible")
}

fn sim_vehicle(start: State) -> Vehicle<SimulatedRobot> {
    let params = SimParams {
        sensors: SensorParams::ideal(),
        ..SimParams::default()
    };
    Vehicle::new(
        SimulatedRobot::new(params, start, 3, 0.0),
        Box::new(DeadReckoning::new(DeadReckoningConfig {
            geometry: params.geometry,
            ..DeadReckoningConfig::default()
        })),
        Autopilot::new(AutopilotConfig::default()),
    )
}

fn vehicle_config() -> Vec<u8> {
    json!({"limits": {"v_max": 1, "omega_max": 2}, "planner": "pure-pursuit",
           "link_timeout": LINK_TIMEOUT})
    .to_string()
    .into_bytes()
}

fn mission(k: usize) -> Vec<u8> {
    let y = 3.0 * k as f64;
    // Far and moving away: no intercept during the test.
    json!({"target": {"x": 40, "y": y + 1.0, "vx": 0.2, "vy": 0}})
        .to_string()
        .into_bytes()
}

/// Three vehicle ids owned by `a` and three by `b` (rendezvous hashing over the two).
fn fleet_ids() -> Vec<String> {
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for k in 0.. {
        let id = format!("r{k}");
        match owner_of(["a", "b"], &id) {
            Some("a") if a.len() < 3 => a.push(id),
            Some("b") if b.len() < 3 => b.push(id),
            _ => {}
        }
        if a.len() == 3 && b.len() == 3 {
            break;
        }
    }
    a.into_iter().chain(b).collect()
}

/// The vehicles and missions a reopened database holds.
async fn persisted(db: &Path) -> BTreeMap<String, bool> {
    let s = Service::open(ServiceConfig {
        db: Some(db.to_path_buf()),
        ..config()
    })
    .await
    .unwrap();
    let list = s.list_vehicles().unwrap();
    let out = list
        .as_array()
        .unwrap()
        .iter()
        .map(|v| {
            (
                v["id"].as_str().unwrap().to_string(),
                v.get("mission").is_some(),
            )
        })
        .collect();
    s.shutdown().await;
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn two_instances_share_a_prefix_and_one_takes_over_when_the_other_dies() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::new(
            std::env::var("RUST_LOG").unwrap_or_else(|_| "warn".into()),
        ))
        .with_test_writer()
        .try_init();
    let dir = tempfile::tempdir().unwrap();
    let (db_a, db_b): (PathBuf, PathBuf) = (dir.path().join("a.redb"), dir.path().join("b.redb"));
    let port = free_loopback_port().unwrap();
    let router = ZenohSettings {
        mode: Some(ZenohMode::Router),
        ..ZenohSettings::loopback_listener(port)
    }
    .open()
    .await
    .unwrap();
    let peer = || async { client(port).open().await.unwrap() };
    let keys = Keys::new("pursuit");
    let ids = fleet_ids();

    // Instance `a` alone: the first half of the fleet registered on it, two missions,
    // and a vehicle that is deleted later.
    let a = Instance::start("a", port, &db_a).await;
    // Ready: scale-out on (the transport task started) and the start-up catch-up done.
    eventually("a ready", || {
        let o = a.service.ownership();
        o.enabled() && o.owns("anything")
    })
    .await;
    for id in &ids[..3] {
        a.service.put_vehicle(id, &vehicle_config()).await.unwrap();
    }
    a.service
        .put_vehicle("ghost", &vehicle_config())
        .await
        .unwrap();
    for (k, id) in ids[..2].iter().enumerate() {
        a.service.put_mission(id, &mission(k)).await.unwrap();
    }

    // Instance `b` starts and catches up with all of it (query at start).
    let b = Instance::start("b", port, &db_b).await;
    for i in [&a, &b] {
        eventually("both instances live on both", || {
            i.service.ownership().live() == ["a", "b"]
        })
        .await;
    }
    eventually("b caught up", || {
        ids[..3]
            .iter()
            .map(String::as_str)
            .chain(["ghost"])
            .all(|id| b.service.get_vehicle(id).is_ok())
            && ids[..2].iter().all(|id| b.service.get_mission(id).is_ok())
    })
    .await;
    for id in &ids[..2] {
        assert_eq!(
            replicated(b.service.get_mission(id).unwrap()),
            replicated(a.service.get_mission(id).unwrap())
        );
    }
    // Later changes on either instance reach the other (puts).
    for id in &ids[3..] {
        b.service.put_vehicle(id, &vehicle_config()).await.unwrap();
    }
    // (A mission is put on a registered vehicle only: `a` must have heard of them.)
    eventually("b's registrations on a", || {
        ids[3..].iter().all(|id| a.service.get_vehicle(id).is_ok())
    })
    .await;
    for (k, id) in ids.iter().enumerate().skip(2) {
        let on = if k % 2 == 0 { &a } else { &b };
        on.service.put_mission(id, &mission(k)).await.unwrap();
    }
    b.service.delete_vehicle("ghost").await.unwrap();
    eventually("the fleet replicated both ways", || {
        [&a, &b].iter().all(|i| {
            ids.iter().all(|id| i.service.get_mission(id).is_ok())
                && i.service.get_vehicle("ghost").is_err()
        })
    })
    .await;
    for id in &ids {
        assert_eq!(
            a.service.get_vehicle(id).unwrap()["config"],
            b.service.get_vehicle(id).unwrap()["config"]
        );
    }
    // Bad input is refused with a clear error, never applied or replicated.
    let bad = a.service.put_mission(&ids[0], b"{not json").await;
    assert_eq!(bad.unwrap_err().code, "malformed-json");

    // Every plan on the wire: who published it, its seal's epoch, its seq.
    let spy = peer().await;
    let plans = spy
        .declare_subscriber(keys.all_vehicles("plan"))
        .await
        .unwrap();
    let seen: Arc<Mutex<BTreeMap<String, Vec<Seen>>>> = Arc::default();
    let spy_task = {
        let seen = seen.clone();
        tokio::spawn(async move {
            while let Ok(s) = plans.recv_async().await {
                let bytes = s.payload().to_bytes();
                let v: Value = serde_json::from_slice(&bytes).unwrap();
                let p: Plan = serde_json::from_slice(&bytes).unwrap();
                let seal = Seal::decode(&s.attachment().unwrap().to_bytes()).unwrap();
                seen.lock()
                    .unwrap()
                    .entry(p.vehicle)
                    .or_default()
                    .push(Seen {
                        at: Instant::now(),
                        instance: v["instance"].as_str().unwrap_or("?").to_string(),
                        epoch: seal.epoch,
                        seq: p.seq,
                        mode: p.mode,
                    });
            }
        })
    };

    // The fleet: each vehicle on its own session, reporting the seq it holds.
    let mut vehicles = Vec::new();
    let mut held = BTreeMap::new();
    for (k, id) in ids.iter().enumerate() {
        let session = peer().await;
        let (tx, rx) = tokio::sync::watch::channel(0u64);
        held.insert(id.clone(), rx);
        let (s, options) = (session.clone(), LinkOptions::new(id));
        let task = tokio::spawn(async move {
            let mut v = sim_vehicle(State::at_rest(0.0, 3.0 * k as f64, 0.0));
            link::run(&s, &options, &mut v, std::future::pending::<()>(), |tick| {
                tx.send_replace(tick.plan.map_or(0, |p| p.seq));
                ControlFlow::Continue(())
            })
            .await
        });
        vehicles.push((session, task));
    }
    let from = |id: &str, instance: &str, after: Option<Instant>| {
        seen.lock().unwrap().get(id).map_or(0, |v| {
            v.iter()
                .filter(|s| s.instance == instance && !terminal(&s.mode))
                .filter(|s| after.is_none_or(|t| s.at > t))
                .count()
        })
    };
    let summary = || {
        let s = seen.lock().unwrap();
        let mut out = String::new();
        for (id, v) in s.iter() {
            let last: Vec<String> = v
                .iter()
                .rev()
                .take(4)
                .map(|p| format!("{}:{}:{}", p.instance, p.seq, p.mode))
                .collect();
            out += &format!("{id}: {} plans, last {last:?}; ", v.len());
        }
        out
    };
    for id in &ids {
        let owner = owner_of(["a", "b"], id).unwrap();
        let what = format!("tracking plans for {id} from {owner}");
        let start = Instant::now();
        while from(id, owner, None) < 3 {
            assert!(
                start.elapsed() < WAIT,
                "timed out waiting for {what}: {}",
                summary()
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
    let before: BTreeMap<String, u64> = {
        let s = seen.lock().unwrap();
        ids.iter()
            .map(|id| (id.clone(), s[id].iter().map(|p| p.seq).max().unwrap()))
            .collect()
    };

    // `a` dies. `b` takes its vehicles over within the link timeout.
    let killed = Instant::now();
    a.kill().await;
    for id in &ids {
        eventually(
            &format!("tracking plans for {id} from b after the kill"),
            || from(id, "b", Some(killed)) >= 3,
        )
        .await;
        // The vehicle follows them: the new owner's (epoch, seq) order above the old.
        let mut rx = held[id].clone();
        tokio::time::timeout(WAIT, rx.wait_for(|s| *s > before[id]))
            .await
            .unwrap_or_else(|_| panic!("{id} never accepted b's plans"))
            .unwrap();
    }
    assert_eq!(b.service.ownership().live(), ["b"]);

    // (Closing the vehicles' sessions ends with `stopped` plans: not looked at.)
    let fleet_stopped = Instant::now();
    for (s, t) in vehicles {
        t.abort();
        let _ = t.await;
        s.close().await.unwrap();
    }
    spy_task.abort();
    let seen = std::mem::take(&mut *seen.lock().unwrap());
    for id in &ids {
        let plans: Vec<Seen> = seen[id]
            .iter()
            .filter(|p| p.at < fleet_stopped)
            .cloned()
            .collect();
        let owner = owner_of(["a", "b"], id).unwrap();
        // seq increases across the hand-over (a terminal plan's resends repeat it).
        for w in plans.windows(2) {
            assert!(
                w[1].seq > w[0].seq || (w[1].seq == w[0].seq && w[1].instance == w[0].instance),
                "{id}: seq {} after {}",
                w[1].seq,
                w[0].seq
            );
        }
        // One publisher at a time: the owner until the kill, `b` after it, never
        // interleaved.
        let publishers: Vec<&str> = plans.iter().map(|p| p.instance.as_str()).collect();
        let switches = publishers.windows(2).filter(|w| w[0] != w[1]).count();
        assert_eq!(
            publishers[0], owner,
            "{id}: first plan from {}",
            publishers[0]
        );
        assert_eq!(publishers.last(), Some(&"b"), "{id}");
        assert_eq!(switches, usize::from(owner == "a"), "{id}: {publishers:?}");
        // Nothing from `a` once `b` published after the kill. (Not a wall-clock window
        // after the kill: `a`'s last plans, put before its session closed, can reach
        // the spy through the router a few hundred ms later on a loaded host.)
        if let Some(k) = plans
            .iter()
            .position(|p| p.instance == "b" && p.at > killed)
        {
            assert!(
                plans[k..].iter().all(|p| p.instance == "b"),
                "{id}: a plan from a after b's: {publishers:?}"
            );
        }
        // Never braked by the hand-over: no `stopped` plan once tracking.
        let first_tracking = plans.iter().position(|p| !terminal(&p.mode)).unwrap();
        assert!(
            plans[first_tracking..].iter().all(|p| !terminal(&p.mode)),
            "{id}: {:?}",
            plans
                .iter()
                .map(|p| format!("{}:{}:{}", p.instance, p.seq, p.mode))
                .collect::<Vec<_>>()
        );
        if owner == "a" {
            let last_a = plans.iter().rfind(|p| p.instance == "a").unwrap();
            let first_b = plans.iter().find(|p| p.instance == "b").unwrap();
            let gap = first_b.at.saturating_duration_since(killed);
            assert!(
                gap.as_secs_f64() < LINK_TIMEOUT,
                "{id}: taken over {gap:?} after the kill"
            );
            assert!(first_b.epoch > last_a.epoch, "{id}: epoch not newer");
            assert_eq!(first_b.seq, last_a.seq + 1, "{id}: seq continues");
        }
    }

    b.stop().await;
    spy.close().await.unwrap();
    router.close().await.unwrap();
    // Each instance persisted the whole fleet, missions included.
    let expected: BTreeMap<String, bool> = ids.iter().map(|id| (id.clone(), true)).collect();
    assert_eq!(persisted(&db_a).await, expected);
    assert_eq!(persisted(&db_b).await, expected);
}
