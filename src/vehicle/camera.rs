//! The overhead camera: a pinhole model on a mount of known height, tilt and pan that
//! maps image pixels to the ground plane and back, and marker detections to ground
//! fixes (position and heading) of the pursuer, the target and the obstacles.
//!
//! Frames. World: `x, y` on the ground, `z` up (m), heading θ counter-clockwise from
//! `+x`. Camera (OpenCV convention): `x` right, `y` down, `z` along the optical axis.
//! The mount stands at `(x, y)` with its optical centre `height` metres above the
//! ground; `pan` is the compass direction the camera faces (rad, CCW from world `+x`)
//! and `tilt` the angle of the optical axis below the horizontal (rad, `π/2` looks
//! straight down, in which case the top of the image faces `pan`). Intrinsics `fx, fy`
//! (focal lengths, px) and `cx, cy` (principal point, px) of an undistorted image —
//! the external detector undistorts before it reports.
//!
//! Markers are pre-registered (unique, asymmetric): each detection carries the marker
//! id and its image corners in the detector's order (ArUco: the marker's top-left,
//! top-right, bottom-right, bottom-left), and optionally its centre. Two keypoints —
//! the centre and the midpoint of the top edge — mapped to the ground give the heading
//! (the marker's "up" is glued along the vehicle's forward axis, up to a registered
//! `yaw_offset`). A marker's plane sits `height` metres above the ground.
//!
//! Pure: no IO; time is an input.

use crate::error::{finite, in_range, positive, ValidationError};
use crate::model::{wrap_angle, Obstacle, TargetMotion};
use crate::wire::{Observation, PoseFix};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// The camera mount and intrinsics (see the module doc for the frames).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraMount {
    /// Ground position of the mount, m.
    #[serde(default)]
    pub x: f64,
    /// Ground position of the mount, m.
    #[serde(default)]
    pub y: f64,
    /// Height of the optical centre above the ground, m (> 0).
    pub height: f64,
    /// Angle of the optical axis below the horizontal, rad, in (0, π/2].
    pub tilt: f64,
    /// Direction the camera faces, rad CCW from world `+x`.
    #[serde(default)]
    pub pan: f64,
    /// Focal length along image x, px.
    pub fx: f64,
    /// Focal length along image y, px.
    pub fy: f64,
    /// Principal point, px.
    pub cx: f64,
    /// Principal point, px.
    pub cy: f64,
}

impl CameraMount {
    /// Checks the mount: positive height and focal lengths, tilt in (0, π/2], all
    /// finite.
    ///
    /// # Errors
    /// [`ValidationError`] naming the field.
    pub fn validate(&self) -> Result<(), ValidationError> {
        finite("x", self.x)?;
        finite("y", self.y)?;
        positive("height", self.height)?;
        in_range("tilt", self.tilt, 1e-6, std::f64::consts::FRAC_PI_2)?;
        finite("pan", self.pan)?;
        positive("fx", self.fx)?;
        positive("fy", self.fy)?;
        finite("cx", self.cx)?;
        finite("cy", self.cy)?;
        Ok(())
    }
}

/// A validated camera: the mount plus its precomputed rotation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    mount: CameraMount,
    /// Columns: the camera's x (right), y (down), z (optical axis) in world axes.
    r_wc: Matrix3<f64>,
    centre: Vector3<f64>,
}

impl Camera {
    /// Builds the camera.
    ///
    /// # Errors
    /// [`ValidationError`] naming the bad mount field.
    pub fn new(mount: CameraMount) -> Result<Self, ValidationError> {
        mount.validate()?;
        let (sp, cp) = mount.pan.sin_cos();
        let (st, ct) = mount.tilt.sin_cos();
        let z = Vector3::new(ct * cp, ct * sp, -st);
        let x = Vector3::new(sp, -cp, 0.0);
        let y = z.cross(&x);
        Ok(Self {
            mount,
            r_wc: Matrix3::from_columns(&[x, y, z]),
            centre: Vector3::new(mount.x, mount.y, mount.height),
        })
    }

    /// The mount.
    pub fn mount(&self) -> &CameraMount {
        &self.mount
    }

    /// The pixel `(u, v)` where the world point `(x, y, z)` appears; `None` when it is
    /// behind (or level with) the camera.
    pub fn project(&self, x: f64, y: f64, z: f64) -> Option<(f64, f64)> {
        let pc = self.r_wc.transpose() * (Vector3::new(x, y, z) - self.centre);
        if pc.z.is_nan() || pc.z <= 1e-9 {
            return None;
        }
        let m = &self.mount;
        Some((m.fx * pc.x / pc.z + m.cx, m.fy * pc.y / pc.z + m.cy))
    }

    /// The ground point `(x, y)` on the plane `z = plane_height` seen at pixel
    /// `(u, v)`; `None` when that ray never meets the plane in front of the camera (at
    /// or above the horizon, or the plane is above the camera) or the input is not
    /// finite.
    pub fn to_ground(&self, u: f64, v: f64, plane_height: f64) -> Option<(f64, f64)> {
        if !(u.is_finite() && v.is_finite() && plane_height.is_finite()) {
            return None;
        }
        let m = &self.mount;
        let dc = Vector3::new((u - m.cx) / m.fx, (v - m.cy) / m.fy, 1.0);
        let dw = self.r_wc * dc;
        let dz = plane_height - self.centre.z;
        // Inputs are finite here, so these comparisons see no NaN.
        if dw.z >= -1e-12 || dz >= 0.0 {
            return None;
        }
        let s = dz / dw.z;
        let p = self.centre + dw * s;
        Some((p.x, p.y))
    }
}

/// A marker seen by the external detector (one JSON datagram each, or a list).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MarkerDetection {
    /// Marker id.
    pub id: u32,
    /// Capture time, s (vehicle clock); absent: the time of arrival.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t: Option<f64>,
    /// Image corners `[u, v]` (px) in the detector's order: top-left, top-right,
    /// bottom-right, bottom-left of the marker.
    #[serde(default)]
    pub corners: Vec<[f64; 2]>,
    /// Image centre `[u, v]` (px), when the detector gives it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub center: Option<[f64; 2]>,
}

/// What a registered marker is glued on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MarkerRole {
    /// This vehicle.
    Pursuer,
    /// The target to intercept.
    Target,
    /// An obstacle.
    Obstacle,
}

/// A pre-registered marker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegisteredMarker {
    /// Marker id.
    pub id: u32,
    /// What it is on.
    pub role: MarkerRole,
    /// Height of the marker plane above the ground, m (default 0).
    #[serde(default)]
    pub height: f64,
    /// Angle from the marker's "up" to the carrier's forward axis, rad (default 0).
    #[serde(default)]
    pub yaw_offset: f64,
    /// Obstacles: radius of the circle reported for it, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<f64>,
    /// Obstacles: extra safety buffer, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub buffer: Option<f64>,
    /// Optional name (obstacle id on the wire).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
}

/// A marker's fix on the ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundFix {
    /// Position of the marker centre projected to the ground, m.
    pub x: f64,
    /// Position of the marker centre projected to the ground, m.
    pub y: f64,
    /// Heading of the carrier, rad in (−π, π]; `None` without corners.
    pub theta: Option<f64>,
}

/// The marker registry and the camera: detections in, ground fixes out.
#[derive(Debug, Clone)]
pub struct MarkerMap {
    camera: Camera,
    markers: Vec<RegisteredMarker>,
}

/// The configuration of [`MarkerMap`]: the camera mount and the registered markers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraConfig {
    /// The camera mount and intrinsics.
    pub camera: CameraMount,
    /// Registered markers (ids unique, exactly one pursuer at most).
    pub markers: Vec<RegisteredMarker>,
}

impl MarkerMap {
    /// Builds the map.
    ///
    /// # Errors
    /// [`ValidationError`] naming `camera.<field>` or `markers[i].<field>` (duplicate
    /// ids, more than one pursuer or target, a non-positive obstacle radius).
    pub fn new(config: &CameraConfig) -> Result<Self, ValidationError> {
        let camera = Camera::new(config.camera).map_err(|e| e.within("camera"))?;
        let mut pursuers = 0;
        let mut targets = 0;
        for (i, m) in config.markers.iter().enumerate() {
            let f = |e: ValidationError| e.within(&format!("markers[{i}]"));
            finite("height", m.height).map_err(f)?;
            finite("yaw_offset", m.yaw_offset).map_err(f)?;
            if config.markers[..i].iter().any(|o| o.id == m.id) {
                return Err(f(ValidationError::new("id", "duplicate marker id")));
            }
            match m.role {
                MarkerRole::Pursuer => pursuers += 1,
                MarkerRole::Target => targets += 1,
                MarkerRole::Obstacle => {
                    let r = m.radius.ok_or_else(|| {
                        f(ValidationError::new(
                            "radius",
                            "an obstacle marker needs a radius",
                        ))
                    })?;
                    positive("radius", r).map_err(f)?;
                    if let Some(b) = m.buffer {
                        crate::error::non_negative("buffer", b).map_err(f)?;
                    }
                }
            }
            if pursuers > 1 || targets > 1 {
                return Err(f(ValidationError::new(
                    "role",
                    "at most one pursuer and one target marker",
                )));
            }
        }
        Ok(Self {
            camera,
            markers: config.markers.clone(),
        })
    }

    /// The camera.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// The registration of marker `id`.
    pub fn marker(&self, id: u32) -> Option<&RegisteredMarker> {
        self.markers.iter().find(|m| m.id == id)
    }

    /// Every registered marker.
    pub fn markers(&self) -> &[RegisteredMarker] {
        &self.markers
    }

    /// The first marker with `role` (the pursuer and the target are unique).
    pub fn role(&self, role: MarkerRole) -> Option<&RegisteredMarker> {
        self.markers.iter().find(|m| m.role == role)
    }

    /// The ground fix of a detection; `None` for an unregistered id, a detection
    /// without centre or corners, or points that do not map to the ground.
    pub fn locate(&self, d: &MarkerDetection) -> Option<(&RegisteredMarker, GroundFix)> {
        let m = self.marker(d.id)?;
        let h = m.height;
        let ground = |p: [f64; 2]| self.camera.to_ground(p[0], p[1], h);
        let corners: Option<Vec<(f64, f64)>> = if d.corners.len() == 4 {
            d.corners.iter().map(|&c| ground(c)).collect()
        } else {
            None
        };
        let centre = match (d.center, &corners) {
            (Some(c), _) => ground(c)?,
            // The ground centroid of the corners (not the image centroid, which
            // perspective shifts).
            (None, Some(cs)) => (
                cs.iter().map(|c| c.0).sum::<f64>() / 4.0,
                cs.iter().map(|c| c.1).sum::<f64>() / 4.0,
            ),
            (None, None) => return None,
        };
        let theta = corners.as_ref().map(|cs| {
            // Keypoint 2: the midpoint of the top edge (corners 0 and 1).
            let front = ((cs[0].0 + cs[1].0) / 2.0, (cs[0].1 + cs[1].1) / 2.0);
            let back = ((cs[2].0 + cs[3].0) / 2.0, (cs[2].1 + cs[3].1) / 2.0);
            wrap_angle((front.1 - back.1).atan2(front.0 - back.0) + m.yaw_offset)
        });
        Some((
            m,
            GroundFix {
                x: centre.0,
                y: centre.1,
                theta,
            },
        ))
    }

    /// The image corners (and centre) where a marker carried at `(x, y, θ)` with side
    /// `side` (m) appears: the inverse of [`Self::locate`], used by simulated cameras
    /// and tests. `None` when the marker is unregistered or not in front of the camera.
    pub fn render(
        &self,
        id: u32,
        x: f64,
        y: f64,
        theta: f64,
        side: f64,
    ) -> Option<MarkerDetection> {
        let m = self.marker(id)?;
        let up = theta - m.yaw_offset;
        let (s, c) = up.sin_cos();
        let h = side / 2.0;
        // Marker frame: "up" along (c, s), "right" along (s, −c).
        let local = [(h, -h), (h, h), (-h, h), (-h, -h)]; // (along up, along right)
        let mut corners = Vec::with_capacity(4);
        for (a, r) in local {
            let px = x + a * c + r * s;
            let py = y + a * s - r * c;
            let (u, v) = self.camera.project(px, py, m.height)?;
            corners.push([u, v]);
        }
        let (u, v) = self.camera.project(x, y, m.height)?;
        Some(MarkerDetection {
            id,
            t: None,
            corners,
            center: Some([u, v]),
        })
    }
}

/// Velocity of the target from successive marker fixes: an alpha–beta filter
/// (position gain `alpha`, velocity gain `beta`), robust to irregular frame times.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetTracker {
    /// Position gain in (0, 1].
    pub alpha: f64,
    /// Velocity gain in (0, 2), `beta ≤ alpha` keeps it well damped.
    pub beta: f64,
    state: Option<(f64, [f64; 4])>,
}

impl Default for TargetTracker {
    fn default() -> Self {
        Self {
            alpha: 0.6,
            beta: 0.3,
            state: None,
        }
    }
}

impl TargetTracker {
    /// Updates with a fix at time `t` and returns the target's motion re-based at `t`
    /// (velocity zero until the second fix). Fixes out of order or with non-finite
    /// values are ignored (the last motion is returned).
    pub fn update(&mut self, t: f64, x: f64, y: f64) -> Option<TargetMotion> {
        if !(t.is_finite() && x.is_finite() && y.is_finite()) {
            return self.motion();
        }
        match self.state {
            None => self.state = Some((t, [x, y, 0.0, 0.0])),
            Some((t0, [px, py, vx, vy])) => {
                let dt = t - t0;
                if dt <= 1e-6 {
                    return self.motion();
                }
                let (fx, fy) = (px + vx * dt, py + vy * dt);
                let (rx, ry) = (x - fx, y - fy);
                self.state = Some((
                    t,
                    [
                        fx + self.alpha * rx,
                        fy + self.alpha * ry,
                        vx + self.beta * rx / dt,
                        vy + self.beta * ry / dt,
                    ],
                ));
            }
        }
        self.motion()
    }

    /// The current estimate of the target's motion (re-based at its last fix time).
    pub fn motion(&self) -> Option<TargetMotion> {
        self.state
            .map(|(_, [x, y, vx, vy])| TargetMotion::constant_velocity(x, y, vx, vy))
    }
}

/// Turns a batch of detections (one camera frame, captured at `t`) into the parts of an
/// [`Observation`]: the pursuer's pose fix, the target and the obstacles.
#[derive(Debug, Clone)]
pub struct CameraFrontEnd {
    map: MarkerMap,
    target: TargetTracker,
}

impl CameraFrontEnd {
    /// A front end on `map`.
    pub fn new(map: MarkerMap) -> Self {
        Self {
            map,
            target: TargetTracker::default(),
        }
    }

    /// The marker map.
    pub fn map(&self) -> &MarkerMap {
        &self.map
    }

    /// Fills `obs.pose`, `obs.target` and `obs.obstacles` from the detections of one
    /// frame captured at `t_capture` (s; each detection's own `t` wins when given).
    /// Unregistered or unmappable detections are skipped; the number used is returned.
    pub fn apply(
        &mut self,
        t_capture: f64,
        detections: &[MarkerDetection],
        obs: &mut Observation,
    ) -> usize {
        let mut used = 0;
        let mut obstacles = Vec::new();
        for d in detections {
            let Some((m, fix)) = self.map.locate(d) else {
                continue;
            };
            let t = d.t.unwrap_or(t_capture);
            used += 1;
            match m.role {
                MarkerRole::Pursuer => {
                    if let Some(theta) = fix.theta {
                        obs.pose = Some(PoseFix {
                            x: fix.x,
                            y: fix.y,
                            theta,
                            t: Some(t),
                        });
                    }
                }
                MarkerRole::Target => {
                    if let Some(mut motion) = self.target.update(t, fix.x, fix.y) {
                        // The wire target is the motion from the observation's time.
                        let dt = obs.t - t;
                        if dt.is_finite() && dt.abs() < 10.0 {
                            motion = motion.shifted(dt);
                        }
                        obs.target = Some(motion);
                    }
                }
                MarkerRole::Obstacle => {
                    let mut o = Obstacle::circle(fix.x, fix.y, m.radius.unwrap_or(0.1));
                    if let Some(b) = m.buffer {
                        o = o.with_buffer(b);
                    }
                    o.id = m.name.clone().or_else(|| Some(format!("marker-{}", m.id)));
                    obstacles.push(o);
                }
            }
        }
        if !obstacles.is_empty() {
            obs.obstacles = Some(obstacles);
        }
        used
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mount() -> CameraMount {
        CameraMount {
            x: -1.0,
            y: 0.5,
            height: 2.5,
            tilt: 0.9,
            pan: 0.3,
            fx: 800.0,
            fy: 790.0,
            cx: 640.0,
            cy: 360.0,
        }
    }

    fn config() -> CameraConfig {
        CameraConfig {
            camera: mount(),
            markers: vec![
                RegisteredMarker {
                    id: 1,
                    role: MarkerRole::Pursuer,
                    height: 0.12,
                    yaw_offset: 0.2,
                    radius: None,
                    buffer: None,
                    name: None,
                },
                RegisteredMarker {
                    id: 2,
                    role: MarkerRole::Target,
                    height: 0.0,
                    yaw_offset: 0.0,
                    radius: None,
                    buffer: None,
                    name: None,
                },
                RegisteredMarker {
                    id: 9,
                    role: MarkerRole::Obstacle,
                    height: 0.3,
                    yaw_offset: 0.0,
                    radius: Some(0.25),
                    buffer: Some(0.05),
                    name: Some("crate".into()),
                },
            ],
        }
    }

    #[test]
    fn world_image_world_round_trip() {
        for &(tilt, pan) in &[(0.9, 0.3), (std::f64::consts::FRAC_PI_2, -2.0), (0.4, 3.0)] {
            let cam = Camera::new(CameraMount {
                tilt,
                pan,
                ..mount()
            })
            .unwrap();
            let (s, c) = pan.sin_cos();
            for i in 0..7 {
                for j in -3..=3 {
                    // Points in front of the camera along its pan direction.
                    let fwd = 1.0 + i as f64 * 0.7;
                    let side = j as f64 * 0.4;
                    let z = [0.0, 0.12, 0.5][(i % 3) as usize];
                    let x = -1.0 + fwd * c + side * s;
                    let y = 0.5 + fwd * s - side * c;
                    let Some((u, v)) = cam.project(x, y, z) else {
                        continue;
                    };
                    let (gx, gy) = cam.to_ground(u, v, z).unwrap();
                    assert!((gx - x).abs() < 1e-9 && (gy - y).abs() < 1e-9, "{x},{y}");
                }
            }
        }
    }

    #[test]
    fn principal_point_looks_along_the_axis() {
        let cam = Camera::new(mount()).unwrap();
        let (gx, gy) = cam.to_ground(640.0, 360.0, 0.0).unwrap();
        let d = 2.5 / 0.9f64.tan();
        assert!((gx - (-1.0 + d * 0.3f64.cos())).abs() < 1e-9);
        assert!((gy - (0.5 + d * 0.3f64.sin())).abs() < 1e-9);
        // Straight down: the principal point is under the camera.
        let down = Camera::new(CameraMount {
            tilt: std::f64::consts::FRAC_PI_2,
            ..mount()
        })
        .unwrap();
        let (gx, gy) = down.to_ground(640.0, 360.0, 0.0).unwrap();
        assert!((gx + 1.0).abs() < 1e-9 && (gy - 0.5).abs() < 1e-9);
    }

    #[test]
    fn above_horizon_and_nan_do_not_map() {
        let cam = Camera::new(mount()).unwrap();
        // Far above the principal point: above the horizon for a 0.9 rad tilt.
        assert!(cam.to_ground(640.0, -2000.0, 0.0).is_none());
        assert!(cam.to_ground(f64::NAN, 0.0, 0.0).is_none());
        // A plane above the camera.
        assert!(cam.to_ground(640.0, 360.0, 3.0).is_none());
        // Behind the camera.
        assert!(cam.project(-5.0, -1.0, 0.0).is_none());
    }

    #[test]
    fn bad_mount_names_the_field() {
        let e = Camera::new(CameraMount {
            height: -1.0,
            ..mount()
        })
        .unwrap_err();
        assert_eq!(e.field, "height");
        let mut c = config();
        c.camera.fx = 0.0;
        assert_eq!(MarkerMap::new(&c).unwrap_err().field, "camera.fx");
        let mut c = config();
        c.markers[2].radius = None;
        assert_eq!(MarkerMap::new(&c).unwrap_err().field, "markers[2].radius");
        let mut c = config();
        c.markers[1].id = 1;
        assert_eq!(MarkerMap::new(&c).unwrap_err().field, "markers[1].id");
    }

    #[test]
    fn marker_pose_round_trip_with_heading() {
        let map = MarkerMap::new(&config()).unwrap();
        for &(x, y, th) in &[(1.5, 1.0, 0.0), (2.0, 0.2, 2.5), (0.8, 1.4, -1.2)] {
            let d = map.render(1, x, y, th, 0.1).unwrap();
            let (m, fix) = map.locate(&d).unwrap();
            assert_eq!(m.role, MarkerRole::Pursuer);
            assert!((fix.x - x).abs() < 1e-9 && (fix.y - y).abs() < 1e-9);
            assert!(wrap_angle(fix.theta.unwrap() - th).abs() < 1e-9);
            // Without the centre: the ground centroid of the corners.
            let d2 = MarkerDetection { center: None, ..d };
            let (_, fix2) = map.locate(&d2).unwrap();
            assert!((fix2.x - x).abs() < 1e-9 && (fix2.y - y).abs() < 1e-9);
        }
        assert!(map
            .locate(&MarkerDetection {
                id: 42,
                t: None,
                corners: vec![],
                center: Some([1.0, 1.0])
            })
            .is_none());
    }

    #[test]
    fn front_end_builds_an_observation() {
        let mut fe = CameraFrontEnd::new(MarkerMap::new(&config()).unwrap());
        let mut last = None;
        for k in 0..10 {
            let t = k as f64 * 0.1;
            let map = fe.map().clone();
            let dets = vec![
                map.render(1, 1.0, 1.0, 0.5, 0.1).unwrap(),
                map.render(2, 2.0 + 0.3 * t, 1.0 - 0.1 * t, 0.0, 0.1)
                    .unwrap(),
                map.render(9, 1.5, 0.3, 0.0, 0.2).unwrap(),
                MarkerDetection {
                    id: 77,
                    t: None,
                    corners: vec![],
                    center: Some([600.0, 400.0]),
                },
            ];
            let mut obs = Observation {
                t,
                ..Observation::default()
            };
            assert_eq!(fe.apply(t, &dets, &mut obs), 3);
            last = Some(obs);
        }
        let obs = last.unwrap();
        let pose = obs.pose.unwrap();
        assert!((pose.x - 1.0).abs() < 1e-9 && (pose.theta - 0.5).abs() < 1e-9);
        let tgt = obs.target.unwrap();
        assert!(
            (tgt.vx - 0.3).abs() < 0.02 && (tgt.vy + 0.1).abs() < 0.02,
            "{tgt:?}"
        );
        let o = &obs.obstacles.unwrap()[0];
        assert_eq!(o.id.as_deref(), Some("crate"));
        assert!((o.center(0.0).x - 1.5).abs() < 1e-9);
    }

    #[test]
    fn tracker_converges_on_constant_velocity() {
        let mut tr = TargetTracker::default();
        let mut m = None;
        for k in 0..40 {
            let t = k as f64 * 0.05 + if k % 3 == 0 { 0.01 } else { 0.0 };
            m = tr.update(t, 1.0 + 0.5 * t, -0.2 * t);
        }
        let m = m.unwrap();
        assert!((m.vx - 0.5).abs() < 1e-3 && (m.vy + 0.2).abs() < 1e-3);
        // Out-of-order and NaN fixes are ignored.
        assert_eq!(tr.update(0.0, 100.0, 100.0), Some(m));
        assert_eq!(tr.update(f64::NAN, 0.0, 0.0), Some(m));
    }
}
