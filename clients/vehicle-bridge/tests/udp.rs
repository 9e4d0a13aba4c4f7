//! The real-robot path on loopback: `UdpRobot` ↔ the fake microcontroller (simulator
//! behind the UDP protocol) plus simulated marker detections through the camera
//! transform, then the robot-side command timeout.

use pursuit::model::State;
use pursuit::sim::{SensorParams, SimParams};
use pursuit::vehicle::camera::{CameraConfig, CameraMount, MarkerRole, RegisteredMarker};
use pursuit::vehicle::{DeadReckoning, DeadReckoningConfig, LocalEstimator, Robot};
use std::time::{Duration, Instant};
use vehicle_bridge::fake_robot::{FakeRobot, FakeRobotConfig};
use vehicle_bridge::udp_robot::{UdpRobot, UdpRobotConfig};

fn camera() -> CameraConfig {
    CameraConfig {
        camera: CameraMount {
            x: -1.0,
            y: 0.0,
            height: 3.0,
            tilt: 1.1,
            pan: 0.0,
            fx: 900.0,
            fy: 900.0,
            cx: 640.0,
            cy: 480.0,
        },
        markers: vec![RegisteredMarker {
            id: 4,
            role: MarkerRole::Pursuer,
            height: 0.1,
            yaw_offset: 0.0,
            radius: None,
            buffer: None,
            name: None,
        }],
    }
}

fn free_udp_port() -> u16 {
    let s = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    s.local_addr().unwrap().port()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wheels_encoders_imu_and_camera_over_loopback() {
    let cam_addr: std::net::SocketAddr = format!("127.0.0.1:{}", free_udp_port()).parse().unwrap();
    let params = SimParams {
        sensors: SensorParams::ideal(),
        ..SimParams::default()
    };
    let mut cfg = FakeRobotConfig::new("127.0.0.1:0".parse().unwrap());
    cfg.params = params;
    cfg.initial = State::at_rest(0.5, 0.2, 0.3);
    cfg.camera = Some((cam_addr, camera()));
    let fake = FakeRobot::spawn(cfg).await.unwrap();

    let mut robot = UdpRobot::new(&UdpRobotConfig {
        robot: fake.addr(),
        bind: "127.0.0.1:0".parse().unwrap(),
        geometry: params.geometry,
        timeout_ms: 150,
        camera: Some((cam_addr, camera())),
        camera_source: fake.camera_addr(),
    })
    .unwrap();
    // A stranger's detection (a pose far away) is dropped.
    let stranger = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    stranger
        .send_to(br#"{"id": 4, "center": [10.0, 10.0]}"#, cam_addr)
        .unwrap();
    let mut est = DeadReckoning::new(DeadReckoningConfig {
        geometry: params.geometry,
        ..DeadReckoningConfig::default()
    });

    let start = Instant::now();
    let mut wheels_seen = 0;
    let mut poses_seen = 0;
    let mut imu_seen = 0;
    let mut ticker = tokio::time::interval(Duration::from_millis(20));
    while start.elapsed() < Duration::from_millis(1500) {
        ticker.tick().await;
        let t = start.elapsed().as_secs_f64();
        let obs = robot.read(t);
        if let Some(w) = obs.wheels {
            wheels_seen += 1;
            assert!(w.left.is_finite() && w.right.is_finite());
        }
        if let Some(p) = obs.pose {
            poses_seen += 1;
            assert!((p.theta - 0.3).abs() < 0.05, "{p:?}");
        }
        imu_seen += usize::from(obs.imu.is_some());
        est.update(&obs);
        robot.command(0.3, 0.0);
    }
    let truth = fake.truth();
    assert!(fake.commands_applied() > 40);
    assert!(wheels_seen > 30, "{wheels_seen}");
    assert!(imu_seen > 30, "{imu_seen}");
    assert!(poses_seen > 5, "{poses_seen}");
    let stats = robot.stats();
    assert!(stats.telemetry > 30 && stats.camera_frames > 5, "{stats:?}");
    assert_eq!(stats.camera_rejected, 1, "{stats:?}");
    // Moved forward along θ = 0.3 by roughly 0.3 m/s for 1.5 s.
    let moved = (truth.x - 0.5).hypot(truth.y - 0.2);
    assert!(moved > 0.3 && moved < 0.5, "{truth:?}");
    assert!((truth.v - 0.3).abs() < 0.02, "{truth:?}");
    // The local estimate (encoders + camera through the ground-plane transform)
    // agrees with the truth.
    let e = est.estimate(start.elapsed().as_secs_f64()).unwrap();
    assert!(
        (e.x - truth.x).hypot(e.y - truth.y) < 0.05,
        "{e:?} vs {truth:?}"
    );
    assert!((e.v - 0.3).abs() < 0.03);

    // Stop commanding: the robot's own timeout (150 ms) stops the wheels.
    let quiet = Instant::now();
    let mut stopped = false;
    while quiet.elapsed() < Duration::from_secs(3) {
        tokio::time::sleep(Duration::from_millis(50)).await;
        let t = start.elapsed().as_secs_f64();
        let obs = robot.read(t);
        if fake.truth().v.abs() < 1e-3 {
            if let Some(w) = obs.wheels {
                stopped = w.left.abs() < 0.05 && w.right.abs() < 0.05;
            }
            if stopped {
                break;
            }
        }
    }
    assert!(stopped, "robot kept driving after the command timeout");
}
