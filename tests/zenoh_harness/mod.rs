//! What the Zenoh transport tests share: the service on a loopback Zenoh listener
//! ([`Harness`]) and a real-time simulated vehicle ([`sim_vehicle`]).
#![allow(dead_code)] // each test crate uses its part

use pursuit::model::State;
use pursuit::service::zenoh::{free_loopback_port, serve, ZenohSettings};
use pursuit::service::{Service, ServiceConfig};
use pursuit::sim::{SensorParams, SimParams};
use pursuit::vehicle::{
    Autopilot, AutopilotConfig, DeadReckoning, DeadReckoningConfig, SimulatedRobot, Vehicle,
};
use std::time::Duration;
use zenoh::Session;

pub const WAIT: Duration = Duration::from_secs(30);

pub struct Harness {
    pub service: Service,
    pub port: u16,
    pub service_session: Session,
    stop: tokio::sync::watch::Sender<bool>,
    task: tokio::task::JoinHandle<anyhow::Result<()>>,
}

impl Harness {
    pub async fn start() -> Self {
        let port = free_loopback_port().unwrap();
        Self::start_on(port, ZenohSettings::loopback_listener(port)).await
    }

    /// The service on a session opened from `settings`, which listen on `port`.
    pub async fn start_on(port: u16, settings: ZenohSettings) -> Self {
        let service = Service::open(ServiceConfig::default()).await.unwrap();
        let service_session = settings.open().await.unwrap();
        let (stop, mut rx) = tokio::sync::watch::channel(false);
        let task = {
            let (s, svc) = (service_session.clone(), service.clone());
            tokio::spawn(async move {
                serve(&s, "pursuit", svc, async move {
                    let _ = rx.wait_for(|v| *v).await;
                })
                .await
            })
        };
        Self {
            service,
            port,
            service_session,
            stop,
            task,
        }
    }

    pub async fn peer(&self) -> Session {
        ZenohSettings::loopback_connector(self.port)
            .open()
            .await
            .unwrap()
    }

    pub async fn stop(self) {
        // As `pursuit serve` does: the service first (farewell plans), then the
        // transport, then the session.
        self.service.shutdown().await;
        let _ = self.stop.send(true);
        self.task.await.unwrap().unwrap();
        self.service_session.close().await.unwrap();
    }
}

pub fn sim_vehicle(start: State, seed: u64) -> Vehicle<SimulatedRobot> {
    let params = SimParams {
        sensors: SensorParams::ideal(),
        ..SimParams::default()
    };
    Vehicle::new(
        SimulatedRobot::new(params, start, seed, 0.0),
        Box::new(DeadReckoning::new(DeadReckoningConfig {
            geometry: params.geometry,
            ..DeadReckoningConfig::default()
        })),
        Autopilot::new(AutopilotConfig::default()),
    )
}
