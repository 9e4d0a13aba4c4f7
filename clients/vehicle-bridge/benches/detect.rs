//! Detection time per frame and the pose accuracy at the same settings, printed as
//! tables: the AprilTag detector on rendered 1280×720 and 1920×1080 overhead frames
//! (four 10 cm tag36h11 markers 2.5 m below a distorting camera, at random places and
//! headings; blur, noise, uneven light), at decimation 1 and 2, whole-frame search on
//! every frame and with region-of-interest tracking ([`Tracker`]).
//!
//! Run on one core: `RAYON_NUM_THREADS=1 taskset -c 1 cargo bench --workspace --bench
//! detect` (or the bench binary from `cargo build --release --workspace --all-targets`
//! with `--bench`). `DETECT_BENCH_FRAMES=N` sets the frames per setting (default 16).
//!
//! Tables:
//! 1. per setting: CPU time per frame (the process's, all threads: what one core
//!    spends, whatever the load) and frames/s from it; wall time per frame (median,
//!    p90) and frames/s at the median; markers found, position and heading error (largest and
//!    RMS), ids reported that are not in the frame, detections on marker-free clutter;
//! 2. per setting, whole-frame search: where the time goes (the detector crate's own
//!    stage timings, mean µs);
//! 3. the smallest tag the quad search finds: recall against the black square's side
//!    in pixels, per decimation (the rule of `api/camera.md`).
//!
//! The pass/fail accuracy checks of the same pipeline are in `tests/vision.rs`.

#[path = "../tests/common/mod.rs"]
mod common;

use kornia_apriltag::family::TagFamilyKind;
use kornia_apriltag::{AprilTagDecoder, DecodeTagsConfig};
use kornia_image::{Image, ImageSize};
use pursuit::model::wrap_angle;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;
use std::time::Instant;
use vehicle_bridge::vision::detector::{
    ground_pose, Detector, DetectorConfig, Family, FrameDetector, GrayImage, TagDetection,
};
use vehicle_bridge::vision::lens::CameraModel;
use vehicle_bridge::vision::render::{clutter, render, Patch, RenderOptions};
use vehicle_bridge::vision::track::{Tracker, TrackerConfig};

/// Side of the markers' black square, m.
const SIZE: f64 = 0.1;
/// Markers per frame.
const MARKERS: u32 = 4;

fn light(seed: u64) -> RenderOptions {
    RenderOptions {
        level: 200.0,
        gradient: 0.4,
        vignette: 0.35,
        floor: 0.45,
        blur: 0.8,
        noise: 3.0,
        supersample: 3,
        seed,
    }
}

/// Ground truth of one marker: id, x, y, heading.
type Truth = (u32, f64, f64, f64);

/// The tag36h11 markers of `truth` with a black square of `size` (m), on the floor.
fn tags(truth: &[Truth], size: f64) -> Vec<Patch> {
    truth
        .iter()
        .map(|&(id, x, y, th)| {
            Patch::tag(Family::Tag36h11, id, size, x, y, 0.0, th).expect("a tag")
        })
        .collect()
}

/// A sequence of frames of markers drifting over the view (so that tracking has
/// something to follow): each marker starts at a random place and heading and moves
/// `step` px per frame in a random direction, bouncing off the image's inner 84 %.
fn sequence(cam: &CameraModel, frames: usize, seed: u64) -> Vec<(GrayImage, Vec<Truth>)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (w, h) = (cam.width as f64, cam.height as f64);
    let step = 0.008 * w;
    let mut state: Vec<(f64, f64, f64, f64, f64)> = Vec::new();
    while state.len() < MARKERS as usize {
        let (u, v) = (
            rng.random_range(0.1 * w..0.9 * w),
            rng.random_range(0.1 * h..0.9 * h),
        );
        // Keep markers 0.12·w apart.
        if state.iter().all(|s| (s.0 - u).hypot(s.1 - v) > 0.12 * w) {
            let dir = rng.random_range(-PI..PI);
            state.push((
                u,
                v,
                dir.cos() * step,
                dir.sin() * step,
                rng.random_range(-PI..PI),
            ));
        }
    }
    let mut out = Vec::with_capacity(frames);
    for k in 0..frames {
        let truth: Vec<Truth> = state
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let (x, y) = cam.to_ground(s.0, s.1, 0.0).expect("in view");
                (i as u32 * 5, x, y, s.4)
            })
            .collect();
        let img = render(cam, &tags(&truth, SIZE), &light(seed * 1000 + k as u64));
        out.push((img, truth));
        for s in &mut state {
            s.0 += s.2;
            s.1 += s.3;
            if !(0.08 * w..0.92 * w).contains(&s.0) {
                s.2 = -s.2;
            }
            if !(0.08 * h..0.92 * h).contains(&s.1) {
                s.3 = -s.3;
            }
            s.4 = wrap_angle(s.4 + 0.02);
        }
    }
    out
}

#[derive(Default)]
struct Accuracy {
    expected: usize,
    found: usize,
    wrong_ids: usize,
    pos_max: f64,
    pos_sq: f64,
    head_max: f64,
    head_sq: f64,
}

impl Accuracy {
    fn add(&mut self, cam: &CameraModel, dets: &[TagDetection], truth: &[Truth]) {
        self.expected += truth.len();
        for d in dets {
            let Some(&(_, x, y, th)) = truth.iter().find(|t| t.0 == d.id) else {
                self.wrong_ids += 1;
                continue;
            };
            let Some(p) = ground_pose(cam, &d.corners, 0.0) else {
                self.wrong_ids += 1;
                continue;
            };
            let e = (p.x - x).hypot(p.y - y);
            let eh = wrap_angle(p.theta - th).abs().to_degrees();
            self.found += 1;
            self.pos_max = self.pos_max.max(e);
            self.pos_sq += e * e;
            self.head_max = self.head_max.max(eh);
            self.head_sq += eh * eh;
        }
    }
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// CPU time of this process so far, summed over its threads (the detector crate's
/// rayon workers included), ns: `/proc/self/task/*/schedstat`. Unlike the wall clock
/// it does not count the time other processes hold the core.
fn cpu_ns() -> u64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return 0;
    };
    tasks
        .filter_map(|t| t.ok())
        .filter_map(|t| std::fs::read_to_string(t.path().join("schedstat")).ok())
        .filter_map(|s| s.split_whitespace().next()?.parse::<u64>().ok())
        .sum()
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}

fn main() {
    // `cargo bench` passes `--bench`; any other argument is a filter on the setting.
    let filter: Option<String> = std::env::args().skip(1).find(|a| !a.starts_with("--"));
    let frames: usize = std::env::var("DETECT_BENCH_FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(16);
    let passes = 5;
    println!(
        "detect bench: {frames} frames × {passes} passes per setting, {MARKERS} tag36h11 \
         markers of {SIZE} m at 2.5 m; threads available {}, RAYON_NUM_THREADS={}, \
         load average {}",
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "-".into()),
        loadavg()
    );
    println!();
    println!(
        "| frame | decimate | search | CPU ms/frame | fps (CPU) | wall median ms | wall p90 ms | \
         fps (wall median) | found | pos max / rms mm | heading max / rms ° | wrong ids | \
         clutter detections |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    let mut stage_rows = Vec::new();
    for (w, h) in [(1280u32, 720u32), (1920, 1080)] {
        let cam = common::overhead_camera(w, h);
        let seq = sequence(&cam, frames, w as u64);
        let decoys: Vec<GrayImage> = (0..2)
            .map(|k| render(&cam, &clutter(&cam, 60, 10 + k), &light(k)))
            .collect();
        for decimate in [1usize, 2] {
            for tracked in [false, true] {
                let mode = if tracked { "tracked" } else { "whole" };
                let name = format!("{w}x{h}/d{decimate}/{mode}");
                if filter.as_ref().is_some_and(|f| !name.contains(f.as_str())) {
                    continue;
                }
                let config = DetectorConfig {
                    decimate,
                    ..DetectorConfig::default()
                };
                let make = || -> Box<dyn FrameDetector> {
                    if tracked {
                        Box::new(
                            Tracker::new(config.clone(), TrackerConfig::default())
                                .expect("a valid tracker"),
                        )
                    } else {
                        Box::new(Detector::new(config.clone()).expect("a valid detector"))
                    }
                };
                let detect = |p: &mut Box<dyn FrameDetector>, img: &GrayImage| {
                    p.detect_frame(img).expect("a valid frame")
                };
                // Accuracy and clutter: one fresh pass in order.
                let mut acc = Accuracy::default();
                let mut p = make();
                for (img, truth) in &seq {
                    acc.add(&cam, &detect(&mut p, img), truth);
                }
                let clutter_hits: usize = {
                    let mut p = make();
                    decoys.iter().map(|img| detect(&mut p, img).len()).sum()
                };
                // Time: after an untimed pass, `passes` passes over the sequence,
                // backwards and forwards, so the markers move on continuously (a
                // tracker follows them; its whole-frame searches are counted).
                let mut p = make();
                for (img, _) in &seq {
                    detect(&mut p, img);
                }
                let mut times = Vec::with_capacity(passes * frames);
                let cpu0 = cpu_ns();
                for pass in 0..passes {
                    for k in 0..seq.len() {
                        let img = &seq[if pass % 2 == 0 { seq.len() - 1 - k } else { k }].0;
                        let t = Instant::now();
                        std::hint::black_box(detect(&mut p, img));
                        times.push(t.elapsed().as_secs_f64() * 1e3);
                    }
                }
                let cpu = (cpu_ns() - cpu0) as f64 * 1e-6 / times.len() as f64;
                times.sort_by(f64::total_cmp);
                let median = percentile(&times, 0.5);
                let n = acc.found.max(1) as f64;
                println!(
                    "| {w}×{h} | {decimate} | {mode} | {cpu:.2} | {:.1} | {median:.2} | {:.2} | \
                     {:.1} | {}/{} | {:.2} / {:.2} | {:.3} / {:.3} | {} | {clutter_hits} |",
                    1e3 / cpu,
                    percentile(&times, 0.9),
                    1e3 / median,
                    acc.found,
                    acc.expected,
                    acc.pos_max * 1e3,
                    (acc.pos_sq / n).sqrt() * 1e3,
                    acc.head_max,
                    (acc.head_sq / n).sqrt(),
                    acc.wrong_ids,
                );
                if !tracked {
                    stage_rows.push((w, h, decimate, stages(&seq, decimate)));
                }
            }
        }
    }
    println!();
    println!("Whole-frame search, the detector crate's stage timings (mean µs per frame):");
    println!();
    println!("| frame | decimate | decimate µs | threshold | components | gradient clusters | fit quads | decode | sum |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for (w, h, d, s) in stage_rows {
        let sum: f64 = s.iter().sum();
        println!(
            "| {w}×{h} | {d} | {:.0} | {:.0} | {:.0} | {:.0} | {:.0} | {:.0} | {sum:.0} |",
            s[0], s[1], s[2], s[3], s[4], s[5]
        );
    }
    if filter.is_none() {
        smallest_tag();
    }
    println!();
    println!("load average at the end: {}", loadavg());
}

/// Mean stage times (µs) of the detector crate over the sequence, 3 passes.
fn stages(seq: &[(GrayImage, Vec<Truth>)], decimate: usize) -> [f64; 6] {
    let img0 = &seq[0].0;
    let size = ImageSize {
        width: img0.width as usize,
        height: img0.height as usize,
    };
    let mut cfg = DecodeTagsConfig::new(vec![TagFamilyKind::Tag36H11]).expect("a family");
    cfg.downscale_factor = decimate;
    cfg.min_tag_width = (8 / decimate).max(3);
    let mut dec = AprilTagDecoder::new(cfg, size).expect("a decoder");
    let images: Vec<Image<u8, 1>> = seq
        .iter()
        .map(|(g, _)| Image::new(size, g.data.clone()).expect("an image"))
        .collect();
    let mut acc = [0.0; 6];
    let mut n = 0.0;
    for _ in 0..3 {
        for img in &images {
            let (_, us) = dec.decode_timed(img).expect("decodes");
            dec.clear();
            for (a, u) in acc.iter_mut().zip(us) {
                *a += u as f64;
            }
            n += 1.0;
        }
    }
    acc.map(|a| a / n)
}

/// Recall against the apparent side of the black square (px) per decimation: tags
/// near the centre of a 1280×720 frame whose metric size gives the wanted side.
fn smallest_tag() {
    let cam = common::overhead_camera(1280, 720);
    let mount_h = 2.5;
    let f = cam.lens.fx;
    let sides = [
        8.0, 10.0, 12.0, 14.0, 16.0, 18.0, 20.0, 22.0, 24.0, 28.0, 32.0, 40.0,
    ];
    let decimations = [1usize, 2, 3, 4];
    let trials = 6;
    println!();
    println!(
        "Smallest tag found: recall over {} tags (tag36h11, random headings, centre of a \
         1280×720 frame, blur 0.8 px, noise 3) against the black square's side in px:",
        trials * 4
    );
    println!();
    print!("| side px |");
    for d in decimations {
        print!(" decimate {d} |");
    }
    println!();
    println!("|---|{}", "---|".repeat(decimations.len()));
    let mut dets: Vec<Detector> = decimations
        .iter()
        .map(|&decimate| {
            Detector::new(DetectorConfig {
                decimate,
                ..DetectorConfig::default()
            })
            .expect("a valid detector")
        })
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    for side_px in sides {
        let size = side_px * mount_h / f;
        let mut hits = vec![0usize; decimations.len()];
        for t in 0..trials {
            // Four tags around the image centre (where the scale is f / height).
            let truth: Vec<Truth> = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
                .iter()
                .enumerate()
                .map(|(i, (du, dv))| {
                    let (u, v) = (
                        cam.lens.cx + du * 60.0 + rng.random_range(-8.0..8.0),
                        cam.lens.cy + dv * 60.0 + rng.random_range(-8.0..8.0),
                    );
                    let (x, y) = cam.to_ground(u, v, 0.0).expect("in view");
                    (i as u32 + 1, x, y, rng.random_range(-PI..PI))
                })
                .collect();
            let img = render(&cam, &tags(&truth, size), &light(t as u64 + 7));
            for (k, d) in dets.iter_mut().enumerate() {
                let mut acc = Accuracy::default();
                acc.add(&cam, &d.detect(&img).expect("a frame"), &truth);
                // Found with a pose within a centimetre.
                if acc.wrong_ids == 0 && acc.pos_max <= 0.01 {
                    hits[k] += acc.found;
                }
            }
        }
        print!("| {side_px} |");
        for hk in hits {
            print!(" {hk}/{} |", trials * 4);
        }
        println!();
    }
}
