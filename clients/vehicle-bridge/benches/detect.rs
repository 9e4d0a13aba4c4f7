//! Detection time per frame: the AprilTag detector on rendered 1280×720 and 1920×1080
//! overhead frames (four 10 cm tag36h11 markers 2.5 m below the camera, blur, noise,
//! uneven light), at decimation 1 (full resolution) and 2 (the default). Run on one core:
//! `RAYON_NUM_THREADS=1 cargo bench -p vehicle-bridge --bench detect`.
//! The accuracy of the same pipeline is checked in `tests/vision.rs`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::f64::consts::FRAC_PI_2;
use vehicle_bridge::vision::detector::{Detector, DetectorConfig, Family};
use vehicle_bridge::vision::lens::{CameraModel, Distortion, Lens, Mount};
use vehicle_bridge::vision::render::{render, Patch, RenderOptions};

fn frame(w: u32, h: u32) -> (CameraModel, vehicle_bridge::vision::detector::GrayImage) {
    let f = w as f64 * 0.72;
    let lens = Lens {
        fx: f,
        fy: f,
        cx: w as f64 / 2.0,
        cy: h as f64 / 2.0,
        skew: 0.0,
        distortion: Distortion {
            k1: -0.24,
            k2: 0.07,
            ..Distortion::default()
        },
    };
    let mount = Mount {
        x: 0.0,
        y: 0.0,
        height: 2.5,
        tilt: FRAC_PI_2,
        pan: 0.0,
    };
    let cam = CameraModel::new(w, h, lens, &mount).unwrap();
    let patches: Vec<Patch> = [
        (0, 0.0, 0.0, 0.3),
        (1, 0.8, 0.4, 1.0),
        (2, -0.9, -0.5, 2.0),
        (3, 0.5, -0.6, -1.0),
    ]
    .iter()
    .map(|&(id, x, y, th)| Patch::tag(Family::Tag36h11, id, 0.1, x, y, 0.0, th).unwrap())
    .collect();
    let img = render(
        &cam,
        &patches,
        &RenderOptions {
            blur: 0.8,
            noise: 3.0,
            gradient: 0.3,
            vignette: 0.3,
            ..RenderOptions::default()
        },
    );
    (cam, img)
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("detect");
    g.sample_size(20);
    for (w, h) in [(1280, 720), (1920, 1080)] {
        let (_, img) = frame(w, h);
        for decimate in [1, 2] {
            let mut det = Detector::new(DetectorConfig {
                decimate,
                ..DetectorConfig::default()
            })
            .unwrap();
            assert_eq!(
                det.detect(&img).unwrap().len(),
                4,
                "{w}×{h} decimate {decimate}"
            );
            g.throughput(Throughput::Elements(1));
            g.bench_with_input(
                BenchmarkId::new(format!("{w}x{h}"), format!("decimate{decimate}")),
                &img,
                |b, img| b.iter(|| det.detect(img).unwrap()),
            );
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
