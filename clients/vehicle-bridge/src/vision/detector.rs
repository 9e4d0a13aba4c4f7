//! AprilTag detection on grey frames with [`kornia_apriltag`] (pure Rust, a port of the
//! reference C detector: adaptive threshold, quad fit on a decimated image, sub-pixel
//! edge refinement on the full image, decoding with Hamming error correction), and
//! the ground-plane pose of each detected marker through a [`CameraModel`].
//!
//! Corners are reported in the order of the tag *as printed*: top-left, top-right,
//! bottom-right, bottom-left (the printed tag's top is the marker's "forward", the
//! same convention as [`pursuit::vehicle::camera`]'s external detections), in raw
//! (distorted) pixels. The marker `size` is the side of its black square, as in the
//! AprilTag papers.
//!
//! Pure computation: no IO and no clock.

use super::lens::CameraModel;
use kornia_apriltag::family::{TagFamily, TagFamilyKind};
use kornia_apriltag::{AprilTagDecoder, DecodeTagsConfig};
use kornia_image::{Image, ImageSize};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// Where the AprilTag detector puts the centre of pixel `(0, 0)`: at `(0.5, 0.5)`, as
/// the reference C library does. [`TagDetection`] reports corners with pixel centres at
/// integers (`(0, 0)`), the convention of OpenCV / ROS calibrations and the
/// [`CameraModel`].
pub const PIXEL_CENTRE: f64 = 0.5;

/// A grey 8-bit image, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GrayImage {
    /// px.
    pub width: u32,
    /// px.
    pub height: u32,
    /// `width × height` bytes, row by row.
    pub data: Vec<u8>,
}

impl GrayImage {
    /// An image of one grey level.
    pub fn filled(width: u32, height: u32, level: u8) -> Self {
        Self {
            width,
            height,
            data: vec![level; width as usize * height as usize],
        }
    }

    /// From a decoded image of any pixel format (luma conversion).
    pub fn from_dynamic(img: &image::DynamicImage) -> Self {
        let g = img.to_luma8();
        Self {
            width: g.width(),
            height: g.height(),
            data: g.into_raw(),
        }
    }

    /// Encodes as PNG.
    ///
    /// # Errors
    /// When the encoder fails (it does not for a consistent image).
    pub fn to_png(&self) -> Result<Vec<u8>, image::ImageError> {
        use image::ImageEncoder;
        let mut out = Vec::new();
        image::codecs::png::PngEncoder::new(&mut out).write_image(
            &self.data,
            self.width,
            self.height,
            image::ExtendedColorType::L8,
        )?;
        Ok(out)
    }
}

/// An AprilTag family (names as in the AprilTag library: `tag36h11`, …).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Family {
    /// 36-bit, minimum Hamming distance 11, 587 codes (the default).
    #[default]
    Tag36h11,
    /// 36-bit, distance 10.
    Tag36h10,
    /// 25-bit, distance 9.
    Tag25h9,
    /// 16-bit, distance 5.
    Tag16h5,
    /// Circular, 21-bit.
    TagCircle21h7,
    /// Circular, 49-bit.
    TagCircle49h12,
    /// 48-bit, distance 12.
    TagCustom48h12,
    /// 41-bit, distance 12.
    TagStandard41h12,
    /// 52-bit, distance 13.
    TagStandard52h13,
}

impl Family {
    /// Every family.
    pub const ALL: [Family; 9] = [
        Family::Tag36h11,
        Family::Tag36h10,
        Family::Tag25h9,
        Family::Tag16h5,
        Family::TagCircle21h7,
        Family::TagCircle49h12,
        Family::TagCustom48h12,
        Family::TagStandard41h12,
        Family::TagStandard52h13,
    ];

    /// The name (`tag36h11`).
    pub fn name(self) -> &'static str {
        match self {
            Family::Tag36h11 => "tag36h11",
            Family::Tag36h10 => "tag36h10",
            Family::Tag25h9 => "tag25h9",
            Family::Tag16h5 => "tag16h5",
            Family::TagCircle21h7 => "tagcircle21h7",
            Family::TagCircle49h12 => "tagcircle49h12",
            Family::TagCustom48h12 => "tagcustom48h12",
            Family::TagStandard41h12 => "tagstandard41h12",
            Family::TagStandard52h13 => "tagstandard52h13",
        }
    }

    fn kind(self) -> TagFamilyKind {
        match self {
            Family::Tag36h11 => TagFamilyKind::Tag36H11,
            Family::Tag36h10 => TagFamilyKind::Tag36H10,
            Family::Tag25h9 => TagFamilyKind::Tag25H9,
            Family::Tag16h5 => TagFamilyKind::Tag16H5,
            Family::TagCircle21h7 => TagFamilyKind::TagCircle21H7,
            Family::TagCircle49h12 => TagFamilyKind::TagCircle49H12,
            Family::TagCustom48h12 => TagFamilyKind::TagCustom48H12,
            Family::TagStandard41h12 => TagFamilyKind::TagStandard41H12,
            Family::TagStandard52h13 => TagFamilyKind::TagStandard52H13,
        }
    }

    fn from_kind(kind: &TagFamilyKind) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.kind() == *kind)
    }

    /// The family's code table and layout (from the detector crate).
    pub fn table(self) -> TagFamily {
        // The built-in tables always convert.
        TagFamily::try_from(&self.kind()).unwrap_or_else(|e| unreachable!("{e}"))
    }

    /// The printed tag `id` as `total_width²` cells, row by row from the top-left,
    /// `true` = white; `None` when the family has no such id. The layout of the
    /// AprilTag library's `apriltag_to_image`.
    pub fn bitmap(self, id: u32) -> Option<TagBitmap> {
        let f = self.table();
        let code = *f.code_data.get(id as usize)?;
        let n = f.total_width;
        let mut cells = vec![false; n * n];
        let white = f.width_at_border + if f.reversed_border { 0 } else { 2 };
        let black = f.width_at_border + if f.reversed_border { 2 } else { 0 };
        let ring = |cells: &mut Vec<bool>, w: usize, value: bool| {
            let s = (n - w) / 2;
            for i in 0..w {
                for (r, c) in [
                    (s, s + i),
                    (s + w - 1, s + i),
                    (s + i, s),
                    (s + i, s + w - 1),
                ] {
                    cells[r * n + c] = value;
                }
            }
        };
        ring(&mut cells, white, true);
        ring(&mut cells, black, false);
        let start = (n - f.width_at_border) / 2;
        for i in 0..f.nbits {
            if code & (1usize << (f.nbits - i - 1)) != 0 {
                let (x, y) = (f.bit_x[i] as usize + start, f.bit_y[i] as usize + start);
                cells[y * n + x] = true;
            }
        }
        Some(TagBitmap {
            width: n,
            border: f.width_at_border,
            cells,
        })
    }
}

impl fmt::Display for Family {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Family {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let key = s.to_ascii_lowercase().replace(['_', '-'], "");
        Self::ALL
            .into_iter()
            .find(|f| f.name() == key)
            .ok_or_else(|| {
                let names: Vec<_> = Self::ALL.iter().map(|f| f.name()).collect();
                format!("unknown tag family `{s}` (one of {})", names.join(", "))
            })
    }
}

/// A printed tag as cells.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TagBitmap {
    /// Cells per side (including the outer white ring).
    pub width: usize,
    /// Cells per side of the black square (the marker `size`).
    pub border: usize,
    /// `width²` cells, row by row, `true` = white.
    pub cells: Vec<bool>,
}

impl TagBitmap {
    /// The cell at row `r`, column `c`.
    pub fn white(&self, r: usize, c: usize) -> bool {
        self.cells[r * self.width + c]
    }
}

/// Detector settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorConfig {
    /// Families searched (default `[tag36h11]`).
    #[serde(default = "default_families")]
    pub families: Vec<Family>,
    /// Quad search on an image decimated by this factor (1 = full resolution; default
    /// 2). Corners are refined on the full image either way.
    #[serde(default = "default_decimate")]
    pub decimate: usize,
    /// Most bit errors corrected (default 1).
    #[serde(default = "default_max_hamming")]
    pub max_hamming: u8,
    /// Least decision margin accepted (default 20).
    #[serde(default = "default_margin")]
    pub min_decision_margin: f64,
    /// Detections with a corner closer than this to the image border are dropped (a
    /// clipped edge gives a wrong corner), px (default 3).
    #[serde(default = "default_border")]
    pub border_margin: f64,
}

fn default_families() -> Vec<Family> {
    vec![Family::Tag36h11]
}
fn default_decimate() -> usize {
    2
}
fn default_max_hamming() -> u8 {
    1
}
fn default_margin() -> f64 {
    20.0
}
fn default_border() -> f64 {
    3.0
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            families: default_families(),
            decimate: default_decimate(),
            max_hamming: default_max_hamming(),
            min_decision_margin: default_margin(),
            border_margin: default_border(),
        }
    }
}

/// One detected tag.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TagDetection {
    /// Tag id in its family.
    pub id: u32,
    /// Family.
    pub family: Family,
    /// Raw-image corners `[u, v]` (px, the top-left pixel's centre at `(0, 0)`): the
    /// printed tag's top-left, top-right, bottom-right, bottom-left corners of the
    /// black square.
    pub corners: [[f64; 2]; 4],
    /// Image centre (the homography's image of the tag centre), px.
    pub center: [f64; 2],
    /// The detector's decision margin (mean contrast of the weakest bit; higher is
    /// surer).
    pub decision_margin: f64,
    /// Bits corrected.
    pub hamming: u8,
}

/// The AprilTag detector, reusing its buffers across frames of one size (the
/// decoder's working images and the copy of the frame it reads).
pub struct Detector {
    config: DetectorConfig,
    decoder: Option<Decoder>,
}

/// The detector crate's decoder for one frame size and the frame buffer it reads.
struct Decoder {
    size: (u32, u32),
    decoder: AprilTagDecoder,
    frame: Image<u8, 1>,
}

impl fmt::Debug for Detector {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Detector")
            .field("config", &self.config)
            .finish_non_exhaustive()
    }
}

impl Detector {
    /// A detector.
    ///
    /// # Errors
    /// No family, decimation 0 or above 8, `max_hamming` above 3, non-finite margins.
    pub fn new(config: DetectorConfig) -> Result<Self, String> {
        if config.families.is_empty() {
            return Err("families: at least one tag family".into());
        }
        if !(1..=8).contains(&config.decimate) {
            return Err("decimate: 1 to 8".into());
        }
        if config.max_hamming > 3 {
            return Err("max_hamming: at most 3".into());
        }
        if !(config.min_decision_margin.is_finite() && config.border_margin.is_finite()) {
            return Err("min_decision_margin, border_margin: finite numbers".into());
        }
        Ok(Self {
            config,
            decoder: None,
        })
    }

    /// The settings.
    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }

    /// Detects the tags in `img`.
    ///
    /// # Errors
    /// When `img.data` does not hold `width × height` bytes, or the detector rejects
    /// the image (empty, or wider than 131 070 px).
    pub fn detect(&mut self, img: &GrayImage) -> Result<Vec<TagDetection>, String> {
        let size = (img.width, img.height);
        if img.data.len() != img.width as usize * img.height as usize {
            return Err(format!(
                "a {}×{} frame needs {} bytes, got {}",
                img.width,
                img.height,
                img.width as usize * img.height as usize,
                img.data.len()
            ));
        }
        if self.decoder.as_ref().map(|d| d.size) != Some(size) {
            let kinds = self.config.families.iter().map(|f| f.kind()).collect();
            let mut cfg = DecodeTagsConfig::new(kinds).map_err(|e| e.to_string())?;
            cfg.downscale_factor = self.config.decimate;
            // Recompute the smallest tag searched for the chosen decimation.
            let min_width = self
                .config
                .families
                .iter()
                .map(|f| f.table().width_at_border)
                .min()
                .unwrap_or(8);
            cfg.min_tag_width = (min_width / self.config.decimate).max(3);
            let isize = ImageSize {
                width: img.width as usize,
                height: img.height as usize,
            };
            let decoder = AprilTagDecoder::new(cfg, isize).map_err(|e| e.to_string())?;
            let frame = Image::from_size_val(isize, 0).map_err(|e| e.to_string())?;
            self.decoder = Some(Decoder {
                size,
                decoder,
                frame,
            });
        }
        let Some(Decoder { decoder, frame, .. }) = self.decoder.as_mut() else {
            unreachable!("built above")
        };
        // The decoder reads an image it owns: copy into the kept buffer (no allocation).
        frame.as_slice_mut().copy_from_slice(&img.data);
        decoder.clear();
        let raw = decoder.decode(frame).map_err(|e| e.to_string())?;
        let (w, h) = (img.width as f64, img.height as f64);
        let b = self.config.border_margin;
        let mut out = Vec::with_capacity(raw.len());
        for d in raw {
            let Some(family) = Family::from_kind(&d.tag_family_kind) else {
                continue;
            };
            if d.hamming > self.config.max_hamming
                || (d.decision_margin as f64) < self.config.min_decision_margin
            {
                continue;
            }
            // The crate keeps the quad's corners in image order and puts the decoded
            // rotation into the homography only: the printed tag's corners are the
            // homography's images of the tag-frame corners (x right, y down).
            // The AprilTag detector puts pixel centres at half-integer coordinates (pixel
            // `i` spans `[i, i + 1]`); the calibration (OpenCV / ROS) at integers: shift
            // by half a pixel, which is 0.5 px × the ground sampling distance of bias
            // in both axes otherwise.
            let corners = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)].map(|(x, y)| {
                let p = d.quad.homography_project(x, y);
                [p.x as f64 - PIXEL_CENTRE, p.y as f64 - PIXEL_CENTRE]
            });
            if corners
                .iter()
                .any(|c| !(c[0] >= b && c[1] >= b && c[0] <= w - 1.0 - b && c[1] <= h - 1.0 - b))
            {
                continue;
            }
            out.push(TagDetection {
                id: d.id as u32,
                family,
                corners,
                center: [
                    d.center.x as f64 - PIXEL_CENTRE,
                    d.center.y as f64 - PIXEL_CENTRE,
                ],
                decision_margin: d.decision_margin as f64,
                hamming: d.hamming,
            });
        }
        out.sort_by_key(|d| (d.family.name(), d.id));
        Ok(out)
    }
}

/// Something that finds the tags in each frame of a sequence: the [`Detector`] (every
/// frame searched whole) or the region-of-interest [`super::track::Tracker`].
pub trait FrameDetector: Send {
    /// Detects the tags in the next frame.
    ///
    /// # Errors
    /// When the frame is inconsistent or the detector rejects it.
    fn detect_frame(&mut self, img: &GrayImage) -> Result<Vec<TagDetection>, String>;
}

impl FrameDetector for Detector {
    fn detect_frame(&mut self, img: &GrayImage) -> Result<Vec<TagDetection>, String> {
        self.detect(img)
    }
}

/// The smallest cell of a tag the quad search finds reliably at decimation `decimate`,
/// px of the raw frame: `1.25 × (decimate + 1)`, so a tag36h11 black square (8 cells)
/// of 20 / 30 / 40 / 50 px at decimation 1 / 2 / 3 / 4. Measured by
/// `benches/detect.rs` (its last table: recall against the side in px, rendered tags
/// with 0.8 px blur and noise): every tag was found from 20 px at decimation 1, 28 px
/// at 2 and 40 px at 3. See `api/camera.md`.
pub fn min_cell_px(decimate: usize) -> f64 {
    1.25 * (decimate as f64 + 1.0)
}

/// The smallest black-square side (px) of a `family` tag found reliably at decimation
/// `decimate`: its cells across times [`min_cell_px`].
pub fn min_side_px(family: Family, decimate: usize) -> f64 {
    family.table().width_at_border as f64 * min_cell_px(decimate)
}

/// The apparent side (px) of a square marker of side `size` (m) lying on the plane
/// `z = height` with its centre seen at raw pixel `(u, v)`, whatever its heading: the
/// least singular value of the ground-to-pixel map there times `size` (lens distortion
/// and an oblique view shrink markers towards the edges). `None` when the pixel does
/// not see the plane.
pub fn apparent_side(model: &CameraModel, u: f64, v: f64, size: f64, height: f64) -> Option<f64> {
    let (x, y) = model.to_ground(u, v, height)?;
    let d = size / 2.0;
    let p = |dx: f64, dy: f64| model.to_pixel(x + dx, y + dy, height);
    let (a0, a1, b0, b1) = (p(-d, 0.0)?, p(d, 0.0)?, p(0.0, -d)?, p(0.0, d)?);
    // Columns: the pixel images of the marker's two ground axes.
    let (a, b) = ((a1.0 - a0.0, a1.1 - a0.1), (b1.0 - b0.0, b1.1 - b0.1));
    let (p2, q2, pq) = (
        a.0 * a.0 + a.1 * a.1,
        b.0 * b.0 + b.1 * b.1,
        a.0 * b.0 + a.1 * b.1,
    );
    let dev = (((p2 - q2) / 2.0).powi(2) + pq * pq).sqrt();
    Some(((p2 + q2) / 2.0 - dev).max(0.0).sqrt())
}

/// How large a marker of side `size` (m) on the plane `z = height` looks over the view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ApparentSize {
    /// At the principal point, px.
    pub centre: f64,
    /// Smallest over the view (marker centres from 4 % to 96 % of the frame), px.
    pub smallest: f64,
}

impl ApparentSize {
    /// Over a 25 × 15 grid of marker centres from 4 % to 96 % of the frame; `None`
    /// when the principal point does not see the plane.
    pub fn over_view(model: &CameraModel, size: f64, height: f64) -> Option<Self> {
        let l = &model.lens;
        let centre = apparent_side(model, l.cx, l.cy, size, height)?;
        let smallest = view_grid(model)
            .filter_map(|(u, v)| apparent_side(model, u, v, size, height))
            .fold(centre, f64::min);
        Some(Self { centre, smallest })
    }
}

/// The fraction of the view (the grid of [`ApparentSize::over_view`]) where a marker of
/// side `size` (m) on the plane `z = height` looks at least `min_px` px.
pub fn view_fraction(model: &CameraModel, size: f64, height: f64, min_px: f64) -> f64 {
    let (mut n, mut ok) = (0usize, 0usize);
    for (u, v) in view_grid(model) {
        n += 1;
        if apparent_side(model, u, v, size, height).is_some_and(|s| s >= min_px) {
            ok += 1;
        }
    }
    ok as f64 / n as f64
}

fn view_grid(model: &CameraModel) -> impl Iterator<Item = (f64, f64)> {
    let (w, h) = (model.width as f64, model.height as f64);
    let (nu, nv) = (24, 14);
    (0..=nv).flat_map(move |j| {
        (0..=nu).map(move |i| {
            (
                w * (0.04 + 0.92 * i as f64 / nu as f64),
                h * (0.04 + 0.92 * j as f64 / nv as f64),
            )
        })
    })
}

/// A marker's pose on its plane, from its four corners.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GroundPose {
    /// Marker centre, m.
    pub x: f64,
    /// Marker centre, m.
    pub y: f64,
    /// Direction of the printed tag's top edge (its "forward"), rad in (−π, π].
    pub theta: f64,
    /// Side of the black square measured on the plane, m.
    pub side: f64,
    /// RMS distance of the four ground corners from the fitted square, m.
    pub residual: f64,
}

/// Maps a detection's corners onto the plane `z = plane_height` and fits a square
/// (least squares: centroid, Procrustes rotation, mean side): the marker's position,
/// heading and measured side. `None` when a corner does not map to the plane.
pub fn ground_pose(
    model: &CameraModel,
    corners: &[[f64; 2]; 4],
    plane_height: f64,
) -> Option<GroundPose> {
    let mut g = [(0.0, 0.0); 4];
    for (k, c) in corners.iter().enumerate() {
        g[k] = model.to_ground(c[0], c[1], plane_height)?;
    }
    Some(fit_square(&g))
}

/// Fits a square to four ground points in the order top-left, top-right,
/// bottom-right, bottom-left of the printed tag (see [`ground_pose`]).
pub fn fit_square(g: &[(f64, f64); 4]) -> GroundPose {
    // Model corners in the marker frame (forward, left) for a unit side.
    const LOCAL: [(f64, f64); 4] = [(0.5, 0.5), (0.5, -0.5), (-0.5, -0.5), (-0.5, 0.5)];
    let cx = g.iter().map(|p| p.0).sum::<f64>() / 4.0;
    let cy = g.iter().map(|p| p.1).sum::<f64>() / 4.0;
    let (mut dot, mut cross) = (0.0, 0.0);
    for (p, l) in g.iter().zip(LOCAL) {
        let (qx, qy) = (p.0 - cx, p.1 - cy);
        dot += l.0 * qx + l.1 * qy;
        cross += l.0 * qy - l.1 * qx;
    }
    let theta = cross.atan2(dot);
    // Least-squares scale: Σ l·Rᵀq / Σ |l|² (= 2 for the unit square).
    let side = dot.hypot(cross) / 2.0;
    let (s, c) = theta.sin_cos();
    let sq: f64 = g
        .iter()
        .zip(LOCAL)
        .map(|(p, l)| {
            let ex = cx + side * (c * l.0 - s * l.1) - p.0;
            let ey = cy + side * (s * l.0 + c * l.1) - p.1;
            ex * ex + ey * ey
        })
        .sum();
    GroundPose {
        x: cx,
        y: cy,
        theta,
        side,
        residual: (sq / 4.0).sqrt(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tag36h11_bitmap_layout() {
        let b = Family::Tag36h11.bitmap(0).unwrap();
        assert_eq!((b.width, b.border), (10, 8));
        // Outer ring white, next ring black.
        for i in 0..10 {
            assert!(b.white(0, i) && b.white(9, i) && b.white(i, 0) && b.white(i, 9));
        }
        for i in 1..9 {
            assert!(!b.white(1, i) && !b.white(8, i) && !b.white(i, 1) && !b.white(i, 8));
        }
        assert!(Family::Tag36h11.bitmap(587).is_none());
        assert_eq!("tag36_h11".parse::<Family>().unwrap(), Family::Tag36h11);
        assert!("tag99".parse::<Family>().unwrap_err().contains("tag36h11"));
    }

    #[test]
    fn square_fit_recovers_pose_and_side() {
        let (x, y, th, side) = (1.2, -0.4, 2.3_f64, 0.1);
        let (s, c) = th.sin_cos();
        let g = [(0.5, 0.5), (0.5, -0.5), (-0.5, -0.5), (-0.5, 0.5)]
            .map(|(f, l)| (x + side * (c * f - s * l), y + side * (s * f + c * l)));
        let p = fit_square(&g);
        assert!((p.x - x).abs() < 1e-12 && (p.y - y).abs() < 1e-12);
        assert!((p.theta - th).abs() < 1e-12 && (p.side - side).abs() < 1e-12);
        assert!(p.residual < 1e-12);
    }
}
