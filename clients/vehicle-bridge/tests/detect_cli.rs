//! `vehicle-bridge detect` end to end: a rendered frame written as PNG, the calibration
//! and marker map as files, the JSON report; and exit status 2 on bad input.

use std::process::Command;
use vehicle_bridge::vision::detector::Family;
use vehicle_bridge::vision::lens::Calibration;
use vehicle_bridge::vision::render::{render, Patch, RenderOptions};

fn bridge() -> Command {
    Command::new(env!("CARGO_BIN_EXE_vehicle-bridge"))
}

#[test]
fn detect_prints_detections_poses_and_obstacles() {
    let dir = tempfile::tempdir().unwrap();
    let cal_path = dir.path().join("cal.yaml");
    std::fs::write(&cal_path, vehicle_bridge::camera_tools::DEFAULT_CALIBRATION).unwrap();
    let cal = Calibration::parse(vehicle_bridge::camera_tools::DEFAULT_CALIBRATION).unwrap();
    let markers = dir.path().join("markers.yaml");
    std::fs::write(&markers, vehicle_bridge::camera_tools::DEFAULT_MARKERS).unwrap();
    // The default map: pursuer 0 (0.16 m, 0.12 m up), disc 10 (0.3 m up), square
    // corners 20–23 on the ground.
    let square = [(3.0, 0.0), (3.5, 0.0), (3.5, 0.5), (3.0, 0.5)];
    let mut patches = vec![
        Patch::tag(Family::Tag36h11, 0, 0.16, 1.0, 1.5, 0.12, 0.5).unwrap(),
        Patch::tag(Family::Tag36h11, 10, 0.16, 2.0, 1.0, 0.3, 0.0).unwrap(),
    ];
    for (k, (x, y)) in square.iter().enumerate() {
        patches.push(Patch::tag(Family::Tag36h11, 20 + k as u32, 0.16, *x, *y, 0.0, 1.0).unwrap());
    }
    let img = render(
        &cal.model,
        &patches,
        &RenderOptions {
            blur: 0.6,
            noise: 2.0,
            ..RenderOptions::default()
        },
    );
    let png = dir.path().join("frame.png");
    std::fs::write(&png, img.to_png().unwrap()).unwrap();
    let out = bridge()
        .args(["detect", "--image"])
        .arg(&png)
        .arg("--camera-config")
        .arg(&cal_path)
        .arg("--markers")
        .arg(&markers)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let dets = v["detections"].as_array().unwrap();
    assert_eq!(dets.len(), 6, "{v:#}");
    for d in dets {
        assert_eq!(d["family"], "tag36h11");
        assert_eq!(d["corners"].as_array().unwrap().len(), 4);
        assert!(d["decision_margin"].as_f64().unwrap() > 20.0);
        assert!(d["pose"]["theta"].is_number());
    }
    let p = &v["pursuer"];
    assert!((p["x"].as_f64().unwrap() - 1.0).abs() < 0.01, "{p}");
    assert!((p["theta"].as_f64().unwrap() - 0.5).abs() < 0.01, "{p}");
    let obst = v["obstacles"].as_array().unwrap();
    assert_eq!(obst.len(), 2, "{v:#}");
    let sq = obst.iter().find(|o| o["id"] == "square").unwrap();
    assert!((sq["x"].as_f64().unwrap() - 3.25).abs() < 0.01, "{sq}");
    assert!(
        (sq["radius"].as_f64().unwrap() - 0.25f64.hypot(0.25)).abs() < 0.01,
        "{sq}"
    );
}

#[test]
fn bad_input_exits_2_with_a_message() {
    let dir = tempfile::tempdir().unwrap();
    let cal = dir.path().join("cal.yaml");
    std::fs::write(&cal, vehicle_bridge::camera_tools::DEFAULT_CALIBRATION).unwrap();
    let junk = dir.path().join("junk.png");
    std::fs::write(&junk, b"not an image").unwrap();
    let run = |image: &std::path::Path, cal: &std::path::Path| {
        let out = bridge()
            .arg("detect")
            .arg("--image")
            .arg(image)
            .arg("--camera-config")
            .arg(cal)
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    };
    let (code, err) = run(&junk, &cal);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("junk.png"), "{err}");
    let (code, err) = run(&dir.path().join("missing.png"), &cal);
    assert_eq!(code, Some(2), "{err}");
    let bad = dir.path().join("bad.yaml");
    std::fs::write(
        &bad,
        "image_width: 640\nimage_height: 480\ncamera_matrix: {rows: 3, cols: 3, data: [1, 2]}\n",
    )
    .unwrap();
    let (code, err) = run(&junk, &bad);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("camera_matrix"), "{err}");
}
