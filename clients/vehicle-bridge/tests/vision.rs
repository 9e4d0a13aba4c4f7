//! The camera pipeline on synthetic overhead frames with known ground truth: tag36h11
//! markers rendered through a calibrated, distorting camera (blur, noise, uneven
//! light), detected by the real detector and mapped to the ground.

mod common;

use pursuit::model::{wrap_angle, State};
use pursuit::sim::{SensorParams, SimParams};
use pursuit::vehicle::{Robot, SimulatedRobot};
use std::sync::Arc;
use std::time::{Duration, Instant};
use vehicle_bridge::vision::detector::{Detector, DetectorConfig, Family};
use vehicle_bridge::vision::lens::Calibration;
use vehicle_bridge::vision::markers::{fixes, Scene, TagMap};
use vehicle_bridge::vision::render::{clutter, render, Patch, RenderOptions};
use vehicle_bridge::vision::source::{CameraRobot, CameraThread, RenderSource, TruthCell};

fn hard_light(seed: u64) -> RenderOptions {
    RenderOptions {
        level: 200.0,
        gradient: 0.4,
        vignette: 0.35,
        floor: 0.45,
        blur: 0.8,
        noise: 3.0,
        supersample: 4,
        seed,
    }
}

const MAP: &str = "
family: tag36h11
size: 0.1
pursuer: [{id: 3}]
target: [{id: 7}]
obstacles:
  - {name: box, markers: [{id: 11}], polygon: [[-0.3, -0.2], [0.3, -0.2], [0.3, 0.2], [-0.3, 0.2]]}
";

#[test]
fn pose_within_a_centimetre_and_half_a_degree() {
    let map = TagMap::parse(MAP).unwrap();
    let mut det = Detector::new(DetectorConfig::default()).unwrap();
    for (w, h) in [(1280, 720), (1920, 1080)] {
        let cam = common::overhead_camera(w, h);
        // Markers spread over the view: near the centre, towards a corner (strongest
        // distortion) and an edge, at assorted headings.
        let corner = cam.to_ground(w as f64 * 0.1, h as f64 * 0.12, 0.0).unwrap();
        let edge = cam
            .to_ground(w as f64 * 0.85, h as f64 * 0.55, 0.0)
            .unwrap();
        let truth = [
            (3, 1.05, 0.45, 0.7),
            (7, corner.0, corner.1, -2.6),
            (11, edge.0, edge.1, 1.9),
        ];
        let patches: Vec<Patch> = truth
            .iter()
            .map(|&(id, x, y, th)| Patch::tag(Family::Tag36h11, id, 0.1, x, y, 0.0, th).unwrap())
            .collect();
        let img = render(&cam, &patches, &hard_light(w as u64));
        let dets = det.detect(&img).unwrap();
        assert_eq!(dets.len(), 3, "{w}×{h}: {dets:?}");
        let fx = fixes(&cam, &map, &dets);
        assert_eq!(fx.len(), 3);
        for &(id, x, y, th) in &truth {
            let f = fx.iter().find(|f| f.marker.id == id).unwrap();
            let e = (f.pose.x - x).hypot(f.pose.y - y);
            let eh = wrap_angle(f.pose.theta - th).abs().to_degrees();
            println!("{w}×{h} id {id}: {:.2} mm, {eh:.3}°", e * 1e3);
            assert!(e <= 0.01, "{w}×{h} id {id}: position error {e} m");
            assert!(eh <= 0.5, "{w}×{h} id {id}: heading error {eh}°");
            assert!((f.pose.side - 0.1).abs() < 0.005);
        }
        // The marker map turns them into the observation.
        let mut scene = Scene::new(map.clone());
        let mut obs = pursuit::wire::Observation::default();
        let seen = scene.apply(0.0, &fx, &mut obs);
        let p = obs.pose.unwrap();
        assert!((p.x - 1.05).abs() < 0.01 && (p.y - 0.45).abs() < 0.01);
        assert!(seen.target.is_some());
        let o = &obs.obstacles.unwrap()[0];
        assert!((o.center0().x - edge.0).abs() < 0.01 && (o.center0().y - edge.1).abs() < 0.01);
        assert!((o.body_radius() - 0.3f64.hypot(0.2)).abs() < 1e-9);
    }
}

/// Detected corners carry no systematic offset against the calibration's pixel
/// convention (pixel centres at integers): half a pixel of convention mismatch is a
/// 0.5 px mean error in both axes, several millimetres on the ground.
#[test]
fn corners_have_no_half_pixel_bias() {
    let mut det = Detector::new(DetectorConfig::default()).unwrap();
    let cam = common::overhead_camera(1280, 720);
    // Twelve markers over the view at assorted headings.
    let mut truth = Vec::new();
    for k in 0..12u32 {
        let (u, v) = (
            160.0 + 320.0 * (k % 4) as f64,
            140.0 + 220.0 * (k / 4) as f64,
        );
        let (x, y) = cam.to_ground(u, v, 0.0).unwrap();
        truth.push((k, x, y, 0.53 * k as f64));
    }
    let patches: Vec<Patch> = truth
        .iter()
        .map(|&(id, x, y, th)| Patch::tag(Family::Tag36h11, id, 0.14, x, y, 0.0, th).unwrap())
        .collect();
    let opts = RenderOptions {
        blur: 0.6,
        ..RenderOptions::default()
    };
    let dets = det.detect(&render(&cam, &patches, &opts)).unwrap();
    assert_eq!(dets.len(), truth.len(), "{dets:?}");
    let (mut du, mut dv) = (0.0, 0.0);
    for d in &dets {
        let &(_, x, y, th) = &truth[d.id as usize];
        let (s, c) = f64::sin_cos(th);
        // The printed tag's top-left, top-right, bottom-right, bottom-left corners in
        // (forward, left) of the marker.
        for (k, (f, l)) in [(0.07, 0.07), (0.07, -0.07), (-0.07, -0.07), (-0.07, 0.07)]
            .into_iter()
            .enumerate()
        {
            let (u, v) = cam
                .to_pixel(x + c * f - s * l, y + s * f + c * l, 0.0)
                .unwrap();
            du += d.corners[k][0] - u;
            dv += d.corners[k][1] - v;
        }
    }
    let n = 4.0 * dets.len() as f64;
    let (du, dv) = (du / n, dv / n);
    println!("mean corner offset: ({du:.3}, {dv:.3}) px");
    assert!(
        du.abs() < 0.1 && dv.abs() < 0.1,
        "mean corner offset ({du}, {dv}) px"
    );
}

#[test]
fn no_detections_in_marker_free_clutter() {
    let mut det = Detector::new(DetectorConfig::default()).unwrap();
    for (k, (w, h)) in [(1280, 720), (1920, 1080)].into_iter().enumerate() {
        let cam = common::overhead_camera(w, h);
        // Tag-like decoys: black squares in a white ring with random interior bits.
        let img = render(
            &cam,
            &clutter(&cam, 60, 10 + k as u64),
            &hard_light(k as u64),
        );
        let dets = det.detect(&img).unwrap();
        assert!(dets.is_empty(), "{w}×{h}: false detections {dets:?}");
    }
}

#[test]
fn a_marker_half_out_of_frame_is_not_reported_wrong() {
    let map = TagMap::parse(MAP).unwrap();
    let mut det = Detector::new(DetectorConfig::default()).unwrap();
    let cam = common::overhead_camera(1280, 720);
    // Centres on the left, right, top and bottom borders, plus one in full view.
    let inside = (1.0, 0.5, 0.3);
    let mut placed = vec![(3, inside.0, inside.1, inside.2)];
    for (k, (u, v)) in [(0.0, 300.0), (1279.0, 420.0), (500.0, 0.0), (800.0, 719.0)]
        .into_iter()
        .enumerate()
    {
        let (x, y) = cam.to_ground(u, v, 0.0).unwrap();
        placed.push((7 + 4 * k as u32, x, y, 0.4 * k as f64));
    }
    let patches: Vec<Patch> = placed
        .iter()
        .map(|&(id, x, y, th)| Patch::tag(Family::Tag36h11, id, 0.1, x, y, 0.0, th).unwrap())
        .collect();
    let img = render(&cam, &patches, &hard_light(5));
    let dets = det.detect(&img).unwrap();
    for d in &dets {
        let &(_, x, y, th) = placed.iter().find(|p| p.0 == d.id).expect("a real id");
        let p = vehicle_bridge::vision::detector::ground_pose(&cam, &d.corners, 0.0).unwrap();
        assert!(
            (p.x - x).hypot(p.y - y) < 0.01 && wrap_angle(p.theta - th).abs() < 0.01,
            "id {} reported at {p:?}, truth ({x}, {y}, {th})",
            d.id
        );
    }
    assert!(
        dets.iter().any(|d| d.id == 3),
        "the marker in view: {dets:?}"
    );
    assert!(fixes(&cam, &map, &dets)
        .iter()
        .all(|f| f.marker.id == 3 || f.marker.id == 7));
}

#[test]
fn calibration_file_round_trip_drives_the_same_model() {
    let cam = common::overhead_camera(1280, 720);
    let cal = Calibration {
        name: Some("test".into()),
        model: cam,
    };
    assert_eq!(Calibration::parse(&cal.to_yaml()).unwrap().model, cam);
}

/// The simulator seen through rendered frames and the real detector: fixes arrive on
/// the camera thread, stamped at capture, and agree with the truth.
#[test]
fn simulated_robot_through_rendered_frames() {
    let cal = Calibration::parse(vehicle_bridge::camera_tools::DEFAULT_CALIBRATION).unwrap();
    let map = TagMap::parse(vehicle_bridge::camera_tools::DEFAULT_MARKERS).unwrap();
    let params = SimParams {
        sensors: SensorParams::ideal(),
        ..SimParams::default()
    };
    let sim = SimulatedRobot::new(params, State::at_rest(1.5, 1.0, 0.4), 1, 0.0);
    let truth: TruthCell = Arc::default();
    let source = RenderSource::new(
        cal.model,
        map.clone(),
        truth.clone(),
        10.0,
        RenderOptions {
            blur: 0.7,
            noise: 2.0,
            supersample: 2,
            ..RenderOptions::default()
        },
    )
    .unwrap();
    let detector = Detector::new(DetectorConfig::default()).unwrap();
    let thread = CameraThread::spawn(Box::new(source), detector, cal.model, map.clone());
    let mut robot = CameraRobot::new(sim, thread, Scene::new(map), 1.0, true, Some(truth));
    let start = Instant::now();
    let mut fixes_seen = 0;
    while start.elapsed() < Duration::from_secs(3) && fixes_seen < 4 {
        std::thread::sleep(Duration::from_millis(20));
        let t = start.elapsed().as_secs_f64();
        robot.command(0.2, 0.1);
        let obs = robot.read(t);
        if let Some(p) = obs.pose {
            fixes_seen += 1;
            let tc = p.t.unwrap();
            assert!(tc <= t && tc > t - 1.0, "capture {tc} at {t}");
        }
    }
    let s = robot.stats().clone();
    assert!(fixes_seen >= 2, "{s:?}");
    assert!(
        s.compared >= 2 && s.position_max < 0.01 && s.heading_max < 0.5f64.to_radians(),
        "{s:?}"
    );
    assert!(s.latency_max > 0.0 && s.error.is_none(), "{s:?}");
}

/// Region-of-interest tracking between whole-frame searches: on a sequence of moving
/// markers the tracker reports every marker in every frame, with the whole-frame
/// detector's corners and a pose as accurate; a marker that enters the view is found
/// by the next whole-frame search; the frames between do not search it.
#[test]
fn tracking_follows_moving_markers_like_whole_frame_search() {
    use vehicle_bridge::vision::track::{Tracker, TrackerConfig};
    let cam = common::overhead_camera(1280, 720);
    let full_every = 4;
    let mut tracker = Tracker::new(
        DetectorConfig::default(),
        TrackerConfig {
            full_every,
            ..TrackerConfig::default()
        },
    )
    .unwrap();
    let mut whole = Detector::new(DetectorConfig::default()).unwrap();
    // Three markers moving 6–9 px per frame; a fourth appears at frame 5.
    let start = [
        (300.0, 200.0, 6.0, 3.0),
        (900.0, 500.0, -7.0, 2.0),
        (640.0, 360.0, 4.0, -8.0),
    ];
    let mut entered_seen_at = None;
    for k in 0..12 {
        let mut truth: Vec<(u32, f64, f64, f64)> = start
            .iter()
            .enumerate()
            .map(|(i, &(u, v, du, dv))| {
                let (x, y) = cam
                    .to_ground(u + du * k as f64, v + dv * k as f64, 0.0)
                    .unwrap();
                (i as u32 * 4 + 2, x, y, 0.5 * i as f64 + 0.03 * k as f64)
            })
            .collect();
        if k >= 5 {
            let (x, y) = cam.to_ground(1000.0, 150.0, 0.0).unwrap();
            truth.push((30, x, y, -1.0));
        }
        let patches: Vec<Patch> = truth
            .iter()
            .map(|&(id, x, y, th)| Patch::tag(Family::Tag36h11, id, 0.1, x, y, 0.0, th).unwrap())
            .collect();
        let img = render(&cam, &patches, &hard_light(100 + k));
        let tracked = tracker.detect(&img).unwrap();
        let reference = whole.detect(&img).unwrap();
        assert_eq!(reference.len(), truth.len(), "frame {k}: {reference:?}");
        for r in &reference {
            let d = tracked.iter().find(|d| d.id == r.id);
            if r.id == 30 && d.is_none() {
                // Not tracked yet: found at the next whole-frame search.
                assert!(
                    entered_seen_at.is_none(),
                    "frame {k}: lost after it was found"
                );
                continue;
            }
            let d = d.unwrap_or_else(|| panic!("frame {k}: id {} not tracked", r.id));
            if r.id == 30 && entered_seen_at.is_none() {
                entered_seen_at = Some(k);
            }
            for (a, b) in d.corners.iter().zip(&r.corners) {
                assert!(
                    (a[0] - b[0]).hypot(a[1] - b[1]) < 0.25,
                    "frame {k} id {}: tracked corner {a:?}, whole-frame {b:?}",
                    r.id
                );
            }
            let &(_, x, y, th) = truth.iter().find(|t| t.0 == d.id).unwrap();
            let p = vehicle_bridge::vision::detector::ground_pose(&cam, &d.corners, 0.0).unwrap();
            assert!(
                (p.x - x).hypot(p.y - y) <= 0.01,
                "frame {k} id {}: {p:?}",
                d.id
            );
            assert!(wrap_angle(p.theta - th).abs().to_degrees() <= 0.5);
        }
        assert_eq!(
            tracked.len(),
            reference.len() - usize::from(k >= 5 && entered_seen_at.is_none())
        );
    }
    // Whole-frame searches at frames 0, 4, 8: the newcomer (frame 5) is found at 8.
    assert_eq!(entered_seen_at, Some(8));
}
