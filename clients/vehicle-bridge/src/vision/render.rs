//! Synthetic overhead frames: printed patterns (AprilTags from the family tables, or any
//! cell pattern) lying on horizontal planes, rendered into the raw image through the
//! [`CameraModel`] — lens distortion included — with supersampled anti-aliasing,
//! uneven lighting (a gradient and vignetting), Gaussian blur and sensor noise.
//!
//! Used by the tests and the bench (known ground truth), by `--camera render` (the
//! simulator seen through a camera) and by `vehicle-bridge tag-sheet` (printable tags).
//!
//! Pure: the noise comes from a seeded generator.

use super::detector::{Family, GrayImage, TagBitmap};
use super::lens::CameraModel;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Reflectance of white paper.
pub const WHITE: f64 = 0.9;
/// Reflectance of black ink.
pub const BLACK: f64 = 0.06;

/// A square pattern of `n × n` cells lying face up on the plane `z`, its top edge
/// facing `theta`.
#[derive(Debug, Clone, PartialEq)]
pub struct Patch {
    /// Centre, m.
    pub x: f64,
    /// Centre, m.
    pub y: f64,
    /// Height of its plane, m.
    pub z: f64,
    /// Direction of its top edge, rad.
    pub theta: f64,
    /// Side of one cell, m.
    pub cell: f64,
    /// Cells per side.
    pub n: usize,
    /// Reflectance of each cell, row by row from the top-left.
    pub albedo: Vec<f64>,
}

impl Patch {
    /// The printed tag `family`/`id` whose black square has side `size` (m), centred at
    /// `(x, y, z)` with its top edge facing `theta`; `None` for an unknown id.
    pub fn tag(
        family: Family,
        id: u32,
        size: f64,
        x: f64,
        y: f64,
        z: f64,
        theta: f64,
    ) -> Option<Self> {
        let b: TagBitmap = family.bitmap(id)?;
        Some(Self {
            x,
            y,
            z,
            theta,
            cell: size / b.border as f64,
            n: b.width,
            albedo: b
                .cells
                .iter()
                .map(|&w| if w { WHITE } else { BLACK })
                .collect(),
        })
    }

    /// The reflectance at local `(forward, left)` (m), `None` outside the patch.
    fn sample(&self, f: f64, l: f64) -> Option<f64> {
        let h = self.n as f64 / 2.0;
        let r = h - f / self.cell;
        let c = h - l / self.cell;
        if !(r >= 0.0 && c >= 0.0 && r < self.n as f64 && c < self.n as f64) {
            return None;
        }
        Some(self.albedo[r as usize * self.n + c as usize])
    }
}

/// Lighting, blur and noise of a rendered frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Grey level of white paper at the image centre (0–255).
    pub level: f64,
    /// Brightness change from the left to the right edge, as a fraction of `level`.
    pub gradient: f64,
    /// Darkening in the image corners (fraction).
    pub vignette: f64,
    /// Reflectance of the floor.
    pub floor: f64,
    /// Gaussian blur, px (0: none).
    pub blur: f64,
    /// Sensor noise, grey levels (standard deviation).
    pub noise: f64,
    /// Sub-samples per pixel side (anti-aliasing).
    pub supersample: usize,
    /// Noise seed.
    pub seed: u64,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            level: 220.0,
            gradient: 0.0,
            vignette: 0.0,
            floor: 0.4,
            blur: 0.0,
            noise: 0.0,
            supersample: 4,
            seed: 1,
        }
    }
}

/// Renders `patches` on a floor into a frame of the model's size.
pub fn render(model: &CameraModel, patches: &[Patch], opts: &RenderOptions) -> GrayImage {
    let (w, h) = (model.width as usize, model.height as usize);
    let mut albedo = vec![opts.floor as f32; w * h];
    let ss = opts.supersample.max(1);
    for p in patches {
        let Some((u0, v0, u1, v1)) = bbox(model, p, w, h) else {
            continue;
        };
        let (s, c) = p.theta.sin_cos();
        for v in v0..=v1 {
            for u in u0..=u1 {
                let mut acc = 0.0;
                let mut hits = 0usize;
                for j in 0..ss {
                    for i in 0..ss {
                        let su = u as f64 - 0.5 + (i as f64 + 0.5) / ss as f64;
                        let sv = v as f64 - 0.5 + (j as f64 + 0.5) / ss as f64;
                        let Some((gx, gy)) = model.to_ground(su, sv, p.z) else {
                            continue;
                        };
                        let (dx, dy) = (gx - p.x, gy - p.y);
                        if let Some(a) = p.sample(c * dx + s * dy, -s * dx + c * dy) {
                            acc += a;
                            hits += 1;
                        }
                    }
                }
                if hits > 0 {
                    let k = v * w + u;
                    let n = (ss * ss) as f64;
                    let rest = (n - hits as f64) * albedo[k] as f64;
                    albedo[k] = ((acc + rest) / n) as f32;
                }
            }
        }
    }
    // Light.
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    let rmax2 = cx * cx + cy * cy;
    let mut img: Vec<f32> = Vec::with_capacity(w * h);
    for v in 0..h {
        for u in 0..w {
            let (du, dv) = (u as f64 - cx, v as f64 - cy);
            let light = opts.level
                * (1.0 + opts.gradient * du / w as f64)
                * (1.0 - opts.vignette * (du * du + dv * dv) / rmax2);
            img.push(albedo[v * w + u] * light as f32);
        }
    }
    if opts.blur > 0.0 {
        gaussian_blur(&mut img, w, h, opts.blur);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let noise = Normal::new(0.0f32, opts.noise.max(0.0) as f32).ok();
    let data = img
        .iter()
        .map(|&x| {
            let n = match &noise {
                Some(d) if opts.noise > 0.0 => d.sample(&mut rng),
                _ => 0.0,
            };
            (x + n).round().clamp(0.0, 255.0) as u8
        })
        .collect();
    GrayImage {
        width: model.width,
        height: model.height,
        data,
    }
}

/// The pixel box (inclusive, clipped) that can see `p`; `None` when none can.
fn bbox(
    model: &CameraModel,
    p: &Patch,
    w: usize,
    h: usize,
) -> Option<(usize, usize, usize, usize)> {
    let half = p.cell * p.n as f64 / 2.0;
    let (s, c) = p.theta.sin_cos();
    let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    // The border of the patch, sampled densely enough for the lens' curvature.
    for k in 0..32 {
        let t = -half + 2.0 * half * k as f64 / 31.0;
        for (f, l) in [(half, t), (-half, t), (t, half), (t, -half)] {
            let (px, py) = (p.x + c * f - s * l, p.y + s * f + c * l);
            let (u, v) = model.to_pixel(px, py, p.z)?;
            u0 = u0.min(u);
            v0 = v0.min(v);
            u1 = u1.max(u);
            v1 = v1.max(v);
        }
    }
    let pad = 2.0;
    let (u0, v0) = ((u0 - pad).max(0.0), (v0 - pad).max(0.0));
    let (u1, v1) = (
        (u1 + pad).min(w as f64 - 1.0),
        (v1 + pad).min(h as f64 - 1.0),
    );
    (u0 <= u1 && v0 <= v1 && u1.is_finite() && v1.is_finite()).then_some((
        u0 as usize,
        v0 as usize,
        u1 as usize,
        v1 as usize,
    ))
}

/// Separable Gaussian blur with standard deviation `sigma` (px), edges clamped.
fn gaussian_blur(img: &mut [f32], w: usize, h: usize, sigma: f64) {
    let r = (3.0 * sigma).ceil() as isize;
    let mut k: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let sum: f32 = k.iter().sum();
    k.iter_mut().for_each(|x| *x /= sum);
    let mut tmp = vec![0.0f32; w * h];
    for y in 0..h {
        let row = &img[y * w..(y + 1) * w];
        for x in 0..w {
            let mut acc = 0.0;
            for (i, kv) in k.iter().enumerate() {
                let xx = (x as isize + i as isize - r).clamp(0, w as isize - 1) as usize;
                acc += kv * row[xx];
            }
            tmp[y * w + x] = acc;
        }
    }
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for (i, kv) in k.iter().enumerate() {
                let yy = (y as isize + i as isize - r).clamp(0, h as isize - 1) as usize;
                acc += kv * tmp[yy * w + x];
            }
            img[y * w + x] = acc;
        }
    }
}

/// `count` tag-like decoys in view on the floor: black squares with a white ring and
/// random interior cells, and plain dark rectangles — marker-free clutter for
/// false-detection tests.
pub fn clutter(model: &CameraModel, count: usize, seed: u64) -> Vec<Patch> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::with_capacity(count);
    while out.len() < count {
        let u = rng.random_range(0.0..model.width as f64);
        let v = rng.random_range(0.0..model.height as f64);
        let Some((x, y)) = model.to_ground(u, v, 0.0) else {
            continue;
        };
        let n = rng.random_range(4..=10usize);
        let mut albedo = vec![WHITE; n * n];
        for r in 1..n - 1 {
            for c in 1..n - 1 {
                let border = r == 1 || c == 1 || r == n - 2 || c == n - 2;
                albedo[r * n + c] = if border || rng.random_bool(0.5) {
                    BLACK
                } else {
                    WHITE
                };
            }
        }
        if rng.random_bool(0.3) {
            albedo.iter_mut().for_each(|a| *a = 0.15);
        }
        out.push(Patch {
            x,
            y,
            z: 0.0,
            theta: rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
            cell: rng.random_range(0.008..0.03),
            n,
            albedo,
        });
    }
    out
}

/// A printable sheet of tags: `ids` in rows of `per_row`, `px_per_cell` pixels per
/// cell, one blank cell between tags.
pub fn tag_sheet(
    family: Family,
    ids: &[u32],
    per_row: usize,
    px_per_cell: usize,
) -> Option<GrayImage> {
    let b = family.bitmap(*ids.first()?)?;
    let per_row = per_row.clamp(1, ids.len());
    let rows = ids.len().div_ceil(per_row);
    let pitch = (b.width + 1) * px_per_cell;
    let (w, h) = (per_row * pitch + px_per_cell, rows * pitch + px_per_cell);
    let mut img = GrayImage::filled(w as u32, h as u32, 255);
    for (k, &id) in ids.iter().enumerate() {
        let t = family.bitmap(id)?;
        let (ox, oy) = (
            px_per_cell + (k % per_row) * pitch,
            px_per_cell + (k / per_row) * pitch,
        );
        for r in 0..t.width * px_per_cell {
            for c in 0..t.width * px_per_cell {
                if !t.white(r / px_per_cell, c / px_per_cell) {
                    img.data[(oy + r) * w + ox + c] = 0;
                }
            }
        }
    }
    Some(img)
}
