//! The camera model of the vision pipeline: intrinsics and a Brown–Conrady lens
//! (radial `k1 k2 k3`, tangential `p1 p2`, OpenCV's `plumb_bob`) read from a calibration
//! file in the OpenCV / ROS `camera_info` YAML layout, on the mount of
//! [`pursuit::vehicle::camera::Camera`] (position, height, tilt, pan), so that a pixel of
//! the *raw* (distorted) image maps to a point on a horizontal plane and back.
//!
//! Pixels: `u` right, `v` down, the centre of the top-left pixel at `(0, 0)` (OpenCV).
//! Normalised coordinates `(x, y) = (X/Z, Y/Z)` in the camera frame (OpenCV). Lengths in
//! metres, angles in radians.
//!
//! Pure: no IO (the file is parsed from a string).

use pursuit::vehicle::camera::{Camera, CameraMount};
use serde::{Deserialize, Serialize};

/// Brown–Conrady distortion coefficients in OpenCV's order `k1 k2 p1 p2 k3`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Distortion {
    /// Radial, r².
    pub k1: f64,
    /// Radial, r⁴.
    pub k2: f64,
    /// Tangential.
    pub p1: f64,
    /// Tangential.
    pub p2: f64,
    /// Radial, r⁶.
    pub k3: f64,
}

impl Distortion {
    /// Distorts normalised coordinates; also returns the Jacobian
    /// `[[∂xd/∂x, ∂xd/∂y], [∂yd/∂x, ∂yd/∂y]]`.
    fn apply(&self, x: f64, y: f64) -> ((f64, f64), [[f64; 2]; 2]) {
        let Self { k1, k2, p1, p2, k3 } = *self;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        // d(radial)/d(r²).
        let dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        let j = [
            [
                radial + 2.0 * x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x,
                2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y,
            ],
            [
                2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y,
                radial + 2.0 * y * y * dr + 6.0 * p1 * y + 2.0 * p2 * x,
            ],
        ];
        ((xd, yd), j)
    }

    /// Whether every coefficient is zero (a pinhole lens).
    pub fn is_zero(&self) -> bool {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
            .iter()
            .all(|c| *c == 0.0)
    }
}

/// Intrinsics `K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]` (px) and the lens.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Lens {
    /// Focal length along `u`, px.
    pub fx: f64,
    /// Focal length along `v`, px.
    pub fy: f64,
    /// Principal point, px.
    pub cx: f64,
    /// Principal point, px.
    pub cy: f64,
    /// Axis skew, px (0 for nearly every camera).
    #[serde(default)]
    pub skew: f64,
    /// Distortion.
    #[serde(default)]
    pub distortion: Distortion,
}

impl Lens {
    /// The raw pixel where normalised (undistorted) `(x, y)` appears.
    pub fn to_pixel(&self, x: f64, y: f64) -> (f64, f64) {
        let ((xd, yd), _) = self.distortion.apply(x, y);
        (
            self.fx * xd + self.skew * yd + self.cx,
            self.fy * yd + self.cy,
        )
    }

    /// The normalised (undistorted) coordinates seen at raw pixel `(u, v)`: the inverse
    /// of [`Self::to_pixel`] by Newton's method. `None` when it does not converge
    /// (pixels far outside the calibrated field, where the polynomial folds back) or
    /// the input is not finite.
    pub fn undistort(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        if !(u.is_finite() && v.is_finite()) {
            return None;
        }
        let yd = (v - self.cy) / self.fy;
        let xd = (u - self.cx - self.skew * yd) / self.fx;
        if self.distortion.is_zero() {
            return Some((xd, yd));
        }
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let ((fx, fy), j) = self.distortion.apply(x, y);
            let (ex, ey) = (fx - xd, fy - yd);
            if ex * ex + ey * ey < 1e-24 {
                return Some((x, y));
            }
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            if !(det.is_finite() && det.abs() > 1e-12) {
                return None;
            }
            x -= (j[1][1] * ex - j[0][1] * ey) / det;
            y -= (j[0][0] * ey - j[1][0] * ex) / det;
        }
        let ((fx, fy), j) = self.distortion.apply(x, y);
        let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
        // Converged to about a micro-pixel and on the unfolded side (positive Jacobian).
        ((fx - xd).hypot(fy - yd) * self.fx < 1e-6 && det > 0.0).then_some((x, y))
    }
}

/// A calibrated camera on its mount: raw pixels ⇄ points on horizontal planes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraModel {
    /// Image size the calibration is for, px.
    pub width: u32,
    /// Image size the calibration is for, px.
    pub height: u32,
    /// Intrinsics and distortion.
    pub lens: Lens,
    camera: Camera,
}

impl CameraModel {
    /// Builds the model.
    ///
    /// # Errors
    /// A message naming the field: non-positive focal lengths or image size, non-finite
    /// values, a bad mount.
    pub fn new(width: u32, height: u32, lens: Lens, mount: &Mount) -> Result<Self, String> {
        if width == 0 || height == 0 {
            return Err("image_width, image_height: must be > 0".into());
        }
        let l = &lens;
        let d = &l.distortion;
        for (name, v) in [
            ("skew", l.skew),
            ("distortion k1", d.k1),
            ("distortion k2", d.k2),
            ("distortion p1", d.p1),
            ("distortion p2", d.p2),
            ("distortion k3", d.k3),
        ] {
            if !v.is_finite() {
                return Err(format!("{name}: must be a finite number"));
            }
        }
        let camera = Camera::new(CameraMount {
            x: mount.x,
            y: mount.y,
            height: mount.height,
            tilt: mount.tilt,
            pan: mount.pan,
            fx: l.fx,
            fy: l.fy,
            cx: l.cx,
            cy: l.cy,
        })
        .map_err(|e| {
            let field = match e.field.as_str() {
                f @ ("fx" | "fy" | "cx" | "cy") => format!("camera_matrix ({f})"),
                f => format!("mount.{f}"),
            };
            format!("{field}: {}", e.message)
        })?;
        Ok(Self {
            width,
            height,
            lens,
            camera,
        })
    }

    /// The ground point `(x, y)` on the plane `z = plane_height` seen at raw pixel
    /// `(u, v)`; `None` when the pixel does not undistort or its ray misses the plane.
    pub fn to_ground(&self, u: f64, v: f64, plane_height: f64) -> Option<(f64, f64)> {
        let (x, y) = self.lens.undistort(u, v)?;
        let l = &self.lens;
        self.camera
            .to_ground(l.fx * x + l.cx, l.fy * y + l.cy, plane_height)
    }

    /// The raw pixel where world point `(x, y, z)` appears; `None` behind the camera.
    pub fn to_pixel(&self, x: f64, y: f64, z: f64) -> Option<(f64, f64)> {
        let (u, v) = self.camera.project(x, y, z)?;
        let l = &self.lens;
        Some(l.to_pixel((u - l.cx) / l.fx, (v - l.cy) / l.fy))
    }

    /// The camera mount.
    pub fn mount(&self) -> Mount {
        let m = self.camera.mount();
        Mount {
            x: m.x,
            y: m.y,
            height: m.height,
            tilt: m.tilt,
            pan: m.pan,
        }
    }
}

/// Where the camera hangs (see [`pursuit::vehicle::camera`] for the frames): the ground
/// position `(x, y)` (m) under its optical centre, its `height` above the ground (m),
/// `tilt` below the horizontal (rad, `π/2` straight down) and `pan` (rad CCW from `+x`;
/// straight down, the top of the image faces `pan`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mount {
    /// m.
    #[serde(default)]
    pub x: f64,
    /// m.
    #[serde(default)]
    pub y: f64,
    /// m (> 0).
    pub height: f64,
    /// rad in (0, π/2]; default π/2 (straight down).
    #[serde(default = "straight_down")]
    pub tilt: f64,
    /// rad.
    #[serde(default)]
    pub pan: f64,
}

fn straight_down() -> f64 {
    std::f64::consts::FRAC_PI_2
}

/// A `{rows, cols, data}` matrix of the calibration file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
struct YamlMatrix {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

impl YamlMatrix {
    fn check(&self, name: &str) -> Result<(), String> {
        if self.rows * self.cols != self.data.len() {
            return Err(format!(
                "{name}: {}×{} matrix with {} numbers",
                self.rows,
                self.cols,
                self.data.len()
            ));
        }
        Ok(())
    }
}

/// The calibration file: ROS `camera_info` (`image_width`, `image_height`,
/// `camera_matrix`, `distortion_model`, `distortion_coefficients`, …) or OpenCV
/// `FileStorage` YAML (`%YAML:1.0`, `!!opencv-matrix`) with the same key names, plus a
/// `mount` section (ignored by ROS and OpenCV tools).
#[derive(Debug, Clone, Deserialize)]
struct CalibrationFile {
    image_width: u32,
    image_height: u32,
    #[serde(default)]
    camera_name: Option<String>,
    camera_matrix: YamlMatrix,
    #[serde(default)]
    distortion_model: Option<String>,
    #[serde(default)]
    distortion_coefficients: Option<YamlMatrix>,
    mount: Option<Mount>,
}

/// A parsed calibration file.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// `camera_name`, when given.
    pub name: Option<String>,
    /// The model.
    pub model: CameraModel,
}

impl Calibration {
    /// Parses a calibration file's text (see the module doc and `api/camera.md`).
    ///
    /// # Errors
    /// A message naming the key: not YAML, missing keys, a camera matrix that is not
    /// 3×3 upper-triangular with `K[2][2] = 1`, a distortion model other than
    /// `plumb_bob` / `radtan` with 4, 5 or 8 (rational terms zero) coefficients, no or a
    /// bad `mount`.
    pub fn parse(text: &str) -> Result<Self, String> {
        // OpenCV FileStorage: a `%YAML:1.0` directive and `!!opencv-matrix` tags, which
        // YAML 1.2 parsers do not accept; the rest is plain YAML.
        let cleaned: String = text
            .lines()
            .filter(|l| !l.trim_start().starts_with("%YAML"))
            .map(|l| l.replace("!!opencv-matrix", ""))
            .collect::<Vec<_>>()
            .join("\n");
        let file: CalibrationFile = serde_yaml::from_str(&cleaned).map_err(|e| e.to_string())?;
        let k = &file.camera_matrix;
        k.check("camera_matrix")?;
        if (k.rows, k.cols) != (3, 3) {
            return Err("camera_matrix: must be 3×3".into());
        }
        let kd = &k.data;
        if kd[3] != 0.0 || kd[6] != 0.0 || kd[7] != 0.0 || (kd[8] - 1.0).abs() > 1e-9 {
            return Err("camera_matrix: must be [fx, s, cx, 0, fy, cy, 0, 0, 1]".into());
        }
        if let Some(m) = &file.distortion_model {
            if !matches!(m.as_str(), "plumb_bob" | "radtan" | "radial-tangential") {
                return Err(format!(
                    "distortion_model: `{m}` is not supported (plumb_bob: k1 k2 p1 p2 k3)"
                ));
            }
        }
        let mut distortion = Distortion::default();
        if let Some(d) = &file.distortion_coefficients {
            d.check("distortion_coefficients")?;
            let c = &d.data;
            if !matches!(c.len(), 0 | 4 | 5 | 8) || c.iter().skip(5).any(|v| *v != 0.0) {
                return Err(
                    "distortion_coefficients: expected k1 k2 p1 p2 [k3] (4 or 5 numbers)".into(),
                );
            }
            let at = |i: usize| c.get(i).copied().unwrap_or(0.0);
            distortion = Distortion {
                k1: at(0),
                k2: at(1),
                p1: at(2),
                p2: at(3),
                k3: at(4),
            };
        }
        let mount = file.mount.ok_or(
            "mount: missing (where the camera hangs: x, y, height, tilt, pan; see api/camera.md)",
        )?;
        let lens = Lens {
            fx: kd[0],
            fy: kd[4],
            cx: kd[2],
            cy: kd[5],
            skew: kd[1],
            distortion,
        };
        let model = CameraModel::new(file.image_width, file.image_height, lens, &mount)?;
        Ok(Self {
            name: file.camera_name,
            model,
        })
    }

    /// Writes the calibration in the ROS `camera_info` layout (with the `mount` section).
    pub fn to_yaml(&self) -> String {
        let m = &self.model;
        let l = &m.lens;
        let d = &l.distortion;
        let mount = m.mount();
        format!(
            "image_width: {}\nimage_height: {}\ncamera_name: {}\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [{}, {}, {}, 0, {}, {}, 0, 0, 1]\n\
             distortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [{}, {}, {}, {}, {}]\n\
             mount:\n  x: {}\n  y: {}\n  height: {}\n  tilt: {}\n  pan: {}\n",
            m.width,
            m.height,
            self.name.as_deref().unwrap_or("camera"),
            l.fx,
            l.skew,
            l.cx,
            l.fy,
            l.cy,
            d.k1,
            d.k2,
            d.p1,
            d.p2,
            d.k3,
            mount.x,
            mount.y,
            mount.height,
            mount.tilt,
            mount.pan
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lens() -> Lens {
        Lens {
            fx: 1400.0,
            fy: 1395.0,
            cx: 962.0,
            cy: 538.0,
            skew: 0.0,
            distortion: Distortion {
                k1: -0.28,
                k2: 0.09,
                p1: 0.0012,
                p2: -0.0007,
                k3: -0.012,
            },
        }
    }

    #[test]
    fn undistort_inverts_distort_over_the_frame() {
        let l = lens();
        for i in 0..=16 {
            for j in 0..=9 {
                let (u, v) = (i as f64 * 120.0, j as f64 * 120.0);
                let (x, y) = l.undistort(u, v).unwrap();
                let (u2, v2) = l.to_pixel(x, y);
                assert!((u2 - u).abs() < 1e-6 && (v2 - v).abs() < 1e-6, "{u},{v}");
            }
        }
        assert!(l.undistort(f64::NAN, 0.0).is_none());
    }

    const ROS: &str = "image_width: 1920
image_height: 1080
camera_name: overhead
camera_matrix:
  rows: 3
  cols: 3
  data: [1400, 0, 962, 0, 1395, 538, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.28, 0.09, 0.0012, -0.0007, -0.012]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [1400, 0, 962, 0, 0, 1395, 538, 0, 0, 0, 1, 0]
mount: {x: 1.0, y: 0.5, height: 2.5, tilt: 1.5707963267948966, pan: 0.0}
";

    #[test]
    fn reads_ros_and_opencv_layouts() {
        let c = Calibration::parse(ROS).unwrap();
        assert_eq!(c.model.lens, lens());
        assert_eq!((c.model.width, c.model.height), (1920, 1080));
        let opencv = "%YAML:1.0\n---\nimage_width: 1920\nimage_height: 1080\n\
            camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1400., 0., 962., 0., 1395., 538., 0., 0., 1. ]\n\
            distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ -0.28, 0.09, 0.0012, -0.0007, -0.012 ]\n\
            mount:\n  height: 2.5\n";
        let o = Calibration::parse(opencv).unwrap();
        assert_eq!(o.model.lens, lens());
        assert_eq!(o.model.mount().tilt, std::f64::consts::FRAC_PI_2);
        // Round trip through the writer.
        assert_eq!(Calibration::parse(&c.to_yaml()).unwrap().model, c.model);
    }

    #[test]
    fn bad_calibrations_name_the_key() {
        let e = |s: &str| Calibration::parse(s).unwrap_err();
        assert!(e("not: [yaml").contains("line"), "{}", e("not: [yaml"));
        assert!(e(&ROS.replace("1400, 0, 962", "0, 0, 962")).contains("fx"));
        assert!(e(&ROS.replace("plumb_bob", "equidistant")).contains("distortion_model"));
        assert!(e(&ROS.replace("rows: 1\n  cols: 5", "rows: 1\n  cols: 4")).contains("1×4"));
        assert!(e(&ROS.replace("height: 2.5", "height: -1")).contains("mount.height"));
        let no_mount: String = ROS
            .lines()
            .filter(|l| !l.starts_with("mount"))
            .collect::<Vec<_>>()
            .join("\n");
        assert!(e(&no_mount).contains("mount"));
    }

    #[test]
    fn pixel_ground_round_trip_through_the_lens() {
        let c = Calibration::parse(ROS).unwrap().model;
        for &(x, y, z) in &[(1.0, 0.5, 0.0), (1.8, -0.2, 0.1), (0.1, 1.3, 0.3)] {
            let (u, v) = c.to_pixel(x, y, z).unwrap();
            let (gx, gy) = c.to_ground(u, v, z).unwrap();
            assert!((gx - x).abs() < 1e-9 && (gy - y).abs() < 1e-9);
        }
    }
}
