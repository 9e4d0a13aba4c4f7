//! Frame sources and the camera thread.
//!
//! - [`FileSource`]: a directory or list of PNG / JPEG files replayed at a given rate.
//! - [`RenderSource`]: the simulator seen through a camera — the pursuer's markers
//!   rendered at the robot's true pose into synthetic frames ([`super::render`]).
//! - `V4lSource` (feature `v4l`): a V4L2 camera (MJPG, YUYV or GREY).
//!
//! [`CameraThread`] runs a source and the detector on their own thread and hands over
//! detected frames, each with the [`Instant`] of its capture; [`CameraRobot`] wraps a
//! [`Robot`] and, at every `read(t)`, turns the detected frames into the observation's
//! pose fix, target and obstacles ([`super::markers::Scene`]), stamping each with its
//! capture time on the bridge's clock: `t − (now − captured) × time_scale`. The
//! capture-to-detection latency is measured per frame and reported in
//! [`CameraStats`].

use super::detector::{FrameDetector, GrayImage};
use super::lens::CameraModel;
use super::markers::{fixes, MarkerFix, Role, Scene, TagMap};
use super::render::{render, Patch, RenderOptions};
use anyhow::Context;
use pursuit::model::{wrap_angle, State};
use pursuit::vehicle::Robot;
use pursuit::wire::Observation;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// One captured frame.
#[derive(Debug, Clone)]
pub struct Frame {
    /// The image (grey).
    pub image: GrayImage,
    /// When it was captured (wall clock of this process).
    pub captured: Instant,
    /// The true pose of the pursuer at capture, when known (rendered frames).
    pub truth: Option<State>,
}

/// A source of frames.
pub trait FrameSource: Send {
    /// The next frame, blocking until it is captured; `None` at the end.
    ///
    /// # Errors
    /// When the device or file fails.
    fn next_frame(&mut self) -> anyhow::Result<Option<Frame>>;
}

fn sleep_until(due: Instant) {
    let now = Instant::now();
    if due > now {
        std::thread::sleep(due - now);
    }
}

/// Image files replayed at a rate (each file's capture time is when it is released).
#[derive(Debug, Clone)]
pub struct FileSource {
    paths: Vec<PathBuf>,
    period: Duration,
    looped: bool,
    next: usize,
    due: Option<Instant>,
}

impl FileSource {
    /// The files of `inputs` (directories expand to their `.png`, `.jpg`, `.jpeg` files
    /// in name order), one every `1/rate` s, from the start again when `looped`.
    ///
    /// # Errors
    /// A directory that cannot be read, no image at all, a rate that is not > 0.
    pub fn new(inputs: &[PathBuf], rate: f64, looped: bool) -> anyhow::Result<Self> {
        if !(rate.is_finite() && rate > 0.0) {
            anyhow::bail!("--frame-rate must be > 0");
        }
        let mut paths = Vec::new();
        for p in inputs {
            if p.is_dir() {
                let mut files: Vec<PathBuf> = std::fs::read_dir(p)
                    .with_context(|| format!("reading {}", p.display()))?
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|f| {
                        f.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                            matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg")
                        })
                    })
                    .collect();
                files.sort();
                paths.extend(files);
            } else {
                paths.push(p.clone());
            }
        }
        if paths.is_empty() {
            anyhow::bail!("no image files in {inputs:?}");
        }
        Ok(Self {
            paths,
            period: Duration::from_secs_f64(1.0 / rate),
            looped,
            next: 0,
            due: None,
        })
    }

    /// The files, in replay order.
    pub fn paths(&self) -> &[PathBuf] {
        &self.paths
    }
}

/// Reads an image file as grey.
///
/// # Errors
/// When it cannot be read or decoded (PNG and JPEG are supported).
pub fn read_image(path: &std::path::Path) -> anyhow::Result<GrayImage> {
    let img = image::ImageReader::open(path)
        .with_context(|| format!("reading {}", path.display()))?
        .with_guessed_format()
        .with_context(|| format!("reading {}", path.display()))?
        .decode()
        .with_context(|| format!("decoding {} (PNG or JPEG)", path.display()))?;
    Ok(GrayImage::from_dynamic(&img))
}

impl FrameSource for FileSource {
    fn next_frame(&mut self) -> anyhow::Result<Option<Frame>> {
        if self.next == self.paths.len() {
            if !self.looped {
                return Ok(None);
            }
            self.next = 0;
        }
        let due = *self.due.get_or_insert_with(Instant::now);
        sleep_until(due);
        let captured = Instant::now();
        self.due = Some(due + self.period);
        let image = read_image(&self.paths[self.next])?;
        self.next += 1;
        Ok(Some(Frame {
            image,
            captured,
            truth: None,
        }))
    }
}

/// The latest true pose of the simulated robot and when it held.
pub type TruthCell = Arc<Mutex<Option<(Instant, State)>>>;

/// The simulator seen through a camera (see the module doc).
#[derive(Debug, Clone)]
pub struct RenderSource {
    model: CameraModel,
    map: TagMap,
    truth: TruthCell,
    period: Duration,
    options: RenderOptions,
    due: Option<Instant>,
    frames: u64,
}

impl RenderSource {
    /// Renders the pursuer's markers of `map` at the pose in `truth`, `rate` frames/s.
    ///
    /// # Errors
    /// A rate that is not > 0, a map without pursuer markers.
    pub fn new(
        model: CameraModel,
        map: TagMap,
        truth: TruthCell,
        rate: f64,
        options: RenderOptions,
    ) -> anyhow::Result<Self> {
        if !(rate.is_finite() && rate > 0.0) {
            anyhow::bail!("--frame-rate must be > 0");
        }
        if !map.markers().iter().any(|m| m.role == Role::Pursuer) {
            anyhow::bail!("the marker map has no pursuer marker to render");
        }
        Ok(Self {
            model,
            map,
            truth,
            period: Duration::from_secs_f64(1.0 / rate),
            options,
            due: None,
            frames: 0,
        })
    }

    /// The frame showing the pursuer at `pose`.
    pub fn frame_at(&self, pose: &State, seed: u64) -> GrayImage {
        let patches: Vec<Patch> = self
            .map
            .markers()
            .iter()
            .filter(|m| m.role == Role::Pursuer)
            .filter_map(|m| {
                let o = m.offset;
                let (s, c) = pose.theta.sin_cos();
                Patch::tag(
                    m.family,
                    m.id,
                    m.size,
                    pose.x + c * o.x - s * o.y,
                    pose.y + s * o.x + c * o.y,
                    m.height,
                    pose.theta + o.yaw,
                )
            })
            .collect();
        render(
            &self.model,
            &patches,
            &RenderOptions {
                seed,
                ..self.options
            },
        )
    }
}

impl FrameSource for RenderSource {
    fn next_frame(&mut self) -> anyhow::Result<Option<Frame>> {
        loop {
            let due = *self.due.get_or_insert_with(Instant::now);
            sleep_until(due);
            self.due = Some(due + self.period);
            let snapshot = *self.truth.lock().unwrap_or_else(|e| e.into_inner());
            let Some((captured, pose)) = snapshot else {
                continue;
            };
            self.frames += 1;
            let image = self.frame_at(&pose, self.frames);
            return Ok(Some(Frame {
                image,
                captured,
                truth: Some(pose),
            }));
        }
    }
}

/// A frame after detection.
#[derive(Debug, Clone)]
pub struct DetectedFrame {
    /// Capture instant.
    pub captured: Instant,
    /// When detection finished.
    pub done: Instant,
    /// Tags detected (registered or not).
    pub detections: usize,
    /// Fixes of the registered markers.
    pub fixes: Vec<MarkerFix>,
    /// The pursuer's true pose at capture (rendered frames).
    pub truth: Option<State>,
}

/// A frame source and the detector on their own thread (see the module doc).
pub struct CameraThread {
    rx: mpsc::Receiver<anyhow::Result<DetectedFrame>>,
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
}

impl CameraThread {
    /// Starts it. Frames whose size differs from the calibration's are reported as
    /// errors (and end the thread).
    pub fn spawn(
        mut source: Box<dyn FrameSource>,
        mut detector: impl FrameDetector + 'static,
        model: CameraModel,
        map: TagMap,
    ) -> Self {
        let (tx, rx) = mpsc::channel();
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let handle = std::thread::Builder::new()
            .name("camera".into())
            .spawn(move || {
                while !flag.load(Ordering::Relaxed) {
                    let msg = match source.next_frame() {
                        Ok(None) => break,
                        Ok(Some(f)) => process(&mut detector, &model, &map, f),
                        Err(e) => Err(e),
                    };
                    let failed = msg.is_err();
                    if tx.send(msg).is_err() || failed {
                        break;
                    }
                }
            })
            .ok();
        Self { rx, stop, handle }
    }

    /// The frames detected since the last call.
    pub fn drain(&self) -> Vec<anyhow::Result<DetectedFrame>> {
        self.rx.try_iter().collect()
    }
}

fn process(
    detector: &mut impl FrameDetector,
    model: &CameraModel,
    map: &TagMap,
    f: Frame,
) -> anyhow::Result<DetectedFrame> {
    if (f.image.width, f.image.height) != (model.width, model.height) {
        anyhow::bail!(
            "frame is {}×{} but the calibration is for {}×{}",
            f.image.width,
            f.image.height,
            model.width,
            model.height
        );
    }
    let dets = detector
        .detect_frame(&f.image)
        .map_err(anyhow::Error::msg)?;
    Ok(DetectedFrame {
        captured: f.captured,
        done: Instant::now(),
        detections: dets.len(),
        fixes: fixes(model, map, &dets),
        truth: f.truth,
    })
}

impl Drop for CameraThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// Counters of the camera pipeline.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CameraStats {
    /// Frames detected.
    pub frames: u64,
    /// Frames in which the pursuer was seen.
    pub pursuer_fixes: u64,
    /// Sum and largest capture-to-detection latency, s.
    pub latency_sum: f64,
    /// s.
    pub latency_max: f64,
    /// Pursuer fixes compared with the true pose (rendered frames).
    pub compared: u64,
    /// Sum of squared position errors, m².
    pub position_sq: f64,
    /// Largest position error, m.
    pub position_max: f64,
    /// Sum of squared heading errors, rad².
    pub heading_sq: f64,
    /// Largest heading error, rad.
    pub heading_max: f64,
    /// The error that stopped the camera, if any.
    pub error: Option<String>,
}

impl CameraStats {
    /// Mean latency, s.
    pub fn latency_mean(&self) -> f64 {
        self.latency_sum / self.frames.max(1) as f64
    }

    /// RMS position error of the pursuer fixes against the truth, m.
    pub fn position_rms(&self) -> f64 {
        (self.position_sq / self.compared.max(1) as f64).sqrt()
    }

    /// RMS heading error, rad.
    pub fn heading_rms(&self) -> f64 {
        (self.heading_sq / self.compared.max(1) as f64).sqrt()
    }
}

/// A robot with a camera (see the module doc).
pub struct CameraRobot<R> {
    /// The robot.
    pub inner: R,
    camera: CameraThread,
    scene: Scene,
    time_scale: f64,
    replace_pose: bool,
    truth_out: Option<TruthCell>,
    stats: CameraStats,
}

impl<R: Robot> CameraRobot<R> {
    /// Wraps `inner`. `time_scale`: vehicle seconds per wall-clock second.
    /// `replace_pose`: drop the robot's own pose fixes (a simulator's) in favour of the
    /// camera's. `truth_out`: where to publish the robot's true pose for a
    /// [`RenderSource`].
    pub fn new(
        inner: R,
        camera: CameraThread,
        scene: Scene,
        time_scale: f64,
        replace_pose: bool,
        truth_out: Option<TruthCell>,
    ) -> Self {
        Self {
            inner,
            camera,
            scene,
            time_scale,
            replace_pose,
            truth_out,
            stats: CameraStats::default(),
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> &CameraStats {
        &self.stats
    }
}

impl<R: Robot> Robot for CameraRobot<R> {
    fn command(&mut self, v: f64, omega: f64) {
        self.inner.command(v, omega);
    }

    fn read(&mut self, t: f64) -> Observation {
        let mut obs = self.inner.read(t);
        if self.replace_pose {
            obs.pose = None;
        }
        let now = Instant::now();
        if let (Some(cell), Some(truth)) = (&self.truth_out, self.inner.truth()) {
            *cell.lock().unwrap_or_else(|e| e.into_inner()) = Some((now, truth));
        }
        for msg in self.camera.drain() {
            let f = match msg {
                Ok(f) => f,
                Err(e) => {
                    tracing::warn!("camera stopped: {e:#}");
                    self.stats.error = Some(format!("{e:#}"));
                    continue;
                }
            };
            let age = now.saturating_duration_since(f.captured).as_secs_f64();
            let t_capture = t - age * self.time_scale;
            let latency = f.done.saturating_duration_since(f.captured).as_secs_f64();
            self.stats.frames += 1;
            self.stats.latency_sum += latency;
            self.stats.latency_max = self.stats.latency_max.max(latency);
            let seen = self.scene.apply(t_capture, &f.fixes, &mut obs);
            if let Some((x, y, th)) = seen.pursuer {
                self.stats.pursuer_fixes += 1;
                if let Some(truth) = f.truth {
                    let e = (x - truth.x).hypot(y - truth.y);
                    let eh = wrap_angle(th - truth.theta).abs();
                    let s = &mut self.stats;
                    s.compared += 1;
                    s.position_sq += e * e;
                    s.position_max = s.position_max.max(e);
                    s.heading_sq += eh * eh;
                    s.heading_max = s.heading_max.max(eh);
                }
            }
        }
        obs
    }

    fn truth(&self) -> Option<State> {
        self.inner.truth()
    }
}

/// A V4L2 camera (feature `v4l`): memory-mapped streaming of MJPG, YUYV or GREY
/// frames, each stamped with the driver's capture timestamp when it is on the
/// monotonic clock (else the time it was dequeued).
#[cfg(feature = "v4l")]
pub struct V4lSource {
    // The stream borrows nothing from the device (it holds the device's handle), but
    // the device is kept open alongside.
    stream: v4l::io::mmap::Stream<'static>,
    _device: v4l::Device,
    width: u32,
    height: u32,
    fourcc: [u8; 4],
}

#[cfg(feature = "v4l")]
impl V4lSource {
    /// Opens `device` at `width × height` in pixel format `fourcc` (`MJPG`, `YUYV`,
    /// `GREY`).
    ///
    /// # Errors
    /// When the device cannot be opened, refuses the format, or cannot stream.
    pub fn open(
        device: &std::path::Path,
        width: u32,
        height: u32,
        fourcc: &str,
    ) -> anyhow::Result<Self> {
        use v4l::video::Capture;
        let code: [u8; 4] = match fourcc.to_ascii_uppercase().as_str() {
            "MJPG" => *b"MJPG",
            "YUYV" => *b"YUYV",
            "GREY" => *b"GREY",
            other => anyhow::bail!("--video-format {other}: MJPG, YUYV or GREY"),
        };
        let dev = v4l::Device::with_path(device)
            .with_context(|| format!("opening {}", device.display()))?;
        let mut fmt = dev
            .format()
            .with_context(|| format!("{}: reading the format", device.display()))?;
        fmt.width = width;
        fmt.height = height;
        fmt.fourcc = v4l::FourCC::new(&code);
        let fmt = dev
            .set_format(&fmt)
            .with_context(|| format!("{}: setting the format", device.display()))?;
        if fmt.fourcc.repr != code || (fmt.width, fmt.height) != (width, height) {
            anyhow::bail!(
                "{}: asked for {width}×{height} {fourcc}, the driver offers {}×{} {}",
                device.display(),
                fmt.width,
                fmt.height,
                fmt.fourcc
            );
        }
        let stream = v4l::io::mmap::Stream::with_buffers(&dev, v4l::buffer::Type::VideoCapture, 4)
            .with_context(|| format!("{}: starting the stream", device.display()))?;
        Ok(Self {
            stream,
            _device: dev,
            width,
            height,
            fourcc: code,
        })
    }
}

#[cfg(feature = "v4l")]
fn monotonic_now() -> Option<Duration> {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec.
    let ok = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) } == 0;
    ok.then(|| Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32))
}

#[cfg(feature = "v4l")]
impl FrameSource for V4lSource {
    fn next_frame(&mut self) -> anyhow::Result<Option<Frame>> {
        use v4l::io::traits::CaptureStream;
        let (buf, meta) = self.stream.next().context("reading a camera frame")?;
        let dequeued = Instant::now();
        let n = (meta.bytesused as usize).min(buf.len());
        let data = &buf[..n];
        let (w, h) = (self.width as usize, self.height as usize);
        let image = match &self.fourcc {
            b"MJPG" => GrayImage::from_dynamic(
                &image::load_from_memory_with_format(data, image::ImageFormat::Jpeg)
                    .context("decoding an MJPG frame")?,
            ),
            b"YUYV" if data.len() >= 2 * w * h => GrayImage {
                width: self.width,
                height: self.height,
                data: data.iter().step_by(2).take(w * h).copied().collect(),
            },
            b"GREY" if data.len() >= w * h => GrayImage {
                width: self.width,
                height: self.height,
                data: data[..w * h].to_vec(),
            },
            _ => anyhow::bail!("short camera frame: {n} bytes"),
        };
        let captured = if meta.flags.contains(v4l::buffer::Flags::TIMESTAMP_MONOTONIC) {
            let ts = Duration::new(meta.timestamp.sec as u64, meta.timestamp.usec as u32 * 1000);
            match monotonic_now() {
                Some(now) if now >= ts => dequeued.checked_sub(now - ts).unwrap_or(dequeued),
                _ => dequeued,
            }
        } else {
            dequeued
        };
        Ok(Some(Frame {
            image,
            captured,
            truth: None,
        }))
    }
}
