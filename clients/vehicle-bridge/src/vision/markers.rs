//! What the markers mean: the marker map file (which tag is on the pursuer, the target,
//! each obstacle; each marker's size, height and offset on its carrier) and the scene
//! front end that turns the marker poses of one frame into the pursuer's pose fix, the
//! sensed target (with its velocity) and the sensed obstacles — each obstacle's
//! polygon mapped to its representative circle (area centroid, farthest vertex, plus
//! the buffer; [`pursuit::model::Obstacle`]) with a velocity estimated over frames for
//! the ones marked `moving`.
//!
//! Frames: a carrier's body frame has `x` forward, `y` left (m); a marker's `offset` is
//! the pose of the marker centre in it, `yaw` the direction of the printed tag's top
//! edge relative to the carrier's forward (rad).
//!
//! Pure: no IO; time is an input.

use super::detector::{ground_pose, Family, GroundPose, TagDetection};
use super::lens::CameraModel;
use pursuit::model::{wrap_angle, Obstacle};
use pursuit::vehicle::camera::TargetTracker;
use pursuit::wire::{Observation, PoseFix};
use serde::{Deserialize, Serialize};

/// A marker's pose on its carrier.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Offset {
    /// Forward, m.
    #[serde(default)]
    pub x: f64,
    /// Left, m.
    #[serde(default)]
    pub y: f64,
    /// rad.
    #[serde(default)]
    pub yaw: f64,
}

/// One marker in the map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarkerSpec {
    /// Tag id.
    pub id: u32,
    /// Family (default: the map's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub family: Option<Family>,
    /// Side of the black square, m (default: the map's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub size: Option<f64>,
    /// Height of the marker above the ground, m (default 0).
    #[serde(default)]
    pub height: f64,
    /// Pose on the carrier (default: centred, top edge forward).
    #[serde(default)]
    pub offset: Offset,
}

/// An obstacle: markers on a rigid body with its outline in the body frame, or corner
/// markers whose centres are the polygon's vertices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    /// Obstacle id on the wire (default `marker-<first id>`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Markers on the body (with `polygon` or `radius`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub markers: Vec<MarkerSpec>,
    /// Outline in the body frame, m (vertices in order).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub polygon: Option<Vec<[f64; 2]>>,
    /// Or: a disc of this radius around the body origin, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<f64>,
    /// Or: one marker on each vertex, in order (their offsets unused).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub corners: Vec<MarkerSpec>,
    /// Safety buffer, m (default: the service's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub buffer: Option<f64>,
    /// Estimate and report a velocity (default: static).
    #[serde(default)]
    pub moving: bool,
}

/// The marker map file (YAML or JSON; see `api/camera.md`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarkerMapFile {
    /// Default family (default `tag36h11`).
    #[serde(default)]
    pub family: Family,
    /// Default marker size, m (default 0.1).
    #[serde(default = "default_size")]
    pub size: f64,
    /// Markers on this vehicle.
    #[serde(default)]
    pub pursuer: Vec<MarkerSpec>,
    /// Markers on the target.
    #[serde(default)]
    pub target: Vec<MarkerSpec>,
    /// Obstacles.
    #[serde(default)]
    pub obstacles: Vec<ObstacleSpec>,
}

fn default_size() -> f64 {
    0.1
}

/// What a registered marker is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase", tag = "role", content = "index")]
pub enum Role {
    /// This vehicle.
    Pursuer,
    /// The target.
    Target,
    /// On the body of obstacle `i`.
    Obstacle(usize),
    /// Vertex `k` of obstacle `i`.
    Corner(usize, usize),
}

/// A registered marker with its defaults resolved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Registered {
    /// Family.
    pub family: Family,
    /// Id.
    pub id: u32,
    /// Side of the black square, m.
    pub size: f64,
    /// Height of its plane, m.
    pub height: f64,
    /// Pose on the carrier.
    pub offset: Offset,
    /// Carrier.
    pub role: Role,
}

/// A validated marker map.
#[derive(Debug, Clone, PartialEq)]
pub struct TagMap {
    file: MarkerMapFile,
    markers: Vec<Registered>,
}

impl TagMap {
    /// Parses a marker map (YAML, of which JSON is a subset).
    ///
    /// # Errors
    /// The parser's message (with the line), or [`Self::new`]'s.
    pub fn parse(text: &str) -> Result<Self, String> {
        let file: MarkerMapFile = serde_yaml::from_str(text).map_err(|e| e.to_string())?;
        Self::new(file)
    }

    /// Validates a map.
    ///
    /// # Errors
    /// A message naming the field: a family/id registered twice, non-positive or
    /// non-finite sizes, an obstacle without exactly one of `polygon` + `markers`,
    /// `radius` + `markers` or three or more `corners`, an invalid outline.
    pub fn new(file: MarkerMapFile) -> Result<Self, String> {
        if !(file.size.is_finite() && file.size > 0.0) {
            return Err("size: must be > 0".into());
        }
        let mut markers: Vec<Registered> = Vec::new();
        let mut add = |m: &MarkerSpec, role: Role, path: String| -> Result<(), String> {
            let r = Registered {
                family: m.family.unwrap_or(file.family),
                id: m.id,
                size: m.size.unwrap_or(file.size),
                height: m.height,
                offset: m.offset,
                role,
            };
            if !(r.size.is_finite() && r.size > 0.0) {
                return Err(format!("{path}.size: must be > 0"));
            }
            let o = &r.offset;
            if ![r.height, o.x, o.y, o.yaw].iter().all(|v| v.is_finite()) {
                return Err(format!("{path}: height and offset must be finite"));
            }
            if r.family.bitmap(r.id).is_none() {
                return Err(format!("{path}.id: {} has no tag {}", r.family, r.id));
            }
            if markers.iter().any(|o| (o.family, o.id) == (r.family, r.id)) {
                return Err(format!(
                    "{path}.id: {} {} is registered twice",
                    r.family, r.id
                ));
            }
            markers.push(r);
            Ok(())
        };
        for (i, m) in file.pursuer.iter().enumerate() {
            add(m, Role::Pursuer, format!("pursuer[{i}]"))?;
        }
        for (i, m) in file.target.iter().enumerate() {
            add(m, Role::Target, format!("target[{i}]"))?;
        }
        for (i, o) in file.obstacles.iter().enumerate() {
            let path = format!("obstacles[{i}]");
            let body = !o.markers.is_empty();
            let corners = !o.corners.is_empty();
            match (body, o.polygon.is_some(), o.radius.is_some(), corners) {
                (true, true, false, false) | (true, false, true, false) => {}
                (false, false, false, true) if o.corners.len() >= 3 => {}
                _ => {
                    return Err(format!(
                    "{path}: give `markers` with `polygon` or `radius`, or three or more `corners`"
                ))
                }
            }
            if let Some(p) = &o.polygon {
                Obstacle::polygon(p.clone())
                    .validate()
                    .map_err(|e| format!("{path}.polygon: {}", e.message))?;
            }
            if let Some(r) = o.radius {
                if !(r.is_finite() && r > 0.0) {
                    return Err(format!("{path}.radius: must be > 0"));
                }
            }
            if let Some(b) = o.buffer {
                if !(b.is_finite() && b >= 0.0) {
                    return Err(format!("{path}.buffer: must be ≥ 0"));
                }
            }
            for (k, m) in o.markers.iter().enumerate() {
                add(m, Role::Obstacle(i), format!("{path}.markers[{k}]"))?;
            }
            for (k, m) in o.corners.iter().enumerate() {
                add(m, Role::Corner(i, k), format!("{path}.corners[{k}]"))?;
            }
        }
        Ok(Self { file, markers })
    }

    /// The file it was built from.
    pub fn file(&self) -> &MarkerMapFile {
        &self.file
    }

    /// Every registered marker.
    pub fn markers(&self) -> &[Registered] {
        &self.markers
    }

    /// The registration of `family`/`id`.
    pub fn lookup(&self, family: Family, id: u32) -> Option<&Registered> {
        self.markers
            .iter()
            .find(|m| (m.family, m.id) == (family, id))
    }

    /// The families the map uses.
    pub fn families(&self) -> Vec<Family> {
        let mut f: Vec<Family> = self.markers.iter().map(|m| m.family).collect();
        if f.is_empty() {
            f.push(self.file.family);
        }
        f.sort_by_key(|f| f.name());
        f.dedup();
        f
    }
}

/// Largest relative error of the measured side accepted for a registered marker.
pub const SIDE_TOLERANCE: f64 = 0.15;

/// A registered marker's pose from a detection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerFix {
    /// The registration.
    pub marker: Registered,
    /// Its pose on its plane.
    pub pose: GroundPose,
}

/// The fixes of the registered markers among `detections`. Detections whose measured
/// side is off by more than [`SIDE_TOLERANCE`] or whose corners do not fit a square
/// (RMS residual above 5 % of the side) are dropped: a wrong registration, a clipped or
/// a misread tag.
pub fn fixes(model: &CameraModel, map: &TagMap, detections: &[TagDetection]) -> Vec<MarkerFix> {
    detections
        .iter()
        .filter_map(|d| {
            let m = *map.lookup(d.family, d.id)?;
            let pose = ground_pose(model, &d.corners, m.height)?;
            let ok = (pose.side / m.size - 1.0).abs() <= SIDE_TOLERANCE
                && pose.residual <= 0.05 * m.size;
            ok.then_some(MarkerFix { marker: m, pose })
        })
        .collect()
}

/// The carrier pose `(x, y, θ)` implied by a marker fix.
pub fn carrier_pose(f: &MarkerFix) -> (f64, f64, f64) {
    let o = f.marker.offset;
    let th = wrap_angle(f.pose.theta - o.yaw);
    let (s, c) = th.sin_cos();
    (
        f.pose.x - (c * o.x - s * o.y),
        f.pose.y - (s * o.x + c * o.y),
        th,
    )
}

/// The mean of carrier poses (circular mean for the heading).
fn mean_pose(poses: &[(f64, f64, f64)]) -> Option<(f64, f64, f64)> {
    if poses.is_empty() {
        return None;
    }
    let n = poses.len() as f64;
    let (mut x, mut y, mut s, mut c) = (0.0, 0.0, 0.0, 0.0);
    for p in poses {
        x += p.0;
        y += p.1;
        s += p.2.sin();
        c += p.2.cos();
    }
    Some((x / n, y / n, s.atan2(c)))
}

#[derive(Debug, Clone, Default)]
struct ObstacleTrack {
    tracker: TargetTracker,
    corners: Vec<Option<(f64, f64)>>,
}

/// What one frame told the scene.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SceneFrame {
    /// The pursuer's pose `(x, y, θ)`, when seen.
    pub pursuer: Option<(f64, f64, f64)>,
    /// The target's position, when seen.
    pub target: Option<(f64, f64)>,
    /// The sensed obstacles (representative circles, at the observation time).
    pub obstacles: Vec<Obstacle>,
}

/// The scene front end (see the module doc).
#[derive(Debug, Clone)]
pub struct Scene {
    map: TagMap,
    target: TargetTracker,
    obstacles: Vec<ObstacleTrack>,
}

impl Scene {
    /// A scene over `map`.
    pub fn new(map: TagMap) -> Self {
        let obstacles = map
            .file
            .obstacles
            .iter()
            .map(|o| ObstacleTrack {
                tracker: TargetTracker::default(),
                corners: vec![None; o.corners.len()],
            })
            .collect();
        Self {
            map,
            target: TargetTracker::default(),
            obstacles,
        }
    }

    /// The map.
    pub fn map(&self) -> &TagMap {
        &self.map
    }

    /// Reads the fixes of one frame captured at `t_capture` (s, vehicle clock) into
    /// `obs` (whose `t` is the observation time): `pose` (stamped `t_capture`),
    /// `target` and `obstacles`, each only when seen in this frame. Corner obstacles
    /// keep the last position of a corner not seen and are reported once every corner
    /// has been seen.
    pub fn apply(
        &mut self,
        t_capture: f64,
        fixes: &[MarkerFix],
        obs: &mut Observation,
    ) -> SceneFrame {
        let mut frame = SceneFrame::default();
        let by_role = |pred: &dyn Fn(Role) -> bool| -> Vec<(f64, f64, f64)> {
            fixes
                .iter()
                .filter(|f| pred(f.marker.role))
                .map(carrier_pose)
                .collect()
        };
        let dt = obs.t - t_capture;
        let shift = if dt.is_finite() && dt.abs() < 10.0 {
            dt
        } else {
            0.0
        };
        if let Some(p) = mean_pose(&by_role(&|r| r == Role::Pursuer)) {
            obs.pose = Some(PoseFix {
                x: p.0,
                y: p.1,
                theta: p.2,
                t: Some(t_capture),
            });
            frame.pursuer = Some(p);
        }
        if let Some(p) = mean_pose(&by_role(&|r| r == Role::Target)) {
            frame.target = Some((p.0, p.1));
            if let Some(m) = self.target.update(t_capture, p.0, p.1) {
                obs.target = Some(m.shifted(shift));
            }
        }
        for (i, spec) in self.map.file.obstacles.iter().enumerate() {
            let track = &mut self.obstacles[i];
            let outline: Option<Vec<[f64; 2]>> = if spec.corners.is_empty() {
                let Some((x, y, th)) = mean_pose(&by_role(&|r| r == Role::Obstacle(i))) else {
                    continue;
                };
                let (s, c) = th.sin_cos();
                spec.polygon
                    .as_ref()
                    .map(|p| {
                        p.iter()
                            .map(|v| [x + c * v[0] - s * v[1], y + s * v[0] + c * v[1]])
                            .collect()
                    })
                    .or_else(|| {
                        // A disc: its centre as a one-point outline.
                        Some(vec![[x, y]])
                    })
            } else {
                let mut seen = false;
                for f in fixes {
                    if let Role::Corner(j, k) = f.marker.role {
                        if j == i {
                            track.corners[k] = Some((f.pose.x, f.pose.y));
                            seen = true;
                        }
                    }
                }
                let all: Option<Vec<[f64; 2]>> = track
                    .corners
                    .iter()
                    .map(|c| c.map(|(x, y)| [x, y]))
                    .collect();
                if !seen {
                    continue;
                }
                all
            };
            let Some(outline) = outline else {
                continue;
            };
            let (centre, radius) = if let Some(r) = spec.radius {
                (outline[0], r)
            } else {
                let poly = Obstacle::polygon(outline);
                if poly.validate().is_err() {
                    // Corners seen crossed (a misplaced or moved corner marker).
                    continue;
                }
                let c = poly.center0();
                ([c.x, c.y], poly.body_radius())
            };
            let Some(m) = track.tracker.update(t_capture, centre[0], centre[1]) else {
                continue;
            };
            let mut o = if spec.moving {
                let m = m.shifted(shift);
                Obstacle::circle(m.x, m.y, radius).moving(m.vx, m.vy)
            } else {
                Obstacle::circle(centre[0], centre[1], radius)
            };
            if let Some(b) = spec.buffer {
                o = o.with_buffer(b);
            }
            let first = spec
                .markers
                .first()
                .or(spec.corners.first())
                .map_or(0, |m| m.id);
            o.id = Some(
                spec.name
                    .clone()
                    .unwrap_or_else(|| format!("marker-{first}")),
            );
            frame.obstacles.push(o);
        }
        if !frame.obstacles.is_empty() {
            obs.obstacles = Some(frame.obstacles.clone());
        }
        frame
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MAP: &str = "
family: tag36h11
size: 0.1
pursuer:
  - {id: 0, height: 0.12, offset: {x: 0.05, y: 0.0, yaw: 0.0}}
target:
  - {id: 1}
obstacles:
  - name: crate
    markers: [{id: 10, height: 0.3}]
    polygon: [[-0.2, -0.1], [0.2, -0.1], [0.2, 0.1], [-0.2, 0.1]]
    buffer: 0.05
  - name: pen
    corners: [{id: 20}, {id: 21}, {id: 22}]
    moving: true
";

    fn fix(id: u32, map: &TagMap, x: f64, y: f64, theta: f64) -> MarkerFix {
        MarkerFix {
            marker: *map.lookup(Family::Tag36h11, id).unwrap(),
            pose: GroundPose {
                x,
                y,
                theta,
                side: 0.1,
                residual: 0.0,
            },
        }
    }

    #[test]
    fn parses_and_rejects_maps() {
        let map = TagMap::parse(MAP).unwrap();
        assert_eq!(map.markers().len(), 6);
        assert_eq!(
            map.lookup(Family::Tag36h11, 21).unwrap().role,
            Role::Corner(1, 1)
        );
        let e = |s: &str| TagMap::parse(s).unwrap_err();
        assert!(e("pursuer: [{id: 0}]\ntarget: [{id: 0}]").contains("target[0].id"));
        assert!(e("pursuer: [{id: 9999}]").contains("pursuer[0].id"));
        assert!(e("obstacles: [{corners: [{id: 1}, {id: 2}]}]").contains("obstacles[0]"));
        assert!(e("pursuer: [{id: 0, size: -1}]").contains("pursuer[0].size"));
        assert!(e("pursuers: []").contains("unknown field"));
    }

    #[test]
    fn scene_builds_pose_target_and_obstacles() {
        let map = TagMap::parse(MAP).unwrap();
        let mut scene = Scene::new(map.clone());
        let mut last = None;
        for k in 0..20 {
            let t = k as f64 * 0.1;
            let (px, py) = (0.5 + 0.2 * t, 1.0);
            let fixes = vec![
                // The pursuer's marker 5 cm ahead of its centre, heading π/2.
                fix(0, &map, 1.0, 1.05, std::f64::consts::FRAC_PI_2),
                fix(1, &map, 2.0 + 0.3 * t, -0.5, 0.0),
                fix(10, &map, 3.0, 0.0, 0.0),
                fix(20, &map, px, py, 0.0),
                fix(21, &map, px + 0.4, py, 0.0),
                fix(22, &map, px, py + 0.3, 0.0),
            ];
            let mut obs = Observation {
                t: t + 0.05,
                ..Observation::default()
            };
            let f = scene.apply(t, &fixes, &mut obs);
            assert!(f.pursuer.is_some());
            last = Some(obs);
        }
        let obs = last.unwrap();
        let p = obs.pose.unwrap();
        assert!(
            (p.x - 1.0).abs() < 1e-9 && (p.y - 1.0).abs() < 1e-9,
            "{p:?}"
        );
        assert!((p.theta - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        assert!((p.t.unwrap() - 1.9).abs() < 1e-9);
        let tg = obs.target.unwrap();
        assert!((tg.vx - 0.3).abs() < 0.01, "{tg:?}");
        // At the observation time (0.05 s after capture).
        assert!((tg.x - (2.0 + 0.3 * 1.95)).abs() < 0.01, "{tg:?}");
        let obst = obs.obstacles.unwrap();
        assert_eq!(obst.len(), 2);
        let crate_ = &obst[0];
        assert_eq!(crate_.id.as_deref(), Some("crate"));
        assert!((crate_.center0().x - 3.0).abs() < 1e-9);
        assert!((crate_.body_radius() - 0.2f64.hypot(0.1)).abs() < 1e-9);
        assert_eq!(crate_.buffer, Some(0.05));
        let pen = &obst[1];
        // Triangle centroid, moving at 0.2 m/s along x.
        assert!(
            (pen.vx - 0.2).abs() < 0.01 && pen.vy.abs() < 1e-6,
            "{pen:?}"
        );
        let cx = 0.5 + 0.2 * 1.95 + 0.4 / 3.0;
        assert!((pen.center0().x - cx).abs() < 0.01, "{pen:?}");
    }

    #[test]
    fn corner_obstacles_wait_for_every_corner() {
        let map = TagMap::parse(MAP).unwrap();
        let mut scene = Scene::new(map.clone());
        let mut obs = Observation::default();
        let f = scene.apply(
            0.0,
            &[fix(20, &map, 0.0, 0.0, 0.0), fix(21, &map, 1.0, 0.0, 0.0)],
            &mut obs,
        );
        assert!(f.obstacles.is_empty() && obs.obstacles.is_none());
        let f = scene.apply(0.1, &[fix(22, &map, 0.0, 1.0, 0.0)], &mut obs);
        assert_eq!(f.obstacles.len(), 1);
    }
}
