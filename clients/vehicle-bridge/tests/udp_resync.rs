//! Sequence resynchronization after a reboot, on loopback (`api/robot-udp.md`,
//! "Sequence numbers"): a restarted bridge (new session nonce, its command `seq`
//! starting again at 1) is obeyed by a robot that had accepted thousands of commands
//! of the previous run, and a rebooted robot (new boot id, telemetry `seq` from 1) is
//! heard by a bridge that had accepted a high telemetry `seq`.

use pursuit::sim::{SensorParams, SimParams};
use pursuit::vehicle::Robot;
use std::time::{Duration, Instant};
use vehicle_bridge::fake_robot::{FakeRobot, FakeRobotConfig};
use vehicle_bridge::protocol::{CommandMsg, TelemetryMsg, TELEMETRY_LEN};
use vehicle_bridge::udp_robot::{UdpRobot, UdpRobotConfig};

fn bridge(robot: std::net::SocketAddr, params: &SimParams) -> UdpRobot {
    UdpRobot::new(&UdpRobotConfig {
        robot,
        bind: "127.0.0.1:0".parse().unwrap(),
        geometry: params.geometry,
        timeout_ms: 150,
        camera: None,
        camera_source: None,
    })
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_bridge_is_obeyed_at_once() {
    let params = SimParams {
        sensors: SensorParams::ideal(),
        ..SimParams::default()
    };
    let mut cfg = FakeRobotConfig::new("127.0.0.1:0".parse().unwrap());
    cfg.params = params;
    let fake = FakeRobot::spawn(cfg).await.unwrap();

    // The first run: 20 000 commands, so the robot's last accepted seq is high.
    let mut first = bridge(fake.addr(), &params);
    for _ in 0..20_000 {
        first.command(0.2, 0.0);
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    while first.stats().acked < 19_000 {
        assert!(
            Instant::now() < deadline,
            "the robot never acked the first run: {:?}",
            first.stats()
        );
        first.command(0.2, 0.0);
        tokio::time::sleep(Duration::from_millis(20)).await;
        first.read(0.0);
    }
    drop(first);

    // The bridge restarts: its seq starts again at 1, with a new session nonce. The
    // robot acknowledges its commands within a few ticks (without the nonce it would
    // drop them until seq passed 19 000: minutes at 50 Hz).
    let mut second = bridge(fake.addr(), &params);
    let start = Instant::now();
    let acked = loop {
        assert!(
            start.elapsed() < Duration::from_secs(3),
            "the restarted bridge is ignored: {:?}",
            second.stats()
        );
        second.command(0.3, 0.0);
        tokio::time::sleep(Duration::from_millis(20)).await;
        second.read(0.0);
        let s = second.stats();
        if s.telemetry > 0 && s.acked > 0 && s.acked < 1_000 {
            break s.acked;
        }
    };
    assert!(acked <= second.stats().commands_sent as u32);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rebooted_robot_is_heard_at_once() {
    let params = SimParams::default();
    // The test plays the microcontroller on a raw socket.
    let mcu = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let mut host = bridge(mcu.local_addr().unwrap(), &params);
    host.command(0.0, 0.0);
    let mut buf = [0u8; 64];
    let (n, host_addr) = tokio::time::timeout(Duration::from_secs(5), mcu.recv_from(&mut buf))
        .await
        .unwrap()
        .unwrap();
    let cmd = CommandMsg::decode(&buf[..n]).unwrap();
    assert_ne!(cmd.session, 0);
    let report = |boot: u32, seq: u32, t_us: u64, enc: i32| TelemetryMsg {
        flags: 0,
        seq,
        ack: cmd.seq,
        t_us,
        enc_left: enc,
        enc_right: enc,
        ax: 0.0,
        ay: 0.0,
        wz: 0.0,
        ticks_per_rev: 1000,
        boot,
    };
    let send = |m: TelemetryMsg| {
        let b = m.encode();
        assert_eq!(b.len(), TELEMETRY_LEN);
        let (mcu, to) = (&mcu, host_addr);
        async move {
            mcu.send_to(&b, to).await.unwrap();
        }
    };
    async fn settle() {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // Long-running robot: high seq, big clock and counts.
    send(report(11, 3_000_000, 60_000_000_000, 500_000)).await;
    send(report(11, 3_000_001, 60_000_020_000, 500_010)).await;
    settle().await;
    host.read(1.0);
    assert_eq!(host.stats().telemetry, 2);
    // An old one of the same run is still refused.
    send(report(11, 2_999_000, 59_000_000_000, 0)).await;
    settle().await;
    host.read(1.1);
    assert_eq!(host.stats().rejected, 1);

    // It reboots: new boot id, seq, clock and counts from zero. Accepted at once, and
    // wheel speeds come again from the second report of the new boot.
    send(report(12, 1, 20_000, 0)).await;
    settle().await;
    let o = host.read(1.2);
    assert_eq!(host.stats().telemetry, 3, "{:?}", host.stats());
    assert_eq!(host.stats().robot_reboots, 1);
    assert!(o.wheels.is_none(), "no speed across a reboot");
    send(report(12, 2, 40_000, 10)).await;
    settle().await;
    let o = host.read(1.3);
    let w = o.wheels.expect("wheel speeds after the reboot");
    // 10 counts of 1000 per rev in 20 ms.
    let expect = 10.0 * std::f64::consts::TAU / 1000.0 / 0.02;
    assert!((w.left - expect).abs() < 1e-9, "{w:?}");
}
