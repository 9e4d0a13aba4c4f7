//! Trusted plans over real Zenoh sessions on loopback: the service signs its plans
//! (`serve_signed`), a simulated vehicle holding its derived key follows them, and an
//! attacker's session putting forged plans on the vehicle's plan key (a huge `seq` and
//! `t0`, no seal, an epoch-only seal, a wrong tag, another vehicle's key, a replay, and
//! even a validly signed plan from the far future) changes nothing: the vehicle keeps
//! obeying the service's next plans and closes in on its target.

use pursuit::model::trajectory::rollout;
use pursuit::model::State;
use pursuit::service::zenoh::{
    free_loopback_port, serve_signed, Keys, PlanSigner, ZenohMode, ZenohSettings,
};
use pursuit::service::{Service, ServiceConfig};
use pursuit::sim::{SensorParams, SimParams};
use pursuit::vehicle::{
    link, Autopilot, AutopilotConfig, DeadReckoning, DeadReckoningConfig, LinkOptions,
    SimulatedRobot, Vehicle,
};
use pursuit::wire::signing::{PlanKey, Seal};
use pursuit::wire::Plan;
use serde_json::json;
use std::ops::ControlFlow;
use std::time::Duration;
use zenoh::Session;

const WAIT: Duration = Duration::from_secs(30);
const EPOCH: u64 = 1_000;

/// A forged plan: what it tries, its payload, its seal (attachment) if any.
type Forgery = (&'static str, Vec<u8>, Option<Vec<u8>>);

/// What the vehicle held at its last tick.
#[derive(Debug, Clone, Default, PartialEq)]
struct Held {
    t: f64,
    seq: Option<u64>,
    t0: f64,
    mode: String,
    distance: f64,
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

/// A plan for `vehicle` that drives in a tight circle, as an attacker would send.
fn forged(vehicle: &str, seq: u64, t0: f64) -> Vec<u8> {
    let plan = Plan {
        vehicle: vehicle.into(),
        seq,
        t0,
        valid_until: t0 + 1e9,
        mode: "tracking".into(),
        trajectory: rollout(&State::at_rest(0.0, 0.0, 0.0), 0.0, &[(1.0, 2.0); 50], 0.1),
    };
    serde_json::to_vec(&plan).unwrap()
}

async fn wait_for(
    rx: &mut tokio::sync::watch::Receiver<Held>,
    what: &str,
    f: impl Fn(&Held) -> bool,
) -> Held {
    let got = match tokio::time::timeout(WAIT, rx.wait_for(|h| f(h))).await {
        Ok(r) => Some(r.unwrap().clone()),
        Err(_) => None,
    };
    got.unwrap_or_else(|| panic!("timed out waiting for {what}: last {:?}", *rx.borrow()))
}

/// The service on a router session (so that every peer's puts reach every other peer
/// through it), serving with `signer`.
struct Site {
    service: Service,
    port: u16,
    router: Session,
    stop: tokio::sync::watch::Sender<bool>,
    task: tokio::task::JoinHandle<anyhow::Result<()>>,
}

impl Site {
    async fn start(signer: PlanSigner) -> Self {
        let service = Service::open(ServiceConfig::default()).await.unwrap();
        let port = free_loopback_port().unwrap();
        let router = ZenohSettings {
            mode: Some(ZenohMode::Router),
            ..ZenohSettings::loopback_listener(port)
        }
        .open()
        .await
        .unwrap();
        let (stop, mut stop_rx) = tokio::sync::watch::channel(false);
        let task = {
            let (s, svc) = (router.clone(), service.clone());
            tokio::spawn(async move {
                serve_signed(&s, "pursuit", svc, signer, async move {
                    let _ = stop_rx.wait_for(|v| *v).await;
                })
                .await
            })
        };
        Self {
            service,
            port,
            router,
            stop,
            task,
        }
    }

    async fn stop(self) {
        self.service.shutdown().await;
        let _ = self.stop.send(true);
        self.task.await.unwrap().unwrap();
        self.router.close().await.unwrap();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forged_plans_change_nothing_and_the_service_stays_obeyed() {
    let master = PlanKey::from_hex(&"5a".repeat(32)).unwrap();
    let site = Site::start(PlanSigner::with_epoch(Some(master.clone()), EPOCH)).await;
    let (service, port) = (site.service.clone(), site.port);
    let keys = Keys::new("pursuit");

    // The vehicle, holding r1's derived key, reports what it holds at each tick.
    let target = (4.0, 1.0);
    let (held_tx, mut held) = tokio::sync::watch::channel(Held::default());
    let (vstop, mut vstop_rx) = tokio::sync::watch::channel(false);
    // The vehicle's session also listens (on its own loopback port), so that another
    // peer — the attacker below — can reach it as on an open network.
    let vehicle_port = free_loopback_port().unwrap();
    let vehicle_session: Session = ZenohSettings {
        listen: vec![format!("tcp/127.0.0.1:{vehicle_port}")],
        ..ZenohSettings::loopback_connector(port)
    }
    .open()
    .await
    .unwrap();
    let vehicle_task = {
        let s = vehicle_session.clone();
        let options = LinkOptions {
            plan_key: Some(master.for_vehicle("r1")),
            ..LinkOptions::new("r1")
        };
        tokio::spawn(async move {
            let mut v = sim_vehicle(State::at_rest(0.0, 0.0, 0.0));
            let shutdown = async move {
                let _ = vstop_rx.wait_for(|v| *v).await;
            };
            link::run(&s, &options, &mut v, shutdown, |tick| {
                let p = tick.truth.map_or((f64::NAN, f64::NAN), |s| (s.x, s.y));
                held_tx.send_replace(Held {
                    t: tick.t,
                    seq: tick.plan.map(|p| p.seq),
                    t0: tick.plan.map_or(f64::NAN, |p| p.t0),
                    mode: tick.plan.map_or(String::new(), |p| p.mode.clone()),
                    distance: (p.0 - target.0).hypot(p.1 - target.1),
                });
                ControlFlow::Continue(())
            })
            .await
        })
    };

    // The service's first (stopped) plan is taken: its signature verifies.
    wait_for(&mut held, "the first signed plan", |h| h.seq.is_some()).await;
    service
        .put_vehicle(
            "r1",
            json!({"limits": {"v_max": 1, "omega_max": 2}, "planner": "pure-pursuit",
                   "link_timeout": 60})
            .to_string()
            .as_bytes(),
        )
        .await
        .unwrap();
    service
        .put_mission(
            "r1",
            json!({"target": {"x": target.0, "y": target.1, "vx": 0, "vy": 0}})
                .to_string()
                .as_bytes(),
        )
        .await
        .unwrap();
    let tracking = wait_for(&mut held, "a tracking plan", |h| h.mode == "tracking").await;

    // A real signed plan captured off the wire, for the replay. The attacker is a peer
    // of the service and of the vehicle (the service, a peer, forwards nobody's puts).
    let attacker = ZenohSettings {
        connect: vec![
            format!("tcp/127.0.0.1:{port}"),
            format!("tcp/127.0.0.1:{vehicle_port}"),
        ],
        ..ZenohSettings::loopback_connector(port)
    }
    .open()
    .await
    .unwrap();
    let spy = attacker.declare_subscriber(keys.plan("r1")).await.unwrap();
    let captured = tokio::time::timeout(WAIT, spy.recv_async())
        .await
        .unwrap()
        .unwrap();
    let replay_body = captured.payload().to_bytes().into_owned();
    let replay_seal = captured.attachment().unwrap().to_bytes().into_owned();

    let body = forged("r1", 1_000_000_000, 1e6);
    let wrong_master = PlanKey::from_hex(&"a5".repeat(32)).unwrap();
    let r2_key = master.for_vehicle("r2");
    let r1_key = master.for_vehicle("r1");
    let mut bogus_tag = Seal::new(Some(&r1_key), "r1", u64::MAX, &body);
    if let Some(t) = bogus_tag.tag.as_mut() {
        t[0] ^= 0x80;
    }
    let forgeries: Vec<Forgery> = vec![
        ("no seal", body.clone(), None),
        (
            "epoch-only seal",
            body.clone(),
            Some(Seal::new(None, "r1", u64::MAX, &body).encode()),
        ),
        ("wrong tag", body.clone(), Some(bogus_tag.encode())),
        (
            "another master key",
            body.clone(),
            Some(Seal::new(Some(&wrong_master.for_vehicle("r1")), "r1", u64::MAX, &body).encode()),
        ),
        (
            "r2's key",
            body.clone(),
            Some(Seal::new(Some(&r2_key), "r2", u64::MAX, &body).encode()),
        ),
        // Validly signed (the key leaked, or a service with a broken clock), but its
        // t0 lies 10⁶ s ahead of the vehicle: refused all the same.
        (
            "far-future t0",
            body.clone(),
            Some(Seal::new(Some(&r1_key), "r1", EPOCH, &body).encode()),
        ),
        ("replay", replay_body, Some(replay_seal)),
    ];
    for round in 0..3 {
        for (what, body, seal) in &forgeries {
            let put = attacker.put(keys.plan("r1"), body.clone());
            let put = match seal {
                Some(s) => put.attachment(s.clone()),
                None => put,
            };
            put.await
                .unwrap_or_else(|e| panic!("putting {what} (round {round}): {e}"));
        }
        tokio::time::sleep(Duration::from_millis(150)).await;
    }

    // The service's next plans are still obeyed, and no forgery was ever held.
    let after = wait_for(&mut held, "the service's next plans", |h| {
        h.seq.is_some_and(|s| s > tracking.seq.unwrap() + 5)
    })
    .await;
    assert!(after.seq.unwrap() < 1_000_000, "{after:?}");
    assert!(after.t0 < after.t + 1.0, "{after:?}");
    let close = wait_for(&mut held, "the vehicle closing in", |h| h.distance < 0.5).await;
    assert!(close.seq.unwrap() < 1_000_000, "{close:?}");

    let _ = vstop.send(true);
    let stats = vehicle_task.await.unwrap().unwrap();
    // Every forgery but the replay is refused by its seal or its t0 (each at least once:
    // they were put three times); the replay is an old plan, ignored by its seq.
    assert!(
        stats.plans_refused >= (forgeries.len() - 1) as u64,
        "{stats:?}"
    );
    spy.undeclare().await.unwrap();
    attacker.close().await.unwrap();
    vehicle_session.close().await.unwrap();
    site.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_vehicle_with_a_key_refuses_an_unsigned_service() {
    let site = Site::start(PlanSigner::new(None)).await;
    let port = site.port;
    let keys = Keys::new("pursuit");
    let fleet = ZenohSettings::loopback_connector(port)
        .open()
        .await
        .unwrap();
    let plans = fleet.declare_subscriber(keys.plan("r1")).await.unwrap();
    let vehicle_session = ZenohSettings::loopback_connector(port)
        .open()
        .await
        .unwrap();
    let (vstop, mut vstop_rx) = tokio::sync::watch::channel(false);
    let vehicle_task = {
        let s = vehicle_session.clone();
        let options = LinkOptions {
            plan_key: Some(PlanKey::from_hex(&"11".repeat(32)).unwrap()),
            ..LinkOptions::new("r1")
        };
        tokio::spawn(async move {
            let mut v = sim_vehicle(State::at_rest(0.0, 0.0, 0.0));
            let mut held = None;
            let r = link::run(
                &s,
                &options,
                &mut v,
                async move {
                    let _ = vstop_rx.wait_for(|v| *v).await;
                },
                |tick| {
                    held = held.or(tick.plan.map(|p| p.seq));
                    ControlFlow::Continue(())
                },
            )
            .await;
            (r, held)
        })
    };
    // The service registers r1 and publishes its first (unsigned) plan.
    let s = tokio::time::timeout(WAIT, plans.recv_async())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(
        s.attachment().unwrap().to_bytes().len(),
        9,
        "epoch-only seal"
    );
    tokio::time::sleep(Duration::from_millis(500)).await;
    let _ = vstop.send(true);
    let (stats, held) = vehicle_task.await.unwrap();
    let stats = stats.unwrap();
    assert_eq!(held, None, "an unsigned plan was held");
    assert!(stats.plans_refused >= 1, "{stats:?}");
    assert_eq!(stats.plans_received, 0, "{stats:?}");
    vehicle_session.close().await.unwrap();
    fleet.close().await.unwrap();
    site.stop().await;
}
