//! The secure Zenoh profile with real sessions on loopback: the router configuration,
//! certificates, users and access-control list come from the documented command
//! (`scripts/gen-zenoh-certs`, run at test time into a temporary directory; it needs
//! `openssl`), an in-process router loads them, and the service and two vehicles
//! connect over TLS with their own credentials.
//!
//! Checked: a client without credentials, with a wrong password, or over plain TCP
//! cannot connect; an authenticated vehicle cannot put another vehicle's observations,
//! mission or liveliness token, nor any plan; the service's plans do reach the vehicle.
//! A denied message is dropped by the router, so "not received" is shown by ordering:
//! the forbidden put goes first, an allowed put of the same session follows, and once
//! the allowed one has arrived the forbidden one would have too.

use pursuit::service::zenoh::{free_loopback_port, ZenohSettings};
use std::path::{Path, PathBuf};
use std::time::Duration;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::{Sample, SampleKind};
use zenoh::Session;

const WAIT: Duration = Duration::from_secs(30);

fn generate(dir: &Path) -> PathBuf {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/gen-zenoh-certs");
    let secrets = dir.join("zenoh");
    let out = std::process::Command::new(script)
        .arg(&secrets)
        .args(["--vehicle", "r1", "--vehicle", "r2", "localhost"])
        .env("GEN_ZENOH_CERTS_LOCAL", "1")
        .output()
        .expect("running scripts/gen-zenoh-certs (needs bash and openssl)");
    assert!(
        out.status.success(),
        "gen-zenoh-certs: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    secrets
}

async fn client(config: &Path, port: u16) -> Session {
    ZenohSettings {
        config_file: Some(config.to_path_buf()),
        connect: vec![format!("tls/localhost:{port}")],
        ..ZenohSettings::default()
    }
    .open()
    .await
    .unwrap_or_else(|e| panic!("{}: {e}", config.display()))
}

/// Opening a client session with this JSON5 config gives up within seconds.
async fn refused(dir: &Path, name: &str, config: String) -> String {
    let path = dir.join(format!("{name}.json5"));
    std::fs::write(&path, config).unwrap();
    let config = zenoh::Config::from_file(&path).unwrap();
    match tokio::time::timeout(WAIT, zenoh::open(config)).await {
        Ok(Ok(s)) => {
            s.close().await.unwrap();
            panic!("the {name} client got in");
        }
        Ok(Err(e)) => e.to_string(),
        Err(_) => panic!("the {name} client neither connected nor gave up"),
    }
}

fn text(s: &Sample) -> String {
    s.payload().try_to_string().unwrap().into_owned()
}

/// Everything received so far.
fn drain(sub: &Subscriber<FifoChannelHandler<Sample>>) -> Vec<Sample> {
    let mut v = Vec::new();
    while let Ok(Some(s)) = sub.try_recv() {
        v.push(s);
    }
    v
}

/// Repeats `round` (which puts something) until `sub` has received a sample with the
/// payload `marker`, then two rounds more; returns everything `sub` received.
async fn rounds<F, Fut>(
    sub: &Subscriber<FifoChannelHandler<Sample>>,
    marker: &str,
    round: F,
) -> Vec<Sample>
where
    F: Fn(usize) -> Fut,
    Fut: std::future::Future<Output = ()>,
{
    let mut got = Vec::new();
    let mut extra = None;
    let deadline = tokio::time::Instant::now() + WAIT;
    for k in 0.. {
        assert!(
            tokio::time::Instant::now() < deadline,
            "no `{marker}` arrived"
        );
        round(k).await;
        tokio::time::sleep(Duration::from_millis(100)).await;
        got.extend(drain(sub));
        if extra.is_none() && got.iter().any(|s| text(s) == marker) {
            extra = Some(k + 2);
        }
        if extra == Some(k) {
            break;
        }
    }
    got
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_access_control_list_admits_only_what_each_identity_may_do() {
    let tmp = tempfile::tempdir().unwrap();
    let secrets = generate(tmp.path());
    let port = free_loopback_port().unwrap();
    let router = ZenohSettings {
        config_file: Some(secrets.join("zenohd.json5")),
        listen: vec![format!("tls/127.0.0.1:{port}")],
        ..ZenohSettings::default()
    }
    .open()
    .await
    .expect("the router with the generated config");

    // Unauthenticated, wrong password, plain TCP: refused.
    let ca = secrets.join("ca.pem");
    let tls = |auth: &str| {
        format!(
            r#"{{ mode: "client", connect: {{ endpoints: ["tls/localhost:{port}"], timeout_ms: 3000 }},
                 scouting: {{ multicast: {{ enabled: false }} }},
                 transport: {{ link: {{ tls: {{ root_ca_certificate: "{}" }} }} {auth} }} }}"#,
            ca.display()
        )
    };
    refused(tmp.path(), "anonymous", tls("")).await;
    refused(
        tmp.path(),
        "wrong-password",
        tls(r#", auth: { usrpwd: { user: "vehicle-r1", password: "guess" } }"#),
    )
    .await;
    refused(
        tmp.path(),
        "plain-tcp",
        format!(r#"{{ mode: "client", connect: {{ endpoints: ["tcp/127.0.0.1:{port}"], timeout_ms: 3000 }} }}"#),
    )
    .await;

    let service = client(&secrets.join("service-zenoh.json5"), port).await;
    let r1 = client(&secrets.join("vehicle-r1-zenoh.json5"), port).await;
    let r1_watch = client(&secrets.join("vehicle-r1-zenoh.json5"), port).await;
    let r2 = client(&secrets.join("vehicle-r2-zenoh.json5"), port).await;

    let observations = service
        .declare_subscriber("pursuit/vehicles/*/observations")
        .await
        .unwrap();
    let missions = service
        .declare_subscriber("pursuit/vehicles/*/mission")
        .await
        .unwrap();
    let alive = service
        .liveliness()
        .declare_subscriber("pursuit/vehicles/*/alive")
        .await
        .unwrap();
    let r1_plans = r1_watch
        .declare_subscriber("pursuit/vehicles/r1/plan")
        .await
        .unwrap();

    // r2 forges r1's observation, mission and a token of a vehicle not its own, then
    // puts its own observation: the service only ever sees r2's own.
    let _r9_token = r2
        .liveliness()
        .declare_token("pursuit/vehicles/r9/alive")
        .await
        .unwrap();
    let r2_ref = &r2;
    let got = rounds(&observations, "r2-own", |_| async move {
        let r2 = r2_ref;
        r2.put("pursuit/vehicles/r1/observations", "forged-by-r2")
            .await
            .unwrap();
        r2.put("pursuit/vehicles/r1/mission", "forged-by-r2")
            .await
            .unwrap();
        r2.put("pursuit/vehicles/r2/observations", "r2-own")
            .await
            .unwrap();
    })
    .await;
    assert!(
        got.iter().all(|s| text(s) == "r2-own"),
        "{:?}",
        got.iter().map(text).collect::<Vec<_>>()
    );
    assert!(drain(&missions).is_empty(), "a forged mission got through");

    // r1's own observations, mission and token do get through.
    let r1_ref = &r1;
    let got = rounds(&missions, "r1-mission", |_| async move {
        let r1 = r1_ref;
        r1.put("pursuit/vehicles/r1/mission", "r1-mission")
            .await
            .unwrap();
    })
    .await;
    assert!(got
        .iter()
        .all(|s| s.key_expr().as_str() == "pursuit/vehicles/r1/mission"));
    let _r1_token = r1
        .liveliness()
        .declare_token("pursuit/vehicles/r1/alive")
        .await
        .unwrap();
    let token = tokio::time::timeout(WAIT, alive.recv_async())
        .await
        .expect("r1's liveliness token")
        .unwrap();
    assert_eq!(token.kind(), SampleKind::Put);
    assert_eq!(token.key_expr().as_str(), "pursuit/vehicles/r1/alive");
    let more: Vec<String> = std::iter::from_fn(|| alive.try_recv().ok().flatten())
        .map(|s| s.key_expr().to_string())
        .collect();
    assert!(
        more.is_empty(),
        "a forged liveliness token got through: {more:?}"
    );

    // Vehicles cannot put any plan (their own key included); the service can. Each
    // round: the forgeries, then an r1 observation (so the router has handled them),
    // then the service's plan.
    let got = rounds(&r1_plans, "service-plan", |k| {
        let (r1, r2, service, observations) = (&r1, &r2, &service, &observations);
        async move {
            r1.put("pursuit/vehicles/r1/plan", "forged-by-r1")
                .await
                .unwrap();
            r2.put("pursuit/vehicles/r1/plan", "forged-by-r2")
                .await
                .unwrap();
            let marker = format!("r1-obs-{k}");
            let seen = tokio::time::timeout(WAIT, async {
                loop {
                    r1.put("pursuit/vehicles/r1/observations", marker.clone())
                        .await
                        .unwrap();
                    if let Ok(Ok(s)) =
                        tokio::time::timeout(Duration::from_millis(200), observations.recv_async())
                            .await
                    {
                        if text(&s) == marker {
                            break;
                        }
                    }
                }
            })
            .await;
            assert!(seen.is_ok(), "r1's observation {k} did not arrive");
            service
                .put("pursuit/vehicles/r1/plan", "service-plan")
                .await
                .unwrap();
        }
    })
    .await;
    let texts: Vec<String> = got.iter().map(text).collect();
    assert!(texts.iter().all(|t| t == "service-plan"), "{texts:?}");

    for s in [r1, r1_watch, r2, service, router] {
        s.close().await.unwrap();
    }
}
