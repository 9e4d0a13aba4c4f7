//! Region-of-interest tracking around the last detections: between periodic
//! whole-frame searches, the detector runs only on windows around where the markers
//! were in the previous frame. Markers move little between frames (a robot at 1 m/s
//! moves about 20 px between two 30 frames/s frames of a 1080p camera 2.5 m up), so a
//! window of the marker's box grown by its own size plus a margin still holds it,
//! and the detector does a fraction of a whole frame's work.
//!
//! - A whole-frame search runs on the first frame, every
//!   [`TrackerConfig::full_every`] frames, and on the frame after a tracked marker was
//!   lost. A marker that enters the view is found at the next whole-frame search, at
//!   most `full_every − 1` frames late.
//! - Windows that overlap are merged, so a marker is searched once; each window is
//!   cropped into a reused buffer and searched with a detector kept per window size.
//!   Windows are snapped to a grid of [`WINDOW_STEP`] px, so they see the same
//!   decimation phase and threshold tiles as the whole-frame search, and their sizes
//!   repeat (the per-size buffers are reused).
//! - The detections are the detector's (same settings, same corner refinement on
//!   full-resolution pixels), shifted back to the frame's pixels. A marker cut by a
//!   window's edge is dropped by the detector's border rule, as at the frame's edge,
//!   and found again by the next whole-frame search.
//!
//! Pure computation: no IO and no clock.

use super::detector::{Detector, DetectorConfig, Family, FrameDetector, GrayImage, TagDetection};

/// Windows are snapped to a grid of this many px.
pub const WINDOW_STEP: u32 = 32;

/// Most per-size detectors kept (least recently used dropped first).
const CACHED_SIZES: usize = 12;

/// Tracking settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerConfig {
    /// A whole-frame search every this many frames (1: every frame, no tracking;
    /// default 10).
    pub full_every: u32,
    /// Each side of a marker's box is pushed out by this fraction of the box's size
    /// (default 1.0: a window three times the marker's size).
    pub grow: f64,
    /// And by this many pixels (default 24).
    pub margin: f64,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            full_every: 10,
            grow: 1.0,
            margin: 24.0,
        }
    }
}

/// A pixel window `[x0, x1) × [y0, y1)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Window {
    x0: u32,
    y0: u32,
    x1: u32,
    y1: u32,
}

impl Window {
    fn overlaps(&self, o: &Window) -> bool {
        self.x0 < o.x1 && o.x0 < self.x1 && self.y0 < o.y1 && o.y0 < self.y1
    }

    fn union(&self, o: &Window) -> Window {
        Window {
            x0: self.x0.min(o.x0),
            y0: self.y0.min(o.y0),
            x1: self.x1.max(o.x1),
            y1: self.y1.max(o.y1),
        }
    }
}

/// The detector with region-of-interest tracking (see the module doc).
pub struct Tracker {
    whole: Detector,
    config: TrackerConfig,
    /// Detectors for window sizes, most recently used last.
    by_size: Vec<((u32, u32), Detector)>,
    crop: GrayImage,
    tracks: Vec<(Family, u32, [[f64; 2]; 4])>,
    frame: u64,
    size: (u32, u32),
    search_next: bool,
}

impl std::fmt::Debug for Tracker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tracker")
            .field("config", &self.config)
            .field("detector", self.whole.config())
            .field("tracks", &self.tracks.len())
            .finish_non_exhaustive()
    }
}

impl Tracker {
    /// A tracker running a detector with `detector` settings.
    ///
    /// # Errors
    /// [`Detector::new`]'s errors; `full_every` 0; `grow` or `margin` negative or not
    /// finite.
    pub fn new(detector: DetectorConfig, config: TrackerConfig) -> Result<Self, String> {
        if config.full_every == 0 {
            return Err("full_every: at least 1".into());
        }
        if !(config.grow.is_finite() && config.grow >= 0.0) {
            return Err("grow: a number ≥ 0".into());
        }
        if !(config.margin.is_finite() && config.margin >= 0.0) {
            return Err("margin: a number ≥ 0".into());
        }
        Ok(Self {
            whole: Detector::new(detector)?,
            config,
            by_size: Vec::new(),
            crop: GrayImage::filled(0, 0, 0),
            tracks: Vec::new(),
            frame: 0,
            size: (0, 0),
            search_next: true,
        })
    }

    /// The detector's settings.
    pub fn detector_config(&self) -> &DetectorConfig {
        self.whole.config()
    }

    /// The tracking settings.
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// Detects the tags in the next frame of the sequence.
    ///
    /// # Errors
    /// [`Detector::detect`]'s errors.
    pub fn detect(&mut self, img: &GrayImage) -> Result<Vec<TagDetection>, String> {
        let whole = self.search_next
            || self.tracks.is_empty()
            || self.frame.is_multiple_of(u64::from(self.config.full_every))
            || self.size != (img.width, img.height);
        self.frame += 1;
        self.size = (img.width, img.height);
        let out = if whole {
            self.search_next = false;
            self.whole.detect(img)?
        } else {
            let out = self.detect_windows(img)?;
            // A marker lost from its window: search the whole next frame.
            self.search_next = self
                .tracks
                .iter()
                .any(|t| !out.iter().any(|d| (d.family, d.id) == (t.0, t.1)));
            out
        };
        self.tracks = out.iter().map(|d| (d.family, d.id, d.corners)).collect();
        Ok(out)
    }

    /// The windows around the tracks, merged where they overlap, clipped to the frame.
    fn windows(&self, width: u32, height: u32) -> Vec<Window> {
        let mut wins: Vec<Window> = self
            .tracks
            .iter()
            .map(|(_, _, corners)| {
                let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
                for c in corners {
                    u0 = u0.min(c[0]);
                    v0 = v0.min(c[1]);
                    u1 = u1.max(c[0]);
                    v1 = v1.max(c[1]);
                }
                let pad = self.config.grow * (u1 - u0).max(v1 - v0) + self.config.margin;
                let clip = |x: f64, hi: u32| x.clamp(0.0, hi as f64) as u32;
                Window {
                    x0: clip((u0 - pad).floor(), width),
                    y0: clip((v0 - pad).floor(), height),
                    x1: clip((u1 + pad).ceil() + 1.0, width),
                    y1: clip((v1 + pad).ceil() + 1.0, height),
                }
            })
            .collect();
        // Snap to the grid, then merge overlaps until none are left.
        for w in &mut wins {
            snap(w, width, height);
        }
        let mut merged = true;
        while merged {
            merged = false;
            'outer: for i in 0..wins.len() {
                for j in i + 1..wins.len() {
                    if wins[i].overlaps(&wins[j]) {
                        let mut u = wins[i].union(&wins[j]);
                        snap(&mut u, width, height);
                        wins[i] = u;
                        wins.swap_remove(j);
                        merged = true;
                        break 'outer;
                    }
                }
            }
        }
        wins
    }

    fn detect_windows(&mut self, img: &GrayImage) -> Result<Vec<TagDetection>, String> {
        let mut out: Vec<TagDetection> = Vec::new();
        for w in self.windows(img.width, img.height) {
            let (cw, ch) = (w.x1 - w.x0, w.y1 - w.y0);
            // Crop into the reused buffer.
            self.crop.width = cw;
            self.crop.height = ch;
            self.crop.data.clear();
            for y in w.y0..w.y1 {
                let start = (y * img.width + w.x0) as usize;
                self.crop
                    .data
                    .extend_from_slice(&img.data[start..start + cw as usize]);
            }
            let det = window_detector(&mut self.by_size, self.whole.config(), (cw, ch))?;
            for mut d in det.detect(&self.crop)? {
                let (dx, dy) = (f64::from(w.x0), f64::from(w.y0));
                for c in &mut d.corners {
                    c[0] += dx;
                    c[1] += dy;
                }
                d.center[0] += dx;
                d.center[1] += dy;
                match out
                    .iter_mut()
                    .find(|o| (o.family, o.id) == (d.family, d.id))
                {
                    Some(o) if o.decision_margin >= d.decision_margin => {}
                    Some(o) => *o = d,
                    None => out.push(d),
                }
            }
        }
        out.sort_by_key(|d| (d.family.name(), d.id));
        Ok(out)
    }
}

/// The detector of `cache` for crops of `size`, made with `config` (and cached) on
/// first use; the least recently used is dropped beyond [`CACHED_SIZES`].
fn window_detector<'a>(
    cache: &'a mut Vec<((u32, u32), Detector)>,
    config: &DetectorConfig,
    size: (u32, u32),
) -> Result<&'a mut Detector, String> {
    match cache.iter().position(|(s, _)| *s == size) {
        Some(i) => {
            let entry = cache.remove(i);
            cache.push(entry);
        }
        None => {
            if cache.len() == CACHED_SIZES {
                cache.remove(0);
            }
            cache.push((size, Detector::new(config.clone())?));
        }
    }
    let (_, det) = cache
        .last_mut()
        .unwrap_or_else(|| unreachable!("pushed above"));
    Ok(det)
}

impl FrameDetector for Tracker {
    fn detect_frame(&mut self, img: &GrayImage) -> Result<Vec<TagDetection>, String> {
        self.detect(img)
    }
}

/// Snaps `w` outwards to the grid of [`WINDOW_STEP`] px (clipped to the frame): the
/// window then sees the same decimation phase and threshold tiles as a whole-frame
/// search, and window sizes repeat, so their detectors are reused.
fn snap(w: &mut Window, width: u32, height: u32) {
    let s = WINDOW_STEP;
    w.x0 = w.x0 / s * s;
    w.y0 = w.y0 / s * s;
    w.x1 = (w.x1.div_ceil(s) * s).min(width);
    w.y1 = (w.y1.div_ceil(s) * s).min(height);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_snap_to_the_grid_inside_the_frame_and_merge() {
        let mut t = Tracker::new(DetectorConfig::default(), TrackerConfig::default()).unwrap();
        let square = |u: f64, v: f64, s: f64| [[u, v], [u + s, v], [u + s, v + s], [u, v + s]];
        t.tracks = vec![
            (Family::Tag36h11, 1, square(100.0, 100.0, 20.0)),
            (Family::Tag36h11, 2, square(130.0, 110.0, 20.0)),
            (Family::Tag36h11, 3, square(1260.0, 700.0, 15.0)),
        ];
        let wins = t.windows(1280, 720);
        assert_eq!(wins.len(), 2, "{wins:?}");
        for w in &wins {
            assert!(w.x1 <= 1280 && w.y1 <= 720 && w.x0 < w.x1 && w.y0 < w.y1);
            assert!(w.x0.is_multiple_of(WINDOW_STEP) && w.y0.is_multiple_of(WINDOW_STEP));
            assert!(w.x1.is_multiple_of(WINDOW_STEP) || w.x1 == 1280);
            assert!(w.y1.is_multiple_of(WINDOW_STEP) || w.y1 == 720);
        }
        // The one at the frame's corner is clipped there.
        assert!(wins.iter().any(|w| (w.x1, w.y1) == (1280, 720)));
        // The merged window holds both markers grown by their size and the margin.
        let m = wins.iter().find(|w| w.x0 < 200).unwrap();
        assert!(m.x0 <= 100 - 20 - 24 && m.x1 >= 150 + 20 + 24);
        assert!(m.y0 <= 100 - 20 - 24 && m.y1 >= 130 + 20 + 24);
        assert!(Tracker::new(
            DetectorConfig::default(),
            TrackerConfig {
                full_every: 0,
                ..TrackerConfig::default()
            }
        )
        .is_err());
    }
}
